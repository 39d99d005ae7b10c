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

/// Variances go through the factor of `I + W^1/2 C W^1/2`, whose condition grows like
/// `1 / u^2` for the sharpest level: at scales near the smallest allowed (`1e-3`) the
/// roundings of a batch and of one answer at a time differ by a few `1e-8` (a case
/// proptest found: `4.3e-8`, below, with `u_3 = 0.0013`), while the means still agree
/// to `1e-10`. Variances are compared to this tolerance, means to `agree`'s own.
const VARIANCE_TOL: f64 = 1e-6;

/// Means agree to `tol` and variances to [`VARIANCE_TOL`], relative to the prior scale 1.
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
            (p.variance[i] - q.variance[i]).abs() <= tol.max(VARIANCE_TOL),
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

/// The case proptest found where the variances of a batch and of one answer at a time
/// differed by `4.3e-8` (sharpest scale 0.0013, flattest 2.2e5): it must stay within
/// [`VARIANCE_TOL`], and the means within `1e-8`.
#[test]
fn found_case_with_sharp_and_flat_scales_agrees_in_every_order() {
    const DIM: usize = 3;
    const GAMMA: f64 = 1.4823360051774843;
    const U: [f64; 4] = [
        36318.06273373239,
        432.3244748615868,
        0.0013256836159493293,
        223495.14836742188,
    ];
    const ITEMS: [[f64; 3]; 6] = [
        [1.342930318967954, 0.0, 0.0],
        [0.0, -2.1298650097981495, -2.120372850815663],
        [0.0, 0.0, -0.8186178043736101],
        [1.2199885621362638, 0.4743309318494157, 2.912179203291402],
        [0.9587192312789548, 2.3921653814221675, -2.36397521897667],
        [-2.042627191221847, -1.2473103706959399, 1.5947062732920934],
    ];
    const ANSWERS: [(usize, usize, Level); 18] = [
        (2, 3, Level::VeryConfident),
        (3, 1, Level::Uncertain),
        (0, 1, Level::VeryUncertain),
        (3, 5, Level::Uncertain),
        (3, 1, Level::Confident),
        (0, 2, Level::VeryConfident),
        (0, 3, Level::VeryConfident),
        (2, 3, Level::VeryConfident),
        (2, 3, Level::VeryConfident),
        (2, 3, Level::VeryConfident),
        (3, 2, Level::Uncertain),
        (5, 2, Level::Uncertain),
        (3, 5, Level::Uncertain),
        (2, 4, Level::Uncertain),
        (3, 1, Level::VeryConfident),
        (4, 1, Level::Confident),
        (0, 3, Level::Uncertain),
        (4, 3, Level::Uncertain),
    ];
    let c = Case {
        dim: DIM,
        gamma: GAMMA,
        u: U,
        items: ITEMS.iter().map(|x| x.to_vec()).collect(),
        answers: ANSWERS.to_vec(),
    };
    let m = batch(&c, &c.answers).unwrap();
    let mut reversed = c.answers.clone();
    reversed.reverse();
    let mut inc = model(&c);
    for &(a, b, l) in &c.answers {
        inc.add(&c.items[a], &c.items[b], l).unwrap();
    }
    let x = probes(&c);
    agree(&m, &batch(&c, &reversed).unwrap(), &x, c.dim, 1e-8);
    agree(&m, &inc, &x, c.dim, 1e-8);
}
