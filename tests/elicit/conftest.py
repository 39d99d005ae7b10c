"""Fixtures of the elicitation tests: an in-process server, a JSON client, a person."""

from __future__ import annotations

import json
import sqlite3
import threading
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from uupl.elicit import SessionConfig, SessionManager, Store, tasks
from uupl.elicit.server import ElicitServer, make_server


class Client:
    """JSON over HTTP to one server; returns ``(status, body)`` and never raises on 4xx."""

    def __init__(self, base: str) -> None:
        self.base = base.rstrip("/")

    def raw(self, method: str, path: str, data: bytes | None = None,
            ctype: str = "application/json") -> tuple[int, bytes, str]:
        req = urllib.request.Request(self.base + path, data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", ctype)
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                return r.status, r.read(), r.headers.get("Content-Type", "")
        except urllib.error.HTTPError as e:
            return e.code, e.read(), e.headers.get("Content-Type", "")

    def call(self, method: str, path: str, body: Any = None) -> tuple[int, Any]:
        data = None if body is None else json.dumps(body).encode()
        status, raw, _ = self.raw(method, path, data)
        return status, json.loads(raw) if raw else None

    def get(self, path: str) -> tuple[int, Any]:
        return self.call("GET", path)

    def post(self, path: str, body: Any = None) -> tuple[int, Any]:
        return self.call("POST", path, {} if body is None else body)


def running(manager: SessionManager,
            show_map: bool = True) -> tuple[ElicitServer, threading.Thread]:
    server = make_server(manager, port=0, show_map=show_map)
    t = threading.Thread(target=server.serve_forever, daemon=True)
    t.start()
    return server, t


@pytest.fixture()
def data_dir(tmp_path: Path) -> Path:
    return tmp_path / "data"


@pytest.fixture()
def serve(data_dir: Path) -> Iterator[Any]:
    """``serve(task, config)`` -> a :class:`Client` of a running in-process server."""
    servers: list[ElicitServer] = []

    def start(task: tasks.ElicitTask | None = None, config: SessionConfig | None = None,
              seed: int = 0, show_map: bool = True) -> Client:
        manager = SessionManager(Store(data_dir), task or tasks.builtin("tabletop"),
                                 config or SessionConfig(queries=6, calibration_pairs=3),
                                 seed=seed)
        server, _ = running(manager, show_map=show_map)
        servers.append(server)
        return Client(server.url)

    yield start
    for s in servers:
        s.shutdown()
        s.server_close()


def db_rows(data_dir: Path) -> dict[str, list[tuple[Any, ...]]]:
    """Every row of every table (to show that a rejected request changed nothing)."""
    c = sqlite3.connect(data_dir / "uupl.sqlite3")
    try:
        names = [r[0] for r in c.execute("SELECT name FROM sqlite_master WHERE type='table'")]
        return {n: c.execute(f"SELECT * FROM {n} ORDER BY 1, 2").fetchall() for n in names}
    finally:
        c.close()


def prefers(task: tasks.ElicitTask, a: list[float], b: list[float]) -> tuple[str, int]:
    """A consistent person: likes points near the first optimum (and lower temperature)."""
    target = [2.0, 2.0] if task.dim == 2 else [18.0]
    da = sum((x - t) ** 2 for x, t in zip(a, target, strict=True))
    db = sum((x - t) ** 2 for x, t in zip(b, target, strict=True))
    gap = abs(da - db)
    level = 1 if gap > 20 else 2 if gap > 8 else 3 if gap > 2 else 4
    return ("a" if da < db else "b"), level


def calibration_level(score_a: float, score_b: float) -> int:
    """The person's level for a calibration pair: from the gap of the scores."""
    gap = abs(score_a - score_b)
    return 1 if gap > 50 else 2 if gap > 25 else 3 if gap > 8 else 4


class Person:
    """The simulated participant the tests answer with."""

    choose = staticmethod(prefers)
    calibration_level = staticmethod(calibration_level)


@pytest.fixture()
def person() -> Person:
    return Person()


@pytest.fixture()
def rows(data_dir: Path) -> Any:
    """``rows()`` -> every row of the data folder's database, per table."""
    return lambda: db_rows(data_dir)
