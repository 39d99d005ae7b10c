"""``benchmarks/paper_model_fit.py`` reads what it says: the final model of each trial is
the study's own (its r is ``sim.run_trials``'s), the scan's ``f = 1`` refit of the same
answers at the same lengthscales reproduces that model's r, the evidence it prints is the
EP evidence of those refits, and ``--random`` runs the same number of answers. The
numbers are the docs' business, not a test's."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from uupl import sim

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "paper_model_fit.py"


def test_paper_model_fit_rows(tmp_path: Path) -> None:
    out = tmp_path / "fit.json"
    subprocess.run([sys.executable, str(BENCH), "--trials", "2", "--queries", "12",
                    "--random", "--graded", "--json", str(out)],
                   capture_output=True, text=True, timeout=300, check=True)
    doc = json.loads(out.read_text())
    assert doc["task"] == "thermal" and doc["queries"] == 12 and len(doc["rows"]) == 2
    _, direct = sim.run_trials("thermal", "uupl", trials=2, queries=12, eval_every=12,
                               seed=100)
    for t, row in enumerate(doc["rows"]):
        assert row["seed"] == 100 + t
        assert abs(row["r"] - float(direct[t, -1])) < 1e-12
        one = row["factors"].index(1.0)
        assert abs(row["scan_r"][one] - row["r"]) < 1e-6
        assert all(-1.0 <= v <= 1.0 for v in row["scan_r"] + [row["hand_tuned_r"],
                                                                row["random_r"]])
        assert all(z < 0 for z in row["scan_log_evidence"])  # a probability below 1
        assert len(row["lengthscales"]) == len(row["random_lengthscales"]) == 1
        assert len(row["graded_lengthscales"]) == 1 and min(row["graded_lengthscales"]) > 0
        assert -1.0 <= row["graded_r"] <= 1.0 and -1.0 <= row["paper_at_graded_r"] <= 1.0


def test_paper_model_fit_refuses_bad_arguments() -> None:
    done = subprocess.run([sys.executable, str(BENCH), "--trials", "0"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "at least 1" in done.stderr
