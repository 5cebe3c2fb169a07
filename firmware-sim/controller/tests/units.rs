#![allow(clippy::unwrap_used, clippy::indexing_slicing, clippy::panic)]
//! The controller's split decode against the one-shot core calls it replaces: a frame decoded
//! unit by unit, at any unit size, gives the steps of `Head::forward`, `HeadSpec::decode_chunk`
//! and the one-shot confidence, bit for bit.

use actionmap_controller::job::{confidence_decoder, Ctx, Job, Progress, UnitKind};
use actionmap_controller::{work_len, Chunk, Frame, Payload, Step, UnitSize};
use actionmap_core::kernels::Portable;
use actionmap_core::{
    synth, ActionLayout, AxisNorm, ChunkLogits, ChunkModes, Decoder, Head, HeadKind, HeadSpec,
    LogitsMut, TopK,
};

/// `xyz rpy g`, a 12x10x8 translation and 6x6x6 rotation grid, 3 slots.
fn spec(input: actionmap_core::InputMode) -> HeadSpec {
    HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G)
        .norm(
            [AxisNorm::new(-0.1, 0.1).unwrap(); 6]
                .into_iter()
                .chain([AxisNorm::IDENTITY]),
        )
        .trans_shape([12, 10, 8])
        .rot_shape([6, 6, 6])
        .chunk(3)
        .input(input)
        .input_dim(24)
        .widths(40, 2, 24, 16)
        .build()
        .unwrap()
}

/// The reference: the chunk's logits by `Head::forward` (or as given), decoded in one go,
/// each step's confidence the smaller branch peak mass of the one-shot confidence.
fn reference(spec: &HeadSpec, decoder: &Decoder, logits: &[f32]) -> Vec<Step> {
    let mut topk = TopK::<16, 256>::new();
    let chunk = ChunkLogits::from_frame(spec, logits, spec.chunk()).unwrap();
    let mut actions = vec![actionmap_core::Action::default(); spec.chunk()];
    let actions = spec
        .decode_chunk(decoder, &chunk, None, &mut topk, &mut actions)
        .unwrap();
    let conf = confidence_decoder(decoder);
    chunk
        .iter()
        .zip(actions)
        .map(|(slot, a)| {
            let mut peak = conf
                .confidence(&spec.trans_grid, slot.trans, &mut topk)
                .unwrap()
                .peak_mass;
            if let Some(g) = &spec.rot_grid {
                peak = peak.min(conf.confidence(g, slot.rot, &mut topk).unwrap().peak_mass);
            }
            Step::from_action(&spec.layout, a, peak)
        })
        .collect()
}

/// Decodes `frame` unit by unit; returns the chunk and how many units of each kind it took.
fn split(
    spec: &HeadSpec,
    head: Option<&Head<'_>>,
    decoder: &Decoder,
    unit: UnitSize,
    frame: Frame<'_>,
) -> (Chunk, [usize; 4]) {
    let mut topk = TopK::<16, 256>::new();
    let mut work = vec![0.0f32; work_len(spec, head.is_some())];
    let mut modes = ChunkModes::new();
    let confidence = confidence_decoder(decoder);
    let mut job = Job::new(frame, spec, head.is_some()).unwrap();
    let mut counts = [0usize; 4];
    loop {
        counts[job.next_kind() as usize] += 1;
        let mut ctx = Ctx {
            spec,
            head,
            decoder,
            confidence: &confidence,
            topk: &mut topk,
            unit,
            work: &mut work,
            modes: &mut modes,
            anchor: None,
            kernels: &Portable,
        };
        match job.unit(&mut ctx) {
            Progress::Pending => {}
            Progress::Done(c) => return (c, counts),
            Progress::Failed(r) => panic!("{r:?}"),
        }
    }
}

const DECODERS: [&str; 6] = [
    "topk:10:1.0",
    "topk:16:0.5",
    "mean:5",
    "argmax",
    "mode:16:0.3:1.0",
    "chain:16:0.3:0.2:1.0",
];

fn sizes() -> [UnitSize; 3] {
    let u = |forward_macs, decode_bins, confidence_bins| UnitSize {
        forward_macs,
        decode_bins,
        confidence_bins,
    };
    [
        u(1, 1, 1),
        UnitSize::default(),
        u(u32::MAX, u32::MAX, u32::MAX),
    ]
}

#[test]
fn features_frames_decode_unit_by_unit_as_in_one_go() {
    for input in [
        actionmap_core::InputMode::PerSlot,
        actionmap_core::InputMode::PerObservation,
    ] {
        let s = spec(input);
        let mut rng = synth::Rng::new(11);
        let params: Vec<f32> = (0..s.param_count().unwrap())
            .map(|_| 0.2 * rng.normal())
            .collect();
        let head = Head::new(s.clone(), &params).unwrap();
        let features: Vec<f32> = (0..s.feature_len()).map(|_| rng.normal()).collect();
        let mut logits = vec![0.0f32; ChunkLogits::frame_len(&s, s.chunk())];
        let mut scratch = vec![0.0f32; s.scratch_len()];
        head.forward(
            &features,
            &mut scratch,
            LogitsMut::split_frame(&s, &mut logits, s.chunk()).unwrap(),
        )
        .unwrap();
        for d in DECODERS {
            let d: Decoder = d.parse().unwrap();
            let want = reference(&s, &d, &logits);
            for (i, unit) in sizes().into_iter().enumerate() {
                let mut data = features.clone();
                let frame = Frame {
                    seq: 1,
                    obs_tick: 0,
                    payload: Payload::Features,
                    data: &mut data,
                };
                let (chunk, counts) = split(&s, Some(&head), &d, unit, frame);
                assert_eq!(
                    chunk.steps.as_slice(),
                    &want[..],
                    "{d} {input:?} unit {unit:?}"
                );
                let forward = counts[UnitKind::Forward as usize];
                // One row per unit: every row of every layer is a unit of its own.
                if i == 0 {
                    assert!(
                        forward > 3 * (40 + 2 * 40 + 24 + 960 + 16 + 216),
                        "{forward}"
                    );
                }
                assert_eq!(
                    counts[UnitKind::Chain as usize],
                    usize::from(matches!(d, Decoder::Chain(_)))
                );
            }
        }
    }
}

#[test]
fn logits_frames_decode_unit_by_unit_as_in_one_go() {
    let s = spec(actionmap_core::InputMode::PerSlot);
    let mut rng = synth::Rng::new(4);
    let mut logits = vec![0.0f32; ChunkLogits::frame_len(&s, s.chunk())];
    for v in logits.iter_mut() {
        *v = 2.0 * rng.normal();
    }
    for d in DECODERS {
        let d: Decoder = d.parse().unwrap();
        let want = reference(&s, &d, &logits);
        for unit in sizes() {
            let mut data = logits.clone();
            let frame = Frame {
                seq: 1,
                obs_tick: 0,
                payload: Payload::Logits,
                data: &mut data,
            };
            let (chunk, counts) = split(&s, None, &d, unit, frame);
            assert_eq!(chunk.steps.as_slice(), &want[..], "{d} unit {unit:?}");
            assert_eq!(counts[UnitKind::Forward as usize], 0);
            assert!(counts[UnitKind::Decode as usize] >= 3 * 2 * 3, "{counts:?}");
        }
    }
}
