"""Hidden utilities for ``uupl pilot --utility studies/utilities.py:NAME``.

Each is ``NAME(X, participant)``: ``X`` an ``(n, d)`` array of options in the study's raw
units, ``participant`` a :class:`uupl.elicit.pilot.SimulatedParticipant` (its ``seed``
makes each person's own variation); it returns one value per row of ``X``.

- ``thermal_eval`` (``us1-thermal.toml``): the paper's ``f_t`` of the calibration
  evaluation, ``uupl.sim.Task("thermal-eval")`` on 10..26 C, shifted by up to about half
  a degree per participant.
- ``apple`` (``us3-adaptive.toml``): the simulated person's reward of the apple
  pick-and-place trajectory ``(route, clearance, speed)``, one rapier rollout per option
  (``uupl.robot.apple_rollout``; about 13 ms each, cached), the same for every participant.
"""

from __future__ import annotations

import functools

import numpy as np

from uupl import robot, sim

_THERMAL_EVAL = sim.Task("thermal-eval")


def thermal_eval(X: np.ndarray, participant: object) -> np.ndarray:
    """The paper's ``f_t`` (Sec. V, User Study 1), shifted per participant."""
    rng = np.random.default_rng(getattr(participant, "seed", 0))
    shift = rng.normal(0.0, 0.25)
    return _THERMAL_EVAL.reward(np.clip(X + shift, 10.0, 26.0))


@functools.lru_cache(maxsize=100_000)
def _apple_reward(route: float, clearance: float, speed: float) -> float:
    return float(robot.apple_rollout(route, clearance, speed)["reward"])


def apple(X: np.ndarray, participant: object) -> np.ndarray:
    """The apple task's simulated reward of each trajectory ``(route, clearance, speed)``."""
    lo, hi = np.array([0.0, -0.5, 0.05]), np.array([1.0, 0.8, 1.0])
    Xc = np.clip(np.round(X, 6), lo, hi)
    return np.array([_apple_reward(*map(float, row)) for row in Xc])
