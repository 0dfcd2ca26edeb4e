//! A minimal Foxglove-protocol client (feature `client`) for the tests and the latency bench:
//! connects with subprotocol `foxglove.sdk.v1` (the wire format of `foxglove.websocket.v1`
//! under the name the `foxglove` crate accepts), reads `serverInfo` and the channels
//! advertised, subscribes to every channel and counts what arrives, checking each message's
//! log time against the `header.stamp_ns` of its JSON.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

/// A channel the server advertised.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Advertised {
    /// The server's channel id.
    pub id: u64,
    /// The topic (`pipebot/imu`).
    pub topic: String,
    /// The message encoding (`json`).
    pub encoding: String,
    /// The schema's name (the bus type name, `pipebot.ImuSample.v1`).
    pub schema_name: String,
    /// The schema's encoding (`jsonschema`).
    pub schema_encoding: String,
    /// The schema itself.
    pub schema: String,
}

/// What one channel delivered.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ChannelCounts {
    /// Messages received.
    pub messages: u64,
    /// Messages whose log time differed from their `header.stamp_ns` (or had none).
    pub wrong_time: u64,
    /// Messages whose log time was before the one before on the channel.
    pub backwards: u64,
}

/// What the client saw.
#[derive(Debug, Clone, Default)]
pub struct Received {
    /// The `serverInfo` message, as sent.
    pub server_info: serde_json::Value,
    /// Every channel advertised, by id.
    pub channels: BTreeMap<u64, Advertised>,
    /// Counts per topic.
    pub counts: BTreeMap<String, ChannelCounts>,
    /// The `status` messages, as sent.
    pub statuses: Vec<serde_json::Value>,
}

/// A client subscribed to every channel, reading on a thread of its own until [`Client::finish`].
pub struct Client {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<Received, String>>>,
}

impl Client {
    /// Connects to `addr` and subscribes to every channel advertised; reads until finished.
    pub fn subscribe_all(addr: SocketAddr) -> Result<Self, String> {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let thread = std::thread::Builder::new()
            .name("foxglove-client".into())
            .spawn(move || {
                let rt = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                    .map_err(|e| e.to_string())?;
                rt.block_on(read(addr, s))
            })
            .map_err(|e| e.to_string())?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }

    /// Stops reading and closes the connection; what was received.
    pub fn finish(mut self) -> Result<Received, String> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            _ => Err("the client thread panicked".into()),
        }
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

async fn read(addr: SocketAddr, stop: Arc<AtomicBool>) -> Result<Received, String> {
    let mut request = format!("ws://{addr}")
        .into_client_request()
        .map_err(|e| e.to_string())?;
    request.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.sdk.v1".parse().map_err(|_| "header")?,
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(request)
        .await
        .map_err(|e| format!("connect to {addr}: {e}"))?;
    let mut got = Received::default();
    // Subscription id → topic and the last log time seen on it.
    let mut subs: BTreeMap<u32, (String, u64)> = BTreeMap::new();
    let mut next_sub = 1u32;
    while !stop.load(Ordering::Relaxed) {
        let msg = match tokio::time::timeout(Duration::from_millis(50), ws.next()).await {
            Err(_) => continue,
            Ok(None) => break,
            Ok(Some(m)) => m.map_err(|e| e.to_string())?,
        };
        match msg {
            Message::Text(t) => {
                let v: serde_json::Value = serde_json::from_str(&t).map_err(|e| e.to_string())?;
                match v["op"].as_str() {
                    Some("serverInfo") => got.server_info = v,
                    Some("status") => got.statuses.push(v),
                    Some("advertise") => {
                        let mut subscribe = Vec::new();
                        for c in v["channels"].as_array().into_iter().flatten() {
                            let s = |k: &str| c[k].as_str().unwrap_or_default().to_owned();
                            let a = Advertised {
                                id: c["id"].as_u64().unwrap_or_default(),
                                topic: s("topic"),
                                encoding: s("encoding"),
                                schema_name: s("schemaName"),
                                schema_encoding: s("schemaEncoding"),
                                schema: s("schema"),
                            };
                            subscribe.push(serde_json::json!({"id": next_sub, "channelId": a.id}));
                            subs.insert(next_sub, (a.topic.clone(), 0));
                            got.counts.entry(a.topic.clone()).or_default();
                            got.channels.insert(a.id, a);
                            next_sub += 1;
                        }
                        let sub =
                            serde_json::json!({"op": "subscribe", "subscriptions": subscribe});
                        ws.send(Message::text(sub.to_string()))
                            .await
                            .map_err(|e| e.to_string())?;
                    }
                    _ => {}
                }
            }
            Message::Binary(b) => {
                // messageData: opcode 1, subscription id (u32 LE), log time (u64 LE), payload.
                if b.len() < 13 || b[0] != 1 {
                    continue;
                }
                let sub = u32::from_le_bytes(b[1..5].try_into().unwrap_or_default());
                let log_time = u64::from_le_bytes(b[5..13].try_into().unwrap_or_default());
                let Some((topic, last)) = subs.get_mut(&sub) else {
                    continue;
                };
                let c = got.counts.entry(topic.clone()).or_default();
                c.messages += 1;
                let stamp = serde_json::from_slice::<serde_json::Value>(&b[13..])
                    .ok()
                    .and_then(|v| v["header"]["stamp_ns"].as_u64());
                if stamp != Some(log_time) {
                    c.wrong_time += 1;
                }
                if log_time < *last {
                    c.backwards += 1;
                }
                *last = log_time;
            }
            Message::Close(_) => break,
            _ => {}
        }
    }
    let _ = ws.close(None).await;
    Ok(got)
}
