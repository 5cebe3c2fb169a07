#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Helpers shared by the core's unit tests (hand-computed values, small grids).
#![allow(dead_code)]

use actionmap_core::format::{self, PREAMBLE};
use actionmap_core::spec::HeadKind;
use actionmap_core::topk::TopK;
use actionmap_core::{
    ActionLayout, Axis, AxisNorm, Grid3, Head, HeadSpec, HeadSpecBuilder, InputMode, LogitsMut,
};

#[track_caller]
pub fn close(actual: f32, expected: f32, tol: f32) {
    assert!(
        (actual - expected).abs() <= tol,
        "expected {expected}, got {actual} (tolerance {tol})"
    );
}

#[track_caller]
pub fn close3(actual: [f32; 3], expected: [f32; 3], tol: f32) {
    for a in 0..3 {
        assert!(
            (actual[a] - expected[a]).abs() <= tol,
            "axis {a}: expected {expected:?}, got {actual:?} (tolerance {tol})"
        );
    }
}

#[track_caller]
pub fn close_slice(actual: &[f32], expected: &[f32], tol: f32) {
    assert_eq!(actual.len(), expected.len(), "lengths differ");
    for (i, (a, e)) in actual.iter().zip(expected).enumerate() {
        assert!(
            (a - e).abs() <= tol,
            "index {i}: expected {expected:?}, got {actual:?} (tolerance {tol})"
        );
    }
}

/// Distance on the circle of period 2 (normalized periodic axes over [-1, 1]).
pub fn wrapped(a: f32, b: f32) -> f32 {
    let d = (a - b).abs() % 2.0;
    d.min(2.0 - d)
}

pub fn ax(lo: f32, hi: f32, n: usize) -> Axis {
    Axis::new(lo, hi, n).unwrap()
}

/// x: -1, 0, 1; y: 0, 1; z: -2, -1, 0, 1, 2. Shape [3, 2, 5], flat = (ix * 2 + iy) * 5 + iz.
pub fn grid_325() -> Grid3 {
    Grid3::new([ax(-1.0, 1.0, 3), ax(0.0, 1.0, 2), ax(-2.0, 2.0, 5)])
}

/// x periodic -1..1 in 9 bins (step 0.25), y 0..1 in 2 bins, z periodic -1..1 in 3 bins.
/// Shape [9, 2, 3], flat = (ix * 2 + iy) * 3 + iz.
pub fn grid_periodic() -> Grid3 {
    Grid3::new([
        ax(-1.0, 1.0, 9).periodic(true),
        ax(0.0, 1.0, 2),
        ax(-1.0, 1.0, 3).periodic(true),
    ])
}

pub fn scratch() -> TopK<64, 16> {
    TopK::new()
}

/// z_i = ((7 i) mod 11) / 5 - 1 on grid_325 (python: the same formula in f64).
pub fn ramp_325() -> Vec<f32> {
    (0..30).map(|i| ((i * 7) % 11) as f32 / 5.0 - 1.0).collect()
}

/// x: -1, 0, 1; y: 0, 1; z: -1, 1. Shape [3, 2, 2].
pub fn grid_322() -> Grid3 {
    Grid3::new([ax(-1.0, 1.0, 3), ax(0.0, 1.0, 2), ax(-1.0, 1.0, 2)])
}

/// A 7-D `xyz rpy g` spec with non-trivial stats.
/// trans: padded(0.2) in 5 bins per axis -> -1.2, -0.6, 0, 0.6, 1.2;
/// rot: periodic -1..1 in 5 bins -> -1, -0.5, 0, 0.5, 1.
pub fn spec7() -> HeadSpec {
    HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G)
        .norm([
            AxisNorm::new(-0.5, 1.5).unwrap(),
            AxisNorm::new(-1.0, 1.0).unwrap(),
            AxisNorm::new(0.0, 2.0).unwrap(),
            AxisNorm::new(-0.2, 0.2).unwrap(),
            AxisNorm::new(-0.1, 0.3).unwrap(),
            AxisNorm::new(-3.0, 3.0).unwrap(),
            AxisNorm::IDENTITY,
        ])
        .trans_shape([5, 5, 5])
        .rot_grid(Grid3::cube(ax(-1.0, 1.0, 5).periodic(true), [5, 5, 5]).unwrap())
        .sigma_rot(0.2)
        .chunk(2)
        .input_dim(4)
        .widths(3, 1, 2, 5)
        .build()
        .unwrap()
}

/// The tiny head: xyz g, trans grid 2x1x1, T = 2, in 3, hidden 2, 1 block, trans hidden 2,
/// one gripper logit: 39 parameters.
pub fn tiny_spec(input: InputMode) -> HeadSpec {
    tiny_builder(input).build().unwrap()
}

pub fn tiny_builder(input: InputMode) -> HeadSpecBuilder {
    HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_G)
        .trans_grid(Grid3::cube(ax(-1.0, 1.0, 1), [2, 1, 1]).unwrap())
        .pad(0.0)
        .chunk(2)
        .input(input)
        .input_dim(3)
        .widths(2, 1, 2, 0)
}

/// A 7-D tiny head: rot grid 1x2x1 via rot hidden 1, two gripper bins.
pub fn tiny_spec7(input: InputMode) -> HeadSpec {
    tiny_builder(input)
        .layout(ActionLayout::XYZ_RPY_G)
        .rot_grid(Grid3::cube(ax(-1.0, 1.0, 1).periodic(true), [1, 2, 1]).unwrap())
        .grip_bins(2)
        .widths(2, 2, 2, 1)
        .build()
        .unwrap()
}

pub fn ref_ln(x: &[f64], g: &[f64], b: &[f64]) -> Vec<f64> {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    let inv = 1.0 / (var + 1e-5).sqrt();
    x.iter()
        .zip(g)
        .zip(b)
        .map(|((x, g), b)| (x - mean) * inv * g + b)
        .collect()
}

/// PyTorch Linear: `W` is [out, in] row-major.
pub fn ref_linear(w: &[f64], b: &[f64], x: &[f64], relu: bool) -> Vec<f64> {
    b.iter()
        .enumerate()
        .map(|(o, bo)| {
            let v: f64 = x
                .iter()
                .enumerate()
                .map(|(i, xi)| w[o * x.len() + i] * xi)
                .sum::<f64>()
                + bo;
            if relu {
                v.max(0.0)
            } else {
                v
            }
        })
        .collect()
}

/// p_i = ((5 i + 5) mod 13) / 6.5 - 0.6 (chosen so that some pre-activations are negative).
pub fn tiny_params(n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 5 + 5) % 13) as f32 / 6.5 - 0.6)
        .collect()
}

/// f_j = ((13 j) mod 7) / 3 - 1.
pub fn tiny_features(n: usize) -> Vec<f32> {
    (0..n).map(|j| ((j * 13) % 7) as f32 / 3.0 - 1.0).collect()
}

pub fn run_forward(head: &Head<'_>, features: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let s = head.spec();
    let mut scratch = vec![0.0; s.scratch_len()];
    let mut t = vec![0.0; s.chunk() * s.trans_bins()];
    let mut r = vec![0.0; s.chunk() * s.rot_bins()];
    let mut g = vec![0.0; s.chunk() * s.grip_bins()];
    head.forward(
        features,
        &mut scratch,
        LogitsMut {
            trans: &mut t,
            rot: &mut r,
            grip: &mut g,
        },
    )
    .unwrap();
    (t, r, g)
}

/// Recomputes the stored CRC of a (possibly forged) file.
pub fn reseal(bytes: &mut [u8]) {
    let c = crc32(&[&bytes[..24], &bytes[PREAMBLE..]]);
    bytes[24..28].copy_from_slice(&c.to_le_bytes());
}

pub fn encoded(spec: &HeadSpec, params: &[f32]) -> Vec<u8> {
    let mut bytes = vec![0u8; format::encoded_len(spec).unwrap()];
    let n = format::encode_into(spec, params, &mut bytes).unwrap();
    assert_eq!(n, bytes.len());
    bytes
}

/// CRC-32 (ISO-HDLC, the zlib one), bitwise, written out so the test can forge files.
pub fn crc32(parts: &[&[u8]]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for part in parts {
        for &b in *part {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 != 0 {
                    (crc >> 1) ^ 0xEDB8_8320
                } else {
                    crc >> 1
                };
            }
        }
    }
    !crc
}

/// A byte buffer whose `bytes()` start at a chosen address remainder mod 4.
pub struct Placed {
    buf: Vec<u8>,
    start: usize,
    len: usize,
}

impl Placed {
    pub fn new(data: &[u8], misalign: usize) -> Self {
        let mut buf = vec![0u8; data.len() + 8];
        let base = buf.as_ptr() as usize;
        let start = (4 - base % 4) % 4 + misalign;
        buf[start..start + data.len()].copy_from_slice(data);
        Placed {
            buf,
            start,
            len: data.len(),
        }
    }

    pub fn bytes(&self) -> &[u8] {
        &self.buf[self.start..self.start + self.len]
    }
}
