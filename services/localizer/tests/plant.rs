//! The filter against the simulator's physical plant on the default network (five
//! configurations, an end cap, 13.4 m), whose true network differs from the map
//! ([`MapPerturbation`](pipebot_plant::MapPerturbation): each straight off by N(0, 3 %),
//! clipped at 9 %), with the HC-SR04's noise and dropouts: (a) an insertion start is honest
//! over 20 seeds (and with every straight off by up to ±5 %), (b) a global start converges
//! before the first configuration, (c) a kidnap is detected and recovered, (d) the same seed
//! and inputs give the same estimates. Figures are printed (`--nocapture`).
#![allow(missing_docs)]

mod common;

use common::{
    Feed, Honesty, Record, Setup, default_route, par_seeds, run, run_setup, seen_stop_points,
    seen_walls, worst_std_before, worst_std_near,
};
use pipebot_config::{LocalizerConfig, LocalizerInit};
use pipebot_msgs::LocalizerState;

/// Honesty of the insertion start over `seeds` with straights off by up to `map_error`
/// (`None`: the realistic 3 %, clipped at 9 %); returns the merged figures and the worst σ at
/// the stop points in front of the walls the sonar sees.
fn insertion(seeds: std::ops::Range<u64>, map_error: Option<f64>) -> (Honesty, f64, f64) {
    let cfg = LocalizerConfig::default();
    let stops = seen_stop_points(&default_route());
    let walls = seen_walls(&default_route());
    let runs = par_seeds(seeds, |seed| {
        let (recs, f) = run_setup(&Setup {
            map_error,
            ..Setup::new(seed, &cfg)
        });
        assert_eq!(
            f.stats().lost_events,
            0,
            "seed {seed}: a false kidnap alarm"
        );
        assert!(
            recs.last().is_some_and(|r| r.truth_m > 13.3),
            "seed {seed}: did not reach B"
        );
        let h = Honesty::of(&recs);
        // Near the walls the sonar sees: the last half metre before a bend or the cap.
        let near = worst_std_before(&recs, &walls, 0.5);
        println!(
            "seed {seed:2}: {:.2} % inside 3σ, echo updates outside {}/{}, worst |err|/σ {:.2}, \
             worst |err| {:.1} cm, rms err/σ {:.2}, σ at stops ≤ {:.2} cm, σ in the last 0.5 m \
             before a wall ≤ {:.2} cm",
            100.0 * h.coverage(),
            h.echoes_outside,
            h.echoes,
            h.worst_ratio,
            100.0 * h.worst_error_m,
            h.rms_ratio,
            100.0 * worst_std_near(&recs, &stops),
            100.0 * near
        );
        (h, worst_std_near(&recs, &stops), near)
    });
    let all = Honesty::merge(&runs.iter().map(|r| r.0).collect::<Vec<_>>());
    let stop = runs.iter().map(|r| r.1).fold(0.0, f64::max);
    let near = runs.iter().map(|r| r.2).fold(0.0, f64::max);
    println!(
        "ALL: {} estimates, {:.3} % inside 3σ, echo updates outside 3σ {}/{}, worst |err|/σ \
         {:.2}, worst |err| {:.1} cm, rms err/σ {:.2}, worst σ at the stops {:.2} cm, near walls \
         {:.2} cm",
        all.count,
        100.0 * all.coverage(),
        all.echoes_outside,
        all.echoes,
        all.worst_ratio,
        100.0 * all.worst_error_m,
        all.rms_ratio,
        100.0 * stop,
        100.0 * near
    );
    (all, stop, near)
}

fn assert_honest(all: &Honesty, stop: f64, near: f64) {
    assert!(all.coverage() >= 0.99, "{all:?}");
    assert_eq!(all.echoes_outside, 0, "{all:?}");
    assert!(stop < 0.02, "σ at the stops {stop}");
    assert!(near < 0.02, "σ near walls {near}");
}

#[test]
fn a_insertion_start_is_honest_over_20_seeds() {
    let (all, stop, near) = insertion(0..20, None);
    assert_honest(&all, stop, near);
}

#[test]
fn a_insertion_start_is_honest_with_straights_off_by_up_to_5_percent() {
    let (all, stop, near) = insertion(100..120, Some(0.05));
    assert_honest(&all, stop, near);
}

/// `cargo test --release -p pipebot-localizer --test plant -- --ignored --nocapture`.
#[test]
#[ignore = "long: 200 runs; run in release"]
fn a_insertion_start_is_honest_over_100_more_seeds_each() {
    let (all, stop, near) = insertion(1000..1100, None);
    assert_honest(&all, stop, near);
    let (all, stop, near) = insertion(2000..2100, Some(0.05));
    assert_honest(&all, stop, near);
}

#[test]
fn b_global_start_converges_before_the_first_configuration() {
    let ct1 = default_route().configuration(0).unwrap().start_m();
    let runs = par_seeds(0..10, |seed| {
        let cfg = LocalizerConfig {
            init: LocalizerInit::Global,
            seed: 100 + seed,
            ..LocalizerConfig::default()
        };
        let (recs, _) = run(seed, &cfg, Feed::All);
        let first = recs.first().unwrap();
        assert_eq!(first.est.state.get(), Some(LocalizerState::Converging));
        assert!(
            first.est.std_m > 0.3,
            "spread over the first straight: {first:?}"
        );
        let conv = recs
            .iter()
            .position(|r| r.est.state.get() == Some(LocalizerState::Tracking))
            .expect("converged");
        let at = recs[conv];
        assert!(at.est.std_m < 0.05 && at.est.converged == 1, "{at:?}");
        assert!(
            at.truth_m < ct1,
            "seed {seed}: converged only at {}",
            at.truth_m
        );
        let after = Honesty::of(&recs[conv..]);
        println!(
            "seed {seed}: converged (σ {:.1} cm) after {:.2} m, {:.2} m before CT1; after: \
             {:.2} % inside 3σ, echo updates outside {}, worst |err|/σ {:.2}",
            100.0 * at.est.std_m,
            at.truth_m,
            ct1 - at.truth_m,
            100.0 * after.coverage(),
            after.echoes_outside,
            after.worst_ratio
        );
        assert!(after.coverage() >= 0.99, "seed {seed}: {after:?}");
        (at.truth_m, after)
    });
    let worst = runs.iter().map(|r| r.0).fold(0.0, f64::max);
    let all = Honesty::merge(&runs.iter().map(|r| r.1).collect::<Vec<_>>());
    println!(
        "ALL: converged within {worst:.2} m of A (CT1 at {ct1:.2} m); after: {:.3} % inside 3σ, \
         worst |err|/σ {:.2}",
        100.0 * all.coverage(),
        all.worst_ratio
    );
}

#[test]
fn c_a_kidnap_is_detected_and_recovered() {
    // Nothing reaches the filter while the robot crosses straight 2 (2.9 … 4.9 m on the map;
    // the MCU restarted its counts): it wakes up believing 2.9 m, the robot is at 4.9 m.
    let (from, to) = (2.9, 4.9);
    let runs = par_seeds(0..10, |seed| {
        let (recs, f) = run(
            seed,
            &LocalizerConfig::default(),
            Feed::Omit {
                from_m: from,
                to_m: to,
            },
        );
        let lost = recs
            .iter()
            .position(|r| r.est.state.get() == Some(LocalizerState::Lost))
            .expect("detected");
        assert!(recs[lost].truth_m >= to, "a false alarm before the jump");
        let updates = recs[..=lost]
            .iter()
            .filter(|r| r.range && r.truth_m >= to)
            .count();
        let back = lost
            + recs[lost..]
                .iter()
                .position(|r| r.est.state.get() == Some(LocalizerState::Tracking))
                .expect("recovered");
        let (l, b) = (recs[lost], recs[back]);
        assert!(
            b.ratio() <= 3.0,
            "seed {seed}: recovered off the mark: {b:?}"
        );
        let after = Honesty::of(&recs[back..]);
        println!(
            "seed {seed}: lost after {updates} range updates ({:.2} s after the jump); tracking \
             again {:.2} s ({:.2} m) later, error {:+.1} cm, σ {:.1} cm; after: {:.2} % inside \
             3σ, worst |err|/σ {:.2}, {} lost events",
            l.t - recs.iter().find(|r| r.truth_m >= to).unwrap().t,
            b.t - l.t,
            b.truth_m - l.truth_m,
            100.0 * b.error(),
            100.0 * b.est.std_m,
            100.0 * after.coverage(),
            after.worst_ratio,
            f.stats().lost_events
        );
        assert!(
            updates <= 8,
            "seed {seed}: detected only after {updates} updates"
        );
        assert!(b.truth_m - l.truth_m < 2.0, "seed {seed}: slow recovery");
        assert!(after.coverage() >= 0.99, "seed {seed}: {after:?}");
        assert_eq!(after.echoes_outside, 0, "seed {seed}: {after:?}");
        (updates, b.t - l.t)
    });
    let worst = runs.iter().map(|r| r.0).max().unwrap();
    let slowest = runs.iter().map(|r| r.1).fold(0.0, f64::max);
    println!("ALL: lost within {worst} range updates, tracking again within {slowest:.2} s");
}

#[test]
fn d_same_seed_and_inputs_give_identical_estimates() {
    let cfg = LocalizerConfig::default();
    let key = |recs: &[Record]| {
        recs.iter()
            .map(|r| {
                let e = &r.est;
                (
                    e.arc_length_m.to_bits(),
                    e.std_m.to_bits(),
                    e.likelihood.to_bits(),
                    e.ess_fraction.to_bits(),
                    e.state.0,
                )
            })
            .collect::<Vec<_>>()
    };
    let (a, fa) = run(7, &cfg, Feed::All);
    let (b, fb) = run(7, &cfg, Feed::All);
    assert_eq!(key(&a), key(&b));
    assert_eq!(fa.stats(), fb.stats());
    let other = LocalizerConfig { seed: 2, ..cfg };
    let (c, _) = run(7, &other, Feed::All);
    assert_ne!(key(&a), key(&c));
}
