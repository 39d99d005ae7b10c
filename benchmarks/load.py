"""Load test of ``uupl serve`` on loopback: many simulated participants at once.

Each participant is a thread with its own keep-alive connection. It starts a session
(calibration skipped), then answers every query; before each answer it waits a random
1-3 s, as people do (``--no-wait``: at once, for the throughput ceiling). Reported: answers
per second, and p50 / p95 / p99 latency of the answers, with each session's last answer
(which ends it) also on its own; connection errors.

``--kill-worker`` SIGKILLs one worker halfway through. A request cut off that way is not
acknowledged, and the participant sends it again (a page would, after its error), so
those count as ``retried``, not as errors. At the end every acknowledged answer must be
stored exactly once, and every session must show its pending query (or be done).

    python benchmarks/load.py --participants 200 --workers 2 --database postgresql://...
    python benchmarks/load.py --participants 200                     # SQLite, one worker
    python benchmarks/load.py --quick                                # 20 participants

Results go to ``benchmarks/results/load-<store>-<workers>w[-nowait][-kill].json``.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import random
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"


class Participant(threading.Thread):
    """One simulated participant on its own connection."""

    def __init__(self, k: int, port: int, answers: int, wait: bool, start_at: float,
                 seed: int) -> None:
        super().__init__(daemon=True)
        self.k, self.port, self.answers, self.wait = k, port, answers, wait
        self.start_at = start_at
        self.rng = random.Random(seed * 100_003 + k)
        self.latencies: list[float] = []
        self.last: float | None = None
        self.acked: list[tuple[int, str, int]] = []
        self.errors: list[str] = []
        self.retried = 0
        self.token = ""
        self.session = ""
        self.conn: http.client.HTTPConnection | None = None

    def call(self, method: str, path: str, body: Any = None) -> tuple[int, Any]:
        data = None if body is None else json.dumps(body)
        headers = {"Content-Type": "application/json"} if data is not None else {}
        for attempt in range(20):
            try:
                if self.conn is None:
                    self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=60)
                self.conn.request(method, path, body=data, headers=headers)
                r = self.conn.getresponse()
                raw = r.read()
                return r.status, json.loads(raw) if raw else None
            except (ConnectionError, http.client.HTTPException, TimeoutError, OSError) as e:
                self.conn = None
                if not KILLED.is_set() or attempt == 19:
                    self.errors.append(f"{type(e).__name__}: {e}")
                    raise
                self.retried += 1
                time.sleep(0.2)
        raise AssertionError("unreachable")

    def run(self) -> None:
        try:
            time.sleep(max(0.0, self.start_at - time.monotonic()))
            # a key of this start, so a resend after a cut-off reply gets the same session
            key = "".join(self.rng.choice("abcdefghijklmnopqrstuvwxyz0123456789")
                          for _ in range(32))
            status, st = self.call("POST", "/api/sessions",
                                   {"participant": f"load{self.k:04d}", "key": key})
            if status != 200:
                self.errors.append(f"start: {status} {st}")
                return
            self.token, self.session = st["token"], st["session"]
            while st["phase"] == "learning" and st["pending"] is not None:
                q = st["pending"]
                if self.wait:
                    time.sleep(self.rng.uniform(1.0, 3.0))
                answer = (q["index"], self.rng.choice("ab"), self.rng.randint(1, 4))
                t0 = time.perf_counter()
                status, st = self.call("POST", f"/api/sessions/{self.token}/answers",
                                       {"query": answer[0], "choice": answer[1],
                                        "level": answer[2]})
                dt = time.perf_counter() - t0
                if status == 409 and st["error"]["code"] in ("already_answered",
                                                              "wrong_phase"):
                    # sent again after a cut-off reply that had been stored: read the state
                    status, st = self.call("GET", f"/api/sessions/{self.token}")
                    self.acked.append(answer)
                    continue
                if status != 200:
                    self.errors.append(f"answer: {status} {st}")
                    return
                self.acked.append(answer)
                self.latencies.append(dt)
                if st["phase"] == "done":
                    self.last = dt
        except Exception as e:  # noqa: BLE001 - counted
            if not self.errors:
                self.errors.append(f"{type(e).__name__}: {e}")


KILLED = threading.Event()


def percentile(values: list[float], p: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, int(round(p / 100 * (len(s) - 1))))]


def workers_of(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
                out.append(int(child))
    return out


def check_records(args: argparse.Namespace, data: str,
                  people: list[Participant]) -> dict[str, Any]:
    """Every acknowledged answer stored exactly once; every session resumable."""
    from uupl.elicit.store import open_store

    store = open_store(data, args.database)
    lost = duplicated = unresumable = 0
    try:
        for p in people:
            if not p.session:
                continue
            stored = [(q["idx"], q["choice"], q["level"]) for q in store.queries(p.session)
                      if q["choice"] is not None]
            lost += len(set(p.acked) - set(stored))
            duplicated += len(stored) - len(set(stored))
            row = store.session(p.session)
            pending = [q for q in store.queries(p.session) if q["choice"] is None]
            if row["phase"] != "done" and len(pending) != 1:
                unresumable += 1
    finally:
        store.close()
    return {"lost": lost, "duplicated": duplicated, "unresumable": unresumable}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--participants", type=int, default=200)
    ap.add_argument("--answers", type=int, default=10, help="answers per session (10)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--database", default=None, help="postgresql://... (default: SQLite)")
    ap.add_argument("--task", default="tabletop")
    ap.add_argument("--no-wait", action="store_true", help="answer at once (the ceiling)")
    ap.add_argument("--kill-worker", action="store_true",
                    help="SIGKILL one worker halfway through")
    ap.add_argument("--ramp", type=float, default=2.0,
                    help="seconds over which participants arrive (2)")
    ap.add_argument("--quick", action="store_true", help="20 participants, 4 answers")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="result file (default: benchmarks/results)")
    args = ap.parse_args(argv)
    if args.quick:
        args.participants, args.answers = 20, 4
    data = tempfile.mkdtemp(prefix="uupl-load-")
    cmd = [sys.executable, "-m", "uupl", "serve", "--task", args.task, "--calibration",
           "skip", "--queries", str(args.answers), "--port", "0", "--workers",
           str(args.workers), "--data", data]
    if args.database:
        cmd += ["--database", args.database]
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              start_new_session=True)
    assert server.stdout is not None
    line = server.stdout.readline()
    m = re.search(r"http://127\.0\.0\.1:(\d+)/", line)
    if m is None:
        server.kill()
        raise SystemExit(f"uupl serve printed {line!r}")
    port = int(m.group(1))
    threading.Thread(target=lambda: [None for _ in server.stdout], daemon=True).start()  # type: ignore[union-attr]
    t_start = time.monotonic() + 0.5
    people = [Participant(k, port, args.answers, not args.no_wait,
                          t_start + args.ramp * k / max(1, args.participants), args.seed)
              for k in range(args.participants)]
    for p in people:
        p.start()
    killed_at = None
    if args.kill_worker:
        total = args.participants * args.answers
        while sum(len(p.acked) for p in people) < total // 2 and any(p.is_alive() for p in people):
            time.sleep(0.05)
        victims = workers_of(server.pid)
        if victims:
            KILLED.set()
            os.kill(victims[0], signal.SIGKILL)
            killed_at = sum(len(p.acked) for p in people)
    for p in people:
        p.join(timeout=600)
    elapsed = time.monotonic() - t_start
    os.killpg(server.pid, signal.SIGINT)
    try:
        server.wait(30)
    except subprocess.TimeoutExpired:
        os.killpg(server.pid, signal.SIGKILL)
    lat = [x for p in people for x in p.latencies]
    last = [p.last for p in people if p.last is not None]
    records = check_records(args, data, people)
    result = {
        "store": "postgresql" if args.database else "sqlite", "workers": args.workers,
        "participants": args.participants, "answers_per_session": args.answers,
        "wait": not args.no_wait, "kill_worker": args.kill_worker, "killed_after": killed_at,
        "seconds": round(elapsed, 2), "answers": len(lat),
        "answers_per_s": round(len(lat) / elapsed, 1),
        "p50_ms": round(1000 * percentile(lat, 50), 1),
        "p95_ms": round(1000 * percentile(lat, 95), 1),
        "p99_ms": round(1000 * percentile(lat, 99), 1),
        "last_p50_ms": round(1000 * percentile(last, 50), 1),
        "last_p99_ms": round(1000 * percentile(last, 99), 1),
        "finished_sessions": len(last),
        "connection_errors": sum(len(p.errors) for p in people),
        "retried": sum(p.retried for p in people), **records,
        "cores": os.cpu_count(),
    }
    print(json.dumps(result, indent=1))
    name = (f"load-{result['store']}-{args.workers}w{'' if result['wait'] else '-nowait'}"
            f"{'-kill' if args.kill_worker else ''}{'-quick' if args.quick else ''}.json")
    out = Path(args.out) if args.out else RESULTS / name
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    errors = [e for p in people for e in p.errors][:5]
    if errors:
        print("first errors:", errors, file=sys.stderr)
    ok = (records["lost"] == records["duplicated"] == records["unresumable"] == 0
          and result["connection_errors"] == 0)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
