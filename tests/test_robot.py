"""The robot tasks through Python: A*, the speed map, the delivery and the apple scene."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

import uupl
from uupl import robot


def _dijkstra(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int], w: float) -> float:
    """Independent shortest path (Dijkstra, no heuristic) with the documented step cost."""
    ny, nx = cost.shape
    best = {start: 0.0}
    heap = [(0.0, start)]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if (i, j) == goal:
            return d
        if d > best.get((i, j), math.inf):
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if (di, dj) == (0, 0) or not (0 <= a < nx and 0 <= b < ny):
                    continue
                if math.isinf(cost[b, a]):
                    continue
                if di and dj and (math.isinf(cost[j, a]) or math.isinf(cost[b, i])):
                    continue
                step = math.hypot(di, dj) * (1.0 + w * 0.5 * (cost[j, i] + cost[b, a]))
                if d + step < best.get((a, b), math.inf):
                    best[(a, b)] = d + step
                    heapq.heappush(heap, (d + step, (a, b)))
    return math.inf


def test_astar_is_optimal_on_random_grids() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        ny, nx = rng.integers(2, 8, size=2)
        cost = rng.uniform(0, 1, size=(ny, nx))
        cost[rng.uniform(size=(ny, nx)) < 0.15] = np.inf
        cost[0, 0] = cost[-1, -1] = 0.5
        w = float(rng.uniform(0, 15))
        expected = _dijkstra(cost, (0, 0), (nx - 1, ny - 1), w)
        bounds = [[0, nx], [0, ny]]
        if math.isinf(expected):
            with pytest.raises(uupl.InvalidInputError, match="cannot be reached"):
                robot.astar(cost, bounds, [0.5, 0.5], [nx - 0.5, ny - 0.5], importance_weight=w)
            continue
        pts, c = robot.astar(cost, bounds, [0.5, 0.5], [nx - 0.5, ny - 0.5], importance_weight=w)
        assert c == pytest.approx(expected, abs=1e-9)
        assert pts[0].tolist() == [0.5, 0.5] and pts[-1].tolist() == [nx - 0.5, ny - 0.5]


@pytest.mark.parametrize("start, goal, match", [
    ([-1.0, 0.5], [2.5, 0.5], "start .* outside the map"),
    ([0.5, 0.5], [9.0, 0.5], "goal .* outside the map"),
    ([0.5, np.nan], [2.5, 0.5], "start"),
])
def test_astar_rejects_points_off_the_map(start: list[float], goal: list[float],
                                          match: str) -> None:
    with pytest.raises(uupl.InvalidInputError, match=match):
        robot.astar(np.zeros((1, 3)), [[0, 3], [0, 1]], start, goal)


def test_astar_rejects_bad_grids() -> None:
    with pytest.raises(ValueError, match="NaN or negative"):
        robot.astar(np.array([[0.0, np.nan]]), [[0, 2], [0, 1]], [0.5, 0.5], [1.5, 0.5])
    with pytest.raises(ValueError):
        robot.astar(np.zeros((0, 3)), [[0, 3], [0, 1]], [0.5, 0.5], [1.5, 0.5])
    with pytest.raises(ValueError, match="lo < hi"):
        robot.astar(np.zeros((1, 3)), [[3, 0], [0, 1]], [0.5, 0.5], [1.5, 0.5])
    with pytest.raises(ValueError, match="finite width"):
        robot.astar(np.zeros((1, 3)), [[-1e308, 1e308], [0, 1]], [0.5, 0.5], [1.5, 0.5])
    with pytest.raises(ValueError, match="2-D array"):
        robot.astar(np.zeros(3), [[0, 3], [0, 1]], [0.5, 0.5], [2.5, 0.5])
    # a large finite cost is not a wall: it is refused rather than mistaken for one
    with pytest.raises(ValueError, match="overflow"):
        robot.astar(np.array([[0.0, 1e308, 0.0]]), [[0, 3], [0, 1]], [0.5, 0.5], [2.5, 0.5])
    with pytest.raises(TypeError):
        robot.astar([["a", "b"]], [[0, 2], [0, 1]], [0.5, 0.5], [1.5, 0.5])


def test_probe_box_refuses_sizes_it_cannot_allocate() -> None:
    with pytest.raises(ValueError, match="exceed"):
        uupl.AdaptiveStop.probe_box([[0, 1], [0, 1]], 10**9)
    with pytest.raises(ValueError, match="must lie in 0..="):  # beyond any count
        uupl.AdaptiveStop.probe_box([[0, 1], [0, 1]], 2**63)
    with pytest.raises(ValueError, match="finite width"):
        uupl.AdaptiveStop.probe_box([[-1e308, 1e308]], 4)


def test_speed_map_is_monotone_and_bounded() -> None:
    s = np.linspace(0, 3, 301)
    v = robot.speed_map(s, np.full_like(s, 1.5), min=0.05, normal=0.2)
    assert np.all(np.diff(v) <= 0) and v.min() == 0.05 and v.max() == 0.2
    with pytest.raises(ValueError, match="min <= normal"):
        robot.speed_map([0.1], [1.0], min=0.3, normal=0.2)


def test_delivery_trial_plans_on_the_learned_map() -> None:
    a = robot.delivery_trial("uu", queries=20, seed=0)
    b = robot.delivery_trial("uu", queries=20, seed=0)
    assert a["regret"] == b["regret"] and np.array_equal(a["path"], b["path"])
    assert a["mean"].shape == (101, 101) and a["std"].shape == (101, 101)
    assert a["regret"] == pytest.approx(a["true_cost"] - a["optimal_cost"])
    assert a["regret"] >= -1e-9  # A* on the true map is optimal
    assert np.all((a["speed"] >= 0.05) & (a["speed"] <= 0.2))
    base = robot.delivery_trial("chu", queries=10, seed=0)
    assert "std" not in base and base["mean"].shape == (101, 101)
    with pytest.raises(ValueError, match="unknown learner"):
        robot.delivery_trial("xx")


def test_the_conditions_fit_their_widths_unless_hand_tuned() -> None:
    # the default fits (ARD, 10 random pairs first); hand-tuned is the isotropic gamma 0.3
    # with the paper's queries: another map, and each deterministic
    fitted = robot.delivery_trial("uu", queries=12, seed=3)
    hand = robot.delivery_trial("uu", queries=12, seed=3, hand_tuned=True)
    again = robot.delivery_trial("uu", queries=12, seed=3, hand_tuned=True)
    assert np.array_equal(hand["mean"], again["mean"])
    assert not np.allclose(fitted["mean"], hand["mean"])
    assert fitted["answers"] == hand["answers"] == 12


def test_apple_rollouts_report_tipping_and_clearance() -> None:
    through = robot.apple_rollout(1.0, -0.3, 0.4)
    assert through["rack_tipped"] and through["rack_clearance"] == 0.0
    safe = robot.apple_rollout(1.0, 0.4, 0.25)
    assert not safe["rack_tipped"] and 0.85 * 0.4 < safe["rack_clearance"] <= 0.4
    assert robot.apple_rollout(1.0, 0.4, 0.25) == safe
    for bad in [(np.nan, 0.3, 0.3), (0.5, 0.3, 0.0), (2.0, 0.3, 0.3)]:
        with pytest.raises(ValueError):
            robot.apple_rollout(*bad)


def test_apple_study_and_the_cli(tmp_path: object, capsys: pytest.CaptureFixture[str]) -> None:
    from pathlib import Path

    from uupl.cli import main

    runs = robot.apple_study(conditions=["cu"], trials=1, grid_side=3, max_queries=30)
    assert {r["adaptive"] for r in runs} == {False, True}
    fixed = next(r for r in runs if not r["adaptive"])
    assert fixed["answers"] == 20 and fixed["regret"] >= 0
    adaptive = next(r for r in runs if r["adaptive"])
    assert adaptive["answers"] in range(20, 31, 5)
    with pytest.raises(ValueError, match="unknown condition"):
        robot.apple_study(conditions=["xx"])
    out = Path(str(tmp_path)) / "apple.png"
    assert main(["robot", "apple", "--quick", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert "queries asked" in capsys.readouterr().out
    out2 = Path(str(tmp_path)) / "tab.png"
    js = Path(str(tmp_path)) / "tab.json"
    assert main(["robot", "tabletop", "--quick", "--out", str(out2), "--json", str(js)]) == 0
    assert out2.stat().st_size > 10_000
    assert main(["robot", "tabletop", "--queries", "0"]) == 2
    assert main(["robot", "tabletop", "--learner", "nobody"]) == 2
    import json

    rows = json.loads(js.read_text())
    assert len(rows) == 2 * 5 and {r["learner"] for r in rows} >= {"nu", "uu", "cu"}


def test_studies_over_participants() -> None:
    people = [robot.PARTICIPANT_CUTS[0], robot.PARTICIPANT_CUTS[-1]]
    rows = robot.delivery_study(learners=["cu"], participants=people, trials=2)
    assert [(r["participant"], r["seed"]) for r in rows] == [(0, 0), (0, 1), (1, 1000), (1, 1001)]
    again = robot.delivery_study(learners=["cu"], participants=people, trials=2)
    assert [r["regret"] for r in rows] == [r["regret"] for r in again]
    with pytest.raises(ValueError, match="at least one"):
        robot.delivery_study(participants=[])
    with pytest.raises(ValueError, match="need 1 >= c1 > c2 > c3 > 0"):
        robot.delivery_study(participants=[[0.1, 0.2, 0.3]])
    # The most cautious participant answers with less confidence, so the unified
    # variance drops less and the adaptive rule asks at least as many questions: the
    # paper's mechanism, at a fixed kernel width (refitted lengthscales move the variance
    # too, and with them the drop is not ordered by the participant)
    runs = robot.apple_study(conditions=["cu"], trials=1, grid_side=3, participants=people,
                             max_queries=40, hand_tuned=True)
    asked = {r["participant"]: r["answers"] for r in runs if r["adaptive"]}
    assert all(a in range(20, 41, 5) for a in asked.values())
    drop = {r["participant"]: r["variance_drop"] for r in runs if not r["adaptive"]}
    assert drop[1] < drop[0] and asked[1] >= asked[0]
