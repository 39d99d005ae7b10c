"""Typed tasks: a study's features declared with a type (continuous, integer, binary,
ordinal, categorical), learned by a model with a :class:`uupl.Space`.

A :class:`SpaceTask` is built from a study file's ``[[features]]`` tables when they carry
``type`` (:func:`space_task`); its model is ``uupl.PreferenceModel(space=...)``, queries
come from the one loop in the model's space (``uupl.ActiveLoop(seed=...)``, no bounds),
so every option shown is a valid point: whole numbers for integer features, one of the
choices for the others, nothing rounded.

The model's coordinates are the space's (:mod:`uupl.space`): a continuous or integer
feature is its value, a binary one 0 / 1, an ordinal or categorical one the index of its
choice. The task's ``lo`` / ``hi`` are the box of those coordinates, and ``raw_option``
returns them (the interface's "raw" values are coordinates here), while
:meth:`SpaceTask.values` and :meth:`SpaceTask.describe` give the user's values (choice
names, ints, bools) and ``option()`` carries them as ``values``.

The learned function is drawn only for one or two features that are all continuous (a
curve or a heat map, as a box); any discrete feature, or more than two features, gives
``kind = "none"`` on the page (the session's ``learned.png`` then shows one slice per
feature through the best point, each over that feature's own values).

>>> task = space_task([
...     {"name": "speed", "type": "continuous", "lo": 0.2, "hi": 1.5, "unit": "m/s"},
...     {"name": "gaze", "type": "binary", "labels": ["off", "on"]},
...     {"name": "voice", "type": "categorical", "choices": ["calm", "cheerful"]},
... ])
>>> task.lo, task.hi
((0.2, 0.0, 0.0), (1.5, 1.0, 1.0))
>>> task.describe([0.5, 1.0, 1.0])
'speed 0.50 m/s, gaze on, voice cheerful'
>>> type(SpaceTask.from_spec(task.spec())).__name__
'SpaceTask'
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

import uupl
from uupl.elicit.errors import ElicitError, NotFoundError
from uupl.elicit.tasks.base import (
    F64,
    MAX_FITTED_WIDTH,
    USER_GAMMA,
    USER_GMM_WIDTH,
    ElicitTask,
    Item,
    Proposal,
    _fmt,
)

#: The ``kind`` of a typed task's spec.
SPACE_KIND = "space"
#: The feature types a study file may declare.
FEATURE_TYPES = ("continuous", "integer", "binary", "ordinal", "categorical")
#: How a binary feature without ``labels`` is shown (value 0, value 1).
BINARY_LABELS = ("off", "on")


@dataclass
class SpaceTask(ElicitTask):
    """A typed feature space (see the module's docstring); build one with
    :func:`space_task`."""

    KINDS: ClassVar[tuple[str, ...]] = (SPACE_KIND,)

    #: The features as :class:`uupl.Space` takes them (``name``, ``kind``, ``bounds``,
    #: ``choices``, ``labels``, ``unit``, ``digits``).
    features: tuple[dict[str, Any], ...]
    name: str = "space"
    kind: str = field(default=SPACE_KIND, init=False)
    feature_names: tuple[str, ...] = field(init=False)
    units: tuple[str, ...] = field(init=False)
    lo: tuple[float, ...] = field(init=False)
    hi: tuple[float, ...] = field(init=False)
    gamma: float = field(default=USER_GAMMA, init=False)
    gmm_width: float = field(default=USER_GMM_WIDTH, init=False)
    background: str | None = field(default=None, init=False)
    fitted: bool = field(default=True, init=False)
    items: tuple[Item, ...] = field(default=(), init=False, repr=False, compare=False)
    space: uupl.Space = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        try:
            self.space = uupl.Space([dict(f) for f in self.features])
        except (ValueError, TypeError) as e:
            raise ElicitError(f"features: {e}") from None
        self.feature_names = tuple(str(f["name"]) for f in self.features)
        self.units = tuple(str(f.get("unit", "")) for f in self.features)
        box = [_coordinate_box(f) for f in self.features]
        self.lo = tuple(b[0] for b in box)
        self.hi = tuple(b[1] for b in box)

    # ---------------------------------------------------------------- storage
    def spec(self) -> dict[str, Any]:
        """A JSON-ready description, stored with each session (:meth:`from_spec`): the
        shared keys and ``space``, the features as :class:`uupl.Space` takes them (so the
        stored coordinates can always be decoded)."""
        out = self._spec(folder=None, source_sha256=None)
        out["model_coordinates"] = ("the space's coordinates: continuous and integer "
                                    "features their values, binary 0/1, ordinal and "
                                    "categorical the index of the choice")
        out["space"] = [dict(f) for f in self.features]
        return out

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> SpaceTask:
        """The typed task a session stored with :meth:`spec`."""
        return cls(features=tuple(dict(f) for f in spec["space"]), name=str(spec["name"]))

    # ---------------------------------------------------------------- geometry
    @property
    def scaled(self) -> bool:
        """``False``: the model sees the space's coordinates."""
        return False

    @property
    def continuous(self) -> bool:
        """Whether every feature is continuous (the task is then a box, drawn as one)."""
        return all(f["kind"] == "continuous" for f in self.features)

    def _box(self) -> ElicitTask:
        """The same features as a fitted box (only for an all-continuous space)."""
        from uupl.elicit.tasks.box import BOUNDS_KIND, BoxTask

        return BoxTask(kind=BOUNDS_KIND, name=self.name, feature_names=self.feature_names,
                       units=self.units, lo=self.lo, hi=self.hi, gamma=self.gamma,
                       gmm_width=self.gmm_width, fitted=True)

    def sample(self, n: int, seed: int) -> F64:
        """``n`` random points of the space (model coordinates), each feature uniform over
        its values (continuous: its bounds), drawn with ``seed``."""
        rng = np.random.default_rng([seed, 0x5BACE])
        cols = []
        for f, lo, hi in zip(self.features, self.lo, self.hi, strict=True):
            if f["kind"] == "continuous":
                cols.append(rng.uniform(lo, hi, n))
            else:  # whole coordinates lo..hi
                cols.append(rng.integers(int(lo), int(hi), n, endpoint=True).astype(np.float64))
        return np.column_stack(cols) if cols else np.zeros((n, 0))

    def values(self, z: ArrayLike) -> dict[str, Any]:
        """The user's values of a point (model coordinates in): floats, ints, bools and
        choice names, by feature."""
        x = np.asarray(z, dtype=np.float64).ravel()
        return dict(self.space.decode(x))

    def template_values(self, z: ArrayLike) -> dict[str, Any]:
        """A point's values as a stimulus template reads them (model coordinates in): a
        choice's name for ordinal and categorical features, ``0`` / ``1`` for binary ones
        (so ``clip-{gaze}.mp4`` names a file), whole numbers for integer features, floats
        for continuous ones."""
        out: dict[str, Any] = {}
        for f, (name, v) in zip(self.features, self.values(z).items(), strict=True):
            out[name] = int(v) if f["kind"] == "binary" else v
        return out

    def template_points(self, limit: int = 4096) -> list[list[float]] | None:
        """Every point of a space without continuous features (model coordinates), for
        checking each stimulus file at start-up; ``None`` when a feature is continuous or
        there are more than ``limit`` points."""
        if any(f["kind"] == "continuous" for f in self.features):
            return None
        axes = [self.axis_values(k) for k in range(len(self.features))]
        if math.prod(len(a) for a in axes) > limit:
            return None
        return [list(map(float, p)) for p in itertools.product(*axes)]

    def axis_values(self, k: int, n: int = 201) -> F64:
        """Every value of feature ``k`` in model coordinates (``n`` evenly spaced ones
        for a continuous feature)."""
        lo, hi = self.lo[k], self.hi[k]
        if self.features[k]["kind"] == "continuous":
            return np.linspace(lo, hi, n)
        return np.arange(int(lo), int(hi) + 1, dtype=np.float64)

    def value_text(self, k: int, v: float) -> str:
        """Coordinate ``v`` of feature ``k`` as a participant reads it: a choice's label,
        a whole number, or a number with the feature's digits; with the unit."""
        f = self.features[k]
        labels = display_labels(f)
        if labels:
            i = int(round(v))
            return labels[i] if 0 <= i < len(labels) else _fmt(v)
        if f["kind"] == "integer":
            text = str(int(round(v)))
        elif f.get("digits") is not None:
            text = f"{v:.{int(f['digits'])}f}"
        else:
            text = _fmt(v)
        unit = f.get("unit", "")
        return f"{text} {unit}" if unit else text

    # ---------------------------------------------------------------- the model
    def new_model(self, levels: uupl.UncertaintyLevels | None, gmm: bool = True,
                  ties: bool = False, likelihood: str | None = None,
                  gamma: float | None = None,
                  population: uupl.Population | None = None,
                  graded: tuple[tuple[float, float, float], float] | None = None,
                  ) -> uupl.PreferenceModel:
        """An empty ``uupl.PreferenceModel(space=...)`` (the mixed kernel, fitted); with
        ``gamma``, the fixed ``RBF(gamma)`` in the space's coordinates. A typed space
        cannot start from a population prior yet (:class:`ElicitError`)."""
        if population is not None:
            raise ElicitError("a typed space cannot start from a population prior yet "
                              "(uupl.Population takes models of a box or of items)")
        g = self.gmm() if gmm else None
        if likelihood is None:
            likelihood = "ordered_probit" if ties else "probit"
        kernel = None if gamma is None else uupl.RBF(gamma=gamma)
        cuts, width = (None, None) if graded is None else graded
        return uupl.PreferenceModel(kernel, levels=levels, gmm=g, space=self.space,
                                    likelihood=likelihood, graded_cuts=cuts,
                                    graded_width=width)

    # ---------------------------------------------------------------- queries
    def propose(self, model: uupl.PreferenceModel, q: int, seed: int) -> Proposal:
        """The ``q``-th query (``q >= 1``) of a session seeded with ``seed``: the one
        loop (:class:`uupl.ActiveLoop` without bounds) in the model's space."""
        loop = uupl.ActiveLoop(seed=seed)
        za, zb = loop.propose(model, q)
        return Proposal(za, zb, seed=loop.query_seed(q))

    def probes(self, seed: int) -> F64:
        """512 random points of the space (the adaptive stopping rule's probes)."""
        return self.sample(512, seed)

    def grid(self, fine: bool = False) -> tuple[F64, tuple[int, ...]] | None:
        """The box's grid for one or two continuous features, else ``None``."""
        if not self.continuous or self.dim > 2:
            return None
        return self._box().grid(fine)

    def best(self, model: uupl.PreferenceModel, seed: int = 0) -> dict[str, Any]:
        """The best point of the space under the learned mean (``model.best``): its
        user's values as ``features``, its coordinates as ``point``, mean, unified std,
        the share of posterior draws in which it is the best (``probability``) and its
        label."""
        b = model.best(seed=seed)
        z = np.asarray(b["point"], dtype=np.float64)
        return {"features": self.values(z), "point": [float(v) for v in z],
                "mean": float(b["mean"]), "std": float(b["sd"]),
                "probability": float(b["probability"]), "label": self.describe(z)}

    def ranking(self, model: uupl.PreferenceModel) -> list[dict[str, Any]] | None:
        """``None``: the options of a space are not a list."""
        return None

    def learned_view(self, model: uupl.PreferenceModel, answers: int) -> dict[str, Any]:
        """A curve or heat map for one or two continuous features (as a box); ``kind``
        ``"none"`` for any discrete feature or more than two features."""
        if self.grid() is None:
            return {"kind": "none", "answers": answers}
        return self._box().learned_view(model, answers)

    # ---------------------------------------------------------------- checks
    def dominated_pair(self, monotone: Sequence[tuple[str, str]],
                       seed: int) -> tuple[list[float], list[float], int | None, int | None]:
        """An attention check: ``(z_better, z_worse, None, None)``, two points of the
        space equal on every other feature, the first better on every monotone one (a
        quarter of the range for a continuous feature, at least one step for an integer
        or ordinal one, the other value of a binary one). A categorical feature has no
        order and cannot be monotone."""
        sign = self._monotone(monotone)
        for k, s in enumerate(sign):
            if s != 0 and self.features[k]["kind"] == "categorical":
                raise ElicitError(f"monotone: {self.feature_names[k]!r} is categorical (its "
                                  "choices have no order)")
        rng = np.random.default_rng(seed)
        worse = self.sample(1, seed)[0]
        better = worse.copy()
        for k, s in enumerate(sign):
            if s == 0:
                continue
            lo, hi = self.lo[k], self.hi[k]
            if self.features[k]["kind"] == "continuous":
                step = 0.25 * (hi - lo)
                worse[k] = rng.uniform(lo + step, hi - step) - s * step / 2
            else:
                step = max(1.0, math.floor(0.25 * (hi - lo)))
                start = rng.integers(int(lo), int(hi - step), endpoint=True)
                worse[k] = float(start) if s > 0 else float(start + step)
            better[k] = worse[k] + s * step
        return better.tolist(), worse.tolist(), None, None

    # ---------------------------------------------------------------- display
    def describe(self, z: ArrayLike, item: int | None = None) -> str:
        """An option as a participant reads it: each feature's label or value with its
        unit (model coordinates in)."""
        x = np.asarray(z, dtype=np.float64).ravel()
        return ", ".join(f"{n} {self.value_text(k, float(v))}"
                         for k, (n, v) in enumerate(zip(self.feature_names, x, strict=True)))

    def export_values(self, z: ArrayLike, item: int | None) -> list[Any]:
        """The user's values of an option, in the features' order (the exports' cells)."""
        return list(self.values(z).values())

    def option(self, z: ArrayLike, item: int | None) -> dict[str, Any]:
        """What the page shows of one option: the coordinates (``x``), the label, and
        the user's values (``values``)."""
        out = super().option(z, item)
        out["values"] = self.values(z)
        return out

    def public(self) -> dict[str, Any]:
        """The task as the page needs it, with each feature's type and choices."""
        out = super().public()
        out["features"] = [{"name": f["name"], "type": f["kind"],
                            "choices": list(display_labels(f))} for f in self.features]
        return out

    def image_path(self, item: int) -> tuple[Path, str]:
        """Never found: a space has no items."""
        raise NotFoundError(f"item {item} has no image")

    def with_background(self, path: str | Path) -> SpaceTask:
        """Refused: a background picture is drawn under a 2-D box's points."""
        raise ElicitError("a background picture (table_image) needs a 2-D box of untyped "
                          "features")


def display_labels(f: dict[str, Any]) -> tuple[str, ...]:
    """How each value of a discrete feature is shown: its ``labels``, else its choices
    (ordinal, categorical) or :data:`BINARY_LABELS`; ``()`` for a numeric feature."""
    if f.get("labels"):
        return tuple(str(v) for v in f["labels"])
    if f["kind"] in ("ordinal", "categorical"):
        return tuple(str(v) for v in f["choices"])
    if f["kind"] == "binary":
        return BINARY_LABELS
    return ()


def _coordinate_box(f: dict[str, Any]) -> tuple[float, float]:
    """The model's coordinates of a feature run over ``[lo, hi]``."""
    if f["kind"] in ("continuous", "integer"):
        lo, hi = f["bounds"]
        return float(lo), float(hi)
    if f["kind"] == "binary":
        return 0.0, 1.0
    return 0.0, float(len(f["choices"]) - 1)


#: The keys of a typed ``[[features]]`` table each type takes besides name, type, unit,
#: digits, labels and hidden.
_TYPE_KEYS = {"continuous": ("lo", "hi"), "integer": ("lo", "hi"), "binary": (),
              "ordinal": ("choices",), "categorical": ("choices",)}


def space_task(tables: Sequence[dict[str, Any]],
               box: Sequence[tuple[float, float]] | None = None,
               names: Sequence[str] | None = None) -> SpaceTask:
    """The typed task of a study file's ``[[features]]`` tables (each with ``type``).

    Continuous and integer features take ``lo`` and ``hi`` (integer: whole numbers),
    ordinal and categorical ones ``choices`` (names, at least two, none twice), a binary
    one optionally ``labels = [off, on]``; ``unit``, ``digits`` and ``hidden`` as any
    feature. With ``box`` (``[task] bounds``, its features named ``names``) there must be
    one typed feature per column, in the box's order and names; a continuous or integer
    feature may then leave out ``lo`` / ``hi`` (the box's are used; given, they must
    agree), and the column of a discrete feature must be its coordinates' range (``0:1``
    binary, ``0:n-1`` for ``n`` choices). Every mistake raises :class:`ElicitError`
    naming ``features[k]`` and the feature.
    """
    if box is not None and len(box) != len(tables):
        raise ElicitError(f"features: {len(tables)} typed feature(s) but [task].bounds has "
                          f"{len(box)} column(s); declare a type for every feature of the box")
    seen: set[str] = set()
    out = []
    for k, t in enumerate(tables):
        name = str(t["name"])
        where = f"features[{k}] ({name!r})"
        if name in seen:
            raise ElicitError(f"{where}: the name {name!r} is used twice")
        seen.add(name)
        if names is not None and names[k] != name:
            raise ElicitError(f"{where}: [task] names feature {k + 1} {names[k]!r}; typed "
                              "features follow the box's order and names")
        kind = t.get("type")
        if kind not in FEATURE_TYPES:
            raise ElicitError(f"{where}: type must be one of {', '.join(FEATURE_TYPES)}, got "
                              f"{kind!r}")
        allowed = _TYPE_KEYS[kind]
        for key in ("lo", "hi", "choices"):
            if key in t and key not in allowed:
                raise ElicitError(f"{where}: a {kind} feature takes no {key!r}"
                                  + (" (its values are labels = [off, on])"
                                     if kind == "binary" and key == "choices" else ""))
        f: dict[str, Any] = {"name": name, "kind": kind}
        if kind in ("continuous", "integer"):
            lo, hi = _bounds(where, kind, t, None if box is None else box[k])
            f["bounds"] = [int(lo), int(hi)] if kind == "integer" else [lo, hi]
        else:
            if kind != "binary":
                f["choices"] = _choices(where, t.get("choices"))
            if box is not None:
                want = (0.0, 1.0 if kind == "binary" else float(len(f["choices"]) - 1))
                if tuple(float(v) for v in box[k]) != want:
                    raise ElicitError(f"{where}: its column of [task].bounds must be "
                                      f"{want[0]:g}:{want[1]:g} (the {kind} feature's "
                                      f"coordinates), got {box[k][0]:g}:{box[k][1]:g}")
        labels = t.get("labels")
        if labels is not None:
            n = 2 if kind == "binary" else len(f.get("choices", []))
            if kind in ("continuous", "integer"):
                raise ElicitError(f"{where}: a {kind} feature takes no labels (they name "
                                  "the values of binary, ordinal and categorical features)")
            if not isinstance(labels, (list, tuple)) or not all(
                    isinstance(v, str) for v in labels) or len(labels) != n or \
                    len(set(labels)) != n:
                raise ElicitError(f"{where}: labels must be {n} different strings, one per "
                                  f"{'value (off, on)' if kind == 'binary' else 'choice'}, "
                                  f"got {labels!r}")
            f["labels"] = [str(v) for v in labels]
        if t.get("unit"):
            f["unit"] = str(t["unit"])
        if t.get("digits") is not None:
            f["digits"] = int(t["digits"])
        out.append(f)
    return SpaceTask(features=tuple(out))


def _bounds(where: str, kind: str, t: dict[str, Any],
            box: tuple[float, float] | None) -> tuple[float, float]:
    """A continuous or integer feature's ``lo`` and ``hi`` (from the table, else the
    box's column), checked."""
    lo, hi = t.get("lo"), t.get("hi")
    if box is not None:
        for key, given, col in (("lo", lo, box[0]), ("hi", hi, box[1])):
            if given is not None and float(given) != float(col):
                raise ElicitError(f"{where}: {key} = {given:g} but its column of "
                                  f"[task].bounds says {col:g}")
        lo, hi = box if lo is None or hi is None else (lo, hi)
    if lo is None or hi is None:
        raise ElicitError(f"{where}: a {kind} feature needs lo and hi")
    for key, v in (("lo", lo), ("hi", hi)):
        if not math.isfinite(float(v)):
            raise ElicitError(f"{where}: {key} must be finite, got {v!r}")
        if kind == "integer" and float(v) != math.floor(float(v)):
            raise ElicitError(f"{where}: an integer feature's {key} must be a whole "
                              f"number, got {v!r}")
    if not float(lo) < float(hi):
        raise ElicitError(f"{where}: needs lo < hi, got lo = {lo:g}, hi = {hi:g}")
    if kind == "continuous" and not float(hi) - float(lo) < MAX_FITTED_WIDTH:
        raise ElicitError(f"{where}: {lo:g}..{hi:g} is wider than a fitted kernel holds; "
                          "rescale it")
    if kind == "integer":
        return float(int(lo)), float(int(hi))
    return float(lo), float(hi)


def _choices(where: str, choices: Any) -> list[str]:
    """An ordinal or categorical feature's choices, checked."""
    if choices is None:
        raise ElicitError(f"{where}: needs choices = [...] (the names of its values)")
    if not isinstance(choices, list) or not all(isinstance(c, str) for c in choices):
        raise ElicitError(f"{where}: choices must be a list of strings, got {choices!r}")
    if len(choices) < 2:
        raise ElicitError(f"{where}: needs at least two choices, got {choices!r}")
    if any(not c.strip() for c in choices):
        raise ElicitError(f"{where}: a choice is empty")
    dup = sorted({c for c in choices if choices.count(c) > 1})
    if dup:
        raise ElicitError(f"{where}: the choice {dup[0]!r} is given twice")
    return list(choices)


__all__ = ["BINARY_LABELS", "FEATURE_TYPES", "SPACE_KIND", "SpaceTask", "display_labels",
           "space_task"]
