//! Drawing primitives for the PNG figures of the trainer and the simulator: an in-memory RGB
//! canvas written atomically as PNG, and bitmap text in the `font8x8` font, so no system font
//! library is needed on a fresh machine.
//!
//! ```
//! use actionmap_host::canvas::{render, text, Align};
//! use plotters::style::BLACK;
//! let path = std::env::temp_dir().join(format!("actionmap-canvas-doc-{}.png", std::process::id()));
//! render(&path, (120, 40), |area| text(area, "ActionMap", (60, 16), 1, Align::Center, BLACK))?;
//! assert!(std::fs::read(&path)?.starts_with(b"\x89PNG"));
//! # std::fs::remove_file(&path)?;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::path::{Path, PathBuf};

use plotters::backend::RGBPixel;
use plotters::coord::Shift;
use plotters::prelude::*;

/// What can go wrong writing a figure.
#[derive(Debug, thiserror::Error)]
pub enum CanvasError {
    /// Writing the PNG (including creating its folder).
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Plotters failed to draw.
    #[error("{path}: drawing failed: {msg}")]
    Draw {
        /// The file.
        path: PathBuf,
        /// Plotters' message.
        msg: String,
    },
    /// The PNG encoder failed.
    #[error("{path}: PNG encoding failed: {msg}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// The encoder's message.
        msg: String,
    },
}

/// The drawing area of a figure.
pub type Area<'a> = DrawingArea<BitMapBackend<'a, RGBPixel>, Shift>;
/// What drawing into an [`Area`] returns.
pub type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Pixels per character cell of the font, before scaling.
const CELL: i32 = 8;

/// Draws a `(w, h)` RGB figure with `draw` and writes it as PNG at `path`.
pub fn render(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&Area<'_>) -> DrawResult,
) -> Result<(), CanvasError> {
    let draw_err = |e: &dyn std::fmt::Display| CanvasError::Draw {
        path: path.to_path_buf(),
        msg: e.to_string(),
    };
    let mut buf = vec![255u8; w as usize * h as usize * 3];
    {
        let backend = BitMapBackend::<RGBPixel>::with_buffer_and_format(&mut buf, (w, h))
            .map_err(|e| draw_err(&e))?;
        let root = backend.into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(&e))?;
        draw(&root).map_err(|e| draw_err(&e))?;
        root.present().map_err(|e| draw_err(&e))?;
    }
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()
            .and_then(|mut wr| wr.write_image_data(&buf))
            .map_err(|e| CanvasError::Encode {
                path: path.to_path_buf(),
                msg: e.to_string(),
            })?;
    }
    crate::atomic::write_atomic(path, &png_bytes).map_err(|source| CanvasError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Horizontal placement of a text relative to its x coordinate.
#[derive(Clone, Copy, Debug)]
pub enum Align {
    /// `x` is the left edge.
    Left,
    /// `x` is the center.
    Center,
    /// `x` is the right edge.
    Right,
}

/// Width in pixels of `s` at `scale`.
pub fn text_width(s: &str, scale: i32) -> i32 {
    s.chars().count() as i32 * CELL * scale
}

/// Draws `s` with its top at `y`, aligned on `x`, `scale` pixels per font pixel; characters
/// outside ASCII draw as `?`.
pub fn text(
    area: &Area<'_>,
    s: &str,
    (x, y): (i32, i32),
    scale: i32,
    align: Align,
    color: RGBColor,
) -> DrawResult {
    let x0 = match align {
        Align::Left => x,
        Align::Center => x - text_width(s, scale) / 2,
        Align::Right => x - text_width(s, scale),
    };
    let font = &font8x8::legacy::BASIC_LEGACY;
    let unknown = font.get(usize::from(b'?')).copied().unwrap_or_default();
    for (i, c) in s.chars().enumerate() {
        let glyph = font.get(c as usize).copied().unwrap_or(unknown);
        let gx = x0 + i as i32 * CELL * scale;
        // Rows top to bottom, bit 0 leftmost.
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..CELL {
                if bits & (1 << col) != 0 {
                    let (px, py) = (gx + col * scale, y + row as i32 * scale);
                    area.draw(&Rectangle::new(
                        [(px, py), (px + scale, py + scale)],
                        color.filled(),
                    ))?;
                }
            }
        }
    }
    Ok(())
}
