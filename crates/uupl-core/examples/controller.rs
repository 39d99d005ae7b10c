//! The loop a robot controller runs: ask, record the answer, predict, repeat.
//!
//! `cargo run --release -p uupl-core --example controller`
use uupl_core::{Level, Points, PreferenceModel, QueryGoal, Rbf};

/// Stands in for the person at the robot: which of two table positions should the cup
/// avoid less, and how sure are they? (A real controller shows both options and waits.)
fn ask_person(a: &[f64], b: &[f64]) -> (bool, Level) {
    let importance = |x: &[f64]| (-((x[0] - 2.0).powi(2) + (x[1] - 2.0).powi(2)) / 4.0).exp();
    let gap = importance(a) - importance(b);
    let level = match gap.abs() {
        g if g > 0.4 => Level::VeryConfident,
        g if g > 0.2 => Level::Confident,
        g if g > 0.05 => Level::Uncertain,
        _ => Level::VeryUncertain,
    };
    (gap >= 0.0, level)
}

fn main() -> Result<(), uupl_core::UuplError> {
    // the table in its own units: ARD RBF fitted after every answer, each level read as
    // the size of the gap (the graded answer model, its variance fitted too), GMM
    let table = [(-5.0, 5.0), (-5.0, 5.0)];
    let mut model = PreferenceModel::default_for(&table)?;
    for step in 0..30 {
        // 10 random pairs, then the pair that tells most about the whole table
        let (a, b) = model.next_query_with(None, step)?;
        let (a_wins, level) = ask_person(&a, &b);
        let (winner, loser) = if a_wins { (&a, &b) } else { (&b, &a) };
        model.add(winner, loser, level)?; // warm-started Laplace refit
    }
    println!(
        "fitted lengthscales: {:?}",
        model.hyperparameter_report().map(|r| &r.lengthscales)
    );
    // plan with the learned importance and its (unified) uncertainty
    let probes = [2.0, 2.0, -4.0, -4.0];
    let p = model.predict(Points::new(&probes, 2)?)?;
    let std = p
        .unified_variance()
        .iter()
        .map(|v| v.sqrt())
        .collect::<Vec<_>>();
    println!("importance at (2, 2): {:.3} +- {:.3}", p.mean[0], std[0]);
    println!("importance at (-4, -4): {:.3} +- {:.3}", p.mean[1], std[1]);
    assert!(p.mean[0] > p.mean[1]);
    // to find the single best spot instead of the whole map: goal "best" (EUBO)
    let (best_a, _) = model.next_query_for(QueryGoal::Best, None, 99)?;
    println!("next question for the best spot starts at {best_a:.2?}");
    // persist between sessions (versioned JSON, restored bit for bit)
    let saved = model.to_json();
    let restored = PreferenceModel::<Rbf>::from_json(&saved)?;
    assert_eq!(restored.to_json(), saved);
    Ok(())
}
