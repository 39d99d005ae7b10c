//! Many answers over a fixed set of items: times one batch fit in each solver space.
//!
//! `cargo run --release -p uupl-sim --example items -- [answers] [items] [space]` with
//! space `auto`, `pair`, `point` or `sparse:m` (defaults 10000, 100, auto). Items are
//! random points in the unit square; `items = 0` draws two fresh points for every answer
//! (a continuous set). The person answers by a smooth utility with noise and a
//! confidence level cut from the gap.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use uupl_core::{
    Level, NewtonOptions, Points, PreferenceModel, Rbf, SolverSpace, UncertaintyLevels,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).map_or(Ok(10_000), |s| s.parse())?;
    let items: usize = args.get(2).map_or(Ok(100), |s| s.parse())?;
    let space = match args.get(3).map(String::as_str) {
        None | Some("auto") => SolverSpace::Auto,
        Some("pair") => SolverSpace::Pair,
        Some("point") => SolverSpace::Point,
        Some(s) if s.starts_with("sparse:") => SolverSpace::Sparse {
            inducing: s["sparse:".len()..].parse()?,
        },
        Some(other) => return Err(format!("unknown space {other}").into()),
    };
    let mut r = ChaCha8Rng::seed_from_u64(0);
    let pool = if items == 0 { 2 * n } else { items };
    let xs: Vec<[f64; 2]> = (0..pool)
        .map(|_| [r.random_range(0.0..1.0), r.random_range(0.0..1.0)])
        .collect();
    let utility = |x: &[f64; 2]| (6.0 * x[0]).sin() + 2.0 * x[1] * x[1];
    let (mut winners, mut losers, mut levels) = (Vec::new(), Vec::new(), Vec::new());
    for c in 0..n {
        let (i, j) = if items == 0 {
            (2 * c, 2 * c + 1)
        } else {
            loop {
                let (i, j) = (r.random_range(0..items), r.random_range(0..items));
                if i != j {
                    break (i, j);
                }
            }
        };
        let noise: f64 = 0.3 * (r.random_range(-1.0f64..1.0) + r.random_range(-1.0..1.0));
        let gap = utility(&xs[i]) - utility(&xs[j]) + noise;
        let (w, l) = if gap > 0.0 { (i, j) } else { (j, i) };
        winners.extend_from_slice(&xs[w]);
        losers.extend_from_slice(&xs[l]);
        levels.push(match gap.abs() {
            g if g > 1.0 => Level::VeryConfident,
            g if g > 0.5 => Level::Confident,
            g if g > 0.2 => Level::Uncertain,
            _ => Level::VeryUncertain,
        });
    }
    let kernel = Rbf::from_lengthscale(0.3)?;
    let lv = UncertaintyLevels::design(&kernel)?;
    let mut m = PreferenceModel::new(kernel, lv).with_newton(NewtonOptions {
        space,
        ..NewtonOptions::default()
    })?;
    let t = Instant::now();
    let report = m.add_many(Points::new(&winners, 2)?, Points::new(&losers, 2)?, &levels)?;
    let secs = t.elapsed().as_secs_f64();
    let f = m.latent_mode()?;
    let truth: Vec<f64> = (0..m.points().len())
        .map(|i| {
            let p = m.points();
            utility(&[p.row(i)[0], p.row(i)[1]])
        })
        .collect();
    println!(
        "{n} answers, {} items, {} distinct pairs: {:.3} s in {} space{}, {} iterations, \
         residual {:.1e}, Pearson r {:.4}",
        m.points().len(),
        m.pairs().len(),
        secs,
        report.space.name(),
        match report.space {
            SolverSpace::Sparse { inducing } => format!(" ({inducing} inducing points)"),
            _ => String::new(),
        },
        report.iterations,
        report.residual,
        uupl_sim::metrics::pearson(&f, &truth)?
    );
    Ok(())
}
