//! Round trips: every message variant with arbitrary field values through encode → Decoder.

mod common;

use common::*;
use pipebot_wire::*;
use proptest::prelude::*;

/// Encodes `frame`, checks the wire form, decodes it and checks it comes back unchanged.
fn check_round_trip(frame: &Frame) -> Result<(), TestCaseError> {
    let buf = encode_to_buf(frame).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let bytes = buf.as_bytes();
    let ty = frame.msg_type();
    prop_assert_eq!(bytes.len(), ty.wire_len());
    prop_assert!(bytes.len() <= MAX_FRAME_LEN);
    prop_assert_eq!(bytes[0], 0);
    prop_assert_eq!(bytes[bytes.len() - 1], 0);
    prop_assert!(!bytes[1..bytes.len() - 1].contains(&0));

    // The raw frame matches an independent COBS decoder's view of the wire bytes.
    let mut raw = [0u8; MAX_RAW_FRAME_LEN];
    let raw_len = encode_raw(frame, &mut raw).unwrap();
    prop_assert_eq!(raw_len, ty.raw_len());
    let mut reference = [0u8; 64];
    let report = cobs::decode(&bytes[1..bytes.len() - 1], &mut reference).unwrap();
    prop_assert_eq!(&reference[..report.frame_size()], &raw[..raw_len]);
    prop_assert_eq!(raw[1], ty.code());

    // `encode` into a caller's buffer writes the same bytes.
    let mut out = [0xAAu8; MAX_FRAME_LEN + 5];
    let n = encode(frame, &mut out).unwrap();
    prop_assert_eq!(&out[..n], bytes);

    let mut decoder = Decoder::new();
    let results = decode_all(&mut decoder, bytes);
    prop_assert_eq!(results, vec![Ok(*frame)]);
    prop_assert_eq!(decoder.stats().frames, 1);
    prop_assert_eq!(decoder.stats().rejected(), 0);
    prop_assert_eq!(decoder.stats().bytes, bytes.len() as u64);
    prop_assert!(!decoder.in_frame());
    prop_assert_eq!(decode_raw(&raw[..raw_len]), Ok(*frame));
    Ok(())
}

macro_rules! round_trip_tests {
    ($($name:ident: $strategy:expr;)*) => {
        proptest! {
            $(
                #[test]
                fn $name(frame in arb_frame_of($strategy.prop_map(Message::from))) {
                    check_round_trip(&frame)?;
                }
            )*
        }
    };
}

round_trip_tests! {
    round_trip_hello: arb_hello();
    round_trip_heartbeat_reply: arb_heartbeat_reply();
    round_trip_status: arb_status();
    round_trip_nack: arb_nack();
    round_trip_i2c_read_reply: arb_i2c_read_reply();
    round_trip_i2c_write_reply: arb_i2c_write_reply();
    round_trip_imu_burst: arb_imu_burst();
    round_trip_sonar_echo: arb_sonar_echo();
    round_trip_encoder_counts: arb_encoder_counts();
    round_trip_hello_request: arb_hello_request();
    round_trip_heartbeat: arb_heartbeat();
    round_trip_i2c_write: arb_i2c_write();
    round_trip_i2c_read: arb_i2c_read();
    round_trip_imu_stream_start: arb_imu_stream_start();
    round_trip_imu_stream_stop: arb_imu_stream_stop();
    round_trip_sonar_configure: arb_sonar_configure();
    round_trip_encoder_configure: arb_encoder_configure();
    round_trip_status_configure: arb_status_configure();
    round_trip_motor_set: arb_motor_set();
}

proptest! {
    /// A stream of frames cut into arbitrary chunks decodes to the same frames.
    #[test]
    fn stream_in_arbitrary_chunks(
        frames in proptest::collection::vec(arb_frame(), 1..20),
        cuts in proptest::collection::vec(any::<prop::sample::Index>(), 0..30),
    ) {
        let stream: Vec<u8> = frames.iter().flat_map(wire).collect();
        let mut cut_at: Vec<usize> = cuts.iter().map(|i| i.index(stream.len() + 1)).collect();
        cut_at.push(0);
        cut_at.push(stream.len());
        cut_at.sort_unstable();
        let mut decoder = Decoder::new();
        let mut got = Vec::new();
        for w in cut_at.windows(2) {
            got.extend(decode_all(&mut decoder, &stream[w[0]..w[1]]));
        }
        prop_assert_eq!(got, frames.iter().map(|f| Ok(*f)).collect::<Vec<_>>());
    }

    /// The crate's COBS agrees with the `cobs` crate byte for byte (frame-sized inputs).
    #[test]
    fn cobs_matches_reference(frame in arb_frame()) {
        let mut raw = [0u8; MAX_RAW_FRAME_LEN];
        let n = encode_raw(&frame, &mut raw).unwrap();
        prop_assert_eq!(wire(&frame), delimit(&raw[..n]));
    }
}

#[test]
fn every_type_has_a_representative_and_round_trips() {
    let frames = representative_frames();
    for ty in MessageType::ALL {
        assert!(
            frames.iter().any(|f| f.msg_type() == *ty),
            "no representative frame for {ty:?}"
        );
    }
    for f in &frames {
        check_round_trip(f).unwrap();
    }
}

#[test]
fn frame_sizes() {
    let sizes: Vec<(MessageType, usize)> = MessageType::ALL
        .iter()
        .map(|t| (*t, t.payload_len()))
        .collect();
    assert_eq!(
        sizes,
        vec![
            (MessageType::Hello, 16),
            (MessageType::HeartbeatReply, 20),
            (MessageType::Status, 19),
            (MessageType::Nack, 5),
            (MessageType::I2cReadReply, 19),
            (MessageType::I2cWriteReply, 2),
            (MessageType::ImuBurst, 20),
            (MessageType::SonarEcho, 9),
            (MessageType::EncoderCounts, 24),
            (MessageType::I2cRawResult, 36),
            (MessageType::AnalogSample, 9),
            (MessageType::HelloRequest, 0),
            (MessageType::Heartbeat, 12),
            (MessageType::I2cWrite, 20),
            (MessageType::I2cRead, 4),
            (MessageType::ImuStreamStart, 7),
            (MessageType::ImuStreamStop, 0),
            (MessageType::SonarConfigure, 7),
            (MessageType::EncoderConfigure, 2),
            (MessageType::StatusConfigure, 2),
            (MessageType::MotorSet, 9),
            (MessageType::I2cRawWrite, 35),
            (MessageType::I2cRawRead, 3),
            (MessageType::AnalogConfigure, 3),
        ]
    );
    // Version 3: the raw I2C result (32 data bytes) is the longest frame (version 2: 39).
    assert_eq!(MAX_FRAME_LEN, 51);
    assert_eq!(MessageType::I2cRawResult.wire_len(), MAX_FRAME_LEN);
    assert_eq!(MessageType::HelloRequest.wire_len(), 15);
}

#[test]
fn encode_rejects_small_buffer_and_invalid_fields() {
    let f = Frame::new(
        1,
        2,
        MotorSet {
            motors: [MotorCommand::BRAKE; 3],
        },
    );
    let mut small = [0u8; 23];
    assert_eq!(
        encode(&f, &mut small),
        Err(EncodeError::BufferTooSmall {
            needed: 24,
            available: 23
        })
    );
    let mut bad = I2cWrite::new(1, 0x68, 0x40, &[1]).unwrap();
    bad.len = 17;
    let mut buf = [0u8; MAX_FRAME_LEN];
    assert_eq!(
        encode(&Frame::new(0, 0, bad), &mut buf),
        Err(EncodeError::InvalidField {
            msg_type: MessageType::I2cWrite,
            field: "len"
        })
    );
    assert!(I2cWrite::new(1, 0x68, 0x40, &[0; 17]).is_none());
    assert_eq!(
        I2cWrite::new(1, 0x68, 0x40, &[5, 6]).unwrap().bytes(),
        &[5, 6]
    );
}
