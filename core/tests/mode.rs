#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! The mode-seeking decoder and the mode search: hand-computed cases, text forms, errors.

mod common;

use actionmap_core::math::Exp;
use actionmap_core::mode::{distance2, MAX_MODES};
use actionmap_core::topk::{Cand, TopK};
use actionmap_core::{Axis, Carry, ChainParams, Decoder, Error, Grid3, ModeParams};
use common::{ax, close, close3};

/// x: 21 bins over [-1, 1] (step 0.1), y and z single bins at 0.
fn line() -> Grid3 {
    Grid3::new([ax(-1.0, 1.0, 21), ax(0.0, 1.0, 1), ax(0.0, 1.0, 1)])
}

fn params(k: u16, radius: f32) -> ModeParams {
    ModeParams {
        k,
        radius,
        temperature: 1.0,
        exp: Exp::Exact,
    }
}

/// Background -30 (negligible weight), the given (bin, logit) pairs on top.
fn logits(bins: usize, peaks: &[(usize, f32)]) -> Vec<f32> {
    let mut z = vec![-30.0f32; bins];
    for &(i, v) in peaks {
        z[i] = v;
    }
    z
}

#[test]
fn two_equal_blobs_topk_averages_them_the_mode_decoder_does_not() {
    let g = line();
    // Blobs centered at bins 4 (x = -0.6) and 16 (x = +0.6), the right one a little heavier.
    let z = logits(
        21,
        &[
            (3, 1.0),
            (4, 2.0),
            (5, 1.0),
            (15, 1.0),
            (16, 2.0),
            (17, 1.1),
        ],
    );
    let mut s = TopK::<64, 64>::new();
    let avg = Decoder::default().decode(&g, &z, &mut s).unwrap();
    assert!(avg[0].abs() < 0.05, "top-k averages the blobs: {avg:?}");
    let mode = Decoder::Mode(params(10, 0.25))
        .decode(&g, &z, &mut s)
        .unwrap();
    // The right cluster: bins 15, 16, 17 with weights e^-1, 1, e^-0.9.
    let (w15, w16, w17) = ((-1.0f32).exp(), 1.0, (-0.9f32).exp());
    let x = (0.5 * w15 + 0.6 * w16 + 0.7 * w17) / (w15 + w16 + w17);
    close(mode[0], x, 1e-6);
}

#[test]
fn modes_are_found_with_shares_peaks_and_masses() {
    let g = line();
    let z = logits(21, &[(4, 2.0), (5, 1.0), (16, 2.0)]);
    let mut s = TopK::<64, 64>::new();
    let modes = params(3, 0.15).modes(&g, &z, &mut s).unwrap();
    let m = modes.as_slice();
    assert_eq!(m.len(), 2);
    // Left: bins 4 and 5, weight 1 + e^-1; right: bin 16, weight 1.
    let (wl, total) = (1.0 + (-1.0f32).exp(), 2.0 + (-1.0f32).exp());
    assert_eq!((m[0].peak, m[0].bins, m[1].peak, m[1].bins), (4, 2, 16, 1));
    close(m[0].log_share, (wl / total).ln(), 1e-6);
    close(m[1].log_share, (1.0 / total).ln(), 1e-6);
    close(m[0].mass, wl, 1e-6);
    close(m[0].point[0], (-0.6 + -0.5 * (-1.0f32).exp()) / wl, 1e-6);
    close3(m[1].point, [0.6, 0.0, 0.0], 1e-6);
    assert_eq!(modes.strongest(), Some(&m[0]));
}

#[test]
fn one_blob_within_the_radius_decodes_as_topk() {
    let g = Grid3::cube(Axis::padded(0.2, 1).unwrap(), [12, 12, 6]).unwrap();
    let mut z = vec![0.0f32; g.bins()];
    let mut rng = actionmap_core::synth::Rng::new(3);
    actionmap_core::synth::blob_logits(&g, [0.3, -0.4, 0.1], 0.15, 0.0, &mut rng, &mut z).unwrap();
    let mut s = TopK::<1024, 64>::new();
    for (k, t) in [(10u16, 1.0f32), (64, 0.5), (200, 2.0)] {
        let topk = Decoder::TopK {
            k,
            temperature: t,
            exp: Exp::Exact,
        };
        let mode = Decoder::Mode(ModeParams {
            k,
            radius: 10.0,
            temperature: t,
            exp: Exp::Exact,
        });
        close3(
            mode.decode(&g, &z, &mut s).unwrap(),
            topk.decode(&g, &z, &mut s).unwrap(),
            1e-5,
        );
        let (cm, ct) = (
            mode.confidence(&g, &z, &mut s).unwrap(),
            topk.confidence(&g, &z, &mut s).unwrap(),
        );
        close(cm.peak_mass, ct.peak_mass, 1e-5);
        close(cm.entropy, ct.entropy, 1e-6);
    }
}

#[test]
fn cluster_ignores_the_candidate_order_and_keeps_at_most_max_modes() {
    let g = line();
    // Eleven isolated bins, two apart (not neighbours): more clusters than MAX_MODES.
    let mut cands: Vec<Cand> = (0..11u32)
        .map(|i| Cand {
            value: 1.0 - i as f32 * 0.01,
            index: 2 * i,
        })
        .collect();
    let p = params(11, 0.05);
    let sorted = p.cluster(&g, &mut cands.clone());
    cands.reverse();
    assert_eq!(p.cluster(&g, &mut cands), sorted);
    cands.swap(0, 7);
    assert_eq!(p.cluster(&g, &mut cands), sorted);
    let m = sorted.as_slice();
    assert_eq!(m.len(), MAX_MODES);
    // The best peaks start the clusters; the last three candidates join none but count.
    let peaks: Vec<u32> = m.iter().map(|m| m.peak).collect();
    assert_eq!(peaks, [0, 2, 4, 6, 8, 10, 12, 14]);
    let total: f32 = (0..11).map(|i| (-(i as f32) * 0.01).exp()).sum();
    close(m[0].log_share, (1.0 / total).ln(), 1e-6);
}

#[test]
fn grid_neighbours_join_their_peak_whatever_the_radius() {
    // Two equal peaks side by side (a blob centered between bins 4 and 5), and a third peak
    // two bins away: the neighbours make one mode at x = -0.55, the other stays apart.
    let g = line();
    let z = logits(21, &[(4, 2.0), (5, 2.0), (7, 1.9)]);
    let mut s = TopK::<64, 64>::new();
    let modes = params(3, 0.01).modes(&g, &z, &mut s).unwrap();
    let m = modes.as_slice();
    assert_eq!(m.len(), 2);
    assert_eq!((m[0].peak, m[0].bins), (4, 2));
    close(m[0].point[0], -0.55, 1e-6);
    close3(m[1].point, [-0.3, 0.0, 0.0], 1e-6);
}

#[test]
fn periodic_modes_wrap_and_average_circularly() {
    // Periodic x over [-1, 1] in 20 bins (step 2/19): bins 0 and 19 are neighbours across the
    // seam; a cluster spanning it averages to the seam, not to the middle of the axis.
    let g = Grid3::new([
        ax(-1.0, 1.0, 20).periodic(true),
        ax(0.0, 1.0, 1),
        ax(0.0, 1.0, 1),
    ]);
    let z = logits(20, &[(0, 2.0), (19, 2.0), (10, 1.9)]);
    let mut s = TopK::<64, 64>::new();
    let modes = params(3, 0.2).modes(&g, &z, &mut s).unwrap();
    assert_eq!(modes.as_slice().len(), 2);
    let seam = modes.as_slice()[0];
    assert_eq!((seam.peak, seam.bins), (0, 2));
    let x = seam.point[0];
    assert!(!(-0.99..=0.99).contains(&x), "{x}");
    assert!(distance2(&g, [-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]) < 1e-10);
}

#[test]
fn underflowed_clusters_sit_at_their_peak() {
    // At a tiny temperature the second cluster's weights underflow to 0.
    let g = line();
    let z = logits(21, &[(2, 5.0), (18, 1.0)]);
    let mut s = TopK::<64, 64>::new();
    let p = ModeParams {
        temperature: 1e-3,
        ..params(2, 0.1)
    };
    let m = p.modes(&g, &z, &mut s).unwrap();
    let weak = m.as_slice()[1];
    assert_eq!(weak.log_share, f32::NEG_INFINITY);
    close3(weak.point, [0.8, 0.0, 0.0], 1e-6);
}

#[test]
fn mode_and_chain_text_forms() {
    let p = |s: &str| s.parse::<Decoder>().unwrap();
    assert_eq!(p("mode:64:0.3"), Decoder::Mode(params(64, 0.3)));
    assert_eq!(
        p("mode:64:0.3:0.5:fast"),
        Decoder::Mode(ModeParams {
            temperature: 0.5,
            exp: Exp::Fast,
            ..params(64, 0.3)
        })
    );
    let chain = |carry| {
        Decoder::Chain(ChainParams {
            modes: params(32, 0.25),
            smooth: 0.2,
            carry,
        })
    };
    assert_eq!(p("chain:32:0.25:0.2"), chain(Carry::Off));
    assert_eq!(p("chain:32:0.25:0.2:1.0:carry"), chain(Carry::Mode));
    assert_eq!(p("chain:32:0.25:0.2:ensemble"), chain(Carry::Ensemble));
    for (d, text) in [
        (chain(Carry::Off), "chain:32:0.25:0.2:1.0"),
        (chain(Carry::Mode), "chain:32:0.25:0.2:1.0:carry"),
        (chain(Carry::Ensemble), "chain:32:0.25:0.2:1.0:ensemble"),
        (Decoder::Mode(params(10, 0.5)), "mode:10:0.5:1.0"),
        (
            Decoder::Mode(ModeParams {
                exp: Exp::Fast,
                ..params(10, 0.5)
            }),
            "mode:10:0.5:1.0:fast",
        ),
    ] {
        assert_eq!(d.to_string(), text);
        assert_eq!(text.parse::<Decoder>().unwrap(), d);
    }
    for bad in [
        "mode",
        "mode:10",
        "mode:10:0.3:1.0:2.0",
        "mode:10:0.3:carry",
        "chain:10:0.3",
        "chain:10:0.3:0.2:1.0:2.0",
        "chain:10:0.3:0.2:fast:carry",
        "chain:10:0.3:0.2:carry:ensemble",
        "topk:10:carry",
    ] {
        assert_eq!(bad.parse::<Decoder>(), Err(Error::DecoderText), "{bad:?}");
    }
    for (bad, name) in [
        ("mode:0:0.3", "k"),
        ("mode:10:0", "radius"),
        ("mode:10:nan", "radius"),
        ("mode:10:0.3:-1", "temperature"),
        ("chain:10:0.3:0", "smooth"),
        ("chain:10:0.3:inf:1.0:carry", "smooth"),
    ] {
        match bad.parse::<Decoder>() {
            Err(Error::InvalidParameter { name: n, .. }) => assert_eq!(n, name, "{bad:?}"),
            other => panic!("{bad:?} gave {other:?}"),
        }
    }
    let d = p("chain:300:0.3:0.2:fast");
    assert_eq!(
        (d.top_k(), d.exp(), d.mode_params().map(|m| m.k)),
        (300, Exp::Fast, Some(300))
    );
    assert_eq!(d.with_exp(Exp::Exact).exp(), Exp::Exact);
}

#[test]
fn mode_search_errors_are_typed() {
    let g = line();
    let mut s = TopK::<8, 64>::new();
    let p = params(4, 0.3);
    assert!(matches!(
        p.modes(&g, &[0.0; 20], &mut s),
        Err(Error::Length {
            expected: 21,
            actual: 20,
            ..
        })
    ));
    let mut z = vec![0.0f32; 21];
    z[7] = f32::NAN;
    assert!(matches!(
        p.modes(&g, &z, &mut s),
        Err(Error::NonFinite { index: 7, .. })
    ));
    assert!(matches!(
        params(9, 0.3).modes(&g, &[0.0; 21], &mut s),
        Err(Error::TopKTooLarge { k: 9, max: 8 })
    ));
    assert!(matches!(
        ModeParams { radius: -1.0, ..p }.modes(&g, &[0.0; 21], &mut s),
        Err(Error::InvalidParameter { name: "radius", .. })
    ));
}
