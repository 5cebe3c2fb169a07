#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! The batcher: concurrent requests, batched or not, get the answers of one-at-a-time inference
//! (to 1e-5: a batch's products may add in another order), and a bad request in a batch fails
//! alone.

mod common;

use actionmap_core::spec::HeadKind;
use actionmap_server::batch::{Batcher, MAX_BATCH};
use actionmap_server::Policy;
use common::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_requests_get_their_own_answers() {
    for per_slot in [false, true] {
        let s = spec(HeadKind::Heatmap, per_slot);
        let policy = Policy::new(s.clone(), params(&s), None).unwrap();
        let batcher = Batcher::start(policy.clone()).unwrap();
        let n = 2 * MAX_BATCH + 3;
        let inputs: Vec<Vec<f32>> = (0..n).map(|i| features(&s, 0.1 * i as f32)).collect();
        let mut bad = inputs.clone();
        bad[5][2] = f32::NAN;
        for batch in [inputs, bad] {
            let tasks: Vec<_> = batch
                .iter()
                .cloned()
                .map(|f| {
                    let b = batcher.clone();
                    tokio::spawn(async move { b.infer(f, None).await.expect("inference thread") })
                })
                .collect();
            let mut largest = 0;
            for (f, task) in batch.iter().zip(tasks) {
                let got = task.await.unwrap();
                let want = policy.infer(f, &mut policy.scratch());
                match (got, want) {
                    (Ok(a), Ok(w)) => {
                        let (a_, w_) = (&a.inference, &w);
                        assert!(max_diff(&a_.actions, &w_.actions) <= 1e-5);
                        assert!(max_diff(&a_.p_close, &w_.p_close) <= 1e-5);
                        for (x, y) in [
                            (&a_.translation, &w_.translation),
                            (&a_.rotation, &w_.rotation),
                        ] {
                            assert_eq!(x.len(), y.len());
                            for (x, y) in x.iter().zip(y.iter()) {
                                assert!((x.peak_mass - y.peak_mass).abs() <= 1e-5);
                                assert!((x.entropy - y.entropy).abs() <= 1e-5);
                            }
                        }
                        assert!(a.batch >= 1 && a.batch <= MAX_BATCH);
                        assert!(a.infer_ms >= 0.0);
                        largest = largest.max(a.batch);
                    }
                    (Err(e), Err(w)) => assert_eq!(e, w),
                    (got, want) => panic!("batched {got:?} vs alone {want:?}"),
                }
            }
            assert!(largest >= 1);
        }
    }
}
