"""One elicitation session, shared by the web app and the terminal: calibration wizard
(Algorithm 1) -> learning with :class:`uupl.PreferenceModel` -> stopping -> outputs.

A session moves through the phases ``calibration-choice`` (calibrate, reuse an earlier
calibration of the same participant, or skip), ``calibration`` (``calibration_pairs``
pairs of the calibration function, whose values the person treats as their own reward),
``learning`` (queries chosen by information gain, answered with a choice and a level
1..4; with ``allow_ties`` the choice may also be ``"tie"``, "no preference", which the
model explains with the ordered-probit likelihood) and ``done`` (model JSON, CSV of every
answer, PNG of the learned function and the best item or point written to
``<data>/sessions/<id>/``).

Everything a session does is reconstructed from the database: the model from its newest
snapshot (restored bit for bit) plus the answers after it, a query from its stored row,
and the next query from the stored seed and the query's index. So a process killed at
any point resumes with the same pending query, and the queries after it are the ones the
uninterrupted session would have asked.

The calibration function is the thermal task's reward (paper Sec. IV-C), shown as scores
``100 (f - min f) / (max f - min f)`` rounded to one decimal; the calibration uses the
shown scores, with ``f_range = 100``, and the session task's kernel and level design.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import math
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

import uupl
from uupl.elicit import outputs
from uupl.elicit.display import Display
from uupl.elicit.errors import (
    AlreadyAnsweredError,
    BadRequestError,
    ConsentRequiredError,
    ElicitError,
    EnrollmentError,
    InvalidAnswerError,
    NotFoundError,
    NotWatchedError,
    QueryNotAskedError,
    RobotPendingError,
    UnknownSessionError,
    WrongPhaseError,
)
from uupl.elicit.plan import check_responses
from uupl.elicit.population import PopulationBuilder, PopulationSettings, population_of
from uupl.elicit.robot import RobotSettings
from uupl.elicit.store import (
    PARTICIPANT_RE,
    TOKEN_RE,
    CalibrationPair,
    QueryRecord,
    SessionRecord,
    Store,
    check_participant_id,
    check_session_id,
)
from uupl.elicit.tasks import ElicitTask, from_spec
from uupl.elicit.trajectory import planned

LOG = logging.getLogger("uupl.elicit")

#: The four confidence levels, 1 (very confident) .. 4 (very uncertain).
LEVEL_NAMES = {1: "very confident", 2: "confident", 3: "uncertain", 4: "very uncertain"}
#: The likelihoods a session may use (:class:`uupl.PreferenceModel`'s ``likelihood=``).
LIKELIHOODS = ("probit", "logistic", "ordered_probit", "graded")
#: The query goals a session may use (:attr:`uupl.PreferenceModel.goal`).
GOALS = ("learn", "best", "information_gain")
#: Calibration choices: ask the person, calibrate, reuse an earlier one, skip.
CALIBRATION_MODES = ("ask", "run", "reuse", "skip")
#: The scores shown in the calibration wizard run from 0 to this.
SCORE_RANGE = 100.0
#: Domain of the calibration function (the thermal task's temperatures).
CALIBRATION_BOUNDS = (10.0, 26.0)
#: How participants start a session: type an id (``open``), only through made links
#: (``links``), or from Prolific (``prolific``: the link carries PROLIFIC_PID, STUDY_ID,
#: SESSION_ID).
ENROLLMENTS = ("open", "links", "prolific")
#: The Prolific parameters a study link carries.
PROLIFIC_KEYS = ("PROLIFIC_PID", "STUDY_ID", "SESSION_ID")
#: Largest query or calibration pair index a request may name: far beyond any session,
#: and well inside what SQLite binds (a larger integer would overflow there).
MAX_INDEX = 2**31 - 1


@dataclass(frozen=True)
class SessionConfig:
    """How a session runs; stored with it and never changed afterwards."""

    #: Fixed number of answers (ignored with ``adaptive``).
    queries: int = 20
    #: Stop by the paper's variance-drop rule (:class:`uupl.AdaptiveStop`) instead.
    adaptive: bool = False
    initial: int = 20
    batch: int = 5
    #: Variance-drop threshold; ``None`` takes :class:`uupl.AdaptiveStop`'s default.
    threshold: float | None = None
    max_queries: int = 100
    calibration: str = "ask"
    calibration_pairs: int = 50
    #: Answered calibration pairs before "finish calibration now" is allowed (``None``:
    #: one, as before this option; a study file with conditions defaults to ten).
    calibration_min: int | None = None
    #: Level design branch, ``"rising"`` (default) or ``"decreasing"`` (the paper's).
    design: str = "rising"
    gmm: bool = True
    #: Offer a "no preference" answer (stored as choice ``'tie'``); the model then uses the
    #: ordered-probit likelihood (:class:`uupl.PreferenceModel`'s ``likelihood=``).
    allow_ties: bool = False
    #: The model's likelihood (``None``: probit, or ordered probit with ``allow_ties``):
    #: ``"probit"`` (the paper's), ``"logistic"``, ``"ordered_probit"`` or ``"graded"``.
    likelihood: str | None = None
    #: What the queries aim at (:attr:`uupl.PreferenceModel.goal`): ``"learn"`` the whole
    #: function (the default), ``"best"`` find the best option, ``"information_gain"``
    #: the paper's acquisition.
    goal: str = "learn"
    #: Fixes the kernel to ``RBF(gamma)`` in the model's coordinates (the task spec's
    #: ``model_coordinates``; ``None``: the task's own kernel, fitted or fixed).
    kernel_gamma: float | None = None
    #: Show each query's two options in a random order (a fair coin from the session's
    #: seed per query), so no item is always option A.
    randomize_sides: bool = True
    #: Attention checks: after this many answers, ask one earlier query again with its
    #: sides swapped. The repeat is stored (``kind = 'repeat'``) but not learned from; the
    #: share of repeats answered the same way is the session's consistency.
    repeat_checks: tuple[int, ...] = ()
    #: Attention checks: after this many answers, a pair one option of which dominates
    #: the other on the ``monotone`` features (``kind = 'dominated'``, not learned from);
    #: the share answered with the dominating option is the session's attention.
    dominated_checks: tuple[int, ...] = ()
    #: Features whose order everyone agrees on: ``(name, "higher" | "lower")`` is better.
    monotone: tuple[tuple[str, str], ...] = ()
    #: The population snapshot (:meth:`~uupl.elicit.store.Store.population`'s
    #: ``version``) this model starts from, or ``None`` for the cold model. Set by the
    #: server when it creates the session (a study's ``[population]``), never by the
    #: study file, and never changed afterwards: a model rebuilt from the stored answers
    #: starts from the same prior.
    population: int | None = None

    def __post_init__(self) -> None:
        if self.calibration not in CALIBRATION_MODES:
            raise ElicitError(f"calibration must be one of {CALIBRATION_MODES}, "
                              f"got {self.calibration!r}")
        if self.likelihood is not None and self.likelihood not in LIKELIHOODS:
            raise ElicitError(f"likelihood must be one of {', '.join(LIKELIHOODS)}, got "
                              f"{self.likelihood!r}")
        if self.kernel_gamma is not None and (
                isinstance(self.kernel_gamma, bool) or not isinstance(self.kernel_gamma,
                                                                      (int, float))
                or not math.isfinite(self.kernel_gamma) or self.kernel_gamma <= 0):
            raise ElicitError(f"kernel_gamma must be a positive number, got "
                              f"{self.kernel_gamma!r}")
        if self.goal not in GOALS:
            raise ElicitError(f"goal must be one of {', '.join(GOALS)}, got {self.goal!r}")
        if self.allow_ties and self.likelihood not in (None, "ordered_probit"):
            raise ElicitError(f"allow_ties needs the ordered_probit likelihood (the only one "
                              f"with a 'no preference' outcome), not {self.likelihood!r}")
        if self.design not in ("rising", "decreasing"):
            raise ElicitError(f"design must be 'rising' or 'decreasing', got {self.design!r}")
        if not 1 <= self.calibration_pairs <= 1000:
            raise ElicitError(f"calibration_pairs must be in 1..1000, got "
                              f"{self.calibration_pairs}")
        if self.calibration_min is not None and not (
                1 <= self.calibration_min <= self.calibration_pairs):
            raise ElicitError(f"calibration_min must be in 1..calibration_pairs "
                              f"({self.calibration_pairs}), got {self.calibration_min}")
        if not self.adaptive and not 1 <= self.queries <= 10_000:
            raise ElicitError(f"queries must be in 1..10000, got {self.queries}")
        if self.adaptive:
            self.stop_rule()  # the native rule validates its own parameters
        for name, low in (("repeat_checks", 2), ("dominated_checks", 0)):
            checks = tuple(getattr(self, name))
            if any(isinstance(k, bool) or not isinstance(k, int) or not low <= k <= 10_000
                   for k in checks) or len(set(checks)) != len(checks):
                raise ElicitError(f"{name} must be distinct answer counts in {low}..10000, "
                                  f"got {list(checks)}")
            object.__setattr__(self, name, tuple(sorted(checks)))
        monotone = tuple(tuple(m) for m in self.monotone)
        if any(len(m) != 2 or not all(isinstance(v, str) for v in m) or m[1] not in (
                "higher", "lower") for m in monotone):
            raise ElicitError("monotone must be (feature, 'higher' | 'lower') pairs, got "
                              f"{[list(m) for m in monotone]}")
        if self.dominated_checks and not monotone:
            raise ElicitError("dominated_checks need monotone features (which way is "
                              "better), e.g. monotone = {price = 'lower'}")
        object.__setattr__(self, "monotone", monotone)
        if self.population is not None and (
                isinstance(self.population, bool) or not isinstance(self.population, int)
                or self.population < 1):
            raise ElicitError(f"population must be a snapshot version (an integer >= 1) or "
                              f"None, got {self.population!r}")

    @property
    def calibration_floor(self) -> int:
        """The answered pairs "finish calibration now" needs."""
        return 1 if self.calibration_min is None else self.calibration_min

    def stop_rule(self) -> uupl.AdaptiveStop | None:
        """The adaptive rule, or ``None`` for a fixed number of answers."""
        if not self.adaptive:
            return None
        if self.threshold is None:
            return uupl.AdaptiveStop(initial=self.initial, batch=self.batch,
                                     max_queries=self.max_queries)
        return uupl.AdaptiveStop(initial=self.initial, batch=self.batch,
                                 threshold=self.threshold, max_queries=self.max_queries)

    def to_dict(self) -> dict[str, Any]:
        """The configuration as JSON-ready data."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SessionConfig:
        """The configuration stored by :meth:`to_dict` (sessions stored before side
        randomisation existed keep their fixed sides)."""
        return cls(**{"randomize_sides": False, **d})


def participant_seed(seed: int, participant: str) -> int:
    """The seed of ``participant``'s sessions under the base ``seed``: a 63-bit mix of
    both, so participants get different calibration pairs and queries, reproducibly."""
    words = np.frombuffer(hashlib.sha256(participant.encode()).digest(), dtype=np.uint32)
    state = np.random.SeedSequence([seed, *map(int, words)]).generate_state(2, np.uint64)
    return int(state[0]) >> 1


def derived_seed(seed: int, stream: int, index: int) -> int:
    """A 32-bit seed for item ``index`` of ``stream`` (0 calibration, 1 queries, 2 probes)."""
    return int(np.random.SeedSequence([seed, stream, index]).generate_state(1)[0])


class CalibrationFunction:
    """The calibration function ``f_calib``: the thermal task's reward, shown as scores."""

    def __init__(self) -> None:
        self.task = uupl.sim.Task("thermal")
        values = self.task.reward(self.task.grid())
        self.f_min = float(values.min())
        self.f_max = float(values.max())

    def score(self, x: float) -> float:
        """The score shown for temperature ``x``: ``100 (f - min) / range``, one decimal."""
        f = float(self.task.reward(np.array([[x]]))[0])
        return round(SCORE_RANGE * (f - self.f_min) / (self.f_max - self.f_min), 1)

    def pair(self, seed: int, index: int) -> tuple[float, float]:
        """The ``index``-th calibration pair of a session, uniform on the domain."""
        rng = np.random.default_rng(derived_seed(seed, 0, index))
        lo, hi = CALIBRATION_BOUNDS
        while True:
            xa, xb = (float(v) for v in rng.uniform(lo, hi, 2))
            if self.score(xa) != self.score(xb):
                return xa, xb


@functools.cache
def calibration_function() -> CalibrationFunction:
    """The (shared) calibration function."""
    return CalibrationFunction()


def check_level(level: object) -> int:
    """``level`` if it is an integer 1..4, else :class:`InvalidAnswerError`."""
    if isinstance(level, bool) or not isinstance(level, int) or not 1 <= level <= 4:
        raise InvalidAnswerError(
            f"level must be an integer 1 (very confident) .. 4 (very uncertain), got {level!r}")
    return level


def check_index(index: object, what: str) -> int:
    """``index`` if it is an integer 0..:data:`MAX_INDEX`, else :class:`BadRequestError`."""
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index <= MAX_INDEX:
        raise BadRequestError(f"{what} must be an integer 0..{MAX_INDEX}, got {index!r}")
    return index


class ElicitationSession:
    """A session of one participant; every method is safe to call from several threads."""

    def __init__(self, store: Store, session_id: str, needs_consent: bool = False,
                 display: Display | None = None, robot: RobotSettings | None = None) -> None:
        self.store = store
        #: A robot performs each query's options first (``None``: no robot).
        self.robot = robot
        #: What the participant sees of an option (``None``: the task's own text).
        self.display = display
        self.id = check_session_id(session_id)
        #: Whether answers wait for the participant's consent (the study has a text).
        self.needs_consent = needs_consent
        self.lock = threading.RLock()
        row = store.session(self.id)
        self.participant = row.participant
        self.task: ElicitTask = from_spec(row.task)
        self.config = SessionConfig.from_dict(row.config)
        self.seed = row.seed
        self._row: SessionRecord = row
        self._model: uupl.PreferenceModel | None = None
        self._model_answers = -1
        self._model_levels: list[float] | None = None  # the levels the model was made with
        self._model_trial = 0  # the trial the model in memory belongs to
        self._probes: np.ndarray | None = None
        #: Model snapshots made but not stored yet (:meth:`save_snapshots`).
        self._unsaved: list[tuple[int, str, int]] = []
        #: Each trial's configuration, once read from the plan.
        self._configs: dict[int, SessionConfig] = {}
        #: The calibration pairs once the wizard is over (nothing changes them then).
        self._final_pairs: list[CalibrationPair] | None = None
        #: Why what follows the stored answers could not be done, until it is.
        self._warning: str | None = None

    def recover(self) -> None:
        """Finishes whatever a killed process or a failed step left half done: applies the
        configured calibration choice (``--calibration run|reuse|skip``) of a session
        created just before a crash, stores the pending calibration pair or query (the
        same one the process would have stored), or the outputs of a session whose last
        answer is in but not its end. A failure loses no answer: it becomes the state's
        ``warning`` and the next call tries again."""
        self.prepare()
        self.save_snapshots()

    def prepare(self) -> dict[str, Any]:
        """What follows the stored records (:meth:`recover` without storing the model's
        snapshots, which :meth:`save_snapshots` does): the next calibration pair or query,
        or the end. The web app runs this after acknowledging an answer. Returns the
        state."""
        with self.lock:
            self._refresh()
            self._continue()
            return self._state()

    def needs_preparing(self) -> bool:
        """Whether what follows the stored records is not stored yet (as last read): a
        configured calibration choice not made, or a calibrating or learning session with
        nothing pending."""
        return self._needs_preparing(self._row)

    def _needs_preparing(self, row: SessionRecord, queries: list[QueryRecord] | None = None,
                         pairs: list[CalibrationPair] | None = None) -> bool:
        """:meth:`needs_preparing` of ``row``, from ``queries`` and ``pairs`` if given
        (read together with the row, so the answer is that of one moment)."""
        phase = row.phase
        if phase == "calibration-choice":
            return self.config.calibration != "ask"
        if phase == "calibration":
            pairs = self.store.calibration_pairs(self.id) if pairs is None else pairs
            return not any(p.level is None for p in pairs)
        if phase == "learning":
            queries = self.store.queries(self.id) if queries is None else queries
            return not any(q.choice is None for q in queries)
        return False

    # ------------------------------------------------------------------ plan
    def step(self, row: SessionRecord | None = None) -> dict[str, Any] | None:
        """The plan step the session is on (``None``: a session of one trial, or done)."""
        row = self._row if row is None else row
        if row.plan is None or row.step >= len(row.plan):
            return None
        return row.plan[row.step]

    def trial_step(self, row: SessionRecord | None = None) -> dict[str, Any] | None:
        """The trial step the session is on, or ``None``."""
        st = self.step(row)
        return st if st is not None and st["kind"] == "trial" else None

    def trial(self, row: SessionRecord | None = None) -> int:
        """The trial the session is on (``0`` in a session of one trial)."""
        st = self.trial_step(row)
        return 0 if st is None else int(st["trial"])

    def trial_config(self, row: SessionRecord | None = None) -> SessionConfig:
        """The configuration of the trial the session is on (the session's own in a
        session of one trial)."""
        st = self.trial_step(row)
        return self.config if st is None else self._config_of(st)

    def _config_of(self, st: dict[str, Any]) -> SessionConfig:
        """The configuration of trial step ``st`` (read once per trial: plans never
        change)."""
        t = int(st["trial"])
        if t not in self._configs:
            self._configs[t] = SessionConfig.from_dict(st["config"])
        return self._configs[t]

    def trial_seed(self, row: SessionRecord | None = None) -> int:
        """The seed of the trial's queries and checks: the session's own in a session of
        one trial, else one of its own per trial, from the session's seed."""
        st = self.trial_step(row)
        return self.seed if st is None else derived_seed(self.seed, 7, int(st["trial"]))

    def binary(self, row: SessionRecord | None = None) -> bool:
        """Whether the trial asks for a choice alone (no confidence level)."""
        st = self.trial_step(row)
        return st is not None and st.get("answers") == "binary"

    def trial_levels(self) -> tuple[uupl.UncertaintyLevels, bool]:
        """The levels of the trial's model and whether it uses GMM scaling: the
        calibrated ones (or the designed ones until settled or when skipped), the designed
        ones, or flat ones without GMM for a ``binary`` trial."""
        return self._levels_of(self.trial_step(), self.trial_config())

    def _levels_of(self, st: dict[str, Any] | None,
                   cfg: SessionConfig) -> tuple[uupl.UncertaintyLevels, bool]:
        """:meth:`trial_levels` of plan step ``st`` (``None``: a session of one trial)
        with its configuration ``cfg``."""
        designed = self.task.designed_levels(cfg.design)
        if st is not None and st.get("answers") == "binary":
            return uupl.UncertaintyLevels.constant(float(designed.u[0])), False
        if st is not None and st.get("levels") == "designed":
            return designed, cfg.gmm
        levels = self.levels()
        return (designed if levels is None else levels), cfg.gmm

    def uses_graded(self) -> bool:
        """Whether the session or one of its plan's trials reads answers with the graded
        likelihood (then its calibration also fits graded cuts)."""
        if self.config.likelihood == "graded":
            return True
        return any(st["kind"] == "trial" and self._config_of(st).likelihood == "graded"
                   for st in self._row.plan or [])

    def graded_cuts(self, st: dict[str, Any] | None = None
                    ) -> tuple[tuple[float, float, float], float] | None:
        """The calibrated graded cuts and width of plan step ``st`` (``None``: a session
        of one trial), or ``None`` for the default ones: a step with ``levels =
        "designed"``, a session not (yet) calibrated, calibration skipped, or a graded
        calibration that failed (its report says why)."""
        if st is not None and st.get("levels") == "designed":
            return None
        g = (self._row.calibration_report or {}).get("graded")
        if not isinstance(g, dict) or "cuts" not in g:
            return None
        c0, c1, c2 = (float(c) for c in g["cuts"])
        return (c0, c1, c2), float(g["width"])

    def _monotone(self, trial: int) -> tuple[tuple[str, str], ...]:
        """The monotone features of ``trial``'s configuration."""
        for st in self._row.plan or []:
            if st["kind"] == "trial" and st["trial"] == trial:
                return self._config_of(st).monotone
        return self.config.monotone

    def save_snapshots(self) -> None:
        """Stores the model snapshots made since the last call (each once; a snapshot
        lost to a crash is made again from the answers, the same bit for bit)."""
        with self.lock:
            unsaved, self._unsaved = self._unsaved, []
        for n, text, trial in unsaved:
            self.store.add_snapshot(self.id, n, text, trial)

    def _continue(self) -> None:
        """Everything that follows from the stored records (see :meth:`recover`); never
        raises, so an answer already committed is reported as stored."""
        try:
            for _ in range(4):  # a trial that ends may lead straight into the next one
                before = (self.phase, self._row.step)
                if self.phase == "calibration-choice" and self.config.calibration != "ask":
                    self._begin(self.config.calibration)
                    self._refresh()
                if self.phase == "calibration":
                    self._ensure_calibration_pair()
                self._advance()
                if (self.phase, self._row.step) == before:
                    break
        except Exception as e:  # noqa: BLE001 - the records stand; say so, retry later
            self._model, self._model_answers = None, -1
            self._warning = ("every answer is saved, but what comes next could not be "
                             f"prepared ({type(e).__name__}: {e}); it is tried again on the "
                             "next request")
            self._refresh()
        else:
            # every step that changes the phase read the row again itself
            self._warning = None

    # ------------------------------------------------------------------ reading
    def _refresh(self) -> None:
        self._row = self.store.session(self.id)

    def refresh(self) -> None:
        """Reads the session's row again (what :attr:`phase` and :attr:`consented` say);
        needs no lock, so it never waits for work on the session."""
        self._refresh()

    @property
    def token(self) -> str:
        """The session's secret token (its participant's link); it never changes."""
        return self._row.token

    @property
    def consented(self) -> bool:
        """Whether the participant agreed to the study's consent text (as last read)."""
        return self._row.consented

    @property
    def phase(self) -> str:
        """The phase the database holds for this session."""
        return self._row.phase

    def consent(self) -> None:
        """Records the participant's agreement to the consent text (the first time wins;
        sent again, it changes nothing). After a decline it is :class:`WrongPhaseError`:
        the session has ended, and nothing more of it is recorded."""
        self.store.consent(self.id)
        self._refresh()
        if self.phase == "declined":
            raise WrongPhaseError("the consent was declined: this session has ended")

    def check_consent(self) -> None:
        """:class:`ConsentRequiredError` unless the participant agreed, where the study
        asks for it: every answer and choice checks this first. A declined session is
        :class:`WrongPhaseError`, also one an older version let consent after its
        decline."""
        if self.needs_consent and (not self.consented or self.phase == "declined"):
            self._refresh()  # consent only ever comes in: only a "no" may be out of date
            if self.phase == "declined":
                raise WrongPhaseError("the consent was declined: this session has ended")
            if not self.consented:
                raise ConsentRequiredError("agree to the consent text first")

    def output_file(self, name: str) -> bytes | None:
        """One stored output file of the finished session, or ``None``."""
        return self.store.file(self.id, name)

    def levels(self) -> uupl.UncertaintyLevels | None:
        """The session's uncertainty levels once calibration is settled."""
        if self._row.levels is None:
            return None
        return uupl.UncertaintyLevels(self._row.levels)

    def model(self, queries: list[QueryRecord] | None = None) -> uupl.PreferenceModel:
        """The model after every stored answer (``queries``: the stored queries, if just
        read): the one in memory or the newest snapshot, plus the answers after it (each
        snapshotted as it is added; :meth:`save_snapshots` stores them)."""
        if queries is None:
            queries = self.store.queries(self.id)
        trial = self.trial()
        answered = [q for q in queries if q.learned and q.trial == trial]
        # snapshots are keyed by the session's learned answers over every trial
        offset = sum(q.learned and q.trial < trial for q in queries)
        if self._model_levels != self._row.levels or self._model_trial != trial:
            self._model, self._model_answers = None, -1  # settled since, or a new trial
        if self._model is not None and self._model_answers == len(answered):
            return self._model
        if self._model is not None and self._model_answers < len(answered):
            start, model = self._model_answers, self._model
        else:
            levels, gmm = self.trial_levels()
            snap = (self.store.latest_snapshot(self.id, offset + len(answered), trial)
                    if answered else None)
            if snap is not None:
                start, model = snap[0] - offset, uupl.PreferenceModel.from_json(snap[1])
            else:
                start, model = 0, self._new_model(self.trial_step(), self.trial_config(),
                                                  levels, gmm)
        self._model = None  # until it holds every answer again
        for k in range(start, len(answered)):
            self._add(model, answered[k])
            self._unsaved.append((offset + k + 1, model.to_json(), trial))
        self._model, self._model_answers = model, len(answered)
        self._model_levels, self._model_trial = self._row.levels, trial
        return model

    def _new_model(self, st: dict[str, Any] | None, cfg: SessionConfig,
                   levels: uupl.UncertaintyLevels, gmm: bool,
                   cold: bool = False) -> uupl.PreferenceModel:
        """The empty model of plan step ``st`` (``None``: a session of one trial) with
        configuration ``cfg``: from the population snapshot the configuration names (the
        one the session started with; never a newer one), unless ``cold``."""
        pop = None
        if cfg.population is not None and not cold:
            scope = "" if st is None else str(st["condition"])
            pop = population_of(self.store, scope, cfg.population)
        likelihood, graded = cfg.likelihood, None
        model_levels: uupl.UncertaintyLevels | None = levels
        if likelihood == "graded":
            if st is not None and st.get("answers") == "binary":
                # a choice alone has no level to read as the size of the gap: the
                # no-uncertainty baseline stays the probit with flat levels
                likelihood = "probit"
            else:
                # the graded likelihood's own unit levels, with the person's cuts
                model_levels, graded = None, self.graded_cuts(st)
        model = self.task.new_model(model_levels, gmm=gmm, ties=cfg.allow_ties,
                                    likelihood=likelihood, gamma=cfg.kernel_gamma,
                                    population=pop, graded=graded)
        if cfg.goal != "learn":
            model.goal = cfg.goal
        return model

    def cold_model_json(self, condition: str | None = None) -> str:
        """The finished model of the session (``condition``: of its last trial of that
        condition) as it would be without a population prior, as JSON: the stored one
        when it started cold, else a cold model refitted from its stored answers (what
        a population is fitted from). :class:`ElicitError` if there is none."""
        row = self._row
        queries = self.store.queries(self.id)
        if condition is None:
            st, cfg, trial = None, self.config, 0
            stored = self.store.latest_snapshot(self.id, MAX_INDEX, 0)
            stored_json = None if stored is None else stored[1]
        else:
            done = [t for t in self.store.trials(self.id)
                    if t.condition == condition and t.model_json is not None]
            if not done:
                raise ElicitError(f"session {self.id} has no finished trial of condition "
                                  f"{condition!r}")
            t = done[-1]
            st = (row.plan or [])[t.step]
            cfg, trial, stored_json = self._config_of(st), t.trial, t.model_json
        if cfg.population is None and stored_json is not None:
            return stored_json
        levels, gmm = self._levels_of(st, cfg)
        model = self._new_model(st, cfg, levels, gmm, cold=True)
        for q in queries:
            if q.learned and q.trial == trial:
                self._add(model, q)
        if len(model.comparisons) == 0:
            raise ElicitError(f"session {self.id} has no answers to fit a model to")
        return model.to_json()

    @staticmethod
    def _add(model: uupl.PreferenceModel, q: QueryRecord) -> None:
        za = np.array(q.za, dtype=np.float64)
        zb = np.array(q.zb, dtype=np.float64)
        record = uupl.ActiveLoop.record  # the loop's step: a, b, "a" | "b" | "tie", level
        try:
            record(model, za, zb, str(q.choice), int(q.level or 1))
        except uupl.NotConvergedError:
            # the failed add recorded nothing: raise Newton's cap and add it again
            model.fit(max_iterations=10_000)
            record(model, za, zb, str(q.choice), int(q.level or 1))

    def state(self) -> dict[str, Any]:
        """Everything a front end shows: phase, pending pair or query, counts, result, and a
        ``warning`` while what follows the stored answers cannot be prepared."""
        with self.lock:
            self._refresh()
            return self._state()

    def current_state(self) -> dict[str, Any]:
        """The state as the database holds it now, without waiting for this process's
        work on the session (so it may have nothing pending yet: then ``preparing`` is
        true, and the next pair or query follows, unless ``warning`` says why not). Read
        only."""
        row = self.store.session(self.id)
        return self._state(row, self.store.queries(self.id), self._pairs(row))

    def _pairs(self, row: SessionRecord) -> list[CalibrationPair]:
        """The calibration pairs (read once after the wizard is over: nothing changes
        them then)."""
        if self._final_pairs is not None:
            return self._final_pairs
        pairs = self.store.calibration_pairs(self.id)
        if row.phase in ("learning", "done") or (row.levels is not None
                                                 and row.phase != "calibration"):
            self._final_pairs = pairs
        return pairs

    def _state(self, row: SessionRecord | None = None,
               queries: list[QueryRecord] | None = None,
               pairs: list[CalibrationPair] | None = None) -> dict[str, Any]:
        row = self._row if row is None else row
        phase = row.phase
        queries = self.store.queries(self.id) if queries is None else queries
        trial = self.trial(row)
        cfg = self.trial_config(row)
        answered = sum(q.learned and q.trial == trial for q in queries)
        pairs = self._pairs(row) if pairs is None else pairs
        rule = cfg.stop_rule()
        out: dict[str, Any] = {
            "session": self.id,
            "participant": self.participant,
            "phase": phase,
            "task": self.task.public(),
            "answers": answered,
            "stop": ({"rule": "adaptive", "initial": rule.initial, "batch": rule.batch,
                      "threshold": rule.threshold, "max_queries": rule.max_queries}
                     if rule is not None else {"rule": "fixed", "queries": cfg.queries}),
            "calibration": {
                "mode": row.calibration_mode,
                "total": self.config.calibration_pairs,
                "answered": sum(p.level is not None for p in pairs),
                "source": row.calibration_source,
                "levels": row.levels,
                "reuse_available": None,
                "min": self.config.calibration_floor,
            },
            "pending": None,
            "levels": LEVEL_NAMES,
            "allow_ties": cfg.allow_ties,
            # a binary trial shows no confidence buttons (its answers carry no level)
            "confidence": not self.binary(row),
            "progress": self._progress(row, queries, pairs),
            "trial": None if row.plan is None else {
                "number": trial + 1,
                "of": sum(st["kind"] == "trial" for st in row.plan)},
            "consented": row.consented,
            "warning": self._warning,
            # what follows is not stored yet, and nothing failed: it is on its way
            "preparing": self._warning is None and self._needs_preparing(row, queries, pairs),
        }
        if phase == "calibration-choice":
            earlier = self.store.latest_calibration(self.participant, exclude=self.id)
            out["calibration"]["reuse_available"] = earlier.source if earlier else None
        elif phase == "calibration":
            p = next((p for p in pairs if p.level is None), None)
            if p is not None:
                out["pending"] = {"kind": "calibration", "index": p.idx,
                                  "score_a": p.score_a, "score_b": p.score_b}
        elif phase == "learning":
            q = next((q for q in queries if q.choice is None), None)
            if q is not None:
                out["pending"] = {"kind": "query", "index": q.idx,
                                  "a": self.option(q.za, q.item_a),
                                  "b": self.option(q.zb, q.item_b)}
                if self.robot is not None:
                    out["pending"]["robot"] = self._robot_state(q)
                if self.must_watch:
                    out["pending"]["watched"] = {"a": q.watched_a_at is not None,
                                                 "b": q.watched_b_at is not None}
        elif phase == "questions":
            st = self.step(row)
            if st is not None:
                out["pending"] = {"kind": "questions", "step": row.step,
                                  "questions": st["questions"],
                                  "learned": self._learned_of(st)}
        elif phase == "done":
            out["result"] = row.result
        return out

    def _robot_state(self, q: QueryRecord) -> dict[str, Any]:
        """What the robot has performed of a pending query, and whether it is late."""
        both = q.performed_a_at is not None and q.performed_b_at is not None
        late = False
        if not both and self.robot is not None:
            late = (_seconds_since(q.shown_at) or 0.0) > self.robot.timeout
        return {"a": q.performed_a_at is not None, "b": q.performed_b_at is not None,
                "required": self.robot.required if self.robot else False, "late": late,
                "replays": q.replays}

    @property
    def must_watch(self) -> bool:
        """Whether an answer waits until the page reported both options watched to the
        end (the study's stimulus has ``must_watch``)."""
        s = None if self.display is None else self.display.stimulus
        return s is not None and s.must_watch

    def report_watched(self, index: object, side: object) -> dict[str, Any]:
        """Records that option ``side`` (``"a"`` or ``"b"``) of pending query ``index``
        was played to the end (the page's "watched" event; the first report's time is
        kept). Returns ``{"query", "option", "watched": {"a", "b"}}``. Sent again, or
        after the answer, it changes nothing; a query never asked is
        :class:`QueryNotAskedError`, a study without ``must_watch``
        :class:`WrongPhaseError`."""
        self.check_consent()
        index = check_index(index, "query")
        if side not in ("a", "b"):
            raise BadRequestError(f"option must be 'a' or 'b', got {str(side)[:20]!r}")
        if not self.must_watch:
            raise WrongPhaseError("this study's options need not be watched (no "
                                  "stimulus.must_watch)")
        q = next((q for q in self.store.queries(self.id) if q.idx == index), None)
        if q is None:
            raise QueryNotAskedError(f"query {index} was not asked in session {self.id}")
        self.store.mark_watched(self.id, index, str(side))
        q = next(q for q in self.store.queries(self.id) if q.idx == index)
        return {"query": index, "option": side,
                "watched": {"a": q.watched_a_at is not None, "b": q.watched_b_at is not None}}

    def request_replay(self, index: object) -> dict[str, Any]:
        """Asks the robot to perform both options of pending query ``index`` again (once
        it has performed both; sent again before that, it changes nothing)."""
        self.check_consent()
        index = check_index(index, "query")
        if self.robot is None:
            raise WrongPhaseError("this study has no robot")
        q = next((q for q in self.store.queries(self.id) if q.idx == index), None)
        if q is None or q.choice is not None:
            raise QueryNotAskedError(f"query {index} is not waiting for an answer")
        self.store.request_replay(self.id, index)
        return self.state()

    def option(self, z: list[float], item: int | None) -> dict[str, Any]:
        """What the page shows of one option: the task's own, with the study's display
        rules (units, labels, hidden features, stimulus) over it."""
        base = self.task.option(z, item)
        return base if self.display is None else self.display.option(self.task, base, item)

    def stimulus_file(self, index: object, side: object) -> tuple[Path, str]:
        """The stimulus file of option ``side`` (``"a"`` or ``"b"``) of query ``index``
        and its content type (:class:`NotFoundError` for an unknown query or side)."""
        index = check_index(index, "query")
        q = next((q for q in self.store.queries(self.id) if q.idx == index), None)
        if q is None or side not in ("a", "b"):
            raise NotFoundError(f"no option {str(side)[:8]!r} of query {index}")
        if self.display is None:
            raise NotFoundError("this study's options have no stimulus file")
        z, item = (q.za, q.item_a) if side == "a" else (q.zb, q.item_b)
        return self.display.path(self.task, self.task.raw_option(z, item), item)

    def consistency(self, trial: int | None = None) -> dict[str, Any]:
        """The checks answered so far (of ``trial`` alone, if given): repeats
        (``consistent``: answered as the original, so a swapped repeat of ``"a"`` must be
        ``"b"``) and dominated pairs (``attention``: answered with the dominating
        option)."""
        queries = [q for q in self.store.queries(self.id) if trial is None or q.trial == trial]
        by_idx = {q.idx: q for q in queries}
        same = total = passed = shown = 0
        for q in queries:
            if q.choice is None:
                continue
            if q.kind == "repeat" and q.check_of is not None:
                total += 1
                original = by_idx[q.check_of].choice
                same += q.choice == {"a": "b", "b": "a", "tie": "tie"}[str(original)]
            elif q.kind == "dominated":
                shown += 1
                side = self.task.dominance(q.za, q.zb, self._monotone(q.trial))
                passed += q.choice == ("a" if side == 1 else "b")
        return {"checks": total, "consistent": same,
                "score": None if total == 0 else same / total,
                "attention": {"checks": shown, "passed": passed,
                              "score": None if shown == 0 else passed / shown}}

    # ------------------------------------------------------------------ calibration
    # Every phase change is one conditional statement of the store, or runs under the
    # session row's lock in the transaction that checks it (Repository.begin_calibration,
    # settle_levels, answer_calibration_pair): the same guarantees hold across the
    # workers and hosts sharing a database as between the threads behind self.lock.
    def choose_calibration(self, mode: object) -> dict[str, Any]:
        """Settles the calibration choice: ``"run"``, ``"reuse"`` or ``"skip"``. The same
        choice sent again (its reply lost) is accepted; another one once the choice is
        made is :class:`WrongPhaseError`."""
        self.submit_calibration_choice(mode)
        return self._after_submit()

    def submit_calibration_choice(self, mode: object) -> None:
        """:meth:`choose_calibration`'s commit, without what follows (:meth:`prepare`)."""
        self.check_consent()
        if mode not in ("run", "reuse", "skip"):
            raise BadRequestError(f"mode must be 'run', 'reuse' or 'skip', got {mode!r}")
        if self.config.calibration not in ("ask", mode):
            raise WrongPhaseError(f"this study's calibration is {self.config.calibration!r}, "
                                  f"not {mode!r}")
        with self.lock:
            self._refresh()
            if self.phase == "calibration-choice":
                self._begin(str(mode))
                self._refresh()
            if self.phase == "calibration-choice":  # not made: the configured one failed
                raise WrongPhaseError(f"session {self.id} could not make the calibration "
                                      "choice; try again")
            if self._row.calibration_mode != mode:
                raise WrongPhaseError(f"session {self.id} is in phase {self.phase!r}; the "
                                      f"calibration choice was already made "
                                      f"({self._row.calibration_mode!r})")

    def _begin(self, mode: str) -> bool:
        """Commits the calibration choice ``mode`` if the session is still choosing: start
        the wizard, reuse an earlier calibration, or skip it (what follows is
        :meth:`_continue`'s). Returns whether this call made the choice."""
        if mode == "run":
            return self.store.begin_calibration(self.id)
        if mode == "reuse":
            earlier = self.store.latest_calibration(self.participant, exclude=self.id)
            if earlier is None:
                raise WrongPhaseError(f"participant {self.participant!r} has no earlier "
                                      "calibration to reuse")
            return self._start_learning("calibration-choice", "reuse", earlier.source,
                                        earlier.gaps, earlier.levels) is True
        return self._start_learning("calibration-choice", "skip", None, [], []) is True

    def _ensure_calibration_pair(self) -> None:
        pairs = self.store.calibration_pairs(self.id)
        if any(p.level is None for p in pairs):
            return
        if len(pairs) >= self.config.calibration_pairs:
            self._finish_calibration()
            return
        f = calibration_function()
        xa, xb = f.pair(self.seed, len(pairs))
        self.store.add_calibration_pair(self.id, len(pairs), xa, xb, f.score(xa), f.score(xb))

    def answer_calibration(self, index: object, level: object) -> dict[str, Any]:
        """Records the level chosen for calibration pair ``index`` (committed first, and
        only while the wizard runs); the same level sent again is accepted in any phase,
        another one is :class:`AlreadyAnsweredError`."""
        self.submit_calibration_answer(index, level)
        return self._after_submit()

    def submit_calibration_answer(self, index: object, level: object) -> bool:
        """:meth:`answer_calibration`'s commit, without what follows; returns whether the
        answer is new (``False``: the same one sent again)."""
        self.check_consent()
        index = check_index(index, "index")
        level = check_level(level)
        # one transaction under the session row's lock: no lock of this process needed,
        # so an answer never waits for what is being prepared
        return self.store.answer_calibration_pair(self.id, index, level)

    def finish_calibration(self) -> dict[str, Any]:
        """Ends the calibration wizard early (at least one pair must be answered); sent
        again once the wizard has ended, it is accepted."""
        self.submit_finish_calibration()
        return self._after_submit()

    def submit_finish_calibration(self) -> None:
        """:meth:`finish_calibration`'s commit (the levels from every stored answer),
        without what follows."""
        self.check_consent()
        with self.lock:
            self._refresh()
            if self.phase == "calibration":
                floor = self.config.calibration_floor
                if sum(p.level is not None for p in
                       self.store.calibration_pairs(self.id)) < floor:
                    raise WrongPhaseError(f"answer at least {floor} calibration "
                                          f"pair{'s' if floor > 1 else ''} before finishing")
                self._finish_calibration()
                self._refresh()
            if self.phase == "calibration" or self._row.calibration_mode != "run":
                raise WrongPhaseError(f"session {self.id} is in phase {self.phase!r}, not "
                                      "calibrating")

    def _finish_calibration(self) -> bool:
        """Ends the wizard with the levels of its stored answers. The levels are computed
        outside any lock, then stored only if the answers are still the ones they were
        computed from (else computed again), so an answer committed meanwhile by another
        worker or host is never left out of the levels."""
        while True:
            pairs = [p for p in self.store.calibration_pairs(self.id) if p.level is not None]
            moved = self._start_learning(
                "calibration", "run", self.id, [p.gap for p in pairs],
                [int(p.level or 0) for p in pairs],
                answered=[(p.idx, int(p.level or 0)) for p in pairs])
            if moved is not None:
                return moved

    def _start_learning(self, from_phase: str, mode: str, source: str | None,
                        gaps: list[float], levels: list[int],
                        answered: list[tuple[int, int]] | None = None) -> bool | None:
        """``from_phase`` -> ``learning`` with the levels calibrated from ``gaps`` and
        ``levels`` (the designed ones without any); see :meth:`Repository.settle_levels`
        for the result."""
        report: dict[str, Any] | None = None
        if gaps:
            try:
                cal = uupl.calibrate(gaps, levels, SCORE_RANGE, kernel=self.task.kernel(),
                                     branch=self.config.design)
                u, report = cal.u, cal.report
            except uupl.UuplError as e:  # e.g. every gap zero: fall back, and say so
                u = self.task.designed_levels(self.config.design).u
                report = {"error": str(e), "used": "the designed levels"}
            if self.uses_graded():
                # a graded model reads a level as the size of the gap: its cuts and width
                # are calibrated from the same answers (stored here, so a restart builds
                # the same model)
                try:
                    report = {**(report or {}), "graded": uupl.calibrate_graded(
                        gaps, levels, SCORE_RANGE).to_dict()}
                except uupl.UuplError as e:
                    report = {**(report or {}),
                              "graded": {"error": str(e), "used": "the default cuts"}}
        else:
            u = self.task.designed_levels(self.config.design).u
        moved = self.store.settle_levels(self.id, from_phase, mode, source,
                                         [float(v) for v in u], report, answered=answered)
        if moved is not None:  # by this call or by another worker: read what is stored
            self._refresh()
            self._model, self._model_answers = None, -1
        return moved

    def _after_submit(self) -> dict[str, Any]:
        """What follows a committed request, for the callers that wait for it (the
        terminal, the tests): :meth:`prepare`, then the snapshots stored."""
        st = self.prepare()
        self.save_snapshots()
        return st

    # ------------------------------------------------------------------ learning
    def answer(self, index: object, choice: object, level: object) -> dict[str, Any]:
        """Records the answer to query ``index``: ``choice`` ``"a"`` or ``"b"`` (the
        preferred option), or ``"tie"`` ("no preference", only in a session with
        ``allow_ties``), and ``level`` 1..4. Anything invalid raises and changes nothing;
        a valid answer is committed first, and reported as stored even if updating the
        model or choosing the next query then fails (the state's ``warning`` says so).
        The same answer sent again is accepted, also once the session has ended."""
        self.submit_answer(index, choice, level)
        return self._after_submit()

    def submit_answer(self, index: object, choice: object, level: object) -> bool:
        """:meth:`answer`'s checks and commit, without what follows (:meth:`prepare`);
        returns whether the answer is new (``False``: the same one sent again)."""
        self.check_consent()
        index = check_index(index, "query")
        # the trial the session is on decides what an answer is (read again: another
        # worker may have moved the session on)
        row = self._row if self._row.plan is None else self.store.session(self.id)
        if row.plan is not None:  # the rules of the query's own trial (sent again later)
            q = next((q for q in self.store.queries(self.id) if q.idx == index), None)
            k = None if q is None else next(
                (k for k, st in enumerate(row.plan)
                 if st["kind"] == "trial" and st["trial"] == q.trial), None)
            row = row if k is None else replace(row, step=k)
        cfg = self.trial_config(row)
        allowed = ("a", "b", "tie") if cfg.allow_ties else ("a", "b")
        if not isinstance(choice, str) or choice.lower() not in allowed:
            hint = "" if cfg.allow_ties else " (this session offers no 'tie')"
            raise InvalidAnswerError(
                f"choice must be {' or '.join(repr(a) for a in allowed)}, got "
                f"{str(choice)[:40]!r}{hint}")
        choice = choice.lower()
        robot_required = self.robot is not None and self.robot.required
        q = (next((q for q in self.store.queries(self.id) if q.idx == index), None)
             if robot_required or self.must_watch else None)
        if robot_required:
            if q is not None and q.choice is None and (
                    q.performed_a_at is None or q.performed_b_at is None):
                raise RobotPendingError("wait until the robot has shown both options")
        if self.must_watch:
            if q is not None and q.choice is None:
                unseen = [s.upper() for s, at in (("a", q.watched_a_at), ("b", q.watched_b_at))
                          if at is None]
                if unseen:
                    raise NotWatchedError(
                        f"watch both options to the end first: option {' and '.join(unseen)}"
                        f" of query {index} was not reported as watched")
        if self.binary(row):
            if level is not None:
                raise InvalidAnswerError("this part asks for a choice alone: send no level")
        else:
            level = check_level(level)
        # the database decides, in one conditional statement (a query is pending only
        # while its session is learning): no lock of this process is needed, so an
        # answer never waits for what is being prepared
        try:
            return self.store.answer_query(self.id, index, choice, level,
                                           performed=robot_required)
        except (QueryNotAskedError, AlreadyAnsweredError):
            phase = self.store.session(self.id).phase
            if phase != "learning":
                raise WrongPhaseError(f"session {self.id} is in phase {phase!r}, not asking "
                                      "queries") from None
            raise

    def _advance(self) -> None:
        """Stops or makes sure the next query is stored (idempotent: every choice below
        follows from the stored rows and the seed, so two workers store the same row)."""
        if self.phase != "learning":
            return
        everything = self.store.queries(self.id)
        if any(q.choice is None for q in everything):
            return  # pending: stored after the stopping rule said "ask more"
        row, trial, cfg, seed = self._row, self.trial(), self.trial_config(), self.trial_seed()
        queries = [q for q in everything if q.trial == trial]
        st = self.trial_step()
        if st is not None and not queries:
            self.store.start_trial(self.id, trial, row.step, st["condition"],
                                   int(st["repetition"]), seed)
        learned = [q for q in queries if q.kind == "model"]
        n, idx = len(learned), len(everything)
        model = self.model(everything)
        if self._should_stop(model, n, learned, cfg):
            self._finish(model)
            return
        # the checks already asked since the n-th answer
        since = [q.kind for q in queries if not learned or q.idx > learned[-1].idx]
        add = functools.partial(self.store.add_query, self.id, idx, trial=trial,
                                step=row.step)
        if n in cfg.repeat_checks and "repeat" not in since:
            # an earlier query again, sides swapped
            rng = np.random.default_rng(derived_seed(seed, 4, n))
            q = learned[int(rng.integers(0, max(n - 1, 1)))]
            add(q.seed, q.zb, q.za, q.item_b, q.item_a, kind="repeat", check_of=q.idx)
            return
        if n in cfg.dominated_checks and "dominated" not in since:
            dseed = derived_seed(seed, 5, n)
            za, zb, ia, ib = self.task.dominated_pair(cfg.monotone, dseed)
            if derived_seed(seed, 6, n) & 1:  # the better one is not always A
                za, zb, ia, ib = zb, za, ib, ia
            add(dseed, za, zb, ia, ib, kind="dominated")
            return
        # query n + 1 of the loop seeded with the trial's query stream
        p = self.task.propose(model, n + 1, derived_seed(seed, 1, 0))
        za, zb = [float(v) for v in p.za], [float(v) for v in p.zb]
        ia, ib = p.item_a, p.item_b
        if cfg.randomize_sides and derived_seed(seed, 3, n) & 1:
            za, zb, ia, ib = zb, za, ib, ia
        add(p.seed, za, zb, ia, ib)

    def _should_stop(self, model: uupl.PreferenceModel, n: int,
                     learned: list[QueryRecord], cfg: SessionConfig) -> bool:
        rule = cfg.stop_rule()
        if rule is None:
            return n >= cfg.queries
        if n == 0:
            return False
        if self._probes is None:
            self._probes = self.task.probes(derived_seed(self.seed, 2, 0))
        drop = rule.variance_drop(model, self._probes)
        self.store.set_variance_drop(self.id, learned[-1].idx, drop)
        return not rule.should_ask_more(n, drop)

    def _finish(self, model: uupl.PreferenceModel) -> None:
        """Ends the session, or in a session with a plan the trial (the session moves to
        its next step, or ends after the last): the result is committed here; the output
        files follow in :meth:`write_outputs`, which the server runs after acknowledging
        the answer."""
        result = self.result(model)
        st = self.trial_step()
        if st is None:
            self.store.finish_session(self.id, result)  # no-op if another worker
        else:                                           # asked a query meanwhile
            started = next((t.started_at for t in self.store.trials(self.id)
                            if t.trial == st["trial"]), None)
            result.update(condition=st["condition"], trial=st["trial"],
                          repetition=st["repetition"], answers_kind=st.get("answers"),
                          levels_kind=st.get("levels"), seconds=_seconds_since(started))
            last = self._row.step + 1 >= len(self._row.plan or [])
            self.store.finish_trial(self.id, int(st["trial"]), self._row.step, result,
                                    model.to_json(), self._final_result(result) if last
                                    else None)
        self._refresh()
        self._model, self._model_answers = None, -1

    def _final_result(self, last: dict[str, Any] | None = None,
                      row: SessionRecord | None = None) -> dict[str, Any]:
        """A session's result once every step of its plan is done: each trial's result
        (``last``: the one being committed with it), levels and calibration (of ``row``,
        just read, else the row as last read)."""
        row = self._row if row is None else row
        trials = [t.result for t in self.store.trials(self.id) if t.result is not None]
        if last is not None and not any(t.get("trial") == last["trial"] for t in trials):
            trials.append(last)
        return {"session": self.id, "participant": self.participant, "task": self.task.name,
                "trials": trials, "levels": row.levels,
                "calibration": {"mode": row.calibration_mode,
                                "source": row.calibration_source,
                                "report": row.calibration_report},
                "study_version": row.study_version}

    # ------------------------------------------------------------------ questions
    def answer_questions(self, step: object, answers: object) -> dict[str, Any]:
        """Records the answers of the questions page on plan step ``step`` (a mapping of
        question id to answer; see :func:`uupl.elicit.plan.check_response`) and moves
        on. Anything invalid raises and changes nothing; the same answers sent again are
        accepted, other ones once the page is answered are :class:`AlreadyAnsweredError`."""
        self.submit_questions(step, answers)
        return self._after_submit()

    def submit_questions(self, step: object, answers: object) -> bool:
        """:meth:`answer_questions`' checks and commit, without what follows; returns
        whether the answers are new."""
        self.check_consent()
        step = check_index(step, "step")
        row = self.store.session(self.id)
        plan = row.plan or []
        if step >= len(plan) or plan[step]["kind"] != "questions":
            raise QueryNotAskedError(f"step {step} of this session is not a questions page")
        values = check_responses(plan[step]["questions"], answers)
        final = self._final_result(row=row) if step + 1 >= len(plan) else None
        return self.store.answer_questions(self.id, step, values, final)

    def _learned_of(self, page: dict[str, Any]) -> dict[str, Any] | None:
        """The learned function of the trial a questions page follows, for the questions
        that show it (``show = "learned"``; with ``"trajectory"``, and the robot's path
        planned from it), or ``None``."""
        shows = {q.get("show") for q in page["questions"]}
        if page.get("trial") is None or not shows & {"learned", "trajectory"}:
            return None
        trial = next((t for t in self.store.trials(self.id) if t.trial == page["trial"]),
                     None)
        if trial is None or trial.model_json is None:
            return None
        model = uupl.PreferenceModel.from_json(trial.model_json)
        view = learned_view(self.task, model, int((trial.result or {}).get("answers", 0)))
        if "trajectory" in shows:
            view["trajectory"] = planned(self.task, model)
        return view

    def _progress(self, row: SessionRecord, queries: list[QueryRecord],
                  pairs: list[CalibrationPair]) -> dict[str, int]:
        """Pages seen and pages in all: calibration pairs, every query (checks included)
        and every questions page. A trial still to come counts its fixed answers and
        checks (an adaptive one its ``initial`` answers, or those so far and a batch)."""
        done = sum(p.level is not None for p in pairs) + sum(q.choice is not None
                                                             for q in queries)
        total = len(pairs) if row.levels is not None else (
            self.config.calibration_pairs if self.config.calibration in ("run", "ask")
            and row.calibration_mode in (None, "run") else 0)
        steps = row.plan if row.plan is not None else [None]
        for k, st in enumerate(steps):
            if st is not None and st["kind"] == "questions":
                total += 1
                done += k < row.step or row.phase == "done"
                continue
            t = 0 if st is None else int(st["trial"])
            cfg = self.config if st is None else self._config_of(st)
            mine = [q for q in queries if q.trial == t]
            finished = row.phase == "done" or (st is not None and k < row.step)
            if finished:
                total += len(mine)
                continue
            learned = sum(q.kind == "model" and q.choice is not None for q in mine)
            if cfg.adaptive:
                planned = cfg.initial if learned < cfg.initial else learned + cfg.batch
                planned = min(planned, cfg.max_queries)
            else:
                planned = cfg.queries
            checks = sum(1 for c in (*cfg.repeat_checks, *cfg.dominated_checks)
                         if c < planned and (c >= 2 or c in cfg.dominated_checks))
            total += max(planned + checks, len(mine))
        return {"done": int(done), "total": int(max(total, done))}

    def decline(self) -> dict[str, Any]:
        """Records that the participant does not consent: the session ends, in phase
        ``declined`` (only before they agreed; sent again, it changes nothing)."""
        if not self.needs_consent:  # no consent text: nothing to decline, no way out
            raise WrongPhaseError("this study asks for no consent; there is none to decline")
        if self.consented:
            raise WrongPhaseError("the consent was given already")
        self.store.decline(self.id)
        self._refresh()
        if self.phase != "declined":
            raise WrongPhaseError(f"session {self.id} is in phase {self.phase!r}")
        return self.state()

    def outputs_missing(self) -> bool:
        """Whether the session is done but its output files are not all stored yet."""
        return (self.phase == "done"
                and set(self.store.file_names(self.id)) != set(outputs.FILES))

    def write_outputs(self, draw: outputs.Draw | None = None) -> bool:
        """Stores the output files of a finished session unless they are there already
        (idempotent; after a crash any later call writes them). Returns whether it wrote.
        ``draw`` makes the figure (:func:`outputs.render_outputs`)."""
        with self.lock:
            self._refresh()
            if not self.outputs_missing():
                return False
            # a session with a plan: its last trial's model (every trial's is stored)
            last = [t.model_json for t in self.store.trials(self.id)
                    if t.model_json is not None]
            model = (uupl.PreferenceModel.from_json(last[-1])
                     if self._row.plan is not None and last else self.model())
            files = outputs.render_outputs(self.store, self.id, self.task, model,
                                           self._row.result or {}, draw=draw)
            self.store.put_files(self.id, files)
            return True

    def result(self, model: uupl.PreferenceModel) -> dict[str, Any]:
        """The summary written at the end: best item or point, levels, counts."""
        return {
            "session": self.id,
            "participant": self.participant,
            "task": self.task.name,
            "answers": len(model.comparisons),
            "best": self._shown_best(
                self.task.best(model, seed=derived_seed(self.seed, 2, 1))),
            "ranking": self.task.ranking(model),
            "consistency": self.consistency(self.trial()),
            "levels": self._row.levels,
            "calibration": {"mode": self._row.calibration_mode,
                            "source": self._row.calibration_source,
                            "report": self._row.calibration_report},
            "model_coordinates": self.task.spec()["model_coordinates"],
            "bounds": {"lo": list(self.task.lo), "hi": list(self.task.hi)},
        }

    def _shown_best(self, best: dict[str, Any]) -> dict[str, Any]:
        """``best`` with its label as the participant saw options: the study's display
        rules (units, labels, no hidden feature; the page and the terminal show it at the
        end). ``features`` keeps every value."""
        if self.display is None:
            return best
        if "point" in best:  # a typed task's coordinates
            z = list(best["point"])
        else:  # a box's or an item's raw features
            z = self.task.to_model([list(best["features"].values())])[0].tolist()
        return {**best, "label": self.option(z, best.get("item"))["label"]}

    # ------------------------------------------------------------------ views
    def learned_map(self) -> dict[str, Any]:
        """The current learned function for display: a curve (1-D), a heat map (2-D) or
        the items ranked by mean, each with the unified standard deviation."""
        with self.lock:
            self._refresh()
            if self._row.plan is not None and self.trial_step() is None:
                # a questions page or the end: the trial just finished, not trial 0
                done = [(t.model_json, t.result) for t in self.store.trials(self.id)
                        if t.model_json is not None]
                if done:
                    text, result = done[-1]
                    return learned_view(self.task, uupl.PreferenceModel.from_json(text),
                                        int((result or {}).get("answers", 0)))
            model = self.model()
            return learned_view(self.task, model, self._model_answers)


def learned_view(task: ElicitTask, model: uupl.PreferenceModel,
                 answers: int) -> dict[str, Any]:
    """A learned function for display (:meth:`ElicitTask.learned_view`)."""
    return task.learned_view(model, answers)


def _seconds_since(started: str | None) -> float | None:
    """Seconds from the ISO time ``started`` to now."""
    if started is None:
        return None
    t0 = datetime.fromisoformat(started)
    return round((datetime.now(timezone.utc) - t0).total_seconds(), 3)


class SessionManager:
    """Creates and caches the sessions of one study's repository, one lock per session.

    ``seed`` is the base seed; with ``per_participant_seeds`` (the default) each
    participant's sessions run on :func:`participant_seed` of it, so participants see
    different calibration pairs and first queries; otherwise every session uses ``seed``.
    """

    def __init__(self, store: Store, task: ElicitTask, config: SessionConfig,
                 seed: int = 0, per_participant_seeds: bool = True,
                 enrollment: str = "open", needs_consent: bool = False,
                 plan: Callable[[int], list[dict[str, Any]] | None] | None = None,
                 study_hash: str | None = None, study_version: str | None = None,
                 pilot: bool = False, returning: str = "resume",
                 display: Display | None = None, robot: RobotSettings | None = None,
                 population: PopulationSettings | None = None) -> None:
        if enrollment not in ENROLLMENTS:
            raise ElicitError(f"enrollment must be one of {', '.join(ENROLLMENTS)}, got "
                              f"{enrollment!r}")
        self.store = store
        self.task = task
        self.config = config
        self.seed = seed
        self.per_participant_seeds = per_participant_seeds
        self.enrollment = enrollment
        self.needs_consent = needs_consent
        #: Makes a new session's plan from its place in the study (``None``: one trial).
        self.plan = plan
        self.study_hash = study_hash
        self.study_version = study_version
        #: Whether new sessions are marked as pilots (left out of exports and reports).
        self.pilot = pilot
        #: What a Prolific participant back with a new ``SESSION_ID`` gets:
        #: ``"resume"`` (their unfinished session), ``"restart"`` (a new one) or
        #: ``"refuse"`` (:class:`SessionExistsError`: only their link continues it).
        self.returning = returning
        #: What participants see of each option.
        self.display = display
        #: A robot performs each query's options first.
        self.robot = robot
        #: Builds the study's population snapshots (``[population]``), or ``None``.
        self.populations = None if population is None else PopulationBuilder(store,
                                                                             population)
        self._sessions: dict[str, ElicitationSession] = {}
        self._tokens: dict[str, str] = {}
        self._lock = threading.Lock()

    @classmethod
    def for_study(cls, store: Store, study: Any, pilot: bool = False) -> SessionManager:
        """The manager of a :class:`~uupl.elicit.study.Study`'s sessions in ``store``
        (``pilot``: every new session is marked as a pilot)."""
        return cls(store, study.task, study.config, seed=study.seed,
                   per_participant_seeds=study.per_participant_seeds,
                   enrollment=study.enrollment, needs_consent=bool(study.consent),
                   plan=study.plan_for(study.seed), study_hash=study.file_hash,
                   study_version=study.version, pilot=pilot, returning=study.returning,
                   display=study.display, robot=study.robot,
                   population=getattr(study, "population", None))

    def session_seed(self, participant: str) -> int:
        """The seed a new session of ``participant`` gets."""
        return participant_seed(self.seed, participant) if self.per_participant_seeds \
            else self.seed

    def overview(self) -> list[dict[str, Any]]:
        """Every session of the study with its progress, consistency, levels and token.
        Read only: listing never advances a session another worker may be serving."""
        return [{**r.as_dict(), "consistency": ElicitationSession(self.store, r.id).consistency()}
                for r in self.store.sessions()]

    def make_links(self, count: int, prefix: object = "p") -> list[dict[str, str]]:
        """``count`` new participants ``<prefix>001``, ... (skipping ids already taken),
        each with a session waiting behind its own token."""
        if not isinstance(prefix, str) or not 1 <= len(prefix) <= 20 or \
                not PARTICIPANT_RE.fullmatch(prefix):
            raise BadRequestError(f"prefix must be 1-20 letters, digits, '_' or '-', got "
                                  f"{str(prefix)[:40]!r}")
        taken = {r.participant for r in self.store.sessions()}
        out: list[dict[str, str]] = []
        width = max(3, len(str(count)))
        k = 0
        while len(out) < count:
            k += 1
            pid = f"{prefix}{k:0{width}d}"
            if pid in taken:
                continue
            s = self.start(pid, resume=False)
            out.append({"participant": pid, "session": s.id, "token": s.token})
        return out

    def by_token(self, token: object, recover: bool = True) -> ElicitationSession:
        """The session of a participant link's token (:class:`UnknownSessionError` for
        any token that is not one); see :meth:`get` for ``recover``. A token, once found,
        is remembered (tokens never change)."""
        sid = self._tokens.get(token) if isinstance(token, str) else None
        if sid is None:
            sid = self.store.session_by_token(token)
            with self._lock:
                if len(self._tokens) >= 100_000:
                    self._tokens.clear()
                self._tokens[str(token)] = sid
        return self.get(sid, recover=recover)

    def get(self, session_id: object, recover: bool = True) -> ElicitationSession:
        """The session ``session_id`` (:class:`UnknownSessionError` if there is none);
        with ``recover``, after :meth:`ElicitationSession.recover` (the web app leaves
        that to its preparer)."""
        sid = check_session_id(session_id)
        with self._lock:
            s = self._sessions.get(sid)
            if s is None:
                s = ElicitationSession(self.store, sid, self.needs_consent,  # raises if unknown
                                       self.display, self.robot)
                self._sessions[sid] = s
        if recover:
            s.recover()
        return s

    def enroll(self, participant: object = None, external: object = None,
               key: object = None) -> ElicitationSession:
        """A participant's start request under the study's enrolment rules: ``open``
        takes a typed id, ``links`` no start at all (:class:`EnrollmentError`), ``prolific``
        the ``PROLIFIC_PID`` of ``external`` (Prolific's ids, each a string of at most 100
        characters). ``key`` (32 URL-safe characters, the page's random key of this start)
        finds the session of the same start sent again; a session is never found by the
        participant id alone (:class:`SessionExistsError`). What follows is not prepared
        here (the web app's preparer does it)."""
        if self.enrollment == "links":
            raise EnrollmentError("this study is open through participant links only")
        if external is not None:
            if not isinstance(external, dict) or not all(
                    isinstance(k, str) and isinstance(v, str) and len(v) <= 100
                    for k, v in external.items()) or set(external) - set(PROLIFIC_KEYS):
                raise BadRequestError(f"external must map {', '.join(PROLIFIC_KEYS)} to "
                                      "strings of at most 100 characters")
        if participant is None and external and external.get("PROLIFIC_PID"):
            participant = external["PROLIFIC_PID"]
        if self.enrollment == "prolific":
            if not external or not external.get("PROLIFIC_PID"):
                raise EnrollmentError("this study is entered from Prolific (the link "
                                      "carries PROLIFIC_PID)")
            participant = external["PROLIFIC_PID"]
        pid = check_participant_id(participant)
        if key is not None and not (isinstance(key, str) and TOKEN_RE.fullmatch(key)):
            raise BadRequestError("key must be 32 letters, digits, '_' or '-'")
        # a Prolific participant back with a new SESSION_ID: their unfinished session,
        # unless the study says to start again
        exclusive = not (self.enrollment == "prolific" and self.returning == "resume")
        if self.enrollment == "prolific" and self.returning == "restart":
            return self.start(pid, resume=False, external=external or None,
                              start_key=key, recover=False)
        return self.start(pid, resume=True, external=external or None,
                          exclusive=exclusive, start_key=key, recover=False)

    def session_finished(self) -> None:
        """Tells the population builder a session finished (a new snapshot may be due;
        built on its own thread)."""
        if self.populations is not None:
            self.populations.poke()

    def sessions_missing_outputs(self) -> list[str]:
        """The finished sessions whose output files are not all stored (a worker or server
        killed before it wrote them), oldest first."""
        return self.store.sessions_missing_files(outputs.FILES)

    def start(self, participant: object, resume: bool = True,
              external: dict[str, str] | None = None,
              exclusive: bool = False, start_key: str | None = None,
              recover: bool = True) -> ElicitationSession:
        """The participant's unfinished session on this task (``resume``), or a new one;
        two processes starting the same participant at once get the same session.
        ``external`` (e.g. Prolific's ids) is stored with a new session, and finds the
        session of the same visit again, as ``start_key`` finds the session of the same
        start request sent again; with ``exclusive`` an unfinished session found
        by the participant id alone raises :class:`SessionExistsError` (see
        :meth:`Repository.create_session`)."""
        pid = check_participant_id(participant)
        spec = self.task.spec()
        with self._lock:
            sid = self.store.open_session(pid, spec) if resume and not exclusive else None
            if sid is None:
                if (self.config.calibration == "reuse"
                        and self.store.latest_calibration(pid) is None):
                    raise WrongPhaseError(f"participant {pid!r} has no earlier calibration "
                                          "to reuse")
                config, plan = self._with_population()
                sid = self.store.create_session(pid, spec, config,
                                                self.session_seed(pid), "calibration-choice",
                                                None, resume=resume, external=external,
                                                exclusive=exclusive, start_key=start_key,
                                                plan=plan, study_hash=self.study_hash,
                                                study_version=self.study_version,
                                                pilot=self.pilot)
        return self.get(sid, recover=recover)  # recover() makes the configured choice

    def _with_population(self) -> tuple[dict[str, Any],
                                        Callable[[int], list[dict[str, Any]] | None] | None]:
        """A new session's configuration and plan maker, with the newest population
        snapshot (if the study has one) in the configuration of the trials it serves: the
        session's own (a study of one trial) or its condition's. A failure to read it
        starts the session cold (logged), never refuses it."""
        config, plan = self.config.to_dict(), self.plan
        if self.populations is None:
            return config, plan
        try:
            version = self.populations.current()
        except Exception:  # noqa: BLE001 - the cold model, and say so
            LOG.warning("could not read the population snapshot; the session starts cold",
                        exc_info=True)
            return config, plan
        if version is None:
            return config, plan
        condition = self.populations.settings.condition
        if condition is None or plan is None:
            return {**config, "population": version}, plan
        base = plan

        def with_prior(ordinal: int) -> list[dict[str, Any]] | None:
            steps = base(ordinal)
            return None if steps is None else [
                {**st, "config": {**st["config"], "population": version}}
                if st["kind"] == "trial" and st.get("condition") == condition else st
                for st in steps]

        return config, with_prior


__all__ = [
    "CALIBRATION_MODES",
    "ENROLLMENTS",
    "LEVEL_NAMES",
    "PROLIFIC_KEYS",
    "SCORE_RANGE",
    "CalibrationFunction",
    "ElicitationSession",
    "SessionConfig",
    "SessionManager",
    "UnknownSessionError",
    "calibration_function",
    "check_level",
    "derived_seed",
    "participant_seed",
]
