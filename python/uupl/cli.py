"""The ``uupl`` command line."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import numpy as np


def _demo(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    import uupl
    from uupl import sim
    from uupl.plotting import reward_maps

    task = sim.Tabletop()
    # the default model fits its lengthscales in the task's box; --gamma fixes them
    kernel = uupl.RBF() if args.gamma is None else uupl.RBF(gamma=args.gamma)
    levels = uupl.UncertaintyLevels.design(kernel, branch=args.design)
    model = uupl.PreferenceModel(kernel, levels=levels, bounds=task.bounds,
                                 hyperparameters="fit" if args.gamma is None else "fixed",
                                 gmm=None if args.no_gmm else uupl.GmmScaling())
    person = sim.SimulatedPerson(task.reward_range, noise=args.noise, seed=args.seed)
    grid = task.grid()
    truth = task.reward(grid)
    bar = tqdm(total=args.queries, desc="tabletop", unit="query", file=sys.stderr,
               disable=args.quiet)
    accuracy = 0.0

    def on_answer(answers: int, r: float) -> None:
        nonlocal accuracy
        accuracy = r
        bar.update(1)
        bar.set_postfix(query=answers, r=f"{r:.4f}")

    start = time.perf_counter()
    # the project's one loop (the Rust example `tabletop` runs the same one)
    sim.run_loop(model, task, person, args.queries, seed=args.seed, on_answer=on_answer)
    elapsed = time.perf_counter() - start
    bar.close()
    mean, var = model.predict(grid)
    shape = task.grid_shape
    out = reward_maps(args.out, truth.reshape(shape), mean.reshape(shape),
                      np.sqrt(var).reshape(shape), extent=(-5.0, 5.0, -5.0, 5.0),
                      points=model.points,
                      title=f"tabletop, {args.queries} queries, Pearson r = {accuracy:.4f}")
    print(f"final accuracy (Pearson r on the 101 x 101 grid): {accuracy:.4f}")
    print(f"kernel: {model.kernel!r}")
    print(f"{args.queries} queries in {elapsed:.2f} s; figure written to {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``uupl``."""
    parser = argparse.ArgumentParser(prog="uupl", description=__doc__)
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command")
    demo = sub.add_parser(
        "demo",
        help="a simulated person answers actively chosen queries on the tabletop task",
        description="A simulated person answers actively chosen queries on the tabletop "
        "task (the paper's Simulation 2); prints the accuracy and writes a PNG of the "
        "true and learned reward maps and the unified standard deviation.",
    )
    demo.add_argument("--queries", type=int, default=50, help="number of queries (50)")
    demo.add_argument("--seed", type=int, default=0, help="random seed (0)")
    demo.add_argument("--out", default="uupl-demo.png", help="PNG to write (uupl-demo.png)")
    demo.add_argument("--gamma", type=float, default=None,
                      help="fix the RBF gamma instead of fitting the lengthscales "
                           "(default: fitted after every answer)")
    demo.add_argument("--design", choices=["rising", "decreasing"], default="rising",
                      help="level design (rising: the authors' code; decreasing: the paper)")
    demo.add_argument("--noise", type=float, default=None,
                      help="probit choice noise as a fraction of the reward range (none)")
    demo.add_argument("--no-gmm", action="store_true", help="switch the GMM scaling off")
    demo.add_argument("--quiet", action="store_true", help="no progress bar")
    rep = sub.add_parser(
        "reproduce",
        help="the simulation study: every method on the three tasks, tables and figures",
        description="Runs the paper's simulation study (Sec. IV-A/B) and writes Table I, "
        "answers-to-r=0.7, a JSON of every accuracy and PNG accuracy curves.",
    )
    rep.add_argument("--out", default="results", help="output folder (results)")
    rep.add_argument("--seed", type=int, default=0, help="seed of the first trial (0)")
    rep.add_argument("--trials", type=int, default=6, help="trials per method and task (6)")
    rep.add_argument("--eval-every", type=int, default=1,
                     help="record the accuracy every this many answers (1; Baseline 2 >= 5)")
    rep.add_argument("--noise", type=float, default=None,
                     help="probit choice noise of the simulated people (none)")
    rep.add_argument("--quick", action="store_true",
                     help="2 trials, fewer answers; fails if a baseline beats UUPL")
    rep.add_argument("--quiet", action="store_true", help="no progress bar")
    from uupl.elicit.cli import add_commands

    add_commands(sub)  # serve, elicit, sessions, export
    from uupl.robot import add_commands as add_robot_commands

    add_robot_commands(sub)  # robot tabletop, robot apple
    from uupl.report import add_command as add_report_command

    add_report_command(sub)  # report
    from uupl.elicit.pilot import add_command as add_pilot_command

    add_pilot_command(sub)  # pilot
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``uupl`` command."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from importlib.metadata import version

        print(version("uupl"))
        return 0
    if args.command == "demo":
        if args.queries < 1:
            parser.error("--queries must be at least 1")
        return _demo(args)
    if args.command == "reproduce":
        if args.trials < 2 or args.eval_every < 1:
            parser.error("--trials must be at least 2 and --eval-every at least 1")
        from uupl.reproduce import main as reproduce

        return reproduce(args)
    if getattr(args, "run", None) is not None:
        return int(args.run(args))
    parser.print_help()
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
