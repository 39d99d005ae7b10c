//! The Laplace posterior against independent computations: the shared dense-numpy test
//! vectors (which agree with BoTorch's PairwiseGP where the models coincide), dense
//! textbook formulas evaluated here with faer, and invariances.

mod common;

use common::*;
use faer::linalg::solvers::DenseSolveCore;
use faer::Mat;
use serde_json::Value;
use uupl_core::{
    normal, GmmScaling, Kernel, Level, Points, PreferenceModel, Rbf, UncertaintyLevels, UuplError,
};

fn vectors() -> Value {
    serde_json::from_str(include_str!("data/laplace_vectors.json")).unwrap()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().unwrap().iter().map(f64s).collect()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

#[test]
fn matches_shared_test_vectors() {
    let data = vectors();
    for (ci, case) in data["cases"].as_array().unwrap().iter().enumerate() {
        let kern = &case["kernel"];
        let k = Rbf::from_gamma(kern["gamma"].as_f64().unwrap())
            .unwrap()
            .with_variance(kern["variance"].as_f64().unwrap())
            .unwrap();
        let s = f64s(&case["scales"]);
        let levels = UncertaintyLevels::new([s[0], s[1], s[2], s[3]]).unwrap();
        let gm = &case["gmm"];
        let w = f64s(&gm["weights_by_level"]);
        let winners = rows(&case["winners"]);
        let losers = rows(&case["losers"]);
        let d = winners[0].len();
        // the test vectors' GMM is the paper's, in feature units (width s, weights w); ours
        // is in lengthscales: the same G exactly with width s / l and weights w / l^d
        let l = (2.0 * kern["gamma"].as_f64().unwrap()).powf(-0.5);
        let ld = l.powi(d as i32);
        let gmm = GmmScaling::new(
            [w[0] / ld, w[1] / ld, w[2] / ld, w[3] / ld],
            gm["width"].as_f64().unwrap() / l,
        )
        .unwrap();
        let lv: Vec<Level> = case["levels"]
            .as_array()
            .unwrap()
            .iter()
            .map(|l| Level::from_number(l.as_i64().unwrap()).unwrap())
            .collect();
        let mut m = PreferenceModel::new(k, levels).with_gmm(Some(gmm)).unwrap();
        let (wf, lf) = (points(&winners), points(&losers));
        m.add_many(pts(&wf, d), pts(&lf, d), &lv).unwrap();

        let up = points(&rows(&case["unique_points"]));
        assert_eq!(
            m.points().as_slice(),
            up.as_slice(),
            "case {ci}: unique points and their order"
        );
        let mode = m.latent_mode().unwrap();
        for (a, b) in mode.iter().zip(f64s(&case["latent_mode"])) {
            assert!(close(*a, b, 1e-9), "case {ci}: mode {a} vs {b}");
        }
        let tp = points(&rows(&case["test_points"]));
        let (mean, cov) = m.predict_cov(pts(&tp, d), false).unwrap();
        for (a, b) in mean.iter().zip(f64s(&case["mean"])) {
            assert!(close(*a, b, 1e-9), "case {ci}: mean {a} vs {b}");
        }
        let want_cov = points(&rows(&case["cov"]));
        for (a, b) in cov.iter().zip(&want_cov) {
            assert!(close(*a, *b, 1e-9), "case {ci}: cov {a} vs {b}");
        }
        let g = m.gmm_factor(pts(&tp, d)).unwrap();
        for (a, b) in g.iter().zip(f64s(&gm["G"])) {
            assert!(close(*a, b, 1e-12), "case {ci}: G {a} vs {b}");
        }
        let (_, ucov) = m.predict_cov(pts(&tp, d), true).unwrap();
        for (a, b) in ucov.iter().zip(points(&rows(&gm["unified_cov"]))) {
            assert!(close(*a, b, 1e-9), "case {ci}: unified cov {a} vs {b}");
        }
        // unified variances from the batch path agree with the covariance path
        let p = m.predict(pts(&tp, d)).unwrap();
        let uv = p.unified_variance();
        let n = tp.len() / d;
        for i in 0..n {
            assert!(close(uv[i], ucov[i * n + i], 1e-12));
        }
        let ig_case = &case["information_gain"];
        m.set_acquisition(uupl_core::AcquisitionScale::Fixed(
            ig_case["u"].as_f64().unwrap(),
        ))
        .unwrap();
        let pairs: Vec<(usize, usize)> = ig_case["pairs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                (
                    p[0].as_u64().unwrap() as usize,
                    p[1].as_u64().unwrap() as usize,
                )
            })
            .collect();
        let xa: Vec<f64> = pairs
            .iter()
            .flat_map(|&(i, _)| tp[i * d..(i + 1) * d].to_vec())
            .collect();
        let xb: Vec<f64> = pairs
            .iter()
            .flat_map(|&(_, j)| tp[j * d..(j + 1) * d].to_vec())
            .collect();
        let ig = m.information_gain(pts(&xa, d), pts(&xb, d)).unwrap();
        for (a, b) in ig.iter().zip(f64s(&ig_case["values"])) {
            assert!(close(*a, b, 1e-9), "case {ci}: IG {a} vs {b}");
        }
    }
}

#[test]
fn gap_curves_match_shared_vectors() {
    let data = vectors();
    for curve in data["delta_f_lap_curves"].as_array().unwrap() {
        let k12 = curve["k12"].as_f64().unwrap();
        let v = curve["variance"].as_f64().unwrap();
        for (u, want) in f64s(&curve["u"]).into_iter().zip(f64s(&curve["delta_f"])) {
            let got = uupl_core::delta_f_lap(u, k12, v).unwrap();
            assert!(close(got, want, 1e-8), "k12 {k12}, u {u}: {got} vs {want}");
        }
    }
}

#[test]
fn gap_curve_equals_full_model_on_two_points() {
    let k = Rbf::from_gamma(0.5).unwrap();
    for u in [0.01, 0.2, 0.9, 4.0, 60.0] {
        let mut m = PreferenceModel::new(k.clone(), UncertaintyLevels::constant(u).unwrap());
        m.add(&[0.0], &[1.3], Level::Confident).unwrap();
        let f = m.latent_mode().unwrap();
        let want = uupl_core::delta_f_lap(u, (-0.5f64 * 1.69).exp(), 1.0).unwrap();
        assert!(
            close(f[0] - f[1], want, 1e-10),
            "u = {u}: {} vs {want}",
            f[0] - f[1]
        );
    }
}

/// `f = K A^T r(A f)` at the mode, with many repeated points.
#[test]
fn mode_is_stationary_with_repeated_points() {
    let levels = UncertaintyLevels::new([0.2, 0.5, 1.0, 3.0]).unwrap();
    for seed in 0..6 {
        let (m, _) = random_model(seed, 2, 60, 12, levels, 0.7);
        assert!(m.points().len() <= 12);
        let dn = dense(&m);
        let f = Mat::from_fn(m.points().len(), 1, |i, _| m.latent_mode().unwrap()[i]);
        let z = &dn.a * &f;
        let r = Mat::from_fn(z.nrows(), 1, |c, _| normal::inv_mills(z[(c, 0)]));
        let rhs = &dn.k * dn.a.transpose() * &r;
        for i in 0..f.nrows() {
            assert!(
                (f[(i, 0)] - rhs[(i, 0)]).abs() < 1e-9,
                "seed {seed}: f {} vs K A^T r {}",
                f[(i, 0)],
                rhs[(i, 0)]
            );
        }
        assert!(m.fit_report().converged);
    }
}

/// Mean and covariance against the textbook `mu = k^T K^{-1} f`-free form
/// `mu = k^T A^T r` and `Sigma = K_t - k^T (I + W K)^{-1} W k` with a dense LU solve.
#[test]
fn prediction_equals_dense_textbook_formulas() {
    let levels = UncertaintyLevels::new([0.3, 0.6, 1.2, 2.5]).unwrap();
    for seed in 10..14 {
        let (m, _) = random_model(seed, 2, 15, 9, levels, 0.5);
        let dn = dense(&m);
        let mm = dn.k.nrows();
        let f = Mat::from_fn(mm, 1, |i, _| m.latent_mode().unwrap()[i]);
        let z = &dn.a * &f;
        let dz = Mat::from_fn(z.nrows(), z.nrows(), |i, j| {
            if i == j {
                normal::inv_mills_and_curvature(z[(i, 0)]).1
            } else {
                0.0
            }
        });
        let r = Mat::from_fn(z.nrows(), 1, |c, _| normal::inv_mills(z[(c, 0)]));
        let w = dn.a.transpose() * &dz * &dn.a;
        let iwk = Mat::<f64>::identity(mm, mm) + &w * &dn.k;
        let lu = iwk.partial_piv_lu();
        let mut rs = rng(seed);
        let test: Vec<f64> = (0..10)
            .map(|_| rand::Rng::random_range(&mut rs, -2.5..2.5))
            .collect();
        let n = 5;
        let kt = Mat::from_fn(mm, n, |i, j| {
            m.kernel().eval(m.points().row(i), &test[2 * j..2 * j + 2])
        });
        let mean_dense = kt.transpose() * dn.a.transpose() * &r;
        let inner = lu.inverse() * &w * &kt;
        let red = kt.transpose() * inner;
        let (mean, cov) = m
            .predict_cov(Points::new(&test, 2).unwrap(), false)
            .unwrap();
        for i in 0..n {
            assert!((mean[i] - mean_dense[(i, 0)]).abs() < 1e-10);
            for j in 0..n {
                let want = m
                    .kernel()
                    .eval(&test[2 * i..2 * i + 2], &test[2 * j..2 * j + 2])
                    - red[(i, j)];
                assert!(
                    (cov[i * n + j] - want).abs() < 1e-10,
                    "cov {i},{j}: {} vs {want}",
                    cov[i * n + j]
                );
            }
        }
    }
}

#[test]
fn repeated_point_reuses_index_and_order_does_not_matter() {
    let levels = UncertaintyLevels::new([0.3, 0.6, 1.2, 2.5]).unwrap();
    let (m, comps) = random_model(21, 3, 25, 10, levels, 0.4);
    // adding a comparison between two already-known points changes only the comparisons
    let mut m2 = m.clone();
    let (a, b, _) = &comps[0];
    m2.add(b, a, Level::Uncertain).unwrap();
    assert_eq!(m2.points().as_slice(), m.points().as_slice());
    assert_eq!(m2.comparisons().len(), m.comparisons().len() + 1);
    // reversed order of the same answers: same predictions
    let mut rev = PreferenceModel::new(Rbf::from_gamma(0.4).unwrap(), levels);
    for (a, b, l) in comps.iter().rev() {
        rev.add(a, b, *l).unwrap();
    }
    let mut rs = rng(5);
    let x: Vec<f64> = (0..60)
        .map(|_| rand::Rng::random_range(&mut rs, -2.0..2.0))
        .collect();
    let (p, q) = (
        m.predict(pts(&x, 3)).unwrap(),
        rev.predict(pts(&x, 3)).unwrap(),
    );
    for i in 0..20 {
        assert!((p.mean[i] - q.mean[i]).abs() < 1e-10);
        assert!((p.variance[i] - q.variance[i]).abs() < 1e-10);
        assert!((p.g[i] - q.g[i]).abs() < 1e-12);
    }
    // a batch add equals one-by-one adds
    let flat_w: Vec<f64> = comps.iter().flat_map(|c| c.0.clone()).collect();
    let flat_l: Vec<f64> = comps.iter().flat_map(|c| c.1.clone()).collect();
    let lv: Vec<Level> = comps.iter().map(|c| c.2).collect();
    let mut batch = PreferenceModel::new(Rbf::from_gamma(0.4).unwrap(), levels);
    batch
        .add_many(pts(&flat_w, 3), pts(&flat_l, 3), &lv)
        .unwrap();
    let pb = batch.predict(pts(&x, 3)).unwrap();
    for i in 0..20 {
        assert!((p.mean[i] - pb.mean[i]).abs() < 1e-10);
    }
}

#[test]
fn nineteen_degrees_seventeen_times() {
    // Sec. IV-A: 19 C compared with every integer temperature 10..26 -- the paper's
    // 2N x 2N kernel matrix is singular here; the unique-point form needs no jitter.
    let k = Rbf::from_gamma(0.05).unwrap();
    let mut m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap());
    for t in 10..=26 {
        if t == 19 {
            continue;
        }
        let level = if (t - 19i32).abs() > 4 {
            Level::VeryConfident
        } else {
            Level::Uncertain
        };
        m.add(&[19.0], &[t as f64], level).unwrap();
    }
    assert_eq!(m.points().len(), 17);
    let x: Vec<f64> = (0..=32).map(|i| 10.0 + 0.5 * i as f64).collect();
    let p = m.predict(Points::new(&x, 1).unwrap()).unwrap();
    let uv = p.unified_variance();
    let i19 = 18;
    assert_eq!(x[i19], 19.0);
    for (i, v) in uv.iter().enumerate() {
        assert!(
            *v >= uv[i19] - 1e-15,
            "variance at {} below the one at 19 C",
            x[i]
        );
    }
    assert!(m.fit_report().converged);
}

#[test]
fn empty_model_predicts_the_prior() {
    let k = Rbf::from_gamma(0.5).unwrap().with_variance(2.0).unwrap();
    let m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap());
    let p = m
        .predict(Points::new(&[0.0, 1.0, 5.0, -3.0], 2).unwrap())
        .unwrap();
    assert_eq!(p.mean, vec![0.0, 0.0]);
    assert_eq!(p.variance, vec![2.0, 2.0]);
    assert_eq!(p.g, vec![1.0, 1.0]);
    assert!(m.latent_mode().unwrap().is_empty());
}

#[test]
fn bad_input_is_rejected_without_changing_the_model() {
    let k = Rbf::from_gamma(0.5).unwrap();
    let mut m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap());
    m.add(&[0.0, 0.0], &[1.0, 1.0], Level::Confident).unwrap();
    let before = m.to_json();
    assert!(matches!(
        m.add(&[f64::NAN, 0.0], &[1.0, 0.0], Level::Confident),
        Err(UuplError::NonFinite { what: "winner", .. })
    ));
    assert!(matches!(
        m.add(&[0.0, 0.0], &[f64::INFINITY, 0.0], Level::Confident),
        Err(UuplError::NonFinite { what: "loser", .. })
    ));
    assert!(matches!(
        m.add(&[0.0], &[1.0], Level::Confident),
        Err(UuplError::DimensionMismatch {
            expected: 2,
            got: 1,
            ..
        })
    ));
    assert!(matches!(
        m.add(&[0.5, 0.5], &[0.5, 0.5], Level::Confident),
        Err(UuplError::SelfComparison { index: 0 })
    ));
    assert!(matches!(
        m.add(&[], &[], Level::Confident),
        Err(UuplError::Empty { .. })
    ));
    // a batch with one bad row adds nothing
    let w = [0.0, 1.0, 2.0, 2.0];
    let l = [1.0, 1.0, 2.0, 2.0];
    assert!(matches!(
        m.add_many(
            pts(&w, 2),
            pts(&l, 2),
            &[Level::Confident, Level::Uncertain]
        ),
        Err(UuplError::SelfComparison { index: 1 })
    ));
    assert!(m
        .add_many(pts(&w, 2), pts(&l, 2), &[Level::Confident])
        .is_err());
    assert_eq!(m.to_json(), before);
    assert!(matches!(
        m.predict(pts(&[0.0, 1.0, 2.0], 3)),
        Err(UuplError::DimensionMismatch { .. })
    ));
    assert!(matches!(
        m.next_query(&[(0.0, 1.0), (1.0, 1.0)], 0),
        Err(UuplError::InvalidBounds { dim: 1, .. })
    ));
    assert!(matches!(
        m.next_query(&[(0.0, 1.0), (f64::NAN, 1.0)], 0),
        Err(UuplError::InvalidBounds { dim: 1, .. })
    ));
    // finite ends, infinite width: sampling in it would overflow
    assert!(matches!(
        m.next_query(&[(0.0, 1.0), (-1e308, 1e308)], 0),
        Err(UuplError::InvalidBounds { dim: 1, .. })
    ));
    assert!(matches!(
        m.next_query(&[(0.0, 1.0)], 0),
        Err(UuplError::DimensionMismatch { .. })
    ));
    assert!(matches!(m.next_query(&[], 0), Err(UuplError::Empty { .. })));
}

#[test]
fn newton_failure_is_reported_and_changes_nothing() {
    let k = Rbf::from_gamma(0.5).unwrap();
    let mut m = PreferenceModel::new(
        k.clone(),
        UncertaintyLevels::new([0.05, 0.1, 0.2, 0.4]).unwrap(),
    );
    m.set_newton(uupl_core::NewtonOptions {
        tolerance: 1e-12,
        max_iterations: 1,
        ..Default::default()
    })
    .unwrap();
    let w = [0.0, 1.0, 2.0, 3.0];
    let l = [1.0, 2.0, 3.0, 4.0];
    let before = m.to_json();
    let err = m
        .add_many(pts(&w, 1), pts(&l, 1), &[Level::VeryConfident; 4])
        .unwrap_err();
    match err {
        UuplError::NotConverged {
            iterations,
            residual,
            ..
        } => {
            assert_eq!(iterations, 1);
            assert!(residual > 1e-12);
        }
        e => panic!("unexpected {e:?}"),
    }
    assert_eq!(m.len(), 0, "a failed add records nothing");
    assert_eq!(m.to_json(), before, "a failed add changes nothing");
    m.set_newton(uupl_core::NewtonOptions::default()).unwrap();
    let rep = m
        .add_many(pts(&w, 1), pts(&l, 1), &[Level::VeryConfident; 4])
        .unwrap();
    assert!(rep.converged);
    assert_eq!(m.len(), 4);
    assert!(m.predict(pts(&[0.5], 1)).is_ok());
}

#[test]
fn far_tail_answers_converge() {
    // a very confident answer contradicting many earlier ones puts z near -40 and below
    let k = Rbf::from_gamma(0.5).unwrap();
    let mut m = PreferenceModel::new(k, UncertaintyLevels::new([0.001, 0.01, 0.1, 1.0]).unwrap());
    for _ in 0..5 {
        m.add(&[0.0], &[0.2], Level::VeryConfident).unwrap();
    }
    let rep = m.add(&[0.2], &[0.0], Level::VeryConfident).unwrap();
    assert!(rep.converged && rep.residual <= 1e-10);
    assert!(m.latent_mode().unwrap().iter().all(|v| v.is_finite()));
}

/// Numerically hard inputs: near-duplicate points, a nearly singular kernel (tiny gamma:
/// K is almost all ones), an almost diagonal one (huge gamma), the same answer many
/// times, and extreme scales. The fit must converge and stay finite and stationary.
#[test]
fn hard_numerics_stay_finite_and_stationary() {
    let cases: Vec<(f64, [f64; 4], Vec<Answer>)> = vec![
        // near-duplicates 1e-13 apart, both compared with a third point
        (
            0.5,
            [0.3, 0.6, 1.2, 2.5],
            vec![
                (vec![0.0, 0.0], vec![1.0, 1.0], Level::VeryConfident),
                (vec![1e-13, 0.0], vec![1.0, 1.0], Level::Confident),
                (vec![1.0, 1.0], vec![1e-13, 0.0], Level::VeryUncertain),
            ],
        ),
        // gamma 1e-10: every kernel entry ~ 1, K is numerically rank one
        (
            1e-10,
            [0.3, 0.6, 1.2, 2.5],
            (0..10)
                .map(|i| (vec![i as f64], vec![i as f64 + 0.5], Level::Confident))
                .collect(),
        ),
        // gamma 1e6: K ~ identity
        (
            1e6,
            [0.3, 0.6, 1.2, 2.5],
            (0..10)
                .map(|i| (vec![i as f64], vec![i as f64 + 0.5], Level::Uncertain))
                .collect(),
        ),
        // the same answer 60 times
        (
            0.5,
            [0.3, 0.6, 1.2, 2.5],
            (0..60)
                .map(|_| (vec![0.0], vec![1.0], Level::VeryConfident))
                .collect(),
        ),
        // extreme scales: the edges of the accurate range, 1e-3 and 1e6
        (
            0.5,
            [1e-3, 3e-3, 1e3, 1e6],
            (0..12)
                .map(|i| {
                    (
                        vec![0.3 * i as f64],
                        vec![0.3 * i as f64 + 0.1],
                        Level::from_number(1 + i % 4).unwrap(),
                    )
                })
                .collect(),
        ),
    ];
    for (ci, (gamma, u, answers)) in cases.into_iter().enumerate() {
        let k = Rbf::from_gamma(gamma).unwrap();
        let mut m = PreferenceModel::new(k, UncertaintyLevels::new(u).unwrap());
        for (a, b, l) in &answers {
            let rep = m.add(a, b, *l).unwrap_or_else(|e| panic!("case {ci}: {e}"));
            assert!(rep.converged, "case {ci}");
        }
        let f = m.latent_mode().unwrap();
        assert!(f.iter().all(|v| v.is_finite()), "case {ci}: {f:?}");
        // stationarity f = K A^T r, checked densely: the fixed-point residual is K times
        // the gradient, so it is compared with the largest absolute row sum of K A^T (60
        // identical answers add up); the fits end far below their 1e-6 decrement bound
        let dn = dense(&m);
        let fm = Mat::from_fn(f.len(), 1, |i, _| f[i]);
        let z = &dn.a * &fm;
        let r = Mat::from_fn(z.nrows(), 1, |c, _| normal::inv_mills(z[(c, 0)]));
        let kat = &dn.k * dn.a.transpose();
        let rhs = &kat * &r;
        let norm = (0..kat.nrows())
            .map(|i| (0..kat.ncols()).map(|j| kat[(i, j)].abs()).sum::<f64>())
            .fold(0.0, f64::max);
        let bound = 1e-10 * (1.0 + norm);
        for i in 0..f.len() {
            assert!(
                (f[i] - rhs[(i, 0)]).abs() <= bound,
                "case {ci}: f {} vs {} (bound {bound:e})",
                f[i],
                rhs[(i, 0)]
            );
        }
        let d = m.dim().unwrap();
        let x: Vec<f64> = (0..5 * d).map(|i| 0.37 * i as f64).collect();
        let p = m.predict(Points::new(&x, d).unwrap()).unwrap();
        assert!(
            p.mean.iter().chain(&p.variance).all(|v| v.is_finite()),
            "case {ci}"
        );
        assert!(
            p.variance.iter().all(|v| (0.0..=1.0 + 1e-12).contains(v)),
            "case {ci}: {:?}",
            p.variance
        );
    }
}

/// Sharp calibrated scales (`u_4 = 1.5e-4`, as Algorithm 1 gives a participant who is
/// nearly always "very confident") and two contradicting very-uncertain answers about the
/// same pair made the comparison-space `C = A K A^T` huge (`||C|| ~ 1.6e8`); the
/// residual wandered at ~2e-9 until the iteration cap (the apple study, participant 0, CU,
/// seed 2). Such a `u_4` now lies below `SCALE_RANGE` and is refused (calibration moves it
/// to the edge); at the edge the pair-space solver converges and honours the answers.
#[test]
fn contradicting_answers_with_sharp_scales_converge_at_the_rounding_floor() {
    let k = Rbf::from_gamma(2.0).unwrap();
    let levels = UncertaintyLevels::new([
        0.12424818684138571,
        0.00216805894200609,
        0.002120419236361574,
        0.00014797422762577114,
    ])
    .unwrap();
    // u_4 is now below the accurate range and refused; calibration moves it to the edge
    let refused = PreferenceModel::new(k.clone(), levels);
    assert!(refused.validate().is_err());
    let mut u = levels.as_array();
    u[3] = uupl_core::SCALE_RANGE.0;
    let mut m = PreferenceModel::new(k, UncertaintyLevels::new(u).unwrap());
    let answers: [([f64; 3], [f64; 3], Level); 6] = [
        ([1.0, 1.0, 0.0], [0.0, 0.0, 1.0], Level::VeryConfident),
        (
            [1.0, 0.500000248748425, 1.0],
            [0.0, 0.49999992389671655, 0.0],
            Level::VeryConfident,
        ),
        ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0], Level::VeryConfident),
        ([1.0, 1.0, 1.0], [1.0, 1.0, 0.0], Level::VeryConfident),
        ([1.0, 0.0, 0.0], [0.0, 0.0, 1.0], Level::VeryUncertain),
        ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], Level::VeryUncertain),
    ];
    for (w, l, level) in answers {
        m.add(&w, &l, level).unwrap();
    }
    let r = m.fit_report();
    assert!(r.converged && r.iterations < 100, "{r:?}");
    // The mode still satisfies its equation: the confident answers are honoured.
    let mean = m
        .predict_mean(Points::new(&[1.0, 1.0, 1.0, 0.0, 0.0, 1.0], 3).unwrap())
        .unwrap();
    assert!(mean[0] > mean[1], "{mean:?}");
}
