"""``uupl reproduce``: the quick study runs, writes its files, and checks the ordering."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uupl import cli, reproduce


def test_quick_study_writes_tables_and_figures(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "results"
    assert cli.main(["reproduce", "--quick", "--quiet", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "ordering check passed" in text
    for name in ("table1.md", "table1.csv", "results.json", "accuracy_curves.png",
                 "ablation.png", "variance.png", "calibration.png", "calibration.md",
                 "learned_functions.png", "tasks.png"):
        assert (out / name).stat().st_size > 0, name
    results = json.loads((out / "results.json").read_text())
    keys = {(r["task"], r["method"]) for r in results["runs"]}
    assert ("driving", "benavoli") in keys and ("tabletop", "uupl-no-both") in keys
    run = next(r for r in results["runs"] if r["method"] == "uupl")
    assert len(run["r"]) == 2 and len(run["r"][0]) == len(run["answers"])
    # deterministic for a seed
    again = tmp_path / "again"
    assert cli.main(["reproduce", "--quick", "--quiet", "--out", str(again)]) == 0
    second = json.loads((again / "results.json").read_text())
    assert [r["r"] for r in second["runs"]] == [r["r"] for r in results["runs"]]


def test_ordering_check_can_fail() -> None:
    def results(biyik: tuple[float, float, float]) -> dict[str, object]:
        runs = []
        for i, task in enumerate(reproduce.TASKS):
            for method in reproduce.MAIN:
                final = {"uupl": 0.8, "biyik": biyik[i]}.get(method, 0.5)
                runs.append({"task": task, "method": method, "answers": [5, 10],
                             "r": [[0.1, final], [0.2, final]]})
        return {"runs": runs}

    # better on two tasks, worse on average: passes
    assert reproduce.ordering_violations(results((0.9, 0.9, 0.5))) == []
    bad = reproduce.ordering_violations(results((0.9, 0.9, 0.7)))
    assert len(bad) == 1 and bad[0].startswith("Baseline 3"), bad
    rows = reproduce.table_rows(results((0.9, 0.9, 0.7)))
    assert rows[0]["driving_reach_0.7"] == 10


def test_reproduce_usage_errors() -> None:
    with pytest.raises(SystemExit):
        cli.main(["reproduce", "--trials", "1"])
