//! Formatting into a stack buffer: the mission's detail texts are written on state changes from
//! inside `step`, which must not touch the heap.

use core::fmt;

use pipebot_msgs::FixedStr;

/// A `fmt::Write` sink of at most `N` bytes on the stack; longer output is cut at a character
/// boundary.
pub(crate) struct Text<const N: usize> {
    buf: [u8; N],
    len: usize,
}

impl<const N: usize> Text<N> {
    pub(crate) fn new() -> Self {
        Self {
            buf: [0; N],
            len: 0,
        }
    }

    pub(crate) fn as_str(&self) -> &str {
        // Only whole characters are ever copied in, so this cannot fail; fall back to "" anyway.
        core::str::from_utf8(&self.buf[..self.len]).unwrap_or_default()
    }

    pub(crate) fn fixed(&self) -> FixedStr<N> {
        FixedStr::new(self.as_str())
    }
}

impl<const N: usize> fmt::Write for Text<N> {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        let room = N - self.len;
        let mut end = s.len().min(room);
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        self.buf[self.len..self.len + end].copy_from_slice(&s.as_bytes()[..end]);
        self.len += end;
        // Never an error: truncation is silent (the detail is a human-readable summary).
        Ok(())
    }
}

/// Formats `args` into a [`FixedStr`] without allocating.
pub(crate) fn fixed<const N: usize>(args: fmt::Arguments<'_>) -> FixedStr<N> {
    let mut t = Text::<N>::new();
    let _ = fmt::write(&mut t, args);
    t.fixed()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn truncates_at_a_character_boundary() {
        let s: FixedStr<4> = fixed(format_args!("ab{}", "cé"));
        assert_eq!(s.as_str(), "abc");
        let s: FixedStr<16> = fixed(format_args!("CT{} at {:.2} m", 3, 1.234));
        assert_eq!(s.as_str(), "CT3 at 1.23 m");
    }
}
