"""Simulated people and simulation tasks.

>>> from uupl import sim
>>> task = sim.Tabletop()
>>> person = sim.SimulatedPerson(task.reward_range, seed=0)
>>> person.answer(1.0, 0.0)
(True, 1)
"""

from __future__ import annotations

from uupl._uupl import SimulatedPerson, Tabletop, pearson

__all__ = ["SimulatedPerson", "Tabletop", "pearson"]
