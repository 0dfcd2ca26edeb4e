//! Tests of the BMI160 driver against a small model of the chip's register file, wired to the
//! driver through the wire messages (driver.poll / outbox → model → replies → driver).

use std::collections::VecDeque;

use pipebot_config::ImuConfig;
use pipebot_wire::{FixedOffset, I2cReadReply, I2cWriteReply, Message};

use super::*;

const US: u64 = 1_000;
const BURST_PERIOD_US: u64 = 5_000;

/// What the driver did to the chip (or the MCU), with the host time it arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Op {
    Read { reg: u8, count: u8 },
    Write { reg: u8, value: u8 },
    StreamStart(ImuStreamStart),
    StreamStop,
}

/// The BMI160 behind the MCU's I²C bridge: registers, power modes with their start-up times,
/// the FOC, and a log of every access. Breaking a datasheet wait is recorded as a violation.
struct Chip {
    regs: [u8; 128],
    chip_id: u8,
    acc_normal_at: Option<u64>,
    gyr_normal_at: Option<u64>,
    cmd_ready_at: u64,
    foc_ready_at: Option<u64>,
    log: Vec<(u64, Op)>,
    violations: Vec<String>,
    /// Never answer reads of this register.
    drop_reads_of: Option<u8>,
    /// Answer every I²C request with this status.
    fail_with: Option<I2cStatus>,
    /// The power modes never reach normal.
    pmu_stuck: bool,
    /// ACC_RANGE ignores writes (reads back the default).
    acc_range_stuck: bool,
}

impl Chip {
    fn new() -> Self {
        let mut c = Self {
            regs: [0; 128],
            chip_id: regs::CHIP_ID_VALUE,
            acc_normal_at: None,
            gyr_normal_at: None,
            cmd_ready_at: 0,
            foc_ready_at: None,
            log: vec![],
            violations: vec![],
            drop_reads_of: None,
            fail_with: None,
            pmu_stuck: false,
            acc_range_stuck: false,
        };
        c.power_on_defaults();
        c
    }

    fn power_on_defaults(&mut self) {
        self.regs = [0; 128];
        self.regs[regs::ACC_CONF as usize] = 0x28;
        self.regs[regs::ACC_RANGE as usize] = 0x03;
        self.regs[regs::GYR_CONF as usize] = 0x28;
        self.regs[regs::GYR_RANGE as usize] = 0x00;
        // 25 °C.
        self.regs[regs::TEMPERATURE as usize] = 0x00;
        self.regs[regs::TEMPERATURE as usize + 1] = 0x04;
        // Gyro offset MSBs in OFFSET_6 bits 5:0 must survive the enable write.
        self.regs[regs::OFFSET_6 as usize] = 0x15;
        self.acc_normal_at = None;
        self.gyr_normal_at = None;
        self.foc_ready_at = None;
    }

    fn normal(at: Option<u64>, now: u64) -> bool {
        at.is_some_and(|t| now >= t)
    }

    fn read_reg(&self, reg: u8, now: u64) -> u8 {
        match reg {
            regs::CHIP_ID => self.chip_id,
            regs::PMU_STATUS => {
                let acc = u8::from(!self.pmu_stuck && Self::normal(self.acc_normal_at, now));
                let gyr = u8::from(!self.pmu_stuck && Self::normal(self.gyr_normal_at, now));
                (acc << 4) | (gyr << 2)
            }
            regs::STATUS => {
                let foc = self.foc_ready_at.is_none_or(|t| now >= t);
                regs::status::DRDY_ACC
                    | regs::status::DRDY_GYR
                    | regs::status::NVM_RDY
                    | if foc { regs::status::FOC_RDY } else { 0 }
            }
            r => self.regs[usize::from(r & 0x7F)],
        }
    }

    fn write_reg(&mut self, reg: u8, value: u8, now: u64) {
        if reg != regs::CMD {
            if reg == regs::ACC_RANGE && self.acc_range_stuck {
                return;
            }
            self.regs[usize::from(reg & 0x7F)] = value;
            return;
        }
        // A soft reset is always accepted; other commands must wait for the previous one.
        if now < self.cmd_ready_at && value != regs::cmd::SOFT_RESET {
            self.violations.push(format!(
                "CMD {value:#04x} at {} µs, {} µs before the previous command's wait ended",
                now / US,
                (self.cmd_ready_at - now) / US
            ));
        }
        match value {
            regs::cmd::SOFT_RESET => {
                self.power_on_defaults();
                self.cmd_ready_at = now + SOFT_RESET_WAIT_NS;
            }
            regs::cmd::ACC_NORMAL => {
                self.acc_normal_at = Some(now + 3_800 * US);
                self.cmd_ready_at = now + ACC_NORMAL_WAIT_NS;
            }
            regs::cmd::GYR_NORMAL => {
                self.gyr_normal_at = Some(now + 75_000 * US);
                self.cmd_ready_at = now + GYR_NORMAL_WAIT_NS;
            }
            regs::cmd::START_FOC => {
                if !(Self::normal(self.acc_normal_at, now) && Self::normal(self.gyr_normal_at, now))
                {
                    self.violations
                        .push("FOC started before normal mode".into());
                }
                let done = now + 250_000 * US;
                self.foc_ready_at = Some(done);
                self.cmd_ready_at = done;
                // The offsets the FOC will find.
                self.regs[regs::OFFSET_0 as usize..regs::OFFSET_6 as usize]
                    .copy_from_slice(&[3, 0xFE, 7, 0x10, 0x20, 0x30]);
            }
            other => self
                .violations
                .push(format!("unexpected command {other:#04x}")),
        }
    }

    /// The MCU's answer to a host message, if any.
    fn handle(&mut self, msg: &Message, now: u64) -> Option<Message> {
        match *msg {
            Message::I2cRead(r) => {
                self.log.push((
                    now,
                    Op::Read {
                        reg: r.reg,
                        count: r.count,
                    },
                ));
                if self.drop_reads_of == Some(r.reg) {
                    return None;
                }
                if let Some(status) = self.fail_with {
                    return Some(Message::I2cReadReply(I2cReadReply {
                        tag: r.tag,
                        status,
                        len: 0,
                        data: [0; 16],
                    }));
                }
                let mut data = [0; 16];
                for (i, b) in data.iter_mut().take(usize::from(r.count)).enumerate() {
                    *b = self.read_reg(r.reg + i as u8, now);
                }
                Some(Message::I2cReadReply(I2cReadReply {
                    tag: r.tag,
                    status: I2cStatus::Ok,
                    len: r.count,
                    data,
                }))
            }
            Message::I2cWrite(w) => {
                assert_eq!(w.addr, 0x68);
                assert_eq!(w.len, 1, "the driver writes one register at a time");
                let value = w.data[0];
                self.log.push((now, Op::Write { reg: w.reg, value }));
                if let Some(status) = self.fail_with {
                    return Some(Message::I2cWriteReply(I2cWriteReply { tag: w.tag, status }));
                }
                self.write_reg(w.reg, value, now);
                Some(Message::I2cWriteReply(I2cWriteReply {
                    tag: w.tag,
                    status: I2cStatus::Ok,
                }))
            }
            Message::ImuStreamStart(s) => {
                self.log.push((now, Op::StreamStart(s)));
                None
            }
            Message::ImuStreamStop(_) => {
                self.log.push((now, Op::StreamStop));
                None
            }
            ref other => panic!("the BMI160 driver sent {other:?}"),
        }
    }

    fn ops(&self) -> Vec<Op> {
        self.log.iter().map(|&(_, op)| op).collect()
    }

    /// Host times of writes of `value` to CMD.
    fn cmd_times(&self, value: u8) -> Vec<u64> {
        self.log
            .iter()
            .filter(|(_, op)| {
                *op == Op::Write {
                    reg: regs::CMD,
                    value,
                }
            })
            .map(|&(t, _)| t)
            .collect()
    }
}

/// Driver + chip + a link with a reply latency, run on a fixed host-time step.
struct Rig {
    d: Bmi160,
    chip: Chip,
    out: Outbox,
    now: u64,
    latency_ns: u64,
    in_flight: VecDeque<(u64, Message)>,
}

impl Rig {
    fn new(imu: ImuConfig) -> Self {
        Self::with_options(imu, Bmi160Options::default())
    }

    fn with_options(imu: ImuConfig, options: Bmi160Options) -> Self {
        Self {
            d: Bmi160::new(&imu, options).unwrap(),
            chip: Chip::new(),
            out: Outbox::new(),
            now: 1_000 * MS,
            latency_ns: MS,
            in_flight: VecDeque::new(),
        }
    }

    fn link_up(&mut self) {
        self.d.on_link_up(self.now, &mut self.out);
        self.pump();
    }

    /// Hands the driver's messages to the chip and due replies to the driver.
    fn pump(&mut self) {
        loop {
            let msgs: Vec<Message> = self.out.drain().collect();
            for m in &msgs {
                if let Some(reply) = self.chip.handle(m, self.now) {
                    self.in_flight
                        .push_back((self.now + self.latency_ns, reply));
                }
            }
            let mut delivered = false;
            while self.in_flight.front().is_some_and(|(t, _)| *t <= self.now) {
                let (_, reply) = self.in_flight.pop_front().unwrap();
                delivered = true;
                match reply {
                    Message::I2cReadReply(r) => {
                        self.d.on_i2c_read_reply(&r, self.now, &mut self.out)
                    }
                    Message::I2cWriteReply(w) => {
                        self.d.on_i2c_write_reply(&w, self.now, &mut self.out)
                    }
                    _ => unreachable!(),
                }
            }
            if msgs.is_empty() && !delivered {
                return;
            }
        }
    }

    fn step(&mut self, dt_ns: u64) {
        self.now += dt_ns;
        self.d.poll(self.now, &mut self.out);
        self.pump();
    }

    /// Runs in 0.5 ms steps until `done` or `max_ns` elapsed; returns whether `done` held.
    fn run_until(&mut self, max_ns: u64, done: impl Fn(&Bmi160) -> bool) -> bool {
        let end = self.now + max_ns;
        while self.now < end {
            if done(&self.d) {
                return true;
            }
            self.step(MS / 2);
        }
        done(&self.d)
    }

    fn run_to_streaming(&mut self) {
        self.link_up();
        let ok = self.run_until(2_000 * MS, |d| {
            matches!(d.state(), Bmi160State::Streaming | Bmi160State::Failed(_))
        });
        assert!(ok);
        assert_eq!(
            self.d.state(),
            Bmi160State::Streaming,
            "{:?}",
            self.d.state()
        );
    }
}

fn no_foc() -> ImuConfig {
    ImuConfig {
        fast_offset_compensation: false,
        ..ImuConfig::default()
    }
}

fn streaming(imu: ImuConfig) -> Rig {
    let mut rig = Rig::new(imu);
    rig.run_to_streaming();
    rig
}

fn read(reg: u8, count: u8) -> Op {
    Op::Read { reg, count }
}

fn write(reg: u8, value: u8) -> Op {
    Op::Write { reg, value }
}

// --- initialisation -------------------------------------------------------------------------

#[test]
fn init_happy_path_in_order_with_datasheet_waits() {
    let mut rig = Rig::new(no_foc());
    // Replies without latency: the waits must come from the driver, not from the link.
    rig.latency_ns = 0;
    rig.run_to_streaming();
    assert!(rig.chip.violations.is_empty(), "{:?}", rig.chip.violations);

    // The sequence, with repeated PMU_STATUS polls collapsed.
    let mut ops = rig.chip.ops();
    ops.dedup();
    let expected = vec![
        Op::StreamStop,
        read(regs::CHIP_ID, 1),
        write(regs::CMD, 0xB6),
        write(regs::CMD, 0x11),
        write(regs::CMD, 0x15),
        read(regs::PMU_STATUS, 1),
        write(regs::ACC_CONF, 0x29), // bandwidth normal (2 << 4) | ODR 200 Hz (9)
        write(regs::ACC_RANGE, 0x05), // ±4 g
        write(regs::GYR_CONF, 0x29),
        write(regs::GYR_RANGE, 0x02), // ±500 °/s
        read(regs::ACC_CONF, 4),
        read(regs::ERR_REG, 1),
        read(regs::TEMPERATURE, 2),
        Op::StreamStart(ImuStreamStart {
            addr: 0x68,
            start_reg: 0x0C,
            len: 16,
            period_us: 5_000,
        }),
    ];
    assert_eq!(ops, expected);

    // The datasheet waits between the commands, measured from the host's now_ns.
    let reset = rig.chip.cmd_times(0xB6)[0];
    let acc = rig.chip.cmd_times(0x11)[0];
    let gyr = rig.chip.cmd_times(0x15)[0];
    assert!(
        acc - reset >= SOFT_RESET_WAIT_NS,
        "{} µs",
        (acc - reset) / US
    );
    assert!(gyr - acc >= ACC_NORMAL_WAIT_NS, "{} µs", (gyr - acc) / US);
    let first_pmu = rig
        .chip
        .log
        .iter()
        .find(|(_, op)| *op == read(regs::PMU_STATUS, 1))
        .unwrap()
        .0;
    assert!(first_pmu - gyr >= GYR_NORMAL_WAIT_NS);
    // And not much more than needed (0.5 ms poll step).
    assert!(acc - reset <= SOFT_RESET_WAIT_NS + MS);
    assert!(gyr - acc <= ACC_NORMAL_WAIT_NS + MS);
    assert!(first_pmu - gyr <= GYR_NORMAL_WAIT_NS + MS);

    assert_eq!(rig.d.temperature_c(), 25.0);
    let s = rig.d.stats();
    assert_eq!((s.init_runs, s.init_completed, s.init_failed), (1, 1, 0));
    assert_eq!(s.timeouts, 0);
}

#[test]
fn wrong_chip_id_fails_naming_the_value() {
    let mut rig = Rig::new(no_foc());
    rig.chip.chip_id = 0x42;
    rig.link_up();
    rig.run_until(500 * MS, |d| matches!(d.state(), Bmi160State::Failed(_)));
    let Bmi160State::Failed(err) = rig.d.state() else {
        panic!("{:?}", rig.d.state());
    };
    assert_eq!(
        err,
        Bmi160Error::ChipId {
            addr: 0x68,
            found: 0x42
        }
    );
    assert_eq!(
        err.to_string(),
        "BMI160 at 0x68: CHIP_ID reads 0x42, expected 0xD1 (wrong sensor or wiring)"
    );
    // Nothing is written to a chip that is not a BMI160.
    assert_eq!(rig.chip.ops(), vec![Op::StreamStop, read(regs::CHIP_ID, 1)]);
    // And the driver stays failed.
    rig.run_until(500 * MS, |_| false);
    assert_eq!(rig.chip.log.len(), 2);
}

#[test]
fn timeouts_retry_then_fail() {
    let mut rig = Rig::new(no_foc());
    rig.chip.drop_reads_of = Some(regs::PMU_STATUS);
    rig.link_up();
    rig.run_until(2_000 * MS, |d| matches!(d.state(), Bmi160State::Failed(_)));
    assert_eq!(
        rig.d.state(),
        Bmi160State::Failed(Bmi160Error::Timeout {
            addr: 0x68,
            step: InitStep::PollPmu,
            attempts: 4
        })
    );
    let polls: Vec<u64> = rig
        .chip
        .log
        .iter()
        .filter(|(_, op)| *op == read(regs::PMU_STATUS, 1))
        .map(|&(t, _)| t)
        .collect();
    assert_eq!(polls.len(), 4, "one request and three retries");
    assert!(polls.windows(2).all(|w| w[1] - w[0] >= 50 * MS));
    let s = rig.d.stats();
    assert_eq!((s.timeouts, s.i2c_retries, s.init_failed), (4, 3, 1));
    let Bmi160State::Failed(err) = rig.d.state() else {
        unreachable!()
    };
    assert_eq!(
        err.to_string(),
        "BMI160 at 0x68: no reply to \"read PMU_STATUS\" after 4 attempts (MCU's I²C bridge \
         not answering)"
    );
    assert!(err.is_transient());

    // A bridge that stays silent: the initialisation runs again after 0.5 s, 1 s, 2 s…
    let failed_at = rig.now;
    rig.run_until(4_000 * MS, |_| false);
    let runs: Vec<u64> = rig
        .chip
        .log
        .iter()
        .filter(|(t, op)| *t > failed_at && *op == read(regs::CHIP_ID, 1))
        .map(|&(t, _)| t)
        .collect();
    assert!(runs.len() >= 2, "{runs:?}");
    let first = runs[0] - failed_at;
    assert!(
        (REINIT_BACKOFF_NS..REINIT_BACKOFF_NS + 5 * MS).contains(&first),
        "{first}"
    );
    // Each run fails after its own ~160 ms of retries; the wait before the next one doubled.
    let second = runs[1] - runs[0];
    assert!(second >= 2 * REINIT_BACKOFF_NS, "{second}");
    assert_eq!(rig.d.stats().init_retries, runs.len() as u64);

    // The bridge answers again: the next run streams, without a link up in between.
    rig.chip.drop_reads_of = None;
    assert!(rig.run_until(10_000 * MS, |d| d.state() == Bmi160State::Streaming));
    let s = rig.d.stats();
    assert_eq!(s.init_completed, 1);
    assert_eq!(s.init_runs, 1 + s.init_retries);
}

#[test]
fn i2c_errors_retry_then_fail_with_a_hint() {
    let mut rig = Rig::new(no_foc());
    rig.chip.fail_with = Some(I2cStatus::AddressNack);
    rig.link_up();
    rig.run_until(1_000 * MS, |d| matches!(d.state(), Bmi160State::Failed(_)));
    let Bmi160State::Failed(err) = rig.d.state() else {
        panic!("{:?}", rig.d.state());
    };
    assert_eq!(
        err,
        Bmi160Error::I2c {
            addr: 0x68,
            step: InitStep::ReadChipId,
            status: I2cStatus::AddressNack,
            attempts: 4
        }
    );
    assert!(err.to_string().contains("no device acknowledges"), "{err}");
    assert_eq!(rig.d.stats().i2c_errors, 4);
}

#[test]
fn stuck_power_modes_repeat_the_power_up_then_fail() {
    let mut rig = Rig::new(no_foc());
    rig.chip.pmu_stuck = true;
    rig.link_up();
    rig.run_until(5_000 * MS, |d| matches!(d.state(), Bmi160State::Failed(_)));
    assert_eq!(
        rig.d.state(),
        Bmi160State::Failed(Bmi160Error::PowerUp {
            addr: 0x68,
            pmu: 0,
            attempts: 4
        })
    );
    assert_eq!(rig.chip.cmd_times(0x11).len(), 4);
    assert_eq!(rig.chip.cmd_times(0x15).len(), 4);
    assert_eq!(rig.d.stats().power_retries, 3);
    assert!(rig.chip.violations.is_empty(), "{:?}", rig.chip.violations);
}

#[test]
fn config_read_back_mismatch_fails() {
    let mut rig = Rig::new(no_foc());
    rig.chip.acc_range_stuck = true;
    rig.link_up();
    rig.run_until(1_000 * MS, |d| matches!(d.state(), Bmi160State::Failed(_)));
    assert_eq!(
        rig.d.state(),
        Bmi160State::Failed(Bmi160Error::ConfigMismatch {
            addr: 0x68,
            reg: regs::ACC_RANGE,
            wrote: 0x05,
            read: 0x03
        })
    );
}

#[test]
fn reinit_after_link_up() {
    let mut rig = streaming(no_foc());
    let before = rig.chip.log.len();
    // MCU reset: link down and up again; the whole sequence runs again.
    rig.d.on_link_down();
    assert_eq!(rig.d.state(), Bmi160State::LinkDown);
    rig.step(10 * MS);
    assert_eq!(rig.chip.log.len(), before, "silent while the link is down");
    rig.run_to_streaming();
    let again: Vec<Op> = rig.chip.log[before..].iter().map(|&(_, op)| op).collect();
    assert_eq!(again[0], Op::StreamStop);
    assert_eq!(again[1], read(regs::CHIP_ID, 1));
    assert_eq!(rig.chip.cmd_times(0xB6).len(), 2);
    assert!(matches!(again.last(), Some(Op::StreamStart(_))));
    let s = rig.d.stats();
    assert_eq!((s.init_runs, s.init_completed), (2, 2));
    assert!(rig.chip.violations.is_empty(), "{:?}", rig.chip.violations);
}

#[test]
fn link_up_during_init_restarts_and_ignores_late_replies() {
    let mut rig = Rig::new(no_foc());
    rig.link_up();
    // Into the 80 ms gyro wait.
    rig.run_until(20 * MS, |_| false);
    assert_eq!(rig.d.state(), Bmi160State::Initialising(InitStep::PollPmu));
    // A late reply from before the restart arrives after it.
    rig.d.on_link_up(rig.now, &mut rig.out);
    let stale = I2cWriteReply {
        tag: 1,
        status: I2cStatus::Ok,
    };
    rig.d.on_i2c_write_reply(&stale, rig.now, &mut rig.out);
    assert_eq!(rig.d.stats().stale_replies, 1);
    rig.pump();
    rig.run_until(2_000 * MS, |d| d.state() == Bmi160State::Streaming);
    assert_eq!(rig.d.state(), Bmi160State::Streaming);
    assert_eq!(rig.chip.cmd_times(0xB6).len(), 2);
}

#[test]
fn foc_runs_when_at_rest() {
    let mut rig = Rig::new(ImuConfig::default()); // fast_offset_compensation = true
    rig.d.set_at_rest(true);
    rig.run_to_streaming();
    assert!(rig.chip.violations.is_empty(), "{:?}", rig.chip.violations);
    let mut ops = rig.chip.ops();
    ops.dedup();
    let err = ops
        .iter()
        .position(|op| *op == read(regs::ERR_REG, 1))
        .unwrap();
    assert_eq!(
        &ops[err + 1..],
        &[
            // Gyro FOC on, accel x 0 g (3), y 0 g (3), z +1 g (1).
            write(regs::FOC_CONF, 0b0111_1101),
            write(regs::CMD, 0x03),
            read(regs::STATUS, 1),
            read(regs::OFFSET_0, 7),
            // Enable bits 7 and 6, the gyro offset MSBs kept.
            write(regs::OFFSET_6, 0xC0 | 0x15),
            read(regs::TEMPERATURE, 2),
            Op::StreamStart(ImuStreamStart {
                addr: 0x68,
                start_reg: 0x0C,
                len: 16,
                period_us: 5_000
            }),
        ]
    );
    // foc_rdy was polled until the FOC finished (250 ms in the model).
    let start = rig.chip.cmd_times(0x03)[0];
    let last_status_poll = rig
        .chip
        .log
        .iter()
        .filter(|(_, op)| *op == read(regs::STATUS, 1))
        .map(|&(t, _)| t)
        .next_back()
        .unwrap();
    assert!(last_status_poll - start >= 250 * MS);
    assert_eq!(rig.d.stats().foc_done, 1);
}

#[test]
fn a_reinit_writes_back_the_previous_focs_offsets_instead_of_a_new_foc() {
    let mut rig = Rig::new(ImuConfig::default());
    rig.d.set_at_rest(true);
    rig.run_to_streaming();
    assert_eq!(rig.d.stats().foc_done, 1);
    // An MCU reset (a replug): the chip comes back with its power-on registers.
    rig.chip.power_on_defaults();
    let before = rig.chip.log.len();
    rig.d.set_at_rest(false); // no FOC could run now
    rig.link_up();
    rig.run_to_streaming_from_here();
    let again: Vec<Op> = rig.chip.log[before..].iter().map(|&(_, op)| op).collect();
    assert!(!again.contains(&write(regs::CMD, 0x03)), "a second FOC ran");
    let err = again
        .iter()
        .position(|op| *op == read(regs::ERR_REG, 1))
        .unwrap();
    // The offsets the first FOC found, OFFSET_6 with the enable bits and MSBs last.
    let offsets = [3, 0xFE, 7, 0x10, 0x20, 0x30, 0xC0 | 0x15];
    let writes: Vec<Op> = (0..7u8)
        .map(|i| write(regs::OFFSET_0 + i, offsets[usize::from(i)]))
        .collect();
    assert_eq!(&again[err + 1..err + 8], &writes[..]);
    assert_eq!(
        &rig.chip.regs[regs::OFFSET_0 as usize..=regs::OFFSET_6 as usize],
        &offsets
    );
    let s = rig.d.stats();
    assert_eq!((s.foc_done, s.foc_restored, s.foc_skipped), (1, 1, 0));
    assert!(rig.chip.violations.is_empty(), "{:?}", rig.chip.violations);
}

#[test]
fn foc_waits_for_rest_then_skips() {
    let opts = Bmi160Options {
        foc_rest_timeout_ms: 500,
        ..Bmi160Options::default()
    };
    // Comes to rest in time: waits, then runs the FOC.
    let mut rig = Rig::with_options(ImuConfig::default(), opts);
    rig.link_up();
    rig.run_until(400 * MS, |_| false);
    assert_eq!(
        rig.d.state(),
        Bmi160State::Initialising(InitStep::WaitForRest)
    );
    rig.d.set_at_rest(true);
    rig.run_until(2_000 * MS, |d| d.state() == Bmi160State::Streaming);
    assert_eq!(rig.d.stats().foc_done, 1);

    // Never at rest: skipped after the timeout, streaming without offsets.
    let mut rig = Rig::with_options(ImuConfig::default(), opts);
    rig.run_to_streaming();
    assert_eq!(rig.d.stats().foc_skipped, 1);
    assert!(!rig.chip.ops().contains(&write(regs::CMD, 0x03)));
}

#[test]
fn foc_discarded_when_the_robot_moves() {
    let mut rig = Rig::new(ImuConfig::default());
    rig.d.set_at_rest(true);
    rig.link_up();
    rig.run_until(2_000 * MS, |d| {
        d.state() == Bmi160State::Initialising(InitStep::PollFocRdy)
    });
    rig.d.set_at_rest(false);
    rig.run_to_streaming_from_here();
    assert_eq!(rig.d.stats().foc_aborted, 1);
    assert!(
        !rig.chip.ops().iter().any(|op| matches!(
            op,
            Op::Write {
                reg: regs::OFFSET_6,
                ..
            }
        )),
        "offsets must not be enabled"
    );
}

impl Rig {
    fn run_to_streaming_from_here(&mut self) {
        self.run_until(2_000 * MS, |d| d.state() == Bmi160State::Streaming);
        assert_eq!(self.d.state(), Bmi160State::Streaming);
    }
}

#[test]
fn foc_targets_follow_the_mounting() {
    let upside_down = ImuConfig {
        mounting_rpy_deg: [180.0, 0.0, 0.0],
        ..ImuConfig::default()
    };
    let cfg = Bmi160Config::new(&upside_down, Bmi160Options::default()).unwrap();
    // z −1 g (2).
    assert_eq!(cfg.foc_conf(), 0b0111_1110);
    let skewed = ImuConfig {
        mounting_rpy_deg: [30.0, 0.0, 0.0],
        ..ImuConfig::default()
    };
    let cfg = Bmi160Config::new(&skewed, Bmi160Options::default()).unwrap();
    assert_eq!(cfg.foc_conf(), regs::foc::GYR_EN, "gyro only");
}

#[test]
fn nacks_busy_retried_bad_argument_fails() {
    let mut rig = Rig::new(no_foc());
    rig.d.on_link_up(rig.now, &mut rig.out);
    // Swallow the chip id read and nack it as busy.
    let msgs: Vec<Message> = rig.out.drain().collect();
    assert!(matches!(msgs[1], Message::I2cRead(_)));
    let nack = |code| Nack {
        ref_type: MessageType::I2cRead.code(),
        ref_seq: 0,
        code,
        detail: 0,
    };
    rig.d.on_nack(&nack(NackCode::Busy), rig.now, &mut rig.out);
    assert!(rig.out.is_empty());
    rig.run_until(1_000 * MS, |d| d.state() == Bmi160State::Streaming);
    assert_eq!(rig.d.state(), Bmi160State::Streaming);
    assert_eq!(rig.d.stats().nacks, 1);

    let mut rig = Rig::new(no_foc());
    rig.d.on_link_up(rig.now, &mut rig.out);
    rig.out.drain().count();
    rig.d
        .on_nack(&nack(NackCode::BadArgument), rig.now, &mut rig.out);
    assert!(matches!(
        rig.d.state(),
        Bmi160State::Failed(Bmi160Error::Rejected {
            step: InitStep::ReadChipId,
            code: NackCode::BadArgument,
            ..
        })
    ));
}

#[test]
fn temperature_is_read_once_a_second_and_carried() {
    let mut rig = streaming(no_foc());
    let start = rig.now;
    rig.chip.regs[regs::TEMPERATURE as usize] = 0x00;
    rig.chip.regs[regs::TEMPERATURE as usize + 1] = 0xFC; // −1024 → 21 °C
    rig.run_until(3_100 * MS, |_| false);
    let reads: Vec<u64> = rig
        .chip
        .log
        .iter()
        .filter(|(t, op)| *t > start && *op == read(regs::TEMPERATURE, 2))
        .map(|&(t, _)| t)
        .collect();
    assert_eq!(reads.len(), 3, "{reads:?}");
    assert!(
        reads
            .windows(2)
            .all(|w| (w[1] - w[0]).abs_diff(1_000 * MS) <= MS)
    );
    assert_eq!(rig.d.temperature_c(), 21.0);
    let mut feed = Feed::new(&rig);
    let s = feed.next(&mut rig.d, [0; 3], [0, 0, 8192]).unwrap();
    assert_eq!(s.temperature_c, 21.0);
}

#[test]
fn config_errors() {
    let odr = |odr_hz| ImuConfig {
        odr_hz,
        ..ImuConfig::default()
    };
    assert_eq!(
        Bmi160::new(&odr(300), Bmi160Options::default()).unwrap_err(),
        Bmi160ConfigError::Odr(300)
    );
    let e = Bmi160::new(&odr(1600), Bmi160Options::default()).unwrap_err();
    assert_eq!(e, Bmi160ConfigError::OdrTooFastForStream(1600));
    assert!(e.to_string().contains("800 Hz"));
    assert!(Bmi160::new(&odr(800), Bmi160Options::default()).is_ok());
    let range = ImuConfig {
        accel_range_g: 3,
        ..ImuConfig::default()
    };
    assert!(Bmi160::new(&range, Bmi160Options::default()).is_err());
}

#[test]
fn odr_and_range_codes() {
    for (hz, code, ticks, us) in [
        (25, 6, 1024, 40_000),
        (50, 7, 512, 20_000),
        (100, 8, 256, 10_000),
        (200, 9, 128, 5_000),
        (400, 10, 64, 2_500),
        (800, 11, 32, 1_250),
        (1600, 12, 16, 625),
    ] {
        let odr = Odr::from_hz(hz).unwrap();
        assert_eq!(odr.code(), code);
        assert_eq!(odr.hz(), hz);
        assert_eq!(odr.period_ticks(), ticks);
        assert_eq!(odr.period_us(), us);
        // n = 8 + log2(Hz / 100).
        assert_eq!(f64::from(code), 8.0 + (f64::from(hz) / 100.0).log2());
    }
    assert_eq!(
        [2, 4, 8, 16].map(|g| AccRange::from_g(g).unwrap().code()),
        [0x03, 0x05, 0x08, 0x0C]
    );
    assert_eq!(
        [2000, 1000, 500, 250, 125].map(|d| GyrRange::from_dps(d).unwrap().code()),
        [0, 1, 2, 3, 4]
    );
}

// --- samples ---------------------------------------------------------------------------------

fn burst(
    index: u16,
    missed: u16,
    gyro: [i16; 3],
    accel: [i16; 3],
    st: u32,
    status: u8,
) -> ImuBurst {
    let mut data = [0u8; 16];
    for (i, v) in gyro.iter().chain(&accel).enumerate() {
        data[2 * i..2 * i + 2].copy_from_slice(&v.to_le_bytes());
    }
    data[12..15].copy_from_slice(&st.to_le_bytes()[..3]);
    data[15] = status;
    ImuBurst {
        index,
        missed,
        data,
    }
}

const HOST_AT_MCU_ZERO: u64 = 50_000_000_000;
const TB: FixedOffset = FixedOffset {
    host_ns_at_zero: HOST_AT_MCU_ZERO,
};

/// The BMI160's sensortime clock seen from the MCU: it runs `rate` times as fast as the MCU's
/// and reads `st0` ticks at MCU time `t0_us`.
#[derive(Clone, Copy)]
struct SensorClock {
    rate: f64,
    t0_us: f64,
    st0: f64,
}

impl SensorClock {
    /// Unwrapped ticks at an MCU time.
    fn ticks_at(&self, t_us: f64) -> u64 {
        (self.st0 + (t_us - self.t0_us) * self.rate / regs::SENSORTIME_US_PER_LSB).floor() as u64
    }

    /// MCU time of an unwrapped tick count.
    fn mcu_us_of(&self, ticks: u64) -> f64 {
        self.t0_us + (ticks as f64 - self.st0) * regs::SENSORTIME_US_PER_LSB / self.rate
    }
}

/// Bursts as the MCU would stream them: every 5 ms of MCU time, with the sensortime latched
/// 70 µs after the frame's time stamp.
struct Feed {
    index: u16,
    missed: u16,
    t_us: u64,
    clock: SensorClock,
    status: u8,
}

impl Feed {
    fn new(_rig: &Rig) -> Self {
        Self::with_clock(SensorClock {
            rate: 1.0,
            t0_us: 0.0,
            // Read phase in the middle of a sample period.
            st0: 1_000.0 * 128.0 + 64.0,
        })
    }

    fn with_clock(clock: SensorClock) -> Self {
        Self {
            index: 0,
            missed: 0,
            t_us: 2_000_000,
            clock,
            status: 0xC0,
        }
    }

    fn skip(&mut self, bursts: u64) {
        self.t_us += bursts * BURST_PERIOD_US;
    }

    fn next(&mut self, d: &mut Bmi160, gyro: [i16; 3], accel: [i16; 3]) -> Option<ImuSample> {
        let st = self.clock.ticks_at(self.t_us as f64 + 70.0);
        let b = burst(
            self.index,
            self.missed,
            gyro,
            accel,
            (st % u64::from(regs::SENSORTIME_MODULUS)) as u32,
            self.status,
        );
        let s = d.on_imu_burst(&b, self.t_us as u32, &TB);
        self.t_us += BURST_PERIOD_US;
        self.index = self.index.wrapping_add(1);
        s
    }

    /// Host ns at which the sample read by the latest burst was taken.
    fn truth_ns(&self) -> f64 {
        let read = self
            .clock
            .ticks_at((self.t_us - BURST_PERIOD_US) as f64 + 70.0);
        let sample = read - read % 128;
        HOST_AT_MCU_ZERO as f64 + self.clock.mcu_us_of(sample) * 1e3
    }
}

fn assert_vec(got: [f32; 3], want: [f64; 3], what: &str) {
    for i in 0..3 {
        let tol = 1e-5 * want[i].abs().max(1.0);
        assert!(
            (f64::from(got[i]) - want[i]).abs() <= tol,
            "{what}[{i}]: got {got:?}, want {want:?}"
        );
    }
}

const G: f64 = 9.806_65;
const DEG: f64 = core::f64::consts::PI / 180.0;

#[test]
fn decodes_at_4g_500dps() {
    let mut rig = streaming(no_foc());
    let mut feed = Feed::new(&rig);
    // Hand-computed: 65.6 LSB per °/s, 8192 LSB per g.
    let s = feed
        .next(&mut rig.d, [656, -1312, 3280], [4096, -2048, 8192])
        .unwrap();
    assert_vec(s.gyro_rad_s, [10.0 * DEG, -20.0 * DEG, 50.0 * DEG], "gyro");
    assert_vec(
        s.gyro_rad_s,
        [0.174_532_9, -0.349_065_9, 0.872_664_6],
        "gyro",
    );
    assert_vec(s.accel_m_s2, [0.5 * G, -0.25 * G, G], "accel");
    assert_vec(s.accel_m_s2, [4.903_325, -2.451_662_5, 9.806_65], "accel");
    assert_eq!(s.flags, 0);
    assert_eq!(s.header.seq, 0);
    assert_eq!(s.header.source, 0);
}

#[test]
fn decodes_at_16g_2000dps() {
    let mut rig = streaming(ImuConfig {
        accel_range_g: 16,
        gyro_range_dps: 2000,
        ..no_foc()
    });
    let mut ops = rig.chip.ops();
    ops.dedup();
    assert!(ops.contains(&write(regs::ACC_RANGE, 0x0C)));
    assert!(ops.contains(&write(regs::GYR_RANGE, 0x00)));
    let mut feed = Feed::new(&rig);
    // 16.4 LSB per °/s, 2048 LSB per g.
    let s = feed
        .next(&mut rig.d, [164, -328, 1640], [2048, -1024, 4096])
        .unwrap();
    assert_vec(
        s.gyro_rad_s,
        [0.174_532_9, -0.349_065_9, 1.745_329_3],
        "gyro",
    );
    assert_vec(s.accel_m_s2, [9.806_65, -4.903_325, 19.613_3], "accel");
}

#[test]
fn decodes_the_protocol_test_vector_at_2g() {
    let mut rig = streaming(ImuConfig {
        accel_range_g: 2,
        gyro_range_dps: 2000,
        ..no_foc()
    });
    // PROTOCOL.md 10.4: gyro 18, −16, 3; accel 16, 32, 16384 (1 g at ±2 g).
    let data = [
        0x12, 0x00, 0xf0, 0xff, 0x03, 0x00, 0x10, 0x00, 0x20, 0x00, 0x00, 0x40, 0x9a, 0x3c, 0x01,
        0xc0,
    ];
    let b = ImuBurst {
        index: 200,
        missed: 1,
        data,
    };
    let s = rig.d.on_imu_burst(&b, 12_345_678, &TB).unwrap();
    assert_vec(
        s.gyro_rad_s,
        [18.0 / 16.4 * DEG, -16.0 / 16.4 * DEG, 3.0 / 16.4 * DEG],
        "gyro",
    );
    assert_vec(
        s.accel_m_s2,
        [16.0 / 16384.0 * G, 32.0 / 16384.0 * G, G],
        "accel",
    );
    assert_eq!(
        s.sensor_time,
        0x01_3C9A & !127,
        "floored to the 200 Hz grid"
    );
    assert_eq!(s.flags, 0);
}

#[test]
fn mounting_rotation_into_the_robot_frame() {
    let a = [1000i16, 2000, 8192];
    let w = [656i16, 1312, 1968]; // 10, 20, 30 °/s
    let (ax, ay, az) = (1000.0 / 8192.0 * G, 2000.0 / 8192.0 * G, G);
    let (wx, wy, wz) = (10.0 * DEG, 20.0 * DEG, 30.0 * DEG);
    for (rpy, accel, gyro) in [
        ([0.0, 0.0, 0.0], [ax, ay, az], [wx, wy, wz]),
        // Yaw 90°: sensor x points along robot y, sensor y along robot −x.
        ([0.0, 0.0, 90.0], [-ay, ax, az], [-wy, wx, wz]),
        // Roll 180° (upside down): y and z flip.
        ([180.0, 0.0, 0.0], [ax, -ay, -az], [wx, -wy, -wz]),
        // Both, z-y-x: R = Rz(90) · Rx(180).
        ([180.0, 0.0, 90.0], [ay, ax, -az], [wy, wx, -wz]),
    ] {
        let mut rig = streaming(ImuConfig {
            mounting_rpy_deg: rpy,
            ..no_foc()
        });
        let mut feed = Feed::new(&rig);
        let s = feed.next(&mut rig.d, w, a).unwrap();
        assert_vec(s.accel_m_s2, accel, &format!("accel {rpy:?}"));
        assert_vec(s.gyro_rad_s, gyro, &format!("gyro {rpy:?}"));
    }
    // Upside-down sensor at rest reads −1 g on its z; the robot's z reads +g.
    let mut rig = streaming(ImuConfig {
        mounting_rpy_deg: [180.0, 0.0, 0.0],
        ..no_foc()
    });
    let mut feed = Feed::new(&rig);
    let s = feed.next(&mut rig.d, [0; 3], [0, 0, -8192]).unwrap();
    assert_vec(s.accel_m_s2, [0.0, 0.0, G], "upside down at rest");
}

#[test]
fn stamps_are_the_sample_times() {
    let mut rig = streaming(no_foc());
    let mut feed = Feed::new(&rig);
    for _ in 0..400 {
        let s = feed.next(&mut rig.d, [1, 2, 3], [4, 5, 6]).unwrap();
        let err = s.header.stamp_ns as f64 - feed.truth_ns();
        // Within the sensortime quantisation (39 µs) at worst.
        assert!(err.abs() < 25_000.0, "{err} ns");
    }
}

/// A host time at the end of the u64 range (any `TimeBase` may return one): the sample's
/// stamp saturates. Its sub-µs part added to it overflowed (a panic in debug builds, a stamp
/// near 0 in release).
#[test]
fn a_stamp_at_the_host_clocks_limit_saturates() {
    struct AtLimit;
    impl TimeBase for AtLimit {
        fn host_ns(&self, _mcu_time_us: u32) -> u64 {
            u64::MAX
        }
    }
    let mut rig = streaming(no_foc());
    let mut feed = Feed::new(&rig);
    for k in 0..50 {
        let st = feed.clock.ticks_at(feed.t_us as f64 + 70.0);
        let b = burst(
            feed.index,
            0,
            [1, 2, 3],
            [4, 5, 6],
            (st % u64::from(regs::SENSORTIME_MODULUS)) as u32,
            0xC0,
        );
        let s = rig.d.on_imu_burst(&b, feed.t_us as u32, &AtLimit).unwrap();
        assert_eq!(s.header.stamp_ns, u64::MAX, "burst {k}");
        feed.t_us += BURST_PERIOD_US;
        feed.index = feed.index.wrapping_add(1);
    }
}

#[test]
fn sensortime_wrap_is_unwrapped() {
    let mut rig = streaming(no_foc());
    // 50 samples before the 24-bit wrap, in the middle of a sample period.
    let st0 = f64::from(regs::SENSORTIME_MODULUS) - 50.0 * 128.0 + 64.0;
    let mut feed = Feed::with_clock(SensorClock {
        rate: 1.0,
        t0_us: 2_000_000.0,
        st0,
    });
    let mut last: Option<ImuSample> = None;
    let mut wrapped = false;
    for _ in 0..100 {
        let s = feed.next(&mut rig.d, [1, 2, 3], [4, 5, 6]).unwrap();
        assert_eq!(s.flags & IMU_FLAG_TIME_GAP, 0, "no gap across the wrap");
        assert!((s.header.stamp_ns as f64 - feed.truth_ns()).abs() < 25_000.0);
        if let Some(l) = last {
            let dt = s.header.stamp_ns - l.header.stamp_ns;
            assert!(dt.abs_diff(5_000_000) <= 2, "{dt} ns");
            assert_eq!(
                s.sensor_time,
                (l.sensor_time + 128) % regs::SENSORTIME_MODULUS
            );
            wrapped |= s.sensor_time < l.sensor_time;
        }
        last = Some(s);
    }
    assert!(wrapped);
    assert_eq!(rig.d.stats().time_gaps, 0);
    assert_eq!(rig.d.stats().sensortime_jumps, 0);
}

#[test]
fn stamps_follow_a_drifting_sensor_clock() {
    let mut rig = streaming(no_foc());
    // The BMI160's oscillator 0.5 % fast against the MCU crystal: a fixed offset alone would
    // be 25 ms off after 5 s.
    let mut feed = Feed::with_clock(SensorClock {
        rate: 1.005,
        t0_us: 2_000_000.0,
        st0: 12_345.0,
    });
    let mut worst_late = 0.0f64;
    for k in 0..2_000 {
        // Different values each time: not frozen.
        let v = (k % 100) as i16;
        let Some(s) = feed.next(&mut rig.d, [v, 0, 0], [0, 0, 8192]) else {
            panic!("no sample at {k}");
        };
        if s.flags & IMU_FLAG_NOT_READY != 0 {
            continue; // a second read of the same sample
        }
        let err = s.header.stamp_ns as f64 - feed.truth_ns();
        assert!(err.abs() < 1_000_000.0, "{k}: {err} ns");
        if k >= 400 {
            worst_late = worst_late.max(err.abs());
        }
    }
    assert!(worst_late < 20_000.0, "{worst_late} ns after 2 s");
    assert!((rig.d.clock_fit().rate() - 1.0 / 1.005).abs() < 1e-4);
}

#[test]
fn time_gap_flags() {
    let mut rig = streaming(no_foc());
    let mut feed = Feed::new(&rig);
    let s = feed.next(&mut rig.d, [1, 2, 3], [4, 5, 6]).unwrap();
    assert_eq!(s.flags, 0);
    // A burst lost on the link: index and sensortime both skip one period.
    feed.skip(1);
    feed.index += 1;
    let s = feed.next(&mut rig.d, [2, 2, 3], [4, 5, 6]).unwrap();
    assert_eq!(s.flags, IMU_FLAG_TIME_GAP);
    assert_eq!(rig.d.stats().lost_bursts, 1);
    assert_eq!(rig.d.stats().missed_samples, 1);
    // A slot the MCU missed: `missed` grows.
    feed.skip(1);
    feed.index += 1;
    feed.missed += 1;
    let s = feed.next(&mut rig.d, [3, 2, 3], [4, 5, 6]).unwrap();
    assert_eq!(s.flags, IMU_FLAG_TIME_GAP);
    assert_eq!(rig.d.stats().mcu_missed, 1);
    // Normal again.
    let s = feed.next(&mut rig.d, [4, 2, 3], [4, 5, 6]).unwrap();
    assert_eq!(s.flags, 0);
    assert_eq!(rig.d.stats().time_gaps, 2);
}

#[test]
fn frozen_flag_after_n_identical_bursts() {
    let mut rig = streaming(no_foc()); // frozen_bursts = 20
    let mut feed = Feed::new(&rig);
    feed.next(&mut rig.d, [1, 2, 3], [4, 5, 6]).unwrap();
    for k in 2..=25 {
        let s = feed.next(&mut rig.d, [7, 7, 7], [7, 7, 7]).unwrap();
        let identical = k - 1; // bursts showing the same values so far
        assert_eq!(s.flags & IMU_FLAG_FROZEN != 0, identical >= 20, "burst {k}");
    }
    assert_eq!(rig.d.stats().frozen, 5);
    // One axis changes: the flag clears at once.
    let s = feed.next(&mut rig.d, [7, 7, 8], [7, 7, 7]).unwrap();
    assert_eq!(s.flags & IMU_FLAG_FROZEN, 0);
}

#[test]
fn saturation_flags() {
    let mut rig = streaming(no_foc());
    let mut feed = Feed::new(&rig);
    let s = feed
        .next(&mut rig.d, [0, 0, 0], [i16::MAX, 0, 8192])
        .unwrap();
    assert_eq!(s.flags, IMU_FLAG_ACCEL_SATURATED);
    let s = feed
        .next(&mut rig.d, [0, 0, i16::MIN], [1, 0, 8192])
        .unwrap();
    assert_eq!(s.flags, IMU_FLAG_GYRO_SATURATED);
    let s = feed
        .next(&mut rig.d, [32_766, -32_767, 0], [-32_767, 32_766, 8192])
        .unwrap();
    assert_eq!(s.flags, 0, "one LSB inside the range is not saturated");
    let s = feed
        .next(&mut rig.d, [i16::MAX, 0, 0], [0, i16::MIN, 8192])
        .unwrap();
    assert_eq!(s.flags, IMU_FLAG_ACCEL_SATURATED | IMU_FLAG_GYRO_SATURATED);
    assert_eq!(rig.d.stats().accel_saturated, 2);
    assert_eq!(rig.d.stats().gyro_saturated, 2);
}

#[test]
fn not_ready_flag() {
    let mut rig = streaming(no_foc());
    let mut feed = Feed::new(&rig);
    feed.status = regs::status::DRDY_GYR;
    let s = feed.next(&mut rig.d, [0; 3], [0, 0, 8192]).unwrap();
    assert_eq!(s.flags, IMU_FLAG_NOT_READY);
    feed.status = 0xC0 | regs::status::FOC_RDY | regs::status::NVM_RDY;
    let s = feed.next(&mut rig.d, [1, 0, 0], [0, 0, 8192]).unwrap();
    assert_eq!(s.flags, 0);
    assert_eq!(rig.d.stats().not_ready, 1);
}

#[test]
fn bursts_before_streaming_are_ignored() {
    let mut rig = Rig::new(no_foc());
    let b = burst(0, 0, [0; 3], [0; 3], 0, 0xC0);
    assert!(rig.d.on_imu_burst(&b, 0, &TB).is_none());
    rig.link_up();
    assert!(rig.d.on_imu_burst(&b, 0, &TB).is_none());
    assert_eq!(rig.d.stats().bursts_ignored, 2);
}

#[test]
fn sensortime_jump_reinitialises_the_chip() {
    let mut rig = streaming(no_foc());
    let mut feed = Feed::new(&rig);
    for _ in 0..10 {
        feed.next(&mut rig.d, [1, 2, 3], [4, 5, 6]).unwrap();
    }
    // The chip restarted (brown-out): its sensortime starts again near 0.
    feed.clock = SensorClock {
        rate: 1.0,
        t0_us: feed.t_us as f64,
        st0: 100.0,
    };
    assert!(feed.next(&mut rig.d, [1, 2, 3], [4, 5, 6]).is_none());
    assert_eq!(rig.d.stats().sensortime_jumps, 1);
    rig.step(MS / 2);
    assert!(matches!(rig.d.state(), Bmi160State::Initialising(_)));
    rig.run_to_streaming_from_here();
    assert_eq!(rig.d.stats().init_runs, 2);
}

proptest::proptest! {
    /// Scale and sign: every raw value decodes to raw / sensitivity, per axis.
    #[test]
    fn decode_is_raw_over_sensitivity(
        g in proptest::array::uniform3(-32_767i16..32_767),
        a in proptest::array::uniform3(-32_767i16..32_767),
    ) {
        let mut d = Bmi160::new(&no_foc(), Bmi160Options::default()).unwrap();
        d.phase = Phase::Streaming;
        let s = d.on_imu_burst(&burst(0, 0, g, a, 64, 0xC0), 1_000, &TB).unwrap();
        for i in 0..3 {
            let gw = f64::from(g[i]) / 65.6 * DEG;
            let aw = f64::from(a[i]) / 8192.0 * G;
            proptest::prop_assert!((f64::from(s.gyro_rad_s[i]) - gw).abs() <= 1e-6 * gw.abs().max(1.0));
            proptest::prop_assert!((f64::from(s.accel_m_s2[i]) - aw).abs() <= 1e-6 * aw.abs().max(1.0));
        }
    }
}
