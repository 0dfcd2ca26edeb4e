//! CRC-32C (Castagnoli), the frame check sequence.

use crc::{CRC_32_ISCSI, Crc};

/// The CRC-32C algorithm (polynomial 0x1EDC6F41, reflected 0x82F63B78, init and xor-out
/// 0xFFFFFFFF, input and output reflected), as the `crc` crate's `CRC_32_ISCSI`.
pub const CRC32C: Crc<u32> = Crc::<u32>::new(&CRC_32_ISCSI);

/// The published check value: CRC-32C of the ASCII bytes `"123456789"`.
pub const CRC32C_CHECK: u32 = 0xE306_9283;

/// CRC-32C of `data`; on the wire it follows header and payload, little-endian.
pub fn crc32c(data: &[u8]) -> u32 {
    CRC32C.checksum(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_value() {
        assert_eq!(crc32c(b"123456789"), CRC32C_CHECK);
        assert_eq!(CRC_32_ISCSI.check, CRC32C_CHECK);
    }
}
