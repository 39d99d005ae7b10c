"""A stand-in robot for a study served with ``[robot]`` in its study file.

For each pair waiting for the robot, it "performs" option A and then option B as the
paper's tabletop delivery robot would (Sec. IV-C): it plans the cup's path from the
table's corner to the option's point with A* over the table and moves along it at the
uncertainty-scaled speed of :func:`uupl.robot.speed_map` (here: the plan, printed, and a
short pause per option instead of the arm), then tells the server it is done. Run it
beside ``uupl serve --study study.toml``::

    python examples/robot_client.py http://127.0.0.1:8000/ "$(uupl robot-token --data DATA)"

A real robot replaces :func:`perform` with its controller; the loop, the token and the
restart behaviour (an option already performed is skipped) stay as they are.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np

from uupl import robot
from uupl.elicit.robot import RobotClient


def plan(x: list[float], lo: tuple[float, float] = (0.0, 0.0),
         hi: tuple[float, float] = (10.0, 10.0), cells: int = 20) -> dict[str, Any]:
    """The delivery path to point ``x`` on the table and its speed profile."""
    cost = np.zeros((cells, cells))
    bounds = [[lo[0], hi[0]], [lo[1], hi[1]]]
    start = [lo[0] + 0.01 * (hi[0] - lo[0]), lo[1] + 0.01 * (hi[1] - lo[1])]
    goal = [min(max(x[0], lo[0]), hi[0]), min(max(x[1], lo[1]), hi[1])]
    points, _ = robot.astar(cost, bounds, start=start, goal=goal)
    std = np.linspace(0.0, 1.0, len(points))  # a stand-in for the model's uncertainty
    speed = robot.speed_map(np.zeros(len(points)), std)
    return {"points": points, "speed": speed,
            "seconds": float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)
                                    / np.maximum(speed[1:], 1e-3)))}


def perform(option: dict[str, Any], side: str, job: dict[str, Any],
            pause: float = 0.05) -> None:
    """Performs one option (prints the plan and pauses briefly)."""
    p = plan(option["x"])
    print(f"session {job['session']} query {job['query']}: option {side.upper()} -> "
          f"{len(p['points'])} waypoints, {p['seconds']:.1f} s at the planned speed",
          flush=True)
    time.sleep(pause)


def main(argv: list[str]) -> int:
    """``robot_client.py URL TOKEN``: serve pairs until Ctrl-C."""
    if len(argv) != 2:
        print(__doc__.split("\n\n")[2], file=sys.stderr)
        return 2
    client = RobotClient(argv[0], argv[1])
    try:
        client.run(perform)
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
