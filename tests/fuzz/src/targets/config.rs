//! The configuration: a TOML file with `PIPEBOT__…` environment variables over it
//! (`Config::load_with_env`), and the calibration file layered over `deploy/pipebot.toml`.

use std::path::PathBuf;

use pipebot_config::{CALIBRATION_KEYS, Config, MAX_CONFIG_FILE_BYTES};

use crate::engine::{Features, Target};
use crate::mutate::{INTERESTING_TEXT, Rng, toml_aware, toml_keys};

/// The shipped configuration.
pub const DEPLOY_CONFIG: &str = include_str!("../../../../deploy/pipebot.toml");

/// Marks where a config-env input's file ends and its environment begins; each line after it
/// is `NAME=VALUE`.
pub const ENV_MARK: &str = "\n#@env\n";

/// Dotted key paths (`link.port`) of a TOML text, from its `[section]` and `key =` lines.
pub fn dotted_keys(text: &str) -> Vec<String> {
    let mut section = String::new();
    let mut out: Vec<String> = Vec::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        if let Some(h) = line.strip_prefix('[') {
            section = h.trim_matches(|c| c == '[' || c == ']').trim().to_owned();
        } else if let Some((k, _)) = line.split_once('=') {
            let k = k.trim();
            let path = if section.is_empty() {
                k.to_owned()
            } else {
                format!("{section}.{k}")
            };
            if !k.is_empty() && !out.contains(&path) {
                out.push(path);
            }
        }
    }
    out
}

/// Every key of the configuration (from the compiled-in defaults, as `check-config` prints
/// them), dotted.
pub fn config_keys() -> Vec<String> {
    dotted_keys(&Config::default().to_toml())
}

/// Longest error line an operator may be shown, bytes: the longest list of a section's keys
/// (an unknown key's "expected one of") and a string value of the longest accepted length
/// (4096 bytes) fit; a quoted value of any length does not (a 1 MB value echoed whole is one
/// line, but not one an operator or journald's 48 KiB line limit can take).
pub const MAX_ERROR_BYTES: usize = 8192;

/// A configuration problem an operator is shown: one non-empty line of at most
/// [`MAX_ERROR_BYTES`].
fn check_error(text: &str) -> Result<(), String> {
    if text.trim().is_empty() {
        return Err("an empty configuration error".to_owned());
    }
    if text.contains('\n') {
        return Err(format!("a configuration error of several lines: {text:?}"));
    }
    if text.len() > MAX_ERROR_BYTES {
        return Err(format!(
            "a configuration error of {} bytes: {}…",
            text.len(),
            text.chars().take(160).collect::<String>()
        ));
    }
    Ok(())
}

/// Issue 18: no NaN or infinity ever enters the configuration.
fn check_finite(config: &Config) -> Result<(), String> {
    fn walk(v: &toml::Value, path: &mut String) -> Result<(), String> {
        match v {
            toml::Value::Float(f) if !f.is_finite() => Err(format!("{path} = {f} was taken")),
            toml::Value::Array(a) => a.iter().try_for_each(|x| walk(x, path)),
            toml::Value::Table(t) => t.iter().try_for_each(|(k, x)| {
                let len = path.len();
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(k);
                let r = walk(x, path);
                path.truncate(len);
                r
            }),
            _ => Ok(()),
        }
    }
    let value =
        toml::Value::try_from(config).map_err(|e| format!("config does not serialize: {e}"))?;
    walk(&value, &mut String::new())
}

/// Loads `file` with `env`; the outcome's shape becomes a feature. The configuration when
/// it loads.
fn load(
    file: &std::path::Path,
    env: Vec<(String, String)>,
    features: &mut Features,
) -> Result<Option<Config>, String> {
    match Config::load_with_env(Some(file), env) {
        Ok(loaded) => {
            features.add("ok", u64::from(loaded.calibration.is_some()));
            check_finite(&loaded.config)?;
            Ok(Some(loaded.config))
        }
        Err(e) => {
            let text = e.to_string();
            // The message without the path and position, which every input shares.
            let shape = text
                .split_once(": ")
                .map_or(text.as_str(), |(_, rest)| rest);
            features.add_text("err", shape);
            check_error(&text)?;
            Ok(None)
        }
    }
}

/// Dotted paths (array elements as `key[i]`) where `a` and `b` differ.
fn differing(a: &toml::Value, b: &toml::Value, path: &mut String, out: &mut Vec<String>) {
    match (a, b) {
        (toml::Value::Table(x), toml::Value::Table(y)) => {
            for (k, vb) in y {
                let len = path.len();
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(k);
                match x.get(k) {
                    Some(va) => differing(va, vb, path, out),
                    None => out.push(path.clone()),
                }
                path.truncate(len);
            }
        }
        (toml::Value::Array(x), toml::Value::Array(y)) if x.len() == y.len() => {
            for (i, (va, vb)) in x.iter().zip(y).enumerate() {
                let len = path.len();
                path.push_str(&format!("[{i}]"));
                differing(va, vb, path, out);
                path.truncate(len);
            }
        }
        _ if a != b => out.push(path.clone()),
        _ => {}
    }
}

fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pipebot-fuzz-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("the fuzz scratch directory can be created");
    dir
}

/// The configuration file with environment variables.
#[derive(Debug)]
pub struct ConfigEnv {
    file: PathBuf,
    keys: Vec<Vec<u8>>,
    env_names: Vec<String>,
}

impl ConfigEnv {
    /// The target, with its scratch file in the temporary directory.
    pub fn new() -> Self {
        let file = scratch_dir("config-env").join("pipebot.toml");
        let dotted = config_keys();
        let mut keys = toml_keys(&[DEPLOY_CONFIG]);
        keys.extend(dotted.iter().map(|k| k.as_bytes().to_vec()));
        let env_names = dotted
            .iter()
            .map(|k| format!("PIPEBOT__{}", k.to_ascii_uppercase().replace('.', "__")))
            .collect();
        Self {
            file,
            keys,
            env_names,
        }
    }
}

impl Default for ConfigEnv {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for ConfigEnv {
    fn drop(&mut self) {
        if let Some(dir) = self.file.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

/// Splits an input into the file's text and its environment.
fn split_env(input: &[u8]) -> (&[u8], Vec<(String, String)>) {
    let mark = ENV_MARK.as_bytes();
    let Some(at) = input.windows(mark.len()).position(|w| w == mark) else {
        return (input, Vec::new());
    };
    let env = input[at + mark.len()..]
        .split(|&b| b == b'\n')
        .filter(|l| !l.is_empty())
        .map(|l| {
            let l = String::from_utf8_lossy(l);
            match l.split_once('=') {
                Some((k, v)) => (k.to_owned(), v.to_owned()),
                None => (l.into_owned(), String::new()),
            }
        })
        .collect();
    (&input[..at], env)
}

impl Target for ConfigEnv {
    fn name(&self) -> &'static str {
        "config-env"
    }

    fn seeds(&self) -> Vec<Vec<u8>> {
        let with_env = |text: &str, env: &[&str]| {
            let mut s = text.to_owned();
            s.push_str(ENV_MARK);
            for e in env {
                s.push_str(e);
                s.push('\n');
            }
            s.into_bytes()
        };
        // A file just over the loader's 1 MiB limit: refused before it is parsed.
        let mut big = DEPLOY_CONFIG.to_owned();
        while big.len() <= 1 << 20 {
            big.push_str("# padding to one byte over the limit\n");
        }
        vec![
            big.into_bytes(),
            DEPLOY_CONFIG.as_bytes().to_vec(),
            Config::default().to_toml().into_bytes(),
            Vec::new(),
            with_env("", &["PIPEBOT__LINK__PORT=/dev/ttyACM1"]),
            with_env(
                DEPLOY_CONFIG,
                &[
                    "PIPEBOT__WATCHDOG__MAX_ATTEMPTS=nan",
                    "PIPEBOT__ATTITUDE__KP=1e308",
                ],
            ),
            with_env(
                "[link]\nbaud = 1000000\n",
                &["PIPEBOT__SIM__ACTUATION_DELAY_S=-inf", "PIPEBOT__NOPE=1"],
            ),
            with_env(
                "[motor]\narm_without_watchdog = true\n",
                &["PIPEBOT__CALIBRATION__FILE=calibration.toml"],
            ),
        ]
    }

    fn dictionary(&self) -> Vec<Vec<u8>> {
        let mut d = self.keys.clone();
        d.push(ENV_MARK.as_bytes().to_vec());
        d
    }

    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, _dict: &[Vec<u8>]) -> bool {
        if rng.one_in(3) {
            // An environment variable: a real key (or a near miss) with a hostile value.
            let mark = ENV_MARK.as_bytes();
            if !data.windows(mark.len()).any(|w| w == mark) {
                data.extend_from_slice(mark);
            }
            let mut name = rng.pick(&self.env_names).clone();
            match rng.below(8) {
                0 => name.push('X'),
                1 => name = name.to_ascii_lowercase(),
                2 => name = name.replace("__", "_"),
                3 => {
                    name = rng
                        .pick(&[
                            "PIPEBOT__",
                            "PIPEBOT____",
                            "PIPEBOT__LINK",
                            "PIPEBOT__LINK__PORT__X",
                        ])
                        .to_string()
                }
                _ => {}
            }
            let value = if rng.one_in(6) {
                let n = rng.below(40);
                (0..n)
                    .map(|_| char::from(b' ' + (rng.next_u64() % 95) as u8))
                    .collect()
            } else {
                rng.pick(INTERESTING_TEXT).to_string()
            };
            data.extend_from_slice(format!("{name}={value}\n").as_bytes());
            return true;
        }
        toml_aware(rng, data, &self.keys, self.max_len());
        true
    }

    /// The loader reads files of up to [`MAX_CONFIG_FILE_BYTES`].
    fn grow_to(&self) -> usize {
        MAX_CONFIG_FILE_BYTES as usize
    }

    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        let (text, env) = split_env(input);
        std::fs::write(&self.file, text).map_err(|e| format!("scratch file: {e}"))?;
        load(&self.file, env, features).map(|_| ())
    }

    /// The `config` crate holds the defaults, the file and every layer as trees of owned
    /// values: about 330 kB for the defaults plus up to 112 bytes per byte of text measured
    /// (an array of 1 MiB of `1,`: 117 MB, before its length is refused).
    fn alloc_bound(&self, len: usize) -> usize {
        CONFIG_ALLOC_BASE + CONFIG_ALLOC_PER_BYTE * len
    }
}

/// Constant part of the configuration's allocation bound, bytes.
pub const CONFIG_ALLOC_BASE: usize = 1 << 20;
/// Bytes allocated at most per byte of configuration text.
pub const CONFIG_ALLOC_PER_BYTE: usize = 128;

/// The calibration file (`calibration.file`, written by `pipebot calibrate`), layered over the
/// shipped configuration.
#[derive(Debug)]
pub struct Calibration {
    config: PathBuf,
    calibration: PathBuf,
    keys: Vec<Vec<u8>>,
    /// The shipped configuration without a calibration file, as TOML values.
    base: toml::Value,
}

impl Calibration {
    /// The target, with the shipped configuration in a scratch directory.
    pub fn new() -> Self {
        let dir = scratch_dir("calibration");
        let config = dir.join("pipebot.toml");
        std::fs::write(&config, DEPLOY_CONFIG).expect("the scratch config can be written");
        let calibration = dir.join("calibration.toml");
        let _ = std::fs::remove_file(&calibration);
        let base = Config::load_with_env(Some(&config), Vec::new())
            .map(|l| toml::Value::try_from(&l.config).expect("the configuration serializes"))
            .expect("the shipped configuration loads");
        let mut keys = toml_keys(&[DEPLOY_CONFIG]);
        keys.extend(config_keys().into_iter().map(String::into_bytes));
        Self {
            config,
            calibration,
            keys,
            base,
        }
    }
}

impl Default for Calibration {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for Calibration {
    fn drop(&mut self) {
        if let Some(dir) = self.config.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

impl Target for Calibration {
    fn name(&self) -> &'static str {
        "calibration"
    }

    fn seeds(&self) -> Vec<Vec<u8>> {
        let ok = pipebot::calibrate::Calibration {
            polarity: [1, -1, 1],
            faults: [None, None, None],
            counts: [[410, 3, -2], [1, -398, 0], [0, 2, 405]],
            gyro_bias_rad_s: [0.0012, -0.0031, 0.0004],
            gravity_m_s2: [0.12, -0.05, 9.79],
            mounting_rpy_deg: [0.7, -0.3, 0.0],
        };
        let faulty = pipebot::calibrate::Calibration {
            polarity: [1, 1, -1],
            faults: [
                None,
                Some("drives wheel 3".to_owned()),
                Some("no counts".to_owned()),
            ],
            ..ok.clone()
        };
        vec![
            ok.to_toml("2026-12-24 07:00 UTC").into_bytes(),
            faulty.to_toml("2026-12-24 07:00 UTC").into_bytes(),
            Vec::new(),
            b"[motor]\narm_without_watchdog = true\n".to_vec(),
            b"[link]\nport = \"/dev/null\"\n".to_vec(),
        ]
    }

    fn dictionary(&self) -> Vec<Vec<u8>> {
        self.keys.clone()
    }

    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, _dict: &[Vec<u8>]) -> bool {
        toml_aware(rng, data, &self.keys, self.max_len());
        true
    }

    /// The loader reads files of up to [`MAX_CONFIG_FILE_BYTES`].
    fn grow_to(&self) -> usize {
        MAX_CONFIG_FILE_BYTES as usize
    }

    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        std::fs::write(&self.calibration, input).map_err(|e| format!("scratch file: {e}"))?;
        let Some(config) = load(&self.config, Vec::new(), features)? else {
            return Ok(());
        };
        // Issue 18: the calibration file may set calibration keys only.
        let value = toml::Value::try_from(&config).map_err(|e| format!("no TOML: {e}"))?;
        let mut changed = Vec::new();
        differing(&self.base, &value, &mut String::new(), &mut changed);
        match changed.iter().find(|k| {
            !CALIBRATION_KEYS
                .iter()
                .any(|c| k.as_str() == *c || k.starts_with(&format!("{c}[")))
        }) {
            Some(k) => Err(format!(
                "the calibration file changed {k}, not a calibration key"
            )),
            None => Ok(()),
        }
    }

    /// As the configuration's: the calibration file is one more layer of the same kind.
    fn alloc_bound(&self, len: usize) -> usize {
        CONFIG_ALLOC_BASE + CONFIG_ALLOC_PER_BYTE * (len + DEPLOY_CONFIG.len())
    }
}
