"""Typed features in study files (issue 35, items 1 and 4): ``[[features]]`` with
``type``, the typed task (:mod:`uupl.elicit.tasks.space`), the one loop in a model's
space, served and terminal sessions, exports, and the pilot of the shipped example."""

from __future__ import annotations

import csv
import io
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import uupl
from uupl.cli import main
from uupl.elicit import SessionConfig, outputs, tasks
from uupl.elicit.session import SessionManager
from uupl.elicit.store import SqliteStore
from uupl.elicit.study import Study, StudyFileError, load_study
from uupl.elicit.terminal import run_terminal

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "studies" / "robot-approach.toml"

#: The example study's features, as the study file declares them (no [[conditions]]).
APPROACH = """
title = "approach"
[[features]]
name = "speed"
type = "continuous"
lo = 0.2
hi = 1.5
unit = "m/s"
digits = 2
[[features]]
name = "distance"
type = "continuous"
lo = 0.5
hi = 3.0
unit = "m"
[[features]]
name = "gaze"
type = "binary"
labels = ["off", "on"]
[[features]]
name = "voice"
type = "categorical"
choices = ["calm", "cheerful", "neutral"]
[[features]]
name = "repeats"
type = "integer"
lo = 1
hi = 3
[[features]]
name = "size"
type = "ordinal"
choices = ["small", "large"]
[session]
queries = 6
calibration = "skip"
"""


def write(tmp_path: Path, text: str, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def valid(space: uupl.Space, x: Any) -> dict[str, Any]:
    """Checks ``x`` is a point of ``space`` with whole numbers where the features take
    them and choices in range; returns its user's values."""
    z = np.asarray(x, dtype=np.float64)
    space.check(z)
    for f, v in zip(space.features, z, strict=True):
        if f["kind"] == "continuous":
            lo, hi = f["bounds"]
            assert lo <= v <= hi
            continue
        assert float(v).is_integer(), (f, v)
        n = {"binary": 2, "integer": None}.get(f["kind"], len(f.get("choices", [])))
        if n is not None:
            assert 0 <= v < n, (f, v)
        else:
            assert f["bounds"][0] <= v <= f["bounds"][1]
    values = space.decode(z)
    for f in space.features:
        v = values[f["name"]]
        kind = f["kind"]
        if kind == "binary":
            assert isinstance(v, bool)
        elif kind == "integer":
            assert isinstance(v, int) and not isinstance(v, bool)
        elif kind in ("ordinal", "categorical"):
            assert v in f["choices"]
    return dict(values)


# ------------------------------------------------------------------ spaces under hypothesis
def _feature(draw: Any, k: int) -> dict[str, Any]:
    kind = draw(st.sampled_from(tasks.FEATURE_TYPES))
    name = f"f{k}"
    if kind == "continuous":
        lo = draw(st.floats(-10, 10, allow_nan=False))
        return {"name": name, "type": kind, "lo": lo,
                "hi": lo + draw(st.floats(0.1, 20, allow_nan=False))}
    if kind == "integer":
        lo = draw(st.integers(-5, 5))
        return {"name": name, "type": kind, "lo": lo, "hi": lo + draw(st.integers(1, 6))}
    if kind == "binary":
        return {"name": name, "type": kind}
    n = draw(st.integers(2, 5))
    return {"name": name, "type": kind, "choices": [f"c{j}" for j in range(n)]}


@st.composite
def feature_tables(draw: Any) -> list[dict[str, Any]]:
    return [_feature(draw, k) for k in range(draw(st.integers(1, 4)))]


@settings(max_examples=25, deadline=None)
@given(tables=feature_tables(), seed=st.integers(0, 2**32), policy=st.sampled_from(
    ["library", "paper"]))
def test_loop_queries_are_points_of_the_space(tables: list[dict[str, Any]], seed: int,
                                              policy: str) -> None:
    task = tasks.space_task(tables)
    model = task.new_model(task.designed_levels())
    loop = uupl.ActiveLoop(policy=policy, seed=seed)
    rng = np.random.default_rng(seed)
    for q in range(1, 7):
        a, b = loop.propose(model, q)
        valid(task.space, a)
        valid(task.space, b)
        if np.array_equal(a, b):  # a space of one point pair cannot be answered
            break
        uupl.ActiveLoop.record(model, a, b, "a" if rng.random() < 0.5 else "b",
                               int(rng.integers(1, 5)))
    best = task.best(model, seed=seed)
    assert best["features"] == valid(task.space, best["point"])


def _answer_session(s: Any, space: uupl.Space) -> dict[str, Any]:
    """Answers session ``s`` to its end, checking every option it shows."""
    state = s.state()
    while state["phase"] != "done":
        p = state["pending"]
        assert p is not None and p["kind"] == "query", state
        for side in ("a", "b"):
            values = valid(space, p[side]["x"])
            assert p[side]["values"] == values
        state = s.answer(p["index"], "a" if p["a"]["x"][0] <= p["b"]["x"][0] else "b", 2)
    return state


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tables=feature_tables(), seed=st.integers(0, 2**31))
def test_session_queries_are_points_of_the_space(tables: list[dict[str, Any]],
                                                 seed: int) -> None:
    task = tasks.space_task(tables)
    study = Study(task=task, config=SessionConfig(queries=4, calibration="skip"), seed=seed)
    with tempfile.TemporaryDirectory() as d:
        store = SqliteStore(Path(d))
        try:
            s = SessionManager.for_study(store, study).start("p1")
            final = _answer_session(s, task.space)
            assert final["answers"] == 4
            valid(task.space, final["result"]["best"]["point"])
        finally:
            store.close()


# ------------------------------------------------------------------ the Rust loop's rules
def test_a_loop_for_the_wrong_dimension_is_refused() -> None:
    task = tasks.space_task([{"name": "g", "type": "binary"},
                             {"name": "v", "type": "categorical", "choices": ["x", "y"]}])
    model = task.new_model(task.designed_levels())
    with pytest.raises(uupl.InvalidInputError, match="2 features but the loop's bounds have 1"):
        uupl.ActiveLoop([[0, 1]]).propose(model, 1)
    # bounds of the right dimension are accepted and change nothing: the space decides
    a = uupl.ActiveLoop([[0, 5], [0, 5]], seed=4).propose(model, 1)
    b = uupl.ActiveLoop(seed=4).propose(model, 1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert uupl.ActiveLoop(seed=4).bounds is None
    assert uupl.ActiveLoop([[0, 5]]).bounds.tolist() == [[0.0, 5.0]]
    # a box model without bounds of its own has nowhere to ask
    with pytest.raises(ValueError, match="bounds"):
        uupl.ActiveLoop().propose(uupl.PreferenceModel(uupl.RBF(gamma=0.5)), 1)


# ------------------------------------------------------------------ the study file
def test_typed_features_make_a_space_task(tmp_path: Path) -> None:
    study = load_study(write(tmp_path, APPROACH))
    task = study.task
    assert isinstance(task, tasks.SpaceTask)
    assert task.feature_names == ("speed", "distance", "gaze", "voice", "repeats", "size")
    assert task.lo == (0.2, 0.5, 0.0, 0.0, 1.0, 0.0)
    assert task.hi == (1.5, 3.0, 1.0, 2.0, 3.0, 1.0)
    kinds = [f["kind"] for f in task.space.features]
    assert kinds == ["continuous", "continuous", "binary", "categorical", "integer", "ordinal"]
    assert isinstance(tasks.from_spec(json.loads(json.dumps(task.spec()))), tasks.SpaceTask)
    assert tasks.from_spec(task.spec()) == task
    # the display shows each value by its label, with units and whole numbers
    assert study.display is not None
    rows = study.display.shown(task, [0.876, 1.2, 1.0, 1.0, 2.0, 0.0], None)
    assert [r["value"] for r in rows] == ["0.88 m/s", "1.20 m", "on", "cheerful", "2", "small"]
    # the same features may come with [task] bounds of the same box
    boxed = APPROACH.replace('title = "approach"', 'title = "approach"\n[task]\n'
                             'bounds = "0.2:1.5,0.5:3,0:1,0:2,1:3,0:1"\n'
                             'names = "speed,distance,gaze,voice,repeats,size"')
    assert load_study(write(tmp_path, boxed, "boxed.toml")).task == task


def _one(table: str, extra: str = "") -> str:
    return f"{extra}\n[[features]]\nname = \"speed\"\ntype = \"continuous\"\nlo = 0\nhi = 1\n" \
           f"[[features]]\n{table}\n"


@pytest.mark.parametrize(("text", "message"), [
    (_one('name = "voice"\ntype = "categorical"\nchoises = ["a", "b"]'),
     "unknown key 'features\\[1\\].choises'"),
    (_one('name = "voice"\ntype = "categoric"\nchoices = ["a", "b"]'),
     "features\\[1\\] \\('voice'\\): type must be one of continuous, integer"),
    (_one('name = "voice"\ntype = 3'), "features\\[1\\].type must be a string"),
    (_one('name = "n"\ntype = "integer"\nlo = "one"\nhi = 3'),
     "features\\[1\\].lo must be a number"),
    (_one('name = "voice"\ntype = "categorical"\nchoices = []'),
     "features\\[1\\] \\('voice'\\): needs at least two choices"),
    (_one('name = "voice"\ntype = "categorical"\nchoices = ["calm"]'),
     "'voice'\\): needs at least two choices"),
    (_one('name = "voice"\ntype = "categorical"\nchoices = ["calm", "calm"]'),
     "'voice'\\): the choice 'calm' is given twice"),
    (_one('name = "voice"\ntype = "ordinal"\nchoices = [1, 2]'),
     "'voice'\\): choices must be a list of strings"),
    (_one('name = "voice"\ntype = "categorical"'), "'voice'\\): needs choices"),
    (_one('name = "dist"\ntype = "continuous"\nlo = 3\nhi = 3'),
     "'dist'\\): needs lo < hi, got lo = 3, hi = 3"),
    (_one('name = "dist"\ntype = "continuous"\nlo = 1'),
     "'dist'\\): a continuous feature needs lo and hi"),
    (_one('name = "n"\ntype = "integer"\nlo = 1.5\nhi = 3'),
     "'n'\\): an integer feature's lo must be a whole number"),
    (_one('name = "speed"\ntype = "binary"'),
     "features\\[1\\] \\('speed'\\): the name 'speed' is used twice"),
    (_one('name = "gaze"\ntype = "binary"\nlo = 0\nhi = 1'),
     "'gaze'\\): a binary feature takes no 'lo'"),
    (_one('name = "gaze"\ntype = "binary"\nchoices = ["off", "on"]'),
     "'gaze'\\): a binary feature takes no 'choices' \\(its values are labels"),
    (_one('name = "dist"\ntype = "continuous"\nlo = 0\nhi = 1\nchoices = ["a", "b"]'),
     "'dist'\\): a continuous feature takes no 'choices'"),
    (_one('name = "gaze"\ntype = "binary"\nlabels = ["on"]'),
     "'gaze'\\): labels must be 2 different strings"),
    # regression: a label that is a list or table raised TypeError (unhashable)
    (_one('name = "gaze"\ntype = "binary"\nlabels = [[], "on"]'),
     "'gaze'\\): labels must be 2 different strings"),
    (_one('name = "v"\ntype = "ordinal"\nchoices = ["a", "b"]\nlabels = [{}, 1]'),
     "'v'\\): labels must be 2 different strings, one per choice"),
    (_one('name = "v"\ntype = "ordinal"\nchoices = ["a", "b", "c"]\nlabels = ["x", "y"]'),
     "'v'\\): labels must be 3 different strings, one per choice"),
    (_one('name = "dist"\ntype = "continuous"\nlo = 0\nhi = 1\nlabels = ["a", "b"]'),
     "'dist'\\): a continuous feature takes no labels"),
    (_one('name = "gaze"'), "features\\[1\\] \\('gaze'\\) has no type"),
    (_one('name = "gaze"\ntype = "binary"', '[task]\nbuiltin = "tabletop"'),
     "task.builtin cannot be used with typed"),
    (_one('name = "gaze"\ntype = "binary"', '[task]\nbounds = "0:1,0:1,0:1"'),
     "2 typed feature\\(s\\) but \\[task\\].bounds has 3 column"),
    (_one('name = "gaze"\ntype = "binary"', '[task]\nbounds = "0:1,0:2"\nnames = "speed,gaze"'),
     "'gaze'\\): its column of \\[task\\].bounds must be 0:1"),
    (_one('name = "gaze"\ntype = "binary"', '[task]\nbounds = "0:2,0:1"\nnames = "speed,gaze"'),
     "'speed'\\): hi = 1 but its column of \\[task\\].bounds says 2"),
    (_one('name = "gaze"\ntype = "binary"', '[task]\nbounds = "0:1,0:1"\nnames = "speed,look"'),
     "'gaze'\\): \\[task\\] names feature 2 'look'"),
    (_one('name = "voice"\ntype = "categorical"\nchoices = ["a", "b"]',
          '[session]\ndominated_checks = [2]\nmonotone = {voice = "higher"}'),
     "'voice' is categorical"),
])
def test_typed_feature_mistakes_name_the_feature(tmp_path: Path, text: str,
                                                 message: str) -> None:
    with pytest.raises(StudyFileError, match=message):
        load_study(write(tmp_path, text))


def test_dominated_checks_on_ordered_typed_features(tmp_path: Path) -> None:
    text = APPROACH + 'monotone = {speed = "lower", gaze = "higher", repeats = "higher"}\n' \
        "dominated_checks = [1]\n"
    task = load_study(write(tmp_path, text)).task
    monotone = (("speed", "lower"), ("gaze", "higher"), ("repeats", "higher"))
    for seed in range(20):
        better, worse, _, _ = task.dominated_pair(monotone, seed)
        valid(task.space, better)
        valid(task.space, worse)
        assert task.dominance(better, worse, monotone) == 1


# ------------------------------------------------------------------ sessions
def test_a_whole_typed_study_over_http(serve: Any, store: Any, tmp_path: Path) -> None:
    study = load_study(write(tmp_path, APPROACH))
    task = study.task
    assert isinstance(task, tasks.SpaceTask)
    client = serve(task=task, config=study.config, display=study.display, show_map=True)
    status, cfg = client.get("/api/config")
    assert status == 200 and cfg["task"]["kind"] == "space"
    assert cfg["task"]["features"][3] == {"name": "voice", "type": "categorical",
                                          "choices": ["calm", "cheerful", "neutral"]}
    status, st0 = client.post("/api/sessions", {"participant": "p1"})
    assert status == 200, st0
    token, sid = st0["token"], st0["session"]
    status, st = client.get(f"/api/sessions/{token}")
    assert status == 200
    # a person who likes slow, close, gaze on and the cheerful voice
    def utility(v: dict[str, Any]) -> float:
        return (-abs(v["speed"] - 0.5) - abs(v["distance"] - 1.0) + v["gaze"]
                + (v["voice"] == "cheerful") + 0.1 * v["repeats"])

    while st["phase"] == "learning":
        q = st["pending"]
        for side in ("a", "b"):
            o = q[side]
            values = valid(task.space, o["x"])
            assert o["values"] == values
            shown = {r["name"]: r["value"] for r in o["shown"]}
            assert shown["speed"].endswith(" m/s") and shown["distance"].endswith(" m")
            assert shown["gaze"] == ("on" if values["gaze"] else "off")
            assert shown["voice"] == values["voice"] and shown["size"] == values["size"]
            assert shown["repeats"] == str(values["repeats"])
            assert f"voice {values['voice']}" in o["label"]
        ua, ub = utility(q["a"]["values"]), utility(q["b"]["values"])
        status, st = client.post(f"/api/sessions/{token}/answers",
                                 {"query": q["index"], "choice": "a" if ua >= ub else "b",
                                  "level": 2})
        assert status == 200, st
        status, m = client.get(f"/api/sessions/{token}/map")
        assert status == 200 and m["kind"] == "none"
    assert st["phase"] == "done" and st["answers"] == 6
    best = st["result"]["best"]
    assert best["features"] == valid(task.space, best["point"])
    # the stored answers decode, and the export carries the user's values
    text = outputs.answers_csv(store, sid, tasks.from_spec(store.session(sid).task))
    rows = list(csv.DictReader(io.StringIO(text)))
    assert len(rows) == 6
    for r in rows:
        assert r["a_voice"] in ("calm", "cheerful", "neutral")
        assert r["a_gaze"] in ("true", "false") and r["b_size"] in ("small", "large")
        assert r["a_repeats"] in ("1", "2", "3")
    png = outputs.plot_learned(io.BytesIO(), task, uupl.PreferenceModel.from_json(
        store.latest_snapshot(sid, 6)[1]))
    assert png.getvalue()[:4] == b"\x89PNG"


def test_the_terminal_prints_units_and_choice_labels(tmp_path: Path) -> None:
    study = load_study(write(tmp_path, APPROACH.replace("queries = 6", "queries = 2")))
    store = SqliteStore(tmp_path / "data")
    try:
        out = io.StringIO()
        code = run_terminal(SessionManager.for_study(store, study), participant="t1",
                            inp=io.StringIO("m\na2\nb1\n"), out=out)
        text = out.getvalue()
        assert code == 0, text
        assert " m/s" in text and "voice " in text
        assert any(f"voice {c}" in text for c in ("calm", "cheerful", "neutral"))
        assert "gaze on" in text or "gaze off" in text
        assert "no picture of the learned function for typed features" in text
        assert "Done: 2 answers. Best point: speed" in text
    finally:
        store.close()


# ------------------------------------------------------------------ the shipped example
def test_quick_pilot_of_the_robot_approach_study(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    study = load_study(EXAMPLE)
    assert isinstance(study.task, tasks.SpaceTask) and study.design is not None
    out = tmp_path / "pilot"
    assert main(["pilot", str(EXAMPLE), "--quick", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "NU" in printed and "CU" in printed
    truth = json.loads((out / "truth.json").read_text())
    assert len(truth) == 2 * len(study.design.conditions)
    assert all(-1 <= r["accuracy"] <= 1 for r in truth)
    assert (out / "report" / "report.html").is_file()
    store = SqliteStore(out)
    try:
        for s in store.sessions():
            assert s.phase == "done"
            task = tasks.from_spec(store.session(s.id).task)
            assert isinstance(task, tasks.SpaceTask)
            for q in store.queries(s.id):
                valid(task.space, q.za)
                valid(task.space, q.zb)
            best = (store.session(s.id).result or {}).get("trials") or []
            for t in store.trials(s.id):
                b = (t.result or {})["best"]
                assert b["features"] == valid(task.space, b["point"])
            assert best or store.trials(s.id)
    finally:
        store.close()


def test_adaptive_typed_session_with_checks(tmp_path: Path) -> None:
    text = APPROACH.replace("queries = 6\n", "adaptive = true\ninitial = 3\nbatch = 2\n"
                            "max_queries = 7\nrepeat_checks = [2]\ndominated_checks = [3]\n"
                            'monotone = {speed = "lower", size = "higher"}\n')
    study = load_study(write(tmp_path, text))
    store = SqliteStore(tmp_path / "data")
    try:
        s = SessionManager.for_study(store, study).start("p1")
        final = _answer_session(s, study.task.space)  # type: ignore[attr-defined]
        assert final["phase"] == "done" and 3 <= final["answers"] <= 7
        kinds = [q.kind for q in store.queries(s.id)]
        assert "repeat" in kinds and "dominated" in kinds
        for q in store.queries(s.id):
            if q.kind == "dominated":
                side = study.task.dominance(q.za, q.zb, study.config.monotone)
                assert side in (1, -1)
    finally:
        store.close()


def test_items_in_the_terminal_keep_their_image_and_gain_the_display_rules(
        tmp_path: Path) -> None:
    (tmp_path / "pics").mkdir()
    for name in ("a", "b", "c"):
        (tmp_path / "pics" / f"{name}.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    (tmp_path / "items.csv").write_text(
        "name,price,lights,image\n"
        "a,10,0,pics/a.png\nb,20,1,pics/b.png\nc,30,1,pics/c.png\n", encoding="utf-8")
    text = ('[task]\nitems = "items.csv"\n[session]\nqueries = 1\ncalibration = "skip"\n'
            '[[features]]\nname = "price"\nunit = "EUR"\ndigits = 0\n'
            '[[features]]\nname = "lights"\nlabels = ["dark", "lit"]\n')
    study = load_study(write(tmp_path, text))
    store = SqliteStore(tmp_path / "data")
    try:
        out = io.StringIO()
        run_terminal(SessionManager.for_study(store, study), participant="t1",
                     inp=io.StringIO("a2\n"), out=out)
        shown = out.getvalue()
        assert "EUR" in shown and ("lights dark" in shown or "lights lit" in shown)
        assert "[image: pics/" in shown
        assert "lights 0.00" not in shown and "lights 1.00" not in shown
    finally:
        store.close()


def test_the_best_option_is_labelled_as_options_were_shown(tmp_path: Path) -> None:
    """A hidden typed feature stays out of the best option's label (the page and the
    terminal show it at the end); its value stays in ``features`` for the researcher."""
    text = APPROACH.replace('unit = "m"\n', 'unit = "m"\nhidden = true\n', 1)
    study = load_study(write(tmp_path, text))
    store = SqliteStore(tmp_path / "data")
    try:
        s = SessionManager.for_study(store, study).start("p1")
        state = s.state()
        while state["phase"] != "done":
            p = state["pending"]
            assert p["a"]["x"][1] is None
            state = s.answer(p["index"], "a", 2)
        best = state["result"]["best"]
        assert "distance" in best["features"] and "distance" not in best["label"]
        assert "speed " in best["label"] and " m/s" in best["label"]
        assert any(f"voice {c}" in best["label"] for c in ("calm", "cheerful", "neutral"))
    finally:
        store.close()


def test_a_pilot_answers_hidden_typed_features_from_the_stored_query(tmp_path: Path) -> None:
    from uupl.elicit import pilot

    text = APPROACH.replace('unit = "m"\n', 'unit = "m"\nhidden = true\n', 1)
    result = pilot.run_pilot(write(tmp_path, text), 2, tmp_path / "out", report=False,
                             outputs=False)
    assert len(result.truth) == 2
    assert all(r["answers"] == 6 and -1 <= r["accuracy"] <= 1 for r in result.truth)
