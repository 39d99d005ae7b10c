//! `uupl._uupl`: the private native module behind the `uupl` Python package.
//!
//! Binding files mirror the core modules; every method converts its numpy arguments
//! (`convert`), calls the core with the GIL released, and converts back. Errors become
//! `uupl.errors` exceptions in one place (`errors`).

mod convert;
mod errors;
mod kernel;
mod levels;
mod model;
mod population;
mod robot;
mod sim;
mod space;
mod stopping;

use pyo3::prelude::*;

#[pymodule]
fn _uupl(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<kernel::PyRbf>()?;
    m.add_class::<kernel::PyMatern>()?;
    m.add_class::<levels::PyLevels>()?;
    m.add_class::<levels::PyGmm>()?;
    m.add_class::<model::PyModel>()?;
    m.add_class::<population::PyPopulation>()?;
    m.add_class::<space::PySpace>()?;
    m.add_class::<stopping::PyAdaptiveStop>()?;
    m.add_class::<levels::PyGradedCalibration>()?;
    m.add_function(wrap_pyfunction!(levels::calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(levels::calibrate_graded, m)?)?;
    m.add_function(wrap_pyfunction!(levels::delta_f_lap, m)?)?;
    m.add("MODEL_FORMAT_VERSION", uupl_core::MODEL_VERSION)?;
    m.add("SCALE_RANGE", uupl_core::SCALE_RANGE)?;
    m.add("REPEAT_RADIUS", uupl_core::REPEAT_RADIUS)?;
    m.add("MAX_CELLS", uupl_core::MAX_CELLS)?;
    m.add("GMM_WIDTH_RANGE", uupl_core::gmm::GMM_WIDTH_RANGE)?;
    // re-exported by uupl.sim
    m.add_class::<sim::PyPerson>()?;
    m.add_function(wrap_pyfunction!(sim::pearson, m)?)?;
    m.add_class::<sim::PySimTask>()?;
    m.add_class::<sim::PyActiveLoop>()?;
    m.add_function(wrap_pyfunction!(sim::run_trials, m)?)?;
    m.add_function(wrap_pyfunction!(sim::run_loop, m)?)?;
    m.add_function(wrap_pyfunction!(sim::methods, m)?)?;
    m.add_function(wrap_pyfunction!(sim::variance_study, m)?)?;
    m.add_function(wrap_pyfunction!(sim::calibration_study, m)?)?;
    m.add_function(wrap_pyfunction!(sim::learned_function, m)?)?;
    // re-exported by uupl.robot
    m.add_function(wrap_pyfunction!(robot::astar, m)?)?;
    m.add_function(wrap_pyfunction!(robot::speed_map, m)?)?;
    m.add_function(wrap_pyfunction!(robot::delivery_trial, m)?)?;
    m.add_function(wrap_pyfunction!(robot::apple_rollout, m)?)?;
    m.add_function(wrap_pyfunction!(robot::apple_scene, m)?)?;
    m.add_function(wrap_pyfunction!(robot::apple_study, m)?)?;
    m.add_function(wrap_pyfunction!(robot::delivery_study, m)?)?;
    m.add(
        "APPLE_VARIANCE_DROP",
        uupl_sim::robot::apple::APPLE_VARIANCE_DROP,
    )?;
    m.add(
        "PARTICIPANT_CUTS",
        uupl_sim::PARTICIPANT_CUTS.map(|c| c.to_vec()).to_vec(),
    )?;
    Ok(())
}
