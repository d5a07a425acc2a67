//! One module per command of the `shapeservo` command tree (`main.rs`), each with its handler.

use std::time::Duration;

use anyhow::Context;
use shapeservo_protocol::session::ZenohArgs;

pub(crate) mod beside;
pub(crate) mod demo;
pub(crate) mod fit;
pub(crate) mod model;
pub(crate) mod robot;
pub(crate) mod target;
pub(crate) mod topic;

pub(crate) fn seconds(s: f64, what: &str) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(s).with_context(|| format!("{what} must be a non-negative number of seconds, got {s}"))
}

pub(crate) async fn open(zenoh: &ZenohArgs) -> anyhow::Result<zenoh::Session> {
    Ok(zenoh.open().await?)
}
