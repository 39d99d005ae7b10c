//! One 20-query Sim 2 (tabletop) trial, the speed target (issue 36, item 4: at
//! most 10 ms, 1000x the authors' 10.2 s): the paper's fitted model (`uupl`) and the
//! default graded model (`uupl-graded`), accuracy on the 101 x 101 grid after the last
//! answer only. Each iteration runs the next of ten seeds (0..9), so the mean is the mean
//! over those seeds; `benchmarks/sim2_trial.py` times each seed and reports the median and
//! the final r.

use criterion::{criterion_group, criterion_main, Criterion};
use uupl_core::Branch;
use uupl_sim::{run_trial, Method, PersonConfig, Tabletop, Task};

/// Answers per trial (the anchor is a 20-query trial).
const QUERIES: usize = 20;
/// Seeds cycled through.
const SEEDS: u64 = 10;

fn benches(c: &mut Criterion) {
    let grid = Tabletop.grid();
    for method in [Method::Uupl(Branch::Rising), Method::UuplGraded] {
        let mut seed = 0u64;
        c.bench_function(&format!("sim2_trial_{}_20q", method.key()), |b| {
            b.iter(|| {
                seed = (seed + 1) % SEEDS;
                run_trial(
                    &Tabletop,
                    method,
                    PersonConfig::default(),
                    QUERIES,
                    QUERIES,
                    &grid,
                    seed,
                )
                .unwrap()
            })
        });
    }
}

criterion_group! {
    name = group;
    config = Criterion::default().sample_size(20);
    targets = benches
}
criterion_main!(group);
