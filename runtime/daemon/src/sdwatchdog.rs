//! The systemd watchdog keeper: `WATCHDOG=1` every half `WatchdogSec` while every critical
//! component of this process ([`crate::component::CRITICAL`]: the driver thread `mcu`, which
//! keeps ticking with the link down so an unplugged cable never gets the daemon killed, the
//! controller, the watchdog, navigation) and the supervisor's own loop keep counting, each
//! against its own deadline ([`crate::component::loop_deadline`]: 20 loop periods, at least
//! 250 ms). `STATUS=` with the link, safety and mission state and the alarms of non-critical
//! components that are down. A hung loop stops the pets and systemd restarts the process —
//! whichever components it runs: `pipebot@navigation` is guarded by its navigation loop.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, BusOptions};
use pipebot_msgs::{LinkStats, MissionStatus, SafetyState, topics};

use crate::notify;
use crate::supervisor::{Alarm, Liveness};

/// Longest sleep of the keeper between two looks at the counters.
const CHECK_EVERY: Duration = Duration::from_millis(50);

/// Starts the keeper thread when systemd expects pets (`WATCHDOG_USEC` set for this process).
pub fn spawn(
    liveness: Liveness,
    bus: BusOptions,
    quit: Arc<AtomicBool>,
) -> Option<std::thread::JoinHandle<()>> {
    let period = notify::watchdog_period()?;
    let guarded: Vec<String> = liveness
        .guarded()
        .iter()
        .map(|(n, d)| format!("{n} ({} ms)", d.as_millis()))
        .collect();
    tracing::info!(
        ?period,
        guarded = guarded.join(", "),
        "systemd watchdog enabled"
    );
    std::thread::Builder::new()
        .name("sd-watchdog".into())
        .spawn(move || keep(liveness, period / 2, bus, quit))
        .ok()
}

/// Each guarded loop's last count and when it last changed.
pub struct Guard {
    loops: Vec<Loop>,
}

struct Loop {
    name: &'static str,
    deadline: Duration,
    count: Option<u64>,
    changed: Instant,
    hung: bool,
}

impl Guard {
    /// Starts watching the loops `liveness` guards, as of `now`, each given `grace` beyond
    /// its deadline for its first count (a component's start-up: bus node, drivers, route).
    pub fn new(liveness: &Liveness, now: Instant, grace: Duration) -> Self {
        Self {
            loops: liveness
                .guarded()
                .iter()
                .map(|&(name, deadline)| Loop {
                    name,
                    deadline,
                    count: liveness.ticks(name),
                    changed: now + grace,
                    hung: false,
                })
                .collect(),
        }
    }

    /// Reads the counters at `now`; the first loop that has not counted for longer than its
    /// deadline, if any (logged once per hang, and once when it counts again).
    pub fn check(&mut self, liveness: &Liveness, now: Instant) -> Option<&'static str> {
        let mut first_hung = None;
        for l in &mut self.loops {
            let count = liveness.ticks(l.name);
            if count != l.count {
                l.count = count;
                l.changed = now;
                if l.hung {
                    tracing::warn!(component = l.name, "loop counting again: petting resumes");
                    l.hung = false;
                }
            }
            let idle = now.saturating_duration_since(l.changed);
            if idle > l.deadline {
                if !l.hung {
                    tracing::error!(
                        component = l.name,
                        idle_ms = idle.as_millis() as u64,
                        deadline_ms = l.deadline.as_millis() as u64,
                        "loop hung: no longer petting the systemd watchdog"
                    );
                    l.hung = true;
                }
                first_hung.get_or_insert(l.name);
            }
        }
        first_hung
    }
}

fn keep(liveness: Liveness, every: Duration, bus: BusOptions, quit: Arc<AtomicBool>) {
    let bus = Bus::open(&bus.named("sd-watchdog")).ok();
    let mut link = bus
        .as_ref()
        .and_then(|b| b.subscriber::<LinkStats>(&topics::LINK).ok());
    let mut safety = bus
        .as_ref()
        .and_then(|b| b.subscriber::<SafetyState>(&topics::SAFETY).ok());
    let mut mission = bus
        .as_ref()
        .and_then(|b| b.subscriber::<MissionStatus>(&topics::MISSION_STATUS).ok());
    let (mut l, mut s, mut m) = (None, None, None);
    let mut guard = Guard::new(&liveness, Instant::now(), every);
    let mut next_pet = Instant::now();
    while !quit.load(Ordering::Relaxed) {
        std::thread::sleep(CHECK_EVERY.min(every));
        let now = Instant::now();
        if guard.check(&liveness, now).is_some() || now < next_pet {
            continue;
        }
        next_pet = now + every;
        if let Some(Ok(Some(x))) = link.as_mut().map(|x| x.latest()) {
            l = Some(x);
        }
        if let Some(Ok(Some(x))) = safety.as_mut().map(|x| x.latest()) {
            s = Some(x);
        }
        if let Some(Ok(Some(x))) = mission.as_mut().map(|x| x.latest()) {
            m = Some(x);
        }
        notify::watchdog();
        let mut line = status_line(l.as_ref(), s.as_ref(), m.as_ref());
        line.push_str(&alarm_text(&liveness.alarms()));
        notify::status(&line);
    }
}

/// The alarms of the non-critical components that are down, as appended to `STATUS=`
/// (empty when none is).
pub fn alarm_text(alarms: &[Alarm]) -> String {
    alarms
        .iter()
        .map(|a| {
            format!(
                "; {} Failed ({} failures): {}",
                a.component, a.failures, a.why
            )
        })
        .collect()
}

/// The one-line `STATUS=` for `systemctl status`.
pub fn status_line(
    link: Option<&LinkStats>,
    safety: Option<&SafetyState>,
    mission: Option<&MissionStatus>,
) -> String {
    let link = link
        .and_then(|l| l.state.get())
        .map_or("?", pipebot_msgs::LinkState::name);
    let safety = safety.map_or_else(
        || "?".to_owned(),
        |s| {
            let mode = s.mode.get().map_or("?", pipebot_msgs::SafetyMode::name);
            if s.detail.as_str().is_empty() {
                mode.to_owned()
            } else {
                format!("{mode} ({})", s.detail.as_str())
            }
        },
    );
    let mission = mission.map_or_else(
        || "none".to_owned(),
        |m| {
            format!(
                "{} {:.0} %",
                m.state.get().map_or("?", pipebot_msgs::MissionState::name),
                f64::from(m.progress) * 100.0
            )
        },
    );
    format!("link {link}; safety {safety}; mission {mission}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::component::Spec;
    use crate::supervisor::Supervisor;
    use pipebot_config::Config;
    use pipebot_system_tests::TestBus;

    fn spec(name: &'static str) -> Spec {
        Spec {
            name,
            source: pipebot_msgs::source::TOOL,
            about: "test",
            factory: Arc::new(|_| anyhow::bail!("not run")),
        }
    }

    /// Each critical loop is held to its own deadline (navigation at 50 Hz: 20 × 20 ms =
    /// 400 ms; the watchdog at 10 Hz: 2 s; the supervisor's loop: 2 s); a non-critical
    /// component is not guarded; a loop that counts again is no longer hung.
    #[test]
    fn every_critical_loop_is_held_to_its_own_deadline() {
        let bus = TestBus::new();
        let mut config = Config::default();
        config.localizer.rate_hz = 50.0;
        config.watchdog.rate_hz = 10.0;
        let sup = Supervisor::new(
            Arc::new(config),
            bus.options("sup"),
            vec![spec("navigation"), spec("watchdog"), spec("recorder")],
        );
        let l = sup.liveness();
        let names: Vec<(&str, u128)> = l
            .guarded()
            .iter()
            .map(|(n, d)| (*n, d.as_millis()))
            .collect();
        assert_eq!(
            names,
            [
                ("navigation", 400),
                ("watchdog", 2000),
                ("supervisor", 2000)
            ]
        );
        let t0 = Instant::now();
        let ms = |n: u64| t0 + Duration::from_millis(n);
        let mut g = Guard::new(&l, t0, Duration::from_millis(100));
        // Within the start-up grace plus the deadline: nothing hung.
        assert_eq!(g.check(&l, ms(450)), None);
        // Navigation silent past 100 + 400 ms; the others still within theirs.
        assert_eq!(g.check(&l, ms(550)), Some("navigation"));
        l.count("navigation");
        assert_eq!(g.check(&l, ms(600)), None);
        l.count("navigation");
        assert_eq!(g.check(&l, ms(900)), None);
        // The watchdog's 2 s: silent since the start.
        l.count("navigation");
        l.count(crate::supervisor::SUPERVISOR_LOOP);
        assert_eq!(g.check(&l, ms(1200)), None);
        l.count("navigation");
        assert_eq!(g.check(&l, ms(1500)), None);
        l.count("navigation");
        assert_eq!(g.check(&l, ms(2200)), Some("watchdog"));
    }
}
