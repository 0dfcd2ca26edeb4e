//! The server against a Foxglove-protocol client over a real socket: the channels it
//! advertises carry the recordings' schemas, every message arrives at its sample's stamp, and
//! a client's attempts to publish are refused.

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use pipebot_foxglove::client::Client;
use pipebot_foxglove::{FoxgloveServer, ServeOptions};
use pipebot_msgs::{ImuSample, SafetyState, json_schema, topics};
use pipebot_system_tests::TestBus;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

/// Upper bound on waiting for a socket that never answers (a hung test, not a measurement).
const GIVE_UP: Duration = Duration::from_secs(60);

fn options() -> ServeOptions {
    let mut o = ServeOptions::new("127.0.0.1:0".parse().unwrap());
    o.topics = vec![topics::IMU.name.into(), topics::SAFETY.name.into()];
    o
}

#[test]
fn a_subscribed_client_gets_every_topic_at_its_stamps_with_its_schema() {
    let bus = TestBus::new();
    let node = bus.open("foxglove-serve-test");
    let mut imu = node.publisher(&topics::IMU, 1).unwrap();
    let mut safety = node.publisher(&topics::SAFETY, 2).unwrap();
    let mut server = FoxgloveServer::start(&node, options()).unwrap();
    let client = Client::subscribe_all(server.local_addr()).unwrap();
    // Publish until the client has had samples published after its subscription (it
    // subscribes on the advertisement, whenever that arrives), then 200 more of each.
    let started = Instant::now();
    let mut stamp = 5_000_000_000u64;
    let mut after_clients = None;
    let mut published = 0u64;
    while after_clients.is_none_or(|n| published < n + 200) {
        assert!(started.elapsed() < GIVE_UP, "no client connected");
        for _ in 0..5 {
            stamp += 1_000_000;
            let mut s = ImuSample::default();
            s.header.stamp_ns = stamp;
            imu.publish(s).unwrap();
            let mut w = SafetyState::default();
            w.header.stamp_ns = stamp + 7;
            safety.publish(w).unwrap();
            published += 1;
        }
        server.poll().unwrap();
        if after_clients.is_none() && server.stats().clients == 1 {
            // Connected; the subscription follows within a round trip: allow for it.
            after_clients = Some(published + 200);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // Let the last messages reach the client before it stops reading.
    std::thread::sleep(Duration::from_millis(300));
    let got = client.finish().unwrap();
    let stats = server.finish();
    assert_eq!(stats.dropped(), 0, "{stats:?}");
    assert_eq!(stats.served(), 2 * published);
    assert_eq!(
        got.server_info["capabilities"],
        serde_json::json!([]),
        "a read-only server: {}",
        got.server_info
    );
    let mut seen: Vec<&str> = got.channels.values().map(|c| c.topic.as_str()).collect();
    seen.sort_unstable();
    assert_eq!(seen, vec!["pipebot/imu", "pipebot/safety"]);
    for c in got.channels.values() {
        assert_eq!(c.encoding, "json");
        assert_eq!(c.schema_encoding, "jsonschema");
        let want = match c.topic.as_str() {
            "pipebot/imu" => json_schema::<ImuSample>(),
            _ => json_schema::<SafetyState>(),
        };
        assert_eq!(c.schema_name, want["title"]);
        let schema: serde_json::Value = serde_json::from_str(&c.schema).unwrap();
        assert_eq!(schema, want, "{}", c.topic);
    }
    for (topic, n) in &got.counts {
        assert!(n.messages >= 200, "{topic}: {n:?}");
        assert_eq!(n.wrong_time, 0, "{topic}: log time is the sample's stamp");
        assert_eq!(n.backwards, 0, "{topic}");
    }
}

/// A client that advertises a channel of its own and publishes on it (as a viewer's teleop
/// panel would) gets an error back: the server has no `clientPublish` capability.
#[test]
fn a_client_cannot_publish() {
    let bus = TestBus::new();
    let node = bus.open("foxglove-publish-test");
    let server = FoxgloveServer::start(&node, options()).unwrap();
    let addr = server.local_addr();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let reply = rt.block_on(async move {
        let mut request = format!("ws://{addr}").into_client_request().unwrap();
        request
            .headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        let (mut ws, _) = tokio_tungstenite::connect_async(request).await.unwrap();
        let advertise = serde_json::json!({"op": "advertise", "channels": [{
            "id": 1, "topic": "pipebot/motor/cmd", "encoding": "json", "schemaName": "x"}]});
        ws.send(Message::text(advertise.to_string())).await.unwrap();
        let mut data = vec![2u8];
        data.extend(1u32.to_le_bytes());
        data.extend(b"{}");
        ws.send(Message::binary(data)).await.unwrap();
        loop {
            let m = tokio::time::timeout(GIVE_UP, ws.next())
                .await
                .expect("no answer")
                .expect("closed")
                .unwrap();
            if let Message::Text(t) = m {
                let v: serde_json::Value = serde_json::from_str(&t).unwrap();
                if v["op"] == "status" {
                    return v;
                }
            }
        }
    });
    assert!(
        reply["message"]
            .as_str()
            .unwrap()
            .contains("does not support clientPublish"),
        "{reply}"
    );
    drop(server);
}

/// A client that stops reading loses the oldest messages queued for it, keeps the newest, and
/// the bus side never waits for it: 60 000 IMU samples (about 15 MB of JSON, more than three
/// times what the kernel's socket buffers can hold: the server's send buffer grows to 4 MB at
/// most, the client's receive buffer is set to 4 kB) are all served while it sleeps; once it
/// reads again it gets the ones that were in the buffers and the newest from its backlog.
#[test]
fn a_client_that_stops_reading_loses_its_oldest_messages() {
    const FLOOD: u64 = 60_000;
    let bus = TestBus::new();
    let node = bus.open("foxglove-backlog-test");
    let mut imu = node.publisher(&topics::IMU, 1).unwrap();
    let mut o = options();
    o.topics = vec![topics::IMU.name.into()];
    o.client_backlog = 16;
    // Room for the whole flood: only the client's backlog may drop here.
    o.queue_len = 100_000;
    let mut server = FoxgloveServer::start(&node, o).unwrap();
    let addr = server.local_addr();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let mut ws = rt.block_on(async {
        let socket = tokio::net::TcpSocket::new_v4().unwrap();
        socket.set_recv_buffer_size(4096).unwrap();
        let stream = socket.connect(addr).await.unwrap();
        let mut request = format!("ws://{addr}").into_client_request().unwrap();
        request
            .headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        let (mut ws, _) = tokio_tungstenite::client_async(request, stream)
            .await
            .unwrap();
        // Subscribe to the one channel advertised.
        loop {
            let m = tokio::time::timeout(GIVE_UP, ws.next())
                .await
                .expect("no advertisement")
                .unwrap()
                .unwrap();
            let Message::Text(t) = m else { continue };
            let v: serde_json::Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "advertise" {
                let id = v["channels"][0]["id"].clone();
                let sub = serde_json::json!({"op": "subscribe",
                    "subscriptions": [{"id": 1, "channelId": id}]});
                ws.send(Message::text(sub.to_string())).await.unwrap();
                return ws;
            }
        }
    });
    // Publish one at a time until one arrives: the subscription is in place.
    let mut stamp = 1_000_000_000u64;
    let mut published = 0u64;
    let started = Instant::now();
    loop {
        assert!(started.elapsed() < GIVE_UP, "no message after subscribing");
        stamp += 1;
        let mut s = ImuSample::default();
        s.header.stamp_ns = stamp;
        imu.publish(s).unwrap();
        published += 1;
        server.poll().unwrap();
        let got =
            rt.block_on(async { tokio::time::timeout(Duration::from_millis(20), ws.next()).await });
        if matches!(got, Ok(Some(Ok(Message::Binary(_))))) {
            break;
        }
    }
    // Asleep: the flood, polled as the daemon does, while nothing is read.
    for _ in 0..FLOOD / 16 {
        for _ in 0..16 {
            stamp += 1;
            let mut s = ImuSample::default();
            s.header.stamp_ns = stamp;
            imu.publish(s).unwrap();
            published += 1;
        }
        server.poll().unwrap();
    }
    let newest = stamp;
    // Awake: read until the server has nothing more for it.
    let (received, last) = rt.block_on(async {
        let (mut n, mut last) = (0u64, 0u64);
        while let Ok(Some(m)) = tokio::time::timeout(Duration::from_secs(5), ws.next()).await {
            if let Ok(Message::Binary(b)) = m
                && b.len() > 13
            {
                n += 1;
                last = u64::from_le_bytes(b[5..13].try_into().unwrap());
            }
        }
        (n, last)
    });
    let stats = server.finish();
    eprintln!("{received} of {published} served reached the client that slept");
    assert_eq!(stats.dropped(), 0, "the bus side kept up: {stats:?}");
    assert_eq!(stats.served(), published, "every sample was served");
    assert!(
        received < FLOOD / 2,
        "{received} of {FLOOD} reached the sleeping client: its backlog did not drop"
    );
    assert_eq!(last, newest, "the newest message is kept");
}

/// Samples the server could not queue are counted, and every client is told in a warning
/// status that names the count (the server thread's queue holds 1 sample here, and samples
/// come 16 at a time).
#[test]
fn samples_not_served_are_counted_and_told_to_the_clients() {
    let bus = TestBus::new();
    let node = bus.open("foxglove-status-test");
    let mut imu = node.publisher(&topics::IMU, 1).unwrap();
    let mut o = options();
    o.queue_len = 1;
    let mut server = FoxgloveServer::start(&node, o).unwrap();
    let client = Client::subscribe_all(server.local_addr()).unwrap();
    let started = Instant::now();
    let mut stamp = 0u64;
    // Until the server has counted drops and had a status period to say so.
    let mut counted_at = None;
    while counted_at.is_none_or(|t: Instant| t.elapsed() < 2 * pipebot_foxglove::STATUS_EVERY) {
        assert!(started.elapsed() < GIVE_UP, "no drop counted");
        for _ in 0..16 {
            stamp += 1;
            let mut s = ImuSample::default();
            s.header.stamp_ns = stamp;
            imu.publish(s).unwrap();
        }
        server.poll().unwrap();
        if counted_at.is_none() && server.stats().dropped() > 0 && server.stats().clients == 1 {
            counted_at = Some(Instant::now());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(300));
    let got = client.finish().unwrap();
    let stats = server.finish();
    assert!(stats.topics[0].queue_full > 0, "{stats:?}");
    assert_eq!(
        stats.served() + stats.dropped(),
        stamp,
        "every sample accounted for"
    );
    let told: Vec<&serde_json::Value> = got
        .statuses
        .iter()
        .filter(|s| s["id"] == pipebot_foxglove::DROPPED_STATUS_ID)
        .collect();
    let last = told.last().expect("no status about the drops");
    assert_eq!(last["level"], 1, "a warning: {last}");
    let message = last["message"].as_str().unwrap();
    assert!(message.contains("samples not served"), "{message}");
}
