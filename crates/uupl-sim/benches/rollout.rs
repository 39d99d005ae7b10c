//! One rapier rollout of the apple task (target: at most 20 ms) and one A* plan on the
//! 101 x 101 tabletop map.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Point2;
use uupl_sim::robot::apple::{rollout, Trajectory};
use uupl_sim::robot::astar::CostWeights;
use uupl_sim::robot::delivery::map_grid;
use uupl_sim::{Tabletop, Task};

fn benches(c: &mut Criterion) {
    // A typical trajectory (detour, 0.3 m from the rack, 0.3 m/s) and the slowest one.
    let typical = Trajectory::new(0.8, 0.3, 0.3).unwrap();
    let slowest = Trajectory::new(1.0, 0.8, 0.15).unwrap();
    c.bench_function("apple rollout typical", |b| b.iter(|| rollout(&typical)));
    c.bench_function("apple rollout slowest", |b| b.iter(|| rollout(&slowest)));
    let truth: Vec<f64> = Tabletop
        .grid()
        .chunks(2)
        .map(|p| Tabletop.reward(p))
        .collect();
    let grid = map_grid(&truth).unwrap();
    c.bench_function("tabletop A* 101x101", |b| {
        b.iter(|| {
            grid.plan(
                Point2::new(-4.5, -4.5),
                Point2::new(4.5, 4.5),
                CostWeights::default(),
            )
            .unwrap()
        })
    });
}

criterion_group! {
    name = group;
    config = Criterion::default().sample_size(20);
    targets = benches
}
criterion_main!(group);
