//! `pipebot record`: record live topics to an MCAP file (the daemon's own recorder is
//! `pipebot_daemon::recorder`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pipebot_config::Config;
use pipebot_recorder::{RecordError, RecordOptions, Recorder};

use pipebot_daemon::exit::Exit;
use pipebot_daemon::logging;
use pipebot_daemon::recorder::{POLL, describe_repair, print_report};

/// Arguments of `pipebot record`.
#[derive(Debug, clap::Args)]
pub struct RecordArgs {
    /// Topics to record, e.g. `pipebot/imu pipebot/attitude` (default: every pipebot topic).
    pub topics: Vec<String>,
    /// The MCAP file; when it rotates, the next files are `<stem>_0002.mcap`, … next to it.
    /// An existing file is never overwritten: its name taken, the recording goes to
    /// `<stem>-1.mcap` (`-2`, …), and the name used is printed.
    #[arg(long, short, value_name = "FILE", required_unless_present = "repair")]
    pub output: Option<PathBuf>,
    /// Instead of recording: repair FILE, a recording cut short (SIGKILL, power loss) that
    /// has no summary or footer, so that indexed readers open it; exit 2 if it is not MCAP.
    #[arg(long, value_name = "FILE", conflicts_with = "output")]
    pub repair: Option<PathBuf>,
    /// Start a new file after this many MB (10⁶ bytes) of messages.
    #[arg(long, value_name = "MB")]
    pub rotate_mb: Option<f64>,
    /// Start a new file after this many seconds.
    #[arg(long, value_name = "S")]
    pub rotate_s: Option<f64>,
    /// Samples queued for the disk writer; beyond it samples are dropped and counted.
    #[arg(long, default_value_t = 4096, value_name = "N")]
    pub queue: usize,
    /// Close and sync a chunk at least this often, ms: the most a crash (SIGKILL, power
    /// loss) can lose.
    #[arg(long, default_value_t = 500, value_name = "MS")]
    pub flush_ms: u64,
    /// Stop after this many seconds (default: at SIGINT/SIGTERM).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
}

fn positive_or_none(what: &str, v: Option<f64>, unit: &str) -> Result<Option<f64>, String> {
    match v {
        None => Ok(None),
        Some(x) if x.is_finite() && x > 0.0 && x <= 1e9 => Ok(Some(x)),
        Some(x) => Err(format!("{what} {x}: expected a positive number of {unit}")),
    }
}

/// The recorder options `pipebot record -o FILE` was given.
fn options(args: &RecordArgs, output: &Path, config: &Config) -> Result<RecordOptions, String> {
    let mut o = RecordOptions::new(output);
    o.rotate_bytes =
        positive_or_none("--rotate-mb", args.rotate_mb, "MB")?.map(|mb| ((mb * 1e6) as u64).max(1));
    o.rotate_after =
        positive_or_none("--rotate-s", args.rotate_s, "s")?.map(Duration::from_secs_f64);
    if args.queue == 0 {
        return Err("--queue: expected at least 1 sample".into());
    }
    o.queue_len = args.queue;
    if !(10..=10_000).contains(&args.flush_ms) {
        return Err(format!(
            "--flush-ms {}: expected 10 to 10000 ms",
            args.flush_ms
        ));
    }
    o.flush_interval = Duration::from_millis(args.flush_ms);
    o.metadata.insert("config".into(), config.to_toml());
    o.metadata.insert("robot".into(), config.robot_id());
    Ok(o)
}

/// `pipebot record --repair FILE`: one line saying what was done; exit 2 if the file is
/// not one to repair (not MCAP, compressed), 1 if it cannot be (I/O, being written).
fn repair_main(path: &Path) -> Result<ExitCode, Exit> {
    let never = AtomicBool::new(false);
    match pipebot_recorder::repair(path, &never) {
        Ok(outcome) => Ok(crate::output::exit_code(
            crate::outln!("{}", describe_repair(path, &outcome)),
            ExitCode::SUCCESS,
        )),
        Err(e) if e.is_bad_file() => Err(Exit::usage(e)),
        Err(e) => Err(Exit::failure(e)),
    }
}

/// Runs `pipebot record`.
pub fn main(config: Option<&Path>, args: &RecordArgs) -> Result<ExitCode, Exit> {
    logging::init_tool();
    let output = match (&args.repair, &args.output) {
        (Some(file), _) => return repair_main(file),
        (None, Some(output)) => output,
        (None, None) => return Err(Exit::usage("record: give the file to write with -o FILE")),
    };
    let file = pipebot_config::find_config_file(config);
    let loaded = Config::load(file.as_deref()).map_err(Exit::usage)?;
    for t in &args.topics {
        if pipebot_msgs::topics::by_name(t).is_none() {
            return Err(Exit::usage(pipebot_recorder::unknown_topic(t)));
        }
    }
    if let Some(d) = args.duration
        && !(d.is_finite() && d > 0.0)
    {
        return Err(Exit::usage(format_args!(
            "--duration {d}: expected a positive number of seconds"
        )));
    }
    let opts = options(args, output, &loaded.config).map_err(Exit::usage)?;
    let mut bus_opts = pipebot_daemon::bus_options(&loaded.config, "pipebot-record");
    // Tools may run as another user; cleaning up is the daemon's job.
    bus_opts.cleanup_dead_nodes = false;
    let bus = pipebot_bus::Bus::open(&bus_opts).map_err(Exit::failure)?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, stop.clone());
    }
    let mut rec = match Recorder::start(&bus, &args.topics, opts) {
        Ok(r) => r,
        Err(e @ (RecordError::Io { .. } | RecordError::Mcap { .. })) => {
            return Err(Exit::usage(e));
        }
        Err(e) => return Err(Exit::failure(e)),
    };
    let taken = if rec.path() == output {
        String::new()
    } else {
        format!("{} exists; ", output.display())
    };
    eprintln!(
        "recording {} topics to {} ({taken}Ctrl-C to stop)",
        rec.topics().len(),
        rec.path().display()
    );
    let started = Instant::now();
    let mut failure = None;
    while !stop.load(Ordering::Relaxed)
        && args
            .duration
            .is_none_or(|d| started.elapsed().as_secs_f64() < d)
    {
        if let Err(e) = rec.poll() {
            failure = Some(e);
            break;
        }
        std::thread::sleep(POLL);
    }
    // What arrived since the last poll.
    if failure.is_none()
        && let Err(e) = rec.poll()
    {
        failure = Some(e);
    }
    let report = rec.finish();
    let printed = print_report(&report);
    // A closed stdout is quiet; a failed one is one line and exit 1 (after the recording's
    // own failure, which matters more).
    let printed = crate::output::exit_code(printed, ExitCode::SUCCESS);
    match report.error.or(failure) {
        Some(e) => Err(Exit::failure(format_args!("recording ended early: {e}"))),
        None => Ok(printed),
    }
}
