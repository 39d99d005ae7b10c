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
    m = model("pair")
    m.add([0.0, 0.0], [1.0, 1.0], level=2)
    before = m.to_json()
    n = 16_385  # one more distinct pair than a dense pair-space matrix holds
    w = np.stack([np.arange(n) * 1e-4, np.zeros(n)], 1)
    with pytest.raises(ValueError, match="distinct compared pairs"):
        m.add_many(w, w + 0.5e-4, np.full(n, 2))
    assert m.to_json() == before
    # the automatic choice takes the sparse model instead
    auto = model("auto")
    auto.add_many(w, w + 0.5e-4, np.full(n, 2))
    assert auto.fit_report["space"] == "sparse"


def test_the_sparse_model_from_python() -> None:
    rng = np.random.default_rng(5)
    a, b = rng.uniform(size=(800, 2)), rng.uniform(size=(800, 2))
    u = lambda x: np.sin(3 * x[:, 0]) + 2 * (x[:, 1] - 0.5) ** 2  # noqa: E731
    win = np.where((u(a) > u(b))[:, None], a, b)
    lose = np.where((u(a) > u(b))[:, None], b, a)
    levels = np.full(800, 2)
    dense, sp = model("auto"), uupl.PreferenceModel(
        uupl.RBF(lengthscale=0.3), hyperparameters="fixed", inducing=64
    )
    for m in (dense, sp):
        m.add_many(win, lose, levels)
    assert dense.fit_report["space"] == "pair"
    assert dense.inducing_points is None
    report = sp.fit_report
    assert report["space"] == "sparse" and 1 <= report["inducing"] <= 64
    idx, residual = sp.inducing_points
    assert len(idx) == report["inducing"] and residual >= 0.0
    grid = rng.uniform(size=(200, 2))
    r = np.corrcoef(dense.predict_mean(grid), sp.predict_mean(grid))[0, 1]
    assert r > 0.999
    back = uupl.PreferenceModel.from_json(sp.to_json())
    np.testing.assert_array_equal(back.predict_mean(grid), sp.predict_mean(grid))
    with pytest.raises(ValueError, match="inducing"):
        uupl.PreferenceModel(solver="pair", inducing=10)
    with pytest.raises(ValueError, match="inducing"):
        uupl.PreferenceModel(inducing=0)


def test_scheduled_fits_too_large_for_ep_are_skipped_and_reported() -> None:
    w, lo, lv = item_answers(3, 100, 20_000)  # point-space EP: 20,000 x 100^2 per sweep
    m = uupl.PreferenceModel(bounds=[[0, 1], [0, 1]])  # fitting after every answer
    before = m.kernel.lengthscale.copy()
    m.add_many(w, lo, lv)
    assert m.fit_report["space"] == "point"
    assert "EP evidence work" in (m.scheduled_fit_error or "")
    np.testing.assert_array_equal(m.kernel.lengthscale, before)
    rng = np.random.default_rng(4)
    a, b = rng.uniform(size=(2000, 2)), rng.uniform(size=(2000, 2))
    big = uupl.PreferenceModel(bounds=[[0, 1], [0, 1]], hyperparameters="fixed")
    big.add_many(a, b, np.full(2000, 2))  # pair space: 2,000 x 2,000^2
    with pytest.raises(ValueError, match="EP evidence work"):
        big.fit_hyperparameters()


def test_fits_on_many_answers_over_few_items_run_in_point_space() -> None:
    w, lo, lv = item_answers(5, 20, 1000)
    m = uupl.PreferenceModel(bounds=[[0, 1], [0, 1]])
    m.add_many(w, lo, lv)
    assert m.fit_report["space"] == "point"
    assert m.scheduled_fit_error is None
    assert m.hyperparameter_report is not None


def test_a_batch_too_large_to_hold_is_refused_before_it_is_copied() -> None:
    m = model("auto")
    m.add([0.0, 0.0], [1.0, 1.0], level=2)
    before = m.to_json()
    huge = np.broadcast_to(np.zeros(2), (10**8, 2))  # a view: no memory behind it
    with pytest.raises(ValueError, match="answers: 100000001 exceeds the limit"):
        m.add_many(huge, huge, np.broadcast_to(np.int64(2), (10**8,)))
    assert m.to_json() == before
