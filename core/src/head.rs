//! The head's forward pass, from weights borrowed in place.
//!
//! The published shape: `LayerNorm -> Linear -> ReLU -> N x (x + ReLU(Linear(LayerNorm(x))))`
//! for the trunk, then a translation branch `Linear -> ReLU -> Linear`, a rotation branch of the
//! same form and a gripper `Linear`. Weights are `[out, in]` row-major f32, read straight from the
//! payload slice; activations live in a caller-provided scratch slice. Nothing is allocated or
//! copied, so the pass can run in a control loop, one slot per call if the budget asks for it.
//!
//! ```
//! use actionmap_core::{Head, HeadSpec, LogitsMut};
//! let spec = HeadSpec::example()?;
//! let params = vec![0.01f32; spec.param_count()?];
//! let head = Head::new(spec, &params)?;
//! let s = head.spec();
//! let features = vec![0.5f32; s.feature_len()];
//! let mut scratch = vec![0.0; s.scratch_len()];
//! let (mut t, mut g) = (vec![0.0; s.chunk() * s.trans_bins()], vec![0.0; s.chunk()]);
//! head.forward(&features, &mut scratch, LogitsMut { trans: &mut t, rot: &mut [], grip: &mut g })?;
//! assert!(t.iter().all(|v| v.is_finite()));
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use crate::error::{Error, Result, What};
use crate::logits::LogitsMut;
use crate::nn;
use crate::slot_pass::SlotPass;
use crate::spec::{HeadKind, HeadSpec, Kind, Param, TensorTable};

/// A head: its spec and its parameters, borrowed.
#[derive(Debug, Clone)]
pub struct Head<'a> {
    spec: HeadSpec,
    params: &'a [f32],
    tensors: TensorTable,
}

/// A buffer of `actual` elements where exactly `expected` are needed.
fn need(what: What, expected: usize, actual: usize) -> Result<()> {
    length(what, expected, actual, actual == expected)
}

/// A buffer of `actual` elements where at least `expected` are needed.
fn at_least(what: What, expected: usize, actual: usize) -> Result<()> {
    length(what, expected, actual, actual >= expected)
}

fn length(what: What, expected: usize, actual: usize, ok: bool) -> Result<()> {
    if ok {
        Ok(())
    } else {
        Err(Error::Length {
            what,
            expected,
            actual,
        })
    }
}

impl<'a> Head<'a> {
    /// A head over `params`, which must hold exactly `spec.param_count()` values.
    pub fn new(spec: HeadSpec, params: &'a [f32]) -> Result<Self> {
        spec.validate()?;
        let tensors = spec.tensors()?;
        need(What::Payload, spec.param_count()?, params.len())?;
        Ok(Head {
            spec,
            params,
            tensors,
        })
    }

    /// Parses a weights file in place (see [`crate::format`]).
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self> {
        let file = crate::format::parse(bytes)?;
        Head::new(file.spec, file.params)
    }

    /// The head's spec.
    pub fn spec(&self) -> &HeadSpec {
        &self.spec
    }

    /// All parameters, in payload order.
    pub fn params(&self) -> &'a [f32] {
        self.params
    }

    /// The parameters of one tensor (empty if the head has no such tensor).
    pub fn tensor(&self, param: Param, kind: Kind) -> &'a [f32] {
        self.tensors
            .iter()
            .find(|t| t.param == param && t.kind == kind)
            .and_then(|t| self.params.get(t.offset..t.offset + t.len()))
            .unwrap_or(&[])
    }

    fn linear(&self, p: Param, x: &[f32], y: &mut [f32], relu: bool) {
        nn::linear(
            self.tensor(p, Kind::Weight),
            self.tensor(p, Kind::Bias),
            x,
            y,
            relu,
        );
    }

    /// Standardizes one slot's features in place, `x * scale + shift` per dimension (nothing
    /// for a head without [`HeadSpec::input_norm`]).
    pub fn standardize(&self, x: &mut [f32]) {
        let p = Param::InputNorm;
        nn::affine(x, self.tensor(p, Kind::Weight), self.tensor(p, Kind::Bias));
    }

    pub(crate) fn layer_norm(&self, p: Param, x: &mut [f32]) {
        nn::layer_norm(x, self.tensor(p, Kind::Weight), self.tensor(p, Kind::Bias));
    }

    /// Runs all `T` slots of a heatmap head: `features` is `[T, H]` (per slot) or `[H]` (per
    /// observation); `scratch` holds at least [`HeadSpec::scratch_len`] elements.
    pub fn forward(&self, features: &[f32], scratch: &mut [f32], out: LogitsMut<'_>) -> Result<()> {
        let s = &self.spec;
        self.check_heatmap(s.chunk(), &out)?;
        need(What::Features, s.feature_len(), features.len())?;
        at_least(What::Scratch, s.scratch_len(), scratch.len())?;
        let (h, d) = (s.in_dim as usize, s.hidden as usize);
        let (th, rh) = (s.trans_hidden as usize, s.rot_hidden as usize);
        let short = Error::Length {
            what: What::Scratch,
            expected: s.scratch_len(),
            actual: scratch.len(),
        };
        let (trunk, rest) = scratch.split_at_mut_checked(h + 2 * d).ok_or(short)?;
        let (hid_t, rest) = rest.split_at_mut_checked(s.chunk() * th).ok_or(short)?;
        let rot_len = if s.rot_grid.is_some() {
            s.chunk() * rh
        } else {
            0
        };
        let hid_r = rest.get_mut(..rot_len).ok_or(short)?;
        let ng = s.grip_bins();
        for t in 0..s.chunk() {
            let (act, _) = self.trunk(t, features, trunk)?;
            let hid = hid_t.get_mut(t * th..(t + 1) * th).unwrap_or(&mut []);
            self.linear(Param::TransHidden, act, hid, true);
            if let Some(hid) = hid_r.get_mut(t * rh..(t + 1) * rh) {
                self.linear(Param::RotHidden, act, hid, true);
            }
            if let Some(grip) = out.grip.get_mut(t * ng..(t + 1) * ng) {
                self.linear(Param::Grip, act, grip, false);
            }
        }
        // The output layers, the head's largest matrices, for all slots at once.
        let rows = |p: Param, x: &[f32], y: &mut [f32]| {
            let (w, b) = (self.tensor(p, Kind::Weight), self.tensor(p, Kind::Bias));
            nn::linear_rows(w, b, x, y, false);
        };
        rows(Param::TransOut, hid_t, out.trans);
        rows(Param::RotOut, hid_r, out.rot);
        Ok(())
    }

    /// Runs slot `t` of a heatmap head only, writing `[bins]` per branch; lets a controller
    /// spread a chunk's work over several ticks (in finer steps: [`Head::advance_slot`]).
    /// `scratch` holds at least [`HeadSpec::slot_scratch_len`] elements.
    pub fn forward_slot(
        &self,
        t: usize,
        features: &[f32],
        scratch: &mut [f32],
        mut out: LogitsMut<'_>,
    ) -> Result<()> {
        let mut pass = SlotPass::new(t);
        while !self.advance_slot(&mut pass, features, scratch, out.reborrow(), usize::MAX)? {}
        Ok(())
    }

    /// Checks the lengths of `features` and of a scratch that needs `scratch_len` elements.
    pub(crate) fn check_inputs(
        &self,
        features: &[f32],
        scratch: &[f32],
        scratch_len: usize,
    ) -> Result<()> {
        need(What::Features, self.spec.feature_len(), features.len())?;
        at_least(What::Scratch, scratch_len, scratch.len())
    }

    /// Checks that this is a heatmap head and `out` holds `slots` slots of every branch.
    pub(crate) fn check_heatmap(&self, slots: usize, out: &LogitsMut<'_>) -> Result<()> {
        let s = &self.spec;
        if s.kind != HeadKind::Heatmap {
            return Err(Error::Shape {
                what: "a regression head has no heatmaps: use forward_regression",
            });
        }
        need(What::Translation, slots * s.trans_bins(), out.trans.len())?;
        need(What::Rotation, slots * s.rot_bins(), out.rot.len())?;
        need(What::Gripper, slots * s.grip_bins(), out.grip.len())
    }

    /// Runs all `T` slots of a regression (L1) head: `out` receives the normalized actions
    /// `[T, D]` (decode them with [`HeadSpec::decode_regression`]).
    pub fn forward_regression(
        &self,
        features: &[f32],
        scratch: &mut [f32],
        out: &mut [f32],
    ) -> Result<()> {
        let s = &self.spec;
        if s.kind != HeadKind::Regression {
            return Err(Error::Shape {
                what: "a heatmap head has no regression output: use forward",
            });
        }
        let dim = s.layout.dim();
        need(What::Output, s.chunk() * dim, out.len())?;
        need(What::Features, s.feature_len(), features.len())?;
        at_least(What::Scratch, s.scratch_len(), scratch.len())?;
        for (t, row) in out.chunks_exact_mut(dim).enumerate() {
            let (act, _) = self.trunk(t, features, scratch)?;
            self.layer_norm(Param::OutNorm, act);
            self.linear(Param::Out, act, row, false);
        }
        Ok(())
    }
}
