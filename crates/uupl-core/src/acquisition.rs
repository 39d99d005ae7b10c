//! Acquisition: which pair to ask next, for one of two goals ([`QueryGoal`]).
//!
//! **Learning the whole function** (the paper's goal) uses the information gain (Sec.
//! III-C, Eq. 15-18; Houlsby et al. 2011).
//!
//! For a candidate pair with unified moments `dmu = mu_a - mu_b` and
//! `g = Var'_a + Var'_b - 2 Cov'_ab`, and the answer's probit scale `u`,
//!
//! `IG = h(Phi(dmu / sqrt(u^2 + g))) - sqrt(c) exp(-dmu^2 / (c + 2 g)) / sqrt(c + 2 g)`,
//! `c = pi ln(2) u^2`,
//!
//! in bits (`h` is the binary entropy). The first term is the exact entropy of the
//! predictive answer; the second is Houlsby's approximation of the expected entropy given
//! `f` (it uses `h(Phi(x)) ~ exp(-x^2 / (pi ln 2))`).

use std::f64::consts::{LN_2, PI};

use crate::error::{check_positive, Result};
use crate::levels::{Level, UncertaintyLevels};
use crate::normal;

/// The information gain (bits) of a pair with mean gap `dmu`, gap variance `g >= 0` and
/// answer scale `u > 0` (Eq. 15-18).
///
/// ```
/// use uupl_core::acquisition::information_gain;
/// // a pair the model knows nothing about is worth more than a pair it has pinned down
/// assert!(information_gain(0.0, 4.0, 0.5) > information_gain(0.0, 0.01, 0.5));
/// // identical options teach nothing
/// assert!(information_gain(0.0, 0.0, 0.5).abs() < 1e-12);
/// ```
#[must_use]
pub fn information_gain(dmu: f64, g: f64, u: f64) -> f64 {
    let g = g.max(0.0);
    let first = normal::binary_entropy_bits(normal::cdf(dmu / (u * u + g).sqrt()));
    let c = PI * LN_2 * u * u;
    let second = c.sqrt() * (-dmu * dmu / (c + 2.0 * g)).exp() / (c + 2.0 * g).sqrt();
    first - second
}

/// The expected utility of the option the person picks (EUBO with the answer model of the
/// levels; Lin et al. 2022, Astudillo et al. 2023) for a pair with means `mu_a`, `mu_b`,
/// gap variance `g >= 0` and answer scale `u >= 0`.
///
/// The person prefers `a` with probability `Phi((f_a - f_b) / u)` (the likelihood of an
/// answer at scale `u`), and the robot then takes the preferred option, so the utility
/// is `f_b + D Phi(D / u)` with `D = f_a - f_b ~ N(dmu, g)`. Its expectation is
///
/// `mu_b + dmu Phi(dmu / t) + (g / t) phi(dmu / t)`, `t = sqrt(u^2 + g)`,
///
/// symmetric in `a` and `b`. At `u = 0` (a noiseless answer) it is Lin et al.'s EUBO,
/// `E max(f_a, f_b)`; a large `u` pulls it towards the mean of the two options.
///
/// ```
/// use uupl_core::acquisition::expected_best_utility;
/// // two sure options: the better one
/// assert!((expected_best_utility(1.0, 0.0, 0.0, 0.0) - 1.0).abs() < 1e-12);
/// // an uncertain gap is worth more than a certain one with the same means
/// assert!(expected_best_utility(0.0, 0.0, 1.0, 0.5) > expected_best_utility(0.0, 0.0, 0.0, 0.5));
/// ```
#[must_use]
pub fn expected_best_utility(mu_a: f64, mu_b: f64, g: f64, u: f64) -> f64 {
    let g = g.max(0.0);
    let dmu = mu_a - mu_b;
    let t = (u * u + g).sqrt();
    if t == 0.0 {
        return mu_a.max(mu_b);
    }
    let z = dmu / t;
    mu_b + dmu * normal::cdf(z) + g / t * normal::pdf(z)
}

/// What the next question is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum QueryGoal {
    /// Learn the whole function: the pair with the largest information gain
    /// ([`information_gain`]). The paper's goal, and the default.
    #[default]
    Learn,
    /// Find the best option: the pair with the largest expected utility of the option the
    /// person picks ([`expected_best_utility`]). Spends its questions near the optimum,
    /// so the global fit is worse and the regret of the best predicted point lower.
    Best,
}

impl QueryGoal {
    /// The score of a pair with means `mu_a`, `mu_b`, gap variance `g` at answer scale
    /// `u` under this goal (larger is better).
    #[must_use]
    pub fn score(self, mu_a: f64, mu_b: f64, g: f64, u: f64) -> f64 {
        match self {
            QueryGoal::Learn => information_gain(mu_a - mu_b, g, u),
            QueryGoal::Best => expected_best_utility(mu_a, mu_b, g, u),
        }
    }

    /// `"learn"` or `"best"`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            QueryGoal::Learn => "learn",
            QueryGoal::Best => "best",
        }
    }

    /// The goal called `name` (`"learn"` or `"best"`).
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "learn" => Ok(QueryGoal::Learn),
            "best" => Ok(QueryGoal::Best),
            _ => Err(crate::UuplError::InvalidParameter {
                name: "goal",
                reason: format!("must be \"learn\" or \"best\", got {name:?}"),
            }),
        }
    }
}

/// Which `u` enters the information gain. The level of the next answer is unknown when
/// the query is chosen, so this is a modelling choice.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum AcquisitionScale {
    /// The (lower) median of the `u` of the answers given so far; `u_2` before any answer.
    /// The default.
    #[default]
    MedianOfAnswers,
    /// The `u` of one level.
    Level(Level),
    /// A fixed value.
    Fixed(f64),
}

impl AcquisitionScale {
    pub(crate) fn validate(&self) -> Result<()> {
        match self {
            AcquisitionScale::Fixed(u) => check_positive("acquisition u", *u),
            _ => Ok(()),
        }
    }

    /// The `u` this choice gives for answers at `answered` levels.
    #[must_use]
    pub fn resolve(
        &self,
        levels: &UncertaintyLevels,
        answered: impl Iterator<Item = Level>,
    ) -> f64 {
        match *self {
            AcquisitionScale::Fixed(u) => u,
            AcquisitionScale::Level(l) => levels.u(l),
            AcquisitionScale::MedianOfAnswers => {
                let mut us: Vec<f64> = answered.map(|l| levels.u(l)).collect();
                if us.is_empty() {
                    return levels.u(Level::Confident);
                }
                us.sort_by(f64::total_cmp);
                us[(us.len() - 1) / 2]
            }
        }
    }
}

/// Settings of [`crate::PreferenceModel::next_query`]'s search over a box.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct QueryOptions {
    /// Random pairs evaluated in the global screening.
    pub screening_pairs: usize,
    /// Best screened pairs refined locally.
    pub refine_starts: usize,
    /// Pattern-search sweeps per refined start.
    pub refine_sweeps: usize,
    /// Whether a pair that was already answered may be asked again (default `false`).
    ///
    /// Why repeats happen at all: a weak ("uncertain", large `u`) answer barely changes
    /// the posterior, so the deterministic argmax of the information gain stays where it
    /// was, and the search, whose moves are clamped to the box, lands on the same corner or
    /// the same listed items again. Without the GMM nothing else shrinks the variance
    /// there. With `allow_repeats = false`, [`crate::PreferenceModel::next_query`] and
    /// [`crate::PreferenceModel::next_query_among`] return the best pair that is not an
    /// answered pair (in either order; both points within `1e-9` normalised distance of
    /// an answered pair's points), and only fall back to a repeat when every candidate is
    /// one.
    #[cfg_attr(feature = "serde", serde(default))]
    pub allow_repeats: bool,
    /// What [`crate::PreferenceModel::next_query`] and
    /// [`crate::PreferenceModel::next_query_among`] ask for (default
    /// [`QueryGoal::Learn`]); [`crate::PreferenceModel::next_query_for`] overrides it per
    /// call.
    #[cfg_attr(feature = "serde", serde(default))]
    pub goal: QueryGoal,
}

/// Default number of screened pairs.
pub const DEFAULT_SCREENING_PAIRS: usize = 2048;
/// Default number of refined starts.
pub const DEFAULT_REFINE_STARTS: usize = 6;
/// Default pattern-search sweeps per start.
pub const DEFAULT_REFINE_SWEEPS: usize = 40;

impl Default for QueryOptions {
    fn default() -> Self {
        Self {
            screening_pairs: DEFAULT_SCREENING_PAIRS,
            refine_starts: DEFAULT_REFINE_STARTS,
            refine_sweeps: DEFAULT_REFINE_SWEEPS,
            allow_repeats: false,
            goal: QueryGoal::Learn,
        }
    }
}

impl QueryOptions {
    pub(crate) fn validate(&self) -> Result<()> {
        if self.screening_pairs == 0 {
            return Err(crate::UuplError::InvalidParameter {
                name: "screening_pairs",
                reason: "must be at least 1".into(),
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Standard normal sample by Box-Muller.
    fn gauss(rng: &mut ChaCha8Rng) -> f64 {
        let u1: f64 = rng.random_range(f64::EPSILON..1.0);
        let u2: f64 = rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
    }

    /// Monte Carlo mutual information between the answer and the latent gap:
    /// H(E p) - E H(p), p = Phi(delta / u), delta ~ N(dmu, g).
    fn mc_mutual_information(dmu: f64, g: f64, u: f64, n: usize, rng: &mut ChaCha8Rng) -> f64 {
        let mut mean_p = 0.0;
        let mut mean_h = 0.0;
        for _ in 0..n {
            let p = normal::cdf((dmu + g.sqrt() * gauss(rng)) / u);
            mean_p += p;
            mean_h += normal::binary_entropy_bits(p);
        }
        normal::binary_entropy_bits(mean_p / n as f64) - mean_h / n as f64
    }

    #[test]
    fn ig_matches_monte_carlo_mutual_information() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut worst: f64 = 0.0;
        for _ in 0..40 {
            let dmu = rng.random_range(-2.0..2.0);
            let g = rng.random_range(0.0..3.0);
            let u = rng.random_range(0.05..2.0);
            let mc = mc_mutual_information(dmu, g, u, 200_000, &mut rng);
            let ig = information_gain(dmu, g, u);
            worst = worst.max((mc - ig).abs());
        }
        // measured: 0.0028 bits; MC standard error <= 0.5 / sqrt(2e5) ~ 1.1e-3 bits
        eprintln!("largest |IG - MC| over 40 random pairs: {worst:.4} bits");
        assert!(worst < 0.01, "largest |IG - MC| = {worst}");
    }

    #[test]
    fn ig_properties() {
        for &u in &[0.1, 0.7, 3.0] {
            // symmetric in the sign of dmu; zero at g = 0, dmu = 0; at g = 0 otherwise only
            // the approximation error of Houlsby's second term remains; rises with g
            assert!((information_gain(0.4, 1.0, u) - information_gain(-0.4, 1.0, u)).abs() < 1e-15);
            assert!(information_gain(0.0, 0.0, u).abs() < 1e-15);
            assert!(information_gain(0.3, 0.0, u).abs() < 0.02);
            let mut last = -1.0;
            for k in 0..30 {
                let v = information_gain(0.2, 0.1 * k as f64, u);
                assert!(v >= last - 1e-15);
                last = v;
            }
            assert!(information_gain(0.0, 100.0, u) <= 1.0);
        }
    }

    /// Monte Carlo `E[f_b + D Phi(D / u)]` with `(f_a, f_b)` drawn from the joint normal.
    fn mc_eubo(mu: [f64; 2], cov: [[f64; 2]; 2], u: f64, n: usize, rng: &mut ChaCha8Rng) -> f64 {
        let l00 = cov[0][0].sqrt();
        let l10 = cov[1][0] / l00;
        let l11 = (cov[1][1] - l10 * l10).max(0.0).sqrt();
        let mut sum = 0.0;
        for _ in 0..n {
            let (z0, z1) = (gauss(rng), gauss(rng));
            let fa = mu[0] + l00 * z0;
            let fb = mu[1] + l10 * z0 + l11 * z1;
            let p = if u == 0.0 {
                f64::from(u8::from(fa > fb))
            } else {
                normal::cdf((fa - fb) / u)
            };
            sum += fb + (fa - fb) * p;
        }
        sum / n as f64
    }

    #[test]
    fn eubo_matches_monte_carlo() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut worst: f64 = 0.0;
        for k in 0..30 {
            let mu = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
            let (va, vb): (f64, f64) = (rng.random_range(0.05..2.0), rng.random_range(0.05..2.0));
            let rho: f64 = rng.random_range(-0.9..0.9);
            let cab = rho * (va * vb).sqrt();
            let u = if k % 5 == 0 {
                0.0
            } else {
                rng.random_range(0.05..2.0)
            };
            let mc = mc_eubo(mu, [[va, cab], [cab, vb]], u, 200_000, &mut rng);
            let exact = expected_best_utility(mu[0], mu[1], va + vb - 2.0 * cab, u);
            worst = worst.max((mc - exact).abs());
        }
        // MC standard error <= sqrt(2 + 1) / sqrt(2e5) ~ 4e-3
        eprintln!("largest |EUBO - MC| over 30 random pairs: {worst:.4}");
        assert!(worst < 0.015, "largest |EUBO - MC| = {worst}");
    }

    #[test]
    fn eubo_properties() {
        for &u in &[0.0, 0.3, 2.0] {
            // symmetric; rises with the gap variance; at g = 0, u = 0 the better mean
            let (a, b) = (0.3, -0.2);
            let e = expected_best_utility(a, b, 0.7, u);
            assert!((e - expected_best_utility(b, a, 0.7, u)).abs() < 1e-14);
            let mut last = f64::NEG_INFINITY;
            for k in 0..30 {
                let v = expected_best_utility(a, b, 0.1 * f64::from(k), u);
                assert!(v >= last - 1e-14);
                last = v;
            }
            // never below the mean of the two options, never above E max
            assert!(e >= 0.5 * (a + b) - 1e-14);
            assert!(e <= expected_best_utility(a, b, 0.7, 0.0) + 1e-14);
        }
        assert_eq!(expected_best_utility(0.3, -0.2, 0.0, 0.0), 0.3);
        assert_eq!(QueryGoal::from_name("best").unwrap(), QueryGoal::Best);
        assert!(QueryGoal::from_name("find").is_err());
    }

    #[test]
    fn median_scale() {
        let lv = UncertaintyLevels::new([4.0, 3.0, 2.0, 1.0]).unwrap();
        let m = AcquisitionScale::MedianOfAnswers;
        assert_eq!(m.resolve(&lv, std::iter::empty()), 3.0);
        let ans = [Level::VeryConfident, Level::VeryUncertain, Level::Uncertain];
        assert_eq!(m.resolve(&lv, ans.into_iter()), 2.0);
        assert_eq!(
            AcquisitionScale::Level(Level::Uncertain).resolve(&lv, ans.into_iter()),
            2.0
        );
        assert!(AcquisitionScale::Fixed(-1.0).validate().is_err());
    }
}
