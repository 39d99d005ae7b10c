//! The solver never lies and never gives up: the cases of the issue "A solver that never
//! lies and never gives up" as named regression tests. Each failed on the comparison-space
//! solver this replaced (checked before the change).

mod common;

use common::rng;
use rand::Rng;
use uupl_core::{
    delta_f_lap, Kernel, Level, Points, PreferenceModel, Rbf, UncertaintyLevels, UuplError,
    SCALE_RANGE,
};

fn pts(v: &[f64], d: usize) -> Points<'_> {
    Points::new(v, d).unwrap()
}

fn default_model() -> PreferenceModel {
    let k = Rbf::from_gamma(0.5).unwrap();
    PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap())
}

/// `n_a` answers "a beats b" and `n_b` answers "b beats a" about one pair.
fn split(n_a: usize, n_b: usize, level: Level) -> (Vec<f64>, Vec<f64>, Vec<Level>) {
    let (a, b) = ([0.0, 0.0], [1.0, 0.5]);
    let (mut w, mut l) = (Vec::new(), Vec::new());
    for i in 0..n_a + n_b {
        let (x, y) = if i < n_a { (a, b) } else { (b, a) };
        w.extend_from_slice(&x);
        l.extend_from_slice(&y);
    }
    (w, l, vec![level; n_a + n_b])
}

fn means(m: &PreferenceModel, x: &[f64]) -> Vec<f64> {
    m.predict_mean(pts(x, 2)).unwrap()
}

fn variances(m: &PreferenceModel, x: &[f64]) -> Vec<f64> {
    m.predict(pts(x, 2)).unwrap().variance
}

fn assert_close(a: &[f64], b: &[f64], tol: f64, what: &str) {
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() <= tol, "{what}: {x} vs {y}");
    }
}

const PROBES: [f64; 8] = [0.0, 0.0, 1.0, 0.5, -1.0, 2.0, 0.5, 0.25];

#[test]
fn contradicting_batch_120_to_80_at_level_4() {
    let mut m = default_model();
    let (w, l, lv) = split(120, 80, Level::VeryUncertain);
    let r = m.add_many(pts(&w, 2), pts(&l, 2), &lv).unwrap();
    assert!(r.converged && r.residual <= 1e-6, "{r:?}");
}

#[test]
fn contradicting_batch_300_to_200_at_level_4() {
    let mut m = default_model();
    let (w, l, lv) = split(300, 200, Level::VeryUncertain);
    assert!(m.add_many(pts(&w, 2), pts(&l, 2), &lv).unwrap().converged);
}

/// Every split at levels 3 and 4 (5 of 32 failed before).
#[test]
fn every_split_of_two_hundred_at_levels_3_and_4() {
    for level in [Level::Uncertain, Level::VeryUncertain] {
        for n_a in (100..=200).step_by(4) {
            let mut m = default_model();
            let (w, l, lv) = split(n_a, 200 - n_a, level);
            m.add_many(pts(&w, 2), pts(&l, 2), &lv)
                .unwrap_or_else(|e| panic!("{n_a}:{} at {level}: {e}", 200 - n_a));
        }
    }
}

/// Alternating answers about one pair at level 1, one at a time: stuck from answer 391 on
/// before. Now every answer converges and the session ends where a batch fit does.
#[test]
fn alternating_answers_one_at_a_time_match_the_batch() {
    let mut m = default_model();
    let (a, b) = ([0.0, 0.0], [1.0, 0.5]);
    for i in 0..420 {
        let (x, y) = if i % 2 == 0 { (a, b) } else { (b, a) };
        m.add(&x, &y, Level::VeryConfident)
            .unwrap_or_else(|e| panic!("answer {}: {e}", i + 1));
    }
    let (w, l, _) = split(210, 210, Level::VeryConfident);
    let mut batch = default_model();
    batch
        .add_many(pts(&w, 2), pts(&l, 2), &[Level::VeryConfident; 420])
        .unwrap();
    assert_close(&means(&m, &PROBES), &means(&batch, &PROBES), 1e-8, "mean");
    assert_close(
        &variances(&m, &PROBES),
        &variances(&batch, &PROBES),
        1e-8,
        "variance",
    );
}

/// The same pair with the same winner 1,000 times at random levels (1-D, seed 5).
#[test]
fn same_winner_a_thousand_times_at_random_levels() {
    let k = Rbf::from_gamma(0.5).unwrap();
    let mut m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap());
    let mut r = rng(5);
    let lv: Vec<Level> = (0..1000)
        .map(|_| Level::from_number(r.random_range(1..=4)).unwrap())
        .collect();
    let w = vec![0.3; 1000];
    let l = vec![-0.4; 1000];
    let rep = m.add_many(pts(&w, 1), pts(&l, 1), &lv).unwrap();
    assert!(rep.converged, "{rep:?}");
    let f = m.latent_mode().unwrap();
    assert!(f[0] > f[1]);
}

/// One comparison at the smallest and largest scales allowed: the model's gap is the
/// exact `Delta f_Lap` (before, u = 1e-8 gave 0 and u = 1e-30 gave 255, both "converged").
#[test]
fn one_comparison_matches_delta_f_lap_across_the_range() {
    let k = Rbf::from_gamma(0.5).unwrap();
    let (lo, hi) = SCALE_RANGE;
    let k12 = k.eval(&[0.0, 0.0], &[1.0, 1.0]);
    for u in [lo, 3.0 * lo, 1e-3, 1e-2, 0.1, 1.0, 30.0, 1e3, hi] {
        let mut m = PreferenceModel::new(k.clone(), UncertaintyLevels::constant(u).unwrap());
        let rep = m
            .add(&[0.0, 0.0], &[1.0, 1.0], Level::VeryConfident)
            .unwrap();
        let f = m.latent_mode().unwrap();
        let want = delta_f_lap(u, k12, 1.0).unwrap();
        let got = f[0] - f[1];
        assert!(
            (got - want).abs() <= 1e-8 * want,
            "u = {u}: gap {got} vs {want} ({rep:?})"
        );
    }
}

/// Scales outside the range are refused, naming the level, before anything changes.
#[test]
fn scales_outside_the_range_are_refused_and_change_nothing() {
    let k = Rbf::from_gamma(0.5).unwrap();
    for bad in [
        [1e-8; 4],
        [1e-30; 4],
        [1e-200; 4],
        [1.0, 1e-8, 1e10, 1e-100],
        [1.0, 1.0, 1.0, 1e7],
    ] {
        let lv = UncertaintyLevels::new(bad).unwrap();
        let mut m = PreferenceModel::new(k.clone(), lv);
        assert!(matches!(
            m.validate(),
            Err(UuplError::InvalidParameter { name: "levels", .. })
        ));
        let e = m
            .add(&[0.0, 0.0], &[1.0, 1.0], Level::VeryConfident)
            .unwrap_err();
        assert!(e.to_string().contains("u_"), "{e}");
        assert_eq!(m.len(), 0, "{bad:?}");
        let mut good = default_model();
        good.add(&[0.0, 0.0], &[1.0, 1.0], Level::Confident)
            .unwrap();
        let before = good.to_json();
        assert!(good.set_levels(lv).is_err());
        assert_eq!(
            good.to_json(),
            before,
            "set_levels({bad:?}) changed the model"
        );
    }
    // scales relative to the kernel's prior standard deviation
    let wide = Rbf::from_gamma(0.5).unwrap().with_variance(1e4).unwrap();
    let lv = UncertaintyLevels::constant(5e-3).unwrap(); // 5e-5 prior std
    assert!(PreferenceModel::new(wide.clone(), lv).validate().is_err());
    assert!(PreferenceModel::new(k.clone(), lv).validate().is_ok());
}

/// A reference pair so close that the designed scales fall near 1e-8 (which broke Newton
/// before the range existed; `design(RBF(lengthscale=1e6))` did this when the reference
/// pair was placed in feature units) is refused, naming the range. Measured in
/// lengthscales, the design is the same for every lengthscale.
#[test]
fn designs_and_calibrations_outside_the_range_are_refused() {
    let k = Rbf::from_lengthscale(1e6).unwrap();
    let near = uupl_core::LevelDesign::default().with_reference_sq_dist(1e-14);
    let e = near.levels(&k).unwrap_err();
    assert!(e.to_string().contains("prior standard deviations"), "{e}");
    let a = UncertaintyLevels::design(&k).unwrap();
    for l in [1e-3, 0.3, 1.0, 40.0] {
        let b = UncertaintyLevels::design(&Rbf::from_lengthscale(l).unwrap()).unwrap();
        assert_eq!(a, b, "lengthscale {l}");
    }
}

/// A fit that does not converge records nothing.
#[test]
fn failed_calls_change_nothing() {
    let mut m = default_model();
    m.add(&[0.0, 0.0], &[1.0, 1.0], Level::Confident).unwrap();
    let before = m.to_json();
    m.set_newton(uupl_core::NewtonOptions {
        tolerance: 1e-15,
        max_iterations: 1,
        ..Default::default()
    })
    .unwrap();
    let mut r = rng(3);
    let w: Vec<f64> = (0..40).map(|_| r.random_range(-3.0..3.0)).collect();
    let l: Vec<f64> = (0..40).map(|_| r.random_range(-3.0..3.0)).collect();
    assert!(matches!(
        m.add_many(pts(&w, 2), pts(&l, 2), &[Level::VeryConfident; 20]),
        Err(UuplError::NotConverged { .. })
    ));
    let after_failed_add = m.to_json();
    // only the Newton settings differ from `before`
    let mut restored = PreferenceModel::<Rbf>::from_json(&after_failed_add).unwrap();
    restored
        .set_newton(uupl_core::NewtonOptions::default())
        .unwrap();
    assert_eq!(restored.to_json(), before);
    assert!(m
        .set_levels(UncertaintyLevels::constant(0.01).unwrap())
        .is_err());
    assert_eq!(m.to_json(), after_failed_add);
    assert!(m
        .set_hyperparameters(
            Rbf::from_gamma(3.0).unwrap(),
            UncertaintyLevels::constant(0.01).unwrap()
        )
        .is_err());
    assert_eq!(m.to_json(), after_failed_add);
}

/// Cycles of contradicting answers at every level, in random order, one at a time and in
/// one batch, end in the same posterior.
#[test]
fn incremental_batch_and_shuffled_fits_agree() {
    let k = Rbf::from_gamma(0.5).unwrap();
    for (seed, u) in [
        (1u64, [1e-3, 3e-3, 0.1, 1.0]),
        (2, [0.02, 0.05, 0.3, 2.0]),
        (3, [0.5, 1.0, 5.0, 1e5]),
    ] {
        let lv = UncertaintyLevels::new(u).unwrap();
        let mut r = rng(seed);
        let items: Vec<[f64; 2]> = (0..7)
            .map(|_| [r.random_range(-2.0..2.0), r.random_range(-2.0..2.0)])
            .collect();
        let mut answers = Vec::new();
        for _ in 0..80 {
            let a = r.random_range(0..7);
            let b = (a + r.random_range(1..7)) % 7;
            answers.push((a, b, Level::from_number(r.random_range(1..=4)).unwrap()));
        }
        let mut inc = PreferenceModel::new(k.clone(), lv);
        for &(a, b, l) in &answers {
            inc.add(&items[a], &items[b], l).unwrap();
        }
        let batch_of = |order: &[(usize, usize, Level)]| {
            let w: Vec<f64> = order.iter().flat_map(|t| items[t.0]).collect();
            let l: Vec<f64> = order.iter().flat_map(|t| items[t.1]).collect();
            let lvls: Vec<Level> = order.iter().map(|t| t.2).collect();
            let mut m = PreferenceModel::new(k.clone(), lv);
            m.add_many(pts(&w, 2), pts(&l, 2), &lvls).unwrap();
            m
        };
        let batch = batch_of(&answers);
        let mut shuffled = answers.clone();
        shuffled.reverse();
        shuffled.swap(0, 40);
        let other = batch_of(&shuffled);
        let x: Vec<f64> = items.iter().flatten().copied().chain([0.1, -0.3]).collect();
        for m in [&batch, &other] {
            assert_close(&means(&inc, &x), &means(m, &x), 1e-8, "mean");
            assert_close(&variances(&inc, &x), &variances(m, &x), 1e-8, "variance");
        }
    }
}

/// A calibrated scale outside the range is moved to its edge, and the report says so.
#[test]
fn calibrated_scales_are_kept_inside_the_range() {
    // a wide kernel: the smallest calibrated fraction (1e-3) maps to u below the range
    let k = Rbf::from_gamma(0.05).unwrap();
    let design = uupl_core::LevelDesign::default();
    let defaults = design.levels(&k).unwrap();
    // "very uncertain" answers with gaps of a billionth of the range: u below the range
    let gaps = [0.9, 0.5, 0.2, 1e-9, 1e-9];
    let levels = [
        Level::VeryConfident,
        Level::Confident,
        Level::Uncertain,
        Level::VeryUncertain,
        Level::VeryUncertain,
    ];
    let cal = uupl_core::calibrate(&gaps, &levels, 1.0, &design, &k, &defaults).unwrap();
    let u4 = cal.levels.u(Level::VeryUncertain);
    assert_eq!(u4, SCALE_RANGE.0, "{:?}", cal.report);
    assert!(cal
        .report
        .adjustments
        .iter()
        .any(|a| a.contains("accurate range")));
    assert!(PreferenceModel::new(k, cal.levels).validate().is_ok());
}

/// A scale clamped to the range's edge passes the range check for any kernel variance
/// (`(hi sd) / sd` rounds above `hi` for about one variance in eight).
#[test]
fn clamped_scales_pass_the_check_for_any_variance() {
    let mut r = rng(11);
    for _ in 0..2000 {
        let v = 10f64.powf(r.random_range(-6.0..6.0));
        let k = Rbf::from_gamma(0.5).unwrap().with_variance(v).unwrap();
        let sd = v.sqrt();
        let lv = UncertaintyLevels::new([1e-300, 1e300, sd, 0.5 * sd]).unwrap();
        let (c, moved) = lv.clamped_for(&k);
        assert_eq!(moved, [true, true, false, false]);
        c.check_for(&k)
            .unwrap_or_else(|e| panic!("variance {v}: {e}"));
        let (lo, hi) = uupl_core::scale_bounds(&k);
        assert_eq!((c.u(Level::VeryConfident), c.u(Level::Confident)), (lo, hi));
    }
}

/// A version-1 file whose scales lie outside the range (written before it existed) still
/// loads: the scales move to the edge and the model is refitted.
#[test]
fn version_1_files_with_out_of_range_scales_load() {
    let k = Rbf::from_gamma(0.5).unwrap();
    let mut m = PreferenceModel::new(
        k.clone(),
        UncertaintyLevels::new([0.5, 0.2, 0.05, 0.01]).unwrap(),
    );
    m.add(&[0.0, 0.0], &[1.0, 1.0], Level::VeryConfident)
        .unwrap();
    m.add(&[1.0, 1.0], &[0.0, 0.0], Level::VeryUncertain)
        .unwrap();
    let v1 = common::as_version_1(&m).replacen("0.01]", "0.0002]", 1);
    assert!(v1.contains("0.0002]"), "{v1}");
    let back = PreferenceModel::<Rbf>::from_json(&v1).unwrap();
    assert_eq!(back.levels().u(Level::VeryUncertain), SCALE_RANGE.0);
    assert!(back.fit_report().converged);
    // the same file as version 2 is refused: v2 files are written inside the range
    let v2 = v1.replacen("\"version\":1", "\"version\":2", 1);
    assert!(matches!(
        PreferenceModel::<Rbf>::from_json(&v2),
        Err(UuplError::Format(_))
    ));
}
