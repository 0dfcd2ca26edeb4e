//! Loading the configuration: defaults, file, environment, and every kind of bad input.

use std::io::Write;
use std::path::{Path, PathBuf};

use pipebot_config::{Config, ConfigError, FailsafeAction, Steering};

fn deploy_default() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/pipebot.toml")
}

fn file_with(text: &str) -> tempfile::NamedTempFile {
    let mut f = tempfile::Builder::new().suffix(".toml").tempfile().unwrap();
    f.write_all(text.as_bytes()).unwrap();
    f
}

fn load(text: &str) -> (Result<Config, ConfigError>, tempfile::NamedTempFile) {
    let f = file_with(text);
    let r = Config::load_with_env(Some(f.path()), Vec::new()).map(|l| l.config);
    (r, f)
}

fn err(text: &str) -> (String, String) {
    let (r, f) = load(text);
    let e = r.expect_err("config should be refused");
    (e.to_string(), f.path().display().to_string())
}

#[test]
fn documented_default_file_equals_compiled_defaults() {
    let loaded = Config::load_with_env(Some(&deploy_default()), Vec::new()).unwrap();
    // The one difference: the installed file names the default route map, resolved next
    // to the file.
    let mut expected = Config::default();
    expected.route.map = "routes/default.toml".into();
    expected.calibration.file = "calibration.toml".into();
    // The robot's: the bus in the unit's RuntimeDirectory, real-time threads on.
    expected.bus.root = "/run/pipebot/bus".into();
    expected.realtime.enabled = true;
    // The recorder on (off in the compiled-in defaults), its directory kept in bounds.
    expected.recorder.enabled = true;
    expected.recorder.keep_mb = 8000;
    expected.recorder.min_free_mb = 1000;
    assert_eq!(loaded.config, expected);
    let map = loaded.route_map_path().unwrap();
    assert!(
        map.ends_with("deploy/routes/default.toml") && map.exists(),
        "{map:?}"
    );
    assert_eq!(
        Config::load_with_env(None, Vec::new())
            .unwrap()
            .route_map_path(),
        None
    );
}

#[test]
fn the_probe_calibration_record_is_resolved_against_the_config_files_directory() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("pipebot.toml");
    std::fs::write(
        &file,
        "[probes]\ncalibration_file = \"state/probes.toml\"\n",
    )
    .unwrap();
    let loaded = Config::load_with_env(Some(&file), Vec::new()).unwrap();
    assert_eq!(
        loaded.probe_calibration_path(),
        dir.path().join("state/probes.toml")
    );
    std::fs::write(&file, "[probes]\ncalibration_file = \"/srv/probes.toml\"\n").unwrap();
    let loaded = Config::load_with_env(Some(&file), Vec::new()).unwrap();
    assert_eq!(
        loaded.probe_calibration_path(),
        Path::new("/srv/probes.toml")
    );
    // Without a file: the default, absolute.
    let loaded = Config::load_with_env(None, Vec::new()).unwrap();
    assert_eq!(
        loaded.probe_calibration_path(),
        Path::new("/var/lib/pipebot/probes.toml")
    );
}

#[test]
fn defaults_are_valid_and_round_trip_through_check_config_output() {
    Config::default().validate().unwrap();
    let printed = Config::default().to_toml();
    let (r, _f) = load(&printed);
    assert_eq!(r.unwrap(), Config::default());
}

#[test]
fn file_overrides_defaults() {
    let (r, _f) = load("[link]\nport = \"/dev/ttyACM3\"\n[imu]\nodr_hz = 400\n");
    let c = r.unwrap();
    assert_eq!(c.link.port, "/dev/ttyACM3");
    assert_eq!(c.imu.odr_hz, 400);
    assert_eq!(c.link.baud, 1_000_000);
}

#[test]
fn environment_overrides_file() {
    let f = file_with("[link]\nbaud = 500000\n");
    let env = vec![
        ("PIPEBOT__LINK__BAUD".to_owned(), "2000000".to_owned()),
        ("PIPEBOT__LINK__PORT".to_owned(), "/dev/ttyUSB0".to_owned()),
        ("UNRELATED".to_owned(), "x".to_owned()),
    ];
    let c = Config::load_with_env(Some(f.path()), env).unwrap().config;
    assert_eq!(c.link.baud, 2_000_000);
    assert_eq!(c.link.port, "/dev/ttyUSB0");
}

#[test]
fn unknown_key_names_file_line_key_and_alternatives() {
    let (msg, path) = err("[link]\nport = \"/dev/ttyACM0\"\nbauds = 1000000\n");
    assert_eq!(
        msg,
        format!(
            "{path}:3:1: link.bauds: unknown key; expected one of: baud, heartbeat_hz, hello_timeout_ms, port, reconnect_backoff_max_ms, reconnect_backoff_ms, status_hz"
        )
    );
}

#[test]
fn unknown_section_is_refused() {
    let (msg, path) = err("\n\n[lnk]\nport = \"x\"\n");
    assert_eq!(
        msg,
        format!(
            "{path}:3:2: lnk: unknown key; expected one of: attitude, battery, bus, calibration, control, foxglove, imu, link, localizer, log, mission, motor, probes, realtime, recorder, robot, route, sim, sonar, supervisor, watchdog"
        )
    );
}

#[test]
fn unknown_key_of_the_new_sections_lists_their_keys() {
    let (msg, path) = err("[control]
speed_kp = 1.0
speed_kpp = 1.0
");
    assert_eq!(
        msg,
        format!(
            "{path}:3:1: control.speed_kpp: unknown key; expected one of: hold_kd, hold_ki, hold_kp, lqr_q, lqr_r, lqr_torque_limit_nm, max_accel_m_s2, max_voltage_v, rate_hz, speed_derivative_tau_s, speed_kd, speed_ki, speed_kp, steer_no_progress_s, steer_speed_gain_nm_s, steer_tolerance_deg, steering"
        )
    );
    let (msg, path) = err("[attitude]
kd = 0.1
");
    assert_eq!(
        msg,
        format!(
            "{path}:2:1: attitude.kd: unknown key; expected one of: accel_reject_m_s2, bias_tau_s, ki, kp, stationary_accel_tol_m_s2, stationary_gyro_tol_rad_s, wheel_bias_tau_s"
        )
    );
    let e = Config::load_with_env(None, vec![("PIPEBOT__MOTOR__KT".into(), "0.03".into())])
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with(
            "environment variable PIPEBOT__MOTOR__KT: motor.kt: unknown key; expected one of: "
        ) && e.contains("gear_efficiency")
            && e.contains("torque_constant_nm_per_a")
            && e.contains("winding_resistance_ohm"),
        "{e}"
    );
}

#[test]
fn unknown_environment_key_names_the_variable() {
    let e = Config::load_with_env(None, vec![("PIPEBOT__LINK__SPEED".into(), "1".into())])
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("environment variable PIPEBOT__LINK__SPEED: link.speed: unknown key; expected one of: baud,"),
        "{e}"
    );
}

#[test]
fn wrong_type_names_line_and_expected_type() {
    let (msg, path) = err("[imu]\nodr_hz = \"fast\"\n");
    assert!(
        msg.starts_with(&format!("{path}:2:1: imu.odr_hz: wrong type")),
        "{msg}"
    );
    assert!(msg.contains("expected") && msg.contains("fast"), "{msg}");
}

#[test]
fn wrong_type_from_environment_names_the_variable() {
    let e = Config::load_with_env(None, vec![("PIPEBOT__LINK__BAUD".into(), "fast".into())])
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("environment variable PIPEBOT__LINK__BAUD: link.baud: wrong type"),
        "{e}"
    );
}

#[test]
fn out_of_range_names_line_and_allowed_values() {
    let (msg, path) = err("[imu]\n\nodr_hz = 300\n");
    assert_eq!(
        msg,
        format!(
            "{path}:3:1: imu.odr_hz: 300 Hz is not supported, expected one of 25, 50, 100, 200, 400, 800"
        )
    );
    let (msg, path) = err("[link]\nbaud = 115200\n");
    assert!(
        msg.starts_with(&format!(
            "{path}:2:1: link.baud: 115200 baud is not supported"
        )),
        "{msg}"
    );
    let (msg, _) = err("[sonar]\nperiod_ms = 20\n");
    assert!(
        msg.contains("sonar.period_ms: 20 ms: the HC-SR04 needs at least 60 ms"),
        "{msg}"
    );
}

#[test]
fn cross_field_checks() {
    let (msg, path) = err("[imu]\nodr_hz = 100\n[control]\nrate_hz = 200.0\n");
    assert_eq!(
        msg,
        format!(
            "{path}:4:1: control.rate_hz: 200 Hz exceeds imu.odr_hz (100 Hz): the loop runs on IMU samples"
        )
    );
    let (msg, _) = err("[robot]\narm_length_m = 0.05\n");
    assert!(
        msg.contains("robot.max_pipe_diameter_m: 0.508 m is wider than the arms reach"),
        "{msg}"
    );
    // Only the battery may send the robot home.
    let (msg, path) = err("[watchdog]\non_link_down = \"return\"\n");
    assert!(
        msg.starts_with(&format!(
            "{path}:2:1: watchdog.on_link_down: \"return\" is only for watchdog.on_battery"
        )),
        "{msg}"
    );
    // The navigation thread's step must not let the wheel reports overflow its queue.
    let (msg, path) = err("[localizer]\nrate_hz = 10.0\n");
    assert!(
        msg.starts_with(&format!(
            "{path}:2:1: localizer.rate_hz: 10 Hz: 20.0 wheel reports (motor.encoder_rate_hz = \
             200) would queue per step"
        )) && msg.ends_with("raise it to at least 25.0 Hz"),
        "{msg}"
    );
    let (r, _f) = load("[localizer]\nrate_hz = 10.0\n[motor]\nencoder_rate_hz = 50.0\n");
    assert_eq!(r.unwrap().localizer.rate_hz, 10.0);
    // A recording budget one file outgrows is refused.
    let (msg, path) = err("[recorder]\nrotate_mb = 256\nkeep_mb = 100\n");
    assert_eq!(
        msg,
        format!(
            "{path}:3:1: recorder.keep_mb: 100 MB is less than recorder.rotate_mb (256 MB): the \
             file being written alone would outgrow the budget"
        )
    );
    let (r, _f) = load("[recorder]\nrotate_mb = 0\nkeep_mb = 100\n");
    assert_eq!(r.unwrap().recorder.keep_mb, 100);
    // The live view's address is an IP address and a port, named when it is not.
    for bad in ["localhost:8765", "127.0.0.1", "127.0.0.1:99999", ""] {
        let (msg, path) = err(&format!("[foxglove]\naddress = \"{bad}\"\n"));
        assert!(
            msg.starts_with(&format!(
                "{path}:2:1: foxglove.address: \"{bad}\" is not an IP address and port"
            )),
            "{msg}"
        );
    }
    let (msg, path) = err("[foxglove]\ntopics = [\"imu\"]\n");
    assert!(
        msg.starts_with(&format!(
            "{path}:2:1: foxglove.topics[0]: \"imu\": expected a pipebot topic"
        )),
        "{msg}"
    );
    let (msg, _) = err("[foxglove]\nclient_backlog = 4\n");
    assert!(msg.contains("foxglove.client_backlog"), "{msg}");
    let (r, _f) = load("[foxglove]\nenabled = true\naddress = \"[::1]:0\"\nqueue = 1\n");
    let f = r.unwrap().foxglove;
    assert!(f.enabled);
    assert_eq!((f.address.as_str(), f.queue), ("[::1]:0", 1));
    let (r, _f) = load("[watchdog]\non_battery = \"return\"\n");
    assert_eq!(r.unwrap().watchdog.on_battery, FailsafeAction::Return);
    // A cross-field failure whose key is not in the file points at the nearest section.
    let (msg, path) = err("[robot]\nhub_radius_m = 0.2\n");
    assert!(
        msg.starts_with(&format!("{path}:1:2: robot.min_pipe_diameter_m:")),
        "{msg}"
    );
}

#[test]
fn syntax_error_names_line_and_column() {
    let (msg, path) = err("[link]\nport = \"unterminated\n");
    assert!(msg.starts_with(&format!("{path}:2:")), "{msg}");
    assert!(msg.contains("TOML syntax error"), "{msg}");
}

#[test]
fn missing_file_is_named() {
    let e = Config::load_with_env(Some(Path::new("/nonexistent/pipebot.toml")), Vec::new())
        .unwrap_err();
    assert!(matches!(e, ConfigError::NotFound { .. }));
    assert!(
        e.to_string()
            .starts_with("/nonexistent/pipebot.toml: config file not found")
    );
}

#[test]
fn arbitrary_text_never_panics() {
    // Mutations of the default file: truncations and byte replacements.
    let base = std::fs::read_to_string(deploy_default()).unwrap();
    let bytes = base.as_bytes();
    // About 300 truncations and 6 × 100 replacements spread over the whole file, whatever
    // its length (each is a full load through the `config` crate).
    let cut_step = (bytes.len() / 300).max(7);
    let replace_step = (bytes.len() / 100).max(53);
    for cut in (0..bytes.len()).step_by(cut_step) {
        let text = String::from_utf8_lossy(&bytes[..cut]).into_owned();
        let _ = load(&text);
    }
    for (i, b) in [b'=', b'[', b'"', b'\n', b'x', b']'].iter().enumerate() {
        for pos in (i..bytes.len()).step_by(replace_step) {
            let mut m = bytes.to_vec();
            m[pos] = *b;
            let _ = load(&String::from_utf8_lossy(&m));
        }
    }
}

#[test]
fn calibration_file_is_layered_between_file_and_environment_and_checked_like_it() {
    let dir = tempfile::tempdir().unwrap();
    let main = dir.path().join("pipebot.toml");
    std::fs::write(
        &main,
        "[calibration]\nfile = \"cal.toml\"\n[motor]\npolarity = [1, 1, 1]\n",
    )
    .unwrap();
    // Not calibrated yet: no error.
    let l = Config::load_with_env(Some(&main), Vec::new()).unwrap();
    assert_eq!(l.calibration, None);
    std::fs::write(
        dir.path().join("cal.toml"),
        "[motor]\npolarity = [1, -1, 1]\n",
    )
    .unwrap();
    let l = Config::load_with_env(Some(&main), Vec::new()).unwrap();
    assert_eq!(
        l.config.motor.polarity,
        [1, -1, 1],
        "calibration overrides the file"
    );
    std::fs::write(
        dir.path().join("cal.toml"),
        "[motor]\n\npolarty = [1, -1, 1]\n",
    )
    .unwrap();
    let e = Config::load_with_env(Some(&main), Vec::new())
        .unwrap_err()
        .to_string();
    let cal = dir.path().join("cal.toml");
    assert!(
        e.starts_with(&format!(
            "{}:3:1: motor.polarty: unknown key",
            cal.display()
        )),
        "{e}"
    );
    std::fs::write(
        dir.path().join("cal.toml"),
        "[motor]\npolarity = [1, 2, 1]\n",
    )
    .unwrap();
    let e = Config::load_with_env(Some(&main), Vec::new())
        .unwrap_err()
        .to_string();
    assert!(e.contains("motor.polarity[1]: 2: expected 1 or -1"), "{e}");
}

#[test]
fn simulated_obstacles_are_checked() {
    let (r, _f) = load("[sim]\nobstacles = [{ at_m = 4.0, height_m = 0.004 }]\n");
    let c = r.unwrap();
    assert_eq!(c.sim.obstacles.len(), 1);
    let (msg, _) = err("[sim]\nobstacles = [{ at_m = 4.0, height_m = 0.8 }]\n");
    assert!(
        msg.contains("sim.obstacles[0].height_m: 0.8 m is out of range"),
        "{msg}"
    );
    let (msg, _) = err("[sim]\nobstacles = [{ at_m = 4.0, hight_m = 0.01 }]\n");
    assert!(
        msg.contains("unknown field `hight_m`, expected `at_m` or `height_m`"),
        "{msg}"
    );
}

#[test]
fn control_attitude_and_motor_model_keys_are_read_from_the_file() {
    let (r, _f) = load(
        "[control]\nlqr_q = [200.0, 10.0, 200.0, 10.0]\nlqr_r = [1.0, 2.0, 3.0]\n\
         steering = \"table6\"\nhold_kd = 1.5\n\
         [attitude]\nkp = 0.5\nki = 0.0\n\
         [motor]\ngear_efficiency = 0.8\nwinding_resistance_ohm = 6.0\n",
    );
    let c = r.unwrap();
    assert_eq!(c.control.lqr_q, [200.0, 10.0, 200.0, 10.0]);
    assert_eq!(c.control.lqr_r, [1.0, 2.0, 3.0]);
    assert_eq!(c.control.steering, Steering::Table6);
    assert_eq!(c.control.hold_kd, 1.5);
    assert_eq!(
        c.control.speed_kp, 8.7313,
        "keys not in the file keep their defaults"
    );
    assert_eq!(c.attitude.kp, 0.5);
    assert_eq!(c.attitude.ki, 0.0);
    assert_eq!(c.motor.gear_efficiency, 0.8);
    assert_eq!(c.motor.winding_resistance_ohm, 6.0);
    assert_eq!(c.motor.torque_constant_nm_per_a, 0.0272);
    let (msg, path) = err("[control]\nlqr_q = [1.0, 0.005, 1.0]\n");
    assert!(
        msg.starts_with(&format!("{path}:2:1: control.lqr_q: invalid length 3")),
        "{msg}"
    );
}

#[test]
fn new_keys_are_overridden_from_the_environment() {
    let env = vec![
        ("PIPEBOT__CONTROL__SPEED_KP".to_owned(), "5.5".to_owned()),
        ("PIPEBOT__CONTROL__STEERING".to_owned(), "table6".to_owned()),
        ("PIPEBOT__ATTITUDE__BIAS_TAU_S".to_owned(), "2".to_owned()),
        (
            "PIPEBOT__MOTOR__GEAR_EFFICIENCY".to_owned(),
            "0.9".to_owned(),
        ),
    ];
    let c = Config::load_with_env(None, env).unwrap().config;
    assert_eq!(c.control.speed_kp, 5.5);
    assert_eq!(c.control.steering, Steering::Table6);
    assert_eq!(c.attitude.bias_tau_s, 2.0);
    assert_eq!(c.motor.gear_efficiency, 0.9);
}

#[test]
fn unknown_enum_value_names_the_key_and_the_allowed_values() {
    let (msg, path) = err("[control]\n\nsteering = \"ackermann\"\n");
    assert_eq!(
        msg,
        format!(
            "{path}:3:1: control.steering: \"ackermann\" is not supported, expected one of \"exact\", \"table6\""
        )
    );
    let e = Config::load_with_env(
        None,
        vec![("PIPEBOT__CONTROL__STEERING".into(), "Exact".into())],
    )
    .unwrap_err()
    .to_string();
    assert_eq!(
        e,
        "environment variable PIPEBOT__CONTROL__STEERING: control.steering: \"Exact\" is not supported, expected one of \"exact\", \"table6\""
    );
    // The same for the older enum-valued keys.
    let (msg, path) = err("[log]\nsink = \"syslog\"\n");
    assert_eq!(
        msg,
        format!(
            "{path}:2:1: log.sink: \"syslog\" is not supported, expected one of \"auto\", \"stderr\", \"journald\""
        )
    );
    let (msg, _) = err("[sonar]\nmedium = \"oil\"\n");
    assert!(
        msg.ends_with("sonar.medium: \"oil\" is not supported, expected one of \"air\", \"water\""),
        "{msg}"
    );
    let (msg, _) = err("[sonar]\nkind = \"srf05\"\n");
    assert!(
        msg.ends_with("sonar.kind: \"srf05\" is not supported, expected one of \"hcsr04\""),
        "{msg}"
    );
}

#[test]
fn new_keys_are_range_checked() {
    let cases = [
        (
            "[control]\nlqr_q = [1.0, 0.0, 1.0, 0.005]\n",
            "2:1: control.lqr_q[1]: 0 is out of range, expected more than 0 and at most 1000000",
        ),
        (
            "[control]\nlqr_r = [1.0, 1.0, -1.0]\n",
            "2:1: control.lqr_r[2]: -1 is out of range, expected more than 0 and at most 1000000",
        ),
        (
            "[control]\nspeed_kp = -0.1\n",
            "2:1: control.speed_kp: -0.1 V·s/m is out of range, expected 0 to 1000 V·s/m",
        ),
        (
            "[control]\nspeed_ki = -1.0\n",
            "2:1: control.speed_ki: -1 V/m is out of range, expected 0 to 10000 V/m",
        ),
        (
            "[control]\nspeed_kd = -1.0\n",
            "2:1: control.speed_kd: -1 V·s²/m is out of range, expected 0 to 100 V·s²/m",
        ),
        (
            "[control]\nspeed_derivative_tau_s = -0.01\n",
            "2:1: control.speed_derivative_tau_s: -0.01 s is out of range, expected 0 to 10 s",
        ),
        (
            "[control]\nmax_accel_m_s2 = 0.0\n",
            "2:1: control.max_accel_m_s2: 0 m/s² is out of range, expected more than 0 and at most 10 m/s²",
        ),
        (
            "[control]\nhold_kp = -1.0\n",
            "2:1: control.hold_kp: -1 V/m is out of range, expected 0 to 10000 V/m",
        ),
        (
            "[control]\nhold_ki = -1.0\n",
            "2:1: control.hold_ki: -1 V/(m·s) is out of range, expected 0 to 100000 V/(m·s)",
        ),
        (
            "[control]\nhold_kd = -1.0\n",
            "2:1: control.hold_kd: -1 V·s/m is out of range, expected 0 to 1000 V·s/m",
        ),
        (
            "[control]\nsteer_speed_gain_nm_s = -0.02\n",
            "2:1: control.steer_speed_gain_nm_s: -0.02 N·m·s/rad is out of range, expected 0 to 10 N·m·s/rad",
        ),
        (
            "[control]\nsteer_tolerance_deg = 45.0\n",
            "2:1: control.steer_tolerance_deg: 45 ° is out of range, expected more than 0 and less than 45 °",
        ),
        (
            "[control]\nsteer_tolerance_deg = 0.0\n",
            "2:1: control.steer_tolerance_deg: 0 ° is out of range, expected more than 0 and less than 45 °",
        ),
        (
            "[control]\nsteer_no_progress_s = 0.0\n",
            "2:1: control.steer_no_progress_s: 0 s is out of range, expected more than 0 and at most 600 s",
        ),
        (
            "[control]\nlqr_torque_limit_nm = nan\n",
            "2:1: control.lqr_torque_limit_nm: NaN N·m is out of range, expected more than 0 and at most 10 N·m",
        ),
        (
            "[attitude]\nkp = -1.0\n",
            "2:1: attitude.kp: -1 rad/s is out of range, expected 0 to 50 rad/s",
        ),
        (
            "[attitude]\nki = -0.01\n",
            "2:1: attitude.ki: -0.01 1/s² is out of range, expected 0 to 10 1/s²",
        ),
        (
            "[attitude]\nbias_tau_s = 0.0\n",
            "2:1: attitude.bias_tau_s: 0 s is out of range, expected 0.01 to 3600 s",
        ),
        (
            "[attitude]\naccel_reject_m_s2 = 0.0\n",
            "2:1: attitude.accel_reject_m_s2: 0 m/s² is out of range, expected 0.01 to 20 m/s²",
        ),
        (
            "[attitude]\nstationary_gyro_tol_rad_s = inf\n",
            "2:1: attitude.stationary_gyro_tol_rad_s: inf rad/s is out of range, expected 0.001 to 1 rad/s",
        ),
        (
            "[attitude]\nstationary_accel_tol_m_s2 = -0.3\n",
            "2:1: attitude.stationary_accel_tol_m_s2: -0.3 m/s² is out of range, expected 0.01 to 5 m/s²",
        ),
        (
            "[motor]\ntorque_constant_nm_per_a = 0.0\n",
            "2:1: motor.torque_constant_nm_per_a: 0 N·m/A is out of range, expected 0.0001 to 1 N·m/A",
        ),
        (
            "[motor]\nwinding_resistance_ohm = 0.0\n",
            "2:1: motor.winding_resistance_ohm: 0 Ω is out of range, expected 0.01 to 1000 Ω",
        ),
        (
            "[motor]\ngear_efficiency = 1.2\n",
            "2:1: motor.gear_efficiency: 1.2 is out of range, expected more than 0 and at most 1",
        ),
        (
            "[motor]\ngear_efficiency = 0.0\n",
            "2:1: motor.gear_efficiency: 0 is out of range, expected more than 0 and at most 1",
        ),
    ];
    for (text, expected) in cases {
        let (msg, path) = err(text);
        assert_eq!(msg, format!("{path}:{expected}"), "{text}");
    }
    // The edges that are allowed.
    let (r, _f) = load(
        "[control]\nspeed_kp = 0.0\nspeed_ki = 0.0\nspeed_kd = 0.0\nspeed_derivative_tau_s = 0.0\n\
         hold_kp = 0.0\nhold_ki = 0.0\nsteer_speed_gain_nm_s = 0.0\nsteer_tolerance_deg = 44.9\n\
         [attitude]\nkp = 0.0\nki = 0.0\n[motor]\ngear_efficiency = 1.0\n",
    );
    r.unwrap();
}

#[test]
fn localizer_and_mission_keys_are_read_and_checked() {
    let (r, _f) =
        load("[localizer]\nparticles = 500\ninit = \"global\"\n[mission]\nspeed_m_s = 0.3\n");
    let c = r.unwrap();
    assert_eq!(c.localizer.particles, 500);
    assert_eq!(c.localizer.init, pipebot_config::LocalizerInit::Global);
    assert_eq!(c.mission.speed_m_s, 0.3);
    let (msg, path) = err("[localizer]\ninit = \"somewhere\"\n");
    assert_eq!(
        msg,
        format!(
            "{path}:2:1: localizer.init: \"somewhere\" is not supported, expected one of \"insertion\", \"global\""
        )
    );
    let (msg, _) = err("[mission]\nspeed_m_s = 0.0\n");
    assert!(
        msg.contains("mission.speed_m_s") && msg.contains("out of range"),
        "{msg}"
    );
    let (msg, _) = err("[localizer]\nz_hit = 0.0\nz_short = 0.0\nz_max = 0.0\nz_rand = 0.0\n");
    assert!(msg.contains("sum to 0"), "{msg}");
}
