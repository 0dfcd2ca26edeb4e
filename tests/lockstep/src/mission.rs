//! A whole mission in lockstep: the closed loop ([`ClosedLoop`]) plus the localizer (particle
//! filter on the encoder odometry and the rangefinder) and the navigator, as the daemon wires
//! them, against the physical plant whose true network differs from the robot's map.
//!
//! The summary is judged on the plant's truth: each stop's error is the robot's true distance
//! to the true configuration minus the map's stop distance (the map's lengths are off, the
//! stop distance is what the robot is asked to keep).

use pipebot_config::Config;
use pipebot_controller::{MissionStart, StartPipe};
use pipebot_localizer::{ParticleFilter, WheelOdometry};
use pipebot_measurement::{MeasurementCore, MeasurementParams};
use pipebot_msgs::{
    ControllerStatus, LocalizerState, Measurement, MissionState, PoseEstimate, PressureSample,
    ProbeReading, RangeSample, RangeSensor, RangeStatus,
};
use pipebot_navigator::Navigator;
use pipebot_plant::{PhysicalPlant, PhysicalPlantParams};
use pipebot_route::RouteMap;
use pipebot_sim_ezo::WaterState;
use pipebot_vmcu::Plant;
use serde::{Deserialize, Serialize};

use crate::ClosedLoop;
use crate::guard::Guard;
use crate::probes::{NOW_UNIX_S, ProbeOptions, SimProbes};

/// One stop's measurement of one quantity, with the simulator's truth when it was published.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeasurementRecord {
    /// What the measurement published.
    pub measurement: Measurement,
    /// The water at the robot's true position then.
    pub water: WaterState,
    /// The plant's line pressure there, kPa gauge.
    pub line_kpa: f64,
    /// The robot's true position in map arc length ([`map_truth_m`]), m.
    pub true_map_m: f64,
    /// Its true arc length along the true network, m.
    pub true_s_m: f64,
}

/// One dwell, from its `MeasureEvent`s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DwellRecord {
    /// Configuration index (the configuration count: B).
    pub config_index: u32,
    /// The dwell's start (its `MeasureEvent` stamp), ns.
    pub start_ns: u64,
    /// From start to end event, s (NaN: never ended).
    pub dwelt_s: f64,
    /// The map's dwell there, s (capped).
    pub dwell_s: f64,
    /// The map names a measurement there.
    pub measure: bool,
}

/// How a simulated mission is run.
#[derive(Debug, Clone)]
pub struct MissionOptions {
    /// Longest simulated time before the mission counts as not having reached B, s.
    pub max_s: f64,
    /// Cap on each dwell, s (0: as the map says).
    pub max_dwell_s: f64,
    /// A test fault: the truth jumps along the route once during the mission.
    pub kidnap: Option<Kidnap>,
    /// Run the watchdog in the loop, gating the motors and reaching the navigator, as the
    /// daemon does.
    pub watchdog: bool,
    /// Faults injected during the mission (the watchdog's fault-injection tests).
    pub faults: Vec<Fault>,
    /// An operator's abort once the controller has completed this many turns in the mission
    /// (the robot past that many bends), as `pipebot mission abort` gives it.
    pub abort_after_turns: Option<u32>,
}

/// A fault injected during a mission.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// When the robot's true arc length reaches `at_m`, an impassable obstacle appears
    /// `ahead_m` in front of it; it clears `clear_after_s` after the robot first touches it
    /// (`None`: it stays).
    Obstacle {
        /// True arc length where it is placed, m.
        at_m: f64,
        /// Distance ahead of the robot, m.
        ahead_m: f64,
        /// Time from contact to clearing, s.
        clear_after_s: Option<f64>,
    },
    /// A slick stretch of wall of wheel–wall friction `mu` from true arc length `from_m` to
    /// `to_m` (known from the start, as a patch of biofilm is).
    Slick {
        /// Start, true arc length, m.
        from_m: f64,
        /// End, m.
        to_m: f64,
        /// Friction coefficient on it.
        mu: f64,
    },
    /// From mission time `at_s` on, encoder `wheel` reports no edges.
    EncoderDead {
        /// Mission time, s.
        at_s: f64,
        /// Wheel index, 0–2.
        wheel: usize,
    },
    /// From mission time `at_s` on, the IMU repeats its last reading.
    ImuFrozen {
        /// Mission time, s.
        at_s: f64,
    },
    /// From mission time `at_s` on, the rangefinder hears no echo.
    RangeSilent {
        /// Mission time, s.
        at_s: f64,
    },
}

impl Default for MissionOptions {
    fn default() -> Self {
        Self {
            max_s: 900.0,
            max_dwell_s: 0.0,
            kidnap: None,
            watchdog: true,
            faults: Vec::new(),
            abort_after_turns: None,
        }
    }
}

/// A kidnap (test fault): at mission time `at_s` the robot's true position jumps by `by_m`
/// along the true route ([`PhysicalPlant::teleport_to_s`]), unseen by the odometry, so that
/// the localizer's belief is suddenly wrong by that much.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kidnap {
    /// Mission time of the jump (since the mission started, after the alignment), s.
    pub at_s: f64,
    /// The jump along the true route, m (+ towards B, − back towards A).
    pub by_m: f64,
}

/// A kidnap that happened: when, and from where to where.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KidnapRecord {
    /// Mission time of the jump, s.
    pub t_s: f64,
    /// True arc length before and after the jump, m.
    pub from_true_m: f64,
    /// See `from_true_m`.
    pub to_true_m: f64,
    /// The localizer's range updates before the jump (its `stats().range_updates`).
    pub range_updates: u64,
}

/// One stop, against the truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StopSummary {
    /// Configuration index (the configuration count: B).
    pub configuration: u32,
    /// True distance past the stop mark, m (+ beyond it).
    pub position_error_m: f64,
    /// The estimate's standard deviation at the stop, m.
    pub std_m: f64,
    /// The estimate's own error at the stop (estimate − truth, in map arc length), m.
    pub estimate_error_m: f64,
    /// Whether the rangefinder saw the wall that fixes this stop (a bend's outer wall, the
    /// end cap, a T's stem) within range at the stop: an echo within 1 m beyond the stop's
    /// configuration and before the next one's start (a farther fitting's wall is not this
    /// stop's).
    pub wall_seen: bool,
    /// Simulated time of the stop, s.
    pub t_s: f64,
    /// The stop at B (the route's end), not at a configuration.
    #[serde(default)]
    pub at_b: bool,
}

impl StopSummary {
    /// The stop's name as the navigator gives it: `B` at the end, `CT3` for configuration
    /// index 2.
    pub fn label(&self) -> String {
        stop_label(self.configuration, self.at_b)
    }
}

/// A stop's name: `B` at the end, else `CT` and the configuration's number from 1.
pub fn stop_label(config_index: u32, at_b: bool) -> String {
    if at_b {
        "B".to_owned()
    } else {
        format!("CT{}", config_index.saturating_add(1))
    }
}

/// What a mission did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionSummary {
    /// The robot stopped at B.
    pub reached_b: bool,
    /// Mission time, s.
    pub duration_s: f64,
    /// True distance travelled, m.
    pub distance_m: f64,
    /// Battery energy used, Wh.
    pub energy_wh: f64,
    /// The stops.
    pub stops: Vec<StopSummary>,
    /// The mission's final state and detail.
    pub final_state: String,
    /// Published pose estimates whose true error was outside 3σ, and their count.
    pub outside_3sigma: (u64, u64),
    /// Published pose estimates in the `Lost` state (the localizer declared its position
    /// lost, whether or not it found it again).
    #[serde(default)]
    pub lost_poses: u64,
}

/// The chain, the localizer and the navigator on one plant.
pub struct MissionSim {
    /// The closed loop (plant, filter, controller).
    pub cl: ClosedLoop,
    /// The localizer.
    pub localizer: ParticleFilter,
    /// The navigator.
    pub nav: Navigator,
    odometry: WheelOdometry,
    range_period_s: f64,
    next_range_s: f64,
    config: Config,
    last_status: ControllerStatus,
    pose: PoseEstimate,
    mission_t0_s: f64,
    kidnapped: Option<KidnapRecord>,
    guard: Option<Guard>,
    range_silent: bool,
    nav_steps: u64,
    /// The world, for [`MissionSim::restart_mcu_at_a`].
    params: PhysicalPlantParams,
    /// What the controller and the attitude frame are re-based by, as in the daemon.
    mission_start: MissionStart,
    missions: u32,
    /// The probes and the transducer ([`MissionSim::with_probes`]).
    probes: Option<SimProbes>,
    /// The measurement service's core, fed as the daemon's bus would.
    measurement: Option<MeasurementCore>,
    measurement_generation: u64,
    measurement_status_ns: u64,
    probe_readings: Vec<ProbeReading>,
    pressure_samples: Vec<PressureSample>,
    /// The measurements of the last run, with the truth.
    pub measurements: Vec<MeasurementRecord>,
    /// The dwells of the last run.
    pub dwells: Vec<DwellRecord>,
}

/// The localizer the daemon builds for a mission on `route` (its route loader's `prepare`).
fn localizer_for(route: RouteMap, config: &Config) -> ParticleFilter {
    ParticleFilter::new(
        route,
        &config.localizer,
        pipebot_plant::sensors::HCSR04_HALF_ANGLE_DEG.to_radians(),
        config.sonar.max_range_m,
    )
}

impl MissionSim {
    /// A mission on `params.route` (the robot's map; the plant drives `params`' true network).
    pub fn new(config: &Config, params: PhysicalPlantParams) -> Self {
        let route = params.route.clone();
        let cl = ClosedLoop::new(config, params.clone());
        let localizer = localizer_for(route, config);
        Self {
            cl,
            localizer,
            nav: Navigator::new(&config.mission, &config.robot),
            odometry: WheelOdometry::from_robot(&config.robot),
            range_period_s: f64::from(config.sonar.period_ms) * 1e-3,
            next_range_s: 0.0,
            config: config.clone(),
            last_status: ControllerStatus::default(),
            pose: PoseEstimate::default(),
            mission_t0_s: 0.0,
            kidnapped: None,
            guard: None,
            range_silent: false,
            nav_steps: 0,
            params,
            mission_start: MissionStart::default(),
            missions: 0,
            probes: None,
            measurement: None,
            measurement_generation: 0,
            measurement_status_ns: 0,
            probe_readings: Vec::new(),
            pressure_samples: Vec::new(),
            measurements: Vec::new(),
            dwells: Vec::new(),
        }
    }

    /// Fits the probes of `[probes]` in `opts`' water, with the measurement core fed by them
    /// and the navigator waiting on it (`probes.enabled`), as the daemon runs them.
    pub fn with_probes(mut self, opts: &ProbeOptions) -> Self {
        let p = &self.config.probes;
        self.nav
            .set_wait_for_measurement(p.enabled, p.settle_timeout_s + 5.0);
        self.measurement = Some(MeasurementCore::new(MeasurementParams::from_config(p)));
        self.probes = Some(SimProbes::new(&self.config, opts));
        self
    }

    /// The probes ([`MissionSim::with_probes`]).
    pub fn probes(&self) -> Option<&SimProbes> {
        self.probes.as_ref()
    }

    /// The measurement core ([`MissionSim::with_probes`]).
    pub fn measurement(&self) -> Option<&MeasurementCore> {
        self.measurement.as_ref()
    }

    /// The probes' readings and the pressure of this control step, into the measurement.
    fn step_probes(&mut self, t_ns: u64) {
        let Some(p) = &mut self.probes else { return };
        let s = self.cl.plant().state().s_m;
        let kpa = self.cl.plant().line_pressure_kpa();
        let (readings, samples) = (&mut self.probe_readings, &mut self.pressure_samples);
        p.step(t_ns, s, kpa, |r| readings.push(r), |x| samples.push(x));
        if let Some(core) = &mut self.measurement {
            for r in self.probe_readings.drain(..) {
                core.on_reading(&r);
            }
            for x in self.pressure_samples.drain(..) {
                core.on_pressure(&x);
            }
        }
    }

    /// The navigator's outputs to the measurement, its results and status back (as the bus
    /// would carry them: the status on a change and every second).
    fn step_measurement(&mut self, out: &pipebot_navigator::NavOutput, t_ns: u64) {
        if let Some(m) = out.measure {
            if m.started == 1 {
                self.dwells.push(DwellRecord {
                    config_index: m.config_index,
                    start_ns: m.header.stamp_ns,
                    dwelt_s: f64::NAN,
                    dwell_s: m.dwell_s,
                    measure: !m.measure.as_str().is_empty(),
                });
            } else if let Some(d) = self
                .dwells
                .last_mut()
                .filter(|d| d.config_index == m.config_index && d.dwelt_s.is_nan())
            {
                d.dwelt_s = m.header.stamp_ns.saturating_sub(d.start_ns) as f64 * 1e-9;
            }
        }
        let (Some(core), Some(probes)) = (&mut self.measurement, &self.probes) else {
            return;
        };
        core.on_mission(&out.status);
        if let Some(m) = out.measure {
            core.on_measure(&m, &probes.calibrations, NOW_UNIX_S);
        }
        core.tick(t_ns);
        let plant = self.cl.plant();
        while let Some(m) = core.pop_measurement() {
            let s = plant.state().s_m;
            self.measurements.push(MeasurementRecord {
                measurement: m,
                water: probes.water_at(s),
                line_kpa: plant.line_pressure_kpa(),
                true_map_m: map_truth_m(plant),
                true_s_m: s,
            });
        }
        if core.generation() != self.measurement_generation
            || t_ns.saturating_sub(self.measurement_status_ns) >= 1_000_000_000
        {
            self.measurement_generation = core.generation();
            self.measurement_status_ns = t_ns;
            self.nav.on_measurement_status(&core.status(t_ns));
        }
    }

    /// The virtual MCU restarted with the robot back at A, between two missions of one
    /// daemon ([`ClosedLoop::restart_mcu`]): the plant is a fresh one of the same world; the
    /// robot's code — controller, attitude filter, navigator, watchdog — runs on.
    pub fn restart_mcu_at_a(&mut self) {
        self.cl.restart_mcu(PhysicalPlant::new(self.params.clone()));
    }

    /// Missions run so far on this simulation.
    pub fn missions(&self) -> u32 {
        self.missions
    }

    /// New missions the controller and the attitude frame were re-based for.
    pub fn mission_starts(&self) -> u64 {
        self.mission_start.starts
    }

    /// Navigation steps (estimate + navigator, at `localizer.rate_hz`) so far: what the
    /// navigator saw changes only when this does.
    pub fn navigation_steps(&self) -> u64 {
        self.nav_steps
    }

    /// The last pose estimate.
    pub fn pose(&self) -> &PoseEstimate {
        &self.pose
    }

    /// Time since the mission started (after the alignment), s.
    pub fn mission_time_s(&self) -> f64 {
        self.cl.time_s() - self.mission_t0_s
    }

    /// The watchdog of the last run (with [`MissionOptions::watchdog`]).
    pub fn guard(&self) -> Option<&Guard> {
        self.guard.as_ref()
    }

    /// The kidnap of [`MissionOptions::kidnap`], once it happened.
    pub fn kidnapped(&self) -> Option<KidnapRecord> {
        self.kidnapped
    }

    fn range_sample(&self, t_ns: u64) -> RangeSample {
        let p = self.cl.plant();
        let so = &self.config.sonar;
        let mut s = RangeSample {
            min_range_m: so.min_range_m as f32,
            max_range_m: so.max_range_m as f32,
            field_of_view_rad: (2.0 * pipebot_plant::sensors::HCSR04_HALF_ANGLE_DEG).to_radians()
                as f32,
            sound_speed_m_s: 343.0,
            sensor: RangeSensor::Hcsr04.into(),
            ..RangeSample::default()
        };
        s.header.stamp_ns = t_ns;
        match p.range_ahead_m().filter(|_| !self.range_silent) {
            Some(r) if r >= so.min_range_m && r <= so.max_range_m => {
                s.range_m = r as f32;
                s.status = RangeStatus::Valid.into();
            }
            Some(r) if r < so.min_range_m => {
                s.range_m = f32::NAN;
                s.status = RangeStatus::OutOfRange.into();
            }
            _ => {
                s.range_m = f32::NAN;
                s.status = RangeStatus::NoEcho.into();
            }
        }
        s
    }

    /// Aligns, starts the mission on the map and runs it to its end (or `opts.max_s`).
    ///
    /// # Panics
    /// When the navigator refuses the route (a test setup error).
    pub fn run(
        &mut self,
        opts: &MissionOptions,
        mut observe: impl FnMut(&MissionSim),
    ) -> MissionSummary {
        assert!(
            self.cl.align_held(3.0, 0.0, 0.0),
            "attitude filter did not align"
        );
        let route = self.cl.plant().map_route().clone();
        let start = StartPipe::of(Some(&route));
        // One navigator for every mission of this simulation, as the daemon has one: each
        // start is a new mission id.
        self.nav.set_max_dwell_s(if opts.max_dwell_s > 0.0 {
            opts.max_dwell_s
        } else {
            self.config.mission.max_dwell_s
        });
        let t0 = self.cl.time_s();
        self.mission_t0_s = t0;
        self.kidnapped = None;
        // The daemon's route loader builds a localizer on the started route, and the
        // navigation thread takes fresh odometry with it.
        self.localizer = localizer_for(route.clone(), &self.config);
        self.odometry = WheelOdometry::from_robot(&self.config.robot);
        self.nav
            .start(route, (t0 * 1e9) as u64)
            .expect("the navigator accepts the map");
        self.missions += 1;
        // The mission's status reaches the controller and the driver thread: a new mission
        // re-bases both, by the code the daemon runs (the estimate is valid: aligned above).
        if self.mission_start.on_status(&self.nav.status()) {
            self.cl.controller.new_mission();
            self.cl.filter.rebase_on_start_pipe(start.inclination_rad);
        }
        self.odometry
            .delta_from_angles(self.cl.encoder_angles_rad());
        self.next_range_s = t0;
        let s0 = self.cl.plant().state().s_m;
        let soc0 = self.cl.plant().state().soc;
        let (mut energy_j, mut distance) = (0.0, 0.0);
        let mut last_s = s0;
        let mut stops = Vec::new();
        let (mut outside, mut poses, mut lost_poses) = (0u64, 0u64, 0u64);
        let dt = 1.0 / self.config.control.rate_hz;
        let nav_period_s = 1.0 / self.config.localizer.rate_hz;
        let mut next_nav_s = t0;
        // One watchdog for every mission, as the daemon has one (a new mission id clears what
        // the last mission left in it).
        if !opts.watchdog {
            self.guard = None;
        } else if self.guard.is_none() {
            let mut g = Guard::new(&self.config);
            g.start((t0 * 1e9) as u64);
            self.guard = Some(g);
        }
        if let Some(g) = &mut self.guard {
            // The mission is under way from the first control step (the watchdog arms the
            // motors only while one is): in the daemon its status is on the bus before the
            // robot moves; here the first navigation step comes after the first control step.
            g.on_mission(&self.nav.status());
        }
        self.range_silent = false;
        self.measurements.clear();
        self.dwells.clear();
        let mut faults = FaultState::new(&opts.faults);
        let turns0 = self.cl.controller.status().frame_turns;
        for f in &opts.faults {
            if let Fault::Slick { from_m, to_m, mu } = *f {
                self.cl.plant_mut().add_slick_patch(from_m, to_m, mu);
            }
        }
        while self.cl.time_s() - t0 < opts.max_s {
            let rec = self.cl.control_step();
            self.last_status = rec.output.status;
            let t = self.cl.time_s();
            faults.apply(self, t - t0);
            if let Some(n) = opts.abort_after_turns
                && self.cl.controller.status().frame_turns.wrapping_sub(turns0) >= n
                && self.nav.abort((t * 1e9).round() as u64).is_ok()
            {
                // The navigator's next step holds the robot where it is and the run ends.
            }
            if let Some(g) = &mut self.guard {
                g.on_control(&self.cl, &rec.output.command, &rec.output.status);
            }
            if let Some(k) = opts.kidnap
                && self.kidnapped.is_none()
                && t - t0 >= k.at_s
            {
                // Between two control steps, as a jump would be: the odometry of this step is
                // taken at the new place and shows nothing.
                let from = self.cl.plant().state().s_m;
                self.cl.plant_mut().teleport_to_s(from + k.by_m);
                self.kidnapped = Some(KidnapRecord {
                    t_s: t - t0,
                    from_true_m: from,
                    to_true_m: self.cl.plant().state().s_m,
                    range_updates: self.localizer.stats().range_updates,
                });
                // The travelled distance counts real motion only.
                last_s = self.cl.plant().state().s_m;
            }
            let t_ns = (t * 1e9).round() as u64;
            self.step_probes(t_ns);
            let st = *self.cl.plant().state();
            energy_j += st.battery_v * st.battery_current_a * dt;
            distance += (st.s_m - last_s).abs();
            last_s = st.s_m;
            if let Some(d) = self
                .odometry
                .delta_from_angles(self.cl.encoder_angles_rad())
            {
                self.localizer.predict(d, t_ns);
            }
            if t >= self.next_range_s {
                self.next_range_s += self.range_period_s;
                let r = self.range_sample(t_ns);
                self.localizer.update_range(&r);
                if let Some(g) = &mut self.guard {
                    g.on_range(&r);
                }
            }
            if let Some(g) = &mut self.guard
                && let Some(safety) = g.step(t_ns, &mut self.cl)
            {
                self.nav.on_safety(&safety);
            }
            // The navigation thread's step (`localizer.rate_hz`): as in the daemon, the
            // filter has taken every report in stamp order; one estimate and one navigator
            // step.
            if t + 0.5 * dt < next_nav_s {
                observe(self);
                continue;
            }
            next_nav_s += nav_period_s;
            self.nav_steps += 1;
            self.pose = self.localizer.estimate_wall_relative();
            if let Some(g) = &mut self.guard {
                g.on_pose(&self.pose);
            }
            let truth_map = map_truth_m(self.cl.plant());
            poses += 1;
            lost_poses += u64::from(self.pose.state.get() == Some(LocalizerState::Lost));
            if (self.pose.arc_length_m - truth_map).abs() > 3.0 * self.pose.std_m {
                outside += 1;
            }
            let out = self.nav.step(&self.pose, &self.last_status, t_ns);
            self.cl.nav = out.nav;
            self.step_measurement(&out, t_ns);
            if let Some(g) = &mut self.guard {
                g.on_mission(&out.status);
            }
            if let Some(m) = out.measure
                && m.started == 1
            {
                stops.push(stop_summary(
                    self.cl.plant(),
                    m.config_index,
                    &self.pose,
                    self.config.sonar.max_range_m,
                    t - t0,
                ));
            }
            observe(self);
            if matches!(
                self.nav.state(),
                MissionState::Completed
                    | MissionState::Failed
                    | MissionState::Aborted
                    | MissionState::Returned
            ) {
                break;
            }
        }
        let status = self.nav.status();
        let _ = (energy_j, distance);
        // A kidnap's jump is no distance travelled.
        let jump = self.kidnapped.map_or(0.0, |k| k.to_true_m - k.from_true_m);
        MissionSummary {
            reached_b: self.nav.state() == MissionState::Completed,
            duration_s: self.cl.time_s() - t0,
            distance_m: self.cl.plant().state().s_m - s0 - jump,
            energy_wh: energy_used_wh(self.cl.plant(), soc0),
            stops,
            final_state: format!("{:?}: {}", self.nav.state(), status.detail.as_str()),
            outside_3sigma: (outside, poses),
            lost_poses,
        }
    }
}

/// The robot's true position in map arc length, as the navigator needs it: the map's start of
/// the next configuration minus the true distance to it (the map's straights are off, the
/// configurations themselves are where the walls are); inside a configuration, its map start
/// plus the true distance into it (configurations are standard parts, their length the map's:
/// measured from the next one instead, the position would carry the error of the straight
/// after it, a jump of centimetres at the configuration's start); past the last one, B's end.
pub fn map_truth_m(plant: &PhysicalPlant) -> f64 {
    let s = plant.state().s_m;
    let starts = plant.true_configuration_starts_m();
    let map = plant.map_route();
    for (k, c) in map.configurations().enumerate() {
        let Some(&ts) = starts.get(k) else { break };
        if s < ts {
            return c.start_m() - (ts - s);
        }
        if s < ts + (c.end_m() - c.start_m()) {
            return c.start_m() + (s - ts);
        }
    }
    map.total_length_m() - (plant.true_route().total_length_m() - s)
}

/// A stop against the truth: the true distance past the stop mark of configuration
/// `config_index` (the configuration count: B), with the estimate at the stop.
pub fn stop_summary(
    plant: &PhysicalPlant,
    config_index: u32,
    pose: &PoseEstimate,
    max_range_m: f64,
    t_s: f64,
) -> StopSummary {
    let k = config_index as usize;
    let s = plant.state().s_m;
    let starts = plant.true_configuration_starts_m();
    let route = plant.map_route();
    let at_b = k >= route.configuration_count();
    let (mark_true, stop_d) = match (starts.get(k), route.configurations().nth(k)) {
        (Some(&ts), Some(c)) => {
            let d = c.action().stop_distance_m;
            (ts - d, d)
        }
        _ => {
            let d = route.end().action.stop_distance_m;
            (plant.true_route().total_length_m() - d, d)
        }
    };
    let range = plant.range_truth_m();
    // The wall that fixes the stop is its own configuration's (or the straight's right after
    // it): an echo from beyond the next configuration's start is that one's wall, whose
    // distance carries the map's error on the straight between (a tee passed straight on
    // shows the sonar the fitting after it: world 911's CT2, 37 mm off with "a wall in view"
    // 1.3 m ahead that was CT3's).
    let next_wall_true_m = if at_b {
        f64::INFINITY
    } else {
        starts
            .get(k + 1)
            .copied()
            .unwrap_or_else(|| plant.true_route().total_length_m())
    };
    StopSummary {
        configuration: config_index,
        position_error_m: s - mark_true,
        std_m: pose.std_m,
        estimate_error_m: pose.arc_length_m - map_truth_m(plant),
        wall_seen: range
            .is_some_and(|r| r <= max_range_m && r < stop_d + 1.0 && s + r < next_wall_true_m),
        t_s,
        at_b,
    }
}

/// Battery energy used since the state of charge was `soc0`, Wh (charge × nominal voltage).
pub fn energy_used_wh(plant: &PhysicalPlant, soc0: f64) -> f64 {
    let b = &plant.params().battery;
    (soc0 - plant.state().soc) * b.capacity_ah * b.nominal_v
}

/// Where the injected faults stand during a run.
struct FaultState {
    faults: Vec<(Fault, bool)>,
    /// An obstacle placed (its true arc length) and when the robot first touched it.
    obstacle: Option<(f64, Option<f64>)>,
}

impl FaultState {
    fn new(faults: &[Fault]) -> Self {
        Self {
            faults: faults.iter().map(|&f| (f, false)).collect(),
            obstacle: None,
        }
    }

    /// Applies what is due at mission time `t` (s).
    fn apply(&mut self, sim: &mut MissionSim, t: f64) {
        let s = sim.cl.plant().state().s_m;
        for (f, done) in &mut self.faults {
            if *done {
                continue;
            }
            match *f {
                Fault::Obstacle { at_m, ahead_m, .. } if s >= at_m => {
                    sim.cl.plant_mut().block_ahead(ahead_m);
                    self.obstacle = Some((s + ahead_m, None));
                    *done = true;
                }
                Fault::EncoderDead { at_s, wheel } if t >= at_s => {
                    sim.cl.faults.encoder_dead[wheel] = true;
                    *done = true;
                }
                Fault::ImuFrozen { at_s } if t >= at_s => {
                    sim.cl.faults.imu_frozen = true;
                    *done = true;
                }
                Fault::RangeSilent { at_s } if t >= at_s => {
                    sim.range_silent = true;
                    *done = true;
                }
                Fault::Slick { .. } => *done = true,
                _ => {}
            }
        }
        // A transient obstacle clears a set time after the robot first touched it.
        let clear_after = self.faults.iter().find_map(|(f, _)| match *f {
            Fault::Obstacle { clear_after_s, .. } => clear_after_s,
            _ => None,
        });
        if let Some((face, touched)) = &mut self.obstacle {
            if touched.is_none() && *face - s < 0.01 {
                *touched = Some(t);
            }
            if let (Some(t_touch), Some(after)) = (*touched, clear_after)
                && t - t_touch >= after
            {
                sim.cl.plant_mut().clear_blocks();
                self.obstacle = None;
            }
        }
    }
}
