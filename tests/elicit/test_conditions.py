"""Studies of several conditions within each participant: the plan, the study file's new
keys, the session flow through trials and questions pages, and the study's safety rails."""

from __future__ import annotations

import itertools
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from uupl.elicit.app import check_study_version
from uupl.elicit.errors import (
    AlreadyAnsweredError,
    InvalidAnswerError,
    QueryNotAskedError,
    WrongPhaseError,
)
from uupl.elicit.plan import (
    Condition,
    Design,
    Question,
    block_orders,
    check_response,
    make_plan,
    williams,
)
from uupl.elicit.session import SessionManager
from uupl.elicit.store import SqliteStore
from uupl.elicit.study import StudyFileError, load_study

STUDY = """
title = "Two conditions"
version = "1"
[task]
bounds = "0:1,0:1"
names = "speed,care"
[session]
queries = 3
[[conditions]]
name = "NU"
answers = "binary"
[[conditions]]
name = "CU"
queries = 4
[design]
trials = 2
[calibration]
pairs = 3
min = 2
[[questions]]
id = "rating"
text = "How well was it learnt?"
when = "after_trial"
show = "learned"
labels = ["badly", "perfectly"]
[[questions]]
id = "age"
text = "Your age"
kind = "number"
when = "start"
integer = true
min = 18
max = 100
[[questions]]
id = "comment"
text = "Anything else?"
kind = "text"
when = "end"
required = false
"""


def write(tmp_path: Path, text: str = STUDY, name: str = "study.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize("n", range(1, 7))
def test_williams_squares_are_balanced(n: int) -> None:
    rows = williams(n)
    assert len(rows) == (n if n % 2 == 0 else 2 * n)
    for row in rows:
        assert sorted(row) == list(range(n))
    # every condition in every position equally often
    for pos in range(n):
        assert Counter(r[pos] for r in rows) == {c: len(rows) // n for c in range(n)}
    # every ordered pair of neighbours equally often
    follows = Counter((r[k], r[k + 1]) for r in rows for k in range(n - 1))
    if n > 1:
        assert set(follows) == set(itertools.permutations(range(n), 2))
        assert len(set(follows.values())) == 1


def test_block_orders() -> None:
    cs = tuple(Condition(name) for name in ("NU", "UU", "CU"))
    fixed = Design(cs, trials=2, order="fixed")
    assert block_orders(fixed, 5, 0) == [[0, 1, 2], [0, 1, 2]]
    rnd = Design(cs, trials=3, order="random")
    assert block_orders(rnd, 1, 7) == block_orders(rnd, 1, 7)  # reproducible
    assert all(sorted(b) == [0, 1, 2] for b in block_orders(rnd, 1, 7))
    cb = Design(cs, trials=2)
    firsts = Counter(block_orders(cb, k, 0)[0][0] for k in range(6))
    assert firsts == {0: 2, 1: 2, 2: 2}


def test_make_plan_places_every_page() -> None:
    qs = (Question("a", "start?", kind="text", when="start"),
          Question("r", "rate", when="after_trial"),
          Question("c", "condition?", kind="choice", options=("x", "y"),
                   when="after_condition"),
          Question("e", "end?", kind="likert", when="end"))
    d = Design((Condition("A"), Condition("B")), trials=2, questions=qs)
    plan = make_plan(d, 0, 0, {"A": {}, "B": {}})
    kinds = [(s["kind"], s.get("when"), s.get("condition")) for s in plan]
    assert kinds[0] == ("questions", "start", None) and kinds[-1] == ("questions", "end", None)
    trials = [s for s in plan if s["kind"] == "trial"]
    assert [t["trial"] for t in trials] == [0, 1, 2, 3]
    assert Counter(t["condition"] for t in trials) == {"A": 2, "B": 2}
    assert [t["repetition"] for t in trials] == [0, 0, 1, 1]
    # an after_trial page after every trial; after_condition after each last run
    assert sum(s.get("when") == "after_trial" for s in plan) == 4
    last = [s for s in plan if s.get("when") == "after_condition"]
    assert sorted(s["condition"] for s in last) == ["A", "B"]
    assert all(s["trial"] >= 2 for s in last)


def test_questions_check_their_answers() -> None:
    scale = Question("r", "rate").public()
    assert scale["min"] == 1 and scale["max"] == 10
    assert check_response(scale, 7) == 7 and check_response(scale, 7.0) == 7
    for bad in (0, 11, 7.5, "7", True, float("nan"), [7]):
        with pytest.raises(InvalidAnswerError, match="'r'"):
            check_response(scale, bad)
    with pytest.raises(InvalidAnswerError, match="needs an answer"):
        check_response(scale, None)
    likert = Question("l", "agree?", kind="likert").public()
    assert check_response(likert, "Agree") == "Agree"
    with pytest.raises(InvalidAnswerError, match="not one of its options"):
        check_response(likert, "Maybe")
    num = Question("n", "age", kind="number", min=18, max=99, integer=True,
                   required=False).public()
    assert check_response(num, None) is None and check_response(num, 40) == 40
    for bad in (17, 100, 40.5, "40"):
        with pytest.raises(InvalidAnswerError):
            check_response(num, bad)
    text = Question("t", "say", kind="text", max_length=5).public()
    assert check_response(text, "hello") == "hello"
    with pytest.raises(InvalidAnswerError, match="at most 5"):
        check_response(text, "hello!")


def test_an_integer_too_large_for_a_float_is_refused_not_a_crash() -> None:
    """Regression: JSON integers have no limit on digits, and ``math.isfinite`` of one
    beyond a float's range raised OverflowError (a 500 from ``POST .../responses``)."""
    for q in (Question("n", "age", kind="number").public(),
              Question("n2", "age", kind="number", integer=True).public(),
              Question("r", "rate").public()):
        for bad in (10**400, -(10**400)):
            with pytest.raises(InvalidAnswerError, match="takes a number"):
                check_response(q, bad)
    # a large integer a float holds is still a number
    assert check_response(Question("n", "big", kind="number").public(), 10**300) == 10**300


def test_a_text_answer_that_is_not_text_is_refused() -> None:
    """Regression: the terminal reads undecodable bytes as lone surrogates ("\\udcff");
    stored as a text answer, one made every study export fail."""
    text = Question("t", "say", kind="text").public()
    assert check_response(text, "caf\u00e9 \U0001f600") == "caf\u00e9 \U0001f600"
    for bad in ("caf\udce9", "\ud800", "x\udfff"):
        with pytest.raises(InvalidAnswerError, match="'t': the answer is not valid text"):
            check_response(text, bad)


@pytest.mark.parametrize(("edit", "message"), [
    ('[[conditions]]\nnmae = "X"\n', "unknown key 'conditions\\[2\\].nmae'"),
    ('[[conditions]]\nanswers = "levels"\n', "conditions\\[2\\] needs a name"),
    ('[[conditions]]\nname = "NU"\n', "condition names must be distinct"),
    ('[[conditions]]\nname = "X"\nanswers = "graded"\n', "answers must be one of"),
    ('[[conditions]]\nname = "X"\nlevels = "fitted"\n', "levels must be one of"),
    ('[[conditions]]\nname = "X"\ncalibration_pairs = 4\n', "unknown key"),
    ('[[conditions]]\nname = "X"\nqueries = 0\n', "queries must be in"),
    ('[[conditions]]\nname = "X"\nqueries = "many"\n', "must be an integer"),
    ('[[questions]]\nid = "q"\ntext = "t"\nkind = "slider"\n', "kind must be one of"),
    ('[[questions]]\nid = "q"\ntext = "t"\nwhen = "later"\n', "when must be one of"),
    ('[[questions]]\nid = "q"\ntxet = "t"\n', "unknown key 'questions\\[3\\].txet'"),
    ('[[questions]]\nid = "q"\n', "needs 'text'"),
    ('[[questions]]\nid = "rating"\ntext = "again"\n', "question ids must be distinct"),
    ('[[questions]]\nid = "q"\ntext = "t"\nkind = "choice"\noptions = ["one"]\n',
     "at least two distinct"),
    ('[[questions]]\nid = "q"\ntext = "t"\nmin = 5\nmax = 2\n', "min < max"),
    # regression: inf made int() raise OverflowError, nan passed every comparison
    ('[[questions]]\nid = "q"\ntext = "t"\nmin = inf\n', "min must be a finite number"),
    ('[[questions]]\nid = "q"\ntext = "t"\nkind = "number"\nmax = nan\n',
     "max must be a finite number"),
    ('[[questions]]\nid = "q"\ntext = "t"\nkind = "number"\nmin = -inf\n',
     "min must be a finite number"),
    ('[[questions]]\nid = "q"\ntext = "t"\nwhen = "start"\nshow = "learned"\n',
     "needs a page after a trial"),
])
def test_every_new_key_names_its_mistake(tmp_path: Path, edit: str, message: str) -> None:
    with pytest.raises(StudyFileError, match=message):
        load_study(write(tmp_path, STUDY + edit))


@pytest.mark.parametrize(("old", "new", "message"), [
    ("trials = 2", "trails = 2", "unknown key 'design.trails'"),
    ("trials = 2", "trials = 0", "design.trials must be in"),
    ("trials = 2", 'trials = 2\norder = "latin"', "design.order must be one of"),
    ("pairs = 3", 'pairs = 3\ntask = "driving"', "calibration.task must be one of"),
    ("min = 2", "min = 9", "calibration_min must be in"),
    ('version = "1"', "version = 1", "version must be a string"),
    ('version = "1"', 'returning = "maybe"', "returning must be one of"),
])
def test_design_and_calibration_keys(tmp_path: Path, old: str, new: str, message: str) -> None:
    with pytest.raises(StudyFileError, match=message):
        load_study(write(tmp_path, STUDY.replace(old, new)))


def test_tables_that_need_conditions(tmp_path: Path) -> None:
    text = '[task]\nbuiltin = "thermal"\n[design]\ntrials = 2\n'
    with pytest.raises(StudyFileError, match="needs \\[\\[conditions\\]\\]"):
        load_study(write(tmp_path, text))


def answer_everything(s: Any, rating: int = 5, on_query: Any = None) -> dict[str, Any]:
    """Answers every page of session ``s`` to its end (``on_query(s)`` before each query
    answer); returns the final state and the progress seen on each page."""
    st = s.state()
    seen = []
    while st["phase"] != "done":
        p = st["pending"]
        assert p is not None, st
        seen.append(st["progress"])
        if p["kind"] == "questions":
            ans = {q["id"]: {"scale": rating, "number": 30}.get(q["kind"], "")
                   for q in p["questions"]}
            st = s.answer_questions(p["step"], ans)
        elif p["kind"] == "calibration":
            st = s.answer_calibration(p["index"], 2)
        else:
            if on_query is not None:
                on_query(s)
            st = s.answer(p["index"], "a", 2 if st["confidence"] else None)
    seen.append(st["progress"])
    return {"state": st, "progress": seen}


def test_a_study_of_two_conditions_runs_trial_by_trial(tmp_path: Path) -> None:
    study = load_study(write(tmp_path))
    store = SqliteStore(tmp_path / "data")
    m = SessionManager.for_study(store, study)
    orders = []
    for pid in ("p1", "p2"):
        s = m.start(pid)
        run = answer_everything(s)
        st = run["state"]
        # the progress counts every page and moves by one per page
        totals = {p["total"] for p in run["progress"]}
        assert totals == {1 + 3 + 3 + 4 + 4 + 3 + 4 + 1}
        assert [p["done"] for p in run["progress"]] == list(range(len(run["progress"])))
        trials = store.trials(s.id)
        orders.append([t.condition for t in trials])
        assert [t.trial for t in trials] == [0, 1, 2, 3]
        assert all(t.finished_at and t.model_json for t in trials)
        assert {t.condition: t.result["answers"] for t in trials} == {"NU": 3, "CU": 4}
        assert [t["condition"] for t in st["result"]["trials"]] == orders[-1]
        # NU's answers carry no level; CU's do; queries belong to their trials
        for q in store.queries(s.id):
            cond = trials[q.trial].condition
            assert (q.level is None) == (cond == "NU")
        steps = [r.step for r in store.responses(s.id)]
        assert len(steps) == 6 and steps[0] == 0
        row = store.session(s.id)
        assert row.study_version == "1" and row.study_hash == study.file_hash
        assert row.levels is not None and row.calibration_mode == "run"
        # each trial has its own seed
        assert len({t.seed for t in trials}) == 4
    assert orders[0] != orders[1]  # counterbalanced
    assert orders[0][:2] == orders[1][:2][::-1]


def test_answers_that_do_not_fit_the_trial_or_page_change_nothing(tmp_path: Path) -> None:
    study = load_study(write(tmp_path))
    store = SqliteStore(tmp_path / "data")
    s = SessionManager.for_study(store, study).start("p1")
    st = s.state()
    assert st["pending"]["kind"] == "questions" and st["pending"]["step"] == 0
    before = store.dump()
    for bad in ({"age": 12}, {"age": "thirty"}, {}, {"age": 30, "extra": 1}, [30]):
        with pytest.raises(InvalidAnswerError):
            s.answer_questions(0, bad)
    with pytest.raises(QueryNotAskedError):
        s.answer_questions(1, {"age": 30})
    assert store.dump() == before
    s.answer_questions(0, {"age": 30})
    s.answer_questions(0, {"age": 30})  # the same answers again: fine
    with pytest.raises(AlreadyAnsweredError):
        s.answer_questions(0, {"age": 31})
    # the first trial: a binary one takes no level, a levels one needs one
    st = s.state()
    while st["phase"] == "calibration":
        st = s.answer_calibration(st["pending"]["index"], 1)
    assert st["phase"] == "learning"
    q = st["pending"]["index"]
    before = store.dump()
    if st["confidence"]:
        with pytest.raises(InvalidAnswerError, match="level"):
            s.answer(q, "a", None)
    else:
        with pytest.raises(InvalidAnswerError, match="choice alone"):
            s.answer(q, "a", 2)
    assert store.dump() == before


def test_finishing_calibration_early_needs_its_minimum(tmp_path: Path) -> None:
    text = STUDY.replace('id = "age"', 'id = "age"').replace('when = "start"', 'when = "end"')
    study = load_study(write(tmp_path, text))
    s = SessionManager.for_study(SqliteStore(tmp_path / "data"), study).start("p1")
    st = s.state()
    assert st["phase"] == "calibration" and st["calibration"]["min"] == 2
    st = s.answer_calibration(st["pending"]["index"], 2)
    with pytest.raises(WrongPhaseError, match="at least 2 calibration pairs"):
        s.finish_calibration()
    st = s.answer_calibration(st["pending"]["index"], 3)
    assert s.finish_calibration()["phase"] == "learning"


def test_a_changed_study_file_needs_a_new_version(tmp_path: Path) -> None:
    store = SqliteStore(tmp_path / "data")
    v1 = load_study(write(tmp_path))
    check_study_version(store, v1)
    SessionManager.for_study(store, v1).start("p1")
    check_study_version(store, v1)  # the same file again
    changed = load_study(write(tmp_path, STUDY.replace("queries = 4", "queries = 5"), "b.toml"))
    with pytest.raises(StudyFileError, match="--new-version"):
        check_study_version(store, changed)
    with pytest.raises(StudyFileError, match="version is still '1'"):
        check_study_version(store, changed, new_version=True)
    v2 = load_study(write(tmp_path, STUDY.replace("queries = 4", "queries = 5").replace(
        'version = "1"', 'version = "2"'), "c.toml"))
    check_study_version(store, v2, new_version=True)
    SessionManager.for_study(store, v2).start("p2")
    check_study_version(store, v2)  # once started, the new version needs no flag
    assert {v for v, _, _ in store.study_versions()} == {"1", "2"}


def test_decline_pilot_and_exclude(tmp_path: Path) -> None:
    text = 'title = "t"\n[task]\nbuiltin = "thermal"\n[text]\nconsent = "Agree?"\n' \
           '[completion]\ndecline_code = "NOCONSENT"\n'
    study = load_study(write(tmp_path, text))
    assert study.declined() == {"code": "NOCONSENT", "redirect": ""}
    store = SqliteStore(tmp_path / "data")
    m = SessionManager.for_study(store, study, pilot=True)
    s = m.start("p1")
    st = s.decline()
    assert st["phase"] == "declined"
    with pytest.raises(WrongPhaseError):
        s.answer_calibration(0, 1)
    s2 = m.start("p2")
    s2.consent()
    with pytest.raises(WrongPhaseError, match="consent was given"):
        s2.decline()
    rows = {r.id: r for r in store.sessions()}
    assert rows["p1-1"].pilot and rows["p1-1"].phase == "declined"
    store.set_excluded("p2-1", True)
    assert store.session("p2-1").excluded and not store.session("p1-1").excluded
    store.set_excluded("p2-1", False)
    assert not store.session("p2-1").excluded


def test_texts_reach_the_page_and_ids_do_not(tmp_path: Path) -> None:
    text = STUDY + '[text]\nprefer_a = "Ich bevorzuge A"\nprogress = "Seite {done} von {total}"\n'
    study = load_study(write(tmp_path, text))
    texts = study.public()["texts"]
    assert texts["prefer_a"] == "Ich bevorzuge A" and texts["send"] == "Send answer"
    with pytest.raises(StudyFileError, match="unknown key 'text.prefer_c'"):
        load_study(write(tmp_path, STUDY + '[text]\nprefer_c = "x"\n', "d.toml"))


def test_the_terminal_runs_a_study_of_conditions(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    import io

    from uupl import cli

    text = STUDY.replace("trials = 2", "trials = 1").replace("pairs = 3\nmin = 2",
                                                               "pairs = 2\nmin = 1")
    path = write(tmp_path, text)
    study = load_study(path)
    plan = study.plan_for(study.seed)(0)
    lines = []
    for st in plan:  # calibration (two pairs) comes before the first trial
        if st["kind"] == "questions":
            lines += ["forty", "40"] if st["when"] == "start" else (
                ["7"] if st["when"] == "after_trial" else ["Nice Study"])
        else:
            lines += (["2", "3"] if st["trial"] == 0 else []) + (
                ["a"] * 3 if st["condition"] == "NU" else ["b2"] * 4)
    monkeypatch.setattr("sys.stdin", io.StringIO("\n".join(lines) + "\n"))
    data = tmp_path / "data"
    assert cli.main(["elicit", "--study", str(path), "--data", str(data), "--participant",
                     "t1"]) == 0
    out = capsys.readouterr().out
    assert "A few questions" in out and "parts finished" in out
    store = SqliteStore(data)
    assert store.session("t1-1").phase == "done"
    values = {r.question: r.value for r in store.responses("t1-1")}
    assert values == {"age": 40, "rating": 7, "comment": "Nice Study"}  # case kept
    levels = {store.trials("t1-1")[q.trial].condition: q.level
              for q in store.queries("t1-1")}
    assert levels == {"NU": None, "CU": 2}


def test_the_admin_page_downloads_the_report(serve: Any) -> None:
    import io
    import zipfile

    from uupl.elicit.session import SessionConfig

    client = serve(config=SessionConfig(queries=2, calibration="skip"))
    st = client.ready("/api/sessions", client.post("/api/sessions", {"participant": "z1"})[1])
    while st["phase"] != "done":
        st = client.ready(f"/api/sessions/{st['token']}/answers", client.post(
            f"/api/sessions/{st['token']}/answers",
            {"query": st["pending"]["index"], "choice": "a", "level": 1})[1]) | {
            "token": st["token"]}
    assert client.raw("GET", "/api/admin/report.zip")[0] == 401
    status, body, ctype = client.raw("GET", "/api/admin/report.zip", headers=client.admin())
    assert status == 200 and ctype == "application/zip"
    names = zipfile.ZipFile(io.BytesIO(body)).namelist()
    assert {"report/trials.csv", "report/ratings.csv", "report/participants.csv",
            "report/report.html"} <= set(names)
    trials = zipfile.ZipFile(io.BytesIO(body)).read("report/trials.csv").decode()
    assert "z1-1" in trials


def test_ratings_beside_the_robots_planned_trajectory(tmp_path: Path) -> None:
    text = '''
[task]
builtin = "tabletop"
[session]
queries = 3
[[conditions]]
name = "NU"
answers = "binary"
[[questions]]
id = "path"
text = "How good is the robot's path?"
when = "after_trial"
show = "trajectory"
'''
    study = load_study(write(tmp_path, text))
    s = SessionManager.for_study(SqliteStore(tmp_path / "data"), study).start("p1")
    st = s.state()
    while st["phase"] == "learning":
        st = s.answer(st["pending"]["index"], "a", None)
    assert st["phase"] == "questions"
    t = st["pending"]["learned"]["trajectory"]
    path = t["path"]
    assert path[0] == pytest.approx([-4.5, -4.5], abs=0.3)
    assert path[-1] == pytest.approx([4.5, 4.5], abs=0.3)
    assert len(t["speed"]) == len(path) and all(0 < v <= 0.2 + 1e-12 for v in t["speed"])
    assert t["seconds"] > 0
    # a 1-D task cannot plan a path on a table
    with pytest.raises(StudyFileError, match="needs a 2-D box task"):
        load_study(write(tmp_path, text.replace('builtin = "tabletop"',
                                                'builtin = "thermal"'), "t.toml"))


def test_a_condition_sets_its_own_likelihood(tmp_path: Path) -> None:
    text = STUDY.replace('[[conditions]]\nname = "CU"\nqueries = 4',
                         '[[conditions]]\nname = "CU"\nqueries = 4\nlikelihood = "logistic"')
    study = load_study(write(tmp_path, text))
    s = SessionManager.for_study(SqliteStore(tmp_path / "data"), study).start("p1")

    def check(s: Any) -> None:
        cond = s.trial_step()["condition"]
        assert s.model().likelihood == ("logistic" if cond == "CU" else "probit")

    answer_everything(s, on_query=check)
    for bad, msg in (('likelihood = "cauchy"', "likelihood must be one of"),
                     ('likelihood = "probit"\nallow_ties = true', "allow_ties needs")):
        with pytest.raises(StudyFileError, match=msg):
            load_study(write(tmp_path, STUDY.replace(
                '[[conditions]]\nname = "CU"', f'[[conditions]]\nname = "CU"\n{bad}'),
                "bad.toml"))


def test_a_condition_sets_its_own_query_goal(tmp_path: Path) -> None:
    text = STUDY.replace('[[conditions]]\nname = "CU"\nqueries = 4',
                         '[[conditions]]\nname = "CU"\nqueries = 4\ngoal = "best"')
    study = load_study(write(tmp_path, text))
    s = SessionManager.for_study(SqliteStore(tmp_path / "data"), study).start("p1")
    goals: dict[str, Any] = {}

    def note(s: Any) -> None:
        goals[s.trial_step()["condition"]] = s.model().goal

    answer_everything(s, on_query=note)
    assert goals == {"NU": "learn", "CU": "best"}
    with pytest.raises(StudyFileError, match="goal must be one of"):
        load_study(write(tmp_path, STUDY.replace(
            '[[conditions]]\nname = "CU"', '[[conditions]]\nname = "CU"\ngoal = "fast"'),
            "bad.toml"))


def test_a_condition_fixes_its_own_kernel(tmp_path: Path) -> None:
    text = STUDY.replace('[[conditions]]\nname = "CU"\nqueries = 4',
                         '[[conditions]]\nname = "CU"\nqueries = 4\nkernel_gamma = 0.7')
    study = load_study(write(tmp_path, text))
    s = SessionManager.for_study(SqliteStore(tmp_path / "data"), study).start("p1")
    kernels: dict[str, Any] = {}

    def note(s: Any) -> None:
        kernels[s.trial_step()["condition"]] = repr(s.model().kernel)

    answer_everything(s, on_query=note)
    assert kernels["CU"] == "RBF(gamma=0.7, variance=1)" and kernels["NU"] != kernels["CU"]
    for bad in ("0", "-1", '"wide"'):
        with pytest.raises(StudyFileError, match="kernel_gamma"):
            load_study(write(tmp_path, STUDY.replace(
                '[[conditions]]\nname = "CU"',
                f'[[conditions]]\nname = "CU"\nkernel_gamma = {bad}'), "bad.toml"))
