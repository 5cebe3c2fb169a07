//! The head spec for a data set under a configuration: its action layout, exact q01 / q99
//! per dimension over the training split, grids, widths.

use actionmap_core::norm::{interpolate, quantile_rank};
use actionmap_core::{ActionLayout, AxisNorm, GripperMap, HeadSpec, InputMode};
use actionmap_host::select::select;
use actionmap_host::Dataset;

use crate::config::FitConfig;
use crate::error::TrainError;

/// The layout of `ds`: explicit, else its metadata, else inferred from D.
pub fn layout_of(ds: &Dataset, explicit: Option<ActionLayout>) -> Result<ActionLayout, TrainError> {
    let found = match explicit {
        Some(l) => Some(l),
        None => ds.meta::<ActionLayout>("layout")?,
    };
    if let Some(l) = found {
        if l.dim() != ds.d {
            return Err(TrainError::Config(format!(
                "{}: layout `{l}` has {} dimensions but `actions` has D = {}",
                ds.path.display(),
                l.dim(),
                ds.d
            )));
        }
        return Ok(l);
    }
    match ds.d {
        7 => Ok(ActionLayout::XYZ_RPY_G),
        4 => Ok(ActionLayout::XYZ_G),
        3 => Ok("xyz".parse()?),
        6 => Ok("xyz rpy".parse()?),
        d => Err(TrainError::Config(format!(
            "{}: cannot infer an action layout for D = {d}; pass --layout (e.g. \"xyz rpy g\")",
            ds.path.display()
        ))),
    }
}

/// Exact per-dimension q01 / q99 over the given samples' action chunks, as a full sort would
/// give them, in two passes over the memory-mapped actions ([`actionmap_host::select`]) rather
/// than a copy of them.
pub fn quantile_stats(ds: &Dataset, samples: &[usize]) -> Result<Vec<AxisNorm>, TrainError> {
    let n = samples.len() * ds.t;
    let (Some((lo01, f01)), Some((lo99, f99))) = (quantile_rank(n, 0.01), quantile_rank(n, 0.99))
    else {
        // No values: the identity range, as before any data.
        return (0..ds.d).map(|_| Ok(AxisNorm::new(-1.0, 1.0)?)).collect();
    };
    let last = n - 1;
    let ranks = [lo01, (lo01 + 1).min(last), lo99, (lo99 + 1).min(last)].map(|r| r as u64);
    let d = ds.d;
    let values = select(d, &ranks, |feed| {
        for &i in samples {
            for (j, v) in ds.action_values(i).enumerate() {
                feed(j % d, v);
            }
        }
    });
    values
        .iter()
        .map(|v| match v[..] {
            [Some(a01), Some(b01), Some(a99), Some(b99)] => Ok(AxisNorm::new(
                interpolate(a01, b01, f01),
                interpolate(a99, b99, f99),
            )?),
            _ => Err(TrainError::Config(format!(
                "{}: the actions changed while their quantiles were computed",
                ds.path.display()
            ))),
        })
        .collect()
}

/// The input standardization over the given samples' features, per dimension of H (every slot
/// row of a per-slot file): `(scale, shift)` with `scale = 1 / std` and `shift = -mean / std`
/// (population std, sums in f64). A dimension that does not vary keeps scale 1 and is only
/// centred, so a constant input cannot blow up.
pub fn feature_stats(ds: &Dataset, samples: &[usize]) -> (Vec<f32>, Vec<f32>) {
    let (h, per) = (ds.h, ds.feature_row_len());
    let (mut sum, mut sq) = (vec![0.0f64; h], vec![0.0f64; h]);
    let mut row = vec![0.0f32; per];
    for &i in samples {
        ds.features_of(i, &mut row);
        for (j, &v) in row.iter().enumerate() {
            sum[j % h] += f64::from(v);
            sq[j % h] += f64::from(v) * f64::from(v);
        }
    }
    let n = (samples.len() * (per / h.max(1))).max(1) as f64;
    sum.iter()
        .zip(&sq)
        .map(|(&s, &q)| {
            let mean = s / n;
            let std = (q / n - mean * mean).max(0.0).sqrt();
            let scale = if std > 1e-6 { 1.0 / std } else { 1.0 };
            (scale as f32, (-mean * scale) as f32)
        })
        .unzip()
}

/// The head spec for `ds` under `cfg`, with stats from `samples`.
pub fn build_spec(
    ds: &Dataset,
    cfg: &FitConfig,
    samples: &[usize],
) -> Result<HeadSpec, TrainError> {
    let layout = layout_of(ds, cfg.layout)?;
    let gripper = match cfg.gripper {
        Some(g) => g,
        None => GripperMap {
            open: ds.meta("gripper_open")?.unwrap_or(-1.0),
            close: ds.meta("gripper_close")?.unwrap_or(1.0),
        },
    };
    // The gripper's entry records its range only: the gripper is not normalized.
    let mut b = HeadSpec::builder(cfg.kind, layout)
        .norm(quantile_stats(ds, samples)?)
        .trans_shape(cfg.trans_grid)
        .sigma_trans(cfg.sigma)
        .sigma_rot(cfg.sigma)
        .gripper(gripper)
        .chunk(ds.t)
        .input(if ds.per_slot {
            InputMode::PerSlot
        } else {
            InputMode::PerObservation
        })
        .input_dim(ds.h)
        .widths(cfg.hidden, cfg.blocks, cfg.trans_hidden, cfg.rot_hidden)
        .input_norm(cfg.standardize);
    if layout.rot().is_some() {
        b = b.rot_shape(cfg.rot_grid);
    }
    if let Some(pad) = cfg.pad {
        b = b.pad(pad);
    }
    Ok(b.build()?)
}
