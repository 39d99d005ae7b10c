//! `next_query` against brute force.

mod common;

use common::*;
use rand::Rng;
use uupl_core::{Level, Points, PreferenceModel, Rbf, UncertaintyLevels};

fn trained(seed: u64, d: usize, n: usize) -> PreferenceModel {
    let k = Rbf::from_gamma(0.5).unwrap();
    let mut m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap());
    let mut r = rng(seed);
    let truth = |x: &[f64]| {
        x.iter()
            .enumerate()
            .map(|(i, v)| ((i + 1) as f64 * v).sin())
            .sum::<f64>()
    };
    for _ in 0..n {
        let a: Vec<f64> = (0..d).map(|_| r.random_range(-3.0..3.0)).collect();
        let b: Vec<f64> = (0..d).map(|_| r.random_range(-3.0..3.0)).collect();
        let gap = truth(&a) - truth(&b);
        let level = match gap.abs() {
            g if g > 1.0 => Level::VeryConfident,
            g if g > 0.5 => Level::Confident,
            g if g > 0.2 => Level::Uncertain,
            _ => Level::VeryUncertain,
        };
        if gap >= 0.0 {
            m.add(&a, &b, level).unwrap()
        } else {
            m.add(&b, &a, level).unwrap()
        };
    }
    m
}

#[test]
fn next_query_beats_ten_thousand_random_pairs() {
    for (seed, d, n) in [(1, 1, 10), (2, 2, 30), (3, 2, 50), (4, 3, 40)] {
        let m = trained(seed, d, n);
        let bounds = vec![(-3.0, 3.0); d];
        let (a, b) = m.next_query(&bounds, seed).unwrap();
        assert!(a.iter().chain(&b).all(|v| (-3.0..=3.0).contains(v)));
        let best = m
            .information_gain(Points::new(&a, d).unwrap(), Points::new(&b, d).unwrap())
            .unwrap()[0];
        let mut r = rng(100 + seed);
        let xa: Vec<f64> = (0..10_000 * d).map(|_| r.random_range(-3.0..3.0)).collect();
        let xb: Vec<f64> = (0..10_000 * d).map(|_| r.random_range(-3.0..3.0)).collect();
        let ig = m
            .information_gain(Points::new(&xa, d).unwrap(), Points::new(&xb, d).unwrap())
            .unwrap();
        let random_best = ig.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(
            best >= random_best,
            "d = {d}, n = {n}: next_query IG {best} < best random {random_best}"
        );
        // the candidate-set variant picks the argmax
        let i = m
            .next_query_among(Points::new(&xa, d).unwrap(), Points::new(&xb, d).unwrap())
            .unwrap();
        assert_eq!(ig[i], random_best);
    }
}

#[test]
fn next_query_is_deterministic_for_a_seed() {
    let m = trained(9, 2, 20);
    let bounds = [(-3.0, 3.0), (-3.0, 3.0)];
    assert_eq!(
        m.next_query(&bounds, 4).unwrap(),
        m.next_query(&bounds, 4).unwrap()
    );
    assert_ne!(
        m.next_query(&bounds, 4).unwrap(),
        m.next_query(&bounds, 5).unwrap()
    );
}

#[test]
fn empty_model_query_and_candidates() {
    let k = Rbf::from_gamma(0.5).unwrap();
    let m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap());
    let (a, b) = m.next_query(&[(0.0, 1.0), (0.0, 1.0)], 0).unwrap();
    assert_ne!(a, b);
    assert!(m
        .next_query_among(Points::new(&[], 2).unwrap(), Points::new(&[], 2).unwrap())
        .is_err());
    assert!(m
        .information_gain(
            Points::new(&[0.0, 1.0], 2).unwrap(),
            Points::new(&[0.0, 1.0, 2.0, 3.0], 2).unwrap()
        )
        .is_err());
}
