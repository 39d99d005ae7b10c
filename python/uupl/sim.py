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

from uupl._uupl import (
    SimTask,  # noqa: F401  (pickle finds the class by its own name)
    SimulatedPerson,
    calibration_study,
    learned_function,
    pearson,
    run_loop,
    run_trials,
    variance_study,
)
from uupl._uupl import SimTask as Task
from uupl._uupl import methods as _methods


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
    "calibration_study",
    "learned_function",
    "pearson",
    "run_loop",
    "run_trials",
    "variance_study",
]
