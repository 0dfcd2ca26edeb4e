//! `pipebot-node`: the robot's real-time node, where the layers meet: the serial link, the
//! device drivers, the attitude filter and the motion controller composed in one thread.
//!
//! One real-time thread owns the serial port ([`pipebot_link::SerialLink`]) and runs the device
//! drivers back to back on every wake-up (docs/architecture.md, latency budget): an IMU frame is decoded,
//! published and, with the controller in this thread (the default), answered with a motor
//! frame in the same wake-up. The drivers are sans-IO state machines; this crate routes frames to
//! them, sends what they queue, applies the motor commands and safety states from the bus to
//! the motor driver, and publishes `pipebot/imu`, `pipebot/range`, `pipebot/wheels` and
//! `pipebot/link`. The attitude filter runs right behind the IMU driver on the same wake-up
//! and publishes `pipebot/attitude`; with [`McuNode::with_controller`] the motion controller
//! runs right behind it ([`pipebot_controller::ControllerService`]) and its motor command goes
//! out through the safety gate in the same wake-up — handed to the motor driver directly, and
//! the wake-up's IMU sample, attitude, command and controller status published only once the
//! motor frame is written, so the bus's per-subscriber deliveries (every diagnostic tool and
//! the recorder add one) are not on the way from the IMU to the motors.
//!
//! The per-frame path allocates nothing and logs nothing: failures are counted
//! ([`NodeCounters`]) and state changes are logged.
#![warn(missing_docs)]

mod probes;

use std::time::{Duration, Instant};

use nalgebra::{Quaternion, UnitQuaternion};
use pipebot_attitude::{MahonyConfig, MahonyFilter, WheelBiasStats, WheelGeometry};
use pipebot_bmi160::{Bmi160, Bmi160Options, Bmi160State};
use pipebot_bus::{Bus, BusError, Publisher, Subscriber};
use pipebot_config::Config;
use pipebot_controller::{ControllerService, MissionStart, StartPipe};
use pipebot_link::{LinkCtx, LinkEvent, SerialLink};
use pipebot_motor::{MotorDriver, MotorDriverConfig, MotorState};
use pipebot_msgs::{
    Attitude, ControllerStatus, ImuSample, LinkState, LinkStats, MissionStatus, MotorCommand,
    RangeSample, SafetyState, WheelState, source, topics,
};
use pipebot_range::{Hcsr04, RangeSensor};
use pipebot_wire::{Message, MessageType, Nack, Outbox};

pub use probes::{MAX_REQUESTS, ProbeCounters, REQUEST_TIMEOUT_NS};

/// The serial link crate this driver thread runs on (its sans-IO core, counters and
/// sequence-gap count), for tests and tools that drive an MCU without the whole node.
pub use pipebot_link;

/// Longest the thread sleeps without a frame, so timers, the safety gate and the heartbeat run.
pub const TICK: Duration = Duration::from_millis(5);
/// Period of `pipebot/link` samples (also sent on every link state change).
pub const LINK_STATS_PERIOD: Duration = Duration::from_secs(1);

/// Failures on the driver thread's hot path, counted instead of logged.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct NodeCounters {
    /// Samples that could not be published.
    pub publish_failures: u64,
    /// Messages the drivers queued that the link refused (not up, tx buffer full).
    pub send_failures: u64,
    /// Nacks for message types no driver owns.
    pub unrouted_nacks: u64,
    /// Frames of a type no driver consumes.
    pub unrouted_frames: u64,
    /// Pipe-frame turns the attitude filter was re-based by (bends passed).
    pub frame_turns: u32,
    /// Turns a controller in another process completed that the filter never saw (its status
    /// jumped by more than one turn): the filter was re-based by the last only.
    pub frame_turns_skipped: u64,
    /// Controller statuses whose turn was not a unit rotation (not applied).
    pub frame_turns_invalid: u64,
    /// Motor commands, safety states and navigator commands refused because a process other
    /// than the daemon published them (they never reach a motor frame).
    pub refused_foreign: u64,
    /// New missions the attitude filter's pipe frame was re-based on the start pipe for.
    pub mission_rebases: u64,
    /// The water-quality probes and the line pressure.
    pub probes: ProbeCounters,
    /// The attitude filter's windows of wheel angles against the gyro (the bias about y and
    /// z learnt while driving).
    pub wheel_bias: WheelBiasStats,
}

/// The device drivers and their publishers: everything the link's event handler touches.
struct Devices {
    imu: Bmi160,
    attitude: MahonyFilter,
    attitude_pub: Publisher<Attitude>,
    range: Hcsr04,
    motor: MotorDriver,
    imu_pub: Publisher<ImuSample>,
    range_pub: Publisher<RangeSample>,
    wheels_pub: Publisher<WheelState>,
    control: Option<ControllerService>,
    counters: NodeCounters,
    /// Read time of the bytes that delivered the last IMU burst of this wake-up, ns.
    imu_rx_ns: Option<u64>,
    /// With the controller in this thread: the IMU sample and attitude of this wake-up,
    /// published once the motor frame is written (see [`McuNode::step`]).
    pending_imu: Option<ImuSample>,
    pending_attitude: Option<Attitude>,
    /// The pipe the robot starts each mission in (the frame every mission is re-based on).
    start: StartPipe,
    /// A new mission started: the pipe frame is re-based on `start` at the next valid
    /// estimate (after an MCU restart the filter re-aligns first, its yaw reset).
    rebase_pending: bool,
    mission: MissionStart,
    /// The EZO circuits, the pressure transducer and the probe commands.
    probes: probes::Probes,
}

/// Where the driver thread's time goes, for the latency benchmark
/// (`cargo bench -p pipebot-node --bench latency`); off in the daemon ([`McuNode::enable_probe`]).
/// Recording is allocation-free (fixed histograms, values saturate at 10 s).
#[derive(Debug, Clone)]
pub struct ChainProbe {
    /// IMU burst's bytes read → its motor frame's bytes written, in one wake-up, ns.
    pub chain_ns: hdrhistogram::Histogram<u64>,
    /// |interval between wake-ups that delivered IMU bursts − the nominal period|, ns: the
    /// control loop's period jitter (two bursts read at once count as one late and one early).
    pub jitter_ns: hdrhistogram::Histogram<u64>,
    nominal_ns: u64,
    last_rx_ns: Option<u64>,
}

impl ChainProbe {
    /// A probe for a loop whose nominal period is `nominal_ns` (the IMU's ODR).
    pub fn new(nominal_ns: u64) -> Self {
        let h = || {
            hdrhistogram::Histogram::new_with_bounds(1, 10_000_000_000, 3)
                .expect("static histogram bounds are valid")
        };
        Self {
            chain_ns: h(),
            jitter_ns: h(),
            nominal_ns,
            last_rx_ns: None,
        }
    }

    /// Clears the histograms (after a warm-up).
    pub fn reset(&mut self) {
        self.chain_ns.reset();
        self.jitter_ns.reset();
        self.last_rx_ns = None;
    }

    fn record(&mut self, rx_ns: u64, written_ns: u64) {
        self.chain_ns
            .saturating_record(written_ns.saturating_sub(rx_ns).max(1));
        if let Some(last) = self.last_rx_ns {
            let dt = rx_ns.saturating_sub(last);
            self.jitter_ns
                .saturating_record(dt.abs_diff(self.nominal_ns).max(1));
        }
        self.last_rx_ns = Some(rx_ns);
    }
}

impl Devices {
    fn on_event(&mut self, event: LinkEvent<'_>, ctx: &mut LinkCtx<'_>) {
        match event {
            LinkEvent::Up { hello, reset } => {
                tracing::info!(
                    boot = hello.boot_count,
                    reset,
                    firmware = %String::from_utf8_lossy(hello.firmware_id_bytes()),
                    "MCU up; configuring the devices"
                );
                self.imu.on_link_up(ctx.now_ns, ctx.outbox);
                self.range.on_link_up(ctx.now_ns, ctx.outbox);
                self.motor.on_link_up(ctx.now_ns, ctx.outbox);
                self.probes
                    .on_link_up(ctx.now_ns, ctx.outbox, &mut self.counters);
            }
            LinkEvent::Down { reason } => {
                tracing::warn!("MCU link down: {reason}; motors count as stopped");
                self.imu.on_link_down();
                self.range.on_link_down();
                self.motor.on_link_down();
                self.probes.on_link_down(ctx.now_ns, &mut self.counters);
            }
            LinkEvent::Frame { frame, .. } => match &frame.msg {
                Message::ImuBurst(b) => {
                    self.imu_rx_ns = Some(ctx.now_ns);
                    if let Some(s) = self.imu.on_imu_burst(b, frame.time_us, ctx.clock) {
                        let mut a = self.estimate(&s);
                        // The count wraps like the message's 16 bits.
                        a.frame_turns = self.counters.frame_turns as u16;
                        if self.control.is_some() {
                            // Held until the motor frame is out; an older one of the same
                            // wake-up (bursts read together) goes out now, in order.
                            if let Some(old) = self.pending_imu.replace(s) {
                                publish(&mut self.imu_pub, old, &mut self.counters);
                            }
                            if let Some(old) = self.pending_attitude.replace(a) {
                                publish(&mut self.attitude_pub, old, &mut self.counters);
                            }
                        } else {
                            publish(&mut self.imu_pub, s, &mut self.counters);
                            publish(&mut self.attitude_pub, a, &mut self.counters);
                        }
                        if let Some(c) = self.control.as_mut()
                            && let Some(turn) = c.on_attitude(&s, &a, ctx.now_ns)
                        {
                            // A bend passed: the filter's pipe frame follows it (the next
                            // estimate's turn count tells the controller).
                            self.attitude.turn_pipe_frame(&turn);
                            self.counters.frame_turns = self.counters.frame_turns.wrapping_add(1);
                        }
                    }
                }
                Message::I2cReadReply(r) => self.imu.on_i2c_read_reply(r, ctx.now_ns, ctx.outbox),
                Message::I2cWriteReply(r) => self.imu.on_i2c_write_reply(r, ctx.now_ns, ctx.outbox),
                Message::SonarEcho(e) => {
                    let s = self.range.on_echo(e, ctx.clock);
                    publish(&mut self.range_pub, s, &mut self.counters);
                }
                Message::EncoderCounts(c) => {
                    let s = self.motor.on_encoder_counts(c, frame.time_us, ctx.clock);
                    // The attitude filter's rest detector must know the wheels turn: at a
                    // steady speed the IMU alone cannot tell driving from rest.
                    self.attitude
                        .note_wheel_speeds(s.header.stamp_ns, s.speed_rad_s.map(f64::from));
                    // …and the angles tell it the body's turn about y and z: the gyro bias
                    // there, while the robot drives.
                    self.attitude
                        .note_wheel_angles(s.header.stamp_ns, s.angle_rad.map(f64::from));
                    publish(&mut self.wheels_pub, s, &mut self.counters);
                    if let Some(ctl) = self.control.as_mut() {
                        ctl.on_wheels(&s);
                    }
                }
                Message::Status(s) => self.motor.on_status(s),
                Message::I2cRawResult(r) => {
                    self.probes
                        .on_raw_result(r, ctx.now_ns, ctx.outbox, &mut self.counters);
                }
                Message::AnalogSample(s) => self.probes.on_analog(s, ctx.clock, &mut self.counters),
                Message::Nack(n) => self.on_nack(n, ctx.now_ns, ctx.outbox),
                _ => self.counters.unrouted_frames += 1,
            },
        }
    }

    /// Routes a nack to the driver that sent the refused message.
    fn on_nack(&mut self, nack: &Nack, now_ns: u64, out: &mut Outbox) {
        match MessageType::from_code(nack.ref_type) {
            Some(
                MessageType::I2cRead
                | MessageType::I2cWrite
                | MessageType::ImuStreamStart
                | MessageType::ImuStreamStop,
            ) => self.imu.on_nack(nack, now_ns, out),
            Some(MessageType::SonarConfigure) => self.range.on_nack(nack, now_ns, out),
            Some(
                MessageType::MotorSet
                | MessageType::EncoderConfigure
                | MessageType::StatusConfigure,
            ) => self.motor.on_nack(nack, now_ns, out),
            Some(
                MessageType::I2cRawWrite | MessageType::I2cRawRead | MessageType::AnalogConfigure,
            ) => self.probes.on_nack(nack, &mut self.counters),
            _ => self.counters.unrouted_nacks += 1,
        }
    }
}

impl Devices {
    /// A controller in another process published `status`: re-bases the attitude filter by
    /// its last turn when that turn is new here (once per turn, whichever status carries it).
    fn on_controller_status(&mut self, status: &ControllerStatus) {
        let ahead = status.frame_turns.wrapping_sub(self.counters.frame_turns);
        // Behind (a restarted controller counting afresh; it takes over the filter's count
        // from the estimates) or the same: nothing to do.
        if ahead == 0 || ahead >= 1 << 31 {
            return;
        }
        let [w, x, y, z] = status.frame_turn_wxyz;
        let q = Quaternion::new(w, x, y, z);
        if !(q.coords.iter().all(|v| v.is_finite()) && (q.norm() - 1.0).abs() < 1e-6) {
            self.counters.frame_turns_invalid += 1;
            return;
        }
        self.counters.frame_turns_skipped += u64::from(ahead - 1);
        self.attitude
            .turn_pipe_frame(&UnitQuaternion::new_unchecked(q));
        self.counters.frame_turns = status.frame_turns;
    }

    /// The navigator's status: a new mission's start makes the pipe frame re-based on the
    /// start pipe at the next valid estimate.
    fn on_mission_status(&mut self, status: &MissionStatus) {
        if self.mission.on_status(status) {
            self.rebase_pending = true;
        }
    }

    /// The attitude filter's estimate of IMU sample `s`; then a re-base pending for a new
    /// mission is made if the estimate is valid. After the estimate, not before: the first
    /// sample after an MCU restart is the one that finds the gap and restarts the alignment
    /// (the yaw back to 0), and a re-base on the still-valid estimate before it took the yaw
    /// the alignment was about to drop. The sample's own estimate is in the old frame: the
    /// robot is at rest at A, waiting for the mission to start.
    fn estimate(&mut self, s: &ImuSample) -> Attitude {
        let a = self.attitude.update(s);
        self.rebase_if_pending();
        a
    }

    /// Re-bases the pipe frame for a new mission once the estimate is valid.
    fn rebase_if_pending(&mut self) {
        if self.rebase_pending && self.attitude.is_valid() {
            self.attitude
                .rebase_on_start_pipe(self.start.inclination_rad);
            self.rebase_pending = false;
            self.counters.mission_rebases += 1;
        }
    }

    /// Publishes what the wake-up held back for the motor frame's sake.
    fn publish_pending(&mut self) {
        if let Some(s) = self.pending_imu.take() {
            publish(&mut self.imu_pub, s, &mut self.counters);
        }
        if let Some(a) = self.pending_attitude.take() {
            publish(&mut self.attitude_pub, a, &mut self.counters);
        }
        if let Some(c) = self.control.as_mut() {
            c.publish_pending();
        }
    }
}

/// The disarmed safety state [`McuNode::hold_brake`] feeds the motor driver every step.
fn held_brake(now_ns: u64) -> SafetyState {
    let mut s = SafetyState {
        armed: 0,
        mode: pipebot_msgs::SafetyMode::SafeStop.into(),
        ..Default::default()
    };
    s.header.stamp_ns = now_ns;
    s
}

fn publish<T: pipebot_msgs::BusMessage>(
    p: &mut Publisher<T>,
    sample: T,
    counters: &mut NodeCounters,
) {
    if p.publish(sample).is_err() {
        counters.publish_failures += 1;
    }
}

/// The driver thread's state: the link, the drivers, the bus ports.
pub struct McuNode {
    link: SerialLink,
    devices: Devices,
    /// Commands of a controller in another thread or process (`None`: it runs here).
    commands: Option<Subscriber<MotorCommand>>,
    /// That controller's status, for the pipe-frame turns (`None`: it runs here).
    controller_status: Option<Subscriber<ControllerStatus>>,
    safety: Subscriber<SafetyState>,
    /// The navigator's status: a new mission re-bases the pipe frame.
    mission_sub: Subscriber<MissionStatus>,
    link_pub: Publisher<LinkStats>,
    outbox: Outbox,
    next_tick: Instant,
    next_stats: Instant,
    last_state: Option<LinkState>,
    last_imu_state: Option<Bmi160State>,
    last_motor_state: Option<MotorState>,
    probe: Option<Box<ChainProbe>>,
    /// Set by [`McuNode::hold_brake`]: the motors stay braked whatever comes in.
    brake_held: bool,
}

/// Why the driver thread could not start.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// A bus port could not be opened.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The link could not be set up (its runtime).
    #[error(transparent)]
    Link(#[from] pipebot_link::LinkError),
    /// The IMU configuration is not usable.
    #[error("imu: {0}")]
    Imu(#[from] pipebot_bmi160::Bmi160ConfigError),
    /// The controller could not start.
    #[error("controller: {0}")]
    Controller(#[from] pipebot_controller::ServiceError),
    /// The probes' configuration is not usable (`[probes]`).
    #[error("probes: {0}")]
    Probes(String),
}

impl McuNode {
    /// Builds the driver thread's state on `bus` (call on the thread that will run it: bus
    /// ports are bound to their thread).
    pub fn new(bus: &Bus, config: &Config) -> Result<Self, NodeError> {
        Self::build(bus, config, None)
    }

    /// As [`McuNode::new`] with the motion controller in the thread, set up for the pipe the
    /// robot starts in (the attitude's pipe frame gets its inclination). The controller is
    /// then the one publisher of `pipebot/motor/cmd`.
    pub fn with_controller(
        bus: &Bus,
        config: &Config,
        start: StartPipe,
    ) -> Result<Self, NodeError> {
        Self::build(bus, config, Some(start))
    }

    fn build(bus: &Bus, config: &Config, start: Option<StartPipe>) -> Result<Self, NodeError> {
        let link = SerialLink::new(&config.link)?;
        let imu = Bmi160::new(&config.imu, Bmi160Options::default())?;
        let range = Hcsr04::new(&config.sonar);
        let motor = MotorDriver::new(
            &config.motor,
            &config.robot,
            &MotorDriverConfig {
                status_hz: config.link.status_hz,
                ..MotorDriverConfig::default()
            },
        );
        let mut attitude = MahonyFilter::new(MahonyConfig::from_config(config));
        let control = match start {
            Some(start) => {
                attitude.set_pipe_frame(start.inclination_rad, 0.0);
                // The wheels read the body's turn rates at the start pipe's wall.
                attitude.set_wheel_geometry(Some(WheelGeometry {
                    contact_radius_m: 0.5 * start.diameter_m,
                    wheel_radius_m: config.robot.wheel_radius_m,
                    angles_rad: pipebot_controller::steering::WHEEL_ANGLES_RAD,
                }));
                let mut c = ControllerService::new(bus, config, start)?;
                c.defer_publishing();
                Some(c)
            }
            None => None,
        };
        let commands = match control {
            Some(_) => None,
            // Only the daemon's controller moves the wheels.
            None => Some(bus.subscriber(&topics::MOTOR_CMD)?.only_from_daemon(bus)),
        };
        let controller_status = match control {
            Some(_) => None,
            // A foreign status would turn the filter's frame: only the daemon's controller.
            None => Some(
                bus.subscriber(&topics::CONTROLLER_STATUS)?
                    .only_from_daemon(bus),
            ),
        };
        let devices = Devices {
            imu,
            attitude,
            attitude_pub: bus.publisher(&topics::ATTITUDE, source::id(source::ATTITUDE, 0))?,
            range,
            motor,
            imu_pub: bus.publisher(&topics::IMU, source::id(source::BMI160, 0))?,
            range_pub: bus.publisher(&topics::RANGE, source::id(source::HCSR04, 0))?,
            wheels_pub: bus.publisher(&topics::WHEELS, source::id(source::MOTOR, 0))?,
            control,
            counters: NodeCounters::default(),
            imu_rx_ns: None,
            pending_imu: None,
            pending_attitude: None,
            // Without a route the filter's frame is level (no inclination set).
            start: start.unwrap_or(StartPipe {
                diameter_m: 0.0,
                inclination_rad: 0.0,
            }),
            rebase_pending: false,
            mission: MissionStart::default(),
            probes: probes::Probes::new(bus, &config.probes)?,
        };
        let now = Instant::now();
        Ok(Self {
            link,
            devices,
            commands,
            controller_status,
            // Only the daemon's watchdog arms the motors.
            safety: bus.subscriber(&topics::SAFETY)?.only_from_daemon(bus),
            // Only the daemon's navigator starts a mission.
            mission_sub: bus
                .subscriber(&topics::MISSION_STATUS)?
                .only_from_daemon(bus),
            link_pub: bus.publisher(&topics::LINK, source::id(source::LINK, 0))?,
            outbox: Outbox::new(),
            next_tick: now,
            next_stats: now,
            last_state: None,
            last_imu_state: None,
            last_motor_state: None,
            probe: None,
            brake_held: false,
        })
    }

    /// Starts timing the IMU-to-motor chain and the loop period ([`ChainProbe`]; the nominal
    /// period from the IMU's ODR, Hz).
    pub fn enable_probe(&mut self, odr_hz: f64) {
        self.probe = Some(Box::new(ChainProbe::new((1e9 / odr_hz) as u64)));
    }

    /// The probe, when enabled.
    pub fn probe_mut(&mut self) -> Option<&mut ChainProbe> {
        self.probe.as_deref_mut()
    }

    /// One iteration: waits for frames (at most until the next tick), handles them, applies
    /// the newest motor command and safety state, runs the drivers' timers, sends what they
    /// queued, and publishes link statistics when due.
    pub fn step(&mut self) {
        let devices = &mut self.devices;
        self.link
            .poll(self.next_tick, &mut |ev, ctx| devices.on_event(ev, ctx));
        let now = Instant::now();
        let now_ns = pipebot_bus::monotonic_ns();

        if let Some(c) = self.devices.control.as_mut() {
            c.poll(now_ns);
        }
        // The newest safety state first, so a disarm applies to this very command.
        if let Ok(Some(s)) = self.safety.latest() {
            self.devices.motor.on_safety(&s, now_ns);
        }
        if self.brake_held {
            // The gate closes (not armed): the motor driver brakes now and repeats the brake.
            self.devices.motor.on_safety(&held_brake(now_ns), now_ns);
        }
        // The controller of this thread hands its command over directly (it publishes it
        // after the motor frame is out); another one's comes over the bus.
        let own = self
            .devices
            .control
            .as_mut()
            .and_then(ControllerService::take_command);
        let cmd = match (own, self.commands.as_mut()) {
            (Some(c), _) => Some(c),
            (None, Some(sub)) => sub.latest().ok().flatten(),
            (None, None) => None,
        };
        if let Some(cmd) = cmd {
            self.devices
                .motor
                .on_command(&cmd, now_ns, &mut self.outbox);
        }
        if let Some(Ok(Some(st))) = self.controller_status.as_mut().map(Subscriber::latest) {
            self.devices.on_controller_status(&st);
        }
        while let Ok(Some(st)) = self.mission_sub.receive_copy() {
            self.devices.on_mission_status(&st);
        }
        if now >= self.next_tick {
            self.next_tick = now + TICK;
        }
        // Drivers' timers; the motor driver brakes here when a command or the safety state
        // went stale.
        let at_rest = !matches!(self.devices.motor.state(), MotorState::Driving);
        self.devices.imu.set_at_rest(at_rest);
        self.devices.imu.poll(now_ns, &mut self.outbox);
        self.devices.range.poll(now_ns, &mut self.outbox);
        self.devices.motor.poll(now_ns, &mut self.outbox);
        self.devices
            .probes
            .poll(now_ns, &mut self.outbox, &mut self.devices.counters);
        let mut motor_frame = false;
        for msg in self.outbox.drain() {
            motor_frame |= matches!(msg, Message::MotorSet(_));
            if self.link.send(msg).is_err() {
                self.devices.counters.send_failures += 1;
            }
        }
        self.link.flush();
        let imu_rx = self.devices.imu_rx_ns.take();
        if let (Some(probe), Some(rx), true) = (self.probe.as_deref_mut(), imu_rx, motor_frame) {
            probe.record(rx, pipebot_bus::monotonic_ns());
        }
        self.devices.publish_pending();

        if self.link.state() == LinkState::Configuring
            && matches!(
                self.devices.imu.state(),
                Bmi160State::Streaming | Bmi160State::Failed(_)
            )
        {
            self.link.set_configured();
        }
        self.log_state_changes();
        let state = self.link.state();
        if now >= self.next_stats || self.last_state != Some(state) {
            self.next_stats = now + LINK_STATS_PERIOD;
            self.last_state = Some(state);
            let mut stats = self.link.stats();
            stats.header.stamp_ns = now_ns;
            publish(&mut self.link_pub, stats, &mut self.devices.counters);
            self.log_refused();
            self.devices.probes.log_changes(&self.devices.counters);
        }
    }

    /// Logs (at the link statistics' rate, not per sample) the samples refused since the last
    /// time because a foreign process published them on a topic that moves the wheels.
    fn log_refused(&mut self) {
        let nav = self.devices.control.as_ref().map_or(0, |c| c.refused());
        let (cmd, cmd_who) = self
            .commands
            .as_ref()
            .map_or((0, None), |s| (s.refused(), s.last_refused()));
        let (safety, safety_who) = (self.safety.refused(), self.safety.last_refused());
        let total = self.refused_foreign();
        if total != self.devices.counters.refused_foreign {
            self.devices.counters.refused_foreign = total;
            tracing::warn!(
                refused = total,
                motor_cmd = cmd,
                safety,
                nav,
                "refused samples of a publisher that is not the daemon ({})",
                safety_who
                    .or(cmd_who)
                    .map_or_else(|| "see pipebot/safety".to_owned(), |v| v.to_string())
            );
        }
    }

    fn log_state_changes(&mut self) {
        let imu = self.devices.imu.state();
        if self.last_imu_state != Some(imu) {
            match &imu {
                Bmi160State::Failed(e) => tracing::error!("IMU failed: {e}"),
                Bmi160State::Initialising(step) => tracing::debug!("IMU: {step}"),
                other => tracing::info!("IMU: {other:?}"),
            }
            self.last_imu_state = Some(imu);
        }
        let motor = self.devices.motor.state();
        if self.last_motor_state != Some(motor) {
            // The motor driver logs its gate's changes itself, rate-limited (a line per
            // brake/drive toggle flooded the log of a flapping gate).
            tracing::debug!("motors: {motor:?}");
            self.last_motor_state = Some(motor);
        }
    }

    /// Brakes the motors from the next step on and keeps them braked whatever the commands
    /// and the watchdog say, until the node is dropped: the supervisor's safe stop before the
    /// process exits (a critical component was given up). The brake goes out as the motor
    /// driver's gate brake (`MotorStats::brakes_sent` counts it).
    pub fn hold_brake(&mut self) {
        if !self.brake_held {
            tracing::warn!("motors: braking and holding the brake (safe stop)");
        }
        self.brake_held = true;
    }

    /// The link's state.
    pub fn link_state(&self) -> LinkState {
        self.link.state()
    }

    /// The link (statistics, clock sync, last error).
    pub fn link(&self) -> &SerialLink {
        &self.link
    }

    /// The IMU driver.
    pub fn imu(&self) -> &Bmi160 {
        &self.devices.imu
    }

    /// The motor driver.
    pub fn motor(&self) -> &MotorDriver {
        &self.devices.motor
    }

    /// The range driver.
    pub fn range(&self) -> &Hcsr04 {
        &self.devices.range
    }

    /// The EZO circuits' driver, when the probes are enabled (`[probes] enabled`).
    pub fn ezo(&self) -> Option<&pipebot_ezo::EzoBus> {
        self.devices.probes.ezo()
    }

    /// The line-pressure transducer, when the probes and it are enabled.
    pub fn pressure(&self) -> Option<&pipebot_pressure::PressureSensor> {
        self.devices.probes.pressure()
    }

    /// The controller, when it runs in this thread.
    pub fn controller(&self) -> Option<&ControllerService> {
        self.devices.control.as_ref()
    }

    /// Hot-path failure counters.
    pub fn counters(&self) -> NodeCounters {
        NodeCounters {
            wheel_bias: self.devices.attitude.wheel_bias_stats(),
            ..self.devices.counters
        }
    }

    /// Samples refused so far because a process other than the daemon published them on
    /// `pipebot/nav`, `pipebot/motor/cmd` or `pipebot/safety`.
    pub fn refused_foreign(&self) -> u64 {
        self.devices.control.as_ref().map_or(0, |c| c.refused())
            + self.commands.as_ref().map_or(0, |s| s.refused())
            + self.safety.refused()
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::Vector3;
    use pipebot_bus::BusOptions;

    use super::*;

    fn status(turns: u32, q: UnitQuaternion<f64>) -> ControllerStatus {
        let c = q.quaternion();
        ControllerStatus {
            frame_turns: turns,
            frame_turn_wxyz: [c.w, c.i, c.j, c.k],
            ..ControllerStatus::default()
        }
    }

    fn left(deg: f64) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), deg.to_radians())
    }

    /// A new mission re-bases the pipe frame the last one's bends turned: on the start pipe's
    /// inclination and the robot's own heading, once the estimate is valid (after an MCU
    /// restart the filter re-aligns first); a mission first heard of under way is not.
    #[test]
    fn a_new_mission_rebases_the_pipe_frame_on_the_start_pipe() {
        use pipebot_msgs::{MissionState, MissionStatus};
        let dir = tempfile::tempdir().unwrap();
        let opts = BusOptions {
            root: Some(dir.path().join("bus")),
            prefix: Some(format!("pbmcumission{}_", std::process::id())),
            ..BusOptions::new("mission")
        };
        let bus = Bus::open(&opts).unwrap();
        let mut node = McuNode::new(&bus, &Config::default()).unwrap();
        let d = &mut node.devices;
        let mission = |id: u32, state: MissionState| MissionStatus {
            mission_id: id,
            state: state.into(),
            ..MissionStatus::default()
        };
        let mut t_ns = 0u64;
        let mut at_rest = |d: &mut Devices, n: u32, gap_ns: u64| {
            t_ns += gap_ns;
            for _ in 0..n {
                t_ns += 5_000_000;
                let mut s = ImuSample::default();
                s.header.stamp_ns = t_ns;
                s.accel_m_s2 = [0.0, 0.0, 9.806_65];
                d.estimate(&s);
            }
        };
        // Mission 1 under way when first heard of: no re-base.
        d.on_mission_status(&mission(1, MissionState::Travelling));
        at_rest(d, 400, 0);
        assert!(d.attitude.is_valid());
        assert_eq!(d.counters.mission_rebases, 0);
        // Its 90° bend turned the frame.
        d.on_controller_status(&status(1, left(90.0)));
        assert!((d.attitude.pipe_heading_rad().to_degrees() - 90.0).abs() < 1e-6);
        // Mission 2 starts while the MCU is restarted: its stream resumes after a gap longer
        // than the re-alignment's, and the first sample after it restarts the alignment (the
        // yaw back to 0). The estimate was valid until that sample: the re-base waits for the
        // new alignment, and is made on its yaw.
        d.on_mission_status(&mission(2, MissionState::Starting));
        at_rest(d, 1, 3_000_000_000);
        assert!(!d.attitude.is_valid(), "re-aligning");
        assert_eq!(d.counters.mission_rebases, 0, "not before the alignment");
        at_rest(d, 400, 0);
        assert_eq!(d.counters.mission_rebases, 1);
        let (_, _, yaw) = pipebot_attitude::euler_zyx(&d.attitude.orientation());
        assert!(
            (d.attitude.pipe_heading_rad() - yaw).abs() < 1e-9,
            "the frame's heading is the robot's"
        );
        assert!(d.attitude.pipe_heading_rad().to_degrees().abs() < 1.0);
        assert_eq!(d.attitude.pipe_inclination_rad(), 0.0);
        // Its later statuses do not re-base again.
        d.on_mission_status(&mission(2, MissionState::Travelling));
        d.on_mission_status(&mission(2, MissionState::Starting));
        at_rest(d, 10, 0);
        assert_eq!(d.counters.mission_rebases, 1);
    }

    /// The re-base by a controller in another process: once per new turn whichever status
    /// carries it, a jump counted, a controller behind the filter (restarted) ignored, a turn
    /// that is no rotation refused.
    #[test]
    fn a_controllers_turns_from_another_process_rebase_the_filter_once_each() {
        let dir = tempfile::tempdir().unwrap();
        let opts = BusOptions {
            root: Some(dir.path().join("bus")),
            prefix: Some(format!("pbmcuturn{}_", std::process::id())),
            ..BusOptions::new("turns")
        };
        let bus = Bus::open(&opts).unwrap();
        let mut node = McuNode::new(&bus, &Config::default()).unwrap();
        assert!(node.controller_status.is_some());
        let d = &mut node.devices;
        let heading = |d: &Devices| d.attitude.pipe_heading_rad().to_degrees();

        // Before the first turn every status says 0: nothing happens.
        d.on_controller_status(&status(0, UnitQuaternion::identity()));
        assert_eq!(d.counters.frame_turns, 0);
        // The 90° bend: applied once, however many statuses repeat it.
        for _ in 0..50 {
            d.on_controller_status(&status(1, left(90.0)));
        }
        assert_eq!(d.counters.frame_turns, 1);
        assert!((heading(d) - 90.0).abs() < 1e-9, "{}", heading(d));
        // Turn 2's statuses were all lost; turn 3's arrives: re-based by the last, counted.
        d.on_controller_status(&status(3, left(45.0)));
        assert_eq!(d.counters.frame_turns, 3);
        assert_eq!(d.counters.frame_turns_skipped, 1);
        assert!((heading(d) - 135.0).abs() < 1e-9, "{}", heading(d));
        // A restarted controller counts from 0 again until it takes over the filter's count.
        d.on_controller_status(&status(0, UnitQuaternion::identity()));
        assert_eq!(d.counters.frame_turns, 3);
        assert!((heading(d) - 135.0).abs() < 1e-9);
        // Not a unit quaternion: refused, counted, the next valid one applies.
        let mut bad = status(4, left(90.0));
        bad.frame_turn_wxyz = [2.0, 0.0, 0.0, 0.0];
        d.on_controller_status(&bad);
        assert_eq!(d.counters.frame_turns_invalid, 1);
        assert_eq!(d.counters.frame_turns, 3);
        d.on_controller_status(&status(4, left(-90.0)));
        assert_eq!(d.counters.frame_turns, 4);
        assert!((heading(d) - 45.0).abs() < 1e-9, "{}", heading(d));
    }
}
