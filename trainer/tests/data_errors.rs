//! The features file: every `DataError` with its message, the half-precision and
//! per-observation readers, and the train / validation split.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use actionmap_core::ActionLayout;
use actionmap_host::{DataError, Dataset};
use actionmap_trainer::spec::layout_of;
use actionmap_trainer::split::split;
use actionmap_trainer::TrainError;
use common::{f32s, f64s, i32s, i64s, values, write, T};
use safetensors::tensor::Dtype;
use tempfile::TempDir;

const N: usize = 5;
const TT: usize = 3;
const H: usize = 4;
const D: usize = 4;

fn features() -> T {
    f32s("features", &[N, TT, H], &values(N * TT * H, 1))
}

fn actions() -> T {
    f32s("actions", &[N, TT, D], &values(N * TT * D, 2))
}

/// Opens a file made of `tensors` and returns the error and its message.
fn open_err(
    dir: &TempDir,
    name: &str,
    tensors: &[T],
    meta: &[(&str, &str)],
) -> (DataError, String) {
    let path = dir.path().join(name);
    write(&path, tensors, meta);
    let err = match Dataset::open(&path) {
        Ok(_) => panic!("{name}: opened"),
        Err(e) => e,
    };
    let msg = err.to_string();
    assert!(
        msg.starts_with(&path.display().to_string()),
        "{name}: message does not name the file: {msg}"
    );
    (err, msg)
}

fn contains(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "{msg:?} does not contain {p:?}");
    }
}

#[test]
fn a_valid_file_opens() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ok.safetensors");
    write(
        &path,
        &[
            features(),
            actions(),
            i64s("task", &[0, 0, 1, 1, 2]),
            i32s("episode", &[N], &[4, 4, 5, 6, 6]),
        ],
        &[("layout", "xyz g"), ("gripper_open", "0.5")],
    );
    let ds = Dataset::open(&path).unwrap();
    assert_eq!((ds.n, ds.t, ds.h, ds.d, ds.per_slot), (N, TT, H, D, true));
    assert_eq!(ds.task, [0, 0, 1, 1, 2]);
    assert_eq!(ds.episode, [4, 4, 5, 6, 6]);
    assert_eq!(ds.feature_row_len(), TT * H);
    let f = values(N * TT * H, 1);
    let mut row = vec![0.0; TT * H];
    for i in 0..N {
        ds.features_of(i, &mut row);
        assert_eq!(row, f[i * TT * H..][..TT * H]);
    }
    let a = values(N * TT * D, 2);
    assert_eq!(ds.all_actions(), a);
    assert_eq!(ds.actions_of(3), a[3 * TT * D..][..TT * D]);
    assert_eq!(layout_of(&ds, None).unwrap(), ActionLayout::XYZ_G);
    assert_eq!(ds.meta::<f32>("gripper_open").unwrap(), Some(0.5));
    assert_eq!(ds.meta::<f32>("gripper_close").unwrap(), None);
}

#[test]
fn absent_task_and_episode_default() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ok.safetensors");
    write(&path, &[features(), actions()], &[]);
    let ds = Dataset::open(&path).unwrap();
    assert_eq!(ds.task, vec![0; N]);
    assert_eq!(ds.episode, (0..N as i64).collect::<Vec<_>>());
    // D = 4 without metadata infers `xyz g`.
    assert_eq!(layout_of(&ds, None).unwrap(), ActionLayout::XYZ_G);
}

#[test]
fn missing_tensors() {
    let dir = tempfile::tempdir().unwrap();
    let (e, msg) = open_err(&dir, "nofeat.safetensors", &[actions()], &[]);
    assert!(matches!(
        e,
        DataError::Missing {
            tensor: "features",
            ..
        }
    ));
    contains(&msg, &["missing tensor `features`", "[N, T, H] or [N, H]"]);
    let (e, msg) = open_err(&dir, "noact.safetensors", &[features()], &[]);
    assert!(matches!(
        e,
        DataError::Missing {
            tensor: "actions",
            ..
        }
    ));
    contains(&msg, &["missing tensor `actions`", "[N, T, D] f32"]);
}

#[test]
fn wrong_dtypes() {
    let dir = tempfile::tempdir().unwrap();
    let ints = i32s("features", &[N, TT, H], &vec![1; N * TT * H]);
    let (e, msg) = open_err(&dir, "f_i32.safetensors", &[ints, actions()], &[]);
    assert!(matches!(
        e,
        DataError::Dtype {
            tensor: "features",
            ..
        }
    ));
    contains(&msg, &["`features`", "dtype I32", "F32, BF16 or F16"]);

    let a64 = f64s("actions", &[N, TT, D], &vec![0.0; N * TT * D]);
    let (e, msg) = open_err(&dir, "a_f64.safetensors", &[features(), a64], &[]);
    assert!(matches!(
        e,
        DataError::Dtype {
            tensor: "actions",
            ..
        }
    ));
    contains(&msg, &["`actions`", "dtype F64", "expected F32"]);

    let task = f32s("task", &[N], &[0.0; N]);
    let (e, msg) = open_err(
        &dir,
        "t_f32.safetensors",
        &[features(), actions(), task],
        &[],
    );
    assert!(matches!(e, DataError::Dtype { tensor: "task", .. }));
    contains(&msg, &["`task`", "dtype F32", "I64 or I32"]);

    let ep = f64s("episode", &[N], &[0.0; N]);
    let (e, msg) = open_err(&dir, "e_f64.safetensors", &[features(), actions(), ep], &[]);
    assert!(matches!(
        e,
        DataError::Dtype {
            tensor: "episode",
            ..
        }
    ));
    contains(&msg, &["`episode`", "dtype F64", "I64 or I32"]);
}

#[test]
fn inconsistent_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let f = f32s("features", &[N + 1, TT, H], &values((N + 1) * TT * H, 3));
    let (e, msg) = open_err(&dir, "f_n.safetensors", &[f, actions()], &[]);
    assert!(matches!(
        e,
        DataError::Shape {
            tensor: "features",
            ..
        }
    ));
    contains(
        &msg,
        &[
            "`features` has shape [6, 3, 4]",
            "[5, 3, H] or [5, H] to match `actions` [5, 3, 4]",
        ],
    );

    let f = f32s("features", &[N, TT + 1, H], &values(N * (TT + 1) * H, 3));
    let (e, _) = open_err(&dir, "f_t.safetensors", &[f, actions()], &[]);
    assert!(matches!(
        e,
        DataError::Shape {
            tensor: "features",
            ..
        }
    ));

    let f = f32s("features", &[N, TT, H, 1], &values(N * TT * H, 3));
    let (e, _) = open_err(&dir, "f_rank4.safetensors", &[f, actions()], &[]);
    assert!(matches!(
        e,
        DataError::Shape {
            tensor: "features",
            ..
        }
    ));

    let f = f32s("features", &[N, 0], &[]);
    let (e, _) = open_err(&dir, "f_h0.safetensors", &[f, actions()], &[]);
    assert!(matches!(
        e,
        DataError::Shape {
            tensor: "features",
            ..
        }
    ));

    let a = f32s("actions", &[N, TT * D], &values(N * TT * D, 2));
    let (e, msg) = open_err(&dir, "a_rank2.safetensors", &[features(), a], &[]);
    assert!(matches!(
        e,
        DataError::Shape {
            tensor: "actions",
            ..
        }
    ));
    contains(
        &msg,
        &["`actions` has shape [5, 12]", "[N, T, D] with N, T, D > 0"],
    );

    let a = f32s("actions", &[0, TT, D], &[]);
    let f = f32s("features", &[0, TT, H], &[]);
    let (e, _) = open_err(&dir, "a_empty.safetensors", &[f, a], &[]);
    assert!(matches!(
        e,
        DataError::Shape {
            tensor: "actions",
            ..
        }
    ));

    let ep = i64s("episode", &[0; N - 1]);
    let (e, msg) = open_err(
        &dir,
        "ep_short.safetensors",
        &[features(), actions(), ep],
        &[],
    );
    assert!(matches!(
        e,
        DataError::Shape {
            tensor: "episode",
            ..
        }
    ));
    contains(&msg, &["`episode` has shape [4]", "expected [5]"]);

    let task = i64s("task", &[0; N + 1]);
    let (e, msg) = open_err(
        &dir,
        "task_long.safetensors",
        &[features(), actions(), task],
        &[],
    );
    assert!(matches!(e, DataError::Shape { tensor: "task", .. }));
    contains(&msg, &["`task` has shape [6]", "expected [5]"]);
}

#[test]
fn non_finite_values_name_tensor_and_index() {
    let dir = tempfile::tempdir().unwrap();
    let mut f = values(N * TT * H, 1);
    f[(2 * TT + 1) * H + 3] = f32::NAN;
    let (e, msg) = open_err(
        &dir,
        "f_nan.safetensors",
        &[f32s("features", &[N, TT, H], &f), actions()],
        &[],
    );
    match e {
        DataError::NonFinite {
            tensor: "features",
            ref index,
            value,
            ..
        } => {
            assert_eq!(index, &[2, 1, 3]);
            assert!(value.is_nan());
        }
        ref e => panic!("{e:?}"),
    }
    contains(
        &msg,
        &["`features`", "non-finite value NaN", "index [2, 1, 3]"],
    );

    // Per-observation features: a 2-D index.
    let mut f = values(N * H, 1);
    f[3 * H + 2] = f32::NEG_INFINITY;
    let (_, msg) = open_err(
        &dir,
        "f2_inf.safetensors",
        &[f32s("features", &[N, H], &f), actions()],
        &[],
    );
    contains(&msg, &["`features`", "-inf", "index [3, 2]"]);

    // Half-precision features are checked too.
    let mut f: Vec<u16> = values(N * TT * H, 1)
        .iter()
        .map(|&v| half::bf16::from_f32(v).to_bits())
        .collect();
    f[(4 * TT + 2) * H] = half::bf16::INFINITY.to_bits();
    let t = T {
        name: "features".into(),
        dtype: Dtype::BF16,
        shape: vec![N, TT, H],
        bytes: f.iter().flat_map(|x| x.to_le_bytes()).collect(),
    };
    let (_, msg) = open_err(&dir, "bf16_inf.safetensors", &[t, actions()], &[]);
    contains(&msg, &["`features`", "inf", "index [4, 2, 0]"]);

    let mut a = values(N * TT * D, 2);
    a[(4 * TT + 2) * D + 1] = f32::INFINITY;
    let (e, msg) = open_err(
        &dir,
        "a_inf.safetensors",
        &[features(), f32s("actions", &[N, TT, D], &a)],
        &[],
    );
    assert!(matches!(
        e,
        DataError::NonFinite {
            tensor: "actions",
            ..
        }
    ));
    contains(
        &msg,
        &["`actions`", "non-finite value inf", "index [4, 2, 1]"],
    );

    let mut a = values(N * TT * D, 2);
    a[0] = f32::NAN;
    let (_, msg) = open_err(
        &dir,
        "a_nan.safetensors",
        &[features(), f32s("actions", &[N, TT, D], &a)],
        &[],
    );
    contains(&msg, &["`actions`", "NaN", "index [0, 0, 0]"]);
}

#[test]
fn not_a_file_or_not_safetensors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("does-not-exist.safetensors");
    let e = Dataset::open(&missing).err().unwrap();
    assert!(matches!(e, DataError::Io { .. }));
    let msg = e.to_string();
    contains(&msg, &["does-not-exist.safetensors", "No such file"]);

    for (name, bytes) in [
        (
            "text.safetensors",
            b"this is not a safetensors file at all".to_vec(),
        ),
        ("empty.safetensors", Vec::new()),
        ("short.safetensors", vec![1, 2, 3]),
        // A header length pointing past the end.
        ("trunc.safetensors", {
            let mut b = 1000u64.to_le_bytes().to_vec();
            b.extend_from_slice(b"{}");
            b
        }),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let e = Dataset::open(&path).err().unwrap();
        assert!(matches!(e, DataError::Format { .. }), "{name}: {e:?}");
        contains(&e.to_string(), &[name, "not a valid safetensors file"]);
    }

    // A valid file cut short.
    let path = dir.path().join("cut.safetensors");
    write(&path, &[features(), actions()], &[]);
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
    let e = Dataset::open(&path).err().unwrap();
    assert!(matches!(e, DataError::Format { .. }), "{e:?}");
}

#[test]
fn bad_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("meta.safetensors");
    write(
        &path,
        &[features(), actions()],
        &[("layout", "xyz foo"), ("gripper_close", "closed")],
    );
    // Metadata is parsed when used, not on open.
    let ds = Dataset::open(&path).unwrap();
    let e = ds.meta::<ActionLayout>("layout").err().unwrap();
    assert!(matches!(e, DataError::Metadata { key: "layout", .. }));
    let msg = e.to_string();
    contains(
        &msg,
        &["meta.safetensors", "metadata `layout`", "\"xyz foo\""],
    );
    match layout_of(&ds, None) {
        Err(TrainError::Data(DataError::Metadata {
            key: "layout",
            value,
            ..
        })) => {
            assert_eq!(value, "xyz foo")
        }
        other => panic!("{:?}", other.map(|l| l.to_string())),
    }
    // An explicit layout overrides the metadata.
    assert_eq!(
        layout_of(&ds, Some(ActionLayout::XYZ_G)).unwrap(),
        ActionLayout::XYZ_G
    );
    let e = ds.meta::<f32>("gripper_close").err().unwrap();
    contains(&e.to_string(), &["metadata `gripper_close`", "\"closed\""]);

    // A layout that parses but does not fit D.
    let path = dir.path().join("meta7.safetensors");
    write(&path, &[features(), actions()], &[("layout", "xyz rpy g")]);
    let ds = Dataset::open(&path).unwrap();
    let e = layout_of(&ds, None).err().unwrap();
    assert!(matches!(e, TrainError::Config(_)));
    contains(&e.to_string(), &["xyz rpy g", "D = 4"]);
}

fn half_file(path: &Path, dtype: Dtype, f: &[f32], shape: &[usize]) {
    let bits: Vec<u16> = match dtype {
        Dtype::BF16 => f
            .iter()
            .map(|&v| half::bf16::from_f32(v).to_bits())
            .collect(),
        Dtype::F16 => f
            .iter()
            .map(|&v| half::f16::from_f32(v).to_bits())
            .collect(),
        _ => unreachable!(),
    };
    let t = T {
        name: "features".into(),
        dtype,
        shape: shape.to_vec(),
        bytes: bits.iter().flat_map(|x| x.to_le_bytes()).collect(),
    };
    write(path, &[t, actions()], &[]);
}

#[test]
fn bf16_and_f16_features_read_as_f32() {
    let dir = tempfile::tempdir().unwrap();
    let f: Vec<f32> = values(N * TT * H, 4).iter().map(|v| v * 3.0).collect();
    for dtype in [Dtype::BF16, Dtype::F16] {
        let path = dir.path().join(format!("{dtype:?}.safetensors"));
        half_file(&path, dtype, &f, &[N, TT, H]);
        let ds = Dataset::open(&path).unwrap();
        assert!(ds.per_slot);
        let mut row = vec![0.0; TT * H];
        for i in 0..N {
            ds.features_of(i, &mut row);
            for (j, (&got, &orig)) in row.iter().zip(&f[i * TT * H..]).enumerate() {
                let exact = match dtype {
                    Dtype::BF16 => half::bf16::from_f32(orig).to_f32(),
                    _ => half::f16::from_f32(orig).to_f32(),
                };
                assert_eq!(got, exact, "{dtype:?} sample {i} element {j}");
                let rel = if dtype == Dtype::BF16 { 1e-2 } else { 1e-3 };
                assert!((got - orig).abs() <= rel * orig.abs() + 1e-6);
            }
        }
    }
}

#[test]
fn per_observation_features() {
    let dir = tempfile::tempdir().unwrap();
    let f = values(N * H, 5);
    for dtype in [Dtype::F32, Dtype::F16] {
        let path = dir.path().join(format!("{dtype:?}.safetensors"));
        if dtype == Dtype::F32 {
            write(&path, &[f32s("features", &[N, H], &f), actions()], &[]);
        } else {
            half_file(&path, dtype, &f, &[N, H]);
        }
        let ds = Dataset::open(&path).unwrap();
        assert!(!ds.per_slot);
        assert_eq!((ds.n, ds.t, ds.h, ds.d), (N, TT, H, D));
        assert_eq!(ds.feature_row_len(), H);
        let mut row = vec![0.0; H];
        for i in 0..N {
            ds.features_of(i, &mut row);
            for (&got, &orig) in row.iter().zip(&f[i * H..][..H]) {
                assert!((got - orig).abs() <= 1e-3, "{dtype:?}: {got} vs {orig}");
            }
        }
        let g = actionmap_trainer::batch::gather(&ds, &[4, 1]);
        assert_eq!(g.rows, 2 * TT);
        assert_eq!(g.features.len(), 2 * H);
        assert_eq!(g.actions.len(), 2 * TT * D);
        assert_eq!(g.actions[..TT * D], ds.actions_of(4)[..]);
    }
}

/// Three tasks with 9, 4 and 1 episodes of 3 samples each, the episodes' samples interleaved
/// and the episode ids overlapping across tasks.
fn ids() -> (Vec<i64>, Vec<i64>) {
    let mut samples = Vec::new();
    for (task, eps) in [(0i64, 9i64), (1, 4), (2, 1)] {
        for e in 0..eps {
            for _ in 0..3 {
                samples.push((task, e + 10 * task % 20));
            }
        }
    }
    // A fixed interleaving.
    let mut order: Vec<usize> = (0..samples.len()).collect();
    order.sort_by_key(|&i| (i * 7919) % samples.len());
    order.iter().map(|&i| samples[i]).unzip()
}

fn episodes_of(task: &[i64], episode: &[i64], idx: &[usize]) -> BTreeSet<(i64, i64)> {
    idx.iter().map(|&i| (task[i], episode[i])).collect()
}

#[test]
fn split_keeps_episodes_apart_and_every_task_trained() {
    let (task, episode) = ids();
    let n_eps: BTreeMap<i64, usize> =
        episodes_of(&task, &episode, &(0..task.len()).collect::<Vec<_>>())
            .into_iter()
            .fold(BTreeMap::new(), |mut m, (t, _)| {
                *m.entry(t).or_default() += 1;
                m
            });
    assert_eq!(n_eps.values().copied().collect::<Vec<_>>(), [9, 4, 1]);
    for seed in 0..20 {
        for (val_fraction, fraction) in
            [(0.0, 1.0), (0.1, 1.0), (0.25, 0.5), (0.5, 0.2), (0.9, 0.01)]
        {
            let s = split(&task, &episode, val_fraction, fraction, seed);
            let (tr, va) = (
                episodes_of(&task, &episode, &s.train),
                episodes_of(&task, &episode, &s.val),
            );
            assert!(tr.is_disjoint(&va), "seed {seed}: {tr:?} / {va:?}");
            // Sorted, no duplicates, no sample in both.
            assert!(s.train.windows(2).all(|w| w[0] < w[1]));
            assert!(s.val.windows(2).all(|w| w[0] < w[1]));
            // Whole episodes: every sample of a chosen episode is in.
            for (i, (&t, &e)) in task.iter().zip(&episode).enumerate() {
                assert_eq!(tr.contains(&(t, e)), s.train.contains(&i));
                assert_eq!(va.contains(&(t, e)), s.val.contains(&i));
            }
            for (&t, &eps) in &n_eps {
                let n_val = va.iter().filter(|(tt, _)| *tt == t).count();
                let n_train = tr.iter().filter(|(tt, _)| *tt == t).count();
                let want_val = if eps > 1 {
                    ((eps as f64 * val_fraction).round() as usize).min(eps - 1)
                } else {
                    0
                };
                assert_eq!(
                    n_val, want_val,
                    "task {t} val ({val_fraction}, seed {seed})"
                );
                let rest = eps - n_val;
                let want_train = ((rest as f64 * fraction).ceil() as usize).max(1);
                assert_eq!(
                    n_train, want_train,
                    "task {t} train ({fraction}, seed {seed})"
                );
                assert!(n_train >= 1);
            }
            if fraction == 1.0 {
                assert_eq!(s.train.len() + s.val.len(), task.len());
            }
            // Same seed, same split.
            assert_eq!(split(&task, &episode, val_fraction, fraction, seed), s);
        }
    }
    // Different seeds choose different episodes.
    let splits: BTreeSet<Vec<usize>> = (0..10)
        .map(|seed| split(&task, &episode, 0.25, 1.0, seed).val)
        .collect();
    assert!(splits.len() > 5, "{splits:?}");
    // A single task with a single episode still trains.
    let s = split(&[3, 3], &[1, 1], 0.5, 0.1, 0);
    assert_eq!((s.train, s.val), (vec![0, 1], vec![]));
}
