//! The fit's objective `-(ln Z + ln p)` on a working copy of the model, in the coordinates
//! L-BFGS runs in, and one L-BFGS run from a start.

use std::cell::RefCell;

use argmin::core::{CostFunction, Executor, Gradient, State, TerminationReason};
use argmin::solver::linesearch::MoreThuenteLineSearch;
use argmin::solver::quasinewton::LBFGS;

use crate::error::{Result, UuplError};
use crate::hyperparameters::*;
use crate::kernel::Kernel;
use crate::model::PreferenceModel;

/// L-BFGS stops when the gradient norm of the objective (nats per unit of `ln l`) is
/// below this: a step of 0.01 in `ln l` then changes the objective by about 1e-5 nats.
pub(super) const GRADIENT_TOLERANCE: f64 = 1e-3;

/// ... or when an iteration changes the objective by less than this (nats), far below
/// any difference the data can tell between lengthscales. Against 1e-7 it saves 4 of 31
/// evaluations on the N = 200 6-D bench and moves its fitted lengthscales by at most
/// 3e-4 (relative).
pub(super) const COST_TOLERANCE: f64 = 1e-4;

/// Weight of the quadratic penalty outside [`LOG_RANGE`] (per squared log unit).
pub(super) const PENALTY: f64 = 1e3;

/// `(theta, cost, gradient)` of one evaluation.
pub(super) type Evaluation = (Vec<f64>, f64, Vec<f64>);

/// The objective `-(ln Z + ln p)` on a working copy of the model, over `theta`: the
/// log-lengthscales, then (when the answer noise is fitted) `s = sigma / sd`, the noise in
/// prior standard deviations (the evidence is even in `s`, so its sign does not matter),
/// then (when the variance is fitted) `ln v`, then the kernel's
/// [`shape_parameters`](Kernel::shape_parameters) (the mixed kernel's `logit w`, under a
/// normal prior of scale [`MIX_PRIOR_SCALE`](crate::kernel::MIX_PRIOR_SCALE)).
pub(super) struct Objective<K: Kernel> {
    pub(super) model: RefCell<PreferenceModel<K>>,
    pub(super) base: K,
    /// `ln` of the unit-cube widths, one per lengthscale parameter.
    pub(super) log_widths: Vec<f64>,
    pub(super) dim: usize,
    pub(super) prior: Option<LengthscalePrior>,
    /// The prior of the answer noise when it is fitted.
    pub(super) noise: Option<NoisePrior>,
    /// The prior of the kernel's variance when it is fitted.
    pub(super) variance: Option<VariancePrior>,
    /// The kernel's prior standard deviation (the unit of `s`).
    pub(super) sd: f64,
    /// The number of the kernel's shape parameters (the last entries of `theta`).
    pub(super) shape: usize,
    pub(super) approximation: EvidenceApproximation,
    /// EP site parameters of the last evaluation (warm start of the next).
    pub(super) sites: RefCell<Vec<(f64, f64)>>,
    pub(super) evaluations: RefCell<usize>,
    /// The last evaluation.
    pub(super) last: RefCell<Option<Evaluation>>,
    /// The best evaluation so far: `theta`, its cost and its `ln Z`.
    pub(super) best: RefCell<Option<(Vec<f64>, f64, f64)>>,
}

impl<K: Kernel> Objective<K> {
    /// The objective on a working copy of `model`, around its current kernel.
    pub(super) fn new(model: &PreferenceModel<K>, opts: &HyperparameterOptions) -> Self {
        let base = model.kernel().clone();
        let (log_widths, dim) = log_widths(model);
        let sd = base.variance().sqrt();
        let shape = base.shape_parameters().len();
        Objective {
            model: RefCell::new(model.clone()),
            base,
            log_widths,
            dim,
            prior: opts.prior,
            noise: opts.noise_prior_for(model.answer_facts()),
            variance: opts.variance.prior_for(model.answer_facts()),
            sd,
            shape,
            approximation: opts.approximation,
            sites: RefCell::new(Vec::new()),
            evaluations: RefCell::new(0),
            last: RefCell::new(None),
            best: RefCell::new(None),
        }
    }

    /// The number of lengthscale parameters (the rest of `theta` is the noise).
    pub(super) fn lengthscales(&self) -> usize {
        self.log_widths.len()
    }

    /// The index of `ln v` in `theta`, when the variance is fitted.
    pub(super) fn variance_index(&self) -> Option<usize> {
        self.variance
            .map(|_| self.lengthscales() + usize::from(self.noise.is_some()))
    }

    /// The index of the first shape parameter in `theta`.
    pub(super) fn shape_index(&self) -> usize {
        self.lengthscales()
            + usize::from(self.noise.is_some())
            + usize::from(self.variance.is_some())
    }

    /// The kernel at (clamped) `theta`.
    pub(super) fn kernel_at(&self, clamped: &[f64]) -> Result<K> {
        let kernel = self
            .base
            .with_log_lengthscales(&clamped[..self.lengthscales()])?;
        let kernel = match self.variance_index() {
            Some(i) => kernel.with_signal_variance(clamped[i].exp())?,
            None => kernel,
        };
        if self.shape == 0 {
            return Ok(kernel);
        }
        let i = self.shape_index();
        kernel.with_shape_parameters(&clamped[i..i + self.shape])
    }

    /// `ln p` of the shape parameters `t` and its gradient.
    pub(super) fn shape_log_prior(t: f64) -> (f64, f64) {
        let s2 = crate::kernel::MIX_PRIOR_SCALE * crate::kernel::MIX_PRIOR_SCALE;
        (-0.5 * t * t / s2, -t / s2)
    }

    /// The fitted answer noise `sigma` at `theta` (the model's own when not fitted).
    pub(super) fn sigma(&self, theta: &[f64]) -> Option<f64> {
        self.noise
            .map(|_| theta[self.lengthscales()].abs().min(NOISE_MAX) * self.sd)
    }

    /// `theta` with its unit-cube values moved into [`LOG_RANGE`] and its noise within
    /// [`NOISE_MAX`].
    pub(super) fn clamped(&self, theta: &[f64]) -> Vec<f64> {
        let n = self.lengthscales();
        let mut out: Vec<f64> = theta[..n]
            .iter()
            .zip(self.unit(theta))
            .map(|(t, u)| t - u + u.clamp(LOG_RANGE.0, LOG_RANGE.1))
            .collect();
        if self.noise.is_some() {
            out.push(theta[n].clamp(-NOISE_MAX, NOISE_MAX));
        }
        if let Some(i) = self.variance_index() {
            out.push(theta[i].clamp(VARIANCE_LOG_RANGE.0, VARIANCE_LOG_RANGE.1));
        }
        let limit = ((1.0 - crate::kernel::MIX_MIN) / crate::kernel::MIX_MIN).ln();
        let i = self.shape_index();
        out.extend(
            theta[i..i + self.shape]
                .iter()
                .map(|t| t.clamp(-limit, limit)),
        );
        out
    }

    /// The unit-cube log-lengthscales of `theta`.
    pub(super) fn unit(&self, theta: &[f64]) -> Vec<f64> {
        theta
            .iter()
            .zip(&self.log_widths)
            .map(|(t, w)| t - w)
            .collect()
    }

    /// Cost and gradient at `theta` (cached for the last point).
    pub(super) fn evaluate(&self, theta: &[f64]) -> Result<(f64, Vec<f64>)> {
        if let Some((t, c, g)) = &*self.last.borrow() {
            if t.as_slice() == theta {
                return Ok((*c, g.clone()));
            }
        }
        if theta.iter().any(|t| !t.is_finite()) {
            return Err(UuplError::InvalidParameter {
                name: "log_lengthscales",
                reason: "L-BFGS produced a non-finite step".into(),
            });
        }
        // the evidence at the point clamped into range, plus a quadratic penalty outside it
        let n = self.lengthscales();
        let unit = self.unit(&theta[..n]);
        let clamped = self.clamped(theta);
        let kernel = self.kernel_at(&clamped)?;
        *self.evaluations.borrow_mut() += 1;
        let (ln_z, grad_z, noise_grad, variance_grad, shape_grad) = {
            let mut m = self.model.borrow_mut();
            if let Some(sigma) = self.sigma(&clamped) {
                m.set_answer_noise_unfitted(sigma);
            }
            let warm = self.sites.borrow().clone();
            let e = match self.approximation {
                EvidenceApproximation::Laplace => {
                    m.replace_kernel(kernel)?;
                    m.evidence_and_gradient(self.approximation, None, None)?
                }
                EvidenceApproximation::Ep => {
                    let k = m.replace_kernel_unfitted(kernel)?;
                    m.evidence_and_gradient(self.approximation, Some(&warm), Some(&k))?
                }
            };
            *self.sites.borrow_mut() = e.sites;
            (
                e.log_evidence,
                e.gradient,
                e.noise_slope,
                e.variance_slope,
                e.shape_slope,
            )
        };
        let mut value = ln_z;
        let mut grad = grad_z;
        if let Some(p) = &self.prior {
            let (lp, gp) = p.log_density(&self.unit(&clamped[..n]), self.dim);
            value += lp;
            for (g, d) in grad.iter_mut().zip(gp) {
                *g += d;
            }
        }
        for (j, u) in unit.iter().enumerate() {
            let excess = u - u.clamp(LOG_RANGE.0, LOG_RANGE.1);
            if excess != 0.0 {
                value -= PENALTY * excess * excess;
                grad[j] = -2.0 * PENALTY * excess;
            }
        }
        if let Some(prior) = &self.noise {
            // d ln Z / d s = sd sign(s) d ln Z / d sigma at sigma = |s| sd
            let s = clamped[n];
            let dz = noise_grad.unwrap_or(0.0) * self.sd * s.signum();
            value -= 0.5 * s * s / (prior.scale * prior.scale);
            let mut g = dz - s / (prior.scale * prior.scale);
            let excess = theta[n] - s;
            if excess != 0.0 {
                value -= PENALTY * excess * excess;
                g = -2.0 * PENALTY * excess;
            }
            grad.push(g);
        }
        if let (Some(prior), Some(i)) = (&self.variance, self.variance_index()) {
            let (lp, dp) = prior.log_density(clamped[i]);
            value += lp;
            let mut g = variance_grad + dp;
            let excess = theta[i] - clamped[i];
            if excess != 0.0 {
                value -= PENALTY * excess * excess;
                g = -2.0 * PENALTY * excess;
            }
            grad.push(g);
        }
        let i0 = self.shape_index();
        for (j, dz) in shape_grad.iter().enumerate().take(self.shape) {
            let i = i0 + j;
            let (lp, dp) = Self::shape_log_prior(clamped[i]);
            value += lp;
            let mut g = dz + dp;
            let excess = theta[i] - clamped[i];
            if excess != 0.0 {
                value -= PENALTY * excess * excess;
                g = -2.0 * PENALTY * excess;
            }
            grad.push(g);
        }
        let cost = -value;
        let cgrad: Vec<f64> = grad.iter().map(|g| -g).collect();
        let better = self
            .best
            .borrow()
            .as_ref()
            .is_none_or(|(_, c, _)| cost < *c);
        if better && cost.is_finite() {
            *self.best.borrow_mut() = Some((theta.to_vec(), cost, ln_z));
        }
        *self.last.borrow_mut() = Some((theta.to_vec(), cost, cgrad.clone()));
        Ok((cost, cgrad))
    }
}

/// `ln` of the unit-cube widths, one per lengthscale parameter of `model`'s kernel (their
/// mean for an isotropic kernel), and the input dimension.
pub(super) fn log_widths<K: Kernel>(model: &PreferenceModel<K>) -> (Vec<f64>, usize) {
    let widths = model.unit_widths();
    let dim = widths.len();
    let logs = if model.kernel().log_lengthscales().len() == 1 {
        vec![widths.iter().map(|w| w.ln()).sum::<f64>() / dim as f64]
    } else {
        widths.iter().map(|w| w.ln()).collect()
    };
    (logs, dim)
}

/// Whether two starts are the same point (to 1e-9 in every log-lengthscale).
pub(super) fn same_start(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-9)
}

pub(super) fn to_argmin(e: UuplError) -> argmin::core::Error {
    argmin::core::Error::msg(e.to_string())
}

/// The factor `c` of the coordinates `y = theta / c` that L-BFGS runs in: `|g0|^(-1/2)`
/// for a start whose gradient norm `|g0|` (nats per unit of the log parameters) exceeds
/// 1, else 1. L-BFGS's first step is a unit step along the gradient, which in `theta` is
/// `c^2 g0`: at most about one unit of every log parameter. Unscaled, a start at
/// gradient 75 (the variance's slope of a 200-answer graded fit) stepped 75 nats in
/// `ln variance`, and the line search spent evaluations coming back. From the second
/// step on L-BFGS scales its steps by the curvature it has seen, which a uniform factor
/// does not change.
///
/// The factor is rounded to a power of two, so that `theta -> y -> theta` is exact and
/// the start's evaluation, cached by its exact `theta`, is not repeated.
pub(super) fn first_step_scale(g0: f64) -> f64 {
    if g0.is_finite() && g0 > 1.0 {
        (-0.5 * g0.log2()).round().exp2()
    } else {
        1.0
    }
}

/// The objective in the coordinates `y = theta / scale` ([`first_step_scale`]).
pub(super) struct Scaled<'o, K: Kernel> {
    objective: &'o Objective<K>,
    scale: f64,
}

impl<K: Kernel> Scaled<'_, K> {
    pub(super) fn evaluate(&self, y: &[f64]) -> Result<(f64, Vec<f64>)> {
        let theta: Vec<f64> = y.iter().map(|v| v * self.scale).collect();
        let (c, g) = self.objective.evaluate(&theta)?;
        Ok((c, g.iter().map(|g| g * self.scale).collect()))
    }
}

impl<K: Kernel> CostFunction for Scaled<'_, K> {
    type Param = Vec<f64>;
    type Output = f64;
    fn cost(&self, y: &Vec<f64>) -> std::result::Result<f64, argmin::core::Error> {
        self.evaluate(y).map(|(c, _)| c).map_err(to_argmin)
    }
}

impl<K: Kernel> Gradient for Scaled<'_, K> {
    type Param = Vec<f64>;
    type Gradient = Vec<f64>;
    fn gradient(&self, y: &Vec<f64>) -> std::result::Result<Vec<f64>, argmin::core::Error> {
        self.evaluate(y).map(|(_, g)| g).map_err(to_argmin)
    }
}

/// The outcome of one L-BFGS run of [`fit`].
pub(super) struct StartRun {
    /// The best point the run evaluated, its cost and its `ln Z`.
    pub(super) theta: Vec<f64>,
    pub(super) cost: f64,
    pub(super) log_evidence: f64,
    pub(super) iterations: usize,
    /// Whether the run stopped on a tolerance (not its cap or a failed line search).
    pub(super) converged: bool,
}

/// One L-BFGS run of `objective` from `start`. The start's own evidence is evaluated
/// first, so that a run whose line search fails still reports the start; an error only
/// when not even the start can be evaluated.
pub(super) fn run_start<K: Kernel>(
    objective: &Objective<K>,
    start: &[f64],
    max_iterations: usize,
) -> Result<StartRun> {
    let (_, g0) = objective.evaluate(start)?;
    let g0 = g0.iter().map(|g| g * g).sum::<f64>().sqrt();
    let scale = first_step_scale(g0);
    let linesearch = MoreThuenteLineSearch::new();
    let solver = LBFGS::new(linesearch, 7)
        .with_tolerance_grad(GRADIENT_TOLERANCE * scale)
        .and_then(|s| s.with_tolerance_cost(COST_TOLERANCE))
        .map_err(|e| UuplError::InvalidParameter {
            name: "L-BFGS",
            reason: e.to_string(),
        })?;
    let scaled = Scaled { objective, scale };
    let y0: Vec<f64> = start.iter().map(|t| t / scale).collect();
    let run = Executor::new(scaled, solver)
        .configure(|s| s.param(y0).max_iters(max_iterations as u64))
        .run();
    let (iterations, converged) = run.map_or((0, false), |res| {
        (
            res.state().get_iter() as usize,
            matches!(
                res.state().get_termination_reason(),
                Some(TerminationReason::SolverConverged)
            ),
        )
    });
    let (theta, cost, log_evidence) =
        objective
            .best
            .borrow()
            .clone()
            .ok_or(UuplError::InvalidParameter {
                name: "hyperparameters",
                reason: "the start's evidence is not finite".into(),
            })?;
    Ok(StartRun {
        theta,
        cost,
        log_evidence,
        iterations,
        converged,
    })
}

/// The noise coordinate of a fit's warm start and of its restarts, when the noise is
/// fitted: the model's current noise in prior standard deviations for the warm start
/// (the prior's scale while it is 0: at `s = 0` the evidence is flat in `s`, and L-BFGS
/// would never leave it), the prior's scale for the restarts, so that a noise the warm
/// start has shrunk towards 0 can grow again when later answers contradict each other.
pub(super) fn noise_starts<K: Kernel>(
    model: &PreferenceModel<K>,
    opts: &HyperparameterOptions,
) -> (Option<f64>, Option<f64>) {
    let Some(p) = opts.noise_prior_for(model.answer_facts()) else {
        return (None, None);
    };
    let s = model.answer_noise() / model.kernel().variance().sqrt();
    (Some(if s > 0.0 { s } else { p.scale }), Some(p.scale))
}

#[cfg(test)]
mod tests {
    use super::first_step_scale;
    use super::*;
    use crate::{Level, Mixed, Rbf, UncertaintyLevels};

    /// The fit's gradient in a mixed kernel's `logit w` (the evidence's shape slope plus
    /// its prior) matches central differences of the fit's objective, under both
    /// evidence approximations, with the lengthscales and the variance around it.
    #[test]
    fn the_additive_share_gradient_matches_finite_differences() {
        let kernel = Mixed::new(
            Rbf::ard_from_lengthscales(&[0.6, 0.9, 1.2]).unwrap(),
            &[false, true, true],
        )
        .unwrap()
        .with_mix(0.3)
        .unwrap();
        assert_eq!(kernel.shape_parameters().len(), 1);
        let mut m = PreferenceModel::new(
            kernel,
            UncertaintyLevels::new([0.3, 0.6, 1.0, 2.0]).unwrap(),
        );
        let pts: Vec<[f64; 3]> = (0..14)
            .map(|i| {
                let x = f64::from(i) / 13.0;
                [x, f64::from(i % 3), f64::from((i * 7) % 4)]
            })
            .collect();
        for i in 0..pts.len() {
            let (a, b) = (pts[i], pts[(i * 5 + 3) % pts.len()]);
            if a == b {
                continue;
            }
            let level = [Level::VeryConfident, Level::Confident, Level::Uncertain][i % 3];
            let u = |p: [f64; 3]| p[0] + 0.5 * p[1] - 0.3 * p[2];
            if u(a) >= u(b) {
                m.add(&a, &b, level).unwrap();
            } else {
                m.add(&b, &a, level).unwrap();
            }
        }
        for approximation in [EvidenceApproximation::Laplace, EvidenceApproximation::Ep] {
            let opts = HyperparameterOptions {
                approximation,
                ..HyperparameterOptions::default()
            };
            let obj = Objective::new(&m, &opts);
            let mut theta = m.kernel().log_lengthscales();
            theta.extend(std::iter::repeat_n(0.1, usize::from(obj.noise.is_some())));
            if obj.variance.is_some() {
                theta.push(m.kernel().variance().ln());
            }
            theta.push(-0.4);
            let i = obj.shape_index();
            assert_eq!(i + 1, theta.len());
            let (_, g) = obj.evaluate(&theta).unwrap();
            let h = 1e-5;
            let (mut tp, mut tm) = (theta.clone(), theta.clone());
            tp[i] += h;
            tm[i] -= h;
            let fd = (obj.evaluate(&tp).unwrap().0 - obj.evaluate(&tm).unwrap().0) / (2.0 * h);
            assert!(
                (g[i] - fd).abs() < 1e-4 * (1.0 + fd.abs()),
                "{approximation:?}: d cost / d logit w = {} but finite differences give {fd}",
                g[i]
            );
            // the fitted kernel carries the share at theta
            let k = obj.kernel_at(&obj.clamped(&theta)).unwrap();
            assert!((k.mix() - 1.0 / (1.0 + 0.4f64.exp())).abs() < 1e-12);
        }
    }

    #[test]
    fn the_first_step_is_about_one_log_unit_and_the_scaling_is_exact() {
        for g0 in [1.5, 2.0, 7.3, 75.6, 109.4, 1261.5, 1e6] {
            let c = first_step_scale(g0);
            // a power of two
            assert_eq!(c.log2().fract(), 0.0, "{g0}");
            // the first step c^2 g0 lies within a factor 2 of one log unit
            let step = c * c * g0;
            assert!((0.5..=2.0).contains(&step), "{g0}: {step}");
            for t in [-6.9, -1.847, -0.347, 0.0, 0.3, 1.6, 6.9] {
                assert_eq!((t / c) * c, t, "{g0} {t}");
            }
        }
        // small, zero and non-finite gradients leave the coordinates alone
        for g0 in [0.0, 0.3, 1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(first_step_scale(g0), 1.0, "{g0}");
        }
    }
}
