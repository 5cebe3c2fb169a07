//! The core's reference path, allocating: one observation's forward pass, then the chunk
//! decoded (slot by slot, or jointly by a chain decoder, without a previous chunk). It is what faster or batched paths (the server, the trainer's evaluation) are
//! checked against.
//!
//! ```
//! use actionmap_core::{Head, HeadSpec};
//! let spec = HeadSpec::example()?;
//! let params = vec![0.01f32; spec.param_count()?];
//! let head = Head::new(spec.clone(), &params)?;
//! let actions = actionmap_host::reference::actions(&head, &vec![0.5; spec.feature_len()], &spec.decoder)?;
//! assert_eq!(actions.len(), spec.chunk() * spec.layout.dim());
//! # Ok::<(), actionmap_core::Error>(())
//! ```

use actionmap_core::{Action, ChunkLogits, Decoder, Head, HeadKind, LogitsMut, TopK};

/// Actions `[T * D]` in robot units for one observation's `features` (`decoder` is ignored by a
/// regression head).
pub fn actions(
    head: &Head<'_>,
    features: &[f32],
    decoder: &Decoder,
) -> actionmap_core::Result<Vec<f32>> {
    let s = head.spec();
    let (t, dim) = (s.chunk(), s.layout.dim());
    let mut scratch = vec![0.0; s.scratch_len()];
    let mut out = Vec::with_capacity(t * dim);
    match s.kind {
        HeadKind::Heatmap => {
            let mut frame = vec![0.0; ChunkLogits::frame_len(s, t)];
            head.forward(
                features,
                &mut scratch,
                LogitsMut::split_frame(s, &mut frame, t)?,
            )?;
            let mut top = Box::new(TopK::<1024, 4096>::new());
            let mut actions = vec![Action::default(); t];
            let chunk = ChunkLogits::from_frame(s, &frame, t)?;
            for a in s.decode_chunk(decoder, &chunk, None, &mut top, &mut actions)? {
                out.extend_from_slice(a.as_slice());
            }
        }
        HeadKind::Regression => {
            let mut raw = vec![0.0; t * dim];
            head.forward_regression(features, &mut scratch, &mut raw)?;
            for row in raw.chunks_exact(dim) {
                out.extend_from_slice(s.decode_regression(row)?.as_slice());
            }
        }
    }
    Ok(out)
}
