//! The measurement core against synthetic probes: first-order settling with noise, probes
//! that never settle, faults, the dwell's end, the calibration record's flags, the pressure,
//! and the window's bound.

use pipebot_config::{ProbeCalibrations, ProbesConfig};
use pipebot_measurement::{
    MAX_WINDOW_SAMPLES, MeasurementCore, MeasurementParams, NO_CALIBRATION_AGE,
};
use pipebot_msgs::{
    FixedStr, MEAS_FLAG_CAL_STALE, MEAS_FLAG_FAULTS_SEEN, MEAS_FLAG_NO_READING,
    MEAS_FLAG_NOT_CALIBRATED, MEAS_FLAG_OUT_OF_CAL_RANGE, MEAS_FLAG_SETTLED,
    MEAS_FLAG_TEMP_COMPENSATED, MEAS_FLAG_TIMED_OUT, MeasureEvent, Measurement, MeasurementState,
    MissionStatus, PROBE_FLAG_TEMP_COMPENSATED, PressureSample, ProbeReading, ProbeStatus,
    Quantity,
};

const S: u64 = 1_000_000_000;
/// The dwell's start in these tests, host ns.
const T0: u64 = 1_000 * S;
/// "Now" for the calibration ages: 2026-12-24T16:39:14Z.
const NOW_UNIX: u64 = 1_798_130_354;
const DAY: u64 = 86_400;

fn config(fitted: &[&str], pressure: bool) -> ProbesConfig {
    ProbesConfig {
        enabled: true,
        fitted: fitted.iter().map(|s| s.to_string()).collect(),
        pressure,
        // The rule as these tests count it (the default is 30 s).
        settle_window_s: 20.0,
        ..ProbesConfig::default()
    }
}

fn core(fitted: &[&str], pressure: bool) -> MeasurementCore {
    let mut c = MeasurementCore::new(MeasurementParams::from_config(&config(fitted, pressure)));
    c.on_mission(&MissionStatus {
        mission_id: 7,
        config_count: 5,
        ..MissionStatus::default()
    });
    c
}

fn event(started: u8, t_ns: u64, config_index: u32, measure: &str) -> MeasureEvent {
    let mut e = MeasureEvent {
        arc_length_m: 12.5,
        std_m: 0.02,
        dwell_s: 30.0,
        config_index,
        started,
        measure: FixedStr::new(measure),
        ..MeasureEvent::default()
    };
    e.header.stamp_ns = t_ns;
    e
}

fn reading(q: Quantity, t_ns: u64, value: f64, status: ProbeStatus, flags: u8) -> ProbeReading {
    let mut r = ProbeReading {
        value,
        quantity: q.into(),
        status: status.into(),
        flags,
        calibration_points: 3,
        ..ProbeReading::default()
    };
    r.header.stamp_ns = t_ns;
    r
}

/// A first-order probe from `from` towards `to` with time constant `tau_s`, read every 2 s
/// from the dwell's start, with a deterministic ±`noise` pattern.
fn probe(t_s: f64, from: f64, to: f64, tau_s: f64, noise: f64, k: u64) -> f64 {
    let pattern = [0.3, -0.8, 0.5, 1.0, -0.2, -0.9, 0.7, -0.4, 0.1, -0.3];
    to + (from - to) * (-t_s / tau_s).exp() + noise * pattern[(k % 10) as usize]
}

fn drain(c: &mut MeasurementCore) -> Vec<Measurement> {
    std::iter::from_fn(|| c.pop_measurement()).collect()
}

fn calibrated_record(days_ago: u64) -> ProbeCalibrations {
    let mut r = ProbeCalibrations::default();
    let at = NOW_UNIX - days_ago * DAY;
    r.record("ph", "mid", 7.0, 1, at);
    r.record("ph", "low", 4.0, 2, at);
    r.record("ph", "high", 10.0, 3, at);
    r.record("ec", "dry", 0.0, 0, at);
    r.record("ec", "low", 84.0, 1, at);
    r.record("ec", "high", 1413.0, 2, at);
    r.record("orp", "single", 225.0, 1, at);
    r
}

#[test]
fn a_settling_probe_is_settled_at_the_line_fits_end_value_and_the_stop_is_done() {
    let mut c = core(&["ph", "orp"], false);
    c.on_measure(
        &event(1, T0, 2, "water-quality"),
        &calibrated_record(3),
        NOW_UNIX,
    );
    assert_eq!(c.status(T0).state.get(), Some(MeasurementState::Measuring));
    let mut out = Vec::new();
    let mut settled_at = [None, None];
    for k in 0..100u64 {
        let t = T0 + k * 2 * S;
        let ts = (k * 2) as f64;
        // pH 7.0 → 7.4 (τ 20 s, noise 0.0005), ORP 600 → 650 mV (τ 30 s, noise 0.2).
        c.on_reading(&reading(
            Quantity::Ph,
            t,
            probe(ts, 7.0, 7.4, 20.0, 0.0005, k),
            ProbeStatus::Ok,
            PROBE_FLAG_TEMP_COMPENSATED,
        ));
        c.on_reading(&reading(
            Quantity::Orp,
            t + S / 2,
            probe(ts, 600.0, 650.0, 30.0, 0.2, k + 3),
            ProbeStatus::Ok,
            0,
        ));
        c.tick(t + S);
        for m in drain(&mut c) {
            let i = usize::from(m.quantity.get() == Some(Quantity::Orp));
            settled_at[i].get_or_insert(ts);
            out.push(m);
        }
        if !c.measuring() {
            break;
        }
    }
    assert_eq!(out.len(), 2, "{out:?}");
    let st = c.status(T0 + 500 * S);
    assert_eq!(st.state.get(), Some(MeasurementState::Done));
    assert_eq!(
        (st.settled, st.total, st.started_ns, st.config_index),
        (2, 2, T0, 2)
    );
    for m in &out {
        let q = m.quantity.get().unwrap();
        let (truth, tol) = match q {
            Quantity::Ph => (7.4, 0.002),
            _ => (650.0, 1.0),
        };
        assert!(
            m.flags & MEAS_FLAG_SETTLED != 0 && m.flags & MEAS_FLAG_TIMED_OUT == 0,
            "{m:?}"
        );
        assert!(
            (m.value - truth).abs() <= tol,
            "{q:?}: {} vs {truth}",
            m.value
        );
        // The rule held: slope and spread within the defaults.
        let k = if q == Quantity::Ph { 0 } else { 1 };
        let p = ProbesConfig::default();
        assert!(
            f64::from(m.slope_per_min).abs() <= p.settle_slope_per_min[k],
            "{m:?}"
        );
        assert!(f64::from(m.spread) <= p.settle_spread[k], "{m:?}");
        assert!(m.samples >= 6, "{m:?}");
        assert!(m.settling_s >= 20.0, "{m:?}");
        assert_eq!((m.mission_id, m.config_index, m.started_ns), (7, 2, T0));
        assert_eq!(m.config_name.as_str(), "CT3");
        assert_eq!((m.arc_length_m, m.std_m), (12.5, 0.02));
        assert_eq!(m.calibration_age_days, 3);
        assert_eq!(
            m.flags & (MEAS_FLAG_NOT_CALIBRATED | MEAS_FLAG_CAL_STALE),
            0,
            "{m:?}"
        );
        assert_eq!(m.flags & MEAS_FLAG_FAULTS_SEEN, 0);
        // pH compensated in every reading, ORP never (it has no compensation).
        assert_eq!(
            m.flags & MEAS_FLAG_TEMP_COMPENSATED != 0,
            q == Quantity::Ph,
            "{m:?}"
        );
    }
    // The slower ORP settled later than the pH.
    assert!(settled_at[1] > settled_at[0], "{settled_at:?}");
}

#[test]
fn a_probe_that_never_settles_times_out_at_the_timeout_while_the_others_settle() {
    let mut c = core(&["ph", "ec"], false);
    c.on_measure(
        &event(1, T0, 0, "water-quality"),
        &calibrated_record(1),
        NOW_UNIX,
    );
    let mut out = Vec::new();
    let mut k = 0u64;
    while c.measuring() {
        let t = T0 + k * 2 * S;
        // EC settles at once; the pH creeps 0.02 per minute for ever (a fouled probe).
        c.on_reading(&reading(
            Quantity::Conductivity,
            t,
            450.0 + if k.is_multiple_of(2) { 0.5 } else { -0.5 },
            ProbeStatus::Ok,
            0,
        ));
        c.on_reading(&reading(
            Quantity::Ph,
            t,
            7.0 + 0.02 * (k * 2) as f64 / 60.0,
            ProbeStatus::Ok,
            0,
        ));
        c.tick(t + S);
        out.extend(drain(&mut c));
        k += 1;
        assert!(k < 1000);
    }
    let timeout_s = ProbesConfig::default().settle_timeout_s;
    let st = c.status(T0 + 10_000 * S);
    assert_eq!(st.state.get(), Some(MeasurementState::Done));
    assert_eq!((st.settled, st.total), (1, 2));
    // Done at the timeout exactly, not at the next tick.
    assert!((f64::from(st.elapsed_s) - timeout_s).abs() < 1e-3, "{st:?}");
    let ph = out
        .iter()
        .find(|m| m.quantity.get() == Some(Quantity::Ph))
        .unwrap();
    assert!(
        ph.flags & MEAS_FLAG_TIMED_OUT != 0 && ph.flags & MEAS_FLAG_SETTLED == 0,
        "{ph:?}"
    );
    assert!((f64::from(ph.settling_s) - timeout_s).abs() < 1e-3);
    assert_eq!(ph.header.stamp_ns, T0 + (timeout_s * 1e9) as u64);
    // Its value is the last window's, at its end: the ramp there.
    let expect = 7.0 + 0.02 * (timeout_s - 2.0) / 60.0;
    assert!((ph.value - expect).abs() < 1e-3, "{} vs {expect}", ph.value);
    assert!((f64::from(ph.slope_per_min) - 0.02).abs() < 1e-4, "{ph:?}");
    let ec = out
        .iter()
        .find(|m| m.quantity.get() == Some(Quantity::Conductivity))
        .unwrap();
    assert!(ec.flags & MEAS_FLAG_SETTLED != 0, "{ec:?}");
    assert!(f64::from(ec.settling_s) < 30.0, "{ec:?}");
}

#[test]
fn the_dwell_ending_first_aborts_and_publishes_the_unsettled_timed_out() {
    let mut c = core(&["ph", "do"], false);
    c.on_measure(
        &event(1, T0, 1, "water-quality"),
        &calibrated_record(1),
        NOW_UNIX,
    );
    for k in 0..8u64 {
        let t = T0 + k * 2 * S;
        c.on_reading(&reading(Quantity::Ph, t, 7.4, ProbeStatus::Ok, 0));
        // DO only faults.
        c.on_reading(&reading(
            Quantity::DissolvedOxygen,
            t,
            0.0,
            ProbeStatus::Timeout,
            0,
        ));
        c.tick(t + S);
    }
    assert!(drain(&mut c).is_empty(), "no window is whole after 16 s");
    // An end for another stop changes nothing.
    c.on_measure(
        &event(0, T0 + 17 * S, 4, ""),
        &ProbeCalibrations::default(),
        NOW_UNIX,
    );
    assert!(c.measuring());
    c.on_measure(
        &event(0, T0 + 17 * S, 1, "water-quality"),
        &ProbeCalibrations::default(),
        NOW_UNIX,
    );
    let st = c.status(T0 + 20 * S);
    assert_eq!(st.state.get(), Some(MeasurementState::Aborted));
    assert!((f64::from(st.elapsed_s) - 17.0).abs() < 1e-3);
    let out = drain(&mut c);
    assert_eq!(out.len(), 2);
    for m in &out {
        assert!(
            m.flags & MEAS_FLAG_TIMED_OUT != 0 && m.flags & MEAS_FLAG_SETTLED == 0,
            "{m:?}"
        );
        assert_eq!(m.header.stamp_ns, T0 + 17 * S);
    }
    let ph = out
        .iter()
        .find(|m| m.quantity.get() == Some(Quantity::Ph))
        .unwrap();
    assert!((ph.value - 7.4).abs() < 1e-12 && ph.samples == 8, "{ph:?}");
    let d = out
        .iter()
        .find(|m| m.quantity.get() == Some(Quantity::DissolvedOxygen))
        .unwrap();
    assert!(
        d.flags & MEAS_FLAG_NO_READING != 0 && d.flags & MEAS_FLAG_FAULTS_SEEN != 0,
        "{d:?}"
    );
    assert_eq!((d.value, d.samples), (0.0, 0));
    // Readings after the end are not taken.
    let before = c.counts();
    c.on_reading(&reading(Quantity::Ph, T0 + 30 * S, 7.4, ProbeStatus::Ok, 0));
    assert_eq!(c.counts().idle, before.idle + 1);
    assert_eq!(c.counts().aborted, 1);
}

#[test]
fn readings_before_the_dwell_do_not_count_and_a_window_must_lie_inside_it() {
    let mut c = core(&["rtd"], false);
    // Readings of the water on the way in, before the stop.
    c.on_measure(
        &event(1, T0, 0, "water-quality"),
        &calibrated_record(1),
        NOW_UNIX,
    );
    c.on_reading(&reading(
        Quantity::Temperature,
        T0 - 2 * S,
        30.0,
        ProbeStatus::Ok,
        0,
    ));
    assert_eq!(c.counts().before_start, 1);
    for k in 0..=10u64 {
        c.on_reading(&reading(
            Quantity::Temperature,
            T0 + k * 2 * S,
            12.0,
            ProbeStatus::Ok,
            0,
        ));
        let out = drain(&mut c);
        if k < 10 {
            assert!(out.is_empty(), "settled at {} s: {out:?}", k * 2);
        } else {
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].value, 12.0);
            assert_eq!(out[0].samples, 11);
            assert_eq!(out[0].settling_s, 20.0);
        }
    }
}

#[test]
fn calibration_flags_follow_the_record_and_the_circuit() {
    let run = |record: &ProbeCalibrations, ph: f64, ec: f64, points: u8| {
        let mut c = core(&["ph", "ec", "rtd"], false);
        c.on_measure(&event(1, T0, 3, "water-quality"), record, NOW_UNIX);
        for k in 0..=10u64 {
            let t = T0 + k * 2 * S;
            for (q, v) in [
                (Quantity::Ph, ph),
                (Quantity::Conductivity, ec),
                (Quantity::Temperature, 12.0),
            ] {
                let mut r = reading(q, t, v, ProbeStatus::Ok, 0);
                r.calibration_points = points;
                c.on_reading(&r);
            }
        }
        let out = drain(&mut c);
        assert_eq!(out.len(), 3);
        let get = |q| *out.iter().find(|m| m.quantity.get() == Some(q)).unwrap();
        (
            get(Quantity::Ph),
            get(Quantity::Conductivity),
            get(Quantity::Temperature),
        )
    };
    // Fresh, in range.
    let (ph, ec, rtd) = run(&calibrated_record(2), 7.4, 450.0, 3);
    assert_eq!(
        ph.flags & (MEAS_FLAG_OUT_OF_CAL_RANGE | MEAS_FLAG_CAL_STALE | MEAS_FLAG_NOT_CALIBRATED),
        0
    );
    assert_eq!(ec.flags & MEAS_FLAG_OUT_OF_CAL_RANGE, 0);
    assert_eq!((ph.calibration_age_days, ec.calibration_age_days), (2, 2));
    // The RTD is not in the record: not calibrated, no age.
    assert!(rtd.flags & MEAS_FLAG_NOT_CALIBRATED != 0);
    assert_eq!(rtd.calibration_age_days, NO_CALIBRATION_AGE);
    // Outside the standards' span (pH 4 … 10, EC 0 … 1413).
    let (ph, ec, _) = run(&calibrated_record(2), 10.5, 1500.0, 3);
    assert!(ph.flags & MEAS_FLAG_OUT_OF_CAL_RANGE != 0, "{ph:?}");
    assert!(ec.flags & MEAS_FLAG_OUT_OF_CAL_RANGE != 0, "{ec:?}");
    // Stale: older than the 30 days allowed.
    let (ph, _, _) = run(&calibrated_record(45), 7.4, 450.0, 3);
    assert!(
        ph.flags & MEAS_FLAG_CAL_STALE != 0 && ph.calibration_age_days == 45,
        "{ph:?}"
    );
    // The circuit says 0 points (cleared since the record was written): not calibrated.
    let (ph, _, _) = run(&calibrated_record(2), 7.4, 450.0, 0);
    assert!(ph.flags & MEAS_FLAG_NOT_CALIBRATED != 0, "{ph:?}");
    // No record at all.
    let (ph, ec, _) = run(&ProbeCalibrations::default(), 7.4, 450.0, 255);
    assert!(ph.flags & MEAS_FLAG_NOT_CALIBRATED != 0 && ec.flags & MEAS_FLAG_NOT_CALIBRATED != 0);
    assert_eq!(ph.flags & MEAS_FLAG_OUT_OF_CAL_RANGE, 0);
}

#[test]
fn temperature_compensation_is_flagged_only_when_every_reading_of_the_window_had_it() {
    let mut c = core(&["ph"], false);
    c.on_measure(
        &event(1, T0, 0, "water-quality"),
        &calibrated_record(1),
        NOW_UNIX,
    );
    for k in 0..=10u64 {
        let flags = if k == 6 {
            0
        } else {
            PROBE_FLAG_TEMP_COMPENSATED
        };
        c.on_reading(&reading(
            Quantity::Ph,
            T0 + k * 2 * S,
            7.4,
            ProbeStatus::Ok,
            flags,
        ));
    }
    let m = c.pop_measurement().unwrap();
    assert!(m.flags & MEAS_FLAG_SETTLED != 0);
    assert_eq!(m.flags & MEAS_FLAG_TEMP_COMPENSATED, 0, "{m:?}");
}

#[test]
fn faults_among_valid_readings_are_flagged_and_do_not_count_as_samples() {
    let mut c = core(&["orp"], false);
    c.on_measure(
        &event(1, T0, 0, "water-quality"),
        &calibrated_record(1),
        NOW_UNIX,
    );
    for k in 0..=12u64 {
        let status = if k % 4 == 1 {
            ProbeStatus::Garbage
        } else {
            ProbeStatus::Ok
        };
        c.on_reading(&reading(Quantity::Orp, T0 + k * 2 * S, 650.0, status, 0));
    }
    let m = c.pop_measurement().unwrap();
    assert!(
        m.flags & MEAS_FLAG_SETTLED != 0 && m.flags & MEAS_FLAG_FAULTS_SEEN != 0,
        "{m:?}"
    );
    // The window 4 … 24 s holds 11 readings, 3 of them faults (at 10, 18 s… and 2 s before).
    assert!(m.samples >= 6 && m.samples < 11, "{m:?}");
}

fn pressure(t_ns: u64, kpa: f64, index: u16) -> PressureSample {
    let mut p = PressureSample {
        pressure_kpa: kpa,
        status: ProbeStatus::Ok.into(),
        index,
        ..PressureSample::default()
    };
    p.header.stamp_ns = t_ns;
    p
}

#[test]
fn the_pressure_is_the_windows_mean_once_a_whole_window_is_in() {
    let mut c = core(&[], true);
    c.on_measure(
        &event(1, T0, 0, "water-quality"),
        &ProbeCalibrations::default(),
        NOW_UNIX,
    );
    let mut out = Vec::new();
    for k in 0..300u64 {
        // 10 Hz, 300 kPa with ±1.22 kPa (one ADC count) alternating.
        let v = 300.0 + if k.is_multiple_of(2) { 1.22 } else { -1.22 };
        c.on_pressure(&pressure(T0 + k * S / 10, v, k as u16));
        out.extend(drain(&mut c));
    }
    assert_eq!(out.len(), 1);
    let m = out[0];
    assert_eq!(m.quantity.get(), Some(Quantity::Pressure));
    assert!(m.flags & MEAS_FLAG_SETTLED != 0);
    assert!((m.value - 300.0).abs() < 0.01, "{m:?}");
    assert!((f64::from(m.spread) - 1.22).abs() < 0.02, "{m:?}");
    assert_eq!(m.samples, 201);
    assert_eq!(m.settling_s, 20.0);
    assert_eq!(m.calibration_age_days, NO_CALIBRATION_AGE);
    assert_eq!(
        m.flags & (MEAS_FLAG_NOT_CALIBRATED | MEAS_FLAG_TEMP_COMPENSATED),
        0
    );
}

#[test]
fn the_window_is_bounded_and_what_it_pushes_out_is_counted() {
    // A 120 s window of 10 Hz pressure would hold 1200 samples; the buffer keeps 512.
    let mut cfg = config(&[], true);
    cfg.settle_window_s = 120.0;
    let mut c = MeasurementCore::new(MeasurementParams::from_config(&cfg));
    c.on_measure(
        &event(1, T0, 0, "water-quality"),
        &ProbeCalibrations::default(),
        NOW_UNIX,
    );
    let n = 1300u64;
    for k in 0..n {
        c.on_pressure(&pressure(T0 + k * S / 10, 300.0, k as u16));
    }
    let m = c
        .pop_measurement()
        .expect("decided once the window was whole");
    assert_eq!(usize::from(m.samples), MAX_WINDOW_SAMPLES);
    let counts = c.counts();
    assert!(counts.evicted > 0, "{counts:?}");
    // Every sample is accounted for: taken into the window, or after the stop was done.
    assert_eq!(counts.taken + counts.idle, n, "{counts:?}");
    assert_eq!(
        counts.taken, 1201,
        "whole once 120 s of samples were in: {counts:?}"
    );
}

#[test]
fn a_stop_without_a_measurement_or_with_probes_off_measures_nothing() {
    let mut c = core(&["ph"], false);
    c.on_measure(
        &event(1, T0, 0, ""),
        &ProbeCalibrations::default(),
        NOW_UNIX,
    );
    assert!(!c.measuring());
    assert_eq!(c.status(T0).state.get(), Some(MeasurementState::Idle));
    let mut cfg = config(&["ph"], false);
    cfg.enabled = false;
    let mut c = MeasurementCore::new(MeasurementParams::from_config(&cfg));
    c.on_measure(
        &event(1, T0, 0, "water-quality"),
        &ProbeCalibrations::default(),
        NOW_UNIX,
    );
    assert!(!c.measuring());
}

#[test]
fn a_new_dwell_without_the_last_ones_end_aborts_the_last() {
    let mut c = core(&["ph"], false);
    c.on_measure(
        &event(1, T0, 0, "water-quality"),
        &calibrated_record(1),
        NOW_UNIX,
    );
    c.on_reading(&reading(Quantity::Ph, T0 + S, 7.4, ProbeStatus::Ok, 0));
    c.on_measure(
        &event(1, T0 + 60 * S, 1, "water-quality"),
        &calibrated_record(1),
        NOW_UNIX,
    );
    let m = c.pop_measurement().unwrap();
    assert_eq!(m.config_index, 0);
    assert!(m.flags & MEAS_FLAG_TIMED_OUT != 0);
    assert_eq!(c.counts().aborted, 1);
    let st = c.status(T0 + 61 * S);
    assert_eq!(
        (st.state.get(), st.config_index, st.started_ns),
        (Some(MeasurementState::Measuring), 1, T0 + 60 * S)
    );
}
