//! `pipebot install-service`: lays down the systemd units, user, udev rule.
//!
//! The files are the ones in the repository's `deploy/` (embedded at build time), so what is
//! installed is what `systemd-analyze verify` checked in CI. Units, the udev rule and the
//! sysusers file are pipebot's own and are replaced on every run (local changes belong in a
//! drop-in: `systemctl edit pipebot`); the configuration and the route maps are the robot's
//! and are never overwritten, so rerunning after an upgrade is safe.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use pipebot_daemon::exit::Exit;

/// The daemon's unit (every component in one process).
pub const SERVICE_UNIT: &str = include_str!("../../deploy/systemd/pipebot.service");
/// The template unit: one component (or a list) per process, `pipebot@mcu.service`.
pub const TEMPLATE_UNIT: &str = include_str!("../../deploy/systemd/pipebot@.service");
/// The udev rule naming the Mega `/dev/pipebot-mcu`.
pub const UDEV_RULE: &str = include_str!("../../deploy/udev/60-pipebot.rules");
/// The sysusers.d entry of the `pipebot` user (in `dialout`).
pub const SYSUSERS: &str = include_str!("../../deploy/systemd/pipebot.sysusers");
/// Where iceoryx2 (and its `iox2` tools) look for their system-wide configuration.
pub const ICEORYX2_CONFIG: &str = "/etc/iceoryx2/iceoryx2.toml";

/// The default `/etc/pipebot/pipebot.toml`.
pub const DEFAULT_CONFIG: &str = include_str!("../../deploy/pipebot.toml");
/// The route maps installed next to the configuration (`route.map` names the first).
pub const ROUTES: [(&str, &str); 3] = [
    (
        "default.toml",
        include_str!("../../deploy/routes/default.toml"),
    ),
    ("fig14.toml", include_str!("../../deploy/routes/fig14.toml")),
    (
        "lab-straight.toml",
        include_str!("../../deploy/routes/lab-straight.toml"),
    ),
];

/// The executable path the units in `deploy/` name; replaced by the installed one.
const UNIT_BIN: &str = "/usr/local/bin/pipebotd";
/// The daemon's executable: built beside `pipebot` (`cargo build --release -p pipebot-daemon`).
const DAEMON_NAME: &str = "pipebotd";
/// `bus.root` of [`DEFAULT_CONFIG`] (checked by a test against the file).
const DEFAULT_BUS_ROOT: &str = "/run/pipebot/bus";
/// Where the daemon is copied when it lives in a home directory (`ProtectHome=` hides homes).
const COPIED_BIN: &str = "/usr/local/bin/pipebotd";
/// Where the tools are copied with it, so that `pipebot top` works for the pipebot user.
const COPIED_TOOLS: &str = "/usr/local/bin/pipebot";
/// Directories `ProtectHome=yes` makes inaccessible to the service.
const HIDDEN_BY_PROTECT_HOME: [&str; 3] = ["/home/", "/root/", "/run/user/"];

/// Arguments of `pipebot install-service`.
#[derive(Debug, clap::Args)]
pub struct InstallArgs {
    /// Install below DIR instead of / (an image being built, a test); the host's users,
    /// udev and systemd are left alone.
    #[arg(long, value_name = "DIR")]
    pub root: Option<PathBuf>,
    /// Print what would be written and run; change nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// The daemon executable (`pipebotd`) the units start, as seen on the target (default:
    /// the `pipebotd` next to this executable; both copied to /usr/local/bin when they live
    /// under /home or /root, which ProtectHome= hides from the service).
    #[arg(long, value_name = "PATH")]
    pub bin: Option<PathBuf>,
}

/// What happened to one file.
enum Action {
    Wrote,
    Unchanged,
    Kept,
}

/// Lays the files down below a root, or says what it would do.
struct Installer {
    root: PathBuf,
    dry_run: bool,
    report: Vec<String>,
}

impl Installer {
    /// `path` (absolute, as on the target) below the root.
    fn target(&self, path: &str) -> PathBuf {
        self.root.join(path.trim_start_matches('/'))
    }

    fn shown(&self, path: &str) -> String {
        self.target(path).display().to_string()
    }

    /// Writes `text` to `path`; `keep_existing`: an existing file is left as it is.
    fn file(
        &mut self,
        path: &str,
        text: &str,
        keep_existing: bool,
        mode: u32,
    ) -> Result<Action, String> {
        self.file_noting(path, text, keep_existing, KEPT_NOTE, mode)
    }

    /// [`Self::file`], saying `kept_note` after a file kept as it is.
    fn file_noting(
        &mut self,
        path: &str,
        text: &str,
        keep_existing: bool,
        kept_note: &str,
        mode: u32,
    ) -> Result<Action, String> {
        let target = self.target(path);
        let action = match std::fs::read_to_string(&target) {
            Ok(old) if old == text => Action::Unchanged,
            Ok(_) if keep_existing => Action::Kept,
            Ok(_) => Action::Wrote,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Action::Wrote,
            Err(e) if keep_existing && target.exists() => {
                return Err(format!("cannot read {}: {e}", target.display()));
            }
            Err(_) => Action::Wrote,
        };
        let (verb, note) = match (&action, self.dry_run) {
            (Action::Wrote, false) => ("wrote", ""),
            (Action::Wrote, true) => ("would write", ""),
            (Action::Unchanged, _) => ("unchanged", ""),
            (Action::Kept, false) => ("kept", kept_note),
            (Action::Kept, true) => ("would keep", kept_note),
        };
        self.report
            .push(format!("{verb:<11} {}{note}", target.display()));
        if matches!(action, Action::Wrote) && !self.dry_run {
            write_atomically(&target, text.as_bytes(), mode)?;
        }
        Ok(action)
    }
}

const KEPT_NOTE: &str =
    " (exists: the robot's own, never overwritten; the new default is deploy/pipebot.toml)";

/// Writes through a temporary file and a rename, so a reader (or a running binary being
/// replaced) never sees half a file.
fn write_atomically(target: &Path, bytes: &[u8], mode: u32) -> Result<(), String> {
    use std::os::unix::fs::PermissionsExt;
    let dir = target.parent().unwrap_or(Path::new("/"));
    let hint = |e: &std::io::Error| {
        if e.kind() == std::io::ErrorKind::PermissionDenied {
            " (run install-service as root, or give --root DIR)"
        } else {
            ""
        }
    };
    std::fs::create_dir_all(dir)
        .map_err(|e| format!("cannot create {}: {e}{}", dir.display(), hint(&e)))?;
    let name = target
        .file_name()
        .map_or_else(|| "file".into(), |n| n.to_string_lossy().into_owned());
    let tmp = dir.join(format!(".{name}.pipebot-install"));
    let result = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.set_permissions(std::fs::Permissions::from_mode(mode))?;
        f.sync_all()?;
        std::fs::rename(&tmp, target)
    })();
    result.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        format!("cannot write {}: {e}{}", target.display(), hint(&e))
    })
}

/// The units' text with `bin` as the executable.
pub fn unit_with_bin(unit: &str, bin: &str) -> String {
    unit.lines()
        .map(|l| match l.strip_prefix("ExecStart=") {
            Some(rest) => match rest.strip_prefix(UNIT_BIN) {
                Some(args) => format!("ExecStart={bin}{args}"),
                None => l.to_owned(),
            },
            None => l.to_owned(),
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

/// A path systemd takes in ExecStart= without quoting or specifier escapes.
fn plain_path(p: &Path) -> Option<&str> {
    let s = p.to_str()?;
    (p.is_absolute()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._+-".contains(c)))
    .then_some(s)
}

/// The value of `key=` in a unit's text (its first occurrence).
pub fn unit_value<'a>(unit: &'a str, key: &str) -> Option<&'a str> {
    unit.lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix('='))
        .map(str::trim)
}

/// Runs `pipebot install-service`.
pub fn main(config: Option<&Path>, args: &InstallArgs) -> Result<ExitCode, Exit> {
    let text = install(config, args).map_err(|e| e.prefixed("install-service"))?;
    Ok(crate::output::exit_code(
        crate::output::text(&text),
        ExitCode::SUCCESS,
    ))
}

fn install(config: Option<&Path>, args: &InstallArgs) -> Result<String, Exit> {
    let root = args.root.clone().unwrap_or_else(|| PathBuf::from("/"));
    if !root.is_absolute() && args.root.is_some() {
        // Relative roots are fine for the files, but say where they went in full.
        return install(
            config,
            &InstallArgs {
                root: Some(
                    std::env::current_dir()
                        .map_err(|e| Exit::Failure(format!("current directory: {e}")))?
                        .join(&root),
                ),
                dry_run: args.dry_run,
                bin: args.bin.clone(),
            },
        );
    }
    let host = args.root.is_none();

    // The configuration to install: the given file (checked first) or the default.
    let config_text = match config {
        Some(path) => {
            pipebot_config::Config::load(Some(path)).map_err(|e| Exit::Usage(e.to_string()))?;
            std::fs::read_to_string(path)
                .map_err(|e| Exit::Usage(format!("{}: {e}", path.display())))?
        }
        None => DEFAULT_CONFIG.to_owned(),
    };

    let mut inst = Installer {
        root: root.clone(),
        dry_run: args.dry_run,
        report: Vec::new(),
    };

    // The executable the units start.
    let bin = match &args.bin {
        Some(b) => plain_path(b)
            .ok_or_else(|| {
                Exit::Usage(format!(
                    "--bin {}: expected an absolute path of letters, digits and /._+-",
                    b.display()
                ))
            })?
            .to_owned(),
        None => {
            let exe = std::env::current_exe()
                .map_err(|e| Exit::Failure(format!("cannot find this executable: {e}")))?;
            let daemon = exe.with_file_name(DAEMON_NAME);
            if !daemon.is_file() {
                return Err(Exit::Usage(format!(
                    "no {DAEMON_NAME} next to {}: build it (cargo build --release -p \
                     pipebot-daemon), or give --bin PATH",
                    exe.display()
                )));
            }
            let shown = daemon.display().to_string();
            let hidden = HIDDEN_BY_PROTECT_HOME.iter().any(|h| shown.starts_with(h));
            match plain_path(&daemon) {
                Some(p) if !hidden => p.to_owned(),
                _ => {
                    // ProtectHome= (or an awkward path) would keep systemd from starting it.
                    for (from, to) in [(&daemon, COPIED_BIN), (&exe, COPIED_TOOLS)] {
                        let target = inst.target(to);
                        let verb = if args.dry_run { "would copy" } else { "copied" };
                        inst.report.push(format!(
                            "{verb:<11} {} -> {} (ProtectHome= hides home directories from the service)",
                            from.display(),
                            target.display()
                        ));
                        if !args.dry_run {
                            let bytes = std::fs::read(from).map_err(|e| {
                                Exit::Failure(format!("cannot read {}: {e}", from.display()))
                            })?;
                            write_atomically(&target, &bytes, 0o755).map_err(Exit::Failure)?;
                        }
                    }
                    COPIED_BIN.to_owned()
                }
            }
        }
    };

    let io = Exit::Failure;
    inst.file(
        "/etc/systemd/system/pipebot.service",
        &unit_with_bin(SERVICE_UNIT, &bin),
        false,
        0o644,
    )
    .map_err(io)?;
    inst.file(
        "/etc/systemd/system/pipebot@.service",
        &unit_with_bin(TEMPLATE_UNIT, &bin),
        false,
        0o644,
    )
    .map_err(io)?;
    inst.file(
        "/etc/udev/rules.d/60-pipebot.rules",
        UDEV_RULE,
        false,
        0o644,
    )
    .map_err(io)?;
    inst.file("/usr/lib/sysusers.d/pipebot.conf", SYSUSERS, false, 0o644)
        .map_err(io)?;
    inst.file("/etc/pipebot/pipebot.toml", &config_text, true, 0o644)
        .map_err(io)?;
    for (name, text) in ROUTES {
        inst.file(&format!("/etc/pipebot/routes/{name}"), text, true, 0o644)
            .map_err(io)?;
    }

    // The configuration the service will read must load with this version, and its bus
    // must live in the unit's RuntimeDirectory, or the tools would not find it.
    let runtime = unit_value(SERVICE_UNIT, "RuntimeDirectory").unwrap_or("pipebot");
    let config_path = inst.target("/etc/pipebot/pipebot.toml");
    let check = if config_path.exists() {
        Some(config_path.clone())
    } else {
        config.map(Path::to_path_buf)
    };
    let mut notes = Vec::new();
    let service_config = match &check {
        Some(p) => match pipebot_config::Config::load_with_env(Some(p), Vec::new()) {
            Ok(l) => Some(l.config),
            Err(e) => {
                notes.push(format!(
                    "warning: {} does not load with this version of pipebot: {e}",
                    p.display()
                ));
                None
            }
        },
        None => {
            let mut c = pipebot_config::Config::default();
            c.bus.root = PathBuf::from(DEFAULT_BUS_ROOT);
            Some(c)
        }
    };
    let bus_root = service_config.as_ref().map(|c| c.bus.root.clone());
    // iceoryx2's own tools (`iox2`) read no pipebot setting: the service's bus in the file
    // they look for system-wide, unless another iceoryx2 user's is there.
    if let Some(c) = &service_config {
        let text = pipebot_daemon::run::bus_options(c, "iox2")
            .iceoryx2_toml()
            .map_err(|e| Exit::usage(format_args!("{e}")))?;
        inst.file_noting(
            ICEORYX2_CONFIG,
            &text,
            true,
            " (exists: another iceoryx2 configuration, left as it is; `iox2` sees pipebot's \
             bus with the root and prefix that `pipebot schema --iceoryx2` prints)",
            0o644,
        )
        .map_err(io)?;
    }
    if let Some(r) = bus_root
        && !r.starts_with(format!("/run/{runtime}"))
    {
        notes.push(format!(
            "warning: {} has bus.root = \"{}\", outside the unit's RuntimeDirectory \
             /run/{runtime}: under ProtectSystem=strict the daemon may not create it and tools \
             may not see it; set bus.root = \"/run/{runtime}/bus\"",
            config_path.display(),
            r.display()
        ));
    }

    // The user.
    if host && !args.dry_run {
        notes.push(create_user(&inst.shown("/usr/lib/sysusers.d/pipebot.conf")));
    } else if host {
        notes.push("would create the pipebot system user (systemd-sysusers)".to_owned());
    } else {
        notes.push(format!(
            "user pipebot: created on the target's next boot by systemd-sysusers (or now: \
             systemd-sysusers --root {}); the host's users were not touched",
            root.display()
        ));
    }

    let mut out = inst.report.join("\n");
    out.push('\n');
    for n in notes {
        out.push_str(&n);
        out.push('\n');
    }
    out.push_str(&format!("ExecStart runs {bin}\n"));
    let next = if host {
        "next:\n  systemctl daemon-reload\n  udevadm control --reload && udevadm trigger --subsystem-match=tty\n  systemctl enable --now pipebot\n  journalctl -u pipebot -f\n"
    } else {
        "next, on the target:\n  systemctl daemon-reload\n  udevadm control --reload && udevadm trigger --subsystem-match=tty\n  systemctl enable --now pipebot\n"
    };
    out.push_str(next);
    Ok(out)
}

/// Creates the `pipebot` user on this host: systemd-sysusers with the file just installed,
/// else useradd. Returns the line to print.
fn create_user(sysusers_file: &str) -> String {
    use std::process::Command;
    match Command::new("systemd-sysusers").arg(sysusers_file).output() {
        Ok(o) if o.status.success() => {
            "user pipebot: ensured by systemd-sysusers (system user, in dialout)".to_owned()
        }
        Ok(o) => format!(
            "warning: systemd-sysusers failed ({}): {}",
            o.status,
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(_) => {
            let exists = std::fs::read_to_string("/etc/passwd")
                .is_ok_and(|p| p.lines().any(|l| l.starts_with("pipebot:")));
            if exists {
                return "user pipebot: exists (no systemd-sysusers here to check its groups)"
                    .to_owned();
            }
            match Command::new("useradd")
                .args([
                    "--system",
                    "--user-group",
                    "--groups",
                    "dialout",
                    "--home-dir",
                    "/var/lib/pipebot",
                    "--no-create-home",
                    "--shell",
                    "/usr/sbin/nologin",
                    "pipebot",
                ])
                .output()
            {
                Ok(o) if o.status.success() => {
                    "user pipebot: created with useradd (system user, in dialout)".to_owned()
                }
                Ok(o) => format!(
                    "warning: useradd failed ({}): {}",
                    o.status,
                    String::from_utf8_lossy(&o.stderr).trim()
                ),
                Err(e) => format!(
                    "warning: neither systemd-sysusers nor useradd could run ({e}): create the \
                     pipebot system user in group dialout yourself"
                ),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_config_puts_the_bus_in_the_units_runtime_directory() {
        for unit in [SERVICE_UNIT, TEMPLATE_UNIT] {
            assert_eq!(unit_value(unit, "RuntimeDirectory"), Some("pipebot"));
            assert_eq!(unit_value(unit, "RuntimeDirectoryPreserve"), Some("yes"));
        }
        assert!(DEFAULT_CONFIG.contains(&format!("\nroot = \"{DEFAULT_BUS_ROOT}\"\n")));
        let route = DEFAULT_CONFIG
            .lines()
            .find_map(|l| l.strip_prefix("map = \""))
            .unwrap();
        assert!(route.starts_with("routes/default.toml\""), "{route}");
    }

    #[test]
    fn exec_start_gets_the_installed_binary() {
        let u = unit_with_bin(SERVICE_UNIT, "/opt/pb/bin/pipebotd");
        assert!(
            u.contains("\nExecStart=/opt/pb/bin/pipebotd --config /etc/pipebot/pipebot.toml\n")
        );
        let t = unit_with_bin(TEMPLATE_UNIT, "/opt/pb/bin/pipebotd");
        assert!(t.contains("pipebot.toml --only %I\n"), "{t}");
        assert!(!u.contains(UNIT_BIN) && !t.contains(UNIT_BIN));
        assert_eq!(plain_path(Path::new("relative/pipebot")), None);
        assert_eq!(plain_path(Path::new("/a b/pipebot")), None);
    }
}
