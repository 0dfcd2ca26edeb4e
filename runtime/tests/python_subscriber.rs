//! Python subscribers: the module `pipebot schema --python` writes imports (its ctypes layouts
//! equal the Rust ones, it verifies them itself on import) and carries the Rust iceoryx2 type
//! names; the example `deploy/python/pipebot_echo.py` attached to a running `pipebot run --sim`
//! on an isolated bus receives live IMU samples with the right values.
//!
//! Needs `python3` (`$PIPEBOT_PYTHON` names another interpreter) and, for the live test, the
//! PyPI package `iceoryx2==0.10.0`; without them the tests print why and pass.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

use pipebot_msgs::layout;
use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::Daemon;

fn python() -> String {
    std::env::var("PIPEBOT_PYTHON")
        .ok()
        .filter(|p| !p.is_empty())
        .unwrap_or_else(|| "python3".into())
}

/// `python -c code` with `path` on PYTHONPATH; `None` when there is no interpreter.
fn run_python(code: &str, path: &Path) -> Option<Output> {
    Command::new(python())
        .args(["-c", code])
        .env("PYTHONPATH", path)
        .output()
        .ok()
}

/// Writes the generated module into `dir`, for the bus the environment `env` configures.
fn generate(dir: &Path, env: Vec<(String, String)>) -> PathBuf {
    let out = dir.join("pipebot_msgs.py");
    let st = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .envs(env)
        .args(["schema", "--python", "-o"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    out
}

#[test]
fn schema_without_a_language_is_a_usage_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .arg("schema")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--python"));
}

#[test]
fn generated_module_matches_the_rust_layouts() {
    let dir = tempfile::tempdir().unwrap();
    generate(
        dir.path(),
        vec![("PIPEBOT__BUS__PREFIX".into(), "pbschema_".into())],
    );
    let code = r#"
import ctypes, json, pipebot_msgs as pb
out = {}
for name in dir(pb):
    c = getattr(pb, name)
    if isinstance(c, type) and issubclass(c, ctypes.Structure):
        out[name] = [getattr(c, "TYPE_NAME", None), ctypes.sizeof(c), ctypes.alignment(c),
                     [[f, getattr(c, f).offset] for f, _ in c._fields_]]
print(json.dumps({"structs": out, "topics": {t: c.__name__ for t, c in pb.TOPICS.items()},
                  "phase": {m.name: int(m) for m in pb.Phase},
                  "bus": [pb.BUS_ROOT, pb.BUS_PREFIX]}))
"#;
    let Some(out) = run_python(code, dir.path()) else {
        eprintln!(
            "SKIPPED: no Python interpreter ({}) to import the module",
            python()
        );
        return;
    };
    assert!(
        out.status.success(),
        "import failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for s in layout::structs() {
        let py = &v["structs"][s.name];
        assert_eq!(py[0].as_str(), s.type_name, "{}: type name", s.name);
        assert_eq!(py[1].as_u64(), Some(s.size as u64), "{}: size", s.name);
        assert_eq!(
            py[2].as_u64(),
            Some(s.align as u64),
            "{}: alignment",
            s.name
        );
        let offsets: Vec<(String, u64)> = py[3]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| (f[0].as_str().unwrap().to_owned(), f[1].as_u64().unwrap()))
            .collect();
        let rust: Vec<(String, u64)> = s
            .fields
            .iter()
            .map(|f| (f.name.to_owned(), f.offset as u64))
            .collect();
        assert_eq!(offsets, rust, "{}: fields", s.name);
    }
    for t in pipebot_msgs::topics::ALL {
        let class = v["topics"][t.name].as_str().unwrap();
        let s = layout::structs()
            .into_iter()
            .find(|s| s.name == class)
            .unwrap();
        assert_eq!(s.type_name, Some(t.type_name), "{}", t.name);
    }
    assert_eq!(v["phase"]["STEER"], 3);
    // The bus of the configuration it was generated with (the compiled-in root here).
    let defaults = pipebot_config::Config::default();
    assert_eq!(
        v["bus"],
        serde_json::json!([defaults.bus.root.to_str().unwrap(), "pbschema_"])
    );
}

/// The installed iceoryx2 Python package's version, or why there is none.
fn iceoryx2_python_version() -> Result<String, String> {
    let out = Command::new(python())
        .args([
            "-c",
            "import iceoryx2, importlib.metadata as m; print(m.version('iceoryx2'))",
        ])
        .output()
        .map_err(|e| format!("no Python interpreter ({}): {e}", python()))?;
    if !out.status.success() {
        return Err(format!(
            "the iceoryx2 Python package is not installed (pip install iceoryx2==0.10.0): {}",
            String::from_utf8_lossy(&out.stderr)
                .lines()
                .last()
                .unwrap_or("")
        ));
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_owned())
}

#[test]
fn python_subscriber_receives_live_imu_samples() {
    let version = match iceoryx2_python_version() {
        Ok(v) => v,
        Err(why) => {
            eprintln!("SKIPPED: {why}");
            return;
        }
    };
    // The binding must be the daemon's iceoryx2 release: the shared-memory layout of a
    // service differs between releases.
    assert!(
        version.starts_with("0.10."),
        "iceoryx2 Python package {version} installed; the daemon uses iceoryx2 0.10"
    );
    let dir = tempfile::tempdir().unwrap();
    let bus = TestBus::new();
    // The module's default bus is the test bus: the IMU echo below names none.
    generate(dir.path(), bus.pipebot_env());
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env())
        .args(["run", "--sim"]);
    let mut daemon = Daemon::spawn("pipebot-run-sim", cmd, dir.path());
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/python/pipebot_echo.py");
    let echo = |topic: &str, n: usize, bus_args: &[&std::ffi::OsStr]| -> Vec<serde_json::Value> {
        let out = Command::new(python())
            .arg(&script)
            .arg(topic)
            .args(bus_args)
            .args(["-n", &n.to_string(), "--timeout", "30"])
            .env("PYTHONPATH", dir.path())
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{topic}: pipebot_echo.py failed ({:?}):\n{}\ndaemon:\n{}",
            out.status,
            String::from_utf8_lossy(&out.stderr),
            daemon.stderr()
        );
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
            .collect()
    };
    let before = pipebot_bus::monotonic_ns();
    let imu = echo(pipebot_msgs::topics::IMU.name, 100, &[]);
    let after = pipebot_bus::monotonic_ns();
    assert_eq!(imu.len(), 100);

    let u = |v: &serde_json::Value| v.as_u64().unwrap();
    let seqs: Vec<u64> = imu.iter().map(|s| u(&s["header"]["seq"])).collect();
    let stamps: Vec<u64> = imu.iter().map(|s| u(&s["header"]["stamp_ns"])).collect();
    assert!(
        seqs.windows(2).all(|w| w[1] > w[0]),
        "seq not increasing: {seqs:?}"
    );
    assert!(
        stamps.windows(2).all(|w| w[1] > w[0]),
        "stamps not increasing"
    );
    let bmi160 = pipebot_msgs::source::id(pipebot_msgs::source::BMI160, 0);
    assert!(
        imu.iter().all(
            |s| pipebot_msgs::source::component(u(&s["header"]["source"]) as u32)
                == pipebot_msgs::source::component(bmi160)
        ),
        "every sample from the BMI160 driver"
    );
    // Stamps are host CLOCK_MONOTONIC, the test's own clock: the samples were measured while
    // the script ran (the first one, history, up to a few seconds before).
    assert!(
        stamps[0] + 5_000_000_000 >= before && *stamps.last().unwrap() <= after,
        "stamps {}..{} outside the run {before}..{after}",
        stamps[0],
        stamps.last().unwrap()
    );
    // 200 Hz by the samples' own stamps (the second half: no history sample among them).
    let tail = &imu[50..];
    let (s0, s1) = (
        u(&tail[0]["header"]["stamp_ns"]),
        u(&tail[49]["header"]["stamp_ns"]),
    );
    let (q0, q1) = (u(&tail[0]["header"]["seq"]), u(&tail[49]["header"]["seq"]));
    let period_ms = (s1 - s0) as f64 / (q1 - q0) as f64 * 1e-6;
    assert!((4.5..5.5).contains(&period_ms), "IMU period {period_ms} ms");
    // Gravity: the specific force's magnitude at rest or in steady motion is g.
    let mut g: Vec<f64> = imu
        .iter()
        .map(|s| {
            let a: Vec<f64> = s["accel_m_s2"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            a.iter().map(|x| x * x).sum::<f64>().sqrt()
        })
        .collect();
    g.sort_by(f64::total_cmp);
    let median = g[g.len() / 2];
    assert!((median - 9.81).abs() < 0.3, "median |a| = {median} m/s²");

    // Codes arrive as their Rust names, as `pipebot echo --json` prints them.
    // This time the bus comes from a pipebot.toml, as on the robot.
    let toml = dir.path().join("pipebot.toml");
    std::fs::write(
        &toml,
        format!(
            "[bus]\nroot = {:?}\nprefix = {:?}\n",
            bus.root().join("bus").display().to_string(),
            bus.prefix()
        ),
    )
    .unwrap();
    let status = echo(
        pipebot_msgs::topics::CONTROLLER_STATUS.name,
        3,
        &["--config".as_ref(), toml.as_os_str()],
    );
    let phases: Vec<&str> = pipebot_msgs::Phase::ALL.iter().map(|p| p.name()).collect();
    for s in &status {
        let phase = s["phase"].as_str().unwrap_or_default();
        assert!(phases.contains(&phase), "phase {:?}", s["phase"]);
    }
    assert_eq!(
        daemon.unexpected_exit(),
        None,
        "the daemon died:\n{}",
        daemon.stderr()
    );
    daemon.stop(Duration::from_secs(10));
}
