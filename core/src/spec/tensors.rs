//! The tensor table: every parameter tensor of a head, its PyTorch name, shape and offset.
//!
//! The payload of a weights file is these tensors in order; their names are the published
//! PyTorch modules' `state_dict` keys (ActionMap's heatmap head, or OpenVLA-OFT's
//! `L1RegressionActionHead` for a regression head) and Linear weights are `[out, in]`.
//!
//! ```
//! use actionmap_core::HeadSpec;
//! let table = HeadSpec::example()?.tensors()?;
//! let last = table.last().unwrap();
//! assert_eq!((last.to_string(), last.dims()), ("grip_head.bias".to_string(), &[1][..]));
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use core::fmt;

use super::{HeadKind, HeadSpec, InputMode, MAX_PARAMS};
use crate::error::{Error, Result};

/// Most residual blocks in a trunk.
pub const MAX_BLOCKS: usize = 16;
/// Most parameter tensors in a head.
pub const MAX_TENSORS: usize = 2 + 2 + 4 + 4 * MAX_BLOCKS + 4 + 4 + 2;

/// Every tensor of a head, in payload order.
pub type TensorTable = heapless::Vec<TensorEntry, MAX_TENSORS>;

/// A parameter group of the head.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Param {
    /// Per-dimension input standardization `x * weight + bias` (`weight = 1 / std`,
    /// `bias = -mean / std` of the training features; fixed, not learned).
    InputNorm,
    /// Learned per-slot embedding (per-observation input only).
    SlotEmbed,
    /// Input LayerNorm.
    InNorm,
    /// Input projection Linear.
    InProj,
    /// LayerNorm of residual block `i`.
    BlockNorm(u8),
    /// Linear of residual block `i`.
    BlockLinear(u8),
    /// Translation branch first Linear.
    TransHidden,
    /// Translation branch output Linear.
    TransOut,
    /// Rotation branch first Linear.
    RotHidden,
    /// Rotation branch output Linear.
    RotOut,
    /// Gripper Linear.
    Grip,
    /// Regression head's output LayerNorm.
    OutNorm,
    /// Regression head's output Linear.
    Out,
}

/// Weight or bias of a [`Param`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `.weight` (`[out, in]` for a Linear).
    Weight,
    /// `.bias`.
    Bias,
}

/// One tensor of the payload: what it is, its shape and where it starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TensorEntry {
    /// Parameter group.
    pub param: Param,
    /// Weight or bias.
    pub kind: Kind,
    /// Shape; rank-1 tensors use only the first entry.
    pub shape: [usize; 2],
    /// 1 or 2.
    pub rank: u8,
    /// Offset in the payload, in f32 elements.
    pub offset: usize,
    /// The head it belongs to (names differ: the regression head uses OFT's).
    pub head: HeadKind,
}

impl TensorEntry {
    /// Number of elements.
    pub fn len(&self) -> usize {
        if self.rank == 2 {
            self.shape[0] * self.shape[1]
        } else {
            self.shape[0]
        }
    }

    /// Always false for a valid head.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The shape as a slice of length `rank`.
    pub fn dims(&self) -> &[usize] {
        self.shape.get(..usize::from(self.rank)).unwrap_or(&[])
    }
}

impl fmt::Display for TensorEntry {
    /// The PyTorch `state_dict` name of the published module (ActionMap's heatmap head, or
    /// OpenVLA-OFT's `L1RegressionActionHead`).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let regression = self.head == HeadKind::Regression;
        match self.param {
            Param::InNorm if regression => f.write_str("model.layer_norm1")?,
            Param::InProj if regression => f.write_str("model.fc1")?,
            Param::BlockNorm(i) if regression => write!(f, "model.mlp_resnet_blocks.{i}.ffn.0")?,
            Param::BlockLinear(i) if regression => write!(f, "model.mlp_resnet_blocks.{i}.ffn.1")?,
            Param::OutNorm => f.write_str("model.layer_norm2")?,
            Param::Out => f.write_str("model.fc2")?,
            Param::InputNorm => f.write_str("input_norm")?,
            Param::SlotEmbed => f.write_str("slot_embed")?,
            Param::InNorm => f.write_str("trunk.0")?,
            Param::InProj => f.write_str("trunk.1")?,
            Param::BlockNorm(i) => write!(f, "trunk.{}.ffn.0", 3 + u32::from(i))?,
            Param::BlockLinear(i) => write!(f, "trunk.{}.ffn.1", 3 + u32::from(i))?,
            Param::TransHidden => f.write_str("trans_head.0")?,
            Param::TransOut => f.write_str("trans_head.2")?,
            Param::RotHidden => f.write_str("rot_head.0")?,
            Param::RotOut => f.write_str("rot_head.2")?,
            Param::Grip => f.write_str("grip_head")?,
        }
        f.write_str(match self.kind {
            Kind::Weight => ".weight",
            Kind::Bias => ".bias",
        })
    }
}

impl HeadSpec {
    /// Every parameter tensor in payload order, with PyTorch names and `[out, in]` shapes.
    pub fn tensors(&self) -> Result<TensorTable> {
        let mut out = heapless::Vec::new();
        let mut offset = 0usize;
        let too_many = Error::TooLarge {
            what: "parameters",
            value: usize::MAX,
            limit: MAX_PARAMS,
        };
        let mut push = |param, kind, shape: [usize; 2], rank| -> Result<()> {
            let t = TensorEntry {
                param,
                kind,
                shape,
                rank,
                offset,
                head: self.kind,
            };
            let len = shape[0]
                .checked_mul(if rank == 2 { shape[1] } else { 1 })
                .ok_or(too_many)?;
            offset = offset
                .checked_add(len)
                .filter(|&o| o <= MAX_PARAMS)
                .ok_or(too_many)?;
            out.push(t).map_err(|_| Error::TooLarge {
                what: "tensors",
                value: MAX_TENSORS + 1,
                limit: MAX_TENSORS,
            })
        };
        let linear = |push: &mut dyn FnMut(Param, Kind, [usize; 2], u8) -> Result<()>,
                      p,
                      o: usize,
                      i: usize| {
            push(p, Kind::Weight, [o, i], 2)?;
            push(p, Kind::Bias, [o, 1], 1)
        };
        let (h, d) = (self.in_dim as usize, self.hidden as usize);
        if self.input_norm {
            push(Param::InputNorm, Kind::Weight, [h, 1], 1)?;
            push(Param::InputNorm, Kind::Bias, [h, 1], 1)?;
        }
        if self.input == InputMode::PerObservation {
            push(Param::SlotEmbed, Kind::Weight, [self.chunk(), h], 2)?;
        }
        push(Param::InNorm, Kind::Weight, [h, 1], 1)?;
        push(Param::InNorm, Kind::Bias, [h, 1], 1)?;
        linear(&mut push, Param::InProj, d, h)?;
        for b in 0..self.blocks {
            push(Param::BlockNorm(b), Kind::Weight, [d, 1], 1)?;
            push(Param::BlockNorm(b), Kind::Bias, [d, 1], 1)?;
            linear(&mut push, Param::BlockLinear(b), d, d)?;
        }
        if self.kind == HeadKind::Regression {
            push(Param::OutNorm, Kind::Weight, [d, 1], 1)?;
            push(Param::OutNorm, Kind::Bias, [d, 1], 1)?;
            linear(&mut push, Param::Out, self.layout.dim(), d)?;
            return Ok(out);
        }
        let th = self.trans_hidden as usize;
        linear(&mut push, Param::TransHidden, th, d)?;
        linear(&mut push, Param::TransOut, self.trans_bins(), th)?;
        if self.rot_grid.is_some() {
            let rh = self.rot_hidden as usize;
            linear(&mut push, Param::RotHidden, rh, d)?;
            linear(&mut push, Param::RotOut, self.rot_bins(), rh)?;
        }
        if self.grip_bins > 0 {
            linear(&mut push, Param::Grip, self.grip_bins(), d)?;
        }
        Ok(out)
    }

    /// Parameters fixed at training, the payload's first elements: the input standardization's
    /// `2 H` (none without [`HeadSpec::input_norm`]).
    pub fn fixed_params(&self) -> usize {
        if self.input_norm {
            2 * self.in_dim as usize
        } else {
            0
        }
    }

    /// Total number of f32 parameters.
    pub fn param_count(&self) -> Result<usize> {
        Ok(self.tensors()?.last().map_or(0, |t| t.offset + t.len()))
    }
}
