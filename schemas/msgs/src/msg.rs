//! The bus messages, one `#[repr(C)]` type per topic.
//!
//! Enumerated fields are stored as `…Code` newtypes over `u8` with a typed `get()`, so a byte
//! written by another process can never form an invalid Rust enum.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::fixed_str::FixedStr;
use crate::header::{BusMessage, Header};

/// Defines a `u8`-coded enumeration and its shared-memory-safe `…Code` carrier.
macro_rules! code_enum {
    ($(#[$meta:meta])* $name:ident / $code:ident { $($(#[$vmeta:meta])* $variant:ident = $value:literal),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
        #[repr(u8)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value),+
        }

        impl $name {
            /// Every variant, in code order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The variant with code `value`, if any.
            pub const fn from_u8(value: u8) -> Option<Self> {
                match value {
                    $($value => Some($name::$variant),)+
                    _ => None,
                }
            }

            /// The variant's name as shown by the diagnostic tools.
            pub const fn name(self) -> &'static str {
                match self {
                    $($name::$variant => stringify!($variant),)+
                }
            }
        }

        #[doc = concat!("Shared-memory carrier of a [`", stringify!($name), "`] (one byte).")]
        #[derive(Clone, Copy, PartialEq, Eq, Hash, Default, ZeroCopySend)]
        #[repr(C)]
        pub struct $code(pub u8);

        impl $code {
            /// The decoded value; `None` for a code this build does not know.
            pub const fn get(self) -> Option<$name> {
                $name::from_u8(self.0)
            }
        }

        impl From<$name> for $code {
            fn from(v: $name) -> Self {
                $code(v as u8)
            }
        }

        impl core::fmt::Debug for $code {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                match self.get() {
                    Some(v) => f.write_str(v.name()),
                    None => write!(f, "unknown({})", self.0),
                }
            }
        }

        impl Serialize for $code {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                match self.get() {
                    Some(v) => s.serialize_str(v.name()),
                    None => s.serialize_u8(self.0),
                }
            }
        }

        // The inverse of `Serialize` (a recording read back by `pipebot replay`): the
        // variant's name, or the raw code this build did not know when it was written.
        impl<'de> Deserialize<'de> for $code {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                #[derive(Deserialize)]
                #[serde(untagged)]
                enum NameOrCode {
                    Name(String),
                    Code(u8),
                }
                match NameOrCode::deserialize(d)? {
                    NameOrCode::Code(c) => Ok($code(c)),
                    NameOrCode::Name(n) => $name::ALL
                        .iter()
                        .find(|v| v.name() == n)
                        .map(|v| $code(*v as u8))
                        .ok_or_else(|| {
                            serde::de::Error::custom(format!(
                                concat!("unknown ", stringify!($name), " {:?}"),
                                n
                            ))
                        }),
                }
            }
        }
    };
}

/// Defines a bus message: the struct, its layout-versioned iceoryx2 type name, the
/// [`BusMessage`] impl and a compile-time size check (change the layout → bump the version).
macro_rules! bus_message {
    (
        $(#[$meta:meta])*
        $name:ident, type_name = $type_name:literal, version = $version:literal, size = $size:literal,
        { $($(#[$fmeta:meta])* pub $field:ident : $ty:ty),+ $(,)? }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Default, Clone, Copy, PartialEq, ZeroCopySend, Serialize, Deserialize)]
        #[repr(C)]
        #[type_name($type_name)]
        pub struct $name {
            $($(#[$fmeta])* pub $field: $ty),+
        }

        impl BusMessage for $name {
            const TYPE_NAME: &'static str = $type_name;
            const LAYOUT_VERSION: u32 = $version;
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }

        const _: () = assert!(
            core::mem::size_of::<$name>() == $size,
            concat!("layout of ", stringify!($name), " changed: bump its version and size")
        );
    };
}

code_enum! {
    /// Outcome of one rangefinder measurement.
    RangeStatus / RangeStatusCode {
        /// An echo inside the sensor's range; `range_m` is valid.
        Valid = 0,
        /// No echo before the timeout (open pipe ahead, or the beam missed every wall).
        NoEcho = 1,
        /// An echo, but outside the sensor's specified range (closer than `min_range_m`).
        OutOfRange = 2,
        /// The measurement failed (sensor fault, link error).
        Invalid = 3,
    }
}

code_enum! {
    /// Rangefinder model behind `pipebot/range`.
    RangeSensor / RangeSensorCode {
        /// Not known.
        Unknown = 0,
        /// HC-SR04 ultrasonic module (air only).
        Hcsr04 = 1,
    }
}

code_enum! {
    /// What an L298N channel does with its motor.
    MotorMode / MotorModeCode {
        /// Both bridge inputs equal, enable high: the motor is shorted (active brake).
        Brake = 0,
        /// Drive with the given voltage (sign = direction).
        Drive = 1,
        /// Enable low: the motor spins freely.
        Coast = 2,
    }
}

code_enum! {
    /// The motion controller's phase (the paper's section 4).
    Phase / PhaseCode {
        /// Motors off (braked); no control.
        Idle = 0,
        /// Phase 1: stabilised at zero speed, position held against flow and slope.
        Stabilise = 1,
        /// Phase 2: stabilised while tracking a speed along the pipe.
        Track = 2,
        /// Phase 3: differential steering through a bend or a T-junction.
        Steer = 3,
    }
}

code_enum! {
    /// The watchdog's mode.
    SafetyMode / SafetyModeCode {
        /// Everything nominal.
        Normal = 0,
        /// A stuck robot is being recovered.
        Recovering = 1,
        /// Stopped stabilised with motors braked after a failure; needs an operator.
        SafeStop = 2,
        /// A fault that keeps the motors disarmed (link down, sensor fault, dead component).
        Fault = 3,
        /// The watchdog is starting and has not yet armed the motors.
        Starting = 4,
    }
}

code_enum! {
    /// Progress of the controller's phase 3 turn as its error check reports it
    /// (`ControllerStatus::turn_status` carries the code: the field stays a `u8` so that the
    /// recordings' JSON, a number, is unchanged).
    TurnStatus / TurnStatusCode {
        /// Not steering.
        Inactive = 0,
        /// Travelling towards the bend's start.
        Approaching = 1,
        /// Inside the bend, the rotation advancing.
        Turning = 2,
        /// The rotation reached the target within the tolerance: handed back to phase 2.
        Complete = 3,
        /// The rotation went beyond the target by more than the tolerance.
        Overshoot = 4,
        /// The rotation has not advanced for the configured time (stuck or wrong exit).
        NoProgress = 5,
    }
}

impl TurnStatus {
    /// The code `ControllerStatus::turn_status` carries.
    pub const fn code(self) -> u8 {
        self as u8
    }
}

code_enum! {
    /// A step of the watchdog's recovery of a stuck robot.
    RecoveryStep / RecoveryStepCode {
        /// No recovery.
        None = 0,
        /// Stopped and stabilised (phase 1), letting the robot settle.
        Stabilise = 1,
        /// Backing off a set distance.
        BackOff = 2,
        /// Driving on again with more torque.
        Retry = 3,
        /// Rocking back and forth to free the wheels.
        Rock = 4,
    }
}

code_enum! {
    /// Why the watchdog changed mode (`SafetyState::reason`).
    SafetyReason / SafetyReasonCode {
        /// None.
        None = 0,
        /// Starting up; waiting for the components and the link.
        Starting = 1,
        /// All conditions nominal.
        Nominal = 2,
        /// Wheels commanded, not turning, current high.
        Stall = 3,
        /// Wheels turning, the robot not moving.
        Slip = 4,
        /// No progress along the mission for too long.
        NoProgress = 5,
        /// Recovery succeeded.
        Recovered = 6,
        /// Every recovery attempt failed.
        RecoveryFailed = 7,
        /// A component stopped beating (or its node died).
        ComponentDead = 8,
        /// The serial link to the MCU is down.
        LinkDown = 9,
        /// The MCU reset.
        McuReset = 10,
        /// The IMU's samples froze or saturated.
        ImuFault = 11,
        /// No echo from the rangefinder for too long.
        RangeSilent = 12,
        /// One encoder silent while the others turn.
        EncoderDropout = 13,
        /// Attitude beyond its limits.
        Attitude = 14,
        /// Battery: remaining range below the way back plus margin.
        Battery = 15,
        /// An operator asked for the stop.
        Operator = 16,
        /// The attitude or pose estimate is non-finite, or the attitude stays invalid while
        /// the IMU streams (a failed estimator, treated as a failed sensor).
        EstimateInvalid = 17,
    }
}

code_enum! {
    /// Kind of a route-map configuration (the paper's CTᵢ).
    ConfigKind / ConfigKindCode {
        /// None ahead (the extraction point comes next).
        None = 0,
        /// A bend.
        Bend = 1,
        /// A T-junction.
        Tee = 2,
        /// The extraction point B.
        Extraction = 3,
        /// The insertion point A (the end of a return).
        Insertion = 4,
    }
}

code_enum! {
    /// Life-cycle state of a component, as its heartbeat reports it.
    ComponentState / ComponentStateCode {
        /// Initialising.
        Starting = 0,
        /// Running normally.
        Running = 1,
        /// Running with reduced function (e.g. a sensor missing).
        Degraded = 2,
        /// Shutting down.
        Stopping = 3,
        /// Failed and waiting to be restarted (published by the supervisor for a
        /// non-critical component in its restart backoff; `restarts` counts the failures).
        Failed = 4,
    }
}

code_enum! {
    /// State of the serial link to the MCU.
    LinkState / LinkStateCode {
        /// Port not open (missing, unplugged, no permission); retrying with backoff.
        Down = 0,
        /// Port open, waiting for the MCU's hello.
        Handshake = 1,
        /// Hello received, configuring the devices.
        Configuring = 2,
        /// Streaming.
        Up = 3,
    }
}

/// [`ImuSample::flags`] bit: the readings did not change over the configured number of samples.
pub const IMU_FLAG_FROZEN: u32 = 1 << 0;
/// [`ImuSample::flags`] bit: an accelerometer axis sits at the end of the configured range.
pub const IMU_FLAG_ACCEL_SATURATED: u32 = 1 << 1;
/// [`ImuSample::flags`] bit: a gyro axis sits at the end of the configured range.
pub const IMU_FLAG_GYRO_SATURATED: u32 = 1 << 2;
/// [`ImuSample::flags`] bit: sensortime shows samples missing before this one.
pub const IMU_FLAG_TIME_GAP: u32 = 1 << 3;
/// [`ImuSample::flags`] bit: the data-ready bits were not set (stale register content).
pub const IMU_FLAG_NOT_READY: u32 = 1 << 4;

bus_message! {
    /// One BMI160 reading in the robot frame (`pipebot/imu`, at the IMU's ODR, 200 Hz default).
    ImuSample, type_name = "pipebot.ImuSample.v1", version = 1, size = 64,
    {
        /// Sample header; `stamp_ns` is the BMI160 sensortime mapped to host time.
        pub header: Header,
        /// Specific force along x, y, z of the robot frame, m/s² (gravity included: +9.81 on z
        /// at rest, upright).
        pub accel_m_s2: [f32; 3],
        /// Angular rate about x, y, z of the robot frame, rad/s.
        pub gyro_rad_s: [f32; 3],
        /// Die temperature, °C.
        pub temperature_c: f32,
        /// Raw 24-bit BMI160 sensortime of the reading, 39.0625 µs per tick.
        pub sensor_time: u32,
        /// `IMU_FLAG_*` bits.
        pub flags: u32,
        /// Reserved, zero.
        pub reserved: u32,
    }
}

bus_message! {
    /// One forward rangefinder measurement (`pipebot/range`, HC-SR04: every ≥ 60 ms).
    RangeSample, type_name = "pipebot.RangeSample.v2", version = 2, size = 56,
    {
        /// Sample header; `stamp_ns` is the trigger time plus half the flight time (when the
        /// sound reached the wall), mapped to host time.
        pub header: Header,
        /// Distance to the first wall ahead along the robot's x axis, m; NaN unless `status`
        /// is `Valid`.
        pub range_m: f32,
        /// Raw echo pulse width, µs (0 without an echo).
        pub echo_us: u32,
        /// Shortest distance the sensor measures, m.
        pub min_range_m: f32,
        /// Longest distance the sensor measures, m.
        pub max_range_m: f32,
        /// Full opening angle of the beam, rad.
        pub field_of_view_rad: f32,
        /// Speed of sound used for the conversion, m/s (depends on the medium in the config).
        pub sound_speed_m_s: f32,
        /// Outcome of the measurement.
        pub status: RangeStatusCode,
        /// Sensor model that measured it.
        pub sensor: RangeSensorCode,
        /// Reserved, zero.
        pub reserved: [u8; 6],
    }
}

bus_message! {
    /// Encoder and motor state of the three wheels (`pipebot/wheels`, at the encoder report rate).
    WheelState, type_name = "pipebot.WheelState.v1", version = 1, size = 136,
    {
        /// Sample header; `stamp_ns` is the MCU time of the encoder report, in host time.
        pub header: Header,
        /// Cumulative x4 quadrature counts per wheel (wheel 1 on the top arm, then
        /// counter-clockwise seen from behind).
        pub counts: [i32; 3],
        /// Drives the safety gate interrupted since the motor driver started (driving, then
        /// braked by the gate), wrapping: a steady loop adds one per disarm, a flapping gate
        /// one per flap (a brake and the next drive may fall between two reports).
        pub gate_interruptions: u32,
        /// Host time of each wheel's last encoder edge, ns (speed at low tick rates).
        pub last_edge_ns: [u64; 3],
        /// Cumulative wheel angle, rad (counts through the encoder resolution and gear ratio).
        pub angle_rad: [f64; 3],
        /// Wheel angular speed, rad/s (positive drives the robot forward along x).
        pub speed_rad_s: [f32; 3],
        /// Voltage the motor driver actually applied, V (0 while braked or gated).
        pub applied_v: [f32; 3],
        /// Motor current, A: measured on the L298N sense pins when `current_measured`,
        /// otherwise estimated from the motor model.
        pub current_a: [f32; 3],
        /// Battery voltage reported by the MCU, V.
        pub battery_v: f32,
        /// 1 when `current_a` was measured, 0 when estimated.
        pub current_measured: u8,
        /// Mode each channel was set to.
        pub modes: [MotorModeCode; 3],
        /// 1 when the safety gate forced a brake (no fresh armed state or motor command).
        pub gated: u8,
        /// Reserved, zero.
        pub reserved1: [u8; 3],
    }
}

bus_message! {
    /// Attitude estimate of the Mahony filter (`pipebot/attitude`, at the IMU rate).
    Attitude, type_name = "pipebot.Attitude.v1", version = 1, size = 120,
    {
        /// Sample header; `stamp_ns` is that of the IMU sample it includes last.
        pub header: Header,
        /// Orientation of the robot frame in the local pipe frame, unit quaternion (w, x, y, z).
        pub q_wxyz: [f64; 4],
        /// φ: rotation about the robot's y axis relative to the pipe frame, rad (the paper's φ).
        pub phi_rad: f64,
        /// ψ: rotation about the robot's z axis relative to the pipe frame, rad (the paper's ψ).
        pub psi_rad: f64,
        /// Roll about the pipe axis (x), rad.
        pub roll_rad: f64,
        /// Rate of φ, rad/s.
        pub phi_rate_rad_s: f64,
        /// Rate of ψ, rad/s.
        pub psi_rate_rad_s: f64,
        /// Roll rate, rad/s.
        pub roll_rate_rad_s: f64,
        /// Current gyro bias estimate, rad/s.
        pub gyro_bias_rad_s: [f32; 3],
        /// 1 once aligned and converged, 0 otherwise (do not control on an invalid estimate).
        pub valid: u8,
        /// 1 while the robot is detected at rest (bias estimation running).
        pub stationary: u8,
        /// Pipe-frame turns (bends passed) the filter has been re-based by, wrapping; 0 before
        /// the first: tells the controller which pipe frame `q_wxyz` is in.
        pub frame_turns: u16,
    }
}

code_enum! {
    /// What the localizer is doing.
    LocalizerState / LocalizerStateCode {
        /// No route or no wheel data yet.
        Idle = 0,
        /// Particles spread (global start or after a recovery); not yet converged.
        Converging = 1,
        /// Converged and tracking.
        Tracking = 2,
        /// The measurements stopped fitting the estimate (kidnapped or map wrong); particles
        /// are being re-spread to recover.
        Lost = 3,
    }
}

bus_message! {
    /// Position estimate along the route (`pipebot/pose`, per navigation step and per range update).
    PoseEstimate, type_name = "pipebot.PoseEstimate.v2", version = 2, size = 80,
    {
        /// Sample header.
        pub header: Header,
        /// Estimated arc length along the route from insertion point A, m.
        pub arc_length_m: f64,
        /// Standard deviation of the arc length, m (honest: the true error lies inside 3σ).
        pub std_m: f64,
        /// Estimated speed along the route, m/s.
        pub speed_m_s: f64,
        /// Distance from the estimate to the start of the next configuration, m.
        pub distance_to_next_m: f64,
        /// Effective sample size as a fraction of the particle count (0–1].
        pub ess_fraction: f32,
        /// Index of the route segment the estimate lies in.
        pub segment: u32,
        /// Index of the next configuration in the route map (`u32::MAX`: none).
        pub next_config: u32,
        /// Mean likelihood of the last range measurement under the particles (a sudden drop
        /// that persists means the estimate is wrong).
        pub likelihood: f32,
        /// Kind of the next configuration.
        pub next_kind: ConfigKindCode,
        /// 1 when the filter has converged (spread below the configured threshold).
        pub converged: u8,
        /// What the localizer is doing.
        pub state: LocalizerStateCode,
        /// Reserved, zero.
        pub reserved: [u8; 5],
    }
}

bus_message! {
    /// What the navigator wants the controller to do (`pipebot/nav`).
    NavCommand, type_name = "pipebot.NavCommand.v4", version = 4, size = 96,
    {
        /// Sample header.
        pub header: Header,
        /// Phase 2: speed to track along the pipe, m/s (negative = backwards); phase 3: the
        /// centreline speed through the bend.
        pub speed_m_s: f64,
        /// Phase 1: arc length to hold, m (NaN: where phase 1 began). The controller holds the
        /// odometry position where phase 1 began; correcting it to this arc length needs the
        /// localizer and is the navigator's job (it commands a short phase 2 first).
        pub hold_arc_length_m: f64,
        /// Phase 3: rotation to perform, rad (positive about the bend's axis).
        pub turn_angle_rad: f64,
        /// Phase 3: orientation of the bend plane about the robot's x axis, rad (0 = turn
        /// towards +y, i.e. left; π/2 = up).
        pub turn_plane_rad: f64,
        /// Phase 3: centreline radius of the bend, m.
        pub bend_radius_m: f64,
        /// Phase 3: distance from the robot to the bend's start when the turn is first
        /// commanded, m (0: the bend starts here).
        pub turn_start_m: f64,
        /// Inner diameter of the pipe at the robot (from the map), m; 0: unknown (the
        /// controller keeps the diameter it has).
        pub diameter_m: f64,
        /// Route-map index of the configuration this command is about (`u32::MAX`: none); a
        /// new index starts a new turn.
        pub config_index: u32,
        /// Phase to run.
        pub phase: PhaseCode,
        /// Reserved, zero.
        pub reserved: [u8; 3],
        /// Fraction of the supply voltage the common mode may use, 0–1 (0 or NaN: all of it).
        /// Missions cruise below 1 so a recovery retry has torque in hand.
        pub effort: f32,
        /// Inclination of the pipe the command ends in, rad (+ uphill, from the map): in
        /// phases 1 and 2 the straight the robot is on, in phase 3 the straight after
        /// configuration `config_index`. The controller levels its pipe frame onto it when a
        /// turn completes; NaN: unknown (the frame is the turned one).
        pub pipe_inclination_rad: f32,
    }
}

impl Attitude {
    /// Whether every number of the estimate is finite (quaternion, angles, rates, bias): the
    /// filter never publishes one that is not, and a consumer treats such an estimate as
    /// invalid.
    pub fn is_finite(&self) -> bool {
        self.q_wxyz.iter().all(|v| v.is_finite())
            && [
                self.phi_rad,
                self.psi_rad,
                self.roll_rad,
                self.phi_rate_rad_s,
                self.psi_rate_rad_s,
                self.roll_rate_rad_s,
            ]
            .iter()
            .all(|v| v.is_finite())
            && self.gyro_bias_rad_s.iter().all(|v| v.is_finite())
    }
}

impl NavCommand {
    /// Phase 1 where the robot stands (held where phase 1 begins, the whole supply voltage),
    /// stamped `stamp_ns`, in a pipe of inner diameter `diameter_m` (m): the command a bench or
    /// a test gives to have the controller stabilise the robot in place.
    pub fn hold_here(stamp_ns: u64, diameter_m: f64) -> Self {
        Self {
            header: Header {
                stamp_ns,
                ..Header::default()
            },
            phase: Phase::Stabilise.into(),
            hold_arc_length_m: f64::NAN,
            diameter_m,
            config_index: u32::MAX,
            effort: 1.0,
            pipe_inclination_rad: f32::NAN,
            ..Self::default()
        }
    }
}

bus_message! {
    /// Motor outputs from the controller (`pipebot/motor/cmd`; exactly one publisher).
    MotorCommand, type_name = "pipebot.MotorCommand.v1", version = 1, size = 40,
    {
        /// Sample header; `stamp_ns` is when the controller computed it.
        pub header: Header,
        /// Voltage per motor, V (sign = direction; the driver converts to PWM duty with the
        /// measured battery voltage).
        pub volts: [f32; 3],
        /// Mode per motor.
        pub modes: [MotorModeCode; 3],
        /// Controller phase that produced the command (for diagnostics).
        pub phase: PhaseCode,
    }
}

bus_message! {
    /// Arming and mode of the watchdog (`pipebot/safety`; exactly one publisher; fixed rate).
    SafetyState, type_name = "pipebot.SafetyState.v2", version = 2, size = 96,
    {
        /// Sample header.
        pub header: Header,
        /// 1 when the motors may be driven; the motor driver brakes without a fresh armed sample.
        pub armed: u8,
        /// Current mode.
        pub mode: SafetyModeCode,
        /// Machine-readable reason of the last transition (a [`SafetyReason`] code; 0 = none).
        pub reason: u16,
        /// Number of the recovery attempt in progress (0 = none).
        pub recovery_attempt: u16,
        /// Recovery step in progress (meaningful in mode `Recovering`).
        pub recovery_step: RecoveryStepCode,
        /// 1 while an alarm is raised (safe stop, a fault that needs an operator).
        pub alarm: u8,
        /// Recovering: the speed the navigator is to command along the pipe, m/s (0: hold).
        pub speed_m_s: f32,
        /// Recovering: the effort (fraction of the supply voltage) for the common mode, 0–1.
        pub effort: f32,
        /// Active failsafes and detectors, `SAFETY_FLAG_*` bits.
        pub flags: u32,
        /// Robot position (the localizer's arc length) at the last transition, m.
        pub position_m: f32,
        /// Human-readable reason, e.g. "stall: wheel 2 not turning at 1.2 A".
        pub detail: FixedStr<48>,
    }
}

bus_message! {
    /// Liveness of one component (`pipebot/heartbeat`, every component, about 10 Hz).
    Heartbeat, type_name = "pipebot.Heartbeat.v1", version = 1, size = 72,
    {
        /// Sample header; `source` identifies the component.
        pub header: Header,
        /// The component's loop iterations so far (a stuck loop stops counting).
        pub tick: u64,
        /// Component name as the supervisor knows it.
        pub component: FixedStr<24>,
        /// Process id of the process the component runs in.
        pub pid: u32,
        /// Times the supervisor restarted the component.
        pub restarts: u32,
        /// Life-cycle state.
        pub state: ComponentStateCode,
        /// Reserved, zero.
        pub reserved: [u8; 7],
    }
}

bus_message! {
    /// Serial-link statistics and clock sync (`pipebot/link`, about 1 Hz and on state changes).
    LinkStats, type_name = "pipebot.LinkStats.v2", version = 2, size = 216,
    {
        /// Sample header.
        pub header: Header,
        /// Frames decoded and accepted.
        pub frames_ok: u64,
        /// Frames dropped for a CRC mismatch.
        pub crc_errors: u64,
        /// Frames dropped for a length that does not match their message type.
        pub length_errors: u64,
        /// Frames dropped for invalid COBS encoding.
        pub cobs_errors: u64,
        /// Frames dropped for exceeding the maximum frame length.
        pub oversize_errors: u64,
        /// Frames with a protocol version other than ours.
        pub version_errors: u64,
        /// Frames with an unknown message type (counted and ignored).
        pub unknown_types: u64,
        /// Times the decoder resynchronised on a delimiter after garbage.
        pub resyncs: u64,
        /// MCU resets seen (new boot counter in a hello).
        pub mcu_resets: u64,
        /// Times the port was reopened after the device went away.
        pub reconnects: u64,
        /// Bytes received.
        pub bytes_rx: u64,
        /// Bytes sent.
        pub bytes_tx: u64,
        /// Frames sent.
        pub frames_tx: u64,
        /// Frames the MCU rejected (error/nack replies).
        pub nacks: u64,
        /// Estimated host minus MCU clock, ns.
        pub clock_offset_ns: i64,
        /// Estimated MCU clock drift relative to the host, parts per billion.
        pub clock_drift_ppb: f64,
        /// Last heartbeat round trip, ns.
        pub rtt_ns: u64,
        /// MCU boot counter from the last hello.
        pub boot_counter: u32,
        /// Link state.
        pub state: LinkStateCode,
        /// Reserved, zero.
        pub reserved: [u8; 3],
        /// Frames dropped for an impossible field value behind a valid CRC.
        pub invalid_fields: u64,
        /// MCU frames lost: sequence numbers never received (reordering within 64 allowed),
        /// since the port opened or the MCU last reset; a frame the MCU dropped for a full
        /// transmit buffer included.
        pub seq_lost: u64,
        /// Frames that arrived after a later-numbered one (within the reordering window).
        pub seq_late: u64,
        /// Frames received twice.
        pub seq_duplicates: u64,
        /// Sequence jumps too far to be losses (counted apart, not as lost frames).
        pub seq_discontinuities: u64,
        /// Frames the MCU itself dropped for a full transmit buffer (its `Status` count).
        pub mcu_tx_dropped: u64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hold_here_is_phase_1_at_the_start_with_full_effort() {
        let c = NavCommand::hold_here(42, 0.3556);
        assert_eq!(c.header.stamp_ns, 42);
        assert_eq!(c.phase.get(), Some(Phase::Stabilise));
        assert!(c.hold_arc_length_m.is_nan(), "held where phase 1 begins");
        assert_eq!(
            (c.diameter_m, c.effort, c.config_index),
            (0.3556, 1.0, u32::MAX)
        );
        assert_eq!(c.speed_m_s, 0.0);
    }

    fn check<T: BusMessage>() {
        // SAFETY: type_name only returns the static string the derive was given.
        #[allow(unsafe_code)]
        let iox_name = unsafe { <T as ZeroCopySend>::type_name() };
        assert_eq!(
            iox_name,
            T::TYPE_NAME,
            "type_name attribute and TYPE_NAME differ"
        );
        assert!(
            T::TYPE_NAME.starts_with("pipebot.")
                && T::TYPE_NAME.ends_with(&format!(".v{}", T::LAYOUT_VERSION)),
            "{} does not carry its layout version {}",
            T::TYPE_NAME,
            T::LAYOUT_VERSION
        );
        assert_eq!(core::mem::align_of::<T>(), 8);
        let json = serde_json::to_string(&T::default()).unwrap();
        assert!(json.contains("\"stamp_ns\":0"), "{json}");
    }

    #[test]
    fn type_names_carry_layout_versions() {
        check::<ImuSample>();
        check::<RangeSample>();
        check::<WheelState>();
        check::<Attitude>();
        check::<PoseEstimate>();
        check::<NavCommand>();
        check::<MotorCommand>();
        check::<SafetyState>();
        check::<Heartbeat>();
        check::<LinkStats>();
    }

    #[test]
    fn codes_decode_and_reject_unknown() {
        for m in MotorMode::ALL {
            assert_eq!(MotorModeCode::from(*m).get(), Some(*m));
        }
        assert_eq!(MotorModeCode(200).get(), None);
        assert_eq!(format!("{:?}", PhaseCode(9)), "unknown(9)");
        assert_eq!(
            serde_json::to_string(&PhaseCode::from(Phase::Steer)).unwrap(),
            "\"Steer\""
        );
    }
}

/// [`SafetyState::flags`] bit: a wheel stalls (commanded, not turning, current high).
pub const SAFETY_FLAG_STALL: u32 = 1 << 0;
/// [`SafetyState::flags`] bit: the wheels slip (turning, no progress seen by the rangefinder).
pub const SAFETY_FLAG_SLIP: u32 = 1 << 1;
/// [`SafetyState::flags`] bit: no progress along the mission for too long.
pub const SAFETY_FLAG_NO_PROGRESS: u32 = 1 << 2;
/// [`SafetyState::flags`] bit: a component's heartbeat is missing or its node died.
pub const SAFETY_FLAG_COMPONENT_DEAD: u32 = 1 << 3;
/// [`SafetyState::flags`] bit: the serial link is down.
pub const SAFETY_FLAG_LINK_DOWN: u32 = 1 << 4;
/// [`SafetyState::flags`] bit: the MCU reset (held until the link has been up for a while).
pub const SAFETY_FLAG_MCU_RESET: u32 = 1 << 5;
/// [`SafetyState::flags`] bit: the IMU's samples are frozen or saturated.
pub const SAFETY_FLAG_IMU_FAULT: u32 = 1 << 6;
/// [`SafetyState::flags`] bit: no echo from the rangefinder for too long.
pub const SAFETY_FLAG_RANGE_SILENT: u32 = 1 << 7;
/// [`SafetyState::flags`] bit: one encoder silent while the others turn.
pub const SAFETY_FLAG_ENCODER_DROPOUT: u32 = 1 << 8;
/// [`SafetyState::flags`] bit: attitude beyond its limits.
pub const SAFETY_FLAG_ATTITUDE: u32 = 1 << 9;
/// [`SafetyState::flags`] bit: remaining battery range below the way back plus margin.
pub const SAFETY_FLAG_BATTERY: u32 = 1 << 10;
/// [`SafetyState::flags`] bit: the watchdog asks the navigator to end the inspection and head
/// for the nearer exit (`watchdog.on_battery = "return"`); latched until a new mission.
pub const SAFETY_FLAG_RETURN: u32 = 1 << 11;
/// [`SafetyState::flags`] bit: disarmed because no mission is active (the motors are armed
/// only while a mission runs, or in the manual mode).
pub const SAFETY_FLAG_NO_MISSION: u32 = 1 << 12;
/// [`SafetyState::flags`] bit: armed by the bench's manual mode (`watchdog.manual`), with or
/// without a mission.
pub const SAFETY_FLAG_MANUAL: u32 = 1 << 13;
/// [`SafetyState::flags`] bit: a process that is not the daemon publishes on a topic that can
/// move a wheel (its samples are refused; `detail` names it while no other cause is shown).
pub const SAFETY_FLAG_FOREIGN_PUBLISHER: u32 = 1 << 14;
/// [`SafetyState::flags`] bit: the attitude or pose estimate is non-finite, or the attitude
/// stays invalid while the IMU streams (the IMU fault's action applies).
pub const SAFETY_FLAG_ESTIMATE_INVALID: u32 = 1 << 15;

/// [`ControllerStatus::flags`] bit: the attitude estimate was invalid (motors braked).
pub const CONTROL_FLAG_ATTITUDE_INVALID: u8 = 1 << 0;
/// [`ControllerStatus::flags`] bit: the stabiliser's torques were scaled to the torque limit.
pub const CONTROL_FLAG_TORQUE_LIMITED: u8 = 1 << 1;
/// [`ControllerStatus::flags`] bit: a motor voltage hit the supply limit.
pub const CONTROL_FLAG_VOLTAGE_LIMITED: u8 = 1 << 2;
/// [`ControllerStatus::flags`] bit: the wheel or attitude inputs are stale (motors braked).
pub const CONTROL_FLAG_INPUT_STALE: u8 = 1 << 3;

bus_message! {
    /// The motion controller's state (`pipebot/controller/status`, every control step).
    ControllerStatus, type_name = "pipebot.ControllerStatus.v2", version = 2, size = 144,
    {
        /// Sample header; `stamp_ns` is that of the inputs the step ran on.
        pub header: Header,
        /// Control steps run.
        pub steps: u64,
        /// φ error against the reference (pipe frame, or the turn's progress in phase 3), rad.
        pub phi_err_rad: f32,
        /// ψ error against the reference, rad.
        pub psi_err_rad: f32,
        /// Speed along the pipe from the wheel odometry, m/s.
        pub speed_m_s: f32,
        /// Speed reference after the slope limit, m/s.
        pub speed_ref_m_s: f32,
        /// Phase 1: odometry position minus the held position, m.
        pub position_error_m: f32,
        /// Phase 3: rotation reached about the turn axis, rad.
        pub turn_reached_rad: f32,
        /// Phase 3: rotation to reach, rad.
        pub turn_target_rad: f32,
        /// Stabiliser's differential wheel torques, N·m (sum zero).
        pub diff_torque_nm: [f32; 3],
        /// Common-mode motor voltage, V.
        pub common_v: f32,
        /// Period of this step from the input stamps, s.
        pub dt_s: f32,
        /// Pipe diameter the gains are for, m.
        pub diameter_m: f32,
        /// Steps run without fresh inputs at the deadline.
        pub deadline_misses: u32,
        /// Steps with unusable inputs (invalid attitude, non-finite values, stale wheels).
        pub invalid_inputs: u32,
        /// Steps with a torque or voltage limit active.
        pub saturated_steps: u32,
        /// Route-map index of the configuration being passed (`u32::MAX`: none).
        pub config_index: u32,
        /// Phase running.
        pub phase: PhaseCode,
        /// Phase 3 error check: a [`TurnStatus`] code (0 inactive, 1 approaching, 2 turning,
        /// 3 complete, 4 overshoot, 5 no progress).
        pub turn_status: u8,
        /// `CONTROL_FLAG_*` bits.
        pub flags: u8,
        /// Reserved, zero.
        pub reserved: u8,
        /// Pipe-frame turns (phase-3 bends completed) of the mission so far; the driver thread
        /// re-bases its attitude filter by `frame_turn_wxyz` once per new value (every status
        /// repeats it, so a lost sample does not lose the re-base).
        pub frame_turns: u32,
        /// Reserved, zero.
        pub reserved2: u32,
        /// The last completed turn: rotation from the pipe frame before it to the one after,
        /// in the frame before, unit quaternion (w, x, y, z); identity before the first turn.
        pub frame_turn_wxyz: [f64; 4],
    }
}

code_enum! {
    /// The mission's state (the paper's fig. 15).
    MissionState / MissionStateCode {
        /// No mission.
        Idle = 0,
        /// Waiting for the attitude and the localizer before moving off.
        Starting = 1,
        /// Phase 2 along a straight.
        Travelling = 2,
        /// Phase 1 at a stop mark, dwelling (measurements).
        Dwelling = 3,
        /// Phase 3 through a configuration.
        Steering = 4,
        /// Paused by an operator: stopped stabilised.
        Paused = 5,
        /// Reached B and stopped stabilised.
        Completed = 6,
        /// Stopped: the mission cannot go on (reason given).
        Failed = 7,
        /// Aborted by an operator: stopped stabilised.
        Aborted = 8,
        /// Back at the insertion point A after a return (battery): stopped stabilised, the
        /// inspection incomplete.
        Returned = 9,
    }
}

bus_message! {
    /// The navigator's mission status (`pipebot/mission/status`, about 10 Hz and on changes).
    MissionStatus, type_name = "pipebot.MissionStatus.v1", version = 1, size = 144,
    {
        /// Sample header.
        pub header: Header,
        /// Estimated arc length travelled from A, m.
        pub arc_length_m: f64,
        /// Length of the route to B's stop mark, m.
        pub route_length_m: f64,
        /// Time since the mission started, s.
        pub elapsed_s: f64,
        /// Estimated time to B at the mission speed, dwells included, s.
        pub eta_s: f64,
        /// Progress along the route, 0–1.
        pub progress: f32,
        /// Mission number since the daemon started (0: none yet).
        pub mission_id: u32,
        /// Index of the configuration being approached or passed (`u32::MAX`: none; the
        /// configuration count: B).
        pub config_index: u32,
        /// Configurations on the route.
        pub config_count: u32,
        /// Stops made so far.
        pub stops_done: u32,
        /// State.
        pub state: MissionStateCode,
        /// Reserved, zero.
        pub reserved: [u8; 3],
        /// Why the mission failed or was refused, or what it is doing.
        pub detail: FixedStr<64>,
    }
}

bus_message! {
    /// The measurement hook (`pipebot/mission/measure`): the robot stopped stabilised at a
    /// configuration's mark (`started` = 1) or moves on (`started` = 0).
    MeasureEvent, type_name = "pipebot.MeasureEvent.v1", version = 1, size = 88,
    {
        /// Sample header.
        pub header: Header,
        /// Estimated arc length of the stop, m.
        pub arc_length_m: f64,
        /// Its standard deviation, m.
        pub std_m: f64,
        /// Dwell planned at this stop, s.
        pub dwell_s: f64,
        /// Configuration index (the configuration count: B).
        pub config_index: u32,
        /// 1 at the dwell's start, 0 at its end.
        pub started: u8,
        /// Reserved, zero.
        pub reserved: [u8; 3],
        /// The measurement the map asks for (`"water-quality"`, …; empty: none).
        pub measure: FixedStr<32>,
    }
}

code_enum! {
    /// What a mission request asks for.
    MissionAction / MissionActionCode {
        /// Report the status only.
        Status = 0,
        /// Start a mission on the route file `route_path` (absolute; required).
        Start = 1,
        /// Stop stabilised where the robot is, keeping the mission.
        Pause = 2,
        /// Go on after a pause.
        Resume = 3,
        /// End the mission, stopped stabilised.
        Abort = 4,
    }
}

bus_message! {
    /// A request to the navigator's mission service (`pipebot/mission/control`,
    /// request-response).
    MissionRequest, type_name = "pipebot.MissionRequest.v1", version = 1, size = 280,
    {
        /// Sample header.
        pub header: Header,
        /// Mission speed along straights, m/s (0: the configured default).
        pub speed_m_s: f64,
        /// What to do.
        pub action: MissionActionCode,
        /// Reserved, zero.
        pub reserved: [u8; 7],
        /// Route map file for `Start`, absolute (the requesting tool resolves it).
        pub route_path: FixedStr<240>,
    }
}

bus_message! {
    /// The navigator's answer to a [`MissionRequest`].
    MissionReply, type_name = "pipebot.MissionReply.v1", version = 1, size = 280,
    {
        /// Sample header.
        pub header: Header,
        /// The mission status after the request.
        pub status: MissionStatus,
        /// 1 when the request was carried out, 0 when refused.
        pub accepted: u8,
        /// Reserved, zero.
        pub reserved: [u8; 7],
        /// Why it was refused, or what was done (e.g. the route's file:line error).
        pub message: FixedStr<104>,
    }
}

code_enum! {
    /// A quantity the robot measures in the water main: the five EZO circuits and the line
    /// pressure transducer.
    Quantity / QuantityCode {
        /// pH (EZO-pH), pH units.
        Ph = 0,
        /// Oxidation-reduction potential (EZO-ORP), mV.
        Orp = 1,
        /// Electrical conductivity, temperature-compensated to 25 °C (EZO-EC), µS/cm.
        Conductivity = 2,
        /// Dissolved oxygen (EZO-DO), mg/L.
        DissolvedOxygen = 3,
        /// Water temperature (EZO-RTD), °C.
        Temperature = 4,
        /// Line pressure, gauge (the ratiometric transducer), kPa.
        Pressure = 5,
    }
}

impl Quantity {
    /// The unit the value is in, as shown in reports (`pH`, `mV`, `µS/cm`, `mg/L`, `°C`, `kPa`).
    pub const fn unit(self) -> &'static str {
        match self {
            Quantity::Ph => "pH",
            Quantity::Orp => "mV",
            Quantity::Conductivity => "µS/cm",
            Quantity::DissolvedOxygen => "mg/L",
            Quantity::Temperature => "°C",
            Quantity::Pressure => "kPa",
        }
    }

    /// The short lower-case name the configuration and the CLI use (`ph`, `orp`, `ec`, `do`,
    /// `rtd`, `pressure`).
    pub const fn key(self) -> &'static str {
        match self {
            Quantity::Ph => "ph",
            Quantity::Orp => "orp",
            Quantity::Conductivity => "ec",
            Quantity::DissolvedOxygen => "do",
            Quantity::Temperature => "rtd",
            Quantity::Pressure => "pressure",
        }
    }

    /// The quantity named `key` (see [`Quantity::key`]).
    pub fn from_key(key: &str) -> Option<Self> {
        Self::ALL.iter().copied().find(|q| q.key() == key)
    }
}

code_enum! {
    /// Outcome of one probe reading: a value only with `Ok`; anything else is a fault named
    /// in the reading's `detail`, and its value is 0 and meaningless.
    ProbeStatus / ProbeStatusCode {
        /// A value checked against the circuit's reply rules and physical range.
        Ok = 0,
        /// The circuit reports no probe (RTD −1023 °C) or is not at its address (NACK).
        NoProbe = 1,
        /// No answer in time (a hung circuit, a silent MCU).
        Timeout = 2,
        /// A reply that breaks the circuit's rules (bad code, bad text, wrong field count).
        Garbage = 3,
        /// The circuit refused the command (response code 2).
        Syntax = 4,
        /// The I²C bus failed (data NACK, bus error, MCU queue full).
        BusError = 5,
        /// A well-formed value outside the quantity's physical range.
        OutOfRange = 6,
        /// The transducer's output is outside its live band (open wire, short to supply).
        SensorFault = 7,
        /// The MCU link is down: nothing was read.
        LinkDown = 8,
    }
}

/// [`ProbeReading::flags`]: the value was read with the RTD's water temperature as the
/// circuit's compensation temperature.
pub const PROBE_FLAG_TEMP_COMPENSATED: u8 = 1 << 0;
/// [`ProbeReading::flags`]: the value is inside the sensor's fault band but outside its
/// specified range (pressure transducer below 0.5 V or above 4.5 V): kept, not trusted.
pub const PROBE_FLAG_OUT_OF_SPEC: u8 = 1 << 1;

bus_message! {
    /// One reading of one probe (`pipebot/probe/reading`), published by the node as each
    /// reading cycle's reply arrives; the line pressure comes on `pipebot/pressure`.
    ProbeReading, type_name = "pipebot.ProbeReading.v1", version = 1, size = 88,
    {
        /// Sample header; `stamp_ns` is when the circuit's reply was read.
        pub header: Header,
        /// The value in [`Quantity::unit`]; 0 unless `status` is `Ok`.
        pub value: f64,
        /// Compensation temperature the circuit used, °C (NaN-free: 0 when not compensated).
        pub compensation_c: f32,
        /// The reading cycle this belongs to (one cycle reads every fitted circuit once).
        pub cycle: u32,
        /// Which quantity.
        pub quantity: QuantityCode,
        /// Whether it is a value.
        pub status: ProbeStatusCode,
        /// `PROBE_FLAG_*` bits.
        pub flags: u8,
        /// Calibration points the circuit reports (`Cal,?`); 255: not asked yet.
        pub calibration_points: u8,
        /// Reserved, zero.
        pub reserved: [u8; 4],
        /// What went wrong, with the circuit, the command and the bytes read; empty when `Ok`.
        pub detail: FixedStr<40>,
    }
}

bus_message! {
    /// One line-pressure sample from the transducer on the MCU's ADC (`pipebot/pressure`,
    /// 10 Hz by default).
    PressureSample, type_name = "pipebot.PressureSample.v1", version = 1, size = 48,
    {
        /// Sample header; `stamp_ns` is the MCU's sampling time on the host clock.
        pub header: Header,
        /// Gauge pressure, kPa; 0 unless `status` is `Ok`.
        pub pressure_kpa: f64,
        /// Raw ADC counts (0 … 1023).
        pub counts: u16,
        /// The MCU's sample index (a gap is a lost sample).
        pub index: u16,
        /// Whether it is a value (`Ok`, `SensorFault` or `LinkDown`).
        pub status: ProbeStatusCode,
        /// `PROBE_FLAG_OUT_OF_SPEC` when outside 0.5 … 4.5 V but not a fault.
        pub flags: u8,
        /// Reserved, zero.
        pub reserved: [u8; 10],
    }
}

/// [`Measurement::flags`]: the readings met the settling rule (slope and spread over the
/// window).
pub const MEAS_FLAG_SETTLED: u16 = 1 << 0;
/// [`Measurement::flags`]: the settling timeout or the dwell's limit came first; the value is
/// the last window's estimate (as a settled one is), not a settled one.
pub const MEAS_FLAG_TIMED_OUT: u16 = 1 << 1;
/// [`Measurement::flags`]: the value lies outside the span of the probe's calibration points.
pub const MEAS_FLAG_OUT_OF_CAL_RANGE: u16 = 1 << 2;
/// [`Measurement::flags`]: the probe's last calibration is older than the configured limit.
pub const MEAS_FLAG_CAL_STALE: u16 = 1 << 3;
/// [`Measurement::flags`]: the probe has never been calibrated (no record, or `Cal,?` 0).
pub const MEAS_FLAG_NOT_CALIBRATED: u16 = 1 << 4;
/// [`Measurement::flags`]: every reading in the window was temperature-compensated.
pub const MEAS_FLAG_TEMP_COMPENSATED: u16 = 1 << 5;
/// [`Measurement::flags`]: no valid reading at all (the probe answered faults or nothing):
/// `value` is 0 and meaningless.
pub const MEAS_FLAG_NO_READING: u16 = 1 << 6;
/// [`Measurement::flags`]: some of the probe's readings at this stop were faults.
pub const MEAS_FLAG_FAULTS_SEEN: u16 = 1 << 7;

bus_message! {
    /// The measured value of one quantity at one stop (`pipebot/measurement`), published by
    /// the measurement service at the end of a stop's measurement.
    Measurement, type_name = "pipebot.Measurement.v1", version = 1, size = 104,
    {
        /// Sample header; `stamp_ns` is when the measurement ended.
        pub header: Header,
        /// The value in the quantity's unit: the settling window's line fit at the window's
        /// end (the pressure: the window's mean).
        pub value: f64,
        /// Estimated arc length of the stop, m.
        pub arc_length_m: f64,
        /// Its standard deviation, m.
        pub std_m: f64,
        /// When the measurement started (the dwell's start), host monotonic ns.
        pub started_ns: u64,
        /// Time from the dwell's start to the settled window's end (or to the timeout), s.
        pub settling_s: f32,
        /// Standard deviation of the readings about the window's line fit (the pressure:
        /// about its mean), in the unit.
        pub spread: f32,
        /// Slope of the window's line fit, unit per minute.
        pub slope_per_min: f32,
        /// Configuration index of the stop (the configuration count: B).
        pub config_index: u32,
        /// Mission the stop belongs to.
        pub mission_id: u32,
        /// Days since the probe's last calibration; 65535: never calibrated (or not a probe
        /// that calibrates, the pressure).
        pub calibration_age_days: u16,
        /// Valid readings in the window.
        pub samples: u16,
        /// `MEAS_FLAG_*` bits.
        pub flags: u16,
        /// Which quantity.
        pub quantity: QuantityCode,
        /// Reserved, zero.
        pub reserved: [u8; 5],
        /// The configuration's name on the route map (`"T1"`, …; empty if it has none).
        pub config_name: FixedStr<16>,
    }
}

code_enum! {
    /// Where the measurement at a stop stands.
    MeasurementState / MeasurementStateCode {
        /// No stop being measured.
        Idle = 0,
        /// Reading the probes, waiting for them to settle.
        Measuring = 1,
        /// Every quantity settled or timed out; its `Measurement`s are published.
        Done = 2,
        /// Cut short (the dwell ended, the mission stopped); what was settled is published.
        Aborted = 3,
    }
}

bus_message! {
    /// The measurement service's state (`pipebot/measurement/status`): the navigator ends a
    /// dwell early once it reads `Done` for its stop, and not before its minimum dwell.
    MeasurementStatus, type_name = "pipebot.MeasurementStatus.v1", version = 1, size = 56,
    {
        /// Sample header.
        pub header: Header,
        /// The dwell's start this refers to (the `MeasureEvent`'s stamp), host monotonic ns.
        pub started_ns: u64,
        /// Configuration index of the stop.
        pub config_index: u32,
        /// Quantities settled so far.
        pub settled: u8,
        /// Quantities measured at this stop.
        pub total: u8,
        /// Where it stands.
        pub state: MeasurementStateCode,
        /// Reserved, zero.
        pub reserved: [u8; 1],
        /// Seconds since the dwell's start.
        pub elapsed_s: f32,
        /// Reserved, zero.
        pub reserved2: [u8; 12],
    }
}

code_enum! {
    /// What a probe request asks for.
    ProbeAction / ProbeActionCode {
        /// The fitted probes, their calibration state and dates.
        List = 0,
        /// One reading of every fitted probe (or of `quantity`'s).
        Read = 1,
        /// Calibrate `quantity` at `point` with the standard's `value`.
        Calibrate = 2,
        /// Clear `quantity`'s calibration.
        ClearCalibration = 3,
    }
}

code_enum! {
    /// A calibration point of an EZO circuit (its datasheet's `Cal` command).
    CalPoint / CalPointCode {
        /// pH mid point (`Cal,mid,<pH>`; first, clears the others).
        Mid = 0,
        /// pH low point (`Cal,low,<pH>`), EC low point (`Cal,low,<µS/cm>`).
        Low = 1,
        /// pH high point (`Cal,high,<pH>`), EC high point (`Cal,high,<µS/cm>`).
        High = 2,
        /// EC dry calibration (`Cal,dry`; first).
        Dry = 3,
        /// One-point calibration: EC `Cal,<µS/cm>`, ORP `Cal,<mV>`, RTD `Cal,<°C>`.
        Single = 4,
        /// DO in air, 100 % saturation (`Cal`).
        Atmospheric = 5,
        /// DO zero solution (`Cal,0`).
        Zero = 6,
    }
}

bus_message! {
    /// A request to the probe service (`pipebot/probe/control`, request-response), and the
    /// same request forwarded to the node (`pipebot/probe/cmd`).
    ProbeRequest, type_name = "pipebot.ProbeRequest.v1", version = 1, size = 48,
    {
        /// Sample header.
        pub header: Header,
        /// Set by the requester; the reply carries it back.
        pub request_id: u64,
        /// The standard's value for `Calibrate` (pH, µS/cm, mV, °C), else 0.
        pub value: f64,
        /// What to do.
        pub action: ProbeActionCode,
        /// Which probe (`Calibrate`, `ClearCalibration`, and a `Read` of one probe);
        /// [`PROBE_ALL`] for `List` and a `Read` of every fitted probe.
        pub quantity: QuantityCode,
        /// Which calibration point (`Calibrate`).
        pub point: CalPointCode,
        /// Reserved, zero.
        pub reserved: [u8; 5],
    }
}

/// [`ProbeRequest::quantity`] of a `List`, and of a `Read` of every fitted probe: no single
/// quantity (a code no [`Quantity`] has).
pub const PROBE_ALL: QuantityCode = QuantityCode(255);

bus_message! {
    /// The answer to a [`ProbeRequest`] (the service's reply, and the node's on
    /// `pipebot/probe/reply`).
    ProbeReply, type_name = "pipebot.ProbeReply.v2", version = 2, size = 1040,
    {
        /// Sample header.
        pub header: Header,
        /// The request's id.
        pub request_id: u64,
        /// 1 when the request was carried out, 0 when refused or failed.
        pub accepted: u8,
        /// After `Calibrate` or `ClearCalibration`: the calibration points the circuit
        /// reports (`Cal,?`); 255 otherwise or unknown.
        pub calibration_points: u8,
        /// The request's quantity.
        pub quantity: QuantityCode,
        /// Reserved, zero.
        pub reserved: [u8; 5],
        /// What was done or why not; for `List` and `Read` one line per probe (room for five
        /// lines of a circuit's state with its calibration date and age appended).
        pub message: FixedStr<1000>,
    }
}
