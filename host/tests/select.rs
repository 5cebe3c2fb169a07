#![allow(clippy::unwrap_used, clippy::indexing_slicing)]
//! Two-pass selection against a full sort: the same values bit for bit, for every rank, on
//! ties, signed zeros, constant columns, extremes and subnormals.

use actionmap_core::synth::Rng;
use actionmap_host::select::select;

fn sorted_column(values: &[f32], columns: usize, c: usize) -> Vec<f32> {
    let mut col: Vec<f32> = values.iter().copied().skip(c).step_by(columns).collect();
    col.sort_by(f32::total_cmp);
    col
}

fn check(values: &[f32], columns: usize, ranks: &[u64]) {
    let got = select(columns, ranks, |feed| {
        for (j, &v) in values.iter().enumerate() {
            feed(j % columns, v);
        }
    });
    for (c, col) in got.iter().enumerate() {
        let sorted = sorted_column(values, columns, c);
        for (&r, v) in ranks.iter().zip(col) {
            let want = sorted.get(r as usize).map(|x| x.to_bits());
            assert_eq!(v.map(f32::to_bits), want, "column {c}, rank {r}");
        }
    }
}

#[test]
fn every_rank_matches_a_sort() {
    let mut rng = Rng::new(7);
    let mut values: Vec<f32> = (0..3000)
        .map(|i| match i % 10 {
            0 => 0.0,
            1 => -0.0,
            2 => 1e-42,
            3 => -f32::MAX,
            4 => f32::MAX,
            5 => 0.5,
            _ => (rng.next_u64() % 2001) as f32 / 1000.0 - 1.0,
        })
        .collect();
    // A constant column: every rank lands in one bucket of both passes.
    for v in values.iter_mut().skip(2).step_by(3) {
        *v = 0.25;
    }
    let ranks: Vec<u64> = (0..1000).collect();
    check(&values, 3, &ranks);
}

#[test]
fn ranks_past_the_end_are_none_and_no_values_give_none() {
    check(&[1.0, -1.0, 3.0], 1, &[0, 2, 3, 100]);
    let none = select(2, &[0], |_| {});
    assert_eq!(none, vec![vec![None], vec![None]]);
}
