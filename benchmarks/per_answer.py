"""Per-answer cost of the default model in 2-6 D (issue 36, item 4).

What is measured
----------------
What a live study pays for each answer: the time from an answer arriving to the next pair
being ready, for the library's default model ``uupl.PreferenceModel(bounds=unit cube)``
(graded answers, GMM scaling, lengthscales and variance fitted on the library's refit
schedule, the library's query goal). One step is

1. ``uupl.ActiveLoop.record(model, a, b, outcome, level)``: add the answer (this runs the
   Laplace refit, and the hyperparameter refit when the schedule says so), then
2. ``loop.propose(model, q + 1)``: the next query,

timed together with ``time.perf_counter`` in one process. The person is
``uupl.sim.SimulatedPerson`` on ``u(x) = sum_i sin(3 x_i + i) / (1 + i)``. Each run asks
``--answers`` queries (50 by default); the table reports, per dimension, the median and
the 90th percentile of the per-answer time over the answers in each block of ten
(answers 1-10, 11-20, ...) pooled over ``--runs`` seeds, and the whole run's total.

Usage
-----
::

    python benchmarks/per_answer.py                   # d = 2..6, 50 answers, 3 runs
    python benchmarks/per_answer.py --quick           # d = 2, 4; 20 answers; 1 run
    python benchmarks/per_answer.py --json per_answer.json
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time

import numpy as np

import uupl
from uupl import sim


def utility(x: np.ndarray) -> float:
    """The benchmark's utility on the unit cube (every feature matters, less and less)."""
    return float(sum(math.sin(3.0 * v + i) / (1.0 + i) for i, v in enumerate(x)))


def run(d: int, answers: int, seed: int) -> tuple[list[float], list[float]]:
    """The per-answer times (seconds) of one run of ``answers`` queries in ``d`` D, and
    the part of each spent adding the answer (the rest is the next query)."""
    bounds = np.array([[0.0, 1.0]] * d)
    model = uupl.PreferenceModel(bounds=bounds)
    loop = uupl.ActiveLoop(bounds, seed=seed)
    # the utility's range over the cube, for the person's noise and level cuts
    probe = np.random.default_rng(seed).uniform(size=(2048, d))
    values = np.array([utility(x) for x in probe])
    person = sim.SimulatedPerson(float(values.max() - values.min()), seed=seed)
    times: list[float] = []
    adds: list[float] = []
    a, b = loop.propose(model, 1)
    for q in range(1, answers + 1):
        first, level = person.answer(utility(a), utility(b))
        t0 = time.perf_counter()
        uupl.ActiveLoop.record(model, a, b, "a" if first else "b", level)
        adds.append(time.perf_counter() - t0)
        if q < answers:
            a, b = loop.propose(model, q + 1)
        times.append(time.perf_counter() - t0)
    return times, adds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dims", default="2,3,4,5,6", help="comma-separated dimensions")
    ap.add_argument("--answers", type=int, default=50)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="d = 2, 4; 20 answers; 1 run")
    ap.add_argument("--json", help="write the table to this file")
    args = ap.parse_args(argv)
    if args.quick:
        args.dims, args.answers, args.runs = "2,4", 20, 1
    dims = [int(v) for v in args.dims.split(",")]
    if args.answers < 1 or args.runs < 1 or any(d < 1 for d in dims):
        ap.error("--answers, --runs and every dimension must be at least 1")
    rows = []
    print("| d | answers | median ms | p90 ms | of which adding (median ms) | total s per run |")
    print("|---|---|---|---|---|---|")
    for d in dims:
        runs = [run(d, args.answers, seed) for seed in range(args.runs)]
        total = statistics.median(sum(t) for t, _ in runs)
        for start in range(0, args.answers, 10):
            block = sorted(t for ts, _ in runs for t in ts[start:start + 10])
            add = statistics.median(t for _, ts in runs for t in ts[start:start + 10])
            med = statistics.median(block)
            p90 = block[min(len(block) - 1, math.ceil(0.9 * len(block)) - 1)]
            span = f"{start + 1}-{min(start + 10, args.answers)}"
            last = f"{total:.2f}" if start == 0 else ""
            print(f"| {d} | {span} | {1e3 * med:.2f} | {1e3 * p90:.2f} | {1e3 * add:.2f} "
                  f"| {last} |")
            rows.append({"d": d, "answers": span, "median_ms": 1e3 * med,
                         "p90_ms": 1e3 * p90, "add_median_ms": 1e3 * add, "total_s": total})
        sys.stdout.flush()
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
