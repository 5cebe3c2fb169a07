//! The head's description: action layout, grids, normalization, layer shapes, defaults.
//!
//! A [`HeadSpec`] is the header of a weights file, built and validated by [`HeadSpecBuilder`].
//! It fixes the order and shape of every parameter tensor ([`tensors`]: the tensor table, with
//! PyTorch names and `[out, in]` layout), turns a ground-truth action into its training targets
//! and a slot's logits into an action in robot units ([`action`]).
//!
//! ```
//! use actionmap_core::{ActionLayout, HeadKind, HeadSpec};
//! let spec = HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_G)
//!     .trans_shape([8, 8, 4])
//!     .chunk(2)
//!     .input_dim(8)
//!     .build()?;
//! let names: Vec<String> = spec.tensors()?.iter().take(3).map(|t| t.to_string()).collect();
//! assert_eq!(names, ["trunk.0.weight", "trunk.0.bias", "trunk.1.weight"]);
//! let t = spec.target(&[0.0, 0.0, 0.0, 1.0])?;
//! assert_eq!(t.grip, Some(true));
//! # Ok::<(), actionmap_core::Error>(())
//! ```

pub mod action;
pub mod builder;
mod slot;
pub mod tensors;

pub use action::{Action, SlotConfidence, SlotTarget};
pub use builder::HeadSpecBuilder;
pub use tensors::{Kind, Param, TensorEntry, TensorTable, MAX_BLOCKS, MAX_TENSORS};

use serde::{Deserialize, Serialize};

use crate::decode::Decoder;
use crate::error::{Error, Result};
use crate::grid::Grid3;
use crate::gripper::GripperMap;
use crate::layout::{ActionLayout, MAX_DIM};
use crate::norm::AxisNorm;

/// Widest layer accepted (input, hidden or branch).
pub const MAX_WIDTH: usize = 1 << 17;
/// Longest action chunk accepted.
pub const MAX_CHUNK: usize = 256;
/// Most parameters in one head (4 GiB of f32).
pub const MAX_PARAMS: usize = 1 << 30;
/// LayerNorm epsilon (PyTorch's default).
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// Which output the head has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum HeadKind {
    /// ActionMap: translation / rotation heatmaps and gripper logits.
    Heatmap,
    /// OpenVLA-OFT's L1 regression baseline: the trunk, a LayerNorm and a Linear to the
    /// normalized action (the gripper regressed raw).
    Regression,
}

/// How backbone features reach the head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum InputMode {
    /// One feature vector per chunk slot, `[T, H]` (VLA action-token hidden states).
    PerSlot,
    /// One feature vector per observation, `[H]`, plus a learned per-slot embedding `[T, H]`.
    PerObservation,
}

/// Everything about a head except its weights; built by [`HeadSpec::builder`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub struct HeadSpec {
    /// Heatmap head or L1 regression baseline.
    pub kind: HeadKind,
    /// Which action dimensions are translation, rotation, gripper.
    pub layout: ActionLayout,
    /// Quantile stats per action dimension, robot units (the gripper's entry is kept, not used).
    pub norm: heapless::Vec<AxisNorm, MAX_DIM>,
    /// Translation grid, normalized units (usually `[-1 - pad, 1 + pad]`).
    pub trans_grid: Grid3,
    /// Rotation grid, present exactly when the layout has rotation.
    pub rot_grid: Option<Grid3>,
    /// Gaussian-blob sigma of the translation target.
    pub sigma_trans: f32,
    /// Gaussian-blob sigma of the rotation target.
    pub sigma_rot: f32,
    /// Translation grid padding beyond `[-1, 1]`, normalized units.
    pub pad: f32,
    /// Gripper command values.
    pub gripper: GripperMap,
    /// Gripper outputs: 0 (no gripper), 1 (one logit) or 2 (two bins).
    pub grip_bins: u8,
    /// Decoder used unless the caller picks another.
    pub decoder: Decoder,
    /// Chunk length T (slots per forward pass).
    pub chunk: u16,
    /// Per-slot or per-observation features.
    pub input: InputMode,
    /// Feature width H.
    pub in_dim: u32,
    /// Trunk width.
    pub hidden: u32,
    /// Residual blocks in the trunk.
    pub blocks: u8,
    /// Translation branch hidden width.
    pub trans_hidden: u32,
    /// Rotation branch hidden width (ignored without rotation).
    pub rot_hidden: u32,
    /// Features standardized per dimension before the trunk: `x * scale + shift`, the
    /// [`Param::InputNorm`] tensors (fixed at training from the features' mean and std).
    /// Last, so that a version-1 header is this one without it ([`crate::format`]).
    pub input_norm: bool,
}

fn check_width(what: &'static str, value: usize) -> Result<()> {
    if value == 0 || value > MAX_WIDTH {
        return Err(Error::TooLarge {
            what,
            value,
            limit: MAX_WIDTH,
        });
    }
    Ok(())
}

impl HeadSpec {
    /// A small valid 4-D (`xyz g`) head, for examples and tests.
    pub fn example() -> Result<HeadSpec> {
        HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_G)
            .chunk(2)
            .build()
    }

    /// Checks every field and that the shapes stay within the crate's limits.
    pub fn validate(&self) -> Result<()> {
        self.layout.validate()?;
        if self.norm.len() != self.layout.dim() {
            return Err(Error::Shape {
                what: "norm stats per action dimension",
            });
        }
        self.norm.iter().try_for_each(AxisNorm::validate)?;
        self.trans_grid.validate()?;
        match (&self.rot_grid, self.layout.rot()) {
            (Some(g), Some(_)) => g.validate()?,
            (None, None) => {}
            _ => {
                return Err(Error::Shape {
                    what: "rotation grid vs layout",
                })
            }
        }
        for (name, s) in [
            ("sigma_trans", self.sigma_trans),
            ("sigma_rot", self.sigma_rot),
        ] {
            if !(s.is_finite() && s > 0.0) {
                return Err(Error::InvalidParameter { name, value: s });
            }
        }
        if !(self.pad.is_finite() && self.pad >= 0.0) {
            return Err(Error::InvalidParameter {
                name: "pad",
                value: self.pad,
            });
        }
        self.gripper.validate()?;
        match (self.kind, self.grip_bins, self.layout.grip()) {
            (HeadKind::Heatmap, 1 | 2, Some(_))
            | (HeadKind::Heatmap, 0, None)
            | (HeadKind::Regression, 0, _) => {}
            _ => {
                return Err(Error::Shape {
                    what: "gripper outputs vs layout",
                })
            }
        }
        self.decoder.validate()?;
        let chunk = usize::from(self.chunk);
        if chunk == 0 || chunk > MAX_CHUNK {
            return Err(Error::TooLarge {
                what: "chunk",
                value: chunk,
                limit: MAX_CHUNK,
            });
        }
        check_width("in_dim", self.in_dim as usize)?;
        check_width("hidden", self.hidden as usize)?;
        if self.kind == HeadKind::Heatmap {
            check_width("trans_hidden", self.trans_hidden as usize)?;
        }
        if self.kind == HeadKind::Heatmap && self.rot_grid.is_some() {
            check_width("rot_hidden", self.rot_hidden as usize)?;
        }
        if usize::from(self.blocks) > MAX_BLOCKS {
            return Err(Error::TooLarge {
                what: "blocks",
                value: usize::from(self.blocks),
                limit: MAX_BLOCKS,
            });
        }
        self.param_count().map(|_| ())
    }

    /// Voxels of the translation grid.
    pub fn trans_bins(&self) -> usize {
        self.trans_grid.bins()
    }

    /// Voxels of the rotation grid (0 without rotation).
    pub fn rot_bins(&self) -> usize {
        self.rot_grid.map_or(0, |g| g.bins())
    }

    /// Gripper outputs per slot.
    pub fn grip_bins(&self) -> usize {
        usize::from(self.grip_bins)
    }

    /// Chunk length T.
    pub fn chunk(&self) -> usize {
        usize::from(self.chunk)
    }

    /// Feature elements one forward pass takes: `T * H` per slot, or `H` per observation.
    pub fn feature_len(&self) -> usize {
        match self.input {
            InputMode::PerSlot => self.chunk() * self.in_dim as usize,
            InputMode::PerObservation => self.in_dim as usize,
        }
    }

    /// Scratch elements [`crate::Head::forward`] and [`crate::Head::forward_regression`] need:
    /// one slot's trunk, plus (heatmap) every slot's branch activations, so that the output
    /// layers read their weights once per chunk.
    pub fn scratch_len(&self) -> usize {
        let trunk = self.in_dim as usize + 2 * self.hidden as usize;
        match self.kind {
            HeadKind::Regression => trunk,
            HeadKind::Heatmap => {
                trunk + self.chunk() * (self.trans_hidden as usize + self.rot_hidden_len())
            }
        }
    }

    /// Scratch elements [`crate::Head::forward_slot`] needs: one slot's trunk and branch.
    pub fn slot_scratch_len(&self) -> usize {
        let trunk = self.in_dim as usize + 2 * self.hidden as usize;
        match self.kind {
            HeadKind::Regression => trunk,
            HeadKind::Heatmap => trunk + (self.trans_hidden as usize).max(self.rot_hidden_len()),
        }
    }

    /// The rotation branch's hidden width, 0 without a rotation branch.
    fn rot_hidden_len(&self) -> usize {
        if self.rot_grid.is_some() {
            self.rot_hidden as usize
        } else {
            0
        }
    }
}
