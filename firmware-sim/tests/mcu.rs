//! The Cortex-M7 image against the host: the same scenario through the same controller and
//! core code must decode the same actions and command the same setpoints, bit for bit.
//!
//! The host half always runs. The firmware half runs `firmware-sim/qemu.sh` (which builds the
//! image, runs it under `qemu-system-arm -machine mps2-an500` and diffs its output with the
//! host's) when QEMU is installed; with `FIRMWARE_SIM_REQUIRE_QEMU=1` (CI) a missing QEMU fails.

use std::path::Path;
use std::process::Command;

#[test]
fn host_scenario_decodes_every_observation_and_refuses_the_corrupted_chunk() {
    let mut out = String::new();
    let mut work = [0.0f32; actionmap_firmware_scenario::WORK_CAP];
    let s = actionmap_firmware_scenario::run(&mut out, &mut work, &mut || 0).unwrap();
    // Two passes: the head's decoder, then the coherent chain carrying across chunks.
    assert_eq!((s.accepted, s.rejected), (8, 2), "{out}");
    assert_eq!(out.lines().filter(|l| l.starts_with("action ")).count(), 64);
    assert_eq!(out.lines().filter(|l| l.starts_with("tick ")).count(), 80);
    let passes: Vec<&str> = out.lines().filter(|l| l.starts_with("pass ")).collect();
    assert_eq!(passes.len(), 2, "{out}");
    assert!(
        passes[1].starts_with("pass decoder=chain:16:0.3:0.2:1.0:carry "),
        "{out}"
    );
    // The scenario's head is unimodal: the chain keeps each slot's one mode, which the
    // mode-seeking and top-k soft-argmax decoders nearly agree on.
    let (first, second) = out.split_at(out.find(passes[1]).unwrap());
    let x0 = |text: &str| -> f32 {
        let line = text
            .lines()
            .find(|l| l.starts_with("action seq=1 step=0 "))
            .unwrap();
        let x = line
            .split_whitespace()
            .find(|w| w.starts_with("x="))
            .unwrap();
        x[2..].split('/').next().unwrap().parse().unwrap()
    };
    assert!(
        (x0(first) - x0(second)).abs() < 0.02,
        "{} vs {}",
        x0(first),
        x0(second)
    );
    assert!(
        out.contains("rejected: chunk 400 rejected: step 0 y is not finite"),
        "{out}"
    );
    // The robot moved toward the decoded steps and stayed finite.
    let last = out.lines().rfind(|l| l.starts_with("tick 399 ")).unwrap();
    assert!(!last.contains("x=0.000000/"), "{last}");
}

#[test]
fn firmware_under_qemu_matches_the_host() {
    let have_qemu = Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !have_qemu {
        assert!(
            std::env::var_os("FIRMWARE_SIM_REQUIRE_QEMU").is_none(),
            "FIRMWARE_SIM_REQUIRE_QEMU is set but qemu-system-arm is not installed"
        );
        eprintln!("skipped: qemu-system-arm not installed");
        return;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("qemu.sh");
    let out = Command::new("bash").arg(&script).output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("firmware matches the host: 64 decoded actions, 80 setpoints"),
        "{stdout}"
    );
}
