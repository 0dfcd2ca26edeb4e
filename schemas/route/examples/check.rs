//! Checks route-map files and prints every problem, one line each:
//! `cargo run -p pipebot-route --example check -- deploy/routes/*.toml`.
//! With `--canonical` it prints each valid map in the canonical form instead.

use std::process::ExitCode;

use pipebot_route::RouteMap;

fn main() -> ExitCode {
    let mut canonical = false;
    let mut failed = false;
    for arg in std::env::args().skip(1) {
        if arg == "--canonical" {
            canonical = true;
            continue;
        }
        let text = match std::fs::read_to_string(&arg) {
            Ok(text) => text,
            Err(e) => {
                eprintln!("{arg}: cannot read route map: {e}");
                failed = true;
                continue;
            }
        };
        let problems = RouteMap::diagnose(&text, &arg);
        for p in &problems {
            eprintln!("{p}");
        }
        failed |= !problems.is_empty();
        if let Ok(map) = RouteMap::from_toml_str(&text, &arg) {
            if canonical {
                print!("{}", map.to_toml_string());
            } else {
                println!(
                    "{arg}: ok: \"{}\", {} segments, {} configurations, {:.3} m from A to B",
                    map.name(),
                    map.segments().len(),
                    map.configuration_count(),
                    map.total_length_m()
                );
            }
        }
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
