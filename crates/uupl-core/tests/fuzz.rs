//! Property tests (proptest) on the model: random answers in 1-20 dimensions, with
//! contradicting and repeated pairs and scales across the documented range. The budget
//! is set by `PROPTEST_CASES` (default 64 cases per property; CI uses the default).
//!
//! Invariants: no panic; only documented errors; a failed call changes nothing; finite
//! predictions with variance >= 0; the posterior does not depend on the order of the
//! answers, nor on whether they came one at a time or in a batch; JSON round trips are
//! exact.

use proptest::prelude::*;
use uupl_core::{Level, Points, PreferenceModel, Rbf, UncertaintyLevels, UuplError, SCALE_RANGE};

#[derive(Debug, Clone)]
struct Case {
    dim: usize,
    gamma: f64,
    u: [f64; 4],
    items: Vec<Vec<f64>>,
    answers: Vec<(usize, usize, Level)>,
}

fn level() -> impl Strategy<Value = Level> {
    (1i64..=4).prop_map(|n| Level::from_number(n).unwrap())
}

/// Scales spread log-uniformly over the documented range (relative to variance 1).
fn scale() -> impl Strategy<Value = f64> {
    let (lo, hi) = SCALE_RANGE;
    (lo.log10()..=hi.log10()).prop_map(move |e| 10f64.powf(e).clamp(lo, hi))
}

fn case() -> impl Strategy<Value = Case> {
    (1usize..=20, 2usize..=8, -2.0f64..1.0).prop_flat_map(|(dim, n_items, log_gamma)| {
        let items = prop::collection::vec(prop::collection::vec(-3.0f64..3.0, dim), n_items);
        let answers = prop::collection::vec((0..n_items, 1..n_items, level()), 1..40);
        (items, answers, [scale(), scale(), scale(), scale()]).prop_map(
            move |(items, answers, u)| Case {
                dim,
                gamma: 10f64.powf(log_gamma),
                u,
                answers: answers
                    .into_iter()
                    .map(|(a, off, l)| (a, (a + off) % n_items, l))
                    .collect(),
                items,
            },
        )
    })
}

fn distinct(items: &[Vec<f64>]) -> bool {
    (0..items.len()).all(|i| (0..i).all(|j| items[i] != items[j]))
}

fn model(c: &Case) -> PreferenceModel {
    PreferenceModel::new(
        Rbf::from_gamma(c.gamma).unwrap(),
        UncertaintyLevels::new(c.u).unwrap(),
    )
}

fn batch(c: &Case, order: &[(usize, usize, Level)]) -> Result<PreferenceModel, UuplError> {
    let mut m = model(c);
    let w: Vec<f64> = order.iter().flat_map(|t| c.items[t.0].clone()).collect();
    let l: Vec<f64> = order.iter().flat_map(|t| c.items[t.1].clone()).collect();
    let lv: Vec<Level> = order.iter().map(|t| t.2).collect();
    m.add_many(
        Points::new(&w, c.dim).unwrap(),
        Points::new(&l, c.dim).unwrap(),
        &lv,
    )?;
    Ok(m)
}

fn probes(c: &Case) -> Vec<f64> {
    let mut x: Vec<f64> = c.items.iter().flatten().copied().collect();
    x.extend((0..c.dim).map(|k| 0.37 * k as f64 - 1.0));
    x
}

/// Means and variances agree to `tol`, relative to the prior scale 1.
fn agree(a: &PreferenceModel, b: &PreferenceModel, x: &[f64], dim: usize, tol: f64) {
    let (p, q) = (
        a.predict(Points::new(x, dim).unwrap()).unwrap(),
        b.predict(Points::new(x, dim).unwrap()).unwrap(),
    );
    for i in 0..p.mean.len() {
        assert!(
            (p.mean[i] - q.mean[i]).abs() <= tol,
            "mean {i}: {} vs {}",
            p.mean[i],
            q.mean[i]
        );
        assert!(
            (p.variance[i] - q.variance[i]).abs() <= tol,
            "variance {i}: {} vs {}",
            p.variance[i],
            q.variance[i]
        );
    }
}

proptest! {
    #[test]
    fn any_answers_converge_and_predict_sanely(c in case()) {
        prop_assume!(distinct(&c.items));
        let m = batch(&c, &c.answers).unwrap();
        let r = m.fit_report();
        prop_assert!(r.converged && r.residual <= m.newton().tolerance, "{r:?}");
        let x = probes(&c);
        let p = m.predict(Points::new(&x, c.dim).unwrap()).unwrap();
        for i in 0..p.mean.len() {
            prop_assert!(p.mean[i].is_finite());
            prop_assert!(p.variance[i].is_finite() && p.variance[i] >= 0.0);
            prop_assert!(p.variance[i] <= 1.0 + 1e-12);
            prop_assert!(p.g[i].is_finite() && p.g[i] >= 1.0);
        }
        // JSON round trip is exact
        let back = PreferenceModel::<Rbf>::from_json(&m.to_json()).unwrap();
        prop_assert_eq!(back.to_json(), m.to_json());
        prop_assert_eq!(back.predict(Points::new(&x, c.dim).unwrap()).unwrap(), p);
    }

    #[test]
    fn order_and_increments_do_not_matter(c in case()) {
        prop_assume!(distinct(&c.items));
        let m = batch(&c, &c.answers).unwrap();
        let mut reversed = c.answers.clone();
        reversed.reverse();
        let r = batch(&c, &reversed).unwrap();
        let mut inc = model(&c);
        for &(a, b, l) in &c.answers {
            inc.add(&c.items[a], &c.items[b], l).unwrap();
        }
        let x = probes(&c);
        agree(&m, &r, &x, c.dim, 1e-8);
        agree(&m, &inc, &x, c.dim, 1e-8);
    }

    #[test]
    fn failed_calls_change_nothing(c in case(), bad in prop::sample::select(vec![0usize, 1, 2, 3])) {
        prop_assume!(distinct(&c.items));
        let mut m = batch(&c, &c.answers).unwrap();
        let before = m.to_json();
        let err = match bad {
            0 => m.add(&vec![f64::NAN; c.dim], &c.items[0], Level::Confident).unwrap_err(),
            1 => m.add(&c.items[0], &c.items[0], Level::Confident).unwrap_err(),
            2 => m.set_levels(UncertaintyLevels::new([1e-9, 1.0, 1.0, 1.0]).unwrap()).unwrap_err(),
            _ => {
                m.set_newton(uupl_core::NewtonOptions { tolerance: 1e-300, max_iterations: 1, ..Default::default() }).unwrap();
                let e = m.add(&c.items[0], &c.items[1], Level::VeryConfident);
                m.set_newton(uupl_core::NewtonOptions::default()).unwrap();
                match e {
                    Err(e) => e,
                    Ok(_) => return Ok(()), // converged in one step: nothing to check
                }
            }
        };
        prop_assert!(matches!(
            err,
            UuplError::InvalidParameter { .. }
                | UuplError::NonFinite { .. }
                | UuplError::SelfComparison { .. }
                | UuplError::NotConverged { .. }
        ), "{err:?}");
        prop_assert_eq!(m.to_json(), before);
    }
}
