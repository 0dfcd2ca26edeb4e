//! Fuzzes the streaming decoder: arbitrary bytes fed in arbitrary chunks.
//!
//! Invariants: no panic; the outcome does not depend on how the input is chunked; every
//! non-empty delimited segment yields exactly one outcome; every decoded frame re-encodes to
//! exactly the bytes it was decoded from and decodes to itself again; the counters add up.
//!
//! Run with `cargo +nightly fuzz run decoder` from `schemas/wire/`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use pipebot_wire::{DELIMITER, DecodeError, Decoder, Frame, decode_raw, encode_raw, encode_to_buf};

fn decode_in_chunks(bytes: &[u8], chunk: usize) -> (Vec<Result<Frame, DecodeError>>, Decoder) {
    let mut decoder = Decoder::new();
    let mut out = Vec::new();
    for piece in bytes.chunks(chunk) {
        decoder.push(piece, |r| out.push(r));
    }
    (out, decoder)
}

fuzz_target!(|data: &[u8]| {
    // The first byte chooses the chunk size, so chunk boundaries are fuzzed too.
    let Some((&first, bytes)) = data.split_first() else {
        return;
    };
    let chunk = usize::from(first % 64) + 1;
    let (outcomes, decoder) = decode_in_chunks(bytes, chunk);

    // Chunking does not matter.
    let (whole, _) = decode_in_chunks(bytes, bytes.len().max(1));
    assert_eq!(outcomes, whole);
    let mut byte_by_byte = Decoder::new();
    let single: Vec<_> = bytes.iter().filter_map(|&b| byte_by_byte.feed(b)).collect();
    assert_eq!(outcomes, single);

    // Counters add up.
    let stats = decoder.stats();
    assert_eq!(stats.bytes, bytes.len() as u64);
    assert_eq!(stats.frames + stats.rejected(), outcomes.len() as u64);
    assert_eq!(
        stats.frames,
        outcomes.iter().filter(|r| r.is_ok()).count() as u64
    );

    // One outcome per non-empty delimited segment (the last, unterminated one is still pending).
    let mut segments: Vec<&[u8]> = bytes.split(|&b| b == DELIMITER).collect();
    segments.pop();
    segments.retain(|s| !s.is_empty());
    assert_eq!(segments.len(), outcomes.len());

    for (segment, outcome) in segments.iter().zip(&outcomes) {
        let Ok(frame) = outcome else { continue };
        // Re-encoding gives back exactly the received bytes: the wire form is canonical.
        let wire = encode_to_buf(frame).expect("a decoded frame re-encodes");
        assert_eq!(wire.first(), Some(&DELIMITER));
        assert_eq!(wire.last(), Some(&DELIMITER));
        assert_eq!(&wire[1..wire.len() - 1], *segment);
        // And decodes to itself.
        let mut again = Decoder::new();
        let mut back = Vec::new();
        again.push(&wire, |r| back.push(r));
        assert_eq!(back, vec![Ok(*frame)]);
        let mut raw = [0u8; pipebot_wire::MAX_RAW_FRAME_LEN];
        let n = encode_raw(frame, &mut raw).expect("raw re-encode");
        assert_eq!(decode_raw(&raw[..n]), Ok(*frame));
    }
});
