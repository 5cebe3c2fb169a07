#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of the head spec: tensor table, validation, targets, decoding, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::error::What;
use actionmap_core::spec::{Kind, Param};
use actionmap_core::topk::TopK;
use actionmap_core::{AxisNorm, Blob, Decoder, Error, HeadSpec, InputMode, SlotLogits};
use common::*;

#[test]
fn tensors_have_pytorch_names_shapes_and_offsets() {
    // HeadSpec::example(): in 8, hidden 16, 2 blocks, trans_hidden 12, 8x8x4 = 256 bins, 1 logit.
    let spec = HeadSpec::example().unwrap();
    let t = spec.tensors().unwrap();
    let expected: [(&str, &[usize]); 18] = [
        ("trunk.0.weight", &[8]),
        ("trunk.0.bias", &[8]),
        ("trunk.1.weight", &[16, 8]),
        ("trunk.1.bias", &[16]),
        ("trunk.3.ffn.0.weight", &[16]),
        ("trunk.3.ffn.0.bias", &[16]),
        ("trunk.3.ffn.1.weight", &[16, 16]),
        ("trunk.3.ffn.1.bias", &[16]),
        ("trunk.4.ffn.0.weight", &[16]),
        ("trunk.4.ffn.0.bias", &[16]),
        ("trunk.4.ffn.1.weight", &[16, 16]),
        ("trunk.4.ffn.1.bias", &[16]),
        ("trans_head.0.weight", &[12, 16]),
        ("trans_head.0.bias", &[12]),
        ("trans_head.2.weight", &[256, 12]),
        ("trans_head.2.bias", &[256]),
        ("grip_head.weight", &[1, 16]),
        ("grip_head.bias", &[1]),
    ];
    assert_eq!(t.len(), expected.len());
    // Offsets by hand: 0, 8, 16, 144, 160, 176, 192, 448, 464, 480, 496, 752, 768, 960, 972,
    // 4044, 4300, 4316; total 4317.
    let offsets = [
        0, 8, 16, 144, 160, 176, 192, 448, 464, 480, 496, 752, 768, 960, 972, 4044, 4300, 4316,
    ];
    for ((ts, (name, dims)), off) in t.iter().zip(expected).zip(offsets) {
        assert_eq!(ts.to_string(), name);
        assert_eq!(ts.dims(), dims, "{name}");
        assert_eq!(ts.offset, off, "{name}");
        assert_eq!(ts.len(), dims.iter().product::<usize>());
        assert!(!ts.is_empty());
    }
    assert_eq!(spec.param_count().unwrap(), 4317);
    assert_eq!(t[2].param, Param::InProj);
    assert_eq!(t[2].kind, Kind::Weight);

    // 7-D, per observation, 2 bins of gripper: slot_embed first, rotation branch after
    // translation.
    let mut s7 = spec7();
    s7.input = InputMode::PerObservation;
    s7.grip_bins = 2;
    let names: Vec<(String, Vec<usize>, usize)> = s7
        .tensors()
        .unwrap()
        .iter()
        .map(|t| (t.to_string(), t.dims().to_vec(), t.offset))
        .collect();
    // in 4, hidden 3, 1 block, trans 125 bins via 2 hidden, rot 125 bins via 5 hidden, T = 2.
    let want: Vec<(&str, Vec<usize>)> = vec![
        ("slot_embed.weight", vec![2, 4]),
        ("trunk.0.weight", vec![4]),
        ("trunk.0.bias", vec![4]),
        ("trunk.1.weight", vec![3, 4]),
        ("trunk.1.bias", vec![3]),
        ("trunk.3.ffn.0.weight", vec![3]),
        ("trunk.3.ffn.0.bias", vec![3]),
        ("trunk.3.ffn.1.weight", vec![3, 3]),
        ("trunk.3.ffn.1.bias", vec![3]),
        ("trans_head.0.weight", vec![2, 3]),
        ("trans_head.0.bias", vec![2]),
        ("trans_head.2.weight", vec![125, 2]),
        ("trans_head.2.bias", vec![125]),
        ("rot_head.0.weight", vec![5, 3]),
        ("rot_head.0.bias", vec![5]),
        ("rot_head.2.weight", vec![125, 5]),
        ("rot_head.2.bias", vec![125]),
        ("grip_head.weight", vec![2, 3]),
        ("grip_head.bias", vec![2]),
    ];
    assert_eq!(names.len(), want.len());
    let mut off = 0;
    for ((n, d, o), (wn, wd)) in names.iter().zip(&want) {
        assert_eq!((n.as_str(), d), (*wn, wd));
        assert_eq!(*o, off, "{n}");
        off += wd.iter().product::<usize>();
    }
    // slot 8 + LN 8 + in-proj 15 + block 18 + trans 8 + 375 + rot 20 + 750 + grip 8 = 1210
    assert_eq!(off, 1210);
    assert_eq!(s7.param_count().unwrap(), 1210);
    assert_eq!(s7.feature_len(), 4);
    // forward: one trunk (4 + 2 * 3) and both slots' branches (2 + 5 each); one slot: the wider.
    assert_eq!(s7.scratch_len(), 4 + 2 * 3 + 2 * (2 + 5));
    assert_eq!(s7.slot_scratch_len(), 4 + 2 * 3 + 5);
    assert_eq!(
        (s7.trans_bins(), s7.rot_bins(), s7.grip_bins(), s7.chunk()),
        (125, 125, 2, 2)
    );
    assert_eq!(spec.feature_len(), 2 * 8);
    assert_eq!(spec.scratch_len(), 8 + 32 + 2 * 12);
    assert_eq!(spec.slot_scratch_len(), 8 + 32 + 12);
}

#[test]
fn spec_validate_errors() {
    assert!(spec7().validate().is_ok());
    assert!(HeadSpec::example().unwrap().validate().is_ok());
    let mut s = spec7();
    s.norm.pop();
    assert!(matches!(s.validate(), Err(Error::Shape { .. })));
    let mut s = spec7();
    s.rot_grid = None;
    assert!(matches!(s.validate(), Err(Error::Shape { .. })));
    let mut s = HeadSpec::example().unwrap();
    s.rot_grid = Some(s.trans_grid);
    assert!(matches!(s.validate(), Err(Error::Shape { .. })));
    let mut s = spec7();
    s.grip_bins = 0;
    assert!(matches!(s.validate(), Err(Error::Shape { .. })));
    let mut s = spec7();
    s.grip_bins = 3;
    assert!(matches!(s.validate(), Err(Error::Shape { .. })));
    let mut s = spec7();
    s.sigma_rot = 0.0;
    assert!(matches!(
        s.validate(),
        Err(Error::InvalidParameter {
            name: "sigma_rot",
            ..
        })
    ));
    let mut s = spec7();
    s.pad = -1.0;
    assert!(matches!(
        s.validate(),
        Err(Error::InvalidParameter { name: "pad", .. })
    ));
    let mut s = spec7();
    s.chunk = 0;
    assert!(matches!(
        s.validate(),
        Err(Error::TooLarge { what: "chunk", .. })
    ));
    let mut s = spec7();
    s.hidden = 0;
    assert!(matches!(
        s.validate(),
        Err(Error::TooLarge { what: "hidden", .. })
    ));
    let mut s = spec7();
    s.blocks = 17;
    assert!(matches!(
        s.validate(),
        Err(Error::TooLarge { what: "blocks", .. })
    ));
    let mut s = spec7();
    s.rot_hidden = 0;
    assert!(matches!(
        s.validate(),
        Err(Error::TooLarge {
            what: "rot_hidden",
            ..
        })
    ));
    let mut s = spec7();
    s.decoder = Decoder::Mean { k: 0 };
    assert!(s.validate().is_err());
    let mut s = spec7();
    s.gripper.close = s.gripper.open;
    assert!(s.validate().is_err());
    // Absurd widths overflow the parameter limit rather than wrapping.
    let mut s = spec7();
    s.in_dim = 1 << 17;
    s.hidden = 1 << 17;
    assert!(matches!(s.validate(), Err(Error::TooLarge { .. })));
}

#[test]
fn spec7_normalize_target_decode() {
    let s = spec7();
    // x: 2 (0.5 + 0.5) / 2 - 1 = 0; y: 0; z: 2 * 3 / 2 - 1 = 2 -> clamped to 1.2;
    // roll: 2 (0.3 + 0.2) / 0.4 - 1 = 1.5 -> wraps to -0.5 on the periodic rot axis;
    // pitch: 2 (0.1 + 0.1) / 0.4 - 1 = 0; yaw 0; gripper passed through.
    let a = [0.5f32, 0.0, 3.0, 0.3, 0.1, 0.0, 0.7];
    let u = s.normalize(&a).unwrap();
    close_slice(&u, &[0.0, 0.0, 1.2, -0.5, 0.0, 0.0, 0.7], 1e-5);
    let t = s.target(&a).unwrap();
    assert_eq!(t.grip, Some(true));
    let want = Blob::new(&s.trans_grid, [u[0], u[1], u[2]], 0.1).unwrap();
    for ax in 0..3 {
        close_slice(t.trans.factor(ax), want.factor(ax), 1e-7);
    }
    let rot = t.rot.unwrap();
    let want = Blob::new(&s.rot_grid.unwrap(), [u[3], u[4], u[5]], 0.2).unwrap();
    for ax in 0..3 {
        close_slice(rot.factor(ax), want.factor(ax), 1e-7);
    }
    // The translation z target sits on the last bin (1.2): neighbours exp(-0.36 / 0.02) = e^-18.
    // The roll target peaks on bin 1 (-0.5): three bins at wrapped distance 0.5 get
    // e^-3.125 each, so 1 / (1 + 3 e^-3.125 + e^-12.5) = 0.88353 (python).
    let fz = t.trans.factor(2);
    assert!(fz[4] > 0.999_999);
    close(rot.factor(0)[1], 0.883_537, 1e-5);
    assert!(!s
        .target(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.2])
        .unwrap()
        .grip
        .unwrap());

    // decode_action with argmax: trans peak [3, 1, 4] -> [0.6, -0.6, 1.2] -> robot
    // x 0.5 * 1.6 * 2 - 0.5 = 1.1, y -0.6, z 0.5 * 2.2 * 2 = 2.2; rot peak [1, 2, 3] ->
    // [-0.5, 0, 0.5] -> roll 0.5 * 0.5 * 0.4 - 0.2 = -0.1, pitch 0.5 * 0.4 - 0.1 = 0.1,
    // yaw 0.5 * 1.5 * 6 - 3 = 1.5; gripper -0.3 -> open -> -1.
    let mut tz = vec![0.0f32; 125];
    tz[s.trans_grid.ravel([3, 1, 4]).unwrap()] = 5.0;
    let mut rz = vec![0.0f32; 125];
    rz[s.rot_grid.unwrap().ravel([1, 2, 3]).unwrap()] = 5.0;
    let mut sc = TopK::<16, 16>::new();
    let act = s
        .decode_action(
            &Decoder::Argmax,
            SlotLogits {
                trans: &tz,
                rot: &rz,
                grip: &[-0.3],
            },
            &mut sc,
        )
        .unwrap();
    close_slice(
        act.as_slice(),
        &[1.1, -0.6, 2.2, -0.1, 0.1, 1.5, -1.0],
        1e-5,
    );
    let g = act.gripper.unwrap();
    assert!(!g.closed);
    close(g.p_close, 0.425_557_5, 1e-6); // sigmoid(-0.3), python
                                         // Decoding the target's own argmax gives back the clamped/wrapped action.
    let mut tz = vec![0.0f32; 125];
    tz[s.trans_grid.nearest([u[0], u[1], u[2]])] = 1.0;
    let mut rz = vec![0.0f32; 125];
    rz[s.rot_grid.unwrap().nearest([u[3], u[4], u[5]])] = 1.0;
    let act = s
        .decode_action(
            &Decoder::Argmax,
            SlotLogits {
                trans: &tz,
                rot: &rz,
                grip: &[1.0],
            },
            &mut sc,
        )
        .unwrap();
    // z 1.2 -> 2.2 (clamped), roll -0.5 -> -0.1 (wrapped), gripper closed -> 1.
    close_slice(act.as_slice(), &[0.5, 0.0, 2.2, -0.1, 0.1, 0.0, 1.0], 1e-5);

    // Errors are relabelled with the branch.
    assert_eq!(
        s.normalize(&a[..6]),
        Err(Error::Length {
            what: What::Action,
            expected: 7,
            actual: 6
        })
    );
    let mut nan = a;
    nan[4] = f32::NAN;
    assert_eq!(
        s.normalize(&nan),
        Err(Error::NonFinite {
            what: What::Action,
            index: 4
        })
    );
    // A finite rotation far beyond the stats normalizes to inf, which the periodic grid cannot
    // wrap: refused, not NaN. On the linear translation grid it is clamped instead.
    let mut far = a;
    far[3] = 1e38;
    assert_eq!(
        s.normalize(&far),
        Err(Error::NonFinite {
            what: What::Action,
            index: 3
        })
    );
    let mut far = a;
    far[0] = 3e38;
    close(s.normalize(&far).unwrap()[0], 1.2, 1e-6);
    assert!(matches!(
        s.target(&nan),
        Err(Error::NonFinite {
            what: What::Action,
            index: 4
        })
    ));
    assert_eq!(
        s.decode_action(
            &Decoder::Argmax,
            SlotLogits {
                trans: &tz[..124],
                rot: &rz,
                grip: &[1.0]
            },
            &mut sc
        )
        .map(|_| ()),
        Err(Error::Length {
            what: What::Translation,
            expected: 125,
            actual: 124
        })
    );
    let mut bad = rz.clone();
    bad[9] = f32::INFINITY;
    assert_eq!(
        s.decode_action(
            &Decoder::default(),
            SlotLogits {
                trans: &tz,
                rot: &bad,
                grip: &[1.0]
            },
            &mut sc
        )
        .map(|_| ()),
        Err(Error::NonFinite {
            what: What::Rotation,
            index: 9
        })
    );
    assert_eq!(
        s.decode_action(
            &Decoder::Argmax,
            SlotLogits {
                trans: &tz,
                rot: &rz,
                grip: &[1.0, 2.0]
            },
            &mut sc
        )
        .map(|_| ()),
        Err(Error::Length {
            what: What::Gripper,
            expected: 1,
            actual: 2
        })
    );
    assert!(matches!(
        s.decode_action(
            &Decoder::Argmax,
            SlotLogits {
                trans: &tz,
                rot: &rz,
                grip: &[f32::NAN]
            },
            &mut sc
        ),
        Err(Error::NonFinite {
            what: What::Gripper,
            ..
        })
    ));
}

#[test]
fn spec4_normalize_target_decode() {
    // example(): xyz g, identity stats, trans padded(0.2) 8x8x4, one gripper logit.
    let mut s = HeadSpec::example().unwrap();
    s.norm[0] = AxisNorm::new(0.0, 4.0).unwrap();
    // x: 2 * 1 / 4 - 1 = -0.5; y -2 -> clamped -1.2; z 0.3; gripper -1 passed through.
    let a = [1.0f32, -2.0, 0.3, -1.0];
    let u = s.normalize(&a).unwrap();
    close_slice(&u[..4], &[-0.5, -1.2, 0.3, -1.0], 1e-6);
    let t = s.target(&a).unwrap();
    assert!(t.rot.is_none());
    assert_eq!(t.grip, Some(false));
    assert_eq!(s.target(&[1.0, 0.0, 0.0, 1.0]).unwrap().grip, Some(true));
    let want = Blob::new(&s.trans_grid, [-0.5, -1.2, 0.3], 0.1).unwrap();
    for ax in 0..3 {
        close_slice(t.trans.factor(ax), want.factor(ax), 1e-6);
    }
    // Argmax at [7, 0, 3]: x 1.2 -> robot 0.5 * 2.2 * 4 = 4.4; y -1.2; z 1.2; grip 0.4 > 0 -> 1.
    let mut tz = vec![0.0f32; 256];
    tz[s.trans_grid.ravel([7, 0, 3]).unwrap()] = 3.0;
    let act = s
        .decode_action(
            &Decoder::Argmax,
            SlotLogits {
                trans: &tz,
                rot: &[],
                grip: &[0.4],
            },
            &mut TopK::<16, 16>::new(),
        )
        .unwrap();
    close_slice(act.as_slice(), &[4.4, -1.2, 1.2, 1.0], 1e-5);
    assert!(act.gripper.unwrap().closed);
    assert_eq!(
        s.normalize(&[0.0; 7]),
        Err(Error::Length {
            what: What::Action,
            expected: 4,
            actual: 7
        })
    );
}
