"""Every method key of ``uupl.sim`` runs, and bad arguments raise ValueError."""

from __future__ import annotations

import numpy as np
import pytest

from uupl import sim


@pytest.mark.parametrize("method", sim.METHODS)
def test_every_method_key_runs(method: str) -> None:
    answers, r = sim.run_trials("thermal", method, trials=2, queries=6, eval_every=3)
    assert r.shape == (2, len(answers)) and np.all(np.isfinite(r))
    mean = sim.learned_function("thermal", method, np.array([[12.0], [20.0]]), queries=6)
    assert mean.shape == (2,)


def test_runner_errors() -> None:
    with pytest.raises(ValueError, match="unknown method"):
        sim.run_trials("thermal", "nope")
    with pytest.raises(ValueError, match="unknown task"):
        sim.run_trials("kitchen", "uupl")
    with pytest.raises(ValueError, match="4 numbers"):
        sim.run_trials("thermal", "uupl", trials=2, queries=4, noise=[0.1, 0.2])
    with pytest.raises(ValueError, match="positive"):
        sim.run_trials("thermal", "uupl", trials=2, queries=4, noise=-0.1)
    with pytest.raises(ValueError, match="columns"):
        sim.learned_function("driving", "uupl", np.zeros((3, 2)))
    task = sim.Task("driving")
    assert task.dim == 4 and task.bounds.shape == (4, 2) and task.queries == 100
    noisy = sim.run_trials("tabletop", "uupl", trials=2, queries=5, noise=[0.02, 0.04, 0.06, 0.08])
    assert noisy[1].shape[0] == 2
