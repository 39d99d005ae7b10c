//! The tabletop task in Rust: the library's default model asks 50 queries of a simulated
//! person, through the same loop as `uupl demo` (so `-- 0` prints what `uupl demo --seed 0`
//! prints).
//!
//! `cargo run --release -p uupl-sim --example tabletop -- [seed] [queries]`

use uupl_core::{Points, PreferenceModel};
use uupl_sim::active::{ActiveLoop, Observer, PersonAnswerer, QueryPolicy, StopRule};
use uupl_sim::{pearson, SimulatedPerson, Tabletop, Task, DEFAULT_LEVEL_CUTS};

/// Prints the accuracy every 10 answers.
struct Progress<'g> {
    grid: Points<'g>,
    truth: Vec<f64>,
}

impl<K: uupl_core::Kernel> Observer<K> for Progress<'_> {
    fn after_answer(
        &mut self,
        answers: usize,
        model: &PreferenceModel<K>,
    ) -> uupl_core::Result<()> {
        if answers % 10 == 0 {
            let r = pearson(&model.predict_mean(self.grid)?, &self.truth)?;
            println!("query {answers:>3}: r = {r:.4}");
        }
        Ok(())
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args.get(1).map_or(Ok(0), |s| s.parse())?;
    let queries: usize = args.get(2).map_or(Ok(50), |s| s.parse())?;
    let task = Tabletop;
    let bounds = task.bounds();
    // the model `uupl demo` runs: ARD RBF fitted after every answer, the paper's likelihood
    // with designed levels, GMM (`PreferenceModel::fitted` is the graded default)
    let mut model = PreferenceModel::paper_for(&bounds)?;
    let reward = |x: &[f64]| task.reward(x);
    let person = SimulatedPerson::new(task.reward_range(), DEFAULT_LEVEL_CUTS, seed)?;
    let mut answerer = PersonAnswerer::new(person, &reward);
    let grid = task.grid();
    let truth: Vec<f64> = grid.chunks(2).map(|x| task.reward(x)).collect();
    let mut progress = Progress {
        grid: Points::new(&grid, 2)?,
        truth: truth.clone(),
    };
    let start = std::time::Instant::now();
    ActiveLoop::new(&bounds, QueryPolicy::Library, seed).run(
        &mut model,
        &StopRule::After(queries),
        &mut answerer,
        &mut progress,
    )?;
    let elapsed = start.elapsed();
    let r = pearson(&model.predict_mean(Points::new(&grid, 2)?)?, &truth)?;
    println!("final accuracy (Pearson r on the 101 x 101 grid): {r:.4}");
    println!("{queries} queries in {elapsed:.2?}");
    Ok(())
}
