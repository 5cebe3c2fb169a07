//! Evaluation: validation loss, per-axis error in robot units, gripper accuracy, and every
//! decoder of the paper's ablation on the same logits.
//!
//! The forward passes and decodes are `actionmap-infer`'s (the head as matrix products, every
//! slot decoded in parallel on the CPU's kernels), the server's very path; only the loss is the
//! trainer's own.

use actionmap_core::spec::HeadKind;
use actionmap_core::{ChunkLogits, Decoder, Head, HeadSpec, ABLATION};
use actionmap_host::{tensors, Dataset};
use actionmap_infer::decode::decode_slots;
use actionmap_infer::gemm::Layout;
use actionmap_infer::{forward, Dispatch, Workspace};
use serde::Serialize;

use crate::batch::gather;
use crate::error::TrainError;
use crate::model::{Cache, Model};
use crate::threads;

/// One decoder's errors.
#[derive(Debug, Clone, Serialize)]
pub struct DecoderRow {
    /// The decoder's text form.
    pub decoder: String,
    /// Mean absolute error per action dimension, robot units.
    pub mae: Vec<f64>,
    /// Mean over the translation and rotation dimensions.
    pub mean_mae: f64,
}

/// The evaluation of a head on a set of samples.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Samples evaluated.
    pub samples: usize,
    /// Mean loss (the head's own objective).
    pub loss: f64,
    /// Head's default decoder.
    pub default_decoder: String,
    /// MAE per dimension with the default decoder.
    pub mae: Vec<f64>,
    /// Gripper accuracy (command side vs ground truth), if the layout has a gripper.
    pub gripper_accuracy: Option<f64>,
    /// Every decoder of the ablation (one row, the regression itself, for an L1 head).
    pub decoders: Vec<DecoderRow>,
}

/// Decoded actions `[rows, D]` of `model` on samples `idx`, with `decoder` (ignored by a
/// regression head).
pub fn predict(
    model: &Model,
    ds: &Dataset,
    idx: &[usize],
    decoder: &Decoder,
    batch: usize,
) -> Result<Vec<f32>, TrainError> {
    Ok(predict_with_logits(model, ds, idx, decoder, batch, false)?.0)
}

/// The batched forward pass over `n` observations' features, on the file's weight layout
/// (many rows per product: faer's packing costs little here).
fn forward_rows(
    head: &Head<'_>,
    features: &[f32],
    n: usize,
    ws: &mut Workspace,
) -> actionmap_core::Result<()> {
    forward(head, Layout::Payload, features, n, ws, threads::par())
}

/// Like [`predict`], with `keep_logits` also returning the raw outputs: translation, rotation
/// and gripper logits (the regression output in the last for an L1 head), `[rows, bins]` each.
pub fn predict_with_logits(
    model: &Model,
    ds: &Dataset,
    idx: &[usize],
    decoder: &Decoder,
    batch: usize,
    keep_logits: bool,
) -> Result<Logits, TrainError> {
    let (mut actions, mut lt, mut lr, mut lg) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let head = Head::new(model.spec.clone(), &model.params)?;
    let mut ws = Workspace::default();
    for chunk in idx.chunks(batch.max(1)) {
        let g = gather(ds, chunk);
        forward_rows(&head, &g.features, chunk.len(), &mut ws)?;
        actions.extend(decode_outputs(&head, &ws, decoder)?);
        if keep_logits {
            match model.spec.kind {
                HeadKind::Heatmap => {
                    let (t, r, gr) = ws.outputs();
                    lt.extend_from_slice(t);
                    lr.extend_from_slice(r);
                    lg.extend_from_slice(gr);
                }
                // A regression head has no heatmaps (its `lt` / `lr` stay empty).
                HeadKind::Regression => lg.extend_from_slice(ws.regression()),
            }
        }
    }
    Ok((actions, lt, lr, lg))
}

/// Decoded actions and the translation, rotation and gripper outputs.
pub type Logits = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>);

/// Decodes a logits file (`translation` [N, bins], `rotation` [N, bins], `gripper` [N, 1|2])
/// with `model`'s grids and normalization; returns the actions `[N, D]` and N.
pub fn decode_file(
    model: &Model,
    path: &std::path::Path,
    decoder: &Decoder,
) -> Result<(Vec<f32>, usize), TrainError> {
    let s = &model.spec;
    if s.kind != HeadKind::Heatmap {
        return Err(TrainError::Config(format!(
            "{}: an L1 regression head has no heatmaps to decode",
            path.display()
        )));
    }
    let (rows, lt) = tensors::read_matrix(path, "translation", s.trans_bins(), None)?;
    let read = |name, bins| -> Result<Vec<f32>, TrainError> {
        if bins == 0 {
            return Ok(Vec::new());
        }
        Ok(tensors::read_matrix(path, name, bins, Some(rows))?.1)
    };
    let lr = read("rotation", s.rot_bins())?;
    let lg = read("gripper", s.grip_bins())?;
    let logits = ChunkLogits::new(s, &lt, &lr, &lg)?;
    Ok((decode_heatmaps(s, &logits, decoder)?, rows))
}

/// Decodes the forward outputs in `cache` (`rows` slots) to robot units.
pub fn decode_rows(
    model: &Model,
    cache: &Cache,
    rows: usize,
    decoder: &Decoder,
) -> Result<Vec<f32>, TrainError> {
    let s = &model.spec;
    match s.kind {
        HeadKind::Heatmap => decode_heatmaps(s, &cache.logits(s, rows)?, decoder),
        HeadKind::Regression => decode_regression(s, &cache.lg[..rows * s.layout.dim()]),
    }
}

/// Decodes the outputs of the last forward pass in `ws` to robot units.
fn decode_outputs(
    head: &Head<'_>,
    ws: &Workspace,
    decoder: &Decoder,
) -> Result<Vec<f32>, TrainError> {
    let s = head.spec();
    match s.kind {
        HeadKind::Heatmap => decode_heatmaps(s, &ws.logits(head)?, decoder),
        HeadKind::Regression => decode_regression(s, ws.regression()),
    }
}

/// Every slot of `logits` decoded with `decoder`, `[slots, D]`, in parallel.
fn decode_heatmaps(
    s: &HeadSpec,
    logits: &ChunkLogits<'_>,
    decoder: &Decoder,
) -> Result<Vec<f32>, TrainError> {
    let decoded = decode_slots(s, decoder, None, logits, Dispatch::detect())?;
    Ok(decoded
        .iter()
        .flat_map(|(a, _)| a.as_slice().iter().copied())
        .collect())
}

/// A regression head's normalized outputs `[rows, D]` to robot units.
fn decode_regression(s: &HeadSpec, out: &[f32]) -> Result<Vec<f32>, TrainError> {
    let mut actions = Vec::with_capacity(out.len());
    for row in out.chunks_exact(s.layout.dim()) {
        actions.extend_from_slice(s.decode_regression(row)?.as_slice());
    }
    Ok(actions)
}

fn mae(pred: &[f32], truth: &[f32], dim: usize) -> Vec<f64> {
    let mut sum = vec![0.0f64; dim];
    for (p, t) in pred.chunks_exact(dim).zip(truth.chunks_exact(dim)) {
        for ((s, &a), &b) in sum.iter_mut().zip(p).zip(t) {
            *s += f64::from((a - b).abs());
        }
    }
    let n = (pred.len() / dim).max(1) as f64;
    sum.into_iter().map(|s| s / n).collect()
}

/// The indices of the translation and rotation dimensions of `s`'s layout.
fn spatial(s: &actionmap_core::HeadSpec) -> Vec<usize> {
    s.layout
        .trans()
        .into_iter()
        .chain(s.layout.rot().into_iter().flatten())
        .collect()
}

fn spatial_mean(m: &[f64], spatial: &[usize]) -> f64 {
    spatial.iter().map(|&i| m[i]).sum::<f64>() / spatial.len().max(1) as f64
}

/// Mean loss and spatial MAE (default decoder, robot units) of `model` on samples `idx`: the
/// budget rule's validation, one forward pass per batch and one decoder.
pub fn loss_and_mae(
    model: &Model,
    ds: &Dataset,
    idx: &[usize],
    batch: usize,
) -> Result<(f64, f64), TrainError> {
    let s = &model.spec;
    let dim = s.layout.dim();
    let (mut cache, mut loss_sum, mut rows_seen) = (Cache::default(), 0.0f64, 0usize);
    let mut pred = Vec::with_capacity(idx.len() * ds.t * dim);
    for chunk in idx.chunks(batch.max(1)) {
        let g = gather(ds, chunk);
        model.forward(&g.batch(), &mut cache);
        pred.extend(decode_rows(model, &cache, g.rows, &s.decoder)?);
        loss_sum += model.output_grad(&g.batch(), &mut cache)?.total() * g.rows as f64;
        rows_seen += g.rows;
    }
    let truth: Vec<f32> = idx.iter().flat_map(|&i| ds.actions_of(i)).collect();
    let m = mae(&pred, &truth, dim);
    Ok((
        loss_sum / rows_seen.max(1) as f64,
        spatial_mean(&m, &spatial(s)),
    ))
}

/// Evaluates `model` on samples `idx` of `ds`.
pub fn evaluate(
    model: &Model,
    ds: &Dataset,
    idx: &[usize],
    batch: usize,
) -> Result<Report, TrainError> {
    let s = &model.spec;
    let dim = s.layout.dim();
    let truth: Vec<f32> = idx.iter().flat_map(|&i| ds.actions_of(i)).collect();
    let decoders: Vec<Decoder> = match s.kind {
        HeadKind::Heatmap => ABLATION.to_vec(),
        HeadKind::Regression => vec![s.decoder],
    };
    // One forward pass per batch serves every decoder and the loss.
    let mut preds = vec![Vec::with_capacity(truth.len()); decoders.len()];
    let head = Head::new(model.spec.clone(), &model.params)?;
    let (mut ws, mut loss_sum, mut rows_seen) = (Workspace::default(), 0.0f64, 0usize);
    for chunk in idx.chunks(batch.max(1)) {
        let g = gather(ds, chunk);
        forward_rows(&head, &g.features, chunk.len(), &mut ws)?;
        for (d, pred) in decoders.iter().zip(preds.iter_mut()) {
            pred.extend(decode_outputs(&head, &ws, d)?);
        }
        // The loss turns the logits into their gradients in place: it takes them. An absent
        // branch keeps one dummy logit per row, so the loss's rows zip uniformly.
        let (lt, lr, lg) = ws.take_outputs();
        let pad = |v: Vec<f32>, bins: usize| if bins == 0 { vec![0.0; g.rows] } else { v };
        let (lr, lg) = match s.kind {
            HeadKind::Heatmap => (pad(lr, s.rot_bins()), pad(lg, s.grip_bins())),
            HeadKind::Regression => (lr, lg),
        };
        let mut cache = Cache::from_logits(lt, lr, lg);
        loss_sum += model.output_grad(&g.batch(), &mut cache)?.total() * g.rows as f64;
        rows_seen += g.rows;
    }
    let loss = loss_sum / rows_seen.max(1) as f64;
    let spatial = spatial(s);
    let mut rows = Vec::new();
    let mut default = None;
    for (d, pred) in decoders.iter().zip(preds) {
        let m = mae(&pred, &truth, dim);
        let mean = spatial_mean(&m, &spatial);
        let name = if s.kind == HeadKind::Heatmap {
            d.to_string()
        } else {
            "l1-regression".into()
        };
        rows.push(DecoderRow {
            decoder: name,
            mae: m.clone(),
            mean_mae: mean,
        });
        if *d == s.decoder || default.is_none() {
            default = Some((m, pred));
        }
    }
    let (mae_default, pred) = default.unwrap_or_default();
    let gripper_accuracy = s.layout.grip().map(|g| {
        let hits = pred
            .chunks_exact(dim)
            .zip(truth.chunks_exact(dim))
            .filter(|(p, t)| s.gripper.label(p[g]) == s.gripper.label(t[g]))
            .count();
        hits as f64 / (pred.len() / dim).max(1) as f64
    });
    Ok(Report {
        samples: idx.len(),
        loss,
        default_decoder: s.decoder.to_string(),
        mae: mae_default,
        gripper_accuracy,
        decoders: rows,
    })
}

impl Report {
    /// The report as a Markdown table.
    pub fn markdown(&self, model: &Model) -> String {
        let s = &model.spec;
        let names = axis_names(&s.layout.to_string());
        let mut out = format!(
            "samples {} | loss {:.4} | gripper accuracy {}\n\n",
            self.samples,
            self.loss,
            self.gripper_accuracy
                .map_or("-".into(), |a| format!("{:.3}", a))
        );
        out += &format!(
            "| decoder | {} | mean (spatial) |\n|---|{}---|\n",
            names.join(" | "),
            "---|".repeat(names.len())
        );
        for r in &self.decoders {
            let cells: Vec<String> = r.mae.iter().map(|m| format!("{m:.4}")).collect();
            out += &format!(
                "| `{}` | {} | {:.4} |\n",
                r.decoder,
                cells.join(" | "),
                r.mean_mae
            );
        }
        out
    }
}

fn axis_names(layout: &str) -> Vec<String> {
    layout
        .split_whitespace()
        .flat_map(|g| match g {
            "xyz" => vec!["x", "y", "z"],
            "rpy" => vec!["roll", "pitch", "yaw"],
            _ => vec!["grip"],
        })
        .map(|n| format!("MAE {n}"))
        .collect()
}
