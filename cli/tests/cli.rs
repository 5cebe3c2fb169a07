//! The `trainer` binary end to end: fit, inspect, eval, predict on a small generated file, and
//! its error paths (a message on stderr and a failing exit code, never a panic).

use std::path::Path;
use std::process::{Command, Output};

use actionmap_host::synthetic::Synthetic;
use safetensors::tensor::Dtype;
use safetensors::SafeTensors;
use tempfile::TempDir;

const TINY: [&str; 15] = [
    "--trans-grid",
    "8x8x4",
    "--steps",
    "5",
    "--hidden",
    "16",
    "--trans-hidden",
    "8",
    "--rot-hidden",
    "8",
    "--batch",
    "8",
    "--blocks",
    "1",
    "--quiet",
];

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(args)
        .output()
        .unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn ok(args: &[&str]) -> Output {
    let out = run(args);
    assert!(
        out.status.success(),
        "{args:?} failed:\n{}",
        text(&out.stderr)
    );
    assert!(!text(&out.stderr).contains("panicked"));
    out
}

/// Runs `args`, expects a clean failure and returns stderr.
fn fails(args: &[&str], expect: &[&str]) -> String {
    let out = run(args);
    let err = text(&out.stderr);
    assert!(!out.status.success(), "{args:?} succeeded");
    assert_ne!(out.status.code(), Some(101), "{args:?} panicked:\n{err}");
    assert!(out.status.code().is_some(), "{args:?} killed by a signal");
    assert!(!err.contains("panicked"), "{args:?} panicked:\n{err}");
    for e in expect {
        assert!(err.contains(e), "{args:?}: stderr {err:?} lacks {e:?}");
    }
    err
}

fn features(dir: &TempDir, name: &str, width: usize) -> String {
    let path = dir.path().join(name);
    Synthetic {
        episodes: 6,
        steps: 5,
        chunk: 3,
        width,
        tasks: 2,
        seed: 1,
    }
    .write(&path)
    .unwrap();
    path.display().to_string()
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// `--precision bf16` trains a head that loads and serves like any other.
#[test]
fn fit_with_bf16_products_writes_a_head_that_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let feats = features(&dir, "reach.safetensors", 16);
    let head = s(&dir.path().join("bf16.amap"));
    let mut args = vec!["fit", &feats, "-o", &head, "--precision", "bf16"];
    args.extend(TINY);
    ok(&args);
    let out = ok(&["eval", &head, &feats]);
    assert!(
        text(&out.stdout).contains("| decoder |"),
        "{}",
        text(&out.stdout)
    );
}

#[test]
fn fit_inspect_eval_predict() {
    let dir = tempfile::tempdir().unwrap();
    let feats = features(&dir, "reach.safetensors", 16);
    let head = s(&dir.path().join("out/head.amap"));
    let mut args = vec!["fit", &feats, "-o", &head];
    args.extend(TINY);
    let out = ok(&args);
    assert!(
        text(&out.stdout).contains("| decoder |"),
        "{}",
        text(&out.stdout)
    );
    assert!(text(&out.stderr).contains("wrote"));
    assert!(Path::new(&head).exists());

    let out = ok(&["inspect", &head, "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["layout"], "xyz g");
    assert_eq!(v["trans_grid"], serde_json::json!([8, 8, 4]));
    assert!(v["rot_grid"].is_null(), "{v}");
    assert_eq!(v["chunk"], 3);
    assert_eq!(v["decoder"], "topk:10:1.0");
    assert_eq!(v["kind"], "heatmap");
    assert_eq!(v["hidden"], 16);
    assert_eq!(v["in_dim"], 16);
    let sigma = v["sigma"].as_f64().unwrap();
    assert!(sigma > 0.0);
    assert!(
        (v["pad"].as_f64().unwrap() - 2.0 * sigma).abs() < 1e-6,
        "{v}"
    );
    let (q01, q99) = (v["q01"].as_array().unwrap(), v["q99"].as_array().unwrap());
    assert_eq!((q01.len(), q99.len()), (4, 4));
    for (a, b) in q01.iter().zip(q99) {
        assert!(a.as_f64().unwrap() <= b.as_f64().unwrap());
    }
    let out = ok(&["inspect", &head]);
    assert!(text(&out.stdout).contains("xyz g"));
    // Into a pipe already closed (`| head -0`): ended by SIGPIPE, quietly, not a panic.
    let mut child = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(["inspect", &head])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert!(
        !text(&out.stderr).contains("panicked"),
        "{}",
        text(&out.stderr)
    );
    assert!(!out.status.success());

    let report = s(&dir.path().join("report.json"));
    let out = ok(&["eval", &head, &feats, "--json", &report, "--batch", "7"]);
    assert!(text(&out.stdout).contains("argmax"));
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&report).unwrap()).unwrap();
    assert_eq!(r["samples"], 30);
    assert_eq!(r["decoders"].as_array().unwrap().len(), 11);
    assert_eq!(r["mae"].as_array().unwrap().len(), 4);
    assert!(r["loss"].as_f64().unwrap().is_finite());
    assert!(r["gripper_accuracy"].as_f64().is_some());

    for decoder in [None, Some("argmax"), Some("softargmax:0.3")] {
        let pred = s(&dir.path().join("pred.safetensors"));
        let mut args = vec!["predict", &head, &feats, "-o", &pred];
        if let Some(d) = decoder {
            args.extend(["--decoder", d]);
        }
        ok(&args);
        let bytes = std::fs::read(&pred).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let a = st.tensor("actions").unwrap();
        assert_eq!(a.shape(), [30, 3, 4]);
        assert_eq!(a.dtype(), Dtype::F32);
        let vals: Vec<f32> = a
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        assert!(vals.iter().all(|x| x.is_finite()));
        // The gripper is one of the two command values.
        assert!(vals.chunks_exact(4).all(|a| a[3] == 1.0 || a[3] == -1.0));
        let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
        let meta = meta.metadata().clone().unwrap();
        assert_eq!(meta["decoder"], decoder.unwrap_or("topk:10:1.0"));
    }

    // `--logits` adds the raw outputs, and `decode` turns them back into the same actions.
    let with_logits = s(&dir.path().join("logits.safetensors"));
    ok(&["predict", &head, &feats, "-o", &with_logits, "--logits"]);
    let actions = tensor(&with_logits, "actions", &[30, 3, 4]).unwrap();
    assert_eq!(
        tensor(&with_logits, "translation", &[90, 256])
            .unwrap()
            .len(),
        90 * 256
    );
    assert_eq!(tensor(&with_logits, "gripper", &[90, 1]).unwrap().len(), 90);
    assert!(tensor(&with_logits, "rotation", &[]).is_none());
    let decoded = s(&dir.path().join("decoded.safetensors"));
    ok(&["decode", &head, &with_logits, "-o", &decoded]);
    assert_eq!(tensor(&decoded, "actions", &[90, 4]).unwrap(), actions);

    // The L1 baseline through the same commands.
    let l1 = s(&dir.path().join("l1.amap"));
    let mut args = vec!["fit", &feats, "-o", &l1, "--head", "l1"];
    args.extend(TINY);
    ok(&args);
    let v: serde_json::Value =
        serde_json::from_slice(&ok(&["inspect", &l1, "--json"]).stdout).unwrap();
    assert_eq!(v["kind"], "l1");
    let pred = s(&dir.path().join("l1.safetensors"));
    ok(&["predict", &l1, &feats, "-o", &pred]);
    tensor(&pred, "actions", &[30, 3, 4]).unwrap();
    // An L1 head's `--logits` are its regression outputs; it has no heatmaps.
    ok(&["predict", &l1, &feats, "-o", &pred, "--logits"]);
    tensor(&pred, "actions", &[30, 3, 4]).unwrap();
    tensor(&pred, "regression", &[90, 4]).unwrap();
    assert!(tensor(&pred, "translation", &[]).is_none());
    fails(
        &["decode", &l1, &with_logits, "-o", &decoded],
        &["no heatmaps to decode"],
    );
    let png = s(&dir.path().join("viz.png"));
    fails(
        &["viz", &l1, &feats, "-o", &png],
        &["l1.amap", "no heatmaps to plot"],
    );
    ok(&[
        "viz", &head, &feats, "-o", &png, "--sample", "29", "--slot", "2",
    ]);
    assert!(std::fs::metadata(&png).unwrap().len() > 0);
    let viz_with = |decoder: &'static str| ["viz", &head, &feats, "-o", &png, "--decoder", decoder];
    ok(&viz_with("chain:16:0.3:0.2:1.0"));
    fails(&viz_with("chain:16:0.3"), &["decoder spec must be"]);
    fails(
        &["viz", &head, &feats, "-o", &png, "--sample", "30"],
        &["sample 30 / slot 0 out of range"],
    );
}

/// The f32 tensor `name` of a safetensors file, checking its shape; `None` if absent.
fn tensor(path: &str, name: &str, shape: &[usize]) -> Option<Vec<f32>> {
    let bytes = std::fs::read(path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let t = st.tensor(name).ok()?;
    assert_eq!(t.shape(), shape, "{path}: {name}");
    assert_eq!(t.dtype(), Dtype::F32);
    Some(
        t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
    )
}

#[test]
fn errors_are_messages_not_panics() {
    let dir = tempfile::tempdir().unwrap();
    let feats = features(&dir, "reach.safetensors", 16);
    let other = features(&dir, "wide.safetensors", 12);
    let head = s(&dir.path().join("head.amap"));
    let mut args = vec!["fit", &feats, "-o", &head];
    args.extend(TINY);
    ok(&args);
    let missing = s(&dir.path().join("missing.safetensors"));
    let out = s(&dir.path().join("never.amap"));

    // A missing file, as features and as a head.
    let mut args = vec!["fit", &missing, "-o", &out];
    args.extend(TINY);
    fails(&args, &["missing.safetensors", "No such file"]);
    fails(
        &["eval", &missing, &feats],
        &["missing.safetensors", "No such file"],
    );
    fails(
        &["eval", &head, &missing],
        &["missing.safetensors", "No such file"],
    );
    fails(&["inspect", &missing], &["missing.safetensors"]);
    assert!(!Path::new(&out).exists());

    // A head that does not fit the features.
    fails(
        &["eval", &head, &other],
        &["wide.safetensors", "do not fit the head"],
    );
    let pred = s(&dir.path().join("pred.safetensors"));
    fails(
        &["predict", &head, &other, "-o", &pred],
        &["do not fit the head"],
    );
    assert!(!Path::new(&pred).exists());

    // A features file is not a weights file.
    fails(&["inspect", &feats], &["reach.safetensors", "bad magic"]);
    // A corrupted weights file.
    let mut bytes = std::fs::read(&head).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40;
    let bad = s(&dir.path().join("bad.amap"));
    std::fs::write(&bad, &bytes).unwrap();
    fails(&["inspect", &bad], &["bad.amap", "checksum"]);

    // Bad flags.
    for (grid, why) in [
        ("8x8", "expected three positive sizes"),
        ("8x8x0", "expected three positive sizes"),
        ("8xax4", "invalid digit"),
        ("", "empty string"),
    ] {
        fails(
            &["fit", &feats, "-o", &out, "--trans-grid", grid],
            &["--trans-grid", &format!("grid {grid:?}"), why],
        );
    }
    fails(
        &["predict", &head, &feats, "-o", &pred, "--decoder", "topk:0"],
        &["--decoder", "topk:0", "invalid parameter k = 0"],
    );
    fails(
        &[
            "predict",
            &head,
            &feats,
            "-o",
            &pred,
            "--decoder",
            "nearest",
        ],
        &["--decoder", "decoder spec"],
    );
    fails(
        &["fit", &feats, "-o", &out, "--layout", "xyz foo"],
        &["--layout", "action layout"],
    );
    fails(
        &["fit", &feats, "-o", &out, "--gripper", "1,1"],
        &["--gripper", "gripper close"],
    );
    fails(
        &["fit", &feats, "-o", &out, "--precision", "f16"],
        &["--precision", "unknown precision \"f16\" (f32 or bf16)"],
    );
    // A layout that does not fit the actions.
    let mut args = vec!["fit", &feats, "-o", &out, "--layout", "xyz rpy g"];
    args.extend(TINY);
    fails(&args, &["xyz rpy g", "D = 4"]);
    // Sizes beyond the core's limits, including ones that do not fit the header's integers.
    for blocks in ["17", "256", "300"] {
        let mut args = vec!["fit", &feats, "-o", &out, "--blocks", blocks];
        args.extend(&TINY[..TINY.len() - 3]);
        args.push("--quiet");
        fails(&args, &[&format!("blocks = {blocks} exceeds the limit 16")]);
    }
    let args = [
        "fit",
        &feats,
        "-o",
        &out,
        "--steps",
        "2",
        "--hidden",
        "16",
        "--trans-grid",
        "8x8x4",
        "--batch",
        "0",
        "--quiet",
    ];
    fails(&args, &["batch must be at least 1"]);
    // A grid the core refuses.
    let mut args = vec!["fit", &feats, "-o", &out, "--trans-grid", "300x8x4"];
    args.extend(&TINY[2..]);
    fails(&args, &["invalid grid axis"]);
    assert!(!Path::new(&out).exists());
    assert!(!Path::new(&pred).exists());
}

#[test]
fn fit_without_features_trains_on_the_bundled_metaworld_demonstrations() {
    let dir = tempfile::tempdir().unwrap();
    let head = s(&dir.path().join("bundled.amap"));
    // Small overrides for speed; --trans-hidden and the budget rule come from the metaworld
    // preset the bundled set implies.
    let out = ok(&[
        "fit",
        "-o",
        &head,
        "--steps",
        "2",
        "--quiet",
        "--trans-grid",
        "8x8x4",
        "--hidden",
        "16",
        "--blocks",
        "1",
    ]);
    let err = text(&out.stderr);
    assert!(err.contains("bundled MetaWorld MT10"), "{err}");
    assert!(err.contains("kept step 2 of 2"), "{err}");
    assert!(err.contains("metaworld-mt10.safetensors"), "{err}");
    assert!(err.contains("standardizes its 49 features itself"), "{err}");
    assert!(text(&out.stdout).contains("| decoder |"));
    let out = ok(&["inspect", &head, "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // MetaWorld: 39-D observation + 10-D task one-hot, xyz deltas and the gripper, T = 8.
    assert_eq!(v["layout"], "xyz g");
    assert_eq!(v["in_dim"], 49);
    assert_eq!(v["input_norm"], true, "the metaworld preset standardizes");
    assert_eq!(v["chunk"], 8);
    assert_eq!(v["trans_hidden"], 128, "{v}");
}

#[test]
fn fit_with_patience_says_which_step_it_kept_and_writes_the_summary_and_snapshots() {
    let dir = tempfile::tempdir().unwrap();
    let feats = features(&dir, "reach.safetensors", 16);
    let head = s(&dir.path().join("head.amap"));
    let summary = s(&dir.path().join("head.summary.json"));
    let mut args = vec!["fit", &feats, "-o", &head, "--val-fraction", "0.3"];
    // TINY without its `--steps 5`: the cap here is 400.
    args.extend(TINY.iter().filter(|&&a| a != "--steps" && a != "5"));
    args.extend([
        "--steps",
        "400",
        "--eval-every",
        "5",
        "--patience",
        "2",
        "--lr",
        "0.003",
        "--save-at",
        "5,10",
        "--summary",
        &summary,
    ]);
    let err = text(&ok(&args).stderr);
    let line = err
        .lines()
        .find(|l| l.starts_with("kept step "))
        .unwrap_or_default();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let kept = json["kept_step"].as_u64().unwrap();
    assert!(line.starts_with(&format!("kept step {kept} of ")), "{err}");
    assert!(line.contains("validation MAE"), "{line}");
    assert_eq!(json["best"]["step"].as_u64(), Some(kept));
    assert!(json["validations"].as_array().unwrap().len() >= 2);
    assert!(!json["train_episodes"].as_array().unwrap().is_empty());
    assert!(!json["val_episodes"].as_array().unwrap().is_empty());
    for step in [5, 10] {
        assert!(dir.path().join(format!("head.step{step}.amap")).exists());
    }
    let mut bad = vec!["fit", &feats, "-o", &head];
    bad.extend(TINY);
    bad.extend(["--eval-every", "5", "--save-at", "7"]);
    fails(&bad, &["--save-at step 7", "--eval-every 5"]);
}
