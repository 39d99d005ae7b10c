//! `uupl.sim`: the tabletop task, the simulated person and the accuracy metric.

use pyo3::prelude::*;
use uupl_sim::{SimulatedPerson, Tabletop, Task};

use crate::convert;
use crate::errors::{invalid, OrPy};

/// Simulation 2, tabletop importance: three weighted 2-D Gaussian hills on ``[-5, 5]^2``;
/// accuracy on the 101 x 101 grid of step 0.1.
#[pyclass(name = "Tabletop", module = "uupl", frozen)]
pub struct PyTabletop;

#[pymethods]
impl PyTabletop {
    #[new]
    fn new() -> Self {
        Self
    }

    /// Ground-truth reward at the rows of ``X`` (n, 2).
    #[allow(non_snake_case)]
    fn reward<'py>(
        &self,
        py: Python<'py>,
        X: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, numpy::PyArray1<f64>>> {
        let (x, d) = convert::points("X", X, Some(2))?;
        if d != 2 {
            return Err(invalid(format!("X must have 2 columns, got {d}")));
        }
        uupl_core::Points::named("X", &x, 2).py()?;
        Ok(convert::array1(
            py,
            x.chunks(2).map(|p| Tabletop.reward(p)).collect(),
        ))
    }

    /// ``[[-5, 5], [-5, 5]]``.
    #[getter]
    fn bounds<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
        convert::array2(
            py,
            Tabletop
                .bounds()
                .iter()
                .flat_map(|&(a, b)| [a, b])
                .collect(),
            2,
            2,
        )
    }

    /// The evaluation grid (10201, 2); row ``101 i + j`` is ``(-5 + 0.1 i, -5 + 0.1 j)``.
    fn grid<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
        convert::array2(py, Tabletop.grid(), 101 * 101, 2)
    }

    /// ``(101, 101)``.
    #[getter]
    fn grid_shape(&self) -> (usize, usize) {
        (101, 101)
    }

    /// ``max R - min R`` on the grid.
    #[getter]
    fn reward_range(&self) -> f64 {
        Tabletop.reward_range()
    }
}

/// A simulated person: picks the better option (or, with ``noise``, the first with
/// probability ``Phi(gap / (noise * range))``) and a level from ``|gap| / range`` with
/// ``cuts`` between levels 1 | 2 | 3 | 4.
#[pyclass(name = "SimulatedPerson", module = "uupl")]
pub struct PyPerson {
    inner: SimulatedPerson,
}

#[pymethods]
impl PyPerson {
    #[new]
    #[pyo3(signature = (reward_range, cuts=uupl_sim::DEFAULT_LEVEL_CUTS, noise=None, seed=0))]
    fn new(reward_range: f64, cuts: [f64; 3], noise: Option<f64>, seed: u64) -> PyResult<Self> {
        let mut p = SimulatedPerson::new(reward_range, cuts, seed).py()?;
        if let Some(n) = noise {
            p = p.with_noise(n).py()?;
        }
        Ok(Self { inner: p })
    }

    /// Answers a query with rewards ``ra`` and ``rb``: ``(first_wins, level)``.
    fn answer(&mut self, ra: f64, rb: f64) -> (bool, u8) {
        let a = self.inner.answer(ra, rb);
        (a.first_wins, a.level.number())
    }

    /// The level given to a reward gap.
    fn level_for(&self, gap: f64) -> u8 {
        self.inner.level_for(gap).number()
    }
}

/// Pearson's r of two 1-D arrays (the paper's accuracy).
#[pyfunction]
pub fn pearson(a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<f64> {
    let (x, y) = (convert::vector("a", a)?, convert::vector("b", b)?);
    uupl_sim::pearson(&x, &y).py()
}
