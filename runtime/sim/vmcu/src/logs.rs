//! What a test can read back from the virtual MCU: the frames it sent, the motor commands it
//! received, counters, and the ground truth.

use std::collections::VecDeque;

use pipebot_wire::{DecoderStats, MessageType, MotorCommand};

use crate::bmi160::{AccMode, GyrMode};
use crate::lateness::LatenessHistogram;
use crate::plant::{ImuTruth, WheelDrive};

/// One frame the MCU put on the line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SentFrame {
    /// Header sequence number.
    pub seq: u16,
    /// Message type.
    pub msg_type: MessageType,
    /// Header `time_us` (MCU µs, wire form).
    pub time_us: u32,
    /// When its first byte went on the line, simulation µs (MCU crystal since spawn).
    pub start_sim_us: u64,
    /// Boot counter of the boot that sent it.
    pub boot_count: u32,
    /// Written to a host that had the port open (false: no host, or the host was not reading
    /// and the pty buffer was full).
    pub delivered: bool,
    /// The corruption injector flipped at least one bit of its wire bytes (delimiters
    /// included).
    pub touched: bool,
}

/// Where a motor output change came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotorSource {
    /// A valid `MotorSet` frame from the host, with its header sequence number.
    Host {
        /// Header `seq` of the `MotorSet`.
        seq: u16,
    },
    /// The MCU's own 250 ms timeout braked the motors.
    Timeout,
    /// An MCU reset braked the motors.
    Reset,
}

/// One change of the motor outputs, in the order the MCU applied them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MotorLogEntry {
    /// When applied (a `MotorSet`: when its closing delimiter arrived), simulation µs.
    pub sim_time_us: u64,
    /// The same instant on the MCU clock (wire form, comparable with frame time stamps).
    pub mcu_time_us: u32,
    /// Boot counter at the time.
    pub boot_count: u32,
    /// What caused it.
    pub source: MotorSource,
    /// The commands as received (a timeout or reset: full brake).
    pub outputs: [MotorCommand; 3],
}

/// One pull or plug-in of the virtual USB cable, as the MCU saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlugEvent {
    /// Plugged in (`true`, a replug: the MCU rebooted at this instant) or pulled (`false`).
    pub plugged: bool,
    /// When, simulation µs (MCU crystal since spawn; comparable with
    /// [`SentFrame::start_sim_us`]).
    pub sim_time_us: u64,
    /// The same instant on the MCU clock (wire form; after a replug the new boot's clock,
    /// which restarts here).
    pub mcu_time_us: u32,
    /// Boot counter after the event.
    pub boot_count: u32,
    /// The same instant on the host's `CLOCK_MONOTONIC`, ns (the time base of the bus
    /// samples' stamps).
    pub host_ns: u64,
}

/// Counters since spawn (across resets and replugs).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VmcuStats {
    /// Current boot counter.
    pub boot_count: u32,
    /// Resets since spawn (not counting the power-on at spawn).
    pub resets: u64,
    /// A host has the current pty slave open.
    pub host_attached: bool,
    /// Receive-side decoder counters (bytes, valid frames, each rejection category), summed
    /// over all ports.
    pub rx: DecoderStats,
    /// Frames swallowed in the boot window after a reset (not counted as errors, not nacked).
    pub rx_ignored_booting: u64,
    /// Valid frames rejected by the application (bad arguments), each answered by a Nack.
    pub app_rejected: u64,
    /// Nacks queued.
    pub nacks_sent: u64,
    /// Frames put on the line.
    pub frames_sent: u64,
    /// Frames written to an attached host.
    pub frames_delivered: u64,
    /// Frames the corruption injector touched.
    pub frames_corrupted: u64,
    /// Bits the corruption injector flipped.
    pub bits_flipped: u64,
    /// Frames dropped because the transmit buffer was full.
    pub tx_overflows: u64,
    /// ImuBursts sent.
    pub imu_bursts: u64,
    /// IMU read slots missed.
    pub imu_missed: u64,
    /// SonarEchoes sent (all statuses).
    pub sonar_echoes: u64,
    /// Valid MotorSets applied.
    pub motor_sets: u64,
    /// Motor timeouts (brakes by the MCU's own 250 ms timer).
    pub motor_timeouts: u64,
    /// Raw I²C requests (`I2cRawWrite`, `I2cRawRead`) that passed the checks (version 3).
    pub raw_requests: u64,
    /// Of them, answered `Busy` (queue full).
    pub raw_busy: u64,
    /// Raw transactions an emulated circuit left unreported (its fault `Silent`): no result
    /// was sent for them.
    pub raw_unreported: u64,
    /// AnalogSamples queued (version 3).
    pub analog_samples: u64,
}

/// Ground truth at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// MCU clock now (wire form, wrapping).
    pub mcu_time_us: u32,
    /// Simulation time now, µs of the MCU crystal since spawn (continuous).
    pub sim_time_us: u64,
    /// True time since spawn, s.
    pub host_time_s: f64,
    /// Boot counter.
    pub boot_count: u32,
    /// IMU truth in the sensor frame (before bias, offsets and scaling).
    pub imu: ImuTruth,
    /// True distance ahead, m.
    pub range_ahead_m: Option<f64>,
    /// Distance travelled along the pipe, m.
    pub arc_length_m: f64,
    /// Speed along the pipe, m/s.
    pub speed_m_s: f64,
    /// Wheel angles, rad.
    pub wheel_angles_rad: [f64; 3],
    /// Wheel speeds, rad/s.
    pub wheel_speeds_rad_s: [f64; 3],
    /// Battery voltage, V.
    pub battery_v: f64,
    /// Motor currents, A.
    pub motor_currents_a: [f64; 3],
    /// Encoder counts since boot as the MCU would report them now.
    pub encoder_counts: [i32; 3],
    /// MCU time of each encoder's last counted edge (0 before the first).
    pub encoder_last_edge_us: [u32; 3],
    /// Last motor commands applied (host, timeout or reset).
    pub motor_outputs: [MotorCommand; 3],
    /// What the bridges apply to the plant now.
    pub wheel_drive: [WheelDrive; 3],
    /// The `MOTOR_TIMEOUT` state.
    pub motor_timeout: bool,
    /// The BMI160's accelerometer power mode.
    pub accel_mode: AccMode,
    /// The BMI160's gyro power mode.
    pub gyro_mode: GyrMode,
    /// The true water at the robot's arc length (the probes' settled target).
    pub water: pipebot_sim_ezo::WaterState,
    /// The plant's line pressure at the robot, kPa gauge.
    pub line_pressure_kpa: f64,
}

/// State shared between the emulation threads and the handle.
#[derive(Debug)]
pub(crate) struct Shared {
    pub(crate) stats: VmcuStats,
    pub(crate) frames: VecDeque<SentFrame>,
    pub(crate) motors: VecDeque<MotorLogEntry>,
    pub(crate) plugs: VecDeque<PlugEvent>,
    pub(crate) capacity: usize,
    /// How late the core thread woke for its due events.
    pub(crate) lateness: LatenessHistogram,
}

impl Shared {
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            stats: VmcuStats::default(),
            frames: VecDeque::new(),
            motors: VecDeque::new(),
            plugs: VecDeque::new(),
            capacity: capacity.max(1),
            lateness: LatenessHistogram::default(),
        }
    }

    pub(crate) fn log_frame(&mut self, f: SentFrame) {
        if self.frames.len() == self.capacity {
            self.frames.pop_front();
        }
        self.frames.push_back(f);
    }

    pub(crate) fn log_plug(&mut self, p: PlugEvent) {
        if self.plugs.len() == self.capacity {
            self.plugs.pop_front();
        }
        self.plugs.push_back(p);
    }

    pub(crate) fn log_motor(&mut self, m: MotorLogEntry) {
        if self.motors.len() == self.capacity {
            self.motors.pop_front();
        }
        self.motors.push_back(m);
    }
}

/// Adds decoder counters (`DecoderStats` has no `Add`).
pub(crate) fn add_stats(acc: &mut DecoderStats, d: &DecoderStats) {
    acc.bytes += d.bytes;
    acc.frames += d.frames;
    acc.cobs_errors += d.cobs_errors;
    acc.oversize_errors += d.oversize_errors;
    acc.length_errors += d.length_errors;
    acc.crc_errors += d.crc_errors;
    acc.bad_version += d.bad_version;
    acc.unknown_type += d.unknown_type;
    acc.invalid_field += d.invalid_field;
}
