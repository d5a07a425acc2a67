//! One module per command of the `shapeservo` command tree (`main.rs`), each with its handler.

use std::time::Duration;

use anyhow::Context;
use shapeservo_protocol::session::ZenohArgs;

pub(crate) mod beside;
pub(crate) mod calibrate;
pub(crate) mod camera;
pub(crate) mod demo;
pub(crate) mod fit;
pub(crate) mod model;
pub(crate) mod robot;
pub(crate) mod target;
pub(crate) mod topic;
pub(crate) mod train;

pub(crate) fn seconds(s: f64, what: &str) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(s).with_context(|| format!("{what} must be a non-negative number of seconds, got {s}"))
}

pub(crate) async fn open(zenoh: &ZenohArgs) -> anyhow::Result<zenoh::Session> {
    Ok(zenoh.open().await?)
}

/// `open`, or the process ends with exit status 2 after `limit` without a session: a
/// client otherwise waits for its router for ever, and a router that refuses its login
/// looks the same as one that is not there. Zenoh's open keeps the runtime's threads busy
/// while it retries, so the limit is kept by a thread of its own.
pub(crate) async fn open_within(zenoh: &ZenohArgs, limit: Duration) -> anyhow::Result<zenoh::Session> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let opened = std::sync::Arc::new(AtomicBool::new(false));
    let watch = opened.clone();
    let router = if zenoh.connect.is_empty() { "the default endpoint".to_owned() } else { zenoh.connect.join(", ") };
    std::thread::spawn(move || {
        std::thread::sleep(limit);
        if !watch.load(Ordering::SeqCst) {
            eprintln!("error: no session with the router within {limit:?}: is it running and reachable at {router}, and does it take this login?");
            std::process::exit(2);
        }
    });
    let session = zenoh.open().await?;
    opened.store(true, Ordering::SeqCst);
    Ok(session)
}
