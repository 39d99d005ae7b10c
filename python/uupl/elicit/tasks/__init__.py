"""What a person is asked about: the built-in tasks, a box of features, or a CSV of items.

* ``thermal`` — the paper's Simulation 1 domain, a room temperature in ``[10, 26]`` C;
* ``tabletop`` — Simulation 2's table, points in ``[-5, 5]^2`` drawn on a table picture;
* a box of feature bounds (``--bounds 0:1,10:50``);
* a CSV of candidate items: one row per item, a header, numeric feature columns, and
  optionally a ``name`` column and an ``image`` column (a path relative to the CSV's
  folder; the image is shown beside the item);
* typed features (continuous, integer, binary, ordinal, categorical) declared in a study
  file's ``[[features]]`` tables.

The first three are a :class:`BoxTask` (:mod:`~uupl.elicit.tasks.box`), the fourth an
:class:`ItemTask` (:mod:`~uupl.elicit.tasks.items`), the last a :class:`SpaceTask`
(:mod:`~uupl.elicit.tasks.space`, a model with a :class:`uupl.Space`); all implement
:class:`ElicitTask`
(:mod:`~uupl.elicit.tasks.base`), the one interface the session, the web app, the terminal
and the output files use. :func:`from_spec` reads a stored task back as its own type.

Every task's model works in the features' own units and fits its kernel:
``uupl.PreferenceModel(bounds=..., levels=..., likelihood=...)`` (ARD RBF, lengthscales
fitted after every answer, the task's box as the prior's unit cube; for items, the items'
bounding box) with the paper's probit likelihood and the session's designed or calibrated
levels (a calibration calibrates probit scales), not the library's graded default; a
session with ``likelihood = "graded"`` gets the graded likelihood's unit levels and the
participant's calibrated (or the default) cuts instead (``new_model(graded=...)``). The built-in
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
>>> type(from_spec(box.spec())).__name__
'BoxTask'
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from uupl.elicit.errors import ElicitError
from uupl.elicit.tasks.base import (
    IMAGE_TYPES,
    MAX_FITTED_WIDTH,
    NUMBER_RE,
    USER_GAMMA,
    USER_GMM_WIDTH,
    USER_SCALE,
    ElicitTask,
    Item,
    Proposal,
)
from uupl.elicit.tasks.box import BoxTask, builtin, from_bounds
from uupl.elicit.tasks.items import IMAGE_COLUMNS, MAX_PAIRS, NAME_COLUMNS, ItemTask, load_items
from uupl.elicit.tasks.space import FEATURE_TYPES, SpaceTask, space_task

#: Every task type, by the ``kind`` its specs carry.
TASK_TYPES: Mapping[str, type[ElicitTask]] = {
    kind: cls for cls in (BoxTask, ItemTask, SpaceTask) for kind in cls.KINDS
}


def from_spec(spec: dict[str, Any]) -> ElicitTask:
    """The task a session stored with :meth:`ElicitTask.spec` (any version's), as the type
    its ``kind`` names; an unknown ``kind`` raises :class:`ElicitError`."""
    kind = spec.get("kind") if isinstance(spec, dict) else None
    cls = TASK_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ElicitError(f"a stored task has kind {kind!r}; known kinds are "
                          f"{', '.join(repr(k) for k in TASK_TYPES)}")
    return cls.from_spec(spec)


__all__ = [
    "FEATURE_TYPES",
    "IMAGE_COLUMNS",
    "IMAGE_TYPES",
    "MAX_FITTED_WIDTH",
    "MAX_PAIRS",
    "NAME_COLUMNS",
    "NUMBER_RE",
    "TASK_TYPES",
    "USER_GAMMA",
    "USER_GMM_WIDTH",
    "USER_SCALE",
    "BoxTask",
    "ElicitTask",
    "Item",
    "ItemTask",
    "Proposal",
    "SpaceTask",
    "builtin",
    "from_bounds",
    "from_spec",
    "load_items",
    "space_task",
]
