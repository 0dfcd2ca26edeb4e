//! I/O tests of `SerialLink` over real pseudo-terminal pairs: the test plays a minimal MCU on
//! the master side (Hello, heartbeat replies, a 200 Hz IMU stream), the link opens the slave
//! through a symlink, as it would open `/dev/pipebot-mcu`.

use std::collections::HashMap;
use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nix::poll::{PollFd, PollFlags, poll};
use nix::sys::termios::{SetArg, cfmakeraw, tcgetattr, tcsetattr};
use pipebot_config::LinkConfig;
use pipebot_link::{LinkError, LinkEvent, SerialLink, monotonic_ns, open_error};
use pipebot_msgs::LinkState;
use pipebot_wire::{
    Capabilities, Decoder, Direction, Frame, HeartbeatReply, Hello, ImuBurst, Message,
    PROTOCOL_VERSION, ResetCause, TimeBase, encode_to_buf,
};

/// What the fake MCU saw and sent.
#[derive(Debug, Default)]
struct McuLog {
    /// IMU burst index → host monotonic ns at which it was stamped.
    stamps: HashMap<u16, u64>,
    heartbeats: u32,
    hello_requests: u32,
    status_period_ms: Option<u16>,
}

struct FakeMcu {
    stop: Arc<AtomicBool>,
    log: Arc<Mutex<McuLog>>,
    thread: Option<JoinHandle<()>>,
}

impl FakeMcu {
    /// Stops the MCU and closes the master side of the pty.
    fn unplug(mut self) -> Arc<Mutex<McuLog>> {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
        self.log.clone()
    }
}

impl Drop for FakeMcu {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A pty pair in raw mode; returns the master, the slave (kept open by the test so the master
/// never sees a hangup before the link opens it) and the slave's path.
fn pty() -> (OwnedFd, OwnedFd, PathBuf) {
    let pty = nix::pty::openpty(None, None).expect("openpty");
    let mut t = tcgetattr(pty.slave.as_fd()).unwrap();
    cfmakeraw(&mut t);
    tcsetattr(pty.slave.as_fd(), SetArg::TCSANOW, &t).unwrap();
    let path = nix::unistd::ttyname(pty.slave.as_fd()).unwrap();
    (pty.master, pty.slave, path)
}

/// Points the symlink `link` at `target`, atomically.
fn point(link: &Path, target: &Path) {
    let tmp = link.with_extension("new");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp).unwrap();
    std::fs::rename(&tmp, link).unwrap();
}

/// Runs a minimal MCU on `master`: MCU clock 200 ppm fast, booted 3 s before; Hello every
/// 200 ms until it receives a valid frame and on HelloRequest; HeartbeatReply at once; an
/// ImuBurst every 5 ms once the host spoke. Every frame is written after its line time at
/// 1 Mbaud, as a UART would deliver it.
fn start_mcu(master: OwnedFd, boot_count: u32) -> FakeMcu {
    let stop = Arc::new(AtomicBool::new(false));
    let log = Arc::new(Mutex::new(McuLog::default()));
    let (stop2, log2) = (stop.clone(), log.clone());
    let thread = std::thread::spawn(move || {
        let mut port = File::from(master);
        let booted = Instant::now();
        let mcu_us = || (3_000_000.0 + booted.elapsed().as_nanos() as f64 / 1000.0 * 1.0002) as u32;
        let mut seq = 0u16;
        let mut send = |port: &mut File, time_us: u32, msg: Message| {
            let wire = encode_to_buf(&Frame::new(seq, time_us, msg)).unwrap();
            seq = seq.wrapping_add(1);
            std::thread::sleep(Duration::from_micros(10 * wire.len() as u64));
            port.write_all(&wire).unwrap();
        };
        let hello = Hello {
            protocol_version: PROTOCOL_VERSION,
            firmware_id: *b"fake-1\0\0",
            boot_count,
            capabilities: Capabilities::PERSISTENT_BOOT_COUNT,
            reset_cause: ResetCause::EXTERNAL,
        };
        let mut decoder = Decoder::accepting(Direction::HostToMcu);
        let mut host_spoke = false;
        let mut next_hello = Instant::now();
        let mut next_imu = Instant::now();
        let mut index = 0u16;
        let mut buf = [0u8; 512];
        let mut frames = Vec::new();
        while !stop2.load(Ordering::SeqCst) {
            let now = Instant::now();
            if !host_spoke && now >= next_hello {
                send(&mut port, mcu_us(), hello.into());
                next_hello = now + Duration::from_millis(200);
            }
            if host_spoke && now >= next_imu {
                let t = monotonic_ns();
                let stamp = mcu_us();
                log2.lock().unwrap().stamps.insert(index, t);
                let burst = ImuBurst {
                    index,
                    missed: 0,
                    data: [7; 16],
                };
                send(&mut port, stamp, burst.into());
                index = index.wrapping_add(1);
                next_imu += Duration::from_millis(5);
            }
            let readable = {
                let mut fds = [PollFd::new(port.as_fd(), PollFlags::POLLIN)];
                poll(&mut fds, 1u16).unwrap_or(0) > 0
            };
            if !readable {
                continue;
            }
            let n = match port.read(&mut buf) {
                Ok(n) => n,
                Err(_) => {
                    // No slave open (EIO): wait for the link.
                    std::thread::sleep(Duration::from_millis(1));
                    continue;
                }
            };
            let rx_time = mcu_us();
            decoder.push(&buf[..n], |r| frames.extend(r.ok()));
            for f in frames.drain(..) {
                host_spoke = true;
                match f.msg {
                    Message::HelloRequest(_) => {
                        log2.lock().unwrap().hello_requests += 1;
                        send(&mut port, mcu_us(), hello.into());
                    }
                    Message::Heartbeat(hb) => {
                        log2.lock().unwrap().heartbeats += 1;
                        let tx = mcu_us();
                        let reply = HeartbeatReply {
                            id: hb.id,
                            host_time_us: hb.host_time_us,
                            mcu_rx_time_us: rx_time,
                            mcu_tx_time_us: tx,
                        };
                        send(&mut port, tx, reply.into());
                    }
                    Message::StatusConfigure(s) => {
                        log2.lock().unwrap().status_period_ms = Some(s.period_ms);
                    }
                    _ => {}
                }
            }
        }
    });
    FakeMcu {
        stop,
        log,
        thread: Some(thread),
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Ev {
    Up {
        boot: u32,
        reset: bool,
    },
    Imu {
        index: u16,
        host_ns: u64,
        via_clock: u64,
    },
    Down(String),
}

fn config(port: &Path) -> LinkConfig {
    LinkConfig {
        port: port.to_str().unwrap().to_owned(),
        baud: 1_000_000,
        hello_timeout_ms: 2_000,
        reconnect_backoff_ms: 50,
        reconnect_backoff_max_ms: 400,
        heartbeat_hz: 20.0,
        status_hz: 10.0,
    }
}

/// Polls `link` in 5 ms steps (the RT loop's shape) until `done` or `timeout`.
fn run(
    link: &mut SerialLink,
    events: &mut Vec<Ev>,
    timeout: Duration,
    mut done: impl FnMut(&[Ev], &SerialLink) -> bool,
) -> bool {
    let end = Instant::now() + timeout;
    let mut deadline = Instant::now();
    while Instant::now() < end {
        deadline += Duration::from_millis(5);
        link.poll(deadline, &mut |ev, ctx| {
            events.push(match ev {
                LinkEvent::Up { hello, reset } => {
                    ctx.set_configured();
                    Ev::Up {
                        boot: hello.boot_count,
                        reset,
                    }
                }
                LinkEvent::Frame { frame, host_ns } => match frame.msg {
                    Message::ImuBurst(b) => Ev::Imu {
                        index: b.index,
                        host_ns,
                        via_clock: ctx.clock.host_ns(frame.time_us),
                    },
                    other => panic!("unexpected frame {other:?}"),
                },
                LinkEvent::Down { reason } => Ev::Down(reason.to_string()),
            });
        });
        if done(events, link) {
            return true;
        }
        if Instant::now() > deadline + Duration::from_millis(50) {
            deadline = Instant::now();
        }
    }
    false
}

fn imu_count(events: &[Ev]) -> usize {
    events
        .iter()
        .filter(|e| matches!(e, Ev::Imu { .. }))
        .count()
}

/// Largest |mapped − true| host time of the IMU frames after the first `skip`, ns.
fn max_time_error(events: &[Ev], log: &McuLog, skip: usize) -> u64 {
    let mut max = 0;
    for e in events
        .iter()
        .filter(|e| matches!(e, Ev::Imu { .. }))
        .skip(skip)
    {
        let Ev::Imu {
            index,
            host_ns,
            via_clock,
        } = e
        else {
            unreachable!()
        };
        assert_eq!(host_ns, via_clock, "event time and TimeBase disagree");
        let truth = log.stamps[index];
        max = max.max(host_ns.abs_diff(truth));
    }
    max
}

#[test]
fn comes_up_streams_with_host_times_survives_unplug_and_reconnects() {
    let dir = tempfile::tempdir().unwrap();
    let port = dir.path().join("pipebot-mcu");
    let (master, slave, slave_path) = pty();
    point(&port, &slave_path);
    let mcu = start_mcu(master, 11);
    let mut link = SerialLink::new(&config(&port)).unwrap();
    let mut events = Vec::new();

    // 1. Up, then one second of stream with heartbeats.
    let up = run(&mut link, &mut events, Duration::from_secs(5), |ev, l| {
        imu_count(ev) >= 200 && l.core().counters().heartbeat_replies >= 15
    });
    assert!(
        up,
        "link did not come up: {:?} {:?}",
        link.last_error(),
        link.stats()
    );
    assert_eq!(
        events[0],
        Ev::Up {
            boot: 11,
            reset: false
        }
    );
    assert_eq!(link.state(), LinkState::Up);
    let stats = link.stats();
    assert!(
        stats.rtt_ns > 0 && stats.rtt_ns < 100_000_000,
        "rtt {} ns",
        stats.rtt_ns
    );
    assert!(stats.frames_ok >= 200);
    assert_eq!(stats.boot_counter, 11);
    assert_eq!(
        stats.crc_errors + stats.cobs_errors + stats.length_errors,
        0
    );
    assert!(stats.bytes_tx > 0 && stats.frames_tx >= 15);
    let sorted: Vec<u16> = events
        .iter()
        .filter_map(|e| match e {
            Ev::Imu { index, .. } => Some(*index),
            _ => None,
        })
        .collect();
    assert!(
        sorted.windows(2).all(|w| w[1] == w[0] + 1),
        "frames lost or reordered"
    );
    {
        let log = mcu.log.lock().unwrap();
        assert_eq!(log.status_period_ms, Some(100));
        assert!(log.heartbeats >= 15);
        let err = max_time_error(&events, &log, 100);
        eprintln!(
            "pty: rtt {} µs, drift {:.0} ppb (truth 200000), max host-time error {} µs",
            stats.rtt_ns / 1000,
            stats.clock_drift_ppb,
            err / 1000
        );
        // Scheduling on a shared test machine adds ms-scale jitter; the µs-level accuracy is
        // the unit tests' business.
        assert!(err < 2_000_000, "host time error {err} ns");
    }

    // 2. The port is exclusive: a second link gets a clear "busy" error.
    let mut other = SerialLink::new(&config(&port)).unwrap();
    other.poll(Instant::now() + Duration::from_millis(20), &mut |_, _| {});
    let busy = other
        .last_error()
        .map(ToString::to_string)
        .unwrap_or_default();
    assert!(busy.contains("in use by another process"), "{busy}");
    drop(other);

    // 3. Unplug: the master closes, the link reports Down with a reason.
    let log1 = mcu.unplug();
    drop(slave);
    let n_before = events.len();
    let down = run(&mut link, &mut events, Duration::from_secs(3), |ev, _| {
        ev.iter().any(|e| matches!(e, Ev::Down(_)))
    });
    assert!(down, "no Down event");
    let reason = events[n_before..]
        .iter()
        .find_map(|e| match e {
            Ev::Down(r) => Some(r.clone()),
            _ => None,
        })
        .unwrap();
    assert!(
        reason.contains(port.to_str().unwrap()) && reason.contains("went away"),
        "{reason}"
    );
    assert_eq!(link.state(), LinkState::Down);
    drop(log1);

    // 4. A new device appears at the same path (e.g. replugged): reconnect, new handshake.
    std::thread::sleep(Duration::from_millis(100));
    let (master2, _slave2, slave_path2) = pty();
    point(&port, &slave_path2);
    let mcu2 = start_mcu(master2, 12);
    let n_before = events.len();
    let again = run(&mut link, &mut events, Duration::from_secs(5), |ev, _| {
        imu_count(&ev[n_before..]) >= 50
    });
    assert!(
        again,
        "no reconnect: {:?} {:?}",
        link.last_error(),
        link.stats()
    );
    assert_eq!(
        events[n_before],
        Ev::Up {
            boot: 12,
            reset: true
        }
    );
    let stats = link.stats();
    assert_eq!(stats.reconnects, 1);
    assert_eq!(stats.mcu_resets, 1);
    assert_eq!(stats.boot_counter, 12);
    assert_eq!(link.state(), LinkState::Up);
    assert!(link.last_error().is_none());
    assert_eq!(
        events.iter().filter(|e| matches!(e, Ev::Down(_))).count(),
        1
    );
    drop(mcu2);
}

#[test]
fn missing_port_gives_one_clear_message_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let port = dir.path().join("no-such-mcu");
    let mut link = SerialLink::new(&config(&port)).unwrap();
    let mut events = Vec::new();
    run(
        &mut link,
        &mut events,
        Duration::from_millis(300),
        |_, _| false,
    );
    assert!(events.is_empty());
    assert_eq!(link.state(), LinkState::Down);
    let err = link.last_error().expect("an error").clone();
    assert_eq!(
        err,
        LinkError::PortNotFound {
            port: port.to_str().unwrap().to_owned()
        }
    );
    assert_eq!(
        err.to_string(),
        format!(
            "serial port {} not found: is the MCU plugged in? (the udev rule in deploy/ names it \
             /dev/pipebot-mcu; check `ls /dev/ttyACM*`)",
            port.display()
        )
    );
    // An absent path is looked for (a stat every 50 ms), never opened, and the backoff does
    // not grow: it is for a port that exists but fails to open.
    assert!(link.port_absent());
    let c = link.core().counters();
    assert!(c.port_probes >= 2, "{c:?}");
    assert_eq!(c.open_attempts, 0, "{c:?}");
    assert_eq!(link.backoff(), Duration::from_millis(50));
}

#[test]
fn a_port_that_exists_but_fails_to_open_is_retried_with_a_growing_backoff() {
    let dir = tempfile::tempdir().unwrap();
    // A regular file: it opens, but it is no tty.
    let port = dir.path().join("not-a-tty");
    File::create(&port).unwrap();
    let mut link = SerialLink::new(&config(&port)).unwrap();
    let mut events = Vec::new();
    let capped = run(&mut link, &mut events, Duration::from_secs(5), |_, l| {
        l.backoff() == Duration::from_millis(400)
    });
    assert!(capped, "{:?}", link.backoff());
    assert!(events.is_empty());
    assert!(!link.port_absent());
    let err = link
        .last_error()
        .map(ToString::to_string)
        .unwrap_or_default();
    assert!(
        err.starts_with(&format!("cannot open serial port {}", port.display())),
        "{err}"
    );
    // Opens at 0, 50 and 150 ms; the next wait is capped at 400 ms.
    assert_eq!(link.backoff(), Duration::from_millis(400));
    let attempts = link.core().counters().open_attempts;
    assert_eq!(attempts, 3, "{attempts} opens");
}

#[test]
fn a_port_back_after_a_long_backoff_is_opened_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let port = dir.path().join("pipebot-mcu");
    // Something that cannot be opened first, until the backoff reaches its 4 s cap.
    File::create(&port).unwrap();
    let mut cfg = config(&port);
    cfg.reconnect_backoff_ms = 250;
    cfg.reconnect_backoff_max_ms = 4_000;
    let mut link = SerialLink::new(&cfg).unwrap();
    let mut events = Vec::new();
    let capped = run(&mut link, &mut events, Duration::from_secs(10), |_, l| {
        l.backoff() == Duration::from_secs(4)
    });
    assert!(capped, "{:?}", link.backoff());
    // It goes away during the 4 s wait (unplugged), and comes back as the MCU's port.
    std::fs::remove_file(&port).unwrap();
    let gone = run(&mut link, &mut events, Duration::from_secs(3), |_, l| {
        l.port_absent()
    });
    assert!(
        gone,
        "the port's absence was not noticed during the backoff"
    );
    let (master, _slave, slave_path) = pty();
    let appeared_ns = monotonic_ns();
    point(&port, &slave_path);
    let mcu = start_mcu(master, 5);
    let streaming = run(&mut link, &mut events, Duration::from_secs(10), |ev, _| {
        imu_count(ev) >= 20
    });
    assert!(streaming, "{:?} {:?}", link.last_error(), link.stats());
    let c = *link.core().counters();
    // Judged on the link's own stamps: opened within a probe period (plus scheduling) of the
    // path's return, not after the 4 s backoff.
    let open_after = c.opened_ns - appeared_ns;
    eprintln!(
        "port opened {} ms after it appeared",
        open_after / 1_000_000
    );
    assert!(open_after < 1_000_000_000, "opened {open_after} ns after");
    assert!(c.port_returned_ns >= appeared_ns && c.port_returned_ns <= c.opened_ns);
    assert_eq!(c.port_returns, 1);
    assert_eq!(
        link.backoff(),
        Duration::from_millis(250),
        "backoff starts over"
    );
    drop(mcu);
}

#[test]
fn permission_denied_names_the_port_and_the_fix() {
    let expected = |port: &str| {
        format!(
            "no permission to open {port}: add the daemon's user to the dialout group \
             (`sudo usermod -aG dialout pipebot`) or install the udev rule from deploy/"
        )
    };
    // The classification and wording, independent of who runs the test.
    let e = tokio_serial::Error::new(
        tokio_serial::ErrorKind::Io(std::io::ErrorKind::PermissionDenied),
        "Permission denied",
    );
    assert_eq!(
        open_error("/dev/ttyACM0", 1_000_000, &e).to_string(),
        expected("/dev/ttyACM0")
    );

    let dir = tempfile::tempdir().unwrap();
    let port = dir.path().join("locked-mcu");
    File::create(&port).unwrap();
    std::fs::set_permissions(&port, std::os::unix::fs::PermissionsExt::from_mode(0o000)).unwrap();
    if File::open(&port).is_ok() {
        eprintln!(
            "NOTICE: running with permission checks bypassed (root?): the end-to-end \
             permission case is skipped; the message formatting was tested directly"
        );
        return;
    }
    let mut link = SerialLink::new(&config(&port)).unwrap();
    link.poll(Instant::now() + Duration::from_millis(20), &mut |_, _| {});
    assert_eq!(
        link.last_error().map(ToString::to_string),
        Some(expected(port.to_str().unwrap()))
    );
}

#[test]
fn no_hello_on_a_silent_port_is_reported_and_the_link_keeps_asking() {
    let dir = tempfile::tempdir().unwrap();
    let port = dir.path().join("silent-mcu");
    let (master, _slave, slave_path) = pty();
    point(&port, &slave_path);
    let mut cfg = config(&port);
    cfg.hello_timeout_ms = 700;
    let mut link = SerialLink::new(&cfg).unwrap();
    let mut events = Vec::new();
    run(
        &mut link,
        &mut events,
        Duration::from_millis(1300),
        |_, _| false,
    );
    assert!(events.is_empty());
    assert_eq!(link.state(), LinkState::Handshake);
    let err = link
        .last_error()
        .map(ToString::to_string)
        .unwrap_or_default();
    assert!(
        err.starts_with(&format!(
            "no hello from the MCU on {} within 700 ms (wrong baud? firmware not flashed?)",
            port.display()
        )),
        "{err}"
    );
    // HelloRequests went out after 600 ms and every 500 ms: 600 and 1100 ms.
    let mut buf = [0u8; 256];
    let mut m = File::from(master);
    let mut fds = [PollFd::new(m.as_fd(), PollFlags::POLLIN)];
    assert!(poll(&mut fds, 100u16).unwrap() > 0);
    let n = m.read(&mut buf).unwrap();
    let mut decoder = Decoder::accepting(Direction::HostToMcu);
    let mut types = Vec::new();
    decoder.push(&buf[..n], |r| types.push(r.unwrap().msg_type()));
    assert_eq!(types, [pipebot_wire::MessageType::HelloRequest; 2]);
    assert_eq!(link.core().counters().hello_requests, 2);
}

#[test]
fn the_link_can_move_to_the_real_time_thread() {
    fn send<T: Send>() {}
    send::<SerialLink>();
    send::<pipebot_link::LinkCore>();
}
