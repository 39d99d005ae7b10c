"""The robot in the loop: a robot's controller with the study's robot token performs each
query's options before the participant may answer; a stand-in robot (the delivery
planner of ``examples/robot_client.py``) performs a whole session against the server,
on SQLite and on PostgreSQL."""

from __future__ import annotations

import importlib.util
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from uupl.elicit.robot import RobotClient, RobotClientError, RobotSettings
from uupl.elicit.session import SessionConfig

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "robot_client.py"


def example() -> Any:
    spec = importlib.util.spec_from_file_location("robot_client_example", EXAMPLE)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def start(serve: Any, **robot: Any) -> tuple[Any, RobotClient, dict[str, Any]]:
    client = serve(config=SessionConfig(queries=3, calibration="skip"),
                   robot=RobotSettings(**robot))
    token = client.app.state.elicit.store.robot_token()
    st = client.ready("/api/sessions", client.post("/api/sessions", {"participant": "r1"})[1])
    return client, RobotClient(client.base, token, timeout=30), st


def test_answers_wait_for_the_robot(serve: Any, rows: Any) -> None:
    client, bot, st = start(serve)
    token, q = st["token"], st["pending"]["index"]
    assert st["pending"]["robot"] == {"a": False, "b": False, "required": True,
                                      "late": False, "replays": 0}
    before = rows()
    status, body = client.post(f"/api/sessions/{token}/answers",
                               {"query": q, "choice": "a", "level": 1})
    assert status == 409 and body["error"]["code"] == "robot_pending"
    assert rows() == before
    # the robot token opens the robot routes, and nothing else
    with pytest.raises(RobotClientError, match="401"):
        RobotClient(client.base, "x" * 32).pending(0)
    admin = client.admin()
    assert client.get("/api/robot/pending", headers=admin)[0] == 401
    jobs = bot.pending(0)
    assert [(j["session"], j["query"]) for j in jobs] == [("r1-1", q)]
    assert len(jobs[0]["a"]["x"]) == 2 and jobs[0]["performed"] == {"a": False, "b": False}
    bot.performed("r1-1", q, "a")
    st = client.get(f"/api/sessions/{token}")[1]
    assert st["pending"]["robot"]["a"] and not st["pending"]["robot"]["b"]
    assert bot.pending(0)[0]["performed"] == {"a": True, "b": False}
    bot.performed("r1-1", q, "b")
    assert bot.pending(0) == []
    # shown again on request: the robot performs both once more
    st = client.post(f"/api/sessions/{token}/replay", {"query": q})[1]
    assert st["pending"]["robot"]["replays"] == 1 and not st["pending"]["robot"]["a"]
    assert [j["query"] for j in bot.pending(0)] == [q]
    for side in ("a", "b"):
        bot.performed("r1-1", q, side)
    status, st = client.post(f"/api/sessions/{token}/answers",
                             {"query": q, "choice": "a", "level": 1})
    assert status == 200
    with pytest.raises(RobotClientError, match="409"):
        bot.performed("r1-1", q, "a")  # answered: nothing to perform
    for bad in ({"option": "c"}, {}):
        assert client.post(f"/api/robot/sessions/r1-1/queries/{q}/performed", bad,
                           headers={"Authorization": f"Bearer {bot.token}"})[0] == 400
    assert client.get("/api/robot/pending?wait=99",
                      headers={"Authorization": f"Bearer {bot.token}"})[0] == 400


def test_a_late_robot_is_said(serve: Any) -> None:
    client, _, st = start(serve, timeout=1.0)
    time.sleep(1.2)
    st = client.get(f"/api/sessions/{st['token']}")[1]
    assert st["pending"]["robot"]["late"]


def test_a_stand_in_robot_performs_a_whole_session(serve: Any) -> None:
    client, bot, st = start(serve)
    token = st["token"]
    performed: list[tuple[int, str]] = []
    stop = threading.Event()
    demo = example()

    def perform(option: dict[str, Any], side: str, job: dict[str, Any]) -> None:
        path = demo.plan(option["x"])
        assert len(path["points"]) >= 1 and path["seconds"] >= 0
        performed.append((job["query"], side))
        if len(performed) == 1:
            raise ConnectionError("the robot disconnects after its first move")

    def robot_loop() -> None:
        while not stop.is_set():
            try:
                bot.run(perform, stop=stop.is_set, wait=1)
            except ConnectionError:
                continue  # restarted: what it performed before is skipped

    t = threading.Thread(target=robot_loop, daemon=True)
    t.start()
    try:
        deadline = time.monotonic() + 60
        while st["phase"] != "done":
            assert time.monotonic() < deadline, st
            r = st["pending"]["robot"]
            if not (r["a"] and r["b"]):
                time.sleep(0.1)
                st = client.get(f"/api/sessions/{token}")[1]
                continue
            st = client.ready(f"/api/sessions/{token}/answers", client.post(
                f"/api/sessions/{token}/answers",
                {"query": st["pending"]["index"], "choice": "b", "level": 2})[1])
    finally:
        stop.set()
        t.join(10)
    store = client.app.state.elicit.store
    queries = store.queries("r1-1")
    assert len(queries) == 3 and all(q.choice == "b" for q in queries)
    assert all(q.performed_a_at and q.performed_b_at for q in queries)
    assert all(q.performed_b_at <= q.answered_at for q in queries)  # type: ignore[operator]
    # the first move was lost with the disconnect and done again; every other once
    assert performed[0] == performed[1] and sorted(set(performed)) == sorted(
        {(q.idx, s) for q in queries for s in ("a", "b")})


def test_the_robot_gets_a_typed_options_values_hidden_ones_too(serve: Any) -> None:
    from uupl.elicit.display import Display, FeatureDisplay
    from uupl.elicit.tasks.space import space_task

    task = space_task([
        {"name": "speed", "type": "continuous", "lo": 0.2, "hi": 1.5, "unit": "m/s"},
        {"name": "gaze", "type": "binary", "labels": ["off", "on"]},
        {"name": "voice", "type": "categorical", "choices": ["calm", "cheerful", "curt"]},
    ])
    client = serve(task=task, config=SessionConfig(queries=2, calibration="skip"),
                   robot=RobotSettings(),
                   display=Display(features=(FeatureDisplay("voice", hidden=True),)))
    bot = RobotClient(client.base, client.app.state.elicit.store.robot_token(), timeout=30)
    st = client.ready("/api/sessions", client.post("/api/sessions", {"participant": "t1"})[1])
    page = st["pending"]["a"]
    assert "voice" not in page["values"] and page["x"][2] is None  # hidden from the page
    (job,) = bot.pending(0)
    for side in ("a", "b"):
        v = job[side]["values"]
        assert set(v) == {"speed", "gaze", "voice"}        # the robot performs all of it
        assert v["voice"] in ("calm", "cheerful", "curt") and isinstance(v["gaze"], bool)
        assert 0.2 <= v["speed"] <= 1.5
        assert job[side]["x"][2] == ("calm", "cheerful", "curt").index(v["voice"])


def test_a_replay_between_the_robot_check_and_the_commit_stores_no_answer(
        serve: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """Regression: the answer checked "the robot performed both" on a read, then stored
    in a separate statement; a "Show both again" landing in between (another host, say)
    left an answered query whose performances were reset, so the record said it was
    answered before the robot showed it. Now the check is part of the storing statement:
    the answer is a 409 ``robot_pending`` and the replay stands."""
    client, bot, st = start(serve)
    token, q = st["token"], st["pending"]["index"]
    for side in ("a", "b"):
        bot.performed("r1-1", q, side)
    store = client.app.state.elicit.store
    real = store.answer_query

    def replay_first(*args: Any, **kwargs: Any) -> Any:
        store.request_replay("r1-1", q)  # the other host's "Show both again"
        return real(*args, **kwargs)

    monkeypatch.setattr(store, "answer_query", replay_first)
    status, body = client.post(f"/api/sessions/{token}/answers",
                               {"query": q, "choice": "a", "level": 1})
    assert status == 409 and body["error"]["code"] == "robot_pending", body
    [row] = [r for r in store.queries("r1-1") if r.idx == q]
    assert row.choice is None and row.replays == 1
    assert row.performed_a_at is None and row.performed_b_at is None


def test_a_report_sent_twice_or_out_of_order(serve: Any) -> None:
    """Regression: a second report of an option (a retried request, a second robot)
    moved its time, so option A could be stored as performed after B; B before A was
    taken although the page said the robot was showing A. Now the first report's time is
    kept and B before A is a 409 ``robot_order`` that changes nothing."""
    client, bot, st = start(serve)
    q = st["pending"]["index"]
    store = client.app.state.elicit.store

    def row() -> Any:
        return next(r for r in store.queries("r1-1") if r.idx == q)

    with pytest.raises(RobotClientError, match="409.*option A"):
        bot.performed("r1-1", q, "b")
    assert row().performed_a_at is None and row().performed_b_at is None
    bot.performed("r1-1", q, "a")
    first = row().performed_a_at
    time.sleep(0.01)
    bot.performed("r1-1", q, "a")
    assert row().performed_a_at == first
    bot.performed("r1-1", q, "b")
    b_at = row().performed_b_at
    time.sleep(0.01)
    bot.performed("r1-1", q, "a")
    bot.performed("r1-1", q, "b")
    assert (row().performed_a_at, row().performed_b_at) == (first, b_at)
    assert first <= b_at  # type: ignore[operator]


def test_a_report_for_a_declined_session_is_refused(serve: Any) -> None:
    """Regression: a declined session keeps its pending query, and a robot's report of
    it was taken (200) although nothing will ever answer it. Now it is a 409, as for an
    answered query, and nothing is stored."""
    client = serve(config=SessionConfig(queries=3, calibration="skip"),
                   robot=RobotSettings(), consent="Do you agree?")
    bot = RobotClient(client.base, client.app.state.elicit.store.robot_token(), timeout=30)
    st = client.ready("/api/sessions", client.post("/api/sessions", {"participant": "r1"})[1])
    token, q = st["token"], st["pending"]["index"]
    assert client.post(f"/api/sessions/{token}/decline", {})[1]["phase"] == "declined"
    with pytest.raises(RobotClientError, match="409"):
        bot.performed("r1-1", q, "a")
    [row] = client.app.state.elicit.store.queries("r1-1")
    assert row.performed_a_at is None
    assert bot.pending(0) == []


def test_the_robot_waits_for_the_participants_consent(serve: Any) -> None:
    """Regression: the first query is prepared while the consent text is still on the
    page, and the robot was handed it and its reports were taken: the robot performed in
    front of a person who had not agreed, and the answer was then open at once. Now a
    session that needs consent gives the robot nothing until the participant agrees (a
    report before is a 409 ``consent_required``)."""
    client = serve(config=SessionConfig(queries=3, calibration="skip"),
                   robot=RobotSettings(), consent="Do you agree?")
    bot = RobotClient(client.base, client.app.state.elicit.store.robot_token(), timeout=30)
    st = client.ready("/api/sessions", client.post("/api/sessions", {"participant": "r1"})[1])
    token, q = st["token"], st["pending"]["index"]
    assert bot.pending(0) == []
    with pytest.raises(RobotClientError, match="409.*consent"):
        bot.performed("r1-1", q, "a")
    [row] = client.app.state.elicit.store.queries("r1-1")
    assert row.performed_a_at is None
    assert client.post(f"/api/sessions/{token}/consent", {})[0] == 200
    assert [(j["session"], j["query"]) for j in bot.pending(0)] == [("r1-1", q)]
    bot.performed("r1-1", q, "a")


def test_waiting_robot_requests_hold_no_worker_thread(serve: Any) -> None:
    """Regression: ``GET /api/robot/pending?wait=S`` slept in a worker thread of the
    server's pool (40), so 40 waiting requests (a controller that gives up on its
    requests early and asks again leaves them waiting on the server) stopped every
    participant's request until they ended. Now the wait is on the event loop."""
    client, bot, _ = start(serve)
    store = client.app.state.elicit.store
    status, st = client.post("/api/sessions", {"participant": "r2"})
    for job in bot.pending(0):  # nothing left to hand out: every poll waits
        for side in ("a", "b"):
            bot.performed(job["session"], job["query"], side)
    assert bot.pending(0) == []
    threads = [threading.Thread(target=lambda: RobotClient(
        client.base, store.robot_token(), timeout=30).pending(3.0)) for _ in range(45)]
    for t in threads:
        t.start()
    time.sleep(0.5)
    t0 = time.monotonic()
    assert client.get("/api/config")[0] == 200
    took = time.monotonic() - t0
    for t in threads:
        t.join(30)
    assert took < 1.5, took
