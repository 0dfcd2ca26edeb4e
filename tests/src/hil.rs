//! The hardware-in-the-loop rig: the daemon's driver thread ([`pipebot_node::McuNode`], the real
//! link and driver code) against the virtual MCU over a pty, on an isolated bus, with the test
//! playing the controller and the watchdog — or, with [`RigOptions::controller`](crate::hil::RigOptions::controller), the
//! navigator and the watchdog while the daemon's own controller runs in the driver thread.
//!
//! The rig runs the node on the test's own thread ([`Rig::run_for`](crate::hil::Rig::run_for), [`Rig::run_until`](crate::hil::Rig::run_until)), so the
//! test can read the node's clock sync and the bus between steps. Everything a test judges comes
//! from time stamps (MCU time in the virtual MCU's logs, host time in the samples), not from
//! wall-clock margins.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, Publisher, Subscriber};
use pipebot_config::Config;
use pipebot_controller::StartPipe;
use pipebot_msgs::{
    Attitude, ControllerStatus, ImuSample, LinkStats, MotorCommand, MotorMode, NavCommand, Phase,
    RangeSample, SafetyMode, SafetyState, WheelState, source, topics,
};
use pipebot_node::McuNode;
use pipebot_plant::{PhysicalPlant, PhysicalPlantParams};
use pipebot_vmcu::{Plant, SimplePlant, SimplePlantParams, VirtualMcu, VmcuConfig};

use crate::TestBus;

/// How a rig is set up.
pub struct RigOptions {
    /// The daemon's configuration (its `link.port` is replaced by the rig).
    pub config: Config,
    /// The virtual MCU's configuration (from `config` by default).
    pub vmcu: VmcuConfig,
    /// The plant's parameters (from `config` by default).
    pub plant: SimplePlantParams,
    /// The physical plant instead of the simple one.
    pub physical: Option<PhysicalPlantParams>,
    /// Run the daemon's controller in the driver thread (the test then publishes
    /// `pipebot/nav` instead of `pipebot/motor/cmd`).
    pub controller: Option<StartPipe>,
    /// Name the port by a symlink, as a udev rule would.
    pub symlink: bool,
    /// The test may publish `pipebot/motor/cmd` (rigs without the daemon's controller) and
    /// `pipebot/safety`; off, it leaves those exclusive topics to another process.
    pub publish_commands: bool,
    /// The test may publish `pipebot/safety` (acting as the watchdog).
    pub publish_safety: bool,
}

impl RigOptions {
    /// Defaults for `config`.
    pub fn new(config: Config) -> Self {
        let vmcu = VmcuConfig::from_config(&config);
        let plant = SimplePlantParams::from_config(&config);
        Self {
            config,
            vmcu,
            plant,
            physical: None,
            controller: None,
            symlink: false,
            publish_commands: true,
            publish_safety: true,
        }
    }
}

/// A running daemon driver thread against a virtual MCU.
pub struct Rig {
    /// The virtual MCU (truth, logs, fault injection).
    pub vmcu: VirtualMcu,
    /// The daemon's driver thread, stepped by the test.
    pub node: McuNode,
    /// What the test received on `pipebot/imu`.
    pub imu: Vec<ImuSample>,
    /// What the test received on `pipebot/range`.
    pub range: Vec<RangeSample>,
    /// What the test received on `pipebot/wheels`.
    pub wheels: Vec<WheelState>,
    /// What the test received on `pipebot/link`.
    pub link: Vec<LinkStats>,
    /// What the test received on `pipebot/attitude`.
    pub attitude: Vec<Attitude>,
    /// What the test received on `pipebot/controller/status`.
    pub status: Vec<ControllerStatus>,
    /// The daemon's configuration.
    pub config: Config,
    imu_sub: Subscriber<ImuSample>,
    range_sub: Subscriber<RangeSample>,
    wheels_sub: Subscriber<WheelState>,
    link_sub: Subscriber<LinkStats>,
    attitude_sub: Subscriber<Attitude>,
    status_sub: Subscriber<ControllerStatus>,
    cmd_pub: Option<Publisher<MotorCommand>>,
    nav_pub: Publisher<NavCommand>,
    safety_pub: Option<Publisher<SafetyState>>,
    /// Voltages the test publishes as the controller while `Some` (rigs without the
    /// daemon's controller).
    pub command: Option<[f32; 3]>,
    /// The command the test publishes as the navigator while `Some`.
    pub nav: Option<NavCommand>,
    /// Whether the test publishes "armed" as the watchdog.
    pub armed: bool,
    next_cmd: Instant,
    next_safety: Instant,
    _bus: Bus,
    _dir: Option<tempfile::TempDir>,
    _turn: std::sync::MutexGuard<'static, ()>,
}

/// One rig at a time per test process: the suite judges timing in MCU time, and ten virtual
/// MCUs and driver threads racing for two cores would starve each other into flaky bounds.
static ONE_RIG_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Control period of the test's controller (the daemon's default 200 Hz).
pub const CONTROL_PERIOD: Duration = Duration::from_millis(5);
/// Period of the test's watchdog.
pub const SAFETY_PERIOD: Duration = Duration::from_millis(20);

impl Rig {
    /// Starts the virtual MCU and the driver thread on `bus`.
    pub fn start(bus: &TestBus, mut opts: RigOptions) -> Self {
        // A test that failed while holding the lock does not spoil the others.
        let turn = ONE_RIG_AT_A_TIME
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let dir = if opts.symlink {
            let d = tempfile::tempdir().unwrap();
            opts.vmcu.link_path = Some(d.path().join("pipebot-mcu"));
            Some(d)
        } else {
            None
        };
        let plant: Box<dyn Plant> = match opts.physical.take() {
            Some(p) => Box::new(PhysicalPlant::new(p)),
            None => Box::new(SimplePlant::new(opts.plant)),
        };
        let vmcu = VirtualMcu::spawn(opts.vmcu, plant).expect("spawn the virtual MCU");
        let port: PathBuf = vmcu
            .link_path()
            .map(PathBuf::from)
            .unwrap_or_else(|| vmcu.port_path());
        opts.config.link.port = port.display().to_string();
        let b = bus.open("hil");
        let node = match opts.controller {
            Some(start) => McuNode::with_controller(&b, &opts.config, start),
            None => McuNode::new(&b, &opts.config),
        }
        .expect("start the driver thread");
        let cmd_pub = (opts.controller.is_none() && opts.publish_commands).then(|| {
            b.publisher(&topics::MOTOR_CMD, source::id(source::CONTROLLER, 0))
                .unwrap()
        });
        let now = Instant::now();
        Self {
            imu_sub: b.subscriber(&topics::IMU).unwrap(),
            range_sub: b.subscriber(&topics::RANGE).unwrap(),
            wheels_sub: b.subscriber(&topics::WHEELS).unwrap(),
            link_sub: b.subscriber(&topics::LINK).unwrap(),
            attitude_sub: b.subscriber(&topics::ATTITUDE).unwrap(),
            status_sub: b.subscriber(&topics::CONTROLLER_STATUS).unwrap(),
            cmd_pub,
            nav_pub: b
                .publisher(&topics::NAV, source::id(source::NAVIGATOR, 0))
                .unwrap(),
            safety_pub: opts.publish_safety.then(|| {
                b.publisher(&topics::SAFETY, source::id(source::WATCHDOG, 0))
                    .unwrap()
            }),
            vmcu,
            node,
            imu: Vec::new(),
            range: Vec::new(),
            wheels: Vec::new(),
            link: Vec::new(),
            attitude: Vec::new(),
            status: Vec::new(),
            config: opts.config,
            command: None,
            nav: None,
            armed: false,
            next_cmd: now,
            next_safety: now,
            _bus: b,
            _dir: dir,
            _turn: turn,
        }
    }

    /// One step of everything: the test's controller and watchdog publish when due, the node
    /// runs one iteration, and the test collects what was published.
    pub fn step(&mut self) {
        let now = Instant::now();
        let now_ns = pipebot_bus::monotonic_ns();
        if let Some(nav) = self.nav
            && now >= self.next_cmd
        {
            self.next_cmd = now + 4 * CONTROL_PERIOD;
            let mut n = nav;
            n.header.stamp_ns = now_ns;
            self.nav_pub.publish(n).unwrap();
        }
        if let (Some(volts), Some(cmd_pub)) = (self.command, self.cmd_pub.as_mut())
            && now >= self.next_cmd
        {
            self.next_cmd = now + CONTROL_PERIOD;
            let mut c = MotorCommand {
                volts,
                modes: [MotorMode::Drive.into(); 3],
                phase: Phase::Track.into(),
                ..Default::default()
            };
            c.header.stamp_ns = now_ns;
            cmd_pub.publish(c).unwrap();
        }
        if let Some(safety_pub) = self.safety_pub.as_mut()
            && self.armed
            && now >= self.next_safety
        {
            self.next_safety = now + SAFETY_PERIOD;
            let mut s = SafetyState {
                armed: 1,
                mode: SafetyMode::Normal.into(),
                ..Default::default()
            };
            s.header.stamp_ns = now_ns;
            safety_pub.publish(s).unwrap();
        }
        self.node.step();
        while let Some(s) = self.imu_sub.receive_copy().unwrap() {
            self.imu.push(s);
        }
        while let Some(s) = self.range_sub.receive_copy().unwrap() {
            self.range.push(s);
        }
        while let Some(s) = self.wheels_sub.receive_copy().unwrap() {
            self.wheels.push(s);
        }
        while let Some(s) = self.link_sub.receive_copy().unwrap() {
            self.link.push(s);
        }
        while let Some(s) = self.attitude_sub.receive_copy().unwrap() {
            self.attitude.push(s);
        }
        while let Some(s) = self.status_sub.receive_copy().unwrap() {
            self.status.push(s);
        }
        assert_eq!(
            self.imu_sub.missed(),
            0,
            "the test fell behind on pipebot/imu"
        );
    }

    /// Steps for `d` of wall-clock time.
    pub fn run_for(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.step();
        }
    }

    /// Steps until `cond` holds; panics with `what` after `limit` (a generous bound for a slow
    /// machine, not a measurement).
    pub fn run_until(&mut self, what: &str, limit: Duration, mut cond: impl FnMut(&Rig) -> bool) {
        let end = Instant::now() + limit;
        while !cond(self) {
            assert!(Instant::now() < end, "timed out waiting for: {what}");
            self.step();
        }
    }

    /// Steps until the link is up and the IMU streams.
    pub fn wait_streaming(&mut self) {
        self.run_until("link up and IMU streaming", Duration::from_secs(20), |r| {
            r.node.link_state() == pipebot_msgs::LinkState::Up && r.imu.len() >= 5
        });
    }

    /// Runs `f` on the simple plant inside the virtual MCU.
    pub fn with_plant<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut SimplePlant) -> R + Send + 'static,
    ) -> R {
        self.vmcu.with_plant(move |p| {
            let plant = p
                .as_any_mut()
                .downcast_mut::<SimplePlant>()
                .expect("the rig's plant is the simple plant");
            f(plant)
        })
    }

    /// Runs `f` on the physical plant inside the virtual MCU.
    pub fn with_physical<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut PhysicalPlant) -> R + Send + 'static,
    ) -> R {
        self.vmcu.with_plant(move |p| {
            let plant = p
                .as_any_mut()
                .downcast_mut::<PhysicalPlant>()
                .expect("the rig's plant is the physical plant");
            f(plant)
        })
    }

    /// Forgets what was collected so far.
    pub fn clear(&mut self) {
        self.imu.clear();
        self.range.clear();
        self.wheels.clear();
        self.link.clear();
        self.attitude.clear();
        self.status.clear();
    }
}
