//! The PNG figures: the trajectory (setpoint and plant per axis, gripper) and the latency
//! histograms, drawn with the host crate's canvas (bitmap text, atomic PNG writes).

use std::path::Path;

use actionmap_host::canvas::{render, text, Align, Area, DrawResult};
use plotters::prelude::*;

use crate::report::{Bucket, Report};

/// A named, colored line of `(seconds, value)` points.
type Series<'n> = (&'n str, RGBColor, Vec<(f64, f64)>);

const TEXT: RGBColor = RGBColor(30, 30, 30);
const AXIS_COLORS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
];

/// A panel: frame, title, y range labels, and the series (x in seconds).
fn panel(area: &Area<'_>, title: &str, x_range: (f64, f64), series: &[Series<'_>]) -> DrawResult {
    let (w, h) = area.dim_in_pixel();
    let (w, h) = (w as i32, h as i32);
    let (l, r, t, b) = (70, 150, 24, 24);
    let ys = series.iter().flat_map(|s| s.2.iter().map(|p| p.1));
    let (lo, hi) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| {
        (a.min(y), b.max(y))
    });
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo, hi)
    } else {
        (lo.min(0.0) - 1.0, hi.max(0.0) + 1.0)
    };
    let pad = 0.05 * (hi - lo);
    let (lo, hi) = (lo - pad, hi + pad);
    let px = |x: f64| {
        l + ((x - x_range.0) / (x_range.1 - x_range.0).max(1e-9) * f64::from(w - l - r)) as i32
    };
    let py = |y: f64| t + ((hi - y) / (hi - lo) * f64::from(h - t - b)) as i32;
    area.draw(&Rectangle::new(
        [(l, t), (w - r, h - b)],
        TEXT.stroke_width(1),
    ))?;
    text(area, title, (l, 6), 2, Align::Left, TEXT)?;
    text(area, &format!("{hi:.3}"), (4, t), 1, Align::Left, TEXT)?;
    text(
        area,
        &format!("{lo:.3}"),
        (4, h - b - 8),
        1,
        Align::Left,
        TEXT,
    )?;
    text(
        area,
        &format!("{:.1} s", x_range.0),
        (l, h - b + 6),
        1,
        Align::Left,
        TEXT,
    )?;
    text(
        area,
        &format!("{:.1} s", x_range.1),
        (w - r - 48, h - b + 6),
        1,
        Align::Left,
        TEXT,
    )?;
    for (i, (name, color, pts)) in series.iter().enumerate() {
        area.draw(&PathElement::new(
            pts.iter().map(|&(x, y)| (px(x), py(y))).collect::<Vec<_>>(),
            color.stroke_width(2),
        ))?;
        let ly = t + 8 + 16 * i as i32;
        area.draw(&Rectangle::new(
            [(w - r + 8, ly + 2), (w - r + 24, ly + 5)],
            color.filled(),
        ))?;
        text(area, name, (w - r + 28, ly), 1, Align::Left, TEXT)?;
    }
    Ok(())
}

/// Writes the trajectory figure: x, y, z (setpoint solid, plant light) and the gripper.
pub fn trajectory(report: &Report, tick_hz: f64, path: &Path) -> DrawResult {
    let tr = &report.trajectory;
    let x_range = (
        tr.first().map_or(0.0, |s| s.tick as f64 / tick_hz),
        tr.last().map_or(1.0, |s| s.tick as f64 / tick_hz),
    );
    Ok(render(path, (1100, 900), |root| {
        let panels = root.split_evenly((4, 1));
        for (a, area) in panels.iter().take(3).enumerate() {
            let light = AXIS_COLORS[a].mix(0.45);
            let light = RGBColor(
                (255.0 - (255.0 - f64::from(AXIS_COLORS[a].0)) * light.3) as u8,
                (255.0 - (255.0 - f64::from(AXIS_COLORS[a].1)) * light.3) as u8,
                (255.0 - (255.0 - f64::from(AXIS_COLORS[a].2)) * light.3) as u8,
            );
            let name = ["x", "y", "z"][a];
            panel(
                area,
                &format!("{name}: setpoint and plant"),
                x_range,
                &[
                    (
                        "plant",
                        light,
                        tr.iter()
                            .map(|s| (s.tick as f64 / tick_hz, f64::from(s.plant[a])))
                            .collect(),
                    ),
                    (
                        "setpoint",
                        AXIS_COLORS[a],
                        tr.iter()
                            .map(|s| (s.tick as f64 / tick_hz, f64::from(s.setpoint[a])))
                            .collect(),
                    ),
                ],
            )?;
        }
        if let Some(area) = panels.get(3) {
            panel(
                area,
                "gripper: command and plant",
                x_range,
                &[
                    (
                        "command",
                        RGBColor(120, 60, 160),
                        tr.iter()
                            .map(|s| (s.tick as f64 / tick_hz, f64::from(s.gripper)))
                            .collect(),
                    ),
                    (
                        "plant",
                        RGBColor(255, 127, 14),
                        tr.iter()
                            .map(|s| (s.tick as f64 / tick_hz, f64::from(s.plant_gripper)))
                            .collect(),
                    ),
                ],
            )?;
        }
        Ok(())
    })?)
}

fn bars(area: &Area<'_>, title: &str, buckets: &[Bucket], color: RGBColor) -> DrawResult {
    let (w, h) = area.dim_in_pixel();
    let (w, h) = (w as i32, h as i32);
    let (l, r, t, b) = (20, 20, 30, 40);
    text(area, title, (l, 6), 2, Align::Left, TEXT)?;
    let max = buckets.iter().map(|b| b.count).max().unwrap_or(1).max(1) as f64;
    let n = buckets.len() as i32;
    let bw = (w - l - r) / n.max(1);
    for (i, bk) in buckets.iter().enumerate() {
        let x0 = l + i as i32 * bw;
        // Log height so a handful of outliers stays visible next to a million typical ticks.
        let frac = if bk.count == 0 {
            0.0
        } else {
            (1.0 + bk.count as f64).ln() / (1.0 + max).ln()
        };
        let top = h - b - (frac * f64::from(h - t - b - 12)) as i32;
        area.draw(&Rectangle::new(
            [(x0 + 2, top), (x0 + bw - 2, h - b)],
            color.filled(),
        ))?;
        text(
            area,
            &bk.count.to_string(),
            (x0 + 2, top - 10),
            1,
            Align::Left,
            TEXT,
        )?;
        text(
            area,
            &format!("{}", bk.lo_us),
            (x0 + 2, h - b + 6),
            1,
            Align::Left,
            TEXT,
        )?;
    }
    text(
        area,
        "us (bucket lower edge), log count",
        (l, h - 16),
        1,
        Align::Left,
        TEXT,
    )?;
    Ok(())
}

/// Writes the latency figure: per-tick compute time and (real time) wake-up lateness.
pub fn latency(report: &Report, path: &Path) -> DrawResult {
    Ok(render(path, (1100, 700), |root| {
        let panels = root.split_evenly((2, 1));
        let t = &report.tick_us;
        if let Some(a) = panels.first() {
            let title = format!(
                "tick compute: p50 {:.2} p99 {:.2} max {:.1} us",
                t.p50, t.p99, t.max
            );
            bars(a, &title, &report.tick_histogram, AXIS_COLORS[0])?;
        }
        if let (Some(a), Some(h), Some(j)) = (
            panels.get(1),
            &report.jitter_histogram,
            &report.wake_late_us,
        ) {
            let title = format!(
                "wake-up lateness: p50 {:.1} p99 {:.1} max {:.0} us, {} misses",
                j.p50, j.p99, j.max, report.deadline_misses
            );
            bars(a, &title, h, AXIS_COLORS[2])?;
        } else if let Some(a) = panels.get(1) {
            text(
                a,
                "mock clock: no wake-up jitter",
                (20, 20),
                2,
                Align::Left,
                TEXT,
            )?;
        }
        Ok(())
    })?)
}
