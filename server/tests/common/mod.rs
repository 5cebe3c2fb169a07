//! Test heads, a websocket client speaking msgpack-numpy as openpi_client does, and the core's
//! own decoding path to compare the server against.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::time::Duration;

use actionmap_core::spec::HeadKind;
use actionmap_core::{ActionLayout, Axis, AxisNorm, Decoder, Grid3, Head, HeadSpec, InputMode};
use actionmap_server::{Config, Policy, Server};
use futures_util::{SinkExt, StreamExt};
use rmpv::Value;
use tokio::net::TcpStream;
use tokio::sync::oneshot;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream};

/// A client connection.
pub type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// How long a test waits for any one message.
const PATIENCE: Duration = Duration::from_secs(20);

/// A small head: `xyz g` per observation (H = 39, MetaWorld's state), or `xyz rpy g` per slot.
pub fn spec(kind: HeadKind, per_slot: bool) -> HeadSpec {
    let layout = if per_slot {
        ActionLayout::XYZ_RPY_G
    } else {
        ActionLayout::XYZ_G
    };
    // Non-trivial q01/q99 so that denormalization shows in the actions.
    let norm = (0..layout.dim())
        .map(|d| AxisNorm::new(-0.5 - 0.1 * d as f32, 0.7 + 0.2 * d as f32).unwrap());
    let b = HeadSpec::builder(kind, layout)
        .norm(norm)
        .trans_shape([8, 6, 4])
        .chunk(3);
    if per_slot {
        b.input(InputMode::PerSlot)
            .input_dim(12)
            .widths(16, 2, 12, 8)
            .rot_grid(Grid3::cube(Axis::new(-1.0, 1.0, 5).unwrap(), [5, 5, 5]).unwrap())
    } else {
        b.input(InputMode::PerObservation).input_dim(39)
    }
    .build()
    .unwrap()
}

/// Deterministic, varied parameters for `spec`.
pub fn params(spec: &HeadSpec) -> Vec<f32> {
    (0..spec.param_count().unwrap())
        .map(|i| 0.4 * ((i as f32) * 0.618_034).sin())
        .collect()
}

/// Deterministic features of the shape `spec` takes.
pub fn features(spec: &HeadSpec, seed: f32) -> Vec<f32> {
    (0..spec.feature_len())
        .map(|i| ((i as f32) * 0.37 + seed).sin() * 1.5)
        .collect()
}

/// A policy over the test head `spec`.
pub fn policy(spec: &HeadSpec, decoder: Option<Decoder>) -> Policy {
    Policy::new(spec.clone(), params(spec), decoder).unwrap()
}

/// Actions `[T * D]` by the core's reference path.
pub fn core_actions(spec: &HeadSpec, decoder: &Decoder, features: &[f32]) -> Vec<f32> {
    let p = params(spec);
    let head = Head::new(spec.clone(), &p).unwrap();
    actionmap_host::reference::actions(&head, features, decoder).unwrap()
}

/// A running server; dropping the handle stops its accept loop.
pub struct Running {
    pub addr: SocketAddr,
    _stop: oneshot::Sender<()>,
}

/// Starts a server for `policy` on a free loopback port.
pub async fn start(policy: Policy, config: Config) -> Running {
    let server = Server::bind("127.0.0.1:0", policy, config).await.unwrap();
    let addr = server.local_addr().unwrap();
    let (stop, stopped) = oneshot::channel::<()>();
    tokio::spawn(server.run_until(async {
        let _ = stopped.await;
    }));
    Running { addr, _stop: stop }
}

/// Connects and returns the connection with the metadata map it received first.
pub async fn connect(addr: SocketAddr) -> (Ws, Value) {
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}"))
        .await
        .unwrap();
    let metadata = match next(&mut ws).await {
        Some(Message::Binary(b)) => decode(&b),
        other => panic!("expected binary metadata, got {other:?}"),
    };
    (ws, metadata)
}

/// The next data or close message (pings and pongs skipped), or `None` at the end.
pub async fn next(ws: &mut Ws) -> Option<Message> {
    loop {
        let m = tokio::time::timeout(PATIENCE, ws.next())
            .await
            .expect("no reply in time")?
            .ok()?;
        if !matches!(m, Message::Ping(_) | Message::Pong(_)) {
            return Some(m);
        }
    }
}

/// What the server answered.
#[derive(Debug)]
pub enum Reply {
    /// A msgpack map.
    Map(Value),
    /// A text frame (an error).
    Text(String),
}

/// Sends `bytes` as a binary message and returns the answer.
pub async fn request(ws: &mut Ws, bytes: Vec<u8>) -> Reply {
    ws.send(Message::binary(bytes)).await.unwrap();
    answer(ws).await
}

/// The next answer.
pub async fn answer(ws: &mut Ws) -> Reply {
    match next(ws).await {
        Some(Message::Binary(b)) => Reply::Map(decode(&b)),
        Some(Message::Text(t)) => Reply::Text(t.to_string()),
        other => panic!("expected a reply, got {other:?}"),
    }
}

/// Sends a request that must fail and returns the error text.
pub async fn error_of(ws: &mut Ws, bytes: Vec<u8>) -> String {
    match request(ws, bytes).await {
        Reply::Text(t) => t,
        Reply::Map(m) => panic!("expected an error, got {m}"),
    }
}

/// Sends a request that must succeed and returns the reply map.
pub async fn reply_of(ws: &mut Ws, bytes: Vec<u8>) -> Value {
    match request(ws, bytes).await {
        Reply::Map(m) => m,
        Reply::Text(t) => panic!("expected a reply, got the error {t:?}"),
    }
}

pub fn decode(bytes: &[u8]) -> Value {
    rmpv::decode::read_value(&mut &bytes[..]).unwrap()
}

pub fn encode(v: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    rmpv::encode::write_value(&mut out, v).unwrap();
    out
}

/// A numpy array as `openpi_client.msgpack_numpy` packs it: bin field names, str dtype.
pub fn ndarray(dtype: &str, shape: &[usize], data: Vec<u8>) -> Value {
    let b = |s: &str| Value::Binary(s.as_bytes().to_vec());
    Value::Map(vec![
        (b("__ndarray__"), Value::Boolean(true)),
        (b("data"), Value::Binary(data)),
        (b("dtype"), Value::from(dtype)),
        (
            b("shape"),
            Value::Array(shape.iter().map(|&d| Value::from(d as u64)).collect()),
        ),
    ])
}

pub fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

pub fn f64_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|&x| f64::from(x).to_le_bytes()).collect()
}

/// An observation `{key: value}` (plus an unrelated image-like entry, as real clients send).
pub fn observation(key: &str, value: Value) -> Vec<u8> {
    encode(&Value::Map(vec![
        (Value::from(key), value),
        (
            Value::from("prompt"),
            Value::from("pick up the block and place it"),
        ),
    ]))
}

/// The float32 features observation the head `spec` takes, under `key`.
pub fn valid(spec: &HeadSpec, key: &str, seed: f32) -> Vec<u8> {
    let shape = match spec.input {
        InputMode::PerObservation => vec![spec.in_dim as usize],
        InputMode::PerSlot => vec![spec.chunk(), spec.in_dim as usize],
    };
    observation(
        key,
        ndarray("<f4", &shape, f32_bytes(&features(spec, seed))),
    )
}

/// The entry `key` of a map with str or bin keys.
pub fn get<'a>(v: &'a Value, key: &str) -> &'a Value {
    v.as_map()
        .unwrap_or_else(|| panic!("not a map: {v}"))
        .iter()
        .find(|(k, _)| k.as_str() == Some(key) || k.as_slice() == Some(key.as_bytes()))
        .map(|(_, v)| v)
        .unwrap_or_else(|| panic!("no key {key:?} in {v}"))
}

/// Whether a map has `key`.
pub fn has(v: &Value, key: &str) -> bool {
    v.as_map()
        .unwrap()
        .iter()
        .any(|(k, _)| k.as_str() == Some(key))
}

/// A float32 ndarray map as (shape, values), checked to be what numpy reads back.
pub fn f32_array(v: &Value) -> (Vec<usize>, Vec<f32>) {
    assert_eq!(get(v, "__ndarray__"), &Value::Boolean(true));
    assert_eq!(get(v, "dtype").as_str(), Some("<f4"));
    let shape: Vec<usize> = get(v, "shape")
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_u64().unwrap() as usize)
        .collect();
    let data = get(v, "data").as_slice().unwrap();
    let values: Vec<f32> = data
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(values.len(), shape.iter().product::<usize>());
    (shape, values)
}

/// The largest absolute difference of two equally long slices.
pub fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}
