#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]
//! The server against a websocket client speaking openpi's protocol: metadata on connect, actions
//! equal to the core's decoding, a text error for every kind of bad message with the session
//! going on, concurrent clients, `/healthz`.

mod common;

use std::time::Duration;

use actionmap_core::spec::HeadKind;
use actionmap_core::Decoder;
use actionmap_host::WeightsError;
use actionmap_server::{Config, Policy, ServeError};
use common::*;
use futures_util::SinkExt;
use rmpv::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::protocol::frame::coding::CloseCode;
use tokio_tungstenite::tungstenite::Message;

fn config(key: &str) -> Config {
    Config {
        obs_key: key.to_owned(),
        ..Config::default()
    }
}

#[tokio::test]
async fn metadata_arrives_first_and_describes_the_head() {
    let s = spec(HeadKind::Heatmap, false);
    let srv = start(policy(&s, None), config("state")).await;
    let (_ws, meta) = connect(srv.addr).await;
    assert_eq!(get(&meta, "head").as_str(), Some("heatmap"));
    assert_eq!(get(&meta, "layout").as_str(), Some("xyz g"));
    assert_eq!(get(&meta, "action_horizon").as_u64(), Some(3));
    assert_eq!(get(&meta, "action_dim").as_u64(), Some(4));
    assert_eq!(get(&meta, "obs_key").as_str(), Some("state"));
    assert_eq!(
        get(&meta, "features_shape"),
        &Value::Array(vec![Value::from(39)])
    );
    assert_eq!(get(&meta, "decoder").as_str(), Some("topk:10:1.0"));
}

/// Checks one reply against the core path for `features`.
fn check_reply(reply: &Value, s: &actionmap_core::HeadSpec, d: &Decoder, features: &[f32]) {
    let (shape, actions) = f32_array(get(reply, "actions"));
    assert_eq!(shape, [s.chunk(), s.layout.dim()]);
    let want = core_actions(s, d, features);
    let diff = max_diff(&actions, &want);
    assert!(diff <= 1e-6, "server and core differ by {diff:e}");
    let confidence = get(reply, "confidence");
    let branches: &[&str] = match (s.kind, s.rot_grid.is_some()) {
        (HeadKind::Heatmap, false) => &["translation"],
        (HeadKind::Heatmap, true) => &["translation", "rotation"],
        (HeadKind::Regression, _) => &[],
    };
    for b in branches {
        for field in ["peak_mass", "entropy"] {
            let (shape, v) = f32_array(get(get(confidence, b), field));
            assert_eq!(shape, [s.chunk()], "{b}.{field}");
            assert!(
                v.iter().all(|x| (0.0..=1.0).contains(x)),
                "{b}.{field}: {v:?}"
            );
        }
    }
    assert!(!has(confidence, "rotation") || s.rot_grid.is_some());
    let (shape, p) = f32_array(get(get(confidence, "gripper"), "p_close"));
    assert_eq!(shape, [s.chunk()]);
    assert!(p.iter().all(|x| (0.0..=1.0).contains(x)));
    let infer_ms = get(get(reply, "server_timing"), "infer_ms")
        .as_f64()
        .unwrap();
    assert!(infer_ms >= 0.0);
}

async fn actions_match_the_core(kind: HeadKind, per_slot: bool, decoder: Option<Decoder>) {
    let s = spec(kind, per_slot);
    let d = decoder.unwrap_or(s.decoder);
    let srv = start(policy(&s, decoder), config("features")).await;
    let (mut ws, _) = connect(srv.addr).await;
    for seed in [0.0, 1.3, -2.1] {
        let reply = reply_of(&mut ws, valid(&s, "features", seed)).await;
        check_reply(&reply, &s, &d, &features(&s, seed));
        // openpi reports the previous request's total from the second reply on.
        assert_eq!(
            has(get(&reply, "server_timing"), "prev_total_ms"),
            seed != 0.0
        );
    }
}

#[tokio::test]
async fn heatmap_per_observation_actions_match_the_core() {
    actions_match_the_core(HeadKind::Heatmap, false, None).await;
}

#[tokio::test]
async fn heatmap_per_slot_rotation_actions_match_the_core() {
    actions_match_the_core(HeadKind::Heatmap, true, None).await;
}

#[tokio::test]
async fn regression_actions_match_the_core() {
    actions_match_the_core(HeadKind::Regression, false, None).await;
    actions_match_the_core(HeadKind::Regression, true, None).await;
}

#[tokio::test]
async fn the_decoder_flag_picks_the_decoder() {
    for d in ["argmax", "softargmax:0.3", "mean:5", "topk:3:0.5:fast"] {
        actions_match_the_core(HeadKind::Heatmap, false, Some(d.parse().unwrap())).await;
    }
}

#[tokio::test]
async fn float64_and_float16_features_are_read() {
    let s = spec(HeadKind::Heatmap, false);
    let srv = start(policy(&s, None), config("state")).await;
    let (mut ws, _) = connect(srv.addr).await;
    let f = features(&s, 0.7);
    let reply = reply_of(
        &mut ws,
        observation("state", ndarray("<f8", &[39], f64_bytes(&f))),
    )
    .await;
    check_reply(&reply, &s, &s.decoder, &f);
    let halves: Vec<f32> = f.iter().map(|&x| half::f16::from_f32(x).to_f32()).collect();
    let bytes = f
        .iter()
        .flat_map(|&x| half::f16::from_f32(x).to_le_bytes())
        .collect();
    let reply = reply_of(&mut ws, observation("state", ndarray("<f2", &[39], bytes))).await;
    check_reply(&reply, &s, &s.decoder, &halves);
}

/// Every kind of bad message, with a piece of the error text the client must receive.
fn garbage(s: &actionmap_core::HeadSpec) -> Vec<(&'static str, Vec<u8>, &'static str)> {
    let f = features(s, 0.0);
    let arr = |dtype: &str, shape: &[usize], data: Vec<u8>| {
        observation("state", ndarray(dtype, shape, data))
    };
    let mut nan = f.clone();
    nan[7] = f32::NAN;
    let mut inf = f.clone();
    inf[38] = f32::NEG_INFINITY;
    let mut huge: Vec<u8> = f64_bytes(&f);
    huge[8 * 5..8 * 6].copy_from_slice(&1e300f64.to_le_bytes());
    let mut trailing = valid(s, "state", 0.0);
    trailing.push(0xc0);
    let without = |field: &str| {
        let Value::Map(mut m) = ndarray("<f4", &[39], f32_bytes(&f)) else {
            unreachable!()
        };
        m.retain(|(k, _)| k.as_slice() != Some(field.as_bytes()));
        observation("state", Value::Map(m))
    };
    vec![
        (
            "not msgpack",
            vec![0xdd, 0xff, 0xff, 0xff, 0xff, 0x01],
            "not msgpack",
        ),
        ("empty", vec![], "not msgpack"),
        (
            "truncated",
            valid(s, "state", 0.0)[..20].to_vec(),
            "not msgpack",
        ),
        (
            "trailing bytes",
            trailing,
            "1 bytes after its msgpack value",
        ),
        (
            "not a map",
            encode(&Value::Array(vec![Value::from(1)])),
            "must be a msgpack map, got an array",
        ),
        (
            "missing key",
            observation("obs", Value::from(1)),
            "no key \"state\" (it has keys \"obs\", \"prompt\")",
        ),
        (
            "not an ndarray",
            observation("state", Value::from("hello")),
            "\"state\" must be a numpy array",
        ),
        (
            "a plain list",
            observation("state", Value::Array(vec![Value::F64(0.5); 39])),
            "got an array",
        ),
        ("no dtype", without("dtype"), "field \"dtype\" is missing"),
        ("no data", without("data"), "field \"data\" is missing"),
        ("no shape", without("shape"), "field \"shape\" is missing"),
        (
            "int dtype",
            arr("<i8", &[39], vec![0; 39 * 8]),
            "dtype \"<i8\" is not supported",
        ),
        (
            "bool dtype",
            arr("|b1", &[39], vec![0; 39]),
            "dtype \"|b1\" is not supported",
        ),
        (
            "short data",
            arr("<f4", &[39], vec![0; 100]),
            "100 data bytes do not hold shape [39]",
        ),
        (
            "wrong shape",
            arr("<f4", &[38], vec![0; 38 * 4]),
            "shape [38] does not fit the head, which takes [39]",
        ),
        (
            "per-slot shape",
            arr("<f4", &[3, 39], vec![0; 3 * 39 * 4]),
            "shape [3, 39] does not fit",
        ),
        (
            "NaN",
            arr("<f4", &[39], f32_bytes(&nan)),
            "value NaN at index [7]",
        ),
        (
            "infinity",
            arr("<f4", &[39], f32_bytes(&inf)),
            "value -inf at index [38]",
        ),
        (
            "f64 beyond f32",
            arr("<f8", &[39], huge),
            "value 1e300 at index [5] is not a finite float32",
        ),
    ]
}

#[tokio::test]
async fn every_bad_message_gets_a_text_error_and_the_session_goes_on() {
    let s = spec(HeadKind::Heatmap, false);
    let srv = start(policy(&s, None), config("state")).await;
    let (mut ws, _) = connect(srv.addr).await;
    for (name, bytes, want) in garbage(&s) {
        let text = error_of(&mut ws, bytes).await;
        assert!(text.contains(want), "{name}: {text:?} lacks {want:?}");
        let reply = reply_of(&mut ws, valid(&s, "state", 0.5)).await;
        check_reply(&reply, &s, &s.decoder, &features(&s, 0.5));
    }
    ws.send(Message::text("{\"state\": [1, 2, 3]}"))
        .await
        .unwrap();
    let text = match answer(&mut ws).await {
        Reply::Text(t) => t,
        Reply::Map(m) => panic!("a text frame got {m}"),
    };
    assert!(text.contains("got a text frame"), "{text}");
    reply_of(&mut ws, valid(&s, "state", 0.5)).await;
}

#[tokio::test]
async fn per_slot_shapes_are_checked_with_a_multi_dimensional_index() {
    let s = spec(HeadKind::Heatmap, true);
    let srv = start(policy(&s, None), config("features")).await;
    let (mut ws, _) = connect(srv.addr).await;
    let text = error_of(
        &mut ws,
        observation("features", ndarray("<f4", &[12], vec![0; 48])),
    )
    .await;
    assert!(
        text.contains("shape [12] does not fit the head, which takes [3, 12]"),
        "{text}"
    );
    let mut f = features(&s, 0.0);
    f[12 + 5] = f32::NAN;
    let bad = observation("features", ndarray("<f4", &[3, 12], f32_bytes(&f)));
    let text = error_of(&mut ws, bad).await;
    assert!(text.contains("value NaN at index [1, 5]"), "{text}");
    reply_of(&mut ws, valid(&s, "features", 0.0)).await;
}

#[tokio::test]
async fn a_message_over_the_limit_is_refused_and_the_session_goes_on() {
    let s = spec(HeadKind::Heatmap, false);
    let cfg = Config {
        obs_key: "state".to_owned(),
        max_message_bytes: 1000,
        ..Config::default()
    };
    let srv = start(policy(&s, None), cfg).await;
    let (mut ws, _) = connect(srv.addr).await;
    let text = error_of(&mut ws, vec![0; 3000]).await;
    assert!(
        text.contains("message of 3000 bytes exceeds the limit of 1000 bytes"),
        "{text}"
    );
    reply_of(&mut ws, valid(&s, "state", 0.0)).await;

    // Past the hard limit the message is not read: an error, then a close with 1009.
    ws.send(Message::binary(vec![0; 5000])).await.unwrap();
    let text = match answer(&mut ws).await {
        Reply::Text(t) => t,
        Reply::Map(m) => panic!("an oversized message got {m}"),
    };
    assert!(text.contains("closes this connection"), "{text}");
    match next(&mut ws).await {
        Some(Message::Close(Some(frame))) => assert_eq!(frame.code, CloseCode::Size),
        other => panic!("expected a close frame, got {other:?}"),
    }
    // The server still serves new connections.
    let (mut ws, _) = connect(srv.addr).await;
    reply_of(&mut ws, valid(&s, "state", 0.0)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_are_served_concurrently_and_apart() {
    let s = spec(HeadKind::Heatmap, true);
    let srv = start(policy(&s, None), config("features")).await;
    let addr = srv.addr;
    let clients = (0..4).map(|c| {
        let s = s.clone();
        tokio::spawn(async move {
            let (mut ws, _) = connect(addr).await;
            for i in 0..10 {
                let seed = c as f32 + 0.1 * i as f32;
                if (c + i) % 3 == 0 {
                    error_of(&mut ws, vec![0x92, 0x01]).await;
                }
                let reply = reply_of(&mut ws, valid(&s, "features", seed)).await;
                check_reply(&reply, &s, &s.decoder, &features(&s, seed));
            }
        })
    });
    for c in clients.collect::<Vec<_>>() {
        tokio::time::timeout(Duration::from_secs(60), c)
            .await
            .expect("clients stalled")
            .unwrap();
    }
}

#[tokio::test]
async fn a_client_that_leaves_mid_session_does_not_disturb_the_others() {
    let s = spec(HeadKind::Heatmap, false);
    let srv = start(policy(&s, None), config("state")).await;
    let (mut stays, _) = connect(srv.addr).await;
    let (mut leaves, _) = connect(srv.addr).await;
    leaves
        .send(Message::binary(valid(&s, "state", 0.0)))
        .await
        .unwrap();
    drop(leaves);
    reply_of(&mut stays, valid(&s, "state", 0.0)).await;
}

/// Sends a raw HTTP/1.1 request and returns the whole response.
async fn http(addr: std::net::SocketAddr, request: &str) -> String {
    let mut tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
    tcp.write_all(request.as_bytes()).await.unwrap();
    let mut out = String::new();
    tokio::time::timeout(Duration::from_secs(10), tcp.read_to_string(&mut out))
        .await
        .unwrap()
        .unwrap();
    out
}

#[tokio::test]
async fn healthz_answers_plain_http_on_the_same_port() {
    let s = spec(HeadKind::Regression, false);
    let srv = start(policy(&s, None), config("state")).await;
    let ok = http(
        srv.addr,
        "GET /healthz HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    )
    .await;
    assert!(ok.starts_with("HTTP/1.1 200 OK\r\n"), "{ok}");
    assert!(ok.ends_with("\r\n\r\nOK\n"), "{ok}");
    let other = http(
        srv.addr,
        "GET / HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
    )
    .await;
    assert!(
        other.starts_with("HTTP/1.1 426 Upgrade Required\r\n"),
        "{other}"
    );
    // Websocket sessions run beside the probes.
    let (mut ws, _) = connect(srv.addr).await;
    reply_of(&mut ws, valid(&s, "state", 0.0)).await;
}

#[test]
fn policies_load_from_weights_files_and_refuse_bad_ones() {
    let s = spec(HeadKind::Heatmap, true);
    let p = params(&s);
    let prelude = actionmap_core::format::prelude(&s, &p).unwrap();
    let mut bytes = prelude.as_bytes().to_vec();
    bytes.extend_from_slice(actionmap_core::format::payload_bytes(&p));
    let dir = std::env::temp_dir().join(format!("actionmap-server-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("head.amap");
    std::fs::write(&path, &bytes).unwrap();

    let loaded = Policy::load(&path, None).unwrap();
    assert_eq!(loaded.spec(), &s);
    assert_eq!(loaded.feature_shape(), [3, 12]);
    let f = features(&s, 0.2);
    let got = loaded.infer(&f, &mut loaded.scratch()).unwrap();
    assert!(max_diff(&got.actions, &core_actions(&s, &s.decoder, &f)) <= 1e-6);

    std::fs::write(&path, &bytes[..bytes.len() - 8]).unwrap();
    let err = Policy::load(&path, None).unwrap_err();
    assert!(
        matches!(err, ServeError::Weights(WeightsError::Format { .. })),
        "{err}"
    );
    assert!(err.to_string().contains("head.amap"), "{err}");
    // A k past the top-k capacity fails at start-up, on a grid with more bins than that.
    let mut wide = s.clone();
    wide.trans_grid = actionmap_core::Grid3::cube(
        actionmap_core::Axis::new(-1.0, 1.0, 16).unwrap(),
        [16, 16, 8],
    )
    .unwrap();
    let err = Policy::new(
        wide.clone(),
        params(&wide),
        Some("topk:2000".parse().unwrap()),
    )
    .unwrap_err();
    assert!(err.to_string().contains("top-k: k = 2000 exceeds"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
    let missing = Policy::load(&dir.join("nope.amap"), None).unwrap_err();
    assert!(
        matches!(missing, ServeError::Weights(WeightsError::Io { .. })),
        "{missing}"
    );
}
