//! Configuration errors, each naming where the bad value came from and what is expected.

use std::borrow::Cow;
use std::fmt;
use std::path::{Path, PathBuf};

/// Characters of a value an error quotes ([`quote`]).
const MAX_QUOTED_CHARS: usize = 40;
/// Characters of a key, variable name or path an error shows: longer than any key of the
/// model, short enough that an error stays one line.
const MAX_NAME_CHARS: usize = 200;
/// Characters of the message part of an error: the whole line stays under 8 KiB.
const MAX_MESSAGE_CHARS: usize = 2000;

/// `value` quoted for an error: at most 40 characters, control characters escaped, then "…"
/// and its length when longer, so that an error stays one short line whatever the input.
pub(crate) fn quote(value: &str) -> String {
    match value.char_indices().nth(MAX_QUOTED_CHARS) {
        Some((cut, _)) => format!("{:?}… ({} bytes)", &value[..cut], value.len()),
        None => format!("{value:?}"),
    }
}

/// `text` cut to `max` characters, then "…" and its length: the last bound on every part of
/// an error line (keys, variable names, messages that echo something long).
fn clip(text: &str, max: usize) -> Cow<'_, str> {
    match text.char_indices().nth(max) {
        Some((cut, _)) => Cow::Owned(format!("{}… ({} bytes)", &text[..cut], text.len())),
        None => Cow::Borrowed(text),
    }
}

fn show_path(path: &Path) -> String {
    clip(&path.display().to_string(), MAX_NAME_CHARS).into_owned()
}

/// Where a configuration value came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    /// A line and column of a file.
    File {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// 1-based column.
        column: usize,
    },
    /// An environment variable.
    Env {
        /// The variable's name.
        var: String,
    },
    /// The compiled-in defaults (a cross-field check failed without any key being set).
    Default,
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::File { path, line, column } => write!(f, "{}:{line}:{column}", show_path(path)),
            Origin::Env { var } => write!(f, "environment variable {}", clip(var, MAX_NAME_CHARS)),
            Origin::Default => f.write_str("compiled-in defaults"),
        }
    }
}

/// A configuration that cannot be used. `Display` is the one line an operator sees.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// The configuration file does not exist.
    #[error(
        "{}: config file not found (pass --config FILE, or see deploy/pipebot.toml)",
        show_path(path)
    )]
    NotFound {
        /// The path given.
        path: PathBuf,
    },
    /// The configuration or calibration file could not be read, or is not one: not a
    /// regular file, larger than [`crate::MAX_CONFIG_FILE_BYTES`], not UTF-8.
    #[error(
        "{}: cannot read {kind}: {}",
        show_path(path),
        clip(reason, MAX_MESSAGE_CHARS)
    )]
    Read {
        /// The path given.
        path: PathBuf,
        /// "config file" or "calibration file".
        kind: &'static str,
        /// The OS error, or what the file is instead of what is expected.
        reason: String,
    },
    /// The file is not valid TOML.
    #[error("{origin}: TOML syntax error: {}", clip(message, MAX_MESSAGE_CHARS))]
    Syntax {
        /// Where.
        origin: Origin,
        /// The parser's message.
        message: String,
    },
    /// A key the configuration does not have (a typo, or a key of another version).
    #[error("{origin}: {}: unknown key; expected one of: {}", clip(key, MAX_NAME_CHARS), clip(&expected.join(", "), MAX_MESSAGE_CHARS))]
    UnknownKey {
        /// Where.
        origin: Origin,
        /// The dotted key.
        key: String,
        /// The keys valid at that level.
        expected: Vec<String>,
    },
    /// A value of the wrong type or outside its range, or fields that contradict each other.
    #[error(
        "{origin}: {}: {}",
        clip(key, MAX_NAME_CHARS),
        clip(message, MAX_MESSAGE_CHARS)
    )]
    Invalid {
        /// Where.
        origin: Origin,
        /// The dotted key.
        key: String,
        /// What is wrong and what is expected.
        message: String,
    },
}
