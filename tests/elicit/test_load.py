"""The load benchmark (``benchmarks/load.py``) in its quick mode, so it keeps working: on
SQLite with one worker, and on PostgreSQL with two workers, one of them SIGKILLed halfway;
each participant goes through the whole flow (consent, calibration pairs, queries, a
repeat and a dominated-pair check, the finish page). Only what must hold at any speed is
checked: no connection error, every session finished with its completion code, every
acknowledged answer stored exactly once with every session resumable, and a clean stop.
Its timings are the benchmark's business (README), not a test's."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

LOAD = Path(__file__).resolve().parents[2] / "benchmarks" / "load.py"


def run(tmp_path: Path, *args: str) -> dict[str, Any]:
    out = tmp_path / "load.json"
    done = subprocess.run([sys.executable, str(LOAD), "--quick", "--out", str(out), *args],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    return json.loads(out.read_text())  # type: ignore[no-any-return]


def test_quick_load_on_sqlite(tmp_path: Path) -> None:
    r = run(tmp_path, "--no-wait")
    # 2 calibration pairs, 4 queries, a repeat and a dominated check per session
    assert r["answers_per_session"] == 8
    assert r["answers"] == r["participants"] * r["answers_per_session"] == 160
    assert r["finished_sessions"] == r["completed"] == 20 and r["connection_errors"] == 0
    assert r["lost"] == r["duplicated"] == r["unresumable"] == 0
    assert r["server_log_lines"] <= 4  # the two lines it prints at start, and at stop


def test_quick_load_on_postgres_with_a_killed_worker(tmp_path: Path, pg_database: Any) -> None:
    r = run(tmp_path, "--no-wait", "--workers", "2", "--kill-worker", "--database",
            pg_database())
    assert r["store"] == "postgresql" and r["workers"] == 2 and r["killed_after"] is not None
    assert r["finished_sessions"] == r["completed"] == 20 and r["connection_errors"] == 0
    assert r["lost"] == r["duplicated"] == r["unresumable"] == 0
