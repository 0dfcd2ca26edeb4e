//! Lockstep mode: the plant stepped by a fixed step, as fast as the host goes, for closed-loop
//! tests of services without a pty or serial link.
//!
//! Deterministic: the same plant parameters (seeds included), the same step and the same
//! controller give bit-identical runs. The controller is called once per step with the plant
//! (read its sensors through the [`Plant`] trait) and the simulated time, and returns the
//! drives held over the next step.

use pipebot_plant_api::{Plant, WheelDrive};

use crate::plant::{PhysicalPlant, PhysicalPlantParams};

/// A plant driven in lockstep by fixed steps of simulated time.
#[derive(Debug, Clone)]
pub struct Lockstep<P: Plant = PhysicalPlant> {
    plant: P,
    dt_s: f64,
    steps: u64,
}

impl Lockstep<PhysicalPlant> {
    /// A physical plant of `params` stepped every `dt_s` seconds.
    pub fn physical(params: PhysicalPlantParams, dt_s: f64) -> Self {
        Self::new(PhysicalPlant::new(params), dt_s)
    }
}

impl<P: Plant> Lockstep<P> {
    /// `plant` stepped every `dt_s` seconds (> 0; e.g. 0.001 for a 1 kHz MCU loop).
    pub fn new(plant: P, dt_s: f64) -> Self {
        assert!(
            dt_s > 0.0 && dt_s.is_finite(),
            "lockstep step must be > 0 s"
        );
        Self {
            plant,
            dt_s,
            steps: 0,
        }
    }

    /// The fixed step, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Simulated time, s (steps × step, exact in integer steps).
    pub fn time_s(&self) -> f64 {
        self.steps as f64 * self.dt_s
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The plant.
    pub fn plant(&self) -> &P {
        &self.plant
    }

    /// The plant, mutable (to inject faults, move obstacles).
    pub fn plant_mut(&mut self) -> &mut P {
        &mut self.plant
    }

    /// Consumes the driver, returning the plant.
    pub fn into_plant(self) -> P {
        self.plant
    }

    /// One step with `drive` held.
    pub fn step(&mut self, drive: &[WheelDrive; 3]) {
        self.plant.step(self.dt_s, drive);
        self.steps += 1;
    }

    /// Steps for `seconds` of simulated time (rounded to whole steps) with `drive` held.
    pub fn run_for(&mut self, seconds: f64, drive: &[WheelDrive; 3]) {
        for _ in 0..self.steps_in(seconds) {
            self.step(drive);
        }
    }

    /// Steps for `seconds` of simulated time in closed loop: before each step,
    /// `controller(plant, time_s)` gives the drives for it.
    pub fn run_with(
        &mut self,
        seconds: f64,
        mut controller: impl FnMut(&P, f64) -> [WheelDrive; 3],
    ) {
        for _ in 0..self.steps_in(seconds) {
            let d = controller(&self.plant, self.time_s());
            self.step(&d);
        }
    }

    fn steps_in(&self, seconds: f64) -> u64 {
        (seconds.max(0.0) / self.dt_s).round() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::PlantNoise;
    use pipebot_wire::MotorMode;

    #[test]
    fn closed_loop_is_deterministic_and_tracks_a_speed() {
        let params = PhysicalPlantParams {
            noise: Some(PlantNoise::bmi160(42)),
            inertia_error_fraction: 0.2,
            actuation_delay_s: 0.002,
            ..PhysicalPlantParams::default()
        };
        let run = || {
            let mut ls = Lockstep::physical(params.clone(), 0.001);
            // A proportional speed loop on the encoders' wheel speeds: 0.3 m/s.
            ls.run_with(5.0, |p, _| {
                let w = p.wheel_speeds_rad_s();
                w.map(|w| {
                    let v = (6.0 + 8.0 * (0.3 / 0.05 - w)).clamp(-12.0, 12.0);
                    WheelDrive {
                        mode: MotorMode::Drive,
                        duty: v / 12.0,
                        voltage_v: v,
                    }
                })
            });
            ls
        };
        let (a, b) = (run(), run());
        assert_eq!(a.steps(), 5000);
        assert!((a.time_s() - 5.0).abs() < 1e-12);
        assert_eq!(a.plant().state(), b.plant().state());
        assert_eq!(a.plant().imu(), b.plant().imu());
        let v = a.plant().speed_m_s();
        assert!((v - 0.3).abs() < 0.03, "{v}");
    }
}
