//! User-specific calibration of the uncertainty factors (paper Algorithm 1).
//!
//! A person is shown pairs of a calibration function `f_calib`, told to treat its values as
//! their own reward, and picks a confidence level for each. For each level `l` with
//! answers, `q_l = mean |Delta f_calib| / (max f_calib - min f_calib)` (the printed form
//! subtracts `min f_calib` from a difference; the two agree when the minimum is 0, see the
//! project notes), and `u_l = d^{-1}(q_l d_max)` on the design's branch.
//!
//! Repairs, each reported in [`CalibrationReport`]:
//! * a level never chosen keeps its default `u_l` (if that fits between its neighbours);
//! * means that are not ordered (a "confident" mean gap above the "very confident" one)
//!   are pooled by weighted pool-adjacent-violators so the gaps never rise with `l`;
//! * fractions are kept in `[MIN_FRACTION, 1]` and consecutive levels at least
//!   `MIN_SEPARATION` apart (relative), so the implied gaps strictly decrease with `l`.

use crate::error::{check_finite, check_positive, Result, UuplError};
use crate::kernel::Kernel;
use crate::levels::{Level, LevelDesign, UncertaintyLevels};
use crate::likelihood::{
    Graded, Likelihood, Outcome, DEFAULT_GRADED_CUTS, DEFAULT_GRADED_WIDTH, GRADED_WIDTH_RANGE,
};

/// Smallest fraction of `d_max` a calibrated level may imply.
pub const MIN_FRACTION: f64 = 1e-3;
/// Consecutive fractions differ at least by this relative amount.
pub const MIN_SEPARATION: f64 = 0.02;

/// What calibration found and what it changed.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct CalibrationReport {
    /// Answers per level.
    pub counts: [usize; 4],
    /// Mean `|Delta f_calib|` per level (`None` for a level never chosen).
    pub mean_gaps: [Option<f64>; 4],
    /// Raw fractions `q_l = mean gap / range` (`None` for unused levels).
    pub raw_fractions: [Option<f64>; 4],
    /// Final fractions of `d_max` the answers imply (strictly decreasing). A scale that
    /// these fractions put outside [`crate::SCALE_RANGE`] is moved to its edge in
    /// [`Calibration::levels`] (see `adjustments`), so it then implies a different fraction.
    pub fractions: [f64; 4],
    /// Whether each level kept its default `u_l`.
    pub kept_default: [bool; 4],
    /// Groups of levels pooled because their mean gaps were out of order.
    pub pooled: Vec<Vec<Level>>,
    /// One sentence per adjustment made.
    pub adjustments: Vec<String>,
}

/// Calibrated scales and the report.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The calibrated uncertainty factors.
    pub levels: UncertaintyLevels,
    /// What was found and adjusted.
    pub report: CalibrationReport,
}

/// Checks calibration answers: one level per gap, finite gaps in `[0, f_range]`, and a
/// positive `f_range`.
fn check_answers(gaps: &[f64], levels: &[Level], f_range: f64) -> Result<()> {
    if gaps.len() != levels.len() {
        return Err(UuplError::LengthMismatch {
            what: "levels",
            got: levels.len(),
            other: "gaps",
            expected: gaps.len(),
        });
    }
    check_finite("gaps", gaps)?;
    check_positive("f_range", f_range)?;
    if let Some(i) = gaps
        .iter()
        .position(|&g| g < 0.0 || g > f_range * (1.0 + 1e-12))
    {
        return Err(UuplError::InvalidParameter {
            name: "gaps",
            reason: format!(
                "gap {i} = {} lies outside [0, f_range = {f_range}]",
                gaps[i]
            ),
        });
    }
    Ok(())
}

/// Runs Algorithm 1.
///
/// * `gaps[i] = |f_calib(x_i^1) - f_calib(x_i^2)|` and `levels[i]` the chosen level;
/// * `f_range = max f_calib - min f_calib`;
/// * `design` gives the branch and the reference pair (the same as the model's design);
/// * `defaults` are the scales an unused level keeps (usually `design.levels(kernel)`).
///
/// ```
/// use uupl_core::{calibrate, Level, LevelDesign, Rbf};
/// let k = Rbf::from_gamma(0.5)?;
/// let design = LevelDesign::default();
/// let defaults = design.levels(&k)?;
/// let gaps = [0.9, 0.8, 0.4, 0.1];
/// let levels = [Level::VeryConfident, Level::VeryConfident, Level::Confident, Level::Uncertain];
/// let cal = calibrate(&gaps, &levels, 1.0, &design, &k, &defaults)?;
/// assert!(cal.report.kept_default[3]); // "very uncertain" never chosen
/// assert!((cal.report.fractions[0] - 0.85).abs() < 1e-12);
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
pub fn calibrate<K: Kernel>(
    gaps: &[f64],
    levels: &[Level],
    f_range: f64,
    design: &LevelDesign,
    kernel: &K,
    defaults: &UncertaintyLevels,
) -> Result<Calibration> {
    check_answers(gaps, levels, f_range)?;
    defaults.validate()?;
    let curve = design.curve(kernel)?;
    let mut counts = [0usize; 4];
    let mut sums = [0.0; 4];
    for (&g, &l) in gaps.iter().zip(levels) {
        counts[l.index()] += 1;
        sums[l.index()] += g;
    }
    let mean_gaps: [Option<f64>; 4] =
        std::array::from_fn(|l| (counts[l] > 0).then(|| sums[l] / counts[l] as f64));
    let raw_fractions: [Option<f64>; 4] =
        std::array::from_fn(|l| mean_gaps[l].map(|m| m / f_range));
    let mut adjustments = Vec::new();

    // weighted pool-adjacent-violators on the used levels: fractions must not increase
    let used: Vec<usize> = (0..4).filter(|&l| counts[l] > 0).collect();
    let mut blocks: Vec<(f64, f64, Vec<usize>)> = Vec::new(); // (value, weight, levels)
    for &l in &used {
        blocks.push((raw_fractions[l].unwrap_or(0.0), counts[l] as f64, vec![l]));
        while blocks.len() >= 2 && blocks[blocks.len() - 1].0 > blocks[blocks.len() - 2].0 {
            let (v2, w2, l2) = blocks.pop().expect("two blocks");
            let (v1, w1, mut l1) = blocks.pop().expect("two blocks");
            l1.extend(l2);
            blocks.push(((v1 * w1 + v2 * w2) / (w1 + w2), w1 + w2, l1));
        }
    }
    let mut q = [f64::NAN; 4];
    let mut pooled = Vec::new();
    for (v, _, ls) in &blocks {
        for &l in ls {
            q[l] = *v;
        }
        if ls.len() > 1 {
            let names: Vec<Level> = ls.iter().map(|&l| Level::ALL[l]).collect();
            adjustments.push(format!(
                "levels {:?} had mean gaps out of order and were pooled to fraction {v:.4}",
                names.iter().map(|l| l.number()).collect::<Vec<_>>()
            ));
            pooled.push(names);
        }
    }

    // unused levels keep their default if it fits between the used neighbours
    let mut kept_default = [false; 4];
    for l in 0..4 {
        if counts[l] > 0 {
            continue;
        }
        let default_q = curve.fraction(defaults.u(Level::ALL[l]))?.0;
        let upper = (0..l).rev().find(|&k| counts[k] > 0).map_or(1.0, |k| q[k]);
        let lower = (l + 1..4).find(|&k| counts[k] > 0).map_or(0.0, |k| q[k]);
        if default_q <= upper && default_q >= lower {
            q[l] = default_q;
            kept_default[l] = true;
        } else {
            let clamped = default_q.clamp(lower, upper);
            adjustments.push(format!(
                "level {} was never chosen; its default fraction {default_q:.4} does not fit between its neighbours, used {clamped:.4}",
                l + 1
            ));
            q[l] = clamped;
        }
    }

    // keep fractions in [MIN_FRACTION, 1] and strictly decreasing
    for l in 0..4 {
        let want_max = if l == 0 {
            1.0
        } else {
            q[l - 1] * (1.0 - MIN_SEPARATION)
        };
        let lowest_allowed = MIN_FRACTION * (1.0 - MIN_SEPARATION).powi(3 - l as i32);
        let fixed = q[l].min(want_max).max(lowest_allowed);
        if fixed != q[l] {
            if !kept_default[l] || (fixed - q[l]).abs() > 0.0 {
                adjustments.push(format!("level {} fraction {:.4} moved to {fixed:.4} to keep gaps strictly decreasing and positive", l + 1, q[l]));
            }
            q[l] = fixed;
            kept_default[l] = false;
        }
    }

    let mut u = [0.0; 4];
    for l in 0..4 {
        u[l] = if kept_default[l] {
            defaults.u(Level::ALL[l])
        } else {
            curve.invert(q[l], design.branch)?
        };
    }
    // a scale outside the range where the posterior is accurate is moved to its edge
    let (levels, moved) = UncertaintyLevels::new(u)?.clamped_for(kernel);
    let (lo, hi) = crate::levels::SCALE_RANGE;
    for l in (0..4).filter(|&l| moved[l]) {
        adjustments.push(format!(
            "{}: the {} u = {:.3e} lies outside the accurate range [{lo:e}, {hi:e}] x prior \
             std; set to {:e}",
            Level::ALL[l],
            if kept_default[l] {
                "default"
            } else {
                "calibrated"
            },
            u[l],
            levels.u(Level::ALL[l])
        ));
    }
    levels.check_for(kernel)?;
    Ok(Calibration {
        levels,
        report: CalibrationReport {
            counts,
            mean_gaps,
            raw_fractions,
            fractions: q,
            kept_default,
            pooled,
            adjustments,
        },
    })
}

/// Graded answers calibrated to one person ([`calibrate_graded`]).
#[derive(Debug, Clone, PartialEq)]
pub struct GradedCalibration {
    /// The person's cuts and answer noise, in the units of [`Graded`]'s defaults.
    pub graded: Graded,
    /// Answers per level.
    pub counts: [usize; 4],
    /// The log-likelihood of the calibration answers under `graded`.
    pub log_likelihood: f64,
}

/// Standard deviation, in natural-log units, of the prior that keeps each of
/// [`calibrate_graded`]'s four parameters near the default's (a factor of `e` either way
/// is one standard deviation): it decides a level that was never or rarely chosen, and
/// leaves well-answered levels to the data.
pub const GRADED_CALIBRATION_PRIOR_SD: f64 = 1.0;

/// The graded likelihood's cuts and answer noise for one person, from the same
/// calibration answers as [`calibrate`] (paper Algorithm 1's data): `gaps[i] =
/// |f_calib(x_i^1) - f_calib(x_i^2)|` and `levels[i]` the level chosen, with `f_range =
/// max f_calib - min f_calib`.
///
/// Algorithm 1 turns each level's mean gap into a probit scale. Graded answers read a
/// level as the size of the gap, so here the calibration answers fit the graded model
/// itself: a gap is put in the default's units as `z = (gap / f_range) d_max` (the whole
/// range is the design's largest gap `d_max`, as in Algorithm 1, so a person whose
/// answers follow the paper's design gets about the default cuts), and the cuts
/// `c_0 > c_1 > c_2 > 0` and the noise `w` maximise the probability of the chosen levels
/// (either side: only `|gap|` is known), under a log-normal prior of sd
/// [`GRADED_CALIBRATION_PRIOR_SD`] around [`DEFAULT_GRADED_CUTS`] (on `ln c_2` and the
/// logs of the steps between cuts) and [`DEFAULT_GRADED_WIDTH`]. Solved by Nelder-Mead
/// (four parameters); the result always satisfies [`Graded::new`]. No answers give the
/// default.
///
/// ```
/// use uupl_core::{calibrate_graded, Level};
/// // a cautious person: "very confident" only for large gaps
/// let gaps = [0.9, 0.7, 0.5, 0.45, 0.3, 0.2, 0.1, 0.05];
/// let levels = [1, 1, 2, 2, 3, 3, 4, 4].map(|n| Level::from_number(n).unwrap());
/// let cal = calibrate_graded(&gaps, &levels, 1.0)?;
/// let [c0, c1, c2] = cal.graded.cuts();
/// assert!(c0 > c1 && c1 > c2 && c2 > 0.0);
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
pub fn calibrate_graded(gaps: &[f64], levels: &[Level], f_range: f64) -> Result<GradedCalibration> {
    use argmin::core::{CostFunction, Executor};
    use argmin::solver::neldermead::NelderMead;

    check_answers(gaps, levels, f_range)?;
    let d_max = crate::levels::GapCurve::new((-1.0f64).exp(), 1.0)?.d_max();
    let z: Vec<f64> = gaps.iter().map(|g| g / f_range * d_max).collect();
    let mut counts = [0usize; 4];
    for l in levels {
        counts[l.index()] += 1;
    }
    let to_theta = |cuts: [f64; 3], w: f64| -> Vec<f64> {
        vec![
            (cuts[0] - cuts[1]).ln(),
            (cuts[1] - cuts[2]).ln(),
            cuts[2].ln(),
            w.ln(),
        ]
    };
    let (wlo, whi) = GRADED_WIDTH_RANGE;
    let from_theta = |t: &[f64]| -> ([f64; 3], f64) {
        let c2 = t[2].exp();
        let c1 = c2 + t[1].exp();
        let c0 = c1 + t[0].exp();
        ([c0, c1, c2], t[3].exp().clamp(wlo, whi))
    };
    let centre = to_theta(DEFAULT_GRADED_CUTS, DEFAULT_GRADED_WIDTH);
    let log_lik = |g: &Graded| -> f64 {
        z.iter()
            .zip(levels)
            .map(|(&z, &l)| {
                let a = g
                    .level_log_prob(Outcome::First, l, z)
                    .unwrap_or(f64::NEG_INFINITY);
                let b = g
                    .level_log_prob(Outcome::Second, l, z)
                    .unwrap_or(f64::NEG_INFINITY);
                let m = a.max(b);
                if m == f64::NEG_INFINITY {
                    m
                } else {
                    m + ((a - m).exp() + (b - m).exp()).ln()
                }
            })
            .sum()
    };
    struct Objective<'a> {
        centre: &'a [f64],
        eval: &'a dyn Fn(&[f64]) -> f64,
    }
    impl CostFunction for Objective<'_> {
        type Param = Vec<f64>;
        type Output = f64;
        fn cost(&self, t: &Vec<f64>) -> std::result::Result<f64, argmin::core::Error> {
            let prior: f64 = t
                .iter()
                .zip(self.centre)
                .map(|(a, c)| ((a - c) / GRADED_CALIBRATION_PRIOR_SD).powi(2) / 2.0)
                .sum();
            let v = prior - (self.eval)(t);
            // a parameter far outside the prior (or an interval of probability 0) is a
            // finite wall, which Nelder-Mead steps back from
            Ok(if v.is_finite() { v } else { 1e300 })
        }
    }
    let eval = |t: &[f64]| -> f64 {
        let (cuts, w) = from_theta(t);
        Graded::new(cuts, w).map_or(f64::NEG_INFINITY, |g| log_lik(&g))
    };
    let theta = if z.is_empty() {
        centre.clone()
    } else {
        // the simplex: the default and a step of half a prior sd along each parameter
        let mut simplex = vec![centre.clone()];
        for k in 0..4 {
            let mut p = centre.clone();
            p[k] += 0.5 * GRADED_CALIBRATION_PRIOR_SD;
            simplex.push(p);
        }
        let solver = NelderMead::new(simplex)
            .with_sd_tolerance(1e-10)
            .map_err(|e| UuplError::Numerical {
                what: "calibrate_graded",
                reason: e.to_string(),
            })?;
        let res = Executor::new(
            Objective {
                centre: &centre,
                eval: &eval,
            },
            solver,
        )
        .configure(|s| s.max_iters(4000))
        .run()
        .map_err(|e| UuplError::Numerical {
            what: "calibrate_graded",
            reason: e.to_string(),
        })?;
        res.state.best_param.unwrap_or(centre.clone())
    };
    let graded = if z.is_empty() {
        Graded::default()
    } else {
        let (cuts, w) = from_theta(&theta);
        Graded::new(cuts, w)?
    };
    Ok(GradedCalibration {
        log_likelihood: log_lik(&graded),
        graded,
        counts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::levels::Branch;
    use crate::Rbf;
    use rand::{Rng, SeedableRng};

    fn setup(branch: Branch) -> (Rbf, LevelDesign, UncertaintyLevels) {
        let k = Rbf::from_gamma(0.5).unwrap();
        let d = match branch {
            Branch::Rising => LevelDesign::rising(),
            Branch::Decreasing => LevelDesign::paper_decreasing(),
        };
        let defaults = d.levels(&k).unwrap();
        (k, d, defaults)
    }

    /// A simulated person with known thresholds on the gap fraction answers uniformly drawn
    /// gaps; the calibrated scales must be those of the bins' mean fractions.
    #[test]
    fn recovers_known_scales_from_threshold_person() {
        for branch in [Branch::Rising, Branch::Decreasing] {
            let (k, design, defaults) = setup(branch);
            let range = 3.0;
            let cuts = [0.5, 0.25, 0.08]; // fraction thresholds for levels 1 | 2 | 3 | 4
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let mut gaps = Vec::new();
            let mut levels = Vec::new();
            for _ in 0..40_000 {
                let frac: f64 = rng.random_range(0.0..1.0);
                let l = if frac >= cuts[0] {
                    1
                } else if frac >= cuts[1] {
                    2
                } else if frac >= cuts[2] {
                    3
                } else {
                    4
                };
                gaps.push(frac * range);
                levels.push(Level::from_number(l).unwrap());
            }
            let cal = calibrate(&gaps, &levels, range, &design, &k, &defaults).unwrap();
            // mean fraction of a uniform bin is its midpoint
            let expected_q = [0.75, 0.375, 0.165, 0.04];
            let curve = design.curve(&k).unwrap();
            for l in 0..4 {
                let want_u = curve.invert(expected_q[l], branch).unwrap();
                let got_u = cal.levels.as_array()[l];
                assert!(
                    (got_u / want_u - 1.0).abs() < 0.02,
                    "{branch:?} level {}: u {got_u} vs {want_u}",
                    l + 1
                );
                assert!((cal.report.fractions[l] - expected_q[l]).abs() < 0.01);
            }
            assert!(
                cal.report.adjustments.is_empty(),
                "{:?}",
                cal.report.adjustments
            );
            assert!(cal.report.pooled.is_empty());
        }
    }

    #[test]
    fn unused_levels_keep_defaults() {
        let (k, design, defaults) = setup(Branch::Rising);
        let gaps = [0.9, 0.5, 0.2];
        let lv = [Level::VeryConfident, Level::VeryConfident, Level::Uncertain];
        let cal = calibrate(&gaps, &lv, 1.0, &design, &k, &defaults).unwrap();
        assert_eq!(cal.report.counts, [2, 0, 1, 0]);
        assert!(cal.report.kept_default[1] && cal.report.kept_default[3]);
        assert_eq!(cal.levels.u(Level::Confident), defaults.u(Level::Confident));
        assert_eq!(
            cal.levels.u(Level::VeryUncertain),
            defaults.u(Level::VeryUncertain)
        );
        assert!((cal.report.fractions[0] - 0.7).abs() < 1e-12);
    }

    #[test]
    fn out_of_order_means_are_pooled_and_gaps_decrease() {
        for branch in [Branch::Rising, Branch::Decreasing] {
            let (k, design, defaults) = setup(branch);
            // "confident" answers have larger gaps than "very confident" ones
            let gaps = [0.3, 0.3, 0.6, 0.6, 0.6, 0.1, 0.02];
            let lv = [1, 1, 2, 2, 2, 3, 4].map(|n| Level::from_number(n).unwrap());
            let cal = calibrate(&gaps, &lv, 1.0, &design, &k, &defaults).unwrap();
            assert_eq!(
                cal.report.pooled,
                vec![vec![Level::VeryConfident, Level::Confident]]
            );
            assert!(!cal.report.adjustments.is_empty());
            let curve = design.curve(&k).unwrap();
            let g: Vec<f64> = cal
                .levels
                .as_array()
                .iter()
                .map(|&u| curve.gap(u).unwrap())
                .collect();
            assert!(g.windows(2).all(|w| w[0] > w[1]), "{g:?}");
            assert!((cal.report.fractions[0] - 0.48).abs() < 1e-12);
        }
    }

    #[test]
    fn zero_gaps_and_bad_input() {
        let (k, design, defaults) = setup(Branch::Rising);
        let cal = calibrate(
            &[0.0, 0.0],
            &[Level::VeryUncertain; 2],
            1.0,
            &design,
            &k,
            &defaults,
        )
        .unwrap();
        assert!(cal.report.fractions[3] >= MIN_FRACTION * 0.9);
        assert!(calibrate(&[0.1], &[], 1.0, &design, &k, &defaults).is_err());
        assert!(calibrate(
            &[f64::NAN],
            &[Level::Confident],
            1.0,
            &design,
            &k,
            &defaults
        )
        .is_err());
        assert!(calibrate(&[2.0], &[Level::Confident], 1.0, &design, &k, &defaults).is_err());
        assert!(calibrate(&[0.2], &[Level::Confident], 0.0, &design, &k, &defaults).is_err());
        // no answers at all: the defaults come back unchanged
        let none = calibrate(&[], &[], 1.0, &design, &k, &defaults).unwrap();
        assert_eq!(none.levels, defaults);
    }

    /// Answers drawn from the graded model itself (a noisy gap `|z + w e|` falls between
    /// known cuts): the fit recovers the cuts and the noise (Monte Carlo).
    #[test]
    fn graded_calibration_recovers_the_cuts_it_was_drawn_from() {
        let d_max = crate::levels::GapCurve::new((-1.0f64).exp(), 1.0)
            .unwrap()
            .d_max();
        for (cuts, w) in [([0.40, 0.20, 0.06], 0.03), ([0.55, 0.45, 0.25], 0.06)] {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
            let range = 2.0;
            let (mut gaps, mut levels) = (Vec::new(), Vec::new());
            for _ in 0..10_000 {
                let g: f64 = rng.random_range(0.0..range);
                // Box-Muller
                let (u1, u2): (f64, f64) = (rng.random_range(1e-300..1.0), rng.random());
                let e = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                let seen = (g / range * d_max + w * e).abs();
                let n = if seen >= cuts[0] {
                    1
                } else if seen >= cuts[1] {
                    2
                } else if seen >= cuts[2] {
                    3
                } else {
                    4
                };
                gaps.push(g);
                levels.push(Level::from_number(n).unwrap());
            }
            let cal = calibrate_graded(&gaps, &levels, range).unwrap();
            let got = cal.graded.cuts();
            for k in 0..3 {
                assert!(
                    (got[k] - cuts[k]).abs() < 0.01,
                    "cut {k}: {got:?} against {cuts:?}"
                );
            }
            assert!(
                (cal.graded.width() - w).abs() < 0.2 * w,
                "width {} against {w}",
                cal.graded.width()
            );
            assert_eq!(cal.counts.iter().sum::<usize>(), 10_000);
            // the fit beats the default on its own data
            let default = Graded::default();
            let z: Vec<f64> = gaps.iter().map(|g| g / range * d_max).collect();
            let ll_default: f64 = z
                .iter()
                .zip(&levels)
                .map(|(&z, &l)| {
                    let a = default.level_log_prob(Outcome::First, l, z).unwrap().exp();
                    let b = default.level_log_prob(Outcome::Second, l, z).unwrap().exp();
                    (a + b).ln()
                })
                .sum();
            assert!(
                cal.log_likelihood > ll_default,
                "{} {ll_default}",
                cal.log_likelihood
            );
        }
    }

    /// A level never chosen is decided by the prior: the cuts stay valid and ordered.
    #[test]
    fn graded_calibration_with_unused_levels_and_no_answers() {
        let gaps = [0.9, 0.8, 0.6, 0.5, 0.3, 0.25];
        let levels = [1, 1, 1, 2, 2, 2].map(|n| Level::from_number(n).unwrap());
        let cal = calibrate_graded(&gaps, &levels, 1.0).unwrap();
        let [c0, c1, c2] = cal.graded.cuts();
        assert!(c0 > c1 && c1 > c2 && c2 > 0.0, "{:?}", cal.graded.cuts());
        assert_eq!(cal.counts, [3, 3, 0, 0]);
        let none = calibrate_graded(&[], &[], 1.0).unwrap();
        assert_eq!(none.graded, Graded::default());
        assert_eq!(none.log_likelihood, 0.0);
    }

    #[test]
    fn graded_calibration_refuses_bad_input_by_name() {
        let l = [Level::VeryConfident, Level::Uncertain];
        let cases: [(&[f64], &[Level], f64, &str); 5] = [
            (&[0.5], &l, 1.0, "levels"),
            (&[0.5, f64::NAN], &l, 1.0, "gaps"),
            (&[0.5, 1.5], &l, 1.0, "gaps"),
            (&[0.5, -0.1], &l, 1.0, "gaps"),
            (&[0.5, 0.2], &l, 0.0, "f_range"),
        ];
        for (g, lv, r, name) in cases {
            let e = calibrate_graded(g, lv, r).unwrap_err().to_string();
            assert!(e.contains(name), "{e}");
        }
    }
}
