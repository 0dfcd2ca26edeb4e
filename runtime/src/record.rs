//! `pipebot record`: record live topics to an MCAP file, and the daemon's
//! `recorder` component (`[recorder]`, `pipebot run --sim --record FILE`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use pipebot_config::Config;
use pipebot_msgs::ComponentState;
use pipebot_recorder::{RecordError, RecordOptions, Recorder, Report};

use crate::component::{Component, Context};
use crate::{EXIT_FAILURE, EXIT_USAGE, logging};

/// How often the bus side drains the subscribers: well inside the shortest topic queue
/// (IMU: 32 samples at 200 Hz = 160 ms).
const POLL: Duration = Duration::from_millis(10);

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
    Ok(o)
}

/// `pipebot record --repair FILE`: one line saying what was done; exit 2 if the file is
/// not one to repair (not MCAP, compressed), 1 if it cannot be (I/O, being written).
fn repair_main(path: &Path) -> ExitCode {
    let never = AtomicBool::new(false);
    match pipebot_recorder::repair(path, &never) {
        Ok(outcome) => crate::output::exit_code(
            crate::outln!("{}", describe_repair(path, &outcome)),
            ExitCode::SUCCESS,
        ),
        Err(e) => {
            eprintln!("pipebot: {e}");
            ExitCode::from(if e.is_bad_file() {
                EXIT_USAGE
            } else {
                EXIT_FAILURE
            })
        }
    }
}

/// What a repair did, for a person.
fn describe_repair(path: &Path, outcome: &pipebot_recorder::RepairOutcome) -> String {
    let mib = |b: u64| b as f64 / (1 << 20) as f64;
    match outcome {
        pipebot_recorder::RepairOutcome::AlreadyComplete { freed_bytes: 0 } => {
            format!("{}: already complete, nothing to repair", path.display())
        }
        pipebot_recorder::RepairOutcome::AlreadyComplete { freed_bytes } => format!(
            "{}: already complete; gave back {:.1} MiB reserved past its end",
            path.display(),
            mib(*freed_bytes)
        ),
        pipebot_recorder::RepairOutcome::Repaired(r) => {
            let dropped = match &r.dropped_why {
                Some(why) => format!("dropped {} bytes: {why}", r.dropped_bytes),
                None => "nothing dropped".to_owned(),
            };
            format!(
                "{}: repaired: {} messages in {} chunks kept, {dropped}; {} message indexes \
                 rebuilt; gave back {:.1} MiB reserved ahead; {} bytes now",
                path.display(),
                r.messages,
                r.chunks,
                r.indexes_rebuilt,
                mib(r.freed_bytes),
                r.length
            )
        }
    }
}

/// Runs `pipebot record`.
pub fn main(config: Option<&Path>, args: &RecordArgs) -> ExitCode {
    logging::init_tool();
    let output = match (&args.repair, &args.output) {
        (Some(file), _) => return repair_main(file),
        (None, Some(output)) => output,
        (None, None) => {
            eprintln!("pipebot: record: give the file to write with -o FILE");
            return ExitCode::from(EXIT_USAGE);
        }
    };
    let file = pipebot_config::find_config_file(config);
    let loaded = match Config::load(file.as_deref()) {
        Ok(l) => l,
        Err(e) => {
            eprintln!("pipebot: {e}");
            return ExitCode::from(EXIT_USAGE);
        }
    };
    for t in &args.topics {
        if pipebot_msgs::topics::by_name(t).is_none() {
            eprintln!("pipebot: {}", pipebot_recorder::unknown_topic(t));
            return ExitCode::from(EXIT_USAGE);
        }
    }
    if let Some(d) = args.duration
        && !(d.is_finite() && d > 0.0)
    {
        eprintln!("pipebot: --duration {d}: expected a positive number of seconds");
        return ExitCode::from(EXIT_USAGE);
    }
    let opts = match options(args, output, &loaded.config) {
        Ok(o) => o,
        Err(m) => {
            eprintln!("pipebot: {m}");
            return ExitCode::from(EXIT_USAGE);
        }
    };
    let mut bus_opts = crate::cli::bus_options(&loaded.config, "pipebot-record");
    // Tools may run as another user; cleaning up is the daemon's job.
    bus_opts.cleanup_dead_nodes = false;
    let bus = match pipebot_bus::Bus::open(&bus_opts) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("pipebot: {e}");
            return ExitCode::from(EXIT_FAILURE);
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let _ = signal_hook::flag::register(sig, stop.clone());
    }
    let mut rec = match Recorder::start(&bus, &args.topics, opts) {
        Ok(r) => r,
        Err(e @ (RecordError::Io { .. } | RecordError::Mcap { .. })) => {
            eprintln!("pipebot: {e}");
            return ExitCode::from(EXIT_USAGE);
        }
        Err(e) => {
            eprintln!("pipebot: {e}");
            return ExitCode::from(EXIT_FAILURE);
        }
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
        Some(e) => {
            eprintln!("pipebot: recording ended early: {e}");
            ExitCode::from(EXIT_FAILURE)
        }
        None => printed,
    }
}

/// Prints the files and the per-topic counts.
fn print_report(report: &Report) -> Result<(), crate::output::StdoutError> {
    crate::outln!(
        "recorded {} samples ({} dropped) in {} file(s):",
        report.written(),
        report.dropped(),
        report.files.len()
    )?;
    for f in &report.files {
        crate::outln!("  {}", f.display())?;
    }
    crate::output::text(&report.table())
}

/// Checks `[recorder]` against pipebot's topics (the config crate does not know them); the
/// error names the key at fault.
pub fn check_config(config: &Config) -> Result<(), String> {
    for (i, t) in config.recorder.topics.iter().enumerate() {
        if pipebot_msgs::topics::by_name(t).is_none() {
            return Err(format!(
                "recorder.topics[{i}]: {}",
                pipebot_recorder::unknown_topic(t)
            ));
        }
    }
    Ok(())
}

/// The daemon's recorder: `[recorder]`'s topics into `dir/pipebot_<UTC start>.mcap` (rotated
/// as configured), or into `file` for `pipebot run --record FILE`.
pub struct RecorderComponent {
    /// An explicit file (`--record`); `None`: a new file in `recorder.dir`.
    pub file: Option<PathBuf>,
    /// Starts before this one (restarts after a failure): a restarted recorder with an
    /// explicit file writes `<stem>_restart<N>.mcap` beside it rather than overwrite it.
    pub start: u32,
}

impl RecorderComponent {
    fn options(&self, config: &Config) -> RecordOptions {
        let rc = &config.recorder;
        let explicit = self.file.as_ref().map(|f| {
            if self.start == 0 {
                return f.clone();
            }
            let stem = f.file_stem().unwrap_or_default().to_string_lossy();
            let ext = f
                .extension()
                .map_or_else(String::new, |e| format!(".{}", e.to_string_lossy()));
            f.with_file_name(format!("{stem}_restart{}{ext}", self.start))
        });
        let path = explicit.unwrap_or_else(|| {
            // 2026-12-13T14:07:04Z → 20261213T140704Z: sortable and valid in every file system.
            let stamp: String = pipebot_recorder::utc_now()
                .chars()
                .filter(|c| c.is_ascii_alphanumeric())
                .collect();
            rc.dir.join(format!("pipebot_{stamp}.mcap"))
        });
        let mut o = RecordOptions::new(path);
        if self.file.is_none() && (rc.keep_mb > 0 || rc.min_free_mb > 0) {
            // Only the directory of the daemon's own recordings: never next to a file a user
            // named with --record.
            o.retention = Some(pipebot_recorder::Retention {
                prefix: "pipebot_".into(),
                max_total_bytes: (rc.keep_mb > 0).then(|| rc.keep_mb * 1_000_000),
                min_free_bytes: (rc.min_free_mb > 0).then(|| rc.min_free_mb * 1_000_000),
            });
        }
        o.rotate_bytes = (rc.rotate_mb > 0).then(|| rc.rotate_mb * 1_000_000);
        o.rotate_after = (rc.rotate_s > 0).then(|| Duration::from_secs(rc.rotate_s));
        o.queue_len = rc.queue;
        o.metadata.insert("config".into(), config.to_toml());
        o
    }
}

/// Which recordings a starting recorder repairs.
enum RepairScope {
    /// The daemon's own (`pipebot_*.mcap`) in `recorder.dir`.
    Dir(PathBuf),
    /// The file `--record FILE` named, when it existed (the recording went to `FILE-N`).
    File(PathBuf),
}

/// Repairs, off the recording's thread, the recordings of `scope` that were cut short (no
/// footer: the daemon or the board died while writing them); an open one is locked and
/// skipped. Logs one line per file; stops between files (the file at hand left unchanged)
/// once `cancel` is set.
fn spawn_repairs(
    scope: RepairScope,
    cancel: Arc<AtomicBool>,
) -> Option<std::thread::JoinHandle<()>> {
    let run = move || {
        let done = match &scope {
            RepairScope::Dir(dir) => match pipebot_recorder::repair_dir(dir, "pipebot_", &cancel) {
                Ok(done) => done,
                Err(e) => {
                    tracing::warn!(dir = %dir.display(), "cannot look for recordings to repair: {e}");
                    return;
                }
            },
            RepairScope::File(f) => vec![pipebot_recorder::repair::DirRepair {
                path: f.clone(),
                result: pipebot_recorder::repair(f, &cancel),
            }],
        };
        for d in done {
            let file = d.path.display().to_string();
            match d.result {
                Ok(pipebot_recorder::RepairOutcome::Repaired(r)) => tracing::warn!(
                    file,
                    messages = r.messages,
                    chunks = r.chunks,
                    dropped_bytes = r.dropped_bytes,
                    dropped = r.dropped_why.as_deref().unwrap_or("nothing"),
                    freed_bytes = r.freed_bytes,
                    "recording cut short repaired"
                ),
                Ok(pipebot_recorder::RepairOutcome::AlreadyComplete { freed_bytes: 0 }) => {}
                Ok(outcome) => tracing::info!("{}", describe_repair(&d.path, &outcome)),
                Err(pipebot_recorder::RepairError::InUse { .. }) => {}
                Err(pipebot_recorder::RepairError::Cancelled { .. }) => {
                    tracing::info!(file, "repair left for the next start");
                }
                Err(e) => tracing::warn!("recording not repaired: {e}"),
            }
        }
    };
    match std::thread::Builder::new()
        .name("recorder-repair".into())
        .spawn(run)
    {
        Ok(h) => Some(h),
        Err(e) => {
            tracing::warn!("cannot start the repair of cut recordings: {e}");
            None
        }
    }
}

impl Component for RecorderComponent {
    fn run(&mut self, ctx: &mut Context) -> anyhow::Result<()> {
        let opts = self.options(ctx.config());
        let requested = opts.path.clone();
        let topics = ctx.config().recorder.topics.clone();
        if self.file.is_none() {
            // Before the new file takes its reserve: a dead writer's may be what it needs.
            let dir = &ctx.config().recorder.dir;
            match pipebot_recorder::release_reserves(dir, "pipebot_") {
                Ok(0) => {}
                Ok(freed) => tracing::info!(
                    freed_bytes = freed,
                    "space reserved by recordings cut short given back"
                ),
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => {
                    tracing::warn!(dir = %dir.display(), "cannot look for reserves to give back: {e}")
                }
            }
        }
        let mut rec = Recorder::start(ctx.bus(), &topics, opts)?;
        let path = rec.path().to_path_buf();
        tracing::info!(file = %path.display(), topics = rec.topics().len(), "recording");
        // After the new file exists (and is locked): the scan never takes it for a dead one.
        let cancel = Arc::new(AtomicBool::new(false));
        let scope = if self.file.is_none() {
            Some(RepairScope::Dir(ctx.config().recorder.dir.clone()))
        } else {
            (requested != path).then_some(RepairScope::File(requested))
        };
        let repairs = scope.and_then(|scope| spawn_repairs(scope, cancel.clone()));
        let mut failure = None;
        while !ctx.should_stop() {
            if let Err(e) = rec.poll() {
                failure = Some(e);
                break;
            }
            ctx.tick(ComponentState::Running);
            std::thread::sleep(POLL);
        }
        if failure.is_none()
            && let Err(e) = rec.poll()
        {
            failure = Some(e);
        }
        let report = rec.finish();
        cancel.store(true, Ordering::Relaxed);
        if let Some(h) = repairs {
            let _ = h.join();
        }
        for t in &report.topics {
            tracing::info!(
                topic = t.topic,
                written = t.written,
                queue_full = t.queue_full,
                seq_gaps = t.seq_gaps,
                disk_full = t.disk_full,
                "recorded"
            );
        }
        if self.file.is_some() {
            // `run --sim --record FILE`: the counts next to the mission summary; a closed
            // stdout ends the printing, not the daemon.
            let _ = print_report(&report);
        }
        match report.error.or(failure) {
            Some(e) => Err(anyhow::anyhow!("recorder: {e}")),
            None => Ok(()),
        }
    }
}
