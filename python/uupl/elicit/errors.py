"""Errors of the elicitation layers: what went wrong, in the study's own words.

Each carries a short machine-readable ``code`` (the web server sends it back as
``{"error": {"code": ..., "message": ...}}``; the terminal prints the message). These are
domain errors: none knows HTTP. Only the web app (:mod:`uupl.elicit.app`) maps them to
status codes, in one table. All derive from :class:`uupl.InvalidInputError`, so from
:class:`ValueError`.
"""

from __future__ import annotations

from uupl.errors import InvalidInputError


class ElicitError(InvalidInputError):
    """Base class: a request or configuration the elicitation app cannot accept."""

    code: str = "bad_request"


class BadRequestError(ElicitError):
    """A request is malformed: not JSON, a missing or mistyped field."""

    code = "bad_request"


class InvalidAnswerError(ElicitError):
    """An answer's choice or level is not one of the allowed values."""

    code = "invalid_answer"


class UnknownSessionError(ElicitError):
    """No session has this id (or the id is not a valid session id)."""

    code = "unknown_session"


class NotFoundError(ElicitError):
    """No such page, file or item image."""

    code = "not_found"


class QueryNotAskedError(ElicitError):
    """An answer names a query (or calibration pair) that is not the one pending."""

    code = "query_not_asked"


class AlreadyAnsweredError(ElicitError):
    """A second answer to a query (or calibration pair) that already has one."""

    code = "already_answered"


class SessionExistsError(ElicitError):
    """A participant who already has an unfinished session asks for a new one by id."""

    code = "session_exists"


class WrongPhaseError(ElicitError):
    """The request does not fit the session's phase (e.g. a query answer during calibration)."""

    code = "wrong_phase"


class ConsentRequiredError(ElicitError):
    """An answer before the participant agreed to the study's consent text."""

    code = "consent_required"


class RobotPendingError(ElicitError):
    """An answer before the robot performed both options of the query."""

    code = "robot_pending"


class RobotOrderError(ElicitError):
    """A robot's report of option B before it reported option A of the query (the page
    shows A first)."""

    code = "robot_order"


class NotWatchedError(ElicitError):
    """An answer before the page reported both options of the query watched to the end
    (a study whose stimulus has ``must_watch``)."""

    code = "not_watched"


class EnrollmentError(ElicitError):
    """A new session the study's enrolment does not allow."""

    code = "enrollment"


class MapHiddenError(ElicitError):
    """The learned map, when the study does not show it."""

    code = "map_hidden"


class SchemaError(ElicitError):
    """A database this uupl cannot open: written by a newer version, or not ours."""

    code = "schema"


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
    "ConsentRequiredError",
    "ElicitError",
    "EnrollmentError",
    "MapHiddenError",
    "SchemaError",
    "SessionExistsError",
    "InvalidAnswerError",
    "NotFoundError",
    "NotWatchedError",
    "QueryNotAskedError",
    "RobotOrderError",
    "RobotPendingError",
    "TaskFileError",
    "UnknownSessionError",
    "WrongPhaseError",
]
