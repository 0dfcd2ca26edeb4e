//! `pipebot soak`: many real-time missions, each `pipebot run --sim --seed K` — a daemon and
//! a virtual MCU of its own on a bus of its own — J at a time, and their report: how many
//! reached B, how many lost their localisation on the way (a pose published `Lost`, even if
//! found again), every failure with its seed and final state, the stops' true errors. A
//! failed mission's recording, log and summary are kept (`--keep DIR/seed-K/`), so that a
//! real-time failure can be replayed through `pipebot resim` and become a lockstep case.
//!
//! Real time on a shared machine: nothing here is judged on the wall clock but the timeout
//! that ends a mission that never ends.

use std::fmt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use clap::Args;
use pipebot_daemon::exit::{Exit, verdict};

use crate::campaign::{check_jobs, check_missions};
use pipebot_lockstep::MissionSummary;
use serde::Serialize;

/// Most missions one soak runs.
pub const MAX_MISSIONS: u64 = 100_000;
/// Most missions run at once.
pub const MAX_JOBS: usize = 64;

/// `pipebot soak …`.
#[derive(Debug, Args)]
pub struct SoakArgs {
    /// Missions to run (default 100).
    #[arg(long, value_name = "N")]
    pub missions: Option<u64>,
    /// The first mission's seed (`run --sim --seed`); missions take S, S+1, … (default 1).
    #[arg(long, value_name = "S",
          value_parser = clap::value_parser!(u64).range(..=i64::MAX as u64))]
    pub seed: Option<u64>,
    /// Missions run at once (default 4: a mission leaves a core mostly idle).
    #[arg(long, value_name = "J")]
    pub jobs: Option<usize>,
    /// The simulated network (default: the configured route, else deploy/routes/default.toml).
    #[arg(long, value_name = "FILE")]
    pub network: Option<PathBuf>,
    /// Where each failed mission's recording, log and summary are kept (default
    /// ./soak-failures).
    #[arg(long, value_name = "DIR")]
    pub keep: Option<PathBuf>,
    /// A mission still running after this long is stopped and counted failed, s (default 900).
    #[arg(long, value_name = "S")]
    pub timeout: Option<f64>,
    /// One JSON object (the report with every mission) instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// What one real-time mission did.
#[derive(Debug, Clone, Serialize)]
pub struct SoakOutcome {
    /// Its seed.
    pub seed: u64,
    /// The run's exit code (`None`: killed, by the timeout or a signal).
    pub exit_code: Option<i32>,
    /// The robot stopped at B.
    pub reached_b: bool,
    /// Poses published `Lost`.
    pub lost_poses: u64,
    /// The mission's final state, or why there is none.
    pub final_state: String,
    /// Mission time, s.
    pub duration_s: f64,
    /// Stops made (B included).
    pub stops: usize,
    /// The largest true error of a stop with the wall in the rangefinder's view, m (+ past
    /// the mark; 0 without such a stop).
    pub worst_wall_stop_m: f64,
    /// The largest true error of a blind stop in its own σ (0 without one).
    pub worst_blind_stop_sigmas: f64,
    /// Where its recording, log and summary were kept (failed missions only).
    pub kept: Option<PathBuf>,
}

impl SoakOutcome {
    /// Reached B without ever losing its position.
    pub fn passed(&self) -> bool {
        self.reached_b && self.lost_poses == 0 && self.exit_code == Some(0)
    }
}

/// The report of a soak.
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    /// Missions run.
    pub missions: u64,
    /// Of them, reached B.
    pub reached_b: u64,
    /// Of them, published a `Lost` pose.
    pub lost_localisation: u64,
    /// Every mission, by seed.
    pub outcomes: Vec<SoakOutcome>,
}

impl SoakReport {
    fn new(mut outcomes: Vec<SoakOutcome>) -> Self {
        outcomes.sort_by_key(|o| o.seed);
        Self {
            missions: outcomes.len() as u64,
            reached_b: outcomes.iter().filter(|o| o.reached_b).count() as u64,
            lost_localisation: outcomes.iter().filter(|o| o.lost_poses > 0).count() as u64,
            outcomes,
        }
    }
}

impl fmt::Display for SoakReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "reached B: {} of {} real-time missions",
            self.reached_b, self.missions
        )?;
        writeln!(f, "lost their localisation: {}", self.lost_localisation)?;
        for o in self.outcomes.iter().filter(|o| !o.passed()) {
            write!(f, "  seed {}: {}", o.seed, o.final_state)?;
            if o.lost_poses > 0 {
                write!(f, " ({} poses lost)", o.lost_poses)?;
            }
            if let Some(k) = &o.kept {
                write!(f, " [kept in {}]", k.display())?;
            }
            writeln!(f)?;
        }
        let spread = |v: Vec<f64>| {
            let mut v = v;
            v.sort_by(f64::total_cmp);
            v.last().map(|&max| (v[v.len() / 2], max))
        };
        let wall = spread(
            self.outcomes
                .iter()
                .map(|o| o.worst_wall_stop_m.abs() * 1e3)
                .collect(),
        );
        if let Some((p50, max)) = wall {
            writeln!(
                f,
                "each mission's worst stop with the wall in view (true error): median {p50:.1} mm, max {max:.1} mm"
            )?;
        }
        let blind = spread(
            self.outcomes
                .iter()
                .map(|o| o.worst_blind_stop_sigmas)
                .collect(),
        );
        if let Some((p50, max)) = blind {
            writeln!(
                f,
                "each mission's worst blind stop (estimate error in σ): median {p50:.2}, max {max:.2}"
            )?;
        }
        Ok(())
    }
}

/// Runs the soak; exits 0 when every mission reached B without losing its position, 1
/// otherwise, 2 on bad arguments.
pub fn main(config: Option<&Path>, args: &SoakArgs) -> Result<ExitCode, Exit> {
    let missions = args.missions.unwrap_or(100);
    let first = args.seed.unwrap_or(1);
    check_missions(first, missions, MAX_MISSIONS).map_err(Exit::Usage)?;
    let jobs = args.jobs.unwrap_or(4);
    check_jobs(jobs, MAX_JOBS).map_err(Exit::Usage)?;
    let timeout = args.timeout.unwrap_or(900.0);
    if !(timeout.is_finite() && timeout > 0.0 && timeout <= 86_400.0) {
        return Err(Exit::usage(format_args!(
            "--timeout {timeout} is out of range, expected 0 < S <= 86400"
        )));
    }
    if let Some(n) = &args.network
        && !n.is_file()
    {
        return Err(Exit::usage(format_args!(
            "--network {}: no such file",
            n.display()
        )));
    }
    let exe = std::env::current_exe()
        .map_err(|e| Exit::failure(format_args!("soak: this program's path: {e}")))?;
    let keep = args
        .keep
        .clone()
        .unwrap_or_else(|| PathBuf::from("soak-failures"));
    let run = Run {
        exe,
        config: config.map(Path::to_path_buf),
        network: args.network.clone(),
        keep,
        timeout: Duration::from_secs_f64(timeout),
    };
    let next = AtomicU64::new(0);
    let done = AtomicU64::new(0);
    let outcomes = Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..jobs.min(missions as usize) {
            s.spawn(|| {
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    if k >= missions {
                        break;
                    }
                    let o = run.mission(first + k);
                    let n = done.fetch_add(1, Ordering::Relaxed) + 1;
                    if !args.json {
                        eprintln!(
                            "[{n}/{missions}] seed {}: {}{}",
                            o.seed,
                            if o.passed() { "" } else { "FAILED: " },
                            o.final_state
                        );
                    }
                    outcomes
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner)
                        .push(o);
                }
            });
        }
    });
    let report = SoakReport::new(
        outcomes
            .into_inner()
            .unwrap_or_else(std::sync::PoisonError::into_inner),
    );
    let printed = if args.json {
        let text = serde_json::to_string(&report)
            .map_err(|e| Exit::failure(format_args!("soak report: {e}")))?;
        crate::outln!("{text}")
    } else {
        crate::out!("{report}")
    };
    let ok = report.outcomes.iter().all(SoakOutcome::passed);
    Ok(crate::output::exit_code(printed, verdict(ok)))
}

/// How each mission is run.
struct Run {
    exe: PathBuf,
    config: Option<PathBuf>,
    network: Option<PathBuf>,
    keep: PathBuf,
    timeout: Duration,
}

impl Run {
    /// Mission `seed`, in a directory of its own (its bus, recording, log and summary).
    fn mission(&self, seed: u64) -> SoakOutcome {
        let mut o = SoakOutcome {
            seed,
            exit_code: None,
            reached_b: false,
            lost_poses: 0,
            final_state: String::new(),
            duration_s: 0.0,
            stops: 0,
            worst_wall_stop_m: 0.0,
            worst_blind_stop_sigmas: 0.0,
            kept: None,
        };
        let dir = match tempfile::Builder::new().prefix("pipebot-soak-").tempdir() {
            Ok(d) => d,
            Err(e) => {
                o.final_state = format!("no directory for the run: {e}");
                return o;
            }
        };
        match self.spawn(seed, dir.path()) {
            Ok(child) => self.finish(child, dir.path(), &mut o),
            Err(e) => o.final_state = format!("could not start `pipebot run --sim`: {e}"),
        }
        if !o.passed() {
            let to = self.keep.join(format!("seed-{seed}"));
            match keep_files(dir.path(), &to) {
                Ok(()) => o.kept = Some(to),
                Err(e) => o.final_state.push_str(&format!(" (not kept: {e})")),
            }
        }
        o
    }

    fn spawn(&self, seed: u64, dir: &Path) -> std::io::Result<Child> {
        let log = std::fs::File::create(dir.join("run.log"))?;
        let mut cmd = Command::new(&self.exe);
        if let Some(c) = &self.config {
            cmd.arg("--config").arg(c);
        }
        cmd.args(["run", "--sim", "--seed", &seed.to_string()]);
        if let Some(n) = &self.network {
            cmd.arg("--network").arg(n);
        }
        cmd.arg("--summary-json")
            .arg(dir.join("summary.json"))
            .arg("--record")
            .arg(dir.join("mission.mcap"))
            // A bus of its own: the missions must not see each other's topics.
            .env("PIPEBOT__BUS__ROOT", dir.join("bus"))
            .env(
                "PIPEBOT__BUS__PREFIX",
                format!("pbsoak{}_{seed}_", std::process::id()),
            )
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log);
        cmd.spawn()
    }

    /// Waits for the run (stopping it at the timeout) and reads its summary into `o`.
    fn finish(&self, mut child: Child, dir: &Path, o: &mut SoakOutcome) {
        let t0 = Instant::now();
        let status = loop {
            match child.try_wait() {
                Ok(Some(s)) => break Some(s),
                Ok(None) if t0.elapsed() >= self.timeout => {
                    let _ = child.kill();
                    let _ = child.wait();
                    break None;
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(200)),
                Err(_) => break None,
            }
        };
        o.exit_code = status.and_then(|s| s.code());
        let summary = std::fs::read_to_string(dir.join("summary.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<MissionSummary>(&t).ok());
        match summary {
            Some(s) => {
                o.reached_b = s.reached_b;
                o.lost_poses = s.lost_poses;
                o.final_state = s.final_state;
                o.duration_s = s.duration_s;
                o.stops = s.stops.len();
                o.worst_wall_stop_m = s
                    .stops
                    .iter()
                    .filter(|x| x.wall_seen)
                    .map(|x| x.position_error_m)
                    .max_by(|a, b| a.abs().total_cmp(&b.abs()))
                    .unwrap_or(0.0);
                o.worst_blind_stop_sigmas = s
                    .stops
                    .iter()
                    .filter(|x| !x.wall_seen && x.std_m > 0.0)
                    .map(|x| x.estimate_error_m.abs() / x.std_m)
                    .fold(0.0, f64::max);
            }
            None if status.is_none() => {
                o.final_state = format!(
                    "stopped after the {:.0} s timeout",
                    self.timeout.as_secs_f64()
                );
            }
            None => o.final_state = format!("no summary (exit {:?}; see its run.log)", o.exit_code),
        }
    }
}

/// Copies the run's recording, log and summary (not its bus) into `to`.
fn keep_files(from: &Path, to: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(to)?;
    for name in ["mission.mcap", "run.log", "summary.json"] {
        let f = from.join(name);
        if f.exists() {
            std::fs::copy(&f, to.join(name))?;
        }
    }
    Ok(())
}
