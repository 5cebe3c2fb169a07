//! `trainer`: fit, evaluate, serve and inspect ActionMap heads on exported backbone features.
//!
//! The flags are in [`args`]; each subcommand dispatches to the crate that does the work:
//! learning to `actionmap-trainer`, serving to `actionmap-server`, files to `actionmap-host`.

mod args;
mod inspect;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use actionmap_core::spec::HeadKind;
use actionmap_host::tensors::{self, Tensor};
use actionmap_host::Dataset;
use actionmap_trainer::bf16::{kernel::Kernel, Precision};
use actionmap_trainer::eval::{evaluate, predict, predict_with_logits};
use actionmap_trainer::model::Model;
use actionmap_trainer::summary::Summary;
use actionmap_trainer::{fit, interrupt, TrainError};
use clap::Parser;

use args::{Cli, Cmd, ExportFormat};

/// Everything that can stop a command: the crates' own errors, kept whole.
#[derive(Debug, thiserror::Error)]
enum CliError {
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Serve(#[from] actionmap_server::ServeError),
    #[error("--threads: {0}")]
    Threads(#[from] rayon::ThreadPoolBuildError),
    #[error("cannot handle SIGINT / SIGTERM: {0}")]
    Signals(std::io::Error),
    #[error(
        "interrupted by {} after training finished: {head} is written, the evaluation skipped",
        interrupt::name(*signal),
        head = head.display()
    )]
    AfterFit { signal: i32, head: PathBuf },
    #[error("--api-key / {env}: {0}", env = actionmap_server::auth::API_KEY_ENV)]
    ApiKey(actionmap_server::auth::KeyError),
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
}

/// Errors of the lower crates that [`TrainError`] already wraps.
macro_rules! via_train_error {
    ($($t:ty),*) => {
        $(impl From<$t> for CliError {
            fn from(e: $t) -> Self {
                CliError::Train(e.into())
            }
        })*
    };
}

via_train_error!(
    actionmap_core::Error,
    actionmap_host::DataError,
    actionmap_host::WeightsError,
    actionmap_trainer::plot::PlotError,
    actionmap_trainer::torch::TorchError
);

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

fn run(cli: Cli) -> Result<(), CliError> {
    match cli.cmd {
        Cmd::Fit(a) => {
            let t = actionmap_trainer::threads::init(a.threads)?;
            if t.workers < t.splits {
                eprintln!(
                    "{} core(s) to run on, {} busy: training on {} thread(s), the products still \
                     split {} ways (the weights of --threads {})",
                    t.cores, t.busy, t.workers, t.splits, t.splits
                );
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
            let cfg = args::config(&a);
            if cfg.precision == Precision::Bf16 && Kernel::detect() == Kernel::Portable {
                eprintln!(
                    "--precision bf16: this CPU has no avx512_bf16, so the products run in \
                     portable code, several times slower than --precision f32"
                );
            }
            interrupt::install().map_err(CliError::Signals)?;
            let fitted = fit(&ds, &cfg)?;
            fitted.model.write(&a.output)?;
            let png = a.output.with_extension("loss.png");
            let title = format!(
                "{} head loss",
                if cfg.kind == HeadKind::Heatmap {
                    "heatmap"
                } else {
                    "l1"
                }
            );
            actionmap_trainer::plot::loss_curve(&fitted.curve, &png, &title)?;
            eprintln!(
                "wrote {} ({} parameters, {} train / {} val samples)",
                a.output.display(),
                fitted.model.params.len(),
                fitted.split.train.len(),
                fitted.split.val.len()
            );
            if fitted.model.spec.input_norm {
                eprintln!(
                    "the head standardizes its {} features itself (input_norm: the training \
                     samples' mean and std), so clients send them raw",
                    fitted.model.spec.in_dim
                );
            }
            eprintln!(
                "kept step {} of {}: {}",
                fitted.kept_step, fitted.steps, fitted.reason
            );
            if let Some(out) = &a.summary {
                Summary::of(&ds, &fitted).write(out)?;
            }
            if let Some(signal) = interrupt::pending() {
                return Err(CliError::AfterFit {
                    signal,
                    head: a.output.clone(),
                });
            }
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
                let text =
                    serde_json::to_string_pretty(&report).map_err(|source| CliError::Json {
                        path: out.clone(),
                        source,
                    })?;
                actionmap_host::atomic::write_atomic(&out, text.as_bytes()).map_err(|source| {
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
            let d_text = d.to_string();
            let meta = [("decoder", d_text.as_str())];
            let s = &model.spec;
            let shape = [ds.n, ds.t, s.layout.dim()];
            if !logits {
                let actions = predict(&model, &ds, &idx, &d, batch)?;
                tensors::write(&output, &[Tensor::f32("actions", &shape, &actions)], &meta)?;
                return Ok(());
            }
            let rows = ds.n * ds.t;
            let (actions, lt, lr, lg) = predict_with_logits(&model, &ds, &idx, &d, batch, true)?;
            let mut out = vec![Tensor::f32("actions", &shape, &actions)];
            match s.kind {
                HeadKind::Heatmap => {
                    out.push(Tensor::f32("translation", &[rows, s.trans_bins()], &lt));
                    if s.rot_bins() > 0 {
                        out.push(Tensor::f32("rotation", &[rows, s.rot_bins()], &lr));
                    }
                    if s.grip_bins() > 0 {
                        out.push(Tensor::f32("gripper", &[rows, s.grip_bins()], &lg));
                    }
                }
                HeadKind::Regression => {
                    out.push(Tensor::f32("regression", &[rows, s.layout.dim()], &lg))
                }
            }
            tensors::write(&output, &out, &meta)?;
            Ok(())
        }
        Cmd::Decode {
            head,
            logits,
            output,
            decoder,
        } => {
            let model = Model::read(&head)?;
            let d = decoder.unwrap_or(model.spec.decoder);
            let (actions, rows) = actionmap_trainer::eval::decode_file(&model, &logits, &d)?;
            let d_text = d.to_string();
            tensors::write(
                &output,
                &[Tensor::f32(
                    "actions",
                    &[rows, model.spec.layout.dim()],
                    &actions,
                )],
                &[("decoder", d_text.as_str())],
            )?;
            Ok(())
        }
        Cmd::Export {
            head,
            format: ExportFormat::Torch,
            output,
        } => {
            let model = Model::read(&head)?;
            actionmap_trainer::torch::export_torch(&model, &output)?;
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
                Some(p) => Some(Model::read(&p)?.spec),
                None => None,
            };
            let model = actionmap_trainer::torch::import_torch(&state_dict, spec)?;
            model.write(&output)?;
            eprintln!("wrote {}", output.display());
            Ok(())
        }
        Cmd::Viz {
            head,
            features,
            sample,
            slot,
            decoder,
            output,
        } => {
            let model = Model::read(&head)?;
            if model.spec.kind != HeadKind::Heatmap {
                return Err(TrainError::Config(format!(
                    "{}: an L1 regression head has no heatmaps to plot",
                    head.display()
                ))
                .into());
            }
            let ds = Dataset::open(&features)?;
            check_compatible(&model, &ds)?;
            if sample >= ds.n || slot >= ds.t {
                return Err(TrainError::Config(format!(
                    "{}: sample {sample} / slot {slot} out of range (N = {}, T = {})",
                    features.display(),
                    ds.n,
                    ds.t
                ))
                .into());
            }
            let s = &model.spec;
            let decoder = decoder.unwrap_or(s.decoder);
            let g = actionmap_trainer::batch::gather(&ds, &[sample]);
            let mut cache = actionmap_trainer::model::Cache::default();
            model.forward(&g.batch(), &mut cache);
            let decoded = actionmap_trainer::eval::decode_rows(&model, &cache, g.rows, &decoder)?;
            let dim = s.layout.dim();
            let truth = &g.actions[slot * dim..][..dim];
            let decoded = &decoded[slot * dim..][..dim];
            let z = cache.logits(s, g.rows)?;
            let z = z.slot(slot).ok_or(TrainError::Config(format!(
                "slot {slot} out of range (T = {})",
                z.slots()
            )))?;
            let marks = actionmap_trainer::plot::ModeMarks::of(s, &decoder, z, decoded)?;
            actionmap_trainer::plot::heatmaps(
                &model,
                z.trans,
                z.rot,
                truth,
                decoded,
                Some(&marks),
                &output,
            )?;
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
            max_connections,
            handshake_timeout,
            idle_timeout,
            api_key,
            replan,
            step_key,
            reset_key,
        } => {
            let policy = actionmap_server::Policy::load(&head, decoder)?;
            if decoder.is_some() && policy.decoder().is_none() {
                eprintln!(
                    "note: {} is an L1 head: --decoder is ignored",
                    head.display()
                );
            }
            if policy.carries() && replan.is_none() {
                eprintln!(
                    "note: without --replan the decoder carries across chunks only for clients \
                     that send the {step_key:?} key"
                );
            }
            let api_key = api_key
                .map(actionmap_server::ApiKey::new)
                .transpose()
                .map_err(CliError::ApiKey)?;
            let config = actionmap_server::Config {
                obs_key,
                max_message_bytes,
                limits: actionmap_server::Limits {
                    max_connections,
                    handshake_timeout: Duration::from_secs_f64(handshake_timeout),
                    idle_timeout: Duration::from_secs_f64(idle_timeout),
                },
                api_key,
                session: actionmap_server::SessionConfig {
                    replan: replan.map(|k| k as usize),
                    step_key,
                    reset_key,
                },
            };
            actionmap_server::serve(&host, port, policy, config, |addr| {
                eprintln!("serving {} on ws://{addr}", head.display())
            })?;
            Ok(())
        }
        Cmd::Inspect { head, json } => {
            let model = Model::read(&head)?;
            if json {
                let text =
                    serde_json::to_string_pretty(&inspect::json(&model)).map_err(|source| {
                        CliError::Json {
                            path: head.clone(),
                            source,
                        }
                    })?;
                println!("{text}");
            } else {
                print!("{}", inspect::text(&model));
            }
            Ok(())
        }
    }
}

/// The head at `head` and the features at `features`, checked to fit each other.
fn head_and_data(head: &Path, features: &Path) -> Result<(Model, Dataset), TrainError> {
    let model = Model::read(head)?;
    let ds = Dataset::open(features)?;
    check_compatible(&model, &ds)?;
    Ok((model, ds))
}

fn check_compatible(model: &Model, ds: &Dataset) -> Result<(), TrainError> {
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    // The server writes to sockets, whose peers may go: a SIGPIPE must not end it.
    if !matches!(cli.cmd, Cmd::Serve { .. }) {
        actionmap_host::pipe::default_sigpipe();
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("trainer: {e}");
            match e {
                CliError::Train(TrainError::Interrupted { signal, .. })
                | CliError::AfterFit { signal, .. } => {
                    ExitCode::from(interrupt::exit_status(signal))
                }
                _ => ExitCode::FAILURE,
            }
        }
    }
}
