//! Helpers shared by the integration tests.
#![allow(dead_code)]

use faer::Mat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uupl_core::{
    EvidenceApproximation, Kernel, Level, Points, PreferenceModel, Rbf, UncertaintyLevels,
};

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// The level of an answer with reward gap `gap` (cuts 1.0 / 0.5 / 0.2).
pub fn level_of(gap: f64) -> Level {
    match gap.abs() {
        g if g > 1.0 => Level::VeryConfident,
        g if g > 0.5 => Level::Confident,
        g if g > 0.2 => Level::Uncertain,
        _ => Level::VeryUncertain,
    }
}

/// One answer: winner, loser, level.
pub type Answer = (Vec<f64>, Vec<f64>, Level);

/// A random model in `d` dimensions with `n` comparisons drawn among `pool` points (so
/// points repeat), returning the model and the raw comparison list.
pub fn random_model(
    seed: u64,
    d: usize,
    n: usize,
    pool: usize,
    levels: UncertaintyLevels,
    gamma: f64,
) -> (PreferenceModel, Vec<Answer>) {
    let mut r = rng(seed);
    let pts: Vec<Vec<f64>> = (0..pool)
        .map(|_| (0..d).map(|_| r.random_range(-2.0..2.0)).collect())
        .collect();
    let mut comps = Vec::new();
    while comps.len() < n {
        let i = r.random_range(0..pool);
        let j = r.random_range(0..pool);
        if i == j {
            continue;
        }
        let l = Level::from_number(r.random_range(1..=4)).unwrap();
        comps.push((pts[i].clone(), pts[j].clone(), l));
    }
    let mut m = PreferenceModel::new(Rbf::from_gamma(gamma).unwrap(), levels);
    for (a, b, l) in &comps {
        m.add(a, b, *l).unwrap();
    }
    (m, comps)
}

/// Dense textbook Laplace quantities on the unique points: `K`, `A`, `W`.
pub struct Dense {
    pub k: Mat<f64>,
    pub a: Mat<f64>,
}

pub fn dense(m: &PreferenceModel) -> Dense {
    let pts = m.points();
    let mm = pts.len();
    let k = Mat::from_fn(mm, mm, |i, j| m.kernel().eval(pts.row(i), pts.row(j)));
    let comps = m.comparisons();
    let mut a = Mat::zeros(comps.len(), mm);
    for (c, comp) in comps.iter().enumerate() {
        let u = m.levels().u(comp.level);
        a[(c, comp.winner)] += 1.0 / u;
        a[(c, comp.loser)] -= 1.0 / u;
    }
    Dense { k, a }
}

pub fn points(rows: &[Vec<f64>]) -> Vec<f64> {
    rows.iter().flatten().copied().collect()
}

pub fn pts<'a>(flat: &'a [f64], d: usize) -> Points<'a> {
    Points::new(flat, d).unwrap()
}

/// The model's JSON rewritten as a version-1 file: the pair-space `beta` replaced by the
/// comparison-space `alpha` (one entry per answer), as an earlier build wrote it.
pub fn as_version_1(m: &PreferenceModel) -> String {
    let mut v: serde_json::Value = serde_json::from_str(&as_version_2(m)).unwrap();
    let o = v.as_object_mut().unwrap();
    o.remove("beta");
    o.insert("alpha".into(), serde_json::json!(m.alpha()));
    o.insert("version".into(), serde_json::json!(1));
    serde_json::to_string(&v).unwrap()
}

/// The model as a version-2 file would hold it (no kernel kind, bounds or evidence
/// settings).
pub fn as_version_2<K: Kernel + serde::Serialize + serde::de::DeserializeOwned>(
    m: &PreferenceModel<K>,
) -> String {
    let mut v: serde_json::Value = serde_json::from_str(&m.to_json()).unwrap();
    let o = v.as_object_mut().unwrap();
    for k in [
        "kernel_kind",
        "bounds",
        "evidence",
        "hyperparameters",
        "likelihood",
        "ties",
        "point_weights",
        "answer_noise",
    ] {
        o.remove(k);
    }
    o.insert("version".into(), serde_json::json!(2));
    serde_json::to_string(&v).unwrap()
}

/// Pearson correlation of two equally long samples.
pub fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt()
}

/// Asserts that the evidence gradient of `m` under `approx` in its log-lengthscales
/// matches central differences of step `h` (to `1e-4 (1 + |fd|)`), naming `what` on
/// failure.
pub fn assert_gradient_matches_differences<K: Kernel>(
    m: &PreferenceModel<K>,
    approx: EvidenceApproximation,
    h: f64,
    what: &str,
) {
    let g = m.log_evidence_gradient_with(approx).unwrap();
    let theta = m.kernel().log_lengthscales();
    assert_eq!(g.len(), theta.len());
    let at = |t: &[f64]| {
        let mut m2 = m.clone();
        m2.set_hyperparameters(m.kernel().with_log_lengthscales(t).unwrap(), *m.levels())
            .unwrap();
        m2.log_evidence_with(approx).unwrap()
    };
    for j in 0..theta.len() {
        let (mut tp, mut tm) = (theta.clone(), theta.clone());
        tp[j] += h;
        tm[j] -= h;
        let fd = (at(&tp) - at(&tm)) / (2.0 * h);
        assert!(
            (g[j] - fd).abs() < 1e-4 * (1.0 + fd.abs()),
            "{what} {approx:?}: d/d ln l_{j} {} vs FD {fd}",
            g[j]
        );
    }
}
