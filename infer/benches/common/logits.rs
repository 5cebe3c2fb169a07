//! The decode benchmark's logits, generated deterministically in one place.
//!
//! Shared by `benches/decode.rs` (which times the Rust decoders on them) and
//! `examples/bench_logits.rs` (which writes them as raw little-endian f32 files for
//! `bench/decode_numpy.py` and `bench/decode_torch.py`), both through `#[path]`, so Rust, numpy
//! and PyTorch decode the very same numbers. Nothing here is part of the library.

use actionmap_core::{ActionLayout, Axis, Decoder, Grid3, HeadKind, HeadSpec};

/// LIBERO/OFT translation grid shape (row-major).
pub const TRANS: [usize; 3] = [48, 48, 24];
/// LIBERO/OFT rotation grid shape.
pub const ROT: [usize; 3] = [24, 24, 24];
/// Translation voxels, 55,296.
pub const TRANS_BINS: usize = TRANS[0] * TRANS[1] * TRANS[2];
/// Rotation voxels, 13,824.
pub const ROT_BINS: usize = ROT[0] * ROT[1] * ROT[2];
/// Translation grid bounds (pad 0.2 around [-1, 1]).
pub const TRANS_LO_HI: (f32, f32) = (-1.2, 1.2);
/// Rotation grid bounds.
pub const ROT_LO_HI: (f32, f32) = (-1.0, 1.0);
/// Slots in one action chunk.
pub const CHUNK: usize = 8;
/// The default decoder's k and temperature (`topk:10:1.0`).
pub const K: usize = 10;
/// Softmax temperature of the default decoder.
pub const T: f32 = 1.0;
/// Random translation heatmaps used to measure the fast-exp decoding error.
pub const FAST_EXP_HEATMAPS: usize = 300;

/// How the logits of a case are ordered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ordering {
    /// Gaussian noise plus one peaked blob at a random voxel: what a trained head emits.
    Random,
    /// Strictly increasing with the flat index (the best voxels come last).
    Ascending,
    /// Strictly decreasing with the flat index.
    Descending,
    /// Every logit equal: every voxel ties, the lowest indices must win.
    Equal,
    /// Pure Gaussian noise, N(0, 1): an untrained or uncertain head, no peak to screen by.
    Noise,
}

impl Ordering {
    /// Every case, random first.
    pub const ALL: [Ordering; 5] = [
        Ordering::Random,
        Ordering::Ascending,
        Ordering::Descending,
        Ordering::Equal,
        Ordering::Noise,
    ];

    /// The case's name, as used in file and benchmark names.
    pub fn name(self) -> &'static str {
        match self {
            Ordering::Random => "random",
            Ordering::Ascending => "ascending",
            Ordering::Descending => "descending",
            Ordering::Equal => "equal",
            Ordering::Noise => "noise",
        }
    }
}

pub use actionmap_core::synth::Rng;

/// Fills `out` (a row-major heatmap of `shape`) with Gaussian noise plus a blob of height 8 and
/// a width of 1.5 voxels at a random voxel.
pub fn random_heatmap(rng: &mut Rng, shape: [usize; 3], out: &mut [f32]) {
    let center = shape.map(|n| rng.uniform() * n as f32);
    let inv = 1.0 / (2.0 * 1.5 * 1.5);
    let [_, ny, nz] = shape;
    for (flat, z) in out.iter_mut().enumerate() {
        let i = [flat / (ny * nz), (flat / nz) % ny, flat % nz];
        let d2: f32 = i
            .iter()
            .zip(center)
            .map(|(&i, c)| (i as f32 - c) * (i as f32 - c))
            .sum();
        *z = rng.normal() + 8.0 * (-d2 * inv).exp();
    }
}

/// Fills one heatmap of a case; `seed` picks the random heatmap.
pub fn fill(ordering: Ordering, seed: u64, shape: [usize; 3], out: &mut [f32]) {
    let n = out.len().max(1) as f32;
    match ordering {
        Ordering::Random => random_heatmap(&mut Rng::new(seed), shape, out),
        Ordering::Ascending => {
            for (i, z) in out.iter_mut().enumerate() {
                *z = 8.0 * i as f32 / n;
            }
        }
        Ordering::Descending => {
            for (i, z) in out.iter_mut().enumerate() {
                *z = 8.0 * (n - 1.0 - i as f32) / n;
            }
        }
        Ordering::Equal => out.iter_mut().for_each(|z| *z = 0.5),
        Ordering::Noise => {
            let mut rng = Rng::new(seed ^ 0x006e_6f69_7365);
            out.iter_mut().for_each(|z| *z = rng.normal());
        }
    }
}

/// The logits of one case: `CHUNK` slots of translation, rotation and gripper, row-major.
#[derive(Debug, Clone)]
pub struct Case {
    /// `CHUNK * TRANS_BINS` translation logits.
    pub trans: Vec<f32>,
    /// `CHUNK * ROT_BINS` rotation logits.
    pub rot: Vec<f32>,
    /// `CHUNK` gripper logits.
    pub grip: Vec<f32>,
}

impl Case {
    /// Generates the case (deterministic: the same numbers on every run and machine).
    pub fn new(ordering: Ordering) -> Case {
        let mut trans = vec![0.0; CHUNK * TRANS_BINS];
        let mut rot = vec![0.0; CHUNK * ROT_BINS];
        let mut grip = vec![0.0; CHUNK];
        let mut grip_rng = Rng::new(0x6772_6970);
        for (s, ((t, r), g)) in trans
            .chunks_exact_mut(TRANS_BINS)
            .zip(rot.chunks_exact_mut(ROT_BINS))
            .zip(grip.iter_mut())
            .enumerate()
        {
            let s = s as u64;
            fill(ordering, 1000 + 2 * s, TRANS, t);
            fill(ordering, 1001 + 2 * s, ROT, r);
            *g = match ordering {
                Ordering::Random | Ordering::Noise => 3.0 * grip_rng.normal(),
                Ordering::Ascending => 1.0,
                Ordering::Descending => -1.0,
                Ordering::Equal => 0.0,
            };
        }
        Case { trans, rot, grip }
    }

    /// Slot `s`'s translation, rotation and gripper logits.
    pub fn slot(&self, s: usize) -> (&[f32], &[f32], &[f32]) {
        let t = self.trans.chunks_exact(TRANS_BINS).nth(s).unwrap_or(&[]);
        let r = self.rot.chunks_exact(ROT_BINS).nth(s).unwrap_or(&[]);
        let g = self.grip.chunks_exact(1).nth(s).unwrap_or(&[]);
        (t, r, g)
    }
}

/// The benchmarked head: `xyz rpy g`, LIBERO grids, identity normalization (so the decoded
/// action is in normalized units, what the numpy script computes), default decoder.
pub fn libero_spec() -> Result<HeadSpec, actionmap_core::Error> {
    let trans = Axis::new(TRANS_LO_HI.0, TRANS_LO_HI.1, 1)?;
    let rot = Axis::new(ROT_LO_HI.0, ROT_LO_HI.1, 1)?;
    HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G)
        .trans_grid(Grid3::cube(trans, TRANS)?)
        .rot_grid(Grid3::cube(rot, ROT)?)
        .pad(0.2)
        .decoder("topk:10:1.0".parse::<Decoder>()?)
        .chunk(CHUNK)
        .input_dim(64)
        .widths(64, 2, 64, 64)
        .build()
}
