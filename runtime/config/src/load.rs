//! Loading: defaults, file and environment layered by the `config` crate, with the unknown-key
//! check and error locations added here.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use toml::Spanned;
use toml::de::{DeTable, DeValue};

use crate::error::{ConfigError, Origin};
use crate::model::{
    Config, FailsafeAction, LocalizerInit, LogSink, Medium, RangeSensorKind, Steering,
};

/// Prefix of the environment overrides: `PIPEBOT__SECTION__KEY`.
pub const ENV_PREFIX: &str = "PIPEBOT";
/// Environment variable naming the config file when `--config` is not given.
pub const ENV_CONFIG_PATH: &str = "PIPEBOT_CONFIG";
/// The installed configuration, used when neither `--config` nor `PIPEBOT_CONFIG` is given.
pub const DEFAULT_SYSTEM_CONFIG: &str = "/etc/pipebot/pipebot.toml";

/// A loaded, validated configuration and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    /// The effective configuration.
    pub config: Config,
    /// The file it was read from, if any.
    pub file: Option<PathBuf>,
    /// The calibration file layered over it, if one was named and exists.
    pub calibration: Option<PathBuf>,
}

impl Loaded {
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
        let defaults = toml::Table::try_from(Config::default())
            .expect("the default configuration serializes to a TOML table");

        let file_keys = match file {
            Some(path) => Some(read_file(path, &defaults)?),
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
            check_known(&key, &defaults).map_err(|expected| ConfigError::UnknownKey {
                origin: Origin::Env { var: var.clone() },
                key: key.clone(),
                expected,
            })?;
            env_vars.insert(key, var.clone());
            env_values.insert(var, value);
        }

        // The calibration file named by the layers so far (file, then environment).
        let calibration = {
            let named: Option<PathBuf> = build(&file_keys, None, &env_values)
                .ok()
                .and_then(|c| c.get_string("calibration.file").ok())
                .filter(|f| !f.is_empty())
                .map(PathBuf::from);
            match named {
                Some(f) => {
                    let base = file.and_then(Path::parent).unwrap_or(Path::new(""));
                    let path = if f.is_absolute() { f } else { base.join(f) };
                    if path.exists() {
                        Some(read_file(&path, &defaults)?)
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

        let layered = build(&file_keys, calibration.as_ref(), &env_values)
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
        Ok(Loaded {
            config,
            file: file.map(Path::to_path_buf),
            calibration: calibration.map(|c| c.path),
        })
    }

    /// The effective configuration as TOML (what `pipebot check-config` prints).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("the configuration serializes to TOML")
    }
}

/// Layers defaults, the file, the calibration file and the environment.
fn build(
    file: &Option<FileKeys>,
    calibration: Option<&FileKeys>,
    env: &config::Map<String, String>,
) -> Result<config::Config, config::ConfigError> {
    let mut builder = config::Config::builder().add_source(
        config::Config::try_from(&Config::default())
            .expect("the default configuration is representable"),
    );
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

fn read_file(path: &Path, defaults: &toml::Table) -> Result<FileKeys, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| match e.kind() {
        std::io::ErrorKind::NotFound => ConfigError::NotFound {
            path: path.to_path_buf(),
        },
        _ => ConfigError::Read {
            path: path.to_path_buf(),
            reason: e.to_string(),
        },
    })?;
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
    fk.spans = spans;
    Ok(fk)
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

/// Ok if `key` (dotted) names a value of the model; otherwise the keys valid at the level
/// where it went wrong.
fn check_known(key: &str, defaults: &toml::Table) -> Result<(), Vec<String>> {
    let mut table = defaults;
    let mut parts = key.split('.').peekable();
    while let Some(part) = parts.next() {
        match table.get(part) {
            Some(toml::Value::Table(t)) if parts.peek().is_some() => table = t,
            Some(_) if parts.peek().is_none() => return Ok(()),
            _ => return Err(table.keys().cloned().collect()),
        }
    }
    Err(table.keys().cloned().collect())
}

fn from_config_error(e: config::ConfigError, locate: &dyn Fn(&str) -> Origin) -> ConfigError {
    match e {
        config::ConfigError::Type {
            unexpected,
            expected,
            key: Some(key),
            ..
        } => ConfigError::Invalid {
            origin: locate(&key),
            message: format!("wrong type: expected {expected}, found {unexpected}"),
            key,
        },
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
        "{value:?} is not supported, expected one of {}",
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
