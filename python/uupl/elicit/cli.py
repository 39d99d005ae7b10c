"""The elicitation subcommands of ``uupl``: ``serve``, ``elicit``, ``sessions``, ``export``.

:func:`add_commands` registers them on the ``uupl`` parser; each sets ``run`` to its
handler, which ``uupl.cli.main`` calls.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from uupl.elicit.errors import ElicitError

if TYPE_CHECKING:
    from uupl.elicit.session import SessionManager

DEFAULT_DATA = "uupl-data"


def _int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in ``lo..=hi`` (so no count overflows later)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{value} is outside {lo}..{hi}")
        return value

    return parse


#: Counts of answers, pairs and batches.
_COUNT = _int_in(0, 100_000)
#: Seeds (the native module takes unsigned 64-bit seeds).
_SEED = _int_in(0, 2**63 - 1)


def _data(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", default=DEFAULT_DATA,
                   help=f"folder of the session database and outputs ({DEFAULT_DATA})")


def _session_options(p: argparse.ArgumentParser) -> None:
    _data(p)
    t = p.add_argument_group("task (one of)")
    g = t.add_mutually_exclusive_group()
    g.add_argument("--task", choices=["thermal", "tabletop"], default=None,
                   help="built-in task: thermal (1-D temperature) or tabletop (2-D table); "
                   "the default is thermal")
    g.add_argument("--bounds", metavar="LO:HI,...",
                   help="your own box of features, e.g. 0:1,10:50")
    g.add_argument("--items", metavar="CSV",
                   help="a CSV of candidate items: feature columns, optional name and image")
    t.add_argument("--names", help="comma-separated feature names for --bounds")
    t.add_argument("--features", help="comma-separated feature columns of --items "
                   "(default: every column but name and image)")
    t.add_argument("--gamma", type=float, default=None,
                   help="fix the RBF gamma for --bounds/--items instead of fitting the "
                        "kernel; features are then mapped to [0, 10] (default: fitted)")
    t.add_argument("--table-image", metavar="IMAGE",
                   help="a picture drawn under the points of a 2-D task (e.g. a table photo)")
    s = p.add_argument_group("session")
    s.add_argument("--queries", type=_COUNT, default=20,
                   help="answers per session with a fixed count (20)")
    s.add_argument("--adaptive", action="store_true",
                   help="stop by the paper's variance-drop rule instead of a fixed count")
    s.add_argument("--initial", type=_COUNT, default=20, help="adaptive: first check after (20)")
    s.add_argument("--batch", type=_COUNT, default=5, help="adaptive: answers per batch (5)")
    s.add_argument("--threshold", type=float, default=None,
                   help="adaptive: variance-drop threshold (uupl.AdaptiveStop's default)")
    s.add_argument("--max-queries", type=_COUNT, default=100, help="adaptive: at most (100)")
    s.add_argument("--calibration", choices=["ask", "run", "reuse", "skip"], default="ask",
                   help="ask the person (default), always calibrate, reuse the participant's "
                   "earlier calibration, or skip (uncalibrated levels)")
    s.add_argument("--calibration-pairs", type=_COUNT, default=50,
                   help="pairs in the calibration wizard (50)")
    s.add_argument("--design", choices=["rising", "decreasing"], default="rising",
                   help="level design branch (rising: the authors' code; decreasing: the paper)")
    s.add_argument("--no-gmm", action="store_true", help="switch the GMM scaling off")
    s.add_argument("--allow-ties", action="store_true",
                   help='offer a "no preference" answer (the model then uses the '
                   "ordered-probit likelihood)")
    s.add_argument("--seed", type=_SEED, default=0,
                   help="seed of the calibration pairs and queries of new sessions (0)")


def add_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Adds ``serve``, ``elicit``, ``sessions`` and ``export`` to the ``uupl`` parser."""
    serve = sub.add_parser(
        "serve", help="a local web app that asks a person for choices and confidence levels",
        description="Starts the elicitation web app (calibration wizard, then queries chosen "
        "by information gain) and prints its URL. Every answer is stored in an SQLite "
        "database in --data before it is acknowledged; a restarted server resumes each "
        "session with the same pending query.")
    _session_options(serve)
    serve.add_argument("--host", default="127.0.0.1",
                       help="address to bind (127.0.0.1); the API has no authentication, so "
                       "any other than loopback lets everyone who reaches it in")
    serve.add_argument("--port", type=_int_in(0, 65535), default=8000,
                       help="port (8000; 0 picks one)")
    serve.add_argument("--no-map", action="store_true",
                       help="do not show the learned function to participants")
    serve.add_argument("--log", action="store_true", help="print an access log on stderr")
    serve.set_defaults(run=_serve)

    el = sub.add_parser(
        "elicit", help="the same elicitation session in the terminal",
        description="Runs an elicitation session in the terminal: calibration wizard, "
        "queries, outputs. Answers are stored at once; the same command resumes.")
    _session_options(el)
    el.add_argument("--participant", help="participant id (asked for if missing)")
    el.add_argument("--session", help="resume this session id")
    el.add_argument("--new", action="store_true",
                    help="start a new session even if the participant has an unfinished one")
    el.set_defaults(run=_elicit)

    ls = sub.add_parser("sessions", help="list the elicitation sessions of a data folder")
    _data(ls)
    ls.add_argument("--participant", help="only this participant's sessions")
    ls.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ls.set_defaults(run=_sessions)

    ex = sub.add_parser("export", help="write a session's records as CSV and JSON",
                        description="Writes SESSION-answers.csv, SESSION-calibration.csv "
                        "and SESSION.json (every stored record, the newest model) to --out.")
    ex.add_argument("session", metavar="SESSION", help="session id (see `uupl sessions`)")
    _data(ex)
    ex.add_argument("--out", default=".", help="output folder (.)")
    ex.add_argument("--format", choices=["csv", "json", "both"], default="both",
                    help="what to write (both)")
    ex.set_defaults(run=_export)


def _manager(args: argparse.Namespace) -> SessionManager:
    from uupl.elicit import tasks
    from uupl.elicit.session import SessionConfig, SessionManager
    from uupl.elicit.store import Store

    if args.items:
        feats = None if args.features is None else [f.strip() for f in args.features.split(",")]
        task = tasks.load_items(args.items, features=feats, gamma=args.gamma)
    elif args.bounds:
        task = tasks.from_bounds(args.bounds, names=args.names, gamma=args.gamma)
    else:
        task = tasks.builtin(args.task or "thermal")
    if args.table_image:
        task = task.with_background(args.table_image)
    config = SessionConfig(queries=args.queries, adaptive=args.adaptive, initial=args.initial,
                           batch=args.batch, threshold=args.threshold,
                           max_queries=args.max_queries, calibration=args.calibration,
                           calibration_pairs=args.calibration_pairs, design=args.design,
                           gmm=not args.no_gmm, allow_ties=args.allow_ties)
    return SessionManager(Store(args.data), task, config, seed=args.seed)


def _fail(e: Exception) -> int:
    print(f"uupl: error: {e}", file=sys.stderr)
    return 2


def _serve(args: argparse.Namespace) -> int:
    from uupl.elicit.server import make_server, serve_forever

    try:
        manager = _manager(args)
        server = make_server(manager, host=args.host, port=args.port,
                             show_map=not args.no_map, quiet=not args.log)
    except (ElicitError, ValueError, OSError) as e:
        return _fail(e)
    return serve_forever(server)


def _elicit(args: argparse.Namespace) -> int:
    from uupl.elicit.terminal import run_terminal

    try:
        return run_terminal(_manager(args), participant=args.participant,
                            session_id=args.session, new=args.new)
    except (ElicitError, ValueError) as e:
        return _fail(e)


def _sessions(args: argparse.Namespace) -> int:
    from uupl.elicit.store import Store

    if not (Path(args.data) / "uupl.sqlite3").is_file():
        return _fail(ElicitError(f"no session database in {args.data!r}"))
    rows = Store(args.data).sessions(args.participant)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    cols = ("id", "participant_id", "task", "phase", "calibration_mode",
            "calibration_answers", "answers", "created_at", "finished_at")
    heads = ("session", "participant", "task", "phase", "calibration", "cal. answers",
             "answers", "started", "finished")
    table = [heads] + [tuple("" if r[c] is None else str(r[c]) for c in cols) for r in rows]
    widths = [max(len(r[k]) for r in table) for k in range(len(cols))]
    for r in table:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip())
    return 0


def _export(args: argparse.Namespace) -> int:
    from uupl.elicit import outputs
    from uupl.elicit.store import Store
    from uupl.elicit.tasks import from_spec

    if not (Path(args.data) / "uupl.sqlite3").is_file():
        return _fail(ElicitError(f"no session database in {args.data!r}"))
    store = Store(args.data)
    try:
        rec = outputs.session_record(store, args.session)
    except ElicitError as e:
        return _fail(e)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sid = rec["id"]
    written = []
    if args.format in ("csv", "both"):
        task = from_spec(rec["task"])
        (out / f"{sid}-answers.csv").write_text(outputs.answers_csv(store, sid, task),
                                                encoding="utf-8")
        (out / f"{sid}-calibration.csv").write_text(outputs.calibration_csv(store, sid),
                                                    encoding="utf-8")
        written += [f"{sid}-answers.csv", f"{sid}-calibration.csv"]
    if args.format in ("json", "both"):
        (out / f"{sid}.json").write_text(json.dumps(rec, indent=1) + "\n", encoding="utf-8")
        written.append(f"{sid}.json")
    print(f"wrote {', '.join(str(out / w) for w in written)}")
    return 0


__all__ = ["DEFAULT_DATA", "add_commands"]
