//! `pipebot probe …` from the outside: its usage errors (one line naming the argument, exit 2,
//! nothing sent, judged against a probe server in this process that counts what reaches it),
//! no daemon on the bus (exit 1, the client's message), and the real daemon's probe service
//! (`pipebot run --only probes`, probes enabled) with no node: a calibration is forwarded on
//! `pipebot/probe/cmd`, a reply from this process (not the daemon) is ignored, and the
//! operator is told the node did not answer. The end-to-end test with the real node is the
//! lead's, once the node's side has landed.
//!
//! Wall-clock time is only waited on (the daemon coming up, the service's timeout), never
//! asserted.

use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use pipebot_bus::PROBE_SERVICE;
use pipebot_msgs::{
    CalPoint, FixedStr, ProbeAction, ProbeReply, ProbeRequest, Quantity, source, topics,
};
use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::{Daemon, strip_ansi};

/// Longer than anything here takes on a loaded machine: only a hang gets there.
const HANG: Duration = Duration::from_secs(90);

fn pipebot(bus: &TestBus) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    // No installed config and no stray overrides: the test bus only.
    cmd.env_remove("PIPEBOT_CONFIG")
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env());
    cmd
}

fn run(cmd: &mut Command) -> (Option<i32>, String, String) {
    let Output {
        status,
        stdout,
        stderr,
    } = cmd.output().unwrap();
    (
        status.code(),
        String::from_utf8(stdout).unwrap(),
        String::from_utf8(stderr).unwrap(),
    )
}

/// A probe server that answers everything accepted and counts what reaches it.
struct CountingServer {
    requests: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl CountingServer {
    fn start(bus: &TestBus) -> Self {
        let opts = bus.options("counting-probe-server");
        let requests = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let (count, flag) = (requests.clone(), stop.clone());
        let (ready_tx, ready_rx) = mpsc::channel();
        let thread = std::thread::spawn(move || {
            let bus = pipebot_bus::Bus::open(&opts).unwrap();
            let mut server = bus
                .server::<ProbeRequest, ProbeReply>(PROBE_SERVICE)
                .unwrap();
            ready_tx.send(()).unwrap();
            while !flag.load(Ordering::Relaxed) {
                server
                    .poll(|req| {
                        count.fetch_add(1, Ordering::Relaxed);
                        ProbeReply {
                            request_id: req.request_id,
                            accepted: 1,
                            message: FixedStr::new("ph: 1 point, calibrated 2026-12-20 09:14 UTC"),
                            ..Default::default()
                        }
                    })
                    .unwrap();
                std::thread::sleep(Duration::from_millis(2));
            }
        });
        ready_rx.recv().unwrap();
        Self {
            requests,
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for CountingServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[test]
fn usage_errors_name_the_argument_exit_2_and_send_nothing() {
    let bus = TestBus::new();
    let server = CountingServer::start(&bus);
    for (args, line) in [
        (
            &["calibrate", "chlorine", "mid", "7"][..],
            "pipebot: PROBE \"chlorine\": not a probe; expected one of rtd, ph, orp, ec, do",
        ),
        (
            &["calibrate", "ph", "dry"],
            "pipebot: POINT \"dry\": ph has no calibration point dry; its points: mid, low, high",
        ),
        (
            &["calibrate", "do", "mid"],
            "pipebot: POINT \"mid\": do has no calibration point mid; its points: atmospheric, \
             zero",
        ),
        (
            &["calibrate", "ph", "mid"],
            "pipebot: VALUE: ph mid needs the standard's value (the mid buffer (pH 7.00); first: \
             clears low and high)",
        ),
        (
            &["calibrate", "ph", "mid", "seven"],
            "pipebot: VALUE \"seven\": not a number",
        ),
        (
            &["calibrate", "ph", "high", "14.5"],
            "pipebot: VALUE 14.5 is out of range: a pH standard is 0 to 14 pH",
        ),
        (
            &["calibrate", "ec", "0"],
            "pipebot: POINT 0 is out of range: a conductivity standard is above 0 µS/cm (the \
             circuit cannot calibrate to 0: that is the dry point)",
        ),
        (
            &["calibrate", "ec", "low", "-5"],
            "pipebot: VALUE -5 is out of range: a conductivity standard is above 0 µS/cm (the \
             circuit cannot calibrate to 0: that is the dry point)",
        ),
        (
            &["calibrate", "orp", "-1020"],
            "pipebot: POINT -1020 is out of range: an ORP standard is -1019.9 to 1019.9 mV",
        ),
        (
            &["calibrate", "rtd", "1300"],
            "pipebot: POINT 1300 is out of range: a temperature standard is -126 to 1254 °C",
        ),
        (
            &["calibrate", "ec", "dry", "3"],
            "pipebot: VALUE \"3\": ec dry takes no value",
        ),
        (
            &["calibrate", "ph"],
            "pipebot: POINT: missing; ph's points: mid, low, high",
        ),
        (
            &["calibrate"],
            "pipebot: PROBE: missing; expected one of rtd, ph, orp, ec, do",
        ),
        (
            &["clear", "pressure"],
            "pipebot: PROBE \"pressure\": not a probe; expected one of rtd, ph, orp, ec, do",
        ),
        (
            &["read", "chlorine"],
            "pipebot: PROBE \"chlorine\": not a probe; expected one of rtd, ph, orp, ec, do",
        ),
        (
            &["list", "--timeout", "0"],
            "pipebot: --timeout 0 is out of range, expected 0 < S <= 600",
        ),
    ] {
        let (code, out, err) = run(pipebot(&bus).arg("probe").args(args));
        assert_eq!(code, Some(2), "probe {args:?}: {err}");
        assert!(out.is_empty(), "probe {args:?}: {out}");
        assert_eq!(err.trim_end(), line, "probe {args:?}");
    }
    assert_eq!(
        server.requests.load(Ordering::Relaxed),
        0,
        "nothing was sent"
    );

    // The same server answers well-formed requests: the refusals above were the CLI's.
    let (code, out, err) = run(pipebot(&bus).args(["probe", "calibrate", "orp", "-50"]));
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(out, "ph: 1 point, calibrated 2026-12-20 09:14 UTC\n");
    assert_eq!(server.requests.load(Ordering::Relaxed), 1);
}

#[test]
fn no_daemon_exits_1_with_the_clients_message() {
    let bus = TestBus::new();
    let (code, out, err) = run(pipebot(&bus).args(["probe", "list", "--timeout", "0.3"]));
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(out.is_empty(), "{out}");
    assert!(err.contains(PROBE_SERVICE), "{err}");
    assert!(
        err.contains("no probe service on the bus: is the daemon running with probes enabled?"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "{err}");
}

/// Waits until the daemon's stderr holds `needle`.
fn wait_for_log(d: &mut Daemon, needle: &str) {
    let end = Instant::now() + HANG;
    loop {
        if strip_ansi(&d.stderr()).contains(needle) {
            return;
        }
        assert!(
            d.unexpected_exit().is_none(),
            "the daemon exited: {}",
            d.stderr()
        );
        assert!(Instant::now() < end, "no {needle:?} in: {}", d.stderr());
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn the_daemons_probe_service_forwards_a_calibration_and_says_when_no_node_answers() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let record = dir.path().join("probes.toml");
    let mut cmd = pipebot(&bus);
    cmd.env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC")
        .env("PIPEBOT__PROBES__ENABLED", "true")
        .env("PIPEBOT__PROBES__CALIBRATION_FILE", &record)
        .args(["run", "--only", "probes"]);
    let mut daemon = Daemon::spawn("pipebot", cmd, dir.path());
    wait_for_log(&mut daemon, "probe service up");

    // This test's subscriber sees what the node would get.
    let b = bus.open("node-watcher");
    let mut commands = b.subscriber(&topics::PROBE_CMD).unwrap();
    let mut replies = b
        .publisher(&topics::PROBE_REPLY, source::id(source::LINK, 0))
        .unwrap();
    let cli = std::thread::spawn({
        let mut c = pipebot(&bus);
        c.args(["probe", "calibrate", "ph", "mid", "7.00", "--timeout", "60"]);
        move || run(&mut c)
    });
    let end = Instant::now() + HANG;
    let cmd = loop {
        if let Some(c) = commands.receive_copy().unwrap() {
            break c;
        }
        assert!(
            Instant::now() < end,
            "no command forwarded: {}",
            daemon.stderr()
        );
        std::thread::sleep(Duration::from_millis(2));
    };
    assert_eq!(cmd.action.get(), Some(ProbeAction::Calibrate));
    assert_eq!(cmd.quantity.get(), Some(Quantity::Ph));
    assert_eq!(cmd.point.get(), Some(CalPoint::Mid));
    assert_eq!(cmd.value, 7.0);
    assert_eq!(cmd.header.source, source::id(source::PROBES, 0));

    // An acceptance from this process, which is not the daemon: ignored.
    let mut forged = ProbeReply {
        request_id: cmd.request_id,
        accepted: 1,
        calibration_points: 1,
        message: FixedStr::new("FORGED"),
        ..Default::default()
    };
    forged.header.stamp_ns = pipebot_bus::monotonic_ns();
    replies.publish(forged).unwrap();

    let (code, out, err) = cli.join().unwrap();
    assert_eq!(code, Some(1), "{out}{err}");
    assert!(out.is_empty(), "{out}");
    assert_eq!(
        err.trim_end(),
        "pipebot: probe calibrate: no answer from the node within 12.0 s: is the mcu component \
         running with probes enabled, and the MCU link up? The circuit may still have been \
         changed: `pipebot probe list` shows its points"
    );
    assert!(
        !record.exists(),
        "nothing recorded without the node's answer"
    );

    // A list with no node: the same answer, without the warning about calibrations.
    let (code, out, err) = run(pipebot(&bus).args(["probe", "list", "--timeout", "60"]));
    assert_eq!(code, Some(1), "{out}{err}");
    assert_eq!(
        err.trim_end(),
        "pipebot: probe list: no answer from the node within 12.0 s: is the mcu component \
         running with probes enabled, and the MCU link up?"
    );
    let list = commands
        .receive_copy()
        .unwrap()
        .expect("the list was forwarded");
    assert_eq!(list.action.get(), Some(ProbeAction::List));
    assert_ne!(list.request_id, cmd.request_id, "a fresh id per request");

    assert!(daemon.unexpected_exit().is_none(), "{}", daemon.stderr());
    daemon.stop(Duration::from_secs(10));
}
