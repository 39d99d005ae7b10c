""""No preference" answers (``--allow-ties``) through the session, the store, the HTTP API
and the terminal, and the store's migration of a database written before ties existed."""

from __future__ import annotations

import sqlite3
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import uupl
from uupl.elicit import SessionConfig, SessionManager, SqliteStore, tasks
from uupl.elicit import store as store_module
from uupl.elicit.errors import InvalidAnswerError


def manager(data: Path, **config: Any) -> SessionManager:
    cfg = {"queries": 6, "calibration": "skip"} | config
    task = tasks.builtin("tabletop")
    return SessionManager(SqliteStore(data), task, SessionConfig(**cfg), seed=3)


def test_a_tie_is_stored_and_the_model_explains_it(data_dir: Path, person: Any) -> None:
    s = manager(data_dir, allow_ties=True).start("t1")
    st = s.state()
    assert st["allow_ties"] is True
    answers = []
    while st["phase"] == "learning":
        p = st["pending"]
        choice, level = ("tie", 3) if p["index"] % 2 == 0 else person.choose(
            s.task, p["a"]["x"], p["b"]["x"])
        answers.append((p["index"], choice, level))
        st = s.answer(p["index"], choice, level)
    assert st["phase"] == "done"
    stored = [(q.idx, q.choice, q.level) for q in SqliteStore(data_dir).queries(s.id)]
    assert stored == answers
    assert s.write_outputs()
    folder = SqliteStore(data_dir).session_dir(s.id)
    model = uupl.PreferenceModel.from_json((folder / "model.json").read_text())
    assert model.likelihood == "ordered_probit"
    assert model.ties.tolist() == [True, False, True, False, True, False]
    tied = [q.za for q in SqliteStore(data_dir).queries(s.id) if q.choice == "tie"]
    assert len(tied) == 3
    csv_rows = (folder / "answers.csv").read_text().splitlines()[1:]
    assert [r.split(",")[4] for r in csv_rows] == [c for _, c, _ in answers]
    # a process that starts again rebuilds the same model from the records
    again = manager(data_dir, allow_ties=True).get(s.id).model()
    assert again.ties.tolist() == model.ties.tolist()
    assert again.to_json() == model.to_json()


def test_a_tie_without_allow_ties_is_refused_and_changes_nothing(data_dir: Path,
                                                                rows: Any) -> None:
    s = manager(data_dir).start("t2")
    st = s.state()
    assert st["allow_ties"] is False
    before = rows()
    with pytest.raises(InvalidAnswerError, match="offers no 'tie'"):
        s.answer(st["pending"]["index"], "tie", 2)
    assert rows() == before
    with pytest.raises(InvalidAnswerError, match="'a' or 'b' or 'tie'"):
        manager(data_dir, allow_ties=True).start("t3").answer(0, "neither", 2)


def test_a_tie_over_http(serve: Any) -> None:
    client = serve(config=SessionConfig(queries=2, calibration="skip", allow_ties=True))
    status, st = client.post("/api/sessions", {"participant": "h1"})
    assert status == 200 and st["allow_ties"] is True
    k = st["pending"]["index"]
    token = st["token"]
    status, st = client.post(f"/api/sessions/{token}/answers",
                             {"query": k, "choice": "tie", "level": 4})
    assert status == 200 and st["answers"] == 1
    status, err = client.post(f"/api/sessions/{token}/answers",
                              {"query": st["pending"]["index"], "choice": "TIE", "level": 0})
    assert status == 400 and "level" in err["error"]["message"]


V1_COLUMNS = ("session_id, idx, seed, za_json, zb_json, item_a, item_b, shown_at, choice,"
              " level, answered_at, variance_drop")
V1_QUERIES = """CREATE TABLE queries (
    session_id TEXT NOT NULL REFERENCES sessions(id),
    idx INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    za_json TEXT NOT NULL,
    zb_json TEXT NOT NULL,
    item_a INTEGER,
    item_b INTEGER,
    shown_at TEXT NOT NULL,
    choice TEXT CHECK (choice IN ('a', 'b')),
    level INTEGER CHECK (level BETWEEN 1 AND 4),
    answered_at TEXT,
    variance_drop REAL,
    PRIMARY KEY (session_id, idx)
)"""


def test_a_version_1_database_is_migrated_without_losing_a_row(data_dir: Path,
                                                              person: Any) -> None:
    # a version-1 database: the old `queries` table, written by a session as before
    s = manager(data_dir, queries=4).start("m1")
    for _ in range(2):
        st = s.state()
        p = st["pending"]
        s.answer(p["index"], *person.choose(s.task, p["a"]["x"], p["b"]["x"]))
    db = data_dir / store_module.DB_NAME
    c = sqlite3.connect(db)
    c.executescript("ALTER TABLE queries RENAME TO q_now; " + V1_QUERIES +
                    f"; INSERT INTO queries SELECT {V1_COLUMNS} FROM q_now; DROP TABLE q_now;"
                    " PRAGMA user_version = 0;")
    before = c.execute("SELECT * FROM queries ORDER BY idx").fetchall()
    others = {t: c.execute(f"SELECT * FROM {t}").fetchall()
              for t in ("participants", "sessions", "calibration_pairs", "snapshots")}
    with pytest.raises(sqlite3.IntegrityError):  # the old CHECK refuses a tie
        c.execute("UPDATE queries SET choice = 'tie' WHERE idx = 0")
    c.close()
    assert len(before) == 3

    SqliteStore(data_dir)  # migrates
    c = sqlite3.connect(db)
    assert c.execute("PRAGMA user_version").fetchone()[0] == store_module.SCHEMA_VERSION
    assert c.execute(f"SELECT {V1_COLUMNS} FROM queries ORDER BY idx").fetchall() == before
    # the version-3 columns: every old query is one the model learned from
    assert c.execute("SELECT DISTINCT kind, check_of FROM queries").fetchall() == [
        ("model", None)]
    assert {t: c.execute(f"SELECT * FROM {t}").fetchall() for t in others} == others
    c.close()
    # the session goes on where it stopped, and ties are now storable
    st = manager(data_dir, queries=4).get(s.id).state()
    assert st["answers"] == 2 and st["pending"]["index"] == 2
    c = sqlite3.connect(db)
    c.execute("UPDATE queries SET choice = 'tie' WHERE idx = 0")
    c.rollback()
    c.close()
    SqliteStore(data_dir)  # a second open changes nothing
    c = sqlite3.connect(db)
    assert c.execute(f"SELECT {V1_COLUMNS} FROM queries ORDER BY idx").fetchall() == before
    c.close()


def test_a_database_from_a_newer_uupl_is_refused(data_dir: Path) -> None:
    SqliteStore(data_dir)
    c = sqlite3.connect(data_dir / store_module.DB_NAME)
    c.execute(f"PRAGMA user_version = {store_module.SCHEMA_VERSION + 1}")
    c.commit()
    c.close()
    with pytest.raises(store_module.SchemaError,
                       match=f"schema version {store_module.SCHEMA_VERSION + 1}, newer"):
        SqliteStore(data_dir)


def test_the_terminal_offers_no_preference_with_allow_ties(tmp_path: Path) -> None:
    data = tmp_path / "data"
    cmd = [sys.executable, "-m", "uupl", "elicit", "--task", "thermal", "--data", str(data),
           "--participant", "p1", "--calibration", "skip", "--queries", "2", "--allow-ties"]
    done = subprocess.run(cmd, input="t3\na1\n", capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "Done: 2 answers" in done.stdout, done.stdout
    assert "t (no preference)" in done.stdout
    c = sqlite3.connect(data / store_module.DB_NAME)
    assert c.execute("SELECT choice, level FROM queries ORDER BY idx").fetchall() == [
        ("tie", 3), ("a", 1)]
    c.close()
    plain = [a for a in cmd if a != "--allow-ties"]
    plain[plain.index("p1")] = "p2"
    out = subprocess.run(plain, input="t3\na1\na1\n", capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "! type a or b" in out.stdout, out.stdout
