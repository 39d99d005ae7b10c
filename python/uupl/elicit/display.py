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
    kind = "video"                # "image", "video", "audio" or "html"
    src = "clips/speed{speed:.1f}-gaze{gaze:.0f}.mp4"
    must_watch = true             # both options played to the end before answering
    features = false              # hide the feature table (default: shown)

``src`` is a template (Python's ``str.format``) filled with each feature's raw value by
name, ``{item}`` (an item's name) and ``{index}`` (its row): a file under the study
file's folder. Paths are resolved (symlinks too) and must stay inside that folder; for
item tasks every item's file must exist when the study is loaded, and for box tasks the
template must fill and its folder exist (a file missing for one point is a 404 naming
the option and the path, and the server's log says so). ``kind = "html"`` takes ``html``
instead of ``src``: a snippet filled the same way, with every value HTML-escaped.
"""

from __future__ import annotations

import html
import string
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uupl.elicit.errors import ElicitError, NotFoundError

#: The stimulus kinds and the file types each may use.
STIMULUS_TYPES: dict[str, dict[str, str]] = {
    "image": {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg",
              ".gif": "image/gif", ".webp": "image/webp", ".svg": "image/svg+xml"},
    "video": {".mp4": "video/mp4", ".webm": "video/webm", ".ogv": "video/ogg"},
    "audio": {".mp3": "audio/mpeg", ".wav": "audio/wav", ".ogg": "audio/ogg",
              ".oga": "audio/ogg", ".m4a": "audio/mp4"},
    "html": {},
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
    """An option's stimulus: a file from a template, or an HTML snippet."""

    kind: str
    src: str = ""
    html: str = ""
    must_watch: bool = False
    features: bool = True

    def __post_init__(self) -> None:
        if self.kind not in STIMULUS_TYPES:
            raise ElicitError(f"stimulus.kind must be one of {', '.join(STIMULUS_TYPES)}, "
                              f"got {self.kind!r}")
        if self.kind == "html":
            if not self.html or self.src:
                raise ElicitError("stimulus: kind 'html' takes html (a snippet), not src")
        elif not self.src or self.html:
            raise ElicitError(f"stimulus: kind {self.kind!r} takes src (a file template), "
                              "not html")
        if self.must_watch and self.kind not in ("video", "audio"):
            raise ElicitError("stimulus.must_watch needs a video or audio stimulus")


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
        fields: dict[str, Any] = dict(zip(task.feature_names, x, strict=True))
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
        s = self.stimulus
        if s is not None:
            out["stimulus"] = {"kind": s.kind, "must_watch": s.must_watch,
                               "features": s.features}
            if s.kind == "html":
                out["stimulus"]["html"] = self.fill(s.html, task, x, item, escape=True)
        return out

    def fill(self, template: str, task: Any, x: list[float], item: int | None,
             escape: bool = False) -> str:
        """``template`` filled with an option's values (HTML-escaped with ``escape``)."""
        fields = self.values(task, x, item)
        if escape:
            fields = {k: _Escaped(v) for k, v in fields.items()}
        try:
            return template.format(**fields)
        except (KeyError, IndexError, ValueError) as e:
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
        centre = [(a + b) / 2 for a, b in zip(task.lo, task.hi, strict=True)]
        if s.kind == "html":
            self.fill(s.html, task, centre, None, escape=True)
            return
        rel = self.fill(s.src, task, centre, None)
        folder = (self.folder / rel).parent
        confined(self.folder, str(Path(rel).parent / "_"), s.kind, must_exist=False)
        if not folder.is_dir():
            raise ElicitError(f"stimulus: the folder of {rel!r} ({folder}) does not exist")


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
