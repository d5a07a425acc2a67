//! Two Zenoh sessions on loopback: pub/sub of a protocol message, a query, liveliness,
//! a node that starts before its peer, and the `topic` tools.

use std::time::Duration;

use shapeservo_protocol::{
    CellId, ModelAction, ModelReply, ModelRequest, NodeId, Observation, PredictorId, decode,
    encode, keys, samples,
};
use shapeservo_tests::{STEP_TIMEOUT, linked_pair, open_peer, within};

/// Waits until `sub_session`'s subscription is visible to `pub_session` by re-sending.
async fn put_until_received(
    publisher: &zenoh::Session,
    key: &zenoh::key_expr::OwnedKeyExpr,
    bytes: Vec<u8>,
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> zenoh::sample::Sample {
    let deadline = tokio::time::Instant::now() + STEP_TIMEOUT;
    loop {
        publisher.put(key, bytes.clone()).await.expect("put");
        match tokio::time::timeout(Duration::from_millis(200), sub.recv_async()).await {
            Ok(Ok(sample)) => return sample,
            _ if tokio::time::Instant::now() < deadline => continue,
            _ => panic!("no sample on {key} within {STEP_TIMEOUT:?}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn observation_pub_sub_between_two_sessions() {
    let (a, b) = linked_pair("cell1").await;
    let cell = CellId::new("cell1").unwrap();
    let camera = shapeservo_protocol::CameraId::new("d455").unwrap();
    let key = keys::observation(&cell, &camera).unwrap();
    let sub = within("subscribe", b.declare_subscriber(keys::observations(&cell).unwrap()))
        .await
        .unwrap();
    let obs = samples::observation(64, 18);
    let sample = put_until_received(&a, &key, encode(&obs).unwrap(), &sub).await;
    assert_eq!(sample.key_expr().as_str(), key.as_str());
    let back: Observation = decode(&sample.payload().to_bytes()).unwrap();
    assert_eq!(back, obs);
    within("close a", a.close()).await.unwrap();
    within("close b", b.close()).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn model_control_query_between_two_sessions() {
    let (server, client) = linked_pair("cell1").await;
    let predictor = PredictorId::new("gpu0").unwrap();
    let key = keys::model_control(&predictor).unwrap();
    let queryable = within("queryable", server.declare_queryable(&key)).await.unwrap();
    let reply_key = key.clone();
    let serve = tokio::spawn(async move {
        let query = within("query arrives", queryable.recv_async()).await.unwrap();
        let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
        let request: ModelRequest = decode(&bytes).unwrap();
        assert_eq!(request.action, ModelAction::Rollback);
        let mut reply = samples::model_reply();
        reply.message = "rolled back".into();
        within("reply", query.reply(&reply_key, encode(&reply).unwrap())).await.unwrap();
    });
    let request = ModelRequest {
        header: shapeservo_protocol::Header::new(
            shapeservo_protocol::MessageKind::ModelRequest,
            1,
            NodeId::new("operator").unwrap(),
        ),
        action: ModelAction::Rollback,
    };
    // The queryable may not have propagated yet: retry the query until it answers.
    let deadline = tokio::time::Instant::now() + STEP_TIMEOUT;
    let reply = loop {
        let replies = within(
            "get",
            client.get(&key).payload(encode(&request).unwrap()).timeout(Duration::from_millis(500)),
        )
        .await
        .unwrap();
        if let Ok(Ok(reply)) = tokio::time::timeout(Duration::from_secs(1), replies.recv_async()).await {
            break reply;
        }
        assert!(tokio::time::Instant::now() < deadline, "no reply within {STEP_TIMEOUT:?}");
    };
    let sample = reply.result().expect("ok reply");
    let reply: ModelReply = decode(&sample.payload().to_bytes()).unwrap();
    assert_eq!(reply.message, "rolled back");
    within("server task", serve).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn node_started_before_its_peer_connects_later() {
    // The port is held by a plain listener that takes the early peer's first attempt and
    // hangs up on it, so that the early peer has been refused once before Zenoh listens.
    let holder = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = holder.local_addr().unwrap().port();
    let early = open_peer("cell1", None, &[port]).await;
    let refused = tokio::task::spawn_blocking(move || {
        let (stream, _) = holder.accept().unwrap();
        drop(stream);
    });
    within("the early peer tries the port", refused).await.unwrap();
    let late = open_peer("cell1", Some(port), &[]).await;
    let cell = CellId::new("cell1").unwrap();
    let key = keys::command(&cell).unwrap();
    let sub = within("subscribe", late.declare_subscriber(&key)).await.unwrap();
    let cmd = samples::velocity_command();
    let sample = put_until_received(&early, &key, encode(&cmd).unwrap(), &sub).await;
    assert!(decode::<shapeservo_protocol::VelocityCommand>(&sample.payload().to_bytes()).is_ok());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn topic_tools_see_live_data_and_nodes() {
    let (a, b) = linked_pair("cell1").await;
    let cell = CellId::new("cell1").unwrap();
    let token_key = keys::alive(&cell, keys::Role::Planner, &NodeId::new("planner-1").unwrap()).unwrap();
    let _token = within("token", a.liveliness().declare_token(&token_key)).await.unwrap();
    let key = keys::command(&cell).unwrap();
    let publisher = tokio::spawn({
        let a = a.clone();
        let key = key.clone();
        async move {
            for i in 0..60u64 {
                let mut cmd = samples::velocity_command();
                cmd.header.seq = i;
                // One corrupt payload among the good ones: tools report it and go on.
                let bytes = if i == 5 { vec![1, 3, 0xff] } else { encode(&cmd).unwrap() };
                a.put(&key, bytes).await.unwrap();
                // A 50 Hz stream for `hz` to measure (pacing, not synchronisation).
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    });
    let mut out = Vec::new();
    let summary = within(
        "echo",
        shapeservo_deploy::topic::echo(&b, key.as_str(), Some(5), Some(Duration::from_secs(5)), &mut out),
    )
    .await
    .unwrap();
    assert_eq!(summary.printed, 5);
    let text = String::from_utf8(out).unwrap();
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v["kind"], "VelocityCommand");
        assert_eq!(v["message"]["velocity_mps"][0], 0.01);
    }
    let listing = within("list", shapeservo_deploy::topic::list(&b, Duration::from_millis(500)))
        .await
        .unwrap();
    assert!(listing.topics.iter().any(|t| t.key == key.as_str() && t.kind.as_deref() == Some("VelocityCommand")), "{listing:?}");
    assert!(listing.nodes.iter().any(|n| n == "cell1/planner/planner-1"), "{listing:?}");
    let mut out = Vec::new();
    let report = within(
        "hz",
        shapeservo_deploy::topic::hz(&b, key.as_str(), 50, Some(Duration::from_millis(1500)), &mut out),
    )
    .await
    .unwrap()
    .expect("a rate");
    assert!(report.rate_hz > 5.0 && report.rate_hz < 100.0, "{report:?}");
    publisher.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn target_capture_takes_the_first_clean_observation_and_sends_it() {
    use shapeservo_deploy::target::{TargetFile, capture, publish};
    use shapeservo_protocol::{CameraId, FilledFrom, Target};
    let (a, b) = linked_pair("cell1").await;
    let cell = CellId::new("cell1").unwrap();
    let camera = CameraId::new("d455").unwrap();
    // A partly hidden, filled observation, then a clean one, over and over.
    let hidden = samples::observation(16, 6);
    let mut clean = samples::observation(16, 6);
    clean.visible = vec![true; 16];
    clean.filled_from = FilledFrom::None;
    clean.features[0] = 0.5;
    let key = keys::observation(&cell, &camera).unwrap();
    let camera_side = {
        let (a, key, hidden, clean) = (a.clone(), key.clone(), encode(&hidden).unwrap(), encode(&clean).unwrap());
        tokio::spawn(async move {
            loop {
                for bytes in [&hidden, &hidden, &clean] {
                    a.put(&key, bytes.clone()).await.unwrap();
                    // A camera's frame rate (pacing, not synchronisation).
                    tokio::time::sleep(Duration::from_millis(30)).await;
                }
            }
        })
    };
    let file = within("capture", capture(&b, &cell, &camera, Some(0.01), STEP_TIMEOUT)).await.unwrap();
    assert_eq!(file, TargetFile::from_observation(&clean, Some(0.01)).unwrap());
    assert!(TargetFile::from_observation(&hidden, None).is_err(), "a filled observation is no target");
    // A saved file round-trips, and what is sent is what was captured.
    let back: TargetFile = serde_json::from_str(&serde_json::to_string(&file).unwrap()).unwrap();
    assert_eq!(back, file);
    let targets = within("subscribe", a.declare_subscriber(keys::target(&cell).unwrap())).await.unwrap();
    let message = file.to_message(1, &NodeId::new("operator-cli").unwrap()).unwrap();
    let deadline = tokio::time::Instant::now() + STEP_TIMEOUT;
    let received = loop {
        within("publish", publish(&b, &cell, &message)).await.unwrap();
        if let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_millis(200), targets.recv_async()).await {
            break decode::<Target>(&sample.payload().to_bytes()).unwrap();
        }
        assert!(tokio::time::Instant::now() < deadline, "the target never arrived");
    };
    assert_eq!(received.features, clean.features);
    assert_eq!(received.tolerance, Some(0.01));
    // A bad file is refused before anything is sent.
    let bad = TargetFile { tolerance: Some(-1.0), ..file };
    assert!(bad.to_message(2, &NodeId::new("operator-cli").unwrap()).is_err());
    camera_side.abort();
}
