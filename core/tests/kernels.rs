#![allow(clippy::indexing_slicing)]
//! The portable kernels against their definitions written out element by element: the chunk
//! maxima are each piece's largest element, the screened blocks those holding an element at or
//! above the bar, and the exponential sums add element `i` to lane
//! `i % 8` in order (the contract every CPU-specific kernel is pinned to), bit for bit.

use actionmap_core::kernels::{Kernels, Portable};
use actionmap_core::math::{exp_fast, Lanes, LANES};
use actionmap_core::synth::Rng;

/// The sums one element at a time.
fn exp_sums_by_element(z: &[f32], m: f32, acc: &mut Lanes, acc_z: &mut Lanes) {
    for (i, &x) in z.iter().enumerate() {
        let e = exp_fast(x - m);
        acc.0[i % LANES] += e;
        acc_z.0[i % LANES] += if e > 0.0 { e * (x - m) } else { 0.0 };
    }
}

#[test]
fn exp_sums_add_each_element_to_its_lane_in_order() {
    let mut rng = Rng::new(7);
    for n in [0, 1, 7, 8, 9, 255, 256, 257, 1000, 4099] {
        let z: Vec<f32> = (0..n).map(|_| 5.0 * rng.normal()).collect();
        let top = z.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
        // The maximum, far above it (underflow, the clamp's low end) and below it (overflow).
        for m in [top, top + 87.4, top + 200.0, top - 100.0] {
            let (mut a, mut az) = (Lanes([0.25; 8]), Lanes([-1.0; 8]));
            let (mut b, mut bz) = (a, az);
            Portable.exp_fast_sums(&z, m, &mut a, &mut az);
            exp_sums_by_element(&z, m, &mut b, &mut bz);
            let bits = |l: &Lanes| l.0.map(f32::to_bits);
            assert_eq!(bits(&a), bits(&b), "n {n}, m {m}");
            assert_eq!(bits(&az), bits(&bz), "n {n}, m {m}");
            // The normalizer alone sums the same lanes.
            let mut c = Lanes([0.25; 8]);
            Portable.exp_fast_sum(&z, m, &mut c);
            assert_eq!(bits(&c), bits(&b), "n {n}, m {m}");
        }
    }
}

#[test]
fn exp_sums_in_pieces_of_whole_lanes_equal_one_pass() {
    let mut rng = Rng::new(8);
    let z: Vec<f32> = (0..1003).map(|_| 3.0 * rng.normal()).collect();
    let (mut a, mut az) = (Lanes::default(), Lanes::default());
    Portable.exp_fast_sums(&z, 2.0, &mut a, &mut az);
    let (mut b, mut bz) = (Lanes::default(), Lanes::default());
    for piece in z.chunks(8 * 13) {
        Portable.exp_fast_sums(piece, 2.0, &mut b, &mut bz);
    }
    assert_eq!(a, b);
    assert_eq!(az, bz);
}

#[test]
fn chunk_maxima_are_each_pieces_largest_element() {
    let mut rng = Rng::new(9);
    let z: Vec<f32> = (0..1000).map(|_| rng.normal()).collect();
    for chunk in [16, 32, 256] {
        let mut got = vec![0.0; z.len().div_ceil(chunk)];
        assert!(Portable.chunk_maxima(&z, chunk, &mut got));
        let want: Vec<f32> = z
            .chunks(chunk)
            .map(|c| c.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b)))
            .collect();
        assert_eq!(got, want, "chunk {chunk}");
    }
}

#[test]
fn blocks_reaching_are_the_blocks_holding_an_element_at_or_above_the_bar() {
    let mut rng = Rng::new(10);
    for n in [0, 5, 16, 100, 1024, 1030, 2000] {
        let z: Vec<f32> = (0..n).map(|_| rng.normal()).collect();
        for bar in [-0.5, 0.0, 1.0, 2.5] {
            let want = z
                .chunks(16)
                .take(64)
                .enumerate()
                .filter(|(_, b)| b.iter().any(|&x| x >= bar))
                .fold(0u64, |m, (i, _)| m | 1 << i);
            assert_eq!(Portable.blocks_reaching(&z, bar), want, "n {n}, bar {bar}");
        }
    }
    // A tie with the bar counts.
    assert_eq!(Portable.blocks_reaching(&[0.0, 1.0, 0.0], 1.0), 1);
}
