//! The Gaussian-blob target of the paper's eq. (1), computed separably.
//!
//! `q(b) = softmax_b(-||b - a||^2 / (2 sigma^2))` over all voxels. The squared distance is a sum
//! over axes, so `q` is the outer product of three normalized 1-D blobs: the target costs
//! `nx + ny + nz` exponentials, never one per voxel, and is never materialized unless asked. On a
//! periodic axis the distance wraps (`min(|d|, P - |d|)`).
//!
//! ```
//! use actionmap_core::{Axis, Grid3, Blob};
//! let grid = Grid3::cube(Axis::new(-1.0, 1.0, 5)?, [5, 5, 3])?;
//! let q = Blob::new(&grid, [0.5, -0.5, 0.0], 0.1)?;
//! let mut dense = [0.0f32; 75];
//! q.fill(&mut dense)?;
//! assert!((dense.iter().sum::<f32>() - 1.0).abs() < 1e-6);
//! let peak = grid.nearest([0.5, -0.5, 0.0]);
//! assert!(dense[peak] > 0.99);
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use crate::error::{Error, Result, What};
use crate::grid::{Axis, Grid3, MAX_AXIS_BINS};

/// A separable Gaussian-blob target over a [`Grid3`].
#[derive(Debug, Clone)]
pub struct Blob {
    weights: [[f32; MAX_AXIS_BINS]; 3],
    shape: [usize; 3],
}

/// One normalized 1-D blob on `axis` centered at `center`, written into `out[..axis.len()]`.
fn blob_1d(axis: &Axis, center: f32, sigma: f32, out: &mut [f32; MAX_AXIS_BINS]) {
    let n = axis.len();
    let inv = -0.5 / (sigma * sigma);
    // Beyond the ends of a linear axis, measure from the nearest end: with `excess` the distance
    // from `center` to the axis, `d^2 - excess^2 = e (e + 2 excess)` for `e` the distance to that
    // end. Squaring the full distance instead loses every digit far outside the grid (and
    // overflows to inf - inf = NaN beyond ~1e19).
    let (point, excess) = if axis.is_periodic() {
        (center, 0.0)
    } else {
        let inside = axis.clamp(center);
        (inside, libm::fabsf(center - inside))
    };
    let mut dmin = f32::INFINITY;
    let mut overflow = false;
    for (i, w) in out.iter_mut().take(n).enumerate() {
        let e = axis.distance(axis.center(i), point);
        *w = if e > 0.0 { e * (e + 2.0 * excess) } else { 0.0 };
        overflow |= w.is_infinite();
        dmin = dmin.min(*w);
    }
    if overflow {
        // Distances past ~1.8e19 (axes near +-1e38) square beyond f32, and inf - inf would give
        // every bin the same weight, a uniform target: in f64 they stay finite.
        blob_1d_wide(axis, point, excess, sigma, out);
        return flush_and_normalize(out, n);
    }
    // Subtracting the smallest squared distance keeps the largest weight at exp(0) = 1. The bins
    // at that distance get exactly 1, so a sigma whose square underflows (inv = -inf) or
    // overflows (inv = -0) never forms 0 * inf.
    for w in out.iter_mut().take(n) {
        let x = *w - dmin;
        *w = if x > 0.0 {
            libm::expf(inv * x.min(f32::MAX))
        } else {
            1.0
        };
    }
    flush_and_normalize(out, n);
}

/// [`blob_1d`]'s unnormalized weights with the squared distances in f64, for distances whose
/// squares overflow f32.
fn blob_1d_wide(axis: &Axis, point: f32, excess: f32, sigma: f32, out: &mut [f32; MAX_AXIS_BINS]) {
    let n = axis.len();
    let inv = -0.5 / (f64::from(sigma) * f64::from(sigma));
    let mut squares = [0.0f64; MAX_AXIS_BINS];
    let mut dmin = f64::INFINITY;
    for (i, sq) in squares.iter_mut().take(n).enumerate() {
        let e = f64::from(axis.distance(axis.center(i), point));
        *sq = if e > 0.0 {
            e * (e + 2.0 * f64::from(excess))
        } else {
            0.0
        };
        dmin = dmin.min(*sq);
    }
    for (w, sq) in out.iter_mut().zip(&squares).take(n) {
        let x = sq - dmin;
        *w = if x > 0.0 {
            libm::exp(inv * x) as f32
        } else {
            1.0
        };
    }
}

/// Flushes weights below [`FLUSH`] of the peak (which is 1) to 0 and normalizes the first `n`.
fn flush_and_normalize(out: &mut [f32; MAX_AXIS_BINS], n: usize) {
    // Weights below 1e-10 of the peak are flushed to 0 (then renormalized): a product of three
    // normalized factors (each >= 1e-10 / 256) then stays a normal float or is exactly 0.
    // Subnormal products cost ~100x per operation on x86 in the loss passes; the change of any
    // mass is below 1e-10 * n.
    let mut kept = 0.0;
    for w in out.iter_mut().take(n) {
        if *w < FLUSH {
            *w = 0.0;
        }
        kept += *w;
    }
    for w in out.iter_mut().take(n) {
        *w /= kept;
    }
}

/// Relative weight below which a 1-D factor is 0 (the largest weight is 1 before normalizing).
const FLUSH: f32 = 1e-10;

impl Blob {
    /// The target for a ground-truth point `a` (normalized units) with width `sigma`.
    pub fn new(grid: &Grid3, a: [f32; 3], sigma: f32) -> Result<Self> {
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(Error::InvalidParameter {
                name: "sigma",
                value: sigma,
            });
        }
        if let Some(index) = a.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFinite {
                what: What::Action,
                index,
            });
        }
        let mut weights = [[0.0; MAX_AXIS_BINS]; 3];
        for ((axis, w), &c) in grid.axes().iter().zip(weights.iter_mut()).zip(a.iter()) {
            blob_1d(axis, c, sigma, w);
        }
        Ok(Blob {
            weights,
            shape: grid.shape(),
        })
    }

    /// The normalized 1-D factor of axis `axis` (0, 1 or 2).
    pub fn factor(&self, axis: usize) -> &[f32] {
        match (self.weights.get(axis), self.shape.get(axis)) {
            (Some(w), Some(&n)) => w.get(..n).unwrap_or(&[]),
            _ => &[],
        }
    }

    /// Number of voxels of the grid the target was built for.
    pub fn bins(&self) -> usize {
        self.shape.iter().product()
    }

    /// Calls `f(flat, q)` for every voxel in row-major order.
    pub fn for_each(&self, mut f: impl FnMut(usize, f32)) {
        let (fx, fy, fz) = (self.factor(0), self.factor(1), self.factor(2));
        let mut flat = 0;
        for &gx in fx {
            for &gy in fy {
                let gxy = gx * gy;
                for &gz in fz {
                    f(flat, gxy * gz);
                    flat += 1;
                }
            }
        }
    }

    /// Target mass of one voxel, 0 out of range.
    pub fn prob(&self, flat: usize) -> f32 {
        let [_, ny, nz] = self.shape;
        let (ix, iy, iz) = (
            flat / (ny * nz).max(1),
            (flat / nz.max(1)) % ny.max(1),
            flat % nz.max(1),
        );
        match (
            self.factor(0).get(ix),
            self.factor(1).get(iy),
            self.factor(2).get(iz),
        ) {
            (Some(x), Some(y), Some(z)) if flat < self.bins() => x * y * z,
            _ => 0.0,
        }
    }

    /// Writes the dense target into `out` (length = number of voxels).
    pub fn fill(&self, out: &mut [f32]) -> Result<()> {
        self.check_len(out.len())?;
        for (row, gxy) in out.chunks_exact_mut(self.shape[2].max(1)).zip(self.pairs()) {
            for (o, &gz) in row.iter_mut().zip(self.factor(2)) {
                *o = gxy * gz;
            }
        }
        Ok(())
    }

    /// `sum_b q(b) z(b)` for logits `z`, without materializing `q`.
    pub fn dot(&self, z: &[f32]) -> Result<f32> {
        self.dot_shifted(z, 0.0)
    }

    /// `sum_b q(b) (z(b) - shift)`: with `shift = max z` it stays exact for huge logits, since
    /// `q` sums to 1.
    #[inline(always)]
    pub fn dot_shifted(&self, z: &[f32], shift: f32) -> Result<f32> {
        self.check_len(z.len())?;
        let fz = self.factor(2);
        let mut total = 0.0;
        for (row, gxy) in z.chunks_exact(self.shape[2].max(1)).zip(self.pairs()) {
            if gxy == 0.0 {
                continue;
            }
            // A bin without target mass adds nothing, even where `v - shift` overflows to -inf.
            let r: f32 = row
                .iter()
                .zip(fz)
                .map(|(&v, &g)| if g > 0.0 { g * (v - shift) } else { 0.0 })
                .sum();
            total += gxy * r;
        }
        Ok(total)
    }

    /// Entropy of the target in nats: the sum of its three factors' entropies.
    pub fn entropy(&self) -> f32 {
        (0..3)
            .map(|a| {
                self.factor(a)
                    .iter()
                    .filter(|&&p| p > 0.0)
                    .map(|&p| -p * libm::logf(p))
                    .sum::<f32>()
            })
            .sum()
    }

    /// `z = scale * (a * z - q)` without materializing `q`, row by row (vectorizable): the
    /// soft cross-entropy's gradient from `a * z = softmax(z)`.
    #[inline(always)]
    pub fn sub_from_scaled(&self, z: &mut [f32], a: f32, scale: f32) -> Result<()> {
        self.check_len(z.len())?;
        let fz = self.factor(2);
        for (row, gxy) in z.chunks_exact_mut(self.shape[2].max(1)).zip(self.pairs()) {
            for (v, &g) in row.iter_mut().zip(fz) {
                *v = scale * (a * *v - gxy * g);
            }
        }
        Ok(())
    }

    /// `gx * gy` for every `(ix, iy)` in row-major order.
    fn pairs(&self) -> impl Iterator<Item = f32> + '_ {
        let fy = self.factor(1);
        self.factor(0)
            .iter()
            .flat_map(move |&gx| fy.iter().map(move |&gy| gx * gy))
    }

    fn check_len(&self, actual: usize) -> Result<()> {
        let expected = self.bins();
        if actual == expected {
            Ok(())
        } else {
            Err(Error::Length {
                what: What::Target,
                expected,
                actual,
            })
        }
    }
}
