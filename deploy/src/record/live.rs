//! `shapeservo foxglove`: a cell's keys served live over the Foxglove WebSocket protocol
//! (subprotocol `foxglove.sdk.v1`, or `foxglove.websocket.v1` for older clients), with
//! the channels of a recording: `/raw/<key>`, `/<key>`, `/<key>/points`, `/<key>/scene`
//! and `/tf`. Open Foxglove, "Open connection", `ws://HOST:8765`.
//!
//! A channel is advertised when its first message arrives, to every connected client and
//! to every client that connects later. Each client has a bounded queue: a client that
//! reads too slowly loses messages (counted, and told by a status message), and never
//! holds up the cell or the other clients.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use shapeservo_protocol::{CellId, decode_to_json};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::handshake::server::{ErrorResponse, Request, Response};

use super::foxglove::CameraInBase;
use super::{JSON_ENCODING, RAW_PREFIX, WIRE_ENCODING, WIRE_SCHEMA_ENCODING, json_views, transform_view, wire_schema};

/// The subprotocols served, in order of preference.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];
/// Messages queued for one client before it starts losing them.
pub const CLIENT_QUEUE: usize = 1024;

/// What the live view did.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct LiveSummary {
    pub samples: u64,
    pub channels: usize,
    pub clients: u64,
    pub sent: u64,
    /// Messages a slow client lost.
    pub dropped: u64,
}

struct Channel {
    advertisement: Value,
    /// The newest message, for clients that subscribe later (only `/tf`: it is sent once).
    latched: Option<Vec<u8>>,
}

struct Client {
    tx: mpsc::Sender<Message>,
    /// Subscription id → channel id.
    subscriptions: BTreeMap<u32, u32>,
    dropped: u64,
}

#[derive(Default)]
struct State {
    channels: Vec<Channel>,
    by_topic: BTreeMap<String, u32>,
    clients: BTreeMap<u64, Client>,
    summary: LiveSummary,
}

type Shared = Arc<Mutex<State>>;

fn lock(state: &Shared) -> std::sync::MutexGuard<'_, State> {
    // A panic while holding the lock leaves plain data, still consistent enough to serve.
    state.lock().unwrap_or_else(|p| p.into_inner())
}

/// Message Data: opcode 1, subscription id (u32 LE), timestamp (u64 LE, ns), payload.
fn message_data(subscription: u32, stamp_ns: u64, payload: &[u8]) -> Message {
    let mut frame = Vec::with_capacity(13 + payload.len());
    frame.push(1);
    frame.extend_from_slice(&subscription.to_le_bytes());
    frame.extend_from_slice(&stamp_ns.to_le_bytes());
    frame.extend_from_slice(payload);
    Message::binary(frame)
}

fn status(level: u8, message: &str) -> Message {
    Message::text(json!({"op": "status", "level": level, "message": message}).to_string())
}

impl State {
    /// The id of `topic`'s channel, advertised to every client when it is new.
    fn channel(&mut self, topic: &str, encoding: &str, schema_name: &str, schema_encoding: &str, schema: impl FnOnce() -> String) -> u32 {
        if let Some(id) = self.by_topic.get(topic) {
            return *id;
        }
        let id = self.channels.len() as u32;
        let advertisement = json!({
            "id": id, "topic": topic, "encoding": encoding, "schemaName": schema_name,
            "schema": schema(), "schemaEncoding": schema_encoding,
        });
        let text = json!({"op": "advertise", "channels": [advertisement]}).to_string();
        for client in self.clients.values_mut() {
            let _ = client.tx.try_send(Message::text(text.clone()));
        }
        self.channels.push(Channel { advertisement, latched: None });
        self.by_topic.insert(topic.to_owned(), id);
        self.summary.channels = self.channels.len();
        id
    }

    /// Sends one message of channel `id` to every client subscribed to it.
    fn publish(&mut self, id: u32, stamp_ns: u64, payload: &[u8]) {
        for client in self.clients.values_mut() {
            for (subscription, _) in client.subscriptions.iter().filter(|(_, c)| **c == id) {
                match client.tx.try_send(message_data(*subscription, stamp_ns, payload)) {
                    Ok(()) => self.summary.sent += 1,
                    Err(_) => {
                        client.dropped += 1;
                        self.summary.dropped += 1;
                    }
                }
            }
        }
    }

    /// One sample of the cell on `key`, on every channel it belongs to.
    fn sample(&mut self, key: &str, bytes: &[u8], stamp_ns: u64) {
        self.summary.samples += 1;
        let decoded = decode_to_json(bytes).ok();
        let (name, description) = wire_schema(decoded.as_ref().map(|(k, _)| *k));
        let raw = self.channel(&format!("{RAW_PREFIX}{key}"), WIRE_ENCODING, &name, WIRE_SCHEMA_ENCODING, || description);
        self.publish(raw, stamp_ns, bytes);
        let Some((kind, value)) = decoded else { return };
        for view in json_views(key, kind, value, bytes) {
            let id = self.channel(&view.topic, JSON_ENCODING, &view.schema.name(), "jsonschema", || view.schema.json_schema());
            self.publish(id, stamp_ns, view.json.to_string().as_bytes());
        }
    }
}

/// The handshake: the client must offer one of [`SUBPROTOCOLS`]; the first it offers of
/// ours, in our order, is chosen.
fn choose_subprotocol(request: &Request, mut response: Response) -> Result<Response, ErrorResponse> {
    let offered: Vec<String> = request
        .headers()
        .get_all("Sec-WebSocket-Protocol")
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(',').map(|p| p.trim().to_owned()))
        .collect();
    match SUBPROTOCOLS.iter().find(|p| offered.iter().any(|o| o == *p)) {
        Some(chosen) => {
            if let Ok(value) = chosen.parse() {
                response.headers_mut().insert("Sec-WebSocket-Protocol", value);
            }
            Ok(response)
        }
        None => {
            let mut refusal = ErrorResponse::new(Some(format!("this server speaks {}", SUBPROTOCOLS.join(" or "))));
            *refusal.status_mut() = tokio_tungstenite::tungstenite::http::StatusCode::BAD_REQUEST;
            Err(refusal)
        }
    }
}

/// A client's text message: subscribe or unsubscribe; anything else gets a status.
fn client_request(state: &Shared, client_id: u64, text: &str) -> Vec<Message> {
    let request: Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(e) => return vec![status(2, &format!("not JSON: {e}"))],
    };
    let mut state = lock(state);
    let channels = state.channels.len() as u32;
    let latched: Vec<Option<Vec<u8>>> = state.channels.iter().map(|c| c.latched.clone()).collect();
    let Some(client) = state.clients.get_mut(&client_id) else { return Vec::new() };
    let mut replies = Vec::new();
    match request["op"].as_str() {
        Some("subscribe") => {
            for s in request["subscriptions"].as_array().into_iter().flatten() {
                let (Some(id), Some(channel)) = (s["id"].as_u64(), s["channelId"].as_u64()) else {
                    replies.push(status(2, &format!("a subscription needs a numeric id and channelId: {s}")));
                    continue;
                };
                let (id, channel) = (id as u32, channel as u32);
                if channel >= channels {
                    replies.push(status(2, &format!("no channel {channel}")));
                    continue;
                }
                match client.subscriptions.entry(id) {
                    std::collections::btree_map::Entry::Occupied(_) => {
                        replies.push(status(2, &format!("subscription id {id} is in use")));
                    }
                    std::collections::btree_map::Entry::Vacant(free) => {
                        free.insert(channel);
                        if let Some(payload) = &latched[channel as usize] {
                            replies.push(message_data(id, shapeservo_protocol::now_ns(), payload));
                        }
                    }
                }
            }
        }
        Some("unsubscribe") => {
            for id in request["subscriptionIds"].as_array().into_iter().flatten().filter_map(Value::as_u64) {
                client.subscriptions.remove(&(id as u32));
            }
        }
        other => replies.push(status(1, &format!("operation {other:?} is not supported by this server"))),
    }
    replies
}

async fn serve_client(state: Shared, client_id: u64, stream: TcpStream) {
    let Ok(ws) = tokio_tungstenite::accept_hdr_async(stream, choose_subprotocol).await else { return };
    let (mut sink, mut incoming) = ws.split();
    let (tx, mut rx) = mpsc::channel(CLIENT_QUEUE);
    let hello = {
        let mut state = lock(&state);
        state.summary.clients += 1;
        state.clients.insert(client_id, Client { tx: tx.clone(), subscriptions: BTreeMap::new(), dropped: 0 });
        let info = json!({
            "op": "serverInfo", "name": "shapeservo", "capabilities": [], "metadata": {},
            "sessionId": shapeservo_protocol::now_ns().to_string(),
        });
        let channels: Vec<Value> = state.channels.iter().map(|c| c.advertisement.clone()).collect();
        let mut hello = vec![Message::text(info.to_string())];
        if !channels.is_empty() {
            hello.push(Message::text(json!({"op": "advertise", "channels": channels}).to_string()));
        }
        hello
    };
    let mut told_dropped = 0;
    let result: Result<(), tokio_tungstenite::tungstenite::Error> = async {
        for m in hello {
            sink.send(m).await?;
        }
        loop {
            tokio::select! {
                out = rx.recv() => match out {
                    Some(m) => sink.send(m).await?,
                    None => return Ok(()),
                },
                got = incoming.next() => match got {
                    Some(Ok(Message::Text(text))) => {
                        for reply in client_request(&state, client_id, &text) {
                            sink.send(reply).await?;
                        }
                    }
                    // The closing handshake: the reply tungstenite queued goes out now.
                    Some(Ok(Message::Close(_))) => return sink.close().await,
                    None => return Ok(()),
                    Some(Ok(_)) => {}
                    Some(Err(e)) => return Err(e),
                },
            }
            let dropped = lock(&state).clients.get(&client_id).map_or(0, |c| c.dropped);
            if dropped > told_dropped {
                sink.send(status(1, &format!("this client reads too slowly: {dropped} messages dropped"))).await?;
                told_dropped = dropped;
            }
        }
    }
    .await;
    if let Err(e) = result {
        tracing::debug!("Foxglove client {client_id} left: {e}");
    }
    lock(&state).clients.remove(&client_id);
}

/// Serves `cell` (or every cell) on `listener` until `stop` resolves.
pub async fn serve(
    session: &zenoh::Session,
    cell: Option<&CellId>,
    listener: TcpListener,
    camera_in_base: Option<CameraInBase>,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<LiveSummary> {
    if let Some(pose) = &camera_in_base {
        pose.validate()?;
    } else {
        tracing::warn!("no camera pose given: /tf places the camera frame on the base frame");
    }
    let state: Shared = Arc::default();
    {
        let tf = transform_view(camera_in_base.as_ref());
        let mut state = lock(&state);
        let id = state.channel(&tf.topic, JSON_ENCODING, &tf.schema.name(), "jsonschema", || tf.schema.json_schema());
        state.channels[id as usize].latched = Some(tf.json.to_string().into_bytes());
    }
    let (_subscribers, mut samples) = shapeservo_protocol::session::subscribe_all(session, &super::record_keys(cell)?).await?;
    tokio::pin!(stop);
    let mut next_client = 0u64;
    loop {
        tokio::select! {
            biased;
            _ = &mut stop => break,
            sample = samples.recv() => match sample {
                Some((key, bytes, received_ns)) => lock(&state).sample(&key, &bytes, received_ns),
                None => break,
            },
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => {
                    next_client += 1;
                    tokio::spawn(serve_client(state.clone(), next_client, stream));
                }
                Err(e) => tracing::warn!("accepting a Foxglove client: {e}"),
            },
        }
    }
    let summary = lock(&state).summary.clone();
    Ok(summary)
}

/// Binds the live view's port (`0.0.0.0:8765` by default).
pub async fn bind(addr: SocketAddr) -> anyhow::Result<TcpListener> {
    TcpListener::bind(addr).await.map_err(|e| anyhow::anyhow!("cannot listen on {addr}: {e}"))
}
