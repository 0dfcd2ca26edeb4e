//! The daemon's `recorder` component: `[recorder]`'s topics into MCAP files in
//! `recorder.dir` (rotated, with retention), or into the file of `pipebot run --record FILE`;
//! on start it gives back the space reserved by recordings cut short and repairs them.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use pipebot_config::Config;
use pipebot_msgs::ComponentState;
use pipebot_recorder::{RecordOptions, Recorder, Report};

use crate::component::{Component, Context};

/// How often the bus side drains the subscribers: well inside the shortest topic queue
/// (IMU: 32 samples at 200 Hz = 160 ms).
pub const POLL: Duration = Duration::from_millis(10);

/// What a repair did, for a person.
pub fn describe_repair(path: &Path, outcome: &pipebot_recorder::RepairOutcome) -> String {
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

/// Prints a recording's report (its files and the per-topic table) to stdout.
pub fn print_report(report: &Report) -> Result<(), crate::output::StdoutError> {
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
        o.metadata.insert("robot".into(), config.robot_id());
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
