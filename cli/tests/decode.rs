//! `trainer predict --logits` then `trainer decode` gives back the same actions, and bad logits
//! files are refused with messages that name the tensor.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::indexing_slicing)]

use std::path::Path;
use std::process::Command;

use actionmap_host::synthetic::Synthetic;
use actionmap_host::tensors::{self, Tensor};
use safetensors::SafeTensors;

fn trainer(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(args)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{stderr}");
    (out.status.success(), stderr)
}

fn tensor(path: &Path, name: &str) -> (Vec<usize>, Vec<f32>) {
    let bytes = std::fs::read(path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let t = st.tensor(name).unwrap();
    let v = t
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    (t.shape().to_vec(), v)
}

#[test]
fn decoding_predicted_logits_gives_the_predicted_actions() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("reach.safetensors");
    Synthetic {
        episodes: 4,
        steps: 3,
        chunk: 2,
        width: 8,
        tasks: 2,
        seed: 11,
    }
    .write(&data)
    .unwrap();
    let head = dir.path().join("h.amap");
    let (d, h) = (data.to_str().unwrap(), head.to_str().unwrap());
    let tiny = [
        "--steps",
        "3",
        "--hidden",
        "16",
        "--trans-hidden",
        "8",
        "--trans-grid",
        "8x8x4",
        "--quiet",
    ];
    let (ok, err) = trainer(&[&["fit", d, "-o", h][..], &tiny[..]].concat());
    assert!(ok, "{err}");
    let pred = dir.path().join("pred.safetensors");
    let p = pred.to_str().unwrap();
    for decoder in ["topk:10:1.0", "softargmax:0.3", "mean:100", "argmax"] {
        let (ok, err) = trainer(&["predict", h, d, "-o", p, "--logits", "--decoder", decoder]);
        assert!(ok, "{err}");
        let (shape, logits) = tensor(&pred, "translation");
        assert_eq!(shape, [12 * 2, 8 * 8 * 4]);
        assert_eq!(logits.len(), 24 * 256);
        let out = dir.path().join("dec.safetensors");
        let (ok, err) = trainer(&[
            "decode",
            h,
            p,
            "-o",
            out.to_str().unwrap(),
            "--decoder",
            decoder,
        ]);
        assert!(ok, "{err}");
        let (ashape, predicted) = tensor(&pred, "actions");
        let (dshape, decoded) = tensor(&out, "actions");
        assert_eq!((ashape, dshape), (vec![12, 2, 4], vec![24, 4]));
        assert_eq!(predicted, decoded, "{decoder}");
    }
    // A logits file without `translation`, or with the wrong number of bins, is refused.
    let bad = dir.path().join("bad.safetensors");
    let v = vec![0.0f32; 3 * 7];
    tensors::write(&bad, &[Tensor::f32("rotation", &[3, 7], &v)], &[]).unwrap();
    let out = dir.path().join("x.safetensors");
    let (ok, err) = trainer(&[
        "decode",
        h,
        bad.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("missing tensor `translation`"), "{err}");
    tensors::write(&bad, &[Tensor::f32("translation", &[3, 7], &v)], &[]).unwrap();
    let (ok, err) = trainer(&[
        "decode",
        h,
        bad.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(
        !ok && err.contains("tensor `translation` has shape [3, 7], expected [N, 256]"),
        "{err}"
    );
    assert!(!out.exists(), "nothing is written on error");
}
