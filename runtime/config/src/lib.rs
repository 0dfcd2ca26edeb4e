//! Configuration of the pipebot daemon and its tools.
//!
//! Three layers, later ones winning: the compiled-in defaults ([`Config::default`]), a TOML
//! file (`deploy/pipebot.toml` documents every key), and environment variables
//! `PIPEBOT__SECTION__KEY` (e.g. `PIPEBOT__LINK__PORT=/dev/ttyACM1`). The layering is done by
//! the `config` crate; this crate adds what an operator needs on top: unknown keys are
//! refused, and every error names the file, line and key (or the environment variable) and
//! what is expected ([`ConfigError`]). After parsing, [`Config::validate`] checks ranges,
//! units and the fields that depend on each other.
#![warn(missing_docs)]

mod error;
mod load;
mod model;
mod validate;

pub use error::ConfigError;
pub use load::{DEFAULT_SYSTEM_CONFIG, ENV_CONFIG_PATH, ENV_PREFIX, Loaded, find_config_file};
pub use model::*;
