//! Loading: defaults, file and environment layered by the `config` crate, with the unknown-key
//! check and error locations added here.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use toml::Spanned;
use toml::de::{DeTable, DeValue};

use crate::bench::{BENCH_ONLY, CALIBRATION_KEYS};
use crate::bounds::bounds_of;
use crate::error::{ConfigError, Origin, quote};
use crate::model::{
    Config, FailsafeAction, LocalizerInit, LogSink, Medium, RangeSensorKind, SimObstacle, Steering,
};

/// Prefix of the environment overrides: `PIPEBOT__SECTION__KEY`.
pub const ENV_PREFIX: &str = "PIPEBOT";
/// Environment variable naming the config file when `--config` is not given.
pub const ENV_CONFIG_PATH: &str = "PIPEBOT_CONFIG";
/// The installed configuration, used when neither `--config` nor `PIPEBOT_CONFIG` is given.
pub const DEFAULT_SYSTEM_CONFIG: &str = "/etc/pipebot/pipebot.toml";
/// Largest config or calibration file read, bytes (1 MiB; deploy/pipebot.toml is about
/// 10 kB): checked from the file's metadata before reading, and the read itself stops there.
pub const MAX_CONFIG_FILE_BYTES: u64 = 1 << 20;

/// A loaded, validated configuration and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    /// The effective configuration.
    pub config: Config,
    /// The file it was read from, if any.
    pub file: Option<PathBuf>,
    /// The calibration file layered over it, if one was named and exists.
    pub calibration: Option<PathBuf>,
    /// Where each bench-only key was last set ([`Loaded::bench_only_keys`]).
    pub(crate) bench_origins: Vec<(&'static str, Origin)>,
}

impl Loaded {
    /// The probes' calibration record (`probes.calibration_file`), resolved against the
    /// config file's directory as `calibration.file` is (as given without a config file).
    pub fn probe_calibration_path(&self) -> PathBuf {
        let file = &self.config.probes.calibration_file;
        match self.file.as_deref().and_then(Path::parent) {
            Some(dir) if file.is_relative() => dir.join(file),
            _ => file.clone(),
        }
    }

    /// The route map file, resolved against the config file's directory; `None` when the
    /// configuration names none.
    pub fn route_map_path(&self) -> Option<PathBuf> {
        let map = &self.config.route.map;
        if map.as_os_str().is_empty() {
            return None;
        }
        if map.is_absolute() {
            return Some(map.clone());
        }
        let base = self
            .file
            .as_deref()
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .unwrap_or_default();
        Some(base.join(map))
    }
}

/// The config file to use: the explicit one, else `$PIPEBOT_CONFIG`, else
/// `/etc/pipebot/pipebot.toml` if it exists, else none (compiled-in defaults).
pub fn find_config_file(explicit: Option<&Path>) -> Option<PathBuf> {
    if let Some(p) = explicit {
        return Some(p.to_path_buf());
    }
    if let Some(p) = std::env::var_os(ENV_CONFIG_PATH).filter(|p| !p.is_empty()) {
        return Some(PathBuf::from(p));
    }
    let system = Path::new(DEFAULT_SYSTEM_CONFIG);
    system.exists().then(|| system.to_path_buf())
}

/// The compiled-in defaults with one element in every list that is empty by default
/// (`sim.obstacles`, `realtime.*_cpus`, `recorder.topics`, `foxglove.topics`): the type of every key and of every
/// list's elements, for the type checks of the file and the environment, and for tests that
/// walk every key of the model.
pub fn schema_sample() -> Config {
    let mut c = Config::default();
    c.sim.obstacles = vec![SimObstacle {
        at_m: 1.0,
        height_m: 0.01,
    }];
    c.realtime.driver_cpus = vec![0];
    c.realtime.controller_cpus = vec![0];
    c.realtime.other_cpus = vec![0];
    c.recorder.topics = vec!["pipebot/imu".to_owned()];
    c.foxglove.topics = vec!["pipebot/imu".to_owned()];
    c.sim.water.plumes = vec![crate::SimPlume {
        start_m: 1.0,
        end_m: 2.0,
        ramp_m: 0.5,
        ec_us_cm: 1500.0,
        orp_mv: 250.0,
    }];
    c.sim.water.fouled = vec!["ph".to_owned()];
    c.sim.water.absent = vec!["do".to_owned()];
    c
}

/// Key paths ("link.baud") and their positions in a parsed file.
struct FileKeys {
    path: PathBuf,
    text: String,
    spans: BTreeMap<String, usize>,
}

impl FileKeys {
    fn origin_at(&self, offset: usize) -> Origin {
        let before = &self.text[..offset.min(self.text.len())];
        let line = before.matches('\n').count() + 1;
        let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        Origin::File {
            path: self.path.clone(),
            line,
            column,
        }
    }
}

impl Config {
    /// Loads the configuration: defaults, then `file` (if any), then the process's
    /// `PIPEBOT__…` environment; validates it.
    pub fn load(file: Option<&Path>) -> Result<Loaded, ConfigError> {
        Self::load_with_env(file, std::env::vars())
    }

    /// As [`Config::load`], with the environment given explicitly (for tests and tools).
    pub fn load_with_env(
        file: Option<&Path>,
        env: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Loaded, ConfigError> {
        let defaults = schema_table();

        let file_keys = match file {
            Some(path) => Some(read_file(path, defaults, FileKind::Config)?),
            None => None,
        };

        let prefix = format!("{ENV_PREFIX}__");
        let mut env_vars: BTreeMap<String, String> = BTreeMap::new(); // key path -> var name
        let mut env_values = config::Map::new();
        for (var, value) in env {
            let Some(rest) = var.strip_prefix(&prefix) else {
                continue;
            };
            let key = rest.to_ascii_lowercase().replace("__", ".");
            let shape =
                check_known(&key, defaults).map_err(|expected| ConfigError::UnknownKey {
                    origin: Origin::Env { var: var.clone() },
                    key: key.clone(),
                    expected,
                })?;
            if env_type_error(&value, shape) {
                return Err(ConfigError::Invalid {
                    origin: Origin::Env { var: var.clone() },
                    message: format!(
                        "wrong type: expected {}, found {}",
                        expected_of(&key, shape),
                        quote(&value)
                    ),
                    key,
                });
            }
            env_vars.insert(key, var.clone());
            env_values.insert(var, value);
        }

        // The calibration file named by the layers so far (file, then environment). Read
        // straight from the variable or the file's own table where it is a plain string,
        // which saves building the layers twice when a calibration file is named; anything
        // else (a wrong type, say) goes through the layers as before, so the error is theirs.
        let direct = direct_calibration_name(&file_keys, &env_vars, &env_values);
        let first = match direct {
            Some(_) => None,
            None => Some(build(&file_keys, None, &env_values)),
        };
        let calibration = {
            let named: Option<PathBuf> = match &direct {
                Some(name) => Some(name.clone()),
                None => first
                    .as_ref()
                    .and_then(|f| f.as_ref().ok())
                    .and_then(|c| c.get_string("calibration.file").ok()),
            }
            .filter(|f| !f.is_empty())
            .map(PathBuf::from);
            match named {
                Some(f) => {
                    let base = file.and_then(Path::parent).unwrap_or(Path::new(""));
                    let path = if f.is_absolute() { f } else { base.join(f) };
                    if path.exists() {
                        Some(read_file(&path, defaults, FileKind::Calibration)?)
                    } else {
                        None
                    }
                }
                None => None,
            }
        };

        let locate = |key: &str| -> Origin {
            // An array element ("control.lqr_q[1]") is where its array was set.
            let array = key.split_once('[').map(|(array, _)| array);
            for k in [Some(key), array].into_iter().flatten() {
                if let Some(var) = env_vars.get(k) {
                    return Origin::Env { var: var.clone() };
                }
                for fk in [&calibration, &file_keys].into_iter().flatten() {
                    if let Some(&off) = fk.spans.get(k) {
                        return fk.origin_at(off);
                    }
                }
            }
            if let Some(fk) = &file_keys {
                // The closest section present in the file.
                let mut k = key;
                while let Some(i) = k.rfind('.') {
                    k = &k[..i];
                    if let Some(&off) = fk.spans.get(k) {
                        return fk.origin_at(off);
                    }
                }
            }
            Origin::Default
        };

        // Without a calibration file the layers are those already built: parsing the file
        // through `config` again would double the cost of a load.
        let layered = match (&calibration, first) {
            (None, Some(first)) => first,
            (c, _) => build(&file_keys, c.as_ref(), &env_values),
        }
        .map_err(|e| from_config_error(e, &locate))?;
        let config: Config = layered
            .try_deserialize()
            .map_err(|e| from_config_error(e, &locate))?;

        config
            .validate()
            .map_err(|(key, message)| ConfigError::Invalid {
                origin: locate(&key),
                key,
                message,
            })?;
        let bench_origins = BENCH_ONLY.iter().map(|b| (b.key, locate(b.key))).collect();
        Ok(Loaded {
            config,
            file: file.map(Path::to_path_buf),
            calibration: calibration.map(|c| c.path),
            bench_origins,
        })
    }

    /// The effective configuration as TOML (what `pipebot check-config` prints).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("the configuration serializes to TOML")
    }
}

/// [`schema_sample`] as a TOML table, built once per process: the key and type checks of
/// every load read it.
fn schema_table() -> &'static toml::Table {
    static TABLE: OnceLock<toml::Table> = OnceLock::new();
    TABLE.get_or_init(|| {
        toml::Table::try_from(schema_sample())
            .expect("the default configuration serializes to a TOML table")
    })
}

/// The compiled-in defaults as the `config` crate's layer, built once per process: serialising
/// them into it cost about 2.8 ms, and every load layers them twice.
fn defaults_layer() -> &'static config::Config {
    static LAYER: OnceLock<config::Config> = OnceLock::new();
    LAYER.get_or_init(|| {
        config::Config::try_from(&Config::default())
            .expect("the default configuration is representable")
    })
}

/// `calibration.file` where it is set as a plain string: by its environment variable, else in
/// the config file; the default (none) when neither sets it. `None` when it is set some
/// other way (not a string), for the layers to judge.
fn direct_calibration_name(
    file: &Option<FileKeys>,
    env_vars: &BTreeMap<String, String>,
    env_values: &config::Map<String, String>,
) -> Option<String> {
    const KEY: &str = "calibration.file";
    if let Some(var) = env_vars.get(KEY) {
        return env_values.get(var).cloned();
    }
    match file {
        Some(fk) if fk.spans.contains_key(KEY) => {
            let table: toml::Table = toml::from_str(&fk.text).ok()?;
            table
                .get("calibration")?
                .get("file")?
                .as_str()
                .map(str::to_owned)
        }
        _ => Some(String::new()),
    }
}

/// Layers defaults, the file, the calibration file and the environment.
fn build(
    file: &Option<FileKeys>,
    calibration: Option<&FileKeys>,
    env: &config::Map<String, String>,
) -> Result<config::Config, config::ConfigError> {
    let mut builder = config::Config::builder().add_source(defaults_layer().clone());
    for fk in [file.as_ref(), calibration].into_iter().flatten() {
        builder = builder.add_source(config::File::from_str(&fk.text, config::FileFormat::Toml));
    }
    builder
        .add_source(
            config::Environment::with_prefix(ENV_PREFIX)
                .prefix_separator("__")
                .separator("__")
                .try_parsing(true)
                .source(Some(env.clone())),
        )
        .build()
}

/// Which layer a file is: what its errors call it and which keys it may set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FileKind {
    /// The configuration file: any key.
    Config,
    /// The calibration file: the keys `pipebot calibrate` writes ([`CALIBRATION_KEYS`]).
    Calibration,
}

impl FileKind {
    fn noun(self) -> &'static str {
        match self {
            FileKind::Config => "config file",
            FileKind::Calibration => "calibration file",
        }
    }
}

/// The file's text: a regular file (not a FIFO, device or directory, which could block or
/// never end) of at most [`MAX_CONFIG_FILE_BYTES`], checked before reading and bounded while
/// reading (a file that grows in between is refused too).
fn read_bounded(path: &Path, kind: FileKind) -> Result<String, ConfigError> {
    let refused = |reason: String| ConfigError::Read {
        path: path.to_path_buf(),
        kind: kind.noun(),
        reason,
    };
    let io_error = |e: std::io::Error| match e.kind() {
        std::io::ErrorKind::NotFound if kind == FileKind::Config => ConfigError::NotFound {
            path: path.to_path_buf(),
        },
        _ => refused(e.to_string()),
    };
    let too_big = |len: u64| {
        refused(format!(
            "{len} bytes is larger than the {MAX_CONFIG_FILE_BYTES} bytes (1 MiB) a {} may have",
            kind.noun()
        ))
    };
    let meta = std::fs::metadata(path).map_err(io_error)?;
    if !meta.is_file() {
        return Err(refused(format!(
            "not a regular file ({}); expected a TOML file",
            file_type_name(&meta.file_type())
        )));
    }
    if meta.len() > MAX_CONFIG_FILE_BYTES {
        return Err(too_big(meta.len()));
    }
    let file = std::fs::File::open(path).map_err(io_error)?;
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(MAX_CONFIG_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(io_error)?;
    if bytes.len() as u64 > MAX_CONFIG_FILE_BYTES {
        return Err(too_big(bytes.len() as u64));
    }
    String::from_utf8(bytes).map_err(|e| {
        refused(format!(
            "not UTF-8 text (invalid byte at offset {}); expected a TOML file",
            e.utf8_error().valid_up_to()
        ))
    })
}

fn file_type_name(t: &std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a plain file"
    }
}

fn read_file(path: &Path, defaults: &toml::Table, kind: FileKind) -> Result<FileKeys, ConfigError> {
    let text = read_bounded(path, kind)?;
    let mut fk = FileKeys {
        path: path.to_path_buf(),
        text,
        spans: BTreeMap::new(),
    };
    let table = match DeTable::parse(&fk.text) {
        Ok(t) => t,
        Err(e) => {
            let origin = fk.origin_at(e.span().map_or(0, |s| s.start));
            let message = e
                .message()
                .lines()
                .next()
                .unwrap_or("invalid TOML")
                .to_owned();
            return Err(ConfigError::Syntax { origin, message });
        }
    };
    let mut spans = BTreeMap::new();
    walk(table.get_ref(), "", Some(defaults), &mut spans, &fk)?;
    if kind == FileKind::Calibration {
        only_calibration_keys(table.get_ref(), "", &fk)?;
    }
    fk.spans = spans;
    Ok(fk)
}

/// Refuses any key of the calibration file that `pipebot calibrate` does not write: the
/// calibration layer overrides the config file, so it must not be a way around it (for
/// example to `motor.arm_without_watchdog`).
fn only_calibration_keys(
    table: &DeTable<'_>,
    prefix: &str,
    fk: &FileKeys,
) -> Result<(), ConfigError> {
    for (key, value) in table.iter() {
        let path = if prefix.is_empty() {
            key.get_ref().to_string()
        } else {
            format!("{prefix}.{}", key.get_ref())
        };
        if CALIBRATION_KEYS.contains(&path.as_str()) {
            continue;
        }
        let section = format!("{path}.");
        if let DeValue::Table(inner) = value.get_ref()
            && CALIBRATION_KEYS.iter().any(|k| k.starts_with(&section))
        {
            only_calibration_keys(inner, &path, fk)?;
            continue;
        }
        return Err(ConfigError::Invalid {
            origin: fk.origin_at(Spanned::span(key).start),
            key: path,
            message: format!(
                "not a calibration key: the calibration file may set only {} (the rest \
                 belongs in the config file)",
                CALIBRATION_KEYS.join(", ")
            ),
        });
    }
    Ok(())
}

/// Records every key's position and refuses keys the defaults do not have.
fn walk(
    table: &DeTable<'_>,
    prefix: &str,
    known: Option<&toml::Table>,
    spans: &mut BTreeMap<String, usize>,
    fk: &FileKeys,
) -> Result<(), ConfigError> {
    for (key, value) in table.iter() {
        let name: &str = key.get_ref();
        let path = if prefix.is_empty() {
            name.to_owned()
        } else {
            format!("{prefix}.{name}")
        };
        let start = Spanned::span(key).start;
        let known_value = match known {
            Some(k) => match k.get(name) {
                Some(v) => Some(v),
                None => {
                    return Err(ConfigError::UnknownKey {
                        origin: fk.origin_at(start),
                        key: path,
                        expected: k.keys().cloned().collect(),
                    });
                }
            },
            None => None,
        };
        spans.insert(path.clone(), start);
        if let Some(shape) = known_value {
            check_type(value, shape, &path, start, fk)?;
        }
        if let DeValue::Table(inner) = value.get_ref() {
            match known_value {
                Some(toml::Value::Table(t)) => walk(inner, &path, Some(t), spans, fk)?,
                // A table where the model has a plain value: the type error comes later
                // from deserialization, with this position.
                _ => walk(inner, &path, None, spans, fk)?,
            }
        }
    }
    Ok(())
}

/// The model's value of `key` (dotted) if it names one; otherwise the keys valid at the
/// level where it went wrong.
fn check_known<'a>(key: &str, defaults: &'a toml::Table) -> Result<&'a toml::Value, Vec<String>> {
    let mut table = defaults;
    let mut parts = key.split('.').peekable();
    while let Some(part) = parts.next() {
        match table.get(part) {
            Some(toml::Value::Table(t)) if parts.peek().is_some() => table = t,
            Some(v) if parts.peek().is_none() => return Ok(v),
            _ => return Err(table.keys().cloned().collect()),
        }
    }
    Err(table.keys().cloned().collect())
}

/// What a value of the model's shape must be written as, in words.
fn expected_type(shape: &toml::Value) -> &'static str {
    match shape {
        toml::Value::Integer(_) => "an integer",
        toml::Value::Float(_) => "a number",
        toml::Value::Boolean(_) => "true or false",
        toml::Value::String(_) => "a string",
        toml::Value::Array(_) => "an array",
        toml::Value::Table(_) => "a table",
        toml::Value::Datetime(_) => "a date",
    }
}

/// Refuses a file value whose TOML type is not the model's: the `config` crate would
/// otherwise convert it (2.7 and nan to an integer key as 3 and 0, 1e308 as u64::MAX,
/// `true` as 1, "yes" as true). An integer is a number too (`kp = 1`).
/// `at` is the offset an error points at: the key, or the element of a list.
fn check_type(
    value: &Spanned<DeValue<'_>>,
    shape: &toml::Value,
    key: &str,
    at: usize,
    fk: &FileKeys,
) -> Result<(), ConfigError> {
    let ok = match (value.get_ref(), shape) {
        (DeValue::Integer(_), toml::Value::Integer(_)) => true,
        (DeValue::Integer(_) | DeValue::Float(_), toml::Value::Float(_)) => true,
        (DeValue::Boolean(_), toml::Value::Boolean(_)) => true,
        (DeValue::String(_), toml::Value::String(_)) => true,
        (DeValue::Table(_), toml::Value::Table(_)) => true,
        (DeValue::Array(items), toml::Value::Array(model)) => {
            if let Some(element) = model.first() {
                for (n, item) in items.iter().enumerate() {
                    let item_key = format!("{key}[{n}]");
                    match (item.get_ref(), element) {
                        // Tables in a list (sim.obstacles): their keys' types; unknown keys
                        // are left to the model's own check.
                        (DeValue::Table(t), toml::Value::Table(shape)) => {
                            for (k, v) in t.iter() {
                                if let Some(s) = shape.get(k.get_ref().as_ref()) {
                                    let k_key = format!("{item_key}.{}", k.get_ref());
                                    check_type(v, s, &k_key, Spanned::span(k).start, fk)?;
                                }
                            }
                        }
                        _ => check_type(item, element, &item_key, item.span().start, fk)?,
                    }
                }
            }
            true
        }
        _ => false,
    };
    if ok {
        return Ok(());
    }
    let span = value.span();
    let raw = fk.text.get(span.start..span.end).unwrap_or("");
    let mut found: String = raw.lines().next().unwrap_or("").chars().take(40).collect();
    if found.len() < raw.len() {
        found.push('…');
    }
    Err(ConfigError::Invalid {
        origin: fk.origin_at(at),
        key: key.to_owned(),
        message: format!(
            "wrong type: expected {}, found {found}",
            expected_of(key, shape)
        ),
    })
}

/// What `key` of the model's shape takes, with its range when it has one: "an integer
/// (0 to 100)".
fn expected_of(key: &str, shape: &toml::Value) -> String {
    match bounds_of(key) {
        Some(b) => format!("{} ({})", expected_type(shape), b.expected()),
        None => expected_type(shape).to_owned(),
    }
}

/// True if the environment value cannot be the model's type exactly: an integer key takes
/// only an integer (the `config` crate would round "2.7", take "nan" as 0 and "1e308" as
/// u64::MAX), a number key any number (its range is checked later), a flag only `true` or
/// `false`.
fn env_type_error(value: &str, shape: &toml::Value) -> bool {
    let ok = match shape {
        // As the `config` crate parses: i64 first, then f64, then bool.
        toml::Value::Integer(_) => value.parse::<i64>().is_ok(),
        toml::Value::Float(_) => value.parse::<f64>().is_ok(),
        toml::Value::Boolean(_) => value.to_lowercase().parse::<bool>().is_ok(),
        _ => true,
    };
    !ok
}

fn from_config_error(e: config::ConfigError, locate: &dyn Fn(&str) -> Origin) -> ConfigError {
    match e {
        config::ConfigError::Type {
            unexpected,
            expected,
            key: Some(key),
            ..
        } => {
            // An integer that does not fit the key's Rust type (300 for a u8, -1 for a u64)
            // is out of the key's documented range, which says more than the type does.
            // (`config` does not export its `Unexpected`: read the number from its text,
            // "64-bit unsigned integer `300`".)
            let shown = unexpected.to_string();
            let int = shown
                .contains("integer")
                .then(|| shown.split('`').nth(1))
                .flatten()
                .and_then(|v| v.parse::<i128>().ok());
            let ranged = int.and_then(|v| {
                bounds_of(&key).and_then(|b| b.check(crate::leaves::Number::Int(v)).err())
            });
            ConfigError::Invalid {
                origin: locate(&key),
                message: ranged
                    .unwrap_or_else(|| format!("wrong type: expected {expected}, found {shown}")),
                key,
            }
        }
        config::ConfigError::At {
            error,
            key: Some(key),
            ..
        } => ConfigError::Invalid {
            origin: locate(&key),
            message: unknown_variant_message(&error).unwrap_or_else(|| error.to_string()),
            key,
        },
        other => ConfigError::Invalid {
            origin: Origin::Default,
            key: String::from("(config)"),
            message: other.to_string(),
        },
    }
}

/// The `config` crate's "enum Steering does not have variant constructor x" as a message that
/// lists the values the key accepts; `None` for any other error (or an enum not listed here,
/// which keeps the `config` crate's message).
fn unknown_variant_message(error: &config::ConfigError) -> Option<String> {
    let config::ConfigError::Message(message) = error else {
        return None;
    };
    let (name, value) = message
        .strip_prefix("enum ")?
        .split_once(" does not have variant constructor ")?;
    let (_, variants) = [
        enum_variants::<LogSink>(),
        enum_variants::<RangeSensorKind>(),
        enum_variants::<Medium>(),
        enum_variants::<Steering>(),
        enum_variants::<LocalizerInit>(),
        enum_variants::<FailsafeAction>(),
    ]
    .into_iter()
    .flatten()
    .find(|(n, _)| *n == name)?;
    let list: Vec<String> = variants.iter().map(|v| format!("{v:?}")).collect();
    Some(format!(
        "{} is not supported, expected one of {}",
        quote(value),
        list.join(", ")
    ))
}

/// The serde name of an enum and the values (serde names) of its variants, as its derived
/// `Deserialize` announces them; read by a deserializer that only records the announcement.
fn enum_variants<T: serde::de::DeserializeOwned>() -> Option<(&'static str, &'static [&'static str])>
{
    use serde::de::{self, Visitor};

    struct Probe;

    #[derive(Debug)]
    struct Announced(Option<(&'static str, &'static [&'static str])>);

    impl std::fmt::Display for Announced {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("enum probe")
        }
    }

    impl std::error::Error for Announced {}

    impl de::Error for Announced {
        fn custom<M: std::fmt::Display>(_: M) -> Self {
            Announced(None)
        }
    }

    impl<'de> de::Deserializer<'de> for Probe {
        type Error = Announced;

        fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Announced> {
            Err(Announced(None))
        }

        fn deserialize_enum<V: Visitor<'de>>(
            self,
            name: &'static str,
            variants: &'static [&'static str],
            _: V,
        ) -> Result<V::Value, Announced> {
            Err(Announced(Some((name, variants))))
        }

        serde::forward_to_deserialize_any! {
            bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf
            option unit unit_struct newtype_struct seq tuple tuple_struct map struct identifier
            ignored_any
        }
    }

    T::deserialize(Probe).err()?.0
}
