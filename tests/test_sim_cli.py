"""The simulation pieces and the command line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uupl import cli, sim


def test_tabletop_and_person() -> None:
    task = sim.Tabletop()
    grid = task.grid()
    assert grid.shape == (10201, 2) and task.grid_shape == (101, 101)
    r = task.reward(grid)
    assert r.max() - r.min() == pytest.approx(task.reward_range)
    assert np.argmax(r) == np.argmin(np.sum((grid - [2.0, 2.0]) ** 2, axis=1))
    p = sim.SimulatedPerson(task.reward_range, seed=0)
    assert p.answer(0.5, 0.0) == (True, 1)
    assert p.level_for(0.001) == 4
    with pytest.raises(ValueError):
        sim.SimulatedPerson(0.0)
    assert sim.pearson([1.0, 2.0, 3.0], [2.0, 4.0, 7.0]) > 0.98
    with pytest.raises(ValueError):
        sim.pearson([1.0, 2.0], [1.0])


def test_demo_writes_png_and_learns(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "demo.png"
    # 30 queries: 10 random pairs and 20 active ones (over seeds 0-5 the study's mean
    # passes r = 0.7 after about 20-23 answers; seed 0 has 0.55 at 25 and 0.89 at 30)
    assert cli.main(["demo", "--queries", "30", "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    r = float(text.split("Pearson r on the 101 x 101 grid): ")[1].split()[0])
    assert r > 0.8, text
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_usage_errors() -> None:
    with pytest.raises(SystemExit):
        cli.main(["demo", "--queries", "0"])
    assert cli.main([]) == 2
