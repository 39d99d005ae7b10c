//! The kernel's prior variance: its evidence gradient against finite differences, its
//! fit under graded answers (where the cuts fix the scale of `f`) against the variance
//! of the GP that drew the utility, that it stays put where it is not identifiable, bad
//! priors, one-sided answers, and the model file.

mod common;

use common::*;
use rand::Rng;
use uupl_core::likelihood::{DEFAULT_GRADED_CUTS, DEFAULT_GRADED_WIDTH};
use uupl_core::{
    AnyKernel, AnyLikelihood, EvidenceApproximation, FitSchedule, Graded, HyperparameterOptions,
    Kernel, LengthscalePrior, Level, Matern, NewtonOptions, Nu, PreferenceModel, Rbf, SolverSpace,
    UncertaintyLevels, UuplError, VarianceFit, VariancePrior,
};

const DESIGNED: [f64; 4] = [0.73, 0.22, 0.077, 0.008];

fn kernels() -> Vec<AnyKernel> {
    vec![
        Rbf::from_lengthscale(0.9).unwrap().into(),
        Rbf::ard_from_lengthscales(&[0.7, 1.3]).unwrap().into(),
        Matern::new(Nu::Half, 1.2).unwrap().into(),
        Matern::new(Nu::ThreeHalves, 1.1).unwrap().into(),
        Matern::ard(Nu::FiveHalves, &[0.7, 1.3]).unwrap().into(),
    ]
}

fn model_with(
    kernel: AnyKernel,
    likelihood: AnyLikelihood,
    levels: [f64; 4],
    space: SolverSpace,
    answers: &[Answer],
) -> PreferenceModel<AnyKernel> {
    let mut m = PreferenceModel::new(kernel, UncertaintyLevels::new(levels).unwrap())
        .with_likelihood(likelihood)
        .unwrap()
        .with_newton(NewtonOptions {
            space,
            ..NewtonOptions::default()
        })
        .unwrap();
    for (a, b, l) in answers {
        m.add(a, b, *l).unwrap();
    }
    m
}

/// `d ln Z / d ln v` against central differences of the evidence, for every kernel
/// family, the probit and the graded likelihood, both approximations, in pair space and
/// in point space (repeated pairs of few items).
#[test]
fn variance_gradient_matches_finite_differences() {
    let h: f64 = 1e-4;
    let likelihoods = [
        (AnyLikelihood::default(), DESIGNED),
        (AnyLikelihood::Graded(Graded::default()), [1.0; 4]),
    ];
    for (seed, pool, space) in [
        (4u64, 40usize, SolverSpace::Pair),
        (6, 6, SolverSpace::Point),
    ] {
        let (_, answers) = random_model(
            seed,
            2,
            40,
            pool,
            UncertaintyLevels::constant(1.0).unwrap(),
            0.6,
        );
        for k in kernels() {
            for (lik, levels) in &likelihoods {
                for approx in [EvidenceApproximation::Ep, EvidenceApproximation::Laplace] {
                    for v in [0.3, 2.0] {
                        let at = |v: f64| {
                            model_with(
                                k.with_signal_variance(v).unwrap(),
                                *lik,
                                *levels,
                                space,
                                &answers,
                            )
                        };
                        let m = at(v);
                        assert_eq!(m.fit_report().space, space);
                        let g = m.log_evidence_variance_gradient(approx).unwrap();
                        let z = |v: f64| at(v).log_evidence_with(approx).unwrap();
                        let fd = (z(v * h.exp()) - z(v * (-h).exp())) / (2.0 * h);
                        assert!(
                            (g - fd).abs() < 1e-4 * (1.0 + fd.abs()),
                            "pool {pool} {} {lik:?} {approx:?} {:?} v {v}: {g} vs FD {fd}",
                            k.kind(),
                            m.fit_report().space
                        );
                    }
                }
            }
        }
    }
}

/// A draw of a GP with RBF kernel (variance `v0`, lengthscale `l0`) at `items`
/// (textbook Cholesky with a small jitter).
fn gp_draw(items: &[f64], v0: f64, l0: f64, r: &mut impl Rng) -> Vec<f64> {
    let n = items.len();
    let mut c = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..=i {
            let d = (items[i] - items[j]) / l0;
            let mut s = v0 * (-0.5 * d * d).exp() + if i == j { 1e-9 } else { 0.0 };
            for k in 0..j {
                s -= c[i * n + k] * c[j * n + k];
            }
            c[i * n + j] = if i == j { s.sqrt() } else { s / c[j * n + j] };
        }
    }
    let z: Vec<f64> = (0..n).map(|_| normal(r)).collect();
    (0..n)
        .map(|i| (0..=i).map(|k| c[i * n + k] * z[k]).sum())
        .collect()
}

/// A standard normal draw (Box-Muller).
fn normal(r: &mut impl Rng) -> f64 {
    let (u1, u2): (f64, f64) = (1.0 - r.random::<f64>(), r.random());
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Graded answers drawn from the graded likelihood itself about utility values `f` at
/// `items`: `y = f_i - f_j + w eps`, the side by the sign of `y` and the level by the
/// cut `|y|` falls between.
fn graded_answers_about(items: &[f64], f: &[f64], n: usize, r: &mut impl Rng) -> Vec<Answer> {
    let [c1, c2, c3] = DEFAULT_GRADED_CUTS;
    (0..n)
        .map(|_| {
            let i = r.random_range(0..items.len());
            let j = (i + r.random_range(1..items.len())) % items.len();
            let y = f[i] - f[j] + DEFAULT_GRADED_WIDTH * normal(r);
            let level = match y.abs() {
                g if g >= c1 => Level::VeryConfident,
                g if g >= c2 => Level::Confident,
                g if g >= c3 => Level::Uncertain,
                _ => Level::VeryUncertain,
            };
            let (a, b) = if y >= 0.0 { (i, j) } else { (j, i) };
            (vec![items[a]], vec![items[b]], level)
        })
        .collect()
}

/// Graded answers about a smooth utility of amplitude `amplitude` on 30 items of `[0, 1]`.
fn graded_answers(amplitude: f64, n: usize, seed: u64) -> Vec<Answer> {
    let items: Vec<f64> = (0..30).map(|i| i as f64 / 29.0).collect();
    let f: Vec<f64> = items
        .iter()
        .map(|x| amplitude * ((5.0 * x).sin() + 0.5 * x))
        .collect();
    graded_answers_about(&items, &f, n, &mut rng(seed))
}

fn graded_fitting_model(variance: VarianceFit) -> PreferenceModel<Rbf> {
    let bounds = [(0.0, 1.0)];
    let centre = LengthscalePrior::default().centre(&bounds).unwrap();
    PreferenceModel::new(
        Rbf::ard_from_lengthscales(&centre).unwrap(),
        UncertaintyLevels::constant(1.0).unwrap(),
    )
    .with_bounds(&bounds)
    .unwrap()
    .with_likelihood(AnyLikelihood::Graded(Graded::default()))
    .unwrap()
    .with_hyperparameter_options(HyperparameterOptions {
        schedule: FitSchedule::Fixed,
        variance,
        ..HyperparameterOptions::default()
    })
    .unwrap()
}

/// Answers about draws of a GP with known variance and lengthscale 0.1 (60 items of
/// `[0, 1]`, 1000 graded answers): the fit brings the lengthscale back within 20% and
/// the variance within a factor 3, for variances a factor 16 apart. These seeds give
/// 0.50 for 0.25 and 4.4 for 4 (lengthscales 0.102 and 0.110); other draws (numpy) gave
/// 0.24-0.28 for 0.25 and 1.4-2.0 for 4. At a large variance most answers are "very
/// confident" and say only that the gap is large, so the prior's median 1 pulls the fit
/// down; the variance of one draw over the box is itself uncertain by tens of percent.
#[test]
fn fitted_variance_comes_back_near_the_variance_of_the_gp_that_drew_the_utility() {
    let items: Vec<f64> = (0..60).map(|i| i as f64 / 59.0).collect();
    let mut fitted = Vec::new();
    for (v0, seed) in [(0.25, 1), (4.0, 2)] {
        let mut r = rng(seed);
        let f = gp_draw(&items, v0, 0.1, &mut r);
        let mut m = graded_fitting_model(VarianceFit::default());
        for (a, b, l) in graded_answers_about(&items, &f, 1000, &mut r) {
            m.add(&a, &b, l).unwrap();
        }
        let rep = m.fit_hyperparameters().unwrap();
        eprintln!(
            "v0 {v0}: fitted variance {:.3}, lengthscale {:?}",
            rep.variance, rep.lengthscales
        );
        assert_eq!(rep.variance, m.kernel().variance());
        assert!(
            rep.variance > v0 / 3.0 && rep.variance < 3.0 * v0,
            "v0 {v0}: fitted {}",
            rep.variance
        );
        let l = rep.lengthscales[0];
        assert!(l > 0.08 && l < 0.12, "v0 {v0}: lengthscale {l}");
        fitted.push(rep.variance);
    }
    assert!(fitted[1] > 4.0 * fitted[0], "{fitted:?}");
}

#[test]
fn the_fitted_variance_is_a_maximum_of_the_objective() {
    let mut m = graded_fitting_model(VarianceFit::default());
    for (a, b, l) in graded_answers(1.0, 200, 7) {
        m.add(&a, &b, l).unwrap();
    }
    let r = m.fit_hyperparameters().unwrap();
    let prior = VariancePrior::default();
    let objective = |v: f64| {
        let k = m.kernel().clone().with_variance(v).unwrap();
        let mut m2 = m.clone();
        m2.set_hyperparameters(k, *m.levels()).unwrap();
        let z = (v.ln() - prior.loc) / prior.scale;
        m2.log_evidence_with(EvidenceApproximation::Ep).unwrap() - 0.5 * z * z
    };
    let best = objective(r.variance);
    for f in [0.9, 1.1] {
        assert!(
            objective(r.variance * f) <= best + 1e-3,
            "variance {} x {f} is better",
            r.variance
        );
    }
}

/// Under the probit likelihood with designed levels `v` is not identifiable and is never
/// fitted; under graded answers `VarianceFit::Off` keeps it too.
#[test]
fn the_variance_is_fitted_only_where_the_answers_fix_the_scale() {
    let answers = graded_answers(0.5, 150, 3);
    let mut probit = PreferenceModel::paper_for(&[(0.0, 1.0)]).unwrap();
    let mut off = graded_fitting_model(VarianceFit::Off);
    let mut on = graded_fitting_model(VarianceFit::default());
    for m in [&mut probit, &mut off, &mut on] {
        for (a, b, l) in &answers {
            m.add(a, b, *l).unwrap();
        }
    }
    let rp = probit.fit_hyperparameters().unwrap();
    let ro = off.fit_hyperparameters().unwrap();
    let rn = on.fit_hyperparameters().unwrap();
    assert_eq!((rp.variance, probit.kernel().variance()), (1.0, 1.0));
    assert_eq!((ro.variance, off.kernel().variance()), (1.0, 1.0));
    // the fit moves the variance, and its objective is at least the one at v = 1
    assert!(rn.variance != 1.0, "{}", rn.variance);
    assert!(rn.log_evidence + rn.log_prior >= ro.log_evidence + ro.log_prior - 1e-6);
}

#[test]
fn bad_variance_priors_are_refused_by_name_and_change_nothing() {
    let mut m = graded_fitting_model(VarianceFit::default());
    for (a, b, l) in graded_answers(1.0, 20, 5) {
        m.add(&a, &b, l).unwrap();
    }
    let before = m.to_json();
    for (loc, scale) in [
        (0.0, 0.0),
        (0.0, -1.0),
        (f64::NAN, 1.0),
        (0.0, f64::INFINITY),
    ] {
        let bad = HyperparameterOptions {
            variance: VarianceFit::Auto(VariancePrior { loc, scale }),
            ..HyperparameterOptions::default()
        };
        let e = m.set_hyperparameter_options(bad).unwrap_err();
        assert!(
            matches!(
                e,
                UuplError::InvalidParameter {
                    name: "variance prior",
                    ..
                }
            ),
            "{loc} {scale}: {e}"
        );
        assert_eq!(m.to_json(), before);
    }
    assert!(m.kernel().clone().with_signal_variance(0.0).is_err());
    assert!(m.kernel().clone().with_signal_variance(f64::NAN).is_err());
}

/// The setting is stored in the model file; a file written before it existed (no
/// `variance` key in its evidence options) loads with the variance not fitted, as it was
/// then.
#[test]
fn the_variance_setting_round_trips_and_older_files_keep_the_variance() {
    let mut m = graded_fitting_model(VarianceFit::default());
    for (a, b, l) in graded_answers(1.0, 30, 6) {
        m.add(&a, &b, l).unwrap();
    }
    m.fit_hyperparameters().unwrap();
    let json = m.to_json();
    let back = PreferenceModel::<Rbf>::from_json(&json).unwrap();
    assert_eq!(back.to_json(), json);
    assert_eq!(back.kernel().variance(), m.kernel().variance());
    assert_eq!(
        back.hyperparameter_options().variance,
        VarianceFit::default()
    );
    let key = ",\"variance\":{\"auto\":{\"loc\":0.0,\"scale\":1.0}}";
    assert!(json.contains(key), "{json}");
    let older = PreferenceModel::<Rbf>::from_json(&json.replace(key, "")).unwrap();
    assert_eq!(older.hyperparameter_options().variance, VarianceFit::Off);
}

/// Answers that all say "very confident" (every gap above the top cut, which any large
/// enough `f` explains) or all "very uncertain" (every gap below the lowest cut, which a
/// flat `f` explains): the evidence only levels off in `v`, so the prior keeps the fit
/// finite, on the right side of its median, and the model keeps predicting.
#[test]
fn one_sided_answers_give_a_finite_variance_on_the_right_side() {
    for (level, above) in [(Level::VeryConfident, true), (Level::VeryUncertain, false)] {
        let mut m = graded_fitting_model(VarianceFit::default());
        let mut r = rng(9);
        for _ in 0..30 {
            let (a, b): (f64, f64) = (r.random_range(0.0..1.0), r.random_range(0.0..1.0));
            // the person likes larger x
            let (w, l) = if a > b { (a, b) } else { (b, a) };
            m.add(&[w], &[l], level).unwrap();
        }
        let rep = m.fit_hyperparameters().unwrap();
        let v = rep.variance;
        eprintln!(
            "{level:?}: variance {v}, lengthscale {:?}",
            rep.lengthscales
        );
        assert!(v.is_finite() && v > 1e-4 && v < 1e4, "{level:?}: {v}");
        assert_eq!(v > 1.0, above, "{level:?}: {v}");
        let mu = m
            .predict_mean(uupl_core::Points::new(&[0.1, 0.9], 1).unwrap())
            .unwrap();
        assert!(mu[1] > mu[0], "{level:?}: {mu:?}");
    }
}
