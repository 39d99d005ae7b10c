"""Simulated people and simulation tasks.

>>> from uupl import sim
>>> task = sim.Tabletop()
>>> person = sim.SimulatedPerson(task.reward_range, seed=0)
>>> person.answer(1.0, 0.0)
(True, 1)
>>> sim.Task("driving").dim
4
>>> answers, r = sim.run_trials("thermal", "uupl", trials=2, queries=10, eval_every=5)
>>> r.shape
(2, 2)

Your own utility, on your own box, with the final models:

>>> import numpy as np
>>> bowl = lambda X: -np.sum((X - 0.3) ** 2, axis=1)
>>> answers, r, models = sim.run_trials(bowl, "uupl", trials=2, queries=20,
...                                     bounds=[[0, 1], [0, 1]], return_models=True)
>>> bool(r[:, -1].min() > 0.8), len(models[0].comparisons)
(True, 20)
>>> "benavoli" in sim.METHODS
True
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import pickle
from collections.abc import Callable, Sequence
from typing import Any, Literal, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from uupl._uupl import PreferenceModel as _Model
from uupl._uupl import (
    SimTask,  # noqa: F401  (pickle finds the class by its own name)
    SimulatedPerson,
    calibration_study,
    learned_function,
    pearson,
    run_loop,
    variance_study,
)
from uupl._uupl import SimTask as Task
from uupl._uupl import methods as _methods
from uupl._uupl import run_trials as _run_trials
from uupl.errors import InvalidInputError, UuplError

#: The native runner, untyped: its stub's overloads take ``return_models`` as a literal.
_native: Any = _run_trials


def Tabletop() -> Task:  # noqa: N802 - reads like the class it stands for
    """Simulation 2, tabletop importance: ``Task("tabletop")``."""
    return Task("tabletop")


#: Method keys accepted by :func:`run_trials` and :func:`learned_function`, in table
#: order (from the Rust ``uupl_sim::Method``).
METHODS = tuple(key for key, _ in _methods())
#: The table name of each method key (from Rust as well).
METHOD_NAMES = dict(_methods())

__all__ = [
    "METHODS",
    "METHOD_NAMES",
    "SimulatedPerson",
    "Tabletop",
    "Task",
    "TrialError",
    "calibration_study",
    "learned_function",
    "pearson",
    "run_loop",
    "run_trials",
    "variance_study",
]


_F = NDArray[np.float64]


class TrialError(UuplError, RuntimeError):
    """A trial run by an executor (:func:`run_trials` with ``executor=``) failed.

    The message names the trials of the failed work unit (their task, method and seeds)
    and the worker's own exception, which is also ``__cause__``. Attributes: ``task`` (its
    name, or the callable's), ``method``, ``trials`` (the trial indices) and ``seeds``.
    """

    def __init__(self, message: str, task: str = "", method: str = "",
                 trials: Sequence[int] = (), seeds: Sequence[int] = ()) -> None:
        super().__init__(message)
        self.task = task
        self.method = method
        self.trials = list(trials)
        self.seeds = list(seeds)

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (str(self), self.task, self.method, self.trials, self.seeds))


@dataclasses.dataclass(frozen=True)
class _Unit:
    """One work unit sent to an executor: trials ``first .. first + count - 1`` (seeds
    ``seed + first ..``), every other argument as the caller gave it. Picklable when the
    task is (a name or a :class:`Task` always is; a callable must be importable by name
    for a process pool)."""

    task: Any
    method: str
    first: int
    count: int
    seed: int
    options: dict[str, Any]
    return_models: bool


def _run_unit(unit: _Unit) -> tuple[_F, _F, list[Any] | None]:
    """Runs one work unit with the native runner (in whatever process the executor chose):
    the same trials, with the same seeds, as the local run's rows ``first ..``."""
    out = _native(unit.task, unit.method, unit.count, seed=unit.seed + unit.first,
                      return_models=unit.return_models, **unit.options)
    return out[0], out[1], (list(out[2]) if unit.return_models else None)


def _task_name(task: Any) -> str:
    if isinstance(task, str):
        return task
    if isinstance(task, Task):
        return str(task.name)
    return str(getattr(task, "__qualname__", None) or type(task).__name__)


def _count(name: str, value: Any, low: int) -> int:
    """``value`` as an integer of at least ``low``, refused as the native runner would."""
    if isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be an integer, not a bool")
    try:
        v = int(value.__index__())
    except AttributeError:
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}") from None
    if v < low:
        raise InvalidInputError(f"invalid argument: {name} must be at least {low}, got {v}")
    return v


def _check_executor(executor: Any) -> None:
    if isinstance(executor, type):
        raise TypeError(
            f"executor must be a concurrent.futures.Executor instance, got the class "
            f"{executor.__name__}; pass {executor.__name__}(...)")
    if not callable(getattr(executor, "submit", None)):
        raise TypeError(
            "executor must be a concurrent.futures.Executor (ThreadPoolExecutor, "
            "ProcessPoolExecutor, a Dask client's get_executor(), ...) or an object with a "
            f"submit(fn, *args) method, got {type(executor).__name__}")


def _check_process_pool(executor: concurrent.futures.ProcessPoolExecutor, task: Any) -> None:
    """A process pool must not fork, and must be able to pickle the task.

    The native runner's thread pool (rayon's) is made once per process; a child forked
    after it exists inherits the pool without its threads and waits forever for them.
    """
    context = getattr(executor, "_mp_context", None) or multiprocessing.get_context()
    if context.get_start_method() == "fork":
        raise InvalidInputError(
            "invalid argument: executor is a ProcessPoolExecutor whose processes fork, and "
            "a forked process cannot run the native trials (it inherits a thread pool "
            "without its threads and hangs); create it with "
            "ProcessPoolExecutor(n, mp_context=multiprocessing.get_context('forkserver')) "
            "or 'spawn'")
    try:
        pickle.dumps(task)
    except Exception as e:
        raise TypeError(
            f"task {_task_name(task)!r} cannot be sent to a ProcessPoolExecutor's "
            f"processes ({type(e).__name__}: {e}); use a module-level function, not "
            "a lambda or a local function") from e


@overload
def run_trials(
    task: str | Task | Callable[[_F], ArrayLike],
    method: str,
    trials: int = 6,
    queries: int | None = None,
    eval_every: int = 5,
    seed: int = 0,
    noise: float | ArrayLike | None = None,
    grid_step: int = 1,
    bounds: ArrayLike | None = None,
    grid: ArrayLike | None = None,
    return_models: Literal[False] = False,
    close_calls: float | None = None,
    close_call: Literal["tie", "very_uncertain"] = "tie",
    *,
    executor: concurrent.futures.Executor | Any | None = None,
    chunksize: int = 1,
    progress: Callable[[int, int], object] | None = None,
) -> tuple[_F, _F]: ...
@overload
def run_trials(
    task: str | Task | Callable[[_F], ArrayLike],
    method: str,
    trials: int = 6,
    queries: int | None = None,
    eval_every: int = 5,
    seed: int = 0,
    noise: float | ArrayLike | None = None,
    grid_step: int = 1,
    bounds: ArrayLike | None = None,
    grid: ArrayLike | None = None,
    *,
    return_models: Literal[True],
    close_calls: float | None = None,
    close_call: Literal["tie", "very_uncertain"] = "tie",
    executor: concurrent.futures.Executor | Any | None = None,
    chunksize: int = 1,
    progress: Callable[[int, int], object] | None = None,
) -> tuple[_F, _F, list[_Model | None]]: ...
def run_trials(
    task: str | Task | Callable[[_F], ArrayLike],
    method: str,
    trials: int = 6,
    queries: int | None = None,
    eval_every: int = 5,
    seed: int = 0,
    noise: float | ArrayLike | None = None,
    grid_step: int = 1,
    bounds: ArrayLike | None = None,
    grid: ArrayLike | None = None,
    return_models: bool = False,
    close_calls: float | None = None,
    close_call: Literal["tie", "very_uncertain"] = "tie",
    *,
    executor: concurrent.futures.Executor | Any | None = None,
    chunksize: int = 1,
    progress: Callable[[int, int], object] | None = None,
) -> tuple[_F, _F] | tuple[_F, _F, list[_Model | None]]:
    """Runs ``trials`` trials of ``method`` on ``task``: in parallel on local threads (GIL
    released, except while a Python utility runs), or as work units on an ``executor``.

    Parameters
    ----------
    task : {"thermal", "tabletop", "driving"}, Task, or callable
        A built-in task, or your own utility ``f(X) -> (n,)`` taking rows of ``X (n, d)``
        in the box ``bounds`` (then ``bounds`` is required). The simulated person answers
        about it, with ``reward_range`` its range on the evaluation points. Every method
        but ``uupl-hand-tuned`` and ``benavoli`` fits its lengthscales in ``bounds``;
        those two use the study's generic width for it (RBF gamma 0.3 in your units).
    method : str
        A key of :data:`METHODS` (``uupl``, ``uupl-hand-tuned``, ``uupl-printed``,
        ``uupl-no-gmm``, ``uupl-no-uncertainty``, ``uupl-no-both``, ``biyik`` (Baseline
        3), ``chu`` (Baseline 1), ``benavoli`` (Baseline 2); ``uupl-fitted`` is accepted
        for ``uupl``).
    trials : int
    queries : int, optional
        Default: the paper's (50, 50, 100), or 50 for a callable.
    eval_every : int
        Accuracy after every ``eval_every`` answers (and after the last).
    seed : int
        Trial ``t`` uses seed ``seed + t``.
    noise : float or sequence of 4 floats, optional
        Probit choice noise of the simulated person as a fraction of the reward range:
        one value, or the person's own value per level (Eq. 1).
    grid_step : int
        Evaluate on every ``grid_step``-th grid value per axis (1: the full grid). A
        callable's default grid has ``max(2, floor(4096 ** (1 / d)))`` values per axis.
    bounds : array (d, 2), optional
        The box of a callable utility.
    grid : array (n, d), optional
        The evaluation points of a callable utility (instead of the default grid).
    return_models : bool
        Also return each trial's final model.
    close_calls : float, optional
        Gaps below ``close_calls * reward_range`` are close calls, answered as
        ``close_call`` says: ``"tie"`` ("no preference"; only method ``"uupl-ties"``,
        the ordered-probit likelihood, takes them) or ``"very_uncertain"`` (a side at
        level 4).
    executor : concurrent.futures.Executor, optional
        Where the trials run instead of local threads: a ``ThreadPoolExecutor``, a
        ``ProcessPoolExecutor``, a Dask cluster's ``distributed.Client(...).get_executor()``
        (or the client itself), or anything with ``submit(fn, *args)`` returning a future.
        Each work unit is ``chunksize`` consecutive trials, run by the same native code,
        so the results are the local run's, bit for bit, in trial order. A process pool
        must start its processes by ``"forkserver"`` or ``"spawn"``
        (``mp_context=multiprocessing.get_context("forkserver")``; a forked process
        cannot run the native thread pool), and a callable ``task`` must pickle (a
        module-level function, not a lambda; Dask pickles lambdas too).
    chunksize : int
        Trials per work unit (with ``executor``); 1 names the failed trial exactly.
    progress : callable, optional
        With ``executor``: ``progress(done, trials)`` in the calling process after each
        work unit finishes.

    Returns
    -------
    (answers, r) : ndarray (k,), ndarray (trials, k)
        With ``return_models``, ``(answers, r, models)``: a list with each trial's final
        :class:`PreferenceModel`, or ``None`` for the methods whose state is not one
        (``benavoli``'s LinESS samples, and ``biyik``, whose kernel is pinned at the
        centre and has no Python type).

    Raises
    ------
    TrialError
        With ``executor``: a work unit raised (a utility that fails, an invalid argument,
        a worker lost); the message names its trials' task, method and seeds, and the
        work units not yet started are cancelled.
    TypeError
        ``executor`` has no ``submit``, or a process pool gets a task that does not pickle.
    InvalidInputError
        ``executor`` is a process pool that forks.
    """
    options: dict[str, Any] = dict(
        queries=queries, eval_every=eval_every, noise=noise, grid_step=grid_step,
        bounds=bounds, grid=grid, close_calls=close_calls, close_call=close_call)
    if executor is None:
        return _native(task, method, trials, seed=seed,  # type: ignore[no-any-return]
                       return_models=return_models, **options)
    _check_executor(executor)
    n = _count("trials", trials, 1)
    size = _count("chunksize", chunksize, 1)
    first_seed = _count("seed", seed, 0)
    if isinstance(executor, concurrent.futures.ProcessPoolExecutor):
        _check_process_pool(executor, task)
    units = [_Unit(task, method, t, min(size, n - t), first_seed, options, return_models)
             for t in range(0, n, size)]
    futures = [executor.submit(_run_unit, u) for u in units]
    results: list[tuple[_F, _F, list[Any] | None] | None] = [None] * len(units)

    def failed(i: int, e: BaseException) -> TrialError:
        u = units[i]
        rows = list(range(u.first, u.first + u.count))
        seeds = [u.seed + t for t in rows]
        left = 0
        for f in futures:
            if f.cancel():
                left += 1
        which = (f"trial {rows[0]} (seed {seeds[0]})" if u.count == 1 else
                 f"trials {rows[0]}..{rows[-1]} (seeds {seeds[0]}..{seeds[-1]})")
        tail = f"; {left} work units not started were cancelled" if left else ""
        return TrialError(
            f"{which} of task {_task_name(u.task)!r}, method {u.method!r} failed: "
            f"{type(e).__name__}: {e}{tail}", _task_name(u.task), u.method, rows, seeds)

    index = {id(f): i for i, f in enumerate(futures)}
    done = 0
    if all(isinstance(f, concurrent.futures.Future) for f in futures):
        order: Any = concurrent.futures.as_completed(futures)
    else:  # other futures (a Dask client's own): in trial order
        order = futures
    for f in order:
        i = index[id(f)]
        try:
            results[i] = f.result()
        except Exception as e:
            raise failed(i, e) from e
        done += units[i].count
        if progress is not None:
            progress(done, n)
    got = [r for r in results if r is not None]
    if len(got) != len(units):  # pragma: no cover - every future was waited for
        raise TrialError(f"{len(units) - len(got)} work units returned nothing",
                         _task_name(task), method)
    answers = got[0][0]
    r = np.concatenate([g[1] for g in got], axis=0)
    if not return_models:
        return answers, r
    models: list[_Model | None] = [m for g in got for m in (g[2] or [])]
    return answers, r, models
