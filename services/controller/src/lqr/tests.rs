use super::*;
use nalgebra::Vector3;

fn cfg() -> RobotConfig {
    RobotConfig::default()
}

const DT: f64 = 1.0 / 200.0;

fn design(d: f64, w: &LqrWeights) -> StabiliserDesign {
    StabiliserDesign::new(&cfg(), d, w, DT).unwrap()
}

#[test]
fn b_matches_the_papers_numbers_and_geometry() {
    // The paper's B at D ≈ 18 cm: ±123.72, −193.55, 96.77.
    let m = StabiliserModel::new(&cfg(), 0.18).unwrap();
    assert!((m.b[(1, 1)] + 123.72).abs() < 0.01, "{}", m.b);
    assert!((m.b[(1, 2)] - 123.72).abs() < 0.01);
    assert!((m.b[(3, 0)] + 193.55).abs() < 0.01);
    assert!((m.b[(3, 1)] - 96.77).abs() < 0.01);
    assert!((m.b[(3, 2)] - 96.77).abs() < 0.01);
    assert_eq!(m.b.row(0).amax(), 0.0);
    assert_eq!(m.b.row(2).amax(), 0.0);
    // Wheels 2 and 3 at ±0.433 D in the bend plane; moment arm D/2.
    assert!((m.lateral_offset_m() / 0.18 - 0.4330).abs() < 1e-4);
    assert_eq!(m.moment_arm_m(), 0.09);
    // The arm of B row 2 is that offset: B₂₃ = offset / (R I_yy).
    assert!((m.b[(1, 2)] - m.lateral_offset_m() / (0.05 * 0.0126)).abs() < 1e-9);
    assert!((m.traction_forces(&Vector3::new(0.05, 0.1, 0.0))[1] - 2.0).abs() < 1e-12);
}

#[test]
fn stabiliser_cannot_move_the_robot_along_the_pipe() {
    for d in [0.2286, PIPE_14_IN_M, 0.508] {
        let m = StabiliserModel::new(&cfg(), d).unwrap();
        let common = m.b * Vector3::new(1.0, 1.0, 1.0);
        assert!(common.amax() < 1e-12, "B·1 = {common}");
    }
}

#[test]
fn invalid_inputs_are_errors() {
    let w = LqrWeights::PAPER;
    for (q, r) in [
        ([0.0, 10.0, 200.0, 10.0], [1.0; 3]),
        ([200.0, -1.0, 200.0, 10.0], [1.0; 3]),
        ([200.0, 10.0, 200.0, 10.0], [1.0, 0.0, 1.0]),
        ([200.0, 10.0, f64::NAN, 10.0], [1.0; 3]),
    ] {
        assert!(matches!(
            tune_lqr(&cfg(), PIPE_14_IN_M, q, r, DT),
            Err(LqrError::NonPositiveWeight { .. })
        ));
    }
    assert!(matches!(
        StabiliserDesign::new(&cfg(), 0.0, &w, DT),
        Err(LqrError::InvalidDiameter(_))
    ));
    assert!(matches!(
        StabiliserDesign::new(&cfg(), PIPE_14_IN_M, &w, 0.0),
        Err(LqrError::InvalidDt(_))
    ));
    let mut bad = cfg();
    bad.izz_kg_m2 = 0.0;
    assert!(StabiliserModel::new(&bad, PIPE_14_IN_M).is_err());
}

#[test]
fn robot_model_riccati_residuals_are_small() {
    for w in [LqrWeights::PAPER, LqrWeights::ACTUATOR_SIZED] {
        for d in [0.2286, PIPE_14_IN_M, 0.508] {
            let s = design(d, &w);
            let (a, b) = (to_d(&s.model.a), to_d(&s.model.b));
            let (q, r) = (to_d(&w.q_matrix()), to_d(&w.r_matrix()));
            let p = to_d(&s.p);
            let res = riccati::care_residual(&a, &b, &q, &r, &p);
            let scale = (&p * &b * b.transpose() * &p).norm() + q.norm();
            assert!(
                res.norm() < 1e-9 * scale,
                "CARE residual {} at {d}",
                res.norm()
            );
            assert!((&p - p.transpose()).norm() < 1e-9 * p.norm());
            assert!(p.clone().cholesky().is_some(), "P not positive definite");

            let (ad, bd) = (to_d(&s.a_d), to_d(&s.b_d));
            let pd = to_d(&s.p_discrete);
            let res = riccati::dare_residual(&ad, &bd, &q, &r, &pd);
            assert!(
                res.norm() < 1e-9 * pd.norm(),
                "DARE residual {} at {d}",
                res.norm()
            );
        }
    }
}

#[test]
fn closed_loops_are_stable() {
    for w in [LqrWeights::PAPER, LqrWeights::ACTUATOR_SIZED] {
        for d in [0.2286, PIPE_14_IN_M, 0.508] {
            let s = design(d, &w);
            assert!(s.poles_continuous().iter().all(|p| p.re < 0.0));
            assert!(s.poles_discrete().iter().all(|z| z.norm() < 1.0));
        }
    }
}

#[test]
fn papers_design_has_a_pole_beyond_a_200_hz_loop_and_the_discrete_one_is_stable() {
    // At the paper's 18 cm the φ pair has its fast pole near −550 rad/s (as the issue says); in
    // the 14-in pipe B is twice as large and the fast poles are faster still.
    let at18 = design(0.18, &LqrWeights::PAPER);
    let fastest_phi_18 = at18
        .poles_continuous()
        .iter()
        .map(|p| p.re)
        .filter(|&re| re > -600.0)
        .fold(0.0, f64::min);
    assert!(
        (fastest_phi_18 + 550.0).abs() < 15.0,
        "{:?}",
        at18.poles_continuous()
    );

    let s = design(PIPE_14_IN_M, &LqrWeights::PAPER);
    let fastest = s.poles_continuous()[0].re;
    assert!(fastest < -1000.0, "{fastest}");
    // |s·dt| ≫ 1: the continuous gain sampled at 200 Hz is unstable …
    assert!(fastest * DT < -2.0);
    let sampled = s.a_d - s.b_d * s.k;
    assert!(riccati::spectral_radius(&to_d(&sampled)) > 1.0);
    // … while the discrete design at the same rate is stable.
    assert!(s.poles_discrete().iter().all(|z| z.norm() < 1.0));
    let (_, x) = s.peak_torque_from(&Vector4::new(0.3, 0.0, 0.3, 0.0), 2000);
    assert!(x.amax() < 1e-6, "{x}");
}

#[test]
fn gains_change_with_diameter() {
    let w = LqrWeights::ACTUATOR_SIZED;
    let a = design(PIPE_14_IN_M, &w);
    let b = a.redesign(&cfg(), 0.2286).unwrap();
    assert_eq!(b.model.diameter_m, 0.2286);
    assert!((a.k - b.k).norm() > 1e-3 * a.k.norm());
    assert!((a.k_discrete - b.k_discrete).norm() > 1e-3 * a.k_discrete.norm());
    // With the paper's heavy weights the angle gains (√q in torque per rad along each mode)
    // do not depend on B at all and the rate gains barely: the discrete gains change a lot.
    let c = design(PIPE_14_IN_M, &LqrWeights::PAPER);
    let d = c.redesign(&cfg(), 0.508).unwrap();
    assert!((c.k - d.k).norm() > 1e-4 * c.k.norm());
    assert!((c.k[(1, 1)] - d.k[(1, 1)]).abs() > 1e-3 * c.k[(1, 1)].abs());
    assert!((c.k_discrete - d.k_discrete).norm() > 0.1 * c.k_discrete.norm());
}

#[test]
fn gains_respect_the_symmetry_of_b() {
    for w in [LqrWeights::PAPER, LqrWeights::ACTUATOR_SIZED] {
        let s = design(PIPE_14_IN_M, &w);
        for k in [s.k, s.k_discrete] {
            let tol = 1e-9 * k.norm();
            // Wheels 2 and 3 mirror each other: opposite on φ, equal on ψ.
            for j in 0..2 {
                assert!((k[(1, j)] + k[(2, j)]).abs() < tol, "{k}");
                assert!(k[(0, j)].abs() < tol, "{k}");
            }
            for j in 2..4 {
                assert!((k[(1, j)] - k[(2, j)]).abs() < tol, "{k}");
                assert!((k[(0, j)] + 2.0 * k[(1, j)]).abs() < tol, "{k}");
            }
            // Equal R: the torques sum to zero, no net force along the pipe.
            let col_sums = k.row_sum();
            assert!(col_sums.amax() < tol, "{col_sums}");
            // Unlike the paper's printed K, rows 2 and 3 differ.
            assert!((k.row(1) - k.row(2)).amax() > 1e-3);
        }
    }
}

#[test]
fn default_weights_respect_the_actuator_limit() {
    let w = LqrWeights::default();
    assert_eq!(w, LqrWeights::ACTUATOR_SIZED);
    let th = DEFAULT_DESIGN_DEVIATION_RAD;
    for d in [0.2286, PIPE_14_IN_M, 0.508] {
        let s = design(d, &w);
        for (sp, sy) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 0.0), (0.0, 1.0)] {
            let x0 = Vector4::new(sp * th, 0.0, sy * th, 0.0);
            let (peak, x) = s.peak_torque_from(&x0, 200);
            assert!(peak <= WHEEL_TORQUE_LIMIT_NM, "{d} m {x0:?}: {peak} N·m");
            // …and a 20° deviation is cancelled to under 2° within 0.5 s.
            let (_, x_half) = s.peak_torque_from(&x0, 100);
            assert!(
                x_half[0].abs().max(x_half[2].abs()) < 2f64.to_radians(),
                "{x_half}"
            );
            assert!(x.amax() < 1e-3);
        }
        // Damping: no pole more oscillatory than ζ = 0.85, none beyond |s·dt| = 0.25 (Nyquist is π).
        for p in s.poles_continuous() {
            assert!(p.re < 0.0 && -p.re / p.norm() > 0.85, "{p}");
            assert!(p.norm() * DT < 0.25, "{p}");
        }
    }
    // The paper's weights ask far more than a wheel delivers.
    let s = design(PIPE_14_IN_M, &LqrWeights::PAPER);
    let x0 = Vector4::new(th, 0.0, th, 0.0);
    let (peak, _) = s.peak_torque_from(&x0, 1);
    assert!(peak > 1.5 * WHEEL_TORQUE_LIMIT_NM, "{peak}");
    let continuous = (s.k * x0).amax();
    assert!(continuous > 5.0 * WHEEL_TORQUE_LIMIT_NM, "{continuous}");
}

#[test]
fn report_json_has_the_cli_keys() {
    let rep = tune_lqr(
        &cfg(),
        PIPE_14_IN_M,
        [200.0, 10.0, 200.0, 10.0],
        [1.0; 3],
        DT,
    )
    .unwrap();
    let v: serde_json::Value = serde_json::from_str(&rep.to_json()).unwrap();
    let obj = v.as_object().unwrap();
    let mut keys: Vec<&str> = obj.keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(keys, ["A", "B", "K", "K_discrete", "Q", "R", "dt"]);
    let dims = |k: &str| {
        let rows = obj[k].as_array().unwrap();
        (rows.len(), rows[0].as_array().unwrap().len())
    };
    assert_eq!(dims("A"), (4, 4));
    assert_eq!(dims("B"), (4, 3));
    assert_eq!(dims("Q"), (4, 4));
    assert_eq!(dims("R"), (3, 3));
    assert_eq!(dims("K"), (3, 4));
    assert_eq!(dims("K_discrete"), (3, 4));
    assert_eq!(obj["dt"].as_f64(), Some(DT));
    assert_eq!(obj["Q"][0][0].as_f64(), Some(200.0));
    let near =
        |v: &serde_json::Value, want: f64| (v.as_f64().unwrap() - want).abs() < 1e-12 * want.abs();
    assert!(near(&obj["K"][1][2], rep.k[(1, 2)]));
    assert!(near(&obj["K_discrete"][0][3], rep.k_discrete[(0, 3)]));
    assert!(near(&obj["B"][3][0], rep.b[(3, 0)]));
    let text = rep.to_text();
    assert!(text.contains("K (continuous)") && text.contains("K_discrete"));
    assert!(text.contains("wheel 3"));
}

#[test]
#[ignore = "prints the numbers for the report"]
fn print_numbers() {
    for (name, w) in [
        ("paper", LqrWeights::PAPER),
        ("default", LqrWeights::ACTUATOR_SIZED),
    ] {
        for d in [0.18, 0.2286, PIPE_14_IN_M, 0.508] {
            let rep = TuneReport::from_design(&design(d, &w));
            println!("=== {name} weights, D = {d}\n{rep}");
            let s = design(d, &w);
            let (peak, _) = s.peak_torque_from(
                &Vector4::new(
                    DEFAULT_DESIGN_DEVIATION_RAD,
                    0.0,
                    DEFAULT_DESIGN_DEVIATION_RAD,
                    0.0,
                ),
                200,
            );
            println!("peak torque at 20/20 deg: {peak:.4} N m");
            for (p0, y0) in [
                (-46.0f64, -37.0f64),
                (-25.0, -21.0),
                (22.0, 46.0),
                (15.0, 18.0),
            ] {
                let (peak, _) = s.peak_torque_from(
                    &Vector4::new(p0.to_radians(), 0.0, y0.to_radians(), 0.0),
                    200,
                );
                println!("table 4 ({p0}, {y0}): unsaturated peak torque {peak:.3} N m");
            }
        }
    }
}
