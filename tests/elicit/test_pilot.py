"""``uupl pilot``: a whole study through the session code with simulated participants
(``uupl.elicit.pilot``), on the shipped studies in quick mode and on study files and
utilities of other shapes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uupl.cli import main
from uupl.elicit import pilot
from uupl.elicit.plan import block_orders
from uupl.elicit.store import SqliteStore
from uupl.elicit.study import StudyFileError, load_study

ROOT = Path(__file__).resolve().parents[2]
STUDIES = ROOT / "studies"
SHIPPED = ("us1-thermal.toml", "us2-tabletop.toml", "us3-adaptive.toml")


def _check_database(study_path: Path, out: Path, n: int) -> list[str]:
    """Every pilot session done, in the planned order, with every rating stored;
    returns the session ids."""
    study = pilot.quick_study(load_study(study_path))
    design = study.design
    assert design is not None
    store = SqliteStore(out)
    try:
        sessions = store.sessions()
        assert len(sessions) == n
        assert all(s.pilot and s.phase == "done" for s in sessions)
        firsts = []
        for s in sessions:
            rec = store.session(s.id)
            assert rec.plan is not None and rec.ordinal is not None
            assert rec.study_version == f"{load_study(study_path).version}+quick"
            want = [design.conditions[k].name
                    for order in block_orders(design, rec.ordinal, study.seed) for k in order]
            planned = [st["condition"] for st in rec.plan if st["kind"] == "trial"]
            assert planned == want
            trials = sorted(store.trials(s.id), key=lambda t: t.trial)
            assert [t.condition for t in trials] == want
            assert all(t.finished_at is not None and t.model_json for t in trials)
            firsts.append(want[0])
            answered = {(r.step, r.question) for r in store.responses(s.id)}
            pages = [(k, st) for k, st in enumerate(rec.plan) if st["kind"] == "questions"]
            assert any(st["when"] == "after_trial" for _, st in pages)
            for k, st in pages:
                for q in st["questions"]:
                    assert (k, q["id"]) in answered
            ratings = [r.value for r in store.responses(s.id)]
            assert all(isinstance(v, int) and 1 <= v <= 10 for v in ratings)
            # every answer of a binary trial carries no level, of a levels trial one
            binary = {st["trial"] for st in rec.plan
                      if st["kind"] == "trial" and st["answers"] == "binary"}
            for q in store.queries(s.id):
                assert q.choice in ("a", "b")
                assert (q.level is None) == (q.trial in binary)
        if n >= 2:
            assert firsts[0] != firsts[1]  # counterbalanced: the first conditions differ
        return [s.id for s in sessions]
    finally:
        store.close()


def _check_truth(out: Path, sessions: list[str], trials_each: int) -> list[dict[str, Any]]:
    rows = json.loads((out / "truth.json").read_text())
    assert len(rows) == len(sessions) * trials_each
    assert {r["session"] for r in rows} == set(sessions)
    for r in rows:
        assert -1.0 <= r["accuracy"] <= 1.0
        assert r["simulated"] is True
    meta = json.loads((out / "pilot.json").read_text())
    assert meta["simulated"] is True and len(meta["participants"]) == len(sessions)
    return list(rows)


@pytest.mark.parametrize("name", SHIPPED)
def test_quick_pilot_of_each_shipped_study(name: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = STUDIES / name
    out = tmp_path / "out"
    # the report (its learned figures are the slow part) once, on the first study
    extra = [] if name == SHIPPED[0] else ["--no-report"]
    rc = main(["pilot", str(path), "--participants", "5", "--out", str(out), "--quick",
               *extra])
    printed = capsys.readouterr()
    assert rc == 0, printed.err
    assert "simulated" in printed.out
    sessions = _check_database(path, out, pilot.QUICK_PARTICIPANTS)
    design = load_study(path).design
    assert design is not None
    _check_truth(out, sessions, len(design.conditions) * design.trials)
    if not extra:
        assert pilot.SIMULATED_NOTE in (out / "report" / "report.html").read_text()
        assert (out / "report" / "trials.csv").read_text().count("pilot001") >= 1


def test_quick_caps_answers_and_calibration(tmp_path: Path) -> None:
    r = pilot.run_pilot(STUDIES / "us3-adaptive.toml", 1, tmp_path, quick=True,
                        report=False)
    store = SqliteStore(tmp_path)
    try:
        pairs = store.calibration_pairs(r.sessions[0])
        assert len(pairs) == pilot.QUICK_CALIBRATION
        for row in r.truth:
            cap = 2 * pilot.QUICK_QUERIES if "adaptive" in row["condition"] \
                else pilot.QUICK_QUERIES
            assert pilot.QUICK_QUERIES <= row["answers"] <= cap
    finally:
        store.close()


def test_same_seed_same_answers(tmp_path: Path) -> None:
    def answers(out: Path, seed: int, workers: int = 1) -> tuple[Any, ...]:
        r = pilot.run_pilot(STUDIES / "us1-thermal.toml", 2, out, seed=seed, quick=True,
                            report=False, outputs=False, workers=workers)
        store = SqliteStore(out)
        try:
            return tuple(
                ([(q.idx, q.za, q.zb, q.choice, q.level, q.trial)
                  for q in store.queries(sid)],
                 [(p.score_a, p.score_b, p.level) for p in store.calibration_pairs(sid)],
                 [(x.step, x.question, x.value) for x in store.responses(sid)],
                 store.session(sid).levels)
                for sid in r.sessions), tuple(row["accuracy"] for row in r.truth)
        finally:
            store.close()

    first = answers(tmp_path / "a", 3)
    assert first == answers(tmp_path / "b", 3)
    assert first == answers(tmp_path / "d", 3, workers=2)  # threads change nothing
    assert first != answers(tmp_path / "c", 4)


def test_population_mixes_over_and_under_confident() -> None:
    people = pilot.population(8, seed=0)
    assert {people[0].style, people[1].style} == {"over-confident", "under-confident"}
    assert len({p.cuts for p in people}) == 8
    for p in people:
        c1, c2, c3 = p.cuts
        assert 1.0 >= c1 >= c2 >= c3 > 0
        assert pilot.NOISE_RANGE[0] <= p.noise <= pilot.NOISE_RANGE[1]
    assert pilot.population(3, seed=5) == pilot.population(3, seed=5)
    assert pilot.population(3, seed=5) != pilot.population(3, seed=6)


def _study(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "study.toml"
    p.write_text(body)
    return p


BOX = """
title = "A box"
[task]
bounds = "0:10,0:1"
names = "a,b"
[session]
queries = 6
[[conditions]]
name = "NU"
answers = "binary"
[[conditions]]
name = "CU"
[calibration]
pairs = 5
"""


def test_custom_utility_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # a utility file may import from its own folder and define dataclasses
    (tmp_path / "helper_for_pilot.py").write_text("CENTRE = 7.0\n")
    util = tmp_path / "mine.py"
    util.write_text(
        "from dataclasses import dataclass\n"
        "from helper_for_pilot import CENTRE\n"
        "@dataclass\n"
        "class Bowl:\n"
        "    centre: float\n"
        "def bowl(X, participant):\n"
        "    assert participant.id.startswith('pilot')\n"
        "    return -((X[:, 0] - Bowl(CENTRE).centre) ** 2) - 10 * (X[:, 1] - 0.2) ** 2\n")
    study = _study(tmp_path, BOX)
    out = tmp_path / "out"
    rc = main(["pilot", str(study), "--participants", "2", "--out", str(out),
               "--utility", f"{util}:bowl", "--no-report"])
    assert rc == 0, capsys.readouterr().err
    rows = json.loads((out / "truth.json").read_text())
    assert len(rows) == 4
    # a bowl is easy: 6 answers learn it well
    assert np.mean([r["accuracy"] for r in rows]) > 0.5
    # a function object works too, and gets the participant
    got: list[pilot.SimulatedParticipant] = []

    def tilt(X: np.ndarray, participant: pilot.SimulatedParticipant) -> np.ndarray:
        got.append(participant)
        return X[:, 0] + X[:, 1] * participant.index

    r = pilot.run_pilot(study, 2, tmp_path / "fn", utility=tilt, report=False)
    assert {p.id for p in got} == {"pilot001", "pilot002"}
    assert len(r.truth) == 4


@pytest.mark.parametrize("body, spec, message", [
    (None, "missing.py:f", "does not exist"),
    ("def g(X, p):\n    return X[:, 0]\n", "{file}:f", "has no function 'f' (functions in it: g)"),
    ("f = 3\n", "{file}:f", "is not a function"),
    ("def f(X, p):\n    return X\n", "{file}:f", "returned shape"),
    ("import numpy as np\ndef f(X, p):\n    return np.full(len(X), np.nan)\n", "{file}:f",
     "not finite"),
    ("def f(X, p):\n    return 0 * X[:, 0]\n", "{file}:f", "is constant"),
    ("def f(X, p):\n    raise KeyError('x')\n", "{file}:f", "raised KeyError"),
    ("raise RuntimeError('boom')\n", "{file}:f", "failed to run (RuntimeError: boom)"),
    ("def f(X, p):\n    return X[:, 0]\n", "{file}", "FILE.py:NAME"),
])
def test_utility_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                     body: str | None, spec: str, message: str) -> None:
    file = tmp_path / "u.py"
    if body is not None:
        file.write_text(body)
    study = _study(tmp_path, BOX)
    rc = main(["pilot", str(study), "--participants", "1", "--out", str(tmp_path / "o"),
               "--utility", spec.format(file=file), "--no-report"])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert message in err
    assert err.startswith("uupl: error:") and "\n" not in err
    # nothing was started
    assert not (tmp_path / "o" / "truth.json").exists()


@pytest.mark.parametrize("body, message", [
    (None, "cannot read the study file"),
    ("[task]\nbounds = '0:1'\n[sesion]\n", "unknown key 'sesion'"),
    ("[task]\nbuiltin = 'nope'\n", "task.builtin"),
])
def test_study_file_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                        body: str | None, message: str) -> None:
    path = tmp_path / "study.toml"
    if body is not None:
        path.write_text(body)
    rc = main(["pilot", str(path), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and message in err and "\n" not in err
    with pytest.raises(StudyFileError):
        pilot.run_pilot(path, 1, tmp_path / "o")


def test_refuses_a_folder_with_sessions(tmp_path: Path) -> None:
    study = _study(tmp_path, BOX)
    pilot.run_pilot(study, 1, tmp_path / "o", report=False, outputs=False)
    with pytest.raises(pilot.PilotError, match="already holds a study database"):
        pilot.run_pilot(study, 1, tmp_path / "o", report=False)


def test_every_question_kind_consent_and_items(tmp_path: Path) -> None:
    rows = ["name,price,speed"] + [f"item{k},{10 + 3 * k % 17},{(7 * k) % 11}"
                                    for k in range(12)]
    (tmp_path / "items.csv").write_text("\n".join(rows) + "\n")
    study = _study(tmp_path, """
title = "Items"
[task]
items = "items.csv"
[session]
queries = 4
repeat_checks = [2]
allow_ties = true
[text]
consent = "Do you agree?"
[[conditions]]
name = "UU"
levels = "designed"
[[conditions]]
name = "CU"
[design]
trials = 2
order = "random"
[calibration]
pairs = 4
[[questions]]
id = "age"
text = "Age"
kind = "number"
when = "start"
integer = true
min = 18
max = 99
[[questions]]
id = "hand"
text = "Hand"
kind = "choice"
options = ["left", "right"]
when = "start"
[[questions]]
id = "rating"
text = "How good?"
when = "after_trial"
show = "learned"
[[questions]]
id = "agree"
text = "It learnt me"
kind = "likert"
when = "after_condition"
[[questions]]
id = "note"
text = "Anything else?"
kind = "text"
when = "end"
required = false
[[questions]]
id = "must"
text = "Say something"
kind = "text"
when = "end"
""")
    r = pilot.run_pilot(study, 2, tmp_path / "o", report=False)
    store = SqliteStore(tmp_path / "o")
    try:
        for sid in r.sessions:
            rec = store.session(sid)
            assert rec.phase == "done" and rec.consented
            got = {x.question: x.value for x in store.responses(sid)}
            assert got["age"] == 58 and got["hand"] == "left"
            assert got["agree"] in ("Strongly disagree", "Disagree",
                                    "Neither agree nor disagree", "Agree", "Strongly agree")
            assert got["note"] is None and got["must"] == "(simulated)"
            assert any(q.kind == "repeat" for q in store.queries(sid))
    finally:
        store.close()
    assert len(r.truth) == 2 * 4 and all(-1 <= x["accuracy"] <= 1 for x in r.truth)


def test_a_study_of_one_model(tmp_path: Path) -> None:
    study = _study(tmp_path, """
[task]
builtin = "thermal"
[session]
queries = 5
calibration = "skip"
""")
    r = pilot.run_pilot(study, 2, tmp_path / "o", report=False)
    assert [row["trial"] for row in r.truth] == [0, 0]
    assert all(row["accuracy"] > 0 for row in r.truth)
    assert all(p["calibration"] == 0 and p["query"] == 5 for p in r.pages)


def test_default_utilities_vary_per_participant() -> None:
    from uupl.elicit import tasks

    people = pilot.population(2)
    for task in (tasks.builtin("tabletop"), tasks.from_bounds("0:1,5:9,0:3")):
        u = pilot.TaskUtility(task)
        _, raw = pilot.evaluation_points(task)
        a, b = u(raw, people[0]), u(raw, people[1])
        assert a.shape == b.shape == (len(raw),)
        assert np.all(np.isfinite(a)) and not np.allclose(a, b)
        np.testing.assert_array_equal(a, u(raw, people[0]))
