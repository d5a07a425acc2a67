//! `shapeservo topic list | echo | hz`: look at a live system, like `ros2 topic`.

use std::collections::BTreeMap;
use std::io::Write;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use shapeservo_protocol::{MessageKind, decode_to_json, keys, peek_kind};
use zenoh::key_expr::OwnedKeyExpr;

/// Checks that `key` names shapeservo data, and says which message it carries when the key
/// is concrete. Wildcards inside `shapeservo/**` are accepted.
pub fn resolve_key(key: &str) -> anyhow::Result<(OwnedKeyExpr, Option<MessageKind>)> {
    let expr = OwnedKeyExpr::autocanonize(key.to_owned())
        .map_err(|e| anyhow::anyhow!("{key:?} is not a valid key expression: {e}"))?;
    let everything = keys::everything()?;
    if !everything.intersects(&expr) && !keys::sim_all()?.intersects(&expr) {
        bail!("unknown key {key:?}: shapeservo keys start with `shapeservo/`; see `shapeservo topic list`");
    }
    let kind = keys::message_kind_of(&expr);
    let wild = expr.as_str().contains('*') || expr.as_str().contains('$');
    if kind.is_none() && !wild {
        bail!(
            "unknown key {key:?}: no shapeservo message is published there; see `shapeservo topic list`"
        );
    }
    Ok((expr, if wild { None } else { kind }))
}

/// One line of `topic list`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TopicInfo {
    pub key: String,
    pub kind: Option<String>,
    pub samples: u64,
    pub publishers: Vec<String>,
}

/// What `topic list` found: data keys seen during the listening window, and live nodes.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Listing {
    pub topics: Vec<TopicInfo>,
    /// Liveliness tokens: `cell/role/node`.
    pub nodes: Vec<String>,
}

/// Listens to everything under `shapeservo/**` for `listen_for`, and asks for every
/// liveliness token.
pub async fn list(session: &zenoh::Session, listen_for: Duration) -> anyhow::Result<Listing> {
    let sub = session
        .declare_subscriber(keys::everything()?)
        .await
        .map_err(|e| anyhow::anyhow!("cannot subscribe: {e}"))?;
    let sim = session
        .declare_subscriber(keys::sim_all()?)
        .await
        .map_err(|e| anyhow::anyhow!("cannot subscribe: {e}"))?;
    let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
    let deadline = tokio::time::Instant::now() + listen_for;
    loop {
        let next = async {
            tokio::select! {
                s = sub.recv_async() => s,
                s = sim.recv_async() => s,
            }
        };
        let Ok(Ok(sample)) = tokio::time::timeout_at(deadline, next).await else { break };
        let key = sample.key_expr().as_str().to_owned();
        let bytes = sample.payload().to_bytes();
        let entry = topics.entry(key.clone()).or_insert_with(|| TopicInfo {
            key,
            kind: None,
            samples: 0,
            publishers: Vec::new(),
        });
        entry.samples += 1;
        if let Ok((kind, json)) = decode_to_json(&bytes) {
            entry.kind = Some(kind.name().to_owned());
            if let Some(sender) = json["header"]["sender"].as_str() {
                if !entry.publishers.iter().any(|p| p == sender) {
                    entry.publishers.push(sender.to_owned());
                }
            }
        } else if let Ok(kind) = peek_kind(&bytes) {
            entry.kind = Some(format!("{} (undecodable)", kind.name()));
        }
    }
    let mut nodes = Vec::new();
    let replies = session
        .liveliness()
        .get(keys::alive_everywhere()?)
        .timeout(Duration::from_secs(1))
        .await
        .map_err(|e| anyhow::anyhow!("liveliness query failed: {e}"))?;
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            let key = sample.key_expr().as_str();
            let short = key.strip_prefix("shapeservo/").unwrap_or(key).replace("/alive/", "/");
            nodes.push(short);
        }
    }
    nodes.sort();
    nodes.dedup();
    Ok(Listing {
        topics: topics.into_values().collect(),
        nodes,
    })
}

/// Prints each sample on `key` as one JSON line: `{"key": ..., "kind": ..., "message": ...}`.
/// Undecodable payloads are reported on stderr and skipped. Stops after `count` messages
/// (if given) or when `timeout` passes with nothing received.
pub async fn echo(
    session: &zenoh::Session,
    key: &str,
    count: Option<u64>,
    timeout: Option<Duration>,
    out: &mut (dyn Write + Send),
) -> anyhow::Result<EchoSummary> {
    let (expr, expected) = resolve_key(key)?;
    let sub = session
        .declare_subscriber(expr)
        .await
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {key}: {e}"))?;
    let mut summary = EchoSummary::default();
    loop {
        if count.is_some_and(|c| summary.printed >= c) {
            break;
        }
        let sample = match timeout {
            Some(t) => match tokio::time::timeout(t, sub.recv_async()).await {
                Ok(r) => r,
                Err(_) => break,
            },
            None => sub.recv_async().await,
        };
        let Ok(sample) = sample else { break };
        let bytes = sample.payload().to_bytes();
        match decode_to_json(&bytes) {
            Ok((kind, message)) if expected.is_none_or(|e| e == kind) => {
                let line = serde_json::json!({
                    "key": sample.key_expr().as_str(),
                    "kind": kind.name(),
                    "message": message,
                });
                writeln!(out, "{line}").context("writing to stdout")?;
                summary.printed += 1;
            }
            Ok((kind, _)) => {
                summary.undecodable += 1;
                tracing::warn!(key = %sample.key_expr(), %kind, "a {kind} message on a key that carries {:?}", expected);
            }
            Err(e) => {
                summary.undecodable += 1;
                eprintln!("cannot decode payload on {}: {e}", sample.key_expr());
            }
        }
    }
    Ok(summary)
}

/// Counts of one `echo` run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EchoSummary {
    pub printed: u64,
    pub undecodable: u64,
}

/// Prints the rate of `key` once a second, until `duration` (if given) passes.
pub async fn hz(
    session: &zenoh::Session,
    key: &str,
    window: usize,
    duration: Option<Duration>,
    out: &mut (dyn Write + Send),
) -> anyhow::Result<Option<crate::hz::RateReport>> {
    let (expr, _) = resolve_key(key)?;
    let sub = session
        .declare_subscriber(expr)
        .await
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {key}: {e}"))?;
    let start = Instant::now();
    let mut rate = crate::hz::RateWindow::new(window);
    let mut next_print = start + Duration::from_secs(1);
    loop {
        if duration.is_some_and(|d| start.elapsed() >= d) {
            break;
        }
        let wait = next_print.saturating_duration_since(Instant::now());
        match tokio::time::timeout(wait, sub.recv_async()).await {
            Ok(Ok(sample)) => {
                let bytes = sample.payload().to_bytes();
                let seq = decode_to_json(&bytes)
                    .ok()
                    .and_then(|(_, json)| json["header"]["seq"].as_u64());
                rate.record(start.elapsed(), seq);
            }
            Ok(Err(_)) => break,
            Err(_) => {
                next_print += Duration::from_secs(1);
                match rate.report() {
                    Some(report) => writeln!(out, "{report}")?,
                    None => writeln!(out, "no new messages")?,
                }
            }
        }
    }
    Ok(rate.report())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolves_known_keys() {
        let (_, kind) = resolve_key("shapeservo/cell1/planner/command").unwrap();
        assert_eq!(kind, Some(MessageKind::VelocityCommand));
        let (_, kind) = resolve_key("shapeservo/cell1/camera/*/observation").unwrap();
        assert_eq!(kind, None);
        resolve_key("shapeservo/**").unwrap();
        let (_, kind) = resolve_key("shapeservo/cell1/@sim/world").unwrap();
        assert_eq!(kind, Some(MessageKind::WorldState));
    }

    #[test]
    fn refuses_unknown_keys_clearly() {
        let err = resolve_key("ros/chatter").unwrap_err().to_string();
        assert!(err.contains("unknown key"), "{err}");
        let err = resolve_key("shapeservo/cell1/nothing").unwrap_err().to_string();
        assert!(err.contains("unknown key"), "{err}");
        assert!(resolve_key("a//b").is_err());
    }
}
