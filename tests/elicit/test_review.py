"""Review of the studies-of-conditions work: an existing version-3 database opened by
this uupl, answers sent again after the session moved on, a stale session object
ending the study, and requests that must be refused with a 4xx, not a traceback."""

from __future__ import annotations

import json
import sqlite3
import subprocess
from pathlib import Path
from typing import Any

import pytest

from uupl.elicit.errors import WrongPhaseError
from uupl.elicit.robot import RobotSettings
from uupl.elicit.session import SessionConfig, SessionManager
from uupl.elicit.store import SCHEMA_VERSION, SqliteStore
from uupl.elicit.store.sqlite import DB_NAME
from uupl.elicit.study import load_study

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]

STUDY = """
title = "Review"
version = "1"
[task]
bounds = "0:1,0:1"
names = "speed,care"
[session]
queries = 2
[[conditions]]
name = "NU"
answers = "binary"
[[conditions]]
name = "CU"
[design]
trials = 1
order = "fixed"
[calibration]
mode = "skip"
[[questions]]
id = "rating"
text = "How well was it learnt?"
when = "after_trial"
[[questions]]
id = "comment"
text = "Anything else?"
kind = "text"
when = "end"
required = false
"""


def v3_schema() -> str:
    """The schema of version 3, as uupl wrote it before version 4."""
    text = subprocess.run(["git", "show", "3265e8c:python/uupl/elicit/store/base.py"],
                          cwd=REPO, capture_output=True, text=True, check=True).stdout
    start = text.index('SCHEMA = """') + len('SCHEMA = """')
    return text[start:text.index('"""', start)].format(blob="BLOB")


def test_a_version_3_database_is_migrated_with_every_row(tmp_path: Path) -> None:
    try:
        schema = v3_schema()
    except (subprocess.CalledProcessError, FileNotFoundError, ValueError):
        pytest.skip("the version-3 schema is not in this checkout's history")
    data = tmp_path / "data"
    data.mkdir()
    c = sqlite3.connect(data / DB_NAME, isolation_level=None)
    c.execute("PRAGMA foreign_keys=ON")
    c.executescript(schema)
    c.execute("INSERT INTO meta VALUES ('schema_version', '3'), ('admin_token', ?)",
              ("A" * 32,))
    c.execute("INSERT INTO participants VALUES ('p1', '2026-01-01T00:00:00+00:00')")
    task = {"name": "tabletop"}
    for sid, phase, token in (("p1-1", "done", "T" * 32), ("p1-2", "learning", "U" * 32)):
        c.execute("INSERT INTO sessions (id, participant_id, created_at, task_json,"
                  " config_json, seed, phase, calibration_mode, levels_json, token,"
                  " consented_at) VALUES (?, 'p1', '2026-01-01T00:00:00+00:00', ?, '{}',"
                  " -5, ?, 'skip', '[0.1, 0.2, 0.3, 0.4]', ?, '2026-01-01')",
                  (sid, json.dumps(task), phase, token))
        c.execute("INSERT INTO queries (session_id, idx, seed, za_json, zb_json, shown_at,"
                  " choice, level, kind) VALUES (?, 0, 1, '[0.1, 0.2]', '[0.3, 0.4]', 'x',"
                  " 'a', 2, 'model')", (sid,))
        c.execute("INSERT INTO snapshots VALUES (?, 1, '{}', 'x')", (sid,))
        c.execute("INSERT INTO calibration_pairs VALUES (?, 0, 1, 2, 3, 4, 1, 'x', 2, 'y')",
                  (sid,))
    c.execute("INSERT INTO files VALUES ('p1-1', 'model.json', x'00ff', 'x')")
    c.execute("PRAGMA user_version = 3")
    c.close()

    store = SqliteStore(data)
    assert store.admin_token() == "A" * 32
    assert [(s.id, s.phase, s.token, s.steps, s.answers) for s in store.sessions()] == [
        ("p1-1", "done", "T" * 32, 1, 1), ("p1-2", "learning", "U" * 32, 1, 1)]
    assert store.session_by_token("U" * 32) == "p1-2"
    row = store.session("p1-2")
    assert row.seed == -5 and row.plan is None and row.step == 0 and not row.excluded
    assert row.levels == [0.1, 0.2, 0.3, 0.4] and row.consented_at == "2026-01-01"
    assert [(q.idx, q.trial, q.choice, q.replays) for q in store.queries("p1-2")] == [
        (0, 0, "a", 0)]
    assert store.latest_snapshot("p1-2", 5) == (1, "{}")
    assert store.file("p1-1", "model.json") == b"\x00\xff"
    assert len(store.calibration_pairs("p1-1")) == 1
    with sqlite3.connect(data / DB_NAME) as c:
        assert c.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
        assert c.execute("PRAGMA foreign_key_check").fetchall() == []
        assert c.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        names = {r[0] for r in c.execute("SELECT name FROM sqlite_master")}
        assert {"sessions_token", "sessions_participant", "trials", "responses"} <= names
        assert not any(n.endswith("_new") for n in names)
    # the new phases are allowed, references are enforced again, tokens stay unique
    store.decline("p1-2")
    assert store.session("p1-2").phase == "learning"  # consented: no decline
    with store.transaction() as c, pytest.raises(sqlite3.IntegrityError):
        c.execute("INSERT INTO queries (session_id, idx, seed, za_json, zb_json, shown_at)"
                  " VALUES ('nobody-1', 0, 0, '[]', '[]', 'x')")
    with store.transaction() as c, pytest.raises(sqlite3.IntegrityError):
        c.execute("UPDATE sessions SET token = ? WHERE id = 'p1-1'", ("U" * 32,))
    SqliteStore(data)  # opened again: nothing left to do


def _run_to_trial_end(s: Any) -> dict[str, Any]:
    """Answers until the session leaves its first trial; returns the last answer sent."""
    st = s.state()
    assert st["phase"] == "learning", st
    last: dict[str, Any] = {}
    trial = st["trial"]["number"]
    while st["phase"] == "learning" and st["trial"]["number"] == trial:
        p = st["pending"]
        last = {"index": p["index"], "choice": "a",
                "level": 2 if st["confidence"] else None}
        st = s.answer(last["index"], last["choice"], last["level"])
    return last


def test_the_last_answer_of_a_trial_sent_again_is_accepted(tmp_path: Path) -> None:
    """A trial's last answer sent again (its reply lost) once the session is on the next
    page is the same answer: accepted, as every other answer sent again is, whether the
    trial took a level (the next trial asks for none) or not (the page after it is no
    trial: its answers were read as needing a level)."""
    (tmp_path / "study.toml").write_text(STUDY, encoding="utf-8")
    study = load_study(tmp_path / "study.toml")
    store = SqliteStore(tmp_path / "data")
    m = SessionManager.for_study(store, study)
    s = m.start("p1")
    assert s.binary()  # the fixed order starts with the binary condition
    last = _run_to_trial_end(s)
    assert s.state()["pending"]["kind"] == "questions"
    before = store.dump()
    assert s.submit_answer(last["index"], last["choice"], last["level"]) is False
    assert store.dump() == before
    # the levels trial, then the page after it; also with no page between the trials
    s.answer_questions(s.state()["pending"]["step"], {"rating": 5})
    last = _run_to_trial_end(s)
    assert last["level"] == 2
    assert s.submit_answer(last["index"], last["choice"], last["level"]) is False

    text = STUDY.replace('when = "after_trial"', 'when = "end"').replace(
        'name = "NU"\nanswers = "binary"\n[[conditions]]\nname = "CU"',
        'name = "CU"\n[[conditions]]\nname = "NU"\nanswers = "binary"')
    (tmp_path / "b.toml").write_text(text, encoding="utf-8")
    s = SessionManager.for_study(SqliteStore(tmp_path / "data-b"),
                                 load_study(tmp_path / "b.toml")).start("p1")
    last = _run_to_trial_end(s)
    assert last["level"] == 2 and s.binary(s.store.session(s.id))  # now on the binary one
    assert s.submit_answer(last["index"], last["choice"], last["level"]) is False


def test_the_last_page_ends_the_study_with_the_stored_calibration(tmp_path: Path) -> None:
    """Two workers (two managers over one database, as two processes): the one that
    serves the last questions page had read the session before calibration was settled
    elsewhere; the session's final result must still carry the stored levels and
    calibration, not that worker's stale copy."""
    text = STUDY.replace('mode = "skip"', 'mode = "run"\npairs = 2\nmin = 1').replace(
        'answers = "binary"', "")
    (tmp_path / "study.toml").write_text(text, encoding="utf-8")
    study = load_study(tmp_path / "study.toml")
    one = SessionManager.for_study(SqliteStore(tmp_path / "data"), study)
    two = SessionManager.for_study(SqliteStore(tmp_path / "data"), study)
    s1 = one.start("p1", recover=False)
    s2 = two.get(s1.id, recover=False)  # read before anything was prepared
    st = s1.prepare()
    while st["phase"] != "questions" or st["pending"]["questions"][0]["id"] != "comment":
        p = st["pending"]
        if p["kind"] == "calibration":
            st = s1.answer_calibration(p["index"], 2)
        elif p["kind"] == "questions":
            st = s1.answer_questions(p["step"], {"rating": 5})
        else:
            st = s1.answer(p["index"], "a", 2)
    s2.submit_questions(st["pending"]["step"], {"comment": "fine"})
    row = s1.store.session(s1.id)
    assert row.phase == "done" and row.levels is not None
    assert row.result["levels"] == row.levels
    assert row.result["calibration"]["mode"] == "run"


def test_a_robot_naming_an_impossible_query_gets_a_4xx(serve: Any) -> None:
    """A query number too large for the database is no query: 404, not a 500."""
    client = serve(config=SessionConfig(queries=3, calibration="skip"),
                   robot=RobotSettings())
    token = client.app.state.elicit.store.robot_token()
    st = client.ready("/api/sessions", client.post("/api/sessions", {"participant": "r1"})[1])
    headers = {"Authorization": f"Bearer {token}"}
    for query in ("99999999999999999999", "-1"):
        status, body = client.post(f"/api/robot/sessions/r1-1/queries/{query}/performed",
                                   {"option": "a"}, headers=headers)
        assert 400 <= status < 500, (query, status, body)
    status, _ = client.post(f"/api/robot/sessions/r1-1/queries/{st['pending']['index']}"
                            "/performed", {"option": "a"}, headers=headers)
    assert status == 200


def test_a_study_without_consent_text_has_nothing_to_decline(tmp_path: Path) -> None:
    """Without a consent text no one agrees, so "only before they agreed" held for the
    whole session: a participant could end it mid-trial as "declined" with a query
    pending, and that query then still took an answer (the answer checks no phase)."""
    (tmp_path / "study.toml").write_text(STUDY, encoding="utf-8")
    store = SqliteStore(tmp_path / "data")
    s = SessionManager.for_study(store, load_study(tmp_path / "study.toml")).start("p1")
    st = s.state()
    assert st["phase"] == "learning" and st["pending"]["kind"] == "query"
    before = store.dump()
    with pytest.raises(WrongPhaseError, match="no consent"):
        s.decline()
    assert store.dump() == before


@pytest.mark.parametrize("calibration", ["skip", "run"])
def test_a_declined_consent_is_final(serve: Any, rows: Any, calibration: str) -> None:
    """Regression: consent after a decline was recorded (the first consent "won"), and
    the declined session then took answers to its pending query or calibration pair:
    data of a person who said no. Now the consent after a decline is a 409, and so is
    every answer; nothing is stored."""
    from uupl.elicit import tasks

    client = serve(tasks.builtin("tabletop"),
                   SessionConfig(queries=2, calibration=calibration, calibration_pairs=3),
                   consent="Do you agree?")
    status, st = client.post("/api/sessions", {"participant": "d1"})
    assert status == 200 and st["pending"]["kind"] in ("query", "calibration"), st
    token, pending = st["token"], st["pending"]["index"]
    assert client.post(f"/api/sessions/{token}/decline", {})[1]["phase"] == "declined"
    before = rows()
    status, body = client.post(f"/api/sessions/{token}/consent", {})
    assert status == 409 and body["error"]["code"] == "wrong_phase", body
    for path, answer in (("answers", {"query": pending, "choice": "a", "level": 1}),
                         ("calibration/answers", {"index": pending, "level": 1}),
                         ("calibration/finish", {})):
        status, body = client.post(f"/api/sessions/{token}/{path}", answer)
        assert status == 409 and body["error"]["code"] == "wrong_phase", (path, body)
    assert rows() == before
    st = client.get(f"/api/sessions/{token}")[1]
    assert st["phase"] == "declined" and not st["consented"]


def test_the_map_after_a_trial_shows_that_trial(tmp_path: Path) -> None:
    """On the page after trial 2 (and at the end), the learned-function view (``/map``)
    is trial 2's model, not trial 1's rebuilt with the session's own levels."""
    text = STUDY.replace('name = "CU"', 'name = "CU"\nqueries = 3')
    (tmp_path / "study.toml").write_text(text, encoding="utf-8")
    store = SqliteStore(tmp_path / "data")
    s = SessionManager.for_study(store, load_study(tmp_path / "study.toml")).start("p1")
    _run_to_trial_end(s)
    s.answer_questions(s.state()["pending"]["step"], {"rating": 5})
    _run_to_trial_end(s)
    assert s.state()["pending"]["kind"] == "questions"
    trials = store.trials(s.id)
    assert [t.condition for t in trials] == ["NU", "CU"]
    from uupl import PreferenceModel
    want = s.task.learned_view(PreferenceModel.from_json(trials[1].model_json or ""), 3)
    got = s.learned_map()
    assert got["answers"] == 3 and got["mean"] == want["mean"]


def test_two_hosts_preparing_at_every_trial_boundary(tmp_path: Path) -> None:
    """Two processes' sessions (two stores over one folder) prepare the same session at
    once after every answer: each trial gets exactly its queries, each once, every step
    is visited in order and every trial is finished once."""
    import threading

    text = STUDY.replace('when = "after_trial"', 'when = "end"')  # trial, trial, page
    (tmp_path / "study.toml").write_text(text, encoding="utf-8")
    study = load_study(tmp_path / "study.toml")
    one = SessionManager.for_study(SqliteStore(tmp_path / "data"), study)
    two = SessionManager.for_study(SqliteStore(tmp_path / "data"), study)
    s1 = one.start("p1", recover=False)
    s2 = two.get(s1.id, recover=False)

    def both() -> dict[str, Any]:
        errors: list[BaseException] = []

        def run(s: Any) -> None:
            try:
                s.prepare()
            except BaseException as e:  # noqa: BLE001
                errors.append(e)
        threads = [threading.Thread(target=run, args=(s,)) for s in (s1, s2, s1, s2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors
        st = s1.state()
        assert st["warning"] is None and s2.state()["warning"] is None
        return st

    st = both()
    while st["phase"] != "done":
        p = st["pending"]
        if p["kind"] == "questions":
            s2.submit_questions(p["step"], {"rating": 5, "comment": None})
        else:
            (s1 if p["index"] % 2 else s2).submit_answer(
                p["index"], "a", 2 if st["confidence"] else None)
        st = both()
    store = s1.store
    qs = store.queries(s1.id)
    assert [q.idx for q in qs] == list(range(len(qs)))
    assert [q.trial for q in qs] == [0, 0, 1, 1]
    assert [t.trial for t in store.trials(s1.id)] == [0, 1]
    assert all(t.finished_at for t in store.trials(s1.id))
    assert [t["trial"] for t in store.session(s1.id).result["trials"]] == [0, 1]
