#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! End-to-end checks through the public API of `actionmap-core`: write a head file, parse it,
//! run the forward pass, decode every decoder of the ablation; and action -> target -> logits ->
//! decoded action round trips.

use actionmap_core::{
    format, loss, ActionLayout, Axis, AxisNorm, Decoder, Error, Grid3, Head, HeadKind, HeadSpec,
    InputMode, LogitsMut, SlotLogits, TopK, ABLATION,
};
use proptest::prelude::*;

/// A 7-D head with a small LIBERO-like layout: trans padded(0.2) 9x9x5, rot periodic 7^3.
fn spec7(input: InputMode) -> HeadSpec {
    HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G)
        .norm(
            [
                (-0.9, 0.9),
                (-0.8, 1.0),
                (-1.0, 0.7),
                (-0.1, 0.1),
                (-0.2, 0.15),
                (-0.3, 0.3),
                (-1.0, 1.0),
            ]
            .into_iter()
            .map(|(a, b)| AxisNorm::new(a, b).unwrap()),
        )
        .trans_shape([9, 9, 5])
        .rot_grid(Grid3::cube(Axis::new(-1.0, 1.0, 1).unwrap().periodic(true), [7, 7, 7]).unwrap())
        .sigma_rot(0.2)
        .chunk(3)
        .input(input)
        .input_dim(12)
        .widths(16, 2, 8, 6)
        .build()
        .unwrap()
}

/// MetaWorld's 4-D `xyz g` head with two gripper bins.
fn spec4() -> HeadSpec {
    HeadSpec::example()
        .unwrap()
        .into_builder()
        .grip_bins(2)
        .norm(
            [(-1.0, 1.0), (-0.5, 0.5), (0.0, 1.0), (-1.0, 1.0)]
                .into_iter()
                .map(|(a, b)| AxisNorm::new(a, b).unwrap()),
        )
        .decoder("mean:10".parse().unwrap())
        .build()
        .unwrap()
}

/// Deterministic pseudo-random parameters in [-0.5, 0.5) (SplitMix64).
fn params(n: usize, seed: u64) -> Vec<f32> {
    let mut x = seed;
    (0..n)
        .map(|_| {
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        })
        .collect()
}

/// The file's bytes at a 4-byte aligned address (the payload is borrowed as `&[f32]`).
struct Aligned {
    buf: Vec<u8>,
    start: usize,
    len: usize,
}

impl Aligned {
    fn new(data: &[u8]) -> Self {
        let mut buf = vec![0u8; data.len() + 4];
        let start = (4 - buf.as_ptr() as usize % 4) % 4;
        buf[start..start + data.len()].copy_from_slice(data);
        Aligned {
            buf,
            start,
            len: data.len(),
        }
    }

    fn bytes(&self) -> &[u8] {
        &self.buf[self.start..self.start + self.len]
    }
}

fn write_file(spec: &HeadSpec, params: &[f32]) -> Vec<u8> {
    let mut bytes = vec![0u8; format::encoded_len(spec).unwrap()];
    let n = format::encode_into(spec, params, &mut bytes).unwrap();
    assert_eq!(n, bytes.len());
    // The streaming writer produces the same bytes.
    let mut streamed = format::prelude(spec, params).unwrap().as_bytes().to_vec();
    streamed.extend_from_slice(format::payload_bytes(params));
    assert_eq!(streamed, bytes);
    bytes
}

struct Logits {
    trans: Vec<f32>,
    rot: Vec<f32>,
    grip: Vec<f32>,
}

fn forward(head: &Head<'_>, features: &[f32]) -> Logits {
    let s = head.spec();
    let mut scratch = vec![0.0; s.scratch_len()];
    let mut l = Logits {
        trans: vec![0.0; s.chunk() * s.trans_bins()],
        rot: vec![0.0; s.chunk() * s.rot_bins()],
        grip: vec![0.0; s.chunk() * s.grip_bins()],
    };
    head.forward(
        features,
        &mut scratch,
        LogitsMut {
            trans: &mut l.trans,
            rot: &mut l.rot,
            grip: &mut l.grip,
        },
    )
    .unwrap();
    l
}

/// Robot-unit range of one action dimension of a grid axis (denormalized ends).
fn robot_range(n: &AxisNorm, axis: &Axis) -> (f32, f32) {
    (n.denormalize(axis.lo()), n.denormalize(axis.hi()))
}

fn end_to_end(spec: &HeadSpec, seed: u64) {
    let p = params(spec.param_count().unwrap(), seed);
    let bytes = write_file(spec, &p);
    let file = Aligned::new(&bytes);
    let head = Head::from_bytes(file.bytes()).unwrap();
    assert_eq!(head.spec(), spec);
    assert_eq!(head.params(), &p[..]);
    let features: Vec<f32> = params(spec.feature_len(), seed ^ 0xF00D)
        .iter()
        .map(|v| 4.0 * v)
        .collect();
    let l = forward(&head, &features);
    // The in-memory head computes the same logits bit for bit.
    let mem = Head::new(spec.clone(), &p).unwrap();
    let l2 = forward(&mem, &features);
    assert_eq!((&l.trans, &l.rot, &l.grip), (&l2.trans, &l2.rot, &l2.grip));
    assert!(l
        .trans
        .iter()
        .chain(&l.rot)
        .chain(&l.grip)
        .all(|v| v.is_finite()));

    let (nt, nr, ng) = (spec.trans_bins(), spec.rot_bins(), spec.grip_bins());
    let mut scratch: TopK = TopK::new();
    for t in 0..spec.chunk() {
        let (tz, rz, gz) = (
            &l.trans[t * nt..(t + 1) * nt],
            &l.rot[t * nr..(t + 1) * nr],
            &l.grip[t * ng..(t + 1) * ng],
        );
        let mut seen = Vec::new();
        for d in ABLATION {
            let a = spec
                .decode_action(
                    &d,
                    SlotLogits {
                        trans: tz,
                        rot: rz,
                        grip: gz,
                    },
                    &mut scratch,
                )
                .unwrap();
            let v = a.as_slice();
            assert_eq!(v.len(), spec.layout.dim());
            assert!(v.iter().all(|x| x.is_finite()), "{d}: {v:?}");
            // Translation inside the (denormalized) grid.
            for (k, &dim) in spec.layout.trans().iter().enumerate() {
                let (lo, hi) = robot_range(&spec.norm[dim], &spec.trans_grid.axes()[k]);
                assert!(v[dim] >= lo - 1e-5 && v[dim] <= hi + 1e-5, "{d}: {v:?}");
            }
            if let (Some(dims), Some(g)) = (spec.layout.rot(), spec.rot_grid) {
                for (k, &dim) in dims.iter().enumerate() {
                    let (lo, hi) = robot_range(&spec.norm[dim], &g.axes()[k]);
                    assert!(v[dim] >= lo - 1e-5 && v[dim] <= hi + 1e-5, "{d}: {v:?}");
                }
            }
            // The gripper value is one of the two commands, and agrees with its readout.
            let gi = spec.layout.grip().unwrap();
            let g = a.gripper.unwrap();
            assert_eq!(v[gi], if g.closed { 1.0 } else { -1.0 });
            assert_eq!(g, spec.gripper.read(gz).unwrap());
            // Argmax is exactly the center of the largest logit, denormalized.
            if d == Decoder::Argmax {
                let i = actionmap_core::topk::argmax(tz).unwrap();
                let c = spec.trans_grid.center(i).unwrap();
                for (k, &dim) in spec.layout.trans().iter().enumerate() {
                    assert_eq!(v[dim], spec.norm[dim].denormalize(c[k]));
                }
            }
            // The decoder's confidence is well formed too.
            let c = d.confidence(&spec.trans_grid, tz, &mut scratch).unwrap();
            assert!((0.0..=1.0).contains(&c.entropy) && (0.0..=1.0).contains(&c.peak_mass));
            seen.push(v.to_vec());
        }
        // The head's own decoder is one of the ablation's.
        let own = spec
            .decode_action(
                &spec.decoder,
                SlotLogits {
                    trans: tz,
                    rot: rz,
                    grip: gz,
                },
                &mut scratch,
            )
            .unwrap();
        assert!(seen.iter().any(|v| v[..] == *own.as_slice()));
        // The decoders disagree somewhere (they are not all the same function).
        assert!(seen.iter().any(|v| v != &seen[0]));
    }
}

#[test]
fn file_forward_decode_every_ablation_decoder_7d() {
    end_to_end(&spec7(InputMode::PerSlot), 1);
    end_to_end(&spec7(InputMode::PerObservation), 2);
}

#[test]
fn file_forward_decode_every_ablation_decoder_4d() {
    end_to_end(&spec4(), 3);
    end_to_end(&HeadSpec::example().unwrap(), 4);
}

#[test]
fn corrupted_or_misaligned_files_are_refused() {
    let spec = spec7(InputMode::PerSlot);
    let p = params(spec.param_count().unwrap(), 9);
    let bytes = write_file(&spec, &p);
    let aligned = Aligned::new(&bytes);
    assert!(Head::from_bytes(aligned.bytes()).is_ok());
    let mut bad = bytes.clone();
    let mid = bad.len() / 2;
    bad[mid] ^= 0x80;
    assert!(matches!(
        Head::from_bytes(Aligned::new(&bad).bytes()),
        Err(Error::Checksum { .. })
    ));
    assert!(matches!(
        Head::from_bytes(Aligned::new(&bytes[..bytes.len() - 4]).bytes()),
        Err(Error::Truncated { .. })
    ));
    let mut shifted = vec![0u8; bytes.len() + 8];
    let base = shifted.as_ptr() as usize;
    let start = (4 - base % 4) % 4 + 2;
    shifted[start..start + bytes.len()].copy_from_slice(&bytes);
    assert_eq!(
        Head::from_bytes(&shifted[start..start + bytes.len()]).map(|_| ()),
        Err(Error::Misaligned)
    );
}

/// Action -> normalize -> target -> logits ln q -> decode -> robot units.
fn decode_own_target(spec: &HeadSpec, action: &[f32], d: &Decoder) -> Vec<f32> {
    let t = spec.target(action).unwrap();
    let mut tz = vec![0.0f32; spec.trans_bins()];
    t.trans.fill(&mut tz).unwrap();
    let mut rz = vec![0.0f32; spec.rot_bins()];
    if let Some(r) = &t.rot {
        r.fill(&mut rz).unwrap();
    }
    // ln q, floored so that underflowed bins stay finite.
    for v in tz.iter_mut().chain(rz.iter_mut()) {
        *v = v.max(1e-30).ln();
    }
    let grip: Vec<f32> = match (t.grip, spec.grip_bins()) {
        (Some(c), 1) => vec![if c { 3.0 } else { -3.0 }],
        (Some(c), 2) => {
            if c {
                vec![0.0, 3.0]
            } else {
                vec![3.0, 0.0]
            }
        }
        _ => vec![],
    };
    // At z = ln q the loss is the target's entropy and its gradient vanishes.
    let ce = loss::soft_cross_entropy(&tz, &t.trans).unwrap();
    assert!(
        (ce - t.trans.entropy()).abs() < 1e-3,
        "{ce} vs {}",
        t.trans.entropy()
    );
    let mut scratch: TopK = TopK::new();
    spec.decode_action(
        d,
        SlotLogits {
            trans: &tz,
            rot: &rz,
            grip: &grip,
        },
        &mut scratch,
    )
    .unwrap()
    .as_slice()
    .to_vec()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn actions_survive_target_and_decode(
        u in prop::collection::vec(-0.95f32..0.95, 7),
        g in prop::sample::select(vec![-1.0f32, 0.0, 0.6, 1.0]),
    ) {
        for spec in [spec7(InputMode::PerSlot), spec4()] {
            let dim = spec.layout.dim();
            let grip = spec.layout.grip().unwrap();
            // A robot action inside the stats' range.
            let action: Vec<f32> = (0..dim)
                .map(|i| if i == grip { g } else { spec.norm[i].denormalize(u[i]) })
                .collect();
            let trans_step = spec.trans_grid.axes().map(|a| a.step());
            for d in [Decoder::Argmax, Decoder::default(), "softargmax:0.1".parse().unwrap(), Decoder::Mean { k: 1 }] {
                let back = decode_own_target(&spec, &action, &d);
                for (k, &dim_k) in spec.layout.trans().iter().enumerate() {
                    let n = &spec.norm[dim_k];
                    let err = (n.normalize(back[dim_k]) - n.normalize(action[dim_k])).abs();
                    prop_assert!(err <= 0.5 * trans_step[k] + 1e-4, "{d}: dim {dim_k}: {action:?} -> {back:?}");
                }
                if let (Some(dims), Some(rg)) = (spec.layout.rot(), spec.rot_grid) {
                    for (k, &dim_k) in dims.iter().enumerate() {
                        let n = &spec.norm[dim_k];
                        let a = n.normalize(action[dim_k]);
                        let b = n.normalize(back[dim_k]);
                        let e = (a - b).abs() % 2.0;
                        let err = e.min(2.0 - e);
                        prop_assert!(err <= 0.5 * rg.axes()[k].step() + 1e-4, "{d}: dim {dim_k}: {action:?} -> {back:?}");
                    }
                }
                prop_assert_eq!(back[grip], if g > 0.0 { 1.0 } else { -1.0 });
            }
        }
    }
}
