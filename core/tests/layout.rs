#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of action layouts, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

use actionmap_core::{ActionLayout, Error};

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
            Err(Error::LayoutText),
            "{bad:?} should not parse"
        );
    }
    assert_eq!(
        Error::LayoutText.to_string(),
        "action layout must list xyz once, optionally rpy and g, e.g. \"xyz rpy g\""
    );
}
