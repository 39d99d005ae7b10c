"""A study as a file: ``uupl serve --study study.toml``.

A :class:`Study` is everything the web app needs besides where the records are: the task,
the per-session configuration (:class:`SessionConfig`), seeds, the texts participants
read, how they enrol, whether they see the learned map, and where they go at the end.
:func:`load_study` reads it from TOML and names the key of any mistake; the command-line
flags of ``uupl serve`` build the same object (:func:`study_from_args`).

Every key, with its default::

    title = "uupl study"
    seed = 0                      # base seed
    per_participant_seeds = true  # each participant's own seed, from seed and their id
    show_map = false              # show participants the learned function
    enrollment = "open"           # "open" (type an id), "links" (only made links),
                                  # "prolific" (PROLIFIC_PID, STUDY_ID, SESSION_ID)
    [task]                        # exactly one of builtin, bounds, items
    builtin = "thermal"           # or "tabletop"
    bounds = "0:1,10:50"          # a box of features; names = "speed,price"
    items = "items.csv"           # relative to the study file; features = "a,b"
    gamma = 0.3                   # fixes the RBF (default: fitted)
    table_image = "table.png"
    [session]                     # SessionConfig's fields
    queries = 20
    adaptive = false              # initial, batch, threshold, max_queries
    calibration = "ask"           # "run", "reuse", "skip"
    calibration_pairs = 50
    design = "rising"
    gmm = true
    allow_ties = false
    randomize_sides = true
    repeat_checks = []            # e.g. [8, 16]: an earlier query again after 8 and 16
    dominated_checks = []         # e.g. [5]: a pair one option of which dominates
    monotone = {}                 # which way is better, e.g. {price = "lower"}
    [text]                        # plain text; blank lines separate paragraphs
    consent = ""                  # shown first; answers need "I agree"
    instructions = ""
    debrief = ""                  # shown at the end
    [completion]
    code = ""                     # shown at the end
    redirect = ""                 # e.g. "https://app.prolific.com/submissions/complete?cc={code}"
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from uupl.elicit import tasks
from uupl.elicit.errors import ElicitError
from uupl.elicit.session import ENROLLMENTS, PROLIFIC_KEYS, SessionConfig

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib  # type: ignore[import-not-found, unused-ignore]

#: The largest text a study may show (per text).
MAX_TEXT = 20_000


class StudyFileError(ElicitError):
    """A study file that cannot be used; the message names the file and the key."""

    code = "study_file"


@dataclass(frozen=True)
class Study:
    """What the web app serves (see the module's docstring for the file form)."""

    task: tasks.ElicitTask
    config: SessionConfig
    title: str = "uupl study"
    seed: int = 0
    per_participant_seeds: bool = True
    show_map: bool = False
    enrollment: str = "open"
    consent: str = ""
    instructions: str = ""
    debrief: str = ""
    completion_code: str = ""
    completion_redirect: str = ""

    def public(self) -> dict[str, Any]:
        """What the page may know about the study (never the completion code, which is
        given out only with a finished session)."""
        return {"title": self.title, "enrollment": self.enrollment,
                "consent": self.consent, "instructions": self.instructions,
                "show_map": self.show_map}

    def completion(self) -> dict[str, str] | None:
        """The finish page's code and redirect URL (``{code}`` filled in), if any."""
        if not self.completion_code and not self.completion_redirect:
            return None
        return {"code": self.completion_code, "debrief": self.debrief,
                "redirect": self.completion_redirect.replace("{code}", self.completion_code)}


_TOP = {"title": str, "seed": int, "per_participant_seeds": bool, "show_map": bool,
        "enrollment": str, "task": dict, "session": dict, "text": dict, "completion": dict}
_TASK = {"builtin": str, "bounds": str, "names": str, "items": str, "features": str,
         "gamma": float, "table_image": str}
_TEXT = {"consent": str, "instructions": str, "debrief": str}
_COMPLETION = {"code": str, "redirect": str}


def _check(where: str, table: dict[str, Any], schema: Mapping[str, type], shown: str) -> None:
    for key, value in table.items():
        name = f"{where}{key}"
        if key not in schema:
            raise StudyFileError(f"{shown}: unknown key {name!r} (known here: "
                                 f"{', '.join(sorted(schema))})")
        want = schema[key]
        ok = (isinstance(value, (int, float)) and not isinstance(value, bool)
              if want is float else
              isinstance(value, want) and not (want is int and isinstance(value, bool)))
        if not ok:
            raise StudyFileError(f"{shown}: {name} must be {_KIND[want]}, got {value!r}")


def _session_types() -> dict[str, type]:
    """The TOML type of each :class:`SessionConfig` field, from its default: a number for
    ``threshold`` (default ``None``), a list for the check counts, a table for
    ``monotone``."""
    defaults = SessionConfig()
    out: dict[str, type] = {}
    for f in fields(SessionConfig):
        default = getattr(defaults, f.name)
        if default is None:
            out[f.name] = float
        elif isinstance(default, tuple):
            out[f.name] = dict if f.name == "monotone" else list
        else:
            out[f.name] = type(default)
    return out


_SESSION = _session_types()
_KIND = {str: "a string", int: "an integer", bool: "true or false", float: "a number",
         dict: "a table", list: "a list"}


def load_study(path: str | Path) -> Study:
    """The study of a TOML file; any mistake raises :class:`StudyFileError` naming the
    file and the key. Paths in ``[task]`` are relative to the file's folder."""
    p = Path(path)
    shown = str(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as e:
        raise StudyFileError(f"{shown}: cannot read the study file ({e.strerror})") from None
    except UnicodeDecodeError:
        raise StudyFileError(f"{shown}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as e:
        raise StudyFileError(f"{shown}: not valid TOML ({e})") from None
    _check("", data, _TOP, shown)
    task_t = data.get("task", {})
    _check("task.", task_t, _TASK, shown)
    text_t = data.get("text", {})
    _check("text.", text_t, _TEXT, shown)
    done_t = data.get("completion", {})
    _check("completion.", done_t, _COMPLETION, shown)
    session_t = data.get("session", {})
    _check("session.", session_t, _SESSION, shown)
    enrollment = data.get("enrollment", "open")
    if enrollment not in ENROLLMENTS:
        raise StudyFileError(f"{shown}: enrollment must be one of {', '.join(ENROLLMENTS)}, "
                             f"got {enrollment!r}")
    seed = data.get("seed", 0)
    if not 0 <= seed < 2**63:
        raise StudyFileError(f"{shown}: seed must be in 0..2^63-1, got {seed}")
    for key, value in text_t.items():
        if len(value) > MAX_TEXT:
            raise StudyFileError(f"{shown}: text.{key} is longer than {MAX_TEXT} characters")
    redirect = done_t.get("redirect", "")
    if redirect and not redirect.startswith(("https://", "http://")):
        raise StudyFileError(f"{shown}: completion.redirect must be an http(s) URL, got "
                             f"{redirect[:60]!r}")
    try:
        task = _task(task_t, p.resolve().parent)
    except StudyFileError as e:
        raise StudyFileError(f"{shown}: {e}") from None
    except ElicitError as e:
        raise StudyFileError(f"{shown}: [task]: {e}") from None
    try:
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v
                                  for k, v in session_t.items()}
        if "monotone" in values:
            values["monotone"] = tuple(values["monotone"].items())
        config = SessionConfig(**values)
        if config.dominated_checks:  # the features exist, and (items) a pair does
            task.dominated_pair(config.monotone, 0)
    except ElicitError as e:
        raise StudyFileError(f"{shown}: [session]: {e}") from None
    except ValueError as e:  # the native stopping rule's own check
        raise StudyFileError(f"{shown}: [session]: {e}") from None
    return Study(task=task, config=config, title=data.get("title", "uupl study"), seed=seed,
                 per_participant_seeds=data.get("per_participant_seeds", True),
                 show_map=data.get("show_map", False), enrollment=enrollment,
                 consent=text_t.get("consent", ""), instructions=text_t.get("instructions", ""),
                 debrief=text_t.get("debrief", ""), completion_code=done_t.get("code", ""),
                 completion_redirect=redirect)


def _task(t: dict[str, Any], folder: Path) -> tasks.ElicitTask:
    chosen = [k for k in ("builtin", "bounds", "items") if k in t]
    if len(chosen) > 1:
        raise StudyFileError(f"[task]: give one of builtin, bounds, items, not "
                             f"{' and '.join(chosen)}")
    gamma = None if "gamma" not in t else float(t["gamma"])
    if "items" in t:
        feats = None if "features" not in t else [f.strip() for f in t["features"].split(",")]
        task = tasks.load_items(folder / t["items"], features=feats, gamma=gamma)
    elif "bounds" in t:
        task = tasks.from_bounds(t["bounds"], names=t.get("names"), gamma=gamma)
    else:
        name = t.get("builtin", "thermal")
        if name not in ("thermal", "tabletop"):
            raise StudyFileError(f"task.builtin must be 'thermal' or 'tabletop', got {name!r}")
        task = tasks.builtin(name)
    if "table_image" in t:
        task = task.with_background(folder / t["table_image"])
    return task


def study_from_args(args: argparse.Namespace) -> Study:
    """The study of ``uupl serve``'s (or ``uupl elicit``'s) flags, or of ``--study``."""
    if getattr(args, "study", None):
        return load_study(args.study)
    if args.items:
        feats = None if args.features is None else [f.strip() for f in args.features.split(",")]
        task = tasks.load_items(args.items, features=feats, gamma=args.gamma)
    elif args.bounds:
        task = tasks.from_bounds(args.bounds, names=args.names, gamma=args.gamma)
    else:
        task = tasks.builtin(args.task or "thermal")
    if args.table_image:
        task = task.with_background(args.table_image)
    config = SessionConfig(queries=args.queries, adaptive=args.adaptive, initial=args.initial,
                           batch=args.batch, threshold=args.threshold,
                           max_queries=args.max_queries, calibration=args.calibration,
                           calibration_pairs=args.calibration_pairs, design=args.design,
                           gmm=not args.no_gmm, allow_ties=args.allow_ties,
                           randomize_sides=not args.fixed_sides)
    return Study(task=task, config=config, seed=args.seed,
                 per_participant_seeds=not args.same_seed,
                 show_map=bool(getattr(args, "show_map", False)))


__all__ = ["ENROLLMENTS", "PROLIFIC_KEYS", "Study", "StudyFileError", "load_study",
           "study_from_args"]
