//! The robot edge binary refuses a Zenoh configuration anyone on the network could reach,
//! unless told `--insecure`, and then says so loudly.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

fn edge_robot(extra: &[&str]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_edge-robot"));
    command
        .args(["--node-config", concat!(env!("CARGO_MANIFEST_DIR"), "/config/edge-robot.node.sim.json")])
        .args(extra)
        .env_remove("SHAPESERVO_MODE")
        .env_remove("SHAPESERVO_LISTEN")
        .env_remove("SHAPESERVO_CONNECT")
        .env_remove("SHAPESERVO_ZENOH_CONFIG")
        .env("RUST_LOG", "info");
    command
}

#[test]
fn an_open_peer_is_refused_with_the_reason_and_the_fix() {
    for open in [
        &["--mode", "peer", "--listen", "tcp/0.0.0.0:0", "--no-multicast-scouting"][..],
        &["--config", concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/zenoh/peer.json5")][..],
    ] {
        let out = edge_robot(open).stdin(Stdio::null()).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{open:?} started: {stderr}");
        assert!(stderr.contains("refusing to start"), "{open:?}: {stderr}");
        assert!(stderr.contains("--insecure"), "{open:?}: {stderr}");
    }
}

#[test]
fn insecure_starts_an_open_peer_and_says_so() {
    let mut child = edge_robot(&["--mode", "peer", "--listen", "tcp/0.0.0.0:0", "--insecure"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = BufReader::new(child.stderr.take().unwrap());
    let mut seen = Vec::new();
    let mut warned = false;
    for line in stderr.lines() {
        let line = line.unwrap();
        warned |= line.contains("INSECURE") && line.contains("ERROR");
        seen.push(line);
        if warned {
            break;
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(warned, "no loud warning: {seen:#?}");
}
