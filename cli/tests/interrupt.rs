//! `trainer fit` stopped from outside: SIGINT / SIGTERM write a checkpoint and exit 128 +
//! signal with a message; SIGKILL at random points (several times, mid-step or mid-write) never
//! leaves a partial weights file or checkpoint, and `--resume` then ends on the uninterrupted
//! run's weights bit for bit, the budget rule's state (`--patience`) included.
//!
//! No timing is assumed: each kill waits for the checkpoint to reach a drawn step, then for a
//! drawn delay; whenever it lands, the assertions hold.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use actionmap_core::synth::Rng;
use actionmap_host::synthetic::Synthetic;
use actionmap_trainer::checkpoint;

const STEPS: usize = 60;
/// How long a round may wait for a checkpoint before the test fails (a loaded machine is slow,
/// never this slow).
const PATIENCE: Duration = Duration::from_secs(300);

fn data(dir: &Path) -> PathBuf {
    let path = dir.join("reach.safetensors");
    Synthetic {
        episodes: 8,
        steps: 6,
        chunk: 3,
        width: 8,
        tasks: 2,
        seed: 4,
    }
    .write(&path)
    .unwrap();
    path
}

/// A small fit with the budget rule on, checkpointing every step.
fn fit(data: &Path, out: &Path, steps: usize, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_trainer"));
    c.arg("fit").arg(data).arg("-o").arg(out);
    c.args([
        "--trans-grid",
        "8x8x4",
        "--hidden",
        "16",
        "--trans-hidden",
        "8",
        "--rot-hidden",
        "8",
        "--blocks",
        "1",
        "--batch",
        "8",
        "--eval-every",
        "4",
        "--patience",
        "50",
        "--checkpoint-every",
        "1",
        "--quiet",
        "--steps",
    ]);
    c.arg(steps.to_string()).args(extra);
    c.stdout(Stdio::null()).stderr(Stdio::piped());
    c
}

/// Runs `c` to a successful end.
fn succeeds(mut c: Command) {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The checkpoint's step, if one is there (it is written atomically, so it always loads).
fn checkpoint_step(ckpt: &Path) -> Option<usize> {
    if !ckpt.exists() {
        return None;
    }
    let state = checkpoint::load(ckpt)
        .unwrap_or_else(|e| panic!("a checkpoint on disk does not load: {e}"));
    Some(state.step)
}

/// Waits until the checkpoint reaches `step` or the child exits; true if it is still running.
fn wait_for_step(child: &mut Child, ckpt: &Path, step: usize) -> bool {
    let start = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        if checkpoint_step(ckpt).is_some_and(|s| s >= step) {
            return true;
        }
        assert!(start.elapsed() < PATIENCE, "no checkpoint at step {step}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// No partial file: the weights file, if present, reads; so does the checkpoint.
fn nothing_partial(head: &Path, ckpt: &Path) {
    if head.exists() {
        actionmap_host::weights::read(head)
            .unwrap_or_else(|e| panic!("a killed fit left a broken weights file: {e}"));
    }
    checkpoint_step(ckpt);
}

#[test]
fn sigkill_at_random_points_then_resume_gives_the_uninterrupted_weights() {
    let dir = tempfile::tempdir().unwrap();
    let data = data(dir.path());
    let reference = dir.path().join("straight.amap");
    succeeds(fit(&data, &reference, STEPS, &[]));

    let head = dir.path().join("killed.amap");
    let ckpt = checkpoint::path_for(&head);
    let mut rng = Rng::new(13);
    let mut target = 0;
    let mut kills = 0;
    for _ in 0..6 {
        target += 1 + (rng.next_u64() % 10) as usize;
        if target >= STEPS {
            break;
        }
        let mut child = fit(&data, &head, STEPS, &["--resume"]).spawn().unwrap();
        if wait_for_step(&mut child, &ckpt, target) {
            // Anywhere from right after that checkpoint's rename to a few steps on.
            std::thread::sleep(Duration::from_micros(rng.next_u64() % 20_000));
            child.kill().unwrap();
            kills += 1;
        }
        child.wait().unwrap();
        nothing_partial(&head, &ckpt);
    }
    assert!(
        kills >= 3,
        "only {kills} kills landed before the fit finished"
    );
    succeeds(fit(&data, &head, STEPS, &["--resume"]));
    assert_eq!(
        std::fs::read(&head).unwrap(),
        std::fs::read(&reference).unwrap(),
        "the resumed weights differ from the uninterrupted run's"
    );
}

#[test]
fn sigint_and_sigterm_write_a_checkpoint_and_exit_with_128_plus_the_signal() {
    let dir = tempfile::tempdir().unwrap();
    let data = data(dir.path());
    for (signal, name, status) in [("-INT", "SIGINT", 130), ("-TERM", "SIGTERM", 143)] {
        let head = dir.path().join(format!("{name}.amap"));
        let ckpt = checkpoint::path_for(&head);
        // Far more steps than the test waits for: the signal always lands mid-fit.
        let mut child = fit(&data, &head, 1_000_000, &[]).spawn().unwrap();
        // A checkpoint on disk means the loop runs, so the handlers are in place.
        assert!(wait_for_step(&mut child, &ckpt, 2), "the fit ended early");
        let sent = Command::new("kill")
            .args([signal, &child.id().to_string()])
            .status()
            .unwrap();
        assert!(sent.success());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(status), "{name}: {err}");
        let step = checkpoint_step(&ckpt).unwrap();
        let want = format!(
            "interrupted by {name} after step {step} of 1000000: checkpoint written to {}; run \
             the same command with --resume to continue",
            ckpt.display()
        );
        assert!(err.contains(&want), "{name}: {err:?} lacks {want:?}");
        assert!(
            !head.exists(),
            "{name}: an interrupted fit wrote the final weights"
        );

        // Resumed to a nearby end, it matches a run that went there at once.
        let end = step + 5;
        succeeds(fit(&data, &head, end, &["--resume"]));
        let straight = dir.path().join(format!("{name}-straight.amap"));
        succeeds(fit(&data, &straight, end, &[]));
        assert_eq!(
            std::fs::read(&head).unwrap(),
            std::fs::read(&straight).unwrap(),
            "{name}: resumed weights differ"
        );
    }
}
