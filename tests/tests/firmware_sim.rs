//! Hardware-in-the-loop checks of the real MCU firmware: `drivers/firmware/mega2560` built with
//! avr-gcc and run in simavr by the simulation bench (`drivers/firmware/simbench`), its UART on
//! a pty, against the daemon's real driver thread (`pipebot_node::McuNode`). The bench plays
//! the devices (BMI160 register file, HC-SR04 echoes, encoder pulse trains, battery on ADC0)
//! and prints the L298N pins it reads back; the test plays the controller and the watchdog,
//! like `hil.rs` does against the virtual MCU.
//!
//! The bench runs the AVR paced to real time. Times are judged from stamps (the bench's MCU
//! time for pins and received frames, the samples' host stamps), not from wall-clock margins.
//! Skipped with a printed reason when avr-gcc or the simavr headers are not installed (Debian:
//! gcc-avr avr-libc binutils-avr simavr libsimavr-dev).

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, Publisher, Subscriber};
use pipebot_config::Config;
use pipebot_msgs::{
    IMU_FLAG_ACCEL_SATURATED, ImuSample, LinkState, LinkStats, MotorCommand, MotorMode, Phase,
    RangeSample, RangeStatus, SafetyMode, SafetyState, WheelState, source, topics,
};
use pipebot_node::McuNode;
use pipebot_system_tests::TestBus;
use pipebot_wire::{Capabilities, ResetCause};

const G: f64 = 9.80665;
/// The bench's simulated specific force, m/s² (sensor axes): tilted so every axis has a sign.
const ACCEL: [f64; 3] = [1.0, -2.0, 9.0];
/// The bench's simulated rotation rate, rad/s.
const GYRO: [f64; 3] = [0.5, -0.25, 0.125];
/// One test at a time: each runs a real-time simulation that needs a core of its own.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The firmware ELF and the bench binary, built once per test process; `None` (with the
/// reason printed) when the toolchain is missing.
fn built() -> Option<&'static (PathBuf, PathBuf)> {
    static BUILT: OnceLock<Option<(PathBuf, PathBuf)>> = OnceLock::new();
    BUILT
        .get_or_init(|| {
            let have_avr_gcc = Command::new("avr-gcc")
                .arg("--version")
                .stdout(Stdio::null())
                .status()
                .is_ok_and(|s| s.success());
            if !have_avr_gcc {
                println!(
                    "skipped: avr-gcc not found (apt-get install gcc-avr avr-libc binutils-avr)"
                );
                return None;
            }
            if !Path::new("/usr/include/simavr/sim_avr.h").exists() {
                println!(
                    "skipped: simavr headers not found (apt-get install simavr libsimavr-dev)"
                );
                return None;
            }
            let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
            let target = std::env::var_os("CARGO_TARGET_DIR")
                .map(PathBuf::from)
                .unwrap_or_else(|| root.join("target"));
            let out = target.join("firmware");
            let make = |dir: &str, sub: &str| {
                let o = Command::new("make")
                    .arg("-C")
                    .arg(root.join(dir))
                    .arg(format!("OUT={}", out.join(sub).display()))
                    .output()
                    .expect("run make");
                let text = String::from_utf8_lossy(&o.stdout).into_owned()
                    + &String::from_utf8_lossy(&o.stderr);
                assert!(o.status.success(), "make in {dir} failed:\n{text}");
                text
            };
            let fw = make("drivers/firmware/mega2560", "mega2560");
            if let Some(line) = fw.lines().find(|l| l.starts_with("firmware:")) {
                println!("{line}");
            }
            make("drivers/firmware/simbench", "simbench");
            Some((
                out.join("mega2560/pipebot-mega2560.elf"),
                out.join("simbench/pipebot-simbench"),
            ))
        })
        .as_ref()
}

/// The firmware built for 250 000 baud (a quarter of the default line rate, still exact on
/// the Mega's clock), for the test that overflows the transmit buffers: at 1 Mbaud the AVR
/// runs out of CPU time before its transmit rings fill. `None` when the toolchain is missing.
fn built_250k() -> Option<&'static PathBuf> {
    static BUILT: OnceLock<Option<PathBuf>> = OnceLock::new();
    BUILT
        .get_or_init(|| {
            built()?;
            let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
            let target = std::env::var_os("CARGO_TARGET_DIR")
                .map(PathBuf::from)
                .unwrap_or_else(|| root.join("target"));
            let out = target.join("firmware").join("mega2560-250k");
            let o = Command::new("make")
                .arg("-C")
                .arg(root.join("drivers/firmware/mega2560"))
                .arg(format!("OUT={}", out.display()))
                .arg("BAUD=250000UL")
                .output()
                .expect("run make");
            assert!(
                o.status.success(),
                "make BAUD=250000UL failed:\n{}{}",
                String::from_utf8_lossy(&o.stdout),
                String::from_utf8_lossy(&o.stderr)
            );
            Some(out.join("pipebot-mega2560.elf"))
        })
        .as_ref()
}

/// L298N pins of one channel as the bench read them back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Pins {
    in1: bool,
    in2: bool,
    /// EN compare value, 0…255 (255 = constantly high).
    pwm: u8,
}

/// A `MOTOR` line: the outputs changed at `us` (MCU time since the last reset).
#[derive(Debug, Clone, Copy)]
struct MotorLine {
    us: f64,
    pins: [Pins; 3],
}

const FULL_BRAKE: [Pins; 3] = [Pins {
    in1: false,
    in2: false,
    pwm: 255,
}; 3];

/// The simulation bench process.
struct Bench {
    child: Child,
    stdin: ChildStdin,
    lines: Arc<Mutex<Vec<String>>>,
    port: String,
}

impl Bench {
    fn start(elf: &Path, bench: &Path, args: &[&str]) -> Self {
        let mut child = Command::new(bench)
            .arg(elf)
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start the simulation bench");
        let stdin = child.stdin.take().unwrap();
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut first = String::new();
        out.read_line(&mut first).unwrap();
        let port = first
            .strip_prefix("PTY ")
            .unwrap_or_else(|| panic!("bench printed {first:?} instead of its pty"))
            .trim()
            .to_owned();
        let lines = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&lines);
        std::thread::spawn(move || {
            for line in out.lines() {
                let Ok(line) = line else { break };
                sink.lock().unwrap().push(line);
            }
        });
        Self {
            child,
            stdin,
            lines,
            port,
        }
    }

    fn send(&mut self, cmd: &str) {
        writeln!(self.stdin, "{cmd}").expect("bench stdin");
    }

    fn lines(&self, prefix: &str) -> Vec<Vec<f64>> {
        self.lines
            .lock()
            .unwrap()
            .iter()
            .filter_map(|l| l.strip_prefix(prefix))
            .map(|rest| {
                rest.split_whitespace()
                    .flat_map(|w| w.split(':'))
                    .map(|w| w.parse().unwrap_or(f64::NAN))
                    .collect()
            })
            .collect()
    }

    fn motor_log(&self) -> Vec<MotorLine> {
        self.lines
            .lock()
            .unwrap()
            .iter()
            .filter_map(|l| l.strip_prefix("MOTOR "))
            .map(|rest| {
                let mut w = rest.split_whitespace();
                let us = w.next().unwrap().parse().unwrap();
                let pins = core::array::from_fn(|_| {
                    let (dir, pwm) = w.next().unwrap().split_once(':').unwrap();
                    Pins {
                        in1: dir.as_bytes()[0] == b'1',
                        in2: dir.as_bytes()[1] == b'1',
                        pwm: pwm.parse().unwrap(),
                    }
                });
                MotorLine { us, pins }
            })
            .collect()
    }

    /// Worst lag behind real time so far, ms.
    fn max_lag_ms(&self) -> f64 {
        self.lines("STAT ").last().map_or(0.0, |s| s[1])
    }

    fn clear(&self) {
        self.lines.lock().unwrap().clear();
    }
}

impl Drop for Bench {
    fn drop(&mut self) {
        let _ = writeln!(self.stdin, "quit");
        let end = Instant::now() + Duration::from_secs(2);
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The daemon's driver thread against the bench, stepped by the test.
struct Rig {
    bench: Bench,
    node: McuNode,
    imu: Vec<ImuSample>,
    range: Vec<RangeSample>,
    wheels: Vec<WheelState>,
    link: Vec<LinkStats>,
    imu_sub: Subscriber<ImuSample>,
    range_sub: Subscriber<RangeSample>,
    wheels_sub: Subscriber<WheelState>,
    link_sub: Subscriber<LinkStats>,
    cmd_pub: Publisher<MotorCommand>,
    safety_pub: Publisher<SafetyState>,
    command: Option<[f32; 3]>,
    armed: bool,
    next_cmd: Instant,
    next_safety: Instant,
    config: Config,
    _bus: Bus,
}

impl Rig {
    fn start(bus: &TestBus, mut config: Config, bench: Bench) -> Self {
        config.link.port = bench.port.clone();
        let b = bus.open("firmware-sim");
        let node = McuNode::new(&b, &config).expect("start the driver thread");
        let now = Instant::now();
        Self {
            imu_sub: b.subscriber(&topics::IMU).unwrap(),
            range_sub: b.subscriber(&topics::RANGE).unwrap(),
            wheels_sub: b.subscriber(&topics::WHEELS).unwrap(),
            link_sub: b.subscriber(&topics::LINK).unwrap(),
            cmd_pub: b
                .publisher(&topics::MOTOR_CMD, source::id(source::CONTROLLER, 0))
                .unwrap(),
            safety_pub: b
                .publisher(&topics::SAFETY, source::id(source::WATCHDOG, 0))
                .unwrap(),
            bench,
            node,
            imu: Vec::new(),
            range: Vec::new(),
            wheels: Vec::new(),
            link: Vec::new(),
            command: None,
            armed: false,
            next_cmd: now,
            next_safety: now,
            config,
            _bus: b,
        }
    }

    fn step(&mut self) {
        let now = Instant::now();
        let now_ns = pipebot_bus::monotonic_ns();
        if let Some(volts) = self.command
            && now >= self.next_cmd
        {
            self.next_cmd = now + Duration::from_millis(5);
            let mut c = MotorCommand {
                volts,
                modes: [MotorMode::Drive.into(); 3],
                phase: Phase::Track.into(),
                ..Default::default()
            };
            c.header.stamp_ns = now_ns;
            self.cmd_pub.publish(c).unwrap();
        }
        if self.armed && now >= self.next_safety {
            self.next_safety = now + Duration::from_millis(20);
            let mut s = SafetyState {
                armed: 1,
                mode: SafetyMode::Normal.into(),
                ..Default::default()
            };
            s.header.stamp_ns = now_ns;
            self.safety_pub.publish(s).unwrap();
        }
        self.node.step();
        while let Some(s) = self.imu_sub.receive_copy().unwrap() {
            self.imu.push(s);
        }
        while let Some(s) = self.range_sub.receive_copy().unwrap() {
            self.range.push(s);
        }
        while let Some(s) = self.wheels_sub.receive_copy().unwrap() {
            self.wheels.push(s);
        }
        while let Some(s) = self.link_sub.receive_copy().unwrap() {
            self.link.push(s);
        }
    }

    fn run_for(&mut self, d: Duration) {
        let end = Instant::now() + d;
        while Instant::now() < end {
            self.step();
        }
    }

    /// Steps until `cond` holds; panics naming `what` after `limit` (a generous bound).
    fn run_until(&mut self, what: &str, limit: Duration, mut cond: impl FnMut(&Rig) -> bool) {
        let end = Instant::now() + limit;
        while !cond(self) {
            assert!(
                Instant::now() < end,
                "timed out waiting for: {what} (bench lag {:.1} ms; link {:?}, IMU driver {:?}, \
                 {} IMU samples; link stats {:?})",
                self.bench.max_lag_ms(),
                self.node.link_state(),
                self.node.imu().state(),
                self.imu.len(),
                self.node.link().stats()
            );
            self.step();
        }
    }

    fn wait_streaming(&mut self) {
        self.run_until("link up and IMU streaming", Duration::from_secs(20), |r| {
            r.node.link_state() == LinkState::Up && r.imu.len() >= 5
        });
    }

    fn clear(&mut self) {
        self.imu.clear();
        self.range.clear();
        self.wheels.clear();
        self.link.clear();
    }

    fn errors(&self) -> u64 {
        let s = self.node.link().stats();
        s.crc_errors
            + s.length_errors
            + s.invalid_fields
            + s.cobs_errors
            + s.oversize_errors
            + s.version_errors
            + s.unknown_types
    }
}

fn config() -> Config {
    let mut c = Config::default();
    // Fast offset compensation would zero the reference readings (the bench does not emulate
    // the offset registers).
    c.imu.fast_offset_compensation = false;
    c
}

fn start(
    config: Config,
    args: &[&str],
) -> Option<(std::sync::MutexGuard<'static, ()>, TestBus, Rig)> {
    let (elf, bench) = built()?;
    let turn = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let mut b = Bench::start(elf, bench, args);
    b.send(&format!("accel {} {} {}", ACCEL[0], ACCEL[1], ACCEL[2]));
    b.send(&format!("gyro {} {} {}", GYRO[0], GYRO[1], GYRO[2]));
    b.send(&format!("sound {}", config.sonar.sound_speed_m_s()));
    b.send("battery 12.0");
    let bus = TestBus::new();
    let rig = Rig::start(&bus, config, b);
    // Bound in this order by the callers, so the rig (bench, node) goes first, then the bus,
    // then the turn.
    Some((turn, bus, rig))
}

/// Rate and sensortime steps of the collected IMU samples, then their values.
fn imu_checks(rig: &Rig, accel_range_g: u32, gyro_range_dps: u32, what: &str) {
    let n = rig.imu.len();
    assert!(n > 250, "{what}: only {n} IMU samples");
    let first = rig.imu.first().unwrap().header.stamp_ns;
    let last = rig.imu.last().unwrap().header.stamp_ns;
    let rate = (n - 1) as f64 / ((last - first) as f64 * 1e-9);
    assert!((rate - 200.0).abs() < 10.0, "{what}: IMU rate {rate:.2} Hz");
    // Sensortime advances by one 200 Hz ODR period (128 ticks of 39 µs) per burst; a burst
    // delayed behind a host I²C request may read a few ticks late, never a whole period.
    let mut exact = 0;
    for (k, w) in rig.imu.windows(2).enumerate() {
        let d = w[1].sensor_time.wrapping_sub(w[0].sensor_time) & 0xFF_FFFF;
        assert!(
            (120..=136).contains(&d),
            "{what}: sensortime step {d} at sample {k} of {n} (bench lag {:.1} ms; {:?})",
            rig.bench.max_lag_ms(),
            rig.node.imu().stats()
        );
        exact += usize::from(d == 128);
        assert!(
            w[1].header.stamp_ns > w[0].header.stamp_ns,
            "{what}: stamps at sample {k} of {n}: {} then {} ns (sensortime {} then {}; bench \
             lag {:.1} ms)",
            w[0].header.stamp_ns,
            w[1].header.stamp_ns,
            w[0].sensor_time,
            w[1].sensor_time,
            rig.bench.max_lag_ms()
        );
    }
    assert!(
        exact * 10 >= (n - 1) * 9,
        "{what}: only {exact} of {n} steps are 128 ticks"
    );
    imu_values(rig, accel_range_g, gyro_range_dps, what);
}

/// Every collected IMU sample decodes to the bench's truth within 1.5 LSB.
fn imu_values(rig: &Rig, accel_range_g: u32, gyro_range_dps: u32, what: &str) {
    let lsb_accel = f64::from(accel_range_g) * G / 32768.0;
    let lsb_gyro = (f64::from(gyro_range_dps) / 32768.0).to_radians();
    for s in &rig.imu {
        for i in 0..3 {
            let e = (f64::from(s.accel_m_s2[i]) - ACCEL[i]).abs();
            assert!(
                e <= 1.5 * lsb_accel,
                "{what}: accel[{i}] {} vs {} at ±{accel_range_g} g",
                s.accel_m_s2[i],
                ACCEL[i]
            );
            let e = (f64::from(s.gyro_rad_s[i]) - GYRO[i]).abs();
            assert!(
                e <= 1.5 * lsb_gyro,
                "{what}: gyro[{i}] {} vs {} at ±{gyro_range_dps} °/s",
                s.gyro_rad_s[i],
                GYRO[i]
            );
        }
        assert_eq!(s.flags & IMU_FLAG_ACCEL_SATURATED, 0);
    }
}

#[test]
fn firmware_in_simavr_handshakes_streams_ranges_counts_and_drives() {
    let Some((_turn, _bus, mut rig)) = start(config(), &[]) else {
        return;
    };
    rig.wait_streaming();

    // Handshake: what the firmware says about itself.
    let hello = *rig.node.link().core().hello().expect("a hello");
    assert_eq!(hello.protocol_version, pipebot_wire::PROTOCOL_VERSION);
    assert_eq!(hello.firmware_id_bytes(), b"pbm-1.0");
    assert_eq!(hello.boot_count, 1, "first boot on an erased EEPROM");
    assert!(
        hello
            .capabilities
            .contains(Capabilities::PERSISTENT_BOOT_COUNT)
    );
    assert!(hello.capabilities.contains(Capabilities::WATCHDOG));
    assert!(!hello.capabilities.contains(Capabilities::CURRENT_SENSE));
    assert_eq!(hello.reset_cause, ResetCause::POWER_ON);

    // IMU streaming and scaling at the configured ranges.
    rig.clear();
    rig.run_for(Duration::from_secs(2));
    let (ag, gd) = (rig.config.imu.accel_range_g, rig.config.imu.gyro_range_dps);
    imu_checks(&rig, ag, gd, "default ranges");

    // Ranges: echo widths from the simulated HC-SR04, and no echo without a wall.
    for d in [0.3, 1.5, 3.5] {
        rig.bench.send(&format!("sonar {d}"));
        rig.run_for(Duration::from_millis(150)); // measurements begun before the move
        rig.clear();
        rig.run_until("three range samples", Duration::from_secs(5), |r| {
            r.range.len() >= 3
        });
        for s in &rig.range {
            assert_eq!(s.status.get(), Some(RangeStatus::Valid), "at {d} m");
            assert!(
                (f64::from(s.range_m) - d).abs() < 0.01,
                "{} m for {d} m",
                s.range_m
            );
        }
    }
    rig.bench.send("sonar -1");
    rig.run_for(Duration::from_millis(150));
    rig.clear();
    rig.run_until("two range samples", Duration::from_secs(5), |r| {
        r.range.len() >= 2
    });
    for s in &rig.range {
        assert_eq!(s.status.get(), Some(RangeStatus::NoEcho));
        assert!(s.range_m.is_nan());
    }

    // Wheel velocity from the encoder pulse trains (x4 counts per wheel revolution).
    let r = &rig.config.robot;
    let counts_per_rad = 4.0 * f64::from(r.encoder_ppr) * r.gear_ratio / std::f64::consts::TAU;
    let omega = [5.0, -3.0, 2.0];
    for (i, w) in omega.iter().enumerate() {
        rig.bench.send(&format!("wheel {i} {}", w * counts_per_rad));
    }
    rig.run_for(Duration::from_millis(300));
    rig.clear();
    rig.run_for(Duration::from_millis(300));
    let last = *rig.wheels.last().expect("wheel samples");
    for (i, (w, m)) in omega.iter().zip(last.speed_rad_s).enumerate() {
        let m = f64::from(m);
        assert!(
            (m - w).abs() <= 0.02 * w.abs(),
            "wheel {i}: {m} rad/s for {w} rad/s"
        );
    }
    assert!(
        (f64::from(last.battery_v) - 12.0).abs() < 0.05,
        "battery {} V",
        last.battery_v
    );

    // Motor outputs: the L298N pins for commanded voltages (duty V / (battery − drop)).
    rig.armed = true;
    let volts = [6.0f32, -3.0, 4.5];
    rig.command = Some(volts);
    rig.run_for(Duration::from_millis(400));
    let battery = f64::from(rig.wheels.last().unwrap().battery_v);
    let drop = rig.config.motor.bridge_drop_v;
    let now = *rig.bench.motor_log().last().unwrap();
    for (i, v) in volts.iter().enumerate() {
        let expected = (f64::from(v.abs()) / (battery - drop) * 32767.0) / 128.0;
        let p = now.pins[i];
        assert_eq!(
            (p.in1, p.in2),
            (*v > 0.0, *v < 0.0),
            "motor {i} direction: {p:?}"
        );
        assert!(
            (f64::from(p.pwm) - expected).abs() <= 3.0,
            "motor {i}: EN compare {} for {expected:.1}",
            p.pwm
        );
    }

    // The MCU's own timeout: the host goes silent; 250 ms after the last MotorSet it received
    // (whatever it said) the firmware brakes by itself and sends a Status with MOTOR_TIMEOUT
    // at once (both in the bench's MCU time).
    rig.bench.clear();
    rig.run_for(Duration::from_millis(100));
    std::thread::sleep(Duration::from_millis(500));
    let last_set = rig
        .bench
        .lines("RX ")
        .into_iter()
        .rfind(|l| l[1] == 138.0)
        .expect("MotorSet frames")[0];
    let timeout = rig
        .bench
        .lines("STATUS ")
        .into_iter()
        .find(|l| l[0] > last_set && (l[2] as u16) & 1 != 0)
        .expect("no Status with MOTOR_TIMEOUT after the host went silent");
    let dt_ms = (timeout[0] - last_set) / 1e3;
    assert!(
        (dt_ms - 250.0).abs() < 2.0,
        "MOTOR_TIMEOUT {dt_ms:.2} ms after the last MotorSet"
    );
    let brake = *rig.bench.motor_log().last().unwrap();
    assert_eq!(brake.pins, FULL_BRAKE, "braked by the timeout");
    assert!(
        brake.us <= timeout[0] + 100.0,
        "the pins braked at {} µs, after the timeout Status went out at {} µs",
        brake.us,
        timeout[0]
    );

    // Corrupted bytes both ways (the robot driving, so MotorSets flow at 200 Hz): counted on
    // both sides, never accepted, the link carries on.
    rig.run_for(Duration::from_millis(300));
    let err_before = rig.errors();
    let nacks_before = rig.node.link().stats().nacks;
    rig.bench.send("corrupt_tx 400");
    rig.bench.send("corrupt_rx 200");
    rig.clear();
    rig.run_for(Duration::from_secs(2));
    rig.bench.send("corrupt_tx 0");
    rig.bench.send("corrupt_rx 0");
    rig.run_for(Duration::from_millis(200));
    let flips = rig.bench.lines("STAT ").last().unwrap().clone();
    let errs = rig.errors() - err_before;
    let nacks = rig.node.link().stats().nacks - nacks_before;
    println!(
        "corruption: {} bytes flipped to the host, {} to the MCU; host counted {errs} errors, \
         MCU nacked {nacks}",
        flips[3], flips[4]
    );
    assert!(
        flips[3] > 10.0 && flips[4] > 5.0,
        "bench flipped too few bytes: {flips:?}"
    );
    assert!(errs > 0, "no receive error counted on the host");
    assert!(
        nacks > 0,
        "the MCU nacked none of the corrupted host frames"
    );
    // Every sample accepted while bytes were flipped still decodes to the truth.
    assert!(
        rig.imu.len() > 300,
        "IMU under corruption: {}",
        rig.imu.len()
    );
    imu_values(&rig, ag, gd, "under corruption");
    rig.armed = false;
    rig.command = None;
    let err_after = rig.errors();
    rig.clear();
    rig.run_for(Duration::from_millis(500));
    assert_eq!(
        rig.errors(),
        err_after,
        "errors after the corruption stopped"
    );
    assert!(
        rig.imu.len() > 80,
        "IMU after the corruption: {}",
        rig.imu.len()
    );
    assert_eq!(rig.node.link_state(), LinkState::Up);

    // Reset of the simulated MCU: a new boot count from EEPROM, the daemon configures again.
    rig.bench.send("reset");
    rig.clear();
    rig.run_until(
        "IMU samples after the reset",
        Duration::from_secs(20),
        |r| r.imu.len() >= 20 && r.link.last().is_some_and(|l| l.mcu_resets >= 1),
    );
    let stats = *rig.link.last().unwrap();
    assert_eq!(stats.mcu_resets, 1);
    assert_eq!(stats.boot_counter, 2, "boot counter after one reset");
    let hello = *rig.node.link().core().hello().unwrap();
    assert_eq!(hello.reset_cause, ResetCause::EXTERNAL);
    rig.run_until(
        "range and wheels after the reset",
        Duration::from_secs(10),
        |r| !r.range.is_empty() && r.wheels.len() > 10,
    );
    let lag = rig.bench.max_lag_ms();
    println!("simavr bench: worst lag behind real time {lag:.1} ms");
}

#[test]
fn firmware_in_simavr_streams_at_16_g_across_the_sensortime_wrap() {
    let mut c = config();
    c.imu.accel_range_g = 16;
    c.imu.gyro_range_dps = 2000;
    // The BMI160's 24-bit sensortime starts 2.5 s before its wrap.
    let start_ticks = format!("{}", 0xFF_FFFF - 64_000);
    let Some((_turn, _bus, mut rig)) = start(c, &["--sensortime-start", &start_ticks]) else {
        return;
    };
    rig.wait_streaming();
    rig.clear();
    rig.run_for(Duration::from_secs(3));
    let wraps = rig
        .imu
        .windows(2)
        .filter(|w| w[1].sensor_time < w[0].sensor_time)
        .count();
    assert_eq!(wraps, 1, "sensortime should wrap once in the window");
    imu_checks(&rig, 16, 2000, "±16 g");
    let s = rig.node.link().stats();
    assert_eq!(s.crc_errors + s.length_errors + s.cobs_errors, 0);
}

/// The bench's pty opened directly (no daemon): raw frames in, decoded frames out.
struct RawPort {
    port: std::fs::File,
    frames: Arc<Mutex<Vec<pipebot_wire::Frame>>>,
    seq: u16,
}

impl RawPort {
    fn open(path: &str) -> Self {
        let port = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .expect("open the bench's pty");
        let frames = Arc::new(Mutex::new(Vec::new()));
        let sink = Arc::clone(&frames);
        let mut reader = port.try_clone().unwrap();
        std::thread::spawn(move || {
            use std::io::Read;
            let mut dec = pipebot_wire::Decoder::accepting(pipebot_wire::Direction::McuToHost);
            let mut buf = [0u8; 4096];
            while let Ok(n) = reader.read(&mut buf) {
                if n == 0 {
                    break;
                }
                dec.push(&buf[..n], |r| {
                    if let Ok(f) = r {
                        sink.lock().unwrap().push(f);
                    }
                });
            }
        });
        Self {
            port,
            frames,
            seq: 0,
        }
    }

    /// Sends `msg` as a valid frame; returns its sequence number.
    fn send(&mut self, msg: impl Into<pipebot_wire::Message>) -> u16 {
        let seq = self.seq;
        self.seq = self.seq.wrapping_add(1);
        let f = pipebot_wire::encode_to_buf(&pipebot_wire::Frame::new(seq, 0, msg)).unwrap();
        self.port.write_all(f.as_bytes()).unwrap();
        seq
    }

    /// Sends raw frame bytes (header + payload, then `crc` or the right CRC) COBS-framed.
    fn send_raw(&mut self, raw: &[u8], crc: Option<u32>) {
        let mut r = raw.to_vec();
        let c = crc.unwrap_or_else(|| pipebot_wire::crc32c(raw));
        r.extend_from_slice(&c.to_le_bytes());
        self.send_bytes(&cobs(&r));
    }

    /// Sends `encoded` between two delimiters.
    fn send_bytes(&mut self, encoded: &[u8]) {
        let mut w = vec![0u8];
        w.extend_from_slice(encoded);
        w.push(0);
        self.port.write_all(&w).unwrap();
        // Framing, length and CRC failures are nacked at most once per 10 ms.
        std::thread::sleep(Duration::from_millis(25));
    }

    fn wait_for(
        &self,
        what: &str,
        mut f: impl FnMut(&pipebot_wire::Frame) -> bool,
    ) -> pipebot_wire::Frame {
        let end = Instant::now() + Duration::from_secs(5);
        loop {
            if let Some(x) = self.frames.lock().unwrap().iter().find(|x| f(x)) {
                return *x;
            }
            assert!(Instant::now() < end, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn nacks(&self) -> Vec<pipebot_wire::Nack> {
        self.frames
            .lock()
            .unwrap()
            .iter()
            .filter_map(|f| match f.msg {
                pipebot_wire::Message::Nack(n) => Some(n),
                _ => None,
            })
            .collect()
    }
}

/// COBS encoding (PROTOCOL.md section 3) of a raw frame shorter than 254 bytes.
fn cobs(raw: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8];
    let mut code_at = 0;
    for &b in raw {
        if b == 0 {
            out[code_at] = (out.len() - code_at) as u8;
            code_at = out.len();
            out.push(0);
        } else {
            out.push(b);
        }
    }
    out[code_at] = (out.len() - code_at) as u8;
    out
}

/// A raw header: version, type, seq, time 0.
fn header(version: u8, ty: u8, seq: u16) -> Vec<u8> {
    let mut h = vec![version, ty];
    h.extend_from_slice(&seq.to_le_bytes());
    h.extend_from_slice(&[0; 4]);
    h
}

#[test]
fn firmware_in_simavr_answers_every_frame_as_protocol_md_section_5_says() {
    use pipebot_wire::{
        Faults, Heartbeat, HelloRequest, I2cRead, I2cStatus, I2cWrite, ImuStreamStart, Message,
        MessageType, MotorCommand as WireMotor, MotorMode as WireMode, MotorSet, NackCode,
        SonarConfigure, SonarStatus, StatusConfigure,
    };
    let Some((elf, bench)) = built() else {
        return;
    };
    let _turn = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let mut b = Bench::start(elf, bench, &[]);
    b.send("battery 11.5");
    let mut p = RawPort::open(&b.port);
    let is = |ty: MessageType| move |f: &pipebot_wire::Frame| f.msg_type() == ty;

    // Hello at boot with seq 0, repeated every second until a valid frame arrives.
    let first = p.wait_for("the boot hello", is(MessageType::Hello));
    let Message::Hello(h) = first.msg else {
        unreachable!()
    };
    assert_eq!(h.firmware_id_bytes(), b"pbm-1.0");
    let repeat = p.wait_for("a repeated hello", |f| {
        f.msg_type() == MessageType::Hello && f.seq != first.seq
    });
    let dt = repeat.time_us.wrapping_sub(first.time_us);
    assert!(
        (dt as i64 - 1_000_000).abs() < 1000,
        "hello repeated after {dt} µs"
    );

    // Application rejections: Nack BadArgument with the offending field's payload offset.
    let mut expect = Vec::new();
    let s = p.send(SonarConfigure {
        enabled: true,
        period_ms: 59,
        echo_timeout_us: 38_000,
    });
    expect.push((0x87, s, NackCode::BadArgument, 1));
    let s = p.send(SonarConfigure {
        enabled: true,
        period_ms: 60,
        echo_timeout_us: 60_001,
    });
    expect.push((0x87, s, NackCode::BadArgument, 3));
    let s = p.send(I2cRead {
        tag: 1,
        addr: 0x68,
        reg: 0,
        count: 0,
    });
    expect.push((0x84, s, NackCode::BadArgument, 3));
    let s = p.send(I2cWrite::new(2, 0x80, 0x7E, &[0xB6]).unwrap());
    expect.push((0x83, s, NackCode::BadArgument, 1));
    let s = p.send(ImuStreamStart {
        addr: 0x68,
        start_reg: 0x0C,
        len: 16,
        period_us: 999,
    });
    expect.push((0x85, s, NackCode::BadArgument, 3));
    // Decoder failures 4–7: always nacked, with the frame's own type and sequence number.
    // Version 1 is the protocol before this firmware's (PROTOCOL.md section 11).
    let v = pipebot_wire::PROTOCOL_VERSION;
    p.send_raw(&header(1, 0x81, 100), None);
    expect.push((0x81, 100, NackCode::BadVersion, 1));
    p.send_raw(&header(v, 0x90, 101), None);
    expect.push((0x90, 101, NackCode::UnknownType, 0));
    let mut short_motor = header(v, 0x8A, 102);
    short_motor.extend_from_slice(&[1, 0, 0, 1, 0, 0, 1, 0]);
    p.send_raw(&short_motor, None);
    expect.push((0x8A, 102, NackCode::BadLength, 0));
    // Invalid fields: their own code and the field's payload offset (version 2).
    let mut bad_mode = header(v, 0x8A, 103);
    bad_mode.extend_from_slice(&[1, 0, 0, 3, 0, 0, 1, 0, 0]);
    p.send_raw(&bad_mode, None);
    expect.push((0x8A, 103, NackCode::InvalidField, 3));
    let mut bad_count = header(v, 0x84, 105);
    bad_count.extend_from_slice(&[1, 0x68, 0, 17]);
    p.send_raw(&bad_count, None);
    expect.push((0x84, 105, NackCode::InvalidField, 3));
    // Failures 1–3 (rate-limited; the sends are 25 ms apart).
    p.send_raw(&header(v, 0x81, 104), Some(0x1234_5678));
    expect.push((0x81, 104, NackCode::BadCrc, 0));
    // Too short: the reference comes from the decoded bytes (raw 02 84 00 12 55 is encoded
    // 03 02 84 03 12 55, whose bytes 1–3 would say type 0x02, seq 0x0384).
    p.send_bytes(&cobs(&[2, 0x84, 0x00, 0x12, 0x55]));
    expect.push((0x84, 0x1200, NackCode::BadLength, 0));
    p.send_bytes(&[5, 1, 2]); // a block running past the end
    expect.push((0, 0, NackCode::BadFraming, 0));
    p.send_bytes(&[7u8; 40]); // oversize
    expect.push((0, 0, NackCode::BadFraming, 0));
    std::thread::sleep(Duration::from_millis(50));
    let got: Vec<_> = p
        .nacks()
        .iter()
        .map(|n| (n.ref_type, n.ref_seq, n.code, n.detail))
        .collect();
    assert_eq!(got, expect);

    // No Hello repeat after the first valid frame; HelloRequest gets one.
    let hellos = |p: &RawPort| {
        p.frames
            .lock()
            .unwrap()
            .iter()
            .filter(|f| f.msg_type() == MessageType::Hello)
            .count()
    };
    let before = hellos(&p);
    p.send(HelloRequest);
    std::thread::sleep(Duration::from_millis(1200));
    assert_eq!(
        hellos(&p),
        before + 1,
        "one hello for the request, no repeats"
    );

    // Heartbeat: echoed at once, MCU receive and transmit times in order.
    p.send(Heartbeat {
        id: 77,
        host_time_us: 123_456_789_012,
    });
    let hb = p.wait_for("a heartbeat reply", is(MessageType::HeartbeatReply));
    let Message::HeartbeatReply(r) = hb.msg else {
        unreachable!()
    };
    assert_eq!((r.id, r.host_time_us), (77, 123_456_789_012));
    let turnaround = r.mcu_tx_time_us.wrapping_sub(r.mcu_rx_time_us);
    assert!(
        turnaround < 2000,
        "heartbeat answered {turnaround} µs after it arrived"
    );
    assert_eq!(hb.time_us, r.mcu_tx_time_us);

    // I2C bridge: the simulated BMI160 answers at 0x68; nobody at 0x50.
    p.send(I2cRead {
        tag: 9,
        addr: 0x68,
        reg: 0x00,
        count: 1,
    });
    let rr = p.wait_for("an I2C read reply", is(MessageType::I2cReadReply));
    let Message::I2cReadReply(rr) = rr.msg else {
        unreachable!()
    };
    assert_eq!(
        (rr.tag, rr.status, rr.bytes()),
        (9, I2cStatus::Ok, &[0xD1][..])
    );
    p.send(I2cRead {
        tag: 10,
        addr: 0x50,
        reg: 0x00,
        count: 2,
    });
    let absent = p.wait_for(
        "a NACKed I2C read",
        |f| matches!(f.msg, Message::I2cReadReply(r) if r.tag == 10),
    );
    let Message::I2cReadReply(absent) = absent.msg else {
        unreachable!()
    };
    assert_eq!((absent.status, absent.len), (I2cStatus::AddressNack, 0));

    // Status: every 20 ms when asked; MOTOR_TIMEOUT until a MotorSet, then a Status at once.
    p.send(StatusConfigure { period_ms: 20 });
    std::thread::sleep(Duration::from_millis(100));
    let statuses = |p: &RawPort| -> Vec<(u32, pipebot_wire::Status)> {
        p.frames
            .lock()
            .unwrap()
            .iter()
            .filter_map(|f| match f.msg {
                Message::Status(s) => Some((f.time_us, s)),
                _ => None,
            })
            .collect()
    };
    let st = statuses(&p);
    let (_, last) = *st.last().expect("status frames");
    assert!(last.faults.contains(Faults::MOTOR_TIMEOUT));
    assert_eq!(
        last.rx_frame_errors,
        expect.len() as u32,
        "rejected frames counted"
    );
    assert!(
        (f64::from(last.battery_mv) - 11_500.0).abs() < 40.0,
        "battery {} mV",
        last.battery_mv
    );
    assert!(
        st.iter().any(|(_, s)| s.faults.contains(Faults::I2C_ERROR)),
        "the NACKed read set I2C_ERROR"
    );
    // Periodic reports off, so that every Status from now on is one sent at once.
    p.send(StatusConfigure { period_ms: 0 });
    std::thread::sleep(Duration::from_millis(50));
    let n_before = statuses(&p).len();
    let drive = WireMotor {
        mode: WireMode::Drive,
        duty: 16_384,
    };
    p.send(MotorSet { motors: [drive; 3] });
    std::thread::sleep(Duration::from_millis(20));
    let st = statuses(&p);
    assert_eq!(
        st.len(),
        n_before + 1,
        "one Status at once for the MotorSet"
    );
    let (cleared_at, cleared) = st[n_before];
    assert!(!cleared.faults.contains(Faults::MOTOR_TIMEOUT));
    // 250 ms later the firmware brakes by itself and says so at once.
    std::thread::sleep(Duration::from_millis(400));
    let st = statuses(&p);
    assert_eq!(st.len(), n_before + 2, "one Status at once for the timeout");
    let (timeout_at, timed_out) = st[n_before + 1];
    assert!(timed_out.faults.contains(Faults::MOTOR_TIMEOUT));
    let since_clear = timeout_at.wrapping_sub(cleared_at);
    assert!(
        (i64::from(since_clear) - 250_000).abs() < 2_000,
        "timeout Status {since_clear} µs after the clearing one"
    );
    // HC-SR04: an echo line held high is reported as Stuck (no trigger sent, SONAR_STUCK),
    // and measurements resume once it falls.
    b.send("echo_stuck 1");
    b.send("sonar 1.0");
    p.send(SonarConfigure {
        enabled: true,
        period_ms: 60,
        echo_timeout_us: 38_000,
    });
    let echoes = |p: &RawPort| -> Vec<pipebot_wire::SonarEcho> {
        p.frames
            .lock()
            .unwrap()
            .iter()
            .filter_map(|f| match f.msg {
                Message::SonarEcho(e) => Some(e),
                _ => None,
            })
            .collect()
    };
    std::thread::sleep(Duration::from_millis(150));
    let stuck = echoes(&p);
    assert!(stuck.len() >= 2, "{stuck:?}");
    assert!(
        stuck
            .iter()
            .all(|e| e.status == SonarStatus::Stuck && e.echo_width_us == 0)
    );
    p.send(StatusConfigure { period_ms: 20 });
    std::thread::sleep(Duration::from_millis(50));
    assert!(
        statuses(&p)
            .iter()
            .any(|(_, s)| s.faults.contains(Faults::SONAR_STUCK))
    );
    b.send("echo_stuck 0");
    std::thread::sleep(Duration::from_millis(200));
    let after = echoes(&p);
    let ok = after.last().unwrap();
    let expected = 2.0 * 1.0 / 343.4 * 1e6;
    assert_eq!(ok.status, SonarStatus::Ok, "{after:?}");
    assert!(
        (f64::from(ok.echo_width_us) - expected).abs() < 3.0,
        "echo {} µs for {expected:.0} µs",
        ok.echo_width_us
    );

    let m = b.motor_log();
    assert_eq!(m.last().unwrap().pins, FULL_BRAKE);
    assert!(
        m.iter()
            .any(|l| l.pins.iter().all(|p| p.in1 && !p.in2 && p.pwm == 128)),
        "drive at half duty: IN1 high, IN2 low, EN 16384 >> 7 = 128: {m:?}"
    );
}

/// A host made of the daemon's own link core (`pipebot_link::LinkCore`, which counts the
/// sequence gaps) on a raw pty, stepped by the test; a second, plain decoder on the same bytes
/// keeps every accepted frame for the test's independent count.
struct LinkHost {
    core: pipebot_node::pipebot_link::LinkCore,
    port: std::fs::File,
    rx: std::sync::mpsc::Receiver<Vec<u8>>,
    tap: pipebot_wire::Decoder,
    frames: Vec<pipebot_wire::Frame>,
    up: usize,
}

impl LinkHost {
    /// Opens `path` with no heartbeats and no periodic Status, so that the MCU sends only
    /// what the test asks for.
    fn open(path: &str) -> Self {
        use std::io::Read;
        let cfg = pipebot_config::LinkConfig {
            port: path.to_owned(),
            heartbeat_hz: 0.0,
            status_hz: 0.0,
            ..pipebot_config::LinkConfig::default()
        };
        let port = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(path)
            .expect("open the MCU's pty");
        let mut reader = port.try_clone().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = reader.read(&mut buf) {
                if n == 0 || tx.send(buf[..n].to_vec()).is_err() {
                    break;
                }
            }
        });
        let mut core = pipebot_node::pipebot_link::LinkCore::new(&cfg);
        core.port_opened(pipebot_bus::monotonic_ns());
        Self {
            core,
            port,
            rx,
            tap: pipebot_wire::Decoder::accepting(pipebot_wire::Direction::McuToHost),
            frames: Vec::new(),
            up: 0,
        }
    }

    /// Feeds what arrives within `d` to the core and writes what it queues.
    fn run_for(&mut self, d: Duration) {
        use pipebot_node::pipebot_link::LinkEvent;
        let end = Instant::now() + d;
        loop {
            let now_ns = pipebot_bus::monotonic_ns();
            self.core.poll(now_ns);
            let pending = self.core.tx_pending().to_vec();
            if !pending.is_empty() {
                self.port.write_all(&pending).expect("write to the MCU");
                self.core.tx_consume(pending.len());
            }
            let left = end.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return;
            }
            let Ok(bytes) = self.rx.recv_timeout(left.min(Duration::from_millis(5))) else {
                continue;
            };
            let frames = &mut self.frames;
            self.tap.push(&bytes, |r| frames.extend(r.ok()));
            let up = &mut self.up;
            self.core
                .receive(&bytes, pipebot_bus::monotonic_ns(), &mut |ev, ctx| {
                    if let LinkEvent::Up { .. } = ev {
                        *up += 1;
                        ctx.set_configured();
                    }
                });
        }
    }

    fn wait_up(&mut self) {
        let end = Instant::now() + Duration::from_secs(10);
        while self.up == 0 {
            assert!(Instant::now() < end, "no hello from the MCU");
            self.run_for(Duration::from_millis(10));
        }
        // The link's StatusConfigure (period 0) is answered by nothing: let it arrive.
        self.run_for(Duration::from_millis(100));
    }

    /// Queues all of `msgs` and writes them in one go (back to back on the line).
    fn send_all(&mut self, msgs: &[pipebot_wire::Message]) {
        let now_ns = pipebot_bus::monotonic_ns();
        for &m in msgs {
            self.core.send(m, now_ns).expect("queue a request");
        }
        let pending = self.core.tx_pending().to_vec();
        self.port.write_all(&pending).expect("write to the MCU");
        self.core.tx_consume(pending.len());
    }

    /// Frames received since index `from` that answer a request: replies and Nacks.
    fn answers_since(&self, from: usize) -> usize {
        use pipebot_wire::MessageType as T;
        self.frames[from..]
            .iter()
            .filter(|f| {
                matches!(
                    f.msg_type(),
                    T::HeartbeatReply | T::I2cReadReply | T::I2cWriteReply | T::Nack
                )
            })
            .count()
    }

    /// Asks for one Status at once (closing any gap at the tail) and returns it.
    fn status_now(&mut self) -> pipebot_wire::Status {
        let from = self.frames.len();
        self.send_all(&[pipebot_wire::StatusConfigure { period_ms: 20 }.into()]);
        let end = Instant::now() + Duration::from_secs(2);
        loop {
            if let Some(s) = self.frames[from..].iter().find_map(|f| match f.msg {
                pipebot_wire::Message::Status(s) => Some(s),
                _ => None,
            }) {
                self.send_all(&[pipebot_wire::StatusConfigure { period_ms: 0 }.into()]);
                self.run_for(Duration::from_millis(50));
                return s;
            }
            assert!(Instant::now() < end, "no Status");
            self.run_for(Duration::from_millis(5));
        }
    }
}

/// PROTOCOL.md 4.2, 8.2 and 8.4 (version 2): a frame the firmware drops because its transmit
/// buffer is full uses up its sequence number, so the host's gap count
/// (`LinkCounters::seq_lost`) counts exactly the frames the firmware dropped, which it counts
/// itself in `Status.tx_frames_dropped`. At 250 000 baud (25 000 bytes/s): first 12 I2cReads
/// back to back, each answered by exactly one reply or `Busy` Nack, sent or dropped (the
/// 34-byte replies outgrow the 128-byte reply ring); then encoder reports (39 bytes) and
/// Status (34) every millisecond, three times what the line carries. (At 1 Mbaud the AVR's CPU
/// is the bottleneck: its receive ring overflows before its transmit rings fill.)
#[test]
fn firmware_in_simavr_counts_a_frame_dropped_for_a_full_buffer_as_a_sequence_gap() {
    use pipebot_wire::{EncoderConfigure, Faults, I2cRead, Message, StatusConfigure};
    let Some((_, bench)) = built() else {
        return;
    };
    let elf = built_250k().expect("built with the default rate");
    let _turn = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let b = Bench::start(elf, bench, &[]);
    let mut h = LinkHost::open(&b.port);
    h.wait_up();
    assert_eq!(h.core.counters().seq_lost, 0, "nothing lost at the start");

    // 12 I2cReads back to back, nothing else on the line.
    let from = h.frames.len();
    let reads: Vec<Message> = (0..12)
        .map(|tag| {
            Message::from(I2cRead {
                tag,
                addr: 0x68,
                reg: 0x00,
                count: 16,
            })
        })
        .collect();
    h.send_all(&reads);
    h.run_for(Duration::from_millis(300));
    let answers = h.answers_since(from) as u64;
    let st = h.status_now();
    let dropped = u64::from(st.tx_frames_dropped);
    println!(
        "12 reads: {answers} answers, {dropped} dropped by the firmware, {} counted lost by \
         the host",
        h.core.counters().seq_lost
    );
    assert!(dropped > 0, "{answers} answers: nothing dropped");
    assert_eq!(
        answers + dropped,
        12,
        "one answer, sent or dropped, per read"
    );
    assert!(st.faults.contains(Faults::TX_OVERFLOW), "{st:?}");
    assert_eq!(
        h.core.counters().seq_lost,
        dropped,
        "the host's gap count sees every drop"
    );

    // Streams at three times the line's capacity.
    h.send_all(&[
        EncoderConfigure { period_ms: 1 }.into(),
        StatusConfigure { period_ms: 1 }.into(),
    ]);
    h.run_for(Duration::from_millis(300));
    h.send_all(&[
        EncoderConfigure { period_ms: 0 }.into(),
        StatusConfigure { period_ms: 0 }.into(),
    ]);
    h.run_for(Duration::from_millis(200));
    let st = h.status_now();
    assert!(
        !st.faults.contains(Faults::RX_OVERFLOW),
        "the firmware lost received bytes"
    );
    assert_eq!(h.core.decoder_stats().rejected(), 0, "a clean line");
    let total = u64::from(st.tx_frames_dropped);
    let lost = h.core.counters().seq_lost;
    println!(
        "streams: {} dropped by the firmware in all, {lost} counted lost by the host ({} late)",
        total,
        h.core.counters().seq_late
    );
    assert!(
        total > dropped + 100,
        "the streams overflowed the stream ring"
    );
    assert_eq!(lost, total, "the host's gap count sees every drop");
    assert_eq!(h.core.counters().mcu_tx_dropped, st.tx_frames_dropped);
    assert_eq!(st.rx_frame_errors, 0);
}

/// Protocol version 3 on the firmware (PROTOCOL.md 6.20–6.24, 8.9, 8.10): raw I²C write and
/// read against the bench's EZO-pH at 0x63 (`R`: 254 while processing, then `1` + "7.000" +
/// NUL after 900 ms, then 255), at 100 kHz (TWBR 72 at the circuit's START, as the bench
/// reports: simavr 1.6 clocks every TWI bit in 1 µs whatever TWBR says, so the duration cannot
/// show it), the raw queue of four (of six back-to-back reads at least four run and the rest
/// are answered Busy, every tag once), the limits nacked with their offsets, and the pressure
/// transducer's voltage on A1 sampled on the configured grid (1.7 V: 348 counts; 4.0 V: 819).
#[test]
fn firmware_in_simavr_reads_an_ezo_ph_and_samples_the_line_pressure() {
    use pipebot_wire::{
        AnalogConfigure, Frame, I2cRawOp, I2cRawRead, I2cRawResult, I2cRawStatus, I2cRawWrite,
        Message, MessageType, NackCode, StatusConfigure,
    };
    let Some((elf, bench)) = built() else {
        return;
    };
    let _turn = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let mut b = Bench::start(elf, bench, &[]);
    b.send("pressure 1.7");
    let mut p = RawPort::open(&b.port);
    p.wait_for("the boot hello", |f| f.msg_type() == MessageType::Hello);
    p.send(StatusConfigure { period_ms: 0 });
    let result = |p: &RawPort, tag: u8| -> (u32, I2cRawResult) {
        let f = p.wait_for(
            "an I2cRawResult",
            |f| matches!(f.msg, Message::I2cRawResult(r) if r.tag == tag),
        );
        let Message::I2cRawResult(r) = f.msg else {
            unreachable!()
        };
        (f.time_us, r)
    };

    // "R" and an immediate read, sent in one write: the read finds the circuit processing.
    let mut batch = Vec::new();
    for (seq, msg) in [
        (
            100u16,
            Message::from(I2cRawWrite::new(1, 0x63, b"R").unwrap()),
        ),
        (
            101,
            I2cRawRead {
                tag: 2,
                addr: 0x63,
                count: 7,
            }
            .into(),
        ),
    ] {
        batch.extend_from_slice(
            pipebot_wire::encode_to_buf(&Frame::new(seq, 0, msg))
                .unwrap()
                .as_bytes(),
        );
    }
    p.port.write_all(&batch).unwrap();
    let (tw, w) = result(&p, 1);
    let (tr, r) = result(&p, 2);
    assert_eq!(
        (w.op, w.status, w.len),
        (I2cRawOp::Write, I2cRawStatus::Ok, 0)
    );
    assert!(
        tr.wrapping_sub(tw) > 200,
        "the read after the write's 200 µs"
    );
    assert_eq!((r.op, r.status), (I2cRawOp::Read, I2cRawStatus::Ok));
    assert_eq!(r.bytes(), [254, 0, 0, 0, 0, 0, 0], "still processing");
    let ezo = b.lines.lock().unwrap().clone();
    let got_r: Vec<&String> = ezo
        .iter()
        .filter(|l| l.starts_with("EZO ") && l.ends_with(" R"))
        .collect();
    assert_eq!(got_r.len(), 1, "the circuit got R once: {ezo:?}");
    let twbr = got_r[0].split_whitespace().nth(2);
    assert_eq!(
        twbr,
        Some("72"),
        "SCL = 16 MHz / (16 + 2 TWBR) = 100 kHz: {got_r:?}"
    );

    std::thread::sleep(Duration::from_millis(1000));
    p.send(I2cRawRead {
        tag: 3,
        addr: 0x63,
        count: 7,
    });
    let (t3, reply) = result(&p, 3);
    assert!(t3.wrapping_sub(tw) >= 900_000);
    assert_eq!(reply.bytes(), b"\x017.000\0", "{reply:?}");
    p.send(I2cRawRead {
        tag: 4,
        addr: 0x63,
        count: 2,
    });
    assert_eq!(result(&p, 4).1.bytes(), [255, 0], "nothing more to send");
    p.send(I2cRawRead {
        tag: 5,
        addr: 0x70,
        count: 32,
    });
    let absent = result(&p, 5).1;
    assert_eq!((absent.status, absent.len), (I2cRawStatus::AddressNack, 0));

    // Six 32-byte reads back to back (about 3 ms each on the bus, 0.18 ms each on the line):
    // four are held, two refused.
    let mut batch = Vec::new();
    for tag in 10..16u8 {
        let f = Frame::new(
            200 + u16::from(tag),
            0,
            I2cRawRead {
                tag,
                addr: 0x63,
                count: 32,
            },
        );
        batch.extend_from_slice(pipebot_wire::encode_to_buf(&f).unwrap().as_bytes());
    }
    p.port.write_all(&batch).unwrap();
    let got: Vec<(u32, I2cRawResult)> = (10..16u8).map(|tag| result(&p, tag)).collect();
    let statuses: Vec<I2cRawStatus> = got.iter().map(|(_, r)| r.status).collect();
    // The requests arrive 180 µs apart and a read takes about 1 ms from request to result
    // here: the first four are held, the fifth finds the queue full or just freed, the sixth
    // full.
    let ran = statuses
        .iter()
        .take_while(|&&s| s == I2cRawStatus::Ok)
        .count();
    assert!((4..6).contains(&ran), "{statuses:?}");
    assert!(
        statuses[ran..].iter().all(|&s| s == I2cRawStatus::Busy),
        "{statuses:?}"
    );
    for pair in got[..ran].windows(2) {
        let dt = pair[1].0.wrapping_sub(pair[0].0);
        assert!(
            (1..100_000).contains(&dt),
            "run in order of arrival: {dt} µs"
        );
    }
    assert_eq!(got[0].1.data[..2], [255, 0], "nothing to send: 255, NULs");
    std::thread::sleep(Duration::from_millis(50));
    let answers = p
        .frames
        .lock()
        .unwrap()
        .iter()
        .filter(|f| matches!(f.msg, Message::I2cRawResult(r) if (10..16).contains(&r.tag)))
        .count();
    assert_eq!(answers, 6, "every tag answered once");

    // Limits (PROTOCOL.md section 5).
    let before = p.nacks().len();
    let s1 = p.send(I2cRawWrite::new(20, 0x80, b"R").unwrap());
    let s2 = p.send(I2cRawRead {
        tag: 21,
        addr: 0x63,
        count: 0,
    });
    let s3 = p.send(AnalogConfigure {
        channel: 16,
        period_ms: 100,
    });
    let s4 = p.send(AnalogConfigure {
        channel: 1,
        period_ms: 9,
    });
    let mut raw = header(pipebot_wire::PROTOCOL_VERSION, 0x8C, 300);
    raw.extend_from_slice(&[22, 0x63, 33]);
    p.send_raw(&raw, None);
    std::thread::sleep(Duration::from_millis(100));
    let nacks: Vec<(u8, u16, NackCode, u8)> = p.nacks()[before..]
        .iter()
        .map(|n| (n.ref_type, n.ref_seq, n.code, n.detail))
        .collect();
    assert_eq!(
        nacks,
        [
            (0x8B, s1, NackCode::BadArgument, 1),
            (0x8C, s2, NackCode::BadArgument, 2),
            (0x8D, s3, NackCode::BadArgument, 0),
            (0x8D, s4, NackCode::BadArgument, 1),
            (0x8C, 300, NackCode::InvalidField, 2),
        ]
    );

    // The pressure on A1 every 20 ms.
    let samples = |p: &RawPort, from: usize| -> Vec<(u32, pipebot_wire::AnalogSample)> {
        p.frames.lock().unwrap()[from..]
            .iter()
            .filter_map(|f| match f.msg {
                Message::AnalogSample(s) => Some((f.time_us, s)),
                _ => None,
            })
            .collect()
    };
    let from = p.frames.lock().unwrap().len();
    p.send(AnalogConfigure {
        channel: 1,
        period_ms: 20,
    });
    std::thread::sleep(Duration::from_millis(400));
    let s = samples(&p, from);
    assert!(s.len() >= 15, "{} samples", s.len());
    for (i, (t, a)) in s.iter().enumerate() {
        assert_eq!((a.channel, a.index), (1, i as u16));
        assert!(
            a.counts.abs_diff(348) <= 1,
            "1.7 V read as {} counts",
            a.counts
        );
        assert_eq!(*t, a.sample_time_us);
    }
    for pair in s.windows(2) {
        let dt = pair[1]
            .1
            .sample_time_us
            .wrapping_sub(pair[0].1.sample_time_us);
        assert!(dt.abs_diff(20_000) < 300, "samples {dt} µs apart");
    }
    b.send("pressure 4.0");
    std::thread::sleep(Duration::from_millis(100));
    let from = p.frames.lock().unwrap().len();
    std::thread::sleep(Duration::from_millis(200));
    let s = samples(&p, from);
    assert!(
        !s.is_empty() && s.iter().all(|(_, a)| a.counts.abs_diff(819) <= 1),
        "{s:?}"
    );
    p.send(AnalogConfigure {
        channel: 1,
        period_ms: 0,
    });
    std::thread::sleep(Duration::from_millis(100));
    let from = p.frames.lock().unwrap().len();
    std::thread::sleep(Duration::from_millis(200));
    assert!(samples(&p, from).is_empty(), "period 0 stops the stream");
}
