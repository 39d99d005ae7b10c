"""Elicitation with real people: a browser session (``uupl serve``) and a terminal session
(``uupl elicit``) over one shared session logic, with durable records in SQLite or
PostgreSQL (the web app: :mod:`uupl.elicit.app`).

>>> from uupl.elicit import SessionConfig, tasks
>>> SessionConfig(queries=10, calibration="skip").queries
10
>>> tasks.builtin("tabletop").dim
2
"""

from __future__ import annotations

from uupl.elicit import errors, outputs, store, study, tasks
from uupl.elicit.session import (
    LEVEL_NAMES,
    ElicitationSession,
    SessionConfig,
    SessionManager,
)
from uupl.elicit.store import PostgresStore, SqliteStore, Store, open_store
from uupl.elicit.study import Study, load_study

__all__ = [
    "LEVEL_NAMES",
    "ElicitationSession",
    "SessionConfig",
    "SessionManager",
    "PostgresStore",
    "SqliteStore",
    "Store",
    "Study",
    "errors",
    "load_study",
    "open_store",
    "outputs",
    "store",
    "study",
    "tasks",
]
