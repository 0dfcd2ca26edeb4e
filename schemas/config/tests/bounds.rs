//! Bounds of every input the configuration reads: integer keys take only integers, every
//! numeric key has a finite documented range, files are regular and small, the calibration
//! file sets calibration keys only, and bench-only keys are reported with their layer.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use pipebot_config::{
    BOUNDS, BenchOnlyKind, CALIBRATION_KEYS, Config, ConfigError, MAX_CONFIG_FILE_BYTES, Origin,
    schema_sample,
};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn file_with(text: &str) -> tempfile::NamedTempFile {
    let mut f = tempfile::Builder::new().suffix(".toml").tempfile().unwrap();
    f.write_all(text.as_bytes()).unwrap();
    f
}

fn load_text(text: &str) -> (Result<Config, ConfigError>, String) {
    let f = file_with(text);
    let r = Config::load_with_env(Some(f.path()), Vec::new()).map(|l| l.config);
    (r, f.path().display().to_string())
}

fn env_err(var: &str, value: &str) -> String {
    Config::load_with_env(None, vec![(var.to_owned(), value.to_owned())])
        .map(|l| l.config)
        .expect_err(&format!("{var}={value} should be refused"))
        .to_string()
}

/// A numeric leaf of the model: its dotted key and where it sits in the TOML table.
#[derive(Debug, Clone)]
struct Leaf {
    key: String,
    /// Table keys, then `Some(index)` for an array element.
    path: Vec<Step>,
    integer: bool,
}

#[derive(Debug, Clone)]
enum Step {
    Key(String),
    Index(usize),
}

fn walk(value: &toml::Value, key: &str, path: &mut Vec<Step>, out: &mut Vec<Leaf>) {
    match value {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let child = if key.is_empty() {
                    k.clone()
                } else {
                    format!("{key}.{k}")
                };
                path.push(Step::Key(k.clone()));
                walk(v, &child, path, out);
                path.pop();
            }
        }
        toml::Value::Array(a) => {
            assert!(
                !a.is_empty(),
                "{key}: an empty list in schema_sample(): give it one element so its elements \
                 are checked too"
            );
            for (n, v) in a.iter().enumerate() {
                path.push(Step::Index(n));
                walk(v, &format!("{key}[{n}]"), path, out);
                path.pop();
            }
        }
        toml::Value::Integer(_) | toml::Value::Float(_) => out.push(Leaf {
            key: key.to_owned(),
            path: path.clone(),
            integer: matches!(value, toml::Value::Integer(_)),
        }),
        _ => {}
    }
}

/// Every numeric key of the model (array elements included), from the serialized sample.
fn numeric_leaves() -> (toml::Value, Vec<Leaf>) {
    let table = toml::Value::try_from(schema_sample()).unwrap();
    let mut out = Vec::new();
    walk(&table, "", &mut Vec::new(), &mut out);
    (table, out)
}

fn set(table: &toml::Value, leaf: &Leaf, value: toml::Value) -> toml::Value {
    let mut t = table.clone();
    let mut at = &mut t;
    for step in &leaf.path {
        at = match step {
            Step::Key(k) => at.get_mut(k.as_str()).unwrap(),
            Step::Index(n) => at.get_mut(*n).unwrap(),
        };
    }
    *at = value;
    t
}

/// The environment variable of a scalar key (`watchdog.max_attempts` →
/// `PIPEBOT__WATCHDOG__MAX_ATTEMPTS`); `None` for array elements.
fn env_var(leaf: &Leaf) -> Option<String> {
    (!leaf.key.contains('['))
        .then(|| format!("PIPEBOT__{}", leaf.key.replace('.', "__").to_uppercase()))
}

#[test]
fn the_sample_of_every_key_is_valid() {
    schema_sample().validate().unwrap();
    let (_, leaves) = numeric_leaves();
    assert!(leaves.len() > 150, "{} numeric keys", leaves.len());
}

#[test]
fn every_float_key_refuses_nan_infinity_and_1e308_naming_the_key() {
    let (table, leaves) = numeric_leaves();
    let mut checked = 0;
    for leaf in leaves.iter().filter(|l| !l.integer) {
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e308, -1e308] {
            let text = toml::to_string(&set(&table, leaf, toml::Value::Float(bad))).unwrap();
            let (r, path) = load_text(&text);
            let msg = r
                .map(|_| ())
                .expect_err(&format!("{} = {bad} accepted", leaf.key))
                .to_string();
            assert!(
                msg.starts_with(&path) && msg.contains(&format!(": {}: ", leaf.key)),
                "{} = {bad}: {msg}",
                leaf.key
            );
            assert!(
                msg.contains("is out of range, expected"),
                "{} = {bad}: {msg}",
                leaf.key
            );
            assert_eq!(msg.lines().count(), 1, "{msg}");
            checked += 1;
        }
        if let Some(var) = env_var(leaf) {
            for bad in ["nan", "inf", "-inf", "1e308"] {
                let msg = env_err(&var, bad);
                assert!(
                    msg.starts_with(&format!("environment variable {var}: {}: ", leaf.key))
                        && msg.contains("is out of range, expected"),
                    "{var}={bad}: {msg}"
                );
            }
        }
    }
    assert!(checked > 100 * 5, "{checked}");
}

#[test]
fn integer_keys_take_only_integers_from_the_file_and_the_environment() {
    let (table, leaves) = numeric_leaves();
    for leaf in leaves.iter().filter(|l| l.integer) {
        for bad in [
            toml::Value::Float(2.7),
            toml::Value::Float(f64::NAN),
            toml::Value::Float(1e308),
            toml::Value::Float(3.0),
            toml::Value::Boolean(true),
            toml::Value::String("3".into()),
        ] {
            let text = toml::to_string(&set(&table, leaf, bad.clone())).unwrap();
            let (r, path) = load_text(&text);
            let msg = r
                .map(|_| ())
                .expect_err(&format!("{} = {bad} accepted", leaf.key))
                .to_string();
            let range = pipebot_config::bounds_of(&leaf.key).unwrap().expected();
            assert!(
                msg.starts_with(&path)
                    && msg.contains(&format!(
                        ": {}: wrong type: expected an integer ({range}), found ",
                        leaf.key
                    )),
                "{} = {bad}: {msg}",
                leaf.key
            );
        }
        if let Some(var) = env_var(leaf) {
            for bad in ["nan", "2.7", "1e308", "3.0", "true", "", "0x10"] {
                let msg = env_err(&var, bad);
                let range = pipebot_config::bounds_of(&leaf.key).unwrap().expected();
                assert_eq!(
                    msg,
                    format!(
                        "environment variable {var}: {}: wrong type: expected an integer \
                         ({range}), found {bad:?}",
                        leaf.key
                    )
                );
            }
        }
    }
    // The issue's example: no recovery attempt left by a typo.
    let msg = env_err("PIPEBOT__WATCHDOG__MAX_ATTEMPTS", "nan");
    assert_eq!(
        msg,
        "environment variable PIPEBOT__WATCHDOG__MAX_ATTEMPTS: watchdog.max_attempts: wrong type: \
         expected an integer (0 to 100), found \"nan\""
    );
    let (r, path) = load_text("[watchdog]\n\nmax_attempts = 2.7\n");
    assert_eq!(
        r.unwrap_err().to_string(),
        format!(
            "{path}:3:1: watchdog.max_attempts: wrong type: expected an integer (0 to 100), found 2.7"
        )
    );
    let (r, path) = load_text("[motor]\npolarity = [1, -1.0, 1]\n");
    assert_eq!(
        r.unwrap_err().to_string(),
        format!(
            "{path}:2:16: motor.polarity[1]: wrong type: expected an integer (-1 to 1), found -1.0"
        )
    );
}

#[test]
fn every_integer_key_has_a_range_and_refuses_the_extremes_naming_the_key() {
    let (table, leaves) = numeric_leaves();
    for leaf in leaves.iter().filter(|l| l.integer) {
        for bad in [i64::MIN, -1_000_000_000_000, 1_000_000_000_000_000_000] {
            // Keys whose range reaches i64::MAX (the seeds) take every positive value.
            let b = pipebot_config::bounds_of(&leaf.key).unwrap();
            if bad > 0 && b.max == pipebot_config::Limit::Incl(i64::MAX as f64) {
                continue;
            }
            let text = toml::to_string(&set(&table, leaf, toml::Value::Integer(bad))).unwrap();
            let (r, path) = load_text(&text);
            let msg = r
                .map(|_| ())
                .expect_err(&format!("{} = {bad} accepted", leaf.key))
                .to_string();
            assert!(
                msg.starts_with(&path)
                    && msg.contains(&format!(": {}: {bad}", leaf.key))
                    && msg.contains(" is out of range, expected "),
                "{} = {bad}: {msg}",
                leaf.key
            );
            assert_eq!(msg.lines().count(), 1, "{msg}");
        }
    }
    // Beyond the key's Rust type too: the range, not the type, is what the operator reads.
    let (r, path) = load_text("[imu]\ni2c_address = 300\n");
    assert_eq!(
        r.unwrap_err().to_string(),
        format!("{path}:2:1: imu.i2c_address: 300 is out of range, expected 104 to 105")
    );
}

#[test]
fn every_numeric_key_has_exactly_one_finite_range_and_no_range_is_stale() {
    let (_, leaves) = numeric_leaves();
    for leaf in &leaves {
        let b = pipebot_config::bounds_of(&leaf.key)
            .unwrap_or_else(|| panic!("{}: no range in BOUNDS", leaf.key));
        for end in [b.min, b.max] {
            let (pipebot_config::Limit::Incl(v) | pipebot_config::Limit::Excl(v)) = end;
            assert!(v.is_finite(), "{}: {end:?}", b.key);
        }
        assert!(!b.why.is_empty(), "{}: give the reason", b.key);
    }
    for b in BOUNDS {
        assert_eq!(
            BOUNDS.iter().filter(|o| o.key == b.key).count(),
            1,
            "{} listed twice",
            b.key
        );
        assert!(
            leaves
                .iter()
                .any(|l| pipebot_config::bounds_of(&l.key).is_some_and(|x| x.key == b.key)),
            "{}: in BOUNDS but not a numeric key of the model",
            b.key
        );
    }
}

/// The table of docs/configuration-bounds.md, one row per key of [`BOUNDS`].
fn bounds_table() -> String {
    let mut t = String::from("| key | range | why |\n|---|---|---|\n");
    for b in BOUNDS {
        t.push_str(&format!("| `{}` | {} | {} |\n", b.key, b.expected(), b.why));
    }
    t
}

/// Prints the table for docs/configuration-bounds.md:
/// `cargo test -p pipebot-config --test bounds -- --ignored --nocapture print_bounds_table`.
#[test]
#[ignore = "prints the documentation's table"]
fn print_bounds_table() {
    print!("{}", bounds_table());
}

#[test]
fn the_bounds_document_lists_every_range() {
    let doc = std::fs::read_to_string(repo().join("docs/configuration-bounds.md")).unwrap();
    for b in pipebot_config::LIST_BOUNDS {
        let row = format!("| `{}` | {} entries | {} |", b.key, b.max, b.why);
        assert!(
            doc.contains(&row),
            "docs/configuration-bounds.md lacks the row {row:?}"
        );
    }
    for b in BOUNDS {
        let row = format!("| `{}` | {} |", b.key, b.expected());
        assert!(
            doc.contains(&row),
            "docs/configuration-bounds.md lacks the row {row:?}; its table is:\n{}",
            bounds_table()
        );
    }
}

#[test]
fn every_shipped_config_is_within_the_ranges() {
    let deploy = repo().join("deploy/pipebot.toml");
    Config::load_with_env(Some(&deploy), Vec::new()).unwrap();
    // The values the repository's tests set through the environment.
    for (var, value) in [
        ("PIPEBOT__SUPERVISOR__MAX_RESTARTS", "1"),
        ("PIPEBOT__SUPERVISOR__RETRY_BACKOFF_MAX_MS", "400"),
        ("PIPEBOT__SIM__FAULT_FAIL_AFTER_S", "12"),
        ("PIPEBOT__SIM__FAULT_HANG_AFTER_S", "8"),
        ("PIPEBOT__SIM__FAULT_HANG_CONTROL_AFTER_S", "3"),
        ("PIPEBOT__SIM__FAULT_COMPONENT", "navigation"),
        ("PIPEBOT__REALTIME__ENABLED", "true"),
        ("PIPEBOT__RECORDER__ENABLED", "true"),
    ] {
        Config::load_with_env(Some(&deploy), vec![(var.to_owned(), value.to_owned())])
            .unwrap_or_else(|e| panic!("{var}={value}: {e}"));
    }
}

#[test]
fn a_1e308_gain_is_refused_instead_of_giving_a_nan_attitude() {
    let (r, path) = load_text("[attitude]\nkp = 1e308\n");
    assert_eq!(
        r.unwrap_err().to_string(),
        format!("{path}:2:1: attitude.kp: 1e308 rad/s is out of range, expected 0 to 50 rad/s")
    );
    for (key, bad) in [
        ("inertia_error_fraction", "nan"),
        ("inertia_error_fraction", "-inf"),
        ("actuation_delay_s", "inf"),
        ("actuation_delay_s", "-0.1"),
        ("fault_hang_control_after_s", "nan"),
        ("fault_hang_control_after_s", "-1.0"),
    ] {
        let (r, _) = load_text(&format!("[sim]\n{key} = {bad}\n"));
        let msg = r.unwrap_err().to_string();
        assert!(msg.contains(&format!(": sim.{key}: ")), "{msg}");
    }
}

/// Runs `f` on a thread and gives its result, or `None` if it has not finished after a
/// minute (a hang; the loads here take milliseconds).
fn within_a_minute<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Option<T> {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(Duration::from_secs(60)).ok()
}

fn peak_rss_kib() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap()
}

#[test]
fn a_fifo_a_device_and_a_directory_are_refused_without_reading() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipebot.toml");
    mkfifo(&fifo);
    let f = fifo.clone();
    let msg = within_a_minute(move || Config::load_with_env(Some(&f), Vec::new()).map(|_| ()))
        .expect("loading a FIFO hangs")
        .unwrap_err()
        .to_string();
    assert_eq!(
        msg,
        format!(
            "{}: cannot read config file: not a regular file (a FIFO); expected a TOML file",
            fifo.display()
        )
    );
    let msg = within_a_minute(|| {
        Config::load_with_env(Some(Path::new("/dev/zero")), Vec::new()).map(|_| ())
    })
    .expect("loading /dev/zero hangs")
    .unwrap_err()
    .to_string();
    assert_eq!(
        msg,
        "/dev/zero: cannot read config file: not a regular file (a character device); expected a TOML file"
    );
    let msg = Config::load_with_env(Some(dir.path()), Vec::new())
        .unwrap_err()
        .to_string();
    assert!(
        msg.ends_with("not a regular file (a directory); expected a TOML file"),
        "{msg}"
    );
}

fn mkfifo(path: &Path) {
    let status = std::process::Command::new("mkfifo")
        .arg(path)
        .status()
        .unwrap();
    assert!(status.success());
}

#[test]
fn a_huge_sparse_file_is_refused_from_its_size_before_reading() {
    let dir = tempfile::tempdir().unwrap();
    let big = dir.path().join("pipebot.toml");
    let f = std::fs::File::create(&big).unwrap();
    f.set_len(1 << 30).unwrap();
    drop(f);
    let msg = Config::load_with_env(Some(&big), Vec::new())
        .unwrap_err()
        .to_string();
    assert_eq!(
        msg,
        format!(
            "{}: cannot read config file: 1073741824 bytes is larger than the 1048576 bytes \
             (1 MiB) a config file may have",
            big.display()
        )
    );
    // Nothing of it was read (before: 2.1 GB resident before the syntax error).
    assert!(
        peak_rss_kib() < 512 * 1024,
        "peak RSS {} KiB",
        peak_rss_kib()
    );
    // The limit itself is allowed: a file of exactly 1 MiB (a long comment) loads.
    let mut text = String::from("[link]\nport = \"/dev/ttyACM0\"\n#");
    text.push_str(&"x".repeat(MAX_CONFIG_FILE_BYTES as usize - text.len() - 1));
    text.push('\n');
    assert_eq!(text.len() as u64, MAX_CONFIG_FILE_BYTES);
    let (r, _) = load_text(&text);
    assert_eq!(r.unwrap().link.port, "/dev/ttyACM0");
    text.push('\n');
    let (r, path) = load_text(&text);
    assert_eq!(
        r.unwrap_err().to_string(),
        format!(
            "{path}: cannot read config file: 1048577 bytes is larger than the 1048576 bytes \
             (1 MiB) a config file may have"
        )
    );
}

/// A config file naming `cal.toml` in `dir`, with the calibration file's text.
fn with_calibration(dir: &Path, cal: &str) -> (PathBuf, PathBuf) {
    let main = dir.join("pipebot.toml");
    std::fs::write(&main, "[calibration]\nfile = \"cal.toml\"\n").unwrap();
    let cal_path = dir.join("cal.toml");
    std::fs::write(&cal_path, cal).unwrap();
    (main, cal_path)
}

#[test]
fn the_calibration_file_sets_calibration_keys_only() {
    let dir = tempfile::tempdir().unwrap();
    // What `pipebot calibrate` writes (runtime/src/calibrate.rs) loads.
    let (main, _) = with_calibration(
        dir.path(),
        "# Written by `pipebot calibrate`.\n\n[motor]\npolarity = [1, -1, 1]\n\
         encoder_polarity = [1, 1, 1]\nwiring_fault = [false, false, false]\n\n[imu]\n\
         mounting_rpy_deg = [0.50, -1.25, 0.00]\n",
    );
    let l = Config::load_with_env(Some(&main), Vec::new()).unwrap();
    assert_eq!(l.config.motor.polarity, [1, -1, 1]);
    assert_eq!(l.config.imu.mounting_rpy_deg, [0.5, -1.25, 0.0]);
    let list = CALIBRATION_KEYS.join(", ");
    for (text, line, key) in [
        (
            "[motor]\narm_without_watchdog = true\n",
            "2:1",
            "motor.arm_without_watchdog",
        ),
        ("[watchdog]\nmanual = true\n", "1:2", "watchdog"),
        (
            "[motor]\npolarity = [1, 1, 1]\nmax_duty = 0.5\n",
            "3:1",
            "motor.max_duty",
        ),
        ("[link]\nport = \"/dev/ttyS0\"\n", "1:2", "link"),
        ("calibration.file = \"other.toml\"\n", "1:1", "calibration"),
    ] {
        let (main, cal) = with_calibration(dir.path(), text);
        let msg = Config::load_with_env(Some(&main), Vec::new())
            .unwrap_err()
            .to_string();
        assert_eq!(
            msg,
            format!(
                "{}:{line}: {key}: not a calibration key: the calibration file may set only \
                 {list} (the rest belongs in the config file)",
                cal.display()
            ),
            "{text}"
        );
    }
    // The same size and type limits as the config file, naming the calibration file.
    let (main, cal) = with_calibration(dir.path(), "");
    std::fs::File::create(&cal)
        .unwrap()
        .set_len(MAX_CONFIG_FILE_BYTES + 1)
        .unwrap();
    let msg = Config::load_with_env(Some(&main), Vec::new())
        .unwrap_err()
        .to_string();
    assert!(
        msg.starts_with(&format!(
            "{}: cannot read calibration file: 1048577 bytes",
            cal.display()
        )),
        "{msg}"
    );
    std::fs::remove_file(&cal).unwrap();
    mkfifo(&cal);
    let msg = within_a_minute(move || Config::load_with_env(Some(&main), Vec::new()).map(|_| ()))
        .expect("a FIFO as calibration file hangs")
        .unwrap_err()
        .to_string();
    assert_eq!(
        msg,
        format!(
            "{}: cannot read calibration file: not a regular file (a FIFO); expected a TOML file",
            cal.display()
        )
    );
}

#[test]
fn bench_only_keys_are_reported_with_their_layer() {
    let none = Config::load_with_env(None, Vec::new()).unwrap();
    assert!(none.bench_only_keys().is_empty());
    // The installed file spells them out with their safe values: nothing to report.
    let deploy = repo().join("deploy/pipebot.toml");
    let robot = Config::load_with_env(Some(&deploy), Vec::new()).unwrap();
    assert!(
        robot.bench_only_keys().is_empty(),
        "{:?}",
        robot.bench_only_keys()
    );

    let f = file_with("[link]\nport = \"/dev/x\"\n[motor]\narm_without_watchdog = true\n");
    let l = Config::load_with_env(
        Some(f.path()),
        vec![
            ("PIPEBOT__WATCHDOG__MANUAL".to_owned(), "true".to_owned()),
            (
                "PIPEBOT__SIM__FAULT_COMPONENT".to_owned(),
                "navigation".to_owned(),
            ),
        ],
    )
    .unwrap();
    let keys = l.bench_only_keys();
    let summary: Vec<(&str, String, BenchOnlyKind)> = keys
        .iter()
        .map(|k| (k.key, k.origin.to_string(), k.kind))
        .collect();
    assert_eq!(
        summary,
        vec![
            (
                "motor.arm_without_watchdog",
                format!("{}:4:1", f.path().display()),
                BenchOnlyKind::Bench
            ),
            (
                "watchdog.manual",
                "environment variable PIPEBOT__WATCHDOG__MANUAL".to_owned(),
                BenchOnlyKind::Bench
            ),
            (
                "sim.fault_component",
                "environment variable PIPEBOT__SIM__FAULT_COMPONENT".to_owned(),
                BenchOnlyKind::TestFault
            ),
        ]
    );
    assert!(matches!(keys[1].origin, Origin::Env { .. }));

    // Outside systemd: one warning per key, naming it and its layer.
    let warnings = l.bench_only_check(Vec::<(String, String)>::new()).unwrap();
    assert_eq!(warnings.len(), 3, "{warnings:?}");
    assert_eq!(
        warnings[0],
        format!(
            "BENCH-ONLY KEY {}:4:1: motor.arm_without_watchdog = true: the motors arm with no \
             watchdog on pipebot/safety, so a dead watchdog is not caught; never on a robot in a \
             pipe (refused under systemd)",
            f.path().display()
        )
    );
    // Under systemd (either variable): refused, naming the key, its layer and the variable.
    for var in ["INVOCATION_ID", "NOTIFY_SOCKET"] {
        let e = l
            .bench_only_check(vec![(var.to_owned(), "x".to_owned())])
            .unwrap_err();
        assert_eq!(
            e,
            format!(
                "{}:4:1: motor.arm_without_watchdog: bench-only key set to true, refused under \
                 systemd ({var} is set): the motors arm with no watchdog on pipebot/safety, so a \
                 dead watchdog is not caught; remove it from that layer for a robot in a pipe",
                f.path().display()
            )
        );
    }
    // An empty variable is not systemd; a test fault alone is only warned about.
    let faults = Config::load_with_env(
        None,
        vec![(
            "PIPEBOT__SIM__FAULT_HANG_AFTER_S".to_owned(),
            "5".to_owned(),
        )],
    )
    .unwrap();
    let w = faults
        .bench_only_check(vec![("NOTIFY_SOCKET".to_owned(), "/run/x".to_owned())])
        .unwrap();
    assert_eq!(
        w,
        vec![
            "TEST FAULT environment variable PIPEBOT__SIM__FAULT_HANG_AFTER_S: \
             sim.fault_hang_after_s = 5: sim.fault_component's loop hangs on purpose"
                .to_owned()
        ]
    );
    assert!(
        l.bench_only_check(vec![("INVOCATION_ID".to_owned(), String::new())])
            .is_ok()
    );
}

#[test]
fn every_list_has_a_longest_length() {
    let sample = toml::Value::try_from(schema_sample()).unwrap();
    for b in pipebot_config::LIST_BOUNDS {
        // Lists may sit in sub-tables (`sim.water.plumes`).
        let parts: Vec<&str> = b.key.split('.').collect();
        let at =
            |v: &toml::Value| -> toml::Value { parts.iter().fold(v.clone(), |v, p| v[*p].clone()) };
        let element = at(&sample)[0].clone();
        let list = |n: usize| -> toml::Value {
            let items = (0..n)
                .map(|i| match &element {
                    // CPU numbers must differ, and stay below 1024.
                    toml::Value::Integer(_) => toml::Value::Integer((i % 1024) as i64),
                    e => e.clone(),
                })
                .collect();
            let mut t = sample.clone();
            let mut slot = &mut t;
            for p in &parts {
                slot = &mut slot[*p];
            }
            *slot = toml::Value::Array(items);
            t
        };
        let (r, _) = load_text(&toml::to_string(&list(b.max)).unwrap());
        r.unwrap_or_else(|e| panic!("{}: {} entries: {e}", b.key, b.max));
        let (r, path) = load_text(&toml::to_string(&list(b.max + 1)).unwrap());
        let msg = r.unwrap_err().to_string();
        assert!(
            msg.starts_with(&path)
                && msg.ends_with(&format!(
                    ": {}: {} entries, expected at most {}",
                    b.key,
                    b.max + 1,
                    b.max
                )),
            "{msg}"
        );
    }
}

#[test]
fn every_string_is_at_most_4096_bytes() {
    let sample = toml::Value::try_from(schema_sample()).unwrap();
    let long = format!("/{}", "x".repeat(pipebot_config::MAX_STRING_BYTES));
    let mut keys = Vec::new();
    for (section, table) in sample.as_table().unwrap() {
        for (key, v) in table.as_table().unwrap() {
            if v.is_str() {
                keys.push((section.clone(), key.clone()));
            }
        }
    }
    assert!(keys.len() >= 10, "{keys:?}");
    for (section, key) in keys {
        let mut t = sample.clone();
        t[section.as_str()][key.as_str()] = toml::Value::String(long.clone());
        let (r, path) = load_text(&toml::to_string(&t).unwrap());
        let msg = r.unwrap_err().to_string();
        assert!(
            msg.starts_with(&path) && msg.contains(&format!(": {section}.{key}: ")),
            "{section}.{key}: {msg}"
        );
        assert_eq!(msg.lines().count(), 1, "{msg}");
    }
    let (r, path) = load_text(&format!("[link]\nport = {long:?}\n"));
    assert_eq!(
        r.unwrap_err().to_string(),
        format!("{path}:2:1: link.port: 4097 bytes long, expected at most 4096")
    );
}

/// One error line for `r`, checked to be a single line of at most 1 KiB.
fn short_line(r: Result<impl std::fmt::Debug, ConfigError>) -> String {
    let line = r.expect_err("refused").to_string();
    assert!(!line.contains('\n'), "one line: {line:.200}");
    assert!(line.len() <= 1024, "{} bytes: {line:.200}", line.len());
    line
}

#[test]
fn errors_quote_a_bounded_prefix_of_a_huge_value_or_variable_name() {
    let huge = "r".repeat(1_000_000);
    // A relative 1 MB bus.root, in the file and in the environment.
    let (r, _) = load_text(&format!("[bus]\nroot = \"{huge}\"\n"));
    let line = short_line(r);
    assert!(line.contains("bus.root"), "{line}");
    let r = Config::load_with_env(None, vec![("PIPEBOT__BUS__ROOT".into(), huge.clone())]);
    let line = short_line(r);
    assert!(line.contains("bus.root"), "{line}");
    // An absolute one is refused by its length, still in one short line.
    let r = Config::load_with_env(
        None,
        vec![("PIPEBOT__BUS__ROOT".into(), format!("/{huge}"))],
    );
    assert!(short_line(r).contains("bus.root"));
    // A 1 MB value of the wrong type, and one for an enum key.
    let r = Config::load_with_env(None, vec![("PIPEBOT__LINK__BAUD".into(), huge.clone())]);
    let line = short_line(r);
    assert!(
        line.contains("link.baud") && line.contains("1000000 bytes"),
        "{line}"
    );
    let (r, _) = load_text(&format!("[link]\nbaud = \"{huge}\"\n"));
    assert!(short_line(r).contains("link.baud"));
    let (r, _) = load_text(&format!("[recorder]\ntopics = [\"{huge}\"]\n"));
    assert!(short_line(r).contains("recorder.topics[0]"));
    // A 100 kB variable name: the error names its start and its length.
    let var = format!("PIPEBOT__BUS__{}", "Y".repeat(100_000));
    let r = Config::load_with_env(None, vec![(var, "1".into())]);
    let line = short_line(r);
    assert!(
        line.contains("environment variable PIPEBOT__BUS__YYYY"),
        "{line}"
    );
    assert!(
        line.contains("bus.yyyy") && line.contains("unknown key"),
        "{line}"
    );
}

#[test]
fn robot_id_is_a_name_a_topic_path_can_carry() {
    for bad in ["elm/1", "elm 1", "x".repeat(33).as_str()] {
        let (r, path) = load_text(&format!("[robot]\nid = {bad:?}\n"));
        let msg = short_line(r);
        assert!(
            msg.starts_with(&format!("{path}:2:1: robot.id: "))
                && msg.ends_with(
                    "expected 1 to 32 characters of a-z, A-Z, 0-9, '_', '-' (or empty: the \
                     host name)"
                ),
            "{msg}"
        );
    }
    let (r, _) = load_text("[robot]\nid = \"elm-1\"\n");
    assert_eq!(r.unwrap().robot_id(), "elm-1");
    // Empty: the host name, made a valid id.
    let (r, _) = load_text("[robot]\nid = \"\"\n");
    let id = r.unwrap().robot_id();
    assert!(pipebot_config::is_robot_id(&id), "{id}");
}
