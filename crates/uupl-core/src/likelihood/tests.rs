//! The derivative, average and information checks of every likelihood.

use super::logistic::LOGISTIC_SCALE;
use super::*;
use crate::levels::Level;
use crate::normal;

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn pair_terms_are_the_sum_of_single_answers_and_match_finite_differences() {
    let u = [0.3, 0.05, 1.7, 1e-3];
    for lik in AnyLikelihood::all_defaults() {
        let mut p = PairAnswers::new(4, 2);
        assert_eq!((p.lo, p.hi), (2, 4));
        let mut answers = vec![(4, 0, false), (2, 0, false), (2, 1, false), (2, 1, false)];
        answers.extend([(4, 2, false), (4, 3, false), (2, 3, false)]);
        if lik.allows_ties() {
            answers.extend([(2, 0, true), (4, 2, true), (2, 2, true)]);
        }
        for &(w, l, tie) in &answers {
            p.record(w, Level::ALL[l], tie);
        }
        assert_eq!(p.counts.iter().flatten().sum::<u64>(), answers.len() as u64);
        for y in [-0.8, -1e-3, 0.0, 2e-4, 0.4, 3.0] {
            let t = p.terms(&lik, y, &u);
            let (mut lp, mut g, mut w) = (0.0, 0.0, 0.0);
            for &(win, l, tie) in &answers {
                let o = match (tie, win == 2) {
                    (true, _) => Outcome::Tie,
                    (false, true) => Outcome::First,
                    (false, false) => Outcome::Second,
                };
                let a = lik.level_terms(o, Level::ALL[l], y / u[l]).unwrap();
                lp += a.log_p;
                g += a.g / u[l];
                w += a.w / (u[l] * u[l]);
            }
            assert!(close(t.log_p, lp, 1e-12), "{}: {y}", lik.name());
            assert!(close(t.g, g, 1e-12) && close(t.w, w, 1e-12));
            let h = 1e-7;
            let (tp, tm) = (p.terms(&lik, y + h, &u), p.terms(&lik, y - h, &u));
            assert!(close((tp.log_p - tm.log_p) / (2.0 * h), t.g, 1e-5));
            assert!(close(-(tp.g - tm.g) / (2.0 * h), t.w, 1e-5));
            let s = p.curvature_slope(&lik, y, &u);
            let noise = 10.0 * f64::EPSILON * t.w / h;
            let fd_s = (tp.w - tm.w) / (2.0 * h);
            assert!(
                (fd_s - s).abs() <= 1e-4 * (1.0 + s.abs()) + noise,
                "{} {y}: {fd_s} {s}",
                lik.name()
            );
        }
    }
}

/// Every outcome of every likelihood: derivatives against central differences, far
/// into both tails, and the curvature never negative.
#[test]
fn outcome_derivatives_match_finite_differences_into_the_tails() {
    let mut liks = AnyLikelihood::all_defaults();
    liks.push(AnyLikelihood::OrderedProbit(
        OrderedProbit::new(0.03).unwrap(),
    ));
    liks.push(AnyLikelihood::OrderedProbit(
        OrderedProbit::new(4.0).unwrap(),
    ));
    for lik in liks {
        for &o in lik.outcomes() {
            for z in [
                -45.0, -12.0, -3.0, -0.7, -0.1, 0.0, 0.02, 0.49, 0.5, 0.51, 1.3, 6.0, 45.0,
            ] {
                let t = lik.terms(o, z).unwrap();
                assert!(
                    t.log_p.is_finite() && t.log_p <= 1e-15,
                    "{} {o:?} {z}",
                    lik.name()
                );
                assert!(t.w >= 0.0, "{} {o:?} {z}: w = {}", lik.name(), t.w);
                let h = 1e-5 * (1.0 + z.abs());
                let (p, m) = (lik.terms(o, z + h).unwrap(), lik.terms(o, z - h).unwrap());
                let fd_g = (p.log_p - m.log_p) / (2.0 * h);
                let fd_w = -(p.g - m.g) / (2.0 * h);
                let fd_s = (p.w - m.w) / (2.0 * h);
                let tol = |x: f64| 1e-5 * (1.0 + x.abs()) + 1e-9 * (1.0 + t.log_p.abs()) / h;
                assert!(
                    (fd_g - t.g).abs() <= tol(t.g),
                    "{} {o:?} {z}: g {fd_g} {}",
                    lik.name(),
                    t.g
                );
                assert!(
                    (fd_w - t.w).abs() <= tol(t.w),
                    "{} {o:?} {z}: w {fd_w} {}",
                    lik.name(),
                    t.w
                );
                assert!(
                    (fd_s - t.w_slope).abs() <= 1e-4 * (1.0 + t.w_slope.abs()) + 1e-9 * t.w / h,
                    "{} {o:?} {z}: w' {fd_s} {}",
                    lik.name(),
                    t.w_slope
                );
            }
        }
    }
}

#[test]
fn outcome_probabilities_sum_to_one_and_match_textbook_forms() {
    let op = OrderedProbit::new(0.8).unwrap();
    for z in [-7.0, -0.8, -0.3, 0.0, 0.5, 0.8, 2.5, 9.0] {
        for lik in AnyLikelihood::all_defaults() {
            let total: f64 = lik
                .outcomes()
                .iter()
                .map(|&o| lik.terms(o, z).unwrap().log_p.exp())
                .sum();
            assert!((total - 1.0).abs() < 1e-12, "{} {z}: {total}", lik.name());
        }
        let tie = op.tie(z).unwrap().log_p.exp();
        let direct = normal::cdf(0.8 - z) - normal::cdf(-0.8 - z);
        assert!((tie - direct).abs() < 1e-14, "{z}");
        let logistic = Logistic.win(z).log_p.exp();
        assert!((logistic - 1.0 / (1.0 + (-LOGISTIC_SCALE * z).exp())).abs() < 1e-14);
    }
    // far out, the tie's log keeps its relative precision (no cancellation to 0)
    let t = op.tie(40.0).unwrap();
    let lower = normal::log_cdf(0.8 - 40.0);
    assert!(
        t.log_p <= lower && t.log_p > lower - 1e-12,
        "{} {lower}",
        t.log_p
    );
    // the logistic has unit noise variance: its curvature at 0 is c^2 / 4
    assert!((Logistic.win(0.0).w - LOGISTIC_SCALE * LOGISTIC_SCALE / 4.0).abs() < 1e-15);
    // a vanishing band is the probit
    let thin = OrderedProbit::new(0.01).unwrap().win(0.7);
    assert!((thin.log_p - Probit.win(0.7).log_p).abs() < 0.01);
}

/// The closed-form averages (probit family) against the quadrature default, which
/// shares no formula with them, and the quadrature against Monte Carlo for the
/// logistic.
#[test]
fn gaussian_averages_agree_with_quadrature_and_monte_carlo() {
    let liks = [
        AnyLikelihood::Probit,
        AnyLikelihood::OrderedProbit(OrderedProbit::new(0.6).unwrap()),
    ];
    for lik in liks {
        for &(m, v, u) in &[
            (0.3, 1.0, 0.5),
            (-2.0, 0.2, 0.1),
            (4.0, 9.0, 0.01),
            (0.0, 1e-4, 1.0),
            (-6.0, 1.0, 0.3),
        ] {
            for &o in lik.outcomes() {
                let exact = lik.average(o, m, v, u).unwrap();
                let num = numerical_average(&lik, o, m, v, u).unwrap();
                assert!(
                    close(exact.log_z, num.log_z, 1e-7),
                    "{} {o:?} {m} {v} {u}: {exact:?} {num:?}",
                    lik.name()
                );
                assert!(
                    close(exact.d1, num.d1, 1e-6),
                    "{} {o:?} {m} {v} {u}: {exact:?} {num:?}",
                    lik.name()
                );
                assert!(
                    close(exact.d2, num.d2, 1e-5),
                    "{} {o:?} {m} {v} {u}: {exact:?} {num:?}",
                    lik.name()
                );
            }
        }
    }
    // logistic against Monte Carlo with a fixed stream of normal draws
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let n = 200_000;
    let draws: Vec<f64> = (0..n).map(|_| normal::sample(&mut rng)).collect();
    for &(m, v, u) in &[(0.5, 1.0, 0.7), (-1.0, 4.0, 0.2)] {
        let a = Logistic.average(Outcome::First, m, v, u).unwrap();
        let (mut z0, mut z1) = (0.0, 0.0);
        for &t in &draws {
            let p = Logistic.win((m + v.sqrt() * t) / u).log_p.exp();
            z0 += p;
            z1 += p * t;
        }
        let (z0, z1) = (z0 / n as f64, z1 / n as f64);
        assert!(
            (a.log_z.exp() - z0).abs() < 4e-3,
            "{m} {v}: {} {z0}",
            a.log_z.exp()
        );
        assert!((a.d1 - z1 / (z0 * v.sqrt())).abs() < 2e-2);
    }
}

/// Information gain: the quadrature form is the exact mutual information (checked
/// against Monte Carlo), vanishes without variance, is symmetric in the gap's sign
/// and never exceeds the entropy of the outcomes.
#[test]
fn information_gain_properties() {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let draws: Vec<f64> = (0..100_000).map(|_| normal::sample(&mut rng)).collect();
    for lik in AnyLikelihood::all_defaults() {
        let k = lik.outcomes().len();
        for &(m, g, u) in &[(0.0, 1.0, 0.3), (0.7, 2.0, 1.0), (-0.2, 0.05, 0.2)] {
            let ig = numerical_information_gain(&lik, m, g, u);
            assert!(ig > 0.0 && ig <= (k as f64).log2() + 1e-12);
            let mirror = numerical_information_gain(&lik, -m, g, u);
            assert!((ig - mirror).abs() < 1e-9, "{}: {ig} {mirror}", lik.name());
            // Monte Carlo over y of the same two entropies
            let mut mean = vec![0.0; k];
            let mut cond = 0.0;
            for &t in &draws {
                let z = (m + g.sqrt() * t) / u;
                for (i, &o) in lik.outcomes().iter().enumerate() {
                    let p = lik.terms(o, z).unwrap().log_p.exp();
                    mean[i] += p / draws.len() as f64;
                    if p > 0.0 {
                        cond -= p * p.log2() / draws.len() as f64;
                    }
                }
            }
            let marginal: f64 = mean
                .iter()
                .filter(|&&p| p > 0.0)
                .map(|p| -p * p.log2())
                .sum();
            assert!(
                (ig - (marginal - cond)).abs() < 1e-2,
                "{} {m} {g} {u}: {ig} vs {}",
                lik.name(),
                marginal - cond
            );
        }
        assert_eq!(numerical_information_gain(&lik, 0.4, 0.0, 0.5), 0.0);
    }
}

#[test]
fn answer_precision_matches_the_probit_closed_form() {
    let generic = |lik: &dyn Likelihood, m: f64, g: f64, u: f64| {
        lik.outcomes()
            .iter()
            .map(|&o| {
                let a = lik.average(o, m, g, u).unwrap();
                -a.log_z.exp() * a.d2
            })
            .sum::<f64>()
    };
    for &(m, g, u) in &[(0.0, 1.0, 0.3), (1.5, 0.4, 0.8), (-3.0, 2.0, 0.05)] {
        let closed = Probit.answer_precision(m, g, u);
        assert!(close(closed, generic(&Probit, m, g, u), 1e-12));
        // more outcomes tell more: ties add information at a small gap
        let tie = OrderedProbit::default().answer_precision(0.0, g, u);
        assert!(tie > 0.0 && tie.is_finite());
    }
}

#[test]
fn names_parse_and_bad_bands_are_named() {
    assert_eq!(
        AnyLikelihood::from_name("probit").unwrap(),
        AnyLikelihood::Probit
    );
    assert_eq!(
        AnyLikelihood::from_name("bradley_terry").unwrap(),
        AnyLikelihood::Logistic
    );
    let t = AnyLikelihood::from_name("ties")
        .and_then(|l| l.with_tie_band(1.5))
        .unwrap();
    assert_eq!(t.tie_band(), Some(1.5));
    assert!(t.allows_ties());
    for (name, band) in [
        ("probit", Some(0.5)),
        ("nope", None),
        ("ties", Some(0.0)),
        ("ties", Some(f64::NAN)),
        ("ties", Some(11.0)),
    ] {
        let e = AnyLikelihood::from_name(name)
            .and_then(|l| band.map_or(Ok(l), |b| l.with_tie_band(b)))
            .unwrap_err()
            .to_string();
        assert!(e.contains("tie_band") || e.contains("likelihood"), "{e}");
    }
    for lik in AnyLikelihood::all_defaults() {
        assert_eq!(
            AnyLikelihood::from_name(lik.name())
                .and_then(|l| lik.tie_band().map_or(Ok(l), |b| l.with_tie_band(b)))
                .unwrap(),
            lik
        );
    }
}
