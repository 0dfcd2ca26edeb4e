//! Closed-loop acceptance of the motion controller against the physical plant,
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
const PI_2: f64 = std::f64::consts::FRAC_PI_2;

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

/// What a phase-3 pass through a 90° bend showed (degrees and seconds, true state).
#[derive(Debug)]
struct BendPass {
    /// Time from entering the bend to the error check's completion, s.
    complete_after_s: f64,
    /// Largest |roll| (rotation about x) from the bend's start to completion, degrees.
    roll_deg: f64,
    /// Largest |rotation about the axis that is not the turn's| over the same span, degrees.
    off_axis_deg: f64,
    /// Largest lag about the turn axis behind the pipe over the same span, degrees.
    on_axis_deg: f64,
    /// Time after completion until |φ|, |ψ| stay below 2° under phase 2, s.
    cancelled_after_s: f64,
}

/// Drives through a 90° bend under phase 3 at `speed` m/s (the navigator's command as it
/// would be given 0.8 m before the bend) and reports the pass. With `brake_at_deg`, the
/// controller is given one stale-input step (what the driver does when a wheel report comes
/// late) once the turn has reached that many degrees.
fn bend_pass(
    d_m: f64,
    rc_m: f64,
    turn: &str,
    speed: f64,
    rule: pipebot_config::Steering,
    brake_at_deg: Option<f64>,
) -> Result<BendPass, String> {
    let plane = match turn {
        "left" => 0.0,
        "up" => 90.0 * DEG,
        "right" => 180.0 * DEG,
        _ => -90.0 * DEG,
    };
    let before = 0.8;
    let params = mismatched(
        PhysicalPlantParams::bend(d_m, rc_m, 90.0, turn, before, 3.0),
        5,
    );
    let mut config = Config::default();
    config.control.steering = rule;
    let mut cl = ClosedLoop::new(&config, params);
    assert!(cl.align_held(3.0, 0.0, 0.0));
    let (_, _, yaw) = pipebot_attitude::euler_zyx(&cl.filter.orientation());
    cl.filter.set_pipe_frame(0.0, yaw);
    let s0 = cl.plant().state().s_m;
    cl.nav.phase = pipebot_msgs::PhaseCode::from(Phase::Steer);
    cl.nav.speed_m_s = speed;
    cl.nav.turn_angle_rad = 90.0 * DEG;
    cl.nav.turn_plane_rad = plane;
    cl.nav.bend_radius_m = rc_m;
    cl.nav.turn_start_m = before - s0;
    cl.nav.diameter_m = d_m;
    cl.nav.config_index = 0;
    let bend_end = before + rc_m * 90.0 * DEG;
    let vertical = matches!(turn, "up" | "down");
    let mut rec = Vec::new();
    let limit = 2.0 * (bend_end + 1.5) / speed + 5.0;
    let mut t = 0.0;
    let mut brake_at = brake_at_deg.map(|d| d * DEG);
    while t < limit {
        match brake_at {
            Some(at) => {
                cl.run(0.005, |r| rec.push(*r));
                t += 0.005;
                if f64::from(rec.last().unwrap().output.status.turn_reached_rad) >= at {
                    cl.controller
                        .inputs_stale((cl.time_s() * 1e9).round() as u64);
                    brake_at = None;
                }
            }
            None => {
                cl.run(0.1, |r| rec.push(*r));
                t += 0.1;
            }
        }
        let done = rec
            .iter()
            .position(|r| r.output.status.turn_status == pipebot_msgs::TurnStatus::Complete.code());
        if let Some(i) = done
            && rec.last().unwrap().t_s > rec[i].t_s + 3.0
        {
            break;
        }
    }
    let entered = rec
        .iter()
        .find(|r| r.truth.s_m >= before)
        .ok_or_else(|| format!("{turn} D {d_m}: never reached the bend"))?
        .t_s;
    let done = rec
        .iter()
        .find(|r| r.output.status.turn_status == pipebot_msgs::TurnStatus::Complete.code())
        .ok_or_else(|| {
            let last = rec.last().unwrap();
            format!(
                "{turn} D {d_m} Rc {rc_m}: turn not completed: status {}, reached {:.1}°, s {:.2} m of bend end {:.2} m, φ {:.1}° ψ {:.1}°",
                last.output.status.turn_status,
                f64::from(last.output.status.turn_reached_rad) / DEG,
                last.truth.s_m,
                bend_end,
                last.truth.phi_rad / DEG,
                last.truth.psi_rad / DEG
            )
        })?
        .t_s;
    let span = rec.iter().filter(|r| r.t_s >= entered && r.t_s <= done);
    let (mut roll, mut off, mut on) = (0.0f64, 0.0f64, 0.0f64);
    for r in span {
        let (on_axis, off_axis) = if vertical {
            (r.truth.phi_rad, r.truth.psi_rad)
        } else {
            (r.truth.psi_rad, r.truth.phi_rad)
        };
        roll = roll.max(r.truth.roll_rad.abs());
        off = off.max(off_axis.abs());
        on = on.max(on_axis.abs());
    }
    let after: Vec<Record> = rec.iter().filter(|r| r.t_s >= done).copied().collect();
    let cancelled = settle_time(&after, done, 2.0 * DEG)
        .ok_or_else(|| format!("{turn} D {d_m}: deviation not cancelled after the turn"))?;
    Ok(BendPass {
        complete_after_s: done - entered,
        roll_deg: roll / DEG,
        off_axis_deg: off / DEG,
        on_axis_deg: on / DEG,
        cancelled_after_s: cancelled,
    })
}

#[test]
fn phase3_passes_the_papers_bend_and_t_junction_with_smaller_residuals() {
    use pipebot_config::Steering;
    // Fig. 12: 90° bend, Ri 12 in, Ro 24 in (D 12 in, Rc 18 in), φd = −90° (up), 10 in/s;
    // paper: x 0.66°, z 13.33°. T-junction: Ri 14 in, Ro 28 in (D 14 in, Rc 21 in), φd = +90°
    // (down), 15 in/s; paper: x 1.21°, z 22.46°.
    let cases = [
        ("bend", 12.0, 18.0, "up", 10.0, 0.66, 13.33),
        ("T", 14.0, 21.0, "down", 15.0, 1.21, 22.46),
    ];
    for (name, d, rc, turn, v, x_max, z_max) in cases {
        for rule in [Steering::Exact, Steering::Table6] {
            let p = bend_pass(d * IN, rc * IN, turn, v * IN, rule, None).unwrap();
            eprintln!("{name} ({rule:?}): {p:?}");
            assert!(p.roll_deg <= x_max, "{name} {rule:?}: roll {p:?}");
            assert!(p.off_axis_deg <= z_max, "{name} {rule:?}: off-axis {p:?}");
            assert!(p.cancelled_after_s <= 2.0, "{name} {rule:?}: {p:?}");
            // Completed right where the bend ends (its length at the passing speed), the
            // body never lagging the pipe by more than a few degrees.
            let pass_s = rc * IN * 90.0 * DEG / (v * IN);
            assert!(p.complete_after_s < pass_s + 0.5, "{name} {rule:?}: {p:?}");
            assert!(p.on_axis_deg < 5.0, "{name} {rule:?}: {p:?}");
        }
    }
}

#[test]
fn a_brake_in_the_middle_of_a_turn_does_not_start_it_again() {
    // Seen in the real-time mission: one stale wheel report mid-bend braked for a step, the
    // turn began afresh from there and the controller steered the robot 50° back towards the
    // pipe it came from, which the localizer and the watchdog took for a lost or tilted robot.
    use pipebot_config::Steering;
    let (d, rc, v) = (12.0 * IN, 18.0 * IN, 10.0 * IN);
    let clean = bend_pass(d, rc, "left", v, Steering::Exact, None).unwrap();
    let braked = bend_pass(d, rc, "left", v, Steering::Exact, Some(45.0)).unwrap();
    eprintln!("clean: {clean:?}\nbraked at 45°: {braked:?}");
    let pass_s = rc * 90.0 * DEG / v;
    assert!(braked.complete_after_s < pass_s + 0.5, "{braked:?}");
    assert!(braked.on_axis_deg < 5.0, "{braked:?}");
}

#[test]
fn phase3_passes_bends_across_the_robots_range() {
    for d_in in [9.0, 12.0, 14.0, 17.0, 20.0] {
        for turn in ["left", "up", "right", "down"] {
            let d = d_in * IN;
            let p = bend_pass(d, 1.5 * d, turn, 0.2, pipebot_config::Steering::Exact, None)
                .unwrap_or_else(|e| panic!("{e}"));
            eprintln!("{d_in} in {turn}: {p:?}");
            assert!(
                p.off_axis_deg < 10.0 && p.on_axis_deg < 10.0 && p.cancelled_after_s <= 2.0,
                "{d_in} in {turn}: {p:?}"
            );
            assert!(
                p.complete_after_s < 1.5 * d * PI_2 / 0.2 + 0.5,
                "{d_in} in {turn}: {p:?}"
            );
        }
    }
}

#[test]
fn phase_transitions_are_bumpless() {
    // Track at 0.25 m/s, hold (phase 1), track again: across each switch the common-mode
    // voltage moves no more than in a normal step, and the robot neither jerks nor rolls back.
    let mut cl = deviated(mismatched(straight_14in(0.0, -0.3), 13), 0.0, 0.0, None);
    cl.command(Phase::Track, 0.25);
    let mut rec = Vec::new();
    cl.run(4.0, |r| rec.push(*r));
    let switch1 = rec.len();
    cl.command(Phase::Stabilise, 0.0);
    cl.run(4.0, |r| rec.push(*r));
    let switch2 = rec.len();
    cl.command(Phase::Track, 0.25);
    cl.run(4.0, |r| rec.push(*r));
    let vc = |i: usize| f64::from(rec[i].output.status.common_v);
    // The largest step-to-step change in steady tracking, as the yardstick.
    let normal = (switch1 - 200..switch1 - 1)
        .map(|i| (vc(i + 1) - vc(i)).abs())
        .fold(0.0, f64::max);
    for (name, at) in [("track → hold", switch1), ("hold → track", switch2)] {
        let jump = (vc(at) - vc(at - 1)).abs();
        eprintln!("{name}: common-mode step {jump:.3} V (steady tracking: up to {normal:.3} V)");
        assert!(jump <= normal.max(0.05) * 3.0, "{name}: {jump} V jump");
    }
    // Phase 1 stops the robot from 0.25 m/s without rolling back against the flow.
    let stop = &rec[switch1..switch2];
    let s_min = stop.iter().map(|r| r.truth.s_m).fold(f64::MAX, f64::min);
    let s_end = stop.last().unwrap().truth.s_m;
    assert!(s_end - s_min < 0.01, "rolled back {} m", s_end - s_min);
}
