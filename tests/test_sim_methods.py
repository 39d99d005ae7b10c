"""Every method key of ``uupl.sim`` runs, and bad arguments raise ValueError."""

from __future__ import annotations

import numpy as np
import pytest

import uupl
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


def test_a_callable_utility_runs_the_same_study_as_the_built_in_task() -> None:
    thermal = sim.Task("thermal")
    kw = {"trials": 2, "queries": 8, "eval_every": 4, "seed": 3}
    answers, r = sim.run_trials("thermal", "uupl", **kw)
    calls = []

    def utility(X: np.ndarray) -> np.ndarray:
        calls.append(X.shape)
        return thermal.reward(X)

    answers_c, r_c = sim.run_trials(utility, "uupl", bounds=thermal.bounds,
                                    grid=thermal.grid(), **kw)
    np.testing.assert_array_equal(answers_c, answers)
    np.testing.assert_array_equal(r_c, r)
    assert calls[0] == (len(thermal.grid()), 1)  # the truth, once, vectorised
    assert len(calls) == 1 + 2 * 2 * 8  # then both options of every query of both trials
    # a SimTask object works like its name
    np.testing.assert_array_equal(sim.run_trials(thermal, "uupl", **kw)[1], r)


def test_return_models_gives_each_trials_final_model() -> None:
    def bowl(X: np.ndarray) -> np.ndarray:
        return -np.sum((X - 0.3) ** 2, axis=1)

    bounds = [[0.0, 1.0], [0.0, 1.0]]
    answers, r, models = sim.run_trials(bowl, "uupl", trials=3, queries=12,
                                        eval_every=6, bounds=bounds, return_models=True)
    assert answers.tolist() == [6.0, 12.0] and len(models) == 3
    g = np.linspace(0.0, 1.0, 64)  # the default grid: floor(4096 ** (1/2)) = 64 per axis
    X = np.array([[a, b] for a in g for b in g])
    for k, m in enumerate(models):
        assert isinstance(m, uupl.PreferenceModel) and len(m.comparisons) == 12
        mean, _ = m.predict(X)
        assert sim.pearson(mean, bowl(X)) == pytest.approx(r[k, -1], abs=1e-12)
    _, _, none = sim.run_trials(bowl, "benavoli", trials=1, queries=3, bounds=bounds,
                                grid_step=8, return_models=True)
    assert none == [None]


def test_callable_utility_errors() -> None:
    bounds = [[0.0, 1.0]]

    def line(X: np.ndarray) -> np.ndarray:
        return X[:, 0]

    with pytest.raises(ValueError, match="needs bounds"):
        sim.run_trials(line, "uupl", trials=1, queries=2)
    with pytest.raises(ValueError, match="lo < hi"):
        sim.run_trials(line, "uupl", trials=1, queries=2, bounds=[[1.0, 0.0]])
    with pytest.raises(ValueError, match="bounds and grid are for a callable"):
        sim.run_trials("thermal", "uupl", trials=1, queries=2, bounds=bounds)
    with pytest.raises(TypeError, match="callable utility"):
        sim.run_trials(42, "uupl", trials=1, queries=2)  # type: ignore[call-overload]
    with pytest.raises(ValueError, match="constant"):
        sim.run_trials(lambda X: np.zeros(len(X)), "uupl", trials=1, queries=2, bounds=bounds)
    with pytest.raises(ValueError, match="finite"):
        sim.run_trials(lambda X: np.full(len(X), np.nan), "uupl", trials=1, queries=2,
                       bounds=bounds)
    with pytest.raises(ValueError, match="one number per row"):
        sim.run_trials(lambda X: X, "uupl", trials=1, queries=2, bounds=[[0.0, 1.0]] * 2)
    with pytest.raises(ValueError, match="columns"):
        sim.run_trials(line, "uupl", trials=1, queries=2, bounds=bounds, grid=np.zeros((4, 2)))
    seen = []

    def flaky(X: np.ndarray) -> np.ndarray:
        seen.append(1)
        if len(seen) > 5:
            raise KeyError("the utility broke")
        return X[:, 0]

    with pytest.raises(KeyError, match="the utility broke"):  # the utility's own error
        sim.run_trials(flaky, "uupl", trials=2, queries=6, bounds=bounds)


def test_close_calls_from_python() -> None:
    tie = sim.SimulatedPerson(10.0, noise=0.05, seed=4, close_calls=0.04)
    side = sim.SimulatedPerson(10.0, noise=0.05, seed=4, close_calls=0.04,
                               close_call="very_uncertain")
    for gap in (0.1, 0.3, 2.0, -0.2, 5.0):
        t, s = tie.answer_or_tie(gap, 0.0), side.answer_or_tie(gap, 0.0)
        close = abs(gap) < 0.4
        assert t[2] == close and not s[2]
        assert t[0] == s[0]  # the same noise draw
        if close:
            assert s[1] == 4
    _, r, models = sim.run_trials("thermal", "uupl-ties", trials=2, queries=10,
                                  close_calls=0.08, return_models=True)
    assert np.all(np.isfinite(r)) and all(m is not None for m in models)
    assert sum(int(m.ties.sum()) for m in models if m is not None) > 0
    with pytest.raises(ValueError, match="cannot take \"no preference\""):
        sim.run_trials("thermal", "uupl", trials=1, queries=4, close_calls=0.08)
    with pytest.raises(ValueError, match="close-call threshold"):
        sim.run_trials("thermal", "uupl-ties", trials=1, queries=4, close_calls=1.5)
    with pytest.raises(ValueError, match="close_call must be"):
        sim.SimulatedPerson(1.0, close_calls=0.1, close_call="maybe")  # type: ignore[arg-type]


def test_calibration_study_reports_the_graded_likelihood_calibrated() -> None:
    cuts = [[0.15, 0.08, 0.03], [0.6, 0.45, 0.25]]
    res = sim.calibration_study(cuts=cuts, trials=1, queries=8)
    assert len(res) == 2
    for r in res:
        for key in ("nu", "uu", "cu", "uu_graded", "cu_graded"):
            assert len(r[key]) == 1 and np.isfinite(r[key][0]) and abs(r[key][0]) <= 1
        c0, c1, c2, w = r["graded_cuts"]
        assert c0 > c1 > c2 > 0 and w > 0
    # the cautious participant's cuts (as fractions of the range) are larger: so are the
    # fitted graded cuts, and in the same ratio within a factor of two
    ratio = res[1]["graded_cuts"][0] / res[0]["graded_cuts"][0]
    assert 0.5 * (0.6 / 0.15) < ratio < 2 * (0.6 / 0.15), ratio
