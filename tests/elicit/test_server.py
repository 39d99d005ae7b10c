"""The web API on uvicorn, over SQLite and PostgreSQL: the happy path, every bad input (4xx
JSON, nothing changed), tokens, HTTP edge cases, forgery, and participants at once."""

from __future__ import annotations

import json
import math
import re
import socket
import struct
import threading
import time
from importlib import resources
from typing import Any
from urllib.parse import urlsplit

import pytest

from uupl.elicit import ElicitationSession, SessionConfig, tasks
from uupl.elicit import server as server_module
from uupl.elicit.app import host_name, is_loopback


def start(client: Any, participant: str = "p1") -> dict[str, Any]:
    status, st = client.post("/api/sessions", {"participant": participant})
    assert status == 200 and st["phase"] == "calibration-choice", st
    assert re.fullmatch(r"[A-Za-z0-9_-]{32}", st["token"])
    return st  # type: ignore[no-any-return]


def to_learning(client: Any, participant: str = "p1", mode: str = "skip") -> dict[str, Any]:
    """A new session past the calibration choice; its state, with its ``token``."""
    st = start(client, participant)
    token = st["token"]
    status, st = client.post(f"/api/sessions/{token}/calibration", {"mode": mode})
    assert status == 200, st
    return {**st, "token": token}


def expect_error(client: Any, method: str, path: str, body: Any, status: int,
                 code: str, rows: Any, headers: dict[str, str] | None = None) -> str:
    """Sends a bad request; checks the status, the JSON error and that nothing changed."""
    before = rows()
    got, data = client.call(method, path, body, headers=headers)
    assert got == status, (path, body, data)
    assert data["error"]["code"] == code, data
    assert data["error"]["message"]
    assert rows() == before, "a rejected request changed the records"
    return str(data["error"]["message"])


def test_page_and_config_are_served(serve: Any) -> None:
    client = serve()
    status, body, ctype = client.raw("GET", "/")
    assert status == 200 and ctype.startswith("text/html")
    assert b"<script>" in body and b"://" not in body  # self-contained: no CDN, no outside URL
    assert b'"/api/' not in body and b"`/api/" not in body  # relative: works under a prefix
    assert (resources.files("uupl.elicit") / "static" / "index.html").is_file()
    status, body, ctype = client.raw("GET", "/admin")
    assert status == 200 and ctype.startswith("text/html") and b"admin token" in body
    status, cfg = client.get("/api/config")
    assert status == 200
    assert cfg["task"]["name"] == "tabletop" and cfg["task"]["dim"] == 2
    assert cfg["levels"]["1"] == "very confident" and cfg["levels"]["4"] == "very uncertain"
    assert cfg["show_map"] is False and cfg["study"]["enrollment"] == "open"


def test_session_flow_over_http(serve: Any, person: Any, store: Any) -> None:
    client = serve(show_map=True)
    st = to_learning(client, mode="run")
    token, sid = st["token"], st["session"]
    assert st["phase"] == "calibration" and st["pending"]["kind"] == "calibration"
    while st["phase"] == "calibration":
        p = st["pending"]
        status, st = client.post(f"/api/sessions/{token}/calibration/answers", {
            "index": p["index"], "level": person.calibration_level(p["score_a"], p["score_b"])})
        assert status == 200, st
    assert st["calibration"]["answered"] == 3 and len(st["calibration"]["levels"]) == 4
    task = tasks.builtin("tabletop")
    while st["phase"] == "learning":
        q = st["pending"]
        choice, level = person.choose(task, q["a"]["x"], q["b"]["x"])
        status, st = client.post(f"/api/sessions/{token}/answers",
                                 {"query": q["index"], "choice": choice, "level": level})
        assert status == 200, st
        status, m = client.get(f"/api/sessions/{token}/map")
        assert status == 200 and m["kind"] == "heatmap" and m["answers"] == st["answers"]
    assert st["phase"] == "done" and st["answers"] == 6
    assert set(st["result"]["best"]["features"]) == {"x", "y"}
    assert "files" not in st  # the researcher's files are not the participant's
    # the files are written after the last answer was acknowledged
    deadline = time.monotonic() + 30
    while len(store.file_names(sid)) < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    admin = client.admin()
    for name in ("model.json", "answers.csv", "calibration.csv", "learned.png", "result.json"):
        status, body, ctype = client.raw("GET", f"/api/admin/sessions/{sid}/files/{name}",
                                         headers=admin)
        assert status == 200 and body, name
    status, body, _ = client.raw("GET", f"/api/admin/sessions/{sid}/files/learned.png",
                                 headers=admin)
    assert body[:8] == b"\x89PNG\r\n\x1a\n"
    model = json.loads(client.raw("GET", f"/api/admin/sessions/{sid}/files/model.json",
                                  headers=admin)[1])
    assert model["format"] == "uupl-model" and len(model["comparisons"]) == 6


def test_a_session_opens_only_with_its_token(serve: Any, person: Any, rows: Any) -> None:
    client = serve()
    mine, theirs = to_learning(client, "alice"), to_learning(client, "bob")
    for path in (f"/api/sessions/{mine['session']}", "/api/sessions/bob-1",
                 "/api/sessions/" + "A" * 32, "/api/sessions/" + mine["token"][:-1]):
        expect_error(client, "GET", path, None, 404, "unknown_session", rows)
        expect_error(client, "POST", path + "/answers",
                     {"query": 0, "choice": "a", "level": 1}, 404, "unknown_session", rows)
    status, st = client.get(f"/api/sessions/{theirs['token']}")
    assert status == 200 and st["participant"] == "bob"
    # a participant cannot resume (and so read) a session by naming its participant id
    msg = expect_error(client, "POST", "/api/sessions", {"participant": "alice"}, 409,
                       "session_exists", rows)
    assert "link" in msg


def test_map_hidden_by_default(serve: Any, rows: Any) -> None:
    client = serve()
    st = to_learning(client)
    expect_error(client, "GET", f"/api/sessions/{st['token']}/map", None, 403, "map_hidden",
                 rows)


def test_bad_answers_get_4xx_and_change_nothing(serve: Any, rows: Any) -> None:
    client = serve()
    st = to_learning(client)
    q = st["pending"]["index"]
    ans = f"/api/sessions/{st['token']}/answers"
    for level in (0, 5, -1, 2.5, "2", True, None):
        msg = expect_error(client, "POST", ans, {"query": q, "choice": "a", "level": level},
                           400, "invalid_answer", rows)
        assert "level" in msg
    for choice in ("c", "", 1, None, ["a"]):
        expect_error(client, "POST", ans, {"query": q, "choice": choice, "level": 2}, 400,
                     "invalid_answer", rows)
    for query in (-1, "0", None, 1.0, 2**31, 2**64, -(2**64)):
        expect_error(client, "POST", ans, {"query": query, "choice": "a", "level": 2}, 400,
                     "bad_request", rows)
    msg = expect_error(client, "POST", ans, {"query": q + 1, "choice": "a", "level": 2}, 409,
                       "query_not_asked", rows)
    assert f"query {q + 1}" in msg
    status, st2 = client.post(ans, {"query": q, "choice": "a", "level": 2})
    assert status == 200 and st2["answers"] == 1
    msg = expect_error(client, "POST", ans, {"query": q, "choice": "b", "level": 1}, 409,
                       "already_answered", rows)
    assert "already" in msg
    expect_error(client, "POST", ans, {"query": q, "choice": "a", "level": 3}, 409,
                 "already_answered", rows)  # another level is another answer
    status, st3 = client.get(f"/api/sessions/{st['token']}")
    assert st3["answers"] == 1 and st3["pending"]["index"] == q + 1


def test_the_last_answer_sent_again_is_accepted(serve: Any, rows: Any, store: Any) -> None:
    """A resend of the answer that ended the session (its reply lost) gets the finished
    state, not a wrong-phase error; another answer to it is still refused."""
    client = serve(config=SessionConfig(queries=1, calibration="skip"))
    st = client.post("/api/sessions", {"participant": "lia"})[1]
    ans = f"/api/sessions/{st['token']}/answers"
    body = {"query": st["pending"]["index"], "choice": "a", "level": 2}
    status, done = client.post(ans, body)
    assert status == 200 and done["phase"] == "done"
    status, again = client.post(ans, body)
    assert status == 200 and again["phase"] == "done" and again["answers"] == 1
    deadline = time.monotonic() + 30  # the files are written after the reply; then compare
    while len(store.file_names("lia-1")) < 5 and time.monotonic() < deadline:
        time.sleep(0.05)
    expect_error(client, "POST", ans, {**body, "level": 3}, 409, "wrong_phase", rows)


def test_malformed_requests(serve: Any, rows: Any) -> None:
    client = serve()
    st = to_learning(client)
    ans = f"/api/sessions/{st['token']}/answers"
    before = rows()
    for data in (b"{not json", b"[1, 2]", b"\xff\xfe", b'"a"'):
        status, raw, ctype = client.raw("POST", ans, data)
        assert status == 400 and ctype == "application/json", raw
        assert json.loads(raw)["error"]["code"] == "bad_request"
    status, raw, _ = client.raw("POST", ans, b"x" * 70_000)
    assert status == 413 and b"larger" in raw
    for deep in (b"[" * 20_000, b'{"a":' * 12_000):  # deeper than Python's recursion limit
        status, raw, _ = client.raw("POST", ans, deep)
        assert status == 400 and json.loads(raw)["error"]["code"] == "bad_request", raw
    assert rows() == before
    for body in ({"participant": "../etc"}, {"participant": ""}, {},
                 {"participant": "p", "external": "x"},
                 {"participant": "p", "external": {"OTHER": "1"}}):
        expect_error(client, "POST", "/api/sessions", body, 400, "bad_request", rows)
    expect_error(client, "GET", "/api/nothing", None, 404, "not_found", rows)
    expect_error(client, "POST", f"/api/sessions/{st['token']}/nothing", {}, 404, "not_found",
                 rows)


def test_wrong_phase_and_calibration_errors(serve: Any, rows: Any) -> None:
    client = serve()
    st = start(client, "p2")
    base = f"/api/sessions/{st['token']}"
    expect_error(client, "POST", base + "/answers", {"query": 0, "choice": "a", "level": 1},
                 409, "wrong_phase", rows)
    expect_error(client, "POST", base + "/calibration/answers", {"index": 0, "level": 1}, 409,
                 "wrong_phase", rows)
    expect_error(client, "POST", base + "/calibration", {"mode": "reuse"}, 409, "wrong_phase",
                 rows)  # p2 has never calibrated
    expect_error(client, "POST", base + "/calibration", {"mode": "maybe"}, 400, "bad_request",
                 rows)
    status, st = client.post(base + "/calibration", {"mode": "run"})
    assert status == 200 and st["phase"] == "calibration"
    expect_error(client, "POST", base + "/calibration", {"mode": "skip"}, 409, "wrong_phase",
                 rows)
    expect_error(client, "POST", base + "/calibration/finish", {}, 409, "wrong_phase", rows)
    k = st["pending"]["index"]
    for level in (0, 5, "1"):
        expect_error(client, "POST", base + "/calibration/answers", {"index": k, "level": level},
                     400, "invalid_answer", rows)
    expect_error(client, "POST", base + "/calibration/answers", {"index": k + 1, "level": 1},
                 409, "query_not_asked", rows)
    expect_error(client, "POST", base + "/calibration/answers", {"index": 2**64, "level": 1},
                 400, "bad_request", rows)
    status, st = client.post(base + "/calibration/answers", {"index": k, "level": 2})
    assert status == 200
    before = rows()  # the same answer sent again (its reply lost) is stored once, fine
    status, again = client.post(base + "/calibration/answers", {"index": k, "level": 2})
    assert status == 200 and again["calibration"]["answered"] == 1 and rows() == before
    expect_error(client, "POST", base + "/calibration/answers", {"index": k, "level": 3}, 409,
                 "already_answered", rows)
    status, st = client.post(base + "/calibration/finish", {})
    assert status == 200 and st["phase"] == "learning"
    assert st["calibration"]["answered"] == 1 and st["calibration"]["source"] == st["session"]


def write_items(folder: Any, images: bool = True) -> Any:
    folder.mkdir(parents=True, exist_ok=True)
    png = b"\x89PNG\r\n\x1a\n" + b"\x00" * 16
    lines = ["name,price,size,image"]
    for k in range(6):
        img = f"img/{k}.png" if images else ""
        if images:
            (folder / "img").mkdir(exist_ok=True)
            (folder / "img" / f"{k}.png").write_bytes(png + bytes([k]))
        lines.append(f"chair {k},{10 + 7 * k},{(k * 3) % 5},{img}")
    path = folder / "items.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_item_images_only_from_the_task_folder(serve: Any, tmp_path: Any) -> None:
    csv_path = write_items(tmp_path / "task")
    (tmp_path / "secret.png").write_bytes(b"\x89PNG\r\n\x1a\nSECRET")
    client = serve(tasks.load_items(csv_path), SessionConfig(queries=3, calibration="skip"))
    status, st = client.post("/api/sessions", {"participant": "p9"})
    assert st["phase"] == "learning"
    token, q = st["token"], st["pending"]
    assert q["a"]["image"] and q["a"]["name"].startswith("chair")
    status, body, ctype = client.raw("GET", f"/api/sessions/{token}/items/{q['a']['item']}/image")
    assert status == 200 and ctype == "image/png"
    assert body == (csv_path.parent / "img" / f"{q['a']['item']}.png").read_bytes()
    for bad in ("99", "-1", "..", "..%2F..%2Fsecret.png", "0%2F..%2F..%2Fsecret.png", "x"):
        status, raw, _ = client.raw("GET", f"/api/sessions/{token}/items/{bad}/image")
        assert status == 404 and b"SECRET" not in raw, bad
    link = csv_path.parent / "img" / "0.png"  # swapped for a link outside after loading
    link.unlink()
    link.symlink_to(tmp_path / "secret.png")
    status, raw, _ = client.raw("GET", f"/api/sessions/{token}/items/0/image")
    assert status == 404 and b"SECRET" not in raw
    status, raw, _ = client.raw("GET", f"/api/sessions/{token}/background")  # none was given
    assert status == 404


def test_sides_are_randomised_and_each_participant_has_a_seed(serve: Any, tmp_path: Any,
                                                              store: Any) -> None:
    client = serve(tasks.load_items(write_items(tmp_path / "t", images=False)),
                   SessionConfig(queries=12, calibration="skip"))
    firsts = []
    for name in ("ann", "ben", "cy", "dot"):
        st = client.post("/api/sessions", {"participant": name})[1]
        firsts.append((st["pending"]["a"]["item"], st["pending"]["b"]["item"]))
        token = st["token"]
        while st["phase"] == "learning":
            q = st["pending"]
            st = client.post(f"/api/sessions/{token}/answers",
                             {"query": q["index"], "choice": "a", "level": 2})[1]
    assert len(set(firsts)) > 1, firsts  # not every participant starts alike
    seeds = {r.id: store.session(r.id).seed for r in store.sessions()}
    assert len(set(seeds.values())) == 4
    # the better-ranked item of a pair is option A about half of the time, not always
    a_first = [q.item_a < q.item_b for r in store.sessions()
               for q in store.queries(r.id)]
    assert 0.2 < sum(a_first) / len(a_first) < 0.8, a_first


def test_participants_at_once_never_mix(serve: Any, person: Any, store: Any) -> None:
    client = serve(config=SessionConfig(queries=8, calibration="skip"))
    task = tasks.builtin("tabletop")
    names = ("alice", "bob", "carl", "dana")
    sent: dict[str, list[tuple[int, str, int]]] = {n: [] for n in names}
    tokens: dict[str, str] = {}
    errors: list[str] = []
    barrier = threading.Barrier(len(names))

    def participant(name: str) -> None:
        try:
            status, st = client.post("/api/sessions", {"participant": name})
            tokens[name] = st["token"]
            barrier.wait()
            while st["phase"] == "learning":
                q = st["pending"]
                choice, level = person.choose(task, q["a"]["x"], q["b"]["x"])
                if name == "bob":  # bob likes the opposite, always level 3
                    choice, level = ("b" if choice == "a" else "a"), 3
                status, st = client.post(f"/api/sessions/{tokens[name]}/answers",
                                         {"query": q["index"], "choice": choice, "level": level})
                if status != 200:
                    errors.append(f"{name}: {st}")
                    return
                sent[name].append((q["index"], choice, level))
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(f"{name}: {e!r}")

    threads = [threading.Thread(target=participant, args=(n,)) for n in names]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors, errors
    for name, answers in sent.items():
        got = [(q.idx, q.choice, q.level) for q in store.queries(f"{name}-1")
               if q.choice is not None]
        assert got == answers and len(got) == 8, name
        assert store.snapshot_count(f"{name}-1") == 8
    assert {lv for _, _, lv in sent["bob"]} == {3}
    best = {n: client.get(f"/api/sessions/{tokens[n]}")[1]["result"]["best"]["features"]
            for n in ("alice", "bob")}
    assert best["alice"] != best["bob"]
    assert abs(best["alice"]["x"] - 2.0) + abs(best["alice"]["y"] - 2.0) < 3.0


def test_reuse_calibration_of_an_earlier_session(serve: Any, person: Any) -> None:
    client = serve(config=SessionConfig(queries=2, calibration_pairs=4))
    st = to_learning(client, "carol", mode="run")
    token = st["token"]
    while st["phase"] == "calibration":
        p = st["pending"]
        st = client.post(f"/api/sessions/{token}/calibration/answers", {
            "index": p["index"], "level": person.calibration_level(p["score_a"], p["score_b"])})[1]
    first = st["calibration"]["levels"]
    while st["phase"] == "learning":
        st = client.post(f"/api/sessions/{token}/answers",
                         {"query": st["pending"]["index"], "choice": "a", "level": 2})[1]
    status, st2 = client.post("/api/sessions", {"participant": "carol"})
    assert st2["session"] == "carol-2"
    assert st2["calibration"]["reuse_available"] == "carol-1"
    status, st2 = client.post(f"/api/sessions/{st2['token']}/calibration", {"mode": "reuse"})
    assert status == 200 and st2["phase"] == "learning"
    assert st2["calibration"]["source"] == "carol-1" and st2["calibration"]["levels"] == first


def test_the_same_query_answered_twice_at_once_is_stored_once(serve: Any, store: Any) -> None:
    client = serve()
    st = to_learning(client, "dave")
    token, q = st["token"], st["pending"]["index"]
    results: list[tuple[int, Any]] = []
    barrier = threading.Barrier(4)

    def send(choice: str) -> None:
        barrier.wait()
        results.append(client.post(f"/api/sessions/{token}/answers",
                                   {"query": q, "choice": choice, "level": 2}))

    threads = [threading.Thread(target=send, args=(c,)) for c in "abab"]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    # one answer wins; the same answer sent again is fine (a resend after a lost reply),
    # the other is refused
    stored = [q for q in store.queries("dave-1") if q.choice is not None]
    assert len(stored) == 1 and stored[0].idx == q
    winner = stored[0].choice
    assert sorted(s for s, _ in results) == [200, 200, 409, 409], results
    assert {b["error"]["code"] for s, b in results if s == 409} == {"already_answered"}
    status, again = client.post(f"/api/sessions/{token}/answers",
                                {"query": q, "choice": winner, "level": 2})
    assert status == 200 and again["answers"] == 1


def test_consent_completion_code_and_redirect(serve: Any, rows: Any) -> None:
    client = serve(config=SessionConfig(queries=2, calibration="skip"),
                   consent="You agree to take part.", debrief="Thanks!",
                   completion_code="C0DE42",
                   completion_redirect="https://app.prolific.com/submissions/complete?cc={code}")
    cfg = client.get("/api/config")[1]["study"]
    assert cfg["consent"] == "You agree to take part." and "C0DE42" not in json.dumps(cfg)
    st = client.post("/api/sessions", {"participant": "p5"})[1]
    token = st["token"]
    assert st["consent_required"] and st["pending"] is not None
    expect_error(client, "POST", f"/api/sessions/{token}/answers",
                 {"query": 0, "choice": "a", "level": 1}, 409, "consent_required", rows)
    st = client.post(f"/api/sessions/{token}/consent")[1]
    assert not st["consent_required"] and "completion" not in st
    while st["phase"] == "learning":
        st = client.post(f"/api/sessions/{token}/answers",
                         {"query": st["pending"]["index"], "choice": "a", "level": 1})[1]
    assert st["completion"] == {
        "code": "C0DE42", "debrief": "Thanks!",
        "redirect": "https://app.prolific.com/submissions/complete?cc=C0DE42"}


@pytest.mark.parametrize("returning", ["resume", "restart", "refuse"])
def test_prolific_enrolment(serve: Any, rows: Any, returning: str) -> None:
    client = serve(enrollment="prolific", returning=returning)
    ext = {"PROLIFIC_PID": "5f0c0a1b2c3d4e5f6a7b8c9d", "STUDY_ID": "s1", "SESSION_ID": "x1"}
    expect_error(client, "POST", "/api/sessions", {"participant": "p1"}, 403, "enrollment",
                 rows)
    status, st = client.post("/api/sessions", {"external": ext})
    assert status == 200 and st["participant"] == ext["PROLIFIC_PID"]
    # the same Prolific visit reloaded gets its session back
    status, again = client.post("/api/sessions", {"external": ext})
    assert status == 200 and again["token"] == st["token"]
    # a new visit (a new SESSION_ID) resumes, restarts or is refused, as the study says
    other = {"external": {**ext, "SESSION_ID": "x2"}}
    if returning == "refuse":
        expect_error(client, "POST", "/api/sessions", other, 409, "session_exists", rows)
    else:
        status, back = client.post("/api/sessions", other)
        assert status == 200
        assert (back["token"] == st["token"]) == (returning == "resume")
    assert client.app.state.elicit.store.sessions()[0].external == ext


def test_links_enrolment_and_the_admin_api(serve: Any, person: Any, rows: Any) -> None:
    client = serve(enrollment="links", config=SessionConfig(queries=3, calibration="skip",
                                                            repeat_checks=(2,)))
    expect_error(client, "POST", "/api/sessions", {"participant": "p1"}, 403, "enrollment",
                 rows)
    admin = client.admin()
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": admin[
            "Authorization"][:-1]}, {"Authorization": "Basic " + admin["Authorization"][7:]}):
        for method, path in (("GET", "/api/admin/sessions"), ("GET", "/api/admin/export.csv"),
                             ("POST", "/api/admin/links")):
            expect_error(client, method, path, {} if method == "POST" else None, 401,
                         "unauthorized", rows, headers=headers)
    expect_error(client, "POST", "/api/admin/links", {"count": 0}, 400, "bad_request", rows,
                 headers=admin)
    made = client.post("/api/admin/links", {"count": 3, "prefix": "w"}, headers=admin)[1]
    assert [m["participant"] for m in made["links"]] == ["w001", "w002", "w003"]
    token = made["links"][0]["token"]
    st = client.get(f"/api/sessions/{token}")[1]
    task = tasks.builtin("tabletop")
    while st["phase"] == "learning":
        q = st["pending"]
        choice, level = person.choose(task, q["a"]["x"], q["b"]["x"])
        st = client.post(f"/api/sessions/{token}/answers",
                         {"query": q["index"], "choice": choice, "level": level})[1]
    assert st["answers"] == 3  # the repeat after two answers was asked, not learned from
    listed = {r["id"]: r for r in client.get("/api/admin/sessions", headers=admin)[1]["sessions"]}
    assert listed["w001-1"]["phase"] == "done" and listed["w001-1"]["consistency"]["checks"] == 1
    assert listed["w002-1"]["answers"] == 0
    status, raw, ctype = client.raw("GET", "/api/admin/export.csv", headers=admin)
    assert status == 200 and ctype.startswith("text/csv")
    lines = raw.decode().splitlines()
    assert lines[0].startswith("session,participant,prolific_pid")
    assert sum(line.startswith("w001-1,") for line in lines) == 4
    record = client.get("/api/admin/sessions/w001-1/record.json", headers=admin)[1]
    assert [q["kind"] for q in record["queries"]] == ["model", "model", "repeat", "model"]


def test_requests_another_site_could_forge_are_refused(serve: Any, rows: Any) -> None:
    client = serve()
    st = to_learning(client, "erin")
    path = f"/api/sessions/{st['token']}/answers"
    body = json.dumps({"query": st["pending"]["index"], "choice": "a", "level": 1}).encode()
    before = rows()
    for ctype in ("text/plain", "application/x-www-form-urlencoded", ""):
        status, raw, _ = client.raw("POST", path, body, ctype=ctype)
        assert status == 415 and json.loads(raw)["error"]["code"] == "unsupported_media_type"
    for headers in ({"Origin": "https://evil.example"}, {"Sec-Fetch-Site": "cross-site"}):
        status, raw, _ = client.raw("POST", path, body, headers=headers)
        assert status == 403 and json.loads(raw)["error"]["code"] == "cross_site", raw
    status, raw, _ = client.raw("GET", f"/api/sessions/{st['token']}",
                                headers={"Host": "evil.example:8000"})
    assert status == 403 and json.loads(raw)["error"]["code"] == "forbidden_host"
    assert rows() == before
    for host in ("localhost:1234", "127.0.0.1", "[::1]:80"):
        assert client.raw("GET", "/api/config", headers={"Host": host})[0] == 200, host
    status, _, _ = client.raw("POST", path, body, headers={"Origin": client.base})
    assert status == 200  # the page's own origin


def test_allowed_hosts_behind_a_proxy(serve: Any) -> None:
    client = serve(allowed_hosts=("study.example.org",))
    assert client.raw("GET", "/api/config", headers={"Host": "study.example.org"})[0] == 200
    assert client.raw("GET", "/api/config", headers={"Host": "localhost"})[0] == 200
    assert client.raw("GET", "/api/config", headers={"Host": "evil.example"})[0] == 403
    assert host_name("[::1]:80") == "::1" and host_name("Study.Example.org:443") == \
        "study.example.org"
    assert all(map(is_loopback, ("127.0.0.1", "127.0.0.2", "::1", "localhost", "LOCALHOST")))
    assert not any(map(is_loopback, ("0.0.0.0", "::", "192.168.1.5", "evil.example", "")))


def exchange(base: str, data: bytes, timeout: float = 5.0, pause: float = 0.0) -> bytes:
    """Sends raw bytes on one connection to the server at URL ``base`` (in two halves
    ``pause`` seconds apart when ``pause``); everything it sends back until it closes the
    connection (or until ``timeout`` passes without a byte)."""
    url = urlsplit(base)
    with socket.create_connection((url.hostname, url.port), timeout=timeout) as sock:
        if pause:
            sock.sendall(data[: len(data) // 2])
            time.sleep(pause)
            data = data[len(data) // 2:]
        sock.sendall(data)
        got = b""
        try:
            while chunk := sock.recv(65536):
                got += chunk
        except (TimeoutError, ConnectionResetError):
            pass
    return got


def request(method: str, path: str, body: bytes = b"", **headers: str) -> bytes:
    """One raw HTTP/1.1 request (header names with ``_`` for ``-``; ``Host`` 127.0.0.1
    unless given)."""
    lines = [f"{method} {path} HTTP/1.1"]
    lines += [f"{k.replace('_', '-')}: {v}" for k, v in ({"Host": "127.0.0.1"} | headers).items()]
    if body and "Transfer_Encoding" not in headers and "Content_Length" not in headers:
        lines.append(f"Content-Length: {len(body)}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + body


def statuses(got: bytes) -> list[int]:
    return [int(s) for s in re.findall(rb"HTTP/1\.1 (\d{3}) ", got)]


def test_http_edge_cases_are_refused_by_the_server(serve: Any, rows: Any) -> None:
    """What the hand-written parser let through: each is one 4xx and nothing stored."""
    client = serve()
    st = to_learning(client, "fred")
    path = f"/api/sessions/{st['token']}/answers"
    answer = json.dumps({"query": st["pending"]["index"], "choice": "a", "level": 1}).encode()
    inner = request("POST", path, answer, Content_Type="application/json")
    before = rows()
    dup_host = (b"GET /api/config HTTP/1.1\r\nHost: 127.0.0.1\r\nHost: evil.example\r\n"
                b"Connection: close\r\n\r\n")
    assert statuses(exchange(client.base, dup_host)) == [400]
    two_lengths = (f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json"
                   f"\r\nContent-Length: 2\r\nContent-Length: {len(inner) + 2}\r\n\r\n").encode()
    got = exchange(client.base, two_lengths + b"{}" + inner)
    assert statuses(got) == [400], got  # and the bytes after the body never ran
    absolute = request("GET", f"http://evil.example{path}", Connection="close")
    assert statuses(exchange(client.base, absolute)) == [400]
    for method in ("TRACE", "CONNECT", "BREW", "PUT", "DELETE"):
        got = exchange(client.base, request(method, "/api/sessions", Connection="close"))
        assert statuses(got) and 400 <= statuses(got)[0] < 500, (method, got)
    for garbage in (b"garbage\r\n\r\n", b"GET\r\n\r\n", b"\x16\x03\x01\x02\x00\x01\r\n\r\n"):
        got = exchange(client.base, garbage)
        assert got == b"" or statuses(got) == [400], got
    # a smuggled request in the body of one whose body is refused is never executed
    got = exchange(client.base, request("POST", path, inner, Content_Type="text/plain",
                                        Connection="close"))
    assert statuses(got) == [415]
    assert rows() == before
    got = exchange(client.base, request("GET", "/api/config")
                   + request("GET", "/api/config", Connection="close"))
    assert statuses(got) == [200, 200]  # keep-alive works


def test_other_methods_get_json_errors(serve: Any, rows: Any) -> None:
    client = serve()
    before = rows()
    for method in ("PUT", "DELETE", "PATCH", "OPTIONS"):
        status, raw, ctype = client.raw(method, "/api/sessions", b"{}")
        assert status == 405 and ctype == "application/json", (method, raw)
        assert json.loads(raw)["error"]["code"] == "method_not_allowed"
    assert rows() == before


def test_a_response_with_nan_is_an_error_not_invalid_json(serve: Any,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    client = serve()
    token = to_learning(client, "gina")["token"]
    monkeypatch.setattr(ElicitationSession, "_state",
                        lambda self, row=None: {"mean": math.nan, "phase": "learning",
                                                "consented": True, "pending": {}})

    def strict(name: str) -> None:
        raise AssertionError(f"{name} in a JSON response")

    status, raw, _ = client.raw("GET", f"/api/sessions/{token}")
    assert status == 500 and json.loads(raw, parse_constant=strict)["error"]["code"] == "internal"


def test_slow_clients_cannot_hold_the_server(serve: Any, monkeypatch: pytest.MonkeyPatch,
                                            rows: Any) -> None:
    """Headers that trickle in, and a body shorter than its Content-Length: 408 after the
    deadline, instead of a connection held for ever."""
    monkeypatch.setattr(server_module, "HEADER_TIMEOUT", 0.5)
    from uupl.elicit import app as app_module

    monkeypatch.setattr(app_module, "BODY_TIMEOUT", 0.5)
    client = serve()
    token = to_learning(client, "hank")["token"]
    before = rows()
    t0 = time.monotonic()
    got = exchange(client.base, b"GET /api/config HTTP/1.1\r\nHost: 127.0.0.1\r\nX-a: 1\r\n")
    assert got.startswith(b"HTTP/1.1 408 "), got
    assert json.loads(got.partition(b"\r\n\r\n")[2])["error"]["code"] == "request_timeout"
    got = exchange(client.base, request("POST", f"/api/sessions/{token}/answers", b"{}",
                                        Content_Type="application/json", Content_Length="100"))
    assert statuses(got) == [408], got
    assert time.monotonic() - t0 < 4.0
    assert rows() == before


@pytest.mark.parametrize("address", ["127.0.0.2", "::1"])
def test_every_loopback_address_checks_the_host_header(serve: Any, address: str) -> None:
    try:
        client = serve(host=address)
    except OSError as e:
        pytest.skip(f"cannot bind {address}: {e}")
    for host, status in (("evil.example", 403), ("evil.example:80", 403), ("localhost", 200),
                         (client.base.split("/")[2], 200)):
        got = exchange(client.base, request("GET", "/api/config", Host=host,
                                            Connection="close"))
        assert statuses(got) == [status], (host, got)


def test_one_participant_started_four_times_at_once_gets_one_link(serve: Any,
                                                                  store: Any) -> None:
    """Under the participant's lock: one session, its token handed out once; the other
    requests hear that the session exists (and get no token)."""
    client = serve()
    results: list[tuple[int, Any]] = []
    barrier = threading.Barrier(4)

    def start_one() -> None:
        barrier.wait()
        results.append(client.post("/api/sessions", {"participant": "zed"}))

    threads = [threading.Thread(target=start_one) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert sorted(s for s, _ in results) == [200, 409, 409, 409], results
    assert {b["error"]["code"] for s, b in results if s == 409} == {"session_exists"}
    assert [r.id for r in store.sessions()] == ["zed-1"]
    assert all("token" not in json.dumps(b) for s, b in results if s == 409)


def test_a_client_that_hangs_up_is_no_error(serve: Any,
                                            caplog: pytest.LogCaptureFixture) -> None:
    """Connections reset before, during and after a reply: nothing logged as an error
    (no traceback), and the server goes on answering."""
    client = serve()
    url = urlsplit(client.base)
    for data in (request("GET", "/"), request("GET", "/api/config"), b"GET / HT"):
        sock = socket.create_connection((url.hostname, url.port), timeout=5)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        sock.sendall(data)
        sock.close()  # a reset, before the reply is read
    time.sleep(0.5)
    assert client.get("/api/config")[0] == 200
    errors = [r for r in caplog.records if r.levelname in ("ERROR", "CRITICAL")]
    assert not errors, [r.getMessage() for r in errors]


def test_a_start_sent_again_with_its_key_gets_the_same_session(serve: Any, rows: Any,
                                                                 store: Any) -> None:
    """The page's random key of a start: a resend (its reply lost) gets the same link;
    without the key, or with another, the id alone opens nothing."""
    client = serve()
    key = "k" * 32
    status, first = client.post("/api/sessions", {"participant": "kim", "key": key})
    assert status == 200
    status, again = client.post("/api/sessions", {"participant": "kim", "key": key})
    assert status == 200 and again["token"] == first["token"]
    for body in ({"participant": "kim"}, {"participant": "kim", "key": "j" * 32}):
        expect_error(client, "POST", "/api/sessions", body, 409, "session_exists", rows)
    for bad in ("short", 5, "k" * 31 + "!"):
        expect_error(client, "POST", "/api/sessions", {"participant": "kim", "key": bad}, 400,
                     "bad_request", rows)
    assert [r.id for r in store.sessions()] == ["kim-1"]


def test_a_step_that_failed_is_tried_again_by_the_next_request(
        serve: Any, store: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    """The model refuses an answer (Newton's cap): the answer is acknowledged and stored,
    the reply has nothing to ask and a warning; the next state request tries again, and
    once the model takes it the session goes on with the same query it would have."""
    import uupl

    client = serve(config=SessionConfig(queries=3, calibration="skip"))
    st = client.post("/api/sessions", {"participant": "nc"})[1]
    token = st["token"]

    def not_converged(model: Any, q: Any) -> None:
        raise uupl.NotConvergedError("Newton's method hit its iteration cap")

    monkeypatch.setattr(ElicitationSession, "_add", staticmethod(not_converged))
    status, st = client.post(f"/api/sessions/{token}/answers",
                             {"query": st["pending"]["index"], "choice": "a", "level": 2})
    assert status == 200 and st["answers"] == 1 and st["pending"] is None
    assert "NotConvergedError" in st["warning"] and not st["preparing"]
    status, again = client.get(f"/api/sessions/{token}")  # still failing: still says so
    assert status == 200 and again["pending"] is None and again["warning"]
    monkeypatch.undo()
    status, st = client.get(f"/api/sessions/{token}")
    assert status == 200 and st["warning"] is None and st["pending"]["index"] == 1
    assert [q.choice for q in store.queries("nc-1")] == ["a", None]
