"""The answer likelihoods through the bindings: names, ties end to end, errors."""

from __future__ import annotations

import numpy as np
import pytest

import uupl


def _model(**kw: object) -> uupl.PreferenceModel:
    return uupl.PreferenceModel(kernel=uupl.RBF(lengthscale=1.0), **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["probit", "logistic", "ordered_probit", "graded"])
def test_each_likelihood_learns_the_order(name: str) -> None:
    m = _model(likelihood=name)
    assert m.likelihood == name
    rng = np.random.default_rng(0)
    for _ in range(15):
        a, b = rng.uniform(-2, 2, 2), rng.uniform(-2, 2, 2)
        # the person likes x[0]
        win, lose = (a, b) if a[0] > b[0] else (b, a)
        m.add(win, lose, 2)
    mean = m.predict_mean(np.array([[1.5, 0.0], [-1.5, 0.0]]))
    assert mean[0] > mean[1]


def test_ties_round_trip_and_pull_the_gap_together() -> None:
    m = _model(likelihood="ordered_probit", tie_band=0.8)
    assert m.tie_band == 0.8
    a, b = np.array([0.0, 0.0]), np.array([1.0, 0.5])
    m.add(a, b, 1)
    before = np.ptp(m.predict_mean(np.stack([a, b])))
    m.add(a, b, 1, tie=True)
    after = np.ptp(m.predict_mean(np.stack([a, b])))
    assert 0 < after < before
    assert m.ties.tolist() == [False, True]
    m.add_many(np.stack([a, a]), np.stack([b, -b]), np.array([3, 4]), ties=np.array([True, False]))
    assert m.ties.tolist() == [False, True, True, False]
    back = uupl.PreferenceModel.from_json(m.to_json())
    assert back.ties.tolist() == m.ties.tolist()
    assert back.likelihood == "ordered_probit" and back.tie_band == 0.8
    ab = np.stack([a, b])
    np.testing.assert_array_equal(back.predict_mean(ab), m.predict_mean(ab))


def test_bad_likelihoods_and_ties_are_named_errors() -> None:
    with pytest.raises(ValueError, match="unknown likelihood"):
        _model(likelihood="cauchit")
    with pytest.raises(ValueError, match="tie_band"):
        _model(likelihood="probit", tie_band=0.5)
    with pytest.raises(ValueError, match="tie_band"):
        _model(likelihood="ordered_probit", tie_band=-1.0)
    m = _model()
    with pytest.raises(ValueError, match="no preference"):
        m.add([0.0, 0.0], [1.0, 1.0], 2, tie=True)
    assert len(m) == 0
    t = _model(likelihood="ordered_probit")
    with pytest.raises(TypeError, match="booleans"):
        t.add_many(np.zeros((1, 2)), np.ones((1, 2)), np.array([1]), ties=np.array([1]))
    with pytest.raises(ValueError, match="ties"):
        t.add_many(np.zeros((1, 2)), np.ones((1, 2)), np.array([1]), ties=np.array([True, False]))
    assert len(t) == 0


def test_graded_answers_read_the_level_as_the_size_of_the_gap() -> None:
    m = _model(likelihood="graded")
    np.testing.assert_array_equal(m.levels.u, np.ones(4))  # its cuts are in prior sds
    a, b = np.array([0.0, 0.0]), np.array([1.0, 0.5])
    gaps = []
    for level in (1, 2, 3, 4):
        g = _model(likelihood="graded")
        g.add(a, b, level)
        gaps.append(float(np.subtract(*g.predict_mean(np.stack([a, b])))))
    # a more confident answer opens a wider gap, and "very uncertain" stays near a tie
    assert gaps[0] > gaps[1] > gaps[2] > gaps[3] > 0.0
    assert gaps[3] < 0.10 < gaps[1]
    m.add(a, b, 1)
    back = uupl.PreferenceModel.from_json(m.to_json())
    assert back.likelihood == "graded"
    ab = np.stack([a, b])
    np.testing.assert_array_equal(back.predict_mean(ab), m.predict_mean(ab))
    with pytest.raises(ValueError, match="tie_band"):
        _model(likelihood="graded", tie_band=1.0)
    # its noise is its width: a level-scale answer noise is refused, naming the argument
    for noise in ("fit", 0.2):
        with pytest.raises(ValueError, match="answer_noise"):
            _model(likelihood="graded", answer_noise=noise)
    with pytest.raises(ValueError, match="answer_noise"):
        m.answer_noise = 0.2
    assert m.answer_noise == 0.0 and len(m) == 1


def test_graded_answers_refuse_levels_that_are_not_one_common_scale() -> None:
    """Designed or calibrated levels are probit scales: under the graded likelihood they
    would scale each level's interval differently, so that the intervals no longer tile
    the gap. Refused, naming the levels, and the model is left as it was."""
    k = uupl.RBF(lengthscale=1.0)
    designed = uupl.UncertaintyLevels.design(k)
    with pytest.raises(ValueError, match="levels"):
        uupl.PreferenceModel(k, levels=designed, likelihood="graded")
    m = uupl.PreferenceModel(bounds=[[0, 1], [0, 1]])  # the default: graded
    m.add([0.2, 0.3], [0.8, 0.9], 2)
    before = m.to_json()
    with pytest.raises(ValueError, match="levels"):
        m.set_levels(designed)
    assert m.to_json() == before
    m.set_levels(uupl.UncertaintyLevels([0.5, 0.5, 0.5, 0.5]))  # one common scale
    np.testing.assert_array_equal(m.levels.u, np.full(4, 0.5))


def _answers_about(utility: object, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Graded answers about ``utility`` on ``[0, 1]^2``: the level cut from the gap at the
    graded likelihood's own cuts."""
    rng = np.random.default_rng(seed)
    xa, xb = rng.uniform(0, 1, (n, 2)), rng.uniform(0, 1, (n, 2))
    gap = utility(xa) - utility(xb)  # type: ignore[operator]
    level = np.select([abs(gap) >= 0.51, abs(gap) >= 0.305, abs(gap) >= 0.10], [1, 2, 3], 4)
    win = np.where((gap >= 0)[:, None], xa, xb)
    lose = np.where((gap >= 0)[:, None], xb, xa)
    return win, lose, level


def test_graded_answers_fit_the_signal_variance_and_probit_answers_do_not() -> None:
    # under graded answers the cuts fix the scale of f: a utility with twice the gaps
    # gets a larger prior variance; under the probit reading the variance stays 1
    def bowl(scale: float):  # noqa: ANN202 - a test utility
        return lambda x: -scale * np.sum((x - 0.4) ** 2, axis=1) * 4.0

    fitted = []
    for scale in (0.5, 2.0):
        m = uupl.PreferenceModel(bounds=[[0, 1], [0, 1]], likelihood="graded",
                                 hyperparameters="fixed")
        m.add_many(*_answers_about(bowl(scale), 120, 1))
        report = m.fit_hyperparameters()
        assert report["variance"] == m.kernel.variance
        fitted.append(report["variance"])
    assert fitted[1] > 2.0 * fitted[0], fitted
    p = uupl.PreferenceModel(bounds=[[0, 1], [0, 1]], hyperparameters="fixed",
                             likelihood="probit")
    p.add_many(*_answers_about(bowl(2.0), 120, 1))
    assert p.fit_hyperparameters()["variance"] == 1.0 == p.kernel.variance
    # the fitted variance is kept in the model file
    back = uupl.PreferenceModel.from_json(m.to_json())
    assert back.kernel.variance == m.kernel.variance
    # variance="fixed" keeps the kernel's variance under graded answers too
    f = uupl.PreferenceModel(bounds=[[0, 1], [0, 1]], likelihood="graded",
                             hyperparameters="fixed", variance="fixed")
    f.add_many(*_answers_about(bowl(2.0), 120, 1))
    assert f.fit_hyperparameters()["variance"] == 1.0 == f.kernel.variance


def test_bad_variance_settings_are_named_errors() -> None:
    with pytest.raises(ValueError, match="variance"):
        uupl.PreferenceModel(bounds=[[0, 1]], likelihood="graded", variance="fit")
    with pytest.raises(TypeError, match="variance"):
        uupl.PreferenceModel(bounds=[[0, 1]], likelihood="graded", variance=2.0)  # type: ignore[arg-type]


def test_the_default_model_reads_levels_as_gap_sizes_and_anything_probit_keeps_the_probit() -> None:
    box = [[0, 1], [20, 80]]
    default = uupl.PreferenceModel(bounds=box)
    assert default.likelihood == "graded"
    np.testing.assert_array_equal(default.levels.u, np.ones(4))
    assert uupl.PreferenceModel(uupl.Matern(nu=2.5), bounds=box).likelihood == "graded"
    assert uupl.PreferenceModel(bounds=box, answer_noise="fixed").likelihood == "graded"
    # what only the probit reads: its levels, a scale noise, a kernel of a set width
    designed = uupl.UncertaintyLevels.design(uupl.RBF(lengthscale=0.5))
    for model in (
        uupl.PreferenceModel(bounds=box, levels=designed),
        uupl.PreferenceModel(bounds=box, answer_noise="fit"),
        uupl.PreferenceModel(bounds=box, answer_noise=0.2),
        uupl.PreferenceModel(uupl.RBF(lengthscale=0.5)),
        uupl.PreferenceModel(uupl.RBF(lengthscale=0.5), bounds=box),
    ):
        assert model.likelihood == "probit", model
    probit = uupl.PreferenceModel(bounds=box, likelihood="probit")
    assert probit.likelihood == "probit"
    assert not np.allclose(probit.levels.u, 1.0)
    # a tie band still needs the ordered probit, by name
    with pytest.raises(ValueError, match="tie band"):
        uupl.PreferenceModel(bounds=box, tie_band=1.0)
    assert uupl.PreferenceModel(bounds=box, likelihood="ordered_probit",
                                tie_band=1.0).likelihood == "ordered_probit"
