"""End to end in headless Chromium (Debian's ``chromium``, driven by Playwright for Python
at ``/usr/bin/chromium``; no browser download): calibrate (four pairs, then "finish
calibration now"), answer ten queries by clicking,
kill the server, start it again, finish with the keyboard; every answer is in the
database and the resumed query is the one that was pending.

Without Playwright or Chromium the test is skipped, unless ``UUPL_REQUIRE_BROWSER=1`` (what
``make test-python`` sets, so ``.ci/run`` never passes without it) or ``CI`` is set: then
it fails. Set ``UUPL_DOCS_SCREENSHOT=1`` to also write the screenshot to
``docs/elicit.png`` (the README's picture).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path(os.environ.get("UUPL_CHROMIUM", "/usr/bin/chromium"))
DOCS = Path(__file__).resolve().parents[2] / "docs"


def browser_required() -> bool:
    """Whether a missing browser fails the test instead of skipping it."""
    return os.environ.get("UUPL_REQUIRE_BROWSER") == "1" or bool(os.environ.get("CI"))


def need_browser() -> Any:
    """Playwright's sync API, or skip (fail when :func:`browser_required`)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
    if sync_playwright is None or not CHROMIUM.is_file():
        why = f"needs playwright (pip) and {CHROMIUM} (apt-get install chromium)"
        if browser_required():
            pytest.fail(why + " (UUPL_REQUIRE_BROWSER=1 or CI is set)")
        pytest.skip(why)
    return sync_playwright


class Server:
    """``uupl serve`` as a child process (so it can be killed for real)."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "uupl", "serve", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, start_new_session=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        m = re.search(r"(http://127\.0\.0\.1:(\d+)/)", line)
        if m is None:
            self.kill()
            raise AssertionError(f"uupl serve printed {line!r}")
        self.url, self.port = m.group(1), int(m.group(2))

    def kill(self) -> None:
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def launch(p: Any) -> Any:
    """Headless Chromium from Playwright's sync API ``p`` (Debian's binary, no download)."""
    return p.chromium.launch(executable_path=str(CHROMIUM), headless=True,
                             args=["--no-sandbox", "--disable-gpu"])


def choose(a: list[float], b: list[float]) -> tuple[str, int]:
    """The participant likes the table's corner near (2, 2)."""
    da = (a[0] - 2) ** 2 + (a[1] - 2) ** 2
    db = (b[0] - 2) ** 2 + (b[1] - 2) ** 2
    gap = abs(da - db)
    return ("a" if da < db else "b"), (1 if gap > 30 else 2 if gap > 10 else 3 if gap > 3 else 4)


def pending(page: Any) -> tuple[int, list[float], list[float]]:
    q = page.locator("#query")
    return (int(q.get_attribute("data-index")), json.loads(q.get_attribute("data-a")),
            json.loads(q.get_attribute("data-b")))


def wait_answers(page: Any, n: int) -> None:
    # a selector, not wait_for_function: that evaluates a string, which the page's
    # Content-Security-Policy (no 'unsafe-eval') rightly refuses
    page.wait_for_selector(f"#count[data-answers='{n}']", state="attached", timeout=30_000)


def watch(page: Any, errors: list[str]) -> None:
    """Collects the page's script errors and any Content-Security-Policy violation."""
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" and
            "Content Security Policy" in m.text else None)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def workers_of(server: Server) -> list[int]:
    """The pids of the uvicorn worker processes under ``uupl serve --workers N``."""
    pids = []
    for task in Path(f"/proc/{server.proc.pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            cmd = Path(f"/proc/{child}/cmdline").read_bytes()
            if b"spawn_main" in cmd:
                pids.append(int(child))
    return pids


STUDY = """title = "Table study"
seed = 3
show_map = true
[task]
builtin = "tabletop"
[session]
calibration_pairs = 5
queries = 14
[text]
consent = "I agree to take part in this test."
instructions = "Pick the point you like better."
debrief = "Thank you for taking part."
[completion]
code = "TESTCODE7"
redirect = "http://127.0.0.1:{port}/admin?cc={{code}}"
"""


def test_browser_session_survives_a_server_kill(tmp_path: Path) -> None:
    """Through uvicorn with two workers: consent, calibration, queries, a SIGKILL of one
    worker and then of the whole server, resume, finish, completion code and redirect."""
    sync_playwright = need_browser()
    data = tmp_path / "data"
    port = free_port()
    study = tmp_path / "study.toml"
    study.write_text(STUDY.format(port=port))
    args = ["--study", str(study), "--data", str(data), "--workers", "2"]
    server = Server([*args, "--port", str(port)])
    clicked: list[tuple[int, str, int]] = []
    shot = tmp_path / "elicit.png"
    start = time.monotonic()
    try:
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(viewport={"width": 1000, "height": 1180})
            page_errors: list[str] = []
            watch(page, page_errors)
            page.goto(server.url)
            page.fill("#participant", "e2e-01")
            page.click("#start-btn")
            page.wait_for_selector("#consent:not(.hidden)")
            assert "I agree to take part" in page.inner_text("#consent-text")
            assert "Pick the point" in page.inner_text("#instructions")
            assert re.search(r"[?&]s=[A-Za-z0-9_-]{32}", page.url)  # the personal link
            page.click("#consent-btn")
            page.wait_for_selector("#calchoice:not(.hidden)")
            assert page.is_hidden("#cal-reuse")  # a new participant has nothing to reuse
            page.click("#cal-run")
            for k in range(4):
                page.wait_for_selector(f"#calib[data-index='{k}']:not(.hidden)")
                a = float(page.inner_text("#score-a"))
                b = float(page.inner_text("#score-b"))
                gap = abs(a - b)
                level = 1 if gap > 50 else 2 if gap > 25 else 3 if gap > 8 else 4
                page.click(f"#cal-levels button[data-level='{level}']")
                page.click("#cal-send")  # a level is sent only when confirmed
            page.wait_for_selector("#calib[data-index='4']:not(.hidden)")
            assert page.inner_text("#cal-k") == "5 of 5"
            page.click("#cal-finish")  # four answers are enough: end the wizard early
            page.wait_for_selector("#query:not(.hidden)")
            # no ids or developer words reach the participant: the title and the page
            assert "e2e-01" not in page.inner_text("body")
            assert page.inner_text("#title") == "Table study"
            assert page.is_hidden("#choose-tie")  # no "no preference" without --allow-ties
            for k in range(10):
                idx, a, b = pending(page)
                assert idx == k
                choice, level = choose(a, b)
                other = "b" if choice == "a" else "a"
                page.click(f"#choose-{other}")  # a first pick can be changed before sending
                page.click(f"#levels button[data-level='{level}']")
                page.click(f"#choose-{choice}")
                assert page.is_enabled("#send")
                page.click("#send")
                wait_answers(page, k + 1)
                clicked.append((idx, choice, level))
                if k == 4:  # one worker dies: the other (or its restart) carries on
                    workers = workers_of(server)
                    assert len(workers) == 2, workers
                    os.kill(workers[0], signal.SIGKILL)
            page.wait_for_selector("#map[data-answers='10']", state="attached")
            page.screenshot(path=str(shot), full_page=True)
            before_kill = pending(page)

            server.kill()
            # an answer while the server is down is not acknowledged: the page says so
            page.click("#levels button[data-level='2']")
            page.click("#choose-a")
            page.click("#send")
            page.wait_for_selector("#error:not(.hidden)")
            assert page.get_attribute("#count", "data-answers") == "10"
            assert page.inner_text("#count").startswith("Page ")

            server = Server([*args, "--port", str(server.port)])
            page.reload()
            page.wait_for_selector("#query:not(.hidden)")
            assert pending(page) == before_kill  # the resumed query is the pending one
            assert page.is_hidden("#error")
            for k in range(10, 14):  # the rest with the keyboard shortcuts
                idx, a, b = pending(page)
                assert idx == k
                choice, level = choose(a, b)
                page.keyboard.press(str(level))
                page.keyboard.press(choice if k % 2 == 0
                                    else {"a": "ArrowLeft", "b": "ArrowRight"}[choice])
                page.keyboard.press("Enter")
                if k < 13:
                    wait_answers(page, k + 1)
                clicked.append((idx, choice, level))
            page.wait_for_selector("#done:not(.hidden)")
            assert "14 answers recorded" in page.inner_text("#done-text")
            assert page.inner_text("#code") == "TESTCODE7"
            assert "Thank you for taking part" in page.inner_text("#debrief")
            assert page.locator("a[href$='.json'], a[href$='.csv']").count() == 0
            page.wait_for_url("**/admin?cc=TESTCODE7", timeout=15_000)  # the redirect
            assert not page_errors, page_errors
            browser.close()
    finally:
        server.kill()
    elapsed = time.monotonic() - start

    c = sqlite3.connect(data / "uupl.sqlite3")
    stored = c.execute("SELECT idx, choice, level FROM queries WHERE session_id = 'e2e-01-1' "
                       "AND choice IS NOT NULL ORDER BY idx").fetchall()
    resumed = c.execute("SELECT za_json, zb_json, shown_at FROM queries WHERE session_id = "
                        "'e2e-01-1' AND idx = 10").fetchone()
    n_cal = c.execute("SELECT COUNT(*) FROM calibration_pairs WHERE session_id = 'e2e-01-1' "
                      "AND level IS NOT NULL").fetchone()[0]
    n_rows = c.execute("SELECT COUNT(*) FROM queries WHERE session_id = 'e2e-01-1'"
                       ).fetchone()[0]
    phase = c.execute("SELECT phase FROM sessions WHERE id = 'e2e-01-1'").fetchone()[0]
    c.close()
    assert stored == clicked  # every click, in order, nothing else
    assert (json.loads(resumed[0]), json.loads(resumed[1])) == (before_kill[1], before_kill[2])
    assert n_cal == 4 and n_rows == 14 and phase == "done"
    deadline = time.monotonic() + 30  # written after the last answer's acknowledgement
    while not (data / "sessions" / "e2e-01-1" / "learned.png").is_file():
        assert time.monotonic() < deadline, "the output files were not written"
        time.sleep(0.1)
    assert shot.read_bytes()[:4] == b"\x89PNG"
    if os.environ.get("UUPL_DOCS_SCREENSHOT"):
        shutil.copy(shot, DOCS / "elicit.png")
    assert elapsed < 120, f"the browser test took {elapsed:.0f} s"


def test_browser_admin_page(tmp_path: Path) -> None:
    """The researcher's page: refused without the token, then the sessions with their
    progress and links, new links, and study.csv downloaded through the page."""
    sync_playwright = need_browser()
    data = tmp_path / "data"
    server = Server(["--task", "thermal", "--data", str(data), "--calibration", "skip",
                     "--queries", "2", "--port", "0"])
    try:
        assert server.proc.stdout is not None
        admin_line = server.proc.stdout.readline()
        m = re.search(r"admin page (\S+#token=([A-Za-z0-9_-]{32}))", admin_line)
        assert m is not None, admin_line
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(accept_downloads=True)
            page_errors: list[str] = []
            watch(page, page_errors)
            page.goto(server.url)  # one participant answers one query
            page.fill("#participant", "adm-01")
            page.click("#start-btn")
            page.wait_for_selector("#query:not(.hidden)")
            page.click("#choose-a")
            page.click("#levels button[data-level='1']")
            page.click("#send")
            wait_answers(page, 1)
            page.goto(server.url + "admin")
            page.fill("#token", "not-the-token")
            page.click("#login-btn")
            page.wait_for_selector("#error:not(.hidden)")
            assert "admin token" in page.inner_text("#error")
            page = browser.new_page(accept_downloads=True)  # the printed link, fresh
            watch(page, page_errors)
            page.goto(m.group(1))
            page.wait_for_selector("#study:not(.hidden)")
            assert "#token" not in page.url  # the token leaves the address bar
            table = page.inner_text("#sessions")
            assert "adm-01-1" in table and "learning" in table
            page.fill("#n", "2")
            page.fill("#prefix", "w")
            page.click("#make")
            page.wait_for_selector("#links:not(.hidden)")
            links = page.inner_text("#links-text").splitlines()
            assert links[0] == "participant,session,link" and len(links) == 3
            assert links[1].startswith("w001,w001-1,") and "?s=" in links[1]
            with page.expect_download() as info:
                page.click("#csv")
            csv_text = Path(info.value.path()).read_text()
            assert csv_text.startswith("session,participant,")
            assert "adm-01-1" in csv_text and "w002-1" in csv_text
            assert not page_errors, page_errors
            browser.close()
    finally:
        server.kill()


def test_browser_no_preference_with_allow_ties(tmp_path: Path) -> None:
    sync_playwright = need_browser()
    data = tmp_path / "data"
    server = Server(["--task", "thermal", "--data", str(data), "--calibration", "skip",
                     "--queries", "3", "--allow-ties", "--port", "0"])
    try:
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page()
            page_errors: list[str] = []
            watch(page, page_errors)
            page.goto(server.url)
            page.fill("#participant", "tie-01")
            page.click("#start-btn")
            page.wait_for_selector("#query:not(.hidden)")
            assert page.is_visible("#choose-tie")
            page.click("#choose-tie")  # a click on the button
            page.click("#levels button[data-level='3']")
            page.click("#send")
            wait_answers(page, 1)
            page.keyboard.press("n")  # and the keyboard shortcut
            page.keyboard.press("1")
            page.keyboard.press("Enter")
            wait_answers(page, 2)
            page.click("#choose-a")
            page.click("#levels button[data-level='2']")
            page.click("#send")
            page.wait_for_selector("#done:not(.hidden)")
            assert not page_errors, page_errors
            browser.close()
    finally:
        server.kill()
    c = sqlite3.connect(data / "uupl.sqlite3")
    stored = c.execute("SELECT choice, level FROM queries ORDER BY idx").fetchall()
    c.close()
    assert stored == [("tie", 3), ("tie", 1), ("a", 2)]


@pytest.mark.parametrize(("env", "outcome"), [
    ({}, pytest.skip.Exception),
    ({"UUPL_REQUIRE_BROWSER": "0"}, pytest.skip.Exception),
    ({"UUPL_REQUIRE_BROWSER": "1"}, pytest.fail.Exception),
    ({"CI": "true"}, pytest.fail.Exception),
])
def test_a_missing_browser_fails_when_it_is_required(monkeypatch: pytest.MonkeyPatch,
                                                     tmp_path: Path, env: dict[str, str],
                                                     outcome: type[BaseException]) -> None:
    monkeypatch.delenv("UUPL_REQUIRE_BROWSER", raising=False)
    monkeypatch.delenv("CI", raising=False)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    monkeypatch.setitem(globals(), "CHROMIUM", tmp_path / "no-chromium")
    with pytest.raises((pytest.skip.Exception, pytest.fail.Exception),
                       match="needs playwright") as info:
        need_browser()
    assert info.type is outcome


def test_browser_waits_for_a_question_still_being_prepared(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every answer acknowledged before its next question is ready (no wait for it, and
    preparing it slowed to 0.5 s): the page says the answer is saved, fetches the next
    question, and the session ends as usual with every answer stored once."""
    sync_playwright = need_browser()
    from uupl.elicit import ElicitationSession, SessionConfig, tasks
    from uupl.elicit import app as app_module
    from uupl.elicit.server import BackgroundServer
    from uupl.elicit.store import SqliteStore
    from uupl.elicit.study import Study

    monkeypatch.setattr(app_module, "PREPARE_WAIT", 0.0)
    real = ElicitationSession.prepare

    def slow(self: ElicitationSession) -> dict[str, Any]:
        time.sleep(0.5)
        return real(self)

    monkeypatch.setattr(ElicitationSession, "prepare", slow)
    store = SqliteStore(tmp_path / "d")
    study = Study(task=tasks.builtin("thermal"),
                  config=SessionConfig(queries=3, calibration="skip"))
    with BackgroundServer(app_module.create_app(study, store)) as server, \
            sync_playwright() as p:
        browser = launch(p)
        page = browser.new_page()
        page_errors: list[str] = []
        watch(page, page_errors)
        page.goto(server.url)
        page.fill("#participant", "prep-01")
        page.click("#start-btn")
        page.wait_for_selector("#query:not(.hidden)")
        saw_note = 0
        for k in range(3):
            page.click("#choose-a")
            page.click("#levels button[data-level='2']")
            page.click("#send")
            page.wait_for_selector("#note:not(.hidden)", timeout=5_000)
            saw_note += "answer is saved" in page.inner_text("#note")
            if k < 2:
                wait_answers(page, k + 1)
                page.wait_for_selector(f"#query[data-index='{k + 1}']:not(.hidden)")
        page.wait_for_selector("#done:not(.hidden)")
        assert page.is_hidden("#note") and page.is_hidden("#error")
        assert saw_note == 3 and not page_errors, page_errors
        browser.close()
    stored = [(q.idx, q.choice, q.level) for q in store.queries("prep-01-1")]
    assert stored == [(0, "a", 2), (1, "a", 2), (2, "a", 2)]


ITEMS = "name,speed,gaze\nslow,0.3,0\nmid,0.8,1\nfast,1.4,0\n"


def tiny_wav(seconds: float) -> bytes:
    """A silent mono WAV clip."""
    import io
    import wave

    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(8000)
        w.writeframes(b"\x00\x00" * int(8000 * seconds))
    return buf.getvalue()


# A participant through a study of two conditions with ratings.
# A participant in headless Chromium through a study of two conditions with ratings: a
# start question, calibration, a choice-only trial (no confidence buttons) and a trial
# with levels, each followed by a 1-10 rating beside the learned function, and an end
# question. The options are robot behaviours with an audio stimulus that must be played to
# the end before answering, a feature with value labels and one with a unit. Every answer
# and rating is checked in the database.

CONDITIONS_STUDY = """
title = "Robot approach"
[task]
items = "items.csv"
features = "speed,gaze"
[session]
queries = 2
[[conditions]]
name = "NU"
answers = "binary"
[[conditions]]
name = "CU"
[calibration]
pairs = 2
min = 1
[[features]]
name = "speed"
unit = "m/s"
digits = 1
[[features]]
name = "gaze"
labels = ["off", "on"]
[stimulus]
kind = "audio"
src = "clips/{item}.wav"
must_watch = true
[[questions]]
id = "age"
text = "How old are you?"
kind = "number"
when = "start"
integer = true
min = 18
max = 99
[[questions]]
id = "rating"
text = "How well did the robot learn what you want?"
labels = ["not at all", "perfectly"]
when = "after_trial"
show = "learned"
[[questions]]
id = "comment"
text = "Anything else?"
kind = "text"
when = "end"
required = false
"""



def test_a_participant_through_two_conditions_with_ratings(tmp_path: Path) -> None:
    sync_playwright = need_browser()
    (tmp_path / "items.csv").write_text(ITEMS, encoding="utf-8")
    (tmp_path / "clips").mkdir()
    for name in ("slow", "mid", "fast"):
        (tmp_path / "clips" / f"{name}.wav").write_bytes(tiny_wav(0.1))
    (tmp_path / "study.toml").write_text(CONDITIONS_STUDY, encoding="utf-8")
    data = tmp_path / "data"
    server = Server(["--study", str(tmp_path / "study.toml"), "--data", str(data),
                     "--port", "0"])
    errors: list[str] = []
    ratings = iter([3, 8])
    try:
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page()
            watch(page, errors)
            page.goto(server.url)
            assert page.inner_text("#title") == "Robot approach"
            page.fill("#participant", "b1")
            page.click("#start-btn")
            pages = 0
            while True:
                page.wait_for_selector("body[data-phase]")
                phase = page.get_attribute("body", "data-phase")
                if phase == "done":
                    break
                pages += 1
                assert pages < 40, "the study did not end"
                if phase == "questions":
                    page.wait_for_selector("#questions:not(.hidden)")
                    step = page.get_attribute("#qform", "data-step")
                    kinds = page.eval_on_selector_all(
                        "#qform fieldset", "fs => fs.map(f => f.dataset.kind)")
                    if kinds == ["number"]:
                        page.click("#q-send")  # required, left blank: refused by the page
                        page.wait_for_selector("#error:not(.hidden)")
                        page.fill("#qform input[type=number]", "34")
                    elif kinds == ["scale"]:
                        assert page.is_visible("#learned")  # the learned function beside it
                        page.check(f"#qform input[value='{next(ratings)}']")
                    else:
                        page.fill("#qform textarea", "Fine, thanks")
                    page.click("#q-send")
                    page.wait_for_selector(f"body:not([data-phase='questions']), "
                                           f"#qform:not([data-step='{step}'])",
                                           state="attached")
                elif phase == "calibration":
                    page.wait_for_selector("#calib:not(.hidden)")
                    k = page.get_attribute("#calib", "data-index")
                    page.click("#cal-levels button[data-level='2']")
                    page.click("#cal-send")
                    page.wait_for_selector(f"body:not([data-phase='calibration']), "
                                           f"#calib:not([data-index='{k}'])", state="attached")
                else:
                    page.wait_for_selector("#query:not(.hidden)")
                    q = page.get_attribute("#query", "data-index")
                    text = page.inner_text("#query")
                    assert "m/s" in text and ("on" in text or "off" in text)
                    binary = page.is_hidden("#confidence")
                    page.click("#choose-a")
                    if not binary:
                        page.click("#levels button[data-level='1']")
                    assert page.is_disabled("#send")  # not played yet
                    for side in ("a", "b"):
                        page.eval_on_selector(f"#opt-{side} audio", "m => m.play()")
                    page.wait_for_selector("#send:not([disabled])", timeout=20_000)
                    page.click("#send")
                    page.wait_for_selector(f"body:not([data-phase='learning']), "
                                           f"#query:not([data-index='{q}'])", state="attached")
            assert "b1" not in page.inner_text("body")
            browser.close()
    finally:
        server.kill()
    assert errors == []
    c = sqlite3.connect(data / "uupl.sqlite3")
    sid = c.execute("SELECT id FROM sessions").fetchone()[0]
    trials = c.execute("SELECT trial, condition_name, finished_at IS NOT NULL FROM trials "
                       "WHERE session_id = ? ORDER BY trial", (sid,)).fetchall()
    assert sorted(t[1] for t in trials) == ["CU", "NU"] and all(t[2] for t in trials)
    levels = dict(c.execute("SELECT t.condition_name, MAX(q.level) FROM queries q JOIN "
                            "trials t ON t.session_id = q.session_id AND t.trial = q.trial "
                            "GROUP BY t.condition_name").fetchall())
    assert levels == {"NU": None, "CU": 1}
    responses = c.execute("SELECT question, value_json FROM responses WHERE session_id = ? "
                          "ORDER BY step", (sid,)).fetchall()
    assert responses == [("age", "34"), ("rating", "3"), ("rating", "8"),
                         ("comment", '"Fine, thanks"')]
    assert c.execute("SELECT phase FROM sessions").fetchone()[0] == "done"


# A participant in headless Chromium through a study whose options are videos that must be
# watched: both clips played to the end before the answer can be sent (the button stays
# disabled and Enter sends nothing), each reported to the server as it ends (which
# refuses an answer before both), then the answer is stored as clicked. The options
# have a typed binary feature (gaze, shown by its labels) and a continuous one with a unit;
# the clip shown is the option's gaze clip. The clip is tests/elicit/data/clip.webm (1 s of
# VP8; tests/elicit/data/README.md says how it was made).

CLIP = Path(__file__).resolve().parent / "data" / "clip.webm"

VIDEO_STUDY = """
title = "Robot approach (video)"
[session]
queries = 2
calibration = "skip"
[[features]]
name = "speed"
type = "continuous"
lo = 0.2
hi = 1.5
unit = "m/s"
digits = 1
[[features]]
name = "gaze"
type = "binary"
labels = ["looks away", "looks at you"]
[stimulus]
kind = "video"
src = "clips/gaze{gaze:.0f}.webm"
must_watch = true
"""


def media_ended(page: Any, side: str) -> bool:
    return bool(page.eval_on_selector(f"#opt-{side} video", "m => m.ended"))


def watched_at(data: Path, idx: int) -> tuple[str | None, str | None]:
    """When the server recorded query ``idx``'s options watched (the page's reports)."""
    c = sqlite3.connect(data / "uupl.sqlite3")
    try:
        row = c.execute("SELECT watched_a_at, watched_b_at FROM queries WHERE idx = ?",
                        (idx,)).fetchone()
    finally:
        c.close()
    return (None, None) if row is None else (row[0], row[1])


def test_both_videos_must_be_watched_before_the_answer(tmp_path: Path) -> None:
    sync_playwright = need_browser()
    (tmp_path / "clips").mkdir()
    for gaze in (0, 1):
        shutil.copy(CLIP, tmp_path / "clips" / f"gaze{gaze}.webm")
    (tmp_path / "study.toml").write_text(VIDEO_STUDY, encoding="utf-8")
    data = tmp_path / "data"
    server = Server(["--study", str(tmp_path / "study.toml"), "--data", str(data),
                     "--port", "0"])
    errors: list[str] = []
    clicked: list[tuple[int, str, int]] = []
    shown: list[tuple[int, str, bool]] = []
    try:
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page()
            watch(page, errors)
            page.goto(server.url)
            page.fill("#participant", "v1")
            page.click("#start-btn")
            for k, (choice, level) in enumerate((("b", 2), ("a", 1))):
                page.wait_for_selector(f"#query[data-index='{k}']:not(.hidden)")
                for side in ("a", "b"):
                    assert page.is_visible(f"#opt-{side} video")
                    assert page.locator(f"#opt-{side} button.replay").count() == 1
                for side in ("a", "b"):  # the binary feature by its label, the clip by it
                    text = page.inner_text(f"#opt-{side}")
                    gaze = "looks at you" in text
                    assert "m/s" in text and (gaze or "looks away" in text)
                    src = page.get_attribute(f"#opt-{side} video", "src") or ""
                    assert src.endswith(f"/{k}/{side}")
                    shown.append((k, side, gaze))
                page.click(f"#choose-{choice}")
                page.click(f"#levels button[data-level='{level}']")
                assert page.is_disabled("#send")  # neither clip played yet
                assert "Watch both options" in page.inner_text("#pick-text")
                page.keyboard.press("Enter")  # the shortcut sends nothing either
                page.eval_on_selector("#opt-a video", "m => m.play()")
                page.wait_for_selector("#opt-a video", state="attached")
                deadline = time.monotonic() + 15
                while not media_ended(page, "a"):
                    assert time.monotonic() < deadline, "video A never ended"
                    time.sleep(0.05)
                assert page.is_disabled("#send")  # A alone is not enough
                assert page.get_attribute("#count", "data-answers") == str(k)
                # the page reported A watched, and the server recorded it (B not yet)
                deadline = time.monotonic() + 15
                while watched_at(data, k) == (None, None):
                    assert time.monotonic() < deadline, "watched A never reported"
                    time.sleep(0.05)
                a_at, b_at = watched_at(data, k)
                assert a_at is not None and b_at is None
                page.eval_on_selector("#opt-b video", "m => m.play()")
                page.wait_for_selector("#send:not([disabled])", timeout=15_000)
                assert media_ended(page, "b")
                page.click("#send")
                clicked.append((k, choice, level))
                if k == 0:
                    wait_answers(page, 1)
            page.wait_for_selector("#done:not(.hidden)")
            assert "v1" not in page.inner_text("body")
            browser.close()
    finally:
        server.kill()
    assert errors == []
    c = sqlite3.connect(data / "uupl.sqlite3")
    stored = c.execute("SELECT idx, choice, level FROM queries WHERE choice IS NOT NULL "
                       "ORDER BY idx").fetchall()
    options = c.execute("SELECT idx, za_json, zb_json FROM queries ORDER BY idx").fetchall()
    c.close()
    assert stored == clicked  # each answer once, as clicked after both clips ended
    # the server recorded both options of each answered query as watched
    assert all(None not in watched_at(data, k) for k, _, _ in clicked)
    # the page showed each option's own gaze, and the model asked only 0 or 1
    gazes = {(k, side): json.loads(z)[1] for k, za, zb in options
             for side, z in (("a", za), ("b", zb))}
    assert set(gazes.values()) <= {0.0, 1.0}
    assert shown == [(k, side, gazes[(k, side)] == 1.0) for k, side, _ in shown]


# The delivery robot's behaviours shown as their planned trajectories (kind "trajectory"):
# the page draws the server's SVG, with the feature table hidden and the avoidance weight
# hidden too, and the answer waits until both cups have arrived.

TRAJECTORY_STUDY = """
title = "Delivery"
[task]
bounds = "0:30,0.2:0.3"
names = "avoidance,speed"
[session]
queries = 1
calibration = "skip"
[[features]]
name = "avoidance"
hidden = true
[stimulus]
kind = "trajectory"
must_watch = true
features = false
objects = [{name = "laptop", x = 0.0, y = 0.2, radius = 0.5}]
start = [-1.0, -1.0]
goal = [1.0, 1.0]
"""


def test_trajectories_are_drawn_and_watched_before_the_answer(tmp_path: Path) -> None:
    sync_playwright = need_browser()
    (tmp_path / "study.toml").write_text(TRAJECTORY_STUDY, encoding="utf-8")
    data = tmp_path / "data"
    server = Server(["--study", str(tmp_path / "study.toml"), "--data", str(data),
                     "--port", "0"])
    errors: list[str] = []
    try:
        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page()
            watch(page, errors)
            page.goto(server.url)
            page.fill("#participant", "t1")
            page.click("#start-btn")
            page.wait_for_selector("#query[data-index='0']:not(.hidden)")
            for side in ("a", "b"):
                assert page.is_visible(f"#opt-{side} svg.trajectory")
                assert page.locator(f"#opt-{side} table").count() == 0  # features = false
                assert "laptop" in page.inner_text(f"#opt-{side}")
            _, a, b = pending(page)
            assert a[0] is None and b[0] is None  # the hidden weight stays on the server
            assert page.is_hidden("#tablepic")
            page.click("#choose-a")
            page.click("#levels button[data-level='3']")
            assert page.is_disabled("#send")  # the cups are still on their way
            page.wait_for_selector("#send:not([disabled])", timeout=15_000)
            page.click("#opt-a button.replay")  # plays again; the answer stays possible
            assert page.is_enabled("#send")
            page.click("#send")
            page.wait_for_selector("#done:not(.hidden)")
            browser.close()
    finally:
        server.kill()
    assert errors == []
    c = sqlite3.connect(data / "uupl.sqlite3")
    stored = c.execute("SELECT choice, level FROM queries").fetchall()
    c.close()
    assert stored == [("a", 3)]
