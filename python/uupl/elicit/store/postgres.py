"""The shared engine: a study's records in PostgreSQL (psycopg 3, a pool of
connections), so several workers, on one machine or several, share one study."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from uupl.elicit.errors import ElicitError
from uupl.elicit.store.base import SCHEMA_VERSION, Store, schema_statement
from uupl.elicit.store.records import PHASES


class _PgConnection:
    """A psycopg connection that takes ``?`` placeholders, as the shared SQL is written."""

    def __init__(self, conn: Any) -> None:
        self.conn = conn

    def execute(self, sql: str, args: tuple[Any, ...] = ()) -> Any:
        return self.conn.execute(sql.replace("?", "%s"), args)


class PostgresStore(Store):
    """A study's records in PostgreSQL (psycopg 3, a pool of connections), so several
    workers, on one machine or several, share one study.

    ``dsn`` is a libpq connection string or URL (``postgresql://user@host:port/db``). The
    schema is created on first use, and its version is checked in ``meta``; output files
    are stored in the database, and also written under ``data_dir`` if one is given.
    Sessions of one participant are created under a transaction-scoped advisory lock.
    """

    blob_type = "BYTEA"
    _for_update = " FOR UPDATE"

    def __init__(self, dsn: str, data_dir: str | Path | None = None,
                 max_connections: int = 8) -> None:
        try:
            import psycopg
            from psycopg.rows import dict_row
            from psycopg_pool import ConnectionPool
        except ImportError as e:
            raise ElicitError("PostgreSQL needs psycopg 3 and psycopg-pool: pip install "
                              "'uupl[postgres]'") from e
        super().__init__()
        self.dsn = dsn
        self.data_dir = None if data_dir is None else Path(data_dir).resolve()
        try:
            info = psycopg.conninfo.conninfo_to_dict(dsn)
        except psycopg.ProgrammingError as e:
            raise ElicitError(f"--database: not a PostgreSQL connection string ({e})") from None
        self._where = (f"postgresql://{info.get('host', 'localhost')}:{info.get('port', 5432)}"
                       f"/{info.get('dbname', '')}")
        self._pool = ConnectionPool(dsn, min_size=1, max_size=max_connections, open=False,
                                    kwargs={"row_factory": dict_row, "autocommit": True})
        try:
            self._pool.open(wait=True, timeout=10.0)
        except psycopg.Error as e:  # psycopg_pool.PoolTimeout is one too
            self._pool.close()
            raise ElicitError(f"cannot connect to {self._where}: {e}") from None
        self._migrate()

    def describe(self) -> str:
        """The server and database (no user or password)."""
        return self._where

    def close(self) -> None:
        """Closes the pool."""
        self._pool.close()

    def _migrate(self) -> None:
        with self.transaction() as c:
            c.execute("SELECT pg_advisory_xact_lock(727110)")  # one migrating worker
            exists = c.execute("SELECT to_regclass('meta') IS NOT NULL AS t").fetchone()["t"]
            version = SCHEMA_VERSION
            if exists:
                row = c.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
                version = int(row["value"]) if row else 0
                self._check_version(version)
            if exists and version < 4:  # version 3 (the first on PostgreSQL): add version 4
                for table, col in (("sessions", "plan_json TEXT"),
                                   ("sessions", "step INTEGER NOT NULL DEFAULT 0"),
                                   ("sessions", "ordinal INTEGER"),
                                   ("sessions", "study_hash TEXT"),
                                   ("sessions", "study_version TEXT"),
                                   ("sessions", "pilot INTEGER NOT NULL DEFAULT 0"),
                                   ("sessions", "excluded INTEGER NOT NULL DEFAULT 0"),
                                   ("queries", "trial INTEGER NOT NULL DEFAULT 0"),
                                   ("queries", "performed_a_at TEXT"),
                                   ("queries", "performed_b_at TEXT"),
                                   ("queries", "replays INTEGER NOT NULL DEFAULT 0"),
                                   ("snapshots", "trial INTEGER NOT NULL DEFAULT 0")):
                    c.execute(f"ALTER TABLE {table} ADD COLUMN IF NOT EXISTS {col}")
                c.execute("ALTER TABLE sessions DROP CONSTRAINT IF EXISTS sessions_phase_check")
                c.execute("ALTER TABLE sessions ADD CONSTRAINT sessions_phase_check CHECK"
                          f" (phase IN {PHASES!r})")
            if exists and version < 6:  # version 5: `models_json` may be NULL now,
                # and when the page reported each query's options watched
                c.execute("ALTER TABLE queries ADD COLUMN IF NOT EXISTS watched_a_at TEXT")
                c.execute("ALTER TABLE queries ADD COLUMN IF NOT EXISTS watched_b_at TEXT")
                c.execute("ALTER TABLE IF EXISTS populations ALTER COLUMN models_json"
                          " DROP NOT NULL")
            if exists and version < 7:  # version 6: a model's prior stored once
                c.execute(schema_statement("model_parts"))
                for table in ("snapshots", "trials"):  # `trials` is new in version 4
                    c.execute(f"ALTER TABLE IF EXISTS {table} ADD COLUMN IF NOT EXISTS"
                              " model_part TEXT REFERENCES model_parts(digest)")
            self._create(c)
            if exists and version < 6:  # each snapshot's models stored once per session
                self._move_population_models(c)
            if exists and version < 7:  # each snapshot's and trial's prior stored once
                self._pack_models(c)

    @contextmanager
    def connect(self) -> Iterator[_PgConnection]:
        """A pooled connection in autocommit mode."""
        with self._pool.connection() as conn:
            yield _PgConnection(conn)

    @contextmanager
    def transaction(self) -> Iterator[_PgConnection]:
        """A transaction on a pooled connection, committed on success."""
        with self._pool.connection() as conn, conn.transaction():
            yield _PgConnection(conn)

    @contextmanager
    def write(self) -> Iterator[_PgConnection]:
        """A pooled connection in autocommit mode: each statement commits by itself."""
        with self.connect() as c:
            yield c

    def _lock_participant(self, c: Any, participant: str) -> None:
        c.execute("SELECT pg_advisory_xact_lock(hashtext(?))", (participant,))

    def _lock_study(self, c: Any) -> None:
        c.execute("SELECT pg_advisory_xact_lock(727112)")  # one new planned session at a time
