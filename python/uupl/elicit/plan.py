"""A study of several conditions: what each participant does, step by step.

A study file with ``[[conditions]]`` runs every condition ``[design] trials`` times within
each participant, each run (a *trial*) its own model with its own seed, in an order the
design decides, with questions pages between them. :func:`make_plan` turns the design into
one participant's *plan*: a list of steps, stored with the session when it starts (so a
session keeps its plan whatever happens to the study file later), each either

- ``{"kind": "trial", "trial": t, "condition": name, "repetition": r, "answers": ...,
  "levels": ..., "config": {...}, "conditions": [...]}``: trial ``t`` (from 0, its
  position among the participant's trials), the ``r``-th run of its condition, with the
  condition's whole session configuration (and every condition's name, in the file's
  order); or
- ``{"kind": "questions", "when": ..., "trial": t | None, "condition": name | None,
  "questions": [...]}``: a page of questions, after trial ``t`` for ``after_trial`` and
  ``after_condition`` pages.

Orders: ``fixed`` (the file's order in every block), ``random`` (a permutation per block,
from the study's seed, the participant's place and the block) and ``counterbalanced``
(the default): a balanced Latin square (Williams design) over participants, so across
every ``n`` participants (``2n`` for an odd number of conditions) each condition comes in
each position equally often and follows every other condition equally often. Participant
``k`` (the ``k``-th session started under the study file, from 0) takes row ``k`` in the
first block and row ``k + b`` in block ``b``. Participants never see condition names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uupl.elicit.errors import ElicitError, InvalidAnswerError

#: How a condition's answers are given: a choice and a level, or a choice alone (the
#: no-uncertainty baseline: flat levels, no GMM scaling).
ANSWERS = ("levels", "binary")
#: Where a ``levels`` condition's levels come from.
LEVEL_SOURCES = ("calibrated", "designed")
#: The orders of :func:`make_plan`.
ORDERS = ("counterbalanced", "random", "fixed")
#: When a questions page is shown.
WHEN = ("start", "after_trial", "after_condition", "end")
#: The kinds of question.
QUESTION_KINDS = ("scale", "likert", "choice", "text", "number")
#: The default options of a ``likert`` question.
LIKERT = ("Strongly disagree", "Disagree", "Neither agree nor disagree", "Agree",
          "Strongly agree")
#: The longest answer a ``text`` question takes by default.
TEXT_MAX = 2000


def finite_number(value: float) -> bool:
    """Whether a JSON number is finite; an integer too large for a float (JSON has no
    limit on digits) is not."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


@dataclass(frozen=True)
class Condition:
    """One condition: its name (never shown), how answers are given, where the levels
    come from, and the session options it sets (``(key, value)`` pairs of
    :class:`~uupl.elicit.session.SessionConfig` fields)."""

    name: str
    answers: str = "levels"
    levels: str = "calibrated"
    options: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.answers not in ANSWERS:
            raise ElicitError(f"condition {self.name!r}: answers must be one of "
                              f"{', '.join(ANSWERS)}, got {self.answers!r}")
        if self.levels not in LEVEL_SOURCES:
            raise ElicitError(f"condition {self.name!r}: levels must be one of "
                              f"{', '.join(LEVEL_SOURCES)}, got {self.levels!r}")

    @property
    def calibrated(self) -> bool:
        """Whether its trials use the participant's calibrated levels."""
        return self.answers == "levels" and self.levels == "calibrated"


@dataclass(frozen=True)
class Question:
    """One question of a questions page (see :data:`QUESTION_KINDS`)."""

    id: str
    text: str
    kind: str = "scale"
    when: str = "after_trial"
    required: bool = True
    #: ``scale``: the ends (the paper's 1-10 by default); ``number``: optional bounds.
    min: float | None = None
    max: float | None = None
    #: ``scale``: the words at its two ends.
    labels: tuple[str, ...] = ()
    #: ``choice`` and ``likert``: the options (``likert`` defaults to :data:`LIKERT`).
    options: tuple[str, ...] = ()
    #: ``number``: whether only whole numbers are accepted.
    integer: bool = False
    #: ``text``: the longest answer taken.
    max_length: int = TEXT_MAX
    #: ``"learned"``: the just-finished trial's learned function is shown beside it;
    #: ``"trajectory"``: with the robot's path planned from it (2-D box tasks, e.g. the
    #: tabletop: :mod:`uupl.elicit.trajectory`).
    show: str = ""

    def __post_init__(self) -> None:
        where = f"question {self.id!r}"
        if self.kind not in QUESTION_KINDS:
            raise ElicitError(f"{where}: kind must be one of {', '.join(QUESTION_KINDS)}, "
                              f"got {self.kind!r}")
        if self.when not in WHEN:
            raise ElicitError(f"{where}: when must be one of {', '.join(WHEN)}, got "
                              f"{self.when!r}")
        if self.show not in ("", "learned", "trajectory"):
            raise ElicitError(f"{where}: show must be 'learned', 'trajectory' or left out, "
                              f"got {self.show!r}")
        if self.show and self.when not in ("after_trial", "after_condition"):
            raise ElicitError(f"{where}: show = {self.show!r} needs a page after a trial "
                              f"(when = 'after_trial' or 'after_condition')")
        if not self.text.strip():
            raise ElicitError(f"{where}: text is empty")
        for key in ("min", "max"):
            v = getattr(self, key)
            if v is not None and not finite_number(v):
                raise ElicitError(f"{where}: {key} must be a finite number, got {v!r}")
        if self.kind == "scale":
            lo = 1.0 if self.min is None else self.min
            hi = 10.0 if self.max is None else self.max
            if lo != int(lo) or hi != int(hi) or not lo < hi or hi - lo > 100:
                raise ElicitError(f"{where}: a scale runs between two whole numbers "
                                  f"min < max at most 100 apart, got {lo} and {hi}")
            object.__setattr__(self, "min", lo)
            object.__setattr__(self, "max", hi)
            if len(self.labels) not in (0, 2):
                raise ElicitError(f"{where}: labels are the words at the scale's two ends "
                                  f"(two strings), got {list(self.labels)}")
        elif self.kind in ("choice", "likert"):
            options = self.options or (LIKERT if self.kind == "likert" else ())
            if len(options) < 2 or len(set(options)) != len(options) or not all(
                    isinstance(o, str) and o.strip() for o in options):
                raise ElicitError(f"{where}: options must be at least two distinct, "
                                  f"non-empty strings, got {list(options)}")
            object.__setattr__(self, "options", tuple(options))
        elif self.kind == "number":
            if (self.min is not None and self.max is not None) and not self.min <= self.max:
                raise ElicitError(f"{where}: min must not exceed max, got {self.min} and "
                                  f"{self.max}")
        elif self.kind == "text" and not 1 <= self.max_length <= 100_000:
            raise ElicitError(f"{where}: max_length must be in 1..100000, got "
                              f"{self.max_length}")

    def public(self) -> dict[str, Any]:
        """The question as the page shows it (and as the plan stores it)."""
        out: dict[str, Any] = {"id": self.id, "text": self.text, "kind": self.kind,
                               "required": self.required}
        if self.kind in ("scale", "number"):
            out.update(min=self.min, max=self.max)
        if self.kind == "scale":
            out["labels"] = list(self.labels)
        if self.kind in ("choice", "likert"):
            out["options"] = list(self.options)
        if self.kind == "number":
            out["integer"] = self.integer
        if self.kind == "text":
            out["max_length"] = self.max_length
        if self.show:
            out["show"] = self.show
        return out


def check_response(q: dict[str, Any], value: object) -> Any:
    """``value`` as stored for question ``q`` (a :meth:`Question.public` dict): a number
    for ``scale`` and ``number``, the option for ``choice`` and ``likert``, the text for
    ``text``; ``None`` for an optional question left blank. Anything else raises
    :class:`InvalidAnswerError` naming the question."""
    qid, kind = q["id"], q["kind"]
    if value is None or value == "":
        if q["required"]:
            raise InvalidAnswerError(f"question {qid!r} needs an answer")
        return None
    if kind in ("scale", "number"):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                not finite_number(value):
            raise InvalidAnswerError(f"question {qid!r} takes a number, got "
                                     f"{str(value)[:40]!r}")
        if kind == "scale" or q.get("integer"):
            if value != int(value):
                raise InvalidAnswerError(f"question {qid!r} takes a whole number, got "
                                         f"{value!r}")
            value = int(value)
        lo, hi = q.get("min"), q.get("max")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise InvalidAnswerError(f"question {qid!r} takes a number in {lo}..{hi}, got "
                                     f"{value!r}")
        return value
    if not isinstance(value, str):
        raise InvalidAnswerError(f"question {qid!r} takes text, got {type(value).__name__}")
    if kind in ("choice", "likert"):
        if value not in q["options"]:
            raise InvalidAnswerError(f"question {qid!r}: {value[:40]!r} is not one of its "
                                     "options")
        return value
    try:  # a lone surrogate (a terminal's undecodable byte, "\\udcff") is no text
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise InvalidAnswerError(f"question {qid!r}: the answer is not valid text (an "
                                 "undecodable byte or a lone surrogate)") from None
    if len(value) > int(q["max_length"]):
        raise InvalidAnswerError(f"question {qid!r} takes at most {q['max_length']} "
                                 "characters")
    return value


def check_responses(questions: list[dict[str, Any]], values: object) -> dict[str, Any]:
    """The answers to a whole page, each checked (:func:`check_response`); the page's
    questions only, each once."""
    if not isinstance(values, dict):
        raise InvalidAnswerError("answers must map each question's id to its answer")
    known = {q["id"] for q in questions}
    extra = sorted(str(k)[:40] for k in values if k not in known)
    if extra:
        raise InvalidAnswerError(f"no question {extra[0]!r} on this page")
    return {q["id"]: check_response(q, values.get(q["id"])) for q in questions}


@dataclass(frozen=True)
class Design:
    """The conditions of a study, how often and in which order each participant meets
    them, and its questions."""

    conditions: tuple[Condition, ...]
    trials: int = 1
    order: str = "counterbalanced"
    questions: tuple[Question, ...] = field(default=())

    def __post_init__(self) -> None:
        if not self.conditions:
            raise ElicitError("a design needs at least one condition")
        names = [c.name for c in self.conditions]
        if len(set(names)) != len(names):
            raise ElicitError(f"condition names must be distinct, got {names}")
        if not 1 <= self.trials <= 100:
            raise ElicitError(f"design.trials must be in 1..100, got {self.trials}")
        if self.order not in ORDERS:
            raise ElicitError(f"design.order must be one of {', '.join(ORDERS)}, got "
                              f"{self.order!r}")
        ids = [q.id for q in self.questions]
        if len(set(ids)) != len(ids):
            raise ElicitError(f"question ids must be distinct, got {ids}")

    @property
    def needs_calibration(self) -> bool:
        """Whether some condition uses the participant's calibrated levels."""
        return any(c.calibrated for c in self.conditions)


def williams(n: int) -> list[list[int]]:
    """The rows of a balanced Latin square of ``n`` conditions (Williams, 1949): ``n``
    rows for even ``n``, ``2n`` (each row and its reverse) for odd ``n``. Every condition
    takes every position equally often, and follows every other one equally often."""
    if n < 1:
        raise ElicitError("a Latin square needs at least one condition")
    first, lo, hi = [0], 1, n - 1
    while len(first) < n:
        first.append(lo)
        lo += 1
        if len(first) < n:
            first.append(hi)
            hi -= 1
    rows = [[(c + r) % n for c in first] for r in range(n)]
    if n % 2 == 1:
        rows += [row[::-1] for row in rows]
    return rows


def block_orders(design: Design, ordinal: int, seed: int) -> list[list[int]]:
    """The order of the conditions (their indices) in each block of participant
    ``ordinal``'s trials."""
    n = len(design.conditions)
    if design.order == "fixed":
        return [list(range(n)) for _ in range(design.trials)]
    if design.order == "random":
        rng = np.random.default_rng([seed, ordinal, 727])
        return [[int(k) for k in rng.permutation(n)] for _ in range(design.trials)]
    rows = williams(n)
    return [rows[(ordinal + b) % len(rows)] for b in range(design.trials)]


def make_plan(design: Design, ordinal: int, seed: int,
              configs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Participant ``ordinal``'s steps (see the module's docstring); ``configs`` holds
    each condition's whole session configuration."""
    by_when: dict[str, list[dict[str, Any]]] = {w: [] for w in WHEN}
    for q in design.questions:
        by_when[q.when].append(q.public())

    def page(when: str, trial: int | None, condition: str | None) -> dict[str, Any]:
        return {"kind": "questions", "when": when, "trial": trial, "condition": condition,
                "questions": by_when[when]}

    steps: list[dict[str, Any]] = []
    if by_when["start"]:
        steps.append(page("start", None, None))
    t = 0
    for b, order in enumerate(block_orders(design, ordinal, seed)):
        for k in order:
            c = design.conditions[k]
            steps.append({"kind": "trial", "trial": t, "condition": c.name, "repetition": b,
                          "answers": c.answers, "levels": c.levels,
                          "config": configs[c.name],
                          "conditions": [x.name for x in design.conditions]})
            if by_when["after_trial"]:
                steps.append(page("after_trial", t, c.name))
            if b == design.trials - 1 and by_when["after_condition"]:
                steps.append(page("after_condition", t, c.name))
            t += 1
    if by_when["end"]:
        steps.append(page("end", None, None))
    return steps


__all__ = ["ANSWERS", "LEVEL_SOURCES", "LIKERT", "ORDERS", "QUESTION_KINDS", "WHEN",
           "Condition", "Design", "Question", "block_orders", "check_response",
           "check_responses", "make_plan", "williams"]
