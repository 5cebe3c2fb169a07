//! The messages of openpi's websocket policy protocol, for an ActionMap head.
//!
//! On connect the server sends [`metadata`]; then each binary observation map is answered by one
//! [`reply`] map: `actions` `[T, D]` float32 in robot units, `confidence` per slot and openpi's
//! `server_timing`. Every array in a reply has the chunk as its first axis, so openpi's
//! `ActionChunkBroker`, which slices every array of a reply by step, hands out one slot's
//! confidence with that slot's action.

use actionmap_core::spec::HeadKind;
use actionmap_core::{Confidence, InputMode};
use std::fmt;

use rmpv::Value;

use crate::error::RequestError;
use crate::policy::{Inference, Policy};
use crate::protocol::{self, NdArray};
use crate::scan::{Head, Reader};
use crate::server::Config;

/// Keys listed at most when an observation lacks the features key.
const KEYS_SHOWN: usize = 16;

/// Bytes of a key shown at most in that list.
const KEY_CHARS: usize = 64;

/// Reads the features under `key` from the observation `bytes`, checked against the shape
/// `policy` takes; returns them row-major as f32. The message is walked once in place: only the
/// features' array is built, whatever else it holds.
pub fn features(bytes: &[u8], key: &str, policy: &Policy) -> Result<Vec<f32>, RequestError> {
    let (mut r, entries, depth) = Reader::map(bytes)?;
    let mut found = None;
    let mut keys = KeyList::default();
    for _ in 0..entries {
        let name = r.head()?;
        r.skip_contents(name, depth)?;
        keys.push(&name);
        let value = r.head()?;
        if found.is_none() && name.text() == Some(key.as_bytes()) {
            found = Some(NdArray::read(&mut r, value, depth, key)?);
        } else {
            r.skip_contents(value, depth)?;
        }
    }
    // A malformed message is refused as such, before what its content lacks.
    r.finish()?;
    let array = found.ok_or_else(|| RequestError::MissingKey {
        key: key.to_owned(),
        present: keys.to_string(),
    })??;
    let expected = policy.feature_shape();
    if array.shape != expected {
        return Err(RequestError::Shape {
            key: key.to_owned(),
            got: array.shape,
            expected,
            layout: match policy.spec().input {
                InputMode::PerObservation => "[H]: one feature vector per observation",
                InputMode::PerSlot => "[T, H]: one feature vector per chunk slot",
            },
        });
    }
    array.to_f32(key)
}

/// The first few keys of an observation and how many there are, for an error message.
#[derive(Debug, Default)]
struct KeyList {
    shown: Vec<String>,
    count: usize,
}

impl KeyList {
    fn push(&mut self, key: &Head<'_>) {
        self.count += 1;
        if self.shown.len() < KEYS_SHOWN {
            self.shown.push(match key.text() {
                Some(t) => {
                    let t = String::from_utf8_lossy(t.get(..KEY_CHARS).unwrap_or(t));
                    format!("{t:?}")
                }
                None => format!("a key that is {}", key.kind()),
            });
        }
    }
}

impl fmt::Display for KeyList {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.count == 0 {
            return f.write_str("no keys");
        }
        write!(f, "keys {}", self.shown.join(", "))?;
        if self.count > self.shown.len() {
            write!(f, ", {} more", self.count - self.shown.len())?;
        }
        Ok(())
    }
}

/// openpi's `server_timing`, in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// Forward pass and decoding of this request.
    pub infer_ms: f64,
    /// The previous request on this connection, from its message's arrival to its reply's
    /// send; absent on a connection's first reply, as in openpi.
    pub prev_total_ms: Option<f64>,
}

/// The reply to one observation.
pub fn reply(inference: &Inference, policy: &Policy, timing: &Timing) -> Value {
    let (t, dim) = (policy.spec().chunk(), policy.spec().layout.dim());
    let heatmap = |c: &[Confidence]| {
        let peak: Vec<f32> = c.iter().map(|c| c.peak_mass).collect();
        let entropy: Vec<f32> = c.iter().map(|c| c.entropy).collect();
        protocol::map([
            ("peak_mass", protocol::f32_array(&[c.len()], &peak)),
            ("entropy", protocol::f32_array(&[c.len()], &entropy)),
        ])
    };
    let mut confidence = Vec::new();
    if !inference.translation.is_empty() {
        confidence.push(("translation", heatmap(&inference.translation)));
    }
    if !inference.rotation.is_empty() {
        confidence.push(("rotation", heatmap(&inference.rotation)));
    }
    if !inference.p_close.is_empty() {
        let p = &inference.p_close;
        let gripper = protocol::map([("p_close", protocol::f32_array(&[p.len()], p))]);
        confidence.push(("gripper", gripper));
    }
    let mut server_timing = vec![("infer_ms", Value::F64(timing.infer_ms))];
    if let Some(ms) = timing.prev_total_ms {
        server_timing.push(("prev_total_ms", Value::F64(ms)));
    }
    protocol::map([
        (
            "actions",
            protocol::f32_array(&[t, dim], &inference.actions),
        ),
        ("confidence", protocol::map(confidence)),
        ("server_timing", protocol::map(server_timing)),
    ])
}

/// The metadata map sent once on connect: what the head is and what the server reads.
pub fn metadata(policy: &Policy, config: &Config) -> Value {
    let s = policy.spec();
    let sizes = |v: &[usize]| Value::Array(v.iter().map(|&n| Value::from(n as u64)).collect());
    protocol::map([
        ("server", Value::from("actionmap-server")),
        ("version", Value::from(env!("CARGO_PKG_VERSION"))),
        (
            "head",
            Value::from(match s.kind {
                HeadKind::Heatmap => "heatmap",
                HeadKind::Regression => "l1",
            }),
        ),
        ("layout", Value::from(s.layout.to_string())),
        ("action_dim", Value::from(s.layout.dim() as u64)),
        ("action_horizon", Value::from(s.chunk() as u64)),
        ("obs_key", Value::from(config.obs_key.as_str())),
        ("features_shape", sizes(&policy.feature_shape())),
        (
            "features_dtypes",
            Value::Array(protocol::DTYPES.iter().map(|&d| Value::from(d)).collect()),
        ),
        (
            "decoder",
            policy
                .decoder()
                .map_or(Value::Nil, |d| Value::from(d.to_string())),
        ),
        ("trans_grid", sizes(&s.trans_grid.shape())),
        (
            "rot_grid",
            s.rot_grid.map_or(Value::Nil, |g| sizes(&g.shape())),
        ),
        (
            "gripper",
            protocol::map([
                ("open", Value::F64(f64::from(s.gripper.open))),
                ("close", Value::F64(f64::from(s.gripper.close))),
            ]),
        ),
        (
            "max_message_bytes",
            Value::from(config.max_message_bytes as u64),
        ),
    ])
}
