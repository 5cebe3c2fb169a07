//! The host side of ActionMap shared by the trainer, the policy server and the controller's
//! simulator: one home per file format and per shared tool, over `actionmap-core`.
//!
//! | module | job |
//! |---|---|
//! | [`aligned`] | a file's bytes at 4-byte alignment, for the core's in-place parse |
//! | [`weights`] | the weights file: read (spec + parameters) and write, atomically |
//! | [`features`] | the features file (`Dataset`, memory-mapped and validated) and its errors |
//! | [`select`] | exact order statistics (the q01 / q99) of columns too large to hold, in two passes |
//! | [`reference`] | the core's reference path: forward pass and every slot decoded |
//! | [`tensors`] | plain safetensors outputs (predictions, logits) written and read back |
//! | [`synthetic`] | the generated reaching task and its expert, the tests' task with a right answer |
//! | [`atomic`] | atomic file writes |
//! | [`canvas`] | the PNG canvas and bitmap text of every figure |
//! | [`kernels`] | the core's full-grid kernels for this CPU (AVX-512, AVX2 or portable), chosen at run time |
//! | [`pipe`] | a closed output pipe ends a binary quietly, not with a panic |
//!
//! No training (faer, rayon) and no networking (tokio) here: the simulator links this crate
//! without either.

pub mod aligned;
pub mod atomic;
pub mod canvas;
pub mod features;
pub mod kernels;
pub mod pipe;
pub mod reference;
pub mod select;
pub mod synthetic;
pub mod tensors;
pub mod weights;

pub use aligned::AlignedBytes;
pub use features::{DataError, Dataset};
pub use weights::{Weights, WeightsError};
