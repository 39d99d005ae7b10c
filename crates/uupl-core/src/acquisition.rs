//! Acquisition: which pair to ask next, for one of two goals ([`QueryGoal`]).
//!
//! **Learning the whole function** ([`QueryGoal::Learn`], the default) asks the pair
//! whose answer is expected to shrink the posterior variance of `f` most at reference
//! points spread over the inputs ([`variance_reduction_from_precision`]; the integrated
//! variance criterion; [`predictive_information`], the information about them as in
//! EPIG, Bickford Smith et al. 2023, stays available). The paper's
//! information gain ([`QueryGoal::InformationGain`], Sec. III-C, Eq. 15-18; Houlsby et al.
//! 2011) measures what the answer tells about `f` at the two queried points; in 4-6
//! dimensions those are the box's corners, whose variance no answer has touched, and that
//! information barely reaches the interior.
//!
//! **Finding the best option** ([`QueryGoal::Best`]) asks the pair with the largest
//! expected utility of its better option (EUBO).
//!
//! The paper's information gain of a pair is, in detail:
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

/// `rho = E[D(z)] / (u^2 + g)`: the expected precision one answer adds to a pair's gap
/// under the Gaussian (moment-matching) update, where `D = -d^2 ln Phi / dz^2` at
/// `z = +- dmu / sqrt(u^2 + g)` for the two outcomes, weighted by their predictive
/// probabilities. After the answer the gap's variance is about `g - rho g^2`.
#[must_use]
pub fn answer_precision(dmu: f64, g: f64, u: f64) -> f64 {
    let g = g.max(0.0);
    let t2 = u * u + g;
    if t2 <= 0.0 {
        return 0.0;
    }
    let z = dmu / t2.sqrt();
    let p = normal::cdf(z);
    let (_, d_plus) = normal::inv_mills_and_curvature(z);
    let (_, d_minus) = normal::inv_mills_and_curvature(-z);
    (p * d_plus + (1.0 - p) * d_minus) / t2
}

/// The expected information (bits) an answer about a pair with mean gap `dmu`, gap
/// variance `g` and answer scale `u` gives about `f` at reference points with variances
/// `v[r]` and covariances `c[r]` with the gap, averaged over the reference points.
///
/// Each reference point's share is the Gaussian mutual information
/// `-ln(1 - rho c_r^2 / v_r) / 2` of its value and the answer, with the answer's
/// precision `rho` from [`answer_precision`]: how much the answer is expected to shrink
/// the variance at `x_r`. A reference point with no variance left contributes nothing.
///
/// ```
/// use uupl_core::acquisition::predictive_information;
/// // a pair whose gap is correlated with the reference points tells more about them
/// let near = predictive_information(0.0, 1.0, 0.3, &[0.8, 0.5], &[1.0, 1.0]);
/// let far = predictive_information(0.0, 1.0, 0.3, &[0.1, 0.0], &[1.0, 1.0]);
/// assert!(near > far && far > 0.0);
/// ```
#[must_use]
pub fn predictive_information(dmu: f64, g: f64, u: f64, c: &[f64], v: &[f64]) -> f64 {
    if c.is_empty() {
        return 0.0;
    }
    information_from_precision(answer_precision(dmu, g, u), c, v)
}

/// [`predictive_information`] for an answer of precision `rho` (any likelihood's
/// [`answer_precision`](crate::likelihood::Likelihood::answer_precision)).
#[must_use]
pub fn information_from_precision(rho: f64, c: &[f64], v: &[f64]) -> f64 {
    if c.is_empty() {
        return 0.0;
    }
    let sum: f64 = c
        .iter()
        .zip(v)
        .filter(|(_, &v)| v > 0.0)
        .map(|(&c, &v)| -0.5 * (-(rho * c * c / v).min(1.0 - 1e-12)).ln_1p())
        .sum();
    sum / (c.len() as f64 * LN_2)
}

/// The expected reduction of the posterior variance of `f` at reference points with
/// variances `v[r]` and covariances `c[r]` with the gap, summed over them and divided by
/// their summed variance: `sum_r rho c_r^2 / sum_r v_r` (each term capped at `v_r`), with
/// the answer's precision `rho` from [`answer_precision`]. What [`QueryGoal::Learn`]
/// maximises: the integrated (mean squared error) variance criterion of optimal design,
/// as in Cohn's active learning, instead of [`predictive_information`]'s average of
/// `-ln(1 - rho c_r^2 / v_r) / 2`, which weights each point's reduction by `1 / v_r` and
/// so favours points that are already well known. For a probit answer it is exact under
/// the moment-matched posterior: `f_r` given the gap is Gaussian, so
/// `E Var(f_r | answer) = v_r - (c_r / g)^2 (g - E Var(gap | answer))`, and
/// `g - E Var(gap | answer) = rho g^2`. A share in `[0, 1]`; 0 when no reference point has
/// variance.
///
/// ```
/// use uupl_core::acquisition::{answer_precision, variance_reduction_from_precision};
/// let rho = answer_precision(0.0, 1.0, 0.3);
/// // a pair whose gap is correlated with the reference points shrinks their variance more
/// let near = variance_reduction_from_precision(rho, &[0.8, 0.5], &[1.0, 1.0]);
/// let far = variance_reduction_from_precision(rho, &[0.1, 0.0], &[1.0, 1.0]);
/// assert!(near > far && far > 0.0 && near <= 1.0);
/// ```
#[must_use]
pub fn variance_reduction_from_precision(rho: f64, c: &[f64], v: &[f64]) -> f64 {
    let (mut reduction, mut total) = (0.0, 0.0);
    for (&c, &v) in c.iter().zip(v) {
        if v > 0.0 {
            reduction += (rho.max(0.0) * c * c).min(v);
            total += v;
        }
    }
    if total > 0.0 {
        reduction / total
    } else {
        0.0
    }
}

/// What the next question is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum QueryGoal {
    /// Learn the whole function: the pair whose answer is expected to shrink the posterior
    /// variance of `f` most at reference points spread over the inputs
    /// ([`variance_reduction_from_precision`]; in a box,
    /// [`QueryOptions::reference_points`] evenly spread points, among candidates the
    /// candidates' own points). In a box, the best of the screened random pairs (rescored
    /// with all reference points), without the pattern search the other goals refine
    /// with (see [`QueryOptions::refine_starts`]). The default.
    #[default]
    Learn,
    /// The paper's information gain (Eq. 15-18, [`information_gain`]): what the answer
    /// tells about `f` at the two queried points.
    InformationGain,
    /// Find the best option: the pair with the largest expected utility of its better
    /// option, `E max(f_a, f_b)` on the unified posterior (Lin et al.'s EUBO,
    /// [`expected_best_utility`] at `u = 0`). Spends its questions near the optimum, so
    /// the global fit is worse and the regret of the best predicted point lower.
    ///
    /// The levels enter through the posterior (their `u_l` in the likelihood, the GMM
    /// in the unified variance), not through a noisy answer model in the score: with
    /// `u > 0` the expected utility of the option the *person* picks is largest for a
    /// pair of two copies of the best-looking point (a noisy answer can only pick the
    /// worse of two different options), so that form would ask the same point twice.
    /// Astudillo et al. (2023) use the noiseless form for the same reason.
    Best,
}

impl QueryGoal {
    /// `"learn"`, `"information_gain"` or `"best"`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            QueryGoal::Learn => "learn",
            QueryGoal::InformationGain => "information_gain",
            QueryGoal::Best => "best",
        }
    }

    /// The goal called `name` (`"learn"`, `"information_gain"` or `"best"`).
    pub fn from_name(name: &str) -> Result<Self> {
        match name {
            "learn" => Ok(QueryGoal::Learn),
            "information_gain" => Ok(QueryGoal::InformationGain),
            "best" => Ok(QueryGoal::Best),
            _ => Err(crate::UuplError::InvalidParameter {
                name: "goal",
                reason: format!(
                    "must be \"learn\", \"information_gain\" or \"best\", got {name:?}"
                ),
            }),
        }
    }
}

/// Which `u` the acquisition assumes for the next answer. The level of the next answer is
/// unknown when the query is chosen, so this is a modelling choice.
///
/// The default is the `u` of level 1 ("very confident"), the design's peak-gap scale (the
/// same in both branches). The paper's code used the median of the answers so far; that
/// feeds back on itself: an acquisition that asks near-ties gets "very uncertain" answers,
/// whose small designed `u` makes near-ties look more informative still. On
/// `benchmarks/functions.py` (noisy answerer, 40 queries) active learning scored mean r
/// 0.541 with the median (3 seeds) and 0.633 with level 1 (5 seeds), against 0.639 for
/// random pairs (5 seeds). The simulation study keeps the median, as in the paper.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum AcquisitionScale {
    /// The (lower) median of the `u` of the answers given so far; `u_2` before any answer
    /// (the paper's code).
    MedianOfAnswers,
    /// The `u` of one level.
    Level(Level),
    /// A fixed value.
    Fixed(f64),
}

impl Default for AcquisitionScale {
    /// The `u` of level 1, very confident.
    fn default() -> Self {
        AcquisitionScale::Level(Level::VeryConfident)
    }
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
    /// Best screened pairs rescored with all reference points and, for
    /// [`QueryGoal::InformationGain`] and [`QueryGoal::Best`], refined locally by a pattern
    /// search. [`QueryGoal::Learn`] takes the best of them as they are.
    ///
    /// Why no refinement for `Learn`: the fully optimised pair moves to far-apart points
    /// where the current kernel is least sure, and the lengthscales fitted on such answers
    /// predict the rest of the box worse than those fitted on random pairs, although the
    /// answers themselves are as informative. The best of the screened random pairs keeps
    /// the pairs spread like random ones (`docs/decisions/2026-12-24-learn-by-variance-reduction.md`
    /// has the measurements).
    pub refine_starts: usize,
    /// Pattern-search sweeps per refined start (not used by [`QueryGoal::Learn`]).
    pub refine_sweeps: usize,
    /// Whether a pair that was already answered may be asked again (default `false`).
    ///
    /// Why repeats happen at all: a weak ("uncertain", large `u`) answer barely changes
    /// the posterior, so the deterministic argmax of the information gain stays where it
    /// was, and the search, whose moves are clamped to the box, lands on the same corner or
    /// the same listed items again. Without the GMM nothing else shrinks the variance
    /// there. With `allow_repeats = false`, [`crate::PreferenceModel::next_query`] and
    /// [`crate::PreferenceModel::next_query_among`] return the best pair that is not an
    /// answered pair (in either order; both points within
    /// [`REPEAT_RADIUS`](crate::REPEAT_RADIUS) lengthscales of an answered pair's
    /// points), and only fall back to a repeat when every candidate is one.
    #[cfg_attr(feature = "serde", serde(default))]
    pub allow_repeats: bool,
    /// What [`crate::PreferenceModel::next_query`] and
    /// [`crate::PreferenceModel::next_query_among`] ask for (default
    /// [`QueryGoal::Learn`]); [`crate::PreferenceModel::next_query_for`] overrides it per
    /// call.
    #[cfg_attr(feature = "serde", serde(default))]
    pub goal: QueryGoal,
    /// Reference points of [`QueryGoal::Learn`] in a box: a Halton sequence shifted by
    /// the query's seed, so that they cover the box evenly. Default
    /// [`DEFAULT_REFERENCE_POINTS`]; among candidates, at most this many of the
    /// candidates' own points.
    #[cfg_attr(feature = "serde", serde(default = "default_reference_points"))]
    pub reference_points: usize,
    /// While the model holds fewer answers than this, [`next_query`] returns a uniform
    /// random pair of the box (from the query's seed and the number of answers) and [`next_query_among`] a random
    /// candidate (seeded by the number of answers), whatever the goal. Default
    /// [`DEFAULT_INITIAL_RANDOM`]; 0 asks actively from the first query.
    ///
    /// Why: the lengthscales are fitted from the answers, and answers to queries chosen
    /// under a wrong early lengthscale tend to confirm it; random first pairs are chosen by
    /// no lengthscale (`docs/decisions/2026-12-17-query-hypotheses.md`).
    ///
    /// [`next_query`]: crate::PreferenceModel::next_query
    /// [`next_query_among`]: crate::PreferenceModel::next_query_among
    #[cfg_attr(feature = "serde", serde(default = "default_initial_random"))]
    pub initial_random: usize,
    /// Whether a model that fits its lengthscales scores pairs averaged over lengthscale
    /// hypotheses near the fit
    /// ([`crate::PreferenceModel::acquisition_hypotheses_for`]: the fitted lengthscales
    /// scaled by `exp((t - 1) s)` for [`QueryGoal::Learn`], at and below the fit, and by
    /// `exp(t s)` for the other goals, `t` = -1, 0, 1, weighted by the prior;
    /// [`crate::HEDGE_CENTRE`]) rather than at the fitted lengthscales alone (default
    /// `true`; models with fixed lengthscales score at them whatever this says).
    ///
    /// Why: the fitted lengthscales are often too long, early and late. A model that
    /// believes in a smooth function is sure about most pairs, asks the few it is unsure
    /// about, and their answers confirm the long lengthscales. Averaged, the shorter
    /// hypotheses, which are unsure where the data are thin, carry the score there
    /// (`docs/decisions/2026-12-17-query-hypotheses.md`).
    #[cfg_attr(feature = "serde", serde(default = "default_true"))]
    pub average_lengthscales: bool,
}

#[cfg(feature = "serde")]
fn default_true() -> bool {
    true
}

/// Default number of random pairs before active queries.
pub const DEFAULT_INITIAL_RANDOM: usize = 10;

#[cfg(feature = "serde")]
fn default_initial_random() -> usize {
    DEFAULT_INITIAL_RANDOM
}

/// Default number of reference points of [`QueryGoal::Learn`] in a box.
pub const DEFAULT_REFERENCE_POINTS: usize = 128;

#[cfg(feature = "serde")]
fn default_reference_points() -> usize {
    DEFAULT_REFERENCE_POINTS
}

/// Default number of screened pairs. 1024 since the acquisition scores three lengthscale
/// hypotheses on every query: with 2048 the 50-query fitted tabletop loop took 1.13-1.16
/// s, with 1024 0.88 s, and accuracy did not drop (fitted UUPL, 48 tabletop trials r
/// 0.931 with 2048 and 0.940 with 1024, thermal 0.984 both; four `functions.py`
/// functions, 10 seeds, 0.728 and 0.737).
pub const DEFAULT_SCREENING_PAIRS: usize = 1024;
/// Most [`QueryOptions::screening_pairs`]: a query screens `screening_pairs x 2 d`
/// coordinates, at most [`MAX_CELLS`](crate::MAX_CELLS), so a larger count could never be
/// used, even in one dimension.
pub const MAX_SCREENING_PAIRS: usize = crate::MAX_CELLS / 2;
/// Most [`QueryOptions::reference_points`]: a query projects them on at least 512 rows
/// (twice the prediction block), at most [`MAX_CELLS`](crate::MAX_CELLS) cells.
pub const MAX_REFERENCE_POINTS: usize = crate::MAX_CELLS / 512;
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
            reference_points: DEFAULT_REFERENCE_POINTS,
            initial_random: DEFAULT_INITIAL_RANDOM,
            average_lengthscales: true,
        }
    }
}

impl QueryOptions {
    pub(crate) fn validate(&self) -> Result<()> {
        if self.reference_points == 0 {
            return Err(crate::UuplError::InvalidParameter {
                name: "reference_points",
                reason: "must be at least 1".into(),
            });
        }
        if self.screening_pairs == 0 {
            return Err(crate::UuplError::InvalidParameter {
                name: "screening_pairs",
                reason: "must be at least 1".into(),
            });
        }
        // the caps that next_query enforces in one dimension (the least it can be): a
        // larger count is refused by every query, so it is refused here, with its own
        // number (a product of it would saturate)
        if self.screening_pairs > MAX_SCREENING_PAIRS {
            return Err(crate::UuplError::InvalidParameter {
                name: "screening_pairs",
                reason: format!(
                    "{} is above {MAX_SCREENING_PAIRS}, the most a query screens (its pairs x \
                     2 coordinates must fit in MAX_CELLS = {})",
                    self.screening_pairs,
                    crate::MAX_CELLS
                ),
            });
        }
        if self.reference_points > MAX_REFERENCE_POINTS {
            return Err(crate::UuplError::InvalidParameter {
                name: "reference_points",
                reason: format!(
                    "{} is above {MAX_REFERENCE_POINTS}, the most a query uses (its points x \
                     at least {} rows must fit in MAX_CELLS = {})",
                    self.reference_points,
                    crate::MAX_CELLS / MAX_REFERENCE_POINTS,
                    crate::MAX_CELLS
                ),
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
        for g in [
            QueryGoal::Learn,
            QueryGoal::InformationGain,
            QueryGoal::Best,
        ] {
            assert_eq!(QueryGoal::from_name(g.name()).unwrap(), g);
        }
        assert!(QueryGoal::from_name("find").is_err());
    }

    /// Exact mutual information (bits) between the answer and `f_r`, for `(f_r, gap)`
    /// jointly normal: `H(y) - E_{f_r} H(y | f_r)`, the inner expectation by the
    /// trapezoid rule.
    fn exact_mi(dmu: f64, g: f64, u: f64, c: f64, v: f64) -> f64 {
        let h = |p: f64| normal::binary_entropy_bits(p);
        let total = h(normal::cdf(dmu / (u * u + g).sqrt()));
        let s2 = (g - c * c / v).max(0.0); // Var(gap | f_r)
        let sd = v.sqrt();
        let k = 4000;
        let (lo, hi) = (-10.0, 10.0);
        let step = (hi - lo) / f64::from(k);
        let mut cond = 0.0;
        for j in 0..=k {
            let z = lo + step * f64::from(j);
            let m = dmu + c / v * (z * sd); // E[gap | f_r = z sd], f_r centred
            let w = if j == 0 || j == k { 0.5 } else { 1.0 };
            cond += w * normal::pdf(z) * h(normal::cdf(m / (u * u + s2).sqrt()));
        }
        total - cond * step
    }

    #[test]
    fn predictive_information_tracks_the_exact_mutual_information() {
        // the Gaussian approximation against the exact MI for one reference point
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut worst_ratio, mut pairs): (f64, Vec<(f64, f64)>) = (1.0, Vec::new());
        for _ in 0..60 {
            let dmu: f64 = rng.random_range(-1.5..1.5);
            let g: f64 = rng.random_range(0.05..3.0);
            let u: f64 = rng.random_range(0.05..1.5);
            let v: f64 = rng.random_range(0.1..2.0);
            let rho: f64 = rng.random_range(-0.95..0.95);
            let c = rho * (g * v).sqrt();
            let approx = predictive_information(dmu, g, u, &[c], &[v]);
            let exact = exact_mi(dmu, g, u, c, v);
            assert!(approx >= 0.0 && exact >= -1e-9);
            if exact > 0.01 {
                worst_ratio = worst_ratio.max(approx / exact).max(exact / approx);
            }
            pairs.push((approx, exact));
        }
        // rank agreement: Spearman-like check by pairwise orderings
        let (mut agree, mut total) = (0, 0);
        for i in 0..pairs.len() {
            for j in 0..i {
                let (a, b) = (pairs[i], pairs[j]);
                if (b.1 - a.1).abs() > 0.02 {
                    total += 1;
                    agree += usize::from((a.0 > b.0) == (a.1 > b.1));
                }
            }
        }
        let share = agree as f64 / total as f64;
        eprintln!("worst approx/exact ratio {worst_ratio:.3}, orderings agreeing {share:.3}");
        assert!(share > 0.95, "only {share} of orderings agree");
        assert!(worst_ratio < 2.0, "worst ratio {worst_ratio}");
        // nothing to learn: uncorrelated reference, or no gap variance
        assert_eq!(predictive_information(0.3, 1.0, 0.5, &[0.0], &[1.0]), 0.0);
        assert_eq!(predictive_information(0.3, 0.0, 0.5, &[0.0], &[1.0]), 0.0);
    }

    /// `E_y Var(f_r | y)` for a probit answer `y` about the gap, by quadrature over the
    /// gap: `f_r` given the gap is Gaussian with variance `v - c^2 / g`, so only the gap's
    /// posterior variance given `y` is needed, from `N(dmu, g)` times `Phi(+-gap / u)`.
    fn expected_posterior_variance(dmu: f64, g: f64, u: f64, c: f64, v: f64) -> f64 {
        let sd = g.sqrt();
        let k = 8000;
        let (lo, hi) = (-12.0, 12.0);
        let step = (hi - lo) / f64::from(k);
        let mut total = 0.0;
        for sign in [1.0, -1.0] {
            let (mut m0, mut m1, mut m2) = (0.0, 0.0, 0.0);
            for j in 0..=k {
                let z = lo + step * f64::from(j);
                let gap = dmu + sd * z;
                let w = if j == 0 || j == k { 0.5 } else { 1.0 };
                let p = w * normal::pdf(z) * normal::cdf(sign * gap / u) * step;
                m0 += p;
                m1 += p * gap;
                m2 += p * gap * gap;
            }
            let var_gap = m2 / m0 - (m1 / m0).powi(2);
            total += m0 * (v - c * c / g + (c / g).powi(2) * var_gap);
        }
        total
    }

    #[test]
    fn the_variance_reduction_is_the_expected_posterior_variance_by_quadrature() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut worst: f64 = 0.0;
        for _ in 0..40 {
            let dmu: f64 = rng.random_range(-1.5..1.5);
            let g: f64 = rng.random_range(0.05..3.0);
            let u: f64 = rng.random_range(0.05..1.5);
            let vs: Vec<f64> = (0..3).map(|_| rng.random_range(0.1..2.0)).collect();
            let cs: Vec<f64> = vs
                .iter()
                .map(|v| rng.random_range(-0.95..0.95) * (g * v).sqrt())
                .collect();
            let after: f64 = (0..3)
                .map(|r| expected_posterior_variance(dmu, g, u, cs[r], vs[r]))
                .sum();
            let exact = 1.0 - after / vs.iter().sum::<f64>();
            let got = variance_reduction_from_precision(answer_precision(dmu, g, u), &cs, &vs);
            worst = worst.max((got - exact).abs());
            assert!((0.0..=1.0).contains(&got));
        }
        assert!(worst < 1e-6, "largest difference {worst}");
        // nothing to shrink: uncorrelated reference points, or none with variance
        let rho = answer_precision(0.2, 1.0, 0.5);
        assert_eq!(
            variance_reduction_from_precision(rho, &[0.0, 0.0], &[1.0, 2.0]),
            0.0
        );
        assert_eq!(variance_reduction_from_precision(rho, &[0.5], &[0.0]), 0.0);
        assert_eq!(variance_reduction_from_precision(rho, &[], &[]), 0.0);
        // a larger covariance with the gap shrinks more; a noisier answer less
        let a = variance_reduction_from_precision(rho, &[0.3], &[1.0]);
        let b = variance_reduction_from_precision(rho, &[0.6], &[1.0]);
        let noisy = answer_precision(0.2, 1.0, 2.0);
        assert!(b > a && variance_reduction_from_precision(noisy, &[0.6], &[1.0]) < b);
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
