//! The training loop: splits, quantile stats, batches, AdamW, validation, the weights file.

use std::io::Write;
use std::path::{Path, PathBuf};

use actionmap_core::grid::preset;
use actionmap_core::norm::{quantile_sorted, DEFAULT_PAD_SIGMAS};
use actionmap_core::spec::HeadKind;
use actionmap_core::synth::Rng;
use actionmap_core::{
    format, ActionLayout, Axis, AxisNorm, Decoder, Grid3, GripperMap, HeadSpec, InputMode,
};

use crate::checkpoint;
use crate::data::{split, Dataset, Split};
use crate::model::{Batch, Cache, Loss, Model};
use crate::optim::{learning_rate, AdamW, Schedule};

/// Everything `trainer fit` can be told.
#[derive(Debug, Clone)]
pub struct FitConfig {
    /// Heatmap head or L1 baseline.
    pub kind: HeadKind,
    /// Optimizer steps.
    pub steps: usize,
    /// Samples per batch (each contributes T slots).
    pub batch: usize,
    /// Peak learning rate.
    pub lr: f32,
    /// Final learning rate of the cosine schedule.
    pub lr_end: f32,
    /// Schedule.
    pub schedule: Schedule,
    /// Linear warm-up steps.
    pub warmup: usize,
    /// AdamW decoupled weight decay.
    pub weight_decay: f32,
    /// Translation grid bins.
    pub trans_grid: [usize; 3],
    /// Rotation grid bins.
    pub rot_grid: [usize; 3],
    /// Gaussian-blob sigma (both branches).
    pub sigma: f32,
    /// Translation grid padding (normalized units); `None` is `2 sigma`.
    pub pad: Option<f32>,
    /// Trunk width.
    pub hidden: usize,
    /// Residual blocks.
    pub blocks: usize,
    /// Translation branch width.
    pub trans_hidden: usize,
    /// Rotation branch width.
    pub rot_hidden: usize,
    /// Fraction of each task's training episodes kept.
    pub fraction: f64,
    /// Fraction of each task's episodes held out for validation.
    pub val_fraction: f64,
    /// Seed of the split, initialization and batch order.
    pub seed: u64,
    /// Action layout; `None` reads the file's metadata or infers it from D.
    pub layout: Option<ActionLayout>,
    /// Gripper open / close values; `None` reads metadata or uses -1 / +1.
    pub gripper: Option<GripperMap>,
    /// Validate every this many steps (0: only at the end).
    pub eval_every: usize,
    /// Print no progress bar.
    pub quiet: bool,
    /// Where to write checkpoints (and resume from).
    pub checkpoint: Option<PathBuf>,
    /// Write a checkpoint every this many steps (0: never).
    pub checkpoint_every: usize,
    /// Continue from `checkpoint` if it exists.
    pub resume: bool,
}

impl Default for FitConfig {
    /// The CPU-sized default: LIBERO grids, a 512-wide trunk, the OFT optimizer recipe.
    fn default() -> Self {
        let p = preset::LIBERO_OFT;
        FitConfig {
            kind: HeadKind::Heatmap,
            steps: 300,
            batch: 32,
            lr: 5e-4,
            lr_end: 5e-4,
            schedule: Schedule::Constant,
            warmup: 0,
            weight_decay: 0.0,
            trans_grid: p.trans,
            rot_grid: p.rot,
            sigma: p.sigma,
            pad: None,
            hidden: 512,
            blocks: 2,
            trans_hidden: 256,
            rot_hidden: 128,
            fraction: 1.0,
            val_fraction: 0.1,
            seed: 0,
            layout: None,
            gripper: None,
            eval_every: 100,
            quiet: false,
            checkpoint: None,
            checkpoint_every: 0,
            resume: false,
        }
    }
}

/// What went wrong in training.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The features file.
    #[error(transparent)]
    Data(#[from] crate::data::DataError),
    /// The core refused something (a spec, an action, a logit).
    #[error("{0}")]
    Core(#[from] actionmap_core::Error),
    /// Writing an output.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A configuration that cannot work with this data.
    #[error("{0}")]
    Config(String),
}

/// The layout of `ds`: explicit, else its metadata, else inferred from D.
pub fn layout_of(ds: &Dataset, explicit: Option<ActionLayout>) -> Result<ActionLayout, TrainError> {
    let found = match explicit {
        Some(l) => Some(l),
        None => ds.meta::<ActionLayout>("layout")?,
    };
    if let Some(l) = found {
        if l.dim() != ds.d {
            return Err(TrainError::Config(format!(
                "{}: layout `{l}` has {} dimensions but `actions` has D = {}",
                ds.path.display(),
                l.dim(),
                ds.d
            )));
        }
        return Ok(l);
    }
    match ds.d {
        7 => Ok(ActionLayout::XYZ_RPY_G),
        4 => Ok(ActionLayout::XYZ_G),
        3 => Ok("xyz".parse()?),
        6 => Ok("xyz rpy".parse()?),
        d => Err(TrainError::Config(format!(
            "{}: cannot infer an action layout for D = {d}; pass --layout (e.g. \"xyz rpy g\")",
            ds.path.display()
        ))),
    }
}

/// Exact per-dimension q01 / q99 over the given samples' action chunks.
pub fn quantile_stats(ds: &Dataset, samples: &[usize]) -> Result<Vec<AxisNorm>, TrainError> {
    let mut cols = vec![Vec::with_capacity(samples.len() * ds.t); ds.d];
    for &i in samples {
        for step in ds.actions_of(i).chunks_exact(ds.d) {
            for (c, &v) in cols.iter_mut().zip(step) {
                c.push(v);
            }
        }
    }
    cols.into_iter()
        .map(|mut c| {
            c.sort_by(f32::total_cmp);
            let q01 = quantile_sorted(&c, 0.01).unwrap_or(-1.0);
            let q99 = quantile_sorted(&c, 0.99).unwrap_or(1.0);
            Ok(AxisNorm::new(q01, q99)?)
        })
        .collect()
}

/// The head spec for `ds` under `cfg`, with stats from `samples`.
pub fn build_spec(
    ds: &Dataset,
    cfg: &FitConfig,
    samples: &[usize],
) -> Result<HeadSpec, TrainError> {
    let layout = layout_of(ds, cfg.layout)?;
    let gripper = match cfg.gripper {
        Some(g) => g,
        None => GripperMap {
            open: ds.meta("gripper_open")?.unwrap_or(-1.0),
            close: ds.meta("gripper_close")?.unwrap_or(1.0),
        },
    };
    // The gripper's entry records its range only: the gripper is not normalized.
    let mut norm = heapless::Vec::new();
    for n in quantile_stats(ds, samples)? {
        norm.push(n)
            .map_err(|_| TrainError::Config("too many action dimensions".into()))?;
    }
    let pad = cfg.pad.unwrap_or(DEFAULT_PAD_SIGMAS * cfg.sigma);
    let heatmap = cfg.kind == HeadKind::Heatmap;
    Ok(HeadSpec {
        kind: cfg.kind,
        layout,
        norm,
        trans_grid: Grid3::cube(Axis::padded(pad, 1)?, cfg.trans_grid)?,
        rot_grid: match layout.rot() {
            Some(_) => Some(Grid3::cube(Axis::padded(0.0, 1)?, cfg.rot_grid)?),
            None => None,
        },
        sigma_trans: cfg.sigma,
        sigma_rot: cfg.sigma,
        pad,
        gripper,
        grip_bins: u8::from(heatmap && layout.grip().is_some()),
        decoder: Decoder::default(),
        chunk: u16::try_from(ds.t)
            .map_err(|_| TrainError::Config(format!("chunk T = {} too long", ds.t)))?,
        input: if ds.per_slot {
            InputMode::PerSlot
        } else {
            InputMode::PerObservation
        },
        in_dim: ds.h as u32,
        hidden: cfg.hidden as u32,
        // `as u8` would wrap (`--blocks 256` trained a trunk of 0 blocks).
        blocks: u8::try_from(cfg.blocks).map_err(|_| {
            TrainError::Config(format!(
                "blocks = {} exceeds the limit {}",
                cfg.blocks,
                actionmap_core::spec::MAX_BLOCKS
            ))
        })?,
        trans_hidden: if heatmap { cfg.trans_hidden as u32 } else { 0 },
        rot_hidden: if heatmap { cfg.rot_hidden as u32 } else { 0 },
    })
}

/// A batch's inputs gathered from the dataset.
pub struct Gathered {
    /// Features, `[B * T, H]` or `[B, H]`.
    pub features: Vec<f32>,
    /// Actions, `[B * T, D]`.
    pub actions: Vec<f32>,
    /// `B * T`.
    pub rows: usize,
}

impl Gathered {
    /// The batch view the model takes.
    pub fn batch(&self) -> Batch<'_> {
        Batch {
            features: &self.features,
            actions: &self.actions,
            rows: self.rows,
        }
    }
}

/// Gathers samples `idx` from `ds`.
pub fn gather(ds: &Dataset, idx: &[usize]) -> Gathered {
    let per = ds.feature_row_len();
    let mut features = vec![0.0; idx.len() * per];
    for (row, &i) in features.chunks_exact_mut(per).zip(idx) {
        ds.features_of(i, row);
    }
    let actions = idx.iter().flat_map(|&i| ds.actions_of(i)).collect();
    Gathered {
        features,
        actions,
        rows: idx.len() * ds.t,
    }
}

/// One point of the loss curve.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CurvePoint {
    /// Step (1-based).
    pub step: usize,
    /// Training loss of that step's batch.
    pub train: f64,
    /// Validation loss, at validation steps.
    pub val: Option<f64>,
}

/// The result of a fit.
pub struct Fitted {
    /// The trained head.
    pub model: Model,
    /// The split used.
    pub split: Split,
    /// Loss per step.
    pub curve: Vec<CurvePoint>,
}

/// Mean loss of `model` over `samples` (in batches of `batch`).
pub fn mean_loss(
    model: &Model,
    ds: &Dataset,
    samples: &[usize],
    batch: usize,
) -> Result<Loss, TrainError> {
    let mut cache = Cache::default();
    let (mut total, mut rows) = (Loss::default(), 0usize);
    for chunk in samples.chunks(batch.max(1)) {
        let g = gather(ds, chunk);
        let l = model.loss(&g.batch(), &mut cache)?;
        let w = g.rows as f64;
        total.trans += l.trans * w;
        total.rot += l.rot * w;
        total.grip += l.grip * w;
        total.l1 += l.l1 * w;
        rows += g.rows;
    }
    let n = rows.max(1) as f64;
    Ok(Loss {
        trans: total.trans / n,
        rot: total.rot / n,
        grip: total.grip / n,
        l1: total.l1 / n,
    })
}

/// Trains a head on `ds`.
pub fn fit(ds: &Dataset, cfg: &FitConfig) -> Result<Fitted, TrainError> {
    // An empty batch trains nothing (zero gradients, a NaN loss) yet "succeeds".
    if cfg.batch == 0 {
        return Err(TrainError::Config("batch must be at least 1".into()));
    }
    let sp = split(
        &ds.task,
        &ds.episode,
        cfg.val_fraction,
        cfg.fraction,
        cfg.seed,
    );
    if sp.train.is_empty() {
        return Err(TrainError::Config(format!(
            "{}: no training samples after the split",
            ds.path.display()
        )));
    }
    let spec = build_spec(ds, cfg, &sp.train)?;
    let resumed = match &cfg.checkpoint {
        Some(p) if cfg.resume && p.exists() => {
            let st = checkpoint::load(p)?;
            if st.model.spec != spec || st.order.len() != sp.train.len() {
                return Err(TrainError::Config(format!(
                    "{}: checkpoint was written for another head or data set; remove it or drop --resume",
                    p.display()
                )));
            }
            Some(st)
        }
        _ => None,
    };
    let checkpoint::State {
        mut model,
        mut opt,
        step: first,
        rng,
        mut order,
        mut cursor,
        mut curve,
    } = match resumed {
        Some(st) => st,
        None => {
            let model = Model::init(spec, cfg.seed)?;
            let opt = AdamW::new(model.params.len(), cfg.weight_decay);
            let order = sp.train.clone();
            let cursor = order.len();
            checkpoint::State {
                model,
                opt,
                step: 0,
                rng: cfg.seed ^ 0x5EED_BA7C,
                order,
                cursor,
                curve: Vec::new(),
            }
        }
    };
    let mut rng = Rng::new(rng);
    let mut grads = vec![0.0; model.params.len()];
    let mut cache = Cache::default();
    let bar = progress(cfg);
    bar.set_position(first as u64);
    let start = std::time::Instant::now();
    for step in first..cfg.steps {
        let mut idx = Vec::with_capacity(cfg.batch);
        while idx.len() < cfg.batch.min(order.len()) {
            if cursor == order.len() {
                shuffle(&mut order, &mut rng);
                cursor = 0;
            }
            idx.push(order[cursor]);
            cursor += 1;
        }
        let g = gather(ds, &idx);
        // A diverged run (NaN logits) says at which step and what to try.
        let loss = model
            .loss_and_grad(&g.batch(), &mut cache, &mut grads)
            .map_err(|e| {
                TrainError::Config(format!(
                    "step {}: {e} (the run diverged: try a lower --lr)",
                    step + 1
                ))
            })?;
        let lr = learning_rate(
            cfg.schedule,
            cfg.lr,
            cfg.lr_end,
            cfg.warmup,
            step,
            cfg.steps,
        );
        opt.step(&mut model.params, &grads, lr);
        let last = step + 1 == cfg.steps;
        let val = if !sp.val.is_empty()
            && (last || (cfg.eval_every > 0 && (step + 1) % cfg.eval_every == 0))
        {
            Some(mean_loss(&model, ds, &sp.val, cfg.batch)?.total())
        } else {
            None
        };
        curve.push(CurvePoint {
            step: step + 1,
            train: loss.total(),
            val,
        });
        if let Some(p) = cfg
            .checkpoint
            .as_ref()
            .filter(|_| cfg.checkpoint_every > 0 && (step + 1) % cfg.checkpoint_every == 0)
        {
            let state = checkpoint::State {
                model,
                opt,
                step: step + 1,
                rng: rng.state(),
                order,
                cursor,
                curve,
            };
            checkpoint::save(&state, p)?;
            checkpoint::State {
                model,
                opt,
                order,
                cursor,
                curve,
                ..
            } = state;
        }
        let rate = (step + 1 - first) as f64 / start.elapsed().as_secs_f64().max(1e-9);
        bar.set_message(format!(
            "loss {:.4}{} | {rate:.1} steps/s",
            loss.total(),
            val.map_or(String::new(), |v| format!(" val {v:.4}"))
        ));
        bar.inc(1);
    }
    bar.finish();
    Ok(Fitted {
        model,
        split: sp,
        curve,
    })
}

fn shuffle(v: &mut [usize], rng: &mut Rng) {
    for i in (1..v.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        v.swap(i, j);
    }
}

fn progress(cfg: &FitConfig) -> indicatif::ProgressBar {
    if cfg.quiet {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(cfg.steps as u64);
    let style =
        indicatif::ProgressStyle::with_template("{bar:30} step {pos}/{len} {msg} | ETA {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    bar.set_style(style);
    bar
}

/// Writes `model` as a weights file at `path`, atomically (see [`crate::io`]).
pub fn write_weights(model: &Model, path: &Path) -> Result<(), TrainError> {
    let prelude = format::prelude(&model.spec, &model.params)?;
    crate::io::write_atomic_with(path, |f| {
        f.write_all(prelude.as_bytes())?;
        f.write_all(format::payload_bytes(&model.params))
    })
    .map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a weights file (any alignment) into a model.
pub fn read_weights(path: &Path) -> Result<Model, TrainError> {
    let bytes = std::fs::read(path).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    // Copy into u32 words so the payload is 4-byte aligned whatever the allocator gave.
    let mut words = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
    let aligned = &bytemuck::cast_slice::<u32, u8>(&words)[..bytes.len()];
    let file = format::parse(aligned)
        .map_err(|e| TrainError::Config(format!("{}: {e}", path.display())))?;
    Ok(Model::from_params(file.spec, file.params.to_vec())?)
}
