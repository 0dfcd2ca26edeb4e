//! What a component is, and the context the supervisor gives it.

use std::cell::Cell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use pipebot_bus::{Bus, BusOptions, Publisher};
use pipebot_config::Config;
use pipebot_msgs::{ComponentState, Heartbeat, topics};

/// A long-running part of the daemon (a driver, a service), run on its own named thread.
///
/// `run` returns when [`Context::should_stop`] turns true (return `Ok`), or with an error
/// (the supervisor restarts the component, as it does after a panic). It must look at
/// `should_stop` at least every 100 ms — wait sets get a tick for that — so the daemon stops
/// within its shutdown timeout.
pub trait Component: Send {
    /// Runs the component until shutdown.
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()>;
}

/// Builds a fresh instance of a component, for the first start and for every restart.
pub type Factory = Arc<dyn Fn(&Config) -> anyhow::Result<Box<dyn Component>> + Send + Sync>;

/// A component the daemon knows: its name (for `--only`, thread names, heartbeats) and how
/// to build it.
#[derive(Clone)]
pub struct Spec {
    /// Name, e.g. `attitude`.
    pub name: &'static str,
    /// The component's source id component part (`pipebot_msgs::source`).
    pub source: u16,
    /// What it does, for `pipebot run --help` and `--only` errors.
    pub about: &'static str,
    /// Constructor.
    pub factory: Factory,
}

/// The components the robot's safety rests on: when one of them is given up the supervisor
/// brakes the motors and the process exits for systemd to restart it, and the systemd
/// watchdog guards each of them. Every other component (recorder, health, console) is
/// retried for as long as the daemon runs and never stops it.
pub const CRITICAL: [&str; 4] = ["mcu", "controller", "watchdog", "navigation"];

impl Spec {
    /// Whether the robot's safety rests on this component ([`CRITICAL`]).
    pub fn is_critical(&self) -> bool {
        is_critical(self.name)
    }
}

/// Whether the component called `name` is one of the [`CRITICAL`] ones.
pub fn is_critical(name: &str) -> bool {
    CRITICAL.contains(&name)
}

/// How long the loop of critical component `name` may go without a tick before the systemd
/// watchdog keeper counts it as hung: 20 of its nominal loop periods, at least 250 ms (so a
/// loaded machine's scheduling delays are not taken for a hang); `None` for a non-critical
/// component.
pub fn loop_deadline(name: &str, config: &Config) -> Option<Duration> {
    let period_s = match name {
        // The driver thread waits for frames at most one link tick between steps.
        "mcu" => pipebot_node::TICK.as_secs_f64(),
        "controller" => 1.0 / config.control.rate_hz,
        "watchdog" => 1.0 / config.watchdog.rate_hz,
        "navigation" => 1.0 / config.localizer.rate_hz,
        _ => return None,
    };
    Some(Duration::from_secs_f64((20.0 * period_s).max(0.25)))
}

/// The supervisor's request to brake the motors before the process exits (a critical
/// component was given up), and the driver thread's answer that the brake is out.
#[derive(Debug, Default)]
pub struct SafeStop {
    requested: AtomicBool,
    confirmed: AtomicBool,
}

impl SafeStop {
    /// Asks the driver thread of this process to brake and hold the motors braked.
    pub fn request(&self) {
        self.requested.store(true, Ordering::SeqCst);
    }

    /// True once a safe stop was asked for.
    pub fn requested(&self) -> bool {
        self.requested.load(Ordering::Relaxed)
    }

    /// The driver thread says the brake went out to the MCU.
    pub fn confirm(&self) {
        self.confirmed.store(true, Ordering::SeqCst);
    }

    /// True once the driver thread confirmed the brake.
    pub fn confirmed(&self) -> bool {
        self.confirmed.load(Ordering::SeqCst)
    }
}

/// What the supervisor shares with a component's context: the shutdown flag, its loop
/// counter, the safe-stop request and its injected test faults.
pub(crate) struct Shared {
    /// True once the daemon stops.
    pub stop: Arc<AtomicBool>,
    /// The component's loop counter ([`crate::supervisor::Liveness`]).
    pub ticks: Arc<AtomicU64>,
    /// The process's safe-stop request and confirmation.
    pub safe_stop: Arc<SafeStop>,
    /// Injected test faults.
    pub faults: Faults,
}

/// The test faults (`sim.fault_component`, `sim.fault_hang_after_s`,
/// `sim.fault_fail_after_s`) as host monotonic times, ns; both `None` outside the tests.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Faults {
    /// The loop stops ticking (hangs until shutdown) from this time on.
    pub hang_at_ns: Option<u64>,
    /// The component fails from this time on: `should_stop` turns true and the supervisor
    /// counts the run as failed.
    pub fail_at_ns: Option<u64>,
}

impl Faults {
    /// The faults the configuration injects into component `name` of a daemon started at
    /// `started_ns`.
    pub(crate) fn of(name: &str, config: &Config, started_ns: u64) -> Self {
        let sim = &config.sim;
        if sim.fault_component != name {
            return Self::default();
        }
        let at = |s: f64| (s > 0.0).then(|| started_ns + (s * 1e9) as u64);
        Self {
            hang_at_ns: at(sim.fault_hang_after_s),
            fail_at_ns: at(sim.fault_fail_after_s),
        }
    }
}

impl std::fmt::Debug for Spec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Spec").field("name", &self.name).finish()
    }
}

/// What a running component gets: its bus node, the configuration, the shutdown flag and
/// its heartbeat.
pub struct Context {
    name: &'static str,
    bus: Bus,
    config: Arc<Config>,
    stop: Arc<AtomicBool>,
    ticks: Arc<AtomicU64>,
    heartbeat: Publisher<Heartbeat>,
    beat: Heartbeat,
    beat_period_ns: u64,
    last_beat_ns: u64,
    safe_stop: Arc<SafeStop>,
    faults: Faults,
    injected_failure: Cell<bool>,
}

impl Context {
    /// Opens the component's own bus node (ports are bound to the thread that made them).
    pub(crate) fn open(
        spec: &Spec,
        bus_options: &BusOptions,
        config: Arc<Config>,
        shared: Shared,
        restarts: u32,
    ) -> anyhow::Result<Self> {
        let Shared {
            stop,
            ticks,
            safe_stop,
            faults,
        } = shared;
        let bus = Bus::open(&bus_options.named(spec.name))?;
        let source = pipebot_msgs::source::id(spec.source, 0);
        let heartbeat = bus.publisher(&topics::HEARTBEAT, source)?;
        let beat = Heartbeat {
            component: pipebot_msgs::FixedStr::new(spec.name),
            pid: std::process::id(),
            restarts,
            state: ComponentState::Starting.into(),
            ..Default::default()
        };
        let beat_period_ns = (1e9 / config.supervisor.heartbeat_hz) as u64;
        Ok(Self {
            name: spec.name,
            bus,
            config,
            stop,
            ticks,
            heartbeat,
            beat,
            beat_period_ns,
            last_beat_ns: 0,
            safe_stop,
            faults,
            injected_failure: Cell::new(false),
        })
    }

    /// The component's name.
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// The component's bus node.
    pub fn bus(&self) -> &Bus {
        &self.bus
    }

    /// The daemon's configuration.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// True once the daemon is shutting down (or an injected test fault fails the component).
    pub fn should_stop(&self) -> bool {
        if let Some(at) = self.faults.fail_at_ns
            && !self.injected_failure.get()
            && pipebot_bus::monotonic_ns() >= at
        {
            tracing::warn!(
                component = self.name,
                "test fault: failing (sim.fault_fail_after_s)"
            );
            self.injected_failure.set(true);
        }
        self.injected_failure.get() || self.stop.load(Ordering::Relaxed)
    }

    /// True once an injected test fault failed the component (`sim.fault_fail_after_s`).
    pub(crate) fn injected_failure(&self) -> bool {
        self.injected_failure.get()
    }

    /// True once the supervisor asked this process's driver thread to brake and hold the
    /// motors braked (a critical component was given up; the process exits next).
    pub fn safe_stop_requested(&self) -> bool {
        self.safe_stop.requested()
    }

    /// The driver thread tells the supervisor that the brake it asked for went out.
    pub fn confirm_safe_stop(&self) {
        self.safe_stop.confirm();
    }

    /// Counts one loop iteration and publishes the heartbeat when its period has passed
    /// (cheap enough to call every iteration: one clock read).
    pub fn tick(&mut self, state: ComponentState) {
        self.beat.tick += 1;
        self.ticks.fetch_add(1, Ordering::Relaxed);
        let now = pipebot_bus::monotonic_ns();
        if let Some(at) = self.faults.hang_at_ns
            && now >= at
        {
            self.hang();
        }
        if now.saturating_sub(self.last_beat_ns) >= self.beat_period_ns {
            self.last_beat_ns = now;
            self.beat.state = state.into();
            self.beat.header.stamp_ns = now;
            if let Err(e) = self.heartbeat.publish(self.beat) {
                tracing::debug!(component = self.name, "heartbeat not sent: {e}");
            }
        }
    }

    /// The injected hang (`sim.fault_hang_after_s`): no ticks, no heartbeats until shutdown.
    #[cold]
    fn hang(&mut self) {
        tracing::warn!(
            component = self.name,
            "test fault: the loop hangs (sim.fault_hang_after_s)"
        );
        self.faults.hang_at_ns = None;
        while !self.stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Sleeps up to `d`, returning early (true) when shutdown begins.
    pub fn sleep(&self, d: Duration) -> bool {
        let step = Duration::from_millis(50);
        let mut left = d;
        while !left.is_zero() {
            if self.should_stop() {
                return true;
            }
            let s = left.min(step);
            std::thread::sleep(s);
            left -= s;
        }
        self.should_stop()
    }

    /// Publishes a last heartbeat saying the component stops.
    pub(crate) fn farewell(&mut self) {
        self.beat.state = ComponentState::Stopping.into();
        self.beat.header.stamp_ns = pipebot_bus::monotonic_ns();
        let _ = self.heartbeat.publish(self.beat);
    }
}
