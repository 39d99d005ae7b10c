//! Versioned JSON round trips.

mod common;

use common::*;
use uupl_core::{
    AcquisitionScale, GmmScaling, Level, Points, PreferenceModel, Rbf, UncertaintyLevels, UuplError,
};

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
    let m = PreferenceModel::new(k.clone(), UncertaintyLevels::design(&k).unwrap()).with_gmm(None);
    let s = m.to_json();
    let back = PreferenceModel::<Rbf>::from_json(&s).unwrap();
    assert_eq!(back.to_json(), s);
    assert!(back.gmm().is_none());
    let m = m.with_gmm(Some(GmmScaling::new([2.0, 1.0, 0.5, 0.25], 0.3).unwrap()));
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
    let v3 = s.replacen("\"version\":2", "\"version\":3", 1);
    assert_eq!(
        PreferenceModel::<Rbf>::from_json(&v3).unwrap_err(),
        UuplError::UnknownVersion {
            format: "uupl-model",
            found: 3,
            supported: 2
        }
    );
    let v0 = s.replacen("\"version\":2", "\"version\":0", 1);
    assert!(matches!(
        PreferenceModel::<Rbf>::from_json(&v0),
        Err(UuplError::UnknownVersion { found: 0, .. })
    ));
    let bad = [
        "not json".to_string(),
        "{}".to_string(),
        s.replacen("\"format\":\"uupl-model\"", "\"format\":\"other\"", 1),
        s.replacen("\"version\":2", "\"version\":\"2\"", 1),
        s.replacen("\"isotropic\":0.5", "\"isotropic\":-0.5", 1),
        s.replacen("\"isotropic\"", "\"isotropik\"", 1),
        s.replacen("\"beta\":[", "\"beta\":[1.0,", 1),
        s.replacen("\"beta\":[", "\"alpha\":[", 1),
        s.replacen("\"version\":2", "\"version\":1", 1),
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
