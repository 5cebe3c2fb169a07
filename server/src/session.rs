//! Per-connection state: the chunk a client is executing, for decoders that carry across
//! chunks (`chain:...:carry`, `chain:...:ensemble`).
//!
//! One connection is one episode. The server must know how far the client got into the previous
//! chunk when the next observation comes: openpi's client sends no step index and its `reset()`
//! does nothing, so the offset comes from either
//!
//! - the optional observation key `step` (an integer: the observation's time step in the
//!   episode; the offset is its difference from the previous one, and a step that does not
//!   advance starts a new episode), or
//! - `--replan K` given at start-up: the client executes `K` actions per query (openpi's
//!   `ActionChunkBroker` with `action_horizon = K`).
//!
//! The optional key `reset` (a boolean or an integer; true starts a new episode) and a new
//! connection forget the carried chunk. Without either source of the offset a carrying decoder
//! decodes each chunk on its own. The metadata's `session` map names the keys and `K`.

use actionmap_core::Decoder;
use rmpv::{Value, ValueRef};

use crate::error::RequestError;
use crate::policy::Carried;
use crate::protocol;

/// How the server learns the client's progress through a chunk.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SessionConfig {
    /// Actions the client executes per query (`--replan`), when it says.
    pub replan: Option<usize>,
    /// Observation key of the optional step index.
    pub step_key: String,
    /// Observation key of the optional reset flag.
    pub reset_key: String,
}

impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig {
            replan: None,
            step_key: "step".to_owned(),
            reset_key: "reset".to_owned(),
        }
    }
}

/// What one observation says about its episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Marks {
    /// Its time step in the episode, when sent.
    pub step: Option<i64>,
    /// Whether it starts a new episode.
    pub reset: bool,
}

/// Reads the optional step and reset keys of the observation `bytes`.
pub fn marks(bytes: &[u8], config: &SessionConfig) -> Result<Marks, RequestError> {
    let value = protocol::decode(bytes)?;
    let ValueRef::Map(map) = &value else {
        return Err(RequestError::NotMap(protocol::kind(&value)));
    };
    let step = match protocol::get(map, &config.step_key) {
        None | Some(ValueRef::Nil) => None,
        Some(v) => Some(integer(v).ok_or_else(|| RequestError::Marker {
            key: config.step_key.clone(),
            expected: "an integer time step",
            got: protocol::kind(v),
        })?),
    };
    let reset = match protocol::get(map, &config.reset_key) {
        None | Some(ValueRef::Nil) => false,
        Some(ValueRef::Boolean(b)) => *b,
        Some(v) => {
            integer(v).ok_or_else(|| RequestError::Marker {
                key: config.reset_key.clone(),
                expected: "a boolean or an integer",
                got: protocol::kind(v),
            })? != 0
        }
    };
    Ok(Marks { step, reset })
}

/// An integer, a boolean, or a numpy scalar holding one (openpi packs `np.int64(3)` as
/// `{__npgeneric__: True, data: 3, dtype: "<i8"}`).
fn integer(v: &ValueRef<'_>) -> Option<i64> {
    match v {
        ValueRef::Integer(i) => i.as_i64(),
        ValueRef::Boolean(b) => Some(i64::from(*b)),
        ValueRef::Map(m) if protocol::get(m, "__npgeneric__").is_some() => {
            protocol::get(m, "data").and_then(integer)
        }
        _ => None,
    }
}

/// One connection's episode: the chunk sent last, and the step it was computed at.
#[derive(Debug, Default)]
pub struct Session {
    prev: Option<Carried>,
    prev_step: Option<i64>,
}

impl Session {
    /// A new episode.
    pub fn new() -> Session {
        Session::default()
    }

    /// For the observation marked `marks`: the previous chunk and how many of its actions
    /// were executed, when they are known; forgets it on a new episode.
    pub fn before(&mut self, marks: Marks, config: &SessionConfig) -> Option<(&Carried, usize)> {
        let offset = match (marks.step, self.prev_step) {
            (Some(now), Some(before)) if now > before => usize::try_from(now - before).ok(),
            (Some(_), _) => None,
            (None, _) => config.replan,
        };
        let fresh = marks.reset || (marks.step.is_some() && offset.is_none());
        if fresh {
            self.prev = None;
        }
        self.prev_step = marks.step;
        Some((self.prev.as_ref()?, offset?))
    }

    /// Keeps `carried`, the chunk just sent.
    pub fn after(&mut self, carried: Carried) {
        self.prev = Some(carried);
    }
}

/// The metadata's `session` entry: the keys read, `replan`, and whether the decoder carries.
pub fn metadata(config: &SessionConfig, decoder: Option<Decoder>) -> Value {
    let carries =
        matches!(decoder, Some(Decoder::Chain(c)) if c.carry != actionmap_core::Carry::Off);
    protocol::map([
        ("carries", Value::Boolean(carries)),
        (
            "replan",
            config.replan.map_or(Value::Nil, |k| Value::from(k as u64)),
        ),
        ("step_key", Value::from(config.step_key.as_str())),
        ("reset_key", Value::from(config.reset_key.as_str())),
    ])
}
