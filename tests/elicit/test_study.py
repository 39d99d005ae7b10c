"""Study files (``uupl serve --study study.toml``): every key read, every mistake named by
its key; the app built from the environment as ``uvicorn --factory`` builds it; a prefix
behind a reverse proxy."""

from __future__ import annotations

import json
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from uupl.elicit import SessionConfig, tasks
from uupl.elicit.app import create_app
from uupl.elicit.server import BackgroundServer
from uupl.elicit.study import StudyFileError, load_study

FULL = """title = "Chairs"
seed = 5
per_participant_seeds = false
show_map = true
enrollment = "links"
[task]
items = "items/chairs.csv"
features = "price,size"
[session]
queries = 12
calibration = "skip"
calibration_pairs = 10
allow_ties = true
randomize_sides = false
repeat_checks = [4, 8]
dominated_checks = [2]
monotone = {price = "lower"}
[text]
consent = "ok?"
instructions = "pick"
debrief = "thanks"
[completion]
code = "XYZ"
redirect = "https://example.org/done?cc={code}"
"""


def write(tmp_path: Path, text: str) -> Path:
    items = tmp_path / "items"
    items.mkdir(exist_ok=True)
    (items / "chairs.csv").write_text("model,price,size,colour\nA,10,1,red\nB,20,1,blue\n"
                                      "C,15,2,green\n")
    path = tmp_path / "study.toml"
    path.write_text(text)
    return path


def test_every_key_is_read(tmp_path: Path) -> None:
    s = load_study(write(tmp_path, FULL))
    assert (s.title, s.seed, s.per_participant_seeds, s.show_map, s.enrollment) == (
        "Chairs", 5, False, True, "links")
    assert s.task.kind == "items" and s.task.feature_names == ("price", "size")
    assert [it.name for it in s.task.items] == ["A", "B", "C"]  # `model` names the items
    assert s.config == SessionConfig(queries=12, calibration="skip", calibration_pairs=10,
                                     allow_ties=True, randomize_sides=False,
                                     repeat_checks=(4, 8), dominated_checks=(2,),
                                     monotone=(("price", "lower"),))
    assert (s.consent, s.instructions, s.debrief) == ("ok?", "pick", "thanks")
    assert s.completion() == {"code": "XYZ", "debrief": "thanks",
                              "redirect": "https://example.org/done?cc=XYZ"}
    assert "XYZ" not in json.dumps(s.public())
    empty = load_study(write(tmp_path, ""))  # every default
    assert empty.task.name == "thermal" and empty.enrollment == "open"
    assert empty.show_map is False and empty.completion() is None


@pytest.mark.parametrize(("text", "message"), [
    ("titel = 'x'", "unknown key 'titel'"),
    ("[session]\nquerys = 3", "unknown key 'session.querys'"),
    ("[task]\nbuiltn = 'thermal'", "unknown key 'task.builtn'"),
    ("seed = 'one'", "seed must be an integer"),
    ("seed = -1", "seed must be in 0..2^63-1"),
    ("show_map = 1", "show_map must be true or false"),
    ("[session]\nqueries = true", "session.queries must be an integer"),
    ("[session]\nqueries = 0", "[session]: queries must be in 1..10000"),
    ("[session]\nrepeat_checks = [1]", "repeat_checks must be distinct"),
    ("[session]\nthreshold = 'high'", "session.threshold must be a number"),
    ("[session]\ncalibration = 'maybe'", "calibration must be one of"),
    ("enrollment = 'everyone'", "enrollment must be one of open, links, prolific"),
    ("[task]\nbuiltin = 'kitchen'", "task.builtin must be 'thermal' or 'tabletop'"),
    ("[task]\nbuiltin = 'thermal'\nbounds = '0:1'", "give one of builtin, bounds, items"),
    ("[task]\nitems = 'missing.csv'", "cannot read the file"),
    ("[task]\nitems = 'items/chairs.csv'", "name the feature columns with --features"),
    ("[task]\nbounds = '1:0'", "lo < hi"),
    ("[completion]\nredirect = 'javascript:alert(1)'", "completion.redirect must be an http"),
    ("[text]\nconsent = 3", "text.consent must be a string"),
    ("[session]\ndominated_checks = [3]", "dominated_checks need monotone features"),
    ("[session]\ndominated_checks = [3]\nmonotone = {speed = 'higher'}",
     "monotone: no feature 'speed'"),
    ("[session]\nmonotone = ['price']", "session.monotone must be a table"),
    ("this is not toml", "not valid TOML"),
])
def test_mistakes_name_their_key(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(StudyFileError, match="study.toml") as info:
        load_study(write(tmp_path, text))
    assert message in str(info.value)


def test_a_missing_study_file(tmp_path: Path) -> None:
    with pytest.raises(StudyFileError, match="cannot read the study file"):
        load_study(tmp_path / "nope.toml")


def get(url: str, host: str = "127.0.0.1") -> tuple[int, Any]:
    req = urllib.request.Request(url, headers={"Host": host})
    with urllib.request.urlopen(req, timeout=30) as r:
        return r.status, json.loads(r.read())


def test_create_app_from_the_environment(tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """What ``uvicorn --factory uupl.elicit.app:create_app`` and each worker build."""
    study = write(tmp_path, "title = 'Env study'\n[task]\nbuiltin = 'tabletop'\n")
    monkeypatch.delenv("UUPL_SERVE_ARGS", raising=False)
    monkeypatch.setenv("UUPL_STUDY", str(study))
    monkeypatch.setenv("UUPL_DATA", str(tmp_path / "data"))
    monkeypatch.setenv("UUPL_ALLOWED_HOSTS", "study.example.org")
    app = create_app()
    with BackgroundServer(app) as server:
        status, cfg = get(server.url + "api/config", host="study.example.org")
        assert status == 200 and cfg["study"]["title"] == "Env study"
        assert cfg["task"]["name"] == "tabletop"
    assert (tmp_path / "data" / "uupl.sqlite3").is_file()
    monkeypatch.delenv("UUPL_STUDY")
    with pytest.raises(ValueError, match="UUPL_STUDY"):
        create_app()


def test_behind_a_proxy_under_a_prefix(tmp_path: Path) -> None:
    """uvicorn's ``root_path``: a proxy that keeps the prefix and one that strips it."""
    from uupl.elicit.store import SqliteStore
    from uupl.elicit.study import Study

    app = create_app(Study(task=tasks.builtin("thermal"), config=SessionConfig()),
                     SqliteStore(tmp_path / "d"))
    with BackgroundServer(app, root_path="/study") as server:
        base = server.url.rstrip("/")
        assert server.url.endswith("/study/")
        assert get(base + "/api/config")[0] == 200  # prefix kept
        assert get(base.removesuffix("/study") + "/api/config")[0] == 200  # prefix stripped
        page = urllib.request.urlopen(base + "/", timeout=30).read()
        assert b'api("GET", "api/config")' in page  # relative: resolves under the prefix
