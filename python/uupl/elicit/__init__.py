"""Elicitation with real people: a browser session (``uupl serve``) and a terminal session
(``uupl elicit``) over one shared session logic, with durable SQLite records.

>>> from uupl.elicit import SessionConfig, tasks
>>> SessionConfig(queries=10, calibration="skip").queries
10
>>> tasks.builtin("tabletop").dim
2
"""

from __future__ import annotations

from uupl.elicit import errors, outputs, store, tasks
from uupl.elicit.session import (
    LEVEL_NAMES,
    ElicitationSession,
    SessionConfig,
    SessionManager,
)
from uupl.elicit.store import Store

__all__ = [
    "LEVEL_NAMES",
    "ElicitationSession",
    "SessionConfig",
    "SessionManager",
    "Store",
    "errors",
    "outputs",
    "store",
    "tasks",
]
