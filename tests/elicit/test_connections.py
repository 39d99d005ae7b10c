"""Connections: one that sends nothing is closed at the header deadline, counted from
accept; a cap on open connections closes the longest idle one first and refuses with a
503 only when every connection is busy; the server keeps answering other clients
throughout; warnings are rate-limited; and, in a real ``uupl serve`` with a low
descriptor limit, a crowd of silent sockets neither takes it offline nor fills its log.
"""

from __future__ import annotations

import json
import logging
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest

from uupl.elicit import SessionConfig, tasks
from uupl.elicit import server as server_module
from uupl.elicit.app import create_app
from uupl.elicit.server import BackgroundServer
from uupl.elicit.store import SqliteStore
from uupl.elicit.study import Study


def connect(base: str) -> socket.socket:
    url = urlsplit(base)
    sock = socket.create_connection((url.hostname, url.port), timeout=10)
    return sock


def closed_by_server(sock: socket.socket, within: float) -> tuple[bool, bytes]:
    """Whether the server closes ``sock`` within ``within`` seconds, and what it sent."""
    sock.settimeout(within)
    got = b""
    try:
        while chunk := sock.recv(65536):
            got += chunk
    except TimeoutError:
        return False, got
    except ConnectionResetError:
        pass
    return True, got


@pytest.fixture()
def serve(tmp_path: Path) -> Iterator[Any]:
    """The app on SQLite in this process (the records play no part here)."""
    servers: list[BackgroundServer] = []

    def start() -> Any:
        study = Study(task=tasks.builtin("thermal"),
                      config=SessionConfig(queries=2, calibration="skip"))
        app = create_app(study, SqliteStore(tmp_path / "d"))
        servers.append(BackgroundServer(app).start())
        return Client(servers[-1].url, app)

    yield start
    for s in servers:
        s.stop()


class Client:
    def __init__(self, base: str, app: Any) -> None:
        self.base = base

    def get(self, path: str) -> tuple[int, Any]:
        with urllib.request.urlopen(self.base.rstrip("/") + path, timeout=30) as r:
            return r.status, json.loads(r.read())


def test_a_silent_connection_is_closed_at_the_deadline_from_accept(
        serve: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(server_module, "HEADER_TIMEOUT", 0.5)
    client = serve()
    silent = [connect(client.base) for _ in range(20)]
    t0 = time.monotonic()
    assert client.get("/api/config")[0] == 200  # others are answered meanwhile
    for sock in silent:
        closed, got = closed_by_server(sock, 5.0)
        assert closed and got == b""  # closed without a reply: it never asked anything
        sock.close()
    assert time.monotonic() - t0 < 4.0
    # a connection that began a request and stalled gets a 408 at the same deadline
    sock = connect(client.base)
    sock.sendall(b"GET /api/config HTTP/1.1\r\nHost: 127.0.0.1\r\n")
    closed, got = closed_by_server(sock, 5.0)
    sock.close()
    assert closed and got.startswith(b"HTTP/1.1 408 "), got
    assert json.loads(got.partition(b"\r\n\r\n")[2])["error"]["code"] == "request_timeout"
    assert client.get("/api/config")[0] == 200


def test_the_connection_cap_closes_idle_ones_first_then_refuses(
        serve: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(server_module, "connection_cap", lambda: 6)
    monkeypatch.setattr(server_module, "HEADER_TIMEOUT", 2.0)
    client = serve()
    # six silent connections fill the cap; a real client still gets in (an idle one goes)
    silent = [connect(client.base) for _ in range(6)]
    time.sleep(0.2)
    for _ in range(3):
        assert client.get("/api/config")[0] == 200
    evicted = sum(closed_by_server(s, 0.5)[0] for s in silent)
    assert 1 <= evicted <= 6
    for s in silent:
        s.close()
    time.sleep(0.3)
    # six connections in the middle of a request are busy: the next one is refused
    busy = [connect(client.base) for _ in range(6)]
    for s in busy:
        s.sendall(b"GET /api/config HTTP/1.1\r\nHost: 127.0.0.1\r\n")
    time.sleep(0.3)
    sock = connect(client.base)
    closed, got = closed_by_server(sock, 5.0)
    sock.close()
    assert closed and got.startswith(b"HTTP/1.1 503 "), got
    head, _, body = got.partition(b"\r\n\r\n")
    assert b"Retry-After: 1" in head and b"Connection: close" in head
    assert json.loads(body)["error"]["code"] == "too_many_connections"
    # once the busy ones are past their deadline (408), the server answers again
    for s in busy:
        closed, got = closed_by_server(s, 5.0)
        assert closed and got.startswith(b"HTTP/1.1 408 ")
        s.close()
    assert client.get("/api/config")[0] == 200


def test_warnings_are_rate_limited() -> None:
    limit = server_module.LogRateLimit()
    logger = logging.getLogger("uupl.test.limit")

    def record(msg: str, level: int = logging.ERROR) -> logging.LogRecord:
        return logger.makeRecord(logger.name, level, __file__, 1, msg, (), None)

    passed = [limit.filter(record("accept failed")) for _ in range(1000)]
    assert sum(passed) == server_module.LOG_PER_KIND and passed[0]
    # other kinds pass on their own budget, up to the total
    others = [limit.filter(record(f"kind {k}")) for k in range(500)]
    assert sum(others) == server_module.LOG_TOTAL - server_module.LOG_PER_KIND
    assert all(limit.filter(record("access line", logging.INFO)) for _ in range(100))
    same = record("one record, two handlers")
    assert limit.filter(same) == limit.filter(same)
    # the next window: the first record says how many were left out
    limit._window -= server_module.LOG_WINDOW
    first = record("accept failed")
    assert limit.filter(first)
    assert re.search(r"\[\d+ log records like this or others left out", first.getMessage())


@pytest.mark.skipif(sys.platform != "linux", reason="ulimit and /proc")
def test_silent_sockets_do_not_take_a_low_limit_server_offline(tmp_path: Path) -> None:
    """The issue's case: 400 silent sockets against `uupl serve` with 256 descriptors.
    The server keeps answering, closes them, and its log stays a few lines long."""
    proc = subprocess.Popen(
        ["bash", "-c", f"ulimit -n 256 && exec {sys.executable} -m uupl serve --task thermal "
         f"--calibration skip --queries 2 --port 0 --data {tmp_path / 'd'}"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        assert m is not None, line
        base = m.group(1)
        silent = [connect(base) for _ in range(400)]
        answered = 0
        for _ in range(10):
            sock = connect(base)
            sock.sendall(b"GET /api/config HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close"
                         b"\r\n\r\n")
            closed, got = closed_by_server(sock, 5.0)
            sock.close()
            answered += got.startswith(b"HTTP/1.1 200 ")
        assert answered == 10
        # the server keeps at most its cap open (with 256 descriptors: 80): every other
        # silent socket has been closed to make room, the rest go at the header deadline
        closed = sum(closed_by_server(s, 0.01)[0] for s in silent)
        assert closed >= 400 - 80 - 10, closed
        for s in silent:
            s.close()
    finally:
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=60)[0]
    assert "Too many open files" not in out, out[-2000:]
    assert len(out.splitlines()) <= 4, out[-2000:]


def response(sock: socket.socket) -> bytes:
    """One whole response (headers and a ``content-length`` body) read from ``sock``."""
    sock.settimeout(10)
    got = b""
    while b"\r\n\r\n" not in got:
        got += sock.recv(65536)
    head, _, body = got.partition(b"\r\n\r\n")
    size = int(re.search(rb"content-length: (\d+)", head, re.I).group(1))  # type: ignore[union-attr]
    while len(body) < size:
        body += sock.recv(65536)
    return head + b"\r\n\r\n" + body


def trickle(sock: socket.socket, seconds: float) -> tuple[float | None, bytes]:
    """Sends one body byte every 0.1 s for up to ``seconds``, reading what comes back;
    returns when the server closed the connection (seconds from the start, ``None``: it
    did not) and what it sent."""
    sock.settimeout(0.1)
    got, t0 = b"", time.monotonic()
    while time.monotonic() - t0 < seconds:
        try:
            sock.sendall(b"x")
            chunk = sock.recv(65536)
            if not chunk:
                return time.monotonic() - t0, got
            got += chunk
        except TimeoutError:
            continue
        except (ConnectionResetError, BrokenPipeError):
            return time.monotonic() - t0, got
    return None, got


@pytest.mark.parametrize("path", ["GET /api/config", "POST /api/sessions"])
def test_a_body_trickled_after_the_reply_does_not_hold_the_connection(
        serve: Any, monkeypatch: pytest.MonkeyPatch, path: str) -> None:
    """Regression: a request whose body the server does not read (a GET, or a POST it
    answered early: too slow, too large) left the connection open as long as the client
    kept sending a byte now and then, since each byte stopped the keep-alive timer and
    a connection in a request is never idle for the cap: a few hundred such clients
    filled the cap, and everyone else got 503s. Now the rest of the body gets
    ``KEEP_ALIVE`` seconds after the reply, then the connection is closed."""
    from uupl.elicit import app as app_module

    monkeypatch.setattr(server_module, "KEEP_ALIVE", 1)
    monkeypatch.setattr(app_module, "BODY_TIMEOUT", 1.0)
    client = serve()
    sock = connect(client.base)
    sock.sendall(path.encode() + b" HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: "
                 b"application/json\r\nContent-Length: 1000000\r\n\r\n")
    closed, got = trickle(sock, 8.0)
    sock.close()
    assert got.startswith(b"HTTP/1.1 200 " if path.startswith("GET") else b"HTTP/1.1 413 "), got
    assert closed is not None and closed < 5.0, (closed, got[:200])
    # a body that stays under the size, too slow: the body deadline, then the same
    sock = connect(client.base)
    sock.sendall(b"POST /api/sessions HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: "
                 b"application/json\r\nContent-Length: 60000\r\n\r\n")
    closed, got = trickle(sock, 8.0)
    sock.close()
    assert got.startswith(b"HTTP/1.1 408 "), got
    assert closed is not None and closed < 5.0, (closed, got[:200])
    assert client.get("/api/config")[0] == 200
    # a body that does come in full after the reply keeps the connection for the next
    sock = connect(client.base)
    sock.sendall(b"GET /api/config HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 5\r\n\r\n")
    assert response(sock).startswith(b"HTTP/1.1 200 ")
    time.sleep(0.2)
    sock.sendall(b"hello" + b"GET /api/config HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
    assert response(sock).startswith(b"HTTP/1.1 200 ")
    closed, _ = closed_by_server(sock, 8.0)  # then idle: closed at the deadlines
    sock.close()
    assert closed
