//! Training checkpoints: everything needed to resume a fit bit for bit.
//!
//! A safetensors file with the parameters and AdamW moments as 1-D f32 tensors and, in its
//! metadata, the step, the optimizer's step count, the batch sampler's state, the loss curve and
//! the head's spec as JSON. Written atomically (temporary file, fsync, rename), so a crash
//! mid-write leaves the previous checkpoint intact.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use actionmap_core::HeadSpec;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::error::TrainError;
use crate::model::Model;
use crate::optim::AdamW;
use crate::stopping::{Stopping, Validation};
use crate::train::CurvePoint;

/// The resumable state of a fit.
pub struct State {
    /// The head so far.
    pub model: Model,
    /// The optimizer.
    pub opt: AdamW,
    /// Steps done.
    pub step: usize,
    /// The sampler's RNG state.
    pub rng: u64,
    /// The sampler's current epoch order.
    pub order: Vec<usize>,
    /// Position in `order`.
    pub cursor: usize,
    /// Loss curve so far.
    pub curve: Vec<CurvePoint>,
    /// The budget rule's state (its best weights in the `best_params` tensor).
    pub stop: Stopping,
}

/// The budget rule's state but its weights; absent from checkpoints older than the rule.
#[derive(Serialize, Deserialize, Default)]
struct StopMeta {
    history: Vec<Validation>,
    best: Option<usize>,
    stopped: bool,
}

#[derive(Serialize, Deserialize)]
struct Meta {
    step: usize,
    adam_t: u64,
    weight_decay: f32,
    rng: u64,
    order: Vec<usize>,
    cursor: usize,
    curve: Vec<CurvePoint>,
    spec: HeadSpec,
    #[serde(default)]
    stopping: StopMeta,
}

/// Where `--save-at` writes the weights after `step` steps of the fit whose output is `head`:
/// `NAME.stepSTEP.EXT` beside it (`head.amap` -> `head.step1000.amap`).
pub fn snapshot_path(head: &Path, step: usize) -> PathBuf {
    let stem = head.file_stem().unwrap_or_default().to_string_lossy();
    let name = match head.extension() {
        Some(ext) => format!("{stem}.step{step}.{}", ext.to_string_lossy()),
        None => format!("{stem}.step{step}"),
    };
    head.with_file_name(name)
}

/// The checkpoint path that belongs to the weights file `head`.
pub fn path_for(head: &Path) -> PathBuf {
    let mut name = head.file_name().unwrap_or_default().to_os_string();
    name.push(".ckpt");
    head.with_file_name(name)
}

fn bad(path: &Path, msg: impl std::fmt::Display) -> TrainError {
    TrainError::Config(format!("{}: checkpoint: {msg}", path.display()))
}

/// Writes `state` to `path` atomically.
pub fn save(state: &State, path: &Path) -> Result<(), TrainError> {
    let bytes = encode(state).map_err(|e| bad(path, e))?;
    actionmap_host::atomic::write_atomic(path, &bytes).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// The checkpoint file's bytes for `state`.
pub fn encode(state: &State) -> Result<Vec<u8>, String> {
    let meta = Meta {
        step: state.step,
        adam_t: state.opt.t,
        weight_decay: state.opt.weight_decay,
        rng: state.rng,
        order: state.order.clone(),
        cursor: state.cursor,
        curve: state.curve.clone(),
        spec: state.model.spec.clone(),
        stopping: StopMeta {
            history: state.stop.history.clone(),
            best: state.stop.best,
            stopped: state.stop.stopped,
        },
    };
    let json = serde_json::to_string(&meta).map_err(|e| e.to_string())?;
    fn view(v: &[f32]) -> Result<TensorView<'_>, String> {
        TensorView::new(Dtype::F32, vec![v.len()], bytemuck::cast_slice(v))
            .map_err(|e| e.to_string())
    }
    let mut tensors = vec![
        ("params", view(&state.model.params)?),
        ("adam_m", view(&state.opt.m)?),
        ("adam_v", view(&state.opt.v)?),
    ];
    if !state.stop.best_params.is_empty() {
        tensors.push(("best_params", view(&state.stop.best_params)?));
    }
    let meta: HashMap<String, String> = [("actionmap_checkpoint".to_string(), json)].into();
    safetensors::serialize(tensors, Some(meta)).map_err(|e| e.to_string())
}

/// Reads a checkpoint.
pub fn load(path: &Path) -> Result<State, TrainError> {
    let bytes = std::fs::read(path).map_err(|source| TrainError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    decode(&bytes, path)
}

/// Reads a checkpoint from its bytes; `path` names it in errors.
pub fn decode(bytes: &[u8], path: &Path) -> Result<State, TrainError> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| bad(path, e))?;
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| bad(path, e))?;
    let json = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get("actionmap_checkpoint"))
        .ok_or_else(|| bad(path, "no `actionmap_checkpoint` metadata"))?;
    let meta: Meta = serde_json::from_str(json).map_err(|e| bad(path, e))?;
    let read = |name: &str| -> Result<Vec<f32>, TrainError> {
        let t = st
            .tensor(name)
            .map_err(|e| bad(path, format!("tensor `{name}`: {e}")))?;
        if t.dtype() != Dtype::F32 {
            return Err(bad(
                path,
                format!("tensor `{name}` is {:?}, expected F32", t.dtype()),
            ));
        }
        Ok(t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    };
    let params = read("params")?;
    let (m, v) = (read("adam_m")?, read("adam_v")?);
    let trained = params.len().saturating_sub(meta.spec.fixed_params());
    if m.len() != trained || v.len() != trained {
        return Err(bad(
            path,
            "optimizer moments and parameters differ in length",
        ));
    }
    let best_params = match meta.stopping.best {
        Some(_) => read("best_params")?,
        None => Vec::new(),
    };
    if meta
        .stopping
        .best
        .is_some_and(|i| i >= meta.stopping.history.len())
        || (!best_params.is_empty() && best_params.len() != params.len())
    {
        return Err(bad(
            path,
            "the budget rule's best weights do not match its history",
        ));
    }
    if meta.cursor > meta.order.len() {
        return Err(bad(
            path,
            format!(
                "sampler cursor {} is past its epoch of {} samples",
                meta.cursor,
                meta.order.len()
            ),
        ));
    }
    let model = Model::from_params(meta.spec, params)?;
    Ok(State {
        model,
        opt: AdamW {
            t: meta.adam_t,
            m,
            v,
            weight_decay: meta.weight_decay,
        },
        step: meta.step,
        rng: meta.rng,
        order: meta.order,
        cursor: meta.cursor,
        curve: meta.curve,
        stop: Stopping {
            history: meta.stopping.history,
            best: meta.stopping.best,
            best_params,
            stopped: meta.stopping.stopped,
        },
    })
}
