//! Training throughput: seconds per step, achieved GFLOP/s against faer's GEMM rate measured in
//! the same process, and peak RSS against parameters + AdamW moments + activations (the step
//! applies each gradient as it is formed, so it holds no full-size gradient).
//!
//! `cargo run --release -p actionmap-trainer --example throughput -- cpu|oft|published|small
//! [steps] [--no-probe] [--bf16]` (`bash bench/train.sh` runs them and prints the table);
//! `--bf16` trains with `--precision bf16`'s products, and probes them. `published` is
//! the shape of the PyTorch comparison (input 512, trunk 1024, branches 1024 / 512, 48x48x24 +
//! 24^3, batch 64 x 8, 68 M parameters); `--no-probe` leaves the GEMM probe out, so that the
//! peak RSS is the training's alone. `small` is the MetaWorld benchmark's head: 49-D
//! per-observation input, trunk 256, 24x24x12 grid, xyz + gripper, batch 32, meant to run on one
//! thread (`RAYON_NUM_THREADS=1`, so the GEMM peer is single-threaded too).

use std::time::Instant;

use actionmap_core::grid::preset;
use actionmap_core::spec::HeadKind;
use actionmap_core::synth::Rng;
use actionmap_core::{ActionLayout, HeadSpec, InputMode};
use actionmap_trainer::bf16::{self as b16, kernel::Kernel, Precision};
use actionmap_trainer::gemm::{gemm, M};
use actionmap_trainer::grads;
use actionmap_trainer::model::{Batch, Cache, Model};
use actionmap_trainer::optim::AdamW;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The products' rate on the shape of the machine facts, 512 x 1024 x 16384: a closure that
/// runs one product and returns its rate in GFLOP/s. faer's f32 GEMM, or with `bf16` the
/// forward product of `--precision bf16` (`x W^T`, `W: [16384, 1024]`).
fn gemm_probe(bf16: bool) -> impl FnMut() -> f64 {
    let (m, k, n) = (512, 1024, 16384);
    let mut rng = Rng::new(1);
    let a: Vec<f32> = (0..m * k).map(|_| rng.normal()).collect();
    let b: Vec<f32> = (0..k * n).map(|_| rng.normal()).collect();
    let mut c = vec![0.0f32; m * n];
    move || {
        let t = Instant::now();
        if bf16 {
            b16::linear(Kernel::detect(), &a, m, k, &b, n, None, &mut c);
        } else {
            gemm(&mut c, M::new(&a, m, k), M::new(&b, k, n), false);
        }
        2.0 * (m * k * n) as f64 / t.elapsed().as_secs_f64() / 1e9
    }
}

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    // The pool `trainer fit` trains in (`RAYON_NUM_THREADS` sets its size).
    if let Err(e) = actionmap_trainer::threads::init(None) {
        eprintln!("thread pool: {e}");
        std::process::exit(1);
    }
    let args: Vec<String> = std::env::args().collect();
    let which = args.get(1).map_or("cpu", String::as_str);
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let probing = !args.iter().any(|a| a == "--no-probe");
    let bf16 = args.iter().any(|a| a == "--bf16");
    // cpu: the trainer's default widths; oft: the published head with a 1024-wide input;
    // published: the PyTorch comparison's shape; small: the MetaWorld benchmark's head.
    let (h, hidden, th, rh, batch) = match which {
        "oft" => (1024, 4096, 1024, 512, 64),
        "published" => (512, 1024, 1024, 512, 64),
        "small" => (49, 256, 128, 0, 32),
        _ => (1024, 512, 256, 128, 64),
    };
    let small = which == "small";
    let p = preset::LIBERO_OFT;
    let trans = if small { [24, 24, 12] } else { p.trans };
    let layout = if small {
        ActionLayout::XYZ_G
    } else {
        ActionLayout::XYZ_RPY_G
    };
    let d = layout.dim();
    let t = 8;
    let mut builder = HeadSpec::builder(HeadKind::Heatmap, layout).trans_shape(trans);
    if !small {
        builder = builder.rot_shape(p.rot);
    }
    let spec = builder
        .chunk(t)
        .input(if small {
            InputMode::PerObservation
        } else {
            InputMode::PerSlot
        })
        .input_dim(h)
        .widths(hidden, 2, th, rh)
        .build()
        .unwrap();
    let rows = batch * t;
    let mut rng = Rng::new(2);
    let feature_rows = if small { batch } else { rows };
    let features: Vec<f32> = (0..feature_rows * h).map(|_| rng.normal()).collect();
    let actions: Vec<f32> = (0..rows * d).map(|_| rng.range(-1.0, 1.0)).collect();
    let mut model = Model::init(spec.clone(), 3).unwrap();
    if bf16 {
        model.precision = Precision::Bf16;
    }
    let mut opt = AdamW::new(model.params.len(), 0.0);
    let mut cache = Cache::default();
    let batch_view = Batch {
        features: &features,
        actions: &actions,
        rows,
    };
    // Steps and GEMM probes alternate, so both see the same load on a shared machine; the
    // first step (allocation, page faults) is not timed.
    let mut probe = probing.then(|| gemm_probe(bf16));
    let (mut times, mut rates) = (Vec::new(), Vec::new());
    for i in 0..steps + 1 {
        let start = Instant::now();
        model
            .train_step(&batch_view, &mut cache, &mut opt, 5e-4)
            .unwrap();
        if i > 0 {
            times.push(start.elapsed().as_secs_f64());
            rates.push(probe.as_mut().map_or(f64::NAN, |p| p()));
        }
    }
    // Linear layers: forward 2*rows*in*out, backward dW and dX 2*rows*in*out each.
    let mut layers = vec![
        (h, hidden),
        (hidden, hidden),
        (hidden, hidden),
        (hidden, th),
        (th, spec.trans_bins()),
        (hidden, 1),
    ];
    if !small {
        layers.extend([(hidden, rh), (rh, spec.rot_bins())]);
    }
    let flops: f64 = layers
        .iter()
        .map(|&(i, o)| 6.0 * (rows * i * o) as f64)
        .sum();
    // Each step against the GEMM probe right after it, then the median of those ratios.
    let percent = median(
        times
            .iter()
            .zip(&rates)
            .map(|(t, r)| 100.0 * flops / t / 1e9 / r)
            .collect(),
    );
    let rate = median(rates);
    let step = median(times);
    let params = model.params.len();
    let acts = rows
        * (2 * h + 2 * hidden + 3 * 2 * hidden + th + rh + spec.trans_bins() + spec.rot_bins() + 2);
    // Parameters and both AdamW moments; the step applies each gradient as it is formed, one
    // tile at a time, so no full-size gradient is held.
    let budget_mb = (4 * (3 * params + acts + rows * h + grads::TILE)) as f64 / 1048576.0;
    let name = if bf16 {
        format!("{which} bf16")
    } else {
        which.to_string()
    };
    println!(
        "{name}\t{params}\t{step:.4}\t{:.1}\t{rate:.1}\t{percent:.0}\t{:.0}\t{budget_mb:.0}",
        flops / step / 1e9,
        peak_rss_mb()
    );
}
