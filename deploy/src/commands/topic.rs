//! `shapeservo topic`: list, echo and measure the rate of a cell's keys.

use std::io::Write;

use super::{open, seconds};
use crate::TopicCommand;

pub(crate) async fn topic(command: TopicCommand) -> anyhow::Result<()> {
    let mut stdout = std::io::stdout();
    match command {
        TopicCommand::List { zenoh, listen_s, json } => {
            let session = open(&zenoh).await?;
            let listing = shapeservo_deploy::topic::list(&session, seconds(listen_s, "--listen-s")?).await?;
            if json {
                writeln!(stdout, "{}", serde_json::to_string_pretty(&listing)?)?;
            } else {
                for t in &listing.topics {
                    writeln!(
                        stdout,
                        "{}  [{}]  publishers: {}",
                        t.key,
                        t.kind.as_deref().unwrap_or("not a shapeservo message"),
                        t.publishers.join(", ")
                    )?;
                }
                if listing.topics.is_empty() {
                    writeln!(stdout, "(no data published in {listen_s} s)")?;
                }
                writeln!(stdout, "nodes alive:")?;
                for n in &listing.nodes {
                    writeln!(stdout, "  {n}")?;
                }
            }
            Ok(())
        }
        TopicCommand::Echo { key, zenoh, count, timeout_s } => {
            shapeservo_deploy::topic::resolve_key(&key)?;
            let timeout = timeout_s.map(|t| seconds(t, "--timeout-s")).transpose()?;
            let session = open(&zenoh).await?;
            shapeservo_deploy::topic::echo(&session, &key, count, timeout, &mut stdout).await?;
            Ok(())
        }
        TopicCommand::Hz { key, zenoh, window, duration_s } => {
            shapeservo_deploy::topic::resolve_key(&key)?;
            let duration = duration_s.map(|t| seconds(t, "--duration-s")).transpose()?;
            let session = open(&zenoh).await?;
            shapeservo_deploy::topic::hz(&session, &key, window, duration, &mut stdout).await?;
            Ok(())
        }
    }
}
