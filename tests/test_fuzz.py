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
