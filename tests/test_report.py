"""The study report (:mod:`uupl.report`): its tables, its statistics against
``scipy.stats.wilcoxon`` and a hand computation, what it leaves out, its page, its
command and its DataFrames. Every study here is built by hand through the store's own
methods, with values chosen so the expected tables can be written down."""

from __future__ import annotations

import csv
import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uupl import cli, report
from uupl.elicit import tasks
from uupl.elicit.store import SqliteStore

LEVELS = [0.1, 0.2, 0.3, 0.4]
START = {"kind": "questions", "when": "start", "trial": None, "condition": None,
         "questions": [{"id": "age", "kind": "number", "text": "Your age?"}]}
END = {"kind": "questions", "when": "end", "trial": None, "condition": None,
       "questions": [{"id": "easy", "kind": "likert", "text": "It was easy.",
                      "options": ["no", "somewhat", "yes"]}]}
AFTER = [{"id": "rating", "kind": "scale", "text": "How well does it match you?",
          "min": 1, "max": 10},
         {"id": "comment", "kind": "text", "text": "Anything to add?"}]
COMMENT = "<b>fine</b>"  # a participant's text: escaped in the page


@pytest.fixture(scope="module")
def model() -> tuple[str, dict[str, Any]]:
    """A real thermal model with two answers (its JSON) and its best point."""
    task = tasks.builtin("thermal")
    m = task.new_model(task.designed_levels())
    m.add([20.0], [15.0], 1)
    m.add([22.0], [26.0], 2)
    return m.to_json(), task.best(m)


def plan_of(order: list[str], reps: int) -> list[dict[str, Any]]:
    """A start page, ``reps`` blocks of ``order`` each with a rating page after every
    trial, and an end page."""
    steps: list[dict[str, Any]] = [START]
    t = 0
    for r in range(reps):
        for c in order:
            steps.append({"kind": "trial", "trial": t, "condition": c, "repetition": r})
            steps.append({"kind": "questions", "when": "after_trial", "trial": t,
                          "condition": c, "questions": AFTER})
            t += 1
    steps.append(END)
    return steps


def add_participant(store: SqliteStore, pid: str, cells: dict[tuple[str, int], dict[str, Any]],
                    model: tuple[str, dict[str, Any]], *, order: list[str], reps: int,
                    pilot: bool = False, stop_after: int | None = None) -> str:
    """A session of ``pid`` through :func:`plan_of` with the store's methods; trial
    ``(condition, repetition)`` gets ``cells[...]``'s answers, seconds and rating.
    ``stop_after``: the session stops on the page after that many trials."""
    model_json, best = model
    sid = store.create_session(pid, tasks.builtin("thermal").spec(), {}, 1,
                               "calibration-choice", None, plan=lambda _: plan_of(order, reps),
                               study_hash="h1", study_version="v1", pilot=pilot)
    store.consent(sid)
    plan = store.session(sid).plan
    assert plan is not None
    done = 0
    for step, s in enumerate(plan):
        final = {"finished": True} if step == len(plan) - 1 else None
        if s["kind"] == "questions":
            if s["when"] == "start":
                assert store.answer_questions(sid, step, {"age": 30}, final)
                assert store.settle_levels(sid, "calibration-choice", "skip", None, LEVELS,
                                           None)
            elif s["when"] == "end":
                assert store.answer_questions(sid, step, {"easy": "somewhat"}, final)
            else:
                cell = cells[(s["condition"], plan[step - 1]["repetition"])]
                assert store.answer_questions(
                    sid, step, {"rating": cell["rating"], "comment": COMMENT}, final)
            continue
        if stop_after is not None and done == stop_after:
            break
        t, c, r = s["trial"], s["condition"], s["repetition"]
        cell = cells[(c, r)]
        store.start_trial(sid, t, step, c, r, 100 + t)
        store.add_query(sid, t, 7, [5.0], [8.0], None, None, trial=t, step=step)
        assert store.answer_query(sid, t, "a", 1)
        result = {"answers": cell["answers"], "seconds": cell["seconds"], "best": best,
                  "consistency": {"checks": 1, "consistent": 1, "score": 1.0,
                                  "attention": {"checks": 2, "passed": 1, "score": 0.5}},
                  "condition": c, "trial": t, "repetition": r}
        assert store.finish_trial(sid, t, step, result, model_json, final)
        done += 1
    return sid


#: The hand-made table: seven participants, two conditions, two runs each. Participant k's
#: mean accuracy is NU_MEAN[k] under NU and NU_MEAN[k] - DIFF[k] under UU; its runs lie
#: 0.02 either side of the mean. |DIFF| ranks 2, 1, 5, 3, 4, 6, 7.
NU_MEAN = [0.80, 0.75, 0.90, 0.60, 0.70, 0.85, 0.50]
DIFF = [0.10, -0.05, 0.25, 0.15, 0.20, 0.30, -0.35]
#: T+ = 2 + 5 + 3 + 4 + 6 = 20, T- = 1 + 7 = 8: r = (20 - 8) / (20 + 8) = 3/7.
T_PLUS, T_MINUS, RANK_BISERIAL = 20.0, 8.0, 3 / 7


def accuracy_of(k: int, cond: str, rep: int) -> float:
    mean = NU_MEAN[k] - (DIFF[k] if cond == "UU" else 0.0)
    return mean + (0.02 if rep == 0 else -0.02)


def cells_of(k: int) -> dict[tuple[str, int], dict[str, Any]]:
    """Participant k's values: answers 20 + rep (NU) or 22 + rep (UU), seconds 60 + 10k +
    rep, rating k + 1 (+1 under UU)."""
    return {(c, r): {"answers": (20 if c == "NU" else 22) + r, "seconds": 60.0 + 10 * k + r,
                     "rating": k + 1 + (c == "UU")}
            for c in ("NU", "UU") for r in (0, 1)}


@pytest.fixture()
def study(tmp_path: Path, model: tuple[str, dict[str, Any]]
          ) -> tuple[SqliteStore, dict[tuple[str, int], float], list[str]]:
    """The hand-made table as a store: its truth and its session ids."""
    store = SqliteStore(tmp_path / "data")
    truth: dict[tuple[str, int], float] = {}
    sids = []
    for k in range(len(NU_MEAN)):
        order = ["NU", "UU"] if k % 2 == 0 else ["UU", "NU"]
        sid = add_participant(store, f"p{k}", cells_of(k), model, order=order, reps=2)
        sids.append(sid)
        for s in plan_of(order, 2):
            if s["kind"] == "trial":
                truth[(sid, s["trial"])] = accuracy_of(k, s["condition"], s["repetition"])
    return store, truth, sids


def read_csv(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    with path.open(encoding="utf-8", newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [dict(zip(rows[0], r, strict=True)) for r in rows[1:]]


def pair_row(rows: list[dict[str, Any]], outcome: str) -> dict[str, Any]:
    (row,) = [r for r in rows if r["outcome"] == outcome and r["row"] == "pair"]
    return row


# ---------------------------------------------------------------------------- tables
def test_csvs_have_their_rows_and_columns(study: Any, tmp_path: Path) -> None:
    store, truth, sids = study
    paths = report.build_report(store, tmp_path / "out", truth=truth, learned=False)
    head, trials = read_csv(paths.trials)
    assert tuple(head) == report.TRIAL_COLUMNS
    assert len(trials) == 7 * 4
    first = trials[:4]  # p0: NU, UU, NU, UU
    assert [r["condition"] for r in first] == ["NU", "UU", "NU", "UU"]
    assert [r["repetition"] for r in first] == ["0", "0", "1", "1"]
    assert [r["position"] for r in first] == ["1", "2", "1", "2"]
    assert [r["answers"] for r in first] == ["20", "22", "21", "23"]
    assert [float(r["seconds"]) for r in first] == [60.0, 60.0, 61.0, 61.0]
    assert {r["consistency"] for r in trials} == {"1.0"}
    assert {r["attention"] for r in trials} == {"0.5"}
    assert {r["study_version"] for r in trials} == {"v1"}
    assert first[0]["best"].startswith("temperature")
    assert float(first[0]["best_sd"]) > 0
    assert float(first[1]["accuracy"]) == pytest.approx(accuracy_of(0, "UU", 0))
    assert [r["condition"] for r in trials[4:6]] == ["UU", "NU"]  # p1 counterbalanced

    head, ratings = read_csv(paths.ratings)
    assert tuple(head) == report.RATING_COLUMNS
    mine = [r for r in ratings if r["session"] == sids[1]]
    assert len(mine) == 1 + 2 * 4 + 1  # start, (rating + comment) x 4 trials, end
    start = [r for r in mine if r["when"] == "start"]
    assert start == [{"participant": "p1", "session": sids[1], "study_version": "v1",
                      "condition": "", "trial": "", "when": "start", "question": "age",
                      "kind": "number", "value": "30", "score": "30.0"}]
    end = [r for r in mine if r["when"] == "end"]
    assert [(r["question"], r["value"], r["score"], r["condition"]) for r in end] == [
        ("easy", "somewhat", "2.0", "")]  # likert: the option's place
    rates = [r for r in mine if r["question"] == "rating"]
    assert [(r["condition"], r["trial"], r["value"]) for r in rates] == [
        ("UU", "0", "3"), ("NU", "1", "2"), ("UU", "2", "3"), ("NU", "3", "2")]
    assert {r["value"] for r in mine if r["question"] == "comment"} == {COMMENT}

    head, people = read_csv(paths.participants)
    assert tuple(head) == report.PARTICIPANT_COLUMNS
    assert [p["participant"] for p in people] == [f"p{k}" for k in range(7)]
    p = people[0]
    assert [float(p[f"u{k}"]) for k in range(1, 5)] == LEVELS
    assert (p["calibration_mode"], p["phase"], p["finished"], p["consented"]) == (
        "skip", "done", "true", "true")
    assert (p["trials_finished"], p["trials_planned"], p["pilot"], p["excluded"]) == (
        "4", "4", "false", "false")
    assert float(p["duration_seconds"]) >= 0

    head, comparison = read_csv(paths.comparison)
    assert tuple(head) == report.COMPARISON_COLUMNS
    assert {r["outcome"] for r in comparison} == {"accuracy", "answers", "seconds", "rating"}


def test_comparison_against_scipy_and_a_hand_computation(study: Any) -> None:
    scipy_stats = pytest.importorskip("scipy.stats")
    store, truth, _ = study
    t = report.tables(store, truth=truth)
    assert t.conditions == ["NU", "UU"]
    acc = [r for r in t.comparison if r["outcome"] == "accuracy"]
    nu, uu = [r for r in acc if r["row"] == "condition"]
    means_nu = [np.mean([accuracy_of(k, "NU", r) for r in (0, 1)]) for k in range(7)]
    means_uu = [np.mean([accuracy_of(k, "UU", r) for r in (0, 1)]) for k in range(7)]
    assert (nu["condition_a"], nu["n"], nu["trials_a"]) == ("NU", 7, 14)
    assert nu["mean_a"] == pytest.approx(np.mean(means_nu))
    assert nu["sd_a"] == pytest.approx(np.std(means_nu, ddof=1))
    assert uu["mean_a"] == pytest.approx(np.mean(means_uu))
    pair = pair_row(t.comparison, "accuracy")
    d = np.array(means_nu) - np.array(means_uu)
    assert d == pytest.approx(DIFF)
    want = scipy_stats.wilcoxon(d)
    assert (pair["condition_a"], pair["condition_b"], pair["n"]) == ("NU", "UU", 7)
    assert pair["statistic"] == pytest.approx(float(want.statistic))
    assert pair["p_value"] == pytest.approx(float(want.pvalue))
    assert pair["statistic"] == pytest.approx(T_MINUS)  # two-sided: min(T+, T-)
    assert (pair["t_plus"], pair["t_minus"]) == pytest.approx((T_PLUS, T_MINUS))
    assert pair["rank_biserial"] == pytest.approx(RANK_BISERIAL)
    assert pair["mean_diff"] == pytest.approx(np.mean(DIFF))
    assert pair["sd_diff"] == pytest.approx(np.std(DIFF, ddof=1))
    assert pair["median_diff"] == pytest.approx(np.median(DIFF))
    assert pair["note"] == ""  # seven non-zero differences: p < 0.05 is reachable
    # ratings: UU one higher for everyone, answers two higher, seconds equal
    rating = pair_row(t.comparison, "rating")
    assert (rating["source"], rating["mean_diff"], rating["rank_biserial"]) == (
        "question", -1.0, -1.0)
    assert rating["p_value"] == pytest.approx(float(scipy_stats.wilcoxon([-1.0] * 7).pvalue))
    assert pair_row(t.comparison, "answers")["rank_biserial"] == -1.0
    seconds = pair_row(t.comparison, "seconds")
    assert (seconds["p_value"], seconds["rank_biserial"]) == (None, None)
    assert seconds["note"] == "every difference is zero: no test"


def test_rank_biserial_by_hand_with_ties_and_zeros() -> None:
    # zeros dropped; |d| = 1, 1, 2, 3 ranks 1.5, 1.5, 3, 4: T+ = 8.5, T- = 1.5
    assert report.rank_biserial([1.0, -1.0, 2.0, 0.0, 3.0]) == pytest.approx((0.7, 8.5, 1.5))
    assert report.rank_biserial([0.0, 0.0]) == (None, 0.0, 0.0)
    assert list(report.average_ranks([3.0, 1.0, 3.0, 2.0])) == [3.5, 1.0, 3.5, 2.0]


def test_paired_test_says_when_n_is_too_small() -> None:
    one = report.paired_test([1.0], [0.5])
    assert one["p_value"] is None and one["note"] == "too few participants for a test (n = 1)"
    pytest.importorskip("scipy")
    few = report.paired_test([1.0, 2.0, 3.0], [0.0, 0.0, 0.0])
    assert few["p_value"] == pytest.approx(0.25)
    assert "only 3 non-zero differences" in few["note"] and "p < 0.05" in few["note"]
    with pytest.raises(ValueError, match="one length"):
        report.paired_test([1.0, 2.0], [1.0])


def test_pilot_and_excluded_sessions_are_left_out_unless_asked(
        study: Any, model: Any, tmp_path: Path) -> None:
    store, truth, sids = study
    pilot = add_participant(store, "pilot1", cells_of(0), model, order=["NU", "UU"], reps=1,
                            pilot=True)
    store.set_excluded(sids[6], True)
    t = report.tables(store)
    ids = {p["session"] for p in t.participants}
    assert ids == set(sids[:6])
    assert {r["session"] for r in t.trials} == ids
    assert {r["session"] for r in t.ratings} == ids
    assert t.left_out == {"pilot": 1, "excluded": 1}
    assert pair_row(t.comparison, "answers")["n"] == 6
    both = report.tables(store, include_pilot=True, include_excluded=True)
    assert {p["session"] for p in both.participants} == {*sids, pilot}
    assert both.left_out == {}
    only = report.tables(store, include_pilot=True)
    assert {p["session"] for p in only.participants} == {*sids[:6], pilot}
    row = next(p for p in both.participants if p["session"] == pilot)
    assert (row["pilot"], row["excluded"]) == (True, False)


def test_unfinished_and_one_trial_sessions(tmp_path: Path, model: Any) -> None:
    store = SqliteStore(tmp_path / "data")
    half = add_participant(store, "half", cells_of(0), model, order=["NU", "UU"], reps=1,
                           stop_after=1)
    # a session of one trial (no plan): its result is trial 0, condition ""
    model_json, best = model
    old = store.create_session("old", tasks.builtin("thermal").spec(), {}, 1,
                               "calibration-choice", None)
    assert store.settle_levels(old, "calibration-choice", "skip", None, LEVELS, None)
    store.add_query(old, 0, 7, [5.0], [8.0], None, None)
    assert store.answer_query(old, 0, "b", 2)
    store.add_snapshot(old, 1, model_json)
    assert store.finish_session(old, {"answers": 1, "best": best, "consistency": {
        "checks": 0, "consistent": 0, "score": None,
        "attention": {"checks": 0, "passed": 0, "score": None}}})
    t = report.tables(store, truth={(old, 0): 0.9})
    people = {p["session"]: p for p in t.participants}
    assert (people[half]["phase"], people[half]["finished"]) == ("learning", False)
    assert (people[half]["trials_finished"], people[half]["trials_planned"]) == (1, 2)
    assert people[half]["duration_seconds"] is None
    assert (people[old]["finished"], people[old]["trials_planned"]) == (True, 1)
    rows = {r["session"]: r for r in t.trials}
    assert set(rows) == {half, old}
    assert (rows[half]["condition"], rows[half]["trial"]) == ("NU", 0)
    legacy = rows[old]
    assert (legacy["condition"], legacy["trial"], legacy["position"]) == ("", 0, 1)
    assert (legacy["answers"], legacy["accuracy"], legacy["consistency"]) == (1, 0.9, None)
    assert legacy["seconds"] is not None and legacy["seconds"] >= 0
    assert t.conditions == ["NU", "UU", ""]
    # the one-trial session's learned function is drawn from its snapshot
    paths = report.build_report(store, tmp_path / "out")
    assert {p.name for p in paths.figures} == {"question-rating.png", f"learned-{half}.png",
                                               f"learned-{old}.png"}


# ---------------------------------------------------------------------------- the page
def test_report_html_holds_every_table_and_figure(tmp_path: Path, model: Any) -> None:
    store = SqliteStore(tmp_path / "data")
    sids = [add_participant(store, f"p{k}", cells_of(k), model,
                            order=["NU", "UU"] if k % 2 == 0 else ["UU", "NU"], reps=1)
            for k in range(3)]
    truth = {(sid, t): 0.5 + 0.1 * k + 0.05 * t for k, sid in enumerate(sids) for t in (0, 1)}
    paths = report.build_report(store, tmp_path / "out", truth=truth)
    names = {p.name for p in paths.figures}
    assert names == {"accuracy.png", "question-rating.png",
                     *(f"learned-{s}.png" for s in sids)}
    assert all(p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
               for p in paths.figures)
    page = paths.html.read_text(encoding="utf-8")
    assert page.count("data:image/png;base64,") == len(paths.figures)
    assert "<img" in page and 'src="figures/' not in page  # self-contained
    for csv_path in (paths.trials, paths.ratings, paths.participants, paths.comparison):
        head, rows = read_csv(csv_path)
        assert "<thead><tr>" + "".join(f"<th>{c}</th>" for c in head) + "</tr></thead>" in page
        body = page.count("<tr><td>")
        assert body >= len(rows)
    for sid in sids:
        assert sid in page
    assert COMMENT not in page and "&lt;b&gt;fine&lt;/b&gt;" in page
    assert len(re.findall(r"<table>", page)) == 4


# ---------------------------------------------------------------------------- the command
def run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


def test_command_writes_the_report(study: Any, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    store, truth, _ = study
    truth_file = tmp_path / "truth.json"
    truth_file.write_text(json.dumps([{"session": s, "trial": t, "accuracy": a}
                                      for (s, t), a in truth.items()]))
    code, out, err = run(["report", "--data", str(store.data_dir), "--out",
                          str(tmp_path / "out"), "--truth", str(truth_file), "--no-learned"],
                         capsys)
    assert (code, err) == (0, "")
    assert "report.html" in out
    _, trials = read_csv(tmp_path / "out" / "trials.csv")
    assert all(r["accuracy"] for r in trials)
    assert (tmp_path / "out" / "figures" / "accuracy.png").is_file()
    assert report.read_truth(truth_file) == pytest.approx(truth)


def test_command_errors_are_clean(tmp_path: Path, study: Any,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    store = study[0]
    out = str(tmp_path / "out")
    data = str(store.data_dir)

    def error(argv: list[str], message: str) -> None:
        code, stdout, err = run(argv, capsys)
        assert code == 2 and stdout == ""
        assert err.startswith("uupl: error: ") and message in err, err
        assert "Traceback" not in err

    error(["report", "--data", str(tmp_path / "nowhere"), "--out", out], "no folder")
    (tmp_path / "empty").mkdir()
    error(["report", "--data", str(tmp_path / "empty"), "--out", out],
          "no session database in")
    assert not (tmp_path / "empty" / "uupl.sqlite3").exists()  # none made
    SqliteStore(tmp_path / "fresh")
    error(["report", "--data", str(tmp_path / "fresh"), "--out", out], "no sessions in")
    error(["report", "--data", data, "--out", out, "--truth", str(tmp_path / "none.json")],
          "cannot read the truth file")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    error(["report", "--data", data, "--out", out, "--truth", str(bad)], "is not JSON")
    bad.write_text('{"session": "p0-1"}')
    error(["report", "--data", data, "--out", out, "--truth", str(bad)], "must hold a list")
    bad.write_text('[{"session": "p0-1", "trial": 0, "accuracy": "high"}]')
    error(["report", "--data", data, "--out", out, "--truth", str(bad)], "entry 0")
    for sid in [s.id for s in store.sessions()]:
        store.set_excluded(sid, True)
    error(["report", "--data", data, "--out", out], "--include-excluded")
    with pytest.raises(SystemExit) as e:  # argparse: --data or --database, and --out
        cli.main(["report", "--out", out])
    assert e.value.code == 2
    with pytest.raises(SystemExit):
        cli.main(["report", "--data", data])


# ---------------------------------------------------------------------------- pandas
def test_frames_equal_the_csvs(study: Any, tmp_path: Path) -> None:
    pd = pytest.importorskip("pandas")
    store, truth, sids = study
    paths = report.build_report(store, tmp_path / "out", truth=truth, learned=False)
    frames = report.load(data=store.data_dir, truth=truth).frames()
    assert set(frames) == {"trials", "ratings", "participants", "comparison"}
    for name, path in (("trials", paths.trials), ("ratings", paths.ratings),
                       ("participants", paths.participants),
                       ("comparison", paths.comparison)):
        want = pd.read_csv(path, dtype=str, keep_default_na=False)
        got = frames[name]
        assert list(got.columns) == list(want.columns)
        assert len(got) == len(want)
        for col in got.columns:
            for g, w in zip(got[col], want[col], strict=True):
                assert _same(g, w), (name, col, g, w)


def _same(value: Any, text: str) -> bool:
    """Whether a DataFrame cell and a CSV cell say the same."""
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return text == ""
    if isinstance(value, (bool, np.bool_)):
        return text == ("true" if value else "false")
    if isinstance(value, (int, float, np.integer, np.floating)):
        return text != "" and float(text) == float(value)
    return text == str(value)


def test_frames_without_pandas_name_the_install(study: Any,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    t = report.tables(study[0])
    monkeypatch.setitem(sys.modules, "pandas", None)
    with pytest.raises(ImportError, match="pip install pandas"):
        t.frames()
    assert t.table("trials") is t.trials
    with pytest.raises(KeyError, match="no table"):
        t.table("nope")


def test_load_refuses_a_missing_study(tmp_path: Path) -> None:
    with pytest.raises(report.ReportError, match="no folder"):
        report.load(data=tmp_path / "missing")
    with pytest.raises(report.ReportError, match="--data"):
        report.load()
