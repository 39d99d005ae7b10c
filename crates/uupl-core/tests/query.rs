//! `next_query` against brute force.

mod common;

use common::*;
use rand::Rng;
use uupl_core::{
    Kernel, Level, Points, PreferenceModel, QueryGoal, QueryOptions, Rbf, UncertaintyLevels,
};

fn trained(seed: u64, d: usize, n: usize) -> PreferenceModel {
    trained_with(seed, d, n, 0.5)
}

fn trained_with(seed: u64, d: usize, n: usize, gamma: f64) -> PreferenceModel {
    let k = Rbf::from_gamma(gamma).unwrap();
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
        let level = level_of(gap);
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
        let ig_goal = QueryGoal::InformationGain;
        let (a, b) = m.next_query_for(ig_goal, Some(&bounds), seed).unwrap();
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
            .next_query_among_for(
                ig_goal,
                Points::new(&xa, d).unwrap(),
                Points::new(&xb, d).unwrap(),
            )
            .unwrap();
        assert_eq!(ig[i], random_best);
    }
}

#[test]
fn learn_goal_beats_random_pairs_on_fresh_reference_points() {
    // the box search scores with its own reference points and takes the best of its
    // screened random pairs; judged on 1000 other reference points, its pick removes
    // more of their variance than 99% of 2000 fresh random pairs. In 5-D the
    // lengthscale is half the box: with the 2-D/3-D lengthscale (1/6 of the box) 128
    // spread points are too few to represent 6^5 independent cells.
    for (seed, d, n, gamma) in [(11, 2, 20, 0.5), (12, 3, 30, 0.5), (13, 5, 30, 0.05)] {
        let m = trained_with(seed, d, n, gamma);
        let bounds = vec![(-3.0, 3.0); d];
        let (a, b) = m.next_query_with(Some(&bounds), seed).unwrap();
        let mut r = rng(300 + seed);
        let refs: Vec<f64> = (0..1000 * d).map(|_| r.random_range(-3.0..3.0)).collect();
        let refs = Points::new(&refs, d).unwrap();
        let pick = m
            .expected_variance_reduction(
                Points::new(&a, d).unwrap(),
                Points::new(&b, d).unwrap(),
                refs,
            )
            .unwrap()[0];
        let xa: Vec<f64> = (0..2000 * d).map(|_| r.random_range(-3.0..3.0)).collect();
        let xb: Vec<f64> = (0..2000 * d).map(|_| r.random_range(-3.0..3.0)).collect();
        let (qa, qb) = (Points::new(&xa, d).unwrap(), Points::new(&xb, d).unwrap());
        let mut random = m.expected_variance_reduction(qa, qb, refs).unwrap();
        random.sort_by(f64::total_cmp);
        let (q99, best) = (random[1980], random[1999]);
        eprintln!("d = {d}: pick {pick:.5}, random 99% {q99:.5}, best {best:.5}");
        assert!(pick >= q99, "d = {d}: pick {pick} < 99% of random {q99}");
        // its queries are not all on the boundary (the paper's IG puts them there)
        let on_edge = a
            .iter()
            .chain(&b)
            .filter(|v| (v.abs() - 3.0).abs() < 1e-9)
            .count();
        assert!(
            on_edge < 2 * d,
            "d = {d}: every coordinate on the boundary: {a:?} {b:?}"
        );
        // among candidates the pick is the argmax of scores() (reference: the candidates)
        let i = m.next_query_among(qa, qb).unwrap();
        let s = m.scores(qa, qb, QueryGoal::Learn).unwrap();
        let best = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(s[i], best);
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

/// Sessions of weak answers ("very uncertain"), with and without the GMM, in a box and over
/// listed items: no pair is asked twice, nor one within `REPEAT_RADIUS` of an asked one. With `allow_repeats` (the behaviour before the
/// option existed) the same sessions do repeat pairs, so this test fails on it.
#[test]
fn no_pair_is_asked_twice() {
    let run = |allow: bool, gmm: bool, items: bool| -> usize {
        let k = Rbf::from_gamma(0.3).unwrap();
        let mut m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap())
            .with_query_options(uupl_core::QueryOptions {
                allow_repeats: allow,
                screening_pairs: 256,
                ..Default::default()
            })
            .unwrap();
        if !gmm {
            m = m.with_gmm(None).unwrap();
        }
        let list: Vec<f64> = (0..8)
            .flat_map(|i| [i as f64, (i * 3 % 8) as f64])
            .collect();
        let (mut xa, mut xb) = (Vec::new(), Vec::new());
        for i in 0..8 {
            for j in 0..8 {
                if i != j {
                    xa.extend_from_slice(&list[2 * i..2 * i + 2]);
                    xb.extend_from_slice(&list[2 * j..2 * j + 2]);
                }
            }
        }
        let bounds = [(0.0, 10.0), (0.0, 10.0)];
        let mut asked: Vec<(Vec<f64>, Vec<f64>)> = Vec::new();
        let mut repeats = 0;
        for step in 0..20 {
            let (a, b) = if items {
                let i = m
                    .next_query_among(Points::new(&xa, 2).unwrap(), Points::new(&xb, 2).unwrap())
                    .unwrap();
                (xa[2 * i..2 * i + 2].to_vec(), xb[2 * i..2 * i + 2].to_vec())
            } else {
                m.next_query(&bounds, step).unwrap()
            };
            // the same pair, or one within REPEAT_RADIUS lengthscales of it
            let r2 = uupl_core::REPEAT_RADIUS * uupl_core::REPEAT_RADIUS;
            let near = |x: &[f64], y: &[f64]| m.kernel().normalised_sq_dist(x, y) <= r2;
            if asked
                .iter()
                .any(|(p, q)| (near(p, &a) && near(q, &b)) || (near(p, &b) && near(q, &a)))
            {
                repeats += 1;
            }
            asked.push((a.clone(), b.clone()));
            // the person likes x0 a little and x1 a little less, and is never sure
            let u = |x: &[f64]| 0.1 * x[0] + 0.05 * x[1];
            let level = if step % 2 == 0 {
                Level::Uncertain
            } else {
                Level::VeryUncertain
            };
            if u(&a) >= u(&b) {
                m.add(&a, &b, level).unwrap();
            } else {
                m.add(&b, &a, level).unwrap();
            }
        }
        repeats
    };
    let mut before = 0;
    for gmm in [true, false] {
        for items in [true, false] {
            assert_eq!(run(false, gmm, items), 0, "gmm {gmm}, items {items}");
            before += run(true, gmm, items);
        }
    }
    eprintln!("repeats with allow_repeats: {before}");
    assert!(
        before > 0,
        "the sessions must repeat pairs when repeats are allowed"
    );
}

#[test]
fn next_query_uses_the_model_bounds_by_default() {
    let k = Rbf::ard_from_lengthscales(&[0.3, 20.0]).unwrap();
    let levels = UncertaintyLevels::design(&k).unwrap();
    let m = PreferenceModel::new(k.clone(), levels);
    assert!(m.next_query_with(None, 0).is_err());
    let box_ = [(0.0, 1.0), (20.0, 80.0)];
    let m = m.with_bounds(&box_).unwrap();
    let (a, b) = m.next_query_with(None, 3).unwrap();
    for x in [&a, &b] {
        assert!(
            x[0] >= 0.0 && x[0] <= 1.0 && x[1] >= 20.0 && x[1] <= 80.0,
            "{x:?}"
        );
    }
    assert_eq!(m.next_query_with(Some(&box_), 3).unwrap(), (a, b));
}

#[test]
fn best_goal_beats_random_pairs_and_asks_near_the_predicted_optimum() {
    for (seed, d, n) in [(5, 1, 10), (6, 2, 30), (7, 3, 40)] {
        let m = trained(seed, d, n);
        let bounds = vec![(-3.0, 3.0); d];
        let (a, b) = m
            .next_query_for(QueryGoal::Best, Some(&bounds), seed)
            .unwrap();
        let pa = Points::new(&a, d).unwrap();
        let pb = Points::new(&b, d).unwrap();
        let best = m.expected_best_utility(pa, pb).unwrap()[0];
        let mut r = rng(200 + seed);
        let xa: Vec<f64> = (0..10_000 * d).map(|_| r.random_range(-3.0..3.0)).collect();
        let xb: Vec<f64> = (0..10_000 * d).map(|_| r.random_range(-3.0..3.0)).collect();
        let (qa, qb) = (Points::new(&xa, d).unwrap(), Points::new(&xb, d).unwrap());
        let eubo = m.expected_best_utility(qa, qb).unwrap();
        let random_best = eubo.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(best >= random_best, "d = {d}: {best} < {random_best}");
        let i = m.next_query_among_for(QueryGoal::Best, qa, qb).unwrap();
        assert_eq!(eubo[i], random_best);
        // one of the two points has a mean near the best mean of the random points
        let means = m.predict_mean(Points::new(&xa, d).unwrap()).unwrap();
        let (lo, hi) = means
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                (l.min(v), h.max(v))
            });
        let asked = m
            .predict_mean(Points::new(&[a, b].concat(), d).unwrap())
            .unwrap();
        let top = asked[0].max(asked[1]);
        assert!(
            top >= hi - 0.1 * (hi - lo),
            "d = {d}: best asked mean {top}, range of means {lo}..{hi}"
        );
        // the learning goal scores the same pairs by information gain instead
        let ig_pick = m.next_query_among_for(QueryGoal::Learn, qa, qb).unwrap();
        assert_eq!(ig_pick, m.next_query_among(qa, qb).unwrap());
    }
}

#[test]
fn the_first_queries_are_random_pairs_unless_switched_off() {
    let m = trained(21, 2, 4); // 4 answers: below the default 10
    let bounds = vec![(-3.0, 3.0); 2];
    let (a, b) = m.next_query_with(Some(&bounds), 5).unwrap();
    assert!(a.iter().chain(&b).all(|v| (-3.0..=3.0).contains(v)));
    // a uniform pair from the seed: not the acquisition's choice
    let active = m
        .clone()
        .with_query_options(QueryOptions {
            initial_random: 0,
            ..QueryOptions::default()
        })
        .unwrap();
    let (c, e) = active.next_query_with(Some(&bounds), 5).unwrap();
    assert_ne!((a.clone(), b.clone()), (c, e));
    // different seeds give different random pairs; the same seed the same pair
    assert_ne!(m.next_query_with(Some(&bounds), 6).unwrap().0, a);
    assert_eq!(
        m.next_query_with(Some(&bounds), 5).unwrap(),
        (a.clone(), b.clone())
    );
    // after an answer the same seed draws a new pair (no repeat from a fixed seed)
    let mut answered = m.clone();
    answered.add(&a, &b, Level::Uncertain).unwrap();
    assert_ne!(answered.next_query_with(Some(&bounds), 5).unwrap(), (a, b));
    // among candidates, a random candidate (seeded by the number of answers)
    let mut r = rng(22);
    let xa: Vec<f64> = (0..200).map(|_| r.random_range(-3.0..3.0)).collect();
    let xb: Vec<f64> = (0..200).map(|_| r.random_range(-3.0..3.0)).collect();
    let (qa, qb) = (Points::new(&xa, 2).unwrap(), Points::new(&xb, 2).unwrap());
    let i = m.next_query_among(qa, qb).unwrap();
    assert_eq!(i, m.next_query_among(qa, qb).unwrap());
    assert!(i < 100);
    let j = active.next_query_among(qa, qb).unwrap();
    let s = active.scores(qa, qb, QueryGoal::Learn).unwrap();
    assert_eq!(s[j], s.iter().copied().fold(f64::NEG_INFINITY, f64::max));
    let mut bad = m.clone();
    let err = bad.set_query_options(QueryOptions {
        reference_points: 0,
        ..QueryOptions::default()
    });
    assert!(err.is_err());
    assert_eq!(bad.query_options(), m.query_options());
}

/// A model of lengthscale `l` with one answer, `(0, 0)` over `(4, 4)` at `level`, that asks
/// actively from the first query.
fn one_answer_asking_at_once(l: f64, level: Level) -> PreferenceModel {
    let k = Rbf::from_lengthscale(l).unwrap();
    let mut m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap())
        .with_query_options(QueryOptions {
            initial_random: 0,
            ..Default::default()
        })
        .unwrap();
    m.add(&[0.0, 0.0], &[4.0, 4.0], level).unwrap();
    m
}

/// A pair within `REPEAT_RADIUS` lengthscales of an answered one is the same question:
/// not asked while another candidate exists, and only when every candidate is one.
#[test]
fn a_pair_a_hair_away_from_an_answered_one_is_not_asked() {
    let mut m = one_answer_asking_at_once(2.0, Level::VeryUncertain);
    let hair = 0.5 * uupl_core::REPEAT_RADIUS * 2.0; // half the radius, in user units
    let near = [hair, 0.0, 4.0, 4.0 - hair * 0.5];
    // two points a thousandth of a lengthscale apart: their gap tells almost nothing
    let far = [1.0, 3.0, 1.0, 3.002];
    let (xa, xb): (Vec<f64>, Vec<f64>) = (
        [&near[..2], &far[..2]].concat(),
        [&near[2..], &far[2..]].concat(),
    );
    let i = m
        .next_query_among(Points::new(&xa, 2).unwrap(), Points::new(&xb, 2).unwrap())
        .unwrap();
    assert_eq!(i, 1, "the near-repeat was asked");
    // the near-repeat alone is still returned (nothing else to ask)
    let i = m
        .next_query_among(
            Points::new(&near[..2], 2).unwrap(),
            Points::new(&near[2..], 2).unwrap(),
        )
        .unwrap();
    assert_eq!(i, 0);
    // with repeats allowed it is an ordinary candidate, and the better one: the check is
    // what kept it out above
    m.set_query_options(QueryOptions {
        initial_random: 0,
        allow_repeats: true,
        ..Default::default()
    })
    .unwrap();
    let scores = m
        .scores(
            Points::new(&xa, 2).unwrap(),
            Points::new(&xb, 2).unwrap(),
            QueryGoal::Learn,
        )
        .unwrap();
    assert!(scores[0] > scores[1], "{scores:?}");
    let i = m
        .next_query_among(Points::new(&xa, 2).unwrap(), Points::new(&xb, 2).unwrap())
        .unwrap();
    assert_eq!(i, 0);
}

/// With lengthscales fitted, the candidate search maximises the weighted mean of the
/// scores under the acquisition's lengthscale hypotheses, each computed on its own
/// refitted model.
#[test]
fn a_fitting_model_scores_candidates_averaged_over_its_lengthscale_hypotheses() {
    let bounds = [(0.0, 1.0), (0.0, 1.0)];
    let mut m = PreferenceModel::default_for(&bounds).unwrap();
    let mut r = rng(21);
    let truth = |x: &[f64]| (6.0 * x[0]).sin() + x[1];
    for _ in 0..15 {
        let a = [r.random_range(0.0..1.0), r.random_range(0.0..1.0)];
        let b = [r.random_range(0.0..1.0), r.random_range(0.0..1.0)];
        let gap = truth(&a) - truth(&b);
        if gap >= 0.0 {
            m.add(&a, &b, level_of(gap)).unwrap();
        } else {
            m.add(&b, &a, level_of(-gap)).unwrap();
        }
    }
    let n = 300;
    let xa: Vec<f64> = (0..2 * n).map(|_| r.random_range(0.0..1.0)).collect();
    let xb: Vec<f64> = (0..2 * n).map(|_| r.random_range(0.0..1.0)).collect();
    for goal in [
        QueryGoal::Learn,
        QueryGoal::Best,
        QueryGoal::InformationGain,
    ] {
        let mut mean = vec![0.0; n];
        let h = m.acquisition_hypotheses_for(goal);
        assert_eq!(h.len(), uupl_core::HEDGE_STEPS.len(), "{goal:?} {h:?}");
        for &(f, w) in &h {
            let theta: Vec<f64> = m
                .kernel()
                .log_lengthscales()
                .iter()
                .map(|t| t + f.ln())
                .collect();
            let mut mk = m.clone();
            mk.set_hyperparameters(
                m.kernel().with_log_lengthscales(&theta).unwrap(),
                *m.levels(),
            )
            .unwrap();
            let s = mk.scores(pts(&xa, 2), pts(&xb, 2), goal).unwrap();
            for (acc, v) in mean.iter_mut().zip(s) {
                *acc += w * v;
            }
        }
        let i = m
            .next_query_among_for(goal, pts(&xa, 2), pts(&xb, 2))
            .unwrap();
        let best = mean.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(
            mean[i] >= best - 1e-9 * best.abs().max(1.0),
            "{goal:?}: picked {} against the best mean {best}",
            mean[i]
        );
        // and it differs from the fitted lengthscales alone somewhere (else the test
        // could not tell the two apart)
        let alone = m.scores(pts(&xa, 2), pts(&xb, 2), goal).unwrap();
        assert!(alone
            .iter()
            .zip(&mean)
            .any(|(a, b)| (a - b).abs() > 1e-6 * b.abs().max(1e-12)));
    }
    // a model that does not fit its lengthscales scores at them alone
    let mut fixed = m.clone();
    fixed
        .set_hyperparameter_options(uupl_core::HyperparameterOptions::fixed())
        .unwrap();
    let alone = fixed
        .scores(pts(&xa, 2), pts(&xb, 2), QueryGoal::Learn)
        .unwrap();
    let i = fixed
        .next_query_among_for(QueryGoal::Learn, pts(&xa, 2), pts(&xb, 2))
        .unwrap();
    assert_eq!(
        alone[i],
        alone.iter().copied().fold(f64::NEG_INFINITY, f64::max)
    );
}

/// When long lengthscales put every candidate within `REPEAT_RADIUS` of an answered pair,
/// an exact repeat is still not asked while another candidate exists (found on
/// `benchmarks/functions.py`, where `goal="best"` asked 3 exact repeats in 2600 queries).
#[test]
fn an_answered_pair_is_not_asked_again_when_the_radius_covers_the_box() {
    let m = one_answer_asking_at_once(1000.0, Level::Confident);
    // the answered pair itself (either order), and a pair 1 unit away from it: within
    // the radius of 100 units, but not the same question
    let xa = [4.0, 4.0, 0.0, 0.0, 1.0, 0.0];
    let xb = [0.0, 0.0, 4.0, 4.0, 4.0, 4.0];
    for goal in [
        QueryGoal::Learn,
        QueryGoal::Best,
        QueryGoal::InformationGain,
    ] {
        let i = m
            .next_query_among_for(goal, pts(&xa, 2), pts(&xb, 2))
            .unwrap();
        assert_eq!(i, 2, "{goal:?}");
    }
    // in the box too: never the answered pair
    for seed in 0..5 {
        let (a, b) = m
            .next_query_for(QueryGoal::Best, Some(&[(0.0, 4.0), (0.0, 4.0)]), seed)
            .unwrap();
        let same = |p: &[f64], q: &[f64]| p == q;
        assert!(
            !((same(&a, &[0.0, 0.0]) && same(&b, &[4.0, 4.0]))
                || (same(&a, &[4.0, 4.0]) && same(&b, &[0.0, 0.0]))),
            "seed {seed}: {a:?} {b:?}"
        );
    }
}
