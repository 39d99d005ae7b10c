//! "No preference" answers against being forced to pick a side, on the three simulation
//! tasks: a person who says "no preference" for gaps below a threshold (UUPL with the
//! ordered-probit tie likelihood) against the same person forced to pick the better side
//! at level 4 for those gaps (UUPL with the paper's probit). Both see the same queries
//! rule, seeds and noise draws; the person is noisy (probit choice noise 5% of the range)
//! so the forced side is sometimes wrong.
//!
//! `cargo run --release -p uupl-sim --example ties -- [trials] [threshold ...]`
//!
//! Thresholds are fractions of the reward range (default `0.04`, the person's level-4
//! cut, and `0.08`). Driving is evaluated on an 11^4 sub-grid to keep it quick.

use uupl_sim::{
    run_trials, CloseCall, Driving, Method, PersonConfig, Tabletop, Task, Thermal,
    DEFAULT_LEVEL_CUTS,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let trials: usize = args.next().map_or(Ok(10), |s| s.parse())?;
    let mut thresholds: Vec<f64> = args.map(|s| s.parse()).collect::<Result<_, _>>()?;
    if thresholds.is_empty() {
        thresholds = vec![DEFAULT_LEVEL_CUTS[2], 0.08];
    }
    let tasks: Vec<Box<dyn Task>> = vec![Box::new(Thermal), Box::new(Tabletop), Box::new(Driving)];
    println!(
        "task      threshold  forced at level 4 (probit)   no preference (ties)   ties/answers"
    );
    for task in &tasks {
        // driving: every second value along each axis, 11^4 points
        let grid = task.grid_every(if task.name() == "driving" { 2 } else { 1 });
        for &below in &thresholds {
            let person = |answer| PersonConfig {
                noise: Some(0.05),
                close_calls: Some((below, answer)),
                ..PersonConfig::default()
            };
            let q = task.queries();
            let forced = run_trials(
                task.as_ref(),
                Method::Uupl(uupl_core::Branch::Rising),
                person(CloseCall::PickVeryUncertain),
                q,
                q,
                &grid,
                trials,
                0,
            )?;
            let ties = run_trials(
                task.as_ref(),
                Method::UuplTies,
                person(CloseCall::NoPreference),
                q,
                q,
                &grid,
                trials,
                0,
            )?;
            let stats = |t: &[uupl_sim::Trial]| {
                let r: Vec<f64> = t.iter().map(|t| t.final_accuracy()).collect();
                let mean = r.iter().sum::<f64>() / r.len() as f64;
                let sd = (r.iter().map(|x| (x - mean).powi(2)).sum::<f64>()
                    / (r.len() as f64 - 1.0).max(1.0))
                .sqrt();
                (mean, sd / (r.len() as f64).sqrt())
            };
            let (fm, fs) = stats(&forced);
            let (tm, ts) = stats(&ties);
            let n_ties: usize = ties.iter().map(|t| t.ties).sum();
            println!(
                "{:<9} {below:<10} r = {fm:.4} +- {fs:.4}           r = {tm:.4} +- {ts:.4}     {n_ties}/{}",
                task.name(),
                trials * q
            );
        }
    }
    Ok(())
}
