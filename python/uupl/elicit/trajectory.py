"""The robot's trajectory planned from a learned function, for ``show = "trajectory"``.

The paper's User Study 2.2 asked people to rate the trajectory the robot planned from
what it learned: the tabletop delivery robot (Sec. IV-C) carries a cup from one corner of
the table to the other along the A* path that avoids what the person marked important
(the learned mean, as the cost of each cell), at a speed that drops where the learned
function is uncertain (:func:`uupl.robot.speed_map` of the unified standard deviation).
:func:`planned` does the same for any 2-D box task, with the simulation crate's planner
(:func:`uupl.robot.astar`): from 5 % inside the box's lower-left corner to 5 % inside its
upper-right one, which for the tabletop task is the simulation's (-4.5, -4.5) to
(4.5, 4.5).
"""

from __future__ import annotations

from typing import Any

import numpy as np

import uupl
from uupl import robot
from uupl.elicit.errors import ElicitError

#: Cells per side of the planning grid.
GRID = 41


def planned(task: Any, model: uupl.PreferenceModel) -> dict[str, Any]:
    """The path (raw units) and the speed along it that the robot plans from ``model``:
    ``{"path": [[x, y], ...], "speed": [...], "seconds": ...}`` (the duration at
    :func:`uupl.robot.speed_map`'s speeds in table units per second)."""
    if task.dim != 2 or task.items:
        raise ElicitError("a planned trajectory needs a 2-D box task (tabletop or a 2-D box)")
    lo, hi = np.array(task.lo, dtype=float), np.array(task.hi, dtype=float)
    xs = np.linspace(lo[0], hi[0], GRID)
    ys = np.linspace(lo[1], hi[1], GRID)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")  # row j is y
    raw = np.column_stack([gx.ravel(), gy.ravel()])
    mean, var = model.predict(task.to_model(raw))
    cost = (mean - mean.min()).reshape(GRID, GRID)  # importance: the learned mean, >= 0
    span = float(cost.max())
    if span > 0:
        cost = cost / span
    start = lo + 0.05 * (hi - lo)
    goal = hi - 0.05 * (hi - lo)
    bounds = [[float(lo[0]), float(hi[0])], [float(lo[1]), float(hi[1])]]
    points, _ = robot.astar(cost, bounds, start=start.tolist(), goal=goal.tolist())
    std = np.sqrt(np.maximum(var, 0.0)).reshape(GRID, GRID)
    # the unified std at each waypoint, against the largest over the table
    ix = np.clip(np.rint((points[:, 0] - lo[0]) / (hi[0] - lo[0]) * (GRID - 1)), 0, GRID - 1)
    iy = np.clip(np.rint((points[:, 1] - lo[1]) / (hi[1] - lo[1]) * (GRID - 1)), 0, GRID - 1)
    along = std[iy.astype(int), ix.astype(int)]
    prior = np.full_like(along, max(float(std.max()), 1e-12))
    speed = robot.speed_map(along, prior)
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    seconds = float(np.sum(steps / np.maximum(speed[1:], 1e-9))) if len(points) > 1 else 0.0
    return {"path": points.tolist(), "speed": [float(v) for v in speed],
            "seconds": round(seconds, 3)}


__all__ = ["GRID", "planned"]
