//! Decode benchmark at the LIBERO grid (48x48x24 translation, 24^3 rotation, one gripper logit).
//!
//! Groups (Criterion writes `target/criterion/GROUP/CASE/new/estimates.json`):
//! - `decode_action/CASE`: one 7-D action with `HeadSpec::decode_action` and the default
//!   decoder `topk:10:1.0`, for the orderings `random`, `ascending`, `descending`, `equal`;
//! - `decode_chunk8/CASE`: the whole 8-slot chunk, same orderings;
//! - `multimodal_chunk8/{topk64,mode,chain}-CASE`: the 8-slot chunk with `topk:64:1.0`, the
//!   mode-seeking `mode:64:0.3:1.0` and the chain `chain:64:0.3:0.2:1.0`
//!   (`HeadSpec::decode_chunk`), same orderings;
//! - `softargmax/exact` and `softargmax/fast`: full-grid `softargmax:1.0` on one random
//!   translation heatmap with `libm::expf` and `math::exp_fast`;
//! - `confidence/exact` and `confidence/fast`: `Decoder::confidence` of `topk:10:1.0` (and its
//!   `:fast` form, the controller's) on the same heatmap, the full-grid pass a control loop
//!   budgets for, beside `confidence/decode`, the decode of that heatmap.
//!
//! The logits come from `common/logits.rs`, shared with `examples/bench_logits.rs`, which writes
//! them for the numpy comparison. Run everything with `bash bench/decode.sh`.

use std::hint::black_box;
use std::time::Duration;

use actionmap_core::{Decoder, HeadSpec, SlotLogits, TopK};
use criterion::{criterion_group, criterion_main, Criterion};

#[allow(dead_code)]
mod common {
    #[path = "logits.rs"]
    pub mod logits;
}

use common::logits::{self, Case, Ordering, CHUNK};

fn spec() -> HeadSpec {
    logits::libero_spec().unwrap_or_else(|e| {
        eprintln!("benchmark head spec: {e}");
        std::process::exit(2)
    })
}

fn decoder(spec: &str) -> Decoder {
    spec.parse().unwrap_or_else(|e| {
        eprintln!("bad decoder {spec}: {e}");
        std::process::exit(2)
    })
}

fn decode_chunk(
    spec: &HeadSpec,
    case: &Case,
    slots: usize,
    scratch: &mut TopK,
) -> actionmap_core::Result<f32> {
    let mut acc = 0.0;
    for s in 0..slots {
        let (t, r, g) = case.slot(s);
        let a = spec.decode_action(
            &spec.decoder,
            SlotLogits {
                trans: t,
                rot: r,
                grip: g,
            },
            scratch,
        )?;
        acc += a.as_slice().iter().sum::<f32>();
    }
    Ok(acc)
}

fn bench_actions(c: &mut Criterion) {
    let spec = spec();
    let mut scratch: TopK = TopK::new();
    let cases: Vec<Case> = Ordering::ALL.iter().map(|&o| Case::new(o)).collect();
    for case in &cases {
        if let Err(e) = decode_chunk(&spec, case, CHUNK, &mut scratch) {
            eprintln!("decoding the benchmark logits failed: {e}");
            std::process::exit(2);
        }
    }
    for (group, slots) in [("decode_action", 1), ("decode_chunk8", CHUNK)] {
        let mut g = c.benchmark_group(group);
        for (case, ordering) in cases.iter().zip(Ordering::ALL) {
            g.bench_function(ordering.name(), |b| {
                b.iter(|| {
                    decode_chunk(
                        black_box(&spec),
                        black_box(case),
                        slots,
                        black_box(&mut scratch),
                    )
                })
            });
        }
        g.finish();
    }
}

/// The mode-seeking and chain decoders on the same chunks, beside `topk:64:1.0`, which selects
/// as many bins: `multimodal_chunk8/DECODER-CASE`.
fn bench_multimodal(c: &mut Criterion) {
    let spec = spec();
    let mut scratch: TopK = TopK::new();
    let cases: Vec<Case> = Ordering::ALL.iter().map(|&o| Case::new(o)).collect();
    let mut out = [actionmap_core::Action::default(); CHUNK];
    let mut g = c.benchmark_group("multimodal_chunk8");
    for (name, d) in [
        ("topk64", "topk:64:1.0"),
        ("mode", "mode:64:0.3:1.0"),
        ("chain", "chain:64:0.3:0.2:1.0"),
    ] {
        let d = decoder(d);
        for (case, ordering) in cases.iter().zip(Ordering::ALL) {
            let chunk = actionmap_core::ChunkLogits::new(&spec, &case.trans, &case.rot, &case.grip)
                .unwrap_or_else(|e| {
                    eprintln!("benchmark chunk: {e}");
                    std::process::exit(2)
                });
            if let Err(e) = spec.decode_chunk(&d, &chunk, None, &mut scratch, &mut out) {
                eprintln!("decoding the benchmark logits with {d} failed: {e}");
                std::process::exit(2);
            }
            g.bench_function(format!("{name}-{}", ordering.name()), |b| {
                b.iter(|| {
                    spec.decode_chunk(
                        black_box(&d),
                        black_box(&chunk),
                        None,
                        black_box(&mut scratch),
                        &mut out,
                    )
                    .map(|a| a.len())
                })
            });
        }
    }
    g.finish();
}

fn bench_fast_exp(c: &mut Criterion) {
    let spec = spec();
    let mut scratch: TopK = TopK::new();
    let case = Case::new(Ordering::Random);
    let (z, _, _) = case.slot(0);
    let mut g = c.benchmark_group("softargmax");
    for (name, d) in [("exact", "softargmax:1.0"), ("fast", "softargmax:1.0:fast")] {
        let d = decoder(d);
        g.bench_function(name, |b| {
            b.iter(|| d.decode(black_box(&spec.trans_grid), black_box(z), &mut scratch))
        });
    }
    g.finish();
}

fn bench_confidence(c: &mut Criterion) {
    let spec = spec();
    let mut scratch: TopK = TopK::new();
    let case = Case::new(Ordering::Random);
    let (z, _, _) = case.slot(0);
    let mut g = c.benchmark_group("confidence");
    g.bench_function("decode", |b| {
        b.iter(|| {
            spec.decoder
                .decode(black_box(&spec.trans_grid), black_box(z), &mut scratch)
        })
    });
    for (name, d) in [("exact", "topk:10:1.0"), ("fast", "topk:10:1.0:fast")] {
        let d = decoder(d);
        g.bench_function(name, |b| {
            b.iter(|| d.confidence(black_box(&spec.trans_grid), black_box(z), &mut scratch))
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(2))
        .sample_size(60);
    targets = bench_actions, bench_multimodal, bench_fast_exp, bench_confidence
}
criterion_main!(benches);
