//! The training loop: split, spec, batches, AdamW, validation, checkpoints.

use actionmap_core::synth::Rng;
use actionmap_host::Dataset;

use crate::batch::gather;
use crate::checkpoint;
use crate::config::FitConfig;
use crate::error::TrainError;
use crate::model::{Cache, Loss, Model};
use crate::optim::{learning_rate, AdamW};
use crate::spec::build_spec;
use crate::split::{split, Split};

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
