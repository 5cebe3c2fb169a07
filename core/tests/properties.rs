#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Property tests of the core (proptest). Grids stay small (at most 6 bins per axis) so the
//! whole file runs in a few seconds in debug builds; only the top-k selection is also tried at
//! realistic sizes (up to a 64^3 grid), with few cases.

use actionmap_core::error::What;
use actionmap_core::math::Exp;
use actionmap_core::spec::HeadKind;
use actionmap_core::topk::{argmax, TopK};
use actionmap_core::{
    format, loss, ActionLayout, Axis, AxisNorm, Blob, Carry, ChainParams, Decoder, Error, Grid3,
    GripperMap, Head, HeadSpec, InputMode, LogitsMut, ModeParams, SlotLogits, ABLATION,
};
use proptest::prelude::*;
use proptest::sample::Index;

// ---------------------------------------------------------------------------------------------
// strategies
// ---------------------------------------------------------------------------------------------

fn axis(max_bins: usize, periodic: impl Strategy<Value = bool>) -> impl Strategy<Value = Axis> {
    (-3.0f32..1.0, 0.25f32..4.0, 1..=max_bins, periodic)
        .prop_map(|(lo, span, n, p)| Axis::new(lo, lo + span, n).unwrap().periodic(p))
}

fn grid(periodic: impl Strategy<Value = bool> + Clone) -> impl Strategy<Value = Grid3> {
    [
        axis(6, periodic.clone()),
        axis(6, periodic.clone()),
        axis(6, periodic),
    ]
    .prop_map(Grid3::new)
}

fn any_grid() -> impl Strategy<Value = Grid3> {
    grid(any::<bool>())
}

fn linear_grid() -> impl Strategy<Value = Grid3> {
    grid(Just(false))
}

/// Finite logits, sometimes drawn from a handful of values so that ties are common.
fn logits(n: usize) -> impl Strategy<Value = Vec<f32>> {
    prop_oneof![
        prop::collection::vec(-20.0f32..20.0, n),
        prop::collection::vec(prop::sample::select(vec![-1.0f32, 0.0, -0.0, 2.5]), n),
    ]
}

fn grid_and_logits(g: impl Strategy<Value = Grid3>) -> impl Strategy<Value = (Grid3, Vec<f32>)> {
    g.prop_flat_map(|g| (Just(g), logits(g.bins())))
}

fn exp() -> impl Strategy<Value = Exp> {
    prop_oneof![Just(Exp::Exact), Just(Exp::Fast)]
}

fn decoder() -> impl Strategy<Value = Decoder> {
    prop_oneof![
        (1u16..300, 0.01f32..10.0, exp()).prop_map(|(k, temperature, exp)| Decoder::TopK {
            k,
            temperature,
            exp
        }),
        (0.01f32..10.0, exp())
            .prop_map(|(temperature, exp)| Decoder::SoftArgmax { temperature, exp }),
        (1u16..300).prop_map(|k| Decoder::Mean { k }),
        Just(Decoder::Argmax),
        prop::sample::select(ABLATION.to_vec()),
        (1u16..300, 0.05f32..3.0, 0.01f32..10.0, exp()).prop_map(
            |(k, radius, temperature, exp)| {
                Decoder::Mode(ModeParams {
                    k,
                    radius,
                    temperature,
                    exp,
                })
            }
        ),
        (
            1u16..300,
            0.05f32..3.0,
            0.01f32..2.0,
            exp(),
            prop::sample::select(vec![Carry::Off, Carry::Mode, Carry::Ensemble,])
        )
            .prop_map(|(k, radius, smooth, exp, carry)| {
                Decoder::Chain(ChainParams {
                    modes: ModeParams {
                        k,
                        radius,
                        temperature: 1.0,
                        exp,
                    },
                    smooth,
                    carry,
                })
            }),
    ]
}

/// A float that is often NaN, infinite, subnormal, huge or zero (`proptest::num::f32::ANY`),
/// and otherwise an ordinary logit.
fn wild() -> impl Strategy<Value = f32> + Clone {
    prop_oneof![
        6 => proptest::num::f32::ANY,
        2 => -30.0f32..30.0,
        1 => prop::sample::select(vec![f32::MAX, -f32::MAX, 2e38, -1e38, 1e30, f32::MIN_POSITIVE]),
    ]
}

type Scratch = TopK<1024, 64>;

fn tol(axis: &Axis) -> f32 {
    1e-5 * axis.lo().abs().max(axis.hi().abs()).max(1.0)
}

/// Distance between two points of an axis, wrapped when it is periodic.
fn axis_dist(axis: &Axis, a: f32, b: f32) -> f32 {
    let d = (a - b).abs();
    if axis.is_periodic() {
        let p = axis.period();
        let d = d % p;
        d.min(p - d)
    } else {
        d
    }
}

fn first_non_finite(z: &[f32]) -> Option<usize> {
    z.iter().position(|v| !v.is_finite())
}

// ---------------------------------------------------------------------------------------------
// decoders
// ---------------------------------------------------------------------------------------------

proptest! {
    #![proptest_config(ProptestConfig::with_cases(192))]

    #[test]
    fn decoded_points_stay_inside_the_grid(
        (g, z) in grid_and_logits(any_grid()),
        d in decoder(),
    ) {
        let mut s = Scratch::new();
        for d in [d, Decoder::default(), Decoder::Argmax] {
            let u = d.decode(&g, &z, &mut s).unwrap();
            for (a, (&u, axis)) in u.iter().zip(g.axes()).enumerate() {
                prop_assert!(u.is_finite(), "{d}: axis {a}: {u}");
                prop_assert!(
                    u >= axis.lo() - tol(axis) && u <= axis.hi() + tol(axis),
                    "{d}: axis {a}: {u} outside [{}, {}]", axis.lo(), axis.hi()
                );
            }
            let c = d.confidence(&g, &z, &mut s).unwrap();
            prop_assert!((0.0..=1.0).contains(&c.entropy) && (0.0..=1.0).contains(&c.peak_mass), "{c:?}");
        }
    }

    #[test]
    fn topk_with_k_1_and_mean_1_equal_hard_argmax(
        (g, z) in grid_and_logits(any_grid()),
        t in 0.01f32..10.0,
        e in exp(),
    ) {
        let mut s = Scratch::new();
        let hard = Decoder::Argmax.decode(&g, &z, &mut s).unwrap();
        prop_assert_eq!(Some(hard), g.center(argmax(&z).unwrap()));
        for d in [Decoder::TopK { k: 1, temperature: t, exp: e }, Decoder::Mean { k: 1 }] {
            let u = d.decode(&g, &z, &mut s).unwrap();
            for (a, axis) in g.axes().iter().enumerate() {
                prop_assert!(
                    axis_dist(axis, u[a], hard[a]) <= tol(axis),
                    "{d}: {u:?} vs argmax {hard:?}"
                );
            }
        }
    }

    #[test]
    fn softargmax_tends_to_argmax_as_temperature_goes_to_zero(
        (g, mut z) in grid_and_logits(any_grid()),
        pick in any::<Index>(),
        gap in 1.0f32..5.0,
        t in 1e-3f32..2e-2,
    ) {
        // A unique maximum, `gap` above every other logit: the others weigh < 216 e^-50.
        let j = pick.index(z.len());
        let rest = z.iter().enumerate().filter(|&(i, _)| i != j).fold(-20.0f32, |m, (_, &v)| m.max(v));
        z[j] = rest + gap;
        let mut s = Scratch::new();
        let hard = g.center(j).unwrap();
        prop_assert_eq!(Decoder::Argmax.decode(&g, &z, &mut s).unwrap(), hard);
        let soft = Decoder::SoftArgmax { temperature: t, exp: Exp::Exact }.decode(&g, &z, &mut s).unwrap();
        for (a, axis) in g.axes().iter().enumerate() {
            prop_assert!(axis_dist(axis, soft[a], hard[a]) <= 1e-4 * axis.period().max(1.0),
                "T = {t}: {soft:?} vs {hard:?}");
        }
        // Tiny (even subnormal) temperatures never give NaN: they are refused or decode to
        // the argmax.
        for t in [1e-30f32, 1e-38, 1e-40, f32::from_bits(1)] {
            match (Decoder::SoftArgmax { temperature: t, exp: Exp::Exact }).decode(&g, &z, &mut s) {
                Ok(u) => for (a, axis) in g.axes().iter().enumerate() {
                    prop_assert!(axis_dist(axis, u[a], hard[a]) <= 1e-4 * axis.period().max(1.0),
                        "T = {t:e}: {u:?} vs {hard:?}");
                },
                Err(e) => prop_assert!(matches!(e, Error::InvalidParameter { .. }), "{e}"),
            }
        }
    }

    #[test]
    fn periodic_decoders_wrap_across_plus_minus_one(
        n in 8usize..=16,
        near_lo in 0usize..2,
        near_hi in 0usize..2,
        a in 0.0f32..3.0,
        b in 0.0f32..3.0,
        t in 0.05f32..1.0,
    ) {
        // Mass split between a bin near -1 and a bin near +1 of a periodic [-1, 1] axis: the
        // circular mean lies on the short arc through +-1, never near 0.
        let g = Grid3::new([
            Axis::new(-1.0, 1.0, n).unwrap().periodic(true),
            Axis::new(0.0, 1.0, 2).unwrap(),
            Axis::new(0.0, 1.0, 1).unwrap(),
        ]);
        let (i, j) = (near_lo, n - 1 - near_hi);
        let mut z = vec![-40.0f32; g.bins()];
        z[g.ravel([i, 1, 0]).unwrap()] = a;
        z[g.ravel([j, 1, 0]).unwrap()] = b;
        let x = g.axes()[0];
        let reach = axis_dist(&x, x.center(i), 1.0).max(axis_dist(&x, x.center(j), 1.0));
        let mut s = Scratch::new();
        for d in [
            Decoder::TopK { k: 2, temperature: t, exp: Exp::Exact },
            Decoder::SoftArgmax { temperature: t, exp: Exp::Exact },
            Decoder::Mean { k: 2 },
            Decoder::Argmax,
        ] {
            let u = d.decode(&g, &z, &mut s).unwrap();
            prop_assert!(axis_dist(&x, u[0], 1.0) <= reach + 1e-4, "{d}: {u:?}, reach {reach}");
            prop_assert!(u[0].abs() > 0.5, "{d}: {u:?}");
            prop_assert!((u[1] - 1.0).abs() < 1e-4, "{d}: {u:?}");
        }
    }

    #[test]
    fn decoders_on_wild_floats_give_typed_errors_or_finite_points(
        (g, z) in any_grid().prop_flat_map(|g| (Just(g), prop::collection::vec(wild(), g.bins()))),
        d in decoder(),
        t in proptest::num::f32::ANY,
    ) {
        let mut s = Scratch::new();
        let bad_t = Decoder::TopK { k: 3, temperature: t, exp: Exp::Exact };
        let bad_s = Decoder::SoftArgmax { temperature: t, exp: Exp::Fast };
        for d in [d, bad_t, bad_s] {
            match (d.validate(), first_non_finite(&z), d.decode(&g, &z, &mut s)) {
                // (Debug strings: the error may hold a NaN temperature, and NaN != NaN.)
                (Err(e), _, r) => prop_assert_eq!(format!("{r:?}"), format!("{:?}", Err::<[f32; 3], _>(e))),
                (Ok(()), Some(index), r) => {
                    prop_assert_eq!(r, Err(Error::NonFinite { what: What::Logits, index }));
                }
                (Ok(()), None, r) => {
                    let u = r.unwrap();
                    prop_assert!(u.iter().all(|v| v.is_finite()), "{d}: {u:?}");
                    for (a, axis) in g.axes().iter().enumerate() {
                        prop_assert!(u[a] >= axis.lo() - tol(axis) && u[a] <= axis.hi() + tol(axis));
                    }
                }
            }
            match d.confidence(&g, &z, &mut s) {
                Ok(c) => {
                    prop_assert!(first_non_finite(&z).is_none());
                    prop_assert!((0.0..=1.0).contains(&c.entropy), "{d}: {c:?}");
                    prop_assert!((0.0..=1.0).contains(&c.peak_mass), "{d}: {c:?}");
                }
                Err(e) => prop_assert!(
                    matches!(e, Error::NonFinite { .. } | Error::InvalidParameter { .. }),
                    "{e}"
                ),
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// top-k selection
// ---------------------------------------------------------------------------------------------

/// Indices of a stable descending sort (values desc, ties by lower index).
fn reference_order(z: &[f32]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..z.len()).collect();
    idx.sort_by(|&a, &b| z[b].partial_cmp(&z[a]).unwrap().then(a.cmp(&b)));
    idx
}

fn selection_input() -> impl Strategy<Value = Vec<f32>> {
    (1usize..=700, 0usize..6).prop_flat_map(|(n, kind)| match kind {
        0 => prop::collection::vec(-1e3f32..1e3, n).boxed(),
        // Many ties, +0 and -0 among them.
        1 => prop::collection::vec(prop::sample::select(vec![0.0f32, -0.0, 1.0, -2.0]), n).boxed(),
        2 => Just((0..n).map(|i| i as f32).collect()).boxed(),
        3 => Just((0..n).map(|i| -(i as f32)).collect()).boxed(),
        4 => (-5.0f32..5.0).prop_map(move |c| vec![c; n]).boxed(),
        // Ascending in steps with long runs of equal values across chunk boundaries.
        _ => (1usize..100)
            .prop_map(move |run| (0..n).map(|i| (i / run) as f32).collect())
            .boxed(),
    })
}

fn check_selection<const M: usize>(z: &[f32], k: usize) -> Result<(), TestCaseError> {
    let want: Vec<usize> = reference_order(z).into_iter().take(k).collect();
    let mut top = TopK::<1024, M>::new();
    let mut got: Vec<usize> = top
        .select(z, k)
        .unwrap()
        .iter()
        .map(|c| c.index as usize)
        .collect();
    for c in top.selected() {
        prop_assert_eq!(c.value.to_bits(), z[c.index as usize].to_bits());
    }
    got.sort_unstable();
    let mut want_set = want.clone();
    want_set.sort_unstable();
    prop_assert_eq!(&got, &want_set, "M = {}, n = {}, k = {}", M, z.len(), k);
    let sorted: Vec<usize> = top
        .select_sorted(z, k)
        .unwrap()
        .iter()
        .map(|c| c.index as usize)
        .collect();
    prop_assert_eq!(
        &sorted,
        &want,
        "sorted, M = {}, n = {}, k = {}",
        M,
        z.len(),
        k
    );
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn topk_select_equals_a_stable_sort(z in selection_input(), k in any::<Index>()) {
        let k = 1 + k.index(z.len());
        // At most 700 logits: up to three chunks of 256 (M = 64 and M = 4), or one chunk grown
        // to cover them all (M = 1). Many chunks are the next block's business.
        check_selection::<64>(&z, k)?;
        check_selection::<4>(&z, k)?;
        check_selection::<1>(&z, k)?;
        // k = n selects everything.
        check_selection::<64>(&z, z.len())?;
    }

    #[test]
    fn topk_select_is_invariant_to_permutations(
        (z, perm) in selection_input().prop_flat_map(|z| {
            let n = z.len();
            (Just(z), Just((0..n).collect::<Vec<usize>>()).prop_shuffle())
        }),
        k in any::<Index>(),
    ) {
        let k = 1 + k.index(z.len());
        let shuffled: Vec<f32> = perm.iter().map(|&i| z[i]).collect();
        let mut top = TopK::<1024, 64>::new();
        let values = |top: &mut TopK<1024, 64>, z: &[f32]| {
            let mut v: Vec<f32> = top.select(z, k).unwrap().iter().map(|c| c.value).collect();
            v.sort_by(|a, b| b.partial_cmp(a).unwrap());
            v
        };
        let a = values(&mut top, &z);
        let b = values(&mut top, &shuffled);
        prop_assert_eq!(a.len(), k);
        prop_assert_eq!(&a, &b);
        // And they are the k largest values.
        let mut all = z.clone();
        all.sort_by(|a, b| b.partial_cmp(a).unwrap());
        prop_assert_eq!(&a[..], &all[..k]);
    }

    #[test]
    fn topk_select_rejects_non_finite_and_bad_k(
        mut z in prop::collection::vec(-10.0f32..10.0, 1..300),
        at in any::<Index>(),
        bad in prop::sample::select(vec![f32::NAN, f32::INFINITY, f32::NEG_INFINITY]),
    ) {
        let mut top = TopK::<16, 64>::new();
        prop_assert_eq!(top.select(&z, 0).map(|_| ()), Err(Error::InvalidParameter { name: "k", value: 0.0 }));
        let max = z.len().min(16);
        prop_assert_eq!(top.select(&z, max + 1).map(|_| ()), Err(Error::TopKTooLarge { k: max + 1, max }));
        let i = at.index(z.len());
        z[i] = bad;
        prop_assert_eq!(top.select(&z, 1).map(|_| ()), Err(Error::NonFinite { what: What::Logits, index: i }));
    }
}

// ---------------------------------------------------------------------------------------------
// top-k selection at realistic sizes
// ---------------------------------------------------------------------------------------------

/// The kinds of [`big_logits`].
const BIG_KINDS: usize = 7;

/// `n` logits of kind `kind`, reproducible from `seed` and `param`: random, ascending,
/// descending, all equal, many ties (drawn from a set of two to four values, +0 and -0 among
/// them), sawtooth (the peak value tied in every tooth) and steps (runs of equal values across
/// chunk boundaries, ascending or descending). Generated here rather than element by element by
/// proptest, which keeps 262_144-logit cases cheap.
fn big_logits(n: usize, kind: usize, seed: u64, param: usize) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    match kind % BIG_KINDS {
        // 24 random bits: [-1024, 1024) in steps of 1/8192, so ties are rare but happen.
        0 => (0..n)
            .map(|_| (next() >> 40) as f32 / 8192.0 - 1024.0)
            .collect(),
        1 => (0..n).map(|i| i as f32).collect(),
        2 => (0..n).map(|i| -(i as f32)).collect(),
        3 => vec![param as f32 * 0.25 - 3.0; n],
        4 => {
            let set = [2.5f32, 0.0, -0.0, -1.0];
            let set = &set[..2 + param % 3];
            (0..n)
                .map(|_| set[(next() % set.len() as u64) as usize])
                .collect()
        }
        5 => {
            let period = 1 + param % 3000;
            (0..n).map(|i| (i % period) as f32).collect()
        }
        _ => {
            let run = 1 + param % 5000;
            let sign = if seed % 2 == 0 { 1.0 } else { -1.0 };
            (0..n).map(|i| sign * (i / run) as f32).collect()
        }
    }
}

/// (value bits, index) of every logit, sorted best first: value descending (+0 and -0 equal),
/// ties by lower index, as a stable descending sort would order them.
fn reference_pairs(z: &[f32]) -> Vec<(u32, u32)> {
    let mut pairs: Vec<(f32, u32)> = z.iter().zip(0u32..).map(|(&v, i)| (v, i)).collect();
    pairs.sort_unstable_by(|a, b| b.0.partial_cmp(&a.0).unwrap().then(a.1.cmp(&b.1)));
    pairs.into_iter().map(|(v, i)| (v.to_bits(), i)).collect()
}

/// `select_sorted(z, k)` equals the first `k` of `order` (from [`reference_pairs`]), (value,
/// index) for (value, index).
fn check_sorted<const M: usize>(
    top: &mut TopK<1024, M>,
    z: &[f32],
    order: &[(u32, u32)],
    k: usize,
    kind: usize,
) -> Result<(), TestCaseError> {
    let want = &order[..k];
    let got: Vec<(u32, u32)> = top
        .select_sorted(z, k)
        .unwrap()
        .iter()
        .map(|c| (c.value.to_bits(), c.index))
        .collect();
    if got != want {
        let at = got
            .iter()
            .zip(want)
            .position(|(a, b)| a != b)
            .unwrap_or(got.len().min(want.len()));
        let show = |v: &[(u32, u32)]| -> Vec<(f32, u32)> {
            v.iter()
                .skip(at.saturating_sub(2))
                .take(5)
                .map(|&(b, i)| (f32::from_bits(b), i))
                .collect()
        };
        prop_assert!(
            false,
            "M = {}, n = {}, k = {}, kind {}: {} selected, first difference at rank {}: got {:?}, want {:?}",
            M,
            z.len(),
            k,
            kind,
            got.len(),
            at,
            show(&got),
            show(want)
        );
    }
    Ok(())
}

/// Chunks of a 4096-entry table for `n` logits (256 each up to 2^20 logits).
fn default_chunks(n: usize) -> usize {
    n.div_ceil(256)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Thousands of logits in chunks of 256: k on both sides of the streaming ranking's limit
    /// (32), within the chunk count (the selection) and around it.
    #[test]
    fn topk_select_at_realistic_sizes_equals_a_stable_sort(
        n in 2_000usize..60_000,
        kind in 0..BIG_KINDS,
        seed in any::<u64>(),
        param in 0usize..10_000,
        picks in [any::<Index>(), any::<Index>(), any::<Index>()],
        delta in -3i64..=3,
    ) {
        let z = big_logits(n, kind, seed, param);
        let order = reference_pairs(&z);
        let chunks = default_chunks(n);
        let ks = [
            1 + picks[0].index(32),
            33 + picks[1].index(968),
            // Strictly between 32 and the chunk count: the chunks are ranked by a selection.
            if chunks > 34 { 33 + picks[2].index(chunks - 33) } else { 33 },
            (chunks as i64 + delta).clamp(1, 1000) as usize,
            32,
            33,
            1000,
        ];
        let mut top = TopK::<1024, 4096>::new();
        for k in ks {
            check_sorted(&mut top, &z, &order, k, kind)?;
        }
    }

}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(16))]

    /// LIBERO's 48 x 48 x 24 = 55_296 translation logits with small chunk tables, whose chunks
    /// grow: 14 chunks of 4096 (M = 16) and 54 of 1024 (M = 64).
    #[test]
    fn topk_select_with_a_small_chunk_table_equals_a_stable_sort(
        kind in 0..BIG_KINDS,
        seed in any::<u64>(),
        param in 0usize..10_000,
        picks in [any::<Index>(), any::<Index>()],
        delta in -2i64..=2,
    ) {
        let n = 55_296;
        let z = big_logits(n, kind, seed, param);
        let order = reference_pairs(&z);
        let mut m16 = TopK::<1024, 16>::new();
        for k in [1 + picks[0].index(1000), (14 + delta) as usize, 13, 14, 15, 31, 32, 33, 1000] {
            check_sorted(&mut m16, &z, &order, k, kind)?;
        }
        let mut m64 = TopK::<1024, 64>::new();
        for k in [33 + picks[1].index(21), (54 + delta) as usize, 32, 53, 54, 100] {
            check_sorted(&mut m64, &z, &order, k, kind)?;
        }
    }
}

/// A 64^3 grid (262_144 logits, 1024 chunks of 256) of every kind, with k up to the chunk count
/// and the default capacity.
#[test]
fn topk_select_on_a_64_cubed_grid_equals_a_stable_sort() {
    let n = 64 * 64 * 64;
    let mut top = Box::new(TopK::<1024, 4096>::new());
    for kind in 0..BIG_KINDS {
        let z = big_logits(n, kind, 0x5eed + kind as u64, 1234 + 77 * kind);
        let order = reference_pairs(&z);
        for k in [1, 2, 31, 32, 33, 100, 1000, 1023, 1024] {
            check_sorted(&mut top, &z, &order, k, kind).unwrap();
        }
    }
}

// ---------------------------------------------------------------------------------------------
// normalization, target, loss
// ---------------------------------------------------------------------------------------------

/// Squared distance of eq. (1) on one axis, wrapped on periodic axes, in f64.
fn d2(axis: &Axis, c: f64, a: f64) -> f64 {
    let mut d = (c - a).abs();
    if axis.is_periodic() {
        let p = f64::from(axis.period());
        d %= p;
        d = d.min(p - d);
    }
    d * d
}

/// The direct O(N) eq. (1): softmax over all voxels of -||b - a||^2 / (2 sigma^2), in f64.
fn direct_target(g: &Grid3, a: [f32; 3], sigma: f32) -> Vec<f64> {
    let s2 = 2.0 * f64::from(sigma) * f64::from(sigma);
    let e: Vec<f64> = (0..g.bins())
        .map(|f| {
            let c = g.center(f).unwrap();
            let d: f64 = (0..3)
                .map(|k| d2(&g.axes()[k], f64::from(c[k]), f64::from(a[k])))
                .sum();
            -d / s2
        })
        .collect();
    let m = e.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let w: Vec<f64> = e.iter().map(|v| (v - m).exp()).collect();
    let t: f64 = w.iter().sum();
    w.iter().map(|v| v / t).collect()
}

/// A point inside the grid or up to 0.5 beyond its ends.
fn point_near(g: &Grid3) -> impl Strategy<Value = [f32; 3]> {
    let r = |k: usize| {
        let a = g.axes()[k];
        (a.lo() - 0.5)..(a.hi() + 0.5)
    };
    [r(0), r(1), r(2)]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn normalize_denormalize_round_trip(
        q01 in -100.0f32..100.0,
        span in 0.1f32..100.0,
        t in -1.5f32..2.5,
        pad in 0.0f32..1.0,
    ) {
        let n = AxisNorm::new(q01, q01 + span).unwrap();
        let a = q01 + t * span;
        let scale = q01.abs() + (q01 + span).abs() + span;
        let back = n.denormalize(n.normalize(a));
        prop_assert!((back - a).abs() <= 1e-5 * scale, "{a} -> {back}");
        let u = 2.0 * t - 1.0;
        let again = n.normalize(n.denormalize(u));
        prop_assert!((again - u).abs() <= 1e-5 * scale / span, "{u} -> {again}");
        let c = n.normalize_clamped(a, pad);
        prop_assert!((-1.0 - pad..=1.0 + pad).contains(&c));
        if (0.0..=1.0).contains(&t) {
            prop_assert!((-1.0 - 1e-5..=1.0 + 1e-5).contains(&n.normalize(a)));
        }
    }

    #[test]
    fn target_sums_to_one_and_peaks_at_the_nearest_bin(
        (g, a) in linear_grid().prop_flat_map(|g| (Just(g), point_near(&g))),
        sigma in 0.02f32..1.0,
    ) {
        let q = Blob::new(&g, a, sigma).unwrap();
        let mut dense = vec![0.0f32; g.bins()];
        q.fill(&mut dense).unwrap();
        prop_assert!(dense.iter().all(|v| v.is_finite() && *v >= 0.0));
        prop_assert!((dense.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        let peak = dense.iter().copied().fold(0.0f32, f32::max);
        let at = g.nearest(a);
        prop_assert!(dense[at] >= peak * (1.0 - 1e-4), "nearest {at}: {} < peak {peak}", dense[at]);
        for k in 0..3 {
            prop_assert!((q.factor(k).iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn separable_target_equals_the_direct_formula(
        (g, a) in any_grid().prop_flat_map(|g| (Just(g), point_near(&g))),
        sigma in 0.05f32..1.5,
    ) {
        let q = Blob::new(&g, a, sigma).unwrap();
        let want = direct_target(&g, a, sigma);
        let mut dense = vec![0.0f32; g.bins()];
        q.fill(&mut dense).unwrap();
        // f32 squared distances carry a relative error of a few ulps, so the exponents
        // d^2 / (2 sigma^2) carry an absolute one of ~1e-7 times their size: scale the tolerance
        // by the largest exponent of each axis.
        let s2 = 2.0 * f64::from(sigma) * f64::from(sigma);
        let big: f64 = (0..3)
            .map(|k| {
                let ax = g.axes()[k];
                (0..ax.len())
                    .map(|i| d2(&ax, f64::from(ax.center(i)), f64::from(a[k])) / s2)
                    .fold(0.0, f64::max)
            })
            .sum();
        let rel = 1e-5 + 5e-7 * big;
        for (i, (&got, &w)) in dense.iter().zip(&want).enumerate() {
            prop_assert!((f64::from(got) - w).abs() <= 2e-6 + rel * w, "voxel {i}: {got} vs {w}");
            prop_assert!((f64::from(q.prob(i)) - w).abs() <= 2e-6 + rel * w);
        }
        let mut n = 0;
        q.for_each(|i, v| {
            assert_eq!(v, dense[i]);
            n += 1;
        });
        prop_assert_eq!(n, g.bins());
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn blob_on_wild_points_and_sigmas_is_a_distribution_or_an_error(
        g in any_grid(),
        a in [wild(), wild(), wild()],
        sigma in prop_oneof![proptest::num::f32::ANY, 0.01f32..2.0],
    ) {
        match Blob::new(&g, a, sigma) {
            Ok(q) => {
                prop_assert!(a.iter().all(|v| v.is_finite()) && sigma.is_finite() && sigma > 0.0);
                for k in 0..3 {
                    let f = q.factor(k);
                    prop_assert!(f.iter().all(|v| v.is_finite() && *v >= 0.0), "axis {k}: {f:?}");
                    prop_assert!((f.iter().sum::<f32>() - 1.0).abs() < 1e-5, "axis {k}: {f:?}");
                    // On a linear axis the nearest bin always holds the most mass.
                    let ax = g.axes()[k];
                    if !ax.is_periodic() {
                        let peak = f.iter().copied().fold(0.0f32, f32::max);
                        prop_assert!(f[ax.nearest(a[k])] >= peak * (1.0 - 1e-4), "axis {k}: {f:?}");
                    }
                }
            }
            Err(Error::InvalidParameter { name: "sigma", .. }) => {
                prop_assert!(!(sigma.is_finite() && sigma > 0.0));
            }
            Err(Error::NonFinite { what: What::Action, index }) => {
                prop_assert_eq!(first_non_finite(&a), Some(index));
            }
            Err(e) => prop_assert!(false, "{e}"),
        }
    }
}

/// Grids for the loss: spans below 2 and sigmas above 0.3 keep every target entry above
/// ~1e-29, so ln q is finite in f32.
fn loss_case() -> impl Strategy<Value = (Grid3, [f32; 3], f32)> {
    let ax = || {
        (-1.0f32..0.0, 0.5f32..2.0, 1usize..=5, any::<bool>())
            .prop_map(|(lo, s, n, p)| Axis::new(lo, lo + s, n).unwrap().periodic(p))
    };
    [ax(), ax(), ax()]
        .prop_map(Grid3::new)
        .prop_flat_map(|g| (Just(g), point_near(&g), 0.3f32..1.5))
}

fn softmax64(z: &[f32]) -> Vec<f64> {
    let m = z.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
    let e: Vec<f64> = z.iter().map(|&v| (f64::from(v) - m).exp()).collect();
    let t: f64 = e.iter().sum();
    e.iter().map(|v| v / t).collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(192))]

    #[test]
    fn cross_entropy_is_minimal_at_log_target(
        (g, a, sigma) in loss_case(),
        delta in prop::collection::vec(-1.0f32..1.0, 125),
        eps in 0.01f32..2.0,
        shift in -50.0f32..50.0,
    ) {
        let q = Blob::new(&g, a, sigma).unwrap();
        let mut lq = vec![0.0f32; g.bins()];
        q.fill(&mut lq).unwrap();
        let qd: Vec<f64> = lq.iter().map(|&v| f64::from(v)).collect();
        // The target flushes negligible bins to exactly 0; their logit is the least normal
        // float's log (their softmax mass, below 1e-38 each, is below f32 resolution).
        lq.iter_mut().for_each(|v| *v = v.max(f32::MIN_POSITIVE).ln());
        prop_assert!(lq.iter().all(|v| v.is_finite()));
        let h = q.entropy();
        let ce0 = loss::soft_cross_entropy(&lq, &q).unwrap();
        prop_assert!((ce0 - h).abs() <= 1e-4 * h.max(1.0), "CE(ln q) = {ce0}, H(q) = {h}");
        // Shift invariance of the softmax.
        let shifted: Vec<f32> = lq.iter().map(|v| v + shift).collect();
        prop_assert!((loss::soft_cross_entropy(&shifted, &q).unwrap() - ce0).abs() <= 2e-4 * ce0.max(1.0));
        // Any perturbation increases it, by exactly KL(q || softmax(z)).
        let z: Vec<f32> = lq.iter().zip(&delta).map(|(l, d)| l + eps * d).collect();
        let ce = loss::soft_cross_entropy(&z, &q).unwrap();
        let p = softmax64(&z);
        let kl: f64 = qd.iter().zip(&p).filter(|(q, _)| **q > 0.0).map(|(q, p)| q * (q / p).ln()).sum();
        prop_assert!(ce >= ce0 - 1e-5, "{ce} < {ce0}");
        prop_assert!((f64::from(ce - ce0) - kl).abs() <= 1e-4 * (1.0 + kl), "CE - CE0 = {}, KL = {kl}", ce - ce0);
    }

    #[test]
    fn cross_entropy_gradient_matches_finite_differences(
        (g, a, sigma) in loss_case(),
        z in prop::collection::vec(-3.0f32..3.0, 125),
        scale in 0.1f32..2.0,
    ) {
        let q = Blob::new(&g, a, sigma).unwrap();
        let z = &z[..g.bins()];
        let ce = loss::soft_cross_entropy(z, &q).unwrap();
        let mut grad = z.to_vec();
        let ce_g = loss::soft_cross_entropy_grad(&mut grad, &q, scale).unwrap();
        prop_assert!((ce - ce_g).abs() <= 1e-6 * ce.max(1.0));
        let h = 1e-2f32;
        for i in 0..z.len() {
            let mut zp = z.to_vec();
            let mut zm = z.to_vec();
            zp[i] += h;
            zm[i] -= h;
            let fd = scale * (loss::soft_cross_entropy(&zp, &q).unwrap() - loss::soft_cross_entropy(&zm, &q).unwrap()) / (2.0 * h);
            prop_assert!((fd - grad[i]).abs() <= 5e-4 * scale.max(1.0), "d/dz{i}: fd {fd} vs {}", grad[i]);
        }
        prop_assert!(grad.iter().sum::<f32>().abs() <= 1e-5 * scale.max(1.0));
    }

    #[test]
    fn one_hot_and_bce_gradients_match_finite_differences(
        z in prop::collection::vec(-4.0f32..4.0, 2..6),
        label in any::<Index>(),
        x in -8.0f32..8.0,
        y in any::<bool>(),
    ) {
        let label = label.index(z.len());
        let ce = |z: &[f32]| {
            let mut v = z.to_vec();
            loss::one_hot_cross_entropy_grad(&mut v, label, 1.0).unwrap()
        };
        let mut grad = z.clone();
        let value = loss::one_hot_cross_entropy_grad(&mut grad, label, 1.0).unwrap();
        let p = softmax64(&z);
        prop_assert!((f64::from(value) + p[label].ln()).abs() <= 1e-5 * f64::from(value.max(1.0)));
        let h = 1e-2f32;
        for i in 0..z.len() {
            let (mut zp, mut zm) = (z.clone(), z.clone());
            zp[i] += h;
            zm[i] -= h;
            let fd = (ce(&zp) - ce(&zm)) / (2.0 * h);
            prop_assert!((fd - grad[i]).abs() <= 5e-4, "{i}: {fd} vs {}", grad[i]);
        }
        let fd = (loss::bce_with_logits(x + h, y) - loss::bce_with_logits(x - h, y)) / (2.0 * h);
        prop_assert!((fd - loss::bce_with_logits_grad(x, y)).abs() <= 5e-4);
        // BCE is the two-bin CE with logits [0, x].
        let mut two = [0.0f32, x];
        let two_ce = loss::one_hot_cross_entropy_grad(&mut two, usize::from(y), 1.0).unwrap();
        prop_assert!((two_ce - loss::bce_with_logits(x, y)).abs() <= 1e-5 * two_ce.max(1.0));
        prop_assert!((two[1] - loss::bce_with_logits_grad(x, y)).abs() <= 1e-6);
    }

    #[test]
    fn losses_and_gripper_on_wild_floats(
        (g, a, sigma) in loss_case(),
        z in prop::collection::vec(wild(), 125),
        x in proptest::num::f32::ANY,
        pair in [proptest::num::f32::ANY, proptest::num::f32::ANY],
        y in any::<bool>(),
    ) {
        let q = Blob::new(&g, a, sigma).unwrap();
        let z = &z[..g.bins()];
        let mut grad = z.to_vec();
        match (first_non_finite(z), loss::soft_cross_entropy(z, &q), loss::soft_cross_entropy_grad(&mut grad, &q, 0.5)) {
            (Some(index), a, b) => {
                let e = Err(Error::NonFinite { what: What::Logits, index });
                prop_assert_eq!(a, e);
                prop_assert_eq!(b, e);
            }
            (None, Ok(a), Ok(b)) => {
                prop_assert!(!a.is_nan() && !b.is_nan(), "CE {a} / {b}");
                prop_assert!(grad.iter().all(|v| v.is_finite() && v.abs() <= 0.5 + 1e-6), "{grad:?}");
            }
            (None, a, b) => prop_assert!(false, "finite logits gave {a:?} / {b:?}"),
        }
        let map = GripperMap::default();
        for logits in [&[x][..], &pair[..]] {
            match (first_non_finite(logits), map.read(logits)) {
                (Some(index), r) => prop_assert_eq!(r, Err(Error::NonFinite { what: What::Gripper, index })),
                (None, Ok(r)) => {
                    prop_assert!((0.0..=1.0).contains(&r.p_close), "{r:?}");
                    prop_assert_eq!(r.value, if r.closed { map.close } else { map.open });
                    prop_assert_eq!(r.closed, *logits.last().unwrap() > logits[0] || (logits.len() == 1 && logits[0] > 0.0));
                }
                (None, Err(e)) => prop_assert!(false, "{e}"),
            }
        }
        let _ = map.label(x);
        if x.is_finite() {
            let l = loss::bce_with_logits(x, y);
            let d = loss::bce_with_logits_grad(x, y);
            prop_assert!(l.is_finite() && l >= 0.0, "bce({x}) = {l}");
            prop_assert!(d.is_finite() && (-1.0..=1.0).contains(&d), "bce'({x}) = {d}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// text forms, grid indexing, spec, forward pass, weights file
// ---------------------------------------------------------------------------------------------

fn spec_strategy() -> impl Strategy<Value = HeadSpec> {
    (
        (1usize..=3, 1usize..=3, 1usize..=2),
        prop::option::of((1usize..=2, 1usize..=3, 1usize..=2)),
        0u8..=2,
        (
            1usize..=3,
            prop_oneof![Just(InputMode::PerSlot), Just(InputMode::PerObservation)],
        ),
        (1usize..=4, 1usize..=4, 0usize..=2, 1usize..=3, 1usize..=3),
    )
        .prop_map(
            |(t, r, grip, (chunk, input), (in_dim, hidden, blocks, th, rh))| {
                let layout = match (r.is_some(), grip > 0) {
                    (true, true) => ActionLayout::XYZ_RPY_G,
                    (true, false) => "xyz rpy".parse().unwrap(),
                    (false, true) => ActionLayout::XYZ_G,
                    (false, false) => "xyz".parse().unwrap(),
                };
                let builder = HeadSpec::builder(HeadKind::Heatmap, layout)
                    .norm(
                        (0..layout.dim())
                            .map(|i| AxisNorm::new(-1.0 - i as f32 * 0.1, 1.0 + i as f32).unwrap()),
                    )
                    .trans_shape([t.0, t.1, t.2])
                    .sigma_rot(0.2)
                    .grip_bins(grip)
                    .chunk(chunk)
                    .input(input)
                    .input_dim(in_dim)
                    .widths(hidden, blocks, th, rh);
                match r {
                    Some(r) => builder.rot_grid(
                        Grid3::cube(
                            Axis::new(-1.0, 1.0, 1).unwrap().periodic(true),
                            [r.0, r.1, r.2],
                        )
                        .unwrap(),
                    ),
                    None => builder,
                }
                .build()
                .unwrap()
            },
        )
}

fn ref_ln(x: &[f64], g: &[f64], b: &[f64]) -> Vec<f64> {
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

fn ref_linear(w: &[f64], b: &[f64], x: &[f64], relu: bool) -> Vec<f64> {
    b.iter()
        .enumerate()
        .map(|(o, bo)| {
            let v = x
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

/// Reference forward of one slot in f64, reading parameters in the PyTorch order written out
/// here. Returns the translation, rotation and gripper logits.
fn ref_forward(s: &HeadSpec, params: &[f32], features: &[f32], t: usize) -> Vec<f64> {
    let p: Vec<f64> = params.iter().map(|&v| f64::from(v)).collect();
    let mut at = 0;
    let mut take = |n: usize| {
        let v = p[at..at + n].to_vec();
        at += n;
        v
    };
    let (h, d) = (s.in_dim as usize, s.hidden as usize);
    let embed = if s.input == InputMode::PerObservation {
        take(s.chunk() * h)
    } else {
        vec![]
    };
    let (ln_w, ln_b) = (take(h), take(h));
    let (w1, b1) = (take(d * h), take(d));
    let blocks: Vec<_> = (0..s.blocks)
        .map(|_| (take(d), take(d), take(d * d), take(d)))
        .collect();
    let th = s.trans_hidden as usize;
    let trans = (
        take(th * d),
        take(th),
        take(s.trans_bins() * th),
        take(s.trans_bins()),
    );
    let rot = s.rot_grid.map(|_| {
        let rh = s.rot_hidden as usize;
        (
            take(rh * d),
            take(rh),
            take(s.rot_bins() * rh),
            take(s.rot_bins()),
        )
    });
    let grip = (take(s.grip_bins() * d), take(s.grip_bins()));
    assert_eq!(at, p.len());
    let f: Vec<f64> = features.iter().map(|&v| f64::from(v)).collect();
    let x: Vec<f64> = match s.input {
        InputMode::PerSlot => f[t * h..(t + 1) * h].to_vec(),
        InputMode::PerObservation => (0..h).map(|i| f[i] + embed[t * h + i]).collect(),
    };
    let mut a = ref_linear(&w1, &b1, &ref_ln(&x, &ln_w, &ln_b), true);
    for (g, b, w, bb) in &blocks {
        let y = ref_linear(w, bb, &ref_ln(&a, g, b), true);
        a = a.iter().zip(&y).map(|(a, y)| a + y).collect();
    }
    let mut out = ref_linear(
        &trans.2,
        &trans.3,
        &ref_linear(&trans.0, &trans.1, &a, true),
        false,
    );
    if let Some((w0, b0, w2, b2)) = rot {
        out.extend(ref_linear(&w2, &b2, &ref_linear(&w0, &b0, &a, true), false));
    }
    out.extend(ref_linear(&grip.0, &grip.1, &a, false));
    out
}

fn spec_params_features(
    params: impl Strategy<Value = f32> + Clone + 'static,
    features: impl Strategy<Value = f32> + Clone + 'static,
) -> impl Strategy<Value = (HeadSpec, Vec<f32>, Vec<f32>)> {
    spec_strategy().prop_flat_map(move |s| {
        let n = s.param_count().unwrap();
        let f = s.feature_len();
        (
            Just(s),
            prop::collection::vec(params.clone(), n),
            prop::collection::vec(features.clone(), f),
        )
    })
}

struct Out {
    t: Vec<f32>,
    r: Vec<f32>,
    g: Vec<f32>,
}

fn forward(head: &Head<'_>, features: &[f32]) -> Result<Out, Error> {
    let s = head.spec();
    let mut scratch = vec![0.0; s.scratch_len()];
    let mut o = Out {
        t: vec![0.0; s.chunk() * s.trans_bins()],
        r: vec![0.0; s.chunk() * s.rot_bins()],
        g: vec![0.0; s.chunk() * s.grip_bins()],
    };
    head.forward(
        features,
        &mut scratch,
        LogitsMut {
            trans: &mut o.t,
            rot: &mut o.r,
            grip: &mut o.g,
        },
    )?;
    Ok(o)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn decoder_text_round_trips(d in decoder(), t in 1e-30f32..1e30) {
        prop_assert_eq!(d.to_string().parse::<Decoder>().unwrap(), d);
        for d in [
            Decoder::TopK { k: 7, temperature: t, exp: Exp::Fast },
            Decoder::SoftArgmax { temperature: t, exp: Exp::Exact },
            Decoder::Mode(ModeParams { k: 3, radius: t, temperature: t, exp: Exp::Fast }),
            Decoder::Chain(ChainParams {
                modes: ModeParams { k: 9, radius: t, temperature: t, exp: Exp::Exact },
                smooth: t,
                carry: Carry::Ensemble,
            }),
        ] {
            prop_assert_eq!(d.to_string().parse::<Decoder>().unwrap(), d);
        }
    }

    #[test]
    fn decoder_parse_never_panics(s in "[a-z:0-9.\\-]{0,20}") {
        if let Ok(d) = s.parse::<Decoder>() {
            prop_assert!(d.validate().is_ok());
            prop_assert_eq!(d.to_string().parse::<Decoder>().unwrap(), d);
        }
    }

    #[test]
    fn layout_text_round_trips(
        groups in Just(vec!["xyz", "rpy", "g"]).prop_shuffle(),
        keep in 0usize..4,
    ) {
        let text: Vec<&str> = groups.into_iter().filter(|&g| g == "xyz" || keep & if g == "rpy" { 1 } else { 2 } != 0).collect();
        let text = text.join(" ");
        let l: ActionLayout = text.parse().unwrap();
        prop_assert!(l.validate().is_ok());
        prop_assert_eq!(l.to_string(), text);
        let mut dims: Vec<usize> = l.trans().to_vec();
        dims.extend(l.rot().into_iter().flatten());
        dims.extend(l.grip());
        dims.sort_unstable();
        prop_assert_eq!(dims, (0..l.dim()).collect::<Vec<_>>());
    }

    #[test]
    fn ravel_unravel_center_nearest_agree(g in any_grid(), pick in any::<Index>()) {
        let flat = pick.index(g.bins());
        let i = g.unravel(flat).unwrap();
        let [_, ny, nz] = g.shape();
        prop_assert_eq!(flat, i[0] * ny * nz + i[1] * nz + i[2]);
        prop_assert_eq!(g.ravel(i), Some(flat));
        let c = g.center(flat).unwrap();
        for k in 0..3 {
            prop_assert_eq!(c[k], g.axes()[k].center(i[k]));
        }
        // Nearest of a center is that voxel, except a periodic axis' last bin, which is the
        // same angle as its first.
        let back = g.unravel(g.nearest(c)).unwrap();
        for k in 0..3 {
            let a = g.axes()[k];
            let expect = if a.is_periodic() && a.len() > 1 && i[k] == a.len() - 1 { 0 } else { i[k] };
            prop_assert_eq!(back[k], expect);
        }
        prop_assert_eq!(g.unravel(g.bins()), None);
    }

    #[test]
    fn forward_matches_the_reference(
        (s, params, features) in spec_params_features(-1.0f32..1.0, -2.0f32..2.0),
    ) {
        let head = Head::new(s.clone(), &params).unwrap();
        let o = forward(&head, &features).unwrap();
        let (nt, nr, ng) = (s.trans_bins(), s.rot_bins(), s.grip_bins());
        for t in 0..s.chunk() {
            let want = ref_forward(&s, &params, &features, t);
            let mut got: Vec<f32> = o.t[t * nt..(t + 1) * nt].to_vec();
            got.extend(&o.r[t * nr..(t + 1) * nr]);
            got.extend(&o.g[t * ng..(t + 1) * ng]);
            prop_assert_eq!(got.len(), want.len());
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                prop_assert!((f64::from(*a) - b).abs() <= 1e-4 * (1.0 + b.abs()), "slot {t} output {i}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn forward_and_decode_on_wild_floats_never_give_a_nan_action(
        (s, params, features) in spec_params_features(wild(), wild()),
    ) {
        let head = Head::new(s.clone(), &params).unwrap();
        let o = match (first_non_finite(&features), forward(&head, &features)) {
            (Some(index), r) => {
                prop_assert_eq!(r.map(|_| ()), Err(Error::NonFinite { what: What::Features, index }));
                return Ok(());
            }
            (None, r) => r.unwrap(),
        };
        let (nt, nr, ng) = (s.trans_bins(), s.rot_bins(), s.grip_bins());
        let mut scratch = Scratch::new();
        for t in 0..s.chunk() {
            let (tz, rz, gz) = (&o.t[t * nt..(t + 1) * nt], &o.r[t * nr..(t + 1) * nr], &o.g[t * ng..(t + 1) * ng]);
            for d in ABLATION {
                match s.decode_action(&d, SlotLogits { trans: tz, rot: rz, grip: gz }, &mut scratch) {
                    Ok(a) => {
                        prop_assert!(a.as_slice().iter().all(|v| v.is_finite()), "{d}: {:?}", a.as_slice());
                        prop_assert!(first_non_finite(tz).is_none() && first_non_finite(rz).is_none() && first_non_finite(gz).is_none());
                    }
                    Err(e) => prop_assert!(matches!(e, Error::NonFinite { .. }), "{d}: {e}"),
                }
            }
        }
    }

    #[test]
    fn spec_normalize_and_target_on_wild_actions(
        s in spec_strategy(),
        action in prop::collection::vec(wild(), 7),
    ) {
        let a = &action[..s.layout.dim()];
        match (first_non_finite(a), s.normalize(a)) {
            (Some(index), r) => prop_assert_eq!(r, Err(Error::NonFinite { what: What::Action, index })),
            (None, Ok(u)) => {
                for (k, &v) in u[..a.len()].iter().enumerate() {
                    prop_assert!(v.is_finite(), "dim {k}: {} -> {v}", a[k]);
                }
                let t = s.target(a).unwrap();
                let mut dense = vec![0.0f32; s.trans_bins()];
                t.trans.fill(&mut dense).unwrap();
                prop_assert!((dense.iter().sum::<f32>() - 1.0).abs() < 1e-5);
                prop_assert_eq!(t.rot.is_some(), s.rot_grid.is_some());
                prop_assert_eq!(t.grip, s.layout.grip().map(|g| a[g] > 0.0));
            }
            (None, Err(e)) => prop_assert!(matches!(e, Error::NonFinite { .. }), "{e}"),
        }
    }

    #[test]
    fn weights_file_round_trips_and_corruption_is_an_error(
        (s, params, _) in spec_params_features(proptest::num::f32::ANY, Just(0.0f32)),
        flip in any::<Index>(),
        bit in 0u8..8,
        cut in any::<Index>(),
    ) {
        let len = format::encoded_len(&s).unwrap();
        let mut bytes: Vec<u8> = vec![0; len];
        prop_assert_eq!(format::encode_into(&s, &params, &mut bytes), Ok(len));
        let aligned = aligned_copy(&bytes);
        let file = format::parse(aligned.bytes()).unwrap();
        prop_assert_eq!(&file.spec, &s);
        prop_assert_eq!(file.params.len(), params.len());
        for (a, b) in file.params.iter().zip(&params) {
            prop_assert_eq!(a.to_bits(), b.to_bits());
        }
        let mut bad = bytes.clone();
        bad[flip.index(len)] ^= 1 << bit;
        prop_assert!(format::parse(aligned_copy(&bad).bytes()).is_err());
        prop_assert!(format::parse(aligned_copy(&bytes[..cut.index(len)]).bytes()).is_err());
    }
}

// ---------------------------------------------------------------------------------------------
// regression (L1) head
// ---------------------------------------------------------------------------------------------

/// [`spec_strategy`]'s heads as OpenVLA-OFT regression heads (no gripper logits).
fn regression_spec_strategy() -> impl Strategy<Value = HeadSpec> {
    spec_strategy().prop_map(|mut s| {
        s.kind = HeadKind::Regression;
        s.grip_bins = 0;
        s
    })
}

fn regression_params_features(
    params: impl Strategy<Value = f32> + Clone + 'static,
    features: impl Strategy<Value = f32> + Clone + 'static,
) -> impl Strategy<Value = (HeadSpec, Vec<f32>, Vec<f32>)> {
    regression_spec_strategy().prop_flat_map(move |s| {
        let n = s.param_count().unwrap();
        let f = s.feature_len();
        (
            Just(s),
            prop::collection::vec(params.clone(), n),
            prop::collection::vec(features.clone(), f),
        )
    })
}

/// Reference forward of one slot of a regression head in f64, reading parameters in OFT's
/// order written out here: `layer_norm1`, `fc1`, the blocks, `layer_norm2`, `fc2`.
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
    let (w1, b1) = (take(d * h), take(d));
    let blocks: Vec<_> = (0..s.blocks)
        .map(|_| (take(d), take(d), take(d * d), take(d)))
        .collect();
    let (ln2_w, ln2_b) = (take(d), take(d));
    let (w2, b2) = (take(dim * d), take(dim));
    assert_eq!(at, p.len());
    let f: Vec<f64> = features.iter().map(|&v| f64::from(v)).collect();
    let x: Vec<f64> = match s.input {
        InputMode::PerSlot => f[t * h..(t + 1) * h].to_vec(),
        InputMode::PerObservation => (0..h).map(|i| f[i] + embed[t * h + i]).collect(),
    };
    let mut a = ref_linear(&w1, &b1, &ref_ln(&x, &ln1_w, &ln1_b), true);
    for (g, b, w, bb) in &blocks {
        let y = ref_linear(w, bb, &ref_ln(&a, g, b), true);
        a = a.iter().zip(&y).map(|(a, y)| a + y).collect();
    }
    ref_linear(&w2, &b2, &ref_ln(&a, &ln2_w, &ln2_b), false)
}

fn forward_regression(head: &Head<'_>, features: &[f32]) -> Result<Vec<f32>, Error> {
    let s = head.spec();
    let mut scratch = vec![0.0; s.scratch_len()];
    let mut out = vec![0.0; s.chunk() * s.layout.dim()];
    head.forward_regression(features, &mut scratch, &mut out)?;
    Ok(out)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn regression_forward_matches_the_reference(
        (s, params, features) in regression_params_features(-1.0f32..1.0, -2.0f32..2.0),
    ) {
        let head = Head::new(s.clone(), &params).unwrap();
        let out = forward_regression(&head, &features).unwrap();
        let dim = s.layout.dim();
        for t in 0..s.chunk() {
            let want = ref_forward_regression(&s, &params, &features, t);
            prop_assert_eq!(want.len(), dim);
            for (i, (a, b)) in out[t * dim..(t + 1) * dim].iter().zip(&want).enumerate() {
                // LayerNorm over one or two values divides by a tiny variance: scale by the
                // output's size.
                prop_assert!((f64::from(*a) - b).abs() <= 1e-4 * (1.0 + b.abs()), "slot {t} output {i}: {a} vs {b}");
            }
        }
        // The heatmap entry point refuses it.
        let mut t = vec![0.0; s.chunk() * s.trans_bins()];
        let mut r = vec![0.0; s.chunk() * s.rot_bins()];
        let refused = head.forward(&features, &mut vec![0.0; s.scratch_len()], LogitsMut { trans: &mut t, rot: &mut r, grip: &mut [] });
        prop_assert!(matches!(refused, Err(Error::Shape { .. })), "{refused:?}");
    }

    #[test]
    fn regression_forward_and_decode_on_wild_floats(
        (s, params, features) in regression_params_features(wild(), wild()),
    ) {
        let head = Head::new(s.clone(), &params).unwrap();
        let out = match (first_non_finite(&features), forward_regression(&head, &features)) {
            (Some(index), r) => {
                prop_assert_eq!(r, Err(Error::NonFinite { what: What::Features, index }));
                return Ok(());
            }
            (None, r) => r.unwrap(),
        };
        let dim = s.layout.dim();
        for row in out.chunks_exact(dim) {
            match (first_non_finite(row), s.decode_regression(row)) {
                (Some(index), r) => prop_assert_eq!(r, Err(Error::NonFinite { what: What::Output, index })),
                (None, Ok(a)) => {
                    // Every dimension denormalized by its stats, the gripper thresholded raw.
                    let g = s.layout.grip();
                    for (d, (&v, &u)) in a.as_slice().iter().zip(row).enumerate() {
                        if Some(d) == g {
                            let r = a.gripper.unwrap();
                            prop_assert_eq!(r.closed, s.gripper.label(u));
                            prop_assert_eq!(v, if r.closed { s.gripper.close } else { s.gripper.open });
                            prop_assert!((0.0..=1.0).contains(&r.p_close), "{r:?}");
                        } else {
                            prop_assert_eq!(v.to_bits(), s.norm[d].denormalize(u).to_bits());
                        }
                    }
                    prop_assert_eq!(a.gripper.is_some(), g.is_some());
                }
                (None, Err(e)) => {
                    // Only an output so large that its robot-unit value overflows is refused.
                    let g = s.layout.grip();
                    let overflow = (0..dim)
                        .find(|&d| Some(d) != g && !s.norm[d].denormalize(row[d]).is_finite());
                    prop_assert_eq!(overflow.map(|index| Error::NonFinite { what: What::Action, index }), Some(e));
                }
            }
        }
    }

    #[test]
    fn regression_weights_file_round_trips(
        (s, params, _) in regression_params_features(proptest::num::f32::ANY, Just(0.0f32)),
        flip in any::<Index>(),
        bit in 0u8..8,
    ) {
        let len = format::encoded_len(&s).unwrap();
        let mut bytes: Vec<u8> = vec![0; len];
        prop_assert_eq!(format::encode_into(&s, &params, &mut bytes), Ok(len));
        let aligned = aligned_copy(&bytes);
        let file = format::parse(aligned.bytes()).unwrap();
        prop_assert_eq!(&file.spec, &s);
        prop_assert_eq!(file.spec.kind, HeadKind::Regression);
        for (a, b) in file.params.iter().zip(&params) {
            prop_assert_eq!(a.to_bits(), b.to_bits());
        }
        let mut bad = bytes.clone();
        bad[flip.index(len)] ^= 1 << bit;
        prop_assert!(format::parse(aligned_copy(&bad).bytes()).is_err());
    }
}

/// A copy of `data` starting at a 4-byte aligned address.
struct Aligned {
    buf: Vec<u8>,
    start: usize,
    len: usize,
}

impl Aligned {
    fn bytes(&self) -> &[u8] {
        &self.buf[self.start..self.start + self.len]
    }
}

fn aligned_copy(data: &[u8]) -> Aligned {
    let mut buf = vec![0u8; data.len() + 4];
    let start = (4 - buf.as_ptr() as usize % 4) % 4;
    buf[start..start + data.len()].copy_from_slice(data);
    Aligned {
        buf,
        start,
        len: data.len(),
    }
}
