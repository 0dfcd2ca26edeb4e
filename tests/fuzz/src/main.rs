//! `pipebot-fuzz [--inputs N] [--seed S] [--jobs J] [--out DIR] [TARGET…]`: the offline
//! fuzzing run, the targets on J threads at once (default: every core). Exit 0 when no input
//! panicked, took over 1 s, allocated over its bound or broke an invariant; 1 otherwise; 2 for
//! a usage error.

use std::process::ExitCode;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};

use pipebot_fuzz::engine::{Settings, run};
use pipebot_fuzz::{OFFLINE_ONLY, TARGETS, inputs_from_env, target};

fn main() -> ExitCode {
    let mut settings = Settings::ci(inputs_from_env(10_000_000));
    settings.seed = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.as_nanos() as u64);
    let mut jobs = std::thread::available_parallelism().map_or(1, usize::from);
    let mut names: Vec<String> = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = |what: &str| {
            args.next()
                .ok_or_else(|| format!("pipebot-fuzz: {a} needs {what}"))
        };
        let parsed: Result<(), String> = match a.as_str() {
            "--inputs" => value("a count").and_then(|v| {
                v.parse::<f64>()
                    .ok()
                    .filter(|n| n.is_finite() && *n >= 1.0)
                    .map(|n| settings.inputs = n as u64)
                    .ok_or_else(|| {
                        format!("pipebot-fuzz: --inputs {v}: expected a count such as 1e7")
                    })
            }),
            "--seed" => value("a number").and_then(|v| {
                v.parse()
                    .map(|s| settings.seed = s)
                    .map_err(|_| format!("pipebot-fuzz: --seed {v}: expected an integer"))
            }),
            "--jobs" => value("a count").and_then(|v| {
                v.parse::<usize>()
                    .ok()
                    .filter(|&j| j >= 1)
                    .map(|j| jobs = j)
                    .ok_or_else(|| {
                        format!("pipebot-fuzz: --jobs {v}: expected a count of at least 1")
                    })
            }),
            "--out" => value("a directory").map(|v| settings.out_dir = v.into()),
            "-h" | "--help" => {
                println!(
                    "usage: pipebot-fuzz [--inputs N] [--seed S] [--jobs J] [--out DIR] [TARGET...]\n\
                     targets: {}\ndefault: every target but {}, 1e7 inputs each (or \
                     $PIPEBOT_FUZZ_INPUTS)",
                    TARGETS.join(", "),
                    OFFLINE_ONLY.join(", ")
                );
                return ExitCode::SUCCESS;
            }
            name if TARGETS.contains(&name) => {
                names.push(name.to_owned());
                Ok(())
            }
            other => Err(format!(
                "pipebot-fuzz: unknown target or option {other:?}; targets: {}",
                TARGETS.join(", ")
            )),
        };
        if let Err(e) = parsed {
            eprintln!("{e}");
            return ExitCode::from(2);
        }
    }
    if names.is_empty() {
        names = TARGETS
            .iter()
            .filter(|t| !OFFLINE_ONLY.contains(t))
            .map(|s| s.to_string())
            .collect();
    }
    println!(
        "pipebot-fuzz: seed {}, {} inputs per target, {} at once",
        settings.seed, settings.inputs, jobs
    );
    // Each target on a thread of its own (the allocation counters are per thread).
    let next = AtomicUsize::new(0);
    let failed = AtomicU64::new(0);
    std::thread::scope(|s| {
        for _ in 0..jobs.min(names.len()) {
            s.spawn(|| {
                while let Some(name) = names.get(next.fetch_add(1, Ordering::Relaxed)) {
                    let Some(mut t) = target(name) else { continue };
                    let report = run(t.as_mut(), &settings);
                    print!("{report}");
                    failed.fetch_add(report.failed(), Ordering::Relaxed);
                }
            });
        }
    });
    let failed = failed.into_inner();
    if failed > 0 {
        eprintln!(
            "pipebot-fuzz: {failed} failing inputs (saved under {})",
            settings.out_dir.display()
        );
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
