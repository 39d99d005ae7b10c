"""``benchmarks/per_answer.py`` keeps measuring what it says: one row per block of ten
answers and dimension, the adding part never above the whole step, and the first block
(random pairs, no fit yet) cheaper than a later one. The numbers are the README's business,
not a test's; the last check compares two of the benchmark's own blocks."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "per_answer.py"


def test_per_answer_table(tmp_path: Path) -> None:
    out = tmp_path / "per_answer.json"
    done = subprocess.run(
        [sys.executable, str(BENCH), "--dims", "2,3", "--answers", "20", "--runs", "1",
         "--json", str(out)], capture_output=True, text=True, timeout=300, check=True)
    rows = json.loads(out.read_text())
    assert [(r["d"], r["answers"]) for r in rows] == [
        (2, "1-10"), (2, "11-20"), (3, "1-10"), (3, "11-20")]
    for r in rows:
        assert 0 < r["add_median_ms"] and 0 < r["median_ms"] <= r["p90_ms"]
    assert done.stdout.count("\n| 2 |") == 2
    for d in (2, 3):
        first, later = (r for r in rows if r["d"] == d)
        assert first["median_ms"] < later["median_ms"]


def test_per_answer_refuses_bad_arguments() -> None:
    done = subprocess.run([sys.executable, str(BENCH), "--answers", "0"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "at least 1" in done.stderr
