//! The training budget rule: validate every `eval_every` steps, keep the weights of the best
//! validation metric, stop once it has not improved for `patience` validations in a row.
//!
//! The rule's whole state ([`Stopping`]) goes into the checkpoint, so a resumed fit stops at the
//! same step and keeps the same weights as an uninterrupted one.

use serde::{Deserialize, Serialize};

/// The validation metric the rule watches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Metric {
    /// Mean absolute error of the decoded translation (and rotation) actions in robot units,
    /// default decoder: the same number for both heads, the one closed-loop control feels.
    Mae,
    /// The head's own training objective (soft CE for the heatmap head, L1 for the baseline).
    Loss,
}

/// One validation: the step after which it ran and its metrics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Validation {
    /// Steps done when it ran.
    pub step: usize,
    /// Mean validation loss.
    pub loss: f64,
    /// Mean spatial MAE, robot units, default decoder.
    pub mae: f64,
}

impl Validation {
    /// The value of `metric`.
    pub fn get(&self, metric: Metric) -> f64 {
        match metric {
            Metric::Mae => self.mae,
            Metric::Loss => self.loss,
        }
    }
}

/// What the rule says after a validation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// A new best: keep these weights.
    Improved,
    /// No improvement yet; go on.
    Wait,
    /// `patience` validations without improvement: stop.
    Stop,
}

/// The rule's state: every validation so far, the best one, and the kept weights.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Stopping {
    /// Validations in order.
    pub history: Vec<Validation>,
    /// Index into `history` of the best validation.
    pub best: Option<usize>,
    /// Parameters at the best validation (empty before the first).
    pub best_params: Vec<f32>,
    /// Set once the rule has stopped the run.
    pub stopped: bool,
}

impl Stopping {
    /// Records `v` under `metric` and `patience` (0: never stop, still keep the best); keeps
    /// `params` if it is a new best.
    pub fn observe(
        &mut self,
        v: Validation,
        params: &[f32],
        metric: Metric,
        patience: usize,
    ) -> Verdict {
        self.history.push(v);
        let value = v.get(metric);
        let improved = match self.best_validation() {
            // A NaN metric never improves on anything.
            Some(b) => value < b.get(metric),
            None => !value.is_nan(),
        };
        if improved {
            self.best = Some(self.history.len() - 1);
            self.best_params.clear();
            self.best_params.extend_from_slice(params);
            return Verdict::Improved;
        }
        if patience > 0 && self.since_best() >= patience {
            self.stopped = true;
            return Verdict::Stop;
        }
        Verdict::Wait
    }

    /// The best validation so far.
    pub fn best_validation(&self) -> Option<Validation> {
        self.best.and_then(|i| self.history.get(i).copied())
    }

    /// Validations since the best one (all of them if there is none).
    pub fn since_best(&self) -> usize {
        match self.best {
            Some(i) => self.history.len() - 1 - i,
            None => self.history.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(step: usize, mae: f64) -> Validation {
        Validation {
            step,
            loss: 10.0 - mae,
            mae,
        }
    }

    #[test]
    fn stops_after_patience_validations_without_improvement_and_keeps_the_best() {
        let mut s = Stopping::default();
        let seq = [(1, 0.5), (2, 0.4), (3, 0.45), (4, 0.41), (5, 0.4)];
        let verdicts: Vec<Verdict> = seq
            .iter()
            .map(|&(step, mae)| s.observe(v(step, mae), &[step as f32], Metric::Mae, 3))
            .collect();
        use Verdict::*;
        assert_eq!(verdicts, [Improved, Improved, Wait, Wait, Stop]);
        assert_eq!(s.best_validation().map(|b| b.step), Some(2));
        assert_eq!(s.best_params, [2.0]);
        assert!(s.stopped);
    }

    #[test]
    fn the_metric_decides_what_improves() {
        // Loss here is 10 - mae: it improves exactly when the MAE gets worse.
        let mut s = Stopping::default();
        s.observe(v(1, 0.5), &[1.0], Metric::Loss, 0);
        s.observe(v(2, 0.6), &[2.0], Metric::Loss, 0);
        assert_eq!(s.best_validation().map(|b| b.step), Some(2));
    }

    #[test]
    fn zero_patience_never_stops_and_nan_never_improves() {
        let mut s = Stopping::default();
        assert_eq!(
            s.observe(v(1, f64::NAN), &[1.0], Metric::Mae, 0),
            Verdict::Wait
        );
        assert_eq!(s.best, None);
        for step in 2..50 {
            assert_ne!(
                s.observe(v(step, 1.0), &[0.0], Metric::Mae, 0),
                Verdict::Stop
            );
        }
        assert_eq!(s.best_validation().map(|b| b.step), Some(2));
    }
}
