//! The answer noise `sigma`: every level read as `sqrt(u_l^2 + sigma^2)`, its EP evidence
//! gradient against finite differences, its fit against the noise that generated the
//! answers, bad values, and the model file.

mod common;

use common::*;
use rand::Rng;
use uupl_core::{
    AnyKernel, EvidenceApproximation, FitSchedule, HyperparameterOptions, Level, Matern,
    NewtonOptions, NoiseFit, NoisePrior, Nu, PreferenceModel, Rbf, SolverSpace, UncertaintyLevels,
    UuplError, MODEL_VERSION,
};

const DESIGNED: [f64; 4] = [0.73, 0.22, 0.077, 0.008];

#[test]
fn zero_noise_is_the_levels_themselves_and_noise_adds_in_quadrature() {
    let lv = UncertaintyLevels::new(DESIGNED).unwrap();
    assert_eq!(lv.with_noise(0.0), lv);
    let noisy = lv.with_noise(0.3).as_array();
    for (u, e) in DESIGNED.iter().zip(noisy) {
        assert!((e * e - (u * u + 0.09)).abs() < 1e-12, "{u} -> {e}");
    }
    // the model with noise sigma is the model whose levels are those scales
    let (base, answers) = random_model(3, 2, 30, 15, lv, 0.6);
    let mut noisy_model = base.clone();
    noisy_model.set_answer_noise(0.3).unwrap();
    let mut same = PreferenceModel::new(base.kernel().clone(), lv.with_noise(0.3));
    for (a, b, l) in &answers {
        same.add(a, b, *l).unwrap();
    }
    let probe = [0.1, -0.2, 1.0, 0.5];
    let (p1, p2) = (
        noisy_model.predict(pts(&probe, 2)).unwrap(),
        same.predict(pts(&probe, 2)).unwrap(),
    );
    for (a, b) in p1.mean.iter().zip(&p2.mean) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }
    let e1 = noisy_model
        .log_evidence_with(EvidenceApproximation::Ep)
        .unwrap();
    let e2 = same.log_evidence_with(EvidenceApproximation::Ep).unwrap();
    assert!((e1 - e2).abs() < 1e-9, "{e1} vs {e2}");
    // and setting it back to 0 restores the original posterior
    noisy_model.set_answer_noise(0.0).unwrap();
    let p0 = base.predict(pts(&probe, 2)).unwrap();
    let p3 = noisy_model.predict(pts(&probe, 2)).unwrap();
    for (a, b) in p0.mean.iter().zip(&p3.mean) {
        assert!((a - b).abs() < 1e-7, "{a} vs {b}");
    }
}

fn noise_kernels() -> Vec<AnyKernel> {
    vec![
        Rbf::from_lengthscale(0.9).unwrap().into(),
        Rbf::ard_from_lengthscales(&[0.7, 1.3]).unwrap().into(),
        Matern::new(Nu::ThreeHalves, 1.1).unwrap().into(),
        Matern::ard(Nu::FiveHalves, &[0.7, 1.3]).unwrap().into(),
    ]
}

/// `d ln Z_EP / d sigma` against central differences of the EP evidence, for every
/// kernel family, sharp designed levels and flat ones, small and large noise, in pair
/// space and in point space (repeated pairs of few items).
#[test]
fn ep_noise_gradient_matches_finite_differences() {
    let h = 1e-4;
    for (seed, u, pool) in [(4, [0.7; 4], 40), (5, DESIGNED, 40), (6, DESIGNED, 6)] {
        for k in noise_kernels() {
            let (_, answers) =
                random_model(seed, 2, 40, pool, UncertaintyLevels::new(u).unwrap(), 0.6);
            let mut m = PreferenceModel::new(k, UncertaintyLevels::new(u).unwrap());
            for (a, b, l) in &answers {
                m.add(a, b, *l).unwrap();
            }
            for sigma in [0.05, 0.3, 1.5] {
                m.set_answer_noise(sigma).unwrap();
                let g = m
                    .log_evidence_noise_gradient(EvidenceApproximation::Ep)
                    .unwrap();
                let at = |s: f64| {
                    let mut m2 = m.clone();
                    m2.set_answer_noise(s).unwrap();
                    m2.log_evidence_with(EvidenceApproximation::Ep).unwrap()
                };
                let fd = (at(sigma + h) - at(sigma - h)) / (2.0 * h);
                assert!(
                    (g - fd).abs() < 1e-3 * (1.0 + fd.abs()),
                    "seed {seed} pool {pool} {:?} sigma {sigma}: {g} vs FD {fd}",
                    m.fit_report().space
                );
            }
            // at sigma = 0 the evidence is even in sigma
            m.set_answer_noise(0.0).unwrap();
            assert_eq!(
                m.log_evidence_noise_gradient(EvidenceApproximation::Ep)
                    .unwrap(),
                0.0
            );
            assert!(m
                .log_evidence_noise_gradient(EvidenceApproximation::Laplace)
                .is_err());
        }
    }
}

/// Answers drawn from the model itself: item utilities from a GP, each answer at a
/// random level with probability `Phi((f_a - f_b) / sqrt(u_l^2 + sigma^2))`.
fn noisy_answers(sigma: f64, n: usize, seed: u64) -> Vec<(Vec<f64>, Vec<f64>, Level)> {
    let mut r = rng(seed);
    let items: Vec<f64> = (0..25).map(|i| i as f64 / 24.0).collect();
    // a smooth utility of about the prior's spread (sd 0.7, range 2.4)
    let f = |x: f64| (5.0 * x).sin() + 0.5 * x;
    (0..n)
        .map(|_| {
            let i = r.random_range(0..items.len());
            let j = (i + r.random_range(1..items.len())) % items.len();
            let l = Level::from_number(r.random_range(1..=4)).unwrap();
            let scale = DESIGNED[l.index()].hypot(sigma);
            let p = uupl_core::normal::cdf((f(items[i]) - f(items[j])) / scale);
            let (a, b) = if r.random::<f64>() < p {
                (i, j)
            } else {
                (j, i)
            };
            (vec![items[a]], vec![items[b]], l)
        })
        .collect()
}

fn noise_fitting_model(prior: NoisePrior) -> PreferenceModel<Rbf> {
    PreferenceModel::paper_for(&[(0.0, 1.0)])
        .unwrap()
        .with_hyperparameter_options(HyperparameterOptions {
            schedule: FitSchedule::Fixed,
            answer_noise: NoiseFit::On(prior),
            ..HyperparameterOptions::default()
        })
        .unwrap()
}

/// With a weak prior (scale 1) the fit is the evidence's: 3000 answers over 25 items
/// bring the noise back within a factor 1.5 of the truth (it trades off against the
/// lengthscale: seeds gave 0.29 for 0.25, 0.37 and 0.55 for 0.5 from 1500 answers) while it is of the order of the levels'
/// scales (far above them, every level reads alike and only the ratio of `f` to `sigma`
/// is identified, as with the signal variance: a truth of 1 came back as 0.67). The
/// default prior (scale 0.1) is
/// deliberately conservative: it keeps answers that follow the levels exactly at a noise
/// near 0, and shrinks a real one (at truth 0.5 it gives about 0.4).
#[test]
fn fitted_noise_comes_back_near_the_noise_that_generated_the_answers() {
    for (truth, seed) in [(0.25, 1), (0.5, 2)] {
        let mut m = noise_fitting_model(NoisePrior { scale: 1.0 });
        let answers = noisy_answers(truth, 3000, seed);
        let (w, l): (Vec<_>, Vec<_>) = answers.iter().map(|(a, b, _)| (a[0], b[0])).unzip();
        let levels: Vec<Level> = answers.iter().map(|a| a.2).collect();
        m.add_many(pts(&w, 1), pts(&l, 1), &levels).unwrap();
        let r = m.fit_hyperparameters().unwrap();
        eprintln!(
            "truth {truth}: fitted sigma {} lengthscale {:?}",
            r.answer_noise, r.lengthscales
        );
        assert_eq!(r.answer_noise, m.answer_noise());
        assert!(
            r.answer_noise > truth / 1.5 && r.answer_noise < 1.5 * truth,
            "truth {truth}: fitted {}",
            r.answer_noise
        );
    }
    // answers that follow the levels exactly: the default prior keeps sigma small
    let mut m = noise_fitting_model(NoisePrior::default());
    let answers = noisy_answers(0.0, 400, 3);
    for (a, b, l) in &answers {
        m.add(a, b, *l).unwrap();
    }
    let r = m.fit_hyperparameters().unwrap();
    eprintln!("truth 0: fitted sigma {}", r.answer_noise);
    assert!(r.answer_noise < 0.05, "fitted {}", r.answer_noise);
}

#[test]
fn the_fitted_noise_is_a_maximum_of_the_objective() {
    let mut m = noise_fitting_model(NoisePrior::default());
    for (a, b, l) in noisy_answers(0.4, 300, 7) {
        m.add(&a, &b, l).unwrap();
    }
    let r = m.fit_hyperparameters().unwrap();
    let prior = NoisePrior::default();
    let objective = |s: f64| {
        let mut m2 = m.clone();
        m2.set_answer_noise(s).unwrap();
        m2.log_evidence_with(EvidenceApproximation::Ep).unwrap() - 0.5 * (s / prior.scale).powi(2)
    };
    let best = objective(r.answer_noise);
    for f in [0.9, 1.1] {
        assert!(
            objective(r.answer_noise * f) <= best + 1e-3,
            "sigma {} x {f} is better",
            r.answer_noise
        );
    }
}

#[test]
fn bad_answer_noise_is_an_error_that_changes_nothing() {
    let (mut m, _) = random_model(8, 2, 20, 10, UncertaintyLevels::new(DESIGNED).unwrap(), 0.6);
    let before = m.to_json();
    for bad in [f64::NAN, f64::INFINITY, -0.1, 1e7] {
        let e = m.set_answer_noise(bad).unwrap_err();
        assert!(
            matches!(
                e,
                UuplError::InvalidParameter {
                    name: "answer_noise",
                    ..
                }
            ),
            "{bad}: {e}"
        );
        assert_eq!(m.to_json(), before);
    }
    // fitting the noise needs the EP evidence
    let laplace = HyperparameterOptions {
        approximation: EvidenceApproximation::Laplace,
        answer_noise: NoiseFit::On(NoisePrior::default()),
        ..HyperparameterOptions::default()
    };
    assert!(m.set_hyperparameter_options(laplace).is_err());
    let bad_prior = HyperparameterOptions {
        answer_noise: NoiseFit::On(NoisePrior { scale: 0.0 }),
        ..HyperparameterOptions::default()
    };
    assert!(m.set_hyperparameter_options(bad_prior).is_err());
    assert_eq!(m.to_json(), before);
}

#[test]
fn the_answer_noise_round_trips_in_the_file_and_older_versions_refuse_it() {
    let (mut m, _) = random_model(9, 2, 20, 10, UncertaintyLevels::new(DESIGNED).unwrap(), 0.6);
    m.set_answer_noise(0.21).unwrap();
    let json = m.to_json();
    let back = PreferenceModel::<Rbf>::from_json(&json).unwrap();
    assert_eq!(back.answer_noise(), 0.21);
    assert_eq!(back.to_json(), json);
    let v5 = json.replace(&format!("\"version\":{MODEL_VERSION}"), "\"version\":5");
    assert_ne!(v5, json, "the file names its version");
    let e = PreferenceModel::<Rbf>::from_json(&v5).unwrap_err();
    assert!(e.to_string().contains("answer_noise"), "{e}");
    let negative = json.replace("\"answer_noise\":0.21", "\"answer_noise\":-1.0");
    let e = PreferenceModel::<Rbf>::from_json(&negative).unwrap_err();
    assert!(e.to_string().contains("answer_noise"), "{e}");
}

#[test]
fn point_space_and_pair_space_agree_on_the_noisy_evidence() {
    let answers = noisy_answers(0.3, 200, 11);
    let mut spaces = Vec::new();
    for space in [SolverSpace::Pair, SolverSpace::Point] {
        let mut m = PreferenceModel::new(
            Rbf::from_lengthscale(0.2).unwrap(),
            UncertaintyLevels::new(DESIGNED).unwrap(),
        )
        .with_newton(NewtonOptions {
            space,
            ..NewtonOptions::default()
        })
        .unwrap();
        m.set_answer_noise(0.3).unwrap();
        for (a, b, l) in &answers {
            m.add(a, b, *l).unwrap();
        }
        assert_eq!(m.fit_report().space, space);
        spaces.push((
            m.log_evidence_with(EvidenceApproximation::Ep).unwrap(),
            m.log_evidence_noise_gradient(EvidenceApproximation::Ep)
                .unwrap(),
        ));
    }
    let ((z1, g1), (z2, g2)) = (spaces[0], spaces[1]);
    assert!((z1 - z2).abs() < 1e-3 * (1.0 + z1.abs()), "{z1} vs {z2}");
    assert!((g1 - g2).abs() < 1e-2 * (1.0 + g1.abs()), "{g1} vs {g2}");
}

/// The default, [`NoiseFit::Auto`]: the noise is fitted when there are many answers over
/// few items (Newton's point-space rule), and stays 0 when every answer brings new
/// points (as in active learning), and with the Laplace evidence.
#[test]
fn auto_fits_the_noise_only_with_many_answers_over_few_items() {
    let defaults = HyperparameterOptions::default();
    assert_eq!(defaults.answer_noise, NoiseFit::Auto(NoisePrior::default()));
    let fixed = HyperparameterOptions {
        schedule: FitSchedule::Fixed,
        ..defaults
    };
    // 400 noisy answers over 25 items: fitted
    let mut items = PreferenceModel::paper_for(&[(0.0, 1.0)])
        .unwrap()
        .with_hyperparameter_options(fixed)
        .unwrap();
    for (a, b, l) in noisy_answers(0.3, 400, 12) {
        items.add(&a, &b, l).unwrap();
    }
    assert!(fixed.noise_prior_for(items.answer_facts()).is_some());
    let r = items.fit_hyperparameters().unwrap();
    assert!(r.answer_noise > 0.05, "{r:?}");
    // answers each between two fresh points: not fitted
    let mut r2 = rng(13);
    let mut fresh = PreferenceModel::paper_for(&[(0.0, 1.0)])
        .unwrap()
        .with_hyperparameter_options(fixed)
        .unwrap();
    for _ in 0..120 {
        let (a, b): (f64, f64) = (r2.random(), r2.random());
        let l = Level::from_number(r2.random_range(1..=4)).unwrap();
        fresh.add(&[a], &[b], l).unwrap();
    }
    assert!(fixed.noise_prior_for(fresh.answer_facts()).is_none());
    assert_eq!(fresh.fit_hyperparameters().unwrap().answer_noise, 0.0);
    // the Laplace evidence has no noise gradient: Auto does not fit, On is refused
    let laplace = HyperparameterOptions {
        approximation: EvidenceApproximation::Laplace,
        ..fixed
    };
    laplace.validate().unwrap();
    assert!(laplace.noise_prior_for(items.answer_facts()).is_none());
}
