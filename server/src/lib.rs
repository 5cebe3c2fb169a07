//! Serves an ActionMap head over openpi's websocket policy protocol, so that openpi's Python
//! client (`openpi_client.WebsocketClientPolicy`, `ActionChunkBroker`) drives it unchanged.
//!
//! On connect the server sends a msgpack metadata map; then each binary msgpack observation map
//! is answered with one map: `actions` (a float32 ndarray `[T, D]` in robot units), per-slot
//! `confidence` (peak mass and entropy of each heatmap, the gripper's close probability) and
//! `server_timing` (`infer_ms`, `prev_total_ms`). A message the server cannot answer gets a text
//! frame naming the problem, and the session goes on. `GET /healthz` answers 200 on the same
//! port. The features come from one observation key, `[H]` for a per-observation head and
//! `[T, H]` for a per-slot one, float32, float64 or float16.
//!
//! Modules: [`scan`] (a streaming msgpack reader), [`protocol`] (the msgpack-numpy codec),
//! [`message`] (observation, reply, metadata), [`policy`] (head and decoder to actions, through
//! `actionmap-infer`), [`batch`] (concurrent requests as one forward pass), [`session`] (a
//! connection's episode, for decoders that carry across chunks), [`server`] (connections),
//! [`limits`] (connection cap, timeouts), [`auth`] (the optional API key), [`error`]. The
//! `trainer serve` command is [`serve`] behind a CLI.
//!
//! ```
//! use actionmap_core::HeadSpec;
//! use actionmap_server::{Config, Policy, Server};
//! # #[tokio::main(flavor = "current_thread")]
//! # async fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let spec = HeadSpec::example()?;
//! let params = vec![0.01; spec.param_count()?];
//! let policy = Policy::new(spec, params, None)?;
//! let server = Server::bind("127.0.0.1:0", policy, Config::default()).await?;
//! println!("serving on ws://{}", server.local_addr()?);
//! // A real server awaits a shutdown signal here; this one stops at once.
//! server.run_until(async {}).await;
//! # Ok(())
//! # }
//! ```

pub mod auth;
pub mod batch;
pub mod error;
pub mod limits;
pub mod message;
pub mod policy;
pub mod protocol;
pub mod scan;
pub mod server;
pub mod session;

pub use auth::ApiKey;
pub use error::{RequestError, ServeError};
pub use limits::Limits;
pub use policy::{Carried, Inference, Policy};
pub use server::{serve, Config, Server};
pub use session::{Session, SessionConfig};
