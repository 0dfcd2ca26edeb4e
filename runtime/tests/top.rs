//! `pipebot top` from the outside: `--once` against a running `pipebot run --sim` on an
//! isolated bus (rates judged from the samples' own stamps, panels filled, exit 0), against
//! an empty bus (exit 1, a clear message), and the UI refusing a non-terminal.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pipebot_msgs::topics;
use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::Daemon;

fn pipebot(bus: &TestBus) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    // No installed config and no stray overrides: the test bus only.
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env());
    cmd
}

fn output(cmd: &mut Command) -> (Option<i32>, String, String) {
    let o = cmd.stdin(Stdio::null()).output().unwrap();
    (
        o.status.code(),
        String::from_utf8(o.stdout).unwrap(),
        String::from_utf8(o.stderr).unwrap(),
    )
}

/// The lines of the panel titled `title` (up to the blank line that ends it).
fn panel<'a>(out: &'a str, title: &str) -> Vec<&'a str> {
    out.lines()
        .skip_while(|l| *l != title)
        .skip(1)
        .take_while(|l| !l.is_empty())
        .collect()
}

#[test]
fn once_against_a_simulated_daemon_shows_rates_safety_and_mission() {
    let bus = TestBus::new();
    let logs = tempfile::tempdir().unwrap();
    let mut cmd = pipebot(&bus);
    cmd.args(["run", "--sim"]);
    let mut daemon = Daemon::spawn("daemon", cmd, logs.path());

    // Up once the IMU streams and the watchdog and the navigator publish.
    let probe = bus.open("test-probe");
    let mut imu = None;
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        assert!(
            daemon.unexpected_exit().is_none() && Instant::now() < deadline,
            "the daemon did not come up:\n{}",
            daemon.stderr()
        );
        let status = probe.topic_status().unwrap();
        let publishing = |name: &str| status.iter().any(|s| s.name == name && s.publishers > 0);
        if publishing(topics::IMU.name)
            && publishing(topics::SAFETY.name)
            && publishing(topics::MISSION_STATUS.name)
        {
            let sub = imu.get_or_insert_with(|| probe.subscriber(&topics::IMU).unwrap());
            while sub.receive().unwrap().is_some() {}
            if sub.received() >= 3 {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(imu);

    let (code, out, err) = output(pipebot(&bus).args(["top", "--once", "--window", "1"]));
    assert_eq!(code, Some(0), "stdout:\n{out}\nstderr:\n{err}");
    assert!(!out.contains('\u{1b}'), "escape codes in:\n{out}");
    eprintln!("{out}");

    // IMU rate from the stamps, at the configured output data rate.
    let odr = f64::from(pipebot_config::Config::default().imu.odr_hz);
    let row = out
        .lines()
        .find(|l| l.starts_with("pipebot/imu "))
        .unwrap_or_else(|| panic!("no imu row:\n{out}"));
    let cells: Vec<&str> = row.split_whitespace().collect();
    let rate: f64 = cells[1]
        .parse()
        .unwrap_or_else(|_| panic!("no IMU rate in {row:?}"));
    assert!(
        (rate - odr).abs() <= 0.05 * odr,
        "IMU at {rate} Hz, configured {odr} Hz: {row}"
    );
    // PUB: the MCU node; RECV about a window's worth; LOST counted (a number; zero unless
    // this machine stalled `top` for a whole queue's worth, 160 ms).
    assert_eq!(cells[cells.len() - 4], "1", "{row}");
    let received: f64 = cells[cells.len() - 2].parse().unwrap();
    assert!(received >= 0.5 * odr, "{row}");
    let _: u64 = cells[cells.len() - 1].parse().unwrap();
    for t in &topics::ALL {
        assert!(
            out.lines().any(|l| l.starts_with(&format!("{} ", t.name))),
            "no row for {}:\n{out}",
            t.name
        );
    }

    let safety = panel(&out, "SAFETY");
    let mode = safety
        .iter()
        .find(|l| l[1..].trim_start().starts_with("mode"))
        .unwrap_or_else(|| panic!("no safety mode:\n{out}"));
    assert!(
        pipebot_msgs::SafetyMode::ALL
            .iter()
            .any(|m| mode.trim_end().ends_with(m.name())),
        "{mode}"
    );
    let mission = panel(&out, "MISSION");
    let state = mission
        .iter()
        .find(|l| l[1..].trim_start().starts_with("state"))
        .unwrap_or_else(|| panic!("no mission state:\n{out}"));
    assert!(
        pipebot_msgs::MissionState::ALL
            .iter()
            .any(|m| state.contains(&format!(" {} (mission", m.name()))),
        "{state}"
    );
    for title in ["CONTROLLER", "POSE", "LINK", "COMPONENTS"] {
        let p = panel(&out, title);
        assert!(
            !p.is_empty() && !p[0].contains("no sample"),
            "{title} empty:\n{out}"
        );
    }
    assert!(out.contains("\nALARMS\n"), "{out}");
    daemon.stop(Duration::from_secs(10));
}

#[test]
fn once_without_a_daemon_says_so_and_fails() {
    let bus = TestBus::new();
    let (code, out, err) = output(pipebot(&bus).args(["top", "--once", "--window", "0.2"]));
    assert_eq!(code, Some(1), "stdout:\n{out}\nstderr:\n{err}");
    assert!(out.is_empty(), "{out}");
    assert!(
        err.contains("no pipebot daemon on the bus at")
            && err.contains(bus.prefix())
            && err.contains("pipebot run"),
        "{err}"
    );
}

#[test]
fn the_ui_refuses_a_non_terminal_and_bad_options() {
    let bus = TestBus::new();
    let (code, _, err) = output(pipebot(&bus).arg("top"));
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("needs a terminal") && err.contains("pipebot top --once"),
        "{err}"
    );
    let (code, _, err) = output(pipebot(&bus).args(["top", "--once", "--window", "0"]));
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--window 0 is out of range"), "{err}");
}

/// Everything read from `master` so far, by a thread (the UI blocks if nobody reads).
fn drain(master: std::os::fd::OwnedFd) -> std::sync::Arc<std::sync::Mutex<Vec<u8>>> {
    use std::io::Read;
    let out = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let sink = out.clone();
    let mut file = std::fs::File::from(master);
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        // Ends with EIO once the child closed the slave.
        while let Ok(n) = file.read(&mut buf) {
            if n == 0 {
                break;
            }
            sink.lock().unwrap().extend_from_slice(&buf[..n]);
        }
    });
    out
}

/// A child process killed and reaped if the test fails before it exited.
struct Reaped(std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

#[test]
fn the_ui_draws_in_a_terminal_shows_the_alarm_and_quits_on_q_restoring_it() {
    use nix::sys::termios::{LocalFlags, tcgetattr};
    use pipebot_msgs::{FixedStr, SafetyMode, SafetyReason, SafetyState};
    use std::os::fd::AsFd;

    let bus = TestBus::new();
    let node = bus.open("test-watchdog");
    let mut safety = node.publisher(&topics::SAFETY, 7).unwrap();
    // The watchdog publishes at a fixed rate (a new subscriber gets its history sample once
    // the publisher next sends).
    let mut publish = || {
        safety
            .publish(SafetyState {
                header: pipebot_msgs::Header {
                    stamp_ns: pipebot_bus::monotonic_ns(),
                    ..Default::default()
                },
                mode: SafetyMode::SafeStop.into(),
                reason: SafetyReason::RecoveryFailed as u16,
                alarm: 1,
                detail: FixedStr::new("stall: wheel 2 not turning"),
                ..Default::default()
            })
            .unwrap();
    };
    publish();

    let size = nix::pty::Winsize {
        ws_row: 45,
        ws_col: 140,
        ws_xpixel: 0,
        ws_ypixel: 0,
    };
    let pty = nix::pty::openpty(Some(&size), None).expect("openpty");
    // openpty leaves the master inheritable: a UI holding it would never see a hangup.
    nix::fcntl::fcntl(
        &pty.master,
        nix::fcntl::FcntlArg::F_SETFD(nix::fcntl::FdFlag::FD_CLOEXEC),
    )
    .unwrap();
    let cooked = tcgetattr(pty.slave.as_fd()).unwrap();
    assert!(
        cooked
            .local_flags
            .contains(LocalFlags::ICANON | LocalFlags::ECHO)
    );
    let slave = || Stdio::from(pty.slave.try_clone().unwrap());
    // A session of its own: no controlling terminal, so the UI sees only the pty (not the
    // terminal the tests may run in).
    let child = Command::new("setsid")
        .arg(env!("CARGO_BIN_EXE_pipebot"))
        .args(["top", "--refresh-hz", "10"])
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .env("TERM", "xterm-256color")
        .envs(bus.pipebot_env())
        .stdin(slave())
        .stdout(slave())
        .stderr(slave())
        .spawn()
        .unwrap();
    let mut child = Reaped(child);
    let writer = pty.master.try_clone().unwrap();
    let screen = drain(pty.master);
    // The screen a 140×45 terminal shows after everything the UI wrote so far.
    let parse = || {
        let nz = |n: u16| std::num::NonZero::new(n).unwrap();
        let mut p = vt100::Parser::new(nz(size.ws_row), nz(size.ws_col), 0);
        p.process(&screen.lock().unwrap());
        p
    };
    let text = || parse().screen().contents();
    // Where the alarm is on a screen that shows it, the topic table and the safety row with
    // its one publisher (RATE, AGE "13 ms", then PUB); `None` before (or mid-frame: the pty
    // may hand over a frame in pieces).
    let alarm_at = |p: &vt100::Parser| {
        let rows: Vec<String> = p.screen().rows(0, size.ws_col).collect();
        rows.iter().find(|r| r.contains("pipebot/link"))?;
        let safety_row = rows.iter().find(|r| r.contains("pipebot/safety "))?;
        let cells: Vec<&str> = safety_row.split_whitespace().collect();
        let ms = cells.iter().position(|c| *c == "ms")?;
        (cells.get(ms + 1) == Some(&"1")).then_some(())?;
        rows.iter().enumerate().find_map(|(y, r)| {
            r.find("ALARM SafeStop: RecoveryFailed (stall: wheel 2 not turning)")
                .map(|i| (y as u16, r[..i].chars().count() as u16))
        })
    };
    let deadline = Instant::now() + Duration::from_secs(10);
    let (shown, (y, x)) = loop {
        let p = parse();
        if let Some(at) = alarm_at(&p) {
            break (p, at);
        }
        assert!(
            Instant::now() < deadline && child.0.try_wait().unwrap().is_none(),
            "the UI did not draw the alarm:\n{}",
            text()
        );
        publish();
        std::thread::sleep(Duration::from_millis(50));
    };
    let cell = shown.screen().cell(y, x).unwrap();
    assert_eq!(cell.fgcolor(), vt100::Color::Idx(1), "the alarm is not red");
    assert!(cell.bold(), "the alarm is not bold");
    assert!(shown.screen().alternate_screen());
    let raw = tcgetattr(pty.slave.as_fd()).unwrap();
    assert!(
        !raw.local_flags.contains(LocalFlags::ICANON),
        "not in raw mode"
    );

    nix::unistd::write(&writer, b"q").unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let status = loop {
        if let Some(s) = child.0.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.0.kill();
            panic!("the UI did not quit on q:\n{}", text());
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(status.success(), "{status:?}");
    let restored = tcgetattr(pty.slave.as_fd()).unwrap();
    assert!(
        restored
            .local_flags
            .contains(LocalFlags::ICANON | LocalFlags::ECHO),
        "the terminal was left in raw mode"
    );
    std::thread::sleep(Duration::from_millis(100));
    assert!(
        !parse().screen().alternate_screen(),
        "the alternate screen was not left"
    );
}
