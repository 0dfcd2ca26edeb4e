//! Hardware-in-the-loop tests: the daemon's real link and driver code against the virtual MCU
//! over a pty (serial loopback). Rates and latencies are judged from time stamps — the
//! virtual MCU's MCU-time logs and the samples' host stamps — not from wall-clock margins.
//!
//! With `PIPEBOT_HIL_PORT=/dev/ttyACM0` the `real_mcu_*` test runs against a real MCU instead;
//! without it, it prints that it was skipped.

use std::io::Write;
use std::time::{Duration, Instant};

use pipebot_config::{Config, Medium};
use pipebot_msgs::{IMU_FLAG_ACCEL_SATURATED, LinkState, RangeStatus};
use pipebot_system_tests::TestBus;
use pipebot_system_tests::hil::{CONTROL_PERIOD, Rig, RigOptions};
use pipebot_vmcu::MotorSource;
use pipebot_wire::{MotorMode, TimeBase};

const G: f64 = 9.80665;

fn config() -> Config {
    let mut c = Config::default();
    // Fast offset compensation would zero our reference readings; the drivers' unit tests
    // cover it.
    c.imu.fast_offset_compensation = false;
    c
}

fn imu_rate_hz(samples: &[pipebot_msgs::ImuSample]) -> f64 {
    let first = samples.first().unwrap().header.stamp_ns;
    let last = samples.last().unwrap().header.stamp_ns;
    (samples.len() - 1) as f64 / ((last - first) as f64 * 1e-9)
}

#[test]
fn imu_streams_at_its_odr_and_decodes_to_the_truth_at_two_ranges() {
    for range_g in [2, 16] {
        let bus = TestBus::new();
        let mut c = config();
        c.imu.accel_range_g = range_g;
        c.imu.gyro_range_dps = if range_g == 2 { 125 } else { 2000 };
        let mut opts = RigOptions::new(c);
        // Start the MCU clock 1.5 s before its u32 wrap and the BMI160's 24-bit sensortime
        // 2.5 s before its wrap: the stream must cross both unharmed.
        opts.vmcu.clock_start_us = u32::MAX - 1_500_000;
        opts.vmcu.imu.sensortime_start_ticks = 0xFF_FFFF - 64_000;
        // A tilted, rotating robot so every axis carries a value of known sign.
        opts.vmcu.imu.accel_bias_m_s2 = [1.0, -2.0, 0.0];
        opts.vmcu.imu.gyro_bias_rad_s = [0.5, -0.25, 0.125];
        let mut rig = Rig::start(&bus, opts);
        rig.wait_streaming();
        rig.clear();
        rig.run_for(Duration::from_secs(3));

        let n = rig.imu.len();
        assert!(n > 400, "only {n} IMU samples in 3 s");
        let rate = imu_rate_hz(&rig.imu);
        assert!(
            (rate - 200.0).abs() < 10.0,
            "IMU rate {rate:.2} Hz (±5 % of 200)"
        );
        // Consecutive samples: sensortime advances by one ODR period (128 ticks at 200 Hz).
        let wraps = rig
            .imu
            .windows(2)
            .filter(|w| w[1].sensor_time < w[0].sensor_time)
            .count();
        assert_eq!(wraps, 1, "sensortime should wrap once in the window");
        for w in rig.imu.windows(2) {
            let d = w[1].sensor_time.wrapping_sub(w[0].sensor_time) & 0xFF_FFFF;
            assert_eq!(d, 128, "sensortime step");
            assert!(w[1].header.stamp_ns > w[0].header.stamp_ns);
        }
        let lsb_accel = range_g as f64 * G / 32768.0;
        let lsb_gyro = c_gyro_lsb(if range_g == 2 { 125 } else { 2000 });
        let truth = [1.0, -2.0, G];
        let gyro_truth = [0.5, -0.25, 0.125];
        for s in &rig.imu {
            for i in 0..3 {
                let e = (s.accel_m_s2[i] as f64 - truth[i]).abs();
                assert!(
                    e <= 1.5 * lsb_accel,
                    "accel[{i}] {} vs {} at ±{range_g} g",
                    s.accel_m_s2[i],
                    truth[i]
                );
                let e = (s.gyro_rad_s[i] as f64 - gyro_truth[i]).abs();
                assert!(
                    e <= 1.5 * lsb_gyro,
                    "gyro[{i}] {} vs {}",
                    s.gyro_rad_s[i],
                    gyro_truth[i]
                );
            }
            assert_eq!(s.flags & IMU_FLAG_ACCEL_SATURATED, 0);
        }
        let stats = rig.link.last().unwrap();
        assert_eq!(
            stats.crc_errors + stats.length_errors + stats.cobs_errors,
            0
        );
    }
}

/// One gyro LSB in rad/s for a range in °/s.
fn c_gyro_lsb(range_dps: u32) -> f64 {
    (range_dps as f64 / 32768.0).to_radians()
}

#[test]
fn ranges_match_the_truth_in_air_and_water_and_no_echo_stays_no_echo() {
    for medium in [Medium::Air, Medium::Water] {
        let bus = TestBus::new();
        let mut c = config();
        c.sonar.medium = medium;
        if medium == Medium::Water {
            // 3.9 m in water is a 5.3 ms flight: a shorter timeout is enough.
            c.sonar.echo_timeout_us = 20_000;
        }
        let mut rig = Rig::start(&bus, RigOptions::new(c));
        rig.wait_streaming();
        for d in [0.05, 0.5, 1.5, 3.0, 3.9] {
            rig.with_plant(move |p| p.set_wall_distance_m(Some(d)));
            // Skip measurements that may have started before the wall moved.
            rig.run_for(Duration::from_millis(150));
            rig.clear();
            rig.run_until("three range samples", Duration::from_secs(10), |r| {
                r.range.len() >= 3
            });
            for s in &rig.range {
                assert_eq!(
                    s.status.get(),
                    Some(RangeStatus::Valid),
                    "{medium:?} at {d} m"
                );
                assert!(
                    (s.range_m as f64 - d).abs() < 0.01,
                    "{medium:?}: {} m for {d} m",
                    s.range_m
                );
                let c_expected = if medium == Medium::Water {
                    1481.0
                } else {
                    343.4
                };
                // Fresh water at 20 °C: 1481–1483 m/s depending on the formula.
                let tol = if medium == Medium::Water { 2.0 } else { 0.5 };
                assert!(
                    (s.sound_speed_m_s as f64 - c_expected).abs() < tol,
                    "{}",
                    s.sound_speed_m_s
                );
            }
        }
        // Nothing in range: "no echo", never a made-up distance.
        rig.with_plant(|p| p.set_wall_distance_m(None));
        rig.run_for(Duration::from_millis(150));
        rig.clear();
        rig.run_until("two range samples", Duration::from_secs(10), |r| {
            r.range.len() >= 2
        });
        for s in &rig.range {
            assert_eq!(s.status.get(), Some(RangeStatus::NoEcho));
            assert!(s.range_m.is_nan());
        }
    }
}

#[test]
fn wheels_follow_commanded_voltages_with_the_right_duty_direction_and_speed() {
    let bus = TestBus::new();
    let mut rig = Rig::start(&bus, RigOptions::new(config()));
    rig.wait_streaming();
    rig.armed = true;
    rig.command = Some([6.0, -3.0, 4.5]);
    // Steady state: many wheel time constants (50 ms).
    rig.run_for(Duration::from_millis(800));
    rig.clear();
    rig.run_for(Duration::from_millis(300));
    let truth = rig.vmcu.truth();
    let last = rig.wheels.last().unwrap();
    for i in 0..3 {
        let t = truth.wheel_speeds_rad_s[i];
        let m = last.speed_rad_s[i] as f64;
        assert!(t.abs() > 1.0, "wheel {i} not turning: {t}");
        assert!(
            (m - t).abs() <= 0.02 * t.abs(),
            "wheel {i}: measured {m} rad/s, truth {t}"
        );
    }
    // The duty the MCU received: V / (battery − bridge drop), signed.
    let battery = last.battery_v as f64;
    let drop = rig.config.motor.bridge_drop_v;
    let log = rig.vmcu.motor_log();
    let applied = log
        .iter()
        .rev()
        .find(|e| matches!(e.source, MotorSource::Host { .. }))
        .unwrap();
    for (i, v) in [6.0f64, -3.0, 4.5].iter().enumerate() {
        let expected = v / (battery - drop) * 32767.0;
        let got = applied.outputs[i].duty as f64;
        assert_eq!(applied.outputs[i].mode, MotorMode::Drive);
        assert!(
            (got - expected).abs() <= 0.01 * 32767.0,
            "wheel {i}: duty {got}, expected {expected:.0}"
        );
    }
    assert!(last.speed_rad_s[1] < 0.0 && last.speed_rad_s[0] > 0.0);
    assert_eq!(last.gated, 0);
}

#[test]
fn stale_safety_and_stale_commands_brake_and_stale_commands_are_never_repeated() {
    let bus = TestBus::new();
    let mut rig = Rig::start(&bus, RigOptions::new(config()));
    rig.wait_streaming();
    rig.armed = true;
    rig.command = Some([5.0, 5.0, 5.0]);
    rig.run_for(Duration::from_millis(300));

    // The controller stops: the MCU must see a brake within the command timeout plus two
    // control periods after the last drive frame (MCU time), and no drive frame after it.
    rig.vmcu.clear_logs();
    rig.run_for(Duration::from_millis(50));
    rig.command = None;
    rig.run_for(Duration::from_millis(300));
    let log = rig.vmcu.motor_log();
    let last_drive = log
        .iter()
        .rposition(|e| e.outputs.iter().any(|o| o.mode == MotorMode::Drive))
        .expect("no drive frame seen");
    let brake = log[last_drive + 1..]
        .iter()
        .find(|e| {
            matches!(e.source, MotorSource::Host { .. })
                && e.outputs.iter().all(|o| o.mode == MotorMode::Brake)
        })
        .expect("no brake after the commands stopped");
    let dt_ms = brake.mcu_time_us.wrapping_sub(log[last_drive].mcu_time_us) as f64 / 1e3;
    let bound = rig.config.motor.command_timeout_ms + 2.0 * CONTROL_PERIOD.as_secs_f64() * 1e3;
    assert!(
        dt_ms <= bound,
        "brake {dt_ms:.1} ms after the last drive (bound {bound} ms)"
    );
    assert!(
        log[last_drive + 1..]
            .iter()
            .all(|e| e.outputs.iter().all(|o| o.mode != MotorMode::Drive)),
        "a stale drive command was re-sent"
    );
    // While gated the driver keeps the MCU actively braked: its own timeout never fires.
    assert!(log.iter().all(|e| e.source != MotorSource::Timeout));

    // Commands again but the watchdog stops arming: brake, and stay braked.
    rig.command = Some([5.0, 5.0, 5.0]);
    rig.run_for(Duration::from_millis(200));
    rig.vmcu.clear_logs();
    rig.armed = false;
    rig.run_for(Duration::from_millis(400));
    let log = rig.vmcu.motor_log();
    let first_brake = log
        .iter()
        .position(|e| e.outputs.iter().all(|o| o.mode == MotorMode::Brake))
        .expect("stale safety did not brake");
    let since_brake = &log[first_brake..];
    assert!(
        since_brake
            .iter()
            .all(|e| e.outputs.iter().all(|o| o.mode == MotorMode::Brake))
    );
    let last_drive_ms = log[..first_brake]
        .last()
        .map(|e| first_brake_ms(e.mcu_time_us, log[first_brake].mcu_time_us));
    // The safety timeout is 100 ms; the last armed sample was up to one watchdog period
    // (20 ms) older than the last drive frame.
    if let Some(ms) = last_drive_ms {
        let bound = rig.config.motor.safety_timeout_ms + 2.0 * CONTROL_PERIOD.as_secs_f64() * 1e3;
        assert!(
            ms <= bound,
            "brake {ms:.1} ms after the last drive with stale safety"
        );
    }
    let w = rig.wheels.last().unwrap();
    assert_eq!(w.gated, 1);
}

fn first_brake_ms(from_us: u32, to_us: u32) -> f64 {
    to_us.wrapping_sub(from_us) as f64 / 1e3
}

#[test]
fn the_mcus_own_timeout_brakes_when_the_host_goes_silent() {
    let bus = TestBus::new();
    let mut rig = Rig::start(&bus, RigOptions::new(config()));
    rig.wait_streaming();
    rig.armed = true;
    rig.command = Some([5.0, 5.0, 5.0]);
    rig.run_for(Duration::from_millis(200));
    // The host hangs: nothing is stepped, nothing is sent.
    std::thread::sleep(Duration::from_millis(500));
    let log = rig.vmcu.motor_log();
    let timeout = log
        .iter()
        .position(|e| e.source == MotorSource::Timeout)
        .expect("the MCU did not brake by itself");
    let last_host = log[..timeout]
        .iter()
        .rev()
        .find(|e| matches!(e.source, MotorSource::Host { .. }))
        .unwrap();
    let dt_ms = log[timeout].mcu_time_us.wrapping_sub(last_host.mcu_time_us) as f64 / 1e3;
    assert!((dt_ms - 250.0).abs() < 2.0, "MCU timeout after {dt_ms} ms");
    assert!(rig.vmcu.truth().motor_timeout);
}

#[test]
fn an_mcu_reset_mid_run_is_counted_and_the_devices_are_configured_again() {
    let bus = TestBus::new();
    let mut rig = Rig::start(&bus, RigOptions::new(config()));
    rig.wait_streaming();
    let boot_before = rig.vmcu.stats().boot_count;
    rig.vmcu.reset();
    rig.clear();
    rig.run_until(
        "IMU samples after the reset",
        Duration::from_secs(20),
        |r| r.imu.len() >= 20 && r.link.last().is_some_and(|l| l.mcu_resets >= 1),
    );
    let stats = rig.link.last().unwrap();
    assert_eq!(stats.mcu_resets, 1);
    assert_eq!(stats.boot_counter, boot_before + 1);
    assert_eq!(rig.node.link_state(), LinkState::Up);
    // Ranges and wheels resume too (the drivers re-sent their configuration).
    rig.run_until(
        "range and wheels after the reset",
        Duration::from_secs(10),
        |r| !r.range.is_empty() && r.wheels.len() > 10,
    );
}

#[test]
fn clock_sync_maps_a_200_ppm_fast_mcu_clock_to_host_time_within_1_ms() {
    let bus = TestBus::new();
    let mut opts = RigOptions::new(config());
    opts.vmcu.clock_drift_ppm = 200.0;
    opts.vmcu.clock_start_us = 1_234_567_890;
    let mut rig = Rig::start(&bus, opts);
    rig.wait_streaming();
    rig.run_for(Duration::from_secs(4)); // settling: a few heartbeat round trips
    let mut worst_us = 0.0f64;
    for _ in 0..20 {
        rig.run_for(Duration::from_millis(100));
        let before = pipebot_bus::monotonic_ns();
        let truth = rig.vmcu.truth();
        let after = pipebot_bus::monotonic_ns();
        let mapped = rig.node.link().clock().host_ns(truth.mcu_time_us);
        let mid = (before + after) / 2;
        let err_us = (mapped as f64 - mid as f64).abs() / 1e3 - (after - before) as f64 / 2e3;
        worst_us = worst_us.max(err_us);
    }
    println!("clock sync: worst mapping error {worst_us:.0} µs over 20 checks");
    assert!(worst_us < 1000.0, "clock mapping off by {worst_us:.0} µs");
    let stats = rig.link.last().unwrap();
    let drift_ppm = stats.clock_drift_ppb / 1e3;
    assert!(
        (drift_ppm - 200.0).abs() < 50.0,
        "drift estimate {drift_ppm:.1} ppm"
    );
}

#[test]
fn injected_corruption_is_never_accepted_and_costs_no_intact_frame() {
    let bus = TestBus::new();
    let mut rig = Rig::start(&bus, RigOptions::new(config()));
    rig.wait_streaming();
    // Count from a clean slate on both sides.
    rig.run_for(Duration::from_millis(100));
    let ok_before = rig.node.link().stats().frames_ok;
    let err_before = errors(&rig.node.link().stats());
    rig.vmcu.clear_logs();
    rig.vmcu.set_corruption(1000);
    rig.run_for(Duration::from_secs(3));
    rig.vmcu.set_corruption(0);
    // The MCU goes on sending: at any instant some frames are in flight (delivered to the pty,
    // not read by the node yet, or read before the MCU's log has them), so one snapshot may
    // disagree by a frame or two on a loaded machine. A lost intact frame is a deficit that
    // never closes; one in flight closes at the next step. So: snapshots (the node's counts,
    // then the MCU's log) after each step until they agree, at most 100.
    let snapshot = |rig: &pipebot_system_tests::hil::Rig| {
        let stats = rig.node.link().stats();
        let log = rig.vmcu.frame_log();
        let delivered = log.iter().filter(|f| f.delivered).count() as u64;
        let touched = log.iter().filter(|f| f.delivered && f.touched).count() as u64;
        (stats, delivered - touched, touched)
    };
    let mut tries = 0;
    let (stats, intact, touched) = loop {
        rig.run_for(Duration::from_millis(50));
        let (stats, intact, touched) = snapshot(&rig);
        tries += 1;
        if stats.frames_ok - ok_before == intact || tries == 100 {
            break (stats, intact, touched);
        }
    };
    let ok = stats.frames_ok - ok_before;
    let errs = errors(&stats) - err_before;
    assert!(touched > 10, "the injector touched only {touched} frames");
    assert_eq!(
        ok, intact,
        "accepted frames vs intact frames ({touched} touched, {tries} snapshots)"
    );
    assert!(
        errs >= touched,
        "{errs} errors counted for {touched} touched frames"
    );
}

fn errors(s: &pipebot_msgs::LinkStats) -> u64 {
    s.crc_errors
        + s.length_errors
        + s.invalid_fields
        + s.cobs_errors
        + s.oversize_errors
        + s.version_errors
        + s.unknown_types
}

#[test]
fn unplugging_the_mcu_brakes_reports_link_down_and_recovers_by_itself() {
    let bus = TestBus::new();
    let mut opts = RigOptions::new(config());
    opts.symlink = true;
    let mut rig = Rig::start(&bus, opts);
    rig.wait_streaming();
    rig.armed = true;
    rig.command = Some([4.0, 4.0, 4.0]);
    rig.run_for(Duration::from_millis(200));

    rig.vmcu.unplug();
    rig.run_until("link down", Duration::from_secs(10), |r| {
        r.link
            .last()
            .is_some_and(|l| l.state.get() == Some(LinkState::Down))
    });
    assert!(matches!(
        rig.node.motor().state(),
        pipebot_motor::MotorState::LinkDown
    ));
    // The MCU, still powered, brakes by its own timeout.
    rig.run_for(Duration::from_millis(400));
    assert!(rig.vmcu.truth().motor_timeout);

    rig.vmcu.replug().unwrap();
    rig.clear();
    rig.run_until(
        "link up again with IMU samples",
        Duration::from_secs(20),
        |r| r.node.link_state() == LinkState::Up && r.imu.len() >= 10,
    );
    let stats = rig.node.link().stats();
    assert!(stats.reconnects >= 1, "reconnects {}", stats.reconnects);
}

#[test]
fn real_mcu_when_pipebot_hil_port_names_one() {
    let Ok(port) = std::env::var("PIPEBOT_HIL_PORT") else {
        println!(
            "skipped: set PIPEBOT_HIL_PORT=/dev/ttyACM0 to run the HIL suite's real-MCU check"
        );
        return;
    };
    // Against real hardware: link up, the IMU streams at its ODR and reads gravity.
    let bus = TestBus::new();
    let b = bus.open("hil-real");
    let mut c = config();
    c.link.port = port;
    let mut node = pipebot_node::McuNode::new(&b, &c).unwrap();
    let mut imu = b.subscriber(&pipebot_msgs::topics::IMU).unwrap();
    let mut samples = Vec::new();
    let end = std::time::Instant::now() + Duration::from_secs(20);
    while samples.len() < 400 && std::time::Instant::now() < end {
        node.step();
        while let Some(s) = imu.receive_copy().unwrap() {
            samples.push(s);
        }
    }
    assert!(
        samples.len() >= 400,
        "only {} IMU samples from the real MCU",
        samples.len()
    );
    let rate = imu_rate_hz(&samples);
    assert!((rate - 200.0).abs() < 10.0, "IMU rate {rate:.1} Hz");
    let g: f64 = samples
        .iter()
        .map(|s| {
            (s.accel_m_s2
                .iter()
                .map(|a| (*a as f64).powi(2))
                .sum::<f64>())
            .sqrt()
        })
        .sum::<f64>()
        / samples.len() as f64;
    assert!((g - G).abs() < 0.5, "|a| = {g:.2} m/s² at rest");
}

#[test]
fn the_attitude_filter_runs_behind_the_imu_driver_and_reads_the_tilt() {
    let bus = TestBus::new();
    let mut opts = RigOptions::new(config());
    // The IMU is mounted tilted by 6° about y and -4° about x, and nobody told the daemon:
    // the attitude must show the tilt (nose down = +φ) once aligned.
    opts.plant.mounting_rpy_deg = [-4.0, 6.0, 0.0];
    let mut rig = Rig::start(&bus, opts);
    rig.wait_streaming();
    rig.run_until("a valid attitude", Duration::from_secs(20), |r| {
        r.attitude.last().is_some_and(|a| a.valid == 1)
    });
    rig.clear();
    rig.run_for(Duration::from_millis(500));
    assert!(
        rig.attitude.len() >= rig.imu.len().saturating_sub(2),
        "one attitude per IMU sample"
    );
    let a = rig.attitude.last().unwrap();
    // The daemon assumes no mounting rotation, so it reads the sensor's tilt as the robot's:
    // the same roll and pitch that `pipebot calibrate` would write as `imu.mounting_rpy_deg`.
    assert!(
        (a.phi_rad.to_degrees() - 6.0).abs() < 0.5,
        "φ = {:.2}°",
        a.phi_rad.to_degrees()
    );
    assert!(
        (a.roll_rad.to_degrees() + 4.0).abs() < 0.5,
        "roll = {:.2}°",
        a.roll_rad.to_degrees()
    );
    assert!(a.psi_rad.abs() < 0.01);
    // Stamped like the IMU sample it includes.
    let last_imu = rig.imu.last().unwrap();
    assert!(
        rig.attitude
            .iter()
            .any(|x| x.header.stamp_ns == last_imu.header.stamp_ns)
    );
}

#[test]
fn the_daemons_controller_holds_0_2_m_s_and_the_attitude_on_a_straight() {
    use pipebot_msgs::{NavCommand, Phase};
    use pipebot_plant::{PhysicalPlantParams, PlantNoise};
    const IN: f64 = 0.0254;
    let bus = TestBus::new();
    let mut opts = RigOptions::new(Config::default());
    // The physical plant with its mismatch to the controller's model: inertia 15 % off, 2 ms
    // actuation delay, BMI160 noise and offsets, traction limits.
    let mut plant = PhysicalPlantParams::straight(30.0, 14.0 * IN, 0.0, 0.0);
    plant.noise = Some(PlantNoise::bmi160(9));
    plant.inertia_error_fraction = 0.15;
    plant.actuation_delay_s = 0.002;
    opts.physical = Some(plant);
    opts.controller = Some(pipebot_controller::StartPipe {
        diameter_m: 14.0 * IN,
        inclination_rad: 0.0,
    });
    let mut rig = Rig::start(&bus, opts);
    rig.armed = true;
    rig.wait_streaming();
    rig.run_until("a valid attitude", Duration::from_secs(20), |r| {
        r.attitude.last().is_some_and(|a| a.valid == 1)
    });
    let mut nav = NavCommand {
        speed_m_s: 0.2,
        hold_arc_length_m: f64::NAN,
        diameter_m: 14.0 * IN,
        config_index: u32::MAX,
        ..NavCommand::default()
    };
    nav.phase = Phase::Track.into();
    rig.nav = Some(nav);
    rig.run_until("the controller tracking", Duration::from_secs(10), |r| {
        r.status
            .last()
            .is_some_and(|s| s.phase == Phase::Track.into())
    });
    rig.run_for(Duration::from_secs(3));
    rig.clear();
    rig.run_for(Duration::from_secs(3));

    // Speed from the encoder samples' own angles and stamps (odometry), over the longest
    // stretch the motor gate did not interrupt (each report carries its count): a stall of
    // this loaded machine brakes the drive, and the gate holds it 100 ms before driving
    // again, which is the gate's doing, not the controller's tracking. A stretch that
    // follows an interruption is judged from 0.5 s after it (the robot accelerating again).
    let r = rig.config.robot.wheel_radius_m;
    let mean = |w: &pipebot_msgs::WheelState| w.angle_rad.iter().sum::<f64>() / 3.0;
    let secs = |a: &pipebot_msgs::WheelState, b: &pipebot_msgs::WheelState| {
        (b.header.stamp_ns - a.header.stamp_ns) as f64 * 1e-9
    };
    let stretches = rig
        .wheels
        .chunk_by(|a, b| a.gate_interruptions == b.gate_interruptions && b.gated == 0);
    let first_count = rig.wheels.first().map(|w| w.gate_interruptions);
    let (first, last) = stretches
        .filter_map(|s| {
            let s0 = s.first()?;
            let from = if Some(s0.gate_interruptions) == first_count {
                0
            } else {
                s.partition_point(|w| secs(s0, w) < 0.5)
            };
            Some((s.get(from)?, s.last()?))
        })
        .max_by(|a, b| secs(a.0, a.1).total_cmp(&secs(b.0, b.1)))
        .expect("wheel samples");
    let dt = secs(first, last);
    let v = r * (mean(last) - mean(first)) / dt;
    let interrupted = rig.wheels.last().unwrap().gate_interruptions - first_count.unwrap();
    assert!(
        dt > 1.5,
        "{dt:.2} s of wheel samples without a brake ({interrupted} interruptions)"
    );
    assert!(
        (v - 0.2).abs() < 0.2 * 0.03,
        "odometry speed {v} m/s over {dt:.2} s ({interrupted} interruptions in the 3 s)"
    );
    // Attitude from the daemon's own estimate and from the plant's truth.
    let worst = rig
        .attitude
        .iter()
        .fold(0.0f64, |m, a| m.max(a.phi_rad.abs()).max(a.psi_rad.abs()));
    assert!(
        worst.to_degrees() < 2.0,
        "estimate deviated {:.2}°",
        worst.to_degrees()
    );
    let truth = rig.with_physical(|p| *p.state());
    assert!(
        truth.phi_rad.abs().to_degrees() < 2.0 && truth.psi_rad.abs().to_degrees() < 2.0,
        "true φ {:.2}°, ψ {:.2}°",
        truth.phi_rad.to_degrees(),
        truth.psi_rad.to_degrees()
    );
    assert!(
        (truth.v_m_s - 0.2).abs() < 0.02,
        "true speed {} m/s",
        truth.v_m_s
    );
    // Every IMU sample ran a control step: one status per attitude sample.
    assert!(rig.status.len() + 2 >= rig.attitude.len());
    let s = rig.status.last().unwrap();
    eprintln!(
        "HIL straight at 0.2 m/s: odometry {v:.4} m/s over {dt:.2} s, worst |φ|,|ψ| estimate {:.2}°, \
         truth φ {:.2}° ψ {:.2}° v {:.4} m/s; status steps {} deadline misses {} invalid {} saturated {}",
        worst.to_degrees(),
        truth.phi_rad.to_degrees(),
        truth.psi_rad.to_degrees(),
        truth.v_m_s,
        s.steps,
        s.deadline_misses,
        s.invalid_inputs,
        s.saturated_steps
    );
}

/// A host made of the daemon's own link core (`pipebot_link::LinkCore`, which counts the
/// sequence gaps) on a raw pty, stepped by the test; a second, plain decoder on the same bytes
/// keeps every accepted frame for the test's independent count.
struct LinkHost {
    core: pipebot_node::pipebot_link::LinkCore,
    port: std::fs::File,
    rx: std::sync::mpsc::Receiver<Vec<u8>>,
    tap: pipebot_wire::Decoder,
    frames: Vec<pipebot_wire::Frame>,
    up: usize,
}

impl LinkHost {
    /// Opens `path` with no heartbeats and no periodic Status, so that the MCU sends only
    /// what the test asks for.
    fn open(path: &str) -> Self {
        use std::io::Read;
        let cfg = pipebot_config::LinkConfig {
            port: path.to_owned(),
            heartbeat_hz: 0.0,
            status_hz: 0.0,
            ..pipebot_config::LinkConfig::default()
        };
        let port = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .expect("open the MCU's pty");
        let mut reader = port.try_clone().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = reader.read(&mut buf) {
                if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                    break;
                }
            }
        });
        let mut core = pipebot_node::pipebot_link::LinkCore::new(&cfg);
        core.port_opened(pipebot_bus::monotonic_ns());
        Self {
            core,
            port,
            rx,
            tap: pipebot_wire::Decoder::accepting(pipebot_wire::Direction::McuToHost),
            frames: Vec::new(),
            up: 0,
        }
    }

    /// Feeds what arrives within `d` to the core and writes what it queues.
    fn run_for(&mut self, d: Duration) {
        use pipebot_node::pipebot_link::LinkEvent;
        let end = Instant::now() + d;
        loop {
            let now_ns = pipebot_bus::monotonic_ns();
            self.core.poll(now_ns);
            let pending = self.core.tx_pending().to_vec();
            if !pending.is_empty() {
                self.port.write_all(&pending).expect("write to the MCU");
                self.core.tx_consume(pending.len());
            }
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return;
            }
            let Ok(bytes) = self.rx.recv_timeout(left.min(Duration::from_millis(5))) else {
                continue;
            };
            let frames = &mut self.frames;
            self.tap.push(&bytes, |r| frames.extend(r.ok()));
            let up = &mut self.up;
            self.core
                .receive(&bytes, pipebot_bus::monotonic_ns(), &mut |ev, ctx| {
                    if let LinkEvent::Up { .. } = ev {
                        *up += 1;
                        ctx.set_configured();
                    }
                });
        }
    }

    fn wait_up(&mut self) {
        let end = Instant::now() + Duration::from_secs(10);
        while self.up == 0 {
            assert!(Instant::now() < end, "no hello from the MCU");
            self.run_for(Duration::from_millis(10));
        }
        // The link's StatusConfigure (period 0) is answered by nothing: let it arrive.
        self.run_for(Duration::from_millis(100));
    }

    /// Queues all of `msgs` and writes them in one go (back to back on the line).
    fn send_all(&mut self, msgs: &[pipebot_wire::Message]) {
        let now_ns = pipebot_bus::monotonic_ns();
        for &m in msgs {
            self.core.send(m, now_ns).expect("queue a request");
        }
        let pending = self.core.tx_pending().to_vec();
        self.port.write_all(&pending).expect("write to the MCU");
        self.core.tx_consume(pending.len());
    }

    /// Frames received since index `from` that answer a request: replies and Nacks.
    fn answers_since(&self, from: usize) -> usize {
        use pipebot_wire::MessageType as T;
        self.frames[from..]
            .iter()
            .filter(|f| {
                matches!(
                    f.msg_type(),
                    T::HeartbeatReply | T::I2cReadReply | T::I2cWriteReply | T::Nack
                )
            })
            .count()
    }

    /// Asks for one Status at once (closing any gap at the tail) and returns it.
    fn status_now(&mut self) -> pipebot_wire::Status {
        let from = self.frames.len();
        self.send_all(&[pipebot_wire::StatusConfigure { period_ms: 20 }.into()]);
        let end = Instant::now() + Duration::from_secs(2);
        loop {
            if let Some(s) = self.frames[from..].iter().find_map(|f| match f.msg {
                pipebot_wire::Message::Status(s) => Some(s),
                _ => None,
            }) {
                self.send_all(&[pipebot_wire::StatusConfigure { period_ms: 0 }.into()]);
                self.run_for(Duration::from_millis(50));
                return s;
            }
            assert!(Instant::now() < end, "no Status");
            self.run_for(Duration::from_millis(5));
        }
    }
}

/// PROTOCOL.md 4.2, 8.2 and 8.4 (version 2), against the virtual MCU: 12 I2cReads back to back
/// get 7 replies into its 256-byte transmit buffer and the rest dropped; each dropped reply
/// uses up its sequence number, so the daemon's link core counts exactly the drops as lost
/// (version 1: 5 silent drops, a gap count of 0).
#[test]
fn a_reply_dropped_for_a_full_buffer_is_a_sequence_gap_the_host_counts() {
    use pipebot_wire::{Faults, I2cRead, Message};
    let config = config();
    let vmcu = pipebot_vmcu::VirtualMcu::spawn(
        pipebot_vmcu::VmcuConfig::from_config(&config),
        pipebot_vmcu::SimplePlant::boxed_from_config(&config),
    )
    .expect("spawn the virtual MCU");
    let mut h = LinkHost::open(&vmcu.port_path().to_string_lossy());
    h.wait_up();
    let lost_before = h.core.counters().seq_lost;
    let overflows_before = vmcu.stats().tx_overflows;
    let from = h.frames.len();
    let reads: Vec<Message> = (0..12)
        .map(|tag| {
            Message::from(I2cRead {
                tag,
                addr: 0x68,
                reg: 0x0C,
                count: 16,
            })
        })
        .collect();
    h.send_all(&reads);
    h.run_for(Duration::from_millis(300));
    let answers = h.answers_since(from);
    let st = h.status_now();
    let dropped = vmcu.stats().tx_overflows - overflows_before;
    assert!(dropped > 0, "{answers} answers: nothing dropped");
    assert_eq!(
        answers as u64 + dropped,
        12,
        "one reply or one drop per read"
    );
    assert!(st.faults.contains(Faults::TX_OVERFLOW), "{st:?}");
    let lost = h.core.counters().seq_lost - lost_before;
    println!("12 reads, {answers} replies, {dropped} dropped; host counted {lost} lost");
    assert_eq!(lost, dropped, "the host's gap count sees every drop");
    assert_eq!(
        u64::from(st.tx_frames_dropped),
        vmcu.stats().tx_overflows,
        "the MCU's own count, since its boot"
    );
    assert_eq!(h.core.counters().mcu_tx_dropped, st.tx_frames_dropped);
}
