//! Top-k selection over many chunks against a stable sort, and its non-finite checks.
#![allow(clippy::unwrap_used, clippy::indexing_slicing, clippy::panic)]

use actionmap_core::topk::{argmax, TopK};
use actionmap_core::Error;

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

#[test]
fn topk_select_hand_cases() {
    let z = [0.5f32, 3.0, -1.0, 3.0, 2.0];
    let mut top = TopK::<4, 16>::new();
    let idx: Vec<u32> = top
        .select_sorted(&z, 3)
        .unwrap()
        .iter()
        .map(|c| c.index)
        .collect();
    assert_eq!(idx, [1, 3, 4]);
    assert_eq!(top.selected().len(), 3);
    let mut unsorted: Vec<u32> = top.select(&z, 4).unwrap().iter().map(|c| c.index).collect();
    unsorted.sort_unstable();
    assert_eq!(unsorted, [0, 1, 3, 4]);
    assert_eq!(
        top.select(&z, 0).map(|_| ()),
        Err(Error::InvalidParameter {
            name: "k",
            value: 0.0
        })
    );
    assert_eq!(
        top.select(&z, 5).map(|_| ()),
        Err(Error::TopKTooLarge { k: 5, max: 4 })
    );
    assert_eq!(
        top.select(&z[..2], 3).map(|_| ()),
        Err(Error::TopKTooLarge { k: 3, max: 2 })
    );
    assert_eq!(
        Error::TopKTooLarge { k: 5, max: 4 }.to_string(),
        "top-k: k = 5 exceeds the maximum 4"
    );
    assert!(matches!(
        top.select(&[1.0, f32::NAN], 1),
        Err(Error::NonFinite { index: 1, .. })
    ));
    // Ties across chunks of 256: 1000 zeros (four chunks) with a 1 at 700 (the third) ->
    // [700, 0, 1, 2]: the zeros of the first chunk beat the equal ones of the third.
    let mut z = vec![0.0f32; 1000];
    z[700] = 1.0;
    let idx: Vec<u32> = top
        .select_sorted(&z, 4)
        .unwrap()
        .iter()
        .map(|c| c.index)
        .collect();
    assert_eq!(idx, [700, 0, 1, 2]);
    // Ascending ramp of 600 (chunks 0..256, 256..512, 512..600): the last four, best first.
    let z: Vec<f32> = (0..600).map(|i| i as f32).collect();
    let idx: Vec<u32> = top
        .select_sorted(&z, 4)
        .unwrap()
        .iter()
        .map(|c| c.index)
        .collect();
    assert_eq!(idx, [599, 598, 597, 596]);
    assert_eq!(argmax(&z), Ok(599));
    assert!(argmax(&[]).is_err());
    assert!(matches!(
        argmax(&[0.0, f32::INFINITY]),
        Err(Error::NonFinite { index: 1, .. })
    ));
}

/// The resumable pass, at any budget, ends in the one-shot selection: the same entries in the
/// same heap order, and the same error for a non-finite logit.
#[test]
fn resumable_selection_equals_the_one_shot_at_any_budget() {
    let mut rng = actionmap_core::synth::Rng::new(3);
    let mut one = TopK::<64, 256>::new();
    let mut split = TopK::<64, 256>::new();
    for n in [1, 255, 256, 1000, 6912, 55_296, 70_000] {
        let z: Vec<f32> = (0..n).map(|_| rng.normal()).collect();
        let asc: Vec<f32> = (0..n).map(|i| i as f32).collect();
        for z in [&z, &asc] {
            for k in [1, 10, 16, 64] {
                let k = k.min(n);
                let want = one.select(z, k).unwrap().to_vec();
                for bins in [0, 1, 256, 700, 4096, usize::MAX] {
                    split.start(z.len(), k).unwrap();
                    let mut steps = 0;
                    while !split.advance(z, bins).unwrap() {
                        steps += 1;
                        assert!(steps < 10_000);
                    }
                    assert!(split.is_done());
                    assert_eq!(split.selected(), &want[..], "n {n}, k {k}, bins {bins}");
                }
            }
        }
        let mut bad = z.clone();
        bad[n - 1] = f32::NAN;
        let want = one.select(&bad, 1).unwrap_err();
        assert_eq!(
            want,
            Error::NonFinite {
                what: actionmap_core::error::What::Logits,
                index: n - 1
            }
        );
        split.start(n, 1).unwrap();
        let got = loop {
            match split.advance(&bad, 300) {
                Ok(false) => continue,
                Ok(true) => panic!("a NaN selected"),
                Err(e) => break e,
            }
        };
        assert_eq!(got, want);
        // A failed pass must be started again.
        assert!(split.advance(&bad, 300).is_err());
    }
    let z = [1.0f32; 300];
    assert!(split.advance(&z, 256).is_err(), "not started");
    split.start(300, 2).unwrap();
    assert!(matches!(
        split.advance(&z[..299], 256),
        Err(Error::Length {
            expected: 300,
            actual: 299,
            ..
        })
    ));
    assert!(matches!(
        split.start(300, 0),
        Err(Error::InvalidParameter { .. })
    ));
    assert!(matches!(
        split.start(3, 4),
        Err(Error::TopKTooLarge { k: 4, max: 3 })
    ));
}
