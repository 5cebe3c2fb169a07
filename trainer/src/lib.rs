//! Learning for ActionMap: trains the heatmap head and the L1 regression baseline on exported
//! backbone features, evaluates them, and moves them to and from PyTorch.
//!
//! All grid, target, loss and decoder math comes from `actionmap-core`; the files it reads and
//! writes (features, weights, figures) from `actionmap-host`; faer does the matrix products and
//! rayon the parallel loops. The `trainer` command line is the `actionmap-cli` crate.
//!
//! | module | job |
//! |---|---|
//! | [`config`] | what `trainer fit` can be told, the presets |
//! | [`spec`] | the head spec for a data set: layout, exact q01 / q99, grids |
//! | [`split`] | episode-held-out validation, stratified data fractions |
//! | [`batch`] | batches gathered from the features file |
//! | [`model`], [`layers`], [`gemm`] | the forward and backward pass |
//! | [`bf16`] | the products of `--precision bf16`, with `avx512_bf16` where the CPU has it |
//! | [`grads`] | where the backward pass puts gradients: kept, or applied as they come |
//! | [`optim`] | AdamW and the schedules |
//! | [`train`], [`sampler`], [`checkpoint`] | the loop, its batch order, resumable bit for bit |
//! | [`stopping`], [`summary`] | the budget rule, the fit's summary (`--summary`) |
//! | [`eval`] | losses, per-axis errors, every decoder, predictions |
//! | [`torch`] | the PyTorch `state_dict`, both ways |
//! | [`plot`] | the loss curve and heatmap figures |
//! | [`threads`] | the products' split, and the pool of free cores that runs them |
//! | [`error`] | the one error type |

pub mod batch;
pub mod bf16;
pub mod checkpoint;
pub mod config;
pub mod error;
pub mod eval;
pub mod gemm;
pub mod grads;
pub mod interrupt;
pub mod layers;
pub mod model;
pub mod optim;
pub mod plot;
pub mod sampler;
pub mod spec;
pub mod split;
pub mod stopping;
pub mod summary;
pub mod threads;
pub mod torch;
pub mod train;

pub use config::{FitConfig, Preset};
pub use error::TrainError;
pub use train::{fit, CurvePoint, Fitted};
