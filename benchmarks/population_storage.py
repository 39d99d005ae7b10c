"""The storage of a study's population snapshots (``[population]`` in a study file).

What is measured
----------------
A study of the built-in ``tabletop`` task (``calibration = "skip"``, ``--queries``
answers per session, ``[population] min_sessions = 10, refresh = 3``) in a fresh SQLite
data folder: ``--sessions`` participants (40) finish one after another, each answering
by a fixed taste (``-(x - 2)^2 - y^2`` in model coordinates, level cycling 1, 2, 3),
and after each one the builder is asked for a snapshot
(:meth:`~uupl.elicit.population.PopulationBuilder.refresh`), so 40 sessions give the
first snapshot at 10 and then one every 3: 11 snapshots (10 refreshes).

Printed: the snapshots, the bytes their rows hold (the sum of the lengths of every
text column of ``populations``, and of ``population_models`` where the store has one),
the share of those bytes that are models; the model snapshots (table ``snapshots``, one
per answer), how many start from a prior, the bytes they hold as stored (with schema 7,
their ``model_json`` plus the prior's rows in ``model_parts``) and the bytes of the same
models whole (what schema 6 and older stored: each row's model with its prior, so the
two numbers are equal on those); and the SQLite file's size after ``VACUUM``. The same
script runs on any uupl with ``[population]`` (the store's own tables are read), so it
compares one version's storage with another's::

    python benchmarks/population_storage.py [--sessions 40] [--queries 10]

It uses one core for about a minute; nothing in it was tuned.
"""

from __future__ import annotations

import argparse
import sqlite3
import tempfile
import time
from pathlib import Path

from uupl.elicit import SessionConfig, tasks
from uupl.elicit.population import PopulationSettings
from uupl.elicit.session import SessionManager
from uupl.elicit.store import SqliteStore
from uupl.elicit.store.sqlite import DB_NAME


def taste(z: list[float]) -> float:
    """The simulated participants' shared utility (model coordinates)."""
    return -((z[0] - 2.0) ** 2) - z[1] ** 2


def table_bytes(c: sqlite3.Connection, table: str) -> tuple[int, int]:
    """``(rows, bytes)`` of a table's text columns (0, 0 if it does not exist)."""
    cols = [r[1] for r in c.execute(f"PRAGMA table_info({table})")
            if r[2].upper() == "TEXT"]
    if not cols:
        return 0, 0
    total = " + ".join(f"COALESCE(LENGTH({col}), 0)" for col in cols)
    n, size = c.execute(f"SELECT COUNT(*), COALESCE(SUM({total}), 0) FROM {table}").fetchone()
    return int(n), int(size)


def model_bytes(c: sqlite3.Connection) -> int:
    """Bytes of stored population models, wherever the store keeps them."""
    out = 0
    for table, col in (("populations", "models_json"), ("population_models", "model_json")):
        if any(r[1] == col for r in c.execute(f"PRAGMA table_info({table})")):
            out += int(c.execute(f"SELECT COALESCE(SUM(LENGTH({col})), 0) FROM {table}"
                                 ).fetchone()[0])
    return out


#: Characters of the reference a stored model has in place of its prior
#: (``"$model_part":"<64 hex digits>"``).
REFERENCE = len('"$model_part":""') + 64


def snapshot_bytes(c: sqlite3.Connection) -> tuple[int, int, int, int, int]:
    """``(rows, rows with a prior, bytes as stored, bytes of the models whole, priors
    stored)`` of the model snapshots."""
    cols = {r[1] for r in c.execute("PRAGMA table_info(snapshots)")}
    n, stored = c.execute("SELECT COUNT(*), COALESCE(SUM(LENGTH(model_json)), 0) FROM"
                          " snapshots").fetchone()
    if "model_part" not in cols:  # schema 6 or older: every model whole
        warm = c.execute("SELECT COUNT(*) FROM snapshots WHERE model_json LIKE"
                         " '%\"kind\":\"population\"%'").fetchone()[0]
        return int(n), int(warm), int(stored), int(stored), 0
    warm, extra = c.execute(
        "SELECT COUNT(*), COALESCE(SUM(LENGTH(p.body) - 2 - ?), 0) FROM snapshots s JOIN"
        " model_parts p ON p.digest = s.model_part", (REFERENCE,)).fetchone()
    n_parts, parts = c.execute("SELECT COUNT(*), COALESCE(SUM(LENGTH(digest) + LENGTH(body)"
                               " + LENGTH(created_at)), 0) FROM model_parts").fetchone()
    return (int(n), int(warm), int(stored) + int(parts), int(stored) + int(extra),
            int(n_parts))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sessions", type=int, default=40, help="finished sessions (40)")
    p.add_argument("--queries", type=int, default=10, help="answers per session (10)")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        store = SqliteStore(Path(tmp))
        manager = SessionManager(store, tasks.builtin("tabletop"),
                                 SessionConfig(queries=args.queries, calibration="skip"),
                                 population=PopulationSettings(min_sessions=10, refresh=3))
        assert manager.populations is not None
        t0 = time.perf_counter()
        for k in range(args.sessions):
            s = manager.start(f"p{k:03d}")
            n = 0
            while s.phase == "learning":
                q = s.state()["pending"]["index"]
                rec = next(r for r in store.queries(s.id) if r.idx == q)
                s.answer(q, "a" if taste(rec.za) >= taste(rec.zb) else "b", 1 + n % 3)
                n += 1
            manager.populations.refresh()
        seconds = time.perf_counter() - t0
        store.close()
        path = Path(tmp) / DB_NAME
        with sqlite3.connect(path) as c:
            version = c.execute("PRAGMA user_version").fetchone()[0]
            snaps, pop_bytes = table_bytes(c, "populations")
            models, models_table = table_bytes(c, "population_models")
            in_models = model_bytes(c)
            n_snap, warm, snap_stored, snap_whole, n_parts = snapshot_bytes(c)
        c = sqlite3.connect(path, isolation_level=None)
        c.execute("VACUUM")
        c.close()
        total = pop_bytes + models_table
        print(f"schema {version}: {args.sessions} sessions x {args.queries} answers, "
              f"{snaps} snapshots, {models} rows in population_models")
        print(f"population storage: {total} bytes ({total / 1e6:.2f} MB), of which models "
              f"{in_models} bytes ({100 * in_models / max(total, 1):.1f}%)")
        print(f"model snapshots: {n_snap} rows, {warm} with a prior ({n_parts} priors in"
              f" model_parts); stored {snap_stored}"
              f" bytes ({snap_stored / 1e6:.2f} MB), whole {snap_whole} bytes"
              f" ({snap_whole / 1e6:.2f} MB): {snap_whole / max(snap_stored, 1):.1f}x")
        print(f"SQLite file after VACUUM: {path.stat().st_size} bytes; run {seconds:.0f} s")


if __name__ == "__main__":
    main()
