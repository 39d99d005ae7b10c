"""Options shown as the delivery robot's planned trajectories (``[stimulus] kind =
"trajectory"``, :mod:`uupl.elicit.delivery`): the SVG is well formed, the path is the
simulation crate's A* on the scene, the avoidance weight does what it says, bad
parameters name their feature, and a served study sends the drawing with nothing
hidden in it."""

from __future__ import annotations

import io
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uupl import robot
from uupl.elicit import delivery
from uupl.elicit.delivery import Scene, SceneObject
from uupl.elicit.errors import ElicitError
from uupl.elicit.session import SessionManager
from uupl.elicit.store import SqliteStore
from uupl.elicit.study import StudyFileError, load_study

SVG = "{http://www.w3.org/2000/svg}"


def one_object(x: float, y: float, radius: float) -> Scene:
    return Scene(objects=(SceneObject("vase", x, y, radius, 1.0),))


def test_the_svg_is_well_formed_and_animates_the_cup_along_the_planned_path() -> None:
    values = {"avoidance": 12.0, "speed": 0.2, "caution": 0.5}
    svg = delivery.render(values, one_object(0.0, 0.0, 1.2))
    root = ET.fromstring(svg)
    assert root.tag == f"{SVG}svg" and root.get("viewBox", "").startswith("0 0 320 ")
    moves = root.findall(f".//{SVG}animateMotion")
    assert len(moves) == 2  # the cup on the table, the cursor on the speed plot
    pl = delivery.plan(values, one_object(0.0, 0.0, 1.2))
    for m in moves:
        times = [float(v) for v in m.get("keyTimes", "").split(";")]
        points = [float(v) for v in m.get("keyPoints", "").split(";")]
        assert times[0] == 0.0 and times[-1] == 1.0 and len(times) == len(points)
        assert all(b > a for a, b in zip(times, times[1:], strict=False))
        assert points[0] == 0.0 and points[-1] == 1.0
        assert all(b >= a for a, b in zip(points, points[1:], strict=False))
        assert m.get("dur") == f"{pl.seconds:.2f}s" and m.get("fill") == "freeze"
    # the drawn line runs from the scene's start to its goal (table 10..310 px)
    d = root.findall(f"{SVG}path")[0].get("d", "")
    xy = [tuple(float(v) for v in p.strip("ML ").split()) for p in d.split(" L")]
    assert xy[0] == pytest.approx((10 + 0.5 * 300 / 10, 310 - 0.5 * 300 / 10), abs=0.06)
    assert xy[-1] == pytest.approx((310 - 0.5 * 300 / 10, 10 + 0.5 * 300 / 10), abs=0.06)
    text = " ".join(t.text or "" for t in root.iter(f"{SVG}text"))
    assert "vase" in text and f"{pl.length:.2f} m, {pl.seconds:.1f} s" in text
    assert "cm/s" in text
    # cruising at speed * (1 - caution * importance), ramped up from and down to rest
    imp = delivery.importance(one_object(0.0, 0.0, 1.2))
    cells = np.rint((pl.points + 5.0) / 0.1).astype(int)
    cruise = 0.2 * (1 - 0.5 * imp[cells[:, 1], cells[:, 0]])
    ramp = np.sqrt(2 * delivery.ACCELERATION * np.minimum(pl.distance,
                                                          pl.length - pl.distance))
    np.testing.assert_allclose(pl.speed, np.minimum(cruise, ramp))
    assert pl.speed[0] == 0.0 == pl.speed[-1] and pl.speed.max() <= 0.2
    assert np.allclose(pl.points[[0, -1]], [[-4.5, -4.5], [4.5, 4.5]])


def test_the_path_is_the_simulation_crates_a_star_on_the_scene() -> None:
    scene = Scene(objects=(SceneObject("", -1.0, 1.5, 1.0, 2.0),
                           SceneObject("", 1.0, -1.0, 0.7, 1.0)),
                  start=(-4.0, 0.0), goal=(4.0, 0.5))
    ax = np.linspace(-5, 5, 101)
    gx, gy = np.meshgrid(ax, ax, indexing="xy")
    raw = (2.0 * np.exp(-((gx + 1) ** 2 + (gy - 1.5) ** 2) / 2)
           + np.exp(-((gx - 1) ** 2 + (gy + 1) ** 2) / (2 * 0.49)))
    cost = (raw - raw.min()) / (raw.max() - raw.min())
    want, _ = robot.astar(cost, [[-5.05, 5.05], [-5.05, 5.05]], start=[-4.0, 0.0],
                          goal=[4.0, 0.5], importance_weight=7.0)
    got = delivery.plan({"avoidance": 7.0}, scene)
    np.testing.assert_allclose(got.points, want, atol=1e-12)
    steps = np.linalg.norm(np.diff(want, axis=0), axis=1)
    assert got.length == pytest.approx(steps.sum() * 0.1)
    # the speed reaches the default cruising speed and the time adds up segment by segment
    assert got.speed.max() == pytest.approx(delivery.PARAMETERS["speed"].default)
    mean = np.maximum((got.speed[1:] + got.speed[:-1]) / 2, 1e-3)
    assert got.seconds == pytest.approx(float(np.sum(steps * 0.1 / mean)))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(c=st.floats(-2.5, 2.5), radius=st.floats(0.5, 1.2))
def test_avoidance_keeps_the_path_off_an_important_spot_only_when_weighted(
        c: float, radius: float) -> None:
    """An object on the straight line from start to goal: weight 0 drives straight
    through it, weight 30 goes round its important core."""
    scene = one_object(c, c, radius)
    straight = delivery.plan({"avoidance": 0.0}, scene)
    careful = delivery.plan({"avoidance": 30.0}, scene)
    assert np.allclose(straight.points[:, 0], straight.points[:, 1])  # the diagonal
    assert straight.importance_max > 0.95
    assert careful.importance_max < 0.5
    assert careful.length > straight.length
    centre = np.array([c, c])
    assert np.min(np.linalg.norm(careful.points - centre, axis=1)) > 0.5 * radius
    for pl in (straight, careful):
        assert np.allclose(pl.points[[0, -1]], [[-4.5, -4.5], [4.5, 4.5]])


def test_clearance_grows_what_is_on_the_table() -> None:
    scene = one_object(0.0, 0.0, 0.6)
    near = delivery.plan({"avoidance": 30.0}, scene)
    wide = delivery.plan({"avoidance": 30.0, "clearance": 0.1}, scene)
    d = [float(np.min(np.linalg.norm(p.points, axis=1))) for p in (near, wide)]
    assert d[1] > d[0]


def test_bad_parameters_name_the_feature() -> None:
    for values, msg in (({"speed": 2.0}, r"'speed' must be in \[0.05, 0.3\] m/s"),
                        ({"avoidance": -1.0}, r"'avoidance' must be in \[0, 30\]"),
                        ({"clearance": math.nan}, "'clearance'"),
                        ({"caution": "high"}, "'caution' must be a number"),
                        ({"colour": 1.0}, "no behaviour parameter 'colour'")):
        with pytest.raises(ElicitError, match=msg):
            delivery.render(values)
    with pytest.raises(ElicitError, match="radius"):
        SceneObject("cup", 0.0, 0.0, 0.0)
    with pytest.raises(ElicitError, match=r"stimulus.start must be \[x, y\]"):
        Scene(start=(9.0, 0.0))


def write_study(folder: Path, task: str, extra: str = "") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "study.toml"
    path.write_text(f'[task]\n{task}\n[session]\ncalibration = "skip"\nqueries = 2\n'
                    f'{extra}', encoding="utf-8")
    return path


def test_a_study_file_checks_its_trajectory_features(tmp_path: Path) -> None:
    stim = '[stimulus]\nkind = "trajectory"\n'
    study = load_study(write_study(tmp_path / "a", 'builtin = "delivery"', stim))
    assert study.task.feature_names == ("avoidance", "clearance", "speed")
    assert study.display is not None and study.display.stimulus is not None
    for task, extra, msg in (
            ('bounds = "0:50,0.05:0.2"\nnames = "avoidance,speed"', stim,
             r"'avoidance' ranges over \[0, 50\], outside the parameter's \[0, 30\]"),
            ('bounds = "0:1"\nnames = "gaze"', stim, "needs features named after"),
            ('builtin = "delivery"', stim + 'src = "x.svg"\n', "neither src nor html"),
            ('builtin = "delivery"', stim + 'objects = [{x = 0, y = 0, size = 1}]\n',
             "objects\\[0\\]: unknown key 'size'"),
            ('builtin = "delivery"', stim + 'objects = [{x = 0, y = 9, radius = 1}]\n',
             "y must be a number in \\[-5, 5\\]"),
            ('builtin = "delivery"', stim + "goal = [1]\n", "stimulus.goal must be"),
            ('builtin = "tabletop"', '[stimulus]\nkind = "image"\nsrc = "a.png"\n'
             "start = [0, 0]\n", "need kind 'trajectory'"),
            ('builtin = "lab"', "", "task.builtin must be 'thermal' or 'tabletop' \\(or "
             "'delivery'")):
        with pytest.raises(StudyFileError, match=msg):
            load_study(write_study(tmp_path / "b", task, extra))


def test_items_with_a_speed_out_of_range_are_refused_by_name(tmp_path: Path) -> None:
    folder = tmp_path / "s"
    folder.mkdir()
    (folder / "items.csv").write_text("name,speed,avoidance\nfast,0.9,3\nslow,0.1,20\n",
                                      encoding="utf-8")
    with pytest.raises(StudyFileError, match="item 'fast'.*'speed' must be in"):
        load_study(write_study(folder, 'items = "items.csv"',
                               '[stimulus]\nkind = "trajectory"\n'))


SCENE = """[stimulus]
kind = "trajectory"
must_watch = true
features = false
objects = [{name = "laptop", x = 0.0, y = 0.5, radius = 0.8, importance = 1.0}]
start = [-2.0, -2.0]
goal = [2.0, 2.0]
"""


def test_a_session_sends_each_option_as_an_inline_svg(tmp_path: Path) -> None:
    study = load_study(write_study(tmp_path, 'builtin = "delivery"', SCENE))
    s = SessionManager.for_study(SqliteStore(tmp_path / "data"), study).start("p1")
    p = s.state()["pending"]
    for side in ("a", "b"):
        o = p[side]
        stim = o["stimulus"]
        assert stim["kind"] == "trajectory" and stim["must_watch"] and not stim["features"]
        root = ET.fromstring(stim["svg"])
        values = dict(zip(study.task.feature_names, o["x"], strict=True))
        assert stim["svg"] == delivery.render(values, study.display.stimulus.scene,
                                              speed_max=0.3)
        assert "laptop" in stim["svg"] and root.find(f".//{SVG}animateMotion") is not None
        path, ctype = s.stimulus_file(p["index"], side)  # the terminal's and the route's
        assert ctype == "image/svg+xml" and path.suffix == ".svg"
        assert path.read_text(encoding="utf-8") == stim["svg"]


def test_hidden_features_leave_no_numbers_in_the_drawing(tmp_path: Path) -> None:
    hidden = SCENE + '[[features]]\nname = "speed"\nhidden = true\n'
    study = load_study(write_study(tmp_path, 'builtin = "delivery"', hidden))
    s = SessionManager.for_study(SqliteStore(tmp_path / "data"), study).start("p1")
    a = s.state()["pending"]["a"]
    assert a["x"][2] is None  # the speed stays on the server
    svg = a["stimulus"]["svg"]
    root = ET.fromstring(svg)
    text = " ".join(t.text or "" for t in root.iter(f"{SVG}text"))
    assert not any(ch.isdigit() for ch in text) and "cm/s" not in text
    assert all(r["name"] != "speed" for r in a["shown"])
    assert not any(el.get("id") for el in root.iter())  # no ids in the page


def test_the_server_sends_the_drawing_in_the_state(tmp_path: Path, serve: Any) -> None:
    study = load_study(write_study(tmp_path, 'builtin = "delivery"', SCENE))
    client = serve(task=study.task, config=study.config, display=study.display)
    st = client.ready("/api/sessions", client.post("/api/sessions", {"participant": "p1"})[1])
    a = st["pending"]["a"]
    assert a["stimulus"]["svg"].startswith("<svg") and "animateMotion" in a["stimulus"]["svg"]
    status, body, ctype = client.raw(
        "GET", f"/api/sessions/{st['token']}/stimulus/{st['pending']['index']}/b")
    assert status == 200 and ctype.startswith("image/svg+xml")
    assert body.decode() == st["pending"]["b"]["stimulus"]["svg"]


def test_the_terminal_names_each_options_drawing(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    from uupl import cli

    path = write_study(tmp_path, 'builtin = "delivery"', '[stimulus]\nkind = "trajectory"\n')
    monkeypatch.setattr("sys.stdin", io.StringIO("a1\nb2\n"))
    assert cli.main(["elicit", "--study", str(path), "--data", str(tmp_path / "data"),
                     "--participant", "t1"]) == 0
    out = capsys.readouterr().out
    assert "[trajectory: " in out and ".svg]" in out and " m/s" in out
    shown = out.split("[trajectory: ", 1)[1].split("]", 1)[0]
    assert ET.parse(shown).getroot().tag == f"{SVG}svg"


def test_describe_says_length_and_duration() -> None:
    line = delivery.describe({"speed": 0.3, "avoidance": 0.0}, one_object(0.0, 0.0, 1.0))
    assert line.startswith("path 1.27 m, ") and "passes importance 1.00" in line


def test_the_example_study_shows_different_paths_for_different_behaviours() -> None:
    study = load_study(Path(__file__).resolve().parents[2] / "studies" / "delivery-paths.toml")
    assert study.task.kind == "delivery" and study.display is not None
    stim = study.display.stimulus
    assert stim is not None and stim.kind == "trajectory" and stim.must_watch
    lo, hi = study.task.lo, study.task.hi
    plans = [delivery.plan({"avoidance": a}, stim.scene) for a in (lo[0], hi[0])]
    assert plans[0].importance_max > 0.9 > 0.1 > plans[1].importance_max  # through, round
    for a in (lo, hi):
        assert ET.fromstring(study.display.trajectory(study.task, list(a))).tag == f"{SVG}svg"


def test_a_typed_studys_hidden_feature_reaches_the_page_nowhere(tmp_path: Path) -> None:
    """Typed features (a continuous speed and a binary gaze) with the speed hidden: the
    option's coordinates and its user's values both leave it out."""
    path = tmp_path / "study.toml"
    path.write_text('[session]\ncalibration = "skip"\nqueries = 2\n'
                    '[[features]]\nname = "speed"\ntype = "continuous"\nlo = 0.05\nhi = 0.3\n'
                    'hidden = true\n'
                    '[[features]]\nname = "gaze"\ntype = "binary"\nlabels = ["off", "on"]\n'
                    '[stimulus]\nkind = "trajectory"\n', encoding="utf-8")
    study = load_study(path)
    s = SessionManager.for_study(SqliteStore(tmp_path / "data"), study).start("p1")
    for side in ("a", "b"):
        o = s.state()["pending"][side]
        assert o["x"][0] is None and "speed" not in o.get("values", {})
        assert [r["name"] for r in o["shown"]] == ["gaze"]
        assert "cm/s" not in o["stimulus"]["svg"]
