//! `pipebot` daemons as child processes of a test: the binary (built on demand, since this
//! crate is not the one that owns it), each process's stderr kept in a file to inspect
//! afterwards, and no process left behind when a test fails (stopped on drop).

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// The `pipebot` binary of this workspace, in the target directory and profile of the running
/// test binary. `$PIPEBOT_BIN` names one explicitly; otherwise it is built once per test
/// process with `cargo build -p pipebot --bin pipebot` (a no-op when it is up to date): a
/// `cargo test -p pipebot-system-tests` does not build other packages' binaries, and a stale
/// binary would test yesterday's daemon.
///
/// # Panics
/// If the build fails (every call then panics, the build is tried once).
pub fn pipebot_bin() -> &'static Path {
    static BIN: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    match BIN.get_or_init(build_pipebot) {
        Ok(p) => p,
        Err(e) => panic!("{e}"),
    }
}

fn build_pipebot() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("PIPEBOT_BIN").filter(|p| !p.is_empty()) {
        return Ok(PathBuf::from(p));
    }
    // <target>/<profile>/deps/<test binary>
    let exe = std::env::current_exe().expect("current test binary");
    let profile_dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("test binary in <target>/<profile>/deps");
    let target_dir = profile_dir.parent().expect("target directory");
    let profile = profile_dir
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("debug");
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root");
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(workspace)
        .args(["build", "--quiet", "-p", "pipebot", "--bin", "pipebot"])
        .arg("--target-dir")
        .arg(target_dir);
    match profile {
        "debug" => {}
        "release" => {
            cmd.arg("--release");
        }
        other => {
            cmd.args(["--profile", other]);
        }
    }
    let status = cmd
        .status()
        .map_err(|e| format!("cannot run cargo to build the pipebot binary: {e}"))?;
    if !status.success() {
        return Err(format!("building the pipebot binary failed: {status}"));
    }
    let bin = profile_dir.join("pipebot");
    if !bin.exists() {
        return Err(format!("{} missing after the build", bin.display()));
    }
    Ok(bin)
}

/// A child process whose stderr (and stdout) go to files, stopped on drop: SIGTERM (a clean
/// stop removes the process's bus node; a SIGKILL leaves it for others to clean up), then
/// SIGKILL if it has not exited within 5 s. A test process killed itself leaves its children
/// running: only a failing test is covered.
pub struct Daemon {
    name: String,
    child: Option<Child>,
    stderr_path: PathBuf,
    exit: Option<ExitStatus>,
    ended_by_test: bool,
}

impl Daemon {
    /// Spawns `cmd` as `name`; its output goes to `<log_dir>/<name>.stderr` and `.stdout`
    /// (a name used twice, e.g. a restarted process, must differ: `controller-2`).
    ///
    /// # Panics
    /// If the files cannot be created or the process cannot be started.
    pub fn spawn(name: &str, mut cmd: Command, log_dir: &Path) -> Self {
        let stderr_path = log_dir.join(format!("{name}.stderr"));
        let stderr = File::create(&stderr_path).expect("create the stderr file");
        let stdout = File::create(log_dir.join(format!("{name}.stdout"))).expect("stdout file");
        let child = cmd
            .stdin(Stdio::null())
            .stdout(stdout)
            .stderr(stderr)
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Self {
            name: name.to_owned(),
            child: Some(child),
            stderr_path,
            exit: None,
            ended_by_test: false,
        }
    }

    /// The name given at spawn.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The process id (0 once reaped).
    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    /// SIGKILL, and reap it: the process gets no chance to clean anything up.
    pub fn kill(&mut self) {
        self.ended_by_test = true;
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            self.exit = c.wait().ok();
        }
    }

    /// SIGTERM, then waits up to `limit` for the exit (SIGKILL after that); the exit status.
    pub fn stop(&mut self, limit: Duration) -> Option<ExitStatus> {
        self.ended_by_test = true;
        if let Some(mut c) = self.child.take() {
            let _ = Command::new("kill")
                .args(["-TERM", &c.id().to_string()])
                .stderr(Stdio::null())
                .status();
            let end = Instant::now() + limit;
            self.exit = loop {
                match c.try_wait() {
                    Ok(Some(s)) => break Some(s),
                    Ok(None) if Instant::now() < end => {
                        std::thread::sleep(Duration::from_millis(20))
                    }
                    _ => {
                        let _ = c.kill();
                        break c.wait().ok();
                    }
                }
            };
        }
        self.exit
    }

    /// `Some(status)` once the process has exited (by itself or killed by the test).
    pub fn exited(&mut self) -> Option<ExitStatus> {
        if let Some(c) = self.child.as_mut()
            && let Ok(Some(s)) = c.try_wait()
        {
            self.exit = Some(s);
            self.child = None;
        }
        self.exit
    }

    /// Waits for the process to end by itself (a mission ending at B); panics, with its
    /// stderr, if it has not after `limit` (which only turns a hang into a failure).
    pub fn wait_exit(&mut self, limit: Duration) -> ExitStatus {
        let end = Instant::now() + limit;
        loop {
            if let Some(s) = self.exited() {
                return s;
            }
            assert!(
                Instant::now() < end,
                "{} did not end within {limit:?}: {}",
                self.name,
                self.stderr()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// `Some(status)` if the process exited by itself (not killed or stopped by the test).
    pub fn unexpected_exit(&mut self) -> Option<ExitStatus> {
        if self.ended_by_test {
            None
        } else {
            self.exited()
        }
    }

    /// Everything the process wrote to stderr so far.
    pub fn stderr(&self) -> String {
        std::fs::read_to_string(&self.stderr_path).unwrap_or_default()
    }

    /// The path of the stderr file.
    pub fn stderr_path(&self) -> &Path {
        &self.stderr_path
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(5));
    }
}

/// `s` without ANSI escape sequences (a log line as a person reads it).
pub fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // CSI: ESC [ parameters final-byte (0x40..=0x7e).
            if chars.next() == Some('[') {
                for d in chars.by_ref() {
                    if ('\u{40}'..='\u{7e}').contains(&d) {
                        break;
                    }
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}
