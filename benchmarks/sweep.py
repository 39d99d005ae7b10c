"""A sweep of simulation trials locally and through an executor: wall time, and whether
the numbers are the same bit for bit (``uupl.sim.run_trials(..., executor=...)``).

::

    python benchmarks/sweep.py --trials 40 --task tabletop --method uupl --workers 2
    python benchmarks/sweep.py --dask local          # a Dask LocalCluster of --workers processes
    python benchmarks/sweep.py --dask tcp://scheduler:8786      # a running Dask cluster

Local: the native runner's threads (one trial per thread). Executor: a forkserver
``ProcessPoolExecutor(workers)``, one trial per work unit (``--chunksize``), or Dask
(``--dask local``: a ``LocalCluster`` of ``--workers`` single-threaded processes, or the
scheduler at the address). Prints one line per run and exits 1 if the numbers differ.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import importlib
import multiprocessing
import os
import sys
import time
from typing import Any

from uupl import sim


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--task", default="tabletop")
    ap.add_argument("--method", default="uupl")
    ap.add_argument("--queries", type=int, default=None)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--chunksize", type=int, default=1)
    ap.add_argument("--dask", metavar="ADDRESS", default=None)
    args = ap.parse_args(argv)
    kw: dict[str, Any] = dict(trials=args.trials, queries=args.queries, seed=0)

    t0 = time.perf_counter()
    local = sim.run_trials(args.task, args.method, **kw)
    t_local = time.perf_counter() - t0
    print(f"{args.trials} trials of {args.task} / {args.method} on {os.cpu_count()} cores; "
          f"local threads: {t_local:.2f} s")

    close: Any
    if args.dask:
        distributed: Any = importlib.import_module("distributed")
        client = distributed.Client(
            distributed.LocalCluster(n_workers=args.workers, threads_per_worker=1,
                                     dashboard_address=None)
            if args.dask == "local" else args.dask)
        ex, close, name = client.get_executor(), client.close, f"dask {args.dask}"
    else:
        pool = cf.ProcessPoolExecutor(args.workers,
                                      mp_context=multiprocessing.get_context("forkserver"))
        ex, close, name = pool, pool.shutdown, f"ProcessPoolExecutor({args.workers})"
    try:
        t0 = time.perf_counter()
        remote = sim.run_trials(args.task, args.method, executor=ex, chunksize=args.chunksize,
                                **kw)
        t_remote = time.perf_counter() - t0
    finally:
        close()
    same = all(a.tobytes() == b.tobytes() and a.shape == b.shape
               for a, b in zip(local, remote, strict=True))
    print(f"{name}, chunksize {args.chunksize}: {t_remote:.2f} s (processes started "
          f"inside); numbers {'identical' if same else 'DIFFERENT'}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
