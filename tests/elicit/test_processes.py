"""The processes of ``uupl serve``: a supervisor of ``--workers N`` killed with SIGKILL
takes its workers (and their drawing processes) with it, so a restart binds the port; a
clean stop (SIGINT) writes every finished session's files first and leaves no process
behind; and a server started on records with finished sessions that lack their files
writes them without being asked."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from uupl.elicit import SessionConfig, outputs, tasks
from uupl.elicit.app import create_app
from uupl.elicit.server import BackgroundServer
from uupl.elicit.store import SqliteStore
from uupl.elicit.study import Study

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")


def descendants(pid: int) -> set[int]:
    """Every live process below ``pid``."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                text = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(text[text.rindex(")") + 2:].split()[1])
    out, grew = {pid}, True
    while grew:
        more = {p for p, pp in parents.items() if pp in out} - out
        grew = bool(more)
        out |= more
    return out - {pid}


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1][0] != "Z"
    except (OSError, IndexError):
        return False


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Serve:
    """``uupl serve`` as a child process in its own session (killed at the end)."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "uupl", "serve", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, start_new_session=True)
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        if m is None:
            self.kill()
            raise AssertionError(f"uupl serve printed {line!r}")
        self.url = m.group(1)

    def post(self, path: str, body: dict[str, Any]) -> dict[str, Any]:
        req = urllib.request.Request(self.url + path, data=json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(req, timeout=60) as r:
            return json.loads(r.read())  # type: ignore[no-any-return]

    def ready(self, token: str, st: dict[str, Any]) -> dict[str, Any]:
        while st.get("preparing"):
            with urllib.request.urlopen(self.url + f"api/sessions/{token}?wait=10",
                                        timeout=60) as r:
                st = json.loads(r.read())
        return st

    def finish_one(self, participant: str) -> str:
        """A session answered to its end; its id."""
        st = self.post("api/sessions", {"participant": participant})
        token = st["token"]
        st = self.ready(token, st)
        while st["phase"] != "done":
            st = self.ready(token, self.post(f"api/sessions/{token}/answers", {
                "query": st["pending"]["index"], "choice": "a", "level": 1}))
        return str(st["session"])

    def kill(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(10)


def wait_gone(pids: set[int], timeout: float) -> set[int]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and any(alive(p) for p in pids):
        time.sleep(0.1)
    return {p for p in pids if alive(p)}


def test_a_killed_supervisor_takes_its_workers_with_it(tmp_path: Path) -> None:
    port = free_port()
    args = ["--task", "thermal", "--calibration", "skip", "--queries", "1", "--data",
            str(tmp_path / "d"), "--workers", "2", "--port", str(port)]
    first = Serve(*args)
    try:
        for k in range(4):  # finished sessions: the workers' drawing processes start
            first.finish_one(f"w{k}")
        deadline = time.monotonic() + 30
        while len(descendants(first.proc.pid)) < 3 and time.monotonic() < deadline:
            time.sleep(0.1)
        below = descendants(first.proc.pid)
        assert len(below) >= 3, below  # two workers, a resource tracker, drawing processes
        os.kill(first.proc.pid, signal.SIGKILL)  # the supervisor alone
        first.proc.wait(10)
        left = wait_gone(below, 30)
        assert not left, [Path(f"/proc/{p}/cmdline").read_bytes() for p in left]
    finally:
        first.kill()
    second = Serve(*args)  # the port is free again
    try:
        assert second.url == f"http://127.0.0.1:{port}/"
        assert second.finish_one("w9").startswith("w9-")
    finally:
        second.kill()


@pytest.mark.parametrize(("workers", "ctrl_c"), [("1", True), ("2", True), ("2", False)])
def test_a_clean_stop_writes_the_files_and_leaves_no_process(tmp_path: Path, workers: str,
                                                             ctrl_c: bool) -> None:
    """SIGINT to the whole process group (Ctrl-C in a terminal) or to the supervisor
    alone (as a service manager sends it): the files of every finished session are
    written, nothing prints a traceback, and no process is left."""
    data = tmp_path / "d"
    server = Serve("--task", "tabletop", "--calibration", "skip", "--queries", "1", "--data",
                   str(data), "--workers", workers, "--port", "0")
    try:
        done = [server.finish_one(f"s{k}") for k in range(6)]
        below = descendants(server.proc.pid)
        if ctrl_c:
            os.killpg(server.proc.pid, signal.SIGINT)
        else:
            os.kill(server.proc.pid, signal.SIGINT)
        out = server.proc.communicate(timeout=120)[0]
    finally:
        server.kill()
    assert "every answer is saved" in out and "Traceback" not in out, out
    assert not wait_gone(below, 10)
    store = SqliteStore(data)
    try:
        for sid in done:
            assert sorted(store.file_names(sid)) == sorted(outputs.FILES), sid
            assert store.file(sid, "learned.png")[:4] == b"\x89PNG"  # type: ignore[index]
    finally:
        store.close()


def test_a_start_writes_the_files_a_killed_server_left_missing(tmp_path: Path) -> None:
    data = tmp_path / "d"
    store = SqliteStore(data)
    study = Study(task=tasks.builtin("thermal"),
                  config=SessionConfig(queries=1, calibration="skip"))
    with BackgroundServer(create_app(study, store)) as server:
        client_url = server.url
        req = urllib.request.Request(client_url + "api/sessions",
                                     data=b'{"participant": "m1"}',
                                     headers={"Content-Type": "application/json"})
        st = json.loads(urllib.request.urlopen(req, timeout=30).read())
        req = urllib.request.Request(
            client_url + f"api/sessions/{st['token']}/answers",
            data=json.dumps({"query": st["pending"]["index"], "choice": "a",
                             "level": 2}).encode(),
            headers={"Content-Type": "application/json"})
        assert json.loads(urllib.request.urlopen(req, timeout=30).read())["phase"] == "done"
    # as if the server had died before writing them
    with store.transaction() as c:
        c.execute("DELETE FROM files")
    assert store.sessions_missing_files(outputs.FILES) == ["m1-1"]
    store2 = SqliteStore(data)
    with BackgroundServer(create_app(study, store2)):
        deadline = time.monotonic() + 60
        while store.sessions_missing_files(outputs.FILES) and time.monotonic() < deadline:
            time.sleep(0.1)  # nobody asks for them: the start does it
    assert store.sessions_missing_files(outputs.FILES) == []
    assert sorted(store.file_names("m1-1")) == sorted(outputs.FILES)
    store.close()
