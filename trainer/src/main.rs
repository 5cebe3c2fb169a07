//! `trainer`: fit, evaluate and run ActionMap heads on exported backbone features.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use actionmap_core::spec::HeadKind;
use actionmap_core::{ActionLayout, Decoder, GripperMap};
use actionmap_trainer::data::Dataset;
use actionmap_trainer::eval::{evaluate, predict};
use actionmap_trainer::optim::Schedule;
use actionmap_trainer::train::{fit, read_weights, write_weights, FitConfig, TrainError};
use clap::{Parser, Subcommand, ValueEnum};
use safetensors::tensor::{Dtype, TensorView};

#[derive(Parser)]
#[command(
    name = "trainer",
    version,
    about = "Train and run ActionMap heatmap heads and their L1 baseline"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Clone, Copy, ValueEnum)]
enum HeadArg {
    /// The ActionMap voxel heatmap head.
    Heatmap,
    /// OpenVLA-OFT's L1 regression head.
    L1,
}

#[derive(Clone, Copy, ValueEnum)]
enum ExportFormat {
    /// A PyTorch `state_dict` in safetensors.
    Torch,
}

#[derive(Clone, Copy, ValueEnum)]
enum Preset {
    /// CPU-sized: trunk 512, branches 256 / 128.
    Cpu,
    /// The published OpenVLA-OFT head: trunk 4096, branches 1024 / 512, batch 64.
    Oft,
    /// The pi0.5 recipe: trunk 1024, 64^3 / 48^3 grids, sigma 0.15, cosine 5e-5 -> 3e-5.
    Pi05,
}

#[derive(clap::Args)]
struct FitArgs {
    /// Features file (safetensors); without it, the bundled MetaWorld MT10 demonstrations.
    features: Option<PathBuf>,
    /// Output weights file.
    #[arg(short, long, default_value = "actionmap-head.amap")]
    output: PathBuf,
    /// Head to train.
    #[arg(long, value_enum, default_value = "heatmap")]
    head: HeadArg,
    /// Size and recipe preset; the flags below override it.
    #[arg(long, value_enum, default_value = "cpu")]
    preset: Preset,
    #[arg(long)]
    steps: Option<usize>,
    #[arg(long)]
    batch: Option<usize>,
    #[arg(long)]
    lr: Option<f32>,
    /// Final learning rate of the cosine schedule.
    #[arg(long)]
    lr_end: Option<f32>,
    #[arg(long, value_enum)]
    schedule: Option<Schedule>,
    #[arg(long)]
    warmup: Option<usize>,
    #[arg(long)]
    weight_decay: Option<f32>,
    /// Translation grid, e.g. 48x48x24.
    #[arg(long, value_parser = parse_grid)]
    trans_grid: Option<[usize; 3]>,
    /// Rotation grid, e.g. 24x24x24.
    #[arg(long, value_parser = parse_grid)]
    rot_grid: Option<[usize; 3]>,
    /// Gaussian-blob sigma, normalized units.
    #[arg(long)]
    sigma: Option<f32>,
    /// Translation grid padding beyond [-1, 1] (default 2 sigma; 0 reproduces the released scripts).
    #[arg(long)]
    pad: Option<f32>,
    #[arg(long)]
    hidden: Option<usize>,
    #[arg(long)]
    blocks: Option<usize>,
    #[arg(long)]
    trans_hidden: Option<usize>,
    #[arg(long)]
    rot_hidden: Option<usize>,
    /// Stratified per-task fraction of the training episodes to keep.
    #[arg(long, default_value_t = 1.0)]
    fraction: f64,
    /// Fraction of each task's episodes held out for validation.
    #[arg(long, default_value_t = 0.1)]
    val_fraction: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Action layout, e.g. "xyz rpy g" (default: the file's metadata, else inferred from D).
    #[arg(long)]
    layout: Option<ActionLayout>,
    /// Gripper command values "OPEN,CLOSE" (default: metadata, else -1,1).
    #[arg(long, value_parser = parse_gripper)]
    gripper: Option<GripperMap>,
    /// Validate every N steps.
    #[arg(long, default_value_t = 100)]
    eval_every: usize,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Write a checkpoint (HEAD.ckpt) every N steps, atomically; 0 disables.
    #[arg(long, default_value_t = 500)]
    checkpoint_every: usize,
    /// Resume from HEAD.ckpt if it exists (same data and flags give the same loss curve).
    #[arg(long)]
    resume: bool,
}

#[derive(Subcommand)]
enum Cmd {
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
        /// Decoder (default: the head's), e.g. topk:10:1.0, softargmax:0.3, mean:100, argmax.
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
    },
}

fn parse_grid(s: &str) -> Result<[usize; 3], String> {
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

fn parse_gripper(s: &str) -> Result<GripperMap, String> {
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

fn config(a: &FitArgs) -> FitConfig {
    let mut c = FitConfig::default();
    match a.preset {
        Preset::Cpu => {}
        Preset::Oft => {
            (c.hidden, c.trans_hidden, c.rot_hidden, c.batch) = (4096, 1024, 512, 64);
        }
        Preset::Pi05 => {
            let p = actionmap_core::grid::preset::PI05;
            (c.hidden, c.trans_hidden, c.rot_hidden) = (1024, 1024, 512);
            (c.trans_grid, c.rot_grid, c.sigma) = (p.trans, p.rot, p.sigma);
            (c.schedule, c.lr, c.lr_end, c.warmup) = (Schedule::Cosine, 5e-5, 3e-5, 1000);
        }
    }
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
        lr,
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
        rot_hidden
    );
    if a.lr.is_some() && a.lr_end.is_none() && c.schedule == Schedule::Constant {
        c.lr_end = c.lr;
    }
    (c.pad, c.fraction, c.val_fraction, c.seed) = (a.pad, a.fraction, a.val_fraction, a.seed);
    (c.layout, c.gripper, c.eval_every, c.quiet) = (a.layout, a.gripper, a.eval_every, a.quiet);
    c.checkpoint = Some(actionmap_trainer::checkpoint::path_for(&a.output));
    (c.checkpoint_every, c.resume) = (a.checkpoint_every, a.resume);
    c
}

/// The bundled demonstrations `trainer fit` trains on without FEATURES: MetaWorld MT10 expert
/// demonstrations written by `bench/metaworld/collect.py` (see `bench/metaworld/README.md`).
const BUNDLED: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../data/metaworld-mt10.safetensors"
);

fn default_features() -> Result<PathBuf, TrainError> {
    let path = PathBuf::from(BUNDLED);
    if path.exists() {
        Ok(path)
    } else {
        Err(TrainError::Config(format!(
            "no FEATURES given and the bundled demonstrations {} are missing (a checkout \
             without data/?): pass a features file",
            path.display()
        )))
    }
}

fn run(cli: Cli) -> Result<(), TrainError> {
    match cli.cmd {
        Cmd::Fit(a) => {
            if let Some(n) = a.threads {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build_global()
                    .map_err(|e| TrainError::Config(e.to_string()))?;
            }
            let path = match &a.features {
                Some(p) => p.clone(),
                None => {
                    let p = default_features()?;
                    eprintln!(
                        "no FEATURES given: training on the bundled MetaWorld MT10 demonstrations {}",
                        p.display()
                    );
                    p
                }
            };
            let ds = Dataset::open(&path)?;
            let cfg = config(&a);
            let fitted = fit(&ds, &cfg)?;
            write_weights(&fitted.model, &a.output)?;
            let png = a.output.with_extension("loss.png");
            let title = format!(
                "{} head loss",
                if cfg.kind == HeadKind::Heatmap {
                    "heatmap"
                } else {
                    "l1"
                }
            );
            actionmap_trainer::plot::loss_curve(&fitted.curve, &png, &title)
                .map_err(|e| TrainError::Config(e.to_string()))?;
            eprintln!(
                "wrote {} ({} parameters, {} train / {} val samples)",
                a.output.display(),
                fitted.model.params.len(),
                fitted.split.train.len(),
                fitted.split.val.len()
            );
            let eval_on = if fitted.split.val.is_empty() {
                &fitted.split.train
            } else {
                &fitted.split.val
            };
            let report = evaluate(&fitted.model, &ds, eval_on, cfg.batch)?;
            println!("{}", report.markdown(&fitted.model));
            Ok(())
        }
        Cmd::Eval {
            head,
            features,
            json,
            batch,
        } => {
            let (model, ds) = head_and_data(&head, &features)?;
            let idx: Vec<usize> = (0..ds.n).collect();
            let report = evaluate(&model, &ds, &idx, batch)?;
            println!("{}", report.markdown(&model));
            if let Some(out) = json {
                let text = serde_json::to_string_pretty(&report)
                    .map_err(|e| TrainError::Config(e.to_string()))?;
                actionmap_trainer::io::write_atomic(&out, text.as_bytes()).map_err(|source| {
                    TrainError::Io {
                        path: out.clone(),
                        source,
                    }
                })?;
            }
            Ok(())
        }
        Cmd::Predict {
            head,
            features,
            output,
            decoder,
            batch,
            logits,
        } => {
            let (model, ds) = head_and_data(&head, &features)?;
            let idx: Vec<usize> = (0..ds.n).collect();
            let d = decoder.unwrap_or(model.spec.decoder);
            if logits {
                let s = &model.spec;
                let rows = ds.n * ds.t;
                let (actions, lt, lr, lg) =
                    actionmap_trainer::eval::predict_with_logits(&model, &ds, &idx, &d, batch)?;
                let mut tensors: Vec<(&str, Vec<usize>, &[f32])> =
                    vec![("actions", vec![ds.n, ds.t, s.layout.dim()], &actions)];
                match s.kind {
                    HeadKind::Heatmap => {
                        tensors.push(("translation", vec![rows, s.trans_bins()], &lt));
                        if s.rot_bins() > 0 {
                            tensors.push(("rotation", vec![rows, s.rot_bins()], &lr));
                        }
                        if s.grip_bins() > 0 {
                            tensors.push(("gripper", vec![rows, s.grip_bins()], &lg));
                        }
                    }
                    HeadKind::Regression => {
                        tensors.push(("regression", vec![rows, s.layout.dim()], &lg))
                    }
                }
                return write_tensors(&output, &tensors, &[("decoder", d.to_string())]);
            }
            let actions = predict(&model, &ds, &idx, &d, batch)?;
            write_tensors(
                &output,
                &[(
                    "actions",
                    vec![ds.n, ds.t, model.spec.layout.dim()],
                    &actions,
                )],
                &[("decoder", d.to_string())],
            )
        }
        Cmd::Decode {
            head,
            logits,
            output,
            decoder,
        } => {
            let model = read_weights(&head)?;
            let d = decoder.unwrap_or(model.spec.decoder);
            let (actions, rows) = actionmap_trainer::eval::decode_file(&model, &logits, &d)?;
            write_tensors(
                &output,
                &[("actions", vec![rows, model.spec.layout.dim()], &actions)],
                &[("decoder", d.to_string())],
            )
        }
        Cmd::Export {
            head,
            format: ExportFormat::Torch,
            output,
        } => {
            let model = read_weights(&head)?;
            actionmap_trainer::export::export_torch(&model, &output)
                .map_err(|e| TrainError::Config(e.to_string()))?;
            eprintln!(
                "wrote {} ({} tensors)",
                output.display(),
                model.tensors().len()
            );
            Ok(())
        }
        Cmd::Import {
            state_dict,
            output,
            spec_from,
        } => {
            let spec = match spec_from {
                Some(p) => Some(read_weights(&p)?.spec),
                None => None,
            };
            let model = actionmap_trainer::export::import_torch(&state_dict, spec)
                .map_err(|e| TrainError::Config(e.to_string()))?;
            write_weights(&model, &output)?;
            eprintln!("wrote {}", output.display());
            Ok(())
        }
        Cmd::Viz {
            head,
            features,
            sample,
            slot,
            output,
        } => {
            let model = read_weights(&head)?;
            if model.spec.kind != HeadKind::Heatmap {
                return Err(TrainError::Config(format!(
                    "{}: an L1 regression head has no heatmaps to plot",
                    head.display()
                )));
            }
            let ds = Dataset::open(&features)?;
            check_compatible(&model, &ds)?;
            if sample >= ds.n || slot >= ds.t {
                return Err(TrainError::Config(format!(
                    "{}: sample {sample} / slot {slot} out of range (N = {}, T = {})",
                    features.display(),
                    ds.n,
                    ds.t
                )));
            }
            let s = &model.spec;
            let g = actionmap_trainer::train::gather(&ds, &[sample]);
            let mut cache = actionmap_trainer::model::Cache::default();
            model.forward(&g.batch(), &mut cache);
            let decoded = actionmap_trainer::eval::decode_rows(&model, &cache, g.rows, &s.decoder)?;
            let (dim, nt, nr) = (s.layout.dim(), s.trans_bins(), s.rot_bins());
            let truth = &g.actions[slot * dim..][..dim];
            actionmap_trainer::plot::heatmaps(
                &model,
                &cache.lt[slot * nt..][..nt],
                &cache.lr[slot * nr..][..nr],
                truth,
                &decoded[slot * dim..][..dim],
                &output,
            )
            .map_err(|e| TrainError::Config(e.to_string()))?;
            eprintln!("wrote {}", output.display());
            Ok(())
        }
        Cmd::Serve {
            head,
            host,
            port,
            obs_key,
            decoder,
            max_message_bytes,
        } => {
            let policy = actionmap_server::Policy::load(&head, decoder)
                .map_err(|e| TrainError::Config(e.to_string()))?;
            if decoder.is_some() && policy.decoder().is_none() {
                eprintln!(
                    "note: {} is an L1 head: --decoder is ignored",
                    head.display()
                );
            }
            let config = actionmap_server::Config {
                obs_key,
                max_message_bytes,
            };
            actionmap_server::serve(&host, port, policy, config, |addr| {
                eprintln!("serving {} on ws://{addr}", head.display())
            })
            .map_err(|e| TrainError::Config(e.to_string()))
        }
        Cmd::Inspect { head, json } => {
            let model = read_weights(&head)?;
            let v = inspect_json(&model);
            if json {
                println!(
                    "{}",
                    serde_json::to_string_pretty(&v)
                        .map_err(|e| TrainError::Config(e.to_string()))?
                );
            } else {
                let s = &model.spec;
                println!(
                    "kind      {:?}\nlayout    {}\ntrans     {:?}\nrot       {:?}",
                    s.kind,
                    s.layout,
                    s.trans_grid.shape(),
                    s.rot_grid.map(|g| g.shape())
                );
                println!(
                    "sigma     {} / {}\npad       {}\nchunk     {}\ndecoder   {}",
                    s.sigma_trans, s.sigma_rot, s.pad, s.chunk, s.decoder
                );
                println!(
                    "input     {:?} H = {}\nwidths    hidden {} x {} blocks, trans {}, rot {}",
                    s.input, s.in_dim, s.hidden, s.blocks, s.trans_hidden, s.rot_hidden
                );
                println!(
                    "gripper   open {} close {}\nparams    {}",
                    s.gripper.open,
                    s.gripper.close,
                    model.params.len()
                );
                for (i, n) in s.norm.iter().enumerate() {
                    println!("dim {i}     q01 {:>10.5}  q99 {:>10.5}", n.q01, n.q99);
                }
            }
            Ok(())
        }
    }
}

fn inspect_json(model: &actionmap_trainer::model::Model) -> serde_json::Value {
    let s = &model.spec;
    serde_json::json!({
        "kind": match s.kind { HeadKind::Heatmap => "heatmap", HeadKind::Regression => "l1" },
        "layout": s.layout.to_string(),
        "trans_grid": s.trans_grid.shape(),
        "rot_grid": s.rot_grid.map(|g| g.shape()),
        "sigma": s.sigma_trans,
        "sigma_rot": s.sigma_rot,
        "pad": s.pad,
        "q01": s.norm.iter().map(|n| n.q01).collect::<Vec<_>>(),
        "q99": s.norm.iter().map(|n| n.q99).collect::<Vec<_>>(),
        "chunk": s.chunk,
        "decoder": s.decoder.to_string(),
        "input": format!("{:?}", s.input),
        "in_dim": s.in_dim,
        "hidden": s.hidden,
        "blocks": s.blocks,
        "trans_hidden": s.trans_hidden,
        "rot_hidden": s.rot_hidden,
        "gripper": { "open": s.gripper.open, "close": s.gripper.close },
        "params": model.params.len(),
    })
}

/// The head at `head` and the features at `features`, checked to fit each other.
fn head_and_data(
    head: &Path,
    features: &Path,
) -> Result<(actionmap_trainer::model::Model, Dataset), TrainError> {
    let model = read_weights(head)?;
    let ds = Dataset::open(features)?;
    check_compatible(&model, &ds)?;
    Ok((model, ds))
}

fn check_compatible(
    model: &actionmap_trainer::model::Model,
    ds: &Dataset,
) -> Result<(), TrainError> {
    let s = &model.spec;
    let per_slot = s.input == actionmap_core::InputMode::PerSlot;
    if ds.h != s.in_dim as usize
        || ds.t != s.chunk()
        || ds.d != s.layout.dim()
        || ds.per_slot != per_slot
    {
        return Err(TrainError::Config(format!(
            "{}: features {} [T = {}, H = {}], actions D = {} do not fit the head (T = {}, H = {}, D = {}, {:?})",
            ds.path.display(),
            if ds.per_slot { "per slot" } else { "per observation" },
            ds.t,
            ds.h,
            ds.d,
            s.chunk(),
            s.in_dim,
            s.layout.dim(),
            s.input
        )));
    }
    Ok(())
}

fn write_tensors(
    path: &Path,
    tensors: &[(&str, Vec<usize>, &[f32])],
    meta: &[(&str, String)],
) -> Result<(), TrainError> {
    let err =
        |e: safetensors::SafeTensorError| TrainError::Config(format!("{}: {e}", path.display()));
    let views = tensors
        .iter()
        .map(|(n, shape, data)| {
            Ok((
                n.to_string(),
                TensorView::new(Dtype::F32, shape.clone(), bytemuck::cast_slice(data))
                    .map_err(err)?,
            ))
        })
        .collect::<Result<Vec<_>, TrainError>>()?;
    let meta: HashMap<String, String> = meta
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    let bytes = safetensors::serialize(views, Some(meta)).map_err(err)?;
    actionmap_trainer::io::write_atomic(path, &bytes).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("trainer: {e}");
            ExitCode::FAILURE
        }
    }
}
