"""The model through the Python boundary: test vectors, dense formulas, invariances."""

from __future__ import annotations

import numpy as np
import pytest

import uupl


def _case_model(case: dict) -> uupl.PreferenceModel:
    k = uupl.RBF(gamma=case["kernel"]["gamma"], variance=case["kernel"]["variance"])
    # the vectors' GMM is the paper's, in feature units (width s, weights w); ours is in
    # lengthscales: exactly the same G with width s / l and weights w / l^d
    ell = (2.0 * case["kernel"]["gamma"]) ** -0.5
    ld = ell ** len(case["winners"][0])
    gmm = uupl.GmmScaling([w / ld for w in case["gmm"]["weights_by_level"]],
                          case["gmm"]["width"] / ell)
    m = uupl.PreferenceModel(k, levels=uupl.UncertaintyLevels(case["scales"]), gmm=gmm,
                             acquisition_u=case["information_gain"]["u"])
    m.add_many(np.array(case["winners"]), np.array(case["losers"]), np.array(case["levels"]))
    return m


def test_shared_vectors(vectors: dict) -> None:
    for case in vectors["cases"]:
        m = _case_model(case)
        np.testing.assert_array_equal(m.points, np.array(case["unique_points"]))
        np.testing.assert_allclose(m.latent_mode, case["latent_mode"], rtol=1e-9, atol=1e-10)
        X = np.array(case["test_points"])
        mean, cov = m.predict_cov(X, unified=False)
        np.testing.assert_allclose(mean, case["mean"], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(cov, case["cov"], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(m.gmm_factor(X), case["gmm"]["G"], rtol=1e-12)
        _, ucov = m.predict_cov(X)
        np.testing.assert_allclose(ucov, case["gmm"]["unified_cov"], rtol=1e-9, atol=1e-10)
        _, var = m.predict(X)
        np.testing.assert_allclose(var, np.diag(ucov), rtol=1e-12)
        pairs = np.array(case["information_gain"]["pairs"])
        ig = m.information_gain(X[pairs[:, 0]], X[pairs[:, 1]])
        np.testing.assert_allclose(ig, case["information_gain"]["values"], rtol=1e-9, atol=1e-12)


def test_dense_textbook_formulas(trained: uupl.PreferenceModel) -> None:
    """mode: f = K A^T r; covariance: K_t - k^T (I + W K)^{-1} W k, in plain numpy."""
    from math import erf, exp, pi, sqrt

    m = trained
    P, C = m.points, m.comparisons
    u = m.levels.u[C[:, 2] - 1]
    K = m.kernel(P, P)
    A = np.zeros((len(C), len(P)))
    A[np.arange(len(C)), C[:, 0]] += 1 / u
    A[np.arange(len(C)), C[:, 1]] -= 1 / u
    f = m.latent_mode
    z = A @ f
    pdf = np.array([exp(-0.5 * t * t) / sqrt(2 * pi) for t in z])
    cdf = np.array([0.5 * (1 + erf(t / sqrt(2))) for t in z])
    r = pdf / cdf
    np.testing.assert_allclose(f, K @ A.T @ r, atol=1e-9)
    W = A.T @ np.diag(r * (z + r)) @ A
    X = np.random.default_rng(1).uniform(-3, 3, size=(6, 2))
    kt = m.kernel(P, X)
    cov = m.kernel(X, X) - kt.T @ np.linalg.solve(np.eye(len(P)) + W @ K, W @ kt)
    mean_d = kt.T @ A.T @ r
    mean, cov_u = m.predict_cov(X, unified=False)
    np.testing.assert_allclose(mean, mean_d, atol=1e-10)
    np.testing.assert_allclose(cov_u, cov, atol=1e-10)


def test_prior_before_any_answer(kernel: uupl.RBF) -> None:
    m = uupl.PreferenceModel(kernel)
    mean, var = m.predict(np.zeros((3, 2)))
    np.testing.assert_array_equal(mean, 0.0)
    np.testing.assert_array_equal(var, 1.0)
    assert len(m) == 0 and m.dim is None
    assert m.points.shape == (0, 0) and m.comparisons.shape == (0, 3)


def test_repeated_points_share_an_index(kernel: uupl.RBF) -> None:
    m = uupl.PreferenceModel(kernel)
    m.add([0.0, 0.0], [1.0, 0.0], level=1)
    m.add([1.0, 0.0], [0.0, 2.0], level=3)
    m.add([-0.0, 0.0], [0.0, 2.0], level=2)  # -0.0 is the same point as 0.0
    assert m.points.shape == (3, 2)
    np.testing.assert_array_equal(m.comparisons, [[0, 1, 1], [1, 2, 3], [0, 2, 2]])


def test_order_invariance(trained: uupl.PreferenceModel, kernel: uupl.RBF) -> None:
    P, C = trained.points, trained.comparisons
    rev = uupl.PreferenceModel(kernel)
    rev.add_many(P[C[::-1, 0]], P[C[::-1, 1]], C[::-1, 2])
    X = np.random.default_rng(2).uniform(-3, 3, size=(20, 2))
    for a, b in zip(trained.predict(X), rev.predict(X), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-10)


def test_predict_pair_and_gmm_switch(trained: uupl.PreferenceModel, kernel: uupl.RBF) -> None:
    xa, xb = np.array([0.5, 0.5]), np.array([-1.0, 2.0])
    mu, cov = trained.predict_pair(xa, xb)
    mean, full = trained.predict_cov(np.stack([xa, xb]))
    np.testing.assert_allclose(mu, mean)
    np.testing.assert_allclose(cov, full)
    assert cov.shape == (2, 2) and cov[0, 1] == pytest.approx(cov[1, 0])
    _, raw = trained.predict(np.stack([xa, xb]), unified=False)
    g = trained.gmm_factor(np.stack([xa, xb]))
    np.testing.assert_allclose(np.diag(cov), raw / g**2, rtol=1e-12)
    plain = uupl.PreferenceModel(kernel, gmm=None)
    assert plain.gmm is None


def test_next_query_box_and_candidates(trained: uupl.PreferenceModel) -> None:
    bounds = np.array([[-3.0, 3.0], [-3.0, 3.0]])
    xa, xb = trained.next_query(bounds, seed=3)
    assert xa.shape == (2,) and np.all(np.abs(np.concatenate([xa, xb])) <= 3.0)
    again = trained.next_query(bounds, seed=3)
    np.testing.assert_array_equal(xa, again[0])
    rng = np.random.default_rng(4)
    XA, XB = rng.uniform(-3, 3, (500, 2)), rng.uniform(-3, 3, (500, 2))
    ig = trained.information_gain(XA, XB)
    best = ig.max()
    ca, cb = trained.next_query(candidates=(XA, XB), goal="information_gain")
    i = trained.best_candidate(XA, XB, goal="information_gain")
    assert ig[i] == best
    np.testing.assert_array_equal(ca, XA[i])
    ia, ib = trained.next_query(bounds, seed=3, goal="information_gain")
    box_ig = trained.information_gain(ia[None], ib[None])[0]
    assert box_ig >= best
    # the default goal ("learn") among candidates: the argmax of the expected variance
    # reduction at the candidates' own points (100 pairs: all 200 are references)
    XA, XB = XA[:100], XB[:100]
    vr = trained.expected_variance_reduction(XA, XB, np.vstack([XA, XB]))
    assert np.all((vr >= 0.0) & (vr <= 1.0))
    j = trained.best_candidate(XA, XB)
    assert vr[j] == pytest.approx(vr.max(), rel=1e-12)
    np.testing.assert_array_equal(trained.next_query(candidates=(XA, XB))[0], XA[j])
    # the information about the same points is another measure, in bits, not a share
    pi = trained.predictive_information(XA, XB, np.vstack([XA, XB]))
    assert pi.shape == vr.shape and np.all(pi >= 0.0)
    assert not np.allclose(pi, vr)


def test_set_levels_and_fit_report(trained: uupl.PreferenceModel, kernel: uupl.RBF) -> None:
    before = trained.predict_mean(np.zeros((1, 2)))
    trained.set_levels(uupl.UncertaintyLevels.design(kernel, branch="decreasing"))
    after = trained.predict_mean(np.zeros((1, 2)))
    assert not np.allclose(before, after)
    rep = trained.fit_report
    assert rep["converged"] and rep["residual"] <= 1e-10 and rep["iterations"] >= 1


def test_one_dimensional_inputs(kernel: uupl.RBF) -> None:
    m = uupl.PreferenceModel(kernel)
    m.add(19.0, 10.0, level=1)
    m.add([19.0], [26.0], level=2)
    mean, var = m.predict(np.arange(10.0, 27.0))
    assert mean.shape == (17,) and np.argmax(mean) == 9
    xa, xb = m.next_query([[10.0, 26.0]], seed=0)
    assert xa.shape == (1,)


def test_gil_released_for_threads(trained: uupl.PreferenceModel) -> None:
    from concurrent.futures import ThreadPoolExecutor

    X = np.random.default_rng(5).uniform(-3, 3, size=(2000, 2))
    want = trained.predict(X)
    with ThreadPoolExecutor(4) as ex:
        outs = list(ex.map(lambda _: trained.predict(X), range(8)))
    for got in outs:
        np.testing.assert_array_equal(got[0], want[0])
