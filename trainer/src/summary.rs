//! `--summary`: what a fit kept and why, every validation of the budget rule, the split's
//! episodes and the `--save-at` snapshots, as JSON (`trainer fit` and the Python DDP trainer
//! write the same document).

use std::path::{Path, PathBuf};

use actionmap_host::Dataset;
use serde::Serialize;

use crate::error::TrainError;
use crate::split::Split;
use crate::stopping::{Stopping, Validation};
use crate::train::Fitted;

/// The summary of one fit.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Steps trained.
    pub steps: usize,
    /// The step whose weights were kept.
    pub kept_step: usize,
    /// Why those weights.
    pub reason: String,
    /// Whether the budget rule stopped the run.
    pub stopped_early: bool,
    /// The best validation, if any.
    pub best: Option<Validation>,
    /// Every validation the rule saw, in order.
    pub validations: Vec<Validation>,
    /// The training samples' episode ids, sorted, without repeats.
    pub train_episodes: Vec<i64>,
    /// The validation samples' episode ids, sorted, without repeats.
    pub val_episodes: Vec<i64>,
    /// The snapshots written.
    pub snapshots: Vec<Snapshot>,
}

/// One `--save-at` snapshot.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Snapshot {
    /// Steps done when it was written.
    pub step: usize,
    /// Where.
    pub path: String,
}

/// How a fit ended: what [`Summary::new`] needs besides the data and the split.
pub struct Outcome<'a> {
    /// Steps trained.
    pub steps: usize,
    /// The step whose weights were kept, and why.
    pub kept: (usize, String),
    /// The budget rule's state.
    pub stopping: &'a Stopping,
    /// The snapshots written: (step, path).
    pub snapshots: &'a [(usize, PathBuf)],
}

impl Summary {
    /// The summary of a fit on `ds` with split `split` that ended as `outcome` says.
    pub fn new(ds: &Dataset, split: &Split, outcome: Outcome<'_>) -> Summary {
        let stop = outcome.stopping;
        Summary {
            steps: outcome.steps,
            kept_step: outcome.kept.0,
            reason: outcome.kept.1,
            stopped_early: stop.stopped,
            best: stop.best_validation(),
            validations: stop.history.clone(),
            train_episodes: episodes_of(ds, &split.train),
            val_episodes: episodes_of(ds, &split.val),
            snapshots: outcome
                .snapshots
                .iter()
                .map(|(step, p)| Snapshot {
                    step: *step,
                    path: p.display().to_string(),
                })
                .collect(),
        }
    }

    /// The summary of `trainer fit`'s result `f` on `ds`.
    pub fn of(ds: &Dataset, f: &Fitted) -> Summary {
        let outcome = Outcome {
            steps: f.steps,
            kept: (f.kept_step, f.reason.clone()),
            stopping: &f.stopping,
            snapshots: &f.snapshots,
        };
        Summary::new(ds, &f.split, outcome)
    }

    /// Writes the summary to `path` as indented JSON, atomically.
    pub fn write(&self, path: &Path) -> Result<(), TrainError> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| TrainError::Config(format!("{}: {e}", path.display())))?;
        actionmap_host::atomic::write_atomic(path, text.as_bytes()).map_err(|source| {
            TrainError::Io {
                path: path.to_path_buf(),
                source,
            }
        })
    }
}

/// The episode ids of `samples`, sorted, without repeats.
fn episodes_of(ds: &Dataset, samples: &[usize]) -> Vec<i64> {
    let set: std::collections::BTreeSet<i64> = samples
        .iter()
        .filter_map(|&i| ds.episode.get(i).copied())
        .collect();
    set.into_iter().collect()
}
