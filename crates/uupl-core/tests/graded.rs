//! The graded likelihood: the level as the size of the gap.
//!
//! Checked against independent computations: finite differences of its own `ln p`, a
//! dense Riemann sum for the Gaussian averages and the information gain, the eight
//! outcomes summing to one, the paper's level design for the default cuts, and the model
//! and its EP evidence running on it (gradient against finite differences).

use uupl_core::hyperparameters::EvidenceApproximation;
use uupl_core::levels::delta_f_lap;
use uupl_core::likelihood::{DEFAULT_GRADED_CUTS, DEFAULT_GRADED_WIDTH};
use uupl_core::{
    AnyLikelihood, Graded, Kernel, Level, Likelihood, Outcome, Points, PreferenceModel, Rbf,
    UncertaintyLevels,
};

const ZS: [f64; 9] = [-3.0, -0.7, -0.2, 0.0, 0.07, 0.2, 0.4, 0.9, 4.0];

fn graded() -> Graded {
    Graded::default()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn the_eight_outcomes_sum_to_one_and_the_levels_sum_to_the_side() {
    let g = graded();
    for z in ZS {
        let mut total = 0.0;
        for o in [Outcome::First, Outcome::Second] {
            let side: f64 = (0..4)
                .map(|l| g.level_log_prob(o, Level::ALL[l], z).unwrap().exp())
                .sum();
            let whole = g.log_prob(o, z).unwrap().exp();
            assert!(close(side, whole, 1e-12), "z {z}: {side} vs {whole}");
            total += side;
        }
        assert!(close(total, 1.0, 1e-12), "z {z}: {total}");
        assert!(g
            .level_terms(Outcome::Tie, Level::VeryConfident, z)
            .is_none());
    }
}

#[test]
fn level_terms_match_finite_differences_and_are_log_concave() {
    let g = Graded::new([0.9, 0.4, 0.1], 0.05).unwrap();
    let h = 1e-5;
    for level in 0..4 {
        for o in [Outcome::First, Outcome::Second] {
            for z in ZS.iter().map(|z| z * 0.5) {
                let t = g.level_terms(o, Level::ALL[level], z).unwrap();
                let lp = |x: f64| g.level_log_prob(o, Level::ALL[level], x).unwrap();
                let w = |x: f64| g.level_terms(o, Level::ALL[level], x).unwrap().w;
                let fd_g = (lp(z + h) - lp(z - h)) / (2.0 * h);
                let fd_w = -(lp(z + h) - 2.0 * lp(z) + lp(z - h)) / (h * h);
                let fd_s = (w(z + h) - w(z - h)) / (2.0 * h);
                assert!(
                    close(t.g, fd_g, 1e-5),
                    "g l{level} {o:?} z {z}: {} {fd_g}",
                    t.g
                );
                assert!(
                    close(t.w, fd_w, 2e-3),
                    "w l{level} {o:?} z {z}: {} {fd_w}",
                    t.w
                );
                assert!(close(t.w_slope, fd_s, 1e-4), "w' l{level} {o:?} z {z}");
                assert!(t.w >= 0.0);
            }
        }
    }
}

/// `E[p]`, `E[p t] / sd`, `E[p (t^2 - 1)] / v` by a dense midpoint sum over `t`.
fn dense_average(g: &Graded, o: Outcome, level: usize, m: f64, v: f64, u: f64) -> [f64; 3] {
    let sd = v.sqrt();
    let n = 200_000;
    let (lo, hi) = (-12.0, 12.0);
    let dt = (hi - lo) / n as f64;
    let mut z = [0.0; 3];
    for i in 0..n {
        let t = lo + (i as f64 + 0.5) * dt;
        let phi = (-0.5 * t * t).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let p = g
            .level_log_prob(o, Level::ALL[level], (m + sd * t) / u)
            .unwrap()
            .exp()
            * phi
            * dt;
        z[0] += p;
        z[1] += p * t;
        z[2] += p * (t * t - 1.0);
    }
    let d1 = z[1] / (z[0] * sd);
    [z[0].ln(), d1, z[2] / (z[0] * v) - d1 * d1]
}

#[test]
fn level_averages_match_a_dense_sum() {
    let g = graded();
    for (m, v, u) in [
        (0.0, 0.3, 1.0),
        (0.4, 0.05, 1.0),
        (-0.2, 1.5, 0.7),
        (1.2, 0.01, 2.0),
    ] {
        for level in 0..4 {
            for o in [Outcome::First, Outcome::Second] {
                let a = g.level_average(o, Level::ALL[level], m, v, u).unwrap();
                let [lz, d1, d2] = dense_average(&g, o, level, m, v, u);
                assert!(close(a.log_z, lz, 1e-6), "ln Z l{level} {o:?} m {m} v {v}");
                assert!(close(a.d1, d1, 1e-5), "d1 l{level} {o:?} m {m} v {v}");
                assert!(close(a.d2, d2, 1e-4), "d2 l{level} {o:?} m {m} v {v}");
            }
        }
    }
}

#[test]
fn information_gain_matches_a_dense_sum_and_its_limits() {
    let g = graded();
    for (dmu, var) in [(0.0f64, 0.5f64), (0.3, 0.1), (-1.0, 2.0), (0.05, 0.01)] {
        let sd = var.sqrt();
        let n = 100_000;
        let dt = 24.0 / n as f64;
        let (mut mean_p, mut cond) = ([0.0; 8], 0.0);
        for i in 0..n {
            let t = -12.0 + (i as f64 + 0.5) * dt;
            let w = (-0.5 * t * t).exp() / (2.0 * std::f64::consts::PI).sqrt() * dt;
            let z = dmu + sd * t;
            let mut k = 0;
            for o in [Outcome::First, Outcome::Second] {
                for level in 0..4 {
                    let p = g.level_log_prob(o, Level::ALL[level], z).unwrap().exp();
                    mean_p[k] += w * p;
                    if p > 0.0 {
                        cond -= w * p * p.ln();
                    }
                    k += 1;
                }
            }
        }
        let marginal: f64 = mean_p
            .iter()
            .filter(|&&p| p > 0.0)
            .map(|&p| -p * p.ln())
            .sum();
        let dense = (marginal - cond) / std::f64::consts::LN_2;
        let ig = g.information_gain(dmu, var, 1.0);
        assert!(
            close(ig, dense, 1e-4),
            "dmu {dmu} var {var}: {ig} vs {dense}"
        );
        // the level adds information about the gap beyond its side
        assert!(ig >= uupl_core::Probit.information_gain(dmu, var, g.width()) - 1e-9);
    }
    assert_eq!(g.information_gain(0.3, 0.0, 1.0), 0.0);
    assert!(g.answer_precision(0.0, 0.5, 1.0) > 0.0);
}

#[test]
fn default_cuts_are_the_midpoints_of_the_paper_level_gaps() {
    // d_max: the largest single-answer posterior gap at the RBF reference pair (k12 = e^-1)
    let k12 = (-1.0f64).exp();
    let d_max = (0..4000)
        .map(|i| 10f64.powf(-3.0 + 6.0 * i as f64 / 3999.0))
        .map(|u| delta_f_lap(u, k12, 1.0).unwrap())
        .fold(0.0, f64::max);
    let want = [5.0 / 6.0 * d_max, 0.5 * d_max, d_max / 6.0];
    for (c, w) in DEFAULT_GRADED_CUTS.iter().zip(want) {
        assert!((c - w).abs() < 0.005, "cut {c} vs {w} (d_max {d_max})");
    }
    assert!((DEFAULT_GRADED_WIDTH - d_max / 6.0).abs() < 0.005);
}

#[test]
fn bad_parameters_are_refused_by_name() {
    for cuts in [
        [0.1, 0.5, 0.05],
        [0.5, 0.3, 0.0],
        [f64::NAN, 0.3, 0.1],
        [1e9, 0.3, 0.1],
    ] {
        let e = Graded::new(cuts, 0.1).unwrap_err().to_string();
        assert!(e.contains("graded_cuts"), "{e}");
    }
    for w in [0.0, -1.0, f64::INFINITY, 20.0] {
        let e = Graded::new([0.5, 0.3, 0.1], w).unwrap_err().to_string();
        assert!(e.contains("graded_width"), "{e}");
    }
    assert!(AnyLikelihood::from_name("graded")
        .and_then(|l| l.with_tie_band(1.0))
        .is_err());
    assert_eq!(
        AnyLikelihood::from_name("graded").unwrap(),
        AnyLikelihood::Graded(Graded::default())
    );
}

fn graded_model(answers: &[(f64, f64, Level)], lengthscale: f64) -> PreferenceModel {
    let kernel = Rbf::from_lengthscale(lengthscale).unwrap();
    let mut m = PreferenceModel::new(kernel, UncertaintyLevels::constant(1.0).unwrap())
        .with_likelihood(AnyLikelihood::Graded(Graded::default()))
        .unwrap();
    for &(a, b, level) in answers {
        m.add(&[a], &[b], level).unwrap();
    }
    m
}

#[test]
fn a_graded_model_reads_the_level_as_the_size_of_the_gap() {
    // the same choice at "very confident" must open a wider posterior gap than at "very
    // uncertain", and the very-uncertain gap must stay below the smallest cut
    let gap = |level| {
        let m = graded_model(&[(0.0, 1.0, level)], 0.3);
        let mu = m
            .predict_mean(Points::new(&[0.0, 1.0], 1).unwrap())
            .unwrap();
        mu[0] - mu[1]
    };
    let (g1, g4) = (gap(Level::VeryConfident), gap(Level::VeryUncertain));
    assert!(g1 > g4 && g4 > 0.0, "{g1} {g4}");
    assert!(g4 < DEFAULT_GRADED_CUTS[2], "{g4}");
    assert!(g1 > DEFAULT_GRADED_CUTS[1], "{g1}");
}

#[test]
fn the_graded_ep_evidence_gradient_matches_finite_differences() {
    let answers = [
        (0.0, 1.0, Level::VeryConfident),
        (0.3, 0.5, Level::Uncertain),
        (0.5, 0.3, Level::VeryUncertain),
        (0.8, 0.1, Level::Confident),
        (0.2, 0.25, Level::VeryUncertain),
    ];
    let ep = EvidenceApproximation::Ep;
    let grad = graded_model(&answers, 0.3)
        .log_evidence_gradient_with(ep)
        .unwrap();
    let h: f64 = 1e-4;
    let at = |ls: f64| graded_model(&answers, ls).log_evidence_with(ep).unwrap();
    let fd = (at(0.3 * h.exp()) - at(0.3 * (-h).exp())) / (2.0 * h);
    assert!(close(grad[0], fd, 1e-3), "{} vs {fd}", grad[0]);
    assert!(at(0.3).is_finite() && at(0.3) < 0.0);
}

#[test]
fn a_level_scale_answer_noise_is_refused_with_graded_answers() {
    use uupl_core::hyperparameters::{HyperparameterOptions, NoiseFit, NoisePrior};
    let mut m = graded_model(&[(0.0, 1.0, Level::Confident)], 0.3);
    let before = m.to_json();
    let e = m.set_answer_noise(0.2).unwrap_err().to_string();
    assert!(e.contains("answer_noise") && e.contains("graded"), "{e}");
    let always = HyperparameterOptions {
        answer_noise: NoiseFit::On(NoisePrior::default()),
        ..HyperparameterOptions::default()
    };
    assert!(m.set_hyperparameter_options(always).is_err());
    assert_eq!(m.to_json(), before);
    // the other way round: a model with a noise cannot switch to graded answers
    let mut probit = PreferenceModel::new(
        Rbf::from_lengthscale(0.3).unwrap(),
        UncertaintyLevels::constant(1.0).unwrap(),
    );
    probit.set_answer_noise(0.2).unwrap();
    let e = probit
        .set_likelihood(AnyLikelihood::Graded(Graded::default()))
        .unwrap_err()
        .to_string();
    assert!(e.contains("answer_noise"), "{e}");
    // "auto" (the default) simply does not fit it
    assert!(m
        .set_hyperparameter_options(HyperparameterOptions::default())
        .is_ok());
}

#[test]
fn the_default_model_is_graded_and_the_designed_one_is_the_papers() {
    let bounds = [(0.0, 1.0), (20.0, 80.0)];
    let m = PreferenceModel::default_for(&bounds).unwrap();
    assert_eq!(m.likelihood(), AnyLikelihood::Graded(Graded::default()));
    assert_eq!(m.levels().as_array(), [1.0; 4]);
    let p = PreferenceModel::paper_for(&bounds).unwrap();
    assert_eq!(p.likelihood(), AnyLikelihood::Probit);
    assert_eq!(
        p.levels().as_array(),
        UncertaintyLevels::design(p.kernel()).unwrap().as_array()
    );
    // the same kernel, box and fitting otherwise
    assert_eq!(m.kernel(), p.kernel());
    assert_eq!(m.bounds(), p.bounds());
    assert_eq!(m.hyperparameter_options(), p.hyperparameter_options());
    // and the default fits the variance where the designed one cannot
    let (mut m, mut p) = (m, p);
    for (a, b, l) in [
        ([0.2, 30.0], [0.9, 70.0], Level::VeryConfident),
        ([0.5, 50.0], [0.9, 70.0], Level::Confident),
        ([0.2, 30.0], [0.5, 50.0], Level::Uncertain),
    ] {
        m.add(&a, &b, l).unwrap();
        p.add(&a, &b, l).unwrap();
    }
    assert_ne!(m.kernel().variance(), 1.0);
    assert_eq!(p.kernel().variance(), 1.0);
}

/// The level intervals of a graded model tile the gap only under one common scale; with
/// the designed (probit) scales the eight outcomes' probabilities would not sum to 1.
#[test]
fn levels_that_are_not_one_common_scale_are_refused_with_graded_answers() {
    let g = graded();
    let designed = UncertaintyLevels::design(&Rbf::from_lengthscale(0.3).unwrap()).unwrap();
    // what an unequal scale would do: the eight probabilities at a gap, level l's
    // interval scaled by its own u_l
    let u = designed.as_array();
    let total: f64 = (0..4)
        .flat_map(|l| [Outcome::First, Outcome::Second].map(move |o| (l, o)))
        .map(|(l, o)| {
            g.level_average(o, Level::ALL[l], 0.4, 1e-12, u[l])
                .unwrap()
                .log_z
                .exp()
        })
        .sum();
    assert!((total - 1.0).abs() > 0.05, "{total}");
    let mut m = graded_model(
        &[(0.0, 1.0, Level::Confident), (0.5, 1.0, Level::Uncertain)],
        0.3,
    );
    let before = m.to_json();
    let e = m.set_levels(designed).unwrap_err().to_string();
    assert!(e.contains("levels") && e.contains("graded"), "{e}");
    assert_eq!(m.to_json(), before);
    // one common scale other than 1 is a graded model too
    m.set_levels(UncertaintyLevels::constant(0.5).unwrap())
        .unwrap();
    // a designed-level model cannot switch to graded answers
    let mut probit = PreferenceModel::new(Rbf::from_lengthscale(0.3).unwrap(), designed);
    probit.add(&[0.0], &[1.0], Level::Confident).unwrap();
    let before = probit.to_json();
    let e = probit
        .set_likelihood(AnyLikelihood::Graded(Graded::default()))
        .unwrap_err()
        .to_string();
    assert!(e.contains("levels"), "{e}");
    assert_eq!(probit.to_json(), before);
    // nor can a file say so: the graded model's file with the designed levels
    let mut file: serde_json::Value = serde_json::from_str(&m.to_json()).unwrap();
    let probit_file: serde_json::Value = serde_json::from_str(&before).unwrap();
    file["levels"] = probit_file["levels"].clone();
    let e = PreferenceModel::<Rbf>::from_json(&file.to_string())
        .unwrap_err()
        .to_string();
    assert!(e.contains("levels") && e.contains("graded"), "{e}");
}

#[test]
fn a_persons_graded_cuts_survive_the_model_file_and_bad_ones_are_refused() {
    use uupl_core::ModelParams;
    let person = Graded::new([0.9, 0.5, 0.2], 0.15).unwrap();
    let mut m = ModelParams::default()
        .bounds(&[(0.0, 1.0)])
        .graded(person)
        .build()
        .unwrap();
    m.add(&[0.1], &[0.9], Level::Confident).unwrap();
    assert_eq!(m.likelihood().graded(), Some(person));
    let back = PreferenceModel::<Rbf>::from_json(&m.to_json()).unwrap();
    assert_eq!(back.likelihood().graded(), Some(person));
    assert_eq!(back.to_json(), m.to_json());
    // cuts written out of order (or a width outside its range) are refused on load
    let text = m.to_json();
    for (from, to) in [
        ("0.9,0.5,0.2", "0.5,0.9,0.2"),
        ("\"width\":0.15", "\"width\":-1.0"),
    ] {
        assert!(text.contains(from), "{text}");
        let e = PreferenceModel::<Rbf>::from_json(&text.replace(from, to))
            .unwrap_err()
            .to_string();
        assert!(e.contains("likelihood"), "{e}");
    }
    // graded cuts need the graded likelihood
    let e = ModelParams::default()
        .bounds(&[(0.0, 1.0)])
        .likelihood(AnyLikelihood::Probit)
        .graded(person)
        .check()
        .unwrap_err()
        .to_string();
    assert!(e.contains("graded_cuts"), "{e}");
}
