"""Level design, the gap curve and calibration from Python."""

from __future__ import annotations

import numpy as np
import pytest

import uupl


def test_gap_curve_shared_vectors(vectors: dict) -> None:
    for curve in vectors["delta_f_lap_curves"]:
        got = [uupl.delta_f_lap(u, curve["k12"], curve["variance"]) for u in curve["u"]]
        np.testing.assert_allclose(got, curve["delta_f"], rtol=1e-8)


def test_designs_order_gaps(kernel: uupl.RBF) -> None:
    k12 = float(np.exp(-0.5 * 2.0))
    for branch in ("rising", "decreasing"):
        u = uupl.UncertaintyLevels.design(kernel, branch=branch).u
        gaps = [uupl.delta_f_lap(x, k12) for x in u]
        assert all(a > b for a, b in zip(gaps, gaps[1:], strict=False)), (branch, gaps)
    rising = uupl.UncertaintyLevels.design(kernel).u
    assert np.all(np.diff(rising) < 0)
    decreasing = uupl.UncertaintyLevels.design(kernel, branch="decreasing").u
    assert np.all(np.diff(decreasing) > 0)
    assert rising[0] == pytest.approx(decreasing[0])  # both start at the peak


def test_calibration_recovers_a_threshold_person(kernel: uupl.RBF) -> None:
    rng = np.random.default_rng(0)
    frac = rng.uniform(0, 1, 20000)
    levels = 4 - np.digitize(frac, [0.08, 0.25, 0.5])
    cal = uupl.calibrate(frac * 2.0, levels, 2.0, kernel=kernel)
    np.testing.assert_allclose(cal.report["fractions"], [0.75, 0.375, 0.165, 0.04], atol=0.01)
    want = uupl.UncertaintyLevels.design(kernel, fractions=[0.75, 0.375, 0.165, 0.04]).u
    np.testing.assert_allclose(cal.u, want, rtol=0.02)
    assert cal.report["adjustments"] == []


def test_calibration_repairs_and_reports(kernel: uupl.RBF) -> None:
    defaults = uupl.UncertaintyLevels.design(kernel)
    cal = uupl.calibrate([0.3, 0.3, 0.6, 0.1], [1, 1, 2, 3], 1.0, kernel=kernel)
    assert cal.report["pooled"] == [[1, 2]]
    assert cal.report["kept_default"] == [False, False, False, True]
    assert cal.u[3] == defaults.u[3]
    assert cal.report["counts"] == [2, 1, 1, 0]
    assert any("pooled" in a for a in cal.report["adjustments"])
    with pytest.raises(ValueError, match="outside"):
        uupl.calibrate([2.0], [1], 1.0, kernel=kernel)
    with pytest.raises(ValueError, match="level.* must lie in 1..=4"):
        uupl.calibrate([0.5], [0], 1.0, kernel=kernel)
    with pytest.raises(ValueError, match="f_range"):
        uupl.calibrate([0.5], [1], -1.0, kernel=kernel)
    assert uupl.UncertaintyLevels.design(kernel).report is None
