"""Mixed utilities: a typed space against "fit continuous and round" (issue 35, item 1).

What is measured
----------------
Each trial draws a utility on a space of two continuous features, one binary and one
categorical feature of four choices (``FEATURES``), a simulated person answers 40
pairwise queries (``--queries``) about it, and each method is scored on 1000 uniform
random points of the space (held out: drawn from a stream the queries never see):

* ``r``: Pearson correlation between the posterior mean and the true utility at those
  points;
* ``binary`` / ``choice``: whether the method's best point has the binary feature's and
  the categorical feature's value of the true best point (found by enumerating the
  discrete values and a 41 x 41 grid of the continuous ones);
* ``regret``: ``(u_max - u(x_hat)) / (u_max - u_min)`` of the method's best point
  ``x_hat`` (0 = the true best).

The utility of trial ``s`` (seeded): ``g(x0, x1) + b * beta + effect[c]`` where ``g`` is
three Gaussian bumps (centres uniform in the unit square, widths 0.15-0.4, heights
0.3-1), whose first bump moves by 0.3 along ``x0`` when the binary feature is on (an
interaction); ``beta`` is uniform in ``[-0.8, 0.8]``, and the four choices' effects are
normal with standard deviation 0.5. Every part is on the scale of ``g``, so each feature
matters.

The simulated person is the one of ``benchmarks/functions.py``: it picks the first option
with probability ``Phi(gap / sigma)``, ``sigma`` = 10% of the utility's range ``R`` over
the held-out points, and says level 1 when ``|gap| / R >= 0.25``, 2 when ``>= 0.12``,
3 when ``>= 0.04``, else 4 (``uupl.SimulatedPerson``'s cuts).

Methods
-------
* ``typed``: ``uupl.PreferenceModel(space=uupl.Space(FEATURES))`` at its defaults: the
  queries ``m.next_query(seed=q)`` are points of the space, the categorical feature is
  read by the exchangeable kernel, and the best point is ``m.best()``.
* ``round``: the same default model on the box ``[0, 1]^2 x [0, 1] x [0, 3]`` (the binary
  feature and the choice's index as continuous coordinates); each query is rounded to
  the nearest valid point before the person sees it, and the model learns from the
  rounded pair (what it was asked about). A pair that rounds to one point is asked
  again with the next seed (up to 8 times, then a random pair). Its best point is
  ``m.best()`` in the box, rounded.

BoTorch's ``MixedSingleTaskGP`` is a regression model, not a preference model: a
comparison with its categorical kernel needs ``PairwiseGP`` with a hand-built kernel and
BoTorch installed, which this machine does not have; it is not run here.

Usage
-----
::

    python benchmarks/mixed_space.py                 # 20 trials, 40 queries
    python benchmarks/mixed_space.py --trials 4 --queries 20      # a quick look
    python benchmarks/mixed_space.py --json mixed.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

import uupl

FEATURES: list[dict[str, Any]] = [
    {"name": "x0", "kind": "continuous", "bounds": [0.0, 1.0]},
    {"name": "x1", "kind": "continuous", "bounds": [0.0, 1.0]},
    {"name": "switch", "kind": "binary"},
    {"name": "choice", "kind": "categorical", "choices": ["a", "b", "c", "d"]},
]
CHOICES = 4
BOX = [[0.0, 1.0], [0.0, 1.0], [0.0, 1.0], [0.0, float(CHOICES - 1)]]
TEST_POINTS = 1000
CUTS = (0.25, 0.12, 0.04)
NOISE = 0.10


@dataclass
class Utility:
    """One trial's utility on coordinates ``(x0, x1, switch, choice index)``."""

    centres: np.ndarray
    widths: np.ndarray
    heights: np.ndarray
    beta: float
    effects: np.ndarray

    @staticmethod
    def draw(rng: np.random.Generator) -> Utility:
        return Utility(rng.uniform(0, 1, (3, 2)), rng.uniform(0.15, 0.4, 3),
                       rng.uniform(0.3, 1.0, 3), float(rng.uniform(-0.8, 0.8)),
                       rng.normal(0, 0.5, CHOICES))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)
        c = np.broadcast_to(self.centres, (len(x), 3, 2)).copy()
        c[:, 0, 0] += 0.3 * x[:, 2]                       # the switch moves the first bump
        d2 = ((x[:, None, :2] - c) ** 2).sum(-1)
        g = (self.heights * np.exp(-0.5 * d2 / self.widths**2)).sum(-1)
        return g + self.beta * x[:, 2] + self.effects[x[:, 3].astype(int)]


def random_points(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.column_stack([rng.uniform(0, 1, n), rng.uniform(0, 1, n),
                            rng.integers(0, 2, n), rng.integers(0, CHOICES, n)]).astype(float)


def true_best(u: Utility) -> np.ndarray:
    t = np.linspace(0, 1, 41)
    g0, g1 = np.meshgrid(t, t)
    best, best_u = None, -math.inf
    for s in (0.0, 1.0):
        for c in range(CHOICES):
            x = np.column_stack([g0.ravel(), g1.ravel(), np.full(g0.size, s),
                                 np.full(g0.size, float(c))])
            v = u(x)
            i = int(np.argmax(v))
            if v[i] > best_u:
                best, best_u = x[i], float(v[i])
    assert best is not None
    return best


class Person:
    """The noisy answerer of ``benchmarks/functions.py``."""

    def __init__(self, reward_range: float, seed: int) -> None:
        self.range = reward_range
        self.rng = np.random.default_rng(seed)

    def answer(self, ua: float, ub: float) -> tuple[bool, int]:
        gap = ua - ub
        p = 0.5 * math.erfc(-gap / (NOISE * self.range) / math.sqrt(2))
        first = bool(self.rng.uniform() < p)
        g = abs(gap) / self.range
        level = 1 if g >= CUTS[0] else 2 if g >= CUTS[1] else 3 if g >= CUTS[2] else 4
        return first, level


def rounded(x: np.ndarray) -> np.ndarray:
    y = np.array(x, dtype=float)
    y[2] = float(np.clip(np.rint(y[2]), 0, 1))
    y[3] = float(np.clip(np.rint(y[3]), 0, CHOICES - 1))
    return y


def run(method: str, u: Utility, person: Person, queries: int, seed: int,
        test: np.ndarray) -> dict[str, Any]:
    t0 = time.perf_counter()
    space = uupl.Space(FEATURES)
    if method == "typed":
        m = uupl.PreferenceModel(space=space)
    else:
        m = uupl.PreferenceModel(bounds=BOX)
    rng = np.random.default_rng(seed + 10_000)
    repeats = 0
    for q in range(queries):
        a, b = m.next_query(seed=seed * 1000 + q)
        if method == "round":
            a, b = rounded(a), rounded(b)
            tries = 0
            while np.array_equal(a, b) and tries < 8:
                tries += 1
                a, b = m.next_query(seed=seed * 1000 + q + 100 * tries)
                a, b = rounded(a), rounded(b)
            while np.array_equal(a, b):
                a, b = random_points(rng, 2)
            repeats += tries
        first, level = person.answer(float(u(a)[0]), float(u(b)[0]))
        winner, loser = (a, b) if first else (b, a)
        m.add(winner, loser, level=level)
    mean = m.predict_mean(test)
    truth = u(test)
    best = m.best(seed=seed)["point"]
    if method == "round":
        best = rounded(best)
    return {"r": float(np.corrcoef(mean, truth)[0, 1]), "best": best.tolist(),
            "u_best": float(u(best)[0]), "repeats": repeats,
            "seconds": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--queries", type=int, default=40)
    ap.add_argument("--json", metavar="PATH", help="write every run as JSON to PATH")
    args = ap.parse_args(argv)
    rows: list[dict[str, Any]] = []
    for s in range(args.trials):
        rng = np.random.default_rng(s)
        u = Utility.draw(rng)
        test = random_points(np.random.default_rng(s + 1_000_000), TEST_POINTS)
        truth = u(test)
        star = true_best(u)
        u_max = float(u(star)[0])
        u_min = float(truth.min())
        reward_range = float(truth.max() - truth.min())
        for method in ("typed", "round"):
            out = run(method, u, Person(reward_range, s), args.queries, s, test)
            out.update(trial=s, method=method,
                       binary=out["best"][2] == star[2], choice=out["best"][3] == star[3],
                       regret=(u_max - out["u_best"]) / (u_max - u_min))
            rows.append(out)
            print(f"trial {s:2d} {method:5s} r={out['r']:.3f} binary={out['binary']!s:5s} "
                  f"choice={out['choice']!s:5s} regret={out['regret']:.3f} "
                  f"({out['seconds']:.1f} s)", file=sys.stderr, flush=True)
    print(f"\n{args.trials} trials, {args.queries} queries\n")
    print("| method | mean r | r, s.e. | right binary | right choice | mean regret | s/run |")
    print("|---|---|---|---|---|---|---|")
    for method in ("typed", "round"):
        mine = [r for r in rows if r["method"] == method]
        rs = np.array([r["r"] for r in mine])
        print(f"| {method} | {rs.mean():.3f} | {rs.std(ddof=1) / math.sqrt(len(rs)):.3f} | "
              f"{sum(r['binary'] for r in mine)}/{len(mine)} | "
              f"{sum(r['choice'] for r in mine)}/{len(mine)} | "
              f"{np.mean([r['regret'] for r in mine]):.3f} | "
              f"{np.mean([r['seconds'] for r in mine]):.1f} |")
    typed = np.array([r["r"] for r in rows if r["method"] == "typed"])
    rnd = np.array([r["r"] for r in rows if r["method"] == "round"])
    diff = typed - rnd
    print(f"\nr(typed) - r(round): {diff.mean():+.3f} (paired s.e. "
          f"{diff.std(ddof=1) / math.sqrt(len(diff)):.3f}); typed higher in "
          f"{int((diff > 0).sum())}/{len(diff)} trials; repeated rounded queries: "
          f"{sum(r['repeats'] for r in rows if r['method'] == 'round')}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
