//! The Laplace evidence, its hyperparameter gradient against finite differences for every
//! kernel, and lengthscale fitting.

mod common;

use common::*;
use rand::Rng;
use uupl_core::{
    AnyKernel, EvidenceApproximation, FitSchedule, HyperparameterOptions, Kernel, Level, Matern,
    NoiseFit, NoisePrior, Nu, PreferenceModel, QueryGoal, QueryOptions, Rbf, UncertaintyLevels,
    UuplError, HEDGE_CENTRE, HEDGE_STEPS,
};

fn kernels(d: usize) -> Vec<AnyKernel> {
    let ls: Vec<f64> = (0..d).map(|i| 0.7 + 0.6 * i as f64).collect();
    let mut out: Vec<AnyKernel> = vec![
        Rbf::from_lengthscale(0.9).unwrap().into(),
        Rbf::ard_from_lengthscales(&ls).unwrap().into(),
    ];
    for nu in [Nu::Half, Nu::ThreeHalves, Nu::FiveHalves] {
        out.push(Matern::new(nu, 1.1).unwrap().into());
        out.push(Matern::ard(nu, &ls).unwrap().into());
    }
    out
}

/// A model under `kernel` with the answers of `random_model(seed, ...)`.
fn model_with(kernel: AnyKernel, seed: u64, u: [f64; 4]) -> PreferenceModel<AnyKernel> {
    let (_, answers) = random_model(seed, 2, 25, 12, UncertaintyLevels::new(u).unwrap(), 0.6);
    let mut m = PreferenceModel::new(kernel, UncertaintyLevels::new(u).unwrap());
    for (a, b, l) in &answers {
        m.add(a, b, *l).unwrap();
    }
    m
}

fn evidence_with(m: &PreferenceModel<AnyKernel>, theta: &[f64], scale: f64) -> f64 {
    let mut m2 = m.clone();
    let u = m.levels().as_array().map(|u| u * scale);
    m2.set_hyperparameters(
        m.kernel().with_log_lengthscales(theta).unwrap(),
        UncertaintyLevels::new(u).unwrap(),
    )
    .unwrap();
    m2.log_evidence().unwrap()
}

#[test]
fn evidence_gradient_matches_finite_differences_for_every_kernel() {
    let h: f64 = 1e-5;
    for (seed, u) in [(1, [0.7; 4]), (2, [0.2, 0.5, 1.0, 2.0]), (3, [1.4; 4])] {
        for k in kernels(2) {
            let m = model_with(k, seed, u);
            let g = m.log_evidence_gradient().unwrap();
            let theta = m.kernel().log_lengthscales();
            assert_eq!(g.len(), theta.len());
            for j in 0..theta.len() {
                let (mut tp, mut tm) = (theta.clone(), theta.clone());
                tp[j] += h;
                tm[j] -= h;
                let fd = (evidence_with(&m, &tp, 1.0) - evidence_with(&m, &tm, 1.0)) / (2.0 * h);
                assert!(
                    (g[j] - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                    "seed {seed} {}: d/d ln l_{j} {} vs FD {fd}",
                    m.kernel().kind(),
                    g[j]
                );
            }
            let ds = m.log_evidence_scale_derivative().unwrap();
            let fd = (evidence_with(&m, &theta, h.exp()) - evidence_with(&m, &theta, (-h).exp()))
                / (2.0 * h);
            assert!(
                (ds - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                "seed {seed}: d/d ln s {ds} vs FD {fd}"
            );
        }
    }
}

/// The EP gradient, the criterion of every fit, matches central differences of the EP
/// evidence for every kernel, isotropic and ARD (radial kernels take the column-wise
/// path of `Kernel::radial_slope`); a duplicated point puts pairs at distance 0, where
/// the Matern 1/2 slope is singular.
#[test]
fn ep_evidence_gradient_matches_finite_differences_for_every_kernel() {
    let h: f64 = 1e-4;
    for (seed, u) in [(4, [0.7; 4]), (5, [0.73, 0.22, 0.077, 0.008])] {
        for k in kernels(2) {
            let mut m = model_with(k, seed, u);
            let first = m.points().row(0).to_vec();
            m.add(&first, &[0.3, -0.4], Level::Uncertain).unwrap();
            let what = format!("seed {seed} {}", m.kernel().kind());
            assert_gradient_matches_differences(&m, EvidenceApproximation::Ep, h, &what);
        }
    }
}

#[test]
fn evidence_of_one_comparison_matches_quadrature() {
    // one comparison: Z = int Phi((f_a - f_b)/u) N(f; 0, K) df = Phi(0) exactly (symmetry),
    // and the Laplace value must be close to ln 0.5
    let k = Rbf::from_gamma(0.5).unwrap();
    let mut m = PreferenceModel::new(k, UncertaintyLevels::constant(1.0).unwrap());
    m.add(&[0.0], &[1.0], Level::Confident).unwrap();
    let e = m.log_evidence().unwrap();
    assert!(
        (e - 0.5f64.ln()).abs() < 0.05,
        "Laplace ln Z = {e}, exact ln 0.5"
    );
}

/// Answers from a GP draw with ARD lengthscales `ls` (unit cube, 2-D), by a deterministic
/// answerer with confidence from the gap.
fn gp_answers(ls: [f64; 2], n: usize, seed: u64) -> Vec<(Vec<f64>, Vec<f64>, Level)> {
    // a GP draw through 400 random Fourier features of the RBF kernel with lengthscales ls
    let mut r = rng(seed);
    let feats: Vec<([f64; 2], f64, f64)> = (0..400)
        .map(|_| {
            let g = |r: &mut rand_chacha::ChaCha8Rng| {
                let u: f64 = r.random_range(f64::EPSILON..1.0);
                let v: f64 = r.random();
                (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
            };
            let w = [g(&mut r) / ls[0], g(&mut r) / ls[1]];
            (w, r.random_range(0.0..std::f64::consts::TAU), g(&mut r))
        })
        .collect();
    let f = |x: &[f64]| -> f64 {
        feats
            .iter()
            .map(|(w, b, a)| a * (w[0] * x[0] + w[1] * x[1] + b).cos())
            .sum::<f64>()
            * (2.0 / 400.0f64).sqrt()
    };
    (0..n)
        .map(|_| {
            let a = vec![r.random_range(0.0..1.0), r.random_range(0.0..1.0)];
            let b = vec![r.random_range(0.0..1.0), r.random_range(0.0..1.0)];
            let gap = f(&a) - f(&b);
            let level = level_of(gap);
            if gap >= 0.0 {
                (a, b, level)
            } else {
                (b, a, level)
            }
        })
        .collect()
}

#[test]
fn fitted_lengthscales_recover_the_truth() {
    // a function that varies along x0 (l = 0.15) and hardly along x1 (l = 2): the fit must
    // order them and put the short one within a factor 2 of the truth, from 200 answers
    let truth = [0.15, 2.0];
    let kernel = Rbf::ard_from_lengthscales(&[0.5, 0.5]).unwrap();
    let levels = UncertaintyLevels::design(&kernel).unwrap();
    for seed in [1, 2] {
        let mut m = PreferenceModel::new(kernel.clone(), levels)
            .with_bounds(&[(0.0, 1.0), (0.0, 1.0)])
            .unwrap();
        for (a, b, l) in gp_answers(truth, 200, seed) {
            m.add(&a, &b, l).unwrap();
        }
        let r = m.fit_hyperparameters().unwrap();
        let l = &r.lengthscales;
        assert!(
            l[0] > truth[0] / 2.0 && l[0] < truth[0] * 2.0,
            "seed {seed}: l0 = {} (truth {})",
            l[0],
            truth[0]
        );
        assert!(l[1] > 4.0 * l[0], "seed {seed}: {l:?}");
        assert!(r.evaluations >= r.starts);
        eprintln!("seed {seed}: fitted lengthscales {l:?} (truth {truth:?})");
        // the fit is a maximum: no coordinate move of 5% improves the objective
        // (the unit cube is [0, 1]^2, so unit-cube and model log-lengthscales coincide)
        let obj = |m: &PreferenceModel<Rbf>| {
            let prior = uupl_core::LengthscalePrior::default();
            m.log_evidence_with(EvidenceApproximation::Ep).unwrap()
                + prior.log_density(&m.kernel().log_lengthscales(), 2).0
        };
        let best = obj(&m);
        for j in 0..2 {
            for step in [-0.05f64, 0.05] {
                let mut theta = m.kernel().log_lengthscales();
                theta[j] += step;
                let mut m2 = m.clone();
                m2.set_hyperparameters(m.kernel().with_log_lengthscales(&theta).unwrap(), levels)
                    .unwrap();
                assert!(
                    obj(&m2) <= best + 1e-6,
                    "seed {seed}: not a maximum along {j}"
                );
            }
        }
    }
}

#[test]
fn scheduled_fits_run_when_due_and_fixed_never() {
    let kernel = Rbf::ard_from_lengthscales(&[0.5, 0.5]).unwrap();
    let levels = UncertaintyLevels::design(&kernel).unwrap();
    let answers = gp_answers([0.3, 0.3], 12, 9);
    for (schedule, fits_after) in [
        (FitSchedule::Fixed, vec![]),
        (FitSchedule::EveryAnswer, (1..=12).collect::<Vec<_>>()),
        (FitSchedule::Every(5), vec![5, 10]),
    ] {
        let opts = HyperparameterOptions {
            schedule,
            ..HyperparameterOptions::default()
        };
        let mut m = PreferenceModel::new(kernel.clone(), levels)
            .with_bounds(&[(0.0, 1.0), (0.0, 1.0)])
            .unwrap()
            .with_hyperparameter_options(opts)
            .unwrap();
        let mut fitted = vec![];
        let mut last = m.kernel().clone();
        for (i, (a, b, l)) in answers.iter().enumerate() {
            m.add(a, b, *l).unwrap();
            if *m.kernel() != last {
                fitted.push(i + 1);
                last = m.kernel().clone();
            }
        }
        // a due fit may land where it started only by accident; here every one moves
        assert_eq!(fitted, fits_after, "{schedule:?}");
        assert_eq!(m.hyperparameter_report().is_some(), !fits_after.is_empty());
    }
}

#[test]
fn a_fit_without_answers_or_with_bad_options_is_an_error_that_changes_nothing() {
    let kernel = Rbf::ard_from_lengthscales(&[0.5, 0.5]).unwrap();
    let levels = UncertaintyLevels::design(&kernel).unwrap();
    let mut m = PreferenceModel::new(kernel.clone(), levels);
    assert!(matches!(
        m.fit_hyperparameters(),
        Err(UuplError::Empty { .. })
    ));
    assert_eq!(m.kernel(), &kernel);
    let bad = HyperparameterOptions {
        schedule: FitSchedule::Every(0),
        ..HyperparameterOptions::default()
    };
    assert!(m.clone().with_hyperparameter_options(bad).is_err());
    assert!(m.set_hyperparameter_options(bad).is_err());
    let bad_prior = HyperparameterOptions {
        prior: Some(uupl_core::LengthscalePrior {
            loc: 0.0,
            loc_per_ln_dim: 0.5,
            scale: f64::NAN,
            ard_scale: None,
        }),
        ..HyperparameterOptions::default()
    };
    assert!(m.set_hyperparameter_options(bad_prior).is_err());
    let bad_ard = HyperparameterOptions {
        prior: Some(uupl_core::LengthscalePrior {
            ard_scale: Some(0.0),
            ..uupl_core::LengthscalePrior::default()
        }),
        ..HyperparameterOptions::default()
    };
    assert!(m.set_hyperparameter_options(bad_ard).is_err());
    assert_eq!(m.hyperparameter_options().schedule, FitSchedule::Fixed);
    for bounds in [
        vec![(0.0, 1.0)],
        vec![(0.0, 1.0), (1.0, 1.0)],
        vec![(0.0, 1.0), (0.0, f64::NAN)],
        vec![],
    ] {
        assert!(m.clone().with_bounds(&bounds).is_err(), "{bounds:?}");
    }
}

#[test]
fn a_restart_at_the_warm_start_is_not_run_twice() {
    // an exploring fit's first restart descends from the best basin of a scan of the
    // prior's quantiles; a model whose warm start is already there would repeat that run
    // exactly, so it is skipped; from anywhere else all three starts run. The basin is
    // recomputed here from the public evidence and prior (independently of the fit).
    let answers = gp_answers([0.3, 0.6], 40, 5);
    let bounds = [(0.0, 1.0), (0.0, 1.0)];
    let prior = uupl_core::LengthscalePrior::default();
    let centre = prior.centre(&bounds).unwrap();
    let model_at = |ls: &[f64]| {
        let kernel = Rbf::ard_from_lengthscales(ls).unwrap();
        let levels = UncertaintyLevels::design(&kernel).unwrap();
        let mut m = PreferenceModel::new(kernel, levels)
            .with_bounds(&bounds)
            .unwrap();
        for (a, b, l) in &answers {
            m.add(a, b, *l).unwrap();
        }
        m
    };
    // the levels stay those designed at the centre, as in a fit
    let levels = UncertaintyLevels::design(&Rbf::ard_from_lengthscales(&centre).unwrap()).unwrap();
    let scan: Vec<(f64, Vec<f64>)> = [-2.0, -1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0]
        .iter()
        .map(|z: &f64| {
            let ls: Vec<f64> = centre.iter().map(|c| c * (prior.scale * z).exp()).collect();
            let mut m = model_at(&ls);
            m.set_levels(levels).unwrap();
            let unit: Vec<f64> = ls.iter().map(|l| l.ln()).collect();
            let cost = -(m.log_evidence().unwrap() + prior.log_density(&unit, 2).0);
            (cost, ls)
        })
        .collect();
    let best = (0..scan.len())
        .filter(|&i| {
            (i == 0 || scan[i].0 <= scan[i - 1].0)
                && (i + 1 == scan.len() || scan[i].0 <= scan[i + 1].0)
        })
        .min_by(|&i, &j| scan[i].0.total_cmp(&scan[j].0))
        .unwrap();
    let fit_from = |ls: &[f64]| {
        let mut m = model_at(ls);
        m.set_levels(levels).unwrap();
        m.fit_hyperparameters().unwrap()
    };
    let r = fit_from(&scan[best].1);
    assert_eq!(r.starts, 2, "{r:?}");
    let s = fit_from(&[0.9, 0.9]);
    assert_eq!(s.starts, 3, "{s:?}");
    assert!(r.evaluations < s.evaluations, "{r:?} {s:?}");
}

/// The lengthscale posterior along the common scale is the fit objective `ln Z_EP + ln p`,
/// normalised: recomputed here from `log_evidence_with(Ep)` and the prior's density at
/// each scaled kernel.
#[test]
fn lengthscale_hypotheses_are_the_normalised_posterior_along_the_scale() {
    let bounds = [(0.0, 1.0), (0.0, 1.0)];
    let mut m = graded_fitting(Rbf::ard_from_lengthscales(&[0.4, 0.4]).unwrap(), &bounds).unwrap();
    assert!(matches!(
        m.lengthscale_hypotheses(),
        Err(UuplError::Empty { .. })
    ));
    for (a, b, l) in gp_answers([0.2, 0.5], 30, 4) {
        m.add(&a, &b, l).unwrap();
    }
    let h = m.lengthscale_hypotheses().unwrap();
    assert!(h.iter().any(|&(f, _)| f == 1.0));
    let total: f64 = h.iter().map(|&(_, w)| w).sum();
    assert!((total - 1.0).abs() < 1e-12);
    let prior = m.hyperparameter_options().prior.unwrap();
    let theta = m.kernel().log_lengthscales();
    let log_post = |factor: f64| -> f64 {
        let shifted: Vec<f64> = theta.iter().map(|t| t + factor.ln()).collect();
        let mut mk = m.clone();
        mk.set_hyperparameters(
            m.kernel().with_log_lengthscales(&shifted).unwrap(),
            *m.levels(),
        )
        .unwrap();
        // unit-cube log-lengthscales are the same as the user's here (unit box)
        mk.log_evidence_with(EvidenceApproximation::Ep).unwrap() + prior.log_density(&shifted, 2).0
    };
    // the ratio of any two kept weights is the ratio of their posterior densities
    let base = log_post(h[0].0);
    for &(f, w) in &h[1..] {
        let expected = (log_post(f) - base).exp();
        let got = w / h[0].1;
        assert!(
            (got / expected - 1.0).abs() < 1e-4,
            "factor {f}: weight ratio {got}, posterior ratio {expected}"
        );
    }
    // the grid is exp(k s) for the prior's shared deviation s, from -2 s to 2 s
    for &(f, _) in &h {
        let k = f.ln() / prior.scale;
        assert!(
            (k - k.round()).abs() < 1e-12 && k.abs() <= 2.0 + 1e-12,
            "{f}"
        );
    }
}

/// The acquisition's hypotheses are the fit times `exp((t + HEDGE_CENTRE) s)` for `t` in
/// `HEDGE_STEPS` (one of them the fit itself, the others shorter) when it learns, and
/// `exp(t s)` for the other goals, weighted by the prior's density of the step whatever
/// the answers say; a model that does not fit, or holds no answers, or has averaging
/// switched off, scores at its own lengthscales alone.
#[test]
fn acquisition_hypotheses_are_the_prior_spread_near_the_fit() {
    let bounds = [(0.0, 1.0), (0.0, 1.0)];
    let kernel = Rbf::ard_from_lengthscales(&[0.4, 0.4]).unwrap();
    let mut m = graded_fitting(kernel.clone(), &bounds).unwrap();
    assert_eq!(m.acquisition_hypotheses(), vec![(1.0, 1.0)]);
    for (a, b, l) in gp_answers([0.2, 0.5], 30, 4) {
        m.add(&a, &b, l).unwrap();
    }
    let scale = m.hyperparameter_options().prior.unwrap().scale;
    let h = m.acquisition_hypotheses();
    assert_eq!(h.len(), HEDGE_STEPS.len());
    let norm: f64 = HEDGE_STEPS.iter().map(|t| (-0.5 * t * t).exp()).sum();
    for (&(f, w), t) in h.iter().zip(HEDGE_STEPS) {
        assert!(
            (f - (scale * (t + HEDGE_CENTRE)).exp()).abs() < 1e-12,
            "{f} {t}"
        );
        assert!(f <= 1.0, "the hedge leans short: {f}");
        assert!((w - (-0.5 * t * t).exp() / norm).abs() < 1e-12, "{w} {t}");
    }
    assert!(
        h.iter().any(|&(f, _)| f == 1.0),
        "the fit is one hypothesis: {h:?}"
    );
    assert_eq!(m.acquisition_hypotheses_for(QueryGoal::Learn), h);
    // the other goals hedge around the fit itself, with the same weights
    for goal in [QueryGoal::Best, QueryGoal::InformationGain] {
        let g = m.acquisition_hypotheses_for(goal);
        for (&(f, w), (t, &(_, wl))) in g.iter().zip(HEDGE_STEPS.iter().zip(&h)) {
            assert!((f - (scale * t).exp()).abs() < 1e-12, "{goal:?} {f} {t}");
            assert_eq!(w, wl);
        }
        let mut asks = m.clone();
        asks.set_query_options(QueryOptions {
            goal,
            ..m.query_options()
        })
        .unwrap();
        assert_eq!(asks.acquisition_hypotheses(), g, "the model's own goal");
    }
    // the same weights after different answers: the evidence does not enter
    let mut other = graded_fitting(kernel.clone(), &bounds).unwrap();
    for (a, b, l) in gp_answers([0.05, 2.0], 12, 9) {
        other.add(&a, &b, l).unwrap();
    }
    assert_eq!(other.acquisition_hypotheses(), h);
    let mut off = m.clone();
    off.set_query_options(QueryOptions {
        average_lengthscales: false,
        ..m.query_options()
    })
    .unwrap();
    assert_eq!(off.acquisition_hypotheses(), vec![(1.0, 1.0)]);
    let mut fixed = PreferenceModel::new(kernel, *m.levels());
    for (a, b, l) in gp_answers([0.2, 0.5], 5, 4) {
        fixed.add(&a, &b, l).unwrap();
    }
    assert_eq!(fixed.acquisition_hypotheses(), vec![(1.0, 1.0)]);
}

#[test]
fn the_reported_evidence_is_the_fitted_models_own() {
    // the report carries the ln Z of the fit's best evaluation (EP warm-started from the
    // previous evaluation's sites); recomputed from cold sites, or by Laplace, at the
    // kernel the model keeps, it must be the same number
    let kernel = Rbf::ard_from_lengthscales(&[0.5, 0.5]).unwrap();
    let levels = UncertaintyLevels::design(&kernel).unwrap();
    // (the answer noise is fitted by the EP evidence only)
    let fitted_noise = NoiseFit::On(NoisePrior::default());
    for (approximation, noise) in [
        (EvidenceApproximation::Ep, NoiseFit::Off),
        (EvidenceApproximation::Ep, fitted_noise),
        (EvidenceApproximation::Laplace, NoiseFit::Off),
    ] {
        let mut m = PreferenceModel::new(kernel.clone(), levels)
            .with_bounds(&[(0.0, 1.0), (0.0, 1.0)])
            .unwrap()
            .with_hyperparameter_options(HyperparameterOptions {
                schedule: FitSchedule::Fixed,
                approximation,
                answer_noise: noise,
                ..HyperparameterOptions::default()
            })
            .unwrap();
        for (a, b, l) in gp_answers([0.2, 0.6], 80, 4) {
            m.add(&a, &b, l).unwrap();
        }
        let r = m.fit_hyperparameters().unwrap();
        let again = m.log_evidence_with(approximation).unwrap();
        assert!(
            (r.log_evidence - again).abs() < 1e-6 * (1.0 + again.abs()),
            "{approximation:?} {noise:?}: reported {} recomputed {again}",
            r.log_evidence
        );
        assert_eq!(r.answer_noise, m.answer_noise());
    }
}

/// A graded model that fits its lengthscales (and variance) after every answer, starting
/// from `kernel`'s.
fn graded_fitting(kernel: Rbf, bounds: &[(f64, f64)]) -> uupl_core::Result<PreferenceModel> {
    uupl_core::ModelParams::new(kernel)
        .bounds(bounds)
        .likelihood(uupl_core::AnyLikelihood::Graded(
            uupl_core::Graded::default(),
        ))
        .hyperparameters(uupl_core::FitSchedule::EveryAnswer)
        .build()
}
