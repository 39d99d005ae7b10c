"""The store of a study's records: every statement the session logic needs, written once
in the SQL both databases speak, returning typed records (:mod:`.records`).

:class:`Store` holds the statements; an engine (:mod:`.sqlite`, :mod:`.postgres`) supplies
the connections, the transactions and the per-participant lock, so a second engine is one
new module. The session logic calls these methods with typed values and never writes
SQL, names a column or decodes JSON itself.

Tables: ``participants``; ``sessions`` (task, configuration, seed, phase, levels, the
participant's secret ``token``, external ids such as Prolific's, consent time);
``calibration_pairs`` (each pair shown in the calibration wizard, its scores and the
chosen level); ``queries`` (each query shown, in model coordinates, and its answer with
timestamps: ``choice`` is ``'a'``, ``'b'`` or ``'tie'``; ``kind`` is ``'model'`` for a
query the model learns from, ``'repeat'`` for a consistency check that asks the earlier
query ``check_of`` again with its sides swapped, ``'dominated'`` for an attention check
whose one option dominates the other); ``snapshots`` (the model's versioned
JSON after every answer; a model with a population prior names the prior in
``model_part`` instead of holding it); ``model_parts`` (each distinct population prior
of a stored model, once, keyed by its digest: :mod:`.parts`); ``files`` (a finished
session's output files); ``populations`` (each population snapshot a study with
``[population]`` built: the sessions it was fitted from, in order, and what the fit
found); ``population_models`` (each finished session's
cold model, stored once per scope the first time a snapshot uses it and never changed,
so every snapshot that names the session rebuilds from the same model); ``meta`` (the
schema version and the study's admin token).

Schema versions (:data:`SCHEMA_VERSION`): 1 had ``choice IN ('a', 'b')``; 2 allows
``'tie'``; 3 adds tokens, external ids, consent, attention checks, stored files and
``meta``; 4 adds studies of several trials (a session's ``plan`` and ``step``, the
``trials`` and ``responses`` tables, each query's and snapshot's ``trial``), the phases
``questions`` and ``declined``, the study file's hash and version, ``pilot`` and
``excluded`` on every session, and when a robot performed each query's options; 5 adds
the ``populations`` table (nothing else changes, so the migration only creates it); 6
adds when the page reported each query's options watched (``watched_a_at``,
``watched_b_at``; a study with ``must_watch``) and stores each session's cold model
once, in ``population_models``, instead of in every
snapshot's ``models_json`` (which grew as sessions times snapshots): the migration
moves each snapshot's models there and clears its ``models_json``, keeping it only in
a snapshot whose model of some session differs from the one stored (never written by
uupl, which reused a session's model in every later snapshot; kept so that no snapshot
rebuilds to another prior); 7 stores the prior of each snapshot's and trial's model
once, in ``model_parts``, instead of in every row (a column ``model_part`` on
``snapshots`` and ``trials``; the migration rewrites every row whose model has one,
row by row, and each reads back the same bytes). An older database is migrated in place, in one
transaction, the first time it is opened (every row is kept; sessions without a token
get a new one). A database written by a newer uupl is refused with an error that
names both versions.

A row for a pair or query is written *before* it is shown, and an answer is committed
before it is acknowledged, so a killed process resumes with the same pending query and
loses no answer. Every write is one transaction; an answer is an ``UPDATE ... WHERE
choice IS NULL``, so two workers answering the same query at once store it once.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import secrets
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from uupl.elicit.errors import (
    AlreadyAnsweredError,
    BadRequestError,
    ElicitError,
    QueryNotAskedError,
    RobotOrderError,
    RobotPendingError,
    SchemaError,
    SessionExistsError,
    UnknownSessionError,
    WrongPhaseError,
)
from uupl.elicit.store.parts import PartCache, Split, join_model, split_model
from uupl.elicit.store.records import (
    Calibration,
    CalibrationPair,
    PopulationRecord,
    QueryRecord,
    ResponseRecord,
    SessionRecord,
    SessionSummary,
    TrialRecord,
)

#: What a participant id may be made of.
PARTICIPANT_RE = re.compile(r"^[A-Za-z0-9_-]{1,40}$")
#: What a session id may be made of: ``<participant>-<n>``; never ``.``, ``/`` or ``..``.
SESSION_RE = re.compile(r"^[A-Za-z0-9_-]{1,40}-[0-9]{1,6}$")
#: What a session token looks like (:func:`new_token`: 32 URL-safe characters).
TOKEN_RE = re.compile(r"^[A-Za-z0-9_-]{32}$")
#: The schema version this uupl writes.
SCHEMA_VERSION = 7

#: The schema of :data:`SCHEMA_VERSION`; ``{blob}`` is the binary column type of the
#: database. Types are ones both databases read alike (SQLite's affinities take
#: ``BIGINT`` and ``DOUBLE PRECISION`` as integer and real).
SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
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
    seed BIGINT NOT NULL,
    phase TEXT NOT NULL CHECK (phase IN
        ('calibration-choice', 'calibration', 'learning', 'questions', 'done', 'declined')),
    calibration_mode TEXT,
    calibration_source TEXT,
    levels_json TEXT,
    calibration_report_json TEXT,
    finished_at TEXT,
    result_json TEXT,
    token TEXT,
    external_json TEXT,
    consented_at TEXT,
    start_key TEXT,
    plan_json TEXT,
    step INTEGER NOT NULL DEFAULT 0,
    ordinal INTEGER,
    study_hash TEXT,
    study_version TEXT,
    pilot INTEGER NOT NULL DEFAULT 0,
    excluded INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS sessions_participant ON sessions(participant_id);
CREATE UNIQUE INDEX IF NOT EXISTS sessions_token ON sessions(token);
CREATE TABLE IF NOT EXISTS calibration_pairs (
    session_id TEXT NOT NULL REFERENCES sessions(id),
    idx INTEGER NOT NULL,
    xa DOUBLE PRECISION NOT NULL,
    xb DOUBLE PRECISION NOT NULL,
    score_a DOUBLE PRECISION NOT NULL,
    score_b DOUBLE PRECISION NOT NULL,
    gap DOUBLE PRECISION NOT NULL,
    shown_at TEXT NOT NULL,
    level INTEGER CHECK (level BETWEEN 1 AND 4),
    answered_at TEXT,
    PRIMARY KEY (session_id, idx)
);
CREATE TABLE IF NOT EXISTS queries (
    session_id TEXT NOT NULL REFERENCES sessions(id),
    idx INTEGER NOT NULL,
    seed BIGINT NOT NULL,
    za_json TEXT NOT NULL,
    zb_json TEXT NOT NULL,
    item_a INTEGER,
    item_b INTEGER,
    shown_at TEXT NOT NULL,
    choice TEXT CHECK (choice IN ('a', 'b', 'tie')),
    level INTEGER CHECK (level BETWEEN 1 AND 4),
    answered_at TEXT,
    variance_drop DOUBLE PRECISION,
    kind TEXT NOT NULL DEFAULT 'model' CHECK (kind IN ('model', 'repeat', 'dominated')),
    check_of INTEGER,
    trial INTEGER NOT NULL DEFAULT 0,
    performed_a_at TEXT,
    performed_b_at TEXT,
    replays INTEGER NOT NULL DEFAULT 0,
    watched_a_at TEXT,
    watched_b_at TEXT,
    PRIMARY KEY (session_id, idx)
);
CREATE TABLE IF NOT EXISTS model_parts (
    digest TEXT PRIMARY KEY,
    body TEXT NOT NULL,
    created_at TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS snapshots (
    session_id TEXT NOT NULL REFERENCES sessions(id),
    n_answers INTEGER NOT NULL,
    model_json TEXT NOT NULL,
    created_at TEXT NOT NULL,
    trial INTEGER NOT NULL DEFAULT 0,
    model_part TEXT REFERENCES model_parts(digest),
    PRIMARY KEY (session_id, n_answers)
);
CREATE TABLE IF NOT EXISTS trials (
    session_id TEXT NOT NULL REFERENCES sessions(id),
    trial INTEGER NOT NULL,
    step INTEGER NOT NULL,
    condition_name TEXT NOT NULL,
    repetition INTEGER NOT NULL,
    seed BIGINT NOT NULL,
    started_at TEXT NOT NULL,
    finished_at TEXT,
    result_json TEXT,
    model_json TEXT,
    model_part TEXT REFERENCES model_parts(digest),
    PRIMARY KEY (session_id, trial)
);
CREATE TABLE IF NOT EXISTS responses (
    session_id TEXT NOT NULL REFERENCES sessions(id),
    step INTEGER NOT NULL,
    question TEXT NOT NULL,
    value_json TEXT NOT NULL,
    answered_at TEXT NOT NULL,
    PRIMARY KEY (session_id, step, question)
);
CREATE TABLE IF NOT EXISTS populations (
    scope TEXT NOT NULL,
    version INTEGER NOT NULL,
    created_at TEXT NOT NULL,
    sessions_json TEXT NOT NULL,
    models_json TEXT,
    report_json TEXT NOT NULL,
    PRIMARY KEY (scope, version)
);
CREATE TABLE IF NOT EXISTS population_models (
    scope TEXT NOT NULL,
    session_id TEXT NOT NULL REFERENCES sessions(id),
    model_json TEXT NOT NULL,
    created_at TEXT NOT NULL,
    PRIMARY KEY (scope, session_id)
);
CREATE TABLE IF NOT EXISTS files (
    session_id TEXT NOT NULL REFERENCES sessions(id),
    name TEXT NOT NULL,
    content {blob} NOT NULL,
    created_at TEXT NOT NULL,
    PRIMARY KEY (session_id, name)
);
"""

def schema_statement(table: str, blob: str = "BLOB") -> str:
    """The ``CREATE TABLE`` statement of ``table`` in :data:`SCHEMA` (``blob``: the
    database's binary column type)."""
    for statement in SCHEMA.format(blob=blob).split(";"):
        if f"CREATE TABLE IF NOT EXISTS {table} (" in statement:
            return statement
    raise KeyError(table)


def now() -> str:
    """The current UTC time as ISO 8601 with milliseconds."""
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def new_token() -> str:
    """A fresh secret: 32 URL-safe characters (192 random bits)."""
    return secrets.token_urlsafe(24)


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
    """The records of one study; an engine supplies :meth:`connect`, :meth:`transaction`
    and :meth:`_lock_participant`. Records come back typed (:mod:`.records`)."""

    #: Where the output files are also written as plain files (``None``: only stored).
    data_dir: Path | None = None
    #: The SQL type of binary columns.
    blob_type = "BLOB"

    def __init__(self) -> None:
        #: What this store knows of ``model_parts`` (:mod:`.parts`).
        self._parts = PartCache()

    # ------------------------------------------------------------------ backend
    @contextmanager
    def connect(self) -> Iterator[Any]:
        """A connection for reads: ``execute(sql, args)`` with ``?`` placeholders."""
        raise NotImplementedError
        yield  # pragma: no cover

    @contextmanager
    def transaction(self) -> Iterator[Any]:
        """A write transaction, committed on success and rolled back on any error."""
        raise NotImplementedError
        yield  # pragma: no cover

    @contextmanager
    def write(self) -> Iterator[Any]:
        """A connection for one writing statement, atomic on its own: a
        :meth:`transaction` unless the database commits single statements safely
        without one (PostgreSQL in autocommit: one round trip instead of three)."""
        with self.transaction() as c:
            yield c

    def _lock_participant(self, c: Any, participant: str) -> None:
        """Serialises session creation of one participant inside transaction ``c``."""

    def _lock_study(self, c: Any) -> None:
        """Serialises the creation of sessions with a plan inside transaction ``c`` (each
        gets the next counterbalancing row; a SQLite write transaction holds the whole
        database already)."""

    def _session_phase(self, c: Any, session_id: str) -> str | None:
        """The session's phase, its row locked until transaction ``c`` ends (a write
        transaction of SQLite holds the whole database already)."""
        row = c.execute(f"SELECT phase FROM sessions WHERE id = ?{self._for_update}",
                        (session_id,)).fetchone()
        return None if row is None else str(row["phase"])

    #: What locks a selected row till the end of the transaction.
    _for_update = ""

    def describe(self) -> str:
        """Where the records are, for messages (never a password)."""
        raise NotImplementedError

    def close(self) -> None:
        """Releases connections (the records stay)."""

    # ------------------------------------------------------------------ schema
    def _create(self, c: Any) -> None:
        for statement in SCHEMA.format(blob=self.blob_type).split(";"):
            if statement.strip():
                c.execute(statement)
        c.execute("INSERT INTO meta (key, value) VALUES ('schema_version', ?) "
                  "ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                  (str(SCHEMA_VERSION),))
        c.execute("INSERT INTO meta (key, value) VALUES ('admin_token', ?) "
                  "ON CONFLICT (key) DO NOTHING", (new_token(),))
        for r in c.execute("SELECT id FROM sessions WHERE token IS NULL").fetchall():
            c.execute("UPDATE sessions SET token = ? WHERE id = ?", (new_token(), r["id"]))

    def _check_version(self, version: int) -> None:
        if version > SCHEMA_VERSION:
            raise SchemaError(
                f"{self.describe()}: the database has schema version {version}, newer than "
                f"this uupl's {SCHEMA_VERSION}; upgrade uupl to open it")

    def admin_token(self) -> str:
        """The study's admin token (made when the database was created)."""
        with self.connect() as c:
            row = c.execute("SELECT value FROM meta WHERE key = 'admin_token'").fetchone()
        return str(row["value"])

    def session_dir(self, session_id: str) -> Path:
        """The folder of a session's output files, always inside ``<data>/sessions``."""
        if self.data_dir is None:
            raise ElicitError(f"{self.describe()} keeps no data folder; the files are in "
                              "the database (uupl export)")
        root = (self.data_dir / "sessions").resolve()
        path = (root / check_session_id(session_id)).resolve()
        if path.parent != root:
            raise UnknownSessionError(f"no session {session_id!r}")
        return path

    # ------------------------------------------------------------------ sessions
    def create_session(self, participant: str, task_spec: dict[str, Any],
                       config: dict[str, Any], seed: int, phase: str,
                       calibration_mode: str | None, resume: bool = False,
                       external: dict[str, str] | None = None,
                       exclusive: bool = False, start_key: str | None = None,
                       plan: Callable[[int], list[dict[str, Any]] | None] | None = None,
                       study_hash: str | None = None, study_version: str | None = None,
                       pilot: bool = False) -> str:
        """Inserts a participant (if new) and a session with a new token; returns the
        session id. A session of the participant with the same ``external`` ids (the same
        Prolific visit) or the same ``start_key`` (the same start request sent again after
        its reply was lost), in any phase, is returned instead. With ``resume``, so is the
        participant's unfinished session on the same task, unless ``exclusive``: then
        that raises :class:`SessionExistsError` (a participant id alone must not open a
        session). All of it is decided in one transaction under the participant's lock,
        so two requests starting one participant at once get one session.

        ``plan`` makes the session's steps from its ``ordinal`` (the number of sessions
        started before it under the same study file, its counterbalancing row), decided
        in the same transaction; a plan that opens with questions starts there."""
        check_participant_id(participant)
        ext = None if not external else json.dumps(external, sort_keys=True)
        with self.transaction() as c:
            self._lock_participant(c, participant)
            if ext is not None:
                row = c.execute("SELECT id FROM sessions WHERE participant_id = ? AND "
                                "external_json = ? ORDER BY created_at DESC, id DESC",
                                (participant, ext)).fetchone()
                if row is not None:
                    return str(row["id"])
            if start_key is not None:
                row = c.execute("SELECT id FROM sessions WHERE participant_id = ? AND "
                                "start_key = ?", (participant, start_key)).fetchone()
                if row is not None:
                    return str(row["id"])
            if resume and (sid := _unfinished(c, participant, task_spec)) is not None:
                if exclusive:
                    raise SessionExistsError(f"participant {participant!r} has an unfinished "
                                             "session; continue it with its link")
                return sid
            c.execute("INSERT INTO participants (id, created_at) VALUES (?, ?) "
                      "ON CONFLICT (id) DO NOTHING", (participant, now()))
            n = c.execute("SELECT COUNT(*) AS n FROM sessions WHERE participant_id = ?",
                          (participant,)).fetchone()["n"]
            sid = f"{participant}-{int(n) + 1}"
            steps, ordinal = None, None
            if plan is not None:
                self._lock_study(c)
                ordinal = int(c.execute(
                    "SELECT COUNT(*) AS n FROM sessions WHERE COALESCE(study_hash, '') = ?",
                    (study_hash or "",)).fetchone()["n"])
                steps = plan(ordinal)
                if steps and steps[0]["kind"] == "questions":
                    phase = "questions"
            c.execute(
                "INSERT INTO sessions (id, participant_id, created_at, task_json, config_json,"
                " seed, phase, calibration_mode, token, external_json, start_key, plan_json,"
                " ordinal, study_hash, study_version, pilot)"
                " VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (sid, participant, now(), json.dumps(task_spec), json.dumps(config), seed,
                 phase, calibration_mode, new_token(), ext, start_key,
                 None if steps is None else json.dumps(steps), ordinal, study_hash,
                 study_version, int(pilot)))
        return sid

    def session(self, session_id: object) -> SessionRecord:
        """The session, or :class:`UnknownSessionError`."""
        sid = check_session_id(session_id)
        with self.connect() as c:
            row = c.execute("SELECT * FROM sessions WHERE id = ?", (sid,)).fetchone()
        if row is None:
            raise UnknownSessionError(f"no session {sid!r}")
        return _session(row)

    def session_by_token(self, token: object) -> str:
        """The id of the session whose token is ``token``, or :class:`UnknownSessionError`
        (the same error for a malformed and for an unknown token)."""
        if not isinstance(token, str) or not TOKEN_RE.fullmatch(token):
            raise UnknownSessionError("no session with this link")
        with self.connect() as c:
            row = c.execute("SELECT id FROM sessions WHERE token = ?", (token,)).fetchone()
        if row is None:
            raise UnknownSessionError("no session with this link")
        return str(row["id"])

    def sessions(self, participant: str | None = None) -> list[SessionSummary]:
        """Every session (oldest first) with its answer counts."""
        sql = (
            "SELECT s.id, s.participant_id, s.created_at, s.phase, s.finished_at,"
            " s.calibration_mode, s.task_json, s.token, s.external_json, s.levels_json,"
            " s.step, s.plan_json, s.study_version, s.pilot, s.excluded,"
            " (SELECT COUNT(*) FROM queries q WHERE q.session_id = s.id"
            "  AND q.choice IS NOT NULL AND q.kind = 'model') AS answers,"
            " (SELECT COUNT(*) FROM calibration_pairs p WHERE p.session_id = s.id"
            "  AND p.level IS NOT NULL) AS calibration_answers"
            " FROM sessions s")
        args: tuple[Any, ...] = ()
        if participant is not None:
            sql += " WHERE s.participant_id = ?"
            args = (participant,)
        with self.connect() as c:
            rows = c.execute(sql + " ORDER BY s.created_at, s.id", args).fetchall()
        return [SessionSummary(
            id=str(r["id"]), participant=str(r["participant_id"]),
            created_at=str(r["created_at"]), phase=str(r["phase"]),
            finished_at=r["finished_at"], calibration_mode=r["calibration_mode"],
            task=json.loads(r["task_json"])["name"], token=str(r["token"]),
            external=_json_or_none(r["external_json"]), levels=_json_or_none(r["levels_json"]),
            answers=int(r["answers"]), calibration_answers=int(r["calibration_answers"]),
            step=int(r["step"]), steps=1 if r["plan_json"] is None else len(
                json.loads(r["plan_json"])), study_version=r["study_version"],
            pilot=bool(r["pilot"]), excluded=bool(r["excluded"]))
            for r in rows]

    def open_session(self, participant: str, task_spec: dict[str, Any]) -> str | None:
        """The participant's newest unfinished session on the same task, if any."""
        check_participant_id(participant)
        with self.connect() as c:
            return _unfinished(c, participant, task_spec)

    def consent(self, session_id: str) -> bool:
        """Records the participant's consent once (the first time wins; never in a
        session they declined: a "no" is final); returns whether this call recorded it."""
        with self.write() as c:
            return int(c.execute("UPDATE sessions SET consented_at = ? WHERE id = ? AND "
                                 "consented_at IS NULL AND phase <> 'declined'",
                                 (now(), session_id)).rowcount) == 1

    def begin_calibration(self, session_id: str) -> bool:
        """``calibration-choice`` -> ``calibration`` (the wizard), in one conditional
        statement: returns whether this call made the choice (``False``: the session had
        left ``calibration-choice`` already, e.g. through another worker or host)."""
        with self.write() as c:
            return int(c.execute(
                "UPDATE sessions SET phase = 'calibration', calibration_mode = 'run' WHERE"
                " id = ? AND phase = 'calibration-choice'", (session_id,)).rowcount) == 1

    def settle_levels(self, session_id: str, from_phase: str, mode: str, source: str | None,
                      levels: list[float], report: dict[str, Any] | None,
                      answered: list[tuple[int, int]] | None = None) -> bool | None:
        """``from_phase`` (``calibration-choice`` or ``calibration``) -> ``learning`` with
        the session's levels, under the session row's lock in one transaction. With
        ``answered`` (the ``(pair, level)`` answers the levels were computed from), only
        if those are still exactly the stored answers. Returns ``True`` if this call moved
        the session, ``False`` if it was no longer in ``from_phase``, ``None`` if an
        answer came in since ``answered`` was read (compute again)."""
        with self.transaction() as c:
            if self._session_phase(c, session_id) != from_phase:
                return False
            if answered is not None and _answered_pairs(c, session_id) != answered:
                return None
            c.execute("UPDATE sessions SET phase = 'learning', calibration_mode = ?,"
                      " calibration_source = ?, levels_json = ?, calibration_report_json = ?"
                      " WHERE id = ?", (mode, source, json.dumps([float(u) for u in levels]),
                                        None if report is None else json.dumps(report),
                                        session_id))
            return True

    # ------------------------------------------------------------------ calibration
    def calibration_pairs(self, session_id: str) -> list[CalibrationPair]:
        """Every calibration pair shown in a session, in order."""
        with self.connect() as c:
            return [CalibrationPair(
                idx=int(r["idx"]), xa=float(r["xa"]), xb=float(r["xb"]),
                score_a=float(r["score_a"]), score_b=float(r["score_b"]), gap=float(r["gap"]),
                shown_at=str(r["shown_at"]), level=_int_or_none(r["level"]),
                answered_at=r["answered_at"]) for r in c.execute(
                "SELECT * FROM calibration_pairs WHERE session_id = ? ORDER BY idx",
                (session_id,)).fetchall()]

    def add_calibration_pair(self, session_id: str, idx: int, xa: float, xb: float,
                             score_a: float, score_b: float) -> None:
        """Records a calibration pair before it is shown: a no-op if it exists, or if the
        session is no longer calibrating (another worker or host ended the wizard). One
        statement, which locks the session's row as the wizard's end does."""
        with self.write() as c:
            c.execute(
                "INSERT INTO calibration_pairs (session_id, idx, xa, xb, score_a, score_b, gap,"
                " shown_at) SELECT id, CAST(? AS INTEGER), CAST(? AS DOUBLE PRECISION),"
                " CAST(? AS DOUBLE PRECISION), CAST(? AS DOUBLE PRECISION),"
                " CAST(? AS DOUBLE PRECISION), CAST(? AS DOUBLE PRECISION), CAST(? AS TEXT)"
                f" FROM sessions WHERE id = ? AND phase = 'calibration'{self._for_update}"
                " ON CONFLICT DO NOTHING",
                (idx, xa, xb, score_a, score_b, abs(score_a - score_b), now(), session_id))

    def answer_calibration_pair(self, session_id: str, idx: int, level: int) -> bool:
        """Stores the level of calibration pair ``idx`` while the session is calibrating,
        under the session row's lock in one transaction, so no worker or host can end the
        wizard between the check and the answer. Returns ``True`` if stored, ``False`` if
        the pair has this level already (the same answer sent again, in any phase: fine).
        :class:`WrongPhaseError` once the wizard has ended, :class:`QueryNotAskedError` if
        the pair was not shown, :class:`AlreadyAnsweredError` if it has another level
        (nothing changes)."""
        with self.transaction() as c:
            phase = self._session_phase(c, session_id)
            if phase == "calibration" and c.execute(
                    "UPDATE calibration_pairs SET level = ?, answered_at = ? WHERE session_id = ?"
                    " AND idx = ? AND level IS NULL",
                    (level, now(), session_id, idx)).rowcount == 1:
                return True
            row = c.execute("SELECT level FROM calibration_pairs WHERE session_id = ? AND "
                            "idx = ?", (session_id, idx)).fetchone()
        if row is not None and row["level"] == level:
            return False
        if phase != "calibration":
            raise WrongPhaseError(f"session {session_id} is in phase {phase!r}, not "
                                  "calibrating")
        if row is None:
            raise QueryNotAskedError(f"calibration pair {idx} was not shown in session "
                                     f"{session_id}")
        raise AlreadyAnsweredError(f"calibration pair {idx} of session {session_id} already "
                                   "has another answer")

    def latest_calibration(self, participant: str,
                           exclude: str | None = None) -> Calibration | None:
        """The newest session of ``participant`` that calibrated with its own answers."""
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
                    return Calibration(str(r["id"]), [float(p["gap"]) for p in pairs],
                                       [int(p["level"]) for p in pairs])
        return None

    # ------------------------------------------------------------------ queries
    def queries(self, session_id: str) -> list[QueryRecord]:
        """Every query shown in a session, in order (attention checks included)."""
        with self.connect() as c:
            rows = c.execute("SELECT * FROM queries WHERE session_id = ? ORDER BY idx",
                             (session_id,)).fetchall()
        return [QueryRecord(
            idx=int(r["idx"]), seed=int(r["seed"]) % 2**64,  # stored as signed 64-bit
            za=[float(v) for v in json.loads(r["za_json"])],
            zb=[float(v) for v in json.loads(r["zb_json"])],
            item_a=_int_or_none(r["item_a"]), item_b=_int_or_none(r["item_b"]),
            shown_at=str(r["shown_at"]), choice=r["choice"], level=_int_or_none(r["level"]),
            answered_at=r["answered_at"],
            variance_drop=None if r["variance_drop"] is None else float(r["variance_drop"]),
            kind=str(r["kind"]), check_of=_int_or_none(r["check_of"]), trial=int(r["trial"]),
            performed_a_at=r["performed_a_at"], performed_b_at=r["performed_b_at"],
            replays=int(r["replays"]), watched_a_at=r["watched_a_at"],
            watched_b_at=r["watched_b_at"]) for r in rows]

    def add_query(self, session_id: str, idx: int, seed: int, za: list[float], zb: list[float],
                  item_a: int | None, item_b: int | None, kind: str = "model",
                  check_of: int | None = None, trial: int = 0, step: int = 0) -> None:
        """Records a query before it is shown: a no-op if it exists, or if the session is
        no longer learning (another worker ended it). One statement, which locks the
        session's row (as :meth:`finish_session` does before it looks for a pending
        query), so a query is never added to a session that has just ended; ``step`` is
        the plan step the session must still be on (``0`` for a session of one trial)."""
        with self.write() as c:
            c.execute(
                "INSERT INTO queries (session_id, idx, seed, za_json, zb_json, item_a, item_b,"
                " shown_at, kind, check_of, trial) SELECT id, CAST(? AS INTEGER),"
                " CAST(? AS BIGINT), CAST(? AS TEXT), CAST(? AS TEXT), CAST(? AS INTEGER),"
                " CAST(? AS INTEGER), CAST(? AS TEXT), CAST(? AS TEXT), CAST(? AS INTEGER),"
                " CAST(? AS INTEGER) FROM sessions WHERE id = ? AND phase = 'learning' AND"
                f" step = ?{self._for_update} ON CONFLICT DO NOTHING",
                (idx, _signed64(seed), json.dumps(za), json.dumps(zb), item_a, item_b, now(),
                 kind, check_of, trial, session_id, step))

    def finish_session(self, session_id: str, result: dict[str, Any]) -> bool:
        """Ends a learning session with its result, unless a query is pending (another
        worker asked one) or it has ended already; returns whether this call ended it."""
        with self.transaction() as c:
            self._session_phase(c, session_id)  # waits for a worker adding a query
            return int(c.execute(
                "UPDATE sessions SET phase = 'done', finished_at = ?, result_json = ? WHERE"
                " id = ? AND phase = 'learning' AND NOT EXISTS (SELECT 1 FROM queries q WHERE"
                " q.session_id = ? AND q.choice IS NULL)",
                (now(), json.dumps(result), session_id, session_id)).rowcount) == 1

    def answer_query(self, session_id: str, idx: int, choice: str, level: int | None,
                     performed: bool = False) -> bool:
        """Stores the answer to query ``idx`` in one conditional statement; returns
        ``True`` if stored, ``False`` if the query has this answer already (the same answer
        sent again, its reply lost: stored once, fine). :class:`QueryNotAskedError` if it
        was not asked, :class:`AlreadyAnsweredError` if it has another answer (nothing
        changes). With ``performed`` (a study whose robot is required), the same statement
        needs both options performed (:class:`RobotPendingError` if not, e.g. after a
        replay asked for on another host since the caller looked). A query is pending only
        while its session is learning (a session ends only with none pending), so the
        statement needs no phase check."""
        robot = " AND performed_a_at IS NOT NULL AND performed_b_at IS NOT NULL"
        with self.write() as c:
            done = c.execute(
                "UPDATE queries SET choice = ?, level = ?, answered_at = ? WHERE session_id = ?"
                " AND idx = ? AND choice IS NULL" + (robot if performed else ""),
                (choice, level, now(), session_id, idx)).rowcount
        if done == 1:
            return True
        with self.connect() as c:
            row = c.execute("SELECT choice, level FROM queries WHERE session_id = ? AND "
                            "idx = ?", (session_id, idx)).fetchone()
        if row is None:
            raise QueryNotAskedError(f"query {idx} was not asked in session {session_id}")
        if row["choice"] is None:  # pending: only the robot's condition held it back
            raise RobotPendingError("wait until the robot has shown both options")
        if (row["choice"], row["level"]) == (choice, level):
            return False
        raise AlreadyAnsweredError(f"query {idx} of session {session_id} already has "
                                   "another answer")

    # ------------------------------------------------------------------ robot
    def robot_token(self) -> str:
        """The study's robot token (made on first use): what a robot's controller sends
        to ``/api/robot/...``; it opens nothing else."""
        with self.transaction() as c:
            c.execute("INSERT INTO meta (key, value) VALUES ('robot_token', ?) "
                      "ON CONFLICT (key) DO NOTHING", (new_token(),))
            row = c.execute("SELECT value FROM meta WHERE key = 'robot_token'").fetchone()
        return str(row["value"])

    def robot_pending(self, consented: bool = False) -> list[tuple[str, QueryRecord]]:
        """Every pending query (of a learning session; with ``consented``, only of a
        session whose participant agreed) whose options a robot has not both performed
        since it was shown or a replay was asked for, oldest first."""
        with self.connect() as c:
            rows = c.execute(
                "SELECT q.session_id AS sid, q.idx AS idx FROM queries q JOIN sessions s ON"
                " s.id = q.session_id WHERE q.choice IS NULL AND s.phase = 'learning' AND"
                " (q.performed_a_at IS NULL OR q.performed_b_at IS NULL)"
                + (" AND s.consented_at IS NOT NULL" if consented else "")
                + " ORDER BY q.shown_at, q.session_id").fetchall()
        out = []
        for r in rows:
            q = next((q for q in self.queries(str(r["sid"])) if q.idx == int(r["idx"])), None)
            if q is not None:
                out.append((str(r["sid"]), q))
        return out

    def mark_performed(self, session_id: str, idx: int, side: str) -> bool:
        """Records that a robot performed option ``side`` (``"a"`` or ``"b"``) of pending
        query ``idx`` of a learning session (the first report's time is kept, until a
        replay clears both); returns whether the query was pending (``False``: answered,
        not asked, or its session ended). Option B before A is :class:`RobotOrderError`
        and changes nothing."""
        col = {"a": "performed_a_at", "b": "performed_b_at"}[side]
        order = " AND performed_a_at IS NOT NULL" if side == "b" else ""
        with self.write() as c:
            done = int(c.execute(
                f"UPDATE queries SET {col} = COALESCE({col}, ?) WHERE session_id = ? AND"
                " idx = ? AND choice IS NULL" + order + " AND EXISTS (SELECT 1 FROM"
                " sessions s WHERE s.id = ? AND s.phase = 'learning')",
                (now(), session_id, idx, session_id)).rowcount) == 1
        if done or side == "a":
            return done
        with self.connect() as c:
            row = c.execute(
                "SELECT q.performed_a_at AS a_at FROM queries q JOIN sessions s ON s.id ="
                " q.session_id WHERE q.session_id = ? AND q.idx = ? AND q.choice IS NULL"
                " AND s.phase = 'learning'", (session_id, idx)).fetchone()
        if row is not None and row["a_at"] is None:
            raise RobotOrderError(f"query {idx} of session {session_id}: report option A "
                                  "before option B (the page shows A first)")
        return False

    def mark_watched(self, session_id: str, idx: int, side: str) -> bool:
        """Records that the page played option ``side`` (``"a"`` or ``"b"``) of pending
        query ``idx`` to the end (the first report's time is kept); returns whether the
        query was pending (``False``: answered, or not asked)."""
        col = {"a": "watched_a_at", "b": "watched_b_at"}[side]
        with self.write() as c:
            return int(c.execute(f"UPDATE queries SET {col} = COALESCE({col}, ?) WHERE"
                                 " session_id = ? AND idx = ? AND choice IS NULL",
                                 (now(), session_id, idx)).rowcount) == 1

    def request_replay(self, session_id: str, idx: int) -> bool:
        """Asks the robot to perform both options of pending query ``idx`` again (only
        once both were performed); returns whether this call asked."""
        with self.write() as c:
            return int(c.execute(
                "UPDATE queries SET performed_a_at = NULL, performed_b_at = NULL,"
                " replays = replays + 1 WHERE session_id = ? AND idx = ? AND choice IS NULL"
                " AND performed_a_at IS NOT NULL AND performed_b_at IS NOT NULL",
                (session_id, idx)).rowcount) == 1

    def set_variance_drop(self, session_id: str, idx: int, drop: float) -> None:
        """Stores the adaptive rule's variance drop after the answer to query ``idx``."""
        with self.transaction() as c:
            c.execute("UPDATE queries SET variance_drop = ? WHERE session_id = ? AND idx = ?",
                      (drop, session_id, idx))

    # ------------------------------------------------------------------ snapshots
    def add_snapshot(self, session_id: str, n_answers: int, model_json: str,
                     trial: int = 0) -> None:
        """Stores the model of ``trial`` once the session has ``n_answers`` learned answers
        (counted over all its trials, so the key is unique; no-op if it exists)."""
        part = split_model(model_json)
        new = part.digest is not None and not self._parts.is_stored(part.digest)
        with self.transaction() if new else self.write() as c:
            self._put_part(c, part)
            c.execute("INSERT INTO snapshots (session_id, n_answers, model_json, created_at,"
                      " trial, model_part) VALUES (?, ?, ?, ?, ?, ?) ON CONFLICT DO NOTHING",
                      (session_id, n_answers, part.text, now(), trial, part.digest))
        self._part_stored(part)

    def latest_snapshot(self, session_id: str, at_most: int,
                        trial: int = 0) -> tuple[int, str] | None:
        """The newest snapshot of ``trial`` with at most ``at_most`` answers: its answer
        count and its model JSON, whole (its prior put back, see :meth:`_model_text`)."""
        with self.connect() as c:
            r = c.execute("SELECT n_answers, model_json, model_part FROM snapshots WHERE"
                          " session_id = ? AND n_answers <= ? AND trial = ? ORDER BY"
                          " n_answers DESC LIMIT 1", (session_id, at_most, trial)).fetchone()
            if r is None:
                return None
            return int(r["n_answers"]), self._model_text(c, str(r["model_json"]),
                                                         r["model_part"])

    # ------------------------------------------------------------------ model parts
    def _put_part(self, c: Any, part: Split) -> None:
        """Stores ``part``'s prior in ``model_parts`` inside ``c`` unless this store knows
        it is there; two workers or hosts storing it at once store it once."""
        if part.digest is not None and not self._parts.is_stored(part.digest):
            c.execute("INSERT INTO model_parts (digest, body, created_at) VALUES (?, ?, ?)"
                      " ON CONFLICT DO NOTHING", (part.digest, part.body, now()))

    def _part_stored(self, part: Split) -> None:
        """Records, once the statement that stored ``part`` committed, that it is."""
        if part.digest is not None and part.body is not None:
            self._parts.stored(part.digest, part.body)

    def _model_text(self, c: Any, text: str, digest: str | None) -> str:
        """A stored model's whole JSON: ``text`` with the prior it names (``digest``)
        put back, the same bytes as were stored (:func:`.parts.join_model`)."""
        if digest is None:
            return text
        body = self._parts.body(digest)
        if body is None:
            r = c.execute("SELECT body FROM model_parts WHERE digest = ?",
                          (digest,)).fetchone()
            if r is None:
                raise ElicitError(f"{self.describe()}: model part {digest} is not stored")
            body = str(r["body"])
        out = join_model(text, digest, body)
        self._parts.stored(digest, body)
        return out

    def model_parts(self) -> dict[str, int]:
        """The stored model parts: each digest with the number of bytes of its body."""
        with self.connect() as c:
            return {str(r["digest"]): int(r["n"]) for r in c.execute(
                "SELECT digest, LENGTH(body) AS n FROM model_parts ORDER BY digest"
            ).fetchall()}

    def _pack_models(self, c: Any) -> None:
        """The migration to schema 7 inside transaction ``c``: each snapshot's and each
        trial's model with a population prior rewritten to name its prior in
        ``model_parts`` (stored once), row by row (never every model in memory)."""
        for table, key in (("snapshots", "n_answers"), ("trials", "trial")):
            keys = [(r["session_id"], r[key]) for r in c.execute(
                f"SELECT session_id, {key} FROM {table} WHERE model_part IS NULL AND"
                f" model_json LIKE ? ORDER BY session_id, {key}",
                ('%"population"%',)).fetchall()]
            for sid, k in keys:
                r = c.execute(f"SELECT model_json FROM {table} WHERE session_id = ? AND"
                              f" {key} = ?", (sid, k)).fetchone()
                part = split_model(str(r["model_json"]))
                if part.digest is None:
                    continue
                c.execute("INSERT INTO model_parts (digest, body, created_at) VALUES"
                          " (?, ?, ?) ON CONFLICT DO NOTHING", (part.digest, part.body, now()))
                c.execute(f"UPDATE {table} SET model_json = ?, model_part = ? WHERE"
                          f" session_id = ? AND {key} = ?", (part.text, part.digest, sid, k))

    def snapshot_count(self, session_id: str) -> int:
        """Number of model snapshots stored for a session."""
        with self.connect() as c:
            return int(c.execute("SELECT COUNT(*) AS n FROM snapshots WHERE session_id = ?",
                                 (session_id,)).fetchone()["n"])

    # ------------------------------------------------------------------ populations
    def add_population_models(self, scope: str, models: dict[str, str]) -> None:
        """Stores the cold models (``{session: model JSON}``) of ``scope``'s snapshots,
        in one transaction; a session whose model is stored already keeps it (another
        worker or host stored it first: a session's model never changes once stored)."""
        if not models:
            return
        with self.transaction() as c:
            at = now()
            for sid, model in models.items():
                c.execute("INSERT INTO population_models (scope, session_id, model_json,"
                          " created_at) VALUES (?, ?, ?, ?) ON CONFLICT DO NOTHING",
                          (scope, sid, model, at))

    def population_models(self, scope: str, sessions: list[str]) -> dict[str, str]:
        """The stored cold models of those of ``sessions`` that have one in ``scope``."""
        want = set(sessions)
        with self.connect() as c:
            rows = c.execute("SELECT session_id, model_json FROM population_models WHERE"
                             " scope = ?", (scope,)).fetchall()
        return {str(r["session_id"]): str(r["model_json"]) for r in rows
                if r["session_id"] in want}

    def add_population(self, scope: str, version: int, sessions: list[str],
                       report: dict[str, Any]) -> bool:
        """Stores population snapshot ``version`` of ``scope``: the sessions it was fitted
        from, in order (each one's model in :meth:`population_models`, stored first),
        and the fit's report. A no-op if another worker or host stored that version
        first: a snapshot never changes once stored. Returns whether this call stored it.
        :class:`ElicitError` if a session has no stored model (nothing is stored)."""
        with self.transaction() as c:
            have = {str(r["session_id"]) for r in c.execute(
                "SELECT session_id FROM population_models WHERE scope = ?",
                (scope,)).fetchall()}
            missing = [sid for sid in sessions if sid not in have]
            if missing:
                raise ElicitError(f"population snapshot {version}: no stored model of "
                                  f"session {missing[0]!r}")
            return int(c.execute(
                "INSERT INTO populations (scope, version, created_at, sessions_json,"
                " report_json) VALUES (?, ?, ?, ?, ?) ON CONFLICT DO NOTHING",
                (scope, int(version), now(), json.dumps(sessions),
                 json.dumps(report))).rowcount) == 1

    def population(self, scope: str, version: int | None = None,
                   models: bool = True) -> PopulationRecord | None:
        """Snapshot ``version`` of ``scope`` (``None``: the newest), with its sessions'
        models in its order unless ``models`` is false, or ``None`` if there is none.
        :class:`ElicitError` if a model it names is not stored."""
        cols = "scope, version, created_at, sessions_json, report_json" + (
            ", models_json" if models else "")
        with self.connect() as c:
            if version is None:
                r = c.execute(f"SELECT {cols} FROM populations WHERE scope = ? ORDER BY"
                              " version DESC LIMIT 1", (scope,)).fetchone()
            else:
                r = c.execute(f"SELECT {cols} FROM populations WHERE scope = ? AND"
                              " version = ?", (scope, int(version))).fetchone()
        if r is None:
            return None
        rec = _population(r)
        if not models or r["models_json"] is not None:  # its own (migrated, see above)
            return rec
        stored = self.population_models(scope, rec.sessions)
        missing = [sid for sid in rec.sessions if sid not in stored]
        if missing:
            raise ElicitError(f"population snapshot {rec.version} of "
                              f"{scope or 'the study'!r}: no stored model of session "
                              f"{missing[0]!r} in {self.describe()}")
        return dataclasses.replace(rec, models=[stored[sid] for sid in rec.sessions])

    def _move_population_models(self, c: Any) -> None:
        """The migration to schema 6 inside transaction ``c``: each snapshot's models
        (oldest first) into ``population_models``, and its ``models_json`` cleared when
        every one of them is the model stored for its session (else kept, see above)."""
        rows = c.execute("SELECT scope, version, sessions_json, models_json FROM populations"
                         " WHERE models_json IS NOT NULL ORDER BY scope, version").fetchall()
        for r in rows:
            scope = str(r["scope"])
            pairs = list(zip(json.loads(r["sessions_json"]), json.loads(r["models_json"]),
                             strict=True))
            for sid, model in pairs:
                c.execute("INSERT INTO population_models (scope, session_id, model_json,"
                          " created_at) VALUES (?, ?, ?, ?) ON CONFLICT DO NOTHING",
                          (scope, sid, model, now()))
            stored = {str(x["session_id"]): str(x["model_json"]) for x in c.execute(
                "SELECT session_id, model_json FROM population_models WHERE scope = ?",
                (scope,)).fetchall()}
            if all(stored.get(sid) == model for sid, model in pairs):
                c.execute("UPDATE populations SET models_json = NULL WHERE scope = ? AND"
                          " version = ?", (scope, int(r["version"])))

    def populations(self) -> list[PopulationRecord]:
        """Every stored population snapshot (without its models), oldest first."""
        with self.connect() as c:
            rows = c.execute("SELECT scope, version, created_at, sessions_json, report_json"
                             " FROM populations ORDER BY scope, version").fetchall()
        return [_population(r) for r in rows]

    # ------------------------------------------------------------------ plans
    def trials(self, session_id: str) -> list[TrialRecord]:
        """The trials a session has started, in order."""
        with self.connect() as c:
            rows = c.execute("SELECT * FROM trials WHERE session_id = ? ORDER BY trial",
                             (session_id,)).fetchall()
            models = [None if r["model_json"] is None else
                      self._model_text(c, str(r["model_json"]), r["model_part"]) for r in rows]
        return [TrialRecord(trial=int(r["trial"]), step=int(r["step"]),
                            condition=str(r["condition_name"]),
                            repetition=int(r["repetition"]), seed=int(r["seed"]) % 2**64,
                            started_at=str(r["started_at"]), finished_at=r["finished_at"],
                            result=_json_or_none(r["result_json"]), model_json=model)
                for r, model in zip(rows, models, strict=True)]

    def responses(self, session_id: str) -> list[ResponseRecord]:
        """A session's answers to its questions pages, by step and question."""
        with self.connect() as c:
            rows = c.execute("SELECT * FROM responses WHERE session_id = ? ORDER BY step,"
                             " question", (session_id,)).fetchall()
        return [ResponseRecord(step=int(r["step"]), question=str(r["question"]),
                               value=json.loads(r["value_json"]),
                               answered_at=str(r["answered_at"])) for r in rows]

    def start_trial(self, session_id: str, trial: int, step: int, condition: str,
                    repetition: int, seed: int) -> None:
        """Records that a trial began (a no-op if it did already)."""
        with self.write() as c:
            c.execute("INSERT INTO trials (session_id, trial, step, condition_name, repetition,"
                      " seed, started_at) VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT DO NOTHING",
                      (session_id, trial, step, condition, repetition, _signed64(seed), now()))

    def finish_trial(self, session_id: str, trial: int, step: int, result: dict[str, Any],
                     model_json: str, final: dict[str, Any] | None) -> bool:
        """Ends the trial on plan step ``step`` with its result and model, and moves the
        session to the next step (``done`` after the last, with the session's ``final``
        result), in one transaction under the session row's lock, unless a query is
        pending or the session left that step already (another worker or host moved it).
        Returns whether this call ended the trial."""
        part = split_model(model_json)
        with self.transaction() as c:
            row = c.execute(f"SELECT phase, step, plan_json FROM sessions WHERE id = ?"
                            f"{self._for_update}", (session_id,)).fetchone()
            if row is None or row["phase"] != "learning" or int(row["step"]) != step:
                return False
            if c.execute("SELECT 1 FROM queries WHERE session_id = ? AND choice IS NULL",
                         (session_id,)).fetchone() is not None:
                return False
            self._put_part(c, part)
            c.execute("UPDATE trials SET finished_at = ?, result_json = ?, model_json = ?,"
                      " model_part = ? WHERE session_id = ? AND trial = ? AND finished_at IS"
                      " NULL", (now(), json.dumps(result), part.text, part.digest,
                                session_id, trial))
            self._next_step(c, session_id, json.loads(row["plan_json"]), step, final)
        self._part_stored(part)
        return True

    def answer_questions(self, session_id: str, step: int, values: dict[str, Any],
                         final: dict[str, Any] | None) -> bool:
        """Stores the answers of the questions page on plan step ``step`` (already
        checked) and moves the session to the next step, in one transaction under the
        session row's lock. Returns ``True`` if stored, ``False`` if the page has exactly
        these answers already (sent again, its reply lost: fine, in any phase);
        :class:`AlreadyAnsweredError` if it has other answers, :class:`WrongPhaseError`
        if the session is not on that page (nothing changes)."""
        with self.transaction() as c:
            row = c.execute(f"SELECT phase, step, plan_json FROM sessions WHERE id = ?"
                            f"{self._for_update}", (session_id,)).fetchone()
            if row is None:
                raise UnknownSessionError(f"no session {session_id!r}")
            stored = {str(r["question"]): json.loads(r["value_json"]) for r in c.execute(
                "SELECT question, value_json FROM responses WHERE session_id = ? AND step = ?",
                (session_id, step)).fetchall()}
            if stored:
                if stored == values:
                    return False
                raise AlreadyAnsweredError("this page was answered already, with other "
                                           "answers")
            if row["phase"] != "questions" or int(row["step"]) != step:
                raise WrongPhaseError(f"session {session_id} is not on questions page {step}")
            at = now()
            for q, v in values.items():
                c.execute("INSERT INTO responses (session_id, step, question, value_json,"
                          " answered_at) VALUES (?, ?, ?, ?, ?)",
                          (session_id, step, q, json.dumps(v), at))
            self._next_step(c, session_id, json.loads(row["plan_json"]), step, final)
            return True

    def _next_step(self, c: Any, session_id: str, plan: list[dict[str, Any]], step: int,
                   final: dict[str, Any] | None) -> None:
        """Moves a session from ``step`` to the next step of ``plan`` inside transaction
        ``c``: a questions page, a trial (calibration first while the levels are not
        settled), or the end with the result ``final``."""
        nxt = step + 1
        if nxt >= len(plan):
            c.execute("UPDATE sessions SET step = ?, phase = 'done', finished_at = ?,"
                      " result_json = ? WHERE id = ?",
                      (nxt, now(), json.dumps(final or {}), session_id))
        elif plan[nxt]["kind"] == "questions":
            c.execute("UPDATE sessions SET step = ?, phase = 'questions' WHERE id = ?",
                      (nxt, session_id))
        else:
            c.execute("UPDATE sessions SET step = ?, phase = CASE WHEN levels_json IS NULL"
                      " THEN (CASE WHEN calibration_mode = 'run' THEN 'calibration' ELSE"
                      " 'calibration-choice' END) ELSE 'learning' END WHERE id = ?",
                      (nxt, session_id))

    def decline(self, session_id: str) -> bool:
        """Records that the participant declined the consent text (only before they
        agreed): the session ends in phase ``declined``. Returns whether this call did."""
        with self.write() as c:
            return int(c.execute(
                "UPDATE sessions SET phase = 'declined', finished_at = ? WHERE id = ? AND"
                " consented_at IS NULL AND phase NOT IN ('done', 'declined')",
                (now(), session_id)).rowcount) == 1

    def set_excluded(self, session_id: str, excluded: bool) -> None:
        """Marks a session as left out of (or back in) exports and reports."""
        with self.write() as c:
            if c.execute("UPDATE sessions SET excluded = ? WHERE id = ?",
                         (int(excluded), check_session_id(session_id))).rowcount != 1:
                raise UnknownSessionError(f"no session {session_id!r}")

    def excluded_sessions(self) -> set[str]:
        """The ids of the sessions the experimenter excluded."""
        with self.connect() as c:
            return {str(r["id"]) for r in c.execute(
                "SELECT id FROM sessions WHERE excluded <> 0").fetchall()}

    def study_versions(self) -> list[tuple[str | None, str | None, int]]:
        """The ``(version, hash, sessions)`` of every study file sessions were started
        under (``None``: before versions were stored)."""
        with self.connect() as c:
            return [(r["study_version"], r["study_hash"], int(r["n"])) for r in c.execute(
                "SELECT study_version, study_hash, COUNT(*) AS n FROM sessions GROUP BY"
                " study_version, study_hash ORDER BY MIN(created_at)").fetchall()]

    # ------------------------------------------------------------------ files
    def put_files(self, session_id: str, files: dict[str, bytes]) -> None:
        """Stores a session's output files (replacing earlier versions) in one transaction,
        and writes them to its folder when the store has a data folder."""
        if self.data_dir is not None:
            folder = self.session_dir(session_id)
            folder.mkdir(parents=True, exist_ok=True)
            for name, content in files.items():  # whole files only, even with two writers
                tmp = folder / f".{name}.{os.getpid()}.{threading.get_ident()}.tmp"
                tmp.write_bytes(content)
                os.replace(tmp, folder / name)
        with self.transaction() as c:
            for name, content in files.items():
                c.execute("INSERT INTO files (session_id, name, content, created_at) VALUES"
                          " (?, ?, ?, ?) ON CONFLICT (session_id, name) DO UPDATE SET"
                          " content = excluded.content, created_at = excluded.created_at",
                          (session_id, name, content, now()))

    def file(self, session_id: str, name: str) -> bytes | None:
        """One stored output file of a session, or ``None``."""
        with self.connect() as c:
            r = c.execute("SELECT content FROM files WHERE session_id = ? AND name = ?",
                          (session_id, name)).fetchone()
        return None if r is None else bytes(r["content"])

    def dump(self) -> dict[str, list[tuple[Any, ...]]]:
        """Every row of every table, in key order (to check that a refused request
        changed nothing)."""
        out = {}
        with self.connect() as c:
            for table, order in (("meta", "key"), ("participants", "id"),
                                 ("sessions", "id"), ("calibration_pairs", "session_id, idx"),
                                 ("queries", "session_id, idx"),
                                 ("model_parts", "digest"),
                                 ("snapshots", "session_id, n_answers"),
                                 ("trials", "session_id, trial"),
                                 ("responses", "session_id, step, question"),
                                 ("populations", "scope, version"),
                                 ("population_models", "scope, session_id"),
                                 ("files", "session_id, name")):
                out[table] = [tuple(bytes(v) if isinstance(v, memoryview) else v
                                    for v in r.values())
                              for r in c.execute(f"SELECT * FROM {table} ORDER BY {order}")]
        return out

    def file_names(self, session_id: str) -> list[str]:
        """The names of a session's stored output files."""
        with self.connect() as c:
            return [str(r["name"]) for r in c.execute(
                "SELECT name FROM files WHERE session_id = ? ORDER BY name",
                (session_id,)).fetchall()]

    def sessions_missing_files(self, names: tuple[str, ...]) -> list[str]:
        """The finished sessions that lack any of the output files ``names`` (oldest
        first), in one query."""
        marks = ", ".join("?" for _ in names)
        with self.connect() as c:
            return [str(r["id"]) for r in c.execute(
                "SELECT s.id FROM sessions s WHERE s.phase = 'done' AND (SELECT COUNT(*) FROM"
                f" files f WHERE f.session_id = s.id AND f.name IN ({marks})) < ?"
                " ORDER BY s.finished_at, s.id", (*names, len(names))).fetchall()]


def _signed64(value: int) -> int:
    """An unsigned 64-bit seed as the signed integer both databases store."""
    if not 0 <= value < 2**64:
        raise ValueError(f"seed {value} is not an unsigned 64-bit integer")
    return value - 2**64 if value >= 2**63 else value


def _answered_pairs(c: Any, session_id: str) -> list[tuple[int, int]]:
    """The ``(pair, level)`` answers of a session's calibration wizard, in order."""
    return [(int(r["idx"]), int(r["level"])) for r in c.execute(
        "SELECT idx, level FROM calibration_pairs WHERE session_id = ? AND level IS NOT NULL"
        " ORDER BY idx", (session_id,)).fetchall()]


def _unfinished(c: Any, participant: str, task_spec: dict[str, Any]) -> str | None:
    rows = c.execute(
        "SELECT id, task_json FROM sessions WHERE participant_id = ? AND phase != 'done'"
        " ORDER BY created_at DESC, id DESC", (participant,)).fetchall()
    for r in rows:
        if json.loads(r["task_json"]) == task_spec:
            return str(r["id"])
    return None


def _population(r: Any) -> PopulationRecord:
    return PopulationRecord(
        scope=str(r["scope"]), version=int(r["version"]), created_at=str(r["created_at"]),
        sessions=[str(v) for v in json.loads(r["sessions_json"])],
        models=[str(v) for v in json.loads(r["models_json"])]
        if r.get("models_json") is not None else None, report=json.loads(r["report_json"]))


def _json_or_none(text: str | None) -> Any:
    return None if text is None else json.loads(text)


def _int_or_none(value: Any) -> int | None:
    return None if value is None else int(value)


def _session(r: Any) -> SessionRecord:
    """A ``sessions`` row as its record."""
    return SessionRecord(
        id=str(r["id"]), participant=str(r["participant_id"]), created_at=str(r["created_at"]),
        task=json.loads(r["task_json"]), config=json.loads(r["config_json"]),
        seed=int(r["seed"]), phase=str(r["phase"]), calibration_mode=r["calibration_mode"],
        calibration_source=r["calibration_source"], levels=_json_or_none(r["levels_json"]),
        calibration_report=_json_or_none(r["calibration_report_json"]),
        finished_at=r["finished_at"], result=_json_or_none(r["result_json"]),
        token=str(r["token"]), external=_json_or_none(r["external_json"]),
        consented_at=r["consented_at"], start_key=r["start_key"],
        plan=_json_or_none(r["plan_json"]), step=int(r["step"]),
        ordinal=_int_or_none(r["ordinal"]), study_hash=r["study_hash"],
        study_version=r["study_version"], pilot=bool(r["pilot"]),
        excluded=bool(r["excluded"]))
