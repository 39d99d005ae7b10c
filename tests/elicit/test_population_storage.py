"""How population snapshots are stored (schema 6): each finished session's cold model
once per scope, a snapshot row only its session ids and report; a model rebuilt after a
restart from its recorded snapshot is the same bit for bit; a schema-5 database, whose
snapshot rows each held every session's model, is migrated in place with its data and
rebuilds to the same priors. On SQLite and PostgreSQL."""

from __future__ import annotations

import json
import sqlite3
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uupl.elicit import SessionConfig, population, tasks
from uupl.elicit.errors import ElicitError
from uupl.elicit.population import PopulationSettings
from uupl.elicit.session import ElicitationSession, SessionManager
from uupl.elicit.store import SCHEMA_VERSION, PostgresStore, SqliteStore, Store

REPO = Path(__file__).resolve().parents[2]
#: The last commit whose store wrote schema 5.
V5_COMMIT = "eaabfa5107e9743c8b1bb6bcabaae6302b611b43"
CONFIG = SessionConfig(queries=6, calibration="skip")
PROBES = np.random.default_rng(11).uniform(-5, 5, size=(30, 2))
SETTINGS = PopulationSettings(min_sessions=2, refresh=1, timeout=120)


def manager_of(store: Store) -> SessionManager:
    return SessionManager(store, tasks.builtin("tabletop"), CONFIG, population=SETTINGS)


def answer(s: ElicitationSession, n: int | None = None) -> None:
    """Answers ``n`` queries (``None``: to the end) by a fixed taste."""
    k = 0
    while s.phase == "learning" and (n is None or k < n):
        q = s.state()["pending"]["index"]
        rec = next(r for r in s.store.queries(s.id) if r.idx == q)
        better_a = -(rec.za[0] - 2) ** 2 - rec.za[1] ** 2 >= -(rec.zb[0] - 2) ** 2 - rec.zb[1] ** 2
        s.answer(q, "a" if better_a else "b", 1 + k % 3)
        k += 1


def grow(store: Store) -> tuple[list[str], str]:
    """Two cold sessions, snapshot 1, a third from it, snapshot 2 (the third refitted
    cold), and an unfinished fourth from snapshot 2; returns the finished ids and the
    fourth's."""
    manager = manager_of(store)
    assert manager.populations is not None
    done = []
    for pid in ("c0", "c1", "w0"):
        s = manager.start(pid)
        answer(s)
        done.append(s.id)
        manager.populations.refresh()
    live = manager.start("w1")
    answer(live, 3)
    assert store.session(live.id).config["population"] == 2
    return done, live.id


def rebuilt_means(store: Store, sid: str) -> np.ndarray:
    """The session's model rebuilt from its stored answers and recorded snapshot alone
    (no model snapshot, no population in memory), at :data:`PROBES`."""
    with store.transaction() as c:
        c.execute("DELETE FROM snapshots WHERE session_id = ?", (sid,))
    population._BUILT.clear()
    return ElicitationSession(store, sid).model().predict_mean(PROBES)


def test_each_model_is_stored_once_and_a_restart_rebuilds_the_same_prior(
        make_store: Any) -> None:
    """Three snapshots name the first two sessions three times, yet each session's model
    is stored once; the snapshot rows hold no models; after a restart (a new store, an
    empty cache), the live session's model rebuilt from its recorded snapshot predicts
    the same bit for bit, and so does each snapshot's population."""
    store = make_store()
    done, live = grow(store)
    manager = manager_of(store)
    assert manager.populations is not None
    answer(manager.get(live))
    assert manager.populations.refresh() == 3
    snaps = [store.population("", v) for v in (1, 2, 3)]
    assert [s.sessions for s in snaps if s] == [done[:2], done, [*done, live]]
    rows = store.dump()
    assert [r[0:2] for r in rows["population_models"]] == [("", sid) for sid in
                                                           sorted([*done, live])]
    with store.connect() as c:
        assert c.execute("SELECT COUNT(*) AS n FROM populations WHERE models_json IS NOT"
                         " NULL").fetchone()["n"] == 0
    # a cold session's stored model is its own final one
    assert snaps[0] is not None and snaps[0].models == [
        store.latest_snapshot(sid, 10**6, 0)[1] for sid in done[:2]]

    before = ElicitationSession(store, live).model().predict_mean(PROBES)
    pops = [population.population_of(store, "", v).summary(PROBES) for v in (1, 2, 3)]
    store.close()
    population._BUILT.clear()
    again = make_store()
    assert np.array_equal(rebuilt_means(again, live), before)
    for v, old in zip((1, 2, 3), pops, strict=True):
        new = population.population_of(again, "", v).summary(PROBES)
        assert all(np.array_equal(old[k], new[k]) for k in ("mean", "sd", "spread"))


def test_a_snapshot_without_its_models_is_an_error(make_store: Any) -> None:
    """A snapshot is stored only once every model it names is, and reading one whose
    model is gone names the session (never another prior)."""
    store = make_store()
    with pytest.raises(ElicitError, match="no stored model of session 'x-1'"):
        store.add_population("", 1, ["x-1"], {"split": 0.5})
    assert store.populations() == []
    done, _ = grow(store)
    with store.transaction() as c:
        c.execute("DELETE FROM population_models WHERE session_id = ?", (done[2],))
    with pytest.raises(ElicitError, match=f"no stored model of session '{done[2]}'"):
        store.population("", 2)
    assert store.population("", 1) is not None  # the other snapshot still reads


def v5_populations_table(blob: str) -> str:
    """``CREATE TABLE populations`` as schema 5 wrote it."""
    text = subprocess.run(["git", "show", f"{V5_COMMIT}:python/uupl/elicit/store/base.py"],
                          cwd=REPO, capture_output=True, text=True, check=True).stdout
    assert "SCHEMA_VERSION = 5\n" in text
    schema = text[text.index('SCHEMA = """') + 12:]
    schema = schema[:schema.index('"""')].format(blob=blob)
    return next(s for s in schema.split(";") if "EXISTS populations (" in s)


def as_version_5(store: Store, kind: str) -> tuple[Any, Any]:
    """Turns the store's database back into schema 5: ``populations`` as it was, each
    row with its sessions' models, no ``population_models``; closes the store. Returns
    ``(reopen, edit)``: ``reopen()`` opens it with this uupl, ``edit(sql, args)`` runs a
    statement on it as it is (``?`` placeholders)."""
    try:
        table = v5_populations_table("BLOB" if kind == "sqlite" else "BYTEA")
    except (subprocess.CalledProcessError, FileNotFoundError, ValueError):
        pytest.skip("the version-5 schema is not in this checkout's history")
    snaps = [(r.scope, r.version, r.created_at, r.sessions, r.models, r.report)
             for r in (store.population(p.scope, p.version) for p in store.populations())
             if r is not None]
    with store.transaction() as c:
        c.execute("DROP TABLE population_models")
        c.execute("DROP TABLE populations")
        c.execute(table)
        for scope, version, at, sessions, models, report in snaps:
            c.execute("INSERT INTO populations VALUES (?, ?, ?, ?, ?, ?)",
                      (scope, version, at, json.dumps(sessions), json.dumps(models),
                       json.dumps(report)))
        if kind == "postgres":
            c.execute("UPDATE meta SET value = '5' WHERE key = 'schema_version'")
    store.close()
    if kind == "sqlite":
        assert isinstance(store, SqliteStore)
        path = store.path

        def edit_sqlite(sql: str, args: tuple[Any, ...] = ()) -> None:
            c = sqlite3.connect(path, isolation_level=None)
            try:
                c.execute(sql, args)
            finally:
                c.close()

        edit_sqlite("PRAGMA user_version = 5")
        return (lambda: SqliteStore(path.parent)), edit_sqlite
    assert isinstance(store, PostgresStore)
    dsn = store.dsn

    def edit_postgres(sql: str, args: tuple[Any, ...] = ()) -> None:
        import psycopg

        with psycopg.connect(dsn, autocommit=True) as c:
            c.execute(sql.replace("?", "%s"), args)

    return (lambda: PostgresStore(dsn)), edit_postgres


def test_a_version_5_database_is_migrated_with_the_same_priors(make_store: Any,
                                                              store_kind: str) -> None:
    """A schema-5 database (each snapshot row with every session's model) opened by this
    uupl: the models move to ``population_models`` once each, the rows keep their
    sessions and reports, every snapshot rebuilds the same population and the live
    session the same model, bit for bit; and the study goes on (snapshot 3)."""
    store = make_store()
    done, live = grow(store)
    before = ElicitationSession(store, live).model().predict_mean(PROBES)
    old = {v: store.population("", v) for v in (1, 2)}
    pops = {v: population.population_of(store, "", v).summary(PROBES) for v in (1, 2)}
    sessions_before = store.dump()["sessions"]
    reopen, _ = as_version_5(store, store_kind)
    population._BUILT.clear()

    migrated = reopen()
    try:
        rows = migrated.dump()
        assert rows["sessions"] == sessions_before
        assert [r[:2] for r in rows["population_models"]] == [("", s) for s in sorted(done)]
        assert [(r[0], r[1], r[4]) for r in rows["populations"]] == [("", 1, None),
                                                                     ("", 2, None)]
        for v in (1, 2):
            rec = migrated.population("", v)
            assert rec is not None and old[v] is not None
            assert (rec.sessions, rec.models, rec.report, rec.created_at) == (
                old[v].sessions, old[v].models, old[v].report, old[v].created_at)
            new = population.population_of(migrated, "", v).summary(PROBES)
            assert all(np.array_equal(pops[v][k], new[k]) for k in ("mean", "sd", "spread"))
        assert np.array_equal(rebuilt_means(migrated, live), before)
        manager = manager_of(migrated)
        assert manager.populations is not None
        answer(manager.get(live))
        assert manager.populations.refresh() == 3
        assert len(migrated.dump()["population_models"]) == 4
        if store_kind == "sqlite":
            assert isinstance(migrated, SqliteStore)
            with sqlite3.connect(migrated.path) as c:
                assert c.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
                assert c.execute("PRAGMA foreign_key_check").fetchall() == []
        else:
            with migrated.connect() as c:
                assert c.execute("SELECT value FROM meta WHERE key = 'schema_version'"
                                 ).fetchone()["value"] == str(SCHEMA_VERSION)
    finally:
        migrated.close()
    reopen().close()  # opened again: nothing left to do


def test_a_version_5_snapshot_whose_models_differ_keeps_its_own(make_store: Any,
                                                               store_kind: str) -> None:
    """If two schema-5 snapshots held different models of one session (uupl never wrote
    that, but a database may hold it), the later one keeps its own ``models_json``, so
    each still rebuilds to the prior it was; the others' models move as usual."""
    store = make_store()
    grow(store)
    pop1 = population.population_of(store, "", 1).summary(PROBES)
    rec2 = store.population("", 2)
    assert rec2 is not None and rec2.models is not None
    reopen, edit = as_version_5(store, store_kind)
    swapped = [rec2.models[1], rec2.models[0], rec2.models[2]]  # c0's and c1's swapped
    edit("UPDATE populations SET models_json = ? WHERE version = 2", (json.dumps(swapped),))
    population._BUILT.clear()
    migrated = reopen()
    try:
        rows = migrated.dump()
        assert [(r[1], r[4] is None) for r in rows["populations"]] == [(1, True), (2, False)]
        assert len(rows["population_models"]) == 3
        rec = migrated.population("", 2)
        assert rec is not None and rec.models == swapped
        new1 = population.population_of(migrated, "", 1).summary(PROBES)
        new2 = population.population_of(migrated, "", 2).summary(PROBES)
        want2 = population.fit(swapped).summary(PROBES)
        for k in ("mean", "sd", "spread"):
            assert np.array_equal(pop1[k], new1[k]) and np.array_equal(want2[k], new2[k])
    finally:
        migrated.close()
