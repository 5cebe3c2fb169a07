//! Where the backward pass puts each tensor's gradient: into one buffer for all of them
//! ([`Keep`]: gradient checks, anything that reads the gradients), or straight into AdamW
//! ([`Apply`]: the training step). `Apply` updates a tensor as soon as its gradient is
//! complete, a tile of a large weight at a time, so the step never holds a full-size gradient
//! (at the published shape, 272 MB of the trainer's peak memory).
//!
//! The backward pass reads a tensor's parameters only before its own gradient is complete (a
//! Linear's input gradient is formed before its weight gradient), so updating in place during
//! the pass gives the same parameters as updating after it.
//!
//! ```
//! use actionmap_trainer::grads::{Grads, Keep};
//!
//! // The gradient of the sum of squares of the last two parameters.
//! let params = [1.0f32, 2.0, 3.0];
//! let mut grads = [0.0f32; 3];
//! let mut sink = Keep::new(&params, &mut grads);
//! let (p, g) = sink.open(1..3);
//! for (g, &p) in g.iter_mut().zip(&p[1..3]) {
//!     *g = 2.0 * p;
//! }
//! sink.close(1..3);
//! assert_eq!(grads, [0.0, 4.0, 6.0]);
//! ```

use std::ops::Range;

use crate::optim::{AdamW, Step};

/// Elements of a weight's gradient formed at once by [`Apply`]: 1 MiB of f32, 256 rows of the
/// published head's translation weight, so a tile is still in cache when AdamW reads it. At
/// that shape 1, 4 and 16 MiB tiles measured within 2 % of each other (0.575, 0.576 and
/// 0.567 s a step, medians of 4 alternated runs); the smallest keeps the peak lowest.
pub const TILE: usize = 1 << 18;

/// A destination for the gradients of the payload's parameters, one range at a time.
pub trait Grads {
    /// The parameters, as the backward pass reads them.
    fn params(&self) -> &[f32];
    /// The parameters, and a buffer for the gradient of the payload's elements `range`, which
    /// the caller overwrites in full before [`Grads::close`].
    fn open(&mut self, range: Range<usize>) -> (&[f32], &mut [f32]);
    /// The gradient of `range`, the range last opened, is complete.
    fn close(&mut self, range: Range<usize>);
    /// How many rows of an `[o, i]` weight's gradient to form at once.
    fn tile_rows(&self, o: usize, i: usize) -> usize;
}

/// Keeps every gradient, in the parameters' layout.
pub struct Keep<'a> {
    params: &'a [f32],
    grads: &'a mut [f32],
}

impl<'a> Keep<'a> {
    /// Gradients of `params` into `grads` (the same length), every element overwritten.
    pub fn new(params: &'a [f32], grads: &'a mut [f32]) -> Self {
        Keep { params, grads }
    }
}

impl Grads for Keep<'_> {
    fn params(&self) -> &[f32] {
        self.params
    }

    fn open(&mut self, range: Range<usize>) -> (&[f32], &mut [f32]) {
        (self.params, &mut self.grads[range])
    }

    fn close(&mut self, _: Range<usize>) {}

    fn tile_rows(&self, o: usize, _: usize) -> usize {
        o
    }
}

/// Applies each gradient to the parameters with AdamW as soon as it is complete.
pub struct Apply<'a> {
    params: &'a mut [f32],
    opt: &'a mut AdamW,
    step: Step,
    fixed: usize,
    scratch: &'a mut Vec<f32>,
}

impl<'a> Apply<'a> {
    /// One AdamW step at learning rate `lr` on `params`, whose first `fixed` elements are not
    /// trained (`opt` holds the moments of the rest); gradients are formed in `scratch`.
    pub fn new(
        params: &'a mut [f32],
        opt: &'a mut AdamW,
        lr: f32,
        fixed: usize,
        scratch: &'a mut Vec<f32>,
    ) -> Self {
        let step = opt.begin(lr);
        Apply {
            params,
            opt,
            step,
            fixed,
            scratch,
        }
    }
}

impl Grads for Apply<'_> {
    fn params(&self) -> &[f32] {
        self.params
    }

    fn open(&mut self, range: Range<usize>) -> (&[f32], &mut [f32]) {
        if self.scratch.len() < range.len() {
            self.scratch.resize(range.len(), 0.0);
        }
        (self.params, &mut self.scratch[..range.len()])
    }

    fn close(&mut self, range: Range<usize>) {
        // The fixed parameters (the input standardization) have no moments and are not trained.
        let Some(at) = range.start.checked_sub(self.fixed) else {
            return;
        };
        let n = range.len();
        self.opt
            .update(self.step, at, &mut self.params[range], &self.scratch[..n]);
    }

    fn tile_rows(&self, o: usize, i: usize) -> usize {
        (TILE / i.max(1)).clamp(1, o.max(1))
    }
}
