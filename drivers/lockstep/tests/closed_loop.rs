//! Closed-loop acceptance of the motion controller against the physical plant (issue 5),
//! lockstep, with the plant's mismatch to the design model on: inertia 15 % off, 2 ms
//! actuation delay, motor and gear lag, arm springs, traction limits, BMI160 noise and bias,
//! quantised IMU and encoders. Judged on the plant's true state and simulated time.

use pipebot_config::Config;
use pipebot_controller::{ControllerParams, MixMode};
use pipebot_lockstep::{ClosedLoop, Record};
use pipebot_msgs::Phase;
use pipebot_plant::{PhysicalPlantParams, PlantNoise};

const IN: f64 = 0.0254;
const DEG: f64 = std::f64::consts::PI / 180.0;

/// The plant's deliberate mismatch: what the design model leaves out. The IMU has the
/// BMI160's noise and gyro offset; its accelerometer offset is what remains after
/// `pipebot calibrate` (σ 2 mg instead of 20 mg: an uncalibrated offset reads as tilt, 1° per
/// 17 mg, which no controller can see).
fn mismatched(mut p: PhysicalPlantParams, seed: u64) -> PhysicalPlantParams {
    let mut noise = PlantNoise::bmi160(seed);
    noise.accel_bias_sd_m_s2 = 0.002 * 9.806_65;
    p.noise = Some(noise);
    p.inertia_error_fraction = 0.15;
    p.actuation_delay_s = 0.002;
    p
}

fn straight_14in(inclination_deg: f64, flow_m_s: f64) -> PhysicalPlantParams {
    PhysicalPlantParams::straight(30.0, 14.0 * IN, inclination_deg, flow_m_s)
}

/// A chain whose attitude filter has aligned with the robot deviated by (φ₀, ψ₀) from the
/// pipe: the pipe frame's heading is the one the robot's deviation implies (heading is not
/// observable; on a robot it comes from the previous segment).
fn deviated(
    params: PhysicalPlantParams,
    phi0_deg: f64,
    psi0_deg: f64,
    cp: Option<ControllerParams>,
) -> ClosedLoop {
    let inclination = params
        .route
        .inclination_at(params.start_m)
        .unwrap_or(0.0)
        .to_radians();
    let config = Config::default();
    let mut cl = match cp {
        Some(cp) => ClosedLoop::with_controller(&config, params, cp),
        None => ClosedLoop::new(&config, params),
    };
    assert!(
        cl.align_held(3.0, phi0_deg * DEG, psi0_deg * DEG),
        "attitude filter did not align"
    );
    let st = *cl.plant().state();
    cl.filter.set_pipe_frame(inclination, 0.0);
    let q = cl.filter.orientation();
    let (_, _, yaw) = pipebot_attitude::euler_zyx(&q);
    cl.filter.set_pipe_frame(inclination, yaw - st.psi_rad);
    cl
}

/// Time after `t0` from which |φ| and |ψ| stay below `tol` (true state), or None if they end
/// above it.
fn settle_time(records: &[Record], t0: f64, tol: f64) -> Option<f64> {
    let mut last_out = t0;
    for r in records {
        if r.truth.phi_rad.abs() >= tol || r.truth.psi_rad.abs() >= tol {
            last_out = r.t_s;
        }
    }
    let end = records.last()?.t_s;
    (last_out < end - 0.5).then_some(last_out - t0)
}

/// Phase 1 from a table-4 deviation for 3 s: the settling time to within 2°, or why not.
fn phase1_case(phi0: f64, psi0: f64, cp: Option<ControllerParams>) -> Result<f64, String> {
    let mut cl = deviated(mismatched(straight_14in(0.0, 0.0), 7), phi0, psi0, cp);
    cl.command(Phase::Stabilise, 0.0);
    let t0 = cl.time_s();
    let mut rec = Vec::new();
    cl.run(3.0, |r| rec.push(*r));
    let peak_torque = rec
        .iter()
        .map(|r| {
            r.output
                .status
                .diff_torque_nm
                .iter()
                .fold(0.0f32, |m, t| m.max(t.abs()))
        })
        .fold(0.0f32, f32::max);
    match settle_time(&rec, t0, 2.0 * DEG) {
        Some(ts) if ts <= 1.0 => Ok(ts),
        Some(ts) => Err(format!(
            "φ0 {phi0}°, ψ0 {psi0}°: settled within 2° only after {ts:.2} s (peak torque {peak_torque:.3} N·m)"
        )),
        None => Err(format!(
            "φ0 {phi0}°, ψ0 {psi0}°: not within 2° after 3 s: φ {:.1}°, ψ {:.1}° (peak torque {peak_torque:.3} N·m)",
            rec.last().unwrap().truth.phi_rad / DEG,
            rec.last().unwrap().truth.psi_rad / DEG
        )),
    }
}

/// The paper's table 4.
const TABLE4: [(f64, f64); 4] = [(-46.0, -37.0), (-25.0, -21.0), (22.0, 46.0), (15.0, 18.0)];

#[test]
fn phase1_cancels_the_table4_deviations_within_one_second() {
    for (phi0, psi0) in TABLE4 {
        let ts = phase1_case(phi0, psi0, None).unwrap();
        eprintln!("table 4 φ0 {phi0:+}° ψ0 {psi0:+}°: |φ|,|ψ| < 2° after {ts:.3} s");
    }
}

/// Phase 1 holding position for 60 s: the largest true displacement, m.
fn hold_drift(params: PhysicalPlantParams, cp: Option<ControllerParams>) -> f64 {
    let mut cl = deviated(mismatched(params, 11), 0.0, 0.0, cp);
    cl.command(Phase::Stabilise, 0.0);
    let s0 = cl.plant().state().s_m;
    let mut worst = 0.0f64;
    cl.run(60.0, |r| worst = worst.max((r.truth.s_m - s0).abs()));
    worst
}

#[test]
fn phase1_holds_position_against_flow_and_on_an_incline() {
    let flow = hold_drift(straight_14in(0.0, -0.7), None);
    let incline = hold_drift(straight_14in(10.0, 0.0), None);
    eprintln!(
        "60 s hold: against 0.7 m/s flow {:.2} mm, on 10° {:.2} mm",
        flow * 1e3,
        incline * 1e3
    );
    assert!(flow < 0.01, "drift against the flow {flow} m");
    assert!(incline < 0.01, "drift on the incline {incline} m");
}

/// The paper's table 5: desired speed, φ₀, ψ₀.
const TABLE5: [(f64, f64, f64); 4] = [
    (0.10, 14.0, -23.0),
    (0.20, -13.0, 31.0),
    (0.30, -9.0, -18.0),
    (0.35, -4.0, 22.0),
];

/// Phase 2 from a table-5 row for 8 s: (time to reach the speed within 2 %, time to cancel the
/// deviation within 2°, steady-state speed error as a fraction over the last 3 s).
fn phase2_case(
    v: f64,
    phi0: f64,
    psi0: f64,
    cp: Option<ControllerParams>,
) -> Result<(f64, f64, f64), String> {
    let mut cl = deviated(mismatched(straight_14in(0.0, 0.0), 3), phi0, psi0, cp);
    cl.command(Phase::Track, v);
    let t0 = cl.time_s();
    let mut rec = Vec::new();
    cl.run(8.0, |r| rec.push(*r));
    let end = rec.last().unwrap().t_s;
    // Reached: from then on within 2 % (the truth's speed, averaged over 0.1 s against noise).
    let mut reached = None;
    for (i, r) in rec.iter().enumerate() {
        let lo = i.saturating_sub(20);
        let mean = rec[lo..=i].iter().map(|r| r.truth.v_m_s).sum::<f64>() / (i - lo + 1) as f64;
        if (mean - v).abs() > 0.02 * v {
            reached = None;
        } else if reached.is_none() {
            reached = Some(r.t_s - t0);
        }
    }
    let tail: Vec<f64> = rec
        .iter()
        .filter(|r| r.t_s > end - 3.0)
        .map(|r| r.truth.v_m_s)
        .collect();
    let sse = ((tail.iter().sum::<f64>() / tail.len() as f64) - v).abs() / v;
    let settle = settle_time(&rec, t0, 2.0 * DEG);
    match (reached, settle) {
        (Some(tr), Some(ts)) if tr <= 4.0 && ts <= 2.0 && sse < 0.02 => Ok((tr, ts, sse)),
        _ => Err(format!(
            "v {v} m/s, φ0 {phi0}°, ψ0 {psi0}°: reached {reached:?} s, settled {settle:?} s, \
             steady-state error {:.2} %",
            sse * 100.0
        )),
    }
}

#[test]
fn phase2_tracks_the_table5_speeds_and_cancels_the_deviations() {
    for (v, phi0, psi0) in TABLE5 {
        let (tr, ts, sse) = phase2_case(v, phi0, psi0, None).unwrap();
        eprintln!(
            "table 5 {v} m/s φ0 {phi0:+}° ψ0 {psi0:+}°: speed within 2 % after {tr:.2} s, \
             deviation < 2° after {ts:.2} s, steady-state error {:.2} %",
            sse * 100.0
        );
    }
}

fn flipped(column: usize) -> impl Fn(&mut ClosedLoop) {
    move |cl: &mut ClosedLoop| {
        let mut k = *cl.controller.gain();
        for row in 0..3 {
            k[(row, column)] = -k[(row, column)];
        }
        cl.controller.set_gain(k);
    }
}

#[test]
fn the_tests_have_teeth() {
    // A sign flipped on the φ or ψ angle gain: phase 1 and phase 2 fail.
    for column in [0, 2] {
        let flip = flipped(column);
        let r1 = {
            let mut cl = deviated(mismatched(straight_14in(0.0, 0.0), 7), 15.0, 18.0, None);
            flip(&mut cl);
            cl.command(Phase::Stabilise, 0.0);
            let t0 = cl.time_s();
            let mut rec = Vec::new();
            cl.run(3.0, |r| rec.push(*r));
            settle_time(&rec, t0, 2.0 * DEG).filter(|&t| t <= 1.0)
        };
        assert!(r1.is_none(), "phase 1 passed with column {column} flipped");
        let r2 = {
            let mut cl = deviated(mismatched(straight_14in(0.0, 0.0), 3), -9.0, -18.0, None);
            flip(&mut cl);
            cl.command(Phase::Track, 0.3);
            let t0 = cl.time_s();
            let mut rec = Vec::new();
            cl.run(4.0, |r| rec.push(*r));
            settle_time(&rec, t0, 2.0 * DEG).filter(|&t| t <= 2.0)
        };
        assert!(r2.is_none(), "phase 2 passed with column {column} flipped");
    }
    // The common/differential split removed (three per-wheel PIDs): phase 1 and 2 fail.
    let config = Config::default();
    let per_wheel = ControllerParams {
        mix: MixMode::PerWheel,
        ..ControllerParams::from_config(&config, 14.0 * IN)
    };
    let e1 = phase1_case(15.0, 18.0, Some(per_wheel.clone())).expect_err("phase 1 per wheel");
    let e2 = phase2_case(0.3, -9.0, -18.0, Some(per_wheel)).expect_err("phase 2 per wheel");
    eprintln!("per-wheel PIDs: phase 1: {e1}\nper-wheel PIDs: phase 2: {e2}");
}
