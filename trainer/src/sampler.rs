//! The batch order: seeded epochs over the training samples, reshuffled whenever one runs out.
//! Its whole state (order, cursor, generator) goes into checkpoints, so a resumed fit draws the
//! same batches as an uninterrupted one.

use actionmap_core::synth::Rng;

/// The sampler's state.
#[derive(Debug, Clone)]
pub struct Sampler {
    /// The current epoch's order of the training samples.
    pub order: Vec<usize>,
    /// Position in `order`.
    pub cursor: usize,
    /// The shuffling generator.
    pub rng: Rng,
}

impl Sampler {
    /// A fresh sampler over `train` for the fit seeded `seed` (the first draw shuffles).
    pub fn new(train: Vec<usize>, seed: u64) -> Sampler {
        Sampler {
            cursor: train.len(),
            order: train,
            rng: Rng::new(seed ^ 0x5EED_BA7C),
        }
    }

    /// The next `batch` samples (all of them once if there are fewer), starting a reshuffled
    /// epoch whenever the current one runs out.
    pub fn next(&mut self, batch: usize) -> Vec<usize> {
        let n = batch.min(self.order.len());
        let mut idx = Vec::with_capacity(n);
        while idx.len() < n {
            if self.cursor >= self.order.len() {
                shuffle(&mut self.order, &mut self.rng);
                self.cursor = 0;
            }
            idx.extend(self.order.get(self.cursor).copied());
            self.cursor += 1;
        }
        idx
    }
}

/// Whether the epoch order `order` holds exactly the training samples `train`: a sampler state
/// of another split (or an edited one) would draw samples the split does not hold.
pub fn same_samples(order: &[usize], train: &[usize]) -> bool {
    let (mut a, mut b) = (order.to_vec(), train.to_vec());
    a.sort_unstable();
    b.sort_unstable();
    a == b
}

/// Fisher-Yates with the core's generator.
fn shuffle(v: &mut [usize], rng: &mut Rng) {
    for i in (1..v.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        v.swap(i, j);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_epoch_draws_each_sample_once_and_the_state_resumes_the_stream() {
        let mut s = Sampler::new((10..17).collect(), 3);
        let mut epoch: Vec<usize> = s.next(4).into_iter().chain(s.next(3)).collect();
        epoch.sort_unstable();
        assert_eq!(epoch, (10..17).collect::<Vec<_>>());
        let mut copy = Sampler {
            order: s.order.clone(),
            cursor: s.cursor,
            rng: Rng::new(s.rng.state()),
        };
        for _ in 0..5 {
            assert_eq!(s.next(3), copy.next(3));
        }
        assert_eq!(Sampler::new(vec![1, 2], 0).next(5).len(), 2);
        assert!(same_samples(&s.order, &[16, 15, 14, 13, 12, 11, 10]));
        assert!(!same_samples(&s.order, &[10, 11]));
    }
}
