//! The pty pair, the udev-style symlink, and the thread that reads the host's bytes.

use std::fs::File;
use std::io::{self, PipeWriter, Read};
use std::os::fd::AsFd;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Instant;

use crossbeam::channel::Sender;
use nix::errno::Errno;
use nix::fcntl::{FcntlArg, OFlag, fcntl};
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use pipebot_wire::{Decoder, Direction};

use crate::logs::{Shared, add_stats};
use crate::runner::CoreMsg;

/// How often the reader looks for a host while none has the slave open, ms.
const ATTACH_POLL_MS: u16 = 10;

/// A fresh pty pair: the master (raw, non-blocking) and the slave's path. The slave fd is closed
/// again, so the master reports a hangup until a host opens the path.
pub(crate) fn open_pty() -> io::Result<(Arc<File>, PathBuf)> {
    let pty = nix::pty::openpty(None, None)?;
    for fd in [&pty.slave, &pty.master] {
        let mut t = tcgetattr(fd)?;
        cfmakeraw(&mut t);
        tcsetattr(fd, SetArg::TCSANOW, &t)?;
    }
    let path = nix::unistd::ttyname(&pty.slave)?;
    let flags = OFlag::from_bits_truncate(fcntl(&pty.master, FcntlArg::F_GETFL)?);
    fcntl(&pty.master, FcntlArg::F_SETFL(flags | OFlag::O_NONBLOCK))?;
    // Not inherited by child processes: a child holding the master open would keep the port
    // alive after an unplug (the daemon would never see the hang-up).
    fcntl(
        &pty.master,
        FcntlArg::F_SETFD(nix::fcntl::FdFlag::FD_CLOEXEC),
    )?;
    drop(pty.slave);
    Ok((Arc::new(File::from(pty.master)), path))
}

/// Points `link` at `target`, atomically replacing whatever `link` was.
pub(crate) fn point_symlink(link: &Path, target: &Path) -> io::Result<()> {
    let name = link
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "link path has no file name"))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".vmcu-{}.tmp", std::process::id()));
    let tmp = link.with_file_name(tmp_name);
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp)?;
    std::fs::rename(&tmp, link)
}

/// Removes `link` if it still points at `target` (as udev removes a vanished device's link).
pub(crate) fn remove_symlink_if(link: &Path, target: &Path) {
    if std::fs::read_link(link).is_ok_and(|t| t == target) {
        let _ = std::fs::remove_file(link);
    }
}

/// The reader thread of one pty; dropping the wake pipe stops it.
pub(crate) struct Reader {
    wake: Option<PipeWriter>,
    handle: Option<JoinHandle<()>>,
}

impl Reader {
    /// Starts reading `master`; frames, errors and attach changes go to the core tagged `generation`.
    pub(crate) fn spawn(
        master: Arc<File>,
        generation: u64,
        core: Sender<CoreMsg>,
        shared: Arc<Mutex<Shared>>,
    ) -> io::Result<Self> {
        let (wake_rx, wake_tx) = io::pipe()?;
        let handle = std::thread::Builder::new()
            .name("vmcu-rx".into())
            .spawn(move || read_loop(&master, &wake_rx, generation, &core, &shared))?;
        Ok(Self {
            wake: Some(wake_tx),
            handle: Some(handle),
        })
    }

    /// Stops the thread and waits for it (its reference to the master is dropped).
    pub(crate) fn stop(&mut self) {
        self.wake.take();
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl Drop for Reader {
    fn drop(&mut self) {
        self.stop();
    }
}

fn read_loop(
    master: &File,
    wake: &io::PipeReader,
    generation: u64,
    core: &Sender<CoreMsg>,
    shared: &Mutex<Shared>,
) {
    let mut decoder = Decoder::accepting(Direction::HostToMcu);
    let mut attached = false;
    let mut buf = [0u8; 1024];
    let set_attached = |attached: bool| {
        if let Ok(mut sh) = shared.lock() {
            sh.stats.host_attached = attached;
        }
        core.send(CoreMsg::Attached {
            generation,
            attached,
        })
        .is_ok()
    };
    loop {
        let timeout = if attached {
            PollTimeout::NONE
        } else {
            PollTimeout::ZERO
        };
        let mut fds = [
            PollFd::new(master.as_fd(), PollFlags::POLLIN),
            PollFd::new(wake.as_fd(), PollFlags::POLLIN),
        ];
        match poll(&mut fds, timeout) {
            Ok(_) => {}
            Err(Errno::EINTR) => continue,
            Err(e) => {
                tracing::warn!("virtual MCU: poll on the pty failed: {e}");
                return;
            }
        }
        let m = fds[0].revents().unwrap_or(PollFlags::empty());
        if !fds[1].revents().unwrap_or(PollFlags::empty()).is_empty() {
            return; // woken: stop
        }
        let mut hangup = m.intersects(PollFlags::POLLHUP | PollFlags::POLLERR);
        let mut n = 0;
        if !hangup && m.contains(PollFlags::POLLIN) {
            match (&*master).read(&mut buf) {
                Ok(0) => hangup = true,
                Ok(k) => n = k,
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
                    ) => {}
                Err(_) => hangup = true, // EIO: the host closed the slave
            }
        }
        if hangup {
            if attached {
                attached = false;
                decoder.clear();
                if !set_attached(false) {
                    return;
                }
            }
            // Nobody has the slave open: look again shortly (poll would report HUP at once).
            let mut w = [PollFd::new(wake.as_fd(), PollFlags::POLLIN)];
            match poll(&mut w, PollTimeout::from(ATTACH_POLL_MS)) {
                Ok(0) | Err(Errno::EINTR) => continue,
                _ => return,
            }
        }
        if !attached {
            attached = true;
            if !set_attached(true) {
                return;
            }
        }
        if n == 0 {
            continue;
        }
        let at = Instant::now();
        let mut results = Vec::new();
        decoder.push(&buf[..n], |r| results.push(r));
        if let Ok(mut sh) = shared.lock() {
            add_stats(&mut sh.stats.rx, decoder.stats());
        }
        decoder.reset_stats();
        for result in results {
            if core
                .send(CoreMsg::Rx {
                    generation,
                    at,
                    result,
                })
                .is_err()
            {
                return;
            }
        }
    }
}
