"""The session records: one embedded SQLite database (WAL mode) per data folder.

Tables: ``participants``, ``sessions`` (task, configuration, seed, phase, levels),
``calibration_pairs`` (each pair shown in the calibration wizard, its scores and the
chosen level), ``queries`` (each query shown, in model coordinates, and its answer with
timestamps: ``choice`` is ``'a'``, ``'b'`` or ``'tie'`` for "no preference"),
``snapshots`` (the model's versioned JSON after every answer).

The schema's version is SQLite's ``user_version``: 1 had ``choice IN ('a', 'b')``; 2 allows
``'tie'``. A version-1 database is migrated in place, in one transaction, the first time a
:class:`Store` opens it (every row is copied; nothing else changes). A database written by
a newer uupl is refused with an error that names both versions.

A row for a pair or query is written *before* it is shown, and an answer is committed
before it is acknowledged, so a killed process resumes with the same pending query and
loses no answer. Every write runs in its own ``BEGIN IMMEDIATE`` transaction with
``synchronous=FULL``; every connection waits up to 30 s for a busy database, so several
threads or processes may share one folder.
"""

from __future__ import annotations

import json
import re
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from uupl.elicit.errors import BadRequestError, UnknownSessionError

#: File name of the database inside the data folder.
DB_NAME = "uupl.sqlite3"
#: What a participant id may be made of.
PARTICIPANT_RE = re.compile(r"^[A-Za-z0-9_-]{1,40}$")
#: What a session id may be made of: ``<participant>-<n>``; never ``.``, ``/`` or ``..``.
SESSION_RE = re.compile(r"^[A-Za-z0-9_-]{1,40}-[0-9]{1,6}$")
#: The schema version this uupl writes (SQLite ``user_version``).
SCHEMA_VERSION = 2

SCHEMA = """
CREATE TABLE IF NOT EXISTS participants (
    id TEXT PRIMARY KEY,
    created_at TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS sessions (
    id TEXT PRIMARY KEY,
    participant_id TEXT NOT NULL REFERENCES participants(id),
    created_at TEXT NOT NULL,
    task_json TEXT NOT NULL,
    config_json TEXT NOT NULL,
    seed INTEGER NOT NULL,
    phase TEXT NOT NULL CHECK (phase IN
        ('calibration-choice', 'calibration', 'learning', 'done')),
    calibration_mode TEXT,
    calibration_source TEXT,
    levels_json TEXT,
    calibration_report_json TEXT,
    finished_at TEXT,
    result_json TEXT
);
CREATE INDEX IF NOT EXISTS sessions_participant ON sessions(participant_id);
CREATE TABLE IF NOT EXISTS calibration_pairs (
    session_id TEXT NOT NULL REFERENCES sessions(id),
    idx INTEGER NOT NULL,
    xa REAL NOT NULL,
    xb REAL NOT NULL,
    score_a REAL NOT NULL,
    score_b REAL NOT NULL,
    gap REAL NOT NULL,
    shown_at TEXT NOT NULL,
    level INTEGER CHECK (level BETWEEN 1 AND 4),
    answered_at TEXT,
    PRIMARY KEY (session_id, idx)
);
CREATE TABLE IF NOT EXISTS queries (
    session_id TEXT NOT NULL REFERENCES sessions(id),
    idx INTEGER NOT NULL,
    seed INTEGER NOT NULL,
    za_json TEXT NOT NULL,
    zb_json TEXT NOT NULL,
    item_a INTEGER,
    item_b INTEGER,
    shown_at TEXT NOT NULL,
    choice TEXT CHECK (choice IN ('a', 'b', 'tie')),
    level INTEGER CHECK (level BETWEEN 1 AND 4),
    answered_at TEXT,
    variance_drop REAL,
    PRIMARY KEY (session_id, idx)
);
CREATE TABLE IF NOT EXISTS snapshots (
    session_id TEXT NOT NULL REFERENCES sessions(id),
    n_answers INTEGER NOT NULL,
    model_json TEXT NOT NULL,
    created_at TEXT NOT NULL,
    PRIMARY KEY (session_id, n_answers)
);
"""


def now() -> str:
    """The current UTC time as ISO 8601 with milliseconds."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def check_session_id(session_id: object) -> str:
    """``session_id`` if it is a well-formed session id, else :class:`UnknownSessionError`.

    Ids are ``<participant>-<n>`` of letters, digits, ``_`` and ``-`` only, so none can
    name a path outside the data folder.
    """
    if not isinstance(session_id, str) or not SESSION_RE.fullmatch(session_id):
        raise UnknownSessionError(f"no session {str(session_id)[:80]!r} (not a session id)")
    return session_id


def check_participant_id(participant: object) -> str:
    """``participant`` if it is 1-40 letters, digits, ``_`` or ``-``, else an error."""
    if not isinstance(participant, str) or not PARTICIPANT_RE.fullmatch(participant):
        raise BadRequestError(
            "participant id must be 1-40 letters, digits, '_' or '-', got "
            f"{str(participant)[:80]!r}")
    return participant


class Store:
    """The database of one data folder (created on first use)."""

    def __init__(self, data_dir: str | Path) -> None:
        self.data_dir = Path(data_dir).resolve()
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.data_dir / DB_NAME
        with self.connect() as c:
            mode = c.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise RuntimeError(f"{self.path}: SQLite refused WAL mode ({mode})")
        self._migrate()

    def _migrate(self) -> None:
        """Creates the tables of a new database, or brings an older one to
        :data:`SCHEMA_VERSION` (see the module's docstring), in one transaction."""
        with self.transaction() as c:
            version = int(c.execute("PRAGMA user_version").fetchone()[0])
            if version > SCHEMA_VERSION:
                raise RuntimeError(
                    f"{self.path}: the database has schema version {version}, newer than "
                    f"this uupl's {SCHEMA_VERSION}; upgrade uupl to open it")
            old = c.execute("SELECT sql FROM sqlite_master WHERE type = 'table' AND "
                            "name = 'queries'").fetchone()
            if old is not None and "'tie'" not in str(old[0]):
                # version 1: rebuild `queries` with the wider CHECK, copying every row
                c.execute("ALTER TABLE queries RENAME TO queries_v1")
                for statement in SCHEMA.split(";"):
                    if "CREATE TABLE IF NOT EXISTS queries" in statement:
                        c.execute(statement)
                c.execute("INSERT INTO queries SELECT * FROM queries_v1")
                c.execute("DROP TABLE queries_v1")
            for statement in SCHEMA.split(";"):
                if statement.strip():
                    c.execute(statement)
            c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    @contextmanager
    def connect(self) -> Iterator[sqlite3.Connection]:
        """A connection in autocommit mode (transactions are explicit), closed after use."""
        c = sqlite3.connect(self.path, timeout=30.0, isolation_level=None)
        c.row_factory = sqlite3.Row
        try:
            c.execute("PRAGMA foreign_keys=ON")
            c.execute("PRAGMA synchronous=FULL")
            yield c
        finally:
            c.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """A write transaction (``BEGIN IMMEDIATE``), committed on success."""
        with self.connect() as c:
            c.execute("BEGIN IMMEDIATE")
            try:
                yield c
            except BaseException:
                c.execute("ROLLBACK")
                raise
            c.execute("COMMIT")

    def session_dir(self, session_id: str) -> Path:
        """The folder of a session's output files, always inside ``<data>/sessions``."""
        root = (self.data_dir / "sessions").resolve()
        path = (root / check_session_id(session_id)).resolve()
        if path.parent != root:
            raise UnknownSessionError(f"no session {session_id!r}")
        return path

    # ------------------------------------------------------------------ sessions
    def create_session(self, participant: str, task_spec: dict[str, Any],
                       config: dict[str, Any], seed: int, phase: str,
                       calibration_mode: str | None, resume: bool = False) -> str:
        """Inserts a participant (if new) and a session; returns the session id. With
        ``resume``, returns the participant's unfinished session on the same task instead
        if there is one, looked up in the same transaction: two processes starting the
        same participant at once get one session."""
        check_participant_id(participant)
        with self.transaction() as c:
            if resume and (sid := _unfinished(c, participant, task_spec)) is not None:
                return sid
            c.execute("INSERT OR IGNORE INTO participants (id, created_at) VALUES (?, ?)",
                      (participant, now()))
            n = c.execute("SELECT COUNT(*) FROM sessions WHERE participant_id = ?",
                          (participant,)).fetchone()[0]
            sid = f"{participant}-{n + 1}"
            c.execute(
                "INSERT INTO sessions (id, participant_id, created_at, task_json, config_json,"
                " seed, phase, calibration_mode) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (sid, participant, now(), json.dumps(task_spec), json.dumps(config), seed,
                 phase, calibration_mode))
        return sid

    def session(self, session_id: object) -> sqlite3.Row:
        """The session's row, or :class:`UnknownSessionError`."""
        sid = check_session_id(session_id)
        with self.connect() as c:
            row = c.execute("SELECT * FROM sessions WHERE id = ?", (sid,)).fetchone()
        if row is None:
            raise UnknownSessionError(f"no session {sid!r}")
        return row  # type: ignore[no-any-return]

    def sessions(self, participant: str | None = None) -> list[dict[str, Any]]:
        """Every session (oldest first) with its answer counts."""
        sql = (
            "SELECT s.id, s.participant_id, s.created_at, s.phase, s.finished_at,"
            " s.calibration_mode, s.task_json,"
            " (SELECT COUNT(*) FROM queries q WHERE q.session_id = s.id"
            "  AND q.choice IS NOT NULL) AS answers,"
            " (SELECT COUNT(*) FROM calibration_pairs p WHERE p.session_id = s.id"
            "  AND p.level IS NOT NULL) AS calibration_answers"
            " FROM sessions s")
        args: tuple[Any, ...] = ()
        if participant is not None:
            sql += " WHERE s.participant_id = ?"
            args = (participant,)
        with self.connect() as c:
            rows = c.execute(sql + " ORDER BY s.created_at, s.id", args).fetchall()
        out = []
        for r in rows:
            d = dict(r)
            d["task"] = json.loads(d.pop("task_json"))["name"]
            out.append(d)
        return out

    def open_session(self, participant: str, task_spec: dict[str, Any]) -> str | None:
        """The participant's newest unfinished session on the same task, if any."""
        check_participant_id(participant)
        with self.connect() as c:
            return _unfinished(c, participant, task_spec)

    def update_session(self, session_id: str, **fields: Any) -> None:
        """Sets columns of a session row (names are this module's, never user input)."""
        cols = ", ".join(f"{k} = ?" for k in fields)
        with self.transaction() as c:
            c.execute(f"UPDATE sessions SET {cols} WHERE id = ?", (*fields.values(), session_id))

    # ------------------------------------------------------------------ calibration
    def calibration_pairs(self, session_id: str) -> list[sqlite3.Row]:
        """Every calibration pair shown in a session, in order."""
        with self.connect() as c:
            return c.execute("SELECT * FROM calibration_pairs WHERE session_id = ? ORDER BY idx",
                             (session_id,)).fetchall()

    def add_calibration_pair(self, session_id: str, idx: int, xa: float, xb: float,
                             score_a: float, score_b: float) -> None:
        """Records a calibration pair before it is shown (no-op if it exists)."""
        with self.transaction() as c:
            c.execute(
                "INSERT OR IGNORE INTO calibration_pairs (session_id, idx, xa, xb, score_a,"
                " score_b, gap, shown_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (session_id, idx, xa, xb, score_a, score_b, abs(score_a - score_b), now()))

    def latest_calibration(self, participant: str,
                           exclude: str | None = None) -> tuple[str, list[float], list[int]] | None:
        """The newest session of ``participant`` that calibrated with its own answers:
        ``(session id, gaps, levels)``."""
        with self.connect() as c:
            rows = c.execute(
                "SELECT id FROM sessions WHERE participant_id = ? AND calibration_mode = 'run'"
                " AND levels_json IS NOT NULL AND id != ? ORDER BY created_at DESC, id DESC",
                (participant, exclude or "")).fetchall()
            for r in rows:
                pairs = c.execute(
                    "SELECT gap, level FROM calibration_pairs WHERE session_id = ?"
                    " AND level IS NOT NULL ORDER BY idx", (r["id"],)).fetchall()
                if pairs:
                    return (str(r["id"]), [float(p["gap"]) for p in pairs],
                            [int(p["level"]) for p in pairs])
        return None

    # ------------------------------------------------------------------ queries
    def queries(self, session_id: str) -> list[sqlite3.Row]:
        """Every query shown in a session, in order."""
        with self.connect() as c:
            return c.execute("SELECT * FROM queries WHERE session_id = ? ORDER BY idx",
                             (session_id,)).fetchall()

    def add_query(self, session_id: str, idx: int, seed: int, za: list[float], zb: list[float],
                  item_a: int | None, item_b: int | None) -> None:
        """Records a query before it is shown (no-op if it exists)."""
        with self.transaction() as c:
            c.execute(
                "INSERT OR IGNORE INTO queries (session_id, idx, seed, za_json, zb_json, item_a,"
                " item_b, shown_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                (session_id, idx, seed, json.dumps(za), json.dumps(zb), item_a, item_b, now()))

    def set_variance_drop(self, session_id: str, idx: int, drop: float) -> None:
        """Stores the adaptive rule's variance drop after the answer to query ``idx``."""
        with self.transaction() as c:
            c.execute("UPDATE queries SET variance_drop = ? WHERE session_id = ? AND idx = ?",
                      (drop, session_id, idx))

    # ------------------------------------------------------------------ snapshots
    def add_snapshot(self, session_id: str, n_answers: int, model_json: str) -> None:
        """Stores the model after ``n_answers`` answers (no-op if it exists)."""
        with self.transaction() as c:
            c.execute("INSERT OR IGNORE INTO snapshots (session_id, n_answers, model_json,"
                      " created_at) VALUES (?, ?, ?, ?)", (session_id, n_answers, model_json,
                                                         now()))

    def latest_snapshot(self, session_id: str, at_most: int) -> tuple[int, str] | None:
        """The newest snapshot with at most ``at_most`` answers."""
        with self.connect() as c:
            r = c.execute("SELECT n_answers, model_json FROM snapshots WHERE session_id = ?"
                          " AND n_answers <= ? ORDER BY n_answers DESC LIMIT 1",
                          (session_id, at_most)).fetchone()
        return None if r is None else (int(r[0]), str(r[1]))

    def snapshot_count(self, session_id: str) -> int:
        """Number of model snapshots stored for a session."""
        with self.connect() as c:
            return int(c.execute("SELECT COUNT(*) FROM snapshots WHERE session_id = ?",
                                 (session_id,)).fetchone()[0])


def _unfinished(c: sqlite3.Connection, participant: str, task_spec: dict[str, Any]) -> str | None:
    rows = c.execute(
        "SELECT id, task_json FROM sessions WHERE participant_id = ? AND phase != 'done'"
        " ORDER BY created_at DESC, id DESC", (participant,)).fetchall()
    for r in rows:
        if json.loads(r["task_json"]) == task_spec:
            return str(r["id"])
    return None


__all__ = ["DB_NAME", "SCHEMA_VERSION", "Store", "check_participant_id", "check_session_id", "now"]
