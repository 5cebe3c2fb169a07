//! Everything `trainer fit` can be told: the CPU-sized defaults, the size and recipe presets,
//! and the checks no data set can fix. The `trainer` command line and the Python package's DDP
//! trainer both start from [`FitConfig::preset`].

use std::path::PathBuf;

use actionmap_core::grid::preset;
use actionmap_core::spec::HeadKind;
use actionmap_core::{ActionLayout, GripperMap};

use crate::bf16::Precision;
use crate::error::TrainError;
use crate::optim::Schedule;
use crate::stopping::{Metric, Stopping};

/// A size and recipe preset (`--preset`): what it changes from [`FitConfig::default`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// The CPU-sized default.
    Cpu,
    /// The published OpenVLA-OFT head.
    Oft,
    /// The pi0.5 recipe.
    Pi05,
    /// The MetaWorld benchmark's recipe (`bench/metaworld`), with the budget rule.
    Metaworld,
}

impl Preset {
    /// Every preset, in the order help texts list them.
    pub const ALL: [Preset; 4] = [Preset::Cpu, Preset::Oft, Preset::Pi05, Preset::Metaworld];

    /// The text form: `cpu`, `oft`, `pi05`, `metaworld`.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Cpu => "cpu",
            Preset::Oft => "oft",
            Preset::Pi05 => "pi05",
            Preset::Metaworld => "metaworld",
        }
    }

    /// What the preset sets, in one line (for help texts).
    pub fn about(self) -> &'static str {
        match self {
            Preset::Cpu => "CPU-sized: trunk 512, branches 256 / 128",
            Preset::Oft => {
                "The published OpenVLA-OFT head: trunk 4096, branches 1024 / 512, batch 64"
            }
            Preset::Pi05 => {
                "The pi0.5 recipe: trunk 1024, 64^3 / 48^3 grids, sigma 0.15, cosine 5e-5 -> 3e-5 \
                 after 1000 warm-up steps"
            }
            Preset::Metaworld => {
                "The MetaWorld benchmark's recipe (bench/metaworld): trunk 256, branch 128, \
                 24x24x12 grid, standardized features, 4 % of the episodes for validation, the \
                 budget rule (--patience 6 every 500 steps, at most 12000 steps)"
            }
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Preset {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("preset {s:?}: expected cpu, oft, pi05 or metaworld"))
    }
}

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
    /// Standardize each feature dimension inside the head (the weights file's `input_norm`:
    /// the training split's mean and std), so clients send raw features.
    pub standardize: bool,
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
    /// The Linears' products: f32, or bf16 operands with f32 sums ([`crate::bf16`]).
    pub precision: Precision,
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
            standardize: false,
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
            precision: Precision::F32,
        }
    }
}

impl FitConfig {
    /// The configuration of `preset`: the CPU-sized default with what the preset changes.
    pub fn preset(preset: Preset) -> FitConfig {
        let mut c = FitConfig::default();
        match preset {
            Preset::Cpu => {}
            Preset::Metaworld => {
                (c.hidden, c.trans_hidden, c.trans_grid) = (256, 128, [24, 24, 12]);
                (c.standardize, c.val_fraction) = (true, 0.04);
                (c.steps, c.patience, c.eval_every) = (12000, 6, 500);
            }
            Preset::Oft => {
                (c.hidden, c.trans_hidden, c.rot_hidden, c.batch) = (4096, 1024, 512, 64);
            }
            Preset::Pi05 => {
                let p = preset::PI05;
                (c.hidden, c.trans_hidden, c.rot_hidden) = (1024, 1024, 512);
                (c.trans_grid, c.rot_grid, c.sigma) = (p.trans, p.rot, p.sigma);
                (c.schedule, c.lr, c.lr_end, c.warmup) = (Schedule::Cosine, 5e-5, 3e-5, 1000);
            }
        }
        c
    }

    /// Sets the learning rate as `--lr` alone (no `--lr-end`) does: under the constant schedule
    /// the end rate follows, so a preset's end rate cannot undo the flag.
    pub fn set_lr(&mut self, lr: f32) {
        self.lr = lr;
        if self.schedule == Schedule::Constant {
            self.lr_end = lr;
        }
    }

    /// Whether the validation after `done` steps is one the budget rule reads (every
    /// `eval_every` steps): a run capped early by `steps` and resumed then decides exactly as an
    /// uninterrupted one.
    pub fn is_rule_step(&self, done: usize) -> bool {
        self.eval_every > 0 && done.is_multiple_of(self.eval_every)
    }

    /// Whether a fit validates after `done` steps: at the rule's steps and after the last.
    pub fn validates_after(&self, done: usize) -> bool {
        self.is_rule_step(done) || done == self.steps
    }

    /// Whether a fit whose budget rule is in state `stop` trains step `step` (0-based): once
    /// the rule has fired the kept weights are fixed, and the run goes on only as far as the
    /// last `save_at` snapshot (a learning curve past the budget the rule picked).
    pub fn trains(&self, stop: &Stopping, step: usize) -> bool {
        step < self.steps && (!stop.stopped || self.save_at.iter().any(|&s| s > step))
    }

    /// Checks what no data set can fix: a batch of at least one sample (an empty one trains
    /// nothing yet "succeeds"), and `save_at` steps that are validation steps, so every
    /// snapshot has its validation metrics.
    pub fn check(&self) -> Result<(), TrainError> {
        if self.batch == 0 {
            return Err(TrainError::Config("batch must be at least 1".into()));
        }
        if self.save_at.is_empty() {
            return Ok(());
        }
        if self.snapshot.is_none() {
            return Err(TrainError::Config(
                "save_at needs the weights path the snapshots are named after".into(),
            ));
        }
        match self
            .save_at
            .iter()
            .find(|&&s| s == 0 || self.eval_every == 0 || s % self.eval_every != 0)
        {
            Some(s) => Err(TrainError::Config(format!(
                "--save-at step {s} is not a positive multiple of --eval-every {}: snapshots are \
                 taken at validation steps",
                self.eval_every
            ))),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_round_trip_their_names_and_change_what_they_say() {
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>(), Ok(p));
        }
        assert!("gpu".parse::<Preset>().is_err());
        let cpu = FitConfig::preset(Preset::Cpu);
        assert_eq!((cpu.hidden, cpu.patience, cpu.eval_every), (512, 0, 100));
        let mw = FitConfig::preset(Preset::Metaworld);
        assert_eq!(
            (mw.hidden, mw.trans_hidden, mw.trans_grid),
            (256, 128, [24, 24, 12])
        );
        assert_eq!((mw.steps, mw.patience, mw.eval_every), (12000, 6, 500));
        assert!(mw.standardize && !cpu.standardize);
        assert_eq!((mw.val_fraction, cpu.val_fraction), (0.04, 0.1));
        let pi = FitConfig::preset(Preset::Pi05);
        assert_eq!(
            (pi.schedule, pi.warmup, pi.lr_end),
            (Schedule::Cosine, 1000, 3e-5)
        );
        assert_eq!(FitConfig::preset(Preset::Oft).batch, 64);
        let (mut cpu, mut pi) = (cpu, pi);
        cpu.set_lr(1e-3);
        pi.set_lr(1e-4);
        assert_eq!(
            (cpu.lr, cpu.lr_end),
            (1e-3, 1e-3),
            "constant: the end rate follows"
        );
        assert_eq!(
            (pi.lr, pi.lr_end),
            (1e-4, 3e-5),
            "cosine: the preset's end rate stays"
        );
    }

    #[test]
    fn validations_at_the_rule_steps_and_the_last_and_training_past_the_rule_only_for_snapshots() {
        let mut c = FitConfig {
            steps: 250,
            eval_every: 100,
            save_at: vec![200],
            ..FitConfig::default()
        };
        let at: Vec<usize> = (1..=250).filter(|&d| c.validates_after(d)).collect();
        assert_eq!(at, [100, 200, 250]);
        assert!(c.is_rule_step(200) && !c.is_rule_step(250));
        let mut stop = Stopping::default();
        assert!(c.trains(&stop, 249) && !c.trains(&stop, 250));
        stop.stopped = true;
        assert!(c.trains(&stop, 199) && !c.trains(&stop, 200));
        c.eval_every = 0;
        assert!(!c.is_rule_step(100) && c.validates_after(250));
    }

    #[test]
    fn check_refuses_an_empty_batch_and_snapshots_off_the_validation_steps() {
        let mut c = FitConfig {
            batch: 0,
            ..FitConfig::default()
        };
        assert!(c.check().is_err());
        c.batch = 4;
        c.save_at = vec![200];
        assert!(c.check().is_err(), "no snapshot path");
        c.snapshot = Some("head.amap".into());
        assert!(c.check().is_ok());
        c.save_at = vec![150];
        let e = c.check().unwrap_err().to_string();
        assert!(
            e.contains("--save-at step 150") && e.contains("--eval-every 100"),
            "{e}"
        );
    }
}
