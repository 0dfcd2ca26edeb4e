//! A simulated mission that measures at every stop: the EZO circuits emulated in water that
//! varies along the robot's true arc length (a plume of high conductivity and low ORP around
//! CT2), the real EZO driver and the transducer conversion, the measurement core fed with
//! their readings, and the navigator waiting on its status — all in lockstep with the
//! physical plant. One probe (DO) is fouled for the whole mission.
//!
//! Judged on the simulator's truth: every settled value within the probe's accuracy of the
//! water at the robot's true position when the value was published (the robot is still: it
//! is the water at the measurement's end); the plume found at CT2 and only there; the fouled
//! probe timed out and never settled at every stop while the others settled; every dwell at
//! least the map's dwell_s and at most the cap; the mission reaches B.

use pipebot_config::Config;
use pipebot_lockstep::{MeasurementRecord, MissionOptions, MissionSim, ProbeOptions};
use pipebot_msgs::{
    MEAS_FLAG_CAL_STALE, MEAS_FLAG_NOT_CALIBRATED, MEAS_FLAG_OUT_OF_CAL_RANGE, MEAS_FLAG_SETTLED,
    MEAS_FLAG_TEMP_COMPENSATED, MEAS_FLAG_TIMED_OUT, Quantity,
};
use pipebot_plant::{MapPerturbation, sim_params};
use pipebot_route::RouteMap;
use pipebot_sim_ezo::Circuit;
use pipebot_vmcu::{Plume, WaterProfile};

/// The default network (five configurations 1.5–2 m apart and B), every stop asking for the
/// water quality with a 30 s dwell (the measurement then takes as long as its probes need).
fn route() -> RouteMap {
    let text: String = include_str!("../../../deploy/routes/default.toml")
        .lines()
        .filter(|l| !l.starts_with("measure"))
        .map(|l| {
            if l.starts_with("dwell_s") {
                "measure = \"water-quality\"\ndwell_s = 30\n".to_owned()
            } else {
                format!("{l}\n")
            }
        })
        .collect();
    RouteMap::from_toml_str(&text, "deploy/routes/default.toml, measuring").expect("it parses")
}

/// The cap on every dwell, s.
const MAX_DWELL_S: f64 = 300.0;
/// The plume's water (the loss-of-residual plume of the virtual MCU).
const PLUME_EC: f64 = 1500.0;
const PLUME_ORP: f64 = 250.0;

/// The datasheet accuracy of a quantity at `truth` (docs/probes.md); the pressure: one ADC
/// count of the 1 MPa transducer (1.22 kPa) — the transducer's own accuracy is not modelled.
fn accuracy(q: Quantity, truth: f64) -> f64 {
    match q {
        Quantity::Ph => 0.002,
        Quantity::Orp => 1.0,
        Quantity::Conductivity => 0.02 * truth,
        Quantity::DissolvedOxygen => 0.05,
        Quantity::Temperature => 0.10 + 0.0017 * truth.abs(),
        Quantity::Pressure => 1000.0 / 819.2 + 1e-6,
    }
}

fn truth(r: &MeasurementRecord, q: Quantity) -> f64 {
    match q {
        Quantity::Ph => r.water.ph,
        Quantity::Orp => r.water.orp_mv,
        Quantity::Conductivity => r.water.ec_us_cm,
        Quantity::DissolvedOxygen => r.water.do_mg_l,
        Quantity::Temperature => r.water.temp_c,
        Quantity::Pressure => r.line_kpa,
    }
}

fn label(k: u32) -> String {
    if k == 5 {
        "B".to_owned()
    } else {
        format!("CT{}", k + 1)
    }
}

/// World 0 by default. Over worlds 0–6 (`PIPEBOT_SIM_SEED=<n>`, 2026-12-24) five pass; world
/// 1 measures the plume stop 6.0 cm from its truth with σ 4.4 cm (the bound is one σ,
/// which an honest estimate misses one time in three), and world 4 loses its localizer after
/// the fifth four-minute dwell (the long-dwell robustness of issue 19; before the slow gyro
/// bias and the once-a-second still echoes every world failed by the second stop).
#[test]
fn a_mission_measures_at_every_stop_finds_the_plume_and_flags_the_fouled_probe() {
    let wall = std::time::Instant::now();
    // `PIPEBOT_SIM_SEED=<n>` runs world, localizer and probe noise seed n instead.
    let seed: u64 = std::env::var("PIPEBOT_SIM_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let mut config = Config::default();
    config.sim.seed = seed;
    config.localizer.seed = seed;
    config.mission.max_dwell_s = MAX_DWELL_S;
    config.probes.enabled = true;
    config.probes.settle_timeout_s = 240.0;
    let mut params = sim_params(&config, route());
    params.perturbation = Some(MapPerturbation {
        length_sigma_fraction: 0.025,
        max_sigmas: 2.0,
        ..MapPerturbation::new(seed)
    });
    let sim = MissionSim::new(&config, params);
    // The plume in the true network: from just past CT1 to half a metre past the tee CT2
    // (CT3's stop is 1.8 m further on).
    let starts = sim.cl.plant().true_configuration_starts_m();
    let ct1_end = starts[0]
        + sim
            .cl
            .plant()
            .true_route()
            .configurations()
            .next()
            .unwrap()
            .segment
            .length_m();
    let ct2_start = starts[1];
    let ct2_len = sim
        .cl
        .plant()
        .true_route()
        .configurations()
        .nth(1)
        .unwrap()
        .segment
        .length_m();
    let plume = Plume {
        start_m: ct1_end + 0.3,
        end_m: ct2_start + ct2_len + 0.5,
        ramp_m: 0.3,
        ec_us_cm: PLUME_EC,
        orp_mv: PLUME_ORP,
        ph: None,
        do_mg_l: None,
    };
    let water = WaterProfile {
        plumes: vec![plume],
        ..WaterProfile::default()
    };
    let base = water.base;
    let mut sim = sim.with_probes(&ProbeOptions {
        water,
        fouled: vec![Circuit::Do],
        seed,
        ..ProbeOptions::default()
    });
    let summary = sim.run(
        &MissionOptions {
            max_s: 2000.0,
            ..MissionOptions::default()
        },
        |_| {},
    );
    let sim_s = summary.duration_s;
    for d in &sim.dwells {
        eprintln!("{}: dwelt {:.1} s", label(d.config_index), d.dwelt_s);
    }
    for r in &sim.measurements {
        let m = &r.measurement;
        let q = m.quantity.get().unwrap();
        eprintln!(
            "{} {:<8} {:>10.3} {:<5} truth {:>10.3} settled after {:>6.1} s, n {:>3}, slope {:+.4}/min, spread {:.4}, flags {:#06x}",
            label(m.config_index),
            q.key(),
            m.value,
            q.unit(),
            truth(r, q),
            m.settling_s,
            m.samples,
            m.slope_per_min,
            m.spread,
            m.flags
        );
    }
    assert!(summary.reached_b, "{}", summary.final_state);

    // Every stop dwelt at least the map's 30 s and at most the cap; each ended on the
    // measurement's Done (the fouled DO times out at 240 s), not on the cap.
    assert_eq!(sim.dwells.len(), 6, "{:?}", sim.dwells);
    for d in &sim.dwells {
        assert!(d.measure);
        assert!(
            d.dwelt_s >= d.dwell_s && d.dwelt_s <= MAX_DWELL_S + 0.05,
            "{}: dwelt {:.2} s (map {} s, cap {MAX_DWELL_S} s)",
            label(d.config_index),
            d.dwelt_s,
            d.dwell_s
        );
    }
    let waits = sim.nav.measurement_waits();
    assert_eq!(
        (waits.done, waits.aborted, waits.capped),
        (6, 0, 0),
        "{waits:?}"
    );

    // Six quantities at each of the six stops.
    let ms = &sim.measurements;
    assert_eq!(ms.len(), 36, "{ms:?}");
    let mut worst = [0.0f64; 6];
    for r in ms {
        let m = &r.measurement;
        let q = m.quantity.get().unwrap();
        let name = format!("{} {}", label(m.config_index), q.key());
        assert_eq!(m.mission_id, 1, "{name}");
        assert_eq!(m.config_name.as_str(), label(m.config_index), "{name}");
        if q == Quantity::DissolvedOxygen {
            // The fouled probe: timed out at the timeout, never settled.
            assert!(
                m.flags & MEAS_FLAG_TIMED_OUT != 0 && m.flags & MEAS_FLAG_SETTLED == 0,
                "{name}: {m:?}"
            );
            assert!(
                (f64::from(m.settling_s) - 240.0).abs() < 0.05,
                "{name}: {m:?}"
            );
            continue;
        }
        assert!(
            m.flags & MEAS_FLAG_SETTLED != 0 && m.flags & MEAS_FLAG_TIMED_OUT == 0,
            "{name}: not settled: {m:?}"
        );
        let t = truth(r, q);
        let err = m.value - t;
        let acc = accuracy(q, t);
        worst[q as usize] = worst[q as usize].max(err.abs() / acc);
        assert!(
            err.abs() <= acc,
            "{name}: {} {} against the truth {t} (±{acc}) after {:.1} s",
            m.value,
            q.unit(),
            m.settling_s
        );
        if q != Quantity::Pressure {
            assert_eq!(m.calibration_age_days, 2, "{name}");
            assert_eq!(
                m.flags & (MEAS_FLAG_NOT_CALIBRATED | MEAS_FLAG_CAL_STALE),
                0,
                "{name}"
            );
        }
        if matches!(q, Quantity::Ph | Quantity::Conductivity) {
            assert!(m.flags & MEAS_FLAG_TEMP_COMPENSATED != 0, "{name}: {m:?}");
        }
    }

    // The plume at CT2 and only there: its EC and ORP there, the base water's elsewhere; EC
    // 1500 µS/cm lies above the 1413 µS/cm standard, and only there is it out of range.
    let at = |k: u32, q: Quantity| {
        ms.iter()
            .find(|r| r.measurement.config_index == k && r.measurement.quantity.get() == Some(q))
            .unwrap()
    };
    for k in 0..6 {
        let (ec, orp) = (at(k, Quantity::Conductivity), at(k, Quantity::Orp));
        let (want_ec, want_orp) = if k == 1 {
            (PLUME_EC, PLUME_ORP)
        } else {
            (base.ec_us_cm, base.orp_mv)
        };
        assert!(
            (ec.measurement.value - want_ec).abs() <= 0.02 * want_ec
                && (orp.measurement.value - want_orp).abs() <= 1.0,
            "{}: EC {:.1} µS/cm, ORP {:.1} mV; expected {want_ec}, {want_orp}",
            label(k),
            ec.measurement.value,
            orp.measurement.value
        );
        assert_eq!(
            ec.measurement.flags & MEAS_FLAG_OUT_OF_CAL_RANGE != 0,
            k == 1,
            "{}: {:?}",
            label(k),
            ec.measurement
        );
    }
    // Where the plume was found: the stop's estimated arc length within its σ of the truth.
    let p = at(1, Quantity::Conductivity);
    let off = p.measurement.arc_length_m - p.true_map_m;
    eprintln!(
        "plume stop CT2 at {:.3} m (σ {:.3} m), truth {:.3} m: {:+.1} mm = {:.2} σ",
        p.measurement.arc_length_m,
        p.measurement.std_m,
        p.true_map_m,
        off * 1e3,
        off.abs() / p.measurement.std_m
    );
    assert!(
        off.abs() <= p.measurement.std_m,
        "{off} m off, σ {}",
        p.measurement.std_m
    );

    let counts = sim.measurement().unwrap().counts();
    eprintln!(
        "worst error / accuracy: pH {:.2}, ORP {:.2}, EC {:.2}, T {:.2}, p {:.2}; \
         {counts:?}; {sim_s:.0} s simulated in {:.1} s wall",
        worst[0],
        worst[1],
        worst[2],
        worst[4],
        worst[5],
        wall.elapsed().as_secs_f64()
    );
}
