//! Ask, answer, learn: `cargo run --release -p uupl-core --example quickstart`
use uupl_core::{Level, Points, PreferenceModel};

fn main() -> Result<(), uupl_core::UuplError> {
    let taste = |x: &[f64]| -(x[0] - 0.3).powi(2) - ((x[1] - 50.0) / 30.0).powi(2);
    let mut model = PreferenceModel::default_for(&[(0.0, 1.0), (20.0, 80.0)])?;
    for step in 0..20 {
        let (a, b) = model.next_query_with(None, step)?;
        let a_wins = taste(&a) >= taste(&b);
        let (w, l) = if a_wins { (&a, &b) } else { (&b, &a) };
        model.add(w, l, Level::Confident)?; // 1 very confident .. 4 very uncertain
    }
    let p = model.predict(Points::new(&[0.3, 50.0, 1.0, 20.0], 2)?)?;
    assert!(p.mean[0] > p.mean[1]);
    Ok(())
}
