#![allow(clippy::unwrap_used, clippy::indexing_slicing)]
//! The batched GEMM forward pass and the engine against the core's reference path: the same
//! logits to 1e-5 (relative to the logits' scale; the products add in another order), the same
//! decoded actions, and confidences within 1e-5 of the core's `slot_confidence` with the
//! engine's exponential (and within 1e-4 of the exact one).

use actionmap_core::math::Exp;
use actionmap_core::synth::Rng;
use actionmap_core::{
    ActionLayout, ChunkLogits, Decoder, Head, HeadKind, HeadSpec, InputMode, LogitsMut, TopK,
};
use actionmap_infer::engine::CONFIDENCE_EXP;
use actionmap_infer::gemm::{transpose_weights, Layout};
use actionmap_infer::{forward, Dispatch, Engine, Workspace};
use faer::Par;

fn specs() -> Vec<HeadSpec> {
    // Per-observation heads standardize their features here, so both input modes meet it.
    let heatmap = |input, layout, grip_bins| {
        let b = HeadSpec::builder(HeadKind::Heatmap, layout)
            .trans_shape([12, 10, 6])
            .chunk(4)
            .input(input)
            .input_dim(13)
            .widths(24, 2, 16, 8)
            .grip_bins(grip_bins)
            .input_norm(input == InputMode::PerObservation);
        if layout == ActionLayout::XYZ_RPY_G {
            b.rot_shape([6, 6, 6]).build().unwrap()
        } else {
            b.build().unwrap()
        }
    };
    vec![
        heatmap(InputMode::PerObservation, ActionLayout::XYZ_G, 1),
        heatmap(InputMode::PerSlot, ActionLayout::XYZ_RPY_G, 2),
        heatmap(InputMode::PerObservation, ActionLayout::XYZ_RPY_G, 1),
        HeadSpec::builder(HeadKind::Regression, ActionLayout::XYZ_RPY_G)
            .chunk(3)
            .input_dim(9)
            .widths(20, 1, 0, 0)
            .input_norm(true)
            .build()
            .unwrap(),
    ]
}

fn params(spec: &HeadSpec, rng: &mut Rng) -> Vec<f32> {
    (0..spec.param_count().unwrap())
        .map(|_| 0.3 * rng.normal())
        .collect()
}

fn features(n: usize, rng: &mut Rng) -> Vec<f32> {
    (0..n).map(|_| rng.normal()).collect()
}

/// The core's forward pass of one observation: its frame, or a regression head's output.
fn reference(head: &Head<'_>, f: &[f32]) -> Vec<f32> {
    let s = head.spec();
    let mut scratch = vec![0.0; s.scratch_len()];
    match s.kind {
        HeadKind::Heatmap => {
            let mut frame = vec![0.0; ChunkLogits::frame_len(s, s.chunk())];
            let out = LogitsMut::split_frame(s, &mut frame, s.chunk()).unwrap();
            head.forward(f, &mut scratch, out).unwrap();
            frame
        }
        HeadKind::Regression => {
            let mut out = vec![0.0; s.chunk() * s.layout.dim()];
            head.forward_regression(f, &mut scratch, &mut out).unwrap();
            out
        }
    }
}

fn assert_close(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    let scale = want.iter().fold(1.0f32, |m, x| m.max(x.abs()));
    for (i, (a, b)) in got.iter().zip(want).enumerate() {
        assert!(
            (a - b).abs() <= tol * scale,
            "{what}[{i}]: {a} vs {b} (scale {scale})"
        );
    }
}

#[test]
fn batched_forward_matches_the_core_forward_per_observation() {
    let mut rng = Rng::new(7);
    for spec in specs() {
        let p = params(&spec, &mut rng);
        let head = Head::new(spec.clone(), &p).unwrap();
        let mut pt = p.clone();
        transpose_weights(&spec.tensors().unwrap(), &mut pt);
        assert_ne!(pt, p, "some weight is transposed");
        let head_t = Head::new(spec.clone(), &pt).unwrap();
        let n = 5;
        let f = features(n * spec.feature_len(), &mut rng);
        let runs = [Par::Seq, Par::rayon(2)].into_iter().flat_map(|par| {
            [
                (Layout::Payload, &head, par),
                (Layout::Transposed, &head_t, par),
            ]
        });
        for (layout, weights, par) in runs {
            let mut ws = Workspace::default();
            forward(weights, layout, &f, n, &mut ws, par).unwrap();
            let (t, nt, nr, ng) = (
                spec.chunk(),
                spec.trans_bins(),
                spec.rot_bins(),
                spec.grip_bins(),
            );
            for (o, fo) in f.chunks_exact(spec.feature_len()).enumerate() {
                let want = reference(&head, fo);
                let got: Vec<f32> = match spec.kind {
                    HeadKind::Heatmap => {
                        let l = ws.logits(&head).unwrap();
                        let slots: Vec<_> =
                            (o * t..(o + 1) * t).map(|s| l.slot(s).unwrap()).collect();
                        let mut frame: Vec<f32> =
                            slots.iter().flat_map(|s| s.trans.to_vec()).collect();
                        frame.extend(slots.iter().flat_map(|s| s.rot.to_vec()));
                        frame.extend(slots.iter().flat_map(|s| s.grip.to_vec()));
                        assert_eq!(frame.len(), t * (nt + nr + ng));
                        frame
                    }
                    HeadKind::Regression => {
                        let d = spec.layout.dim();
                        ws.regression()[o * t * d..(o + 1) * t * d].to_vec()
                    }
                };
                assert_close(
                    &got,
                    &want,
                    1e-5,
                    &format!("{:?} {layout:?} observation {o}", spec.kind),
                );
            }
        }
    }
}

#[test]
fn engine_decodes_what_the_reference_path_decodes() {
    let mut rng = Rng::new(8);
    for spec in specs() {
        let p = params(&spec, &mut rng);
        let head = Head::new(spec.clone(), &p).unwrap();
        let n = 3;
        let f = features(n * spec.feature_len(), &mut rng);
        let decoders: Vec<Decoder> = match spec.kind {
            HeadKind::Heatmap => [
                "topk:10:1.0",
                "topk:3:0.5:fast",
                "mean:5",
                "argmax",
                "softargmax:0.3",
                "mode:64:0.3:1.0",
                "chain:64:0.3:0.2:1.0",
                "chain:16:0.3:0.2:1.0:carry",
            ]
            .iter()
            .map(|d| d.parse().unwrap())
            .collect(),
            HeadKind::Regression => vec![spec.decoder],
        };
        for d in decoders {
            let engine = Engine::new(spec.clone(), p.clone(), Some(d)).unwrap();
            let mut ws = Workspace::default();
            let out = engine.infer(&f, n, &mut ws).unwrap();
            assert_eq!(out.len(), n);
            let mut top = TopK::<1024, 4096>::new();
            for (inf, fo) in out.iter().zip(f.chunks_exact(spec.feature_len())) {
                let want = actionmap_host::reference::actions(&head, fo, &d).unwrap();
                assert_close(&inf.actions, &want, 1e-5, &format!("{d} actions"));
                if spec.kind != HeadKind::Heatmap {
                    assert!(inf.translation.is_empty());
                    continue;
                }
                let frame = reference(&head, fo);
                let chunk = ChunkLogits::from_frame(&spec, &frame, spec.chunk()).unwrap();
                for (t, slot) in chunk.iter().enumerate() {
                    for (exp, tol) in [(CONFIDENCE_EXP, 1e-5), (Exp::Exact, 1e-4)] {
                        let c = spec
                            .slot_confidence(&d.with_exp(exp), slot, &mut top)
                            .unwrap();
                        let got = inf.translation[t];
                        assert!(
                            (got.peak_mass - c.trans.peak_mass).abs() <= tol,
                            "{d} {exp:?}"
                        );
                        assert!((got.entropy - c.trans.entropy).abs() <= tol, "{d} {exp:?}");
                        if let Some(r) = c.rot {
                            assert!((inf.rotation[t].peak_mass - r.peak_mass).abs() <= tol);
                            assert!((inf.rotation[t].entropy - r.entropy).abs() <= tol);
                        }
                    }
                }
                assert_eq!(inf.p_close.len(), spec.chunk());
            }
            // Every kernel set this CPU has gives the very same inferences.
            for k in Dispatch::available() {
                let other = engine
                    .clone()
                    .with_kernels(k)
                    .infer(&f, n, &mut ws)
                    .unwrap();
                assert_eq!(other, out, "{d} with {k:?}");
            }
        }
    }
}

#[test]
fn bad_features_are_typed_errors() {
    let spec = specs().remove(0);
    let mut rng = Rng::new(9);
    let engine = Engine::new(spec.clone(), params(&spec, &mut rng), None).unwrap();
    let mut ws = Workspace::default();
    let mut f = features(2 * spec.feature_len(), &mut rng);
    assert_eq!(
        engine.infer(&f[1..], 2, &mut ws).unwrap_err(),
        actionmap_core::Error::Length {
            what: actionmap_core::error::What::Features,
            expected: 2 * spec.feature_len(),
            actual: 2 * spec.feature_len() - 1,
        }
    );
    let bad = spec.feature_len() + 3;
    f[bad] = f32::INFINITY;
    assert_eq!(
        engine.infer(&f, 2, &mut ws).unwrap_err(),
        actionmap_core::Error::NonFinite {
            what: actionmap_core::error::What::Features,
            index: bad,
        }
    );
}
