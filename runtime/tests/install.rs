//! `pipebot install-service --root DIR`: the files it lays down, that a rerun (an upgrade)
//! keeps a changed configuration, and that `systemd-analyze verify` accepts the installed
//! units.

use std::path::Path;
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_pipebot");

fn install(root: &Path, extra: &[&str]) -> Output {
    Command::new(BIN)
        .env("PIPEBOT_CONFIG", "")
        .arg("install-service")
        .arg("--root")
        .arg(root)
        .args(extra)
        .output()
        .unwrap()
}

fn ok(out: &Output) -> String {
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "install-service failed ({:?}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn read(root: &Path, path: &str) -> String {
    std::fs::read_to_string(root.join(path)).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn has_line(text: &str, line: &str) -> bool {
    text.lines().any(|l| l.trim() == line)
}

#[test]
fn install_service_lays_down_units_udev_rule_user_and_config() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let out = ok(&install(root, &["--bin", BIN]));

    let unit = read(root, "etc/systemd/system/pipebot.service");
    for line in [
        "Type=notify",
        &format!("ExecStart={BIN} --config /etc/pipebot/pipebot.toml"),
        "WatchdogSec=5s",
        "Restart=on-failure",
        "RestartPreventExitStatus=2",
        "StartLimitBurst=5",
        "User=pipebot",
        "SupplementaryGroups=dialout",
        "LimitRTPRIO=90",
        "LimitMEMLOCK=infinity",
        "NoNewPrivileges=yes",
        "ProtectSystem=strict",
        "ProtectHome=yes",
        "StateDirectory=pipebot",
        "RuntimeDirectory=pipebot",
        "RuntimeDirectoryPreserve=yes",
        "DeviceAllow=char-ttyACM rw",
        "DeviceAllow=char-ttyUSB rw",
        "DevicePolicy=closed",
        "UMask=0027",
        "PrivateNetwork=yes",
        "IPAddressDeny=any",
        "RestrictAddressFamilies=AF_UNIX",
        "ProtectProc=invisible",
        "ProcSubset=pid",
        "SystemCallFilter=@system-service",
        "SystemCallFilter=~@privileged @resources",
        "SystemCallFilter=sched_setscheduler sched_setaffinity",
    ] {
        assert!(
            has_line(&unit, line),
            "pipebot.service lacks {line:?}:\n{unit}"
        );
    }
    // /dev/shm (iceoryx2's segments) must stay the host's, visible to the tools, and outlive
    // a stopped unit; the control thread must be allowed SCHED_FIFO.
    for absent in [
        "PrivateDevices=yes",
        "RestrictRealtime=yes",
        "RemoveIPC=yes",
    ] {
        assert!(!unit.contains(absent), "pipebot.service has {absent}");
    }

    let template = read(root, "etc/systemd/system/pipebot@.service");
    assert!(
        has_line(
            &template,
            &format!("ExecStart={BIN} --config /etc/pipebot/pipebot.toml --only %I")
        ),
        "{template}"
    );
    assert!(has_line(&template, "Type=notify") && has_line(&template, "RuntimeDirectory=pipebot"));
    // The template is hardened as the unit is, line for line from User= on (only the
    // comments differ).
    let settings = |u: &str| -> Vec<String> {
        let from = u.find("\nUser=").expect("User= line");
        u[from..]
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .map(str::to_owned)
            .collect()
    };
    assert_eq!(settings(&template), settings(&unit));

    let rule = read(root, "etc/udev/rules.d/60-pipebot.rules");
    for id in [
        "ATTRS{idVendor}==\"2341\", ATTRS{idProduct}==\"0042\"",
        "ATTRS{idVendor}==\"2341\", ATTRS{idProduct}==\"0010\"",
        "ATTRS{idVendor}==\"1a86\", ATTRS{idProduct}==\"7523\"",
    ] {
        let line = rule
            .lines()
            .find(|l| !l.starts_with('#') && l.contains(id))
            .unwrap_or_else(|| panic!("no rule for {id}:\n{rule}"));
        assert!(
            line.contains("SYMLINK+=\"pipebot-mcu\"") && line.contains("GROUP=\"dialout\""),
            "{line}"
        );
    }

    let users = read(root, "usr/lib/sysusers.d/pipebot.conf");
    assert!(
        users.lines().any(|l| l.starts_with("u pipebot ")),
        "{users}"
    );
    assert!(has_line(&users, "m pipebot dialout"), "{users}");

    // The installed config is the repository's default, its bus in the unit's
    // RuntimeDirectory, its route map next to it; check-config accepts it as installed.
    let config = read(root, "etc/pipebot/pipebot.toml");
    assert_eq!(
        config,
        include_str!("../../deploy/pipebot.toml"),
        "installed config differs from deploy/pipebot.toml"
    );
    assert!(has_line(&config, "root = \"/run/pipebot/bus\""));
    assert!(root.join("etc/pipebot/routes/default.toml").exists());
    let check = Command::new(BIN)
        .arg("check-config")
        .arg(root.join("etc/pipebot/pipebot.toml"))
        .output()
        .unwrap();
    let checked = ok(&check);
    assert!(checked.contains("# route map "), "{checked}");
    assert!(checked.contains("root = \"/run/pipebot/bus\""), "{checked}");

    // It says what it did and what to run next, and left the host's users alone.
    for needle in [
        "wrote",
        "etc/systemd/system/pipebot.service",
        "the host's users were not touched",
        "systemctl daemon-reload",
        "udevadm control --reload",
        "systemctl enable --now pipebot",
    ] {
        assert!(out.contains(needle), "output lacks {needle:?}:\n{out}");
    }
    assert!(!root.join("etc/passwd").exists());
}

#[test]
fn a_second_install_keeps_a_changed_config_and_renews_the_units() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    ok(&install(root, &["--bin", BIN]));
    let config_path = root.join("etc/pipebot/pipebot.toml");
    let changed = read(root, "etc/pipebot/pipebot.toml")
        .replace("port = \"/dev/pipebot-mcu\"", "port = \"/dev/ttyACM7\"")
        .replace("root = \"/run/pipebot/bus\"", "root = \"/tmp/pipebot/bus\"");
    std::fs::write(&config_path, &changed).unwrap();
    // An old unit is replaced (units are pipebot's own; local changes go in drop-ins).
    let unit_path = root.join("etc/systemd/system/pipebot.service");
    std::fs::write(&unit_path, "[Service]\nExecStart=/old\n").unwrap();

    let dry = ok(&install(root, &["--bin", BIN, "--dry-run"]));
    assert!(
        dry.contains("would write") && dry.contains("would keep"),
        "{dry}"
    );
    assert_eq!(
        read(root, "etc/systemd/system/pipebot.service"),
        "[Service]\nExecStart=/old\n"
    );

    let out = ok(&install(root, &["--bin", "/opt/pipebot/bin/pipebotd"]));
    assert_eq!(read(root, "etc/pipebot/pipebot.toml"), changed);
    assert!(
        out.lines()
            .any(|l| l.starts_with("kept") && l.contains("etc/pipebot/pipebot.toml")),
        "{out}"
    );
    assert!(out.contains("never overwritten"), "{out}");
    // A kept config whose bus the tools could not reach under the unit is pointed out.
    assert!(
        out.contains("bus.root = \"/tmp/pipebot/bus\", outside the unit's RuntimeDirectory"),
        "{out}"
    );
    assert!(has_line(
        &read(root, "etc/systemd/system/pipebot.service"),
        "ExecStart=/opt/pipebot/bin/pipebotd --config /etc/pipebot/pipebot.toml"
    ));
}

#[test]
fn without_bin_the_units_start_the_daemon_beside_this_executable() {
    // A copy of the tools in a directory of its own (current_exe() sees through symlinks),
    // first alone, then with a daemon beside it.
    let dir = tempfile::tempdir().unwrap();
    let bin = dir.path().join("bin");
    std::fs::create_dir(&bin).unwrap();
    let tools = bin.join("pipebot");
    std::fs::copy(BIN, &tools).unwrap();
    let run = |root: &Path| {
        Command::new(&tools)
            .env("PIPEBOT_CONFIG", "")
            .args(["install-service", "--root"])
            .arg(root)
            .output()
            .unwrap()
    };
    let root = dir.path().join("root");
    let out = run(&root);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(
        err.trim(),
        format!(
            "pipebot: install-service: no pipebotd next to {}: build it (cargo build --release \
             -p pipebot-daemon), or give --bin PATH",
            tools.display()
        )
    );
    assert!(!root.join("etc").exists());

    let daemon = bin.join("pipebotd");
    std::fs::write(&daemon, b"#!/bin/sh\n").unwrap();
    let out = ok(&run(&root));
    let unit = read(&root, "etc/systemd/system/pipebot.service");
    let shown = daemon.display().to_string();
    let hidden = ["/home/", "/root/", "/run/user/"]
        .iter()
        .any(|h| shown.starts_with(h));
    if hidden {
        assert!(
            has_line(
                &unit,
                "ExecStart=/usr/local/bin/pipebotd --config /etc/pipebot/pipebot.toml"
            ),
            "{unit}"
        );
        assert!(root.join("usr/local/bin/pipebotd").exists(), "{out}");
        assert!(root.join("usr/local/bin/pipebot").exists(), "{out}");
    } else {
        assert!(
            has_line(
                &unit,
                &format!("ExecStart={shown} --config /etc/pipebot/pipebot.toml")
            ),
            "{unit}"
        );
    }
}

#[test]
fn bad_bin_paths_are_usage_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = install(dir.path(), &["--bin", "relative/pipebot"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("--bin relative/pipebot"), "{err}");
    assert!(!dir.path().join("etc").exists());
}

#[test]
fn systemd_analyze_verify_accepts_the_installed_units() {
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        eprintln!(
            "SKIPPED: systemd-analyze is not installed (apt-get install systemd); CI installs it"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    // ExecStart must name an existing executable: the binary under test.
    ok(&install(root, &["--bin", BIN]));
    let units = root.join("etc/systemd/system");
    // A template is verified as an instance: a copy named like one (verify takes a symlink
    // for an alias).
    let instance = root.join("pipebot@mcu.service");
    std::fs::copy(units.join("pipebot@.service"), &instance).unwrap();
    for unit in [units.join("pipebot.service"), instance] {
        let out = Command::new("systemd-analyze")
            .args(["verify", "--man=no"])
            .arg(&unit)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        // verify exits 0 even for unknown keys: any message at all is a finding.
        assert!(
            out.status.success() && err.trim().is_empty(),
            "systemd-analyze verify {} ({:?}):\n{err}",
            unit.display(),
            out.status
        );
    }
}

#[test]
fn systemd_sysusers_creates_the_pipebot_user_in_dialout_from_the_installed_file() {
    if Command::new("systemd-sysusers")
        .arg("--version")
        .output()
        .is_err()
    {
        eprintln!(
            "SKIPPED: systemd-sysusers is not installed (apt-get install systemd); CI installs it"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    ok(&install(root, &["--bin", BIN]));
    // An empty user database below the root: the host's is never touched.
    for f in ["passwd", "group", "shadow", "gshadow"] {
        std::fs::write(root.join("etc").join(f), "").unwrap();
    }
    let out = Command::new("systemd-sysusers")
        .arg(format!("--root={}", root.display()))
        .arg(root.join("usr/lib/sysusers.d/pipebot.conf"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let passwd = read(root, "etc/passwd");
    let user = passwd
        .lines()
        .find(|l| l.starts_with("pipebot:"))
        .unwrap_or_else(|| panic!("{passwd}"));
    assert!(
        user.ends_with(":/var/lib/pipebot:/usr/sbin/nologin"),
        "{user}"
    );
    let group = read(root, "etc/group");
    assert!(
        group
            .lines()
            .any(|l| l.starts_with("dialout:") && l.ends_with(":pipebot")),
        "{group}"
    );
}

#[test]
fn a_given_config_is_checked_and_installed_instead_of_the_default() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("root");
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[link]\nbaud = 9600\n").unwrap();
    let out = Command::new(BIN)
        .arg("--config")
        .arg(&bad)
        .args(["install-service", "--bin", BIN, "--root"])
        .arg(&root)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("link.baud"), "{err}");
    assert!(!root.exists(), "a refused config must install nothing");

    let good = dir.path().join("robot.toml");
    let text = "[bus]\nroot = \"/run/pipebot/bus\"\n[link]\nport = \"/dev/ttyACM0\"\n";
    std::fs::write(&good, text).unwrap();
    let out = Command::new(BIN)
        .arg("--config")
        .arg(&good)
        .args(["install-service", "--bin", BIN, "--root"])
        .arg(&root)
        .output()
        .unwrap();
    let stdout = ok(&out);
    assert_eq!(read(&root, "etc/pipebot/pipebot.toml"), text);
    assert!(!stdout.contains("warning"), "{stdout}");
}

/// The overall exposure `systemd-analyze security --offline=yes` gives `unit`, with its
/// summary line (`None`, printed, where systemd-analyze is absent).
fn exposure(unit: &Path) -> Option<(f64, String)> {
    let out = Command::new("systemd-analyze")
        .args(["security", "--offline=yes", "--no-pager"])
        .arg(unit)
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let line = text
        .lines()
        .find(|l| l.contains("Overall exposure level"))
        .unwrap_or_else(|| {
            panic!(
                "no exposure level for {} ({:?}):\n{text}\n{}",
                unit.display(),
                out.status,
                String::from_utf8_lossy(&out.stderr)
            )
        })
        .to_owned();
    let score = line
        .split(':')
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("unreadable exposure line {line:?}"));
    Some((score, line))
}

/// Both units, as installed, are rated at most 2.0 by `systemd-analyze security` (3.2
/// before), with the real-time settings still in them.
#[test]
fn systemd_analyze_security_rates_both_units_at_most_2() {
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        eprintln!(
            "SKIPPED: systemd-analyze is not installed (apt-get install systemd); CI installs it"
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    ok(&install(root, &["--bin", BIN]));
    let units = root.join("etc/systemd/system");
    // The template is rated as an instance (a copy named like one).
    let instance = root.join("pipebot@navigation.service");
    std::fs::copy(units.join("pipebot@.service"), &instance).unwrap();
    for unit in [units.join("pipebot.service"), instance] {
        let text = std::fs::read_to_string(&unit).unwrap();
        for line in ["LimitRTPRIO=90", "LimitMEMLOCK=infinity"] {
            assert!(has_line(&text, line), "{} lacks {line}", unit.display());
        }
        let (score, line) = exposure(&unit).expect("systemd-analyze ran for --version");
        eprintln!("{line}");
        assert!(score <= 2.0, "{}: {line}", unit.display());
    }
}

/// iceoryx2's own tools read no pipebot setting: `install-service` lays down the system-wide
/// `/etc/iceoryx2/iceoryx2.toml` with the service's bus (root `/run/pipebot/bus/`, prefix
/// `pipebot_`), which iceoryx2 itself reads back as such; another iceoryx2 user's file is
/// kept, saying how to point `iox2` at pipebot's bus.
#[test]
fn the_iceoryx2_configuration_names_the_services_bus() {
    use iceoryx2::config::Config;
    use iceoryx2::prelude::{FilePath, SemanticString};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let out = ok(&install(root, &["--bin", BIN]));
    assert!(out.contains("etc/iceoryx2/iceoryx2.toml"), "{out}");
    let file = root.join("etc/iceoryx2/iceoryx2.toml");
    let read = Config::from_file(&FilePath::new(file.to_str().unwrap().as_bytes()).unwrap())
        .expect("iceoryx2 reads the installed file");
    let installed = pipebot_config::Config::load(Some(&root.join("etc/pipebot/pipebot.toml")))
        .unwrap()
        .config;
    assert_eq!(
        read.global.root_path().to_string(),
        format!("{}/", installed.bus.root.display())
    );
    assert_eq!(read.global.prefix.to_string(), installed.bus.prefix);
    // Another program's configuration there is left alone.
    std::fs::write(&file, "[global]\nprefix = \"other_\"\n").unwrap();
    let out = ok(&install(root, &["--bin", BIN]));
    assert!(
        out.contains("another iceoryx2 configuration, left as it is"),
        "{out}"
    );
    assert_eq!(
        std::fs::read_to_string(&file).unwrap(),
        "[global]\nprefix = \"other_\"\n"
    );
}

/// With the file `pipebot schema --iceoryx2` prints, iceoryx2-cli's `iox2 service list` (0.10)
/// lists pipebot's topics of a live bus. Needs `iox2` (`cargo install iceoryx2-cli --version
/// 0.10.0`): without it the test says SKIPPED, except when `$PIPEBOT_IOX2` names it (then it
/// must run).
#[test]
fn iox2_lists_the_topics_with_the_printed_configuration() {
    let required = std::env::var("PIPEBOT_IOX2").ok();
    let iox2 = required.clone().unwrap_or_else(|| "iox2".to_owned());
    if Command::new(&iox2).arg("--version").output().is_err() {
        assert!(required.is_none(), "$PIPEBOT_IOX2={iox2} does not run");
        eprintln!("SKIPPED: no iox2 (cargo install iceoryx2-cli --version 0.10.0)");
        return;
    }
    let bus = pipebot_system_tests::TestBus::new();
    let opened = bus.open("iox2-test");
    let _imu = opened.publisher(&pipebot_msgs::topics::IMU, 0).unwrap();
    let out = Command::new(BIN)
        .env("PIPEBOT_CONFIG", "")
        .envs(bus.pipebot_env())
        .args(["schema", "--iceoryx2"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // iceoryx2 looks for ./config/iceoryx2.toml first.
    let cwd = tempfile::tempdir().unwrap();
    std::fs::create_dir(cwd.path().join("config")).unwrap();
    std::fs::write(cwd.path().join("config/iceoryx2.toml"), &out.stdout).unwrap();
    // `iox2 service` runs the `iox2-service` beside it, found on the PATH.
    let mut path = std::env::var_os("PATH").unwrap_or_default();
    if let Some(dir) = Path::new(&iox2)
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
    {
        let mut dirs = vec![dir.to_path_buf()];
        dirs.extend(std::env::split_paths(&path));
        path = std::env::join_paths(dirs).unwrap();
    }
    let listed = Command::new(&iox2)
        .args(["service", "list"])
        .env("PATH", path)
        .current_dir(cwd.path())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&listed.stdout);
    assert!(
        listed.status.success() && text.contains("pipebot/imu"),
        "iox2 service list ({:?}):\n{text}\n{}",
        listed.status,
        String::from_utf8_lossy(&listed.stderr)
    );
}
