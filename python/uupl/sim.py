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
>>> "benavoli" in sim.METHODS
True
"""

from __future__ import annotations

from uupl._uupl import SimTask as Task
from uupl._uupl import (
    SimulatedPerson,
    calibration_study,
    learned_function,
    pearson,
    run_loop,
    run_trials,
    variance_study,
)


def Tabletop() -> Task:  # noqa: N802 - reads like the class it stands for
    """Simulation 2, tabletop importance: ``Task("tabletop")``."""
    return Task("tabletop")


#: Method keys accepted by :func:`run_trials` and :func:`learned_function`.
METHODS = (
    "uupl",  # UUPL, rising-branch levels (default)
    "uupl-printed",  # UUPL with the paper's printed (decreasing-branch) level design
    "chu",  # Baseline 1, Chu & Ghahramani 2005 (evidence-fitted, random pairs)
    "benavoli",  # Baseline 2, Benavoli & Azzimonti 2024 (exact likelihood, LinESS)
    "biyik",  # Baseline 3, Biyik et al. 2024 (pinned kernel, IG, no uncertainty)
    "uupl-no-gmm",
    "uupl-no-uncertainty",
    "uupl-no-both",
)

__all__ = [
    "METHODS",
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
