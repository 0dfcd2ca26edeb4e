//! The navigator waiting for the measurement at a stop (deploy/routes/default.toml: CT2 and
//! CT4 name `water-quality`, dwells 3 s and 5 s), driven by statuses as the measurement
//! service publishes them.
#![allow(missing_docs)]

mod common;

use common::{DT_S, World, default_route, state_of};
use pipebot_config::{MissionConfig, RobotConfig};
use pipebot_msgs::{MeasurementState, MeasurementStatus, MissionState};
use pipebot_navigator::{NavOutput, Navigator};

const S: u64 = 1_000_000_000;

fn navigator(wait: bool, max_dwell_s: f64) -> Navigator {
    let cfg = MissionConfig {
        max_dwell_s,
        ..MissionConfig::default()
    };
    let mut nav = Navigator::new(&cfg, &RobotConfig::default());
    nav.set_wait_for_measurement(wait, 60.0);
    nav
}

fn status(
    started_ns: u64,
    config_index: u32,
    state: MeasurementState,
    settled: u8,
) -> MeasurementStatus {
    MeasurementStatus {
        started_ns,
        config_index,
        settled,
        total: 6,
        state: state.into(),
        ..MeasurementStatus::default()
    }
}

/// One stop's dwell.
struct Dwell {
    /// Its `MeasureEvent` stamp at the start, ns.
    start_ns: u64,
    /// How long it lasted (start to end event), s.
    dwelt_s: f64,
    /// The status details seen during it.
    details: Vec<String>,
}

/// Runs the mission to its end; `service(config_index, dwell start ns, now ns)` answers with
/// the statuses the measurement service would publish at that step.
fn run(
    nav: &mut Navigator,
    mut service: impl FnMut(u32, u64, u64) -> Vec<MeasurementStatus>,
) -> Vec<(u32, Dwell)> {
    nav.start(default_route(), 1_000_000_000).unwrap();
    let mut world = World::default();
    let mut dwells: Vec<(u32, Dwell)> = Vec::new();
    let mut open: Option<(u32, u64)> = None;
    let limit = (2000.0 / DT_S) as usize;
    for _ in 0..limit {
        let out: NavOutput = world.step(nav);
        if let Some(m) = out.measure {
            if m.started == 1 {
                open = Some((m.config_index, m.header.stamp_ns));
                dwells.push((
                    m.config_index,
                    Dwell {
                        start_ns: m.header.stamp_ns,
                        dwelt_s: f64::NAN,
                        details: Vec::new(),
                    },
                ));
            } else if let Some((k, t0)) = open.take() {
                assert_eq!(k, m.config_index);
                dwells.last_mut().unwrap().1.dwelt_s = (m.header.stamp_ns - t0) as f64 * 1e-9;
            }
        }
        if let Some((k, t0)) = open {
            let d = &mut dwells.last_mut().unwrap().1;
            let detail = out.status.detail.as_str().to_owned();
            if d.details.last() != Some(&detail) {
                d.details.push(detail);
            }
            for st in service(k, t0, world.t_ns) {
                nav.on_measurement_status(&st);
            }
        }
        if state_of(&out) == MissionState::Completed {
            return dwells;
        }
    }
    panic!("the mission did not complete: {:?}", nav.status());
}

fn of(dwells: &[(u32, Dwell)], k: u32) -> &Dwell {
    &dwells.iter().find(|(i, _)| *i == k).unwrap().1
}

#[test]
fn a_dwell_with_a_measurement_waits_past_dwell_s_until_done() {
    let mut nav = navigator(true, 0.0);
    // Measuring at once, 3 of 6 settled after 5 s, Done 12 s after the dwell's start.
    let dwells = run(&mut nav, |_, t0, now| {
        let dt = now - t0;
        let st = if dt >= 12 * S {
            status(t0, 1, MeasurementState::Done, 6)
        } else {
            status(
                t0,
                1,
                MeasurementState::Measuring,
                if dt >= 5 * S { 3 } else { 1 },
            )
        };
        vec![st]
    });
    let ct2 = of(&dwells, 1);
    assert!(
        ct2.dwelt_s >= 12.0 && ct2.dwelt_s < 12.0 + 2.0 * DT_S,
        "{}",
        ct2.dwelt_s
    );
    assert!(
        ct2.details
            .iter()
            .any(|d| d == "measuring at CT2: 3/6 settled"),
        "{:?}",
        ct2.details
    );
    // Stops without a measurement keep the map's dwell (CT1 2 s); CT4's status is for
    // another index and never ends it, so it runs to the 60 s wait limit.
    let ct1 = of(&dwells, 0);
    assert!(
        ct1.dwelt_s >= 2.0 && ct1.dwelt_s < 2.0 + 2.0 * DT_S,
        "{}",
        ct1.dwelt_s
    );
    let ct4 = of(&dwells, 3);
    assert!(
        ct4.dwelt_s >= 60.0 && ct4.dwelt_s < 60.0 + 2.0 * DT_S,
        "{}",
        ct4.dwelt_s
    );
    let w = nav.measurement_waits();
    assert_eq!((w.done, w.aborted, w.capped), (1, 0, 1));
}

#[test]
fn without_done_a_dwell_ends_at_the_cap_and_never_before_dwell_s() {
    // max_dwell_s 20 caps the wait; a Done that comes before the map's dwell (CT4's 5 s)
    // does not shorten it.
    let mut nav = navigator(true, 20.0);
    let dwells = run(&mut nav, |k, t0, now| match k {
        1 => vec![status(t0, 1, MeasurementState::Measuring, 2)],
        3 if now - t0 >= S => vec![status(t0, 3, MeasurementState::Done, 6)],
        _ => vec![],
    });
    let ct2 = of(&dwells, 1);
    assert!(
        ct2.dwelt_s >= 20.0 && ct2.dwelt_s < 20.0 + 2.0 * DT_S,
        "{}",
        ct2.dwelt_s
    );
    let ct4 = of(&dwells, 3);
    assert!(
        ct4.dwelt_s >= 5.0 && ct4.dwelt_s < 5.0 + 2.0 * DT_S,
        "{}",
        ct4.dwelt_s
    );
    // An Aborted also ends the wait.
    let mut nav = navigator(true, 20.0);
    let dwells = run(&mut nav, |k, t0, now| {
        if now - t0 >= 8 * S {
            vec![status(t0, k, MeasurementState::Aborted, 2)]
        } else {
            vec![]
        }
    });
    for k in [1, 3] {
        let d = of(&dwells, k);
        assert!(
            d.dwelt_s >= 8.0 && d.dwelt_s < 8.0 + 2.0 * DT_S,
            "CT{}: {}",
            k + 1,
            d.dwelt_s
        );
    }
    let w = nav.measurement_waits();
    assert_eq!((w.done, w.aborted, w.capped), (0, 2, 0));
}

#[test]
fn a_status_for_another_stop_or_an_older_dwell_does_not_end_it() {
    let mut nav = navigator(true, 0.0);
    let dwells = run(&mut nav, |k, t0, now| {
        let dt = now - t0;
        let mut v = vec![
            // Another stop's Done, this dwell's stamp.
            status(t0, k + 1, MeasurementState::Done, 6),
            // This stop's Done of an older dwell (a stamp before this one's).
            status(t0 - S / 2, k, MeasurementState::Done, 6),
            // One of a later dwell that is not this one.
            status(t0 + S, k, MeasurementState::Done, 6),
        ];
        if dt >= 25 * S {
            v.push(status(t0, k, MeasurementState::Done, 6));
        }
        v
    });
    for k in [1, 3] {
        let d = of(&dwells, k);
        assert!(
            d.dwelt_s >= 25.0 && d.dwelt_s < 25.0 + 2.0 * DT_S,
            "CT{}: {}",
            k + 1,
            d.dwelt_s
        );
        assert!(d.start_ns > 0);
    }
}

#[test]
fn waiting_off_keeps_the_maps_dwell_whatever_the_measurement_says() {
    for statuses in [false, true] {
        let mut nav = navigator(false, 0.0);
        let dwells = run(&mut nav, |k, t0, now| {
            if statuses && now - t0 >= S {
                vec![status(t0, k, MeasurementState::Measuring, 1)]
            } else {
                vec![]
            }
        });
        let expected = [2.0, 3.0, 2.0, 5.0, 3.0, 2.0];
        assert_eq!(dwells.len(), 6);
        for (k, d) in &dwells {
            let want = expected[*k as usize];
            assert!(
                d.dwelt_s >= want && d.dwelt_s < want + 2.0 * DT_S,
                "CT{}: {}",
                k + 1,
                d.dwelt_s
            );
            assert!(
                !d.details.iter().any(|s| s.starts_with("measuring")),
                "{:?}",
                d.details
            );
        }
        assert_eq!(nav.measurement_waits(), Default::default());
    }
}
