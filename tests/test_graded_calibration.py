"""``uupl.calibrate_graded`` and a model built with a person's graded cuts.

The recovery test draws calibration answers from a known graded model (the level
probabilities written out here with scipy, independently of the library) and checks
that the fitted cuts and width come back; the log-likelihood is checked against the same
dense formula; the cuts must survive the model file and pickle.
"""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest

import uupl

DEFAULT_CUTS = (0.51, 0.305, 0.10)
DEFAULT_WIDTH = 0.10


def _d_max() -> float:
    """The largest posterior gap one answer gives in the paper's level design (RBF
    reference pair, ``k12 = e^-1``, unit variance), found here by a scalar search
    (scipy: the tests that need it skip in an environment without it, as the wheel's)."""
    minimize_scalar = pytest.importorskip("scipy.optimize").minimize_scalar
    res = minimize_scalar(lambda lu: -uupl.delta_f_lap(math.exp(lu), math.exp(-1.0)),
                          bounds=(-8.0, 4.0), method="bounded", options={"xatol": 1e-10})
    return float(-res.fun)


def _level_probs(z: np.ndarray, cuts: tuple[float, float, float], w: float) -> np.ndarray:
    """``P(level l | |gap| = z)`` under the graded model, either side, shape (n, 4)."""
    norm = pytest.importorskip("scipy.stats").norm
    edges = [math.inf, *cuts, 0.0]
    out = np.empty((len(z), 4))
    for level in range(4):
        hi, lo = edges[level], edges[level + 1]
        first = norm.cdf((hi - z) / w) - norm.cdf((lo - z) / w)
        second = norm.cdf((hi + z) / w) - norm.cdf((lo + z) / w)
        out[:, level] = first + second
    return out


def _answers(cuts: tuple[float, float, float], w: float, n: int, f_range: float,
             seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    gaps = rng.uniform(0.0, f_range, n)
    p = _level_probs(gaps / f_range * _d_max(), cuts, w)
    u = rng.uniform(size=n)[:, None]
    levels = 1 + (np.cumsum(p / p.sum(axis=1, keepdims=True), axis=1) < u).sum(axis=1)
    return gaps, np.minimum(levels, 4)


@pytest.mark.parametrize(("cuts", "width"), [
    ((0.45, 0.25, 0.08), 0.06),   # close to the default person
    ((0.58, 0.50, 0.40), 0.04),   # cautious: "very confident" only for the largest gaps
    ((0.20, 0.08, 0.03), 0.03),   # confident: "very confident" already for small gaps
])
def test_calibrate_graded_recovers_the_cuts_of_simulated_answers(
        cuts: tuple[float, float, float], width: float) -> None:
    f_range = 100.0  # the calibration wizard's score range
    gaps, levels = _answers(cuts, width, 1500, f_range, seed=11)
    cal = uupl.calibrate_graded(gaps, levels, f_range)
    assert cal.counts == tuple(int((levels == k).sum()) for k in (1, 2, 3, 4))
    assert cal.cuts[0] > cal.cuts[1] > cal.cuts[2] > 0
    # 1500 answers leave the prior (sd 1 in log units) little say: each cut within 10 %
    # and the width within 35 % (Monte Carlo error of this many answers is a few %)
    for got, want in zip(cal.cuts, cuts, strict=True):
        assert got == pytest.approx(want, rel=0.10), (cal.cuts, cuts)
    assert cal.width == pytest.approx(width, rel=0.35), (cal.width, width)
    # the log-likelihood is the dense formula's at the result
    p = _level_probs(gaps / f_range * _d_max(), cal.cuts, cal.width)
    dense = float(np.log(p[np.arange(len(gaps)), levels - 1]).sum())
    assert cal.log_likelihood == pytest.approx(dense, rel=1e-9, abs=1e-9)
    # and it is the best of the neighbours: the true cuts explain the answers no better
    p_true = _level_probs(gaps / f_range * _d_max(), cuts, width)
    assert dense >= float(np.log(p_true[np.arange(len(gaps)), levels - 1]).sum()) - 5.0


def test_a_confident_and_a_cautious_person_get_different_cuts_and_models() -> None:
    confident = uupl.calibrate_graded(*_answers((0.20, 0.08, 0.03), 0.03, 200, 1.0, 3), 1.0)
    cautious = uupl.calibrate_graded(*_answers((0.58, 0.50, 0.40), 0.04, 200, 1.0, 4), 1.0)
    assert all(a < b for a, b in zip(confident.cuts, cautious.cuts, strict=True))
    # the same answers read against the two people's cuts: "confident" (level 2) means a
    # larger gap to the cautious person
    means = []
    for cal in (confident, cautious):
        m = uupl.PreferenceModel(uupl.RBF(lengthscale=0.3), graded_cuts=cal.cuts,
                                 graded_width=cal.width)
        assert m.likelihood == "graded"
        m.add([0.2], [0.8], level=2)
        mu = m.predict(np.array([[0.2], [0.8]]))[0]
        means.append(float(mu[0] - mu[1]))
    assert 0 < means[0] < means[1]


def test_no_answers_give_an_error_and_few_answers_stay_near_the_default() -> None:
    with pytest.raises(uupl.InvalidInputError, match="at least one answer"):
        uupl.calibrate_graded([], [], 1.0)
    one = uupl.calibrate_graded([0.9], [1], 1.0)
    assert one.cuts[0] > one.cuts[1] > one.cuts[2] > 0
    # one answer moves the unused levels' cuts by less than the prior's sd (a factor e)
    for got, want in zip(one.cuts[1:], DEFAULT_CUTS[1:], strict=True):
        assert want / math.e < got < want * math.e


@pytest.mark.parametrize(("gaps", "levels", "f_range", "match"), [
    ([0.5, math.nan], [1, 2], 1.0, "gaps"),
    ([0.5, math.inf], [1, 2], 1.0, "gaps"),
    ([0.5, 1.5], [1, 2], 1.0, "gaps"),          # outside [0, f_range]
    ([-0.1, 0.5], [1, 2], 1.0, "gaps"),
    ([0.5, 0.4], [0, 2], 1.0, "levels"),
    ([0.5, 0.4], [1, 5], 1.0, "levels"),
    ([0.5, 0.4], [1], 1.0, "levels"),           # one level per gap
    ([0.5, 0.4], [1, 2], 0.0, "f_range"),
    ([0.5, 0.4], [1, 2], -1.0, "f_range"),
    ([0.5, 0.4], [1, 2], math.nan, "f_range"),
])
def test_bad_calibration_answers_raise_by_name(gaps: list[float], levels: list[int],
                                               f_range: float, match: str) -> None:
    with pytest.raises(uupl.InvalidInputError, match=match):
        uupl.calibrate_graded(gaps, levels, f_range)


def test_bad_graded_cuts_and_widths_raise_by_name() -> None:
    k = uupl.RBF(lengthscale=0.3)
    for cuts in ([0.3, 0.5, 0.1], [0.5, 0.5, 0.1], [0.5, 0.3, 0.0], [0.5, 0.3, -0.1],
                 [math.nan, 0.3, 0.1], [0.5, 0.3]):
        with pytest.raises(uupl.InvalidInputError, match="graded_cuts"):
            uupl.PreferenceModel(k, graded_cuts=cuts)
    for width in (0.0, -0.1, math.nan, 100.0):
        with pytest.raises(uupl.InvalidInputError, match="graded_width"):
            uupl.PreferenceModel(k, graded_width=width)
    with pytest.raises(TypeError):
        uupl.PreferenceModel(k, graded_width=True)  # type: ignore[arg-type]
    # cuts belong to the graded likelihood
    for other in ("probit", "logistic", "ordered_probit"):
        with pytest.raises(uupl.InvalidInputError, match="graded_cuts"):
            uupl.PreferenceModel(k, likelihood=other, graded_cuts=DEFAULT_CUTS)


def test_graded_cuts_survive_to_json_from_json_and_pickle() -> None:
    cal = uupl.calibrate_graded([0.9, 0.7, 0.5, 0.45, 0.3, 0.2, 0.1, 0.05],
                                [1, 1, 2, 2, 3, 3, 4, 4], 1.0)
    assert cal.cuts != DEFAULT_CUTS
    m = uupl.PreferenceModel(bounds=[[0, 1]], graded_cuts=cal.cuts, graded_width=cal.width)
    m.add([0.1], [0.9], level=1)
    m.add([0.4], [0.6], level=3)
    assert (m.graded_cuts, m.graded_width) == (cal.cuts, cal.width)
    text = m.to_json()
    X = np.linspace(0, 1, 7)[:, None]
    for back in (uupl.PreferenceModel.from_json(text), pickle.loads(pickle.dumps(m))):
        assert (back.graded_cuts, back.graded_width) == (cal.cuts, cal.width)
        assert back.to_json() == text
        np.testing.assert_array_equal(back.predict(X)[0], m.predict(X)[0])
    # the default model's are the default cuts; another likelihood has none
    assert uupl.PreferenceModel(bounds=[[0, 1]]).graded_cuts == DEFAULT_CUTS
    assert uupl.PreferenceModel(bounds=[[0, 1]]).graded_width == DEFAULT_WIDTH
    probit = uupl.PreferenceModel(uupl.RBF(lengthscale=0.3))
    assert probit.graded_cuts is None and probit.graded_width is None
    # the calibration itself pickles, and its dict is JSON
    assert pickle.loads(pickle.dumps(cal)) == cal
    d = json.loads(json.dumps(cal.to_dict()))
    assert d == {"cuts": list(cal.cuts), "width": cal.width, "counts": list(cal.counts),
                 "log_likelihood": cal.log_likelihood}


def test_a_file_with_bad_cuts_or_an_unknown_version_is_refused() -> None:
    m = uupl.PreferenceModel(bounds=[[0, 1]], graded_cuts=(0.9, 0.5, 0.2), graded_width=0.15)
    m.add([0.1], [0.9], level=1)
    f = json.loads(m.to_json())
    assert f["likelihood"] == {"kind": "graded", "cuts": [0.9, 0.5, 0.2], "width": 0.15}
    for bad in ({"cuts": [0.5, 0.9, 0.2]}, {"width": 0.0}, {"cuts": [0.9, 0.5, -0.2]},
                {"width": 50.0}):
        with pytest.raises(uupl.FormatError, match="likelihood"):
            uupl.PreferenceModel.from_json(json.dumps({**f, "likelihood": {**f["likelihood"],
                                                                           **bad}}))
    with pytest.raises(uupl.FormatVersionError):
        uupl.PreferenceModel.from_json(json.dumps({**f, "version": uupl.MODEL_FORMAT_VERSION + 1}))
