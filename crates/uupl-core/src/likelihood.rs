//! Answer likelihoods: how probable each answer is given the latent gap of its pair.
//!
//! An answer about the ordered pair `(a, b)` at level `l` has one of up to three
//! outcomes ([`Outcome`]): `a` preferred, `b` preferred, or (for likelihoods that allow
//! it) no preference. Every likelihood here is a function of the *standardised gap*
//! `z = (f_a - f_b) / u_l`, with the level's scale `u_l` the standard deviation of the
//! person's answer noise:
//!
//! `p(a preferred) = F(z)`, `p(b preferred) = F(-z)`, `p(no preference) = T(z)`.
//!
//! A [`Likelihood`] gives `ln F` (and `ln T`) with their first three derivatives in `z`;
//! everything else (Newton, the Laplace evidence and its gradient, the EP site updates,
//! the information gain of a query, the answer precision of the default acquisition) is
//! built from those, and from Gaussian averages of them that a likelihood may give in
//! closed form ([`Likelihood::average`]; the default integrates numerically).
//!
//! Four are built in, chosen at run time through [`AnyLikelihood`]:
//!
//! | likelihood | `F(z)` | `T(z)` | notes |
//! |---|---|---|---|
//! | [`Probit`] | `Phi(z)` | - | the paper's (Eq. 1, 5); the default |
//! | [`Logistic`] | `sigma(pi z / sqrt 3)` | - | Bradley-Terry with noise sd `u`; plain `sigma(f_a - f_b)` is `u = pi / sqrt 3` |
//! | [`OrderedProbit`] | `Phi(z - k)` | `Phi(k - z) - Phi(-k - z)` | ties: no preference when the noisy gap falls within `k` noise sd of 0 |
//! | [`Graded`] | `Phi((c_(l-1) - z) / w) - Phi((c_l - z) / w)` at level `l` | - | the level says how large the gap is; unit levels |
//!
//! All four are log-concave in `z`, which the solver relies on (its curvature
//! `w = -d^2 ln p / dz^2` is never negative).
//!
//! Per pair, the answers are counted by level and outcome (`PairAnswers`), so all
//! answers about one pair form one function of its gap, `sum n ln p`: at most twelve terms
//! however many answers it holds; contradicting answers add curvature instead of
//! cancelling in a matrix (see [`crate::laplace`]).
//!
//! **Adding a likelihood** takes one `impl Likelihood` (the four functions of `z`) and one
//! variant of [`AnyLikelihood`] (its name, for the bindings and model files), both in
//! this file; the tests at the bottom run the derivative and average checks on every
//! variant listed in [`AnyLikelihood::all_defaults`].

use std::f64::consts::{LN_2, PI};
use std::sync::OnceLock;

use crate::error::{Result, UuplError};
use crate::normal;

/// `ln(sqrt(2 pi))`.
const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

/// What the person answered about the ordered pair `(a, b)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(rename_all = "snake_case"))]
pub enum Outcome {
    /// `a` is preferred.
    First,
    /// `b` is preferred.
    Second,
    /// No preference (only for likelihoods with [`Likelihood::allows_ties`]).
    Tie,
}

/// `ln p` of one outcome at standardised gap `z` and its derivatives in `z`:
/// `g = d ln p / dz`, the curvature `w = -d^2 ln p / dz^2 >= 0` and its slope
/// `w' = dw / dz`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Terms {
    /// `ln p`.
    pub log_p: f64,
    /// `d ln p / dz`.
    pub g: f64,
    /// `-d^2 ln p / dz^2` (never negative for a log-concave likelihood).
    pub w: f64,
    /// `d w / dz` (the third derivative of `-ln p`).
    pub w_slope: f64,
}

impl Terms {
    /// The terms of `z -> ln p(-z)`: the other side of a symmetric likelihood.
    #[must_use]
    pub fn reflected(self) -> Self {
        Self {
            log_p: self.log_p,
            g: -self.g,
            w: self.w,
            w_slope: -self.w_slope,
        }
    }
}

/// The Gaussian average `Z(m) = E[p(outcome | y, u)]` over a gap `y ~ N(m, v)`, and the
/// derivatives of `ln Z` in the mean: the moments of the tilted distribution
/// `p(outcome | y) N(y; m, v) / Z` are `m + v d1` and `v + v^2 d2`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Average {
    /// `ln Z`.
    pub log_z: f64,
    /// `d ln Z / dm`.
    pub d1: f64,
    /// `d^2 ln Z / dm^2` (never positive for a log-concave likelihood).
    pub d2: f64,
}

/// An answer likelihood as a function of the standardised gap `z = (f_a - f_b) / u`
/// (see the [module docs](self)).
pub trait Likelihood: std::fmt::Debug + Send + Sync {
    /// A short name (`"probit"`, `"logistic"`, `"ordered_probit"`).
    fn name(&self) -> &'static str;

    /// Whether "no preference" is an outcome.
    fn allows_ties(&self) -> bool {
        false
    }

    /// Whether the answers fix the scale of `f`: the level is read as the size of the gap
    /// against fixed cuts ([`Graded`]), not only as the sharpness of the choice. Then the
    /// kernel's variance is identifiable and fitted
    /// ([`VarianceFit`](crate::evidence::VarianceFit)), the levels are unit scales, and a
    /// level-scale answer noise would stretch the cuts, so it is refused. The default,
    /// `false`, is the probit family, whose levels are multiples of the prior standard
    /// deviation.
    fn fixes_scale(&self) -> bool {
        false
    }

    /// `ln F(z)`, the log-probability that `a` is preferred, with its derivatives.
    fn win(&self, z: f64) -> Terms;

    /// `ln T(z)` of a tie, an even function of `z`; `None` if ties are not an outcome.
    fn tie(&self, _z: f64) -> Option<Terms> {
        None
    }

    /// `ln p` of `outcome` at `z` alone (line searches and entropies need no
    /// derivatives); `None` for a tie if ties are not an outcome.
    fn log_prob(&self, outcome: Outcome, z: f64) -> Option<f64> {
        self.terms(outcome, z).map(|t| t.log_p)
    }

    /// The terms of `outcome` given at level index `level` (0 = "very confident", ...,
    /// 3 = "very uncertain") at `z = y / u_l`. Every likelihood but [`Graded`] reads an
    /// answer alike at every level (the level enters only through its scale `u_l`), so
    /// the default ignores `level`.
    fn level_terms(&self, outcome: Outcome, _level: usize, z: f64) -> Option<Terms> {
        self.terms(outcome, z)
    }

    /// `ln p` of `outcome` given at level index `level` (see
    /// [`level_terms`](Self::level_terms)).
    fn level_log_prob(&self, outcome: Outcome, _level: usize, z: f64) -> Option<f64> {
        self.log_prob(outcome, z)
    }

    /// The Gaussian average of `outcome` given at level index `level` (see
    /// [`level_terms`](Self::level_terms) and [`average`](Self::average)).
    fn level_average(
        &self,
        outcome: Outcome,
        _level: usize,
        m: f64,
        v: f64,
        u: f64,
    ) -> Option<Average> {
        self.average(outcome, m, v, u)
    }

    /// The outcomes the likelihood gives probability to.
    fn outcomes(&self) -> &'static [Outcome] {
        if self.allows_ties() {
            &[Outcome::First, Outcome::Second, Outcome::Tie]
        } else {
            &[Outcome::First, Outcome::Second]
        }
    }

    /// The terms of `outcome` at `z`; `None` for a tie if ties are not an outcome.
    fn terms(&self, outcome: Outcome, z: f64) -> Option<Terms> {
        match outcome {
            Outcome::First => Some(self.win(z)),
            Outcome::Second => Some(self.win(-z).reflected()),
            Outcome::Tie => self.tie(z),
        }
    }

    /// `E[p(outcome | y, u)]` over `y ~ N(m, v)` and the derivatives of its log in `m`
    /// ([`Average`]). The default integrates numerically ([`numerical_average`]); the
    /// probit family overrides it with closed forms.
    fn average(&self, outcome: Outcome, m: f64, v: f64, u: f64) -> Option<Average> {
        numerical_average(self, outcome, m, v, u)
    }

    /// Mutual information (bits) between the answer at scale `u` and the gap
    /// `y ~ N(dmu, g)`: `H(E p) - E H(p)` over the outcomes. The default is exact up to
    /// quadrature; the probit gives the paper's form (Houlsby's approximation of the
    /// second term, Eq. 15-18).
    fn information_gain(&self, dmu: f64, g: f64, u: f64) -> f64 {
        numerical_information_gain(self, dmu, g, u)
    }

    /// The expected precision one answer adds to the gap under the Gaussian
    /// (moment-matching) update, `rho = -sum_o P_o d2_o`: after the answer the gap's
    /// variance is about `g - rho g^2` (used by the default acquisition,
    /// [`crate::acquisition::predictive_information`]).
    fn answer_precision(&self, dmu: f64, g: f64, u: f64) -> f64 {
        let g = g.max(0.0);
        self.outcomes()
            .iter()
            .filter_map(|&o| self.average(o, dmu, g, u))
            .map(|a| -a.log_z.exp() * a.d2)
            .sum::<f64>()
            .max(0.0)
    }
}

/// The paper's confidence-scaled probit: `p(a preferred) = Phi((f_a - f_b) / u)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Probit;

/// `ln Phi(z)` and its derivatives.
fn probit_terms(z: f64) -> Terms {
    let (log_p, r, d) = normal::log_cdf_and_derivatives(z);
    // D = r (z + r), r' = -D  =>  D' = -D (z + r) + r (1 - D)
    let w_slope = -d * (z + r) + r * (1.0 - d);
    Terms {
        log_p,
        g: r,
        w: d,
        w_slope,
    }
}

/// `E Phi((s y - shift) / u)` over `y ~ N(m, v)`, `s = +-1`: `Phi((s m - shift) / t)`
/// with `t = sqrt(u^2 + v)`.
fn probit_average(sign: f64, shift: f64, m: f64, v: f64, u: f64) -> Average {
    let t = (u * u + v.max(0.0)).sqrt();
    let (log_z, r, d) = normal::log_cdf_and_derivatives((sign * m - shift) / t);
    Average {
        log_z,
        d1: sign * r / t,
        d2: -d / (t * t),
    }
}

impl Likelihood for Probit {
    fn name(&self) -> &'static str {
        "probit"
    }

    fn win(&self, z: f64) -> Terms {
        probit_terms(z)
    }

    fn log_prob(&self, outcome: Outcome, z: f64) -> Option<f64> {
        match outcome {
            Outcome::First => Some(normal::log_cdf(z)),
            Outcome::Second => Some(normal::log_cdf(-z)),
            Outcome::Tie => None,
        }
    }

    fn average(&self, outcome: Outcome, m: f64, v: f64, u: f64) -> Option<Average> {
        match outcome {
            Outcome::First => Some(probit_average(1.0, 0.0, m, v, u)),
            Outcome::Second => Some(probit_average(-1.0, 0.0, m, v, u)),
            Outcome::Tie => None,
        }
    }

    fn information_gain(&self, dmu: f64, g: f64, u: f64) -> f64 {
        crate::acquisition::information_gain(dmu, g, u)
    }

    fn answer_precision(&self, dmu: f64, g: f64, u: f64) -> f64 {
        crate::acquisition::answer_precision(dmu, g, u)
    }
}

/// `pi / sqrt(3)`: the logistic distribution with this scale factor has unit variance.
const LOGISTIC_SCALE: f64 = 1.813_799_364_234_217_8;

/// Bradley-Terry / logistic answers with the same meaning of `u` as the probit (the
/// standard deviation of the answer noise): `p(a preferred) = sigma(pi z / sqrt 3)`.
/// The classic `sigma(f_a - f_b)` is the level scale `u = pi / sqrt 3 ~ 1.81`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Logistic;

impl Likelihood for Logistic {
    fn name(&self) -> &'static str {
        "logistic"
    }

    fn win(&self, z: f64) -> Terms {
        let c = LOGISTIC_SCALE;
        let x = c * z;
        // ln sigma(x) = -softplus(-x); sigma(x) and sigma(-x) without overflow
        let log_p = if x > 0.0 {
            -(-x).exp().ln_1p()
        } else {
            x - x.exp().ln_1p()
        };
        let (sp, sm) = if x > 0.0 {
            let e = (-x).exp();
            (1.0 / (1.0 + e), e / (1.0 + e))
        } else {
            let e = x.exp();
            (e / (1.0 + e), 1.0 / (1.0 + e))
        };
        let w = c * c * sp * sm;
        Terms {
            log_p,
            g: c * sm,
            w,
            w_slope: c * w * (sm - sp),
        }
    }
}

/// Smallest and largest tie band of [`OrderedProbit`], in noise standard deviations.
pub const TIE_BAND_RANGE: (f64, f64) = (0.01, 10.0);

/// The documented default tie band of [`OrderedProbit`]: two noise standard deviations,
/// so a person with no real preference (gap 0) says "no preference" with probability
/// `2 Phi(2) - 1 ~ 0.95`, and a gap of one band picks the better side half the time.
///
/// Chosen by what the answer means, not fitted: "no preference" should be what a person
/// who sees no difference almost always says. (The first default, 0.5, gave only 38 %.)
pub const DEFAULT_TIE_BAND: f64 = 2.0;

/// Ordered probit with a "no preference" band (ties): the person perceives the gap with
/// Gaussian noise of sd `u` and says "no preference" when the perceived standardised gap
/// lies within `band` of 0, so `p(a preferred) = Phi(z - band)` and
/// `p(tie) = Phi(band - z) - Phi(-band - z)`.
///
/// The band is in noise standard deviations, so it narrows with the level: a confident
/// "no preference" pins the gap down harder than an uncertain one. With `band -> 0` it is
/// the [`Probit`] and ties never happen.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct OrderedProbit {
    band: f64,
}

impl OrderedProbit {
    /// A tie band of `band` noise standard deviations, within [`TIE_BAND_RANGE`].
    pub fn new(band: f64) -> Result<Self> {
        let (lo, hi) = TIE_BAND_RANGE;
        if !(band.is_finite() && (lo..=hi).contains(&band)) {
            return Err(UuplError::InvalidParameter {
                name: "tie_band",
                reason: format!("must lie in [{lo}, {hi}] noise standard deviations, got {band}"),
            });
        }
        Ok(Self { band })
    }

    /// The band, in noise standard deviations.
    #[must_use]
    pub fn band(&self) -> f64 {
        self.band
    }
}

impl Default for OrderedProbit {
    fn default() -> Self {
        Self {
            band: DEFAULT_TIE_BAND,
        }
    }
}

/// `ln(1 - e^x)` for `x < 0`.
fn log1mexp(x: f64) -> f64 {
    if x > -LN_2 {
        (-x.exp_m1()).ln()
    } else {
        (-x.exp()).ln_1p()
    }
}

/// `ln T(z)` with `T(z) = Phi(k - z) - Phi(-k - z)`, and its derivatives.
///
/// For `|z| < k` the band straddles the mean and `T >= Phi(k) - 1/2`, so the ratios
/// `phi(a) / T` and `phi(b) / T` (`a = k - z`, `b = -k - z`) are bounded and the direct
/// formulas are exact. Outside, `T = Phi(a) (1 - R)` with `R = Phi(b) / Phi(a) < 1`
/// (written for `z >= k`, the other side by symmetry): `ln Phi(a)` carries the probit's
/// stable tail terms and `ln(1 - R)` is a small correction far out, so the curvature
/// keeps its precision where the direct formula would cancel (`z = 40`).
pub(crate) fn tie_terms(z: f64, k: f64) -> Terms {
    if z < 0.0 {
        return tie_terms(-z, k).reflected();
    }
    let (a, b) = (k - z, -k - z);
    if z < k {
        let log_t = (-(normal::cdf(b) + normal::cdf(-a))).ln_1p();
        let ra = (-0.5 * a * a - LN_SQRT_2PI - log_t).exp();
        let rb = (-0.5 * b * b - LN_SQRT_2PI - log_t).exp();
        let t1 = rb - ra;
        let t2 = b * rb - a * ra;
        let t3 = (1.0 - a * a) * ra - (1.0 - b * b) * rb;
        let third = t3 - 3.0 * t1 * t2 + 2.0 * t1 * t1 * t1;
        return Terms {
            log_p: log_t,
            g: t1,
            w: t1 * t1 - t2,
            w_slope: -third,
        };
    }
    // h(z) = ln Phi(a(z)), da/dz = -1
    let pa = probit_terms(a);
    let pb = probit_terms(b);
    let (h1, h2, h3) = (-pa.g, -pa.w, pa.w_slope);
    // rho = ln Phi(b) - ln Phi(a) < 0 and its derivatives
    let rho = pb.log_p - pa.log_p;
    let (r1, r2, r3) = (-pb.g + pa.g, -pb.w + pa.w, pb.w_slope - pa.w_slope);
    // q = ln(1 - e^rho), s = e^rho / (1 - e^rho)
    let q = log1mexp(rho);
    let s = 1.0 / (-rho).exp_m1();
    let q1 = -s * r1;
    let q2 = -s * r2 - s * (1.0 + s) * r1 * r1;
    let q3 =
        -s * r3 - 3.0 * s * (1.0 + s) * r1 * r2 - s * (1.0 + s) * (1.0 + 2.0 * s) * r1 * r1 * r1;
    Terms {
        log_p: pa.log_p + q,
        g: h1 + q1,
        w: -(h2 + q2),
        w_slope: -(h3 + q3),
    }
}

impl Likelihood for OrderedProbit {
    fn name(&self) -> &'static str {
        "ordered_probit"
    }

    fn allows_ties(&self) -> bool {
        true
    }

    fn win(&self, z: f64) -> Terms {
        probit_terms(z - self.band)
    }

    fn tie(&self, z: f64) -> Option<Terms> {
        Some(tie_terms(z, self.band))
    }

    fn average(&self, outcome: Outcome, m: f64, v: f64, u: f64) -> Option<Average> {
        let shift = self.band * u;
        let t = (u * u + v.max(0.0)).sqrt();
        Some(match outcome {
            Outcome::First => probit_average(1.0, shift, m, v, u),
            Outcome::Second => probit_average(-1.0, shift, m, v, u),
            // E[Phi((shift - y) / u) - Phi((-shift - y) / u)] is T at m / t with band
            // shift / t
            Outcome::Tie => {
                let tt = tie_terms(m / t, shift / t);
                Average {
                    log_z: tt.log_p,
                    d1: tt.g / t,
                    d2: -tt.w / (t * t),
                }
            }
        })
    }
}

/// The default cuts of [`Graded`], in level scales `u` (prior standard deviations of `f`
/// with the unit levels a graded model uses): `(5/6, 1/2, 1/6) d_max`, with
/// `d_max = 0.61` the largest posterior gap one answer gives in the paper's level design
/// (the RBF reference pair, `k12 = e^-1`, unit variance; Sec. III-B, Fig. 3). The paper
/// designs the four levels to give the posterior gaps `d_max`, `2/3 d_max`, `1/3 d_max`
/// and about 0; the cuts are the midpoints between them. Not fitted and not tuned to a
/// task: a test checks them against [`crate::levels::delta_f_lap`].
pub const DEFAULT_GRADED_CUTS: [f64; 3] = [0.51, 0.305, 0.10];

/// The default answer noise of [`Graded`]: half the step between two of the paper's
/// designed level gaps, `d_max / 6` (see [`DEFAULT_GRADED_CUTS`]).
pub const DEFAULT_GRADED_WIDTH: f64 = 0.10;

/// Graded answers: the level says how large the gap is, not only how sharply the
/// preference is felt. An answer at level index `l` that prefers `a` says the gap
/// `z = (f_a - f_b) / u_l` lies in `[c_l, c_(l-1))`, read with Gaussian noise of sd `w`:
///
/// `p(a preferred at level l) = Phi((c_(l-1) - z) / w) - Phi((c_l - z) / w)`,
///
/// with `c_(-1) = inf` and `c_3 = 0`: "very confident" is a gap above `c_0`, "very
/// uncertain" one below `c_2`. The eight outcomes (side and level) sum to one at every
/// gap, so the answers' evidence is a proper likelihood of both the choice and the level,
/// and it identifies what the paper's probit cannot: the size of `f` relative to the
/// cuts. The probability of a side over all levels is `Phi(z / w)`
/// ([`win`](Likelihood::win)).
///
/// The cuts are in units of the level scales; a graded model uses unit levels
/// ([`crate::UncertaintyLevels::constant`]`(1.0)`), so they are in prior standard
/// deviations of `f`. With other levels every level's interval is read in its own scale.
/// Log-concave in `z` (an interval of a Gaussian), like every likelihood here.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
pub struct Graded {
    cuts: [f64; 3],
    width: f64,
}

/// The answer noise `w` of [`Graded`] lies in this range (level scales).
pub const GRADED_WIDTH_RANGE: (f64, f64) = (1e-3, 10.0);

impl Graded {
    /// Cuts `c_0 > c_1 > c_2 > 0` and answer noise `width` (in [`GRADED_WIDTH_RANGE`]),
    /// both in level scales.
    pub fn new(cuts: [f64; 3], width: f64) -> Result<Self> {
        if !(cuts.iter().all(|c| c.is_finite() && *c <= 1e6)
            && cuts[0] > cuts[1]
            && cuts[1] > cuts[2]
            && cuts[2] > 0.0)
        {
            return Err(UuplError::InvalidParameter {
                name: "graded_cuts",
                reason: format!("need finite cuts c0 > c1 > c2 > 0, got {cuts:?}"),
            });
        }
        let (lo, hi) = GRADED_WIDTH_RANGE;
        if !(width.is_finite() && (lo..=hi).contains(&width)) {
            return Err(UuplError::InvalidParameter {
                name: "graded_width",
                reason: format!("must lie in [{lo}, {hi}] level scales, got {width}"),
            });
        }
        Ok(Self { cuts, width })
    }

    /// The cuts `c_0 > c_1 > c_2`.
    #[must_use]
    pub fn cuts(&self) -> [f64; 3] {
        self.cuts
    }

    /// The answer noise `w`.
    #[must_use]
    pub fn width(&self) -> f64 {
        self.width
    }

    /// `[lo, hi)` of level index `level` (`hi` infinite for level 0).
    fn interval(&self, level: usize) -> (f64, f64) {
        let level = level.min(3);
        let lo = if level < 3 { self.cuts[level] } else { 0.0 };
        let hi = if level == 0 {
            f64::INFINITY
        } else {
            self.cuts[level - 1]
        };
        (lo, hi)
    }

    /// The terms of "`a` preferred at `level`" at `z`.
    fn first_terms(&self, level: usize, z: f64) -> Terms {
        let (lo, hi) = self.interval(level);
        interval_terms(z, lo, hi, self.width)
    }
}

impl Default for Graded {
    fn default() -> Self {
        Self {
            cuts: DEFAULT_GRADED_CUTS,
            width: DEFAULT_GRADED_WIDTH,
        }
    }
}

/// `ln[Phi((hi - z) / w) - Phi((lo - z) / w)]` and its derivatives in `z` (`hi` may be
/// infinite): the probit of `(z - lo) / w` for an open interval, else the stable
/// [`tie_terms`] of a band of half-width `(hi - lo) / 2` around the midpoint.
fn interval_terms(z: f64, lo: f64, hi: f64, w: f64) -> Terms {
    let t = if hi.is_infinite() {
        probit_terms((z - lo) / w)
    } else {
        tie_terms((z - 0.5 * (lo + hi)) / w, 0.5 * (hi - lo) / w)
    };
    Terms {
        log_p: t.log_p,
        g: t.g / w,
        w: t.w / (w * w),
        w_slope: t.w_slope / (w * w * w),
    }
}

impl Likelihood for Graded {
    fn name(&self) -> &'static str {
        "graded"
    }

    fn fixes_scale(&self) -> bool {
        true
    }

    fn win(&self, z: f64) -> Terms {
        interval_terms(z, 0.0, f64::INFINITY, self.width)
    }

    fn level_terms(&self, outcome: Outcome, level: usize, z: f64) -> Option<Terms> {
        match outcome {
            Outcome::First => Some(self.first_terms(level, z)),
            Outcome::Second => Some(self.first_terms(level, -z).reflected()),
            Outcome::Tie => None,
        }
    }

    fn level_log_prob(&self, outcome: Outcome, level: usize, z: f64) -> Option<f64> {
        self.level_terms(outcome, level, z).map(|t| t.log_p)
    }

    fn average(&self, outcome: Outcome, m: f64, v: f64, u: f64) -> Option<Average> {
        match outcome {
            Outcome::First => Some(probit_average(1.0, 0.0, m, v, self.width * u)),
            Outcome::Second => Some(probit_average(-1.0, 0.0, m, v, self.width * u)),
            Outcome::Tie => None,
        }
    }

    fn level_average(
        &self,
        outcome: Outcome,
        level: usize,
        m: f64,
        v: f64,
        u: f64,
    ) -> Option<Average> {
        // E over y ~ N(m, v) of the interval [lo u, hi u) of y read with noise w u: the
        // same interval of m read with noise t = sqrt(w^2 u^2 + v)
        let (lo, hi) = self.interval(level);
        let t = (self.width * self.width * u * u + v.max(0.0)).sqrt();
        let terms = match outcome {
            Outcome::First => interval_terms(m, lo * u, hi * u, t),
            Outcome::Second => interval_terms(-m, lo * u, hi * u, t).reflected(),
            Outcome::Tie => return None,
        };
        Some(Average {
            log_z: terms.log_p,
            d1: terms.g,
            d2: -terms.w,
        })
    }

    /// The information about the side *and* the level (eight outcomes), by quadrature.
    fn information_gain(&self, dmu: f64, g: f64, u: f64) -> f64 {
        let g = g.max(0.0);
        if g <= 1e-300 {
            return 0.0;
        }
        let sd = g.sqrt();
        let mut mean_p = [0.0; 8];
        let mut cond = 0.0;
        self.quadrature(dmu, sd, u, |t, wt| {
            let z = (dmu + sd * t) / u;
            let mut entropy = 0.0;
            for (k, p) in self.outcome_probabilities(z).into_iter().enumerate() {
                mean_p[k] += wt * p;
                if p > 0.0 {
                    entropy -= p * p.ln();
                }
            }
            cond += wt * entropy;
        });
        information_bits(&mean_p, cond)
    }

    /// `-sum P_o d2_o` over the eight outcomes (side and level).
    fn answer_precision(&self, dmu: f64, g: f64, u: f64) -> f64 {
        let g = g.max(0.0);
        let mut rho = 0.0;
        for level in 0..4 {
            for o in [Outcome::First, Outcome::Second] {
                if let Some(a) = self.level_average(o, level, dmu, g, u) {
                    rho -= a.log_z.exp() * a.d2;
                }
            }
        }
        rho.max(0.0)
    }
}

impl Graded {
    /// The probabilities of the eight outcomes at `z` (`a` at levels 0..3, then `b`).
    fn outcome_probabilities(&self, z: f64) -> [f64; 8] {
        let mut p = [0.0; 8];
        for level in 0..4 {
            p[level] = self.first_terms(level, z).log_p.exp();
            p[4 + level] = self.first_terms(level, -z).log_p.exp();
        }
        p
    }

    /// Gauss-Legendre over `t` (the gap `dmu + sd t`) with breaks where the gap crosses
    /// a cut or zero, and a few noise widths on either side.
    fn quadrature(&self, dmu: f64, sd: f64, u: f64, h: impl FnMut(f64, f64)) {
        let mut breaks = vec![-10.0, 10.0];
        let edges = [0.0, self.cuts[2], self.cuts[1], self.cuts[0]];
        for e in edges {
            for side in [-1.0, 1.0] {
                for k in [-3.0, 0.0, 3.0] {
                    let t = ((side * e + k * self.width) * u - dmu) / sd;
                    if t.abs() < 10.0 {
                        breaks.push(t);
                    }
                }
            }
        }
        standard_normal_quadrature(breaks, h);
    }
}

/// A likelihood chosen at run time (bindings, model files); see the [module docs](self).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize))]
#[cfg_attr(feature = "serde", serde(tag = "kind", rename_all = "snake_case"))]
pub enum AnyLikelihood {
    /// [`Probit`], the paper's and the default.
    #[default]
    Probit,
    /// [`Logistic`] (Bradley-Terry).
    Logistic,
    /// [`OrderedProbit`] (ties).
    OrderedProbit(OrderedProbit),
    /// [`Graded`] (the level as the size of the gap).
    Graded(Graded),
}

impl AnyLikelihood {
    /// The likelihood called `name` (`"probit"`, `"logistic"`, `"bradley_terry"`,
    /// `"ordered_probit"` or `"ties"`); `tie_band` sets the [`OrderedProbit`] band
    /// (default [`DEFAULT_TIE_BAND`]) and is an error for the others.
    pub fn from_name(name: &str, tie_band: Option<f64>) -> Result<Self> {
        let no_band = |l: Self| match tie_band {
            None => Ok(l),
            Some(_) => Err(UuplError::InvalidParameter {
                name: "tie_band",
                reason: format!("the {name} likelihood has no tie band"),
            }),
        };
        match name {
            "probit" => no_band(Self::Probit),
            "logistic" | "bradley_terry" => no_band(Self::Logistic),
            "ordered_probit" | "ties" => Ok(Self::OrderedProbit(OrderedProbit::new(
                tie_band.unwrap_or(DEFAULT_TIE_BAND),
            )?)),
            "graded" => no_band(Self::Graded(Graded::default())),
            _ => Err(UuplError::InvalidParameter {
                name: "likelihood",
                reason: format!(
                    "unknown likelihood {name:?}; expected one of \"probit\", \"logistic\", \
                     \"ordered_probit\", \"graded\""
                ),
            }),
        }
    }

    /// One of each kind with its default parameters (what the tests run on).
    #[must_use]
    pub fn all_defaults() -> Vec<Self> {
        vec![
            Self::Probit,
            Self::Logistic,
            Self::OrderedProbit(OrderedProbit::default()),
            Self::Graded(Graded::default()),
        ]
    }

    /// The likelihood the acquisition scores candidate pairs with: itself, except the
    /// ordered probit and the graded likelihood, whose queries are scored by the probit's
    /// information about the preference's *direction* (at the acquisition scale: `u_1`,
    /// 1 prior standard deviation with a graded model's unit levels).
    ///
    /// Why: a tie band is sharp (a few noise sd wide at small `u`), and the three-outcome
    /// information gain rewards pairs whose gap sits on the band's edge, where "tie" and
    /// "win" are equally likely, whatever the function looks like elsewhere. Measured
    /// with a person who says "no preference" below 4% of the range (`examples/ties.rs`,
    /// 4 trials): the three-outcome gain gave tabletop r 0.83, 47% of the answers ties,
    /// against 0.97 with the direction's gain. The three-outcome gain stays available as
    /// [`Likelihood::information_gain`].
    ///
    /// The graded likelihood's eight outcomes (side and level) fail the same way: their
    /// information is largest where the gap sits on a level's cut. Measured with
    /// `uupl.sim.run_trials("tabletop", "uupl-graded", 6)`: r 0.842 with the eight-outcome
    /// answer precision, 0.944 with the direction's at `u_1 = 1`, and 0.861 / 0.878 at
    /// the sharper scales 0.1 / 0.3 (thermal 0.9944, 0.9971, 0.9902, 0.9974).
    #[must_use]
    pub fn for_queries(&self) -> Self {
        match self {
            Self::OrderedProbit(_) | Self::Graded(_) => Self::Probit,
            other => *other,
        }
    }

    /// The tie band, for the likelihoods that have one.
    #[must_use]
    pub fn tie_band(&self) -> Option<f64> {
        match self {
            Self::OrderedProbit(o) => Some(o.band()),
            _ => None,
        }
    }

    fn inner(&self) -> &dyn Likelihood {
        match self {
            Self::Probit => &Probit,
            Self::Logistic => &Logistic,
            Self::OrderedProbit(o) => o,
            Self::Graded(g) => g,
        }
    }
}

impl Likelihood for AnyLikelihood {
    fn name(&self) -> &'static str {
        self.inner().name()
    }
    fn allows_ties(&self) -> bool {
        self.inner().allows_ties()
    }
    fn fixes_scale(&self) -> bool {
        self.inner().fixes_scale()
    }
    // the solver's inner loop: static dispatch, so the probit's terms inline
    fn win(&self, z: f64) -> Terms {
        match self {
            Self::Probit => Probit.win(z),
            Self::Logistic => Logistic.win(z),
            Self::OrderedProbit(o) => o.win(z),
            Self::Graded(g) => g.win(z),
        }
    }
    fn log_prob(&self, outcome: Outcome, z: f64) -> Option<f64> {
        match self {
            Self::Probit => Probit.log_prob(outcome, z),
            Self::Logistic => Logistic.log_prob(outcome, z),
            Self::OrderedProbit(o) => o.log_prob(outcome, z),
            Self::Graded(g) => g.log_prob(outcome, z),
        }
    }
    fn tie(&self, z: f64) -> Option<Terms> {
        match self {
            Self::Probit => Probit.tie(z),
            Self::Logistic => Logistic.tie(z),
            Self::OrderedProbit(o) => o.tie(z),
            Self::Graded(g) => g.tie(z),
        }
    }
    fn average(&self, outcome: Outcome, m: f64, v: f64, u: f64) -> Option<Average> {
        match self {
            Self::Probit => Probit.average(outcome, m, v, u),
            Self::Logistic => Logistic.average(outcome, m, v, u),
            Self::OrderedProbit(o) => o.average(outcome, m, v, u),
            Self::Graded(g) => g.average(outcome, m, v, u),
        }
    }
    // Newton's and the line searches' inner loop: static dispatch as for `win`, so the
    // probit's terms still inline; only level-aware likelihoods need an arm here
    fn level_terms(&self, outcome: Outcome, level: usize, z: f64) -> Option<Terms> {
        match self {
            Self::Graded(g) => g.level_terms(outcome, level, z),
            _ => self.terms(outcome, z),
        }
    }
    fn level_log_prob(&self, outcome: Outcome, level: usize, z: f64) -> Option<f64> {
        match self {
            Self::Graded(g) => g.level_log_prob(outcome, level, z),
            _ => self.log_prob(outcome, z),
        }
    }
    fn level_average(
        &self,
        outcome: Outcome,
        level: usize,
        m: f64,
        v: f64,
        u: f64,
    ) -> Option<Average> {
        match self {
            Self::Graded(g) => g.level_average(outcome, level, m, v, u),
            _ => self.average(outcome, m, v, u),
        }
    }
    fn information_gain(&self, dmu: f64, g: f64, u: f64) -> f64 {
        self.inner().information_gain(dmu, g, u)
    }
    fn answer_precision(&self, dmu: f64, g: f64, u: f64) -> f64 {
        self.inner().answer_precision(dmu, g, u)
    }
}

/// Gauss-Legendre nodes and weights on `[-1, 1]` (Newton on the three-term recurrence).
fn legendre_rule() -> &'static [(f64, f64)] {
    const N: usize = 24;
    static RULE: OnceLock<Vec<(f64, f64)>> = OnceLock::new();
    RULE.get_or_init(|| {
        (0..N)
            .map(|i| {
                let mut x = (PI * (i as f64 + 0.75) / (N as f64 + 0.5)).cos();
                let mut dp = 1.0;
                for _ in 0..100 {
                    let (mut p0, mut p1) = (1.0, x);
                    for k in 2..=N {
                        let kf = k as f64;
                        let p2 = ((2.0 * kf - 1.0) * x * p1 - (kf - 1.0) * p0) / kf;
                        p0 = p1;
                        p1 = p2;
                    }
                    dp = N as f64 * (x * p1 - p0) / (x * x - 1.0);
                    let dx = p1 / dp;
                    x -= dx;
                    if dx.abs() < 1e-16 {
                        break;
                    }
                }
                (x, 2.0 / ((1.0 - x * x) * dp * dp))
            })
            .collect()
    })
}

/// `sum w_i h(t_i) phi(t_i)` over `t` in `[-10, 10]` (standard normal units): composite
/// Gauss-Legendre with breaks where the standardised gap `z = (m + sqrt(v) t) / u` crosses
/// the points where a likelihood changes fastest, so a sharp likelihood under a wide
/// Gaussian (or the reverse) is resolved.
fn gaussian_quadrature(m: f64, v: f64, u: f64, h: impl FnMut(f64, f64)) {
    const Z_BREAKS: [f64; 9] = [-30.0, -10.0, -4.0, -1.5, 0.0, 1.5, 4.0, 10.0, 30.0];
    let sd = v.sqrt();
    let mut breaks = vec![-10.0, 10.0];
    if sd > 0.0 {
        breaks.extend(
            Z_BREAKS
                .iter()
                .map(|zb| (zb * u - m) / sd)
                .filter(|t| t.abs() < 10.0),
        );
    }
    standard_normal_quadrature(breaks, h);
}

/// Gauss-Legendre of `E[h(t)]`, `t ~ N(0, 1)`, on `[-10, 10]` split at `breaks` (each
/// inside, unsorted): `h(t, weight)` is called at every node.
fn standard_normal_quadrature(mut breaks: Vec<f64>, mut h: impl FnMut(f64, f64)) {
    breaks.sort_by(f64::total_cmp);
    for w in breaks.windows(2) {
        let (lo, hi) = (w[0], w[1]);
        if hi - lo < 1e-12 {
            continue;
        }
        let (mid, half) = (0.5 * (lo + hi), 0.5 * (hi - lo));
        for &(x, wt) in legendre_rule() {
            let t = mid + half * x;
            h(t, half * wt * (-0.5 * t * t - LN_SQRT_2PI).exp());
        }
    }
}

/// [`Likelihood::average`] by quadrature over `y ~ N(m, v)`: `Z`, `dZ/dm = E[p t] / sd`
/// and `d^2 Z / dm^2 = E[p (t^2 - 1)] / v`; for `v = 0` the likelihood itself at `m / u`.
pub fn numerical_average<L: Likelihood + ?Sized>(
    lik: &L,
    outcome: Outcome,
    m: f64,
    v: f64,
    u: f64,
) -> Option<Average> {
    let v = v.max(0.0);
    if v <= 1e-300 {
        let t = lik.terms(outcome, m / u)?;
        return Some(Average {
            log_z: t.log_p,
            d1: t.g / u,
            d2: -t.w / (u * u),
        });
    }
    lik.terms(outcome, 0.0)?;
    let sd = v.sqrt();
    let (mut z0, mut z1, mut z2) = (0.0, 0.0, 0.0);
    gaussian_quadrature(m, v, u, |t, w| {
        if let Some(terms) = lik.terms(outcome, (m + sd * t) / u) {
            let p = w * terms.log_p.exp();
            z0 += p;
            z1 += p * t;
            z2 += p * (t * t - 1.0);
        }
    });
    let d1 = z1 / (z0 * sd);
    Some(Average {
        log_z: z0.ln(),
        d1,
        d2: z2 / (z0 * v) - d1 * d1,
    })
}

/// [`Likelihood::information_gain`] by quadrature: `H(E p) - E H(p)` in bits.
pub fn numerical_information_gain<L: Likelihood + ?Sized>(
    lik: &L,
    dmu: f64,
    g: f64,
    u: f64,
) -> f64 {
    let g = g.max(0.0);
    if g <= 1e-300 {
        return 0.0;
    }
    let outcomes = lik.outcomes();
    let mut mean_p = vec![0.0; outcomes.len()];
    let mut cond = 0.0;
    let sd = g.sqrt();
    gaussian_quadrature(dmu, g, u, |t, w| {
        let z = (dmu + sd * t) / u;
        // each outcome's log-probability once per node, for both entropies
        let mut entropy = 0.0;
        for (k, &o) in outcomes.iter().enumerate() {
            if let Some(log_p) = lik.log_prob(o, z) {
                let p = log_p.exp();
                mean_p[k] += w * p;
                if p > 0.0 {
                    entropy -= p * log_p;
                }
            }
        }
        cond += w * entropy;
    });
    information_bits(&mean_p, cond)
}

/// `H(mean p) - E H(p)` in bits from the (unnormalised) quadrature sums of the outcome
/// probabilities and of the conditional entropy.
fn information_bits(mean_p: &[f64], cond: f64) -> f64 {
    let total: f64 = mean_p.iter().sum();
    let marginal: f64 = mean_p
        .iter()
        .map(|&p| p / total)
        .filter(|&p| p > 0.0)
        .map(|p| -p * p.ln())
        .sum();
    ((marginal - cond / total) / LN_2).max(0.0)
}

/// Answers about one unordered pair of unique points, counted by level and outcome.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct PairAnswers {
    /// The smaller point index.
    pub lo: usize,
    /// The larger point index.
    pub hi: usize,
    /// `counts[l][0]`: answers at level `l + 1` won by `lo`; `[1]`: won by `hi`;
    /// `[2]`: no preference.
    pub counts: [[u64; 3]; 4],
}

/// `ln p`, `g = d ln p / dy`, `w = -d^2 ln p / dy^2` of a pair at gap `y`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PairTerms {
    pub log_p: f64,
    pub g: f64,
    pub w: f64,
}

/// The outcome of the count column `k` of [`PairAnswers::counts`].
const COLUMNS: [Outcome; 3] = [Outcome::First, Outcome::Second, Outcome::Tie];

impl PairAnswers {
    /// No answers yet about `(a, b)` (either order).
    pub fn new(a: usize, b: usize) -> Self {
        Self {
            lo: a.min(b),
            hi: a.max(b),
            counts: [[0; 3]; 4],
        }
    }

    /// Counts one answer at level index `level`: `winner` (one of the pair's points) was
    /// preferred, or (`tie`) neither was.
    pub fn record(&mut self, winner: usize, level: usize, tie: bool) {
        let column = if tie {
            2
        } else {
            usize::from(winner != self.lo)
        };
        self.counts[level][column] += 1;
    }

    /// `(count, level index, outcome seen from lo)` of every non-empty cell.
    pub fn cells(&self) -> impl Iterator<Item = (u64, usize, Outcome)> + '_ {
        self.counts.iter().enumerate().flat_map(|(l, row)| {
            row.iter()
                .zip(COLUMNS)
                .filter(|(n, _)| **n > 0)
                .map(move |(&n, o)| (n, l, o))
        })
    }

    /// The terms at gap `y` with scales `u`.
    pub fn terms<L: Likelihood + ?Sized>(&self, lik: &L, y: f64, u: &[f64; 4]) -> PairTerms {
        let mut t = PairTerms {
            log_p: 0.0,
            g: 0.0,
            w: 0.0,
        };
        for (n, l, o) in self.cells() {
            let Some(a) = lik.level_terms(o, l, y / u[l]) else {
                continue;
            };
            let n = n as f64;
            t.log_p += n * a.log_p;
            t.g += n * a.g / u[l];
            t.w += n * a.w / (u[l] * u[l]);
        }
        t
    }

    /// `ln p` alone at gap `y`.
    pub fn log_p<L: Likelihood + ?Sized>(&self, lik: &L, y: f64, u: &[f64; 4]) -> f64 {
        self.cells()
            .filter_map(|(n, l, o)| lik.level_log_prob(o, l, y / u[l]).map(|v| n as f64 * v))
            .sum()
    }

    /// `dw / dy`, the third derivative of `-ln p` (for the evidence gradient).
    pub fn curvature_slope<L: Likelihood + ?Sized>(&self, lik: &L, y: f64, u: &[f64; 4]) -> f64 {
        self.cells()
            .filter_map(|(n, l, o)| {
                lik.level_terms(o, l, y / u[l])
                    .map(|a| n as f64 * a.w_slope / (u[l] * u[l] * u[l]))
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * (1.0 + a.abs().max(b.abs()))
    }

    #[test]
    fn pair_terms_are_the_sum_of_single_answers_and_match_finite_differences() {
        let u = [0.3, 0.05, 1.7, 1e-3];
        for lik in AnyLikelihood::all_defaults() {
            let mut p = PairAnswers::new(4, 2);
            assert_eq!((p.lo, p.hi), (2, 4));
            let mut answers = vec![(4, 0, false), (2, 0, false), (2, 1, false), (2, 1, false)];
            answers.extend([(4, 2, false), (4, 3, false), (2, 3, false)]);
            if lik.allows_ties() {
                answers.extend([(2, 0, true), (4, 2, true), (2, 2, true)]);
            }
            for &(w, l, tie) in &answers {
                p.record(w, l, tie);
            }
            assert_eq!(p.counts.iter().flatten().sum::<u64>(), answers.len() as u64);
            for y in [-0.8, -1e-3, 0.0, 2e-4, 0.4, 3.0] {
                let t = p.terms(&lik, y, &u);
                let (mut lp, mut g, mut w) = (0.0, 0.0, 0.0);
                for &(win, l, tie) in &answers {
                    let o = match (tie, win == 2) {
                        (true, _) => Outcome::Tie,
                        (false, true) => Outcome::First,
                        (false, false) => Outcome::Second,
                    };
                    let a = lik.level_terms(o, l, y / u[l]).unwrap();
                    lp += a.log_p;
                    g += a.g / u[l];
                    w += a.w / (u[l] * u[l]);
                }
                assert!(close(t.log_p, lp, 1e-12), "{}: {y}", lik.name());
                assert!(close(t.g, g, 1e-12) && close(t.w, w, 1e-12));
                let h = 1e-7;
                let (tp, tm) = (p.terms(&lik, y + h, &u), p.terms(&lik, y - h, &u));
                assert!(close((tp.log_p - tm.log_p) / (2.0 * h), t.g, 1e-5));
                assert!(close(-(tp.g - tm.g) / (2.0 * h), t.w, 1e-5));
                let s = p.curvature_slope(&lik, y, &u);
                let noise = 10.0 * f64::EPSILON * t.w / h;
                let fd_s = (tp.w - tm.w) / (2.0 * h);
                assert!(
                    (fd_s - s).abs() <= 1e-4 * (1.0 + s.abs()) + noise,
                    "{} {y}: {fd_s} {s}",
                    lik.name()
                );
            }
        }
    }

    /// Every outcome of every likelihood: derivatives against central differences, far
    /// into both tails, and the curvature never negative.
    #[test]
    fn outcome_derivatives_match_finite_differences_into_the_tails() {
        let mut liks = AnyLikelihood::all_defaults();
        liks.push(AnyLikelihood::OrderedProbit(
            OrderedProbit::new(0.03).unwrap(),
        ));
        liks.push(AnyLikelihood::OrderedProbit(
            OrderedProbit::new(4.0).unwrap(),
        ));
        for lik in liks {
            for &o in lik.outcomes() {
                for z in [
                    -45.0, -12.0, -3.0, -0.7, -0.1, 0.0, 0.02, 0.49, 0.5, 0.51, 1.3, 6.0, 45.0,
                ] {
                    let t = lik.terms(o, z).unwrap();
                    assert!(
                        t.log_p.is_finite() && t.log_p <= 1e-15,
                        "{} {o:?} {z}",
                        lik.name()
                    );
                    assert!(t.w >= 0.0, "{} {o:?} {z}: w = {}", lik.name(), t.w);
                    let h = 1e-5 * (1.0 + z.abs());
                    let (p, m) = (lik.terms(o, z + h).unwrap(), lik.terms(o, z - h).unwrap());
                    let fd_g = (p.log_p - m.log_p) / (2.0 * h);
                    let fd_w = -(p.g - m.g) / (2.0 * h);
                    let fd_s = (p.w - m.w) / (2.0 * h);
                    let tol = |x: f64| 1e-5 * (1.0 + x.abs()) + 1e-9 * (1.0 + t.log_p.abs()) / h;
                    assert!(
                        (fd_g - t.g).abs() <= tol(t.g),
                        "{} {o:?} {z}: g {fd_g} {}",
                        lik.name(),
                        t.g
                    );
                    assert!(
                        (fd_w - t.w).abs() <= tol(t.w),
                        "{} {o:?} {z}: w {fd_w} {}",
                        lik.name(),
                        t.w
                    );
                    assert!(
                        (fd_s - t.w_slope).abs() <= 1e-4 * (1.0 + t.w_slope.abs()) + 1e-9 * t.w / h,
                        "{} {o:?} {z}: w' {fd_s} {}",
                        lik.name(),
                        t.w_slope
                    );
                }
            }
        }
    }

    #[test]
    fn outcome_probabilities_sum_to_one_and_match_textbook_forms() {
        let op = OrderedProbit::new(0.8).unwrap();
        for z in [-7.0, -0.8, -0.3, 0.0, 0.5, 0.8, 2.5, 9.0] {
            for lik in AnyLikelihood::all_defaults() {
                let total: f64 = lik
                    .outcomes()
                    .iter()
                    .map(|&o| lik.terms(o, z).unwrap().log_p.exp())
                    .sum();
                assert!((total - 1.0).abs() < 1e-12, "{} {z}: {total}", lik.name());
            }
            let tie = op.tie(z).unwrap().log_p.exp();
            let direct = normal::cdf(0.8 - z) - normal::cdf(-0.8 - z);
            assert!((tie - direct).abs() < 1e-14, "{z}");
            let logistic = Logistic.win(z).log_p.exp();
            assert!((logistic - 1.0 / (1.0 + (-LOGISTIC_SCALE * z).exp())).abs() < 1e-14);
        }
        // far out, the tie's log keeps its relative precision (no cancellation to 0)
        let t = op.tie(40.0).unwrap();
        let lower = normal::log_cdf(0.8 - 40.0);
        assert!(
            t.log_p <= lower && t.log_p > lower - 1e-12,
            "{} {lower}",
            t.log_p
        );
        // the logistic has unit noise variance: its curvature at 0 is c^2 / 4
        assert!((Logistic.win(0.0).w - LOGISTIC_SCALE * LOGISTIC_SCALE / 4.0).abs() < 1e-15);
        // a vanishing band is the probit
        let thin = OrderedProbit::new(0.01).unwrap().win(0.7);
        assert!((thin.log_p - Probit.win(0.7).log_p).abs() < 0.01);
    }

    /// The closed-form averages (probit family) against the quadrature default, which
    /// shares no formula with them, and the quadrature against Monte Carlo for the
    /// logistic.
    #[test]
    fn gaussian_averages_agree_with_quadrature_and_monte_carlo() {
        let liks = [
            AnyLikelihood::Probit,
            AnyLikelihood::OrderedProbit(OrderedProbit::new(0.6).unwrap()),
        ];
        for lik in liks {
            for &(m, v, u) in &[
                (0.3, 1.0, 0.5),
                (-2.0, 0.2, 0.1),
                (4.0, 9.0, 0.01),
                (0.0, 1e-4, 1.0),
                (-6.0, 1.0, 0.3),
            ] {
                for &o in lik.outcomes() {
                    let exact = lik.average(o, m, v, u).unwrap();
                    let num = numerical_average(&lik, o, m, v, u).unwrap();
                    assert!(
                        close(exact.log_z, num.log_z, 1e-7),
                        "{} {o:?} {m} {v} {u}: {exact:?} {num:?}",
                        lik.name()
                    );
                    assert!(
                        close(exact.d1, num.d1, 1e-6),
                        "{} {o:?} {m} {v} {u}: {exact:?} {num:?}",
                        lik.name()
                    );
                    assert!(
                        close(exact.d2, num.d2, 1e-5),
                        "{} {o:?} {m} {v} {u}: {exact:?} {num:?}",
                        lik.name()
                    );
                }
            }
        }
        // logistic against Monte Carlo with a fixed stream of normal draws
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let n = 200_000;
        let draws: Vec<f64> = (0..n).map(|_| normal::sample(&mut rng)).collect();
        for &(m, v, u) in &[(0.5, 1.0, 0.7), (-1.0, 4.0, 0.2)] {
            let a = Logistic.average(Outcome::First, m, v, u).unwrap();
            let (mut z0, mut z1) = (0.0, 0.0);
            for &t in &draws {
                let p = Logistic.win((m + v.sqrt() * t) / u).log_p.exp();
                z0 += p;
                z1 += p * t;
            }
            let (z0, z1) = (z0 / n as f64, z1 / n as f64);
            assert!(
                (a.log_z.exp() - z0).abs() < 4e-3,
                "{m} {v}: {} {z0}",
                a.log_z.exp()
            );
            assert!((a.d1 - z1 / (z0 * v.sqrt())).abs() < 2e-2);
        }
    }

    /// Information gain: the quadrature form is the exact mutual information (checked
    /// against Monte Carlo), vanishes without variance, is symmetric in the gap's sign
    /// and never exceeds the entropy of the outcomes.
    #[test]
    fn information_gain_properties() {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let draws: Vec<f64> = (0..100_000).map(|_| normal::sample(&mut rng)).collect();
        for lik in AnyLikelihood::all_defaults() {
            let k = lik.outcomes().len();
            for &(m, g, u) in &[(0.0, 1.0, 0.3), (0.7, 2.0, 1.0), (-0.2, 0.05, 0.2)] {
                let ig = numerical_information_gain(&lik, m, g, u);
                assert!(ig > 0.0 && ig <= (k as f64).log2() + 1e-12);
                let mirror = numerical_information_gain(&lik, -m, g, u);
                assert!((ig - mirror).abs() < 1e-9, "{}: {ig} {mirror}", lik.name());
                // Monte Carlo over y of the same two entropies
                let mut mean = vec![0.0; k];
                let mut cond = 0.0;
                for &t in &draws {
                    let z = (m + g.sqrt() * t) / u;
                    for (i, &o) in lik.outcomes().iter().enumerate() {
                        let p = lik.terms(o, z).unwrap().log_p.exp();
                        mean[i] += p / draws.len() as f64;
                        if p > 0.0 {
                            cond -= p * p.log2() / draws.len() as f64;
                        }
                    }
                }
                let marginal: f64 = mean
                    .iter()
                    .filter(|&&p| p > 0.0)
                    .map(|p| -p * p.log2())
                    .sum();
                assert!(
                    (ig - (marginal - cond)).abs() < 1e-2,
                    "{} {m} {g} {u}: {ig} vs {}",
                    lik.name(),
                    marginal - cond
                );
            }
            assert_eq!(numerical_information_gain(&lik, 0.4, 0.0, 0.5), 0.0);
        }
    }

    #[test]
    fn answer_precision_matches_the_probit_closed_form() {
        let generic = |lik: &dyn Likelihood, m: f64, g: f64, u: f64| {
            lik.outcomes()
                .iter()
                .map(|&o| {
                    let a = lik.average(o, m, g, u).unwrap();
                    -a.log_z.exp() * a.d2
                })
                .sum::<f64>()
        };
        for &(m, g, u) in &[(0.0, 1.0, 0.3), (1.5, 0.4, 0.8), (-3.0, 2.0, 0.05)] {
            let closed = Probit.answer_precision(m, g, u);
            assert!(close(closed, generic(&Probit, m, g, u), 1e-12));
            // more outcomes tell more: ties add information at a small gap
            let tie = OrderedProbit::default().answer_precision(0.0, g, u);
            assert!(tie > 0.0 && tie.is_finite());
        }
    }

    #[test]
    fn names_parse_and_bad_bands_are_named() {
        assert_eq!(
            AnyLikelihood::from_name("probit", None).unwrap(),
            AnyLikelihood::Probit
        );
        assert_eq!(
            AnyLikelihood::from_name("bradley_terry", None).unwrap(),
            AnyLikelihood::Logistic
        );
        let t = AnyLikelihood::from_name("ties", Some(1.5)).unwrap();
        assert_eq!(t.tie_band(), Some(1.5));
        assert!(t.allows_ties());
        for (name, band) in [
            ("probit", Some(0.5)),
            ("nope", None),
            ("ties", Some(0.0)),
            ("ties", Some(f64::NAN)),
            ("ties", Some(11.0)),
        ] {
            let e = AnyLikelihood::from_name(name, band)
                .unwrap_err()
                .to_string();
            assert!(e.contains("tie_band") || e.contains("likelihood"), "{e}");
        }
        for lik in AnyLikelihood::all_defaults() {
            assert_eq!(
                AnyLikelihood::from_name(lik.name(), lik.tie_band()).unwrap(),
                lik
            );
        }
    }
}
