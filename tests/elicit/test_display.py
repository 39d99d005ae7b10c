"""What participants see of an option: units, digits, labels, hidden features and
stimuli, with their paths confined to the study folder."""

from __future__ import annotations

import io
import os
import wave
from pathlib import Path
from typing import Any

import pytest

from uupl.elicit.display import FeatureDisplay, Stimulus, confined
from uupl.elicit.errors import ElicitError, NotFoundError
from uupl.elicit.session import SessionManager
from uupl.elicit.store import SqliteStore
from uupl.elicit.study import StudyFileError, load_study

ITEMS = "name,speed,gaze,clip\nslow,0.3,0,slow.wav\nmid,0.8,1,mid.wav\nfast,1.4,0,fast.wav\n"


def tiny_wav(seconds: float = 0.2) -> bytes:
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(8000)
        w.writeframes(b"\x00\x00" * int(8000 * seconds))
    return buf.getvalue()


def study_folder(tmp_path: Path, stimulus: str, clips: bool = True) -> Path:
    (tmp_path / "items.csv").write_text(ITEMS, encoding="utf-8")
    if clips:
        (tmp_path / "clips").mkdir()
        for name in ("slow", "mid", "fast"):
            (tmp_path / "clips" / f"{name}.wav").write_bytes(tiny_wav())
    (tmp_path / "study.toml").write_text(f"""
title = "Robot approach"
[task]
items = "items.csv"
features = "speed,gaze"
[session]
queries = 2
calibration = "skip"
[[features]]
name = "speed"
unit = "m/s"
digits = 1
[[features]]
name = "gaze"
labels = ["off", "on"]
{stimulus}
""", encoding="utf-8")
    return tmp_path / "study.toml"


def test_feature_text() -> None:
    assert FeatureDisplay("speed", unit="m/s", digits=2).text(0.8666) == "0.87 m/s"
    assert FeatureDisplay("gaze", labels=("off", "on")).text(0.9) == "on"
    assert FeatureDisplay("gaze", labels=("off", "on")).text(7) == "7.00"  # no label
    assert FeatureDisplay("x").text(12345.0) == "1.234e+04"


def test_stimulus_rules() -> None:
    for kw, msg in (({"kind": "movie", "src": "a"}, "kind must be one of"),
                    ({"kind": "html", "src": "a.html"}, "takes html"),
                    ({"kind": "image"}, "takes src"),
                    ({"kind": "image", "src": "a.png", "must_watch": True}, "video, audio or "),
                    ({"kind": "trajectory", "src": "a.svg"}, "neither src nor html")):
        with pytest.raises(ElicitError, match=msg):
            Stimulus(**kw)


def test_paths_stay_in_the_study_folder(tmp_path: Path) -> None:
    (tmp_path / "ok.png").write_bytes(b"png")
    outside = tmp_path.parent / f"{tmp_path.name}-outside.png"
    outside.write_bytes(b"secret")
    os.symlink(outside, tmp_path / "link.png")
    assert confined(tmp_path, "ok.png", "image")[1] == "image/png"
    for rel, msg in (("../x.png", "leaves the study folder"),
                     ("/etc/passwd", "relative to the study folder"),
                     ("link.png", "leaves the study folder"),
                     ("sub/../../x.png", "leaves the study folder"),
                     ("ok.exe", "must be one of"),
                     ("", "relative")):
        with pytest.raises(ElicitError, match=msg):
            confined(tmp_path, rel, "image")
    with pytest.raises(NotFoundError, match="missing"):
        confined(tmp_path, "gone.png", "image")


def test_a_study_checks_its_stimuli_when_loaded(tmp_path: Path) -> None:
    stim = '[stimulus]\nkind = "audio"\nsrc = "clips/{item}.wav"\nmust_watch = true\n'
    (tmp_path / "a").mkdir()
    study = load_study(study_folder(tmp_path / "a", stim))
    assert study.display is not None and study.display.stimulus is not None
    (tmp_path / "b").mkdir()
    with pytest.raises(StudyFileError, match="stimulus of item 'slow'.*missing"):
        load_study(study_folder(tmp_path / "b", stim, clips=False))
    (tmp_path / "c").mkdir()
    bad = '[stimulus]\nkind = "audio"\nsrc = "../{item}.wav"\n'
    with pytest.raises(StudyFileError, match="leaves the study folder"):
        load_study(study_folder(tmp_path / "c", bad))
    (tmp_path / "d").mkdir()
    bad = '[stimulus]\nkind = "audio"\nsrc = "clips/{colour}.wav"\n'
    with pytest.raises(StudyFileError, match="'colour'.*fields: speed, gaze"):
        load_study(study_folder(tmp_path / "d", bad))
    # regression: an attribute or index of a field raised AttributeError / TypeError
    for k, field in enumerate(("{speed.foo}", "{index[0]}", "{index.real.x}")):
        (tmp_path / f"d{k}").mkdir()
        bad = f'[stimulus]\nkind = "audio"\nsrc = "clips/{field}.wav"\n'
        with pytest.raises(StudyFileError, match="stimulus template.*fields: speed, gaze"):
            load_study(study_folder(tmp_path / f"d{k}", bad))
    (tmp_path / "e").mkdir()
    with pytest.raises(StudyFileError, match="no feature 'sped'"):
        load_study(study_folder(tmp_path / "e", '[[features]]\nname = "sped"\n'))
    (tmp_path / "f").mkdir()
    with pytest.raises(StudyFileError, match="unknown key 'stimulus.srcs'"):
        load_study(study_folder(tmp_path / "f", '[stimulus]\nkind = "audio"\nsrcs = "x"\n'))


def test_a_box_study_checks_its_stimulus_type_when_loaded(tmp_path: Path) -> None:
    """Regression: a box's template was checked for its folder only, so a study whose
    template has no file type of its kind loaded, and then every stimulus request
    failed."""
    (tmp_path / "clips").mkdir()
    text = ('title = "t"\n[task]\nbuiltin = "tabletop"\n[session]\ncalibration = "skip"\n'
            '[stimulus]\nkind = "video"\nsrc = "clips/{index}%s"\n')
    for suffix, ok in ((".webm", True), (".WEBM", True), ("", False), (".wav", False)):
        path = tmp_path / "study.toml"
        path.write_text(text % suffix, encoding="utf-8")
        if ok:
            assert load_study(path).display is not None
        else:
            with pytest.raises(StudyFileError, match="a video must be one of .mp4"):
                load_study(path)


@pytest.mark.parametrize("name", ["index", "item"])
def test_a_feature_named_like_a_template_field_is_refused(tmp_path: Path, name: str) -> None:
    """Regression: a feature named ``index`` or ``item`` was hidden by the template field
    of that name, so ``src = "clips/{index}.webm"`` gave every option of a box the same
    file (``clips/-1.webm``): participants compared two copies of one video."""
    (tmp_path / "clips").mkdir()
    path = tmp_path / "study.toml"
    path.write_text(f'title = "t"\n[task]\nbounds = "0:3,0:1"\nnames = "{name},care"\n'
                    '[session]\ncalibration = "skip"\n[stimulus]\nkind = "video"\n'
                    f'src = "clips/{{{name}}}.webm"\n', encoding="utf-8")
    with pytest.raises(StudyFileError, match=f"a feature named '{name}' is hidden"):
        load_study(path)


def run_state(tmp_path: Path, stimulus: str, hidden: bool = False) -> tuple[Any, Any]:
    path = study_folder(tmp_path, stimulus)
    if hidden:
        path.write_text(path.read_text() + '[[features]]\nname = "clip"\nhidden = true\n')
    study = load_study(path)
    m = SessionManager.for_study(SqliteStore(tmp_path / "data"), study)
    s = m.start("p1")
    return s, s.state()


def test_options_show_units_labels_and_their_stimulus(tmp_path: Path) -> None:
    s, st = run_state(tmp_path, '[stimulus]\nkind = "audio"\nsrc = "clips/{item}.wav"\n'
                      'must_watch = true\nfeatures = false\n')
    a = st["pending"]["a"]
    assert a["stimulus"] == {"kind": "audio", "must_watch": True, "features": False}
    values = {r["name"]: r["value"] for r in a["shown"]}
    assert values["speed"].endswith(" m/s") and values["gaze"] in ("off", "on")
    assert "m/s" in a["label"]
    path, ctype = s.stimulus_file(st["pending"]["index"], "a")
    assert ctype == "audio/wav" and path.name == f"{a['name']}.wav"
    with pytest.raises(NotFoundError):
        s.stimulus_file(st["pending"]["index"], "c")
    with pytest.raises(NotFoundError):
        s.stimulus_file(99, "a")


def test_html_stimuli_escape_their_values(tmp_path: Path) -> None:
    (tmp_path / "items.csv").write_text("name,x\n<b>bold</b>,1\nplain,2\n", encoding="utf-8")
    (tmp_path / "study.toml").write_text(
        '[task]\nitems = "items.csv"\n[session]\ncalibration = "skip"\nqueries = 1\n'
        '[stimulus]\nkind = "html"\nhtml = "<p class=\'opt\'>{item} at {x:.1f}</p>"\n',
        encoding="utf-8")
    study = load_study(tmp_path / "study.toml")
    s = SessionManager.for_study(SqliteStore(tmp_path / "data"), study).start("p1")
    st = s.state()
    snippets = {st["pending"][k]["stimulus"]["html"] for k in ("a", "b")}
    assert snippets == {"<p class='opt'>&lt;b&gt;bold&lt;/b&gt; at 1.0</p>",
                        "<p class='opt'>plain at 2.0</p>"}


def test_the_server_serves_stimuli_and_only_its_own(tmp_path: Path, serve: Any) -> None:
    import urllib.request

    study = load_study(study_folder(tmp_path, '[stimulus]\nkind = "audio"\n'
                                    'src = "clips/{item}.wav"\n'))
    client = serve(task=study.task, config=study.config, display=study.display)
    st = client.ready("/api/sessions", client.post("/api/sessions", {"participant": "p1"})[1])
    token, q = st["token"], st["pending"]["index"]
    status, body, ctype = client.raw("GET", f"/api/sessions/{token}/stimulus/{q}/a")
    assert status == 200 and ctype == "audio/wav" and body == tiny_wav()
    for bad in (f"{q}/c", "999/a", "x/a", f"{q}/..%2F..%2Fetc"):
        assert client.raw("GET", f"/api/sessions/{token}/stimulus/{bad}")[0] == 404
    assert client.raw("GET", f"/api/sessions/{'x' * 32}/stimulus/{q}/a")[0] == 404
    with urllib.request.urlopen(client.base + "/", timeout=30) as r:
        assert "media-src 'self'" in r.headers["Content-Security-Policy"]


def test_the_terminal_prints_units_labels_and_stimuli(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    from uupl import cli

    path = study_folder(tmp_path, '[stimulus]\nkind = "audio"\nsrc = "clips/{item}.wav"\n')
    monkeypatch.setattr("sys.stdin", io.StringIO("a1\nb2\n"))
    assert cli.main(["elicit", "--study", str(path), "--data", str(tmp_path / "data"),
                     "--participant", "t1"]) == 0
    out = capsys.readouterr().out
    assert " m/s" in out and ("gaze on" in out or "gaze off" in out)
    assert "[audio: " in out and ".wav]" in out


TYPED = """
title = "Typed clips"
[session]
queries = 2
calibration = "skip"
[[features]]
name = "gaze"
type = "binary"
[[features]]
name = "voice"
type = "categorical"
choices = ["calm", "cheerful", "curt"]
[[features]]
name = "steps"
type = "integer"
lo = 1
hi = 2
[stimulus]
kind = "audio"
src = "clips/{voice}-{gaze}-{steps}.wav"
"""


def test_typed_templates_get_choice_names_and_every_file_is_checked(tmp_path: Path) -> None:
    (tmp_path / "clips").mkdir()
    names = [f"{v}-{g}-{n}" for v in ("calm", "cheerful", "curt") for g in (0, 1)
             for n in (1, 2)]
    for name in names:
        (tmp_path / "clips" / f"{name}.wav").write_bytes(tiny_wav())
    (tmp_path / "study.toml").write_text(TYPED, encoding="utf-8")
    study = load_study(tmp_path / "study.toml")
    s = SessionManager.for_study(SqliteStore(tmp_path / "data"), study).start("p1")
    st = s.state()
    for side in ("a", "b"):
        path, ctype = s.stimulus_file(st["pending"]["index"], side)
        v = st["pending"][side]["values"]
        assert ctype == "audio/wav"
        assert path.name == f"{v['voice']}-{int(v['gaze'])}-{v['steps']}.wav"
        assert path.stem in names
    # one of the twelve files missing is found when the study is loaded, naming the option
    (tmp_path / "clips" / "curt-1-2.wav").unlink()
    with pytest.raises(StudyFileError, match=r"gaze on, voice curt, steps 2.*missing"):
        load_study(tmp_path / "study.toml")
