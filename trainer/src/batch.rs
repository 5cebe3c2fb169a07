//! Batches gathered from the features file.

use actionmap_host::Dataset;

use crate::model::Batch;

/// A batch's inputs gathered from the dataset.
pub struct Gathered {
    /// Features, `[B * T, H]` or `[B, H]`.
    pub features: Vec<f32>,
    /// Actions, `[B * T, D]`.
    pub actions: Vec<f32>,
    /// `B * T`.
    pub rows: usize,
}

impl Gathered {
    /// The batch view the model takes.
    pub fn batch(&self) -> Batch<'_> {
        Batch {
            features: &self.features,
            actions: &self.actions,
            rows: self.rows,
        }
    }
}

/// Gathers samples `idx` from `ds`.
pub fn gather(ds: &Dataset, idx: &[usize]) -> Gathered {
    let per = ds.feature_row_len();
    let mut features = vec![0.0; idx.len() * per];
    for (row, &i) in features.chunks_exact_mut(per).zip(idx) {
        ds.features_of(i, row);
    }
    let actions = idx.iter().flat_map(|&i| ds.actions_of(i)).collect();
    Gathered {
        features,
        actions,
        rows: idx.len() * ds.t,
    }
}
