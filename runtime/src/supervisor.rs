//! The supervisor: components as named threads, bounded restarts with backoff, shutdown
//! within the configured timeout on SIGINT/SIGTERM.

use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{self, Receiver, Sender};
use pipebot_bus::BusOptions;
use pipebot_config::Config;

use crate::component::{Context, Spec};

/// What the component threads and the signal thread tell the supervisor.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// The component opened its bus node and runs.
    Started(&'static str),
    /// The component failed and will be restarted after the given delay.
    Restarting(&'static str, Duration),
    /// The component failed more often than allowed and was given up.
    GaveUp(&'static str, String),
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
    /// A component exhausted its restarts; the daemon stopped the others.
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

/// Loop counters of the components, one per name, readable from any thread without a lock:
/// the systemd watchdog keeper pets systemd only while the ones it guards keep counting.
#[derive(Clone, Default)]
pub struct Liveness {
    ticks: Vec<(&'static str, Arc<AtomicU64>)>,
}

impl Liveness {
    /// The counter of component `name`, if it runs in this process.
    pub fn ticks(&self, name: &str) -> Option<u64> {
        self.ticks
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| t.load(Ordering::Relaxed))
    }

    fn counter(&self, name: &str) -> Arc<AtomicU64> {
        self.ticks
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| t.clone())
            .unwrap_or_default()
    }
}

/// Runs components under supervision.
pub struct Supervisor {
    config: Arc<Config>,
    bus: BusOptions,
    specs: Vec<Spec>,
    liveness: Liveness,
    tx: Sender<Event>,
    rx: Receiver<Event>,
}

impl Supervisor {
    /// A supervisor for `specs` on the bus `bus`.
    pub fn new(config: Arc<Config>, bus: BusOptions, specs: Vec<Spec>) -> Self {
        let (tx, rx) = channel::unbounded();
        let liveness = Liveness {
            ticks: specs.iter().map(|s| (s.name, Arc::default())).collect(),
        };
        Self {
            config,
            bus,
            specs,
            liveness,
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

    /// Runs until a stop request or a component gives up; `on_event` sees every event
    /// (the daemon uses it for sd_notify and logs, tests to observe).
    pub fn run(self, mut on_event: impl FnMut(&Event)) -> Outcome {
        let stop = Arc::new(AtomicBool::new(false));
        // Before the threads start: MCL_FUTURE then covers their stacks too.
        crate::rt::lock_memory(&self.config.realtime);
        let mut threads: Vec<(&'static str, JoinHandle<()>)> = Vec::new();
        for spec in &self.specs {
            let spec = spec.clone();
            let (config, bus, flag, tx) = (
                self.config.clone(),
                self.bus.clone(),
                stop.clone(),
                self.tx.clone(),
            );
            let name = spec.name;
            let ticks = self.liveness.counter(name);
            let spawned = std::thread::Builder::new()
                .name(name.to_owned())
                .spawn(move || run_component(spec, config, bus, flag, ticks, tx));
            match spawned {
                Ok(h) => threads.push((name, h)),
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    return Outcome::Failed(name, format!("cannot spawn its thread: {e}"));
                }
            }
        }

        let mut running: Vec<&'static str> = threads.iter().map(|(n, _)| *n).collect();
        let mut failure: Option<(&'static str, String)> = None;
        // Until stop: forward events; an exhausted component stops the daemon.
        for ev in self.rx.iter() {
            on_event(&ev);
            match ev {
                Event::StopRequested => break,
                Event::GaveUp(name, why) => {
                    failure = Some((name, why));
                    break;
                }
                Event::Exited(name) => {
                    running.retain(|n| *n != name);
                    if running.is_empty() && !self.specs.is_empty() {
                        break;
                    }
                }
                _ => {}
            }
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
}

fn run_component(
    spec: Spec,
    config: Arc<Config>,
    bus: BusOptions,
    stop: Arc<AtomicBool>,
    ticks: Arc<AtomicU64>,
    tx: Sender<Event>,
) {
    let sup = &config.supervisor;
    // Once per thread, kept across the component's restarts.
    crate::rt::apply_to_this_thread(&config.realtime, crate::rt::ThreadClass::of(spec.name));
    let mut restarts = 0u32;
    loop {
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| -> anyhow::Result<()> {
            let mut component = (spec.factory)(&config)?;
            let mut ctx = Context::open(
                &spec,
                &bus,
                config.clone(),
                stop.clone(),
                ticks.clone(),
                restarts,
            )?;
            let _ = tx.send(Event::Started(spec.name));
            let r = component.run(&mut ctx);
            ctx.farewell();
            r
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
                if restarts >= sup.max_restarts {
                    tracing::error!(
                        component = spec.name,
                        restarts,
                        "failed and is given up after {restarts} restarts: {why}"
                    );
                    let _ = tx.send(Event::GaveUp(spec.name, why));
                    break;
                }
                let shift = restarts.min(16);
                let delay_ms = (sup.restart_backoff_ms << shift).min(sup.restart_backoff_max_ms);
                let delay = Duration::from_millis(delay_ms);
                tracing::error!(component = spec.name, ?delay, "failed, restarting: {why}");
                let _ = tx.send(Event::Restarting(spec.name, delay));
                restarts += 1;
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
                Event::Restarting(_, d) => Some(*d),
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
    fn component_failing_beyond_its_restarts_stops_the_daemon() {
        let bus = TestBus::new();
        let sup = Supervisor::new(
            config(2),
            bus.options("sup"),
            vec![
                spec(
                    "broken",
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
            Outcome::Failed("broken", "device missing".to_owned())
        );
        assert_eq!(
            events
                .iter()
                .filter(|e| matches!(e, Event::Restarting("broken", _)))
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
}
