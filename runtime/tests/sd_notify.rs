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
