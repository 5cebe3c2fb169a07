//! Requests that arrive together run as one forward pass.
//!
//! Sessions hand their observations to one inference thread. Each time it wakes it takes every
//! request already waiting (up to [`MAX_BATCH`]) and runs them as one
//! [`Policy::infer_batch`]: the head's weight matrices, the bulk of the memory traffic, are read
//! once for all of them, and the slots of every request are decoded in parallel. A lone request
//! runs alone, at once: nothing waits for a batch to fill. When a batch fails (one request's
//! NaN features, say), its requests run again one by one, so each gets its own answer. A
//! decoder that carries across chunks runs each request alone, after its connection's previous
//! chunk.

use std::sync::mpsc;
use std::time::Instant;

use tokio::sync::oneshot;

use crate::policy::{Carried, Inference, Policy};

/// Most observations in one forward pass (four clients at once fit; more wait a turn).
pub const MAX_BATCH: usize = 8;

/// One request's answer.
#[derive(Debug)]
pub struct Answer {
    /// Its action chunk and confidences.
    pub inference: Inference,
    /// Milliseconds the batch it ran in took (forward pass and decoding).
    pub infer_ms: f64,
    /// Observations in that batch.
    pub batch: usize,
    /// What the chunk leaves for the connection's next one, for a decoder that carries.
    pub carried: Option<Carried>,
}

struct Job {
    features: Vec<f32>,
    prev: Option<(Carried, usize)>,
    reply: oneshot::Sender<actionmap_core::Result<Answer>>,
}

/// The handle sessions submit requests through; the thread stops when the last handle drops.
#[derive(Debug, Clone)]
pub struct Batcher {
    jobs: mpsc::Sender<Job>,
}

impl Batcher {
    /// Starts the inference thread for `policy`.
    pub fn start(policy: Policy) -> std::io::Result<Batcher> {
        let (jobs, queue) = mpsc::channel();
        std::thread::Builder::new()
            .name("actionmap-infer".to_owned())
            .spawn(move || run(&policy, &queue))?;
        Ok(Batcher { jobs })
    }

    /// Runs one observation's features (the policy's `feature_shape()`), batched with whatever
    /// else is waiting, or after `prev` (the connection's previous chunk and how many of its
    /// actions were executed) for a decoder that carries; `None` if the inference thread is
    /// gone (it panicked).
    pub async fn infer(
        &self,
        features: Vec<f32>,
        prev: Option<(Carried, usize)>,
    ) -> Option<actionmap_core::Result<Answer>> {
        let (reply, answer) = oneshot::channel();
        self.jobs
            .send(Job {
                features,
                prev,
                reply,
            })
            .ok()?;
        answer.await.ok()
    }
}

fn run(policy: &Policy, queue: &mpsc::Receiver<Job>) {
    let mut scratch = policy.scratch();
    while let Ok(first) = queue.recv() {
        if policy.carries() {
            let start = Instant::now();
            let prev = first.prev.as_ref().map(|(c, offset)| (c, *offset));
            let result = policy.infer_after(&first.features, &mut scratch, prev);
            let infer_ms = millis(start);
            let _ = first.reply.send(result.map(|(inference, carried)| Answer {
                inference,
                infer_ms,
                batch: 1,
                carried: Some(carried),
            }));
            continue;
        }
        let mut jobs = vec![first];
        while jobs.len() < MAX_BATCH {
            match queue.try_recv() {
                Ok(job) => jobs.push(job),
                Err(_) => break,
            }
        }
        let start = Instant::now();
        let features: Vec<f32> = jobs
            .iter()
            .flat_map(|j| j.features.iter().copied())
            .collect();
        match policy.infer_batch(&features, jobs.len(), &mut scratch) {
            Ok(inferences) => {
                let (infer_ms, batch) = (millis(start), jobs.len());
                for (job, inference) in jobs.into_iter().zip(inferences) {
                    let _ = job.reply.send(Ok(Answer {
                        inference,
                        infer_ms,
                        batch,
                        carried: None,
                    }));
                }
            }
            Err(_) => {
                for job in jobs {
                    let start = Instant::now();
                    let result = policy.infer(&job.features, &mut scratch);
                    let infer_ms = millis(start);
                    let _ = job.reply.send(result.map(|inference| Answer {
                        inference,
                        infer_ms,
                        batch: 1,
                        carried: None,
                    }));
                }
            }
        }
    }
}

fn millis(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}
