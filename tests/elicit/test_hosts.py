"""Two hosts on one database: two apps (each with its own repository, session cache and
locks, as two `uupl serve` processes behind a load balancer have), each served by
uvicorn, over SQLite (one folder) and PostgreSQL (one database). Requests to the two are
sent at once from threads, so the races are real: calibration answers against "finish
now", a calibration choice against another, an answer on one host against an answer on
the other. What must hold whatever the interleaving:

* a calibration answer that was acknowledged is in the stored levels (they are exactly
  ``uupl.calibrate`` of every stored answer), and one that was refused is not stored;
* a session is in one phase with the fields of that phase (never ``calibration`` with
  levels set), and only one calibration choice is ever acknowledged unless both asked
  for the same;
* the same request sent again is accepted, on either host; another answer is a 409.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

import uupl
from uupl.elicit import SessionConfig, tasks
from uupl.elicit.session import SCORE_RANGE


def at_once(*posts: tuple[Any, str, dict[str, Any]]) -> list[tuple[int, Any]]:
    """Sends the ``(client, path, body)`` POSTs from threads released together; their
    ``(status, body)`` in order."""
    barrier = threading.Barrier(len(posts))
    out: list[tuple[int, Any]] = [(0, None)] * len(posts)

    def run(k: int) -> None:
        client, path, body = posts[k]
        barrier.wait()
        out[k] = client.post(path, body)

    threads = [threading.Thread(target=run, args=(k,)) for k in range(len(posts))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    return out


def ready(client: Any, st: dict[str, Any]) -> dict[str, Any]:
    """The state once its next question is in hand (see the page's ``settle``)."""
    while st.get("preparing"):
        status, st = client.get(f"/api/sessions/{st['token']}?wait=10")
        assert status == 200, st
    return st


def expected_levels(store: Any, sid: str) -> list[float]:
    """``uupl.calibrate`` of every stored calibration answer, as the session computes it."""
    pairs = [p for p in store.calibration_pairs(sid) if p.level is not None]
    cal = uupl.calibrate([float(p.gap) for p in pairs], [int(p.level) for p in pairs],
                         SCORE_RANGE, kernel=tasks.builtin("tabletop").kernel(),
                         branch="rising")
    return [float(v) for v in cal.u]


@pytest.mark.parametrize("slow", [False, True])
def test_a_calibration_answer_racing_finish_on_another_host(
        two_hosts: Any, store: Any, monkeypatch: pytest.MonkeyPatch, slow: bool) -> None:
    """The issue's race: the answer to host A, "finish calibration now" to host B. With
    ``slow``, computing the levels takes 50 ms, so the answer lands while B computes."""
    if slow:
        real = uupl.calibrate

        def slow_calibrate(*args: Any, **kwargs: Any) -> Any:
            time.sleep(0.05)
            return real(*args, **kwargs)

        monkeypatch.setattr(uupl, "calibrate", slow_calibrate)
    a, b = two_hosts(SessionConfig(queries=3, calibration="run", calibration_pairs=10))
    outcomes = set()
    for trial in range(8):
        status, st = a.post("/api/sessions", {"participant": f"r{trial}"})
        assert status == 200 and st["phase"] == "calibration", st
        token, sid = st["token"], st["session"]
        base = f"/api/sessions/{token}"
        st = ready(a, a.post(base + "/calibration/answers",
                             {"index": st["pending"]["index"], "level": 2})[1])
        k = st["pending"]["index"]  # the pair the answer and the finish race over
        (sa, ra), (sb, rb) = at_once((a, base + "/calibration/answers",
                                      {"index": k, "level": 1}),
                                     (b, base + "/calibration/finish", {}))
        assert sb == 200, rb  # finishing with one answer in is always possible
        row = store.session(sid)
        pair = next(p for p in store.calibration_pairs(sid) if p.idx == k)
        assert row.phase == "learning" and row.calibration_mode == "run"
        if sa == 200:  # acknowledged: stored, and in the levels
            assert pair.level == 1
        else:  # refused: not stored, and said why
            assert sa == 409 and ra["error"]["code"] == "wrong_phase", ra
            assert pair.level is None
        outcomes.add(sa)
        assert row.levels == expected_levels(store, sid)
        # both hosts show the same state; the answer sent again is accepted only if it was
        st_a = ready(a, a.get(base)[1] | {"token": token})
        st_b = ready(b, b.get(base)[1] | {"token": token})
        assert st_a["pending"] == st_b["pending"] and st_a["pending"]["kind"] == "query"
        again = a.post(base + "/calibration/answers", {"index": k, "level": 1})[0]
        assert again == sa
    assert outcomes <= {200, 409}


def test_a_calibration_choice_racing_another_on_another_host(two_hosts: Any,
                                                             store: Any) -> None:
    """ "run" to host A, "skip" to host B, at once: one choice wins, the other is a 409,
    and the session is in the winner's phase with its fields; the same choice to both
    is acknowledged by both."""
    a, b = two_hosts(SessionConfig(queries=3, calibration_pairs=4))
    winners = []
    for trial in range(10):
        status, st = a.post("/api/sessions", {"participant": f"c{trial}"})
        assert status == 200 and st["phase"] == "calibration-choice"
        token, sid = st["token"], st["session"]
        base = f"/api/sessions/{token}/calibration"
        modes = ("run", "skip") if trial % 2 == 0 else ("skip", "run")
        (sa, ra), (sb, rb) = at_once((a, base, {"mode": modes[0]}),
                                     (b, base, {"mode": modes[1]}))
        assert sorted((sa, sb)) == [200, 409], (ra, rb)
        loser = rb if sa == 200 else ra
        assert loser["error"]["code"] == "wrong_phase"
        won = modes[0] if sa == 200 else modes[1]
        winners.append(won)
        row = store.session(sid)
        assert row.calibration_mode == won
        if won == "run":
            assert row.phase == "calibration" and row.levels is None
        else:
            assert row.phase == "learning" and row.levels is not None
            assert store.calibration_pairs(sid) == []
        # the winner's choice sent again, to either host, is accepted
        assert a.post(base, {"mode": won})[0] == b.post(base, {"mode": won})[0] == 200
    status, st = a.post("/api/sessions", {"participant": "same"})
    base = f"/api/sessions/{st['token']}/calibration"
    (sa, _), (sb, _) = at_once((a, base, {"mode": "skip"}), (b, base, {"mode": "skip"}))
    assert sa == sb == 200
    assert store.session(st["session"]).phase == "learning"


def test_answers_on_two_hosts(two_hosts: Any, store: Any) -> None:
    """One query answered differently on both hosts at once: one is stored; the same
    answer sent again to either host is accepted, the other refused. The next query is
    the same on both hosts, and each acknowledged answer is stored once."""
    a, b = two_hosts(SessionConfig(queries=4, calibration="skip"))
    status, st = a.post("/api/sessions", {"participant": "q1"})
    token, sid = st["token"], st["session"]
    ans = f"/api/sessions/{token}/answers"
    while st["phase"] == "learning":
        q = st["pending"]["index"]
        (sa, ra), (sb, rb) = at_once((a, ans, {"query": q, "choice": "a", "level": 1}),
                                     (b, ans, {"query": q, "choice": "b", "level": 1}))
        assert sorted((sa, sb)) == [200, 409], (ra, rb)
        stored = next(r for r in store.queries(sid) if r.idx == q).choice
        assert stored == ("a" if sa == 200 else "b")
        assert a.post(ans, {"query": q, "choice": stored, "level": 1})[0] == 200
        assert b.post(ans, {"query": q, "choice": stored, "level": 1})[0] == 200
        other = "b" if stored == "a" else "a"
        assert b.post(ans, {"query": q, "choice": other, "level": 1})[0] == 409
        st_a = ready(a, a.get(f"/api/sessions/{token}")[1] | {"token": token})
        st_b = ready(b, b.get(f"/api/sessions/{token}")[1] | {"token": token})
        assert st_a["pending"] == st_b["pending"] and st_a["phase"] == st_b["phase"]
        st = st_a
    answered = [r for r in store.queries(sid) if r.choice is not None]
    assert st["phase"] == "done" and len(answered) == 4
    assert len({r.idx for r in answered}) == 4


def test_consent_racing_a_decline_on_another_host(two_hosts: Any, store: Any) -> None:
    """ "I agree" to host A, "I do not agree" to host B, at once: one of them is
    acknowledged, the other is a 409, and the session is either consented or declined,
    never both (the consent after a decline was recorded, and the declined session then
    took answers)."""
    a, b = two_hosts(SessionConfig(queries=2, calibration="skip"), consent="Agree?")
    for trial in range(8):
        status, st = a.post("/api/sessions", {"participant": f"d{trial}"})
        assert status == 200, st
        token = st["token"]
        (sa, ra), (sb, rb) = at_once((a, f"/api/sessions/{token}/consent", {}),
                                     (b, f"/api/sessions/{token}/decline", {}))
        assert sorted((sa, sb)) == [200, 409], (ra, rb)
        row = store.session(st["session"])
        assert (row.phase == "declined") == (sb == 200), (sa, sb, row.phase)
        assert (row.consented_at is not None) == (sa == 200)


def test_a_questions_page_answered_on_two_hosts(two_hosts: Any, store: Any) -> None:
    """The same questions page answered differently on both hosts at once: one set of
    answers is stored, the other is a 409."""
    from uupl.elicit.plan import Condition, Design, Question

    design = Design((Condition("A"),), trials=1,
                    questions=(Question("age", "Your age", kind="number", when="start"),))
    a, b = two_hosts(SessionConfig(queries=2, calibration="skip"), design=design,
                     file_hash="h", version="1")
    for trial in range(6):
        status, st = a.post("/api/sessions", {"participant": f"p{trial}"})
        assert status == 200 and st["phase"] == "questions", st
        path = f"/api/sessions/{st['token']}/responses"
        (sa, ra), (sb, rb) = at_once((a, path, {"step": 0, "answers": {"age": 30}}),
                                     (b, path, {"step": 0, "answers": {"age": 40}}))
        assert sorted((sa, sb)) == [200, 409], (ra, rb)
        [stored] = store.responses(st["session"])
        assert stored.value == (30 if sa == 200 else 40)


def test_the_same_answer_on_two_hosts_at_once_is_stored_once(two_hosts: Any,
                                                             store: Any) -> None:
    """The same answer (a double click, a retried request) to both hosts at once: both
    are acknowledged, it is stored once, and the session asks the same next query on
    both."""
    a, b = two_hosts(SessionConfig(queries=3, calibration="skip"))
    status, st = a.post("/api/sessions", {"participant": "s1"})
    token, sid = st["token"], st["session"]
    ans = f"/api/sessions/{token}/answers"
    while st["phase"] == "learning":
        q = st["pending"]["index"]
        body = {"query": q, "choice": "b", "level": 2}
        (sa, ra), (sb, rb) = at_once((a, ans, body), (b, ans, body))
        assert sa == sb == 200, (ra, rb)
        assert [r.choice for r in store.queries(sid) if r.idx == q] == ["b"]
        st_a = ready(a, a.get(f"/api/sessions/{token}")[1] | {"token": token})
        st_b = ready(b, b.get(f"/api/sessions/{token}")[1] | {"token": token})
        assert st_a["pending"] == st_b["pending"] and st_a["phase"] == st_b["phase"]
        st = st_a
    assert st["phase"] == "done"
    assert sorted(r.idx for r in store.queries(sid)) == [0, 1, 2]


def test_an_answer_racing_a_replay_on_two_hosts(two_hosts: Any, store: Any) -> None:
    """A robot study: the answer to host A, "Show both again" to host B, at once. Either
    the answer is stored (the replay then changes nothing) or the replay is (the answer is
    a 409 ``robot_pending``); an answered query always has both options performed."""
    from uupl.elicit.robot import RobotSettings

    a, b = two_hosts(SessionConfig(queries=8, calibration="skip"), robot=RobotSettings())
    bot = {"Authorization": f"Bearer {store.robot_token()}"}
    status, st = a.post("/api/sessions", {"participant": "s1"})
    token, sid = st["token"], st["session"]
    while st["phase"] == "learning":
        q = st["pending"]["index"]
        for side in ("a", "b"):
            assert a.post(f"/api/robot/sessions/{sid}/queries/{q}/performed",
                          {"option": side}, headers=bot)[0] == 200
        (sa, ra), (sb, rb) = at_once(
            (a, f"/api/sessions/{token}/answers", {"query": q, "choice": "a", "level": 3}),
            (b, f"/api/sessions/{token}/replay", {"query": q}))
        [row] = [r for r in store.queries(sid) if r.idx == q]
        if sa == 200:
            assert row.choice == "a" and row.performed_a_at and row.performed_b_at, row
        else:
            assert sa == 409 and ra["error"]["code"] == "robot_pending", ra
            assert sb == 200 and row.choice is None and row.replays == 1, (rb, row)
            for side in ("a", "b"):
                a.post(f"/api/robot/sessions/{sid}/queries/{q}/performed",
                       {"option": side}, headers=bot)
            assert a.post(f"/api/sessions/{token}/answers",
                          {"query": q, "choice": "a", "level": 3})[0] == 200
        st = ready(a, a.get(f"/api/sessions/{token}")[1] | {"token": token})
    assert all(r.performed_a_at and r.performed_b_at for r in store.queries(sid))
