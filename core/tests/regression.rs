#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of the L1 regression head, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::error::What;
use actionmap_core::format::{self, PREAMBLE};
use actionmap_core::spec::{HeadKind, Kind, Param};
use actionmap_core::{
    Axis, AxisNorm, Error, Grid3, GripperMap, Head, HeadSpec, InputMode, LogitsMut,
};
use common::*;

/// The tiny regression head (OpenVLA-OFT's L1 head): xyz g, T = 2, in 3, hidden 3, 2 blocks, no
/// gripper logits (the gripper is regressed raw), quantile stats on x, y, z. 76 parameters with
/// per-slot input, 82 with per-observation input.
fn tiny_reg_spec(input: InputMode) -> HeadSpec {
    tiny_builder(input)
        .kind(HeadKind::Regression)
        .widths(3, 2, 0, 0)
        .norm([
            AxisNorm::new(-0.5, 1.5).unwrap(),
            AxisNorm::new(-1.0, 1.0).unwrap(),
            AxisNorm::new(0.0, 2.0).unwrap(),
            AxisNorm::IDENTITY,
        ])
        .build()
        .unwrap()
}

/// Hand-written reference forward of one slot of a regression head, in f64: reads the
/// parameters in OFT's order written out here (`layer_norm1`, `fc1`, blocks, `layer_norm2`,
/// `fc2`), not through `HeadSpec::tensors`. Returns the normalized action.
fn ref_forward_regression(s: &HeadSpec, params: &[f32], features: &[f32], t: usize) -> Vec<f64> {
    let p: Vec<f64> = params.iter().map(|&v| f64::from(v)).collect();
    let mut at = 0;
    let mut take = |n: usize| {
        let v = p[at..at + n].to_vec();
        at += n;
        v
    };
    let (h, d, dim) = (s.in_dim as usize, s.hidden as usize, s.layout.dim());
    let embed = if s.input == InputMode::PerObservation {
        take(s.chunk() * h)
    } else {
        vec![]
    };
    let (ln1_w, ln1_b) = (take(h), take(h));
    let (fc1_w, fc1_b) = (take(d * h), take(d));
    let blocks: Vec<_> = (0..s.blocks)
        .map(|_| (take(d), take(d), take(d * d), take(d)))
        .collect();
    let (ln2_w, ln2_b) = (take(d), take(d));
    let (fc2_w, fc2_b) = (take(dim * d), take(dim));
    assert_eq!(at, p.len(), "reference read every parameter");
    let f: Vec<f64> = features.iter().map(|&v| f64::from(v)).collect();
    let x: Vec<f64> = match s.input {
        InputMode::PerSlot => f[t * h..(t + 1) * h].to_vec(),
        InputMode::PerObservation => (0..h).map(|i| f[i] + embed[t * h + i]).collect(),
    };
    let mut a = ref_linear(&fc1_w, &fc1_b, &ref_ln(&x, &ln1_w, &ln1_b), true);
    for (g, b, w, bb) in &blocks {
        let y = ref_linear(w, bb, &ref_ln(&a, g, b), true);
        a = a.iter().zip(&y).map(|(a, y)| a + y).collect();
    }
    ref_linear(&fc2_w, &fc2_b, &ref_ln(&a, &ln2_w, &ln2_b), false)
}

/// tiny_params, with slot embeddings that differ in shape (LayerNorm removes tiny_params'
/// constant difference between rows).
fn tiny_reg_params(s: &HeadSpec) -> Vec<f32> {
    let mut params = tiny_params(s.param_count().unwrap());
    if s.input == InputMode::PerObservation {
        let n = s.chunk() * s.in_dim as usize;
        for (i, p) in params[..n].iter_mut().enumerate() {
            *p = (1.3 * i as f32).sin();
        }
    }
    params
}

fn run_regression(head: &Head<'_>, features: &[f32]) -> Vec<f32> {
    let s = head.spec();
    let mut scratch = vec![0.0; s.scratch_len()];
    let mut out = vec![0.0; s.chunk() * s.layout.dim()];
    head.forward_regression(features, &mut scratch, &mut out)
        .unwrap();
    out
}

#[test]
fn regression_tensors_have_oft_names_shapes_and_offsets() {
    // example() as a regression head: in 8, hidden 16, 2 blocks, D = 4.
    let mut spec = HeadSpec::example().unwrap();
    spec.kind = HeadKind::Regression;
    spec.grip_bins = 0;
    spec.validate().unwrap();
    let t = spec.tensors().unwrap();
    let expected: [(&str, &[usize]); 16] = [
        ("model.layer_norm1.weight", &[8]),
        ("model.layer_norm1.bias", &[8]),
        ("model.fc1.weight", &[16, 8]),
        ("model.fc1.bias", &[16]),
        ("model.mlp_resnet_blocks.0.ffn.0.weight", &[16]),
        ("model.mlp_resnet_blocks.0.ffn.0.bias", &[16]),
        ("model.mlp_resnet_blocks.0.ffn.1.weight", &[16, 16]),
        ("model.mlp_resnet_blocks.0.ffn.1.bias", &[16]),
        ("model.mlp_resnet_blocks.1.ffn.0.weight", &[16]),
        ("model.mlp_resnet_blocks.1.ffn.0.bias", &[16]),
        ("model.mlp_resnet_blocks.1.ffn.1.weight", &[16, 16]),
        ("model.mlp_resnet_blocks.1.ffn.1.bias", &[16]),
        ("model.layer_norm2.weight", &[16]),
        ("model.layer_norm2.bias", &[16]),
        ("model.fc2.weight", &[4, 16]),
        ("model.fc2.bias", &[4]),
    ];
    // Offsets by hand: the trunk's are the heatmap head's (0 .. 752), then 768, 784, 800, 864;
    // total 868.
    let offsets = [
        0, 8, 16, 144, 160, 176, 192, 448, 464, 480, 496, 752, 768, 784, 800, 864,
    ];
    assert_eq!(t.len(), expected.len());
    for ((ts, (name, dims)), off) in t.iter().zip(expected).zip(offsets) {
        assert_eq!(ts.to_string(), name);
        assert_eq!(ts.dims(), dims, "{name}");
        assert_eq!(ts.offset, off, "{name}");
        assert_eq!(ts.len(), dims.iter().product::<usize>());
        assert_eq!(ts.head, HeadKind::Regression);
    }
    assert_eq!(spec.param_count().unwrap(), 868);
    assert_eq!(
        (t[12].param, t[12].kind, t[14].param, t[15].kind),
        (Param::OutNorm, Kind::Weight, Param::Out, Kind::Bias)
    );
    assert_eq!(
        (t[2].param, t[6].param),
        (Param::InProj, Param::BlockLinear(0))
    );
    // The same trunk in a heatmap head keeps the heatmap names.
    let heat = HeadSpec::example().unwrap().tensors().unwrap();
    assert_eq!(heat[2].to_string(), "trunk.1.weight");
    assert_eq!(heat[6].to_string(), "trunk.3.ffn.1.weight");
    // The heatmap branches do not exist: neither the grid nor the branch widths change the
    // count, and trans_hidden is not checked.
    let mut other = spec.clone();
    other.trans_grid = Grid3::cube(Axis::padded(0.2, 1).unwrap(), [16, 16, 16]).unwrap();
    other.trans_hidden = 0;
    assert!(other.validate().is_ok());
    assert_eq!(other.param_count().unwrap(), 868);

    // 7-D, per observation: slot_embed first, fc2 is [7, hidden].
    let mut s7 = spec7();
    s7.kind = HeadKind::Regression;
    s7.grip_bins = 0;
    s7.input = InputMode::PerObservation;
    let names: Vec<(String, Vec<usize>, usize)> = s7
        .tensors()
        .unwrap()
        .iter()
        .map(|t| (t.to_string(), t.dims().to_vec(), t.offset))
        .collect();
    let want: Vec<(&str, Vec<usize>)> = vec![
        ("slot_embed.weight", vec![2, 4]),
        ("model.layer_norm1.weight", vec![4]),
        ("model.layer_norm1.bias", vec![4]),
        ("model.fc1.weight", vec![3, 4]),
        ("model.fc1.bias", vec![3]),
        ("model.mlp_resnet_blocks.0.ffn.0.weight", vec![3]),
        ("model.mlp_resnet_blocks.0.ffn.0.bias", vec![3]),
        ("model.mlp_resnet_blocks.0.ffn.1.weight", vec![3, 3]),
        ("model.mlp_resnet_blocks.0.ffn.1.bias", vec![3]),
        ("model.layer_norm2.weight", vec![3]),
        ("model.layer_norm2.bias", vec![3]),
        ("model.fc2.weight", vec![7, 3]),
        ("model.fc2.bias", vec![7]),
    ];
    assert_eq!(names.len(), want.len());
    let mut off = 0;
    for ((n, d, o), (wn, wd)) in names.iter().zip(&want) {
        assert_eq!((n.as_str(), d), (*wn, wd));
        assert_eq!(*o, off, "{n}");
        off += wd.iter().product::<usize>();
    }
    // slot 8 + LN 8 + fc1 15 + block 18 + LN 6 + fc2 28 = 83
    assert_eq!(off, 83);
    assert_eq!(s7.param_count().unwrap(), 83);
}

#[test]
fn regression_spec_validation() {
    let s = tiny_reg_spec(InputMode::PerSlot);
    assert!(s.validate().is_ok());
    assert!(tiny_reg_spec(InputMode::PerObservation).validate().is_ok());
    // The gripper is regressed: no gripper logits.
    for bins in [1, 2] {
        let mut bad = s.clone();
        bad.grip_bins = bins;
        assert_eq!(
            bad.validate(),
            Err(Error::Shape {
                what: "gripper outputs vs layout"
            }),
            "grip_bins {bins}"
        );
        assert!(Head::new(bad, &tiny_params(76)).is_err());
    }
    // Without a gripper in the layout, still none.
    let mut xyz = s.clone();
    xyz.layout = "xyz".parse().unwrap();
    xyz.norm.pop();
    assert!(xyz.validate().is_ok());
    xyz.grip_bins = 1;
    assert!(matches!(xyz.validate(), Err(Error::Shape { .. })));
    // A heatmap head with the same fields needs its gripper logit and branch width.
    let mut heat = s.clone();
    heat.kind = HeadKind::Heatmap;
    assert!(matches!(heat.validate(), Err(Error::Shape { .. })));
    heat.grip_bins = 1;
    heat.trans_hidden = 2;
    assert!(heat.validate().is_ok());
    heat.trans_hidden = 0;
    assert!(matches!(
        heat.validate(),
        Err(Error::TooLarge {
            what: "trans_hidden",
            ..
        })
    ));
    // Branch widths are not checked for a regression head, the trunk's are.
    let mut r = s.clone();
    r.trans_hidden = 0;
    r.rot_hidden = 0;
    assert!(r.validate().is_ok());
    let mut r = s.clone();
    r.hidden = 0;
    assert!(matches!(
        r.validate(),
        Err(Error::TooLarge { what: "hidden", .. })
    ));
    let mut r = s.clone();
    r.in_dim = 0;
    assert!(matches!(
        r.validate(),
        Err(Error::TooLarge { what: "in_dim", .. })
    ));
    // The layout's rotation still needs a rotation grid, and the stats one entry per dim.
    let mut r7 = spec7();
    r7.kind = HeadKind::Regression;
    r7.grip_bins = 0;
    assert!(r7.validate().is_ok());
    r7.rot_grid = None;
    assert!(matches!(r7.validate(), Err(Error::Shape { .. })));
    let mut r = s.clone();
    r.norm.pop();
    assert!(matches!(r.validate(), Err(Error::Shape { .. })));
}

#[test]
fn regression_forward_matches_hand_values_and_reference() {
    // python one-off (f64): LN -> Linear -> ReLU -> 2 x (x + ReLU(Linear(LN(x)))) -> LN ->
    // Linear, with the tiny_params / tiny_features formulas and sin(1.3 i) slot embeddings.
    let hand: [(InputMode, usize, [f32; 8]); 2] = [
        (
            InputMode::PerSlot,
            76,
            [
                -0.043_734_388,
                0.413_182_3,
                1.802_334_7,
                1.191_487_2,
                0.119_869_16,
                0.371_921_24,
                1.805_297_3,
                1.238_673_3,
            ],
        ),
        (
            InputMode::PerObservation,
            82,
            [
                1.344_263_3,
                2.428_090_8,
                -0.440_340_33,
                -0.065_037_56,
                1.290_148_5,
                2.403_458_6,
                -0.387_608_6,
                0.008_443_003,
            ],
        ),
    ];
    for (input, n, want) in hand {
        let s = tiny_reg_spec(input);
        assert_eq!(s.param_count().unwrap(), n);
        let params = tiny_reg_params(&s);
        let features = tiny_features(s.feature_len());
        let head = Head::new(s.clone(), &params).unwrap();
        let out = run_regression(&head, &features);
        close_slice(&out, &want, 1e-5);
        for slot in 0..2 {
            let r = ref_forward_regression(&s, &params, &features, slot);
            for (a, b) in out[slot * 4..slot * 4 + 4].iter().zip(&r) {
                close(*a, *b as f32, 1e-5);
            }
        }
        // The tensors it reads are the ones named in the spec; the heatmap ones are absent.
        assert_eq!(head.tensor(Param::Out, Kind::Bias), &params[n - 4..]);
        assert_eq!(
            head.tensor(Param::Out, Kind::Weight),
            &params[n - 16..n - 4]
        );
        assert_eq!(
            head.tensor(Param::OutNorm, Kind::Weight),
            &params[n - 22..n - 19]
        );
        assert!(head.tensor(Param::TransOut, Kind::Weight).is_empty());
        assert!(head.tensor(Param::Grip, Kind::Bias).is_empty());
    }
}

#[test]
fn regression_forward_checks_inputs() {
    let s = tiny_reg_spec(InputMode::PerSlot);
    let params = tiny_reg_params(&s);
    let features = tiny_features(s.feature_len());
    let head = Head::new(s.clone(), &params).unwrap();
    let mut sc = vec![0.0; s.scratch_len()];
    let mut out = vec![0.0; 8];
    assert_eq!(
        head.forward_regression(&features, &mut sc, &mut out[..7]),
        Err(Error::Length {
            what: What::Output,
            expected: 8,
            actual: 7
        })
    );
    assert_eq!(
        head.forward_regression(&features[..5], &mut sc, &mut out),
        Err(Error::Length {
            what: What::Features,
            expected: 6,
            actual: 5
        })
    );
    // Scratch is a minimum: longer works, shorter is an error.
    assert!(head
        .forward_regression(&features, &mut vec![0.0; s.scratch_len() + 1], &mut out)
        .is_ok());
    assert!(matches!(
        head.forward_regression(&features, &mut vec![0.0; s.scratch_len() - 1], &mut out),
        Err(Error::Length {
            what: What::Scratch,
            ..
        })
    ));
    // The second slot's feature index is reported in the whole feature slice.
    let mut nan = features.clone();
    nan[4] = f32::INFINITY;
    assert_eq!(
        head.forward_regression(&nan, &mut sc, &mut out),
        Err(Error::NonFinite {
            what: What::Features,
            index: 4
        })
    );
    assert_eq!(
        Head::new(s.clone(), &params[..75]).map(|_| ()),
        Err(Error::Length {
            what: What::Payload,
            expected: 76,
            actual: 75
        })
    );
}

#[test]
fn regression_and_heatmap_forwards_refuse_the_other_kind() {
    let s = tiny_reg_spec(InputMode::PerSlot);
    let params = tiny_reg_params(&s);
    let features = tiny_features(s.feature_len());
    let head = Head::new(s.clone(), &params).unwrap();
    let mut sc = vec![0.0; s.scratch_len()];
    // Buffers sized for the spec's (unused) translation grid: the kind is what is refused.
    let mut t = vec![7.0; s.chunk() * s.trans_bins()];
    let refused = Err(Error::Shape {
        what: "a regression head has no heatmaps: use forward_regression",
    });
    let r = head.forward(
        &features,
        &mut sc,
        LogitsMut {
            trans: &mut t,
            rot: &mut [],
            grip: &mut [],
        },
    );
    assert_eq!(r, refused);
    let r = head.forward_slot(
        0,
        &features,
        &mut sc,
        LogitsMut {
            trans: &mut t[..s.trans_bins()],
            rot: &mut [],
            grip: &mut [],
        },
    );
    assert_eq!(r, refused);
    assert!(t.iter().all(|&v| v == 7.0), "nothing written");

    let h = tiny_spec(InputMode::PerSlot);
    let hp = tiny_params(h.param_count().unwrap());
    let heat = Head::new(h.clone(), &hp).unwrap();
    let mut out = vec![7.0; h.chunk() * h.layout.dim()];
    assert_eq!(
        heat.forward_regression(&features, &mut vec![0.0; h.scratch_len()], &mut out),
        Err(Error::Shape {
            what: "a heatmap head has no regression output: use forward"
        })
    );
    assert!(out.iter().all(|&v| v == 7.0), "nothing written");
}

#[test]
fn a_huge_finite_regression_output_is_refused_not_returned_as_infinity() {
    let mut s = tiny_reg_spec(InputMode::PerSlot);
    s.norm[2] = actionmap_core::AxisNorm::new(-100.0, 100.0).unwrap();
    // z: 0.5 (3.4e38 + 1) * 200 overflows f32 in robot units.
    assert_eq!(
        s.decode_regression(&[0.0, 0.0, 3.4e38, 0.3]),
        Err(Error::NonFinite {
            what: What::Action,
            index: 2
        })
    );
    // A huge gripper output is thresholded, not denormalized: still an action.
    assert!(s.decode_regression(&[0.0, 0.0, 0.0, 3e38]).is_ok());
}

#[test]
fn decode_regression_values_and_errors() {
    let s = tiny_reg_spec(InputMode::PerSlot);
    // a = 0.5 (u + 1)(q99 - q01) + q01: x 0.5 * 1.6 * 2 - 0.5 = 1.1, y -1, z 0.5 * 2.2 * 2 = 2.2
    // (outside the stats: not clamped); the gripper 0.3 > midpoint 0 -> closed -> 1, with
    // p_close = (0.3 - open) / (close - open) = 1.3 / 2 = 0.65.
    let a = s.decode_regression(&[0.6, -1.0, 1.2, 0.3]).unwrap();
    close_slice(a.as_slice(), &[1.1, -1.0, 2.2, 1.0], 1e-6);
    let g = a.gripper.unwrap();
    assert!(g.closed);
    assert_eq!(g.value, 1.0);
    close(g.p_close, 0.65, 1e-6);
    // -0.2: open -> -1, p_close 0.4; exactly at the midpoint: open, 0.5; beyond the map:
    // p_close clamped to 0 and 1.
    for (raw, closed, p) in [
        (-0.2f32, false, 0.4f32),
        (0.0, false, 0.5),
        (1e-6, true, 0.500_000_5),
        (5.0, true, 1.0),
        (-7.0, false, 0.0),
    ] {
        let a = s.decode_regression(&[0.0, 0.0, 0.0, raw]).unwrap();
        let g = a.gripper.unwrap();
        assert_eq!(g.closed, closed, "{raw}");
        assert_eq!(a.as_slice()[3], if closed { 1.0 } else { -1.0 }, "{raw}");
        close(g.p_close, p, 1e-6);
        // u = 0 is the middle of each range: 0.5, 0, 1.
        close_slice(&a.as_slice()[..3], &[0.5, 0.0, 1.0], 1e-6);
    }
    // The gripper is thresholded raw: its stats entry is not applied (denormalized with
    // [0, 1], -0.2 would become 0.4 and read closed).
    let mut gs = s.clone();
    gs.norm[3] = AxisNorm::new(0.0, 1.0).unwrap();
    let g = gs.decode_regression(&[0.0, 0.0, 0.0, -0.2]).unwrap();
    assert_eq!(g.as_slice()[3], -1.0);
    assert!(!g.gripper.unwrap().closed);
    // OFT's inverted map (open 1, close 0): closed below 0.5; p_close = (raw - 1) / (0 - 1).
    let mut inv = s.clone();
    inv.gripper = GripperMap {
        open: 1.0,
        close: 0.0,
    };
    let g = inv.decode_regression(&[0.0, 0.0, 0.0, 0.2]).unwrap();
    assert_eq!(g.as_slice()[3], 0.0);
    assert!(g.gripper.unwrap().closed);
    close(g.gripper.unwrap().p_close, 0.8, 1e-6);
    let g = inv.decode_regression(&[0.0, 0.0, 0.0, 0.9]).unwrap();
    assert_eq!(g.as_slice()[3], 1.0);
    assert!(!g.gripper.unwrap().closed);
    close(g.gripper.unwrap().p_close, 0.1, 1e-6);
    // 7-D: rotation is denormalized linearly (no wrap), the gripper read from dim 6.
    // roll 0.5 * 1.5 * 0.4 - 0.2 = 0.1, pitch 0.5 * 0 * 0.4 - 0.1 = -0.1, yaw 0.5 * 3 * 6 - 3 = 6.
    let mut r7 = spec7();
    r7.kind = HeadKind::Regression;
    r7.grip_bins = 0;
    let a = r7
        .decode_regression(&[0.6, -1.0, 1.2, 0.5, -1.0, 2.0, -0.9])
        .unwrap();
    close_slice(a.as_slice(), &[1.1, -1.0, 2.2, 0.1, -0.1, 6.0, -1.0], 1e-6);
    close(a.gripper.unwrap().p_close, 0.05, 1e-6);
    // No gripper in the layout: no readout.
    let mut xyz = s.clone();
    xyz.layout = "xyz".parse().unwrap();
    xyz.norm.pop();
    let a = xyz.decode_regression(&[-1.0, 1.0, 0.0]).unwrap();
    close_slice(a.as_slice(), &[-0.5, 1.0, 1.0], 1e-6);
    assert!(a.gripper.is_none());
    // Errors.
    for bad in [&[0.0f32; 3][..], &[0.0; 5][..], &[][..]] {
        assert_eq!(
            s.decode_regression(bad),
            Err(Error::Length {
                what: What::Output,
                expected: 4,
                actual: bad.len()
            })
        );
    }
    for (at, v) in [(0, f32::NAN), (2, f32::INFINITY), (3, f32::NAN)] {
        let mut out = [0.1f32; 4];
        out[at] = v;
        assert_eq!(
            s.decode_regression(&out),
            Err(Error::NonFinite {
                what: What::Output,
                index: at
            })
        );
    }
    // forward_regression then decode_regression, slot by slot.
    let params = tiny_reg_params(&s);
    let head = Head::new(s.clone(), &params).unwrap();
    let out = run_regression(&head, &tiny_features(6));
    for row in out.chunks_exact(4) {
        let a = s.decode_regression(row).unwrap();
        for ((v, &u), n) in a.as_slice().iter().zip(row).zip(&s.norm).take(3) {
            close(*v, n.denormalize(u), 1e-6);
        }
        assert_eq!(a.gripper.unwrap().closed, row[3] > 0.0);
    }
}

#[test]
fn regression_weights_file_round_trip() {
    for s in [
        tiny_reg_spec(InputMode::PerSlot),
        tiny_reg_spec(InputMode::PerObservation),
    ] {
        let params = tiny_reg_params(&s);
        let bytes = encoded(&s, &params);
        let placed = Placed::new(&bytes, 0);
        let file = format::parse(placed.bytes()).unwrap();
        assert_eq!(file.spec.kind, HeadKind::Regression);
        assert_eq!((&file.spec, file.params), (&s, &params[..]));
        // From the file, the same forward pass.
        let a = Head::from_bytes(placed.bytes()).unwrap();
        let b = Head::new(s.clone(), &params).unwrap();
        let f = tiny_features(s.feature_len());
        assert_eq!(run_regression(&a, &f), run_regression(&b, &f));
        // The kind is the header's first field (a postcard varint, 1 = Regression). Relabelled
        // as a heatmap head, sealed, the spec no longer validates (no gripper logit).
        let header_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        assert!(header_len > 0);
        assert_eq!(bytes[PREAMBLE], 1);
        let mut b = bytes.clone();
        b[PREAMBLE] = 0;
        reseal(&mut b);
        let p = Placed::new(&b, 0);
        assert_eq!(
            format::parse(p.bytes()),
            Err(Error::Shape {
                what: "gripper outputs vs layout"
            })
        );
        // Any flipped payload byte is caught by the checksum.
        let mut b = bytes.clone();
        let last = b.len() - 1;
        b[last] ^= 0x40;
        let p = Placed::new(&b, 0);
        assert!(matches!(
            format::parse(p.bytes()),
            Err(Error::Checksum { .. })
        ));
    }
}
