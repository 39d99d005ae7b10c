"""What a hostile or unlucky client meets: text that a spreadsheet would run as a formula
is exported as text; a foreign ``Host`` gets a 403 before any route (no redirect that
echoes it); every response carries the security headers and each page a
Content-Security-Policy that runs its own script only; and a reply that comes before the
next question is ready says so, with the question one request later."""

from __future__ import annotations

import base64
import csv
import hashlib
import io
import json
import re
import time
from importlib import resources
from pathlib import Path
from typing import Any

import pytest

from uupl.elicit import ElicitationSession, SessionConfig, outputs, tasks
from uupl.elicit import app as app_module
from uupl.elicit.app import SECURITY_HEADERS

#: Text a spreadsheet would take for a formula, each beginning with one of the rule's
#: characters (and a few that only look harmless).
FORMULAS = ['=HYPERLINK("https://evil.example/?x="&A1,"click")', "+1+1", "-2+3", "@SUM(A1:A9)",
            "\t=1+1", "\r=1+1", "\n=1+1", "\uff1dcmd|' /C calc'!A0", "=1", "-", "+", "@"]


def cells(text: str) -> list[str]:
    return [c for row in csv.reader(io.StringIO(text)) for c in row]


def assert_no_formula(text: str) -> None:
    """The rule, on every cell of a CSV: none begins like a formula unless it is a number
    we wrote (a negative coordinate)."""
    for c in cells(text):
        if c.startswith(outputs.FORMULA_START):
            float(c)  # only a number may begin with '-' or '+'


def write_items(folder: Path, names: list[str]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["name", "price", "size"])
    for k, name in enumerate(names):
        w.writerow([name, 10 + 7 * k, (k * 3) % 5])
    path = folder / "items.csv"
    path.write_text(buf.getvalue())
    return path


@pytest.mark.parametrize("value", FORMULAS)
def test_text_cell_quotes_what_would_be_a_formula(value: str) -> None:
    assert outputs.text_cell(value) == "'" + value
    buf = io.StringIO()
    outputs.SafeWriter(buf).writerow([value, -1.5, 3, "plain", "a=b", "x-1"])
    row = next(csv.reader(io.StringIO(buf.getvalue())))
    assert row == ["'" + value, "-1.5", "3", "plain", "a=b", "x-1"]


def test_forged_prolific_ids_and_item_names_are_exported_as_text(
        serve: Any, tmp_path: Path) -> None:
    names = ["=cmd|' /C calc'!A0", "@SUM(1+1)*cmd|' /C calc'!A0", "+1", "-1+1", "\t=1",
             "chair"]
    task = tasks.load_items(write_items(tmp_path / "t", names))
    client = serve(task, SessionConfig(queries=3, calibration="skip"), enrollment="prolific")
    forged = {"PROLIFIC_PID": "-2-3", "STUDY_ID": FORMULAS[0], "SESSION_ID": "@SUM(A1:A9)"}
    status, st = client.post("/api/sessions", {"external": forged})
    assert status == 200, st
    token = st["token"]
    while st["phase"] == "learning":
        st = client.post(f"/api/sessions/{token}/answers",
                         {"query": st["pending"]["index"], "choice": "a", "level": 1})[1]
    admin = client.admin()
    status, raw, _ = client.raw("GET", "/api/admin/export.csv", headers=admin)
    assert status == 200
    study = raw.decode()
    assert_no_formula(study)
    rows = list(csv.DictReader(io.StringIO(study)))
    assert {r["study_id"] for r in rows} == {"'" + FORMULAS[0]}  # the text, quoted once
    assert {r["prolific_session"] for r in rows} == {"'@SUM(A1:A9)"}
    assert {r["participant"] for r in rows} == {"'-2-3"}
    assert {r["session"] for r in rows} == {"'-2-3-1"}
    shown = {r["name_a"] for r in rows} | {r["name_b"] for r in rows}
    assert shown and all(n.startswith("'") or n == "chair" for n in shown)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        status, body, _ = client.raw("GET", "/api/admin/sessions/-2-3-1/files/answers.csv",
                                     headers=admin)
        if status == 200:
            break
        time.sleep(0.1)
    assert status == 200
    assert_no_formula(body.decode())
    assert_no_formula(client.raw("GET", "/api/admin/sessions/-2-3-1/files/calibration.csv",
                                 headers=admin)[1].decode())


def test_negative_coordinates_stay_numbers(serve: Any) -> None:
    client = serve(config=SessionConfig(queries=4, calibration="skip"))
    st = client.post("/api/sessions", {"participant": "neg"})[1]
    token = st["token"]
    while st["phase"] == "learning":
        st = client.post(f"/api/sessions/{token}/answers",
                         {"query": st["pending"]["index"], "choice": "b", "level": 2})[1]
    text = client.raw("GET", "/api/admin/export.csv", headers=client.admin())[1].decode()
    rows = list(csv.DictReader(io.StringIO(text)))
    coords = [float(r[k]) for r in rows for k in ("a_x", "a_y", "b_x", "b_y") if r[k]]
    assert coords and any(v < 0 for v in coords)  # the table runs from -5 to 5


@pytest.mark.parametrize("path", ["/", "/admin", "/admin/", "/api/config", "/api/sessions/",
                                  "/api/nothing", "/favicon.ico", "/index.html/"])
def test_a_foreign_host_is_refused_before_any_route(serve: Any, path: str, rows: Any) -> None:
    client = serve()
    before = rows()
    for method in ("GET", "POST", "PUT"):
        status, raw, ctype = client.raw(method, path, b"{}" if method != "GET" else None,
                                        headers={"Host": "evil.example"})
        assert status == 403 and ctype == "application/json", (method, path, status)
        assert json.loads(raw)["error"]["code"] == "forbidden_host"
    got = exchange_head(client.base, path, "evil.example")
    assert b"location:" not in got.lower() and b"evil.example/" not in got
    assert rows() == before


def exchange_head(base: str, path: str, host: str) -> bytes:
    """The raw reply head to a GET with ``Host: host``."""
    import socket
    from urllib.parse import urlsplit

    url = urlsplit(base)
    with socket.create_connection((url.hostname, url.port), timeout=10) as sock:
        sock.sendall(f"GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
                     .encode())
        got = b""
        while chunk := sock.recv(65536):
            got += chunk
    return got.partition(b"\r\n\r\n")[0]


def test_a_trailing_slash_redirect_stays_on_an_allowed_host(serve: Any) -> None:
    client = serve()
    got = exchange_head(client.base, "/admin/", "localhost")
    status = int(got.split()[1])
    assert status in (307, 404), got
    if status == 307:
        assert re.search(rb"(?im)^location: http://localhost(:\d+)?/admin\r?$", got), got


def page_hashes(name: str) -> set[str]:
    html = (resources.files("uupl.elicit") / "static" / name).read_bytes()
    return {"'sha256-" + base64.b64encode(hashlib.sha256(m).digest()).decode() + "'"
            for m in re.findall(rb"<script>(.*?)</script>", html, re.DOTALL)}


def test_every_response_carries_the_security_headers(serve: Any, tmp_path: Path) -> None:
    client = serve()
    st = client.post("/api/sessions", {"participant": "hdr"})[1]
    token = st["token"]
    checks = [("GET", "/", None, 200), ("GET", "/admin", None, 200),
              ("GET", "/api/config", None, 200), ("GET", f"/api/sessions/{token}", None, 200),
              ("GET", "/api/nothing", None, 404), ("PUT", "/api/sessions", b"{}", 405),
              ("POST", f"/api/sessions/{token}/answers", b"{", 400),
              ("POST", f"/api/sessions/{token}/answers", b"x" * 70_000, 413),
              ("GET", "/api/admin/sessions", None, 401), ("GET", "/favicon.ico", None, 204),
              ("GET", f"/api/sessions/{token}/background", None, 404)]
    import urllib.error
    import urllib.request

    for method, path, body, want in checks:
        req = urllib.request.Request(client.base + path, data=body, method=method,
                                     headers={"Content-Type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                status, headers = r.status, r.headers
        except urllib.error.HTTPError as e:
            status, headers = e.code, e.headers
        assert status == want, (method, path, status)
        for name, value in SECURITY_HEADERS.items():
            got = headers.get(name)
            assert got, (path, name)
            if name != "Content-Security-Policy":
                assert got == value, (path, name, got)
        csp = headers["Content-Security-Policy"]
        assert "frame-ancestors 'none'" in csp and "default-src 'none'" in csp, (path, csp)
        if path in ("/", "/admin"):
            scripts = set(re.search(r"script-src ([^;]*)", csp).group(1).split())
            assert scripts == page_hashes("index.html" if path == "/" else "admin.html")
            assert "'unsafe-inline'" not in scripts and "'unsafe-eval'" not in scripts
        else:
            assert "script-src" not in csp, (path, csp)  # nothing runs from a JSON reply


def test_a_reply_before_the_next_question_says_so(serve: Any, rows: Any, store: Any,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """With what follows slow (0.4 s) and no wait for it, an answer is acknowledged at once
    (stored), the reply says "preparing", and a state request with ``wait`` holds until the
    next query is there; a bad ``wait`` is a 400."""
    monkeypatch.setattr(app_module, "PREPARE_WAIT", 0.0)
    real = ElicitationSession.prepare

    def slow(self: ElicitationSession) -> dict[str, Any]:
        time.sleep(0.4)
        return real(self)

    monkeypatch.setattr(ElicitationSession, "prepare", slow)
    client = serve(config=SessionConfig(queries=3, calibration="skip"))
    st = client.post("/api/sessions", {"participant": "slow"})[1]
    token = st["token"]
    q = st["pending"]["index"]
    t0 = time.monotonic()
    status, ack = client.post(f"/api/sessions/{token}/answers",
                              {"query": q, "choice": "a", "level": 2}, ready=False)
    assert time.monotonic() - t0 < 0.35  # acknowledged without waiting for the model
    assert status == 200 and ack["preparing"] and ack["pending"] is None and ack["answers"] == 1
    assert [(r.idx, r.choice) for r in store.queries("slow-1")
            if r.choice is not None] == [(q, "a")]
    for bad in ("-1", "abc", "nan", "31", "1e9"):
        status, err = client.get(f"/api/sessions/{token}?wait={bad}", ready=False)
        assert status == 400 and err["error"]["code"] == "bad_request" and "wait" in \
            err["error"]["message"]
    status, st = client.get(f"/api/sessions/{token}?wait=10", ready=False)
    assert status == 200 and not st["preparing"] and st["pending"]["index"] == q + 1
    # the same answer sent again meanwhile is still fine, and stored once
    status, again = client.post(f"/api/sessions/{token}/answers",
                                {"query": q, "choice": "a", "level": 2}, ready=False)
    assert status == 200 and again["answers"] == 1


@pytest.mark.parametrize("body", [
    b'{"participant": "s1", "external": {"STUDY_ID": "a\\ud800b"}}',
    b'{"participant": "s1", "external": {"SESSION_ID": "\\udfff"}}',
    b'{"participant": "s1", "x": ["\\ud83d"]}',
])
def test_a_lone_surrogate_is_refused_before_it_reaches_the_exports(
        serve: Any, rows: Any, body: bytes) -> None:
    """Regression: ``"\\ud800"`` is valid JSON but no text. Stored with a session (a
    Prolific id), it made every study export (``export.csv``, ``report.zip``) a 500."""
    client = serve(tasks.builtin("tabletop"), SessionConfig(queries=1, calibration="skip"))
    before = rows()
    status, raw, _ = client.raw("POST", "/api/sessions", body)
    assert status == 400, raw
    assert json.loads(raw)["error"]["code"] == "bad_request"
    assert "lone surrogate" in json.loads(raw)["error"]["message"]
    assert rows() == before
    # a surrogate pair (an emoji) is text, and the exports stay readable
    status, st = client.post("/api/sessions", {"participant": "s2",
                                               "external": {"STUDY_ID": "\U0001f600"}})
    assert status == 200, st
    for path in ("/api/admin/export.csv", "/api/admin/report.zip"):
        assert client.raw("GET", path, headers=client.admin())[0] == 200
