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
use rmpv::Value;

use crate::error::RequestError;
use crate::policy::Carried;
use crate::protocol;
use crate::scan::{Head, Reader};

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

/// Reads the optional step and reset keys of the observation `bytes`, walking it in place
/// (as `message::features` does: nothing is built, whatever the message holds).
pub fn marks(bytes: &[u8], config: &SessionConfig) -> Result<Marks, RequestError> {
    let (mut r, entries, depth) = Reader::map(bytes)?;
    let mut marks = Marks::default();
    for _ in 0..entries {
        let name = r.head()?;
        r.skip_contents(name, depth)?;
        let value = r.head()?;
        let key = name.text();
        if key == Some(config.step_key.as_bytes()) {
            marks.step = match value {
                Head::Nil => None,
                _ => Some(integer(&mut r, value, depth).and_then(|v| {
                    v.ok_or_else(|| {
                        marker(&config.step_key, "a non-negative integer time step", value)
                    })
                })?),
            };
        } else if key == Some(config.reset_key.as_bytes()) {
            marks.reset = match value {
                Head::Nil => false,
                Head::Bool(b) => b,
                _ => {
                    integer(&mut r, value, depth)?.ok_or_else(|| {
                        marker(&config.reset_key, "a boolean or an integer", value)
                    })? != 0
                }
            };
        } else {
            r.skip_contents(value, depth)?;
        }
    }
    r.finish()?;
    Ok(marks)
}

fn marker(key: &str, expected: &'static str, got: Head<'_>) -> RequestError {
    RequestError::Marker {
        key: key.to_owned(),
        expected,
        got: got.kind(),
    }
}

/// The value after `head`: a non-negative integer, a boolean, or a numpy scalar holding one
/// (openpi packs `np.int64(3)` as `{__npgeneric__: True, data: 3, dtype: "<i8"}`); `None` for
/// anything else. The value is consumed either way.
fn integer<'a>(
    r: &mut Reader<'a>,
    head: Head<'a>,
    depth: usize,
) -> Result<Option<i64>, RequestError> {
    match head {
        Head::Int(v) => Ok(v.and_then(|v| i64::try_from(v).ok())),
        Head::Bool(b) => Ok(Some(i64::from(b))),
        Head::Map(n) => {
            let inner = r.enter(depth)?;
            let (mut generic, mut data) = (false, None);
            for _ in 0..n {
                let name = r.head()?;
                r.skip_contents(name, inner)?;
                let value = r.head()?;
                match name.text() {
                    Some(b"__npgeneric__") => {
                        generic = true;
                        r.skip_contents(value, inner)?;
                    }
                    Some(b"data") => data = integer(r, value, inner)?,
                    _ => r.skip_contents(value, inner)?,
                }
            }
            Ok(data.filter(|_| generic))
        }
        _ => {
            r.skip_contents(head, depth)?;
            Ok(None)
        }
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

    /// For the observation marked `marks`: the previous chunk (moved out: the answer's chunk
    /// replaces it, and a request that fails leaves the next to start afresh) and how many of
    /// its actions were executed, when they are known; forgets it on a new episode.
    pub fn before(&mut self, marks: Marks, config: &SessionConfig) -> Option<(Carried, usize)> {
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
        let prev = self.prev.take()?;
        Some((prev, offset?))
    }

    /// Keeps `carried`, the chunk just sent (nothing for a decoder that does not carry).
    pub fn after(&mut self, carried: Option<Carried>) {
        self.prev = carried;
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
