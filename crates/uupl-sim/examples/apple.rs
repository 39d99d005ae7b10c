//! The apple pick-and-place loop a Stretch controller would run: ask the person about two
//! trajectories, update the model, repeat until the paper's adaptive rule is satisfied,
//! then execute the trajectory with the best learned reward. The loop is the project's one
//! loop ([`ActiveLoop`]); a controller supplies the answerer (here: the person watches two
//! rollouts).
//!
//! Here the person is simulated and "execute" is a rapier rollout:
//! `cargo run --release -p uupl-sim --example apple`.

use uupl_core::{AdaptiveStop, Level, Points, PreferenceModel, Rbf, UncertaintyLevels};
use uupl_sim::active::{ActiveLoop, Answerer, QueryPolicy, StopRule};
use uupl_sim::robot::apple::{
    person_reward, rollout, Trajectory, APPLE_GAMMA, APPLE_VARIANCE_DROP, FEATURE_BOUNDS,
};
use uupl_sim::robot::RobotError;

/// The person: watches the rollouts of both trajectories and says which was better, and
/// how sure they are.
struct Watcher;

/// Features scaled to the unit cube (route, clearance, speed) as a trajectory.
fn to_traj(u: &[f64]) -> Result<Trajectory, RobotError> {
    let x: Vec<f64> = u
        .iter()
        .zip(FEATURE_BOUNDS)
        .map(|(v, (lo, hi))| (lo + v * (hi - lo)).clamp(lo, hi))
        .collect();
    Trajectory::from_features(&x)
}

impl Answerer for Watcher {
    fn answer(&mut self, a: &[f64], b: &[f64]) -> uupl_core::Result<uupl_core::Answer> {
        let traj = |u: &[f64]| {
            to_traj(u).map_err(|e| uupl_core::UuplError::InvalidParameter {
                name: "trajectory",
                reason: e.to_string(),
            })
        };
        let (ta, tb) = (traj(a)?, traj(b)?);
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
        Ok(if ra >= rb {
            uupl_core::Answer::first(level)
        } else {
            uupl_core::Answer::second(level)
        })
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let kernel = Rbf::from_gamma(APPLE_GAMMA)?;
    let mut model = PreferenceModel::new(kernel.clone(), UncertaintyLevels::design(&kernel)?);
    let rule = AdaptiveStop::new(20, 5, APPLE_VARIANCE_DROP, 60)?;
    let bounds = [(0.0, 1.0); 3];
    let probe = AdaptiveStop::probe_box(&bounds, 512, 0)?;
    let probe = Points::new(&probe, 3)?;
    // 1. query, 2. answer (the person watches both rollouts), 3. update, until the rule
    // is satisfied
    ActiveLoop::new(&bounds, QueryPolicy::Library, 0).run(
        &mut model,
        &StopRule::Adaptive { rule, probe },
        &mut Watcher,
        &mut (),
    )?;
    let drop = AdaptiveStop::variance_drop(&model, probe)?;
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
