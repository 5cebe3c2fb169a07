//! The PNG figures: written, valid PNG of the documented size, and typed errors.

mod common;

use std::path::Path;

use actionmap_core::spec::HeadKind;
use actionmap_core::{ActionLayout, Axis, Decoder, Grid3, HeadSpec, SlotLogits};
use actionmap_host::canvas::CanvasError;
use actionmap_trainer::model::Model;
use actionmap_trainer::plot::{
    heatmaps, heatmaps_size, loss_curve, ModeMarks, PlotError, LOSS_CURVE_SIZE,
};
use actionmap_trainer::CurvePoint;

/// Decodes a PNG fully; returns (width, height, RGB pixels).
fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

/// Number of distinct colors in an RGB buffer.
fn colors(rgb: &[u8]) -> usize {
    let mut c: Vec<[u8; 3]> = rgb.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect();
    c.sort_unstable();
    c.dedup();
    c.len()
}

fn curve(n: usize, every: usize) -> Vec<CurvePoint> {
    (1..=n)
        .map(|step| CurvePoint {
            step,
            train: 3.0 * (-(step as f64) / 200.0).exp()
                + 0.1
                + 0.05 * ((step * 7) % 11) as f64 / 11.0,
            val: (step % every == 0 || step == n)
                .then(|| 2.5 * (-(step as f64) / 250.0).exp() + 0.15),
        })
        .collect()
}

#[test]
fn loss_curve_writes_a_png_of_the_documented_size() {
    let dir = tempfile::tempdir().unwrap();
    for (name, c) in [
        ("long.png", curve(1000, 100)),
        ("short.png", curve(12, 5)),
        ("single.png", curve(1, 1)),
        (
            "negative.png",
            (1..=20)
                .map(|step| CurvePoint {
                    step,
                    train: 1.0 - step as f64 / 5.0,
                    val: None,
                })
                .collect(),
        ),
        (
            "diverged.png",
            (1..=30)
                .map(|step| CurvePoint {
                    step,
                    train: if step > 20 {
                        f64::NAN
                    } else {
                        1.0 / step as f64
                    },
                    val: (step == 10).then_some(0.2),
                })
                .collect(),
        ),
    ] {
        let path = dir.path().join(name);
        loss_curve(&c, &path, "Heatmap head: libero-oft, seed 0").unwrap();
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), LOSS_CURVE_SIZE, "{name}");
        assert_eq!(LOSS_CURVE_SIZE, (900, 560));
        assert!(colors(&rgb) > 4, "{name}: the figure is blank");
        assert!(!dir.path().join(format!("{name}.tmp")).exists());
    }
}

#[test]
fn loss_curve_errors_are_typed() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.png");
    let err = loss_curve(&[], &path, "t").unwrap_err();
    assert!(matches!(err, PlotError::Empty { .. }), "{err}");
    assert_eq!(
        err.to_string(),
        format!(
            "{}: nothing to plot: no finite loss in the curve",
            path.display()
        )
    );
    let nan = [CurvePoint {
        step: 1,
        train: f64::NAN,
        val: Some(f64::INFINITY),
    }];
    assert!(matches!(
        loss_curve(&nan, &path, "t"),
        Err(PlotError::Empty { .. })
    ));
    assert!(!path.exists());

    // Under a regular file: the folder cannot be created.
    let blocker = dir.path().join("file");
    std::fs::write(&blocker, b"x").unwrap();
    let bad = blocker.join("loss.png");
    let err = loss_curve(&curve(10, 5), &bad, "t").unwrap_err();
    assert!(
        matches!(err, PlotError::Canvas(CanvasError::Io { .. })),
        "{err}"
    );
    assert!(
        err.to_string().starts_with(&format!("{}: ", bad.display())),
        "{err}"
    );
    // A folder in the way of the file itself.
    let folder = dir.path().join("folder.png");
    std::fs::create_dir_all(folder.join("x")).unwrap();
    assert!(matches!(
        loss_curve(&curve(10, 5), &folder, "t"),
        Err(PlotError::Canvas(CanvasError::Io { .. }))
    ));
}

fn spec(kind: HeadKind, layout: ActionLayout) -> HeadSpec {
    let rot_hidden = if layout.rot().is_some() { 4 } else { 0 };
    common::test_builder(kind, layout, 6)
        .trans_shape([16, 12, 8])
        .chunk(2)
        .input_dim(4)
        .widths(8, 1, 4, rot_hidden)
        .build()
        .unwrap()
}

/// Logits of a Gaussian bump around the target of `action` on `grid` (normalized `u`).
fn bump(grid: &Grid3, u: [f32; 3]) -> Vec<f32> {
    (0..grid.bins())
        .map(|i| {
            let c = grid.center(i).unwrap();
            -c.iter().zip(u).map(|(a, b)| (a - b) * (a - b)).sum::<f32>() / 0.05
        })
        .collect()
}

#[test]
fn heatmaps_with_rotation() {
    let s = spec(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G);
    let m = Model::init(s.clone(), 0).unwrap();
    let truth = [0.1, -0.2, 1.5, 0.0, -0.3, 0.1, 1.0];
    let decoded = [0.2, -0.1, 1.2, 0.05, -0.2, 0.0, 1.0];
    let t = bump(&s.trans_grid, [0.0, 0.2, 0.4]);
    let r = bump(&s.rot_grid.unwrap(), [-0.5, 0.3, 0.0]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("slot0.png");
    heatmaps(&m, &t, &r, &truth, &decoded, None, &path).unwrap();
    let (w, h, rgb) = decode(&path);
    assert_eq!((w, h), heatmaps_size(&s));
    assert_eq!(heatmaps_size(&s), (818, 564));
    assert!(colors(&rgb) > 20, "expected a colormap");
    // Red decoded marker and white truth marker are drawn.
    let has = |c: [u8; 3]| rgb.chunks_exact(3).any(|p| p == c);
    assert!(has([255, 40, 40]));
    assert!(has([255, 255, 255]));
}

#[test]
fn heatmaps_without_rotation() {
    let s = spec(HeadKind::Heatmap, ActionLayout::XYZ_G);
    let m = Model::init(s.clone(), 0).unwrap();
    let t = bump(&s.trans_grid, [0.9, -0.9, 0.0]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nested/slot.png");
    // Rotation logits are ignored without rotation; actions far outside the grid are clamped.
    heatmaps(
        &m,
        &t,
        &[0.0],
        &[5.0, -5.0, 0.5, -1.0],
        &[0.3, 0.2, 0.1, 1.0],
        None,
        &path,
    )
    .unwrap();
    let (w, h, _) = decode(&path);
    assert_eq!((w, h), heatmaps_size(&s));
    assert_eq!(heatmaps_size(&s), (818, 316));
}

#[test]
fn heatmaps_errors_are_typed() {
    let s = spec(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G);
    let m = Model::init(s.clone(), 0).unwrap();
    let (nt, nr) = (s.trans_bins(), s.rot_bins());
    let t = vec![0.0; nt];
    let r = vec![0.0; nr];
    let a = [0.0; 7];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.png");

    let err = heatmaps(&m, &t[1..], &r, &a, &a, None, &path).unwrap_err();
    assert!(matches!(err, PlotError::Length { .. }), "{err}");
    assert_eq!(
        err.to_string(),
        format!(
            "{}: translation logits has {} values, expected {nt}",
            path.display(),
            nt - 1
        )
    );
    let err = heatmaps(&m, &t, &r[..3], &a, &a, None, &path).unwrap_err();
    assert!(
        err.to_string().contains("rotation logits has 3 values"),
        "{err}"
    );
    let err = heatmaps(&m, &t, &r, &a[..4], &a, None, &path).unwrap_err();
    assert!(
        err.to_string()
            .contains("ground-truth action has 4 values, expected 7"),
        "{err}"
    );

    let mut bad = t.clone();
    bad[3] = f32::NAN;
    let err = heatmaps(&m, &bad, &r, &a, &a, None, &path).unwrap_err();
    assert!(
        matches!(err, PlotError::NonFinite { index: 3, .. }),
        "{err}"
    );
    assert_eq!(
        err.to_string(),
        format!(
            "{}: translation logits has a non-finite value NaN at index 3",
            path.display()
        )
    );
    let mut inf = a;
    inf[1] = f32::INFINITY;
    let err = heatmaps(&m, &t, &r, &a, &inf, None, &path).unwrap_err();
    assert!(
        err.to_string()
            .contains("decoded action has a non-finite value inf at index 1"),
        "{err}"
    );

    let reg = Model::init(spec(HeadKind::Regression, ActionLayout::XYZ_RPY_G), 0).unwrap();
    let err = heatmaps(&reg, &t, &r, &a, &a, None, &path).unwrap_err();
    assert!(matches!(err, PlotError::Head { .. }), "{err}");
    assert!(!path.exists());

    let blocker = dir.path().join("file");
    std::fs::write(&blocker, b"x").unwrap();
    let bad_path = blocker.join("x.png");
    let err = heatmaps(&m, &t, &r, &a, &a, None, &bad_path).unwrap_err();
    assert!(
        matches!(err, PlotError::Canvas(CanvasError::Io { .. })),
        "{err}"
    );
    assert!(
        err.to_string()
            .starts_with(&format!("{}: ", bad_path.display())),
        "{err}"
    );
}

#[test]
fn heatmap_panels_are_max_projections_with_y_up() {
    use plotters::prelude::{ColorMap, ViridisRGB};
    let mut s = spec(HeadKind::Heatmap, ActionLayout::XYZ_G);
    s.trans_grid = Grid3::cube(Axis::padded(0.2, 1).unwrap(), [4, 4, 4]).unwrap();
    let m = Model::init(s.clone(), 0).unwrap();
    // One hot voxel at (ix, iy, iz) = (3, 0, 1).
    let mut t = vec![0.0; 64];
    t[s.trans_grid.ravel([3, 0, 1]).unwrap()] = 30.0;
    // Both markers at the grid's center (normalized 0), away from the cells checked below.
    let center = [0.1, -0.25, 1.0, 1.0];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.png");
    heatmaps(&m, &t, &[], &center, &center, None, &path).unwrap();
    let (w, _, rgb) = decode(&path);
    let px = |x: u32, y: u32| {
        let i = ((y * w + x) * 3) as usize;
        [rgb[i], rgb[i + 1], rgb[i + 2]]
    };
    let color = |v: f32| {
        let c = ViridisRGB.get_color_normalized(v, 0.0, 1.0);
        [c.0, c.1, c.2]
    };
    let (hot, cold) = (color(1.0), color(0.0));
    // Layout: panels 192 px square from (24, 48), 36 px apart; 4 cells of 48 px per axis, the
    // vertical axis pointing up.
    let cell =
        |panel: u32, a: u32, b: u32| px(24 + panel * 228 + a * 48 + 24, 48 + (3 - b) * 48 + 24);
    assert_eq!(cell(0, 3, 0), hot, "x-y panel at (x 3, y 0)");
    assert_eq!(cell(0, 0, 3), cold);
    assert_eq!(cell(0, 3, 3), cold);
    assert_eq!(cell(1, 3, 1), hot, "x-z panel at (x 3, z 1)");
    assert_eq!(cell(1, 3, 0), cold);
    assert_eq!(cell(2, 0, 1), hot, "y-z panel at (y 0, z 1)");
    assert_eq!(cell(2, 3, 1), cold);
}

#[test]
fn heatmaps_mark_the_kept_and_the_discarded_modes() {
    let s = spec(HeadKind::Heatmap, ActionLayout::XYZ_G);
    let m = Model::init(s.clone(), 0).unwrap();
    // Two bumps, the one at +0.5 in x stronger.
    let (a, b) = (
        bump(&s.trans_grid, [0.5, 0.0, 0.0]),
        bump(&s.trans_grid, [-0.5, 0.0, 0.0]),
    );
    let t: Vec<f32> = a.iter().zip(&b).map(|(x, y)| x.max(y - 1.0)).collect();
    let d: Decoder = "mode:64:0.3:1.0".parse().unwrap();
    let slot = SlotLogits {
        trans: &t,
        rot: &[],
        grip: &[0.0],
    };
    let mut top = Box::new(actionmap_core::TopK::<1024, 4096>::new());
    let decoded = s.decode_action(&d, slot, &mut top).unwrap();
    let marks = ModeMarks::of(&s, &d, slot, decoded.as_slice()).unwrap();
    let modes = marks.modes.trans.as_slice();
    assert!(modes.len() >= 2, "{modes:?}");
    assert_eq!(
        marks.trans, 0,
        "the decoded action is the strongest mode's point"
    );
    assert!(
        modes[0].point[0] > 0.3 && modes[1].point[0] < -0.3,
        "{modes:?}"
    );
    // The top-k decoder's average lies between them: the nearer mode is marked as kept.
    let avg = s
        .decode_action(&Decoder::default(), slot, &mut top)
        .unwrap();
    assert!(ModeMarks::of(&s, &Decoder::default(), slot, avg.as_slice()).is_ok());

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("modes.png");
    let truth = [0.5, 0.0, 0.0, -1.0];
    heatmaps(&m, &t, &[], &truth, decoded.as_slice(), Some(&marks), &path).unwrap();
    let (_, _, rgb) = decode(&path);
    let has = |c: [u8; 3]| rgb.chunks_exact(3).any(|p| p == c);
    assert!(has([40, 220, 90]), "the kept mode's green diamond");
    assert!(has([255, 170, 0]), "a discarded mode's orange outline");
    let (_, _, plain) = {
        let p = dir.path().join("plain.png");
        heatmaps(&m, &t, &[], &truth, decoded.as_slice(), None, &p).unwrap();
        decode(&p)
    };
    assert!(!plain.chunks_exact(3).any(|p| p == [40, 220, 90]));
}
