"""A dry run of a study with simulated participants: ``uupl pilot STUDY.toml``.

:func:`run_pilot` runs the whole study file through the same session code as ``uupl
serve`` (:class:`~uupl.elicit.session.SessionManager` over a
:class:`~uupl.elicit.store.SqliteStore` in the output folder: the same database a real
study writes, every session marked as a pilot), with one simulated participant per
session answering every page the plan holds: consent, calibration pairs, queries (checks
included), and questions. It then writes each trial's accuracy against the participant's
hidden utility (``truth.json``), the simulated population (``pilot.json``) and the study
report (:func:`uupl.report.build_report`, pilot sessions included).

*The simulated population*

Participant ``k`` (from 0; id ``pilot001``, ``pilot002``, ...) has

- **a hidden utility** ``u(X)`` in the study's raw units. Your own is a function
  ``NAME(X, participant)`` in a Python file (``--utility FILE.py:NAME``): ``X`` an
  ``(n, d)`` array of options (a box's points, or the items' feature rows), ``participant``
  the :class:`SimulatedParticipant` (use its ``seed`` for variation between people); it
  returns one finite value per row. Without one (:class:`TaskUtility`):

  * built-in tasks (``thermal``, ``tabletop``): the task's ground truth
    (``uupl.sim.Task(name).reward``) with the participant's own variation: the input
    shifted by ``N(0, 0.05)`` box widths per feature, the output scaled by
    ``U(0.8, 1.2)``, plus one bump of ``+-0.15`` reward ranges, 0.15 box widths wide,
    at a random place;
  * a box (``bounds``): a random smooth function, the sum of ``min(2 + d, 6)`` Gaussian
    bumps (centres uniform in the box, widths ``U(0.12, 0.3)`` box widths, weights 1 for
    the first and ``U(-0.8, 0.8)`` for the others);
  * items: a random linear utility ``w . (x - lo) / (hi - lo)`` with ``w ~ N(0, 1)``
    per feature;
  * typed features (``[[features]]`` with ``type``): the box's sum of bumps over the
    ordered features (continuous, integer, binary, ordinal; their coordinates scaled to
    ``[0, 1]``), plus a random effect ``N(0, 0.5)`` per choice of each categorical
    feature. ``X`` holds the model's coordinates (a choice's index, 0 / 1 for a binary
    feature), as a utility file gets them too.

- **answer noise**: a probit choice, ``P(a) = Phi((u(a) - u(b)) / (s R))`` with ``R`` the
  utility's range over the evaluation points (below) and ``s ~ U(0.02, 0.08)`` per
  participant; a study that offers "no preference" gets it when the perceived gap (below)
  is under half the person's last cut.

- **its own use of the confidence levels**: the perceived relative gap
  ``g = |u(a) - u(b)| / R * exp(N(0, 0.2))`` against the person's cuts ``c1 > c2 > c3``:
  level 1 (very confident) when ``g >= c1``, 2 when ``g >= c2``, 3 when ``g >= c3``, else
  4. The cuts are the eight of the simulation's calibration study
  (:data:`uupl.robot.PARTICIPANT_CUTS`, from "nearly always very confident",
  ``[0.02, 0.01, 0.005]``, to cautious, ``[0.8, 0.6, 0.4]``; the library's default person
  is ``[0.25, 0.12, 0.04]``), taken in the order :data:`CUT_ORDER` (so any two
  participants are one over- and one under-confident, and every eight hold all eight),
  each multiplied by ``exp(N(0, 0.1))``. ``style`` says which side of the default they
  are on: ``over-confident`` (``c1 < 0.15``), ``under-confident`` (``c1 > 0.35``), else
  ``typical``. This is what the paper's calibration study found of real people:
  the same words mean different gaps to different participants.

- **calibration pairs** are answered with the same rule, the two shown scores taken as
  the utility (``R = 100``, the scores' range).

*Simulated ratings*

After a trial, a ``scale`` question from ``min`` to ``max`` is answered with
``round(clip(min + (max - min) * clip(r, 0, 1) + N(0, e (max - min)), min, max))``, where
``r`` is the trial's accuracy (below) and ``e ~ U(0.05, 0.15)`` per participant (so an
accuracy of 0.9 on the 1-10 scale is rated about 9); a ``likert`` question takes the
option at the same place among its options. After a condition, the mean accuracy of the
condition's trials so far stands for ``r``; on the start and end pages the middle of the
scale (with the same noise). Other kinds: a ``choice`` takes its first option, a
``number`` the middle of its ``min .. max`` (``min``, ``max`` or 0 when open; rounded if
whole numbers), a ``text`` is left empty when optional, else ``"(simulated)"``. These
answers are stored like real ones; ``truth.json`` and ``pilot.json`` say
``"simulated": true``, and the printed summary and the report's page label them
simulated (:data:`SIMULATED_NOTE`).

*Accuracy*

A trial's accuracy is the Pearson correlation of its final learned mean and the hidden
utility over the task's evaluation points (:func:`evaluation_points`): the grid of a 1-D
or 2-D box (201 or 41 x 41 points), 512 points drawn in a box of more features or in a
typed space (valid points only; seeded by the pilot's seed), or every item; 0 when
either is constant.

*``--quick``*

Shrinks the study for CI (:func:`quick_study`): at most :data:`QUICK_PARTICIPANTS`
participants, :data:`QUICK_QUERIES` answers per trial (an adaptive trial: ``initial`` at
most 5, ``batch`` at most 5, ``max_queries`` at most 10), :data:`QUICK_CALIBRATION`
calibration pairs (``min`` at most that); the design, conditions, trials and questions
are the file's. Its sessions carry the version ``<version>+quick``.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import importlib.util
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import uupl
from uupl import sim
from uupl._uupl import PARTICIPANT_CUTS as _PARTICIPANT_CUTS
from uupl.elicit.errors import ElicitError
from uupl.elicit.session import SCORE_RANGE, ElicitationSession, SessionManager
from uupl.elicit.store import SqliteStore
from uupl.elicit.store.sqlite import DB_NAME
from uupl.elicit.study import Study, load_study
from uupl.elicit.tasks import ElicitTask, SpaceTask

F64 = NDArray[np.float64]

#: The participants' cuts on the relative gap between levels 1 | 2 | 3 | 4: the
#: simulation's calibration study's eight people (``uupl.robot.PARTICIPANT_CUTS``, from
#: the Rust ``uupl_sim::PARTICIPANT_CUTS``).
PARTICIPANT_CUTS: tuple[tuple[float, float, float], ...] = tuple(
    (float(c[0]), float(c[1]), float(c[2])) for c in _PARTICIPANT_CUTS)
#: The order participants take :data:`PARTICIPANT_CUTS` in: over- and under-confident by
#: turns, every eight all eight.
CUT_ORDER = (0, 7, 3, 5, 1, 6, 2, 4)
#: Answer noise: the probit's scale as a fraction of the utility's range, per participant.
NOISE_RANGE = (0.02, 0.08)
#: Spread of the perceived gap (log scale) behind each level.
PERCEPTION_SD = 0.2
#: Spread of a participant's cuts around their type's (log scale).
CUT_JITTER = 0.1
#: Spread of a simulated rating, as a fraction of the scale's width, per participant.
RATING_NOISE_RANGE = (0.05, 0.15)
#: Evaluation points of a box above 2-D.
EVAL_POINTS = 512
#: ``--quick``: the most participants, answers per trial and calibration pairs.
QUICK_PARTICIPANTS = 2
QUICK_QUERIES = 5
QUICK_CALIBRATION = 10
#: The most participants of one pilot.
MAX_PARTICIPANTS = 1000
#: Id prefix of the simulated participants.
PARTICIPANT_PREFIX = "pilot"
#: What the pilot's report page says first.
SIMULATED_NOTE = ("A pilot with simulated participants (uupl pilot): every answer and "
                  "every rating in this report is simulated; see truth.json and pilot.json.")
#: The most pages one session may show before the pilot gives up on it.
MAX_PAGES = 100_000


class PilotError(ElicitError):
    """A pilot that cannot run: a bad utility file or function, an output folder that
    already holds sessions, or a session that stops moving."""

    code = "pilot"


@dataclass(frozen=True)
class SimulatedParticipant:
    """One simulated participant (see the module's docstring for the population)."""

    #: Place among the pilot's participants, from 0.
    index: int
    #: The participant id of their session (``pilot001``, ...).
    id: str
    #: Their own seed (a utility's variation between people should come from it).
    seed: int
    #: ``"over-confident"``, ``"typical"`` or ``"under-confident"``.
    style: str
    #: Cuts on the perceived relative gap between levels 1 | 2 | 3 | 4.
    cuts: tuple[float, float, float]
    #: Probit answer noise, as a fraction of the utility's range.
    noise: float
    #: Spread of a rating, as a fraction of the scale's width.
    rating_noise: float

    def as_dict(self) -> dict[str, Any]:
        """The participant as JSON-ready data."""
        return dataclasses.asdict(self)


#: A hidden utility: ``NAME(X, participant)`` -> one value per row of ``X`` (raw units).
Utility = Callable[[F64, SimulatedParticipant], ArrayLike]


def population(n: int, seed: int = 0) -> list[SimulatedParticipant]:
    """The first ``n`` simulated participants of a pilot seeded with ``seed``."""
    out = []
    for k in range(n):
        rng = np.random.default_rng([seed, k, 0x9170])
        base = np.array(PARTICIPANT_CUTS[CUT_ORDER[k % len(CUT_ORDER)]])
        cuts = np.sort(base * np.exp(rng.normal(0.0, CUT_JITTER, 3)))[::-1]
        cuts = np.minimum(cuts, 1.0)
        c1 = float(cuts[0])
        style = ("over-confident" if c1 < 0.15 else "under-confident" if c1 > 0.35
                 else "typical")
        out.append(SimulatedParticipant(
            index=k, id=f"{PARTICIPANT_PREFIX}{k + 1:03d}",
            seed=int(rng.integers(0, 2**63 - 1)), style=style,
            cuts=(round(c1, 6), round(float(cuts[1]), 6), round(float(cuts[2]), 6)),
            noise=round(float(rng.uniform(*NOISE_RANGE)), 6),
            rating_noise=round(float(rng.uniform(*RATING_NOISE_RANGE)), 6)))
    return out


# ---------------------------------------------------------------------------- utilities
def evaluation_points(task: ElicitTask, seed: int = 0) -> tuple[F64, F64]:
    """The points a trial's accuracy is measured on, in model coordinates and in raw
    units: a 1-D or 2-D box's grid, :data:`EVAL_POINTS` points drawn in a box of more
    features or in a typed space (points of the space, in its coordinates), or every
    item."""
    if isinstance(task, SpaceTask):
        grid = task.grid()
        Z = grid[0] if grid is not None else task.sample(EVAL_POINTS, seed)
        return Z, Z.copy()
    if task.kind == "items":
        Z = task.item_matrix()
        raw = np.array([it.features for it in task.items], dtype=np.float64)
        return Z, raw.reshape(len(task.items), task.dim)
    g = task.grid()
    Z = g[0] if g is not None else uupl.AdaptiveStop.probe_box(
        task.model_bounds, n=EVAL_POINTS, seed=seed)
    return Z, task.to_raw(Z)


def _bumps(z: F64, centres: F64, widths: F64, weights: F64) -> F64:
    d2 = ((z[:, None, :] - centres[None, :, :]) ** 2).sum(axis=2)
    out: F64 = (weights[None, :] * np.exp(-0.5 * d2 / widths[None, :] ** 2)).sum(axis=1)
    return out


class TaskUtility:
    """The default hidden utility of a task (see the module's docstring): the ground truth
    of a built-in task with each participant's variation, a random sum of bumps in a box,
    or a random linear utility over items. Deterministic in the participant's seed."""

    def __init__(self, task: ElicitTask) -> None:
        self.task = task
        self.lo = np.asarray(task.lo, dtype=np.float64)
        span = np.asarray(task.hi, dtype=np.float64) - self.lo
        self.span = np.where(span > 0, span, 1.0)
        self.truth = sim.Task(task.kind) if task.kind in ("thermal", "tabletop") else None
        #: Which features are categorical (a typed task's; their coordinates are indices).
        self._categorical = np.array(
            [f["kind"] == "categorical" for f in task.features] if isinstance(task, SpaceTask)
            else [False] * task.dim, dtype=bool)
        self._params: dict[int, dict[str, Any]] = {}

    def describe(self) -> str:
        """Where the utility comes from, in a few words."""
        if self.truth is not None:
            return f"the {self.task.kind} task's ground truth with per-participant variation"
        if self.task.kind == "items":
            return "a random linear utility over the items' features per participant"
        if self._categorical.any():
            return ("a random sum of Gaussian bumps over the ordered features and a random "
                    "effect per choice of each categorical feature, per participant")
        return "a random sum of Gaussian bumps in the box per participant"

    def params(self, p: SimulatedParticipant) -> dict[str, Any]:
        """The participant's own draw of the utility's parameters."""
        got = self._params.get(p.seed)
        if got is not None:
            return got
        rng = np.random.default_rng([p.seed, 0xB0B])
        d = self.task.dim
        if self.truth is not None:
            got = {"shift": rng.normal(0.0, 0.05, d), "scale": rng.uniform(0.8, 1.2),
                   "bump": rng.choice([-1.0, 1.0]) * 0.15 * self.truth.reward_range,
                   "centre": rng.uniform(0.0, 1.0, d)}
        elif self.task.kind == "items":
            got = {"w": rng.normal(0.0, 1.0, d)}
        else:
            j = min(2 + d, 6)
            weights = rng.uniform(-0.8, 0.8, j)
            weights[0] = 1.0
            got = {"centres": rng.uniform(0.0, 1.0, (j, d)),
                   "widths": rng.uniform(0.12, 0.3, j), "weights": weights}
            if self._categorical.any():  # one effect per choice of each categorical feature
                got["effects"] = [rng.normal(0.0, 0.5, int(self.span[k]) + 1)
                                  for k in np.flatnonzero(self._categorical)]
        self._params[p.seed] = got
        return got

    def __call__(self, X: F64, participant: SimulatedParticipant) -> F64:
        """The participant's utility of each row of ``X`` (raw units)."""
        p = self.params(participant)
        z = (np.atleast_2d(np.asarray(X, dtype=np.float64)) - self.lo) / self.span
        if self.truth is not None:
            shifted = np.clip(z + p["shift"], 0.0, 1.0) * self.span + self.lo
            base = p["scale"] * np.asarray(self.truth.reward(shifted), dtype=np.float64)
            bump = _bumps(z, p["centre"][None, :], np.array([0.15]), np.array([p["bump"]]))
            out: F64 = base + bump
            return out
        if self.task.kind == "items":
            lin: F64 = z @ p["w"]
            return lin
        cat = self._categorical
        if not cat.any():
            return _bumps(z, p["centres"], p["widths"], p["weights"])
        x = np.atleast_2d(np.asarray(X, dtype=np.float64))
        out = _bumps(z[:, ~cat], p["centres"][:, ~cat], p["widths"], p["weights"])
        for effect, k in zip(p["effects"], np.flatnonzero(cat), strict=True):
            idx = np.clip(np.rint(x[:, k] - self.lo[k]).astype(int), 0, len(effect) - 1)
            out = out + effect[idx]
        return out


def load_utility(spec: str) -> Utility:
    """The function ``NAME`` of the Python file ``FILE.py`` named by ``"FILE.py:NAME"``;
    :class:`PilotError` (one line) for a malformed spec, a missing file, a file that
    fails to run, or a ``NAME`` it does not define as a function."""
    path_text, sep, name = spec.rpartition(":")
    if not sep or not path_text or not name:
        raise PilotError(f"--utility must be FILE.py:NAME, got {spec!r}")
    path = Path(path_text)
    if not path.is_file():
        raise PilotError(f"utility file {path_text!r} does not exist")
    mod_name = f"_uupl_pilot_utility_{abs(hash(str(path.resolve())))}"
    module_spec = importlib.util.spec_from_file_location(mod_name, path)
    if module_spec is None or module_spec.loader is None:
        raise PilotError(f"utility file {path_text!r} is not a Python file")
    module = importlib.util.module_from_spec(module_spec)
    # as `python FILE.py` would: its folder importable, the module known by its name
    folder = str(path.resolve().parent)
    sys.modules[mod_name] = module
    sys.path.insert(0, folder)
    try:
        module_spec.loader.exec_module(module)
    except Exception as e:  # noqa: BLE001 - any error of the user's file, in one line
        sys.modules.pop(mod_name, None)
        raise PilotError(f"utility file {path_text!r} failed to run "
                         f"({type(e).__name__}: {e})") from None
    finally:
        if folder in sys.path:
            sys.path.remove(folder)
    fn = getattr(module, name, None)
    if fn is None:
        names = sorted(k for k, v in vars(module).items()
                       if callable(v) and not k.startswith("_")
                       and getattr(v, "__module__", None) == mod_name)
        raise PilotError(f"utility file {path_text!r} has no function {name!r} "
                         f"(functions in it: {', '.join(names) or 'none'})")
    if not callable(fn):
        raise PilotError(f"{name!r} in utility file {path_text!r} is not a function")
    utility: Utility = fn
    return utility


class HiddenUtility:
    """A participant's utility, checked: one finite value per row, else
    :class:`PilotError` naming the function."""

    def __init__(self, fn: Utility, participant: SimulatedParticipant, name: str) -> None:
        self.fn = fn
        self.participant = participant
        self.name = name

    def __call__(self, X: ArrayLike) -> F64:
        """The utility of each row of ``X`` (raw units), checked."""
        X = np.atleast_2d(np.asarray(X, dtype=np.float64))
        try:
            raw = self.fn(X.copy(), self.participant)
            v = np.asarray(raw, dtype=np.float64)
        except PilotError:
            raise
        except Exception as e:  # noqa: BLE001 - the user's function, in one line
            raise PilotError(f"utility {self.name} raised {type(e).__name__}: {e}") from None
        n = len(X)
        if v.shape == (n, 1):
            v = v[:, 0]
        if v.shape != (n,):
            raise PilotError(f"utility {self.name} returned shape {v.shape} for {n} rows; "
                             f"it must return one value per row of X, shape ({n},)")
        if not np.all(np.isfinite(v)):
            bad = int(np.flatnonzero(~np.isfinite(v))[0])
            raise PilotError(f"utility {self.name} returned {v[bad]} (not finite) at "
                             f"{X[bad].tolist()}")
        return v


# ---------------------------------------------------------------------------- answers
def _phi(x: float) -> float:
    return 0.5 * math.erfc(-x / math.sqrt(2.0))


class Answerer:
    """How one simulated participant answers every page (see the module's docstring);
    its random stream is its own, so the same seed gives the same answers."""

    def __init__(self, participant: SimulatedParticipant, utility: HiddenUtility,
                 utility_range: float) -> None:
        self.p = participant
        self.u = utility
        self.range = utility_range
        self.rng = np.random.default_rng([participant.seed, 0xA45])

    def level(self, gap: float) -> int:
        """The level for a relative gap ``gap`` as this participant perceives it."""
        g = abs(gap) * math.exp(PERCEPTION_SD * float(self.rng.normal()))
        c1, c2, c3 = self.p.cuts
        return 1 if g >= c1 else 2 if g >= c2 else 3 if g >= c3 else 4

    def calibration(self, score_a: float, score_b: float) -> int:
        """The level for a calibration pair of two shown scores."""
        return self.level((score_a - score_b) / SCORE_RANGE)

    def query(self, a: Sequence[float], b: Sequence[float],
              ties: bool) -> tuple[str, int]:
        """The choice (``"a"``, ``"b"`` or ``"tie"``) and level for options ``a`` and
        ``b`` (raw features)."""
        ua, ub = (float(v) for v in self.u(np.array([a, b], dtype=np.float64)))
        d = (ua - ub) / self.range
        pick_a = float(self.rng.random()) < _phi(d / self.p.noise)
        level = self.level(d)
        if ties and abs(d) < 0.5 * self.p.cuts[2]:
            return "tie", level
        return ("a" if pick_a else "b"), level

    def rating(self, q: dict[str, Any], accuracy: float | None) -> Any:
        """The answer to question ``q`` (:meth:`~uupl.elicit.plan.Question.public`) of a
        page after a trial of ``accuracy`` (``None``: a start or end page)."""
        kind = q["kind"]
        place = 0.5 if accuracy is None else min(max(accuracy, 0.0), 1.0)
        if kind == "scale":
            lo, hi = float(q["min"]), float(q["max"])
            v = lo + (hi - lo) * place + float(self.rng.normal(0.0, self.p.rating_noise)) * (
                hi - lo)
            return int(round(min(max(v, lo), hi)))
        if kind == "likert":
            n = len(q["options"])
            k = place * (n - 1) + float(self.rng.normal(0.0, self.p.rating_noise)) * (n - 1)
            return q["options"][int(round(min(max(k, 0.0), n - 1)))]
        if kind == "choice":
            return q["options"][0]
        if kind == "number":
            low, high = q.get("min"), q.get("max")
            mid = (low + high) / 2 if low is not None and high is not None else (
                low if low is not None else high if high is not None else 0.0)
            return int(round(mid)) if q.get("integer") else float(mid)
        if kind == "text":
            return "(simulated)" if q["required"] else ""
        if q["required"]:
            raise PilotError(f"question {q['id']!r}: the pilot cannot answer a required "
                             f"question of kind {kind!r}")
        return None


# ---------------------------------------------------------------------------- the study
def quick_study(study: Study) -> Study:
    """``study`` shrunk for CI (see the module's docstring): answers per trial, adaptive
    trials and calibration pairs capped; the version marked ``+quick``."""

    def shrink(values: dict[str, Any]) -> dict[str, Any]:
        out = dict(values)
        if "queries" in out:
            out["queries"] = min(int(out["queries"]), QUICK_QUERIES)
        if "initial" in out:
            out["initial"] = min(int(out["initial"]), QUICK_QUERIES)
        if "batch" in out:
            out["batch"] = min(int(out["batch"]), QUICK_QUERIES)
        if "max_queries" in out:
            initial = int(out.get("initial", QUICK_QUERIES))
            out["max_queries"] = max(min(int(out["max_queries"]), 2 * QUICK_QUERIES),
                                     initial)
        return out

    cfg = study.config
    pairs = min(cfg.calibration_pairs, QUICK_CALIBRATION)
    floor = None if cfg.calibration_min is None else min(cfg.calibration_min, pairs)
    config = dataclasses.replace(
        cfg, **shrink({k: getattr(cfg, k) for k in ("queries", "initial", "batch",
                                                    "max_queries")}),
        calibration_pairs=pairs, calibration_min=floor)
    design = study.design
    if design is not None:
        conditions = tuple(dataclasses.replace(c, options=tuple(shrink(dict(c.options)).items()))
                           for c in design.conditions)
        design = dataclasses.replace(design, conditions=conditions)
    version = f"{study.version or '1'}+quick"
    digest = None if study.file_hash is None else hashlib.sha256(
        f"{study.file_hash}+quick".encode()).hexdigest()
    return dataclasses.replace(study, config=config, design=design, version=version,
                               file_hash=digest)


@dataclass
class PilotResult:
    """What :func:`run_pilot` did and wrote."""

    #: The output folder: the database, ``truth.json``, ``pilot.json`` and ``report/``.
    out_dir: Path
    #: The SQLite database (``uupl report --data OUT_DIR`` reads it).
    database: Path
    #: The simulated participants, in session order.
    participants: list[SimulatedParticipant]
    #: Their sessions' ids, in the same order.
    sessions: list[str]
    #: One row per finished trial: session, participant, trial, condition, repetition,
    #: answers, accuracy, simulated.
    truth: list[dict[str, Any]]
    #: Seconds the sessions took (every answer through the session code).
    seconds: float
    #: Seconds the report took (``None`` when no report was written).
    report_seconds: float | None = None
    #: The report's HTML page, or ``None`` when the report could not be made.
    report: Path | None = None
    #: Why the report is missing, if it is.
    report_note: str | None = None
    #: Pages each session answered, by kind (calibration, query, questions).
    pages: list[dict[str, int]] = field(default_factory=list)
    #: The study's conditions, in the file's order (``[""]`` without conditions).
    conditions: list[str] = field(default_factory=list)
    #: What each session's calibration produced, in session order: ``participant``,
    #: ``session``, ``style``, the participant's hidden ``cuts``, ``mode``, the levels
    #: ``u`` and, for a graded session, ``graded`` (the calibrated cuts, width, counts and
    #: log-likelihood, or the error and the cuts used instead; ``None`` when not fitted).
    calibrations: list[dict[str, Any]] = field(default_factory=list)

    def by_condition(self) -> dict[str, dict[str, float]]:
        """Mean accuracy, its sd and mean answers per condition (the file's order)."""
        out: dict[str, dict[str, float]] = {}
        seen = {str(r["condition"]) for r in self.truth}
        names = [c for c in self.conditions if c in seen] + sorted(
            seen - set(self.conditions))
        for name in names:
            acc = np.array([r["accuracy"] for r in self.truth if str(r["condition"]) == name])
            ans = np.array([r["answers"] for r in self.truth if str(r["condition"]) == name])
            out[name] = {"trials": float(len(acc)), "accuracy": float(acc.mean()),
                         "sd": float(acc.std(ddof=1)) if len(acc) > 1 else 0.0,
                         "answers": float(ans.mean())}
        return out


def _accuracy(model_json: str, Z: F64, truth: F64) -> float:
    """Pearson r of the learned mean and the hidden utility (0 when either is flat)."""
    mean = uupl.PreferenceModel.from_json(model_json).predict(Z)[0]
    if float(np.std(mean)) == 0.0 or float(np.std(truth)) == 0.0:
        return 0.0
    return float(np.clip(np.corrcoef(mean, truth)[0, 1], -1.0, 1.0))


class _Run:
    """One simulated participant through one session."""

    def __init__(self, session: ElicitationSession, answerer: Answerer, Z: F64,
                 truth: F64) -> None:
        self.s = session
        self.plan = session.store.session(session.id).plan or []
        self.ans = answerer
        self.Z = Z
        self.truth = truth
        self.acc: dict[int, float] = {}
        self.pages = {"calibration": 0, "query": 0, "questions": 0}

    def accuracy(self, trial: int) -> float:
        """The accuracy of the session's finished ``trial``."""
        if trial not in self.acc:
            rec = next((t for t in self.s.store.trials(self.s.id) if t.trial == trial), None)
            if rec is None or rec.model_json is None:
                raise PilotError(f"session {self.s.id}: trial {trial} has no final model")
            self.acc[trial] = _accuracy(rec.model_json, self.Z, self.truth)
        return self.acc[trial]

    def page_accuracy(self, page: dict[str, Any]) -> float | None:
        """What stands for the accuracy on a questions page (see the module)."""
        if page.get("trial") is None:
            return None
        if page.get("when") == "after_condition":
            trials = [int(st["trial"]) for st in self.plan
                      if st["kind"] == "trial" and st["condition"] == page["condition"]
                      and int(st["trial"]) <= int(page["trial"])]
            return float(np.mean([self.accuracy(t) for t in trials]))
        return self.accuracy(int(page["trial"]))

    def run(self) -> dict[str, Any]:
        """Answers every page until the session is done; returns the final state."""
        s = self.s
        if s.needs_consent and not s.consented:
            s.consent()
        state = s.state()
        for _ in range(MAX_PAGES):
            if state.get("warning"):
                raise PilotError(f"session {s.id}: {state['warning']}")
            phase, pending = state["phase"], state["pending"]
            if phase == "done":
                return state
            if phase == "declined":
                raise PilotError(f"session {s.id} was declined")
            if phase == "calibration-choice":
                state = s.choose_calibration("run")
                continue
            if pending is None:
                state = s.prepare()
                if state["pending"] is None and state["phase"] == phase:
                    raise PilotError(f"session {s.id} is in phase {phase!r} with nothing "
                                     "to answer")
                continue
            kind = pending["kind"]
            self.pages[kind] = self.pages.get(kind, 0) + 1
            if kind == "calibration":
                state = s.answer_calibration(
                    pending["index"], self.ans.calibration(pending["score_a"],
                                                           pending["score_b"]))
            elif kind == "query":
                # the options' stored values (the page leaves hidden features out)
                q = next(q for q in s.store.queries(s.id) if q.idx == pending["index"])
                choice, level = self.ans.query(s.task.raw_option(q.za, q.item_a),
                                               s.task.raw_option(q.zb, q.item_b),
                                               bool(state.get("allow_ties")))
                if s.must_watch:  # a simulated person watches both options to the end
                    for side in ("a", "b"):
                        s.report_watched(pending["index"], side)
                state = s.answer(pending["index"], choice,
                                 level if state["confidence"] else None)
            elif kind == "questions":
                page = s.step() or {}
                acc = self.page_accuracy(page)
                state = s.answer_questions(
                    pending["step"], {q["id"]: self.ans.rating(q, acc)
                                      for q in pending["questions"]})
            else:
                raise PilotError(f"session {s.id}: cannot answer a page of kind {kind!r}")
        raise PilotError(f"session {s.id} did not end within {MAX_PAGES} pages")


def _utility_fn(utility: str | Utility | None, task: ElicitTask) -> tuple[Utility, str]:
    if utility is None:
        default = TaskUtility(task)
        return default, default.describe()
    if isinstance(utility, str):
        return load_utility(utility), utility
    return utility, getattr(utility, "__name__", repr(utility))


def run_pilot(study_path: str | Path, participants: int, out_dir: str | Path,
              utility: str | Utility | None = None, seed: int = 0, quick: bool = False,
              report: bool = True, outputs: bool = True, workers: int = 1,
              log: Callable[[str], object] | None = None) -> PilotResult:
    """Runs the study file ``study_path`` with ``participants`` simulated participants
    through the session code, into a new SQLite database in ``out_dir``, and writes
    ``truth.json``, ``pilot.json`` and (``report``) the study report in
    ``out_dir/report``.

    ``utility`` is the hidden utility: ``"FILE.py:NAME"``, a function ``NAME(X,
    participant)``, or ``None`` for the task's default (see the module's docstring).
    ``seed`` draws the population and every answer (the same seed gives the same
    answers). ``quick`` shrinks the study (:func:`quick_study`). ``outputs`` stores each
    finished session's output files, as the server does. ``workers`` runs that many
    participants at once, in threads (the same answers: each participant's come from
    their own random stream; a utility must then be safe to call from several threads).
    ``log`` receives progress lines.

    Raises :class:`~uupl.elicit.study.StudyFileError` for a study file that cannot be
    used and :class:`PilotError` for a bad utility, an output folder that already holds
    sessions, or a session that stops moving.
    """
    if isinstance(participants, bool) or not isinstance(participants, int) or not (
            1 <= participants <= MAX_PARTICIPANTS):
        raise PilotError(f"participants must be in 1..{MAX_PARTICIPANTS}, got {participants!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise PilotError(f"seed must be in 0..2^63-1, got {seed!r}")
    if isinstance(workers, bool) or not isinstance(workers, int) or not 1 <= workers <= 64:
        raise PilotError(f"workers must be in 1..64, got {workers!r}")
    study = load_study(study_path)
    if quick:
        study = quick_study(study)
        participants = min(participants, QUICK_PARTICIPANTS)
    task = study.task
    fn, source = _utility_fn(utility, task)
    out = Path(out_dir)
    if (out / DB_NAME).exists():
        existing = SqliteStore(out)
        try:
            n = len(existing.sessions())
        finally:
            existing.close()
        if n:
            raise PilotError(f"{out} already holds a study database with {n} sessions; "
                             "give --out a new folder")
    people = population(participants, seed)
    Z, raw = evaluation_points(task, seed)
    # every participant's utility is checked before any session starts
    hidden = []
    for p in people:
        u = HiddenUtility(fn, p, source)
        truth = u(raw)
        spread = float(truth.max() - truth.min())
        if not spread > 0.0:
            raise PilotError(f"utility {source} is constant over the task's {len(raw)} "
                             f"evaluation points for participant {p.id}")
        hidden.append((u, truth, spread))
    store = SqliteStore(out)
    try:
        manager = SessionManager.for_study(store, study, pilot=True)
        t0 = time.perf_counter()
        sessions = [manager.start(p.id, resume=False) for p in people]

        def one(k: int) -> tuple[list[dict[str, Any]], dict[str, int]]:
            p, s, (u, truth, spread) = people[k], sessions[k], hidden[k]
            run = _Run(s, Answerer(p, u, spread), Z, truth)
            run.run()
            if outputs:
                s.write_outputs()
            mine = [{"session": s.id, "participant": p.id, "trial": t.trial,
                     "condition": t.condition, "repetition": t.repetition,
                     "answers": int((t.result or {}).get("answers", 0)),
                     "accuracy": run.accuracy(t.trial), "simulated": True}
                    for t in store.trials(s.id) if t.model_json is not None]
            if s.trial_step() is None and not mine:  # a study of one model per session
                row = store.session(s.id)
                mine.append({"session": s.id, "participant": p.id, "trial": 0,
                             "condition": "", "repetition": 0,
                             "answers": int((row.result or {}).get("answers", 0)),
                             "accuracy": _accuracy(s.model().to_json(), Z, truth),
                             "simulated": True})
            if log is not None:
                cal = _calibration(store, p, s.id)
                log(f"{p.id} ({p.style}, cuts {list(p.cuts)}): session {s.id} done, "
                    f"{sum(run.pages.values())} pages, mean accuracy "
                    f"{np.mean([r['accuracy'] for r in mine]):.3f}{_describe(cal)}")
            return mine, dict(run.pages)

        if workers == 1:
            done = [one(k) for k in range(len(people))]
        else:
            with ThreadPoolExecutor(max_workers=workers) as pool:
                done = list(pool.map(one, range(len(people))))
        rows = [r for mine, _ in done for r in mine]
        calibrations = [_calibration(store, p, s.id)
                        for p, s in zip(people, sessions, strict=True)]
        pages = [pg for _, pg in done]
        seconds = time.perf_counter() - t0
        out.mkdir(parents=True, exist_ok=True)
        (out / "truth.json").write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
        meta = {"simulated": True, "study": str(study_path), "study_version": study.version,
                "quick": quick, "seed": seed, "utility": source, "seconds": round(seconds, 3),
                "participants": [{**p.as_dict(), "session": s.id,
                                  "calibration": {k: c[k] for k in ("mode", "u", "graded")}}
                                 for p, s, c in zip(people, sessions, calibrations,
                                                    strict=True)]}
        (out / "pilot.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
        result = PilotResult(out_dir=out, database=store.path, participants=people,
                             sessions=[s.id for s in sessions], truth=rows, seconds=seconds,
                             pages=pages, conditions=[""] if study.design is None else
                             [c.name for c in study.design.conditions],
                             calibrations=calibrations)
        if report:
            _report(store, result)
        return result
    finally:
        store.close()


def _calibration(store: SqliteStore, p: SimulatedParticipant, session: str) -> dict[str, Any]:
    """What session ``session``'s calibration produced (see :attr:`PilotResult.calibrations`)."""
    row = store.session(session)
    report = row.calibration_report or {}
    return {"participant": p.id, "session": session, "style": p.style, "cuts": list(p.cuts),
            "mode": row.calibration_mode, "u": row.levels, "graded": report.get("graded")}


def _describe(cal: dict[str, Any]) -> str:
    """``cal``'s graded cuts for a log line (empty when none were fitted)."""
    g = cal.get("graded")
    if not isinstance(g, dict):
        return ""
    if "cuts" not in g:
        return f"; graded calibration failed ({g.get('error')}), {g.get('used')}"
    cuts = ", ".join(f"{c:.3f}" for c in g["cuts"])
    return f"; calibrated graded cuts [{cuts}], width {g['width']:.3f}"


def _report(store: SqliteStore, result: PilotResult) -> None:
    """Writes the study report into ``out_dir/report`` (when :mod:`uupl.report` is
    there), pilot sessions included, with the accuracies."""
    try:
        from uupl.report import build_report
    except ImportError as e:  # pragma: no cover - the report module is optional
        result.report_note = f"no report: uupl.report is not available ({e})"
        return
    truth = {(str(r["session"]), int(r["trial"])): float(r["accuracy"]) for r in result.truth}
    t0 = time.perf_counter()
    paths = build_report(store, result.out_dir / "report", include_pilot=True, truth=truth)
    result.report_seconds = time.perf_counter() - t0
    result.report = Path(paths.html)
    # the page says that its answers and ratings are simulated (until the report can be
    # told so itself)
    page = result.report.read_text(encoding="utf-8")
    head = "<h1>Study report</h1>"
    if head in page and SIMULATED_NOTE not in page:
        result.report.write_text(page.replace(head, f"{head}\n<p><strong>{SIMULATED_NOTE}"
                                              "</strong></p>", 1), encoding="utf-8")


# ---------------------------------------------------------------------------- command
def add_command(sub: Any) -> None:
    """Registers ``uupl pilot`` on the ``uupl`` parser's subcommands."""
    p = sub.add_parser(
        "pilot", help="a dry run of a study file with simulated participants",
        description="Runs the whole study through the same session code as uupl serve "
        "with simulated participants (each with a hidden utility, answer noise and their "
        "own use of the confidence levels; see docs/pilot.md), into a new SQLite "
        "database in --out (sessions marked pilot), and writes truth.json (each trial's "
        "accuracy against the hidden utility), pilot.json (the simulated population) and "
        "the study report in OUT/report. Ratings are simulated.")
    p.add_argument("study", metavar="STUDY.toml", help="the study file")
    p.add_argument("--participants", type=int, default=8, metavar="N",
                   help="simulated participants (8, as in the paper)")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="a new folder for the database, truth.json and the report")
    p.add_argument("--utility", metavar="FILE.py:NAME", default=None,
                   help="the hidden utility: NAME(X, participant) in FILE.py, one value per "
                   "row of X (raw units); default: the task's ground truth with "
                   "per-participant variation (built-in tasks), random bumps (a box) or a "
                   "random linear utility (items)")
    p.add_argument("--seed", type=int, default=0, help="seed of the population and answers (0)")
    p.add_argument("--quick", action="store_true",
                   help=f"for CI: at most {QUICK_PARTICIPANTS} participants, "
                   f"{QUICK_QUERIES} answers per trial (adaptive: initial and batch at most "
                   f"{QUICK_QUERIES}, max_queries at most {2 * QUICK_QUERIES}) and "
                   f"{QUICK_CALIBRATION} calibration pairs; the design, trials and questions "
                   "unchanged")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="run N participants at once, in threads (1); the same answers, but "
                   "--utility must then be safe to call from several threads")
    p.add_argument("--no-report", action="store_true", help="skip the report")
    p.set_defaults(run=run_command)


def run_command(args: argparse.Namespace) -> int:
    """``uupl pilot``: runs the pilot and prints a summary; errors are one line on stderr
    and exit 2."""
    try:
        result = run_pilot(args.study, args.participants, args.out, utility=args.utility,
                           seed=args.seed, quick=args.quick, report=not args.no_report,
                           workers=args.workers, log=lambda line: print(line, file=sys.stderr))
    except (ElicitError, OSError) as e:
        print(f"uupl: error: {e}", file=sys.stderr)
        return 2
    n = len(result.participants)
    print(f"{n} simulated participants, {len(result.truth)} trials in "
          f"{result.seconds:.1f} s; database {result.database}")
    table = result.by_condition()
    w = max([9, *(len(name) for name in table)])
    print(f"{'condition':<{w}}  trials  accuracy (mean +- sd)  answers")
    for name, c in table.items():
        print(f"{name or '-':<{w}}  {int(c['trials']):>6}  {c['accuracy']:>8.3f} +- "
              f"{c['sd']:.3f}       {c['answers']:>6.1f}")
    graded = [c for c in result.calibrations if isinstance(c.get("graded"), dict)]
    if graded:
        print("calibrated graded cuts (c0 > c1 > c2 and width, in prior sd of f: the score "
              "range is 0.61) per participant (hidden cuts on |gap| / range):")
        for c in graded:
            print(f"  {c['participant']} ({c['style']}, hidden cuts {c['cuts']}){_describe(c)}")
    print(f"accuracies: {result.out_dir / 'truth.json'}; every rating is simulated "
          f"(docs/pilot.md)")
    if result.report is not None:
        print(f"report: {result.report} ({result.report_seconds:.1f} s)")
    elif result.report_note:
        print(result.report_note)
    return 0


__all__ = ["CUT_ORDER", "EVAL_POINTS", "NOISE_RANGE", "PARTICIPANT_CUTS", "QUICK_CALIBRATION",
           "QUICK_PARTICIPANTS", "QUICK_QUERIES", "SIMULATED_NOTE", "Answerer",
           "HiddenUtility", "PilotError", "PilotResult", "SimulatedParticipant", "TaskUtility",
           "Utility", "add_command", "evaluation_points", "load_utility", "population",
           "quick_study", "run_command", "run_pilot"]
