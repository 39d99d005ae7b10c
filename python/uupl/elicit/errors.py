"""Errors of the elicitation app.

Each carries the HTTP status and a short machine-readable ``code`` the web server sends
back (as ``{"error": {"code": ..., "message": ...}}``); the terminal prints the message.
All derive from :class:`uupl.InvalidInputError`, so from :class:`ValueError`.
"""

from __future__ import annotations

from uupl.errors import InvalidInputError


class ElicitError(InvalidInputError):
    """Base class: a request or configuration the elicitation app cannot accept."""

    status: int = 400
    code: str = "bad_request"


class BadRequestError(ElicitError):
    """A request is malformed: not JSON, a missing or mistyped field."""

    code = "bad_request"


class InvalidAnswerError(ElicitError):
    """An answer's choice or level is not one of the allowed values."""

    code = "invalid_answer"


class UnknownSessionError(ElicitError):
    """No session has this id (or the id is not a valid session id)."""

    status = 404
    code = "unknown_session"


class NotFoundError(ElicitError):
    """No such page, file or item image."""

    status = 404
    code = "not_found"


class QueryNotAskedError(ElicitError):
    """An answer names a query (or calibration pair) that is not the one pending."""

    status = 409
    code = "query_not_asked"


class AlreadyAnsweredError(ElicitError):
    """A second answer to a query (or calibration pair) that already has one."""

    status = 409
    code = "already_answered"


class SessionExistsError(ElicitError):
    """A participant who already has an unfinished session asks for a new one by id."""

    status = 409
    code = "session_exists"


class WrongPhaseError(ElicitError):
    """The request does not fit the session's phase (e.g. a query answer during calibration)."""

    status = 409
    code = "wrong_phase"


class TaskFileError(ElicitError):
    """A task file (CSV of items) is malformed; names the file, line and column."""

    code = "task_file"

    def __init__(self, path: str, line: int, column: str | int | None, reason: str) -> None:
        where = f"{path}, line {line}"
        if column is not None:
            where += f", column {column}"
        super().__init__(f"{where}: {reason}")
        self.path = path
        self.line = line
        self.column = column
        self.reason = reason


__all__ = [
    "AlreadyAnsweredError",
    "BadRequestError",
    "ElicitError",
    "InvalidAnswerError",
    "NotFoundError",
    "QueryNotAskedError",
    "TaskFileError",
    "UnknownSessionError",
    "WrongPhaseError",
]
