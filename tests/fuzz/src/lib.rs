//! `pipebot-fuzz`: mutation-guided fuzzing of every parser of pipebot on the stable toolchain.
//! See docs/fuzzing.md for the design, the bounds and the commands.
//!
//! Each parser is a [`Target`](engine::Target): real seed inputs of the project (the shipped
//! configuration and route maps, the protocol's test vectors, recordings written like the
//! recorder's), mutated byte-wise and format-aware; an input that shows new behaviour (a new
//! error shape, message type, warning) joins the corpus. Every input runs with its panic
//! caught, its time and its peak heap measured by the counting allocator of [`alloc`].

pub mod alloc;
pub mod engine;
pub mod mutate;
pub mod targets;

#[global_allocator]
static ALLOCATOR: alloc::Counting = alloc::Counting;

/// Inputs per parser in CI (`cargo test -p pipebot-fuzz`), unless `PIPEBOT_FUZZ_INPUTS` says.
pub const CI_INPUTS: u64 = 100_000;

/// Inputs of the configuration target in CI, and of the calibration target. Since the loader
/// builds its defaults layer once, a load costs 177 µs (config-env) and 595 µs (calibration:
/// two layered files, and each input checked against the load without it), measured with
/// `PIPEBOT_FUZZ_INPUTS=100000 cargo test -p pipebot-fuzz --test fuzz -- --nocapture` on
/// 2 busy cores (2026-12-24): 10⁵ calibration inputs take 60 s, the suite's whole budget, so
/// CI runs 3·10⁴ of them and the 10⁵ and more are the offline run's.
pub const CI_CONFIG_INPUTS: [u64; 2] = [100_000, 30_000];

/// Inputs of the EPANET import in CI: a network of 30 kB is parsed, searched and written as
/// a route map in 384 µs on average (test build): 10⁵ take 38 s, so CI runs 5·10⁴.
pub const CI_EPANET_INPUTS: u64 = 50_000;

/// The CI input count of the target `name`.
pub fn ci_inputs(name: &str) -> u64 {
    match name {
        "config-env" => CI_CONFIG_INPUTS[0],
        "calibration" => CI_CONFIG_INPUTS[1],
        "epanet" => CI_EPANET_INPUTS,
        _ => CI_INPUTS,
    }
}

/// Every target's name, in the order the binary runs them.
pub const TARGETS: [&str; 10] = [
    "wire",
    "config-env",
    "calibration",
    "route",
    "mcap-plot",
    "mcap-replay",
    "mcap-resim",
    "plot-draw",
    "mission",
    "epanet",
];

/// Targets run only when named (not in CI, not by default): `pipebot plot` end to end draws
/// and encodes a PNG per input, 94 ms in a test build; `pipebot resim` reads a file per input
/// (2.4 ms on a busy disk; its reader, `mcap_in`, is fuzzed on bytes by `mcap-replay`).
pub const OFFLINE_ONLY: [&str; 2] = ["plot-draw", "mcap-resim"];

/// The target named `name`.
pub fn target(name: &str) -> Option<Box<dyn engine::Target>> {
    use targets::*;
    Some(match name {
        "wire" => Box::new(wire::Wire),
        "config-env" => Box::new(config::ConfigEnv::new()),
        "calibration" => Box::new(config::Calibration::new()),
        "route" => Box::new(route::Route::new()),
        "mcap-plot" => Box::new(mcap::Plot),
        "mcap-replay" => Box::new(mcap::Replay),
        "mcap-resim" => Box::new(mcap::Resim::new()),
        "plot-draw" => Box::new(plot::PlotDraw::new()),
        "mission" => Box::new(mission::Mission::new()),
        "epanet" => Box::new(epanet::Epanet),
        _ => return None,
    })
}

/// Inputs per parser: `PIPEBOT_FUZZ_INPUTS` (e.g. `1e7` or `10000000`), else `default`.
pub fn inputs_from_env(default: u64) -> u64 {
    std::env::var("PIPEBOT_FUZZ_INPUTS")
        .ok()
        .and_then(|v| v.parse::<f64>().ok())
        .filter(|v| v.is_finite() && *v >= 1.0)
        .map_or(default, |v| v as u64)
}
