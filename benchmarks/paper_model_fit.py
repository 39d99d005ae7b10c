"""Why the paper's model with fitted widths falls short of the hand-tuned width (issue 36,
item 3): its evidence against the accuracy, along the lengthscale, on the answers the
fitted model itself asked for.

What is measured
----------------
For each trial of ``--task`` (the paper's fitted model, method ``uupl``: probit,
designed levels, GMM, ARD lengthscales refitted after every answer, the library's
queries; ``uupl.sim.run_trials(task, "uupl", seed=100 + t)``), on the final model's
answers:

* the fitted lengthscales and the final r (Pearson r of the posterior mean against the
  ground truth on the task's grid);
* r of the same answers under the task's hand-tuned isotropic width (no fitting): how
  much of the gap the width alone explains, with the questions held fixed;
* a scan of the fitted lengthscales times ``f`` (0.5 .. 1.4): r and the EP log evidence
  (``log_evidence("ep")``, the fit's objective without its prior), so the evidence's
  maximum can be set beside r's;
* with ``--random``, the same model asked ``queries`` random pairs instead (the
  library's loop with ``initial_random = queries``): whether the actively chosen pairs
  are why the fit leans long;
* with ``--graded``, the same answers fitted by the graded likelihood
  (``PreferenceModel(bounds=..., likelihood="graded")``, lengthscales and variance
  fitted): its lengthscales and r, and r of the paper's model at those lengthscales.

Nothing is fitted or tuned here; the script only reads the models::

    python benchmarks/paper_model_fit.py                       # thermal, 6 trials
    python benchmarks/paper_model_fit.py --task tabletop --trials 4 --random --graded
    python benchmarks/paper_model_fit.py --quick               # thermal, 2 trials

thermal takes about 10 s on 2 cores, tabletop about a minute.
"""

from __future__ import annotations

import argparse
import json
import statistics

import numpy as np

import uupl
from uupl import sim

FACTORS = (0.5, 0.7, 0.85, 1.0, 1.2, 1.4)
SEED = 100


def pearson_r(model: uupl.PreferenceModel, grid: np.ndarray, truth: np.ndarray) -> float:
    """Pearson r of ``model``'s posterior mean against ``truth`` on ``grid``."""
    return float(np.corrcoef(model.predict_mean(grid), truth)[0, 1])


def refit(model: uupl.PreferenceModel, kernel: uupl.RBF) -> uupl.PreferenceModel:
    """``model``'s answers, levels and GMM under ``kernel``, not fitted."""
    P, C = model.points, model.comparisons
    m = uupl.PreferenceModel(kernel, levels=model.levels, gmm=model.gmm)
    m.add_many(P[C[:, 0]], P[C[:, 1]], C[:, 2])
    return m


def random_pairs_trial(task: sim.SimTask, seed: int, queries: int) -> uupl.PreferenceModel:
    """The ``uupl`` method's model asked ``queries`` random pairs (the study's person)."""
    B = task.bounds
    m = uupl.PreferenceModel(bounds=B, likelihood="probit", initial_random=queries)
    loop = uupl.ActiveLoop(B, "library", seed)
    person = sim.SimulatedPerson(task.reward_range, seed=seed)
    for q in range(1, queries + 1):
        a, b = loop.propose(m, q)
        ra, rb = task.reward(np.array([a, b]))
        a_wins, level = person.answer(float(ra), float(rb))
        uupl.ActiveLoop.record(m, a, b, "a" if a_wins else "b", level)
    return m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="thermal", choices=("thermal", "tabletop", "driving"))
    ap.add_argument("--trials", type=int, default=6)
    ap.add_argument("--queries", type=int, help="default: the task's (Table I)")
    ap.add_argument("--random", action="store_true", help="also ask random pairs")
    ap.add_argument("--graded", action="store_true",
                    help="also fit the graded likelihood to the same answers")
    ap.add_argument("--quick", action="store_true", help="2 trials")
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args(argv)
    if args.quick:
        args.trials = 2
    if args.trials < 1:
        ap.error("--trials must be at least 1")
    task = sim.SimTask(args.task)
    queries = args.queries or task.queries
    grid, truth = task.grid(), task.reward(task.grid())
    hand = uupl.RBF(gamma=task.settings["gamma"])
    print(f"{args.task}: {queries} answers, hand-tuned lengthscale "
          f"{float(np.atleast_1d(hand.lengthscale)[0]):.3f}, trials {args.trials}")
    _, _, models = sim.run_trials(args.task, "uupl", trials=args.trials, queries=queries,
                                  eval_every=queries, seed=SEED, return_models=True)
    fitted, handed, best_f, argmax_f, rows = [], [], [], [], []
    head = " | ".join(f"x{f:g}: r / ln Z" for f in FACTORS)
    print(f"| trial | fitted lengthscales | r | hand-tuned r | {head} |")
    print("|" + "---|" * (4 + len(FACTORS)))
    for t, m in enumerate(models):
        assert isinstance(m, uupl.PreferenceModel)
        ls = np.atleast_1d(m.kernel.lengthscale)
        r_fit, r_hand = pearson_r(m, grid, truth), pearson_r(refit(m, hand), grid, truth)
        scan = []
        for f in FACTORS:
            s = refit(m, uupl.RBF(lengthscale=ls * f))
            scan.append((pearson_r(s, grid, truth), s.log_evidence("ep")))
        fitted.append(r_fit)
        handed.append(r_hand)
        best_f.append(FACTORS[int(np.argmax([r for r, _ in scan]))])
        argmax_f.append(FACTORS[int(np.argmax([z for _, z in scan]))])
        rows.append({"seed": SEED + t, "lengthscales": ls.tolist(), "r": r_fit,
                     "hand_tuned_r": r_hand, "factors": list(FACTORS),
                     "scan_r": [r for r, _ in scan], "scan_log_evidence": [z for _, z in scan]})
        cells = " | ".join(f"{r:.3f} / {z:.1f}" for r, z in scan)
        print(f"| {SEED + t} | {np.round(ls, 3).tolist()} | {r_fit:.4f} | {r_hand:.4f} "
              f"| {cells} |")
    print(f"\nmean r: fitted {statistics.fmean(fitted):.4f}, same answers at the "
          f"hand-tuned width {statistics.fmean(handed):.4f}")
    print(f"scan factor with the best r: {best_f}; with the highest evidence: {argmax_f}")
    if args.random:
        for t, row in enumerate(rows):
            m = random_pairs_trial(task, SEED + t, queries)
            row["random_r"] = pearson_r(m, grid, truth)
            row["random_lengthscales"] = np.atleast_1d(m.kernel.lengthscale).tolist()
        print(f"random pairs: mean r {statistics.fmean(r['random_r'] for r in rows):.4f}, "
              f"lengthscales {[np.round(r['random_lengthscales'], 3).tolist() for r in rows]}")
    if args.graded:
        for row, m in zip(rows, models, strict=True):
            assert isinstance(m, uupl.PreferenceModel)
            P, C = m.points, m.comparisons
            g = uupl.PreferenceModel(bounds=task.bounds, likelihood="graded", gmm=m.gmm)
            g.add_many(P[C[:, 0]], P[C[:, 1]], C[:, 2])
            gls = np.atleast_1d(g.kernel.lengthscale)
            row["graded_lengthscales"], row["graded_r"] = gls.tolist(), pearson_r(g, grid, truth)
            row["paper_at_graded_r"] = pearson_r(refit(m, uupl.RBF(lengthscale=gls)), grid, truth)
        print(f"graded fit of the same answers: mean r "
              f"{statistics.fmean(r['graded_r'] for r in rows):.4f}, the paper's model at "
              f"its lengthscales {statistics.fmean(r['paper_at_graded_r'] for r in rows):.4f}, "
              f"lengthscales {[np.round(r['graded_lengthscales'], 3).tolist() for r in rows]}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"task": args.task, "queries": queries, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
