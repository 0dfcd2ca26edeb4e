//! The gyro bias the attitude filter uses stays the plant's through a mission's bends and
//! slopes: the yaw axis is integrated gyro alone between rests, so a bias error there is a
//! heading drift that the stabiliser turns into a body yawed in its pipe (wheels under-reading,
//! the localizer overconfident, the watchdog's ψ limit at the next fitting).
//!
//! Generated world 52 (86 m of 14.5-inch main on slopes of −14° to +12.5°, eleven vertical and
//! horizontal bends, at 0.1 m/s) is judged against the simulator's true bias three times: as
//! configured (the bias about y and z read from the wheels while driving), with that observer
//! off (`attitude.wheel_bias_tau_s` 0: the alignment's bias for the whole mission, the rests
//! being a second each), and with the Mahony integral term on instead (`attitude.ki` 0.02, an
//! old default), which learns the bends' accelerations as bias. The contrasts show the
//! measure can fail. (The missions themselves are not judged here.)

use nalgebra::Vector3;
use pipebot_config::Config;
use pipebot_lockstep::campaign::{CampaignOptions, mission_speed_m_s, time_limit_s};
use pipebot_lockstep::{MissionOptions, MissionSim, worlds};

/// World 52's mission with `ki`: its final state, and the largest
/// heading drift the filter's gyro bias error (against the plant's) integrated to, rad.
fn fly(ki: f64, wheel_bias_tau_s: f64) -> (String, f64) {
    const SEED: u64 = 52;
    let opts = CampaignOptions::default();
    let speed = mission_speed_m_s(SEED, &opts);
    let world = worlds::generate_within(SEED, &opts.limits);
    let mut config = Config::default();
    config.sim.seed = SEED;
    config.localizer.seed = SEED;
    config.mission.speed_m_s = speed;
    config.attitude.ki = ki;
    config.attitude.wheel_bias_tau_s = wheel_bias_tau_s;
    let mission = MissionOptions {
        max_s: time_limit_s(
            world.route.total_length_m(),
            world.route.configuration_count(),
            speed,
        ),
        max_dwell_s: opts.max_dwell_s,
        ..MissionOptions::default()
    };
    let mut sim = MissionSim::new(&config, pipebot_plant::sim_params(&config, world.route));
    let (mut drift, mut worst, mut last_t) = (0.0f64, 0.0f64, None::<f64>);
    let summary = sim.run(&mission, |s| {
        // The alignment's first second sets the bias; judged from 5 s of simulated time on.
        let t = s.cl.time_s();
        if t < 5.0 {
            return;
        }
        let error = s.cl.filter.gyro_bias() - Vector3::from(s.cl.plant().imu_bias().1);
        // The part about the vertical is what the heading integrates.
        let vertical = s.cl.filter.orientation().transform_vector(&error).z;
        if let Some(t0) = last_t {
            drift += vertical * (t - t0);
        }
        last_t = Some(t);
        worst = worst.max(drift.abs());
    });
    (summary.final_state, worst)
}

#[test]
fn the_gyro_bias_stays_the_plants_through_bends_and_slopes() {
    let d = Config::default().attitude;
    let (state, drift) = fly(d.ki, d.wheel_bias_tau_s);
    eprintln!(
        "as configured: {state}; heading drift from the bias up to {:.1}°",
        drift.to_degrees()
    );
    let (rest_state, rest_drift) = fly(d.ki, 0.0);
    eprintln!(
        "no wheel bias: {rest_state}; heading drift from the bias up to {:.1}°",
        rest_drift.to_degrees()
    );
    let (old_state, old_drift) = fly(0.02, 0.0);
    eprintln!(
        "ki 0.02: {old_state}; heading drift from the bias up to {:.1}°",
        old_drift.to_degrees()
    );
    // 500 s of mission: 2° is a bias error of 0.07 mrad/s on average, under the alignment's
    // own (100 samples of 1.2 mrad/s noise: 0.12 mrad/s); measured 0.4°, 4.3° without the
    // wheels, 5.5° with the integral (2026-12-25; the integral's was 14.9° while the plant's
    // left and right turns on slopes were about the sloped pipe's z, its gyro and gravity
    // disagreeing at every such bend: part of what the integral learnt was that).
    assert!(
        drift < 2f64.to_radians(),
        "the bias error drifted the heading by {:.1}°",
        drift.to_degrees()
    );
    assert!(
        rest_drift > 3.0 * drift,
        "without the wheels' bias ({:.1}°) the drift is no worse: the measure lost its teeth",
        rest_drift.to_degrees()
    );
    assert!(
        old_drift > 3.0 * drift.max(1f64.to_radians()),
        "the integral term's drift ({:.1}°) no longer shows: the measure lost its teeth",
        old_drift.to_degrees()
    );
}
