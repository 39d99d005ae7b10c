"""The typed records a store returns: what the session layer reads, with every JSON column
decoded and every number in its Python type, so no layer above the store sees SQL, column
names or JSON text."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

#: The phases a session's row may hold.
PHASES = ("calibration-choice", "calibration", "learning", "questions", "done", "declined")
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
    #: The study's steps for this participant (:mod:`uupl.elicit.plan`), or ``None`` for
    #: a session of one trial.
    plan: list[dict[str, Any]] | None = None
    #: The step of :attr:`plan` the participant is on.
    step: int = 0
    #: The session's place among the study's sessions (its counterbalancing row).
    ordinal: int | None = None
    #: The SHA-256 of the study file the session was started under, and its version.
    study_hash: str | None = None
    study_version: str | None = None
    #: A dry run or try-out: left out of exports and reports by default.
    pilot: bool = False
    #: Left out of exports and reports by the experimenter.
    excluded: bool = False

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
    #: The step the participant is on, and how many the plan has (1 for one trial).
    step: int = 0
    steps: int = 1
    study_version: str | None = None
    pilot: bool = False
    excluded: bool = False

    def as_dict(self) -> dict[str, Any]:
        """The summary as JSON-ready data (the admin page's row)."""
        return {"id": self.id, "participant_id": self.participant,
                "created_at": self.created_at, "phase": self.phase,
                "finished_at": self.finished_at, "calibration_mode": self.calibration_mode,
                "task": self.task, "token": self.token, "external": self.external,
                "levels": self.levels, "answers": self.answers,
                "calibration_answers": self.calibration_answers, "step": self.step,
                "steps": self.steps, "study_version": self.study_version,
                "pilot": self.pilot, "excluded": self.excluded}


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
    #: The trial it belongs to (``0`` in a session of one trial).
    trial: int = 0
    #: When a robot performed option A and option B (``None``: not yet, or a replay
    #: was asked for since).
    performed_a_at: str | None = None
    performed_b_at: str | None = None
    #: How often the participant asked to see both options again.
    replays: int = 0
    #: When the page reported option A and option B watched to the end (a study whose
    #: stimulus has ``must_watch``; ``None``: not yet).
    watched_a_at: str | None = None
    watched_b_at: str | None = None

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
                "check_of": self.check_of, "trial": self.trial,
                "performed_a_at": self.performed_a_at, "performed_b_at": self.performed_b_at,
                "replays": self.replays}


@dataclass(frozen=True)
class TrialRecord:
    """One trial of a session: one condition's model, from its start to its result."""

    #: Its place among the session's trials, from 0.
    trial: int
    #: The plan step it is.
    step: int
    condition: str
    #: Which run of its condition it is, from 0.
    repetition: int
    seed: int
    started_at: str
    finished_at: str | None
    #: What the trial learnt (:meth:`~uupl.elicit.session.ElicitationSession.result`).
    result: dict[str, Any] | None
    #: The trial's final model (:meth:`uupl.PreferenceModel.to_json`).
    model_json: str | None

    def as_dict(self) -> dict[str, Any]:
        """The trial as JSON-ready data (without the model)."""
        return {"trial": self.trial, "step": self.step, "condition": self.condition,
                "repetition": self.repetition, "seed": self.seed,
                "started_at": self.started_at, "finished_at": self.finished_at,
                "result": self.result}


@dataclass(frozen=True)
class ResponseRecord:
    """A participant's answer to one question of a questions page."""

    step: int
    question: str
    #: A number, a string, or ``None`` for an optional question left blank.
    value: Any
    answered_at: str

    def as_dict(self) -> dict[str, Any]:
        """The response as JSON-ready data."""
        return {"step": self.step, "question": self.question, "value": self.value,
                "answered_at": self.answered_at}


@dataclass(frozen=True)
class Calibration:
    """A participant's earlier calibration: the session and its answers."""

    source: str
    gaps: list[float]
    levels: list[int]


__all__ = ["PHASES", "QUERY_KINDS", "Calibration", "CalibrationPair", "QueryRecord",
           "ResponseRecord", "SessionRecord", "SessionSummary", "TrialRecord"]


@dataclass(frozen=True)
class PopulationRecord:
    """One stored population snapshot: the finished sessions a population prior was
    fitted from, their cold models, and what the fit found. Every worker that gives a
    new session this snapshot rebuilds the same :class:`uupl.Population` from it."""

    #: The condition whose trials it serves (``""``: a study of one trial per session).
    scope: str
    #: 1, 2, ... in the order they were built; never changed once stored.
    version: int
    created_at: str
    #: The sessions it was fitted from, in the fit's order.
    sessions: list[str]
    #: Each session's cold model (:meth:`uupl.PreferenceModel.to_json`), in that order
    #: (``None`` when read without them); stored once per session and scope
    #: (:meth:`~uupl.elicit.store.Store.population_models`), not in each snapshot.
    models: list[str] | None
    #: :attr:`uupl.Population.report` (arrays as lists).
    report: dict[str, Any]
