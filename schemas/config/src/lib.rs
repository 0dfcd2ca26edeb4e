//! Configuration of the pipebot daemon and its tools.
//!
//! Three layers, later ones winning: the compiled-in defaults ([`Config::default`]), a TOML
//! file (`deploy/pipebot.toml` documents every key), and environment variables
//! `PIPEBOT__SECTION__KEY` (e.g. `PIPEBOT__LINK__PORT=/dev/ttyACM1`). The layering is done by
//! the `config` crate; this crate adds what an operator needs on top: unknown keys are
//! refused, values of the wrong type are refused rather than converted (an integer key takes
//! only an integer), files are regular files of at most [`MAX_CONFIG_FILE_BYTES`], the
//! calibration file sets only [`CALIBRATION_KEYS`], and every error names the file, line and
//! key (or the environment variable) and what is expected ([`ConfigError`]). After parsing,
//! [`Config::validate`] checks every numeric key against its documented range ([`BOUNDS`],
//! docs/configuration-bounds.md), units and the fields that depend on each other.
//! [`Loaded::bench_only_check`] is the start-up check of bench-only keys.
#![warn(missing_docs)]

mod bench;
mod bounds;
mod error;
mod leaves;
mod load;
mod model;
pub mod probe_record;
mod validate;

pub use bench::{BenchOnlyKey, BenchOnlyKind, CALIBRATION_KEYS, SYSTEMD_VARS, systemd_variable};
pub use bounds::{
    BOUNDS, KeyBounds, LIST_BOUNDS, Limit, ListBounds, MAX_STRING_BYTES, bounds_of, list_bounds_of,
};
pub use error::{ConfigError, Origin};
pub use load::{
    DEFAULT_SYSTEM_CONFIG, ENV_CONFIG_PATH, ENV_PREFIX, Loaded, MAX_CONFIG_FILE_BYTES,
    find_config_file, schema_sample,
};
pub use model::*;
pub use probe_record::ProbeCalibrations;
pub use validate::is_robot_id;
