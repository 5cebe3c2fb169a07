//! Everything `trainer fit` can be told, with the CPU-sized defaults.

use std::path::PathBuf;

use actionmap_core::grid::preset;
use actionmap_core::spec::HeadKind;
use actionmap_core::{ActionLayout, GripperMap};

use crate::optim::Schedule;
use crate::stopping::Metric;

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
    /// The budget rule: stop after this many validations without improvement of `metric` and
    /// keep the best weights (0: run all `steps`, keep the last weights).
    pub patience: usize,
    /// The validation metric the budget rule watches.
    pub metric: Metric,
    /// Steps (multiples of `eval_every`) after which the current weights are written to
    /// [`crate::checkpoint::snapshot_path`] of `snapshot` (learning curves from one run).
    pub save_at: Vec<usize>,
    /// The weights file whose snapshots `save_at` writes.
    pub snapshot: Option<PathBuf>,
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
            patience: 0,
            metric: Metric::Mae,
            save_at: Vec::new(),
            snapshot: None,
        }
    }
}
