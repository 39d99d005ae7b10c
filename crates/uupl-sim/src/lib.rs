//! # uupl-sim
//!
//! Simulated people and simulation tasks for [`uupl_core`]: the tabletop importance task
//! of the paper's Simulation 2, a simulated person who answers with a choice and a
//! confidence level, and the accuracy metric (Pearson's r on a grid).
#![warn(missing_docs)]

pub mod active;
pub mod baselines;
pub mod methods;
pub mod metrics;
pub mod models;
pub mod person;
#[cfg(feature = "robot")]
pub mod robot;
pub mod study;
pub mod task;

pub use metrics::pearson;
pub use person::{CloseCall, SimulatedPerson, DEFAULT_LEVEL_CUTS};
pub use study::{
    calibration_study, run_trial, run_trials, settings, variance_study, Method, ParticipantResult,
    PersonConfig, TaskSettings, Trial, VarianceCurve, Widths, PARTICIPANT_CUTS,
};
pub use task::{by_name as task_by_name, Driving, Tabletop, Task, Thermal, ThermalEval};
