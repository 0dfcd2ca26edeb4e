//! Checks `schemas/PROTOCOL.md` against the codec: its message-type table, its constants table
//! and its test vectors (fields, raw bytes and wire bytes of each).
//!
//! The spec marks a vector block with a line ``Test vector `NAME` KIND:`` (KIND is `fields`,
//! `raw` or `wire`) followed by a fenced block (```` ```text ```` for fields, ```` ```hex ````
//! for bytes). The vectors were generated once from the codec (`cargo test -p pipebot-wire
//! --test spec_vectors -- --ignored --nocapture` prints them) and are frozen in the spec.

mod common;

use std::collections::BTreeMap;
use std::fmt::Write as _;

use pipebot_wire::*;

const SPEC: &str = include_str!("../../PROTOCOL.md");

/// The frames behind the spec's vectors, by name.
fn vectors() -> Vec<(&'static str, Frame)> {
    vec![
        (
            "hello",
            Frame::new(
                0,
                1_523_000,
                Hello {
                    protocol_version: PROTOCOL_VERSION,
                    firmware_id: *b"pbm-1.0\0",
                    boot_count: 42,
                    capabilities: Capabilities::CURRENT_SENSE | Capabilities::PERSISTENT_BOOT_COUNT,
                    reset_cause: ResetCause::EXTERNAL,
                },
            ),
        ),
        ("hello_request", Frame::new(0, 0, HelloRequest)),
        (
            "motor_set",
            Frame::new(
                513,
                0,
                MotorSet {
                    motors: [
                        MotorCommand {
                            mode: MotorMode::Drive,
                            duty: 16_000,
                        },
                        MotorCommand {
                            mode: MotorMode::Drive,
                            duty: -16_000,
                        },
                        MotorCommand::BRAKE,
                    ],
                },
            ),
        ),
        (
            "imu_burst",
            Frame::new(
                1000,
                12_345_678,
                ImuBurst {
                    index: 200,
                    missed: 1,
                    data: [
                        0x12, 0x00, 0xF0, 0xFF, 0x03, 0x00, 0x10, 0x00, 0x20, 0x00, 0x00, 0x40,
                        0x9A, 0x3C, 0x01, 0xC0,
                    ],
                },
            ),
        ),
        (
            "heartbeat_reply",
            Frame::new(
                77,
                5_000_180,
                HeartbeatReply {
                    id: 7,
                    host_time_us: 1_234_567_890_123,
                    mcu_rx_time_us: 5_000_100,
                    mcu_tx_time_us: 5_000_180,
                },
            ),
        ),
        (
            "status",
            Frame::new(
                12,
                3_000_000_000,
                Status {
                    battery_mv: 11_870,
                    motor_current_ma: None,
                    faults: Faults::MOTOR_TIMEOUT,
                    rx_frame_errors: 2,
                    tx_frames_dropped: 5,
                },
            ),
        ),
        // Version 3: the EZO pH reading "R" and its reply, and a pressure sample.
        (
            "i2c_raw_write",
            Frame::new(40, 0, I2cRawWrite::new(5, 0x63, b"R").unwrap()),
        ),
        (
            "i2c_raw_read",
            Frame::new(
                41,
                0,
                I2cRawRead {
                    tag: 6,
                    addr: 0x63,
                    count: 7,
                },
            ),
        ),
        (
            "i2c_raw_result",
            Frame::new(
                300,
                2_000_000,
                I2cRawResult::read_ok(6, b"\x017.000\0").unwrap(),
            ),
        ),
        (
            "analog_configure",
            Frame::new(
                42,
                0,
                AnalogConfigure {
                    channel: 1,
                    period_ms: 100,
                },
            ),
        ),
        (
            "analog_sample",
            Frame::new(
                301,
                2_100_000,
                AnalogSample {
                    channel: 1,
                    index: 21,
                    counts: 405,
                    sample_time_us: 2_100_000,
                },
            ),
        ),
    ]
}

fn hex(bytes: &[u8]) -> String {
    bytes
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// The field listing of a frame, one `name = value` per line, as the spec shows it.
fn fields(f: &Frame) -> String {
    let mut s = String::new();
    let mut line = |name: &str, value: String| writeln!(s, "{name} = {value}").unwrap();
    line("version", f.version.to_string());
    line(
        "type",
        format!("0x{:02x} ({})", f.msg_type().code(), f.msg_type().name()),
    );
    line("seq", f.seq.to_string());
    line("time_us", f.time_us.to_string());
    let b = |bytes: &[u8]| format!("[{}]", hex(bytes));
    match f.msg {
        Message::Hello(m) => {
            line("protocol_version", m.protocol_version.to_string());
            line("firmware_id", b(&m.firmware_id));
            line("boot_count", m.boot_count.to_string());
            line("capabilities", format!("0x{:04x}", m.capabilities.0));
            line("reset_cause", format!("0x{:02x}", m.reset_cause.0));
        }
        Message::HeartbeatReply(m) => {
            line("id", m.id.to_string());
            line("host_time_us", m.host_time_us.to_string());
            line("mcu_rx_time_us", m.mcu_rx_time_us.to_string());
            line("mcu_tx_time_us", m.mcu_tx_time_us.to_string());
        }
        Message::Status(m) => {
            line("battery_mv", m.battery_mv.to_string());
            let (flags, cur) = match m.motor_current_ma {
                Some(c) => (Status::FLAG_CURRENT_VALID, c),
                None => (0, [0; 3]),
            };
            line("status_flags", format!("0x{flags:02x}"));
            for (i, c) in cur.iter().enumerate() {
                line(&format!("motor_current_ma[{i}]"), c.to_string());
            }
            line("faults", format!("0x{:04x}", m.faults.0));
            line("rx_frame_errors", m.rx_frame_errors.to_string());
            line("tx_frames_dropped", m.tx_frames_dropped.to_string());
        }
        Message::ImuBurst(m) => {
            line("index", m.index.to_string());
            line("missed", m.missed.to_string());
            line("data", b(&m.data));
        }
        Message::MotorSet(m) => {
            for (i, c) in m.motors.iter().enumerate() {
                line(
                    &format!("motor[{i}].mode"),
                    format!("{} ({:?})", c.mode.code(), c.mode),
                );
                line(&format!("motor[{i}].duty"), c.duty.to_string());
            }
        }
        Message::I2cRawWrite(m) => {
            line("tag", m.tag.to_string());
            line("addr", format!("0x{:02x}", m.addr));
            line("len", m.len.to_string());
            line("data", b(&m.data));
        }
        Message::I2cRawRead(m) => {
            line("tag", m.tag.to_string());
            line("addr", format!("0x{:02x}", m.addr));
            line("count", m.count.to_string());
        }
        Message::I2cRawResult(m) => {
            line("tag", m.tag.to_string());
            line("op", format!("{} ({:?})", m.op.code(), m.op));
            line("status", format!("{} ({:?})", m.status.code(), m.status));
            line("len", m.len.to_string());
            line("data", b(&m.data));
        }
        Message::AnalogConfigure(m) => {
            line("channel", m.channel.to_string());
            line("period_ms", m.period_ms.to_string());
        }
        Message::AnalogSample(m) => {
            line("channel", m.channel.to_string());
            line("index", m.index.to_string());
            line("counts", m.counts.to_string());
            line("sample_time_us", m.sample_time_us.to_string());
        }
        Message::HelloRequest(_) | Message::ImuStreamStop(_) => {}
        other => panic!("no field listing for {other:?}; add one to use it as a vector"),
    }
    s
}

fn parse_hex(block: &str) -> Vec<u8> {
    block
        .split_whitespace()
        .map(|t| u8::from_str_radix(t, 16).unwrap_or_else(|_| panic!("bad hex byte {t:?}")))
        .collect()
}

/// `(name, kind) -> block content` for every vector block in the spec.
fn spec_blocks() -> BTreeMap<(String, String), String> {
    let mut blocks = BTreeMap::new();
    let mut lines = SPEC.lines();
    while let Some(line) = lines.next() {
        let Some(rest) = line.trim().strip_prefix("Test vector `") else {
            continue;
        };
        let (name, kind) = rest
            .strip_suffix(':')
            .and_then(|r| r.split_once("` "))
            .unwrap_or_else(|| panic!("malformed vector marker {line:?}"));
        let fence = lines.next().unwrap_or_default().trim();
        let want = if kind == "fields" {
            "```text"
        } else {
            "```hex"
        };
        assert_eq!(fence, want, "block after {line:?}");
        let mut content = String::new();
        for l in lines.by_ref() {
            if l.trim() == "```" {
                break;
            }
            content.push_str(l.trim());
            content.push('\n');
        }
        let key = (name.to_string(), kind.to_string());
        assert!(
            blocks.insert(key, content).is_none(),
            "duplicate vector block {line:?}"
        );
    }
    blocks
}

#[test]
fn spec_vectors_match_the_codec() {
    let blocks = spec_blocks();
    let vectors = vectors();
    assert!(vectors.len() >= 4);
    let expected_keys: Vec<(String, String)> = vectors
        .iter()
        .flat_map(|(n, _)| ["fields", "raw", "wire"].map(|k| (n.to_string(), k.to_string())))
        .collect();
    for key in blocks.keys() {
        assert!(
            expected_keys.contains(key),
            "spec has unknown vector block {key:?}"
        );
    }
    for (name, frame) in &vectors {
        let get = |kind: &str| {
            blocks
                .get(&(name.to_string(), kind.to_string()))
                .unwrap_or_else(|| panic!("spec lacks the {kind} block of vector `{name}`"))
        };
        // Encode gives exactly the spec's bytes.
        let wire = encode_to_buf(frame).unwrap();
        assert_eq!(
            wire.as_bytes(),
            parse_hex(get("wire")),
            "wire bytes of `{name}`"
        );
        let mut raw = [0u8; MAX_RAW_FRAME_LEN];
        let n = encode_raw(frame, &mut raw).unwrap();
        let spec_raw = parse_hex(get("raw"));
        assert_eq!(&raw[..n], spec_raw, "raw bytes of `{name}`");
        // Decoding the spec's bytes gives back the frame, whose fields are the spec's.
        let mut decoder = Decoder::new();
        let results = common::decode_all(&mut decoder, &parse_hex(get("wire")));
        assert_eq!(results, vec![Ok(*frame)], "decoding `{name}`");
        assert_eq!(decode_raw(&spec_raw), Ok(*frame));
        assert_eq!(&fields(frame), get("fields"), "fields of `{name}`");
    }
}

/// Rows of the table that follows `marker` (after its header and separator lines).
fn table_after(marker: &str) -> Vec<Vec<String>> {
    let start = SPEC
        .find(marker)
        .unwrap_or_else(|| panic!("spec lacks {marker}"));
    SPEC[start..]
        .lines()
        .skip(3)
        .take_while(|l| l.starts_with('|'))
        .map(|l| {
            l.trim_matches('|')
                .split('|')
                .map(|c| c.trim().trim_matches('`').to_string())
                .collect()
        })
        .collect()
}

#[test]
fn spec_message_type_table_matches_the_codec() {
    let rows = table_after("<!-- table:message-types -->");
    assert_eq!(
        rows.len(),
        MessageType::ALL.len(),
        "one row per message type"
    );
    for (row, ty) in rows.iter().zip(MessageType::ALL) {
        let dir = match ty.direction() {
            Direction::McuToHost => "MCU → host",
            Direction::HostToMcu => "host → MCU",
        };
        let want = [
            format!("0x{:02X}", ty.code()),
            ty.name().to_string(),
            dir.to_string(),
            ty.payload_len().to_string(),
            ty.wire_len().to_string(),
        ];
        assert_eq!(&row[..5], &want[..], "row for {ty:?}");
    }
}

#[test]
fn spec_constants_table_matches_the_codec() {
    let rows = table_after("<!-- table:constants -->");
    let want: Vec<(&str, u64)> = vec![
        ("PROTOCOL_VERSION", PROTOCOL_VERSION.into()),
        ("DEFAULT_BAUD", DEFAULT_BAUD.into()),
        ("HEADER_LEN", HEADER_LEN as u64),
        ("CRC_LEN", CRC_LEN as u64),
        ("MAX_PAYLOAD_LEN", MAX_PAYLOAD_LEN as u64),
        ("MAX_RAW_FRAME_LEN", MAX_RAW_FRAME_LEN as u64),
        ("MAX_ENCODED_LEN", MAX_ENCODED_LEN as u64),
        ("MAX_FRAME_LEN", MAX_FRAME_LEN as u64),
        ("FRAME_OVERHEAD", FRAME_OVERHEAD as u64),
        ("MOTOR_TIMEOUT_MS", MOTOR_TIMEOUT_MS.into()),
        ("BMI160_BURST_START", BMI160_BURST_START.into()),
        ("BMI160_BURST_LEN", BMI160_BURST_LEN as u64),
        ("I2C_MAX_LEN", I2C_MAX_LEN as u64),
        ("I2C_RAW_MAX_LEN", I2C_RAW_MAX_LEN as u64),
        ("ADC_MAX_COUNTS", ADC_MAX_COUNTS.into()),
        ("ANALOG_MAX_CHANNEL", ANALOG_MAX_CHANNEL.into()),
        ("ANALOG_MIN_PERIOD_MS", ANALOG_MIN_PERIOD_MS.into()),
        ("SONAR_MIN_PERIOD_MS", SONAR_MIN_PERIOD_MS.into()),
        (
            "SONAR_DEFAULT_ECHO_TIMEOUT_US",
            SONAR_DEFAULT_ECHO_TIMEOUT_US.into(),
        ),
    ];
    let got: Vec<(String, u64)> = rows
        .iter()
        .map(|r| {
            let v = r[1].replace(['_', ' '], "");
            let n = match v.strip_prefix("0x") {
                Some(h) => u64::from_str_radix(h, 16),
                None => v.parse(),
            }
            .unwrap_or_else(|_| panic!("bad value in {r:?}"));
            (r[0].clone(), n)
        })
        .collect();
    let want: Vec<(String, u64)> = want.into_iter().map(|(n, v)| (n.to_string(), v)).collect();
    assert_eq!(got, want);
}

/// Prints the vector blocks for the spec (run with `--ignored --nocapture`).
#[test]
#[ignore = "generator: prints the spec's vector blocks"]
fn print_vectors() {
    for (name, frame) in vectors() {
        let mut raw = [0u8; MAX_RAW_FRAME_LEN];
        let n = encode_raw(&frame, &mut raw).unwrap();
        let wire = encode_to_buf(&frame).unwrap();
        println!(
            "Test vector `{name}` fields:\n```text\n{}```\n",
            fields(&frame)
        );
        println!(
            "Test vector `{name}` raw:\n```hex\n{}\n```\n",
            hex(&raw[..n])
        );
        println!(
            "Test vector `{name}` wire:\n```hex\n{}\n```\n",
            hex(wire.as_bytes())
        );
    }
}
