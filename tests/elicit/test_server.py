"""The web API: the happy path, every bad input (4xx JSON, nothing changed), path
traversal, and two participants at once."""

from __future__ import annotations

import json
import math
import re
import socket
import threading
import time
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest

from uupl.elicit import ElicitationSession, SessionConfig, SessionManager, Store, tasks
from uupl.elicit.server import Handler, is_loopback, make_server, serve_forever


def to_learning(client: Any, participant: str = "p1", mode: str = "skip") -> dict[str, Any]:
    status, st = client.post("/api/sessions", {"participant": participant})
    assert status == 200 and st["phase"] == "calibration-choice", st
    status, st = client.post(f"/api/sessions/{st['session']}/calibration", {"mode": mode})
    assert status == 200, st
    return st  # type: ignore[no-any-return]


def test_page_and_config_are_served(serve: Any) -> None:
    client = serve()
    status, body, ctype = client.raw("GET", "/")
    assert status == 200 and ctype.startswith("text/html")
    assert b"<script>" in body and b"://" not in body  # self-contained: no CDN, no outside URL
    assert (resources.files("uupl.elicit") / "static" / "index.html").is_file()
    status, cfg = client.get("/api/config")
    assert status == 200
    assert cfg["task"]["name"] == "tabletop" and cfg["task"]["dim"] == 2
    assert cfg["levels"]["1"] == "very confident" and cfg["levels"]["4"] == "very uncertain"


def test_session_flow_over_http(serve: Any, person: Any, data_dir: Path) -> None:
    client = serve()
    st = to_learning(client, mode="run")
    sid = st["session"]
    assert st["phase"] == "calibration" and st["pending"]["kind"] == "calibration"
    while st["phase"] == "calibration":
        p = st["pending"]
        status, st = client.post(f"/api/sessions/{sid}/calibration/answers", {
            "index": p["index"], "level": person.calibration_level(p["score_a"], p["score_b"])})
        assert status == 200, st
    assert st["calibration"]["answered"] == 3 and len(st["calibration"]["levels"]) == 4
    task = tasks.builtin("tabletop")
    while st["phase"] == "learning":
        q = st["pending"]
        choice, level = person.choose(task, q["a"]["x"], q["b"]["x"])
        status, st = client.post(f"/api/sessions/{sid}/answers",
                                 {"query": q["index"], "choice": choice, "level": level})
        assert status == 200, st
        status, m = client.get(f"/api/sessions/{sid}/map")
        assert status == 200 and m["kind"] == "heatmap" and m["answers"] == st["answers"]
    assert st["phase"] == "done" and st["answers"] == 6
    best = st["result"]["best"]["features"]
    assert set(best) == {"x", "y"}
    for name in st["files"]:
        status, body, ctype = client.raw("GET", f"/api/sessions/{sid}/files/{name}")
        assert status == 200 and body, name
    status, body, _ = client.raw("GET", f"/api/sessions/{sid}/files/learned.png")
    assert body[:8] == b"\x89PNG\r\n\x1a\n"
    model = json.loads(client.raw("GET", f"/api/sessions/{sid}/files/model.json")[1])
    assert model["format"] == "uupl-model" and len(model["comparisons"]) == 6


def test_no_map_hides_the_map_from_the_api_too(serve: Any, rows: Any) -> None:
    client = serve(show_map=False)
    st = to_learning(client)
    assert client.get("/api/config")[1]["show_map"] is False
    msg = expect_error(client, "GET", f"/api/sessions/{st['session']}/map", None, 403,
                       "map_hidden", rows)
    assert "--no-map" in msg

def expect_error(client: Any, method: str, path: str, body: Any, status: int,
                 code: str, rows: Any) -> str:
    """Sends a bad request; checks the status, the JSON error and that nothing changed."""
    before = rows()
    got, data = client.call(method, path, body)
    assert got == status, (path, body, data)
    assert data["error"]["code"] == code, data
    assert data["error"]["message"]
    assert rows() == before, "a rejected request changed the database"
    return str(data["error"]["message"])


def test_bad_answers_get_4xx_and_change_nothing(serve: Any, rows: Any) -> None:
    client = serve()
    st = to_learning(client)
    sid, q = st["session"], st["pending"]["index"]
    ans = f"/api/sessions/{sid}/answers"
    msg = expect_error(client, "POST", "/api/sessions/nobody-1/answers",
                       {"query": 0, "choice": "a", "level": 1}, 404, "unknown_session", rows)
    assert "nobody-1" in msg
    for level in (0, 5, -1, 2.5, "2", True, None):
        msg = expect_error(client, "POST", ans, {"query": q, "choice": "a", "level": level},
                           400, "invalid_answer", rows)
        assert "level" in msg
    for choice in ("c", "", 1, None, ["a"]):
        expect_error(client, "POST", ans, {"query": q, "choice": choice, "level": 2}, 400,
                     "invalid_answer", rows)
    for query in (-1, "0", None, 1.0, 2**31, 2**64, -(2**64)):  # 2**64: too big for SQLite
        expect_error(client, "POST", ans, {"query": query, "choice": "a", "level": 2}, 400,
                     "bad_request", rows)
    msg = expect_error(client, "POST", ans, {"query": q + 1, "choice": "a", "level": 2}, 409,
                       "query_not_asked", rows)
    assert f"query {q + 1}" in msg
    expect_error(client, "POST", ans, {"query": 999, "choice": "b", "level": 2}, 409,
                 "query_not_asked", rows)
    status, st2 = client.post(ans, {"query": q, "choice": "a", "level": 2})
    assert status == 200 and st2["answers"] == 1
    msg = expect_error(client, "POST", ans, {"query": q, "choice": "b", "level": 1}, 409,
                       "already_answered", rows)
    assert "already" in msg
    # the first answer stands
    status, st3 = client.get(f"/api/sessions/{sid}")
    assert st3["answers"] == 1 and st3["pending"]["index"] == q + 1


def test_malformed_requests(serve: Any, rows: Any) -> None:
    client = serve()
    st = to_learning(client)
    sid = st["session"]
    before = rows()
    for data in (b"{not json", b"[1, 2]", b"\xff\xfe", b'"a"'):
        status, raw, ctype = client.raw("POST", f"/api/sessions/{sid}/answers", data)
        assert status == 400 and ctype == "application/json", raw
        assert json.loads(raw)["error"]["code"] == "bad_request"
    status, raw, _ = client.raw("POST", f"/api/sessions/{sid}/answers", b"x" * 70_000)
    assert status == 400 and b"larger" in raw
    for deep in (b"[" * 30_000, b'{"a":' * 30_000):  # deeper than Python's recursion limit
        status, raw, _ = client.raw("POST", f"/api/sessions/{sid}/answers", deep)
        assert status == 400 and json.loads(raw)["error"]["code"] == "bad_request", raw
    assert rows() == before
    expect_error(client, "POST", "/api/sessions", {"participant": "../etc"}, 400,
                 "bad_request", rows)
    expect_error(client, "POST", "/api/sessions", {"participant": ""}, 400, "bad_request", rows)
    expect_error(client, "POST", "/api/sessions", {}, 400, "bad_request", rows)
    expect_error(client, "POST", "/api/sessions", {"participant": "p", "resume": "no"}, 400,
                 "bad_request", rows)
    expect_error(client, "GET", "/api/nothing", None, 404, "not_found", rows)
    expect_error(client, "POST", f"/api/sessions/{sid}/nothing", {}, 404, "not_found", rows)


def test_wrong_phase_and_calibration_errors(serve: Any, rows: Any) -> None:
    client = serve()
    status, st = client.post("/api/sessions", {"participant": "p2"})
    sid = st["session"]
    base = f"/api/sessions/{sid}"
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
    expect_error(client, "POST", base + "/calibration/answers", {"index": k, "level": 2}, 409,
                 "already_answered", rows)
    status, st = client.post(base + "/calibration/finish", {})
    assert status == 200 and st["phase"] == "learning"
    assert st["calibration"]["answered"] == 1 and st["calibration"]["source"] == sid


def finish(client: Any, person: Any, participant: str) -> str:
    """Runs a session of ``participant`` to its end (no calibration); its id."""
    st = to_learning(client, participant)
    task = tasks.builtin(st["task"]["name"])
    while st["phase"] == "learning":
        q = st["pending"]
        choice, level = person.choose(task, q["a"]["x"], q["b"]["x"])
        st = client.post(f"/api/sessions/{st['session']}/answers",
                         {"query": q["index"], "choice": choice, "level": level})[1]
    assert st["phase"] == "done", st
    return str(st["session"])


def test_session_ids_cannot_leave_the_data_folder(serve: Any, person: Any, rows: Any) -> None:
    """Against the routes that do serve files, for finished sessions (so a broken check
    would hand out the database or another participant's files)."""
    client = serve()
    sid, other = finish(client, person, "p1"), finish(client, person, "p2")
    status, own, _ = client.raw("GET", f"/api/sessions/{sid}/files/result.json")
    assert status == 200 and b'"participant": "p1"' in own
    theirs = b'"participant": "p2"'
    assert theirs in client.raw("GET", f"/api/sessions/{other}/files/result.json")[1]
    for bad in ("..", "..%2F..%2Fetc%2Fpasswd", "%2e%2e", f"{sid}%2F..%2F{other}", f"{sid}%00",
                f".%2F{sid}", f"{sid}.json", "%2Fetc%2Fpasswd", f"..%2Fsessions%2F{other}"):
        for route in ("", "/files/model.json", "/files/result.json", "/map"):
            got, data = client.get(f"/api/sessions/{bad}{route}")
            assert got == 404 and data["error"]["code"] == "unknown_session", (bad, route, data)
    for bad in ("..%2F..%2Fuupl.sqlite3", "..%2F..%2Fuupl.sqlite3-wal", "..",
                "%2e%2e%2fuupl.sqlite3", "result.json%00", f"..%2F{other}%2Fresult.json",
                f"%2e%2e%2f{other}%2fresult.json", ".%2Fresult.json", "result.json%2F",
                "%2Fetc%2Fpasswd", "uupl.sqlite3"):
        got, raw, _ = client.raw("GET", f"/api/sessions/{sid}/files/{bad}")
        assert got == 404 and b"SQLite format 3" not in raw and theirs not in raw, (bad, raw)
    for bad in ("..%2F..%2Fuupl.sqlite3", "0", "..%2F0"):
        got, raw, _ = client.raw("GET", f"/api/sessions/{sid}/items/{bad}/image")
        assert got == 404 and b"SQLite format 3" not in raw, bad
    got, raw, _ = client.raw("GET", f"/api/sessions/{sid}/background")  # none was given
    assert got == 404
    status, raw, _ = client.raw("GET", "/../../etc/passwd")
    assert status == 404


def write_items(folder: Path, images: bool = True) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    png = b"\x89PNG\r\n\x1a\n" + b"\x00" * 16
    rows = ["name,price,size,image"]
    for k in range(6):
        img = f"img/{k}.png" if images else ""
        if images:
            (folder / "img").mkdir(exist_ok=True)
            (folder / "img" / f"{k}.png").write_bytes(png + bytes([k]))
        rows.append(f"chair {k},{10 + 7 * k},{(k * 3) % 5},{img}")
    path = folder / "items.csv"
    path.write_text("\n".join(rows) + "\n")
    return path


def test_item_images_only_from_the_task_folder(serve: Any, tmp_path: Path, rows: Any) -> None:
    csv_path = write_items(tmp_path / "task")
    (tmp_path / "secret.png").write_bytes(b"\x89PNG\r\n\x1a\nSECRET")
    task = tasks.load_items(csv_path)
    client = serve(task, SessionConfig(queries=3, calibration="skip"))
    status, st = client.post("/api/sessions", {"participant": "p9"})
    assert st["phase"] == "learning"
    sid, q = st["session"], st["pending"]
    assert q["a"]["image"] and q["a"]["name"].startswith("chair")
    status, body, ctype = client.raw("GET", f"/api/sessions/{sid}/items/{q['a']['item']}/image")
    assert status == 200 and ctype == "image/png"
    assert body == (csv_path.parent / "img" / f"{q['a']['item']}.png").read_bytes()
    for bad in ("99", "-1", "..", "..%2F..%2Fsecret.png", "0%2F..%2F..%2Fsecret.png", "x"):
        status, raw, _ = client.raw("GET", f"/api/sessions/{sid}/items/{bad}/image")
        assert status == 404 and b"SECRET" not in raw, bad
    # a file swapped for a link to outside the folder after loading is refused too
    link = csv_path.parent / "img" / "0.png"
    link.unlink()
    link.symlink_to(tmp_path / "secret.png")
    status, raw, _ = client.raw("GET", f"/api/sessions/{sid}/items/0/image")
    assert status == 404 and b"SECRET" not in raw


def test_two_participants_at_once_never_mix(serve: Any, person: Any, data_dir: Path) -> None:
    client = serve(config=SessionConfig(queries=8, calibration="skip"))
    task = tasks.builtin("tabletop")
    sent: dict[str, list[tuple[int, str, int]]] = {"alice": [], "bob": []}
    errors: list[str] = []
    barrier = threading.Barrier(2)

    def participant(name: str) -> None:
        try:
            status, st = client.post("/api/sessions", {"participant": name})
            barrier.wait()
            while st["phase"] == "learning":
                q = st["pending"]
                choice, level = person.choose(task, q["a"]["x"], q["b"]["x"])
                if name == "bob":  # bob likes the opposite, always level 3
                    choice, level = ("b" if choice == "a" else "a"), 3
                status, st = client.post(f"/api/sessions/{st['session']}/answers",
                                         {"query": q["index"], "choice": choice, "level": level})
                if status != 200:
                    errors.append(f"{name}: {st}")
                    return
                sent[name].append((q["index"], choice, level))
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(f"{name}: {e!r}")

    threads = [threading.Thread(target=participant, args=(n,)) for n in sent]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors, errors
    import sqlite3

    c = sqlite3.connect(data_dir / "uupl.sqlite3")
    for name, answers in sent.items():
        got = c.execute("SELECT q.idx, q.choice, q.level FROM queries q JOIN sessions s ON "
                        "s.id = q.session_id WHERE s.participant_id = ? AND q.choice IS NOT "
                        "NULL ORDER BY q.idx", (name,)).fetchall()
        assert got == answers and len(got) == 8, name
        n_snap = c.execute("SELECT COUNT(*) FROM snapshots s JOIN sessions t ON t.id = "
                           "s.session_id WHERE t.participant_id = ?", (name,)).fetchone()[0]
        assert n_snap == 8
    assert {lv for _, _, lv in sent["bob"]} == {3}
    c.close()
    # their learned functions differ: bob's best point is not alice's
    best = {n: client.get(f"/api/sessions/{n}-1")[1]["result"]["best"]["features"]
            for n in sent}
    assert best["alice"] != best["bob"]
    assert abs(best["alice"]["x"] - 2.0) + abs(best["alice"]["y"] - 2.0) < 3.0


def test_reuse_calibration_of_an_earlier_session(serve: Any, person: Any) -> None:
    client = serve(config=SessionConfig(queries=2, calibration_pairs=4))
    st = to_learning(client, "carol", mode="run")
    while st["phase"] == "calibration":
        p = st["pending"]
        st = client.post(f"/api/sessions/{st['session']}/calibration/answers", {
            "index": p["index"], "level": person.calibration_level(p["score_a"], p["score_b"])})[1]
    first = st["calibration"]["levels"]
    status, st2 = client.post("/api/sessions", {"participant": "carol", "resume": False})
    assert st2["session"] == "carol-2"
    assert st2["calibration"]["reuse_available"] == "carol-1"
    status, st2 = client.post("/api/sessions/carol-2/calibration", {"mode": "reuse"})
    assert status == 200 and st2["phase"] == "learning"
    assert st2["calibration"]["source"] == "carol-1" and st2["calibration"]["levels"] == first
    # resuming the participant returns the newest unfinished session
    status, st3 = client.post("/api/sessions", {"participant": "carol"})
    assert st3["session"] == "carol-2"


def test_the_same_query_answered_twice_at_once_is_stored_once(serve: Any, rows: Any) -> None:
    client = serve()
    st = to_learning(client, "dave")
    sid, q = st["session"], st["pending"]["index"]
    results: list[tuple[int, Any]] = []
    barrier = threading.Barrier(4)

    def send(choice: str) -> None:
        barrier.wait()
        results.append(client.post(f"/api/sessions/{sid}/answers",
                                   {"query": q, "choice": choice, "level": 2}))

    threads = [threading.Thread(target=send, args=(c,)) for c in "abab"]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    statuses = sorted(s for s, _ in results)
    assert statuses == [200, 409, 409, 409], results
    assert {b["error"]["code"] for s, b in results if s == 409} == {"already_answered"}
    winner = next(b for s, b in results if s == 200)
    assert winner["answers"] == 1
    answered = [r for r in rows()["queries"] if r[8] is not None]
    assert len(answered) == 1


def exchange(base: str, data: bytes, timeout: float = 5.0) -> bytes:
    """Sends raw bytes on one connection to the server at URL ``base``; everything it sends
    back until it closes the connection (or until ``timeout`` passes without a byte)."""
    url = urlsplit(base)
    with socket.create_connection((url.hostname, url.port), timeout=timeout) as sock:
        sock.sendall(data)
        got = b""
        try:
            while chunk := sock.recv(65536):
                got += chunk
        except TimeoutError:
            pass
    return got


def request(method: str, path: str, body: bytes = b"", **headers: str) -> bytes:
    """One raw HTTP/1.1 request (header names with ``_`` for ``-``; ``Host`` 127.0.0.1
    unless given)."""
    lines = [f"{method} {path} HTTP/1.1"]
    lines += [f"{k.replace('_', '-')}: {v}" for k, v in ({"Host": "127.0.0.1"} | headers).items()]
    if body and "Transfer_Encoding" not in headers:
        lines.append(f"Content-Length: {len(body)}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + body


def assert_not_smuggled(client: Any, outer: bytes, status: int, rows: Any) -> None:
    """One response (``status``), the connection closed, and nothing stored: the body of
    ``outer`` was never read as a request of its own."""
    before = rows()
    got = exchange(client.base, outer)
    assert got.count(b"HTTP/1.1 ") == 1, got
    assert got.startswith(f"HTTP/1.1 {status} ".encode()), got
    assert b"\r\nConnection: close\r\n" in got, got
    assert rows() == before, "the smuggled request was executed"

def test_requests_another_site_could_forge_are_refused(serve: Any, rows: Any) -> None:
    client = serve()
    st = to_learning(client, "erin")
    sid, q = st["session"], st["pending"]["index"]
    body = json.dumps({"query": q, "choice": "a", "level": 1}).encode()
    before = rows()
    for ctype in ("text/plain", "application/x-www-form-urlencoded", ""):
        status, raw, _ = client.raw("POST", f"/api/sessions/{sid}/answers", body, ctype=ctype)
        assert status == 415, (ctype, raw)
        assert json.loads(raw)["error"]["code"] == "unsupported_media_type"
    import urllib.error
    import urllib.request

    req = urllib.request.Request(client.base + f"/api/sessions/{sid}", method="GET",
                                 headers={"Host": "evil.example:8000"})
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(req, timeout=10)
    assert info.value.code == 403
    assert json.loads(info.value.read())["error"]["code"] == "forbidden_host"
    assert rows() == before
    for host in ("localhost:1234", "127.0.0.1", "[::1]:80"):
        req = urllib.request.Request(client.base + "/api/config", headers={"Host": host})
        with urllib.request.urlopen(req, timeout=10) as r:
            assert r.status == 200, host
    # a text/plain POST (no preflight) whose body is a whole JSON request: refused, and
    # the body is not read as the next request of a kept-alive connection
    path = f"/api/sessions/{sid}/answers"
    inner = request("POST", path, body, Content_Type="application/json")
    assert_not_smuggled(client, request("POST", path, inner, Content_Type="text/plain"), 415,
                        rows)


def test_no_request_hides_in_the_body_of_another(serve: Any, rows: Any) -> None:
    """After any error (the body unread) or a request with a body it does not read, the
    server closes the connection; a chunked body is refused (411)."""
    client = serve()
    st = to_learning(client, "fred")
    sid, q = st["session"], st["pending"]["index"]
    path = f"/api/sessions/{sid}/answers"
    inner = request("POST", path, json.dumps({"query": q, "choice": "a", "level": 1}).encode(),
                    Content_Type="application/json")
    for outer, status in (
            (request("POST", path, inner, Content_Type="application/json"), 400),
            (request("GET", f"/api/sessions/{sid}", inner, Host="evil.example"), 403),
            (request("POST", path, inner, Content_Type="application/json",
                     Transfer_Encoding="chunked"), 411),
            (request("POST", f"/api/sessions/{sid}/calibration/finish", inner,
                     Content_Type="application/json", Transfer_Encoding="chunked"), 411)):
        assert_not_smuggled(client, outer, status, rows)
    # a body a GET does not need is read and dropped: the next request on the connection
    # is the one after it
    before = rows()
    got = exchange(client.base, request("GET", "/api/config", inner)
                   + request("GET", "/api/config", Connection="close"))
    assert re.findall(rb"HTTP/1\.1 (\d+) ", got) == [b"200", b"200"], got
    assert rows() == before


def test_other_methods_and_broken_requests_get_json_errors(serve: Any, rows: Any) -> None:
    client = serve()
    before = rows()
    for method in ("PUT", "DELETE", "PATCH", "OPTIONS"):
        status, raw, ctype = client.raw(method, "/api/sessions", b"{}")
        assert status == 405 and ctype == "application/json", (method, raw)
        assert json.loads(raw)["error"]["code"] == "method_not_allowed"
    status, raw, ctype = client.raw("BREW", "/api/config")
    assert status == 501 and ctype == "application/json"
    assert json.loads(raw)["error"]["code"] == "not_implemented"
    many = {f"X_{k}": "1" for k in range(101)}  # more header lines than the stdlib reads
    got = exchange(client.base, request("GET", "/api/config", **many))
    head, _, body = got.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 431 ") and b"application/json" in head, got
    assert json.loads(body)["error"]["code"] == "request_header_fields_too_large"
    assert rows() == before


def test_a_response_with_nan_is_an_error_not_invalid_json(serve: Any,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    client = serve()
    sid = to_learning(client, "gina")["session"]
    monkeypatch.setattr(ElicitationSession, "state", lambda self: {"mean": math.nan})

    def strict(name: str) -> None:
        raise AssertionError(f"{name} in a JSON response")

    status, raw, _ = client.raw("GET", f"/api/sessions/{sid}")
    assert status == 500 and json.loads(raw, parse_constant=strict)["error"]["code"] == "internal"


def test_a_silent_client_cannot_hold_a_thread(serve: Any, monkeypatch: pytest.MonkeyPatch,
                                             rows: Any) -> None:
    """A body shorter than its Content-Length, or no request at all: the server gives up
    after its timeout (408 or a closed connection) instead of waiting for ever."""
    monkeypatch.setattr(Handler, "timeout", 0.5)
    client = serve()
    sid = to_learning(client, "hank")["session"]
    before = rows()
    t0 = time.monotonic()
    got = exchange(client.base, request("POST", f"/api/sessions/{sid}/answers", b"{}",
                                   Content_Type="application/json").replace(
        b"Content-Length: 2", b"Content-Length: 100"))
    assert got.startswith(b"HTTP/1.1 408 "), got
    assert json.loads(got.partition(b"\r\n\r\n")[2])["error"]["code"] == "request_timeout"
    assert exchange(client.base, b"") == b""  # a connection that never sends a request
    assert time.monotonic() - t0 < 4.0
    assert rows() == before


@pytest.mark.parametrize("address", ["127.0.0.2", "::1"])
def test_every_loopback_address_checks_the_host_header(data_dir: Path, address: str) -> None:
    manager = SessionManager(Store(data_dir), tasks.builtin("thermal"), SessionConfig())
    try:
        server = make_server(manager, host=address, port=0)
    except OSError as e:
        pytest.skip(f"cannot bind {address}: {e}")
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        port = server.server_address[1]
        for host, status in (("evil.example", 403), (f"evil.example:{port}", 403),
                             ("localhost", 200), (server.url.split("/")[2], 200)):
            got = exchange(server.url, request("GET", "/api/config", Host=host,
                                                        Connection="close"))
            assert got.startswith(f"HTTP/1.1 {status} ".encode()), (host, got)
    finally:
        server.shutdown()
        server.server_close()


def test_listening_beyond_loopback_prints_a_warning(data_dir: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert all(map(is_loopback, ("127.0.0.1", "127.0.0.2", "::1", "localhost", "LOCALHOST")))
    assert not any(map(is_loopback, ("0.0.0.0", "::", "192.168.1.5", "evil.example", "")))
    manager = SessionManager(Store(data_dir), tasks.builtin("thermal"), SessionConfig())
    for address, warned in (("127.0.0.1", False), ("0.0.0.0", True)):
        server = make_server(manager, port=0)
        # as if bound to ``address`` (a test does not listen on every interface)
        server.server_address = (address, server.server_address[1])
        t = threading.Thread(target=serve_forever, args=(server,))
        t.start()
        server.shutdown()
        t.join(10)
        err = capsys.readouterr().err
        assert ("warning: listening on 0.0.0.0" in err and "no authentication" in err) == warned
