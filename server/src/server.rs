//! Connections: HTTP/1.1 on one port, `/healthz` answered in plain HTTP, every other path
//! upgraded to a websocket policy session.
//!
//! hyper parses the HTTP side, so a health probe needs no websocket headers (openpi answers
//! `/healthz` the same way); hyper-tungstenite upgrades the rest to tokio-tungstenite streams.
//! Each session answers its requests in order; their inference runs on one inference thread,
//! which batches the requests of concurrent sessions that arrive together (`batch`), so the
//! reactor only moves bytes and parses observations in place.
//!
//! What a client may cost is bounded ([`Limits`]): at most `max_connections` are served at once
//! (the next gets a websocket close, 1013, saying so, and as many again past that are dropped
//! unanswered), the HTTP handshake must finish within `handshake_timeout`, and a session that
//! sends nothing (nor takes its replies) for `idle_timeout` is closed. With an API key, an
//! upgrade request without `Authorization: Api-Key <key>` gets HTTP 401 and no websocket.

use std::convert::Infallible;
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use http_body_util::Full;
use hyper::body::{Bytes, Incoming};
use hyper::header::{HeaderValue, UPGRADE, WWW_AUTHENTICATE};
use hyper::{Request, Response, StatusCode};
use hyper_tungstenite::tungstenite::error::CapacityError;
use hyper_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use hyper_tungstenite::tungstenite::protocol::{CloseFrame, WebSocketConfig};
use hyper_tungstenite::tungstenite::{Error as WsError, Message};
use hyper_tungstenite::{HyperWebsocket, HyperWebsocketStream};
use hyper_util::rt::TokioIo;
use tokio::net::{TcpListener, TcpStream, ToSocketAddrs};

use crate::auth::ApiKey;
use crate::batch::Batcher;
use crate::error::{RequestError, ServeError};
use crate::limits::{Limits, Slot, Slots};
use crate::message::{self, Timing};
use crate::policy::Policy;
use crate::protocol;
use crate::session::{self, Session, SessionConfig};

/// Default `--max-message-bytes`: 16 MiB.
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 16 << 20;

/// A message up to this many times the limit is read, refused and the connection kept; a
/// longer one is refused from its frame header, and since its payload cannot be skipped
/// without reading it, the connection is closed (1009) rather than buffer it.
pub const HARD_LIMIT_FACTOR: usize = 4;

/// How long the accept loop waits after a failed accept (say, out of file descriptors).
const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);

/// What the server reads from each observation, and what it lets a client cost.
#[derive(Debug, Clone)]
pub struct Config {
    /// Observation key holding the features.
    pub obs_key: String,
    /// Largest message answered with actions; larger ones get an error.
    pub max_message_bytes: usize,
    /// Connection cap and timeouts.
    pub limits: Limits,
    /// The key clients must present, if any.
    pub api_key: Option<ApiKey>,
    /// How a connection's episode is followed (decoders that carry across chunks).
    pub session: SessionConfig,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            obs_key: "features".to_owned(),
            max_message_bytes: DEFAULT_MAX_MESSAGE_BYTES,
            limits: Limits::default(),
            api_key: None,
            session: SessionConfig::default(),
        }
    }
}

/// State every connection shares.
#[derive(Debug)]
struct Shared {
    policy: Policy,
    config: Config,
    metadata: Bytes,
    batcher: Batcher,
}

/// A bound policy server, not yet accepting.
#[derive(Debug)]
pub struct Server {
    listener: TcpListener,
    shared: Arc<Shared>,
    /// Connections being served.
    served: Arc<Slots>,
    /// Connections over the cap being told so.
    refused: Arc<Slots>,
}

impl Server {
    /// Binds `addr` for `policy` (port 0 picks a free one).
    pub async fn bind(
        addr: impl ToSocketAddrs,
        policy: Policy,
        config: Config,
    ) -> io::Result<Server> {
        let listener = TcpListener::bind(addr).await?;
        let mut metadata = message::metadata(&policy, &config);
        if let rmpv::Value::Map(entries) = &mut metadata {
            let entry = session::metadata(&config.session, policy.decoder());
            entries.push((rmpv::Value::from("session"), entry));
        }
        let metadata = Bytes::from(protocol::encode(&metadata));
        let max = config.limits.max_connections;
        let batcher = Batcher::start(policy.clone())?;
        let shared = Arc::new(Shared {
            policy,
            config,
            metadata,
            batcher,
        });
        Ok(Server {
            listener,
            shared,
            served: Slots::new(max),
            refused: Slots::new(max),
        })
    }

    /// The address bound.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// Accepts connections until `shutdown` completes; sessions already open run on until
    /// their client leaves or the runtime stops.
    pub async fn run_until(self, shutdown: impl Future<Output = ()>) {
        tokio::pin!(shutdown);
        loop {
            tokio::select! {
                () = &mut shutdown => return,
                accepted = self.listener.accept() => match accepted {
                    Ok((stream, _)) => {
                        let shared = Arc::clone(&self.shared);
                        let admission = match self.served.acquire() {
                            Some(slot) => Some((true, slot)),
                            None => self.refused.acquire().map(|slot| (false, slot)),
                        };
                        if let Some((served, slot)) = admission {
                            let admission = Admission { served, _slot: Arc::new(slot) };
                            tokio::spawn(connection(stream, shared, admission));
                        }
                        // Past both caps the stream is dropped: closed unanswered.
                    }
                    Err(e) => {
                        eprintln!("actionmap-server: accept failed: {e}");
                        tokio::time::sleep(ACCEPT_BACKOFF).await;
                    }
                },
            }
        }
    }
}

/// Serves `policy` on `host:port` until SIGINT or SIGTERM, on a runtime of its own;
/// `on_listening` receives the bound address (with the real port when `port` is 0).
pub fn serve(
    host: &str,
    port: u16,
    policy: Policy,
    config: Config,
    on_listening: impl FnOnce(SocketAddr),
) -> Result<(), ServeError> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(ServeError::Runtime)?;
    runtime.block_on(async {
        // Installed before the server announces itself, so a signal sent right after the
        // announcement never meets the default, fatal disposition.
        let shutdown = shutdown_signal().map_err(ServeError::Runtime)?;
        let server = Server::bind((host, port), policy, config)
            .await
            .map_err(|source| ServeError::Bind {
                addr: format!("{host}:{port}"),
                source,
            })?;
        on_listening(server.local_addr().map_err(ServeError::Runtime)?);
        server.run_until(shutdown).await;
        Ok::<(), ServeError>(())
    })?;
    // In-flight inferences get a moment to finish; idle sessions are dropped.
    runtime.shutdown_timeout(Duration::from_secs(1));
    Ok(())
}

/// Completes on SIGINT or SIGTERM; the handlers are registered when this returns.
#[cfg(unix)]
fn shutdown_signal() -> io::Result<impl Future<Output = ()>> {
    use tokio::signal::unix::{signal, SignalKind};
    let mut interrupt = signal(SignalKind::interrupt())?;
    let mut terminate = signal(SignalKind::terminate())?;
    Ok(async move {
        tokio::select! {
            _ = interrupt.recv() => {}
            _ = terminate.recv() => {}
        }
    })
}

/// Completes on Ctrl-C.
#[cfg(not(unix))]
fn shutdown_signal() -> io::Result<impl Future<Output = ()>> {
    Ok(async {
        let _ = tokio::signal::ctrl_c().await;
    })
}

/// Whether a connection is served or only told that the server is full, and its slot, held
/// for as long as the connection or its session lives.
#[derive(Debug, Clone)]
struct Admission {
    served: bool,
    _slot: Arc<Slot>,
}

/// One TCP connection: HTTP until it upgrades, within the handshake timeout.
async fn connection(stream: TcpStream, shared: Arc<Shared>, admission: Admission) {
    // Requests and replies are single small messages: send each at once instead of letting
    // Nagle's algorithm hold it for the peer's delayed ACK.
    let _ = stream.set_nodelay(true);
    let timeout = shared.config.limits.handshake_timeout;
    let service =
        hyper::service::service_fn(move |req| route(req, Arc::clone(&shared), admission.clone()));
    // An error here is this peer's (a reset, a malformed request) and ends only its connection;
    // so does a handshake still unfinished at the timeout (a slow or silent peer).
    let http = hyper::server::conn::http1::Builder::new()
        .serve_connection(TokioIo::new(stream), service)
        .with_upgrades();
    let _ = tokio::time::timeout(timeout, http).await;
}

/// A plain-text response.
fn plain(status: StatusCode, body: String) -> Response<Full<Bytes>> {
    let mut response = Response::new(Full::new(Bytes::from(body)));
    *response.status_mut() = status;
    response
}

async fn route(
    mut request: Request<Incoming>,
    shared: Arc<Shared>,
    admission: Admission,
) -> Result<Response<Full<Bytes>>, Infallible> {
    if request.uri().path() == "/healthz" {
        return Ok(plain(StatusCode::OK, "OK\n".to_owned()));
    }
    if !hyper_tungstenite::is_upgrade_request(&request) {
        let mut response = plain(
            StatusCode::UPGRADE_REQUIRED,
            "a websocket policy server (openpi's protocol): connect with a websocket client such \
             as openpi_client.WebsocketClientPolicy; GET /healthz is the health check\n"
                .to_owned(),
        );
        response
            .headers_mut()
            .insert(UPGRADE, HeaderValue::from_static("websocket"));
        return Ok(response);
    }
    if let Some(key) = &shared.config.api_key {
        if !key.admits(request.headers()) {
            let mut response = plain(
                StatusCode::UNAUTHORIZED,
                "this server requires an API key: send `Authorization: Api-Key <key>` \
                 (openpi_client.WebsocketClientPolicy(..., api_key=KEY))\n"
                    .to_owned(),
            );
            response
                .headers_mut()
                .insert(WWW_AUTHENTICATE, HeaderValue::from_static("Api-Key"));
            return Ok(response);
        }
    }
    let hard = shared
        .config
        .max_message_bytes
        .saturating_mul(HARD_LIMIT_FACTOR);
    let config = WebSocketConfig::default()
        .max_message_size(Some(hard))
        .max_frame_size(Some(hard));
    match hyper_tungstenite::upgrade(&mut request, Some(config)) {
        Ok((response, websocket)) => {
            tokio::spawn(session(websocket, shared, admission));
            Ok(response)
        }
        Err(e) => Ok(plain(StatusCode::BAD_REQUEST, format!("{e}\n"))),
    }
}

/// The close reason a client over the connection cap receives.
pub fn full_reason(max_connections: usize) -> String {
    format!(
        "the server is at its connection limit ({max_connections}, --max-connections); \
         try again later"
    )
}

/// One websocket client: metadata, then one reply per observation until it leaves or idles
/// past the timeout; a client over the connection cap is closed at once, with the reason.
async fn session(websocket: HyperWebsocket, shared: Arc<Shared>, admission: Admission) {
    let limits = shared.config.limits;
    let Ok(Ok(mut ws)) = tokio::time::timeout(limits.handshake_timeout, websocket).await else {
        return;
    };
    if !admission.served {
        let frame = CloseFrame {
            code: CloseCode::Again,
            reason: full_reason(limits.max_connections).into(),
        };
        let _ = tokio::time::timeout(limits.handshake_timeout, ws.close(Some(frame))).await;
        return;
    }
    let idle = limits.idle_timeout;
    let sent = tokio::time::timeout(idle, ws.send(Message::binary(shared.metadata.clone()))).await;
    if !matches!(sent, Ok(Ok(()))) {
        return;
    }
    let mut episode = Session::new();
    let mut prev_total_ms = None;
    loop {
        let received = match tokio::time::timeout(idle, ws.next()).await {
            Ok(Some(received)) => received,
            Ok(None) => return,
            Err(_) => {
                let frame = CloseFrame {
                    code: CloseCode::Normal,
                    reason: idle_reason(idle).into(),
                };
                let _ = tokio::time::timeout(idle, ws.close(Some(frame))).await;
                return;
            }
        };
        let arrived = Instant::now();
        let bytes = match received {
            Ok(Message::Binary(bytes)) => bytes,
            Ok(Message::Text(_)) | Err(WsError::Utf8(_)) => {
                if send_error(&mut ws, &RequestError::TextFrame, idle)
                    .await
                    .is_err()
                {
                    return;
                }
                continue;
            }
            // Pings are answered and a close is acknowledged by tungstenite itself; after a
            // close the stream ends.
            Ok(_) => continue,
            Err(WsError::Capacity(CapacityError::MessageTooLong { size, max_size })) => {
                let e = RequestError::Oversized {
                    size,
                    limit: max_size,
                };
                let _ = send_error(&mut ws, &e, idle).await;
                let frame = CloseFrame {
                    code: CloseCode::Size,
                    reason: "message too big".into(),
                };
                let _ = tokio::time::timeout(idle, ws.close(Some(frame))).await;
                return;
            }
            Err(_) => return,
        };
        let limit = shared.config.max_message_bytes;
        let reply = if bytes.len() > limit {
            Err(RequestError::TooLarge {
                size: bytes.len(),
                limit,
            })
        } else {
            // A panic in inference (the inference thread gone) ends the session.
            let Some(reply) = respond(&shared, &bytes, &mut episode, prev_total_ms).await else {
                return;
            };
            reply
        };
        let answered = match reply {
            Ok(bytes) => send(&mut ws, Message::binary(bytes), idle)
                .await
                .map(|()| true),
            Err(e) => send_error(&mut ws, &e, idle).await.map(|()| false),
        };
        match answered {
            Ok(true) => prev_total_ms = Some(millis(arrived.elapsed())),
            Ok(false) => {}
            Err(()) => return,
        }
    }
}

/// The close reason of a session idle for `idle`.
pub fn idle_reason(idle: Duration) -> String {
    format!(
        "no message for {} s (--idle-timeout): closing",
        idle.as_secs_f64()
    )
}

/// Decodes one observation, runs it through the batcher (after the episode's previous chunk,
/// for a decoder that carries) and encodes the reply; `None` if the inference thread is gone.
async fn respond(
    shared: &Shared,
    bytes: &[u8],
    episode: &mut Session,
    prev_total_ms: Option<f64>,
) -> Option<Result<Bytes, RequestError>> {
    let parsed = message::features(bytes, &shared.config.obs_key, &shared.policy).and_then(|f| {
        let marks = if shared.policy.carries() {
            session::marks(bytes, &shared.config.session)?
        } else {
            session::Marks::default()
        };
        Ok((f, marks))
    });
    let (features, marks) = match parsed {
        Ok(p) => p,
        Err(e) => return Some(Err(e)),
    };
    let prev = episode.before(marks, &shared.config.session);
    let answer = match shared.batcher.infer(features, prev).await? {
        Ok(a) => a,
        Err(e) => return Some(Err(e.into())),
    };
    episode.after(answer.carried);
    let timing = Timing {
        infer_ms: answer.infer_ms,
        prev_total_ms,
    };
    let reply = message::reply(&answer.inference, &shared.policy, &timing);
    Some(Ok(Bytes::from(protocol::encode(&reply))))
}

/// Sends `message`, unless the client takes longer than `timeout` to accept it.
async fn send(
    ws: &mut HyperWebsocketStream,
    message: Message,
    timeout: Duration,
) -> Result<(), ()> {
    match tokio::time::timeout(timeout, ws.send(message)).await {
        Ok(Ok(())) => Ok(()),
        _ => Err(()),
    }
}

/// Sends `error` as a text frame, which openpi's client raises as an exception.
async fn send_error(
    ws: &mut HyperWebsocketStream,
    error: &RequestError,
    timeout: Duration,
) -> Result<(), ()> {
    send(ws, Message::text(error.to_string()), timeout).await
}

fn millis(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}
