//! Deterministic synthetic logits, for demos, benchmarks, tests and simulated policies.
//!
//! A seeded SplitMix64 generator, heatmaps shaped like a trained head's (a log Gaussian blob
//! around a chosen point plus noise), and the adversarial orderings that stress top-k selection.
//! Everything is reproducible from the seed on any target.
//!
//! ```
//! use actionmap_core::{synth, Axis, Decoder, Grid3, TopK};
//! let grid = Grid3::cube(Axis::new(-1.0, 1.0, 16)?, [16, 16, 8])?;
//! let mut rng = synth::Rng::new(7);
//! let mut z = vec![0.0; grid.bins()];
//! synth::blob_logits(&grid, [0.3, -0.2, 0.5], 0.1, 0.5, &mut rng, &mut z)?;
//! let u = Decoder::default().decode(&grid, &z, &mut TopK::<16, 64>::new())?;
//! assert!((u[0] - 0.3).abs() < 0.1 && (u[1] + 0.2).abs() < 0.1 && (u[2] - 0.5).abs() < 0.1);
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use crate::error::{Error, Result, What};
use crate::grid::{Grid3, MAX_AXIS_BINS};

/// SplitMix64: tiny, fast, and good enough for synthetic data.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    /// The generator's state; `Rng::new(state)` resumes the same stream (checkpoints).
    pub fn state(&self) -> u64 {
        self.0
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f32 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        libm::sqrtf(-2.0 * libm::logf(u1)) * libm::cosf(core::f32::consts::TAU * u2)
    }
}

/// Orderings of logits that stress a selection algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// A blob heatmap with noise, like a trained head's output.
    Random,
    /// Strictly increasing with the flat index.
    Ascending,
    /// Strictly decreasing with the flat index.
    Descending,
    /// Every logit equal.
    AllEqual,
}

impl Order {
    /// All orderings, random first.
    pub const ALL: [Order; 4] = [
        Order::Random,
        Order::Ascending,
        Order::Descending,
        Order::AllEqual,
    ];

    /// Short name for tables and file names.
    pub fn name(self) -> &'static str {
        match self {
            Order::Random => "random",
            Order::Ascending => "ascending",
            Order::Descending => "descending",
            Order::AllEqual => "all-equal",
        }
    }
}

/// Log-blob logits `-||c - p||^2 / (2 sigma^2) + noise * N(0, 1)` over `grid`, into `out`.
pub fn blob_logits(
    grid: &Grid3,
    p: [f32; 3],
    sigma: f32,
    noise: f32,
    rng: &mut Rng,
    out: &mut [f32],
) -> Result<()> {
    if out.len() != grid.bins() {
        return Err(Error::Length {
            what: What::Output,
            expected: grid.bins(),
            actual: out.len(),
        });
    }
    if !(sigma.is_finite() && sigma > 0.0) {
        return Err(Error::InvalidParameter {
            name: "sigma",
            value: sigma,
        });
    }
    let mut terms = [[0.0f32; MAX_AXIS_BINS]; 3];
    for ((axis, t), &c) in grid.axes().iter().zip(terms.iter_mut()).zip(p.iter()) {
        for (i, v) in t.iter_mut().take(axis.len()).enumerate() {
            let d = axis.distance(axis.center(i), c);
            *v = -0.5 * d * d / (sigma * sigma);
        }
    }
    let [nx, ny, nz] = grid.shape();
    let [tx, ty, tz] = &terms;
    let mut cells = out.iter_mut();
    for &a in tx.iter().take(nx) {
        for &b in ty.iter().take(ny) {
            for (&c, o) in tz.iter().take(nz).zip(cells.by_ref()) {
                *o = a + b + c + noise * rng.normal();
            }
        }
    }
    Ok(())
}

/// Logits in the given [`Order`]; `Random` is a blob at a random point of the grid.
pub fn ordered_logits(grid: &Grid3, order: Order, rng: &mut Rng, out: &mut [f32]) -> Result<()> {
    let n = out.len() as f32;
    match order {
        Order::Random => {
            let p = grid.axes().map(|a| rng.range(a.lo(), a.hi()));
            return blob_logits(grid, p, 0.1, 0.5, rng, out);
        }
        Order::Ascending => out
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = i as f32 / n),
        Order::Descending => out
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = 1.0 - i as f32 / n),
        Order::AllEqual => out.iter_mut().for_each(|v| *v = 0.25),
    }
    if out.len() == grid.bins() {
        Ok(())
    } else {
        Err(Error::Length {
            what: What::Output,
            expected: grid.bins(),
            actual: out.len(),
        })
    }
}
