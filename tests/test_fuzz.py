"""Property tests (hypothesis) on the Python API.

Invariants: no crash; only documented error types; a call that raises changes nothing;
finite predictions with variance >= 0; the posterior does not depend on the order of the
answers nor on whether they came one at a time or in a batch; JSON and pickle round trips
are exact. ``UUPL_FUZZ_EXAMPLES`` sets the examples per property (CI: the default 300).
"""

from __future__ import annotations

import math
import os
import pickle
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import uupl

EXAMPLES = int(os.environ.get("UUPL_FUZZ_EXAMPLES", "300"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
LO, HI = uupl.SCALE_RANGE
DOCUMENTED = (uupl.InvalidInputError, TypeError, uupl.NotConvergedError)

scales = st.floats(math.log10(LO), math.log10(HI)).map(lambda e: min(max(10.0 ** e, LO), HI))


@st.composite
def cases(draw: Any) -> dict[str, Any]:
    """1-20-D items (distinct), up to 40 answers among them (repeats and contradictions
    are common with few items), scales anywhere in the documented range."""
    dim = draw(st.integers(1, 20))
    n_items = draw(st.integers(2, 8))
    coord = st.floats(-3.0, 3.0, allow_nan=False)
    items = draw(st.lists(st.lists(coord, min_size=dim, max_size=dim), min_size=n_items,
                          max_size=n_items, unique_by=tuple))
    n = draw(st.integers(1, 40))
    pairs = [(draw(st.integers(0, n_items - 1)), draw(st.integers(1, n_items - 1)))
             for _ in range(n)]
    answers = [(a, (a + off) % n_items, draw(st.integers(1, 4))) for a, off in pairs]
    u = [draw(scales) for _ in range(4)]
    gamma = 10.0 ** draw(st.floats(-2.0, 1.0))
    return {"dim": dim, "items": np.array(items), "answers": answers, "u": u, "gamma": gamma}


def build(c: dict[str, Any], answers: list[tuple[int, int, int]] | None = None,
          one_at_a_time: bool = False) -> uupl.PreferenceModel:
    answers = c["answers"] if answers is None else answers
    m = uupl.PreferenceModel(uupl.RBF(gamma=c["gamma"]), levels=uupl.UncertaintyLevels(c["u"]))
    X = c["items"]
    if one_at_a_time:
        for a, b, lv in answers:
            m.add(X[a], X[b], level=lv)
    else:
        m.add_many(X[[a for a, _, _ in answers]], X[[b for _, b, _ in answers]],
                   np.array([lv for _, _, lv in answers]))
    return m


def probes(c: dict[str, Any]) -> np.ndarray:
    extra = np.linspace(-1.0, 1.0, c["dim"])[None, :]
    return np.vstack([c["items"], extra])


@FUZZ
@given(cases())
def test_any_answers_converge_predict_sanely_and_round_trip(c: dict[str, Any]) -> None:
    m = build(c)
    rep = m.fit_report
    assert rep["converged"] and rep["residual"] <= 1e-6
    X = probes(c)
    mean, var = m.predict(X)
    raw_mean, raw_var = m.predict(X, unified=False)
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(var))
    assert np.all(var >= 0.0) and np.all(raw_var >= 0.0) and np.all(raw_var <= 1.0 + 1e-12)
    back = uupl.PreferenceModel.from_json(m.to_json())
    assert back.to_json() == m.to_json()
    assert np.array_equal(back.predict(X)[1], var)
    assert pickle.loads(pickle.dumps(m)).to_json() == m.to_json()


@FUZZ
@given(cases())
def test_order_and_increments_do_not_change_the_posterior(c: dict[str, Any]) -> None:
    X = probes(c)
    ref_mean, ref_var = build(c).predict(X)
    for m in (build(c, c["answers"][::-1]), build(c, one_at_a_time=True)):
        mean, var = m.predict(X)
        np.testing.assert_allclose(mean, ref_mean, rtol=0, atol=1e-8)
        np.testing.assert_allclose(var, ref_var, rtol=0, atol=1e-8)


BAD_CALLS: list[tuple[str, Any]] = [
    ("nan winner", lambda m, X: m.add(np.full(X.shape[1], np.nan), X[0], level=1)),
    ("inf loser", lambda m, X: m.add(X[0], np.full(X.shape[1], np.inf), level=1)),
    ("wrong shape", lambda m, X: m.add(X[:1], X[1], level=1)),
    ("wrong dim", lambda m, X: m.add(np.zeros(X.shape[1] + 1), np.ones(X.shape[1] + 1), level=1)),
    ("self", lambda m, X: m.add(X[0], X[0], level=1)),
    ("level 0", lambda m, X: m.add(X[0], X[1], level=0)),
    ("level 2**63", lambda m, X: m.add(X[0], X[1], level=2**63)),
    ("level True", lambda m, X: m.add(X[0], X[1], level=True)),
    ("level 2.0", lambda m, X: m.add(X[0], X[1], level=2.0)),
    ("levels 2.0", lambda m, X: m.add_many(X[:1], X[1:2], np.array([2.0]))),
    ("levels bool", lambda m, X: m.add_many(X[:1], X[1:2], np.array([True]))),
    ("levels 7", lambda m, X: m.add_many(X[:2], X[1:3], [1, 7])),
    ("levels short", lambda m, X: m.add_many(X[:2], X[1:3], [1])),
    ("seed -1", lambda m, X: m.next_query(np.array([[-1.0, 1.0]] * X.shape[1]), seed=-1)),
    ("seed 2**64", lambda m, X: m.next_query(np.array([[-1.0, 1.0]] * X.shape[1]), seed=2**64)),
    ("fit -1", lambda m, X: m.fit(max_iterations=-1)),
    ("fit True", lambda m, X: m.fit(max_iterations=True)),
    ("tiny levels", lambda m, X: m.set_levels(uupl.UncertaintyLevels([1e-9, 1.0, 1.0, 1.0]))),
    ("huge levels", lambda m, X: m.set_levels(uupl.UncertaintyLevels([1.0, 1.0, 1.0, 1e9]))),
    ("not converged", lambda m, X: (m.fit(max_iterations=1),
                                    m.add_many(X[:-1], X[1:], [1] * (len(X) - 1)))),
]


@FUZZ
@given(cases(), st.sampled_from(BAD_CALLS))
def test_a_call_that_raises_changes_nothing(c: dict[str, Any], bad: tuple[str, Any]) -> None:
    m = build(c)
    m.fit(max_iterations=1)  # the cap is part of the saved state: set it before comparing
    before = m.to_json()
    X = probes(c)
    mean_before = m.predict(X)[0]
    name, call = bad
    try:
        call(m, c["items"])
    except DOCUMENTED:
        pass
    else:
        if name != "not converged":  # a one-step fit can succeed
            pytest.fail(f"{name} did not raise")
    if name == "not converged":
        return
    assert m.to_json() == before, name
    assert np.array_equal(m.predict(X)[0], mean_before)


@FUZZ
@given(st.integers(1, 1000), st.integers(0, 1000), st.integers(1, 4), st.booleans())
def test_contradicting_answers_about_one_pair(n_a: int, n_b: int, level: int,
                                              shuffle: bool) -> None:
    """Any split from 1:1 to 1000:1 at any level: one batch equals the same answers one at
    a time, and a cold refit of the same answers."""
    a, b = np.array([0.0, 0.0]), np.array([1.0, 0.5])
    order = [(a, b)] * n_a + [(b, a)] * n_b
    if shuffle:
        rng = np.random.default_rng(n_a * 1001 + n_b)
        order = [order[i] for i in rng.permutation(len(order))]
    k = uupl.RBF(gamma=0.5)
    batch = uupl.PreferenceModel(k)
    batch.add_many(np.array([w for w, _ in order]), np.array([lo for _, lo in order]),
                   np.full(len(order), level))
    X = np.array([a, b, [0.5, 0.25]])
    inc = uupl.PreferenceModel(k)
    for i, (w, lo) in enumerate(order):
        inc.add(w, lo, level=level)
        if i in (0, len(order) // 2):  # cold refits along the way agree too
            cold = uupl.PreferenceModel(k)
            done = order[: i + 1]
            cold.add_many(np.array([x for x, _ in done]), np.array([y for _, y in done]),
                          np.full(len(done), level))
            np.testing.assert_allclose(inc.predict(X)[0], cold.predict(X)[0], atol=1e-8, rtol=0)
    for u in (True, False):
        np.testing.assert_allclose(inc.predict(X, unified=u)[0], batch.predict(X, unified=u)[0],
                                   atol=1e-8, rtol=0)
        np.testing.assert_allclose(inc.predict(X, unified=u)[1], batch.predict(X, unified=u)[1],
                                   atol=1e-8, rtol=0)


# ----- the one dimension rule, caps, far distances, threads, files, copies -------------

@FUZZ
@given(st.integers(1, 5), st.integers(1, 5), st.integers(1, 5), st.booleans())
def test_one_dimension_for_every_point_of_every_call(dw: int, dl: int, later: int,
                                                     batch: bool) -> None:
    """A model that does not know its dimension (isotropic kernel, no bounds, no answers)
    learns it from its first answer and refuses every other dimension, changing nothing;
    the model stays readable."""
    m = uupl.PreferenceModel(uupl.RBF(gamma=0.5))
    w, lo = np.linspace(0.1, 0.9, dw), np.linspace(-0.9, -0.1, dl)
    before = m.to_json()
    try:
        if batch:
            m.add_many(w[None, :], lo[None, :], [2])
        else:
            m.add(w, lo, level=2)
    except uupl.InvalidInputError as e:
        assert dw != dl and "dimension" in str(e)
        assert m.to_json() == before and m.dim is None and len(m) == 0
        return
    assert dw == dl and m.dim == dw and m.points.shape == (2, dw)
    before = m.to_json()
    p, q = np.full((1, later), 0.3), np.full((1, later), -0.3)
    calls = [lambda: m.add(p[0], q[0], level=1), lambda: m.predict(p),
             lambda: m.predict_cov(p), lambda: m.predict_pair(w, q[0]),
             lambda: m.information_gain(p, q), lambda: m.next_query([[0, 1]] * later),
             lambda: m.expected_variance_reduction(w[None, :], lo[None, :], p),
             lambda: m.next_query(candidates=(p, q))]
    for i, call in enumerate(calls):
        if later == dw:
            call()
            m = uupl.PreferenceModel.from_json(before)  # undo the add
        else:
            with pytest.raises(uupl.InvalidInputError, match="dimension"):
                call()
            assert m.to_json() == before, i


def test_sizes_above_the_memory_cap_are_refused_naming_the_size_and_the_cap() -> None:
    m = uupl.PreferenceModel(uupl.RBF(gamma=0.5))
    m.add([0.0], [1.0], level=1)
    side = int(math.isqrt(uupl.MAX_CELLS))
    with pytest.raises(uupl.InvalidInputError, match=f"{(side + 1) ** 2} exceeds the limit of "
                       f"{uupl.MAX_CELLS}"):
        m.predict_cov(np.zeros((side + 1, 1)))
    assert m.predict_cov(np.zeros((50, 1)))[1].shape == (50, 50)
    k = uupl.RBF(gamma=1.0)
    with pytest.raises(uupl.InvalidInputError, match=f"exceeds the limit of {uupl.MAX_CELLS}"):
        k(np.zeros((uupl.MAX_CELLS // 1000 + 1, 1)), np.zeros((1000, 1)))
    assert k(np.zeros((3, 1)), np.zeros((4, 1))).shape == (3, 4)
    many = np.zeros((uupl.MAX_CELLS // 512 + 1, 1))
    with pytest.raises(uupl.InvalidInputError, match="reference points"):
        m.expected_variance_reduction(np.zeros((1, 1)), np.ones((1, 1)), many)


KERNELS = [uupl.RBF(gamma=0.5), uupl.RBF(lengthscale=[0.7, 1.3])] + [
    uupl.Matern(nu=nu, lengthscale=ls) for nu in (0.5, 1.5, 2.5) for ls in (0.8, [0.6, 1.1])]


@pytest.mark.parametrize("solver", ["pair", "point", "sparse"])
@pytest.mark.parametrize("kernel", KERNELS, ids=repr)
@settings(max_examples=max(EXAMPLES // 20, 5), deadline=None, derandomize=True)
@given(st.floats(150.0, 307.0))
def test_far_distances_give_finite_answers_for_every_kernel(kernel: Any, solver: str,
                                                            exponent: float) -> None:
    far = 10.0 ** exponent
    m = uupl.PreferenceModel(kernel, solver=solver)
    pts = np.array([[0.0, 0.0], [far, 0.0], [-far, far], [1.0, -far]])
    m.add(pts[0], pts[1], level=1)
    m.add(pts[2], pts[0], level=3)
    m.add(pts[3], pts[2], level=2)
    mean, var = m.predict(pts)
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(var)) and np.all(var >= 0)
    assert np.all(np.isfinite(m.gmm_factor(pts)))
    assert np.isfinite(m.log_evidence())
    assert np.all(np.isfinite(m.information_gain(pts[:2], pts[2:])))
    assert np.all(np.isfinite(kernel(pts, pts)))


def test_a_model_shared_by_threads_serialises_calls() -> None:
    """Readers and writers on one model from several threads: no RuntimeError, every
    answer stored once, and the result equals the same answers added in one thread."""
    import threading

    rng = np.random.default_rng(5)
    answers = [(rng.random(2), rng.random(2), int(rng.integers(1, 5))) for _ in range(24)]
    m = uupl.PreferenceModel(bounds=[[0, 1], [0, 1]], hyperparameters="fixed")
    errors: list[BaseException] = []
    start = threading.Barrier(4)

    def write(part: list[Any]) -> None:
        start.wait()
        try:
            for a, b, lv in part:
                m.add(a, b, level=lv)
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    def read() -> None:
        start.wait()
        try:
            for _ in range(60):
                mean, var = m.predict(rng.random((20, 2)))
                assert np.all(np.isfinite(mean)) and np.all(var >= 0)
                m.next_query(seed=1)
                m.to_json()
                _ = m.points, m.comparisons, len(m)
        except BaseException as e:  # noqa: BLE001
            errors.append(e)

    threads = [threading.Thread(target=write, args=(answers[:12],)),
               threading.Thread(target=write, args=(answers[12:],)),
               threading.Thread(target=read), threading.Thread(target=read)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert len(m) == 24
    stored = {(tuple(m.points[w]), tuple(m.points[lo])) for w, lo, _ in m.comparisons}
    assert stored == {(tuple(a), tuple(b)) for a, b, _ in answers}


def test_run_loop_callback_on_its_own_model_raises_instead_of_deadlocking() -> None:
    task = uupl.sim.Task("thermal")
    m = uupl.PreferenceModel(bounds=task.bounds)
    seen: list[str] = []

    def peek(answers: int, r: float) -> None:
        try:
            m.predict(np.array([[15.0]]))
        except uupl.InvalidInputError as e:
            seen.append(str(e))
            raise

    with pytest.raises(uupl.InvalidInputError, match="being changed by a call on this thread"):
        uupl.sim.run_loop(m, task, uupl.sim.SimulatedPerson(task.reward_range), 3,
                          on_answer=peek)
    assert len(seen) == 1 and len(m) == 1  # the loop stopped after its first answer
    m.predict(np.array([[15.0]]))  # and the model is free again


def _edit(v: Any, path: list[Any], value: Any) -> Any:
    if not path:
        return value
    out = list(v) if isinstance(v, list) else dict(v)
    out[path[0]] = _edit(v[path[0]], path[1:], value)
    return out


def _leaves(v: Any, at: list[Any]) -> list[list[Any]]:
    if isinstance(v, dict) and v:
        return [p for k, x in v.items() for p in _leaves(x, [*at, k])]
    if isinstance(v, list) and v:
        return [p for i, x in enumerate(v) for p in _leaves(x, [*at, i])]
    return [at]


@FUZZ
@given(st.sampled_from(["auto", "sparse", "point"]), st.data())
def test_an_edited_model_file_is_read_or_refused(solver: str, data: st.DataObject) -> None:
    """Any leaf of a saved model replaced (numbers, signs, huge integers, strings, null,
    lists), any field dropped: ``from_json`` reads a working model or raises a documented
    error."""
    import json

    m = uupl.PreferenceModel(uupl.Matern(nu=1.5, lengthscale=0.8), bounds=[[-2, 2], [-2, 2]],
                             solver=solver, inducing=3 if solver == "sparse" else None)
    for i in range(6):
        t = 0.5 * i
        m.add([t - 1.0, 0.3 * t], [1.0 - t, -0.2 * t], level=1 + i % 4)
    file = json.loads(m.to_json())
    for _ in range(data.draw(st.integers(1, 3))):
        leaves = _leaves(file, [])
        path = data.draw(st.sampled_from(leaves))
        if data.draw(st.booleans()) and len(path) > 0:
            parent = file
            for k in path[:-1]:
                parent = parent[k]
            if isinstance(parent, dict):
                file = _edit(file, path[:-1], {k: x for k, x in parent.items() if k != path[-1]})
                continue
        value = data.draw(st.sampled_from([0, -1, 1e308, 2**64, 2**200, 0.5, "x", None, [],
                                           [1, 2], True, 1e-300, -0.0, 10**9]))
        file = _edit(file, path, value)
    text = json.dumps(file)
    try:
        back = uupl.PreferenceModel.from_json(text)
    except (uupl.FormatError, uupl.InvalidInputError, uupl.NotConvergedError):
        return
    mean, var = back.predict(np.array([[0.1, 0.2], [-0.5, 0.7]]))
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(var))


PICKLED = [
    uupl.RBF(gamma=0.3), uupl.RBF(lengthscale=[1.0, 2.0], variance=2.5), uupl.RBF(),
    uupl.Matern(nu=0.5, lengthscale=0.7), uupl.Matern(nu=2.5, lengthscale=[0.1, 3.0]),
    uupl.Matern(), uupl.UncertaintyLevels([0.1, 0.2, 0.3, 0.4]),
    uupl.UncertaintyLevels.design(uupl.RBF(gamma=0.5)),
    uupl.calibrate(np.array([0.9, 0.5, 0.3, 0.05, 0.6]), np.array([1, 2, 3, 4, 1]), 1.0,
                   kernel=uupl.RBF(gamma=0.5)),
    uupl.GmmScaling(), uupl.GmmScaling(weights=[2.0, 1.0, 0.5, 0.1], width=0.1),
    uupl.AdaptiveStop(initial=7, batch=2, threshold=0.31, max_queries=40),
    uupl.ActiveLoop([[0, 1], [-3, 2]], policy="paper", seed=2**63),
    uupl.sim.Task("driving"), uupl.sim.SimulatedPerson(2.0, cuts=[0.3, 0.2, 0.1], noise=0.05,
                                                         seed=9, close_calls=0.05),
]


@pytest.mark.parametrize("obj", PICKLED, ids=lambda o: type(o).__name__)
def test_every_public_type_pickles_and_copies_exactly(obj: Any) -> None:
    import copy

    for back in (pickle.loads(pickle.dumps(obj)), copy.deepcopy(obj), copy.copy(obj)):
        assert type(back) is type(obj) and repr(back) == repr(obj)
        assert back == obj
        if isinstance(obj, uupl.sim.Task):
            assert back.name == obj.name and np.array_equal(back.bounds, obj.bounds)
        if isinstance(obj, uupl.UncertaintyLevels):
            assert back.report == obj.report
            assert np.array_equal(back.u, obj.u)


def test_a_pickled_person_answers_as_the_original_would() -> None:
    import copy

    p = uupl.sim.SimulatedPerson(1.0, noise=0.2, seed=11)
    for _ in range(7):
        p.answer(0.3, 0.35)
    copies = [pickle.loads(pickle.dumps(p)), copy.deepcopy(p)]
    expected = [p.answer_or_tie(0.3, 0.33) for _ in range(40)]
    for q in copies:
        assert [q.answer_or_tie(0.3, 0.33) for _ in range(40)] == expected
