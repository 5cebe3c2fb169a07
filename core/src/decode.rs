//! Decoders: from a branch's logits to one point of its grid, chosen at run time.
//!
//! Every decoder of the paper's ablation: top-k soft-argmax (eq. 3; default k = 10, T = 1),
//! full-grid soft-argmax at a temperature, the unweighted mean of the top-k centers, and hard
//! argmax; and two that keep a multimodal heatmap's modes apart: the mode-seeking decoder
//! ([`crate::mode`]) and the chain over a chunk ([`crate::coherence`]). On a periodic axis every
//! weighted mean is a circular mean (`atan2` of the weighted sines and cosines). Decoders have a
//! compact text form that parses and prints: `topk:10:1.0`, `softargmax:0.3`, `mean:100`,
//! `argmax`, `mode:64:0.3:1.0` (k, radius, temperature), `chain:64:0.3:0.2:1.0` (k, radius,
//! smooth, temperature; `:carry` or `:ensemble` for coherence across chunks); `:fast` after a
//! soft decoder selects [`math::exp_fast`], within an ulp of the exact `exp` and about 3x faster
//! in the full-grid soft-argmax.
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

use crate::coherence::{Carry, ChainParams};
use crate::error::{Error, Result, What};
use crate::grid::{Grid3, MAX_AXIS_BINS};
use crate::kernels::{Kernels, Portable};
use crate::math::{self, Exp};
use crate::mean::WeightedMean;
use crate::mode::ModeParams;
use crate::topk::{rank, Cand, TopK};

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
    /// Soft-argmax over the strongest mode of the top-k bins only (see [`crate::mode`]).
    Mode(ModeParams),
    /// Modes chosen jointly over a chunk, optionally carried across chunks (see
    /// [`crate::coherence`]); one heatmap on its own decodes as [`Decoder::Mode`].
    Chain(ChainParams),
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
            Decoder::Mode(m) => Decoder::Mode(ModeParams { exp, ..m }),
            Decoder::Chain(c) => Decoder::Chain(ChainParams {
                modes: ModeParams { exp, ..c.modes },
                ..c
            }),
            other => other,
        }
    }

    /// The exponential of a soft decoder's weights (exact for the others).
    pub fn exp(&self) -> Exp {
        match *self {
            Decoder::TopK { exp, .. } | Decoder::SoftArgmax { exp, .. } => exp,
            Decoder::Mode(m) => m.exp,
            Decoder::Chain(c) => c.modes.exp,
            Decoder::Mean { .. } | Decoder::Argmax => Exp::Exact,
        }
    }

    /// How many bins the decoder selects from a heatmap (1 for argmax and soft-argmax, whose
    /// confidence selects the argmax): the capacity its [`TopK`] scratch needs.
    pub fn top_k(&self) -> usize {
        match *self {
            Decoder::TopK { k, .. } | Decoder::Mean { k } => usize::from(k),
            Decoder::Mode(m) => usize::from(m.k),
            Decoder::Chain(c) => usize::from(c.modes.k),
            Decoder::SoftArgmax { .. } | Decoder::Argmax => 1,
        }
    }

    /// The mode search of a mode-seeking or chain decoder.
    pub fn mode_params(&self) -> Option<ModeParams> {
        match *self {
            Decoder::Mode(m) => Some(m),
            Decoder::Chain(c) => Some(c.modes),
            _ => None,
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
            Decoder::Mode(m) => m.validate(),
            Decoder::Chain(c) => c.validate(),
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
            Decoder::TopK { .. } | Decoder::Mean { .. } | Decoder::Argmax => {
                let sel = scratch.select_with(z, self.top_k().min(z.len()), kernels)?;
                Ok(self.point(grid, sel))
            }
            Decoder::SoftArgmax { temperature, exp } => Ok(soft_argmax(grid, z, temperature, exp)?),
            Decoder::Mode(m) | Decoder::Chain(ChainParams { modes: m, .. }) => {
                let modes = m.modes(grid, z, scratch)?;
                let strongest = modes.strongest().ok_or(Error::Length {
                    what: What::Logits,
                    expected: 1,
                    actual: 0,
                })?;
                Ok(strongest.point)
            }
        }
    }

    /// Whether the decoder's point comes from a top-k selection of [`Decoder::top_k`] logits
    /// ([`TopK::start`]), which a control loop can run in bounded steps: every decoder but the
    /// full-grid soft-argmax.
    pub fn selects(&self) -> bool {
        !matches!(self, Decoder::SoftArgmax { .. })
    }

    /// The point a top-k decoder (softmax-weighted), a mean decoder (unweighted) or argmax (the
    /// best entry's center) makes of its selection `sel`; the other decoders do not decode a
    /// selection this way and get the grid's first center.
    pub fn point(&self, grid: &Grid3, sel: &[Cand]) -> [f32; 3] {
        let mut mean = WeightedMean::new(grid);
        match *self {
            Decoder::Argmax => {
                let best = sel.iter().copied().reduce(|a, b| match rank(a, b) {
                    core::cmp::Ordering::Greater => b,
                    _ => a,
                });
                if let Some(c) = best.and_then(|c| grid.center(c.index as usize)) {
                    return c;
                }
            }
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
            Decoder::SoftArgmax { .. } | Decoder::Mode(_) | Decoder::Chain(_) => {}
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
    let mut mean = WeightedMean::new(grid);
    for (a, marg) in [mx, my, mz].iter().enumerate() {
        let n = grid.shape().get(a).copied().unwrap_or(0);
        for (i, &w) in marg.iter().take(n).enumerate() {
            mean.add_axis(a, i, w);
        }
    }
    mean.set_total(mx.iter().sum());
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
            Decoder::Mode(m) => write!(
                f,
                "mode:{}:{:?}:{:?}{}",
                m.k,
                m.radius,
                m.temperature,
                fast(&m.exp)
            ),
            Decoder::Chain(c) => {
                let carry = match c.carry {
                    Carry::Off => "",
                    Carry::Mode => ":carry",
                    Carry::Ensemble => ":ensemble",
                };
                let m = &c.modes;
                write!(
                    f,
                    "chain:{}:{:?}:{:?}:{:?}{carry}{}",
                    m.k,
                    m.radius,
                    c.smooth,
                    m.temperature,
                    fast(&m.exp)
                )
            }
        }
    }
}

impl FromStr for Decoder {
    type Err = Error;

    /// Parses `topk:K[:T][:fast]`, `softargmax[:T][:fast]`, `mean:K`, `argmax`,
    /// `mode:K:R[:T][:fast]` or `chain:K:R:S[:T][:carry|:ensemble][:fast]`.
    fn from_str(s: &str) -> Result<Self> {
        let mut parts = s.trim().split(':');
        let name = parts.next().unwrap_or("");
        let mut rest: heapless::Vec<&str, 6> = heapless::Vec::new();
        for p in parts {
            rest.push(p).map_err(|_| Error::DecoderText)?;
        }
        let (exp, args) = match rest.split_last() {
            Some((&"fast", args)) => (Exp::Fast, args),
            _ => (Exp::Exact, rest.as_slice()),
        };
        let (carry, args) = match args.split_last() {
            Some((&"carry", a)) if name == "chain" => (Carry::Mode, a),
            Some((&"ensemble", a)) if name == "chain" => (Carry::Ensemble, a),
            _ => (Carry::Off, args),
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
            ("mode", [kk, rr, rest @ ..]) if rest.len() <= 1 => Decoder::Mode(ModeParams {
                k: k(kk)?,
                radius: t(rr)?,
                temperature: rest.first().map_or(Ok(1.0), |tt| t(tt))?,
                exp,
            }),
            ("chain", [kk, rr, ss, rest @ ..]) if rest.len() <= 1 => Decoder::Chain(ChainParams {
                modes: ModeParams {
                    k: k(kk)?,
                    radius: t(rr)?,
                    temperature: rest.first().map_or(Ok(1.0), |tt| t(tt))?,
                    exp,
                },
                smooth: t(ss)?,
                carry,
            }),
            _ => return Err(Error::DecoderText),
        };
        d.validate()?;
        Ok(d)
    }
}
