"""The embedded engine: one SQLite database (WAL mode) in a data folder."""

from __future__ import annotations

import queue
import sqlite3
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from uupl.elicit.errors import SchemaError
from uupl.elicit.store.base import SCHEMA_VERSION, Store, schema_statement

#: File name of the SQLite database inside the data folder.
DB_NAME = "uupl.sqlite3"
#: Idle SQLite connections a store keeps open.
SQLITE_POOL = 16


def _dict_row(cursor: sqlite3.Cursor, row: tuple[Any, ...]) -> dict[str, Any]:
    return {d[0]: v for d, v in zip(cursor.description, row, strict=True)}


class SqliteStore(Store):
    """The embedded default: one SQLite database (WAL mode) in a data folder, created on
    first use. Every write runs in its own ``BEGIN IMMEDIATE`` transaction with
    ``synchronous=FULL``; connections wait up to 30 s for a busy database, so several
    threads or processes may share one folder."""

    def __init__(self, data_dir: str | Path) -> None:
        super().__init__()
        self._pool: queue.LifoQueue[sqlite3.Connection] = queue.LifoQueue(SQLITE_POOL)
        self._write_lock = threading.Lock()
        self.data_dir = Path(data_dir).resolve()
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.data_dir / DB_NAME
        with self.connect() as c:
            mode = c.execute("PRAGMA journal_mode=WAL").fetchone()["journal_mode"]
            if str(mode).lower() != "wal":
                raise SchemaError(f"{self.path}: SQLite refused WAL mode ({mode})")
        self._migrate()

    def describe(self) -> str:
        """The database file."""
        return str(self.path)

    def _migrate(self) -> None:
        """Creates the tables of a new database, or brings an older one to
        :data:`SCHEMA_VERSION` (see :mod:`.base`), in one transaction. Foreign keys are
        off on this connection meanwhile: version 4 rebuilds ``sessions`` (SQLite cannot
        change a CHECK in place), and the rows that refer to it must not be touched;
        version 6 rebuilds ``populations`` (its ``models_json`` may be NULL). The
        references are checked before the commit (version 7's ``model_part`` columns
        name ``model_parts``)."""
        with self._write_lock, self.connect() as c:
            c.execute("PRAGMA foreign_keys=OFF")
            c.execute("BEGIN IMMEDIATE")
            try:
                self._migrate_in(c)
                broken = c.execute("PRAGMA foreign_key_check").fetchall()
                if broken:
                    raise SchemaError(f"{self.path}: migrating would break {len(broken)} "
                                      "references; the database is left as it was")
                c.execute("COMMIT")
            finally:
                if c.in_transaction:
                    c.execute("ROLLBACK")
                c.execute("PRAGMA foreign_keys=ON")

    def _migrate_in(self, c: sqlite3.Connection) -> None:
        version = int(c.execute("PRAGMA user_version").fetchone()["user_version"])
        self._check_version(version)
        if version == SCHEMA_VERSION:
            return
        old = c.execute("SELECT sql FROM sqlite_master WHERE type = 'table' AND "
                        "name = 'queries'").fetchone()
        if old is not None and "'tie'" not in str(old["sql"]):
            # version 1: rebuild `queries` with the wider CHECK, copying every row
            c.execute("ALTER TABLE queries RENAME TO queries_v1")
            c.execute(schema_statement("queries"))
            cols = ("session_id, idx, seed, za_json, zb_json, item_a, item_b, shown_at,"
                    " choice, level, answered_at, variance_drop")
            c.execute(f"INSERT INTO queries ({cols}) SELECT {cols} FROM queries_v1")
            c.execute("DROP TABLE queries_v1")
        if old is not None and version < 4:  # version 2 (or 1): the version-3 columns
            _add_columns(c, "sessions", ("token TEXT", "external_json TEXT",
                                         "consented_at TEXT", "start_key TEXT"))
            _add_columns(c, "queries", (
                "kind TEXT NOT NULL DEFAULT 'model' CHECK (kind IN ('model', 'repeat',"
                " 'dominated'))",
                "check_of INTEGER"))
            # version 3: the version-4 columns, and `sessions` with its wider CHECK
            _add_columns(c, "queries", ("trial INTEGER NOT NULL DEFAULT 0",
                                        "performed_a_at TEXT", "performed_b_at TEXT",
                                        "replays INTEGER NOT NULL DEFAULT 0"))
            _add_columns(c, "snapshots", ("trial INTEGER NOT NULL DEFAULT 0",))
            _rebuild(c, "sessions")
        populations = _has_table(c, "populations")
        if old is not None and version < 6:  # version 5: when options were watched
            _add_columns(c, "queries", ("watched_a_at TEXT", "watched_b_at TEXT"))
        if populations and version < 6:  # version 5: `models_json` may be NULL now
            _rebuild(c, "populations")
        if old is not None and version < 7:  # version 6: a model's prior stored once
            c.execute(schema_statement("model_parts"))
            _add_columns(c, "snapshots", ("model_part TEXT REFERENCES model_parts(digest)",))
            if _has_table(c, "trials"):
                _add_columns(c, "trials", ("model_part TEXT REFERENCES model_parts(digest)",))
        self._create(c)
        if version < 6:  # each snapshot's models stored once per session
            self._move_population_models(c)
        if version < 7:  # each snapshot's and trial's prior stored once
            self._pack_models(c)
        c.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")

    @contextmanager
    def connect(self) -> Iterator[sqlite3.Connection]:
        """A connection in autocommit mode (transactions are explicit), from a pool: one
        is opened only when every pooled one is in use, and at most
        :data:`SQLITE_POOL` idle ones are kept (the rest are closed)."""
        try:
            c = self._pool.get_nowait()
        except queue.Empty:
            c = sqlite3.connect(self.path, timeout=30.0, isolation_level=None,
                                check_same_thread=False)
            c.row_factory = _dict_row
            c.execute("PRAGMA foreign_keys=ON")
            c.execute("PRAGMA synchronous=FULL")
        try:
            yield c
        finally:
            if c.in_transaction:  # never hand on a connection inside a transaction
                c.rollback()
            try:
                self._pool.put_nowait(c)
            except queue.Full:
                c.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """A write transaction (``BEGIN IMMEDIATE``), committed on success. The threads of
        one process queue for it on a lock, in order, rather than in SQLite's busy
        handler, whose sleeps grow while it waits."""
        with self._write_lock, self.connect() as c:
            c.execute("BEGIN IMMEDIATE")
            try:
                yield c
                c.execute("COMMIT")
            except BaseException:
                if c.in_transaction:
                    c.execute("ROLLBACK")
                raise

    def close(self) -> None:
        """Closes the pooled connections (the next use opens new ones)."""
        while True:
            try:
                self._pool.get_nowait().close()
            except queue.Empty:
                return


def _rebuild(c: sqlite3.Connection, table: str) -> None:
    """``table`` made again from :data:`SCHEMA` (SQLite's way to change a constraint),
    with every row and every column both versions have."""
    have = [r["name"] for r in c.execute(f"PRAGMA table_info({table})").fetchall()]
    c.execute(schema_statement(table).replace(f"EXISTS {table} (", f"EXISTS {table}_new ("))
    want = {r["name"] for r in c.execute(f"PRAGMA table_info({table}_new)").fetchall()}
    cols = ", ".join(n for n in have if n in want)
    c.execute(f"INSERT INTO {table}_new ({cols}) SELECT {cols} FROM {table}")
    c.execute(f"DROP TABLE {table}")
    c.execute(f"ALTER TABLE {table}_new RENAME TO {table}")


def _has_table(c: sqlite3.Connection, table: str) -> bool:
    return c.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' AND name = ?",
                     (table,)).fetchone() is not None


def _add_columns(c: sqlite3.Connection, table: str, columns: tuple[str, ...]) -> None:
    have = {r["name"] for r in c.execute(f"PRAGMA table_info({table})").fetchall()}
    for col in columns:
        if col.split()[0] not in have:
            c.execute(f"ALTER TABLE {table} ADD COLUMN {col}")
