//! The error type of route-map loading: one line, `origin:line:column: key: what is expected`.

use std::fmt;

/// What went wrong, for code that reacts to a class of problem (the message says the rest).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ErrorKind {
    /// The file could not be read.
    Io,
    /// The text is not valid TOML.
    Syntax,
    /// A key the format does not know (or not for this kind of segment).
    UnknownKey,
    /// A value of the wrong TOML type (a string where a number belongs, …).
    WrongType,
    /// A required key is absent.
    MissingKey,
    /// Two keys that exclude each other are both given (`diameter_m` and `diameter_in`, …).
    Conflict,
    /// A value outside the set of accepted words (`kind`, `turn`, `exit`, …) or not usable.
    InvalidValue,
    /// A number outside its accepted range.
    OutOfRange,
    /// The route has no segment.
    EmptyRoute,
    /// The file is not a regular file (a FIFO, a device, a directory, a socket): never opened.
    NotAFile,
    /// The file is larger than [`MAX_ROUTE_BYTES`](crate::MAX_ROUTE_BYTES).
    TooLarge,
    /// The route has more than [`MAX_SEGMENTS`](crate::MAX_SEGMENTS) segments.
    TooManySegments,
    /// A configuration (or B) lies too close behind the previous one for the robot to stop
    /// before it.
    TooClose,
    /// Not a problem of its own: the last entry of [`RouteMap::diagnose`](crate::RouteMap::diagnose)
    /// when more than [`MAX_DIAGNOSTICS`] problems were found, counting the ones not listed.
    TooManyProblems,
}

/// Most problems listed for one route map; the rest are counted in one last line, so a map of
/// thousands of bad keys costs bounded time and output.
pub const MAX_DIAGNOSTICS: usize = 100;

/// One problem found in a route map, with its place in the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Diagnostic {
    /// Name of the file or other origin given to the parser.
    pub origin: String,
    /// 1-based line of the offending key, value or table header.
    pub line: usize,
    /// 1-based column (in characters) on that line.
    pub column: usize,
    /// Byte offset in the text (what `line` and `column` were computed from).
    pub offset: usize,
    /// Key path such as `segment[3].angle_deg` (0-based indices); empty for syntax errors.
    pub key: String,
    /// Class of the problem.
    pub kind: ErrorKind,
    /// What is wrong and what is expected, one line.
    pub message: String,
}

impl fmt::Display for Diagnostic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}: ", self.origin, self.line, self.column)?;
        if !self.key.is_empty() {
            write!(f, "{}: ", self.key)?;
        }
        f.write_str(&self.message)
    }
}

/// Error of [`RouteMap::load`](crate::RouteMap::load) and
/// [`RouteMap::from_toml_str`](crate::RouteMap::from_toml_str).
///
/// `Display` is a single line in the style of compilers,
/// `deploy/routes/lab.toml:12:1: segment[3].angle_deg: bend angle 200 out of range, expected 0 < angle <= 180`,
/// so editors and CI logs can jump to the place.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RouteError {
    /// The file could not be read.
    #[error("{origin}: cannot read route map: {source}")]
    Io {
        /// The path that was read.
        origin: String,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// The path names something other than a regular file; it was not opened.
    #[error("{origin}: cannot read route map: it is a {found}, not a regular file")]
    NotAFile {
        /// The path that was given.
        origin: String,
        /// What it is: "FIFO", "character device", "directory", …
        found: &'static str,
    },
    /// The file is larger than the limit; at most `limit + 1` bytes of it were read.
    #[error("{origin}: route map too large: {}; at most {} are accepted", found_size(*.size, *.grew), bytes(*.limit))]
    TooLarge {
        /// The path that was read.
        origin: String,
        /// Its size from its metadata, bytes; or, when it `grew` while being read, the bytes
        /// read when reading stopped (limit + 1).
        size: u64,
        /// The file was within the limit by its metadata and turned out longer.
        grew: bool,
        /// The limit, bytes ([`MAX_ROUTE_BYTES`](crate::MAX_ROUTE_BYTES)).
        limit: u64,
    },
    /// The text is not a valid route map; the first problem in file order.
    #[error("{0}")]
    Invalid(Box<Diagnostic>),
}

/// "1048576 bytes (1 MiB)", "2000 bytes".
fn bytes(n: u64) -> String {
    const MIB: u64 = 1 << 20;
    if n >= MIB && n.is_multiple_of(MIB) {
        format!("{n} bytes ({} MiB)", n / MIB)
    } else {
        format!("{n} bytes")
    }
}

fn found_size(size: u64, grew: bool) -> String {
    if grew {
        format!(
            "more than {} (it grew while being read)",
            bytes(size.saturating_sub(1))
        )
    } else {
        bytes(size)
    }
}

impl RouteError {
    /// Class of the problem.
    pub fn kind(&self) -> ErrorKind {
        match self {
            RouteError::Io { .. } => ErrorKind::Io,
            RouteError::NotAFile { .. } => ErrorKind::NotAFile,
            RouteError::TooLarge { .. } => ErrorKind::TooLarge,
            RouteError::Invalid(d) => d.kind,
        }
    }

    /// The one line without the origin it starts with, e.g. `:12:13: segment[3].angle_deg: …`
    /// or `: cannot read route map: …`, for a message whose reader knows the file (the
    /// daemon's 104-byte mission reply, where a long path would crowd out the reason).
    pub fn without_origin(&self) -> String {
        let line = self.to_string();
        match line.strip_prefix(self.origin()) {
            Some(rest) => rest.to_owned(),
            None => line,
        }
    }

    /// The origin (file name) the error refers to.
    pub fn origin(&self) -> &str {
        match self {
            RouteError::Io { origin, .. }
            | RouteError::NotAFile { origin, .. }
            | RouteError::TooLarge { origin, .. } => origin,
            RouteError::Invalid(d) => &d.origin,
        }
    }

    /// The diagnostic with line, column and key path, unless the file could not be read.
    pub fn diagnostic(&self) -> Option<&Diagnostic> {
        match self {
            RouteError::Io { .. } | RouteError::NotAFile { .. } | RouteError::TooLarge { .. } => {
                None
            }
            RouteError::Invalid(d) => Some(d),
        }
    }

    /// 1-based line, unless the file could not be read.
    pub fn line(&self) -> Option<usize> {
        self.diagnostic().map(|d| d.line)
    }

    /// 1-based column, unless the file could not be read.
    pub fn column(&self) -> Option<usize> {
        self.diagnostic().map(|d| d.column)
    }

    /// Key path such as `segment[3].angle_deg`; `None` for I/O errors, `Some("")` for syntax
    /// errors.
    pub fn key(&self) -> Option<&str> {
        self.diagnostic().map(|d| d.key.as_str())
    }
}

impl From<Diagnostic> for RouteError {
    fn from(d: Diagnostic) -> Self {
        RouteError::Invalid(Box::new(d))
    }
}

/// Where each line of a text starts, built once per parse so that placing a diagnostic costs a
/// binary search, not a scan from the start of the text (quadratic over thousands of problems).
pub(crate) struct LineIndex {
    /// Byte offset of the first byte of each line; `starts[0]` is 0.
    starts: Vec<usize>,
}

impl LineIndex {
    pub(crate) fn new(text: &str) -> Self {
        let starts = std::iter::once(0)
            .chain(text.match_indices('\n').map(|(i, _)| i + 1))
            .collect();
        LineIndex { starts }
    }

    /// 1-based line and column (in characters) of a byte offset of `text` (the text the index
    /// was built from); never panics, clamps to the text.
    pub(crate) fn line_col(&self, text: &str, offset: usize) -> (usize, usize) {
        let mut end = offset.min(text.len());
        while end > 0 && !text.is_char_boundary(end) {
            end -= 1;
        }
        // Lines starting at or before `end`: at least the first, which starts at 0.
        let line = self.starts.partition_point(|&s| s <= end).max(1);
        let line_start = self.starts[line - 1];
        let column = text[line_start..end].chars().count() + 1;
        (line, column)
    }
}

#[cfg(test)]
mod tests {
    use super::LineIndex;

    fn line_col(text: &str, offset: usize) -> (usize, usize) {
        LineIndex::new(text).line_col(text, offset)
    }

    #[test]
    fn line_col_counts_lines_and_characters() {
        let text = "a = 1\nbé = 2\n";
        assert_eq!(line_col(text, 0), (1, 1));
        assert_eq!(line_col(text, 5), (1, 6));
        assert_eq!(line_col(text, 6), (2, 1));
        // "é" is two bytes: the "=" after "bé " is the 4th character.
        assert_eq!(line_col(text, 10), (2, 4));
        // Inside a multi-byte character and past the end: clamped, no panic.
        assert_eq!(line_col(text, 8), (2, 2));
        assert_eq!(line_col(text, 1000), (3, 1));
        assert_eq!(line_col("", 0), (1, 1));
        assert_eq!(line_col("\n\n", 2), (3, 1));
    }
}
