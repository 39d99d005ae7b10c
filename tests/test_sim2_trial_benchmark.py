"""``benchmarks/sim2_trial.py`` keeps measuring what it says: one row per method, the
median time between the fastest and the slowest trial, one r per seed within [-1, 1] whose
mean is the row's, and the same r as ``sim.run_trials`` gives for that seed (the script
times the study's own trial). The numbers are the docs' business, not a test's."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path

from uupl import sim

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "sim2_trial.py"


def test_sim2_trial_table(tmp_path: Path) -> None:
    out = tmp_path / "sim2.json"
    done = subprocess.run(
        [sys.executable, str(BENCH), "--seeds", "2", "--queries", "12", "--json", str(out)],
        capture_output=True, text=True, timeout=300, check=True)
    rows = json.loads(out.read_text())
    assert [r["method"] for r in rows] == ["uupl", "uupl-graded"]
    for r in rows:
        assert r["seeds"] == 2 and r["queries"] == 12 and len(r["r"]) == len(r["ms"]) == 2
        assert 0 < r["min_ms"] <= r["median_ms"] <= r["max_ms"]
        assert all(-1.0 <= v <= 1.0 for v in r["r"])
        assert abs(r["mean_r"] - statistics.fmean(r["r"])) < 1e-12
        _, direct = sim.run_trials("tabletop", r["method"], trials=1, queries=12,
                                   eval_every=12, seed=1)
        assert r["r"][1] == float(direct[0, -1])
    assert done.stdout.count("\n| uupl") == 2


def test_sim2_trial_refuses_bad_arguments() -> None:
    done = subprocess.run([sys.executable, str(BENCH), "--seeds", "0"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "at least 1" in done.stderr
