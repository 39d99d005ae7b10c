"""Load test of ``uupl serve`` on loopback: many simulated participants at once, each
through the whole flow of a study.

Each participant is a thread with its own keep-alive connection. It starts a session,
agrees to the consent text, answers the calibration pairs (``--calibration-pairs``, 3),
then every query (``--queries`` learned from, 10, plus one repeat and one dominated-pair
check) until the session finishes, and reads the finish page's state. Before each answer
it waits a random 1-3 s, as people do (``--no-wait``: at once, for the throughput
ceiling). The answers are random, so the load depends on no task the server was tuned on.

Reported, for the answers (calibration pairs and queries): answers per second and the
p50 / p95 / p99 of the time until the answer is acknowledged (``ack``), and of the time
until the next question is in hand (``next``: the acknowledgement, and if its reply says
the next question is still being prepared, the request that fetches it); each session's
last answer (which ends it) on its own; connection errors; and CPU seconds per answer of
the server's processes, of PostgreSQL's and of this client (``/proc``, ``getrusage``).

``--compete N`` runs N CPU-bound processes (a pure-Python busy loop each) beside the
server for the whole run: what a shared machine looks like. ``--kill-worker`` SIGKILLs
one worker halfway through. A request cut off that way is not acknowledged, and the
participant sends it again (a page would, after its error), so those count as
``retried``, not as errors. At the end every acknowledged answer must be stored exactly
once, and every session must show its pending pair or query (or be done).

    python benchmarks/load.py --participants 200 --workers 2 --database postgresql://...
    python benchmarks/load.py --participants 200 --workers 2 --database ... --compete 1
    python benchmarks/load.py --participants 200                     # SQLite, one worker
    python benchmarks/load.py --quick                                # 20 participants

Results go to ``benchmarks/results/load-<store>-<workers>w[-nowait][-kill][-compete<N>]
.json``.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import random
import re
import resource
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"

STUDY = """title = "load benchmark"
seed = {seed}
[task]
builtin = "{task}"
[session]
calibration = "run"
calibration_pairs = {pairs}
queries = {queries}
repeat_checks = [{repeat}]
dominated_checks = [{dominated}]
monotone = {{x = "higher"}}
[text]
consent = "This is a load test."
debrief = "Done."
[completion]
code = "LOAD1"
"""

KILLED = threading.Event()


class Participant(threading.Thread):
    """One simulated participant on its own connection."""

    def __init__(self, k: int, port: int, wait: bool, start_at: float, seed: int,
                 run: str) -> None:
        super().__init__(daemon=True)
        self.k, self.port, self.wait, self.run_id = k, port, wait, run
        self.start_at = start_at
        self.rng = random.Random(seed * 100_003 + k)
        #: (kind, seconds until acknowledged, seconds until the next question was in hand,
        #: when it was sent: seconds since the run began)
        self.timings: list[tuple[str, float, float, float]] = []
        self.last: float | None = None
        self.acked: list[tuple[str, int, str, int]] = []
        self.errors: list[str] = []
        self.retried = 0
        self.polls = 0
        self.completed = False
        self.token = ""
        self.session = ""
        self.conn: http.client.HTTPConnection | None = None

    def call(self, method: str, path: str, body: Any = None) -> tuple[int, Any]:
        data = None if body is None else json.dumps(body)
        headers = {"Content-Type": "application/json"} if data is not None else {}
        for attempt in range(20):
            try:
                if self.conn is None:
                    self.conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=120)
                self.conn.request(method, path, body=data, headers=headers)
                r = self.conn.getresponse()
                raw = r.read()
                if r.getheader("Connection", "").lower() == "close":
                    self.conn.close()
                    self.conn = None
                return r.status, json.loads(raw) if raw else None
            except (ConnectionError, http.client.HTTPException, TimeoutError, OSError) as e:
                if self.conn is not None:
                    self.conn.close()
                self.conn = None
                if not KILLED.is_set() or attempt == 19:
                    self.errors.append(f"{type(e).__name__}: {e}")
                    raise
                self.retried += 1
                time.sleep(0.2)
        raise AssertionError("unreachable")

    def ready(self, st: dict[str, Any]) -> dict[str, Any]:
        """The state once its next question (or the end) is in hand: while the reply says
        the next one is being prepared, ask for it (the server holds that request until
        it is ready)."""
        while st.get("preparing"):
            self.polls += 1
            status, st = self.call("GET", f"/api/sessions/{self.token}?wait=10")
            if status != 200:
                raise RuntimeError(f"state: {status} {st}")
        return st

    def send(self, kind: str, path: str, body: dict[str, Any],
             key: tuple[str, int, str, int]) -> dict[str, Any]:
        """One timed answer; a resend after a cut-off reply is the same answer again."""
        if self.wait:
            time.sleep(self.rng.uniform(1.0, 3.0))
        t0 = time.perf_counter()
        status, st = self.call("POST", path, body)
        ack = time.perf_counter() - t0
        if status != 200:
            raise RuntimeError(f"{kind}: {status} {st}")
        self.acked.append(key)
        st = self.ready(st)
        self.timings.append((kind, ack, time.perf_counter() - t0,
                             time.monotonic() - self.start_at))
        if st["phase"] == "done":
            self.last = ack
        return st

    def run(self) -> None:
        try:
            time.sleep(max(0.0, self.start_at - time.monotonic()))
            # a key of this start, so a resend after a cut-off reply gets the same session
            key = "".join(self.rng.choice("abcdefghijklmnopqrstuvwxyz0123456789")
                          for _ in range(32))
            status, st = self.call("POST", "/api/sessions",
                                   {"participant": f"load-{self.run_id}-{self.k:04d}",
                                    "key": key})
            if status != 200:
                raise RuntimeError(f"start: {status} {st}")
            self.token, self.session = st["token"], st["session"]
            base = f"/api/sessions/{self.token}"
            status, st = self.call("POST", base + "/consent", {})
            if status != 200:
                raise RuntimeError(f"consent: {status} {st}")
            st = self.ready(st)
            while st["phase"] in ("calibration", "learning") and st["pending"] is not None:
                p = st["pending"]
                level = self.rng.randint(1, 4)
                if p["kind"] == "calibration":
                    st = self.send("calibration", base + "/calibration/answers",
                                   {"index": p["index"], "level": level},
                                   ("calibration", p["index"], "", level))
                else:
                    choice = self.rng.choice("ab")
                    st = self.send("query", base + "/answers",
                                   {"query": p["index"], "choice": choice, "level": level},
                                   ("query", p["index"], choice, level))
            if st["phase"] != "done":
                raise RuntimeError(f"stopped in phase {st['phase']}: {st.get('warning')}")
            status, st = self.call("GET", base)  # the finish page
            self.completed = status == 200 and (st.get("completion") or {}).get(
                "code") == "LOAD1"
        except Exception as e:  # noqa: BLE001 - counted
            if not self.errors:
                self.errors.append(f"{type(e).__name__}: {e}")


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


def _stat(pid: int) -> tuple[int, str, float]:
    """``(parent pid, command name, CPU seconds)`` of a process from ``/proc``."""
    text = Path(f"/proc/{pid}/stat").read_text()
    name = text[text.index("(") + 1:text.rindex(")")]
    fields = text[text.rindex(")") + 2:].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return int(fields[1]), name, (int(fields[11]) + int(fields[12])) / ticks


def drawing_cpu_seconds(root: int) -> float:
    """CPU seconds used so far by the processes below ``root`` that run at Linux's
    ``SCHED_IDLE`` priority (the server's figure processes)."""
    total = 0.0
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            text = (entry / "stat").read_text()
        except OSError:
            continue
        fields = text[text.rindex(")") + 2:].split()
        if len(fields) > 38 and fields[38] == "5":  # policy 5: SCHED_IDLE
            pid = int(entry.name)
            while pid > 1 and pid != root:
                try:
                    pid = _stat(pid)[0]
                except (OSError, ValueError):
                    break
            if pid == root:
                total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def cpu_seconds(root: int | None = None, name: str | None = None) -> float:
    """CPU seconds used so far by ``root`` and its descendants, or by every process
    called ``name``."""
    procs: dict[int, tuple[int, str, float]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                procs[int(entry.name)] = _stat(int(entry.name))
            except (OSError, ValueError):
                continue
    if name is not None:
        return sum(cpu for _, n, cpu in procs.values() if n == name)
    tree, grew = {root}, True
    while grew:
        more = {pid for pid, (ppid, _, _) in procs.items() if ppid in tree} - tree
        grew = bool(more)
        tree |= more
    return sum(procs[p][2] for p in tree if p in procs)


def process_table() -> dict[int, tuple[int, str, float]]:
    """``pid -> (parent pid, command name, CPU seconds)`` of every process."""
    procs: dict[int, tuple[int, str, float]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                procs[int(entry.name)] = _stat(int(entry.name))
            except (OSError, ValueError):
                continue
    return procs


def foreign_cpu(before: dict[int, tuple[int, str, float]],
                after: dict[int, tuple[int, str, float]]) -> dict[str, float]:
    """CPU seconds that processes other than this run's (this client and its
    descendants, PostgreSQL) used between the two tables, by command name: a build or a
    test beside the run shows up here (a process that ended meanwhile does not)."""
    mine, grew = {os.getpid()}, True
    while grew:
        more = {pid for pid, (ppid, _, _) in after.items() if ppid in mine} - mine
        grew = bool(more)
        mine |= more
    out: dict[str, float] = {}
    for pid, (_, name, cpu) in after.items():
        if pid in mine or name == "postgres":
            continue
        used = cpu - (before[pid][2] if pid in before else 0.0)
        if used > 0.05:
            out[name] = round(out.get(name, 0.0) + used, 1)
    return dict(sorted(out.items(), key=lambda kv: -kv[1])[:5])


def machine_cpu_seconds() -> float:
    """CPU seconds the whole machine has spent busy (``/proc/stat``: user, nice,
    system, irq, softirq, steal)."""
    fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    busy = sum(int(fields[k]) for k in (0, 1, 2, 5, 6, 7) if k < len(fields))
    return busy / os.sysconf("SC_CLK_TCK")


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
            queries = store.queries(p.session)
            pairs = store.calibration_pairs(p.session)
            stored = [("query", q.idx, q.choice, q.level) for q in queries
                      if q.choice is not None]
            stored += [("calibration", c.idx, "", c.level) for c in pairs
                       if c.level is not None]
            lost += len(set(p.acked) - set(stored))
            duplicated += len(stored) - len(set(stored))
            row = store.session(p.session)
            pending = ([q for q in queries if q.choice is None]
                       + [c for c in pairs if c.level is None and row.phase ==
                          "calibration"])
            if row.phase != "done" and len(pending) != 1:
                unresumable += 1
    finally:
        store.close()
    return {"lost": lost, "duplicated": duplicated, "unresumable": unresumable}


def shown_command(argv: list[str]) -> str:
    """The command line of this run, as the README shows it (the throwaway server's URL
    as the variable it came from, no result path)."""
    words, skip = [], False
    for w in argv:
        if skip:
            skip = False
            continue
        if w == "--out":
            skip = True
            continue
        if os.environ.get("UUPL_TEST_POSTGRES") and w == os.environ["UUPL_TEST_POSTGRES"]:
            w = '"$UUPL_TEST_POSTGRES"'
        words.append(w)
    return " ".join(["python", "benchmarks/load.py", *words])


def summary(values: list[float], prefix: str) -> dict[str, float]:
    return {f"{prefix}p{p}_ms": round(1000 * percentile(values, p), 1) for p in (50, 95, 99)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--participants", type=int, default=200)
    ap.add_argument("--queries", type=int, default=10,
                    help="queries learned from per session (10), plus the two checks")
    ap.add_argument("--calibration-pairs", type=int, default=3)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--database", default=None, help="postgresql://... (default: SQLite)")
    ap.add_argument("--task", default="tabletop")
    ap.add_argument("--no-wait", action="store_true", help="answer at once (the ceiling)")
    ap.add_argument("--kill-worker", action="store_true",
                    help="SIGKILL one worker halfway through")
    ap.add_argument("--compete", type=int, default=0, metavar="N",
                    help="run N CPU-bound processes beside the server (0)")
    ap.add_argument("--ramp", type=float, default=2.0,
                    help="seconds over which participants arrive (2)")
    ap.add_argument("--quick", action="store_true",
                    help="20 participants, 2 calibration pairs, 4 queries")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="result file (default: benchmarks/results)")
    args = ap.parse_args(argv)
    if args.quick:
        args.participants, args.queries, args.calibration_pairs = 20, 4, 2
    data = tempfile.mkdtemp(prefix="uupl-load-")
    study = Path(data) / "study.toml"
    study.write_text(STUDY.format(seed=args.seed, task=args.task, pairs=args.calibration_pairs,
                                  queries=args.queries, repeat=max(2, args.queries // 2),
                                  dominated=max(1, args.queries // 3)))
    per_session = args.calibration_pairs + args.queries + 2
    cmd = [sys.executable, "-m", "uupl", "serve", "--study", str(study), "--port", "0",
           "--workers", str(args.workers), "--data", data]
    if args.database:
        cmd += ["--database", args.database]
    competitors = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                   for _ in range(args.compete)]
    server = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                              start_new_session=True)
    try:
        assert server.stdout is not None
        line = server.stdout.readline()
        m = re.search(r"http://127\.0\.0\.1:(\d+)/", line)
        if m is None:
            raise SystemExit(f"uupl serve printed {line!r}")
        port = int(m.group(1))
        log: list[str] = []
        threading.Thread(target=lambda: log.extend(server.stdout),  # type: ignore[arg-type]
                         daemon=True).start()
        deadline = time.monotonic() + 60  # every worker up: the first request answered
        while True:
            try:
                c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
                c.request("GET", "/api/config")
                if c.getresponse().status == 200:
                    break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        time.sleep(1.0)
        t_start = time.monotonic() + 0.5
        table0 = process_table()
        drawing0 = drawing_cpu_seconds(server.pid)
        cpu0 = (cpu_seconds(server.pid), cpu_seconds(name="postgres"),
                resource.getrusage(resource.RUSAGE_SELF), machine_cpu_seconds(),
                sum(cpu_seconds(c.pid) for c in competitors))
        run = os.urandom(4).hex()  # new participants, also in a database used before
        people = [Participant(k, port, not args.no_wait,
                              t_start + args.ramp * k / max(1, args.participants), args.seed,
                              run)
                  for k in range(args.participants)]
        for p in people:
            p.start()
        killed_at = None
        if args.kill_worker:
            total = args.participants * per_session
            while (sum(len(p.acked) for p in people) < total // 2
                   and any(p.is_alive() for p in people)):
                time.sleep(0.05)
            victims = workers_of(server.pid)
            if victims:
                KILLED.set()
                os.kill(victims[0], signal.SIGKILL)
                killed_at = sum(len(p.acked) for p in people)
        for p in people:
            p.join(timeout=900)
        elapsed = time.monotonic() - t_start
        ru = resource.getrusage(resource.RUSAGE_SELF)
        cpu_server = cpu_seconds(server.pid) - cpu0[0]
        cpu_pg = cpu_seconds(name="postgres") - cpu0[1] if args.database else 0.0
        cpu_client = (ru.ru_utime + ru.ru_stime) - (cpu0[2].ru_utime + cpu0[2].ru_stime)
        cpu_compete = sum(cpu_seconds(c.pid) for c in competitors) - cpu0[4]
        foreign = foreign_cpu(table0, process_table())
        cpu_drawing = drawing_cpu_seconds(server.pid) - drawing0
        # whatever else ran meanwhile (a quiet machine: about 0)
        cpu_other = (machine_cpu_seconds() - cpu0[3] - cpu_server - cpu_pg - cpu_client
                     - cpu_compete)
    finally:
        for c in competitors:
            c.kill()
            c.wait()
        t_stop = time.monotonic()
        os.killpg(server.pid, signal.SIGINT)
        try:
            server.wait(600)  # a clean stop writes every finished session's files first
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)
        stop_s = time.monotonic() - t_stop
    timings = [t for p in people for t in p.timings]
    ack = [a for _, a, _, _ in timings]
    nxt = [n for _, _, n, _ in timings]
    last = [p.last for p in people if p.last is not None]
    records = check_records(args, data, people)
    n = len(timings)
    result = {
        "store": "postgresql" if args.database else "sqlite", "workers": args.workers,
        "participants": args.participants, "answers_per_session": per_session,
        "calibration_pairs": args.calibration_pairs, "queries": args.queries,
        "wait": not args.no_wait, "kill_worker": args.kill_worker, "killed_after": killed_at,
        "compete": args.compete, "seconds": round(elapsed, 2), "answers": n,
        "answers_per_s": round(n / elapsed, 1),
        **summary(ack, ""),
        **summary([a for k, a, _, _ in timings if k == "calibration"], "calibration_"),
        **summary([a for k, a, _, _ in timings if k == "query"], "query_"),
        # the first 10 s hold every start, consent and first answer at once
        **summary([a for _, a, _, at in timings if at < 10], "first10s_"),
        **summary([a for _, a, _, at in timings if at >= 10], "after10s_"),
        **summary(nxt, "next_"),
        "last_p50_ms": round(1000 * percentile(last, 50), 1),
        "last_p99_ms": round(1000 * percentile(last, 99), 1),
        "polls": sum(p.polls for p in people),
        "finished_sessions": len(last),
        "completed": sum(p.completed for p in people),
        "connection_errors": sum(len(p.errors) for p in people),
        "retried": sum(p.retried for p in people), **records,
        "cpu_ms_per_answer": {
            "server": round(1000 * cpu_server / max(n, 1), 2),
            # of which the figures (drawn at idle priority, so mostly after a busy run)
            "server_figures": round(1000 * cpu_drawing / max(n, 1), 2),
            "postgres": round(1000 * cpu_pg / max(n, 1), 2),
            "client": round(1000 * cpu_client / max(n, 1), 2)},
        "cpu_seconds": {"server": round(cpu_server, 1), "figures": round(cpu_drawing, 1),
                        "postgres": round(cpu_pg, 1),
                        "client": round(cpu_client, 1), "competing": round(cpu_compete, 1),
                        "other": round(cpu_other, 1), "foreign": foreign,
                        "machine": round(elapsed * (os.cpu_count() or 1), 1)},
        "stop_seconds": round(stop_s, 2),
        "server_log_lines": len(log),
        "cores": os.cpu_count(),
        "command": shown_command(argv or sys.argv[1:]),
    }
    print(json.dumps(result, indent=1))
    name = (f"load-{result['store']}-{args.workers}w{'' if result['wait'] else '-nowait'}"
            f"{'-kill' if args.kill_worker else ''}"
            f"{f'-compete{args.compete}' if args.compete else ''}"
            f"{'-quick' if args.quick else ''}.json")
    out = Path(args.out) if args.out else RESULTS / name
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    errors = [e for p in people for e in p.errors][:5]
    if errors:
        print("first errors:", errors, file=sys.stderr)
    if log:
        print("server log (last lines):", "".join(log[-5:]), file=sys.stderr)
    ok = (records["lost"] == records["duplicated"] == records["unresumable"] == 0
          and result["connection_errors"] == 0 and result["completed"] == args.participants)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
