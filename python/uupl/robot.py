"""The paper's robot experiments (Sec. IV-C) in simulation; the physics and planning run in Rust.

- Tabletop delivery: :func:`delivery_trial` learns the importance map from a simulated
  person, plans the cup's path with :func:`astar` and scales the speed with
  :func:`speed_map`; the regret is priced on the true map.
- Apple pick-and-place: :func:`apple_rollout` drives a Stretch-like base through a rapier3d
  scene along a trajectory ``(route, clearance, speed)``; :func:`apple_study` learns the
  person's reward over those parameters with the fixed 20 answers and the adaptive rule.

>>> import numpy as np
>>> from uupl import robot
>>> cost = np.zeros((3, 5)); cost[:2, 2] = np.inf        # a wall with a gap at the top
>>> points, c = robot.astar(cost, [[0, 5], [0, 3]], start=[0.5, 0.5], goal=[4.5, 0.5])
>>> bool(points[:, 1].max() > 2.0)                         # it goes through the gap
True
>>> robot.speed_map([0.0, 0.5, 2.0], [1.0, 1.0, 1.0]).round(3).tolist()
[0.2, 0.125, 0.05]
>>> out = robot.apple_rollout(route=1.0, clearance=0.3, speed=0.3)
>>> out["stuck"], out["rack_tipped"]
(False, False)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from uupl._uupl import (
    APPLE_VARIANCE_DROP,
    PARTICIPANT_CUTS,
    apple_rollout,
    apple_scene,
    apple_study,
    astar,
    delivery_study,
    delivery_trial,
    speed_map,
)
from uupl.plotting import pyplot

__all__ = [
    "APPLE_VARIANCE_DROP",
    "CONDITIONS",
    "PARTICIPANT_CUTS",
    "add_commands",
    "apple_rollout",
    "apple_scene",
    "apple_study",
    "astar",
    "delivery_study",
    "delivery_trial",
    "plot_apple",
    "plot_delivery",
    "speed_map",
]

#: The user-study conditions: no uncertainty, uncalibrated, calibrated.
CONDITIONS = ("nu", "uu", "cu")


def plot_delivery(result: dict[str, Any], path: str | Path, title: str = "") -> Path:
    """Writes a PNG of a :func:`delivery_trial` result: the learned importance map, the
    planned path coloured by speed, and the path planned on the true map."""
    plt = pyplot()
    from uupl import sim

    task = sim.Tabletop()
    truth = task.reward(task.grid()).reshape(task.grid_shape)
    fig, axes = plt.subplots(1, 2, figsize=(11.5, 4.8), constrained_layout=True)
    ext = (-5.0, 5.0, -5.0, 5.0)
    for ax, (name, values) in zip(axes, [("learned importance", result["mean"]),
                                         ("true importance", truth)], strict=True):
        im = ax.imshow(np.asarray(values).T, origin="lower", extent=ext, cmap="viridis")
        fig.colorbar(im, ax=ax, shrink=0.85)
        ax.set_title(name)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        opt = result["optimal"]
        ax.plot(opt[:, 0], opt[:, 1], "w--", lw=1.6, label="optimal (true map)")
    path_xy = result["path"]
    sc = axes[0].scatter(path_xy[:, 0], path_xy[:, 1], c=result["speed"], cmap="coolwarm_r",
                         s=9, vmin=0.05, vmax=0.2, label="planned (colour: speed)")
    axes[1].plot(path_xy[:, 0], path_xy[:, 1], color="orange", lw=1.6, label="planned")
    fig.colorbar(sc, ax=axes[0], shrink=0.85, label="speed (m/s)", location="left")
    for ax in axes:
        ax.legend(loc="lower right", fontsize=7)
    fig.suptitle(title or f"tabletop delivery, regret {result['regret']:.3f}")
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_apple(trajectory: dict[str, Any], path: str | Path, title: str = "") -> Path:
    """Writes a PNG top view of the apple scene with the trajectory ``(route, clearance,
    speed)`` given as a dict with those keys (e.g. an :func:`apple_rollout` result)."""
    plt = pyplot()
    from matplotlib.patches import Circle, Polygon, Rectangle

    scene = apple_scene(trajectory["route"], trajectory["clearance"], trajectory["speed"])
    fig, ax = plt.subplots(figsize=(7.5, 5.5), constrained_layout=True)
    for p in scene["plants"]:
        ax.add_patch(Circle(tuple(p), scene["plant_radius"], color="forestgreen", alpha=0.6))
    ax.add_patch(Polygon(scene["rack"], closed=True, color="saddlebrown", label="rack"))
    place = scene["place"]
    ax.add_patch(Rectangle((place[0] - 0.865, place[1] - 0.4), 0.6, 0.8, color="tan",
                           label="table"))
    for k, leg in enumerate(scene["legs"]):
        ax.plot(leg[:, 0], leg[:, 1], "m--", lw=1.5, label="trajectory" if k == 0 else None)
    hx, hy = scene["base_half"]
    for name, pt, marker, colour in [("start", scene["start"], "*", "blue"),
                                     ("apple", scene["pick"], "*", "gold"),
                                     ("place", scene["place"], "*", "red")]:
        ax.plot(pt[0], pt[1], marker, ms=16, color=colour, label=name)
    ax.add_patch(Rectangle((scene["start"][0] - hx, scene["start"][1] - hy), 2 * hx, 2 * hy,
                           fill=False, color="blue", label="robot footprint"))
    ax.set_aspect("equal")
    ax.set_xlim(-3.8, 3.0)
    ax.set_ylim(-0.5, 4.0)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="lower left", fontsize=7)
    ax.set_title(title or (f"route {trajectory['route']:.2f}, clearance "
                           f"{trajectory['clearance']:.2f} m, speed {trajectory['speed']:.2f} m/s"))
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _participants(args: argparse.Namespace) -> list[list[float]]:
    people = [list(c) for c in PARTICIPANT_CUTS]
    return [people[0], people[-1]] if args.quick else people


def _write_json(path: str | None, rows: list[dict[str, Any]]) -> None:
    if path:
        import json

        def plain(v: Any) -> Any:
            return v.tolist() if isinstance(v, np.ndarray) else v

        Path(path).write_text(json.dumps([{k: plain(v) for k, v in r.items()} for r in rows],
                                         indent=1))
        print(f"every session written to {path}")


def _tabletop(args: argparse.Namespace) -> int:
    learners = list(CONDITIONS) + ["chu", "benavoli"]
    if args.learner not in learners:
        print(f"uupl robot tabletop: unknown learner {args.learner!r}; use one of "
              f"{', '.join(learners)}", file=sys.stderr)
        return 2
    people = _participants(args)
    trials = 1 if args.quick else args.trials
    rows = delivery_study(learners=learners, participants=people, queries=args.queries,
                          trials=trials, seed=args.seed, hand_tuned=args.hand_tuned)
    print(f"tabletop delivery: {len(people)} simulated participants x {trials} trial(s), "
          f"{args.queries} answers each, {_widths(args)}")
    print("learner    mean regret  median  share < 2  mean duration s")
    for learner in learners:
        reg = np.array([r["regret"] for r in rows if r["learner"] == learner])
        dur = np.array([r["duration"] for r in rows if r["learner"] == learner])
        print(f"{learner:<10} {reg.mean():>11.3f}  {np.median(reg):>6.3f}  "
              f"{(reg < 2.0).mean():>9.2f}  {dur.mean():>15.1f}")
    _write_json(args.json, rows)
    shown = delivery_trial(args.learner, queries=args.queries, seed=args.seed,
                           hand_tuned=args.hand_tuned)
    out = plot_delivery(shown, args.out, title=(
        f"{args.learner.upper()}, {args.queries} answers, seed {args.seed}: regret "
        f"{shown['regret']:.3f} (true cost {shown['true_cost']:.2f} vs optimal "
        f"{shown['optimal_cost']:.2f})"))
    print(f"{args.learner} (default person, seed {args.seed}): regret {shown['regret']:.3f}, "
          f"duration {shown['duration']:.1f} s; figure written to {out}")
    return 0


def _apple(args: argparse.Namespace) -> int:
    people = _participants(args)
    trials = 1 if args.quick else args.trials
    side = 4 if args.quick else args.grid
    rows = apple_study(trials=trials, queries=args.queries, grid_side=side, seed=args.seed,
                       max_queries=args.max_queries, participants=people,
                       threshold=args.threshold, hand_tuned=args.hand_tuned)
    print(f"apple pick-and-place: {len(people)} simulated participants x {trials} trial(s) "
          f"per condition and rule; true reward on a {side}^3 grid; {_widths(args)}")
    print("condition  rule      answers (mean per participant, confident .. cautious)"
          "  accuracy  regret  tipped  stuck")
    for cond in CONDITIONS:
        for adaptive in (False, True):
            sel = [r for r in rows if r["condition"] == cond and r["adaptive"] == adaptive]
            answers = [r["answers"] for r in sel]
            per = [np.mean([r["answers"] for r in sel if r["participant"] == p])
                   for p in range(len(people))]
            print(f"{cond:<10} {'adaptive' if adaptive else 'fixed':<9} "
                  f"{np.mean(answers):>6.1f} ({' '.join(f'{a:.3g}' for a in per):<44})  "
                  f"{np.mean([r['accuracy'] for r in sel]):>8.3f}  "
                  f"{np.mean([r['regret'] for r in sel]):>6.3f}  "
                  f"{sum(r['rack_tipped'] for r in sel):>6}  {sum(r['stuck'] for r in sel):>5}")
    _write_json(args.json, rows)
    cautious = len(people) - 1
    chosen = next(r for r in rows if r["condition"] == "cu" and r["adaptive"]
                  and r["participant"] == cautious)
    out = plot_apple(chosen, args.out, title=(
        f"CU, adaptive, most cautious participant: {chosen['answers']} answers; route "
        f"{chosen['route']:.2f}, clearance {chosen['clearance']:.2f} m, speed "
        f"{chosen['speed']:.2f} m/s"))
    print(f"learned best trajectory (CU, adaptive rule, most cautious participant): route "
          f"{chosen['route']:.2f}, clearance {chosen['clearance']:.2f} m, speed "
          f"{chosen['speed']:.2f} m/s -> {chosen['time']:.1f} s, plant impulse "
          f"{chosen['plant_impulse']:.1f} N s, rack clearance {chosen['rack_clearance']:.2f} m, "
          f"tipped {chosen['rack_tipped']}, stuck {chosen['stuck']}; {chosen['answers']} "
          f"queries asked; figure written to {out}")
    return 0


def _widths(args: argparse.Namespace) -> str:
    return ("hand-tuned kernel widths, the paper's queries" if args.hand_tuned
            else "fitted kernel widths")


_HAND_TUNED = ("the conditions' hand-tuned kernel width with the paper's queries (the "
               "comparison row) instead of fitted widths with the library's queries")


def add_commands(sub: Any) -> None:
    """Registers ``uupl robot tabletop`` and ``uupl robot apple``."""
    robot = sub.add_parser("robot", help="the robot experiments in simulation",
                           description="The paper's robot experiments (Sec. IV-C).")
    rsub = robot.add_subparsers(dest="robot_task", required=True)
    tab = rsub.add_parser("tabletop", help="tabletop delivery: A* on the learned map",
                          description="Learns the tabletop importance map from the eight "
                          "simulated participants (NU, UU, CU and two baselines), plans the "
                          "cup's path with A*, slows down where the unified std is high, "
                          "prints the regret and writes a PNG.")
    tab.add_argument("--learner", default="cu", help="learner drawn in the PNG (cu)")
    tab.add_argument("--queries", type=int, default=20, help="answers per trial (20)")
    tab.add_argument("--trials", type=int, default=3,
                     help="trials per participant and learner (3)")
    tab.add_argument("--quick", action="store_true", help="2 participants, 1 trial")
    tab.add_argument("--json", default=None, help="write every session to this JSON file")
    tab.add_argument("--seed", type=int, default=0, help="seed of the first trial (0)")
    tab.add_argument("--out", default="uupl-tabletop.png", help="PNG (uupl-tabletop.png)")
    tab.add_argument("--hand-tuned", action="store_true", help=_HAND_TUNED)
    tab.set_defaults(run=_checked(_tabletop))
    app = rsub.add_parser("apple", help="apple pick-and-place in rapier",
                          description="Learns the person's reward over (route, clearance, "
                          "speed) of the Stretch trajectory from rapier rollouts for the eight "
                          "simulated participants, with 20 answers and with the adaptive rule, "
                          "for NU, UU and CU; prints the answers asked and the learned best "
                          "trajectory's outcome and writes a PNG top view.")
    app.add_argument("--queries", type=int, default=20, help="answers before the rule (20)")
    app.add_argument("--max-queries", type=int, default=60, help="cap of the rule (60)")
    app.add_argument("--trials", type=int, default=3,
                     help="trials per participant, condition and rule (3)")
    app.add_argument("--grid", type=int, default=6, help="grid points per axis (6)")
    app.add_argument("--threshold", type=float, default=APPLE_VARIANCE_DROP,
                     help=f"variance drop at which the adaptive rule stops "
                     f"({APPLE_VARIANCE_DROP})")
    app.add_argument("--seed", type=int, default=0, help="seed (0)")
    app.add_argument("--quick", action="store_true", help="2 participants, 1 trial, 4^3 grid")
    app.add_argument("--json", default=None, help="write every session to this JSON file")
    app.add_argument("--out", default="uupl-apple.png", help="PNG (uupl-apple.png)")
    app.add_argument("--hand-tuned", action="store_true", help=_HAND_TUNED)
    app.set_defaults(run=_checked(_apple))


def _checked(fn: Any) -> Any:
    def run(args: argparse.Namespace) -> int:
        for name in ("queries", "trials"):
            if getattr(args, name) < 1:
                print(f"uupl robot: --{name} must be at least 1", file=sys.stderr)
                return 2
        return int(fn(args))

    return run
