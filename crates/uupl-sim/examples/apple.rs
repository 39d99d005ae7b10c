//! The apple pick-and-place loop a Stretch controller would run: ask the person about two
//! trajectories, update the model, repeat until the paper's adaptive rule is satisfied,
//! then execute the trajectory with the best learned reward.
//!
//! Here the person is simulated and "execute" is a rapier rollout:
//! `cargo run --release -p uupl-sim --example apple`.

use uupl_core::{AdaptiveStop, Level, Points, PreferenceModel, Rbf, UncertaintyLevels};
use uupl_sim::robot::apple::{
    person_reward, rollout, Trajectory, APPLE_GAMMA, APPLE_VARIANCE_DROP, FEATURE_BOUNDS,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Features scaled to the unit cube: route, clearance, speed.
    let to_traj = |u: &[f64]| -> Result<Trajectory, uupl_sim::robot::RobotError> {
        let x: Vec<f64> = u
            .iter()
            .zip(FEATURE_BOUNDS)
            .map(|(v, (lo, hi))| (lo + v * (hi - lo)).clamp(lo, hi))
            .collect();
        Trajectory::from_features(&x)
    };
    let kernel = Rbf::from_gamma(APPLE_GAMMA)?;
    let mut model = PreferenceModel::new(kernel.clone(), UncertaintyLevels::design(&kernel)?);
    let rule = AdaptiveStop::new(20, 5, APPLE_VARIANCE_DROP, 60)?;
    let bounds = [(0.0, 1.0); 3];
    let probe = AdaptiveStop::probe_box(&bounds, 512, 0)?;
    let probe = Points::new(&probe, 3)?;
    let mut drop = 0.0;
    while rule.should_ask_more(model.len(), drop) {
        // 1. query
        let (a, b) = model.next_query(&bounds, model.len() as u64)?;
        // 2. answer (the simulated person watches both rollouts)
        let (ta, tb) = (to_traj(&a)?, to_traj(&b)?);
        let (ra, rb) = (
            person_reward(&ta, &rollout(&ta)),
            person_reward(&tb, &rollout(&tb)),
        );
        let level = match (ra - rb).abs() {
            g if g > 1.5 => Level::VeryConfident,
            g if g > 0.7 => Level::Confident,
            g if g > 0.25 => Level::Uncertain,
            _ => Level::VeryUncertain,
        };
        let (w, l) = if ra >= rb { (a, b) } else { (b, a) };
        // 3. update
        model.add(&w, &l, level)?;
        drop = AdaptiveStop::variance_drop(&model, probe)?;
    }
    // 4. plan: the best learned trajectory on a grid of the unit cube
    let side = 9;
    let grid: Vec<f64> = (0..side * side * side)
        .flat_map(|k| {
            [k / (side * side), (k / side) % side, k % side].map(|i| i as f64 / (side - 1) as f64)
        })
        .collect();
    let mean = model.predict_mean(Points::new(&grid, 3)?)?;
    let k = (0..mean.len())
        .max_by(|&i, &j| mean[i].total_cmp(&mean[j]))
        .unwrap_or(0);
    let best = to_traj(&grid[3 * k..3 * k + 3])?;
    let o = rollout(&best);
    println!(
        "{} answers (variance drop {drop:.3}); best: route {:.2}, clearance {:.2} m, speed {:.2} m/s",
        model.len(),
        best.route,
        best.clearance,
        best.speed
    );
    println!(
        "outcome: {:.1} s, plant impulse {:.1} N s, rack clearance {:.2} m, tipped {}, stuck {}",
        o.time, o.plant_impulse, o.rack_clearance, o.rack_tipped, o.stuck
    );
    Ok(())
}
