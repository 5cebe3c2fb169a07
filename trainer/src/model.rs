//! The trained heads: the shared MLP-ResNet trunk, the heatmap branches and the L1 regression
//! output, with forward and hand-written backward passes over a batch of chunk slots.
//!
//! Parameters live in one `Vec<f32>` in `HeadSpec::tensors()` order, so the weights file is that
//! vector behind the core's header, and gradients and optimizer moments use the same layout.

use actionmap_core::spec::{HeadKind, Kind, Param, TensorEntry};
use actionmap_core::synth::Rng;
use actionmap_core::{loss, nn};
use actionmap_core::{ChunkLogits, HeadSpec, InputMode};
use actionmap_host::kernels::Dispatch;
use rayon::prelude::*;

use crate::bf16::Precision;
use crate::grads::{Apply, Grads, Keep};
use crate::layers::{self, NormCache};
use crate::optim::AdamW;

/// A head being trained.
#[derive(Clone)]
pub struct Model {
    /// The head's description.
    pub spec: HeadSpec,
    /// Parameters, payload order.
    pub params: Vec<f32>,
    /// The arithmetic of the Linears' products (f32 unless set).
    pub precision: Precision,
    tensors: Vec<TensorEntry>,
}

/// One batch: `rows = B * T` chunk slots.
pub struct Batch<'a> {
    /// `[rows, H]` per slot, or `[B, H]` per observation.
    pub features: &'a [f32],
    /// `[rows, D]` actions in robot units.
    pub actions: &'a [f32],
    /// Number of chunk slots.
    pub rows: usize,
}

/// Loss terms of one batch, each a mean over its rows.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Loss {
    /// Translation soft CE.
    pub trans: f64,
    /// Rotation soft CE.
    pub rot: f64,
    /// Gripper BCE / CE.
    pub grip: f64,
    /// L1 on normalized actions (regression head).
    pub l1: f64,
}

impl Loss {
    /// The optimized total: trans + rot + grip (heatmap) or l1 (regression).
    pub fn total(&self) -> f64 {
        self.trans + self.rot + self.grip + self.l1
    }
}

/// Activations kept between forward and backward.
#[derive(Default)]
pub struct Cache {
    x0: Vec<f32>,
    ln0: Vec<f32>,
    norm0: NormCache,
    a0: Vec<f32>,
    blocks: Vec<BlockCache>,
    out: Vec<f32>,
    ht: Vec<f32>,
    hr: Vec<f32>,
    /// Translation logits `[rows, trans_bins]` (gradients after `loss_and_grad`).
    pub lt: Vec<f32>,
    /// Rotation logits `[rows, rot_bins]`.
    pub lr: Vec<f32>,
    /// Gripper logits `[rows, grip_bins]`, or the regression output `[rows, D]`.
    pub lg: Vec<f32>,
    on: Vec<f32>,
    norm_out: NormCache,
    tmp: Vec<f32>,
    /// The gradient tiles of [`Model::train_step`].
    scratch: Vec<f32>,
    /// The backward pass's activation gradients, kept for the next step: fresh megabytes
    /// each step were page faults, and under KVM the first write to a page read as zeros
    /// costs a TLB shootdown on the other core.
    back: [Vec<f32>; 4],
    /// The backward pass's bias gradients ([`Backward`]'s `db`), kept likewise.
    db: Vec<f32>,
}

#[derive(Default)]
struct BlockCache {
    norm: NormCache,
    ln: Vec<f32>,
    v: Vec<f32>,
}

impl Cache {
    /// A cache holding only output logits, for decoding stored logits.
    pub fn from_logits(lt: Vec<f32>, lr: Vec<f32>, lg: Vec<f32>) -> Cache {
        Cache {
            lt,
            lr,
            lg,
            ..Cache::default()
        }
    }

    /// The heatmap logits of the first `rows` slots of the last forward pass.
    pub fn logits(&self, spec: &HeadSpec, rows: usize) -> actionmap_core::Result<ChunkLogits<'_>> {
        fn part(v: &[f32], n: usize) -> &[f32] {
            v.get(..n).unwrap_or(v)
        }
        ChunkLogits::new(
            spec,
            part(&self.lt, rows * spec.trans_bins()),
            part(&self.lr, rows * spec.rot_bins()),
            part(&self.lg, rows * spec.grip_bins()),
        )
    }
}

impl Model {
    /// A freshly initialized head (PyTorch defaults: Linear `U(-1/sqrt(in), 1/sqrt(in))`,
    /// LayerNorm 1/0, slot embedding `N(0, 0.02)`), deterministic in `seed`.
    pub fn init(spec: HeadSpec, seed: u64) -> actionmap_core::Result<Model> {
        spec.validate()?;
        let tensors: Vec<TensorEntry> = spec.tensors()?.into_iter().collect();
        let mut params = vec![0.0f32; spec.param_count()?];
        let mut rng = Rng::new(seed);
        for t in &tensors {
            let fan_in = match t.param {
                Param::InputNorm
                | Param::InNorm
                | Param::BlockNorm(_)
                | Param::OutNorm
                | Param::SlotEmbed => 0,
                _ => linear_in(&tensors, t),
            };
            let dst = &mut params[t.offset..t.offset + t.len()];
            match (t.param, t.kind) {
                (Param::SlotEmbed, _) => dst.iter_mut().for_each(|p| *p = 0.02 * rng.normal()),
                // The input standardization starts as the identity; `fit` sets it from data.
                (
                    Param::InputNorm | Param::InNorm | Param::BlockNorm(_) | Param::OutNorm,
                    Kind::Weight,
                ) => dst.fill(1.0),
                (
                    Param::InputNorm | Param::InNorm | Param::BlockNorm(_) | Param::OutNorm,
                    Kind::Bias,
                ) => dst.fill(0.0),
                _ => {
                    let bound = 1.0 / (fan_in.max(1) as f32).sqrt();
                    dst.iter_mut().for_each(|p| *p = rng.range(-bound, bound));
                }
            }
        }
        Ok(Model {
            spec,
            params,
            precision: Precision::F32,
            tensors,
        })
    }

    /// A head from existing parameters (a loaded weights file or checkpoint).
    pub fn from_params(spec: HeadSpec, params: Vec<f32>) -> actionmap_core::Result<Model> {
        spec.validate()?;
        let tensors: Vec<TensorEntry> = spec.tensors()?.into_iter().collect();
        let expected = spec.param_count()?;
        if params.len() != expected {
            return Err(actionmap_core::Error::Length {
                what: actionmap_core::error::What::Payload,
                expected,
                actual: params.len(),
            });
        }
        Ok(Model {
            spec,
            params,
            precision: Precision::F32,
            tensors,
        })
    }

    /// A head from a weights file's contents.
    pub fn from_weights(w: actionmap_host::Weights) -> actionmap_core::Result<Model> {
        Model::from_params(w.spec, w.params)
    }

    /// Reads the weights file at `path`.
    pub fn read(path: &std::path::Path) -> Result<Model, crate::TrainError> {
        Ok(Model::from_weights(actionmap_host::weights::read(path)?)?)
    }

    /// Writes this head as a weights file at `path`, atomically.
    pub fn write(&self, path: &std::path::Path) -> Result<(), actionmap_host::WeightsError> {
        actionmap_host::weights::write(path, &self.spec, &self.params)
    }

    /// The tensors, payload order.
    pub fn tensors(&self) -> &[TensorEntry] {
        &self.tensors
    }

    /// The table entry of a tensor, if the head has it.
    fn entry(&self, param: Param, kind: Kind) -> Option<&TensorEntry> {
        entry(&self.tensors, param, kind)
    }

    fn find(&self, param: Param, kind: Kind) -> &TensorEntry {
        find(&self.tensors, param, kind)
    }

    fn p(&self, param: Param, kind: Kind) -> &[f32] {
        let t = self.find(param, kind);
        &self.params[t.offset..t.offset + t.len()]
    }

    /// Sets the fixed input standardization (`scale`, `shift` per feature dimension); a head
    /// without `input_norm` has none to set.
    pub fn set_input_norm(&mut self, scale: &[f32], shift: &[f32]) {
        for (kind, src) in [(Kind::Weight, scale), (Kind::Bias, shift)] {
            if let Some(&t) = self.entry(Param::InputNorm, kind) {
                self.params[t.offset..t.offset + t.len()].copy_from_slice(src);
            }
        }
    }

    /// The parameters of a tensor the head may lack (empty then).
    fn p_opt(&self, param: Param, kind: Kind) -> &[f32] {
        self.entry(param, kind)
            .map_or(&[], |t| &self.params[t.offset..t.offset + t.len()])
    }

    /// Runs the forward pass; outputs are in `cache.lt`, `cache.lr`, `cache.lg`.
    pub fn forward(&self, batch: &Batch<'_>, cache: &mut Cache) {
        let s = &self.spec;
        let (h, d) = (s.in_dim as usize, s.hidden as usize);
        let rows = batch.rows;
        cache.x0.resize(rows * h, 0.0);
        // The features, standardized as the core's forward does (`nn::affine` with the fixed
        // input_norm tensors, empty without it), then the slot embedding.
        let (scale, shift) = (
            self.p_opt(Param::InputNorm, Kind::Weight),
            self.p_opt(Param::InputNorm, Kind::Bias),
        );
        let e = self.p_opt(Param::SlotEmbed, Kind::Weight);
        let t = s.chunk();
        cache.x0.par_chunks_mut(h).enumerate().for_each(|(r, x)| {
            let f = match s.input {
                InputMode::PerSlot => &batch.features[r * h..][..h],
                InputMode::PerObservation => &batch.features[(r / t) * h..][..h],
            };
            x.copy_from_slice(f);
            nn::affine(x, scale, shift);
            if s.input == InputMode::PerObservation {
                x.iter_mut()
                    .zip(&e[(r % t) * h..][..h])
                    .for_each(|(xi, &ei)| *xi += ei);
            }
        });
        let (g0, b0) = (
            self.p(Param::InNorm, Kind::Weight),
            self.p(Param::InNorm, Kind::Bias),
        );
        layers::layer_norm(&cache.x0, h, g0, b0, &mut cache.ln0, &mut cache.norm0);
        self.linear(Param::InProj, &cache.ln0, h, &mut cache.a0);
        layers::relu(&mut cache.a0);
        cache.out.clone_from(&cache.a0);
        cache
            .blocks
            .resize_with(usize::from(s.blocks), BlockCache::default);
        for (i, bc) in cache.blocks.iter_mut().enumerate() {
            let i = i as u8;
            let (g, b) = (
                self.p(Param::BlockNorm(i), Kind::Weight),
                self.p(Param::BlockNorm(i), Kind::Bias),
            );
            layers::layer_norm(&cache.out, d, g, b, &mut bc.ln, &mut bc.norm);
            self.linear(Param::BlockLinear(i), &bc.ln, d, &mut bc.v);
            layers::relu(&mut bc.v);
            cache
                .out
                .par_iter_mut()
                .zip(bc.v.par_iter())
                .for_each(|(o, &v)| *o += v);
        }
        match s.kind {
            HeadKind::Heatmap => {
                let (th, rh) = (s.trans_hidden as usize, s.rot_hidden as usize);
                let (out, ht, lt) = (&cache.out, &mut cache.ht, &mut cache.lt);
                self.branch_forward(Param::TransHidden, Param::TransOut, out, th, ht, lt);
                if s.rot_grid.is_some() {
                    let (hr, lr) = (&mut cache.hr, &mut cache.lr);
                    self.branch_forward(Param::RotHidden, Param::RotOut, out, rh, hr, lr);
                } else {
                    cache.lr.clear();
                    cache.lr.resize(rows, 0.0);
                }
                if s.grip_bins > 0 {
                    self.linear(Param::Grip, &cache.out, d, &mut cache.lg);
                } else {
                    cache.lg.clear();
                    cache.lg.resize(rows, 0.0);
                }
            }
            HeadKind::Regression => {
                let (g, b) = (
                    self.p(Param::OutNorm, Kind::Weight),
                    self.p(Param::OutNorm, Kind::Bias),
                );
                layers::layer_norm(&cache.out, d, g, b, &mut cache.on, &mut cache.norm_out);
                self.linear(Param::Out, &cache.on, d, &mut cache.lg);
            }
        }
    }

    /// Forward, loss and backward for one batch; `grads` (payload layout) is overwritten.
    pub fn loss_and_grad(
        &self,
        batch: &Batch<'_>,
        cache: &mut Cache,
        grads: &mut [f32],
    ) -> actionmap_core::Result<Loss> {
        self.forward(batch, cache);
        let loss = self.output_grad(batch, cache)?;
        // Every gradient is written, never accumulated, so `grads` needs no zeroing pass.
        let mut sink = Keep::new(&self.params, grads);
        Backward::run(&self.spec, &self.tensors, &mut sink, self.precision, cache);
        Ok(loss)
    }

    /// One training step: forward, loss, and a backward pass that applies each gradient with
    /// `opt` at learning rate `lr` as soon as it is complete ([`Apply`]): the parameters
    /// [`Model::loss_and_grad`] and [`AdamW::step`] would give, without a full-size gradient
    /// buffer. A loss that cannot be formed (NaN logits) leaves the parameters untouched.
    pub fn train_step(
        &mut self,
        batch: &Batch<'_>,
        cache: &mut Cache,
        opt: &mut AdamW,
        lr: f32,
    ) -> actionmap_core::Result<Loss> {
        self.forward(batch, cache);
        let loss = self.output_grad(batch, cache)?;
        let mut scratch = std::mem::take(&mut cache.scratch);
        let fixed = self.spec.fixed_params();
        let mut sink = Apply::new(&mut self.params, opt, lr, fixed, &mut scratch);
        Backward::run(&self.spec, &self.tensors, &mut sink, self.precision, cache);
        cache.scratch = scratch;
        Ok(loss)
    }

    /// Forward pass and loss only (validation): no backward pass.
    pub fn loss(&self, batch: &Batch<'_>, cache: &mut Cache) -> actionmap_core::Result<Loss> {
        self.forward(batch, cache);
        self.output_grad(batch, cache)
    }

    /// The loss of the forward outputs in `cache`, replacing them with their gradients.
    pub fn output_grad(
        &self,
        batch: &Batch<'_>,
        cache: &mut Cache,
    ) -> actionmap_core::Result<Loss> {
        let s = &self.spec;
        let rows = batch.rows;
        let dim = s.layout.dim();
        let scale = 1.0 / rows as f32;
        match s.kind {
            HeadKind::Heatmap => {
                let (nt, nr, ng) = (s.trans_bins(), s.rot_bins(), s.grip_bins());
                let kernels = Dispatch::detect();
                // Absent branches keep one dummy logit per row so the rows zip uniformly.
                let per_row: Vec<actionmap_core::Result<[f64; 3]>> = cache
                    .lt
                    .par_chunks_mut(nt)
                    .zip(cache.lr.par_chunks_mut(nr.max(1)))
                    .zip(cache.lg.par_chunks_mut(ng.max(1)))
                    .enumerate()
                    .map(|(r, ((lt, lr), lg))| {
                        let target = s.target(&batch.actions[r * dim..][..dim])?;
                        let ct = kernels.soft_cross_entropy_grad(lt, &target.trans, scale)?;
                        let cr = match &target.rot {
                            Some(q) if nr > 0 => kernels.soft_cross_entropy_grad(lr, q, scale)?,
                            _ => 0.0,
                        };
                        let cg = match target.grip {
                            Some(y) if ng == 1 => {
                                let z = lg[0];
                                lg[0] = scale * loss::bce_with_logits_grad(z, y);
                                loss::bce_with_logits(z, y)
                            }
                            Some(y) if ng == 2 => {
                                loss::one_hot_cross_entropy_grad(lg, usize::from(y), scale)?
                            }
                            _ => 0.0,
                        };
                        Ok([f64::from(ct), f64::from(cr), f64::from(cg)])
                    })
                    .collect();
                let mut l = Loss::default();
                for r in per_row {
                    let [a, b, c] = r?;
                    l.trans += a;
                    l.rot += b;
                    l.grip += c;
                }
                l.trans /= rows as f64;
                l.rot /= rows as f64;
                l.grip /= rows as f64;
                Ok(l)
            }
            HeadKind::Regression => {
                let n = (rows * dim) as f32;
                let per_row: Vec<actionmap_core::Result<f64>> = cache
                    .lg
                    .par_chunks_mut(dim)
                    .enumerate()
                    .map(|(r, pred)| {
                        let u = s.normalize(&batch.actions[r * dim..][..dim])?;
                        let mut sum = 0.0f64;
                        for (p, &t) in pred.iter_mut().zip(&u) {
                            sum += f64::from((*p - t).abs());
                            *p = loss::l1_grad(*p, t) / n;
                        }
                        Ok(sum)
                    })
                    .collect();
                let mut total = 0.0;
                for r in per_row {
                    total += r?;
                }
                Ok(Loss {
                    l1: total / f64::from(n),
                    ..Loss::default()
                })
            }
        }
    }

    /// `y = x W^T + b` with `param`'s weight and bias; `x` is `[rows, i]`.
    fn linear(&self, param: Param, x: &[f32], i: usize, y: &mut Vec<f32>) {
        layers::linear(
            x,
            i,
            self.p(param, Kind::Weight),
            self.p(param, Kind::Bias),
            y,
            self.precision,
        );
    }

    /// `trunk -> Linear -> ReLU (hidden, width hw) -> Linear -> logits`.
    fn branch_forward(
        &self,
        hid_p: Param,
        out_p: Param,
        trunk: &[f32],
        hw: usize,
        hidden: &mut Vec<f32>,
        logits: &mut Vec<f32>,
    ) {
        self.linear(hid_p, trunk, self.spec.hidden as usize, hidden);
        layers::relu(hidden);
        self.linear(out_p, hidden, hw, logits);
    }
}

/// The backward pass over the tensors of a head, gradients into `sink`.
struct Backward<'a> {
    spec: &'a HeadSpec,
    tensors: &'a [TensorEntry],
    sink: &'a mut dyn Grads,
    precision: Precision,
    /// The bias gradient of the Linear whose weight's tiles are being formed (bf16).
    db: Vec<f32>,
}

impl Backward<'_> {
    fn find(&self, param: Param, kind: Kind) -> TensorEntry {
        *find(self.tensors, param, kind)
    }

    /// The backward pass of the head `spec` (its `tensors`) from the output gradients in
    /// `cache` (after `output_grad`), gradients into `sink`.
    fn run(
        spec: &HeadSpec,
        tensors: &[TensorEntry],
        sink: &mut dyn Grads,
        precision: Precision,
        cache: &mut Cache,
    ) {
        let mut b = Backward {
            spec,
            tensors,
            sink,
            precision,
            db: std::mem::take(&mut cache.db),
        };
        b.pass(cache);
        cache.db = b.db;
    }

    fn pass(&mut self, cache: &mut Cache) {
        let s = self.spec;
        let (h, d) = (s.in_dim as usize, s.hidden as usize);
        let rows = cache.out.len() / d;
        let [mut dout, mut dh, mut du, mut dln0] = std::mem::take(&mut cache.back);
        zeroed(&mut dout, rows * d);
        match s.kind {
            HeadKind::Heatmap => {
                let th = s.trans_hidden as usize;
                zeroed(&mut dh, rows * th);
                self.branch(
                    Param::TransOut,
                    Param::TransHidden,
                    &cache.lt,
                    &cache.ht,
                    &cache.out,
                    &mut dh,
                    &mut dout,
                );
                if s.rot_grid.is_some() {
                    zeroed(&mut dh, rows * s.rot_hidden as usize);
                    self.branch(
                        Param::RotOut,
                        Param::RotHidden,
                        &cache.lr,
                        &cache.hr,
                        &cache.out,
                        &mut dh,
                        &mut dout,
                    );
                }
                if s.grip_bins > 0 {
                    self.linear(Param::Grip, &cache.lg, &cache.out, Some((&mut dout, true)));
                }
            }
            HeadKind::Regression => {
                zeroed(&mut dh, rows * d);
                self.linear(Param::Out, &cache.lg, &cache.on, Some((&mut dh, false)));
                let dx = Some((dout.as_mut_slice(), true));
                self.norm(Param::OutNorm, &dh, &cache.norm_out, dx);
            }
        }
        // Residual blocks, last first: a' = a + relu(W LN(a) + b).
        cache.tmp.resize(rows * d, 0.0);
        for (i, bc) in cache.blocks.iter().enumerate().rev() {
            let i = i as u8;
            du.clone_from(&dout);
            layers::relu_backward(&mut du, &bc.v);
            let dx = Some((cache.tmp.as_mut_slice(), false));
            self.linear(Param::BlockLinear(i), &du, &bc.ln, dx);
            let dx = Some((dout.as_mut_slice(), true));
            self.norm(Param::BlockNorm(i), &cache.tmp, &bc.norm, dx);
        }
        // Input projection and LayerNorm.
        layers::relu_backward(&mut dout, &cache.a0);
        zeroed(&mut dln0, rows * h);
        self.linear(Param::InProj, &dout, &cache.ln0, Some((&mut dln0, false)));
        if s.input == InputMode::PerObservation {
            let dx0 = &mut du;
            zeroed(dx0, rows * h);
            self.norm(Param::InNorm, &dln0, &cache.norm0, Some((dx0, false)));
            let e = self.find(Param::SlotEmbed, Kind::Weight);
            let range = e.offset..e.offset + e.len();
            let (_, de) = self.sink.open(range.clone());
            de.fill(0.0);
            let t = s.chunk();
            for (r, row) in dx0.chunks_exact(h).enumerate() {
                for (o, &v) in de[(r % t) * h..][..h].iter_mut().zip(row) {
                    *o += v;
                }
            }
            self.sink.close(range);
        } else {
            self.norm(Param::InNorm, &dln0, &cache.norm0, None);
        }
        cache.back = [dout, dh, du, dln0];
    }

    /// Backward of the Linear `param` (`y = x W^T + b`, `x: [rows, i]`): its weight and bias
    /// gradients, and `dx (+)= dy W` when asked.
    fn linear(&mut self, param: Param, dy: &[f32], x: &[f32], dx: Option<(&mut [f32], bool)>) {
        let (w, b) = (self.find(param, Kind::Weight), self.find(param, Kind::Bias));
        let (o, i) = (w.shape[0], w.shape[1]);
        // The input's gradient first: it reads W, which the sink may update once W's gradient
        // is complete.
        if let Some((dx, add)) = dx {
            let wp = &self.sink.params()[w.offset..w.offset + w.len()];
            layers::linear_input_grad(dy, wp, i, dx, add, self.precision);
        }
        let grad = layers::WeightGrad::new(x, i, self.precision);
        // The bias's gradient tile by tile beside the weight's where that is cheap, else whole.
        let fused = grad.sums_bias();
        let bias = b.offset..b.offset + b.len();
        if fused {
            self.db.resize(o, 0.0);
        } else {
            layers::bias_grad(dy, o, 0..o, self.sink.open(bias.clone()).1);
            self.sink.close(bias.clone());
        }
        let tile = self.sink.tile_rows(o, i).max(1);
        for first in (0..o).step_by(tile) {
            let out = first..(first + tile).min(o);
            let range = w.offset + out.start * i..w.offset + out.end * i;
            let db = fused.then(|| &mut self.db[out.clone()]);
            grad.tile(dy, o, out, self.sink.open(range.clone()).1, db);
            self.sink.close(range);
        }
        if fused {
            self.sink.open(bias.clone()).1.copy_from_slice(&self.db);
            self.sink.close(bias);
        }
    }

    /// Backward of the LayerNorm `param` over rows of `n = g.len()`: its gain and bias
    /// gradients (adjacent in the payload), and `dx` when asked.
    fn norm(
        &mut self,
        param: Param,
        dy: &[f32],
        cache: &NormCache,
        dx: Option<(&mut [f32], bool)>,
    ) {
        let (g, b) = (self.find(param, Kind::Weight), self.find(param, Kind::Bias));
        let range = g.offset..b.offset + b.len();
        let (params, buf) = self.sink.open(range.clone());
        let (dg, db) = buf.split_at_mut(g.len());
        let gain = &params[g.offset..g.offset + g.len()];
        layers::layer_norm_backward(dy, g.len(), gain, cache, dg, db, dx);
        self.sink.close(range);
    }

    /// Backward of `trunk -> Linear -> ReLU -> Linear -> logits`; `dlogits` are the logits'
    /// gradients, `hidden` the ReLU output; adds into `dout`.
    #[allow(clippy::too_many_arguments)]
    fn branch(
        &mut self,
        out_p: Param,
        hid_p: Param,
        dlogits: &[f32],
        hidden: &[f32],
        trunk: &[f32],
        dh: &mut [f32],
        dout: &mut [f32],
    ) {
        self.linear(out_p, dlogits, hidden, Some((dh, false)));
        layers::relu_backward(dh, hidden);
        self.linear(hid_p, dh, trunk, Some((dout, true)));
    }
}

/// `v` as `n` zeros, its allocation kept.
fn zeroed(v: &mut Vec<f32>, n: usize) {
    v.clear();
    v.resize(n, 0.0);
}

/// The table entry of a tensor, if the head has it.
fn entry(tensors: &[TensorEntry], param: Param, kind: Kind) -> Option<&TensorEntry> {
    tensors.iter().find(|t| t.param == param && t.kind == kind)
}

/// The table entry of a tensor every head of its kind has.
fn find(tensors: &[TensorEntry], param: Param, kind: Kind) -> &TensorEntry {
    entry(tensors, param, kind).expect("tensor of a validated spec")
}

/// The input width of the Linear whose weight or bias `t` is.
fn linear_in(tensors: &[TensorEntry], t: &TensorEntry) -> usize {
    tensors
        .iter()
        .find(|w| w.param == t.param && w.kind == Kind::Weight && w.rank == 2)
        .map_or(1, |w| w.shape[1])
}
