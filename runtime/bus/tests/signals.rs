//! A signal delivered to a thread asleep in [`pipebot_bus::Subscriber::wait`] (a debugger or
//! strace attaching, job control's SIGSTOP/SIGCONT, a handler for another purpose) is a
//! spurious wake-up, not an error: iceoryx2 reports it as `InterruptSignal`, which once failed
//! the navigation component three times in a row and took the daemon down.

use std::os::unix::thread::JoinHandleExt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nix::sys::pthread::pthread_kill;
use nix::sys::signal::Signal;
use pipebot_bus::{Bus, BusOptions};
use pipebot_msgs::topics;

#[test]
fn a_signal_during_a_wait_is_a_spurious_wake_up() {
    let dir = tempfile::tempdir().unwrap();
    let opts = BusOptions {
        root: Some(dir.path().join("bus")),
        prefix: Some(format!("pbsig{}_", std::process::id())),
        ..BusOptions::new("waiter")
    };
    // A handler, so that the signal interrupts the sleep instead of ending the process.
    let caught = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register(signal_hook::consts::SIGUSR1, caught.clone()).unwrap();

    let waiting = Arc::new(AtomicBool::new(false));
    let flag = waiting.clone();
    let handle = std::thread::spawn(move || {
        let bus = Bus::open(&opts).unwrap();
        let mut wheels = bus.subscriber_with_wakeup(&topics::WHEELS).unwrap();
        flag.store(true, Ordering::SeqCst);
        // Long enough that only the signal can end it within the test.
        wheels.wait(Duration::from_secs(120))
    });
    let thread = handle.as_pthread_t();
    let t0 = Instant::now();
    // Signal until the wait has returned (the first signals may come before it sleeps).
    while !handle.is_finished() && t0.elapsed() < Duration::from_secs(30) {
        if waiting.load(Ordering::SeqCst) {
            pthread_kill(thread, Signal::SIGUSR1).unwrap();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        handle.is_finished(),
        "the signal did not end the wait (the test cannot tell a spurious wake-up then)"
    );
    assert!(caught.load(Ordering::SeqCst), "the signal was delivered");
    let woken = handle.join().unwrap();
    assert!(
        matches!(woken, Ok(false)),
        "a signal must be a spurious wake-up (Ok(false)), got {woken:?}"
    );
}
