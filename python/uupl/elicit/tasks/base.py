"""The interface every elicitation task provides, and what box and item tasks share.

:class:`ElicitTask` says what a task must do for the session, the web app, the terminal
and the output files: store itself (:meth:`~ElicitTask.spec` / :meth:`~ElicitTask.from_spec`),
map features to the model's coordinates and back, build its model, propose a query, say
which option is best, and show what the model learned. Its two implementations are
:class:`~uupl.elicit.tasks.box.BoxTask` (a box of features: the built-in tasks and
``--bounds``) and :class:`~uupl.elicit.tasks.items.ItemTask` (a CSV of candidate items).
"""

from __future__ import annotations

import math
import re
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

import uupl
from uupl.elicit.errors import ElicitError, NotFoundError

#: Width of the box every user-defined feature is mapped to before it reaches the model.
USER_SCALE = 10.0
#: RBF ``gamma`` and GMM width of user-defined tasks with a fixed kernel (``--gamma``; the
#: tabletop setting, in ``[0, 10]`` units); recorded but unused when the kernel is fitted.
USER_GAMMA = 0.3
USER_GMM_WIDTH = 0.63
#: A fitted kernel's lengthscales are near the feature's width; beyond this width (or
#: below its inverse) they leave the floats an RBF ``gamma = 1 / (2 l^2)`` can hold.
MAX_FITTED_WIDTH = 1e150
#: How a feature value or a bound is written: decimal digits with an optional sign, point
#: and exponent (``float`` alone would also take ``1_000``, ``nan`` or other scripts' digits).
NUMBER_RE = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
#: Image files an item may point to, with the content type they are served as.
IMAGE_TYPES = {
    ".png": "image/png",
    ".jpg": "image/jpeg",
    ".jpeg": "image/jpeg",
    ".gif": "image/gif",
    ".webp": "image/webp",
}

F64 = NDArray[np.float64]
_Task = TypeVar("_Task", bound="ElicitTask")


@dataclass(frozen=True)
class Item:
    """One candidate item of a CSV task."""

    name: str
    features: tuple[float, ...]
    #: Image path relative to the task's folder, or ``None``.
    image: str | None = None


@dataclass(frozen=True)
class Proposal:
    """A query to show: both options in model coordinates, for items their rows, and the
    seed it was drawn with (the loop's seed of the query; the session's for items)."""

    za: F64
    zb: F64
    item_a: int | None = None
    item_b: int | None = None
    seed: int = 0


class ElicitTask(ABC):
    """What a task of the elicitation app provides; build one with
    :func:`~uupl.elicit.tasks.builtin`, :func:`~uupl.elicit.tasks.from_bounds` or
    :func:`~uupl.elicit.tasks.load_items`, store it with :meth:`spec` and read it back
    with :func:`~uupl.elicit.tasks.from_spec`.

    The abstract methods are what differs between a box and a list of items; the rest
    (the map to model coordinates, the kernel and model, dominance, the text of an
    option) is shared and written once here.
    """

    #: The ``kind`` values of stored specs this type reads (:meth:`from_spec`).
    KINDS: ClassVar[tuple[str, ...]] = ()

    #: ``"thermal"``, ``"tabletop"``, ``"box"`` or ``"items"``: stored in the spec and
    #: shown to the page.
    kind: str
    name: str
    feature_names: tuple[str, ...]
    units: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    gamma: float
    gmm_width: float
    #: The candidate items (none for a box).
    items: tuple[Item, ...]
    #: A picture drawn under the points of a 2-D box (absolute path), e.g. a photo of
    #: the table.
    background: str | None
    #: Whether the model fits its kernel in the features' units (``False``: the fixed
    #: ``RBF(gamma)``, for a box or items in ``[0, 10]`` units).
    fitted: bool

    # ---------------------------------------------------------------- storage
    @abstractmethod
    def spec(self) -> dict[str, Any]:
        """A JSON-ready description, stored with each session (:meth:`from_spec`)."""

    @classmethod
    @abstractmethod
    def from_spec(cls: type[_Task], spec: dict[str, Any]) -> _Task:
        """The task a session stored with :meth:`spec` (any version's)."""

    @staticmethod
    def _spec_fields(spec: dict[str, Any]) -> dict[str, Any]:
        """The fields every stored box and item task has, read back from :meth:`_spec`'s
        description; a spec without ``fitted`` (stored before fitting existed) keeps its
        fixed kernel."""
        return {
            "name": str(spec["name"]),
            "feature_names": tuple(spec["feature_names"]),
            "units": tuple(spec["units"]),
            "lo": tuple(float(v) for v in spec["lo"]),
            "hi": tuple(float(v) for v in spec["hi"]),
            "gamma": float(spec["gamma"]),
            "gmm_width": float(spec["gmm_width"]),
            "background": spec.get("background"),
            "fitted": bool(spec.get("fitted", False)),
        }

    def _spec(self, folder: str | None, source_sha256: str | None) -> dict[str, Any]:
        """The stored description, its keys in the order every version has written."""
        return {
            "kind": self.kind,
            "name": self.name,
            "feature_names": list(self.feature_names),
            "units": list(self.units),
            "lo": list(self.lo),
            "hi": list(self.hi),
            "gamma": self.gamma,
            "gmm_width": self.gmm_width,
            "items": [{"name": it.name, "features": list(it.features), "image": it.image}
                      for it in self.items],
            "folder": folder,
            "source_sha256": source_sha256,
            "background": self.background,
            "fitted": self.fitted,
            "model_coordinates": (
                f"z = {USER_SCALE:g} (x - lo) / (hi - lo) per feature" if self.scaled
                else "the features themselves"),
        }

    # ---------------------------------------------------------------- geometry
    @property
    def dim(self) -> int:
        """Number of features."""
        return len(self.feature_names)

    @property
    @abstractmethod
    def scaled(self) -> bool:
        """Whether the model sees ``z = 10 (x - lo) / (hi - lo)`` instead of ``x``."""

    @property
    def model_bounds(self) -> F64:
        """The ``(d, 2)`` box of the model's inputs."""
        if self.scaled:
            return np.array([[0.0, USER_SCALE]] * self.dim)
        lo, hi = np.asarray(self.lo, dtype=np.float64), np.asarray(self.hi, dtype=np.float64)
        flat = hi <= lo  # items that agree on a feature: a unit-wide box around the value
        return np.column_stack([np.where(flat, lo - 0.5, lo), np.where(flat, hi + 0.5, hi)])

    def _span(self) -> F64:
        span = np.asarray(self.hi, dtype=np.float64) - np.asarray(self.lo, dtype=np.float64)
        return np.where(span > 0, span, 1.0)

    def to_model(self, X: ArrayLike) -> F64:
        """Raw features ``(n, d)`` to the model's coordinates."""
        x = np.atleast_2d(np.asarray(X, dtype=np.float64))
        if not self.scaled:
            return x
        z: F64 = (x - np.asarray(self.lo)) / self._span() * USER_SCALE  # no overflow near 1e308
        return z

    def to_raw(self, Z: ArrayLike) -> F64:
        """The model's coordinates ``(n, d)`` back to raw features."""
        z = np.atleast_2d(np.asarray(Z, dtype=np.float64))
        if not self.scaled:
            return z
        raw: F64 = np.asarray(self.lo) + z / USER_SCALE * self._span()
        return raw

    def item_matrix(self) -> F64:
        """Every item's features in model coordinates, ``(n_items, d)`` (``(0, d)`` for a
        box)."""
        X = np.array([it.features for it in self.items], dtype=np.float64)
        return self.to_model(X.reshape(len(self.items), self.dim))

    # ---------------------------------------------------------------- the model
    def kernel(self) -> uupl.RBF:
        """The task's RBF kernel: without a width when it is fitted, else ``RBF(gamma)``
        (model coordinates)."""
        return uupl.RBF() if self.fitted else uupl.RBF(gamma=self.gamma)

    def gmm(self) -> uupl.GmmScaling:
        """The task's uncertainty-weighted GMM: the default when the kernel is fitted,
        else the task's width (both in lengthscales)."""
        return uupl.GmmScaling() if self.fitted else uupl.GmmScaling(width=self.gmm_width)

    def designed_levels(self, branch: str = "rising") -> uupl.UncertaintyLevels:
        """The uncalibrated levels: the level design for this task's kernel."""
        return uupl.UncertaintyLevels.design(self.kernel(), branch=branch)

    def new_model(self, levels: uupl.UncertaintyLevels | None, gmm: bool = True,
                  ties: bool = False, likelihood: str | None = None,
                  gamma: float | None = None,
                  population: uupl.Population | None = None,
                  graded: tuple[tuple[float, float, float], float] | None = None,
                  ) -> uupl.PreferenceModel:
        """An empty :class:`uupl.PreferenceModel` for this task (fitted in the task's box,
        or the fixed kernel); with ``ties``, the ordered-probit likelihood, which explains
        "no preference" answers; ``likelihood`` names another one and ``gamma`` fixes
        ``RBF(gamma)`` in the model's coordinates (a study condition's own).
        ``population`` starts it from a population prior (``docs/population.md``): the
        kernel is then the population's, fitted from the earlier participants' models
        of this task, whichever of the above they used. ``graded`` gives a graded
        likelihood's cuts and width (a person's calibrated ones; ``levels`` is then
        ``None``, the graded likelihood's unit levels)."""
        g = self.gmm() if gmm else None
        if likelihood is None:
            likelihood = "ordered_probit" if ties else "probit"
        cuts, width = (None, None) if graded is None else graded
        if gamma is not None:
            return uupl.PreferenceModel(uupl.RBF(gamma=gamma), levels=levels, gmm=g,
                                        likelihood=likelihood, population=population,
                                        graded_cuts=cuts, graded_width=width)
        if self.fitted:
            return uupl.PreferenceModel(levels=levels, gmm=g, bounds=self.model_bounds,
                                        likelihood=likelihood, population=population,
                                        graded_cuts=cuts, graded_width=width)
        return uupl.PreferenceModel(self.kernel(), levels=levels, gmm=g, likelihood=likelihood,
                                    population=population, graded_cuts=cuts,
                                    graded_width=width)

    # ---------------------------------------------------------------- queries
    @abstractmethod
    def propose(self, model: uupl.PreferenceModel, q: int, seed: int) -> Proposal:
        """The ``q``-th query (``q >= 1``) of a session seeded with ``seed``."""

    @abstractmethod
    def probes(self, seed: int) -> F64:
        """Probe points of the adaptive stopping rule (model coordinates)."""

    @abstractmethod
    def grid(self, fine: bool = False) -> tuple[F64, tuple[int, ...]] | None:
        """A grid in model coordinates and its shape, or ``None`` when the task has none."""

    @abstractmethod
    def best(self, model: uupl.PreferenceModel, seed: int = 0) -> dict[str, Any]:
        """The best option under the learned mean, with its mean and unified std."""

    def _best_among(self, model: uupl.PreferenceModel, Z: F64,
                    as_items: bool) -> tuple[dict[str, Any], int]:
        """The row of ``Z`` with the highest learned mean, described (as item ``k`` when
        ``as_items``), and ``k``."""
        mean, var = model.predict(Z)
        k = int(np.argmax(mean))
        item = k if as_items else None
        return {
            "features": dict(zip(self.feature_names, self.raw_option(Z[k], item), strict=True)),
            "mean": float(mean[k]),
            "std": float(math.sqrt(max(float(var[k]), 0.0))),
            "label": self.describe(Z[k], item),
        }, k

    @abstractmethod
    def ranking(self, model: uupl.PreferenceModel) -> list[dict[str, Any]] | None:
        """Every option, best first, with its learned mean and unified std, or ``None``
        when the options are not a list."""

    @abstractmethod
    def learned_view(self, model: uupl.PreferenceModel, answers: int) -> dict[str, Any]:
        """The learned function for display after ``answers`` answers, with the unified
        standard deviation: ``kind`` ``"curve"`` (1-D), ``"heatmap"`` (2-D), ``"items"``
        (ranked by mean) or ``"none"``."""

    # ---------------------------------------------------------------- checks
    def _monotone(self, monotone: Sequence[tuple[str, str]]) -> F64:
        """``+1`` (higher is better), ``-1`` (lower is better) or ``0`` per feature."""
        sign = np.zeros(self.dim)
        for name, direction in monotone:
            if name not in self.feature_names:
                raise ElicitError(f"monotone: no feature {name!r} (features: "
                                  f"{', '.join(self.feature_names)})")
            if direction not in ("higher", "lower"):
                raise ElicitError(f"monotone: {name} must be 'higher' or 'lower', got "
                                  f"{direction!r}")
            sign[self.feature_names.index(name)] = 1.0 if direction == "higher" else -1.0
        if not sign.any():
            raise ElicitError("dominated checks need monotone features (e.g. price = "
                              "'lower')")
        return sign

    def dominance(self, za: ArrayLike, zb: ArrayLike,
                  monotone: Sequence[tuple[str, str]]) -> int:
        """``1`` if option ``a`` dominates ``b`` (at least as good on every monotone
        feature, better on one, equal on the others), ``-1`` if ``b`` dominates ``a``,
        else ``0``. Model coordinates in; the map to them preserves every order."""
        sign = self._monotone(monotone)
        d = (np.asarray(za, dtype=np.float64) - np.asarray(zb, dtype=np.float64)).ravel()
        if np.any(d[sign == 0] != 0):
            return 0
        better = d * sign
        if np.all(better >= 0) and np.any(better > 0):
            return 1
        if np.all(better <= 0) and np.any(better < 0):
            return -1
        return 0

    @abstractmethod
    def dominated_pair(self, monotone: Sequence[tuple[str, str]],
                       seed: int) -> tuple[list[float], list[float], int | None, int | None]:
        """An attention check: ``(z_better, z_worse, item_better, item_worse)``, a pair in
        which the first option dominates (:meth:`dominance`)."""

    # ---------------------------------------------------------------- display
    def describe(self, z: ArrayLike, item: int | None = None) -> str:
        """A one-line text of an option (model coordinates in, raw values out)."""
        x = self.raw_option(z, item)
        parts = []
        for name, unit, v in zip(self.feature_names, self.units, x, strict=True):
            parts.append(f"{name} {_fmt(float(v))}{(' ' + unit) if unit else ''}")
        text = ", ".join(parts)
        if item is not None:
            text = f"{self.items[item].name}: {text}"
        return text

    def raw_option(self, z: ArrayLike, item: int | None) -> list[float]:
        """An option's raw features: the item's own values, or the point mapped back."""
        if item is not None:
            return list(self.items[item].features)
        return [float(v) for v in self.to_raw(z)[0]]

    def export_values(self, z: ArrayLike, item: int | None) -> list[Any]:
        """An option's features as the exports write them: the raw values here; a typed
        task's user's values (choice names, ints, bools)."""
        return list(self.raw_option(z, item))

    def option(self, z: ArrayLike, item: int | None) -> dict[str, Any]:
        """What the page shows of one option."""
        out: dict[str, Any] = {"x": self.raw_option(z, item), "label": self.describe(z, item)}
        if item is not None:
            it = self.items[item]
            out.update(item=item, name=it.name, image=it.image is not None)
        return out

    def public(self) -> dict[str, Any]:
        """The task as the page needs it (no file system paths)."""
        return {
            "kind": self.kind,
            "name": self.name,
            "dim": self.dim,
            "feature_names": list(self.feature_names),
            "units": list(self.units),
            "lo": list(self.lo),
            "hi": list(self.hi),
            "n_items": len(self.items),
            "images": any(it.image for it in self.items),
            "background": self.background is not None,
        }

    @abstractmethod
    def image_path(self, item: int) -> tuple[Path, str]:
        """The image file of item ``item`` and its content type (:class:`NotFoundError`
        when it has none)."""

    def background_path(self) -> tuple[Path, str]:
        """The task's background picture and its content type."""
        if self.background is None:
            raise NotFoundError(f"task {self.name!r} has no background picture")
        path = Path(self.background)
        ctype = IMAGE_TYPES.get(path.suffix.lower())
        if ctype is None or not path.is_file():
            raise NotFoundError(f"the background picture {path.name!r} is missing")
        return path, ctype

    @abstractmethod
    def with_background(self: _Task, path: str | Path) -> _Task:
        """This 2-D task with a picture (png, jpeg, gif, webp) under its points."""


def _finite(v: F64) -> list[float]:
    """``v`` as floats, any non-finite value as ``0.0`` (JSON has no NaN)."""
    return [float(x) if math.isfinite(float(x)) else 0.0 for x in v]


def _number(text: str) -> float:
    """``text`` as a float if it is a number as :data:`NUMBER_RE` writes it, else NaN."""
    t = text.strip()
    return float(t) if NUMBER_RE.fullmatch(t) else math.nan


def _fmt(v: float) -> str:
    return f"{v:.4g}" if abs(v) >= 1e4 or (v != 0 and abs(v) < 1e-2) else f"{v:.2f}"


__all__ = [
    "IMAGE_TYPES",
    "MAX_FITTED_WIDTH",
    "NUMBER_RE",
    "USER_GAMMA",
    "USER_GMM_WIDTH",
    "USER_SCALE",
    "ElicitTask",
    "Item",
    "Proposal",
]
