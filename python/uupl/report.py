"""The study report: what a study's records say, per trial, per rating, per participant
and per condition.

:func:`build_report` reads a study's store and writes into one folder

- ``trials.csv``: one row per finished trial (:data:`TRIAL_COLUMNS`);
- ``ratings.csv``: every answer to every questions page, in long format
  (:data:`RATING_COLUMNS`);
- ``participants.csv``: one row per session, finished or not (:data:`PARTICIPANT_COLUMNS`):
  the calibrated levels ``u1..u4`` and, for a session whose likelihood is graded, the
  graded cuts and width its calibration fitted (``graded_c0..graded_c2``,
  ``graded_width``; empty when skipped or failed);
- ``comparison.csv``: the within-participant comparison of the conditions
  (:data:`COMPARISON_COLUMNS`, :func:`compare_conditions`);
- ``figures/``: accuracy and each numeric question per condition, in the style of the
  paper's Fig. 5(b)-(c), and each session's learned functions (a panel per trial);
- ``populations.csv`` (a study with ``[population]`` that built a prior): one row per
  population snapshot (:data:`POPULATION_COLUMNS`), and a figure of the newest one per
  condition (where people agree and disagree); the trials table's ``population`` column
  says which trials started from which snapshot;
- ``report.html``: one self-contained page holding all of it (figures embedded).

:func:`load` gives the same tables in Python (:class:`Tables`, with pandas DataFrames
when pandas is installed); ``uupl report`` is the command (:func:`add_command`).

The comparison follows the within-participant design: every participant's outcome is
first averaged over their repetitions of a condition, then conditions are compared over
participants. For two conditions ``A`` and ``B`` the paired differences are
``d_i = mean_i(A) - mean_i(B)`` over the participants with both. The test is the Wilcoxon
signed-rank test (``scipy.stats.wilcoxon``: two-sided, zero differences dropped, the exact
distribution for small samples without ties, else the normal approximation), and the
effect size is the matched-pairs rank-biserial correlation (Kerby, 2014)::

    r = (T+ - T-) / (T+ + T-)

where ``T+`` and ``T-`` are the sums of the ranks of ``|d_i|`` (average ranks for ties,
zeros dropped) over the positive and the negative differences: ``r = 1`` when ``A`` is
higher for every participant, ``-1`` when ``B`` is.
"""

from __future__ import annotations

import argparse
import base64
import html
import importlib
import io
import json
import math
import re
import sys
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from uupl.elicit.errors import ElicitError

if TYPE_CHECKING:
    from uupl.elicit.store import SessionRecord, Store

#: The columns of ``trials.csv``.
TRIAL_COLUMNS = ("participant", "session", "study_version", "condition", "trial",
                 "repetition", "position", "answers", "seconds", "best", "best_mean",
                 "best_sd", "consistency", "attention", "accuracy", "population")
#: The columns of ``populations.csv``: one row per population snapshot the study built
#: (``[population]``), with what its fit found and the sessions that started from it.
POPULATION_COLUMNS = ("scope", "version", "created_at", "people", "answers", "split",
                      "shared_variance", "deviation_variance", "fitted_from", "started")
#: The columns of ``ratings.csv``.
RATING_COLUMNS = ("participant", "session", "study_version", "condition", "trial", "when",
                  "question", "kind", "value", "score")
#: The columns of ``participants.csv``.
PARTICIPANT_COLUMNS = ("participant", "session", "study_version", "u1", "u2", "u3", "u4",
                       "graded_c0", "graded_c1", "graded_c2", "graded_width",
                       "calibration_mode", "started_at", "finished_at", "duration_seconds",
                       "phase", "finished", "trials_finished", "trials_planned", "pilot",
                       "excluded", "consented")
#: The columns of ``comparison.csv``: a ``row`` of kind ``"condition"`` (one condition's
#: mean, sd and n over participants) or ``"pair"`` (two conditions' paired differences).
COMPARISON_COLUMNS = ("outcome", "source", "row", "condition_a", "condition_b", "n",
                      "trials_a", "mean_a", "sd_a", "mean_b", "sd_b", "mean_diff", "sd_diff",
                      "median_diff", "t_plus", "t_minus", "statistic", "p_value",
                      "rank_biserial", "note")
#: The outcomes of a trial compared between conditions (``accuracy`` when the truth is
#: known), besides every numeric question.
TRIAL_OUTCOMES = ("accuracy", "answers", "seconds")
#: Question kinds whose answers are numbers in the comparison: ``scale`` and ``number``
#: as answered, ``likert`` as the chosen option's place (1 = the first option).
NUMERIC_KINDS = ("scale", "number", "likert")
#: Below this many non-zero differences a two-sided signed-rank test cannot reach
#: ``p < 0.05`` (its smallest p-value is ``2 / 2^n``).
MIN_PAIRS_FOR_5_PERCENT = 6


class ReportError(ElicitError):
    """A report that cannot be made: no such folder or database, no sessions, an
    unreadable truth file."""

    code = "report"


# ---------------------------------------------------------------------------- tables
@dataclass
class Tables:
    """A study's report tables, each a list of rows (dicts keyed by its columns, values
    as numbers, strings, booleans or ``None``)."""

    #: One row per finished trial (:data:`TRIAL_COLUMNS`).
    trials: list[dict[str, Any]] = field(default_factory=list)
    #: Every answer to every questions page (:data:`RATING_COLUMNS`).
    ratings: list[dict[str, Any]] = field(default_factory=list)
    #: One row per session (:data:`PARTICIPANT_COLUMNS`).
    participants: list[dict[str, Any]] = field(default_factory=list)
    #: The within-participant comparison (:data:`COMPARISON_COLUMNS`).
    comparison: list[dict[str, Any]] = field(default_factory=list)
    #: The conditions in the order the figures and the comparison use.
    conditions: list[str] = field(default_factory=list)
    #: The numeric questions compared, ``(id, text)`` in plan order.
    questions: list[tuple[str, str]] = field(default_factory=list)
    #: What was left out, e.g. ``{"pilot": 2, "excluded": 1}``.
    left_out: dict[str, int] = field(default_factory=dict)
    #: One row per population snapshot (:data:`POPULATION_COLUMNS`; none without
    #: ``[population]``).
    populations: list[dict[str, Any]] = field(default_factory=list)

    #: The tables by name, with their columns.
    COLUMNS = {"trials": TRIAL_COLUMNS, "ratings": RATING_COLUMNS,
               "participants": PARTICIPANT_COLUMNS, "comparison": COMPARISON_COLUMNS}

    def table(self, name: str) -> list[dict[str, Any]]:
        """The rows of table ``name`` (``trials``, ``ratings``, ``participants`` or
        ``comparison``)."""
        if name not in self.COLUMNS:
            raise KeyError(f"no table {name!r}; the tables are {', '.join(self.COLUMNS)}")
        rows: list[dict[str, Any]] = getattr(self, name)
        return rows

    def frames(self) -> dict[str, Any]:
        """The four tables as pandas DataFrames, by name, with the CSV files' columns
        (missing values as ``NaN``/``None``). Raises :class:`ImportError` naming
        ``pip install pandas`` when pandas is missing."""
        try:
            pd = importlib.import_module("pandas")
        except ImportError as e:
            raise ImportError("uupl.report's DataFrames need pandas: pip install pandas "
                              f"(or pip install 'uupl[report]') ({e})") from None
        return {name: pd.DataFrame(self.table(name), columns=list(cols))
                for name, cols in self.COLUMNS.items()}


@dataclass(frozen=True)
class ReportPaths:
    """What :func:`build_report` wrote."""

    out: Path
    trials: Path
    ratings: Path
    participants: Path
    comparison: Path
    html: Path
    #: Every figure, in the order the page shows them.
    figures: list[Path]
    #: ``populations.csv``, written when the study built a population prior.
    populations: Path | None = None


def load(data: str | Path | None = None, database: str | None = None, *,
         include_pilot: bool = False, include_excluded: bool = False,
         truth: Mapping[tuple[str, int], float] | str | Path | None = None) -> Tables:
    """The report's tables of the study in the data folder ``data`` (SQLite) or the
    PostgreSQL ``database``.

    Pilot and excluded sessions are left out unless ``include_pilot`` /
    ``include_excluded``. ``truth`` gives each trial's accuracy: a mapping
    ``{(session, trial): accuracy}`` or a JSON file of
    ``[{"session": ..., "trial": ..., "accuracy": ...}]`` (what ``uupl pilot`` writes).
    Raises :class:`ReportError` for a missing folder or database and for a study without
    sessions to report."""
    store = open_existing(data, database)
    try:
        return tables(store, include_pilot=include_pilot, include_excluded=include_excluded,
                      truth=truth)
    finally:
        store.close()


def open_existing(data: str | Path | None = None, database: str | None = None) -> Store:
    """The store of an existing study (never a new empty database):
    :class:`ReportError` if the folder or its database is missing."""
    from uupl.elicit.store import DB_NAME, open_store

    if database:
        return open_store(None, database)
    if data is None:
        raise ReportError("give a data folder (--data) or a database (--database)")
    folder = Path(data)
    if not folder.is_dir():
        raise ReportError(f"no folder {str(folder)!r}")
    if not (folder / DB_NAME).is_file():
        raise ReportError(f"no session database in {str(folder)!r} (no {DB_NAME})")
    return open_store(folder, None)


def read_truth(truth: Mapping[tuple[str, int], float] | str | Path | None
               ) -> dict[tuple[str, int], float]:
    """Each trial's accuracy by ``(session, trial)``, from a mapping or a JSON file of
    ``[{"session": ..., "trial": ..., "accuracy": ...}]``; :class:`ReportError` for a
    file that cannot be read or is not of that form."""
    if truth is None:
        return {}
    if isinstance(truth, Mapping):
        return {(str(s), int(t)): float(a) for (s, t), a in truth.items()}
    path = Path(truth)
    try:
        rows = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ReportError(f"cannot read the truth file {str(path)!r}: "
                          f"{e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise ReportError(f"cannot read the truth file {str(path)!r}: {e}") from None
    except json.JSONDecodeError as e:
        raise ReportError(f"the truth file {str(path)!r} is not JSON ({e})") from None
    out: dict[tuple[str, int], float] = {}
    if not isinstance(rows, list):
        raise ReportError(f"the truth file {str(path)!r} must hold a list of "
                          '{"session": ..., "trial": ..., "accuracy": ...}')
    for k, r in enumerate(rows):
        try:
            if isinstance(r["trial"], bool) or isinstance(r["accuracy"], bool):
                raise TypeError("a boolean")
            acc = float(r["accuracy"])
            out[(str(r["session"]), int(r["trial"]))] = acc
        except (KeyError, TypeError, ValueError) as e:
            raise ReportError(f"the truth file {str(path)!r}, entry {k}: needs a session, "
                              f"a whole trial number and a numeric accuracy ({e})") from None
    return out


def tables(store: Store, *, include_pilot: bool = False, include_excluded: bool = False,
           truth: Mapping[tuple[str, int], float] | str | Path | None = None) -> Tables:
    """The report's tables from an open store (see :func:`load`)."""
    acc = read_truth(truth)
    summaries = store.sessions()
    if not summaries:
        raise ReportError(f"no sessions in {store.describe()}")
    kept, left = [], {"pilot": 0, "excluded": 0}
    for s in summaries:
        if s.pilot and not include_pilot:
            left["pilot"] += 1
        elif s.excluded and not include_excluded:
            left["excluded"] += 1
        else:
            kept.append(s.id)
    if not kept:
        raise ReportError(
            f"no sessions to report in {store.describe()}: {left['pilot']} pilot and "
            f"{left['excluded']} excluded sessions are left out (--include-pilot, "
            "--include-excluded)")
    out = Tables(left_out={k: v for k, v in left.items() if v})
    questions: dict[str, str] = {}
    for sid in kept:
        rec = store.session(sid)
        for step in rec.plan or []:  # the study file's order, where the plan has it
            for name in step.get("conditions", []):
                _add_condition(out.conditions, str(name))
        trials = _trials(store, rec)
        for t in trials:
            out.trials.append(_trial_row(rec, t, acc))
            _add_condition(out.conditions, t.condition)
        for step in rec.plan or []:
            if step.get("kind") == "trial":
                _add_condition(out.conditions, str(step.get("condition") or ""))
        out.ratings += _rating_rows(store, rec, questions)
        out.participants.append(_participant_row(rec, trials))
    out.questions = list(questions.items())
    out.populations = _population_rows(store, out.trials)
    out.comparison = compare_conditions(out.trials, out.ratings, out.conditions,
                                        [q for q, _ in out.questions])
    return out


def _add_condition(conditions: list[str], name: str) -> None:
    if name not in conditions:
        conditions.append(name)


@dataclass(frozen=True)
class _Trial:
    """A finished trial, from the ``trials`` table or a session of one trial."""

    trial: int
    condition: str
    repetition: int
    position: int
    result: dict[str, Any]
    model_json: str | None
    seconds: float | None
    #: The population snapshot the trial's model started from (``None``: cold).
    population: int | None = None


def _population_rows(store: Store, trials: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The study's population snapshots with the reported trials that started from
    each (``scope`` is the condition it serves, empty in a study of one trial)."""
    rows = []
    for p in store.populations():
        r = p.report
        started = sorted({str(t["session"]) for t in trials
                          if t["population"] == p.version and t["condition"] == p.scope})
        rows.append({"scope": p.scope, "version": p.version, "created_at": p.created_at,
                     "people": _int_or_none(r.get("people")),
                     "answers": _int_or_none(r.get("answers")),
                     "split": _float_or_none(r.get("split")),
                     "shared_variance": _float_or_none(r.get("shared_variance")),
                     "deviation_variance": _float_or_none(r.get("deviation_variance")),
                     "fitted_from": " ".join(p.sessions), "started": " ".join(started)})
    return rows


def _trial_population(rec: SessionRecord, trial: int) -> int | None:
    """The population snapshot trial ``trial`` of ``rec`` started from, or ``None``."""
    if rec.plan is None:
        return _int_or_none(rec.config.get("population"))
    for st in rec.plan:
        if st.get("kind") == "trial" and int(st["trial"]) == trial:
            return _int_or_none((st.get("config") or {}).get("population"))
    return None


def _trials(store: Store, rec: SessionRecord) -> list[_Trial]:
    """The session's finished trials, in order."""
    positions = _positions(rec.plan)
    out = []
    for t in store.trials(rec.id):
        if t.finished_at is None or t.result is None:
            continue
        res = t.result
        secs = res.get("seconds")
        if secs is None:
            secs = _seconds(t.started_at, t.finished_at)
        out.append(_Trial(t.trial, t.condition, t.repetition, positions.get(t.trial, 1), res,
                          t.model_json, None if secs is None else float(secs),
                          _trial_population(rec, t.trial)))
    if out or rec.plan is not None or rec.result is None:
        return out
    # a session of one trial (no plan): its result is trial 0
    model_json = _bytes_text(store.file(rec.id, "model.json"))
    if model_json is None:
        snap = store.latest_snapshot(rec.id, 2**31 - 1, trial=0)
        model_json = None if snap is None else snap[1]
    qs = [q for q in store.queries(rec.id) if q.trial == 0]
    shown = [q.shown_at for q in qs]
    answered = [q.answered_at for q in qs if q.answered_at]
    secs = _seconds(min(shown), max(answered)) if shown and answered else None
    return [_Trial(0, "", 0, 1, rec.result, model_json, secs, _trial_population(rec, 0))]


def _positions(plan: list[dict[str, Any]] | None) -> dict[int, int]:
    """Each trial's place within its block (its repetition), from 1: the order the
    counterbalancing varies."""
    out: dict[int, int] = {}
    seen: dict[int, int] = {}
    for step in plan or []:
        if step.get("kind") != "trial":
            continue
        r = int(step.get("repetition") or 0)
        seen[r] = seen.get(r, 0) + 1
        out[int(step["trial"])] = int(step.get("position") or seen[r])
    return out


def _bytes_text(b: bytes | None) -> str | None:
    return None if b is None else b.decode("utf-8")


def _seconds(start: str | None, end: str | None) -> float | None:
    """Seconds between two ISO 8601 times (``None`` if either is missing)."""
    if not start or not end:
        return None
    return (datetime.fromisoformat(end) - datetime.fromisoformat(start)).total_seconds()


def _get(d: Any, *keys: str) -> Any:
    for k in keys:
        if not isinstance(d, dict):
            return None
        d = d.get(k)
    return d


def _trial_row(rec: SessionRecord, t: _Trial, acc: dict[tuple[str, int], float]
               ) -> dict[str, Any]:
    res = t.result
    best = res.get("best") or {}
    return {"participant": rec.participant, "session": rec.id,
            "study_version": rec.study_version, "condition": t.condition, "trial": t.trial,
            "repetition": t.repetition, "position": t.position,
            "answers": _int_or_none(res.get("answers")), "seconds": t.seconds,
            "best": best.get("label", best.get("name")),
            "best_mean": _float_or_none(best.get("mean")),
            "best_sd": _float_or_none(best.get("std")),
            "consistency": _float_or_none(_get(res, "consistency", "score")),
            "attention": _float_or_none(_get(res, "consistency", "attention", "score")),
            "accuracy": acc.get((rec.id, t.trial)), "population": t.population}


def _int_or_none(v: Any) -> int | None:
    return None if v is None or isinstance(v, bool) else int(v)


def _float_or_none(v: Any) -> float | None:
    return None if v is None or isinstance(v, bool) else float(v)


def _rating_rows(store: Store, rec: SessionRecord, questions: dict[str, str]
                 ) -> list[dict[str, Any]]:
    """The session's answers to its questions pages; ``questions`` collects the numeric
    questions met (id -> text)."""
    plan = rec.plan or []
    rows = []
    for r in store.responses(rec.id):
        page = plan[r.step] if 0 <= r.step < len(plan) else {}
        q: dict[str, Any] = next(
            (q for q in page.get("questions", []) if q.get("id") == r.question), {})
        kind = q.get("kind")
        score = _score(q, r.value)
        if score is not None and r.question not in questions:
            questions[r.question] = str(q.get("text", r.question))
        rows.append({"participant": rec.participant, "session": rec.id,
                     "study_version": rec.study_version, "condition": page.get("condition"),
                     "trial": page.get("trial"), "when": page.get("when"),
                     "question": r.question, "kind": kind, "value": r.value, "score": score})
    return rows


def _score(q: dict[str, Any], value: Any) -> float | None:
    """An answer as a number for the comparison (see :data:`NUMERIC_KINDS`), or ``None``."""
    kind = q.get("kind")
    if value is None or isinstance(value, bool):
        return None
    if kind == "likert":
        options = list(q.get("options") or [])
        return float(options.index(value) + 1) if value in options else None
    if kind in ("scale", "number") or kind is None:
        return float(value) if isinstance(value, (int, float)) else None
    return None


def _participant_row(rec: SessionRecord, trials: list[_Trial]) -> dict[str, Any]:
    levels = list(rec.levels or [])
    # the graded cuts a calibration fitted (a session with a graded likelihood); empty
    # when the session did not calibrate them or their fit failed
    graded = (rec.calibration_report or {}).get("graded")
    cuts = list(graded["cuts"]) if isinstance(graded, dict) and "cuts" in graded else []
    width = graded.get("width") if isinstance(graded, dict) and cuts else None
    planned = sum(1 for s in rec.plan or [] if s.get("kind") == "trial") if rec.plan else 1
    return {"participant": rec.participant, "session": rec.id,
            "study_version": rec.study_version,
            **{f"u{k + 1}": float(levels[k]) if k < len(levels) else None for k in range(4)},
            **{f"graded_c{k}": float(cuts[k]) if k < len(cuts) else None for k in range(3)},
            "graded_width": None if width is None else float(width),
            "calibration_mode": rec.calibration_mode, "started_at": rec.created_at,
            "finished_at": rec.finished_at,
            "duration_seconds": _seconds(rec.created_at, rec.finished_at),
            "phase": rec.phase, "finished": rec.phase == "done",
            "trials_finished": len(trials), "trials_planned": planned, "pilot": rec.pilot,
            "excluded": rec.excluded, "consented": rec.consented}


# ---------------------------------------------------------------------------- statistics
def average_ranks(x: Sequence[float] | np.ndarray) -> np.ndarray:
    """The ranks of ``x`` from 1, tied values sharing their average rank."""
    a = np.asarray(x, dtype=np.float64)
    order = np.argsort(a, kind="stable")
    ranks = np.empty(len(a))
    s = a[order]
    i = 0
    while i < len(a):
        j = i
        while j + 1 < len(a) and s[j + 1] == s[i]:
            j += 1
        ranks[order[i:j + 1]] = (i + j) / 2 + 1
        i = j + 1
    return ranks


def rank_biserial(d: Sequence[float] | np.ndarray) -> tuple[float | None, float, float]:
    """The matched-pairs rank-biserial correlation of the differences ``d`` and the rank
    sums it comes from: ``(r, T+, T-)`` with ``r = (T+ - T-) / (T+ + T-)`` over the ranks
    of ``|d|`` (zeros dropped, average ranks for ties); ``r`` is ``None`` when every
    difference is zero.

    >>> rank_biserial([1.0, 2.0, -3.0, 4.0])
    (0.4, 7.0, 3.0)
    """
    a = np.asarray(d, dtype=np.float64)
    nz = a[a != 0]
    if nz.size == 0:
        return None, 0.0, 0.0
    ranks = average_ranks(np.abs(nz))
    tp, tm = float(ranks[nz > 0].sum()), float(ranks[nz < 0].sum())
    return (tp - tm) / (tp + tm), tp, tm


def paired_test(a: Sequence[float], b: Sequence[float]) -> dict[str, Any]:
    """The paired comparison of ``a`` and ``b`` (one value of each per participant):
    ``n``, the differences' ``mean_diff``, ``sd_diff`` (``n - 1`` in the denominator),
    ``median_diff``, the rank sums ``t_plus`` and ``t_minus``, the signed-rank test's
    ``statistic`` and ``p_value`` (``scipy.stats.wilcoxon`` on ``a - b``: two-sided, zeros
    dropped), the ``rank_biserial`` correlation (:func:`rank_biserial`), and a ``note``
    when the test is not run or cannot reach ``p < 0.05`` (too few participants; empty
    otherwise)."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"paired values need two sequences of one length, got {x.shape} "
                         f"and {y.shape}")
    d = x - y
    n = len(d)
    r, tp, tm = rank_biserial(d)
    out: dict[str, Any] = {
        "n": n, "mean_diff": float(d.mean()) if n else None,
        "sd_diff": float(d.std(ddof=1)) if n > 1 else None,
        "median_diff": float(np.median(d)) if n else None, "t_plus": tp, "t_minus": tm,
        "statistic": None, "p_value": None, "rank_biserial": r, "note": ""}
    nonzero = int(np.count_nonzero(d))
    if n < 2:
        out["note"] = f"too few participants for a test (n = {n})"
        return out
    if nonzero == 0:
        out["note"] = "every difference is zero: no test"
        return out
    try:
        wilcoxon = importlib.import_module("scipy.stats").wilcoxon
    except ImportError:
        out["note"] = "no test: scipy is not installed (pip install scipy)"
        return out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = wilcoxon(d)
    out["statistic"] = float(res.statistic)
    out["p_value"] = float(res.pvalue)
    if nonzero < MIN_PAIRS_FOR_5_PERCENT:
        out["note"] = (f"only {nonzero} non-zero differences: p cannot fall below "
                       f"{2 / 2 ** nonzero:.3g}, too few for p < 0.05")
    return out


def _mean_sd(v: list[float]) -> tuple[float | None, float | None]:
    if not v:
        return None, None
    a = np.asarray(v, dtype=np.float64)
    return float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else None


def participant_means(rows: Iterable[dict[str, Any]], column: str,
                      where: Mapping[str, Any] | None = None
                      ) -> dict[str, dict[str, list[float]]]:
    """``{condition: {participant: [values]}}`` of ``column`` over ``rows`` (rows with a
    condition and a value only, and matching ``where``)."""
    out: dict[str, dict[str, list[float]]] = {}
    for r in rows:
        v = r.get(column)
        cond = r.get("condition")
        if v is None or not cond or isinstance(v, bool):
            continue
        if where and any(r.get(k) != w for k, w in where.items()):
            continue
        if isinstance(v, float) and math.isnan(v):
            continue
        out.setdefault(str(cond), {}).setdefault(str(r["participant"]), []).append(float(v))
    return out


def compare_conditions(trials: list[dict[str, Any]], ratings: list[dict[str, Any]],
                       conditions: Sequence[str], questions: Sequence[str]
                       ) -> list[dict[str, Any]]:
    """The rows of ``comparison.csv``: for each outcome (:data:`TRIAL_OUTCOMES` with a
    value, then each numeric question's ``score``), one ``condition`` row per condition
    (mean and sd over participants of each participant's mean over repetitions, ``n``
    participants, ``trials_a`` values) and one ``pair`` row per pair of conditions
    (:func:`paired_test` over the participants with both, ``A - B``)."""
    outcomes: list[tuple[str, str, dict[str, dict[str, list[float]]]]] = []
    for o in TRIAL_OUTCOMES:
        outcomes.append((o, "trial", participant_means(trials, o)))
    for q in questions:
        outcomes.append((q, "question", participant_means(ratings, "score", {"question": q})))
    out: list[dict[str, Any]] = []
    for name, source, by_cond in outcomes:
        if not by_cond:
            continue
        conds = [c for c in conditions if c in by_cond]
        means = {c: {p: float(np.mean(v)) for p, v in by_cond[c].items()} for c in conds}
        for c in conds:
            m, s = _mean_sd(list(means[c].values()))
            out.append(_comparison_row(name, source, "condition", c, None, n=len(means[c]),
                                       trials_a=sum(len(v) for v in by_cond[c].values()),
                                       mean_a=m, sd_a=s))
        for i, ca in enumerate(conds):
            for cb in conds[i + 1:]:
                both = [p for p in means[ca] if p in means[cb]]
                a = [means[ca][p] for p in both]
                b = [means[cb][p] for p in both]
                ma, sa = _mean_sd(a)
                mb, sb = _mean_sd(b)
                test = paired_test(a, b)
                out.append(_comparison_row(name, source, "pair", ca, cb, mean_a=ma, sd_a=sa,
                                           mean_b=mb, sd_b=sb, **test))
    return out


def _comparison_row(outcome: str, source: str, row: str, a: str, b: str | None,
                    **values: Any) -> dict[str, Any]:
    out: dict[str, Any] = dict.fromkeys(COMPARISON_COLUMNS)
    out.update(outcome=outcome, source=source, row=row, condition_a=a, condition_b=b,
               note="")
    out.update(values)
    return out


# ---------------------------------------------------------------------------- figures
def _figure(*args: Any, **kw: Any) -> tuple[Any, Any]:
    """A figure and its axes without pyplot's global state (drawn by the Agg canvas)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=kw.pop("figsize", None), layout="constrained")
    return fig, fig.subplots(*args, **kw)


def _png(fig: Any, path: Path) -> Path:
    fig.savefig(path, dpi=100, format="png")
    return path


def condition_plot(path: Path, by_cond: dict[str, dict[str, list[float]]],
                   conditions: Sequence[str], ylabel: str, title: str) -> Path:
    """A box plot per condition of every trial's value, with the values as points (the
    style of the paper's Fig. 5(b)-(c)) and each condition's mean as a diamond."""
    conds = [c for c in conditions if c in by_cond]
    fig, ax = _figure(figsize=(max(3.5, 1.3 * len(conds) + 1.5), 3.6))
    data = [[v for vals in by_cond[c].values() for v in vals] for c in conds]
    ax.boxplot(data, positions=range(1, len(conds) + 1), widths=0.5, showfliers=False)
    rng = np.random.default_rng(0)  # the jitter only; the same figure every time
    for k, vals in enumerate(data, start=1):
        ax.plot(k + rng.uniform(-0.12, 0.12, len(vals)), vals, "o", color="#4c72b0",
                alpha=0.6, ms=4)
        ax.plot([k], [np.mean(vals)], "D", color="#c44e52", ms=6)
    ax.set_xticks(range(1, len(conds) + 1), [c or "(none)" for c in conds])
    ax.set_xlabel("condition")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    return _png(fig, path)


def learned_figure(path: Path, task_spec: dict[str, Any],
                   trials: Sequence[tuple[str, str | None]], title: str = "") -> Path:
    """One session's learned functions, a panel per trial (three a row) under ``title``:
    each panel is the task's own drawing (:func:`uupl.elicit.outputs.plot_learned`) of a
    trial's model, titled ``trials[k][0]`` (``trials[k][1]`` is the model's JSON, or
    ``None``: the panel says so). The panels are tiled as images, so a session of many
    trials costs one drawing per trial and nothing more."""
    import matplotlib.image as mpimg

    from uupl.elicit.outputs import learned_png

    panels: list[np.ndarray] = []
    for head, model_json in trials:
        why = "no model stored"
        if model_json is not None:
            try:
                png = learned_png(task_spec, model_json, head)
                panels.append(_rgba(mpimg.imread(io.BytesIO(png), format="png")))
                continue
            except (ValueError, RuntimeError, OSError) as e:
                why = f"could not draw: {e}"
        panels.append(_text_image(f"{head}\n{why}", 7.5, 3.6))
    cols = min(len(panels), 3)
    h = max(p.shape[0] for p in panels)
    w = max(p.shape[1] for p in panels)
    rows = []
    for r in range(0, len(panels), cols):
        row = [_pad(p, h, w) for p in panels[r:r + cols]]
        row += [_pad(np.ones((1, 1, 4)), h, w)] * (cols - len(row))
        rows.append(np.concatenate(row, axis=1))
    grid = np.concatenate(rows, axis=0)
    if title:
        header = _text_image(title, grid.shape[1] / 100, 0.45, fontsize=13)
        grid = np.concatenate([_pad(header, header.shape[0], grid.shape[1]), grid], axis=0)
    mpimg.imsave(path, grid, format="png")
    return path


def _rgba(im: np.ndarray) -> np.ndarray:
    """An image as float RGBA in ``[0, 1]``."""
    a = np.asarray(im, dtype=np.float64)
    if a.max(initial=0.0) > 1.0:
        a = a / 255.0
    if a.ndim == 2:
        a = np.stack([a, a, a], axis=-1)
    if a.shape[2] == 3:
        a = np.concatenate([a, np.ones(a.shape[:2] + (1,))], axis=-1)
    return a


def _pad(im: np.ndarray, h: int, w: int) -> np.ndarray:
    """``im`` on a white ``h`` x ``w`` canvas (top left)."""
    out = np.ones((h, w, 4))
    out[:min(h, im.shape[0]), :min(w, im.shape[1])] = im[:h, :w]
    return out


def _text_image(text: str, width: float, height: float, fontsize: float = 10) -> np.ndarray:
    """A white image of ``width`` x ``height`` inches (100 dpi) with ``text`` centred."""
    import matplotlib.image as mpimg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height))
    fig.text(0.5, 0.5, text, ha="center", va="center", fontsize=fontsize, wrap=True)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=100, format="png", facecolor="white")
    return _rgba(mpimg.imread(io.BytesIO(buf.getvalue()), format="png"))


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", text)[:60] or "_"


# ---------------------------------------------------------------------------- writing
def _cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    return v


def write_csv(path: Path, rows: list[dict[str, Any]], columns: Sequence[str]) -> Path:
    """``rows`` as a CSV file with ``columns`` (numbers in full precision, ``None`` as an
    empty cell, booleans as ``true``/``false``, text that looks like a formula quoted as
    :func:`uupl.elicit.outputs.text_cell` does)."""
    from uupl.elicit.outputs import SafeWriter

    buf = io.StringIO()
    w = SafeWriter(buf)
    w.writerow(list(columns))
    for r in rows:
        w.writerow([_cell(r.get(c)) for c in columns])
    path.write_text(buf.getvalue(), encoding="utf-8")
    return path


def build_report(store: Store, out_dir: str | Path, *, include_pilot: bool = False,
                 include_excluded: bool = False,
                 truth: Mapping[tuple[str, int], float] | str | Path | None = None,
                 learned: bool = True) -> ReportPaths:
    """Writes the study report of ``store`` into ``out_dir`` (see the module's docstring)
    and returns the paths written. ``learned=False`` leaves out the learned-function
    figures (the slow part: one drawing per trial)."""
    from uupl.elicit.tasks import from_spec

    t = tables(store, include_pilot=include_pilot, include_excluded=include_excluded,
               truth=truth)
    out = Path(out_dir)
    figs_dir = out / "figures"
    figs_dir.mkdir(parents=True, exist_ok=True)
    paths = {name: write_csv(out / f"{name}.csv", t.table(name), cols)
             for name, cols in Tables.COLUMNS.items()}
    figures: list[tuple[Path, str]] = []
    accuracy = participant_means(t.trials, "accuracy")
    if accuracy:
        figures.append((condition_plot(figs_dir / "accuracy.png", accuracy, t.conditions,
                                       "accuracy", "accuracy per condition"),
                        "Accuracy per condition (every trial; diamond: mean)"))
    used: set[str] = set()
    for qid, text in t.questions:
        by_cond = participant_means(t.ratings, "score", {"question": qid})
        if not by_cond:
            continue
        name = _safe_name(qid)
        while name in used:
            name += "_"
        used.add(name)
        figures.append((condition_plot(figs_dir / f"question-{name}.png", by_cond,
                                       t.conditions, qid, _shorten(text, 70)),
                        f"Question {qid!r} per condition: {text}"))
    if learned:
        for p in t.participants:
            sid = p["session"]
            rows = [r for r in t.trials if r["session"] == sid]
            if not rows:
                continue
            rec = store.session(sid)
            by_trial = {tr.trial: tr.model_json for tr in _trials(store, rec)}
            panels = [(_trial_title(r), by_trial.get(int(r["trial"]))) for r in rows]
            task_spec = from_spec(rec.task).spec()
            caption = f"Learned functions of session {sid} (participant {p['participant']})"
            figures.append((learned_figure(figs_dir / f"learned-{sid}.png", task_spec,
                                           panels, caption), caption))
    pop_csv = None
    pop_figures: list[tuple[Path, str]] = []
    if t.populations:
        pop_csv = write_csv(out / "populations.csv", t.populations, POPULATION_COLUMNS)
        pop_figures = _population_figures(store, t.populations, figs_dir)
    page = out / "report.html"
    page.write_text(render_html(t, figures, store.describe(), pop_figures), encoding="utf-8")
    return ReportPaths(out=out, trials=paths["trials"], ratings=paths["ratings"],
                       participants=paths["participants"], comparison=paths["comparison"],
                       html=page, figures=[f for f, _ in figures + pop_figures],
                       populations=pop_csv)


def _population_figures(store: Store, rows: list[dict[str, Any]],
                        figs_dir: Path) -> list[tuple[Path, str]]:
    """The newest snapshot of each scope on a slice through its box
    (:func:`uupl.plotting.population_maps`: the shared mean, its sd, and the spread of
    the people around it); none for a one-feature task."""
    from uupl.elicit.population import population_of
    from uupl.elicit.tasks import from_spec
    from uupl.plotting import population_maps

    newest: dict[str, int] = {}
    for r in rows:
        newest[r["scope"]] = max(newest.get(r["scope"], 0), int(r["version"]))
    out = []
    for scope, version in newest.items():
        rec = store.population(scope, version, models=False)
        if rec is None or not rec.sessions:
            continue
        pop = population_of(store, scope, version)
        if pop.dim < 2:
            continue
        task = from_spec(store.session(rec.sessions[0]).task)
        name = f"population-{_safe_name(scope or 'study')}-{version}.png"
        where = f" of condition {scope!r}" if scope else ""
        caption = (f"Population prior {version}{where} ({len(pop)} people, split "
                   f"v_g/(v_g+v_h) = {float(pop.report['split']):.3f}), features "
                   f"{task.feature_names[0]!r} and {task.feature_names[1]!r} in model "
                   "coordinates, the others at the centre: the shared function's mean, its "
                   "sd, and the spread of the people around it (small where they agree)")
        bounds: Any = pop.bounds or [list(b) for b in task.model_bounds]
        out.append((population_maps(figs_dir / name, pop, bounds=bounds), caption))
    return out


def _trial_title(r: dict[str, Any]) -> str:
    head = f"trial {r['trial']}"
    if r["condition"]:
        head += f": {r['condition']}, run {int(r['repetition']) + 1}"
    if r.get("accuracy") is not None:
        head += f", accuracy {r['accuracy']:.3f}"
    return head


def _shorten(text: str, n: int) -> str:
    return text if len(text) <= n else text[:n - 1] + "\u2026"


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def html_table(rows: list[dict[str, Any]], columns: Sequence[str]) -> str:
    """``rows`` as an HTML table (every cell escaped; floats to 4 significant digits)."""
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "\n".join("<tr>" + "".join(f"<td>{html.escape(_fmt(r.get(c)))}</td>"
                                      for c in columns) + "</tr>" for r in rows)
    return f'<table>\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody>\n</table>'


_CSS = """
body { font-family: sans-serif; margin: 2em; color: #222; }
table { border-collapse: collapse; font-size: 12px; margin: 0.5em 0 1.5em; }
th, td { border: 1px solid #ccc; padding: 2px 6px; text-align: left; max-width: 30em; }
th { background: #f0f0f0; position: sticky; top: 0; }
.scroll { max-height: 30em; overflow: auto; }
figure { margin: 1em 0; } figcaption { font-size: 13px; color: #555; }
img { max-width: 100%; }
"""


def _figure_html(path: Path, caption: str) -> str:
    e = html.escape
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (f'<figure><img alt="{e(caption)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{e(caption)}</figcaption></figure>")


def render_html(t: Tables, figures: list[tuple[Path, str]], source: str,
                population_figures: Sequence[tuple[Path, str]] = ()) -> str:
    """The self-contained report page: a summary, the comparison, the figures (PNG
    embedded as base64), the population prior (when the study built one) and every
    table, all text escaped."""
    e = html.escape
    n_sessions = len(t.participants)
    n_people = len({p["participant"] for p in t.participants})
    finished = sum(1 for p in t.participants if p["finished"])
    left = ", ".join(f"{v} {k}" for k, v in t.left_out.items()) or "none"
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        "<title>uupl study report</title>", f"<style>{_CSS}</style></head><body>",
        "<h1>Study report</h1>",
        f"<p>Records: <code>{e(source)}</code>. {n_sessions} sessions of {n_people} "
        f"participants ({finished} finished), {len(t.trials)} finished trials, "
        f"{len(t.ratings)} answers to questions. Sessions left out: {e(left)}. "
        f"Conditions: {e(', '.join(c or '(none)' for c in t.conditions))}.</p>",
        "<h2>Comparison of the conditions</h2>",
        "<p>Each participant's outcome is averaged over their runs of a condition; "
        "<em>condition</em> rows give the mean and sd over participants (n participants, "
        "trials_a values); <em>pair</em> rows the paired differences A - B over the "
        "participants with both: Wilcoxon signed-rank test (two-sided, zeros dropped) and "
        "the matched-pairs rank-biserial correlation r = (T+ - T-) / (T+ + T-).</p>",
        '<div class="scroll">', html_table(t.comparison, COMPARISON_COLUMNS), "</div>",
        "<h2>Figures</h2>"]
    for path, caption in figures:
        parts.append(_figure_html(path, caption))
    if t.populations:
        with_prior = sum(r["population"] is not None for r in t.trials)
        parts += [
            "<h2>Population prior</h2>",
            "<p>The study's <code>[population]</code> fitted f_i = g + h_i to its finished "
            "sessions (docs/population.md): <em>split</em> is v_g / (v_g + v_h), the share "
            "of the variance people share (near 1: they agree; near 0: each has their "
            "own taste). <em>fitted_from</em> lists the sessions of each snapshot, "
            "<em>started</em> the reported ones whose model started from it; "
            f"{with_prior} of {len(t.trials)} finished trials started from a prior (the "
            "trials table's <em>population</em> column).</p>",
            '<div class="scroll">', html_table(t.populations, POPULATION_COLUMNS), "</div>"]
        parts += [_figure_html(path, caption) for path, caption in population_figures]
    for name, title in (("participants", "Participants"), ("trials", "Trials"),
                        ("ratings", "Ratings")):
        parts += [f"<h2>{title}</h2>", '<div class="scroll">',
                  html_table(t.table(name), Tables.COLUMNS[name]), "</div>"]
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


# ---------------------------------------------------------------------------- command
def add_command(sub: Any) -> None:
    """Registers ``uupl report`` on the ``uupl`` parser's subcommands."""
    p = sub.add_parser(
        "report", help="a study's tables, figures, comparison of the conditions and HTML "
        "page",
        description="Writes trials.csv, ratings.csv, participants.csv, comparison.csv, "
        "figures/ and report.html (which holds them all) for the study in --data or "
        "--database. Pilot and excluded sessions are left out unless asked for.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", metavar="DIR", help="the study's data folder (SQLite)")
    src.add_argument("--database", metavar="URL",
                     help="the study's PostgreSQL database (postgresql://...)")
    p.add_argument("--out", metavar="DIR", required=True, help="folder to write the report to")
    p.add_argument("--include-pilot", action="store_true", help="also the pilot sessions")
    p.add_argument("--include-excluded", action="store_true",
                   help="also the sessions excluded by the experimenter")
    p.add_argument("--truth", metavar="FILE",
                   help="JSON of each trial's accuracy: [{\"session\": ..., \"trial\": ..., "
                   "\"accuracy\": ...}] (uupl pilot writes it)")
    p.add_argument("--no-learned", action="store_true",
                   help="leave out the learned-function figures (faster)")
    p.set_defaults(run=run_command)


def run_command(args: argparse.Namespace) -> int:
    """``uupl report``: writes the report; errors are one line on stderr and exit 2."""
    try:
        store = open_existing(args.data, args.database)
        try:
            paths = build_report(store, args.out, include_pilot=args.include_pilot,
                                 include_excluded=args.include_excluded, truth=args.truth,
                                 learned=not args.no_learned)
        finally:
            store.close()
    except (ElicitError, OSError) as e:
        print(f"uupl: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {paths.html} ({len(paths.figures)} figures; tables in {paths.out})")
    return 0


__all__ = ["COMPARISON_COLUMNS", "NUMERIC_KINDS", "PARTICIPANT_COLUMNS", "RATING_COLUMNS",
           "TRIAL_COLUMNS", "TRIAL_OUTCOMES", "ReportError", "ReportPaths", "Tables",
           "add_command", "average_ranks", "build_report", "compare_conditions",
           "condition_plot", "html_table", "learned_figure", "load", "open_existing",
           "paired_test", "participant_means", "rank_biserial", "read_truth",
           "render_html", "run_command", "tables", "write_csv"]
