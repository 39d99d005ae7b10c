"""Shared fixtures for the Python tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import uupl

ROOT = Path(__file__).resolve().parents[1]
VECTORS = ROOT / "crates" / "uupl-core" / "tests" / "data" / "laplace_vectors.json"


@pytest.fixture(scope="session")
def vectors() -> dict:
    """The independent dense-numpy test vectors (also used by the Rust tests)."""
    return json.loads(VECTORS.read_text())


@pytest.fixture()
def kernel() -> uupl.RBF:
    return uupl.RBF(gamma=0.5)


@pytest.fixture()
def trained(kernel: uupl.RBF) -> uupl.PreferenceModel:
    """A 2-D model with 30 answers of a smooth reward, levels from the gap."""
    rng = np.random.default_rng(0)
    a = rng.uniform(-3, 3, size=(30, 2))
    b = rng.uniform(-3, 3, size=(30, 2))

    def f(x: np.ndarray) -> np.ndarray:
        return np.sin(x[:, 0]) + 0.5 * np.cos(x[:, 1])

    gap = f(a) - f(b)
    winners = np.where(gap[:, None] >= 0, a, b)
    losers = np.where(gap[:, None] >= 0, b, a)
    levels = np.digitize(np.abs(gap), [0.15, 0.4, 0.8])  # 0..3, small gap -> 0
    m = uupl.PreferenceModel(kernel)
    m.add_many(winners, losers, 4 - levels)
    return m
