"""Bad input raises a clear error naming the problem, and never changes the model."""

from __future__ import annotations

import numpy as np
import pytest

import uupl


@pytest.fixture()
def model(kernel: uupl.RBF) -> uupl.PreferenceModel:
    m = uupl.PreferenceModel(kernel)
    m.add([0.0, 0.0], [1.0, 1.0], level=2)
    return m


@pytest.mark.parametrize(
    ("winner", "loser", "level", "match"),
    [
        ([np.nan, 0.0], [1.0, 0.0], 1, "winner contains a non-finite value"),
        ([0.0, 0.0], [np.inf, 0.0], 1, "loser contains a non-finite value"),
        ([0.0], [1.0], 1, "dimension 1, expected 2"),
        ([0.5, 0.5], [0.5, 0.5], 1, "compares a point with itself"),
        ([0.0, 0.0], [1.0, 0.0], 0, "level must lie in 1..=4"),
        ([0.0, 0.0], [1.0, 0.0], 5, "level must lie in 1..=4"),
        ([[0.0, 0.0]], [1.0, 0.0], 1, "winner must be a 1-D array"),
    ],
)
def test_add_rejects(model: uupl.PreferenceModel, winner, loser, level, match) -> None:
    before = model.to_json()
    with pytest.raises(uupl.InvalidInputError, match=match) as info:
        model.add(winner, loser, level=level)
    assert isinstance(info.value, ValueError)
    assert model.to_json() == before


def test_add_many_is_atomic(model: uupl.PreferenceModel) -> None:
    before = model.to_json()
    W = np.array([[0.0, 1.0], [2.0, 2.0]])
    L = np.array([[1.0, 1.0], [2.0, 2.0]])
    with pytest.raises(ValueError, match="comparison 1 compares a point with itself"):
        model.add_many(W, L, [1, 2])
    with pytest.raises(ValueError, match="winners has 2 rows but levels has 1"):
        model.add_many(W, W + 1, [1])
    with pytest.raises(TypeError, match="levels must be an array of integers"):
        model.add_many(W, W + 1, [1, 2.5])
    with pytest.raises(ValueError, match="level.* must lie in 1..=4"):
        model.add_many(W, W + 1, [1, 7])
    with pytest.raises(ValueError, match="shape"):
        model.add_many(np.zeros((2, 2, 2)), np.ones((2, 2, 2)), [1, 1])
    assert model.to_json() == before


def test_type_errors(model: uupl.PreferenceModel) -> None:
    with pytest.raises(TypeError, match="winner"):
        model.add("abc", [1.0, 0.0], level=1)
    with pytest.raises(TypeError, match="X must be an array of real numbers"):
        model.predict(np.array([[1 + 2j, 0]]))
    with pytest.raises(TypeError):
        model.predict([["a", "b"]])
    with pytest.raises(TypeError):
        model.add([0.0, 0.0], [1.0, 0.0], level="high")
    with pytest.raises(TypeError):
        uupl.PreferenceModel("not a kernel")


def test_prediction_and_query_errors(model: uupl.PreferenceModel) -> None:
    with pytest.raises(ValueError, match="dimension 3, expected 2"):
        model.predict(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        model.predict(np.array([[0.0, np.nan]]))
    with pytest.raises(ValueError, match="lo = 1.0, hi = 1.0"):
        model.next_query(np.array([[0.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="lo = 2.0, hi = 1.0"):
        model.next_query(np.array([[0.0, 1.0], [2.0, 1.0]]))
    with pytest.raises(ValueError, match="shape"):
        model.next_query(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="has no bounds"):
        model.next_query()
    with pytest.raises(ValueError, match="at most one of"):
        model.next_query(np.zeros((2, 2)), candidates=(np.zeros((1, 2)), np.zeros((1, 2))))
    with pytest.raises(ValueError, match='goal: must be "learn", "information_gain" or "best"'):
        model.next_query(np.array([[0.0, 1.0], [0.0, 1.0]]), goal="maximise")
    with pytest.raises(ValueError, match="candidates is empty"):
        model.next_query(candidates=(np.zeros((0, 2)), np.zeros((0, 2))))
    with pytest.raises(ValueError, match="XB has 2 rows but XA has 3"):
        model.information_gain(np.zeros((3, 2)), np.zeros((2, 2)))
    pair = (np.zeros((1, 2)), np.ones((1, 2)))
    for measure in (model.expected_variance_reduction, model.predictive_information):
        with pytest.raises(ValueError, match="reference is empty"):
            measure(*pair, np.zeros((0, 2)))
        with pytest.raises(ValueError, match="dimension 3, expected 2"):
            measure(*pair, np.zeros((4, 3)))
        with pytest.raises(ValueError, match="non-finite"):
            measure(*pair, np.array([[0.0, np.inf]]))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"gamma": 0.0}, "gamma must be positive"),
        ({"gamma": -1.0}, "gamma must be positive"),
        ({"gamma": float("nan")}, "gamma must be positive"),
        ({"lengthscale": 0.0}, "lengthscale must be positive"),
        ({"gamma": 1.0, "variance": 0.0}, "variance must be positive"),
        ({"gamma": [1.0, -2.0]}, "gamma must be positive"),
        ({"gamma": 1.0, "lengthscale": 1.0}, "at most one of"),
    ],
)
def test_bad_hyperparameters(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        uupl.RBF(**kwargs)


def test_bad_levels_and_gmm(kernel: uupl.RBF) -> None:
    with pytest.raises(ValueError, match="4 entries"):
        uupl.UncertaintyLevels([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="positive"):
        uupl.UncertaintyLevels([1.0, 2.0, 0.0, 3.0])
    with pytest.raises(ValueError, match="w1 > w2 > w3 > w4 > 0"):
        uupl.GmmScaling([1.0, 1.0, 0.5, 0.2])
    with pytest.raises(ValueError, match="gmm width"):
        uupl.GmmScaling(width=-1.0)
    with pytest.raises(ValueError, match="unknown level design"):
        uupl.UncertaintyLevels.design(kernel, branch="sideways")
    with pytest.raises(ValueError, match="fractions"):
        uupl.UncertaintyLevels.design(kernel, fractions=[1.0, 0.5, 0.7, 0.1])
    with pytest.raises(ValueError, match="tolerance"):
        uupl.PreferenceModel(kernel, tolerance=0.0)
    with pytest.raises(ValueError, match="at most one"):
        uupl.PreferenceModel(kernel, acquisition_u=1.0, acquisition_level=2)
    with pytest.raises(ValueError, match="level.* must lie in 1..=4"):
        uupl.PreferenceModel(kernel, acquisition_level=9)


def test_not_converged_changes_nothing(kernel: uupl.RBF) -> None:
    m = uupl.PreferenceModel(kernel, levels=uupl.UncertaintyLevels([0.05, 0.1, 0.2, 0.4]),
                             tolerance=1e-12, max_iterations=1)
    before = m.to_json()
    W, L = np.arange(4.0)[:, None], np.arange(1.0, 5.0)[:, None]
    with pytest.raises(uupl.NotConvergedError) as info:
        m.add_many(W, L, [1, 1, 1, 1])
    assert info.value.iterations >= 1 and info.value.residual > 1e-12
    assert isinstance(info.value, RuntimeError)
    assert len(m) == 0 and m.to_json() == before
    m.fit(max_iterations=100)
    m.add_many(W, L, [1, 1, 1, 1])
    assert m.fit_report["converged"] and len(m) == 4
    m.predict(np.zeros((1, 1)))


@pytest.mark.parametrize(
    ("call", "exc", "match"),
    [
        (lambda m: m.add([0.0, 0.0], [1.0, 1.0], level=2**63), ValueError,
         "level must lie in 1..=4"),
        (lambda m: m.add([0.0, 0.0], [1.0, 1.0], level=True), TypeError, "not a bool"),
        (lambda m: m.add([0.0, 0.0], [1.0, 1.0], level=2.0), TypeError, "must be an integer"),
        (lambda m: m.add_many([[0.0, 0.0]], [[1.0, 1.0]], [2.0]), TypeError, "integers"),
        (lambda m: m.add_many([[0.0, 0.0]], [[1.0, 1.0]], [True]), TypeError, "integers"),
        (lambda m: m.add_many([[0.0, 0.0]], [[1.0, 1.0]], [2**70]), TypeError, "integers"),
        (lambda m: m.next_query([[-1, 1], [-1, 1]], seed=-1), ValueError, "seed must lie in 0..="),
        (lambda m: m.next_query([[-1, 1], [-1, 1]], seed=2**64), ValueError, "seed must lie"),
        (lambda m: m.next_query([[-1, 1], [-1, 1]], seed=True), TypeError, "not a bool"),
        (lambda m: m.fit(max_iterations=-1), ValueError, "max_iterations must lie in 1..="),
        (lambda m: m.fit(max_iterations=0), ValueError, "max_iterations must lie in 1..="),
        (lambda m: m.fit(max_iterations=True), TypeError, "not a bool"),
        (lambda m: m.set_levels(uupl.UncertaintyLevels([1e-200] * 4)), ValueError,
         "prior standard deviations"),
    ],
)
def test_integers_and_bools_follow_one_rule(model: uupl.PreferenceModel, call, exc,
                                            match) -> None:
    """Out-of-range integers are InvalidInputError naming the argument and its range,
    bool is refused wherever a number is expected, and nothing changes."""
    before = model.to_json()
    with pytest.raises(exc, match=match) as info:
        call(model)
    if exc is ValueError:
        assert isinstance(info.value, uupl.InvalidInputError)
    assert model.to_json() == before


def test_constructor_checks_arguments(kernel: uupl.RBF) -> None:
    for kwargs in ({"max_iterations": -1}, {"max_iterations": 2**70}):
        with pytest.raises(uupl.InvalidInputError, match="max_iterations"):
            uupl.PreferenceModel(kernel, **kwargs)
    with pytest.raises(TypeError, match="bool"):
        uupl.PreferenceModel(kernel, acquisition_level=True)
    with pytest.raises(uupl.InvalidInputError, match="prior standard deviations"):
        uupl.PreferenceModel(kernel, levels=uupl.UncertaintyLevels([1e-200] * 4))
    with pytest.raises(uupl.InvalidInputError, match="prior standard deviations"):
        # a reference pair so close that the designed scales fall below the range (the
        # design is in lengthscales, so RBF(lengthscale=1e6) alone no longer does this)
        uupl.UncertaintyLevels.design(uupl.RBF(lengthscale=1e6), reference_sq_dist=1e-14)


@pytest.mark.parametrize(
    ("call", "exc", "arg"),
    [
        (lambda: uupl.AdaptiveStop(initial=-1), uupl.InvalidInputError, "initial"),
        (lambda: uupl.AdaptiveStop(batch=True), TypeError, "batch"),
        (lambda: uupl.AdaptiveStop.probe_box([[0.0, 1.0]], seed=-1), uupl.InvalidInputError,
         "seed"),
        (lambda: uupl.AdaptiveStop.probe_box([[0.0, 1.0]], seed=2**64), uupl.InvalidInputError,
         "seed"),
        (lambda: uupl.AdaptiveStop.probe_box([[0.0, 1.0]], n=2.0), TypeError, "n"),
        (lambda: uupl.sim.run_trials("thermal", "uupl", trials=True), TypeError, "trials"),
        (lambda: uupl.sim.run_trials("thermal", "uupl", seed=-1), uupl.InvalidInputError, "seed"),
        (lambda: uupl.robot.delivery_trial(queries=-5), uupl.InvalidInputError, "queries"),
    ],
)
def test_every_integer_argument_follows_the_same_rule(call, exc, arg) -> None:
    """Counts and seeds across the package: out of range is InvalidInputError, bool and
    float are TypeError, and the error names the argument (as a note)."""
    with pytest.raises(exc) as info:
        call()
    assert any(arg in n for n in getattr(info.value, "__notes__", [])), info.value
