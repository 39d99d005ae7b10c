"""``uupl.sim.run_trials(..., executor=...)``: trials run as work units on any
``concurrent.futures.Executor`` (threads, processes, a Dask cluster) give the local run's
numbers bit for bit, in trial order; a failed unit names its trials; a non-executor is a
``TypeError`` naming the argument."""

from __future__ import annotations

import functools
import json
import multiprocessing
import subprocess
import sys
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from uupl import InvalidInputError, sim

TRIALS, QUERIES, SEED = 5, 8, 11


#: A utility a process pool can pickle by name (this test module is not importable in the
#: pool's processes: pytest imports it from the tests folder).
distance = functools.partial(np.linalg.norm, axis=1)


def broken(X: np.ndarray) -> np.ndarray:
    raise ValueError("the utility is broken")


def same(a: tuple[Any, ...], b: tuple[Any, ...]) -> None:
    """Bit-identical answers and accuracies (and models, when returned)."""
    assert a[0].tobytes() == b[0].tobytes() and a[0].shape == b[0].shape
    assert a[1].tobytes() == b[1].tobytes() and a[1].shape == b[1].shape
    if len(a) == 3:
        assert [m.to_json() for m in a[2]] == [m.to_json() for m in b[2]]


@pytest.fixture(scope="module")
def processes() -> Iterator[ProcessPoolExecutor]:
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("forkserver")) as ex:
        yield ex


@pytest.fixture(scope="module")
def local() -> tuple[Any, ...]:
    return sim.run_trials("thermal", "uupl", TRIALS, QUERIES, seed=SEED, return_models=True)


@pytest.mark.parametrize("chunksize", [1, 2, TRIALS])
def test_threads_give_the_local_numbers(local: tuple[Any, ...], chunksize: int) -> None:
    with ThreadPoolExecutor(2) as ex:
        out = sim.run_trials("thermal", "uupl", TRIALS, QUERIES, seed=SEED, return_models=True,
                             executor=ex, chunksize=chunksize)
    same(local, out)


@pytest.mark.parametrize("chunksize", [1, 3])
def test_processes_give_the_local_numbers(local: tuple[Any, ...],
                                          processes: ProcessPoolExecutor,
                                          chunksize: int) -> None:
    out = sim.run_trials("thermal", "uupl", TRIALS, QUERIES, seed=SEED, return_models=True,
                         executor=processes, chunksize=chunksize)
    same(local, out)


def test_a_callable_task_and_options_through_processes(processes: ProcessPoolExecutor) -> None:
    kw: dict[str, Any] = dict(trials=3, queries=10, eval_every=3, seed=4, noise=0.1,
                              bounds=[[0, 1], [0, 1]], grid_step=2)
    same(sim.run_trials(distance, "chu", **kw),
         sim.run_trials(distance, "chu", executor=processes, **kw))


class Inline:
    """Not an Executor: only ``submit``, whose futures are not ``concurrent.futures``'."""

    class Done:
        def __init__(self, value: Any) -> None:
            self.value = value

        def result(self) -> Any:
            return self.value

    def submit(self, fn: Callable[..., Any], *args: Any) -> Done:
        return self.Done(fn(*args))


def test_anything_with_submit_and_progress(local: tuple[Any, ...]) -> None:
    seen: list[tuple[int, int]] = []
    out = sim.run_trials("thermal", "uupl", TRIALS, QUERIES, seed=SEED, return_models=True,
                         executor=Inline(), chunksize=2, progress=lambda d, n: seen.append((d, n)))
    same(local, out)
    assert seen == [(2, TRIALS), (4, TRIALS), (5, TRIALS)]


def test_progress_counts_every_trial_once() -> None:
    seen: list[int] = []
    with ThreadPoolExecutor(2) as ex:
        sim.run_trials("thermal", "uupl", 4, 5, executor=ex, progress=lambda d, n: seen.append(d))
    assert sorted(seen) == seen and seen[-1] == 4 and len(seen) == 4


class LosesUnit(Executor):
    """Runs every unit but the third, whose worker is 'lost'."""

    def __init__(self) -> None:
        self.calls = 0

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        f: Future[Any] = Future()
        self.calls += 1
        if self.calls == 3:
            f.set_exception(RuntimeError("worker lost"))
        else:
            f.set_result(fn(*args, **kwargs))
        return f


def test_a_failed_unit_names_its_trial() -> None:
    with pytest.raises(sim.TrialError, match=r"trial 2 \(seed 12\) of task 'thermal', "
                                             r"method 'uupl' failed: RuntimeError: worker lost"
                       ) as e:
        sim.run_trials("thermal", "uupl", 4, 5, seed=10, executor=LosesUnit())
    assert (e.value.task, e.value.method, e.value.trials, e.value.seeds) == (
        "thermal", "uupl", [2], [12])
    assert isinstance(e.value.__cause__, RuntimeError)


def test_a_failing_utility_in_a_worker_is_raised_with_its_trials() -> None:
    with ThreadPoolExecutor(1) as ex, pytest.raises(sim.TrialError) as e:
        sim.run_trials(broken, "uupl", 4, 5, bounds=[[0, 1]], executor=ex, chunksize=2)
    assert "trials 0..1 (seeds 0..1) of task 'broken'" in str(e.value)
    assert "ValueError: the utility is broken" in str(e.value)
    assert isinstance(e.value.__cause__, ValueError)


def test_bad_arguments_reach_the_caller(processes: ProcessPoolExecutor) -> None:
    with pytest.raises(sim.TrialError, match="unknown method") as e:
        sim.run_trials("thermal", "nope", 2, 5, executor=processes)
    assert isinstance(e.value.__cause__, InvalidInputError)
    with pytest.raises(InvalidInputError, match="trials must be at least 1"):
        sim.run_trials("thermal", "uupl", 0, executor=processes)
    with pytest.raises(TypeError, match="chunksize"):
        sim.run_trials("thermal", "uupl", 2, executor=processes,  # type: ignore[call-overload]
                       chunksize=1.5)


@pytest.mark.parametrize("executor", [3, "threads", ThreadPoolExecutor])
def test_a_non_executor_is_a_type_error_naming_the_argument(executor: Any) -> None:
    with pytest.raises(TypeError, match="executor must be a concurrent.futures.Executor"):
        sim.run_trials("thermal", "uupl", 1, 1, executor=executor)


def test_a_process_pool_refuses_what_it_cannot_run(processes: ProcessPoolExecutor) -> None:
    with pytest.raises(TypeError, match="task '.*<lambda>' cannot be sent"):
        sim.run_trials(lambda X: X[:, 0], "uupl", 1, 2, bounds=[[0, 1]], executor=processes)
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork")) as ex, \
            pytest.raises(InvalidInputError, match="executor is a ProcessPoolExecutor whose "
                                                   "processes fork"):
        sim.run_trials("thermal", "uupl", 1, 1, executor=ex)


def test_a_dask_local_cluster_gives_the_local_numbers(local: tuple[Any, ...]) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        for executor in (client.get_executor(), client):
            out = sim.run_trials("thermal", "uupl", TRIALS, QUERIES, seed=SEED,
                                 return_models=True, executor=executor)
            same(local, out)
        # Dask pickles a lambda by value
        kw: dict[str, Any] = dict(trials=2, queries=6, bounds=[[0, 1]])
        same(sim.run_trials(lambda X: -X[:, 0] ** 2, "uupl", **kw),
             sim.run_trials(lambda X: -X[:, 0] ** 2, "uupl", executor=client.get_executor(),
                            **kw))


def test_the_functions_benchmark_on_an_executor_gives_the_local_runs(tmp_path: Path) -> None:
    bench = Path(__file__).resolve().parents[1] / "benchmarks" / "functions.py"
    runs = []
    for extra in ([], ["--executor", "processes:2"]):
        out = tmp_path / f"runs{len(extra)}.json"
        done = subprocess.run(
            [sys.executable, str(bench), "--functions", "forrester,camel", "--seeds", "2",
             "--queries", "6", "--methods", "uupl,uupl-rand", "--json", str(out), *extra],
            capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stdout + done.stderr
        runs.append([{k: v for k, v in r.items() if k != "seconds"}
                     for r in json.loads(out.read_text())["runs"]])
    assert len(runs[0]) == 8 and runs[0] == runs[1]
