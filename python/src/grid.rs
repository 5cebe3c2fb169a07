//! `Grid`: the core's row-major 3-D voxel grid (`linspace` bin centers, optionally periodic).

use actionmap_core::{Axis, Grid3};
use pyo3::prelude::*;

use crate::arrays::{self, F32Array};
use crate::error;

/// A 3-D voxel grid: per axis `linspace(lo, hi, n)` centers, flattened row-major
/// (`flat = ix*ny*nz + iy*nz + iz`).
#[pyclass(frozen, eq, module = "actionmap._native")]
#[derive(Clone, PartialEq)]
pub struct Grid {
    /// The core's grid.
    pub grid: Grid3,
}

fn axis(lo: f32, hi: f32, n: usize, periodic: bool) -> PyResult<Axis> {
    Axis::new(lo, hi, n)
        .map(|a| a.periodic(periodic))
        .map_err(|e| error::core("grid axis", e))
}

#[pymethods]
impl Grid {
    /// A grid over `[lo, hi]` on every axis with `shape = (nx, ny, nz)` bins.
    #[new]
    #[pyo3(signature = (shape, lo = -1.0, hi = 1.0, periodic = false))]
    fn new(shape: [usize; 3], lo: f32, hi: f32, periodic: bool) -> PyResult<Self> {
        let a = axis(lo, hi, 1, periodic)?;
        let grid = Grid3::cube(a, shape).map_err(|e| error::core("grid", e))?;
        Ok(Grid { grid })
    }

    /// A grid from three `(lo, hi, n)` axes (all periodic or not).
    #[staticmethod]
    #[pyo3(signature = (axes, periodic = false))]
    fn from_axes(axes: [(f32, f32, usize); 3], periodic: bool) -> PyResult<Self> {
        let [x, y, z] = axes;
        Ok(Grid {
            grid: Grid3::new([
                axis(x.0, x.1, x.2, periodic)?,
                axis(y.0, y.1, y.2, periodic)?,
                axis(z.0, z.1, z.2, periodic)?,
            ]),
        })
    }

    /// A translation grid over the padded range `[-1 - pad, 1 + pad]`.
    #[staticmethod]
    fn padded(shape: [usize; 3], pad: f32) -> PyResult<Self> {
        let a = Axis::padded(pad, 1).map_err(|e| error::core("grid", e))?;
        let grid = Grid3::cube(a, shape).map_err(|e| error::core("grid", e))?;
        Ok(Grid { grid })
    }

    /// Bins per axis, `(nx, ny, nz)`.
    #[getter]
    fn shape(&self) -> [usize; 3] {
        self.grid.shape()
    }

    /// Total number of voxels.
    #[getter]
    fn bins(&self) -> usize {
        self.grid.bins()
    }

    /// `(lo, hi, n)` of each axis.
    #[getter]
    fn axes(&self) -> Vec<(f32, f32, usize)> {
        self.grid
            .axes()
            .iter()
            .map(|a| (a.lo(), a.hi(), a.len()))
            .collect()
    }

    /// Whether the axes wrap around (rotation angles).
    #[getter]
    fn periodic(&self) -> bool {
        self.grid.axes()[0].is_periodic()
    }

    /// The centers of axis `axis` (0, 1 or 2), `[n]` float32.
    fn axis_centers<'py>(&self, py: Python<'py>, axis: usize) -> PyResult<F32Array<'py>> {
        let a = self
            .grid
            .axes()
            .get(axis)
            .ok_or_else(|| error::error(format!("axis {axis} out of range 0..3")))?;
        let c: Vec<f32> = (0..a.len()).map(|i| a.center(i)).collect();
        arrays::array(py, c, &[a.len()])
    }

    /// Every bin center, `[bins, 3]` float32 in flat (row-major) order: the exported
    /// `trans_centers` / `rot_centers` buffers.
    fn centers<'py>(&self, py: Python<'py>) -> PyResult<F32Array<'py>> {
        let c: Vec<f32> = (0..self.grid.bins())
            .flat_map(|i| self.grid.center(i).unwrap_or([f32::NAN; 3]))
            .collect();
        arrays::array(py, c, &[self.grid.bins(), 3])
    }

    /// Flat index of the voxel nearest to `point` (clamped, or wrapped on a periodic grid).
    fn nearest(&self, point: [f32; 3]) -> usize {
        self.grid.nearest(point)
    }

    fn __repr__(&self) -> String {
        let ax: Vec<String> = self
            .grid
            .axes()
            .iter()
            .map(|a| format!("({}, {}, {})", a.lo(), a.hi(), a.len()))
            .collect();
        format!(
            "Grid.from_axes([{}], periodic={})",
            ax.join(", "),
            if self.periodic() { "True" } else { "False" }
        )
    }
}
