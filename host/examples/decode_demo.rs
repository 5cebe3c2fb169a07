//! The core on a bundled default: build a LIBERO-shaped head, write and reload its weights file,
//! run the forward pass on one chunk, and decode synthetic heatmaps with every decoder of the
//! paper's ablation, reporting the error in robot units and the time per action.
//!
//! `cargo run --release -p actionmap-host --example decode_demo`

// Host-side demo: slicing panics would be bugs in the demo itself, not input errors.
#![allow(clippy::indexing_slicing)]

use std::time::Instant;

use actionmap_core::decode::ABLATION;
use actionmap_core::grid::preset;
use actionmap_core::synth::{blob_logits, Rng};
use actionmap_core::{
    ActionLayout, AxisNorm, ChunkLogits, Head, HeadKind, HeadSpec, LogitsMut, SlotLogits, TopK,
};
use actionmap_host::{weights, AlignedBytes};

type Demo = Result<(), Box<dyn std::error::Error>>;

/// LIBERO-like q01/q99 per dimension (xyz, rpy in robot units; gripper identity).
const STATS: [(f32, f32); 7] = [
    (-0.74, 0.94),
    (-0.84, 0.87),
    (-0.94, 0.94),
    (-0.11, 0.14),
    (-0.16, 0.18),
    (-0.19, 0.33),
    (-1.0, 1.0),
];

fn libero_spec() -> Result<HeadSpec, actionmap_core::Error> {
    let p = preset::LIBERO_OFT;
    let norm = STATS
        .iter()
        .map(|&(a, b)| AxisNorm::new(a, b))
        .collect::<Result<Vec<_>, _>>()?;
    HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G)
        .norm(norm)
        .trans_shape(p.trans)
        .rot_shape(p.rot)
        .sigma_trans(p.sigma)
        .sigma_rot(p.sigma)
        .chunk(8)
        .input_dim(256)
        .widths(256, 2, 128, 64)
        .build()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Demo {
    let spec = libero_spec()?;
    let mut rng = Rng::new(2026);

    // Weights: random, scaled by fan-in, written and read back through the file format.
    let mut params = vec![0.0f32; spec.param_count()?];
    for t in spec.tensors()? {
        let fan_in = if t.rank == 2 { t.shape[1] } else { 1 } as f32;
        for p in &mut params[t.offset..t.offset + t.len()] {
            *p = if t.rank == 2 {
                rng.normal() / fan_in.sqrt()
            } else {
                1.0
            };
        }
    }
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/demo/libero_head.amap");
    std::fs::create_dir_all(path.parent().ok_or("no parent")?)?;
    weights::write(&path, &spec, &params)?;
    let bytes = AlignedBytes::read(&path)?;
    let head = Head::from_bytes(&bytes)?;
    let s = head.spec();
    println!(
        "head: {} params ({:.1} MB) in {}, layout `{}`, grids {:?} + {:?}, chunk {}",
        s.param_count()?,
        bytes.len() as f64 / 1e6,
        path.display(),
        s.layout,
        s.trans_grid.shape(),
        s.rot_grid.map(|g| g.shape()),
        s.chunk()
    );

    // One forward pass over a chunk of features, then the default decoder on every slot.
    let features: Vec<f32> = (0..s.feature_len()).map(|_| rng.normal()).collect();
    let mut scratch = vec![0.0; s.scratch_len()];
    let (mut t, mut r, mut g) = (
        vec![0.0; s.chunk() * s.trans_bins()],
        vec![0.0; s.chunk() * s.rot_bins()],
        vec![0.0; s.chunk()],
    );
    let start = Instant::now();
    head.forward(
        &features,
        &mut scratch,
        LogitsMut {
            trans: &mut t,
            rot: &mut r,
            grip: &mut g,
        },
    )?;
    let forward_ms = start.elapsed().as_secs_f64() * 1e3;
    let mut top = Box::new(TopK::<1024, 4096>::new());
    let chunk = ChunkLogits::new(s, &t, &r, &g)?;
    let first = s.decode_action(&s.decoder, chunk.slot(0).ok_or("no slot")?, &mut top)?;
    println!(
        "forward pass (untrained weights), 8 slots: {forward_ms:.1} ms; slot 0 decodes to {:?}\n",
        first.as_slice()
    );

    // Every decoder on synthetic heatmaps around known actions: error in robot units.
    let cases = 100;
    let mut truth = Vec::new();
    let (mut tz, mut rz) = (
        vec![0.0; cases * s.trans_bins()],
        vec![0.0; cases * s.rot_bins()],
    );
    for c in 0..cases {
        let a: Vec<f32> = STATS.iter().map(|&(lo, hi)| rng.range(lo, hi)).collect();
        let u = s.normalize(&a)?;
        blob_logits(
            &s.trans_grid,
            [u[0], u[1], u[2]],
            0.1,
            0.5,
            &mut rng,
            &mut tz[c * s.trans_bins()..][..s.trans_bins()],
        )?;
        let rg = s.rot_grid.ok_or("no rotation grid")?;
        blob_logits(
            &rg,
            [u[3], u[4], u[5]],
            0.1,
            0.5,
            &mut rng,
            &mut rz[c * s.rot_bins()..][..s.rot_bins()],
        )?;
        truth.push(a);
    }
    println!("| decoder | trans MAE (robot units) | rot MAE (robot units) | median us / action |");
    println!("|---|---|---|---|");
    for d in ABLATION {
        let (mut et, mut er, mut times) = (0.0f64, 0.0f64, Vec::new());
        for (c, a) in truth.iter().enumerate() {
            let (tl, rl) = (
                &tz[c * s.trans_bins()..][..s.trans_bins()],
                &rz[c * s.rot_bins()..][..s.rot_bins()],
            );
            let start = Instant::now();
            let act = s.decode_action(
                &d,
                SlotLogits {
                    trans: tl,
                    rot: rl,
                    grip: &[1.0],
                },
                &mut top,
            )?;
            times.push(start.elapsed().as_secs_f64() * 1e6);
            let v = act.as_slice();
            et += (0..3).map(|i| f64::from((v[i] - a[i]).abs())).sum::<f64>() / 3.0;
            er += (3..6).map(|i| f64::from((v[i] - a[i]).abs())).sum::<f64>() / 3.0;
        }
        println!(
            "| `{d}` | {:.4} | {:.4} | {:.1} |",
            et / cases as f64,
            er / cases as f64,
            median(times)
        );
    }
    Ok(())
}
