//! Configuration errors, each naming where the bad value came from and what is expected.

use std::fmt;
use std::path::PathBuf;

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
            Origin::File { path, line, column } => write!(f, "{}:{line}:{column}", path.display()),
            Origin::Env { var } => write!(f, "environment variable {var}"),
            Origin::Default => f.write_str("compiled-in defaults"),
        }
    }
}

/// A configuration that cannot be used. `Display` is the one line an operator sees.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// The configuration file does not exist.
    #[error("{}: config file not found (pass --config FILE, or see deploy/pipebot.toml)", path.display())]
    NotFound {
        /// The path given.
        path: PathBuf,
    },
    /// The configuration or calibration file could not be read, or is not one: not a
    /// regular file, larger than [`crate::MAX_CONFIG_FILE_BYTES`], not UTF-8.
    #[error("{}: cannot read {kind}: {reason}", path.display())]
    Read {
        /// The path given.
        path: PathBuf,
        /// "config file" or "calibration file".
        kind: &'static str,
        /// The OS error, or what the file is instead of what is expected.
        reason: String,
    },
    /// The file is not valid TOML.
    #[error("{origin}: TOML syntax error: {message}")]
    Syntax {
        /// Where.
        origin: Origin,
        /// The parser's message.
        message: String,
    },
    /// A key the configuration does not have (a typo, or a key of another version).
    #[error("{origin}: {key}: unknown key; expected one of: {}", expected.join(", "))]
    UnknownKey {
        /// Where.
        origin: Origin,
        /// The dotted key.
        key: String,
        /// The keys valid at that level.
        expected: Vec<String>,
    },
    /// A value of the wrong type or outside its range, or fields that contradict each other.
    #[error("{origin}: {key}: {message}")]
    Invalid {
        /// Where.
        origin: Origin,
        /// The dotted key.
        key: String,
        /// What is wrong and what is expected.
        message: String,
    },
}
