"""One argument rule for the whole public API, checked from a table.

Every public constructor, setter and method is listed below with the kind of each of
its arguments; hypothesis draws values that are wrong for the kind (a ``bool`` where a
number is expected, an integer beyond range, an unknown option string, a NaN point, a
wrong shape, ...) and the call must raise a documented error (``TypeError``, or
``uupl.InvalidInputError``, a ``ValueError``) and, on a model, change nothing. A new
public entry point belongs in the table; ``test_the_table_covers_the_public_api`` fails
until it is there.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import uupl
from uupl import robot, sim

EXAMPLES = int(os.environ.get("UUPL_FUZZ_EXAMPLES", "300")) // 6 or 1
ARGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
DOCUMENTED = (TypeError, uupl.InvalidInputError)

# ----- wrong values, by argument kind ---------------------------------------------------

_huge_ints = st.integers(min_value=2**1024, max_value=2**1100)
_not_numbers = st.one_of(st.text(max_size=4), st.complex_numbers(allow_nan=False).filter(
    lambda z: z.imag != 0), st.lists(st.floats(0, 1), min_size=2, max_size=3), st.just(object()),
    st.just({"a": 1}))
_bools = st.sampled_from([True, False, np.bool_(True), np.bool_(False)])
K0 = uupl.RBF(gamma=1.0)
SPACE = uupl.Space([{"name": "x", "kind": "continuous", "bounds": [0.0, 1.0]},
                    {"name": "c", "kind": "categorical", "choices": ["a", "b", "c"]}])

BAD: dict[str, st.SearchStrategy[Any]] = {
    # a real number that may be any float: bools, strings, containers, ints beyond float range
    "real": st.one_of(_bools, _huge_ints, _not_numbers),
    # a real number that must be finite (and usually positive)
    "finite": st.one_of(_bools, _huge_ints, _not_numbers,
                        st.sampled_from([math.nan, math.inf, -math.inf])),
    # a width: a finite positive number, or a sequence of them (ARD)
    "width": st.one_of(_bools, _huge_ints, st.text(max_size=4), st.just(object()),
                       st.sampled_from([math.nan, math.inf, -1.0, 0.0, [True, False],
                                        [math.nan, 1.0], [1.0, -2.0], [], "ab", 1j])),
    # an integer count, seed or index: bools, floats, negatives, beyond 2**64, strings
    "count": st.one_of(_bools, st.floats(0.5, 9.5).filter(lambda x: x != int(x)),
                       st.integers(max_value=-1), st.integers(min_value=2**64),
                       st.text(max_size=3), st.sampled_from([2.0, np.float64(3.0)])),
    "level": st.one_of(_bools, st.integers(max_value=0), st.integers(min_value=5),
                       st.sampled_from([2.0, "1", np.float32(1.0), 2**70])),
    # an option string: unknown names, and values that are not strings
    "option": st.one_of(st.text(min_size=1, max_size=8).filter(
        lambda s: s not in OPTION_NAMES), st.integers(), st.floats(allow_nan=False)),
    # the text of a model file that is not one, or not text at all
    "json_text": st.one_of(st.text(max_size=8).map(lambda s: "{" + s), st.integers(),
                           st.floats(allow_nan=False), st.binary(max_size=4)),
    # a flag: anything that is not a bool
    "flag": st.one_of(st.integers(2, 9), st.text(max_size=3), st.floats(allow_nan=False),
                      st.just([True])),
    # an array of points in 2-D: NaN/inf, wrong dimension or rank, strings, complex, bools
    "points": st.one_of(
        st.sampled_from([np.full((2, 2), np.nan), np.array([[0.0, np.inf]]), np.zeros((2, 3)),
                         np.zeros((2, 2, 2)), np.array([["a", "b"]]), np.array([[1j, 0]]),
                         np.array([[True, False]]), "points", 3.0]),
        st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=3, max_size=3).map(
            lambda v: np.array([v]))),
    # one 2-D point
    "point": st.sampled_from([np.array([np.nan, 0.0]), np.array([0.0, np.inf]), np.zeros(3),
                              np.zeros((2, 2)), np.array([True, False]), "xy", [1j, 0.0],
                              np.zeros(0)]),
    # a (d, 2) box for a 2-D model
    "bounds": st.sampled_from([np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([[0.0, 1.0]] * 3),
                               np.array([[0.0, np.inf], [0.0, 1.0]]), np.zeros((2, 3)),
                               np.array([[0.0, np.nan], [0.0, 1.0]]), "box",
                               np.array([[True, False], [False, True]]),
                               np.array([[-1e308, 1e308], [0.0, 1.0]])]),
    # a vector of reals of a fixed length (levels' u, GMM weights, cuts, ...)
    "vector": st.sampled_from([np.array([np.nan, 1.0, 1.0, 1.0]), [True, False, True, False],
                               "uuuu", [1.0], np.zeros((2, 2)), [1j, 1, 1, 1]]),
    # a vector the function reads NaN in (as "unknown"): only types and shapes are wrong
    "values": st.sampled_from([[True, False, True, False], "uuuu", np.zeros((2, 2)),
                               [1j, 1, 1, 1], np.array([["a"], ["b"]]), 7]),
    # a box of a new object (any dimension): reversed, infinite, NaN, too wide, not numbers
    "box": st.sampled_from([np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([[0.0, np.inf]]),
                            np.array([[0.0, np.nan]]), np.zeros((2, 3)), "box", np.zeros((0, 2)),
                            np.array([[True, False]]), np.array([[-1e308, 1e308]])]),
    # a cost grid: NaN or negative cells, wrong rank, not numbers
    "grid": st.sampled_from([np.array([[np.nan, 1.0], [1.0, 1.0]]), -np.ones((3, 3)), np.ones(4),
                             np.ones((2, 2, 2)), np.array([["a", "b"]]), np.zeros((0, 0))]),
    "kernel": st.sampled_from(["rbf", 1.0, uupl.UncertaintyLevels([1.0] * 4)]),
    "levels_object": st.sampled_from(["designed", 1.0, [1.0] * 4, uupl.RBF(gamma=1.0)]),
    "model": st.sampled_from([None, "model", uupl.RBF(gamma=1.0)]),
    # a Space's declaration: not a list of dicts, or a feature declared wrongly
    "features": st.sampled_from([
        "speed", 3.0, None, [], [["a", "binary"]], [{"name": "a", "kind": "switch"}],
        [{"kind": "binary"}], [{"name": 3, "kind": "binary"}],
        [{"name": "k", "kind": "integer", "bounds": [5, 2]}],
        [{"name": "k", "kind": "integer", "bounds": [0.5, 2]}],
        [{"name": "x", "kind": "continuous", "bounds": [math.nan, 1.0]}],
        [{"name": "c", "kind": "categorical", "choices": []}],
        [{"name": "c", "kind": "categorical", "choices": ["a", "a"]}],
        [{"name": "a", "kind": "binary"}, {"name": "a", "kind": "binary"}],
        [{"name": "a", "kind": "binary", "labels": ["off"]}]]),
    # not a point of SPACE (x continuous in [0, 1], c one of a, b, c), as values or coordinates
    "space_point": st.sampled_from([
        ["x"], [0.5, "d"], [2.0, "a"], [0.5, 1.5], [math.nan, "a"], [True, "a"], [0.5, None],
        {"x": 0.5}, {"x": 0.5, "c": "a", "z": 1}, "ab", 3.0, [0.5, "a", "b"]]),
    "space_object": st.sampled_from(["space", 1.0, [{"name": "a", "kind": "binary"}], K0]),
}

OPTION_NAMES = {
    "auto", "pair", "point", "sparse", "fit", "fixed", "ep", "laplace", "learn", "best",
    "information_gain", "rising", "decreasing", "probit", "logistic", "ordered_probit",
    "graded", "tie", "very_uncertain", "library", "paper", "a", "b", "nu", "uu", "cu",
    "thermal", "tabletop", "driving", "mean", "confident", *sim.METHODS,
}

# ----- the API, one row per argument ----------------------------------------------------


def _model() -> uupl.PreferenceModel:
    m = uupl.PreferenceModel(uupl.RBF(gamma=0.5), bounds=[[0, 1], [0, 1]])
    m.add([0.1, 0.2], [0.8, 0.9], level=1)
    m.add([0.5, 0.5], [0.2, 0.7], level=3)
    return m


def _xy() -> tuple[np.ndarray, np.ndarray]:
    return np.array([[0.1, 0.1], [0.4, 0.9]]), np.array([[0.9, 0.2], [0.3, 0.3]])


def _people() -> list[uupl.PreferenceModel]:
    """Two earlier participants' models (2-D, a few answers each), for Population rows."""
    people = []
    for shift in (0.0, 0.1):
        m = uupl.PreferenceModel(bounds=[[0, 1], [0, 1]])
        m.add([0.2 + shift, 0.3], [0.8, 0.9], level=1)
        m.add([0.5, 0.5 + shift], [0.1, 0.9], level=2)
        people.append(m)
    return people


K = uupl.RBF(gamma=0.5)
X2 = np.array([[0.1, 0.2], [0.3, 0.4]])
MODEL_ROWS: list[tuple[str, str, Callable[[uupl.PreferenceModel, Any], Any]]] = [
    ("add.winner", "point", lambda m, v: m.add(v, [0.3, 0.3], level=1)),
    ("add.loser", "point", lambda m, v: m.add([0.3, 0.3], v, level=1)),
    ("add.level", "level", lambda m, v: m.add([0.3, 0.3], [0.6, 0.6], level=v)),
    ("add.tie", "flag", lambda m, v: m.add([0.3, 0.3], [0.6, 0.6], level=1, tie=v)),
    ("add_many.winners", "points", lambda m, v: m.add_many(v, X2, [1, 2])),
    ("add_many.losers", "points", lambda m, v: m.add_many(X2[::-1] + 0.5, v, [1, 2])),
    ("add_many.levels", "vector", lambda m, v: m.add_many(X2, X2 + 0.5, v)),
    ("add_many.ties", "vector", lambda m, v: m.add_many(X2, X2 + 0.5, [1, 2], ties=v)),
    ("predict.X", "points", lambda m, v: m.predict(v)),
    ("predict.unified", "flag", lambda m, v: m.predict(X2, unified=v)),
    ("predict_mean.X", "points", lambda m, v: m.predict_mean(v)),
    ("predict_cov.X", "points", lambda m, v: m.predict_cov(v)),
    ("predict_cov.unified", "flag", lambda m, v: m.predict_cov(X2, unified=v)),
    ("predict_pair.xa", "point", lambda m, v: m.predict_pair(v, [0.2, 0.2])),
    ("predict_pair.xb", "point", lambda m, v: m.predict_pair([0.2, 0.2], v)),
    ("gmm_factor.X", "points", lambda m, v: m.gmm_factor(v)),
    ("information_gain.XA", "points", lambda m, v: m.information_gain(v, X2)),
    ("information_gain.XB", "points", lambda m, v: m.information_gain(X2, v)),
    ("expected_best_utility.XA", "points", lambda m, v: m.expected_best_utility(v, X2)),
    ("predictive_information.reference", "points",
     lambda m, v: m.predictive_information(*_xy(), v)),
    ("expected_variance_reduction.XB", "points",
     lambda m, v: m.expected_variance_reduction(_xy()[0], v, X2)),
    ("expected_variance_reduction.reference", "points",
     lambda m, v: m.expected_variance_reduction(*_xy(), v)),
    ("next_query.bounds", "bounds", lambda m, v: m.next_query(v)),
    ("next_query.seed", "count", lambda m, v: m.next_query(seed=v)),
    ("next_query.goal", "option", lambda m, v: m.next_query(goal=v)),
    ("next_query.candidates", "points", lambda m, v: m.next_query(candidates=(v, X2))),
    ("best_candidate.XA", "points", lambda m, v: m.best_candidate(v, X2)),
    ("best.goal", "option", lambda m, v: m.best(goal=v)),
    ("best.seed", "count", lambda m, v: m.best(seed=v)),
    ("best.bounds", "bounds", lambda m, v: m.best(bounds=v)),
    ("best.candidates", "points", lambda m, v: m.best(candidates=v)),
    ("best_candidate.goal", "option", lambda m, v: m.best_candidate(*_xy(), goal=v)),
    ("fit.max_iterations", "count", lambda m, v: m.fit(max_iterations=v)),
    ("set_levels.levels", "levels_object", lambda m, v: m.set_levels(v)),
    ("log_evidence.approximation", "option", lambda m, v: m.log_evidence(approximation=v)),
    ("log_evidence_gradient.approximation", "option",
     lambda m, v: m.log_evidence_gradient(approximation=v)),
    ("acquisition_hypotheses.goal", "option", lambda m, v: m.acquisition_hypotheses(goal=v)),
    ("answer_noise=", "finite", lambda m, v: setattr(m, "answer_noise", v)),
    ("hyperparameters=", "count", lambda m, v: setattr(m, "hyperparameters", v)),
    ("AdaptiveStop.variance_drop.points", "points",
     lambda m, v: uupl.AdaptiveStop.variance_drop(m, v)),
    ("ActiveLoop.propose.q", "count", lambda m, v: uupl.ActiveLoop([[0, 1], [0, 1]]).propose(m, v)),
    ("ActiveLoop.record.a", "point",
     lambda m, v: uupl.ActiveLoop.record(m, v, [0.2, 0.2], "a", 1)),
    ("ActiveLoop.record.choice", "option",
     lambda m, v: uupl.ActiveLoop.record(m, [0.3, 0.2], [0.2, 0.2], v, 1)),
    ("ActiveLoop.record.level", "level",
     lambda m, v: uupl.ActiveLoop.record(m, [0.3, 0.2], [0.2, 0.2], "a", v)),
]

CAL_GAPS, CAL_LEVELS = np.array([0.9, 0.5, 0.2, 0.05]), np.array([1, 2, 3, 4])
TASK = sim.Task("thermal")
ROWS: list[tuple[str, str, Callable[[Any], Any]]] = [
    ("RBF.gamma", "width", lambda v: uupl.RBF(gamma=v)),
    ("RBF.lengthscale", "width", lambda v: uupl.RBF(lengthscale=v)),
    ("RBF.variance", "finite", lambda v: uupl.RBF(gamma=1.0, variance=v)),
    ("RBF.__call__.X", "points", lambda v: uupl.RBF(lengthscale=[1.0, 2.0])(v, X2)),
    ("Matern.nu", "finite", lambda v: uupl.Matern(nu=v)),
    ("Matern.lengthscale", "width", lambda v: uupl.Matern(lengthscale=v)),
    ("Matern.variance", "finite", lambda v: uupl.Matern(lengthscale=1.0, variance=v)),
    ("UncertaintyLevels.u", "vector", lambda v: uupl.UncertaintyLevels(v)),
    ("UncertaintyLevels.constant.u", "finite", lambda v: uupl.UncertaintyLevels.constant(v)),
    ("UncertaintyLevels.design.kernel", "kernel", lambda v: uupl.UncertaintyLevels.design(v)),
    ("UncertaintyLevels.design.branch", "option",
     lambda v: uupl.UncertaintyLevels.design(K, branch=v)),
    ("UncertaintyLevels.design.fractions", "vector",
     lambda v: uupl.UncertaintyLevels.design(K, fractions=v)),
    ("UncertaintyLevels.design.reference_sq_dist", "finite",
     lambda v: uupl.UncertaintyLevels.design(K, reference_sq_dist=v)),
    ("GmmScaling.weights", "vector", lambda v: uupl.GmmScaling(weights=v)),
    ("GmmScaling.width", "finite", lambda v: uupl.GmmScaling(width=v)),
    ("calibrate.gaps", "vector", lambda v: uupl.calibrate(v, CAL_LEVELS, 1.0, kernel=K)),
    ("calibrate.levels", "vector", lambda v: uupl.calibrate(CAL_GAPS, v, 1.0, kernel=K)),
    ("calibrate.f_range", "finite", lambda v: uupl.calibrate(CAL_GAPS, CAL_LEVELS, v, kernel=K)),
    ("calibrate.kernel", "kernel", lambda v: uupl.calibrate(CAL_GAPS, CAL_LEVELS, 1.0, kernel=v)),
    ("calibrate.branch", "option",
     lambda v: uupl.calibrate(CAL_GAPS, CAL_LEVELS, 1.0, kernel=K, branch=v)),
    ("calibrate_graded.gaps", "vector", lambda v: uupl.calibrate_graded(v, CAL_LEVELS, 1.0)),
    ("calibrate_graded.levels", "vector", lambda v: uupl.calibrate_graded(CAL_GAPS, v, 1.0)),
    ("calibrate_graded.f_range", "finite",
     lambda v: uupl.calibrate_graded(CAL_GAPS, CAL_LEVELS, v)),
    ("delta_f_lap.u", "finite", lambda v: uupl.delta_f_lap(v, 0.5)),
    ("delta_f_lap.k12", "finite", lambda v: uupl.delta_f_lap(0.5, v)),
    ("delta_f_lap.variance", "finite", lambda v: uupl.delta_f_lap(0.5, 0.5, variance=v)),
    ("AdaptiveStop.initial", "count", lambda v: uupl.AdaptiveStop(initial=v)),
    ("AdaptiveStop.threshold", "finite", lambda v: uupl.AdaptiveStop(threshold=v)),
    ("AdaptiveStop.max_queries", "count", lambda v: uupl.AdaptiveStop(max_queries=v)),
    ("AdaptiveStop.probe_box.bounds", "box", lambda v: uupl.AdaptiveStop.probe_box(v)),
    ("AdaptiveStop.probe_box.n", "count", lambda v: uupl.AdaptiveStop.probe_box([[0, 1]], n=v)),
    ("AdaptiveStop.should_ask_more.n_answers", "count",
     lambda v: uupl.AdaptiveStop().should_ask_more(v, 0.1)),
    ("AdaptiveStop.should_ask_more.drop", "real",
     lambda v: uupl.AdaptiveStop().should_ask_more(3, v)),
    ("PreferenceModel.kernel", "kernel", lambda v: uupl.PreferenceModel(v, bounds=[[0, 1]])),
    ("PreferenceModel.levels", "levels_object", lambda v: uupl.PreferenceModel(K, levels=v)),
    ("PreferenceModel.bounds", "box", lambda v: uupl.PreferenceModel(bounds=v)),
    ("PreferenceModel.hyperparameters", "count",
     lambda v: uupl.PreferenceModel(K, hyperparameters=v)),
    ("PreferenceModel.initial_random", "count",
     lambda v: uupl.PreferenceModel(K, initial_random=v)),
    ("PreferenceModel.acquisition_u", "finite", lambda v: uupl.PreferenceModel(K, acquisition_u=v)),
    ("PreferenceModel.acquisition_level", "level",
     lambda v: uupl.PreferenceModel(K, acquisition_level=v)),
    ("PreferenceModel.tolerance", "finite", lambda v: uupl.PreferenceModel(K, tolerance=v)),
    ("PreferenceModel.max_iterations", "count",
     lambda v: uupl.PreferenceModel(K, max_iterations=v)),
    ("PreferenceModel.likelihood", "option", lambda v: uupl.PreferenceModel(K, likelihood=v)),
    ("PreferenceModel.tie_band", "finite",
     lambda v: uupl.PreferenceModel(K, likelihood="ordered_probit", tie_band=v)),
    ("PreferenceModel.graded_cuts", "vector",
     lambda v: uupl.PreferenceModel(K, likelihood="graded", graded_cuts=v)),
    ("PreferenceModel.graded_width", "finite",
     lambda v: uupl.PreferenceModel(bounds=[[0, 1]], graded_width=v)),
    ("PreferenceModel.solver", "option", lambda v: uupl.PreferenceModel(K, solver=v)),
    ("PreferenceModel.inducing", "count", lambda v: uupl.PreferenceModel(K, inducing=v)),
    ("PreferenceModel.answer_noise", "finite", lambda v: uupl.PreferenceModel(K, answer_noise=v)),
    ("PreferenceModel.variance", "option", lambda v: uupl.PreferenceModel(K, variance=v)),
    # a str not starting with "{" is a path (OSError when missing: tests/test_serialization.py)
    ("PreferenceModel.from_json", "json_text", lambda v: uupl.PreferenceModel.from_json(v)),
    ("PreferenceModel.space", "space_object", lambda v: uupl.PreferenceModel(space=v)),
    ("PreferenceModel.add.winner (space)", "space_point",
     lambda v: uupl.PreferenceModel(space=SPACE).add(v, [0.2, "b"], level=1)),
    ("Space.features", "features", lambda v: uupl.Space(v)),
    ("Space.encode.values", "space_point", lambda v: SPACE.encode(v)),
    ("Space.decode.x", "point", lambda v: SPACE.decode(v)),
    ("Space.check.x", "point", lambda v: SPACE.check(v)),
    ("Space.from_json", "option", lambda v: uupl.Space.from_json(v)),
    ("Population.from_models.models", "model", lambda v: uupl.Population.from_models(v)),
    ("Population.from_models.inducing", "count",
     lambda v: uupl.Population.from_models(_people(), inducing=v)),
    ("Population.from_models.fit", "flag", lambda v: uupl.Population.from_models(_people(), fit=v)),
    ("Population.from_models.split", "finite",
     lambda v: uupl.Population.from_models(_people(), split=v)),
    ("PreferenceModel.population", "option",
     lambda v: uupl.PreferenceModel(bounds=[[0, 1], [0, 1]], population=v)),
    ("ActiveLoop.bounds", "box", lambda v: uupl.ActiveLoop(v)),
    ("ActiveLoop.policy", "option", lambda v: uupl.ActiveLoop([[0, 1]], policy=v)),
    ("ActiveLoop.seed", "count", lambda v: uupl.ActiveLoop([[0, 1]], seed=v)),
    ("ActiveLoop.query_seed.q", "count", lambda v: uupl.ActiveLoop([[0, 1]]).query_seed(v)),
    ("sim.Task.name", "option", lambda v: sim.Task(v)),
    ("sim.Task.reward.X", "points", lambda v: sim.Task("tabletop").reward(v)),
    ("sim.SimulatedPerson.reward_range", "finite", lambda v: sim.SimulatedPerson(v)),
    ("sim.SimulatedPerson.cuts", "vector", lambda v: sim.SimulatedPerson(1.0, cuts=v)),
    ("sim.SimulatedPerson.noise", "finite", lambda v: sim.SimulatedPerson(1.0, noise=v)),
    ("sim.SimulatedPerson.seed", "count", lambda v: sim.SimulatedPerson(1.0, seed=v)),
    ("sim.SimulatedPerson.close_calls", "finite",
     lambda v: sim.SimulatedPerson(1.0, close_calls=v)),
    ("sim.SimulatedPerson.close_call", "option",
     lambda v: sim.SimulatedPerson(1.0, close_calls=0.1, close_call=v)),
    ("sim.SimulatedPerson.answer.ra", "real", lambda v: sim.SimulatedPerson(1.0).answer(v, 0.5)),
    ("sim.SimulatedPerson.answer_or_tie.rb", "real",
     lambda v: sim.SimulatedPerson(1.0).answer_or_tie(0.5, v)),
    ("sim.SimulatedPerson.level_for.gap", "real", lambda v: sim.SimulatedPerson(1.0).level_for(v)),
    ("sim.pearson.a", "vector", lambda v: sim.pearson(v, np.arange(4.0))),
    ("sim.run_trials.task", "option", lambda v: sim.run_trials(v, "uupl", trials=1, queries=1)),
    ("sim.run_trials.method", "option",
     lambda v: sim.run_trials("thermal", v, trials=1, queries=1)),
    ("sim.run_trials.trials", "count", lambda v: sim.run_trials("thermal", "uupl", trials=v)),
    ("sim.run_trials.queries", "count",
     lambda v: sim.run_trials("thermal", "uupl", trials=1, queries=v)),
    ("sim.run_trials.eval_every", "count",
     lambda v: sim.run_trials("thermal", "uupl", trials=1, queries=1, eval_every=v)),
    ("sim.run_trials.seed", "count",
     lambda v: sim.run_trials("thermal", "uupl", trials=1, queries=1, seed=v)),
    ("sim.run_trials.noise", "finite",
     lambda v: sim.run_trials("thermal", "uupl", trials=1, queries=1, noise=v)),
    ("sim.run_trials.grid_step", "count",
     lambda v: sim.run_trials("thermal", "uupl", trials=1, queries=1, grid_step=v)),
    ("sim.run_trials.close_calls", "finite",
     lambda v: sim.run_trials("thermal", "uupl", trials=1, queries=1, close_calls=v)),
    ("sim.run_trials.return_models", "flag",
     lambda v: sim.run_trials("thermal", "uupl", trials=1, queries=1, return_models=v)),
    ("sim.run_loop.queries", "count",
     lambda v: sim.run_loop(uupl.PreferenceModel(K), TASK, sim.SimulatedPerson(1.0), v)),
    ("sim.run_loop.policy", "option",
     lambda v: sim.run_loop(uupl.PreferenceModel(K), TASK, sim.SimulatedPerson(1.0), 1, policy=v)),
    ("sim.run_loop.model", "model",
     lambda v: sim.run_loop(v, TASK, sim.SimulatedPerson(1.0), 1)),
    ("sim.learned_function.X", "points", lambda v: sim.learned_function("tabletop", "uupl", v)),
    ("sim.learned_function.method", "option",
     lambda v: sim.learned_function("thermal", v, np.zeros((1, 1)))),
    ("sim.calibration_study.cuts", "vector", lambda v: sim.calibration_study(cuts=[v])),
    ("sim.calibration_study.trials", "count", lambda v: sim.calibration_study(trials=v)),
    ("robot.astar.cost", "grid",
     lambda v: robot.astar(v, [[0, 1], [0, 1]], [0.1, 0.1], [0.9, 0.9])),
    ("robot.astar.start", "point",
     lambda v: robot.astar(np.ones((4, 4)), [[0, 1], [0, 1]], v, [0.9, 0.9])),
    ("robot.astar.length_weight", "finite",
     lambda v: robot.astar(np.ones((4, 4)), [[0, 1], [0, 1]], [0.1, 0.1], [0.9, 0.9],
                           length_weight=v)),
    ("robot.speed_map.std", "values", lambda v: robot.speed_map(v, np.ones(4))),
    ("robot.speed_map.min", "finite", lambda v: robot.speed_map(np.ones(2), np.ones(2), min=v)),
    ("robot.delivery_trial.learner", "option", lambda v: robot.delivery_trial(v, queries=1)),
    ("robot.delivery_trial.queries", "count", lambda v: robot.delivery_trial("cu", queries=v)),
    ("robot.delivery_trial.cuts", "vector",
     lambda v: robot.delivery_trial("cu", queries=1, cuts=v)),
    ("robot.apple_rollout.speed", "finite", lambda v: robot.apple_rollout(1.0, 0.3, v)),
    ("robot.apple_scene.route", "finite", lambda v: robot.apple_scene(route=v)),
    ("robot.apple_study.threshold", "finite",
     lambda v: robot.apple_study(trials=1, queries=1, threshold=v)),
    ("robot.apple_study.grid_side", "count",
     lambda v: robot.apple_study(trials=1, queries=1, grid_side=v)),
    ("robot.apple_study.participants", "vector",
     lambda v: robot.apple_study(trials=1, queries=1, participants=[v])),
    ("robot.plot_apple.trajectory", "finite",
     lambda v: robot.plot_apple({"route": 1.0, "clearance": v, "speed": 0.3}, "/dev/null")),
    ("robot.delivery_study.learners", "option",
     lambda v: robot.delivery_study(learners=[v], queries=1, trials=1)),
]


def _raises_documented(call: Callable[[], Any], name: str, value: Any) -> None:
    try:
        call()
    except DOCUMENTED:
        return
    except BaseException as e:  # noqa: BLE001 - the point is to see every other kind
        pytest.fail(f"{name}({value!r}) raised {type(e).__name__}: {e}")
    pytest.fail(f"{name}({value!r}) did not raise")


@pytest.mark.parametrize(("name", "kind", "call"), ROWS, ids=[r[0] for r in ROWS])
@ARGS
@given(data=st.data())
def test_a_wrong_argument_gets_a_documented_error(name: str, kind: str, call: Any,
                                                  data: st.DataObject) -> None:
    value = data.draw(BAD[kind], label=kind)
    _raises_documented(lambda: call(value), name, value)


@pytest.mark.parametrize(("name", "kind", "call"), MODEL_ROWS, ids=[r[0] for r in MODEL_ROWS])
@ARGS
@given(data=st.data())
def test_a_wrong_argument_changes_no_model(name: str, kind: str, call: Any,
                                           data: st.DataObject) -> None:
    m = _model()
    before = m.to_json()
    value = data.draw(BAD[kind], label=kind)
    _raises_documented(lambda: call(m, value), name, value)
    assert m.to_json() == before, f"{name}({value!r}) changed the model"
    assert m.points.shape == (len(m.points), 2)


def _public_callables() -> set[str]:
    """``uupl``, ``uupl.sim`` and ``uupl.robot``'s public functions and classes."""
    names: set[str] = set()
    for prefix, space in (("", uupl), ("sim.", sim), ("robot.", robot)):
        for attr in space.__all__:
            obj = getattr(space, attr)
            if callable(obj) and not (isinstance(obj, type) and issubclass(obj, BaseException)):
                names.add(prefix + attr)
    return names


#: Public callables not in the table: without arguments of their own to get wrong, the
#: argparse plumbing of ``uupl robot``, and a figure of a result dict the library made
#: (its numbers were checked when it was made), and ``GradedCalibration``, which only
#: ``calibrate_graded`` makes.
NO_ARGUMENTS = {"sim.variance_study", "sim.Tabletop", "robot.add_commands", "robot.plot_delivery",
                "GradedCalibration"}


def test_the_table_covers_the_public_api() -> None:
    def head(row: str) -> str:
        parts = row.split(".")
        return ".".join(parts[:2] if parts[0] in ("sim", "robot") else parts[:1])

    covered = {head(r[0]) for r in ROWS} | {"PreferenceModel"}
    missing = _public_callables() - covered - NO_ARGUMENTS
    assert not missing, f"public callables without a row: {sorted(missing)}"
    methods = {n for n in dir(uupl.PreferenceModel)
               if not n.startswith("_") and not isinstance(getattr(uupl.PreferenceModel, n),
                                                            property)
               and callable(getattr(uupl.PreferenceModel, n))}
    rowed = {r[0].split(".")[0] for r in MODEL_ROWS} | {"from_json"}
    without_arguments = {"fit_hyperparameters", "lengthscale_hypotheses", "to_json"}
    assert not methods - rowed - without_arguments, sorted(methods - rowed - without_arguments)
