"""The elicitation subcommands of ``uupl``: ``serve``, ``elicit``, ``sessions``, ``export``.

:func:`add_commands` registers them on the ``uupl`` parser; each sets ``run`` to its
handler, which ``uupl.cli.main`` calls.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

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
    p.add_argument("--data", default=None,
                   help=f"folder of the SQLite database and outputs ({DEFAULT_DATA}; with "
                   "--database, where output files are also written)")
    p.add_argument("--database", metavar="URL", default=None,
                   help="a PostgreSQL database (postgresql://user@host:port/db) instead of "
                   "SQLite, so several workers or machines share one study")


def _default_data(args: argparse.Namespace) -> None:
    """Without ``--data`` or ``--database`` the records are SQLite in :data:`DEFAULT_DATA`."""
    if args.data is None and args.database is None:
        args.data = DEFAULT_DATA


def _store(args: argparse.Namespace) -> Any:
    from uupl.elicit.store import open_store

    _default_data(args)
    return open_store(args.data, args.database)


def _session_options(p: argparse.ArgumentParser) -> None:
    _data(p)
    p.add_argument("--study", metavar="TOML",
                   help="a study file (task, session, texts, completion; see the README); "
                   "the task and session flags below are then ignored")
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
                   help="base seed of new sessions (0); each participant's own seed is "
                   "mixed from it and the participant id")
    s.add_argument("--same-seed", action="store_true",
                   help="every participant gets the base seed itself (the same calibration "
                   "pairs and first queries)")
    s.add_argument("--fixed-sides", action="store_true",
                   help="do not randomise which option is shown as A")


def add_commands(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Adds ``serve``, ``elicit``, ``sessions`` and ``export`` to the ``uupl`` parser."""
    serve = sub.add_parser(
        "serve", help="the web app that asks people for choices and confidence levels",
        description="Starts the elicitation web app (Starlette on uvicorn: calibration "
        "wizard, then queries chosen by information gain) and prints its URL and the admin "
        "page's link. Every answer is stored (SQLite in --data, or PostgreSQL with "
        "--database) before it is acknowledged; a restarted server resumes each session "
        "with the same pending query.")
    _session_options(serve)
    serve.add_argument("--host", default="127.0.0.1",
                       help="address to bind (127.0.0.1); sessions open only with their "
                       "participant's link, the admin page only with its token")
    serve.add_argument("--port", type=_int_in(0, 65535), default=8000,
                       help="port (8000; 0 picks one)")
    serve.add_argument("--workers", type=_int_in(1, 64), default=1,
                       help="server processes sharing the port (1); use --database for more "
                       "than one machine")
    serve.add_argument("--allowed-host", action="append", metavar="NAME",
                       help="a Host name to answer for (repeatable), e.g. behind a reverse "
                       "proxy; '*' answers any")
    serve.add_argument("--root-path", default="", metavar="PREFIX",
                       help="the URL prefix a reverse proxy serves the app under, e.g. /study")
    serve.add_argument("--show-map", action="store_true",
                       help="show participants the learned function (off: it can bias "
                       "answers)")
    serve.add_argument("--no-map", action="store_true",
                       help=argparse.SUPPRESS)  # the default now; accepted for old scripts
    serve.add_argument("--log", action="store_true", help="print an access log")
    serve.add_argument("--pilot", action="store_true",
                       help="mark every new session as a pilot (left out of exports and "
                       "reports unless asked for)")
    serve.add_argument("--new-version", action="store_true",
                       help="serve a study file whose content differs from the one the "
                       "database's sessions were started under (its `version` must differ)")
    serve.set_defaults(run=_serve)

    links = sub.add_parser(
        "links", help="make participant links for a study",
        description="Creates COUNT participants, each with a session behind its own secret "
        "token, and prints one CSV line per participant: id, session, link.")
    _session_options(links)
    links.add_argument("count", type=_int_in(1, 10_000), help="how many participants")
    links.add_argument("--prefix", default="p", help="participant ids: PREFIX001, ... (p)")
    links.add_argument("--base-url", default="http://127.0.0.1:8000/",
                       help="the study's public URL (http://127.0.0.1:8000/)")
    links.set_defaults(run=_links)

    tok = sub.add_parser("admin-token", help="print the admin token of a study's records")
    _data(tok)
    tok.set_defaults(run=_admin_token)

    rtok = sub.add_parser("robot-token", help="print the robot token of a study's records "
                          "(what a robot's controller sends to /api/robot)")
    _data(rtok)
    rtok.set_defaults(run=_robot_token)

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

    ls = sub.add_parser("sessions", help="list the elicitation sessions of a study")
    _data(ls)
    ls.add_argument("--participant", help="only this participant's sessions")
    ls.add_argument("--json", action="store_true", help="print JSON instead of a table")
    ls.add_argument("--links", metavar="BASE_URL", default=None,
                    help="also print each session's participant link under BASE_URL")
    ls.set_defaults(run=_sessions)

    ex = sub.add_parser("export", help="write a session's or a whole study's records",
                        description="Writes SESSION-answers.csv, SESSION-calibration.csv "
                        "and SESSION.json (every stored record, the newest model) to --out; "
                        "with --all, study.csv (every pair and answer of every session, one "
                        "row each) and those files of every session.")
    ex.add_argument("session", metavar="SESSION", nargs="?", default=None,
                    help="session id (see `uupl sessions`)")
    ex.add_argument("--all", action="store_true", help="every session, and study.csv")
    _data(ex)
    ex.add_argument("--out", default=".", help="output folder (.)")
    ex.add_argument("--format", choices=["csv", "json", "both"], default="both",
                    help="what to write (both)")
    ex.set_defaults(run=_export)


def _manager(args: argparse.Namespace) -> SessionManager:
    from uupl.elicit.session import SessionManager
    from uupl.elicit.study import study_from_args

    study = study_from_args(args)
    return SessionManager.for_study(_store(args), study)


def _fail(e: Exception) -> int:
    print(f"uupl: error: {e}", file=sys.stderr)
    return 2


def _serve(args: argparse.Namespace) -> int:
    try:
        from uupl.elicit.server import serve
    except ImportError as e:
        return _fail(ElicitError(f"uupl serve needs Starlette and uvicorn ({e}); pip install "
                                 "'uupl[web]'"))
    _default_data(args)
    try:
        return serve(args)
    except (ElicitError, ValueError, OSError) as e:
        return _fail(e)


def _links(args: argparse.Namespace) -> int:
    try:
        made = _manager(args).make_links(args.count, args.prefix)
    except (ElicitError, ValueError) as e:
        return _fail(e)
    from uupl.elicit.outputs import SafeWriter

    base = args.base_url.rstrip("/") + "/"
    buf = io.StringIO()
    w = SafeWriter(buf)  # a participant id may begin with '-': text, not a formula
    w.writerow(["participant", "session", "link"])
    for m in made:
        w.writerow([m["participant"], m["session"], f"{base}?s={m['token']}"])
    print(buf.getvalue(), end="")
    return 0


def _admin_token(args: argparse.Namespace) -> int:
    try:
        print(_existing(args).admin_token())
    except ElicitError as e:
        return _fail(e)
    return 0


def _robot_token(args: argparse.Namespace) -> int:
    try:
        print(_existing(args).robot_token())
    except ElicitError as e:
        return _fail(e)
    return 0


def _existing(args: argparse.Namespace) -> Any:
    """The store of a command that reads records: an error, not a new empty database,
    when the data folder has none."""
    _default_data(args)
    if args.database is None and not (Path(args.data) / "uupl.sqlite3").is_file():
        raise ElicitError(f"no session database in {args.data!r}")
    return _store(args)


def _elicit(args: argparse.Namespace) -> int:
    from uupl.elicit.terminal import run_terminal

    try:
        return run_terminal(_manager(args), participant=args.participant,
                            session_id=args.session, new=args.new)
    except (ElicitError, ValueError) as e:
        return _fail(e)
    except KeyboardInterrupt:
        print("\nstopped; every answer is saved", file=sys.stderr)
        return 130


def _sessions(args: argparse.Namespace) -> int:
    try:
        rows = _existing(args).sessions(args.participant)
    except ElicitError as e:
        return _fail(e)
    rows = [r.as_dict() for r in rows]
    for r in rows:
        token = r.pop("token")
        if args.links:
            r["link"] = f"{args.links.rstrip('/')}/?s={token}"
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    cols = ("id", "participant_id", "task", "phase", "calibration_mode",
            "calibration_answers", "answers", "created_at", "finished_at") + (
        ("link",) if args.links else ())
    heads = ("session", "participant", "task", "phase", "calibration", "cal. answers",
             "answers", "started", "finished") + (("link",) if args.links else ())
    table = [heads] + [tuple("" if r[c] is None else str(r[c]) for c in cols) for r in rows]
    widths = [max(len(r[k]) for r in table) for k in range(len(cols))]
    for r in table:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip())
    return 0


def _export(args: argparse.Namespace) -> int:
    from uupl.elicit import outputs

    if (args.session is None) == (not args.all):
        return _fail(ElicitError("name one SESSION, or give --all"))
    try:
        store = _existing(args)
        ids = [r.id for r in store.sessions()] if args.all else [args.session]
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        written = []
        if args.all and args.format in ("csv", "both"):
            (out / "study.csv").write_text(outputs.study_csv(store), encoding="utf-8")
            written.append("study.csv")
        for sid in ids:
            written += _export_one(store, sid, out, args.format)
    except ElicitError as e:
        return _fail(e)
    shown = ", ".join(str(out / w) for w in written[:6])
    more = f" and {len(written) - 6} more" if len(written) > 6 else ""
    print(f"wrote {shown}{more}")
    return 0


def _export_one(store: Any, session_id: str, out: Path, fmt: str) -> list[str]:
    """One session's files in the server's layout, ``OUT/sessions/<id>/``: the answers
    and calibration CSVs and ``record.json`` (everything stored, models included), and a
    finished session's stored output files (``model.json``, ``learned.png``,
    ``result.json``)."""
    from uupl.elicit import outputs
    from uupl.elicit.tasks import from_spec

    rec = outputs.session_record(store, session_id)
    sid = rec["id"]
    folder = out / "sessions" / sid
    folder.mkdir(parents=True, exist_ok=True)
    files: dict[str, bytes] = {}
    if fmt in ("csv", "both"):
        task = from_spec(rec["task"])
        files["answers.csv"] = outputs.answers_csv(store, sid, task).encode()
        files["calibration.csv"] = outputs.calibration_csv(store, sid).encode()
    if fmt in ("json", "both"):
        files["record.json"] = (json.dumps(rec, indent=1) + "\n").encode()
        for name in ("model.json", "result.json"):
            if (content := store.file(sid, name)) is not None:
                files[name] = content
    if fmt == "both" and (png := store.file(sid, "learned.png")) is not None:
        files["learned.png"] = png
    for name, content in files.items():
        (folder / name).write_bytes(content)
    return [f"sessions/{sid}/{name}" for name in files]


__all__ = ["DEFAULT_DATA", "add_commands"]
