//! CPU use and resident memory of the daemon during a simulated mission, side by side in one
//! run: the service binary the unit starts (`pipebotd`) and the tools' `pipebot run`, each
//! for the same span of the same mission: the virtual MCU (`pipebot sim`, with the physical
//! plant of the default network) in one process, the daemon (every component, the mission
//! started by itself) in another, as on the robot, so the daemon's figures hold no simulator.
//! `pipebotd` is the one built beside `pipebot` (`cargo build --release -p pipebot-daemon`
//! first; with `--profile robot`, `cargo build --profile robot -p pipebot-daemon`). Read from
//! `/proc/<pid>/stat` (user + system time) and `/proc/<pid>/status` (VmRSS, VmHWM) once a
//! second for the mission's first `PIPEBOT_BENCH_SECS` seconds (default 60; quick mode 15).
//!
//! `PIPEBOT_BENCH_REALTIME=1` runs the daemon with `[realtime]` on (SCHED_FIFO and locked
//! memory, as the installed configuration has it; needs root or the unit's limits).
//!
//! ```text
//! cargo build --release -p pipebot-daemon && cargo bench -p pipebot --bench resources
//! cargo build --profile robot -p pipebot-daemon &&
//!   cargo bench -p pipebot --bench resources --profile robot   # the installed build
//! PIPEBOT_BENCH_QUICK=1 cargo bench -p pipebot --bench resources
//! ```

use std::fs;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::thread;
use std::time::{Duration, Instant};

/// Clock ticks per second of `/proc/<pid>/stat` (`getconf CLK_TCK`; 100 on Linux).
fn clk_tck() -> f64 {
    Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(100.0)
}

/// User + system CPU time of `pid`, ticks.
fn cpu_ticks(pid: u32) -> Option<u64> {
    let stat = fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name (which may hold spaces) in parentheses.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

/// Each thread of `pid`: its name and user + system CPU time, ticks.
fn thread_ticks(pid: u32) -> Vec<(String, u64)> {
    let Ok(dir) = fs::read_dir(format!("/proc/{pid}/task")) else {
        return Vec::new();
    };
    let mut out: Vec<(String, u64)> = dir
        .flatten()
        .filter_map(|e| {
            let tid: u32 = e.file_name().to_str()?.parse().ok()?;
            let name = fs::read_to_string(format!("/proc/{pid}/task/{tid}/comm")).ok()?;
            let stat = fs::read_to_string(format!("/proc/{pid}/task/{tid}/stat")).ok()?;
            let rest = &stat[stat.rfind(')')? + 2..];
            let f: Vec<&str> = rest.split_whitespace().collect();
            let t = f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?;
            Some((name.trim().to_owned(), t))
        })
        .collect();
    out.sort();
    out
}

/// A `/proc/<pid>/status` field in kB.
fn status_kb(pid: u32, key: &str) -> Option<u64> {
    let s = fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find(|l| l.starts_with(key))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.0.id().to_string()])
            .status();
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(5) {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            thread::sleep(Duration::from_millis(50));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn(bin: &str, args: &[&str], config: &Path, log: &Path) -> Proc {
    let err = fs::File::create(log).expect("log file");
    Proc(
        Command::new(bin)
            .arg("--config")
            .arg(config)
            .args(args)
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .expect("spawn pipebot"),
    )
}

/// What one daemon used over the measured span.
struct Figures {
    cpu_pct: f64,
    mean_rss_mb: f64,
    hwm_mb: f64,
    anon_file_shm_mb: (f64, f64, f64),
    threads: u64,
    locked_mb: f64,
    sim_cpu_pct: f64,
    sim_rss_mb: f64,
    per_thread: Vec<(String, f64)>,
}

/// Runs the default mission with `daemon` (`daemon_args` after `--config FILE`) against a
/// virtual MCU of its own for `secs` seconds after a 3 s start-up.
fn measure(tools: &str, daemon: &str, daemon_args: &[&str], secs: u64, realtime: bool) -> Figures {
    let dir = tempfile::tempdir().expect("temp dir");
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace");
    let network = workspace.join("deploy/routes/default.toml");
    let port = dir.path().join("pipebot-mcu");
    let config = dir.path().join("pipebot.toml");
    fs::write(
        &config,
        format!(
            "[bus]\nroot = \"{}\"\nprefix = \"pbres{}_\"\n[link]\nport = \"{}\"\n\
             [route]\nmap = \"{}\"\n[mission]\nautostart = true\n[log]\nfilter = \"warn\"\n\
             [realtime]\nenabled = {realtime}\nlock_memory = true\n",
            dir.path().join("bus").display(),
            std::process::id(),
            port.display(),
            network.display()
        ),
    )
    .expect("config");
    let sim = spawn(
        tools,
        &[
            "sim",
            "--network",
            &network.display().to_string(),
            "--link",
            &port.display().to_string(),
        ],
        &config,
        &dir.path().join("sim.log"),
    );
    let t = Instant::now();
    while !port.exists() && t.elapsed() < Duration::from_secs(20) {
        thread::sleep(Duration::from_millis(50));
    }
    let daemon = spawn(daemon, daemon_args, &config, &dir.path().join("run.log"));
    let (dpid, spid) = (daemon.0.id(), sim.0.id());
    // Start-up (the bus, the handshake, the filter's convergence) is not the steady state.
    thread::sleep(Duration::from_secs(3));
    let tck = clk_tck();
    let (d0, s0, t0) = (
        cpu_ticks(dpid).expect("daemon running"),
        cpu_ticks(spid).expect("sim running"),
        Instant::now(),
    );
    let threads0 = thread_ticks(dpid);
    let mut rss_kb = Vec::new();
    for _ in 0..secs {
        thread::sleep(Duration::from_secs(1));
        match status_kb(dpid, "VmRSS:") {
            Some(r) => rss_kb.push(r),
            None => panic!(
                "the daemon exited; its log:\n{}",
                fs::read_to_string(dir.path().join("run.log")).unwrap_or_default()
            ),
        }
    }
    let dt = t0.elapsed().as_secs_f64();
    let d1 = cpu_ticks(dpid).expect("daemon running");
    let s1 = cpu_ticks(spid).expect("sim running");
    let mb = |kb: u64| kb as f64 / 1024.0;
    let per_thread = thread_ticks(dpid)
        .into_iter()
        .map(|(name, t1)| {
            let t0 = threads0
                .iter()
                .find(|(n, _)| *n == name)
                .map_or(0, |&(_, t)| t);
            let pct = 100.0 * t1.saturating_sub(t0) as f64 / tck / dt;
            (name, pct)
        })
        .collect();
    let figures = Figures {
        cpu_pct: 100.0 * (d1 - d0) as f64 / tck / dt,
        mean_rss_mb: rss_kb.iter().sum::<u64>() as f64 / rss_kb.len().max(1) as f64 / 1024.0,
        hwm_mb: mb(status_kb(dpid, "VmHWM:").unwrap_or(0)),
        anon_file_shm_mb: (
            mb(status_kb(dpid, "RssAnon:").unwrap_or(0)),
            mb(status_kb(dpid, "RssFile:").unwrap_or(0)),
            mb(status_kb(dpid, "RssShmem:").unwrap_or(0)),
        ),
        threads: status_kb(dpid, "Threads:").unwrap_or(0),
        locked_mb: mb(status_kb(dpid, "VmLck:").unwrap_or(0)),
        sim_cpu_pct: 100.0 * (s1 - s0) as f64 / tck / dt,
        sim_rss_mb: mb(status_kb(spid, "VmRSS:").unwrap_or(0)),
        per_thread,
    };
    drop(daemon);
    drop(sim);
    figures
}

fn main() {
    let quick = std::env::var("PIPEBOT_BENCH_QUICK").is_ok_and(|v| v == "1")
        || std::env::args().any(|a| a == "--quick");
    let secs: u64 = std::env::var("PIPEBOT_BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(if quick { 15 } else { 60 });
    let tools = env!("CARGO_BIN_EXE_pipebot");
    let service = Path::new(tools).with_file_name("pipebotd");
    assert!(
        service.is_file(),
        "no {} beside pipebot: build it first (cargo build --release -p pipebot-daemon, or \
         --profile robot for that profile)",
        service.display()
    );
    let service = service.display().to_string();
    let realtime = std::env::var("PIPEBOT_BENCH_REALTIME").is_ok_and(|v| v == "1");
    let runs = [
        (
            "service (`pipebotd`)",
            measure(tools, &service, &[], secs, realtime),
        ),
        (
            "tools (`pipebot run`)",
            measure(tools, tools, &["run"], secs, realtime),
        ),
    ];
    let cpus = thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "# pipebot daemon resources during a simulated mission ({secs} s each, {cpus} CPUs, realtime {})",
        if realtime {
            "on (SCHED_FIFO, memory locked)"
        } else {
            "off"
        }
    );
    println!(
        "| daemon | CPU (% of one core) | RSS mean | RSS peak (VmHWM) | of it: anon / file / shm | threads | locked | virtual MCU + plant CPU, RSS |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    for (name, f) in &runs {
        let (anon, file, shm) = f.anon_file_shm_mb;
        println!(
            "| {name} | {:.1} % | {:.1} MB | {:.1} MB | {anon:.1} / {file:.1} / {shm:.1} MB | {} | {:.1} MB | {:.1} %, {:.1} MB |",
            f.cpu_pct, f.mean_rss_mb, f.hwm_mb, f.threads, f.locked_mb, f.sim_cpu_pct, f.sim_rss_mb
        );
    }
    let (s, t) = (&runs[0].1, &runs[1].1);
    println!(
        "service / tools: CPU {:.2}, RSS mean {:.2}, file-backed RSS {:.2}",
        s.cpu_pct / t.cpu_pct.max(1e-9),
        s.mean_rss_mb / t.mean_rss_mb.max(1e-9),
        s.anon_file_shm_mb.1 / t.anon_file_shm_mb.1.max(1e-9)
    );
    for (name, f) in &runs {
        println!();
        println!("{name} threads, % of one core:");
        for (thread, pct) in &f.per_thread {
            println!("  {thread:<16} {pct:.1} %");
        }
    }
}
