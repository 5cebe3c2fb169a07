//! Decode benchmark at the LIBERO grid (48x48x24 translation, 24^3 rotation, one gripper logit).
//!
//! Groups (Criterion writes `target/criterion/GROUP/CASE/new/estimates.json`):
//! - `decode_action/CASE`: one 7-D action with `HeadSpec::decode_action_with` on the kernels
//!   this CPU dispatches to (the host path: server, `trainer predict`), default decoder
//!   `topk:10:1.0`, for the orderings `random`, `ascending`, `descending`, `equal`, `noise`;
//! - `decode_chunk8/CASE`: the whole 8-slot chunk, same orderings;
//! - `multimodal_chunk8/{topk64,mode,chain}-CASE`: the 8-slot chunk with `topk:64:1.0`, the
//!   mode-seeking `mode:64:0.3:1.0` and the chain `chain:64:0.3:0.2:1.0`
//!   (`HeadSpec::decode_chunk`), same orderings;
//! - `portable_action/CASE`, `portable_chunk8/CASE`: the same on the core's portable kernels
//!   (what `HeadSpec::decode_action` runs everywhere, the MCU's path);
//! - `read_once/action`, `read_once/chunk8`: the dispatched chunk-maxima pass alone over the
//!   same logits, every logit read once and compared once: the floor a decode can approach;
//! - `decode_confidence/action`: one action and its confidence (`HeadSpec::decode_slot`, the
//!   server's per-slot work) on the random logits;
//! - `softargmax/exact` and `softargmax/fast`: full-grid `softargmax:1.0` on one random
//!   translation heatmap with `libm::expf` and `math::exp_fast`;
//! - `confidence/exact` and `confidence/fast`: `Decoder::confidence` of `topk:10:1.0` (and its
//!   `:fast` form, the controller's) on the same heatmap, beside `confidence/decode`.
//!
//! The logits come from `common/logits.rs`, shared with `examples/bench_logits.rs`, which writes
//! them for the numpy and PyTorch comparisons. Run everything with `bash bench/decode.sh`.

use std::hint::black_box;
use std::time::Duration;

use actionmap_core::kernels::{Kernels, Portable};
use actionmap_core::math::Exp;
use actionmap_core::{Decoder, HeadSpec, SlotLogits, TopK};
use actionmap_infer::Dispatch;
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

fn slot(case: &Case, s: usize) -> SlotLogits<'_> {
    let (trans, rot, grip) = case.slot(s);
    SlotLogits { trans, rot, grip }
}

fn decode_chunk(
    spec: &HeadSpec,
    case: &Case,
    slots: usize,
    scratch: &mut TopK,
    kernels: &impl Kernels,
) -> actionmap_core::Result<f32> {
    let mut acc = 0.0;
    for s in 0..slots {
        let a = spec.decode_action_with(&spec.decoder, slot(case, s), scratch, kernels)?;
        acc += a.as_slice().iter().sum::<f32>();
    }
    Ok(acc)
}

/// The chunk-maxima pass alone over every logit of `slots` slots.
fn read_once(case: &Case, slots: usize, kernels: &impl Kernels, maxima: &mut [f32]) -> bool {
    (0..slots).all(|s| {
        let (t, r, _) = case.slot(s);
        kernels.chunk_maxima(t, 256, maxima) & kernels.chunk_maxima(r, 256, maxima)
    })
}

fn bench_actions(c: &mut Criterion) {
    let spec = spec();
    let mut scratch: TopK = TopK::new();
    let cases: Vec<Case> = Ordering::ALL.iter().map(|&o| Case::new(o)).collect();
    let dispatch = Dispatch::detect();
    eprintln!("dispatched kernels: {}", dispatch.name());
    for case in &cases {
        if let Err(e) = decode_chunk(&spec, case, CHUNK, &mut scratch, &dispatch) {
            eprintln!("decoding the benchmark logits failed: {e}");
            std::process::exit(2);
        }
    }
    let groups = [
        ("decode_action", 1, true),
        ("decode_chunk8", CHUNK, true),
        ("portable_action", 1, false),
        ("portable_chunk8", CHUNK, false),
    ];
    for (group, slots, dispatched) in groups {
        let mut g = c.benchmark_group(group);
        for (case, ordering) in cases.iter().zip(Ordering::ALL) {
            g.bench_function(ordering.name(), |b| {
                b.iter(|| {
                    let (spec, case, top) = (black_box(&spec), black_box(case), &mut scratch);
                    if dispatched {
                        decode_chunk(spec, case, slots, top, &dispatch)
                    } else {
                        decode_chunk(spec, case, slots, top, &Portable)
                    }
                })
            });
        }
        g.finish();
    }
    let random = Case::new(Ordering::Random);
    let mut maxima = vec![0.0f32; logits::TRANS_BINS / 256];
    let mut g = c.benchmark_group("read_once");
    for (name, slots) in [("action", 1), ("chunk8", CHUNK)] {
        g.bench_function(name, |b| {
            b.iter(|| read_once(black_box(&random), slots, &dispatch, &mut maxima))
        });
    }
    g.finish();
    let mut g = c.benchmark_group("decode_confidence");
    g.bench_function("action", |b| {
        b.iter(|| {
            spec.decode_slot(
                &spec.decoder,
                Exp::Fast,
                slot(black_box(&random), 0),
                &mut scratch,
                &dispatch,
            )
        })
    });
    g.finish();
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
