#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests with hand-computed expected values.
//!
//! Every literal below was derived by hand or with a short python3 one-off (plain `math`, no
//! numpy); the comment next to it says how. Tolerances are a few f32 ulps of the quantity unless
//! noted.

use actionmap_core::error::What;
use actionmap_core::format::{self, MAGIC, PAYLOAD_ALIGN, PREAMBLE, VERSION};
use actionmap_core::math::Exp;
use actionmap_core::norm::quantile_sorted;
use actionmap_core::spec::{HeadKind, Kind, Param};
use actionmap_core::synth::Rng;
use actionmap_core::topk::{argmax, TopK};
use actionmap_core::{
    loss, nn, ActionLayout, Axis, AxisNorm, Blob, Decoder, Error, FixedGrid, Grid3, GripperMap,
    Head, HeadSpec, Heatmap, InputMode, LogitsMut, ABLATION,
};

// ---------------------------------------------------------------------------------------------
// helpers
// ---------------------------------------------------------------------------------------------

#[track_caller]
fn close(actual: f32, expected: f32, tol: f32) {
    assert!(
        (actual - expected).abs() <= tol,
        "expected {expected}, got {actual} (tolerance {tol})"
    );
}

#[track_caller]
fn close3(actual: [f32; 3], expected: [f32; 3], tol: f32) {
    for a in 0..3 {
        assert!(
            (actual[a] - expected[a]).abs() <= tol,
            "axis {a}: expected {expected:?}, got {actual:?} (tolerance {tol})"
        );
    }
}

#[track_caller]
fn close_slice(actual: &[f32], expected: &[f32], tol: f32) {
    assert_eq!(actual.len(), expected.len(), "lengths differ");
    for (i, (a, e)) in actual.iter().zip(expected).enumerate() {
        assert!(
            (a - e).abs() <= tol,
            "index {i}: expected {expected:?}, got {actual:?} (tolerance {tol})"
        );
    }
}

/// Distance on the circle of period 2 (normalized periodic axes over [-1, 1]).
fn wrapped(a: f32, b: f32) -> f32 {
    let d = (a - b).abs() % 2.0;
    d.min(2.0 - d)
}

fn ax(lo: f32, hi: f32, n: usize) -> Axis {
    Axis::new(lo, hi, n).unwrap()
}

/// x: -1, 0, 1; y: 0, 1; z: -2, -1, 0, 1, 2. Shape [3, 2, 5], flat = (ix * 2 + iy) * 5 + iz.
fn grid_325() -> Grid3 {
    Grid3::new([ax(-1.0, 1.0, 3), ax(0.0, 1.0, 2), ax(-2.0, 2.0, 5)])
}

/// x periodic -1..1 in 9 bins (step 0.25), y 0..1 in 2 bins, z periodic -1..1 in 3 bins.
/// Shape [9, 2, 3], flat = (ix * 2 + iy) * 3 + iz.
fn grid_periodic() -> Grid3 {
    Grid3::new([
        ax(-1.0, 1.0, 9).periodic(true),
        ax(0.0, 1.0, 2),
        ax(-1.0, 1.0, 3).periodic(true),
    ])
}

fn scratch() -> TopK<64, 16> {
    TopK::new()
}

// ---------------------------------------------------------------------------------------------
// grid
// ---------------------------------------------------------------------------------------------

#[test]
fn axis_centers_are_linspace_with_both_ends() {
    // linspace(-1.2, 1.2, 5) = -1.2, -0.6, 0, 0.6, 1.2
    let a = Axis::padded(0.2, 5).unwrap();
    assert_eq!((a.lo(), a.hi(), a.len()), (-1.2, 1.2, 5));
    close(a.step(), 0.6, 1e-6);
    for (i, e) in [-1.2f32, -0.6, 0.0, 0.6, 1.2].into_iter().enumerate() {
        close(a.center(i), e, 1e-6);
    }
    // A single bin sits at lo and has step 0.
    let one = ax(0.5, 2.0, 1);
    assert_eq!((one.center(0), one.step(), one.nearest(7.0)), (0.5, 0.0, 0));
    assert!(!a.is_empty() && !a.is_periodic());
}

#[test]
fn axis_rejects_bad_bounds_and_counts() {
    for (lo, hi, n) in [
        (1.0, -1.0, 8),
        (0.0, 0.0, 8),
        (f32::NAN, 1.0, 8),
        (-1.0, f32::INFINITY, 8),
        (-1.0, 1.0, 0),
        (-1.0, 1.0, 257),
        (-1.0, 1.0, 70_000),
    ] {
        assert_eq!(
            Axis::new(lo, hi, n).map(|_| ()).unwrap_err().to_string(),
            Error::InvalidAxis { lo, hi, n }.to_string()
        );
    }
    assert!(Axis::new(-1.0, 1.0, 256).is_ok());
    assert!(matches!(
        Axis::padded(-0.1, 4),
        Err(Error::InvalidParameter { name: "pad", .. })
    ));
    assert!(matches!(
        Axis::padded(f32::NAN, 4),
        Err(Error::InvalidParameter { name: "pad", .. })
    ));
}

#[test]
fn axis_nearest_clamp_and_periodic_wrap() {
    let a = ax(-1.0, 1.0, 5); // centers -1, -0.5, 0, 0.5, 1
    assert_eq!(a.nearest(0.26), 3); // (0.26 + 1) / 0.5 = 2.52 -> 3
    assert_eq!(a.nearest(0.24), 2); // 2.48 -> 2
    assert_eq!(a.nearest(-9.0), 0); // clamped to -1
    assert_eq!(a.nearest(9.0), 4); // clamped to 1
    assert_eq!(a.clamp(1.7), 1.0);
    assert_eq!(a.distance(-0.9, 0.9), 1.8);

    let p = ax(-1.0, 1.0, 5).periodic(true);
    close(p.period(), 2.0, 0.0);
    // 0.9 rounds to bin 4 (= +1), which is the same angle as bin 0: reported as 0.
    assert_eq!(p.nearest(0.9), 0);
    // 1.2 wraps to -0.8 -> bin 0; -1.3 wraps to 0.7 -> (0.7 + 1) / 0.5 = 3.4 -> bin 3.
    assert_eq!(p.nearest(1.2), 0);
    assert_eq!(p.nearest(-1.3), 3);
    close(p.clamp(1.2), -0.8, 1e-6);
    close(p.clamp(-1.3), 0.7, 1e-6);
    // Wrapped distance: |0.9 - (-0.9)| = 1.8 -> min(1.8, 2 - 1.8) = 0.2.
    close(p.distance(-0.9, 0.9), 0.2, 1e-6);
    close(p.distance(0.1, 4.3), 0.2, 1e-5); // 4.2 mod 2 = 0.2
                                            // angle: lo -> -pi, hi -> pi, 0.5 -> pi/2; from_angle inverts it.
    close(p.angle(-1.0), -core::f32::consts::PI, 1e-6);
    close(p.angle(1.0), core::f32::consts::PI, 1e-6);
    close(p.angle(0.5), core::f32::consts::FRAC_PI_2, 1e-6);
    close(p.from_angle(core::f32::consts::FRAC_PI_2), 0.5, 1e-6);
}

#[test]
fn grid_ravel_unravel_center_nearest() {
    let g = grid_325();
    assert_eq!(g.shape(), [3, 2, 5]);
    assert_eq!(g.bins(), 30);
    // flat = ix*ny*nz + iy*nz + iz = 2*10 + 1*5 + 3 = 28
    assert_eq!(g.ravel([2, 1, 3]), Some(28));
    assert_eq!(g.unravel(28), Some([2, 1, 3]));
    assert_eq!(g.ravel([0, 0, 0]), Some(0));
    assert_eq!(g.ravel([1, 0, 2]), Some(12));
    assert_eq!(g.ravel([3, 0, 0]), None);
    assert_eq!(g.ravel([0, 2, 0]), None);
    assert_eq!(g.ravel([0, 0, 5]), None);
    assert_eq!(g.unravel(30), None);
    assert_eq!(g.center(28), Some([1.0, 1.0, 1.0]));
    assert_eq!(g.center(12), Some([0.0, 0.0, 0.0]));
    assert_eq!(g.center(30), None);
    for flat in 0..30 {
        assert_eq!(g.ravel(g.unravel(flat).unwrap()), Some(flat));
        assert_eq!(g.nearest(g.center(flat).unwrap()), flat);
    }
    // [0.3, 0.7, -1.6]: x -> 0 (bin 1), y -> 1 (bin 1), z -> -2 (bin 0): flat 15.
    assert_eq!(g.nearest([0.3, 0.7, -1.6]), 15);
    // Out of the grid: clamped to the corner [1, 1, 2] = flat 29.
    assert_eq!(g.nearest([5.0, 5.0, 5.0]), 29);
    assert_eq!(g.clamp([5.0, -5.0, 0.5]), [1.0, 0.0, 0.5]);

    // The doc's cube: [2, 3, 4] over linspace(-1, 1, n) per axis.
    let c = Grid3::cube(ax(-1.0, 1.0, 5), [2, 3, 4]).unwrap();
    assert_eq!(c.ravel([1, 2, 3]), Some(23));
    assert_eq!(c.center(23), Some([1.0, 1.0, 1.0]));
    assert_eq!(c.center(0), Some([-1.0, -1.0, -1.0]));
    // flat 13 = [1, 0, 1]: x 1, y -1, z = -1 + 2/3.
    let c13 = c.center(13).unwrap();
    close3(c13, [1.0, -1.0, -1.0 / 3.0], 1e-6);
    assert!(Grid3::cube(ax(-1.0, 1.0, 5), [2, 0, 4]).is_err());
    assert!(Grid3::cube(ax(-1.0, 1.0, 5).periodic(true), [2, 3, 4])
        .unwrap()
        .axes()
        .iter()
        .all(Axis::is_periodic));
    assert!(c.validate().is_ok());
}

#[test]
fn fixed_grid_and_heatmap_flat_views_match_runtime_grid() {
    let fg = FixedGrid::<2, 3, 4>::new(-1.0, 1.0, false).unwrap();
    assert_eq!(FixedGrid::<2, 3, 4>::BINS, 24);
    let g = *fg.grid();
    assert_eq!(g.shape(), [2, 3, 4]);
    assert_eq!(g, Grid3::cube(ax(-1.0, 1.0, 1), [2, 3, 4]).unwrap());
    let mut h: Heatmap<2, 3, 4> = fg.heatmap();
    assert!(h.as_flat().iter().all(|&v| v == 0.0));
    for ix in 0..2 {
        for iy in 0..3 {
            for iz in 0..4 {
                h.cells[ix][iy][iz] = (100 * ix + 10 * iy + iz) as f32;
            }
        }
    }
    let flat = h.as_flat();
    assert_eq!(flat.len(), 24);
    for (f, &v) in flat.iter().enumerate() {
        let [ix, iy, iz] = g.unravel(f).unwrap();
        assert_eq!(v, (100 * ix + 10 * iy + iz) as f32);
    }
    // Writing through the flat view lands in cells[ix][iy][iz].
    h.as_flat_mut()[g.ravel([1, 2, 3]).unwrap()] = -7.0;
    assert_eq!(h.cells[1][2][3], -7.0);
    // Decoding the heatmap through its flat view finds that cell when it is the max.
    h.as_flat_mut()[g.ravel([0, 1, 2]).unwrap()] = 1e3;
    let u = Decoder::Argmax
        .decode(fg.grid(), h.as_flat(), &mut scratch())
        .unwrap();
    assert_eq!(Some(u), g.center(g.ravel([0, 1, 2]).unwrap()));

    let fp = FixedGrid::<4, 4, 4>::new(-1.0, 1.0, true).unwrap();
    assert!(fp.grid().axes().iter().all(Axis::is_periodic));
    assert!(FixedGrid::<4, 4, 4>::new(1.0, -1.0, false).is_err());
    assert!(FixedGrid::<0, 4, 4>::new(-1.0, 1.0, false).is_err());
}

#[test]
fn presets_match_the_paper() {
    use actionmap_core::grid::preset;
    assert_eq!(preset::LIBERO_OFT.trans, [48, 48, 24]);
    assert_eq!(preset::LIBERO_OFT.rot, [24, 24, 24]);
    assert_eq!(preset::LIBERO_OFT.sigma, 0.1);
    assert_eq!(preset::PI05.sigma, 0.15);
    assert_eq!(preset::by_name("coarse"), Some(preset::ABLATION_COARSE));
    assert_eq!(preset::by_name("nope"), None);
    assert_eq!(preset::LiberoTrans::BINS, 48 * 48 * 24);
}

// ---------------------------------------------------------------------------------------------
// normalization
// ---------------------------------------------------------------------------------------------

#[test]
fn axis_norm_normalize_clamp_denormalize() {
    let n = AxisNorm::new(-0.5, 1.5).unwrap();
    // u = 2 (a - q01) / (q99 - q01) - 1
    close(n.normalize(-0.5), -1.0, 1e-7);
    close(n.normalize(1.5), 1.0, 1e-7);
    close(n.normalize(0.0), -0.5, 1e-7); // 2 * 0.5 / 2 - 1
    close(n.normalize(3.5), 3.0, 1e-6); // 2 * 4 / 2 - 1, not clamped
                                        // Clamped to [-1 - pad, 1 + pad].
    close(n.normalize_clamped(3.5, 0.2), 1.2, 1e-7);
    close(n.normalize_clamped(-9.0, 0.0), -1.0, 1e-7);
    close(n.normalize_clamped(0.0, 0.2), -0.5, 1e-7);
    // a = 0.5 (u + 1)(q99 - q01) + q01
    close(n.denormalize(-1.0), -0.5, 1e-7);
    close(n.denormalize(0.6), 1.1, 1e-6); // 0.5 * 1.6 * 2 - 0.5
    close(n.denormalize(1.2), 1.7, 1e-6);
    // Degenerate q01 == q99: normalizes to 0, maps back to q01.
    let flat = AxisNorm::new(0.3, 0.3).unwrap();
    assert_eq!(flat.normalize(7.0), 0.0);
    assert_eq!(flat.normalize(-1e30), 0.0);
    assert_eq!(flat.normalize_clamped(7.0, 0.2), 0.0);
    assert_eq!(flat.denormalize(0.9), 0.3);
    // Identity for the gripper.
    assert_eq!(AxisNorm::IDENTITY.normalize(0.25), 0.25);
    assert_eq!(AxisNorm::IDENTITY.denormalize(-0.75), -0.75);
}

#[test]
fn axis_norm_rejects_bad_stats() {
    assert!(matches!(
        AxisNorm::new(1.0, 0.0),
        Err(Error::InvalidParameter { name: "q99", .. })
    ));
    assert!(matches!(
        AxisNorm::new(f32::NAN, 0.0),
        Err(Error::InvalidParameter { name: "q01", .. })
    ));
    assert!(matches!(
        AxisNorm::new(0.0, f32::INFINITY),
        Err(Error::InvalidParameter { name: "q99", .. })
    ));
    assert!(matches!(
        AxisNorm::new(f32::NEG_INFINITY, 0.0),
        Err(Error::InvalidParameter { name: "q01", .. })
    ));
    let bad = AxisNorm { q01: 2.0, q99: 1.0 };
    assert!(bad.validate().is_err());
    assert!(AxisNorm::IDENTITY.validate().is_ok());
}

#[test]
fn quantile_sorted_matches_numpy_linear() {
    // numpy default ("linear"): pos = q (n - 1), interpolate between floor and ceil.
    let d = [1.0f32, 2.0, 4.0, 8.0, 16.0];
    // q = 0.01: pos 0.04 -> 1 + 0.04 * (2 - 1) = 1.04
    close(quantile_sorted(&d, 0.01).unwrap(), 1.04, 1e-6);
    // q = 0.99: pos 3.96 -> 8 + 0.96 * (16 - 8) = 15.68
    close(quantile_sorted(&d, 0.99).unwrap(), 15.68, 1e-5);
    // q = 0.5: pos 2 -> 4 exactly; q = 0.6: pos 2.4 -> 4 + 0.4 * 4 = 5.6
    assert_eq!(quantile_sorted(&d, 0.5), Some(4.0));
    close(quantile_sorted(&d, 0.6).unwrap(), 5.6, 1e-6);
    assert_eq!(quantile_sorted(&d, 0.0), Some(1.0));
    assert_eq!(quantile_sorted(&d, 1.0), Some(16.0));
    // np.quantile(np.arange(10) ** 2, 0.25) = 5.25 (pos 2.25 between 4 and 9)
    let sq: Vec<f32> = (0..10).map(|i| (i * i) as f32).collect();
    close(quantile_sorted(&sq, 0.25).unwrap(), 5.25, 1e-6);
    // np.quantile(np.arange(10) ** 2, 0.99): pos 8.91 -> 64 + 0.91 * (81 - 64) = 79.47
    close(quantile_sorted(&sq, 0.99).unwrap(), 79.47, 1e-4);
    assert_eq!(quantile_sorted(&[3.5], 0.37), Some(3.5));
    assert_eq!(quantile_sorted(&[], 0.5), None);
    assert_eq!(quantile_sorted(&d, -0.01), None);
    assert_eq!(quantile_sorted(&d, 1.01), None);
    assert_eq!(quantile_sorted(&d, f64::NAN), None);
}

// ---------------------------------------------------------------------------------------------
// action layout
// ---------------------------------------------------------------------------------------------

#[test]
fn layout_parse_and_print() {
    let l: ActionLayout = "xyz rpy g".parse().unwrap();
    assert_eq!(l, ActionLayout::XYZ_RPY_G);
    assert_eq!(
        (l.dim(), l.trans(), l.rot(), l.grip()),
        (7, [0, 1, 2], Some([3, 4, 5]), Some(6))
    );
    assert_eq!(l.to_string(), "xyz rpy g");
    let m: ActionLayout = "  xyz \t g ".parse().unwrap();
    assert_eq!(m, ActionLayout::XYZ_G);
    assert_eq!((m.dim(), m.rot(), m.grip()), (4, None, Some(3)));
    assert_eq!(m.to_string(), "xyz g");
    let t: ActionLayout = "xyz".parse().unwrap();
    assert_eq!((t.dim(), t.rot(), t.grip()), (3, None, None));
    assert_eq!(t.to_string(), "xyz");
    let tr: ActionLayout = "xyz rpy".parse().unwrap();
    assert_eq!((tr.dim(), tr.rot(), tr.grip()), (6, Some([3, 4, 5]), None));
    // Groups in another order keep their positions.
    let g_first: ActionLayout = "g xyz".parse().unwrap();
    assert_eq!(
        (g_first.dim(), g_first.trans(), g_first.grip()),
        (4, [1, 2, 3], Some(0))
    );
    assert_eq!(g_first.to_string(), "g xyz");
    let r_first: ActionLayout = "rpy g xyz".parse().unwrap();
    assert_eq!(
        (r_first.trans(), r_first.rot(), r_first.grip()),
        ([4, 5, 6], Some([0, 1, 2]), Some(3))
    );
    assert_eq!(r_first.to_string(), "rpy g xyz");
    for l in [l, m, t, tr, g_first, r_first] {
        assert!(l.validate().is_ok());
        assert_eq!(l.to_string().parse::<ActionLayout>().unwrap(), l);
    }
}

#[test]
fn layout_errors() {
    for bad in [
        "",
        "   ",
        "rpy g",
        "g",
        "xyz xyz",
        "xyz g g",
        "xyz rpy rpy",
        "xyzrpy",
        "XYZ",
        "xyz q",
        "xyz,g",
        "x y z",
    ] {
        assert_eq!(
            bad.parse::<ActionLayout>(),
            Err(Error::LayoutSpec),
            "{bad:?} should not parse"
        );
    }
    assert_eq!(
        Error::LayoutSpec.to_string(),
        "action layout must list xyz once, optionally rpy and g, e.g. \"xyz rpy g\""
    );
}

// ---------------------------------------------------------------------------------------------
// decoder text form
// ---------------------------------------------------------------------------------------------

#[test]
fn decoder_parse() {
    let p = |s: &str| s.parse::<Decoder>().unwrap();
    assert_eq!(
        p("topk:10:1.0"),
        Decoder::TopK {
            k: 10,
            temperature: 1.0,
            exp: Exp::Exact
        }
    );
    assert_eq!(p("topk:10:1.0"), Decoder::default());
    assert_eq!(
        p("topk:5"),
        Decoder::TopK {
            k: 5,
            temperature: 1.0,
            exp: Exp::Exact
        }
    );
    assert_eq!(
        p("topk:3:0.5:fast"),
        Decoder::TopK {
            k: 3,
            temperature: 0.5,
            exp: Exp::Fast
        }
    );
    assert_eq!(
        p("topk:7:fast"),
        Decoder::TopK {
            k: 7,
            temperature: 1.0,
            exp: Exp::Fast
        }
    );
    assert_eq!(
        p("softargmax"),
        Decoder::SoftArgmax {
            temperature: 1.0,
            exp: Exp::Exact
        }
    );
    assert_eq!(
        p("softargmax:0.3"),
        Decoder::SoftArgmax {
            temperature: 0.3,
            exp: Exp::Exact
        }
    );
    assert_eq!(
        p("softargmax:fast"),
        Decoder::SoftArgmax {
            temperature: 1.0,
            exp: Exp::Fast
        }
    );
    assert_eq!(p("mean:100"), Decoder::Mean { k: 100 });
    assert_eq!(p("argmax"), Decoder::Argmax);
    assert_eq!(p("  argmax \n"), Decoder::Argmax);
    assert_eq!(
        p("topk:65535:2e-3"),
        Decoder::TopK {
            k: 65535,
            temperature: 0.002,
            exp: Exp::Exact
        }
    );
}

#[test]
fn decoder_print_and_round_trip() {
    let cases = [
        (Decoder::default(), "topk:10:1.0"),
        (
            Decoder::TopK {
                k: 3,
                temperature: 0.5,
                exp: Exp::Fast,
            },
            "topk:3:0.5:fast",
        ),
        (
            Decoder::SoftArgmax {
                temperature: 0.3,
                exp: Exp::Exact,
            },
            "softargmax:0.3",
        ),
        (
            Decoder::SoftArgmax {
                temperature: 1.0,
                exp: Exp::Fast,
            },
            "softargmax:1.0:fast",
        ),
        (Decoder::Mean { k: 1000 }, "mean:1000"),
        (Decoder::Argmax, "argmax"),
    ];
    for (d, s) in cases {
        assert_eq!(d.to_string(), s);
        assert_eq!(s.parse::<Decoder>().unwrap(), d);
    }
    let printed: Vec<String> = ABLATION.iter().map(ToString::to_string).collect();
    assert_eq!(
        printed,
        [
            "topk:10:1.0",
            "softargmax:0.1",
            "softargmax:0.3",
            "softargmax:0.5",
            "softargmax:1.0",
            "topk:100:1.0",
            "topk:1000:1.0",
            "mean:10",
            "mean:100",
            "mean:1000",
            "argmax"
        ]
    );
    assert_eq!(ABLATION[0], Decoder::default());
    for d in ABLATION {
        assert_eq!(d.to_string().parse::<Decoder>().unwrap(), d);
        assert!(d.validate().is_ok());
    }
}

#[test]
fn decoder_rejects_bad_specs() {
    for bad in [
        "topk",
        "topk:",
        "topk:x",
        "topk:10:abc",
        "topk:-3",
        "topk:70000",
        "topk:1:2:3",
        "topk:10:1.0:fast:extra",
        "topk:10:fast:1.0",
        "topk:10:1.0:",
        "mean",
        "mean:10:fast",
        "mean:10:1.0",
        "argmax:3",
        "argmax:fast",
        "softargmax:1:2",
        "softargmax:abc",
        "garbage",
        "",
        "TOPK:10",
        "top-k:10",
        "soft_argmax",
        "hard_argmax",
    ] {
        assert_eq!(
            bad.parse::<Decoder>(),
            Err(Error::DecoderSpec),
            "{bad:?} should not parse"
        );
    }
    // Well-formed but out of range: rejected by validate with the parameter's name.
    for (bad, name) in [
        ("topk:0", "k"),
        ("topk:0:1.0", "k"),
        ("mean:0", "k"),
        ("softargmax:-1", "temperature"),
        ("softargmax:0", "temperature"),
        ("softargmax:nan", "temperature"),
        ("softargmax:inf", "temperature"),
        ("topk:10:-0.5", "temperature"),
        ("topk:10:0", "temperature"),
    ] {
        match bad.parse::<Decoder>() {
            Err(Error::InvalidParameter { name: n, .. }) => assert_eq!(n, name, "{bad:?}"),
            other => panic!("{bad:?} gave {other:?}"),
        }
    }
    assert_eq!(
        "softargmax:-1".parse::<Decoder>(),
        Err(Error::InvalidParameter {
            name: "temperature",
            value: -1.0
        })
    );
    assert!(Error::DecoderSpec
        .to_string()
        .starts_with("decoder spec must be topk:K[:T]"));
}

// ---------------------------------------------------------------------------------------------
// decoders
// ---------------------------------------------------------------------------------------------

/// -10 everywhere, 2 at flat 29 (center [1, 1, 2]), 1 at flat 0 ([-1, 0, -2]),
/// 0.5 at flat 12 ([0, 0, 0]).
fn peaks_325() -> Vec<f32> {
    let mut z = vec![-10.0f32; 30];
    z[29] = 2.0;
    z[0] = 1.0;
    z[12] = 0.5;
    z
}

/// z_i = ((7 i) mod 11) / 5 - 1 on grid_325 (python: the same formula in f64).
fn ramp_325() -> Vec<f32> {
    (0..30).map(|i| ((i * 7) % 11) as f32 / 5.0 - 1.0).collect()
}

#[test]
fn topk_decoder_values() {
    let g = grid_325();
    let z = peaks_325();
    let mut s = scratch();
    // k = 2, T = 1: weights softmax([2, 1]) = [0.7310586, 0.2689414] on [1, 1, 2] and
    // [-1, 0, -2]: x = 0.731 - 0.269, y = 0.731, z = 2 * (0.731 - 0.269) (python).
    let d: Decoder = "topk:2:1.0".parse().unwrap();
    close3(
        d.decode(&g, &z, &mut s).unwrap(),
        [0.462_117_16, 0.731_058_6, 0.924_234_3],
        1e-6,
    );
    // k = 3, T = 0.5: softmax([4, 2, 1]) over [1,1,2], [-1,0,-2], [0,0,0] (python).
    let d: Decoder = "topk:3:0.5".parse().unwrap();
    close3(
        d.decode(&g, &z, &mut s).unwrap(),
        [0.729_599_5, 0.843_794_7, 1.459_199_1],
        1e-6,
    );
    // k = 3, T = 1 (python).
    let d: Decoder = "topk:3".parse().unwrap();
    close3(
        d.decode(&g, &z, &mut s).unwrap(),
        [0.397_307_8, 0.628_531_7, 0.794_615_6],
        1e-6,
    );
    // Fast exp: math::exp_fast is within 1 ulp of libm's expf, so the point is the exact
    // decoder's to a few ulps.
    let d: Decoder = "topk:3:1.0:fast".parse().unwrap();
    let fast = d.decode(&g, &z, &mut s).unwrap();
    close3(fast, [0.397_307_8, 0.628_531_7, 0.794_615_6], 1e-6);
    let exact = "topk:3:1.0".parse::<Decoder>().unwrap();
    close3(fast, exact.decode(&g, &z, &mut s).unwrap(), 3e-7);
    // k = 1 is the argmax.
    let d: Decoder = "topk:1".parse().unwrap();
    assert_eq!(d.decode(&g, &z, &mut s).unwrap(), [1.0, 1.0, 2.0]);
    // k larger than the grid uses every bin: here softmax over all 30 logits.
    let all = Decoder::TopK {
        k: 60,
        temperature: 1.0,
        exp: Exp::Exact,
    };
    let soft = Decoder::SoftArgmax {
        temperature: 1.0,
        exp: Exp::Exact,
    };
    close3(
        all.decode(&g, &z, &mut s).unwrap(),
        soft.decode(&g, &z, &mut s).unwrap(),
        1e-5,
    );
}

#[test]
fn topk_decoder_doc_example() {
    // Grid [3, 1, 1] over -1, 0, 1 (y and z have one bin at -1); logits [0, 2, 2]:
    // softmax of the two tied 2s is 1/2 each, mean of 0 and 1 = 0.5.
    let grid = Grid3::cube(ax(-1.0, 1.0, 3), [3, 1, 1]).unwrap();
    let z = [0.0f32, 2.0, 2.0];
    let d: Decoder = "topk:2:1.0".parse().unwrap();
    assert_eq!(
        d.decode(&grid, &z, &mut scratch()).unwrap(),
        [0.5, -1.0, -1.0]
    );
    assert_eq!(
        Decoder::Argmax.decode(&grid, &z, &mut scratch()).unwrap(),
        [0.0, -1.0, -1.0]
    );
}

#[test]
fn softargmax_decoder_values() {
    let g = grid_325();
    let z = ramp_325();
    let mut s = scratch();
    // softmax(z / T) @ centers over all 30 voxels (python, f64).
    for (t, e) in [
        (1.0, [0.010_007_487, 0.520_281_76, 0.071_779_415]),
        (0.5, [0.007_528_431, 0.528_109_55, 0.121_026_78]),
        (0.1, [1.775_883e-6, 0.412_933_5, 0.289_689_23]),
    ] {
        let d = Decoder::SoftArgmax {
            temperature: t,
            exp: Exp::Exact,
        };
        close3(d.decode(&g, &z, &mut s).unwrap(), e, 2e-5);
    }
    // Uniform logits: the mean of all centers, [0, 0.5, 0].
    let u = [3.0f32; 30];
    close3(
        "softargmax"
            .parse::<Decoder>()
            .unwrap()
            .decode(&g, &u, &mut s)
            .unwrap(),
        [0.0, 0.5, 0.0],
        1e-6,
    );
    // Fast exp (math::exp_fast, within 1 ulp of libm's expf): the exact decoder's point to a
    // few ulps.
    let d: Decoder = "softargmax:0.5:fast".parse().unwrap();
    let fast = d.decode(&g, &z, &mut s).unwrap();
    close3(fast, [0.007_528_431, 0.528_109_55, 0.121_026_78], 2e-5);
    let exact = "softargmax:0.5".parse::<Decoder>().unwrap();
    close3(fast, exact.decode(&g, &z, &mut s).unwrap(), 3e-7);
}

#[test]
fn mean_and_argmax_decoder_values() {
    let g = grid_325();
    let z = peaks_325();
    let mut s = scratch();
    // mean:3: unweighted mean of [1,1,2], [-1,0,-2], [0,0,0] = [0, 1/3, 0].
    close3(
        Decoder::Mean { k: 3 }.decode(&g, &z, &mut s).unwrap(),
        [0.0, 1.0 / 3.0, 0.0],
        1e-6,
    );
    // mean:2: [1,1,2] and [-1,0,-2] -> [0, 0.5, 0].
    close3(
        Decoder::Mean { k: 2 }.decode(&g, &z, &mut s).unwrap(),
        [0.0, 0.5, 0.0],
        1e-6,
    );
    assert_eq!(
        Decoder::Argmax.decode(&g, &z, &mut s).unwrap(),
        [1.0, 1.0, 2.0]
    );
    // Ties go to the lower index: all-equal logits -> mean:2 takes flats 0 and 1
    // ([-1,0,-2], [-1,0,-1]) and argmax takes flat 0.
    let eq = [0.25f32; 30];
    close3(
        Decoder::Mean { k: 2 }.decode(&g, &eq, &mut s).unwrap(),
        [-1.0, 0.0, -1.5],
        1e-6,
    );
    assert_eq!(
        Decoder::Argmax.decode(&g, &eq, &mut s).unwrap(),
        [-1.0, 0.0, -2.0]
    );
    // Two equal maxima at flats 17 and 5: argmax is the lower one, flat 5 = (0 * 2 + 1) * 5 + 0
    // -> [0, 1, 0] -> center [-1, 1, -2].
    let mut two = vec![0.0f32; 30];
    two[17] = 4.0;
    two[5] = 4.0;
    assert_eq!(argmax(&two).unwrap(), 5);
    assert_eq!(
        Decoder::Argmax.decode(&g, &two, &mut s).unwrap(),
        [-1.0, 1.0, -2.0]
    );
}

#[test]
fn periodic_decoders_use_the_circular_mean() {
    let g = grid_periodic();
    let mut s = scratch();
    // -10 everywhere, 2 at [1, 1, 0] (flat 9: x -0.75, y 1, z -1), 1 at [7, 0, 2]
    // (flat 44: x 0.75, y 0, z 1).
    let mut z = vec![-10.0f32; 54];
    z[9] = 2.0;
    z[44] = 1.0;
    // topk:2: weights w = [0.731, 0.269] at angles -0.75 pi and 0.75 pi on x:
    // atan2(w . sin, w . cos) / pi = -0.8622085 (python), where the linear mean would be
    // -0.3465879. y is linear: 0.731. z: both centers are the angle pi -> +-1.
    let d: Decoder = "topk:2:1.0".parse().unwrap();
    let u = d.decode(&g, &z, &mut s).unwrap();
    close(u[0], -0.862_208_5, 1e-5);
    close(u[1], 0.731_058_6, 1e-6);
    assert!(wrapped(u[2], 1.0) < 1e-5, "{u:?}");
    // mean:2: -0.75 and 0.75 are symmetric about pi: the circular mean is +-1, not 0.
    let u = Decoder::Mean { k: 2 }.decode(&g, &z, &mut s).unwrap();
    assert!(wrapped(u[0], 1.0) < 1e-5, "{u:?}");
    close(u[1], 0.5, 1e-6);
    assert!(wrapped(u[2], 1.0) < 1e-5, "{u:?}");
    // argmax is the center itself.
    assert_eq!(
        Decoder::Argmax.decode(&g, &z, &mut s).unwrap(),
        [-0.75, 1.0, -1.0]
    );
    // softargmax over z_i = 2 sin(0.7 i) (python: circular marginal means on x and z).
    let zs: Vec<f32> = (0..54).map(|i| 2.0 * (0.7 * i as f32).sin()).collect();
    for (t, e) in [
        (1.0, [0.916_406_45, 0.504_152_6]),
        (0.3, [0.887_766_9, 0.507_970_5]),
    ] {
        let d = Decoder::SoftArgmax {
            temperature: t,
            exp: Exp::Exact,
        };
        let u = d.decode(&g, &zs, &mut s).unwrap();
        close(u[0], e[0], 1e-4);
        close(u[1], e[1], 1e-4);
        assert!(wrapped(u[2], 1.0) < 1e-4, "{u:?}");
    }
    // Without periodicity the same logits give the linear mean on x: 0.731 * -0.75 + 0.269 * 0.75.
    let lin = Grid3::new([ax(-1.0, 1.0, 9), ax(0.0, 1.0, 2), ax(-1.0, 1.0, 3)]);
    let u = "topk:2:1.0"
        .parse::<Decoder>()
        .unwrap()
        .decode(&lin, &z, &mut s)
        .unwrap();
    close(u[0], -0.346_587_87, 1e-6);
    close(u[2], 0.268_941_4 - 0.731_058_6, 1e-6); // -w0 + w1
}

#[test]
fn decoders_report_typed_errors() {
    let g = grid_325();
    let mut s = scratch();
    let mut z = ramp_325();
    for d in ABLATION {
        assert_eq!(
            d.decode(&g, &z[..29], &mut s),
            Err(Error::Length {
                what: What::Logits,
                expected: 30,
                actual: 29
            })
        );
    }
    z[7] = f32::NAN;
    for d in ABLATION {
        assert_eq!(
            d.decode(&g, &z, &mut s),
            Err(Error::NonFinite {
                what: What::Logits,
                index: 7
            }),
            "{d}"
        );
    }
    z[7] = 0.0;
    z[3] = f32::NEG_INFINITY;
    for d in ABLATION {
        assert_eq!(
            d.decode(&g, &z, &mut s),
            Err(Error::NonFinite {
                what: What::Logits,
                index: 3
            }),
            "{d}"
        );
    }
    // k beyond the scratch capacity (K = 4) but within the grid.
    let z = ramp_325();
    let mut small = TopK::<4, 16>::new();
    assert_eq!(
        Decoder::Mean { k: 5 }.decode(&g, &z, &mut small),
        Err(Error::TopKTooLarge { k: 5, max: 4 })
    );
    assert!(Decoder::Mean { k: 4 }.decode(&g, &z, &mut small).is_ok());
    // Invalid parameters are caught even when built by hand.
    let bad = Decoder::TopK {
        k: 0,
        temperature: 1.0,
        exp: Exp::Exact,
    };
    assert!(matches!(
        bad.decode(&g, &z, &mut s),
        Err(Error::InvalidParameter { name: "k", .. })
    ));
    let bad = Decoder::SoftArgmax {
        temperature: f32::NAN,
        exp: Exp::Exact,
    };
    assert!(matches!(
        bad.decode(&g, &z, &mut s),
        Err(Error::InvalidParameter {
            name: "temperature",
            ..
        })
    ));
}

#[test]
fn softargmax_with_a_tiny_temperature_is_finite() {
    // A positive temperature whose reciprocal overflows must not produce NaN on a periodic
    // axis (0 * inf): it is either rejected or decodes to the argmax.
    let g = grid_periodic();
    let mut z = vec![0.0f32; 54];
    z[9] = 1.0;
    for t in [1e-40f32, f32::from_bits(1), 1e-38, 1e-30] {
        let d = Decoder::SoftArgmax {
            temperature: t,
            exp: Exp::Exact,
        };
        match d.decode(&g, &z, &mut scratch()) {
            Ok(u) => {
                assert!(u.iter().all(|v| v.is_finite()), "T = {t:e}: {u:?}");
                assert!(
                    wrapped(u[0], -0.75) < 1e-5 && (u[1] - 1.0).abs() < 1e-6,
                    "{u:?}"
                );
            }
            Err(e) => assert!(
                matches!(
                    e,
                    Error::InvalidParameter {
                        name: "temperature",
                        ..
                    }
                ),
                "{e}"
            ),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// confidence
// ---------------------------------------------------------------------------------------------

#[test]
fn confidence_values() {
    let g = grid_325();
    let mut s = scratch();
    // Uniform logits: normalized entropy 1; mass of k bins = k / 30.
    let u = [1.5f32; 30];
    for (d, mass) in [
        (Decoder::default(), 10.0 / 30.0),
        (Decoder::Mean { k: 3 }, 3.0 / 30.0),
        (Decoder::Argmax, 1.0 / 30.0),
        // The 3x3x3 block around the argmax (flat 0, a corner) clipped to the grid:
        // 2 * 2 * 2 = 8 voxels.
        ("softargmax".parse().unwrap(), 8.0 / 30.0),
    ] {
        let c = d.confidence(&g, &u, &mut s).unwrap();
        close(c.entropy, 1.0, 1e-6);
        close(c.peak_mass, mass, 1e-6);
    }
    // ramp_325 (python): H / ln 30 = 0.94735468; top-10 mass 0.58135676; argmax (flat 3,
    // [0, 0, 3]) mass 0.07364115; its 3x3x3 neighbourhood 0.44528901.
    let z = ramp_325();
    for (d, mass) in [
        (Decoder::default(), 0.581_356_76),
        (Decoder::Argmax, 0.073_641_15),
        ("softargmax:0.1".parse().unwrap(), 0.445_289),
    ] {
        let c = d.confidence(&g, &z, &mut s).unwrap();
        close(c.entropy, 0.947_354_7, 1e-5);
        close(c.peak_mass, mass, 1e-5);
    }
    // One logit 2 above the rest (python): p = e^2 / (e^2 + 29) = 0.2030571,
    // H / ln 30 = 0.9373622.
    let mut p = [0.0f32; 30];
    p[7] = 2.0;
    let c = Decoder::Argmax.confidence(&g, &p, &mut s).unwrap();
    close(c.peak_mass, 0.203_057_1, 1e-6);
    close(c.entropy, 0.937_362_2, 1e-5);
    // One-hot-ish: entropy ~0, peak mass ~1.
    p[7] = 60.0;
    for d in ABLATION {
        let c = d.confidence(&g, &p, &mut s).unwrap();
        assert!(c.entropy < 1e-6, "{d}: {c:?}");
        close(c.peak_mass, 1.0, 1e-6);
    }
    // Errors are typed.
    p[2] = f32::NAN;
    assert!(matches!(
        Decoder::Argmax.confidence(&g, &p, &mut s),
        Err(Error::NonFinite { index: 2, .. })
    ));
    assert!(matches!(
        Decoder::Argmax.confidence(&g, &p[..4], &mut s),
        Err(Error::Length { .. })
    ));
}

#[test]
fn confidence_is_finite_for_extreme_finite_logits() {
    // exp(x - m) underflows to 0 where x - m overflows to -inf; 0 * -inf must not give NaN.
    let g = Grid3::cube(ax(-1.0, 1.0, 4), [4, 1, 1]).unwrap();
    let z = [3e38f32, -3e38, 0.0, 1.0];
    for d in ABLATION {
        let c = d.confidence(&g, &z, &mut scratch()).unwrap();
        assert!(
            c.entropy.is_finite() && c.peak_mass.is_finite(),
            "{d}: {c:?}"
        );
        assert!(c.entropy < 1e-6, "{d}: {c:?}");
        close(c.peak_mass, 1.0, 1e-6);
    }
}

// ---------------------------------------------------------------------------------------------
// Gaussian-blob target
// ---------------------------------------------------------------------------------------------

/// x: -1, 0, 1; y: 0, 1; z: -1, 1. Shape [3, 2, 2].
fn grid_322() -> Grid3 {
    Grid3::new([ax(-1.0, 1.0, 3), ax(0.0, 1.0, 2), ax(-1.0, 1.0, 2)])
}

#[test]
fn blob_values() {
    let g = grid_322();
    // a = [0.2, 0.3, -0.4], sigma = 0.5: per axis exp(-d^2 / 0.5), normalized (python).
    let q = Blob::new(&g, [0.2, 0.3, -0.4], 0.5).unwrap();
    close_slice(
        q.factor(0),
        &[0.044_647_48, 0.734_212_1, 0.221_140_43],
        1e-6,
    );
    close_slice(q.factor(1), &[0.689_974_5, 0.310_025_5], 1e-6);
    close_slice(q.factor(2), &[0.960_834_3, 0.039_165_72], 1e-6);
    assert!(q.factor(3).is_empty());
    assert_eq!(q.bins(), 12);
    // The dense target, row-major (python, outer product; equals eq. (1) to 6e-17).
    let full = [
        0.029_599_1,
        0.001_206_524_5,
        0.013_299_733,
        0.000_542_126_4,
        0.486_746_73,
        0.019_840_87,
        0.218_709_4,
        0.008_915_077,
        0.146_605_3,
        0.005_975_955,
        0.065_874_01,
        0.002_685_169_7,
    ];
    let mut dense = [0.0f32; 12];
    q.fill(&mut dense).unwrap();
    close_slice(&dense, &full, 1e-6);
    for (i, &e) in full.iter().enumerate() {
        close(q.prob(i), e, 1e-6);
    }
    assert_eq!(q.prob(12), 0.0);
    let mut seen = Vec::new();
    q.for_each(|i, v| seen.push((i, v)));
    assert_eq!(seen.len(), 12);
    for (j, (i, v)) in seen.into_iter().enumerate() {
        assert_eq!(i, j);
        close(v, full[j], 1e-6);
    }
    // Entropy in nats: -sum q ln q = 1.48374354 (python).
    close(q.entropy(), 1.483_743_5, 1e-5);
    // dot with z_i = 0.1 i - 0.5: 0.0365188552 (python).
    let z: Vec<f32> = (0..12).map(|i| 0.1 * i as f32 - 0.5).collect();
    close(q.dot(&z).unwrap(), 0.036_518_855, 1e-6);
    // Length checks.
    assert_eq!(
        q.fill(&mut [0.0; 11]),
        Err(Error::Length {
            what: What::Target,
            expected: 12,
            actual: 11
        })
    );
    assert!(matches!(q.dot(&z[..5]), Err(Error::Length { .. })));
}

#[test]
fn blob_on_a_periodic_axis_wraps() {
    // Periodic -1..1 in 5 bins, a = 0.9, sigma = 0.3: wrapped distances 0.1, 0.6, 0.9, 0.4, 0.1
    // (python). The two ends are the same angle and get the same mass.
    let g = Grid3::new([
        ax(-1.0, 1.0, 5).periodic(true),
        ax(-1.0, 1.0, 1),
        ax(-1.0, 1.0, 1),
    ]);
    let q = Blob::new(&g, [0.9, -1.0, -1.0], 0.3).unwrap();
    close_slice(
        q.factor(0),
        &[
            0.386_188_6,
            0.055_250_72,
            0.004_535_255,
            0.167_836_87,
            0.386_188_6,
        ],
        1e-6,
    );
    assert_eq!(q.factor(1), &[1.0]);
    // The same point on a linear axis puts almost everything on the last bin.
    let lin = Grid3::cube(ax(-1.0, 1.0, 5), [5, 1, 1]).unwrap();
    let q = Blob::new(&lin, [0.9, -1.0, -1.0], 0.3).unwrap();
    assert!(q.factor(0)[0] < 1e-6 && q.factor(0)[4] > 0.6);
}

#[test]
fn blob_for_a_point_outside_the_grid() {
    // eq. (1) is not truncated: a point 0.1 beyond the last center keeps a blob shape. On x
    // (-1, 0, 1), a = 1.1, sigma = 0.5: weights exp(-2 * [2.1^2, 1.1^2, 0.1^2]) normalized =
    // [1.5096e-4, 0.0907, 0.9092] (python).
    let g = Grid3::cube(ax(-1.0, 1.0, 3), [3, 1, 1]).unwrap();
    let q = Blob::new(&g, [1.1, -1.0, -1.0], 0.5).unwrap();
    let e = [(-8.82f64).exp(), (-2.42f64).exp(), (-0.02f64).exp()];
    let t: f64 = e.iter().sum();
    close_slice(q.factor(0), &e.map(|v| (v / t) as f32), 1e-6);
    // Far away, all mass is on the nearest edge bin, for any finite point.
    for a in [1e3f32, 1e10, 1e20, 3e38, f32::MAX] {
        let q = Blob::new(&g, [a, -a, 0.0], 0.1).unwrap();
        assert_eq!(q.factor(0), &[0.0, 0.0, 1.0], "a = {a:e}");
        let mut dense = [0.0f32; 3];
        q.fill(&mut dense).unwrap();
        assert_eq!(dense, [0.0, 0.0, 1.0], "a = {a:e}");
        let q = Blob::new(&g, [-a, 0.0, 0.0], 0.1).unwrap();
        assert_eq!(q.factor(0), &[1.0, 0.0, 0.0], "a = {a:e}");
    }
}

#[test]
fn blob_with_extreme_sigmas_is_finite() {
    // sigma^2 underflows to 0 (1 / (2 sigma^2) = inf): the target is one-hot at the nearest bin.
    let g = Grid3::cube(ax(-1.0, 1.0, 3), [3, 1, 1]).unwrap();
    for s in [1e-20f32, 1e-30, f32::from_bits(1)] {
        let q = Blob::new(&g, [0.3, -1.0, -1.0], s).unwrap();
        assert_eq!(q.factor(0), &[0.0, 1.0, 0.0], "sigma {s:e}");
        // Exactly between two bins: half each.
        let q = Blob::new(&g, [0.5, -1.0, -1.0], s).unwrap();
        assert_eq!(q.factor(0), &[0.0, 0.5, 0.5], "sigma {s:e}");
    }
    // sigma^2 overflows: uniform.
    let q = Blob::new(&g, [0.3, -1.0, -1.0], 1e30).unwrap();
    close_slice(q.factor(0), &[1.0 / 3.0; 3], 1e-7);
    let q = Blob::new(&g, [1e30, -1.0, -1.0], 1e30).unwrap();
    assert!(q.factor(0).iter().all(|v| v.is_finite()));
    close(q.factor(0).iter().sum::<f32>(), 1.0, 1e-6);
}

#[test]
fn blob_rejects_bad_inputs() {
    let g = grid_322();
    for s in [0.0f32, -0.1, f32::NAN, f32::INFINITY] {
        assert!(matches!(
            Blob::new(&g, [0.0; 3], s),
            Err(Error::InvalidParameter { name: "sigma", .. })
        ));
    }
    assert_eq!(
        Blob::new(&g, [0.0, f32::NAN, 0.0], 0.1).map(|_| ()),
        Err(Error::NonFinite {
            what: What::Action,
            index: 1
        })
    );
    assert_eq!(
        Blob::new(&g, [0.0, 0.0, f32::NEG_INFINITY], 0.1).map(|_| ()),
        Err(Error::NonFinite {
            what: What::Action,
            index: 2
        })
    );
}

// ---------------------------------------------------------------------------------------------
// losses
// ---------------------------------------------------------------------------------------------

#[test]
fn soft_cross_entropy_and_gradient_values() {
    let g = grid_322();
    let q = Blob::new(&g, [0.2, 0.3, -0.4], 0.5).unwrap();
    let z: Vec<f32> = (0..12).map(|i| 0.1 * i as f32 - 0.5).collect();
    // CE = logsumexp(z) - q . z = 2.55726719 (python).
    close(loss::soft_cross_entropy(&z, &q).unwrap(), 2.557_267_2, 2e-6);
    // Gradient of 0.25 * CE: 0.25 * (softmax(z) - q) (python).
    let mut grad = z.clone();
    let ce = loss::soft_cross_entropy_grad(&mut grad, &q, 0.25).unwrap();
    close(ce, 2.557_267_2, 2e-6);
    close_slice(
        &grad,
        &[
            0.003_932_727,
            0.012_222_72,
            0.010_516_616,
            0.015_161_746,
            -0.104_780_58,
            0.013_723_92,
            -0.034_028_19,
            0.020_592_087,
            -0.011_430_378,
            0.026_379_468,
            0.014_336_432,
            0.033_373_425,
        ],
        1e-6,
    );
    // The gradient of a softmax CE sums to zero.
    assert!(grad.iter().sum::<f32>().abs() < 1e-6);
    // At z = ln q, CE equals the entropy of q (its minimum).
    let mut lq = [0.0f32; 12];
    q.fill(&mut lq).unwrap();
    lq.iter_mut().for_each(|v| *v = v.ln());
    close(
        loss::soft_cross_entropy(&lq, &q).unwrap(),
        1.483_743_5,
        1e-5,
    );
    // Errors: NaN (first index reported), wrong length.
    let mut bad = z.clone();
    bad[4] = f32::NAN;
    bad[9] = f32::INFINITY;
    assert_eq!(
        loss::soft_cross_entropy(&bad, &q),
        Err(Error::NonFinite {
            what: What::Logits,
            index: 4
        })
    );
    assert_eq!(
        loss::soft_cross_entropy_grad(&mut bad, &q, 1.0),
        Err(Error::NonFinite {
            what: What::Logits,
            index: 4
        })
    );
    assert!(matches!(
        loss::soft_cross_entropy(&z[..11], &q),
        Err(Error::Length {
            what: What::Target,
            ..
        })
    ));
}

#[test]
fn one_hot_cross_entropy_gradient_values() {
    // z = [0.5, -1, 2], label 1: CE = lse(z) - z_1 = 3.2413113; grad = 0.5 (softmax - e_1)
    // = [0.0876452, -0.4804437, 0.3927985] (python).
    let mut z = [0.5f32, -1.0, 2.0];
    let ce = loss::one_hot_cross_entropy_grad(&mut z, 1, 0.5).unwrap();
    close(ce, 3.241_311_3, 1e-6);
    close_slice(&z, &[0.087_645_2, -0.480_443_7, 0.392_798_5], 1e-6);
    // Two bins (the paper's gripper): z = [0, 0], label 0 -> ln 2, grad [-0.5, 0.5].
    let mut z = [0.0f32, 0.0];
    close(
        loss::one_hot_cross_entropy_grad(&mut z, 0, 1.0).unwrap(),
        core::f32::consts::LN_2,
        1e-7,
    );
    close_slice(&z, &[-0.5, 0.5], 1e-7);
    let mut bad = [0.0f32, f32::NAN];
    assert_eq!(
        loss::one_hot_cross_entropy_grad(&mut bad, 0, 1.0),
        Err(Error::NonFinite {
            what: What::Gripper,
            index: 1
        })
    );
}

#[test]
fn bce_with_logits_values() {
    // max(z, 0) - z y + ln(1 + e^-|z|) and sigmoid(z) - y (python).
    for (z, y, l, g) in [
        (0.7f32, true, 0.403_186_05f32, -0.331_812_23f32),
        (0.7, false, 1.103_186_1, 0.668_187_8),
        (-3.0, true, 3.048_587_3, -0.952_574_1),
        (-3.0, false, 0.048_587_35, 0.047_425_874),
        (0.0, true, core::f32::consts::LN_2, -0.5),
        (0.0, false, core::f32::consts::LN_2, 0.5),
        (100.0, false, 100.0, 1.0),
        (-100.0, true, 100.0, -1.0),
        (100.0, true, 0.0, 0.0),
        (-100.0, false, 0.0, 0.0),
    ] {
        close(loss::bce_with_logits(z, y), l, 1e-6 * l.max(1.0));
        close(loss::bce_with_logits_grad(z, y), g, 1e-6);
    }
    // Stable for huge logits (no overflow to inf or NaN).
    assert_eq!(loss::bce_with_logits(1e30, false), 1e30);
    assert_eq!(loss::bce_with_logits(1e30, true), 0.0);
    // Its gradient is the derivative: central difference at z = 0.7.
    let h = 1e-2f32;
    let fd =
        (loss::bce_with_logits(0.7 + h, true) - loss::bce_with_logits(0.7 - h, true)) / (2.0 * h);
    close(fd, loss::bce_with_logits_grad(0.7, true), 1e-4);
    // L1 baseline: mean |p - t|.
    close(
        loss::l1(&[0.5, -0.5, 1.0], &[0.0, 0.0, 0.0]),
        2.0 / 3.0,
        1e-7,
    );
}

// ---------------------------------------------------------------------------------------------
// gripper
// ---------------------------------------------------------------------------------------------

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

// ---------------------------------------------------------------------------------------------
// head spec
// ---------------------------------------------------------------------------------------------

/// A 7-D `xyz rpy g` spec with non-trivial stats.
/// trans: padded(0.2) in 5 bins per axis -> -1.2, -0.6, 0, 0.6, 1.2;
/// rot: periodic -1..1 in 5 bins -> -1, -0.5, 0, 0.5, 1.
fn spec7() -> HeadSpec {
    HeadSpec {
        kind: HeadKind::Heatmap,
        layout: ActionLayout::XYZ_RPY_G,
        norm: [
            AxisNorm::new(-0.5, 1.5).unwrap(),
            AxisNorm::new(-1.0, 1.0).unwrap(),
            AxisNorm::new(0.0, 2.0).unwrap(),
            AxisNorm::new(-0.2, 0.2).unwrap(),
            AxisNorm::new(-0.1, 0.3).unwrap(),
            AxisNorm::new(-3.0, 3.0).unwrap(),
            AxisNorm::IDENTITY,
        ]
        .into_iter()
        .collect(),
        trans_grid: Grid3::cube(Axis::padded(0.2, 5).unwrap(), [5, 5, 5]).unwrap(),
        rot_grid: Some(Grid3::cube(ax(-1.0, 1.0, 5).periodic(true), [5, 5, 5]).unwrap()),
        sigma_trans: 0.1,
        sigma_rot: 0.2,
        pad: 0.2,
        gripper: GripperMap::default(),
        grip_bins: 1,
        decoder: Decoder::default(),
        chunk: 2,
        input: InputMode::PerSlot,
        in_dim: 4,
        hidden: 3,
        blocks: 1,
        trans_hidden: 2,
        rot_hidden: 5,
    }
}

#[test]
fn tensors_have_pytorch_names_shapes_and_offsets() {
    // HeadSpec::example(): in 8, hidden 16, 2 blocks, trans_hidden 12, 8x8x4 = 256 bins, 1 logit.
    let spec = HeadSpec::example().unwrap();
    let t = spec.tensors().unwrap();
    let expected: [(&str, &[usize]); 18] = [
        ("trunk.0.weight", &[8]),
        ("trunk.0.bias", &[8]),
        ("trunk.1.weight", &[16, 8]),
        ("trunk.1.bias", &[16]),
        ("trunk.3.ffn.0.weight", &[16]),
        ("trunk.3.ffn.0.bias", &[16]),
        ("trunk.3.ffn.1.weight", &[16, 16]),
        ("trunk.3.ffn.1.bias", &[16]),
        ("trunk.4.ffn.0.weight", &[16]),
        ("trunk.4.ffn.0.bias", &[16]),
        ("trunk.4.ffn.1.weight", &[16, 16]),
        ("trunk.4.ffn.1.bias", &[16]),
        ("trans_head.0.weight", &[12, 16]),
        ("trans_head.0.bias", &[12]),
        ("trans_head.2.weight", &[256, 12]),
        ("trans_head.2.bias", &[256]),
        ("grip_head.weight", &[1, 16]),
        ("grip_head.bias", &[1]),
    ];
    assert_eq!(t.len(), expected.len());
    // Offsets by hand: 0, 8, 16, 144, 160, 176, 192, 448, 464, 480, 496, 752, 768, 960, 972,
    // 4044, 4300, 4316; total 4317.
    let offsets = [
        0, 8, 16, 144, 160, 176, 192, 448, 464, 480, 496, 752, 768, 960, 972, 4044, 4300, 4316,
    ];
    for ((ts, (name, dims)), off) in t.iter().zip(expected).zip(offsets) {
        assert_eq!(ts.to_string(), name);
        assert_eq!(ts.dims(), dims, "{name}");
        assert_eq!(ts.offset, off, "{name}");
        assert_eq!(ts.len(), dims.iter().product::<usize>());
        assert!(!ts.is_empty());
    }
    assert_eq!(spec.param_count().unwrap(), 4317);
    assert_eq!(t[2].param, Param::InProj);
    assert_eq!(t[2].kind, Kind::Weight);

    // 7-D, per observation, 2 bins of gripper: slot_embed first, rotation branch after
    // translation.
    let mut s7 = spec7();
    s7.input = InputMode::PerObservation;
    s7.grip_bins = 2;
    let names: Vec<(String, Vec<usize>, usize)> = s7
        .tensors()
        .unwrap()
        .iter()
        .map(|t| (t.to_string(), t.dims().to_vec(), t.offset))
        .collect();
    // in 4, hidden 3, 1 block, trans 125 bins via 2 hidden, rot 125 bins via 5 hidden, T = 2.
    let want: Vec<(&str, Vec<usize>)> = vec![
        ("slot_embed.weight", vec![2, 4]),
        ("trunk.0.weight", vec![4]),
        ("trunk.0.bias", vec![4]),
        ("trunk.1.weight", vec![3, 4]),
        ("trunk.1.bias", vec![3]),
        ("trunk.3.ffn.0.weight", vec![3]),
        ("trunk.3.ffn.0.bias", vec![3]),
        ("trunk.3.ffn.1.weight", vec![3, 3]),
        ("trunk.3.ffn.1.bias", vec![3]),
        ("trans_head.0.weight", vec![2, 3]),
        ("trans_head.0.bias", vec![2]),
        ("trans_head.2.weight", vec![125, 2]),
        ("trans_head.2.bias", vec![125]),
        ("rot_head.0.weight", vec![5, 3]),
        ("rot_head.0.bias", vec![5]),
        ("rot_head.2.weight", vec![125, 5]),
        ("rot_head.2.bias", vec![125]),
        ("grip_head.weight", vec![2, 3]),
        ("grip_head.bias", vec![2]),
    ];
    assert_eq!(names.len(), want.len());
    let mut off = 0;
    for ((n, d, o), (wn, wd)) in names.iter().zip(&want) {
        assert_eq!((n.as_str(), d), (*wn, wd));
        assert_eq!(*o, off, "{n}");
        off += wd.iter().product::<usize>();
    }
    // slot 8 + LN 8 + in-proj 15 + block 18 + trans 8 + 375 + rot 20 + 750 + grip 8 = 1210
    assert_eq!(off, 1210);
    assert_eq!(s7.param_count().unwrap(), 1210);
    assert_eq!(s7.feature_len(), 4);
    // forward: one trunk (4 + 2 * 3) and both slots' branches (2 + 5 each); one slot: the wider.
    assert_eq!(s7.scratch_len(), 4 + 2 * 3 + 2 * (2 + 5));
    assert_eq!(s7.slot_scratch_len(), 4 + 2 * 3 + 5);
    assert_eq!(
        (s7.trans_bins(), s7.rot_bins(), s7.grip_bins(), s7.chunk()),
        (125, 125, 2, 2)
    );
    assert_eq!(spec.feature_len(), 2 * 8);
    assert_eq!(spec.scratch_len(), 8 + 32 + 2 * 12);
    assert_eq!(spec.slot_scratch_len(), 8 + 32 + 12);
}

#[test]
fn spec_validate_errors() {
    assert!(spec7().validate().is_ok());
    assert!(HeadSpec::example().unwrap().validate().is_ok());
    let mut s = spec7();
    s.norm.pop();
    assert!(matches!(s.validate(), Err(Error::Shape { .. })));
    let mut s = spec7();
    s.rot_grid = None;
    assert!(matches!(s.validate(), Err(Error::Shape { .. })));
    let mut s = HeadSpec::example().unwrap();
    s.rot_grid = Some(s.trans_grid);
    assert!(matches!(s.validate(), Err(Error::Shape { .. })));
    let mut s = spec7();
    s.grip_bins = 0;
    assert!(matches!(s.validate(), Err(Error::Shape { .. })));
    let mut s = spec7();
    s.grip_bins = 3;
    assert!(matches!(s.validate(), Err(Error::Shape { .. })));
    let mut s = spec7();
    s.sigma_rot = 0.0;
    assert!(matches!(
        s.validate(),
        Err(Error::InvalidParameter {
            name: "sigma_rot",
            ..
        })
    ));
    let mut s = spec7();
    s.pad = -1.0;
    assert!(matches!(
        s.validate(),
        Err(Error::InvalidParameter { name: "pad", .. })
    ));
    let mut s = spec7();
    s.chunk = 0;
    assert!(matches!(
        s.validate(),
        Err(Error::TooLarge { what: "chunk", .. })
    ));
    let mut s = spec7();
    s.hidden = 0;
    assert!(matches!(
        s.validate(),
        Err(Error::TooLarge { what: "hidden", .. })
    ));
    let mut s = spec7();
    s.blocks = 17;
    assert!(matches!(
        s.validate(),
        Err(Error::TooLarge { what: "blocks", .. })
    ));
    let mut s = spec7();
    s.rot_hidden = 0;
    assert!(matches!(
        s.validate(),
        Err(Error::TooLarge {
            what: "rot_hidden",
            ..
        })
    ));
    let mut s = spec7();
    s.decoder = Decoder::Mean { k: 0 };
    assert!(s.validate().is_err());
    let mut s = spec7();
    s.gripper.close = s.gripper.open;
    assert!(s.validate().is_err());
    // Absurd widths overflow the parameter limit rather than wrapping.
    let mut s = spec7();
    s.in_dim = 1 << 17;
    s.hidden = 1 << 17;
    assert!(matches!(s.validate(), Err(Error::TooLarge { .. })));
}

#[test]
fn spec7_normalize_target_decode() {
    let s = spec7();
    // x: 2 (0.5 + 0.5) / 2 - 1 = 0; y: 0; z: 2 * 3 / 2 - 1 = 2 -> clamped to 1.2;
    // roll: 2 (0.3 + 0.2) / 0.4 - 1 = 1.5 -> wraps to -0.5 on the periodic rot axis;
    // pitch: 2 (0.1 + 0.1) / 0.4 - 1 = 0; yaw 0; gripper passed through.
    let a = [0.5f32, 0.0, 3.0, 0.3, 0.1, 0.0, 0.7];
    let u = s.normalize(&a).unwrap();
    close_slice(&u, &[0.0, 0.0, 1.2, -0.5, 0.0, 0.0, 0.7], 1e-5);
    let t = s.target(&a).unwrap();
    assert_eq!(t.grip, Some(true));
    let want = Blob::new(&s.trans_grid, [u[0], u[1], u[2]], 0.1).unwrap();
    for ax in 0..3 {
        close_slice(t.trans.factor(ax), want.factor(ax), 1e-7);
    }
    let rot = t.rot.unwrap();
    let want = Blob::new(&s.rot_grid.unwrap(), [u[3], u[4], u[5]], 0.2).unwrap();
    for ax in 0..3 {
        close_slice(rot.factor(ax), want.factor(ax), 1e-7);
    }
    // The translation z target sits on the last bin (1.2): neighbours exp(-0.36 / 0.02) = e^-18.
    // The roll target peaks on bin 1 (-0.5): three bins at wrapped distance 0.5 get
    // e^-3.125 each, so 1 / (1 + 3 e^-3.125 + e^-12.5) = 0.88353 (python).
    let fz = t.trans.factor(2);
    assert!(fz[4] > 0.999_999);
    close(rot.factor(0)[1], 0.883_537, 1e-5);
    assert!(!s
        .target(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.2])
        .unwrap()
        .grip
        .unwrap());

    // decode_action with argmax: trans peak [3, 1, 4] -> [0.6, -0.6, 1.2] -> robot
    // x 0.5 * 1.6 * 2 - 0.5 = 1.1, y -0.6, z 0.5 * 2.2 * 2 = 2.2; rot peak [1, 2, 3] ->
    // [-0.5, 0, 0.5] -> roll 0.5 * 0.5 * 0.4 - 0.2 = -0.1, pitch 0.5 * 0.4 - 0.1 = 0.1,
    // yaw 0.5 * 1.5 * 6 - 3 = 1.5; gripper -0.3 -> open -> -1.
    let mut tz = vec![0.0f32; 125];
    tz[s.trans_grid.ravel([3, 1, 4]).unwrap()] = 5.0;
    let mut rz = vec![0.0f32; 125];
    rz[s.rot_grid.unwrap().ravel([1, 2, 3]).unwrap()] = 5.0;
    let mut sc = TopK::<16, 16>::new();
    let act = s
        .decode_action(&Decoder::Argmax, &tz, &rz, &[-0.3], &mut sc)
        .unwrap();
    close_slice(
        act.as_slice(),
        &[1.1, -0.6, 2.2, -0.1, 0.1, 1.5, -1.0],
        1e-5,
    );
    let g = act.gripper.unwrap();
    assert!(!g.closed);
    close(g.p_close, 0.425_557_5, 1e-6); // sigmoid(-0.3), python
                                         // Decoding the target's own argmax gives back the clamped/wrapped action.
    let mut tz = vec![0.0f32; 125];
    tz[s.trans_grid.nearest([u[0], u[1], u[2]])] = 1.0;
    let mut rz = vec![0.0f32; 125];
    rz[s.rot_grid.unwrap().nearest([u[3], u[4], u[5]])] = 1.0;
    let act = s
        .decode_action(&Decoder::Argmax, &tz, &rz, &[1.0], &mut sc)
        .unwrap();
    // z 1.2 -> 2.2 (clamped), roll -0.5 -> -0.1 (wrapped), gripper closed -> 1.
    close_slice(act.as_slice(), &[0.5, 0.0, 2.2, -0.1, 0.1, 0.0, 1.0], 1e-5);

    // Errors are relabelled with the branch.
    assert_eq!(
        s.normalize(&a[..6]),
        Err(Error::Length {
            what: What::Action,
            expected: 7,
            actual: 6
        })
    );
    let mut nan = a;
    nan[4] = f32::NAN;
    assert_eq!(
        s.normalize(&nan),
        Err(Error::NonFinite {
            what: What::Action,
            index: 4
        })
    );
    // A finite rotation far beyond the stats normalizes to inf, which the periodic grid cannot
    // wrap: refused, not NaN. On the linear translation grid it is clamped instead.
    let mut far = a;
    far[3] = 1e38;
    assert_eq!(
        s.normalize(&far),
        Err(Error::NonFinite {
            what: What::Action,
            index: 3
        })
    );
    let mut far = a;
    far[0] = 3e38;
    close(s.normalize(&far).unwrap()[0], 1.2, 1e-6);
    assert!(matches!(
        s.target(&nan),
        Err(Error::NonFinite {
            what: What::Action,
            index: 4
        })
    ));
    assert_eq!(
        s.decode_action(&Decoder::Argmax, &tz[..124], &rz, &[1.0], &mut sc)
            .map(|_| ()),
        Err(Error::Length {
            what: What::Translation,
            expected: 125,
            actual: 124
        })
    );
    let mut bad = rz.clone();
    bad[9] = f32::INFINITY;
    assert_eq!(
        s.decode_action(&Decoder::default(), &tz, &bad, &[1.0], &mut sc)
            .map(|_| ()),
        Err(Error::NonFinite {
            what: What::Rotation,
            index: 9
        })
    );
    assert_eq!(
        s.decode_action(&Decoder::Argmax, &tz, &rz, &[1.0, 2.0], &mut sc)
            .map(|_| ()),
        Err(Error::Length {
            what: What::Gripper,
            expected: 1,
            actual: 2
        })
    );
    assert!(matches!(
        s.decode_action(&Decoder::Argmax, &tz, &rz, &[f32::NAN], &mut sc),
        Err(Error::NonFinite {
            what: What::Gripper,
            ..
        })
    ));
}

#[test]
fn spec4_normalize_target_decode() {
    // example(): xyz g, identity stats, trans padded(0.2) 8x8x4, one gripper logit.
    let mut s = HeadSpec::example().unwrap();
    s.norm[0] = AxisNorm::new(0.0, 4.0).unwrap();
    // x: 2 * 1 / 4 - 1 = -0.5; y -2 -> clamped -1.2; z 0.3; gripper -1 passed through.
    let a = [1.0f32, -2.0, 0.3, -1.0];
    let u = s.normalize(&a).unwrap();
    close_slice(&u[..4], &[-0.5, -1.2, 0.3, -1.0], 1e-6);
    let t = s.target(&a).unwrap();
    assert!(t.rot.is_none());
    assert_eq!(t.grip, Some(false));
    assert_eq!(s.target(&[1.0, 0.0, 0.0, 1.0]).unwrap().grip, Some(true));
    let want = Blob::new(&s.trans_grid, [-0.5, -1.2, 0.3], 0.1).unwrap();
    for ax in 0..3 {
        close_slice(t.trans.factor(ax), want.factor(ax), 1e-6);
    }
    // Argmax at [7, 0, 3]: x 1.2 -> robot 0.5 * 2.2 * 4 = 4.4; y -1.2; z 1.2; grip 0.4 > 0 -> 1.
    let mut tz = vec![0.0f32; 256];
    tz[s.trans_grid.ravel([7, 0, 3]).unwrap()] = 3.0;
    let act = s
        .decode_action(
            &Decoder::Argmax,
            &tz,
            &[],
            &[0.4],
            &mut TopK::<16, 16>::new(),
        )
        .unwrap();
    close_slice(act.as_slice(), &[4.4, -1.2, 1.2, 1.0], 1e-5);
    assert!(act.gripper.unwrap().closed);
    assert_eq!(
        s.normalize(&[0.0; 7]),
        Err(Error::Length {
            what: What::Action,
            expected: 4,
            actual: 7
        })
    );
}

// ---------------------------------------------------------------------------------------------
// forward pass
// ---------------------------------------------------------------------------------------------

/// The tiny head: xyz g, trans grid 2x1x1, T = 2, in 3, hidden 2, 1 block, trans hidden 2,
/// one gripper logit: 39 parameters.
fn tiny_spec(input: InputMode) -> HeadSpec {
    HeadSpec {
        kind: HeadKind::Heatmap,
        layout: ActionLayout::XYZ_G,
        norm: core::iter::repeat_n(AxisNorm::IDENTITY, 4).collect(),
        trans_grid: Grid3::cube(ax(-1.0, 1.0, 1), [2, 1, 1]).unwrap(),
        rot_grid: None,
        sigma_trans: 0.1,
        sigma_rot: 0.1,
        pad: 0.0,
        gripper: GripperMap::default(),
        grip_bins: 1,
        decoder: Decoder::default(),
        chunk: 2,
        input,
        in_dim: 3,
        hidden: 2,
        blocks: 1,
        trans_hidden: 2,
        rot_hidden: 0,
    }
}

/// A 7-D tiny head: rot grid 1x2x1 via rot hidden 1, two gripper bins.
fn tiny_spec7(input: InputMode) -> HeadSpec {
    let mut s = tiny_spec(input);
    s.layout = ActionLayout::XYZ_RPY_G;
    s.norm = core::iter::repeat_n(AxisNorm::IDENTITY, 7).collect();
    s.rot_grid = Some(Grid3::cube(ax(-1.0, 1.0, 1).periodic(true), [1, 2, 1]).unwrap());
    s.rot_hidden = 1;
    s.grip_bins = 2;
    s.blocks = 2;
    s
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

/// PyTorch Linear: `W` is [out, in] row-major.
fn ref_linear(w: &[f64], b: &[f64], x: &[f64], relu: bool) -> Vec<f64> {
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

/// Hand-written reference forward of one slot: reads the parameters in the PyTorch order
/// written out here (not through `HeadSpec::tensors`). Returns (trans, rot, grip).
fn ref_forward(s: &HeadSpec, params: &[f32], features: &[f32], t: usize) -> [Vec<f64>; 3] {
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
    let mut blocks = Vec::new();
    for _ in 0..s.blocks {
        blocks.push((take(d), take(d), take(d * d), take(d)));
    }
    let th = s.trans_hidden as usize;
    let (tw0, tb0) = (take(th * d), take(th));
    let (tw2, tb2) = (take(s.trans_bins() * th), take(s.trans_bins()));
    let rot_w = s.rot_grid.map(|_| {
        let rh = s.rot_hidden as usize;
        (
            take(rh * d),
            take(rh),
            take(s.rot_bins() * rh),
            take(s.rot_bins()),
        )
    });
    let (gw, gb) = (take(s.grip_bins() * d), take(s.grip_bins()));
    assert_eq!(at, p.len(), "reference read every parameter");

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
    let trans = ref_linear(&tw2, &tb2, &ref_linear(&tw0, &tb0, &a, true), false);
    let rot = rot_w
        .map(|(w0, b0, w2, b2)| ref_linear(&w2, &b2, &ref_linear(&w0, &b0, &a, true), false))
        .unwrap_or_default();
    let grip = ref_linear(&gw, &gb, &a, false);
    [trans, rot, grip]
}

/// p_i = ((5 i + 5) mod 13) / 6.5 - 0.6 (chosen so that some pre-activations are negative).
fn tiny_params(n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 5 + 5) % 13) as f32 / 6.5 - 0.6)
        .collect()
}

/// f_j = ((13 j) mod 7) / 3 - 1.
fn tiny_features(n: usize) -> Vec<f32> {
    (0..n).map(|j| ((j * 13) % 7) as f32 / 3.0 - 1.0).collect()
}

fn run_forward(head: &Head<'_>, features: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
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

#[test]
fn forward_per_slot_matches_hand_values() {
    let s = tiny_spec(InputMode::PerSlot);
    assert_eq!(s.param_count().unwrap(), 39);
    let params = tiny_params(39);
    let features = tiny_features(6);
    let head = Head::new(s.clone(), &params).unwrap();
    let (t, r, g) = run_forward(&head, &features);
    assert!(r.is_empty());
    // python one-off (f64) of LN -> Linear -> ReLU -> x + ReLU(Linear(LN(x))) -> branches,
    // with the same parameter and feature formulas.
    close_slice(
        &t,
        &[1.095_223_1, 1.033_967_1, 0.418_555_27, 0.213_862_31],
        1e-5,
    );
    close_slice(&g, &[-0.580_474_9, 0.000_892_245], 1e-5);
    // And the in-test reference agrees.
    for slot in 0..2 {
        let [rt, _, rg] = ref_forward(&s, &params, &features, slot);
        for (a, b) in t[slot * 2..slot * 2 + 2].iter().zip(&rt) {
            close(*a, *b as f32, 1e-5);
        }
        close(g[slot], rg[0] as f32, 1e-5);
    }
    // The tensors the head reads are the ones named in the spec.
    assert_eq!(head.tensor(Param::Grip, Kind::Bias), &params[38..39]);
    assert_eq!(head.tensor(Param::InProj, Kind::Weight), &params[6..12]);
    assert!(head.tensor(Param::RotOut, Kind::Weight).is_empty());
    assert_eq!(head.params().len(), 39);
}

#[test]
fn forward_per_observation_adds_slot_embedding() {
    for s in [
        tiny_spec(InputMode::PerObservation),
        tiny_spec7(InputMode::PerObservation),
        tiny_spec7(InputMode::PerSlot),
    ] {
        let n = s.param_count().unwrap();
        let mut params = tiny_params(n);
        if s.input == InputMode::PerObservation {
            // tiny_params' embedding rows differ by a constant, which LayerNorm removes; give
            // the slots embeddings that differ in shape.
            for (i, p) in params[..s.chunk() * 3].iter_mut().enumerate() {
                *p = (1.3 * i as f32).sin();
            }
        }
        let features = tiny_features(s.feature_len());
        let head = Head::new(s.clone(), &params).unwrap();
        let (t, r, g) = run_forward(&head, &features);
        for slot in 0..s.chunk() {
            let [rt, rr, rg] = ref_forward(&s, &params, &features, slot);
            let (nt, nr, ng) = (s.trans_bins(), s.rot_bins(), s.grip_bins());
            for (a, b) in t[slot * nt..(slot + 1) * nt].iter().zip(&rt) {
                close(*a, *b as f32, 1e-5);
            }
            for (a, b) in r[slot * nr..(slot + 1) * nr].iter().zip(&rr) {
                close(*a, *b as f32, 1e-5);
            }
            for (a, b) in g[slot * ng..(slot + 1) * ng].iter().zip(&rg) {
                close(*a, *b as f32, 1e-5);
            }
        }
        if s.input == InputMode::PerObservation {
            // The two slots see the same features but different embeddings.
            assert_ne!(t[..s.trans_bins()], t[s.trans_bins()..]);
            assert_eq!(
                head.tensor(Param::SlotEmbed, Kind::Weight),
                &params[..s.chunk() * 3]
            );
        }
    }
}

#[test]
fn forward_slot_matches_forward_and_checks_inputs() {
    let s = tiny_spec7(InputMode::PerSlot);
    let params = tiny_params(s.param_count().unwrap());
    let features = tiny_features(s.feature_len());
    let head = Head::new(s.clone(), &params).unwrap();
    let (t, r, g) = run_forward(&head, &features);
    let mut scratch = vec![0.0; s.scratch_len()];
    for slot in 0..2 {
        let (mut ts, mut rs, mut gs) = (vec![0.0; 2], vec![0.0; 2], vec![0.0; 2]);
        head.forward_slot(
            slot,
            &features,
            &mut scratch,
            LogitsMut {
                trans: &mut ts,
                rot: &mut rs,
                grip: &mut gs,
            },
        )
        .unwrap();
        assert_eq!(ts, t[slot * 2..slot * 2 + 2]);
        assert_eq!(rs, r[slot * 2..slot * 2 + 2]);
        assert_eq!(gs, g[slot * 2..slot * 2 + 2]);
    }
    let (mut ts, mut rs, mut gs) = (vec![0.0; 2], vec![0.0; 2], vec![0.0; 2]);
    assert!(head
        .forward_slot(
            2,
            &features,
            &mut scratch,
            LogitsMut {
                trans: &mut ts,
                rot: &mut rs,
                grip: &mut gs,
            },
        )
        .is_err());
    // Wrong sizes and non-finite features.
    let mut sc = vec![0.0; s.scratch_len()];
    let (mut t, mut r, mut g) = (vec![0.0; 4], vec![0.0; 4], vec![0.0; 4]);
    let mut call = |f: &[f32], sc: &mut [f32], t: &mut [f32]| {
        head.forward(
            f,
            sc,
            LogitsMut {
                trans: t,
                rot: &mut r,
                grip: &mut g,
            },
        )
    };
    assert_eq!(
        call(&features[..5], &mut sc, &mut t),
        Err(Error::Length {
            what: What::Features,
            expected: 6,
            actual: 5
        })
    );
    assert_eq!(
        call(&features, &mut sc, &mut t[..3]),
        Err(Error::Length {
            what: What::Translation,
            expected: 4,
            actual: 3
        })
    );
    assert!(matches!(
        call(&features, &mut vec![0.0; s.scratch_len() - 1], &mut t),
        Err(Error::Length {
            what: What::Scratch,
            ..
        })
    ));
    let mut nan = features.clone();
    nan[4] = f32::NAN;
    assert_eq!(
        call(&nan, &mut sc, &mut t),
        Err(Error::NonFinite {
            what: What::Features,
            index: 4
        })
    );
    assert_eq!(
        Head::new(s.clone(), &params[1..]).map(|_| ()),
        Err(Error::Length {
            what: What::Payload,
            expected: params.len(),
            actual: params.len() - 1
        })
    );
}

// ---------------------------------------------------------------------------------------------
// weights format
// ---------------------------------------------------------------------------------------------

/// CRC-32 (ISO-HDLC, the zlib one), bitwise, written out so the test can forge files.
fn crc32(parts: &[&[u8]]) -> u32 {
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

/// Recomputes the stored CRC of a (possibly forged) file.
fn reseal(bytes: &mut [u8]) {
    let c = crc32(&[&bytes[..24], &bytes[PREAMBLE..]]);
    bytes[24..28].copy_from_slice(&c.to_le_bytes());
}

/// A byte buffer whose `bytes()` start at a chosen address remainder mod 4.
struct Placed {
    buf: Vec<u8>,
    start: usize,
    len: usize,
}

impl Placed {
    fn new(data: &[u8], misalign: usize) -> Self {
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

    fn bytes(&self) -> &[u8] {
        &self.buf[self.start..self.start + self.len]
    }
}

fn encoded(spec: &HeadSpec, params: &[f32]) -> Vec<u8> {
    let mut bytes = vec![0u8; format::encoded_len(spec).unwrap()];
    let n = format::encode_into(spec, params, &mut bytes).unwrap();
    assert_eq!(n, bytes.len());
    bytes
}

fn example_file() -> (HeadSpec, Vec<f32>, Vec<u8>) {
    let spec = tiny_spec7(InputMode::PerObservation);
    let params = tiny_params(spec.param_count().unwrap());
    let bytes = encoded(&spec, &params);
    (spec, params, bytes)
}

#[test]
fn format_round_trip_and_layout() {
    let (spec, params, bytes) = example_file();
    let placed = Placed::new(&bytes, 0);
    let file = format::parse(placed.bytes()).unwrap();
    assert_eq!(file.spec, spec);
    assert_eq!(file.params, &params[..]);
    // Preamble fields, little-endian.
    assert_eq!(&bytes[..8], &MAGIC);
    assert_eq!(&bytes[..8], b"AMAPHEAD");
    assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), VERSION);
    assert_eq!(VERSION, 1);
    assert_eq!(&bytes[10..12], &[0, 0]);
    let header_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let count = u64::from_le_bytes(bytes[16..24].try_into().unwrap());
    assert_eq!(count as usize, params.len());
    assert_eq!(&bytes[28..32], &[0, 0, 0, 0]);
    let offset = (PREAMBLE + header_len).div_ceil(PAYLOAD_ALIGN) * PAYLOAD_ALIGN;
    assert_eq!(bytes.len(), offset + 4 * params.len());
    assert!(bytes[PREAMBLE + header_len..offset].iter().all(|&b| b == 0));
    // The payload is the parameters' little-endian bytes.
    for (i, p) in params.iter().enumerate() {
        assert_eq!(&bytes[offset + 4 * i..offset + 4 * i + 4], &p.to_le_bytes());
    }
    // The stored CRC covers bytes 0..24 and 32..end.
    let stored = u32::from_le_bytes(bytes[24..28].try_into().unwrap());
    assert_eq!(stored, crc32(&[&bytes[..24], &bytes[PREAMBLE..]]));
    // prelude + payload_bytes is the same file.
    let pre = format::prelude(&spec, &params).unwrap();
    assert_eq!(pre.as_bytes().len(), offset);
    let mut streamed = pre.as_bytes().to_vec();
    streamed.extend_from_slice(format::payload_bytes(&params));
    assert_eq!(streamed, bytes);
    // Head::from_bytes gives the same forward pass as Head::new.
    let a = Head::from_bytes(placed.bytes()).unwrap();
    let b = Head::new(spec.clone(), &params).unwrap();
    let f = tiny_features(spec.feature_len());
    assert_eq!(run_forward(&a, &f), run_forward(&b, &f));
    // encode_into into a larger buffer writes only the file.
    let mut big = vec![0xAAu8; bytes.len() + 10];
    assert_eq!(
        format::encode_into(&spec, &params, &mut big),
        Ok(bytes.len())
    );
    assert_eq!(&big[..bytes.len()], &bytes[..]);
    assert!(big[bytes.len()..].iter().all(|&b| b == 0xAA));
    // Other specs round trip too.
    for spec in [
        HeadSpec::example().unwrap(),
        spec7(),
        tiny_spec(InputMode::PerSlot),
    ] {
        let params: Vec<f32> = (0..spec.param_count().unwrap())
            .map(|i| i as f32 * 0.5)
            .collect();
        let bytes = encoded(&spec, &params);
        let placed = Placed::new(&bytes, 0);
        let file = format::parse(placed.bytes()).unwrap();
        assert_eq!((file.spec, file.params), (spec, &params[..]));
    }
}

#[test]
fn format_encode_errors() {
    let (spec, params, bytes) = example_file();
    let mut small = vec![0u8; bytes.len() - 1];
    assert_eq!(
        format::encode_into(&spec, &params, &mut small),
        Err(Error::BufferTooSmall {
            needed: bytes.len()
        })
    );
    assert_eq!(
        format::encode_into(&spec, &params[1..], &mut vec![0u8; bytes.len()]),
        Err(Error::Length {
            what: What::Payload,
            expected: params.len(),
            actual: params.len() - 1
        })
    );
    assert!(format::prelude(&spec, &params[1..]).is_err());
    let mut bad = spec.clone();
    bad.sigma_trans = -1.0;
    assert!(format::encoded_len(&bad).is_err());
    assert!(format::encode_into(&bad, &params, &mut vec![0u8; bytes.len()]).is_err());
}

#[test]
fn format_truncated_at_every_length() {
    let (_, _, bytes) = example_file();
    let placed = Placed::new(&bytes, 0);
    let full = placed.bytes();
    for len in 0..full.len() {
        match format::parse(&full[..len]) {
            Err(Error::Truncated { needed, available }) => {
                assert_eq!(available, len);
                assert_eq!(needed, if len < PREAMBLE { PREAMBLE } else { full.len() });
            }
            other => panic!("length {len}: {other:?}"),
        }
    }
    assert_eq!(
        format::parse(&full[..5]).unwrap_err().to_string(),
        "weights file truncated: need 32 bytes, have 5"
    );
}

#[test]
fn format_rejects_bad_magic_version_and_reserved() {
    let (_, _, bytes) = example_file();
    let mut b = bytes.clone();
    b[0] = b'X';
    let p = Placed::new(&b, 0);
    assert_eq!(format::parse(p.bytes()), Err(Error::BadMagic));
    assert_eq!(
        Error::BadMagic.to_string(),
        "not an ActionMap weights file (bad magic)"
    );
    let mut b = bytes.clone();
    b[8..10].copy_from_slice(&2u16.to_le_bytes());
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::UnsupportedVersion { found: 2 })
    );
    assert_eq!(
        format::parse(p.bytes()).unwrap_err().to_string(),
        "unsupported weights format version 2"
    );
    // Reserved bytes must be zero (checked after the checksum).
    for at in [10usize, 11, 28, 31] {
        let mut b = bytes.clone();
        b[at] = 1;
        reseal(&mut b);
        let p = Placed::new(&b, 0);
        assert_eq!(format::parse(p.bytes()), Err(Error::Header), "byte {at}");
    }
    // 32 bytes of garbage.
    assert_eq!(format::parse(&[0u8; 32]), Err(Error::BadMagic));
}

#[test]
fn format_checksum_catches_any_single_byte_flip() {
    let (_, _, bytes) = example_file();
    for at in 0..bytes.len() {
        let mut b = bytes.clone();
        b[at] ^= 0x10;
        let p = Placed::new(&b, 0);
        let r = format::parse(p.bytes());
        match at {
            0..=7 => assert_eq!(r, Err(Error::BadMagic), "byte {at}"),
            8..=9 => assert!(
                matches!(r, Err(Error::UnsupportedVersion { .. })),
                "byte {at}: {r:?}"
            ),
            // Header length / parameter count: the sizes no longer add up (or the rounded
            // payload offset is unchanged and the checksum fails).
            12..=23 => assert!(r.is_err(), "byte {at}: {r:?}"),
            // The reserved word at 28..32 is outside the CRC and checked on its own.
            28..=31 => assert_eq!(r, Err(Error::Header), "byte {at}"),
            // Everything else is covered by the CRC: 10..12, the CRC itself, header, padding
            // and payload.
            _ => assert!(matches!(r, Err(Error::Checksum { .. })), "byte {at}: {r:?}"),
        }
    }
    let mut b = bytes.clone();
    let last = b.len() - 1;
    b[last] ^= 1;
    let p = Placed::new(&b, 0);
    match format::parse(p.bytes()) {
        Err(e @ Error::Checksum { stored, computed }) => {
            assert_ne!(stored, computed);
            assert_eq!(
                e.to_string(),
                format!(
                    "weights file checksum mismatch: stored {stored:#010x}, computed {computed:#010x}"
                )
            );
            assert!(e
                .to_string()
                .starts_with("weights file checksum mismatch: stored 0x"));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn format_rejects_bad_sizes() {
    let (spec, params, bytes) = example_file();
    // Trailing bytes.
    let mut b = bytes.clone();
    b.extend_from_slice(&[0, 0, 0, 0]);
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::Shape {
            what: "trailing bytes after the payload"
        })
    );
    assert_eq!(
        format::parse(p.bytes()).unwrap_err().to_string(),
        "weights file shapes do not add up: trailing bytes after the payload"
    );
    // Header length too large.
    let mut b = bytes.clone();
    b[12..16].copy_from_slice(&4097u32.to_le_bytes());
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::TooLarge {
            what: "header length",
            value: 4097,
            limit: 4096
        })
    );
    assert_eq!(
        format::parse(p.bytes()).unwrap_err().to_string(),
        "header length = 4097 exceeds the limit 4096"
    );
    b[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    let p = Placed::new(&b, 0);
    assert!(matches!(
        format::parse(p.bytes()),
        Err(Error::TooLarge {
            what: "header length",
            ..
        })
    ));
    // Absurd parameter counts.
    for count in [u64::MAX, 1 << 40, (1 << 30) + 1] {
        let mut b = bytes.clone();
        b[16..24].copy_from_slice(&count.to_le_bytes());
        let p = Placed::new(&b, 0);
        assert!(
            matches!(
                format::parse(p.bytes()),
                Err(Error::TooLarge {
                    what: "parameter count",
                    limit: 1_073_741_824,
                    ..
                })
            ),
            "{count}"
        );
    }
    // A parameter count within limits but beyond the file: truncated.
    let mut b = bytes.clone();
    b[16..24].copy_from_slice(&(1u64 << 30).to_le_bytes());
    let p = Placed::new(&b, 0);
    assert!(matches!(
        format::parse(p.bytes()),
        Err(Error::Truncated { .. })
    ));
    // Shapes that do not add up: one parameter more than the layers hold, sealed.
    let mut b = bytes.clone();
    b[16..24].copy_from_slice(&(params.len() as u64 + 1).to_le_bytes());
    b.extend_from_slice(&1.0f32.to_le_bytes());
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::Shape {
            what: "parameter count vs layer shapes"
        })
    );
    // One fewer.
    let mut b = bytes.clone();
    b[16..24].copy_from_slice(&(params.len() as u64 - 1).to_le_bytes());
    b.truncate(b.len() - 4);
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::Shape {
            what: "parameter count vs layer shapes"
        })
    );
    let _ = spec;
}

#[test]
fn format_rejects_headers_that_do_not_decode() {
    let (spec, _, bytes) = example_file();
    let header_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    // Garbage header bytes, sealed with a valid checksum.
    let mut b = bytes.clone();
    for x in &mut b[PREAMBLE..PREAMBLE + header_len] {
        *x = 0xFF;
    }
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(format::parse(p.bytes()), Err(Error::Header));
    assert_eq!(
        Error::Header.to_string(),
        "weights file header does not decode"
    );
    // A header cut short (length field one less): postcard runs out.
    let mut b = bytes.clone();
    b[12..16].copy_from_slice(&(header_len as u32 - 1).to_le_bytes());
    // Keep the payload offset: it only changes if the header crosses a 64-byte boundary.
    let same_offset =
        (PREAMBLE + header_len - 1).div_ceil(64) == (PREAMBLE + header_len).div_ceil(64);
    if same_offset {
        reseal(&mut b);
        let p = Placed::new(&b, 0);
        assert_eq!(format::parse(p.bytes()), Err(Error::Header));
    }
    // A header with one extra byte after the encoded spec (inside the padding).
    let mut b = bytes.clone();
    b[12..16].copy_from_slice(&(header_len as u32 + 1).to_le_bytes());
    let same_offset =
        (PREAMBLE + header_len + 1).div_ceil(64) == (PREAMBLE + header_len).div_ceil(64);
    assert!(same_offset, "the example header leaves padding");
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(format::parse(p.bytes()), Err(Error::Header));
    // A header that decodes to an invalid spec: patch sigma_trans (a distinctive f32) to -1.
    let mut s = spec.clone();
    s.sigma_trans = 0.123_456_7;
    let params = tiny_params(s.param_count().unwrap());
    let mut b = encoded(&s, &params);
    let needle = 0.123_456_7f32.to_le_bytes();
    let at = (PREAMBLE..PREAMBLE + header_len)
        .find(|&i| b[i..i + 4] == needle)
        .expect("sigma_trans in the header");
    b[at..at + 4].copy_from_slice(&(-1.0f32).to_le_bytes());
    reseal(&mut b);
    let p = Placed::new(&b, 0);
    assert_eq!(
        format::parse(p.bytes()),
        Err(Error::InvalidParameter {
            name: "sigma_trans",
            value: -1.0
        })
    );
}

#[test]
fn format_misaligned_payload() {
    let (_, _, bytes) = example_file();
    for mis in 1..4 {
        let p = Placed::new(&bytes, mis);
        assert_eq!(
            format::parse(p.bytes()),
            Err(Error::Misaligned),
            "offset {mis}"
        );
        assert!(matches!(
            Head::from_bytes(p.bytes()),
            Err(Error::Misaligned)
        ));
    }
    assert!(Error::Misaligned
        .to_string()
        .starts_with("weights payload is not 4-byte aligned"));
}

// ---------------------------------------------------------------------------------------------
// top-k selection and small kernels
// ---------------------------------------------------------------------------------------------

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

#[test]
fn math_kernels() {
    use actionmap_core::math;
    // ln(e^0 + e^1 + e^2) = 2.4076059644 (python).
    close(
        math::log_sum_exp(&[0.0, 1.0, 2.0], Exp::Exact),
        2.407_606,
        1e-6,
    );
    close(
        math::log_sum_exp(&[1000.0, 1000.0], Exp::Exact),
        1000.0 + core::f32::consts::LN_2,
        1e-3,
    );
    assert_eq!(math::log_sum_exp(&[], Exp::Exact), f32::NEG_INFINITY);
    // 1..=20 summed: 210; dot of [1..=11] with itself: 506.
    let v: Vec<f32> = (1..=20).map(|i| i as f32).collect();
    assert_eq!(math::sum(&v), 210.0);
    assert_eq!(math::dot(&v[..11], &v[..11]), 506.0);
    assert_eq!(math::max_finite(&v, What::Logits), Ok(20.0));
    assert_eq!(math::max_finite(&[], What::Logits), Ok(f32::NEG_INFINITY));
    let mut w = v.clone();
    w[13] = f32::NAN;
    assert_eq!(
        math::check_finite(&w, What::Rotation),
        Err(Error::NonFinite {
            what: What::Rotation,
            index: 13
        })
    );
    assert_eq!(math::lane_max(&w), None);
    close(math::sigmoid(2.0), 0.880_797_1, 1e-7);
    assert_eq!(math::sigmoid(-1e30), 0.0);
    assert_eq!(math::sigmoid(1e30), 1.0);
    // exp_fast is within 1 ulp (1.2e-7 relative) of libm's expf (see
    // exp_fast_is_within_one_ulp_of_libm).
    close(
        Exp::Fast.exp(1.5),
        libm::expf(1.5),
        1.2e-7 * libm::expf(1.5),
    );
    assert_eq!(Exp::Fast.exp(f32::NEG_INFINITY), 0.0);
    assert_eq!(Exp::Exact.exp(0.0), 1.0);
}

#[test]
fn error_display_messages() {
    assert_eq!(
        Error::Length {
            what: What::Rotation,
            expected: 3,
            actual: 2
        }
        .to_string(),
        "rotation logits: expected 3 elements, got 2"
    );
    assert_eq!(
        Error::NonFinite {
            what: What::Features,
            index: 4
        }
        .to_string(),
        "features: non-finite value at index 4"
    );
    assert_eq!(
        Error::InvalidParameter {
            name: "sigma",
            value: -0.5
        }
        .to_string(),
        "invalid parameter sigma = -0.5"
    );
    assert_eq!(
        Error::BufferTooSmall { needed: 9 }.to_string(),
        "output buffer too small: 9 bytes needed"
    );
    assert_eq!(
        Axis::new(1.0, -1.0, 8).unwrap_err().to_string(),
        "invalid grid axis: lo 1 must be below hi -1 and n 8 in 1..=256"
    );
}

// ---------------------------------------------------------------------------------------------
// regression (L1) head
// ---------------------------------------------------------------------------------------------

/// The tiny regression head (OpenVLA-OFT's L1 head): xyz g, T = 2, in 3, hidden 3, 2 blocks, no
/// gripper logits (the gripper is regressed raw), quantile stats on x, y, z. 76 parameters with
/// per-slot input, 82 with per-observation input.
fn tiny_reg_spec(input: InputMode) -> HeadSpec {
    let mut s = tiny_spec(input);
    s.kind = HeadKind::Regression;
    s.grip_bins = 0;
    s.hidden = 3;
    s.blocks = 2;
    s.norm = [
        AxisNorm::new(-0.5, 1.5).unwrap(),
        AxisNorm::new(-1.0, 1.0).unwrap(),
        AxisNorm::new(0.0, 2.0).unwrap(),
        AxisNorm::IDENTITY,
    ]
    .into_iter()
    .collect();
    s
}

/// Hand-written reference forward of one slot of a regression head, in f64: reads the
/// parameters in OFT's order written out here (`layer_norm1`, `fc1`, blocks, `layer_norm2`,
/// `fc2`), not through `HeadSpec::tensors`. Returns the normalized action.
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
    let (fc1_w, fc1_b) = (take(d * h), take(d));
    let blocks: Vec<_> = (0..s.blocks)
        .map(|_| (take(d), take(d), take(d * d), take(d)))
        .collect();
    let (ln2_w, ln2_b) = (take(d), take(d));
    let (fc2_w, fc2_b) = (take(dim * d), take(dim));
    assert_eq!(at, p.len(), "reference read every parameter");
    let f: Vec<f64> = features.iter().map(|&v| f64::from(v)).collect();
    let x: Vec<f64> = match s.input {
        InputMode::PerSlot => f[t * h..(t + 1) * h].to_vec(),
        InputMode::PerObservation => (0..h).map(|i| f[i] + embed[t * h + i]).collect(),
    };
    let mut a = ref_linear(&fc1_w, &fc1_b, &ref_ln(&x, &ln1_w, &ln1_b), true);
    for (g, b, w, bb) in &blocks {
        let y = ref_linear(w, bb, &ref_ln(&a, g, b), true);
        a = a.iter().zip(&y).map(|(a, y)| a + y).collect();
    }
    ref_linear(&fc2_w, &fc2_b, &ref_ln(&a, &ln2_w, &ln2_b), false)
}

/// tiny_params, with slot embeddings that differ in shape (LayerNorm removes tiny_params'
/// constant difference between rows).
fn tiny_reg_params(s: &HeadSpec) -> Vec<f32> {
    let mut params = tiny_params(s.param_count().unwrap());
    if s.input == InputMode::PerObservation {
        let n = s.chunk() * s.in_dim as usize;
        for (i, p) in params[..n].iter_mut().enumerate() {
            *p = (1.3 * i as f32).sin();
        }
    }
    params
}

fn run_regression(head: &Head<'_>, features: &[f32]) -> Vec<f32> {
    let s = head.spec();
    let mut scratch = vec![0.0; s.scratch_len()];
    let mut out = vec![0.0; s.chunk() * s.layout.dim()];
    head.forward_regression(features, &mut scratch, &mut out)
        .unwrap();
    out
}

#[test]
fn regression_tensors_have_oft_names_shapes_and_offsets() {
    // example() as a regression head: in 8, hidden 16, 2 blocks, D = 4.
    let mut spec = HeadSpec::example().unwrap();
    spec.kind = HeadKind::Regression;
    spec.grip_bins = 0;
    spec.validate().unwrap();
    let t = spec.tensors().unwrap();
    let expected: [(&str, &[usize]); 16] = [
        ("model.layer_norm1.weight", &[8]),
        ("model.layer_norm1.bias", &[8]),
        ("model.fc1.weight", &[16, 8]),
        ("model.fc1.bias", &[16]),
        ("model.mlp_resnet_blocks.0.ffn.0.weight", &[16]),
        ("model.mlp_resnet_blocks.0.ffn.0.bias", &[16]),
        ("model.mlp_resnet_blocks.0.ffn.1.weight", &[16, 16]),
        ("model.mlp_resnet_blocks.0.ffn.1.bias", &[16]),
        ("model.mlp_resnet_blocks.1.ffn.0.weight", &[16]),
        ("model.mlp_resnet_blocks.1.ffn.0.bias", &[16]),
        ("model.mlp_resnet_blocks.1.ffn.1.weight", &[16, 16]),
        ("model.mlp_resnet_blocks.1.ffn.1.bias", &[16]),
        ("model.layer_norm2.weight", &[16]),
        ("model.layer_norm2.bias", &[16]),
        ("model.fc2.weight", &[4, 16]),
        ("model.fc2.bias", &[4]),
    ];
    // Offsets by hand: the trunk's are the heatmap head's (0 .. 752), then 768, 784, 800, 864;
    // total 868.
    let offsets = [
        0, 8, 16, 144, 160, 176, 192, 448, 464, 480, 496, 752, 768, 784, 800, 864,
    ];
    assert_eq!(t.len(), expected.len());
    for ((ts, (name, dims)), off) in t.iter().zip(expected).zip(offsets) {
        assert_eq!(ts.to_string(), name);
        assert_eq!(ts.dims(), dims, "{name}");
        assert_eq!(ts.offset, off, "{name}");
        assert_eq!(ts.len(), dims.iter().product::<usize>());
        assert_eq!(ts.head, HeadKind::Regression);
    }
    assert_eq!(spec.param_count().unwrap(), 868);
    assert_eq!(
        (t[12].param, t[12].kind, t[14].param, t[15].kind),
        (Param::OutNorm, Kind::Weight, Param::Out, Kind::Bias)
    );
    assert_eq!(
        (t[2].param, t[6].param),
        (Param::InProj, Param::BlockLinear(0))
    );
    // The same trunk in a heatmap head keeps the heatmap names.
    let heat = HeadSpec::example().unwrap().tensors().unwrap();
    assert_eq!(heat[2].to_string(), "trunk.1.weight");
    assert_eq!(heat[6].to_string(), "trunk.3.ffn.1.weight");
    // The heatmap branches do not exist: neither the grid nor the branch widths change the
    // count, and trans_hidden is not checked.
    let mut other = spec.clone();
    other.trans_grid = Grid3::cube(Axis::padded(0.2, 1).unwrap(), [16, 16, 16]).unwrap();
    other.trans_hidden = 0;
    assert!(other.validate().is_ok());
    assert_eq!(other.param_count().unwrap(), 868);

    // 7-D, per observation: slot_embed first, fc2 is [7, hidden].
    let mut s7 = spec7();
    s7.kind = HeadKind::Regression;
    s7.grip_bins = 0;
    s7.input = InputMode::PerObservation;
    let names: Vec<(String, Vec<usize>, usize)> = s7
        .tensors()
        .unwrap()
        .iter()
        .map(|t| (t.to_string(), t.dims().to_vec(), t.offset))
        .collect();
    let want: Vec<(&str, Vec<usize>)> = vec![
        ("slot_embed.weight", vec![2, 4]),
        ("model.layer_norm1.weight", vec![4]),
        ("model.layer_norm1.bias", vec![4]),
        ("model.fc1.weight", vec![3, 4]),
        ("model.fc1.bias", vec![3]),
        ("model.mlp_resnet_blocks.0.ffn.0.weight", vec![3]),
        ("model.mlp_resnet_blocks.0.ffn.0.bias", vec![3]),
        ("model.mlp_resnet_blocks.0.ffn.1.weight", vec![3, 3]),
        ("model.mlp_resnet_blocks.0.ffn.1.bias", vec![3]),
        ("model.layer_norm2.weight", vec![3]),
        ("model.layer_norm2.bias", vec![3]),
        ("model.fc2.weight", vec![7, 3]),
        ("model.fc2.bias", vec![7]),
    ];
    assert_eq!(names.len(), want.len());
    let mut off = 0;
    for ((n, d, o), (wn, wd)) in names.iter().zip(&want) {
        assert_eq!((n.as_str(), d), (*wn, wd));
        assert_eq!(*o, off, "{n}");
        off += wd.iter().product::<usize>();
    }
    // slot 8 + LN 8 + fc1 15 + block 18 + LN 6 + fc2 28 = 83
    assert_eq!(off, 83);
    assert_eq!(s7.param_count().unwrap(), 83);
}

#[test]
fn regression_spec_validation() {
    let s = tiny_reg_spec(InputMode::PerSlot);
    assert!(s.validate().is_ok());
    assert!(tiny_reg_spec(InputMode::PerObservation).validate().is_ok());
    // The gripper is regressed: no gripper logits.
    for bins in [1, 2] {
        let mut bad = s.clone();
        bad.grip_bins = bins;
        assert_eq!(
            bad.validate(),
            Err(Error::Shape {
                what: "gripper outputs vs layout"
            }),
            "grip_bins {bins}"
        );
        assert!(Head::new(bad, &tiny_params(76)).is_err());
    }
    // Without a gripper in the layout, still none.
    let mut xyz = s.clone();
    xyz.layout = "xyz".parse().unwrap();
    xyz.norm.pop();
    assert!(xyz.validate().is_ok());
    xyz.grip_bins = 1;
    assert!(matches!(xyz.validate(), Err(Error::Shape { .. })));
    // A heatmap head with the same fields needs its gripper logit and branch width.
    let mut heat = s.clone();
    heat.kind = HeadKind::Heatmap;
    assert!(matches!(heat.validate(), Err(Error::Shape { .. })));
    heat.grip_bins = 1;
    assert!(heat.validate().is_ok());
    heat.trans_hidden = 0;
    assert!(matches!(
        heat.validate(),
        Err(Error::TooLarge {
            what: "trans_hidden",
            ..
        })
    ));
    // Branch widths are not checked for a regression head, the trunk's are.
    let mut r = s.clone();
    r.trans_hidden = 0;
    r.rot_hidden = 0;
    assert!(r.validate().is_ok());
    let mut r = s.clone();
    r.hidden = 0;
    assert!(matches!(
        r.validate(),
        Err(Error::TooLarge { what: "hidden", .. })
    ));
    let mut r = s.clone();
    r.in_dim = 0;
    assert!(matches!(
        r.validate(),
        Err(Error::TooLarge { what: "in_dim", .. })
    ));
    // The layout's rotation still needs a rotation grid, and the stats one entry per dim.
    let mut r7 = spec7();
    r7.kind = HeadKind::Regression;
    r7.grip_bins = 0;
    assert!(r7.validate().is_ok());
    r7.rot_grid = None;
    assert!(matches!(r7.validate(), Err(Error::Shape { .. })));
    let mut r = s.clone();
    r.norm.pop();
    assert!(matches!(r.validate(), Err(Error::Shape { .. })));
}

#[test]
fn regression_forward_matches_hand_values_and_reference() {
    // python one-off (f64): LN -> Linear -> ReLU -> 2 x (x + ReLU(Linear(LN(x)))) -> LN ->
    // Linear, with the tiny_params / tiny_features formulas and sin(1.3 i) slot embeddings.
    let hand: [(InputMode, usize, [f32; 8]); 2] = [
        (
            InputMode::PerSlot,
            76,
            [
                -0.043_734_388,
                0.413_182_3,
                1.802_334_7,
                1.191_487_2,
                0.119_869_16,
                0.371_921_24,
                1.805_297_3,
                1.238_673_3,
            ],
        ),
        (
            InputMode::PerObservation,
            82,
            [
                1.344_263_3,
                2.428_090_8,
                -0.440_340_33,
                -0.065_037_56,
                1.290_148_5,
                2.403_458_6,
                -0.387_608_6,
                0.008_443_003,
            ],
        ),
    ];
    for (input, n, want) in hand {
        let s = tiny_reg_spec(input);
        assert_eq!(s.param_count().unwrap(), n);
        let params = tiny_reg_params(&s);
        let features = tiny_features(s.feature_len());
        let head = Head::new(s.clone(), &params).unwrap();
        let out = run_regression(&head, &features);
        close_slice(&out, &want, 1e-5);
        for slot in 0..2 {
            let r = ref_forward_regression(&s, &params, &features, slot);
            for (a, b) in out[slot * 4..slot * 4 + 4].iter().zip(&r) {
                close(*a, *b as f32, 1e-5);
            }
        }
        // The tensors it reads are the ones named in the spec; the heatmap ones are absent.
        assert_eq!(head.tensor(Param::Out, Kind::Bias), &params[n - 4..]);
        assert_eq!(
            head.tensor(Param::Out, Kind::Weight),
            &params[n - 16..n - 4]
        );
        assert_eq!(
            head.tensor(Param::OutNorm, Kind::Weight),
            &params[n - 22..n - 19]
        );
        assert!(head.tensor(Param::TransOut, Kind::Weight).is_empty());
        assert!(head.tensor(Param::Grip, Kind::Bias).is_empty());
    }
}

#[test]
fn regression_forward_checks_inputs() {
    let s = tiny_reg_spec(InputMode::PerSlot);
    let params = tiny_reg_params(&s);
    let features = tiny_features(s.feature_len());
    let head = Head::new(s.clone(), &params).unwrap();
    let mut sc = vec![0.0; s.scratch_len()];
    let mut out = vec![0.0; 8];
    assert_eq!(
        head.forward_regression(&features, &mut sc, &mut out[..7]),
        Err(Error::Length {
            what: What::Output,
            expected: 8,
            actual: 7
        })
    );
    assert_eq!(
        head.forward_regression(&features[..5], &mut sc, &mut out),
        Err(Error::Length {
            what: What::Features,
            expected: 6,
            actual: 5
        })
    );
    // Scratch is a minimum: longer works, shorter is an error.
    assert!(head
        .forward_regression(&features, &mut vec![0.0; s.scratch_len() + 1], &mut out)
        .is_ok());
    assert!(matches!(
        head.forward_regression(&features, &mut vec![0.0; s.scratch_len() - 1], &mut out),
        Err(Error::Length {
            what: What::Scratch,
            ..
        })
    ));
    // The second slot's feature index is reported in the whole feature slice.
    let mut nan = features.clone();
    nan[4] = f32::INFINITY;
    assert_eq!(
        head.forward_regression(&nan, &mut sc, &mut out),
        Err(Error::NonFinite {
            what: What::Features,
            index: 4
        })
    );
    assert_eq!(
        Head::new(s.clone(), &params[..75]).map(|_| ()),
        Err(Error::Length {
            what: What::Payload,
            expected: 76,
            actual: 75
        })
    );
}

#[test]
fn regression_and_heatmap_forwards_refuse_the_other_kind() {
    let s = tiny_reg_spec(InputMode::PerSlot);
    let params = tiny_reg_params(&s);
    let features = tiny_features(s.feature_len());
    let head = Head::new(s.clone(), &params).unwrap();
    let mut sc = vec![0.0; s.scratch_len()];
    // Buffers sized for the spec's (unused) translation grid: the kind is what is refused.
    let mut t = vec![7.0; s.chunk() * s.trans_bins()];
    let refused = Err(Error::Shape {
        what: "a regression head has no heatmaps: use forward_regression",
    });
    let r = head.forward(
        &features,
        &mut sc,
        LogitsMut {
            trans: &mut t,
            rot: &mut [],
            grip: &mut [],
        },
    );
    assert_eq!(r, refused);
    let r = head.forward_slot(
        0,
        &features,
        &mut sc,
        LogitsMut {
            trans: &mut t[..s.trans_bins()],
            rot: &mut [],
            grip: &mut [],
        },
    );
    assert_eq!(r, refused);
    assert!(t.iter().all(|&v| v == 7.0), "nothing written");

    let h = tiny_spec(InputMode::PerSlot);
    let hp = tiny_params(h.param_count().unwrap());
    let heat = Head::new(h.clone(), &hp).unwrap();
    let mut out = vec![7.0; h.chunk() * h.layout.dim()];
    assert_eq!(
        heat.forward_regression(&features, &mut vec![0.0; h.scratch_len()], &mut out),
        Err(Error::Shape {
            what: "a heatmap head has no regression output: use forward"
        })
    );
    assert!(out.iter().all(|&v| v == 7.0), "nothing written");
}

#[test]
fn decode_regression_values_and_errors() {
    let s = tiny_reg_spec(InputMode::PerSlot);
    // a = 0.5 (u + 1)(q99 - q01) + q01: x 0.5 * 1.6 * 2 - 0.5 = 1.1, y -1, z 0.5 * 2.2 * 2 = 2.2
    // (outside the stats: not clamped); the gripper 0.3 > midpoint 0 -> closed -> 1, with
    // p_close = (0.3 - open) / (close - open) = 1.3 / 2 = 0.65.
    let a = s.decode_regression(&[0.6, -1.0, 1.2, 0.3]).unwrap();
    close_slice(a.as_slice(), &[1.1, -1.0, 2.2, 1.0], 1e-6);
    let g = a.gripper.unwrap();
    assert!(g.closed);
    assert_eq!(g.value, 1.0);
    close(g.p_close, 0.65, 1e-6);
    // -0.2: open -> -1, p_close 0.4; exactly at the midpoint: open, 0.5; beyond the map:
    // p_close clamped to 0 and 1.
    for (raw, closed, p) in [
        (-0.2f32, false, 0.4f32),
        (0.0, false, 0.5),
        (1e-6, true, 0.500_000_5),
        (5.0, true, 1.0),
        (-7.0, false, 0.0),
    ] {
        let a = s.decode_regression(&[0.0, 0.0, 0.0, raw]).unwrap();
        let g = a.gripper.unwrap();
        assert_eq!(g.closed, closed, "{raw}");
        assert_eq!(a.as_slice()[3], if closed { 1.0 } else { -1.0 }, "{raw}");
        close(g.p_close, p, 1e-6);
        // u = 0 is the middle of each range: 0.5, 0, 1.
        close_slice(&a.as_slice()[..3], &[0.5, 0.0, 1.0], 1e-6);
    }
    // The gripper is thresholded raw: its stats entry is not applied (denormalized with
    // [0, 1], -0.2 would become 0.4 and read closed).
    let mut gs = s.clone();
    gs.norm[3] = AxisNorm::new(0.0, 1.0).unwrap();
    let g = gs.decode_regression(&[0.0, 0.0, 0.0, -0.2]).unwrap();
    assert_eq!(g.as_slice()[3], -1.0);
    assert!(!g.gripper.unwrap().closed);
    // OFT's inverted map (open 1, close 0): closed below 0.5; p_close = (raw - 1) / (0 - 1).
    let mut inv = s.clone();
    inv.gripper = GripperMap {
        open: 1.0,
        close: 0.0,
    };
    let g = inv.decode_regression(&[0.0, 0.0, 0.0, 0.2]).unwrap();
    assert_eq!(g.as_slice()[3], 0.0);
    assert!(g.gripper.unwrap().closed);
    close(g.gripper.unwrap().p_close, 0.8, 1e-6);
    let g = inv.decode_regression(&[0.0, 0.0, 0.0, 0.9]).unwrap();
    assert_eq!(g.as_slice()[3], 1.0);
    assert!(!g.gripper.unwrap().closed);
    close(g.gripper.unwrap().p_close, 0.1, 1e-6);
    // 7-D: rotation is denormalized linearly (no wrap), the gripper read from dim 6.
    // roll 0.5 * 1.5 * 0.4 - 0.2 = 0.1, pitch 0.5 * 0 * 0.4 - 0.1 = -0.1, yaw 0.5 * 3 * 6 - 3 = 6.
    let mut r7 = spec7();
    r7.kind = HeadKind::Regression;
    r7.grip_bins = 0;
    let a = r7
        .decode_regression(&[0.6, -1.0, 1.2, 0.5, -1.0, 2.0, -0.9])
        .unwrap();
    close_slice(a.as_slice(), &[1.1, -1.0, 2.2, 0.1, -0.1, 6.0, -1.0], 1e-6);
    close(a.gripper.unwrap().p_close, 0.05, 1e-6);
    // No gripper in the layout: no readout.
    let mut xyz = s.clone();
    xyz.layout = "xyz".parse().unwrap();
    xyz.norm.pop();
    let a = xyz.decode_regression(&[-1.0, 1.0, 0.0]).unwrap();
    close_slice(a.as_slice(), &[-0.5, 1.0, 1.0], 1e-6);
    assert!(a.gripper.is_none());
    // Errors.
    for bad in [&[0.0f32; 3][..], &[0.0; 5][..], &[][..]] {
        assert_eq!(
            s.decode_regression(bad),
            Err(Error::Length {
                what: What::Output,
                expected: 4,
                actual: bad.len()
            })
        );
    }
    for (at, v) in [(0, f32::NAN), (2, f32::INFINITY), (3, f32::NAN)] {
        let mut out = [0.1f32; 4];
        out[at] = v;
        assert_eq!(
            s.decode_regression(&out),
            Err(Error::NonFinite {
                what: What::Output,
                index: at
            })
        );
    }
    // forward_regression then decode_regression, slot by slot.
    let params = tiny_reg_params(&s);
    let head = Head::new(s.clone(), &params).unwrap();
    let out = run_regression(&head, &tiny_features(6));
    for row in out.chunks_exact(4) {
        let a = s.decode_regression(row).unwrap();
        for ((v, &u), n) in a.as_slice().iter().zip(row).zip(&s.norm).take(3) {
            close(*v, n.denormalize(u), 1e-6);
        }
        assert_eq!(a.gripper.unwrap().closed, row[3] > 0.0);
    }
}

#[test]
fn regression_weights_file_round_trip() {
    for s in [
        tiny_reg_spec(InputMode::PerSlot),
        tiny_reg_spec(InputMode::PerObservation),
    ] {
        let params = tiny_reg_params(&s);
        let bytes = encoded(&s, &params);
        let placed = Placed::new(&bytes, 0);
        let file = format::parse(placed.bytes()).unwrap();
        assert_eq!(file.spec.kind, HeadKind::Regression);
        assert_eq!((&file.spec, file.params), (&s, &params[..]));
        // From the file, the same forward pass.
        let a = Head::from_bytes(placed.bytes()).unwrap();
        let b = Head::new(s.clone(), &params).unwrap();
        let f = tiny_features(s.feature_len());
        assert_eq!(run_regression(&a, &f), run_regression(&b, &f));
        // The kind is the header's first field (a postcard varint, 1 = Regression). Relabelled
        // as a heatmap head, sealed, the spec no longer validates (no gripper logit).
        let header_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        assert!(header_len > 0);
        assert_eq!(bytes[PREAMBLE], 1);
        let mut b = bytes.clone();
        b[PREAMBLE] = 0;
        reseal(&mut b);
        let p = Placed::new(&b, 0);
        assert_eq!(
            format::parse(p.bytes()),
            Err(Error::Shape {
                what: "gripper outputs vs layout"
            })
        );
        // Any flipped payload byte is caught by the checksum.
        let mut b = bytes.clone();
        let last = b.len() - 1;
        b[last] ^= 0x40;
        let p = Placed::new(&b, 0);
        assert!(matches!(
            format::parse(p.bytes()),
            Err(Error::Checksum { .. })
        ));
    }
}

// ---------------------------------------------------------------------------------------------
// L1 gradient, shifted dot, huge logits, fast exp
// ---------------------------------------------------------------------------------------------

#[test]
fn l1_gradient_values() {
    for (p, t, g) in [
        (0.5f32, 0.2f32, 1.0f32),
        (0.2, 0.5, -1.0),
        (0.3, 0.3, 0.0),
        (-0.0, 0.0, 0.0),
        (f32::from_bits(1), 0.0, 1.0),
        (-3e38, 3e38, -1.0),
        (1e30, -1e30, 1.0),
    ] {
        assert_eq!(loss::l1_grad(p, t), g, "({p}, {t})");
    }
    // It is the derivative of l1 times the dimension: central differences away from the kinks.
    let pred = [0.5f32, -0.25, 1.0, 0.1];
    let target = [0.0f32, 0.0, 2.0, 0.4];
    close(
        loss::l1(&pred, &target),
        (0.5 + 0.25 + 1.0 + 0.3) / 4.0,
        1e-7,
    );
    let h = 1e-2f32;
    for i in 0..4 {
        let (mut a, mut b) = (pred, pred);
        a[i] += h;
        b[i] -= h;
        let fd = (loss::l1(&a, &target) - loss::l1(&b, &target)) / (2.0 * h);
        close(fd, loss::l1_grad(pred[i], target[i]) / 4.0, 1e-4);
    }
}

#[test]
fn blob_dot_shifted_values() {
    let g = grid_322();
    let q = Blob::new(&g, [0.2, 0.3, -0.4], 0.5).unwrap();
    let z: Vec<f32> = (0..12).map(|i| 0.1 * i as f32 - 0.5).collect();
    // sum q (z - 0.6) = 0.0365188552 - 0.6 = -0.5634811448 (python): q sums to 1.
    close(q.dot_shifted(&z, 0.6).unwrap(), -0.563_481_14, 1e-6);
    assert_eq!(q.dot_shifted(&z, 0.0).unwrap(), q.dot(&z).unwrap());
    close(q.dot_shifted(&z, -2.0).unwrap(), 2.036_518_9, 1e-6);
    // Huge logits: 3e38 everywhere but a 0 at flat 4 (q = 0.48674673, python):
    // sum q (z - 3e38) = -3e38 * q_4 = -1.4602402e38.
    let mut big = [3e38f32; 12];
    big[4] = 0.0;
    let d = q.dot_shifted(&big, 3e38).unwrap();
    close(d / 1e38, -1.460_240_2, 1e-6);
    assert_eq!(q.dot_shifted(&[3e38; 12], 3e38).unwrap(), 0.0);
    assert_eq!(
        q.dot_shifted(&z[..11], 0.0),
        Err(Error::Length {
            what: What::Target,
            expected: 12,
            actual: 11
        })
    );
}

#[test]
fn soft_cross_entropy_is_exact_for_huge_finite_logits() {
    let g = grid_322();
    let q = Blob::new(&g, [0.2, 0.3, -0.4], 0.5).unwrap();
    // Offsets in multiples of 1/8: exact next to +-2^20 (ulp 1/8). CE(o) = 2.4582874739
    // (python); the softmax is shift invariant, so c + o gives the same loss.
    let o: Vec<f32> = (0..12).map(|i| ((i * 7) % 11) as f32 / 8.0 - 0.5).collect();
    let base = loss::soft_cross_entropy(&o, &q).unwrap();
    close(base, 2.458_287_5, 2e-6);
    for c in [1_048_576.0f32, -1_048_576.0, 1_048_575.5] {
        let z: Vec<f32> = o.iter().map(|v| v + c).collect();
        assert!(z.iter().zip(&o).all(|(z, o)| z - c == *o), "exact offsets");
        close(loss::soft_cross_entropy(&z, &q).unwrap(), base, 1e-4);
        let mut grad = z.clone();
        close(
            loss::soft_cross_entropy_grad(&mut grad, &q, 1.0).unwrap(),
            base,
            1e-4,
        );
    }
    // All logits 3e38 plus small offsets: in f32 the offsets vanish (the ulp there is 2e31),
    // leaving twelve equal logits, whose loss is ln 12 = 2.4849066 whatever q (it sums to 1).
    for c in [3e38f32, -3e38, f32::MAX, 1e30] {
        let z: Vec<f32> = o.iter().map(|v| v + c).collect();
        assert!(z.iter().all(|&v| v == c));
        close(loss::soft_cross_entropy(&z, &q).unwrap(), 12f32.ln(), 1e-4);
        let mut grad = z.clone();
        close(
            loss::soft_cross_entropy_grad(&mut grad, &q, 1.0).unwrap(),
            12f32.ln(),
            1e-4,
        );
        // The gradient is softmax - q = 1/12 - q.
        for (i, gr) in grad.iter().enumerate() {
            close(*gr, 1.0 / 12.0 - q.prob(i), 1e-6);
        }
    }
}

#[test]
fn one_hot_cross_entropy_is_exact_for_huge_logits() {
    // Logits [0, 0.5], label 0: CE = ln(1 + e^0.5) = 0.9740770, grad = softmax - e_0 =
    // [sigmoid(-0.5) - 1, sigmoid(0.5)] = [-0.6224593, 0.6224593] (python). Shifted by +-2^20
    // (exact offsets), or both at 3e38 (offsets [0, 0]: ln 2, [-0.5, 0.5]), the loss is the
    // offsets' (before the fix: 1.0 and 0.0, with gradients [-0.632, 0.607] and [0, 1]).
    for (z, ce, grad) in [
        ([0.0f32, 0.5], 0.974_077, [-0.622_459_3, 0.622_459_3]),
        (
            [1_048_576.0, 1_048_576.5],
            0.974_077,
            [-0.622_459_3, 0.622_459_3],
        ),
        (
            [-1_048_576.0, -1_048_575.5],
            0.974_077,
            [-0.622_459_3, 0.622_459_3],
        ),
        ([3e38, 3e38], core::f32::consts::LN_2, [-0.5, 0.5]),
        ([-f32::MAX, -f32::MAX], core::f32::consts::LN_2, [-0.5, 0.5]),
    ] {
        let mut g = z;
        close(
            loss::one_hot_cross_entropy_grad(&mut g, 0, 1.0).unwrap(),
            ce,
            1e-6,
        );
        close_slice(&g, &grad, 1e-6);
    }
    // A spread beyond f32: the loss overflows to +inf (it is 6e38), the gradient stays exact.
    let mut g = [-3e38f32, 3e38];
    assert_eq!(
        loss::one_hot_cross_entropy_grad(&mut g, 0, 0.5).unwrap(),
        f32::INFINITY
    );
    assert_eq!(g, [-0.5, 0.5]);
}

#[test]
fn exp_fast_is_within_one_ulp_of_libm() {
    use actionmap_core::math::exp_fast;
    // A sweep of the normal range (the doc's 48-million-point sweep, thinned for debug builds).
    let (lo, hi) = (-87.336_55f32, 88.722_83f32);
    let n = 200_000;
    for i in 0..=n {
        let x = lo + (hi - lo) * (i as f32 / n as f32);
        let (a, b) = (exp_fast(x), libm::expf(x));
        assert!(
            a.to_bits().abs_diff(b.to_bits()) <= 1,
            "exp_fast({x}) = {a:e}, expf = {b:e}"
        );
    }
    for x in [0.0f32, -0.0, 1.0, -1.0, 0.5, 1e-8, -1e-30] {
        assert!(
            exp_fast(x).to_bits().abs_diff(libm::expf(x).to_bits()) <= 1,
            "{x}"
        );
    }
    assert_eq!(exp_fast(0.0), 1.0);
    // The ends: 0 below -87.34 (where expf turns subnormal), inf above ln(f32::MAX).
    for x in [-87.34f32, -100.0, -1e30, f32::NEG_INFINITY] {
        assert_eq!(exp_fast(x), 0.0, "{x}");
    }
    for x in [88.73f32, 100.0, 1e30, f32::INFINITY] {
        assert_eq!(exp_fast(x), f32::INFINITY, "{x}");
    }
    assert!(exp_fast(f32::NAN).is_nan());
    assert!(exp_fast(88.722_83).is_finite());
}

#[test]
fn linear_rows_equals_linear_row_by_row() {
    // 150 outputs: two full 64-row blocks and a partial one.
    let (n_in, n_out, t) = (7, 150, 3);
    let mut rng = Rng::new(11);
    let w: Vec<f32> = (0..n_in * n_out).map(|_| rng.normal()).collect();
    let b: Vec<f32> = (0..n_out).map(|_| rng.normal()).collect();
    let x: Vec<f32> = (0..t * n_in).map(|_| rng.normal()).collect();
    for relu in [false, true] {
        let mut y = vec![f32::NAN; t * n_out];
        nn::linear_rows(&w, &b, &x, &mut y, relu);
        for (xt, yt) in x.chunks_exact(n_in).zip(y.chunks_exact(n_out)) {
            let mut want = vec![0.0; n_out];
            nn::linear(&w, &b, xt, &mut want, relu);
            assert_eq!(yt, &want[..]);
        }
    }
}

#[test]
fn forward_equals_forward_slot_bit_for_bit() {
    for (input, rot) in [
        (InputMode::PerSlot, false),
        (InputMode::PerObservation, true),
    ] {
        let mut s = HeadSpec::example().unwrap();
        s.input = input;
        s.chunk = 3;
        if rot {
            s.layout = ActionLayout::XYZ_RPY_G;
            s.norm = core::iter::repeat_n(AxisNorm::IDENTITY, 7).collect();
            s.rot_grid = Some(Grid3::cube(Axis::padded(0.0, 1).unwrap(), [5, 5, 5]).unwrap());
            s.rot_hidden = 9;
        }
        let mut rng = Rng::new(5);
        let params: Vec<f32> = (0..s.param_count().unwrap())
            .map(|_| 0.3 * rng.normal())
            .collect();
        let head = Head::new(s.clone(), &params).unwrap();
        let features: Vec<f32> = (0..s.feature_len()).map(|_| rng.normal()).collect();
        let (nt, nr, ng, c) = (s.trans_bins(), s.rot_bins(), s.grip_bins(), s.chunk());
        let (mut t, mut r, mut g) = (vec![0.0; c * nt], vec![0.0; c * nr], vec![0.0; c * ng]);
        let mut scratch = vec![0.0; s.scratch_len()];
        let out = LogitsMut {
            trans: &mut t,
            rot: &mut r,
            grip: &mut g,
        };
        head.forward(&features, &mut scratch, out).unwrap();
        let mut slot_scratch = vec![0.0; s.slot_scratch_len()];
        for k in 0..c {
            let (mut ts, mut rs, mut gs) = (vec![0.0; nt], vec![0.0; nr], vec![0.0; ng]);
            let out = LogitsMut {
                trans: &mut ts,
                rot: &mut rs,
                grip: &mut gs,
            };
            head.forward_slot(k, &features, &mut slot_scratch, out)
                .unwrap();
            assert_eq!(&t[k * nt..][..nt], &ts[..]);
            assert_eq!(&r[k * nr..][..nr], &rs[..]);
            assert_eq!(&g[k * ng..][..ng], &gs[..]);
        }
        // forward needs its larger scratch; one slot's is too short for it.
        let out = LogitsMut {
            trans: &mut t,
            rot: &mut r,
            grip: &mut g,
        };
        let short = head.forward(&features, &mut slot_scratch, out);
        assert!(matches!(
            short,
            Err(Error::Length { what: What::Scratch, expected, .. }) if expected == s.scratch_len()
        ));
    }
}

#[test]
fn confidence_pass_in_any_steps_equals_the_one_shot_confidence() {
    // 1,100 bins: four whole blocks of 256 and a partial one.
    let grid = Grid3::cube(ax(-1.0, 1.0, 11), [11, 10, 10]).unwrap();
    let mut rng = Rng::new(3);
    let z: Vec<f32> = (0..grid.bins()).map(|_| 3.0 * rng.normal()).collect();
    let mut top = TopK::<1024, 4096>::new();
    for spec in [
        "topk:10:1.0",
        "topk:5:0.5:fast",
        "softargmax:1.0",
        "mean:100",
        "argmax",
    ] {
        let d: Decoder = spec.parse().unwrap();
        let whole = d.confidence(&grid, &z, &mut top).unwrap();
        for step in [0, 1, 256, 300, 5000] {
            let mut pass = d.confidence_pass(&grid, &z).unwrap();
            let mut calls = 0;
            while !pass.advance(&z, step) {
                calls += 1;
                // Not done yet: finishing is an error naming how far the pass got.
                assert!(matches!(
                    pass.finish(&grid, &z, &mut top),
                    Err(Error::Length {
                        what: What::Logits,
                        expected: 1100,
                        ..
                    })
                ));
            }
            assert!(calls <= 5, "{spec} step {step}: {calls} calls");
            assert_eq!(
                pass.finish(&grid, &z, &mut top).unwrap(),
                whole,
                "{spec} step {step}"
            );
        }
    }
    let mut nan = z.clone();
    nan[7] = f32::NAN;
    let d = Decoder::default();
    assert_eq!(
        d.confidence_pass(&grid, &nan),
        Err(Error::NonFinite {
            what: What::Logits,
            index: 7
        })
    );
    assert!(d.confidence_pass(&grid, &z[..10]).is_err());
}
