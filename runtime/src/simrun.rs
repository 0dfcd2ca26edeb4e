//! `pipebot run --sim`: the simulated world beside the daemon ([`SimWorld`], the daemon's
//! [`Companion`]): the virtual MCU with the physical plant, the console, and the mission
//! referee, which watches the mission from the bus like any tool, reads the simulated plant's
//! truth at each stop, stops the daemon when the mission ends, and prints (and optionally
//! writes) the summary judged on the truth.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use pipebot_bus::BusOptions;
use pipebot_lockstep::{MissionSummary, StopSummary, mission};
use pipebot_msgs::{LocalizerState, MissionState, PoseEstimate, topics};
use pipebot_plant::PhysicalPlant;
use pipebot_vmcu::VirtualMcu;

use pipebot_config::Config;
use pipebot_daemon::component::Spec;
use pipebot_daemon::exit::{Exit, verdict};
use pipebot_daemon::rt;
use pipebot_daemon::run::Companion;
use pipebot_daemon::supervisor::Handle;
use pipebot_route::RouteMap;

/// The simulated world of `pipebot run --sim`, run beside the daemon in its process.
pub struct SimWorld {
    route: RouteMap,
    summary_json: Option<PathBuf>,
    vmcu: Option<Arc<VirtualMcu>>,
    summary: Arc<Mutex<Option<MissionSummary>>>,
}

impl SimWorld {
    /// A world whose network is `route` (the robot is given its map); the summary goes to
    /// `summary_json` as well as to stdout.
    pub fn new(route: RouteMap, summary_json: Option<PathBuf>) -> Self {
        Self {
            route,
            summary_json,
            vmcu: None,
            summary: Arc::new(Mutex::new(None)),
        }
    }
}

impl Companion for SimWorld {
    fn mission_route(&self) -> Option<&RouteMap> {
        Some(&self.route)
    }

    fn components(&self) -> Vec<Spec> {
        vec![crate::console::spec()]
    }

    fn start(&mut self, config: &mut Config) -> Result<(), Exit> {
        tracing::info!(
            network = self.route.name(),
            length_m = self.route.total_length_m(),
            "physical simulator"
        );
        let vmcu = crate::cli::spawn_vmcu(
            config,
            None,
            crate::cli::SimPlant::Physical(self.route.clone()),
        )?;
        config.link.port = vmcu.port_path().display().to_string();
        tracing::info!(port = %config.link.port, "virtual MCU started");
        realtime_for_the_simulated_mcu(&vmcu, &config.realtime);
        self.vmcu = Some(Arc::new(vmcu));
        Ok(())
    }

    fn spawn(
        &mut self,
        stop: Handle,
        bus: BusOptions,
        config: &Config,
        quit: Arc<std::sync::atomic::AtomicBool>,
    ) -> Option<std::thread::JoinHandle<()>> {
        let vmcu = self.vmcu.clone()?;
        let (summary, max_range) = (self.summary.clone(), config.sonar.max_range_m);
        Some(std::thread::spawn(move || {
            if let Err(e) = referee(vmcu, bus, stop, max_range, summary, quit) {
                tracing::error!("sim referee: {e}");
            }
        }))
    }

    fn finish(&mut self) -> Option<Result<std::process::ExitCode, Exit>> {
        let summary = self
            .summary
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone();
        let Some(summary) = summary else {
            return Some(Err(Exit::failure(
                "the simulated mission did not end (stopped before B)",
            )));
        };
        print(&summary);
        if let Some(path) = &self.summary_json
            && let Err(e) = write_json(&summary, path)
        {
            return Some(Err(Exit::failure(format_args!(
                "cannot write {}: {e}",
                path.display()
            ))));
        }
        // Reached B: the daemon's own outcome (a component that gave up still fails).
        (!summary.reached_b).then(|| Ok(verdict(false)))
    }
}

/// Gives the simulated MCU's core thread the driver thread's real-time class when `[realtime]`
/// is enabled: it stands for a microcontroller with a CPU of its own, whose IMU frames come on
/// time whatever the host does. At normal priority a loaded host stalled it 15–25 ms at a
/// time, and every stall braked the robot, in one process or split over several, as the
/// commands stopped.
pub fn realtime_for_the_simulated_mcu(vmcu: &VirtualMcu, rt: &pipebot_config::RealtimeConfig) {
    if !rt.enabled {
        return;
    }
    let rt = rt.clone();
    // The closure runs on the core thread: the settings apply to it.
    vmcu.with_plant(move |_| {
        rt::apply_to_this_thread(&rt, rt::ThreadClass::Driver);
    });
}

/// Runs the referee until the mission ends (or the daemon stops); returns the summary.
pub fn referee(
    vmcu: Arc<VirtualMcu>,
    bus: BusOptions,
    stop: Handle,
    max_range_m: f64,
    done: Arc<Mutex<Option<MissionSummary>>>,
    quit: Arc<std::sync::atomic::AtomicBool>,
) -> anyhow::Result<()> {
    let bus = pipebot_bus::Bus::open(&bus.named("sim-referee"))?;
    let mut status = bus.subscriber(&topics::MISSION_STATUS)?;
    let mut measure = bus.subscriber(&topics::MEASURE)?;
    let mut pose_sub = bus.subscriber(&topics::POSE)?;
    let mut pose = PoseEstimate::default();
    let (s0, soc0) = vmcu.with_plant(|p| {
        let p = physical(p);
        (p.state().s_m, p.state().soc)
    });
    let mut stops: Vec<StopSummary> = Vec::new();
    let mut started: Option<u64> = None;
    let mut lost_poses = 0u64;
    while !quit.load(std::sync::atomic::Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
        while let Some(p) = pose_sub.receive_copy()? {
            lost_poses += u64::from(p.state.get() == Some(LocalizerState::Lost));
            pose = p;
        }
        while let Some(m) = measure.receive_copy()? {
            if m.started == 1 {
                let t = started.map_or(0.0, |t0| {
                    (m.header.stamp_ns.saturating_sub(t0)) as f64 * 1e-9
                });
                let s = vmcu.with_plant(move |p| {
                    mission::stop_summary(physical(p), m.config_index, &pose, max_range_m, t)
                });
                eprintln!("{}", live_stop_line(&s));
                stops.push(s);
            }
        }
        while let Some(st) = status.receive_copy()? {
            let state = st.state.get();
            if started.is_none() && !matches!(state, Some(MissionState::Idle) | None) {
                started = Some(
                    st.header
                        .stamp_ns
                        .saturating_sub((st.elapsed_s * 1e9) as u64),
                );
            }
            if matches!(
                state,
                Some(MissionState::Completed | MissionState::Failed | MissionState::Aborted)
            ) {
                let (s, energy) = vmcu.with_plant(move |p| {
                    let p = physical(p);
                    (p.state().s_m, mission::energy_used_wh(p, soc0))
                });
                let summary = MissionSummary {
                    reached_b: state == Some(MissionState::Completed),
                    duration_s: st.elapsed_s,
                    distance_m: s - s0,
                    energy_wh: energy,
                    stops: stops.clone(),
                    final_state: format!("{:?}: {}", st.state, st.detail.as_str()),
                    outside_3sigma: (0, 0),
                    lost_poses,
                };
                *done
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner) = Some(summary);
                stop.stop();
                return Ok(());
            }
        }
    }
    Ok(())
}

fn physical(p: &mut dyn pipebot_vmcu::Plant) -> &mut PhysicalPlant {
    p.as_any_mut()
        .downcast_mut::<PhysicalPlant>()
        .expect("run --sim drives the physical plant")
}

/// The live line of a stop, named as the navigator names it (B at the end).
fn live_stop_line(s: &StopSummary) -> String {
    format!(
        "stop at {}: {:+.1} mm from the mark (estimate {:+.1} mm off, σ {:.1} mm)",
        s.label(),
        s.position_error_m * 1e3,
        s.estimate_error_m * 1e3,
        s.std_m * 1e3
    )
}

/// A stop's line in the summary.
fn summary_stop_line(s: &StopSummary) -> String {
    format!(
        "  stop {:>3}: {:+7.1} mm from the mark, estimate {:+6.1} mm off, σ {:5.1} mm{}",
        s.label(),
        s.position_error_m * 1e3,
        s.estimate_error_m * 1e3,
        s.std_m * 1e3,
        if s.wall_seen { ", wall in view" } else { "" }
    )
}

/// Prints the summary for a person; a closed stdout (`run --sim | head`) ends the printing,
/// not the run, whose exit code is the mission's.
pub fn print(summary: &MissionSummary) {
    let _ = print_to_stdout(summary);
}

fn print_to_stdout(summary: &MissionSummary) -> Result<(), crate::output::StdoutError> {
    crate::outln!(
        "mission {}: {:.1} s, {:.2} m, {:.3} Wh",
        if summary.reached_b {
            "reached B"
        } else {
            "did NOT reach B"
        },
        summary.duration_s,
        summary.distance_m,
        summary.energy_wh
    )?;
    for s in &summary.stops {
        crate::outln!("{}", summary_stop_line(s))?;
    }
    crate::outln!("  final: {}", summary.final_state)
}

/// Writes the summary as JSON.
pub fn write_json(summary: &MissionSummary, path: &PathBuf) -> std::io::Result<()> {
    let text = serde_json::to_string_pretty(summary).map_err(std::io::Error::other)?;
    std::fs::write(path, text + "\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stop(configuration: u32, at_b: bool) -> StopSummary {
        StopSummary {
            configuration,
            position_error_m: 0.0012,
            std_m: 0.003,
            estimate_error_m: -0.0004,
            wall_seen: true,
            t_s: 10.0,
            at_b,
        }
    }

    /// The stop at B is called B, live and in the summary; a configuration's stop CT and its
    /// number (the route of `run --sim` has 6 configurations: B's index is 6, once "CT7").
    #[test]
    fn the_stop_at_b_is_called_b() {
        let b = stop(6, true);
        assert!(
            live_stop_line(&b).starts_with("stop at B: +1.2 mm"),
            "{}",
            live_stop_line(&b)
        );
        assert!(
            summary_stop_line(&b).starts_with("  stop   B: "),
            "{}",
            summary_stop_line(&b)
        );
        let ct = stop(2, false);
        assert!(live_stop_line(&ct).starts_with("stop at CT3: "));
        assert!(summary_stop_line(&ct).starts_with("  stop CT3: "));
        for line in [live_stop_line(&b), summary_stop_line(&b)] {
            assert!(!line.contains("CT7"), "{line}");
        }
    }
}
