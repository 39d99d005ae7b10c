"""The lengthscale fit finds the better of two evidence basins.

``data/thermal-two-basins.json`` is the model of a Sim 1 (thermal) trial of the paper's
model (``uupl.sim.run_trials("thermal", "uupl", trials=1, seed=122, return_models=True)``
before exploring fits scanned the prior): 50 answers whose evidence has a flat basin
(gamma about 0.0095) and a wiggly one (gamma about 0.25). The fit used to stay in the
flat basin, log posterior -20.74, with r 0.79 against the task; the wiggly basin's log
posterior is -20.27. Both numbers are computed here, independently of the fit, from fixed
kernels."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import uupl
import uupl.sim

DATA = Path(__file__).resolve().parent / "data" / "thermal-two-basins.json"


def _log_evidence_at(m: uupl.PreferenceModel, gamma: float) -> float:
    """The log EP evidence of the answers of ``m`` with the kernel fixed at ``gamma``."""
    P, C = m.points, m.comparisons
    fixed = uupl.PreferenceModel(kernel=uupl.RBF(gamma=gamma), levels=m.levels, gmm=m.gmm,
                                 likelihood="probit", bounds=m.bounds,
                                 hyperparameters="fixed")
    fixed.add_many(P[C[:, 0]], P[C[:, 1]], C[:, 2])
    return fixed.log_evidence("ep")


def test_the_fit_leaves_the_flat_basin() -> None:
    m = uupl.PreferenceModel.from_json(DATA)
    assert np.allclose(m.kernel.gamma, 0.00955, rtol=1e-3)  # where the old fit ended
    # the two basins, independently of the fit: the wiggly one has the higher evidence
    # (by 1.06 nats; the prior takes back 0.59 of that)
    flat, wiggly = _log_evidence_at(m, 0.0095), _log_evidence_at(m, 0.25)
    assert wiggly > flat + 0.5
    report = m.fit_hyperparameters()
    assert report["converged"]
    gamma = float(np.atleast_1d(m.kernel.gamma)[0])
    assert 0.15 < gamma < 0.4, gamma
    # and the posterior it reached beats the flat basin's (evidence + prior)
    assert report["log_evidence"] + report["log_prior"] > -20.74 + 0.3
    task = uupl.sim.Task("thermal")
    G = task.grid()
    r = np.corrcoef(m.predict_mean(G), task.reward(G))[0, 1]
    assert r > 0.95, r
