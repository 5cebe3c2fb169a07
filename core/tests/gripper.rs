#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of gripper readout, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::error::What;
use actionmap_core::{Error, GripperMap};
use common::*;

#[test]
fn gripper_readout() {
    let map = GripperMap::default();
    // One logit: > 0 is closed, p_close = sigmoid(z) (python: sigmoid(2) = 0.8807971,
    // sigmoid(-0.5) = 0.3775407).
    let g = map.read(&[2.0]).unwrap();
    assert_eq!((g.value, g.closed), (1.0, true));
    close(g.p_close, 0.880_797_1, 1e-6);
    let g = map.read(&[-0.5]).unwrap();
    assert_eq!((g.value, g.closed), (-1.0, false));
    close(g.p_close, 0.377_540_67, 1e-6);
    let g = map.read(&[0.0]).unwrap();
    assert_eq!((g.value, g.closed, g.p_close), (-1.0, false, 0.5));
    // Two bins [open, closed]: argmax, ties open; p_close = sigmoid(z1 - z0)
    // (sigmoid(-0.4) = 0.4013123, sigmoid(3) = 0.9525741).
    let g = map.read(&[0.3, -0.1]).unwrap();
    assert_eq!((g.value, g.closed), (-1.0, false));
    close(g.p_close, 0.401_312_34, 1e-6);
    let g = map.read(&[-1.0, 2.0]).unwrap();
    assert_eq!((g.value, g.closed), (1.0, true));
    close(g.p_close, 0.952_574_1, 1e-6);
    let g = map.read(&[1.0, 1.0]).unwrap();
    assert_eq!((g.value, g.closed, g.p_close), (-1.0, false, 0.5));
    // Extreme finite logits saturate p_close without NaN.
    let g = map.read(&[-3e38, 3e38]).unwrap();
    assert_eq!((g.closed, g.p_close), (true, 1.0));
    let g = map.read(&[-3e38]).unwrap();
    assert_eq!((g.closed, g.p_close), (false, 0.0));
    // Errors.
    for bad in [&[][..], &[1.0, 2.0, 3.0][..]] {
        assert_eq!(
            map.read(bad),
            Err(Error::Length {
                what: What::Gripper,
                expected: 1,
                actual: bad.len()
            })
        );
    }
    assert_eq!(
        map.read(&[0.0, f32::NAN]),
        Err(Error::NonFinite {
            what: What::Gripper,
            index: 1
        })
    );
    assert!(map.read(&[f32::INFINITY]).is_err());
}

#[test]
fn gripper_label_and_maps() {
    let map = GripperMap::default();
    // Label: gt > midpoint(open, close) = 0.
    assert!(map.label(0.6) && map.label(1.0) && map.label(1e-6));
    assert!(!map.label(0.0) && !map.label(-1.0) && !map.label(f32::NAN));
    // An inverted map (open = 1, close = 0, as after OFT's inversion): closed below 0.5.
    let inv = GripperMap {
        open: 1.0,
        close: 0.0,
    };
    assert!(inv.label(0.2) && !inv.label(0.8) && !inv.label(0.5));
    let g = inv.read(&[3.0]).unwrap();
    assert_eq!((g.value, g.closed), (0.0, true));
    assert_eq!(inv.read(&[-3.0]).unwrap().value, 1.0);
    // MetaWorld-like expert values 1.0 / 0.6 / 0.0 / -1.0 with the default map.
    let labels: Vec<bool> = [1.0f32, 0.6, 0.0, -1.0]
        .iter()
        .map(|&v| map.label(v))
        .collect();
    assert_eq!(labels, [true, true, false, false]);
    assert!(map.validate().is_ok() && inv.validate().is_ok());
    for bad in [
        GripperMap {
            open: 1.0,
            close: 1.0,
        },
        GripperMap {
            open: f32::NAN,
            close: 1.0,
        },
        GripperMap {
            open: -1.0,
            close: f32::INFINITY,
        },
    ] {
        assert!(matches!(
            bad.validate(),
            Err(Error::InvalidParameter { .. })
        ));
    }
}
