//! [`Graded`]: the level read as the size of the gap, against fixed cuts.

use super::base::{Average, Likelihood, Outcome, Terms};
use super::ordered_probit::tie_terms;
use super::probit::{probit_average, probit_terms};
use super::quadrature::{information_bits, standard_normal_quadrature};
use crate::error::{Result, UuplError};
use crate::levels::Level;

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

    fn level_terms(&self, outcome: Outcome, level: Level, z: f64) -> Option<Terms> {
        let level = level.index();
        match outcome {
            Outcome::First => Some(self.first_terms(level, z)),
            Outcome::Second => Some(self.first_terms(level, -z).reflected()),
            Outcome::Tie => None,
        }
    }

    fn level_log_prob(&self, outcome: Outcome, level: Level, z: f64) -> Option<f64> {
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
        level: Level,
        m: f64,
        v: f64,
        u: f64,
    ) -> Option<Average> {
        // E over y ~ N(m, v) of the interval [lo u, hi u) of y read with noise w u: the
        // same interval of m read with noise t = sqrt(w^2 u^2 + v)
        let (lo, hi) = self.interval(level.index());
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
        for level in Level::ALL {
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
