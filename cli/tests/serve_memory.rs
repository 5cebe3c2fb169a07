//! `trainer serve` as a child process: the peak memory (VmHWM) a 15 MB pathological observation
//! costs the server, which must stay a small multiple of the message, not of its value count.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::indexing_slicing,
    clippy::panic
)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};

use actionmap_core::HeadSpec;
use tungstenite::Message;

/// Values in the pathological observation: nils, one byte each.
const NILS: u32 = 15_000_000;
/// The peak the server may reach, in kB (VmHWM's unit).
const PEAK_KB: u64 = 64 * 1024;

/// `{"other": [nil x NILS]}`, msgpack: valid, 15 MB, under the 16 MiB default limit.
fn nils() -> Vec<u8> {
    let mut m = vec![0x81, 0xa5];
    m.extend_from_slice(b"other");
    m.push(0xdd);
    m.extend_from_slice(&NILS.to_be_bytes());
    m.resize(m.len() + NILS as usize, 0xc0);
    m
}

/// A field of /proc/PID/status, in kB.
fn status_kb(pid: u32, field: &str) -> u64 {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let line = text
        .lines()
        .find(|l| l.starts_with(field))
        .unwrap_or_else(|| panic!("no {field} in /proc/{pid}/status"));
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

/// The server's port, from its `serving ... on ws://HOST:PORT` line.
fn port_of(child: &mut Child) -> u16 {
    let stderr = child.stderr.take().unwrap();
    let mut line = String::new();
    BufReader::new(stderr).read_line(&mut line).unwrap();
    line.trim_end()
        .rsplit(':')
        .next()
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in {line:?}"))
}

#[test]
fn a_15_mb_observation_of_nils_costs_the_server_under_64_mb() {
    let dir = tempfile::tempdir().unwrap();
    let head = dir.path().join("head.amap");
    let spec = HeadSpec::example().unwrap();
    let params = vec![0.01; spec.param_count().unwrap()];
    actionmap_host::weights::write(&head, &spec, &params).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .arg("serve")
        .arg(&head)
        .args(["--port", "0"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let port = port_of(&mut child);
    let (mut ws, _) = tungstenite::connect(format!("ws://127.0.0.1:{port}")).unwrap();
    assert!(matches!(ws.read().unwrap(), Message::Binary(_)));
    let before = status_kb(child.id(), "VmHWM:");
    ws.send(Message::binary(nils())).unwrap();
    let reply = loop {
        match ws.read().unwrap() {
            Message::Text(t) => break t.to_string(),
            Message::Ping(_) | Message::Pong(_) => {}
            other => panic!("expected an error text frame, got {other:?}"),
        }
    };
    let peak = status_kb(child.id(), "VmHWM:");
    let _ = child.kill();
    let _ = child.wait();
    eprintln!("server VmHWM: {before} kB before the message, {peak} kB after");
    assert!(
        reply.contains("no key \"features\" (it has keys \"other\")"),
        "{reply}"
    );
    assert!(
        peak < PEAK_KB,
        "a 15 MB message took the server's peak RSS from {before} kB to {peak} kB"
    );
}
