"""Held-out test functions: uupl against BoTorch's PairwiseGP on published benchmarks.

What is measured
----------------
A simulated person answers pairwise queries about a known utility; each method gets the
same number of queries (``--queries``, 40 by default) per seed and is then scored on
2000 uniform test points of the function's box (seeded per function, the same for every
method and seed):

* ``r``: Pearson correlation between the posterior mean and the true utility;
* ``regret``: ``(u_max - u(x_hat)) / (u_max - u_min)``, where ``x_hat`` is the test point
  with the largest posterior mean and ``u_max`` / ``u_min`` are over the test points
  (0 = the best test point was found, 1 = the worst one was picked).

The functions, their boxes, the random-GP lengthscale distribution, the answerer and the
methods' settings were fixed before the first run, and uupl runs at its defaults. One
decision was made on this suite: on 2026-12-18 uupl's default answer model became the
graded one (``uupl-probit`` below is the earlier default), from this table, the second
set of functions (added that day, run before the decision and not changed after it) and
Table I of the simulation study (``docs/hyperparameters.md``, "The default answer
model"). The lengthscale prior's width was chosen on the first set earlier (same doc).

Functions (utility = ``-f`` for the minimisation problems; standard domains)
----------------------------------------------------------------------------
``camel`` six-hump camel (2-D, ``[-3, 3] x [-2, 2]``), ``branin`` (2-D,
``[-5, 10] x [0, 15]``), ``michalewicz`` (2-D, ``m = 10``, ``[0, pi]^2``),
``rosenbrock`` (3-D, ``[-5, 10]^3``), ``hartmann3`` (3-D), ``levy`` (4-D,
``[-10, 10]^4``), ``ackley`` (5-D, ``[-32.768, 32.768]^5``), ``hartmann6`` (6-D), as
defined in the Virtual Library of Simulation Experiments (Surjanovic & Bingham). The
Hartmann functions' standard domain is the unit cube; here their inputs are written in
percent (``[0, 100]^d``) so that no function's box is the unit cube. Plus ``gp2d`` ..
``gp6d``: one draw each of a zero-mean GP with an ARD RBF kernel, by 1024 random Fourier
features, on a box whose per-dimension offsets are uniform in ``[-50, 50]`` and widths
log-uniform in ``[0.1, 100]`` (every dimension in different units), with lengthscales
log-uniform in ``[0.1, 0.5]`` of each width; all from the fixed seed ``GP_SEED``.

The second set (same library, standard domains): ``forrester`` (1-D, ``[0, 1]``),
``goldstein`` Goldstein-Price (2-D, ``[-2, 2]^2``), ``beale`` (2-D, ``[-4.5, 4.5]^2``),
``rastrigin2`` (2-D, ``[-5.12, 5.12]^2``), ``zakharov3`` (3-D, ``[-5, 10]^3``),
``griewank3`` (3-D, ``[-10, 10]^3``), ``styblinski4`` Styblinski-Tang (4-D,
``[-5, 5]^4``), ``shekel4`` (4-D, ``m = 10``, ``[0, 10]^4``), ``powell4`` (4-D,
``[-4, 5]^4``), ``dixon5`` Dixon-Price (5-D, ``[-10, 10]^5``), ``cosmix5`` cosine
mixture (5-D, ``[-1, 1]^5``, utility ``0.1 sum cos(5 pi x) - sum x^2``) and
``wsphere6`` (6-D, ``sum i x_i^2`` on ``[-10, 10]^6``). Several have ranges dominated
by one steep corner (Goldstein-Price, Beale, Zakharov, Powell), where most pairs are
near-ties by the answerer's cuts.

Every function's box is in its own units: the methods get the box and map it themselves
(uupl: the adapter below; BoTorch: inputs normalised to the unit cube).

The simulated person
--------------------
For a pair ``(xa, xb)`` with utility gap ``g = u(xa) - u(xb)``: the deterministic answerer
(``--deterministic``) picks ``xa`` iff ``g >= 0``; the noisy one (``--noisy``, the
default) picks ``xa`` with probability ``Phi(g / sigma)``, ``sigma`` = 10% of the
function's utility range ``R`` (max - min over 4096 seeded uniform points). The
confidence level (1 very confident .. 4 very uncertain) comes from the true ``|g| / R``
with the cuts of ``uupl.SimulatedPerson`` (``DEFAULT_LEVEL_CUTS = (0.25, 0.12, 0.04)`` in
``crates/uupl-sim/src/person.rs``): level 1 when ``|g| / R >= 0.25``, 2 when ``>= 0.12``,
3 when ``>= 0.04``, else 4.

Methods
-------
* ``uupl``: ``make_uupl(bounds)`` and active queries ``m.next_query(seed=s)``, answers
  with their levels by ``m.add(winner, loser, level)``, scored by ``m.predict_mean(X)``.
  ``make_uupl`` tries the planned API ``uupl.PreferenceModel(bounds=bounds)`` (default
  kernel, hyperparameter fitting on) and, if that raises ``TypeError`` (today's uupl),
  builds what ``uupl elicit --bounds`` builds: inputs mapped linearly to ``[0, 10]`` per
  feature, ``RBF(gamma=0.3)``, the designed levels (rising branch, no calibration) and
  ``GmmScaling(width=0.63)`` (``python/uupl/elicit/tasks/base.py``); queries in ``[0, 10]^d``.
* ``uupl-probit`` (only with ``--methods``): ``uupl.PreferenceModel(bounds=bounds,
  likelihood="probit")``, the paper's likelihood with the designed levels (the default
  model before 2026-12-18), asking its own queries. The default (``uupl``) reads each
  level as the size of the gap, with the kernel's variance fitted with the lengthscales.
* ``uupl-rand``: the same model on random pairs (the very pairs and answers that
  ``bt-rand`` gets).
* ``uupl-best``: ``m.next_query(seed=s, goal="best")``, only when the API takes ``goal``
  (detected by ``TypeError``; today's uupl does not, and the column is left out).
* ``bt-rand``: ``botorch.models.PairwiseGP`` (default kernel and priors) on uniform random
  pairs, inputs in the unit cube, hyperparameters fitted after the last answer with
  ``fit_gpytorch_mll(PairwiseLaplaceMarginalLogLikelihood(...))``. Levels are not used
  (PairwiseGP cannot use them).
* ``bt-eubo`` (``--eubo``): PairwiseGP with ``AnalyticExpectedUtilityOfBestOption`` (the
  pair is the ``q = 2`` batch) optimised by ``optimize_acqf`` (``num_restarts=3``,
  ``raw_samples=512``, the settings of BoTorch's "preference_bo" tutorial), refitted after
  every answer, after ``EUBO_INIT`` random pairs. Slow: 15-50 s a 40-query run on one
  thread (``--eubo-seeds N`` runs it on the first N seeds only).

``--swap-kernels`` (a diagnostic, uupl only): runs ``uupl`` and ``uupl-rand`` and then
scores each run's answers again under the *other* run's final kernel, held fixed
(lengthscales and variance; ``hyperparameters="fixed"``, the graded likelihood). If the
active answers under the random run's kernel score as well as the random pairs, the
active queries were informative and what they lost is the kernel fitted on them
(``docs/hyperparameters.md``, "Where the deficit comes from").

``torch.set_num_threads(1)`` and float64 throughout. Times are wall-clock per method
(query selection, fitting and the test-point prediction), indicative only when other
processes share the CPU.

Usage
-----
::

    python benchmarks/functions.py --quick            # 2 seeds, 3 functions, 20 queries
    python benchmarks/functions.py --seeds 5 --eubo --json functions.json
    python benchmarks/functions.py --seeds 5 --eubo --eubo-seeds 2    # about 12 min
    python benchmarks/functions.py --functions branin,gp4d --deterministic
    python benchmarks/functions.py --methods uupl,uupl-rand             # uupl only
    python benchmarks/functions.py --swap-kernels --functions ackley,cosmix5 --seeds 6
    python benchmarks/functions.py --executor processes:2            # same numbers
    python benchmarks/functions.py --executor dask:tcp://scheduler:8786    # a Dask cluster

Without BoTorch only the uupl columns run. Installing BoTorch for the benchmark (it pulls
torch; PyPI's default Linux torch wheel brings about 2.5 GB of ``nvidia-*`` CUDA
packages, harmless on a CPU-only machine), in a virtualenv that sees the installed uupl::

    python -m venv --system-site-packages /work/benchenv
    nice -n 10 /work/benchenv/bin/pip install botorch      # botorch 0.18.1, torch 2.15.0
    /work/benchenv/bin/python benchmarks/functions.py --quick

(``pip install torch --index-url https://download.pytorch.org/whl/cpu`` first avoids
the CUDA packages where that index is reachable; ``pip install 'uupl[bench]'`` installs
the same ``botorch``.)
"""

from __future__ import annotations

import argparse
import functools
import importlib.metadata
import json
import math
import os
import platform
import sys
import time
import warnings
import zlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

import uupl

BASE_SEED = 20_250_601
GP_SEED = 7
N_TEST = 2000
N_RANGE = 4096
NOISE_FRACTION = 0.10
#: uupl_sim::DEFAULT_LEVEL_CUTS: level 1 | 2 | 3 | 4 cuts on |gap| / range.
LEVEL_CUTS = (0.25, 0.12, 0.04)
#: ``uupl elicit --bounds`` (python/uupl/elicit/tasks/base.py): USER_SCALE, USER_GAMMA,
#: USER_GMM_WIDTH.
ELICIT_SCALE = 10.0
ELICIT_GAMMA = 0.3
ELICIT_GMM_WIDTH = 0.63
EUBO_INIT = 2
EUBO_RESTARTS = 3
EUBO_RAW_SAMPLES = 512
QUICK_FUNCTIONS = ("camel", "hartmann3", "gp4d")
METHOD_ORDER = ("uupl", "uupl-best", "uupl-probit", "uupl-rand", "bt-rand", "bt-eubo")

F64 = np.ndarray


# ---------------------------------------------------------------------------
# test functions
# ---------------------------------------------------------------------------


@dataclass
class TestFunction:
    """A utility to be maximised on the box ``bounds`` (``(d, 2)``, its own units)."""

    name: str
    bounds: F64
    utility: Callable[[F64], F64]
    note: str = ""

    @property
    def dim(self) -> int:
        """Number of inputs."""
        return int(self.bounds.shape[0])


def six_hump_camel(X: F64) -> F64:
    """Six-hump camel, minimum -1.0316 at (+-0.0898, -+0.7126)."""
    x, y = X[:, 0], X[:, 1]
    return (4.0 - 2.1 * x**2 + x**4 / 3.0) * x**2 + x * y + (-4.0 + 4.0 * y**2) * y**2


def branin(X: F64) -> F64:
    """Branin-Hoo, minimum 0.397887 at (-pi, 12.275), (pi, 2.275), (9.42478, 2.475)."""
    x, y = X[:, 0], X[:, 1]
    b, c, t = 5.1 / (4.0 * math.pi**2), 5.0 / math.pi, 1.0 / (8.0 * math.pi)
    return (y - b * x**2 + c * x - 6.0) ** 2 + 10.0 * (1.0 - t) * np.cos(x) + 10.0


def michalewicz(X: F64, m: float = 10.0) -> F64:
    """Michalewicz, minimum -1.8013 at (2.20, 1.57) in 2-D."""
    i = np.arange(1, X.shape[1] + 1)
    return -np.sum(np.sin(X) * np.sin(i * X**2 / math.pi) ** (2 * m), axis=1)


def rosenbrock(X: F64) -> F64:
    """Rosenbrock, minimum 0 at (1, ..., 1)."""
    return np.sum(100.0 * (X[:, 1:] - X[:, :-1] ** 2) ** 2 + (1.0 - X[:, :-1]) ** 2, axis=1)


def levy(X: F64) -> F64:
    """Levy, minimum 0 at (1, ..., 1)."""
    w = 1.0 + (X - 1.0) / 4.0
    head = np.sin(math.pi * w[:, 0]) ** 2
    mid = np.sum((w[:, :-1] - 1.0) ** 2 * (1.0 + 10.0 * np.sin(math.pi * w[:, :-1] + 1.0) ** 2),
                 axis=1)
    tail = (w[:, -1] - 1.0) ** 2 * (1.0 + np.sin(2.0 * math.pi * w[:, -1]) ** 2)
    return head + mid + tail


def ackley(X: F64) -> F64:
    """Ackley (a = 20, b = 0.2, c = 2 pi), minimum 0 at the origin."""
    a, b, c = 20.0, 0.2, 2.0 * math.pi
    return (-a * np.exp(-b * np.sqrt(np.mean(X**2, axis=1)))
            - np.exp(np.mean(np.cos(c * X), axis=1)) + a + math.e)


_H_ALPHA = np.array([1.0, 1.2, 3.0, 3.2])
_H3_A = np.array([[3.0, 10.0, 30.0], [0.1, 10.0, 35.0], [3.0, 10.0, 30.0], [0.1, 10.0, 35.0]])
_H3_P = 1e-4 * np.array([[3689, 1170, 2673], [4699, 4387, 7470], [1091, 8732, 5547],
                         [381, 5743, 8828]])
_H6_A = np.array([[10.0, 3.0, 17.0, 3.5, 1.7, 8.0], [0.05, 10.0, 17.0, 0.1, 8.0, 14.0],
                  [3.0, 3.5, 1.7, 10.0, 17.0, 8.0], [17.0, 8.0, 0.05, 10.0, 0.1, 14.0]])
_H6_P = 1e-4 * np.array([[1312, 1696, 5569, 124, 8283, 5886],
                         [2329, 4135, 8307, 3736, 1004, 9991],
                         [2348, 1451, 3522, 2883, 3047, 6650],
                         [4047, 8828, 8732, 5743, 1091, 381]])


def hartmann(X: F64, A: F64, P: F64) -> F64:
    """Hartmann on the unit cube: ``-sum_i alpha_i exp(-sum_j A_ij (x_j - P_ij)^2)``."""
    d2 = np.einsum("ij,nij->ni", A, (X[:, None, :] - P[None, :, :]) ** 2)
    return -np.exp(-d2) @ _H_ALPHA


def hartmann3_pct(X: F64) -> F64:
    """Hartmann-3 with inputs in percent; minimum -3.86278 at (11.46, 55.56, 85.25)."""
    return hartmann(X / 100.0, _H3_A, _H3_P)


def hartmann6_pct(X: F64) -> F64:
    """Hartmann-6 with inputs in percent; minimum -3.32237 at
    (20.17, 15.00, 47.69, 27.53, 31.17, 65.73)."""
    return hartmann(X / 100.0, _H6_A, _H6_P)


# the second set (added 2026-12-18)


def forrester(X: F64) -> F64:
    """Forrester et al. (2008), 1-D: ``(6x - 2)^2 sin(12x - 4)``."""
    x = X[:, 0]
    return (6.0 * x - 2.0) ** 2 * np.sin(12.0 * x - 4.0)


def goldstein_price(X: F64) -> F64:
    """Goldstein-Price, 2-D; minimum 3 at (0, -1)."""
    x, y = X[:, 0], X[:, 1]
    a = 1.0 + (x + y + 1.0) ** 2 * (19.0 - 14.0 * x + 3.0 * x**2 - 14.0 * y + 6.0 * x * y
                                    + 3.0 * y**2)
    b = 30.0 + (2.0 * x - 3.0 * y) ** 2 * (18.0 - 32.0 * x + 12.0 * x**2 + 48.0 * y
                                           - 36.0 * x * y + 27.0 * y**2)
    return a * b


def beale(X: F64) -> F64:
    """Beale, 2-D; minimum 0 at (3, 0.5)."""
    x, y = X[:, 0], X[:, 1]
    return ((1.5 - x + x * y) ** 2 + (2.25 - x + x * y**2) ** 2
            + (2.625 - x + x * y**3) ** 2)


def rastrigin(X: F64) -> F64:
    """Rastrigin: ``10 d + sum (x^2 - 10 cos(2 pi x))``."""
    return 10.0 * X.shape[1] + np.sum(X**2 - 10.0 * np.cos(2.0 * math.pi * X), axis=1)


def zakharov(X: F64) -> F64:
    """Zakharov: ``sum x^2 + s^2 + s^4``, ``s = sum 0.5 i x_i``."""
    s = np.sum(0.5 * np.arange(1, X.shape[1] + 1) * X, axis=1)
    return np.sum(X**2, axis=1) + s**2 + s**4


def griewank(X: F64) -> F64:
    """Griewank: ``1 + sum x^2 / 4000 - prod cos(x_i / sqrt(i))``."""
    i = np.arange(1, X.shape[1] + 1)
    return 1.0 + np.sum(X**2, axis=1) / 4000.0 - np.prod(np.cos(X / np.sqrt(i)), axis=1)


def styblinski_tang(X: F64) -> F64:
    """Styblinski-Tang: ``sum (x^4 - 16 x^2 + 5 x) / 2``."""
    return 0.5 * np.sum(X**4 - 16.0 * X**2 + 5.0 * X, axis=1)


_SHEKEL_C = np.array([1, 2, 2, 4, 4, 6, 3, 7, 5, 5], dtype=np.float64) / 10.0
_SHEKEL_A = np.array([[4, 4, 4, 4], [1, 1, 1, 1], [8, 8, 8, 8], [6, 6, 6, 6], [3, 7, 3, 7],
                      [2, 9, 2, 9], [5, 5, 3, 3], [8, 1, 8, 1], [6, 2, 6, 2],
                      [7, 3.6, 7, 3.6]], dtype=np.float64)


def shekel(X: F64) -> F64:
    """Shekel, 4-D, ``m = 10``: ``-sum_i 1 / (|x - A_i|^2 + c_i)``."""
    d = ((X[:, None, :] - _SHEKEL_A[None]) ** 2).sum(axis=-1) + _SHEKEL_C[None]
    return -np.sum(1.0 / d, axis=1)


def powell(X: F64) -> F64:
    """Powell, 4-D; minimum 0 at the origin."""
    x1, x2, x3, x4 = X.T
    return ((x1 + 10.0 * x2) ** 2 + 5.0 * (x3 - x4) ** 2 + (x2 - 2.0 * x3) ** 4
            + 10.0 * (x1 - x4) ** 4)


def dixon_price(X: F64) -> F64:
    """Dixon-Price: ``(x_1 - 1)^2 + sum_{i >= 2} i (2 x_i^2 - x_{i-1})^2``."""
    i = np.arange(2, X.shape[1] + 1)
    return (X[:, 0] - 1.0) ** 2 + np.sum(i * (2.0 * X[:, 1:] ** 2 - X[:, :-1]) ** 2, axis=1)


def cosine_mixture(X: F64) -> F64:
    """Cosine mixture (a maximisation problem): ``0.1 sum cos(5 pi x) - sum x^2``."""
    return 0.1 * np.sum(np.cos(5.0 * math.pi * X), axis=1) - np.sum(X**2, axis=1)


def weighted_sphere(X: F64) -> F64:
    """Axis-parallel hyper-ellipsoid: ``sum i x_i^2``."""
    return np.sum(np.arange(1, X.shape[1] + 1) * X**2, axis=1)


def negate(f: Callable[[F64], F64]) -> Callable[[F64], F64]:
    """The utility ``-f`` of a minimisation problem."""

    def u(X: F64) -> F64:
        return -f(X)

    u.__doc__ = f"-({f.__name__})"
    return u


def gp_draw(dim: int, n_features: int = 1024) -> TestFunction:
    """One draw of a zero-mean, unit-variance ARD-RBF GP by random Fourier features.

    The box (offsets uniform in ``[-50, 50]``, widths log-uniform in ``[0.1, 100]``), the
    lengthscales (log-uniform in ``[0.1, 0.5]`` of each width), the frequencies, phases
    and weights all come from ``default_rng([GP_SEED, dim])``.
    """
    rng = np.random.default_rng([GP_SEED, dim])
    lo = rng.uniform(-50.0, 50.0, dim)
    width = 10.0 ** rng.uniform(-1.0, 2.0, dim)
    ell = width * np.exp(rng.uniform(math.log(0.1), math.log(0.5), dim))
    W = rng.standard_normal((n_features, dim)) / ell
    phase = rng.uniform(0.0, 2.0 * math.pi, n_features)
    weight = rng.standard_normal(n_features) * math.sqrt(2.0 / n_features)

    def u(X: F64) -> F64:
        return np.cos((X - lo) @ W.T + phase) @ weight

    note = "lengthscale/width " + ", ".join(f"{v:.2f}" for v in ell / width)
    return TestFunction(f"gp{dim}d", np.column_stack([lo, lo + width]), u, note)


def all_functions() -> dict[str, TestFunction]:
    """Every test function by name, in table order."""
    fns = [
        TestFunction("camel", np.array([[-3.0, 3.0], [-2.0, 2.0]]), negate(six_hump_camel)),
        TestFunction("branin", np.array([[-5.0, 10.0], [0.0, 15.0]]), negate(branin)),
        TestFunction("michalewicz", np.array([[0.0, math.pi]] * 2), negate(michalewicz)),
        TestFunction("rosenbrock", np.array([[-5.0, 10.0]] * 3), negate(rosenbrock)),
        TestFunction("hartmann3", np.array([[0.0, 100.0]] * 3), negate(hartmann3_pct),
                     "inputs in percent"),
        TestFunction("levy", np.array([[-10.0, 10.0]] * 4), negate(levy)),
        TestFunction("ackley", np.array([[-32.768, 32.768]] * 5), negate(ackley)),
        TestFunction("hartmann6", np.array([[0.0, 100.0]] * 6), negate(hartmann6_pct),
                     "inputs in percent"),
    ]
    fns += [gp_draw(d) for d in range(2, 7)]
    fns += [
        TestFunction("forrester", np.array([[0.0, 1.0]]), negate(forrester)),
        TestFunction("goldstein", np.array([[-2.0, 2.0]] * 2), negate(goldstein_price)),
        TestFunction("beale", np.array([[-4.5, 4.5]] * 2), negate(beale)),
        TestFunction("rastrigin2", np.array([[-5.12, 5.12]] * 2), negate(rastrigin)),
        TestFunction("zakharov3", np.array([[-5.0, 10.0]] * 3), negate(zakharov)),
        TestFunction("griewank3", np.array([[-10.0, 10.0]] * 3), negate(griewank)),
        TestFunction("styblinski4", np.array([[-5.0, 5.0]] * 4), negate(styblinski_tang)),
        TestFunction("shekel4", np.array([[0.0, 10.0]] * 4), negate(shekel)),
        TestFunction("powell4", np.array([[-4.0, 5.0]] * 4), negate(powell)),
        TestFunction("dixon5", np.array([[-10.0, 10.0]] * 5), negate(dixon_price)),
        TestFunction("cosmix5", np.array([[-1.0, 1.0]] * 5), cosine_mixture),
        TestFunction("wsphere6", np.array([[-10.0, 10.0]] * 6), negate(weighted_sphere)),
    ]
    return {f.name: f for f in fns}


def rng_for(*keys: int | str) -> np.random.Generator:
    """A generator for a stream named by ``keys`` (strings hashed with CRC-32)."""
    ints = [zlib.crc32(k.encode()) if isinstance(k, str) else int(k) for k in keys]
    return np.random.default_rng([BASE_SEED, *ints])


def uniform(bounds: F64, n: int, rng: np.random.Generator) -> F64:
    """``n`` uniform points in the box."""
    return rng.uniform(bounds[:, 0], bounds[:, 1], size=(n, bounds.shape[0]))


@dataclass
class Problem:
    """A test function with its utility range and its test points."""

    fn: TestFunction
    range: float
    X_test: F64
    u_test: F64


def problem(fn: TestFunction) -> Problem:
    """The range estimate (``N_RANGE`` points) and the ``N_TEST`` test points of ``fn``."""
    u = fn.utility(uniform(fn.bounds, N_RANGE, rng_for("range", fn.name)))
    X_test = uniform(fn.bounds, N_TEST, rng_for("test", fn.name))
    return Problem(fn, float(u.max() - u.min()), X_test, fn.utility(X_test))


# ---------------------------------------------------------------------------
# the simulated person
# ---------------------------------------------------------------------------


class Person:
    """Answers a query with the winner and a level 1..4 (see the module docstring)."""

    def __init__(self, utility: Callable[[F64], F64], reward_range: float, noisy: bool,
                 rng: np.random.Generator) -> None:
        self.utility = utility
        self.range = reward_range
        self.sigma = NOISE_FRACTION * reward_range if noisy else None
        self.rng = rng

    def level_for(self, gap: float) -> int:
        """uupl_sim's ``SimulatedPerson::level_for``: the level from ``|gap| / range``."""
        f = abs(gap) / self.range
        return 1 if f >= LEVEL_CUTS[0] else 2 if f >= LEVEL_CUTS[1] else 3 if f >= LEVEL_CUTS[2] \
            else 4

    def answer(self, xa: F64, xb: F64) -> tuple[bool, int]:
        """``(a_wins, level)`` for the pair ``(xa, xb)``."""
        ua, ub = self.utility(np.vstack([xa, xb]))
        gap = float(ua - ub)
        if self.sigma is None:
            a_wins = gap >= 0.0
        else:
            a_wins = bool(self.rng.random() < 0.5 * math.erfc(-gap / self.sigma / math.sqrt(2)))
        return a_wins, self.level_for(gap)


# ---------------------------------------------------------------------------
# uupl
# ---------------------------------------------------------------------------


class ElicitBoxModel:
    """Today's ``uupl elicit --bounds`` model behind the planned box API.

    Inputs are mapped to ``z = 10 (x - lo) / (hi - lo)``; the model is
    ``PreferenceModel(RBF(gamma=0.3), levels=UncertaintyLevels.design(k),
    gmm=GmmScaling(width=0.63))`` and queries come from ``next_query`` on ``[0, 10]^d``.
    Extra keywords of ``next_query`` (``goal=...``) go to the native call, which raises
    ``TypeError`` for those it does not know.
    """

    def __init__(self, bounds: F64) -> None:
        self.lo = np.asarray(bounds[:, 0], dtype=np.float64)
        self.span = np.asarray(bounds[:, 1] - bounds[:, 0], dtype=np.float64)
        self.zbounds = np.array([[0.0, ELICIT_SCALE]] * len(self.lo))
        k = uupl.RBF(gamma=ELICIT_GAMMA)
        self.model = uupl.PreferenceModel(k, levels=uupl.UncertaintyLevels.design(k),
                                          gmm=uupl.GmmScaling(width=ELICIT_GMM_WIDTH))
        # the model points of the last query, so that ``add`` sees them bit for bit
        self._last: dict[bytes, F64] = {}

    def to_model(self, X: F64) -> F64:
        """User units to model units."""
        return (np.asarray(X, dtype=np.float64) - self.lo) / self.span * ELICIT_SCALE

    def to_raw(self, Z: F64) -> F64:
        """Model units to user units."""
        return self.lo + np.asarray(Z, dtype=np.float64) / ELICIT_SCALE * self.span

    def next_query(self, seed: int = 0, **kwargs: Any) -> tuple[F64, F64]:
        """The model's most informative pair in the box, in user units."""
        za, zb = self.model.next_query(self.zbounds, seed=seed, **kwargs)
        xa, xb = self.to_raw(za), self.to_raw(zb)
        self._last = {xa.tobytes(): za, xb.tobytes(): zb}
        return xa, xb

    def _z(self, x: F64) -> F64:
        x = np.asarray(x, dtype=np.float64)
        return self._last.get(x.tobytes(), self.to_model(x))

    def add(self, winner: F64, loser: F64, level: int) -> None:
        """Records an answer (user units)."""
        self.model.add(self._z(winner), self._z(loser), level)

    def predict_mean(self, X: F64) -> F64:
        """Posterior mean at the rows of ``X`` (user units)."""
        return np.asarray(self.model.predict_mean(self.to_model(X)))


def make_uupl(bounds: F64, likelihood: str | None = None) -> Any:
    """``uupl.PreferenceModel(bounds=bounds)`` where uupl has the box API, else
    :class:`ElicitBoxModel` (what ``uupl elicit --bounds`` builds today); with
    ``likelihood``, ``PreferenceModel(bounds=bounds, likelihood=likelihood)``."""
    if likelihood is not None:
        try:
            return uupl.PreferenceModel(bounds=bounds, likelihood=likelihood)  # type: ignore[call-arg]
        except TypeError as e:
            raise UnsupportedError(f"PreferenceModel(likelihood={likelihood!r}): {e}") from e
    try:
        return uupl.PreferenceModel(bounds=bounds)  # type: ignore[call-arg]
    except TypeError:
        return ElicitBoxModel(bounds)


def uupl_api() -> str:
    """``"box"`` if ``PreferenceModel(bounds=...)`` exists, else ``"elicit-fallback"``."""
    return "elicit-fallback" if isinstance(make_uupl(np.array([[0.0, 1.0]])),
                                           ElicitBoxModel) else "box"


class UnsupportedError(Exception):
    """The installed uupl lacks what a method needs."""


# ---------------------------------------------------------------------------
# runs
# ---------------------------------------------------------------------------


@dataclass
class Run:
    """One (function, method, seed)."""

    function: str
    dim: int
    method: str
    seed: int
    r: float
    regret: float
    seconds: float
    queries: int
    repeated_pairs: int = 0
    repeated_points: int = 0
    on_boundary: float = 0.0
    failures: int = 0
    levels: list[int] = field(default_factory=list)


@dataclass
class Session:
    """A finished uupl run's final model and recorded answers (``--swap-kernels``)."""

    model: Any
    winners: F64
    losers: F64
    levels: F64


def pearson(a: F64, b: F64) -> float:
    """Pearson r; 0 for a constant prediction."""
    if np.std(a) == 0.0 or np.std(b) == 0.0:
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


def score(p: Problem, mean: F64) -> tuple[float, float]:
    """``(r, regret)`` of a posterior mean on the test points."""
    u = p.u_test
    regret = (u.max() - u[int(np.argmax(mean))]) / (u.max() - u.min())
    return pearson(mean, u), float(regret)


def query_stats(p: Problem, XA: F64, XB: F64) -> tuple[int, int, float]:
    """Repeated pairs (either order, exact), repeated points (exact, excluding the
    points of a repeated pair) and the fraction of query points with a coordinate on
    the box boundary (within 1e-9 of the width)."""
    seen_pairs: set[tuple[bytes, bytes]] = set()
    seen_points: set[bytes] = set()
    rep_pairs = rep_points = 0
    for xa, xb in zip(XA, XB, strict=True):
        ka, kb = xa.tobytes(), xb.tobytes()
        key = (min(ka, kb), max(ka, kb))
        if key in seen_pairs:
            rep_pairs += 1
        else:
            rep_points += (ka in seen_points) + (kb in seen_points)
        seen_pairs.add(key)
        seen_points.update((ka, kb))
    lo, hi = p.fn.bounds[:, 0], p.fn.bounds[:, 1]
    tol = 1e-9 * (hi - lo)
    X = np.vstack([XA, XB])
    edge = np.any((X <= lo + tol) | (X >= hi - tol), axis=1)
    return rep_pairs, rep_points, float(edge.mean())


def random_pairs(p: Problem, seed: int, n: int, noisy: bool) -> tuple[F64, F64, F64, F64]:
    """Uniform pairs and their answers ``(W, L, levels, XA)`` shared by the random-pair
    methods."""
    rng = rng_for("pairs", p.fn.name, seed)
    XA, XB = uniform(p.fn.bounds, n, rng), uniform(p.fn.bounds, n, rng)
    person = Person(p.fn.utility, p.range, noisy, rng_for("answers", p.fn.name, seed))
    W, L, lv = np.empty_like(XA), np.empty_like(XA), np.empty(n, dtype=np.int64)
    for i in range(n):
        a_wins, lv[i] = person.answer(XA[i], XB[i])
        W[i], L[i] = (XA[i], XB[i]) if a_wins else (XB[i], XA[i])
    return W, L, lv, XA


def run_uupl_active(p: Problem, seed: int, n: int, noisy: bool, goal: str | None,
                    likelihood: str | None = None,
                    sessions: list[Session] | None = None) -> Run:
    """uupl with its own queries (``goal=None``: the default acquisition; ``likelihood``:
    the model's answer model, default its own); the final model and the recorded answers
    are appended to ``sessions`` when it is given."""
    method = "uupl" if goal is None else f"uupl-{goal}"
    if likelihood is not None:
        method = f"uupl-{likelihood}"
    person = Person(p.fn.utility, p.range, noisy, rng_for("person", p.fn.name, method, seed))
    t0 = time.perf_counter()
    m = make_uupl(p.fn.bounds, likelihood)
    kw = {} if goal is None else {"goal": goal}
    XA, XB, levels, failures = [], [], [], 0
    won: list[F64] = []
    lost: list[F64] = []
    kept: list[int] = []
    for q in range(n):
        s = int(np.random.SeedSequence([BASE_SEED, seed, q]).generate_state(1)[0])
        try:
            xa, xb = m.next_query(seed=s, **kw)
        except TypeError as e:
            raise UnsupportedError(f"next_query(seed, {kw}): {e}") from e
        xa, xb = np.asarray(xa, dtype=np.float64), np.asarray(xb, dtype=np.float64)
        a_wins, level = person.answer(xa, xb)
        w, lo = (xa, xb) if a_wins else (xb, xa)
        try:
            m.add(w, lo, level)
            won.append(w)
            lost.append(lo)
            kept.append(level)
        except RuntimeError:  # uupl.NotConvergedError: the answer is not recorded
            failures += 1
        XA.append(xa)
        XB.append(xb)
        levels.append(level)
    r, regret = score(p, m.predict_mean(p.X_test))
    dt = time.perf_counter() - t0
    rp, rpt, edge = query_stats(p, np.array(XA), np.array(XB))
    if sessions is not None:
        sessions.append(Session(m, np.array(won), np.array(lost), np.array(kept)))
    return Run(p.fn.name, p.fn.dim, method, seed, r, regret, dt, n, rp, rpt, edge, failures,
               levels)


def run_uupl_random(p: Problem, seed: int, n: int, noisy: bool,
                    sessions: list[Session] | None = None) -> Run:
    """uupl on the shared random pairs (the final model and the recorded answers appended
    to ``sessions`` when it is given)."""
    W, L, lv, _ = random_pairs(p, seed, n, noisy)
    t0 = time.perf_counter()
    m = make_uupl(p.fn.bounds)
    failures = 0
    kept = np.ones(n, dtype=bool)
    for i in range(n):
        try:
            m.add(W[i], L[i], int(lv[i]))
        except RuntimeError:
            failures += 1
            kept[i] = False
    if sessions is not None:
        sessions.append(Session(m, W[kept], L[kept], lv[kept]))
    r, regret = score(p, m.predict_mean(p.X_test))
    return Run(p.fn.name, p.fn.dim, "uupl-rand", seed, r, regret, time.perf_counter() - t0, n,
               failures=failures, levels=lv.tolist())


def r_with_kernel(p: Problem, kernel: Any, s: Session) -> float:
    """Pearson r of the default (graded) model's posterior mean on the answers of ``s``
    with ``kernel`` (a run's final RBF kernel, usually the other run's) held fixed:
    lengthscales and variance."""
    if not isinstance(kernel, uupl.RBF):
        raise UnsupportedError(f"--swap-kernels needs the default RBF kernel, got {kernel!r}")
    if s.model.likelihood != "graded":
        raise UnsupportedError("--swap-kernels needs the default graded model, got "
                               f"likelihood {s.model.likelihood!r}")
    m = uupl.PreferenceModel(uupl.RBF(lengthscale=kernel.lengthscale, variance=kernel.variance),
                             bounds=p.fn.bounds, hyperparameters="fixed", likelihood="graded",
                             variance="fixed")
    m.add_many(s.winners, s.losers, np.asarray(s.levels, dtype=np.int64))
    return score(p, m.predict_mean(p.X_test))[0]


@dataclass
class Swap:
    """One (function, seed) of ``--swap-kernels``: r of the active and the random-pair run
    with their own kernels, and of each run's answers under the other's kernel."""

    function: str
    dim: int
    seed: int
    active: float
    random: float
    active_answers_random_kernel: float
    random_answers_active_kernel: float


def swap_kernels(p: Problem, seed: int, n: int, noisy: bool) -> Swap:
    """The ``uupl`` and ``uupl-rand`` runs of ``(p, seed)``, then each run's answers
    scored under the other run's final kernel."""
    act: list[Session] = []
    rnd: list[Session] = []
    ra = run_uupl_active(p, seed, n, noisy, None, sessions=act)
    rr = run_uupl_random(p, seed, n, noisy, sessions=rnd)
    return Swap(p.fn.name, p.fn.dim, seed, ra.r, rr.r,
                r_with_kernel(p, rnd[0].model.kernel, act[0]),
                r_with_kernel(p, act[0].model.kernel, rnd[0]))


def print_swaps(swaps: list[Swap]) -> None:
    """The ``--swap-kernels`` table: means per function, overall and by dimension."""
    cols = ("active", "random", "active_answers_random_kernel", "random_answers_active_kernel")
    print("| function | d | active | random pairs | active answers, random run's kernel "
          "| random answers, active run's kernel |")
    print("|---|--:|--:|--:|--:|--:|")
    groups: dict[tuple[str, int], list[Swap]] = {}
    for s in swaps:
        groups.setdefault((s.function, s.dim), []).append(s)
    for (name, d), g in groups.items():
        vals = " | ".join(fmt(float(np.mean([getattr(s, c) for s in g]))) for c in cols)
        print(f"| {name} | {d} | {vals} |")
    vals = " | ".join(f"**{fmt(float(np.mean([getattr(s, c) for s in swaps])))}**" for c in cols)
    print(f"| **mean** |  | {vals} |")
    print()
    print("paired over function and seed (mean ± standard error):")
    for d in sorted({s.dim for s in swaps}):
        g = [s for s in swaps if s.dim == d]
        for label, a, b in (("active - random", "active", "random"),
                            ("active answers, random kernel - random",
                             "active_answers_random_kernel", "random")):
            diff = np.array([getattr(s, a) - getattr(s, b) for s in g])
            se = diff.std(ddof=1) / np.sqrt(len(diff)) if len(diff) > 1 else float("nan")
            print(f"  {d}-D  {label:<40} {diff.mean():+.3f} ± {se:.3f}")


# ---------------------------------------------------------------------------
# BoTorch
# ---------------------------------------------------------------------------


class BoTorch:
    """PairwiseGP runs; inputs normalised to the unit cube by the caller's box."""

    def __init__(self) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch.jit deprecation noise on import
            import torch
            from botorch.acquisition.preference import AnalyticExpectedUtilityOfBestOption
            from botorch.fit import fit_gpytorch_mll
            from botorch.models.pairwise_gp import (
                PairwiseGP,
                PairwiseLaplaceMarginalLogLikelihood,
            )
            from botorch.optim import optimize_acqf
        self.torch = torch
        self.PairwiseGP = PairwiseGP
        self.Mll = PairwiseLaplaceMarginalLogLikelihood
        self.fit_mll = fit_gpytorch_mll
        self.EUBO = AnalyticExpectedUtilityOfBestOption
        self.optimize_acqf = optimize_acqf
        torch.set_default_dtype(torch.float64)
        torch.set_num_threads(1)

    def seed(self, *keys: int | str) -> None:
        """Seeds torch and NumPy's global RNG (PairwiseGP's MAP start) for one run."""
        s = int(rng_for("torch", *keys).integers(2**31))
        self.torch.manual_seed(s)
        np.random.seed(s)  # noqa: NPY002

    def fit(self, Xu: F64, comps: F64) -> tuple[Any, bool]:
        """PairwiseGP on unit-cube points ``Xu`` and ``[winner, loser]`` index rows, with
        fitted hyperparameters; ``ok`` is False if ``fit_gpytorch_mll`` failed (the model
        then keeps its prior hyperparameters)."""
        torch = self.torch
        model = self.PairwiseGP(torch.tensor(Xu), torch.tensor(comps, dtype=torch.long))
        mll = self.Mll(model.likelihood, model)
        ok = True
        try:
            self.fit_mll(mll)
        except Exception:  # botorch's ModelFittingError and numerical failures
            ok = False
        model.eval()
        return model, ok

    def mean(self, model: Any, Xu: F64) -> F64:
        """Marginal posterior mean at the rows of ``Xu`` (a batch of q = 1 posteriors)."""
        with self.torch.no_grad():
            post = model.posterior(self.torch.tensor(Xu).unsqueeze(-2))
            return post.mean.reshape(-1).numpy().copy()

    @staticmethod
    def unit(p: Problem, X: F64) -> F64:
        """User units to the unit cube."""
        lo, hi = p.fn.bounds[:, 0], p.fn.bounds[:, 1]
        return (X - lo) / (hi - lo)

    def run_random(self, p: Problem, seed: int, n: int, noisy: bool) -> Run:
        """PairwiseGP on the shared random pairs, fitted once after the last answer."""
        W, L, lv, _ = random_pairs(p, seed, n, noisy)
        self.seed(p.fn.name, "bt-rand", seed)
        t0 = time.perf_counter()
        Xu = self.unit(p, np.vstack([W, L]))
        comps = np.column_stack([np.arange(n), np.arange(n, 2 * n)])
        model, ok = self.fit(Xu, comps)
        r, regret = score(p, self.mean(model, self.unit(p, p.X_test)))
        return Run(p.fn.name, p.fn.dim, "bt-rand", seed, r, regret, time.perf_counter() - t0,
                   n, failures=int(not ok), levels=lv.tolist())

    def run_eubo(self, p: Problem, seed: int, n: int, noisy: bool) -> Run:
        """PairwiseGP + analytic EUBO, refitted after every answer."""
        torch = self.torch
        person = Person(p.fn.utility, p.range, noisy, rng_for("person", p.fn.name, "bt-eubo",
                                                               seed))
        self.seed(p.fn.name, "bt-eubo", seed)
        rng = rng_for("eubo-init", p.fn.name, seed)
        lo, hi = p.fn.bounds[:, 0], p.fn.bounds[:, 1]
        unit_box = torch.stack([torch.zeros(p.fn.dim), torch.ones(p.fn.dim)])
        t0 = time.perf_counter()
        pts: list[F64] = []  # unit-cube points, two per query
        comps: list[tuple[int, int]] = []
        XA, XB, levels, failures = [], [], [], 0
        model = None
        for q in range(n):
            if q < EUBO_INIT or model is None:
                ua, ub = rng.random(p.fn.dim), rng.random(p.fn.dim)
            else:
                acq = self.EUBO(pref_model=model)
                cand, _ = self.optimize_acqf(acq_function=acq, bounds=unit_box, q=2,
                                             num_restarts=EUBO_RESTARTS,
                                             raw_samples=EUBO_RAW_SAMPLES)
                ua, ub = cand.detach().numpy().copy()
            xa, xb = lo + ua * (hi - lo), lo + ub * (hi - lo)
            a_wins, level = person.answer(xa, xb)
            i = len(pts)
            pts += [ua, ub]
            comps.append((i, i + 1) if a_wins else (i + 1, i))
            XA.append(xa)
            XB.append(xb)
            levels.append(level)
            model, ok = self.fit(np.array(pts), np.array(comps))
            failures += int(not ok)
        assert model is not None
        r, regret = score(p, self.mean(model, self.unit(p, p.X_test)))
        dt = time.perf_counter() - t0
        rp, rpt, edge = query_stats(p, np.array(XA), np.array(XB))
        return Run(p.fn.name, p.fn.dim, "bt-eubo", seed, r, regret, dt, n, rp, rpt, edge,
                   failures, levels)


def import_botorch() -> BoTorch | None:
    """The BoTorch side, or ``None`` if BoTorch is not installed."""
    try:
        return BoTorch()
    except ImportError:
        return None


# ---------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------


def fmt(v: float, digits: int = 3) -> str:
    """A number for the table; ``-`` for NaN."""
    return "-" if not np.isfinite(v) else f"{v:.{digits}f}"


def active_against_random(runs: list[Run]) -> list[tuple[int, int, float, float, float, float]]:
    """``uupl`` against ``uupl-rand`` paired over function and seed, by dimension: rows
    ``(dim, pairs, active mean r, random mean r, mean difference, its standard error)``
    (the error NaN for a single pair); empty without runs of both."""
    rand = {(r.function, r.seed): r.r for r in runs if r.method == "uupl-rand"}
    by_dim: dict[int, list[tuple[float, float]]] = {}
    for r in runs:
        if r.method == "uupl" and (r.function, r.seed) in rand:
            by_dim.setdefault(r.dim, []).append((r.r, rand[(r.function, r.seed)]))
    rows = []
    for d in sorted(by_dim):
        a = np.array(by_dim[d])
        diff = a[:, 0] - a[:, 1]
        se = float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else float("nan")
        rows.append((d, len(diff), float(a[:, 0].mean()), float(a[:, 1].mean()),
                     float(diff.mean()), se))
    return rows


def print_tables(runs: list[Run], methods: list[str], functions: list[TestFunction]) -> None:
    """The accuracy table (one row per function plus the mean), active queries against
    random pairs by dimension (with ``uupl`` and ``uupl-rand``) and the timing table."""

    def cell(fn: str | None, method: str, attr: str) -> float:
        vals = [getattr(r, attr) for r in runs
                if r.method == method and (fn is None or r.function == fn)]
        return float(np.mean(vals)) if vals else float("nan")

    head = ["function", "d"] + [f"{m} {k}" for m in methods for k in ("r", "regret")]
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join(["---"] + ["--:"] * (len(head) - 1)) + "|")
    for f in functions:
        row = [f.name, str(f.dim)] + [fmt(cell(f.name, m, k)) for m in methods
                                      for k in ("r", "regret")]
        print("| " + " | ".join(row) + " |")
    row = ["**mean**", ""] + [f"**{fmt(cell(None, m, k))}**" for m in methods
                              for k in ("r", "regret")]
    print("| " + " | ".join(row) + " |")

    paired = active_against_random(runs)
    if paired:
        print()
        print("uupl's queries against uupl-rand's random pairs, paired over function and seed:")
        print()
        print("| d | pairs | uupl r | uupl-rand r | difference | standard error |")
        print("|---|--:|--:|--:|--:|--:|")
        for d, k, act, rnd, diff, se in paired:
            print(f"| {d} | {k} | {act:.3f} | {rnd:.3f} | {diff:+.4f} | {fmt(se, 4)} |")

    print()
    head = ["method", "runs", "total s", "s / run", "repeated pairs", "repeated points",
            "on boundary", "fit failures"]
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join(["---"] + ["--:"] * (len(head) - 1)) + "|")
    for m in methods:
        rs = [r for r in runs if r.method == m]
        if not rs:
            continue
        total = sum(r.seconds for r in rs)
        nq = sum(r.queries for r in rs)
        active = m in ("uupl", "uupl-best", "uupl-probit", "bt-eubo")
        row = [m, str(len(rs)), f"{total:.1f}", f"{total / len(rs):.2f}",
               f"{sum(r.repeated_pairs for r in rs)} / {nq}" if active else "-",
               f"{sum(r.repeated_points for r in rs)} / {2 * nq}" if active else "-",
               f"{np.mean([r.on_boundary for r in rs]):.0%}" if active else "-",
               str(sum(r.failures for r in rs))]
        print("| " + " | ".join(row) + " |")


def versions() -> dict[str, Any]:
    """Versions of the packages involved."""
    out: dict[str, Any] = {"python": platform.python_version(), "numpy": np.__version__,
                           "platform": platform.platform(), "cpus": os.cpu_count()}
    for pkg in ("uupl", "botorch", "gpytorch", "torch"):
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


# ---------------------------------------------------------------------------
# runs on an executor (--executor)
# ---------------------------------------------------------------------------


def run_one(p: Problem, m: str, seed: int, n: int, noisy: bool, bt: BoTorch | None) -> Run:
    """One (function, method, seed) run; ``UnsupportedError`` if this uupl lacks it."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # BoTorch/GPyTorch numerical notes
        if m == "uupl":
            return run_uupl_active(p, seed, n, noisy, None)
        if m == "uupl-best":
            return run_uupl_active(p, seed, n, noisy, "best")
        if m == "uupl-probit":
            return run_uupl_active(p, seed, n, noisy, None, "probit")
        if m == "uupl-rand":
            return run_uupl_random(p, seed, n, noisy)
        if bt is not None and m == "bt-rand":
            return bt.run_random(p, seed, n, noisy)
        if bt is not None and m == "bt-eubo":
            return bt.run_eubo(p, seed, n, noisy)
    raise ValueError(f"unknown method {m!r}")


@functools.cache
def _worker_problem(name: str) -> Problem:
    return problem(all_functions()[name])


@functools.lru_cache(maxsize=1)
def _worker_botorch() -> BoTorch | None:
    return import_botorch()


def run_unit(name: str, m: str, seed: int, n: int, noisy: bool) -> Run | str:
    """A work unit for ``--executor``: one run, named by plain values (the worker builds
    the function, its test points and BoTorch itself); the reason as a string when this
    uupl does not support the method."""
    bt = _worker_botorch() if m.startswith("bt-") else None
    if m.startswith("bt-") and bt is None:
        return "BoTorch is not installed where this work unit ran"
    try:
        return run_one(_worker_problem(name), m, seed, n, noisy, bt)
    except UnsupportedError as e:
        return str(e)


def make_executor(spec: str) -> tuple[Any, Callable[[], None]]:
    """``--executor``: ``processes[:N]`` (a forkserver ``ProcessPoolExecutor``),
    ``threads[:N]``, ``dask`` (a local Dask cluster) or ``dask:ADDRESS`` (a running
    scheduler, e.g. ``dask:tcp://10.0.0.5:8786``); with the function that shuts it down."""
    import concurrent.futures as cf
    import multiprocessing

    kind, _, arg = spec.partition(":")
    if kind in ("processes", "threads"):
        workers = int(arg) if arg else os.cpu_count() or 1
        if kind == "threads":
            ex: Any = cf.ThreadPoolExecutor(workers)
        else:
            ex = cf.ProcessPoolExecutor(workers,
                                        mp_context=multiprocessing.get_context("forkserver"))
        return ex, ex.shutdown
    if kind == "dask":
        try:
            distributed: Any = importlib.import_module("distributed")
        except ImportError:
            raise SystemExit("--executor dask needs Dask: pip install 'uupl[cluster]'") from None
        client = distributed.Client(arg) if arg else distributed.Client(
            distributed.LocalCluster(dashboard_address=None))
        return client.get_executor(), client.close
    raise SystemExit(f"unknown --executor {spec!r}: processes[:N], threads[:N], dask or "
                     "dask:ADDRESS")


def run_on_executor(spec: str, problems: list[Problem], seeds: int, methods: list[str], n: int,
                    noisy: bool, eubo_seeds: int) -> tuple[list[Run], dict[str, str]]:
    """Every (function, seed, method) run as one work unit on the executor ``spec``; the
    runs come back in the order of the local loop, so the tables and the JSON are the
    local run's (times aside). Progress on stderr as units finish; a failed unit is
    raised naming its function, method and seed."""
    import concurrent.futures as cf

    units = [(p.fn.name, m, seed) for p in problems for seed in range(seeds) for m in methods
             if not (m == "bt-eubo" and seed >= eubo_seeds)]
    ex, close = make_executor(spec)
    try:
        futures = {ex.submit(run_unit, name, m, seed, n, noisy): k
                   for k, (name, m, seed) in enumerate(units)}
        out: list[Run | str | None] = [None] * len(units)
        t0 = time.perf_counter()
        for done, f in enumerate(cf.as_completed(futures), 1):
            k = futures[f]
            try:
                out[k] = f.result()
            except Exception as e:
                for g in futures:
                    g.cancel()
                name, m, seed = units[k]
                raise RuntimeError(f"{name}, method {m}, seed {seed} failed on the executor: "
                                   f"{type(e).__name__}: {e}") from e
            print(f"  {done}/{len(units)} runs  {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr, flush=True)
    finally:
        close()
    runs: list[Run] = []
    dropped: dict[str, str] = {}
    for (_, m, _), r in zip(units, out, strict=True):
        if isinstance(r, str):
            dropped.setdefault(m, r)
        elif r is not None:
            runs.append(r)
    # as the local loop: a method's runs after it was found unsupported are left out
    return [r for r in runs if r.method not in dropped], dropped


def main(argv: list[str] | None = None) -> int:
    """Command line: see the module docstring."""
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"2 seeds, {len(QUICK_FUNCTIONS)} functions, 20 queries")
    ap.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 (5; --quick: 2)")
    ap.add_argument("--queries", type=int, default=None, help="queries per run (40; --quick: 20)")
    ap.add_argument("--functions", default=None,
                    help="comma-separated names (default all: "
                         + ",".join(all_functions()) + ")")
    ap.add_argument("--eubo", action="store_true", help="add BoTorch PairwiseGP + EUBO (slow)")
    ap.add_argument("--eubo-seeds", type=int, default=None, metavar="N",
                    help="run EUBO on the first N seeds only (default: all)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--noisy", dest="noisy", action="store_true", default=True,
                   help="probit answers, noise 10%% of the utility range (default)")
    g.add_argument("--deterministic", dest="noisy", action="store_false",
                   help="the better option always wins")
    ap.add_argument("--no-botorch", action="store_true", help="uupl columns only")
    ap.add_argument("--methods", default=None,
                    help="comma-separated subset of " + ",".join(METHOD_ORDER)
                         + " (default: all that apply)")
    ap.add_argument("--json", metavar="PATH", help="write every run as JSON to PATH")
    ap.add_argument("--swap-kernels", action="store_true",
                    help="diagnostic: score the active and the random-pair run's answers "
                         "under each other's final kernel (uupl only)")
    ap.add_argument("--executor", metavar="SPEC", default=None,
                    help="run every (function, seed, method) as a work unit on processes[:N], "
                         "threads[:N], dask (a local cluster) or dask:ADDRESS; the same "
                         "numbers as the local loop")
    args = ap.parse_args(argv)

    fns = all_functions()
    if args.functions:
        names = [s.strip() for s in args.functions.split(",") if s.strip()]
        unknown = [s for s in names if s not in fns]
        if unknown:
            ap.error(f"unknown functions {unknown}; known: {', '.join(fns)}")
    else:
        names = list(QUICK_FUNCTIONS) if args.quick else list(fns)
    seeds = args.seeds if args.seeds is not None else (2 if args.quick else 5)
    n = args.queries if args.queries is not None else (20 if args.quick else 40)
    if seeds < 1 or n < 2:
        ap.error("need --seeds >= 1 and --queries >= 2")

    if args.swap_kernels:
        if args.methods or args.eubo:
            ap.error("--swap-kernels runs uupl and uupl-rand only (no --methods, --eubo)")
        if uupl_api() != "box":
            ap.error("--swap-kernels needs uupl.PreferenceModel(bounds=...)")
        t_start = time.perf_counter()
        swaps = []
        for k in names:
            p = problem(fns[k])
            for seed in range(seeds):
                swaps.append(swap_kernels(p, seed, n, args.noisy))
            print(f"  {k:<12} d={p.fn.dim}", file=sys.stderr, flush=True)
        print(f"{seeds} seeds x {n} queries; answerer "
              f"{'noisy (probit, 10% of range)' if args.noisy else 'deterministic'}")
        print_swaps(swaps)
        print(f"\ntotal {time.perf_counter() - t_start:.0f} s")
        if args.json:
            with open(args.json, "w", encoding="utf-8") as fh:
                json.dump({"meta": versions(), "swaps": [asdict(s) for s in swaps]}, fh,
                          indent=1)
            print(f"wrote {args.json}")
        return 0

    eubo_seeds = seeds if args.eubo_seeds is None else min(args.eubo_seeds, seeds)
    bt = None if args.no_botorch else import_botorch()
    meta = versions()
    meta.update(uupl_api=uupl_api(), seeds=seeds, queries=n, noisy=args.noisy,
                eubo=args.eubo and bt is not None, eubo_seeds=eubo_seeds,
                loadavg_at_start=list(os.getloadavg()))
    print(" | ".join(f"{k} {meta[k]}" for k in ("uupl", "botorch", "gpytorch", "torch", "numpy")
                     if meta[k]))
    print(f"uupl model: {meta['uupl_api']}; {seeds} seeds x {n} queries; answerer "
          f"{'noisy (probit, 10% of range)' if args.noisy else 'deterministic'}; "
          f"load average {meta['loadavg_at_start']}")
    if args.eubo and eubo_seeds < seeds:
        print(f"bt-eubo on seeds 0..{eubo_seeds - 1} only")
    if bt is None and not args.no_botorch:
        print("BoTorch is not installed: uupl columns only (pip install botorch)")

    methods = ["uupl", "uupl-best", "uupl-rand"]
    if bt is not None:
        methods.append("bt-rand")
        if args.eubo:
            methods.append("bt-eubo")
    if args.methods:
        wanted = [s.strip() for s in args.methods.split(",") if s.strip()]
        unknown = [s for s in wanted if s not in METHOD_ORDER]
        if unknown:
            ap.error(f"unknown methods {unknown}; known: {', '.join(METHOD_ORDER)}")
        # uupl-probit runs only when asked for
        methods = [m for m in METHOD_ORDER if m in wanted and (m in methods or m == "uupl-probit")]
    runs: list[Run] = []
    problems = [problem(fns[k]) for k in names]
    dropped: dict[str, str] = {}
    t_start = time.perf_counter()
    if args.executor:
        runs, dropped = run_on_executor(args.executor, problems, seeds, methods, n, args.noisy,
                                        eubo_seeds)
    else:
        for p in problems:
            t_fn = time.perf_counter()
            for seed in range(seeds):
                for m in methods:
                    if m in dropped or (m == "bt-eubo" and seed >= eubo_seeds):
                        continue
                    try:
                        runs.append(run_one(p, m, seed, n, args.noisy, bt))
                    except UnsupportedError as e:
                        dropped[m] = str(e)
            print(f"  {p.fn.name:<12} d={p.fn.dim}  range {p.range:.4g}  "
                  f"{time.perf_counter() - t_fn:.1f} s", file=sys.stderr, flush=True)
    for m, why in dropped.items():
        print(f"({m} left out: this uupl does not support it: {why})")
    methods = [m for m in METHOD_ORDER if m in methods and m not in dropped]
    print()
    print_tables(runs, methods, [p.fn for p in problems])
    total = time.perf_counter() - t_start
    print(f"\ntotal {total:.0f} s")

    if args.json:
        out = {
            "meta": {**meta, "total_seconds": total, "dropped": dropped,
                     "level_cuts": LEVEL_CUTS, "noise_fraction": NOISE_FRACTION,
                     "n_test": N_TEST},
            "functions": [{"name": p.fn.name, "dim": p.fn.dim, "bounds": p.fn.bounds.tolist(),
                           "range": p.range, "note": p.fn.note} for p in problems],
            "runs": [asdict(r) for r in runs],
        }
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(out, fh, indent=1)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
