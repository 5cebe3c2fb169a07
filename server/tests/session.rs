#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! A connection's episode: decoders that carry across chunks get the previous chunk from
//! `--replan` or the `step` key, start over on `reset` or a new connection, and decode what the
//! core decodes with that anchor (and, with `:ensemble`, those products of experts).

mod common;

use actionmap_core::coherence::ensemble_chunk;
use actionmap_core::spec::HeadKind;
use actionmap_core::{Action, ChunkLogits, Decoder, Head, HeadSpec, LogitsMut, TopK};
use actionmap_server::{Config, SessionConfig};
use common::{
    connect, encode, error_of, f32_array, f32_bytes, get, max_diff, ndarray, params, policy,
    reply_of, spec, start,
};
use rmpv::Value;

const CARRY: &str = "chain:8:0.3:0.05:1.0:carry";
const ENSEMBLE: &str = "chain:8:0.3:1.0:1.0:ensemble";

fn config(replan: Option<usize>) -> Config {
    Config {
        session: SessionConfig {
            replan,
            ..SessionConfig::default()
        },
        ..Config::default()
    }
}

/// Parameters large enough that the test head's heatmaps depend on the features (the shared
/// test parameters give nearly flat ones, which every chunk decodes alike).
fn loud(spec: &HeadSpec) -> Vec<f32> {
    params(spec).iter().map(|p| 6.0 * p).collect()
}

fn loud_policy(spec: &HeadSpec, d: Decoder) -> actionmap_server::Policy {
    actionmap_server::Policy::new(spec.clone(), loud(spec), Some(d)).unwrap()
}

/// The head's logits for `features`, as branch buffers.
fn logits(spec: &HeadSpec, features: &[f32]) -> [Vec<f32>; 3] {
    let p = loud(spec);
    let head = Head::new(spec.clone(), &p).unwrap();
    let t = spec.chunk();
    let mut out = [
        vec![0.0; t * spec.trans_bins()],
        vec![0.0; t * spec.rot_bins()],
        vec![0.0; t * spec.grip_bins()],
    ];
    let [a, b, c] = &mut out;
    let mut scratch = vec![0.0; spec.scratch_len()];
    let outputs = LogitsMut {
        trans: a,
        rot: b,
        grip: c,
    };
    head.forward(features, &mut scratch, outputs).unwrap();
    out
}

/// A previous chunk: its actions, its decoded logits, and how many of its steps ran.
type Prev<'a> = Option<(&'a [f32], &'a [Vec<f32>; 3], usize)>;

/// What the core decodes for `features` after a previous chunk `prev` (the ensemble multiplies
/// by its logits); also returns the logits kept.
fn core_chunk(
    spec: &HeadSpec,
    d: &Decoder,
    features: &[f32],
    prev: Prev<'_>,
) -> (Vec<f32>, [Vec<f32>; 3]) {
    let mut z = logits(spec, features);
    let (t, dim) = (spec.chunk(), spec.layout.dim());
    let mut anchor = None;
    if let Some((actions, old, offset)) = prev {
        if d.to_string().ends_with(":ensemble") {
            let bins = [spec.trans_bins(), spec.rot_bins(), spec.grip_bins()];
            let [a, b, c] = &mut z;
            let new = [a.as_mut_slice(), b.as_mut_slice(), c.as_mut_slice()];
            ensemble_chunk(bins, [&old[0], &old[1], &old[2]], new, offset, d.exp()).unwrap();
        }
        let slot = offset.min(t - 1);
        anchor = Some(spec.anchor(&actions[slot * dim..(slot + 1) * dim]).unwrap());
    }
    let chunk = ChunkLogits::new(spec, &z[0], &z[1], &z[2]).unwrap();
    let mut out = vec![Action::default(); t];
    let mut top = Box::new(TopK::<1024, 4096>::new());
    let a = spec
        .decode_chunk(d, &chunk, anchor.as_ref(), &mut top, &mut out)
        .unwrap();
    (a.iter().flat_map(|a| a.as_slice().to_vec()).collect(), z)
}

/// Observation `seed`'s features: Gaussian, so that observations differ in more than phase.
fn features(spec: &HeadSpec, seed: f32) -> Vec<f32> {
    let mut rng = actionmap_core::synth::Rng::new(seed.to_bits().into());
    (0..spec.feature_len())
        .map(|_| 2.0 * rng.normal())
        .collect()
}

fn actions_of(reply: &Value) -> Vec<f32> {
    f32_array(get(reply, "actions")).1
}

/// `{"features": .., extra...}`.
fn obs(spec: &HeadSpec, seed: f32, extra: Vec<(&str, Value)>) -> Vec<u8> {
    let f = ndarray(
        "<f4",
        &[spec.in_dim as usize],
        f32_bytes(&features(spec, seed)),
    );
    let mut m = vec![(Value::from("features"), f)];
    m.extend(extra.into_iter().map(|(k, v)| (Value::from(k), v)));
    encode(&Value::Map(m))
}

/// Seeds whose second chunk `d` decodes after the first differently from `other` (`d` itself
/// when `None`) without the first, or (`Some`) after it too, so the tests below can tell
/// carrying, or ensembling, from not.
fn telling_seeds(
    spec: &HeadSpec,
    d: &Decoder,
    offset: usize,
    other: Option<&Decoder>,
) -> (f32, f32) {
    for i in 0..200 {
        let (a, b) = (i as f32 * 0.73, i as f32 * 1.37 + 0.2);
        let (first, z) = core_chunk(spec, d, &features(spec, a), None);
        let prev = Some((&first[..], &z, offset));
        let mine = core_chunk(spec, d, &features(spec, b), prev).0;
        let theirs = match other {
            None => core_chunk(spec, d, &features(spec, b), None).0,
            Some(o) => core_chunk(spec, o, &features(spec, b), prev).0,
        };
        if max_diff(&mine, &theirs) > 1e-3 {
            return (a, b);
        }
    }
    panic!("no pair of observations where {d} differs");
}

#[tokio::test]
async fn replan_carries_the_executed_step_and_reset_forgets_it() {
    let s = spec(HeadKind::Heatmap, false);
    let d: Decoder = CARRY.parse().unwrap();
    let (a, b) = telling_seeds(&s, &d, 1, None);
    let srv = start(loud_policy(&s, d), config(Some(1))).await;
    let (mut ws, meta) = connect(srv.addr).await;
    let session = get(&meta, "session");
    assert_eq!(get(session, "replan").as_u64(), Some(1));
    assert_eq!(get(session, "carries"), &Value::Boolean(true));
    assert_eq!(get(session, "step_key").as_str(), Some("step"));
    assert_eq!(get(session, "reset_key").as_str(), Some("reset"));

    let first = actions_of(&reply_of(&mut ws, obs(&s, a, vec![])).await);
    let (want_first, z) = core_chunk(&s, &d, &features(&s, a), None);
    assert!(max_diff(&first, &want_first) <= 1e-6);
    let second = actions_of(&reply_of(&mut ws, obs(&s, b, vec![])).await);
    let want = core_chunk(&s, &d, &features(&s, b), Some((&first, &z, 1))).0;
    assert!(max_diff(&second, &want) <= 1e-6, "{second:?} vs {want:?}");
    // `reset` starts a new episode: the same observation decodes on its own.
    let fresh =
        actions_of(&reply_of(&mut ws, obs(&s, b, vec![("reset", Value::Boolean(true))])).await);
    let alone = core_chunk(&s, &d, &features(&s, b), None).0;
    assert!(max_diff(&fresh, &alone) <= 1e-6);
    assert!(max_diff(&fresh, &second) > 1e-3);
    // So does a new connection.
    let (mut ws2, _) = connect(srv.addr).await;
    let other = actions_of(&reply_of(&mut ws2, obs(&s, b, vec![])).await);
    assert!(max_diff(&other, &alone) <= 1e-6);
}

#[tokio::test]
async fn the_step_key_gives_the_offset_and_a_step_back_starts_over() {
    let s = spec(HeadKind::Heatmap, false);
    let d: Decoder = CARRY.parse().unwrap();
    let (a, b) = telling_seeds(&s, &d, 2, None);
    let srv = start(loud_policy(&s, d), config(None)).await;
    let (mut ws, meta) = connect(srv.addr).await;
    assert_eq!(get(get(&meta, "session"), "replan"), &Value::Nil);
    let step = |n: i64| vec![("step", Value::from(n))];
    let first = actions_of(&reply_of(&mut ws, obs(&s, a, step(10))).await);
    let (_, z) = core_chunk(&s, &d, &features(&s, a), None);
    let second = actions_of(&reply_of(&mut ws, obs(&s, b, step(12))).await);
    let want = core_chunk(&s, &d, &features(&s, b), Some((&first, &z, 2))).0;
    assert!(max_diff(&second, &want) <= 1e-6);
    // Step 0 again: a new episode. A numpy integer scalar is read as well.
    let np = Value::Map(vec![
        (
            Value::Binary(b"__npgeneric__".to_vec()),
            Value::Boolean(true),
        ),
        (Value::Binary(b"data".to_vec()), Value::from(0)),
        (Value::Binary(b"dtype".to_vec()), Value::from("<i8")),
    ]);
    let again = actions_of(&reply_of(&mut ws, obs(&s, b, vec![("step", np)])).await);
    let alone = core_chunk(&s, &d, &features(&s, b), None).0;
    assert!(max_diff(&again, &alone) <= 1e-6);
    // Without a step key or --replan nothing is carried.
    let plain = actions_of(&reply_of(&mut ws, obs(&s, b, vec![])).await);
    assert!(max_diff(&plain, &alone) <= 1e-6);
}

#[tokio::test]
async fn the_ensemble_multiplies_the_overlapping_steps() {
    let s = spec(HeadKind::Heatmap, false);
    let d: Decoder = ENSEMBLE.parse().unwrap();
    let srv = start(loud_policy(&s, d), config(Some(1))).await;
    let (mut ws, _) = connect(srv.addr).await;
    // Observations where the product changes the second chunk (beyond the carry alone).
    let carry: Decoder = ENSEMBLE.replace("ensemble", "carry").parse().unwrap();
    let (a, b) = telling_seeds(&s, &d, 1, Some(&carry));
    let c = b + 3.1;
    let first = actions_of(&reply_of(&mut ws, obs(&s, a, vec![])).await);
    let (want, z1) = core_chunk(&s, &d, &features(&s, a), None);
    assert!(max_diff(&first, &want) <= 1e-6);
    let second = actions_of(&reply_of(&mut ws, obs(&s, b, vec![])).await);
    let (want, z2) = core_chunk(&s, &d, &features(&s, b), Some((&first, &z1, 1)));
    assert!(max_diff(&second, &want) <= 1e-6);
    // The product kept is the ensembled one: a third chunk multiplies by it.
    let third = actions_of(&reply_of(&mut ws, obs(&s, c, vec![])).await);
    let want = core_chunk(&s, &d, &features(&s, c), Some((&second, &z2, 1))).0;
    assert!(max_diff(&third, &want) <= 1e-6);
}

#[tokio::test]
async fn a_mistyped_episode_key_is_a_named_error_and_the_session_goes_on() {
    let s = spec(HeadKind::Heatmap, false);
    let d: Decoder = CARRY.parse().unwrap();
    let srv = start(loud_policy(&s, d), config(Some(1))).await;
    let (mut ws, _) = connect(srv.addr).await;
    let text = error_of(&mut ws, obs(&s, 0.5, vec![("step", Value::from("three"))])).await;
    assert_eq!(
        text,
        "\"step\" must be a non-negative integer time step, got a string"
    );
    let text = error_of(&mut ws, obs(&s, 0.5, vec![("reset", Value::F64(1.0))])).await;
    assert_eq!(
        text,
        "\"reset\" must be a boolean or an integer, got a float"
    );
    reply_of(&mut ws, obs(&s, 0.5, vec![("reset", Value::from(1))])).await;
    // A decoder that does not carry never reads the keys.
    let plain = start(policy(&s, None), config(Some(1))).await;
    let (mut ws, meta) = connect(plain.addr).await;
    assert_eq!(
        get(get(&meta, "session"), "carries"),
        &Value::Boolean(false)
    );
    reply_of(&mut ws, obs(&s, 0.5, vec![("step", Value::from("three"))])).await;
}
