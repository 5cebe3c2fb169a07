//! The host side of ActionMap: trains the heatmap head and the L1 regression baseline on
//! exported backbone features, evaluates them, and writes weights files `actionmap-core` loads.
//!
//! All grid, target, loss and decoder math comes from `actionmap-core`; faer does the matrix
//! products and rayon the parallel loops.

pub mod checkpoint;
pub mod data;
pub mod eval;
pub mod export;
pub mod gemm;
pub mod io;
pub mod layers;
pub mod model;
pub mod optim;
pub mod plot;
pub mod synthetic;
pub mod train;
