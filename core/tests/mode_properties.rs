#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Property tests of the mode-seeking and chain decoders (proptest): the mode choice does not
//! depend on the candidates' order, reduces to top-k on one blob, never mixes two separated
//! blobs, the chain finds the least-cost sequence, and adversarial orderings at realistic sizes
//! stay within the structural bounds.

use actionmap_core::coherence::{choose, MAX_SLOTS};
use actionmap_core::math::Exp;
use actionmap_core::mode::{distance2, neighbour_reach, MAX_MODES};
use actionmap_core::synth::{self, Order, Rng};
use actionmap_core::topk::{Cand, TopK};
use actionmap_core::{Axis, Decoder, Grid3, ModeParams, Modes};
use proptest::prelude::*;

type Scratch = TopK<1024, 64>;

fn grid() -> impl Strategy<Value = Grid3> {
    ([2usize..9, 2..9, 1..5], any::<bool>()).prop_map(|(n, periodic)| {
        let x = Axis::new(-1.2, 1.2, n[0]).unwrap().periodic(periodic);
        let rest = Axis::new(-1.2, 1.2, n[1]).unwrap();
        Grid3::new([x, rest, Axis::new(-1.2, 1.2, n[2]).unwrap()])
    })
}

fn params() -> impl Strategy<Value = ModeParams> {
    (
        1u16..80,
        0.05f32..1.5,
        0.05f32..4.0,
        prop_oneof![Just(Exp::Exact), Just(Exp::Fast)],
    )
        .prop_map(|(k, radius, temperature, exp)| ModeParams {
            k,
            radius,
            temperature,
            exp,
        })
}

fn logits(g: &Grid3) -> impl Strategy<Value = Vec<f32>> {
    prop_oneof![
        prop::collection::vec(-10.0f32..10.0, g.bins()),
        prop::collection::vec(prop::sample::select(vec![-1.0f32, 0.0, 2.5]), g.bins()),
    ]
}

fn grid_and_logits() -> impl Strategy<Value = (Grid3, Vec<f32>)> {
    grid().prop_flat_map(|g| (Just(g), logits(&g)))
}

/// Two blobs at points `a` and `b` of a 24x24x12 grid (`sigma` 0.1), the second weaker by
/// `gap` logits.
fn two_blobs(g: &Grid3, a: [f32; 3], b: [f32; 3], gap: f32) -> Vec<f32> {
    let (mut za, mut zb) = (vec![0.0; g.bins()], vec![0.0; g.bins()]);
    let mut rng = Rng::new(1);
    synth::blob_logits(g, a, 0.1, 0.0, &mut rng, &mut za).unwrap();
    synth::blob_logits(g, b, 0.1, 0.0, &mut rng, &mut zb).unwrap();
    za.iter()
        .zip(&zb)
        .map(|(&x, &y)| x.exp().max((y - gap).exp()).max(1e-30).ln())
        .collect()
}

/// The brute-force least chain cost over every sequence of modes.
fn brute_force(g: &Grid3, slots: &[Modes], smooth: f32) -> f32 {
    let n: Vec<usize> = slots.iter().map(|m| m.as_slice().len()).collect();
    let mut idx = vec![0usize; slots.len()];
    let mut best = f32::INFINITY;
    loop {
        best = best.min(cost(g, slots, smooth, &idx));
        let mut t = 0;
        while t < idx.len() {
            idx[t] += 1;
            if idx[t] < n[t] {
                break;
            }
            idx[t] = 0;
            t += 1;
        }
        if t == idx.len() {
            return best;
        }
    }
}

fn cost(g: &Grid3, slots: &[Modes], smooth: f32, idx: &[usize]) -> f32 {
    let mut c = 0.0;
    for (t, (&i, m)) in idx.iter().zip(slots).enumerate() {
        let mode = m.as_slice()[i];
        c -= mode.log_share;
        if t > 0 {
            let p = slots[t - 1].as_slice()[idx[t - 1]].point;
            c += distance2(g, mode.point, p) / (2.0 * smooth * smooth);
        }
    }
    c
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn modes_do_not_depend_on_the_candidate_order(
        (g, z) in grid_and_logits(),
        p in params(),
        seed in any::<u64>(),
    ) {
        let mut s = Scratch::new();
        let k = usize::from(p.k).min(z.len());
        let sel: Vec<Cand> = s.select(&z, k).unwrap().to_vec();
        let reference = p.cluster(&g, &mut sel.clone());
        let mut shuffled = sel.clone();
        let mut rng = Rng::new(seed);
        for i in (1..shuffled.len()).rev() {
            shuffled.swap(i, (rng.next_u64() % (i as u64 + 1)) as usize);
        }
        prop_assert_eq!(p.cluster(&g, &mut shuffled), reference);
        prop_assert_eq!(p.modes(&g, &z, &mut s).unwrap(), reference);
    }

    #[test]
    fn every_mode_lies_within_its_radius_of_its_peak_and_shares_add_up(
        (g, z) in grid_and_logits(),
        p in params(),
    ) {
        let mut s = Scratch::new();
        let modes = p.modes(&g, &z, &mut s).unwrap();
        let m = modes.as_slice();
        prop_assert!(!m.is_empty() && m.len() <= MAX_MODES);
        let k = usize::from(p.k).min(z.len());
        prop_assert!(m.iter().map(|m| usize::from(m.bins)).sum::<usize>() <= k);
        let shares: f32 = m.iter().map(|m| m.log_share.exp()).sum();
        prop_assert!(shares <= 1.0 + 1e-4, "{shares}");
        for w in m.windows(2) {
            prop_assert!(w[0].log_share >= w[1].log_share);
        }
        for mode in m {
            let peak = g.center(mode.peak as usize).unwrap();
            // A mean of points within the reach of the peak is within it (circular means on
            // a periodic axis stay within the arc of their points).
            let reach = p.radius.max(neighbour_reach(&g));
            let d = distance2(&g, mode.point, peak).sqrt();
            prop_assert!(d <= reach * 1.0001 + 1e-5, "{mode:?}: {d} > {reach}");
            prop_assert!(mode.point.iter().all(|v| v.is_finite()));
        }
        let strongest = Decoder::Mode(p).decode(&g, &z, &mut s).unwrap();
        prop_assert_eq!(strongest, m[0].point);
    }

    #[test]
    fn a_blob_between_bins_is_one_mode_whatever_the_radius(
        at in prop::array::uniform3(-0.9f32..0.9),
        radius in 0.01f32..0.3,
    ) {
        // 8 bins per axis over [-1.2, 1.2]: a step of 0.34, beyond every radius here.
        let g = Grid3::cube(Axis::padded(0.2, 1).unwrap(), [8, 8, 8]).unwrap();
        let mut z = vec![0.0; g.bins()];
        synth::blob_logits(&g, at, 0.15, 0.0, &mut Rng::new(2), &mut z).unwrap();
        let p = ModeParams { k: 8, radius, temperature: 1.0, exp: Exp::Exact };
        let modes = p.modes(&g, &z, &mut Scratch::new()).unwrap();
        prop_assert_eq!(modes.as_slice().len(), 1, "{:?}", modes);
    }

    #[test]
    fn one_blob_within_the_radius_decodes_as_topk(
        g in grid(),
        p in params(),
        at in prop::array::uniform3(-1.0f32..1.0),
        noise in 0.0f32..0.3,
    ) {
        let mut z = vec![0.0; g.bins()];
        synth::blob_logits(&g, at, 0.2, noise, &mut Rng::new(5), &mut z).unwrap();
        // A radius beyond the grid's diameter puts every bin in one cluster.
        let wide = ModeParams { radius: 10.0, ..p };
        let topk = Decoder::TopK { k: p.k, temperature: p.temperature, exp: p.exp };
        let mut s = Scratch::new();
        let a = Decoder::Mode(wide).decode(&g, &z, &mut s).unwrap();
        let b = topk.decode(&g, &z, &mut s).unwrap();
        for (x, y) in a.iter().zip(&b) {
            prop_assert!((x - y).abs() <= 1e-4, "{a:?} vs {b:?}");
        }
        prop_assert_eq!(wide.modes(&g, &z, &mut s).unwrap().as_slice().len(), 1);
    }

    #[test]
    fn two_separated_blobs_are_never_mixed(
        a in prop::array::uniform3(-0.9f32..0.9),
        dir in prop::array::uniform3(-1.0f32..1.0),
        gap in 0.0f32..3.0,
        radius in 0.15f32..0.35,
        k in 10u16..200,
    ) {
        let g = Grid3::cube(Axis::padded(0.2, 1).unwrap(), [24, 24, 12]).unwrap();
        let norm = dir.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-3);
        let reach = radius.max(neighbour_reach(&g));
        let sep = 2.0 * reach + 0.5;
        let b = [0, 1, 2].map(|i| (a[i] + sep * dir[i] / norm).clamp(-1.0, 1.0));
        let ab = distance2(&g, a, b).sqrt();
        prop_assume!(ab > 2.0 * reach + 0.4);
        let z = two_blobs(&g, a, b, gap);
        let p = ModeParams { k, radius, temperature: 1.0, exp: Exp::Exact };
        let u = Decoder::Mode(p).decode(&g, &z, &mut Scratch::new()).unwrap();
        // Within the reach (plus half a bin's diagonal, the peak bin's offset) of a blob.
        let reach = reach + 0.5 * neighbour_reach(&g);
        let (da, db) = (distance2(&g, u, a).sqrt(), distance2(&g, u, b).sqrt());
        prop_assert!(da.min(db) <= reach, "{u:?}: {da} from {a:?}, {db} from {b:?}");
        if gap > 0.7 {
            prop_assert!(da <= reach, "the stronger blob is at {a:?}, decoded {u:?}");
        }
    }

    #[test]
    fn the_chain_finds_the_least_cost_sequence(
        slots in prop::collection::vec(
            prop::collection::vec((-1.0f32..1.0, -4.0f32..0.0), 1..4), 1..5),
        smooth in 0.05f32..2.0,
        lone in 0usize..4,
    ) {
        let g = Grid3::cube(Axis::new(-1.0, 1.0, 21).unwrap(), [21, 1, 1]).unwrap();
        // Modes built through the public clustering: one candidate per mode, far apart.
        let mut all = Vec::new();
        for modes in &slots {
            let mut cands: Vec<Cand> = modes.iter().enumerate()
                .map(|(i, &(_, v))| Cand { value: v - i as f32 * 1e-3, index: (7 * i) as u32 })
                .collect();
            let p = ModeParams { k: 8, radius: 0.2, temperature: 1.0, exp: Exp::Exact };
            all.push(p.cluster(&g, &mut cands));
        }
        let mut picked = vec![0u8; all.len()];
        choose(&g, &all, smooth, None, &mut picked).unwrap();
        let idx: Vec<usize> = picked.iter().map(|&i| usize::from(i)).collect();
        for (m, &i) in all.iter().zip(&idx) {
            prop_assert!(i < m.as_slice().len());
        }
        let got = cost(&g, &all, smooth, &idx);
        let best = brute_force(&g, &all, smooth);
        prop_assert!(got <= best + 1e-4 * best.abs().max(1.0), "{got} > {best}");
        // A single slot: its strongest mode.
        let one = lone % all.len();
        let mut single = [0u8];
        choose(&g, &all[one..=one], smooth, None, &mut single).unwrap();
        prop_assert_eq!(single[0], 0);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(6))]

    #[test]
    fn adversarial_orderings_at_the_libero_grid_stay_within_bounds(
        order in prop::sample::select(Order::ALL.to_vec()),
        k in prop::sample::select(vec![1u16, 10, 64, 1024]),
        seed in any::<u64>(),
    ) {
        let g = Grid3::cube(Axis::padded(0.2, 1).unwrap(), [48, 48, 24]).unwrap();
        let mut z = vec![0.0; g.bins()];
        synth::ordered_logits(&g, order, &mut Rng::new(seed), &mut z).unwrap();
        let mut s = Box::new(TopK::<1024, 4096>::new());
        let p = ModeParams { k, radius: 0.3, temperature: 1.0, exp: Exp::Fast };
        let modes = p.modes(&g, &z, &mut s).unwrap();
        prop_assert!(!modes.as_slice().is_empty() && modes.as_slice().len() <= MAX_MODES);
        let slots = vec![modes; MAX_SLOTS];
        let mut picked = vec![0u8; MAX_SLOTS];
        choose(&g, &slots, 0.2, Some([0.0; 3]), &mut picked).unwrap();
        prop_assert!(picked.iter().all(|&i| usize::from(i) < modes.as_slice().len()));
        let u = Decoder::Mode(p).decode(&g, &z, &mut s).unwrap();
        prop_assert!(u.iter().all(|v| v.is_finite()));
    }
}
