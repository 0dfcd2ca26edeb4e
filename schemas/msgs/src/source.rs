//! Source ids: who produced a sample (`Header::source`).
//!
//! The upper 16 bits name the component, the lower 16 bits an instance (a wheel, a second
//! IMU), so one id both routes and identifies.

/// Builds a source id from a component and an instance number.
pub const fn id(component: u16, instance: u16) -> u32 {
    ((component as u32) << 16) | instance as u32
}

/// The component part of a source id.
pub const fn component(source: u32) -> u16 {
    (source >> 16) as u16
}

/// Not set.
pub const UNKNOWN: u16 = 0;
/// The serial link to the MCU.
pub const LINK: u16 = 1;
/// The BMI160 IMU driver.
pub const BMI160: u16 = 2;
/// The HC-SR04 rangefinder driver.
pub const HCSR04: u16 = 3;
/// The encoder + L298N motor driver.
pub const MOTOR: u16 = 4;
/// The attitude filter.
pub const ATTITUDE: u16 = 5;
/// The motion controller.
pub const CONTROLLER: u16 = 6;
/// The particle-filter localizer.
pub const LOCALIZER: u16 = 7;
/// The navigator.
pub const NAVIGATOR: u16 = 8;
/// The watchdog.
pub const WATCHDOG: u16 = 9;
/// The recorder.
pub const RECORDER: u16 = 10;
/// The simulator (ground truth, virtual MCU).
pub const SIM: u16 = 11;
/// The supervisor of the daemon.
pub const SUPERVISOR: u16 = 12;
/// The EZO water-quality circuits' driver (pH, ORP, EC, DO, RTD readings).
pub const EZO: u16 = 13;
/// The line-pressure transducer's driver.
pub const PRESSURE: u16 = 14;
/// The probe service (calibration and one-off reads of the water-quality probes).
pub const PROBES: u16 = 15;
/// The measurement at the stops.
pub const MEASUREMENT: u16 = 16;
/// The live view (the Foxglove WebSocket server).
pub const FOXGLOVE: u16 = 17;
/// A diagnostic or test tool outside the daemon.
pub const TOOL: u16 = 0xFFFF;

/// Human-readable name of a source id's component.
pub fn component_name(source: u32) -> &'static str {
    match component(source) {
        LINK => "link",
        BMI160 => "bmi160",
        HCSR04 => "hcsr04",
        MOTOR => "motor",
        ATTITUDE => "attitude",
        CONTROLLER => "controller",
        LOCALIZER => "localizer",
        NAVIGATOR => "navigator",
        WATCHDOG => "watchdog",
        RECORDER => "recorder",
        SIM => "sim",
        SUPERVISOR => "supervisor",
        EZO => "ezo",
        PRESSURE => "pressure",
        PROBES => "probes",
        MEASUREMENT => "measurement",
        FOXGLOVE => "foxglove",
        TOOL => "tool",
        _ => "unknown",
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn round_trip() {
        let s = super::id(super::MOTOR, 2);
        assert_eq!(super::component(s), super::MOTOR);
        assert_eq!(s & 0xFFFF, 2);
        assert_eq!(super::component_name(s), "motor");
    }
}
