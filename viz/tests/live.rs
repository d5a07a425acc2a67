//! The live view fed from an MCAP recording and from a cell's live keys over Zenoh on
//! loopback: what the cell published is drawn, and what does not decode is counted.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use shapeservo_deploy::record::{self, McapRecorder, RecordOptions};
use shapeservo_protocol::{CameraId, CellId, encode, keys, samples};
use shapeservo_tests::{linked_pair, within};
use shapeservo_viz::rerun::log::{Chunk, LogMsg};
use shapeservo_viz::{LiveView, ViewOptions, paths};

/// A cell's traffic: 20 ticks of observation, command and planner status, and one
/// payload that is not a shapeservo message.
fn traffic(cell: &CellId) -> Vec<(String, Vec<u8>)> {
    let observation = keys::observation(cell, &CameraId::new("d455").unwrap()).unwrap().to_string();
    let command = keys::command(cell).unwrap().to_string();
    let status = keys::planner_status(cell).unwrap().to_string();
    let mut out = Vec::new();
    for seq in 0..20u64 {
        let mut obs = samples::observation(64, 18);
        obs.header.seq = seq;
        out.push((observation.clone(), encode(&obs).unwrap()));
        let mut cmd = samples::velocity_command();
        cmd.header.seq = seq;
        out.push((command.clone(), encode(&cmd).unwrap()));
        let mut st = samples::planner_status();
        st.header.seq = seq;
        st.error_norm = Some(0.05 - seq as f64 * 0.001);
        out.push((status.clone(), encode(&st).unwrap()));
    }
    out.insert(10, (command, vec![0xde, 0xad, 0xbe, 0xef]));
    out
}

/// The entity paths in what the view logged, with how many rows each got.
fn entities(storage: &shapeservo_viz::rerun::sink::MemorySinkStorage) -> std::collections::BTreeMap<String, usize> {
    let mut out = std::collections::BTreeMap::new();
    for msg in storage.take() {
        if let LogMsg::ArrowMsg(_, arrow) = msg {
            let chunk = Chunk::from_arrow_msg(&arrow).unwrap();
            *out.entry(chunk.entity_path().to_string().trim_start_matches('/').to_owned()).or_default() += chunk.num_rows();
        }
    }
    out
}

#[test]
fn a_recording_is_drawn_message_by_message() {
    let cell = CellId::new("vizrec").unwrap();
    let sent = traffic(&cell);
    let dir = std::env::temp_dir().join(format!("shapeservo-viz-rec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("cell.mcap");
    let mut recorder = McapRecorder::new(std::io::BufWriter::new(std::fs::File::create(&file).unwrap()), RecordOptions { views: false, ..Default::default() }).unwrap();
    for (i, (key, bytes)) in sent.iter().enumerate() {
        recorder.record(key, bytes, 1_000 + i as u64).unwrap();
    }
    recorder.finish().unwrap();
    let recorded = record::read_recording(&std::fs::read(&file).unwrap()).unwrap();
    assert_eq!(recorded.len(), sent.len());

    let (rec, storage) = shapeservo_viz::rerun::RecordingStreamBuilder::new("shapeservo").memory().unwrap();
    let mut view = LiveView::new(rec, ViewOptions::default()).unwrap();
    let offered = shapeservo_viz::draw_all(&mut view, recorded.iter().map(|m| (m.key.as_str(), m.payload.as_slice())));
    assert_eq!(offered, sent.len() as u64);
    let counts = view.counts();
    assert_eq!((counts.logged, counts.undecodable), (60, 1), "{counts:?}");
    let drawn = entities(&storage);
    assert_eq!(drawn.get(paths::OBSERVED), Some(&20), "{drawn:?}");
    // The plots also hold their static series style.
    assert_eq!(drawn.get(paths::ERROR), Some(&21), "{drawn:?}");
    assert_eq!(drawn.get(paths::U[0]), Some(&21), "{drawn:?}");
    // No sim world and no --shape: the view cannot know which fit to draw.
    assert_eq!(drawn.get(paths::FIT), None, "{drawn:?}");
    std::fs::remove_dir_all(&dir).ok();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_cell_is_drawn_as_it_publishes() {
    let cell = CellId::new("vizlive").unwrap();
    let (node, viewer) = linked_pair("vizlive").await;
    let sent = traffic(&cell);
    let (rec, storage) = shapeservo_viz::rerun::RecordingStreamBuilder::new("shapeservo").memory().unwrap();
    let following = {
        let cell = cell.clone();
        tokio::spawn(async move {
            let mut view = LiveView::new(rec, ViewOptions::default()).unwrap();
            let keys = record::record_keys(Some(&cell)).unwrap();
            let arrived =
                shapeservo_viz::follow(&viewer, &keys, &mut view, Some(Duration::from_secs(4)), std::future::pending()).await.unwrap();
            (arrived, view.counts())
        })
    };
    // A publisher per key, each once the view's subscription has reached it.
    let mut publishers = std::collections::HashMap::new();
    for (key, _) in &sent {
        if !publishers.contains_key(key) {
            let owned = zenoh::key_expr::OwnedKeyExpr::try_from(key.clone()).unwrap();
            publishers.insert(key.clone(), shapeservo_tests::matched_publisher(&node, owned).await);
        }
    }
    for (key, bytes) in &sent {
        within("publish", publishers[key].put(bytes.clone())).await.unwrap();
    }
    let (arrived, counts) = within("the view stops at its duration", following).await.unwrap();
    assert_eq!(arrived, sent.len() as u64);
    assert_eq!((counts.logged, counts.undecodable), (60, 1), "{counts:?}");
    let drawn = entities(&storage);
    assert_eq!(drawn.get(paths::OBSERVED), Some(&20), "{drawn:?}");
}
