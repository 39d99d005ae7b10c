//! Baseline methods that need a posterior of their own.
//!
//! Baseline 1 (Chu & Ghahramani 2005) and Baseline 3 (Biyik et al. 2024) use
//! [`crate::PreferenceModel`] itself (with [`crate::PreferenceModel::log_evidence`] and a
//! [`crate::Pinned`] kernel); Baseline 2 (Benavoli & Azzimonti 2024) is here.

mod exact;

pub use exact::{liness, ExactPreferenceModel, DEFAULT_BURN_IN, DEFAULT_SAMPLES};
