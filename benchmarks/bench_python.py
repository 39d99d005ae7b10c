"""Wall-clock benchmark of the uupl Python bindings, optionally against BoTorch's PairwiseGP.

What is measured
----------------
All jobs are 2-D on ``[-5, 5]^2`` with a smooth synthetic reward; the comparisons (fresh
uniform pairs, a probit-noisy answer and a confidence level 1..4 from the reward gap) are
generated deterministically from ``numpy.random.default_rng(SEED)``. The kernel is an RBF
with ``gamma = 0.5``. Every time is the best of several repeats of ``time.perf_counter``.

* ``fit N=100`` / ``fit N=1000``: a model built from scratch,
  ``PreferenceModel(k, levels=L, gmm=None).add_many(W, Lo, levels)``.
* ``add one, N=100``: one more comparison and a refit, ``m.add(w, l, level=2)`` on a
  copy of the ``N = 100`` model (the copy is made outside the timed region).
* ``predict grid, N=50``: posterior mean and variance on the 101 x 101 grid
  (10,201 points) of a model with ``N = 50``.
* ``next_query, N=50``: the most informative next pair in the box (uupl only).
* ``hyperparameter fit, N=50, 2-D`` and ``N=200, 6-D``: the ARD lengthscales of the
  default model (``PreferenceModel(bounds=unit cube)``) fitted to answers about
  ``sum_i sin(3 x_i + i) / (1 + i)`` on random pairs, ``m.fit_hyperparameters()`` on a
  fresh copy of a model built with ``hyperparameters="fixed"`` (EP evidence; the model
  starts at the prior's centre, which is also the first restart, so 2 starts).
  BoTorch: ``fit_gpytorch_mll`` on a copy of a ``PairwiseGP`` built on the same points
  and comparisons with its default kernel and priors (outside the timed region). The two
  fits maximise different objectives (EP with levels against BoTorch's Laplace evidence
  with its lengthscale and outputscale priors), so this compares what a user waits for,
  not the same arithmetic.

BoTorch comparison
------------------
When ``botorch`` is importable the same fits and predictions are timed with
``botorch.models.PairwiseGP`` at *fixed, equal* hyperparameters (no hyperparameter
fitting), so both libraries compute the same Laplace posterior:

* likelihood: BoTorch's probit is ``Phi((f_w - f_l) / sqrt(2))``, so uupl uses
  ``UncertaintyLevels.constant(sqrt(2))`` (all four levels share ``u = sqrt(2)``) and
  ``gmm=None`` (no variance scaling: the unified variance equals the plain one);
* kernel: GPyTorch's ``RBFKernel`` is ``exp(-|x - x'|^2 / (2 l^2))``, i.e.
  ``gamma = 1 / (2 l^2)``: ``lengthscale = 1`` for ``gamma = 0.5``, wrapped in a
  ``ScaleKernel`` (PairwiseGP insists on one) with ``outputscale = 1``; all kernel
  parameters have ``requires_grad = False`` and nothing calls ``fit_gpytorch_mll``;
* mean: PairwiseGP's ``ConstantMean`` starts at 0 and is frozen by PairwiseGP itself;
* data: BoTorch gets exactly uupl's unique points (``m.points``, in order of first
  appearance) and its ``[winner, loser]`` index pairs (``m.comparisons[:, :2]``);
* float64 throughout and ``torch.set_num_threads(2)``.

PairwiseGP computes the MAP utility in its constructor (and in ``set_train_data``) via
``PairwiseGP._update``: ``scipy.optimize.fsolve`` from a random start (the global NumPy
RNG, seeded here) plus two torch Newton steps. The MAP is ``model.utility``;
``model.posterior(X)`` is the Gaussian posterior of the latent ``f``.

Predictions need care on the BoTorch side. ``posterior(X)`` with ``X`` of shape
``(n, d)`` is a *joint* posterior over all ``n`` points: PairwiseGP builds the full
``n x n`` predictive covariance and Cholesky-factors it, which for the 10,201-point grid
is rank-deficient, so it retries with a diagonal jitter (``1e-6`` by default); the
returned variance is then larger by exactly that jitter, and the call takes tens of
seconds. The marginal predictions uupl returns correspond to a batch of ``q = 1``
posteriors, ``posterior(X.unsqueeze(-2))``, which needs no jitter; that is the call
compared in the table. The joint call is timed once, in normal mode only, for reference.

Two BoTorch details matter for the agreement check:

* ``PairwiseProbitLikelihood`` clamps ``z = (f_w - f_l) / sqrt(2)`` to ``[-3, 3]``
  (``_zlim = 3``) in its gradient and Hessian, so once the MAP has a comparison with
  ``|z| > 3`` BoTorch solves a slightly different problem than the exact probit. That
  does not happen at ``N <= 100`` here, but it does at ``N = 1000`` (latent modes differ
  by ~3e-2); normal mode shows it and refits BoTorch with the clamp removed (a
  likelihood subclass with ``_zlim = inf``), after which the modes agree to ~1e-6. The
  rest is BoTorch's: at ``N = 1000`` (2000 points) the kernel matrix is singular to
  working precision (condition ~1e20) and PairwiseGP's Newton steps go through its
  (jittered) Cholesky factor; the residual of the mode equation ``f = K grad log p``
  is ~1e-13 at uupl's mode and ~1e-6 at BoTorch's.
* With 2 threads, torch 2.x's batched ``torch.linalg.solve`` (MKL) fails for matrices
  of about 160 x 160 and larger ("Intel oneMKL ERROR: Parameter 6 was incorrect on
  entry to DLASWP") and does not return, and PairwiseGP's ``q = 1`` batch posterior
  uses exactly that. The timed prediction (``N = 50``, 100 points) is below the limit;
  the agreement predictions (up to 200 points) run with one thread.

Another process may be using the CPU, so the numbers are indicative only.

Usage
-----
::

    python3 benchmarks/bench_python.py             # normal mode (about 1-2 minutes)
    python3 benchmarks/bench_python.py --quick     # fewer repeats, no joint BoTorch call
    python3 benchmarks/bench_python.py --json results.json

BoTorch is optional: ``pip install botorch`` (or ``pip install 'uupl[bench]'``).
"""

from __future__ import annotations

import argparse
import copy
import importlib.metadata
import json
import os
import pickle
import platform
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

import uupl

SEED = 0
GAMMA = 0.5
LENGTHSCALE = (1.0 / (2.0 * GAMMA)) ** 0.5  # gamma = 1 / (2 l^2)
U_BOTORCH = 2.0**0.5  # BoTorch's probit: Phi((f_w - f_l) / sqrt(2))
BOUNDS = np.array([[-5.0, 5.0], [-5.0, 5.0]])
N_FIT = (100, 1000)
N_ADD = 100
N_PREDICT = 50
N_AGREE = (50, 100)
N_HYPER = ((50, 2), (200, 6))  # (answers, dimension) of the hyperparameter fits


# ---------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------


def reward(X: np.ndarray) -> np.ndarray:
    """A smooth 2-D reward on [-5, 5]^2: two bumps and a gentle wave."""
    x, y = X[:, 0], X[:, 1]
    return (
        2.0 * np.exp(-((x - 1.5) ** 2 + (y + 1.0) ** 2) / 6.0)
        - 1.5 * np.exp(-((x + 2.5) ** 2 + (y - 2.5) ** 2) / 4.0)
        + 0.3 * np.sin(x) * np.cos(0.5 * y)
    )


def make_comparisons(n: int, seed: int = SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` answered comparisons ``(W, Lo, levels)``: uniform pairs in the box, the
    winner by the reward plus probit noise, the level (1 very confident .. 4 very
    uncertain) by the size of the reward gap. A prefix of a longer run is the shorter run.
    """
    rng = np.random.default_rng(seed)
    XA = rng.uniform(BOUNDS[:, 0], BOUNDS[:, 1], size=(n, 2))
    XB = rng.uniform(BOUNDS[:, 0], BOUNDS[:, 1], size=(n, 2))
    noise = rng.standard_normal(n)
    gap = reward(XA) - reward(XB)
    a_wins = gap + 0.3 * noise > 0.0
    W = np.where(a_wins[:, None], XA, XB)
    Lo = np.where(a_wins[:, None], XB, XA)
    levels = 4 - np.searchsorted([0.2, 0.5, 1.0], np.abs(gap), side="right")
    return W, Lo, levels.astype(np.int64)


def make_unit_comparisons(n: int, d: int, seed: int = SEED) -> tuple[np.ndarray, ...]:
    """``n`` answers in the unit cube of dimension ``d`` for the hyperparameter fits:
    uniform pairs, the winner by ``sum_i sin(3 x_i + i) / (1 + i)`` (no noise), the
    level by the gap as in the Rust bench (cuts at 0.15, 0.5 and 1)."""
    rng = np.random.default_rng(seed + d)
    XA = rng.random((n, d))
    XB = rng.random((n, d))

    def f(X: np.ndarray) -> np.ndarray:
        return sum(np.sin(3.0 * X[:, i] + i) / (1.0 + i) for i in range(d))

    gap = f(XA) - f(XB)
    a_wins = gap >= 0.0
    W = np.where(a_wins[:, None], XA, XB)
    Lo = np.where(a_wins[:, None], XB, XA)
    levels = 4 - np.searchsorted([0.15, 0.5, 1.0], np.abs(gap), side="right")
    return W, Lo, levels.astype(np.int64)


def hyper_model(n: int, d: int) -> uupl.PreferenceModel:
    """The default model on the unit cube (ARD RBF, designed levels, GMM) with ``n``
    answers, its lengthscales not yet fitted (``hyperparameters="fixed"``)."""
    W, Lo, lv = make_unit_comparisons(n, d)
    m = uupl.PreferenceModel(bounds=[[0.0, 1.0]] * d, hyperparameters="fixed")
    m.add_many(W, Lo, lv)
    return m


def grid(n: int = 101) -> np.ndarray:
    """The ``n x n`` grid on the box as an ``(n^2, 2)`` array."""
    g = np.linspace(-5.0, 5.0, n)
    GX, GY = np.meshgrid(g, g)
    return np.column_stack([GX.ravel(), GY.ravel()])


# ---------------------------------------------------------------------------
# timing
# ---------------------------------------------------------------------------


@dataclass
class Timing:
    best: float
    runs: int
    last: Any = None


def best_of(
    fn: Callable[[Any], object],
    repeats: int,
    budget: float,
    setup: Callable[[], Any] | None = None,
    min_runs: int = 1,
) -> Timing:
    """Best wall time of ``fn(setup())`` over at most ``repeats`` runs; stops early once
    ``budget`` seconds of timed work have been spent, after at least ``min_runs`` runs.
    ``setup`` runs outside the timed region. ``Timing.last`` is the last return value."""
    best, spent, runs, last = float("inf"), 0.0, 0, None
    while runs < repeats and (runs < min_runs or spent < budget):
        arg = setup() if setup is not None else None
        t0 = time.perf_counter()
        last = fn(arg)
        dt = time.perf_counter() - t0
        best, spent, runs = min(best, dt), spent + dt, runs + 1
    return Timing(best, runs, last)


@dataclass
class Row:
    job: str
    uupl_s: float | None = None
    botorch_s: float | None = None
    uupl_runs: int = 0
    botorch_runs: int = 0
    note: str = ""

    @property
    def ratio(self) -> float | None:
        if self.uupl_s is None or self.botorch_s is None:
            return None
        return self.botorch_s / self.uupl_s


@dataclass
class Results:
    meta: dict[str, Any] = field(default_factory=dict)
    rows: list[Row] = field(default_factory=list)
    agreement: dict[str, float] = field(default_factory=dict)

    def row(self, job: str) -> Row:
        for r in self.rows:
            if r.job == job:
                return r
        r = Row(job)
        self.rows.append(r)
        return r


# ---------------------------------------------------------------------------
# uupl
# ---------------------------------------------------------------------------


def uupl_model(levels: uupl.UncertaintyLevels, n: int) -> uupl.PreferenceModel:
    W, Lo, lv = make_comparisons(n)
    m = uupl.PreferenceModel(uupl.RBF(gamma=GAMMA), levels=levels, gmm=None)
    m.add_many(W, Lo, lv)
    return m


def bench_uupl(res: Results, levels: uupl.UncertaintyLevels, reps: int, budget: float) -> None:
    k = uupl.RBF(gamma=GAMMA)
    for n in N_FIT:
        W, Lo, lv = make_comparisons(n)

        def fit(_: object, W: np.ndarray = W, Lo: np.ndarray = Lo, lv: np.ndarray = lv) -> None:
            m = uupl.PreferenceModel(k, levels=levels, gmm=None)
            m.add_many(W, Lo, lv)

        t = best_of(fit, reps, budget)
        r = res.row(f"fit N={n}")
        r.uupl_s, r.uupl_runs = t.best, t.runs

    W, Lo, _ = make_comparisons(N_ADD + 1)
    base = uupl_model(levels, N_ADD)
    blob = pickle.dumps(base)
    t = best_of(
        lambda m: m.add(W[N_ADD], Lo[N_ADD], level=2),
        reps,
        budget,
        setup=lambda: pickle.loads(blob),
    )
    r = res.row(f"add one + refit, N={N_ADD}")
    r.uupl_s, r.uupl_runs = t.best, t.runs

    X = grid()
    m50 = uupl_model(levels, N_PREDICT)
    t = best_of(lambda _: m50.predict(X), reps, budget)
    r = res.row(f"predict 101x101, N={N_PREDICT}")
    r.uupl_s, r.uupl_runs = t.best, t.runs

    t = best_of(lambda _: m50.next_query(BOUNDS, seed=0), reps, budget)
    r = res.row(f"next_query, N={N_PREDICT}")
    r.uupl_s, r.uupl_runs = t.best, t.runs

    for n, d in N_HYPER:
        blob = pickle.dumps(hyper_model(n, d))
        t = best_of(
            lambda m: m.fit_hyperparameters(), reps, budget, setup=lambda b=blob: pickle.loads(b)
        )
        r = res.row(f"hyperparameter fit, N={n}, {d}-D")
        r.uupl_s, r.uupl_runs = t.best, t.runs
        r.note = ("uupl: EP evidence, from the prior's centre (2 starts); BoTorch: "
                  "fit_gpytorch_mll, Laplace evidence")


# ---------------------------------------------------------------------------
# BoTorch
# ---------------------------------------------------------------------------


def import_botorch() -> tuple[Any, Any, Any, Any, Any] | None:
    """``(torch, PairwiseGP, PairwiseProbitLikelihood, RBFKernel, ScaleKernel)``, or
    ``None`` if BoTorch is not installed."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch.jit deprecation noise on import
            import torch
            from botorch.models import PairwiseGP
            from botorch.models.likelihoods.pairwise import PairwiseProbitLikelihood
            from gpytorch.kernels import RBFKernel, ScaleKernel
    except ImportError:
        return None
    return torch, PairwiseGP, PairwiseProbitLikelihood, RBFKernel, ScaleKernel


class BoTorchSide:
    """PairwiseGP at fixed hyperparameters equal to uupl's (see the module docstring)."""

    def __init__(self) -> None:
        mods = import_botorch()
        assert mods is not None
        self.torch, self.PairwiseGP, probit, self.RBFKernel, self.ScaleKernel = mods
        self.torch.set_default_dtype(self.torch.float64)
        self.torch.set_num_threads(2)
        # PairwiseGP's fsolve start point is drawn from the global NumPy RNG
        np.random.seed(SEED)  # noqa: NPY002

        class UnclampedProbit(probit):  # type: ignore[misc, valid-type]
            """BoTorch's probit without its clamp of ``z`` to ``[-3, 3]``."""

            _zlim = float("inf")

        self.UnclampedProbit = UnclampedProbit

    def covar_module(self) -> Any:
        """``k(x, x') = exp(-|x - x'|^2 / 2)`` = uupl's ``RBF(gamma=0.5)``, frozen."""
        base = self.RBFKernel()
        base.lengthscale = LENGTHSCALE
        cov = self.ScaleKernel(base)
        cov.outputscale = 1.0
        for p in cov.parameters():
            p.requires_grad_(False)
        return cov

    def data(self, m: uupl.PreferenceModel) -> tuple[Any, Any]:
        """uupl's unique points and ``[winner, loser]`` pairs as tensors."""
        points = self.torch.tensor(m.points, dtype=self.torch.float64)
        comps = self.torch.tensor(np.ascontiguousarray(m.comparisons[:, :2]), dtype=self.torch.long)
        return points, comps

    def fit(self, points: Any, comps: Any, clamp: bool = True) -> Any:
        """PairwiseGP with the frozen kernel; its constructor computes the Laplace MAP.
        ``clamp=False`` removes the likelihood's clamp of ``z`` (diagnostic only)."""
        likelihood = None if clamp else self.UnclampedProbit()
        return self.PairwiseGP(
            points, comps, likelihood=likelihood, covar_module=self.covar_module()
        )

    def predict(
        self, model: Any, X: Any, joint: bool = False, threads: int = 2
    ) -> tuple[np.ndarray, np.ndarray]:
        """Marginal latent mean and variance at the rows of ``X``: a batch of ``q = 1``
        posteriors, or (``joint=True``) the joint posterior over all rows. ``threads=1``
        avoids the batched-solve failure described in the module docstring."""
        old = self.torch.get_num_threads()
        self.torch.set_num_threads(threads)
        try:
            with self.torch.no_grad():
                post = model.posterior(X if joint else X.unsqueeze(-2))
                mean = post.mean.reshape(-1).numpy()
                var = post.variance.reshape(-1).numpy()
        finally:
            self.torch.set_num_threads(old)
        return mean, var


def bench_botorch(
    res: Results,
    bt: BoTorchSide,
    levels: uupl.UncertaintyLevels,
    reps: int,
    budget: float,
    min_runs: int,
    extra: bool,
) -> None:
    """Times PairwiseGP; ``extra`` adds the joint grid posterior and the z-clamp check."""
    torch = bt.torch
    for n in N_FIT:
        m = uupl_model(levels, n)
        points, comps = bt.data(m)
        t = best_of(lambda _, p=points, c=comps: bt.fit(p, c), reps, budget, min_runs=min_runs)
        r = res.row(f"fit N={n}")
        r.botorch_s, r.botorch_runs = t.best, t.runs
        if extra and n > max(N_AGREE):
            # BoTorch clamps z to [-3, 3]; at this N the MAP has larger |z| (docstring)
            f = m.latent_mode
            z = np.abs(f[m.comparisons[:, 0]] - f[m.comparisons[:, 1]]) / U_BOTORCH
            res.agreement[f"max |z| at the uupl mode, N={n}"] = float(z.max())
            res.agreement[f"latent mode, N={n} (BoTorch z clamp)"] = float(
                np.abs(t.last.utility.detach().numpy() - f).max()
            )
            unclamped = bt.fit(points, comps, clamp=False)
            res.agreement[f"latent mode, N={n} (clamp removed)"] = float(
                np.abs(unclamped.utility.detach().numpy() - f).max()
            )

    # add one: the same new points and indices uupl assigns (it appends unseen points)
    W, Lo, _ = make_comparisons(N_ADD + 1)
    m_after = uupl_model(levels, N_ADD)
    m_after.add(W[N_ADD], Lo[N_ADD], level=2)
    new_points, new_comps = bt.data(m_after)
    base = bt.fit(*bt.data(uupl_model(levels, N_ADD)))
    t = best_of(
        lambda bm: bm.set_train_data(new_points, new_comps, update_model=True),
        reps,
        budget,
        setup=lambda: copy.deepcopy(base),
    )
    r = res.row(f"add one + refit, N={N_ADD}")
    r.botorch_s, r.botorch_runs = t.best, t.runs
    bm_after = copy.deepcopy(base)
    bm_after.set_train_data(new_points, new_comps, update_model=True)
    res.agreement[f"latent mode, N={N_ADD}+1"] = float(
        np.abs(bm_after.utility.detach().numpy() - m_after.latent_mode).max()
    )

    X = torch.tensor(grid())
    bm50 = bt.fit(*bt.data(uupl_model(levels, N_PREDICT)))
    t = best_of(lambda _: bt.predict(bm50, X), reps, budget, min_runs=min_runs)
    r = res.row(f"predict 101x101, N={N_PREDICT}")
    r.botorch_s, r.botorch_runs = t.best, t.runs
    r.note = "BoTorch: posterior(X[:, None, :]), q=1 batch"

    # hyperparameter fits: PairwiseGP with its default kernel and priors, built (its
    # Laplace MAP computed) outside the timed region (a deep copy loses its training
    # data), then fit_gpytorch_mll
    from botorch.fit import fit_gpytorch_mll
    from botorch.models.pairwise_gp import PairwiseLaplaceMarginalLogLikelihood

    for n, d in N_HYPER:
        points, comps = bt.data(hyper_model(n, d))

        def fit_h(model: Any) -> None:
            fit_gpytorch_mll(PairwiseLaplaceMarginalLogLikelihood(model.likelihood, model))

        t = best_of(
            fit_h,
            min(reps, 3),
            budget,
            setup=lambda p=points, c=comps: bt.PairwiseGP(p, c),
            min_runs=min_runs,
        )
        r = res.row(f"hyperparameter fit, N={n}, {d}-D")
        r.botorch_s, r.botorch_runs = t.best, t.runs

    if extra:
        m50 = uupl_model(levels, N_PREDICT)
        mean_u, var_u = m50.predict(grid(), unified=False)
        t0 = time.perf_counter()
        mean_b, var_b = bt.predict(bm50, X, joint=True)
        r = res.row(f"predict 101x101, N={N_PREDICT}, joint")
        r.uupl_s = res.row(f"predict 101x101, N={N_PREDICT}").uupl_s
        r.uupl_runs = 1
        r.botorch_s, r.botorch_runs = time.perf_counter() - t0, 1
        r.note = "BoTorch: posterior(X), joint, jittered"
        res.agreement[f"grid mean, N={N_PREDICT}, joint"] = float(np.abs(mean_b - mean_u).max())
        res.agreement[f"grid variance, N={N_PREDICT}, joint (incl. jitter)"] = float(
            np.abs(var_b - var_u).max()
        )


def check_agreement(res: Results, bt: BoTorchSide, levels: uupl.UncertaintyLevels) -> None:
    """Max abs differences of the latent mode and of the grid predictions."""
    X = grid()
    Xt = bt.torch.tensor(X)
    for n in N_AGREE:
        m = uupl_model(levels, n)
        bm = bt.fit(*bt.data(m))
        res.agreement[f"latent mode, N={n}"] = float(
            np.abs(bm.utility.detach().numpy() - m.latent_mode).max()
        )
        mean_u, var_u = m.predict(X, unified=False)
        mean_b, var_b = bt.predict(bm, Xt, threads=1)
        res.agreement[f"grid mean, N={n}"] = float(np.abs(mean_b - mean_u).max())
        res.agreement[f"grid variance, N={n}"] = float(np.abs(var_b - var_u).max())


# ---------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------


def fmt_time(s: float | None) -> str:
    if s is None:
        return "-"
    if s < 1e-3:
        return f"{s * 1e6:.1f} us"
    if s < 1.0:
        return f"{s * 1e3:.2f} ms"
    return f"{s:.2f} s"


def print_table(res: Results) -> None:
    head = f"{'job':<34} {'uupl':>11} {'BoTorch':>11} {'BoTorch/uupl':>13}  runs"
    print(head)
    print("-" * len(head))
    for r in res.rows:
        ratio = "-" if r.ratio is None else f"{r.ratio:.1f}x"
        runs = f"{r.uupl_runs}/{r.botorch_runs}" if r.botorch_s is not None else f"{r.uupl_runs}"
        print(
            f"{r.job:<34} {fmt_time(r.uupl_s):>11} {fmt_time(r.botorch_s):>11} {ratio:>13}  {runs}"
        )
    notes = [f"  {r.job}: {r.note}" for r in res.rows if r.note]
    if notes:
        print("notes:")
        print("\n".join(notes))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (about 20 s)")
    ap.add_argument("--json", metavar="PATH", help="write the results as JSON to PATH")
    args = ap.parse_args(argv)

    reps, budget, min_runs = (3, 0.5, 1) if args.quick else (10, 4.0, 2)
    levels = uupl.UncertaintyLevels.constant(U_BOTORCH)
    res = Results()
    res.meta = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "uupl": importlib.metadata.version("uupl"),
        "numpy": np.__version__,
        "cpus": os.cpu_count(),
        "loadavg_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "quick": args.quick,
        "seed": SEED,
        "gamma": GAMMA,
        "u": U_BOTORCH,
    }

    have_botorch = import_botorch() is not None
    if have_botorch:
        import botorch
        import gpytorch
        import torch

        res.meta.update(botorch=botorch.__version__, gpytorch=gpytorch.__version__)
        res.meta["torch"] = torch.__version__

    print(
        f"uupl {res.meta['uupl']} | numpy {np.__version__} | python {res.meta['python']}"
        + (
            f" | botorch {res.meta['botorch']} | gpytorch {res.meta['gpytorch']}"
            f" | torch {res.meta['torch']}"
            if have_botorch
            else ""
        )
    )
    print(
        f"2-D box [-5,5]^2, RBF gamma={GAMMA} (lengthscale {LENGTHSCALE:g}), "
        f"u={U_BOTORCH:.4f} for all levels, gmm=None, seed {SEED}; "
        f"best of <= {reps} runs; load average at start {res.meta['loadavg_at_start']}"
    )
    print("(another process may share the CPU: the times are indicative)\n")

    bench_uupl(res, levels, reps, budget)

    if have_botorch:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # BoTorch/GPyTorch deprecation and jitter notes
            bt = BoTorchSide()
            bench_botorch(res, bt, levels, reps, budget, min_runs, extra=not args.quick)
            check_agreement(res, bt, levels)
    else:
        print(
            "BoTorch is not installed: only uupl is timed. To compare against "
            "botorch.models.PairwiseGP, run\n    pip install botorch\n"
            "or\n    pip install 'uupl[bench]'\n"
        )

    print_table(res)

    if res.agreement:
        print("\nagreement uupl vs BoTorch (max abs difference):")
        for key, val in res.agreement.items():
            print(f"  {key:<45} {val:.2e}")

    if args.json:
        out = {
            "meta": res.meta,
            "jobs": [{**asdict(r), "ratio": r.ratio} for r in res.rows],
            "agreement": res.agreement,
        }
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=2)
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
