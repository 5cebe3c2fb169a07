#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! Unit tests of grid axes, row-major indexing, fixed grids, presets, with hand-computed
//! expected values.
//!
//! Every literal was derived by hand or with a short python3 one-off (plain `math`, no numpy);
//! the comment next to it says how. Tolerances are a few f32 ulps unless noted.

mod common;

use actionmap_core::{Axis, Decoder, Error, FixedGrid, Grid3, Heatmap};
use common::*;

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
