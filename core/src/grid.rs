//! Grid descriptors: per-axis bin centers and the row-major 3-D voxel grid.
//!
//! Bin centers are `linspace(lo, hi, n)` with both ends included, and the 3-D grid is flattened
//! row-major, `flat = ix*ny*nz + iy*nz + iz`, the layout of the published checkpoints. A
//! [`FixedGrid`] knows its shape at compile time and sizes its [`Heatmap`] storage by type; it
//! converts to the runtime [`Grid3`] that every function of the crate works on.
//!
//! ```
//! use actionmap_core::{Axis, Grid3, grid::preset};
//! let grid = Grid3::cube(Axis::new(-1.0, 1.0, 5)?, [2, 3, 4])?;
//! assert_eq!(grid.bins(), 2 * 3 * 4);
//! assert_eq!(grid.ravel([1, 2, 3]), Some(23));
//! assert_eq!(grid.center(23), Some([1.0, 1.0, 1.0]));
//! assert_eq!(preset::LIBERO_OFT.trans, [48, 48, 24]);
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Largest bin count on one axis (keeps per-axis scratch fixed-size).
pub const MAX_AXIS_BINS: usize = 256;

/// One axis of bins: `n` centers from `lo` to `hi` inclusive, optionally periodic.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Axis {
    lo: f32,
    hi: f32,
    n: u16,
    periodic: bool,
}

impl Axis {
    /// A non-periodic axis; `lo < hi`, both finite and `hi - lo` finite too,
    /// `1 <= n <= MAX_AXIS_BINS`.
    pub fn new(lo: f32, hi: f32, n: usize) -> Result<Self> {
        let ok = lo.is_finite()
            && hi.is_finite()
            && lo < hi
            && (hi - lo).is_finite()
            && (1..=MAX_AXIS_BINS).contains(&n);
        match u16::try_from(n) {
            Ok(n16) if ok => Ok(Axis {
                lo,
                hi,
                n: n16,
                periodic: false,
            }),
            _ => Err(Error::InvalidAxis { lo, hi, n }),
        }
    }

    /// The symmetric axis `[-(1 + pad), 1 + pad]` over normalized action units.
    pub fn padded(pad: f32, n: usize) -> Result<Self> {
        if !(pad.is_finite() && pad >= 0.0) {
            return Err(Error::InvalidParameter {
                name: "pad",
                value: pad,
            });
        }
        Axis::new(-1.0 - pad, 1.0 + pad, n)
    }

    /// The same axis, periodic with period `hi - lo` (its ends are the same angle).
    #[must_use]
    pub fn periodic(mut self, periodic: bool) -> Self {
        self.periodic = periodic;
        self
    }

    /// Re-checks the invariants (used on deserialized headers).
    pub fn validate(&self) -> Result<()> {
        Axis::new(self.lo, self.hi, self.len()).map(|_| ())
    }

    /// Lower bound (first center).
    pub fn lo(&self) -> f32 {
        self.lo
    }

    /// Upper bound (last center).
    pub fn hi(&self) -> f32 {
        self.hi
    }

    /// Number of bins.
    pub fn len(&self) -> usize {
        usize::from(self.n)
    }

    /// Always false: an axis has at least one bin.
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Whether the axis wraps around (rotation angles).
    pub fn is_periodic(&self) -> bool {
        self.periodic
    }

    /// Spacing between neighbouring centers (0 for a single bin).
    pub fn step(&self) -> f32 {
        if self.n > 1 {
            (self.hi - self.lo) / f32::from(self.n - 1)
        } else {
            0.0
        }
    }

    /// Center of bin `i` (`linspace` semantics; a single bin sits at `lo`).
    pub fn center(&self, i: usize) -> f32 {
        self.lo + self.step() * i as f32
    }

    /// Period of a periodic axis, `hi - lo`.
    pub fn period(&self) -> f32 {
        self.hi - self.lo
    }

    /// Distance between two points on this axis, wrapped when the axis is periodic.
    pub fn distance(&self, a: f32, b: f32) -> f32 {
        let d = libm::fabsf(a - b);
        if self.periodic {
            let p = self.period();
            let d = libm::fmodf(d, p);
            if d > p - d {
                p - d
            } else {
                d
            }
        } else {
            d
        }
    }

    /// Angle in `[-pi, pi]` of a point of a periodic axis (`lo` maps to `-pi`).
    pub fn angle(&self, u: f32) -> f32 {
        // Divided first: `TAU * (u - lo)` overflows for periods beyond f32::MAX / TAU.
        core::f32::consts::TAU * ((u - self.lo) / self.period()) - core::f32::consts::PI
    }

    /// Point of the axis for an angle in `[-pi, pi]`; inverse of [`Axis::angle`].
    pub fn from_angle(&self, theta: f32) -> f32 {
        // Divided first, as in `angle`.
        self.lo + self.period() * ((theta + core::f32::consts::PI) / core::f32::consts::TAU)
    }

    /// Clamps a value into `[lo, hi]` (a periodic axis wraps it instead).
    pub fn clamp(&self, u: f32) -> f32 {
        if self.periodic {
            let p = self.period();
            let r = libm::fmodf(u - self.lo, p);
            let r = if r < 0.0 { r + p } else { r };
            self.lo + r
        } else {
            u.clamp(self.lo, self.hi)
        }
    }

    /// Index of the bin whose center is nearest to `u` (after clamping or wrapping).
    pub fn nearest(&self, u: f32) -> usize {
        let step = self.step();
        if step == 0.0 {
            return 0;
        }
        let t = libm::roundf((self.clamp(u) - self.lo) / step);
        let last = self.len() - 1;
        // The periodic ends are one angle; report the lower end for values that round past `hi`.
        let i = if t <= 0.0 { 0 } else { (t as usize).min(last) };
        if self.periodic && i == last && last > 0 {
            0
        } else {
            i
        }
    }
}

/// A runtime 3-D grid of voxels, flattened row-major.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Grid3 {
    axes: [Axis; 3],
}

impl Grid3 {
    /// A grid from three axes.
    pub fn new(axes: [Axis; 3]) -> Self {
        Grid3 { axes }
    }

    /// Three axes with the bounds and periodicity of `axis` and the given bin counts.
    pub fn cube(axis: Axis, n: [usize; 3]) -> Result<Self> {
        let make = |n| Axis::new(axis.lo, axis.hi, n).map(|a| a.periodic(axis.periodic));
        Ok(Grid3 {
            axes: [make(n[0])?, make(n[1])?, make(n[2])?],
        })
    }

    /// Re-checks every axis (used on deserialized headers).
    pub fn validate(&self) -> Result<()> {
        self.axes.iter().try_for_each(Axis::validate)
    }

    /// The three axes.
    pub fn axes(&self) -> &[Axis; 3] {
        &self.axes
    }

    /// Bin counts `[nx, ny, nz]`.
    pub fn shape(&self) -> [usize; 3] {
        self.axes.map(|a| a.len())
    }

    /// Total number of voxels.
    pub fn bins(&self) -> usize {
        let [nx, ny, nz] = self.shape();
        nx * ny * nz
    }

    /// Flat index of `[ix, iy, iz]`, or `None` out of range.
    pub fn ravel(&self, i: [usize; 3]) -> Option<usize> {
        let [nx, ny, nz] = self.shape();
        (i[0] < nx && i[1] < ny && i[2] < nz).then(|| (i[0] * ny + i[1]) * nz + i[2])
    }

    /// `[ix, iy, iz]` of a flat index, or `None` out of range.
    pub fn unravel(&self, flat: usize) -> Option<[usize; 3]> {
        let [_, ny, nz] = self.shape();
        (flat < self.bins()).then(|| [flat / (ny * nz), (flat / nz) % ny, flat % nz])
    }

    /// Center of a flat voxel index, or `None` out of range.
    pub fn center(&self, flat: usize) -> Option<[f32; 3]> {
        let i = self.unravel(flat)?;
        Some([
            self.axes[0].center(i[0]),
            self.axes[1].center(i[1]),
            self.axes[2].center(i[2]),
        ])
    }

    /// Flat index of the voxel nearest to `u`.
    pub fn nearest(&self, u: [f32; 3]) -> usize {
        let i = [
            self.axes[0].nearest(u[0]),
            self.axes[1].nearest(u[1]),
            self.axes[2].nearest(u[2]),
        ];
        let [_, ny, nz] = self.shape();
        (i[0] * ny + i[1]) * nz + i[2]
    }

    /// Clamps (or wraps, on periodic axes) a point into the grid.
    pub fn clamp(&self, u: [f32; 3]) -> [f32; 3] {
        [
            self.axes[0].clamp(u[0]),
            self.axes[1].clamp(u[1]),
            self.axes[2].clamp(u[2]),
        ]
    }
}

/// A grid whose shape is part of its type; converts to [`Grid3`] for the shared implementation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FixedGrid<const NX: usize, const NY: usize, const NZ: usize> {
    grid: Grid3,
}

impl<const NX: usize, const NY: usize, const NZ: usize> FixedGrid<NX, NY, NZ> {
    /// Number of voxels, known at compile time.
    pub const BINS: usize = NX * NY * NZ;

    /// The grid over `[lo, hi]` on every axis.
    pub fn new(lo: f32, hi: f32, periodic: bool) -> Result<Self> {
        let axis = Axis::new(lo, hi, 1)?.periodic(periodic);
        Ok(FixedGrid {
            grid: Grid3::cube(axis, [NX, NY, NZ])?,
        })
    }

    /// The runtime descriptor every decoder takes.
    pub fn grid(&self) -> &Grid3 {
        &self.grid
    }

    /// A zeroed heatmap of exactly this grid's size.
    pub fn heatmap(&self) -> Heatmap<NX, NY, NZ> {
        Heatmap::zeroed()
    }
}

/// Logits or probabilities over a [`FixedGrid`], stored row-major in a nested array.
#[derive(Debug, Clone, PartialEq)]
pub struct Heatmap<const NX: usize, const NY: usize, const NZ: usize> {
    /// `cells[ix][iy][iz]`.
    pub cells: [[[f32; NZ]; NY]; NX],
}

impl<const NX: usize, const NY: usize, const NZ: usize> Heatmap<NX, NY, NZ> {
    /// All zeros.
    pub fn zeroed() -> Self {
        Heatmap {
            cells: [[[0.0; NZ]; NY]; NX],
        }
    }

    /// The flat row-major view the decoders take.
    pub fn as_flat(&self) -> &[f32] {
        self.cells.as_flattened().as_flattened()
    }

    /// The flat row-major view, mutable (for a forward pass to write into).
    pub fn as_flat_mut(&mut self) -> &mut [f32] {
        self.cells.as_flattened_mut().as_flattened_mut()
    }
}

/// The grid configurations of the paper.
pub mod preset {
    use super::FixedGrid;

    /// A translation + rotation grid pairing with its Gaussian-blob sigma.
    #[derive(Debug, Clone, Copy, PartialEq)]
    pub struct Preset {
        /// Short name, as used on command lines.
        pub name: &'static str,
        /// Translation bins `[nx, ny, nz]`.
        pub trans: [usize; 3],
        /// Rotation bins `[nr, np, ny]`.
        pub rot: [usize; 3],
        /// Gaussian-blob sigma in normalized units.
        pub sigma: f32,
    }

    /// LIBERO with OpenVLA-OFT: 48x48x24 + 24^3, sigma 0.1 (the headline configuration).
    pub const LIBERO_OFT: Preset = Preset {
        name: "libero-oft",
        trans: [48, 48, 24],
        rot: [24, 24, 24],
        sigma: 0.1,
    };
    /// Real-world Franka with OpenVLA-OFT: 48^3 + 16^3, sigma 0.1.
    pub const FRANKA_OFT: Preset = Preset {
        name: "franka-oft",
        trans: [48, 48, 48],
        rot: [16, 16, 16],
        sigma: 0.1,
    };
    /// pi0.5 (LIBERO and Franka): 64^3 + 48^3, sigma 0.15.
    pub const PI05: Preset = Preset {
        name: "pi05",
        trans: [64, 64, 64],
        rot: [48, 48, 48],
        sigma: 0.15,
    };
    /// The coarse ablation grid (also the released code's default): 32x32x16 + 16^3.
    pub const ABLATION_COARSE: Preset = Preset {
        name: "coarse",
        trans: [32, 32, 16],
        rot: [16, 16, 16],
        sigma: 0.1,
    };
    /// The fine ablation grid: 64x64x48 + 48^3.
    pub const ABLATION_FINE: Preset = Preset {
        name: "fine",
        trans: [64, 64, 48],
        rot: [48, 48, 48],
        sigma: 0.1,
    };
    /// Every preset, for lookup by name.
    pub const ALL: [Preset; 5] = [LIBERO_OFT, FRANKA_OFT, PI05, ABLATION_COARSE, ABLATION_FINE];

    /// The preset called `name`, if any.
    pub fn by_name(name: &str) -> Option<Preset> {
        ALL.into_iter().find(|p| p.name == name)
    }

    /// LIBERO/OFT translation grid type.
    pub type LiberoTrans = FixedGrid<48, 48, 24>;
    /// LIBERO/OFT rotation grid type.
    pub type LiberoRot = FixedGrid<24, 24, 24>;
    /// Franka/OFT translation grid type.
    pub type FrankaTrans = FixedGrid<48, 48, 48>;
    /// Franka/OFT rotation grid type.
    pub type FrankaRot = FixedGrid<16, 16, 16>;
    /// pi0.5 translation grid type.
    pub type Pi05Trans = FixedGrid<64, 64, 64>;
    /// pi0.5 rotation grid type.
    pub type Pi05Rot = FixedGrid<48, 48, 48>;
    /// Coarse ablation translation grid type.
    pub type CoarseTrans = FixedGrid<32, 32, 16>;
    /// Coarse ablation rotation grid type.
    pub type CoarseRot = FixedGrid<16, 16, 16>;
    /// Fine ablation translation grid type.
    pub type FineTrans = FixedGrid<64, 64, 48>;
    /// Fine ablation rotation grid type.
    pub type FineRot = FixedGrid<48, 48, 48>;
}
