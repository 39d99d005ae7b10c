"""What a person is asked about: the built-in tasks, a box of features, or a CSV of items.

* ``thermal`` — the paper's Simulation 1 domain, a room temperature in ``[10, 26]`` C;
* ``tabletop`` — Simulation 2's table, points in ``[-5, 5]^2`` drawn on a table picture;
* a box of feature bounds (``--bounds 0:1,10:50``);
* a CSV of candidate items: one row per item, a header, numeric feature columns, and
  optionally a ``name`` column and an ``image`` column (a path relative to the CSV's
  folder; the image is shown beside the item).

Every task's model works in the features' own units and fits its kernel:
``uupl.PreferenceModel(bounds=..., levels=..., likelihood=...)`` (ARD RBF, lengthscales
fitted after every answer, the task's box as the prior's unit cube; for items, the items'
bounding box) with the paper's probit likelihood and the session's designed or calibrated
levels (a calibration calibrates probit scales), not the library's graded default. The built-in
tasks keep the simulation study's hand-tuned widths (RBF ``gamma`` 0.4 / 0.3) only as
``gamma``, for comparison. ``--gamma`` (``from_bounds(..., gamma=g)``) restores the
earlier fixed kernel: features mapped linearly to ``[0, 10]`` (``z = 10 (x - lo) /
(hi - lo)``) and ``RBF(gamma=g)`` there; sessions stored before fitting existed load
that way too, and the session's ``result.json`` records which map the model uses.

>>> task = builtin("thermal")
>>> task.dim, task.feature_names, task.fitted
(1, ('temperature',), True)
>>> box = from_bounds("0:1,100:200", names="speed,price")
>>> box.to_model([[0.5, 200.0]]).tolist()
[[0.5, 200.0]]
>>> from_bounds("0:1,100:200", gamma=0.3).to_model([[0.5, 200.0]]).tolist()
[[5.0, 10.0]]
"""

from __future__ import annotations

import csv
import hashlib
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

import uupl
from uupl import sim
from uupl.elicit.errors import ElicitError, NotFoundError, TaskFileError

#: Width of the box every user-defined feature is mapped to before it reaches the model.
USER_SCALE = 10.0
#: RBF ``gamma`` and GMM width of user-defined tasks with a fixed kernel (``--gamma``; the
#: tabletop setting, in ``[0, 10]`` units); recorded but unused when the kernel is fitted.
USER_GAMMA = 0.3
USER_GMM_WIDTH = 0.63
#: A fitted kernel's lengthscales are near the feature's width; beyond this width (or
#: below its inverse) they leave the floats an RBF ``gamma = 1 / (2 l^2)`` can hold.
MAX_FITTED_WIDTH = 1e150
#: At most this many candidate pairs are screened per query among items (a fixed,
#: seeded subset of all pairs when there are more).
MAX_PAIRS = 20_000
#: Column names (case-insensitive) that name an item or its image rather than a feature.
NAME_COLUMNS = ("name", "id", "label", "item", "model")
IMAGE_COLUMNS = ("image", "image_path", "picture", "photo")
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

_BUILTIN: dict[str, dict[str, Any]] = {
    "thermal": {
        "feature_names": ("temperature",),
        "units": ("°C",),
        "lo": (10.0,),
        "hi": (26.0,),
    },
    "tabletop": {
        "feature_names": ("x", "y"),
        "units": ("", ""),
        "lo": (-5.0, -5.0),
        "hi": (5.0, 5.0),
    },
}

F64 = NDArray[np.float64]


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


@dataclass
class ElicitTask:
    """A task of the elicitation app; build it with :func:`builtin`, :func:`from_bounds`,
    :func:`load_items` or :func:`from_args`, store it with :meth:`spec`."""

    kind: str
    name: str
    feature_names: tuple[str, ...]
    units: tuple[str, ...]
    lo: tuple[float, ...]
    hi: tuple[float, ...]
    gamma: float
    gmm_width: float
    items: tuple[Item, ...] = ()
    folder: str | None = None
    source_sha256: str | None = None
    #: A picture drawn under the points of a 2-D task (absolute path), e.g. a photo of
    #: the table.
    background: str | None = None
    #: Whether the model fits its kernel in the features' units (``False``: the fixed
    #: ``RBF(gamma)``, for a box or items in ``[0, 10]`` units).
    fitted: bool = False
    _pairs: tuple[NDArray[np.int64], NDArray[np.int64]] | None = field(
        default=None, repr=False, compare=False
    )

    # ---------------------------------------------------------------- geometry
    @property
    def dim(self) -> int:
        """Number of features."""
        return len(self.feature_names)

    @property
    def scaled(self) -> bool:
        """Whether the model sees ``z = 10 (x - lo) / (hi - lo)`` instead of ``x`` (a box
        or items with a fixed ``gamma``)."""
        return self.kind in ("box", "items") and not self.fitted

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

    def new_model(self, levels: uupl.UncertaintyLevels, gmm: bool = True,
                  ties: bool = False) -> uupl.PreferenceModel:
        """An empty :class:`uupl.PreferenceModel` for this task (fitted in the task's box,
        or the fixed kernel); with ``ties``, the ordered-probit likelihood, which explains
        "no preference" answers."""
        g = self.gmm() if gmm else None
        likelihood = "ordered_probit" if ties else "probit"
        if self.fitted:
            return uupl.PreferenceModel(levels=levels, gmm=g, bounds=self.model_bounds,
                                        likelihood=likelihood)
        return uupl.PreferenceModel(self.kernel(), levels=levels, gmm=g, likelihood=likelihood)

    def item_matrix(self) -> F64:
        """Every item's features in model coordinates, ``(n_items, d)``."""
        return self.to_model(np.array([it.features for it in self.items], dtype=np.float64))

    def candidate_pairs(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Index pairs ``(i, j)`` of distinct items screened for each query.

        Every pair with different features when there are at most :data:`MAX_PAIRS`, else a
        fixed subset drawn with seed 0 (the same for every query and every session).
        """
        if self._pairs is None:
            Z = self.item_matrix()
            i, j = np.triu_indices(len(Z), k=1)
            keep = np.any(Z[i] != Z[j], axis=1)
            i, j = i[keep], j[keep]
            if len(i) > MAX_PAIRS:
                pick = np.sort(np.random.default_rng(0).choice(len(i), MAX_PAIRS, replace=False))
                i, j = i[pick], j[pick]
            if len(i) == 0:
                raise ElicitError("the items need at least two with different features")
            self._pairs = (i.astype(np.int64), j.astype(np.int64))
        return self._pairs

    def propose(self, model: uupl.PreferenceModel, q: int, seed: int) -> Proposal:
        """The ``q``-th query (``q >= 1``) of a session seeded with ``seed``: in the box,
        the project's one active-learning loop (:class:`uupl.ActiveLoop`, the library's
        query policy and seed rule, the same step ``run_loop`` and ``uupl demo`` take);
        among items, the model's most informative pair of the candidates."""
        if self.kind == "items":
            i, j = self.candidate_pairs()
            Z = self.item_matrix()
            k = model.best_candidate(Z[i], Z[j])
            return Proposal(Z[i[k]], Z[j[k]], int(i[k]), int(j[k]), seed=seed)
        loop = uupl.ActiveLoop(self.model_bounds, seed=seed)
        za, zb = loop.propose(model, q)
        return Proposal(za, zb, seed=loop.query_seed(q))

    def probes(self, seed: int) -> F64:
        """Probe points of the adaptive stopping rule (model coordinates)."""
        if self.kind == "items":
            return self.item_matrix()
        return uupl.AdaptiveStop.probe_box(self.model_bounds, n=512, seed=seed)

    def grid(self, fine: bool = False) -> tuple[F64, tuple[int, ...]] | None:
        """A grid over the box in model coordinates and its shape (``None`` above 2-D and
        for items): 201 / 41 x 41 points, or 801 / 101 x 101 when ``fine``."""
        if self.kind == "items" or self.dim > 2:
            return None
        b = self.model_bounds
        n = (801 if fine else 201) if self.dim == 1 else (101 if fine else 41)
        axes = [np.linspace(lo, hi, n) for lo, hi in b]
        if self.dim == 1:
            return axes[0][:, None], (n,)
        gx, gy = np.meshgrid(axes[0], axes[1], indexing="ij")
        return np.column_stack([gx.ravel(), gy.ravel()]), (n, n)

    def best(self, model: uupl.PreferenceModel, seed: int = 0) -> dict[str, Any]:
        """The best item or point under the learned mean, with its mean and unified std."""
        if self.kind == "items":
            Z = self.item_matrix()
        else:
            g = self.grid(fine=True)
            Z = g[0] if g is not None else uupl.AdaptiveStop.probe_box(
                self.model_bounds, n=4096, seed=seed)
            if len(model) > 0:
                Z = np.vstack([Z, model.points])
        mean, var = model.predict(Z)
        k = int(np.argmax(mean))
        out: dict[str, Any] = {
            "features": dict(zip(self.feature_names,
                                 self.raw_option(Z[k], k if self.kind == "items" else None),
                                 strict=True)),
            "mean": float(mean[k]),
            "std": float(math.sqrt(max(float(var[k]), 0.0))),
            "label": self.describe(Z[k], k if self.kind == "items" else None),
        }
        if self.kind == "items":
            out["item"] = k
            out["name"] = self.items[k].name
        return out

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

    def dominated_pair(self, monotone: Sequence[tuple[str, str]],
                       seed: int) -> tuple[list[float], list[float], int | None, int | None]:
        """An attention check: ``(z_better, z_worse, item_better, item_worse)``, a pair in
        which the first option dominates (:meth:`dominance`). Items: a random dominated
        pair among them; a box: a random point and the point a quarter of the box better
        on every monotone feature."""
        sign = self._monotone(monotone)
        rng = np.random.default_rng(seed)
        if self.kind == "items":
            Z = self.item_matrix()
            pairs = [(i, j) for i in range(len(Z)) for j in range(len(Z))
                     if i != j and self.dominance(Z[i], Z[j], monotone) == 1]
            if not pairs:
                raise ElicitError("dominated checks: no item dominates another on the "
                                  "monotone features (and equals it on the others)")
            i, j = pairs[int(rng.integers(len(pairs)))]
            return Z[i].tolist(), Z[j].tolist(), i, j
        b = self.model_bounds
        step = 0.25 * (b[:, 1] - b[:, 0])
        lo = np.where(sign != 0, b[:, 0] + step, b[:, 0])
        hi = np.where(sign != 0, b[:, 1] - step, b[:, 1])
        z = rng.uniform(lo, hi)
        better = z + sign * step
        return better.tolist(), z.tolist(), None, None

    def ranking(self, model: uupl.PreferenceModel) -> list[dict[str, Any]] | None:
        """Every item, best first, with its learned mean and unified std (``None`` for a
        box task, whose options are not a list)."""
        if self.kind != "items":
            return None
        mean, var = model.predict(self.item_matrix())
        order = np.argsort(-mean, kind="stable")
        return [{"rank": r + 1, "item": int(k), "name": self.items[k].name,
                 "mean": float(mean[k]), "std": float(math.sqrt(max(float(var[k]), 0.0)))}
                for r, k in enumerate(order)]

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

    def image_path(self, item: int) -> tuple[Path, str]:
        """The image file of item ``item`` and its content type; only files inside the
        task's folder (after resolving links) are returned."""
        if not (0 <= item < len(self.items)) or self.items[item].image is None:
            raise NotFoundError(f"item {item} has no image")
        assert self.folder is not None
        folder = Path(self.folder).resolve()
        path = (folder / str(self.items[item].image)).resolve()
        if not path.is_relative_to(folder) or not path.is_file():
            raise NotFoundError(f"item {item}'s image is not a file inside the task folder")
        ctype = IMAGE_TYPES.get(path.suffix.lower())
        if ctype is None:
            raise NotFoundError(f"item {item}'s image is not a png, jpeg, gif or webp file")
        return path, ctype

    def background_path(self) -> tuple[Path, str]:
        """The task's background picture and its content type."""
        if self.background is None:
            raise NotFoundError(f"task {self.name!r} has no background picture")
        path = Path(self.background)
        ctype = IMAGE_TYPES.get(path.suffix.lower())
        if ctype is None or not path.is_file():
            raise NotFoundError(f"the background picture {path.name!r} is missing")
        return path, ctype

    def with_background(self, path: str | Path) -> ElicitTask:
        """This 2-D task with a picture (png, jpeg, gif, webp) under its points."""
        p = Path(path).resolve()
        if self.dim != 2 or self.kind == "items":
            raise ElicitError("a background picture needs a 2-D task (tabletop or a 2-D box)")
        if not p.is_file() or p.suffix.lower() not in IMAGE_TYPES:
            raise ElicitError(f"background {str(path)!r} is not a png, jpeg, gif or webp file")
        self.background = str(p)
        return self

    # ---------------------------------------------------------------- storage
    def spec(self) -> dict[str, Any]:
        """A JSON-ready description, stored with each session (:func:`from_spec`)."""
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
            "folder": self.folder,
            "source_sha256": self.source_sha256,
            "background": self.background,
            "fitted": self.fitted,
            "model_coordinates": (
                f"z = {USER_SCALE:g} (x - lo) / (hi - lo) per feature" if self.scaled
                else "the features themselves"),
        }


def from_spec(spec: dict[str, Any]) -> ElicitTask:
    """The task a session stored with :meth:`ElicitTask.spec`."""
    return ElicitTask(
        kind=str(spec["kind"]),
        name=str(spec["name"]),
        feature_names=tuple(spec["feature_names"]),
        units=tuple(spec["units"]),
        lo=tuple(float(v) for v in spec["lo"]),
        hi=tuple(float(v) for v in spec["hi"]),
        gamma=float(spec["gamma"]),
        gmm_width=float(spec["gmm_width"]),
        items=tuple(Item(str(it["name"]), tuple(float(v) for v in it["features"]),
                         it.get("image")) for it in spec.get("items", [])),
        folder=spec.get("folder"),
        source_sha256=spec.get("source_sha256"),
        background=spec.get("background"),
        fitted=bool(spec.get("fitted", False)),
    )


def builtin(name: str) -> ElicitTask:
    """The built-in task ``"thermal"`` (1-D) or ``"tabletop"`` (2-D)."""
    if name not in _BUILTIN:
        raise ElicitError(f"unknown task {name!r}; built-in tasks are {sorted(_BUILTIN)}")
    b = _BUILTIN[name]
    # the kernel width and GMM width of the simulation task of the same name (Rust)
    settings = sim.Task(name).settings
    return ElicitTask(kind=name, name=name, feature_names=b["feature_names"], units=b["units"],
                      lo=b["lo"], hi=b["hi"], gamma=settings["gamma"],
                      gmm_width=settings["gmm_width"], fitted=True)


def from_bounds(text: str, names: str | None = None, gamma: float | None = None) -> ElicitTask:
    """A box task from ``"lo:hi,lo:hi,..."`` and optional comma-separated feature names;
    fitted unless ``gamma`` fixes the kernel (in ``[0, 10]`` units)."""
    lo: list[float] = []
    hi: list[float] = []
    for k, part in enumerate(text.split(","), start=1):
        bits = part.split(":")
        if len(bits) != 2:
            raise ElicitError(f"--bounds: feature {k} is {part!r}, expected lo:hi")
        a, b = _number(bits[0]), _number(bits[1])
        if not (math.isfinite(a) and math.isfinite(b) and a < b):
            raise ElicitError(f"--bounds: feature {k} needs finite lo < hi, got {part!r}")
        if not math.isfinite(b - a):
            raise ElicitError(f"--bounds: feature {k} is {part!r}, wider than a float holds "
                              "(hi - lo overflows); rescale it")
        if gamma is None and not (1 / MAX_FITTED_WIDTH < b - a < MAX_FITTED_WIDTH):
            raise ElicitError(f"--bounds: feature {k} is {part!r}, {b - a:g} wide; a fitted "
                              f"kernel needs widths within 1e-150 .. 1e150: rescale it, or "
                              "fix the kernel with --gamma (features mapped to [0, 10])")
        lo.append(a)
        hi.append(b)
    feature_names = _names(names, len(lo))
    return ElicitTask(kind="box", name="box", feature_names=feature_names,
                      units=("",) * len(lo), lo=tuple(lo), hi=tuple(hi),
                      gamma=USER_GAMMA if gamma is None else gamma, gmm_width=USER_GMM_WIDTH,
                      fitted=gamma is None)


def _names(names: str | None, d: int) -> tuple[str, ...]:
    if names is None:
        return tuple(f"x{k + 1}" for k in range(d))
    out = tuple(n.strip() for n in names.split(","))
    if len(out) != d or any(not n for n in out):
        raise ElicitError(f"--names: expected {d} non-empty comma-separated names, got {names!r}")
    return out


def load_items(path: str | Path, features: Sequence[str] | None = None,
               gamma: float | None = None) -> ElicitTask:
    """A task of candidate items from a CSV file.

    The first line is the header. Feature columns are ``features`` if given (each once),
    else every column except the name columns (``name``, ``id``, ``label``, ``item``, ``model``; the
    first of these in this order names the item) and the image column (``image``,
    ``image_path``, ``picture``, ``photo``; at most one); every feature value must be a
    finite number in decimal notation (:data:`NUMBER_RE`). An image is a path relative to
    the CSV's folder that stays inside it. Any problem raises :class:`TaskFileError`
    naming the file, line and column.
    """
    p = Path(path)
    shown = str(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise TaskFileError(shown, 0, None, f"cannot read the file ({e.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise TaskFileError(shown, line, None, "not UTF-8 text") from None
    reader = csv.reader(text.splitlines(keepends=True), strict=True)
    try:
        header = next(reader)
    except StopIteration:
        raise TaskFileError(shown, 1, None, "the file is empty; expected a header row") from None
    except csv.Error as e:
        raise TaskFileError(shown, reader.line_num, None, str(e)) from None
    header = [h.strip() for h in header]
    seen: dict[str, int] = {}
    for k, h in enumerate(header, start=1):
        if not h:
            raise TaskFileError(shown, 1, k, "empty column name in the header")
        if h.lower() in seen:
            raise TaskFileError(shown, 1, f"{k} ({h})",
                                f"duplicate column name (also column {seen[h.lower()]})")
        seen[h.lower()] = k
    lower = [h.lower() for h in header]
    name_cols = [k for k, h in enumerate(lower) if h in NAME_COLUMNS]
    image_cols = [k for k, h in enumerate(lower) if h in IMAGE_COLUMNS]
    if len(image_cols) > 1:
        k = image_cols[1]
        raise TaskFileError(shown, 1, f"{k + 1} ({header[k]})", "a second image column (also "
                            f"column {image_cols[0] + 1}); keep one")
    name_col = min(name_cols, key=lambda k: NAME_COLUMNS.index(lower[k]), default=None)
    image_col = image_cols[0] if image_cols else None
    if features is not None:
        feat_cols = []
        for f in features:
            if f.lower() not in seen:
                raise TaskFileError(shown, 1, None,
                                    f"no column named {f!r} (columns: {', '.join(header)})")
            k = seen[f.lower()] - 1
            if k in feat_cols:
                raise ElicitError(f"--features: column {header[k]!r} is named twice")
            feat_cols.append(k)
    else:
        feat_cols = [k for k in range(len(header)) if k not in (*name_cols, *image_cols)]
    if not feat_cols:
        raise TaskFileError(shown, 1, None, "no feature column (every column is a name or image)")
    folder = p.resolve().parent
    items: list[Item] = []
    lines: list[int] = []
    try:
        for row in reader:
            line = reader.line_num
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise TaskFileError(shown, line, None,
                                    f"expected {len(header)} fields, found {len(row)}")
            vals = []
            for k in feat_cols:
                cell = row[k].strip()
                v = _number(cell)
                if not math.isfinite(v):
                    hint = ("" if features is not None or math.isinf(v) else
                            "; a text column that is not a name or image column must be "
                            "left out: name the feature columns with --features (study "
                            "file: task.features)")
                    raise TaskFileError(shown, line, f"{k + 1} ({header[k]})",
                                        f"{cell!r} is not a finite number{hint}")
                vals.append(v)
            image = None
            if image_col is not None and row[image_col].strip():
                image = _check_image(shown, line, f"{image_col + 1} ({header[image_col]})",
                                     folder, row[image_col].strip())
            name = row[name_col].strip() if name_col is not None else f"item {len(items) + 1}"
            items.append(Item(name or f"item {len(items) + 1}", tuple(vals), image))
            lines.append(line)
    except csv.Error as e:
        raise TaskFileError(shown, reader.line_num, None, str(e)) from None
    if len(items) < 2:
        raise TaskFileError(shown, reader.line_num, None,
                            f"needs at least 2 items, found {len(items)}")
    X = np.array([it.features for it in items])
    lo, hi = X.min(axis=0).tolist(), X.max(axis=0).tolist()
    for j, k in enumerate(feat_cols):
        if not math.isfinite(hi[j] - lo[j]):
            raise TaskFileError(shown, lines[int(np.argmax(X[:, j]))], f"{k + 1} ({header[k]})",
                                f"the values run from {lo[j]:g} to {hi[j]:g}, wider than a "
                                "float holds (max - min overflows); rescale the column")
        if gamma is None and hi[j] - lo[j] >= MAX_FITTED_WIDTH:
            raise TaskFileError(shown, lines[int(np.argmax(X[:, j]))], f"{k + 1} ({header[k]})",
                                f"the values run from {lo[j]:g} to {hi[j]:g}; a fitted kernel "
                                "needs widths below 1e150: rescale the column, or fix the "
                                "kernel with --gamma (features mapped to [0, 10])")
    task = ElicitTask(
        kind="items", name=p.stem, feature_names=tuple(header[k] for k in feat_cols),
        units=("",) * len(feat_cols), lo=tuple(lo), hi=tuple(hi),
        gamma=USER_GAMMA if gamma is None else gamma,
        gmm_width=USER_GMM_WIDTH, items=tuple(items), folder=str(folder),
        source_sha256=hashlib.sha256(raw).hexdigest(), fitted=gamma is None,
    )
    task.candidate_pairs()  # fails here, naming the problem, if no pair differs
    return task


def _check_image(shown: str, line: int, column: str, folder: Path, rel: str) -> str:
    candidate = Path(rel)
    if candidate.is_absolute() or ".." in candidate.parts:
        raise TaskFileError(shown, line, column,
                            f"image {rel!r} must be a relative path inside the CSV's folder")
    resolved = (folder / candidate).resolve()
    if not resolved.is_relative_to(folder):
        raise TaskFileError(shown, line, column, f"image {rel!r} leads outside the CSV's folder")
    if not resolved.is_file():
        raise TaskFileError(shown, line, column, f"image {rel!r} is not a file")
    if resolved.suffix.lower() not in IMAGE_TYPES:
        raise TaskFileError(shown, line, column,
                            f"image {rel!r} is not a png, jpeg, gif or webp file")
    return candidate.as_posix()


def _number(text: str) -> float:
    """``text`` as a float if it is a number as :data:`NUMBER_RE` writes it, else NaN."""
    t = text.strip()
    return float(t) if NUMBER_RE.fullmatch(t) else math.nan


def _fmt(v: float) -> str:
    return f"{v:.4g}" if abs(v) >= 1e4 or (v != 0 and abs(v) < 1e-2) else f"{v:.2f}"


__all__ = [
    "IMAGE_TYPES",
    "MAX_PAIRS",
    "NUMBER_RE",
    "USER_GAMMA",
    "USER_GMM_WIDTH",
    "USER_SCALE",
    "ElicitTask",
    "Item",
    "Proposal",
    "builtin",
    "from_bounds",
    "from_spec",
    "load_items",
]
