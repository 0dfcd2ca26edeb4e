//! The filter against the physical plant in lockstep: differential wheel voltages rotate the
//! body in the pipe; the filter's φ, ψ are compared with the plant's true attitude.
#![allow(missing_docs)]

use pipebot_attitude::{MahonyConfig, MahonyFilter};
use pipebot_msgs::{Attitude, Header, ImuSample};
use pipebot_plant::{Lockstep, PhysicalPlant, PhysicalPlantParams, PlantNoise};
use pipebot_vmcu::{Plant, WheelDrive};
use pipebot_wire::MotorMode;

const DT: f64 = 0.005; // the IMU's 200 Hz

fn drive(v: [f64; 3]) -> [WheelDrive; 3] {
    v.map(|voltage_v| WheelDrive {
        mode: MotorMode::Drive,
        duty: voltage_v / 12.0,
        voltage_v,
    })
}

fn imu_sample(p: &PhysicalPlant, stamp_ns: u64) -> ImuSample {
    let t = p.imu();
    ImuSample {
        header: Header {
            stamp_ns,
            ..Header::default()
        },
        accel_m_s2: t.specific_force_m_s2.map(|x| x as f32),
        gyro_rad_s: t.rate_rad_s.map(|x| x as f32),
        ..ImuSample::default()
    }
}

/// Rest 1 s, then a voltage schedule; returns the largest |φ − φ_true|, |ψ − ψ_true| (degrees)
/// after alignment and the largest true |φ|, |ψ| reached.
fn run(noise: PlantNoise, schedule: &[(f64, [f64; 3])]) -> (f64, f64, f64, f64) {
    let params = PhysicalPlantParams {
        noise: Some(noise),
        ..PhysicalPlantParams::default()
    };
    let mut ls = Lockstep::physical(params, DT);
    let mut f = MahonyFilter::new(MahonyConfig::default());
    let (mut e_phi, mut e_psi, mut m_phi, mut m_psi) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut t_end = 1.0;
    let mut stages = vec![(1.0, [0.0; 3])];
    for &(d, v) in schedule {
        t_end += d;
        stages.push((t_end, v));
    }
    let total = t_end;
    ls.run_with(total, |p, t| {
        let att: Attitude = f.update(&imu_sample(p, (t * 1e9) as u64 + 1_000));
        let st = p.state();
        if t > 0.6 {
            assert_eq!(att.valid, 1, "valid after the alignment");
            e_phi = e_phi.max((att.phi_rad - st.phi_rad).abs().to_degrees());
            e_psi = e_psi.max((att.psi_rad - st.psi_rad).abs().to_degrees());
            m_phi = m_phi.max(st.phi_rad.abs().to_degrees());
            m_psi = m_psi.max(st.psi_rad.abs().to_degrees());
        }
        let v = stages
            .iter()
            .find(|(end, _)| t < *end)
            .map_or([0.0; 3], |(_, v)| *v);
        if v == [0.0; 3] {
            [WheelDrive::BRAKE; 3]
        } else {
            drive(v)
        }
    });
    (e_phi, e_psi, m_phi, m_psi)
}

/// Wheel 1 at +y, wheels 2 and 3 at z = ∓0.433 D: 2 vs 3 pitches (φ), 1 vs 2+3 yaws (ψ).
fn schedule() -> Vec<(f64, [f64; 3])> {
    vec![
        (0.4, [0.0, 3.0, -3.0]),
        (0.6, [0.0; 3]),
        (0.4, [-5.0, 2.5, 2.5]),
        (0.6, [0.0; 3]),
        (0.4, [0.0, -3.0, 3.0]),
        (0.4, [5.0, -2.5, -2.5]),
        (1.0, [0.0; 3]),
    ]
}

#[test]
fn tracks_the_plants_true_attitude_within_a_degree() {
    // BMI160 white noise and gyro bias; the accelerometer bias is left out here: it is
    // indistinguishable from a tilt (20 mg ≈ 1.1°) and belongs to the calibration.
    let noise = PlantNoise {
        accel_bias_sd_m_s2: 0.0,
        ..PlantNoise::bmi160(3)
    };
    let (e_phi, e_psi, m_phi, m_psi) = run(noise, &schedule());
    eprintln!("error φ {e_phi:.3}° ψ {e_psi:.3}°, true max φ {m_phi:.1}° ψ {m_psi:.1}°");
    assert!(
        m_phi > 5.0 && m_psi > 5.0,
        "the schedule must rotate the body"
    );
    assert!(e_phi < 1.0 && e_psi < 1.0, "error φ {e_phi}° ψ {e_psi}°");
}

#[test]
fn full_bmi160_noise_shows_the_accelerometer_bias_limit() {
    let probe = PhysicalPlant::new(PhysicalPlantParams {
        noise: Some(PlantNoise::bmi160(3)),
        ..PhysicalPlantParams::default()
    });
    eprintln!(
        "plant IMU biases (accel m/s², gyro rad/s): {:?}",
        probe.imu_bias()
    );
    let (e_phi, e_psi, _, _) = run(PlantNoise::bmi160(3), &schedule());
    eprintln!("full BMI160 noise (accel bias included): error φ {e_phi:.3}° ψ {e_psi:.3}°");
    assert!(e_phi < 3.0 && e_psi < 3.0, "error φ {e_phi}° ψ {e_psi}°");
}
