//! The supervisor: components as named threads, restarts with backoff, shutdown within the
//! configured timeout on SIGINT/SIGTERM.
//!
//! Components are classed ([`crate::component::CRITICAL`]). A non-critical one (recorder,
//! health, console) that fails is retried with a backoff capped at
//! `supervisor.retry_backoff_max_ms` for as long as the daemon runs; while it is down the
//! supervisor beats for it on `pipebot/heartbeat` with state `Failed` and its failure count,
//! and keeps its last error for `systemctl status`. A critical one (mcu, controller,
//! watchdog, navigation) that fails more than `supervisor.max_restarts` times brings the robot
//! to a safe stop first (see [`Supervisor::run`]), then the run ends with
//! [`Outcome::Failed`] and the process exits 1 for systemd to restart it.

use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{self, Receiver, RecvTimeoutError, Sender};
use pipebot_bus::{Bus, BusOptions, Publisher};
use pipebot_config::Config;
use pipebot_msgs::{ComponentState, FixedStr, Heartbeat, MotorCommand, SafetyState, topics};

use crate::component::{Context, Faults, SafeStop, Shared, Spec};

/// What the component threads and the signal thread tell the supervisor.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// The component opened its bus node and runs.
    Started(&'static str),
    /// The component failed and will be restarted after `delay`.
    Restarting {
        /// The component.
        name: &'static str,
        /// Time until the restart.
        delay: Duration,
        /// Failures so far, this one included.
        failures: u32,
        /// Why it failed.
        why: String,
    },
    /// A critical component failed more often than allowed and was given up.
    GaveUp(&'static str, String),
    /// The safe stop after a critical component was given up ended: `confirmed` when the
    /// brake was seen to go out (or the MCU's own timeout had to be waited out), false when
    /// nothing confirmed it within `supervisor.safe_stop_timeout_ms`.
    SafeStop {
        /// Whether the brake was confirmed.
        confirmed: bool,
        /// What confirmed it, or what was waited for in vain.
        how: String,
    },
    /// The component's thread ended.
    Exited(&'static str),
    /// A termination signal (or [`Handle::stop`]) asked the daemon to stop.
    StopRequested,
}

/// How a supervised run ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// Stopped on request; every component exited in time.
    Stopped,
    /// Stopped on request, but these components did not exit within the timeout.
    StopTimedOut(Vec<&'static str>),
    /// A critical component exhausted its restarts; the daemon braked and stopped the others.
    Failed(&'static str, String),
}

/// Asks a running supervisor to stop (what SIGINT/SIGTERM do).
#[derive(Clone)]
pub struct Handle {
    tx: Sender<Event>,
}

impl Handle {
    /// Requests shutdown.
    pub fn stop(&self) {
        let _ = self.tx.send(Event::StopRequested);
    }
}

/// A non-critical component that is down, as the supervisor reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Alarm {
    /// The component.
    pub component: &'static str,
    /// Its failures so far.
    pub failures: u32,
    /// Its last error.
    pub why: String,
}

/// Name under which the supervisor's own loop counts in [`Liveness`].
pub const SUPERVISOR_LOOP: &str = "supervisor";

/// Loop counters of the components, one per name, readable from any thread without a lock,
/// and the deadlines the systemd watchdog keeper holds the critical ones (and the
/// supervisor's own loop) to; plus the alarms of the non-critical components that are down.
#[derive(Clone, Default)]
pub struct Liveness {
    ticks: Vec<(&'static str, Arc<AtomicU64>)>,
    deadlines: Vec<(&'static str, Duration)>,
    alarms: Arc<Mutex<Vec<Alarm>>>,
}

impl Liveness {
    /// The counter of component `name`, if it runs in this process.
    pub fn ticks(&self, name: &str) -> Option<u64> {
        self.ticks
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| t.load(Ordering::Relaxed))
    }

    /// The loops the systemd watchdog guards in this process (its critical components and
    /// the supervisor's own loop), each with the longest it may go without a tick.
    pub fn guarded(&self) -> &[(&'static str, Duration)] {
        &self.deadlines
    }

    /// The non-critical components that are down now, with their failure count and error.
    pub fn alarms(&self) -> Vec<Alarm> {
        self.alarms
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
    }

    /// Counts one loop of `name`, as its component does (the keeper's tests).
    #[cfg(test)]
    pub(crate) fn count(&self, name: &str) {
        self.counter(name).fetch_add(1, Ordering::Relaxed);
    }

    fn counter(&self, name: &str) -> Arc<AtomicU64> {
        self.ticks
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| t.clone())
            .unwrap_or_default()
    }

    fn set_alarms(&self, alarms: Vec<Alarm>) {
        *self
            .alarms
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner) = alarms;
    }
}

/// Runs components under supervision.
pub struct Supervisor {
    config: Arc<Config>,
    bus: BusOptions,
    specs: Vec<Spec>,
    liveness: Liveness,
    safe_stop: Arc<SafeStop>,
    started_ns: u64,
    tx: Sender<Event>,
    rx: Receiver<Event>,
}

/// A non-critical component that failed and has not counted a loop since.
struct Down {
    name: &'static str,
    failures: u32,
    why: String,
    /// Its loop counter when it failed: it runs again once the counter moves on (a start
    /// alone is no recovery: a recorder fails after its start, when it creates its file).
    ticks: u64,
}

impl Supervisor {
    /// A supervisor for `specs` on the bus `bus`.
    pub fn new(config: Arc<Config>, bus: BusOptions, specs: Vec<Spec>) -> Self {
        let (tx, rx) = channel::unbounded();
        let mut ticks: Vec<(&'static str, Arc<AtomicU64>)> =
            specs.iter().map(|s| (s.name, Arc::default())).collect();
        ticks.push((SUPERVISOR_LOOP, Arc::default()));
        let beat_period = Duration::from_secs_f64(1.0 / config.supervisor.heartbeat_hz);
        let mut deadlines: Vec<(&'static str, Duration)> = specs
            .iter()
            .filter_map(|s| crate::component::loop_deadline(s.name, &config).map(|d| (s.name, d)))
            .collect();
        // The supervisor wakes at least once a heartbeat period.
        deadlines.push((
            SUPERVISOR_LOOP,
            (beat_period * 20).max(Duration::from_secs(1)),
        ));
        let fault = &config.sim.fault_component;
        if !fault.is_empty() && !specs.iter().any(|s| s.name == fault) {
            tracing::warn!(
                "sim.fault_component {fault:?} names no component of this process: no fault injected"
            );
        }
        Self {
            config,
            bus,
            specs,
            liveness: Liveness {
                ticks,
                deadlines,
                alarms: Arc::default(),
            },
            safe_stop: Arc::default(),
            started_ns: pipebot_bus::monotonic_ns(),
            tx,
            rx,
        }
    }

    /// The components' loop counters.
    pub fn liveness(&self) -> Liveness {
        self.liveness.clone()
    }

    /// A handle to stop the run from another thread.
    pub fn handle(&self) -> Handle {
        Handle {
            tx: self.tx.clone(),
        }
    }

    /// Stops on SIGINT and SIGTERM.
    pub fn stop_on_signals(&self) -> std::io::Result<()> {
        use signal_hook::consts::{SIGINT, SIGTERM};
        let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM])?;
        let handle = self.handle();
        std::thread::Builder::new()
            .name("signals".into())
            .spawn(move || {
                for sig in signals.forever() {
                    tracing::info!(signal = sig, "termination requested");
                    handle.stop();
                }
            })?;
        Ok(())
    }

    /// Runs until a stop request or a critical component gives up; `on_event` sees every
    /// event (the daemon uses it for sd_notify and logs, tests to observe).
    ///
    /// A critical component given up ends the run with a safe stop first:
    /// - with the driver thread (`mcu`) alive in this process, it is asked to brake and hold
    ///   the motors braked whatever the commands say, and confirms once the brake frame went
    ///   out to the MCU;
    /// - with `mcu` itself given up, nothing here can send a frame: the MCU brakes by itself
    ///   when no `MotorSet` came for its 250 ms timeout, and the supervisor waits that out;
    /// - without `mcu` in this process (split processes), the driver thread elsewhere brakes
    ///   when the watchdog disarms (it declares the given-up component dead once its
    ///   heartbeat is stale): the supervisor waits for a disarmed `pipebot/safety` sample.
    ///
    /// Each wait is bounded by `supervisor.safe_stop_timeout_ms`; then the other components
    /// are stopped and the run returns [`Outcome::Failed`].
    pub fn run(self, mut on_event: impl FnMut(&Event)) -> Outcome {
        let stop = Arc::new(AtomicBool::new(false));
        // Before the threads start: MCL_FUTURE then covers their stacks too.
        crate::rt::lock_memory(&self.config.realtime);
        let mut threads: Vec<(&'static str, JoinHandle<()>)> = Vec::new();
        for spec in &self.specs {
            let spec = spec.clone();
            let name = spec.name;
            let env = Env {
                config: self.config.clone(),
                bus: self.bus.clone(),
                stop: stop.clone(),
                ticks: self.liveness.counter(name),
                safe_stop: self.safe_stop.clone(),
                faults: Faults::of(name, &self.config, self.started_ns),
                tx: self.tx.clone(),
            };
            let spawned = std::thread::Builder::new()
                .name(name.to_owned())
                .spawn(move || run_component(spec, env));
            match spawned {
                Ok(h) => threads.push((name, h)),
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    return Outcome::Failed(name, format!("cannot spawn its thread: {e}"));
                }
            }
        }

        let mut beats = Beats::new(&self.bus);
        let supervisor_ticks = self.liveness.counter(SUPERVISOR_LOOP);
        let beat_period = Duration::from_secs_f64(1.0 / self.config.supervisor.heartbeat_hz);
        let mut down: Vec<Down> = Vec::new();
        let mut running: Vec<&'static str> = threads.iter().map(|(n, _)| *n).collect();
        let mut failure: Option<(&'static str, String)> = None;
        // Until stop: forward events, beat for the non-critical components that are down; a
        // critical component given up ends the run.
        loop {
            supervisor_ticks.fetch_add(1, Ordering::Relaxed);
            let ev = match self.rx.recv_timeout(beat_period) {
                Ok(ev) => ev,
                Err(RecvTimeoutError::Timeout) => {
                    self.recovered(&mut down);
                    beats.publish(&down, &self.liveness);
                    continue;
                }
                Err(RecvTimeoutError::Disconnected) => break,
            };
            on_event(&ev);
            self.recovered(&mut down);
            match ev {
                Event::StopRequested => break,
                Event::GaveUp(name, why) => {
                    failure = Some((name, why));
                    break;
                }
                Event::Restarting {
                    name,
                    failures,
                    ref why,
                    ..
                } if !crate::component::is_critical(name) => {
                    down.retain(|d| d.name != name);
                    down.push(Down {
                        name,
                        failures,
                        why: why.clone(),
                        ticks: self.liveness.ticks(name).unwrap_or(0),
                    });
                    self.liveness.set_alarms(alarms(&down));
                    beats.publish(&down, &self.liveness);
                }
                Event::Exited(name) => {
                    down.retain(|d| d.name != name);
                    running.retain(|n| *n != name);
                    if running.is_empty() && !self.specs.is_empty() {
                        break;
                    }
                }
                _ => {}
            }
        }

        if let Some((name, _)) = &failure {
            let (confirmed, how) = self.safe_stop_after(name, &running, &supervisor_ticks);
            if confirmed {
                tracing::warn!(component = *name, "safe stop: {how}");
            } else {
                tracing::error!(component = *name, "safe stop not confirmed: {how}");
            }
            on_event(&Event::SafeStop { confirmed, how });
        }

        stop.store(true, Ordering::Relaxed);
        let deadline =
            Instant::now() + Duration::from_millis(self.config.supervisor.shutdown_timeout_ms);
        while !running.is_empty() {
            match self.rx.recv_deadline(deadline) {
                Ok(ev) => {
                    on_event(&ev);
                    if let Event::Exited(name) = ev {
                        running.retain(|n| *n != name);
                    }
                }
                Err(_) => break,
            }
        }
        for (name, h) in threads {
            if !running.contains(&name) {
                let _ = h.join();
            }
        }
        match failure {
            Some((name, why)) => Outcome::Failed(name, why),
            None if running.is_empty() => Outcome::Stopped,
            None => Outcome::StopTimedOut(running),
        }
    }

    /// Drops from `down` the components whose loops count again, saying so.
    fn recovered(&self, down: &mut Vec<Down>) {
        let before = down.len();
        down.retain(|d| {
            let again = self.liveness.ticks(d.name).unwrap_or(0) > d.ticks;
            if again {
                tracing::info!(
                    component = d.name,
                    failures = d.failures,
                    "running again after its failures"
                );
            }
            !again
        });
        if down.len() != before {
            self.liveness.set_alarms(alarms(down));
        }
    }

    /// Brings the robot to a safe stop after critical component `failed` was given up (see
    /// [`Supervisor::run`]); whether it was confirmed, and how.
    fn safe_stop_after(
        &self,
        failed: &str,
        running: &[&'static str],
        ticks: &AtomicU64,
    ) -> (bool, String) {
        let t0 = Instant::now();
        let limit = Duration::from_millis(self.config.supervisor.safe_stop_timeout_ms);
        let wait = |done: &mut dyn FnMut() -> bool| -> Option<Duration> {
            while t0.elapsed() < limit {
                ticks.fetch_add(1, Ordering::Relaxed);
                if done() {
                    return Some(t0.elapsed());
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            None
        };
        if failed != "mcu" && running.contains(&"mcu") {
            self.safe_stop.request();
            return match wait(&mut || self.safe_stop.confirmed()) {
                Some(d) => (
                    true,
                    format!(
                        "the driver thread braked the motors and holds them braked ({} ms)",
                        d.as_millis()
                    ),
                ),
                None => (
                    false,
                    format!(
                        "the driver thread did not confirm the brake within {} ms",
                        limit.as_millis()
                    ),
                ),
            };
        }
        if self.specs.iter().any(|s| s.name == "mcu") {
            // This process drove the port and does no more: the MCU's own timeout brakes.
            let mcu_timeout = Duration::from_millis(MCU_MOTOR_TIMEOUT_MS + 50);
            std::thread::sleep(mcu_timeout.min(limit));
            return (
                true,
                format!(
                    "no MotorSet for {} ms: the MCU brakes by itself (its {MCU_MOTOR_TIMEOUT_MS} ms timeout)",
                    mcu_timeout.as_millis()
                ),
            );
        }
        // Split processes: the driver thread is elsewhere and brakes when the watchdog
        // disarms, or, for a controller given up, when its commands stop (the motor driver's
        // stale-command gate; the watchdog does not watch the controller by default).
        let since = pipebot_bus::monotonic_ns();
        let Ok(bus) = Bus::open(&self.bus.named("supervisor-safestop")) else {
            return (
                false,
                "cannot open the bus to watch pipebot/safety".to_owned(),
            );
        };
        let Ok(mut safety) = bus.subscriber::<SafetyState>(&topics::SAFETY) else {
            return (false, "cannot subscribe to pipebot/safety".to_owned());
        };
        let mut commands = (failed == "controller")
            .then(|| bus.subscriber::<MotorCommand>(&topics::MOTOR_CMD).ok())
            .flatten();
        // Three command timeouts without a command: the gate has closed and braked.
        let quiet_ns = (3.0 * self.config.motor.command_timeout_ms * 1e6) as u64;
        let mut last_command_ns = since;
        let mut how = "";
        let mut braked = || {
            while let Ok(Some(s)) = safety.receive_copy() {
                if s.armed == 0 && s.header.stamp_ns >= since {
                    how = "the watchdog disarmed the motors (pipebot/safety)";
                    return true;
                }
            }
            if let Some(c) = commands.as_mut() {
                while let Ok(Some(cmd)) = c.receive_copy() {
                    last_command_ns = last_command_ns.max(cmd.header.stamp_ns);
                }
                if pipebot_bus::monotonic_ns().saturating_sub(last_command_ns) > quiet_ns {
                    how = "no motor command for three command timeouts: the driver thread's \
                           stale-command gate braked";
                    return true;
                }
            }
            false
        };
        let done = wait(&mut braked);
        match done {
            Some(d) => (true, format!("{how} ({} ms)", d.as_millis())),
            None => (
                false,
                format!(
                    "no disarmed pipebot/safety sample within {} ms",
                    limit.as_millis()
                ),
            ),
        }
    }
}

/// The MCU brakes every motor when no valid `MotorSet` arrived for this long, ms
/// (`MOTOR_TIMEOUT_MS`, schemas/PROTOCOL.md section 8.3).
const MCU_MOTOR_TIMEOUT_MS: u64 = 250;

fn alarms(down: &[Down]) -> Vec<Alarm> {
    down.iter()
        .map(|d| Alarm {
            component: d.name,
            failures: d.failures,
            why: d.why.clone(),
        })
        .collect()
}

/// The heartbeats the supervisor publishes for the non-critical components that are down.
/// Its bus node and publisher are opened at the first failure: a daemon whose components all
/// run has one heartbeat publisher per component, as tools and tests count them.
struct Beats {
    bus: BusOptions,
    // Field order: the publisher goes before its node.
    publisher: Option<Publisher<Heartbeat>>,
    node: Option<Bus>,
    tried: bool,
}

impl Beats {
    fn new(bus: &BusOptions) -> Self {
        Self {
            bus: bus.clone(),
            publisher: None,
            node: None,
            tried: false,
        }
    }

    fn open(&mut self) {
        self.tried = true;
        let opened = Bus::open(&self.bus.named("supervisor")).and_then(|b| {
            // Instance 1 of the supervisor's source: health beats as instance 0.
            let source = pipebot_msgs::source::id(pipebot_msgs::source::SUPERVISOR, 1);
            b.publisher(&topics::HEARTBEAT, source).map(|p| (b, p))
        });
        match opened {
            Ok((b, p)) => {
                self.publisher = Some(p);
                self.node = Some(b);
            }
            Err(e) => tracing::warn!("the supervisor cannot beat for failed components: {e}"),
        }
    }

    fn publish(&mut self, down: &[Down], liveness: &Liveness) {
        if down.is_empty() {
            return;
        }
        if !self.tried {
            self.open();
        }
        let Some(p) = self.publisher.as_mut() else {
            return;
        };
        for d in down {
            let mut beat = Heartbeat {
                tick: liveness.ticks(d.name).unwrap_or(0),
                component: FixedStr::new(d.name),
                pid: std::process::id(),
                restarts: d.failures,
                state: ComponentState::Failed.into(),
                ..Default::default()
            };
            beat.header.stamp_ns = pipebot_bus::monotonic_ns();
            if let Err(e) = p.publish(beat) {
                tracing::debug!(component = d.name, "failed-state heartbeat not sent: {e}");
            }
        }
    }
}

/// What a component thread is given.
struct Env {
    config: Arc<Config>,
    bus: BusOptions,
    stop: Arc<AtomicBool>,
    ticks: Arc<AtomicU64>,
    safe_stop: Arc<SafeStop>,
    faults: Faults,
    tx: Sender<Event>,
}

/// Delay before the restart that follows `failures` failures: `restart_backoff_ms`, doubling,
/// capped at `restart_backoff_max_ms` (critical) or `retry_backoff_max_ms` (non-critical).
fn backoff(config: &Config, critical: bool, failures: u32) -> Duration {
    let sup = &config.supervisor;
    let cap = if critical {
        sup.restart_backoff_max_ms
    } else {
        sup.retry_backoff_max_ms
    };
    let shift = failures.saturating_sub(1).min(20);
    Duration::from_millis(sup.restart_backoff_ms.saturating_mul(1 << shift).min(cap))
}

fn run_component(spec: Spec, env: Env) {
    let Env {
        config,
        bus,
        stop,
        ticks,
        safe_stop,
        faults,
        tx,
    } = env;
    let critical = spec.is_critical();
    // Once per thread, kept across the component's restarts.
    crate::rt::apply_to_this_thread(&config.realtime, crate::rt::ThreadClass::of(spec.name));
    let mut restarts = 0u32;
    loop {
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| -> anyhow::Result<()> {
            let mut component = (spec.factory)(&config)?;
            let shared = Shared {
                stop: stop.clone(),
                ticks: ticks.clone(),
                safe_stop: safe_stop.clone(),
                faults,
            };
            let mut ctx = Context::open(&spec, &bus, config.clone(), shared, restarts)?;
            if ctx.should_stop() && !stop.load(Ordering::Relaxed) {
                anyhow::bail!("test fault: fails at start (sim.fault_fail_after_s)");
            }
            let _ = tx.send(Event::Started(spec.name));
            let r = component.run(&mut ctx);
            ctx.farewell();
            match r {
                Ok(()) if ctx.injected_failure() => {
                    anyhow::bail!("test fault: failed (sim.fault_fail_after_s)")
                }
                r => r,
            }
        }));
        let failure = match result {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(format!("{e:#}")),
            Err(panic) => Some(panic_message(&panic)),
        };
        match failure {
            None if stop.load(Ordering::Relaxed) => break,
            None => {
                tracing::info!(component = spec.name, "finished");
                break;
            }
            Some(why) if stop.load(Ordering::Relaxed) => {
                tracing::warn!(component = spec.name, "failed while stopping: {why}");
                break;
            }
            Some(why) => {
                if critical && restarts >= config.supervisor.max_restarts {
                    tracing::error!(
                        component = spec.name,
                        restarts,
                        "critical component failed and is given up after {restarts} restarts: {why}"
                    );
                    let _ = tx.send(Event::GaveUp(spec.name, why));
                    break;
                }
                restarts = restarts.saturating_add(1);
                let delay = backoff(&config, critical, restarts);
                if critical {
                    tracing::error!(component = spec.name, ?delay, "failed, restarting: {why}");
                } else {
                    tracing::error!(
                        component = spec.name,
                        failures = restarts,
                        ?delay,
                        "failed (not critical: the mission goes on), retrying: {why}"
                    );
                }
                let _ = tx.send(Event::Restarting {
                    name: spec.name,
                    delay,
                    failures: restarts,
                    why,
                });
                let until = Instant::now() + delay;
                while Instant::now() < until && !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(20).min(delay));
                }
                if stop.load(Ordering::Relaxed) {
                    break;
                }
            }
        }
    }
    let _ = tx.send(Event::Exited(spec.name));
}

fn panic_message(panic: &Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = panic.downcast_ref::<&str>() {
        format!("panicked: {s}")
    } else if let Some(s) = panic.downcast_ref::<String>() {
        format!("panicked: {s}")
    } else {
        "panicked".to_owned()
    }
}

#[cfg(test)]
mod tests {
    use std::sync::atomic::AtomicU32;

    use super::*;
    use crate::component::{Component, Context};
    use pipebot_system_tests::TestBus;

    struct Flaky {
        runs: Arc<AtomicU32>,
        panics_first: u32,
    }

    impl Component for Flaky {
        fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
            let n = self.runs.fetch_add(1, Ordering::SeqCst);
            if n < self.panics_first {
                panic!("flaky run {n}");
            }
            while !ctx.should_stop() {
                ctx.tick(pipebot_msgs::ComponentState::Running);
                ctx.sleep(Duration::from_millis(10));
            }
            Ok(())
        }
    }

    struct Stubborn;

    impl Component for Stubborn {
        fn run(&mut self, _ctx: &mut Context) -> anyhow::Result<()> {
            // Ignores the stop flag: the supervisor must not wait for it forever.
            std::thread::sleep(Duration::from_secs(30));
            Ok(())
        }
    }

    fn config(max_restarts: u32) -> Arc<Config> {
        let mut c = Config::default();
        c.supervisor.max_restarts = max_restarts;
        c.supervisor.restart_backoff_ms = 5;
        c.supervisor.restart_backoff_max_ms = 20;
        c.supervisor.retry_backoff_max_ms = 20;
        c.supervisor.safe_stop_timeout_ms = 300;
        c.supervisor.shutdown_timeout_ms = 200;
        Arc::new(c)
    }

    fn spec(name: &'static str, f: crate::component::Factory) -> Spec {
        Spec {
            name,
            source: pipebot_msgs::source::TOOL,
            about: "test",
            factory: f,
        }
    }

    #[test]
    fn panicked_component_is_restarted_with_backoff_then_stops_on_request() {
        let bus = TestBus::new();
        let runs = Arc::new(AtomicU32::new(0));
        let r = runs.clone();
        let sup = Supervisor::new(
            config(3),
            bus.options("sup"),
            vec![spec(
                "flaky",
                Arc::new(move |_| {
                    Ok(Box::new(Flaky {
                        runs: r.clone(),
                        panics_first: 2,
                    }) as Box<dyn Component>)
                }),
            )],
        );
        let handle = sup.handle();
        let mut events = Vec::new();
        let outcome = sup.run(|e| {
            events.push(e.clone());
            // Once the third run is up, ask for shutdown. Counted from the events, not from
            // `runs`: `Started` is sent before the component's `run` counts itself, and a
            // check of `runs` that came first waited for a fourth start that never came.
            let started = events
                .iter()
                .filter(|e| matches!(e, Event::Started(_)))
                .count();
            if matches!(e, Event::Started(_)) && started == 3 {
                handle.stop();
            }
        });
        assert_eq!(outcome, Outcome::Stopped);
        let restarts: Vec<_> = events
            .iter()
            .filter_map(|e| match e {
                Event::Restarting { delay, .. } => Some(*delay),
                _ => None,
            })
            .collect();
        // Backoff doubles: 5 ms, then 10 ms.
        assert_eq!(
            restarts,
            vec![Duration::from_millis(5), Duration::from_millis(10)]
        );
        assert_eq!(
            events
                .iter()
                .filter(|e| matches!(e, Event::Started(_)))
                .count(),
            3
        );
        assert!(events.contains(&Event::Exited("flaky")));
        assert_eq!(runs.load(Ordering::SeqCst), 3);
    }

    #[test]
    fn critical_component_failing_beyond_its_restarts_stops_the_daemon() {
        let bus = TestBus::new();
        let sup = Supervisor::new(
            config(2),
            bus.options("sup"),
            vec![
                spec(
                    "navigation",
                    Arc::new(|_| Err(anyhow::anyhow!("device missing"))),
                ),
                spec(
                    "healthy",
                    Arc::new(|_| {
                        Ok(Box::new(Flaky {
                            runs: Arc::new(AtomicU32::new(0)),
                            panics_first: 0,
                        }) as Box<dyn Component>)
                    }),
                ),
            ],
        );
        let mut events = Vec::new();
        let outcome = sup.run(|e| events.push(e.clone()));
        assert_eq!(
            outcome,
            Outcome::Failed("navigation", "device missing".to_owned())
        );
        assert_eq!(
            events
                .iter()
                .filter(|e| matches!(
                    e,
                    Event::Restarting {
                        name: "navigation",
                        ..
                    }
                ))
                .count(),
            2
        );
        // The healthy component was stopped and exited in time.
        assert!(events.contains(&Event::Exited("healthy")));
    }

    #[test]
    fn shutdown_does_not_wait_beyond_its_timeout_for_a_stuck_component() {
        let bus = TestBus::new();
        let sup = Supervisor::new(
            config(0),
            bus.options("sup"),
            vec![spec(
                "stubborn",
                Arc::new(|_| Ok(Box::new(Stubborn) as Box<dyn Component>)),
            )],
        );
        let handle = sup.handle();
        let outcome = sup.run(|e| {
            if matches!(e, Event::Started(_)) {
                handle.stop();
            }
        });
        assert_eq!(outcome, Outcome::StopTimedOut(vec!["stubborn"]));
    }

    #[test]
    fn backoff_doubles_up_to_the_cap_of_its_class() {
        let c = Config::default();
        assert_eq!(backoff(&c, true, 1), Duration::from_millis(200));
        assert_eq!(backoff(&c, true, 2), Duration::from_millis(400));
        assert_eq!(backoff(&c, true, 10), Duration::from_millis(5_000));
        assert_eq!(backoff(&c, false, 10), Duration::from_millis(30_000));
        assert_eq!(backoff(&c, false, u32::MAX), Duration::from_millis(30_000));
    }

    /// A non-critical component that never starts is retried far beyond `max_restarts`, the
    /// daemon goes on, and the supervisor beats for it as `Failed` with its failure count and
    /// keeps its error for `systemctl status`.
    #[test]
    fn non_critical_component_is_retried_for_ever_and_beaten_for_as_failed() {
        let bus = TestBus::new();
        let watcher = bus.open("watcher");
        let mut beats = watcher.subscriber(&topics::HEARTBEAT).unwrap();
        let sup = Supervisor::new(
            config(1),
            bus.options("sup"),
            vec![
                spec(
                    "recorder",
                    Arc::new(|_| Ok(Box::new(FailsInRun) as Box<dyn Component>)),
                ),
                spec(
                    "health",
                    Arc::new(|_| {
                        Ok(Box::new(Flaky {
                            runs: Arc::new(AtomicU32::new(0)),
                            panics_first: 0,
                        }) as Box<dyn Component>)
                    }),
                ),
            ],
        );
        let (handle, liveness) = (sup.handle(), sup.liveness());
        let mut failed_beats: Vec<Heartbeat> = Vec::new();
        let mut alarms_seen = Vec::new();
        let mut retries = 0;
        let mut cleared_while_failing = false;
        let outcome = sup.run(|e| {
            // It starts every time and fails before its first loop: never recovered.
            cleared_while_failing |= retries > 0 && liveness.alarms().is_empty();
            while let Ok(Some(h)) = beats.receive_copy() {
                if h.component.as_str() == "recorder" {
                    failed_beats.push(h);
                }
            }
            if matches!(
                e,
                Event::Restarting {
                    name: "recorder",
                    ..
                }
            ) {
                retries += 1;
                if retries == 6 {
                    alarms_seen = liveness.alarms();
                }
            }
            if retries >= 6 && !failed_beats.is_empty() {
                handle.stop();
            }
        });
        assert_eq!(outcome, Outcome::Stopped);
        assert!(retries >= 6, "{retries} retries");
        assert!(!cleared_while_failing, "the alarm was cleared at a start");
        let last = failed_beats
            .last()
            .expect("no Failed heartbeat for the recorder");
        assert_eq!(last.state.get(), Some(ComponentState::Failed));
        assert!(last.restarts >= 1, "{last:?}");
        assert!(
            failed_beats
                .windows(2)
                .all(|w| w[0].restarts <= w[1].restarts),
            "failure counts go back: {failed_beats:?}"
        );
        assert_eq!(alarms_seen.len(), 1, "{alarms_seen:?}");
        assert_eq!(alarms_seen[0].component, "recorder");
        assert!(alarms_seen[0].failures >= 5, "{alarms_seen:?}");
        assert_eq!(alarms_seen[0].why, "no space left on device");
    }

    /// A non-critical component that fails twice and then runs: its alarm is raised, and
    /// cleared once its loop counts again (not at its start: it may fail right after).
    #[test]
    fn a_recovered_component_clears_its_alarm() {
        let bus = TestBus::new();
        let runs = Arc::new(AtomicU32::new(0));
        let r = runs.clone();
        let sup = Supervisor::new(
            config(0),
            bus.options("sup"),
            vec![spec(
                "recorder",
                Arc::new(move |_| {
                    Ok(Box::new(Flaky {
                        runs: r.clone(),
                        panics_first: 2,
                    }) as Box<dyn Component>)
                }),
            )],
        );
        let (handle, liveness) = (sup.handle(), sup.liveness());
        let watcher = std::thread::spawn(move || {
            let t0 = Instant::now();
            let mut raised = false;
            while t0.elapsed() < Duration::from_secs(20) {
                let a = liveness.alarms();
                raised |= !a.is_empty();
                if raised && a.is_empty() && liveness.ticks("recorder").unwrap_or(0) > 0 {
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            handle.stop();
            raised
        });
        let outcome = sup.run(|_| {});
        assert_eq!(outcome, Outcome::Stopped);
        assert!(watcher.join().unwrap(), "no alarm was raised");
        assert_eq!(runs.load(Ordering::SeqCst), 3);
    }

    /// Starts, then fails before its first loop (as a recorder that cannot create its file).
    struct FailsInRun;

    impl Component for FailsInRun {
        fn run(&mut self, _ctx: &mut Context) -> anyhow::Result<()> {
            Err(anyhow::anyhow!("no space left on device"))
        }
    }

    /// Stands in for the driver thread: brakes when the supervisor asks, and notes what it
    /// saw in which order.
    struct Driver {
        log: Arc<Mutex<Vec<&'static str>>>,
    }

    impl Component for Driver {
        fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
            let mut braked = false;
            while !ctx.should_stop() {
                if ctx.safe_stop_requested() && !braked {
                    braked = true;
                    self.log.lock().unwrap().push("brake requested");
                    ctx.confirm_safe_stop();
                }
                ctx.tick(ComponentState::Running);
                std::thread::sleep(Duration::from_millis(2));
            }
            self.log.lock().unwrap().push("stopped");
            Ok(())
        }
    }

    /// A critical component given up: the driver thread of the process is asked to brake, and
    /// only once it confirmed are the components stopped and the run ends as failed.
    #[test]
    fn critical_component_given_up_brakes_the_motors_before_the_run_ends() {
        let bus = TestBus::new();
        let log = Arc::new(Mutex::new(Vec::new()));
        let l = log.clone();
        let sup = Supervisor::new(
            config(2),
            bus.options("sup"),
            vec![
                spec(
                    "mcu",
                    Arc::new(
                        move |_| Ok(Box::new(Driver { log: l.clone() }) as Box<dyn Component>),
                    ),
                ),
                spec(
                    "navigation",
                    Arc::new(|_| Err(anyhow::anyhow!("route unreadable"))),
                ),
            ],
        );
        let mut events = Vec::new();
        let outcome = sup.run(|e| events.push(e.clone()));
        assert_eq!(
            outcome,
            Outcome::Failed("navigation", "route unreadable".to_owned())
        );
        let gave_up = events
            .iter()
            .position(|e| matches!(e, Event::GaveUp("navigation", _)))
            .expect("no GaveUp");
        let safe = events
            .iter()
            .position(|e| {
                matches!(
                    e,
                    Event::SafeStop {
                        confirmed: true,
                        ..
                    }
                )
            })
            .unwrap_or_else(|| panic!("no confirmed safe stop: {events:?}"));
        let exited = events
            .iter()
            .position(|e| *e == Event::Exited("mcu"))
            .expect("mcu did not exit");
        assert!(gave_up < safe && safe < exited, "{events:?}");
        assert_eq!(*log.lock().unwrap(), ["brake requested", "stopped"]);
    }

    /// The controller given up in a process of its own: its commands stop, so the driver
    /// thread elsewhere brakes at its stale-command gate; that confirms the safe stop.
    #[test]
    fn a_controller_given_up_alone_confirms_by_its_commands_stopping() {
        let bus = TestBus::new();
        let sup = Supervisor::new(
            config(0),
            bus.options("sup"),
            vec![spec(
                "controller",
                Arc::new(|_| Err(anyhow::anyhow!("broken"))),
            )],
        );
        let mut events = Vec::new();
        let outcome = sup.run(|e| events.push(e.clone()));
        assert_eq!(outcome, Outcome::Failed("controller", "broken".to_owned()));
        assert!(
            events.iter().any(|e| matches!(
                e,
                Event::SafeStop { confirmed: true, how } if how.contains("stale-command gate")
            )),
            "{events:?}"
        );
    }

    /// Without a driver thread in the process and no watchdog to disarm, the safe stop is not
    /// confirmed, says so, and the run still ends (bounded by `safe_stop_timeout_ms`).
    #[test]
    fn an_unconfirmed_safe_stop_is_reported_and_bounded() {
        let bus = TestBus::new();
        let sup = Supervisor::new(
            config(0),
            bus.options("sup"),
            vec![spec(
                "watchdog",
                Arc::new(|_| Err(anyhow::anyhow!("broken"))),
            )],
        );
        let mut events = Vec::new();
        let outcome = sup.run(|e| events.push(e.clone()));
        assert_eq!(outcome, Outcome::Failed("watchdog", "broken".to_owned()));
        assert!(
            events.iter().any(|e| matches!(
                e,
                Event::SafeStop { confirmed: false, how } if how.contains("pipebot/safety")
            )),
            "{events:?}"
        );
    }
}
