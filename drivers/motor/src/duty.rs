//! Voltage to duty: the controller's wheel voltages turned into the L298N's signed PWM
//! duty over the measured supply (`duty = V / (V_battery − bridge_drop_v)`, clamped to
//! `±max_duty`, times the motor's polarity, `round(duty · 32767)` on the wire), with the
//! voltage that clamp leaves reported back as applied.

use pipebot_msgs::{MotorCommand as BusMotorCommand, MotorMode as BusMotorMode};
use pipebot_wire::{MOTOR_DUTY_FULL_SCALE, MotorCommand, MotorMode, MotorSet};

use crate::{MOTORS, MotorDriver};

pub(crate) fn wire_brake_all() -> MotorSet {
    MotorSet {
        motors: [MotorCommand::BRAKE; MOTORS],
    }
}

impl MotorDriver {
    /// Wire outputs, applied voltages (V, robot sense) and modes for a command; `None` if the
    /// command is invalid.
    pub(crate) fn convert(
        &self,
        cmd: &BusMotorCommand,
        supply_v: f64,
    ) -> Option<(MotorSet, [f32; MOTORS], [BusMotorMode; MOTORS])> {
        let mut set = wire_brake_all();
        let mut applied = [0.0f32; MOTORS];
        let mut modes = [BusMotorMode::Brake; MOTORS];
        for i in 0..MOTORS {
            let mode = cmd.modes[i].get()?;
            modes[i] = mode;
            set.motors[i] = match mode {
                BusMotorMode::Drive => {
                    let v = f64::from(cmd.volts[i]);
                    if !v.is_finite() {
                        return None;
                    }
                    let duty = (v / supply_v).clamp(-self.max_duty, self.max_duty);
                    applied[i] = (duty * supply_v) as f32;
                    let raw = (duty * f64::from(MOTOR_DUTY_FULL_SCALE)).round() as i16;
                    MotorCommand {
                        mode: MotorMode::Drive,
                        duty: raw * i16::from(self.polarity[i]),
                    }
                }
                BusMotorMode::Brake => MotorCommand::BRAKE,
                BusMotorMode::Coast => MotorCommand::COAST,
            };
        }
        Some((set, applied, modes))
    }
}

#[cfg(test)]
mod tests {
    use pipebot_config::MotorConfig;
    use pipebot_msgs::{MotorMode as BusMotorMode, MotorModeCode};
    use pipebot_wire::{EncoderCounts, MotorCommand, MotorMode};

    use crate::test_support::*;
    use crate::*;

    #[test]
    fn duty_conversion_sign_and_polarity() {
        let (mut d, mut out) = ready(MotorConfig {
            polarity: [1, -1, 1],
            ..cfg()
        });
        // 12 V supply: +6 V = 50 %, −3 V = −25 %, +12 V = 100 %.
        d.on_command(&cmd([6.0, 6.0, -3.0], 0), 0, &mut out);
        let s = motor_sets(&mut out);
        assert_eq!(s.len(), 1);
        assert_eq!(
            s[0].motors,
            [
                MotorCommand {
                    mode: MotorMode::Drive,
                    duty: 16_384
                },
                MotorCommand {
                    mode: MotorMode::Drive,
                    duty: -16_384
                },
                MotorCommand {
                    mode: MotorMode::Drive,
                    duty: -8_192
                },
            ]
        );
        assert_eq!(d.state(), MotorState::Driving);
        assert_eq!(d.stats().commands_applied, 1);

        // Applied voltages are reported in the robot's forward sense, polarity undone.
        let ws = d.on_encoder_counts(&EncoderCounts::default_for_test(), 0, &TB);
        assert_eq!(ws.applied_v, [6.0, 6.0, -3.0]);
        assert_eq!(ws.gated, 0);
        assert_eq!(ws.battery_v, 14.0);
        assert_eq!(ws.modes, [MotorModeCode::from(BusMotorMode::Drive); 3]);
    }

    #[test]
    fn duty_uses_the_measured_battery_and_clamps() {
        let (mut d, mut out) = ready(MotorConfig {
            max_duty: 0.8,
            ..cfg()
        });
        d.on_status(&status(8_000)); // 6 V after the drop
        d.on_command(&cmd([3.0, 20.0, -20.0], 0), 0, &mut out);
        let s = motor_sets(&mut out);
        assert_eq!(s[0].motors[0].duty, 16_384, "3 V of 6 V");
        assert_eq!(s[0].motors[1].duty, 26_214, "clamped to +0.8");
        assert_eq!(s[0].motors[2].duty, -26_214, "clamped to −0.8");
        let ws = d.on_encoder_counts(&EncoderCounts::default_for_test(), 0, &TB);
        assert!((ws.applied_v[1] - 4.8).abs() < 1e-6);
        assert!((ws.applied_v[2] + 4.8).abs() < 1e-6);
    }

    #[test]
    fn command_modes_follow_the_l298n_table() {
        let (mut d, mut out) = ready(cfg());
        let mut c = cmd([5.0, 5.0, 5.0], 0);
        c.modes = [
            BusMotorMode::Drive.into(),
            BusMotorMode::Brake.into(),
            BusMotorMode::Coast.into(),
        ];
        d.on_command(&c, 0, &mut out);
        let s = motor_sets(&mut out);
        assert_eq!(s[0].motors[0].mode, MotorMode::Drive);
        assert_eq!(s[0].motors[1], MotorCommand::BRAKE);
        assert_eq!(s[0].motors[2], MotorCommand::COAST);

        // Unknown mode or non-finite voltage: brake everything.
        c.modes[2] = MotorModeCode(77);
        d.on_command(&c, 0, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
        d.on_command(&cmd([f32::NAN, 0.0, 0.0], 0), 0, &mut out);
        assert!(is_brake(&motor_sets(&mut out)[0]));
        assert_eq!(d.stats().gated_invalid_command, 2);
    }

    proptest::proptest! {
        #[test]
        fn duty_never_exceeds_max_and_keeps_the_sign(v in -100.0f32..100.0, mv in 3_000u16..30_000) {
            let (mut d, mut out) = ready(MotorConfig { max_duty: 0.9, ..cfg() });
            d.on_status(&status(mv));
            d.on_command(&cmd([v; 3], 0), 0, &mut out);
            let s = motor_sets(&mut out);
            let m = s[0].motors[0];
            proptest::prop_assert_eq!(m.mode, MotorMode::Drive);
            proptest::prop_assert!(i32::from(m.duty).abs() <= (0.9f64 * 32767.0).round() as i32);
            proptest::prop_assert!(f32::from(m.duty) * v >= 0.0);
        }
    }
}
