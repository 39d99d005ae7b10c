"""``uupl elicit`` driven through a pseudo-terminal: calibrate, answer, kill the process,
start it again, finish; the resumed query is the pending one and every answer is stored."""

from __future__ import annotations

import os
import re
import select
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="needs a POSIX pty")


class Pty:
    """A child process on a pseudo-terminal, with ``expect`` and ``send``."""

    def __init__(self, args: list[str]) -> None:
        master, slave = os.openpty()
        env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="100")
        self.proc = subprocess.Popen(args, stdin=slave, stdout=slave, stderr=slave,
                                     start_new_session=True, env=env, close_fds=True)
        os.close(slave)
        self.fd = master
        self.buf = ""

    def expect(self, pattern: str, timeout: float = 30.0) -> re.Match[str]:
        """Reads until ``pattern`` matches; returns the match and drops the text up to it."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        while True:
            m = rx.search(self.buf)
            if m:
                self.buf = self.buf[m.end():]
                return m
            left = end - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out waiting for {pattern!r}; got:\n{self.buf}")
            r, _, _ = select.select([self.fd], [], [], left)
            if r:
                try:
                    chunk = os.read(self.fd, 65536)
                except OSError:  # the child closed the terminal
                    chunk = b""
                if not chunk:
                    raise AssertionError(f"process ended before {pattern!r}; got:\n{self.buf}")
                self.buf += chunk.decode("utf-8", "replace").replace("\r\n", "\n")

    def send(self, line: str) -> None:
        os.write(self.fd, (line + "\n").encode())

    def kill(self) -> None:
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        os.close(self.fd)

    def wait(self, timeout: float = 30.0) -> int:
        code = self.proc.wait(timeout)
        os.close(self.fd)
        return code


def level_for(a: float, b: float) -> str:
    gap = abs(a - b)
    return "1" if gap > 50 else "2" if gap > 25 else "3" if gap > 8 else "4"


QUERY = r"Query (\d+) · (\d+) answers so far[^\n]*\n  A: temperature ([\d.]+) °C\n" \
        r"  B: temperature ([\d.]+) °C\n"


def test_terminal_session_survives_a_kill(tmp_path: Path) -> None:
    data = tmp_path / "data"
    cmd = [sys.executable, "-m", "uupl", "elicit", "--task", "thermal", "--data", str(data),
           "--participant", "p1", "--calibration-pairs", "3", "--queries", "6", "--seed", "1"]
    t = Pty(cmd)
    t.expect(r"session p1-1 \(participant p1, task thermal\)")
    t.expect(r"\[c\] calibrate now \(3 pairs\)  \[s\] skip calibration\n> ")
    t.send("c")
    for k in range(1, 4):
        m = t.expect(rf"Calibration pair {k} of 3\n  Option A: score +([\d.]+)[^\n]*\n"
                     r"  Option B: score +([\d.]+)")
        t.expect(r"q quit\)\n> ")
        if k == 1:
            t.send("7")
            t.expect(r"! type a level 1-4")
            t.expect(rf"Calibration pair {k} of 3")
            t.expect(r"> ")
        t.send(level_for(float(m.group(1)), float(m.group(2))))
    answers = []
    for k in range(1, 4):
        m = t.expect(QUERY)
        assert int(m.group(1)) == k and int(m.group(2)) == k - 1
        t.expect(r"m map, q quit\)\n> ")
        a, b = float(m.group(3)), float(m.group(4))
        choice = "a" if abs(a - 21) < abs(b - 21) else "b"
        if k == 1:
            t.send("zz")
            t.expect(r"! type a or b, then a level 1-4")
            t.expect(QUERY)
            t.expect(r"> ")
            t.send("m")
            t.expect(r"learned mean  \|")
            t.expect(QUERY)
            t.expect(r"> ")
        if k == 2:  # the choice first, then the level at its own prompt
            t.send(choice)
            t.expect(r"How sure\? 1 very confident")
            t.send("3")
            answers.append((choice, 3))
        else:
            t.send(f"{choice}2")
            answers.append((choice, 2))
    pending = t.expect(QUERY)
    t.expect(r"> ")
    t.kill()  # no goodbye: SIGKILL while the fourth query is on screen

    c = sqlite3.connect(data / "uupl.sqlite3")
    stored = c.execute("SELECT choice, level FROM queries WHERE session_id = 'p1-1' AND "
                       "choice IS NOT NULL ORDER BY idx").fetchall()
    assert stored == answers
    c.close()

    t = Pty(cmd)
    t.expect(r"session p1-1 ")
    resumed = t.expect(QUERY)
    assert resumed.groups() == pending.groups()  # the same query, same temperatures
    t.expect(r"> ")
    t.send("a1")
    answers.append(("a", 1))
    for _ in range(2):
        t.expect(QUERY)
        t.expect(r"> ")
        t.send("b4")
        answers.append(("b", 4))
    t.expect(r"Done: 6 answers\. Best point: temperature ([\d.]+) °C")
    t.expect(r"Written to .*p1-1: model\.json, answers\.csv")
    assert t.wait() == 0

    c = sqlite3.connect(data / "uupl.sqlite3")
    stored = c.execute("SELECT choice, level FROM queries WHERE session_id = 'p1-1' AND "
                       "choice IS NOT NULL ORDER BY idx").fetchall()
    n_cal = c.execute("SELECT COUNT(*) FROM calibration_pairs WHERE level IS NOT NULL"
                      ).fetchone()[0]
    phase = c.execute("SELECT phase FROM sessions WHERE id = 'p1-1'").fetchone()[0]
    c.close()
    assert stored == answers and n_cal == 3 and phase == "done"
    assert (data / "sessions" / "p1-1" / "learned.png").is_file()


def test_terminal_quit_and_end_of_input(tmp_path: Path) -> None:
    data = tmp_path / "data"
    cmd = [sys.executable, "-m", "uupl", "elicit", "--task", "tabletop", "--data", str(data),
           "--participant", "p2", "--calibration", "skip", "--queries", "3"]
    t = Pty(cmd)
    t.expect(r"Query 1 ")
    t.expect(r"\|[.AB]+\|")  # the table picture with both points
    t.expect(r"> ")
    t.send("b2")
    t.expect(r"Query 2 ")
    t.expect(r"> ")
    t.send("q")
    t.expect(r"left session p2-1 after 1 answers")
    assert t.wait() == 0
    done = subprocess.run(cmd, input="a1\na1\n", capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "Done: 3 answers" in done.stdout, done.stdout


def test_terminal_says_the_answer_is_saved_when_the_end_fails(tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    (data / "sessions").write_text("not a folder")  # the outputs cannot be written
    cmd = [sys.executable, "-m", "uupl", "elicit", "--task", "thermal", "--data", str(data),
           "--participant", "p3", "--calibration", "skip", "--queries", "1"]
    failed = subprocess.run(cmd, input="a1\n", capture_output=True, text=True, timeout=60)
    assert failed.returncode == 1, failed.stdout + failed.stderr
    assert "every answer is saved" in failed.stdout and "Traceback" not in failed.stderr
    assert "run the same command to try again" in failed.stdout
    (data / "sessions").unlink()
    done = subprocess.run(cmd, input="", capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "Done: 1 answers" in done.stdout, done.stdout
