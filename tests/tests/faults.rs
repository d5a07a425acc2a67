//! Faults of the network between nodes, on loopback.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::future::IntoFuture;
use std::time::{Duration, Instant};

use shapeservo_protocol::session::{Mode, ZenohArgs};
use shapeservo_protocol::{CameraId, CellId, Observation, decode, encode, keys, samples};
use shapeservo_tests::{endpoint, open_listening, within};

fn args(cell: &CellId, mode: Mode, port: u16) -> ZenohArgs {
    match mode {
        Mode::Router => ZenohArgs::loopback(cell.clone(), mode, vec![endpoint(port)], vec![]),
        _ => ZenohArgs::loopback(cell.clone(), mode, vec![], vec![endpoint(port)]),
    }
}

/// Two nodes talk through a router; the router is stopped and started again on the
/// same address. The nodes, with the shared session options, find it again by
/// themselves, and data flows again without any node being restarted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nodes_reconnect_by_themselves_after_a_router_restart() {
    let cell = CellId::new("faults").unwrap();
    let (router, port) = open_listening("open the router", |port| args(&cell, Mode::Router, port).zenoh_config().unwrap()).await;
    let camera = within("open the camera", args(&cell, Mode::Client, port).open()).await.unwrap();
    let planner = within("open the planner", args(&cell, Mode::Client, port).open()).await.unwrap();

    let key = keys::observation(&cell, &CameraId::new("d455").unwrap()).unwrap();
    let observations = within("subscribe", planner.declare_subscriber(&key)).await.unwrap();
    let publisher = {
        let (camera, key) = (camera.clone(), key.clone());
        tokio::spawn(async move {
            for seq in 0.. {
                let mut obs = samples::observation(64, 18);
                obs.header.seq = seq;
                // A put while the router is down fails or is dropped; the camera goes on.
                let _ = tokio::time::timeout(Duration::from_millis(200), camera.put(&key, encode(&obs).unwrap()).into_future()).await;
                // A camera's frame rate (pacing, not synchronisation).
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        })
    };
    let next = |timeout: Duration| {
        let observations = &observations;
        async move {
            match tokio::time::timeout(timeout, observations.recv_async()).await {
                Ok(Ok(sample)) => Some(decode::<Observation>(&sample.payload().to_bytes()).unwrap()),
                _ => None,
            }
        }
    };
    let before = next(Duration::from_secs(10)).await.expect("data flows through the router");

    // Both nodes see their link to the router close before it comes back, so the restart
    // is one the clients had to recover from.
    let camera_links = within("camera transport events", camera.info().transport_events_listener()).await.unwrap();
    let planner_links = within("planner transport events", planner.info().transport_events_listener()).await.unwrap();
    within("stop the router", router.close()).await.unwrap();
    for links in [&camera_links, &planner_links] {
        while within("the link to the router closes", links.recv_async()).await.unwrap().kind() != zenoh::sample::SampleKind::Delete {}
    }
    let _ = observations.drain().count();
    let restarted = Instant::now();
    let router = within("start the router again", args(&cell, Mode::Router, port).open()).await.unwrap();
    let after = loop {
        match next(Duration::from_secs(20)).await {
            Some(obs) if obs.header.seq > before.header.seq => break obs,
            Some(_) => continue,
            None => panic!("no data within 20 s of the router's restart"),
        }
    };
    let reconnect = restarted.elapsed();
    println!(
        "router restart: data flowed again {:.2} s after the router was back (seq {} before, {} after)",
        reconnect.as_secs_f64(),
        before.header.seq,
        after.header.seq
    );
    assert!(reconnect < Duration::from_secs(10), "reconnecting took {reconnect:?}");

    publisher.abort();
    for s in [planner, camera, router] {
        let _ = within("close", s.close()).await;
    }
}
