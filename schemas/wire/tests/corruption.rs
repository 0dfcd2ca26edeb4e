//! Corruption: bit flips, truncations, garbage, oversize runs, unknown types and versions.
//! A corrupt frame must be rejected, and must never cost the valid frame after it.

mod common;

use common::*;
use pipebot_wire::*;
use proptest::prelude::*;

fn marker(seq: u16) -> Frame {
    Frame::new(
        seq,
        0xDEAD_BEEF,
        SonarEcho {
            trigger_time_us: 77,
            echo_width_us: 1160,
            status: SonarStatus::Ok,
        },
    )
}

#[test]
fn every_single_bit_flip_is_rejected_and_the_next_frame_survives() {
    let before = marker(1);
    let after = marker(2);
    let mut flips = 0u64;
    for frame in representative_frames() {
        let good = wire(&frame);
        for byte in 0..good.len() {
            for bit in 0..8 {
                let mut bad = good.clone();
                bad[byte] ^= 1 << bit;
                flips += 1;

                // Between two valid frames.
                let mut stream = wire(&before);
                stream.extend_from_slice(&bad);
                stream.extend(wire(&after));
                let mut decoder = Decoder::new();
                let results = decode_all(&mut decoder, &stream);
                assert_eq!(
                    oks(&results),
                    vec![before, after],
                    "{:?}: flip of byte {byte} bit {bit} gave {results:?}",
                    frame.msg_type()
                );
                assert!(decoder.stats().rejected() >= 1);
                assert_eq!(decoder.stats().frames, 2);

                // At the very start of the stream.
                let mut stream = bad.clone();
                stream.extend(wire(&after));
                let mut decoder = Decoder::new();
                let results = decode_all(&mut decoder, &stream);
                assert_eq!(
                    oks(&results),
                    vec![after],
                    "{:?}: flip of byte {byte} bit {bit} at stream start gave {results:?}",
                    frame.msg_type()
                );
            }
        }
    }
    assert!(flips > 5000, "only {flips} flips tried");
}

#[test]
fn every_truncation_is_rejected_and_the_next_frame_survives() {
    let before = marker(1);
    let after = marker(2);
    for frame in representative_frames() {
        let good = wire(&frame);
        let n = good.len();
        // Tail cut off (the closing delimiter is then the next frame's opening one).
        for keep in 2..n - 1 {
            let mut stream = wire(&before);
            stream.extend_from_slice(&good[..keep]);
            stream.extend(wire(&after));
            let mut decoder = Decoder::new();
            let results = decode_all(&mut decoder, &stream);
            assert_eq!(
                oks(&results),
                vec![before, after],
                "{frame:?} cut to {keep}"
            );
            assert_eq!(decoder.stats().rejected(), 1);
        }
        // Head cut off (receiver attached mid-frame).
        for skip in 2..n - 1 {
            let mut stream = wire(&before);
            stream.extend_from_slice(&good[skip..]);
            stream.extend(wire(&after));
            let mut decoder = Decoder::new();
            let results = decode_all(&mut decoder, &stream);
            assert_eq!(oks(&results), vec![before, after], "{frame:?} from {skip}");
            assert_eq!(decoder.stats().rejected(), 1);
        }
        // Raw frame cut short, then correctly COBS-framed: rejected by length or CRC.
        let mut raw = [0u8; MAX_RAW_FRAME_LEN];
        let raw_len = encode_raw(&frame, &mut raw).unwrap();
        for keep in 1..raw_len {
            let mut decoder = Decoder::new();
            let results = decode_all(&mut decoder, &delimit(&raw[..keep]));
            assert_eq!(results.len(), 1);
            assert!(
                matches!(
                    results[0],
                    Err(DecodeError::TooShort { .. } | DecodeError::Crc { .. })
                ),
                "{frame:?} raw cut to {keep}: {results:?}"
            );
        }
    }
}

#[test]
fn short_fragments_count_as_length_errors() {
    let mut decoder = Decoder::new();
    let results = decode_all(&mut decoder, &[0, 0x02, 0x01, 0, 0x01, 0]);
    assert_eq!(
        results,
        vec![
            Err(DecodeError::TooShort {
                len: 1,
                msg_type: 0,
                seq: 0
            }),
            Err(DecodeError::TooShort {
                len: 0,
                msg_type: 0,
                seq: 0
            })
        ]
    );
    assert_eq!(decoder.stats().length_errors, 2);
}

/// PROTOCOL.md section 5 (version 2): the Nack of a frame too short for its CRC refers to the
/// COBS-decoded bytes 1 and 2–3, each where present, never to the encoded bytes.
#[test]
fn a_short_frames_nack_reference_comes_from_the_decoded_bytes() {
    // Raw [01 84 00 12 55] is [03 01 84 03 12 55] encoded: its encoded bytes 1–3 (01 84 03)
    // would give type 0x01 and seq 0x0384, the decoded ones give 0x84 and 0x1200.
    let cases: [(&[u8], u8, u16); 6] = [
        (&[0x01], 0, 0),
        (&[0x01, 0x84], 0x84, 0),
        (&[0x01, 0x84, 0x34], 0x84, 0),
        (&[0x01, 0x84, 0x34, 0x12], 0x84, 0x1234),
        (&[0x01, 0x84, 0x34, 0x12, 0x00], 0x84, 0x1234),
        (&[0x01, 0x84, 0x00, 0x12, 0x55], 0x84, 0x1200),
    ];
    for (raw, ref_type, ref_seq) in cases {
        let mut decoder = Decoder::new();
        let results = decode_all(&mut decoder, &delimit(raw));
        let [Err(e)] = results.as_slice() else {
            panic!("{raw:02x?}: {results:?}");
        };
        assert!(matches!(e, DecodeError::TooShort { .. }), "{e:?}");
        let n = e.to_nack();
        assert_eq!(
            (n.ref_type, n.ref_seq, n.code),
            (ref_type, ref_seq, NackCode::BadLength),
            "{raw:02x?}"
        );
    }
}

#[test]
fn empty_frames_are_not_errors() {
    let f = marker(5);
    let mut stream = vec![0u8; 10];
    stream.extend(wire(&f));
    stream.extend([0u8; 10]);
    stream.extend(wire(&f));
    let mut decoder = Decoder::new();
    let results = decode_all(&mut decoder, &stream);
    assert_eq!(results, vec![Ok(f), Ok(f)]);
    assert_eq!(decoder.stats().rejected(), 0);
}

#[test]
fn oversize_run_is_dropped_and_counted_once() {
    let f = marker(9);
    let mut stream = vec![0x55u8; 1000];
    stream.extend(wire(&f));
    // Exactly the largest encoded length is not oversize (it is a bad frame of another kind).
    stream.extend([0x55u8; MAX_ENCODED_LEN]);
    stream.extend(wire(&f));
    stream.extend([0x55u8; MAX_ENCODED_LEN + 1]);
    stream.extend(wire(&f));
    let mut decoder = Decoder::new();
    let results = decode_all(&mut decoder, &stream);
    assert_eq!(oks(&results), vec![f, f, f]);
    assert_eq!(decoder.stats().oversize_errors, 2);
    assert_eq!(decoder.stats().rejected(), 3);
    assert_eq!(results[0], Err(DecodeError::Oversize));
}

#[test]
fn malformed_cobs_is_counted() {
    let f = marker(3);
    let mut stream = vec![0, 0x09, 1, 2, 3];
    stream.extend(wire(&f));
    let mut decoder = Decoder::new();
    let results = decode_all(&mut decoder, &stream);
    assert_eq!(results, vec![Err(DecodeError::Cobs), Ok(f)]);
    assert_eq!(decoder.stats().cobs_errors, 1);
}

#[test]
fn unknown_type_is_counted_and_ignored() {
    let f = marker(4);
    let mut stream = delimit(&raw_frame(PROTOCOL_VERSION, 0x7E, 33, 0, &[1, 2, 3]));
    stream.extend(wire(&f));
    stream.extend(delimit(&raw_frame(PROTOCOL_VERSION, 0x00, 34, 0, &[])));
    stream.extend(wire(&f));
    let mut decoder = Decoder::new();
    let results = decode_all(&mut decoder, &stream);
    assert_eq!(
        results,
        vec![
            Err(DecodeError::UnknownType {
                msg_type: 0x7E,
                seq: 33
            }),
            Ok(f),
            Err(DecodeError::UnknownType {
                msg_type: 0x00,
                seq: 34
            }),
            Ok(f),
        ]
    );
    assert_eq!(decoder.stats().unknown_type, 2);
    assert_eq!(decoder.stats().crc_errors, 0);
}

#[test]
fn other_protocol_version_is_rejected() {
    let mut f = marker(6);
    f.version = PROTOCOL_VERSION + 1;
    let mut decoder = Decoder::new();
    let results = decode_all(&mut decoder, &wire(&f));
    assert_eq!(
        results,
        vec![Err(DecodeError::BadVersion {
            version: PROTOCOL_VERSION + 1,
            msg_type: MessageType::SonarEcho.code(),
            seq: 6
        })]
    );
    assert_eq!(decoder.stats().bad_version, 1);
    assert_eq!(results[0].unwrap_err().to_nack().code, NackCode::BadVersion);
}

#[test]
fn direction_filter_treats_the_other_direction_as_unknown() {
    let from_mcu = marker(1);
    let from_host = Frame::new(
        2,
        0,
        MotorSet {
            motors: [MotorCommand::BRAKE; 3],
        },
    );
    let mut stream = wire(&from_host);
    stream.extend(wire(&from_mcu));
    let mut host_side = Decoder::accepting(Direction::McuToHost);
    let results = decode_all(&mut host_side, &stream);
    assert_eq!(oks(&results), vec![from_mcu]);
    assert_eq!(host_side.stats().unknown_type, 1);
    let mut mcu_side = Decoder::accepting(Direction::HostToMcu);
    assert_eq!(oks(&decode_all(&mut mcu_side, &stream)), vec![from_host]);
}

#[test]
fn clear_drops_a_partial_frame_silently() {
    let f = marker(8);
    let w = wire(&f);
    let mut decoder = Decoder::new();
    assert!(decode_all(&mut decoder, &w[..10]).is_empty());
    assert!(decoder.in_frame());
    decoder.clear();
    assert!(!decoder.in_frame());
    assert_eq!(decode_all(&mut decoder, &w[1..]), vec![Ok(f)]);
    assert_eq!(decoder.stats().rejected(), 0);
    decoder.reset_stats();
    assert_eq!(*decoder.stats(), DecoderStats::default());
}

proptest! {
    /// Random garbage between valid frames costs no valid frame, whatever its content.
    #[test]
    fn garbage_between_frames_costs_no_frame(
        items in proptest::collection::vec(
            (proptest::collection::vec(any::<u8>(), 0..120), arb_frame()),
            1..12,
        ),
        tail in proptest::collection::vec(any::<u8>(), 0..120),
        chunk in 1usize..64,
    ) {
        let mut stream = Vec::new();
        for (garbage, frame) in &items {
            stream.extend_from_slice(garbage);
            stream.extend(wire(frame));
        }
        stream.extend_from_slice(&tail);
        let mut decoder = Decoder::new();
        let mut results = Vec::new();
        for c in stream.chunks(chunk) {
            results.extend(decode_all(&mut decoder, c));
        }
        let sent: Vec<Frame> = items.iter().map(|(_, f)| *f).collect();
        prop_assert_eq!(oks(&results), sent);
        let s = decoder.stats();
        prop_assert_eq!(s.frames + s.rejected(), results.len() as u64);
        prop_assert_eq!(s.bytes, stream.len() as u64);
    }

    /// Arbitrary bytes never panic the decoder, and its counters add up.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..2000)) {
        let mut decoder = Decoder::new();
        let results = decode_all(&mut decoder, &bytes);
        let s = decoder.stats();
        prop_assert_eq!(s.frames + s.rejected(), results.len() as u64);
        for f in oks(&results) {
            prop_assert_eq!(decode_all(&mut Decoder::new(), &wire(&f)), vec![Ok(f)]);
        }
    }

    /// Valid streams with random bit flips: one outcome per delimited segment, and every frame
    /// that still decodes re-encodes to exactly the bytes it came from (the wire form is
    /// canonical, so a corrupted segment cannot decode to a frame that differs from its bytes).
    #[test]
    fn flipped_streams_decode_canonically(
        frames in proptest::collection::vec(arb_frame(), 1..8),
        flips in proptest::collection::vec((any::<prop::sample::Index>(), 0u8..8), 1..6),
    ) {
        let mut stream: Vec<u8> = frames.iter().flat_map(wire).collect();
        for (at, bit) in &flips {
            let i = at.index(stream.len());
            stream[i] ^= 1 << bit;
        }
        let results = decode_all(&mut Decoder::new(), &stream);
        let mut segments: Vec<&[u8]> = stream.split(|&b| b == 0).collect();
        segments.pop();
        segments.retain(|s| !s.is_empty());
        prop_assert_eq!(segments.len(), results.len());
        for (segment, result) in segments.iter().zip(&results) {
            if let Ok(frame) = result {
                let w = wire(frame);
                prop_assert_eq!(&w[1..w.len() - 1], *segment);
            }
        }
        // A flip costs at most the one frame it hits (frames have a delimiter each side).
        prop_assert!(oks(&results).len() + flips.len() >= frames.len());
    }
}
