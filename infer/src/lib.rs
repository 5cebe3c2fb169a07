//! Host inference for ActionMap heads, shared by the policy server and `trainer predict` /
//! `eval`: the forward pass as matrix products over every slot of every observation at once
//! (faer), and each slot decoded with its confidence while its logits are in cache, on kernels
//! chosen for the CPU at run time (`actionmap_host::kernels`, which the simulator shares).
//!
//! | module | job |
//! |---|---|
//! | [`forward`] | the batched forward pass (`Workspace`: activations and logits, reused) |
//! | [`gemm`] | a Linear layer over many rows as one faer product |
//! | [`decode`] | every slot decoded in parallel, action and confidence in one go |
//! | [`engine`] | a head ready to serve: features of many observations to their inferences |
//!
//! The core's allocation-free [`actionmap_core::Head::forward`] stays the reference (what an
//! MCU runs); `infer/tests/` pins this crate to it: the same logits to 1e-5, the same actions,
//! and dispatched kernels bit-identical to the portable ones. No tokio here, and nothing of
//! this crate is in the firmware simulator's dependency graph.
//!
//! ```
//! use actionmap_core::HeadSpec;
//! use actionmap_infer::{Engine, Workspace};
//! let spec = HeadSpec::example()?;
//! let params = vec![0.01f32; spec.param_count()?];
//! let engine = Engine::new(spec.clone(), params, None)?;
//! let features = vec![0.5f32; 2 * spec.feature_len()];
//! let out = engine.infer(&features, 2, &mut Workspace::default())?;
//! assert_eq!(out.len(), 2);
//! assert_eq!(out[0].actions.len(), spec.chunk() * spec.layout.dim());
//! # Ok::<(), actionmap_core::Error>(())
//! ```

pub mod decode;
pub mod engine;
pub mod forward;
pub mod gemm;

pub use actionmap_host::kernels::Dispatch;
pub use engine::{Carried, Engine, Inference};
pub use forward::{forward, Workspace};
