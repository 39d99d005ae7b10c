"""What a participant sees of an option: each feature's unit, digits and value labels
(or nothing, for a hidden feature), and a stimulus made from the option's values.

A study file declares them beside ``[task]``::

    [[features]]                  # one table per feature to change, by name
    name = "speed"
    unit = "m/s"
    digits = 2                    # decimals shown (default: as the task shows them)
    [[features]]
    name = "gaze"
    labels = ["off", "on"]        # value k (rounded) is shown as labels[k]
    [[features]]
    name = "internal"
    hidden = true                 # never shown to participants

    [stimulus]
    kind = "video"                # "image", "video", "audio", "html" or "trajectory"
    src = "clips/speed{speed:.1f}-gaze{gaze:.0f}.mp4"
    must_watch = true             # both options played to the end before answering
    features = false              # hide the feature table (default: shown)

``src`` is a template (Python's ``str.format``) filled with each feature's raw value by
name, ``{item}`` (an item's name) and ``{index}`` (its row): a file under the study
file's folder. In a typed study a feature's value is the user's: an ordinal or
categorical feature gives its choice's name (``clips/{voice}.mp4``), a binary one 0 or
1, an integer one a whole number; when no feature is continuous (and the space has at
most 4,096 points) every point's file is checked when the study is loaded. Paths are
resolved (symlinks too) and must stay inside that folder; for item tasks every item's
file must exist when the study is loaded, and for box tasks the template must fill and
its folder exist (a file missing for one point is a 404 naming the option and the path,
and the server's log says so). ``kind = "html"`` takes ``html`` instead of ``src``: a
snippet filled the same way, with every value HTML-escaped.

``kind = "trajectory"`` takes neither: each option is a behaviour of the tabletop delivery
robot, its features named after the behaviour parameters they set (``avoidance``,
``clearance``, ``speed``, ``caution``: :data:`uupl.elicit.delivery.PARAMETERS`), planned
with the simulation crate's A* and drawn as an inline animated SVG
(:mod:`uupl.elicit.delivery`); ``objects``, ``start`` and ``goal`` give the table's own
scene. Its numbers (length, duration, speed axis) are left out when a parameter feature is
hidden, and ``must_watch`` waits for both animations to end.
"""

from __future__ import annotations

import html
import string
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uupl.elicit import delivery
from uupl.elicit.errors import ElicitError, NotFoundError

#: The stimulus kinds and the file types each may use.
STIMULUS_TYPES: dict[str, dict[str, str]] = {
    "image": {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg",
              ".gif": "image/gif", ".webp": "image/webp", ".svg": "image/svg+xml"},
    "video": {".mp4": "video/mp4", ".webm": "video/webm", ".ogv": "video/ogg"},
    "audio": {".mp3": "audio/mpeg", ".wav": "audio/wav", ".ogg": "audio/ogg",
              ".oga": "audio/ogg", ".m4a": "audio/mp4"},
    "html": {},
    "trajectory": {".svg": "image/svg+xml"},
}


@dataclass(frozen=True)
class FeatureDisplay:
    """How one feature is shown."""

    name: str
    unit: str = ""
    digits: int | None = None
    labels: tuple[str, ...] = ()
    hidden: bool = False

    def text(self, value: float) -> str:
        """The value as the participant reads it."""
        if self.labels:
            k = int(round(value))
            if 0 <= k < len(self.labels):
                return self.labels[k]
        if self.digits is not None:
            v = f"{value:.{self.digits}f}"
        else:
            v = f"{value:.4g}" if abs(value) >= 1e4 or (value != 0 and abs(value) < 1e-2) \
                else f"{value:.2f}"
        return f"{v} {self.unit}" if self.unit else v


@dataclass(frozen=True)
class Stimulus:
    """An option's stimulus: a file from a template, an HTML snippet, or the delivery
    robot's planned trajectory (with ``scene``: the table, default the tabletop's)."""

    kind: str
    src: str = ""
    html: str = ""
    must_watch: bool = False
    features: bool = True
    scene: delivery.Scene | None = None

    def __post_init__(self) -> None:
        if self.kind not in STIMULUS_TYPES:
            raise ElicitError(f"stimulus.kind must be one of {', '.join(STIMULUS_TYPES)}, "
                              f"got {self.kind!r}")
        if self.kind == "trajectory":
            if self.src or self.html:
                raise ElicitError("stimulus: kind 'trajectory' takes neither src nor html "
                                  "(each option's path is planned and drawn by the server)")
        elif self.scene is not None:
            raise ElicitError("stimulus: objects, start and goal need kind 'trajectory'")
        elif self.kind == "html":
            if not self.html or self.src:
                raise ElicitError("stimulus: kind 'html' takes html (a snippet), not src")
        elif not self.src or self.html:
            raise ElicitError(f"stimulus: kind {self.kind!r} takes src (a file template), "
                              "not html")
        if self.must_watch and self.kind not in ("video", "audio", "trajectory"):
            raise ElicitError("stimulus.must_watch needs a video, audio or trajectory "
                              "stimulus")


@dataclass(frozen=True)
class Display:
    """A study's display rules and the folder its stimuli come from."""

    features: tuple[FeatureDisplay, ...] = ()
    stimulus: Stimulus | None = None
    folder: Path = field(default_factory=Path.cwd)

    def feature(self, name: str, unit: str = "") -> FeatureDisplay:
        """The display of feature ``name`` (the task's own unit by default)."""
        for f in self.features:
            if f.name == name:
                return f if f.unit or not unit else FeatureDisplay(
                    f.name, unit, f.digits, f.labels, f.hidden)
        return FeatureDisplay(name, unit)

    def values(self, task: Any, x: list[float], item: int | None) -> dict[str, Any]:
        """The template fields of an option: each feature by name, ``item``, ``index``."""
        named = getattr(task, "template_values", None)  # a typed task's user values
        fields: dict[str, Any] = (dict(named(x)) if named is not None
                                  else dict(zip(task.feature_names, x, strict=True)))
        fields["index"] = -1 if item is None else item
        fields["item"] = "" if item is None else task.items[item].name
        return fields

    def shown(self, task: Any, x: list[float], item: int | None) -> list[dict[str, str]]:
        """The feature rows the page shows (hidden features left out)."""
        out = []
        for name, unit, v in zip(task.feature_names, task.units, x, strict=True):
            f = self.feature(name, unit)
            if not f.hidden:
                out.append({"name": name, "value": f.text(float(v))})
        return out

    def option(self, task: Any, base: dict[str, Any], item: int | None) -> dict[str, Any]:
        """``base`` (:meth:`ElicitTask.option`) with what the participant sees: the
        label without hidden features, the feature rows, and the stimulus."""
        x = base["x"]
        rows = self.shown(task, x, item)
        text = ", ".join(f"{r['name']} {r['value']}" for r in rows)
        if item is not None:
            text = f"{task.items[item].name}: {text}" if text else task.items[item].name
        out = {**base, "label": text, "shown": rows}
        hidden = [k for k, n in enumerate(task.feature_names)
                  if self.feature(n).hidden]
        if hidden:  # the raw values of hidden features stay on the server
            out["x"] = [None if k in hidden else v for k, v in enumerate(x)]
            if isinstance(out.get("values"), dict):  # a typed task's values, by name
                names = {task.feature_names[k] for k in hidden}
                out["values"] = {n: v for n, v in out["values"].items() if n not in names}
        s = self.stimulus
        if s is not None:
            out["stimulus"] = {"kind": s.kind, "must_watch": s.must_watch,
                               "features": s.features}
            if s.kind == "html":
                out["stimulus"]["html"] = self.fill(s.html, task, x, item, escape=True)
            elif s.kind == "trajectory":
                out["stimulus"]["svg"] = self.trajectory(task, x)
        return out

    def behaviour(self, task: Any, x: list[float]) -> dict[str, float]:
        """The delivery robot's behaviour parameters of an option (its features named
        after them; :data:`uupl.elicit.delivery.PARAMETERS`)."""
        return {n: float(v) for n, v in zip(task.feature_names, x, strict=True)
                if n in delivery.PARAMETERS}

    def trajectory(self, task: Any, x: list[float]) -> str:
        """The option's trajectory as an inline SVG (:func:`uupl.elicit.delivery.render`):
        numbers only when no parameter feature is hidden, the speed axis up to the
        task's largest speed."""
        names = [n for n in task.feature_names if n in delivery.PARAMETERS]
        numbers = not any(self.feature(n).hidden for n in names)
        return delivery.render(self.behaviour(task, x), self._scene(),
                               numbers=numbers, speed_max=_speed_top(task))

    def _scene(self) -> delivery.Scene | None:
        return None if self.stimulus is None else self.stimulus.scene

    def fill(self, template: str, task: Any, x: list[float], item: int | None,
             escape: bool = False) -> str:
        """``template`` filled with an option's values (HTML-escaped with ``escape``)."""
        fields = self.values(task, x, item)
        if escape:
            fields = {k: _Escaped(v) for k, v in fields.items()}
        try:
            return template.format(**fields)
        except (KeyError, IndexError, ValueError, AttributeError, TypeError) as e:
            # AttributeError, TypeError: "{x.foo}", "{x[0]}" (a field is a plain name)
            known = ", ".join(self.values(task, x, item))
            raise ElicitError(f"stimulus template {template[:60]!r}: {e} (fields: "
                              f"{known})") from None

    def path(self, task: Any, x: list[float], item: int | None) -> tuple[Path, str]:
        """The stimulus file of an option and its content type, confined to the study's
        folder (:class:`NotFoundError` for a missing file, :class:`ElicitError` for a
        path outside the folder or of the wrong type)."""
        s = self.stimulus
        if s is None or s.kind == "html":
            raise NotFoundError("this study's options have no stimulus file")
        if s.kind == "trajectory":
            return _svg_file(self.trajectory(task, x)), STIMULUS_TYPES["trajectory"][".svg"]
        rel = self.fill(s.src, task, x, item)
        return confined(self.folder, rel, s.kind)

    def check(self, task: Any) -> None:
        """Checks the rules against the task when the study is loaded: every feature
        named exists, and every item's stimulus file (or, for a box, the template with
        the box's centre and its folder) exists inside the study folder."""
        names = set(task.feature_names)
        for f in self.features:
            if f.name not in names:
                raise ElicitError(f"features: no feature {f.name!r} in the task (features: "
                                  f"{', '.join(task.feature_names)})")
        s = self.stimulus
        if s is None:
            return
        if s.kind == "trajectory":
            _check_behaviours(task)
            return
        taken = sorted(set(task.feature_names) & {"index", "item"})
        if taken:  # its template field would be the option's index or item, not its value
            raise ElicitError(f"stimulus: a feature named {taken[0]!r} is hidden by the "
                              f"template field {{{taken[0]}}} (the option's "
                              f"{'item number' if taken[0] == 'index' else 'item name'}); "
                              "rename the feature")
        if task.items:
            for k, it in enumerate(task.items):
                try:
                    if s.kind == "html":
                        self.fill(s.html, task, list(it.features), k, escape=True)
                    else:
                        self.path(task, list(it.features), k)
                except NotFoundError as e:
                    raise ElicitError(f"stimulus of item {it.name!r}: {e}") from None
            return
        every = getattr(task, "template_points", lambda: None)()
        if every is not None:  # a typed space of few discrete points: check each file
            for z in every:
                try:
                    if s.kind == "html":
                        self.fill(s.html, task, z, None, escape=True)
                    else:
                        self.path(task, z, None)
                except NotFoundError as e:
                    raise ElicitError(f"stimulus of the option {task.describe(z)!r}: "
                                      f"{e}") from None
            return
        centre = [(a + b) / 2 for a, b in zip(task.lo, task.hi, strict=True)]
        if hasattr(task, "template_points"):  # a typed space: a valid point near the centre
            centre = [c if f["kind"] == "continuous" else float(round(c))
                      for c, f in zip(centre, task.features, strict=True)]
        if s.kind == "html":
            self.fill(s.html, task, centre, None, escape=True)
            return
        rel = self.fill(s.src, task, centre, None)
        folder = (self.folder / rel).parent
        confined(self.folder, str(Path(rel).parent / "_"), s.kind, must_exist=False)
        types = STIMULUS_TYPES[s.kind]
        if Path(rel).suffix.lower() not in types:  # else every request for a file fails
            raise ElicitError(f"stimulus {rel[:80]!r}: a {s.kind} must be one of "
                              f"{', '.join(types)}")
        if not folder.is_dir():
            raise ElicitError(f"stimulus: the folder of {rel!r} ({folder}) does not exist")


def _speed_top(task: Any) -> float | None:
    """The largest speed the task's options can have (``None``: speed is no feature)."""
    if "speed" not in task.feature_names:
        return None
    k = list(task.feature_names).index("speed")
    if task.items:
        return max(float(it.features[k]) for it in task.items)
    return float(task.hi[k])


def _check_behaviours(task: Any) -> None:
    """A trajectory stimulus's task: some feature is a behaviour parameter, and every
    option's value of each is in the parameter's range (the error names the feature)."""
    names = [n for n in task.feature_names if n in delivery.PARAMETERS]
    if not names:
        raise ElicitError("stimulus: kind 'trajectory' needs features named after the "
                          f"delivery robot's behaviour parameters ({', '.join(delivery.PARAMETERS)}"
                          f"); this task's features are {', '.join(task.feature_names)}")
    ks = [list(task.feature_names).index(n) for n in names]
    if task.items:
        for it in task.items:
            try:
                delivery.parameters({n: float(it.features[k]) for n, k in zip(names, ks,
                                                                              strict=True)})
            except ElicitError as e:
                raise ElicitError(f"stimulus of item {it.name!r}: {e}") from None
        return
    for n, k in zip(names, ks, strict=True):
        p = delivery.PARAMETERS[n]
        if task.lo[k] < p.lo or task.hi[k] > p.hi:
            unit = f" {p.unit}" if p.unit else ""
            raise ElicitError(f"stimulus: trajectory feature {n!r} ranges over "
                              f"[{task.lo[k]:g}, {task.hi[k]:g}], outside the parameter's "
                              f"[{p.lo:g}, {p.hi:g}]{unit}")


_SVG_DIR: list[Path] = []


def _svg_file(svg: str) -> Path:
    """``svg`` written once to a temporary folder of this process, named by its hash (for
    the terminal and the stimulus route; the page gets the SVG inline)."""
    import hashlib
    import tempfile

    if not _SVG_DIR:
        _SVG_DIR.append(Path(tempfile.mkdtemp(prefix="uupl-trajectories-")))
    path = _SVG_DIR[0] / f"{hashlib.sha256(svg.encode()).hexdigest()[:16]}.svg"
    if not path.is_file():
        path.write_text(svg, encoding="utf-8")
    return path


class _Escaped:
    """A template value whose text is HTML-escaped, whatever its format spec."""

    def __init__(self, v: Any) -> None:
        self.v = v

    def __format__(self, spec: str) -> str:
        return html.escape(format(self.v, spec))


def confined(folder: Path, rel: str, kind: str, must_exist: bool = True) -> tuple[Path, str]:
    """``folder / rel`` resolved (symlinks followed), which must stay inside ``folder``
    and (with ``must_exist``) be a file of a type ``kind`` allows."""
    if not rel or Path(rel).is_absolute() or "\x00" in rel:
        raise ElicitError(f"stimulus path {rel[:80]!r} must be relative to the study folder")
    root = folder.resolve()
    path = (root / rel).resolve()
    if root != path and root not in path.parents:
        raise ElicitError(f"stimulus path {rel[:80]!r} leaves the study folder")
    if not must_exist:
        return path, ""
    types = STIMULUS_TYPES[kind]
    ctype = types.get(path.suffix.lower())
    if ctype is None:
        raise ElicitError(f"stimulus {rel[:80]!r}: a {kind} must be one of "
                          f"{', '.join(types)}")
    if not path.is_file():
        raise NotFoundError(f"stimulus file {rel[:80]!r} is missing")
    return path, ctype


def template_fields(template: str) -> list[str]:
    """The field names a template uses."""
    return [f for _, f, _, _ in string.Formatter().parse(template) if f]


__all__ = ["STIMULUS_TYPES", "Display", "FeatureDisplay", "Stimulus", "confined",
           "template_fields"]
