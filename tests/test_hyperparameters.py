"""The model fits its own kernel: defaults, Matern kernels, user units, the two goals."""

from __future__ import annotations

import math

import numpy as np
import pytest

import uupl

BOX = [[0.0, 1.0], [20.0, 80.0]]


def utility(x: np.ndarray) -> float:
    """A 2-D utility whose second input is in different units from the first."""
    return float(np.sin(5.0 * x[0]) - ((x[1] - 50.0) / 30.0) ** 2)


def answer(m: uupl.PreferenceModel, a: np.ndarray, b: np.ndarray, f=utility) -> None:
    gap = f(a) - f(b)
    level = 1 if abs(gap) > 0.6 else 2 if abs(gap) > 0.3 else 3 if abs(gap) > 0.1 else 4
    if gap >= 0:
        m.add(a, b, level=level)
    else:
        m.add(b, a, level=level)


def session(m: uupl.PreferenceModel, n: int, goal: str = "learn", f=utility) -> None:
    for i in range(n):
        a, b = m.next_query(seed=i, goal=goal)
        answer(m, a, b, f)


def test_the_default_model_is_fitted_ard_in_the_users_box() -> None:
    m = uupl.PreferenceModel(bounds=BOX)
    assert m.hyperparameters == "fit"
    assert isinstance(m.kernel, uupl.RBF)
    ls0 = np.asarray(m.kernel.lengthscale)
    assert ls0.shape == (2,)
    # the prior's centre in box widths: the same in both dimensions
    assert ls0[1] / ls0[0] == pytest.approx(60.0)
    np.testing.assert_array_equal(m.bounds, np.array(BOX))
    assert m.hyperparameter_report is None
    session(m, 20)
    r = m.hyperparameter_report
    assert r is not None and r["starts"] >= 1
    np.testing.assert_allclose(r["lengthscales"], m.kernel.lengthscale)
    np.testing.assert_allclose(r["unit_lengthscales"], r["lengthscales"] / np.array([1.0, 60.0]))
    assert r["log_evidence"] == pytest.approx(m.log_evidence())
    # one sharp answer (level 4): EP is exact, Phi(0) = 1/2; Laplace is far below it
    one = uupl.PreferenceModel(uupl.RBF(lengthscale=0.3), bounds=[[0.0, 1.0]])
    one.add([0.1], [0.9], level=4)
    assert one.log_evidence("ep") == pytest.approx(math.log(0.5), abs=1e-9)
    assert one.log_evidence("laplace") < math.log(0.5) - 0.5  # measured: -1.42
    with pytest.raises(ValueError, match="approximation"):
        m.log_evidence("exact")
    # queries stay inside the box, in its units
    for s in range(5):
        xa, xb = m.next_query(seed=s)
        for x in (xa, xb):
            assert 0.0 <= x[0] <= 1.0 and 20.0 <= x[1] <= 80.0


def test_fitting_does_not_depend_on_the_units() -> None:
    """The same answers in [0, 1]^2 and in BOX give lengthscales scaled by the widths."""
    rng = np.random.default_rng(3)
    unit = uupl.PreferenceModel(bounds=[[0.0, 1.0], [0.0, 1.0]])
    user = uupl.PreferenceModel(bounds=BOX)
    to_user = np.array([1.0, 60.0]), np.array([0.0, 20.0])
    for _ in range(25):
        a, b = rng.random(2), rng.random(2)
        ua, ub = a * to_user[0] + to_user[1], b * to_user[0] + to_user[1]
        gap = utility(ua) - utility(ub)
        level = 1 if abs(gap) > 0.5 else 3
        w, lo = (a, b) if gap >= 0 else (b, a)
        uw, ul = (ua, ub) if gap >= 0 else (ub, ua)
        unit.add(w, lo, level=level)
        user.add(uw, ul, level=level)
    np.testing.assert_allclose(
        np.asarray(user.kernel.lengthscale) / to_user[0],
        unit.kernel.lengthscale,
        rtol=1e-4,
    )
    X = rng.random((50, 2))
    np.testing.assert_allclose(
        user.predict_mean(X * to_user[0] + to_user[1]), unit.predict_mean(X), atol=1e-6
    )


def test_matern_kernels_from_python() -> None:
    for nu in (0.5, 1.5, 2.5):
        k = uupl.Matern(nu=nu, lengthscale=2.0)
        assert k.nu == nu and k.lengthscale == 2.0
        r = 0.5
        phi = {
            0.5: math.exp(-r),
            1.5: (1 + math.sqrt(3) * r) * math.exp(-math.sqrt(3) * r),
            2.5: (1 + math.sqrt(5) * r + 5 * r * r / 3) * math.exp(-math.sqrt(5) * r),
        }[nu]
        assert float(k([[0.0]], [[1.0]])[0, 0]) == pytest.approx(phi, rel=1e-14)
        m = uupl.PreferenceModel(uupl.Matern(nu=nu), bounds=BOX, hyperparameters="fit")
        session(m, 12)
        assert isinstance(m.kernel, uupl.Matern) and m.kernel.nu == nu
        restored = uupl.PreferenceModel.from_json(m.to_json())
        assert restored.kernel == m.kernel
        assert restored.to_json() == m.to_json()
    ard = uupl.Matern(nu=1.5, lengthscale=[1.0, 3.0])
    np.testing.assert_array_equal(ard.lengthscale, [1.0, 3.0])
    with pytest.raises(ValueError, match="nu"):
        uupl.Matern(nu=1.0)
    with pytest.raises(ValueError, match="lengthscale must be positive"):
        uupl.Matern(lengthscale=-1.0)
    with pytest.raises(ValueError, match="no lengthscale yet"):
        uupl.Matern()([[0.0]], [[1.0]])
    assert uupl.Matern().lengthscale is None
    assert "lengthscale=None" in repr(uupl.RBF())


def test_given_widths_stay_fixed_unless_asked() -> None:
    m = uupl.PreferenceModel(uupl.RBF(lengthscale=[0.3, 15.0]), bounds=BOX)
    assert m.hyperparameters == "fixed"
    session(m, 8)
    np.testing.assert_array_equal(m.kernel.lengthscale, [0.3, 15.0])
    assert m.hyperparameter_report is None
    before = m.to_json()
    report = m.fit_hyperparameters()
    assert report["converged"] in (True, False) and report["iterations"] >= 1
    assert m.to_json() != before
    m.hyperparameters = 5
    assert m.hyperparameters == 5
    m.hyperparameters = "fit"
    assert m.hyperparameters == "fit"


def test_queries_hedge_over_the_prior_spread_of_the_lengthscales() -> None:
    m = uupl.PreferenceModel(bounds=BOX)
    factors, weights = m.acquisition_hypotheses()
    np.testing.assert_array_equal(factors, [1.0])  # no answers yet
    session(m, 12)
    factors, weights = m.acquisition_hypotheses()
    t = np.array([-1.0, 0.0, 1.0])
    # the fit and two shorter hypotheses: the spread is centred one sd below the fit
    np.testing.assert_allclose(factors, np.exp(t - 1.0), rtol=1e-12)
    assert factors[-1] == 1.0
    np.testing.assert_array_equal(m.acquisition_hypotheses(goal="learn")[0], factors)
    # asking for the best option hedges around the fit itself
    for goal in ("best", "information_gain"):
        f, w = m.acquisition_hypotheses(goal=goal)
        np.testing.assert_allclose(f, np.exp(t), rtol=1e-12)
        np.testing.assert_array_equal(w, weights)
    with pytest.raises(ValueError, match="goal"):
        m.acquisition_hypotheses(goal="fastest")
    np.testing.assert_allclose(weights, np.exp(-t * t / 2) / np.exp(-t * t / 2).sum(), rtol=1e-12)
    # the evidence's own posterior along the scale is a separate diagnostic
    post_f, post_w = m.lengthscale_hypotheses()
    assert 1.0 in post_f and abs(post_w.sum() - 1.0) < 1e-12
    fixed = uupl.PreferenceModel(uupl.RBF(lengthscale=[0.3, 15.0]), bounds=BOX)
    session(fixed, 3)
    np.testing.assert_array_equal(fixed.acquisition_hypotheses()[0], [1.0])


def test_bad_hyperparameter_arguments() -> None:
    with pytest.raises(ValueError, match="needs bounds"):
        uupl.PreferenceModel()
    with pytest.raises(ValueError, match="needs bounds"):
        uupl.PreferenceModel(uupl.Matern(nu=2.5))
    with pytest.raises(ValueError, match='"fit", "fixed" or an integer'):
        uupl.PreferenceModel(bounds=BOX, hyperparameters="sometimes")
    with pytest.raises(ValueError, match="hyperparameters"):
        uupl.PreferenceModel(bounds=BOX, hyperparameters=0)
    with pytest.raises(TypeError, match="hyperparameters"):
        uupl.PreferenceModel(bounds=BOX, hyperparameters=1.5)
    with pytest.raises(TypeError, match="kernel must be uupl.RBF or uupl.Matern"):
        uupl.PreferenceModel("rbf", bounds=BOX)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="lo = 2.0, hi = 1.0"):
        uupl.PreferenceModel(bounds=[[2.0, 1.0]])
    with pytest.raises(ValueError, match="non-finite|finite"):
        uupl.PreferenceModel(bounds=[[0.0, np.inf]])
    m = uupl.PreferenceModel(bounds=BOX)
    with pytest.raises(ValueError, match="no answers|empty"):
        m.fit_hyperparameters()
    before = m.to_json()
    with pytest.raises(ValueError):
        m.hyperparameters = "never"
    assert m.to_json() == before
    with pytest.raises(ValueError, match="dimension"):
        m.next_query(np.array([[0.0, 1.0]]))


def test_fitted_lengthscales_follow_the_function() -> None:
    """Only x0 matters: its lengthscale (in box widths) comes out shorter than x1's."""
    def f(x: np.ndarray) -> float:
        return float(np.sin(8.0 * x[0]))

    m = uupl.PreferenceModel(bounds=[[0.0, 1.0], [0.0, 1.0]])
    rng = np.random.default_rng(0)
    for _ in range(60):
        answer(m, rng.random(2), rng.random(2), f)
    ls = np.asarray(m.kernel.lengthscale)
    assert ls[0] < 0.5 * ls[1], ls
    assert ls[0] < 0.6, ls


def test_goal_best_asks_near_the_optimum_and_finds_it() -> None:
    m_best = uupl.PreferenceModel(bounds=BOX)
    m_learn = uupl.PreferenceModel(bounds=BOX)
    session(m_best, 25, goal="best")
    session(m_learn, 25, goal="learn")
    grid = np.array([[a, b] for a in np.linspace(0, 1, 41) for b in np.linspace(20, 80, 41)])
    truth = np.array([utility(x) for x in grid])
    regret = {}
    for name, m in (("best", m_best), ("learn", m_learn)):
        pick = grid[int(np.argmax(m.predict_mean(grid)))]
        regret[name] = (truth.max() - utility(pick)) / (truth.max() - truth.min())
    assert regret["best"] <= 0.05, regret
    # the last asked pairs of the "best" session sit near its predicted optimum
    pts = m_best.points[-10:]
    mean = m_best.predict_mean(pts)
    assert mean.max() >= np.quantile(m_best.predict_mean(grid), 0.9)
    # the chosen pair's EUBO, averaged over the lengthscale hypotheses, beats that of
    # random pairs, and best_candidate picks the best of them by it
    xa, xb = m_best.next_query(seed=99, goal="best")
    rng = np.random.default_rng(1)
    low, high = np.array(BOX).T
    XA = low + rng.random((2000, 2)) * (high - low)
    XB = low + rng.random((2000, 2)) * (high - low)
    chosen = averaged_eubo(m_best, xa[None], xb[None])[0]
    random = averaged_eubo(m_best, XA, XB)
    assert chosen >= random.max()
    # best_candidate skips pairs within REPEAT_RADIUS lengthscales of an answered one
    near = near_answered(m_best, XA, XB)
    best = int(np.argmax(np.where(near, -np.inf, random)))
    assert m_best.best_candidate(XA, XB, goal="best") == best


def near_answered(m: uupl.PreferenceModel, XA: np.ndarray, XB: np.ndarray) -> np.ndarray:
    """Whether each pair has both points within ``uupl.REPEAT_RADIUS`` lengthscales of the
    points of an answered pair (either order)."""
    ls = np.asarray(m.kernel.lengthscale)
    P, comps = m.points, m.comparisons

    def close(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        d2 = (((X[:, None, :] - Y[None, :, :]) / ls) ** 2).sum(-1)
        return d2 <= uupl.REPEAT_RADIUS**2

    W, L = P[comps[:, 0]], P[comps[:, 1]]
    same = (close(XA, W) & close(XB, L)) | (close(XA, L) & close(XB, W))
    return same.any(axis=1)


def averaged_eubo(m: uupl.PreferenceModel, XA: np.ndarray, XB: np.ndarray) -> np.ndarray:
    """EUBO averaged over ``m.acquisition_hypotheses(goal="best")`` (around the fit, not
    the learning goal's shorter ones), each on a model with fixed, scaled lengthscales and
    the same answers."""
    factors, weights = m.acquisition_hypotheses(goal="best")
    comps = m.comparisons
    P = m.points
    total = np.zeros(len(XA))
    for f, w in zip(factors, weights, strict=True):
        k = uupl.RBF(lengthscale=np.asarray(m.kernel.lengthscale) * f,
                     variance=m.kernel.variance)
        mk = uupl.PreferenceModel(k, levels=m.levels, bounds=m.bounds, hyperparameters="fixed",
                                  likelihood=m.likelihood)
        mk.add_many(P[comps[:, 0]], P[comps[:, 1]], comps[:, 2])
        total += w * mk.expected_best_utility(XA, XB)
    return total


def test_no_pair_is_asked_twice_in_a_fitted_session() -> None:
    for gmm in (uupl.GmmScaling(), None):
        m = uupl.PreferenceModel(bounds=BOX, gmm=gmm)
        asked = set()
        for i in range(25):
            a, b = m.next_query(seed=0)  # the same seed every time: no help from chance
            key = tuple(sorted([tuple(np.round(a, 12)), tuple(np.round(b, 12))]))
            assert key not in asked, f"pair {key} asked again at query {i}"
            asked.add(key)
            # mostly weak answers: the case that used to repeat
            m.add(a, b, level=4 if i % 3 else 3)


def noisy_item_answers(
    sigma: float, n: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``n`` answers over 30 items of ``[0, 1]``: each at a random level, "a preferred"
    with probability ``Phi(gap / sqrt(u_l**2 + sigma**2))`` under the designed levels."""
    from math import erf

    rng = np.random.default_rng(seed)
    items = np.linspace(0.0, 1.0, 30)[:, None]
    f = np.sin(5.0 * items[:, 0]) + 0.5 * items[:, 0]
    u = np.asarray(uupl.PreferenceModel(bounds=[[0.0, 1.0]], likelihood="probit").levels.u)
    i = rng.integers(0, 30, n)
    j = (i + rng.integers(1, 30, n)) % 30
    levels = rng.integers(1, 5, n)
    scale = np.hypot(u[levels - 1], sigma)
    z = (f[i] - f[j]) / scale
    p = 0.5 * (1.0 + np.vectorize(erf)(z / math.sqrt(2.0)))
    first = rng.uniform(size=n) < p
    winners = np.where(first, i, j)
    losers = np.where(first, j, i)
    return items, f, items[winners], items[losers], levels


def test_answer_noise_is_fitted_for_item_sets_and_stays_zero_in_active_sessions() -> None:
    # the answer noise is the probit's (the graded model's width is its noise)
    items, f, w, lo, lv = noisy_item_answers(0.3, 1500, 0)
    fixed = uupl.PreferenceModel(bounds=[[0.0, 1.0]], hyperparameters="fixed", answer_noise="fixed",
                                 likelihood="probit")
    assert fixed.answer_noise == 0.0
    fixed.add_many(w, lo, lv)
    assert fixed.fit_hyperparameters()["answer_noise"] == 0.0
    # the default ("auto"): 1500 answers over 30 items are many answers over few items
    m = uupl.PreferenceModel(bounds=[[0.0, 1.0]], hyperparameters="fixed", likelihood="probit")
    m.add_many(w, lo, lv)
    report = m.fit_hyperparameters()
    assert report["answer_noise"] == m.answer_noise
    assert 0.1 < m.answer_noise < 0.6, report
    # an active session, where every answer brings new points, keeps the paper's model
    active = uupl.PreferenceModel(bounds=BOX, likelihood="probit")
    session(active, 15)
    assert active.hyperparameter_report is not None
    assert active.answer_noise == 0.0
    # "fit" fits it there too
    forced = uupl.PreferenceModel(bounds=BOX, answer_noise="fit")
    assert forced.likelihood == "probit"
    session(forced, 15)
    assert forced.hyperparameter_report["answer_noise"] == forced.answer_noise
    # reading the contradictions as noise, not as wiggles: the fitted-noise model ranks
    # the items better than the same fit with the noise held at 0
    def rank_r(model: uupl.PreferenceModel) -> float:
        mu = np.asarray(model.predict_mean(items))
        return float(np.corrcoef(np.argsort(np.argsort(mu)), np.argsort(np.argsort(f)))[0, 1])

    assert rank_r(m) > rank_r(fixed), (rank_r(m), rank_r(fixed))
    # the noise survives the model file
    back = uupl.PreferenceModel.from_json(m.to_json())
    assert back.answer_noise == m.answer_noise
    np.testing.assert_array_equal(back.predict_mean(items), m.predict_mean(items))


def test_a_set_answer_noise_reads_every_level_in_quadrature() -> None:
    kernel = uupl.RBF(lengthscale=0.3)
    base = uupl.PreferenceModel(kernel, hyperparameters="fixed")
    u = np.asarray(base.levels.u)
    same = uupl.PreferenceModel(
        kernel, levels=uupl.UncertaintyLevels(np.hypot(u, 0.2)), hyperparameters="fixed"
    )
    noisy = uupl.PreferenceModel(kernel, hyperparameters="fixed", answer_noise=0.2)
    _, _, w, lo, lv = noisy_item_answers(0.2, 200, 1)
    for m in (same, noisy, base):
        m.add_many(w, lo, lv)
    x = np.linspace(0, 1, 7)[:, None]
    np.testing.assert_allclose(noisy.predict_mean(x), same.predict_mean(x), atol=1e-9)
    assert not np.allclose(base.predict_mean(x), noisy.predict_mean(x))
    base.answer_noise = 0.2
    np.testing.assert_allclose(base.predict_mean(x), same.predict_mean(x), atol=1e-7)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), 1e7])
def test_bad_answer_noise_raises_and_changes_nothing(bad: float) -> None:
    with pytest.raises(ValueError, match="answer_noise"):
        uupl.PreferenceModel(bounds=[[0.0, 1.0]], answer_noise=bad)
    m = uupl.PreferenceModel(bounds=[[0.0, 1.0]])
    m.add([0.2], [0.8], level=2)
    before = m.to_json()
    with pytest.raises(ValueError, match="answer_noise"):
        m.answer_noise = bad
    assert m.to_json() == before


def test_answer_noise_argument_types() -> None:
    with pytest.raises(ValueError, match="answer_noise"):
        uupl.PreferenceModel(bounds=[[0.0, 1.0]], answer_noise="sometimes")
    assert uupl.PreferenceModel(bounds=[[0.0, 1.0]], answer_noise="auto").answer_noise == 0.0
    with pytest.raises(TypeError, match="answer_noise"):
        uupl.PreferenceModel(bounds=[[0.0, 1.0]], answer_noise=True)
    with pytest.raises(TypeError, match="answer_noise"):
        uupl.PreferenceModel(bounds=[[0.0, 1.0]], answer_noise=[0.1])
    assert uupl.PreferenceModel(bounds=[[0.0, 1.0]], answer_noise="fixed").answer_noise == 0.0
    assert uupl.PreferenceModel(bounds=[[0.0, 1.0]], answer_noise=0.25).answer_noise == 0.25
