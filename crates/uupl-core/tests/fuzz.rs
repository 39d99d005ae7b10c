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

// ----- the one dimension rule, the memory caps, far distances, edited files -------------

use uupl_core::{AnyKernel, Kernel, Matern, NewtonOptions, Nu, SolverSpace, MAX_CELLS};

/// Every kernel family, isotropic and ARD in `dim` dimensions.
fn kernels(dim: usize) -> Vec<AnyKernel> {
    let ls: Vec<f64> = (0..dim).map(|i| 0.5 + 0.25 * i as f64).collect();
    let mut out: Vec<AnyKernel> = vec![
        Rbf::from_lengthscale(0.7).unwrap().into(),
        Rbf::ard_from_lengthscales(&ls).unwrap().into(),
    ];
    for nu in [Nu::Half, Nu::ThreeHalves, Nu::FiveHalves] {
        out.push(Matern::new(nu, 0.7).unwrap().into());
        out.push(Matern::ard(nu, &ls).unwrap().into());
    }
    out
}

fn spaces() -> [SolverSpace; 3] {
    [
        SolverSpace::Pair,
        SolverSpace::Point,
        SolverSpace::Sparse { inducing: 4 },
    ]
}

fn levels_for(k: &AnyKernel) -> UncertaintyLevels {
    UncertaintyLevels::design(k).unwrap()
}

proptest! {
    /// A model that does not know its dimension yet (isotropic kernel, no bounds, no
    /// answers) learns it from the first answer's winner and refuses a loser, a later
    /// point or a query of any other dimension, changing nothing.
    #[test]
    fn one_dimension_for_every_point_of_every_call(
        dw in 1usize..6, dl in 1usize..6, later in 1usize..6, xs in prop::collection::vec(-2.0f64..2.0, 12),
    ) {
        let k: AnyKernel = Rbf::from_lengthscale(0.8).unwrap().into();
        let mut m = PreferenceModel::new(k.clone(), levels_for(&k));
        let before = m.to_json();
        let (w, l) = (&xs[..dw], &xs[6..6 + dl]);
        let added = m.add(w, l, Level::Confident);
        if dw != dl {
            prop_assert!(matches!(added, Err(UuplError::DimensionMismatch { what: "losers", .. })), "{added:?}");
            prop_assert_eq!(m.to_json(), before);
            prop_assert_eq!(m.dim(), None);
            return Ok(());
        }
        if added.is_err() {
            return Ok(()); // the same point twice: a documented error
        }
        prop_assert_eq!(m.dim(), Some(dw));
        let before = m.to_json();
        let p = &xs[..later];
        let q = &xs[6..6 + later];
        let calls: Vec<Result<(), UuplError>> = vec![
            m.clone().add(p, q, Level::Uncertain).map(|_| ()),
            m.predict(Points::new(p, later).unwrap()).map(|_| ()),
            m.predict_pair(&xs[..dw], q, true).map(|_| ()),
            m.predict_cov(Points::new(p, later).unwrap(), true).map(|_| ()),
            m.information_gain(Points::new(p, later).unwrap(), Points::new(q, later).unwrap()).map(|_| ()),
            m.expected_variance_reduction(
                Points::new(&xs[..dw], dw).unwrap(),
                Points::new(&xs[6..6 + dw], dw).unwrap(),
                Points::new(p, later).unwrap(),
            ).map(|_| ()),
            m.next_query(&vec![(-1.0, 1.0); later], 0).map(|_| ()),
        ];
        for (i, r) in calls.into_iter().enumerate() {
            if later == dw {
                prop_assert!(!matches!(r, Err(UuplError::DimensionMismatch { .. })), "call {i}: {r:?}");
            } else {
                prop_assert!(matches!(r, Err(UuplError::DimensionMismatch { .. })), "call {i}: {r:?}");
            }
        }
        prop_assert_eq!(m.to_json(), before);
    }

    /// Points whose distances (in lengthscales) overflow a squared float: every kernel
    /// and every solver space gives finite predictions, evidence and gradients, or a
    /// documented error, and never a panic.
    #[test]
    fn far_distances_give_finite_answers_for_every_kernel_and_solver(
        exponent in 150.0f64..300.0, dim in 1usize..4, level in level(),
    ) {
        let far = 10f64.powf(exponent);
        for k in kernels(dim) {
            for space in spaces() {
                let mut m = PreferenceModel::new(k.clone(), levels_for(&k))
                    .with_newton(NewtonOptions { space, ..NewtonOptions::default() })
                    .unwrap();
                let origin = vec![0.0; dim];
                let mut away = vec![0.0; dim];
                away[0] = far;
                let mut other = vec![-far; dim];
                other[dim - 1] = 1.0;
                m.add(&origin, &away, level).unwrap();
                m.add(&other, &origin, Level::Uncertain).unwrap();
                m.add(&away, &other, Level::VeryConfident).unwrap();
                let x: Vec<f64> = origin.iter().chain(&away).chain(&other).copied().collect();
                let p = m.predict(Points::new(&x, dim).unwrap()).unwrap();
                for i in 0..3 {
                    prop_assert!(p.mean[i].is_finite() && p.variance[i].is_finite() && p.g[i].is_finite(),
                        "{} {space:?}: {p:?}", k.kind());
                }
                prop_assert!(m.log_evidence().unwrap().is_finite());
                if space != (SolverSpace::Sparse { inducing: 4 }) {
                    for g in m.log_evidence_gradient().unwrap() {
                        prop_assert!(g.is_finite(), "{} {space:?}: gradient {g}", k.kind());
                    }
                }
                let back = PreferenceModel::<AnyKernel>::from_json(&m.to_json()).unwrap();
                prop_assert_eq!(back.to_json(), m.to_json());
            }
        }
    }

    /// An edited model file (any number replaced, any array cut or grown, any field
    /// dropped) is read or refused with an error; it never panics.
    #[test]
    fn edited_files_are_read_or_refused(
        sparse in any::<bool>(), edits in prop::collection::vec((any::<prop::sample::Index>(), 0usize..9), 1..4),
    ) {
        let k: AnyKernel = Matern::new(Nu::ThreeHalves, 0.8).unwrap().into();
        let space = if sparse { SolverSpace::Sparse { inducing: 3 } } else { SolverSpace::Auto };
        let mut m = PreferenceModel::new(k.clone(), levels_for(&k))
            .with_bounds(&[(-2.0, 2.0), (-2.0, 2.0)])
            .unwrap()
            .with_newton(NewtonOptions { space, ..NewtonOptions::default() })
            .unwrap();
        for i in 0..6 {
            let t = i as f64 * 0.5;
            m.add(&[t - 1.0, 0.3 * t], &[1.0 - t, -0.2 * t], Level::from_number(1 + i % 4).unwrap()).unwrap();
        }
        let mut file: serde_json::Value = serde_json::from_str(&m.to_json()).unwrap();
        for (at, how) in edits {
            edit(&mut file, at, how);
        }
        let text = file.to_string();
        let read = std::panic::catch_unwind(|| PreferenceModel::<AnyKernel>::from_json(&text));
        prop_assert!(read.is_ok(), "from_json panicked on {text}");
        if let Ok(Ok(back)) = read {
            // what is read is a working model
            let x = [0.1, 0.2, -0.5, 0.7];
            if let Ok(p) = back.predict(Points::new(&x, 2).unwrap()) {
                prop_assert!(p.mean.iter().chain(&p.variance).all(|v| v.is_finite()));
            }
        }
    }
}

/// The JSON pointers of every leaf (`leaf = true`) or every array and object of `v`,
/// depth first.
fn paths(v: &serde_json::Value, at: String, leaf: bool, out: &mut Vec<String>) {
    use serde_json::Value;
    let children: Vec<(String, &Value)> = match v {
        Value::Array(a) => a
            .iter()
            .enumerate()
            .map(|(i, x)| (i.to_string(), x))
            .collect(),
        Value::Object(o) => o
            .iter()
            .map(|(k, x)| (k.replace('~', "~0").replace('/', "~1"), x))
            .collect(),
        _ => Vec::new(),
    };
    let container = matches!(v, Value::Array(_) | Value::Object(_));
    if (leaf && children.is_empty()) || (!leaf && container) {
        out.push(at.clone());
    }
    for (k, x) in children {
        paths(x, format!("{at}/{k}"), leaf, out);
    }
}

/// One edit of kind `how` at the `at`-th leaf (`how < 6`) or container.
fn edit(file: &mut serde_json::Value, at: prop::sample::Index, how: usize) {
    use serde_json::{json, Value};
    let mut targets = Vec::new();
    paths(file, String::new(), how < 6, &mut targets);
    let Some(target) = file.pointer_mut(&targets[at.index(targets.len())]) else {
        return;
    };
    match (target, how) {
        (leaf, 0..=5) => {
            *leaf = match how {
                0 => json!(0),
                1 => json!(-1),
                2 => json!(1e308),
                3 => json!(u64::MAX),
                4 => json!(0.5),
                _ => json!(1_000_000_000u64),
            }
        }
        (Value::Array(a), 6) => {
            a.pop();
        }
        (Value::Array(a), 7) => {
            let last = a.last().cloned().unwrap_or(json!(0));
            a.push(last);
        }
        (Value::Array(a), _) => a.clear(),
        (Value::Object(o), _) => {
            let key = o.keys().next().cloned();
            if let Some(k) = key {
                o.remove(&k);
            }
        }
        _ => {}
    }
}

/// The caps hold before anything is allocated: a covariance of 16,385 points (2^28 +
/// 2^15 + 1 cells) and a reference set whose projections would pass 2 GiB are refused
/// with `TooLarge` naming the cap.
#[test]
fn sizes_above_the_cap_are_refused_before_allocating() {
    let k = Rbf::from_lengthscale(0.5).unwrap();
    let mut m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap());
    m.add(&[0.0], &[1.0], Level::Confident).unwrap();
    let n = 16_385;
    let x: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
    let err = m
        .predict_cov(Points::new(&x, 1).unwrap(), true)
        .unwrap_err();
    assert!(
        matches!(err, UuplError::TooLarge { size, limit, .. } if size == n * n && limit == MAX_CELLS),
        "{err:?}"
    );
    // just below: fine (a small n keeps the test fast; the check is arithmetic)
    assert!(m
        .predict_cov(Points::new(&x[..100], 1).unwrap(), true)
        .is_ok());
    let refs: Vec<f64> = (0..(MAX_CELLS / 512 + 1))
        .map(|i| i as f64 * 1e-9)
        .collect();
    let err = m
        .expected_variance_reduction(
            Points::new(&[0.2], 1).unwrap(),
            Points::new(&[0.8], 1).unwrap(),
            Points::new(&refs, 1).unwrap(),
        )
        .unwrap_err();
    assert!(
        matches!(err, UuplError::TooLarge { limit, .. } if limit == MAX_CELLS),
        "{err:?}"
    );
}
