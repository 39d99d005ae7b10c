//! What the models of the simulation study and of the robot tasks are built from: the
//! tasks' hand-tuned settings, the model parts (kernel, designed and flat levels, GMM),
//! Baseline 3's pinned kernel and a simulated participant's calibration (Algorithm 1).
//! The study ([`crate::study`]) and the robot tasks (`crate::robot`) are siblings that both
//! use this module and the one loop ([`crate::active`]); neither reaches into the other.

use uupl_core::{
    GmmScaling, HyperparameterOptions, Kernel, LevelDesign, Pinned, PreferenceModel, Rbf, Result,
    UncertaintyLevels,
};

use crate::active::QueryPolicy;

use crate::person::SimulatedPerson;
use crate::task::Task;

/// The one hyperparameter setting of a task, shared by every method that has the
/// parameter (nothing is tuned per seed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskSettings {
    /// RBF `gamma`.
    pub gamma: f64,
    /// GMM component width `s`.
    pub gmm_width: f64,
}

/// The documented settings: RBF `gamma` 0.4 for thermal (lengthscale 1.1 C), 0.3 for
/// tabletop (lengthscale 1.3), 0.15 for driving (lengthscale 1.8); GMM width 0.8 C for
/// thermal and 0.63 otherwise.
///
/// `gamma` was chosen by a sweep of UUPL's mean final accuracy over seeds 0-5 (the seeds
/// `uupl reproduce` uses by default; `docs/decisions/2026-12-14-hand-tuned-widths.md` has
/// the sweep). The same values serve every method (Baseline 1 starts its evidence fit from
/// them). Other seeds are not tuned on.
#[must_use]
pub fn settings(task: &dyn Task) -> TaskSettings {
    match task.name() {
        "thermal" | "thermal-eval" => TaskSettings {
            gamma: 0.4,
            gmm_width: 0.8,
        },
        "driving" => TaskSettings {
            gamma: 0.15,
            gmm_width: 0.63,
        },
        _ => TaskSettings {
            gamma: 0.3,
            gmm_width: 0.63,
        },
    }
}

/// What the models of a study are built from: one kernel, the designed levels, the flat
/// levels of the no-uncertainty variants (every level at the designed `u_1`) and the
/// uncertainty-weighted GMM with the task's width.
#[derive(Debug, Clone)]
pub struct ModelParts {
    /// RBF kernel: the task's `gamma`, or ARD at the lengthscale prior's centre.
    pub kernel: Rbf,
    /// Levels from `design` on that kernel.
    pub designed: UncertaintyLevels,
    /// One scale for every level (no human uncertainty).
    pub flat: UncertaintyLevels,
    /// The GMM scaling (default weights, the task's width).
    pub gmm: Option<GmmScaling>,
}

impl ModelParts {
    /// The parts for the hand-tuned `settings` and level `design`.
    pub fn new(settings: TaskSettings, design: &LevelDesign) -> Result<Self> {
        let gmm = GmmScaling::new(uupl_core::gmm::DEFAULT_GMM_WEIGHTS, settings.gmm_width)?;
        Self::with_kernel(Rbf::from_gamma(settings.gamma)?, design, gmm)
    }

    /// The parts of a model that fits its lengthscales in the box `bounds`: an ARD
    /// kernel at the lengthscale prior's centre (the fit's start) and the default GMM.
    pub fn fitting(bounds: &[(f64, f64)], design: &LevelDesign) -> Result<Self> {
        let centre = uupl_core::LengthscalePrior::default().centre(bounds)?;
        Self::with_kernel(
            Rbf::ard_from_lengthscales(&centre)?,
            design,
            GmmScaling::default(),
        )
    }

    /// A participant's calibrated levels on this kernel: the calibrated fractions of
    /// `d_max` turned into scales on the kernel, as the designed levels are (scales
    /// that fall below the accurate range move to its edge).
    pub fn calibrated(&self, cal: &uupl_core::Calibration) -> Result<UncertaintyLevels> {
        Ok(LevelDesign::rising()
            .with_fractions(cal.report.fractions)
            .levels_in_range(&self.kernel)?
            .0)
    }

    fn with_kernel(kernel: Rbf, design: &LevelDesign, gmm: GmmScaling) -> Result<Self> {
        let designed = design.levels(&kernel)?;
        Ok(Self {
            flat: UncertaintyLevels::constant(designed.as_array()[0])?,
            gmm: Some(gmm),
            kernel,
            designed,
        })
    }
}

/// Where the kernel widths of a simulated session come from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Widths {
    /// Fitted the library's way ([`PreferenceModel::default_for`]): an ARD RBF kernel from the
    /// lengthscale prior's centre, refitted after every answer, the default GMM, and the
    /// library's queries. The default of the study, the calibration study and the robot
    /// tasks.
    Fitted,
    /// The hand-tuned `settings` (chosen against the ground truth, see [`settings`]) with
    /// the paper's queries: the comparison row.
    HandTuned(TaskSettings),
}

impl Widths {
    /// The model parts for the box `bounds` and level `design`, and how to ask.
    pub fn parts(
        &self,
        bounds: &[(f64, f64)],
        design: &LevelDesign,
    ) -> Result<(ModelParts, QueryPolicy)> {
        Ok(match self {
            Widths::Fitted => (ModelParts::fitting(bounds, design)?, QueryPolicy::Library),
            Widths::HandTuned(s) => (ModelParts::new(*s, design)?, QueryPolicy::Paper),
        })
    }

    /// `model` ready to learn in the box `bounds`: with [`Widths::Fitted`], fitting its
    /// lengthscales after every answer in `bounds` (`HyperparameterOptions::default`); otherwise as
    /// it is.
    pub fn prepare<K: Kernel>(
        &self,
        model: PreferenceModel<K>,
        bounds: &[(f64, f64)],
    ) -> Result<PreferenceModel<K>> {
        match self {
            Widths::Fitted => fitting(model, bounds),
            Widths::HandTuned(_) => Ok(model),
        }
    }
}

/// `model` in the box `bounds`, its lengthscales fitted after every answer (the library's
/// default fitting).
fn fitting<K: Kernel>(
    model: PreferenceModel<K>,
    bounds: &[(f64, f64)],
) -> Result<PreferenceModel<K>> {
    model
        .with_bounds(bounds)?
        .with_hyperparameter_options(HyperparameterOptions::default())
}

/// Baseline 3's kernel: `kernel` pinned to zero at the centre of the box `bounds`.
pub fn pinned_at_centre(kernel: Rbf, bounds: &[(f64, f64)]) -> Result<Pinned<Rbf>> {
    Pinned::new(
        kernel,
        bounds.iter().map(|&(lo, hi)| 0.5 * (lo + hi)).collect(),
    )
}

/// The calibration answers of a simulated participant with level `cuts`, as in the
/// paper's user studies: 50 random pairs of the thermal function (the calibration
/// function) and the participant's level for each gap. Returns the gaps, the levels and
/// the function's range. Deterministic for a `seed`.
fn calibration_answers(
    cuts: [f64; 3],
    seed: u64,
) -> Result<(Vec<f64>, Vec<uupl_core::Level>, f64)> {
    use rand::{Rng, SeedableRng};
    let task = crate::task::Thermal;
    let range = task.reward_range();
    let person = SimulatedPerson::new(range, cuts, seed)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (mut gaps, mut levels) = (Vec::new(), Vec::new());
    for _ in 0..50 {
        let (a, b): (f64, f64) = (rng.random_range(10.0..26.0), rng.random_range(10.0..26.0));
        let gap = (task.reward(&[a]) - task.reward(&[b])).abs();
        gaps.push(gap);
        levels.push(person.level_for(gap));
    }
    Ok((gaps, levels, range))
}

/// Algorithm 1 for a simulated participant with level `cuts`
/// ([`calibration_answers`]'s 50 thermal pairs), then [`uupl_core::calibrate()`] against
/// the rising design of the thermal kernel. Deterministic for a `seed`.
pub fn calibrate_participant(cuts: [f64; 3], seed: u64) -> Result<uupl_core::Calibration> {
    let kernel = Rbf::from_gamma(settings(&crate::task::Thermal).gamma)?;
    let design = LevelDesign::rising();
    let designed = design.levels(&kernel)?;
    let (gaps, levels, range) = calibration_answers(cuts, seed)?;
    uupl_core::calibrate(&gaps, &levels, range, &design, &kernel, &designed)
}

/// The graded likelihood calibrated to the same simulated participant, from the same
/// answers as [`calibrate_participant`] ([`uupl_core::calibrate_graded`]).
pub fn calibrate_participant_graded(
    cuts: [f64; 3],
    seed: u64,
) -> Result<uupl_core::GradedCalibration> {
    let (gaps, levels, range) = calibration_answers(cuts, seed)?;
    uupl_core::calibrate_graded(&gaps, &levels, range)
}
