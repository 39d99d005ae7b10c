"""The population prior in a study (``[population]``): the first participants finish
cold, the next start from a prior fitted to them; every worker gives a new session the
same snapshot; a model rebuilt after a restart starts from the snapshot its session
started with (never a newer one); a failed or slow build leaves new sessions cold; the
study file's mistakes name their key; the export and the report say who had a prior."""

from __future__ import annotations

import csv
import io
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import uupl
from uupl.elicit import SessionConfig, population, tasks
from uupl.elicit.errors import ElicitError
from uupl.elicit.population import PopulationBuilder, PopulationSettings
from uupl.elicit.session import ElicitationSession, SessionManager
from uupl.elicit.store import SqliteStore, Store
from uupl.elicit.study import Study, StudyFileError, load_study

CONFIG = SessionConfig(queries=6, calibration="skip")
BIG = 2**31 - 1


def utility(z: list[float]) -> float:
    """Everyone's shared taste on the tabletop (model coordinates, -5..5)."""
    return -((z[0] - 2.0) ** 2 + (z[1] + 1.0) ** 2)


def run(client: Any, store: Store, pid: str, flip: bool = False) -> str:
    """One participant over HTTP, answering by :func:`utility` (its opposite with
    ``flip``); returns the session id."""
    status, st = client.post("/api/sessions", {"participant": pid})
    assert status == 200, st
    token, sid = st["token"], st["session"]
    while st["phase"] == "learning":
        q = st["pending"]["index"]
        rec = next(r for r in store.queries(sid) if r.idx == q)
        better_a = (utility(rec.za) >= utility(rec.zb)) != flip
        status, st = client.post(f"/api/sessions/{token}/answers",
                                 {"query": q, "choice": "a" if better_a else "b",
                                  "level": 1})
        assert status == 200, st
    assert st["phase"] == "done"
    return str(sid)


def wait_for(store: Store, version: int, scope: str = "", timeout: float = 120.0) -> None:
    """Waits until snapshot ``version`` of ``scope`` is stored (built on a thread)."""
    t0 = time.monotonic()
    while (rec := store.population(scope, models=False)) is None or rec.version < version:
        assert time.monotonic() - t0 < timeout, f"no population snapshot {version}"
        time.sleep(0.05)


def final_model(store: Store, sid: str) -> uupl.PreferenceModel:
    snap = store.latest_snapshot(sid, BIG, 0)
    assert snap is not None
    return uupl.PreferenceModel.from_json(snap[1])


PROBES = np.random.default_rng(5).uniform(-5, 5, size=(40, 2))


def rebuilt(store: Store, sid: str) -> uupl.PreferenceModel:
    """The session's model rebuilt from its stored answers alone, as a new worker
    does: no snapshot, no population in memory."""
    with store.transaction() as c:
        c.execute("DELETE FROM snapshots WHERE session_id = ?", (sid,))
    population._BUILT.clear()
    return ElicitationSession(store, sid).model()


def test_later_participants_start_from_the_prior(serve: Any, store: Store) -> None:
    """Three participants finish cold; the fourth starts from the snapshot fitted to
    their cold models, which the stored snapshot rebuilds exactly; after two more the
    prior is refreshed, and the fourth's model rebuilt from its answers still starts
    from the snapshot it started with."""
    settings = PopulationSettings(min_sessions=3, refresh=2, timeout=60)
    client = serve(tasks.builtin("tabletop"), CONFIG, population=settings)
    cold = [run(client, store, f"c{k}") for k in range(3)]
    wait_for(store, 1)
    assert all(store.session(s).config["population"] is None for s in cold)
    snap = store.population("", 1)
    assert snap is not None and snap.sessions == cold
    # the cold sessions' own final models, in the order they finished
    assert snap.models == [store.latest_snapshot(s, BIG, 0)[1] for s in cold]
    assert snap.report["people"] == 3 and 0.0 < snap.report["split"] < 1.0

    warm = run(client, store, "w1")
    assert store.session(warm).config["population"] == 1
    model = final_model(store, warm)
    # the prior is the stored snapshot's: the same answers on a cold model differ
    pop = uupl.Population.from_models([uupl.PreferenceModel.from_json(m)
                                       for m in snap.models])
    assert np.array_equal(model.predict_mean(PROBES), rebuilt(store, warm).predict_mean(PROBES))
    cold_again = tasks.builtin("tabletop").new_model(
        tasks.builtin("tabletop").designed_levels("rising"))
    for q in store.queries(warm):
        ElicitationSession._add(cold_again, q)
    assert not np.allclose(model.predict_mean(PROBES), cold_again.predict_mean(PROBES))
    # ... and its mean starts at the population's shared mean
    fresh = tasks.builtin("tabletop").new_model(
        tasks.builtin("tabletop").designed_levels("rising"), population=pop)
    np.testing.assert_allclose(fresh.predict_mean(PROBES), pop.summary(PROBES)["mean"],
                               atol=1e-9)

    # two more finish: snapshot 2, fitted to the five, the warm one refitted cold
    run(client, store, "c3")
    wait_for(store, 2)
    snap2 = store.population("", 2)
    assert snap2 is not None and snap2.sessions[:4] == [*cold, warm]
    assert snap2.models is not None and snap2.models[:3] == snap.models
    refit = uupl.PreferenceModel.from_json(snap2.models[3])
    np.testing.assert_allclose(refit.predict_mean(PROBES), cold_again.predict_mean(PROBES),
                               atol=1e-9)
    # a new session starts from the newest; the fourth, rebuilt, from its own
    assert store.session(run(client, store, "w2")).config["population"] == 2
    again = rebuilt(store, warm)
    assert np.array_equal(again.predict_mean(PROBES), model.predict_mean(PROBES))


def test_two_hosts_give_new_sessions_the_same_snapshot(two_hosts: Any, store: Store) -> None:
    """Two apps on one database (SQLite file or PostgreSQL): both build after a session
    finishes, one snapshot is stored, and new sessions on either host start from it with
    the same prior (the same first query)."""
    settings = PopulationSettings(min_sessions=2, refresh=50, timeout=60)
    a, b = two_hosts(CONFIG, population=settings)
    run(a, store, "c0")
    run(b, store, "c1")
    wait_for(store, 1)
    for client in (a, b):  # both builders have looked (and found it stored)
        client.app.state.elicit.manager.populations.wait(60)
    assert [(p.scope, p.version) for p in store.populations()] == [("", 1)]
    firsts = []
    for client, pid in ((a, "n1"), (b, "n2")):
        st = client.post("/api/sessions", {"participant": pid})[1]
        assert store.session(st["session"]).config["population"] == 1
        firsts.append(st["session"])
    # the same prior on both hosts (no answers yet: the model is the prior), and the
    # same as a third process rebuilds from the stored snapshot
    on_hosts = [client.app.state.elicit.manager.get(sid, recover=False).model()
                for client, sid in ((a, firsts[0]), (b, firsts[1]))]
    population._BUILT.clear()
    third = ElicitationSession(store, firsts[0]).model()
    means = [m.predict_mean(PROBES) for m in (*on_hosts, third)]
    assert np.array_equal(means[0], means[1]) and np.array_equal(means[0], means[2])
    assert np.ptp(means[0]) > 0  # a prior, not the cold model's zero mean


def test_a_failed_or_slow_build_leaves_sessions_cold(store: Store, monkeypatch: Any,
                                                     caplog: Any) -> None:
    """A build that raises or runs past its timeout is logged; no snapshot is stored and
    new sessions start cold."""
    task = tasks.builtin("tabletop")
    manager = SessionManager(store, task, CONFIG,
                             population=PopulationSettings(min_sessions=2, timeout=0.5))
    for pid in ("f0", "f1"):
        s = manager.start(pid)
        while s.phase == "learning":
            st = s.state()
            s.answer(st["pending"]["index"], "a", 2)
    assert manager.populations is not None
    def broken(models: Any) -> Any:
        raise RuntimeError("no fit today")

    monkeypatch.setattr(population, "fit", broken)
    with caplog.at_level(logging.WARNING, logger="uupl.elicit"):
        manager.session_finished()
        manager.populations.wait(30)
    assert "could not build the population prior" in caplog.text
    assert store.populations() == []

    def slow(models: Any) -> Any:
        time.sleep(3)
        raise AssertionError("never used")

    monkeypatch.setattr(population, "fit", slow)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="uupl.elicit"):
        assert manager.populations.refresh() is None
    assert "given up" in caplog.text and store.populations() == []
    s = manager.start("f2")
    assert store.session(s.id).config["population"] is None


def test_a_session_excluded_after_a_snapshot_leaves_the_next_prior(store: Store) -> None:
    """Regression: each snapshot carried every session of the one before it, so a session
    the experimenter excluded once it was in a snapshot stayed in every later prior. Its
    exclusion now makes a new snapshot due without it (with at least ``min_sessions``
    left), and a new session starts from that one."""
    manager = SessionManager(store, tasks.builtin("tabletop"), CONFIG,
                             population=PopulationSettings(min_sessions=2, refresh=5))
    builder = manager.populations
    assert builder is not None

    def finish(pid: str, choice: str) -> str:
        s = manager.start(pid)
        while s.phase == "learning":
            s.answer(s.state()["pending"]["index"], choice, 1)
        return s.id

    for pid in ("g0", "g1", "g2"):
        finish(pid, "a")
    assert builder.refresh() == 1
    bad = finish("x0", "b")  # then excluded: it must not shape anyone's prior
    assert builder.refresh() is None  # one new session, refresh = 5: not due yet
    store.set_excluded(bad, True)
    assert builder.refresh() is None  # it was never in a snapshot: nothing to remove
    store.set_excluded(bad, False)
    for k in range(4):
        finish(f"g{3 + k}", "a")
    assert builder.refresh() == 2
    snap2 = store.population("", 2)
    assert snap2 is not None and bad in snap2.sessions
    store.set_excluded(bad, True)
    assert builder.refresh() == 3
    snap3 = store.population("", 3)
    assert snap3 is not None and bad not in snap3.sessions
    assert snap3.sessions == [s for s in snap2.sessions if s != bad]
    assert snap3.models == [m for s, m in zip(snap2.sessions, snap2.models or [], strict=True)
                            if s != bad]
    assert builder.refresh() is None  # nothing more to do
    assert store.session(manager.start("n1").id).config["population"] == 3
    # excluding until fewer than min_sessions remain leaves no prior at all
    for sid in snap3.sessions[1:]:
        store.set_excluded(sid, True)
    assert builder.refresh() is None and builder.current() is None
    assert store.session(manager.start("n2").id).config["population"] is None


def test_a_condition_study_fits_and_serves_one_condition(store: Store) -> None:
    """With [[conditions]], the snapshot is fitted to one condition's trials and only
    that condition's trials of a new session start from it."""
    from uupl.elicit.plan import Condition, Design

    design = Design(conditions=(Condition(name="A", levels="designed"),
                                Condition(name="B", levels="designed")), trials=1,
                    order="fixed")
    study = Study(task=tasks.builtin("tabletop"), config=SessionConfig(
        queries=4, calibration="skip"), design=design, file_hash="h", version="1",
        population=PopulationSettings(min_sessions=2, condition="B"))
    manager = SessionManager.for_study(store, study)

    def finish(pid: str) -> str:
        s = manager.start(pid)
        while s.phase == "learning":
            st = s.state()
            s.answer(st["pending"]["index"], "b", 1)
        assert s.phase == "done"
        return s.id

    cold = [finish("k0"), finish("k1")]
    assert manager.populations is not None
    assert manager.populations.refresh() == 1
    snap = store.population("B", 1)
    assert snap is not None and snap.sessions == cold and store.population("") is None
    b_models = [next(t.model_json for t in store.trials(s) if t.condition == "B")
                for s in cold]
    assert snap.models == b_models
    sid = finish("k2")
    plan = store.session(sid).plan
    assert plan is not None
    used = {st["condition"]: st["config"]["population"] for st in plan
            if st["kind"] == "trial"}
    assert used == {"A": None, "B": 1}


def test_the_export_and_the_report_say_who_had_a_prior(serve: Any, store: Store,
                                                      tmp_path: Path) -> None:
    from uupl import report

    client = serve(tasks.builtin("tabletop"), CONFIG,
                   population=PopulationSettings(min_sessions=2, refresh=10))
    cold = [run(client, store, f"e{k}") for k in range(2)]
    wait_for(store, 1)
    warm = run(client, store, "e2")
    text = client.raw("GET", "/api/admin/export.csv", headers=client.admin())[1].decode()
    rows = list(csv.DictReader(io.StringIO(text)))
    by_session = {r["session"]: r["population"] for r in rows if r["row"] == "model"}
    assert by_session == {cold[0]: "", cold[1]: "", warm: "1"}
    paths = report.build_report(store, tmp_path / "report", learned=False)
    assert paths.populations is not None
    pops = list(csv.DictReader(paths.populations.open()))
    assert [(p["version"], p["fitted_from"], p["started"]) for p in pops] == [
        ("1", " ".join(cold), warm)]
    assert float(pops[0]["split"]) == pytest.approx(store.population("", 1).report["split"])
    trials = {r["session"]: r["population"] for r in
              csv.DictReader((tmp_path / "report" / "trials.csv").open())}
    assert trials == {cold[0]: "", cold[1]: "", warm: "1"}
    page = paths.html.read_text()
    assert "<h2>Population prior</h2>" in page and "1 of 3 finished trials" in page
    assert any(p.name == "population-study-1.png" for p in paths.figures)


def test_without_a_snapshot_the_report_has_no_population_section(
        store: Store, tmp_path: Path) -> None:
    from uupl import report

    manager = SessionManager(store, tasks.builtin("tabletop"), CONFIG)
    s = manager.start("r0")
    while s.phase == "learning":
        s.answer(s.state()["pending"]["index"], "a", 1)
    paths = report.build_report(store, tmp_path / "r", learned=False)
    assert paths.populations is None
    assert "Population prior" not in paths.html.read_text()


def test_a_snapshot_not_stored_is_an_error_not_another_prior(tmp_path: Path) -> None:
    store = SqliteStore(tmp_path)
    with pytest.raises(ElicitError, match="snapshot 3"):
        population.population_of(store, "", 3)
    assert PopulationBuilder(store, PopulationSettings(enabled=False)).current() is None


STUDY = """
[task]
builtin = "tabletop"
"""
CONDITIONS = """
[[conditions]]
name = "A"
[[conditions]]
name = "B"
"""


@pytest.mark.parametrize(("text", "message"), [
    ("[population]\nmin_size = 3\n", "unknown key 'population.min_size'"),
    ("[population]\nmin_sessions = 1\n", "population.min_sessions must be an integer in 2"),
    ("[population]\nmin_sessions = true\n", "population.min_sessions must be an integer"),
    ("[population]\nrefresh = 0\n", "population.refresh must be an integer in 1"),
    ("[population]\nrefresh = 2.5\n", "population.refresh must be an integer"),
    ("[population]\ntimeout = 0\n", "population.timeout must be a number of seconds"),
    ("[population]\ntimeout = 1e9\n", "population.timeout must be a number of seconds"),
    ("[population]\ntimeout = 'long'\n", "population.timeout must be a number"),
    ("[population]\nenabled = 'yes'\n", "population.enabled must be true or false"),
    ("[population]\ncondition = 'A'\n", "population.condition needs \\[\\[conditions\\]\\]"),
    ("[population]\n" + CONDITIONS, "population.condition must name the condition"),
    ("[population]\ncondition = 'C'\n" + CONDITIONS, "population.condition must be one of A, B"),
    ("population = 3\n", "population must be a table"),
])
def test_bad_population_options_name_their_key(tmp_path: Path, text: str,
                                               message: str) -> None:
    path = tmp_path / "study.toml"
    # top-level keys first, tables after
    path.write_text(text + STUDY if text.startswith("population =") else STUDY + text)
    with pytest.raises(StudyFileError, match=message):
        load_study(path)


def test_a_typed_space_study_refuses_a_population(tmp_path: Path) -> None:
    path = tmp_path / "study.toml"
    path.write_text("[population]\n\n[[features]]\nname = 'speed'\ntype = 'continuous'\n"
                    "lo = 0\nhi = 1\n\n[[features]]\nname = 'mode'\ntype = 'categorical'\n"
                    "choices = ['a', 'b']\n")
    with pytest.raises(StudyFileError, match=r"\[population\]: a typed space"):
        load_study(path)


def test_a_good_population_table_is_read(tmp_path: Path) -> None:
    path = tmp_path / "study.toml"
    path.write_text(STUDY + "[population]\nmin_sessions = 4\nrefresh = 3\ntimeout = 30\n")
    study = load_study(path)
    assert study.population == PopulationSettings(min_sessions=4, refresh=3, timeout=30.0)
    path.write_text(STUDY + CONDITIONS + "[population]\ncondition = 'B'\n")
    assert load_study(path).population == PopulationSettings(condition="B")
    path.write_text(STUDY + "[session]\npopulation = 1\n")
    with pytest.raises(StudyFileError, match="unknown key 'session.population'"):
        load_study(path)


def test_an_item_study_starts_from_the_prior(store: Store, tmp_path: Path) -> None:
    """Items: the population is fitted to the item models, and the next session's
    model starts from it and asks item pairs as before."""
    rng = np.random.default_rng(3)
    csv_path = tmp_path / "items.csv"
    csv_path.write_text("name,a,b\n" + "".join(
        f"i{k},{rng.uniform(0, 1):.3f},{rng.uniform(0, 5):.3f}\n" for k in range(12)))
    task = tasks.load_items(csv_path)
    manager = SessionManager(store, task, SessionConfig(queries=4, calibration="skip"),
                             population=PopulationSettings(min_sessions=2))

    def finish(pid: str) -> str:
        s = manager.start(pid)
        while s.phase == "learning":
            st = s.state()
            q = next(r for r in store.queries(s.id) if r.idx == st["pending"]["index"])
            s.answer(q.idx, "a" if q.za[0] >= q.zb[0] else "b", 1)
        assert s.phase == "done"
        return s.id

    finish("i0")
    finish("i1")
    assert manager.populations is not None and manager.populations.refresh() == 1
    sid = finish("i2")
    assert store.session(sid).config["population"] == 1
    assert all(q.item_a is not None and q.item_b is not None for q in store.queries(sid))
    pop = population.population_of(store, "", 1)
    prior = task.new_model(task.designed_levels("rising"), population=pop)
    z = task.to_model([list(it.features) for it in task.items])
    np.testing.assert_allclose(prior.predict_mean(z), pop.summary(z)["mean"], atol=1e-9)


def test_the_terminal_builds_snapshots_and_starts_from_the_stored_prior(
        store: Store, monkeypatch: Any) -> None:
    """``uupl elicit`` on a study with ``[population]``: a session finished in the
    terminal builds the due snapshot with the server's builder (and says so), the next
    terminal session starts from it, as a session the server starts would, and a build
    that fails is said and leaves the next session cold."""
    from uupl.elicit.terminal import run_terminal

    study = Study(task=tasks.builtin("tabletop"), config=CONFIG,
                  population=PopulationSettings(min_sessions=2, refresh=1))

    def terminal(pid: str) -> str:
        out = io.StringIO()
        code = run_terminal(SessionManager.for_study(store, study), participant=pid,
                            inp=io.StringIO("a2\nb1\n" * 3), out=out)
        assert code == 0, out.getvalue()
        return out.getvalue()

    first = terminal("t0")
    assert "population prior" not in first
    second = terminal("t1")
    assert "building the population prior from 2 finished sessions" in second
    assert "population prior 1 stored." in second
    snap = store.population("", 1)
    assert snap is not None and snap.sessions == ["t0-1", "t1-1"]
    third = terminal("t2")
    assert store.session("t2-1").config["population"] == 1  # started from the prior
    assert "population prior 2 stored." in third            # and counted for the next
    model = final_model(store, "t2-1")
    assert np.ptp(model.predict_mean(PROBES)) > 0
    assert np.array_equal(rebuilt(store, "t2-1").predict_mean(PROBES),
                          model.predict_mean(PROBES))
    # the server's manager of the same study gives a new session the newest snapshot
    assert SessionManager.for_study(store, study).start("s0").config.population == 2

    def broken(models: Any) -> Any:
        raise RuntimeError("no fit today")

    monkeypatch.setattr(population, "fit", broken)
    fourth = terminal("t3")
    assert "the population prior could not be built" in fourth
    assert [p.version for p in store.populations()] == [1, 2]
