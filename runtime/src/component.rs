//! What a component is, and the context the supervisor gives it.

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
}

impl Context {
    /// Opens the component's own bus node (ports are bound to the thread that made them).
    pub(crate) fn open(
        spec: &Spec,
        bus_options: &BusOptions,
        config: Arc<Config>,
        stop: Arc<AtomicBool>,
        ticks: Arc<AtomicU64>,
        restarts: u32,
    ) -> anyhow::Result<Self> {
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

    /// True once the daemon is shutting down.
    pub fn should_stop(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Counts one loop iteration and publishes the heartbeat when its period has passed
    /// (cheap enough to call every iteration: one clock read).
    pub fn tick(&mut self, state: ComponentState) {
        self.beat.tick += 1;
        self.ticks.fetch_add(1, Ordering::Relaxed);
        let now = pipebot_bus::monotonic_ns();
        if now.saturating_sub(self.last_beat_ns) >= self.beat_period_ns {
            self.last_beat_ns = now;
            self.beat.state = state.into();
            self.beat.header.stamp_ns = now;
            if let Err(e) = self.heartbeat.publish(self.beat) {
                tracing::debug!(component = self.name, "heartbeat not sent: {e}");
            }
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
