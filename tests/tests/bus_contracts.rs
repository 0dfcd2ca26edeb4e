//! The bus's promises, checked across processes: exclusive topics, layout versions, slow
//! subscribers that never block a publisher, loss accounting, wake-ups.

use std::io::{BufRead, BufReader};
use std::process::Stdio;
use std::time::Duration;

use iceoryx2::prelude::ZeroCopySend;
use pipebot_bus::{Bus, BusError, WaitEvent, Waiter};
use pipebot_msgs::{
    BusMessage, Header, ImuSample, MotorCommand, SafetyState, Topic, source, topics,
};
use pipebot_system_tests::{TestBus, child_bus_options, child_role, reexec};
use serde::Serialize;

/// Child role: hold a publisher on both exclusive topics until stdin closes.
fn exclusive_holder() {
    let bus = Bus::open(&child_bus_options("holder").unwrap()).unwrap();
    let _m = bus
        .publisher(&topics::MOTOR_CMD, source::id(source::CONTROLLER, 0))
        .unwrap();
    let _s = bus
        .publisher(&topics::SAFETY, source::id(source::WATCHDOG, 0))
        .unwrap();
    // The test harness prints "test … " on the same line first.
    println!("READY");
    let mut line = String::new();
    let _ = std::io::stdin().read_line(&mut line);
}

#[test]
fn second_publisher_on_exclusive_topics_is_refused_across_processes() {
    if child_role().as_deref() == Some("exclusive-holder") {
        return exclusive_holder();
    }
    let bus = TestBus::new();
    let mut child = reexec(
        "second_publisher_on_exclusive_topics_is_refused_across_processes",
        "exclusive-holder",
        &bus,
    )
    .stdin(Stdio::piped())
    .stdout(Stdio::piped())
    .spawn()
    .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        assert!(
            out.read_line(&mut line).unwrap() > 0,
            "child ended before READY"
        );
        if line.trim_end().ends_with("READY") {
            break;
        }
    }

    let me = bus.open("intruder");
    let motor = me
        .publisher(&topics::MOTOR_CMD, source::id(source::TOOL, 0))
        .err();
    let safety = me
        .publisher(&topics::SAFETY, source::id(source::TOOL, 0))
        .err();
    for (name, err) in [
        (topics::MOTOR_CMD.name, motor),
        (topics::SAFETY.name, safety),
    ] {
        let err = err.unwrap_or_else(|| panic!("second publisher on {name} was accepted"));
        assert!(
            matches!(err, BusError::PublisherLimit { max: 1, .. }),
            "{err:?}"
        );
        assert!(err.to_string().contains(name), "{err}");
    }
    // Subscribing (what tools do) stays possible.
    me.subscriber(&topics::SAFETY).unwrap();
    // A non-exclusive topic admits a second publisher.
    let _a = me
        .publisher(&topics::IMU, source::id(source::BMI160, 0))
        .unwrap();
    let _b = me
        .publisher(&topics::IMU, source::id(source::SIM, 0))
        .unwrap();

    drop(child.stdin.take());
    assert!(child.wait().unwrap().success());
    // With the holder gone the topic accepts its one publisher again.
    me.publisher(&topics::MOTOR_CMD, source::id(source::CONTROLLER, 0))
        .unwrap();
}

#[test]
fn exclusivity_holds_within_one_process_too() {
    let bus = TestBus::new();
    let a = bus.open("a");
    let b = bus.open("b");
    let _p = a.publisher(&topics::SAFETY, 1).unwrap();
    assert!(matches!(
        b.publisher(&topics::SAFETY, 2),
        Err(BusError::PublisherLimit { .. })
    ));
}

/// The same layout as `ImuSample` under a newer layout version: what a tool built from
/// other schema sources would have.
#[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("pipebot.ImuSample.v2")]
struct ImuSampleV2 {
    header: Header,
    accel_m_s2: [f32; 3],
    gyro_rad_s: [f32; 3],
    temperature_c: f32,
    sensor_time: u32,
    flags: u32,
    reserved: u32,
}

impl BusMessage for ImuSampleV2 {
    const TYPE_NAME: &'static str = "pipebot.ImuSample.v2";
    const LAYOUT_VERSION: u32 = 2;
    fn header(&self) -> &Header {
        &self.header
    }
    fn header_mut(&mut self) -> &mut Header {
        &mut self.header
    }
}

#[test]
fn subscriber_with_another_layout_version_is_refused_with_a_clear_message() {
    // Same size and alignment: iceoryx2 alone would connect them.
    assert_eq!(size_of::<ImuSampleV2>(), size_of::<ImuSample>());
    let bus = TestBus::new();
    let daemon = bus.open("daemon");
    let _p = daemon.publisher(&topics::IMU, 7).unwrap();

    let tool = bus.open("tool");
    let v2: Topic<ImuSampleV2> = Topic::new(topics::IMU.name, topics::IMU.qos);
    let err = tool.subscriber(&v2).err().expect("other layout accepted");
    match &err {
        BusError::LayoutMismatch {
            topic,
            ours,
            theirs,
        } => {
            assert_eq!(topic, "pipebot/imu");
            assert_eq!(*ours, "pipebot.ImuSample.v2");
            assert_eq!(theirs, "pipebot.ImuSample.v1");
        }
        other => panic!("expected a layout mismatch, got {other:?}"),
    }
    let msg = err.to_string();
    assert!(msg.contains("different schema versions"), "{msg}");
    // The listing still reports the topic.
    let st = daemon.topic_status().unwrap();
    let imu = st.iter().find(|t| t.name == "pipebot/imu").unwrap();
    assert!(imu.compatible && imu.publishers == 1);
}

#[test]
fn subscriber_that_never_reads_does_not_block_its_publisher() {
    let bus = TestBus::new();
    let node = bus.open("pub");
    let mut publisher = node.publisher(&topics::IMU, 3).unwrap();
    let reader = bus.open("sleepy");
    let mut sleepy = reader.subscriber(&topics::IMU).unwrap();
    assert_eq!(publisher.subscriber_count(), 1);

    // Far more samples than the queue holds; every send must succeed without waiting.
    let buffer = topics::IMU.qos.buffer as u64;
    let n = 20 * buffer;
    for i in 0..n {
        let mut s = ImuSample::default();
        s.header.stamp_ns = i * 5_000_000;
        publisher.publish(s).unwrap();
    }
    assert_eq!(publisher.next_seq(), n);
    assert_eq!(publisher.send_failures(), 0);

    // The reader finds only the newest `buffer` samples.
    let mut seqs = Vec::new();
    while let Some(s) = sleepy.receive().unwrap() {
        seqs.push(s.payload().header.seq);
    }
    assert_eq!(seqs.len() as u64, buffer);
    assert_eq!(*seqs.last().unwrap(), n - 1);
    assert_eq!(seqs[0], n - buffer);
    // Overflow after the reader has seen the stream is counted as loss.
    for _ in 0..(buffer + 5) {
        publisher.publish(ImuSample::default()).unwrap();
    }
    while sleepy.receive().unwrap().is_some() {}
    assert_eq!(sleepy.missed(), 5, "gap not counted");
    assert_eq!(sleepy.received(), 2 * buffer);
}

#[test]
fn loss_is_counted_per_publisher_not_per_source_id() {
    let bus = TestBus::new();
    let reader = bus.open("reader");
    let mut sub = reader.subscriber(&topics::IMU).unwrap();
    let imu = |stamp_ns| {
        let mut s = ImuSample::default();
        s.header.stamp_ns = stamp_ns;
        s
    };
    let drain = |sub: &mut pipebot_bus::Subscriber<ImuSample>| {
        let mut n = 0;
        while sub.receive().unwrap().is_some() {
            n += 1;
        }
        n
    };
    // Two processes' publishers under one source id (two tools, or a component restarted
    // while the old one's samples are still queued): their numbers interleave, nothing lost.
    let (a, b) = (bus.open("a"), bus.open("b"));
    let mut pa = a
        .publisher(&topics::IMU, source::id(source::TOOL, 0))
        .unwrap();
    let mut pb = b
        .publisher(&topics::IMU, source::id(source::TOOL, 0))
        .unwrap();
    for i in 0..10 {
        pa.publish(imu(i)).unwrap();
        pb.publish(imu(i)).unwrap();
        pb.publish(imu(i)).unwrap();
        // Read each round, so that the two numberings interleave whatever order the
        // subscriber takes its publishers in.
        assert_eq!(drain(&mut sub), 3);
    }
    assert_eq!(sub.missed(), 0, "interleaved publishers counted as loss");
    // A real loss on one of them is still counted, and only it.
    let buffer = topics::IMU.qos.buffer as u64;
    for i in 0..buffer + 3 {
        pa.publish(imu(i)).unwrap();
    }
    assert_eq!(drain(&mut sub), buffer as usize);
    assert_eq!(sub.missed(), 3);
    drop((pa, pb));

    // More publishers than are tracked at once, one after the other (a component restarted
    // again and again): the newest one's loss is counted all the same.
    for round in 0..12 {
        let mut p = a
            .publisher(&topics::IMU, source::id(source::TOOL, 0))
            .unwrap();
        p.publish(imu(round)).unwrap();
        assert_eq!(drain(&mut sub), 1);
        if round == 11 {
            for i in 0..buffer + 4 {
                p.publish(imu(i)).unwrap();
            }
            drain(&mut sub);
        }
    }
    assert_eq!(sub.missed(), 3 + 4, "loss of a late publisher not counted");
}

#[test]
fn event_wakeup_delivers_across_nodes() {
    let bus = TestBus::new();
    let a = bus.open("a");
    let b = bus.open("b");
    let mut sub = b.subscriber_with_wakeup(&topics::MOTOR_CMD).unwrap();
    let mut p = a
        .publisher(&topics::MOTOR_CMD, source::id(source::CONTROLLER, 0))
        .unwrap();
    let cmd = MotorCommand {
        volts: [1.0, -2.0, 3.5],
        ..Default::default()
    };
    p.publish(cmd).unwrap();
    assert!(sub.wait(Duration::from_secs(5)).unwrap(), "no wake-up");
    let got = sub.receive_copy().unwrap().unwrap();
    assert_eq!(got.volts, [1.0, -2.0, 3.5]);
    assert_eq!(got.header.source, source::id(source::CONTROLLER, 0));
    assert_eq!(got.header.seq, 0);
    // Without a sample there is no wake-up (timeout).
    assert!(!sub.wait(Duration::from_millis(20)).unwrap());
}

#[test]
fn waiter_reports_which_topic_woke_it() {
    let bus = TestBus::new();
    let a = bus.open("a");
    let mut safety = a.subscriber_with_wakeup(&topics::SAFETY).unwrap();
    let imu = a.subscriber_with_wakeup(&topics::IMU).unwrap();
    let mut p = a.publisher(&topics::SAFETY, 9).unwrap();
    p.publish(SafetyState::default()).unwrap();
    let ws = Waiter::waitset().unwrap();
    let mut w = Waiter::new(&ws);
    let i_imu = w.attach(&imu).unwrap();
    let i_safety = w.attach(&safety).unwrap();
    w.tick_every(Duration::from_secs(10)).unwrap();
    let mut seen = Vec::new();
    w.wait(|e| seen.push(e)).unwrap();
    assert_eq!(seen, vec![WaitEvent::Topic(i_safety)]);
    assert_ne!(i_imu, i_safety);
    drop(w);
    safety.clear_wakeups();
    assert!(safety.receive().unwrap().is_some());
}
