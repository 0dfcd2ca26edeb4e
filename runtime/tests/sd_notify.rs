//! The notify protocol against a socket standing in for systemd: READY once the components are
//! up, STATUS with the link, safety and mission state, WATCHDOG=1 while the control loop
//! ticks — and no more WATCHDOG=1 once it hangs (injected with
//! `sim.fault_hang_control_after_s`), STOPPING on SIGTERM.

use std::os::unix::net::UnixDatagram;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pipebot_system_tests::TestBus;

/// One datagram from the daemon and when it arrived.
struct Note {
    at: Instant,
    text: String,
}

fn receive_until(sock: &UnixDatagram, until: Instant, notes: &mut Vec<Note>) {
    let mut buf = [0u8; 4096];
    while Instant::now() < until {
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        if let Ok(n) = sock.recv(&mut buf) {
            notes.push(Note {
                at: Instant::now(),
                text: String::from_utf8_lossy(&buf[..n]).into_owned(),
            });
        }
    }
}

#[test]
fn the_systemd_watchdog_is_petted_while_the_control_loop_runs_and_not_once_it_hangs() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&path).unwrap();
    const HANG_AFTER_S: f64 = 5.0;
    let mut child = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .env_remove("WATCHDOG_PID")
        .envs(bus.pipebot_env())
        .env("NOTIFY_SOCKET", &path)
        .env("WATCHDOG_USEC", "400000")
        .env(
            "PIPEBOT__SIM__FAULT_HANG_CONTROL_AFTER_S",
            HANG_AFTER_S.to_string(),
        )
        .args(["run", "--sim"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let mut notes = Vec::new();
    receive_until(
        &sock,
        t0 + Duration::from_secs_f64(HANG_AFTER_S + 4.0),
        &mut notes,
    );
    // SIGTERM: the daemon says it is stopping.
    let term = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(term.success());
    receive_until(&sock, Instant::now() + Duration::from_secs(3), &mut notes);
    let _ = child.kill();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);

    let first = |needle: &str| notes.iter().position(|n| n.text.contains(needle));
    let ready = first("READY=1").unwrap_or_else(|| panic!("no READY=1:\n{stderr}"));
    let pets: Vec<&Note> = notes
        .iter()
        .filter(|n| n.text.contains("WATCHDOG=1"))
        .collect();
    assert!(
        pets.len() >= 5,
        "{} pets before the hang:\n{stderr}",
        pets.len()
    );
    assert!(
        notes
            .iter()
            .any(|n| n.text.contains("STATUS=link Up; safety Normal")),
        "STATUS lines: {:?}",
        notes
            .iter()
            .filter(|n| n.text.contains("STATUS="))
            .map(|n| n.text.as_str())
            .take(5)
            .collect::<Vec<_>>()
    );
    assert!(
        stderr.contains("loop hung: no longer petting the systemd watchdog"),
        "{stderr}"
    );
    // After the hang (the loop stops at HANG_AFTER_S after start; allow the start-up), the
    // pets stop for good: the last one comes before the end of the observation by far more
    // than the 200 ms petting period.
    let last_pet = pets.last().unwrap().at;
    let observed_until = t0 + Duration::from_secs_f64(HANG_AFTER_S + 4.0);
    assert!(
        observed_until.duration_since(last_pet) > Duration::from_secs(2),
        "pets went on until {:?} after start",
        last_pet.duration_since(t0)
    );
    assert!(ready < notes.len());
    assert!(first("STOPPING=1").is_some(), "no STOPPING=1:\n{stderr}");
}

/// A robot powered without its MCU: the configured port does not exist, yet the daemon says
/// READY=1 (so systemd does not restart-loop it), keeps petting the watchdog (the control
/// thread ticks with the link down) and keeps running until told to stop.
#[test]
fn ready_is_sent_without_the_mcu_and_the_daemon_keeps_running() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&path).unwrap();
    let missing = dir.path().join("no-such-mcu");
    let mut child = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .env_remove("WATCHDOG_PID")
        .envs(bus.pipebot_env())
        .env("PIPEBOT__LINK__PORT", &missing)
        .env("NOTIFY_SOCKET", &path)
        .env("WATCHDOG_USEC", "400000")
        .arg("run")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let mut notes = Vec::new();
    // READY within the start-up; then at least two more seconds of observation.
    while !notes.iter().any(|n: &Note| n.text.contains("READY=1"))
        && t0.elapsed() < Duration::from_secs(20)
    {
        receive_until(
            &sock,
            Instant::now() + Duration::from_millis(200),
            &mut notes,
        );
    }
    let ready_at = notes
        .iter()
        .find(|n| n.text.contains("READY=1"))
        .map(|n| n.at);
    receive_until(&sock, Instant::now() + Duration::from_secs(2), &mut notes);
    let still_running = child.try_wait().unwrap().is_none();
    let term = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(term.success());
    receive_until(&sock, Instant::now() + Duration::from_secs(2), &mut notes);
    let _ = child.kill();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);

    let ready_at = ready_at.unwrap_or_else(|| panic!("no READY=1 without the MCU:\n{stderr}"));
    assert!(
        still_running,
        "the daemon exited without its MCU:\n{stderr}"
    );
    let pets_after_ready = notes
        .iter()
        .filter(|n| n.at > ready_at && n.text.contains("WATCHDOG=1"))
        .count();
    // 2 s at one pet per 200 ms: about 10; the link being down must not stop them.
    assert!(
        pets_after_ready >= 5,
        "{pets_after_ready} pets with the link down:\n{stderr}"
    );
    assert!(
        notes
            .iter()
            .any(|n| n.text.contains("STATUS=link") && !n.text.contains("link Up")),
        "no STATUS with the link down: {:?}",
        notes
            .iter()
            .map(|n| n.text.as_str())
            .take(8)
            .collect::<Vec<_>>()
    );
    assert!(
        notes.iter().any(|n| n.text.contains("STOPPING=1")),
        "no STOPPING=1:\n{stderr}"
    );
}

/// A process without the driver thread or the watchdog (`pipebot@navigation`): its systemd
/// watchdog is guarded by the navigation loop, so a hung navigation (injected with
/// `sim.fault_component = "navigation"`, `sim.fault_hang_after_s`) stops the pets and systemd
/// would restart the process. Before the hang the pets come regularly.
#[test]
fn a_hung_navigation_process_stops_petting_the_systemd_watchdog() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&path).unwrap();
    const HANG_AFTER_S: f64 = 4.0;
    let mut child = Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .env_remove("WATCHDOG_PID")
        .envs(bus.pipebot_env())
        .env("NOTIFY_SOCKET", &path)
        .env("WATCHDOG_USEC", "400000")
        .env("PIPEBOT__SIM__FAULT_COMPONENT", "navigation")
        .env("PIPEBOT__SIM__FAULT_HANG_AFTER_S", HANG_AFTER_S.to_string())
        .args(["run", "--only", "navigation"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let mut notes = Vec::new();
    let observed_until = t0 + Duration::from_secs_f64(HANG_AFTER_S + 4.0);
    receive_until(&sock, observed_until, &mut notes);
    let term = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(term.success());
    receive_until(&sock, Instant::now() + Duration::from_secs(2), &mut notes);
    let _ = child.kill();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);

    let pets: Vec<&Note> = notes
        .iter()
        .filter(|n| n.text.contains("WATCHDOG=1"))
        .collect();
    // Up to the hang (4 s at one pet per 200 ms): about 20, however slow the start-up.
    assert!(
        pets.len() >= 5,
        "{} pets before the hang:\n{stderr}",
        pets.len()
    );
    assert!(
        stderr.contains("guarded=\"navigation ("),
        "the keeper does not say it guards navigation:\n{stderr}"
    );
    let hung_line = stderr
        .lines()
        .find(|l| l.contains("loop hung: no longer petting the systemd watchdog"))
        .unwrap_or_else(|| panic!("no hang reported:\n{stderr}"));
    assert!(hung_line.contains("navigation"), "{hung_line}");
    let last_pet = pets.last().unwrap().at;
    assert!(
        observed_until.duration_since(last_pet) > Duration::from_secs(2),
        "pets went on until {:?} after start:\n{stderr}",
        last_pet.duration_since(t0)
    );
    assert!(
        notes.iter().any(|n| n.text.contains("STOPPING=1")),
        "no STOPPING=1:\n{stderr}"
    );
}
