//! The methods of the comparison and one trial of one: a method asks, a simulated person
//! answers, and the accuracy (Pearson r of the posterior mean against the ground truth on
//! the task's grid) is recorded as it goes. The simulation study ([`crate::study`]) runs
//! many trials; the robot tasks run the baselines' trials on their own maps.

use crate::baselines::{ExactPreferenceModel, DEFAULT_BURN_IN, DEFAULT_SAMPLES};
use serde::{de::DeserializeOwned, Serialize};
use uupl_core::{
    Branch, Kernel, LevelDesign, Points, PreferenceModel, Rbf, Result, UncertaintyLevels, UuplError,
};

use crate::active::{ActiveLoop, Observer, PersonAnswerer, QueryPolicy, StopRule};
use crate::metrics::pearson;
use crate::person::{CloseCall, SimulatedPerson, DEFAULT_LEVEL_CUTS};
use crate::task::Task;

use crate::models::{pinned_at_centre, settings, ModelParts, Widths};

/// A method of the study.
///
/// Every method fits its lengthscales the library's way unless its name says otherwise:
/// an ARD RBF kernel started at the lengthscale prior's centre for the task's box and
/// refitted after every answer ([`uupl_core::HyperparameterOptions::default`]: EP evidence, the
/// default prior), and the library's queries where the method chooses them (10 random
/// pairs, then `QueryGoal::Learn` at `u_1`, averaged over the lengthscale hypotheses).
/// The paper's queries (information gain from the first answer, median `u`) are kept only
/// with the hand-tuned widths: with fitted lengthscales they collapse (UUPL on tabletop, 12
/// trials: r 0.66 against 0.92 with the library's queries), because nothing but those
/// queries' answers can correct an early lengthscale.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    /// UUPL: confidence-scaled likelihood, uncertainty-weighted GMM (default width), levels
    /// by the given design branch, fitted lengthscales and the library's queries: what
    /// `PreferenceModel::fitted` does.
    Uupl(Branch),
    /// UUPL as the paper ran it, with the task's hand-tuned `gamma` and GMM width
    /// ([`settings`]) and the paper's information-gain queries: the comparison row of
    /// the widths a sweep against the ground truth chose.
    UuplHandTuned,
    /// Ablation: UUPL without the GMM scaling.
    UuplNoGmm,
    /// Ablation: UUPL without the human uncertainty model (every level gets `u_1`).
    UuplNoUncertainty,
    /// Ablation: without both.
    UuplNoBoth,
    /// Baseline 3, Biyik et al. 2024: kernel pinned to zero at the box centre, no human
    /// uncertainty (every level `u_1`), no GMM; fitted lengthscales and the library's
    /// queries like UUPL.
    Biyik,
    /// Baseline 1, Chu & Ghahramani 2005: probit GP with Laplace, one noise scale for
    /// every answer (`u_1`), no GMM, random query pairs; its lengthscales fitted the
    /// library's way (the original also fitted the noise scale by the Laplace evidence).
    ChuGhahramani,
    /// UUPL whose likelihood has a "no preference" outcome (the ordered probit with the
    /// documented band, [`uupl_core::likelihood::DEFAULT_TIE_BAND`]); otherwise as
    /// `Uupl(Rising)`. For a person with close calls ([`PersonConfig::close_calls`]); not
    /// in Table I ([`Method::ALL`]).
    UuplTies,
    /// UUPL with graded answers ([`uupl_core::Graded`] with its documented defaults,
    /// unit levels): the level read as the size of the gap, not as the sharpness of the
    /// choice; otherwise as `Uupl(Rising)` (GMM, fitted lengthscales, the library's
    /// queries scored by the direction's information, as for ties). Not the paper's
    /// likelihood: a row of its own.
    UuplGraded,
    /// Baseline 2, Benavoli & Azzimonti 2024: noise-free likelihood, truncated-Gaussian
    /// posterior sampled by LinESS (1000 samples after 200), mean prediction; random
    /// query pairs. An answer that contradicts earlier ones (possible only with a noisy
    /// person) leaves the polytope empty and is dropped. Its sampler has no evidence to
    /// fit by, so it keeps the task's hand-tuned width ([`settings`]); at the lengthscale
    /// prior's centre (4.6 C on thermal) its LinESS found no point satisfying 50 thermal
    /// answers.
    Benavoli,
}

impl Method {
    /// Every method, in table order.
    pub const ALL: [Method; 10] = [
        Method::Uupl(Branch::Rising),
        Method::UuplHandTuned,
        Method::UuplGraded,
        Method::Uupl(Branch::Decreasing),
        Method::ChuGhahramani,
        Method::Benavoli,
        Method::Biyik,
        Method::UuplNoGmm,
        Method::UuplNoUncertainty,
        Method::UuplNoBoth,
    ];

    /// Identifier used on the command line and in result files.
    #[must_use]
    pub fn key(&self) -> &'static str {
        match self {
            Method::Uupl(Branch::Rising) => "uupl",
            Method::Uupl(Branch::Decreasing) => "uupl-printed",
            Method::UuplHandTuned => "uupl-hand-tuned",
            Method::UuplNoGmm => "uupl-no-gmm",
            Method::UuplNoUncertainty => "uupl-no-uncertainty",
            Method::UuplNoBoth => "uupl-no-both",
            Method::UuplTies => "uupl-ties",
            Method::UuplGraded => "uupl-graded",
            Method::Biyik => "biyik",
            Method::ChuGhahramani => "chu",
            Method::Benavoli => "benavoli",
        }
    }

    /// The method with [`key`](Self::key) `key` (`"uupl-fitted"`, the fitted row's key
    /// before every method fitted, is `"uupl"`).
    #[must_use]
    pub fn by_key(key: &str) -> Option<Method> {
        if key == "uupl-fitted" {
            return Some(Method::Uupl(Branch::Rising));
        }
        Self::ALL
            .into_iter()
            .chain([Method::UuplTies])
            .find(|m| m.key() == key)
    }

    /// The name in tables (Python's `uupl reproduce` prints these too).
    #[must_use]
    pub fn name(&self) -> &'static str {
        match self {
            Method::Uupl(Branch::Rising) => "UUPL",
            Method::Uupl(Branch::Decreasing) => "UUPL (printed level design)",
            Method::UuplHandTuned => "UUPL, hand-tuned widths and the paper's queries",
            Method::UuplNoGmm => "UUPL w/o GMM",
            Method::UuplNoUncertainty => "UUPL w/o human uncertainty",
            Method::UuplNoBoth => "UUPL w/o both",
            Method::UuplTies => "UUPL with ties (ordered probit)",
            Method::UuplGraded => "UUPL, graded answers (not the paper's likelihood)",
            Method::Biyik => "Baseline 3 (Biyik et al. 2024)",
            Method::ChuGhahramani => "Baseline 1 (Chu & Ghahramani 2005)",
            Method::Benavoli => "Baseline 2 (Benavoli & Azzimonti 2024)",
        }
    }
}

/// How the simulated person answers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PersonConfig {
    /// Level cuts on `|gap| / range`.
    pub cuts: [f64; 3],
    /// Probit choice noise as a fraction of the range (`None`: deterministic).
    pub noise: Option<f64>,
    /// The person's own noise per level, as fractions of the range (overrides `noise`).
    pub level_noise: Option<[f64; 4]>,
    /// Gaps below this fraction of the range are close calls, answered as given
    /// ([`SimulatedPerson::with_close_calls`]); `None`: the person always picks a side at
    /// the level of the gap.
    pub close_calls: Option<(f64, CloseCall)>,
}

impl Default for PersonConfig {
    fn default() -> Self {
        Self {
            cuts: DEFAULT_LEVEL_CUTS,
            noise: None,
            level_noise: None,
            close_calls: None,
        }
    }
}

/// Bounds on `ln gamma` and `ln s` during evidence maximisation (relative to the start).
const EVIDENCE_LOG_RANGE: f64 = 4.0;

/// Maximises the Laplace evidence over `ln gamma` and a common `ln` scale of the `u`s by
/// gradient ascent with an adaptive step (at most `evaluations` refits), within
/// `EVIDENCE_LOG_RANGE` of `start`. Returns the number of refits.
pub fn maximise_evidence(
    model: &mut PreferenceModel<Rbf>,
    start: (f64, f64),
    evaluations: usize,
) -> Result<usize> {
    let gamma0 = match model.kernel().scales() {
        uupl_core::RbfScales::Isotropic(g) => *g,
        uupl_core::RbfScales::Ard(_) => return Ok(0),
    };
    let u0 = model.levels().as_array();
    let (mut lg, mut ls) = (gamma0.ln(), 0.0);
    let clamp = |v: f64, c: f64| v.clamp(c - EVIDENCE_LOG_RANGE, c + EVIDENCE_LOG_RANGE);
    let gradient = |m: &PreferenceModel<Rbf>| -> Result<[f64; 2]> {
        // d / d ln gamma = -(1/2) d / d ln l for gamma = 1 / (2 l^2)
        Ok([
            -0.5 * m.log_evidence_gradient()?[0],
            m.log_evidence_scale_derivative()?,
        ])
    };
    let mut best = model.log_evidence()?;
    let mut grad = gradient(model)?;
    let mut step = 0.5;
    let mut used = 0;
    while used < evaluations {
        let norm = (grad[0] * grad[0] + grad[1] * grad[1]).sqrt();
        if norm < 1e-6 {
            break;
        }
        let (tg, ts) = (
            clamp(lg + step * grad[0] / norm, start.0),
            clamp(ls + step * grad[1] / norm, start.1),
        );
        let mut trial = model.clone();
        let u = u0.map(|u| u * ts.exp());
        used += 1;
        let ok = trial
            .set_hyperparameters(Rbf::from_gamma(tg.exp())?, UncertaintyLevels::new(u)?)
            .is_ok();
        let e = if ok {
            trial.log_evidence()?
        } else {
            f64::NEG_INFINITY
        };
        if e > best {
            (lg, ls, best) = (tg, ts, e);
            *model = trial;
            grad = gradient(model)?;
            step *= 1.5;
        } else {
            step *= 0.4;
            if step < 1e-3 {
                break;
            }
        }
    }
    Ok(used)
}

/// Accuracy after a number of answers.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    /// `(answers so far, Pearson r)` at each evaluation.
    pub accuracy: Vec<(usize, f64)>,
    /// The posterior mean on the evaluation grid after the last answer.
    pub final_mean: Vec<f64>,
    /// "No preference" answers among them (0 unless the person has close calls answered
    /// [`CloseCall::NoPreference`]).
    pub ties: usize,
    /// The final model as versioned JSON ([`PreferenceModel::to_json`]), for the methods
    /// whose state is a [`PreferenceModel`]; `None` for Baseline 2 (LinESS samples). The
    /// kernel type is the method's: [`Rbf`], or `Pinned<Rbf>` for Baseline 3.
    pub model_json: Option<String>,
}

impl Trial {
    /// The last recorded accuracy.
    #[must_use]
    pub fn final_accuracy(&self) -> f64 {
        self.accuracy.last().map_or(0.0, |a| a.1)
    }

    /// The first number of answers at which the accuracy reached `r`, if it did.
    #[must_use]
    pub fn answers_to_reach(&self, r: f64) -> Option<usize> {
        self.accuracy.iter().find(|a| a.1 >= r).map(|a| a.0)
    }
}

/// Runs one trial of `method` on `task`: `queries` answers, accuracy on `grid` (points of
/// the task's dimension, row by row) every `eval_every` answers and after the last one.
/// Deterministic for a given `seed`.
pub fn run_trial(
    task: &dyn Task,
    method: Method,
    person: PersonConfig,
    queries: usize,
    eval_every: usize,
    grid: &[f64],
    seed: u64,
) -> Result<Trial> {
    let run = Run {
        task,
        person,
        queries,
        eval_every,
        grid,
        seed,
    };
    if matches!(person.close_calls, Some((_, CloseCall::NoPreference)))
        && method != Method::UuplTies
    {
        return Err(UuplError::InvalidParameter {
            name: "method",
            reason: format!(
                "{} cannot take \"no preference\" answers; use {} (or close calls answered \
                 with CloseCall::PickVeryUncertain)",
                method.key(),
                Method::UuplTies.key()
            ),
        });
    }
    let design = match method {
        Method::Uupl(Branch::Decreasing) => LevelDesign::paper_decreasing(),
        _ => LevelDesign::rising(),
    };
    // every method fits its widths and asks the library's way but the hand-tuned row
    let widths = match method {
        Method::UuplHandTuned => Widths::HandTuned(settings(task)),
        _ => Widths::Fitted,
    };
    let bounds = task.bounds();
    let (
        ModelParts {
            kernel,
            designed,
            flat,
            gmm,
        },
        policy,
    ) = widths.parts(&bounds, &design)?;
    use uupl_core::AnyLikelihood;
    let (levels, gmm, likelihood) = match method {
        Method::Biyik => {
            let pinned = pinned_at_centre(kernel, &bounds)?;
            let model = PreferenceModel::new(pinned, flat).with_gmm(None)?;
            return drive_with(&run, widths.prepare(model, &bounds)?, policy);
        }
        Method::ChuGhahramani => {
            let model = PreferenceModel::new(kernel, flat).with_gmm(None)?;
            return chu_ghahramani(&run, widths.prepare(model, &bounds)?);
        }
        Method::Benavoli => return benavoli(&run, Rbf::from_gamma(settings(task).gamma)?),
        Method::UuplTies => (
            designed,
            gmm,
            AnyLikelihood::OrderedProbit(Default::default()),
        ),
        // the graded cuts are in prior sds of f: unit levels
        Method::UuplGraded => (
            uupl_core::UncertaintyLevels::constant(1.0)?,
            gmm,
            AnyLikelihood::Graded(Default::default()),
        ),
        Method::UuplNoGmm => (designed, None, AnyLikelihood::Probit),
        Method::UuplNoUncertainty => (flat, gmm, AnyLikelihood::Probit),
        Method::UuplNoBoth => (flat, None, AnyLikelihood::Probit),
        Method::Uupl(_) | Method::UuplHandTuned => (designed, gmm, AnyLikelihood::Probit),
    };
    let model = PreferenceModel::new(kernel, levels)
        .with_gmm(gmm)?
        .with_likelihood(likelihood)?;
    drive_with(&run, widths.prepare(model, &bounds)?, policy)
}

/// What one trial runs on.
pub(crate) struct Run<'a> {
    pub(crate) task: &'a dyn Task,
    pub(crate) person: PersonConfig,
    pub(crate) queries: usize,
    pub(crate) eval_every: usize,
    pub(crate) grid: &'a [f64],
    pub(crate) seed: u64,
}

impl Run<'_> {
    /// The simulated person of this trial.
    fn person(&self) -> Result<SimulatedPerson> {
        let mut p = SimulatedPerson::new(self.task.reward_range(), self.person.cuts, self.seed)?;
        if let Some((below, answer)) = self.person.close_calls {
            p = p.with_close_calls(below, answer)?;
        }
        match self
            .person
            .level_noise
            .or(self.person.noise.map(|n| [n; 4]))
        {
            Some(n) => p.with_level_noise(n),
            None => Ok(p),
        }
    }

    /// Asks the person about `(a, b)`: winner, loser, level.
    fn ask(
        &self,
        person: &mut SimulatedPerson,
        a: Vec<f64>,
        b: Vec<f64>,
    ) -> (Vec<f64>, Vec<f64>, uupl_core::Level) {
        let (ans, first) = person.answer_and_side(self.task.reward(&a), self.task.reward(&b));
        if first {
            (a, b, ans.level)
        } else {
            (b, a, ans.level)
        }
    }

    fn recorder(&self) -> Recorder {
        let truth = self
            .grid
            .chunks(self.task.dim())
            .map(|x| self.task.reward(x))
            .collect();
        Recorder {
            truth,
            every: self.eval_every.max(1),
            queries: self.queries,
            accuracy: Vec::new(),
            final_mean: Vec::new(),
            ties: 0,
            model_json: None,
        }
    }

    fn grid(&self) -> Result<Points<'_>> {
        Points::new(self.grid, self.task.dim())
    }
}

/// Records the accuracy every few answers and after the last.
struct Recorder {
    truth: Vec<f64>,
    every: usize,
    queries: usize,
    accuracy: Vec<(usize, f64)>,
    final_mean: Vec<f64>,
    ties: usize,
    model_json: Option<String>,
}

impl Recorder {
    /// Whether answer `q` is evaluated.
    fn due(&self, q: usize) -> bool {
        q % self.every == 0 || q == self.queries
    }

    fn record(&mut self, q: usize, mean: Vec<f64>) -> Result<()> {
        self.accuracy.push((q, pearson(&mean, &self.truth)?));
        self.final_mean = mean;
        Ok(())
    }

    fn finish(self) -> Trial {
        Trial {
            accuracy: self.accuracy,
            final_mean: self.final_mean,
            ties: self.ties,
            model_json: self.model_json,
        }
    }
}

/// Random pairs `(a, b)` in the box.
fn random_pair(bounds: &[(f64, f64)], rng: &mut rand_chacha::ChaCha8Rng) -> (Vec<f64>, Vec<f64>) {
    use rand::Rng;
    let a = bounds
        .iter()
        .map(|&(lo, hi)| rng.random_range(lo..hi))
        .collect();
    let b = bounds
        .iter()
        .map(|&(lo, hi)| rng.random_range(lo..hi))
        .collect();
    (a, b)
}

/// Baseline 2: random pairs, LinESS on the truncated Gaussian.
fn benavoli(run: &Run<'_>, kernel: Rbf) -> Result<Trial> {
    use rand::SeedableRng;
    let mut person = run.person()?;
    let mut rec = run.recorder();
    let mut model = ExactPreferenceModel::new(kernel, DEFAULT_SAMPLES, DEFAULT_BURN_IN);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(run.seed ^ 0xBE7A_7011);
    let bounds = run.task.bounds();
    for q in 1..=run.queries {
        let (a, b) = random_pair(&bounds, &mut rng);
        let (w, l, _) = run.ask(&mut person, a, b);
        let before = model.clone();
        model.add(&w, &l)?;
        if rec.due(q) {
            if model.fit(run.seed.wrapping_add(q as u64)).is_err() {
                model = before;
                model.fit(run.seed.wrapping_add(q as u64))?;
            }
            rec.record(q, model.predict_mean(run.grid()?)?)?;
        }
    }
    Ok(rec.finish())
}

/// Baseline 1: random pairs, `model` refitting its lengthscales after every answer.
fn chu_ghahramani(run: &Run<'_>, mut model: PreferenceModel<Rbf>) -> Result<Trial> {
    use rand::SeedableRng;
    let mut person = run.person()?;
    let mut rec = run.recorder();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(run.seed ^ 0xC0FF_EE00);
    let bounds = run.task.bounds();
    for q in 1..=run.queries {
        let (a, b) = random_pair(&bounds, &mut rng);
        let (w, l, level) = run.ask(&mut person, a, b);
        model.add(&w, &l, level)?;
        if rec.due(q) {
            rec.record(q, model.predict_mean(run.grid()?)?)?;
        }
    }
    rec.model_json = Some(model.to_json());
    Ok(rec.finish())
}

/// One active-learning run of `model` in the task's box, asking by `policy`.
fn drive_with<K: Kernel + Serialize + DeserializeOwned>(
    run: &Run<'_>,
    mut model: PreferenceModel<K>,
    policy: QueryPolicy,
) -> Result<Trial> {
    let person = run.person()?;
    let reward = |x: &[f64]| run.task.reward(x);
    let mut answerer = PersonAnswerer::new(person, &reward);
    let mut rec = run.recorder();
    let bounds = run.task.bounds();
    let grid = run.grid()?;
    let mut observer = RecordEvery {
        rec: &mut rec,
        grid,
    };
    ActiveLoop::new(&bounds, policy, run.seed).run(
        &mut model,
        &StopRule::After(run.queries),
        &mut answerer,
        &mut observer,
    )?;
    rec.model_json = Some(model.to_json());
    Ok(rec.finish())
}

/// The final accuracy of `model`, prepared for `widths` in the run's box, asking by
/// `policy`.
pub(crate) fn final_accuracy<K: Kernel + Serialize + DeserializeOwned>(
    run: &Run<'_>,
    widths: &Widths,
    policy: QueryPolicy,
    model: PreferenceModel<K>,
) -> Result<f64> {
    let model = widths.prepare(model, &run.task.bounds())?;
    Ok(drive_with(run, model, policy)?.final_accuracy())
}

/// The study's observer: the accuracy on the grid whenever the recorder is due.
struct RecordEvery<'r, 'g> {
    rec: &'r mut Recorder,
    grid: Points<'g>,
}

impl<K: Kernel> Observer<K> for RecordEvery<'_, '_> {
    fn after_answer(&mut self, answers: usize, model: &PreferenceModel<K>) -> Result<()> {
        if self.rec.due(answers) {
            self.rec.record(answers, model.predict_mean(self.grid)?)?;
        }
        if answers == self.rec.queries {
            self.rec.ties = model.comparisons().iter().filter(|c| c.tie).count();
        }
        Ok(())
    }
}
