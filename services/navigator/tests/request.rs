//! `check_request`: every field of a mission request from the bus checked before anything is
//! done with it; each refusal names the field and the cause, in one line that fits the reply.

use pipebot_msgs::{FixedStr, MissionAction, MissionActionCode, MissionReply, MissionRequest};
use pipebot_navigator::{CheckedRequest, MAX_REQUEST_SPEED_M_S, check_request};

fn request(action: MissionAction, path: &str) -> MissionRequest {
    MissionRequest {
        action: action.into(),
        route_path: FixedStr::new(path),
        ..Default::default()
    }
}

/// A start whose path field holds exactly `bytes` (NUL-padded), as a foreign writer may send.
fn start_with_raw_path(bytes: &[u8]) -> MissionRequest {
    let mut raw = [0u8; 240];
    raw[..bytes.len()].copy_from_slice(bytes);
    MissionRequest {
        action: MissionAction::Start.into(),
        route_path: FixedStr::from_bytes(raw),
        ..Default::default()
    }
}

/// The refusal's one line, checked to fit the reply's message.
#[track_caller]
fn refusal(req: &MissionRequest) -> String {
    let e = check_request(req).expect_err("accepted");
    let line = e.to_string();
    assert!(!line.contains('\n'), "{line}");
    let capacity = core::mem::size_of_val(&MissionReply::default().message);
    assert!(line.len() <= capacity, "{} bytes: {line}", line.len());
    assert!(line.starts_with(&format!("{}: ", e.field())), "{line}");
    line
}

#[test]
fn well_formed_requests_pass() {
    assert_eq!(
        check_request(&request(MissionAction::Status, "")),
        Ok(CheckedRequest::Status)
    );
    for (action, checked) in [
        (MissionAction::Pause, CheckedRequest::Pause),
        (MissionAction::Resume, CheckedRequest::Resume),
        (MissionAction::Abort, CheckedRequest::Abort),
    ] {
        assert_eq!(check_request(&request(action, "")), Ok(checked));
    }
    let mut start = request(MissionAction::Start, "/srv/routes/lab.toml");
    assert_eq!(
        check_request(&start),
        Ok(CheckedRequest::Start {
            route_path: "/srv/routes/lab.toml",
            speed_m_s: 0.0
        })
    );
    start.speed_m_s = MAX_REQUEST_SPEED_M_S;
    assert!(check_request(&start).is_ok());
    // A path that fills the field to its last byte (the client refuses longer ones).
    let long = format!("/{}", "r".repeat(239));
    assert_eq!(long.len(), 240);
    let start = request(MissionAction::Start, &long);
    assert_eq!(
        check_request(&start),
        Ok(CheckedRequest::Start {
            route_path: long.as_str(),
            speed_m_s: 0.0
        })
    );
}

#[test]
fn an_unknown_action_is_refused_naming_the_field() {
    let mut req = request(MissionAction::Status, "");
    req.action = MissionActionCode(9);
    assert_eq!(
        refusal(&req),
        "action: unknown code 9, expected 0 status, 1 start, 2 pause, 3 resume or 4 abort"
    );
    req.action = MissionActionCode(255);
    assert!(refusal(&req).starts_with("action: unknown code 255,"));
}

#[test]
fn a_speed_that_is_not_finite_or_out_of_range_is_refused() {
    for (speed, shown) in [
        (f64::NAN, "NaN"),
        (f64::INFINITY, "inf"),
        (f64::NEG_INFINITY, "-inf"),
        (1e308, "1e308"),
        (-0.1, "-0.1"),
        (3.0001, "3.0001"),
    ] {
        let mut req = request(MissionAction::Start, "/srv/routes/lab.toml");
        req.speed_m_s = speed;
        assert_eq!(
            refusal(&req),
            format!(
                "speed_m_s: {shown} m/s out of range, expected 0 (the configured speed) or \
                 0 < speed_m_s <= 3"
            )
        );
    }
}

#[test]
fn fields_an_action_does_not_take_must_be_empty() {
    let mut pause = request(MissionAction::Pause, "/srv/routes/lab.toml");
    assert_eq!(
        refusal(&pause),
        "route_path: given for Pause, which takes none (expected empty)"
    );
    pause.route_path = FixedStr::EMPTY;
    pause.speed_m_s = 0.5;
    assert_eq!(
        refusal(&pause),
        "speed_m_s: 0.5 m/s given for Pause, which takes none (expected 0)"
    );
    let mut status = request(MissionAction::Status, "");
    status.reserved[3] = 0x5a;
    assert_eq!(refusal(&status), "reserved: byte 3 is 0x5a, expected zero");
    let mut status = request(MissionAction::Status, "");
    status.header.reserved = 7;
    assert_eq!(refusal(&status), "header.reserved: 7, expected zero");
}

#[test]
fn a_start_path_must_be_an_absolute_utf8_path_without_nul_or_control_characters() {
    assert_eq!(
        refusal(&request(MissionAction::Start, "")),
        "route_path: empty, expected the route map's absolute path"
    );
    assert_eq!(
        refusal(&request(MissionAction::Start, "routes/lab.toml")),
        "route_path: \"routes/lab.toml\" is not absolute, expected a path from /"
    );
    // A long relative path is shown cut, the line still fits the reply.
    let long = "r/".repeat(100);
    assert!(refusal(&request(MissionAction::Start, &long)).contains("…\" is not absolute"));
    assert_eq!(
        refusal(&start_with_raw_path(b"/srv/\xffroute.toml")),
        "route_path: not UTF-8 (byte 0xff at offset 5)"
    );
    assert_eq!(
        refusal(&start_with_raw_path(b"/srv/a.toml\0/b.toml")),
        "route_path: NUL at offset 11 inside the path (text follows it)"
    );
    assert_eq!(
        refusal(&start_with_raw_path(b"/srv/a\nb.toml")),
        "route_path: control character 0x0a at offset 6"
    );
}

#[test]
fn every_single_byte_corruption_of_a_request_is_answered_without_panic() {
    // Each byte of a valid start set to each of a few values: checked, never a panic, and a
    // refusal always names a field of the message.
    let good = request(MissionAction::Start, "/srv/routes/lab.toml");
    let fields = [
        "action",
        "speed_m_s",
        "reserved",
        "header.reserved",
        "route_path",
    ];
    for offset in 0..8 {
        for value in [0x00u8, 0x01, 0x2f, 0x7f, 0x80, 0xff] {
            let mut req = good;
            req.speed_m_s = f64::from_bits(u64::from(value) << (offset * 8));
            if let Err(e) = check_request(&req) {
                assert!(fields.contains(&e.field()), "{e}");
            }
        }
    }
    for offset in 0..240 {
        for value in [0x00, 0x01, 0x0a, 0x2f, 0x7f, 0x80, 0xc3, 0xff] {
            let mut raw = *good.route_path.as_bytes();
            raw[offset] = value;
            let mut req = good;
            req.route_path = FixedStr::from_bytes(raw);
            match check_request(&req) {
                Ok(CheckedRequest::Start { route_path, .. }) => {
                    assert!(route_path.starts_with('/'));
                    assert!(!route_path.contains('\0'));
                    assert!(!route_path.chars().any(char::is_control));
                }
                Ok(other) => panic!("{other:?}"),
                Err(e) => assert_eq!(e.field(), "route_path", "{e}"),
            }
        }
    }
}
