"""A model's population prior stored once (schema 7): a snapshot or trial row keeps its
model with the prior cut out and named by digest in ``model_parts``; every reader gets
the model's JSON back byte for byte; sessions from one population snapshot share one
part row, also when two hosts store it at once; a schema-6 database, made with the
schema-6 SQL, is rewritten in place. On SQLite and PostgreSQL."""

from __future__ import annotations

import hashlib
import json
import sqlite3
import threading
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import uupl
from uupl.elicit import SessionConfig, population, tasks
from uupl.elicit.errors import ElicitError
from uupl.elicit.outputs import session_record
from uupl.elicit.population import PopulationSettings
from uupl.elicit.session import ElicitationSession, SessionManager
from uupl.elicit.store import SCHEMA_VERSION, PostgresStore, SqliteStore, Store
from uupl.elicit.store.parts import (
    PRIOR_FIELDS,
    REFERENCE_KEY,
    join_model,
    split_model,
)

CONFIG = SessionConfig(queries=5, calibration="skip")
SETTINGS = PopulationSettings(min_sessions=2, refresh=1, timeout=120)
#: The tables of schema 6, children before parents.
V6_TABLES = ("files", "population_models", "populations", "responses", "trials",
             "snapshots", "queries", "calibration_pairs", "sessions", "participants",
             "meta")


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


def recording(store: Store) -> list[tuple[str, int, str, int]]:
    """Every ``(session, answers, model JSON, trial)`` given to ``store.add_snapshot``
    from now on, as the session made it (before the store splits it)."""
    seen: list[tuple[str, int, str, int]] = []
    add = store.add_snapshot

    def record(session_id: str, n_answers: int, model_json: str, trial: int = 0) -> None:
        seen.append((session_id, n_answers, model_json, trial))
        add(session_id, n_answers, model_json, trial)

    store.add_snapshot = record  # type: ignore[method-assign]
    return seen


def grow(store: Store) -> tuple[list[str], list[str]]:
    """Two cold sessions, population snapshot 1, then two sessions started from it, one
    finished and one with 3 answers; returns the cold ids and the warm ones."""
    manager = manager_of(store)
    assert manager.populations is not None
    cold = []
    for pid in ("c0", "c1"):
        s = manager.start(pid)
        answer(s)
        cold.append(s.id)
    assert manager.populations.refresh() == 1
    warm = [manager.start("w0"), manager.start("w1")]
    answer(warm[0])
    answer(warm[1], 3)
    assert [store.session(s.id).config["population"] for s in warm] == [1, 1]
    return cold, [s.id for s in warm]


def grow_trials(store: Store) -> tuple[str, list[tuple[str, int, str]]]:
    """A study of conditions A and B whose B trials start from a population of two
    sessions' B trials; a third session takes both. Returns the third's id and every
    ``(session, trial, model JSON)`` given to ``store.finish_trial``."""
    from uupl.elicit.plan import Condition, Design
    from uupl.elicit.study import Study

    design = Design(conditions=(Condition(name="A", levels="designed"),
                                Condition(name="B", levels="designed")), trials=1,
                    order="fixed")
    study = Study(task=tasks.builtin("tabletop"), config=SessionConfig(
        queries=3, calibration="skip"), design=design, file_hash="h", version="1",
        population=PopulationSettings(min_sessions=2, condition="B"))
    manager = SessionManager.for_study(store, study)
    seen: list[tuple[str, int, str]] = []
    finish = store.finish_trial

    def record(session_id: str, trial: int, *args: Any, **kw: Any) -> bool:
        seen.append((session_id, trial, args[2]))
        return finish(session_id, trial, *args, **kw)

    store.finish_trial = record  # type: ignore[method-assign]
    sids = []
    for pid in ("k0", "k1", "k2"):
        s = manager.start(pid)
        while s.phase == "learning":
            s.answer(s.state()["pending"]["index"], "b", 1)
        assert s.phase == "done"
        sids.append(s.id)
        if pid == "k1":
            assert manager.populations is not None and manager.populations.refresh() == 1
    return sids[2], seen


def raw_rows(store: Store, table: str) -> list[dict[str, Any]]:
    with store.connect() as c:
        return [dict(r) for r in c.execute(f"SELECT * FROM {table}").fetchall()]


# ---------------------------------------------------------------------- the split
def test_a_model_with_a_prior_splits_into_its_prior_and_the_rest(store: Store) -> None:
    """The part is exactly the prior's members (a JSON object), its digest the SHA-256 of
    its bytes; the row keeps JSON whose kernel names the part in their place; joined
    back, the bytes are the model's, and the model read from them writes them again."""
    seen = recording(store)
    grow(store)
    text = next(t for sid, _, t, _ in seen if sid.startswith("w1"))
    part = split_model(text)
    assert part.digest is not None and part.body is not None
    assert part.digest == hashlib.sha256(part.body.encode()).hexdigest()
    model, kept = json.loads(text), json.loads(part.text)
    assert json.loads(part.body) == {k: model["kernel"][k] for k in PRIOR_FIELDS}
    assert kept["kernel"] == {"kind": "population", "deviation": model["kernel"]["deviation"],
                              REFERENCE_KEY: part.digest, "weight": model["kernel"]["weight"]}
    assert {k: v for k, v in kept.items() if k != "kernel"} == {
        k: v for k, v in model.items() if k != "kernel"}
    assert join_model(*part) == text
    assert uupl.PreferenceModel.from_json(join_model(*part)).to_json() == text
    # a cold model has no prior: kept whole
    cold = next(t for sid, _, t, _ in seen if sid.startswith("c0"))
    assert split_model(cold) == (cold, None, None)


def test_text_it_cannot_split_is_kept_whole_and_a_bad_part_is_an_error() -> None:
    for text in ("{}", "", "not json", "[1, 2]", '{"kernel": {"kind": "rbf"}}',
                 '{"kernel": {"kind": "population", "chol": [1], "weight": 1, "dim": 2}}'):
        assert split_model(text) == (text, None, None)
    text = '{"k": {"kind": "population", "deviation": {}, "chol": [1.5], "dim": 1}}'
    part = split_model(text)
    assert part.text == f'{{"k": {{"kind": "population", "deviation": {{}}, ' \
                        f'"{REFERENCE_KEY}":"{part.digest}"}}}}'
    assert join_model(*part) == text
    with pytest.raises(ElicitError, match="does not match its digest"):
        join_model(part.text, part.digest, '{"chol": [2.5], "dim": 1}')
    with pytest.raises(ElicitError, match="is not stored"):
        join_model(part.text, part.digest, None)
    with pytest.raises(ElicitError, match="holds no reference"):
        join_model(text, part.digest, part.body)


FLOATS = st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                   st.sampled_from(["1e-7", "1E+21", "0.000038614879588159015", "-0.0"]))


def number(v: float | str) -> str:
    return v if isinstance(v, str) else repr(v)


@settings(max_examples=200, deadline=None)
@given(st.lists(FLOATS, min_size=1, max_size=6), st.lists(FLOATS, max_size=4),
       st.sampled_from(["", " ", "\n  "]), st.text(max_size=8),
       st.booleans())
def test_the_split_gives_back_the_same_bytes_whatever_the_writer(
        chol: list[Any], mean: list[Any], ws: str, name: str, nested: bool) -> None:
    """Floats in any spelling, any white space, strings with escapes: joined back, the
    text is the same; the stored text is JSON with the same members but the prior's."""
    arr = lambda xs: "[" + f",{ws}".join(number(x) for x in xs) + "]"  # noqa: E731
    kernel = (f'{{{ws}"kind"{ws}:{ws}"population",{ws}"deviation":{{"kind":"rbf",'
              f'"variance":{number(chol[0])}}},{ws}"population_scale":{ws}{number(chol[-1])},'
              f'"chol":{arr(chol)},{ws}"mean_weights":{ws}{arr(mean)},"rank":1,'
              f'{ws}"weight":{ws}1.0{ws}}}')
    if nested:
        kernel = f'{{"kind":"mixed","base":{kernel},"name":{json.dumps(name)}}}'
    text = (f'{ws}{{"format":"uupl-model",{ws}"note":{json.dumps(name)},"kernel":'
            f'{ws}{kernel},"points":[[{arr(chol)}]]}}{ws}')
    part = split_model(text)
    assert part.digest is not None and join_model(*part) == text
    whole, kept = json.loads(text), json.loads(part.text)
    k = whole["kernel"]["base"] if nested else whole["kernel"]
    assert json.loads(part.body or "") == {f: k[f] for f in
                                           ("population_scale", "chol", "mean_weights", "rank")}
    kk = kept["kernel"]["base"] if nested else kept["kernel"]
    assert kk == {"kind": "population", "deviation": k["deviation"],
                  REFERENCE_KEY: part.digest, "weight": 1.0}


# ---------------------------------------------------------------------- the store
def test_every_reader_gets_the_same_bytes_and_sessions_share_one_part(
        make_store: Any) -> None:
    """Each snapshot of the warm sessions reads back as the model the session made, byte
    for byte, through ``latest_snapshot``, after a restart (a new store, nothing in
    memory) too; both warm sessions name one part row; each warm row holds the model
    less the part; the export has the whole model; the session rebuilt from its
    snapshot goes on."""
    store = make_store()
    seen = recording(store)
    cold, warm = grow(store)
    parts = store.model_parts()
    assert len(parts) == 1
    (digest, size), = parts.items()
    snaps = {(r["session_id"], int(r["n_answers"])): r for r in raw_rows(store, "snapshots")}
    made = [(sid, n, t) for sid, n, t, _ in seen if sid in warm]
    assert {sid for sid, _, _ in made} == set(warm) and len(made) == 5 + 3
    ref = len(f'"{REFERENCE_KEY}":"{digest}"')
    for sid, n, text in made:
        row = snaps[(sid, n)]
        assert row["model_part"] == digest
        assert len(row["model_json"]) == len(text) - (size - 2) + ref
        assert store.latest_snapshot(sid, n)[1] == text
    for sid in cold:
        assert {r["model_part"] for k, r in snaps.items() if k[0] == sid} == {None}
    store.close()
    population._BUILT.clear()
    again = make_store()
    for sid, n, text in made:
        assert again.latest_snapshot(sid, n)[1] == text
    last = max((x for x in made if x[0] == warm[1]), key=lambda x: x[1])
    rec = session_record(again, warm[1])
    assert rec["model"] == json.loads(last[2]) and "chol" in rec["model"]["kernel"]
    live = ElicitationSession(again, warm[1])
    assert live.model().to_json() == last[2]
    answer(live)
    assert again.model_parts() == parts


def test_a_trial_model_with_a_prior_reads_back_the_same(make_store: Any) -> None:
    """A study of conditions: the warm B trial's model is stored with its prior in
    ``model_parts`` and reads back (``trials``, the export) as the session gave it."""
    store = make_store()
    warm, seen = grow_trials(store)
    rows = {(r["session_id"], r["trial"]): r for r in raw_rows(store, "trials")}
    with_prior = [(sid, t, m) for sid, t, m in seen if split_model(m).digest is not None]
    assert [(sid, rows[(sid, t)]["model_part"] is not None) for sid, t, _ in seen] == [
        (sid, sid == warm and (sid, t, m) in with_prior) for sid, t, m in seen]
    assert len(with_prior) == 1 and len(store.model_parts()) == 1
    again = make_store()
    for sid, t, m in seen:
        assert next(x.model_json for x in again.trials(sid) if x.trial == t) == m
    rec = session_record(again, warm)
    assert [x["model"] for x in rec["trials"]] == [json.loads(m) for sid, _, m in seen
                                                   if sid == warm]


def test_two_hosts_storing_one_part_at_once_store_it_once(make_store: Any) -> None:
    """Two stores (two hosts) on one database add snapshots of one prior at the same
    moment, from 8 threads: no error, one part row, every snapshot reads back."""
    store = make_store()
    seen = recording(store)
    _, warm = grow(store)
    made = [(n, t) for sid, n, t, _ in seen if sid == warm[0]][:4]
    hosts = [make_store(), make_store()]
    with hosts[0].transaction() as c:
        c.execute("DELETE FROM snapshots WHERE model_part IS NOT NULL")
        c.execute("DELETE FROM trials")
        c.execute("DELETE FROM model_parts")
    for h in (store, *hosts):
        h._parts.clear()
    gate = threading.Barrier(8)
    errors: list[BaseException] = []

    def add(k: int) -> None:
        try:
            gate.wait()
            hosts[k % 2].add_snapshot(warm[0], *made[k // 2])
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=add, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert len(store.model_parts()) == 1
    for n, text in made:
        assert store.latest_snapshot(warm[0], n)[1] == text
    for h in hosts:
        h.close()


def test_a_part_in_use_cannot_be_deleted(store: Store) -> None:
    """The database refuses to delete a part a snapshot names (a foreign key)."""
    grow(store)
    with pytest.raises(Exception, match="(?i)foreign key"):
        with store.transaction() as c:
            c.execute("DELETE FROM model_parts")
    assert len(store.model_parts()) == 1


def test_a_missing_part_is_an_error_not_another_model(data_dir: Path) -> None:
    """A part gone behind the store's back (foreign keys off) is an error that names
    it, never the stored text without its prior."""
    store = SqliteStore(data_dir)
    _, warm = grow(store)
    (digest, _), = store.model_parts().items()
    c = sqlite3.connect(store.path, isolation_level=None)
    c.execute("DELETE FROM model_parts")
    c.close()
    store._parts.clear()
    with pytest.raises(ElicitError, match=f"model part {digest} is not stored"):
        store.latest_snapshot(warm[1], 99)
    store.close()
    with pytest.raises(ElicitError, match="would break 8 references"):
        SqliteStore(data_dir)  # opened again, the check finds it too


# ---------------------------------------------------------------------- schema 6
def v6_schema(blob: str) -> str:
    """The schema as schema 6 wrote it (``data/schema-6.sql.in``: the SQL of
    ``base.py`` at commit ``add3eed``, kept as a file so that a clone without history
    runs this test too)."""
    text = (Path(__file__).parent / "data" / "schema-6.sql.in").read_text()
    assert "CREATE TABLE IF NOT EXISTS population_models" in text
    return text.format(blob=blob)


def as_version_6(store: Store, kind: str) -> tuple[Any, dict[str, list[dict[str, Any]]]]:
    """Makes the store's database again with the schema-6 SQL and its rows as schema 6
    held them (every model whole, no ``model_parts``); closes the store. Returns
    ``(reopen, rows)``: ``reopen()`` opens it with this uupl; ``rows`` is every table's
    rows as written."""
    schema = v6_schema("BLOB" if kind == "sqlite" else "BYTEA")
    rows = {t: raw_rows(store, t) for t in V6_TABLES}
    for table in ("snapshots", "trials"):
        for r in rows[table]:
            if r["model_json"] is not None:
                r["model_json"] = {"snapshots": lambda r: store.latest_snapshot(
                    r["session_id"], int(r["n_answers"]), int(r["trial"]))[1],
                    "trials": lambda r: next(t.model_json for t in store.trials(
                        r["session_id"]) if t.trial == r["trial"])}[table](r)
            r.pop("model_part")
    for r in rows["meta"]:
        if r["key"] == "schema_version":
            r["value"] = "6"
    with store.transaction() as c:
        for table in (*V6_TABLES, "model_parts"):
            c.execute(f"DROP TABLE {table}" + (" CASCADE" if kind == "postgres" else ""))
        for statement in schema.split(";"):
            if statement.strip():
                c.execute(statement)
        for table in reversed(V6_TABLES):
            for r in rows[table]:
                cols = ", ".join(r)
                c.execute(f"INSERT INTO {table} ({cols}) VALUES ({', '.join('?' for _ in r)})",
                          tuple(r.values()))
        if kind == "sqlite":
            c.execute("PRAGMA user_version = 6")
    store.close()
    if isinstance(store, SqliteStore):
        return (lambda: SqliteStore(store.path.parent)), rows
    assert isinstance(store, PostgresStore)
    return (lambda: PostgresStore(store.dsn)), rows


def test_a_version_6_database_is_rewritten_with_the_same_models(make_store: Any,
                                                               store_kind: str) -> None:
    """A schema-6 database (every snapshot and trial model whole) opened by this uupl:
    each model with a prior is rewritten to name one part row, every other row and
    column is kept, every model reads back byte for byte, the references hold, and the
    study goes on; opened again, nothing changes."""
    store = make_store()
    seen = recording(store)
    cold, warm = grow(store)
    _, trials = grow_trials(store)
    reopen, old = as_version_6(store, store_kind)
    with_prior = sum(REFERENCE_KEY not in r["model_json"] and '"population"' in r["model_json"]
                     for r in old["snapshots"])
    assert with_prior == 5 + 3 + 3  # two warm sessions, and condition B's warm trial
    population._BUILT.clear()
    migrated = reopen()
    try:
        rows = {t: raw_rows(migrated, t) for t in (*V6_TABLES, "model_parts")}
        for t in V6_TABLES:
            if t not in ("snapshots", "trials", "meta"):
                assert rows[t] == old[t], t
        assert len(rows["model_parts"]) == 2  # the study's prior and condition B's
        digests = {r["digest"] for r in rows["model_parts"]}
        assert sum(r["model_part"] in digests for r in rows["snapshots"]) == with_prior
        assert sum(r["model_part"] in digests for r in rows["trials"]) == 1
        for sid, n, text, trial in seen:
            assert migrated.latest_snapshot(sid, n, trial)[1] == text
        for sid, t, text in trials:
            assert next(x.model_json for x in migrated.trials(sid) if x.trial == t) == text
        before = sum(len(r["model_json"]) for r in old["snapshots"])
        after = sum(len(r["model_json"]) for r in rows["snapshots"]) + sum(
            len(r["body"]) for r in rows["model_parts"])
        assert after < before
        live = ElicitationSession(migrated, warm[1])
        answer(live)
        assert len(migrated.model_parts()) == 2
        if store_kind == "sqlite":
            assert isinstance(migrated, SqliteStore)
            with sqlite3.connect(migrated.path) as c:
                assert c.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
                assert c.execute("PRAGMA foreign_key_check").fetchall() == []
        else:
            with migrated.connect() as c:
                assert c.execute("SELECT value FROM meta WHERE key = 'schema_version'"
                                 ).fetchone()["value"] == str(SCHEMA_VERSION)
        dump = migrated.dump()
    finally:
        migrated.close()
    again = reopen()
    try:
        assert again.dump() == dump
    finally:
        again.close()
