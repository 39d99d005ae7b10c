//! Every likelihood against an independent dense computation on small problems: a
//! textbook Newton iteration in `f`-space with the `M x M` kernel (R&W Alg. 3.1 with a
//! dense LU), whose per-answer terms are written here from the definitions
//! (`Phi`, the logistic function, the ordered-probit band, the graded intervals) and share no code with the
//! crate's pair-space solver.

mod common;

use faer::linalg::solvers::{DenseSolveCore, Solve};
use faer::Mat;
use rand::Rng;
use uupl_core::{
    AnyLikelihood, Kernel, Level, Likelihood, Points, PreferenceModel, Rbf, UncertaintyLevels,
};

const SQRT_2PI: f64 = 2.506_628_274_631_000_7;

fn phi(x: f64) -> f64 {
    (-0.5 * x * x).exp() / SQRT_2PI
}

fn cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
}

/// `(ln p, d ln p / dz, d^2 ln p / dz^2)` of one answer, from the definitions:
/// `outcome` 0 = first preferred, 2 = tie; `level` the level index.
fn textbook(lik: &AnyLikelihood, outcome: u8, level: usize, z: f64) -> (f64, f64, f64) {
    // p, p', p'' in z, then the log derivatives
    let (p, d1, d2) = match (lik, outcome) {
        (AnyLikelihood::Probit, 0) => (cdf(z), phi(z), -z * phi(z)),
        (AnyLikelihood::Logistic, 0) => {
            let c = std::f64::consts::PI / 3f64.sqrt();
            let s = 1.0 / (1.0 + (-c * z).exp());
            (
                s,
                c * s * (1.0 - s),
                c * c * s * (1.0 - s) * (1.0 - 2.0 * s),
            )
        }
        (AnyLikelihood::OrderedProbit(o), 0) => {
            let x = z - o.band();
            (cdf(x), phi(x), -x * phi(x))
        }
        (AnyLikelihood::OrderedProbit(o), 2) => {
            let (a, b) = (o.band() - z, -o.band() - z);
            (cdf(a) - cdf(b), phi(b) - phi(a), b * phi(b) - a * phi(a))
        }
        (AnyLikelihood::Graded(g), 0) => {
            // Phi((hi - z) / w) - Phi((lo - z) / w) on the level's interval [lo, hi)
            let (c, w) = (g.cuts(), g.width());
            let lo = if level < 3 { c[level] } else { 0.0 };
            let a_lo = (lo - z) / w;
            let (p_hi, phi_hi, aphi_hi) = if level == 0 {
                (1.0, 0.0, 0.0)
            } else {
                let a_hi = (c[level - 1] - z) / w;
                (cdf(a_hi), phi(a_hi), a_hi * phi(a_hi))
            };
            (
                p_hi - cdf(a_lo),
                (phi(a_lo) - phi_hi) / w,
                (a_lo * phi(a_lo) - aphi_hi) / (w * w),
            )
        }
        _ => unreachable!(),
    };
    (p.ln(), d1 / p, d2 / p - (d1 / p).powi(2))
}

/// The mode and the Laplace covariance at the unique points, by dense Newton in `f`:
/// `f <- K (I + H K)^{-1} (H f + grad)`.
fn dense_laplace(m: &PreferenceModel<Rbf>, lik: &AnyLikelihood) -> (Vec<f64>, Mat<f64>) {
    let pts = m.points();
    let n = pts.len();
    let k = Mat::from_fn(n, n, |i, j| m.kernel().eval(pts.row(i), pts.row(j)));
    let mut f = vec![0.0; n];
    let derivs = |f: &[f64]| {
        let mut grad = vec![0.0; n];
        let mut h = Mat::<f64>::zeros(n, n);
        for c in m.comparisons() {
            let u = m.levels().u(c.level);
            let (i, j) = (c.winner, c.loser);
            let outcome = if c.tie { 2 } else { 0 };
            let (_, g, d2) = textbook(lik, outcome, c.level.index(), (f[i] - f[j]) / u);
            grad[i] += g / u;
            grad[j] -= g / u;
            let w = -d2 / (u * u);
            h[(i, i)] += w;
            h[(j, j)] += w;
            h[(i, j)] -= w;
            h[(j, i)] -= w;
        }
        (grad, h)
    };
    for _ in 0..60 {
        let (grad, h) = derivs(&f);
        let fm = Mat::from_fn(n, 1, |i, _| f[i]);
        let rhs = &h * &fm + Mat::from_fn(n, 1, |i, _| grad[i]);
        let ihk = Mat::<f64>::identity(n, n) + &h * &k;
        let x = ihk.partial_piv_lu().solve(&rhs);
        let next = &k * &x;
        f = (0..n).map(|i| next[(i, 0)]).collect();
    }
    let (_, h) = derivs(&f);
    let ihk = Mat::<f64>::identity(n, n) + &h * &k;
    let cov = &k * ihk.partial_piv_lu().inverse();
    (f, cov)
}

#[test]
fn every_likelihood_matches_dense_newton() {
    for seed in 0..3u64 {
        for lik in AnyLikelihood::all_defaults() {
            // the textbook formulas divide by p: keep the graded intervals wide enough
            // that no answer of the small contradicting pool sits in a far tail
            let lik = match lik {
                AnyLikelihood::Graded(_) => {
                    AnyLikelihood::Graded(uupl_core::Graded::new([1.0, 0.5, 0.2], 0.6).unwrap())
                }
                other => other,
            };
            let mut r = common::rng(seed);
            let pool: Vec<[f64; 2]> = (0..6)
                .map(|_| [r.random_range(-1.5..1.5), r.random_range(-1.5..1.5)])
                .collect();
            let kernel = Rbf::from_gamma(0.6).unwrap();
            // a graded model reads the levels as one common scale of its intervals
            let levels = if lik.fixes_scale() {
                UncertaintyLevels::constant(0.8).unwrap()
            } else {
                UncertaintyLevels::new([0.3, 0.6, 1.2, 2.0]).unwrap()
            };
            let mut m = PreferenceModel::new(kernel, levels)
                .with_likelihood(lik)
                .unwrap();
            for q in 0..14 {
                let (i, j) = (r.random_range(0..6), r.random_range(0..6));
                if i == j {
                    continue;
                }
                let level = Level::from_number(r.random_range(1..=4)).unwrap();
                // every third answer a tie where the likelihood has them; repeats and
                // contradictions come from the small pool
                if lik.allows_ties() && q % 3 == 0 {
                    m.add_tie(&pool[i], &pool[j], level).unwrap();
                } else {
                    m.add(&pool[i], &pool[j], level).unwrap();
                }
            }
            if lik.allows_ties() {
                assert!(m.comparisons().iter().any(|c| c.tie));
            }
            let (f, cov) = dense_laplace(&m, &lik);
            let mode = m.latent_mode().unwrap();
            let pts = m.points();
            let pred = m.predict(pts).unwrap();
            for i in 0..f.len() {
                assert!(
                    (mode[i] - f[i]).abs() < 1e-8,
                    "{} seed {seed}: f[{i}] {} vs dense {}",
                    lik.name(),
                    mode[i],
                    f[i]
                );
                assert!(
                    (pred.variance[i] - cov[(i, i)]).abs() < 1e-8,
                    "{} seed {seed}: var[{i}] {} vs dense {}",
                    lik.name(),
                    pred.variance[i],
                    cov[(i, i)]
                );
            }
        }
    }
}

/// Ties move the gap towards 0; a probit model refuses them with an error that says why,
/// and changing to a likelihood without ties is refused while ties are recorded.
#[test]
fn ties_pull_gaps_together_and_are_refused_where_they_cannot_be_explained() {
    let kernel = Rbf::from_gamma(0.5).unwrap();
    let levels = UncertaintyLevels::design(&kernel).unwrap();
    let mut probit = PreferenceModel::new(kernel.clone(), levels);
    let err = probit
        .add_tie(&[0.0, 0.0], &[1.0, 1.0], Level::Confident)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("no preference") && err.contains("probit"),
        "{err}"
    );
    assert!(probit.is_empty());
    let ties = AnyLikelihood::from_name("ordered_probit").unwrap();
    let mut m = PreferenceModel::new(kernel, levels)
        .with_likelihood(ties)
        .unwrap();
    let (a, b) = ([0.0, 0.0], [1.5, 0.5]);
    m.add(&a, &b, Level::VeryConfident).unwrap();
    let gap = |m: &PreferenceModel| {
        let p = m
            .predict(Points::new(&[a, b].concat(), 2).unwrap())
            .unwrap();
        p.mean[0] - p.mean[1]
    };
    let before = gap(&m);
    assert!(before > 0.0);
    m.add_tie(&a, &b, Level::VeryConfident).unwrap();
    let after = gap(&m);
    assert!(after > 0.0 && after < before, "{before} -> {after}");
    let err = m
        .set_likelihood(AnyLikelihood::Probit)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no preference"), "{err}");
    assert_eq!(m.likelihood(), ties);
    // the JSON keeps them
    let back = PreferenceModel::<Rbf>::from_json(&m.to_json()).unwrap();
    assert_eq!(back.comparisons(), m.comparisons());
}

/// With ties, the information gain of a query counts three outcomes: a pair the model
/// thinks equal is worth more to a person who can say so than to one forced to pick.
#[test]
fn information_gain_counts_the_tie_outcome() {
    let ties = AnyLikelihood::from_name("ordered_probit")
        .and_then(|l| l.with_tie_band(1.0))
        .unwrap();
    for u in [0.2, 0.6, 1.5] {
        let three = ties.information_gain(0.0, 1.0, u);
        let two = AnyLikelihood::Probit.information_gain(0.0, 1.0, u);
        assert!(three > 0.0 && three <= 3f64.log2());
        // at zero mean gap the probit answer's entropy is at most 1 bit
        assert!(two <= 1.0);
        assert!(three > 0.9 * two, "{u}: {three} vs {two}");
    }
    let kernel = Rbf::from_gamma(0.5).unwrap();
    let levels = UncertaintyLevels::design(&kernel).unwrap();
    let mut m = PreferenceModel::new(kernel, levels)
        .with_likelihood(ties)
        .unwrap();
    m.add(&[0.0, 0.0], &[1.0, 1.0], Level::Confident).unwrap();
    let (qa, qb) = m.next_query(&[(-2.0, 2.0), (-2.0, 2.0)], 0).unwrap();
    assert_ne!(qa, qb);
    let ig = m
        .information_gain(Points::new(&qa, 2).unwrap(), Points::new(&qb, 2).unwrap())
        .unwrap();
    assert!(ig[0].is_finite() && ig[0] > 0.0);
}

/// The evidence gradient (Laplace and EP) goes through the likelihood: it matches
/// central differences of the evidence for every likelihood, ties included.
#[test]
fn evidence_gradients_match_finite_differences_for_every_likelihood() {
    use uupl_core::EvidenceApproximation;
    let h = 1e-5;
    for lik in AnyLikelihood::all_defaults() {
        let mut r = common::rng(11);
        let kernel = Rbf::ard_from_lengthscales(&[0.8, 1.3]).unwrap();
        let levels = if lik.fixes_scale() {
            UncertaintyLevels::constant(0.8).unwrap()
        } else {
            UncertaintyLevels::new([0.2, 0.5, 1.0, 2.0]).unwrap()
        };
        let mut m = PreferenceModel::new(kernel, levels)
            .with_likelihood(lik)
            .unwrap();
        for q in 0..20 {
            let a = [r.random_range(-2.0..2.0), r.random_range(-2.0..2.0)];
            let b = [r.random_range(-2.0..2.0), r.random_range(-2.0..2.0)];
            let level = Level::from_number(1 + q % 4).unwrap();
            if lik.allows_ties() && q % 4 == 1 {
                m.add_tie(&a, &b, level).unwrap();
            } else {
                m.add(&a, &b, level).unwrap();
            }
        }
        for approx in [EvidenceApproximation::Laplace, EvidenceApproximation::Ep] {
            common::assert_gradient_matches_differences(&m, approx, h, lik.name());
        }
    }
}
