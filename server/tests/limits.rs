#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! What a client may cost: the connection cap and its close reason, the handshake and idle
//! timeouts, and the API key checked before the upgrade.

mod common;

use std::time::{Duration, Instant};

use actionmap_core::spec::HeadKind;
use actionmap_server::{ApiKey, Config, Limits};
use common::*;
use futures_util::SinkExt;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::{Error as WsError, Message};

/// How long a test waits for the server to act on a timeout it set far shorter.
const PATIENCE: Duration = Duration::from_secs(20);

fn config(limits: Limits, api_key: Option<&str>) -> Config {
    Config {
        obs_key: "state".to_owned(),
        limits,
        api_key: api_key.map(|k| ApiKey::new(k).unwrap()),
        ..Config::default()
    }
}

async fn server(limits: Limits, api_key: Option<&str>) -> (Running, actionmap_core::HeadSpec) {
    let s = spec(HeadKind::Heatmap, false);
    (start(policy(&s, None), config(limits, api_key)).await, s)
}

/// The close frame that ends `ws`, if it ends with one.
async fn close_of(ws: &mut Ws) -> (CloseCode, String) {
    match next(ws).await {
        Some(Message::Close(Some(f))) => (f.code, f.reason.to_string()),
        other => panic!("expected a close frame, got {other:?}"),
    }
}

/// Reads until the server closes the socket; fails if it stays open past [`PATIENCE`].
async fn closed_by_server(tcp: &mut TcpStream) -> Duration {
    let start = Instant::now();
    let mut buf = [0u8; 1024];
    loop {
        match tokio::time::timeout(PATIENCE, tcp.read(&mut buf)).await {
            Ok(Ok(0) | Err(_)) => return start.elapsed(),
            Ok(Ok(_)) => {}
            Err(_) => panic!("the server kept a stalled connection open for {PATIENCE:?}"),
        }
    }
}

#[tokio::test]
async fn the_connection_past_the_cap_is_closed_with_the_reason() {
    let limits = Limits {
        max_connections: 2,
        ..Limits::default()
    };
    let (srv, s) = server(limits, None).await;
    let (mut a, _) = connect(srv.addr).await;
    let (_b, _) = connect(srv.addr).await;
    let (mut c, _) = tokio_tungstenite::connect_async(format!("ws://{}", srv.addr))
        .await
        .unwrap();
    let (code, reason) = close_of(&mut c).await;
    assert_eq!(code, CloseCode::Again);
    assert!(
        reason.contains("connection limit (2, --max-connections)"),
        "{reason}"
    );
    // The served ones go on, and a place freed is taken by the next client.
    reply_of(&mut a, valid(&s, "state", 0.2)).await;
    a.close(None).await.unwrap();
    drop(a);
    let start = Instant::now();
    loop {
        let (mut d, _) = tokio_tungstenite::connect_async(format!("ws://{}", srv.addr))
            .await
            .unwrap();
        match next(&mut d).await {
            Some(Message::Binary(_)) => {
                reply_of(&mut d, valid(&s, "state", 0.4)).await;
                break;
            }
            Some(Message::Close(_)) if start.elapsed() < PATIENCE => {
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            other => panic!("a freed place was not given to a new client: {other:?}"),
        }
    }
}

#[tokio::test]
async fn a_silent_or_dripping_handshake_is_dropped_at_the_timeout() {
    let limits = Limits {
        handshake_timeout: Duration::from_millis(300),
        ..Limits::default()
    };
    let (srv, _) = server(limits, None).await;
    let mut silent = TcpStream::connect(srv.addr).await.unwrap();
    let waited = closed_by_server(&mut silent).await;
    assert!(waited >= Duration::from_millis(250), "{waited:?}");
    // A request line dripped a byte at a time never completes in time either.
    let mut drip = TcpStream::connect(srv.addr).await.unwrap();
    let request = b"GET / HTTP/1.1\r\nHost: localhost\r\nUpgrade: websocket\r\n";
    let start = Instant::now();
    for &byte in request {
        if drip.write_all(&[byte]).await.is_err() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    closed_by_server(&mut drip).await;
    assert!(start.elapsed() < PATIENCE);
    // The server still serves.
    let (_ws, meta) = connect(srv.addr).await;
    assert_eq!(get(&meta, "obs_key").as_str(), Some("state"));
}

#[tokio::test]
async fn an_idle_session_is_closed_and_pings_keep_one_open() {
    let limits = Limits {
        idle_timeout: Duration::from_millis(1000),
        ..Limits::default()
    };
    let (srv, s) = server(limits, None).await;
    let (mut idle, _) = connect(srv.addr).await;
    let start = Instant::now();
    let (code, reason) = close_of(&mut idle).await;
    assert_eq!(code, CloseCode::Normal);
    assert!(
        reason.contains("no message for 1 s (--idle-timeout)"),
        "{reason}"
    );
    assert!(start.elapsed() >= Duration::from_millis(900));
    // A client that pings (openpi's does, every 20 s) is not idle.
    let (mut alive, _) = connect(srv.addr).await;
    for _ in 0..15 {
        alive.send(Message::Ping(Vec::new().into())).await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    reply_of(&mut alive, valid(&s, "state", 0.1)).await;
}

#[tokio::test]
async fn the_api_key_is_required_before_the_upgrade() {
    let (srv, _) = server(Limits::default(), Some("s3cret-key")).await;
    let url = format!("ws://{}", srv.addr);
    let attempt = |key: Option<&'static str>| {
        let mut request = url.clone().into_client_request().unwrap();
        if let Some(k) = key {
            request
                .headers_mut()
                .insert("Authorization", k.parse().unwrap());
        }
        tokio_tungstenite::connect_async(request)
    };
    for key in [
        None,
        Some("Api-Key wrong"),
        Some("Api-Key s3cret-ke"),
        Some("Bearer s3cret-key"),
    ] {
        match attempt(key).await {
            Err(WsError::Http(response)) => {
                assert_eq!(response.status(), 401, "{key:?}");
                let body =
                    String::from_utf8_lossy(response.body().as_deref().unwrap_or(&[])).into_owned();
                assert!(body.contains("requires an API key"), "{key:?}: {body}");
                assert!(body.contains("api_key="), "{key:?}: {body}");
            }
            Err(e) => panic!("{key:?}: expected HTTP 401, got {e}"),
            Ok(_) => panic!("{key:?}: the upgrade succeeded without the right key"),
        }
    }
    let (mut ws, _) = attempt(Some("Api-Key s3cret-key")).await.unwrap();
    assert!(matches!(next(&mut ws).await, Some(Message::Binary(_))));
    // The health probe needs no key.
    let mut tcp = TcpStream::connect(srv.addr).await.unwrap();
    tcp.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
        .await
        .unwrap();
    let mut text = String::new();
    tcp.read_to_string(&mut text).await.unwrap();
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
}

#[test]
fn api_keys_that_cannot_travel_in_a_header_are_refused() {
    assert_eq!(
        ApiKey::new("").unwrap_err().to_string(),
        "the API key is empty"
    );
    assert!(ApiKey::new("two words")
        .unwrap_err()
        .to_string()
        .contains("printable ASCII without spaces"));
    assert_eq!(
        format!("{:?}", ApiKey::new("hidden").unwrap()),
        "ApiKey(..)"
    );
}
