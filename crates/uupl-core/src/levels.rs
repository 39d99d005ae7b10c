//! Confidence levels, their uncertainty factors `u_l`, and the level design from the
//! `Delta f_Lap(u)` curve (paper Sec. III-C, Fig. 4).
//!
//! For one comparison between two points whose prior covariance is
//! `v [[1, k], [k, 1]]`, the Laplace mode satisfies `f = K A^T r`, so the MAP gap
//! `Delta f = f_a - f_b` solves
//!
//! `z = (c / u^2) r(z)`, `Delta f = u z`, with `c = 2 v (1 - k)` and `r = phi / Phi`.
//!
//! The left side rises in `z` and the right side falls, so the root is unique. Substituting
//! `u = sqrt(c) s` shows `Delta f(u; c) = sqrt(c) F(u / sqrt(c))` for one universal curve `F`:
//! it is 0 at `u -> 0`, rises to a single maximum `d_max` and falls like `0.8 c / u`.
//!
//! A level design picks the four scales `u_l` so that `Delta f(u_l) = q_l d_max` for
//! fractions `q_1 > q_2 > q_3 > q_4 > 0`, on one of the two branches:
//!
//! * [`Branch::Rising`] (the default, the design of the authors' public code): `u` below
//!   the peak, so an uncertain answer has a small `u` and a small gap — a sharp statement
//!   that the two options are nearly tied.
//! * [`Branch::Decreasing`] (the design printed in the paper): `u` above the peak, so an
//!   uncertain answer has a large `u` and carries little information.
//!
//! Both make the implied gaps decrease with the level.

use crate::error::{check_positive, Result, UuplError};
use crate::kernel::Kernel;
use crate::normal;

/// A confidence level attached to an answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Level {
    /// 1: very confident.
    VeryConfident = 1,
    /// 2: confident.
    Confident = 2,
    /// 3: uncertain.
    Uncertain = 3,
    /// 4: very uncertain.
    VeryUncertain = 4,
}

impl Level {
    /// All four levels in order.
    pub const ALL: [Level; 4] = [
        Level::VeryConfident,
        Level::Confident,
        Level::Uncertain,
        Level::VeryUncertain,
    ];

    /// The level numbered `1..=4`.
    pub fn from_number(n: i64) -> Result<Self> {
        match n {
            1 => Ok(Level::VeryConfident),
            2 => Ok(Level::Confident),
            3 => Ok(Level::Uncertain),
            4 => Ok(Level::VeryUncertain),
            _ => Err(UuplError::InvalidLevel { level: n }),
        }
    }

    /// The level's number `1..=4`.
    #[must_use]
    pub fn number(self) -> u8 {
        self as u8
    }

    /// Zero-based index `0..=3`.
    #[must_use]
    pub fn index(self) -> usize {
        self as usize - 1
    }
}

impl std::fmt::Display for Level {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let name = match self {
            Level::VeryConfident => "very confident",
            Level::Confident => "confident",
            Level::Uncertain => "uncertain",
            Level::VeryUncertain => "very uncertain",
        };
        write!(f, "{} ({name})", self.number())
    }
}

#[cfg(feature = "serde")]
impl serde::Serialize for Level {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_u8(self.number())
    }
}

#[cfg(feature = "serde")]
impl<'de> serde::Deserialize<'de> for Level {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let n = i64::deserialize(d)?;
        Level::from_number(n).map_err(serde::de::Error::custom)
    }
}

/// The uncertainty factors `u_1 .. u_4`, the probit scales of the four levels
/// (likelihood `Phi((f_winner - f_loser) / u_l)`, paper Eq. 1 / Eq. 5).
///
/// ```
/// use uupl_core::{Level, Rbf, UncertaintyLevels};
/// let k = Rbf::from_gamma(0.5)?;
/// let levels = UncertaintyLevels::design(&k)?; // rising-branch default design
/// assert!(levels.u(Level::VeryConfident) > levels.u(Level::VeryUncertain));
/// let custom = UncertaintyLevels::new([0.3, 0.7, 1.5, 6.0])?;
/// assert_eq!(custom.u(Level::Uncertain), 1.5);
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(transparent))]
pub struct UncertaintyLevels {
    u: [f64; 4],
}

impl UncertaintyLevels {
    /// Levels with explicit scales; each must be positive and finite.
    pub fn new(u: [f64; 4]) -> Result<Self> {
        for &x in &u {
            check_positive("uncertainty factor u", x)?;
        }
        Ok(Self { u })
    }

    /// The default design ([`LevelDesign::default`]) for `kernel`.
    pub fn design<K: Kernel>(kernel: &K) -> Result<Self> {
        LevelDesign::default().levels(kernel)
    }

    /// Every level with the same scale (e.g. `sqrt(2)`: BoTorch's `PairwiseGP` probit).
    pub fn constant(u: f64) -> Result<Self> {
        Self::new([u; 4])
    }

    /// `u` of `level`.
    #[must_use]
    pub fn u(&self, level: Level) -> f64 {
        self.u[level.index()]
    }

    /// All four scales.
    #[must_use]
    pub fn as_array(&self) -> [f64; 4] {
        self.u
    }

    pub(crate) fn validate(&self) -> Result<()> {
        Self::new(self.u).map(|_| ())
    }

    /// Checks that every scale lies within [`SCALE_RANGE`] prior standard deviations of
    /// `kernel` (`sqrt(kernel.variance())`), the range where the posterior is accurate
    /// (the bounds of [`scale_bounds`]).
    pub fn check_for<K: Kernel>(&self, kernel: &K) -> Result<()> {
        let sd = kernel.variance().sqrt();
        let (lo, hi) = SCALE_RANGE;
        let (min, max) = scale_bounds(kernel);
        for (l, &u) in self.u.iter().enumerate() {
            let ratio = u / sd;
            if !(min..=max).contains(&u) {
                return Err(UuplError::InvalidParameter {
                    name: "levels",
                    reason: format!(
                        "u_{} = {u:e} is {ratio:.3e} prior standard deviations (sqrt of the \
                         kernel variance {:e}); scales must lie within [{lo:e}, {hi:e}] of it, \
                         i.e. [{min:e}, {max:e}]",
                        l + 1,
                        kernel.variance(),
                    ),
                });
            }
        }
        Ok(())
    }

    /// The scales `sqrt(u_l^2 + sigma^2)`: each level's answers with an independent
    /// Gaussian answer noise of standard deviation `sigma` added (for the probit, the sum
    /// of two Gaussian noises; the other likelihoods read the same combined scale). The
    /// same scales for `sigma = 0`.
    #[must_use]
    pub fn with_noise(&self, sigma: f64) -> Self {
        if sigma == 0.0 {
            return *self;
        }
        Self {
            u: self.u.map(|u| u.hypot(sigma)),
        }
    }

    /// These scales with each one moved into [`scale_bounds`] of `kernel`; the flags say
    /// which were moved.
    #[must_use]
    pub fn clamped_for<K: Kernel>(&self, kernel: &K) -> (Self, [bool; 4]) {
        let (min, max) = scale_bounds(kernel);
        let mut moved = [false; 4];
        let mut u = self.u;
        for l in 0..4 {
            let c = u[l].clamp(min, max);
            moved[l] = c != u[l];
            u[l] = c;
        }
        (Self { u }, moved)
    }
}

/// The smallest and largest scale `u` allowed with `kernel`: [`SCALE_RANGE`] times its
/// prior standard deviation. [`UncertaintyLevels::check_for`] accepts exactly this closed
/// interval, so a scale clamped into it always passes.
pub fn scale_bounds<K: Kernel>(kernel: &K) -> (f64, f64) {
    let sd = kernel.variance().sqrt();
    (SCALE_RANGE.0 * sd, SCALE_RANGE.1 * sd)
}

/// Checks an answer noise `sigma` (see [`UncertaintyLevels::with_noise`]): finite, not
/// negative, and at most [`SCALE_RANGE`]'s upper end times `kernel`'s prior standard
/// deviation.
pub fn check_answer_noise<K: Kernel>(sigma: f64, kernel: &K) -> Result<()> {
    let (_, max) = scale_bounds(kernel);
    if !(sigma.is_finite() && (0.0..=max).contains(&sigma)) {
        return Err(UuplError::InvalidParameter {
            name: "answer_noise",
            reason: format!("need a finite sigma in [0, {max:e}], got {sigma}"),
        });
    }
    Ok(())
}

/// The range of `u / sqrt(kernel variance)` inside which the posterior is computed to
/// its tolerance and reproducibly (the same posterior to 1e-8 for any order or batching of
/// the answers; `docs/model.md`, "The accurate range of the scales"). Below it, cycles of sharp
/// contradicting answers cannot be resolved in double precision and the variance becomes
/// too steep a function of the mode; above it an answer carries no information.
pub const SCALE_RANGE: (f64, f64) = (1e-3, 1e6);

/// The MAP gap `Delta f_Lap(u)` of a single comparison between two points with prior
/// covariance `variance * [[1, k12], [k12, 1]]` (see the module docs).
pub fn delta_f_lap(u: f64, k12: f64, variance: f64) -> Result<f64> {
    check_positive("u", u)?;
    check_positive("variance", variance)?;
    if !(k12.is_finite() && (-1.0..1.0).contains(&k12)) {
        return Err(UuplError::InvalidParameter {
            name: "k12",
            reason: format!("kernel correlation must lie in [-1, 1), got {k12}"),
        });
    }
    Ok(gap_for_c(u, 2.0 * variance * (1.0 - k12)))
}

/// `Delta f(u)` for `c = 2 v (1 - k) > 0`: solve `g(z) = z - t r(z) = 0`, `t = c / u^2`.
fn gap_for_c(u: f64, c: f64) -> f64 {
    let t = c / (u * u);
    // g(0) < 0 and g(t r(0)) >= 0 because r is decreasing, so the root lies in (0, t r(0)].
    let (mut lo, mut hi) = (0.0, t * normal::inv_mills(0.0));
    // Start from the large-t asymptote z ~ sqrt(2 ln t) or the small-t value t r(0).
    let mut z = if t > 10.0 {
        (2.0 * t.ln()).sqrt().min(hi)
    } else {
        hi * 0.5
    };
    for _ in 0..200 {
        let (r, d) = normal::inv_mills_and_curvature(z);
        let g = z - t * r;
        if g < 0.0 {
            lo = z;
        } else {
            hi = z;
        }
        let mut next = z - g / (1.0 + t * d);
        if !(next > lo && next < hi) {
            next = 0.5 * (lo + hi);
        }
        if (next - z).abs() <= 1e-15 * z.abs().max(1e-300) || hi - lo <= 1e-15 * hi {
            z = next;
            break;
        }
        z = next;
    }
    u * z
}

/// Which side of the `Delta f_Lap(u)` peak the designed scales lie on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Branch {
    /// `u` below the peak; `u_l` decreases with the level (authors' code; default).
    Rising,
    /// `u` above the peak; `u_l` increases with the level (the paper's printed design).
    Decreasing,
}

/// Default fractions of `d_max` on the rising branch.
pub const RISING_FRACTIONS: [f64; 4] = [1.0, 2.0 / 3.0, 1.0 / 3.0, 0.05];
/// Default fractions of `d_max` on the decreasing branch (paper: `1, 2/3, 1/3, 1e-3`).
pub const DECREASING_FRACTIONS: [f64; 4] = [1.0, 2.0 / 3.0, 1.0 / 3.0, 1e-3];
/// Default squared distance of the reference pair, in lengthscales (`r^2 = 2`: the pair is
/// `sqrt(2)` lengthscales apart, so `k12 = exp(-1)` for the RBF kernel whatever its
/// lengthscale). Measured in lengthscales, the designed scales do not move when the
/// lengthscales are refitted.
pub const REFERENCE_SQ_DIST: f64 = 2.0;

/// The `Delta f_Lap(u)` curve of one reference pair: `c = 2 v (1 - k12)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GapCurve {
    c: f64,
    u_peak: f64,
    d_max: f64,
}

/// Universal peak location `s*` of `F(s)` (computed once per call; cheap).
fn universal_peak() -> (f64, f64) {
    // golden-section search on ln s over a bracket that contains the single maximum
    let f = |ls: f64| gap_for_c(ls.exp(), 1.0);
    let (mut a, mut b) = ((1e-3f64).ln(), (1e3f64).ln());
    let gr = 0.5 * (5f64.sqrt() - 1.0);
    let mut x1 = b - gr * (b - a);
    let mut x2 = a + gr * (b - a);
    let (mut f1, mut f2) = (f(x1), f(x2));
    while b - a > 1e-12 {
        if f1 < f2 {
            a = x1;
            x1 = x2;
            f1 = f2;
            x2 = a + gr * (b - a);
            f2 = f(x2);
        } else {
            b = x2;
            x2 = x1;
            f2 = f1;
            x1 = b - gr * (b - a);
            f1 = f(x1);
        }
    }
    let s = (0.5 * (a + b)).exp();
    (s, gap_for_c(s, 1.0))
}

impl GapCurve {
    /// The curve for a pair with kernel correlation `k12` under prior variance `variance`.
    pub fn new(k12: f64, variance: f64) -> Result<Self> {
        delta_f_lap(1.0, k12, variance)?; // validates
        let c = 2.0 * variance * (1.0 - k12);
        let (s, f) = universal_peak();
        Ok(Self {
            c,
            u_peak: c.sqrt() * s,
            d_max: c.sqrt() * f,
        })
    }

    /// `Delta f_Lap(u)`.
    pub fn gap(&self, u: f64) -> Result<f64> {
        check_positive("u", u)?;
        Ok(gap_for_c(u, self.c))
    }

    /// Location of the single maximum.
    #[must_use]
    pub fn u_peak(&self) -> f64 {
        self.u_peak
    }

    /// The maximum gap `d_max`.
    #[must_use]
    pub fn d_max(&self) -> f64 {
        self.d_max
    }

    /// Fraction `Delta f(u) / d_max` and the branch `u` lies on.
    pub fn fraction(&self, u: f64) -> Result<(f64, Branch)> {
        let b = if u <= self.u_peak {
            Branch::Rising
        } else {
            Branch::Decreasing
        };
        Ok((self.gap(u)? / self.d_max, b))
    }

    /// The `u` on `branch` with `Delta f(u) = q d_max`, for `0 < q <= 1`, by bisection in
    /// `ln u` (each branch is monotone).
    pub fn invert(&self, q: f64, branch: Branch) -> Result<f64> {
        if !(q.is_finite() && q > 0.0 && q <= 1.0) {
            return Err(UuplError::InvalidParameter {
                name: "fraction",
                reason: format!("fraction of d_max must lie in (0, 1], got {q}"),
            });
        }
        if q == 1.0 {
            return Ok(self.u_peak);
        }
        let target = q * self.d_max;
        let lp = self.u_peak.ln();
        // F(s) ~ s sqrt(2 ln(1/s^2)) on the left and ~ 0.8 / s on the right: +-60 in ln u
        // reaches q = 1e-20 comfortably.
        let (mut inner, mut outer) = match branch {
            Branch::Rising => (lp, lp - 60.0),
            Branch::Decreasing => (lp, lp + 60.0),
        };
        if gap_for_c(outer.exp(), self.c) > target {
            return Err(UuplError::Numerical {
                what: "level design",
                reason: format!("fraction {q} is too small to invert"),
            });
        }
        for _ in 0..200 {
            let mid = 0.5 * (inner + outer);
            if gap_for_c(mid.exp(), self.c) > target {
                inner = mid;
            } else {
                outer = mid;
            }
            if (inner - outer).abs() < 1e-14 {
                break;
            }
        }
        Ok((0.5 * (inner + outer)).exp())
    }
}

/// A level design: which branch, which fractions of `d_max`, which reference pair.
///
/// ```
/// use uupl_core::{Branch, LevelDesign, Rbf};
/// let k = Rbf::from_gamma(0.5)?;
/// let printed = LevelDesign::paper_decreasing().levels(&k)?;
/// let rising = LevelDesign::default().levels(&k)?;
/// assert!(printed.as_array()[3] > printed.as_array()[0]); // u grows with the level
/// assert!(rising.as_array()[3] < rising.as_array()[0]);   // u shrinks with the level
/// # Ok::<(), uupl_core::UuplError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct LevelDesign {
    /// The branch the scales lie on.
    pub branch: Branch,
    /// Fractions `q_1 > q_2 > q_3 > q_4 > 0` of `d_max`, `q_1 <= 1`.
    pub fractions: [f64; 4],
    /// Squared distance of the reference pair in lengthscales (see
    /// [`Kernel::correlation_at`]); the design depends on the kernel's family and variance
    /// only, not on its lengthscales.
    pub reference_sq_dist: f64,
}

impl Default for LevelDesign {
    /// Rising branch, fractions [`RISING_FRACTIONS`], reference at [`REFERENCE_SQ_DIST`].
    fn default() -> Self {
        Self::rising()
    }
}

impl LevelDesign {
    /// The rising-branch design (the default).
    #[must_use]
    pub fn rising() -> Self {
        Self {
            branch: Branch::Rising,
            fractions: RISING_FRACTIONS,
            reference_sq_dist: REFERENCE_SQ_DIST,
        }
    }

    /// The paper's printed decreasing-branch design.
    #[must_use]
    pub fn paper_decreasing() -> Self {
        Self {
            branch: Branch::Decreasing,
            fractions: DECREASING_FRACTIONS,
            reference_sq_dist: REFERENCE_SQ_DIST,
        }
    }

    /// The design named `"rising"` or `"decreasing"`.
    pub fn by_name(name: &str) -> Result<Self> {
        match name {
            "rising" => Ok(Self::rising()),
            "decreasing" | "paper" => Ok(Self::paper_decreasing()),
            _ => Err(UuplError::InvalidParameter {
                name: "design",
                reason: format!("unknown level design {name:?} (use \"rising\" or \"decreasing\")"),
            }),
        }
    }

    /// Replaces the fractions.
    #[must_use]
    pub fn with_fractions(mut self, fractions: [f64; 4]) -> Self {
        self.fractions = fractions;
        self
    }

    /// Replaces the reference pair's squared distance.
    #[must_use]
    pub fn with_reference_sq_dist(mut self, sq_dist: f64) -> Self {
        self.reference_sq_dist = sq_dist;
        self
    }

    /// Checks the fractions and reference distance.
    pub fn validate(&self) -> Result<()> {
        check_positive("reference_sq_dist", self.reference_sq_dist)?;
        let q = self.fractions;
        let ok = q.iter().all(|x| x.is_finite() && *x > 0.0)
            && q[0] <= 1.0
            && q.windows(2).all(|w| w[0] > w[1]);
        if !ok {
            return Err(UuplError::InvalidParameter {
                name: "fractions",
                reason: format!("need 1 >= q1 > q2 > q3 > q4 > 0, got {q:?}"),
            });
        }
        Ok(())
    }

    /// The reference pair's gap curve under `kernel`.
    pub fn curve<K: Kernel>(&self, kernel: &K) -> Result<GapCurve> {
        self.validate()?;
        GapCurve::new(
            kernel.correlation_at(self.reference_sq_dist),
            kernel.variance(),
        )
    }

    /// Designed scales for `kernel`; an error if one falls outside [`SCALE_RANGE`] (a
    /// reference pair so near or far that the design is meaningless).
    pub fn levels<K: Kernel>(&self, kernel: &K) -> Result<UncertaintyLevels> {
        let curve = self.curve(kernel)?;
        let mut u = [0.0; 4];
        for (ul, &q) in u.iter_mut().zip(&self.fractions) {
            *ul = curve.invert(q, self.branch)?;
        }
        let levels = UncertaintyLevels::new(u)?;
        levels.check_for(kernel)?;
        Ok(levels)
    }

    /// Designed scales for `kernel`, each moved into [`SCALE_RANGE`] if it falls outside
    /// (for fractions that come from a calibration, whose smallest values map to very
    /// sharp scales on wide kernels); the flags say which levels were moved.
    pub fn levels_in_range<K: Kernel>(&self, kernel: &K) -> Result<(UncertaintyLevels, [bool; 4])> {
        let curve = self.curve(kernel)?;
        let mut u = [0.0; 4];
        for l in 0..4 {
            u[l] = curve.invert(self.fractions[l], self.branch)?;
        }
        Ok(UncertaintyLevels::new(u)?.clamped_for(kernel))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Rbf;

    #[test]
    fn level_numbers() {
        for n in 1..=4 {
            assert_eq!(Level::from_number(n).unwrap().number() as i64, n);
        }
        for bad in [0, 5, -1, 100] {
            assert_eq!(
                Level::from_number(bad),
                Err(UuplError::InvalidLevel { level: bad })
            );
        }
    }

    #[test]
    fn gap_solves_the_stationarity_equation() {
        for &(u, k12, v) in &[
            (0.01, 0.0, 1.0),
            (0.5, 0.37, 1.0),
            (3.0, 0.9, 2.0),
            (200.0, -0.5, 0.5),
        ] {
            let g = delta_f_lap(u, k12, v).unwrap();
            let c = 2.0 * v * (1.0 - k12);
            let z = g / u;
            assert!((z - c / (u * u) * normal::inv_mills(z)).abs() < 1e-10 * z.max(1.0));
        }
    }

    #[test]
    fn single_maximum_and_branches() {
        let curve = GapCurve::new((-1.0f64).exp(), 1.0).unwrap();
        let mut prev = 0.0;
        let mut rising = true;
        let mut changes = 0;
        let mut u = 1e-4;
        while u < 1e4 {
            let g = curve.gap(u).unwrap();
            assert!(g <= curve.d_max() * (1.0 + 1e-12));
            let now_rising = g > prev;
            if now_rising != rising {
                changes += 1;
                rising = now_rising;
            }
            prev = g;
            u *= 1.05;
        }
        assert_eq!(
            changes, 1,
            "Delta f_Lap(u) must rise then fall exactly once"
        );
    }

    #[test]
    fn designs_map_back_to_fractions() {
        let k = Rbf::from_gamma(0.5).unwrap();
        for design in [LevelDesign::rising(), LevelDesign::paper_decreasing()] {
            let levels = design.levels(&k).unwrap();
            let curve = design.curve(&k).unwrap();
            let mut last_gap = f64::INFINITY;
            for (l, &q) in design.fractions.iter().enumerate() {
                let (frac, branch) = curve.fraction(levels.as_array()[l]).unwrap();
                assert!((frac - q).abs() < 1e-9, "level {l}: fraction {frac} vs {q}");
                if q < 1.0 {
                    assert_eq!(branch, design.branch);
                }
                let gap = curve.gap(levels.as_array()[l]).unwrap();
                assert!(gap < last_gap);
                last_gap = gap;
            }
        }
    }

    #[test]
    fn invert_rejects_bad_fractions() {
        let curve = GapCurve::new(0.0, 1.0).unwrap();
        for q in [0.0, -0.1, 1.5, f64::NAN] {
            assert!(curve.invert(q, Branch::Rising).is_err());
        }
        assert!(LevelDesign::rising()
            .with_fractions([1.0, 0.5, 0.6, 0.1])
            .levels(&Rbf::from_gamma(1.0).unwrap())
            .is_err());
        assert!(LevelDesign::by_name("sideways").is_err());
        assert!(delta_f_lap(1.0, 1.0, 1.0).is_err());
    }
}
