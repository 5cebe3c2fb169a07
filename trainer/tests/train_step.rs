//! `Model::train_step`, which applies each gradient with AdamW as the backward pass forms it,
//! against the reference it replaces: `Model::loss_and_grad` into a full gradient buffer, then
//! `AdamW::step` over it. Same losses, parameters and moments, bit for bit, over several steps,
//! for a translation weight large enough to be formed in several tiles.

use actionmap_core::spec::{HeadKind, Kind, Param};
use actionmap_core::synth::Rng;
use actionmap_core::{ActionLayout, HeadSpec, InputMode};
use actionmap_trainer::grads::TILE;
use actionmap_trainer::model::{Batch, Cache, Model};
use actionmap_trainer::optim::AdamW;

mod common;

/// A head with a 32x32x16 translation grid behind a 40-wide branch: its output weight is
/// 655,360 elements, three tiles.
fn spec(kind: HeadKind, layout: ActionLayout, input: InputMode, input_norm: bool) -> HeadSpec {
    common::test_builder(kind, layout, 4)
        .trans_shape([32, 32, 16])
        .sigma_trans(0.3)
        .chunk(3)
        .input(input)
        .input_norm(input_norm)
        .input_dim(6)
        .widths(12, 2, 40, 8)
        .build()
        .unwrap()
}

fn run(spec: HeadSpec, steps: usize) {
    let rows = 2 * spec.chunk();
    let h = spec.in_dim as usize;
    let feature_rows = match spec.input {
        InputMode::PerSlot => rows,
        InputMode::PerObservation => 2,
    };
    let mut rng = Rng::new(11);
    let features: Vec<f32> = (0..feature_rows * h).map(|_| rng.normal()).collect();
    let actions: Vec<f32> = (0..rows * spec.layout.dim())
        .map(|_| rng.range(-0.9, 0.9))
        .collect();
    let batch = Batch {
        features: &features,
        actions: &actions,
        rows,
    };
    let mut reference = Model::init(spec.clone(), 5).unwrap();
    if spec.input_norm {
        let scale: Vec<f32> = (0..h).map(|i| 0.5 + i as f32 * 0.1).collect();
        let shift: Vec<f32> = (0..h).map(|i| i as f32 * -0.05).collect();
        reference.set_input_norm(&scale, &shift);
    }
    let mut fused = reference.clone();
    let fixed = spec.fixed_params();
    let trained = reference.params.len() - fixed;
    let (mut opt_ref, mut opt_fused) = (AdamW::new(trained, 0.01), AdamW::new(trained, 0.01));
    let (mut cache_ref, mut cache_fused) = (Cache::default(), Cache::default());
    let mut grads = vec![0.0f32; reference.params.len()];
    for step in 0..steps {
        let lr = 1e-3 * (step + 1) as f32;
        let want = reference
            .loss_and_grad(&batch, &mut cache_ref, &mut grads)
            .unwrap();
        opt_ref.step(&mut reference.params[fixed..], &grads[fixed..], lr);
        let got = fused
            .train_step(&batch, &mut cache_fused, &mut opt_fused, lr)
            .unwrap();
        assert_eq!(got, want, "step {step}: loss");
        assert!(
            fused.params == reference.params,
            "step {step}: parameters differ"
        );
        assert!(opt_fused.m == opt_ref.m && opt_fused.v == opt_ref.v);
    }
    assert_eq!(opt_fused.t, steps as u64);
    // The fixed input standardization stayed as it was set.
    assert_eq!(fused.params[..fixed], reference.params[..fixed]);
}

#[test]
fn the_translation_weight_spans_several_tiles() {
    let s = spec(
        HeadKind::Heatmap,
        ActionLayout::XYZ_RPY_G,
        InputMode::PerSlot,
        false,
    );
    let w = s
        .tensors()
        .unwrap()
        .into_iter()
        .find(|t| t.param == Param::TransOut && t.kind == Kind::Weight)
        .unwrap();
    assert!(w.len() > 2 * TILE, "{} elements", w.len());
}

#[test]
fn per_slot_heatmap_head_with_rotation() {
    run(
        spec(
            HeadKind::Heatmap,
            ActionLayout::XYZ_RPY_G,
            InputMode::PerSlot,
            false,
        ),
        3,
    );
}

#[test]
fn per_observation_head_with_fixed_input_standardization() {
    run(
        spec(
            HeadKind::Heatmap,
            ActionLayout::XYZ_G,
            InputMode::PerObservation,
            true,
        ),
        3,
    );
}

#[test]
fn regression_head() {
    run(
        spec(
            HeadKind::Regression,
            ActionLayout::XYZ_RPY_G,
            InputMode::PerObservation,
            true,
        ),
        3,
    );
}

#[test]
fn a_diverged_step_leaves_the_parameters_untouched() {
    let spec = spec(
        HeadKind::Heatmap,
        ActionLayout::XYZ_G,
        InputMode::PerSlot,
        false,
    );
    let rows = spec.chunk();
    let features = vec![0.5f32; rows * spec.in_dim as usize];
    let actions = vec![0.1f32; rows * spec.layout.dim()];
    let batch = Batch {
        features: &features,
        actions: &actions,
        rows,
    };
    let mut model = Model::init(spec, 1).unwrap();
    // A NaN translation bias: NaN logits, which the loss refuses.
    let b = *model
        .tensors()
        .iter()
        .find(|t| t.param == Param::TransOut && t.kind == Kind::Bias)
        .unwrap();
    model.params[b.offset + 7] = f32::NAN;
    let bits = |m: &Model| m.params.iter().map(|p| p.to_bits()).collect::<Vec<_>>();
    let before = bits(&model);
    let mut opt = AdamW::new(model.params.len(), 0.0);
    assert!(model
        .train_step(&batch, &mut Cache::default(), &mut opt, 1e-3)
        .is_err());
    assert!(bits(&model) == before);
    assert_eq!(opt.t, 0);
    assert!(opt.m.iter().chain(&opt.v).all(|&x| x == 0.0));
}
