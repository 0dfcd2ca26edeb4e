use super::*;
use pipebot_msgs::{CalPointCode, ProbeActionCode, QuantityCode};

/// 2026-12-24T16:39:14Z.
const NOW: u64 = 1_798_130_354;
const DAY: u64 = 86_400;
const TIMEOUT: Duration = Duration::from_secs(5);

struct Fixture {
    _dir: tempfile::TempDir,
    core: ProbeCore,
    path: PathBuf,
}

fn fixture_with(fitted: &[&str]) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("probes.toml");
    let config = ProbesConfig {
        enabled: true,
        fitted: fitted.iter().map(|s| (*s).to_owned()).collect(),
        calibration_file: path.clone(),
        calibration_max_age_days: 30,
        ..Default::default()
    };
    Fixture {
        core: ProbeCore::new(&config, TIMEOUT, 1000),
        path,
        _dir: dir,
    }
}

fn fixture() -> Fixture {
    fixture_with(&["rtd", "ph", "orp", "ec", "do"])
}

fn request(action: ProbeAction, q: QuantityCode, point: CalPoint, value: f64) -> ProbeRequest {
    ProbeRequest {
        request_id: 77,
        value,
        action: ProbeActionCode::from(action),
        quantity: q,
        point: CalPointCode::from(point),
        ..Default::default()
    }
}

fn calibrate(q: Quantity, point: CalPoint, value: f64) -> ProbeRequest {
    request(ProbeAction::Calibrate, q.into(), point, value)
}

fn list() -> ProbeRequest {
    request(ProbeAction::List, PROBE_ALL, CalPoint::Mid, 0.0)
}

fn node_reply(id: u64, accepted: bool, points: u8, message: &str) -> ProbeReply {
    ProbeReply {
        request_id: id,
        accepted: u8::from(accepted),
        calibration_points: points,
        message: FixedStr::new(message),
        ..Default::default()
    }
}

fn forwarded(step: Step) -> ProbeRequest {
    match step {
        Step::Forward(r) => r,
        Step::Answer(a) => panic!("answered instead of forwarded: {}", a.message.as_str()),
    }
}

fn answered(step: Step) -> ProbeReply {
    match step {
        Step::Answer(a) => *a,
        Step::Forward(r) => panic!("forwarded instead of answered: {r:?}"),
    }
}

fn mission(state: MissionState) -> MissionStatus {
    MissionStatus {
        state: state.into(),
        ..Default::default()
    }
}

#[test]
fn a_point_or_value_the_circuit_does_not_have_is_refused_before_the_node_hears_of_it() {
    let mut f = fixture();
    for (req, says) in [
        (
            calibrate(Quantity::Ph, CalPoint::Dry, 0.0),
            "refused: ph has no calibration point dry; its points: mid, low, high",
        ),
        (
            calibrate(Quantity::DissolvedOxygen, CalPoint::Mid, 7.0),
            "refused: do has no calibration point mid; its points: atmospheric, zero",
        ),
        (
            calibrate(Quantity::Ph, CalPoint::Mid, 15.0),
            "refused: 15 is out of range: a pH standard is 0 to 14 pH",
        ),
        (
            calibrate(Quantity::Conductivity, CalPoint::Single, 0.0),
            "refused: 0 is out of range: a conductivity standard is above 0 µS/cm",
        ),
        (
            calibrate(Quantity::Orp, CalPoint::Single, f64::NAN),
            "refused: NaN is out of range",
        ),
        (
            calibrate(Quantity::Pressure, CalPoint::Single, 1.0),
            "refused: quantity code 5 is not a probe",
        ),
        (
            request(
                ProbeAction::Calibrate,
                QuantityCode(200),
                CalPoint::Mid,
                7.0,
            ),
            "refused: quantity code 200 is not a probe",
        ),
        (
            ProbeRequest {
                action: ProbeActionCode(9),
                ..list()
            },
            "refused: unknown probe action code 9",
        ),
        (
            ProbeRequest {
                point: CalPointCode(42),
                ..calibrate(Quantity::Ph, CalPoint::Mid, 7.0)
            },
            "refused: calibration point code 42 is unknown",
        ),
    ] {
        let a = answered(f.core.request(&req, 0));
        assert_eq!(a.accepted, 0);
        assert_eq!(a.request_id, 77, "the requester's id comes back");
        assert!(
            a.message.as_str().starts_with(says),
            "{}",
            a.message.as_str()
        );
    }
    assert_eq!(f.core.stats().refused, 9);
    assert_eq!(f.core.stats().forwarded, 0);
    assert!(!f.core.busy());
}

#[test]
fn a_probe_that_is_not_fitted_is_refused_naming_the_fitted_ones() {
    let mut f = fixture_with(&["rtd", "ph"]);
    let a = answered(f.core.request(
        &calibrate(Quantity::DissolvedOxygen, CalPoint::Zero, 0.0),
        0,
    ));
    assert_eq!(
        a.message.as_str(),
        "refused: do is not fitted on this robot (probes.fitted: rtd, ph)"
    );
    let read_ec = request(
        ProbeAction::Read,
        Quantity::Conductivity.into(),
        CalPoint::Mid,
        0.0,
    );
    assert_eq!(answered(f.core.request(&read_ec, 0)).accepted, 0);
    // A list goes to the node whatever is fitted (it says which answer).
    forwarded(f.core.request(&list(), 0));
}

#[test]
fn calibrations_are_refused_while_a_mission_is_under_way_and_reads_are_not() {
    let mut f = fixture();
    let cal = calibrate(Quantity::Ph, CalPoint::Mid, 7.0);
    let clear = request(
        ProbeAction::ClearCalibration,
        Quantity::Ph.into(),
        CalPoint::Mid,
        0.0,
    );
    for state in [
        MissionState::Starting,
        MissionState::Travelling,
        MissionState::Dwelling,
        MissionState::Steering,
        MissionState::Paused,
    ] {
        f.core.mission_status(&mission(state));
        for req in [cal, clear] {
            let a = answered(f.core.request(&req, 0));
            assert_eq!(
                a.message.as_str(),
                format!(
                    "refused: a mission is under way ({}): the probes are calibrated at the \
                     launch tube, before a mission or after it has ended",
                    state.name()
                )
            );
        }
        let r = forwarded(f.core.request(&list(), 0));
        f.core
            .node_reply(&node_reply(r.request_id, true, 255, "ph ok"), NOW);
    }
    // A state this build does not know is taken as under way.
    f.core.mission_status(&MissionStatus {
        state: MissionStateCode(99),
        ..Default::default()
    });
    assert_eq!(answered(f.core.request(&cal, 0)).accepted, 0);
    for ended in [
        MissionState::Idle,
        MissionState::Completed,
        MissionState::Failed,
        MissionState::Aborted,
        MissionState::Returned,
    ] {
        f.core.mission_status(&mission(ended));
        let r = forwarded(f.core.request(&cal, 0));
        f.core
            .node_reply(&node_reply(r.request_id, true, 1, ""), NOW);
    }
}

#[test]
fn forwarded_requests_get_fresh_ids_and_one_is_with_the_node_at_a_time() {
    let mut f = fixture();
    let cal = calibrate(Quantity::Conductivity, CalPoint::High, 80_000.0);
    let cmd = forwarded(f.core.request(&cal, 10));
    assert_eq!(cmd.request_id, 1000);
    assert_eq!(cmd.value, 80_000.0);
    assert_eq!(cmd.quantity.get(), Some(Quantity::Conductivity));
    assert_eq!(cmd.point.get(), Some(CalPoint::High));
    assert!(f.core.busy());

    let busy = answered(f.core.request(&list(), 20));
    assert_eq!(busy.accepted, 0);
    assert_eq!(
        busy.message.as_str(),
        "busy: the probe service is waiting for the node's answer to `calibrate ec high \
         80000`; it takes one request at a time: try again once that one is answered"
    );
    assert_eq!(f.core.stats().busy, 1);
    // A refusal needs no node: it is given while busy.
    let bad = answered(
        f.core
            .request(&calibrate(Quantity::Ph, CalPoint::Dry, 0.0), 20),
    );
    assert!(
        bad.message.as_str().starts_with("refused: ph has no"),
        "{}",
        bad.message.as_str()
    );

    // Another id is not this request's answer.
    assert!(
        f.core
            .node_reply(&node_reply(999, true, 2, ""), NOW)
            .is_none()
    );
    assert_eq!(f.core.stats().unmatched_replies, 1);
    assert!(f.core.busy());
    let a = f
        .core
        .node_reply(&node_reply(1000, true, 2, ""), NOW)
        .unwrap();
    assert_eq!(a.request_id, 77);
    assert_eq!(a.accepted, 1);
    assert!(!f.core.busy());

    let next = forwarded(f.core.request(&list(), 30));
    assert_eq!(next.request_id, 1001);
    assert_eq!(next.quantity, PROBE_ALL);
}

#[test]
fn an_accepted_calibration_is_recorded_with_the_circuits_points_and_the_date() {
    let mut f = fixture();
    let mid = forwarded(
        f.core
            .request(&calibrate(Quantity::Ph, CalPoint::Mid, 7.0), 0),
    );
    let a = f
        .core
        .node_reply(&node_reply(mid.request_id, true, 1, ""), NOW)
        .unwrap();
    assert_eq!(a.accepted, 1);
    assert_eq!(a.calibration_points, 1);
    assert_eq!(
        a.message.as_str(),
        format!(
            "calibrated ph mid 7: the circuit reports 1 calibration point; recorded \
             2026-12-24 16:39 UTC in {}",
            f.path.display()
        )
    );
    let low = forwarded(
        f.core
            .request(&calibrate(Quantity::Ph, CalPoint::Low, 4.0), 0),
    );
    let a = f
        .core
        .node_reply(
            &node_reply(low.request_id, true, 2, "Cal,low,4.00 ok"),
            NOW + 60,
        )
        .unwrap();
    assert!(
        a.message.as_str().ends_with("(node: Cal,low,4.00 ok)"),
        "{}",
        a.message.as_str()
    );
    let record = ProbeCalibrations::load(&f.path).unwrap();
    let ph = &record.circuits["ph"];
    assert_eq!(ph.points, 2);
    assert_eq!(ph.calibrated.to_string(), "2026-12-24T16:40:14Z");
    let standards: Vec<(&str, f64)> = ph
        .standards
        .iter()
        .map(|s| (s.point.as_str(), s.value))
        .collect();
    assert_eq!(standards, [("mid", 7.0), ("low", 4.0)]);

    // The circuit not saying its points: the record claims none more than it had.
    let high = forwarded(
        f.core
            .request(&calibrate(Quantity::Ph, CalPoint::High, 10.0), 0),
    );
    let a = f
        .core
        .node_reply(&node_reply(high.request_id, true, 255, ""), NOW + 120)
        .unwrap();
    assert!(
        a.message
            .as_str()
            .contains("did not report its calibration points")
    );
    assert_eq!(
        ProbeCalibrations::load(&f.path).unwrap().circuits["ph"].points,
        2
    );

    // Cleared: gone from the record.
    let clear = request(
        ProbeAction::ClearCalibration,
        Quantity::Ph.into(),
        CalPoint::Mid,
        0.0,
    );
    let c = forwarded(f.core.request(&clear, 0));
    let a = f
        .core
        .node_reply(&node_reply(c.request_id, true, 0, ""), NOW)
        .unwrap();
    assert_eq!(a.accepted, 1);
    assert!(a.message.as_str().starts_with("cleared ph's calibration"));
    assert!(
        ProbeCalibrations::load(&f.path)
            .unwrap()
            .circuits
            .is_empty()
    );
}

#[test]
fn a_refusal_by_the_node_passes_through_and_changes_no_record() {
    let mut f = fixture();
    let r = forwarded(
        f.core
            .request(&calibrate(Quantity::Ph, CalPoint::Mid, 7.0), 0),
    );
    let a = f
        .core
        .node_reply(
            &node_reply(
                r.request_id,
                false,
                255,
                "ph: Cal,mid,7.00: syntax error (code 2)",
            ),
            NOW,
        )
        .unwrap();
    assert_eq!(a.accepted, 0);
    assert_eq!(
        a.message.as_str(),
        "ph: Cal,mid,7.00: syntax error (code 2)"
    );
    assert!(!f.path.exists());
    let r = forwarded(f.core.request(&list(), 0));
    let a = f
        .core
        .node_reply(&node_reply(r.request_id, false, 255, ""), NOW)
        .unwrap();
    assert_eq!(
        a.message.as_str(),
        "the node refused the request without a reason"
    );
}

#[test]
fn a_record_that_cannot_be_written_makes_the_reply_say_so() {
    let dir = tempfile::tempdir().unwrap();
    // The record's directory is a regular file: nothing can be written below it.
    let blocker = dir.path().join("not-a-dir");
    std::fs::write(&blocker, "x").unwrap();
    let config = ProbesConfig {
        calibration_file: blocker.join("probes.toml"),
        ..Default::default()
    };
    let mut core = ProbeCore::new(&config, TIMEOUT, 1);
    let r = forwarded(core.request(&calibrate(Quantity::Orp, CalPoint::Single, 225.0), 0));
    let a = core
        .node_reply(&node_reply(r.request_id, true, 1, ""), NOW)
        .unwrap();
    assert_eq!(a.accepted, 0, "the operator must be told: exit 1");
    assert_eq!(a.calibration_points, 1);
    let text = a.message.as_str();
    assert!(
        text.starts_with(
            "calibrated orp 225 (the circuit reports 1 calibration point), but the \
             calibration record was NOT updated, so its date is not kept: "
        ),
        "{text}"
    );
    assert!(text.contains("not-a-dir"), "{text}");
    assert_eq!(core.stats().record_failures, 1);
}

#[test]
fn a_record_that_does_not_parse_is_not_written_over() {
    let mut f = fixture();
    std::fs::write(&f.path, "[ph]\npoints = \"three\"\n").unwrap();
    let r = forwarded(
        f.core
            .request(&calibrate(Quantity::Ph, CalPoint::Mid, 7.0), 0),
    );
    let a = f
        .core
        .node_reply(&node_reply(r.request_id, true, 1, ""), NOW)
        .unwrap();
    assert_eq!(a.accepted, 0);
    assert!(
        a.message.as_str().contains("NOT updated"),
        "{}",
        a.message.as_str()
    );
    assert!(
        a.message.as_str().contains("line 2"),
        "{}",
        a.message.as_str()
    );
    assert_eq!(
        std::fs::read_to_string(&f.path).unwrap(),
        "[ph]\npoints = \"three\"\n"
    );
}

#[test]
fn a_list_shows_each_circuits_date_and_age_from_the_record() {
    let mut f = fixture();
    let mut record = ProbeCalibrations::default();
    record.record("ph", "mid", 7.0, 1, NOW - 4 * DAY - 3600);
    record.record("ph", "low", 4.0, 2, NOW - 4 * DAY - 1800);
    record.record("ph", "high", 10.0, 3, NOW - 4 * DAY);
    record.record("ec", "dry", 0.0, 0, NOW - DAY);
    record.record("do", "atmospheric", 0.0, 1, NOW - 45 * DAY);
    record.record("orp", "single", 225.0, 1, NOW - 60);
    record.save(&f.path).unwrap();
    let node = "rtd: EZO-RTD 2.02, 1 point\nph: EZO-pH 2.16, 3 points\norp: EZO-ORP 2.10, 1 point\n\
                ec: EZO-EC 2.12, 0 points\ndo: EZO-DO 2.17, 1 point\npressure: 312.4 kPa";
    let r = forwarded(f.core.request(&list(), 0));
    let a = f
        .core
        .node_reply(&node_reply(r.request_id, true, 255, node), NOW)
        .unwrap();
    let shown: Vec<&str> = a.message.as_str().lines().collect();
    assert_eq!(
        shown,
        [
            "rtd: EZO-RTD 2.02, 1 point, no calibration on record",
            "ph: EZO-pH 2.16, 3 points, calibrated 2026-12-20 16:39 UTC, 4 days ago",
            "orp: EZO-ORP 2.10, 1 point, calibrated 2026-12-24 16:38 UTC, today",
            "ec: EZO-EC 2.12, 0 points, last step 2026-12-23 16:39 UTC, no points",
            "do: EZO-DO 2.17, 1 point, calibrated 2026-11-09 16:39 UTC, 45 days ago, STALE",
            "pressure: 312.4 kPa",
        ]
    );
}

#[test]
fn a_list_too_long_for_a_reply_is_shortened_then_cut_visibly() {
    let mut record = ProbeCalibrations::default();
    for k in ["rtd", "ph", "orp", "ec", "do"] {
        record.record(k, "single", 1.0, 1, NOW - 2 * DAY);
    }
    // Lines of 165 bytes: the full dates do not fit 1000 bytes, the short ones do.
    let line = |k: &str| format!("{k}: {}", "x".repeat(163 - k.len()));
    let node: Vec<String> = ["rtd", "ph", "orp", "ec", "do"]
        .iter()
        .map(|k| line(k))
        .collect();
    let text = merge_dates(&node.join("\n"), Ok(&record), NOW, 30);
    assert!(text.len() <= MESSAGE_CAPACITY, "{}", text.len());
    assert!(
        text.lines().all(|l| l.ends_with(", cal. 2026-12-22, 2 d")),
        "{text}"
    );
    // Lines of 200: even the short form does not fit; the cut says so.
    let long: Vec<String> = (0..5).map(|_| format!("ph: {}", "y".repeat(196))).collect();
    let text = merge_dates(&long.join("\n"), Ok(&record), NOW, 30);
    assert!(text.len() <= MESSAGE_CAPACITY);
    assert!(text.ends_with(" [cut: reply full]"), "{text}");
    // An unreadable record: the node's list, and why no dates.
    let text = merge_dates(
        "ph: 3 points",
        Err("probes.toml: line 2: bad".into()),
        NOW,
        30,
    );
    assert_eq!(
        text,
        "ph: 3 points\ncalibration record unreadable, no dates shown: probes.toml: line 2: bad"
    );
}

#[test]
fn a_read_of_one_probe_keeps_its_line_of_a_node_that_read_them_all() {
    let mut f = fixture();
    let read_ph = request(ProbeAction::Read, Quantity::Ph.into(), CalPoint::Mid, 0.0);
    let r = forwarded(f.core.request(&read_ph, 0));
    assert_eq!(r.quantity.get(), Some(Quantity::Ph));
    let a = f
        .core
        .node_reply(
            &node_reply(
                r.request_id,
                true,
                255,
                "rtd 12.41 °C\nph 7.412 pH\nec 451 µS/cm",
            ),
            NOW,
        )
        .unwrap();
    assert_eq!(a.message.as_str(), "ph 7.412 pH");
    let all = request(ProbeAction::Read, PROBE_ALL, CalPoint::Mid, 0.0);
    let r = forwarded(f.core.request(&all, 0));
    assert_eq!(r.quantity, PROBE_ALL);
    let a = f
        .core
        .node_reply(
            &node_reply(r.request_id, true, 255, "rtd 12.41 °C\nph 7.412 pH"),
            NOW,
        )
        .unwrap();
    assert_eq!(a.message.as_str(), "rtd 12.41 °C\nph 7.412 pH");
}

#[test]
fn no_answer_in_time_is_answered_and_a_late_calibration_still_reaches_the_record() {
    let mut f = fixture();
    let t0 = 1_000_000_000;
    let r = forwarded(f.core.request(
        &calibrate(Quantity::DissolvedOxygen, CalPoint::Zero, 0.0),
        t0,
    ));
    let deadline = t0 + TIMEOUT.as_nanos() as u64;
    assert!(f.core.expire(deadline - 1).is_none());
    assert!(f.core.busy());
    let a = f.core.expire(deadline).unwrap();
    assert_eq!(a.accepted, 0);
    assert_eq!(a.request_id, 77);
    assert_eq!(
        a.message.as_str(),
        "no answer from the node within 5.0 s: is the mcu component running with probes \
         enabled, and the MCU link up? The circuit may still have been changed: `pipebot \
         probe list` shows its points"
    );
    assert!(!f.core.busy());
    assert!(f.core.expire(deadline + 1).is_none(), "answered once");
    assert_eq!(f.core.stats().timeouts, 1);

    // The node did calibrate after all: no second answer, but the record knows.
    assert!(
        f.core
            .node_reply(&node_reply(r.request_id, true, 2, ""), NOW)
            .is_none()
    );
    assert_eq!(f.core.stats().late_replies, 1);
    assert_eq!(
        ProbeCalibrations::load(&f.path).unwrap().circuits["do"].points,
        2
    );
    // Only once.
    assert!(
        f.core
            .node_reply(&node_reply(r.request_id, true, 2, ""), NOW)
            .is_none()
    );
    assert_eq!(f.core.stats().unmatched_replies, 1);

    // A list that times out says nothing about calibrations.
    let _ = forwarded(f.core.request(&list(), t0));
    let a = f.core.expire(deadline).unwrap();
    assert!(
        !a.message.as_str().contains("changed"),
        "{}",
        a.message.as_str()
    );
}
