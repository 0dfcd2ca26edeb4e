//! The plant against the paper and against itself: straight runs, bends, blocks, steps,
//! slopes, noise, the true network, the hooks tests drive it with.

use pipebot_plant_api::STANDARD_GRAVITY;
use pipebot_wire::MotorMode;

use super::*;
use crate::network::{MapPerturbation, Obstacle};
use crate::sensors::SonarNoise;

fn drive3(v: [f64; 3]) -> [WheelDrive; 3] {
    v.map(|v| WheelDrive {
        mode: MotorMode::Drive,
        duty: v / 12.0,
        voltage_v: v,
    })
}

fn run(p: &mut PhysicalPlant, seconds: f64, d: &[WheelDrive; 3]) {
    for _ in 0..(seconds / 0.001).round() as usize {
        p.step(0.001, d);
    }
}

fn mean_current(p: &PhysicalPlant) -> f64 {
    p.motor_currents_a().iter().sum::<f64>() / 3.0
}

#[test]
fn equal_voltages_drive_straight_without_rotation() {
    let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
    run(&mut p, 3.0, &drive3([12.0; 3]));
    let s = p.state();
    // 12 V less the L298N's 2 V: no-load 10 V / (k_e n) × R = 0.54 m/s, less the rolling
    // resistance and the slip.
    assert!(s.v_m_s > 0.45 && s.v_m_s < 0.545, "{}", s.v_m_s);
    assert!(s.phi_rad.abs() < 1e-9 && s.psi_rad.abs() < 1e-9, "{s:?}");
    assert!(p.imu().rate_rad_s.iter().all(|w| w.abs() < 1e-9));
    assert!((p.imu().specific_force_m_s2[2] - STANDARD_GRAVITY).abs() < 1e-6);
    // Wheel angle follows travel (small slip).
    let travelled = s.wheel_angle_rad[0] * 0.05;
    assert!((travelled - s.s_m).abs() / s.s_m < 0.05);
}

#[test]
fn a_voltage_differential_rotates_with_the_right_sign() {
    // More on wheel 3 (+z) than on wheel 2 (−z): φ grows (A.4).
    let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
    run(&mut p, 0.1, &drive3([6.0, 4.0, 8.0]));
    assert!(p.state().phi_rate_rad_s > 0.0, "{:?}", p.state());
    assert!(p.imu().rate_rad_s[1] > 0.0);
    // More on wheel 1 (+y) than on 2 and 3: ψ falls (A.5).
    let mut q = PhysicalPlant::new(PhysicalPlantParams::default());
    run(&mut q, 0.1, &drive3([8.0, 6.0, 6.0]));
    assert!(q.state().psi_rate_rad_s < 0.0, "{:?}", q.state());
    assert!(q.state().phi_rate_rad_s.abs() < 1e-9);
}

#[test]
fn a_blocked_robot_stops_and_its_current_rises() {
    let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
    run(&mut p, 2.0, &drive3([6.0; 3]));
    let free = mean_current(&p);
    p.block_ahead(0.1);
    assert!((p.range_ahead_m().unwrap() - 0.1).abs() < 1e-9);
    run(&mut p, 2.0, &drive3([6.0; 3]));
    let s = p.state();
    assert!(s.v_m_s.abs() < 1e-6, "{}", s.v_m_s);
    let stalled = mean_current(&p);
    assert!(stalled > 3.0 * free, "{stalled} vs {free}");
    // 6 V: the motor's stall torque is below the traction limit: the wheels stall.
    assert!(s.wheel_speed_rad_s.iter().all(|w| w.abs() < 0.02), "{s:?}");
    assert_eq!(s.slipping, [false; 3]);
    let angle = s.wheel_angle_rad;
    // 12 V: beyond the traction limit the wheels spin and slip; the current is what the
    // traction limit lets the motor deliver.
    run(&mut p, 1.0, &drive3([12.0; 3]));
    let s = p.state();
    assert_eq!(s.slipping, [true; 3]);
    assert!(s.v_m_s.abs() < 1e-6 && s.wheel_angle_rad[0] > angle[0] + 1.0);
    let par = p.params();
    let limit = par.arms.traction_limit_n(14.0 * INCH_M);
    let i_slip = limit * par.arms.wheel_radius_m / par.motor.wheel_torque_per_a();
    let i = mean_current(&p);
    assert!((i - i_slip).abs() / i_slip < 0.1, "{i} vs {i_slip}");
}

#[test]
fn uphill_needs_more_current_and_flow_slows_the_robot() {
    let cur = |incl: f64, flow: f64| {
        let mut p = PhysicalPlant::new(PhysicalPlantParams::straight(
            100.0,
            14.0 * INCH_M,
            incl,
            flow,
        ));
        run(&mut p, 3.0, &drive3([10.0; 3]));
        (mean_current(&p), p.state().v_m_s)
    };
    let (flat_i, flat_v) = cur(0.0, 0.0);
    let (hill_i, hill_v) = cur(15.0, 0.0);
    assert!(
        hill_i > flat_i + 0.05 && hill_v < flat_v,
        "{hill_i} {flat_i}"
    );
    let (_, against_v) = cur(0.0, -0.7);
    assert!(against_v < flat_v - 0.02, "{against_v} vs {flat_v}");
}

#[test]
fn reaches_the_papers_operating_point_in_the_worst_case() {
    // 20 in, 0.7 m/s against the robot, 12 V on the motors: the robot settles where the
    // motors' force balances drag and rolling; near 0.5 m/s and 0.47 A.
    let mut params = PhysicalPlantParams::straight(100.0, 0.508, 0.0, -0.7);
    params.motor.bridge_drop_v = 0.0;
    let mut p = PhysicalPlant::new(params);
    run(&mut p, 4.0, &drive3([12.0; 3]));
    let s = p.state();
    assert!((s.v_m_s - 0.5).abs() < 0.075, "{}", s.v_m_s);
    let i = mean_current(&p);
    assert!((i - 0.47).abs() / 0.47 < 0.15, "{i}");
    assert!(p.battery_v() < 12.6 && s.soc < 1.0);
}

#[test]
fn a_left_bend_turns_the_imu_and_yaws_the_body() {
    let route = RouteMap::from_toml_str(
        "name = \"bend\"\ndiameter_in = 14\n[[segment]]\nkind = \"straight\"\n\
         length_m = 0.5\n[[segment]]\nkind = \"bend\"\nangle_deg = 90\nradius_d = 1.5\n\
         turn = \"left\"\n[[segment]]\nkind = \"straight\"\nlength_m = 2.0\n",
        "bend",
    )
    .unwrap();
    let mut p = PhysicalPlant::new(PhysicalPlantParams::from_config(&Config::default(), route));
    let mut s_in_bend = None;
    for _ in 0..3000 {
        p.step(0.001, &drive3([8.0; 3]));
        if p.state().s_m > 0.7 {
            s_in_bend = Some(p.imu());
            break;
        }
    }
    let imu = s_in_bend.expect("reached the bend");
    let kv = p.state().v_m_s / (1.5 * 14.0 * INCH_M);
    let rate_z = imu.rate_rad_s[2] - p.state().psi_rate_rad_s;
    assert!((rate_z - kv).abs() < 0.05 * kv + 1e-3, "{rate_z} vs {kv}");
    // Centripetal acceleration toward +y (left).
    assert!(imu.specific_force_m_s2[1] > 0.0);
    // Equal voltages: wheel 1 (+y, inside the turn) has the shorter path and overdrives
    // (it pushes, the outer ones brake), so the body yaws toward the outside (ψ < 0)
    // until steered: what phase 3 has to correct.
    let st = p.state();
    assert!(st.psi_rad < -1e-3, "{st:?}");
    assert!(st.traction_n[0] > 0.0 && st.traction_n[1] < st.traction_n[0]);
}

#[test]
fn seeded_noise_is_deterministic() {
    let params = PhysicalPlantParams {
        noise: Some(PlantNoise::bmi160(9)),
        ..PhysicalPlantParams::default()
    };
    let mut a = PhysicalPlant::new(params.clone());
    let mut b = PhysicalPlant::new(params);
    a.block_ahead(1.0);
    b.block_ahead(1.0);
    for _ in 0..50 {
        a.step(0.001, &drive3([5.0; 3]));
        b.step(0.001, &drive3([5.0; 3]));
        assert_eq!(a.range_ahead_m(), b.range_ahead_m());
    }
    assert_eq!(a.imu(), b.imu());
}

fn bend_route() -> RouteMap {
    RouteMap::from_toml_str(
        "name = \"bend\"\ndiameter_in = 14\n[[segment]]\nkind = \"straight\"\n\
         length_m = 3.0\n[[segment]]\nkind = \"bend\"\nangle_deg = 90\nradius_d = 1.5\n\
         turn = \"left\"\n[[segment]]\nkind = \"straight\"\nlength_m = 2.0\n\
         [[segment]]\nkind = \"tee\"\nentry = \"run\"\nexit = \"branch-right\"\n\
         [[segment]]\nkind = \"straight\"\nlength_m = 3.0\n[end]\ncap_after_m = 0.0\n",
        "bend",
    )
    .unwrap()
}

#[test]
fn the_true_network_is_the_map_perturbed_and_maps_back() {
    let params = PhysicalPlantParams {
        perturbation: Some(MapPerturbation::new(3)),
        ..PhysicalPlantParams::from_config(&Config::default(), bend_route())
    };
    let p = PhysicalPlant::new(params.clone());
    assert_eq!(
        p.true_route(),
        PhysicalPlant::new(params.clone()).true_route()
    );
    assert_ne!(p.true_route(), p.map_route());
    let truth = p.true_configuration_starts_m();
    let map: Vec<f64> = p
        .map_route()
        .configurations()
        .map(|c| c.start_m())
        .collect();
    assert_eq!(truth.len(), map.len());
    for (t, m) in truth.iter().zip(&map) {
        assert!((p.map_arc_length_of_true_m(*t) - m).abs() < 1e-9);
        assert!((p.true_arc_length_of_map_m(*m) - t).abs() < 1e-9);
    }
    assert!(truth.windows(2).all(|w| w[0] < w[1]));
    // The plant's dynamics run on the truth: the diameter and the bend are where the true
    // network has them; ideal() restores the map.
    let ideal = PhysicalPlant::new(params.ideal());
    assert_eq!(ideal.true_route(), ideal.map_route());
    assert_eq!(ideal.map_arc_length_m(), 0.0);
}

#[test]
fn the_cone_sees_the_bend_wall_before_the_centreline() {
    let route = bend_route();
    let cone = PhysicalPlant::new(PhysicalPlantParams::from_config(
        &Config::default(),
        route.clone(),
    ));
    let mut params = PhysicalPlantParams::from_config(&Config::default(), route.clone());
    params.sonar_half_angle_deg = 0.0;
    let ray = PhysicalPlant::new(params);
    let (c, r) = (cone.range_truth_m().unwrap(), ray.range_truth_m().unwrap());
    assert!(c < r - 0.05, "{c} vs {r}");
    assert!((r - route.wall_ahead_within(0.0, 4.0).unwrap()).abs() < 1e-12);
    assert_eq!(cone.range_ahead_m(), Some(c));
}

#[test]
fn a_teleport_moves_the_truth_and_nothing_the_robot_integrates() {
    let mut p = PhysicalPlant::new(PhysicalPlantParams::from_config(
        &Config::default(),
        bend_route(),
    ));
    run(&mut p, 1.0, &drive3([6.0; 3]));
    p.set_attitude(0.01, -0.02);
    let before = *p.state();
    let range_before = p.range_truth_m();
    // From the first straight into the second, 0.5 m before the tee: position and geometry
    // change, what the robot integrates does not.
    let to = p.true_route().configuration(1).unwrap().start_m() - 0.5;
    p.teleport_to_s(to);
    let after = *p.state();
    assert_eq!(after.s_m, to);
    assert_eq!(after.wheel_angle_rad, before.wheel_angle_rad);
    assert_eq!(after.wheel_speed_rad_s, before.wheel_speed_rad_s);
    assert_eq!(after.v_m_s, before.v_m_s);
    assert_eq!(
        (after.phi_rad, after.psi_rad, after.roll_rad),
        (before.phi_rad, before.psi_rad, before.roll_rad)
    );
    assert_eq!(after.soc, before.soc);
    assert_ne!(p.range_truth_m(), range_before);
    // Backwards too, clamped to the route; a non-finite target is ignored.
    p.teleport_to_s(-3.0);
    assert_eq!(p.state().s_m, 0.0);
    p.teleport_to_s(f64::NAN);
    assert_eq!(p.state().s_m, 0.0);
    p.teleport_to_s(1e6);
    assert_eq!(p.state().s_m, p.true_route().total_length_m());
    // It keeps running from there.
    run(&mut p, 0.1, &drive3([6.0; 3]));
    assert!(p.state().s_m.is_finite());
}

#[test]
fn steps_are_seen_once_inside_the_cone() {
    let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
    p.obstacle_ahead(0.5, 0.02);
    // D/2 − s tan 7.5° = 0.178 − 0.066 > 0.02: below the cone.
    assert_eq!(p.range_truth_m(), None);
    let mut q = PhysicalPlant::new(PhysicalPlantParams::default());
    q.obstacle_ahead(1.3, 0.02);
    assert!((q.range_truth_m().unwrap() - 1.3).abs() < 1e-9);
    q.obstacle_ahead(0.4, 0.16);
    assert!((q.range_truth_m().unwrap() - 0.4).abs() < 1e-9);
}

#[test]
fn a_low_step_is_climbed_and_a_high_one_stalls_the_robot() {
    let climb = |height: f64, volts: f64| {
        let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
        run(&mut p, 1.0, &drive3([volts; 3]));
        let free = mean_current(&p);
        p.obstacle_ahead(0.2, height);
        let face = p.state().s_m + 0.2;
        run(&mut p, 3.0, &drive3([volts; 3]));
        (p.state().s_m - face, mean_current(&p) / free, *p.state())
    };
    let (past, _, st) = climb(0.003, 12.0);
    assert!(past > 0.5 && st.v_m_s > 0.3, "{past} {st:?}");
    let (past, ratio, st) = climb(0.015, 12.0);
    // It rides partly up the edge on its momentum, then stops there.
    let edge = Obstacle {
        at_m: 0.0,
        height_m: 0.015,
    }
    .climb_length_m(0.05);
    assert!(past < edge && st.v_m_s.abs() < 1e-6, "{past} {st:?}");
    assert!(ratio > 3.0, "{ratio}");
    // 15 mm needs tan θ = 0.79 > μ = 0.6: the wheels slip at their traction limit.
    assert_eq!(st.slipping, [true; 3]);
    // A weak push stalls against the low step too.
    let (past, ratio, st) = climb(0.003, 4.0);
    assert!(
        past < 0.017 && st.v_m_s.abs() < 1e-6 && ratio > 2.0,
        "{past} {ratio} {st:?}"
    );
    // 4 V: the motors' stall torque is below the traction limit: the wheels stall.
    assert_eq!(st.slipping, [false; 3]);
    assert!(
        st.wheel_speed_rad_s.iter().all(|w| w.abs() < 0.05),
        "{st:?}"
    );
}

fn sonar_only(dropout: f64, sd_m: f64) -> PhysicalPlantParams {
    let mut n = PlantNoise::none(11);
    n.sonar = SonarNoise {
        range_sd_m: sd_m,
        range_sd_fraction: 0.0,
        dropout_probability: dropout,
    };
    PhysicalPlantParams {
        noise: Some(n),
        ..PhysicalPlantParams::straight(1.0, 14.0 * INCH_M, 0.0, 0.0)
    }
}

#[test]
fn dropouts_match_their_probability_and_noise_its_sigma() {
    let mut p = PhysicalPlant::new(sonar_only(0.1, 0.0));
    p.block_ahead(0.8);
    let coast = [WheelDrive::COAST; 3];
    let n = 20_000;
    let mut dropped = 0;
    for _ in 0..n {
        p.step(0.001, &coast);
        match p.range_ahead_m() {
            None => dropped += 1,
            Some(r) => assert!((r - 0.8).abs() < 1e-9),
        }
    }
    let rate = f64::from(dropped) / f64::from(n);
    assert!((rate - 0.1).abs() < 0.01, "{rate}");

    let mut q = PhysicalPlant::new(sonar_only(0.0, 0.01));
    q.block_ahead(0.8);
    let (mut sum, mut sq) = (0.0, 0.0);
    for _ in 0..n {
        q.step(0.001, &coast);
        let e = q.range_ahead_m().unwrap() - 0.8;
        sum += e;
        sq += e * e;
    }
    let mean = sum / f64::from(n);
    let sd = (sq / f64::from(n) - mean * mean).sqrt();
    assert!(mean.abs() < 5e-4 && (sd - 0.01).abs() < 5e-4, "{mean} {sd}");
    // The default: 3 mm + 0.3 % of range.
    assert!((SonarNoise::default().sd_m(2.0) - 0.009).abs() < 1e-12);
}

#[test]
fn imu_bias_is_constant_per_seed() {
    let make = |seed| {
        let mut n = PlantNoise::bmi160(seed);
        n.accel_sd_m_s2 = 0.0;
        n.gyro_sd_rad_s = 0.0;
        PhysicalPlant::new(PhysicalPlantParams {
            noise: Some(n),
            ..PhysicalPlantParams::default()
        })
    };
    let mut a = make(5);
    let (ab, gb) = a.imu_bias();
    assert_eq!(make(5).imu_bias(), (ab, gb));
    assert_ne!(make(6).imu_bias(), (ab, gb));
    assert!(
        ab.iter()
            .all(|b| b.abs() < 5.0 * 0.02 * STANDARD_GRAVITY && *b != 0.0)
    );
    assert!(
        gb.iter()
            .all(|b| b.abs() < 5.0 * 0.5f64.to_radians() && *b != 0.0)
    );
    let first = a.imu();
    run(&mut a, 0.5, &[WheelDrive::COAST; 3]);
    assert_eq!(a.imu(), first);
    assert_eq!(a.imu_bias(), (ab, gb));
    for (w, b) in first.rate_rad_s.iter().zip(gb) {
        assert!((w - b).abs() < 1e-12);
    }
    assert!((first.specific_force_m_s2[2] - STANDARD_GRAVITY - ab[2]).abs() < 1e-9);
}

#[test]
fn the_electronics_draw_drains_the_battery_faster() {
    let soc = |electronics_w: f64| {
        let mut params = PhysicalPlantParams::default();
        params.battery.electronics_w = electronics_w;
        let mut p = PhysicalPlant::new(params);
        run(&mut p, 2.0, &drive3([10.0; 3]));
        (p.state().soc, p.state().battery_current_a)
    };
    assert!(Config::default().battery.electronics_w > 0.0);
    let (with, i_with) = soc(Config::default().battery.electronics_w);
    let (without, i_without) = soc(0.0);
    assert!(with < without, "{with} vs {without}");
    let expected = Config::default().battery.electronics_w / 12.0;
    assert!((i_with - i_without - expected).abs() / expected < 0.15);
}

#[test]
fn the_papers_table_4_deviations_can_be_set_and_hold_at_rest() {
    let deg = f64::to_radians;
    // Table 4's initial deviations (φ₀, ψ₀) in the 14-in pipe: within the default limit.
    assert!(PhysicalPlantParams::default().max_tilt_rad > deg(46.0));
    for (phi0, psi0) in [(-46.0, -37.0), (22.0, 46.0)] {
        let mut p = PhysicalPlant::new(PhysicalPlantParams {
            initial_attitude_rad: [deg(phi0), deg(psi0)],
            ..PhysicalPlantParams::default()
        });
        let st = *p.state();
        assert_eq!((st.phi_rad, st.psi_rad), (deg(phi0), deg(psi0)));
        assert_eq!((st.phi_rate_rad_s, st.psi_rate_rad_s), (0.0, 0.0));
        // The IMU sees the tilt: specific force (Rz(ψ) Ry(φ))ᵀ (0, 0, g) = (−g sin φ, 0,
        // g cos φ) (a yaw about the pipe's z leaves gravity alone).
        let f = p.imu().specific_force_m_s2;
        let g = STANDARD_GRAVITY;
        let (sp, cp) = st.phi_rad.sin_cos();
        let expected = [-g * sp, 0.0, g * cp];
        for (a, b) in f.iter().zip(expected) {
            assert!((a - b).abs() < 1e-9, "{f:?} vs {expected:?}");
        }
        // Equal zero drives (the bridges short the motors): the robot stays put; only the
        // arm springs' weak tilt stiffness lets the attitude relax, against the braked
        // wheels, by about 1°/s.
        run(&mut p, 3.0, &drive3([0.0; 3]));
        let st = *p.state();
        assert!(st.s_m.abs() < 1e-3 && st.v_m_s.abs() < 1e-3, "{st:?}");
        for (now, start) in [(st.phi_rad, phi0), (st.psi_rad, psi0)] {
            let now = now.to_degrees();
            assert!(now.is_finite() && now * start > 0.0, "{st:?}");
            assert!(
                now.abs() <= start.abs() && now.abs() > start.abs() - 5.0,
                "{st:?}"
            );
        }
        // Equal drives move it, tilted as it is, without blowing up.
        run(&mut p, 2.0, &drive3([6.0; 3]));
        let st = *p.state();
        assert!(st.v_m_s > 0.2 && st.s_m > 0.4, "{st:?}");
        assert!(st.phi_rad.abs() < deg(46.0) && st.psi_rad.abs() < deg(46.0));
    }
}

#[test]
fn set_attitude_clamps_to_the_limit_and_zeroes_the_rates() {
    let mut p = PhysicalPlant::new(PhysicalPlantParams::default());
    run(&mut p, 0.2, &drive3([6.0, 4.0, 8.0]));
    assert!(p.state().phi_rate_rad_s != 0.0);
    let (s, v) = (p.state().s_m, p.state().v_m_s);
    p.set_attitude(0.3, -0.2);
    let st = *p.state();
    assert_eq!((st.phi_rad, st.psi_rad), (0.3, -0.2));
    assert_eq!((st.phi_rate_rad_s, st.psi_rate_rad_s), (0.0, 0.0));
    assert_eq!((st.s_m, st.v_m_s), (s, v));
    let max = p.params().max_tilt_rad;
    p.set_attitude(2.0, -2.0);
    assert_eq!((p.state().phi_rad, p.state().psi_rad), (max, -max));
    p.set_attitude(f64::NAN, f64::INFINITY);
    assert_eq!((p.state().phi_rad, p.state().psi_rad), (0.0, 0.0));
    let q = PhysicalPlant::new(PhysicalPlantParams {
        initial_attitude_rad: [-3.0, 3.0],
        ..PhysicalPlantParams::default()
    });
    assert_eq!((q.state().phi_rad, q.state().psi_rad), (-max, max));
}

#[test]
fn an_upward_bend_pitches_the_imu_and_leaves_gravity_along_x() {
    // The paper's fig. 12 bend: R = 18 in in a 12-in pipe, turned upward, then vertical.
    let (d, r) = (12.0 * INCH_M, 18.0 * INCH_M);
    let mut p = PhysicalPlant::new(PhysicalPlantParams::bend(d, r, 90.0, "up", 0.5, 2.0));
    let (bend_start, bend_end) = (0.5, 0.5 + r * FRAC_PI_2);
    let g = STANDARD_GRAVITY;
    let mut in_bend = 0;
    let mut lowest_v = f64::INFINITY;
    while p.state().s_m < bend_end + 0.25 {
        p.step(0.001, &drive3([6.0; 3]));
        let st = *p.state();
        let imu = p.imu();
        assert!(
            st.s_m.is_finite() && st.v_m_s.is_finite() && st.phi_rad.is_finite(),
            "{st:?}"
        );
        assert!(
            imu.specific_force_m_s2
                .iter()
                .chain(&imu.rate_rad_s)
                .all(|x| x.is_finite())
        );
        assert!(st.time_s < 40.0, "stuck at {st:?}");
        if st.time_s > 0.5 {
            lowest_v = lowest_v.min(st.v_m_s);
        }
        if st.s_m > bend_start + 0.02 && st.s_m < bend_end - 0.02 {
            in_bend += 1;
            // REP-103: a positive rotation about +y takes x toward −z (nose down), so
            // turning up is a negative rate about y: the pipe frame turns at −κv (the
            // route's `rotation_axis` for "up" is −y), and the body adds its own φ̇
            // relative to that frame.
            let pipe_rate_y = imu.rate_rad_s[1] - st.phi_rate_rad_s;
            let kv = st.v_m_s / r;
            assert!(
                (pipe_rate_y + kv).abs() < 0.01 * kv + 1e-6,
                "{pipe_rate_y} vs −{kv}"
            );
            assert!(imu.rate_rad_s[0].abs() < 1e-3 * kv + 1e-9);
            // Equal voltages: wheel 3 (+z, inside) has the shorter path and overdrives,
            // so the body pitches toward the outside (φ > 0, nose down relative to the
            // pipe): the lag phase 3 steers against.
            assert!(st.phi_rad > -1e-6, "{st:?}");
        }
    }
    assert!(in_bend > 1000, "{in_bend} steps in the bend");
    // It never stopped, not at the bend's ends either; climbing slows it down.
    assert!(lowest_v > 0.01, "{lowest_v}");
    let st = *p.state();
    assert!(st.phi_rad > 0.5, "the body lags the bend: {st:?}");
    // Vertical now: gravity's reaction along the pipe's +x, seen by the tilted body as
    // (g cos φ, 0, g sin φ).
    let f = p.imu().specific_force_m_s2;
    let (sp, cp) = st.phi_rad.sin_cos();
    assert!(
        (cp * f[0] + sp * f[2] - g).abs() < 0.01 * g,
        "{f:?} at φ {}",
        st.phi_rad
    );
    assert!((-sp * f[0] + cp * f[2]).abs() < 0.01 * g, "{f:?}");
    assert!(f[1].abs() < 0.01 * g, "{f:?}");
    // Once the body is aligned with the pipe (what the stabiliser does), it points up:
    // +g on x. It keeps climbing.
    p.set_attitude(0.0, 0.0);
    let f = p.imu().specific_force_m_s2;
    assert!(
        (f[0] - g).abs() < 0.01 * g && f[2].abs() < 0.01 * g,
        "{f:?}"
    );
    let s = st.s_m;
    run(&mut p, 2.0, &drive3([6.0; 3]));
    let st = *p.state();
    assert!(st.s_m > s + 0.1 && st.v_m_s > 0.05, "{st:?}");
    let f = p.imu().specific_force_m_s2;
    let (sp, cp) = st.phi_rad.sin_cos();
    assert!((cp * f[0] + sp * f[2] - g).abs() < 0.01 * g, "{f:?}");
}

#[test]
fn a_downward_bend_pitches_the_other_way() {
    let (d, r) = (12.0 * INCH_M, 18.0 * INCH_M);
    let mut p = PhysicalPlant::new(PhysicalPlantParams::bend(d, r, 90.0, "down", 0.5, 2.0));
    let bend_end = 0.5 + r * FRAC_PI_2;
    let mut checked = false;
    while p.state().s_m < bend_end + 0.25 {
        p.step(0.001, &drive3([6.0; 3]));
        let st = *p.state();
        assert!(st.time_s < 20.0, "stuck at {st:?}");
        if !checked && st.s_m > 0.8 {
            let rate = p.imu().rate_rad_s[1] - st.phi_rate_rad_s;
            let kv = st.v_m_s / r;
            assert!((rate - kv).abs() < 0.01 * kv, "{rate} vs {kv}");
            assert!(st.phi_rad < 0.0, "{st:?}");
            checked = true;
        }
    }
    assert!(checked);
    p.set_attitude(0.0, 0.0);
    let f = p.imu().specific_force_m_s2;
    assert!(
        (f[0] + STANDARD_GRAVITY).abs() < 0.01 * STANDARD_GRAVITY,
        "{f:?}"
    );
}

/// The line pressure falls by ρ·g·Δh as the pipe rises: on a 5° uphill straight, 50 m in
/// is 4.36 m higher, 42.7 kPa less than the 300 kPa head at the start; a level pipe keeps
/// the head, and a plant of another head starts there.
#[test]
fn line_pressure_follows_the_elevation_along_the_route() {
    let g = pipebot_plant_api::STANDARD_GRAVITY;
    let mut p = PhysicalPlant::new(PhysicalPlantParams::straight(100.0, 0.3048, 5.0, 0.0));
    assert!((p.line_pressure_kpa() - 300.0).abs() < 1e-9);
    p.teleport_to_s(50.0);
    let dh = 50.0 * 5f64.to_radians().sin();
    assert!((p.elevation_at(50.0) - dh).abs() < 1e-9);
    let want = 300.0 - 999.5 * g * dh / 1000.0;
    assert!(
        (p.line_pressure_kpa() - want).abs() < 1e-6,
        "{}",
        p.line_pressure_kpa()
    );
    assert!((p.line_pressure_kpa() - 257.3).abs() < 0.1);
    // Halfway between the table's metres, linear.
    assert!((p.elevation_at(50.5) - 50.5 * 5f64.to_radians().sin()).abs() < 1e-9);
    let mut level = PhysicalPlant::new(PhysicalPlantParams {
        line_head_kpa: 450.0,
        ..PhysicalPlantParams::straight(100.0, 0.3048, 0.0, 0.0)
    });
    level.teleport_to_s(80.0);
    assert_eq!(level.line_pressure_kpa(), 450.0);
    assert_eq!(level.elevation_at(f64::NAN), 0.0);
}

#[test]
fn an_open_pipe_goes_on_past_any_map_error_and_a_cap_stops_the_body_at_the_cap() {
    let open = RouteMap::from_toml_str(
        "name = \"open\"\ndiameter_in = 14\n[[segment]]\nkind = \"straight\"\nlength_m = 27.0\n",
        "open",
    )
    .unwrap();
    let params = PhysicalPlantParams {
        perturbation: Some(MapPerturbation::new(185)),
        ..PhysicalPlantParams::from_config(&Config::default(), open)
    };
    let p = PhysicalPlant::new(params);
    let truth = p.true_route().total_length_m();
    // A straight drawn up to 9 % long puts the map's B (and a stop short of it by the
    // estimate's error) up to 9 % beyond the true end: the unmapped main goes on past that.
    let block = p
        .nearest_block()
        .expect("an open pipe still ends somewhere");
    assert!(
        block > truth * 1.09 + 0.5,
        "blocked at {block} m of {truth} m"
    );
    assert!(block > p.map_route().total_length_m() + 0.5);
    // A cap is where the route says.
    let capped = PhysicalPlant::new(PhysicalPlantParams::from_config(
        &Config::default(),
        bend_route(),
    ));
    assert_eq!(capped.nearest_block(), capped.true_route().end_cap_at_m());
}
