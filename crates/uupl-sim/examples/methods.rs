//! Final accuracy of each method on each task (mean +- std over trials).
//!
//! `cargo run --release -p uupl-sim --example methods -- [trials]`
//!
//! Driving is evaluated on an 11^4 sub-grid here to keep it quick.

use uupl_sim::{run_trial, Driving, Method, PersonConfig, Tabletop, Task, Thermal};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let trials: u64 = std::env::args().nth(1).map_or(Ok(3), |s| s.parse())?;
    let tasks: Vec<Box<dyn Task>> = vec![Box::new(Thermal), Box::new(Tabletop), Box::new(Driving)];
    let methods = Method::ALL;
    for task in &tasks {
        // driving: every second value along each axis, 11^4 points
        let grid = task.grid_every(if task.name() == "driving" { 2 } else { 1 });
        for m in methods {
            let start = std::time::Instant::now();
            let r: Vec<f64> = (0..trials)
                .map(|s| {
                    run_trial(
                        task.as_ref(),
                        m,
                        PersonConfig::default(),
                        task.queries(),
                        task.queries(),
                        &grid,
                        s,
                    )
                    .map(|t| t.final_accuracy())
                })
                .collect::<Result<_, _>>()?;
            let mean = r.iter().sum::<f64>() / r.len() as f64;
            let sd = (r.iter().map(|x| (x - mean).powi(2)).sum::<f64>()
                / (r.len() as f64 - 1.0).max(1.0))
            .sqrt();
            println!(
                "{:<9} {:<28} r = {mean:.4} +- {sd:.4}  ({:.1?})",
                task.name(),
                m.name(),
                start.elapsed()
            );
        }
    }
    Ok(())
}
