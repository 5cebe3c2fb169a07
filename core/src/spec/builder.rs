//! Building a [`HeadSpec`]: every field with a default, checked once by [`HeadSpecBuilder::build`].
//!
//! Defaults (a small head, the paper's conventions): identity normalization on every dimension;
//! translation grid 8x8x4 over `[-1 - pad, 1 + pad]` with `pad = 2 sigma`; rotation grid 8^3
//! over `[-1, 1]` when the layout has rotation; sigma 0.1 for both branches; gripper open -1 /
//! close +1, one logit for a heatmap head with a gripper; decoder `topk:10:1.0`; chunk 1; per-slot
//! input of width 8, not standardized; trunk 16 wide with 2 blocks; branches 12 / 8 wide (0 for the rotation branch
//! without rotation). A regression head has no branches and no gripper logits: its branch
//! widths and gripper outputs are 0.
//!
//! ```
//! use actionmap_core::{ActionLayout, AxisNorm, HeadKind, HeadSpec, InputMode};
//! let spec = HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G)
//!     .trans_shape([48, 48, 24])
//!     .rot_shape([24, 24, 24])
//!     .sigma_rot(0.2)
//!     .norm([AxisNorm::new(-0.9, 0.9)?; 7])
//!     .chunk(8)
//!     .input(InputMode::PerSlot)
//!     .input_dim(4096)
//!     .widths(1024, 2, 512, 256)
//!     .build()?;
//! assert_eq!((spec.trans_bins(), spec.rot_bins(), spec.pad), (55_296, 13_824, 0.2));
//! // A width that does not fit the header is an error, not a wrapped integer.
//! let err = spec.into_builder().input_dim(usize::MAX).build().unwrap_err();
//! assert!(matches!(err, actionmap_core::Error::TooLarge { what: "in_dim", .. }));
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use super::{HeadKind, HeadSpec, InputMode, MAX_BLOCKS, MAX_CHUNK, MAX_WIDTH};
use crate::decode::Decoder;
use crate::error::{Error, Result};
use crate::grid::{Axis, Grid3};
use crate::gripper::GripperMap;
use crate::layout::{ActionLayout, MAX_DIM};
use crate::norm::{AxisNorm, DEFAULT_PAD_SIGMAS};

/// A grid given by its bins per axis (over the conventional range) or in full.
#[derive(Debug, Clone, Copy, PartialEq)]
enum GridChoice {
    Shape([usize; 3]),
    Grid(Grid3),
}

/// A [`HeadSpec`] under construction; see the module docs for the defaults.
#[derive(Debug, Clone, PartialEq)]
#[must_use]
pub struct HeadSpecBuilder {
    kind: HeadKind,
    layout: ActionLayout,
    norm: Option<heapless::Vec<AxisNorm, MAX_DIM>>,
    norm_overflow: bool,
    trans: GridChoice,
    rot: Option<GridChoice>,
    sigma_trans: f32,
    sigma_rot: f32,
    pad: Option<f32>,
    gripper: GripperMap,
    grip_bins: Option<u8>,
    decoder: Decoder,
    chunk: usize,
    input: InputMode,
    in_dim: usize,
    input_norm: bool,
    hidden: usize,
    blocks: usize,
    trans_hidden: usize,
    rot_hidden: usize,
}

/// `value` as the header's integer type, or the error naming the field.
fn narrow<T: TryFrom<usize>>(what: &'static str, value: usize, limit: usize) -> Result<T> {
    T::try_from(value).map_err(|_| Error::TooLarge { what, value, limit })
}

impl HeadSpec {
    /// A builder for a `kind` head over `layout`, with the defaults of [`HeadSpecBuilder`].
    pub fn builder(kind: HeadKind, layout: ActionLayout) -> HeadSpecBuilder {
        HeadSpecBuilder {
            kind,
            layout,
            norm: None,
            norm_overflow: false,
            trans: GridChoice::Shape([8, 8, 4]),
            rot: layout.rot().map(|_| GridChoice::Shape([8, 8, 8])),
            sigma_trans: 0.1,
            sigma_rot: 0.1,
            pad: None,
            gripper: GripperMap::default(),
            grip_bins: None,
            decoder: Decoder::default(),
            chunk: 1,
            input: InputMode::PerSlot,
            in_dim: 8,
            input_norm: false,
            hidden: 16,
            blocks: 2,
            trans_hidden: 12,
            rot_hidden: if layout.rot().is_some() { 8 } else { 0 },
        }
    }

    /// A builder holding every field of this spec, to derive a variant of it.
    pub fn into_builder(self) -> HeadSpecBuilder {
        HeadSpecBuilder {
            kind: self.kind,
            layout: self.layout,
            norm: Some(self.norm),
            norm_overflow: false,
            trans: GridChoice::Grid(self.trans_grid),
            rot: self.rot_grid.map(GridChoice::Grid),
            sigma_trans: self.sigma_trans,
            sigma_rot: self.sigma_rot,
            pad: Some(self.pad),
            gripper: self.gripper,
            grip_bins: Some(self.grip_bins),
            decoder: self.decoder,
            chunk: usize::from(self.chunk),
            input: self.input,
            in_dim: self.in_dim as usize,
            input_norm: self.input_norm,
            hidden: self.hidden as usize,
            blocks: usize::from(self.blocks),
            trans_hidden: self.trans_hidden as usize,
            rot_hidden: self.rot_hidden as usize,
        }
    }
}

impl HeadSpecBuilder {
    /// Heatmap head or L1 regression baseline.
    pub fn kind(mut self, kind: HeadKind) -> Self {
        self.kind = kind;
        self
    }

    /// The action layout; resets the rotation grid and branch to their defaults when rotation
    /// appears or goes.
    pub fn layout(mut self, layout: ActionLayout) -> Self {
        if layout.rot().is_some() != self.layout.rot().is_some() {
            self.rot = layout.rot().map(|_| GridChoice::Shape([8, 8, 8]));
            self.rot_hidden = if layout.rot().is_some() { 8 } else { 0 };
        }
        self.layout = layout;
        self
    }

    /// Quantile stats per action dimension, robot units (one per dimension of the layout).
    pub fn norm(mut self, norm: impl IntoIterator<Item = AxisNorm>) -> Self {
        let mut v = heapless::Vec::new();
        self.norm_overflow = norm.into_iter().any(|n| v.push(n).is_err());
        self.norm = Some(v);
        self
    }

    /// Translation bins per axis, over `[-1 - pad, 1 + pad]`.
    pub fn trans_shape(mut self, shape: [usize; 3]) -> Self {
        self.trans = GridChoice::Shape(shape);
        self
    }

    /// The translation grid in full (its range is then the caller's; set `pad` to match).
    pub fn trans_grid(mut self, grid: Grid3) -> Self {
        self.trans = GridChoice::Grid(grid);
        self
    }

    /// Rotation bins per axis, over `[-1, 1]` (unpadded, as in the release).
    pub fn rot_shape(mut self, shape: [usize; 3]) -> Self {
        self.rot = Some(GridChoice::Shape(shape));
        self
    }

    /// The rotation grid in full (e.g. with periodic axes).
    pub fn rot_grid(mut self, grid: Grid3) -> Self {
        self.rot = Some(GridChoice::Grid(grid));
        self
    }

    /// Gaussian-blob sigma of the translation target (and the default pad, `2 sigma`).
    pub fn sigma_trans(mut self, sigma: f32) -> Self {
        self.sigma_trans = sigma;
        self
    }

    /// Gaussian-blob sigma of the rotation target.
    pub fn sigma_rot(mut self, sigma: f32) -> Self {
        self.sigma_rot = sigma;
        self
    }

    /// Translation grid padding beyond `[-1, 1]`, normalized units (default `2 sigma`).
    pub fn pad(mut self, pad: f32) -> Self {
        self.pad = Some(pad);
        self
    }

    /// Gripper command values.
    pub fn gripper(mut self, gripper: GripperMap) -> Self {
        self.gripper = gripper;
        self
    }

    /// Gripper outputs of a heatmap head: 1 (one logit) or 2 (two bins).
    pub fn grip_bins(mut self, bins: u8) -> Self {
        self.grip_bins = Some(bins);
        self
    }

    /// The decoder used unless the caller picks another.
    pub fn decoder(mut self, decoder: Decoder) -> Self {
        self.decoder = decoder;
        self
    }

    /// Chunk length T.
    pub fn chunk(mut self, chunk: usize) -> Self {
        self.chunk = chunk;
        self
    }

    /// Per-slot or per-observation features.
    pub fn input(mut self, input: InputMode) -> Self {
        self.input = input;
        self
    }

    /// Feature width H.
    pub fn input_dim(mut self, in_dim: usize) -> Self {
        self.in_dim = in_dim;
        self
    }

    /// Whether the head standardizes its features per dimension (the [`super::Param::InputNorm`]
    /// tensors) before the trunk.
    pub fn input_norm(mut self, standardize: bool) -> Self {
        self.input_norm = standardize;
        self
    }

    /// Trunk width, residual blocks, translation and rotation branch widths.
    pub fn widths(mut self, hidden: usize, blocks: usize, trans: usize, rot: usize) -> Self {
        (self.hidden, self.blocks, self.trans_hidden, self.rot_hidden) =
            (hidden, blocks, trans, rot);
        self
    }

    /// The spec, checked by [`HeadSpec::validate`].
    pub fn build(self) -> Result<HeadSpec> {
        if self.norm_overflow {
            return Err(Error::Shape {
                what: "norm stats per action dimension",
            });
        }
        let heatmap = self.kind == HeadKind::Heatmap;
        let pad = self.pad.unwrap_or(DEFAULT_PAD_SIGMAS * self.sigma_trans);
        let grid = |choice: GridChoice, pad: f32| match choice {
            GridChoice::Shape(shape) => Grid3::cube(Axis::padded(pad, 1)?, shape),
            GridChoice::Grid(g) => Ok(g),
        };
        let norm = match self.norm {
            Some(n) => n,
            None => core::iter::repeat_n(AxisNorm::IDENTITY, self.layout.dim()).collect(),
        };
        let grip_default = u8::from(heatmap && self.layout.grip().is_some());
        let branch = |width: usize| if heatmap { width } else { 0 };
        let spec = HeadSpec {
            kind: self.kind,
            layout: self.layout,
            norm,
            trans_grid: grid(self.trans, pad)?,
            rot_grid: self.rot.map(|r| grid(r, 0.0)).transpose()?,
            sigma_trans: self.sigma_trans,
            sigma_rot: self.sigma_rot,
            pad,
            gripper: self.gripper,
            grip_bins: if heatmap {
                self.grip_bins.unwrap_or(grip_default)
            } else {
                0
            },
            decoder: self.decoder,
            chunk: narrow("chunk", self.chunk, MAX_CHUNK)?,
            input: self.input,
            in_dim: narrow("in_dim", self.in_dim, MAX_WIDTH)?,
            hidden: narrow("hidden", self.hidden, MAX_WIDTH)?,
            blocks: narrow("blocks", self.blocks, MAX_BLOCKS)?,
            trans_hidden: narrow("trans_hidden", branch(self.trans_hidden), MAX_WIDTH)?,
            rot_hidden: narrow("rot_hidden", branch(self.rot_hidden), MAX_WIDTH)?,
            input_norm: self.input_norm,
        };
        spec.validate()?;
        Ok(spec)
    }
}
