//! Real-time schedule accuracy of the virtual MCU behind its pty (the target: "within
//! 1 ms at p99"). A host opens the slave, starts every stream (IMU bursts every 5 ms, encoders every
//! 5 ms, sonar, status), sends `MotorSet` every 5 ms, and reads and decodes everything for
//! 20 s (5 s with `PIPEBOT_BENCH_QUICK=1`). Printed: the core thread's wake-up lateness
//! (`VirtualMcu::schedule_lateness`), the IMU burst spacing in MCU time (header `time_us`)
//! and the wall-clock arrival jitter of the bursts at the host.

use std::fs::OpenOptions;
use std::io::{ErrorKind, Read, Write};
use std::os::fd::AsFd;
use std::os::unix::fs::OpenOptionsExt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use nix::fcntl::OFlag;
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use pipebot_vmcu::{SimplePlant, VirtualMcu, VmcuConfig};
use pipebot_wire::{
    Decoder, Direction, EncoderConfigure, Frame, ImuStreamStart, Message, MessageType,
    MotorCommand, MotorMode, MotorSet, SonarConfigure, StatusConfigure, encode_to_buf,
};

const IMU_PERIOD_US: u32 = 5000;

fn main() {
    let quick = std::env::var_os("PIPEBOT_BENCH_QUICK").is_some_and(|v| v != "0");
    let run = Duration::from_secs(if quick { 5 } else { 20 });

    let config = pipebot_config::Config::default();
    let vmcu = VirtualMcu::spawn(
        VmcuConfig::from_config(&config),
        SimplePlant::boxed_from_config(&config),
    )
    .expect("spawn the virtual MCU");
    let file = Arc::new(
        OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags((OFlag::O_NOCTTY | OFlag::O_NONBLOCK).bits())
            .open(vmcu.port_path())
            .expect("open the pty slave"),
    );

    // Reader: decode everything, stamp each frame's arrival.
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = crossbeam::channel::unbounded::<(Instant, Frame)>();
    let reader = {
        let (file, stop) = (file.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut dec = Decoder::accepting(Direction::McuToHost);
            let mut buf = [0u8; 4096];
            while !stop.load(Ordering::Relaxed) {
                let mut fds = [PollFd::new(file.as_fd(), PollFlags::POLLIN)];
                if poll(&mut fds, PollTimeout::from(20u16)).is_err() {
                    continue;
                }
                let ev = fds[0].revents().unwrap_or(PollFlags::empty());
                if ev.intersects(PollFlags::POLLHUP | PollFlags::POLLERR) {
                    return dec.stats().rejected();
                }
                if !ev.contains(PollFlags::POLLIN) {
                    continue;
                }
                match (&*file).read(&mut buf) {
                    Ok(0) => break,
                    Ok(n) => {
                        let at = Instant::now();
                        dec.push(&buf[..n], |r| {
                            if let Ok(f) = r {
                                let _ = tx.send((at, f));
                            }
                        });
                    }
                    Err(e) if e.kind() == ErrorKind::WouldBlock => {}
                    Err(_) => break,
                }
            }
            dec.stats().rejected()
        })
    };

    let mut seq = 0u16;
    let mut send = |msg: Message| {
        let bytes = encode_to_buf(&Frame::new(seq, 0, msg)).expect("encode");
        seq = seq.wrapping_add(1);
        let mut b = bytes.as_bytes();
        while !b.is_empty() {
            match (&*file).write(b) {
                Ok(n) => b = &b[n..],
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    std::thread::sleep(Duration::from_micros(200));
                }
                Err(e) => panic!("write to the MCU: {e}"),
            }
        }
    };

    // Boot: wait for Hello (frames in the boot window are swallowed).
    let hello_by = Instant::now() + Duration::from_secs(5);
    loop {
        let left = hello_by
            .checked_duration_since(Instant::now())
            .expect("no Hello from the virtual MCU");
        if let Ok((_, f)) = rx.recv_timeout(left)
            && f.msg_type() == MessageType::Hello
        {
            break;
        }
    }
    let before = vmcu.schedule_lateness();

    send(StatusConfigure { period_ms: 50 }.into());
    send(EncoderConfigure { period_ms: 5 }.into());
    send(
        SonarConfigure {
            enabled: true,
            period_ms: 60,
            echo_timeout_us: 38_000,
        }
        .into(),
    );
    send(
        ImuStreamStart {
            addr: config.imu.i2c_address,
            start_reg: 0x0C,
            len: 16,
            period_us: IMU_PERIOD_US,
        }
        .into(),
    );
    let start = Instant::now();
    let mut next = start;
    let mut k = 0u32;
    while next < start + run {
        let duty = (6000.0 * (f64::from(k) * 0.01).sin()) as i16;
        send(
            MotorSet {
                motors: [MotorCommand {
                    mode: MotorMode::Drive,
                    duty,
                }; 3],
            }
            .into(),
        );
        k += 1;
        next += Duration::from_millis(5);
        if let Some(d) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(d);
        }
    }
    let lateness = vmcu.schedule_lateness();
    let stats = vmcu.stats();
    stop.store(true, Ordering::Relaxed);
    let rejected = reader.join().expect("reader");
    vmcu.stop();

    // IMU bursts: spacing in MCU time (header stamps) and at the host (arrival).
    let frames: Vec<(Instant, Frame)> = rx.try_iter().collect();
    let bursts: Vec<&(Instant, Frame)> = frames
        .iter()
        .filter(|(_, f)| matches!(f.msg, Message::ImuBurst(_)))
        .collect();
    let mut mcu_dev = Histogram::<u64>::new(3).expect("histogram");
    let mut wall_dev = Histogram::<u64>::new(3).expect("histogram");
    for w in bursts.windows(2) {
        let dt_mcu = i64::from(w[1].1.time_us.wrapping_sub(w[0].1.time_us));
        mcu_dev
            .record((dt_mcu - i64::from(IMU_PERIOD_US)).unsigned_abs())
            .ok();
        let dt_ns = w[1].0.duration_since(w[0].0).as_nanos() as i64;
        wall_dev
            .record((dt_ns - i64::from(IMU_PERIOD_US) * 1000).unsigned_abs())
            .ok();
    }
    let count = |t: MessageType| frames.iter().filter(|(_, f)| f.msg_type() == t).count();

    println!("virtual MCU schedule, {} s of streaming", run.as_secs());
    println!(
        "  frames received: {} (ImuBurst {}, EncoderCounts {}, SonarEcho {}, Status {}), \
         decoder rejects {rejected}",
        frames.len(),
        bursts.len(),
        count(MessageType::EncoderCounts),
        count(MessageType::SonarEcho),
        count(MessageType::Status),
    );
    println!(
        "  MCU: frames sent {}, delivered {}, tx overflows {}, IMU slots missed {}, \
         motor sets {}, motor timeouts {}",
        stats.frames_sent,
        stats.frames_delivered,
        stats.tx_overflows,
        stats.imu_missed,
        stats.motor_sets,
        stats.motor_timeouts,
    );
    println!(
        "  core wake-up lateness: {} wake-ups (boot: {}), p50 {:.1} µs, p99 {:.1} µs, \
         p99.9 {:.1} µs, max {:.1} µs",
        lateness.count,
        before.count,
        lateness.p50_us,
        lateness.p99_us,
        lateness.p999_us,
        lateness.max_us,
    );
    println!(
        "  IMU burst spacing − {IMU_PERIOD_US} µs, MCU time: p99 {} µs, max {} µs",
        mcu_dev.value_at_quantile(0.99),
        mcu_dev.max(),
    );
    println!(
        "  IMU burst arrival jitter (|Δt − {IMU_PERIOD_US} µs|, wall clock): p50 {:.1} µs, \
         p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
        wall_dev.value_at_quantile(0.5) as f64 / 1000.0,
        wall_dev.value_at_quantile(0.99) as f64 / 1000.0,
        wall_dev.value_at_quantile(0.999) as f64 / 1000.0,
        wall_dev.max() as f64 / 1000.0,
    );
    let verdict = if lateness.p99_us <= 1000.0 {
        "within"
    } else {
        "OUTSIDE"
    };
    println!("  p99 lateness {verdict} the 1 ms budget");
}
