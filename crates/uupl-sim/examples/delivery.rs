//! Tabletop delivery: the loop a Kinova controller would run — ask the person about two
//! spots on the table, update the importance model, and after 20 answers plan the cup's
//! path with A* on the learned map, slowing down where the model is unsure. Then the same
//! study for every condition, priced on the true map.
//!
//! `cargo run --release -p uupl-sim --example delivery`

use nalgebra::Point2;
use uupl_core::{Level, Points, PreferenceModel, Rbf, UncertaintyLevels};
use uupl_sim::active::{ActiveLoop, Answerer, QueryPolicy, StopRule};
use uupl_sim::robot::astar::CostWeights;
use uupl_sim::robot::delivery::{
    delivery_study, map_grid, Learner, SpeedMap, DEFAULT_GOAL, DEFAULT_START, METRES_PER_UNIT,
};
use uupl_sim::robot::Condition;
use uupl_sim::{Method, Tabletop, Task, PARTICIPANT_CUTS};

/// The person at the table (here: the tabletop ground truth), with a level from the gap.
struct Person;

impl Answerer for Person {
    fn answer(&mut self, a: &[f64], b: &[f64]) -> uupl_core::Result<uupl_core::Answer> {
        let (ra, rb) = (Tabletop.reward(a), Tabletop.reward(b));
        let level = match (ra - rb).abs() / Tabletop.reward_range() {
            g if g > 0.25 => Level::VeryConfident,
            g if g > 0.12 => Level::Confident,
            g if g > 0.04 => Level::Uncertain,
            _ => Level::VeryUncertain,
        };
        Ok(if ra >= rb {
            uupl_core::Answer::first(level)
        } else {
            uupl_core::Answer::second(level)
        })
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // 1. The controller loop with a person: query, answer, update, 20 times (the project's
    //    one loop).
    let kernel = Rbf::from_gamma(0.3)?;
    let mut model = PreferenceModel::new(kernel.clone(), UncertaintyLevels::design(&kernel)?);
    let bounds = Tabletop.bounds();
    ActiveLoop::new(&bounds, QueryPolicy::Library, 0).run(
        &mut model,
        &StopRule::After(20),
        &mut Person,
        &mut (),
    )?;
    // 2. Plan on the learned map and scale the speed by the unified std.
    let grid = Tabletop.grid();
    let p = model.predict(Points::new(&grid, 2)?)?;
    let path = map_grid(&p.mean)?.plan(
        Point2::new(DEFAULT_START[0], DEFAULT_START[1]),
        Point2::new(DEFAULT_GOAL[0], DEFAULT_GOAL[1]),
        CostWeights::default(),
    )?;
    let speed = SpeedMap::default();
    let std: Vec<f64> = p.unified_variance().iter().map(|v| v.sqrt()).collect();
    let at = |(i, j): (usize, usize)| i * 101 + j;
    let v: Vec<f64> = path
        .cells
        .iter()
        .map(|&c| speed.speed(std[at(c)], 1.0))
        .collect();
    let length: f64 = path.points.windows(2).map(|w| (w[1] - w[0]).norm()).sum();
    println!(
        "planned {} cells, {:.2} m, speed {:.3}..{:.3} m/s",
        path.cells.len(),
        length * METRES_PER_UNIT,
        v.iter().copied().fold(f64::INFINITY, f64::min),
        v.iter().copied().fold(0.0, f64::max)
    );
    // 3. The study: eight simulated participants, three trials each.
    let mut learners: Vec<Learner> = Condition::ALL.map(Learner::Condition).to_vec();
    learners.push(Learner::Method(Method::ChuGhahramani));
    let rows = delivery_study(&PARTICIPANT_CUTS, &learners, 20, 3, 0, false)?;
    for l in learners {
        let r: Vec<f64> = rows
            .iter()
            .filter(|r| r.learner == l)
            .map(|r| r.regret)
            .collect();
        println!(
            "{l:?}: mean regret {:.2}",
            r.iter().sum::<f64>() / r.len() as f64
        );
    }
    Ok(())
}
