"""Fixtures of the elicitation tests: the app served by uvicorn in-process, over SQLite
and over PostgreSQL (a throwaway database per test on the server ``.ci/with-postgres``
starts), a JSON client, a person."""

from __future__ import annotations

import json
import os
import urllib.error
import urllib.request
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from uupl.elicit import SessionConfig, tasks
from uupl.elicit.app import create_app
from uupl.elicit.server import BackgroundServer
from uupl.elicit.store import PostgresStore, SqliteStore, Store
from uupl.elicit.study import Study

#: The server of the PostgreSQL tests (``.ci/with-postgres`` sets it).
PG_DSN = os.environ.get("UUPL_TEST_POSTGRES")


def postgres_required() -> bool:
    """Whether a missing PostgreSQL server fails the tests instead of skipping them
    (``make test-python`` sets ``UUPL_REQUIRE_POSTGRES=1``)."""
    return os.environ.get("UUPL_REQUIRE_POSTGRES") == "1"


class Client:
    """JSON over HTTP to one server; returns ``(status, body)`` and never raises on 4xx."""

    def __init__(self, base: str, app: Any = None) -> None:
        self.base = base.rstrip("/")
        self.app = app

    def raw(self, method: str, path: str, data: bytes | None = None,
            ctype: str = "application/json",
            headers: dict[str, str] | None = None) -> tuple[int, bytes, str]:
        req = urllib.request.Request(self.base + path, data=data, method=method,
                                     headers=headers or {})
        if data is not None:
            req.add_header("Content-Type", ctype)
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                return r.status, r.read(), r.headers.get("Content-Type", "")
        except urllib.error.HTTPError as e:
            return e.code, e.read(), e.headers.get("Content-Type", "")

    def call(self, method: str, path: str, body: Any = None,
             headers: dict[str, str] | None = None) -> tuple[int, Any]:
        data = None if body is None else json.dumps(body).encode()
        status, raw, _ = self.raw(method, path, data, headers=headers)
        return status, json.loads(raw) if raw else None

    def get(self, path: str, headers: dict[str, str] | None = None,
            ready: bool = True) -> tuple[int, Any]:
        status, body = self.call("GET", path, headers=headers)
        return status, self.ready(path, body) if ready else body

    def post(self, path: str, body: Any = None, headers: dict[str, str] | None = None,
             ready: bool = True) -> tuple[int, Any]:
        status, out = self.call("POST", path, {} if body is None else body, headers=headers)
        return status, self.ready(path, out) if ready else out

    def ready(self, path: str, st: Any) -> Any:
        """A session's state once its next pair or query is in hand: while a reply says
        it is still being prepared, ask for it as the page does (``GET ...?wait=S``)."""
        if not (isinstance(st, dict) and st.get("preparing")):
            return st
        token = st.get("token") or path.split("/")[3]
        while st.get("preparing"):
            status, st = self.call("GET", f"/api/sessions/{token}?wait=10")
            assert status == 200, st
        return {**st, "token": token} if path == "/api/sessions" else st

    def admin(self) -> dict[str, str]:
        """The admin's ``Authorization`` header."""
        return {"Authorization": f"Bearer {self.app.state.elicit.admin_token}"}


@pytest.fixture()
def data_dir(tmp_path: Path) -> Path:
    return tmp_path / "data"


@pytest.fixture(params=["sqlite", "postgres"])
def store_kind(request: pytest.FixtureRequest) -> str:
    """Each API test runs on both stores."""
    if request.param == "postgres" and not PG_DSN:
        why = "needs a PostgreSQL server: run under bash .ci/with-postgres"
        if postgres_required():
            pytest.fail(why + " (UUPL_REQUIRE_POSTGRES=1)")
        pytest.skip(why)
    return str(request.param)


@pytest.fixture()
def pg_database() -> Iterator[Any]:
    """``make()`` -> the URL of a new, empty database (dropped after the test)."""
    import psycopg

    made: list[str] = []

    def make() -> str:
        if not PG_DSN:
            pytest.skip("needs a PostgreSQL server: run under bash .ci/with-postgres")
        name = f"uupl_test_{uuid.uuid4().hex[:12]}"
        with psycopg.connect(PG_DSN, autocommit=True) as c:
            c.execute(f"CREATE DATABASE {name}")
        made.append(name)
        return PG_DSN.rsplit("/", 1)[0] + "/" + name

    yield make
    if not made:
        return
    with psycopg.connect(PG_DSN, autocommit=True) as c:
        for name in made:
            c.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")


@pytest.fixture()
def make_store(store_kind: str, data_dir: Path, pg_database: Any) -> Iterator[Any]:
    """``make_store()`` -> the test's repository (the same records on every call)."""
    stores: list[Store] = []
    url: list[str] = []

    def make() -> Store:
        if store_kind == "sqlite":
            s: Store = SqliteStore(data_dir)
        else:
            if not url:
                url.append(pg_database())
            s = PostgresStore(url[0])
        stores.append(s)
        return s

    yield make
    for s in stores:
        s.close()


@pytest.fixture()
def store(make_store: Any) -> Store:
    return make_store()  # type: ignore[no-any-return]


@pytest.fixture()
def serve(store: Store) -> Iterator[Any]:
    """``serve(task, config, **study)`` -> a :class:`Client` of the app over ``store``."""
    servers: list[BackgroundServer] = []

    def start(task: tasks.ElicitTask | None = None, config: SessionConfig | None = None,
              seed: int = 0, allowed_hosts: tuple[str, ...] = (), host: str = "127.0.0.1",
              **study: Any) -> Client:
        s = Study(task=task or tasks.builtin("tabletop"),
                  config=config or SessionConfig(queries=6, calibration_pairs=3),
                  seed=seed, **study)
        app = create_app(s, store, allowed_hosts=allowed_hosts, bound_host=host)
        server = BackgroundServer(app, host=host).start()
        servers.append(server)
        return Client(server.url, app)

    yield start
    for s in servers:
        s.stop()


@pytest.fixture()
def two_hosts(make_store: Any) -> Iterator[Any]:
    """``two_hosts(config, **study)`` -> clients of two apps sharing one database, each
    with its own repository (connections), session cache and locks, as two servers
    behind a load balancer have."""
    servers: list[BackgroundServer] = []

    def start(config: SessionConfig, **study: Any) -> tuple[Client, Client]:
        clients = []
        for _ in range(2):
            s = Study(task=tasks.builtin("tabletop"), config=config, **study)
            app = create_app(s, make_store())
            server = BackgroundServer(app).start()
            servers.append(server)
            clients.append(Client(server.url, app))
        return clients[0], clients[1]

    yield start
    for server in servers:
        server.stop()


@pytest.fixture()
def rows(store: Store) -> Any:
    """``rows()`` -> every row of the test's records, per table."""
    return store.dump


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


