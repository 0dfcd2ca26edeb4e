//! Sequence numbers are outside values: a publisher (another process, a replayed recording,
//! a damaged one) may send any `u64`. The subscriber's loss accounting must neither panic
//! (debug builds check overflow) nor wrap (release builds) at the ends of the range.

use pipebot_bus::{Bus, BusOptions};
use pipebot_msgs::{ImuSample, source, topics};

fn options(dir: &tempfile::TempDir, node: &str) -> BusOptions {
    BusOptions {
        root: Some(dir.path().join("bus")),
        prefix: Some(format!("pbseq{}_", std::process::id())),
        ..BusOptions::new(node)
    }
}

/// Publishes one IMU sample per sequence number, verbatim, and returns what the subscriber
/// received (stamps) and counted as missed.
fn send(seqs: &[u64]) -> (Vec<u64>, u64) {
    let dir = tempfile::tempdir().unwrap();
    let bus = Bus::open(&options(&dir, "sub")).unwrap();
    let mut sub = bus.subscriber(&topics::IMU).unwrap();
    let pub_bus = Bus::open(&options(&dir, "pub")).unwrap();
    let mut publisher = pub_bus
        .publisher(&topics::IMU, source::id(source::BMI160, 0))
        .unwrap();
    let mut stamps = Vec::new();
    for (k, &seq) in seqs.iter().enumerate() {
        let mut s = ImuSample::default();
        s.header.stamp_ns = k as u64 + 1;
        s.header.seq = seq;
        s.header.source = source::id(source::BMI160, 0);
        publisher.publish_verbatim(s).unwrap();
        // One at a time: the subscriber's queue is not what is tested.
        while let Some(r) = sub.receive_copy().unwrap() {
            assert_eq!(r.header.seq, seq);
            stamps.push(r.header.stamp_ns);
        }
    }
    (stamps, sub.missed())
}

#[test]
fn a_publisher_at_the_last_sequence_number_then_zero_is_a_restart_not_a_panic() {
    // u64::MAX then 0: the source started again (as a replay that loops), nothing lost.
    let (stamps, missed) = send(&[u64::MAX - 1, u64::MAX, 0, 1]);
    assert_eq!(stamps, [1, 2, 3, 4], "every sample delivered, in order");
    assert_eq!(missed, 0);
}

#[test]
fn gaps_up_to_the_end_of_the_range_are_counted_and_the_count_saturates() {
    // 0 → u64::MAX: u64::MAX − 1 numbers skipped; a second such jump after a restart would
    // wrap the count: it stays at u64::MAX instead.
    let (stamps, missed) = send(&[0, u64::MAX]);
    assert_eq!(stamps, [1, 2]);
    assert_eq!(missed, u64::MAX - 1);
    let (_, missed) = send(&[0, u64::MAX, 0, u64::MAX]);
    assert_eq!(missed, u64::MAX, "saturated, not wrapped");
    // An ordinary gap is still counted exactly.
    let (_, missed) = send(&[7, 8, 12]);
    assert_eq!(missed, 3);
}
