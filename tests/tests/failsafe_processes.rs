//! Fault injection across processes: the daemon split over three processes on one
//! isolated bus — `pipebot run --only health,mcu,navigation`, `--only watchdog` and
//! `--only controller` — against one virtual MCU with the physical plant, owned by this test,
//! on the default network (`deploy/routes/default.toml`) with the mission started by itself.
//! Each test lets the robot travel along the first straight, injects one fault, and judges:
//!
//! * the brake on the virtual MCU's own clock, from its motor log (which frame braked and
//!   when; the host's motor driver must brake, the MCU's 250 ms timeout is only the backup);
//! * the watchdog's verdict on `pipebot/safety` and the navigator's on
//!   `pipebot/mission/status`, from the samples' own stamps;
//! * the recovery: armed again, the mission travelling, the plant's true arc length growing;
//! * the bus after a restart: a SIGKILLed process leaves its iceoryx2 node and ports behind,
//!   and the restarted one could not even create its exclusive publisher (`pipebot/motor/cmd`,
//!   `pipebot/safety`) next to a stale one; the dead node must be gone (removed by the new
//!   process's `Bus::open` with `cleanup_dead_nodes`, or earlier by iceoryx2's cleanup when a
//!   live participant opens a service) and each exclusive topic have one publisher;
//! * the processes' stderr: no warning or error about bus services (iceoryx2's own included,
//!   which the default log filter hides), no error at all but the link's while its port is
//!   gone.
//!
//! Everything fast is judged on the MCU clock or on sample stamps; the wall-clock limits are
//! generous bounds for a loaded machine, not measurements. `--nocapture` prints the figures.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, Subscriber, monotonic_ns};
use pipebot_config::Config;
use pipebot_msgs::{
    MissionState, MissionStatus, SAFETY_FLAG_COMPONENT_DEAD, SAFETY_FLAG_LINK_DOWN,
    SAFETY_FLAG_MCU_RESET, SafetyMode, SafetyReason, SafetyState, topics,
};
use pipebot_plant::PhysicalPlant;
use pipebot_route::RouteMap;
use pipebot_system_tests::TestBus;
use pipebot_system_tests::procs::{Daemon, pipebot_bin, strip_ansi};
use pipebot_vmcu::{MotorLogEntry, MotorSource, VirtualMcu, VmcuConfig};
use pipebot_wire::MotorMode;

/// One world at a time: three daemons and a real-time virtual MCU already fill two cores, and
/// two worlds racing for them would turn the brake bounds into a scheduling lottery.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// Longest wait for any one condition (a bound for a slow, shared machine).
const LIMIT: Duration = Duration::from_secs(30);
/// Polling period of the observer (the bus keeps 8 safety samples, 160 ms at 50 Hz).
const POLL: Duration = Duration::from_millis(10);
/// The brake must reach the MCU within this of a dead controller or watchdog, MCU ms.
const BRAKE_BOUND_MS: f64 = 150.0;
/// Faults are injected once the robot has truly travelled this far (well inside the first
/// straight, whose stop mark is at 1.64 m).
const INJECT_AT_M: f64 = 0.3;
/// "Moving again": this much further along the pipe after the recovery, m.
const MOVED_M: f64 = 0.05;
/// The main daemon's components: the driver thread, the localizer and navigator, health.
const MAIN: &str = "health,mcu,navigation";
/// The MCU's own motor timeout, ms (PROTOCOL.md).
const MCU_TIMEOUT_MS: f64 = 250.0;

/// The daemon's configuration: the virtual MCU's stable symlink as the port (a replug under a
/// new pty is found again), the mission on by itself, and the controller's heartbeat watched
/// too, since it runs in a process of its own.
fn config_toml(link: &Path, map: &Path) -> String {
    format!(
        "# Written by tests/tests/failsafe_processes.rs.\n\
         [log]\n\
         sink = \"stderr\"\n\
         \n\
         [link]\n\
         port = {link:?}\n\
         \n\
         [mission]\n\
         autostart = true\n\
         \n\
         [route]\n\
         map = {map:?}\n\
         \n\
         [watchdog]\n\
         components = [\"mcu\", \"navigation\", \"controller\"]\n",
        link = link.display().to_string(),
        map = map.display().to_string(),
    )
}

fn spawn_daemon(bus: &TestBus, config: &Path, dir: &Path, name: &str, only: &str) -> Daemon {
    let mut cmd = Command::new(pipebot_bin());
    cmd.args(["run", "--only", only])
        .arg("--config")
        .arg(config)
        // The test's bus and file only: no installed config. The default filter hides
        // iceoryx2's own errors (pipebot logs them a level lower, as warnings); here they
        // must show, so that the stderr check sees every complaint about a service.
        .env("PIPEBOT_CONFIG", "")
        .env("RUST_LOG", "info,iceoryx2=warn")
        .env("NO_COLOR", "1")
        .envs(bus.pipebot_env());
    Daemon::spawn(name, cmd, dir)
}

/// One instant as (host monotonic ns, MCU µs since spawn): of a few truth requests, the one
/// answered fastest (the core thread may be busy for ms, and its answer is stamped when it
/// runs), at the middle of its round trip.
fn clock_ref(vmcu: &VirtualMcu) -> (u64, u64) {
    let mut best: Option<(u64, u64, u64)> = None;
    for _ in 0..20 {
        let t0 = monotonic_ns();
        let sim_us = vmcu.truth().sim_time_us;
        let t1 = monotonic_ns();
        if best.is_none_or(|(rtt, _, _)| t1 - t0 < rtt) {
            best = Some((t1 - t0, t0 + (t1 - t0) / 2, sim_us));
        }
    }
    let (_, host_ns, sim_us) = best.unwrap();
    (host_ns, sim_us)
}

fn is_drive(e: &MotorLogEntry) -> bool {
    e.outputs.iter().any(|o| o.mode == MotorMode::Drive)
}

fn is_brake(e: &MotorLogEntry) -> bool {
    e.outputs.iter().all(|o| o.mode == MotorMode::Brake)
}

fn mode(s: &SafetyState) -> Option<SafetyMode> {
    s.mode.get()
}

fn reason(s: &SafetyState) -> Option<SafetyReason> {
    u8::try_from(s.reason).ok().and_then(SafetyReason::from_u8)
}

fn armed_normal(s: &SafetyState) -> bool {
    s.armed == 1 && mode(s) == Some(SafetyMode::Normal)
}

fn state(s: &MissionStatus) -> Option<MissionState> {
    s.state.get()
}

fn secs(from_ns: u64, to_ns: u64) -> f64 {
    to_ns.saturating_sub(from_ns) as f64 * 1e-9
}

/// How the motors were stopped after a fault at `from_us` (MCU µs since spawn).
#[derive(Debug, Clone, Copy)]
struct Stop {
    /// The brake that ended the last drive before the recovery.
    brake: MotorLogEntry,
    /// From the fault to that brake, MCU ms (0 when the motors were already braked).
    latency_ms: f64,
    /// Brakes by the MCU's own timeout in the window.
    timeouts: usize,
}

/// The stop in `log` after a fault at `from_us`, up to the recovery at `until_us`: the first
/// full brake after the last drive before `until_us` (a drive may still follow the fault: a
/// frame in flight, or until the safety state goes stale). `None` if the motors were still
/// driving at `until_us`.
fn stop_after(log: &[MotorLogEntry], from_us: u64, until_us: u64) -> Option<Stop> {
    let before: Vec<&MotorLogEntry> = log.iter().filter(|e| e.sim_time_us < until_us).collect();
    let last_drive = before.iter().rposition(|e| is_drive(e));
    let brake = match last_drive {
        Some(i) => before[i + 1..].iter().find(|e| is_brake(e))?,
        None => before.iter().find(|e| is_brake(e))?,
    };
    let timeouts = before
        .iter()
        .filter(|e| e.sim_time_us >= from_us && e.source == MotorSource::Timeout)
        .count();
    Some(Stop {
        brake: **brake,
        latency_ms: brake.sim_time_us.saturating_sub(from_us) as f64 / 1e3,
        timeouts,
    })
}

/// The first drive in `log` at or after `from_us`.
fn first_drive_after(log: &[MotorLogEntry], from_us: u64) -> Option<MotorLogEntry> {
    log.iter()
        .find(|e| e.sim_time_us >= from_us && is_drive(e))
        .copied()
}

/// A log line's level, target and message (`<time> <LEVEL> <thread> <target>: <message>`).
fn parse_line(line: &str) -> Option<(&str, &str, &str)> {
    let mut words = line.split_whitespace();
    let _time = words.next()?;
    let level = words.next()?;
    let target = words.find(|w| w.ends_with(':'))?;
    let message = line.split_once(target).map_or("", |(_, m)| m);
    Some((level, target.trim_end_matches(':'), message))
}

/// A line that says the bus is in trouble: any warning or error of iceoryx2's own, or a
/// pipebot warning or error about services, ports, publishers or subscribers (one that exists
/// already, a stale or dead one, a limit exceeded, corrupted shared memory).
fn bus_trouble(line: &str) -> bool {
    let Some((level, target, message)) = parse_line(line) else {
        return false;
    };
    if !matches!(level, "WARN" | "ERROR") {
        return false;
    }
    let m = message.to_ascii_lowercase();
    target.starts_with("iceoryx2")
        || [
            "already exist",
            "stale resource",
            "stale port",
            "stale service",
            "stale node",
            "dead node",
            "exceed",
            "maximum number",
            "corrupt",
            "publisher",
            "subscriber",
            "service",
            " bus",
        ]
        .iter()
        .any(|k| m.contains(k))
}

/// When the daemon came back after a fault (host monotonic ns).
#[derive(Debug, Clone, Copy)]
struct Resumed {
    /// The first armed `Normal` safety sample's stamp.
    armed_ns: u64,
    /// The first `Travelling` mission status's stamp.
    travelling_ns: u64,
    /// When the test saw the robot [`MOVED_M`] further (wall clock, polled).
    moved_ns: u64,
}

impl Resumed {
    fn describe(&self, from_ns: u64) -> String {
        format!(
            "armed again +{:.2} s, mission travelling +{:.2} s, moved {:.0} mm by +{:.2} s",
            secs(from_ns, self.armed_ns),
            secs(from_ns, self.travelling_ns),
            MOVED_M * 1e3,
            secs(from_ns, self.moved_ns)
        )
    }
}

/// One measured figure of a case (shown with `--nocapture`).
fn figure(line: String) {
    eprintln!("  {line}");
}

/// The split daemon against the virtual MCU, observed from the test's bus.
struct World {
    // Declared (and so dropped) first: the daemons stop before the MCU and the bus go away.
    main: Daemon,
    watchdog: Daemon,
    controller: Daemon,
    /// Processes replaced by restarts, kept for their stderr.
    retired: Vec<Daemon>,
    vmcu: VirtualMcu,
    safety: Subscriber<SafetyState>,
    status: Subscriber<MissionStatus>,
    /// Every `pipebot/safety` sample seen.
    safety_log: Vec<SafetyState>,
    /// Every `pipebot/mission/status` sample seen.
    status_log: Vec<MissionStatus>,
    observer: Bus,
    config: Config,
    config_path: PathBuf,
    /// One instant as (host monotonic ns, MCU µs since spawn), to map stamps to the MCU clock.
    clock_ref: (u64, u64),
    bus: TestBus,
    /// Config file and the processes' output; kept when the test fails (or with
    /// `PIPEBOT_KEEP_LOGS` set).
    dir: Option<tempfile::TempDir>,
    _turn: MutexGuard<'static, ()>,
}

impl Drop for World {
    fn drop(&mut self) {
        let keep = std::thread::panicking() || std::env::var_os("PIPEBOT_KEEP_LOGS").is_some();
        if keep && let Some(d) = self.dir.take() {
            eprintln!("the daemons' logs are kept in {}", d.keep().display());
        }
    }
}

impl World {
    /// The virtual MCU with the physical plant, the config file, the observer and the three
    /// daemon processes.
    fn start() -> World {
        let turn = ONE_AT_A_TIME.lock().unwrap_or_else(PoisonError::into_inner);
        // Built (or found up to date) before anything runs in real time.
        pipebot_bin();
        let bus = TestBus::new();
        let dir = tempfile::Builder::new()
            .prefix("pipebot-failsafe-")
            .tempdir()
            .unwrap();
        let link = dir.path().join("pipebot-mcu");
        let map = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../deploy/routes/default.toml")
            .canonicalize()
            .unwrap();
        let config_path = dir.path().join("pipebot.toml");
        std::fs::write(&config_path, config_toml(&link, &map)).unwrap();
        // The configuration exactly as the daemons load it (the bus comes from the
        // environment, which the MCU does not care about).
        let config = Config::load_with_env(Some(&config_path), std::iter::empty())
            .unwrap_or_else(|e| panic!("{e}"))
            .config;
        let route = RouteMap::load(&map).unwrap_or_else(|e| panic!("{e}"));

        // The daemons first, the virtual MCU right after (they open the port a few hundred ms
        // into their start): its pty master is opened without O_CLOEXEC, and a child that
        // inherited it would keep the port alive, so that an unplug never hangs it up.
        let watchdog = spawn_daemon(&bus, &config_path, dir.path(), "watchdog", "watchdog");
        let controller = spawn_daemon(&bus, &config_path, dir.path(), "controller", "controller");
        let main = spawn_daemon(&bus, &config_path, dir.path(), "main", MAIN);

        // As `pipebot run --sim` builds it, with the symlink a udev rule would keep.
        let mut vcfg = VmcuConfig::from_config(&config);
        vcfg.link_path = Some(link);
        let plant = PhysicalPlant::new(pipebot_plant::sim_params(&config, route));
        let vmcu = VirtualMcu::spawn(vcfg, Box::new(plant)).expect("spawn the virtual MCU");
        let clock_ref = clock_ref(&vmcu);

        // The observer removes no dead node itself (at its node's creation or destruction),
        // so that what is tested is the daemons' cleanup.
        let mut opts = bus.options("failsafe-observer");
        opts.cleanup_dead_nodes = false;
        let observer = Bus::open(&opts).expect("open the test bus");
        let safety = observer.subscriber(&topics::SAFETY).unwrap();
        let status = observer.subscriber(&topics::MISSION_STATUS).unwrap();

        World {
            main,
            watchdog,
            controller,
            retired: Vec::new(),
            vmcu,
            safety,
            status,
            safety_log: Vec::new(),
            status_log: Vec::new(),
            observer,
            config,
            config_path,
            clock_ref,
            bus,
            dir: Some(dir),
            _turn: turn,
        }
    }

    /// Replaces the (killed) process `name` by a new one with the same components.
    fn restart(&mut self, name: &str) -> u64 {
        let n = self.retired.len() + 2;
        let (only, slot) = match name {
            "watchdog" => ("watchdog", &mut self.watchdog),
            "controller" => ("controller", &mut self.controller),
            _ => panic!("restart of {name} not supported"),
        };
        let t = monotonic_ns();
        let new = spawn_daemon(
            &self.bus,
            &self.config_path,
            self.dir.as_ref().unwrap().path(),
            &format!("{name}-{n}"),
            only,
        );
        let old = std::mem::replace(slot, new);
        self.retired.push(old);
        t
    }

    /// The MCU's time (µs since spawn) at host monotonic time `host_ns`.
    fn sim_us(&self, host_ns: u64) -> u64 {
        let (h0, s0) = self.clock_ref;
        let dt_us = (host_ns as f64 - h0 as f64) / 1e3;
        (s0 as f64 + dt_us * (1.0 + self.config.sim.clock_drift_ppm * 1e-6)).max(0.0) as u64
    }

    fn drain(&mut self) {
        while let Some(s) = self.safety.receive_copy().unwrap() {
            self.safety_log.push(s);
        }
        while let Some(s) = self.status.receive_copy().unwrap() {
            self.status_log.push(s);
        }
    }

    fn last_safety(&self) -> Option<&SafetyState> {
        self.safety_log.last()
    }

    fn last_status(&self) -> Option<&MissionStatus> {
        self.status_log.last()
    }

    fn safety_since(&self, t_ns: u64) -> impl Iterator<Item = &SafetyState> {
        self.safety_log
            .iter()
            .filter(move |s| s.header.stamp_ns >= t_ns)
    }

    fn status_since(&self, t_ns: u64) -> impl Iterator<Item = &MissionStatus> {
        self.status_log
            .iter()
            .filter(move |s| s.header.stamp_ns >= t_ns)
    }

    fn truth_arc(&self) -> f64 {
        self.vmcu.truth().arc_length_m
    }

    fn daemons(&mut self) -> impl Iterator<Item = &mut Daemon> {
        [&mut self.main, &mut self.watchdog, &mut self.controller]
            .into_iter()
            .chain(self.retired.iter_mut())
    }

    /// Polls until `cond` holds; returns the host time it was seen. Panics with the state of
    /// everything after [`LIMIT`], or when a daemon exits by itself.
    fn until(&mut self, what: &str, mut cond: impl FnMut(&mut World) -> bool) -> u64 {
        let end = Instant::now() + LIMIT;
        loop {
            self.drain();
            if cond(self) {
                return monotonic_ns();
            }
            let died: Vec<String> = self
                .daemons()
                .filter_map(|d| d.unexpected_exit().map(|s| format!("{} ({s})", d.name())))
                .collect();
            assert!(
                died.is_empty(),
                "{} exited while waiting for {what}\n{}",
                died.join(", "),
                self.report()
            );
            assert!(
                Instant::now() < end,
                "timed out after {LIMIT:?} waiting for {what}\n{}",
                self.report()
            );
            std::thread::sleep(POLL);
        }
    }

    /// Polls for `d` of wall time.
    fn run_for(&mut self, d: Duration) {
        let end = Instant::now() + d;
        self.until(&format!("{d:?} to pass"), |_| Instant::now() >= end);
    }

    /// Until the mission travels along the first straight, armed, past [`INJECT_AT_M`], and
    /// the watchdog's start-up grace is over (it judges no failsafe before, armed or not, so
    /// a fault injected earlier would measure the grace).
    /// Waits for the watchdog's Fault with `flag` and `why` after `since_ns` and the mission
    /// paused; returns the first Fault sample (disarmed) and the first Paused status.
    fn wait_fault_paused(
        &mut self,
        since_ns: u64,
        flag: u32,
        why: SafetyReason,
    ) -> (SafetyState, MissionStatus) {
        self.until(&format!("Fault ({why:?}) and the mission paused"), |w| {
            w.safety_since(since_ns).any(|s| {
                mode(s) == Some(SafetyMode::Fault) && s.flags & flag != 0 && reason(s) == Some(why)
            }) && w
                .last_status()
                .is_some_and(|s| state(s) == Some(MissionState::Paused))
        });
        let fault = *self
            .safety_since(since_ns)
            .find(|s| mode(s) == Some(SafetyMode::Fault))
            .unwrap();
        assert_eq!(fault.armed, 0);
        let paused = *self
            .status_since(since_ns)
            .find(|s| state(s) == Some(MissionState::Paused))
            .unwrap();
        (fault, paused)
    }

    fn wait_travelling(&mut self) {
        let grace_ns = ((self.config.watchdog.startup_grace_s + 0.2) * 1e9) as u64;
        self.until(
            &format!(
                "the mission travelling armed along the first straight, the robot past {INJECT_AT_M} m"
            ),
            |w| {
                w.last_status()
                    .is_some_and(|s| state(s) == Some(MissionState::Travelling))
                    && w.last_safety().is_some_and(armed_normal)
                    && w.safety_log
                        .first()
                        .is_some_and(|s| monotonic_ns() >= s.header.stamp_ns + grace_ns)
                    && w.truth_arc() >= INJECT_AT_M
            },
        );
    }

    /// Until the watchdog armed again after `since_ns` (a moment it was known disarmed), the
    /// mission travels and the robot truly moved [`MOVED_M`]; when each happened.
    fn wait_moving_again(&mut self, since_ns: u64) -> Resumed {
        let arc0 = self.truth_arc();
        let moved_ns = self.until("armed, travelling and moving again", |w| {
            w.safety_since(since_ns).any(armed_normal)
                && w.last_safety().is_some_and(armed_normal)
                && w.last_status()
                    .is_some_and(|s| state(s) == Some(MissionState::Travelling))
                && w.truth_arc() >= arc0 + MOVED_M
        });
        let armed_ns = self
            .safety_since(since_ns)
            .find(|s| armed_normal(s))
            .map(|s| s.header.stamp_ns)
            .unwrap();
        let travelling_ns = self
            .status_since(since_ns)
            .find(|s| state(s) == Some(MissionState::Travelling))
            .map(|s| s.header.stamp_ns)
            .unwrap();
        Resumed {
            armed_ns,
            travelling_ns,
            moved_ns,
        }
    }

    /// The first motor drive after the stop must follow the watchdog's re-arming.
    fn assert_no_drive_before(&self, stop: &Stop, armed_ns: u64) {
        let armed_us = self.sim_us(armed_ns);
        let log = self.vmcu.motor_log();
        let first =
            first_drive_after(&log, stop.brake.sim_time_us).expect("no drive after the recovery");
        // 2 ms for the mapping of host stamps to the MCU clock.
        assert!(
            first.sim_time_us + 2_000 >= armed_us,
            "a drive at MCU {} µs before the watchdog armed again at {} µs",
            first.sim_time_us,
            armed_us
        );
    }

    /// Lines of every process's stderr for which `bad` holds, with the process's name.
    fn stderr_lines(&self, bad: impl Fn(&str) -> bool) -> Vec<String> {
        [&self.main, &self.watchdog, &self.controller]
            .into_iter()
            .chain(self.retired.iter())
            .flat_map(|d| {
                strip_ansi(&d.stderr())
                    .lines()
                    .filter(|l| bad(l))
                    .map(|l| format!("{}: {l}", d.name()))
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    /// No bus trouble in any stderr, and no error at all except those `allowed`.
    fn assert_clean_stderr(&self, allowed: impl Fn(&str, &str) -> bool) {
        let trouble = self.stderr_lines(bus_trouble);
        assert!(
            trouble.is_empty(),
            "bus trouble in the daemons' stderr:\n{}",
            trouble.join("\n")
        );
        let errors = self.stderr_lines(|l| {
            parse_line(l).is_some_and(|(level, target, message)| {
                level == "ERROR" && !allowed(target, message)
            })
        });
        assert!(
            errors.is_empty(),
            "errors in the daemons' stderr:\n{}",
            errors.join("\n")
        );
    }

    /// After a restart: no dead node left on the bus, and the exclusive topics have their one
    /// publisher each (the killed process's port is gone, or the new one could not exist).
    /// Returns who removed the dead node: the restarted process in its `Bus::open`, or a live
    /// participant before it (iceoryx2 cleans a service's dead nodes whenever a service is
    /// opened, e.g. by the health component's topic scan every 2 s).
    fn assert_bus_cleaned_after(&self, restarted: &Daemon) -> &'static str {
        assert_eq!(
            pipebot_bus::dead_nodes(self.observer.iceoryx2_config()),
            0,
            "dead nodes left on the bus"
        );
        let topics = self.observer.topic_status().unwrap();
        for name in ["pipebot/motor/cmd", "pipebot/safety"] {
            let t = topics.iter().find(|t| t.name == name).unwrap();
            assert_eq!(t.publishers, 1, "{name}: stale publisher left behind");
        }
        if strip_ansi(&restarted.stderr()).contains("removed the bus files of processes that died")
        {
            "by the restarted process (Bus::open)"
        } else {
            "by a live participant before the restart (iceoryx2's cleanup on service open)"
        }
    }

    /// Stops every process with SIGTERM: each must exit 0 (the supervisor's clean stop) and
    /// leave no node behind.
    fn finish(&mut self) {
        let mut failed = Vec::new();
        for d in [&mut self.controller, &mut self.watchdog, &mut self.main] {
            let status = d.stop(Duration::from_secs(10));
            if !status.is_some_and(|s| s.success()) {
                failed.push(format!("{}: {status:?}", d.name()));
            }
        }
        assert!(
            failed.is_empty(),
            "not stopped cleanly: {}\n{}",
            failed.join(", "),
            self.report()
        );
        assert_eq!(
            pipebot_bus::dead_nodes(self.observer.iceoryx2_config()),
            0,
            "a stopped daemon left its node behind"
        );
    }

    /// Everything a failed wait needs to be understood.
    fn report(&self) -> String {
        let mut r = String::new();
        if let Some(s) = self.last_safety() {
            r += &format!(
                "last safety: {:?} armed {} reason {:?} flags {:#x} \"{}\"\n",
                s.mode,
                s.armed,
                reason(s),
                s.flags,
                s.detail.as_str()
            );
        }
        if let Some(s) = self.last_status() {
            r += &format!(
                "last mission status: {:?} at {:.3} m \"{}\"\n",
                s.state,
                s.arc_length_m,
                s.detail.as_str()
            );
        }
        let t = self.vmcu.truth();
        r += &format!(
            "truth: arc {:.3} m, {:.3} m/s, motor timeout {}, boot {}\n",
            t.arc_length_m, t.speed_m_s, t.motor_timeout, t.boot_count
        );
        for d in [&self.main, &self.watchdog, &self.controller]
            .into_iter()
            .chain(self.retired.iter())
        {
            let log = strip_ansi(&d.stderr());
            // The motor gate's flapping is noise here.
            let lines: Vec<&str> = log
                .lines()
                .filter(|l| !l.contains("pipebot_motor") && !l.contains("motors: "))
                .collect();
            r += &format!("--- {} (pid {}), stderr tail:\n", d.name(), d.pid());
            for l in &lines[lines.len().saturating_sub(25)..] {
                r += l;
                r.push('\n');
            }
        }
        r
    }
}

#[test]
fn a_killed_controller_process_brakes_the_motors_and_its_restart_resumes_the_mission() {
    let mut w = World::start();
    eprintln!("controller SIGKILL:");
    w.wait_travelling();

    let kill_ns = monotonic_ns();
    w.controller.kill();
    let kill_us = w.sim_us(kill_ns);
    assert!(
        pipebot_bus::dead_nodes(w.observer.iceoryx2_config()) >= 1,
        "SIGKILL left no dead node?"
    );
    // The watchdog sees the controller's node dead in iceoryx2's node list (scanned every
    // 250 ms) — or, should a live participant's cleanup remove the node before a scan,
    // misses its heartbeat (0.5 s) — and the navigator pauses.
    w.until("Fault (component dead) and the mission paused", |w| {
        w.safety_since(kill_ns).any(|s| {
            mode(s) == Some(SafetyMode::Fault) && s.flags & SAFETY_FLAG_COMPONENT_DEAD != 0
        }) && w
            .last_status()
            .is_some_and(|s| state(s) == Some(MissionState::Paused))
    });
    let fault = *w
        .safety_since(kill_ns)
        .find(|s| mode(s) == Some(SafetyMode::Fault))
        .unwrap();
    assert_eq!(reason(&fault), Some(SafetyReason::ComponentDead));
    assert_eq!(fault.armed, 0);
    assert!(
        fault.detail.as_str().contains("controller"),
        "{}",
        fault.detail.as_str()
    );
    let paused = *w
        .status_since(kill_ns)
        .find(|s| state(s) == Some(MissionState::Paused))
        .unwrap();
    figure(format!(
        "watchdog Fault ({}) +{:.2} s, mission paused +{:.2} s",
        fault.detail.as_str(),
        secs(kill_ns, fault.header.stamp_ns),
        secs(kill_ns, paused.header.stamp_ns)
    ));
    // Let the brake repeats and any MCU timeout show in the log before judging it.
    w.run_for(Duration::from_millis(300));

    let restart_ns = w.restart("controller");
    let restart_us = w.sim_us(restart_ns);
    let stop = stop_after(&w.vmcu.motor_log(), kill_us, restart_us)
        .expect("the motors were still driving when the controller was restarted");
    figure(format!(
        "brake {:.1} ms after the SIGKILL (MCU clock), by {:?}; MCU timeouts {}",
        stop.latency_ms, stop.brake.source, stop.timeouts
    ));
    assert!(
        matches!(stop.brake.source, MotorSource::Host { .. }),
        "braked by {:?}, not by the host's motor driver",
        stop.brake.source
    );
    assert!(
        stop.latency_ms <= BRAKE_BOUND_MS,
        "brake {:.1} ms after the controller died (bound {BRAKE_BOUND_MS} ms)",
        stop.latency_ms
    );
    assert_eq!(stop.timeouts, 0, "the MCU had to brake by its own timeout");

    let back = w.wait_moving_again(restart_ns);
    figure(format!(
        "controller restarted: {}",
        back.describe(restart_ns)
    ));
    w.assert_no_drive_before(&stop, back.armed_ns);
    let cleaned = w.assert_bus_cleaned_after(&w.controller);
    figure(format!(
        "dead node removed {cleaned}; one publisher each on pipebot/motor/cmd and pipebot/safety"
    ));
    // Stopped first, so that the shutdown's lines are judged too.
    w.finish();
    w.assert_clean_stderr(|_, _| false);
}

#[test]
fn a_killed_watchdog_process_brakes_the_motors_and_its_restart_arms_them_again() {
    let mut w = World::start();
    eprintln!("watchdog SIGKILL:");
    w.wait_travelling();

    let kill_ns = monotonic_ns();
    w.watchdog.kill();
    let kill_us = w.sim_us(kill_ns);
    assert!(
        pipebot_bus::dead_nodes(w.observer.iceoryx2_config()) >= 1,
        "SIGKILL left no dead node?"
    );
    // No safety sample any more: the motor driver brakes at motor.safety_timeout_ms, the
    // navigator pauses once the watchdog has been silent for 0.5 s.
    w.until("the mission paused (watchdog silent)", |w| {
        w.status_since(kill_ns)
            .any(|s| state(s) == Some(MissionState::Paused))
    });
    let paused = *w
        .status_since(kill_ns)
        .find(|s| state(s) == Some(MissionState::Paused))
        .unwrap();
    // The navigator names the cause from its second paused step on (the first one says
    // "paused at …" like an operator's pause).
    w.until("the pause attributed to the silent watchdog", |w| {
        w.last_status()
            .is_some_and(|s| s.detail.as_str().contains("watchdog silent"))
    });
    let last_safety = w.last_safety().unwrap().header.stamp_ns;
    assert!(
        last_safety <= kill_ns,
        "a safety sample after the watchdog was killed"
    );
    figure(format!(
        "mission paused +{:.2} s (\"{}\")",
        secs(kill_ns, paused.header.stamp_ns),
        w.last_status().unwrap().detail.as_str()
    ));
    w.run_for(Duration::from_millis(300));

    let restart_ns = w.restart("watchdog");
    let restart_us = w.sim_us(restart_ns);
    let stop = stop_after(&w.vmcu.motor_log(), kill_us, restart_us)
        .expect("the motors were still driving when the watchdog was restarted");
    figure(format!(
        "brake {:.1} ms after the SIGKILL (MCU clock; last armed sample {:.1} ms before it), by {:?}; MCU timeouts {}",
        stop.latency_ms,
        kill_ns.saturating_sub(last_safety) as f64 / 1e6,
        stop.brake.source,
        stop.timeouts
    ));
    assert!(
        matches!(stop.brake.source, MotorSource::Host { .. }),
        "braked by {:?}, not by the host's motor driver",
        stop.brake.source
    );
    assert!(
        stop.latency_ms <= BRAKE_BOUND_MS,
        "brake {:.1} ms after the watchdog died (bound {BRAKE_BOUND_MS} ms)",
        stop.latency_ms
    );
    assert_eq!(stop.timeouts, 0, "the MCU had to brake by its own timeout");

    let back = w.wait_moving_again(restart_ns);
    let first = *w.safety_since(restart_ns).next().unwrap();
    figure(format!(
        "watchdog restarted: first sample +{:.2} s ({:?}), {}",
        secs(restart_ns, first.header.stamp_ns),
        first.mode,
        back.describe(restart_ns)
    ));
    w.assert_no_drive_before(&stop, back.armed_ns);
    let cleaned = w.assert_bus_cleaned_after(&w.watchdog);
    figure(format!(
        "dead node removed {cleaned}; one publisher each on pipebot/motor/cmd and pipebot/safety"
    ));
    // Stopped first, so that the shutdown's lines are judged too.
    w.finish();
    w.assert_clean_stderr(|_, _| false);
}

/// The link's own complaint about the missing port while the cable is out.
fn link_error(target: &str, _message: &str) -> bool {
    target.starts_with("pipebot_link")
}

#[test]
fn an_unplugged_link_pauses_the_mission_and_a_replug_resumes_it() {
    let mut w = World::start();
    eprintln!("link unplugged:");
    w.wait_travelling();

    let unplug_ns = monotonic_ns();
    w.vmcu.unplug();
    let unplug_us = w.sim_us(unplug_ns);
    let (fault, paused) =
        w.wait_fault_paused(unplug_ns, SAFETY_FLAG_LINK_DOWN, SafetyReason::LinkDown);
    assert_eq!(reason(&fault), Some(SafetyReason::LinkDown));
    figure(format!(
        "watchdog Fault ({}) +{:.2} s, mission paused +{:.2} s",
        fault.detail.as_str(),
        secs(unplug_ns, fault.header.stamp_ns),
        secs(unplug_ns, paused.header.stamp_ns)
    ));
    // The cable stays out a while: the daemon keeps retrying the port.
    w.run_for(Duration::from_millis(1000));
    assert!(w.vmcu.truth().motor_timeout, "the MCU is not braked");

    let replug_ns = monotonic_ns();
    w.vmcu.replug().expect("replug");
    let replug_us = w.sim_us(replug_ns);
    let log = w.vmcu.motor_log();
    let stop = stop_after(&log, unplug_us, replug_us).expect("the motors were never braked");
    // Nothing reaches an unplugged MCU: its own timeout brakes, 250 ms after the last frame.
    let last_host = log
        .iter()
        .rev()
        .find(|e| e.sim_time_us < unplug_us && matches!(e.source, MotorSource::Host { .. }))
        .unwrap();
    figure(format!(
        "brake {:.1} ms after the unplug (MCU clock), by {:?}, {:.1} ms after the last host frame",
        stop.latency_ms,
        stop.brake.source,
        (stop.brake.sim_time_us.saturating_sub(last_host.sim_time_us)) as f64 / 1e3
    ));
    assert!(
        stop.latency_ms <= MCU_TIMEOUT_MS + 10.0,
        "braked {:.1} ms after the unplug",
        stop.latency_ms
    );

    let back = w.wait_moving_again(replug_ns);
    figure(format!("replugged: {}", back.describe(replug_ns)));
    // The replug reboots the Mega (as opening its port does): the reset holds the fault until
    // the link has settled.
    assert!(
        w.safety_since(replug_ns)
            .any(|s| s.flags & SAFETY_FLAG_MCU_RESET != 0),
        "no MCU reset seen after the replug"
    );
    w.assert_no_drive_before(&stop, back.armed_ns);
    w.finish();
    w.assert_clean_stderr(link_error);
}

#[test]
fn an_mcu_reset_pauses_the_mission_until_the_link_is_back() {
    let mut w = World::start();
    eprintln!("MCU reset:");
    w.wait_travelling();

    let reset_ns = monotonic_ns();
    w.vmcu.reset();
    let reset_us = w.sim_us(reset_ns);
    let (fault, paused) =
        w.wait_fault_paused(reset_ns, SAFETY_FLAG_MCU_RESET, SafetyReason::McuReset);
    let reset_fault = *w
        .safety_since(reset_ns)
        .find(|s| reason(s) == Some(SafetyReason::McuReset))
        .unwrap();
    figure(format!(
        "watchdog Fault +{:.2} s ({:?}: {}), McuReset +{:.2} s, mission paused +{:.2} s",
        secs(reset_ns, fault.header.stamp_ns),
        reason(&fault),
        fault.detail.as_str(),
        secs(reset_ns, reset_fault.header.stamp_ns),
        secs(reset_ns, paused.header.stamp_ns)
    ));

    // Disarmed from the McuReset sample on: the re-arming comes after it.
    let back = w.wait_moving_again(reset_fault.header.stamp_ns);
    figure(format!("after the reset: {}", back.describe(reset_ns)));
    let log = w.vmcu.motor_log();
    let armed_us = w.sim_us(back.armed_ns);
    // The reset itself brakes (the bridges come up off).
    let reset = *log
        .iter()
        .find(|e| e.sim_time_us + 2_000 >= reset_us && e.source == MotorSource::Reset)
        .unwrap_or_else(|| {
            let around: Vec<String> = log
                .iter()
                .filter(|e| {
                    e.sim_time_us + 50_000 >= reset_us && e.sim_time_us < reset_us + 200_000
                })
                .map(|e| {
                    format!(
                        "{:?} {:+.1} ms boot {}",
                        e.source,
                        (e.sim_time_us as f64 - reset_us as f64) / 1e3,
                        e.boot_count
                    )
                })
                .collect();
            panic!(
                "no reset in the motor log near {reset_us} µs:\n{}",
                around.join("\n")
            )
        });
    assert!(is_brake(&reset));
    // 2 ms for the mapping of host stamps to the MCU clock.
    let drives: Vec<String> = log
        .iter()
        .filter(|e| e.sim_time_us > reset.sim_time_us && e.sim_time_us + 2_000 < armed_us)
        .filter(|e| is_drive(e))
        .map(|e| {
            format!(
                "{:?} +{:.1} ms",
                e.source,
                (e.sim_time_us - reset.sim_time_us) as f64 / 1e3
            )
        })
        .collect();
    let timeouts = log
        .iter()
        .filter(|e| e.sim_time_us >= reset_us && e.source == MotorSource::Timeout)
        .count();
    figure(format!(
        "brake {:.1} ms after the reset (MCU clock), by the reset; MCU timeouts {timeouts}; drives before the re-arming {}",
        reset.sim_time_us.saturating_sub(reset_us) as f64 / 1e3,
        drives.len()
    ));
    // The host keeps the motors braked while it configures the devices again, and drives
    // only once the watchdog re-armed.
    assert!(
        drives.is_empty(),
        "drives after the reset, before the re-arming at +{:.1} ms: {}",
        armed_us.saturating_sub(reset.sim_time_us) as f64 / 1e3,
        drives.join(", ")
    );
    w.finish();
    w.assert_clean_stderr(link_error);
}
