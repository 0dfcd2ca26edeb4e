//! Fixed-capacity, NUL-padded UTF-8 strings that can live in shared memory.

use core::fmt;

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A string of at most `N` bytes, NUL-padded, stored inline (no heap, no pointers).
///
/// Longer input is truncated at a character boundary, so the content is always valid UTF-8.
#[derive(Clone, Copy, PartialEq, Eq, Hash, ZeroCopySend)]
#[repr(C)]
pub struct FixedStr<const N: usize> {
    bytes: [u8; N],
}

impl<const N: usize> FixedStr<N> {
    /// The empty string.
    pub const EMPTY: Self = Self { bytes: [0; N] };

    /// Copies `s`, truncated at a character boundary to at most `N` bytes.
    pub fn new(s: &str) -> Self {
        let mut end = s.len().min(N);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        let mut bytes = [0u8; N];
        bytes[..end].copy_from_slice(&s.as_bytes()[..end]);
        Self { bytes }
    }

    /// The content up to the first NUL; bytes written by a foreign process that are not UTF-8
    /// end the string at the first invalid byte.
    pub fn as_str(&self) -> &str {
        let len = self.bytes.iter().position(|&b| b == 0).unwrap_or(N);
        match core::str::from_utf8(&self.bytes[..len]) {
            Ok(s) => s,
            Err(e) => {
                // Only the valid prefix: a foreign writer cannot make us return invalid UTF-8.
                core::str::from_utf8(&self.bytes[..e.valid_up_to()]).unwrap_or_default()
            }
        }
    }

    /// The raw bytes as stored, NUL padding and anything a foreign writer put there included
    /// (for checking a received string before trusting [`FixedStr::as_str`]).
    pub fn as_bytes(&self) -> &[u8; N] {
        &self.bytes
    }

    /// A string holding exactly these bytes, valid UTF-8 or not: what a foreign process may
    /// write into shared memory (for tests and fuzzing of the checks that read it).
    pub fn from_bytes(bytes: [u8; N]) -> Self {
        Self { bytes }
    }

    /// True when the string holds no characters.
    pub fn is_empty(&self) -> bool {
        self.bytes[0] == 0
    }
}

impl<const N: usize> Default for FixedStr<N> {
    fn default() -> Self {
        Self::EMPTY
    }
}

impl<const N: usize> fmt::Debug for FixedStr<N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl<const N: usize> fmt::Display for FixedStr<N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl<const N: usize> Serialize for FixedStr<N> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(self.as_str())
    }
}

/// Longer strings are truncated as by [`FixedStr::new`].
impl<'de, const N: usize> Deserialize<'de> for FixedStr<N> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let s = <std::borrow::Cow<'de, str>>::deserialize(deserializer)?;
        Ok(Self::new(&s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncates_at_char_boundary() {
        let s = FixedStr::<4>::new("abcé"); // é is 2 bytes: 5 bytes in all
        assert_eq!(s.as_str(), "abc");
        assert_eq!(FixedStr::<8>::new("motor").as_str(), "motor");
        assert!(FixedStr::<8>::EMPTY.is_empty());
    }

    #[test]
    fn foreign_invalid_utf8_is_cut() {
        let s = FixedStr::<4> {
            bytes: [b'o', b'k', 0xFF, b'x'],
        };
        assert_eq!(s.as_str(), "ok");
    }
}
