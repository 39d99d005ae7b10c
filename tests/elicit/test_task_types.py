"""Task types: box and item tasks behind one interface (:class:`tasks.ElicitTask`).

A contract every task passes (one fixture per kind of task), the stored specs of earlier
versions read back byte for byte, and a spec of an unknown kind refused by name.
"""

from __future__ import annotations

import inspect
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from uupl.elicit import SessionConfig, SessionManager, SqliteStore, tasks
from uupl.elicit.errors import ElicitError, NotFoundError

ITEMS_CSV = "name,speed,price\n" + "".join(
    f"car {k},{k * 10},{(k * 37) % 100}\n" for k in range(12))

#: Every way to build a task, with the type it must be.
MAKERS: dict[str, tuple[type[tasks.ElicitTask], Callable[[Path], tasks.ElicitTask]]] = {
    "thermal": (tasks.BoxTask, lambda _: tasks.builtin("thermal")),
    "tabletop": (tasks.BoxTask, lambda _: tasks.builtin("tabletop")),
    "box": (tasks.BoxTask, lambda _: tasks.from_bounds("0:1,-10:30", names="a,b")),
    "box-3d-fixed": (tasks.BoxTask, lambda _: tasks.from_bounds("0:1,-10:30,5:6", gamma=0.3)),
    "items": (tasks.ItemTask, lambda d: tasks.load_items(d / "items.csv")),
    "items-fixed": (tasks.ItemTask, lambda d: tasks.load_items(d / "items.csv", gamma=0.3)),
}


@pytest.fixture(params=sorted(MAKERS))
def made(request: pytest.FixtureRequest,
         tmp_path: Path) -> tuple[type[tasks.ElicitTask], tasks.ElicitTask]:
    (tmp_path / "items.csv").write_text(ITEMS_CSV)
    cls, make = MAKERS[request.param]
    return cls, make(tmp_path)


def test_every_task_is_its_own_type_and_implements_the_whole_interface(
        made: tuple[type[tasks.ElicitTask], tasks.ElicitTask]) -> None:
    cls, task = made
    assert type(task) is cls and isinstance(task, tasks.ElicitTask)
    assert not inspect.isabstract(cls)
    abstract = tasks.ElicitTask.__abstractmethods__
    assert {"spec", "from_spec", "propose", "probes", "grid", "best", "ranking",
            "learned_view", "dominated_pair", "with_background", "scaled"} <= abstract
    assert task.kind in cls.KINDS and tasks.TASK_TYPES[task.kind] is cls


def test_every_task_runs_a_query_and_shows_what_was_learned(
        made: tuple[type[tasks.ElicitTask], tasks.ElicitTask]) -> None:
    _, task = made
    model = task.new_model(task.designed_levels())
    for q in range(1, 4):
        p = task.propose(model, q, seed=5)
        b = task.model_bounds
        assert np.all((b[:, 0] <= p.za) & (p.za <= b[:, 1]))
        assert (p.item_a is None) == (p.item_b is None) == (not task.items)
        assert set(task.option(p.za, p.item_a)) >= {"x", "label"}
        model.add(p.za, p.zb, 2)
    best = task.best(model)
    assert set(best) >= {"features", "mean", "std", "label"}
    assert list(best["features"]) == list(task.feature_names)
    assert task.probes(1).shape[1] == task.dim
    view = task.learned_view(model, answers=3)
    assert view["answers"] == 3
    json.dumps(view, allow_nan=False)  # the page's JSON: finite numbers only
    ranking = task.ranking(model)
    if isinstance(task, tasks.ItemTask):
        assert view["kind"] == "items" and task.grid() is None
        assert ranking is not None and [r["item"] for r in ranking][:15] == view["items"]
        assert best["name"] == ranking[0]["name"]
    else:
        assert ranking is None
        assert view["kind"] == {1: "curve", 2: "heatmap"}.get(task.dim, "none")
    monotone = [(f, "higher") for f in task.feature_names]
    z_better, z_worse, *_ = task.dominated_pair(monotone, seed=2)
    assert task.dominance(z_better, z_worse, monotone) == 1


def test_the_spec_round_trip_keeps_the_type_and_every_byte(
        made: tuple[type[tasks.ElicitTask], tasks.ElicitTask]) -> None:
    cls, task = made
    stored = json.dumps(task.spec())
    back = tasks.from_spec(json.loads(stored))
    assert type(back) is cls and json.dumps(back.spec()) == stored
    assert back.public() == task.public()
    np.testing.assert_array_equal(back.model_bounds, task.model_bounds)


#: Specs as earlier versions stored them (the key order of every version so far).
OLD_SPECS = [
    # a built-in task stored before fitting existed: no "fitted" key, its own units
    ('{"kind": "tabletop", "name": "tabletop", "feature_names": ["x", "y"], "units": '
     '["", ""], "lo": [-5.0, -5.0], "hi": [5.0, 5.0], "gamma": 0.3, "gmm_width": 0.63, '
     '"items": [], "folder": null, "source_sha256": null, "background": null, '
     '"model_coordinates": "the features themselves"}', tasks.BoxTask, False),
    ('{"kind": "thermal", "name": "thermal", "feature_names": ["temperature"], "units": '
     '["\\u00b0C"], "lo": [10.0], "hi": [26.0], "gamma": 0.4, "gmm_width": 0.5, "items": '
     '[], "folder": null, "source_sha256": null, "background": null, "fitted": true, '
     '"model_coordinates": "the features themselves"}', tasks.BoxTask, False),
    ('{"kind": "box", "name": "box", "feature_names": ["a", "b"], "units": ["", ""], '
     '"lo": [0.0, -10.0], "hi": [1.0, 30.0], "gamma": 0.3, "gmm_width": 0.63, "items": [], '
     '"folder": null, "source_sha256": null, "background": null, "fitted": false, '
     '"model_coordinates": "z = 10 (x - lo) / (hi - lo) per feature"}', tasks.BoxTask, True),
    ('{"kind": "items", "name": "cars", "feature_names": ["speed"], "units": [""], "lo": '
     '[0.0], "hi": [20.0], "gamma": 0.3, "gmm_width": 0.63, "items": [{"name": "a", '
     '"features": [0.0], "image": null}, {"name": "b", "features": [20.0], "image": '
     '"b.png"}], "folder": "/data/cars", "source_sha256": "ab12", "background": null, '
     '"fitted": true, "model_coordinates": "the features themselves"}', tasks.ItemTask, False),
]


@pytest.mark.parametrize(("stored", "cls", "scaled"), OLD_SPECS)
def test_specs_stored_by_earlier_versions_load_as_their_type(
        stored: str, cls: type[tasks.ElicitTask], scaled: bool) -> None:
    spec = json.loads(stored)
    task = tasks.from_spec(spec)
    assert type(task) is cls and task.scaled is scaled
    again = json.dumps(task.spec())
    if "fitted" in spec:
        assert again == stored
    else:  # stored before fitting existed: the same spec with "fitted": false
        assert json.loads(again) == {**spec, "fitted": False}
        assert not task.fitted and task.kernel().gamma == spec["gamma"]


@pytest.mark.parametrize("spec", [{"kind": "sphere", "name": "s"}, {"name": "no kind"},
                                  {"kind": None}, {"kind": ["items"]}])
def test_a_spec_of_an_unknown_kind_is_refused_by_name(spec: dict[str, object]) -> None:
    with pytest.raises(ElicitError, match=r"a stored task has kind .*; known kinds are "
                       r"'thermal', 'tabletop', 'delivery', 'box', 'items', 'space'"):
        tasks.from_spec(spec)


def test_each_type_refuses_what_it_cannot_do(tmp_path: Path) -> None:
    (tmp_path / "items.csv").write_text(ITEMS_CSV)
    pic = tmp_path / "table.png"
    pic.write_bytes(b"\x89PNG")
    with pytest.raises(ElicitError, match="needs a 2-D task"):
        tasks.load_items(tmp_path / "items.csv").with_background(pic)
    with pytest.raises(NotFoundError, match="item 0 has no image"):
        tasks.builtin("tabletop").image_path(0)
    assert tasks.builtin("tabletop").item_matrix().shape == (0, 2)


def test_the_learned_view_is_the_sessions_learned_map(tmp_path: Path) -> None:
    (tmp_path / "items.csv").write_text(ITEMS_CSV)
    for task in (tasks.builtin("thermal"), tasks.builtin("tabletop"),
                 tasks.load_items(tmp_path / "items.csv")):
        m = SessionManager(SqliteStore(tmp_path / task.name),
                           task, SessionConfig(queries=3, calibration="skip"))
        s = m.start("p1")
        st = s.state()
        while st["phase"] == "learning":
            st = s.answer(st["pending"]["index"], "a", 2)
        shown = s.learned_map()
        assert json.dumps(s.task.learned_view(s.model(), answers=shown["answers"])) == \
            json.dumps(shown)
