//! Writes the seed corpora of the fuzz targets, then runs every seed through its target's
//! checks: `write_seeds [CORPUS_DIR]` (default `fuzz/corpus`), one folder per target.
//!
//! Seeds are generated rather than committed, so the repository holds no binary blobs and the
//! weights-file seeds always match the current format.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use actionmap_core::spec::HeadKind;
use actionmap_core::{
    format, ActionLayout, Axis, AxisNorm, Decoder, Grid3, HeadSpec, InputMode, ABLATION,
};
use actionmap_fuzz_harness::{observation, run, LogitsInput, TARGETS};
use actionmap_server::scan::MAX_DEPTH;
use actionmap_trainer::checkpoint::{self, State};
use actionmap_trainer::model::Model;
use actionmap_trainer::optim::AdamW;
use actionmap_trainer::stopping::{Stopping, Validation};
use actionmap_trainer::CurvePoint;
use rmpv::Value;
use safetensors::tensor::{Dtype, TensorView};

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

/// Deterministic small parameters.
fn params(n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i as u64 * 2_654_435_761 % 1000) as f32 / 1000.0 - 0.5) * 0.5)
        .collect()
}

/// A 7-D head with a periodic rotation grid, two gripper bins and per-observation input.
fn spec_7d() -> Result<HeadSpec> {
    let rot = Axis::new(-1.0, 1.0, 1)?.periodic(true);
    Ok(
        HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_RPY_G)
            .norm([AxisNorm::new(-0.5, 0.5)?; 7])
            .trans_shape([6, 6, 4])
            .rot_grid(Grid3::cube(rot, [4, 4, 4])?)
            .sigma_rot(0.2)
            .grip_bins(2)
            .decoder("softargmax:0.5".parse()?)
            .chunk(3)
            .input(InputMode::PerObservation)
            .input_dim(6)
            .widths(8, 1, 5, 4)
            .build()?,
    )
}

fn weights_seeds() -> Result<Vec<Vec<u8>>> {
    let minimal = HeadSpec::example()?
        .into_builder()
        .decoder(Decoder::Argmax)
        .widths(16, 0, 12, 0)
        .chunk(1)
        .build()?;
    // OpenVLA-OFT's L1 regression baseline (no gripper logits: the gripper is regressed).
    let regression = spec_7d()?
        .into_builder()
        .kind(HeadKind::Regression)
        .build()?;
    // A head that standardizes its input: a version-2 file.
    let standardized = spec_7d()?.into_builder().input_norm(true).build()?;
    let mut seeds = Vec::new();
    for spec in [
        HeadSpec::example()?,
        spec_7d()?,
        minimal,
        regression,
        standardized,
    ] {
        let p = params(spec.param_count()?);
        let mut file = vec![0u8; format::encoded_len(&spec)?];
        format::encode_into(&spec, &p, &mut file)?;
        // The same head as [header_len][header][payload], framed by the target.
        let header_len = u32::from_le_bytes(file[12..16].try_into()?) as usize;
        let mut framed = u16::try_from(header_len)?.to_le_bytes().to_vec();
        framed.extend_from_slice(&file[format::PREAMBLE..format::PREAMBLE + header_len]);
        framed.extend_from_slice(format::payload_bytes(&p));
        seeds.push(file);
        seeds.push(framed);
    }
    Ok(seeds)
}

fn logits_seeds() -> Vec<Vec<u8>> {
    let wave = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|i| 3.0 * (i as f32 * 0.37).sin() - 0.01 * i as f32)
            .collect()
    };
    let ties = |n: usize| -> Vec<f32> { (0..n).map(|i| (i % 7) as f32).collect() };
    let base = LogitsInput {
        kind: 0,
        family: 0,
        radius: 3,
        smooth: 2,
        ablation: 0,
        fast: false,
        small_scratch: false,
        k: 10,
        temperature: 1.0,
        bins: [4, 4, 2],
        periodic: [false; 3],
        pad_tenths: 2,
        bounds: None,
        logits: wave(32),
    };
    let cases = [
        base.clone(),
        LogitsInput {
            kind: 1,
            fast: true,
            temperature: 0.3,
            bins: [3, 5, 2],
            periodic: [false, false, true],
            logits: wave(30),
            ..base.clone()
        },
        LogitsInput {
            kind: 2,
            k: 3,
            bins: [16, 1, 1],
            logits: ties(16),
            ..base.clone()
        },
        LogitsInput {
            kind: 3,
            small_scratch: true,
            bins: [8, 8, 8],
            logits: wave(512),
            ..base.clone()
        },
        LogitsInput {
            small_scratch: true,
            k: 16,
            bins: [16, 16, 1],
            logits: ties(256),
            ..base.clone()
        },
        LogitsInput {
            k: 5,
            bins: [6, 6, 6],
            periodic: [true; 3],
            bounds: Some((0.0, 360.0)),
            logits: wave(216),
            ..base.clone()
        },
        LogitsInput {
            kind: 1,
            temperature: 0.1,
            bins: [16, 16, 16],
            logits: wave(4096),
            ..base.clone()
        },
        LogitsInput {
            family: 1,
            k: 64,
            bins: [12, 12, 6],
            logits: wave(864),
            ..base.clone()
        },
        LogitsInput {
            family: 2,
            k: 32,
            radius: 6,
            smooth: 6,
            bins: [8, 8, 4],
            periodic: [true, false, false],
            logits: ties(256),
            ..base.clone()
        },
        LogitsInput {
            family: 3,
            small_scratch: true,
            k: 16,
            radius: 7,
            smooth: 7,
            bins: [16, 16, 1],
            logits: wave(256),
            ..base.clone()
        },
    ];
    // Each decoder of the ablation picked once, beside the default.
    let ablation = (0u8..).take(ABLATION.len()).map(|ablation| LogitsInput {
        ablation,
        ..base.clone()
    });
    cases
        .into_iter()
        .chain(ablation)
        .map(|c| c.to_bytes())
        .collect()
}

fn spec_seeds() -> Vec<Vec<u8>> {
    let mut texts: Vec<String> = ABLATION.iter().map(|d| d.to_string()).collect();
    for s in [
        "topk:10:1.0:fast",
        "softargmax",
        "softargmax:0.5:fast",
        "mean:1",
        " argmax ",
        "mode:64:0.3:1.0",
        "mode:10:0.2:fast",
        "chain:64:0.3:0.2:1.0",
        "chain:32:0.25:0.1:carry",
        "chain:32:0.25:0.1:0.5:ensemble:fast",
        "xyz rpy g",
        "xyz g",
        "rpy xyz",
        "g  xyz\trpy",
    ] {
        texts.push(s.to_owned());
    }
    texts.into_iter().map(String::into_bytes).collect()
}

/// msgpack bytes of `v`.
fn pack(v: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    // Writing into a Vec cannot fail.
    let _ = rmpv::encode::write_value(&mut out, v);
    out
}

/// Observations as openpi's client packs them, valid in every dtype, and a few refusals.
fn observation_seeds() -> Vec<Vec<u8>> {
    let h = observation::spec().feature_len();
    let floats: Vec<f64> = (0..h).map(|i| (i as f64 * 0.7).sin()).collect();
    let b = |s: &str| Value::Binary(s.as_bytes().to_vec());
    let array = |dtype: &str, data: Vec<u8>, shape: &[usize]| {
        Value::Map(vec![
            (b("__ndarray__"), Value::Boolean(true)),
            (b("data"), Value::Binary(data)),
            (b("dtype"), Value::from(dtype)),
            (
                b("shape"),
                Value::Array(shape.iter().map(|&d| Value::from(d as u64)).collect()),
            ),
        ])
    };
    let obs = |v: Value| {
        pack(&Value::Map(vec![
            (Value::from("image"), Value::Binary(vec![7; 24])),
            (Value::from(observation::KEY), v),
            (Value::from("prompt"), Value::from("pick up the block")),
        ]))
    };
    let f4: Vec<u8> = floats
        .iter()
        .flat_map(|&x| (x as f32).to_le_bytes())
        .collect();
    let f4be: Vec<u8> = floats
        .iter()
        .flat_map(|&x| (x as f32).to_be_bytes())
        .collect();
    let f8: Vec<u8> = floats.iter().flat_map(|&x| x.to_le_bytes()).collect();
    let f2: Vec<u8> = floats
        .iter()
        .flat_map(|&x| half::f16::from_f64(x).to_le_bytes())
        .collect();
    let mut nan = f4.clone();
    nan[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
    // Valid features beside a value that makes the message `levels` containers deep (the
    // observation map the first): the server reads MAX_DEPTH levels and refuses one more.
    let nested = |levels: usize| {
        let mut deep = Value::from("deep");
        for _ in 1..levels {
            deep = Value::Array(vec![deep]);
        }
        pack(&Value::Map(vec![
            (
                Value::from(observation::KEY),
                array("<f4", f4.clone(), &[h]),
            ),
            (Value::from("history"), deep),
        ]))
    };
    vec![
        obs(array("<f4", f4.clone(), &[h])),
        obs(array(">f4", f4be, &[h])),
        obs(array("<f8", f8, &[h])),
        obs(array("<f2", f2, &[h])),
        obs(array("<f4", nan, &[h])),
        obs(array("<f4", f4.clone(), &[1, h])),
        obs(array("<i8", vec![0; 8 * h], &[h])),
        obs(Value::Array(vec![Value::Nil; 64])),
        obs(Value::Map(vec![(b("__npgeneric__"), Value::Boolean(true))])),
        pack(&Value::Array(vec![Value::from(1), Value::F32(0.5)])),
        nested(MAX_DEPTH),
        nested(MAX_DEPTH + 1),
    ]
}

/// A features file of `n` samples: per-slot f32 or per-observation bf16 features, with ids.
fn features_file_seed(n: usize, per_slot: bool, ids: bool) -> Result<Vec<u8>> {
    let (t, h, d) = (2usize, 3usize, 4usize);
    let feats: Vec<f32> = (0..n * if per_slot { t * h } else { h })
        .map(|i| (i as f32 * 0.3).cos())
        .collect();
    let actions: Vec<f32> = (0..n * t * d).map(|i| (i as f32 * 0.11).sin()).collect();
    let bf16: Vec<u8> = feats
        .iter()
        .flat_map(|&x| half::bf16::from_f32(x).to_le_bytes())
        .collect();
    let task: Vec<u8> = (0..n as i64).flat_map(|i| (i % 2).to_le_bytes()).collect();
    let episode: Vec<u8> = (0..n as i32).flat_map(|i| (i / 2).to_le_bytes()).collect();
    let mut tensors = vec![
        (
            "actions",
            TensorView::new(Dtype::F32, vec![n, t, d], bytemuck::cast_slice(&actions))?,
        ),
        if per_slot {
            (
                "features",
                TensorView::new(Dtype::F32, vec![n, t, h], bytemuck::cast_slice(&feats))?,
            )
        } else {
            ("features", TensorView::new(Dtype::BF16, vec![n, h], &bf16)?)
        },
    ];
    if ids {
        tensors.push(("task", TensorView::new(Dtype::I64, vec![n], &task)?));
        tensors.push(("episode", TensorView::new(Dtype::I32, vec![n], &episode)?));
    }
    let meta = [
        ("layout".to_owned(), "xyz g".to_owned()),
        ("gripper_open".to_owned(), "-1".to_owned()),
        ("gripper_close".to_owned(), "0.6".to_owned()),
    ]
    .into_iter()
    .collect();
    Ok(safetensors::serialize(tensors, Some(meta))?)
}

fn features_seeds() -> Result<Vec<Vec<u8>>> {
    Ok(vec![
        features_file_seed(6, true, true)?,
        features_file_seed(5, false, true)?,
        features_file_seed(3, false, false)?,
    ])
}

/// Checkpoints of a tiny heatmap head and a tiny L1 head, as a fit writes them.
fn checkpoint_seeds() -> Result<Vec<Vec<u8>>> {
    let heatmap = HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_G)
        .norm([AxisNorm::new(-0.5, 0.5)?; 4])
        .trans_shape([3, 3, 2])
        .chunk(2)
        .input(InputMode::PerObservation)
        .input_dim(3)
        .widths(4, 1, 3, 0)
        .build()?;
    let l1 = heatmap
        .clone()
        .into_builder()
        .kind(HeadKind::Regression)
        .build()?;
    let mut seeds = Vec::new();
    for (spec, step) in [(heatmap, 3), (l1, 0)] {
        let model = Model::init(spec, 1)?;
        let model_params = model.params.clone();
        let mut opt = AdamW::new(model.params.len(), 0.01);
        opt.t = step;
        let curve = (1..=step as usize)
            .map(|s| CurvePoint {
                step: s,
                train: 1.0 / s as f64,
                val: (s == 3).then_some(0.5),
            })
            .collect();
        let state = State {
            model,
            opt,
            step: step as usize,
            rng: 0x5EED,
            order: vec![2, 0, 1, 3],
            cursor: 1,
            curve,
            // The budget rule's state: one validation, the best, with its weights.
            stop: if step > 0 {
                Stopping {
                    history: vec![Validation {
                        step: 3,
                        loss: 0.5,
                        mae: 0.25,
                    }],
                    best: Some(0),
                    best_params: model_params.clone(),
                    stopped: false,
                }
            } else {
                Stopping::default()
            },
        };
        seeds.push(checkpoint::encode(&state)?);
    }
    Ok(seeds)
}

fn write(dir: &Path, seeds: &[Vec<u8>]) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    for (i, s) in seeds.iter().enumerate() {
        std::fs::write(dir.join(format!("seed-{i:02}")), s)?;
    }
    Ok(())
}

fn main() -> ExitCode {
    let root = std::env::args_os()
        .nth(1)
        .map_or_else(|| PathBuf::from("fuzz/corpus"), PathBuf::from);
    let corpora = match (weights_seeds(), features_seeds(), checkpoint_seeds()) {
        (Ok(w), Ok(f), Ok(c)) => [w, logits_seeds(), spec_seeds(), f, observation_seeds(), c],
        (Err(e), _, _) | (_, Err(e), _) | (_, _, Err(e)) => {
            eprintln!("write_seeds: {e}");
            return ExitCode::FAILURE;
        }
    };
    for (target, seeds) in TARGETS.iter().zip(&corpora) {
        let dir = root.join(target);
        if let Err(e) = write(&dir, seeds) {
            eprintln!("write_seeds: {}: {e}", dir.display());
            return ExitCode::FAILURE;
        }
        for s in seeds {
            run(target, s);
        }
        println!("{target}: {} seeds in {}", seeds.len(), dir.display());
    }
    ExitCode::SUCCESS
}
