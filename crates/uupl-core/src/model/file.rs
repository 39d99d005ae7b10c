//! The versioned JSON file of a [`PreferenceModel`].

use super::build::check_graded_levels;
use super::*;
use serde::{de::DeserializeOwned, Deserialize, Serialize};

/// Name in the `format` field of a serialized model.
pub const MODEL_FORMAT: &str = "uupl-model";
/// Version written by this build (8: adds the population prior, a `"population"`
/// kernel; 7 added the typed feature space `space`, and with it the
/// mixed kernel of a space with categorical features; 6 added the answer noise `answer_noise`; 5 added the
/// point-space mode `point_weights` of a model whose Newton iterates in point space; 4 added the answer likelihood and the "no preference"
/// answers; 3 added the kernel's kind, the bounds, the hyperparameter-learning settings
/// and the latest fit report). It also reads version 7 (no population prior), versions 6 and 5 (no space), version 4 (pair-space mode only), version 3 (probit answers, no ties),
/// version 2 (also no bounds, fixed hyperparameters) and version 1 (the
/// comparison-space mode `alpha`, one entry per answer), which it converts to `beta`
/// (refitting if that is not a converged mode).
pub const MODEL_VERSION: u64 = 8;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile<K> {
    format: String,
    version: u64,
    kernel: K,
    levels: UncertaintyLevels,
    gmm: Option<GmmScaling>,
    acquisition: AcquisitionScale,
    newton: NewtonOptions,
    query: QueryOptions,
    dim: usize,
    points: Vec<Vec<f64>>,
    comparisons: Vec<(usize, usize, Level)>,
    /// Version 2: the pair-space mode, one entry per distinct pair in order of first
    /// appearance among `comparisons`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    beta: Option<Vec<f64>>,
    /// Version 1: the comparison-space mode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    alpha: Option<Vec<f64>>,
    /// Version 3: [`Kernel::kind`] of `kernel`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    kernel_kind: Option<String>,
    /// Version 3: the box of the inputs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    bounds: Option<Vec<(f64, f64)>>,
    /// Version 3: hyperparameter-learning settings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    evidence: Option<HyperparameterOptions>,
    /// Version 3: the latest hyperparameter fit.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    hyperparameters: Option<HyperparameterReport>,
    /// Version 4: the answer likelihood.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    likelihood: Option<AnyLikelihood>,
    /// Version 4: indices into `comparisons` of the "no preference" answers.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    ties: Option<Vec<usize>>,
    /// Version 5: the point-space mode `a` (`f = K a`, one entry per point) of a model
    /// that iterates in point space; `beta` then holds `g(y)` at that mode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    point_weights: Option<Vec<f64>>,
    /// Version 6: the answer noise `sigma` (0 before).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    answer_noise: Option<f64>,
    /// Version 7: the typed feature space (absent for a model in a box or without one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    space: Option<Space>,
}

fn bad(msg: String) -> UuplError {
    UuplError::Format(msg)
}

/// A check of a file's content that failed becomes a [`UuplError::Format`] naming
/// the field.
fn field(name: &'static str) -> impl Fn(UuplError) -> UuplError {
    move |e| match e {
        UuplError::Format(_) | UuplError::UnknownVersion { .. } => e,
        e => bad(format!("{name}: {e}")),
    }
}

impl<K: Kernel + Serialize + DeserializeOwned> PreferenceModel<K> {
    /// Versioned JSON of the whole model (configuration, data and the mode). Floats are
    /// written shortest-round-trip, so [`from_json`](Self::from_json) restores the same
    /// model bit for bit without refitting: the same points, answers, mode, predictions
    /// and `to_json`. (The fit report's counters, `iterations`, `step_halvings` and
    /// `restarted`, are not stored and read back as 0.)
    pub fn to_json(&self) -> String {
        let file = ModelFile {
            format: MODEL_FORMAT.to_string(),
            version: MODEL_VERSION,
            kernel: self.kernel.clone(),
            levels: self.levels,
            gmm: self.gmm,
            acquisition: self.acquisition,
            newton: self.newton,
            query: self.query,
            dim: self.store.dim,
            points: (0..self.store.len())
                .map(|i| self.store.get(i).to_vec())
                .collect(),
            comparisons: self
                .comparisons
                .iter()
                .map(|c| (c.winner, c.loser, c.level))
                .collect(),
            beta: Some(self.pair_weights().to_vec()),
            alpha: None,
            kernel_kind: Some(self.kernel.kind()),
            bounds: self.bounds.clone(),
            evidence: Some(self.evidence),
            hyperparameters: self.hyperparameter_report.clone(),
            likelihood: Some(self.likelihood),
            ties: Some(
                self.comparisons
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| c.tie)
                    .map(|(i, _)| i)
                    .collect(),
            ),
            point_weights: self
                .state
                .as_ref()
                .filter(|s| !s.a.is_empty())
                .map(|s| s.a.clone()),
            answer_noise: Some(self.answer_noise),
            space: self.space.clone(),
        };
        serde_json::to_string(&file).expect("model serialization cannot fail")
    }

    /// Reads a model written by [`to_json`](Self::to_json) (version 2, restored as it
    /// was) or by an earlier build (version 1, refitted from its mode), validating
    /// every field. Bad content is a [`UuplError::Format`] naming the field (JSON that is
    /// not an object: "not a model file"); a version this build does not know is
    /// [`UuplError::UnknownVersion`].
    ///
    /// Stored answers are loaded as they are: points outside the file's bounds (written
    /// before [`add`](Self::add) checked answers against the bounds) load and stay, and
    /// only new answers are checked.
    ///
    /// ```
    /// use uupl_core::{PreferenceModel, Rbf};
    /// let err = PreferenceModel::<Rbf>::from_json("[1, 2]").unwrap_err();
    /// assert!(err.to_string().contains("not a model file (a JSON object)"), "{err}");
    /// ```
    pub fn from_json(s: &str) -> Result<Self> {
        let value: serde_json::Value = serde_json::from_str(s).map_err(|e| bad(e.to_string()))?;
        let kind = match &value {
            serde_json::Value::Object(_) => None,
            serde_json::Value::Array(_) => Some("an array"),
            serde_json::Value::String(_) => Some("a string"),
            serde_json::Value::Number(_) => Some("a number"),
            serde_json::Value::Bool(_) => Some("a boolean"),
            serde_json::Value::Null => Some("null"),
        };
        if let Some(kind) = kind {
            return Err(bad(format!(
                "the text is not a model file (a JSON object): it is {kind}"
            )));
        }
        let format = value.get("format").and_then(|v| v.as_str());
        if format != Some(MODEL_FORMAT) {
            return Err(bad(format!(
                "expected \"format\": \"{MODEL_FORMAT}\", found {format:?}"
            )));
        }
        let version = value
            .get("version")
            .and_then(|v| v.as_u64())
            .ok_or_else(|| bad("missing or invalid \"version\"".into()))?;
        if !(1..=MODEL_VERSION).contains(&version) {
            return Err(UuplError::UnknownVersion {
                format: MODEL_FORMAT,
                found: version,
                supported: MODEL_VERSION,
            });
        }
        let f: ModelFile<K> = serde_json::from_value(value).map_err(|e| bad(e.to_string()))?;
        f.kernel.validate().map_err(field("kernel"))?;
        if version >= 3 {
            let kind = f.kernel.kind();
            match &f.kernel_kind {
                Some(k) if *k == kind => {}
                other => {
                    return Err(bad(format!(
                        "kernel_kind: the file says {other:?}, its kernel is a {kind} kernel"
                    )))
                }
            }
        } else if f.kernel_kind.is_some() || f.bounds.is_some() || f.evidence.is_some() {
            return Err(bad(format!(
                "a version {version} file has no kernel_kind, bounds or evidence"
            )));
        }
        if version < 4 && (f.likelihood.is_some() || f.ties.is_some()) {
            return Err(bad(format!(
                "a version {version} file has no likelihood or ties"
            )));
        }
        let likelihood = f.likelihood.unwrap_or_default();
        if let AnyLikelihood::OrderedProbit(o) = likelihood {
            crate::likelihood::OrderedProbit::new(o.band()).map_err(field("likelihood"))?;
        }
        if let AnyLikelihood::Graded(g) = likelihood {
            // the cuts and width are stored since version 4; a file's are checked as the
            // constructor checks them
            crate::Graded::new(g.cuts(), g.width()).map_err(field("likelihood"))?;
        }
        let mut tie = vec![false; f.comparisons.len()];
        for &i in f.ties.iter().flatten() {
            match tie.get_mut(i) {
                Some(t) if !*t => *t = true,
                Some(_) => return Err(bad(format!("ties: comparison {i} is listed twice"))),
                None => {
                    return Err(bad(format!(
                        "ties: comparison {i} does not exist ({} comparisons)",
                        f.comparisons.len()
                    )))
                }
            }
        }
        if tie.iter().any(|&t| t) && !likelihood.allows_ties() {
            return Err(bad(format!(
                "ties: the {} likelihood has no \"no preference\" outcome",
                likelihood.name()
            )));
        }
        if let Some(e) = &f.evidence {
            e.validate().map_err(field("evidence"))?;
        }
        f.levels.validate().map_err(field("levels"))?;
        let file_levels = f.levels;
        let levels = if version == 1 {
            // written before the accurate range existed: scales outside it move to its
            // edge (and the model is refitted below), so old sessions still load
            f.levels.clamped_for(&f.kernel).0
        } else {
            f.levels.check_for(&f.kernel).map_err(field("levels"))?;
            f.levels
        };
        if let Some(g) = &f.gmm {
            g.validate().map_err(field("gmm"))?;
        }
        f.acquisition.validate().map_err(field("acquisition"))?;
        f.newton.validate().map_err(field("newton"))?;
        f.query.validate().map_err(field("query"))?;
        let (mode, mode_name) = match (version, f.alpha, f.beta) {
            (1, Some(a), None) => (a, "alpha"),
            (2..=MODEL_VERSION, None, Some(b)) => (b, "beta"),
            _ => {
                return Err(bad(format!(
                    "a version {version} file holds its mode in \"{}\" only",
                    if version == 1 { "alpha" } else { "beta" }
                )))
            }
        };
        crate::error::check_finite(mode_name, &mode).map_err(field(mode_name))?;
        if f.point_weights.is_some() && version < 5 {
            return Err(bad(format!(
                "point_weights: not part of a version {version} file"
            )));
        }
        if f.answer_noise.is_some() && version < 6 {
            return Err(bad(format!(
                "answer_noise: not part of a version {version} file"
            )));
        }
        if f.kernel.kind() == "population" && version < 8 {
            return Err(bad(format!(
                "kernel: a population prior is not part of a version {version} file"
            )));
        }
        if f.space.is_some() && version < 7 {
            return Err(bad(format!("space: not part of a version {version} file")));
        }
        let answer_noise = f.answer_noise.unwrap_or(0.0);
        check_answer_noise(answer_noise, &f.kernel).map_err(field("answer_noise"))?;
        let point_weights = f.point_weights.unwrap_or_default();
        crate::error::check_finite("point_weights", &point_weights)
            .map_err(field("point_weights"))?;
        if let Some(d) = f.kernel.dim() {
            if !f.points.is_empty() && d != f.dim {
                return Err(bad(format!(
                    "dim: the kernel has {d} dimensions, the file says {}",
                    f.dim
                )));
            }
        }
        let mut m = PreferenceModel::new(f.kernel, levels)
            .with_gmm(f.gmm)
            .map_err(field("gmm"))?;
        if let Some(b) = &f.bounds {
            m = m.with_bounds(b).map_err(field("bounds"))?;
            if !f.points.is_empty() && b.len() != f.dim {
                return Err(bad(format!(
                    "bounds: {} dimensions, the points have {}",
                    b.len(),
                    f.dim
                )));
            }
        }
        if let Some(space) = f.space {
            if f.bounds.is_some() {
                return Err(bad(
                    "space: a file with a space has no bounds (the space holds them)".into(),
                ));
            }
            if !f.points.is_empty() && space.dim() != f.dim {
                return Err(bad(format!(
                    "space: {} features, the points have {} dimensions",
                    space.dim(),
                    f.dim
                )));
            }
            m = m.with_space(space).map_err(field("space"))?;
        } else if !m.kernel.categorical().is_empty() {
            return Err(bad(
                "kernel: a mixed kernel reads a space's categorical features, and the file \
                 has no space"
                    .into(),
            ));
        }
        m.evidence = f.evidence.unwrap_or_else(HyperparameterOptions::fixed);
        m.answer_noise = answer_noise;
        check_graded_levels(&likelihood, &levels).map_err(field("levels"))?;
        m.likelihood = likelihood;
        m.hyperparameter_report = f.hyperparameters;
        m.acquisition = f.acquisition;
        m.newton = f.newton;
        m.query = f.query;
        if !f.points.is_empty() {
            if f.dim == 0 {
                return Err(bad("points given with dim 0".into()));
            }
            m.store = PointStore::new(f.dim);
            for p in &f.points {
                if p.len() != f.dim {
                    return Err(bad(format!(
                        "points: a point has {} coordinates, dim is {}",
                        p.len(),
                        f.dim
                    )));
                }
                crate::error::check_finite("points", p).map_err(field("points"))?;
                if let Some(space) = &m.space {
                    space.check("a point", p).map_err(field("points"))?;
                }
                if m.store.find(p).is_some() {
                    return Err(bad(format!("duplicate point {p:?}")));
                }
                m.store.intern(p);
            }
        }
        let npts = m.store.len();
        for (index, &(winner, loser, level)) in f.comparisons.iter().enumerate() {
            if winner >= npts || loser >= npts {
                return Err(bad(format!(
                    "comparison {index} refers to a point index beyond {npts}"
                )));
            }
            if winner == loser {
                return Err(bad(format!(
                    "comparison {index} compares point {winner} with itself"
                )));
            }
            m.record(Comparison {
                winner,
                loser,
                level,
                tie: tie[index],
            });
        }
        let expected = if version == 1 {
            m.comparisons.len()
        } else {
            m.pairs.len()
        };
        if mode.len() != expected {
            return Err(bad(format!(
                "{mode_name}: expected {expected} entries, found {}",
                mode.len()
            )));
        }

        m.recompute_gmm_mass();
        m.build_matrices(0, 0).map_err(field("comparisons"))?;
        if m.comparisons.is_empty() {
            return Ok(m);
        }
        let beta = if version == 1 {
            // f = K A^T alpha with A's 1/u entries: beta_p = sum_c sign_c alpha_c / u_c
            let mut beta = vec![0.0; m.pairs.len()];
            for (c, a) in m.comparisons.iter().zip(&mode) {
                let (p, sign) = m.pair_of(c);
                beta[p] += sign * a / file_levels.u(c.level);
            }
            beta
        } else {
            mode
        };
        let space = m.problem().space;
        if !point_weights.is_empty() && point_weights.len() != m.problem().n() {
            return Err(bad(format!(
                "point_weights: expected {} entries for the {} space, found {}",
                m.problem().n(),
                space.name(),
                point_weights.len()
            )));
        }
        let warm = Warm {
            beta,
            a: point_weights,
            a_space: space,
        };
        let x = m.start_in(m.solver_space(), warm.clone());
        match laplace::state_at(&m.problem(), x, &m.newton) {
            Ok(state) if state.report.converged => m.install(state),
            // not the mode of these answers (an older build's, moved scales or an edited
            // file): refit, from the stored mode if it can be factored
            Ok(_) => {
                m.refit(warm).map_err(field(mode_name))?;
            }
            Err(_) => {
                let zeros = Warm::pair(vec![0.0; m.pairs.len()]);
                m.refit(zeros).map_err(field(mode_name))?;
            }
        }
        Ok(m)
    }
}
