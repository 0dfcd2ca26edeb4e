//! Test support shared by the driver's modules: a driver of the default configuration,
//! made ready to drive (link up, a 14 V battery, armed), and builders of the messages it
//! takes.

use pipebot_config::{MotorConfig, RobotConfig};
use pipebot_msgs::{
    Header, MotorCommand as BusMotorCommand, MotorMode as BusMotorMode, MotorModeCode, PhaseCode,
    SafetyMode, SafetyState,
};
use pipebot_wire::{
    EncoderCounts, Faults, FixedOffset, Message, MotorCommand, MotorSet, Outbox, Status,
};

use crate::{MotorDriver, MotorDriverConfig};

pub(crate) const MS: u64 = 1_000_000;

pub(crate) const TB: FixedOffset = FixedOffset { host_ns_at_zero: 0 };

pub(crate) fn cfg() -> MotorConfig {
    MotorConfig::default()
}

/// A driver without the resume hold: the tests that close and re-open the gate at one
/// instant judge each decision alone (`held_driver` has the default hold).
pub(crate) fn driver(motor: MotorConfig) -> MotorDriver {
    MotorDriver::new(
        &motor,
        &RobotConfig::default(),
        &MotorDriverConfig {
            resume_hold_ms: 0.0,
            ..MotorDriverConfig::default()
        },
    )
}

/// A driver with the default configuration, resume hold included, link up, battery read and
/// armed at 0.
pub(crate) fn held_driver(motor: MotorConfig) -> (MotorDriver, Outbox) {
    made_ready(MotorDriver::new(
        &motor,
        &RobotConfig::default(),
        &MotorDriverConfig::default(),
    ))
}

pub(crate) fn cmd(volts: [f32; 3], stamp_ns: u64) -> BusMotorCommand {
    BusMotorCommand {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        volts,
        modes: [MotorModeCode::from(BusMotorMode::Drive); 3],
        phase: PhaseCode::default(),
    }
}

pub(crate) fn safety(armed: bool, mode: SafetyMode, stamp_ns: u64) -> SafetyState {
    SafetyState {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        armed: u8::from(armed),
        mode: mode.into(),
        ..SafetyState::default()
    }
}

pub(crate) fn status(battery_mv: u16) -> Status {
    Status {
        battery_mv,
        motor_current_ma: None,
        faults: Faults::empty(),
        rx_frame_errors: 0,
        tx_frames_dropped: 0,
    }
}

pub(crate) fn motor_sets(out: &mut Outbox) -> Vec<MotorSet> {
    out.drain()
        .filter_map(|m| match m {
            Message::MotorSet(s) => Some(s),
            _ => None,
        })
        .collect()
}

pub(crate) fn is_brake(s: &MotorSet) -> bool {
    s.motors == [MotorCommand::BRAKE; 3]
}

/// A driver with link up, a 14 V battery (12 V after the 2 V drop) and a fresh armed
/// safety state at t = 0.
pub(crate) fn ready(motor: MotorConfig) -> (MotorDriver, Outbox) {
    made_ready(driver(motor))
}

/// `d` with link up, a 14 V battery and a fresh armed safety state at t = 0.
fn made_ready(mut d: MotorDriver) -> (MotorDriver, Outbox) {
    let mut out = Outbox::new();
    d.on_link_up(0, &mut out);
    d.on_status(&status(14_000));
    d.on_safety(&safety(true, SafetyMode::Normal, 0), 0);
    out.drain().count();
    (d, out)
}

pub(crate) trait TestDefault {
    fn default_for_test() -> Self;
}

impl TestDefault for EncoderCounts {
    fn default_for_test() -> Self {
        EncoderCounts {
            counts: [0; 3],
            last_edge_us: [0; 3],
        }
    }
}
