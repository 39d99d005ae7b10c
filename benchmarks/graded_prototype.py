"""What the confidence level says about the size of the gap: a measurement, not a model.

Why this exists
---------------
With fitted lengthscales the simulation study stays below the paper's Table I on Sim 1
and Sim 2 (README, "The simulation study"; ``docs/hyperparameters.md``, "Asking under an
uncertain lengthscale"). Every fix tried on the lengthscales moved the fitted rows by
hundredths at most. This script asks whether the limit is the answer model instead.

The paper's likelihood reads an answer at level ``l`` as ``Phi((f_a - f_b) / u_l)``: it
says *which* option won and how sharply, never *by how much*. A person who says "very
confident" has, by the study's own definition, a reward gap above 25 % of the range, and
"very uncertain" one below 4 %. A graded (interval, ordinal-probit) answer model reads
exactly that:

    p(a preferred at level l | f) = Phi((hi_l - d) / w) - Phi((lo_l - d) / w),
    d = f_a - f_b,  [lo_l, hi_l) = s * [c_l, c_(l-1)),  c_0 = inf, c_4 = 0,  w = 0.03 s,

with ``c`` the assumed level cuts (``--cuts``; they need not be the person's), ``s`` the
range of ``f`` in prior standard deviations (fitted) and ``w`` a small answer noise
(``--width``, a fraction of ``s``).

What is measured
----------------
For every trial of ``uupl.sim.run_trials(task, "uupl")`` (the library's default model:
fitted ARD lengthscales, the library's queries), on the trial's own final answers:

* ``library``: the trial's final model, ``predict_mean`` on the task's grid;
* ``probit@ev``: the paper's probit with the designed levels, isotropic RBF, at the
  lengthscale where the probit's Laplace evidence peaks on the grid of lengthscales;
* ``probit@gr``: the same probit posterior at the lengthscale the graded evidence picks;
* ``graded``: the graded model's posterior mean at its own evidence peak (lengthscale
  and ``s`` on grids).

Scores are Pearson r against the task's reward on its grid. Every posterior here is a
Laplace approximation by a dense Newton solve in numpy (fine for a measurement on at most
a few hundred points; it is not the library's solver, has no GMM, and predicts the mean
only). The kernels work in the unit cube of the box; the lengthscale grid is 0.04 ... 0.5
box widths, without a prior; ``s`` runs over 1 ... 9. ``--function NAME`` runs a
``benchmarks/functions.py`` utility instead (``run_trials`` on a callable, 40 queries,
scored on that script's 2000 test points).

Run: ``python3 benchmarks/graded_prototype.py --task tabletop --trials 8`` (needs scipy;
about 20 s per task on 2 cores, driving about 2 min).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from scipy.special import log_ndtr

from uupl import sim

LENGTHSCALE_GRID = np.array([0.04, 0.055, 0.07, 0.1, 0.13, 0.155, 0.18, 0.21, 0.25, 0.35, 0.5])
SCALE_GRID = np.array([1.0, 1.5, 2.0, 3.0, 4.5, 6.0, 9.0])
LN_SQRT_2PI = 0.5 * np.log(2 * np.pi)


def rbf(x: np.ndarray, y: np.ndarray, lengthscale: float) -> np.ndarray:
    """The unit-variance RBF kernel matrix between the rows of ``x`` and ``y``."""
    d2 = ((x[:, None, :] - y[None, :, :]) ** 2).sum(-1)
    return np.exp(-0.5 * d2 / lengthscale**2)


def interval_terms(
    d: np.ndarray, lo: np.ndarray, hi: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``ln p``, ``d ln p / dd`` and ``d^2 ln p / dd^2`` of ``Phi((hi-d)/w) - Phi((lo-d)/w)``."""
    z1 = (lo - d) / w
    z2 = (hi - d) / w
    upper_tail = z1 > 0  # both z large: difference of upper tails is the accurate form
    la = np.where(upper_tail, log_ndtr(-z1), log_ndtr(z2))
    lb = np.where(upper_tail, log_ndtr(-z2), log_ndtr(z1))
    lp = la + np.log1p(-np.exp(np.minimum(lb - la, 0.0)))
    finite2 = np.isfinite(z2)
    z2f = np.where(finite2, z2, 0.0)
    r1 = np.exp(-0.5 * z1**2 - LN_SQRT_2PI - lp)
    r2 = np.where(finite2, np.exp(-0.5 * z2f**2 - LN_SQRT_2PI - lp), 0.0)
    g = -(r2 - r1) / w
    h = -((z2f * r2 - z1 * r1) + (r2 - r1) ** 2) / w**2
    return lp, g, h


def laplace(
    k: np.ndarray, a: np.ndarray, lo: np.ndarray, hi: np.ndarray, w: np.ndarray
) -> tuple[float, np.ndarray]:
    """Laplace log evidence and ``alpha`` (mean = ``K alpha``) by damped Newton."""
    n = k.shape[0]
    alpha = np.zeros(n)

    def objective(al: np.ndarray) -> float:
        f = k @ al
        return float(interval_terms(a @ f, lo, hi, w)[0].sum() - 0.5 * al @ f)

    current = objective(alpha)
    for _ in range(100):
        f = k @ alpha
        _, g, h = interval_terms(a @ f, lo, hi, w)
        big_w = a.T @ (-h[:, None] * a)
        target = np.linalg.solve(np.eye(n) + big_w @ k, big_w @ f + a.T @ g)
        step, t = target - alpha, 1.0
        while True:
            candidate = alpha + t * step
            value = objective(candidate)
            if value >= current - 1e-12 or t < 1e-6:
                break
            t *= 0.5
        alpha, done = candidate, abs(value - current) < 1e-10
        current = value
        if done:
            break
    _, _, h = interval_terms(a @ (k @ alpha), lo, hi, w)
    big_w = a.T @ (-h[:, None] * a)
    _, logdet = np.linalg.slogdet(np.eye(n) + k @ big_w)
    return current - 0.5 * logdet, alpha


def trial_scores(model, grid: np.ndarray, truth: np.ndarray, bounds: np.ndarray, cuts, width):
    """The four scores of one trial's final answers (see the module docs)."""
    lo_box, width_box = bounds[:, 0], bounds[:, 1] - bounds[:, 0]
    x = (np.asarray(model.points) - lo_box) / width_box
    comparisons = np.asarray(model.comparisons)
    u = np.asarray(model.levels.u)
    n, m = x.shape[0], len(comparisons)
    a = np.zeros((m, n))
    a[np.arange(m), comparisons[:, 0]] = 1.0
    a[np.arange(m), comparisons[:, 1]] = -1.0
    level = comparisons[:, 2]
    edges = np.concatenate([[np.inf], cuts, [0.0]])
    r = {"library": float(np.corrcoef(model.predict_mean(grid), truth)[0, 1])}
    grid = (grid - lo_box) / width_box
    rows = []
    for ls in LENGTHSCALE_GRID:
        kxx = rbf(x, x, ls) + 1e-8 * np.eye(n)
        kgx = rbf(grid, x, ls)
        ev_p, al_p = laplace(kxx, a, np.zeros(m), np.full(m, np.inf), u[level - 1])
        best = (-np.inf, np.zeros(n))
        for s in SCALE_GRID:
            lo, hi = s * edges[level], s * edges[level - 1]
            ev, al = laplace(kxx, a, lo, hi, np.full(m, width * s))
            if ev > best[0]:
                best = (ev, al)
        r_probit = float(np.corrcoef(kgx @ al_p, truth)[0, 1])
        r_graded = float(np.corrcoef(kgx @ best[1], truth)[0, 1])
        rows.append((ev_p, r_probit, best[0], r_graded))
    rows = np.array(rows)
    ip, ig = int(rows[:, 0].argmax()), int(rows[:, 2].argmax())
    r["probit@ev"] = float(rows[ip, 1])
    r["probit@gr"] = float(rows[ig, 1])
    r["graded"] = float(rows[ig, 3])
    r["ls_probit"] = float(LENGTHSCALE_GRID[ip])
    r["ls_graded"] = float(LENGTHSCALE_GRID[ig])
    return r


def main() -> None:
    """Runs the measurement and prints one row per trial and the means."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="tabletop", choices=["thermal", "tabletop", "driving"])
    p.add_argument(
        "--function", default=None, help="a benchmarks/functions.py utility instead of a task"
    )
    p.add_argument("--queries", type=int, default=None, help="default: the task's; 40")
    p.add_argument("--trials", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--noise", default=None, help="the person's probit noise / range: one, or four by level"
    )
    p.add_argument("--cuts", default="0.25,0.12,0.04", help="assumed level cuts / range")
    p.add_argument("--width", type=float, default=0.03, help="graded noise w / s")
    p.add_argument("--json", default=None)
    args = p.parse_args()
    cuts = np.array([float(c) for c in args.cuts.split(",")])
    kwargs: dict = {"seed": args.seed, "return_models": True}
    if args.function is None:
        task = sim.Task(args.task)
        target, bounds = args.task, np.asarray(task.bounds)
        grid = np.asarray(task.grid())
        truth = np.asarray(task.reward(grid))
        if args.queries is not None:
            kwargs["queries"] = args.queries
    else:
        import functions  # benchmarks/functions.py, next to this file

        fn = functions.all_functions()[args.function]
        prob = functions.problem(fn)
        target, bounds = fn.utility, fn.bounds
        grid, truth = prob.X_test, prob.u_test
        kwargs.update(bounds=bounds, grid=grid, queries=args.queries or 40)
    if args.noise is not None:
        noise = [float(v) for v in args.noise.split(",")]
        kwargs["noise"] = noise[0] if len(noise) == 1 else noise
    _, _, models = sim.run_trials(target, "uupl", args.trials, **kwargs)
    keys = ["library", "probit@ev", "probit@gr", "graded", "ls_probit", "ls_graded"]
    print(" ".join(f"{k:>10}" for k in keys))
    results = []
    for model in models:
        r = trial_scores(model, grid, truth, bounds, cuts, args.width)
        results.append(r)
        print(" ".join(f"{r[k]:10.3f}" for k in keys))
        sys.stdout.flush()
    means = {k: float(np.mean([r[k] for r in results])) for k in keys}
    print("mean " + " ".join(f"{k}={v:.4f}" for k, v in means.items()))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"args": vars(args), "trials": results, "mean": means}, fh, indent=1)


if __name__ == "__main__":
    main()
