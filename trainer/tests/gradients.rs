//! The hand-written backward pass of `Model::loss_and_grad` against central finite differences,
//! for a sample of parameters in every tensor of every head variant.

use actionmap_core::spec::{HeadKind, Kind, Param};
use actionmap_core::synth::Rng;
use actionmap_core::{ActionLayout, HeadSpec, InputMode};
use actionmap_trainer::model::{Batch, Cache, Model};

mod common;

/// A tiny head: trunk 12 wide with two blocks, 4x4x3 translation and 3x3x3 rotation grids.
fn spec(kind: HeadKind, layout: ActionLayout, input: InputMode, grip_bins: u8) -> HeadSpec {
    common::test_builder(kind, layout, 3)
        .trans_shape([4, 4, 3])
        .sigma_trans(0.3)
        .sigma_rot(0.4)
        .pad(0.2)
        .grip_bins(grip_bins)
        .chunk(3)
        .input(input)
        .input_dim(8)
        .widths(12, 2, 10, 6)
        .build()
        .unwrap()
}

/// A model with every parameter perturbed away from its initialization (LayerNorm weights off
/// 1, biases off 0, a slot embedding that matters).
fn model(spec: HeadSpec, seed: u64) -> Model {
    let mut m = Model::init(spec, seed).unwrap();
    let mut rng = Rng::new(seed ^ 0xABCD);
    for p in &mut m.params {
        *p += 0.15 * rng.normal();
    }
    m
}

struct Data {
    features: Vec<f32>,
    actions: Vec<f32>,
    rows: usize,
}

impl Data {
    fn batch(&self) -> Batch<'_> {
        Batch {
            features: &self.features,
            actions: &self.actions,
            rows: self.rows,
        }
    }
}

/// `b` samples of random features and actions in robot units (some beyond the stats, so
/// clamped into the grid); gripper values on both sides of 0.
fn data(spec: &HeadSpec, b: usize, seed: u64) -> Data {
    let mut rng = Rng::new(seed);
    let rows = b * spec.chunk();
    let n_feat = match spec.input {
        InputMode::PerSlot => rows,
        InputMode::PerObservation => b,
    } * spec.in_dim as usize;
    let features = (0..n_feat).map(|_| rng.normal()).collect();
    let dim = spec.layout.dim();
    let mut actions = Vec::with_capacity(rows * dim);
    for r in 0..rows {
        for (i, n) in spec.norm.iter().enumerate() {
            if Some(i) == spec.layout.grip() {
                actions.push(if (r + seed as usize).is_multiple_of(2) {
                    -1.0
                } else {
                    1.0
                });
            } else {
                let u = rng.range(-1.3, 1.3);
                actions.push(n.denormalize(u));
            }
        }
    }
    Data {
        features,
        actions,
        rows,
    }
}

/// Relative tolerance 2%, plus an absolute floor for the f32 noise of the loss.
fn tol(a: f64, b: f64) -> f64 {
    2e-2 * a.abs().max(b.abs()) + 5e-5
}

/// `(L(p + h) - L(p - h)) / (2h)` for parameter `i`, with the step the f32 parameter took.
fn central(m: &mut Model, d: &Data, i: usize, h: f64) -> f64 {
    let p0 = m.params[i];
    let (hi, lo) = ((f64::from(p0) + h) as f32, (f64::from(p0) - h) as f32);
    m.params[i] = hi;
    let fp = loss_at(m, d);
    m.params[i] = lo;
    let fm = loss_at(m, d);
    m.params[i] = p0;
    (fp - fm) / (f64::from(hi) - f64::from(lo))
}

fn loss_at(m: &Model, d: &Data) -> f64 {
    let mut cache = Cache::default();
    let mut grads = vec![0.0; m.params.len()];
    m.loss_and_grad(&d.batch(), &mut cache, &mut grads)
        .unwrap()
        .total()
}

/// Checks the analytic gradient of `m` on `d` against central differences for a sample of the
/// parameters of every tensor; returns the tensors' names for the caller to check coverage.
fn check(mut m: Model, d: &Data, step: f64, seed: u64) -> Vec<(Param, Kind)> {
    let mut cache = Cache::default();
    let mut grads = vec![0.0f32; m.params.len()];
    let loss = m.loss_and_grad(&d.batch(), &mut cache, &mut grads).unwrap();
    assert!(loss.total().is_finite() && loss.total() > 0.0);
    // Loss and gradients do not depend on leftovers in the cache or the gradient buffer.
    let mut g2 = vec![7.0f32; m.params.len()];
    let again = m.loss_and_grad(&d.batch(), &mut cache, &mut g2).unwrap();
    assert_eq!(again, loss);
    assert_eq!(g2, grads);

    let mut rng = Rng::new(seed);
    let tensors = m.tensors().to_vec();
    let mut seen = Vec::new();
    let (mut checked, mut kinks, mut worst) = (0usize, 0usize, 0.0f64);
    for t in &tensors {
        let name = t.to_string();
        let range = t.offset..t.offset + t.len();
        let mut idx: Vec<usize> = if t.len() <= 6 {
            range.clone().collect()
        } else {
            (0..6)
                .map(|_| t.offset + (rng.next_u64() as usize) % t.len())
                .collect()
        };
        // Always include the parameter with the largest gradient.
        let top = range
            .clone()
            .max_by(|&a, &b| grads[a].abs().total_cmp(&grads[b].abs()))
            .unwrap();
        idx.push(top);
        let largest = f64::from(grads[top].abs());
        assert!(
            largest > 1e-4,
            "{name}: all gradients vanish (largest {largest:e})"
        );
        for &i in &idx {
            let an = f64::from(grads[i]);
            // Central differences at decreasing steps: a large step may cross a ReLU kink (a
            // piecewise-linear loss), a small one is noisier in f32; a correct gradient matches
            // at one of them, a wrong one at none.
            let mut fds = Vec::new();
            for h in [step, step / 3.0, step / 10.0] {
                let fd = central(&mut m, d, i, h);
                fds.push(fd);
                if (an - fd).abs() <= tol(an, fd) {
                    break;
                }
            }
            let fd = *fds.last().unwrap();
            let ok = (an - fd).abs() <= tol(an, fd);
            let (lo, hi) = fds
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                    (a.min(x), b.max(x))
                });
            if !ok && hi - lo > tol(lo, hi) {
                // The quotients disagree among themselves: every step crossed a kink. A wrong
                // gradient shows as consistent quotients that all miss it.
                kinks += 1;
                continue;
            }
            worst = worst.max((an - fd).abs() / tol(an, fd));
            checked += 1;
            assert!(
                ok,
                "{name}[{}]: analytic {an:e} vs finite differences {fds:?} (steps from {step})",
                i - t.offset
            );
        }
        seen.push((t.param, t.kind));
    }
    eprintln!(
        "{checked} parameters checked ({kinks} at kinks), worst error / tolerance {worst:.3}"
    );
    assert!(
        kinks * 20 <= checked,
        "{kinks} kinks in {checked} parameters"
    );
    seen
}

fn assert_covers(seen: &[(Param, Kind)], params: &[Param]) {
    for &p in params {
        for k in [Kind::Weight, Kind::Bias] {
            if p == Param::SlotEmbed && k == Kind::Bias {
                continue;
            }
            assert!(seen.contains(&(p, k)), "{p:?} {k:?} not checked");
        }
    }
}

const TRUNK: [Param; 6] = [
    Param::InNorm,
    Param::InProj,
    Param::BlockNorm(0),
    Param::BlockLinear(0),
    Param::BlockNorm(1),
    Param::BlockLinear(1),
];

#[test]
fn heatmap_per_slot_rotation_one_gripper_logit() {
    let s = spec(
        HeadKind::Heatmap,
        ActionLayout::XYZ_RPY_G,
        InputMode::PerSlot,
        1,
    );
    let d = data(&s, 2, 1);
    let seen = check(model(s, 11), &d, 3e-3, 3);
    assert_covers(&seen, &TRUNK);
    assert_covers(
        &seen,
        &[
            Param::TransHidden,
            Param::TransOut,
            Param::RotHidden,
            Param::RotOut,
            Param::Grip,
        ],
    );
    assert_eq!(seen.len(), 2 * 6 + 2 * 5);
}

#[test]
fn heatmap_per_slot_rotation_two_gripper_bins() {
    let s = spec(
        HeadKind::Heatmap,
        ActionLayout::XYZ_RPY_G,
        InputMode::PerSlot,
        2,
    );
    let d = data(&s, 2, 2);
    let seen = check(model(s, 12), &d, 3e-3, 4);
    assert_covers(&seen, &TRUNK);
    assert_covers(&seen, &[Param::RotOut, Param::Grip]);
}

#[test]
fn heatmap_per_observation_xyz_g() {
    let s = spec(
        HeadKind::Heatmap,
        ActionLayout::XYZ_G,
        InputMode::PerObservation,
        1,
    );
    let d = data(&s, 2, 5);
    let seen = check(model(s, 13), &d, 3e-3, 6);
    assert_covers(&seen, &TRUNK);
    assert_covers(
        &seen,
        &[
            Param::SlotEmbed,
            Param::TransHidden,
            Param::TransOut,
            Param::Grip,
        ],
    );
    assert!(!seen
        .iter()
        .any(|(p, _)| matches!(p, Param::RotHidden | Param::RotOut)));
}

/// Targets for the regression head at least `margin` (normalized units) from its predictions,
/// so no finite-difference step crosses the kink of `|pred - target|`.
fn regression_data(m: &Model, b: usize, seed: u64) -> Data {
    let s = &m.spec;
    let mut d = data(s, b, seed);
    let mut cache = Cache::default();
    m.forward(&d.batch(), &mut cache);
    let dim = s.layout.dim();
    let mut rng = Rng::new(seed + 100);
    for (r, pred) in cache.lg.chunks_exact(dim).enumerate() {
        for (i, &p) in pred.iter().enumerate() {
            let sign = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
            let shift = sign * rng.range(0.2, 0.5);
            let raw = if Some(i) == s.layout.grip() {
                p + shift
            } else {
                let mut u = (p + shift).clamp(-1.1, 1.1);
                if (u - p).abs() < 0.15 {
                    u = (p - shift).clamp(-1.1, 1.1);
                }
                s.norm[i].denormalize(u)
            };
            d.actions[r * dim + i] = raw;
        }
        let u = s.normalize(&d.actions[r * dim..][..dim]).unwrap();
        for (&p, &t) in pred.iter().zip(&u) {
            assert!((p - t).abs() > 0.1, "target too close to the prediction");
        }
    }
    d
}

#[test]
fn regression_head_l1() {
    for (layout, input, seed) in [
        (ActionLayout::XYZ_RPY_G, InputMode::PerSlot, 21),
        (ActionLayout::XYZ_G, InputMode::PerObservation, 22),
    ] {
        let s = spec(HeadKind::Regression, layout, input, 0);
        let m = model(s, seed);
        let d = regression_data(&m, 2, seed + 1);
        let seen = check(m, &d, 3e-3, seed + 2);
        assert_covers(&seen, &TRUNK);
        assert_covers(&seen, &[Param::OutNorm, Param::Out]);
        if input == InputMode::PerObservation {
            assert_covers(&seen, &[Param::SlotEmbed]);
        }
    }
}

/// The loss terms are the published means: with the logits zeroed (all weights of the output
/// layers 0), the translation CE is exactly `ln(bins)` whatever the target.
#[test]
fn uniform_logits_give_log_bins() {
    let s = spec(
        HeadKind::Heatmap,
        ActionLayout::XYZ_RPY_G,
        InputMode::PerSlot,
        1,
    );
    let mut m = model(s.clone(), 9);
    for t in m.tensors().to_vec() {
        if matches!(t.param, Param::TransOut | Param::RotOut | Param::Grip) {
            m.params[t.offset..t.offset + t.len()].fill(0.0);
        }
    }
    let d = data(&s, 3, 9);
    let mut cache = Cache::default();
    let mut grads = vec![0.0; m.params.len()];
    let l = m.loss_and_grad(&d.batch(), &mut cache, &mut grads).unwrap();
    assert!(
        (l.trans - (s.trans_bins() as f64).ln()).abs() < 1e-5,
        "{l:?}"
    );
    assert!((l.rot - (s.rot_bins() as f64).ln()).abs() < 1e-5, "{l:?}");
    assert!((l.grip - 2f64.ln()).abs() < 1e-5, "{l:?}");
    assert_eq!(l.l1, 0.0);
    assert!((l.total() - (l.trans + l.rot + l.grip)).abs() < 1e-12);
}
