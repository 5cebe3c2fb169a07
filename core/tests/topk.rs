//! Top-k selection over many chunks against a stable sort, and its non-finite checks.
#![allow(clippy::unwrap_used, clippy::indexing_slicing)]

use actionmap_core::TopK;

/// The first `k` indices of a stable descending sort.
fn reference(z: &[f32], k: usize) -> Vec<u32> {
    let mut idx: Vec<u32> = (0..z.len() as u32).collect();
    // partial_cmp, not total_cmp: the selection treats -0 and +0 as equal.
    idx.sort_by(|&a, &b| {
        let (x, y) = (z[a as usize], z[b as usize]);
        y.partial_cmp(&x).unwrap().then(a.cmp(&b))
    });
    idx.truncate(k);
    idx
}

/// Many chunks (the LIBERO grid has 216): orderings, ties, and chunk tables too small for
/// the input, against a stable sort.
#[test]
fn selection_over_many_chunks_equals_a_stable_sort() {
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let mut top = TopK::<1024, 4096>::new();
    let mut small = TopK::<64, 8>::new();
    for case in 0..48 {
        let n = [300, 4_000, 13_824, 55_296][case / 6 % 4] + (next() % 700) as usize;
        let z: Vec<f32> = (0..n)
            .map(|i| match case % 6 {
                0 => (next() % 2000) as f32 / 16.0 - 60.0,
                1 => [0.0, -0.0, 1.0, -2.0][(next() % 4) as usize],
                2 => i as f32,
                3 => -(i as f32),
                4 => 0.5,
                _ => (i / (1 + case)) as f32,
            })
            .collect();
        for k in [1, 2, 10, 31, 33, 100, 1000] {
            let want = reference(&z, k.min(n));
            let got: Vec<u32> = top
                .select_sorted(&z, k.min(n))
                .unwrap()
                .iter()
                .map(|c| c.index)
                .collect();
            assert_eq!(got, want, "n {n}, k {k}, case {case}");
            if k <= 64 {
                let got: Vec<u32> = small
                    .select_sorted(&z, k)
                    .unwrap()
                    .iter()
                    .map(|c| c.index)
                    .collect();
                assert_eq!(got, want, "M = 8, n {n}, k {k}, case {case}");
            }
        }
    }
}

#[test]
fn selection_rejects_any_non_finite_logit() {
    let mut top = TopK::<16, 4096>::new();
    let mut z = std::vec![1.0f32; 5_000];
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        for at in [0, 17, 4_095, 4_999] {
            z[at] = bad;
            assert!(top.select(&z, 3).is_err(), "{bad} at {at}");
            z[at] = 1.0;
        }
    }
    // Finite logits whose sum overflows are fine.
    let z = std::vec![3.0e38f32; 5_000];
    assert_eq!(top.select_sorted(&z, 2).unwrap()[1].index, 1);
}
