"""``must_watch`` enforced by the server: the page reports each option watched to the end
(``POST .../watched``), the server records it with the pending query, and an answer
before both is a 409 ``not_watched`` naming what is missing, with nothing stored; on
every worker (the record is in the database), with a robot in the loop too, in the
terminal and in the pilot. On SQLite and PostgreSQL."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from uupl.elicit import SessionConfig, tasks
from uupl.elicit.display import Display, Stimulus
from uupl.elicit.robot import RobotClient, RobotSettings
from uupl.elicit.session import SessionManager
from uupl.elicit.store import Store
from uupl.elicit.study import Study

CONFIG = SessionConfig(queries=2, calibration="skip")
VIDEO = Display(stimulus=Stimulus(kind="video", src="clips/{index}.webm", must_watch=True))


def begin(client: Any, pid: str) -> tuple[str, dict[str, Any]]:
    status, st = client.post("/api/sessions", {"participant": pid})
    assert status == 200, st
    return str(st["token"]), st


def test_an_answer_waits_until_both_options_are_reported_watched(serve: Any,
                                                                 rows: Any) -> None:
    client = serve(tasks.builtin("tabletop"), CONFIG, display=VIDEO)
    token, st = begin(client, "w1")
    q = st["pending"]["index"]
    assert st["pending"]["watched"] == {"a": False, "b": False}
    answer = {"query": q, "choice": "a", "level": 2}
    before = rows()
    status, body = client.post(f"/api/sessions/{token}/answers", answer)
    assert status == 409 and body["error"]["code"] == "not_watched"
    assert "option A and B of query 0 was not reported as watched" in body["error"]["message"]
    assert rows() == before  # nothing stored

    status, got = client.post(f"/api/sessions/{token}/watched", {"query": q, "option": "a"})
    assert status == 200 and got == {"query": q, "option": "a",
                                     "watched": {"a": True, "b": False}}
    first = next(r for r in rows()["queries"] if r[1] == q)
    assert client.get(f"/api/sessions/{token}")[1]["pending"]["watched"] == {"a": True,
                                                                            "b": False}
    status, body = client.post(f"/api/sessions/{token}/answers", answer)
    assert status == 409 and "option B of query 0" in body["error"]["message"]
    # the same report again keeps the first time
    client.post(f"/api/sessions/{token}/watched", {"query": q, "option": "a"})
    assert next(r for r in rows()["queries"] if r[1] == q) == first
    # bad reports are refused, naming what is wrong, and change nothing
    mid = rows()
    for bad, code in (({"query": q, "option": "c"}, "bad_request"),
                      ({"query": 99, "option": "a"}, "query_not_asked"),
                      ({"query": "0", "option": "a"}, "bad_request")):
        status, body = client.post(f"/api/sessions/{token}/watched", bad)
        assert 400 <= status < 500 and body["error"]["code"] == code, (bad, body)
    assert rows() == mid

    client.post(f"/api/sessions/{token}/watched", {"query": q, "option": "b"})
    status, st = client.post(f"/api/sessions/{token}/answers", answer)
    assert status == 200 and st["answers"] == 1, st
    # the answer sent again (its reply lost) is accepted as before
    assert client.post(f"/api/sessions/{token}/answers", answer)[0] == 200
    assert st["pending"]["watched"] == {"a": False, "b": False}  # the next query
    assert client.post(f"/api/sessions/{token}/watched",
                       {"query": q, "option": "a"})[0] == 200  # after its answer: no-op


def test_without_must_watch_nothing_waits(serve: Any) -> None:
    client = serve(tasks.builtin("tabletop"), CONFIG)
    token, st = begin(client, "n1")
    assert "watched" not in st["pending"]
    status, body = client.post(f"/api/sessions/{token}/watched",
                               {"query": st["pending"]["index"], "option": "a"})
    assert status == 409 and body["error"]["code"] == "wrong_phase"
    status, _ = client.post(f"/api/sessions/{token}/answers",
                            {"query": st["pending"]["index"], "choice": "b", "level": 1})
    assert status == 200


def test_a_report_on_one_host_counts_on_the_other(two_hosts: Any) -> None:
    one, two = two_hosts(CONFIG, display=VIDEO)
    token, st = begin(one, "h1")
    q = st["pending"]["index"]
    one.post(f"/api/sessions/{token}/watched", {"query": q, "option": "a"})
    status, body = two.post(f"/api/sessions/{token}/answers",
                            {"query": q, "choice": "a", "level": 1})
    assert status == 409 and "option B" in body["error"]["message"]
    two.post(f"/api/sessions/{token}/watched", {"query": q, "option": "b"})
    status, st = one.post(f"/api/sessions/{token}/answers",
                          {"query": q, "choice": "a", "level": 1})
    assert status == 200 and st["answers"] == 1


def test_with_a_robot_an_answer_needs_both_performed_and_watched(serve: Any) -> None:
    """The robot's ``performed`` A/B and the page's ``watched`` A/B are both needed; the
    robot is waited for first; "show both again" asks the robot again and keeps what was
    watched; the robot's ``pending`` is the same as without ``must_watch``."""
    client = serve(tasks.builtin("tabletop"), CONFIG, display=VIDEO, robot=RobotSettings())
    bot = RobotClient(client.base, client.app.state.elicit.store.robot_token(), timeout=30)
    token, st = begin(client, "r1")
    q = st["pending"]["index"]
    answer = {"query": q, "choice": "b", "level": 3}
    for side in ("a", "b"):
        client.post(f"/api/sessions/{token}/watched", {"query": q, "option": side})
    status, body = client.post(f"/api/sessions/{token}/answers", answer)
    assert status == 409 and body["error"]["code"] == "robot_pending"
    [job] = bot.pending(wait=0)
    assert set(job) == {"session", "query", "a", "b", "performed", "replays", "late"}
    for side in ("a", "b"):
        bot.performed(job["session"], q, side)
    assert client.post(f"/api/sessions/{token}/replay", {"query": q})[0] == 200
    st = client.get(f"/api/sessions/{token}")[1]
    assert st["pending"]["robot"]["replays"] == 1 and not st["pending"]["robot"]["a"]
    assert st["pending"]["watched"] == {"a": True, "b": True}  # kept across the replay
    for side in ("a", "b"):
        bot.performed(job["session"], q, side)
    status, st = client.post(f"/api/sessions/{token}/answers", answer)
    assert status == 200 and st["answers"] == 1

    # the next query: performed by the robot, but not watched on the page
    token2, q2 = token, st["pending"]["index"]
    for side in ("a", "b"):
        bot.performed(job["session"], q2, side)
    status, body = client.post(f"/api/sessions/{token2}/answers",
                               {"query": q2, "choice": "a", "level": 1})
    assert status == 409 and body["error"]["code"] == "not_watched"


def test_the_terminal_asks_for_both_to_be_watched(store: Store, tmp_path: Path) -> None:
    """The terminal cannot see a file played: it prints the files, asks the person to
    watch both and press Enter, and records that as the page's reports are; then the
    answer."""
    from uupl.elicit.terminal import run_terminal

    (tmp_path / "clip.webm").write_bytes(b"\x1a\x45\xdf\xa3")  # named, never played
    display = Display(stimulus=Stimulus(kind="video", src="clip.webm", must_watch=True),
                      folder=tmp_path)
    study = Study(task=tasks.builtin("tabletop"), config=CONFIG, display=display)
    out = io.StringIO()
    code = run_terminal(SessionManager.for_study(store, study), participant="t1",
                        inp=io.StringIO("\na2\n\nb1\n"), out=out)
    assert code == 0, out.getvalue()
    assert out.getvalue().count("Watch (or listen to) both options to the end") == 2
    assert "[video: " in out.getvalue() and "clip.webm]" in out.getvalue()
    qs = store.queries("t1-1")
    assert [q.choice for q in qs] == ["a", "b"]
    assert all(q.watched_a_at and q.watched_b_at for q in qs)


def test_the_pilot_watches_both_options(tmp_path: Path) -> None:
    """``uupl pilot`` on a study whose options must be watched: each simulated person
    reports both options watched before answering, so the pilot runs through."""
    from uupl.elicit.pilot import run_pilot

    study = tmp_path / "study.toml"
    study.write_text('title = "W"\n[task]\nbuiltin = "delivery"\n[session]\nqueries = 3\n'
                     'calibration = "skip"\n[stimulus]\nkind = "trajectory"\n'
                     'must_watch = true\n', encoding="utf-8")
    result = run_pilot(study, 2, tmp_path / "pilot", quick=True, report=False,
                       outputs=False)
    from uupl.elicit.store import SqliteStore

    store = SqliteStore(tmp_path / "pilot")
    try:
        sessions = store.sessions()
        assert len(sessions) == 2 and all(r.phase == "done" for r in sessions), result
        qs = [q for r in sessions for q in store.queries(r.id)]
        assert qs and all(q.watched_a_at and q.watched_b_at for q in qs)
    finally:
        store.close()


def test_the_terminal_stops_on_a_missing_stimulus_file(store: Store, tmp_path: Path) -> None:
    """An option whose file is missing cannot be shown: the terminal says which option and
    file, and stops with 1 (answers kept; the same command tries again) instead of asking
    the same failing question again and again."""
    from uupl.elicit.terminal import run_terminal

    display = Display(stimulus=Stimulus(kind="video", src="clips/{index}.webm",
                                        must_watch=True), folder=tmp_path)
    study = Study(task=tasks.builtin("tabletop"), config=CONFIG, display=display)
    out = io.StringIO()
    code = run_terminal(SessionManager.for_study(store, study), participant="t2",
                        inp=io.StringIO(""), out=out)
    text = out.getvalue()
    assert code == 1, text
    assert "option A of query 1 cannot be shown" in text and "run the same command" in text
    assert text.count("cannot be shown") == 1
    assert [q.choice for q in store.queries("t2-1")] == [None]
