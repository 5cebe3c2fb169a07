//! Decoders: from a branch's logits to one point of its grid, chosen at run time.
//!
//! Every decoder of the paper's ablation: top-k soft-argmax (eq. 3; default k = 10, T = 1),
//! full-grid soft-argmax at a temperature, the unweighted mean of the top-k centers, and hard
//! argmax. On a periodic axis every weighted mean is a circular mean (`atan2` of the weighted
//! sines and cosines). Decoders have a compact text form that parses and prints:
//! `topk:10:1.0`, `softargmax:0.3`, `mean:100`, `argmax`; `:fast` after a soft decoder selects
//! [`math::exp_fast`], within an ulp of the exact `exp` and about 3x faster in the full-grid
//! soft-argmax.
//!
//! ```
//! use actionmap_core::{Axis, Decoder, Grid3, TopK};
//! let grid = Grid3::cube(Axis::new(-1.0, 1.0, 3)?, [3, 1, 1])?;
//! let z = [0.0_f32, 2.0, 2.0];
//! let mut scratch = TopK::<16, 16>::new();
//! let d: Decoder = "topk:2:1.0".parse()?;
//! assert_eq!(d.decode(&grid, &z, &mut scratch)?, [0.5, -1.0, -1.0]);
//! assert_eq!(Decoder::Argmax.decode(&grid, &z, &mut scratch)?, [0.0, -1.0, -1.0]);
//! assert_eq!(d.to_string(), "topk:2:1.0");
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use core::fmt;
use core::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result, What};
use crate::grid::{Grid3, MAX_AXIS_BINS};
use crate::kernels::{Kernels, Portable};
use crate::math::{self, Exp};
use crate::topk::{argmax, Cand, TopK};

/// How a heatmap is turned into one point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Decoder {
    /// Softmax at temperature `temperature` over the `k` largest logits, weighted mean of their
    /// centers (the paper's default, k = 10, T = 1).
    TopK {
        /// Number of bins kept.
        k: u16,
        /// Softmax temperature.
        temperature: f32,
        /// Exponential used for the weights.
        exp: Exp,
    },
    /// Softmax at `temperature` over the whole grid, weighted mean of all centers.
    SoftArgmax {
        /// Softmax temperature.
        temperature: f32,
        /// Exponential used for the weights.
        exp: Exp,
    },
    /// Unweighted mean of the centers of the `k` largest logits.
    Mean {
        /// Number of bins kept.
        k: u16,
    },
    /// Center of the largest logit.
    Argmax,
}

impl Default for Decoder {
    fn default() -> Self {
        Decoder::TopK {
            k: 10,
            temperature: 1.0,
            exp: Exp::Exact,
        }
    }
}

/// The eleven decoders of the paper's ablation, default first.
pub const ABLATION: [Decoder; 11] = [
    Decoder::TopK {
        k: 10,
        temperature: 1.0,
        exp: Exp::Exact,
    },
    Decoder::SoftArgmax {
        temperature: 0.1,
        exp: Exp::Exact,
    },
    Decoder::SoftArgmax {
        temperature: 0.3,
        exp: Exp::Exact,
    },
    Decoder::SoftArgmax {
        temperature: 0.5,
        exp: Exp::Exact,
    },
    Decoder::SoftArgmax {
        temperature: 1.0,
        exp: Exp::Exact,
    },
    Decoder::TopK {
        k: 100,
        temperature: 1.0,
        exp: Exp::Exact,
    },
    Decoder::TopK {
        k: 1000,
        temperature: 1.0,
        exp: Exp::Exact,
    },
    Decoder::Mean { k: 10 },
    Decoder::Mean { k: 100 },
    Decoder::Mean { k: 1000 },
    Decoder::Argmax,
];

/// Weighted sums per axis: plain for linear axes, sine/cosine for periodic ones.
struct Mean3<'g> {
    grid: &'g Grid3,
    lin: [f32; 3],
    sin: [f32; 3],
    cos: [f32; 3],
    total: f32,
}

impl<'g> Mean3<'g> {
    fn new(grid: &'g Grid3) -> Self {
        Mean3 {
            grid,
            lin: [0.0; 3],
            sin: [0.0; 3],
            cos: [0.0; 3],
            total: 0.0,
        }
    }

    /// Adds weight `w` at the center of bin `i` of axis `a`.
    fn add_axis(&mut self, a: usize, i: usize, w: f32) {
        if let (Some(axis), Some(lin), Some(s), Some(c)) = (
            self.grid.axes().get(a),
            self.lin.get_mut(a),
            self.sin.get_mut(a),
            self.cos.get_mut(a),
        ) {
            if axis.is_periodic() {
                let theta = axis.angle(axis.center(i));
                *s += w * libm::sinf(theta);
                *c += w * libm::cosf(theta);
            } else {
                // The mean bin index, not the mean center: `w * center` overflows to +-inf (and
                // their sum to NaN) on axes with bounds near f32::MAX; indices are below 256.
                *lin += w * i as f32;
            }
        }
    }

    /// Adds weight `w` at the center of flat voxel `flat`.
    fn add_voxel(&mut self, flat: usize, w: f32) {
        if let Some(i) = self.grid.unravel(flat) {
            for (a, &ia) in i.iter().enumerate() {
                self.add_axis(a, ia, w);
            }
            self.total += w;
        }
    }

    fn finish(&self) -> [f32; 3] {
        let mut out = [0.0; 3];
        for (a, (o, axis)) in out.iter_mut().zip(self.grid.axes()).enumerate() {
            let (lin, s, c) = (self.lin.get(a), self.sin.get(a), self.cos.get(a));
            *o = match (lin, s, c) {
                (_, Some(&s), Some(&c)) if axis.is_periodic() => {
                    axis.from_angle(libm::atan2f(s, c))
                }
                (Some(&l), _, _) if self.total > 0.0 => {
                    axis.clamp(axis.lo() + axis.step() * (l / self.total))
                }
                _ => axis.center(0),
            };
        }
        out
    }
}

fn check_temperature(t: f32) -> Result<()> {
    if t.is_finite() && t > 0.0 {
        Ok(())
    } else {
        Err(Error::InvalidParameter {
            name: "temperature",
            value: t,
        })
    }
}

impl Decoder {
    /// The same decoder with exponential `exp` (soft decoders only; the others have none).
    pub fn with_exp(self, exp: Exp) -> Decoder {
        match self {
            Decoder::TopK { k, temperature, .. } => Decoder::TopK {
                k,
                temperature,
                exp,
            },
            Decoder::SoftArgmax { temperature, .. } => Decoder::SoftArgmax { temperature, exp },
            other => other,
        }
    }

    /// Checks parameters (k >= 1, finite positive temperature).
    pub fn validate(&self) -> Result<()> {
        match *self {
            Decoder::TopK { k, temperature, .. } => {
                check_temperature(temperature)?;
                if k == 0 {
                    return Err(Error::InvalidParameter {
                        name: "k",
                        value: 0.0,
                    });
                }
                Ok(())
            }
            Decoder::SoftArgmax { temperature, .. } => check_temperature(temperature),
            Decoder::Mean { k: 0 } => Err(Error::InvalidParameter {
                name: "k",
                value: 0.0,
            }),
            Decoder::Mean { .. } | Decoder::Argmax => Ok(()),
        }
    }

    /// Decodes `z` (one logit per voxel of `grid`, row-major) into a point of the grid, in
    /// normalized units. Errors on a length mismatch, NaN/inf logits, or a k too large.
    pub fn decode<const K: usize, const M: usize>(
        &self,
        grid: &Grid3,
        z: &[f32],
        scratch: &mut TopK<K, M>,
    ) -> Result<[f32; 3]> {
        self.decode_with(grid, z, scratch, &Portable)
    }

    /// [`Decoder::decode`] with `kernels` for the top-k selection's pass (the same point).
    pub fn decode_with<const K: usize, const M: usize>(
        &self,
        grid: &Grid3,
        z: &[f32],
        scratch: &mut TopK<K, M>,
        kernels: &impl Kernels,
    ) -> Result<[f32; 3]> {
        self.validate()?;
        check_len(grid, z)?;
        match *self {
            Decoder::TopK { k, .. } | Decoder::Mean { k } => {
                let sel = scratch.select_with(z, usize::from(k).min(z.len()), kernels)?;
                Ok(self.point(grid, sel))
            }
            Decoder::Argmax => {
                let i = argmax(z)?;
                grid.center(i).ok_or(Error::Length {
                    what: What::Logits,
                    expected: grid.bins(),
                    actual: z.len(),
                })
            }
            Decoder::SoftArgmax { temperature, exp } => Ok(soft_argmax(grid, z, temperature, exp)?),
        }
    }

    /// The point a top-k decoder (softmax-weighted) or a mean decoder (unweighted) makes of its
    /// selection `sel`; the other decoders select nothing and get the grid's first center.
    pub(crate) fn point(&self, grid: &Grid3, sel: &[Cand]) -> [f32; 3] {
        let mut mean = Mean3::new(grid);
        match *self {
            Decoder::TopK {
                temperature, exp, ..
            } => {
                let top = sel.iter().fold(f32::NEG_INFINITY, |m, c| m.max(c.value));
                for c in sel {
                    mean.add_voxel(c.index as usize, exp.exp((c.value - top) / temperature));
                }
            }
            Decoder::Mean { .. } => {
                for c in sel {
                    mean.add_voxel(c.index as usize, 1.0);
                }
            }
            Decoder::Argmax | Decoder::SoftArgmax { .. } => {}
        }
        mean.finish()
    }
}

pub(crate) fn check_len(grid: &Grid3, z: &[f32]) -> Result<()> {
    if z.len() == grid.bins() {
        Ok(())
    } else {
        Err(Error::Length {
            what: What::Logits,
            expected: grid.bins(),
            actual: z.len(),
        })
    }
}

/// Full-grid soft-argmax via per-axis marginals: `bins` exponentials, `3 * n` center terms.
fn soft_argmax(grid: &Grid3, z: &[f32], temperature: f32, exp: Exp) -> Result<[f32; 3]> {
    let m = math::max_finite(z, What::Logits)?;
    // A subnormal temperature's reciprocal is inf, and 0 * inf (at the maximum) is NaN.
    let inv_t = (1.0 / temperature).min(f32::MAX);
    // One copy of the loop per exponential, so that the fast one is inlined and pipelined.
    let [mx, my, mz] = match exp {
        Exp::Exact => marginals(grid, z, |x| libm::expf((x - m) * inv_t)),
        Exp::Fast => marginals(grid, z, |x| math::exp_fast((x - m) * inv_t)),
    };
    let mut mean = Mean3::new(grid);
    for (a, marg) in [mx, my, mz].iter().enumerate() {
        let n = grid.shape().get(a).copied().unwrap_or(0);
        for (i, &w) in marg.iter().take(n).enumerate() {
            mean.add_axis(a, i, w);
        }
    }
    mean.total = mx.iter().sum();
    Ok(mean.finish())
}

/// The per-axis marginals of the weights `weight(z)` over a row-major grid.
fn marginals(grid: &Grid3, z: &[f32], weight: impl Fn(f32) -> f32) -> [[f32; MAX_AXIS_BINS]; 3] {
    let [_, ny, nz] = grid.shape();
    let [mut mx, mut my, mut mz] = [[0.0f32; MAX_AXIS_BINS]; 3];
    let mut w = [0.0f32; MAX_AXIS_BINS];
    let (mut ix, mut iy) = (0, 0);
    for row in z.chunks_exact(nz) {
        // The weights of a row first, a loop without a carried dependency, then the sums.
        for (w, &x) in w.iter_mut().zip(row) {
            *w = weight(x);
        }
        let mut row_sum = 0.0;
        for (s, &w) in mz.iter_mut().zip(&w).take(row.len()) {
            *s += w;
            row_sum += w;
        }
        if let (Some(x), Some(y)) = (mx.get_mut(ix), my.get_mut(iy)) {
            *x += row_sum;
            *y += row_sum;
        }
        iy += 1;
        if iy == ny {
            (ix, iy) = (ix + 1, 0);
        }
    }
    [mx, my, mz]
}

impl fmt::Display for Decoder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let fast = |exp: &Exp| if *exp == Exp::Fast { ":fast" } else { "" };
        match self {
            Decoder::TopK {
                k,
                temperature,
                exp,
            } => write!(f, "topk:{k}:{temperature:?}{}", fast(exp)),
            Decoder::SoftArgmax { temperature, exp } => {
                write!(f, "softargmax:{temperature:?}{}", fast(exp))
            }
            Decoder::Mean { k } => write!(f, "mean:{k}"),
            Decoder::Argmax => f.write_str("argmax"),
        }
    }
}

impl FromStr for Decoder {
    type Err = Error;

    /// Parses `topk:K[:T][:fast]`, `softargmax[:T][:fast]`, `mean:K` or `argmax`.
    fn from_str(s: &str) -> Result<Self> {
        let mut parts = s.trim().split(':');
        let name = parts.next().unwrap_or("");
        let mut rest: heapless::Vec<&str, 3> = heapless::Vec::new();
        for p in parts {
            rest.push(p).map_err(|_| Error::DecoderText)?;
        }
        let (exp, args) = match rest.split_last() {
            Some((&"fast", args)) => (Exp::Fast, args),
            _ => (Exp::Exact, rest.as_slice()),
        };
        let k = |s: &str| s.parse::<u16>().map_err(|_| Error::DecoderText);
        let t = |s: &str| s.parse::<f32>().map_err(|_| Error::DecoderText);
        let d = match (name, args) {
            ("topk", [kk]) => Decoder::TopK {
                k: k(kk)?,
                temperature: 1.0,
                exp,
            },
            ("topk", [kk, tt]) => Decoder::TopK {
                k: k(kk)?,
                temperature: t(tt)?,
                exp,
            },
            ("softargmax", []) => Decoder::SoftArgmax {
                temperature: 1.0,
                exp,
            },
            ("softargmax", [tt]) => Decoder::SoftArgmax {
                temperature: t(tt)?,
                exp,
            },
            ("mean", [kk]) if exp == Exp::Exact => Decoder::Mean { k: k(kk)? },
            ("argmax", []) if exp == Exp::Exact => Decoder::Argmax,
            _ => return Err(Error::DecoderText),
        };
        d.validate()?;
        Ok(d)
    }
}
