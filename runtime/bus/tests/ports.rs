//! The ports' memory settings: pipebot's subscribers keep [`EXPIRED_CONNECTIONS`] connections
//! to publishers that left, not iceoryx2's 128 — and still deliver what such a publisher
//! queued before it went, also from several that left one after the other.

use pipebot_bus::{Bus, BusOptions, EXPIRED_CONNECTIONS};
use pipebot_msgs::{ImuSample, source, topics};

fn options(dir: &tempfile::TempDir, node: &str) -> BusOptions {
    BusOptions {
        root: Some(dir.path().join("bus")),
        prefix: Some(format!("pbports{}_", std::process::id())),
        ..BusOptions::new(node)
    }
}

/// Private (anonymous) resident memory of this process, kB.
fn rss_anon_kb() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix("RssAnon:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .unwrap()
}

#[test]
fn samples_of_publishers_that_left_are_still_delivered_and_a_subscriber_is_small() {
    let dir = tempfile::tempdir().unwrap();
    let opts = options(&dir, "sub");
    let config = opts.iceoryx2_config().unwrap();
    assert_eq!(
        config
            .defaults
            .publish_subscribe
            .subscriber_expired_connection_buffer,
        EXPIRED_CONNECTIONS
    );
    let bus = Bus::open(&opts).unwrap();
    let mut sub = bus.subscriber(&topics::IMU).unwrap();

    // Publishers come (a restarted driver), queue samples and go before they are read.
    let mut stamps = Vec::new();
    let publishers = 3u64;
    for p in 0..publishers {
        let pub_bus = Bus::open(&options(&dir, &format!("pub{p}"))).unwrap();
        let mut publisher = pub_bus
            .publisher(&topics::IMU, source::id(source::BMI160, p as u16))
            .unwrap();
        // The subscriber polls (and so connects to the new publisher) before it publishes;
        // what it finds is the previous publisher's, which has already left.
        while let Some(s) = sub.receive_copy().unwrap() {
            stamps.push(s.header.stamp_ns);
        }
        for k in 0..2 {
            let mut s = ImuSample::default();
            s.header.stamp_ns = 1 + p * 10 + k;
            publisher.publish(s).unwrap();
        }
    }
    while let Some(s) = sub.receive_copy().unwrap() {
        stamps.push(s.header.stamp_ns);
    }
    assert_eq!(
        stamps,
        [1, 2, 11, 12, 21, 22],
        "every sample of the departed publishers"
    );

    // One more subscriber costs tens of kB, not iceoryx2's default of ~0.46 MB.
    let before = rss_anon_kb();
    let extra: Vec<_> = (0..8)
        .map(|_| bus.subscriber(&topics::ATTITUDE).unwrap())
        .collect();
    let per_port = (rss_anon_kb() - before) / extra.len() as u64;
    eprintln!("private memory per subscriber: {per_port} kB");
    assert!(per_port < 200, "{per_port} kB per subscriber");
}
