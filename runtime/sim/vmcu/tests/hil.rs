//! Hardware-in-the-loop tests of the virtual MCU: a host opens the pty slave with plain std
//! and nix calls and speaks the wire protocol with `pipebot_wire`. Timing is judged from the
//! MCU's own time stamps, never from the wall clock (except the pacing bound).

use std::collections::HashSet;
use std::fs::{File, OpenOptions};
use std::io::{ErrorKind, Read, Write};
use std::os::fd::AsFd;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, unbounded};
use nix::fcntl::OFlag;
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use pipebot_vmcu::{
    Bmi160Params, MotorSource, Plant, SimplePlant, SimplePlantParams, VirtualMcu, VmcuConfig,
};
use pipebot_wire::{
    Capabilities, Decoder, DecoderStats, Direction, EncoderConfigure, Faults, Frame, Heartbeat,
    Hello, HelloRequest, I2cRead, I2cReadReply, I2cStatus, I2cWrite, I2cWriteReply, ImuStreamStart,
    ImuStreamStop, McuClock, Message, MessageType, MotorCommand, MotorMode, MotorSet, NackCode,
    PROTOCOL_VERSION, ResetCause, SonarConfigure, SonarStatus, Status, StatusConfigure, encode_raw,
    encode_to_buf,
};

const START: u32 = 4_000_000_000;

// ---------------------------------------------------------------------------------------------
// A minimal host.

struct Rx {
    at: Instant,
    frame: Frame,
}

struct Host {
    file: Arc<File>,
    rx: Receiver<Rx>,
    hup: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
    stats: Arc<Mutex<DecoderStats>>,
    thread: Option<JoinHandle<()>>,
    seq: u16,
    tag: u8,
}

impl Host {
    fn open(path: &Path) -> Self {
        let file = Arc::new(
            OpenOptions::new()
                .read(true)
                .write(true)
                .custom_flags((OFlag::O_NOCTTY | OFlag::O_NONBLOCK).bits())
                .open(path)
                .unwrap_or_else(|e| panic!("open {}: {e}", path.display())),
        );
        let (tx, rx) = unbounded();
        let hup = Arc::new(AtomicBool::new(false));
        let stop = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(Mutex::new(DecoderStats::default()));
        let thread = {
            let (file, hup, stop, stats) = (file.clone(), hup.clone(), stop.clone(), stats.clone());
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
                        hup.store(true, Ordering::Relaxed);
                        return;
                    }
                    if !ev.contains(PollFlags::POLLIN) {
                        continue;
                    }
                    match (&*file).read(&mut buf) {
                        Ok(0) => {
                            hup.store(true, Ordering::Relaxed);
                            return;
                        }
                        Ok(n) => {
                            let at = Instant::now();
                            dec.push(&buf[..n], |r| {
                                if let Ok(frame) = r {
                                    let _ = tx.send(Rx { at, frame });
                                }
                            });
                            *stats.lock().unwrap() = *dec.stats();
                        }
                        Err(e) if e.kind() == ErrorKind::WouldBlock => {}
                        Err(_) => {
                            hup.store(true, Ordering::Relaxed);
                            return;
                        }
                    }
                }
            })
        };
        Self {
            file,
            rx,
            hup,
            stop,
            stats,
            thread: Some(thread),
            seq: 0,
            tag: 0,
        }
    }

    fn write_raw(&self, mut bytes: &[u8]) {
        let deadline = Instant::now() + Duration::from_secs(2);
        while !bytes.is_empty() {
            match (&*self.file).write(bytes) {
                Ok(n) => bytes = &bytes[n..],
                Err(e) if e.kind() == ErrorKind::WouldBlock && Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(1));
                }
                Err(e) => panic!("write to the MCU: {e}"),
            }
        }
    }

    fn wire(&mut self, msg: impl Into<Message>) -> Vec<u8> {
        let f = Frame::new(self.seq, 0, msg);
        self.seq = self.seq.wrapping_add(1);
        encode_to_buf(&f).unwrap().to_vec()
    }

    fn send(&mut self, msg: impl Into<Message>) {
        let w = self.wire(msg);
        self.write_raw(&w);
    }

    /// Sends several messages in one write (they arrive at the same MCU instant).
    fn send_batch(&mut self, msgs: &[Message]) {
        let mut all = Vec::new();
        for m in msgs {
            all.extend(self.wire(*m));
        }
        self.write_raw(&all);
    }

    fn next_rx(&self, timeout: Duration) -> Option<Rx> {
        self.rx.recv_timeout(timeout).ok()
    }

    /// The first frame matching `pred` within `timeout`; others are discarded.
    fn wait(&self, timeout: Duration, mut pred: impl FnMut(&Frame) -> bool) -> Option<Frame> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.checked_duration_since(Instant::now())?;
            let r = self.next_rx(left)?;
            if pred(&r.frame) {
                return Some(r.frame);
            }
        }
    }

    fn wait_type(&self, timeout: Duration, ty: MessageType) -> Option<Frame> {
        self.wait(timeout, |f| f.msg_type() == ty)
    }

    /// Everything received for `dur`.
    fn collect(&self, dur: Duration) -> Vec<Rx> {
        let deadline = Instant::now() + dur;
        let mut v = Vec::new();
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            match self.next_rx(left) {
                Some(r) => v.push(r),
                None => break,
            }
        }
        v
    }

    fn drain(&self) {
        while self.rx.try_recv().is_ok() {}
    }

    fn hello(&self) -> (Frame, Hello) {
        let f = self
            .wait_type(Duration::from_secs(3), MessageType::Hello)
            .expect("no Hello");
        let Message::Hello(h) = f.msg else {
            unreachable!()
        };
        (f, h)
    }

    fn i2c_read(&mut self, addr: u8, reg: u8, count: u8) -> (u32, I2cReadReply) {
        self.tag = self.tag.wrapping_add(1);
        let tag = self.tag;
        self.send(I2cRead {
            tag,
            addr,
            reg,
            count,
        });
        self.read_reply(tag)
    }

    fn read_reply(&self, tag: u8) -> (u32, I2cReadReply) {
        let f = self
            .wait(
                Duration::from_secs(2),
                |f| matches!(f.msg, Message::I2cReadReply(r) if r.tag == tag),
            )
            .expect("no I2cReadReply");
        let Message::I2cReadReply(r) = f.msg else {
            unreachable!()
        };
        (f.time_us, r)
    }

    fn reg(&mut self, reg: u8) -> (u32, u8) {
        let (t, r) = self.i2c_read(0x68, reg, 1);
        assert_eq!(r.status, I2cStatus::Ok, "read {reg:#04x}");
        (t, r.data[0])
    }

    fn i2c_write(&mut self, reg: u8, data: &[u8]) -> (u32, I2cWriteReply) {
        self.tag = self.tag.wrapping_add(1);
        let tag = self.tag;
        self.send(I2cWrite::new(tag, 0x68, reg, data).unwrap());
        self.write_reply(tag)
    }

    fn write_reply(&self, tag: u8) -> (u32, I2cWriteReply) {
        let f = self
            .wait(
                Duration::from_secs(2),
                |f| matches!(f.msg, Message::I2cWriteReply(r) if r.tag == tag),
            )
            .expect("no I2cWriteReply");
        let Message::I2cWriteReply(r) = f.msg else {
            unreachable!()
        };
        (f.time_us, r)
    }

    fn next_tag(&mut self) -> u8 {
        self.tag = self.tag.wrapping_add(1);
        self.tag
    }

    /// Accel and gyro in normal mode at ODR code `odr` (0x28 = 100 Hz, 0x29 = 200 Hz).
    fn imu_up(&mut self, odr: u8) {
        self.i2c_write(0x40, &[odr]);
        self.i2c_write(0x42, &[odr]);
        self.i2c_write(0x7E, &[0x11]);
        let deadline = Instant::now() + Duration::from_secs(2);
        while self.reg(0x03).1 != 0x10 {
            assert!(Instant::now() < deadline, "accel did not start");
            std::thread::sleep(Duration::from_millis(2));
        }
        self.i2c_write(0x7E, &[0x15]);
        while self.reg(0x03).1 != 0x14 {
            assert!(Instant::now() < deadline, "gyro did not start");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn hung_up(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if self.hup.load(Ordering::Relaxed) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        false
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn cfg() -> VmcuConfig {
    VmcuConfig::default()
}

fn plant(wall_m: Option<f64>) -> Box<dyn Plant> {
    Box::new(SimplePlant::new(SimplePlantParams {
        wall_distance_m: wall_m,
        ..SimplePlantParams::default()
    }))
}

fn spawn(c: VmcuConfig) -> (VirtualMcu, Host) {
    let vmcu = VirtualMcu::spawn(c, plant(Some(3.0))).unwrap();
    let host = Host::open(&vmcu.port_path());
    (vmcu, host)
}

fn status_of(f: &Frame) -> Status {
    match f.msg {
        Message::Status(s) => s,
        _ => panic!("not a Status: {f:?}"),
    }
}

fn drive(duty: [i16; 3]) -> MotorSet {
    MotorSet {
        motors: duty.map(|duty| MotorCommand {
            mode: MotorMode::Drive,
            duty,
        }),
    }
}

/// COBS as in PROTOCOL.md section 3 (the codec's own is private).
fn cobs_frame(raw: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; raw.len() + 2];
    let (mut code_at, mut o, mut code) = (0usize, 1usize, 1u8);
    for &b in raw {
        if b == 0 {
            out[code_at] = code;
            code_at = o;
            o += 1;
            code = 1;
        } else {
            out[o] = b;
            o += 1;
            code += 1;
        }
    }
    out[code_at] = code;
    out.truncate(o);
    let mut wire = vec![0];
    wire.extend(out);
    wire.push(0);
    wire
}

// ---------------------------------------------------------------------------------------------

#[test]
fn hello_on_start_and_on_request() {
    let (vmcu, mut host) = spawn(VmcuConfig {
        boot_count: 41,
        ..cfg()
    });
    let (f, h) = host.hello();
    assert_eq!(h.protocol_version, PROTOCOL_VERSION);
    assert_eq!(&h.firmware_id, b"vmcu-1\0\0");
    assert_eq!(h.boot_count, 41);
    assert_eq!(h.capabilities, Capabilities::PERSISTENT_BOOT_COUNT);
    assert_eq!(h.reset_cause, ResetCause::POWER_ON);
    let since_boot = f.time_us.wrapping_sub(START);
    assert!(
        (50_000..3_000_000).contains(&since_boot),
        "Hello {since_boot} µs after boot"
    );
    host.send(HelloRequest);
    let (f2, h2) = host.hello();
    assert_eq!(h2, h);
    assert!(f2.time_us.wrapping_sub(f.time_us) < 3_000_000);
    assert_eq!(vmcu.stats().boot_count, 41);
    assert!(vmcu.stats().host_attached);
}

#[test]
fn current_sense_capability_and_status_reports() {
    let (vmcu, mut host) = spawn(VmcuConfig {
        current_sense: true,
        ..cfg()
    });
    let (_, h) = host.hello();
    assert!(h.capabilities.contains(Capabilities::CURRENT_SENSE));
    host.send(StatusConfigure { period_ms: 20 });
    let rx = host.collect(Duration::from_millis(300));
    let st: Vec<&Frame> = rx
        .iter()
        .map(|r| &r.frame)
        .filter(|f| f.msg_type() == MessageType::Status)
        .collect();
    assert!(st.len() >= 8, "{} statuses", st.len());
    for w in st[2..].windows(2) {
        assert_eq!(w[1].time_us.wrapping_sub(w[0].time_us), 20_000);
    }
    let s = status_of(st[0]);
    assert_eq!(s.battery_mv, 12_000);
    assert_eq!(s.motor_current_ma, Some([0; 3]));
    assert!(
        s.faults.contains(Faults::MOTOR_TIMEOUT),
        "braked after boot"
    );
    // Driving from rest draws current (6 V into 3 Ω at stall).
    host.send(drive([16384; 3]));
    let f = host
        .wait(Duration::from_secs(1), |f| {
            matches!(f.msg, Message::Status(s) if s.motor_current_ma.is_some_and(|c| c[0] > 500))
        })
        .expect("no current while accelerating");
    assert!(!status_of(&f).faults.contains(Faults::MOTOR_TIMEOUT));
    drop(vmcu);
}

#[test]
fn heartbeat_reply_and_clock_drift_and_wrap() {
    let drift_ppm = 50_000.0;
    let (_vmcu, mut host) = spawn(VmcuConfig {
        clock_drift_ppm: drift_ppm,
        clock_start_us: u32::MAX - 400_000,
        ..cfg()
    });
    host.hello();
    let epoch = Instant::now();
    let mut clock = McuClock::new();
    let mut samples = Vec::new();
    for id in 0..12u32 {
        let t1 = epoch.elapsed().as_micros() as u64;
        host.send(Heartbeat {
            id,
            host_time_us: t1 + 1_000_000_000_000,
        });
        let f = host
            .wait_type(Duration::from_secs(1), MessageType::HeartbeatReply)
            .expect("no HeartbeatReply");
        let Message::HeartbeatReply(r) = f.msg else {
            unreachable!()
        };
        assert_eq!(r.id, id);
        assert_eq!(r.host_time_us, t1 + 1_000_000_000_000);
        assert_eq!(f.time_us, r.mcu_tx_time_us, "header stamp = tx time");
        let turnaround = r.mcu_tx_time_us.wrapping_sub(r.mcu_rx_time_us);
        assert!(turnaround < 20_000, "rx→tx {turnaround} µs");
        let rx_ext = clock.extend(r.mcu_rx_time_us);
        samples.push((t1, rx_ext));
        std::thread::sleep(Duration::from_millis(100));
    }
    // The clock wrapped 0.4 s after boot and the extension stayed monotonic.
    assert!(samples.last().unwrap().1 > u64::from(u32::MAX));
    assert!(samples.windows(2).all(|w| w[1].1 > w[0].1));
    // MCU µs per host µs = 1 + drift (the first/last pair; host jitter ≪ 2 % of ~1.2 s).
    let (a, b) = (samples[0], *samples.last().unwrap());
    let rate = (b.1 - a.1) as f64 / (b.0 - a.0) as f64;
    assert!(
        (rate - (1.0 + drift_ppm * 1e-6)).abs() < 0.02,
        "MCU clock rate {rate}"
    );
}

#[test]
fn i2c_chip_id_addressing_and_arguments() {
    let (vmcu, mut host) = spawn(cfg());
    host.hello();
    assert_eq!(host.reg(0x00).1, 0xD1);
    let (_, r) = host.i2c_read(0x69, 0x00, 1);
    assert_eq!((r.status, r.len), (I2cStatus::AddressNack, 0));
    // Bad arguments: address > 0x7F (offset 1), count 0 (offset 3).
    host.send(I2cRead {
        tag: 1,
        addr: 0x80,
        reg: 0,
        count: 1,
    });
    host.send(I2cRead {
        tag: 2,
        addr: 0x68,
        reg: 0,
        count: 0,
    });
    for detail in [1, 3] {
        let f = host
            .wait_type(Duration::from_secs(1), MessageType::Nack)
            .expect("no Nack");
        let Message::Nack(n) = f.msg else {
            unreachable!()
        };
        assert_eq!(
            (n.ref_type, n.code, n.detail),
            (0x84, NackCode::BadArgument, detail)
        );
    }
    // A burst read of 16 registers returns 16 bytes.
    let (_, r) = host.i2c_read(0x68, 0x00, 16);
    assert_eq!((r.status, r.len, r.data[0]), (I2cStatus::Ok, 16, 0xD1));
    vmcu.set_chip_id(0xD0);
    assert_eq!(host.reg(0x00).1, 0xD0);
    vmcu.set_imu_present(false);
    let (_, r) = host.i2c_read(0x68, 0x00, 1);
    assert_eq!(r.status, I2cStatus::AddressNack);
    host.send(StatusConfigure { period_ms: 10 });
    let f = host
        .wait(
            Duration::from_secs(1),
            |f| matches!(f.msg, Message::Status(s) if s.faults.contains(Faults::I2C_ERROR)),
        )
        .expect("no I2C_ERROR");
    assert_eq!(status_of(&f).rx_frame_errors, 2, "two rejected requests");
}

#[test]
fn power_modes_take_their_start_up_times() {
    let (_vmcu, mut host) = spawn(cfg());
    host.hello();
    assert_eq!(host.reg(0x03).1, 0x00, "both suspended after power-on");
    let (_, r) = host.i2c_read(0x68, 0x0C, 12);
    assert_eq!(&r.data[..12], &[0; 12], "no data while suspended");
    // Accel normal, and a PMU_STATUS read in the same host write (same MCU instant).
    for (cmd, shift, startup) in [(0x11u8, 4u8, 4_000u32), (0x15, 2, 80_000)] {
        let (wt, rt) = (host.next_tag(), host.next_tag());
        host.send_batch(&[
            I2cWrite::new(wt, 0x68, 0x7E, &[cmd]).unwrap().into(),
            I2cRead {
                tag: rt,
                addr: 0x68,
                reg: 0x03,
                count: 1,
            }
            .into(),
        ]);
        let (t_cmd, w) = host.write_reply(wt);
        assert_eq!(w.status, I2cStatus::Ok);
        let mut readings = vec![host.read_reply(rt)];
        while (readings.last().unwrap().1.data[0] >> shift) & 3 != 1 {
            assert!(readings.len() < 500, "mode never changed: {readings:?}");
            std::thread::sleep(Duration::from_micros(u64::from(startup) / 20));
            readings.push(host.i2c_read(0x68, 0x03, 1));
        }
        let mut saw_before = false;
        for (t, r) in &readings {
            let dt = t.wrapping_sub(t_cmd);
            let mode = (r.data[0] >> shift) & 3;
            if dt < startup {
                assert_eq!(mode, 0, "mode {mode} {dt} µs after command {cmd:#04x}");
                saw_before = true;
            } else {
                assert_eq!(mode, 1, "mode {mode} {dt} µs after command {cmd:#04x}");
            }
        }
        assert!(saw_before);
    }
    assert_eq!(host.reg(0x03).1, 0x14);
    // Temperature: 20 °C = −3 K · 512.
    let (_, r) = host.i2c_read(0x68, 0x20, 2);
    assert_eq!(i16::from_le_bytes([r.data[0], r.data[1]]), -1536);
}

#[test]
fn dropped_command_and_soft_reset() {
    let (_vmcu, mut host) = spawn(cfg());
    host.hello();
    // Gyro normal while the accel is still starting: dropped, drop_cmd_err set.
    let (a, b) = (host.next_tag(), host.next_tag());
    host.send_batch(&[
        I2cWrite::new(a, 0x68, 0x7E, &[0x11]).unwrap().into(),
        I2cWrite::new(b, 0x68, 0x7E, &[0x15]).unwrap().into(),
    ]);
    host.write_reply(a);
    host.write_reply(b);
    assert_eq!(host.reg(0x02).1, 0x40, "drop_cmd_err");
    assert_eq!(host.reg(0x02).1, 0x00, "ERR_REG clears when read");
    std::thread::sleep(Duration::from_millis(120));
    assert_eq!(host.reg(0x03).1, 0x10, "accel normal, gyro still suspended");
    // Soft reset: registers to defaults, no answer for 1 ms.
    host.i2c_write(0x41, &[0x0C]);
    assert_eq!(host.reg(0x41).1, 0x0C);
    let (w, r) = (host.next_tag(), host.next_tag());
    host.send_batch(&[
        I2cWrite::new(w, 0x68, 0x7E, &[0xB6]).unwrap().into(),
        I2cRead {
            tag: r,
            addr: 0x68,
            reg: 0x41,
            count: 1,
        }
        .into(),
    ]);
    let (t_reset, wr) = host.write_reply(w);
    assert_eq!(wr.status, I2cStatus::Ok);
    let (t_read, rd) = host.read_reply(r);
    assert!(t_read.wrapping_sub(t_reset) < 1_000);
    assert_eq!(rd.status, I2cStatus::AddressNack, "busy after soft reset");
    std::thread::sleep(Duration::from_millis(3));
    let (t_after, v) = host.reg(0x41);
    assert!(t_after.wrapping_sub(t_reset) >= 1_000);
    assert_eq!(v, 0x03, "ACC_RANGE back to ±2 g");
    assert_eq!(host.reg(0x03).1, 0x00, "both suspended");
}

#[test]
fn range_registers_change_the_scaling() {
    let c = VmcuConfig {
        imu: Bmi160Params {
            gyro_bias_rad_s: [0.0, 0.0, 50f64.to_radians()],
            ..Bmi160Params::default()
        },
        ..cfg()
    };
    let (_vmcu, mut host) = spawn(c);
    host.hello();
    host.imu_up(0x28);
    fn data(host: &mut Host) -> (i16, i16, i16) {
        let (_, r) = host.i2c_read(0x68, 0x0C, 12);
        assert_eq!(r.status, I2cStatus::Ok);
        let v = |i: usize| i16::from_le_bytes([r.data[i], r.data[i + 1]]);
        (v(4), v(6), v(10)) // gyro z, accel x, accel z
    }
    assert_eq!(data(&mut host), (820, 0, 16384), "±2000 °/s, ±2 g");
    for (code, lsb) in [(0x05u8, 8192i16), (0x08, 4096), (0x0C, 2048), (0x03, 16384)] {
        host.i2c_write(0x41, &[code]);
        assert_eq!(data(&mut host).2, lsb, "ACC_RANGE {code:#04x}");
    }
    for (code, lsb) in [(0x01u8, 1640i16), (0x02, 3280), (0x03, 6560), (0x04, 13120)] {
        host.i2c_write(0x43, &[code]);
        assert_eq!(data(&mut host).0, lsb, "GYR_RANGE {code:#04x}");
    }
}

#[test]
fn imu_stream_arrives_at_the_odr_in_mcu_time() {
    let (vmcu, mut host) = spawn(cfg());
    host.hello();
    host.imu_up(0x29);
    for (len, period, detail) in [(16u8, 999u32, 3u8), (0, 5000, 2)] {
        host.send(ImuStreamStart {
            addr: 0x68,
            start_reg: 0x0C,
            len,
            period_us: period,
        });
        let f = host
            .wait_type(Duration::from_secs(1), MessageType::Nack)
            .unwrap();
        let Message::Nack(n) = f.msg else {
            unreachable!()
        };
        assert_eq!(
            (n.ref_type, n.code, n.detail),
            (0x85, NackCode::BadArgument, detail)
        );
    }
    host.send(ImuStreamStart {
        addr: 0x68,
        start_reg: 0x0C,
        len: 16,
        period_us: 5000,
    });
    let rx = host.collect(Duration::from_millis(1000));
    let bursts: Vec<(u32, pipebot_wire::ImuBurst)> = rx
        .iter()
        .filter_map(|r| match r.frame.msg {
            Message::ImuBurst(b) => Some((r.frame.time_us, b)),
            _ => None,
        })
        .collect();
    assert!(bursts.len() >= 150, "{} bursts in 1 s", bursts.len());
    assert_eq!(bursts[0].1.index, 0);
    for w in bursts.windows(2) {
        let ((t0, a), (t1, b)) = (w[0], w[1]);
        assert_eq!(b.index, a.index.wrapping_add(1), "no gaps");
        assert_eq!(b.missed, 0);
        let dt = t1.wrapping_sub(t0);
        assert!((4950..=5050).contains(&dt), "burst spacing {dt} µs");
        let st = |d: &[u8; 16]| u32::from_le_bytes([d[12], d[13], d[14], 0]);
        let ticks = st(&b.data).wrapping_sub(st(&a.data)) & 0xFF_FFFF;
        assert!((127..=129).contains(&ticks), "sensortime step {ticks}");
        assert_eq!(b.data[15] & 0xC0, 0xC0, "both data-ready bits");
        assert_eq!(i16::from_le_bytes([b.data[10], b.data[11]]), 16384);
    }
    let (first, last) = (bursts[0].0, bursts.last().unwrap().0);
    let mean = f64::from(last.wrapping_sub(first)) / (bursts.len() - 1) as f64;
    assert!((mean - 5000.0).abs() < 50.0, "mean period {mean}");
    host.send(ImuStreamStop);
    std::thread::sleep(Duration::from_millis(50));
    host.drain();
    let after = host.collect(Duration::from_millis(200));
    assert!(
        after
            .iter()
            .all(|r| r.frame.msg_type() != MessageType::ImuBurst),
        "bursts after ImuStreamStop"
    );
    assert_eq!(vmcu.stats().imu_missed, 0);
}

#[test]
fn slow_line_paces_bytes_and_skips_imu_slots() {
    let baud = 115_200;
    let (vmcu, mut host) = spawn(VmcuConfig { baud, ..cfg() });
    host.hello();
    host.send(StatusConfigure { period_ms: 50 });
    host.send(EncoderConfigure { period_ms: 5 });
    host.send(ImuStreamStart {
        addr: 0x68,
        start_reg: 0x0C,
        len: 16,
        period_us: 1000,
    });
    std::thread::sleep(Duration::from_millis(100));
    host.drain();
    let rx = host.collect(Duration::from_millis(1200));
    let (t_first, t_last) = (rx[0].at, rx.last().unwrap().at);
    let bytes: usize = rx[1..].iter().map(|r| r.frame.wire_len()).sum();
    let rate = bytes as f64 / (t_last - t_first).as_secs_f64();
    let line = f64::from(baud) / 10.0;
    assert!(rate < line * 1.15, "{rate:.0} B/s on a {line} B/s line");
    assert!(
        rate > line * 0.5,
        "{rate:.0} B/s: the line should be saturated"
    );
    // Bursts: every skipped slot is counted in `missed`, so index gaps equal missed growth.
    let bursts: Vec<(u32, pipebot_wire::ImuBurst)> = rx
        .iter()
        .filter_map(|r| match r.frame.msg {
            Message::ImuBurst(b) => Some((r.frame.time_us, b)),
            _ => None,
        })
        .collect();
    assert!(bursts.len() > 20);
    let wire_us = (35.0 * 10.0e6 / f64::from(baud)) as u32;
    for w in bursts.windows(2) {
        let ((t0, a), (t1, b)) = (w[0], w[1]);
        assert_eq!(
            b.index.wrapping_sub(a.index),
            b.missed.wrapping_sub(a.missed) + 1,
            "{a:?} → {b:?}"
        );
        assert!(
            t1.wrapping_sub(t0) >= wire_us,
            "bursts closer than their wire time"
        );
    }
    assert!(bursts.last().unwrap().1.missed > 100);
    assert!(rx.iter().any(|r| matches!(r.frame.msg,
        Message::Status(s) if s.faults.contains(Faults::IMU_OVERRUN))));
    assert!(vmcu.stats().imu_missed > 100);
}

#[test]
fn sonar_echo_width_is_the_time_of_flight() {
    let c = cfg();
    let speed = c.sonar.sound_speed_m_s;
    let rate = 1.0 + c.clock_drift_ppm * 1e-6;
    let vmcu = VirtualMcu::spawn(c, plant(Some(1.5))).unwrap();
    let mut host = Host::open(&vmcu.port_path());
    host.hello();
    for (period, timeout, detail) in [(59u16, 38_000u32, 1u8), (60, 0, 3), (60, 60_001, 3)] {
        host.send(SonarConfigure {
            enabled: true,
            period_ms: period,
            echo_timeout_us: timeout,
        });
        let f = host
            .wait_type(Duration::from_secs(1), MessageType::Nack)
            .unwrap();
        let Message::Nack(n) = f.msg else {
            unreachable!()
        };
        assert_eq!(
            (n.ref_type, n.code, n.detail),
            (0x87, NackCode::BadArgument, detail)
        );
    }
    let echoes = |host: &Host, n: usize| -> Vec<(u32, pipebot_wire::SonarEcho)> {
        let mut v = Vec::new();
        while v.len() < n {
            let f = host
                .wait_type(Duration::from_secs(1), MessageType::SonarEcho)
                .expect("no SonarEcho");
            let Message::SonarEcho(e) = f.msg else {
                unreachable!()
            };
            v.push((f.time_us, e));
        }
        v
    };
    host.send(SonarConfigure {
        enabled: true,
        period_ms: 60,
        echo_timeout_us: 38_000,
    });
    let d = vmcu.truth().range_ahead_m.unwrap();
    assert_eq!(d, 1.5);
    let expect = 2.0 * d / speed * 1e6 * rate;
    let got = echoes(&host, 4);
    for (t, e) in &got {
        assert_eq!(e.status, SonarStatus::Ok);
        assert!(
            (f64::from(e.echo_width_us) - expect).abs() <= 2.0,
            "width {} µs, expected {expect:.1}",
            e.echo_width_us
        );
        // Sent when the echo fell: trigger + 10 µs pulse + 460 µs module delay + width.
        assert_eq!(t.wrapping_sub(e.trigger_time_us), 470 + e.echo_width_us);
    }
    for w in got.windows(2) {
        assert_eq!(
            w[1].1.trigger_time_us.wrapping_sub(w[0].1.trigger_time_us),
            60_000
        );
    }
    // Beyond 4 m: no echo, reported at the timeout with width 0.
    vmcu.with_plant(|p| {
        p.as_any_mut()
            .downcast_mut::<SimplePlant>()
            .unwrap()
            .set_wall_distance_m(Some(4.5));
    });
    std::thread::sleep(Duration::from_millis(70));
    host.drain();
    for (t, e) in echoes(&host, 2) {
        assert_eq!((e.status, e.echo_width_us), (SonarStatus::NoEcho, 0));
        assert_eq!(t.wrapping_sub(e.trigger_time_us), 38_000);
    }
    // A stuck echo line.
    vmcu.set_sonar_stuck(true);
    std::thread::sleep(Duration::from_millis(70));
    host.drain();
    let (_, e) = echoes(&host, 1)[0];
    assert_eq!(e.status, SonarStatus::Stuck);
    host.send(StatusConfigure { period_ms: 70 });
    assert!(
        host.wait(Duration::from_secs(1), |f| matches!(f.msg,
            Message::Status(s) if s.faults.contains(Faults::SONAR_STUCK)))
            .is_some()
    );
}

#[test]
fn encoder_counts_track_the_plant() {
    let c = cfg();
    let k = c.counts_per_wheel_rev / std::f64::consts::TAU;
    let vmcu = VirtualMcu::spawn(c, plant(None)).unwrap();
    let mut host = Host::open(&vmcu.port_path());
    host.hello();
    host.send(EncoderConfigure { period_ms: 5 });
    let start = Instant::now();
    let mut rx = Vec::new();
    while start.elapsed() < Duration::from_millis(600) {
        host.send(drive([16384, 16384, -16384]));
        rx.extend(host.collect(Duration::from_millis(50)));
    }
    let moving = vmcu.truth();
    host.send(MotorSet {
        motors: [MotorCommand::BRAKE; 3],
    });
    std::thread::sleep(Duration::from_millis(500));
    let enc: Vec<(u32, pipebot_wire::EncoderCounts)> = rx
        .iter()
        .filter_map(|r| match r.frame.msg {
            Message::EncoderCounts(e) => Some((r.frame.time_us, e)),
            _ => None,
        })
        .collect();
    assert!(enc.len() > 80, "{} reports", enc.len());
    for w in enc.windows(2) {
        assert_eq!(w[1].0.wrapping_sub(w[0].0), 5_000, "report period");
    }
    // Steady state: duty 16384 → 128/255 of 12 V → 6.02 rad/s.
    let (t_end, e_end) = *enc.last().unwrap();
    let (t_mid, e_mid) = enc[enc.len() - 40];
    let dt = f64::from(t_end.wrapping_sub(t_mid)) * 1e-6;
    let expect = 128.0 / 255.0 * 12.0;
    for i in 0..3 {
        let w = f64::from(e_end.counts[i] - e_mid.counts[i]) / dt / k;
        let sign = if i == 2 { -1.0 } else { 1.0 };
        assert!((w - sign * expect).abs() < 0.1, "wheel {i}: {w} rad/s");
        assert!((moving.wheel_speeds_rad_s[i] - sign * expect).abs() < 0.05);
        // Last edge within the last count interval before the latch.
        let age = t_end.wrapping_sub(e_end.last_edge_us[i]);
        assert!(
            age < 1_000,
            "wheel {i}: last edge {age} µs before the latch"
        );
    }
    // Stopped: the latest report equals the plant's angles exactly.
    host.drain();
    let f = host
        .wait_type(Duration::from_secs(1), MessageType::EncoderCounts)
        .unwrap();
    let Message::EncoderCounts(e) = f.msg else {
        unreachable!()
    };
    let t = vmcu.truth();
    assert!(t.wheel_speeds_rad_s.iter().all(|w| w.abs() < 0.01));
    for i in 0..3 {
        let expect = (t.wheel_angles_rad[i] * k).round() as i32;
        assert!(
            (e.counts[i] - expect).abs() <= 1,
            "wheel {i}: {} vs {expect}",
            e.counts[i]
        );
        assert_eq!(e.counts[i], t.encoder_counts[i]);
    }
    assert!(e.counts[0] > 500 && e.counts[2] < -500);
}

#[test]
fn motor_timeout_brakes_250_ms_after_the_last_motor_set() {
    let (vmcu, mut host) = spawn(cfg());
    host.hello();
    host.send(StatusConfigure { period_ms: 20 });
    for _ in 0..10 {
        host.send(drive([20000; 3]));
        std::thread::sleep(Duration::from_millis(20));
    }
    // Heartbeats are not a keep-alive.
    for id in 0..4 {
        host.send(Heartbeat {
            id,
            host_time_us: 0,
        });
        std::thread::sleep(Duration::from_millis(50));
    }
    // The boot-time Statuses carry MOTOR_TIMEOUT; the first MotorSet clears it.
    host.wait(
        Duration::from_secs(2),
        |f| matches!(f.msg, Message::Status(s) if !s.faults.contains(Faults::MOTOR_TIMEOUT)),
    )
    .expect("MOTOR_TIMEOUT never cleared");
    let f = host
        .wait(
            Duration::from_secs(2),
            |f| matches!(f.msg, Message::Status(s) if s.faults.contains(Faults::MOTOR_TIMEOUT)),
        )
        .expect("no MOTOR_TIMEOUT");
    let log = vmcu.motor_log();
    let hosts: Vec<_> = log
        .iter()
        .filter(|e| matches!(e.source, MotorSource::Host { .. }))
        .collect();
    assert_eq!(hosts.len(), 10);
    let seqs: Vec<u16> = hosts
        .iter()
        .map(|e| match e.source {
            MotorSource::Host { seq } => seq,
            _ => unreachable!(),
        })
        .collect();
    assert!(
        seqs.windows(2).all(|w| w[1] > w[0]),
        "each command once: {seqs:?}"
    );
    let last = hosts.last().unwrap();
    let timeout = log
        .iter()
        .find(|e| e.source == MotorSource::Timeout)
        .expect("no timeout in the motor log");
    assert_eq!(timeout.sim_time_us - last.sim_time_us, 250_000);
    assert_eq!(timeout.mcu_time_us.wrapping_sub(last.mcu_time_us), 250_000);
    assert_eq!(timeout.outputs, [MotorCommand::BRAKE; 3]);
    assert_eq!(f.time_us, timeout.mcu_time_us, "Status sent at once");
    let t = vmcu.truth();
    assert!(t.motor_timeout);
    assert!(t.wheel_drive.iter().all(|d| d.mode == MotorMode::Brake));
    assert_eq!(vmcu.stats().motor_timeouts, 1);
}

#[test]
fn reset_increments_the_boot_counter_and_resends_hello() {
    let (vmcu, mut host) = spawn(cfg());
    let (_, h) = host.hello();
    host.send(StatusConfigure { period_ms: 20 });
    host.send(ImuStreamStart {
        addr: 0x68,
        start_reg: 0x0C,
        len: 16,
        period_us: 5000,
    });
    host.i2c_write(0x7E, &[0x11]);
    host.wait_type(Duration::from_secs(1), MessageType::ImuBurst)
        .unwrap();
    vmcu.reset_with_cause(ResetCause::WATCHDOG);
    let (f, h2) = host.hello();
    assert_eq!(h2.boot_count, h.boot_count + 1);
    assert_eq!(h2.reset_cause, ResetCause::WATCHDOG);
    assert_eq!(f.seq, 0);
    assert_eq!(
        f.time_us,
        START + 50_000,
        "Hello 50 ms after the reset, clock restarted"
    );
    let rest = host.collect(Duration::from_millis(250));
    assert!(
        rest.iter()
            .all(|r| r.frame.msg_type() != MessageType::ImuBurst)
    );
    let s = rest
        .iter()
        .find(|r| r.frame.msg_type() == MessageType::Status)
        .map(|r| status_of(&r.frame))
        .expect("default Status every 100 ms");
    assert!(
        s.faults
            .contains(Faults::MOTOR_TIMEOUT | Faults::WATCHDOG_RESET)
    );
    assert_eq!(host.reg(0x03).1, 0x00, "BMI160 back in suspend");
    vmcu.reset();
    let (_, h3) = host.hello();
    assert_eq!(
        (h3.boot_count, h3.reset_cause),
        (h.boot_count + 2, ResetCause::EXTERNAL)
    );
    assert_eq!(vmcu.stats().resets, 2);
}

#[test]
fn corruption_injector_flips_bits_and_records_touched_frames() {
    let (vmcu, mut host) = spawn(cfg());
    host.hello();
    host.send(StatusConfigure { period_ms: 10 });
    host.send(EncoderConfigure { period_ms: 5 });
    host.send(ImuStreamStart {
        addr: 0x68,
        start_reg: 0x0C,
        len: 16,
        period_us: 5000,
    });
    std::thread::sleep(Duration::from_millis(50));
    vmcu.set_corruption(40);
    let mut rx = host.collect(Duration::from_millis(800));
    vmcu.set_corruption(0);
    rx.extend(host.collect(Duration::from_millis(200)));
    let got: HashSet<(u16, MessageType, u32)> = rx
        .iter()
        .map(|r| (r.frame.seq, r.frame.msg_type(), r.frame.time_us))
        .collect();
    let log = vmcu.frame_log();
    let (first_seen, last_seen) = (rx[0].frame.seq, rx.last().unwrap().frame.seq);
    let delivered: Vec<_> = log
        .iter()
        .filter(|f| f.delivered && (first_seen..=last_seen).contains(&f.seq))
        .collect();
    let touched = delivered.iter().filter(|f| f.touched).count();
    assert!(touched > 50, "{touched} frames touched");
    assert_eq!(
        log.iter().filter(|f| f.touched).count() as u64,
        vmcu.frames_corrupted()
    );
    for f in &delivered {
        let arrived = got.contains(&(f.seq, f.msg_type, f.time_us));
        assert_eq!(arrived, !f.touched, "{f:?}");
    }
    let host_errors = host.stats.lock().unwrap().rejected();
    assert!(
        host_errors >= touched as u64,
        "{host_errors} host errors, {touched} touched"
    );
    assert!(vmcu.stats().bits_flipped >= touched as u64);
}

#[test]
fn rejected_frames_are_nacked_and_counted() {
    let (vmcu, mut host) = spawn(cfg());
    host.hello();
    // An MCU → host type sent to the MCU: unknown type.
    let status = Frame::new(
        77,
        0,
        Status {
            battery_mv: 1,
            motor_current_ma: None,
            faults: Faults::empty(),
            rx_frame_errors: 0,
            tx_frames_dropped: 0,
        },
    );
    host.write_raw(&encode_to_buf(&status).unwrap());
    let f = host
        .wait_type(Duration::from_secs(1), MessageType::Nack)
        .unwrap();
    let Message::Nack(n) = f.msg else {
        unreachable!()
    };
    assert_eq!(
        (n.ref_type, n.ref_seq, n.code),
        (0x03, 77, NackCode::UnknownType)
    );
    // Protocol version 1 (an old host) with a valid CRC.
    let mut raw = [0u8; 64];
    let len = encode_raw(&Frame::new(5, 0, HelloRequest), &mut raw).unwrap();
    raw[0] = 1;
    let crc = pipebot_wire::crc32c(&raw[..len - 4]);
    raw[len - 4..len].copy_from_slice(&crc.to_le_bytes());
    host.write_raw(&cobs_frame(&raw[..len]));
    let f = host
        .wait_type(Duration::from_secs(1), MessageType::Nack)
        .unwrap();
    let Message::Nack(n) = f.msg else {
        unreachable!()
    };
    assert_eq!(
        (n.ref_type, n.ref_seq, n.code, n.detail),
        (0x81, 5, NackCode::BadVersion, 1)
    );
    // Five bad CRCs in one burst: all counted, one Nack (at most one per 10 ms).
    let mut burst = Vec::new();
    for id in 0..5 {
        let mut w = host.wire(Heartbeat {
            id,
            host_time_us: 0x0101_0101_0101_0101,
        });
        let i = w.len() - 2;
        w[i] = if w[i] == 0x55 { 0x56 } else { 0x55 }; // a CRC byte, still non-zero
        burst.extend(w);
    }
    host.write_raw(&burst);
    let f = host
        .wait_type(Duration::from_secs(1), MessageType::Nack)
        .unwrap();
    let Message::Nack(n) = f.msg else {
        unreachable!()
    };
    assert_eq!((n.ref_type, n.code), (0x82, NackCode::BadCrc));
    host.send(StatusConfigure { period_ms: 20 });
    let st: Vec<Frame> = host
        .collect(Duration::from_millis(100))
        .into_iter()
        .map(|r| r.frame)
        .collect();
    assert!(
        st.iter().all(|f| f.msg_type() != MessageType::Nack),
        "more than one CRC Nack: {st:?}"
    );
    let s = st
        .iter()
        .find(|f| f.msg_type() == MessageType::Status)
        .map(status_of)
        .unwrap();
    assert_eq!(s.rx_frame_errors, 7);
    let stats = vmcu.stats();
    assert_eq!(
        (
            stats.rx.unknown_type,
            stats.rx.bad_version,
            stats.rx.crc_errors
        ),
        (1, 1, 5)
    );
    assert_eq!(stats.nacks_sent, 3);
}

#[test]
fn unplug_and_replug_repoint_the_symlink() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("pipebot-mcu");
    let vmcu = VirtualMcu::spawn(
        VmcuConfig {
            link_path: Some(link.clone()),
            ..cfg()
        },
        plant(Some(3.0)),
    )
    .unwrap();
    assert_eq!(std::fs::read_link(&link).unwrap(), vmcu.port_path());
    let host = Host::open(&link);
    let (_, h) = host.hello();
    vmcu.unplug();
    assert!(!vmcu.is_plugged());
    assert!(host.hung_up(Duration::from_secs(2)), "host saw no hangup");
    assert!(
        std::fs::symlink_metadata(&link).is_err(),
        "symlink left behind"
    );
    drop(host);
    let path = vmcu.replug().unwrap();
    assert!(vmcu.is_plugged());
    assert_eq!(vmcu.port_path(), path);
    assert_eq!(std::fs::read_link(&link).unwrap(), path);
    let mut host = Host::open(&link);
    let (f, h2) = host.hello();
    assert_eq!(h2.boot_count, h.boot_count + 1);
    assert_eq!(h2.reset_cause, ResetCause::EXTERNAL);
    assert!(f.time_us.wrapping_sub(START) < 2_000_000, "a fresh boot");
    // The plug log: the pull, then the replug at the new boot's first µs.
    let log = vmcu.plug_log();
    assert_eq!(log.len(), 2, "{log:?}");
    let (pull, plug) = (log[0], log[1]);
    assert!(!pull.plugged && plug.plugged);
    assert_eq!(
        (pull.boot_count, plug.boot_count),
        (h.boot_count, h2.boot_count)
    );
    assert_eq!(plug.mcu_time_us, START, "the clock restarts at the replug");
    assert!(plug.sim_time_us > pull.sim_time_us && plug.host_ns > pull.host_ns);
    // The hello comes no earlier than the boot window after the replug, on the MCU's clock
    // (later only if this host opened the port after the window).
    assert!(f.time_us.wrapping_sub(plug.mcu_time_us) >= 50_000);
    host.send(HelloRequest);
    host.hello();
    vmcu.stop();
    assert!(
        std::fs::symlink_metadata(&link).is_err(),
        "symlink left after stop"
    );
}

#[test]
fn reset_on_open_emulates_dtr() {
    let (vmcu, host) = spawn(VmcuConfig {
        reset_on_open: true,
        boot_count: 7,
        ..cfg()
    });
    let (f, h) = host.hello();
    assert_eq!((h.boot_count, h.reset_cause), (8, ResetCause::EXTERNAL));
    assert_eq!((f.seq, f.time_us), (0, START + 50_000));
    drop(host);
    // The MCU notices a closed port only when it polls for the host (every 10 ms); a close
    // and reopen faster than that is no DTR edge for it, so wait until it saw the close.
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while vmcu.stats().host_attached {
        assert!(
            std::time::Instant::now() < deadline,
            "the close was never noticed"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let host = Host::open(&vmcu.port_path());
    assert_eq!(host.hello().1.boot_count, 9, "every open resets");
}

#[test]
fn the_hosts_serial_library_accepts_the_pty() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let vmcu = VirtualMcu::spawn(cfg(), plant(Some(3.0))).unwrap();
    let path = vmcu.port_path();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let hello = rt.block_on(async move {
        let builder = tokio_serial::new(path.to_string_lossy(), 1_000_000);
        let mut port = tokio_serial::SerialStream::open(&builder).expect("tokio-serial open");
        let req = encode_to_buf(&Frame::new(0, 0, HelloRequest)).unwrap();
        AsyncWriteExt::write_all(&mut port, &req).await.unwrap();
        let mut dec = Decoder::accepting(Direction::McuToHost);
        let mut buf = [0u8; 256];
        let read = async {
            loop {
                let n = AsyncReadExt::read(&mut port, &mut buf).await.unwrap();
                let mut hello = None;
                dec.push(&buf[..n], |r| {
                    if let Ok(Frame {
                        msg: Message::Hello(h),
                        ..
                    }) = r
                    {
                        hello = Some(h);
                    }
                });
                if let Some(h) = hello {
                    return h;
                }
            }
        };
        tokio::time::timeout(Duration::from_secs(3), read)
            .await
            .expect("no Hello through tokio-serial")
    });
    assert_eq!(&hello.firmware_id, b"vmcu-1\0\0");
}

#[test]
fn the_handle_is_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<VirtualMcu>();
}

/// PROTOCOL.md section 5 (version 2): the Nack of a frame too short for its CRC refers to the
/// COBS-decoded bytes; an invalid field gets `InvalidField` with the field's payload offset.
#[test]
fn nack_references_the_decoded_frame_and_names_invalid_fields() {
    let (_vmcu, host) = spawn(cfg());
    host.hello();
    // 6 encoded bytes 03 02 84 03 12 55 decode to 02 84 00 12 55: type 0x84, seq 0x1200.
    host.write_raw(&[0, 0x03, 0x02, 0x84, 0x03, 0x12, 0x55, 0]);
    let f = host
        .wait_type(Duration::from_secs(1), MessageType::Nack)
        .unwrap();
    let Message::Nack(n) = f.msg else {
        unreachable!()
    };
    assert_eq!(
        (n.ref_type, n.ref_seq, n.code, n.detail),
        (0x84, 0x1200, NackCode::BadLength, 0)
    );
    // Undefined motor modes of motor 1 and of motor 2: the offset of each mode byte.
    for (payload, offset) in [
        ([1u8, 0, 0, 3, 0, 0, 1, 0, 0], 3u8),
        ([1, 0, 0, 1, 0, 0, 9, 0, 0], 6),
    ] {
        let mut raw = vec![PROTOCOL_VERSION, 0x8A, 0x21, 0x00, 0, 0, 0, 0];
        raw.extend_from_slice(&payload);
        let crc = pipebot_wire::crc32c(&raw);
        raw.extend_from_slice(&crc.to_le_bytes());
        host.write_raw(&cobs_frame(&raw));
        let f = host
            .wait_type(Duration::from_secs(1), MessageType::Nack)
            .unwrap();
        let Message::Nack(n) = f.msg else {
            unreachable!()
        };
        assert_eq!(
            (n.ref_type, n.ref_seq, n.code, n.detail),
            (0x8A, 0x21, NackCode::InvalidField, offset)
        );
    }
    // An I2cRead with count 17: invalid field at offset 3 (count 0 is BadArgument at 3).
    let mut raw = vec![
        PROTOCOL_VERSION,
        0x84,
        0x22,
        0x00,
        0,
        0,
        0,
        0,
        1,
        0x68,
        0,
        17,
    ];
    let crc = pipebot_wire::crc32c(&raw);
    raw.extend_from_slice(&crc.to_le_bytes());
    host.write_raw(&cobs_frame(&raw));
    let f = host
        .wait_type(Duration::from_secs(1), MessageType::Nack)
        .unwrap();
    let Message::Nack(n) = f.msg else {
        unreachable!()
    };
    assert_eq!(
        (n.ref_type, n.ref_seq, n.code, n.detail),
        (0x84, 0x22, NackCode::InvalidField, 3)
    );
}

/// PROTOCOL.md 4.2, 8.2, 8.4 (version 2): 12 I2cReads back to back overflow the 256-byte
/// transmit buffer; every reply dropped uses up its sequence number, so the gaps in the
/// sequence numbers received are exactly the drops, and TX_OVERFLOW is reported.
#[test]
fn a_frame_dropped_for_a_full_buffer_consumes_its_sequence_number() {
    let (vmcu, mut host) = spawn(cfg());
    host.hello();
    // Only replies from here on: no periodic Status.
    host.send(StatusConfigure { period_ms: 0 });
    std::thread::sleep(Duration::from_millis(50));
    host.drain();
    let before = vmcu.stats().tx_overflows;
    let reads: Vec<Message> = (0..12)
        .map(|i| {
            Message::I2cRead(I2cRead {
                tag: 100 + i,
                addr: 0x68,
                reg: 0x0C,
                count: 16,
            })
        })
        .collect();
    host.send_batch(&reads);
    let got: Vec<Frame> = host
        .collect(Duration::from_millis(300))
        .into_iter()
        .map(|r| r.frame)
        .collect();
    let replies = got
        .iter()
        .filter(|f| matches!(f.msg, Message::I2cReadReply(r) if r.tag >= 100))
        .count();
    assert_eq!(replies, got.len(), "only the replies: {got:?}");
    let dropped = vmcu.stats().tx_overflows - before;
    assert!(dropped >= 1, "{replies} replies, nothing dropped");
    assert_eq!(
        replies as u64 + dropped,
        12,
        "one reply or one drop per read"
    );
    // The gaps: numbers from the first to the last reply, minus the replies received. A drop
    // after the last reply shows with the next frame: the Status asked for below.
    host.send(StatusConfigure { period_ms: 20 });
    let st = host
        .wait_type(Duration::from_secs(1), MessageType::Status)
        .unwrap();
    assert!(status_of(&st).faults.contains(Faults::TX_OVERFLOW));
    // The MCU's own count since boot (nothing was dropped before the burst).
    assert_eq!(
        u64::from(status_of(&st).tx_frames_dropped),
        vmcu.stats().tx_overflows
    );
    let first = got[0].seq;
    let span = st.seq.wrapping_sub(first);
    let gaps = u64::from(span) - replies as u64;
    assert_eq!(
        gaps, dropped,
        "sequence gaps {gaps}, frames dropped {dropped}"
    );
}

/// PROTOCOL.md section 5 (version 2): a period of 0 in EncoderConfigure and StatusConfigure is
/// legal ("no reports"), not an operational-limit violation; the IMU and sonar periods keep
/// their lower bounds (`BadArgument` with the field's offset).
#[test]
fn a_stream_period_of_0_stops_reports_and_is_not_rejected() {
    let (_vmcu, mut host) = spawn(cfg());
    host.hello();
    host.send(EncoderConfigure { period_ms: 5 });
    host.wait_type(Duration::from_secs(1), MessageType::EncoderCounts)
        .expect("encoder reports at 5 ms");
    host.send(EncoderConfigure { period_ms: 0 });
    host.send(StatusConfigure { period_ms: 0 });
    std::thread::sleep(Duration::from_millis(20));
    host.drain();
    let after: Vec<Frame> = host
        .collect(Duration::from_millis(300))
        .into_iter()
        .map(|r| r.frame)
        .collect();
    assert!(after.is_empty(), "no reports, no Nack: {after:?}");
    host.send(ImuStreamStart {
        addr: 0x68,
        start_reg: 0x0C,
        len: 16,
        period_us: 0,
    });
    let f = host
        .wait_type(Duration::from_secs(1), MessageType::Nack)
        .unwrap();
    let Message::Nack(n) = f.msg else {
        unreachable!()
    };
    assert_eq!(
        (n.ref_type, n.code, n.detail),
        (0x85, NackCode::BadArgument, 3)
    );
}
