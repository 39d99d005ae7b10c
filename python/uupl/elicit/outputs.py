"""What a session leaves behind, and exports of its records.

At the end of a session ``<data>/sessions/<id>/`` holds :data:`FILES`: the model's
versioned JSON (``PreferenceModel.to_json``), a CSV of every answer, a CSV of the
calibration answers, a PNG of the learned function (mean with the unified standard
deviation) and ``result.json`` with the best item or point. :func:`session_record` and
:func:`answers_csv` serve ``uupl export`` for sessions at any phase.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import uupl
from uupl.plotting import heat_maps, pyplot

if TYPE_CHECKING:
    from uupl.elicit.store import Store
    from uupl.elicit.tasks import ElicitTask

#: Files written at the end of a session.
FILES = ("model.json", "answers.csv", "calibration.csv", "learned.png", "result.json")
_LEVELS = {1: "very confident", 2: "confident", 3: "uncertain", 4: "very uncertain"}


def answers_csv(store: Store, session_id: str, task: ElicitTask) -> str:
    """Every answered query of a session as CSV text (raw feature values)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = list(task.feature_names)
    w.writerow(["session", "query", "shown_at", "answered_at", "choice", "level", "level_name",
                *[f"a_{n}" for n in names], *[f"b_{n}" for n in names], "item_a", "item_b",
                "name_a", "name_b", "variance_drop"])
    for q in store.queries(session_id):
        if q["choice"] is None:
            continue
        ia, ib = q["item_a"], q["item_b"]
        xa = task.raw_option(json.loads(q["za_json"]), ia)
        xb = task.raw_option(json.loads(q["zb_json"]), ib)
        w.writerow([session_id, q["idx"], q["shown_at"], q["answered_at"], q["choice"],
                    q["level"], _LEVELS[int(q["level"])], *[repr(v) for v in xa],
                    *[repr(v) for v in xb], "" if ia is None else ia, "" if ib is None else ib,
                    "" if ia is None else task.items[ia].name,
                    "" if ib is None else task.items[ib].name,
                    "" if q["variance_drop"] is None else repr(q["variance_drop"])])
    return buf.getvalue()


def calibration_csv(store: Store, session_id: str) -> str:
    """Every calibration pair shown in a session and its level, as CSV text."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["session", "pair", "shown_at", "answered_at", "temperature_a", "temperature_b",
                "score_a", "score_b", "gap", "level", "level_name"])
    for p in store.calibration_pairs(session_id):
        lv = p["level"]
        w.writerow([session_id, p["idx"], p["shown_at"], p["answered_at"] or "", repr(p["xa"]),
                    repr(p["xb"]), p["score_a"], p["score_b"], repr(p["gap"]),
                    "" if lv is None else lv, "" if lv is None else _LEVELS[int(lv)]])
    return buf.getvalue()


def session_record(store: Store, session_id: str) -> dict[str, Any]:
    """Everything stored about a session, as JSON-ready data (models as their JSON)."""
    row = store.session(session_id)
    rec: dict[str, Any] = {
        k: row[k] for k in ("id", "participant_id", "created_at", "seed", "phase",
                            "calibration_mode", "calibration_source", "finished_at")}
    for k in ("task_json", "config_json", "levels_json", "calibration_report_json",
              "result_json"):
        rec[k.removesuffix("_json")] = None if row[k] is None else json.loads(row[k])
    rec["calibration_pairs"] = [dict(p) for p in store.calibration_pairs(session_id)]
    queries = []
    for q in store.queries(session_id):
        d = dict(q)
        d["za"] = json.loads(d.pop("za_json"))
        d["zb"] = json.loads(d.pop("zb_json"))
        queries.append(d)
    rec["queries"] = queries
    snap = store.latest_snapshot(session_id, len(queries))
    rec["snapshots"] = store.snapshot_count(session_id)
    rec["model"] = None if snap is None else json.loads(snap[1])
    return rec


def plot_learned(path: str | Path, task: ElicitTask, model: uupl.PreferenceModel,
                 title: str = "") -> Path:
    """A PNG of the learned function with its unified standard deviation: a curve with a
    two-std band (1-D), mean and std maps (2-D), one slice per feature through the best
    point (more features) or the items ranked by mean (items)."""
    plt = pyplot()

    pts = task.to_raw(model.points) if len(model) else np.zeros((0, task.dim))
    if task.kind == "items":
        mean, var = model.predict(task.item_matrix())
        order = np.argsort(-mean, kind="stable")[:20]
        fig, ax = plt.subplots(figsize=(7.5, 0.3 * len(order) + 1.4), constrained_layout=True)
        ax.barh(np.arange(len(order))[::-1], mean[order], xerr=np.sqrt(np.maximum(var[order], 0)),
                color="#4c72b0", ecolor="#555", capsize=2)
        ax.set_yticks(np.arange(len(order))[::-1], [task.items[k].name for k in order])
        ax.set_xlabel("learned reward (mean +- unified std)")
    elif task.dim == 1:
        g = task.grid(fine=True)
        assert g is not None
        Z, _ = g
        mean, var = model.predict(Z)
        x, sd = task.to_raw(Z)[:, 0], np.sqrt(np.maximum(var, 0))
        fig, ax = plt.subplots(figsize=(7.5, 3.6), constrained_layout=True)
        ax.fill_between(x, mean - 2 * sd, mean + 2 * sd, color="#4c72b0", alpha=0.2,
                        label="+- 2 unified std")
        ax.plot(x, mean, color="#4c72b0", label="learned mean")
        ax.plot(pts[:, 0], np.full(len(pts), ax.get_ylim()[0]), "|", color="k", ms=10,
                label="answered points")
        unit = f" ({task.units[0]})" if task.units[0] else ""
        ax.set_xlabel(task.feature_names[0] + unit)
        ax.set_ylabel("learned reward")
        ax.legend(loc="best", fontsize=8)
    elif task.dim == 2:
        g = task.grid(fine=True)
        assert g is not None
        Z, shape = g
        mean, var = model.predict(Z)
        extent = (task.lo[0], task.hi[0], task.lo[1], task.hi[1])
        fig, axes = plt.subplots(1, 2, figsize=(10, 4.2), constrained_layout=True)
        panels = (("learned mean", mean.reshape(shape), "viridis"),
                  ("unified std", np.sqrt(np.maximum(var, 0)).reshape(shape), "magma"))
        heat_maps(fig, axes, panels, extent, pts,
                  labels=(task.feature_names[0], task.feature_names[1]), aspect="auto")
    else:
        best = task.to_model([list(task.best(model)["features"].values())])[0]
        cols = min(task.dim, 3)
        rows = -(-task.dim // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False,
                                 constrained_layout=True)
        b = task.model_bounds
        for k, ax in enumerate(axes.ravel()):
            if k >= task.dim:
                ax.axis("off")
                continue
            Z = np.tile(best, (201, 1))
            Z[:, k] = np.linspace(b[k, 0], b[k, 1], 201)
            mean, var = model.predict(Z)
            x, sd = task.to_raw(Z)[:, k], np.sqrt(np.maximum(var, 0))
            ax.fill_between(x, mean - 2 * sd, mean + 2 * sd, color="#4c72b0", alpha=0.2)
            ax.plot(x, mean, color="#4c72b0")
            ax.set_xlabel(task.feature_names[k])
        fig.suptitle("slices through the best point (mean +- 2 unified std)")
    if title:
        fig.suptitle(title)
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def write_outputs(store: Store, session_id: str, task: ElicitTask,
                  model: uupl.PreferenceModel, result: dict[str, Any]) -> Path:
    """Writes :data:`FILES` to the session's folder and returns the folder."""
    folder = store.session_dir(session_id)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "model.json").write_text(model.to_json(), encoding="utf-8")
    (folder / "answers.csv").write_text(answers_csv(store, session_id, task), encoding="utf-8")
    (folder / "calibration.csv").write_text(calibration_csv(store, session_id),
                                            encoding="utf-8")
    plot_learned(folder / "learned.png", task, model,
                 title=f"session {session_id}: {len(model.comparisons)} answers")
    (folder / "result.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return folder


__all__ = ["FILES", "answers_csv", "calibration_csv", "plot_learned", "session_record",
           "write_outputs"]
