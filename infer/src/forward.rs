//! The head's forward pass for many slots and observations at once, as matrix products.
//!
//! The same layers as the core's [`Head::forward`] (the per-row LayerNorm is the core's own
//! [`nn::layer_norm`]), but every Linear runs over all `rows = observations * T` slots as one
//! faer product, so each weight matrix is read once per call rather than once per slot, at the
//! machine's GEMM rate. The products add in another order than the core's eight-lane dot
//! products, so logits agree to rounding (1e-5 relative; `infer/tests/forward.rs`). The Linear
//! weights are read in either [`Layout`]: the weights file's, or transposed once by an engine.

use actionmap_core::error::{Error, Result, What};
use actionmap_core::spec::{HeadKind, Kind, Param};
use actionmap_core::{math, nn, ChunkLogits, Head, InputMode};
use faer::Par;

use crate::gemm::{self, Layout};

/// Activations and outputs of a batched forward pass, reused across calls (grown as needed).
#[derive(Debug, Default, Clone)]
pub struct Workspace {
    x: Vec<f32>,
    act: Vec<f32>,
    tmp: Vec<f32>,
    v: Vec<f32>,
    hid_t: Vec<f32>,
    hid_r: Vec<f32>,
    trans: Vec<f32>,
    rot: Vec<f32>,
    /// Gripper logits (heatmap head) or normalized actions (regression head).
    out: Vec<f32>,
    rows: usize,
}

/// `v` resized to `n` elements (new ones 0; every element is overwritten before it is read).
fn sized(v: &mut Vec<f32>, n: usize) -> &mut [f32] {
    v.resize(n, 0.0);
    v.as_mut_slice()
}

impl Workspace {
    /// Slots of the last forward pass.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// The heatmap logits of the last forward pass, every slot of every observation.
    pub fn logits(&self, head: &Head<'_>) -> Result<ChunkLogits<'_>> {
        ChunkLogits::new(head.spec(), &self.trans, &self.rot, &self.out)
    }

    /// A regression head's normalized actions `[rows, D]` from the last forward pass.
    pub fn regression(&self) -> &[f32] {
        &self.out
    }

    /// The outputs of the last forward pass: translation, rotation and gripper logits
    /// `[rows, bins]` each (a regression head's actions in the last, the others empty).
    pub fn outputs(&self) -> (&[f32], &[f32], &[f32]) {
        (&self.trans, &self.rot, &self.out)
    }

    /// [`Workspace::outputs`], writable (a decoder that ensembles two chunks rewrites them).
    pub fn outputs_mut(&mut self) -> [&mut [f32]; 3] {
        [&mut self.trans, &mut self.rot, &mut self.out]
    }

    /// [`Workspace::outputs`], moved out (the next pass allocates them anew).
    pub fn take_outputs(&mut self) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        self.rows = 0;
        (
            std::mem::take(&mut self.trans),
            std::mem::take(&mut self.rot),
            std::mem::take(&mut self.out),
        )
    }
}

/// Runs `head` on `observations` observations' features (`observations * feature_len()`
/// values, row-major): logits (heatmap head) or normalized actions (regression head) of every
/// slot into `ws`. `layout` says how `head`'s Linear weights are stored; `par` is faer's
/// parallelism for the products.
pub fn forward(
    head: &Head<'_>,
    layout: Layout,
    features: &[f32],
    observations: usize,
    ws: &mut Workspace,
    par: Par,
) -> Result<()> {
    let s = head.spec();
    let (t, h, d) = (s.chunk(), s.in_dim as usize, s.hidden as usize);
    let expected = observations * s.feature_len();
    if features.len() != expected {
        return Err(Error::Length {
            what: What::Features,
            expected,
            actual: features.len(),
        });
    }
    math::check_finite(features, What::Features)?;
    let rows = observations * t;
    ws.rows = rows;
    let w = |p: Param| head.tensor(p, Kind::Weight);
    let b = |p: Param| head.tensor(p, Kind::Bias);
    let linear = |p: Param, x: &[f32], y: &mut [f32], relu: bool| {
        gemm::linear(w(p), b(p), x, y, relu, layout, par);
    };

    // The trunk's input, one row per slot: the slot's features, or the observation's plus the
    // slot's learned embedding; standardized first if the head says so.
    let x = sized(&mut ws.x, rows * h);
    match s.input {
        InputMode::PerSlot => {
            x.copy_from_slice(features);
            x.chunks_exact_mut(h).for_each(|row| head.standardize(row));
        }
        InputMode::PerObservation => {
            let embed = w(Param::SlotEmbed);
            for (r, row) in x.chunks_exact_mut(h).enumerate() {
                let f = features
                    .get((r / t) * h..(r / t + 1) * h)
                    .unwrap_or_default();
                row.iter_mut().zip(f).for_each(|(xi, &fi)| *xi = fi);
                head.standardize(row);
                let e = embed.get((r % t) * h..(r % t + 1) * h).unwrap_or_default();
                row.iter_mut().zip(e).for_each(|(xi, &ei)| *xi += ei);
            }
        }
    }
    for row in x.chunks_exact_mut(h) {
        nn::layer_norm(row, w(Param::InNorm), b(Param::InNorm));
    }
    let act = sized(&mut ws.act, rows * d);
    linear(Param::InProj, x, act, true);
    let (tmp, v) = (sized(&mut ws.tmp, rows * d), sized(&mut ws.v, rows * d));
    for blk in 0..s.blocks {
        tmp.copy_from_slice(act);
        for row in tmp.chunks_exact_mut(d) {
            nn::layer_norm(row, w(Param::BlockNorm(blk)), b(Param::BlockNorm(blk)));
        }
        linear(Param::BlockLinear(blk), tmp, v, false);
        // The core's residual update (`nn::residual_relu`): x += ReLU(v).
        for (a, &vi) in act.iter_mut().zip(v.iter()) {
            *a += if vi > 0.0 { vi } else { 0.0 };
        }
    }

    match s.kind {
        HeadKind::Heatmap => {
            let hid_t = sized(&mut ws.hid_t, rows * s.trans_hidden as usize);
            linear(Param::TransHidden, act, hid_t, true);
            linear(
                Param::TransOut,
                hid_t,
                sized(&mut ws.trans, rows * s.trans_bins()),
                false,
            );
            let rot = sized(&mut ws.rot, rows * s.rot_bins());
            if s.rot_grid.is_some() {
                let hid_r = sized(&mut ws.hid_r, rows * s.rot_hidden as usize);
                linear(Param::RotHidden, act, hid_r, true);
                linear(Param::RotOut, hid_r, rot, false);
            }
            linear(
                Param::Grip,
                act,
                sized(&mut ws.out, rows * s.grip_bins()),
                false,
            );
        }
        HeadKind::Regression => {
            tmp.copy_from_slice(act);
            for row in tmp.chunks_exact_mut(d) {
                nn::layer_norm(row, w(Param::OutNorm), b(Param::OutNorm));
            }
            linear(
                Param::Out,
                tmp,
                sized(&mut ws.out, rows * s.layout.dim()),
                false,
            );
        }
    }
    Ok(())
}
