//! `trainer fit --threads N` trains the same weights however many threads run it: a run held to
//! one core (`taskset -c 0`, as when other processes keep the rest busy) splits its products N
//! ways on a single thread, and says so.

use std::process::{Command, Output};

use actionmap_host::synthetic::Synthetic;

/// A head whose translation products are large enough for faer to split them.
const ARGS: [&str; 15] = [
    "--trans-grid",
    "32x32x16",
    "--steps",
    "4",
    "--hidden",
    "64",
    "--trans-hidden",
    "64",
    "--batch",
    "16",
    "--blocks",
    "1",
    "--quiet",
    "--eval-every",
    "0",
];

fn fit(prefix: &[&str], features: &str, out: &str, threads: &str, extra: &[&str]) -> Output {
    let trainer = env!("CARGO_BIN_EXE_trainer");
    let mut cmd = match prefix.split_first() {
        Some((first, rest)) => {
            let mut c = Command::new(first);
            c.args(rest).arg(trainer);
            c
        }
        None => Command::new(trainer),
    };
    let out = cmd
        .args(["fit", features, "-o", out, "--threads", threads])
        .args(ARGS)
        .args(extra)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "{prefix:?} --threads {threads}:\n{err}"
    );
    out
}

/// Features of a small synthetic task in `dir`.
fn features(dir: &std::path::Path) -> String {
    let features = dir.join("f.safetensors");
    Synthetic {
        episodes: 8,
        steps: 6,
        chunk: 3,
        width: 32,
        tasks: 2,
        seed: 3,
    }
    .write(&features)
    .unwrap();
    features.display().to_string()
}

#[test]
fn one_core_trains_the_weights_of_two_threads() {
    let dir = tempfile::tempdir().unwrap();
    let features = features(dir.path());
    let path = |name: &str| dir.path().join(name).display().to_string();
    let (two, pinned, one) = (path("two.amap"), path("pinned.amap"), path("one.amap"));
    fit(&[], &features, &two, "2", &[]);
    let held = fit(&["taskset", "-c", "0"], &features, &pinned, "2", &[]);
    fit(&[], &features, &one, "1", &[]);
    let err = String::from_utf8_lossy(&held.stderr);
    assert!(
        err.contains("training on 1 thread(s), the products still split 2 ways"),
        "{err}"
    );
    let read = |p: &str| std::fs::read(p).unwrap();
    assert!(read(&two) == read(&pinned), "one core changed the weights");
    // The split itself matters, so the comparison above is not vacuous.
    assert!(
        read(&two) != read(&one),
        "--threads 1 and 2 trained the same weights"
    );
}

/// bf16's products, and the bias sums formed beside them, run in one order whatever the
/// split: `--threads` does not change its weights at all.
#[test]
fn bf16_weights_do_not_depend_on_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let features = features(dir.path());
    let path = |name: &str| dir.path().join(name).display().to_string();
    let (two, one) = (path("two.amap"), path("one.amap"));
    let bf16 = ["--precision", "bf16"];
    fit(&[], &features, &two, "2", &bf16);
    fit(&[], &features, &one, "1", &bf16);
    assert!(std::fs::read(&two).unwrap() == std::fs::read(&one).unwrap());
}
