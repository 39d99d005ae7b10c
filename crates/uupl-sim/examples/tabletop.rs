//! The tabletop study in Rust: 50 actively chosen queries answered by a simulated person.
//!
//! `cargo run --release -p uupl-sim --example tabletop -- [seed] [queries]`

use uupl_core::{Points, PreferenceModel, Rbf, UncertaintyLevels};
use uupl_sim::{pearson, SimulatedPerson, Tabletop, Task, DEFAULT_LEVEL_CUTS};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args.get(1).map_or(Ok(0), |s| s.parse())?;
    let queries: u64 = args.get(2).map_or(Ok(50), |s| s.parse())?;
    let task = Tabletop;
    let kernel = Rbf::from_gamma(0.5)?;
    let mut model = PreferenceModel::new(kernel.clone(), UncertaintyLevels::design(&kernel)?);
    let mut person = SimulatedPerson::new(task.reward_range(), DEFAULT_LEVEL_CUTS, seed)?;
    let grid = task.grid();
    let truth: Vec<f64> = grid.chunks(2).map(|x| task.reward(x)).collect();
    let bounds = task.bounds();
    let start = std::time::Instant::now();
    for q in 0..queries {
        let (a, b) = model.next_query(&bounds, seed.wrapping_mul(1_000_003).wrapping_add(q))?;
        let ans = person.answer(task.reward(&a), task.reward(&b));
        let (w, l) = if ans.first_wins { (&a, &b) } else { (&b, &a) };
        model.add(w, l, ans.level)?;
        if (q + 1) % 10 == 0 {
            let mean = model.predict_mean(Points::new(&grid, 2)?)?;
            println!("query {:>3}: r = {:.4}", q + 1, pearson(&mean, &truth)?);
        }
    }
    println!("{} queries in {:.2?}", queries, start.elapsed());
    Ok(())
}
