"""``benchmarks/functions.py``'s diagnostics (``--swap-kernels``, the active-against-random
table), so they keep working and mean what they say: a run's answers scored under a fixed
kernel reproduce the run's own r when the kernel is its own, the command line writes one
row per function and seed, and the paired table pairs what it should. The benchmark's
numbers are the README's business, not a test's."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def functions() -> ModuleType:
    sys.path.insert(0, str(BENCH))
    try:
        import functions as module
    finally:
        sys.path.remove(str(BENCH))
    return module


@pytest.mark.parametrize("active", [True, False])
def test_a_run_scored_under_its_own_kernel_gives_its_own_r(functions: ModuleType,
                                                            active: bool) -> None:
    p = functions.problem(functions.all_functions()["branin"])
    sessions: list = []
    if active:
        run = functions.run_uupl_active(p, 0, 14, True, None, sessions=sessions)
    else:
        run = functions.run_uupl_random(p, 0, 14, True, sessions=sessions)
    (s,) = sessions
    assert len(s.winners) == len(s.losers) == len(s.levels) == 14 - run.failures
    assert functions.r_with_kernel(p, s.model.kernel, s) == pytest.approx(run.r, abs=1e-9)


def test_swap_kernels_from_the_command_line(tmp_path: Path) -> None:
    out = tmp_path / "swap.json"
    done = subprocess.run(
        [sys.executable, str(BENCH / "functions.py"), "--swap-kernels", "--functions",
         "forrester,camel", "--seeds", "2", "--queries", "12", "--json", str(out)],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    swaps = json.loads(out.read_text())["swaps"]
    assert [(s["function"], s["seed"]) for s in swaps] == [
        ("forrester", 0), ("forrester", 1), ("camel", 0), ("camel", 1)]
    for s in swaps:
        for key in ("active", "random", "active_answers_random_kernel",
                    "random_answers_active_kernel"):
            assert -1.0 <= s[key] <= 1.0
    assert "active answers, random run's kernel" in done.stdout


def test_swap_kernels_refuses_other_methods(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, str(BENCH / "functions.py"), "--swap-kernels", "--methods", "uupl"],
        capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "--swap-kernels runs uupl and uupl-rand only" in done.stderr


def test_active_against_random_pairs_runs_by_function_and_seed(functions: ModuleType) -> None:
    def run(fn: str, dim: int, method: str, seed: int, r: float) -> object:
        return functions.Run(fn, dim, method, seed, r, 0.0, 0.0, 10)

    runs = [run("a", 2, "uupl", 0, 0.9), run("a", 2, "uupl-rand", 0, 0.7),
            run("a", 2, "uupl", 1, 0.6), run("a", 2, "uupl-rand", 1, 0.8),
            run("b", 2, "uupl", 0, 0.5), run("b", 2, "uupl-rand", 0, 0.2),
            # no random partner: left out; another method: ignored
            run("b", 2, "uupl", 1, 0.0), run("c", 3, "uupl-probit", 0, 0.1),
            run("c", 3, "uupl", 0, 0.4), run("c", 3, "uupl-rand", 0, 0.5)]
    rows = functions.active_against_random(runs)
    assert [(d, k) for d, k, *_ in rows] == [(2, 3), (3, 1)]
    _, _, act, rnd, diff, se = rows[0]
    diffs = [0.2, -0.2, 0.3]
    assert act == pytest.approx((0.9 + 0.6 + 0.5) / 3)
    assert rnd == pytest.approx((0.7 + 0.8 + 0.2) / 3)
    assert diff == pytest.approx(sum(diffs) / 3)
    mean = sum(diffs) / 3
    sd = (sum((x - mean) ** 2 for x in diffs) / 2) ** 0.5
    assert se == pytest.approx(sd / 3 ** 0.5)
    assert rows[1][4] == pytest.approx(-0.1)
    assert rows[1][5] != rows[1][5]  # NaN: one pair has no spread
    assert functions.active_against_random([r for r in runs if r.method != "uupl-rand"]) == []
