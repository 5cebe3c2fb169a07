//! The command line: every subcommand and flag of `trainer`, and how `fit`'s flags become a
//! [`FitConfig`].

use std::path::PathBuf;

use actionmap_core::spec::HeadKind;
use actionmap_core::{ActionLayout, Decoder, GripperMap};
use actionmap_trainer::bf16::Precision;
use actionmap_trainer::optim::Schedule;
use actionmap_trainer::stopping::Metric;
use actionmap_trainer::{FitConfig, Preset};
use clap::builder::PossibleValue;
use clap::{Parser, Subcommand, ValueEnum};

#[derive(Parser)]
#[command(
    name = "trainer",
    version,
    about = "Train and run ActionMap heatmap heads and their L1 baseline"
)]
pub struct Cli {
    /// The command.
    #[command(subcommand)]
    pub cmd: Cmd,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum HeadArg {
    /// The ActionMap voxel heatmap head.
    Heatmap,
    /// OpenVLA-OFT's L1 regression head.
    L1,
}

#[derive(Clone, Copy, ValueEnum)]
pub enum ExportFormat {
    /// A PyTorch `state_dict` in safetensors.
    Torch,
}

/// A `--preset` value: the trainer's [`Preset`], its names and help from the trainer.
#[derive(Clone, Copy)]
pub struct PresetArg(pub Preset);

static PRESETS: [PresetArg; 4] = {
    let p = Preset::ALL;
    [
        PresetArg(p[0]),
        PresetArg(p[1]),
        PresetArg(p[2]),
        PresetArg(p[3]),
    ]
};

impl ValueEnum for PresetArg {
    fn value_variants<'a>() -> &'a [Self] {
        &PRESETS
    }

    fn to_possible_value(&self) -> Option<PossibleValue> {
        Some(PossibleValue::new(self.0.name()).help(self.0.about()))
    }
}

/// The validation metric of the budget rule.
#[derive(Clone, Copy, ValueEnum)]
pub enum MetricArg {
    /// The decoded translation (and rotation) actions' mean absolute error, robot units.
    Mae,
    /// The head's own objective (soft CE, or L1 for the baseline).
    Loss,
}

#[derive(clap::Args)]
pub struct FitArgs {
    /// Features file (safetensors); without it, the bundled MetaWorld MT10 demonstrations.
    pub features: Option<PathBuf>,
    /// Output weights file.
    #[arg(short, long, default_value = "actionmap-head.amap")]
    pub output: PathBuf,
    /// Head to train.
    #[arg(long, value_enum, default_value = "heatmap")]
    pub head: HeadArg,
    /// Size and recipe preset; the flags below override it (default: cpu, or metaworld
    /// without FEATURES, the bundled MetaWorld demonstrations).
    #[arg(long, value_enum)]
    pub preset: Option<PresetArg>,
    #[arg(long)]
    pub steps: Option<usize>,
    #[arg(long)]
    pub batch: Option<usize>,
    #[arg(long)]
    pub lr: Option<f32>,
    /// Final learning rate of the cosine schedule.
    #[arg(long)]
    pub lr_end: Option<f32>,
    /// Learning-rate schedule: constant or cosine.
    #[arg(long)]
    pub schedule: Option<Schedule>,
    #[arg(long)]
    pub warmup: Option<usize>,
    #[arg(long)]
    pub weight_decay: Option<f32>,
    /// Translation grid, e.g. 48x48x24.
    #[arg(long, value_parser = parse_grid)]
    pub trans_grid: Option<[usize; 3]>,
    /// Rotation grid, e.g. 24x24x24.
    #[arg(long, value_parser = parse_grid)]
    pub rot_grid: Option<[usize; 3]>,
    /// Gaussian-blob sigma, normalized units.
    #[arg(long)]
    pub sigma: Option<f32>,
    /// Translation grid padding beyond [-1, 1] (default 2 sigma; 0 reproduces the released scripts).
    #[arg(long)]
    pub pad: Option<f32>,
    #[arg(long)]
    pub hidden: Option<usize>,
    #[arg(long)]
    pub blocks: Option<usize>,
    #[arg(long)]
    pub trans_hidden: Option<usize>,
    #[arg(long)]
    pub rot_hidden: Option<usize>,
    /// Standardize each feature dimension inside the head by the training split's mean and
    /// std (`--standardize false` turns the metaworld preset's off).
    #[arg(long, num_args = 0..=1, default_missing_value = "true")]
    pub standardize: Option<bool>,
    /// Stratified per-task fraction of the training episodes to keep.
    #[arg(long, default_value_t = 1.0)]
    pub fraction: f64,
    /// Fraction of each task's episodes held out for validation (default 0.1; the metaworld
    /// preset 0.04, the benchmark's 2 of 52).
    #[arg(long)]
    pub val_fraction: Option<f64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Arithmetic of the matrix products: f32, or bf16 operands with f32 sums (as
    /// `torch.autocast(bfloat16)`; fast where the CPU has avx512_bf16).
    #[arg(long, default_value = "f32")]
    pub precision: Precision,
    /// Ways every product is split, which the weights depend on (default: all cores); the
    /// threads that run them are as many, or fewer when other processes keep cores busy.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Action layout, e.g. "xyz rpy g" (default: the file's metadata, else inferred from D).
    #[arg(long)]
    pub layout: Option<ActionLayout>,
    /// Gripper command values "OPEN,CLOSE" (default: metadata, else -1,1).
    #[arg(long, value_parser = parse_gripper)]
    pub gripper: Option<GripperMap>,
    /// Validate every N steps (default 100; the metaworld preset 500).
    #[arg(long)]
    pub eval_every: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Write a checkpoint (HEAD.ckpt) every N steps, atomically; 0 disables.
    #[arg(long, default_value_t = 500)]
    pub checkpoint_every: usize,
    /// Resume from HEAD.ckpt if it exists (same data and flags give the same loss curve).
    #[arg(long)]
    pub resume: bool,
    /// The budget rule: stop once the validation metric has not improved for N validations
    /// (one every --eval-every steps) and keep the best weights; --steps is then the cap
    /// (default 0: train all --steps, keep the last weights; the metaworld preset 6).
    #[arg(long)]
    pub patience: Option<usize>,
    /// The validation metric --patience watches.
    #[arg(long, value_enum, default_value = "mae")]
    pub metric: MetricArg,
    /// Also write the weights after these steps (multiples of --eval-every), e.g. 1000,3000:
    /// HEAD.step1000.amap ... (learning curves from one run).
    #[arg(long, value_delimiter = ',')]
    pub save_at: Vec<usize>,
    /// Write the fit's summary as JSON: kept step and why, every validation, the split's episodes.
    #[arg(long)]
    pub summary: Option<PathBuf>,
}

#[derive(Subcommand)]
pub enum Cmd {
    /// Train a head.
    Fit(Box<FitArgs>),
    /// Evaluate a head: loss, per-axis MAE in robot units, gripper accuracy, all eleven decoders.
    Eval {
        head: PathBuf,
        features: PathBuf,
        /// Also write the report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long, default_value_t = 64)]
        batch: usize,
    },
    /// Decode actions `[N, T, D]` in robot units into a safetensors file.
    Predict {
        head: PathBuf,
        features: PathBuf,
        #[arg(short, long)]
        output: PathBuf,
        /// Decoder (default: the head's), e.g. topk:10:1.0, softargmax:0.3, mean:100, argmax,
        /// mode:64:0.3:1.0, chain:64:0.3:0.2:1.0.
        #[arg(long)]
        decoder: Option<Decoder>,
        #[arg(long, default_value_t = 64)]
        batch: usize,
        /// Also write the raw logits: `translation` [N*T, bins], `rotation`, `gripper`.
        #[arg(long)]
        logits: bool,
    },
    /// Decode stored logits (`translation` [N, bins], `rotation` [N, bins], `gripper` [N, 1|2])
    /// with a head's grids and normalization into `actions` [N, D].
    Decode {
        head: PathBuf,
        logits: PathBuf,
        #[arg(short, long)]
        output: PathBuf,
        /// Decoder (default: the head's).
        #[arg(long)]
        decoder: Option<Decoder>,
    },
    /// Write a head as a PyTorch `state_dict` (safetensors, published names, `[out, in]`).
    Export {
        head: PathBuf,
        /// Output format (only `torch`).
        #[arg(long, value_enum, default_value = "torch")]
        format: ExportFormat,
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Read a `state_dict` written by `export` (or a foreign one, with `--spec-from`) back into a head.
    Import {
        state_dict: PathBuf,
        #[arg(short, long)]
        output: PathBuf,
        /// Take the head's spec from this weights file instead of the state_dict's metadata.
        #[arg(long)]
        spec_from: Option<PathBuf>,
    },
    /// Plot one slot's predicted heatmaps (max-projected panels, ground truth and decoded action marked).
    Viz {
        head: PathBuf,
        features: PathBuf,
        /// Sample index.
        #[arg(long, default_value_t = 0)]
        sample: usize,
        /// Chunk slot.
        #[arg(long, default_value_t = 0)]
        slot: usize,
        /// Decoder (default: the head's); its modes are marked (with mode:64:0.3:1.0's for a
        /// decoder that has none), the one it keeps and the ones it discards.
        #[arg(long)]
        decoder: Option<Decoder>,
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Print a head's header.
    Inspect {
        head: PathBuf,
        /// As JSON.
        #[arg(long)]
        json: bool,
    },
    /// Serve a head over openpi's websocket policy protocol (msgpack-numpy) until SIGINT/SIGTERM.
    Serve {
        head: PathBuf,
        #[arg(long, default_value = "127.0.0.1")]
        host: String,
        /// Port (0 picks a free one; the `serving` line shows it).
        #[arg(long, default_value_t = 8000)]
        port: u16,
        /// Observation key holding the features: [H] per observation, [T, H] per slot.
        #[arg(long, default_value = "features")]
        obs_key: String,
        /// Decoder (default: the head's); an L1 head has none and ignores it.
        #[arg(long)]
        decoder: Option<Decoder>,
        /// Largest observation message answered, in bytes.
        #[arg(long, default_value_t = actionmap_server::server::DEFAULT_MAX_MESSAGE_BYTES)]
        max_message_bytes: usize,
        /// Connections served at once; the next is closed with code 1013 and the reason.
        #[arg(long, default_value_t = actionmap_server::limits::DEFAULT_MAX_CONNECTIONS,
              value_parser = parse_count)]
        max_connections: usize,
        /// Seconds a connection has to finish its HTTP / websocket handshake.
        #[arg(long, default_value_t = actionmap_server::limits::DEFAULT_HANDSHAKE_SECS as f64,
              value_parser = parse_seconds)]
        handshake_timeout: f64,
        /// Seconds a session may send nothing (not even a ping) before it is closed.
        #[arg(long, default_value_t = actionmap_server::limits::DEFAULT_IDLE_SECS as f64,
              value_parser = parse_seconds)]
        idle_timeout: f64,
        /// Require `Authorization: Api-Key KEY` (openpi-client's `api_key`); prefer the
        /// environment variable, which other local users cannot read in the process list.
        #[arg(long, env = actionmap_server::auth::API_KEY_ENV, hide_env_values = true)]
        api_key: Option<String>,
        /// Actions the client executes per query, for decoders that carry across chunks
        /// (chain:...:carry|ensemble); else only an observation's step key tells.
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
        replan: Option<u32>,
        /// Optional observation key of the episode time step (an integer).
        #[arg(long, default_value = "step")]
        step_key: String,
        /// Optional observation key that starts a new episode when true.
        #[arg(long, default_value = "reset")]
        reset_key: String,
    },
}

/// A count of at least 1.
pub fn parse_count(s: &str) -> Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(0) => Err(format!("{s:?}: expected at least 1")),
        Ok(n) => Ok(n),
        Err(e) => Err(format!("{s:?}: {e}")),
    }
}

/// A positive, finite number of seconds.
pub fn parse_seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 1e9 => Ok(v),
        Ok(_) => Err(format!(
            "{s:?}: expected seconds, more than 0 and at most 1e9"
        )),
        Err(e) => Err(format!("{s:?}: {e}")),
    }
}

pub fn parse_grid(s: &str) -> Result<[usize; 3], String> {
    let v: Vec<usize> = s
        .split('x')
        .map(|p| p.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("grid {s:?}: {e}"))?;
    match v[..] {
        [a, b, c] if a > 0 && b > 0 && c > 0 => Ok([a, b, c]),
        _ => Err(format!(
            "grid {s:?}: expected three positive sizes like 48x48x24"
        )),
    }
}

pub fn parse_gripper(s: &str) -> Result<GripperMap, String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("gripper {s:?}: {e}"))?;
    match v[..] {
        [open, close] => {
            let g = GripperMap { open, close };
            g.validate().map_err(|e| format!("gripper {s:?}: {e}"))?;
            Ok(g)
        }
        _ => Err(format!("gripper {s:?}: expected OPEN,CLOSE like -1,1")),
    }
}

/// The training configuration `a` asks for: the preset, then every flag given.
pub fn config(a: &FitArgs) -> FitConfig {
    let preset = match a.preset {
        Some(PresetArg(p)) => p,
        None if a.features.is_some() => Preset::Cpu,
        None => Preset::Metaworld,
    };
    let mut c = FitConfig::preset(preset);
    c.kind = match a.head {
        HeadArg::Heatmap => HeadKind::Heatmap,
        HeadArg::L1 => HeadKind::Regression,
    };
    macro_rules! set {
        ($($f:ident),*) => { $(if let Some(v) = a.$f { c.$f = v; })* };
    }
    set!(
        steps,
        batch,
        lr_end,
        schedule,
        warmup,
        weight_decay,
        trans_grid,
        rot_grid,
        sigma,
        hidden,
        blocks,
        trans_hidden,
        rot_hidden,
        standardize,
        val_fraction,
        patience,
        eval_every
    );
    if let Some(lr) = a.lr {
        match a.lr_end {
            Some(_) => c.lr = lr,
            None => c.set_lr(lr),
        }
    }
    (c.pad, c.fraction, c.seed) = (a.pad, a.fraction, a.seed);
    c.precision = a.precision;
    (c.layout, c.gripper, c.quiet) = (a.layout, a.gripper, a.quiet);
    c.checkpoint = Some(actionmap_trainer::checkpoint::path_for(&a.output));
    (c.checkpoint_every, c.resume) = (a.checkpoint_every, a.resume);
    c.metric = match a.metric {
        MetricArg::Mae => Metric::Mae,
        MetricArg::Loss => Metric::Loss,
    };
    (c.save_at, c.snapshot) = (a.save_at.clone(), Some(a.output.clone()));
    c
}
