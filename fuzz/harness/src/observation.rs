//! `observation`: arbitrary bytes through the server's parse path, as one websocket message.
//!
//! [`actionmap_server::message::features`] must never panic, and must agree with a full msgpack
//! decode (rmpv, the reference): a message rmpv cannot read is refused as malformed, and a
//! message it reads is refused as malformed only for nesting past the server's bound or for
//! the reserved byte 0xc1 (which rmpv reads as nil). Features
//! it accepts have the head's length, are finite and equal the reference's floats, and run
//! through the policy to finite actions.

use std::sync::OnceLock;

use actionmap_core::spec::HeadKind;
use actionmap_core::{ActionLayout, AxisNorm, Error, Head, HeadSpec, InputMode};
use actionmap_server::message::features;
use actionmap_server::scan::MAX_DEPTH;
use actionmap_server::{Policy, RequestError};
use rmpv::ValueRef;

/// The observation key the target's server reads.
pub const KEY: &str = "state";

/// A small per-observation heatmap head (H = 6, T = 2, `xyz g`).
pub fn spec() -> HeadSpec {
    let built = HeadSpec::builder(HeadKind::Heatmap, ActionLayout::XYZ_G)
        .norm([AxisNorm::new(-0.5, 0.5).unwrap_or(AxisNorm::IDENTITY); 4])
        .trans_shape([4, 4, 2])
        .chunk(2)
        .input(InputMode::PerObservation)
        .input_dim(6)
        .widths(8, 1, 4, 0)
        .build();
    built.unwrap_or_else(|e| panic!("the observation target's head: {e}"))
}

/// The target head's parameters: fixed, small, of both signs.
fn params() -> &'static [f32] {
    static PARAMS: OnceLock<Vec<f32>> = OnceLock::new();
    PARAMS.get_or_init(|| {
        let n = spec().param_count().unwrap_or(0);
        (0..n).map(|i| ((i % 13) as f32 - 6.0) * 0.05).collect()
    })
}

fn policy() -> &'static Policy {
    static POLICY: OnceLock<Policy> = OnceLock::new();
    POLICY.get_or_init(|| {
        Policy::new(spec(), params().to_vec(), None)
            .unwrap_or_else(|e| panic!("the target's policy: {e}"))
    })
}

/// rmpv's depth budget for the reference decode: one level deeper than the server reads.
/// rmpv spends two units on each container and three on a leaf (a string: the value, its
/// text, its bytes), so a budget of 64 could not read the 32 levels the server accepts.
const REFERENCE_DEPTH: usize = 2 * (MAX_DEPTH + 1) + 3;

/// The floats under [`KEY`] by the reference decode, if it is an ndarray there.
fn reference_floats<'a>(value: &ValueRef<'a>) -> Option<Vec<f64>> {
    let ValueRef::Map(top) = value else {
        return None;
    };
    let text = |v: &ValueRef<'_>| match v {
        ValueRef::String(s) => Some(s.as_bytes().to_vec()),
        ValueRef::Binary(b) => Some(b.to_vec()),
        _ => None,
    };
    fn field<'a>(map: &[(ValueRef<'a>, ValueRef<'a>)], name: &str) -> Option<ValueRef<'a>> {
        let text = |v: &ValueRef<'_>| match v {
            ValueRef::String(s) => Some(s.as_bytes().to_vec()),
            ValueRef::Binary(b) => Some(b.to_vec()),
            _ => None,
        };
        map.iter()
            .find(|(k, _)| text(k).as_deref() == Some(name.as_bytes()))
            .map(|(_, v)| v.clone())
    }
    let ValueRef::Map(array) = field(top, KEY)? else {
        return None;
    };
    let dtype = text(&field(&array, "dtype")?)?;
    let ValueRef::Binary(data) = field(&array, "data")? else {
        return None;
    };
    let floats = match dtype.as_slice() {
        b"<f4" => data
            .chunks_exact(4)
            .map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])))
            .collect(),
        b">f4" => data
            .chunks_exact(4)
            .map(|b| f64::from(f32::from_be_bytes([b[0], b[1], b[2], b[3]])))
            .collect(),
        b"<f8" | b">f8" => data
            .chunks_exact(8)
            .map(|b| {
                let a: [u8; 8] = b.try_into().unwrap_or([0; 8]);
                if dtype[0] == b'<' {
                    f64::from_le_bytes(a)
                } else {
                    f64::from_be_bytes(a)
                }
            })
            .collect(),
        b"<f2" | b">f2" => data
            .chunks_exact(2)
            .map(|b| {
                let a = [b[0], b[1]];
                let h = if dtype[0] == b'<' {
                    half::f16::from_le_bytes(a)
                } else {
                    half::f16::from_be_bytes(a)
                };
                h.to_f64()
            })
            .collect(),
        _ => return None,
    };
    Some(floats)
}

/// See the module documentation.
pub fn observation(data: &[u8]) {
    let policy = policy();
    let ours = features(data, KEY, policy);
    let mut rest = data;
    let reference = rmpv::decode::read_value_ref_with_max_depth(&mut rest, REFERENCE_DEPTH)
        .ok()
        .filter(|_| rest.is_empty());
    match (&ours, &reference) {
        // rmpv reads the reserved byte 0xc1 as nil; the msgpack spec says it never occurs.
        (Err(RequestError::Malformed { problem, .. }), Some(_)) => assert!(
            problem.contains("nested") || problem.contains("reserved"),
            "the server refused a message rmpv reads: {problem}"
        ),
        (Err(RequestError::Malformed { .. } | RequestError::TrailingBytes(_)), None) => {}
        (r, None) => panic!("the server read a message rmpv cannot: {r:?}"),
        _ => {}
    }
    let Ok(f) = ours else {
        return;
    };
    assert_eq!(
        f.len(),
        policy.spec().feature_len(),
        "features of the wrong length"
    );
    assert!(
        f.iter().all(|x| x.is_finite()),
        "non-finite features accepted"
    );
    let want = reference
        .as_ref()
        .and_then(reference_floats)
        .unwrap_or_else(|| panic!("accepted features the reference does not find"));
    let same = want.len() == f.len() && want.iter().zip(&f).all(|(&w, &x)| w as f32 == x);
    assert!(
        same,
        "features differ from the reference: {f:?} vs {want:?}"
    );
    // Finite features can still overflow the forward pass (|x| near f32::MAX): then the
    // server must refuse them as the core's reference path does, with a typed NonFinite error.
    let inference = match policy.infer(&f, &mut policy.scratch()) {
        Ok(inference) => inference,
        Err(e @ Error::NonFinite { .. }) => {
            let head =
                Head::new(spec(), params()).unwrap_or_else(|h| panic!("the target's head: {h}"));
            let core = actionmap_host::reference::actions(&head, &f, &head.spec().decoder);
            assert!(
                matches!(core, Err(Error::NonFinite { .. })),
                "the server refused features the core's path decodes: {e}"
            );
            return;
        }
        Err(e) => panic!("inference on accepted features failed: {e}"),
    };
    assert!(
        inference.actions.iter().all(|a| a.is_finite()),
        "non-finite actions"
    );
}
