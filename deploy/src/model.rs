//! Operator requests to a predictor's model queryable (`shapeservo model ...`): push a
//! package file, load one from the predictor's disk, list, roll back.
//!
//! The predictor verifies every package (checksum, object kind and N, a canary
//! prediction) before it swaps, and keeps serving the old model when it refuses one; the
//! reply says which model is active afterwards.

use std::time::Duration;

use anyhow::Context;
use shapeservo_protocol::{
    Header, MessageKind, ModelAction, ModelInfo, ModelReply, ModelRequest, NodeId, PredictorId, decode, encode, keys,
};

/// How long a request may take by default: a push carries megabytes and the predictor
/// runs a canary inference before it answers.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(60);

/// Sends `action` to `predictor`'s model queryable as `sender` and returns its reply.
///
/// Fails when no predictor answers within `timeout`, when it answers with an error
/// instead of a reply, or when the reply does not decode. A reply with `ok == false`
/// (a refused package, nothing to roll back to) is returned, not an error: the caller
/// decides what to show.
pub async fn request(
    session: &zenoh::Session,
    predictor: &PredictorId,
    sender: &NodeId,
    action: ModelAction,
    timeout: Duration,
) -> anyhow::Result<ModelReply> {
    let key = keys::model_control(predictor)?;
    let request = ModelRequest { header: Header::new(MessageKind::ModelRequest, 0, sender.clone()), action };
    let payload = encode(&request).context("encoding the model request")?;
    let replies = session
        .get(&key)
        .payload(payload)
        .timeout(timeout)
        .await
        .map_err(|e| anyhow::anyhow!("cannot query {key}: {e}"))?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|_| anyhow::anyhow!("no predictor answered on {key} within {timeout:?} (is `gpu-predictor --predictor-id {predictor}` running and reachable?)"))?;
    match reply.result() {
        Ok(sample) => decode::<ModelReply>(&sample.payload().to_bytes())
            .with_context(|| format!("the reply on {key} is not a ModelReply")),
        Err(error) => {
            let text = String::from_utf8_lossy(&error.payload().to_bytes()).into_owned();
            anyhow::bail!("the predictor on {key} answered with an error: {text}")
        }
    }
}

fn describe_model(info: &ModelInfo) -> String {
    format!(
        "{}  {} N={}  validation error {:.2} mm  sha256 {}…",
        info.id,
        info.object_kind,
        info.n_points,
        1e3 * info.validation_error_m,
        &info.sha256[..12.min(info.sha256.len())]
    )
}

/// The reply as lines for a terminal.
pub fn describe(reply: &ModelReply) -> String {
    let mut out = format!("{}: {}\n", if reply.ok { "ok" } else { "refused" }, reply.message);
    let none = "(none)".to_owned();
    out.push_str(&format!("active:   {}\n", reply.active.as_ref().map_or(none.clone(), describe_model)));
    out.push_str(&format!("previous: {}\n", reply.previous.as_ref().map_or(none, describe_model)));
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use shapeservo_protocol::ModelId;

    #[test]
    fn a_refused_reply_reads_as_refused_and_names_both_models() {
        let info = |id: &str| ModelInfo {
            id: ModelId::new(id).unwrap(),
            sha256: "ab".repeat(32),
            object_kind: "centerline".into(),
            n_points: 64,
            validation_error_m: 0.0021,
        };
        let reply = ModelReply {
            header: Header::new(MessageKind::ModelReply, 3, NodeId::new("gpu-predictor").unwrap()),
            ok: false,
            message: "package rejected: wrong N".into(),
            active: Some(info("cable-v2")),
            previous: None,
        };
        let text = describe(&reply);
        assert!(text.starts_with("refused: package rejected: wrong N\n"), "{text}");
        assert!(text.contains("active:   cable-v2  centerline N=64  validation error 2.10 mm"), "{text}");
        assert!(text.contains("previous: (none)"), "{text}");
    }
}
