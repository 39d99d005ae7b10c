//! The simulation study: many trials of every method ([`crate::methods`]) on a task, the
//! variance figure's data (paper Fig. 5) and the calibration evaluation (Fig. 8b).

use crate::baselines::{ExactPreferenceModel, DEFAULT_BURN_IN, DEFAULT_SAMPLES};
use uupl_core::{
    AnyLikelihood, Branch, Graded, LevelDesign, Pinned, Points, PreferenceModel, Result,
    UncertaintyLevels,
};

use crate::person::{SimulatedPerson, DEFAULT_LEVEL_CUTS};
use crate::task::Task;

use crate::methods::{final_accuracy, Run};
pub use crate::methods::{maximise_evidence, run_trial, Method, PersonConfig, Trial};

pub use crate::models::{
    calibrate_participant, calibrate_participant_graded, pinned_at_centre, settings, ModelParts,
    TaskSettings, Widths,
};

/// Runs `trials` independent trials (seeds `seed, seed + 1, ...`) in parallel; see
/// [`run_trial`].
#[allow(clippy::too_many_arguments)]
pub fn run_trials(
    task: &dyn Task,
    method: Method,
    person: PersonConfig,
    queries: usize,
    eval_every: usize,
    grid: &[f64],
    trials: usize,
    seed: u64,
) -> Result<Vec<Trial>> {
    use rayon::prelude::*;
    (0..trials as u64)
        .into_par_iter()
        .map(|t| {
            run_trial(
                task,
                method,
                person,
                queries,
                eval_every,
                grid,
                seed.wrapping_add(t),
            )
        })
        .collect()
}

/// Predictive mean and standard deviation of one method on a 1-D grid.
#[derive(Debug, Clone, PartialEq)]
pub struct VarianceCurve {
    /// The method.
    pub method: Method,
    /// Posterior mean on the grid.
    pub mean: Vec<f64>,
    /// Posterior standard deviation (UUPL: the unified one) on the grid.
    pub std: Vec<f64>,
}

/// The variance figure (paper Fig. 5): on the thermal task, 19 C is compared with every
/// other integer temperature 10..26 (16 answers from the deterministic simulated person);
/// returns the grid `10, 10.05, ..., 26` and each method's mean and standard deviation.
/// Baselines 1 and 2 use the same answers (no queries are chosen here); Baseline 1's
/// hyperparameters are fitted by the evidence; Baseline 3 is pinned at the box centre.
pub fn variance_study() -> Result<(Vec<f64>, Vec<VarianceCurve>)> {
    let task = crate::task::Thermal;
    let s = settings(&task);
    let ModelParts {
        kernel,
        designed,
        flat,
        gmm,
    } = ModelParts::new(s, &LevelDesign::rising())?;
    let mut person = SimulatedPerson::new(task.reward_range(), DEFAULT_LEVEL_CUTS, 0)?;
    let answers: Vec<(f64, f64, uupl_core::Level)> = (10..=26)
        .filter(|&t| t != 19)
        .map(|t| {
            let (ans, first) =
                person.answer_and_side(task.reward(&[19.0]), task.reward(&[t as f64]));
            if first {
                (19.0, t as f64, ans.level)
            } else {
                (t as f64, 19.0, ans.level)
            }
        })
        .collect();
    let grid: Vec<f64> = (0..=320).map(|i| 10.0 + 0.05 * i as f64).collect();
    let pts = Points::new(&grid, 1)?;
    let mut curves = Vec::new();
    let mut push = |method: Method, mean: Vec<f64>, var: Vec<f64>| {
        curves.push(VarianceCurve {
            method,
            mean,
            std: var.iter().map(|v| v.max(0.0).sqrt()).collect(),
        });
    };
    let mut uupl = PreferenceModel::new(kernel.clone(), designed).with_gmm(gmm)?;
    let mut chu = PreferenceModel::new(kernel.clone(), flat).with_gmm(None)?;
    let mut biyik =
        PreferenceModel::new(Pinned::new(kernel.clone(), vec![18.0])?, flat).with_gmm(None)?;
    let mut exact = ExactPreferenceModel::new(kernel.clone(), 4 * DEFAULT_SAMPLES, DEFAULT_BURN_IN);
    for &(w, l, level) in &answers {
        uupl.add(&[w], &[l], level)?;
        chu.add(&[w], &[l], level)?;
        biyik.add(&[w], &[l], level)?;
        exact.add(&[w], &[l])?;
    }
    maximise_evidence(&mut chu, (s.gamma.ln(), 0.0), 40)?;
    exact.fit(0)?;
    let p = uupl.predict(pts)?;
    push(
        Method::Uupl(Branch::Rising),
        p.mean.clone(),
        p.unified_variance(),
    );
    let p = chu.predict(pts)?;
    push(Method::ChuGhahramani, p.mean, p.variance);
    let (m, v) = exact.predict(pts)?;
    push(Method::Benavoli, m, v);
    let p = biyik.predict(pts)?;
    push(Method::Biyik, p.mean, p.variance);
    Ok((grid, curves))
}

/// One simulated participant of the calibration study.
#[derive(Debug, Clone, PartialEq)]
pub struct ParticipantResult {
    /// The participant's cuts on `|gap| / range` between levels 1 | 2 | 3 | 4.
    pub cuts: [f64; 3],
    /// Calibrated `u_1..u_4`.
    pub calibrated: [f64; 4],
    /// Final accuracy of each trial: no uncertainty (NU, Baseline 3), uncalibrated
    /// uncertainty (UU, UUPL with the designed levels), calibrated uncertainty (CU).
    pub nu: Vec<f64>,
    /// See [`ParticipantResult::nu`].
    pub uu: Vec<f64>,
    /// See [`ParticipantResult::nu`].
    pub cu: Vec<f64>,
    /// The library's default likelihood (graded answers, unit levels, the kernel's variance
    /// fitted with its lengthscales) with its default cuts: uncalibrated.
    pub uu_graded: Vec<f64>,
    /// The same with the participant's own cuts and answer noise, fitted to the same
    /// calibration answers ([`uupl_core::calibrate_graded`]).
    pub cu_graded: Vec<f64>,
    /// The calibrated graded cuts `c_0 > c_1 > c_2` and noise `w`.
    pub graded_cuts: [f64; 4],
}

/// The participants of the calibration study: from nearly always "very confident" over
/// the default to cautious.
pub const PARTICIPANT_CUTS: [[f64; 3]; 8] = [
    [0.02, 0.01, 0.005],
    [0.08, 0.04, 0.01],
    [0.15, 0.08, 0.03],
    [0.25, 0.12, 0.04],
    [0.35, 0.2, 0.08],
    [0.5, 0.3, 0.1],
    [0.6, 0.45, 0.25],
    [0.8, 0.6, 0.4],
];

/// The calibration evaluation (paper Sec. IV-C, Fig. 8b) with simulated participants:
/// each calibrates on 50 random pairs of the thermal function (Algorithm 1), then learns
/// [`ThermalEval`](crate::task::ThermalEval) from `queries` actively chosen answers,
/// `trials` times per method (NU, UU, CU), with the kernel widths of `widths`
/// ([`Widths::Fitted`] by default in the tools; the hand-tuned thermal settings as the
/// comparison). CU's levels are the participant's calibrated fractions of `d_max` on the
/// model's kernel, which for a fitted kernel are the same at every lengthscale.
pub fn calibration_study(
    cuts: &[[f64; 3]],
    trials: usize,
    queries: usize,
    seed: u64,
    widths: Widths,
) -> Result<Vec<ParticipantResult>> {
    use rayon::prelude::*;
    let eval_task = crate::task::ThermalEval;
    let bounds = eval_task.bounds();
    let (parts, policy) = widths.parts(&bounds, &LevelDesign::rising())?;
    let (kernel, designed, flat, gmm) = (&parts.kernel, parts.designed, parts.flat, parts.gmm);
    let grid = eval_task.grid();
    cuts.par_iter()
        .enumerate()
        .map(|(pi, &c)| {
            let cal_seed = seed ^ (pi as u64 + 1).wrapping_mul(0x5851_F42D);
            let cal = calibrate_participant(c, cal_seed)?;
            let graded = calibrate_participant_graded(c, cal_seed)?.graded;
            // the hand-tuned kernel is the calibration's own: its calibrated scales as they
            // are; a fitted one gets the calibrated fractions rebuilt on it
            let levels = match widths {
                Widths::HandTuned(_) => cal.levels,
                Widths::Fitted => parts.calibrated(&cal)?,
            };
            let cfg = PersonConfig {
                cuts: c,
                ..Default::default()
            };
            let mut nu = Vec::new();
            let mut uu = Vec::new();
            let mut cu = Vec::new();
            let (mut uu_graded, mut cu_graded) = (Vec::new(), Vec::new());
            let unit = UncertaintyLevels::constant(1.0)?;
            for t in 0..trials as u64 {
                let run = Run {
                    task: &eval_task,
                    person: cfg,
                    queries,
                    eval_every: queries,
                    grid: &grid,
                    seed: seed.wrapping_add(100 * pi as u64 + t),
                };
                let pinned = pinned_at_centre(kernel.clone(), &bounds)?;
                let learn = |model| final_accuracy(&run, &widths, policy, model);
                nu.push(final_accuracy(
                    &run,
                    &widths,
                    policy,
                    PreferenceModel::new(pinned, flat).with_gmm(None)?,
                )?);
                uu.push(learn(
                    PreferenceModel::new(kernel.clone(), designed).with_gmm(gmm)?,
                )?);
                cu.push(learn(
                    PreferenceModel::new(kernel.clone(), levels).with_gmm(gmm)?,
                )?);
                for (out, g) in [
                    (&mut uu_graded, Graded::default()),
                    (&mut cu_graded, graded),
                ] {
                    out.push(learn(
                        PreferenceModel::new(kernel.clone(), unit)
                            .with_gmm(gmm)?
                            .with_likelihood(AnyLikelihood::Graded(g))?,
                    )?);
                }
            }
            Ok(ParticipantResult {
                cuts: c,
                calibrated: cal.levels.as_array(),
                nu,
                uu,
                cu,
                uu_graded,
                cu_graded,
                graded_cuts: {
                    let [c0, c1, c2] = graded.cuts();
                    [c0, c1, c2, graded.width()]
                },
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::CloseCall;
    use uupl_core::Rbf;

    /// A person with close calls answered "no preference": the tie model records them,
    /// learns, and keeps the same noise draws as the forced person; a model without ties
    /// refuses such a person by name.
    #[test]
    fn no_preference_answers_run_through_the_loop() {
        let grid = Thermal.grid();
        let person = |answer| PersonConfig {
            noise: Some(0.05),
            close_calls: Some((0.08, answer)),
            ..PersonConfig::default()
        };
        let ties = run_trial(
            &Thermal,
            Method::UuplTies,
            person(CloseCall::NoPreference),
            12,
            12,
            &grid,
            1,
        )
        .unwrap();
        assert!(ties.ties > 0 && ties.ties < 12, "{}", ties.ties);
        assert!(ties.final_accuracy() > 0.3, "{}", ties.final_accuracy());
        let forced = run_trial(
            &Thermal,
            Method::Uupl(Branch::Rising),
            person(CloseCall::PickVeryUncertain),
            12,
            12,
            &grid,
            1,
        )
        .unwrap();
        assert_eq!(forced.ties, 0);
        let err = run_trial(
            &Thermal,
            Method::Uupl(Branch::Rising),
            person(CloseCall::NoPreference),
            12,
            12,
            &grid,
            1,
        )
        .unwrap_err()
        .to_string();
        assert!(
            err.contains("no preference") && err.contains("uupl-ties"),
            "{err}"
        );
        assert_eq!(Method::by_key("uupl-ties"), Some(Method::UuplTies));
        assert!(!Method::ALL.contains(&Method::UuplTies));
    }
    use crate::task::{Tabletop, Thermal};

    #[test]
    fn trials_are_deterministic_and_learn() {
        let grid = Tabletop.grid();
        let trial = || {
            run_trial(
                &Tabletop,
                Method::Uupl(Branch::Rising),
                PersonConfig::default(),
                30,
                10,
                &grid,
                4,
            )
            .unwrap()
        };
        let (t1, t2) = (trial(), trial());
        assert_eq!(t1, t2);
        assert_eq!(
            t1.accuracy.iter().map(|a| a.0).collect::<Vec<_>>(),
            vec![10, 20, 30]
        );
        assert!(t1.final_accuracy() > 0.7, "{:?}", t1.accuracy);
        assert!(t1.answers_to_reach(0.5).is_some());
    }

    #[test]
    fn evidence_maximisation_increases_the_evidence() {
        let k = Rbf::from_gamma(0.5).unwrap();
        let mut m = PreferenceModel::new(k, UncertaintyLevels::constant(1.0).unwrap())
            .with_gmm(None)
            .unwrap();
        let mut p = SimulatedPerson::new(Tabletop.reward_range(), DEFAULT_LEVEL_CUTS, 0).unwrap();
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..30 {
            let a = [rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0)];
            let b = [rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0)];
            let ans = p.answer(Tabletop.reward(&a), Tabletop.reward(&b));
            let (w, l) = if ans.outcome == uupl_core::Outcome::First {
                (a, b)
            } else {
                (b, a)
            };
            m.add(&w, &l, ans.level).unwrap();
        }
        let before = m.log_evidence().unwrap();
        let used = maximise_evidence(&mut m, (0.5f64.ln(), 0.0), 30).unwrap();
        let after = m.log_evidence().unwrap();
        assert!(used > 0 && after > before, "{before} -> {after}");
        // a local maximum within the box: the gradient is small or points out of the box
        let g = m.log_evidence_gradient().unwrap();
        assert!(g.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn method_keys_round_trip_and_parallel_trials_match_serial_ones() {
        for m in Method::ALL {
            assert_eq!(Method::by_key(m.key()), Some(m));
        }
        assert_eq!(Method::by_key("nope"), None);
        let grid = Thermal.grid();
        let par = run_trials(
            &Thermal,
            Method::Biyik,
            PersonConfig::default(),
            8,
            4,
            &grid,
            3,
            10,
        )
        .unwrap();
        for (t, p) in par.iter().enumerate() {
            let serial = run_trial(
                &Thermal,
                Method::Biyik,
                PersonConfig::default(),
                8,
                4,
                &grid,
                10 + t as u64,
            )
            .unwrap();
            assert_eq!(&serial, p);
        }
    }

    #[test]
    fn variance_study_shrinks_uupl_variance_most_at_19() {
        let (grid, curves) = variance_study().unwrap();
        assert_eq!(curves.len(), 4);
        let i19 = grid.iter().position(|&t| (t - 19.0).abs() < 1e-9).unwrap();
        let uupl = &curves[0];
        let argmin = (0..grid.len())
            .min_by(|&a, &b| uupl.std[a].total_cmp(&uupl.std[b]))
            .unwrap();
        assert!(
            (grid[argmin] - 19.0).abs() <= 0.1,
            "UUPL's smallest std is at {}",
            grid[argmin]
        );
        for t in (10..=26).filter(|&t| t != 19) {
            let i = grid
                .iter()
                .position(|&g| (g - t as f64).abs() < 1e-9)
                .unwrap();
            assert!(
                uupl.std[i19] < uupl.std[i],
                "std(19) must be below std({t})"
            );
        }
        // Biyik's pinned kernel has zero variance at its reference point 18 C
        let i18 = grid.iter().position(|&t| (t - 18.0).abs() < 1e-9).unwrap();
        assert!(curves[3].std[i18] < 1e-6);
        assert!(curves
            .iter()
            .all(|c| c.mean.iter().chain(&c.std).all(|v| v.is_finite())));
    }

    #[test]
    fn calibration_study_runs_and_calibrates_per_participant() {
        let hand = Widths::HandTuned(settings(&Thermal));
        for widths in [Widths::Fitted, hand] {
            let res = calibration_study(&PARTICIPANT_CUTS[..3], 1, 10, 0, widths).unwrap();
            assert_eq!(res.len(), 3);
            for r in &res {
                assert_eq!((r.nu.len(), r.uu.len(), r.cu.len()), (1, 1, 1));
                assert_eq!((r.uu_graded.len(), r.cu_graded.len()), (1, 1));
                assert!(r
                    .nu
                    .iter()
                    .chain(&r.uu)
                    .chain(&r.cu)
                    .chain(&r.uu_graded)
                    .chain(&r.cu_graded)
                    .all(|v| v.is_finite()));
                let [c0, c1, c2, w] = r.graded_cuts;
                assert!(
                    c0 > c1 && c1 > c2 && c2 > 0.0 && w > 0.0,
                    "{:?}",
                    r.graded_cuts
                );
            }
            // a more cautious participant (larger cuts on the gap) gets larger graded cuts
            assert!(res[2].graded_cuts[0] > res[0].graded_cuts[0]);
            assert!(res[2].graded_cuts[1] > res[1].graded_cuts[1]);
            // different interpretations give different calibrated scales
            assert_ne!(res[0].calibrated, res[2].calibrated);
        }
    }

    #[test]
    fn every_method_runs_on_thermal() {
        let grid = Thermal.grid();
        for m in Method::ALL {
            let t = run_trial(
                &Thermal,
                m,
                PersonConfig {
                    noise: Some(0.05),
                    ..Default::default()
                },
                15,
                5,
                &grid,
                1,
            )
            .unwrap();
            assert_eq!(t.accuracy.len(), 3, "{}", m.name());
            assert!(t.accuracy.iter().all(|a| a.1.is_finite()));
        }
    }
}
