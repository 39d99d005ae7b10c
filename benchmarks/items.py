"""Many answers over a fixed set of items: uupl against BoTorch's PairwiseGP and choix.

What is measured
----------------
``M`` items are random points in the unit square (2-D features). Their utility is one
draw of a zero-mean GP with an RBF kernel of lengthscale 0.25, by 512 random Fourier
features (seeded per run; not a function uupl was tuned on). A simulated person compares
random pairs of distinct items: the answer is the sign of the utility gap plus Gaussian
noise (sd 10 % of the utilities' range), and the confidence level is cut from the noisy
gap at 30 / 15 / 5 % of the range (level 1 above 30 %, ..., level 4 below 5 %).

Each method sees the same answers and is scored by the Spearman rank correlation between
its estimated utilities of the ``M`` items and the true ones, and by wall-clock time
(best of ``--reps`` runs of one batch fit on the whole data):

* ``uupl``: ``PreferenceModel(RBF(lengthscale=l), hyperparameters="fixed")`` with its
  designed levels and GMM, ``add_many`` of all answers (Newton picks its space: point
  space here), utilities = the posterior mean at the items (``predict_mean``; at an item
  no answer touched, what the kernel carries over from its neighbours).
* ``uupl (fitted)``: the default model's fit, ``PreferenceModel(bounds=[[0, 1], [0, 1]],
  hyperparameters="fixed")``, ``add_many``, then one ``fit_hyperparameters()``: ARD
  lengthscales by the EP evidence and, by the default ``answer_noise="auto"``, the
  person's answer noise where there are many answers over few items (at least twice as
  many distinct pairs as items: every case here but 1 answer per item). Where the model
  allows that fit (2e9 answers x items^2: the 100-item cases). Its time includes the fit.
* ``uupl (pair space)``: the same as ``uupl`` with ``solver="pair"`` (what uupl did
  before point-space Newton), where it fits in memory and time (``--pair-max``).
* ``BoTorch``: ``PairwiseGP`` with the same frozen kernel (``ScaleKernel(RBF)``,
  outputscale 1, lengthscale ``l``) and its probit likelihood; no confidence levels (it
  has no place for them); its constructor computes the Laplace MAP, utilities =
  ``model.utility``. Skipped above ``--botorch-max`` answers.
* ``choix ilsr``: ``choix.ilsr_pairwise(M, answers, alpha=0.01)`` (Bradley-Terry by
  iterative Luce spectral ranking, the standard tool for item rankings).
* ``choix opt``: ``choix.opt_pairwise(M, answers, alpha=0.01)`` (the regularised
  Bradley-Terry maximum likelihood by Newton-CG).

Continuous sets (``--continuous``): every answer compares two fresh random points of
the unit square (``n`` answers, ``2 n`` distinct points; the same utility and person);
scored by Pearson r between the posterior mean and the utility at 2000 held-out
points. ``uupl`` then runs its automatic choice (pair space up to 4096 answers, the
sparse model above), ``uupl (sparse)`` the sparse model with at most 512 inducing
points at every size; BoTorch up to ``--botorch-max-continuous`` answers. choix does
not apply (no item is compared twice).

The lengthscale ``l`` is the centre of uupl's default lengthscale prior for the unit
square, ``sqrt(d / 12)`` = 0.41 (``uupl.LengthscalePrior``'s median), not the utility's
0.25: no method is told the truth. choix's ``alpha`` is its documented small
regulariser. Nothing here was tuned on these utilities.

Run::

    python3 benchmarks/items.py             # ratios 1..100 answers per item, M = 100
    python3 benchmarks/items.py --large     # adds 1e5 and 1e6 answers over 1000 items
    python3 benchmarks/items.py --continuous  # adds 2,000 and 10,000 answers between
                                              # fresh points (sparse against dense)
    python3 benchmarks/items.py --quick     # a smoke run (CI-sized)

BoTorch and choix are optional (``pip install botorch choix``); missing ones are skipped.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

import uupl

SEED = 0
D = 2
TRUE_LENGTHSCALE = 0.25
NOISE = 0.10
CUTS = (0.30, 0.15, 0.05)


def utility(rng: np.random.Generator, x: np.ndarray) -> np.ndarray:
    """One GP draw (RBF, lengthscale ``TRUE_LENGTHSCALE``) at the rows of ``x``."""
    n_feat = 512
    w = rng.normal(size=(n_feat, x.shape[1])) / TRUE_LENGTHSCALE
    b = rng.uniform(0, 2 * np.pi, n_feat)
    a = rng.normal(size=n_feat)
    return np.sqrt(2.0 / n_feat) * np.cos(x @ w.T + b) @ a


def make_data(m: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Items ``(m, D)``, true utilities ``(m,)``, answers ``(n, 2)`` as ``[winner, loser]``
    item indices, and levels ``(n,)``."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(size=(m, D))
    u = utility(rng, x)
    span = float(u.max() - u.min())
    i = rng.integers(0, m, n)
    j = (i + rng.integers(1, m, n)) % m  # distinct from i
    gap = u[i] - u[j] + rng.normal(scale=NOISE * span, size=n)
    winner = np.where(gap > 0, i, j)
    loser = np.where(gap > 0, j, i)
    g = np.abs(gap) / span
    levels = np.select([g > CUTS[0], g > CUTS[1], g > CUTS[2]], [1, 2, 3], 4)
    return x, u, np.stack([winner, loser], axis=1), levels


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman rank correlation (average ranks for ties)."""

    def ranks(v: np.ndarray) -> np.ndarray:
        order = np.argsort(v, kind="stable")
        r = np.empty(len(v))
        r[order] = np.arange(len(v), dtype=float)
        # average the ranks of equal values
        _, inv, counts = np.unique(v, return_inverse=True, return_counts=True)
        sums = np.bincount(inv, weights=r)
        return np.asarray(sums[inv] / counts[inv])

    return float(np.corrcoef(ranks(a), ranks(b))[0, 1])


def best_time(fn: Callable[[], np.ndarray], reps: int) -> tuple[float, np.ndarray]:
    """Best wall-clock time of ``reps`` calls, and the last call's utilities."""
    best, out = math.inf, np.zeros(0)
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


LENGTHSCALE = math.sqrt(D / 12.0)
# the most EP work (answers x items^2) an explicit hyperparameter fit takes on
EP_WORK_LIMIT = 2_000_000_000


def uupl_fit(x: np.ndarray, ans: np.ndarray, levels: np.ndarray, solver: str) -> np.ndarray:
    m = uupl.PreferenceModel(
        uupl.RBF(lengthscale=LENGTHSCALE), hyperparameters="fixed", solver=solver
    )
    m.add_many(x[ans[:, 0]], x[ans[:, 1]], levels)
    # the posterior mean at every item (an item no answer touched gets what its
    # neighbours say)
    return np.asarray(m.predict_mean(x))


def uupl_fitted(x: np.ndarray, ans: np.ndarray, levels: np.ndarray) -> np.ndarray:
    m = uupl.PreferenceModel(bounds=[[0.0, 1.0]] * D, hyperparameters="fixed")
    m.add_many(x[ans[:, 0]], x[ans[:, 1]], levels)
    m.fit_hyperparameters()
    return np.asarray(m.predict_mean(x))


def uupl_continuous(
    w: np.ndarray, lo: np.ndarray, levels: np.ndarray, test: np.ndarray, solver: str
) -> np.ndarray:
    m = uupl.PreferenceModel(
        uupl.RBF(lengthscale=LENGTHSCALE), hyperparameters="fixed", solver=solver
    )
    m.add_many(w, lo, levels)
    return np.asarray(m.predict_mean(test))


def continuous_data(
    n: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``n`` answers between fresh points: points ``(2n, D)``, ``[winner, loser]``
    indices, levels, 2000 held-out points and their utilities."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(size=(2 * n + 2000, D))
    u = utility(rng, x)
    span = float(u.max() - u.min())
    i, j = np.arange(0, 2 * n, 2), np.arange(1, 2 * n, 2)
    gap = u[i] - u[j] + rng.normal(scale=NOISE * span, size=n)
    ans = np.stack([np.where(gap > 0, i, j), np.where(gap > 0, j, i)], axis=1)
    g = np.abs(gap) / span
    levels = np.select([g > CUTS[0], g > CUTS[1], g > CUTS[2]], [1, 2, 3], 4)
    return x[: 2 * n], ans, levels, x[2 * n :], u[2 * n :]


def continuous_methods(
    args: argparse.Namespace,
    n: int,
    x: np.ndarray,
    ans: np.ndarray,
    lv: np.ndarray,
    test: np.ndarray,
    bt: Any,
) -> list[tuple[str, Callable[[], np.ndarray]]]:
    """The methods that run on one continuous case, as ``(name, predict)``."""
    w, lo = x[ans[:, 0]], x[ans[:, 1]]
    methods: list[tuple[str, Callable[[], np.ndarray]]] = [
        ("uupl", lambda: uupl_continuous(w, lo, lv, test, "auto")),
        ("uupl (sparse)", lambda: uupl_continuous(w, lo, lv, test, "sparse")),
    ]
    if bt is not None and n <= args.botorch_max_continuous:
        methods.append(("BoTorch", lambda: bt.predict(x, ans, test)))
    return methods


def run_continuous(args: argparse.Namespace, bt: Any, rows: list[dict[str, Any]]) -> None:
    for n in args.continuous_sizes:
        x, ans, lv, test, ut = continuous_data(n, SEED + 7 * n)
        for name, fn in continuous_methods(args, n, x, ans, lv, test, bt):
            t, est = best_time(fn, 1)
            r = float(np.corrcoef(est, ut)[0, 1])
            rows.append({"items": 2 * n, "answers": n, "method": name, "seconds": t, "pearson": r})
            print(
                f"{2 * n:>6} {n:>8} {'fresh':>8} | {name:<18} {t:>8.4f} {r:>8.4f} (r)", flush=True
            )


def botorch_side() -> Any:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import torch
            from botorch.models import PairwiseGP
            from gpytorch.kernels import RBFKernel, ScaleKernel
    except ImportError:
        return None
    torch.set_default_dtype(torch.float64)
    torch.set_num_threads(2)

    def model(x: np.ndarray, ans: np.ndarray) -> Any:
        base = RBFKernel()
        base.lengthscale = LENGTHSCALE
        cov = ScaleKernel(base)
        cov.outputscale = 1.0
        for p in cov.parameters():
            p.requires_grad_(False)
        np.random.seed(SEED)  # noqa: NPY002  (PairwiseGP's fsolve start)
        return PairwiseGP(torch.tensor(x), torch.tensor(ans, dtype=torch.long), covar_module=cov)

    class Side:
        @staticmethod
        def fit(x: np.ndarray, ans: np.ndarray) -> np.ndarray:
            return np.asarray(model(x, ans).utility.detach().numpy())

        @staticmethod
        def predict(x: np.ndarray, ans: np.ndarray, test: np.ndarray) -> np.ndarray:
            mdl = model(x, ans)
            # the joint posterior over the test points (its mean is the marginal one; a
            # batch of q = 1 posteriors takes minutes and trips MKL, see bench_python.py)
            with torch.no_grad():
                post = mdl.posterior(torch.tensor(test))
            return np.asarray(post.mean.reshape(-1).numpy())

    return Side


def choix_side() -> Any:
    try:
        import choix
    except ImportError:
        return None
    return choix


def case_methods(
    args: argparse.Namespace,
    m: int,
    n: int,
    x: np.ndarray,
    ans: np.ndarray,
    lv: np.ndarray,
    bt: Any,
    choix: Any,
) -> list[tuple[str, Callable[[], np.ndarray]]]:
    """The methods that run on one case, as ``(name, fit)``."""
    methods: list[tuple[str, Callable[[], np.ndarray]]] = [
        ("uupl", lambda: uupl_fit(x, ans, lv, "auto")),
    ]
    if n * m * m <= EP_WORK_LIMIT:
        methods.append(("uupl (fitted)", lambda: uupl_fitted(x, ans, lv)))
    if n <= args.pair_max:
        methods.append(("uupl (pair space)", lambda: uupl_fit(x, ans, lv, "pair")))
    if bt is not None and n <= args.botorch_max:
        methods.append(("BoTorch", lambda: bt.fit(x, ans)))
    if choix is not None:
        data = [tuple(a) for a in ans.tolist()]
        methods.append(("choix ilsr", lambda: choix.ilsr_pairwise(m, data, alpha=0.01)))
        if n <= args.opt_max:
            methods.append(("choix opt", lambda: choix.opt_pairwise(m, data, alpha=0.01)))
    return methods


def run(args: argparse.Namespace) -> dict[str, Any]:
    cases: list[tuple[int, int]] = [(100, 100 * r) for r in args.ratios]
    if args.large:
        cases += [(1000, 100_000), (1000, 1_000_000)]
    bt = botorch_side() if not args.no_botorch else None
    choix = choix_side()
    rows = []
    print(
        f"{'items':>6} {'answers':>8} {'per item':>8} | {'method':<18} {'time s':>8} "
        f"{'spearman':>8}"
    )
    for m, n in cases:
        x, u, ans, lv = make_data(m, n, SEED + n)
        methods = case_methods(args, m, n, x, ans, lv, bt, choix)
        for name, fn in methods:
            reps = args.reps if n <= 20_000 else 1
            t, est = best_time(fn, reps)
            rho = spearman(est, u)
            rows.append({"items": m, "answers": n, "method": name, "seconds": t, "spearman": rho})
            print(f"{m:>6} {n:>8} {n / m:>8.0f} | {name:<18} {t:>8.4f} {rho:>8.4f}", flush=True)
    if args.continuous:
        run_continuous(args, bt, rows)
    return {
        "rows": rows,
        "lengthscale": LENGTHSCALE,
        "uupl": uupl.__version__ if hasattr(uupl, "__version__") else "dev",
        "threads": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ratios", type=int, nargs="+", default=[1, 3, 10, 30, 100])
    p.add_argument("--large", action="store_true", help="add 1e5 and 1e6 answers, 1000 items")
    p.add_argument("--quick", action="store_true", help="ratios 1 and 10 only, one run each")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--pair-max", type=int, default=4000)
    p.add_argument("--botorch-max", type=int, default=20_000)
    p.add_argument("--opt-max", type=int, default=100_000)
    p.add_argument("--no-botorch", action="store_true")
    p.add_argument("--continuous", action="store_true", help="answers between fresh points")
    p.add_argument("--continuous-sizes", type=int, nargs="+", default=[2000, 10_000])
    p.add_argument("--botorch-max-continuous", type=int, default=2000)
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args(argv)
    if args.quick:
        args.ratios, args.reps, args.large = [1, 10], 1, False
        args.continuous_sizes = [500]
    out = run(args)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
