//! PNG figures: the loss curve of a fit and the paper's per-slot heatmap figure.
//!
//! Plotters draws into the host crate's canvas ([`actionmap_host::canvas`]: an in-memory RGB
//! buffer encoded as PNG and written atomically, bitmap text), shared with the firmware
//! simulator's figures.

use std::path::{Path, PathBuf};

use actionmap_core::mode::distance2;
use actionmap_core::spec::HeadKind;
use actionmap_core::{ChainParams, Decoder, Grid3, HeadSpec, Modes, SlotLogits, SlotModes, TopK};
use actionmap_host::canvas::{render, text, text_width, Align, Area, CanvasError, DrawResult};
use plotters::prelude::*;

use crate::model::Model;
use crate::train::CurvePoint;

/// Size in pixels `(width, height)` of [`loss_curve`]'s PNG.
pub const LOSS_CURVE_SIZE: (u32, u32) = (900, 560);

/// What can go wrong drawing a figure.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Drawing, encoding or writing the PNG.
    #[error(transparent)]
    Canvas(#[from] CanvasError),
    /// No finite value to plot.
    #[error("{path}: nothing to plot: {what}")]
    Empty {
        /// The file.
        path: PathBuf,
        /// What is empty.
        what: &'static str,
    },
    /// An input of the wrong length.
    #[error("{path}: {what} has {found} values, expected {expected}")]
    Length {
        /// The file.
        path: PathBuf,
        /// Which input.
        what: &'static str,
        /// Length under the head's spec.
        expected: usize,
        /// Length given.
        found: usize,
    },
    /// A NaN or infinity in an input.
    #[error("{path}: {what} has a non-finite value {value} at index {index}")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// Which input.
        what: &'static str,
        /// Flat index.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A figure that does not apply to this head (heatmaps of a regression head).
    #[error("{path}: {msg}")]
    Head {
        /// The file.
        path: PathBuf,
        /// What does not apply.
        msg: String,
    },
    /// The core refused an action.
    #[error("{path}: {source}")]
    Core {
        /// The file.
        path: PathBuf,
        /// The core's error.
        source: actionmap_core::Error,
    },
}

const GRID_GRAY: RGBColor = RGBColor(225, 225, 225);
const TEXT: RGBColor = RGBColor(30, 30, 30);
const TRAIN_RAW: RGBColor = RGBColor(160, 196, 228);
const TRAIN: RGBColor = RGBColor(31, 119, 180);
const VAL: RGBColor = RGBColor(255, 127, 14);
const DECODED: RGBColor = RGBColor(255, 40, 40);
const CHOSEN: RGBColor = RGBColor(40, 220, 90);
const DISCARDED: RGBColor = RGBColor(255, 170, 0);

// Filled rectangles cover `[x0, x1) x [y0, y1)`; outlines include both corners.

/// A short label for an axis value: up to 3 significant digits, exponent form when tiny or huge.
fn fmt_num(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        return "0".into();
    }
    if !(1e-3..1e5).contains(&a) {
        return format!("{v:.0e}");
    }
    let decimals = (2 - a.log10().floor() as i32).clamp(0, 6) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

// ---------------------------------------------------------------------------------------------
// Loss curve.

/// About `target` round ticks covering `[lo, hi]` (steps of 1, 2 or 5 times a power of ten).
fn linear_ticks(lo: f64, hi: f64, target: usize, integer: bool) -> Vec<f64> {
    let span = hi - lo;
    if !(span.is_finite() && span > 0.0) {
        return vec![lo];
    }
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let mut step = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * mag)
        .find(|&s| s >= raw)
        .unwrap_or(10.0 * mag);
    if integer {
        step = step.max(1.0).round();
    }
    let first = (lo / step).ceil() as i64;
    let last = (hi / step).floor() as i64;
    (first..=last).map(|k| k as f64 * step).collect()
}

/// Ticks of a log axis over `[lo, hi]` (`0 < lo < hi`): decades, else 1-2-5, else 1..9, else
/// linear ones.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let (k0, k1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
    for mults in [
        &[1.0][..],
        &[1.0, 2.0, 5.0],
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
    ] {
        let ticks: Vec<f64> = (k0..=k1)
            .flat_map(|k| mults.iter().map(move |m| m * 10f64.powi(k)))
            .filter(|&v| v >= lo * (1.0 - 1e-9) && v <= hi * (1.0 + 1e-9))
            .collect();
        if ticks.len() >= 3 {
            return ticks;
        }
    }
    linear_ticks(lo, hi, 5, false)
}

/// Centered moving average of `v` over `2 * half + 1` points (truncated at the ends).
fn smooth(v: &[(f64, f64)], half: usize) -> Vec<(f64, f64)> {
    let mut prefix = vec![0.0; v.len() + 1];
    for (i, &(_, y)) in v.iter().enumerate() {
        prefix[i + 1] = prefix[i] + y;
    }
    (0..v.len())
        .map(|i| {
            let (a, b) = (i.saturating_sub(half), (i + half + 1).min(v.len()));
            (v[i].0, (prefix[b] - prefix[a]) / (b - a) as f64)
        })
        .collect()
}

/// Plots training loss per step (light, with a moving average over long runs) and validation
/// loss at its steps, on a log axis when every value is positive. Non-finite losses (a diverged
/// step) are left out. The PNG is [`LOSS_CURVE_SIZE`].
pub fn loss_curve(curve: &[CurvePoint], path: &Path, title: &str) -> Result<(), PlotError> {
    let train: Vec<(f64, f64)> = curve
        .iter()
        .filter(|p| p.train.is_finite())
        .map(|p| (p.step as f64, p.train))
        .collect();
    let val: Vec<(f64, f64)> = curve
        .iter()
        .filter_map(|p| p.val.filter(|v| v.is_finite()).map(|v| (p.step as f64, v)))
        .collect();
    let all = || train.iter().chain(&val);
    if all().next().is_none() {
        return Err(PlotError::Empty {
            path: path.to_path_buf(),
            what: "no finite loss in the curve",
        });
    }
    let (mut x0, mut x1) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
        (a.min(p.0), b.max(p.0))
    });
    let (ymin, ymax) = all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
        (a.min(p.1), b.max(p.1))
    });
    if x1 <= x0 {
        (x0, x1) = (x0 - 1.0, x1 + 1.0);
    }
    let log = ymin > 0.0;
    let (y0, y1) = if log {
        let (lo, hi) = (ymin.ln(), ymax.ln());
        let pad = ((hi - lo) * 0.05).max(0.05);
        ((lo - pad).exp(), (hi + pad).exp())
    } else {
        let pad = ((ymax - ymin) * 0.05).max(ymax.abs().max(1.0) * 0.05);
        (ymin - pad, ymax + pad)
    };
    let smoothed = (train.len() > 100).then(|| smooth(&train, train.len() / 100));

    let (w, h) = LOSS_CURVE_SIZE;
    let (left, right, top, bottom) = (96i32, w as i32 - 24, 52i32, h as i32 - 60);
    let fy = |v: f64| if log { v.ln() } else { v };
    let px = move |x: f64| left + ((x - x0) / (x1 - x0) * f64::from(right - left)).round() as i32;
    let py = move |y: f64| {
        bottom - ((fy(y) - fy(y0)) / (fy(y1) - fy(y0)) * f64::from(bottom - top)).round() as i32
    };
    let xt = linear_ticks(x0, x1, 8, true);
    let yt = if log {
        log_ticks(y0, y1)
    } else {
        linear_ticks(y0, y1, 6, false)
    };

    Ok(render(path, (w, h), |area| {
        for &x in &xt {
            area.draw(&PathElement::new(
                vec![(px(x), top), (px(x), bottom)],
                GRID_GRAY,
            ))?;
            text(
                area,
                &fmt_num(x),
                (px(x), bottom + 8),
                2,
                Align::Center,
                TEXT,
            )?;
        }
        for &y in &yt {
            area.draw(&PathElement::new(
                vec![(left, py(y)), (right, py(y))],
                GRID_GRAY,
            ))?;
            text(
                area,
                &fmt_num(y),
                (left - 8, py(y) - 7),
                2,
                Align::Right,
                TEXT,
            )?;
        }
        area.draw(&Rectangle::new(
            [(left, top), (right, bottom)],
            BLACK.stroke_width(1),
        ))?;
        text(area, title, (w as i32 / 2, 12), 2, Align::Center, TEXT)?;
        text(
            area,
            "STEP",
            ((left + right) / 2, h as i32 - 26),
            2,
            Align::Center,
            TEXT,
        )?;
        let ylabel = if log { "LOSS (LOG)" } else { "LOSS" };
        text(area, ylabel, (8, top - 22), 2, Align::Left, TEXT)?;

        let to_px = |v: &[(f64, f64)]| v.iter().map(|&(x, y)| (px(x), py(y))).collect::<Vec<_>>();
        let mut legend: Vec<(&str, ShapeStyle, bool)> = Vec::new();
        match &smoothed {
            Some(s) => {
                area.draw(&PathElement::new(to_px(&train), TRAIN_RAW.stroke_width(1)))?;
                area.draw(&PathElement::new(to_px(s), TRAIN.stroke_width(2)))?;
                legend.push(("TRAIN", TRAIN_RAW.stroke_width(2), false));
                legend.push(("TRAIN (MOVING MEAN)", TRAIN.stroke_width(2), false));
            }
            None if !train.is_empty() => {
                area.draw(&PathElement::new(to_px(&train), TRAIN.stroke_width(2)))?;
                legend.push(("TRAIN", TRAIN.stroke_width(2), false));
            }
            None => {}
        }
        if !val.is_empty() {
            let pts = to_px(&val);
            area.draw(&PathElement::new(pts.clone(), VAL.stroke_width(2)))?;
            for p in pts {
                area.draw(&Circle::new(p, 4, VAL.filled()))?;
            }
            legend.push(("VALIDATION", VAL.stroke_width(2), true));
        }
        let lw = legend
            .iter()
            .map(|(s, ..)| text_width(s, 2))
            .max()
            .unwrap_or(0)
            + 56;
        let (lx, ly) = (right - lw - 10, top + 10);
        area.draw(&Rectangle::new(
            [(lx, ly), (lx + lw, ly + 10 + 24 * legend.len() as i32)],
            WHITE.filled(),
        ))?;
        area.draw(&Rectangle::new(
            [(lx, ly), (lx + lw, ly + 10 + 24 * legend.len() as i32)],
            GRID_GRAY.stroke_width(1),
        ))?;
        for (i, (label, style, marker)) in legend.iter().enumerate() {
            let y = ly + 17 + 24 * i as i32;
            area.draw(&PathElement::new(vec![(lx + 8, y), (lx + 40, y)], *style))?;
            if *marker {
                area.draw(&Circle::new((lx + 24, y), 4, style.color.filled()))?;
            }
            text(area, label, (lx + 48, y - 7), 2, Align::Left, TEXT)?;
        }
        Ok(())
    })?)
}

// ---------------------------------------------------------------------------------------------
// Heatmap figure.

const PANEL: i32 = 192;
const GAP: i32 = 36;
const MARGIN: i32 = 24;
const TITLE_H: i32 = 24;
const AXIS_H: i32 = 24;
const ROW_GAP: i32 = 8;
const LEGEND_H: i32 = 28;
const BAR_GAP: i32 = 16;
const BAR_W: i32 = 14;
const BAR_LABEL_W: i32 = 84;

/// Size in pixels `(width, height)` of [`heatmaps`]'s PNG for a head: one row of three panels
/// for translation, a second for rotation when the head has it.
pub fn heatmaps_size(spec: &HeadSpec) -> (u32, u32) {
    let rows = if spec.rot_grid.is_some() { 2 } else { 1 };
    let w = 2 * MARGIN + 3 * PANEL + 2 * GAP + BAR_GAP + BAR_W + 8 + BAR_LABEL_W;
    let h = 2 * MARGIN + rows * (TITLE_H + PANEL + AXIS_H) + (rows - 1) * ROW_GAP + LEGEND_H;
    (w as u32, h as u32)
}

/// Softmax of finite logits.
fn softmax(logits: &[f32]) -> Vec<f32> {
    let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f32> = logits.iter().map(|&z| (z - m).exp()).collect();
    let s: f32 = e.iter().sum();
    e.into_iter().map(|v| v / s).collect()
}

/// Max-projection of a row-major `[n0, n1, n2]` volume onto axes `(a, b)` (`a < b`), indexed
/// `ia * nb + ib`.
fn project(p: &[f32], shape: [usize; 3], (a, b): (usize, usize)) -> Vec<f32> {
    let mut out = vec![0.0f32; shape[a] * shape[b]];
    for (flat, &v) in p.iter().enumerate() {
        let i = [
            flat / (shape[1] * shape[2]),
            (flat / shape[2]) % shape[1],
            flat % shape[2],
        ];
        let o = &mut out[i[a] * shape[b] + i[b]];
        *o = o.max(v);
    }
    out
}

/// Position in `[0, 1]` of normalized value `u` along a grid axis whose bins span the panel.
fn frac(grid: &Grid3, axis: usize, u: f32) -> f64 {
    let ax = grid.axes()[axis];
    let (n, step) = (ax.len() as f64, f64::from(ax.step()));
    if step == 0.0 {
        return 0.5;
    }
    ((f64::from(u) - f64::from(ax.lo()) + step / 2.0) / (n * step)).clamp(0.0, 1.0)
}

/// One branch's heatmap: probabilities, grid, marker coordinates (normalized units) and axis
/// letters.
struct Branch<'a> {
    name: &'a str,
    letters: [&'a str; 3],
    grid: Grid3,
    p: Vec<f32>,
    truth: [f32; 3],
    decoded: [f32; 3],
    /// The branch's modes (normalized points) and whether each is the one chosen.
    modes: Vec<([f32; 3], bool)>,
}

/// The modes of one slot to mark on [`heatmaps`]'s figure, and the one chosen per branch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModeMarks {
    /// The slot's modes ([`HeadSpec::slot_modes`]).
    pub modes: SlotModes,
    /// Index of the chosen translation mode.
    pub trans: usize,
    /// Index of the chosen rotation mode.
    pub rot: usize,
}

impl ModeMarks {
    /// The modes of `slot` under `decoder`'s mode search (`mode:64:0.3:1.0`'s for a decoder
    /// without one), the chosen one per branch being the mode nearest the decoded action
    /// (robot units; for the mode-seeking and chain decoders it is that mode's point).
    pub fn of(
        spec: &HeadSpec,
        decoder: &Decoder,
        slot: SlotLogits<'_>,
        decoded: &[f32],
    ) -> actionmap_core::Result<ModeMarks> {
        let params = decoder
            .mode_params()
            .unwrap_or(ChainParams::default().modes);
        let mut top = Box::new(TopK::<1024, 4096>::new());
        let modes = spec.slot_modes(&params, slot, &mut top)?;
        let anchor = spec.anchor(decoded)?;
        let nearest = |g: &Grid3, m: &Modes, p: [f32; 3]| {
            let d = |i: usize| {
                m.as_slice()
                    .get(i)
                    .map_or(f32::INFINITY, |m| distance2(g, m.point, p))
            };
            (0..m.as_slice().len()).fold(0, |best, i| if d(i) < d(best) { i } else { best })
        };
        let rot = match (&spec.rot_grid, &modes.rot, anchor.rot) {
            (Some(g), Some(m), Some(p)) => nearest(g, m, p),
            _ => 0,
        };
        Ok(ModeMarks {
            trans: nearest(&spec.trans_grid, &modes.trans, anchor.trans),
            rot,
            modes,
        })
    }
}

fn marks(modes: Option<&Modes>, chosen: usize) -> Vec<([f32; 3], bool)> {
    modes.map_or_else(Vec::new, |m| {
        m.as_slice()
            .iter()
            .enumerate()
            .map(|(i, m)| (m.point, i == chosen))
            .collect()
    })
}

fn draw_row(area: &Area<'_>, b: &Branch<'_>, y0: i32) -> DrawResult {
    let cmap = ViridisRGB;
    let shape = b.grid.shape();
    let pmax =
        b.p.iter()
            .copied()
            .fold(0.0f32, f32::max)
            .max(f32::MIN_POSITIVE);
    for (k, (ha, va)) in [(0usize, 1usize), (0, 2), (1, 2)].into_iter().enumerate() {
        let x0 = MARGIN + k as i32 * (PANEL + GAP);
        let top = y0 + TITLE_H;
        let title = format!("{} {}-{}", b.name, b.letters[ha], b.letters[va]);
        text(
            area,
            &title,
            (x0 + PANEL / 2, y0 + 2),
            2,
            Align::Center,
            TEXT,
        )?;
        let proj = project(&b.p, shape, (ha, va));
        let (na, nb) = (shape[ha] as i32, shape[va] as i32);
        for ia in 0..na {
            for ib in 0..nb {
                let v = proj[(ia * nb + ib) as usize];
                let color = cmap.get_color_normalized(v, 0.0, pmax);
                let (cx0, cx1) = (x0 + ia * PANEL / na, x0 + (ia + 1) * PANEL / na);
                let (cy0, cy1) = (
                    top + (nb - 1 - ib) * PANEL / nb,
                    top + (nb - ib) * PANEL / nb,
                );
                area.draw(&Rectangle::new([(cx0, cy0), (cx1, cy1)], color.filled()))?;
            }
        }
        area.draw(&Rectangle::new(
            [(x0 - 1, top - 1), (x0 + PANEL, top + PANEL)],
            BLACK.stroke_width(1),
        ))?;
        text(
            area,
            b.letters[ha],
            (x0 + PANEL / 2, top + PANEL + 6),
            2,
            Align::Center,
            TEXT,
        )?;
        text(
            area,
            b.letters[va],
            (x0 - 6, top + PANEL / 2 - 7),
            2,
            Align::Right,
            TEXT,
        )?;
        let at = |u: [f32; 3]| {
            let fx = frac(&b.grid, ha, u[ha]);
            let fy = frac(&b.grid, va, u[va]);
            (
                x0 + (fx * f64::from(PANEL)).round() as i32,
                top + ((1.0 - fy) * f64::from(PANEL)).round() as i32,
            )
        };
        // Discarded modes first, so the chosen one and the decoded cross stay on top.
        for &(p, chosen) in b
            .modes
            .iter()
            .filter(|m| !m.1)
            .chain(b.modes.iter().filter(|m| m.1))
        {
            mode_marker(area, at(p), chosen)?;
        }
        truth_marker(area, at(b.truth))?;
        decoded_marker(area, at(b.decoded))?;
    }
    // Colorbar: 0 at the bottom, the branch's peak probability at the top.
    let bx = MARGIN + 3 * PANEL + 2 * GAP + BAR_GAP;
    let top = y0 + TITLE_H;
    for j in 0..PANEL {
        let v = (PANEL - 1 - j) as f32 / (PANEL - 1) as f32;
        let color = cmap.get_color_normalized(v, 0.0, 1.0);
        area.draw(&Rectangle::new(
            [(bx, top + j), (bx + BAR_W, top + j + 1)],
            color.filled(),
        ))?;
    }
    area.draw(&Rectangle::new(
        [(bx - 1, top - 1), (bx + BAR_W, top + PANEL)],
        BLACK.stroke_width(1),
    ))?;
    text(area, "P", (bx + BAR_W / 2, y0 + 2), 2, Align::Center, TEXT)?;
    text(
        area,
        &fmt_num(f64::from(pmax)),
        (bx + BAR_W + 6, top),
        2,
        Align::Left,
        TEXT,
    )?;
    text(
        area,
        "0",
        (bx + BAR_W + 6, top + PANEL - 14),
        2,
        Align::Left,
        TEXT,
    )?;
    Ok(())
}

fn truth_marker(area: &Area<'_>, c: (i32, i32)) -> DrawResult {
    area.draw(&Circle::new(c, 8, BLACK.stroke_width(4)))?;
    area.draw(&Circle::new(c, 8, WHITE.stroke_width(2)))?;
    Ok(())
}

/// A diamond: filled green for the chosen mode, an orange outline for a discarded one.
fn mode_marker(area: &Area<'_>, (x, y): (i32, i32), chosen: bool) -> DrawResult {
    let r = 7;
    let pts = vec![(x, y - r), (x + r, y), (x, y + r), (x - r, y), (x, y - r)];
    if chosen {
        area.draw(&Polygon::new(pts.clone(), CHOSEN.filled()))?;
        area.draw(&PathElement::new(pts, BLACK.stroke_width(1)))?;
    } else {
        area.draw(&PathElement::new(pts.clone(), BLACK.stroke_width(4)))?;
        area.draw(&PathElement::new(pts, DISCARDED.stroke_width(2)))?;
    }
    Ok(())
}

fn decoded_marker(area: &Area<'_>, (x, y): (i32, i32)) -> DrawResult {
    let r = 6;
    for style in [BLACK.stroke_width(4), DECODED.stroke_width(2)] {
        area.draw(&PathElement::new(
            vec![(x - r, y - r), (x + r, y + r)],
            style,
        ))?;
        area.draw(&PathElement::new(
            vec![(x - r, y + r), (x + r, y - r)],
            style,
        ))?;
    }
    Ok(())
}

fn check_input(
    path: &Path,
    what: &'static str,
    v: &[f32],
    expected: usize,
) -> Result<(), PlotError> {
    if v.len() != expected {
        return Err(PlotError::Length {
            path: path.to_path_buf(),
            what,
            expected,
            found: v.len(),
        });
    }
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(PlotError::NonFinite {
            path: path.to_path_buf(),
            what,
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}

/// The paper's figure for one chunk slot of a heatmap head: the translation softmax
/// max-projected onto its x-y, x-z and y-z planes and, when the head has rotation, the rotation
/// softmax's three projections below, each with the ground-truth action (white circle) and the
/// decoded action (red cross) marked, on a viridis scale from 0 to the branch's peak
/// probability.
///
/// `trans_logits` has `spec.trans_bins()` values and `rot_logits` `spec.rot_bins()` (ignored
/// when the head has no rotation); `truth` and `decoded` are full action vectors in robot units
/// (`spec.layout.dim()` values, the gripper ignored), placed on the grids with the spec's
/// q01/q99 normalization and clamped into them. With `modes`, every mode of the slot is marked
/// too: the chosen one (green diamond) and the discarded ones (orange outlines). The PNG is
/// [`heatmaps_size`].
pub fn heatmaps(
    model: &Model,
    trans_logits: &[f32],
    rot_logits: &[f32],
    truth: &[f32],
    decoded: &[f32],
    modes: Option<&ModeMarks>,
    path: &Path,
) -> Result<(), PlotError> {
    let spec = &model.spec;
    if spec.kind != HeadKind::Heatmap {
        return Err(PlotError::Head {
            path: path.to_path_buf(),
            msg: "a regression head has no heatmaps".into(),
        });
    }
    let dim = spec.layout.dim();
    check_input(path, "translation logits", trans_logits, spec.trans_bins())?;
    if spec.rot_grid.is_some() {
        check_input(path, "rotation logits", rot_logits, spec.rot_bins())?;
    }
    check_input(path, "ground-truth action", truth, dim)?;
    check_input(path, "decoded action", decoded, dim)?;
    let core_err = |source| PlotError::Core {
        path: path.to_path_buf(),
        source,
    };
    let (ut, ud) = (
        spec.normalize(truth).map_err(core_err)?,
        spec.normalize(decoded).map_err(core_err)?,
    );
    let pick = |u: &[f32], dims: [usize; 3]| dims.map(|d| u.get(d).copied().unwrap_or(0.0));
    let mut branches = vec![Branch {
        name: "TRANS",
        letters: ["X", "Y", "Z"],
        grid: spec.trans_grid,
        p: softmax(trans_logits),
        truth: pick(&ut, spec.layout.trans()),
        decoded: pick(&ud, spec.layout.trans()),
        modes: marks(modes.map(|m| &m.modes.trans), modes.map_or(0, |m| m.trans)),
    }];
    if let (Some(grid), Some(dims)) = (spec.rot_grid, spec.layout.rot()) {
        branches.push(Branch {
            name: "ROT",
            letters: ["R", "P", "Y"],
            grid,
            p: softmax(rot_logits),
            truth: pick(&ut, dims),
            decoded: pick(&ud, dims),
            modes: marks(
                modes.and_then(|m| m.modes.rot.as_ref()),
                modes.map_or(0, |m| m.rot),
            ),
        });
    }
    let size = heatmaps_size(spec);
    Ok(render(path, size, |area| {
        let mut y = MARGIN;
        for b in &branches {
            draw_row(area, b, y)?;
            y += TITLE_H + PANEL + AXIS_H + ROW_GAP;
        }
        let ly = size.1 as i32 - MARGIN - LEGEND_H / 2;
        truth_marker(area, (MARGIN + 12, ly))?;
        text(
            area,
            "GROUND TRUTH",
            (MARGIN + 32, ly - 7),
            2,
            Align::Left,
            TEXT,
        )?;
        let dx = MARGIN + 32 + text_width("GROUND TRUTH", 2) + 40;
        decoded_marker(area, (dx, ly))?;
        text(area, "DECODED", (dx + 16, ly - 7), 2, Align::Left, TEXT)?;
        if modes.is_some() {
            let cx = dx + 16 + text_width("DECODED", 2) + 32;
            mode_marker(area, (cx, ly), true)?;
            text(area, "MODE KEPT", (cx + 14, ly - 7), 2, Align::Left, TEXT)?;
            let ox = cx + 14 + text_width("MODE KEPT", 2) + 28;
            mode_marker(area, (ox, ly), false)?;
            text(area, "DISCARDED", (ox + 14, ly - 7), 2, Align::Left, TEXT)?;
        }
        Ok(())
    })?)
}
