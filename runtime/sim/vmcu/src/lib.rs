//! `pipebot-vmcu`: the virtual MCU. It plays the Arduino Mega firmware's side of the wire
//! protocol (`schemas/PROTOCOL.md`) over a pty pair, so the real daemon, or any serial tool,
//! attaches to the pty slave as if it were `/dev/ttyACM0`; behind it sits a [`Plant`].
//!
//! ```no_run
//! use pipebot_vmcu::{SimplePlant, VirtualMcu, VmcuConfig};
//!
//! let config = pipebot_config::Config::default();
//! let vmcu = VirtualMcu::spawn(
//!     VmcuConfig::from_config(&config),
//!     SimplePlant::boxed_from_config(&config),
//! )?;
//! println!("MCU at {}", vmcu.port_path().display());
//! # Ok::<(), std::io::Error>(())
//! ```
//!
//! # What is emulated
//! * **Line**: a raw pty; bytes to the host paced at the configured baud (10 bit times per
//!   byte, per frame: a frame never starts before the previous one's wire time has elapsed), a
//!   256-byte transmit buffer (a frame that does not fit is dropped whole, `TX_OVERFLOW`, and
//!   uses up its sequence number, so the host counts it as a gap: PROTOCOL.md 4.2),
//!   replies (heartbeat, I²C, Nack, Hello) sent before pending stream frames. The timing is
//!   computed in MCU time, so a late OS wake-up delays the write but changes nothing the host
//!   can see in the time stamps. Bytes from the host are read unpaced. While no host has the
//!   slave open, frames are dropped (as the USB bridge does).
//! * **Clock**: `micros()` = `clock_start_us` + elapsed host µs × (1 + drift ppm · 1e-6),
//!   wrapping u32; it restarts from `clock_start_us` at every reset.
//! * **Boot**: after spawn (cause power-on) and every reset, a boot window of
//!   `boot_delay_ms` in which received frames are swallowed, then `Hello` (seq 0), repeated every
//!   `hello_repeat_ms` until a valid frame arrives; also on `HelloRequest`, and right after a
//!   host opens the port while the MCU still waits for its first frame.
//! * **Messages**: every host message of PROTOCOL.md (version 3) with its argument checks
//!   (`Nack` `BadArgument` with the field's offset), `Nack`s for rejected frames (framing,
//!   length and CRC failures at most one per 10 ms, referring to the COBS-decoded bytes;
//!   invalid fields as `InvalidField` with the field's offset), `Status` with battery, currents
//!   (when current sense is configured), faults and the receive-error count.
//! * **BMI160** register file behind `I2cRead`/`I2cWrite` at the configured address (other
//!   addresses: `AddressNack`), see below; streamed bursts on a fixed MCU-time grid
//!   `t0 + k·period` (t0 = receipt of `ImuStreamStart`) with `index` = k and `missed` counting
//!   slots whose read failed or whose previous burst was still in the transmit buffer.
//! * **HC-SR04**: triggers on a fixed grid, echo width 2d/c for the plant's distance ahead and
//!   the medium's true speed of sound, `NoEcho` outside 2 cm … 4 m or past the echo timeout,
//!   `Stuck` when the test knob says so.
//! * **Encoders**: counts = round(wheel angle · 4·PPR·G / 2π), edge times interpolated within
//!   the plant's steps.
//! * **EZO circuits** (version 3): `I2cRawWrite`/`I2cRawRead` go to a
//!   [`pipebot_sim_ezo::SimBus`] owned by the MCU (pH 0x63, ORP 0x62, EC 0x64, DO 0x61,
//!   RTD 0x66; other addresses `AddressNack`), one at a time from a FIFO of
//!   [`VmcuConfig::raw_queue_len`] = 4 (a request beyond it: `Busy` at once), each taking the
//!   TWI's time at 100 kHz ([`raw_transaction_us`]: 9 SCL periods per byte, address included,
//!   plus START and STOP; an unanswered address ends after the address byte); a write reaches
//!   its circuit at its end (the STOP ends an EZO command), a read is answered at its start;
//!   the result is queued when it ends, stamped with its start. A read is padded with NULs to
//!   `count`. A circuit with fault `Silent` leaves its transaction
//!   unreported (counted in [`VmcuStats::raw_unreported`]). The circuits keep their state
//!   across an MCU reset (their supply is the robot's); a transaction running at the reset is
//!   lost.
//! * **Water**: the probes are in [`VmcuConfig::water`] at the plant's arc length, updated every
//!   100 ms and at every transaction: a base water and [`Plume`]s (high conductivity, low ORP)
//!   by arc length; [`VirtualMcu::set_water_profile`] changes it, [`VirtualMcu::with_ezo`]
//!   reaches the circuits (faults, probe models).
//! * **Line pressure** (version 3): `AnalogConfigure` starts samples on a fixed grid; the
//!   configured channel ([`PressureParams::channel`], A1) reads the plant's
//!   [`Plant::line_pressure_kpa`] through a ratiometric 0.5–4.5 V transducer
//!   ([`PressureParams::counts`]), other channels a floating pin.
//! * **L298N**: duty quantised like `analogWrite` (8 bits), × battery voltage to the plant
//!   (the bridge's own drop is left to the plant's and the host's motor models); the 250 ms
//!   motor timeout brakes and reports.
//!
//! # Threads and timing
//! One core thread runs the firmware as a discrete-event simulation in MCU time: it sleeps
//! (channel receive with a deadline, no spinning) until the next due event (IMU slot, encoder
//! report, sonar trigger or echo end, status, motor timeout, BMI160 transition, UART frame
//! start), steps the plant to it in steps of at most `plant_step_us`, and writes the frames
//! whose line time has come. One reader thread per pty blocks in `poll` on the master, decodes
//! the host's frames and stamps their arrival; while no host has the slave open it checks every
//! 10 ms. All event time stamps are exact on the MCU clock (an event scheduled at t is stamped
//! t even if the thread wakes late), so tests judge timing from the frames' time stamps.
//! How late the core thread actually wakes (host time past the instant an event was due) is
//! kept in a fixed-size histogram, [`VirtualMcu::schedule_lateness`]; `benches/schedule.rs`
//! measures it with a host streaming everything.
//!
//! # BMI160
//! Emulated (docs/hardware.md, Bosch BST-BMI160-DS000):
//! * CHIP_ID 0x00 (0xD1, or a test value), ERR_REG 0x02 (`drop_cmd_err` bit 6, cleared when
//!   read), PMU_STATUS 0x03 (acc bits 5:4, gyr bits 3:2).
//! * Data 0x0C–0x17 (gyro xyz, accel xyz, i16 LE) from the plant's truth plus the configured
//!   bias, plus the offset registers when enabled, scaled by the current range and saturated at
//!   the i16 limits; 0 while the sensor is suspended (and the gyro in fast start-up).
//! * SENSORTIME 0x18–0x1A: 24-bit counter, 39.0625 µs per tick on the MCU crystal, wrapping.
//! * STATUS 0x1B: `drdy_acc` (7) / `drdy_gyr` (6) set when the sensor has produced a sample at
//!   its ODR since its data registers were last read (the status byte of a burst shows the state
//!   before the burst's own read clears it), `nvm_rdy` (4) always 1, `foc_rdy` (3).
//! * TEMPERATURE 0x20–0x21: (T − 23 °C) · 512, i16 LE; 0x8000 (invalid) while both sensors
//!   are suspended, as the datasheet says.
//! * ACC_CONF 0x40, ACC_RANGE 0x41, GYR_CONF 0x42, GYR_RANGE 0x43: stored as written; the range
//!   codes of the docs/hardware.md table set the LSB scaling, other codes keep the previous scaling;
//!   ODR codes (accel 1–12, gyro 6–13) set the data-ready rate, others keep the previous rate.
//! * FOC_CONF 0x69, OFFSET 0x71–0x77 (enable bits 6 = accel, 7 = gyro of 0x77).
//! * CMD 0x7E: 0xB6 soft reset (registers to defaults, both sensors suspend; the device does not
//!   answer for 1 ms: transactions then fail with an address NACK), 0x11 / 0x12 / 0x10 accel
//!   normal / low power / suspend (4 ms from suspend), 0x15 / 0x17 / 0x14 gyro normal / fast
//!   start-up / suspend (80 ms from suspend, 10 ms from fast start-up), 0x03 start FOC (done
//!   after 250 ms: offsets written, `foc_rdy` set), 0xB0 FIFO flush (no effect).
//!   While a power-mode change or the FOC is in progress, PMU_STATUS keeps showing the old mode
//!   (no intermediate value) and a further command other than a soft reset is dropped with
//!   `drop_cmd_err` set.
//!
//! Not emulated: FIFO, interrupts, the magnetometer interface, self test, NVM, step counter,
//! the accelerometer's filter and undersampling behaviour (data follow the truth at the moment
//! of the read, not the last ODR tick), and the 450 µs write spacing the chip needs in suspend.
//!
//! FOC measures only the sensors in normal mode (accel axes with a target in FOC_CONF, the gyro
//! if bit 6 is set), from the plant's truth plus bias at the moment it completes.
//!
//! # Not emulated
//! The register I²C bus timing (an `I2cRead`/`I2cWrite` completes the moment its frame arrives,
//! so its `Busy` Nack is never sent; raw transactions are timed, above), the IMU slots a raw
//! transaction would delay on the Mega, the UART receive buffer (`RX_OVERFLOW` never set), EEPROM wear, the
//! hardware watchdog, and DTR unless [`VmcuConfig::reset_on_open`] is set.

mod bmi160;
mod clock;
mod config;
mod firmware;
mod lateness;
mod logs;
mod plant;
mod probes;
mod pty;
mod runner;
mod uart;

use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossbeam::channel::{self, Sender};
use pipebot_wire::ResetCause;

pub use bmi160::{
    ACC_STARTUP_US, AccMode, CHIP_ID_BMI160, FOC_US, GYR_FAST_STARTUP_US, GYR_STARTUP_US, GyrMode,
    SOFT_RESET_US,
};
pub use config::{Bmi160Params, SonarParams, VmcuConfig, water_profile};
pub use lateness::LatenessStats;
pub use logs::{MotorLogEntry, MotorSource, PlugEvent, SentFrame, Truth, VmcuStats};
pub use pipebot_sim_ezo::{Circuit, CircuitFault, SimBus, WaterState};
pub use plant::{
    ImuNoise, ImuTruth, Plant, STANDARD_GRAVITY, SimplePlant, SimplePlantParams, WallContact,
    WheelDrive,
};
pub use probes::{Plume, PressureParams, RAW_I2C_HZ, WaterProfile, raw_transaction_us};

use crate::clock::SimClock;
use crate::firmware::Firmware;
use crate::logs::Shared;
use crate::pty::{Reader, open_pty, point_symlink, remove_symlink_if};
use crate::runner::{Core, CoreMsg};

struct PortState {
    reader: Option<Reader>,
    slave_path: Option<PathBuf>,
    generation: u64,
}

/// A running virtual MCU: a core thread (firmware and plant in real time) and a reader thread
/// per pty. All methods take `&self`, so the handle can be shared (`Arc`) between a test and
/// the daemon under test. Dropping it stops the threads and removes the symlink.
pub struct VirtualMcu {
    tx: Sender<CoreMsg>,
    core: Mutex<Option<JoinHandle<()>>>,
    port: Mutex<PortState>,
    shared: Arc<Mutex<Shared>>,
    link_path: Option<PathBuf>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

const CORE_GONE: &str = "the virtual MCU's core thread has stopped";

impl VirtualMcu {
    /// Creates the pty pair, starts the MCU (power-on boot: `Hello` after `boot_delay_ms`)
    /// and, if configured, points `config.link_path` at the slave.
    pub fn spawn(config: VmcuConfig, plant: Box<dyn Plant>) -> io::Result<Self> {
        let (master, slave_path) = open_pty()?;
        if let Some(link) = &config.link_path {
            point_symlink(link, &slave_path)?;
        }
        let shared = Arc::new(Mutex::new(Shared::new(config.log_capacity)));
        let clock = SimClock::new(Instant::now(), config.clock_drift_ppm);
        let (tx, rx) = channel::unbounded();
        let reader = Reader::spawn(master.clone(), 0, tx.clone(), shared.clone())?;
        let link_path = config.link_path.clone();
        let (one_in, seed) = (config.corruption_one_in, config.corruption_seed);
        let fw = Firmware::new(config, clock, plant, shared.clone());
        let core = Core::new(fw, clock, rx, shared.clone(), (master, 0), one_in, seed);
        let handle = std::thread::Builder::new()
            .name("vmcu-core".into())
            .spawn(move || core.run())?;
        tracing::info!(port = %slave_path.display(), "virtual MCU started");
        Ok(Self {
            tx,
            core: Mutex::new(Some(handle)),
            port: Mutex::new(PortState {
                reader: Some(reader),
                slave_path: Some(slave_path),
                generation: 0,
            }),
            shared,
            link_path,
        })
    }

    /// Path of the current pty slave (`/dev/pts/N`); after [`unplug`](Self::unplug) the last
    /// one, which no longer exists.
    pub fn port_path(&self) -> PathBuf {
        lock(&self.port).slave_path.clone().unwrap_or_default()
    }

    /// The configured symlink, if any.
    pub fn link_path(&self) -> Option<&Path> {
        self.link_path.as_deref()
    }

    /// Whether the pty exists (not unplugged).
    pub fn is_plugged(&self) -> bool {
        lock(&self.port).reader.is_some()
    }

    /// Ground truth now (the plant is stepped to this instant first).
    ///
    /// # Panics
    /// If the core thread has stopped ([`stop`](Self::stop) was called, or it panicked).
    pub fn truth(&self) -> Truth {
        let (tx, rx) = channel::bounded(1);
        self.tx.send(CoreMsg::Truth(tx)).expect(CORE_GONE);
        rx.recv().expect(CORE_GONE)
    }

    /// Runs `f` on the plant now, in the core thread (downcast with [`Plant::as_any_mut`] to
    /// change a concrete plant), and returns its result.
    ///
    /// # Panics
    /// If the core thread has stopped, or `f` panicked.
    pub fn with_plant<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut dyn Plant) -> R + Send + 'static,
    ) -> R {
        let (tx, rx) = channel::bounded(1);
        let job = move |p: &mut dyn Plant| {
            let _ = tx.send(f(p));
        };
        self.tx
            .send(CoreMsg::WithPlant(Box::new(job)))
            .expect(CORE_GONE);
        rx.recv().expect(CORE_GONE)
    }

    /// Reboots the MCU as by its reset pin (cause EXTERNAL): streams stop, the motors brake
    /// (`MOTOR_TIMEOUT` set), the BMI160 returns to its power-on state (as if reset with the
    /// board), encoder counts and sequence numbers restart at 0, the clock restarts from
    /// `clock_start_us`, the boot counter grows by 1, and `Hello` follows after
    /// `boot_delay_ms`.
    pub fn reset(&self) {
        self.reset_with_cause(ResetCause::EXTERNAL);
    }

    /// [`reset`](Self::reset) with another cause (`BROWN_OUT` and `WATCHDOG` also set the
    /// matching state bits in `Status`).
    pub fn reset_with_cause(&self, cause: ResetCause) {
        let _ = self.tx.send(CoreMsg::Reset(cause));
    }

    /// Pulls the USB cable: the pty master is closed (the host's reads fail with EIO / see a
    /// hangup), the symlink is removed. The MCU itself keeps running on the robot's supply, so
    /// its own motor timeout brakes the wheels 250 ms after the last `MotorSet`.
    pub fn unplug(&self) {
        let mut port = lock(&self.port);
        let Some(mut reader) = port.reader.take() else {
            return;
        };
        let (tx, rx) = channel::bounded(1);
        if self
            .tx
            .send(CoreMsg::Port {
                port: None,
                reply: tx,
            })
            .is_ok()
        {
            let _ = rx.recv();
        }
        reader.stop();
        if let (Some(link), Some(path)) = (&self.link_path, &port.slave_path) {
            remove_symlink_if(link, path);
        }
        tracing::info!("virtual MCU unplugged");
    }

    /// Plugs the cable back in: a new pty pair (a new slave path), the symlink re-pointed, and
    /// the MCU reboots (cause EXTERNAL, boot counter + 1) as the re-opened port resets a Mega.
    /// A no-op returning the current path if still plugged.
    pub fn replug(&self) -> io::Result<PathBuf> {
        let mut port = lock(&self.port);
        if port.reader.is_some() {
            return Ok(port.slave_path.clone().unwrap_or_default());
        }
        let (master, path) = open_pty()?;
        let generation = port.generation + 1;
        let reader = Reader::spawn(
            master.clone(),
            generation,
            self.tx.clone(),
            self.shared.clone(),
        )?;
        let (tx, rx) = channel::bounded(1);
        self.tx
            .send(CoreMsg::Port {
                port: Some((master, generation)),
                reply: tx,
            })
            .map_err(|_| io::Error::other(CORE_GONE))?;
        rx.recv().map_err(|_| io::Error::other(CORE_GONE))?;
        if let Some(link) = &self.link_path {
            point_symlink(link, &path)?;
        }
        port.generation = generation;
        port.reader = Some(reader);
        port.slave_path = Some(path.clone());
        tracing::info!(port = %path.display(), "virtual MCU replugged");
        Ok(path)
    }

    /// Corruption injector: from now on flip one random bit in 1 of `one_in_bytes` bytes
    /// written to the host (each byte independently; 0 turns it off). Which frames were hit is
    /// in [`frame_log`](Self::frame_log).
    pub fn set_corruption(&self, one_in_bytes: u32) {
        let _ = self.tx.send(CoreMsg::Corruption(one_in_bytes));
    }

    /// Fault knob: the HC-SR04 echo line is stuck high (every trigger reports `Stuck`).
    pub fn set_sonar_stuck(&self, stuck: bool) {
        let _ = self.tx.send(CoreMsg::SonarStuck(stuck));
    }

    /// Fault knob: the BMI160 answers its address (false: every transaction and burst read
    /// fails with an address NACK).
    pub fn set_imu_present(&self, present: bool) {
        let _ = self.tx.send(CoreMsg::ImuPresent(present));
    }

    /// Runs `f` on the EZO circuits behind the raw I²C messages now, in the core thread (their
    /// probes moved on to this instant first): inject a fault (`circuit_mut(c).set_fault`), foul
    /// a probe, read a circuit's state.
    ///
    /// # Panics
    /// If the core thread has stopped, or `f` panicked.
    pub fn with_ezo<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut SimBus) -> R + Send + 'static,
    ) -> R {
        let (tx, rx) = channel::bounded(1);
        let job = move |b: &mut SimBus| {
            let _ = tx.send(f(b));
        };
        self.tx
            .send(CoreMsg::WithEzo(Box::new(job)))
            .expect(CORE_GONE);
        rx.recv().expect(CORE_GONE)
    }

    /// Replaces the water chemistry along the route (the probes follow through their lag).
    pub fn set_water_profile(&self, water: WaterProfile) {
        let _ = self.tx.send(CoreMsg::Water(water));
    }

    /// Test knob: the CHIP_ID the BMI160 presents (0xD1 for a real one).
    pub fn set_chip_id(&self, id: u8) {
        let _ = self.tx.send(CoreMsg::ChipId(id));
    }

    /// Frames put on the line since spawn.
    pub fn frames_sent(&self) -> u64 {
        lock(&self.shared).stats.frames_sent
    }

    /// Frames the corruption injector touched since spawn.
    pub fn frames_corrupted(&self) -> u64 {
        lock(&self.shared).stats.frames_corrupted
    }

    /// The most recent frames sent (up to `log_capacity`), oldest first.
    pub fn frame_log(&self) -> Vec<SentFrame> {
        lock(&self.shared).frames.iter().copied().collect()
    }

    /// The most recent motor output changes (up to `log_capacity`), oldest first: every valid
    /// `MotorSet` with its receive time, every timeout brake and every reset.
    pub fn motor_log(&self) -> Vec<MotorLogEntry> {
        lock(&self.shared).motors.iter().copied().collect()
    }

    /// Every [`unplug`](Self::unplug) and [`replug`](Self::replug) since spawn (up to
    /// `log_capacity`), oldest first, with its instant on the MCU's and the host's clocks:
    /// what a replug test measures the host's reconnect from.
    pub fn plug_log(&self) -> Vec<PlugEvent> {
        lock(&self.shared).plugs.iter().copied().collect()
    }

    /// Forgets the frame, motor and plug logs.
    pub fn clear_logs(&self) {
        let mut sh = lock(&self.shared);
        sh.frames.clear();
        sh.motors.clear();
        sh.plugs.clear();
    }

    /// Counters since spawn.
    pub fn stats(&self) -> VmcuStats {
        lock(&self.shared).stats
    }

    /// How late the core thread woke for its due events since spawn (host time from the
    /// instant the event was due to the instant it ran; its schedule accuracy in real time).
    pub fn schedule_lateness(&self) -> LatenessStats {
        lock(&self.shared).lateness.stats()
    }

    /// Blocks until `stop` becomes true (checked every 50 ms) or the core thread ends: the body
    /// of a `pipebot sim`-style command, e.g. with a `signal-hook` flag.
    pub fn run_until(&self, stop: &AtomicBool) {
        while !stop.load(Ordering::Relaxed) {
            if lock(&self.core)
                .as_ref()
                .is_none_or(JoinHandle::is_finished)
            {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Stops the threads, closes the pty and removes the symlink. Idempotent; also done on drop.
    pub fn stop(&self) {
        let _ = self.tx.send(CoreMsg::Stop);
        if let Some(h) = lock(&self.core).take() {
            let _ = h.join();
        }
        let mut port = lock(&self.port);
        if let Some(mut r) = port.reader.take() {
            r.stop();
            if let (Some(link), Some(path)) = (&self.link_path, &port.slave_path) {
                remove_symlink_if(link, path);
            }
        }
    }
}

impl Drop for VirtualMcu {
    fn drop(&mut self) {
        self.stop();
    }
}

impl std::fmt::Debug for VirtualMcu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VirtualMcu")
            .field("port", &self.port_path())
            .field("link", &self.link_path)
            .finish_non_exhaustive()
    }
}
