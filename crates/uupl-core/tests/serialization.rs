//! Versioned JSON round trips.

mod common;

use common::*;
use uupl_core::{
    AcquisitionScale, GmmScaling, Level, Points, PreferenceModel, Rbf, UncertaintyLevels,
    UuplError, MODEL_VERSION,
};

/// The `"version":N` of a file this build writes.
fn current() -> String {
    format!("\"version\":{MODEL_VERSION}")
}

fn model() -> PreferenceModel {
    let (m, _) = random_model(
        3,
        2,
        30,
        15,
        UncertaintyLevels::new([0.3, 0.6, 1.2, 2.5]).unwrap(),
        0.5,
    );
    m
}

#[test]
fn round_trip_is_exact() {
    let m = model()
        .with_acquisition(AcquisitionScale::Level(Level::Uncertain))
        .unwrap();
    let s = m.to_json();
    let back = PreferenceModel::<Rbf>::from_json(&s).unwrap();
    assert_eq!(
        back.to_json(),
        s,
        "JSON -> model -> JSON must be the identity"
    );
    assert_eq!(back.points().as_slice(), m.points().as_slice());
    assert_eq!(back.comparisons(), m.comparisons());
    assert_eq!(back.alpha(), m.alpha());
    let x: Vec<f64> = (0..40).map(|i| -2.0 + 0.1 * i as f64).collect();
    let (p, q) = (
        m.predict(Points::new(&x, 2).unwrap()).unwrap(),
        back.predict(Points::new(&x, 2).unwrap()).unwrap(),
    );
    assert_eq!(p, q, "predictions must be bit-identical after a round trip");
    // and the restored model keeps learning like the original
    let (mut m2, mut b2) = (m.clone(), back);
    m2.add(&[0.1, 0.2], &[1.0, -1.0], Level::Confident).unwrap();
    b2.add(&[0.1, 0.2], &[1.0, -1.0], Level::Confident).unwrap();
    assert_eq!(m2.to_json(), b2.to_json());
}

#[test]
fn round_trip_of_empty_and_ard_models() {
    let k = Rbf::ard_from_lengthscales(&[1.0, 2.0]).unwrap();
    let m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap())
        .with_gmm(None)
        .unwrap();
    let s = m.to_json();
    let back = PreferenceModel::<Rbf>::from_json(&s).unwrap();
    assert_eq!(back.to_json(), s);
    assert!(back.gmm().is_none());
    let m = m
        .with_gmm(Some(GmmScaling::new([2.0, 1.0, 0.5, 0.25], 0.3).unwrap()))
        .unwrap();
    assert_eq!(
        PreferenceModel::<Rbf>::from_json(&m.to_json())
            .unwrap()
            .to_json(),
        m.to_json()
    );
}

#[test]
fn rejects_unknown_versions_and_corrupt_files() {
    let s = model().to_json();
    let next = format!("\"version\":{}", MODEL_VERSION + 1);
    let v8 = s.replacen(&current(), &next, 1);
    assert_eq!(
        PreferenceModel::<Rbf>::from_json(&v8).unwrap_err(),
        UuplError::UnknownVersion {
            format: "uupl-model",
            found: MODEL_VERSION + 1,
            supported: MODEL_VERSION
        }
    );
    let v0 = s.replacen(&current(), "\"version\":0", 1);
    assert!(matches!(
        PreferenceModel::<Rbf>::from_json(&v0),
        Err(UuplError::UnknownVersion { found: 0, .. })
    ));
    let bad = [
        "not json".to_string(),
        "{}".to_string(),
        s.replacen("\"format\":\"uupl-model\"", "\"format\":\"other\"", 1),
        s.replacen(&current(), "\"version\":\"5\"", 1),
        s.replacen("\"isotropic\":0.5", "\"isotropic\":-0.5", 1),
        s.replacen("\"isotropic\"", "\"isotropik\"", 1),
        s.replacen("\"beta\":[", "\"beta\":[1.0,", 1),
        s.replacen("\"beta\":[", "\"alpha\":[", 1),
        s.replacen(&current(), "\"version\":1", 1),
        s.replacen("\"kind\":\"probit\"", "\"kind\":\"cauchit\"", 1),
        s.replacen("\"schedule\":\"fixed\"", "\"schedule\":{\"every\":0}", 1),
        s.replacen("\"kernel_kind\":\"rbf\",", "", 1),
        s.replacen("\"comparisons\":[[0,1,", "\"comparisons\":[[0,0,", 1),
        s.replacen("\"comparisons\":[[0,1,", "\"comparisons\":[[0,999,", 1),
        s.replacen("\"levels\":[", "\"levels\":[-1.0,", 1),
    ];
    for b in &bad {
        assert_ne!(b, &s, "the corruption must change the file");
        assert!(
            PreferenceModel::<Rbf>::from_json(b).is_err(),
            "accepted: {}",
            &b[..b.len().min(120)]
        );
    }
    // a level outside 1..4 inside the file
    let lv = s.replacen(
        "\"comparisons\":[[0,1,",
        "\"comparisons\":[[0,1,7],[0,1,",
        1,
    );
    assert!(PreferenceModel::<Rbf>::from_json(&lv).is_err());
}

#[test]
fn levels_outside_the_accurate_range_in_a_file_are_a_format_error() {
    let m = model();
    let s = m.to_json();
    let start = s.find("\"levels\":[").unwrap() + "\"levels\":[".len();
    let end = start + s[start..].find(']').unwrap();
    let tiny = format!("{}1e-200,1e-200,1e-200,1e-200{}", &s[..start], &s[end..]);
    match PreferenceModel::<Rbf>::from_json(&tiny) {
        Err(UuplError::Format(msg)) => assert!(msg.contains("levels"), "{msg}"),
        other => panic!("expected a format error, got {other:?}"),
    }
}

/// A version-1 file (the comparison-space mode `alpha`, one entry per answer) is read,
/// converted and gives the same posterior.
#[test]
fn version_1_files_are_read() {
    let m = model();
    let v1 = common::as_version_1(&m);
    let back = PreferenceModel::<Rbf>::from_json(&v1).unwrap();
    assert!(back.fit_report().converged);
    let x: Vec<f64> = (0..40).map(|i| -2.0 + 0.1 * i as f64).collect();
    let (p, q) = (
        m.predict(Points::new(&x, 2).unwrap()).unwrap(),
        back.predict(Points::new(&x, 2).unwrap()).unwrap(),
    );
    for i in 0..p.mean.len() {
        assert!((p.mean[i] - q.mean[i]).abs() < 1e-9);
        assert!((p.variance[i] - q.variance[i]).abs() < 1e-9);
    }
}

/// A Matern model with bounds, scheduled fitting and a fit report: version 3 stores all of
/// it and round-trips bit for bit; the same file read as a version 2 file keeps the data
/// and the mode and falls back to no bounds and fixed hyperparameters.
#[test]
fn version_3_round_trips_bounds_evidence_and_the_kernel_kind() {
    use uupl_core::{AnyKernel, FitSchedule, HyperparameterOptions, Matern, Nu};
    let kernel: AnyKernel = Matern::ard(Nu::ThreeHalves, &[0.3, 20.0]).unwrap().into();
    let levels = UncertaintyLevels::design(&kernel).unwrap();
    let opts = HyperparameterOptions {
        schedule: FitSchedule::Every(3),
        ..HyperparameterOptions::default()
    };
    let mut m = PreferenceModel::new(kernel, levels)
        .with_bounds(&[(0.0, 1.0), (20.0, 80.0)])
        .unwrap()
        .with_hyperparameter_options(opts)
        .unwrap();
    for i in 0..7 {
        let t = i as f64 / 7.0;
        m.add(
            &[t, 30.0 + 5.0 * t],
            &[1.0 - t, 70.0 - 40.0 * t],
            uupl_core::Level::Confident,
        )
        .unwrap();
    }
    assert!(m.hyperparameter_report().is_some());
    let s = m.to_json();
    assert!(
        s.contains(&current()) && s.contains("\"kernel_kind\":\"matern32\""),
        "{s}"
    );
    let back = PreferenceModel::<AnyKernel>::from_json(&s).unwrap();
    assert_eq!(back.to_json(), s);
    assert_eq!(back.bounds(), m.bounds());
    assert_eq!(back.hyperparameter_options(), opts);
    assert_eq!(back.kernel(), m.kernel());
    assert_eq!(back.hyperparameter_report(), m.hyperparameter_report());
    // read as a version 2 file: no bounds, fixed, same mode and predictions
    let v2 = common::as_version_2(&m);
    let old = PreferenceModel::<AnyKernel>::from_json(&v2).unwrap();
    assert_eq!(old.bounds(), None);
    assert_eq!(old.hyperparameter_options().schedule, FitSchedule::Fixed);
    assert_eq!(old.pair_weights(), m.pair_weights());
    // a version 2 file must not carry version 3 fields, and the kind must match
    let mixed = s.replacen(&current(), "\"version\":2", 1);
    assert!(matches!(
        PreferenceModel::<AnyKernel>::from_json(&mixed),
        Err(UuplError::Format(_))
    ));
    let wrong = s.replacen("\"kernel_kind\":\"matern32\"", "\"kernel_kind\":\"rbf\"", 1);
    match PreferenceModel::<AnyKernel>::from_json(&wrong) {
        Err(UuplError::Format(msg)) => assert!(msg.contains("kernel_kind"), "{msg}"),
        other => panic!("expected a format error, got {other:?}"),
    }
    let bad_bounds = s.replacen("\"bounds\":[[0.0,1.0]", "\"bounds\":[[1.0,0.0]", 1);
    match PreferenceModel::<AnyKernel>::from_json(&bad_bounds) {
        Err(UuplError::Format(msg)) => assert!(msg.contains("bounds"), "{msg}"),
        other => panic!("expected a format error, got {other:?}"),
    }
}

/// Version 4: the likelihood and the "no preference" answers round-trip bit for bit; a
/// version 3 file (probit, no ties) still reads; ties the likelihood cannot explain,
/// or that point at no answer, are format errors that name the field.
#[test]
fn version_4_round_trips_likelihood_and_ties() {
    use uupl_core::{AnyLikelihood, Level};
    let kernel = Rbf::from_gamma(0.5).unwrap();
    let levels = UncertaintyLevels::design(&kernel).unwrap();
    let lik = AnyLikelihood::from_name("ordered_probit")
        .and_then(|l| l.with_tie_band(0.7))
        .unwrap();
    let mut m = PreferenceModel::new(kernel, levels)
        .with_likelihood(lik)
        .unwrap();
    m.add(&[0.0, 0.0], &[1.0, 0.5], Level::Confident).unwrap();
    m.add_tie(&[1.0, 0.5], &[-1.0, 0.2], Level::Uncertain)
        .unwrap();
    m.add_tie(&[0.0, 0.0], &[1.0, 0.5], Level::VeryUncertain)
        .unwrap();
    let s = m.to_json();
    assert!(
        s.contains("\"ties\":[1,2]") && s.contains("\"band\":0.7"),
        "{s}"
    );
    let back = PreferenceModel::<Rbf>::from_json(&s).unwrap();
    assert_eq!(back.to_json(), s);
    assert_eq!(back.likelihood(), lik);
    assert_eq!(back.comparisons(), m.comparisons());
    // a version 3 file of a probit model still reads as a probit model
    let mut p = PreferenceModel::new(Rbf::from_gamma(0.5).unwrap(), levels);
    p.add(&[0.0, 0.0], &[1.0, 0.5], Level::Confident).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&p.to_json()).unwrap();
    let o = v.as_object_mut().unwrap();
    o.remove("likelihood");
    o.remove("ties");
    o.remove("point_weights");
    o.remove("answer_noise");
    o.insert("version".into(), serde_json::json!(3));
    let v3 = PreferenceModel::<Rbf>::from_json(&serde_json::to_string(&v).unwrap()).unwrap();
    assert_eq!(v3.likelihood(), AnyLikelihood::Probit);
    assert_eq!(v3.pair_weights(), p.pair_weights());
    for (edit, what) in [
        (s.replacen(&current(), "\"version\":3", 1), "version 3"),
        (s.replacen("\"ties\":[1,2]", "\"ties\":[1,9]", 1), "ties"),
        (s.replacen("\"ties\":[1,2]", "\"ties\":[1,1]", 1), "ties"),
        (
            s.replacen(
                "{\"kind\":\"ordered_probit\",\"band\":0.7}",
                "{\"kind\":\"probit\"}",
                1,
            ),
            "ties",
        ),
        (s.replacen("\"band\":0.7", "\"band\":-1.0", 1), "likelihood"),
    ] {
        match PreferenceModel::<Rbf>::from_json(&edit) {
            Err(UuplError::Format(msg)) => assert!(msg.contains(what), "{what}: {msg}"),
            other => panic!("{what}: expected a format error, got {other:?}"),
        }
    }
}
