//! `trainer fit`'s loss terms and gradients on one batch, for parity checks from other
//! implementations (the Python package's PyTorch module):
//!
//! `cargo run --release -p actionmap-trainer --example loss_grad -- HEAD FEATURES OUT.safetensors`
//!
//! The batch is every sample of FEATURES, in order. OUT holds `loss` `[4]` f64 (translation,
//! rotation, gripper, L1: each a mean over the batch's chunk slots, as `fit` logs them) and each
//! parameter's gradient under its PyTorch `state_dict` name, with its PyTorch shape.

use std::collections::HashMap;
use std::path::Path;
use std::process::ExitCode;

use actionmap_host::{weights, Dataset};
use actionmap_trainer::batch::gather;
use actionmap_trainer::model::{Cache, Model};
use safetensors::tensor::{Dtype, TensorView};

fn run(head: &Path, features: &Path, out: &Path) -> Result<(), String> {
    let w = weights::read(head).map_err(|e| e.to_string())?;
    let model = Model::from_params(w.spec, w.params).map_err(|e| e.to_string())?;
    let ds = Dataset::open(features).map_err(|e| e.to_string())?;
    let idx: Vec<usize> = (0..ds.n).collect();
    let g = gather(&ds, &idx);
    let mut grads = vec![0.0f32; model.params.len()];
    let l = model
        .loss_and_grad(&g.batch(), &mut Cache::default(), &mut grads)
        .map_err(|e| e.to_string())?;
    let loss = [l.trans, l.rot, l.grip, l.l1];
    let mut views = vec![(
        "loss".to_string(),
        TensorView::new(Dtype::F64, vec![4], bytemuck::cast_slice(&loss)),
    )];
    for t in model.tensors() {
        let data = &grads[t.offset..t.offset + t.len()];
        let view = TensorView::new(Dtype::F32, t.dims().to_vec(), bytemuck::cast_slice(data));
        views.push((t.to_string(), view));
    }
    let views = views
        .into_iter()
        .map(|(n, v)| v.map(|v| (n, v)))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| e.to_string())?;
    let bytes = safetensors::serialize(views, None::<HashMap<String, String>>)
        .map_err(|e| e.to_string())?;
    actionmap_host::atomic::write_atomic(out, &bytes).map_err(|e| format!("{}: {e}", out.display()))
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [head, features, out] = &args[..] else {
        eprintln!("usage: loss_grad HEAD FEATURES OUT.safetensors");
        return ExitCode::from(2);
    };
    match run(Path::new(head), Path::new(features), Path::new(out)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("loss_grad: {e}");
            ExitCode::FAILURE
        }
    }
}
