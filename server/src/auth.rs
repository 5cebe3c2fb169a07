//! Optional API-key authentication, as openpi's client offers it: with `api_key=...`,
//! `WebsocketClientPolicy` sends `Authorization: Api-Key <key>` with its upgrade request.

use std::fmt;

use hyper::header::{HeaderMap, AUTHORIZATION};
use subtle::ConstantTimeEq;

/// The environment variable `trainer serve` reads the key from (preferred to `--api-key`,
/// whose value any local user can read in the process list).
pub const API_KEY_ENV: &str = "ACTIONMAP_API_KEY";

/// The scheme openpi's client puts before the key.
const SCHEME: &str = "Api-Key ";

/// A key clients must present; its `Debug` form hides it.
#[derive(Clone, PartialEq, Eq)]
pub struct ApiKey(String);

impl fmt::Debug for ApiKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("ApiKey(..)")
    }
}

/// Why a key cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// An empty key would let every client in.
    #[error("the API key is empty")]
    Empty,
    /// A header value carries visible ASCII only.
    #[error("the API key must be printable ASCII without spaces (it travels in an HTTP header)")]
    NotPrintable,
}

impl ApiKey {
    /// A key of printable ASCII, neither empty nor with spaces.
    pub fn new(key: impl Into<String>) -> Result<ApiKey, KeyError> {
        let key = key.into();
        if key.is_empty() {
            return Err(KeyError::Empty);
        }
        if !key.bytes().all(|b| b.is_ascii_graphic()) {
            return Err(KeyError::NotPrintable);
        }
        Ok(ApiKey(key))
    }

    /// Whether `headers` carry `Authorization: Api-Key <this key>`; the comparison takes the
    /// same time wherever a wrong key first differs.
    pub fn admits(&self, headers: &HeaderMap) -> bool {
        let Some(value) = headers.get(AUTHORIZATION) else {
            return false;
        };
        let Some(given) = value.as_bytes().strip_prefix(SCHEME.as_bytes()) else {
            return false;
        };
        bool::from(given.ct_eq(self.0.as_bytes()))
    }
}
