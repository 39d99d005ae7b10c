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
"""

from __future__ import annotations

from uupl._uupl import SimTask as Task
from uupl._uupl import (
    SimulatedPerson,
    Tabletop,
    calibration_study,
    learned_function,
    pearson,
    run_trials,
    variance_study,
)

__all__ = [
    "SimulatedPerson",
    "Tabletop",
    "Task",
    "calibration_study",
    "learned_function",
    "pearson",
    "run_trials",
    "variance_study",
]
