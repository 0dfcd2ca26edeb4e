//! The systemd watchdog keeper: `WATCHDOG=1` at half of `WatchdogSec` while the control
//! thread (`mcu`, which keeps ticking with the link down, so an unplugged cable never gets the
//! daemon killed) and the watchdog component both keep counting; `STATUS=` with the link,
//! safety and mission state. A hung control loop or watchdog stops the pets and systemd
//! restarts the daemon.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use pipebot_bus::{Bus, BusOptions};
use pipebot_msgs::{LinkStats, MissionStatus, SafetyState, topics};

use crate::notify;
use crate::supervisor::Liveness;

/// Components whose loops the systemd watchdog guards, when they run in this process.
pub const GUARDED: [&str; 2] = ["mcu", "watchdog"];

/// Starts the keeper thread when systemd expects pets (`WATCHDOG_USEC` set for this process).
pub fn spawn(
    liveness: Liveness,
    bus: BusOptions,
    quit: Arc<AtomicBool>,
) -> Option<std::thread::JoinHandle<()>> {
    let period = notify::watchdog_period()?;
    let guarded: Vec<&'static str> = GUARDED
        .into_iter()
        .filter(|n| liveness.ticks(n).is_some())
        .collect();
    tracing::info!(
        ?period,
        guarded = guarded.join(","),
        "systemd watchdog enabled"
    );
    std::thread::Builder::new()
        .name("sd-watchdog".into())
        .spawn(move || keep(liveness, guarded, period / 2, bus, quit))
        .ok()
}

fn keep(
    liveness: Liveness,
    guarded: Vec<&'static str>,
    every: Duration,
    bus: BusOptions,
    quit: Arc<AtomicBool>,
) {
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
    let mut last: Vec<Option<u64>> = guarded.iter().map(|n| liveness.ticks(n)).collect();
    let mut stalled: Option<&'static str> = None;
    while !quit.load(Ordering::Relaxed) {
        std::thread::sleep(every);
        let now: Vec<Option<u64>> = guarded.iter().map(|n| liveness.ticks(n)).collect();
        let hung = guarded
            .iter()
            .zip(now.iter().zip(&last))
            .find(|(_, (a, b))| a == b)
            .map(|(n, _)| *n);
        last = now;
        match hung {
            Some(name) => {
                if stalled != Some(name) {
                    tracing::error!(
                        component = name,
                        "loop hung: no longer petting the systemd watchdog"
                    );
                    stalled = Some(name);
                }
                continue;
            }
            None => stalled = None,
        }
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
        notify::status(&status_line(l.as_ref(), s.as_ref(), m.as_ref()));
    }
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
