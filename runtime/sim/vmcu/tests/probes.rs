//! Protocol version 3 against the virtual MCU over its real pty: the raw I²C messages reach the
//! emulated EZO circuits (`pipebot-sim-ezo`) with the TWI's 100 kHz timing, the water along the
//! route (a plume) reaches the probes, and the analog stream carries the plant's line pressure.
//! Timing is judged from the MCU's own time stamps.

use std::any::Any;
use std::fs::{File, OpenOptions};
use std::io::{ErrorKind, Read, Write};
use std::os::fd::AsFd;
use std::os::unix::fs::OpenOptionsExt;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{Receiver, unbounded};
use nix::fcntl::OFlag;
use nix::poll::{PollFd, PollFlags, PollTimeout, poll};
use pipebot_sim_ezo::{Circuit, CircuitFault, ProbeModel, SimCircuit, WaterState};
use pipebot_vmcu::{
    ImuTruth, Plant, Plume, SimplePlant, SimplePlantParams, VirtualMcu, VmcuConfig, WaterProfile,
    WheelDrive, raw_transaction_us,
};
use pipebot_wire::{
    AnalogConfigure, AnalogSample, Decoder, Direction, Faults, Frame, HelloRequest, I2cRawOp,
    I2cRawRead, I2cRawResult, I2cRawStatus, I2cRawWrite, Message, MessageType, NackCode,
    PROTOCOL_VERSION, StatusConfigure, crc32c, encode_to_buf,
};

// ---------------------------------------------------------------------------------------------
// A minimal host.

struct Host {
    file: Arc<File>,
    rx: Receiver<Frame>,
    stop: Arc<AtomicBool>,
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
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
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
                        return;
                    }
                    if !ev.contains(PollFlags::POLLIN) {
                        continue;
                    }
                    match (&*file).read(&mut buf) {
                        Ok(0) => return,
                        Ok(n) => dec.push(&buf[..n], |r| {
                            if let Ok(frame) = r {
                                let _ = tx.send(frame);
                            }
                        }),
                        Err(e) if e.kind() == ErrorKind::WouldBlock => {}
                        Err(_) => return,
                    }
                }
            })
        };
        Self {
            file,
            rx,
            stop,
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

    /// Several messages in one write: they arrive at the same MCU instant.
    fn send_batch(&mut self, msgs: &[Message]) {
        let mut all = Vec::new();
        for m in msgs {
            all.extend(self.wire(*m));
        }
        self.write_raw(&all);
    }

    fn wait(&self, timeout: Duration, mut pred: impl FnMut(&Frame) -> bool) -> Option<Frame> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.checked_duration_since(Instant::now())?;
            let f = self.rx.recv_timeout(left).ok()?;
            if pred(&f) {
                return Some(f);
            }
        }
    }

    fn collect(&self, dur: Duration) -> Vec<Frame> {
        let deadline = Instant::now() + dur;
        let mut v = Vec::new();
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            match self.rx.recv_timeout(left) {
                Ok(f) => v.push(f),
                Err(_) => break,
            }
        }
        v
    }

    fn drain(&self) {
        while self.rx.try_recv().is_ok() {}
    }

    /// Waits for the boot Hello, answers it (so the MCU stops repeating it) and turns the
    /// periodic Status off, so that only what a test asks for arrives.
    fn up(&mut self) {
        self.wait(Duration::from_secs(3), |f| {
            f.msg_type() == MessageType::Hello
        })
        .expect("no Hello");
        self.send(HelloRequest);
        self.send(StatusConfigure { period_ms: 0 });
        std::thread::sleep(Duration::from_millis(30));
        self.drain();
    }

    fn next_tag(&mut self) -> u8 {
        self.tag = self.tag.wrapping_add(1);
        self.tag
    }

    /// The result with `tag`, and its header time stamp.
    fn result(&self, tag: u8) -> (u32, I2cRawResult) {
        let f = self
            .wait(
                Duration::from_secs(2),
                |f| matches!(f.msg, Message::I2cRawResult(r) if r.tag == tag),
            )
            .unwrap_or_else(|| panic!("no I2cRawResult with tag {tag}"));
        let Message::I2cRawResult(r) = f.msg else {
            unreachable!()
        };
        (f.time_us, r)
    }

    fn raw_write(&mut self, addr: u8, bytes: &[u8]) -> I2cRawResult {
        let tag = self.next_tag();
        self.send(I2cRawWrite::new(tag, addr, bytes).unwrap());
        self.result(tag).1
    }

    fn raw_read(&mut self, addr: u8, count: u8) -> I2cRawResult {
        let tag = self.next_tag();
        self.send(I2cRawRead { tag, addr, count });
        self.result(tag).1
    }

    /// An EZO command and its reply after `delay_ms`: (response code, text up to the NUL).
    fn ezo(&mut self, addr: u8, command: &str, delay_ms: u64) -> (u8, String) {
        let w = self.raw_write(addr, command.as_bytes());
        assert_eq!(
            (w.op, w.status, w.len),
            (I2cRawOp::Write, I2cRawStatus::Ok, 0)
        );
        std::thread::sleep(Duration::from_millis(delay_ms));
        let r = self.raw_read(addr, 32);
        assert_eq!(
            (r.op, r.status, r.len),
            (I2cRawOp::Read, I2cRawStatus::Ok, 32)
        );
        let text = r.bytes()[1..].split(|&b| b == 0).next().unwrap_or(&[]);
        (r.data[0], String::from_utf8_lossy(text).into_owned())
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

/// A plant whose line pressure a test sets (the simple plant's default is a constant 300 kPa).
struct PressurePlant {
    inner: SimplePlant,
    kpa: Option<f64>,
}

impl Plant for PressurePlant {
    fn step(&mut self, dt_s: f64, drive: &[WheelDrive; 3]) {
        self.inner.step(dt_s, drive);
    }
    fn imu(&self) -> ImuTruth {
        self.inner.imu()
    }
    fn range_ahead_m(&self) -> Option<f64> {
        self.inner.range_ahead_m()
    }
    fn wheel_angles_rad(&self) -> [f64; 3] {
        self.inner.wheel_angles_rad()
    }
    fn wheel_speeds_rad_s(&self) -> [f64; 3] {
        self.inner.wheel_speeds_rad_s()
    }
    fn battery_v(&self) -> f64 {
        self.inner.battery_v()
    }
    fn motor_currents_a(&self) -> [f64; 3] {
        self.inner.motor_currents_a()
    }
    fn arc_length_m(&self) -> f64 {
        self.inner.arc_length_m()
    }
    fn speed_m_s(&self) -> f64 {
        self.inner.speed_m_s()
    }
    fn line_pressure_kpa(&self) -> f64 {
        self.kpa.unwrap_or_else(|| self.inner.line_pressure_kpa())
    }
    fn as_any(&self) -> &dyn Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}

fn spawn(cfg: VmcuConfig) -> (VirtualMcu, Host) {
    let plant = PressurePlant {
        inner: SimplePlant::new(SimplePlantParams::default()),
        kpa: None,
    };
    let vmcu = VirtualMcu::spawn(cfg, Box::new(plant)).unwrap();
    let mut host = Host::open(&vmcu.port_path());
    host.up();
    (vmcu, host)
}

/// Water at 25 °C, so that the circuits' default temperature compensation (25 °C) is exact.
fn water_25c() -> WaterState {
    WaterState {
        temp_c: 25.0,
        ..WaterState::default()
    }
}

/// Error-free probes of `circuits` that settle in 0.2 s, starting at the truth.
fn fast_ideal_probes(vmcu: &VirtualMcu, circuits: &'static [Circuit]) {
    vmcu.with_ezo(move |bus| {
        for &c in circuits {
            let probe = ProbeModel {
                time_constant_s: 0.2,
                initial: None,
                ..ProbeModel::ideal(c)
            };
            bus.replace(SimCircuit::new(c, probe, 7));
        }
    });
}

fn value(text: &str) -> f64 {
    text.split(',')
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("not a reading: {text:?}"))
}

/// Builds a delimited frame of any payload (the codec refuses to encode invalid fields).
fn raw_frame(ty: u8, seq: u16, payload: &[u8]) -> Vec<u8> {
    let mut raw = vec![PROTOCOL_VERSION, ty];
    raw.extend_from_slice(&seq.to_le_bytes());
    raw.extend_from_slice(&[0; 4]);
    raw.extend_from_slice(payload);
    let crc = crc32c(&raw);
    raw.extend_from_slice(&crc.to_le_bytes());
    // COBS (PROTOCOL.md section 3), raw frames are shorter than 254 bytes.
    let mut out = vec![0u8; raw.len() + 1];
    let (mut code_at, mut o, mut code) = (0usize, 1usize, 1u8);
    for &b in &raw {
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

/// The EZO pH "R" over the pty: a read before the 900 ms processing delay answers 254 (still
/// processing), one after it 1 and the reading of the water (7.4 with an ideal probe); a second
/// read answers 255 (no data). The header stamps show the TWI at 100 kHz: a write of `R` and a
/// read sent in one batch start 200 µs apart.
#[test]
fn an_ezo_ph_reading_goes_through_the_raw_messages_with_its_delays() {
    let (vmcu, mut host) = spawn(VmcuConfig {
        water: WaterProfile {
            base: water_25c(),
            plumes: Vec::new(),
        },
        ..VmcuConfig::default()
    });
    fast_ideal_probes(&vmcu, &[Circuit::Ph]);
    std::thread::sleep(Duration::from_millis(300));

    let (w, r) = (host.next_tag(), host.next_tag());
    host.send_batch(&[
        I2cRawWrite::new(w, 0x63, b"R").unwrap().into(),
        I2cRawRead {
            tag: r,
            addr: 0x63,
            count: 7,
        }
        .into(),
    ]);
    let (tw, rw) = host.result(w);
    let (tr, rr) = host.result(r);
    assert_eq!((rw.op, rw.status), (I2cRawOp::Write, I2cRawStatus::Ok));
    assert_eq!(
        tr.wrapping_sub(tw),
        raw_transaction_us(1) as u32,
        "R takes 200 µs"
    );
    assert_eq!(
        (rr.op, rr.status, rr.len),
        (I2cRawOp::Read, I2cRawStatus::Ok, 7)
    );
    assert_eq!(rr.bytes(), [254, 0, 0, 0, 0, 0, 0], "still processing");

    std::thread::sleep(Duration::from_millis(950));
    let reply = host.raw_read(0x63, 7);
    assert_eq!(reply.data[0], 1, "{reply:?}");
    let text = String::from_utf8_lossy(&reply.bytes()[1..6]).into_owned();
    assert!((value(&text) - 7.4).abs() < 0.005, "pH {text:?}");
    assert_eq!(reply.data[6], 0, "NUL after the reading");
    assert_eq!(
        host.raw_read(0x63, 2).bytes(),
        [255, 0],
        "no data the second time"
    );

    // No circuit at 0x70: the address is not acknowledged, the Status says I2C_ERROR.
    let absent = host.raw_read(0x70, 32);
    assert_eq!((absent.status, absent.len), (I2cRawStatus::AddressNack, 0));
    host.send(StatusConfigure { period_ms: 20 });
    let st = host
        .wait(Duration::from_secs(1), |f| {
            f.msg_type() == MessageType::Status
        })
        .expect("Status");
    let Message::Status(st) = st.msg else {
        unreachable!()
    };
    assert!(st.faults.contains(Faults::I2C_ERROR), "{st:?}");
    let stats = vmcu.stats();
    assert_eq!((stats.raw_requests, stats.raw_busy), (5, 0));
}

/// Six 32-byte reads sent at once to a queue of four: four run back to back, each 2990 µs
/// (the TWI at 100 kHz), two are answered Busy at once; every tag is answered exactly once.
/// A Silent circuit's transaction is never reported, and counted.
#[test]
fn raw_requests_beyond_the_queue_are_answered_busy_and_each_tag_once() {
    let (vmcu, mut host) = spawn(VmcuConfig::default());
    let tags: Vec<u8> = (0..6).map(|_| host.next_tag()).collect();
    let msgs: Vec<Message> = tags
        .iter()
        .map(|&tag| {
            I2cRawRead {
                tag,
                addr: 0x64,
                count: 32,
            }
            .into()
        })
        .collect();
    host.send_batch(&msgs);
    let frames = host.collect(Duration::from_millis(300));
    let results: Vec<(u32, I2cRawResult)> = frames
        .iter()
        .filter_map(|f| match f.msg {
            Message::I2cRawResult(r) => Some((f.time_us, r)),
            _ => None,
        })
        .collect();
    assert_eq!(results.len(), 6, "{results:?}");
    let mut answered: Vec<u8> = results.iter().map(|(_, r)| r.tag).collect();
    answered.sort_unstable();
    assert_eq!(answered, tags);
    let busy: Vec<u8> = results
        .iter()
        .filter(|(_, r)| r.status == I2cRawStatus::Busy)
        .map(|(_, r)| r.tag)
        .collect();
    assert_eq!(busy, tags[4..], "the last two are refused");
    let ok: Vec<(u32, I2cRawResult)> = results
        .iter()
        .copied()
        .filter(|(_, r)| r.status == I2cRawStatus::Ok)
        .collect();
    assert_eq!(ok.len(), 4);
    for pair in ok.windows(2) {
        assert_eq!(
            pair[1].0.wrapping_sub(pair[0].0),
            raw_transaction_us(32) as u32
        );
        assert!(pair[0].1.tag < pair[1].1.tag, "in order of arrival");
    }
    // Nothing pending on the EC circuit: 255 and NUL padding.
    assert_eq!(ok[0].1.data[..3], [255, 0, 0]);
    assert_eq!(vmcu.stats().raw_busy, 2);

    vmcu.with_ezo(|bus| bus.circuit_mut(Circuit::Ec).set_fault(CircuitFault::Silent));
    let tag = host.next_tag();
    host.send(I2cRawRead {
        tag,
        addr: 0x64,
        count: 32,
    });
    let none = host.wait(
        Duration::from_millis(300),
        |f| matches!(f.msg, Message::I2cRawResult(r) if r.tag == tag),
    );
    assert!(
        none.is_none(),
        "a silent circuit's transaction is not reported"
    );
    assert_eq!(vmcu.stats().raw_unreported, 1);
    // The bus is free again afterwards: another circuit answers.
    assert_eq!(host.raw_read(0x63, 1).status, I2cRawStatus::Ok);
}

/// The operational limits of PROTOCOL.md section 5 for the new messages are Nacked
/// `BadArgument` with the field's offset, the invalid fields `InvalidField`, and nothing is
/// executed.
#[test]
fn raw_and_analog_limits_are_nacked_with_the_fields_offset() {
    let (vmcu, host) = spawn(VmcuConfig::default());
    let cases: Vec<(Vec<u8>, u8, NackCode, u8)> = vec![
        (
            raw_frame(0x8B, 100, &[[1, 0x80, 1].as_slice(), &[b'R'; 32]].concat()),
            0x8B,
            NackCode::BadArgument,
            1,
        ),
        (
            raw_frame(0x8B, 101, &[[1, 0x63, 0].as_slice(), &[0; 32]].concat()),
            0x8B,
            NackCode::BadArgument,
            2,
        ),
        (
            raw_frame(0x8B, 102, &[[1, 0x63, 33].as_slice(), &[0; 32]].concat()),
            0x8B,
            NackCode::InvalidField,
            2,
        ),
        (
            raw_frame(0x8C, 103, &[1, 0xFF, 1]),
            0x8C,
            NackCode::BadArgument,
            1,
        ),
        (
            raw_frame(0x8C, 104, &[1, 0x63, 0]),
            0x8C,
            NackCode::BadArgument,
            2,
        ),
        (
            raw_frame(0x8C, 105, &[1, 0x63, 200]),
            0x8C,
            NackCode::InvalidField,
            2,
        ),
        (
            raw_frame(0x8D, 106, &[16, 100, 0]),
            0x8D,
            NackCode::BadArgument,
            0,
        ),
        (
            raw_frame(0x8D, 107, &[0, 9, 0]),
            0x8D,
            NackCode::BadArgument,
            1,
        ),
        // A wrong length for the type (the CRC is right).
        (
            raw_frame(0x8C, 108, &[1, 0x63]),
            0x8C,
            NackCode::BadLength,
            0,
        ),
    ];
    for (wire, ty, code, detail) in cases {
        host.write_raw(&wire);
        let f = host
            .wait(Duration::from_secs(1), |f| {
                f.msg_type() == MessageType::Nack
            })
            .expect("a Nack");
        let Message::Nack(n) = f.msg else {
            unreachable!()
        };
        assert_eq!((n.ref_type, n.code, n.detail), (ty, code, detail), "{n:?}");
        std::thread::sleep(Duration::from_millis(12)); // past the 10 ms Nack rate limit
    }
    let frames = host.collect(Duration::from_millis(200));
    assert!(
        frames
            .iter()
            .all(|f| !matches!(f.msg, Message::I2cRawResult(_) | Message::AnalogSample(_))),
        "nothing was executed: {frames:?}"
    );
    assert_eq!(vmcu.stats().raw_requests, 0);
}

/// The analog stream: A1 every 20 ms carries the plant's line pressure through the transducer
/// (300 kPa on 1 MPa: 348 counts; 450 kPa: 471), on an exact 20 ms grid of MCU stamps with the
/// index counting slots; another channel reads the floating pin; period 0 stops it.
#[test]
fn the_analog_stream_samples_the_plants_line_pressure_on_its_grid() {
    let (vmcu, mut host) = spawn(VmcuConfig::default());
    host.send(AnalogConfigure {
        channel: 1,
        period_ms: 20,
    });
    let samples = |frames: &[Frame]| -> Vec<(u32, AnalogSample)> {
        frames
            .iter()
            .filter_map(|f| match f.msg {
                Message::AnalogSample(s) => Some((f.time_us, s)),
                _ => None,
            })
            .collect()
    };
    let first = samples(&host.collect(Duration::from_millis(300)));
    assert!(first.len() >= 10, "{} samples", first.len());
    for (i, (t, s)) in first.iter().enumerate() {
        assert_eq!((s.channel, s.index, s.counts), (1, i as u16, 348), "{s:?}");
        assert_eq!(*t, s.sample_time_us, "the header carries the sample's time");
    }
    for pair in first.windows(2) {
        assert_eq!(pair[1].1.sample_time_us - pair[0].1.sample_time_us, 20_000);
    }

    vmcu.with_plant(|p| {
        p.as_any_mut().downcast_mut::<PressurePlant>().unwrap().kpa = Some(450.0);
    });
    std::thread::sleep(Duration::from_millis(50));
    host.drain();
    let raised = samples(&host.collect(Duration::from_millis(100)));
    assert!(!raised.is_empty() && raised.iter().all(|(_, s)| s.counts == 471));
    assert_eq!(vmcu.truth().line_pressure_kpa, 450.0);

    host.send(AnalogConfigure {
        channel: 5,
        period_ms: 50,
    });
    let other: Vec<(u32, AnalogSample)> = samples(&host.collect(Duration::from_millis(200)))
        .into_iter()
        .skip_while(|(_, s)| s.channel == 1)
        .collect();
    assert!(!other.is_empty());
    assert!(other.iter().all(|(_, s)| s.channel == 5 && s.counts == 0));
    assert_eq!(other[0].1.index, 0, "a new configure restarts the index");

    host.send(AnalogConfigure {
        channel: 0,
        period_ms: 0,
    });
    std::thread::sleep(Duration::from_millis(30));
    host.drain();
    assert!(samples(&host.collect(Duration::from_millis(200))).is_empty());
    assert!(vmcu.stats().analog_samples >= 14);
}

/// The plume: the probes see the water of the robot's arc length. The simple plant's robot sits
/// at 0 m; a plume over −10 … 10 m makes EC 1500 µS/cm and ORP 250 mV there, and without it the
/// base water's 450 µS/cm and 650 mV return.
#[test]
fn the_ec_and_orp_probes_see_the_plume_at_the_robots_arc_length() {
    let plume = Plume {
        start_m: -10.0,
        end_m: 10.0,
        ramp_m: 2.0,
        ec_us_cm: 1500.0,
        orp_mv: 250.0,
        ph: None,
        do_mg_l: None,
    };
    let (vmcu, mut host) = spawn(VmcuConfig {
        water: WaterProfile {
            base: water_25c(),
            plumes: vec![plume],
        },
        ..VmcuConfig::default()
    });
    fast_ideal_probes(&vmcu, &[Circuit::Ec, Circuit::Orp]);
    std::thread::sleep(Duration::from_millis(1500));
    let truth = vmcu.truth();
    assert_eq!((truth.water.ec_us_cm, truth.water.orp_mv), (1500.0, 250.0));
    let (code, ec) = host.ezo(0x64, "R", 650);
    assert_eq!(code, 1);
    assert!((value(&ec) - 1500.0).abs() < 15.0, "EC {ec:?}");
    let (code, orp) = host.ezo(0x62, "R", 950);
    assert_eq!(code, 1);
    assert!((value(&orp) - 250.0).abs() < 1.0, "ORP {orp:?}");

    vmcu.set_water_profile(WaterProfile {
        base: water_25c(),
        plumes: Vec::new(),
    });
    std::thread::sleep(Duration::from_millis(1500));
    let (_, ec) = host.ezo(0x64, "R", 650);
    assert!((value(&ec) - 450.0).abs() < 5.0, "EC {ec:?}");
    let (_, orp) = host.ezo(0x62, "R", 950);
    assert!((value(&orp) - 650.0).abs() < 1.0, "ORP {orp:?}");
}

/// `[sim.water]` reaches the emulator through `VmcuConfig::from_config`: the base water is the
/// truth at the robot, a plume over the robot's arc length (the simple plant's robot sits at
/// 0 m) changes its conductivity and ORP only, the circuits named `absent` do not acknowledge
/// their address (from the first transaction on), the `fouled` probes are fouled, the others
/// clean and present; `[probes]` places the pressure transducer (channel, full scale).
#[test]
fn the_sim_water_section_sets_the_water_the_plumes_and_the_probe_faults() {
    let mut config = pipebot_config::Config::default();
    let w = &mut config.sim.water;
    (w.ph, w.orp_mv, w.ec_us_cm, w.do_mg_l, w.temp_c) = (7.9, 610.0, 380.0, 8.2, 9.5);
    w.plumes = vec![pipebot_config::SimPlume {
        start_m: -5.0,
        end_m: 5.0,
        ramp_m: 1.0,
        ec_us_cm: 1200.0,
        orp_mv: 300.0,
    }];
    w.absent = vec!["orp".into()];
    w.fouled = vec!["ph".into(), "do".into()];
    config.probes.pressure_channel = 3;
    config.probes.pressure_full_scale_kpa = 1600.0;
    let cfg = VmcuConfig::from_config(&config);
    assert_eq!(
        (cfg.pressure.channel, cfg.pressure.full_scale_kpa),
        (3, 1600.0)
    );
    let (vmcu, mut host) = spawn(cfg);
    let truth = vmcu.truth().water;
    assert_eq!(
        (
            truth.ph,
            truth.orp_mv,
            truth.ec_us_cm,
            truth.do_mg_l,
            truth.temp_c
        ),
        (7.9, 300.0, 1200.0, 8.2, 9.5),
        "the plume's EC and ORP over the base's pH, DO and temperature"
    );
    let (faults, fouled) = vmcu.with_ezo(|bus| {
        let faults: Vec<CircuitFault> = Circuit::ALL
            .iter()
            .map(|&c| bus.circuit(c).fault())
            .collect();
        let fouled: Vec<bool> = Circuit::ALL
            .iter()
            .map(|&c| {
                matches!(
                    bus.circuit(c).probe().condition,
                    pipebot_sim_ezo::ProbeCondition::Fouled { .. }
                )
            })
            .collect();
        (faults, fouled)
    });
    // Circuit::ALL: pH, ORP, EC, DO, RTD.
    use CircuitFault::{Absent, None as Fine};
    assert_eq!(faults, [Fine, Absent, Fine, Fine, Fine]);
    assert_eq!(fouled, [true, false, false, true, false]);
    let orp = host.raw_read(0x62, 32);
    assert_eq!(orp.status, I2cRawStatus::AddressNack, "the absent ORP");
    let ph = host.raw_write(0x63, b"R");
    assert_eq!(ph.status, I2cRawStatus::Ok, "the present pH");
    // The transducer on A3 at 1.6 MPa full scale: 300 kPa is 1024·(0.1 + 0.8·300/1600) = 256.
    host.send(AnalogConfigure {
        channel: 3,
        period_ms: 20,
    });
    let s = host
        .wait(Duration::from_secs(1), |f| {
            matches!(f.msg, Message::AnalogSample(_))
        })
        .expect("an analog sample");
    let Message::AnalogSample(s) = s.msg else {
        unreachable!()
    };
    assert_eq!((s.channel, s.counts), (3, 256));
}
