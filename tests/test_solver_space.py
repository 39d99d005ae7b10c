"""Many answers over few items: Newton's point space from Python (``solver=``)."""

from __future__ import annotations

import numpy as np
import pytest

import uupl


def item_answers(seed: int, items: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` answers among ``items`` points of the unit square: winners, losers, levels."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(size=(items, 2))
    u = np.sin(6 * x[:, 0]) + x[:, 1] ** 2
    i = rng.integers(0, items, n)
    j = (i + rng.integers(1, items, n)) % items
    gap = u[i] - u[j] + rng.normal(scale=0.2, size=n)
    w, lo = np.where(gap > 0, i, j), np.where(gap > 0, j, i)
    g = np.abs(gap)
    levels = np.select([g > 1.0, g > 0.5, g > 0.2], [1, 2, 3], 4)
    return x[w], x[lo], levels


def model(solver: str) -> uupl.PreferenceModel:
    return uupl.PreferenceModel(uupl.RBF(lengthscale=0.3), hyperparameters="fixed", solver=solver)


def test_point_and_pair_space_agree() -> None:
    w, lo, lv = item_answers(0, 20, 600)
    pair, point, auto = model("pair"), model("point"), model("auto")
    for m in (pair, point, auto):
        m.add_many(w, lo, lv)
    assert pair.fit_report["space"] == "pair"
    assert point.fit_report["space"] == "point"
    assert auto.fit_report["space"] == "point"  # 600 answers over 20 items
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 7), np.linspace(0, 1, 7)), -1).reshape(-1, 2)
    m1, v1 = pair.predict(grid)
    m2, v2 = point.predict(grid)
    np.testing.assert_allclose(m2, m1, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(v2, v1, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(point.latent_mode, pair.latent_mode, rtol=1e-9, atol=1e-9)
    assert point.log_evidence() == pytest.approx(pair.log_evidence(), rel=1e-9)


def test_a_point_space_model_round_trips() -> None:
    w, lo, lv = item_answers(1, 15, 400)
    m = model("auto")
    m.add_many(w, lo, lv)
    assert m.fit_report["space"] == "point"
    back = uupl.PreferenceModel.from_json(m.to_json())
    assert back.to_json() == m.to_json()
    assert back.fit_report["space"] == "point"
    np.testing.assert_array_equal(back.latent_mode, m.latent_mode)


def test_active_learning_keeps_pair_space() -> None:
    m = model("auto")
    rng = np.random.default_rng(2)
    for _ in range(60):
        m.add(rng.uniform(size=2), rng.uniform(size=2), level=2)
    assert m.fit_report["space"] == "pair"


def test_unknown_solver_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="solver"):
        uupl.PreferenceModel(uupl.RBF(lengthscale=0.3), solver="dense")


def test_too_many_distinct_pairs_is_refused_and_changes_nothing() -> None:
    m = model("auto")
    m.add([0.0, 0.0], [1.0, 1.0], level=2)
    before = m.to_json()
    n = 16_385  # one more distinct pair than a dense pair-space matrix holds
    w = np.stack([np.arange(n, dtype=float), np.zeros(n)], 1)
    with pytest.raises(ValueError, match="distinct compared pairs"):
        m.add_many(w, w + 0.5, np.full(n, 2))
    assert m.to_json() == before
