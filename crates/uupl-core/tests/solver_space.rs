//! Point-space Newton against pair-space Newton: the same mode, predictions and evidence
//! on item problems with repeated pairs, contradictions and disconnected items; the
//! automatic choice; warm starts; the model file; and the size limits.

mod common;

use common::{pts, rng};
use rand::Rng;
use uupl_core::{
    Level, NewtonOptions, PreferenceModel, Rbf, SolverSpace, UncertaintyLevels, UuplError,
    MAX_ANSWERS, MAX_DENSE_DIM,
};

/// `n` answers among `items` points in 2-D, as flat winner / loser rows and levels.
/// With `groups = 2` the items split into two halves never compared with each other.
/// A fraction of answers is flipped (contradictions), and the first three form a cycle
/// of very confident answers.
struct Answers {
    winners: Vec<f64>,
    losers: Vec<f64>,
    levels: Vec<Level>,
    items: Vec<[f64; 2]>,
}

fn item_answers(seed: u64, items: usize, n: usize, groups: usize) -> Answers {
    let mut r = rng(seed);
    let xs: Vec<[f64; 2]> = (0..items)
        .map(|_| [r.random_range(0.0..1.0), r.random_range(0.0..1.0)])
        .collect();
    let utility = |x: &[f64; 2]| (6.0 * x[0]).sin() + x[1] * x[1];
    let (mut winners, mut losers, mut levels) = (Vec::new(), Vec::new(), Vec::new());
    let mut push = |a: usize, b: usize, l: Level| {
        winners.extend_from_slice(&xs[a]);
        losers.extend_from_slice(&xs[b]);
        levels.push(l);
    };
    // a cycle of very confident answers: 0 > 1 > 2 > 0
    push(0, 1, Level::VeryConfident);
    push(1, 2, Level::VeryConfident);
    push(2, 0, Level::VeryConfident);
    let group = items / groups;
    for _ in 3..n {
        let (i, j) = loop {
            let g = r.random_range(0..groups);
            let i = g * group + r.random_range(0..group);
            let j = g * group + r.random_range(0..group);
            if i != j {
                break (i, j);
            }
        };
        let gap = utility(&xs[i]) - utility(&xs[j]);
        let flip = r.random_range(0.0..1.0) < 0.15;
        let (w, l) = if (gap > 0.0) != flip { (i, j) } else { (j, i) };
        push(w, l, common::level_of(gap));
    }
    Answers {
        winners,
        losers,
        levels,
        items: xs,
    }
}

fn model(space: SolverSpace) -> PreferenceModel {
    let k = Rbf::from_lengthscale(0.3).unwrap();
    let lv = UncertaintyLevels::design(&k).unwrap();
    PreferenceModel::new(k, lv)
        .with_newton(NewtonOptions {
            space,
            ..NewtonOptions::default()
        })
        .unwrap()
}

fn fitted(space: SolverSpace, a: &Answers) -> PreferenceModel {
    let mut m = model(space);
    m.add_many(pts(&a.winners, 2), pts(&a.losers, 2), &a.levels)
        .unwrap();
    m
}

fn close(what: &str, a: &[f64], b: &[f64], tol: f64) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + x.abs().max(y.abs())),
            "{what}[{i}]: {x} vs {y}"
        );
    }
}

fn grid() -> Vec<f64> {
    let mut g = Vec::new();
    for i in 0..9 {
        for j in 0..9 {
            g.extend_from_slice(&[i as f64 / 8.0, j as f64 / 8.0]);
        }
    }
    g
}

fn same_posterior(pair: &PreferenceModel, point: &PreferenceModel, tol: f64) {
    assert_eq!(pair.fit_report().space, SolverSpace::Pair);
    assert_eq!(point.fit_report().space, SolverSpace::Point);
    close(
        "mode",
        &pair.latent_mode().unwrap(),
        &point.latent_mode().unwrap(),
        tol,
    );
    let g = grid();
    let (p1, p2) = (
        pair.predict(pts(&g, 2)).unwrap(),
        point.predict(pts(&g, 2)).unwrap(),
    );
    close("mean", &p1.mean, &p2.mean, tol);
    close("variance", &p1.variance, &p2.variance, tol);
    let (m1, c1) = pair.predict_cov(pts(&g[..20], 2), true).unwrap();
    let (m2, c2) = point.predict_cov(pts(&g[..20], 2), true).unwrap();
    close("cov mean", &m1, &m2, tol);
    close("cov", &c1, &c2, tol);
    close(
        "log evidence",
        &[pair.log_evidence().unwrap()],
        &[point.log_evidence().unwrap()],
        tol,
    );
    // the gradient reads the pair weights beta, which pair-space Newton holds to its
    // tolerance (1e-6 posterior sd) and point space takes as g(y) at its mode
    close(
        "evidence gradient",
        &pair.log_evidence_gradient().unwrap(),
        &point.log_evidence_gradient().unwrap(),
        1e-5,
    );
    close("alpha", &pair.alpha(), &point.alpha(), 1e-7);
}

#[test]
fn both_spaces_give_the_same_posterior() {
    for (seed, items, n, groups, auto_space) in [
        (1, 16, 250, 1, SolverSpace::Point),
        (2, 20, 400, 2, SolverSpace::Point),
        // at most 28 distinct pairs: too few for point space to pay
        (3, 8, 60, 1, SolverSpace::Pair),
        (4, 30, 300, 3, SolverSpace::Point),
    ] {
        let a = item_answers(seed, items, n, groups);
        let pair = fitted(SolverSpace::Pair, &a);
        let point = fitted(SolverSpace::Point, &a);
        same_posterior(&pair, &point, 1e-9);
        let auto = fitted(SolverSpace::Auto, &a);
        assert_eq!(auto.fit_report().space, auto_space, "seed {seed}");
    }
}

#[test]
fn point_space_handles_items_the_answers_never_connect() {
    // four groups never compared across: the curvature W has four constant directions
    let a = item_answers(7, 16, 200, 4);
    let point = fitted(SolverSpace::Point, &a);
    let pair = fitted(SolverSpace::Pair, &a);
    same_posterior(&pair, &point, 1e-9);
}

#[test]
fn answers_added_one_at_a_time_reach_the_same_mode() {
    // the model starts in pair space (few answers) and moves to point space as the
    // answers pile up on the same items; every warm start is converted between spaces
    let a = item_answers(11, 14, 300, 1);
    let mut m = model(SolverSpace::Auto);
    let mut spaces = Vec::new();
    for i in 0..a.levels.len() {
        m.add(
            &a.winners[2 * i..2 * i + 2],
            &a.losers[2 * i..2 * i + 2],
            a.levels[i],
        )
        .unwrap();
        spaces.push(m.fit_report().space);
    }
    assert_eq!(spaces[0], SolverSpace::Pair);
    assert_eq!(*spaces.last().unwrap(), SolverSpace::Point);
    let pair = fitted(SolverSpace::Pair, &a);
    same_posterior(&pair, &m, 1e-9);
}

#[test]
fn a_point_space_model_file_round_trips_bit_for_bit() {
    let a = item_answers(5, 15, 200, 1);
    let m = fitted(SolverSpace::Auto, &a);
    assert_eq!(m.fit_report().space, SolverSpace::Point);
    let json = m.to_json();
    assert!(json.contains("\"point_weights\""));
    let back = PreferenceModel::<Rbf>::from_json(&json).unwrap();
    assert_eq!(back.to_json(), json);
    let g = grid();
    let (p1, p2) = (
        m.predict(pts(&g, 2)).unwrap(),
        back.predict(pts(&g, 2)).unwrap(),
    );
    assert_eq!(p1.mean, p2.mean);
    assert_eq!(p1.variance, p2.variance);
    assert_eq!(back.fit_report().space, SolverSpace::Point);
    // a version-4 file of the same data (pair-space mode only) loads into point space
    let mut v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let o = v.as_object_mut().unwrap();
    o.remove("point_weights");
    o.remove("answer_noise");
    o.insert("version".into(), serde_json::json!(4));
    let v4 = PreferenceModel::<Rbf>::from_json(&v.to_string()).unwrap();
    close(
        "v4 mean",
        &p1.mean,
        &v4.predict(pts(&g, 2)).unwrap().mean,
        1e-9,
    );
    // point weights in a version-4 file, or of the wrong length, are refused
    v["point_weights"] = serde_json::json!(vec![0.0; 15]);
    assert!(matches!(
        PreferenceModel::<Rbf>::from_json(&v.to_string()),
        Err(UuplError::Format(_))
    ));
    let mut v5: serde_json::Value = serde_json::from_str(&json).unwrap();
    v5["point_weights"] = serde_json::json!(vec![0.0; 3]);
    let err = PreferenceModel::<Rbf>::from_json(&v5.to_string()).unwrap_err();
    assert!(err.to_string().contains("point_weights"), "{err}");
}

#[test]
fn active_learning_stays_in_pair_space() {
    // every answer brings two new points: M = 2P, pair space is the smaller one
    let mut r = rng(3);
    let mut m = model(SolverSpace::Auto);
    for _ in 0..100 {
        let a = [r.random_range(0.0..1.0), r.random_range(0.0..1.0)];
        let b = [r.random_range(0.0..1.0), r.random_range(0.0..1.0)];
        m.add(&a, &b, Level::Confident).unwrap();
    }
    assert_eq!(m.fit_report().space, SolverSpace::Pair);
    assert_eq!(m.solver_space(), SolverSpace::Pair);
}

#[test]
fn sizes_the_model_cannot_hold_are_refused_before_allocating() {
    // more distinct pairs than a dense pair-space matrix can hold
    let n = MAX_DENSE_DIM + 1;
    let winners: Vec<f64> = (0..n).map(|i| i as f64 * 1e-4).collect();
    let losers: Vec<f64> = (0..n).map(|i| (i as f64 + 0.5) * 1e-4).collect();
    let mut m = model(SolverSpace::Pair);
    m.add(&[-1.0], &[1.0], Level::Confident).unwrap();
    let before = m.to_json();
    let err = m
        .add_many(
            pts(&winners, 1),
            pts(&losers, 1),
            &vec![Level::Confident; n],
        )
        .unwrap_err();
    match &err {
        UuplError::TooLarge { size, limit, .. } => {
            assert_eq!(*size, n + 1);
            assert_eq!(*limit, MAX_DENSE_DIM);
        }
        e => panic!("expected TooLarge, got {e:?}"),
    }
    assert!(err.to_string().contains("distinct compared pairs"), "{err}");
    assert_eq!(m.to_json(), before, "a refused add changes nothing");
    // more answers than a model holds, refused before the points are copied
    let big = vec![0.0; MAX_ANSWERS];
    let err = m
        .add_many(
            pts(&big, 1),
            pts(&big, 1),
            &vec![Level::Confident; MAX_ANSWERS],
        )
        .unwrap_err();
    assert!(
        matches!(
            err,
            UuplError::TooLarge {
                what: "answers",
                ..
            }
        ),
        "{err:?}"
    );
    assert_eq!(m.to_json(), before);
    // the automatic choice takes the sparse model there instead
    let mut auto = model(SolverSpace::Auto);
    auto.add_many(
        pts(&winners, 1),
        pts(&losers, 1),
        &vec![Level::Confident; n],
    )
    .unwrap();
    assert!(matches!(
        auto.fit_report().space,
        SolverSpace::Sparse { .. }
    ));
    // a sparse model needs an inducing point
    assert!(model(SolverSpace::Auto)
        .with_newton(NewtonOptions {
            space: SolverSpace::Sparse { inducing: 0 },
            ..NewtonOptions::default()
        })
        .is_err());
}

#[test]
fn switching_the_space_refits_to_the_same_posterior() {
    let a = item_answers(9, 12, 150, 1);
    let pair = fitted(SolverSpace::Pair, &a);
    let mut m = pair.clone();
    m.set_newton(NewtonOptions {
        space: SolverSpace::Point,
        ..NewtonOptions::default()
    })
    .unwrap();
    m.fit().unwrap();
    same_posterior(&pair, &m, 1e-9);
    // the acquisition scores every candidate pair the same, and asks the same one
    let (mut ca, mut cb) = (Vec::new(), Vec::new());
    for i in 0..a.items.len() {
        for j in i + 1..a.items.len() {
            ca.extend_from_slice(&a.items[i]);
            cb.extend_from_slice(&a.items[j]);
        }
    }
    let s1 = pair.information_gain(pts(&ca, 2), pts(&cb, 2)).unwrap();
    let s2 = m.information_gain(pts(&ca, 2), pts(&cb, 2)).unwrap();
    close("information gain", &s1, &s2, 1e-8);
    assert_eq!(
        pair.next_query_among(pts(&ca, 2), pts(&cb, 2)).unwrap(),
        m.next_query_among(pts(&ca, 2), pts(&cb, 2)).unwrap()
    );
}

fn sparse(inducing: usize) -> PreferenceModel {
    model(SolverSpace::Sparse { inducing })
}

/// `n` answers between fresh random points of the unit square (no point repeats).
fn continuous_answers(seed: u64, n: usize) -> (Vec<f64>, Vec<f64>, Vec<Level>) {
    let mut r = rng(seed);
    let utility = |x: &[f64]| (3.0 * x[0]).sin() + (x[1] - 0.5).powi(2) * 2.0;
    let (mut w, mut l, mut lv) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..n {
        let a = [r.random_range(0.0..1.0), r.random_range(0.0..1.0)];
        let b = [r.random_range(0.0..1.0), r.random_range(0.0..1.0)];
        let gap = utility(&a) - utility(&b);
        let (x, y) = if gap > 0.0 { (a, b) } else { (b, a) };
        w.extend_from_slice(&x);
        l.extend_from_slice(&y);
        lv.push(common::level_of(gap));
    }
    (w, l, lv)
}

#[test]
fn a_sparse_model_with_enough_inducing_points_is_the_exact_one() {
    let a = item_answers(21, 25, 300, 1);
    let exact = fitted(SolverSpace::Pair, &a);
    let mut m = sparse(1000);
    m.add_many(pts(&a.winners, 2), pts(&a.losers, 2), &a.levels)
        .unwrap();
    let (pivots, residual) = m.inducing_points().unwrap();
    assert!(residual <= 1e-10, "residual {residual}");
    assert!(pivots.len() <= 25);
    assert!(
        matches!(m.fit_report().space, SolverSpace::Sparse { inducing } if inducing == pivots.len())
    );
    let g = grid();
    let (p1, p2) = (
        exact.predict(pts(&g, 2)).unwrap(),
        m.predict(pts(&g, 2)).unwrap(),
    );
    close("mean", &p1.mean, &p2.mean, 1e-6);
    close("variance", &p1.variance, &p2.variance, 1e-6);
    close(
        "log evidence",
        &[exact.log_evidence().unwrap()],
        &[m.log_evidence().unwrap()],
        1e-6,
    );
}

#[test]
fn the_sparse_model_tracks_the_dense_one_on_continuous_answers() {
    // 1500 answers between 3000 distinct points: the dense model works in pair space
    let (w, l, lv) = continuous_answers(4, 1500);
    let mut dense = model(SolverSpace::Auto);
    dense.add_many(pts(&w, 2), pts(&l, 2), &lv).unwrap();
    assert_eq!(dense.fit_report().space, SolverSpace::Pair);
    let mut sp = sparse(128);
    sp.add_many(pts(&w, 2), pts(&l, 2), &lv).unwrap();
    let (pivots, residual) = sp.inducing_points().unwrap();
    assert!(pivots.len() <= 128);
    let g = grid();
    let (pd, ps) = (
        dense.predict(pts(&g, 2)).unwrap(),
        sp.predict(pts(&g, 2)).unwrap(),
    );
    let r = common::pearson(&pd.mean, &ps.mean);
    assert!(r > 0.999, "r between the models {r} (residual {residual})");
    // DTC: far from every inducing point the variance returns to the prior's
    let far = [40.0, -40.0];
    let pf = sp.predict(pts(&far, 2)).unwrap();
    assert!((pf.variance[0] - 1.0).abs() < 1e-12, "{}", pf.variance[0]);
    assert!(pf.mean[0].abs() < 1e-12);
    // and a sparse model file round-trips bit for bit
    let json = sp.to_json();
    let back = PreferenceModel::<Rbf>::from_json(&json).unwrap();
    assert_eq!(back.to_json(), json);
    let pb = back.predict(pts(&g, 2)).unwrap();
    assert_eq!(pb.mean, ps.mean);
    assert_eq!(pb.variance, ps.variance);
}

#[test]
fn sparse_answers_added_in_steps_reach_the_batch_mode() {
    let (w, l, lv) = continuous_answers(8, 400);
    let mut batch = sparse(64);
    batch.add_many(pts(&w, 2), pts(&l, 2), &lv).unwrap();
    let mut steps = sparse(64);
    for k in 0..4 {
        let (a, b) = (k * 100, (k + 1) * 100);
        steps
            .add_many(
                pts(&w[2 * a..2 * b], 2),
                pts(&l[2 * a..2 * b], 2),
                &lv[a..b],
            )
            .unwrap();
    }
    let g = grid();
    close(
        "mean",
        &batch.predict(pts(&g, 2)).unwrap().mean,
        &steps.predict(pts(&g, 2)).unwrap().mean,
        1e-9,
    );
}

#[test]
fn evidence_fits_too_large_for_ep_are_refused_and_scheduled_ones_skipped() {
    // 20,000 answers over 100 items: point-space EP would be 20,000 x 100^2 per sweep,
    // seconds on every answer for a scheduled fit
    let a = item_answers(31, 100, 20_000, 1);
    let mut m = PreferenceModel::default_for(&[(0.0, 1.0), (0.0, 1.0)]).unwrap();
    let before = m.kernel().clone();
    m.add_many(pts(&a.winners, 2), pts(&a.losers, 2), &a.levels)
        .unwrap();
    assert_eq!(m.fit_report().space, SolverSpace::Point);
    assert_eq!(m.kernel(), &before, "the skipped fit keeps the kernel");
    assert!(m.hyperparameter_report().is_none());
    let why = m.scheduled_fit_error().expect("the skip is reported");
    assert!(why.contains("EP evidence work"), "{why}");
    // an explicit fit above the larger limit is refused and changes nothing: 2,000
    // answers between fresh points run EP in pair space, 2,000 x 2,000^2
    let (w, l, lv) = continuous_answers(32, 2000);
    let mut big = PreferenceModel::default_for(&[(0.0, 1.0), (0.0, 1.0)])
        .unwrap()
        .with_hyperparameter_options(uupl_core::HyperparameterOptions::fixed())
        .unwrap();
    big.add_many(pts(&w, 2), pts(&l, 2), &lv).unwrap();
    assert_eq!(big.fit_report().space, SolverSpace::Pair);
    let json = big.to_json();
    let err = big.fit_hyperparameters().unwrap_err();
    assert!(
        matches!(err, UuplError::TooLarge { limit, .. } if limit == uupl_core::EP_WORK_LIMIT),
        "{err:?}"
    );
    assert_eq!(big.to_json(), json);
    // a small model's scheduled fits run and report no error
    let c = item_answers(33, 10, 30, 1);
    let mut small = PreferenceModel::default_for(&[(0.0, 1.0), (0.0, 1.0)]).unwrap();
    small
        .add_many(pts(&c.winners, 2), pts(&c.losers, 2), &c.levels)
        .unwrap();
    assert!(small.hyperparameter_report().is_some());
    assert_eq!(small.scheduled_fit_error(), None);
}

#[test]
fn ep_evidence_in_point_space_matches_pair_space_and_its_gradient() {
    use uupl_core::EvidenceApproximation;
    let a = item_answers(41, 12, 150, 1);
    let pair = fitted(SolverSpace::Pair, &a);
    let point = fitted(SolverSpace::Point, &a);
    let ep = EvidenceApproximation::Ep;
    let (zp, zq) = (
        pair.log_evidence_with(ep).unwrap(),
        point.log_evidence_with(ep).unwrap(),
    );
    assert!((zp - zq).abs() < 1e-5 * (1.0 + zp.abs()), "{zp} vs {zq}");
    let (gp, gq) = (
        pair.log_evidence_gradient_with(ep).unwrap(),
        point.log_evidence_gradient_with(ep).unwrap(),
    );
    close("EP gradient", &gp, &gq, 1e-4);
    // against central differences of the point-space EP evidence in ln l
    let at = |l: f64| {
        let mut m = point.clone();
        let k = Rbf::from_lengthscale(l).unwrap();
        m.set_hyperparameters(k, *point.levels()).unwrap();
        m.log_evidence_with(ep).unwrap()
    };
    let (l, h) = (0.3f64, 1e-4f64);
    let fd = (at(l * h.exp()) - at(l * (-h).exp())) / (2.0 * h);
    assert!(
        (fd - gq[0]).abs() < 1e-3 * (1.0 + fd.abs()),
        "{fd} vs {}",
        gq[0]
    );
}

#[test]
fn a_fit_on_many_answers_over_few_items_runs_ep_in_point_space() {
    // 1000 answers over 20 items: pair-space EP would be answers x 190^2 per sweep
    let a = item_answers(42, 20, 1000, 1);
    let mut m = PreferenceModel::default_for(&[(0.0, 1.0), (0.0, 1.0)]).unwrap();
    m.add_many(pts(&a.winners, 2), pts(&a.losers, 2), &a.levels)
        .unwrap();
    assert_eq!(m.fit_report().space, SolverSpace::Point);
    assert_eq!(m.scheduled_fit_error(), None);
    let report = m.hyperparameter_report().expect("the scheduled fit ran");
    assert!(report.converged && report.log_evidence.is_finite());
}
