//! CRC-32C parameters, the fixed-length check and field validation, on hand-built frames.

mod common;

use common::*;
use pipebot_wire::*;
use proptest::prelude::*;

/// CRC-32C the way `PROTOCOL.md` tells the firmware to compute it: bit by bit, reflected
/// polynomial 0x82F63B78, init and final xor 0xFFFFFFFF.
fn crc32c_bitwise(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// The 256-entry table variant the spec recommends for the MCU.
fn crc32c_table(data: &[u8]) -> u32 {
    let mut table = [0u32; 256];
    for (i, entry) in table.iter_mut().enumerate() {
        let mut c = i as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0x82F6_3B78
            } else {
                c >> 1
            };
        }
        *entry = c;
    }
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc = table[((crc ^ u32::from(b)) & 0xFF) as usize] ^ (crc >> 8);
    }
    !crc
}

#[test]
fn crc32c_check_value() {
    assert_eq!(CRC32C_CHECK, 0xE306_9283);
    assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    assert_eq!(crc32c_bitwise(b"123456789"), 0xE306_9283);
    assert_eq!(crc32c_table(b"123456789"), 0xE306_9283);
    assert_eq!(CRC32C.checksum(b"123456789"), 0xE306_9283);
    assert_eq!(crc32c(b""), 0);
}

proptest! {
    #[test]
    fn crc32c_matches_the_spec_algorithms(data in proptest::collection::vec(any::<u8>(), 0..100)) {
        prop_assert_eq!(crc32c(&data), crc32c_bitwise(&data));
        prop_assert_eq!(crc32c(&data), crc32c_table(&data));
    }
}

#[test]
fn crc_is_little_endian_over_header_and_payload() {
    let f = Frame::new(0x0201, 0x0605_0403, StatusConfigure { period_ms: 100 });
    let mut raw = [0u8; MAX_RAW_FRAME_LEN];
    let n = encode_raw(&f, &mut raw).unwrap();
    assert_eq!(
        &raw[..10],
        &[
            PROTOCOL_VERSION,
            0x89,
            0x01,
            0x02,
            0x03,
            0x04,
            0x05,
            0x06,
            100,
            0
        ]
    );
    assert_eq!(&raw[10..n], &crc32c(&raw[..10]).to_le_bytes());
    assert_eq!(
        &raw[..n],
        &raw_frame(PROTOCOL_VERSION, 0x89, 0x0201, 0x0605_0403, &[100, 0])[..]
    );
}

#[test]
fn wrong_length_with_correct_crc_is_a_length_error() {
    let after = Frame::new(1, 2, HelloRequest);
    for ty in MessageType::ALL {
        let len = ty.payload_len();
        let mut lengths = vec![len + 1, len + 5];
        if len > 0 {
            lengths.push(len - 1);
            lengths.push(0);
        }
        for wrong in lengths {
            let payload = vec![0u8; wrong];
            let raw = raw_frame(PROTOCOL_VERSION, ty.code(), 77, 1000, &payload);
            // The CRC is right: only the length is wrong.
            let body = &raw[..raw.len() - 4];
            assert_eq!(crc32c(body).to_le_bytes(), raw[raw.len() - 4..]);
            let mut stream = delimit(&raw);
            stream.extend(wire(&after));
            let mut decoder = Decoder::new();
            let results = decode_all(&mut decoder, &stream);
            if raw.len() > MAX_RAW_FRAME_LEN {
                // Longer than any frame: dropped before its CRC is even looked at.
                assert_eq!(results, vec![Err(DecodeError::Oversize), Ok(after)]);
                assert_eq!(decoder.stats().oversize_errors, 1);
                continue;
            }
            assert_eq!(
                results,
                vec![
                    Err(DecodeError::BadLength {
                        msg_type: *ty,
                        seq: 77,
                        expected: len,
                        actual: wrong
                    }),
                    Ok(after)
                ],
                "{ty:?} with {wrong} payload bytes"
            );
            assert_eq!(decoder.stats().length_errors, 1);
            assert_eq!(decoder.stats().crc_errors, 0);
        }
    }
}

#[test]
fn correct_length_with_correct_crc_is_accepted() {
    // The counterpart of the test above: the same construction with the right length decodes,
    // so the rejection there is due to the length alone.
    let raw = raw_frame(
        PROTOCOL_VERSION,
        0x8A,
        5,
        6,
        &[1, 0x00, 0x40, 2, 0xFF, 0x7F, 0, 0, 0],
    );
    let results = decode_all(&mut Decoder::new(), &delimit(&raw));
    assert_eq!(
        results,
        vec![Ok(Frame::new(
            5,
            6,
            MotorSet {
                motors: [
                    MotorCommand {
                        mode: MotorMode::Drive,
                        duty: 0x4000
                    },
                    MotorCommand::BRAKE,
                    MotorCommand::COAST,
                ]
            }
        ))]
    );
}

#[test]
fn bad_crc_is_a_crc_error() {
    let mut raw = raw_frame(PROTOCOL_VERSION, 0x81, 9, 0, &[]);
    let last = raw.len() - 1;
    raw[last] ^= 0x80;
    let mut decoder = Decoder::new();
    let results = decode_all(&mut decoder, &delimit(&raw));
    assert!(matches!(
        results[..],
        [Err(DecodeError::Crc {
            msg_type: 0x81,
            seq: 9,
            ..
        })]
    ));
    assert_eq!(decoder.stats().crc_errors, 1);
    assert_eq!(results[0].unwrap_err().to_nack().code, NackCode::BadCrc);
}

#[test]
fn impossible_field_values_are_rejected_with_the_field_offset() {
    // (type, payload, field, payload offset of the field)
    let cases: Vec<(u8, Vec<u8>, &str, u8)> = vec![
        // I2cReadReply: undefined status, then len 17.
        (0x05, [vec![1, 9, 0], vec![0; 16]].concat(), "status", 1),
        (0x05, [vec![1, 0, 17], vec![0; 16]].concat(), "len", 2),
        // I2cWriteReply: undefined status.
        (0x06, vec![1, 5], "status", 1),
        // Nack: undefined code 0 and 9.
        (0x04, vec![0x84, 0, 0, 0, 0], "code", 3),
        (0x04, vec![0x84, 0, 0, 9, 0], "code", 3),
        // Status: reserved flag bit; currents without the valid flag (the first non-zero one).
        (
            0x03,
            [vec![0, 0, 0x02], vec![0; 16]].concat(),
            "status_flags",
            2,
        ),
        (
            0x03,
            [vec![0, 0, 0x00, 1, 0], vec![0; 14]].concat(),
            "motor_current_ma[0]",
            3,
        ),
        (
            0x03,
            [vec![0, 0, 0x00, 0, 0, 0, 0, 0, 1], vec![0; 10]].concat(),
            "motor_current_ma[2]",
            7,
        ),
        // SonarEcho: undefined status.
        (0x08, vec![0, 0, 0, 0, 0, 0, 0, 0, 3], "status", 8),
        // I2cWrite len 17, I2cRead count 17, ImuStreamStart len 17.
        (
            0x83,
            [vec![1, 0x68, 0x40, 17], vec![0; 16]].concat(),
            "len",
            3,
        ),
        (0x84, vec![1, 0x68, 0x00, 17], "count", 3),
        (0x85, vec![0x68, 0x0C, 17, 0x88, 0x13, 0, 0], "len", 2),
        // SonarConfigure: enabled = 2.
        (0x87, vec![2, 60, 0, 0x70, 0x94, 0, 0], "enabled", 0),
        // MotorSet: undefined mode 3 for motor 1, and for motor 2.
        (0x8A, vec![1, 0, 0, 3, 0, 0, 0, 0, 0], "motor[1].mode", 3),
        (0x8A, vec![1, 0, 0, 1, 0, 0, 7, 0, 0], "motor[2].mode", 6),
        // Version 3. I2cRawResult: undefined op, undefined status, len 33, data with a write's
        // result, data with a failed read's.
        (0x0A, [vec![1, 2, 0, 0], vec![0; 32]].concat(), "op", 1),
        (0x0A, [vec![1, 1, 6, 0], vec![0; 32]].concat(), "status", 2),
        (0x0A, [vec![1, 1, 0, 33], vec![0; 32]].concat(), "len", 3),
        (0x0A, [vec![1, 0, 0, 1], vec![0; 32]].concat(), "op", 1),
        (0x0A, [vec![1, 1, 5, 1], vec![0; 32]].concat(), "status", 2),
        // AnalogSample: 1024 counts from a 10-bit ADC.
        (0x0B, vec![0, 0, 0, 0x00, 0x04, 0, 0, 0, 0], "counts", 3),
        // I2cRawWrite len 33, I2cRawRead count 33 (and 255).
        (0x8B, [vec![1, 0x63, 33], vec![0; 32]].concat(), "len", 2),
        (0x8C, vec![1, 0x63, 33], "count", 2),
        (0x8C, vec![1, 0x63, 255], "count", 2),
    ];
    let after = Frame::new(1, 2, HelloRequest);
    for (code, payload, field, offset) in cases {
        let ty = MessageType::from_code(code).unwrap();
        assert_eq!(payload.len(), ty.payload_len(), "{ty:?} test payload");
        let mut stream = delimit(&raw_frame(PROTOCOL_VERSION, code, 3, 0, &payload));
        stream.extend(wire(&after));
        let mut decoder = Decoder::new();
        let results = decode_all(&mut decoder, &stream);
        assert_eq!(
            results,
            vec![
                Err(DecodeError::InvalidField {
                    msg_type: ty,
                    seq: 3,
                    field,
                    offset,
                }),
                Ok(after)
            ]
        );
        assert_eq!(decoder.stats().invalid_field, 1);
        // PROTOCOL.md section 5, version 2: an invalid field has its own code and its offset.
        let nack = results[0].unwrap_err().to_nack();
        assert_eq!(
            (nack.ref_type, nack.ref_seq, nack.code, nack.detail),
            (code, 3, NackCode::InvalidField, offset),
            "{ty:?}"
        );
    }
}

/// Every single-byte value at every payload offset of every type: a rejection as an invalid
/// field always names a field in the offset table, and that field covers the changed byte.
#[test]
fn every_invalid_field_rejection_names_the_changed_bytes_offset() {
    let mut rejections = 0;
    let mut types = Vec::new();
    for frame in representative_frames() {
        let ty = frame.msg_type();
        if types.contains(&ty) {
            continue;
        }
        types.push(ty);
        // A valid payload of this type, changed one byte at a time.
        let mut raw = [0u8; MAX_RAW_FRAME_LEN];
        let n = encode_raw(&frame, &mut raw).unwrap();
        let base = raw[HEADER_LEN..n - CRC_LEN].to_vec();
        for at in 0..ty.payload_len() {
            for v in 0..=255u8 {
                let mut payload = base.clone();
                payload[at] = v;
                let raw = raw_frame(PROTOCOL_VERSION, ty.code(), 9, 0, &payload);
                match decode_raw(&raw) {
                    Err(DecodeError::InvalidField { field, offset, .. }) => {
                        rejections += 1;
                        assert_eq!(
                            ty.field_offset(field),
                            Some(offset),
                            "{ty:?} `{field}` is not in the offset table"
                        );
                        // u8 fields are the byte itself; the Status currents and the
                        // AnalogSample counts are u16. Clearing Status's CURRENT_VALID flag
                        // (offset 2) makes the currents the offending fields.
                        let current = field.starts_with("motor_current_ma");
                        let width = if current || field == "counts" { 2 } else { 1 };
                        assert!(
                            (usize::from(offset)..usize::from(offset) + width).contains(&at)
                                || (current && at == 2),
                            "{ty:?} byte {at} = {v} rejected as `{field}` at offset {offset}"
                        );
                    }
                    Err(e) => panic!("{ty:?} byte {at} = {v}: {e}"),
                    Ok(_) => {}
                }
            }
        }
    }
    assert_eq!(types.len(), MessageType::ALL.len(), "every type tried");
    assert!(rejections > 1000, "{rejections} rejections");
}
