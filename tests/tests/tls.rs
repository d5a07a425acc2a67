//! TLS with mutual authentication on loopback, with the shipped configs
//! (`deploy/zenoh/router-tls.json5`, `client-tls.json5`) and certificates from
//! `deploy/security/make-certs.sh`: nodes with the lab CA's certificates talk through the
//! router; a node without a certificate, or with one from another CA, gets no session.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::future::IntoFuture;
use std::time::Duration;

use shapeservo_protocol::{Observation, decode, encode, keys, samples};
use shapeservo_tests::routers::{Authentication, ShippedRouter, make_certs, tls_client};
use shapeservo_tests::{STEP_TIMEOUT, within};

async fn refused(config: zenoh::Config) -> bool {
    matches!(tokio::time::timeout(Duration::from_secs(10), zenoh::open(config).into_future()).await, Ok(Err(_)))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_nodes_with_the_labs_certificates_get_a_session() {
    let router = ShippedRouter::start(Authentication::Certificates, "tls").await;
    let lab = router.certs();
    let other = std::env::temp_dir().join(format!("shapeservo-tls-other-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&other);
    make_certs(&other);
    // The planner listens, the camera publishes (the roles the access control lets do so).
    let planner = router.session("planner").await;
    let camera = router.session("camera").await;

    // Data flows between two TLS clients through the router.
    let key = keys::observation(&router.cell, &shapeservo_protocol::CameraId::new("d455").unwrap()).unwrap();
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

    assert!(refused(tls_client(router.port, &lab, None)).await, "a node without a certificate got a session");
    assert!(refused(tls_client(router.port, &lab, Some((&other, "planner")))).await, "a certificate of another CA was accepted");

    for s in [camera, planner] {
        let _ = within("close", s.close()).await;
    }
    router.stop().await;
    let _ = std::fs::remove_dir_all(&other);
}
