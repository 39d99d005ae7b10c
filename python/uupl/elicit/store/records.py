"""The typed records a store returns: what the session layer reads, with every JSON column
decoded and every number in its Python type, so no layer above the store sees SQL, column
names or JSON text."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

#: The phases a session's row may hold.
PHASES = ("calibration-choice", "calibration", "learning", "done")
#: What a query is: one the model learns from, or an attention check.
QUERY_KINDS = ("model", "repeat", "dominated")


@dataclass(frozen=True)
class SessionRecord:
    """One session of one participant."""

    id: str
    participant: str
    created_at: str
    #: The task's :meth:`~uupl.elicit.tasks.ElicitTask.spec`.
    task: dict[str, Any]
    #: The session's configuration (:meth:`~uupl.elicit.session.SessionConfig.to_dict`).
    config: dict[str, Any]
    seed: int
    phase: str
    #: The calibration choice made: ``"run"``, ``"reuse"``, ``"skip"``, or ``None``.
    calibration_mode: str | None
    #: The session whose calibration answers the levels came from.
    calibration_source: str | None
    #: The settled uncertainty factors ``u_1 .. u_4``, once calibration is over.
    levels: list[float] | None
    calibration_report: dict[str, Any] | None
    finished_at: str | None
    result: dict[str, Any] | None
    #: The participant's secret link.
    token: str
    #: External ids of the visit (Prolific's ``PROLIFIC_PID``, ``STUDY_ID``, ``SESSION_ID``).
    external: dict[str, str] | None
    consented_at: str | None
    start_key: str | None

    @property
    def consented(self) -> bool:
        """Whether the participant agreed to the consent text."""
        return self.consented_at is not None


@dataclass(frozen=True)
class SessionSummary:
    """A session in a listing, with its answer counts."""

    id: str
    participant: str
    created_at: str
    phase: str
    finished_at: str | None
    calibration_mode: str | None
    #: The task's name.
    task: str
    token: str
    external: dict[str, str] | None
    levels: list[float] | None
    #: Answers the model learnt from.
    answers: int
    calibration_answers: int

    def as_dict(self) -> dict[str, Any]:
        """The summary as JSON-ready data (the admin page's row)."""
        return {"id": self.id, "participant_id": self.participant,
                "created_at": self.created_at, "phase": self.phase,
                "finished_at": self.finished_at, "calibration_mode": self.calibration_mode,
                "task": self.task, "token": self.token, "external": self.external,
                "levels": self.levels, "answers": self.answers,
                "calibration_answers": self.calibration_answers}


@dataclass(frozen=True)
class CalibrationPair:
    """A pair shown in the calibration wizard, and the level chosen for it."""

    idx: int
    xa: float
    xb: float
    score_a: float
    score_b: float
    #: ``|score_a - score_b|``.
    gap: float
    shown_at: str
    level: int | None
    answered_at: str | None

    def as_dict(self) -> dict[str, Any]:
        """The pair as JSON-ready data."""
        return {"idx": self.idx, "xa": self.xa, "xb": self.xb, "score_a": self.score_a,
                "score_b": self.score_b, "gap": self.gap, "shown_at": self.shown_at,
                "level": self.level, "answered_at": self.answered_at}


@dataclass(frozen=True)
class QueryRecord:
    """A query shown, in model coordinates, and its answer."""

    idx: int
    #: The seed it was drawn with (unsigned 64-bit).
    seed: int
    za: list[float]
    zb: list[float]
    item_a: int | None
    item_b: int | None
    shown_at: str
    #: ``"a"``, ``"b"`` or ``"tie"`` once answered.
    choice: str | None
    level: int | None
    answered_at: str | None
    #: The adaptive rule's variance drop after this answer.
    variance_drop: float | None
    #: One of :data:`QUERY_KINDS`.
    kind: str
    #: For a repeat: the query it asks again.
    check_of: int | None

    @property
    def answered(self) -> bool:
        """Whether it has an answer."""
        return self.choice is not None

    @property
    def learned(self) -> bool:
        """Whether the model learns from it (an answered query of kind ``"model"``)."""
        return self.choice is not None and self.kind == "model"

    def as_dict(self) -> dict[str, Any]:
        """The query as JSON-ready data."""
        return {"idx": self.idx, "seed": self.seed, "za": self.za, "zb": self.zb,
                "item_a": self.item_a, "item_b": self.item_b, "shown_at": self.shown_at,
                "choice": self.choice, "level": self.level, "answered_at": self.answered_at,
                "variance_drop": self.variance_drop, "kind": self.kind,
                "check_of": self.check_of}


@dataclass(frozen=True)
class Calibration:
    """A participant's earlier calibration: the session and its answers."""

    source: str
    gaps: list[float]
    levels: list[int]


__all__ = ["PHASES", "QUERY_KINDS", "Calibration", "CalibrationPair", "QueryRecord",
           "SessionRecord", "SessionSummary"]
