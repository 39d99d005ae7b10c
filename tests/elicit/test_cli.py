"""``uupl sessions``, ``uupl export`` and the usage errors of ``serve`` / ``elicit``."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import pytest

from uupl import cli


def run_terminal_session(data: Path, participant: str, answers: str,
                         monkeypatch: pytest.MonkeyPatch, *extra: str) -> int:
    monkeypatch.setattr("sys.stdin", io.StringIO(answers))
    return cli.main(["elicit", "--task", "thermal", "--data", str(data), "--participant",
                     participant, "--calibration", "skip", *extra])


def test_sessions_and_export(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                             capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    assert run_terminal_session(data, "p1", "a1\nb2\na3\n", monkeypatch, "--queries", "3") == 0
    assert run_terminal_session(data, "p2", "b4\n", monkeypatch, "--queries", "3") == 0
    capsys.readouterr()
    assert cli.main(["sessions", "--data", str(data)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[0].split()[:4] == ["session", "participant", "task", "phase"]
    assert table[1].split()[:4] == ["p1-1", "p1", "thermal", "done"]
    assert table[2].split()[:4] == ["p2-1", "p2", "thermal", "learning"]
    assert cli.main(["sessions", "--data", str(data), "--participant", "p2", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["id"], r["answers"]) for r in rows] == [("p2-1", 1)]

    out = tmp_path / "export"
    assert cli.main(["export", "p1-1", "--data", str(data), "--out", str(out)]) == 0
    assert "sessions/p1-1/answers.csv" in capsys.readouterr().out
    # the server's layout: one folder per session, the same names
    answers = list(csv.DictReader((out / "sessions/p1-1/answers.csv").open()))
    assert [(a["choice"], a["level"], a["level_name"]) for a in answers] == [
        ("a", "1", "very confident"), ("b", "2", "confident"), ("a", "3", "uncertain")]
    assert all(a["answered_at"] >= a["shown_at"] for a in answers)
    assert all(10.0 <= float(a["a_temperature"]) <= 26.0 for a in answers)
    rec = json.loads((out / "sessions/p1-1/record.json").read_text())
    served = data / "sessions" / "p1-1"
    for name in ("model.json", "result.json", "learned.png"):
        assert (out / "sessions/p1-1" / name).read_bytes() == (served / name).read_bytes()
    assert rec["id"] == "p1-1" and rec["phase"] == "done" and len(rec["queries"]) == 3
    assert rec["model"]["format"] == "uupl-model" and rec["snapshots"] == 3
    assert rec["result"]["best"]["features"]["temperature"] >= 10.0
    # an unfinished session exports what it has, pending query included
    assert cli.main(["export", "p2-1", "--data", str(data), "--out", str(out),
                     "--format", "json"]) == 0
    rec2 = json.loads((out / "sessions/p2-1/record.json").read_text())
    assert [q["choice"] for q in rec2["queries"]] == ["b", None]
    assert not (out / "sessions/p2-1/answers.csv").exists()


@pytest.mark.parametrize("argv", [
    ["export", "nobody-1"],
    ["export", "../../etc/passwd"],
    ["sessions"],
])
def test_export_and_sessions_errors(tmp_path: Path, argv: list[str],
                                    capsys: pytest.CaptureFixture[str],
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    data = tmp_path / ("data" if argv[0] == "export" else "empty")
    if argv[0] == "export":
        assert run_terminal_session(data, "p1", "", monkeypatch) == 0
        capsys.readouterr()
    assert cli.main([*argv, "--data", str(data)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("uupl: error: ")
    assert ("no session" in err) if argv[0] == "export" else ("no session database" in err)


def test_serve_and_elicit_report_bad_task_files(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "items.csv"
    bad.write_text("a,b\n1,2\n3,oops\n")
    for cmd in ("serve", "elicit"):
        assert cli.main([cmd, "--items", str(bad), "--data", str(tmp_path / "d")]) == 2
        err = capsys.readouterr().err
        assert f"{bad}, line 3, column 2 (b): 'oops' is not a finite number" in err
    assert cli.main(["serve", "--bounds", "1:0", "--data", str(tmp_path / "d")]) == 2
    assert "lo < hi" in capsys.readouterr().err
    assert cli.main(["serve", "--queries", "0", "--data", str(tmp_path / "d")]) == 2
    assert "queries must be" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["serve", "--task", "thermal", "--bounds", "0:1"])


def test_serve_binds_and_prints_the_url(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from uupl.elicit import server as server_mod

    seen: dict[str, Any] = {}

    def fake_run(self: Any, sockets: Any = None) -> None:
        seen["address"] = sockets[0].getsockname()
        seen["app"] = self.config.app
        raise KeyboardInterrupt

    monkeypatch.setattr(server_mod.Server, "run", fake_run)
    assert cli.main(["serve", "--port", "0", "--data", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    host, port = seen["address"]
    assert host == "127.0.0.1" and port > 0
    assert f"uupl serve: http://127.0.0.1:{port}/" in out and "every answer is saved" in out
    token = seen["app"].state.elicit.admin_token
    assert f"admin page http://127.0.0.1:{port}/admin#token={token}" in out
    assert cli.main(["admin-token", "--data", str(tmp_path / "d")]) == 0
    assert capsys.readouterr().out.strip() == token


def test_links_and_export_all(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                              capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    assert cli.main(["links", "3", "--data", str(data), "--task", "thermal", "--calibration",
                     "skip", "--base-url", "https://study.example.org/x"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "participant,session,link" and len(lines) == 4
    pid, sid, link = lines[1].split(",")
    assert (pid, sid) == ("p001", "p001-1")
    assert link.startswith("https://study.example.org/x/?s=") and len(link.split("=")[1]) == 32
    assert run_terminal_session(data, "q1", "a1\nb2\n", monkeypatch, "--queries", "2") == 0
    capsys.readouterr()
    assert cli.main(["sessions", "--data", str(data), "--links", "https://s.example"]) == 0
    assert link.split("?")[1] in capsys.readouterr().out
    out = tmp_path / "out"
    assert cli.main(["export", "--all", "--data", str(data), "--out", str(out)]) == 0
    study = list(csv.DictReader((out / "study.csv").open()))
    assert {r["session"] for r in study} == {"p001-1", "p002-1", "p003-1", "q1-1"}
    answered = [r for r in study if r["answered_at"]]
    assert [(r["session"], r["choice"], r["level"]) for r in answered] == [
        ("q1-1", "a", "1"), ("q1-1", "b", "2")]
    assert (out / "sessions/q1-1/answers.csv").is_file()
    assert (out / "sessions/p003-1/record.json").is_file()
    assert cli.main(["export", "--data", str(data)]) == 2
    assert "--all" in capsys.readouterr().err


def test_ctrl_c_in_the_terminal_is_a_clean_message(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    class Interrupting(io.StringIO):
        def readline(self, *args: Any) -> str:
            raise KeyboardInterrupt

    monkeypatch.setattr("sys.stdin", Interrupting())
    code = cli.main(["elicit", "--task", "thermal", "--data", str(tmp_path / "d"),
                     "--participant", "p1", "--calibration", "skip"])
    captured = capsys.readouterr()
    assert code == 130 and "Traceback" not in captured.out + captured.err
    assert "every answer is saved" in captured.out + captured.err


@pytest.mark.parametrize("argv, message", [
    (["serve", "--max-queries", "18446744073709551616"],
     "--max-queries: 18446744073709551616 is outside"),
    (["serve", "--port", "70000"], "--port: 70000 is outside 0..65535"),
    (["elicit", "--queries", "x"], "--queries: 'x' is not an integer"),
    (["elicit", "--seed", "-1"], "--seed: -1 is outside"),
    (["elicit", "--calibration-pairs", "1000001"], "outside 0..100000"),
])
def test_numbers_out_of_range_are_usage_errors(argv: list[str], message: str,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_only_serve_needs_the_web_extra(tmp_path: Path) -> None:
    """Without Starlette and uvicorn (``pip install uupl`` without ``[web]``) every
    command but ``serve`` works, and ``serve`` says what to install."""
    import subprocess
    import sys

    code = ("import sys; sys.modules.update(starlette=None, uvicorn=None)\n"
            "from uupl import cli\n"
            "raise SystemExit(cli.main(sys.argv[1:]))\n")
    data = str(tmp_path / "d")

    def run(*argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-c", code, *argv], capture_output=True,
                              text=True, timeout=120)

    done = run("links", "2", "--data", data, "--calibration", "skip")
    assert done.returncode == 0 and done.stdout.count("?s=") == 2, done.stderr
    assert run("sessions", "--data", data).returncode == 0
    assert run("export", "--all", "--data", data, "--out", str(tmp_path / "o")).returncode == 0
    served = run("serve", "--data", data, "--port", "0")
    assert served.returncode == 2 and "uupl[web]" in served.stderr, served.stderr
