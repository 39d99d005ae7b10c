"""Time per 20-query Sim 2 (tabletop) trial and its final accuracy (issue 36, item 4).

What is measured
----------------
The issue's target: a 20-query trial of the simulation study's Sim 2 (tabletop) at most
10 ms, 1000x the authors' code (10.2 s per trial). One trial is one call of
``uupl.sim.run_trials("tabletop", method, trials=1, queries=20, eval_every=20, seed=s)``:
a simulated person (the study's default, deterministic) answers 20 queries chosen by the
method, the model is refitted after every answer on the library's schedule, and Pearson r
of the posterior mean against the ground truth on the 101 x 101 grid is taken after the
last answer (only then, as the target counts it). Each trial is timed with
``time.perf_counter`` in one process, one trial at a time (so one core); the table gives,
per method, the median and the spread (min, max) of the time over ``--seeds`` seeds
(0, 1, ...), and the mean and the standard deviation of the final r.

Methods: ``uupl`` (the paper's model with fitted lengthscales, Table I's first row) and
``uupl-graded`` (the library's default likelihood, graded answers).

Usage
-----
::

    python benchmarks/sim2_trial.py                 # both methods, 10 seeds
    python benchmarks/sim2_trial.py --quick         # 3 seeds
    python benchmarks/sim2_trial.py --json sim2.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

from uupl import sim

METHODS = ("uupl", "uupl-graded")
QUERIES = 20


def trial(method: str, seed: int, queries: int) -> tuple[float, float]:
    """Seconds and final Pearson r of one trial."""
    t0 = time.perf_counter()
    _, r = sim.run_trials("tabletop", method, trials=1, queries=queries,
                          eval_every=queries, seed=seed)
    return time.perf_counter() - t0, float(r[0, -1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated keys")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--queries", type=int, default=QUERIES)
    ap.add_argument("--quick", action="store_true", help="3 seeds")
    ap.add_argument("--json", help="write the table to this file")
    args = ap.parse_args(argv)
    if args.quick:
        args.seeds = 3
    if args.seeds < 1 or args.queries < 1:
        ap.error("--seeds and --queries must be at least 1")
    methods = args.methods.split(",")
    # one untimed trial first: the extension's first call pays for loading and rayon's pool
    trial(methods[0], 0, 1)
    rows = []
    print("| method | trials | median ms | min ms | max ms | mean r | sd r |")
    print("|---|---|---|---|---|---|---|")
    for method in methods:
        runs = [trial(method, s, args.queries) for s in range(args.seeds)]
        times = [t for t, _ in runs]
        rs = [r for _, r in runs]
        row = {"method": method, "seeds": args.seeds, "queries": args.queries,
               "median_ms": 1e3 * statistics.median(times),
               "min_ms": 1e3 * min(times), "max_ms": 1e3 * max(times),
               "mean_r": statistics.fmean(rs),
               "sd_r": statistics.stdev(rs) if len(rs) > 1 else 0.0,
               "r": rs, "ms": [1e3 * t for t in times]}
        rows.append(row)
        print(f"| {method} | {args.seeds} | {row['median_ms']:.2f} | {row['min_ms']:.2f} "
              f"| {row['max_ms']:.2f} | {row['mean_r']:.3f} | {row['sd_r']:.3f} |")
        sys.stdout.flush()
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
