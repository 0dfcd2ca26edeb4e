//! Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999), strict and allocation-free.
//!
//! Implemented here rather than taken from a crate so that the code is exactly the algorithm
//! `PROTOCOL.md` specifies for the firmware; the tests cross-check it against the `cobs` crate.

/// The encoded form does not fit the output buffer, or the input is malformed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct CobsError;

/// COBS-encodes `src` into `dst` (without delimiters); returns the encoded length, which is
/// `src.len() + 1` for inputs shorter than 254 bytes.
pub(crate) fn encode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    let mut code_at = 0;
    let mut out = 1;
    let mut code: u8 = 1;
    for &b in src {
        if b == 0 {
            put(dst, code_at, code)?;
            code_at = out;
            out += 1;
            code = 1;
        } else {
            put(dst, out, b)?;
            out += 1;
            code += 1;
            if code == 0xFF {
                put(dst, code_at, code)?;
                code_at = out;
                out += 1;
                code = 1;
            }
        }
    }
    put(dst, code_at, code)?;
    Ok(out)
}

/// Decodes one COBS block sequence `src` (the bytes between two delimiters, so without zeros)
/// into `dst`; returns the decoded length.
///
/// Strict: a zero byte in `src`, or a code byte pointing past the end of `src`, is an error.
pub(crate) fn decode(src: &[u8], dst: &mut [u8]) -> Result<usize, CobsError> {
    let mut i = 0;
    let mut out = 0;
    while let Some(&code) = src.get(i) {
        if code == 0 {
            return Err(CobsError);
        }
        let next = i + usize::from(code);
        let block = src.get(i + 1..next).ok_or(CobsError)?;
        for &b in block {
            if b == 0 {
                return Err(CobsError);
            }
            put(dst, out, b)?;
            out += 1;
        }
        i = next;
        if code != 0xFF && i < src.len() {
            put(dst, out, 0)?;
            out += 1;
        }
    }
    Ok(out)
}

fn put(dst: &mut [u8], at: usize, v: u8) -> Result<(), CobsError> {
    *dst.get_mut(at).ok_or(CobsError)? = v;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip(src: &[u8]) {
        let mut enc = [0u8; 600];
        let n = encode(src, &mut enc).unwrap();
        assert!(
            !enc[..n].contains(&0),
            "encoded form contains a zero: {:?}",
            &enc[..n]
        );
        let mut dec = [0u8; 600];
        let m = decode(&enc[..n], &mut dec).unwrap();
        assert_eq!(&dec[..m], src);
    }

    #[test]
    fn known_examples() {
        // Examples from the COBS paper and Wikipedia.
        let cases: &[(&[u8], &[u8])] = &[
            (&[], &[0x01]),
            (&[0x00], &[0x01, 0x01]),
            (&[0x00, 0x00], &[0x01, 0x01, 0x01]),
            (&[0x11, 0x22, 0x00, 0x33], &[0x03, 0x11, 0x22, 0x02, 0x33]),
            (&[0x11, 0x22, 0x33, 0x44], &[0x05, 0x11, 0x22, 0x33, 0x44]),
            (&[0x11, 0x00, 0x00, 0x00], &[0x02, 0x11, 0x01, 0x01, 0x01]),
        ];
        for (src, want) in cases {
            let mut enc = [0u8; 16];
            let n = encode(src, &mut enc).unwrap();
            assert_eq!(&enc[..n], *want);
            round_trip(src);
        }
    }

    #[test]
    fn long_runs() {
        let ones = [1u8; 600];
        for len in [253, 254, 255, 508, 509, 510] {
            round_trip(&ones[..len]);
        }
    }

    #[test]
    fn malformed_is_rejected() {
        let mut dst = [0u8; 16];
        assert_eq!(decode(&[0x05, 0x11, 0x22], &mut dst), Err(CobsError));
        assert_eq!(decode(&[0x02, 0x00], &mut dst), Err(CobsError));
        assert_eq!(decode(&[0x00], &mut dst), Err(CobsError));
        assert_eq!(decode(&[0x03, 0x11, 0x22], &mut [0u8; 1]), Err(CobsError));
        assert_eq!(encode(&[1, 2, 3], &mut [0u8; 3]), Err(CobsError));
    }
}
