//! TLS with mutual authentication on loopback, with the shipped configs
//! (`deploy/zenoh/router-tls.json5`, `client-tls.json5`) and certificates from
//! `deploy/security/make-certs.sh`: nodes with the lab CA's certificates talk through the
//! router; a node without a certificate, or with one from another CA, gets no session.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::future::IntoFuture;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::json;
use shapeservo_protocol::{CellId, Observation, decode, encode, keys, samples};
use shapeservo_tests::{STEP_TIMEOUT, free_port, within};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn make_certs(dir: &Path) {
    let status = std::process::Command::new(repo().join("deploy/security/make-certs.sh"))
        .arg(dir)
        .stdout(std::process::Stdio::null())
        .status()
        .expect("make-certs.sh runs (it needs openssl)");
    assert!(status.success(), "make-certs.sh failed");
}

fn set(config: &mut zenoh::Config, key: &str, value: serde_json::Value) {
    config.insert_json5(key, &value.to_string()).unwrap();
}

fn router(port: u16, certs: &Path) -> zenoh::Config {
    let mut config = zenoh::Config::from_file(repo().join("deploy/zenoh/router-tls.json5")).unwrap();
    set(&mut config, "listen/endpoints", json!([format!("tls/127.0.0.1:{port}")]));
    set(&mut config, "transport/link/tls/root_ca_certificate", json!(certs.join("ca.pem")));
    set(&mut config, "transport/link/tls/listen_certificate", json!(certs.join("router.pem")));
    set(&mut config, "transport/link/tls/listen_private_key", json!(certs.join("router.key")));
    config
}

/// A node's config; `identity` is the role's certificate, from `certs`, or none.
fn client(port: u16, ca: &Path, identity: Option<(&Path, &str)>) -> zenoh::Config {
    let mut config = zenoh::Config::from_file(repo().join("deploy/zenoh/client-tls.json5")).unwrap();
    set(&mut config, "connect/endpoints", json!([format!("tls/127.0.0.1:{port}")]));
    // Give up after a few seconds instead of retrying forever, so a refusal shows.
    set(&mut config, "connect/timeout_ms", json!(3000));
    set(&mut config, "connect/exit_on_failure", json!(true));
    set(&mut config, "transport/link/tls/root_ca_certificate", json!(ca.join("ca.pem")));
    let (certificate, key) = match identity {
        Some((dir, role)) => (json!(dir.join(format!("{role}.pem"))), json!(dir.join(format!("{role}.key")))),
        None => (serde_json::Value::Null, serde_json::Value::Null),
    };
    set(&mut config, "transport/link/tls/connect_certificate", certificate);
    set(&mut config, "transport/link/tls/connect_private_key", key);
    config
}

async fn refused(config: zenoh::Config) -> bool {
    matches!(tokio::time::timeout(Duration::from_secs(10), zenoh::open(config).into_future()).await, Ok(Err(_)))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_nodes_with_the_labs_certificates_get_a_session() {
    let base = std::env::temp_dir().join(format!("shapeservo-tls-{}", std::process::id()));
    let (lab, other) = (base.join("lab"), base.join("other"));
    make_certs(&lab);
    make_certs(&other);

    let port = free_port();
    let router = within("open the TLS router", zenoh::open(router(port, &lab))).await.unwrap();
    let planner = within("open the planner", zenoh::open(client(port, &lab, Some((&lab, "planner"))))).await.unwrap();
    let camera = within("open the camera", zenoh::open(client(port, &lab, Some((&lab, "camera"))))).await.unwrap();

    // Data flows between two TLS clients through the router.
    let cell = CellId::new("tls").unwrap();
    let key = keys::observation(&cell, &shapeservo_protocol::CameraId::new("d455").unwrap()).unwrap();
    let sub = within("subscribe", planner.declare_subscriber(&key)).await.unwrap();
    let sent = samples::observation(64, 18);
    let deadline = tokio::time::Instant::now() + STEP_TIMEOUT;
    let got = loop {
        within("put", camera.put(&key, encode(&sent).unwrap())).await.unwrap();
        if let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_millis(200), sub.recv_async()).await {
            break decode::<Observation>(&sample.payload().to_bytes()).unwrap();
        }
        assert!(tokio::time::Instant::now() < deadline, "nothing crossed the TLS links");
    };
    assert_eq!(got, sent);

    assert!(refused(client(port, &lab, None)).await, "a node without a certificate got a session");
    assert!(refused(client(port, &lab, Some((&other, "planner")))).await, "a certificate of another CA was accepted");

    for s in [camera, planner, router] {
        let _ = within("close", s.close()).await;
    }
    let _ = std::fs::remove_dir_all(&base);
}
