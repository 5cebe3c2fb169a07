#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of decoder text forms and decoders, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::error::What;
use actionmap_core::math::Exp;
use actionmap_core::topk::{argmax, TopK};
use actionmap_core::{Decoder, Error, Grid3, ABLATION};
use common::*;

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
            Err(Error::DecoderText),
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
    assert!(Error::DecoderText
        .to_string()
        .starts_with("decoder spec must be topk:K[:T]"));
}

/// -10 everywhere, 2 at flat 29 (center [1, 1, 2]), 1 at flat 0 ([-1, 0, -2]),
/// 0.5 at flat 12 ([0, 0, 0]).
fn peaks_325() -> Vec<f32> {
    let mut z = vec![-10.0f32; 30];
    z[29] = 2.0;
    z[0] = 1.0;
    z[12] = 0.5;
    z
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
