//! The training loop: split, spec, batches, AdamW, validation, checkpoints.

use std::path::PathBuf;

use actionmap_core::synth::Rng;
use actionmap_host::Dataset;

use crate::batch::gather;
use crate::checkpoint;
use crate::config::FitConfig;
use crate::error::TrainError;
use crate::model::{Cache, Loss, Model};
use crate::optim::{learning_rate, AdamW};
use crate::sampler::{same_samples, Sampler};
use crate::spec::{build_spec, feature_stats};
use crate::split::{split, Split};
use crate::stopping::{Metric, Stopping, Validation};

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
    /// The trained head: the kept weights (the best validation under the budget rule).
    pub model: Model,
    /// The split used.
    pub split: Split,
    /// Loss per step.
    pub curve: Vec<CurvePoint>,
    /// Steps trained.
    pub steps: usize,
    /// The step whose weights `model` holds.
    pub kept_step: usize,
    /// Why those weights: one sentence for the log.
    pub reason: String,
    /// The budget rule's validations and best.
    pub stopping: Stopping,
    /// Snapshots written by `save_at`: (step, path).
    pub snapshots: Vec<(usize, PathBuf)>,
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

/// A fit's starting point: [`Model::init`] for `seed`, with the input standardization (if the
/// spec has one) from the `train` samples' features ([`feature_stats`]).
pub fn initial_model(
    ds: &Dataset,
    spec: actionmap_core::HeadSpec,
    seed: u64,
    train: &[usize],
) -> actionmap_core::Result<Model> {
    let mut model = Model::init(spec, seed)?;
    if model.spec.input_norm {
        let (scale, shift) = feature_stats(ds, train);
        model.set_input_norm(&scale, &shift);
    }
    Ok(model)
}

/// Trains a head on `ds`.
pub fn fit(ds: &Dataset, cfg: &FitConfig) -> Result<Fitted, TrainError> {
    cfg.check()?;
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
            if st.model.spec != spec || !same_samples(&st.order, &sp.train) {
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
        order,
        cursor,
        mut curve,
        mut stop,
    } = match resumed {
        Some(st) => st,
        None => {
            let model = initial_model(ds, spec, cfg.seed, &sp.train)?;
            let trained = model.params.len() - model.spec.fixed_params();
            let opt = AdamW::new(trained, cfg.weight_decay);
            let fresh = Sampler::new(sp.train.clone(), cfg.seed);
            checkpoint::State {
                model,
                opt,
                step: 0,
                rng: fresh.rng.state(),
                order: fresh.order,
                cursor: fresh.cursor,
                curve: Vec::new(),
                stop: Stopping::default(),
            }
        }
    };
    // Not part of the checkpoint: a resumed fit may change it.
    model.precision = cfg.precision;
    let mut sampler = Sampler {
        order,
        cursor,
        rng: Rng::new(rng),
    };
    let mut cache = Cache::default();
    let bar = progress(cfg);
    bar.set_position(first as u64);
    let start = std::time::Instant::now();
    let mut snapshots = Vec::new();
    let mut done = first;
    for step in first..cfg.steps {
        if !cfg.trains(&stop, step) {
            break;
        }
        let idx = sampler.next(cfg.batch);
        let g = gather(ds, &idx);
        let lr = learning_rate(
            cfg.schedule,
            cfg.lr,
            cfg.lr_end,
            cfg.warmup,
            step,
            cfg.steps,
        );
        // A diverged run (NaN logits) says at which step and what to try; its parameters are
        // those of the step before.
        let loss = model
            .train_step(&g.batch(), &mut cache, &mut opt, lr)
            .map_err(|e| {
                TrainError::Config(format!(
                    "step {}: {e} (the run diverged: try a lower --lr)",
                    step + 1
                ))
            })?;
        done = step + 1;
        let last = done == cfg.steps;
        let val = if !sp.val.is_empty() && cfg.validates_after(done) {
            let v = validate(&model, ds, &sp.val, cfg.batch, done)?;
            if cfg.is_rule_step(done) && !stop.stopped {
                stop.observe(v, &model.params, cfg.metric, cfg.patience);
            }
            Some(v.loss)
        } else {
            None
        };
        if let Some(head) = cfg
            .snapshot
            .as_ref()
            .filter(|_| cfg.save_at.contains(&done))
        {
            let path = checkpoint::snapshot_path(head, done);
            model.write(&path)?;
            snapshots.push((done, path));
        }
        curve.push(CurvePoint {
            step: step + 1,
            train: loss.total(),
            val,
        });
        // A signal during the last step lets the fit finish: there is nothing left to resume.
        let interrupted = crate::interrupt::pending().filter(|_| !last);
        let periodic = cfg.checkpoint_every > 0 && (step + 1) % cfg.checkpoint_every == 0;
        if let Some(p) = cfg
            .checkpoint
            .as_ref()
            .filter(|_| periodic || interrupted.is_some())
        {
            let state = checkpoint::State {
                model,
                opt,
                step: step + 1,
                rng: sampler.rng.state(),
                order: sampler.order,
                cursor: sampler.cursor,
                curve,
                stop,
            };
            checkpoint::save(&state, p)?;
            checkpoint::State {
                model,
                opt,
                order: sampler.order,
                curve,
                stop,
                ..
            } = state;
        }
        if let Some(signal) = interrupted {
            bar.abandon();
            return Err(TrainError::Interrupted {
                signal,
                step: step + 1,
                steps: cfg.steps,
                checkpoint: cfg.checkpoint.clone(),
            });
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
    let (kept_step, reason) = kept(cfg, &stop, done);
    model.params = kept_params(cfg, &stop, &model.params).to_vec();
    Ok(Fitted {
        model,
        split: sp,
        curve,
        steps: done,
        kept_step,
        reason,
        stopping: stop,
        snapshots,
    })
}

/// Validation loss and spatial MAE of `model` on `val` after `step` steps.
fn validate(
    model: &Model,
    ds: &Dataset,
    val: &[usize],
    batch: usize,
    step: usize,
) -> Result<Validation, TrainError> {
    let (loss, mae) = crate::eval::loss_and_mae(model, ds, val, batch)?;
    Ok(Validation { step, loss, mae })
}

/// The step whose weights a fit of `done` steps keeps under the budget rule's state `stop`,
/// and why (one sentence for the log and the summary).
pub fn kept(cfg: &FitConfig, stop: &Stopping, done: usize) -> (usize, String) {
    let (step, mut reason) = kept_before_snapshots(cfg, stop, done);
    let stopped_at = stop.history.last().map_or(done, |v| v.step);
    if stop.stopped && done > stopped_at {
        reason += &format!("; went on to step {done} for the --save-at snapshots only");
    }
    (step, reason)
}

/// The weights a fit keeps: the best validation's under the budget rule (`patience` > 0, once
/// it has validated), else the `last` ones.
pub fn kept_params<'a>(cfg: &FitConfig, stop: &'a Stopping, last: &'a [f32]) -> &'a [f32] {
    if cfg.patience > 0 && !stop.best_params.is_empty() {
        &stop.best_params
    } else {
        last
    }
}

fn kept_before_snapshots(cfg: &FitConfig, stop: &Stopping, done: usize) -> (usize, String) {
    let what = match cfg.metric {
        Metric::Mae => "validation MAE",
        Metric::Loss => "validation loss",
    };
    let best = stop.best_validation();
    match best {
        Some(b) if cfg.patience > 0 => {
            let at = format!("{what} {:.4} at step {}", b.get(cfg.metric), b.step);
            if stop.stopped {
                (
                    b.step,
                    format!(
                        "best {at}; no improvement in the {} validations since (every {} \
                         steps, --patience {}): the rule stopped at step {}",
                        stop.since_best(),
                        cfg.eval_every,
                        cfg.patience,
                        stop.history.last().map_or(done, |v| v.step)
                    ),
                )
            } else {
                (
                    b.step,
                    format!(
                        "best {at}; --steps {} reached before --patience {} ran out",
                        cfg.steps, cfg.patience
                    ),
                )
            }
        }
        _ => (
            done,
            match best {
                Some(b) => format!(
                    "the last step (--patience 0 keeps the final weights; the best {what} was \
                     {:.4} at step {})",
                    b.get(cfg.metric),
                    b.step
                ),
                None => "the last step (no validation set or no validation)".into(),
            },
        ),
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
