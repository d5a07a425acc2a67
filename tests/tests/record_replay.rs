//! `shapeservo record` and `shapeservo replay` over Zenoh on loopback: what a cell
//! published comes back from the MCAP file byte for byte and in order.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use shapeservo_deploy::record;
use shapeservo_protocol::{CameraId, CellId, encode, keys, samples};
use shapeservo_tests::{linked_pair, matched_publisher, within};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_cell_replays_byte_identical_and_in_order() {
    let cell = CellId::new("rec").unwrap();
    let (node, recorder) = linked_pair("rec").await;
    let dir = std::env::temp_dir().join(format!("shapeservo-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("cell.mcap");

    // What the cell publishes: observations, commands and one payload that is not a
    // shapeservo message, interleaved, on three keys.
    let observation_key = keys::observation(&cell, &CameraId::new("d455").unwrap()).unwrap();
    let command_key = keys::command(&cell).unwrap();
    let mut sent: Vec<(String, Vec<u8>)> = Vec::new();
    for seq in 0..30u64 {
        let mut obs = samples::observation(64, 18);
        obs.header.seq = seq;
        sent.push((observation_key.to_string(), encode(&obs).unwrap()));
        let mut cmd = samples::velocity_command();
        cmd.header.seq = seq;
        sent.push((command_key.to_string(), encode(&cmd).unwrap()));
    }
    sent.insert(7, (command_key.to_string(), vec![0xde, 0xad]));
    // Keys of another cell are not part of this cell's recording.
    let other = keys::command(&CellId::new("other").unwrap()).unwrap();

    let recording = {
        let (recorder, file, cell) = (recorder.clone(), file.clone(), cell.clone());
        tokio::spawn(async move {
            record::record(&recorder, Some(&cell), &file, Some(Duration::from_secs(4)), record::RecordOptions::default(), std::future::pending()).await
        })
    };
    // Publish once the recorder's subscription has reached the publishing side, blocking
    // rather than dropping when the link is busy.
    let block = zenoh::qos::CongestionControl::Block;
    let observations = matched_publisher(&node, observation_key.clone()).await;
    let commands = matched_publisher(&node, command_key.clone()).await;
    for (key, bytes) in &sent {
        let publisher = if key == observation_key.as_str() { &observations } else { &commands };
        within("publish", publisher.put(bytes.clone())).await.unwrap();
        within("publish elsewhere", node.put(&other, vec![1, 2, 3]).congestion_control(block)).await.unwrap();
    }
    let summary = within("finish the recording", recording).await.unwrap().unwrap();
    assert_eq!(summary.messages, sent.len() as u64, "{summary:?}");
    assert_eq!((summary.keys, summary.undecodable), (2, 1));

    let bytes = std::fs::read(&file).unwrap();
    let messages = record::read_recording(&bytes).unwrap();
    let read: Vec<(String, Vec<u8>)> = messages.iter().map(|m| (m.key.clone(), m.payload.clone())).collect();
    assert_eq!(read, sent, "the file holds what was published, in order");
    assert!(messages.windows(2).all(|w| w[0].log_time_ns <= w[1].log_time_ns));
    // An independent reader decodes every message of every channel against its schema.
    let (report, status) = shapeservo_tests::run_python_check("check_recording.py", &[file.as_os_str()]);
    assert!(status.success() && report["decoded"] == report["messages"], "{report:#}");

    // Replay into a subscriber of the cell, as fast as possible.
    let subscriber = within("subscribe", recorder.declare_subscriber(format!("shapeservo/{cell}/**"))).await.unwrap();
    // Probes until one arrives: the subscription has then reached the replaying side (the
    // recording's own subscriber may still be known there, so matching status is not
    // enough). Probes still in flight arrive before the replay and are left out below.
    let probe = format!("shapeservo/{cell}/probe");
    let mut pace = tokio::time::interval(Duration::from_millis(10));
    loop {
        pace.tick().await;
        within("probe", node.put(&probe, vec![0])).await.unwrap();
        if subscriber.try_recv().unwrap().is_some() {
            break;
        }
    }
    let replayed = within("replay", record::replay(&node, &messages, 0.0, None)).await.unwrap();
    assert_eq!(replayed.messages, sent.len() as u64);
    let mut got = Vec::new();
    while got.len() < sent.len() {
        let sample = within("a replayed message", subscriber.recv_async()).await.unwrap();
        if sample.key_expr().as_str() != probe {
            got.push((sample.key_expr().as_str().to_owned(), sample.payload().to_bytes().into_owned()));
        }
    }
    assert_eq!(got, sent, "replay publishes the same bytes on the same keys in the same order");
    println!("recorded and replayed {} messages on {} keys, {} bytes", summary.messages, summary.keys, summary.bytes);
    std::fs::remove_dir_all(&dir).ok();
}

/// Replay at the recorded rate keeps the recorded spacing: 20 messages 50 ms apart take
/// about a second, and twice the rate about half of it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_follows_the_recorded_timing_scaled_by_the_rate() {
    let (node, _other) = linked_pair("rate").await;
    let messages: Vec<record::Recorded> = (0..20u64)
        .map(|i| record::Recorded {
            key: "shapeservo/rate/planner/command".into(),
            log_time_ns: 1_000_000_000 + i * 50_000_000,
            payload: encode(&samples::velocity_command()).unwrap(),
        })
        .collect();
    let at_1 = within("replay at 1x", record::replay(&node, &messages, 1.0, None)).await.unwrap();
    let at_2 = within("replay at 2x", record::replay(&node, &messages, 2.0, None)).await.unwrap();
    assert!(at_1.seconds >= 0.95 && at_1.seconds < 2.0, "1x took {} s", at_1.seconds);
    assert!(at_2.seconds >= 0.47 && at_2.seconds < at_1.seconds, "2x took {} s", at_2.seconds);
    assert!(record::replay(&node, &messages, -1.0, None).await.is_err());
}
