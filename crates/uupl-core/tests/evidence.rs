//! The Laplace evidence and its hyperparameter gradient against finite differences.

mod common;

use common::*;
use uupl_core::{PreferenceModel, Rbf, UncertaintyLevels};

fn evidence_at(m: &PreferenceModel, gamma: f64, scale: f64) -> f64 {
    let mut m2 = m.clone();
    let u = m.levels().as_array().map(|u| u * scale);
    m2.set_hyperparameters(
        Rbf::from_gamma(gamma).unwrap(),
        UncertaintyLevels::new(u).unwrap(),
    )
    .unwrap();
    m2.log_evidence().unwrap()
}

#[test]
fn evidence_gradient_matches_finite_differences() {
    for (seed, u) in [(1, [0.7; 4]), (2, [0.2, 0.5, 1.0, 2.0]), (3, [1.4; 4])] {
        let (m, _) = random_model(seed, 2, 25, 12, UncertaintyLevels::new(u).unwrap(), 0.6);
        let g = m.log_evidence_gradient().unwrap();
        let h: f64 = 1e-5;
        let fd_gamma = (evidence_at(&m, 0.6 * h.exp(), 1.0)
            - evidence_at(&m, 0.6 * (-h).exp(), 1.0))
            / (2.0 * h);
        let fd_scale =
            (evidence_at(&m, 0.6, h.exp()) - evidence_at(&m, 0.6, (-h).exp())) / (2.0 * h);
        assert!(
            (g[0] - fd_gamma).abs() < 1e-5 * (1.0 + fd_gamma.abs()),
            "seed {seed}: d/d ln gamma {} vs FD {fd_gamma}",
            g[0]
        );
        assert!(
            (g[1] - fd_scale).abs() < 1e-5 * (1.0 + fd_scale.abs()),
            "seed {seed}: d/d ln s {} vs FD {fd_scale}",
            g[1]
        );
    }
}

#[test]
fn evidence_of_one_comparison_matches_quadrature() {
    // one comparison: Z = int Phi((f_a - f_b)/u) N(f; 0, K) df = Phi(0) exactly (symmetry),
    // and the Laplace value must be close to ln 0.5
    let k = Rbf::from_gamma(0.5).unwrap();
    let mut m = PreferenceModel::new(k, UncertaintyLevels::constant(1.0).unwrap());
    m.add(&[0.0], &[1.0], uupl_core::Level::Confident).unwrap();
    let e = m.log_evidence().unwrap();
    assert!(
        (e - 0.5f64.ln()).abs() < 0.05,
        "Laplace ln Z = {e}, exact ln 0.5"
    );
}
