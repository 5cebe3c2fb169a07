//! `export_torch` / `import_torch`: lossless round trips, the published PyTorch names and
//! shapes, and every error path.

mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tempfile::TempDir;

use actionmap_core::spec::HeadKind;
use actionmap_core::{ActionLayout, HeadSpec, InputMode};
use actionmap_host::DataError;
use actionmap_trainer::model::Model;
use actionmap_trainer::torch::{
    export_torch, import_torch, TorchError, ROT_CENTERS, SPEC_KEY, TRANS_CENTERS,
};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

/// A small head: H = 6, trunk 10 wide with 2 blocks, 4x3x2 translation and 3x3x3 rotation grids.
fn spec(kind: HeadKind, layout: ActionLayout, input: InputMode) -> HeadSpec {
    let rot_hidden = if layout.rot().is_some() { 5 } else { 0 };
    common::test_builder(kind, layout, 3)
        .trans_shape([4, 3, 2])
        .sigma_trans(0.3)
        .sigma_rot(0.4)
        .pad(0.2)
        .chunk(3)
        .input(input)
        .input_dim(6)
        .widths(10, 2, 7, rot_hidden)
        .build()
        .unwrap()
}

fn heatmap() -> HeadSpec {
    spec(
        HeadKind::Heatmap,
        ActionLayout::XYZ_RPY_G,
        InputMode::PerSlot,
    )
}

/// A model with random parameters plus a few awkward bit patterns (-0, subnormal, extremes).
fn model(spec: HeadSpec, seed: u64) -> Model {
    let mut m = Model::init(spec, seed).unwrap();
    let n = m.params.len();
    m.params[0] = -0.0;
    m.params[1] = f32::from_bits(1); // smallest subnormal
    m.params[n / 2] = f32::MAX;
    m.params[n - 1] = f32::MIN_POSITIVE;
    m
}

/// One tensor of a file, owned.
struct Owned {
    name: String,
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

/// The tensors and metadata of a safetensors file.
fn read(path: &Path) -> (Vec<Owned>, Option<HashMap<String, String>>) {
    let bytes = std::fs::read(path).unwrap();
    let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut tensors: Vec<Owned> = st
        .tensors()
        .into_iter()
        .map(|(name, v)| Owned {
            name,
            dtype: v.dtype(),
            shape: v.shape().to_vec(),
            bytes: v.data().to_vec(),
        })
        .collect();
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    (tensors, meta.metadata().clone())
}

fn write(path: &Path, tensors: &[Owned], meta: Option<HashMap<String, String>>) {
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|t| {
            (
                t.name.clone(),
                TensorView::new(t.dtype, t.shape.clone(), &t.bytes).unwrap(),
            )
        })
        .collect();
    std::fs::write(path, safetensors::serialize(views, meta).unwrap()).unwrap();
}

fn f32s(t: &Owned) -> Vec<f32> {
    assert_eq!(t.dtype, Dtype::F32, "{}", t.name);
    t.bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

fn find<'a>(tensors: &'a [Owned], name: &str) -> &'a Owned {
    tensors
        .iter()
        .find(|t| t.name == name)
        .unwrap_or_else(|| panic!("no tensor `{name}`"))
}

/// Exports `m` and edits the file with `edit`.
fn edited(
    m: &Model,
    edit: impl FnOnce(&mut Vec<Owned>, &mut Option<HashMap<String, String>>),
) -> (PathBuf, TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("head.safetensors");
    export_torch(m, &path).unwrap();
    let (mut tensors, mut meta) = read(&path);
    edit(&mut tensors, &mut meta);
    write(&path, &tensors, meta);
    (path, dir)
}

/// Exports `m`, edits the file with `edit`, and returns the import's error.
fn import_err(
    m: &Model,
    edit: impl FnOnce(&mut Vec<Owned>, &mut Option<HashMap<String, String>>),
) -> (TorchError, PathBuf, TempDir) {
    let (path, dir) = edited(m, edit);
    let err = match import_torch(&path, None) {
        Err(e) => e,
        Ok(_) => panic!("import succeeded"),
    };
    (err, path, dir)
}

fn round_trip(spec: HeadSpec) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("head.safetensors");
    let m = model(spec, 7);
    export_torch(&m, &path).unwrap();
    assert!(!dir.path().join("head.safetensors.tmp").exists());
    let back = import_torch(&path, None).unwrap();
    assert_eq!(back.spec, m.spec);
    assert_eq!(back.params.len(), m.params.len());
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&back.params), bits(&m.params));
    // Every tensor under its PyTorch name with its shape, and nothing else but the buffers.
    let (tensors, meta) = read(&path);
    let meta = meta.unwrap();
    assert_eq!(meta.get("format").map(String::as_str), Some("pt"));
    let json: HeadSpec = serde_json::from_str(&meta[SPEC_KEY]).unwrap();
    assert_eq!(json, m.spec);
    let mut expected: Vec<(String, Vec<usize>)> = m
        .spec
        .tensors()
        .unwrap()
        .iter()
        .map(|t| (t.to_string(), t.dims().to_vec()))
        .collect();
    if m.spec.kind == HeadKind::Heatmap {
        expected.push((TRANS_CENTERS.into(), vec![m.spec.trans_bins(), 3]));
        if m.spec.rot_grid.is_some() {
            expected.push((ROT_CENTERS.into(), vec![m.spec.rot_bins(), 3]));
        }
    }
    expected.sort();
    let found: Vec<(String, Vec<usize>)> = tensors
        .iter()
        .map(|t| (t.name.clone(), t.shape.clone()))
        .collect();
    assert_eq!(found, expected);
    assert!(tensors.iter().all(|t| t.dtype == Dtype::F32));
    // Each tensor holds its slice of the payload.
    for t in m.spec.tensors().unwrap().iter() {
        let got = f32s(find(&tensors, &t.to_string()));
        assert_eq!(bits(&got), bits(&m.params[t.offset..t.offset + t.len()]));
    }
}

#[test]
fn round_trip_heatmap_with_rotation_per_slot() {
    round_trip(heatmap());
}

#[test]
fn round_trip_heatmap_with_rotation_per_observation() {
    round_trip(spec(
        HeadKind::Heatmap,
        ActionLayout::XYZ_RPY_G,
        InputMode::PerObservation,
    ));
}

#[test]
fn round_trip_heatmap_without_rotation() {
    round_trip(spec(
        HeadKind::Heatmap,
        ActionLayout::XYZ_G,
        InputMode::PerSlot,
    ));
    round_trip(spec(
        HeadKind::Heatmap,
        ActionLayout::XYZ_G,
        InputMode::PerObservation,
    ));
}

#[test]
fn round_trip_heatmap_without_gripper_and_two_gripper_bins() {
    round_trip(spec(
        HeadKind::Heatmap,
        "xyz rpy".parse().unwrap(),
        InputMode::PerSlot,
    ));
    let mut s = heatmap();
    s.grip_bins = 2;
    round_trip(s);
}

#[test]
fn round_trip_standardizing_heads() {
    // `input_norm.weight` / `.bias` go out and come back under their names, both head kinds.
    for (kind, input) in [
        (HeadKind::Heatmap, InputMode::PerObservation),
        (HeadKind::Regression, InputMode::PerSlot),
    ] {
        let s = spec(kind, ActionLayout::XYZ_RPY_G, input)
            .into_builder()
            .input_norm(true)
            .build()
            .unwrap();
        round_trip(s);
    }
}

#[test]
fn round_trip_regression() {
    round_trip(spec(
        HeadKind::Regression,
        ActionLayout::XYZ_RPY_G,
        InputMode::PerSlot,
    ));
    round_trip(spec(
        HeadKind::Regression,
        ActionLayout::XYZ_G,
        InputMode::PerObservation,
    ));
}

#[test]
fn published_heatmap_names_and_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("head.safetensors");
    let s = heatmap();
    let (h, d, th, rh, bins) = (6, 10, 7, 5, 4 * 3 * 2);
    export_torch(&model(s.clone(), 1), &path).unwrap();
    let (tensors, _) = read(&path);
    let shape = |name: &str| find(&tensors, name).shape.clone();
    assert_eq!(shape("trunk.0.weight"), [h]);
    assert_eq!(shape("trunk.0.bias"), [h]);
    assert_eq!(shape("trunk.1.weight"), [d, h]);
    assert_eq!(shape("trunk.1.bias"), [d]);
    assert_eq!(shape("trunk.3.ffn.0.weight"), [d]);
    assert_eq!(shape("trunk.3.ffn.1.weight"), [d, d]);
    assert_eq!(shape("trunk.4.ffn.1.bias"), [d]);
    assert_eq!(shape("trans_head.0.weight"), [th, d]);
    assert_eq!(shape("trans_head.2.weight"), [bins, th]);
    assert_eq!(shape("trans_head.2.bias"), [bins]);
    assert_eq!(shape("rot_head.0.weight"), [rh, d]);
    assert_eq!(shape("rot_head.2.weight"), [27, rh]);
    assert_eq!(shape("grip_head.weight"), [1, d]);
    assert_eq!(shape("grip_head.bias"), [1]);
    assert!(!tensors.iter().any(|t| t.name == "slot_embed.weight"));

    // Bin centers: row-major flat order, row 0 at (lo, lo, lo), the last row at (hi, hi, hi).
    let tc = find(&tensors, TRANS_CENTERS);
    assert_eq!(tc.shape, [bins, 3]);
    let c = f32s(tc);
    assert_eq!(c[..3], [-1.2, -1.2, -1.2]);
    assert_eq!(c[c.len() - 3..], [1.2, 1.2, 1.2]);
    // flat 1 = (0, 0, 1): only z moves; flat 2 = (0, 1, 0).
    assert_eq!(c[3..6], [-1.2, -1.2, 1.2]);
    assert_eq!(c[6..9], [-1.2, 0.0, -1.2]);
    for (i, row) in c.chunks_exact(3).enumerate() {
        assert_eq!(row, s.trans_grid.center(i).unwrap());
    }
    let rc = find(&tensors, ROT_CENTERS);
    assert_eq!(rc.shape, [27, 3]);
    let r = f32s(rc);
    assert_eq!(r[..3], [-1.0, -1.0, -1.0]);
    assert_eq!(r[r.len() - 3..], [1.0, 1.0, 1.0]);

    // Per observation adds the slot embedding, [T, H].
    let p = spec(
        HeadKind::Heatmap,
        ActionLayout::XYZ_RPY_G,
        InputMode::PerObservation,
    );
    export_torch(&model(p, 1), &path).unwrap();
    let (tensors, _) = read(&path);
    assert_eq!(find(&tensors, "slot_embed.weight").shape, [3, h]);
}

#[test]
fn published_regression_names_and_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("head.safetensors");
    let s = spec(
        HeadKind::Regression,
        ActionLayout::XYZ_RPY_G,
        InputMode::PerSlot,
    );
    export_torch(&model(s, 1), &path).unwrap();
    let (tensors, _) = read(&path);
    let names: Vec<&str> = tensors.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "model.fc1.bias",
            "model.fc1.weight",
            "model.fc2.bias",
            "model.fc2.weight",
            "model.layer_norm1.bias",
            "model.layer_norm1.weight",
            "model.layer_norm2.bias",
            "model.layer_norm2.weight",
            "model.mlp_resnet_blocks.0.ffn.0.bias",
            "model.mlp_resnet_blocks.0.ffn.0.weight",
            "model.mlp_resnet_blocks.0.ffn.1.bias",
            "model.mlp_resnet_blocks.0.ffn.1.weight",
            "model.mlp_resnet_blocks.1.ffn.0.bias",
            "model.mlp_resnet_blocks.1.ffn.0.weight",
            "model.mlp_resnet_blocks.1.ffn.1.bias",
            "model.mlp_resnet_blocks.1.ffn.1.weight",
        ]
    );
    assert_eq!(find(&tensors, "model.fc1.weight").shape, [10, 6]);
    assert_eq!(find(&tensors, "model.layer_norm1.weight").shape, [6]);
    assert_eq!(
        find(&tensors, "model.mlp_resnet_blocks.1.ffn.1.weight").shape,
        [10, 10]
    );
    assert_eq!(find(&tensors, "model.fc2.weight").shape, [7, 10]);
}

#[test]
fn foreign_state_dict_with_spec_override() {
    // A PyTorch-saved state_dict: no metadata, no buffers.
    let m = model(heatmap(), 3);
    let (err, path, _dir) = import_err(&m, |tensors, meta| {
        *meta = None;
        tensors.retain(|t| t.name != TRANS_CENTERS && t.name != ROT_CENTERS);
    });
    assert!(matches!(err, TorchError::MissingSpec { .. }), "{err}");
    assert_eq!(
        err.to_string(),
        format!(
            "{}: no `actionmap_spec` metadata (a foreign state_dict?): pass the head's spec to \
             import it",
            path.display()
        )
    );
    let back = import_torch(&path, Some(heatmap())).unwrap();
    assert_eq!(back.spec, m.spec);
    assert_eq!(back.params, m.params);
}

#[test]
fn override_takes_precedence_over_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("head.safetensors");
    let m = model(heatmap(), 3);
    export_torch(&m, &path).unwrap();
    let mut s = heatmap();
    s.decoder = actionmap_core::ABLATION[0];
    s.sigma_trans = 0.5;
    let back = import_torch(&path, Some(s.clone())).unwrap();
    assert_eq!(back.spec, s);
    assert_eq!(back.params, m.params);
    // An override with other shapes is checked against the file like any spec.
    let mut wider = heatmap();
    wider.hidden = 11;
    let err = import_torch(&path, Some(wider)).err().unwrap();
    assert!(matches!(err, TorchError::Shape { .. }), "{err}");
}

#[test]
fn half_precision_tensors_are_widened() {
    let m = model(heatmap(), 5);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("head.safetensors");
    export_torch(&m, &path).unwrap();
    let (mut tensors, meta) = read(&path);
    let mut expected = m.params.clone();
    for (k, t) in m.spec.tensors().unwrap().iter().enumerate() {
        let o = tensors
            .iter_mut()
            .find(|o| o.name == t.to_string())
            .unwrap();
        // f32::MAX would round to infinity in either format; keep the values in range.
        let v: Vec<f32> = f32s(o).iter().map(|x| x.clamp(-1e4, 1e4)).collect();
        let dst = &mut expected[t.offset..t.offset + t.len()];
        if k % 2 == 0 {
            o.dtype = Dtype::BF16;
            o.bytes = v
                .iter()
                .flat_map(|&x| half::bf16::from_f32(x).to_le_bytes())
                .collect();
            for (d, &x) in dst.iter_mut().zip(&v) {
                *d = half::bf16::from_f32(x).to_f32();
            }
        } else {
            o.dtype = Dtype::F16;
            o.bytes = v
                .iter()
                .flat_map(|&x| half::f16::from_f32(x).to_le_bytes())
                .collect();
            for (d, &x) in dst.iter_mut().zip(&v) {
                *d = half::f16::from_f32(x).to_f32();
            }
        }
    }
    write(&path, &tensors, meta);
    let back = import_torch(&path, None).unwrap();
    assert_eq!(back.params, expected);
}

#[test]
fn missing_tensor() {
    let m = model(heatmap(), 1);
    let (err, path, _dir) = import_err(&m, |t, _| t.retain(|t| t.name != "trunk.1.weight"));
    assert!(matches!(err, TorchError::Missing { .. }), "{err}");
    assert_eq!(
        err.to_string(),
        format!(
            "{}: missing tensor `trunk.1.weight` (expected shape [10, 6])",
            path.display()
        )
    );
}

#[test]
fn wrong_shape() {
    let m = model(heatmap(), 1);
    let (err, path, _dir) = import_err(&m, |t, _| {
        t.iter_mut()
            .find(|t| t.name == "trunk.1.weight")
            .unwrap()
            .shape = vec![6, 10];
    });
    assert!(matches!(err, TorchError::Shape { .. }), "{err}");
    assert_eq!(
        err.to_string(),
        format!(
            "{}: tensor `trunk.1.weight` has shape [6, 10], expected [10, 6]",
            path.display()
        )
    );
    // A rank-2 LayerNorm weight is refused too: PyTorch's is [H].
    let (err, _, _dir) = import_err(&m, |t, _| {
        t.iter_mut()
            .find(|t| t.name == "trunk.0.weight")
            .unwrap()
            .shape = vec![6, 1];
    });
    assert!(
        err.to_string()
            .ends_with("tensor `trunk.0.weight` has shape [6, 1], expected [6]"),
        "{err}"
    );
}

#[test]
fn wrong_dtype() {
    let m = model(heatmap(), 1);
    let (err, path, _dir) = import_err(&m, |t, _| {
        let o = t.iter_mut().find(|t| t.name == "grip_head.bias").unwrap();
        o.dtype = Dtype::I32;
    });
    assert!(matches!(err, TorchError::Dtype { .. }), "{err}");
    assert_eq!(
        err.to_string(),
        format!(
            "{}: tensor `grip_head.bias` has dtype I32, expected F32, BF16 or F16",
            path.display()
        )
    );
    let (err, _, _dir) = import_err(&m, |t, _| {
        let o = t.iter_mut().find(|t| t.name == "trunk.0.bias").unwrap();
        o.bytes = f32s(o)
            .iter()
            .flat_map(|&x| f64::from(x).to_le_bytes())
            .collect();
        o.dtype = Dtype::F64;
    });
    assert!(
        err.to_string()
            .ends_with("tensor `trunk.0.bias` has dtype F64, expected F32, BF16 or F16"),
        "{err}"
    );
}

#[test]
fn unexpected_tensors() {
    let m = model(heatmap(), 1);
    let (err, path, _dir) = import_err(&m, |t, _| {
        for name in ["extra.weight", "action_proj.bias"] {
            t.push(Owned {
                name: name.into(),
                dtype: Dtype::F32,
                shape: vec![2],
                bytes: vec![0; 8],
            });
        }
    });
    assert!(matches!(err, TorchError::Unexpected { .. }), "{err}");
    assert_eq!(
        err.to_string(),
        format!(
            "{}: unexpected tensor(s) `action_proj.bias`, `extra.weight` (not parameters of this \
             head)",
            path.display()
        )
    );
    // A regression head has no bin-center buffers: they are unexpected there.
    let r = model(
        spec(
            HeadKind::Regression,
            ActionLayout::XYZ_RPY_G,
            InputMode::PerSlot,
        ),
        1,
    );
    let (err, _, _dir) = import_err(&r, |t, _| {
        t.push(Owned {
            name: TRANS_CENTERS.into(),
            dtype: Dtype::F32,
            shape: vec![1, 3],
            bytes: vec![0; 12],
        });
    });
    assert!(
        err.to_string()
            .contains("unexpected tensor(s) `trans_centers`"),
        "{err}"
    );
}

#[test]
fn missing_spec_and_invalid_spec_metadata() {
    let m = model(heatmap(), 1);
    // Metadata without the key.
    let (err, _, _dir) = import_err(&m, |_, meta| {
        meta.as_mut().unwrap().remove(SPEC_KEY);
    });
    assert!(matches!(err, TorchError::MissingSpec { .. }), "{err}");
    // Not JSON.
    let (err, path, _dir) = import_err(&m, |_, meta| {
        meta.as_mut()
            .unwrap()
            .insert(SPEC_KEY.into(), "not json".into());
    });
    assert!(matches!(err, TorchError::InvalidSpec { .. }), "{err}");
    assert!(
        err.to_string().starts_with(&format!(
            "{}: metadata `actionmap_spec` is not a valid head spec: expected",
            path.display()
        )),
        "{err}"
    );
    // JSON of a spec the core refuses (chunk 0).
    let mut bad = heatmap();
    bad.chunk = 0;
    let json = serde_json::to_string(&bad).unwrap();
    let (err, _, _dir) = import_err(&m, |_, meta| {
        meta.as_mut().unwrap().insert(SPEC_KEY.into(), json);
    });
    assert!(matches!(err, TorchError::InvalidSpec { .. }), "{err}");
    assert!(err.to_string().contains("chunk"), "{err}");
    // An invalid override is a spec error too.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("head.safetensors");
    export_torch(&m, &path).unwrap();
    let err = import_torch(&path, Some(bad)).err().unwrap();
    assert!(matches!(err, TorchError::Spec { .. }), "{err}");
    assert!(
        err.to_string()
            .starts_with(&format!("{}: invalid head: ", path.display())),
        "{err}"
    );
}

#[test]
fn non_finite_values() {
    let m = model(heatmap(), 1);
    let (err, path, _dir) = import_err(&m, |t, _| {
        let o = t
            .iter_mut()
            .find(|t| t.name == "trans_head.2.weight")
            .unwrap();
        o.bytes[4 * 5..4 * 6].copy_from_slice(&f32::NAN.to_le_bytes());
    });
    assert!(
        matches!(err, TorchError::NonFinite { index: 5, .. }),
        "{err}"
    );
    assert_eq!(
        err.to_string(),
        format!(
            "{}: tensor `trans_head.2.weight` has a non-finite value NaN at flat index 5",
            path.display()
        )
    );
    // Infinity in a bf16 tensor.
    let (err, _, _dir) = import_err(&m, |t, _| {
        let o = t.iter_mut().find(|t| t.name == "trunk.0.bias").unwrap();
        o.dtype = Dtype::BF16;
        o.bytes = (0..6)
            .flat_map(|i| {
                half::bf16::from_f32(if i == 2 { f32::INFINITY } else { 0.5 }).to_le_bytes()
            })
            .collect();
    });
    assert!(
        err.to_string()
            .ends_with("tensor `trunk.0.bias` has a non-finite value inf at flat index 2"),
        "{err}"
    );
    // Export refuses a diverged model rather than write a file import would refuse.
    let mut bad = m.clone();
    let t = bad.spec.tensors().unwrap()[2];
    bad.params[t.offset + 1] = f32::NEG_INFINITY;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("head.safetensors");
    let err = export_torch(&bad, &path).err().unwrap();
    assert_eq!(
        err.to_string(),
        format!(
            "{}: tensor `trunk.1.weight` has a non-finite value -inf at flat index 1",
            path.display()
        )
    );
    assert!(!path.exists());
}

#[test]
fn center_buffers_must_match_the_grid() {
    let m = model(heatmap(), 1);
    let (err, path, _dir) = import_err(&m, |t, _| {
        let o = t.iter_mut().find(|t| t.name == TRANS_CENTERS).unwrap();
        o.bytes[12..16].copy_from_slice(&0.5f32.to_le_bytes());
    });
    assert!(matches!(err, TorchError::Centers { row: 1, .. }), "{err}");
    assert_eq!(
        err.to_string(),
        format!(
            "{}: buffer `trans_centers` row 1 is [0.5, -1.2, 1.2], but the spec's grid puts that \
             bin at [-1.2, -1.2, 1.2]",
            path.display()
        )
    );
    let (err, _, _dir) = import_err(&m, |t, _| {
        let o = t.iter_mut().find(|t| t.name == ROT_CENTERS).unwrap();
        o.shape = vec![9, 9];
    });
    assert!(
        err.to_string()
            .ends_with("tensor `rot_centers` has shape [9, 9], expected [27, 3]"),
        "{err}"
    );
    // Slightly different rounding (PyTorch's linspace) is accepted, and so are absent buffers.
    let (path, _dir) = edited(&m, |t, _| {
        let o = t.iter_mut().find(|t| t.name == TRANS_CENTERS).unwrap();
        let v: Vec<f32> = f32s(o).iter().map(|x| x * (1.0 + 1e-6)).collect();
        o.bytes = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        t.retain(|t| t.name != ROT_CENTERS);
    });
    assert_eq!(import_torch(&path, None).unwrap().params, m.params);
}

#[test]
fn io_and_format_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope.safetensors");
    let err = import_torch(&missing, None).err().unwrap();
    assert!(
        matches!(err, TorchError::File(DataError::Io { .. })),
        "{err}"
    );
    assert!(
        err.to_string()
            .starts_with(&format!("{}: ", missing.display())),
        "{err}"
    );

    let garbage = dir.path().join("garbage.safetensors");
    std::fs::write(&garbage, b"definitely not safetensors").unwrap();
    let err = import_torch(&garbage, None).err().unwrap();
    assert!(
        matches!(err, TorchError::File(DataError::Format { .. })),
        "{err}"
    );
    assert!(
        err.to_string().starts_with(&format!(
            "{}: not a valid safetensors file: ",
            garbage.display()
        )),
        "{err}"
    );

    // Exporting under a regular file cannot create the folder.
    let blocker = dir.path().join("file");
    std::fs::write(&blocker, b"x").unwrap();
    let out = blocker.join("head.safetensors");
    let err = export_torch(&model(heatmap(), 1), &out).err().unwrap();
    assert!(
        matches!(err, TorchError::File(DataError::Io { .. })),
        "{err}"
    );
    assert!(
        err.to_string().starts_with(&format!("{}: ", out.display())),
        "{err}"
    );

    // A model whose parameters do not fit its spec.
    let mut m = model(heatmap(), 1);
    m.params.pop();
    let err = export_torch(&m, &dir.path().join("short.safetensors"))
        .err()
        .unwrap();
    assert!(matches!(err, TorchError::Spec { .. }), "{err}");
}

#[test]
fn export_overwrites_atomically() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("head.safetensors");
    export_torch(&model(heatmap(), 1), &path).unwrap();
    let m2 = model(heatmap(), 2);
    export_torch(&m2, &path).unwrap();
    assert_eq!(import_torch(&path, None).unwrap().params, m2.params);
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, ["head.safetensors"]);
}
