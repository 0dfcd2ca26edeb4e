//! Nothing foreign publishes on a live bus: a replay, or a second daemon,
//! looks at the bus itself (a live daemon's mark under that root and prefix), whatever its own
//! configuration says, and refuses with one line and exit code 2. Daemons split over
//! processes (`run --only` on disjoint components) still run side by side.

use std::path::Path;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use pipebot_msgs::{BusMessage, topics};
use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::Daemon;

/// The binary under test: this build's, or `$PIPEBOT_BIN` (e.g. an older build).
fn pipebot(bus: &TestBus) -> Command {
    let bin = std::env::var_os("PIPEBOT_BIN")
        .filter(|p| !p.is_empty())
        .unwrap_or_else(|| env!("CARGO_BIN_EXE_pipebot").into());
    let mut cmd = Command::new(bin);
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env());
    cmd
}

/// The process that created an iceoryx2 port (iceoryx2 0.10 embeds the creator's pid in bits
/// 64..96 of every port id).
fn creator(id: u128) -> u32 {
    (id >> 64) as u32
}

/// Counts the samples on one topic by the pid of the process whose publisher sent them.
struct Counter<T: BusMessage> {
    sub: pipebot_bus::Subscriber<T>,
    from: std::collections::BTreeMap<u32, u64>,
}

impl<T: BusMessage> Counter<T> {
    fn new(bus: &pipebot_bus::Bus, topic: &pipebot_msgs::Topic<T>) -> Self {
        Self {
            sub: bus.subscriber(topic).unwrap(),
            from: Default::default(),
        }
    }

    fn poll(&mut self) {
        while let Some(s) = self.sub.receive().unwrap() {
            *self
                .from
                .entry(creator(s.header().publisher_id().value()))
                .or_default() += 1;
        }
    }

    fn from(&self, pid: u32) -> u64 {
        self.from.get(&pid).copied().unwrap_or(0)
    }
}

/// Runs `cmd` to its end while `poll` reads the bus; its output and pid.
fn run_polling(mut cmd: Command, mut poll: impl FnMut()) -> (Output, u32) {
    let child = cmd
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id();
    let waiter = std::thread::spawn(move || child.wait_with_output().unwrap());
    while !waiter.is_finished() {
        poll();
        std::thread::sleep(Duration::from_millis(2));
    }
    let out = waiter.join().unwrap();
    // Samples still in flight.
    let end = Instant::now() + Duration::from_millis(300);
    while Instant::now() < end {
        poll();
        std::thread::sleep(Duration::from_millis(5));
    }
    (out, pid)
}

fn observer(bus: &TestBus, prefix: Option<&str>) -> pipebot_bus::Bus {
    let mut opts = bus.options("test-observer");
    opts.cleanup_dead_nodes = false;
    if let Some(p) = prefix {
        opts.prefix = Some(p.to_owned());
    }
    pipebot_bus::Bus::open(&opts).unwrap()
}

/// Waits (generously) until `daemon` publishes an IMU sample, seen by `imu`.
fn wait_for_imu(imu: &mut Counter<pipebot_msgs::ImuSample>, daemon: &mut Daemon) {
    let end = Instant::now() + Duration::from_secs(30);
    while imu.from(daemon.pid()) == 0 {
        imu.poll();
        if let Some(s) = daemon.unexpected_exit() {
            panic!("{} exited ({s}):\n{}", daemon.name(), daemon.stderr());
        }
        assert!(Instant::now() < end, "no IMU from {}", daemon.name());
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn record(bus: &TestBus, file: &Path) {
    let out = pipebot(bus)
        .args([
            "record",
            "pipebot/imu",
            "pipebot/wheels",
            "pipebot/pose",
            "--duration",
            "1",
            "-o",
        ])
        .arg(file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "record failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_replay_aimed_at_a_live_daemons_bus_is_refused_whatever_its_configuration_says() {
    let bus = TestBus::new();
    let logs = tempfile::tempdir().unwrap();
    let file = logs.path().join("live.mcap");
    let live = observer(&bus, None);
    let mut imu = Counter::new(&live, &topics::IMU);
    let mut wheels = Counter::new(&live, &topics::WHEELS);
    let mut pose = Counter::new(&live, &topics::POSE);
    let mut daemon = Daemon::spawn(
        "daemon",
        {
            let mut c = pipebot(&bus);
            c.args(["run", "--sim"]);
            c
        },
        logs.path(),
    );
    wait_for_imu(&mut imu, &mut daemon);
    record(&bus, &file);

    // The replay's own configuration names another prefix; --prefix names the live one.
    let mut cmd = pipebot(&bus);
    cmd.env("PIPEBOT__BUS__PREFIX", format!("{}other_", bus.prefix()))
        .args(["replay", "--speed", "5", "--prefix", bus.prefix()])
        .arg(&file);
    let (out, pid) = run_polling(cmd, || {
        imu.poll();
        wheels.poll();
        pose.poll();
    });
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
    assert!(
        stderr.contains(&format!("pid {}", daemon.pid())) && stderr.contains("live robot"),
        "{stderr}"
    );
    let published = imu.from(pid) + wheels.from(pid) + pose.from(pid);
    assert_eq!(published, 0, "the refused replay published on the live bus");
    assert!(
        imu.from(daemon.pid()) > 0,
        "the observer hears the live bus"
    );

    // The same replay onto a bus no daemon runs on plays, and the counting sees it: what the
    // refusal above kept off the live bus.
    let other = format!("{}free_", bus.prefix());
    let free = observer(&bus, Some(&other));
    let mut free_imu = Counter::new(&free, &topics::IMU);
    let mut cmd = pipebot(&bus);
    cmd.env("PIPEBOT__BUS__PREFIX", format!("{}other_", bus.prefix()))
        .args(["replay", "--speed", "5", "--prefix", &other])
        .arg(&file);
    let (out, pid) = run_polling(cmd, || free_imu.poll());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(free_imu.from(pid) > 50, "{} replayed", free_imu.from(pid));
    daemon.stop(Duration::from_secs(10));
}

#[test]
fn a_second_daemon_on_the_bus_is_refused_and_disjoint_only_runs_beside_it() {
    let bus = TestBus::new();
    let logs = tempfile::tempdir().unwrap();
    let live = observer(&bus, None);
    let mut beats = live.subscriber(&topics::HEARTBEAT).unwrap();
    let run = |args: &[&str]| {
        let mut c = pipebot(&bus);
        c.arg("run").args(args);
        c
    };
    let mut first = Daemon::spawn("navigation", run(&["--only", "navigation"]), logs.path());
    // Up: its navigation component beats.
    let heard = |beats: &mut pipebot_bus::Subscriber<pipebot_msgs::Heartbeat>,
                 d: &mut Daemon,
                 component: &str| {
        let end = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(h) = beats.receive_copy().unwrap()
                && h.pid == d.pid()
                && h.component.as_str() == component
            {
                return;
            }
            if let Some(s) = d.unexpected_exit() {
                panic!("{} exited ({s}):\n{}", d.name(), d.stderr());
            }
            assert!(Instant::now() < end, "no heartbeat of {component}");
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    heard(&mut beats, &mut first, "navigation");

    // Disjoint components in a second process: a split deployment, accepted.
    let mut second = Daemon::spawn("health", run(&["--only", "health"]), logs.path());
    heard(&mut beats, &mut second, "health");

    // Anything that would run a component again is refused with one line, exit 2.
    for (args, clash) in [
        (&["--sim"][..], "navigation"),
        (&[][..], "navigation"),
        (&["--only", "health,watchdog"][..], "health"),
        (&["--only", "navigation"][..], "navigation"),
    ] {
        let out = run(args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "run {args:?}: {stderr}");
        assert_eq!(
            stderr.lines().count(),
            1,
            "run {args:?}: one line: {stderr}"
        );
        assert!(
            stderr.contains("already runs") && stderr.contains(clash),
            "run {args:?}: {stderr}"
        );
    }
    // A tool that drives the motors and publishes the sensors is refused beside them too.
    let out = pipebot(&bus)
        .args(["calibrate", "--sim", "-o"])
        .arg(logs.path().join("cal.toml"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "calibrate: {stderr}");
    assert!(
        stderr.contains("stop the daemon first") && stderr.contains(&first.pid().to_string()),
        "calibrate: {stderr}"
    );
    assert!(!logs.path().join("cal.toml").exists());
    // Both first daemons still run, untouched.
    assert!(first.unexpected_exit().is_none(), "{}", first.stderr());
    assert!(second.unexpected_exit().is_none(), "{}", second.stderr());
    first.stop(Duration::from_secs(10));
    second.stop(Duration::from_secs(10));
}

#[test]
fn a_replay_stops_when_a_daemon_starts_on_its_bus() {
    let bus = TestBus::new();
    let logs = tempfile::tempdir().unwrap();
    let file = logs.path().join("live.mcap");
    let live = observer(&bus, None);
    let mut imu = Counter::new(&live, &topics::IMU);
    let mut daemon = Daemon::spawn(
        "daemon",
        {
            let mut c = pipebot(&bus);
            c.args(["run", "--sim"]);
            c
        },
        logs.path(),
    );
    wait_for_imu(&mut imu, &mut daemon);
    record(&bus, &file);
    daemon.stop(Duration::from_secs(10));

    // A slow replay (1 s recorded, 20 s played) onto a free bus, then a daemon there.
    let other = format!("{}free_", bus.prefix());
    let mut replay = Daemon::spawn(
        "replay",
        {
            let mut c = pipebot(&bus);
            c.args(["replay", "--speed", "0.05", "--prefix", &other])
                .arg(&file);
            c
        },
        logs.path(),
    );
    let end = Instant::now() + Duration::from_secs(30);
    while !replay.stderr().contains("replaying") {
        assert!(Instant::now() < end, "the replay did not start");
        std::thread::sleep(Duration::from_millis(10));
    }
    let mut late = Daemon::spawn(
        "late-daemon",
        {
            let mut c = pipebot(&bus);
            c.env("PIPEBOT__BUS__PREFIX", &other)
                .args(["run", "--only", "health"]);
            c
        },
        logs.path(),
    );
    let end = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(s) = replay.exited() {
            break s;
        }
        assert!(
            Instant::now() < end,
            "the replay went on beside a daemon:\n{}",
            replay.stderr()
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    assert_eq!(status.code(), Some(1), "{}", replay.stderr());
    assert!(
        replay.stderr().contains(&format!("pid {}", late.pid())),
        "{}",
        replay.stderr()
    );
    late.stop(Duration::from_secs(10));
}

#[test]
fn of_two_daemons_started_at_once_exactly_one_runs() {
    let bus = TestBus::new();
    let logs = tempfile::tempdir().unwrap();
    for round in 0..10 {
        let spawn = |n: &str| {
            let mut c = pipebot(&bus);
            c.args(["run", "--only", "navigation"]);
            Daemon::spawn(&format!("{n}-{round}"), c, logs.path())
        };
        let mut a = spawn("a");
        let mut b = spawn("b");
        // The younger mark refuses within its start; give both time to decide.
        let end = Instant::now() + Duration::from_secs(30);
        let refused = loop {
            match (a.exited(), b.exited()) {
                (Some(s), None) => break (s, a.stderr(), &mut b),
                (None, Some(s)) => break (s, b.stderr(), &mut a),
                (Some(x), Some(y)) => panic!(
                    "round {round}: both exited ({x}, {y}):\n{}\n{}",
                    a.stderr(),
                    b.stderr()
                ),
                (None, None) => {
                    assert!(Instant::now() < end, "round {round}: neither refused");
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        };
        let (status, stderr, survivor) = refused;
        assert_eq!(status.code(), Some(2), "round {round}: {stderr}");
        // The other keeps running.
        std::thread::sleep(Duration::from_millis(500));
        assert!(
            survivor.exited().is_none(),
            "round {round}: the older daemon stopped too:\n{}",
            survivor.stderr()
        );
        a.stop(Duration::from_secs(10));
        b.stop(Duration::from_secs(10));
    }
}
