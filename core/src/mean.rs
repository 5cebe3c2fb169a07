//! Weighted means of bin centers: plain on linear axes, circular on periodic ones.
//!
//! Every decoder that averages bins ([`crate::Decoder`]'s soft and mean decoders, a mode's point in
//! [`crate::mode`]) accumulates into a [`WeightedMean`]. On a linear axis it averages bin indices
//! (not centers: `w * center` overflows on axes with bounds near `f32::MAX`); on a periodic axis
//! it sums weighted sines and cosines and takes their `atan2`.

use crate::grid::Grid3;

/// Weighted sums per axis over the bins of one grid.
#[derive(Debug, Clone, Copy)]
pub struct WeightedMean<'g> {
    grid: &'g Grid3,
    lin: [f32; 3],
    sin: [f32; 3],
    cos: [f32; 3],
    total: f32,
}

impl<'g> WeightedMean<'g> {
    /// No weight yet.
    pub fn new(grid: &'g Grid3) -> Self {
        WeightedMean {
            grid,
            lin: [0.0; 3],
            sin: [0.0; 3],
            cos: [0.0; 3],
            total: 0.0,
        }
    }

    /// Adds weight `w` at the center of bin `i` of axis `a` (not counted in the total weight).
    pub fn add_axis(&mut self, a: usize, i: usize, w: f32) {
        if let (Some(axis), Some(lin), Some(s), Some(c)) = (
            self.grid.axes().get(a),
            self.lin.get_mut(a),
            self.sin.get_mut(a),
            self.cos.get_mut(a),
        ) {
            if axis.is_periodic() {
                let theta = axis.angle(axis.center(i));
                *s += w * libm::sinf(theta);
                *c += w * libm::cosf(theta);
            } else {
                *lin += w * i as f32;
            }
        }
    }

    /// Adds weight `w` at the center of flat voxel `flat`.
    pub fn add_voxel(&mut self, flat: usize, w: f32) {
        if let Some(i) = self.grid.unravel(flat) {
            for (a, &ia) in i.iter().enumerate() {
                self.add_axis(a, ia, w);
            }
            self.total += w;
        }
    }

    /// Sets the total weight (for sums made axis by axis with [`WeightedMean::add_axis`]).
    pub fn set_total(&mut self, total: f32) {
        self.total = total;
    }

    /// The total weight added.
    pub fn total(&self) -> f32 {
        self.total
    }

    /// The mean point; a linear axis without weight gives its first center.
    pub fn finish(&self) -> [f32; 3] {
        let mut out = [0.0; 3];
        for (a, (o, axis)) in out.iter_mut().zip(self.grid.axes()).enumerate() {
            let (lin, s, c) = (self.lin.get(a), self.sin.get(a), self.cos.get(a));
            *o = match (lin, s, c) {
                (_, Some(&s), Some(&c)) if axis.is_periodic() => {
                    axis.from_angle(libm::atan2f(s, c))
                }
                (Some(&l), _, _) if self.total > 0.0 => {
                    axis.clamp(axis.lo() + axis.step() * (l / self.total))
                }
                _ => axis.center(0),
            };
        }
        out
    }
}
