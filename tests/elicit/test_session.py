"""The shared session logic: calibration (Algorithm 1 through ``uupl.calibrate``), resume
after a crash at any point with the same queries, stopping rules, outputs."""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import uupl
from uupl.elicit import (
    ElicitationSession,
    SessionConfig,
    SessionManager,
    SqliteStore,
    outputs,
    tasks,
)
from uupl.elicit import store as store_module
from uupl.elicit.errors import ElicitError, UnknownSessionError, WrongPhaseError
from uupl.elicit.session import calibration_function, derived_seed, participant_seed


def answer_all(s: Any, person: Any, limit: int = 10_000) -> list[dict[str, Any]]:
    """Answers calibration pairs and queries until done (or ``limit`` queries)."""
    shown = []
    st = s.state()
    while st["phase"] in ("calibration", "learning"):
        p = st["pending"]
        if st["phase"] == "calibration":
            st = s.answer_calibration(p["index"],
                                      person.calibration_level(p["score_a"], p["score_b"]))
            continue
        if len(shown) >= limit:
            break
        shown.append(p)
        st = s.answer(p["index"], *person.choose(s.task, p["a"]["x"], p["b"]["x"]))
    if st["phase"] == "done":
        s.write_outputs()  # what the server does after acknowledging the last answer
    return shown


def manager(data: Path, task: str = "tabletop", **config: Any) -> SessionManager:
    cfg = {"queries": 8, "calibration_pairs": 5} | config
    return SessionManager(SqliteStore(data), tasks.builtin(task), SessionConfig(**cfg), seed=7)


def test_calibration_uses_uupl_calibrate_on_the_shown_scores(data_dir: Path,
                                                              person: Any) -> None:
    m = manager(data_dir, task="thermal")
    s = m.start("p1")
    s.choose_calibration("run")
    answer_all(s, person, limit=0)
    st = s.state()
    assert st["phase"] == "learning" and st["calibration"]["answered"] == 5
    pairs = SqliteStore(data_dir).calibration_pairs(s.id)
    gaps = [p.gap for p in pairs]
    levels = [p.level for p in pairs]
    assert gaps == pytest.approx([abs(p.score_a - p.score_b) for p in pairs])
    f = calibration_function()
    for p in pairs:  # the stored scores are the calibration function at the stored points
        assert p.score_a == f.score(p.xa) and 0.0 <= p.score_a <= 100.0
    expected = uupl.calibrate(gaps, levels, 100.0, kernel=s.task.kernel())
    assert st["calibration"]["levels"] == expected.u.tolist()
    assert s.model().levels.u.tolist() == expected.u.tolist()
    assert SqliteStore(data_dir).session(s.id).calibration_report["counts"] == [
        levels.count(k) for k in (1, 2, 3, 4)]


def test_skip_uses_the_designed_levels_and_reuse_recalibrates_for_the_new_task(
        data_dir: Path, person: Any) -> None:
    thermal = manager(data_dir, task="thermal", calibration="run")
    s1 = thermal.start("p1")
    answer_all(s1, person, limit=0)
    skip = manager(data_dir, task="tabletop", calibration="skip").start("p2")
    assert skip.model().levels == tasks.builtin("tabletop").designed_levels()
    s2 = manager(data_dir, task="tabletop", calibration="reuse").start("p1")
    st = s2.state()
    assert st["calibration"]["mode"] == "reuse" and st["calibration"]["source"] == s1.id
    pairs = SqliteStore(data_dir).calibration_pairs(s1.id)
    again = uupl.calibrate([p.gap for p in pairs], [p.level for p in pairs], 100.0,
                           kernel=s2.task.kernel())
    assert st["calibration"]["levels"] == again.u.tolist()  # the tabletop kernel's scales
    # levels are in lengthscale units, so two RBF tasks of equal variance share them
    assert st["calibration"]["levels"] == s1.state()["calibration"]["levels"]
    with pytest.raises(WrongPhaseError, match="no earlier calibration"):
        manager(data_dir, calibration="reuse").start("nobody")


def test_a_restarted_process_asks_the_same_queries(tmp_path: Path, person: Any) -> None:
    """Crash after 3 answers (a fresh manager on the same folder = a restarted process):
    the pending query is the stored one, and every later query is the one the
    uninterrupted session asked."""
    whole = manager(tmp_path / "a").start("p1")
    whole.choose_calibration("skip")
    asked = answer_all(whole, person)
    assert len(asked) == 8

    first = manager(tmp_path / "b").start("p1")
    first.choose_calibration("skip")
    before = answer_all(first, person, limit=3)
    pending = first.state()["pending"]
    restarted = manager(tmp_path / "b").get(first.id)
    assert restarted is not first
    assert restarted.state()["pending"] == pending
    after = answer_all(restarted, person)
    assert before + after == asked
    assert restarted.state()["result"] == whole.state()["result"] | {"session": first.id}


def test_resume_after_a_crash_between_answer_and_snapshot(tmp_path: Path,
                                                          person: Any) -> None:
    ref = manager(tmp_path / "ref").start("p1")
    ref.choose_calibration("skip")
    asked = answer_all(ref, person)

    s = manager(tmp_path / "crash").start("p1")
    s.choose_calibration("skip")
    answer_all(s, person, limit=4)
    # as if the process died after committing answer 4, before its snapshot and the next
    # query were written
    c = sqlite3.connect(tmp_path / "crash" / "uupl.sqlite3")
    c.execute("DELETE FROM snapshots WHERE n_answers = 4")
    c.execute("DELETE FROM queries WHERE idx = 4")
    c.commit()
    c.close()
    resumed = manager(tmp_path / "crash").get(s.id)
    assert resumed.state()["pending"] == asked[4]
    assert SqliteStore(tmp_path / "crash").snapshot_count(s.id) == 4
    assert answer_all(resumed, person) == asked[4:]


def test_snapshots_restore_the_model_bit_for_bit(data_dir: Path, person: Any) -> None:
    s = manager(data_dir, queries=5).start("p1")
    s.choose_calibration("skip")
    answer_all(s, person)
    store = SqliteStore(data_dir)
    assert store.snapshot_count(s.id) == 5
    n, text = store.latest_snapshot(s.id, 99) or (0, "")
    assert n == 5
    saved = (store.session_dir(s.id) / "model.json").read_text()
    assert saved == text
    assert uupl.PreferenceModel.from_json(text).to_json() == text
    qs = [q for q in store.queries(s.id) if q.choice]

    def add(model: uupl.PreferenceModel, q: Any) -> None:
        za, zb = np.array(q.za), np.array(q.zb)
        w, lo = (za, zb) if q.choice == "a" else (zb, za)
        model.add(w, lo, level=q.level)

    # restored from any snapshot and fed the answers after it, the model is the
    # uninterrupted one, bit for bit (as is one rebuilt from no snapshot at all)
    for k in range(5):
        snap = store.latest_snapshot(s.id, k)
        if snap is None:
            model = s.task.new_model(s.levels() or s.task.designed_levels())
        else:
            assert snap[0] == k
            model = uupl.PreferenceModel.from_json(snap[1])
        for q in qs[k:]:
            add(model, q)
        assert model.to_json() == text, f"restored from snapshot {k}"
        np.testing.assert_array_equal(model.latent_mode,
                                      uupl.PreferenceModel.from_json(text).latent_mode)


def test_outputs_at_the_end(data_dir: Path, person: Any) -> None:
    s = manager(data_dir, queries=6, calibration="run", calibration_pairs=3).start("p1")
    answer_all(s, person)
    st = s.state()
    folder = SqliteStore(data_dir).session_dir(s.id)
    assert sorted(p.name for p in folder.iterdir()) == sorted(outputs.FILES)
    lines = (folder / "answers.csv").read_text().splitlines()
    assert len(lines) == 7 and lines[0].startswith("session,query,shown_at,answered_at,choice")
    assert len((folder / "calibration.csv").read_text().splitlines()) == 4
    assert (folder / "learned.png").read_bytes()[:4] == b"\x89PNG"
    result = json.loads((folder / "result.json").read_text())
    assert result == st["result"]
    best = result["best"]["features"]
    assert abs(best["x"] - 2.0) < 3.0 and abs(best["y"] - 2.0) < 3.0  # near the liked spot
    assert uupl.PreferenceModel.from_json((folder / "model.json").read_text()).dim == 2


@pytest.mark.parametrize(("threshold", "stop"), [(0.99, "at the cap"), (0.85, "by the drop")])
def test_adaptive_stopping_uses_the_native_rule(data_dir: Path, person: Any, threshold: float,
                                                stop: str) -> None:
    """With 0.99 the drop never gets there (with the fitted kernel it stays below 0.95):
    the cap stops the session. With 0.85 it passes the threshold at a batch boundary
    after the first check (measured: 0.77 after 4 answers, 0.90 after 6), so the batch
    path, not the first check or the cap, ends the session."""
    rule = uupl.AdaptiveStop(initial=4, batch=2, threshold=threshold, max_queries=12)
    s = manager(data_dir, adaptive=True, initial=4, batch=2, threshold=threshold,
                max_queries=12, calibration="skip").start("p1")
    answer_all(s, person)
    st = s.state()
    assert st["phase"] == "done" and st["stop"]["rule"] == "adaptive"
    qs = [q for q in SqliteStore(data_dir).queries(s.id) if q.choice]
    drops = [q.variance_drop for q in qs]
    assert all(d is not None for d in drops)
    n = len(qs)
    # the session stopped exactly where the native rule says stop, and not before
    assert not rule.should_ask_more(n, drops[-1])
    assert all(rule.should_ask_more(k + 1, d) for k, d in enumerate(drops[:-1]))
    assert n in (4, 6, 8, 10, 12)  # the first check, a batch boundary or the cap
    if stop == "at the cap":
        assert n == 12 and drops[-1] < threshold
    else:
        assert 4 < n < 12 and drops[-1] >= threshold
    assert s.seed == participant_seed(7, "p1")  # the participant's own seed
    probes = s.task.probes(derived_seed(s.seed, 2, 0))
    assert rule.variance_drop(s.model(), probes) == pytest.approx(drops[-1])


def test_items_task_asks_among_the_candidates(tmp_path: Path, person: Any) -> None:
    path = tmp_path / "items.csv"
    path.write_text("name,speed,price\n" + "".join(
        f"car {k},{k * 10},{(k * 37) % 100}\n" for k in range(12)))
    task = tasks.load_items(path)
    config = SessionConfig(queries=6, calibration="skip")
    m = SessionManager(SqliteStore(tmp_path / "d"), task, config)
    s = m.start("p1")
    seen = []
    st = s.state()
    while st["phase"] == "learning":
        q = st["pending"]
        a, b = task.items[q["a"]["item"]], task.items[q["b"]["item"]]
        assert q["a"]["x"] == list(a.features) and q["b"]["x"] == list(b.features)
        seen.append((q["a"]["item"], q["b"]["item"]))
        # this person wants speed
        st = s.answer(q["index"], "a" if a.features[0] > b.features[0] else "b", 2)
    assert len(seen) == 6 and all(i != j for i, j in seen)
    best = st["result"]["best"]
    assert best["name"] in {it.name for it in task.items}
    assert best["features"]["speed"] >= 60
    assert s.learned_map()["kind"] == "items"
    # result.json ranks every item, best first, the same best as "best"
    ranking = st["result"]["ranking"]
    assert [r["rank"] for r in ranking] == list(range(1, 13))
    assert sorted(r["item"] for r in ranking) == list(range(12))
    assert all(x["mean"] >= y["mean"] for x, y in zip(ranking, ranking[1:], strict=False))
    assert ranking[0]["name"] == best["name"]
    mean, _ = s.model().predict(task.item_matrix())
    assert [r["mean"] for r in ranking] == sorted(mean.tolist(), reverse=True)


def test_unknown_sessions(data_dir: Path) -> None:
    m = manager(data_dir)
    for bad in ("nobody-1", "../x-1", "p1", "", "a/b-1"):
        with pytest.raises(UnknownSessionError):
            m.get(bad)


def test_a_restart_during_calibration_shows_the_same_pair(data_dir: Path,
                                                          person: Any) -> None:
    s = manager(data_dir, calibration="run").start("p1")
    p0 = s.state()["pending"]
    s.answer_calibration(p0["index"], 2)
    pending = s.state()["pending"]
    assert pending["index"] == 1
    again = manager(data_dir, calibration="run").start("p1")  # resumes the unfinished one
    assert again.id == s.id and again is not s
    assert again.state()["pending"] == pending
    answer_all(again, person, limit=0)
    pairs = SqliteStore(data_dir).calibration_pairs(s.id)
    assert [p.level is not None for p in pairs] == [True] * 5


def test_the_last_answer_is_stored_even_when_the_outputs_fail(data_dir: Path,
                                                             person: Any) -> None:
    """The last answer ends the session (committed with its result); writing the output
    files comes after and fails (``<data>/sessions`` is a file): nothing is lost, and
    any later call (a restarted process, the admin's download) writes them."""
    s = manager(data_dir, queries=3, calibration="skip").start("p1")
    answer_all(s, person, limit=2)
    (data_dir / "sessions").write_text("not a folder")
    p = s.state()["pending"]
    st = s.answer(p["index"], *person.choose(s.task, p["a"]["x"], p["b"]["x"]))
    assert st["answers"] == 3 and st["phase"] == "done" and st["warning"] is None
    with pytest.raises(NotADirectoryError):
        s.write_outputs()
    assert s.outputs_missing() and SqliteStore(data_dir).file_names(s.id) == []
    assert len([q for q in SqliteStore(data_dir).queries(s.id) if q.choice]) == 3
    (data_dir / "sessions").unlink()
    again = manager(data_dir).get(s.id)  # a restarted process
    assert again.write_outputs() is True and not again.outputs_missing()
    assert again.write_outputs() is False  # idempotent
    assert sorted(SqliteStore(data_dir).file_names(s.id)) == sorted(outputs.FILES)
    assert again.state()["result"]["answers"] == 3


def test_an_answer_the_model_cannot_take_yet_is_kept(tmp_path: Path, person: Any,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """Newton fails on the model update after an answer: the answer stays stored and
    acknowledged (with a warning), every later request still works, and once the update
    succeeds the session asks exactly the queries of an uninterrupted one."""
    asked = answer_all(manager(tmp_path / "ref", calibration="skip").start("p1"), person)
    s = manager(tmp_path / "d", calibration="skip").start("p1")
    answer_all(s, person, limit=3)

    def not_converged(model: uupl.PreferenceModel, q: Any) -> None:
        raise uupl.NotConvergedError("Newton's method hit its iteration cap")

    monkeypatch.setattr(ElicitationSession, "_add", staticmethod(not_converged))
    p = s.state()["pending"]
    st = s.answer(p["index"], *person.choose(s.task, p["a"]["x"], p["b"]["x"]))
    assert st["answers"] == 4 and st["pending"] is None and "NotConvergedError" in st["warning"]
    assert manager(tmp_path / "d").get(s.id).state()["answers"] == 4
    monkeypatch.undo()
    resumed = manager(tmp_path / "d").get(s.id)
    assert resumed.state()["warning"] is None and resumed.state()["pending"] == asked[4]
    assert answer_all(resumed, person) == asked[4:]


@pytest.mark.parametrize(("mode", "phase"), [("skip", "learning"), ("run", "calibration")])
def test_a_crash_right_after_creating_a_session_still_makes_the_calibration_choice(
        data_dir: Path, mode: str, phase: str) -> None:
    m = manager(data_dir, calibration=mode)
    # the process died after inserting the session, before making the configured choice
    sid = SqliteStore(data_dir).create_session("p1", m.task.spec(), m.config.to_dict(), 7,
                                         "calibration-choice", None)
    st = manager(data_dir, calibration=mode).get(sid).state()
    assert st["phase"] == phase and st["calibration"]["mode"] == mode
    assert st["pending"] is not None
    assert manager(data_dir, calibration=mode).start("p1").id == sid


def test_two_processes_starting_one_participant_get_one_session(
        data_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    real = store_module.check_participant_id

    def slow(participant: object) -> str:  # widens the gap between looking and creating
        time.sleep(0.2)
        return real(participant)

    monkeypatch.setattr(store_module, "check_participant_id", slow)
    managers = [manager(data_dir, calibration="skip") for _ in range(2)]  # own locks each
    barrier = threading.Barrier(2)
    ids: list[str] = []

    def start(m: SessionManager) -> None:
        barrier.wait()
        ids.append(m.start("p1").id)

    threads = [threading.Thread(target=start, args=(m,)) for m in managers]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert ids == ["p1-1", "p1-1"]
    assert [r.id for r in SqliteStore(data_dir).sessions()] == ["p1-1"]


def test_attention_checks_with_a_dominated_pair(data_dir: Path) -> None:
    """A pair whose one option is better on every monotone feature (and equal on the
    others), before the first answer and after three: stored as ``'dominated'``, not
    learned from, and scored by whether the better option was chosen."""
    m = manager(data_dir, queries=4, calibration="skip", dominated_checks=(0, 3),
                monotone=(("x", "higher"),))
    s = m.start("p1")
    st, kinds, learned = s.state(), [], 0
    while st["phase"] == "learning":
        q = next(q for q in SqliteStore(data_dir).queries(s.id) if q.choice is None)
        kinds.append(q.kind)
        a, b = st["pending"]["a"]["x"], st["pending"]["b"]["x"]
        if q.kind == "dominated":
            assert a[1] == b[1] and a[0] != b[0]  # y equal, x differs
            choice = "a" if a[0] > b[0] else "b"
            if kinds.count("dominated") == 2:
                choice = "b" if choice == "a" else "a"  # the second one is failed
        else:
            choice, learned = "a", learned + 1
        st = s.answer(st["pending"]["index"], choice, 2)
    assert kinds == ["dominated", "model", "model", "model", "dominated", "model"]
    assert st["answers"] == 4 and len(s.model().comparisons) == 4
    assert s.consistency()["attention"] == {"checks": 2, "passed": 1, "score": 0.5}
    assert st["result"]["consistency"]["attention"]["checks"] == 2


def test_dominance_on_items_and_its_errors(tmp_path: Path) -> None:
    path = tmp_path / "items.csv"
    path.write_text("name,price,size\nA,10,2\nB,20,2\nC,15,3\n")
    task = tasks.load_items(path)
    mono = (("price", "lower"),)
    za, zb, ia, ib = task.dominated_pair(mono, seed=1)
    assert (ia, ib) in ((0, 1),)  # only A (cheaper, same size) dominates B
    assert task.dominance(za, zb, mono) == 1 and task.dominance(zb, za, mono) == -1
    both = (("price", "lower"), ("size", "higher"))
    pairs = {task.dominated_pair(both, seed=k)[2:] for k in range(20)}
    assert pairs == {(0, 1), (2, 1)}  # C is dearer than A but bigger: no dominance there
    with pytest.raises(ElicitError, match="no feature 'colour'"):
        task.dominated_pair((("colour", "higher"),), 0)
    with pytest.raises(ElicitError, match="no item dominates another"):
        task.dominated_pair((("size", "lower"),), 0)  # A and B tie on size, C differs in price
    with pytest.raises(ElicitError, match="dominated_checks need monotone"):
        SessionConfig(dominated_checks=(2,))
    with pytest.raises(ElicitError, match="'higher' \\| 'lower'"):
        SessionConfig(monotone=(("price", "cheaper"),))
