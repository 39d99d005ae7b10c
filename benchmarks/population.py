"""The population prior: does a new participant learn faster from the others' answers?

What is measured
----------------
For each family of simulated populations (below), dimension (3-D and 4-D) and seed:

1. 20 earlier participants, each a draw from the family, answer 20 active queries of the
   default model ``uupl.PreferenceModel(bounds=...)`` (as in a study without a prior);
2. ``uupl.Population.from_models`` fits the population from their 20 models;
3. a new participant from the same family answers 20 queries twice, once with a cold
   default model and once with ``PreferenceModel(bounds=..., population=pop)``; ``r`` is
   the Pearson correlation of the posterior mean with their true utility on 1000 uniform
   test points, after 10 and after 20 queries;
4. a participant *unlike* the population (the negated shared function plus their own
   deviation) does the same.

Targets (issue 36, item 1): (a) ``r`` after 10 queries with the prior at least ``r``
after 20 without it; (b) for the unlike participant, after 20 queries no worse than the
cold model by more than 0.02. Means with standard errors over seeds, then every seed's
row (so that a miss can be told from noise) and how many seeds met each target.

The answerer is ``uupl.SimulatedPerson`` (its level cuts on the gap relative to the
utility range, answer noise at its default), the same for every model.

The families
------------
``gp`` (the family the method is designed around): ``f_i = g + h_i`` with ``g`` and
``h_i`` independent zero-mean GP draws (RBF, lengthscale 0.3 of the unit box, by 512
random Fourier features), ``h_i`` at 0.5 of ``g``'s amplitude. The unlike participant
is ``-g + h``.

``bumps`` (a second family the method was not designed around): each person's utility
is a sum of three Gaussian bumps whose centres are the population's centres moved by
N(0, 0.08^2) per coordinate, whose heights are the population's times a log-normal factor
(sd 0.3), and whose widths are 0.2; plus a random linear tilt of slope N(0, 0.3^2) per
coordinate. The unlike participant's utility is minus that of a typical person.

``waves`` (a hold-out family, written after the first two had been run and not used
to choose anything): the shared function is two plane waves, ``cos(2 pi f_k u_k . x +
phi_k)`` with random unit directions ``u_k``, frequencies 1 and 1.6 and amplitudes 1 and
0.6; each person scales each wave's amplitude by a log-normal factor (sd 0.3) and adds
an ideal point of their own, ``-0.8 |x - p|^2`` with ``p`` uniform in the box. The
unlike participant's utility is minus that of a typical person.

Nothing was tuned on this benchmark: the deviation-scale grid and its prior were set
before the first run, from the model's definition (see ``docs/population.md``).

Run ``python benchmarks/population.py`` (5 seeds, both families, 3-D and 4-D) or
``--quick`` (2 seeds, 3-D); ``--seeds N``, ``--families gp,bumps,waves`` (default
``gp,bumps``), ``--dims 3,4``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import uupl
from uupl import sim

PEOPLE = 20
ANSWERS = 20
QUERIES = 20
TEST_POINTS = 1000

Utility = Callable[[np.ndarray], np.ndarray]


def rff(rng: np.random.Generator, d: int, lengthscale: float = 0.3,
        features: int = 512) -> Utility:
    """One draw of a zero-mean unit-variance RBF GP on ``[0, 1]^d`` (random features)."""
    w = rng.normal(size=(features, d)) / lengthscale
    b = rng.uniform(0, 2 * np.pi, size=features)
    a = rng.normal(size=features) * math.sqrt(2.0 / features)
    return lambda x: np.cos(np.atleast_2d(x) @ w.T + b) @ a


def gp_family(rng: np.random.Generator, d: int) -> tuple[Callable[[], Utility], Utility]:
    """(a sampler of members, the unlike member) of the ``gp`` family."""
    g = rff(rng, d)

    def member() -> Utility:
        h = rff(rng, d)
        return lambda x: g(x) + 0.5 * h(x)

    h_new = rff(rng, d)
    return member, (lambda x: -g(x) + 0.5 * h_new(x))


def bumps_family(rng: np.random.Generator, d: int) -> tuple[Callable[[], Utility], Utility]:
    """(a sampler of members, the unlike member) of the ``bumps`` family."""
    centres = rng.uniform(0.15, 0.85, size=(3, d))
    heights = np.array([1.0, 0.7, -0.6])

    def draw() -> Utility:
        c = centres + rng.normal(scale=0.08, size=centres.shape)
        h = heights * np.exp(rng.normal(scale=0.3, size=3))
        tilt = rng.normal(scale=0.3, size=d)

        def u(x: np.ndarray) -> np.ndarray:
            x = np.atleast_2d(x)
            r2 = ((x[:, None, :] - c[None]) ** 2).sum(-1)
            return np.exp(-r2 / (2 * 0.2**2)) @ h + x @ tilt

        return u

    typical = draw()
    return draw, (lambda x: -typical(x))


def waves_family(rng: np.random.Generator, d: int) -> tuple[Callable[[], Utility], Utility]:
    """(a sampler of members, the unlike member) of the hold-out ``waves`` family."""
    dirs = rng.normal(size=(2, d))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    freq = np.array([1.0, 1.6])
    phase = rng.uniform(0, 2 * np.pi, size=2)
    amp = np.array([1.0, 0.6])

    def draw() -> Utility:
        a = amp * np.exp(rng.normal(scale=0.3, size=2))
        ideal = rng.uniform(size=d)

        def u(x: np.ndarray) -> np.ndarray:
            x = np.atleast_2d(x)
            waves = np.cos(2 * np.pi * (x @ dirs.T) * freq + phase) @ a
            return waves - 0.8 * ((x - ideal) ** 2).sum(-1)

        return u

    typical = draw()
    return draw, (lambda x: -typical(x))


FAMILIES = {"gp": gp_family, "bumps": bumps_family, "waves": waves_family}


def utility_range(u: Utility, d: int, rng: np.random.Generator) -> float:
    v = u(rng.uniform(size=(4096, d)))
    return float(v.max() - v.min())


def run_person(model: Any, u: Utility, d: int, seed: int, test: np.ndarray,
               checkpoints: tuple[int, ...]) -> dict[int, float]:
    """Asks ``max(checkpoints)`` queries; ``r`` at each checkpoint."""
    rng = np.random.default_rng(seed)
    person = sim.SimulatedPerson(utility_range(u, d, rng), seed=seed)
    truth = u(test)
    out = {}
    for q in range(1, max(checkpoints) + 1):
        a, b = model.next_query(seed=seed * 1000 + q)
        a_wins, level = person.answer(float(u(a)[0]), float(u(b)[0]))
        winner, loser = (a, b) if a_wins else (b, a)
        model.add(winner, loser, level=level)
        if q in checkpoints:
            out[q] = float(np.corrcoef(model.predict_mean(test), truth)[0, 1])
    return out


def trial(family: str, d: int, seed: int) -> dict[str, float]:
    rng = np.random.default_rng([seed, d, list(FAMILIES).index(family)])
    member, unlike = FAMILIES[family](rng, d)
    bounds = [[0.0, 1.0]] * d
    test = rng.uniform(size=(TEST_POINTS, d))
    t0 = time.perf_counter()
    earlier = []
    for i in range(PEOPLE):
        m = uupl.PreferenceModel(bounds=bounds)
        run_person(m, member(), d, 10_000 * seed + i, test, (ANSWERS,))
        earlier.append(m)
    t_people = time.perf_counter() - t0
    t0 = time.perf_counter()
    pop = uupl.Population.from_models(earlier)
    t_fit = time.perf_counter() - t0
    new = member()
    res: dict[str, float] = {"t_people": t_people, "t_fit": t_fit,
                             "split": pop.report["split"]}
    s_new, s_unlike = 7_777 + seed, 8_888 + seed
    cold = run_person(uupl.PreferenceModel(bounds=bounds), new, d, s_new, test, (10, 20))
    t0 = time.perf_counter()
    warm_model = uupl.PreferenceModel(bounds=bounds, population=pop)
    warm = run_person(warm_model, new, d, s_new, test, (10, 20))
    res["t_warm_per_answer"] = (time.perf_counter() - t0) / QUERIES
    res.update(cold10=cold[10], cold20=cold[20], pop10=warm[10], pop20=warm[20])
    cold_u = run_person(uupl.PreferenceModel(bounds=bounds), unlike, d, s_unlike, test, (20,))
    warm_u = run_person(uupl.PreferenceModel(bounds=bounds, population=pop), unlike, d,
                        s_unlike, test, (20,))
    res.update(unlike_cold20=cold_u[20], unlike_pop20=warm_u[20])
    return res


def mean_se(v: list[float]) -> tuple[float, float]:
    a = np.asarray(v)
    se = float(a.std(ddof=1) / math.sqrt(len(a))) if len(a) > 1 else float("nan")
    return float(a.mean()), se


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 seeds, 3-D only")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--families", default="gp,bumps")
    ap.add_argument("--dims", default=None)
    args = ap.parse_args(argv)
    seeds = args.seeds or (2 if args.quick else 5)
    dims = [int(v) for v in (args.dims or ("3" if args.quick else "3,4")).split(",")]
    families = args.families.split(",")
    print(f"# {PEOPLE} earlier participants x {ANSWERS} answers; {seeds} seeds; "
          "r on 1000 test points (mean +- se)")
    print("| family | d | cold r@10 | cold r@20 | pop r@10 | pop r@20 | (a) pop@10 - cold@20 "
          "| unlike: cold r@20 | unlike: pop r@20 | (b) pop - cold | split | fit s | "
          "ms/answer |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    per_seed: dict[tuple[str, int], list[dict[str, float]]] = {}
    for family in families:
        for d in dims:
            rows = [trial(family, d, s) for s in range(seeds)]

            def cell(key: str, rows: list[dict[str, float]] = rows) -> str:
                m, se = mean_se([r[key] for r in rows])
                return f"{m:.3f} ± {se:.3f}"

            for r in rows:
                r["a"] = r["pop10"] - r["cold20"]
                r["b"] = r["unlike_pop20"] - r["unlike_cold20"]
            per_seed[(family, d)] = rows
            fit = np.mean([r["t_fit"] for r in rows])
            per = 1000 * np.mean([r["t_warm_per_answer"] for r in rows])
            print(f"| {family} | {d} | {cell('cold10')} | {cell('cold20')} | {cell('pop10')} "
                  f"| {cell('pop20')} | {cell('a')} | {cell('unlike_cold20')} "
                  f"| {cell('unlike_pop20')} | {cell('b')} | {cell('split')} | {fit:.2f} "
                  f"| {per:.0f} |", flush=True)
    print("\n# per seed: (a) pop r@10 - cold r@20 (met when >= 0); (b) unlike pop r@20 - "
          "cold r@20 (met when >= -0.02)")
    print("| family | d | seed | cold r@10 | cold r@20 | pop r@10 | pop r@20 | (a) "
          "| unlike: cold r@20 | unlike: pop r@20 | (b) | split |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for (family, d), rows in per_seed.items():
        for seed, r in enumerate(rows):
            cells = " | ".join(f"{r[k]:.3f}" for k in (
                "cold10", "cold20", "pop10", "pop20", "a", "unlike_cold20",
                "unlike_pop20", "b", "split"))
            print(f"| {family} | {d} | {seed} | {cells} |")
    for (family, d), rows in per_seed.items():
        met_a = sum(r["a"] >= 0 for r in rows)
        met_b = sum(r["b"] >= -0.02 for r in rows)
        print(f"# {family} {d}-D: (a) met in {met_a}/{len(rows)} seeds, "
              f"(b) in {met_b}/{len(rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
