//! Answers outside the model's bounds are refused (issue 35); predictions and queries
//! outside them are not; stored answers of an older file load as they are.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uupl_core::{
    AnyLikelihood, BestGoal, Level, OrderedProbit, Points, PreferenceModel, QueryOptions, Rbf,
    UncertaintyLevels, UuplError, BOUNDS_TOLERANCE_ULPS,
};

const BOX: [(f64, f64); 2] = [(0.0, 1.0), (20.0, 80.0)];

fn plain() -> PreferenceModel {
    let k = Rbf::from_gamma(0.5).unwrap();
    PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap())
}

/// A model with bounds [`BOX`] and three answers inside it.
fn boxed() -> PreferenceModel {
    let mut m = plain().with_bounds(&BOX).unwrap();
    m.add(&[0.2, 30.0], &[0.9, 70.0], Level::Confident).unwrap();
    m.add(&[0.5, 50.0], &[0.9, 70.0], Level::Uncertain).unwrap();
    m.add(&[0.0, 20.0], &[1.0, 80.0], Level::VeryConfident)
        .unwrap();
    m
}

/// The error of an out-of-bounds answer, with its fields.
fn outside(e: UuplError) -> (String, usize, f64, f64, f64) {
    match e {
        UuplError::OutsideBounds {
            what,
            feature,
            value,
            lo,
            hi,
        } => (what, feature, value, lo, hi),
        other => panic!("expected OutsideBounds, got {other:?}"),
    }
}

#[test]
fn an_answer_outside_the_bounds_is_refused_naming_the_feature_and_changes_nothing() {
    let mut m = boxed();
    let before = m.to_json();
    let e = m
        .add(&[0.2, 1e308], &[0.9, 70.0], Level::Confident)
        .unwrap_err();
    let text = e.to_string();
    assert_eq!(outside(e), ("winner".into(), 1, 1e308, 20.0, 80.0));
    for part in ["winner", "feature 1", "1e308", "[20.0, 80.0]"] {
        assert!(text.contains(part), "{part:?} not in {text:?}");
    }
    let e = m
        .add(&[0.2, 30.0], &[-0.5, 70.0], Level::Confident)
        .unwrap_err();
    assert_eq!(outside(e), ("loser".into(), 0, -0.5, 0.0, 1.0));
    assert_eq!(m.to_json(), before, "a refused answer changed the model");

    // in a batch, every row is checked before anything changes, and the row is named
    let w = [0.1, 30.0, 0.2, 40.0, 0.3, 50.0];
    let l = [0.6, 60.0, 0.7, 70.0, 0.8, 80.5];
    let levels = [Level::Confident; 3];
    let e = m
        .add_many(
            Points::new(&w, 2).unwrap(),
            Points::new(&l, 2).unwrap(),
            &levels,
        )
        .unwrap_err();
    assert_eq!(outside(e), ("losers[2]".into(), 1, 80.5, 20.0, 80.0));
    // the other forms of an answer go through the same check
    let e = m
        .add_answer(
            &[0.2, 30.0],
            &[1.5, 30.0],
            uupl_core::Answer::from_choice("b", 2).unwrap(),
        )
        .unwrap_err();
    assert_eq!(outside(e), ("winner".into(), 0, 1.5, 0.0, 1.0));
    assert_eq!(m.to_json(), before);
    assert_eq!(m.len(), 3);
}

#[test]
fn a_tie_outside_the_bounds_is_refused() {
    let mut m = plain()
        .with_bounds(&BOX)
        .unwrap()
        .with_likelihood(AnyLikelihood::OrderedProbit(
            OrderedProbit::new(0.5).unwrap(),
        ))
        .unwrap();
    m.add_tie(&[0.2, 30.0], &[0.4, 30.0], Level::Confident)
        .unwrap();
    let before = m.to_json();
    let e = m
        .add_tie(&[0.2, 30.0], &[0.4, 19.0], Level::Confident)
        .unwrap_err();
    assert_eq!(outside(e), ("loser".into(), 1, 19.0, 20.0, 80.0));
    assert_eq!(m.to_json(), before);
}

#[test]
fn points_on_the_boundary_and_rescaled_into_the_box_are_inside() {
    // random boxes near and far from 0, narrow and wide; points lo + (hi - lo) t for t in
    // [0, 1] (the ends included) are rescalings of the unit cube, which round by an ulp
    let mut rng = ChaCha8Rng::seed_from_u64(35);
    for trial in 0..100 {
        let lo = if trial % 3 == 0 {
            0.0
        } else {
            let s = if rng.random::<bool>() { 1.0 } else { -1.0 };
            s * 10f64.powf(rng.random_range(-3.0..7.0))
        };
        let width = 10f64.powf(rng.random_range(-4.0..5.0));
        let hi = lo + width;
        let bounds = [(lo, hi)];
        let mut m = plain().with_bounds(&bounds).unwrap();
        let w = hi - lo;
        let mut xs = vec![lo, hi, lo + w * 1.0, hi - w * 1.0];
        xs.extend((0..8).map(|_| lo + w * rng.random::<f64>()));
        for (i, x) in xs.iter().enumerate() {
            let other = if *x == lo { hi } else { lo };
            m.add(&[*x], &[other], Level::Uncertain)
                .unwrap_or_else(|e| {
                    panic!("trial {trial}, point {i} ({x:e} in [{lo:e}, {hi:e}]): {e}")
                });
        }
        // a point clearly beyond the ends is refused
        let scale = w.max(lo.abs()).max(hi.abs());
        for x in [hi + 1e-6 * scale, lo - 1e-6 * scale] {
            let e = m.add(&[x], &[lo], Level::Uncertain).unwrap_err();
            assert!(matches!(e, UuplError::OutsideBounds { .. }), "{e}");
        }
    }
}

#[test]
fn the_tolerance_is_a_few_ulps_of_the_box() {
    let mut m = plain().with_bounds(&[(0.0, 1.0)]).unwrap();
    let tol = BOUNDS_TOLERANCE_ULPS * f64::EPSILON;
    m.add(&[1.0 + 0.5 * tol], &[0.0], Level::Confident).unwrap();
    m.add(&[-0.5 * tol], &[0.5], Level::Confident).unwrap();
    assert!(m.add(&[1.0 + 2.0 * tol], &[0.0], Level::Confident).is_err());
    assert!(m.add(&[-2.0 * tol], &[0.0], Level::Confident).is_err());
}

#[test]
fn models_without_bounds_take_any_finite_answer() {
    let mut m = plain();
    m.add(&[1e308], &[-1e308], Level::Confident).unwrap();
    m.add(&[0.0], &[1.0], Level::Confident).unwrap();
    assert_eq!(m.len(), 2);
}

#[test]
fn predictions_queries_and_best_among_candidates_extrapolate() {
    let m = boxed();
    let far = [5.0, 200.0, -3.0, -10.0];
    let x = Points::new(&far, 2).unwrap();
    let p = m.predict(x).unwrap();
    assert!(p.mean.iter().chain(&p.variance).all(|v| v.is_finite()));
    let a = Points::new(&far[..2], 2).unwrap();
    let b = Points::new(&far[2..], 2).unwrap();
    assert!(m.information_gain(a, b).unwrap()[0].is_finite());
    assert!(m.expected_best_utility(a, b).unwrap()[0].is_finite());
    let best = m.best_among(x, BestGoal::Mean, 0).unwrap();
    assert!(best.point == far[..2] || best.point == far[2..]);
}

#[test]
fn a_file_with_stored_answers_outside_its_bounds_loads_and_keeps_them() {
    // written without bounds (or by a build that did not check them), bounds added in the
    // file: the stored answers are kept as they are; only new answers are checked
    let mut m = plain();
    m.add(&[0.2, 30.0], &[0.9, 70.0], Level::Confident).unwrap();
    m.add(&[3.0, 30.0], &[0.5, 95.0], Level::Uncertain).unwrap();
    let mut file: serde_json::Value = serde_json::from_str(&m.to_json()).unwrap();
    file["bounds"] = serde_json::json!([[0.0, 1.0], [20.0, 80.0]]);
    let mut back = PreferenceModel::<Rbf>::from_json(&file.to_string()).unwrap();
    assert_eq!(back.bounds(), Some(&BOX[..]));
    assert_eq!(back.points().as_slice(), m.points().as_slice());
    assert_eq!(back.comparisons(), m.comparisons());
    assert_eq!(back.latent_mode().unwrap(), m.latent_mode().unwrap());
    let again = PreferenceModel::<Rbf>::from_json(&back.to_json()).unwrap();
    assert_eq!(
        again.to_json(),
        back.to_json(),
        "the round trip keeps every answer"
    );
    let e = back
        .add(&[3.0, 30.0], &[0.5, 50.0], Level::Confident)
        .unwrap_err();
    assert!(
        matches!(e, UuplError::OutsideBounds { feature: 0, .. }),
        "{e}"
    );
    back.add(&[0.3, 30.0], &[0.5, 50.0], Level::Confident)
        .unwrap();
    assert_eq!(back.len(), 3);
}

#[test]
fn screening_and_reference_counts_no_query_could_use_are_refused_by_name() {
    let json = boxed().to_json();
    for (field, value) in [
        ("screening_pairs", 1u64 << 62),
        ("reference_points", 1u64 << 40),
    ] {
        let key = format!("\"{field}\":");
        let at = json.find(&key).unwrap() + key.len();
        let end = at + json[at..].find([',', '}']).unwrap();
        let edited = format!("{}{value}{}", &json[..at], &json[end..]);
        let e = PreferenceModel::<Rbf>::from_json(&edited).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains(field) && text.contains(&value.to_string()),
            "{text}"
        );
        assert!(!text.contains(&usize::MAX.to_string()), "{text}");
    }
    let e = plain()
        .with_query_options(QueryOptions {
            screening_pairs: usize::MAX / 3,
            ..QueryOptions::default()
        })
        .unwrap_err();
    assert!(e.to_string().contains("screening_pairs"), "{e}");
    // the largest allowed count passes the options and meets next_query's own cap with
    // its real size
    let m = boxed()
        .with_query_options(QueryOptions {
            screening_pairs: uupl_core::acquisition::MAX_SCREENING_PAIRS,
            initial_random: 0,
            ..QueryOptions::default()
        })
        .unwrap();
    let e = m.next_query(&BOX, 0).unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains(&(uupl_core::acquisition::MAX_SCREENING_PAIRS * 4).to_string()),
        "{text}"
    );
}

#[test]
fn json_that_is_not_an_object_is_not_a_model_file() {
    for text in ["[1,2]", "\"model.json\"", "3", "true", "null"] {
        let e = PreferenceModel::<Rbf>::from_json(text).unwrap_err();
        assert!(matches!(e, UuplError::Format(_)), "{e:?}");
        assert!(
            e.to_string().contains("not a model file (a JSON object)"),
            "{e}"
        );
    }
}
