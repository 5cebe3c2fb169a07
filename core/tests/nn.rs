#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of per-row layers.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

use actionmap_core::nn;
use actionmap_core::synth::Rng;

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
