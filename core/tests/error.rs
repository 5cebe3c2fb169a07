#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of error messages, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

use actionmap_core::error::What;
use actionmap_core::{Axis, Error};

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
