"""``uupl elicit``: the same session in a terminal (e.g. on a lab machine over ssh).

It reads lines and prints plain text (no curses), so it works through ssh, ``script``,
tmux or a test's pseudo-terminal. ``q`` (or end of input) leaves; every answer is
already stored, and the same command resumes where the session stopped.

Each option is printed as the web page shows it, from the same definitions: the study's
display rules (units, digits, value labels, hidden features; :mod:`uupl.elicit.display`)
over the task's own text, so a typed feature reads as its choice's label ("voice
cheerful", "gaze on") and a whole number, an item keeps its name and its image's path,
and an option's stimulus file is named beside it. A 2-D box of untyped features also gets
a small picture of where the two points lie (not when a feature is hidden).
"""

from __future__ import annotations

import re
import sys
from typing import Any, TextIO

import numpy as np

from uupl.elicit import outputs
from uupl.elicit.errors import ElicitError
from uupl.elicit.session import LEVEL_NAMES, ElicitationSession, SessionManager

_RAMP = " .:-=+*#%@"
_LEVELS_LINE = "  ".join(f"{k} {v}" for k, v in LEVEL_NAMES.items())


class _QuitError(Exception):
    """The person typed ``q`` or closed the input."""


class _CannotShowError(Exception):
    """What the person must see next cannot be shown (an option's stimulus file is
    missing or cannot be resolved): asking again would fail the same way."""


class Terminal:
    """Drives one :class:`ElicitationSession` from a text stream."""

    def __init__(self, session: ElicitationSession, inp: TextIO, out: TextIO) -> None:
        self.s = session
        self.inp = inp
        self.out = out

    def say(self, text: str = "") -> None:
        """Prints a line."""
        self.out.write(text + "\n")
        self.out.flush()

    def ask(self, prompt: str, keep_case: bool = False) -> str:
        """Prompts and reads one line (stripped, lower-cased unless ``keep_case``); ``q``
        or EOF quits."""
        self.out.write(prompt)
        self.out.flush()
        line = self.inp.readline()
        if not line:
            raise _QuitError
        text = line.strip()
        if text.lower() in ("q", "quit", "exit"):
            raise _QuitError
        return text if keep_case else text.lower()

    def run(self) -> int:
        """Runs the session to its end (or until the person quits); returns 0, or 1 when
        what comes next cannot be prepared (every answer is saved; the same command tries
        again)."""
        st = self.s.state()
        self.say(f"session {st['session']} (participant {st['participant']}, task "
                 f"{st['task']['name']}). Every answer is saved at once; type q to leave, "
                 "and run the same command to continue.")
        try:
            while True:
                st = self.s.state()
                if st["warning"]:
                    self.say(f"! {st['warning']}")
                    if st["pending"] is None and st["phase"] in ("calibration", "learning"):
                        self.say("run the same command to try again.")
                        return 1
                try:
                    if st["phase"] == "calibration-choice":
                        self._choice(st)
                    elif st["phase"] == "calibration":
                        self._calibration(st)
                    elif st["phase"] == "learning":
                        self._query(st)
                    elif st["phase"] == "questions":
                        self._questions(st)
                    else:
                        return self._done(st)
                except ElicitError as e:
                    self.say(f"! {e}")
        except _CannotShowError as e:
            self.say(f"! {e}\nevery answer is saved; tell the experimenter, and run the same "
                     "command to try again.")
            return 1
        except _QuitError:
            st = self.s.state()
            self.say(f"\nleft session {st['session']} after {st['answers']} answers; run the "
                     "same command to continue.")
            return 0

    # ------------------------------------------------------------------ phases
    def _choice(self, st: dict[str, Any]) -> None:
        self.say("\nCalibration: you will see two options with a score each. Treat the scores "
                 "as how much you like each option, and say how sure you would be.")
        src = st["calibration"]["reuse_available"]
        opts = f"[c] calibrate now ({st['calibration']['total']} pairs)"
        if src:
            opts += f"  [r] reuse your calibration from session {src}"
        opts += "  [s] skip calibration"
        a = self.ask(opts + "\n> ")
        modes = {"c": "run", "s": "skip"} | ({"r": "reuse"} if src else {})
        if a not in modes:
            self.say(f"! type one of {', '.join(modes)}")
            return
        self.s.choose_calibration(modes[a])

    def _calibration(self, st: dict[str, Any]) -> None:
        p = st["pending"]
        cal = st["calibration"]
        self.say(f"\nCalibration pair {cal['answered'] + 1} of {cal['total']}")
        for lab, v in (("A", p["score_a"]), ("B", p["score_b"])):
            self.say(f"  Option {lab}: score {v:5.1f}  {'#' * round(v / 4)}")
        self.say("Treat the scores as how much you like each option (you prefer the higher "
                 "one). How sure would you be?")
        can_finish = cal["answered"] >= cal.get("min", 1)
        extra = "  f finish calibration" if can_finish else ""
        a = self.ask(f"{_LEVELS_LINE}  ({extra.strip() + ', ' if extra else ''}q quit)\n> ")
        if a == "f" and can_finish:
            self.s.finish_calibration()
        elif a in ("1", "2", "3", "4"):
            self.s.answer_calibration(p["index"], int(a))
        else:
            self.say("! type a level 1-4")

    def _query(self, st: dict[str, Any]) -> None:
        p = st["pending"]
        stop = st["stop"]
        of = (f"of {stop['queries']}" if stop["rule"] == "fixed"
              else f"adaptive: {stop['initial']} or more, at most {stop['max_queries']}")
        self.say(f"\nQuery {p['index'] + 1} · {st['answers']} answers so far ({of})")
        for lab in ("a", "b"):
            o = p[lab]
            line = f"  {lab.upper()}: {o['label']}"
            if o.get("image"):
                img = self.s.task.items[o["item"]].image
                line += f"   [image: {img}]"
            stim = o.get("stimulus")
            if stim is not None and stim["kind"] != "html":  # the file to show or play
                try:
                    path, _ = self.s.stimulus_file(p["index"], lab)
                except ElicitError as e:  # the same on every try: stop, not loop
                    raise _CannotShowError(f"option {lab.upper()} of query "
                                           f"{p['index'] + 1} cannot be shown: {e}") from e
                line += f"   [{stim['kind']}: {path}]"
            self.say(line)
        xa, xb = p["a"]["x"], p["b"]["x"]
        if (st["task"]["dim"] == 2 and st["task"]["kind"] not in ("items", "space")
                and None not in xa + xb):  # a box's two points (no hidden feature)
            self.say(self._table(xa, xb))
        seen = p.get("watched")  # a stimulus that must be watched (must_watch)
        if seen is not None and not (seen["a"] and seen["b"]):
            # the terminal cannot see a file played: the person says they watched both,
            # and that is recorded as the page's "watched" events are
            self.ask("Watch (or listen to) both options to the end, then press Enter "
                     "(q quit)\n> ")
            for side in ("a", "b"):
                self.s.report_watched(p["index"], side)
            return
        ties = bool(st.get("allow_ties"))
        sides = "a, b or t (no preference)" if ties else "a or b"
        if not st.get("confidence", True):  # a trial that asks for a choice alone
            a = self.ask(f"Which do you prefer? Type {sides} (m map, q quit)\n> ")
            if a == "m":
                self.say(self._map())
            elif a in ("a", "b") or (ties and a == "t"):
                self.s.answer(p["index"], "tie" if a == "t" else a, None)
            else:
                self.say(f"! type {sides}")
            return
        a = self.ask(f"Which do you prefer, and how sure are you? Type {sides} and a level "
                     "1-4, e.g. a2 (" + _LEVELS_LINE + "; m map, q quit)\n> ")
        if a == "m":
            self.say(self._map())
            return
        m = re.fullmatch(r"([abt])\s*([1-4])?" if ties else r"([ab])\s*([1-4])?", a)
        if m is None:
            self.say(f"! type {sides}, then a level 1-4 (e.g. b3)")
            return
        level = m.group(2)
        if level is None:
            level = self.ask(f"How sure? {_LEVELS_LINE}\n> ")
            if level not in ("1", "2", "3", "4"):
                self.say("! the level is a number 1-4; the query is asked again")
                return
        choice = "tie" if m.group(1) == "t" else m.group(1)
        self.s.answer(p["index"], choice, int(level))

    def _questions(self, st: dict[str, Any]) -> None:
        """A questions page: each question in turn, then the whole page is sent (an
        invalid answer is said and the page asked again)."""
        p = st["pending"]
        self.say("\nA few questions")
        answers: dict[str, Any] = {}
        for q in p["questions"]:
            hint = {"number": "a number", "text": "text"}.get(q["kind"], "")
            if q["kind"] == "scale":
                hint = f"a whole number {q['min']:g}-{q['max']:g}" + (
                    f" ({q['labels'][0]} .. {q['labels'][1]})" if q.get("labels") else "")
            if q["kind"] in ("choice", "likert"):
                self.say("  " + "  ".join(f"[{k + 1}] {o}" for k, o in enumerate(q["options"])))
                hint = f"1-{len(q['options'])}"
            a = self.ask(f"{q['text']}{'' if q['required'] else ' (optional)'} [{hint}]\n> ",
                         keep_case=q["kind"] == "text")
            if a == "":
                answers[q["id"]] = None
            elif q["kind"] in ("scale", "number"):
                try:
                    answers[q["id"]] = float(a) if "." in a else int(a)
                except ValueError:
                    answers[q["id"]] = a  # refused below, with the reason
            elif q["kind"] in ("choice", "likert"):
                k = int(a) - 1 if a.isdigit() else -1
                answers[q["id"]] = q["options"][k] if 0 <= k < len(q["options"]) else a
            else:
                answers[q["id"]] = a
        self.s.answer_questions(p["step"], answers)

    def _done(self, st: dict[str, Any]) -> int:
        if "best" not in (st["result"] or {}):  # a study of several trials
            self.say(f"\nDone: {len(st['result'].get('trials', []))} parts finished. "
                     "Thank you.")
            return 0
        best = st["result"]["best"]
        try:
            self.s.write_outputs()
        except Exception as e:  # noqa: BLE001 - the records stand; say so
            self.say(f"! every answer is saved, but the output files could not be written "
                     f"({type(e).__name__}: {e}); run the same command to try again.")
            return 1
        self.say(f"\nDone: {st['answers']} answers. Best "
                 f"{'item' if st['task']['kind'] == 'items' else 'point'}: "
                 f"{self._best_label(best)} "
                 f"(learned reward {best['mean']:.3g} +- {best['std']:.3g}).")
        stored = set(self.s.store.file_names(self.s.id))
        names = ", ".join(f for f in outputs.FILES if f in stored)
        if self.s.store.data_dir is not None:
            self.say(f"Written to {self.s.store.session_dir(self.s.id)}: {names}")
        else:
            self.say(f"Stored in {self.s.store.describe()}: {names} (uupl export)")
        return 0

    def _best_label(self, best: dict[str, Any]) -> str:
        """The best option as the queries showed options: the study's display rules
        (units, labels, hidden features) over the task's text."""
        task = self.s.task
        if "point" in best:  # a typed task's coordinates
            z = best["point"]
        else:  # a box's or an item's raw features
            z = task.to_model([list(best["features"].values())])[0].tolist()
        return str(self.s.option(z, best.get("item"))["label"])

    # ------------------------------------------------------------------ pictures
    def _table(self, a: list[float], b: list[float], w: int = 41, h: int = 15) -> str:
        lo, hi = self.s.task.lo, self.s.task.hi
        grid = [["." for _ in range(w)] for _ in range(h)]
        for lab, pt in (("A", a), ("B", b)):
            i = round((pt[0] - lo[0]) / (hi[0] - lo[0]) * (w - 1))
            j = round((pt[1] - lo[1]) / (hi[1] - lo[1]) * (h - 1))
            grid[h - 1 - j][i] = lab
        return "\n".join("    |" + "".join(r) + "|" for r in grid)

    def _map(self) -> str:
        m: dict[str, Any] = self.s.learned_map()
        if m["kind"] == "items":
            return "\n".join(f"  {str(n)[:30]:30s} {mu:8.3f} +- {sd:.3f}"
                             for n, mu, sd in zip(m["names"], m["mean"], m["std"], strict=True))
        if m["kind"] == "curve":
            mean = np.array(m["mean"])[:: max(1, len(m["mean"]) // 60)]
            std = np.array(m["std"])[:: max(1, len(m["std"]) // 60)]
            return (f"  learned mean  |{_ramp(mean)}|\n  unified std   |{_ramp(std)}|\n"
                    f"                 {m['lo'][0]:<10g}{'':>{max(0, len(mean) - 20)}}"
                    f"{m['hi'][0]:>10g}")
        if m["kind"] == "heatmap":
            n = m["shape"][0]
            mean = np.array(m["mean"]).reshape(n, n)[::2, ::2]
            std = np.array(m["std"]).reshape(n, n)[::2, ::2]
            scale = (float(mean.min()), float(mean.max())), (float(std.min()), float(std.max()))
            rows = [f"  {_ramp(mean[:, j], *scale[0])}   {_ramp(std[:, j], *scale[1])}"
                    for j in range(mean.shape[1] - 1, -1, -1)]
            pad = " " * (int(mean.shape[0]) - 9)
            return f"  learned mean{pad}unified std\n" + "\n".join(rows)
        if self.s.task.kind == "space":
            return ("  (no picture of the learned function for typed features; the "
                    "session's learned.png has a slice per feature)")
        return "  (no picture for more than two features)"


def _ramp(v: np.ndarray, lo: float | None = None, hi: float | None = None) -> str:
    """Characters from light to dark for ``v`` on the scale ``[lo, hi]`` (default: its own)."""
    lo = float(np.min(v)) if lo is None else lo
    hi = float(np.max(v)) if hi is None else hi
    t = (v - lo) / (hi - lo) if hi > lo else np.zeros_like(v)
    return "".join(_RAMP[min(len(_RAMP) - 1, int(x * len(_RAMP)))] for x in t)


def run_terminal(manager: SessionManager, participant: str | None = None,
                 session_id: str | None = None, new: bool = False,
                 inp: TextIO | None = None, out: TextIO | None = None) -> int:
    """Runs a terminal session: resumes ``session_id``, or the participant's unfinished
    session on the manager's task, or starts one (``new`` always starts one)."""
    inp = sys.stdin if inp is None else inp
    out = sys.stdout if out is None else out
    if session_id is not None:
        s = manager.get(session_id)
    else:
        if participant is None:
            out.write("participant id: ")
            out.flush()
            participant = inp.readline().strip()
        unwritten = _unwritten(manager, participant) if not new else None
        if unwritten is None:
            _build_population(manager, out)  # a new session starts from the newest prior
        s = unwritten or manager.start(participant, resume=not new)
    try:
        code = Terminal(s, inp, out).run()
        if code == 0 and s.phase == "done":
            _build_population(manager, out)  # this session counts for the next prior
        return code
    except KeyboardInterrupt:
        out.write(f"\nstopped; every answer is saved. Run the same command to continue "
                  f"session {s.id}.\n")
        out.flush()
        return 130


def _build_population(manager: SessionManager, out: TextIO) -> None:
    """Builds the study's due population snapshot (``[population]``), if one is, with
    the builder the server uses, and says so: the terminal has no server to build it in
    the background. A failure is logged and the session goes on (from the newest stored
    snapshot, or cold), as on the server."""
    builder = manager.populations
    if builder is None or not builder.settings.enabled:
        return
    try:
        due = builder.due()
    except Exception:  # noqa: BLE001 - build_now logs what fails
        due = None
    if due is None:
        return
    out.write(f"building the population prior from {len(due[0])} finished sessions "
              f"(at most {builder.settings.timeout:g} s) ...\n")
    out.flush()
    version = builder.build_now()
    out.write(f"population prior {version} stored.\n" if version is not None else
              "the population prior could not be built (the log says why); new sessions "
              "start from the newest stored one, or without one.\n")
    out.flush()


def _unwritten(manager: SessionManager, participant: str) -> ElicitationSession | None:
    """The participant's newest finished session on the manager's task whose output
    files are not written yet (an earlier run could not write them), if any."""
    try:
        rows = manager.store.sessions(participant)
    except ElicitError:
        return None
    for r in reversed(rows):
        if r.phase == "done":
            s = manager.get(r.id)
            if s.task.spec() == manager.task.spec() and s.outputs_missing():
                return s
    return None


__all__ = ["Terminal", "run_terminal"]
