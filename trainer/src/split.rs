//! Train / validation splits by episode, stratified per task (the paper's data-efficiency
//! subsets).

use std::collections::BTreeMap;

/// Train / validation sample indices.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Split {
    /// Training samples.
    pub train: Vec<usize>,
    /// Validation samples.
    pub val: Vec<usize>,
}

/// Holds out `val_fraction` of each task's episodes, then keeps `fraction` of each task's
/// remaining episodes (at least one), both chosen by a seeded shuffle: the paper's stratified
/// per-task subsets, with validation never sharing an episode with training.
pub fn split(task: &[i64], episode: &[i64], val_fraction: f64, fraction: f64, seed: u64) -> Split {
    let mut by_task: BTreeMap<i64, Vec<i64>> = BTreeMap::new();
    for (&t, &e) in task.iter().zip(episode) {
        let eps = by_task.entry(t).or_default();
        if !eps.contains(&e) {
            eps.push(e);
        }
    }
    let mut rng = actionmap_core::synth::Rng::new(seed);
    let (mut train_eps, mut val_eps) = (
        std::collections::BTreeSet::new(),
        std::collections::BTreeSet::new(),
    );
    for (t, mut eps) in by_task {
        eps.sort_unstable();
        for i in (1..eps.len()).rev() {
            let j = (rng.next_u64() % (i as u64 + 1)) as usize;
            eps.swap(i, j);
        }
        let n_val = if eps.len() > 1 {
            ((eps.len() as f64 * val_fraction).round() as usize).min(eps.len() - 1)
        } else {
            0
        };
        let (val, rest) = eps.split_at(n_val);
        let keep = ((rest.len() as f64 * fraction).ceil() as usize).clamp(1, rest.len().max(1));
        val_eps.extend(val.iter().map(|&e| (t, e)));
        train_eps.extend(rest.iter().take(keep).map(|&e| (t, e)));
    }
    let mut s = Split {
        train: Vec::new(),
        val: Vec::new(),
    };
    for (i, (&t, &e)) in task.iter().zip(episode).enumerate() {
        if val_eps.contains(&(t, e)) {
            s.val.push(i);
        } else if train_eps.contains(&(t, e)) {
            s.train.push(i);
        }
    }
    s
}
