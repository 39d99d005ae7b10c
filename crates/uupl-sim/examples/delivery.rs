//! Tabletop delivery: learn the importance map from 20 answers of a simulated person
//! under each user-study condition, plan the cup's path with A*, slow down where the model
//! is unsure, and report the regret against the path planned on the true map.
//!
//! `cargo run --release -p uupl-sim --example delivery`

use uupl_sim::robot::delivery::{delivery_trial, Learner, DELIVERY_CUTS};
use uupl_sim::robot::Condition;
use uupl_sim::Method;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let seeds = 0..6u64;
    let mut learners: Vec<(String, Learner)> = Condition::ALL
        .iter()
        .map(|&c| (c.key().to_uppercase(), Learner::Condition(c)))
        .collect();
    for m in [Method::ChuGhahramani, Method::Benavoli] {
        learners.push((m.name().to_string(), Learner::Method(m)));
    }
    println!("learner | mean regret | mean duration (s) | regrets");
    for (name, learner) in learners {
        let mut regrets = Vec::new();
        let mut durations = Vec::new();
        for seed in seeds.clone() {
            let d = delivery_trial(learner, DELIVERY_CUTS, 20, seed)?.delivery;
            regrets.push(d.regret);
            durations.push(d.duration);
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        println!(
            "{name} | {:.2} | {:.1} | {:?}",
            mean(&regrets),
            mean(&durations),
            regrets
                .iter()
                .map(|r| (r * 100.0).round() / 100.0)
                .collect::<Vec<_>>()
        );
    }
    Ok(())
}
