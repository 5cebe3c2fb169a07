//! The head's description: action layout, grids, normalization, layer shapes, defaults.
//!
//! A [`HeadSpec`] is the header of a weights file. It fixes the order and shape of every
//! parameter tensor ([`HeadSpec::tensors`], PyTorch names and `[out, in]` layout), turns a
//! ground-truth action into its training targets ([`HeadSpec::target`]) and a slot's logits into
//! an action in robot units ([`HeadSpec::decode_action`]).
//!
//! ```
//! use actionmap_core::{HeadSpec, TopK};
//! let spec = HeadSpec::example()?;
//! let names: Vec<String> = spec.tensors()?.iter().take(3).map(|t| t.to_string()).collect();
//! assert_eq!(names, ["trunk.0.weight", "trunk.0.bias", "trunk.1.weight"]);
//! let t = spec.target(&[0.0, 0.0, 0.0, 1.0])?;
//! assert_eq!(t.grip, Some(true));
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::decode::Decoder;
use crate::error::{Error, Result, What};
use crate::grid::{Axis, Grid3};
use crate::gripper::{Gripper, GripperMap};
use crate::layout::{ActionLayout, MAX_DIM};
use crate::math;
use crate::norm::AxisNorm;
use crate::target::Blob;
use crate::topk::TopK;

/// Most residual blocks in a trunk.
pub const MAX_BLOCKS: usize = 16;
/// Most parameter tensors in a head.
pub const MAX_TENSORS: usize = 2 + 4 + 4 * MAX_BLOCKS + 4 + 4 + 2;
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

/// Everything about a head except its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
}

/// A parameter group of the head.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Param {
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
pub struct TensorSpec {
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

impl TensorSpec {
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

impl fmt::Display for TensorSpec {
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

/// The targets of one chunk slot.
#[derive(Debug, Clone)]
pub struct SlotTarget {
    /// Translation blob.
    pub trans: Blob,
    /// Rotation blob, when the head has rotation.
    pub rot: Option<Blob>,
    /// Gripper label ("closed"), when the head has a gripper.
    pub grip: Option<bool>,
}

/// A decoded action in robot units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Action {
    values: [f32; MAX_DIM],
    dim: u8,
    /// The gripper readout, when the head has a gripper.
    pub gripper: Option<Gripper>,
}

impl Action {
    /// The action vector, in layout order.
    pub fn as_slice(&self) -> &[f32] {
        self.values.get(..usize::from(self.dim)).unwrap_or(&[])
    }
}

/// Relabels a branch-agnostic error with the branch it came from.
fn relabel(e: Error, what: What) -> Error {
    match e {
        Error::Length {
            expected, actual, ..
        } => Error::Length {
            what,
            expected,
            actual,
        },
        Error::NonFinite { index, .. } => Error::NonFinite { what, index },
        e => e,
    }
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
        let axis = Axis::padded(0.2, 1)?;
        Ok(HeadSpec {
            kind: HeadKind::Heatmap,
            layout: ActionLayout::XYZ_G,
            norm: core::iter::repeat_n(AxisNorm::IDENTITY, 4).collect(),
            trans_grid: Grid3::cube(axis, [8, 8, 4])?,
            rot_grid: None,
            sigma_trans: 0.1,
            sigma_rot: 0.1,
            pad: 0.2,
            gripper: GripperMap::default(),
            grip_bins: 1,
            decoder: Decoder::default(),
            chunk: 2,
            input: InputMode::PerSlot,
            in_dim: 8,
            hidden: 16,
            blocks: 2,
            trans_hidden: 12,
            rot_hidden: 0,
        })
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

    /// Every parameter tensor in payload order, with PyTorch names and `[out, in]` shapes.
    pub fn tensors(&self) -> Result<heapless::Vec<TensorSpec, MAX_TENSORS>> {
        let mut out = heapless::Vec::new();
        let mut offset = 0usize;
        let too_many = Error::TooLarge {
            what: "parameters",
            value: usize::MAX,
            limit: MAX_PARAMS,
        };
        let mut push = |param, kind, shape: [usize; 2], rank| -> Result<()> {
            let t = TensorSpec {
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

    /// Total number of f32 parameters.
    pub fn param_count(&self) -> Result<usize> {
        Ok(self.tensors()?.last().map_or(0, |t| t.offset + t.len()))
    }

    /// A robot-unit action normalized for the grids (translation and rotation clamped into
    /// their grids; the gripper passed through).
    pub fn normalize(&self, action: &[f32]) -> Result<[f32; MAX_DIM]> {
        let dim = self.layout.dim();
        if action.len() != dim {
            return Err(Error::Length {
                what: What::Action,
                expected: dim,
                actual: action.len(),
            });
        }
        if let Some(index) = action.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFinite {
                what: What::Action,
                index,
            });
        }
        let mut u = [0.0; MAX_DIM];
        for ((u, &a), n) in u.iter_mut().zip(action).zip(&self.norm) {
            *u = n.normalize(a);
        }
        let mut clamp = |dims: [usize; 3], grid: &Grid3| {
            let p = grid.clamp(dims.map(|d| u.get(d).copied().unwrap_or(0.0)));
            for (d, v) in dims.iter().zip(p) {
                if let Some(x) = u.get_mut(*d) {
                    *x = v;
                }
            }
        };
        clamp(self.layout.trans(), &self.trans_grid);
        if let (Some(dims), Some(g)) = (self.layout.rot(), &self.rot_grid) {
            clamp(dims, g);
        }
        if let Some(g) = self.layout.grip() {
            if let (Some(x), Some(&a)) = (u.get_mut(g), action.get(g)) {
                *x = a;
            }
        }
        // A finite value far beyond the stats normalizes to +-inf, which a periodic grid cannot
        // wrap (NaN); refuse it rather than return NaN.
        if let Some(index) = u.iter().take(dim).position(|x| !x.is_finite()) {
            return Err(Error::NonFinite {
                what: What::Action,
                index,
            });
        }
        Ok(u)
    }

    /// The training targets of one robot-unit action.
    pub fn target(&self, action: &[f32]) -> Result<SlotTarget> {
        let u = self.normalize(action)?;
        let pick = |dims: [usize; 3]| dims.map(|d| u.get(d).copied().unwrap_or(0.0));
        let trans = Blob::new(
            &self.trans_grid,
            pick(self.layout.trans()),
            self.sigma_trans,
        )?;
        let rot = match (self.layout.rot(), &self.rot_grid) {
            (Some(dims), Some(g)) => Some(Blob::new(g, pick(dims), self.sigma_rot)?),
            _ => None,
        };
        let grip = self
            .layout
            .grip()
            .and_then(|g| action.get(g))
            .map(|&a| self.gripper.label(a));
        Ok(SlotTarget { trans, rot, grip })
    }

    /// Decodes one slot of a regression head's output (normalized actions, the gripper raw)
    /// into an action in robot units; the gripper is thresholded at the midpoint of the map.
    pub fn decode_regression(&self, out: &[f32]) -> Result<Action> {
        let dim = self.layout.dim();
        if out.len() != dim {
            return Err(Error::Length {
                what: What::Output,
                expected: dim,
                actual: out.len(),
            });
        }
        math::check_finite(out, What::Output)?;
        let mut values = [0.0; MAX_DIM];
        for ((v, &u), n) in values.iter_mut().zip(out).zip(&self.norm) {
            *v = n.denormalize(u);
        }
        let gripper = self.layout.grip().and_then(|g| out.get(g)).map(|&raw| {
            let closed = self.gripper.label(raw);
            let p_close = ((raw - self.gripper.open) / (self.gripper.close - self.gripper.open))
                .clamp(0.0, 1.0);
            Gripper {
                value: if closed {
                    self.gripper.close
                } else {
                    self.gripper.open
                },
                p_close,
                closed,
            }
        });
        if let (Some(g), Some(r)) = (self.layout.grip(), gripper) {
            if let Some(x) = values.get_mut(g) {
                *x = r.value;
            }
        }
        Ok(Action {
            values,
            dim: self.layout.dim() as u8,
            gripper,
        })
    }

    /// Decodes one slot's logits into an action in robot units.
    pub fn decode_action<const K: usize, const M: usize>(
        &self,
        decoder: &Decoder,
        trans: &[f32],
        rot: &[f32],
        grip: &[f32],
        scratch: &mut TopK<K, M>,
    ) -> Result<Action> {
        let mut values = [0.0; MAX_DIM];
        let mut put = |dims: [usize; 3], p: [f32; 3]| {
            for (&d, v) in dims.iter().zip(p) {
                if let (Some(x), Some(n)) = (values.get_mut(d), self.norm.get(d)) {
                    *x = n.denormalize(v);
                }
            }
        };
        let t = decoder
            .decode(&self.trans_grid, trans, scratch)
            .map_err(|e| relabel(e, What::Translation))?;
        put(self.layout.trans(), t);
        if let (Some(dims), Some(g)) = (self.layout.rot(), &self.rot_grid) {
            let r = decoder
                .decode(g, rot, scratch)
                .map_err(|e| relabel(e, What::Rotation))?;
            put(dims, r);
        }
        let gripper = match self.layout.grip() {
            Some(g) => {
                if grip.len() != self.grip_bins() {
                    return Err(Error::Length {
                        what: What::Gripper,
                        expected: self.grip_bins(),
                        actual: grip.len(),
                    });
                }
                let r = self.gripper.read(grip)?;
                if let Some(x) = values.get_mut(g) {
                    *x = r.value;
                }
                Some(r)
            }
            None => None,
        };
        Ok(Action {
            values,
            dim: self.layout.dim() as u8,
            gripper,
        })
    }
}
