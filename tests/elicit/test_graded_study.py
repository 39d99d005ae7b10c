"""Sessions whose likelihood is graded: the calibration fits the participant's graded cuts
(``uupl.calibrate_graded`` on the wizard's answers), the session stores them with its
calibration report, the model uses them (and a restart rebuilds the same model), and
the defaults stand in when calibration is skipped, fails or a condition asks for the
designed levels. The probit path is unchanged. Runs on SQLite and PostgreSQL (the
``store`` fixture)."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import pytest

import uupl
from uupl.elicit import SessionConfig, SessionManager, pilot, tasks
from uupl.elicit.session import SCORE_RANGE
from uupl.elicit.store import SqliteStore, Store

DEFAULT_CUTS = (0.51, 0.305, 0.10)


def _answer_all(s: Any, person: Any) -> dict[str, Any]:
    st = s.state()
    while st["phase"] in ("calibration", "learning"):
        p = st["pending"]
        if st["phase"] == "calibration":
            st = s.answer_calibration(p["index"],
                                      person.calibration_level(p["score_a"], p["score_b"]))
        else:
            st = s.answer(p["index"], *person.choose(s.task, p["a"]["x"], p["b"]["x"]))
    return dict(st)


def _manager(store: Store, **config: Any) -> SessionManager:
    cfg = {"queries": 4, "calibration_pairs": 8, "likelihood": "graded"} | config
    return SessionManager(store, tasks.builtin("thermal"), SessionConfig(**cfg), seed=3)


def test_a_graded_session_uses_and_stores_the_calibrated_cuts(store: Store,
                                                              person: Any) -> None:
    s = _manager(store, calibration="run").start("p1")
    _answer_all(s, person)
    row = store.session(s.id)
    pairs = [p for p in store.calibration_pairs(s.id) if p.level is not None]
    gaps, levels = [p.gap for p in pairs], [int(p.level or 0) for p in pairs]
    want = uupl.calibrate_graded(gaps, levels, SCORE_RANGE)
    report = row.calibration_report
    assert report is not None
    assert report["graded"] == json.loads(json.dumps(want.to_dict()))
    # the probit calibration is still there, unchanged
    probit = uupl.calibrate(gaps, levels, SCORE_RANGE, kernel=s.task.kernel())
    assert row.levels == probit.u.tolist()
    assert {k: v for k, v in report.items() if k != "graded"} == json.loads(
        json.dumps(probit.report))
    model = s.model()
    assert model.likelihood == "graded"
    assert (model.graded_cuts, model.graded_width) == (want.cuts, want.width)
    assert model.graded_cuts != DEFAULT_CUTS
    # the stored model file holds them, and a restart (a new manager on the same
    # records, nothing in memory) rebuilds the same model
    snap = store.latest_snapshot(s.id, 10**6)
    assert snap is not None
    assert uupl.PreferenceModel.from_json(snap[1]).graded_cuts == want.cuts
    again = _manager(store, calibration="run").get(s.id)
    again._model, again._model_answers = None, -1
    assert again.model().to_json() == model.to_json()
    # the result says what the calibration produced
    assert s.state()["result"]["calibration"]["report"]["graded"]["cuts"] == list(want.cuts)


def test_skipped_or_failed_graded_calibration_uses_the_default_cuts(
        store: Store, person: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    s = _manager(store, calibration="skip").start("p1")
    _answer_all(s, person)
    assert store.session(s.id).calibration_report is None
    m = s.model()
    assert (m.graded_cuts, m.graded_width) == (DEFAULT_CUTS, 0.10)

    def broken(*args: Any) -> None:
        raise uupl.InvalidInputError("no cuts today")

    monkeypatch.setattr(uupl, "calibrate_graded", broken)
    f = _manager(store, calibration="run").start("p2")
    _answer_all(f, person)
    report = store.session(f.id).calibration_report
    assert report is not None
    assert report["graded"] == {"error": "no cuts today", "used": "the default cuts"}
    assert "counts" in report  # the probit calibration went ahead
    assert f.model().graded_cuts == DEFAULT_CUTS


def test_a_probit_session_fits_no_graded_cuts(store: Store, person: Any) -> None:
    s = _manager(store, calibration="run", likelihood=None).start("p1")
    _answer_all(s, person)
    report = store.session(s.id).calibration_report
    assert report is not None and "graded" not in report
    assert s.model().likelihood == "probit" and s.model().graded_cuts is None


STUDY = """
title = "graded conditions"
version = "1"
seed = 5
[task]
bounds = "10:26"
names = "temperature"
[session]
queries = 3
likelihood = "graded"
[[conditions]]
name = "UG"
levels = "designed"
[[conditions]]
name = "CG"
levels = "calibrated"
[[conditions]]
name = "CU"
likelihood = "probit"
[[conditions]]
name = "NU"
answers = "binary"
[design]
trials = 1
[calibration]
pairs = {pairs}
min = 1
"""


def _run_pilot(tmp_path: Path, participants: int, pairs: int) -> pilot.PilotResult:
    path = tmp_path / "study.toml"
    path.write_text(STUDY.replace("{pairs}", str(pairs)), encoding="utf-8")
    return pilot.run_pilot(path, participants, tmp_path / "out", report=participants == 2)


def test_conditions_use_calibrated_default_or_no_graded_cuts(tmp_path: Path) -> None:
    res = _run_pilot(tmp_path, 1, 12)
    store = SqliteStore(tmp_path / "out")
    try:
        sid = res.sessions[0]
        graded = store.session(sid).calibration_report["graded"]
        models = {t.condition: uupl.PreferenceModel.from_json(t.model_json or "")
                  for t in store.trials(sid)}
    finally:
        store.close()
    assert models["CG"].graded_cuts == tuple(graded["cuts"])
    assert models["CG"].graded_width == graded["width"]
    assert models["UG"].graded_cuts == DEFAULT_CUTS
    assert models["CU"].likelihood == "probit" and models["CU"].graded_cuts is None
    # a choice alone has no level to read as a gap size: the baseline stays the probit
    assert models["NU"].likelihood == "probit"
    assert res.calibrations[0]["graded"] == graded


def test_the_pilot_shows_different_cuts_for_a_confident_and_a_cautious_participant(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from uupl.cli import main

    path = tmp_path / "study.toml"
    path.write_text(STUDY.replace("{pairs}", "40"), encoding="utf-8")
    rc = main(["pilot", str(path), "--participants", "2", "--out", str(tmp_path / "out")])
    printed = capsys.readouterr()
    assert rc == 0, printed.err
    meta = json.loads((tmp_path / "out" / "pilot.json").read_text())
    people = {p["style"]: p for p in meta["participants"]}
    # the population's first two: one over- and one under-confident (docs/pilot.md)
    assert set(people) == {"over-confident", "under-confident"}
    over = people["over-confident"]["calibration"]["graded"]["cuts"]
    under = people["under-confident"]["calibration"]["graded"]["cuts"]
    # "very confident" (above c0) and "confident" (above c1) mean a larger gap to the
    # cautious participant; c2 only separates the two uncertain levels, which the
    # confident one hardly uses (their prior decides it), so it is not compared
    assert over[0] < under[0] and over[1] < under[1], (over, under)
    assert "calibrated graded cuts" in printed.out
    for p in meta["participants"]:
        c = p["calibration"]["graded"]["cuts"]
        assert f"{c[0]:.3f}" in printed.out
    # the report's participants table has them too
    with open(tmp_path / "out" / "report" / "participants.csv", encoding="utf-8") as fh:
        rows = {r["session"]: r for r in csv.DictReader(fh)}
    for p in meta["participants"]:
        g = p["calibration"]["graded"]
        r = rows[p["session"]]
        assert [float(r[f"graded_c{k}"]) for k in range(3)] == pytest.approx(g["cuts"])
        assert float(r["graded_width"]) == pytest.approx(g["width"])
