//! The core thread: runs the firmware in real time, writes its frames to the pty (with the
//! corruption injector), and serves the handle's requests.

use std::fs::File;
use std::io::{self, Write};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crossbeam::channel::{Receiver, RecvTimeoutError, Sender};
use pipebot_wire::{DecodeError, Frame, ResetCause};

use crate::clock::SimClock;
use crate::firmware::{Firmware, Outgoing};
use crate::logs::{PlugEvent, Shared, Truth};
use crate::plant::Plant;
use pipebot_core::SplitMix64;

/// A closure run on the plant in the core thread.
pub(crate) type PlantJob = Box<dyn FnOnce(&mut dyn Plant) + Send>;
/// A closure run on the EZO circuits in the core thread.
pub(crate) type EzoJob = Box<dyn FnOnce(&mut pipebot_sim_ezo::SimBus) + Send>;

/// A request to the core thread.
pub(crate) enum CoreMsg {
    /// The reader decoded a frame (or failed to) at `at`.
    Rx {
        generation: u64,
        at: Instant,
        result: Result<Frame, DecodeError>,
    },
    /// The reader saw the host open or close the slave.
    Attached { generation: u64, attached: bool },
    /// Ground truth now.
    Truth(Sender<Truth>),
    /// Run a closure on the plant (then acknowledge).
    WithPlant(PlantJob),
    /// Run a closure on the EZO circuits (then acknowledge).
    WithEzo(EzoJob),
    /// Replace the water profile.
    Water(crate::probes::WaterProfile),
    /// Reboot with this cause.
    Reset(ResetCause),
    /// Replace the port (`None`: unplugged); a new port reboots the MCU. Acknowledged.
    Port {
        port: Option<(Arc<File>, u64)>,
        reply: Sender<()>,
    },
    /// Corruption injector: 1 in `n` bytes (0 = off).
    Corruption(u32),
    /// Knob: sonar echo line stuck.
    SonarStuck(bool),
    /// Knob: BMI160 present.
    ImuPresent(bool),
    /// Knob: BMI160 CHIP_ID.
    ChipId(u8),
    /// Stop the thread.
    Stop,
}

struct Port {
    file: Arc<File>,
    generation: u64,
    attached: bool,
}

pub(crate) struct Core {
    fw: Firmware,
    clock: SimClock,
    rx: Receiver<CoreMsg>,
    shared: Arc<Mutex<Shared>>,
    port: Option<Port>,
    corrupt_one_in: u32,
    rng: SplitMix64,
}

impl Core {
    pub(crate) fn new(
        fw: Firmware,
        clock: SimClock,
        rx: Receiver<CoreMsg>,
        shared: Arc<Mutex<Shared>>,
        port: (Arc<File>, u64),
        corrupt_one_in: u32,
        seed: u64,
    ) -> Self {
        Self {
            fw,
            clock,
            rx,
            shared,
            port: Some(Port {
                file: port.0,
                generation: port.1,
                attached: false,
            }),
            corrupt_one_in,
            rng: SplitMix64::new(seed),
        }
    }

    /// Runs until `Stop` or until every sender is gone.
    pub(crate) fn run(mut self) {
        loop {
            let woke = Instant::now();
            let now = self.clock.sim_us_at(woke);
            if let Some(d) = self.fw.deadline().filter(|&d| d <= now) {
                let late = woke.saturating_duration_since(self.clock.instant_of(d));
                if let Ok(mut sh) = self.shared.lock() {
                    sh.lateness.record(late);
                }
            }
            self.fw.advance_to(now);
            self.flush();
            let msg = match self.fw.deadline() {
                Some(d) => match self.rx.recv_deadline(self.clock.instant_of(d)) {
                    Ok(m) => m,
                    Err(RecvTimeoutError::Timeout) => continue,
                    Err(RecvTimeoutError::Disconnected) => return,
                },
                None => match self.rx.recv() {
                    Ok(m) => m,
                    Err(_) => return,
                },
            };
            if !self.handle(msg) {
                return;
            }
            while let Ok(m) = self.rx.try_recv() {
                if !self.handle(m) {
                    return;
                }
            }
        }
    }

    fn is_current(&self, generation: u64) -> bool {
        self.port
            .as_ref()
            .is_some_and(|p| p.generation == generation)
    }

    fn handle(&mut self, msg: CoreMsg) -> bool {
        let now = self.clock.now_us();
        match msg {
            CoreMsg::Rx {
                generation,
                at,
                result,
            } => {
                if self.is_current(generation) {
                    let rx = self.clock.sim_us_at(at);
                    match result {
                        Ok(frame) => self.fw.on_frame(frame, rx),
                        Err(e) => self.fw.on_rx_error(e, rx),
                    }
                }
            }
            CoreMsg::Attached {
                generation,
                attached,
            } => {
                if let Some(p) = self.port.as_mut().filter(|p| p.generation == generation) {
                    p.attached = attached;
                    tracing::debug!(attached, "virtual MCU: host attach state");
                    if attached {
                        self.fw.on_host_attached(now);
                    }
                }
            }
            CoreMsg::Truth(reply) => {
                let _ = reply.send(self.fw.truth(now));
            }
            CoreMsg::WithPlant(f) => self.fw.with_plant(now, f),
            CoreMsg::WithEzo(f) => self.fw.with_ezo(now, f),
            CoreMsg::Water(w) => self.fw.set_water(now, w),
            CoreMsg::Reset(cause) => self.fw.reset(now, cause),
            CoreMsg::Port { port, reply } => {
                let host_ns = host_monotonic_ns();
                self.flush();
                self.port = port.map(|(file, generation)| Port {
                    file,
                    generation,
                    attached: false,
                });
                if let Ok(mut sh) = self.shared.lock() {
                    sh.stats.host_attached = false;
                }
                if self.port.is_some() {
                    self.fw.reset(now, ResetCause::EXTERNAL);
                }
                if let Ok(mut sh) = self.shared.lock() {
                    let event = PlugEvent {
                        plugged: self.port.is_some(),
                        sim_time_us: now,
                        mcu_time_us: self.fw.mcu_time(now),
                        boot_count: sh.stats.boot_count,
                        host_ns,
                    };
                    sh.log_plug(event);
                }
                let _ = reply.send(());
            }
            CoreMsg::Corruption(n) => self.corrupt_one_in = n,
            CoreMsg::SonarStuck(s) => self.fw.set_sonar_stuck(s),
            CoreMsg::ImuPresent(p) => self.fw.set_imu_present(p),
            CoreMsg::ChipId(id) => self.fw.set_chip_id(id),
            CoreMsg::Stop => return false,
        }
        true
    }

    /// Writes the frames the firmware put on the line to the host, if one is attached.
    fn flush(&mut self) {
        let out = self.fw.take_output();
        if out.is_empty() {
            return;
        }
        let mut logs = Vec::with_capacity(out.len());
        for Outgoing { bytes, mut log } in out {
            if let Some(port) = self.port.as_ref().filter(|p| p.attached) {
                let mut wire = [0u8; pipebot_wire::MAX_FRAME_LEN];
                let wire = &mut wire[..bytes.len()];
                wire.copy_from_slice(&bytes);
                let mut flipped = 0u64;
                if self.corrupt_one_in > 0 {
                    for b in wire.iter_mut() {
                        if self.rng.below(self.corrupt_one_in) == 0 {
                            *b ^= 1 << self.rng.below(8);
                            flipped += 1;
                        }
                    }
                }
                log.touched = flipped > 0;
                log.delivered = match (&*port.file).write(wire) {
                    Ok(n) => n == wire.len(),
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => false,
                    Err(e) => {
                        tracing::debug!("virtual MCU: write to the pty failed: {e}");
                        false
                    }
                };
                if let Ok(mut sh) = self.shared.lock() {
                    sh.stats.bits_flipped += flipped;
                    sh.stats.frames_corrupted += u64::from(log.touched);
                    sh.stats.frames_delivered += u64::from(log.delivered);
                }
            }
            logs.push(log);
        }
        if let Ok(mut sh) = self.shared.lock() {
            for l in logs {
                sh.log_frame(l);
            }
        }
    }
}

/// The host's `CLOCK_MONOTONIC` now, ns (the bus samples' time base).
fn host_monotonic_ns() -> u64 {
    let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    u64::try_from(ts.tv_sec).unwrap_or(0) * 1_000_000_000 + u64::try_from(ts.tv_nsec).unwrap_or(0)
}
