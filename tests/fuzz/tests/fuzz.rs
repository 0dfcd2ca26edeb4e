//! The CI fuzz run: 10⁵ mutated inputs per parser (3·10⁴ for the calibration file and 5·10⁴
//! for the EPANET import, see `ci_inputs`;
//! `PIPEBOT_FUZZ_INPUTS` sets every count), with 0 panics, 0 inputs over 1 s, 0 allocations
//! over the parser's bound and 0 broken invariants; the corpus must grow (the guidance finds
//! behaviour the seeds do not show).

use pipebot_fuzz::engine::{Settings, run};
use pipebot_fuzz::{ci_inputs, inputs_from_env, target};

fn fuzz(name: &str) {
    let settings = Settings::ci(inputs_from_env(ci_inputs(name)));
    let mut t = target(name).expect("a known target");
    let report = run(t.as_mut(), &settings);
    println!("{report}");
    assert_eq!(report.inputs, settings.inputs);
    assert_eq!(report.failed(), 0, "{report}");
    assert!(
        report.corpus > report.seeds,
        "no input showed behaviour the seeds do not: the mutators or the features are broken\n{report}"
    );
}

#[test]
fn wire() {
    fuzz("wire");
}

#[test]
fn config_env() {
    fuzz("config-env");
}

#[test]
fn calibration() {
    fuzz("calibration");
}

#[test]
fn route() {
    fuzz("route");
}

#[test]
fn mcap_plot() {
    fuzz("mcap-plot");
}

#[test]
fn mcap_replay() {
    fuzz("mcap-replay");
}

#[test]
fn mission() {
    fuzz("mission");
}

#[test]
fn epanet() {
    fuzz("epanet");
}
