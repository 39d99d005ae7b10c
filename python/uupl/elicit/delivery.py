"""The delivery robot's behaviours as options: each option's path, planned by the
simulation crate's A* (:func:`uupl.robot.astar`), drawn as a small animated SVG.

For ``[stimulus] kind = "trajectory"`` (:mod:`uupl.elicit.display`): the options of the
study are behaviour parameters of the paper's tabletop delivery robot (Sec. IV-C: a
Kinova arm carrying a cup across a 1 m x 1 m table), each a feature named after the
parameter it sets (any parameter not a feature keeps its default):

============  ===========  =======  =================================================
feature       range        default  what it changes
============  ===========  =======  =================================================
avoidance     0 .. 30      10       A*'s importance weight: a step costs its length times
                                    ``1 + avoidance * importance`` (0: the straight line)
clearance     0 .. 0.1 m   0        what is on the table is grown by this distance before
                                    planning (each cell takes the largest importance
                                    within ``clearance``)
speed         0.05 .. 0.3  0.15     the cup's cruising speed (m/s), reached and left at
              m/s                   0.5 m/s² at both ends
caution       0 .. 0.9     0        the share of the speed dropped over the most
                                    important spot (``v = speed * (1 - caution * i)``)
============  ===========  =======  =================================================

The scene is the tabletop task's table, ``[-5, 5]^2`` in table units (1 unit = 10 cm),
on the simulation's 101 x 101 grid, from ``(-4.5, -4.5)`` to ``(4.5, 4.5)``. Its importance
map (min-max normalised to ``[0, 1]``) is the tabletop task's ground truth (three objects,
``uupl.sim.Tabletop``), or a study's own ``objects``: each a round bump
``importance * exp(-d^2 / (2 radius^2))`` at ``(x, y)``, drawn with its name.

:func:`render` plans an option and draws it: the table, what is on it, the path, the cup
moving along it at the planned speeds (SVG ``animateMotion``, once, frozen at the goal),
and the speed along the path. It runs no matplotlib and writes no file; results are
cached per option. Numbers (the path's length and duration, the speed axis) are drawn only
when ``numbers`` is true, i.e. when no parameter feature is hidden from participants.

>>> scene = Scene(objects=(SceneObject("cup", 0.0, 0.0, 1.5, 1.0),))
>>> straight = plan({"avoidance": 0.0}, scene)
>>> careful = plan({"avoidance": 30.0}, scene)
>>> straight.importance_max > 0.9 > 0.2 > careful.importance_max
True
>>> round(straight.length, 2), straight.seconds > 0
(1.27, True)
>>> svg = render({"avoidance": 30.0, "speed": 0.2}, scene)
>>> svg.startswith("<svg") and "animateMotion" in svg
True
"""

from __future__ import annotations

import base64
import functools
import html
import math
import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from uupl.elicit.errors import ElicitError

#: Grid points per side of the table (the simulation's tabletop grid).
SIDE = 101
#: The table's half width in table units (the tabletop task's box is ``[-5, 5]^2``).
HALF = 5.0
#: Metres per table unit (the simulation's ``METRES_PER_UNIT``).
METRES_PER_UNIT = 0.1
#: Acceleration at the start and braking before the goal (m/s²).
ACCELERATION = 0.5
#: The cup's start and goal on the table (table units), as the simulation's delivery.
START = (-4.5, -4.5)
GOAL = (4.5, 4.5)


@dataclass(frozen=True)
class Parameter:
    """One behaviour parameter: its range, default, unit and meaning."""

    name: str
    lo: float
    hi: float
    default: float
    unit: str
    doc: str


#: The behaviour parameters an option may set, by feature name.
PARAMETERS: dict[str, Parameter] = {p.name: p for p in (
    Parameter("avoidance", 0.0, 30.0, 10.0, "",
              "how strongly the path avoids what is on the table (A*'s importance weight)"),
    Parameter("clearance", 0.0, 0.1, 0.0, "m",
              "how far what is on the table is grown before planning"),
    Parameter("speed", 0.05, 0.3, 0.15, "m/s", "the cup's cruising speed"),
    Parameter("caution", 0.0, 0.9, 0.0, "",
              "the share of the speed dropped over the most important spot"),
)}


@dataclass(frozen=True)
class SceneObject:
    """Something on the table: a round bump of importance at ``(x, y)`` (table units)."""

    name: str
    x: float
    y: float
    radius: float
    importance: float = 1.0

    def __post_init__(self) -> None:
        where = f"stimulus.objects: {self.name!r}" if self.name else "stimulus.objects"
        for key in ("x", "y"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and -HALF <= v <= HALF):
                raise ElicitError(f"{where}: {key} must be a number in [-5, 5] (table units), "
                                  f"got {v!r}")
        if not (isinstance(self.radius, (int, float)) and 0.05 <= self.radius <= 2 * HALF):
            raise ElicitError(f"{where}: radius must be in 0.05 .. 10 (table units), got "
                              f"{self.radius!r}")
        if not (isinstance(self.importance, (int, float)) and 0 < self.importance < math.inf):
            raise ElicitError(f"{where}: importance must be a positive number, got "
                              f"{self.importance!r}")


@dataclass(frozen=True)
class Scene:
    """The table: what is on it (``()``: the tabletop task's own three objects), and the
    cup's start and goal (table units)."""

    objects: tuple[SceneObject, ...] = ()
    start: tuple[float, float] = START
    goal: tuple[float, float] = GOAL

    def __post_init__(self) -> None:
        for key in ("start", "goal"):
            p = getattr(self, key)
            if (len(p) != 2 or not all(isinstance(v, (int, float)) and math.isfinite(v)
                                       and -HALF <= v <= HALF for v in p)):
                raise ElicitError(f"stimulus.{key} must be [x, y] in [-5, 5] (table units), "
                                  f"got {list(p)!r}")

    @staticmethod
    def from_table(objects: Sequence[Mapping[str, object]] = (),
                   start: Sequence[float] | None = None,
                   goal: Sequence[float] | None = None) -> Scene:
        """A scene from a study file's ``objects`` (tables with ``name``, ``x``, ``y``,
        ``radius``, ``importance``), ``start`` and ``goal``; mistakes name the key."""
        keys = {"name", "x", "y", "radius", "importance"}
        out = []
        for k, o in enumerate(objects):
            if not isinstance(o, Mapping):
                raise ElicitError(f"stimulus.objects[{k}] must be a table, got {o!r}")
            unknown = sorted(set(o) - keys)
            if unknown:
                raise ElicitError(f"stimulus.objects[{k}]: unknown key {unknown[0]!r} (known "
                                  f"here: {', '.join(sorted(keys))})")
            for key in ("x", "y", "radius"):
                if key not in o:
                    raise ElicitError(f"stimulus.objects[{k}] needs {key!r}")
            name = o.get("name", "")
            if not isinstance(name, str) or len(name) > 40:
                raise ElicitError(f"stimulus.objects[{k}].name must be a short string")
            values: dict[str, float] = {}
            for key in ("x", "y", "radius", "importance"):
                v = o.get(key, 1.0)
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise ElicitError(f"stimulus.objects[{k}].{key} must be a number, got "
                                      f"{v!r}")
                values[key] = float(v)
            out.append(SceneObject(name, values["x"], values["y"], values["radius"],
                                   values["importance"]))
        pts = {}
        for key, p in (("start", start), ("goal", goal)):
            if p is None:
                continue
            if (not isinstance(p, Sequence) or len(p) != 2
                    or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in p)):
                raise ElicitError(f"stimulus.{key} must be [x, y], got {p!r}")
            pts[key] = (float(p[0]), float(p[1]))
        return Scene(objects=tuple(out), **pts)


def _axis() -> np.ndarray:
    return np.linspace(-HALF, HALF, SIDE)


@functools.lru_cache(maxsize=16)
def importance(scene: Scene) -> np.ndarray:
    """The scene's importance map, ``(SIDE, SIDE)``, row ``j`` at ``y_j`` and column
    ``i`` at ``x_i`` (both ``-5 + 0.1 k``), min-max normalised to ``[0, 1]``."""
    ax = _axis()
    gx, gy = np.meshgrid(ax, ax, indexing="xy")
    if scene.objects:
        raw = np.zeros_like(gx)
        for o in scene.objects:
            raw += o.importance * np.exp(-((gx - o.x) ** 2 + (gy - o.y) ** 2)
                                         / (2 * o.radius ** 2))
    else:
        from uupl import sim

        raw = np.asarray(sim.Tabletop().reward(np.column_stack([gx.ravel(), gy.ravel()])),
                         dtype=float).reshape(SIDE, SIDE)
    lo, hi = float(raw.min()), float(raw.max())
    out: np.ndarray = (raw - lo) / (hi - lo) if hi > lo else np.zeros_like(raw)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=64)
def _grown(scene: Scene, cells: int) -> np.ndarray:
    """The importance map with each cell the largest importance within ``cells`` cells."""
    base = importance(scene)
    if cells <= 0:
        return base
    pad = np.pad(base, cells, mode="edge")
    out: np.ndarray = base.copy()
    for dj in range(-cells, cells + 1):
        for di in range(-cells, cells + 1):
            if di * di + dj * dj <= cells * cells:
                np.maximum(out, pad[cells + dj:cells + dj + SIDE, cells + di:cells + di + SIDE],
                           out=out)
    out.setflags(write=False)
    return out


def parameters(values: Mapping[str, float]) -> dict[str, float]:
    """Every behaviour parameter: ``values`` (by feature name) checked against its range,
    the others at their defaults; a bad value raises :class:`ElicitError` naming the
    feature."""
    out = {name: p.default for name, p in PARAMETERS.items()}
    for name, v in values.items():
        p = PARAMETERS.get(name)
        if p is None:
            raise ElicitError(f"trajectory: no behaviour parameter {name!r} (parameters: "
                              f"{', '.join(PARAMETERS)})")
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
            raise ElicitError(f"trajectory: feature {name!r} must be a number, got {v!r}")
        f = float(v)
        if not (math.isfinite(f) and p.lo <= f <= p.hi):
            unit = f" {p.unit}" if p.unit else ""
            raise ElicitError(f"trajectory: feature {name!r} must be in [{p.lo:g}, {p.hi:g}]"
                              f"{unit}, got {v!r}")
        out[name] = f
    return out


@dataclass(frozen=True)
class Planned:
    """An option's planned delivery."""

    #: Waypoints (table units), start to goal.
    points: np.ndarray
    #: Speed at each waypoint (m/s).
    speed: np.ndarray
    #: Distance along the path at each waypoint (m).
    distance: np.ndarray
    #: Time at each waypoint (s).
    time: np.ndarray
    #: The largest (ungrown) importance the path crosses, in ``[0, 1]``.
    importance_max: float
    #: The parameters it was planned with.
    params: tuple[tuple[str, float], ...]

    @property
    def length(self) -> float:
        """The path's length (m)."""
        return float(self.distance[-1])

    @property
    def seconds(self) -> float:
        """The delivery's duration (s)."""
        return float(self.time[-1])


def plan(values: Mapping[str, float], scene: Scene | None = None) -> Planned:
    """Plans the option with parameters ``values`` (by feature name; see
    :data:`PARAMETERS`) on ``scene`` (default: the tabletop's) with the simulation crate's
    A*, and its speed along the path."""
    p = parameters(values)
    return _plan(tuple(sorted(p.items())), scene or Scene())


@functools.lru_cache(maxsize=1024)
def _plan(params: tuple[tuple[str, float], ...], scene: Scene) -> Planned:
    from uupl import robot

    p = dict(params)
    cells = int(round(p["clearance"] / (METRES_PER_UNIT * 2 * HALF / (SIDE - 1))))
    cost = _grown(scene, cells)
    h = HALF + HALF / (SIDE - 1)  # cell centres at -5 + 0.1 k
    points, _ = robot.astar(np.asarray(cost), [[-h, h], [-h, h]], start=list(scene.start),
                            goal=list(scene.goal), length_weight=1.0,
                            importance_weight=p["avoidance"])
    points = np.asarray(points, dtype=float)
    step = 2 * HALF / (SIDE - 1)
    ix = np.clip(np.rint((points[:, 0] + HALF) / step), 0, SIDE - 1).astype(int)
    iy = np.clip(np.rint((points[:, 1] + HALF) / step), 0, SIDE - 1).astype(int)
    here = importance(scene)[iy, ix]
    ds = np.linalg.norm(np.diff(points, axis=0), axis=1) * METRES_PER_UNIT
    dist = np.concatenate([[0.0], np.cumsum(ds)])
    total = float(dist[-1])
    cruise = p["speed"] * (1.0 - p["caution"] * here)
    ramp = np.sqrt(2 * ACCELERATION * np.minimum(dist, total - dist))
    speed = np.minimum(cruise, ramp)
    mean = np.maximum((speed[1:] + speed[:-1]) / 2, 1e-3)
    t = np.concatenate([[0.0], np.cumsum(ds / mean)])
    for a in (points, speed, dist, t):
        a.setflags(write=False)
    return Planned(points=points, speed=speed, distance=dist, time=t,
                   importance_max=float(here.max()), params=params)


# ---------------------------------------------------------------------------- drawing
#: The drawing's size (px): the table's square and the speed plot below it.
WIDTH = 320
TABLE = 300
PLOT_H = 70


def _png(alpha: np.ndarray, rgb: tuple[int, int, int]) -> str:
    """A data URI of an RGBA PNG of one colour with the given alpha (rows top first)."""
    h, w = alpha.shape
    a = np.clip(np.rint(alpha * 255), 0, 255).astype(np.uint8)
    px = np.empty((h, w, 4), dtype=np.uint8)
    px[..., 0], px[..., 1], px[..., 2] = rgb
    px[..., 3] = a
    raw = b"".join(b"\x00" + px[j].tobytes() for j in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")


@functools.lru_cache(maxsize=16)
def _overlay(scene: Scene) -> str:
    """What is on the table, as a picture: darker where it matters more."""
    i = np.asarray(importance(scene))[::-1]
    return _png(0.9 * np.clip((i - 0.05) / 0.95, 0.0, 1.0) ** 1.3, (92, 52, 22))


def _corners(points: np.ndarray) -> np.ndarray:
    """The path's start, its turns and its goal (the same line, fewer points)."""
    if len(points) < 3:
        return points
    step = np.diff(points, axis=0)
    turn = np.abs(step[1:, 0] * step[:-1, 1] - step[1:, 1] * step[:-1, 0]) > 1e-9
    keep = np.concatenate([[True], turn, [True]])
    out: np.ndarray = points[keep]
    return out


def _fmt(v: float) -> str:
    return f"{v:.1f}".rstrip("0").rstrip(".") if abs(v - round(v)) > 1e-9 else str(int(round(v)))


def render(values: Mapping[str, float], scene: Scene | None = None, numbers: bool = True,
           speed_max: float | None = None) -> str:
    """The option with parameters ``values`` (see :func:`plan`) as a self-contained SVG:
    the table and what is on it, the planned path, the cup moving along it at the planned
    speeds (once, in real time), and the speed along the path on an axis up to
    ``speed_max`` (m/s; default the speed's range). ``numbers``: write the path's length,
    its duration and the speed axis's top (leave them out when a feature is hidden)."""
    p = parameters(values)
    top = PARAMETERS["speed"].hi if speed_max is None else float(speed_max)
    if not (math.isfinite(top) and top > 0):
        raise ElicitError(f"trajectory: speed_max must be a positive number, got {speed_max!r}")
    return _render(tuple(sorted(p.items())), scene or Scene(), bool(numbers), top)


@functools.lru_cache(maxsize=1024)
def _render(params: tuple[tuple[str, float], ...], scene: Scene, numbers: bool,
            top: float) -> str:
    pl = _plan(params, scene)
    m = (WIDTH - TABLE) / 2

    def sx(x: float) -> float:
        return m + (x + HALF) / (2 * HALF) * TABLE

    def sy(y: float) -> float:
        return m + (HALF - y) / (2 * HALF) * TABLE

    d = "M" + " L".join(f"{sx(x):.1f} {sy(y):.1f}" for x, y in _corners(pl.points))
    # the cup's motion: at most ~60 key points, time and distance as fractions
    n = len(pl.points)
    keep = sorted(set(np.linspace(0, n - 1, min(n, 60)).round().astype(int).tolist()))
    total_t, total_d = max(pl.seconds, 1e-9), max(pl.length, 1e-9)
    times: list[float] = []
    dists: list[float] = []
    for k in keep:
        t, s = pl.time[k] / total_t, pl.distance[k] / total_d
        if times and (t <= times[-1] + 1e-4 or s < dists[-1]):
            continue
        times.append(t)
        dists.append(s)
    times[0], dists[0] = 0.0, 0.0
    if times[-1] < 1.0:
        if len(times) > 1 and times[-1] > 1.0 - 1e-4:
            times[-1] = 1.0
        else:
            times.append(1.0)
            dists.append(1.0)
    dists[-1] = 1.0
    key_t = ";".join(f"{t:.4f}" for t in times)
    key_p = ";".join(f"{s:.4f}" for s in dists)
    dur = f"{pl.seconds:.2f}s"
    motion = (f'calcMode="linear" keyTimes="{key_t}" keyPoints="{key_p}" dur="{dur}" '
              f'begin="0s" fill="freeze"')
    # the speed along the path
    py0 = m + TABLE + 28
    px0, px1 = m + 34, m + TABLE
    ph = PLOT_H - 20

    def qx(s: float) -> float:
        return px0 + s / total_d * (px1 - px0)

    def qy(v: float) -> float:
        return py0 + ph - min(v, top) / top * ph

    prof = " ".join(f"{qx(s):.1f},{qy(v):.1f}" for s, v in zip(pl.distance, pl.speed,
                                                                  strict=True))
    height = py0 + PLOT_H + 4
    labels = []
    for o in scene.objects:
        if o.name:
            labels.append(f'<text x="{sx(o.x):.1f}" y="{sy(o.y) + 4:.1f}" '
                          f'text-anchor="middle" font-size="12" fill="#fff">'
                          f"{html.escape(o.name)}</text>")
    caption = ""
    axis_top = ""
    if numbers:
        caption = (f'<text x="{px1:.1f}" y="{py0 - 8:.1f}" text-anchor="end" font-size="12" '
                   f'fill="#333">{pl.length:.2f} m, {pl.seconds:.1f} s</text>')
        axis_top = (f'<text x="{px0 - 4:.1f}" y="{py0 + 4:.1f}" text-anchor="end" '
                    f'font-size="10" fill="#555">{_fmt(top * 100)} cm/s</text>')
    sx0, sy0 = sx(scene.start[0]), sy(scene.start[1])
    gx0, gy0 = sx(scene.goal[0]), sy(scene.goal[1])
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="trajectory" width="{WIDTH}" '
        f'height="{height:.0f}" viewBox="0 0 {WIDTH} {height:.0f}" role="img" '
        f'font-family="system-ui, sans-serif" '
        f'aria-label="the robot carrying the cup across the table, and its speed">',
        f'<rect x="{m - 6:.1f}" y="{m - 6:.1f}" width="{TABLE + 12}" height="{TABLE + 12}" '
        f'rx="6" fill="#7a5230"/>',
        f'<rect x="{m:.1f}" y="{m:.1f}" width="{TABLE}" height="{TABLE}" fill="#d9b382"/>',
        f'<image x="{m:.1f}" y="{m:.1f}" width="{TABLE}" height="{TABLE}" '
        f'preserveAspectRatio="none" href="{_overlay(scene)}"/>',
        *labels,
        f'<path class="path" d="{d}" fill="none" stroke="#f7f7f7" stroke-width="6" '
        f'stroke-linejoin="round" stroke-linecap="round" opacity="0.7"/>',
        f'<path d="{d}" fill="none" stroke="#1b6e3a" stroke-width="2.5" '
        f'stroke-linejoin="round" stroke-linecap="round" stroke-dasharray="7 4"/>',
        f'<circle cx="{sx0:.1f}" cy="{sy0:.1f}" r="5" fill="#1b6e3a"/>',
        f'<rect x="{gx0 - 6:.1f}" y="{gy0 - 6:.1f}" width="12" height="12" fill="none" '
        f'stroke="#1b6e3a" stroke-width="2.5"/>',
        f'<g class="cup"><circle r="8" fill="#fff" stroke="#333" stroke-width="2"/>'
        f'<circle r="4" fill="#6b3e1e"/><animateMotion {motion} path="{d}"/></g>',
        f'<text x="{px0:.1f}" y="{py0 - 8:.1f}" font-size="12" fill="#333">speed along the '
        "path</text>",
        caption,
        f'<line x1="{px0:.1f}" y1="{py0 + ph:.1f}" x2="{px1:.1f}" y2="{py0 + ph:.1f}" '
        f'stroke="#999"/>',
        f'<line x1="{px0:.1f}" y1="{py0:.1f}" x2="{px0:.1f}" y2="{py0 + ph:.1f}" '
        f'stroke="#999"/>',
        axis_top,
        f'<polyline points="{prof}" fill="none" stroke="#1b6e3a" stroke-width="2"/>',
        f'<line class="now" x1="0" y1="{py0:.1f}" x2="0" y2="{py0 + ph:.1f}" stroke="#333" '
        f'stroke-width="1.5"><animateMotion {motion} path="M{px0:.1f} 0 H{px1:.1f}"/></line>',
        f'<text x="{(px0 + px1) / 2:.1f}" y="{py0 + ph + 14:.1f}" text-anchor="middle" '
        'font-size="10" fill="#555">start to goal</text>',
        "</svg>",
    ]
    return "".join(x for x in parts if x)


def describe(values: Mapping[str, float], scene: Scene | None = None) -> str:
    """One line for a terminal: the planned path's length and duration."""
    pl = plan(values, scene)
    return (f"path {pl.length:.2f} m, {pl.seconds:.1f} s, passes importance "
            f"{pl.importance_max:.2f}")


__all__ = ["ACCELERATION", "GOAL", "METRES_PER_UNIT", "PARAMETERS", "START", "Parameter",
           "Planned", "Scene", "SceneObject", "describe", "importance", "parameters", "plan",
           "render"]
