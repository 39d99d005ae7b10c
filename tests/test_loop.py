"""``uupl.sim.run_loop``: the project's one active-learning loop from Python."""

from __future__ import annotations

import numpy as np
import pytest

import uupl
from uupl import sim


def _setup(seed: int = 0) -> tuple[uupl.PreferenceModel, sim.Task, sim.SimulatedPerson]:
    task = sim.Tabletop()
    model = uupl.PreferenceModel(bounds=task.bounds)
    person = sim.SimulatedPerson(task.reward_range, seed=seed)
    return model, task, person


def test_the_loop_adds_its_answers_deterministically() -> None:
    seen: list[tuple[int, float]] = []
    m1, task, p1 = _setup()
    n = sim.run_loop(m1, task, p1, 12, seed=3, on_answer=lambda q, r: seen.append((q, r)))
    assert n == 12 and len(m1) == 12
    assert [q for q, _ in seen] == list(range(1, 13))
    assert all(-1.0 <= r <= 1.0 for _, r in seen)
    # the last reported r is the model's accuracy on the task grid
    grid = task.grid()
    assert seen[-1][1] == pytest.approx(sim.pearson(m1.predict_mean(grid), task.reward(grid)))
    m2, _, p2 = _setup()
    sim.run_loop(m2, task, p2, 12, seed=3)
    np.testing.assert_array_equal(m1.points, m2.points)
    m3, _, p3 = _setup()
    sim.run_loop(m3, task, p3, 12, seed=4)
    assert not np.array_equal(m1.points, m3.points)


def test_the_paper_policy_and_bad_arguments() -> None:
    model, task, person = _setup()
    assert sim.run_loop(model, task, person, 4, policy="paper") == 4
    with pytest.raises(ValueError, match="policy"):
        sim.run_loop(model, task, person, 2, policy="greedy")
    with pytest.raises((ValueError, OverflowError, TypeError)):
        sim.run_loop(model, task, person, -1)
    assert len(model) == 4


def test_an_exception_in_the_callback_stops_the_loop_and_keeps_the_answers() -> None:
    model, task, person = _setup()

    def stop_at_three(q: int, r: float) -> None:
        if q == 3:
            raise RuntimeError("enough")

    with pytest.raises(RuntimeError, match="enough"):
        sim.run_loop(model, task, person, 10, on_answer=stop_at_three)
    assert len(model) == 3


@pytest.mark.parametrize("policy", ["library", "paper"])
def test_active_loop_steps_are_the_steps_of_run_loop(policy: str) -> None:
    whole, task, person = _setup()
    sim.run_loop(whole, task, person, 12, seed=5, policy=policy)
    stepped, _, person = _setup()
    loop = uupl.ActiveLoop(task.bounds, policy=policy, seed=5)  # type: ignore[arg-type]
    for q in range(1, 13):
        a, b = loop.propose(stepped, q)
        first, level = person.answer(*task.reward(np.array([a, b])))
        uupl.ActiveLoop.record(stepped, a, b, "a" if first else "b", level)
    assert stepped.to_json() == whole.to_json()
    assert loop.query_seed(1) != loop.query_seed(2)


def test_active_loop_errors_change_nothing() -> None:
    model, task, _ = _setup()
    with pytest.raises(ValueError, match="policy"):
        uupl.ActiveLoop(task.bounds, policy="greedy")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="lo < hi"):
        uupl.ActiveLoop([[1.0, 0.0]])
    loop = uupl.ActiveLoop(task.bounds)
    with pytest.raises(ValueError, match="from 1"):
        loop.propose(model, 0)
    a, b = loop.propose(model, 1)
    with pytest.raises(ValueError, match="choice"):
        uupl.ActiveLoop.record(model, a, b, "c", 2)
    with pytest.raises(ValueError, match="level"):
        uupl.ActiveLoop.record(model, a, b, "a", 5)
    with pytest.raises(ValueError, match="likelihood"):
        uupl.ActiveLoop.record(model, a, b, "tie", 2)  # a probit model takes no ties
    assert len(model) == 0
    uupl.ActiveLoop.record(model, a, b, "b", 2)
    w, lo, level = model.comparisons[0]
    np.testing.assert_array_equal(model.points[w], b)  # "b" won
    np.testing.assert_array_equal(model.points[lo], a)
    assert level == 2
    model.add([0.0, 0.0], [1.0, 1.0], 1)
    with pytest.raises(ValueError, match="features"):
        uupl.ActiveLoop([[0.0, 1.0]]).propose(model, 1)
