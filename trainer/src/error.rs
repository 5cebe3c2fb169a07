//! What can go wrong in training, evaluation and interop: one enum that keeps its sources, so a
//! message names the file, the tensor and the core's reason.

use std::path::PathBuf;

/// What went wrong in training, evaluation or interop.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The features file (or a logits file).
    #[error(transparent)]
    Data(#[from] actionmap_host::DataError),
    /// A weights file.
    #[error(transparent)]
    Weights(#[from] actionmap_host::WeightsError),
    /// The core refused something (a spec, an action, a logit).
    #[error(transparent)]
    Core(#[from] actionmap_core::Error),
    /// A PyTorch `state_dict`.
    #[error(transparent)]
    Torch(#[from] crate::torch::TorchError),
    /// A figure.
    #[error(transparent)]
    Plot(#[from] crate::plot::PlotError),
    /// Writing an output.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A configuration that cannot work with this data.
    #[error("{0}")]
    Config(String),
    /// SIGINT or SIGTERM stopped the fit after a whole step.
    #[error(
        "interrupted by {} after step {step} of {steps}: {}",
        crate::interrupt::name(*signal),
        match checkpoint {
            Some(p) => format!("checkpoint written to {}; run the same command with --resume to continue", p.display()),
            None => "no checkpoint path was given, so the progress is lost".to_owned(),
        }
    )]
    Interrupted {
        /// The signal's number.
        signal: i32,
        /// Steps done.
        step: usize,
        /// Steps asked for.
        steps: usize,
        /// Where the state went.
        checkpoint: Option<PathBuf>,
    },
}
