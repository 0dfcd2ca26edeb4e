//! The water-quality probes and the line pressure through the driver thread: `McuNode::step`
//! (the real link, the EZO and pressure drivers, the real bus) against the virtual MCU over its
//! pty, the emulated EZO circuits behind the raw I²C messages and the plant's line pressure on
//! the analog stream. What is judged comes from the samples themselves — each reading's cycle
//! number and stamp, each pressure sample's index and stamp — and from the virtual MCU's truth,
//! never from the test's sleeps.
//!
//! The probes are the emulator's error-free ones (no offset, noise or drift) that start at the
//! truth, so a reading's allowed error is the circuit's stated accuracy plus the probe's lag,
//! and in water that does not change the lag is nil: a reading off by more is the host's
//! fault (a missing temperature compensation alone puts pH, EC and DO outside it at 12 °C).
#![allow(missing_docs)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use pipebot_bus::{Bus, BusOptions, Publisher, Subscriber, monotonic_ns};
use pipebot_config::Config;
use pipebot_msgs::{
    CalPoint, PROBE_FLAG_TEMP_COMPENSATED, PressureSample, ProbeAction, ProbeReading, ProbeReply,
    ProbeRequest, ProbeStatus, Quantity, source, topics,
};
use pipebot_node::McuNode;
use pipebot_vmcu::{
    Circuit, CircuitFault, SimplePlant, SimplePlantParams, VirtualMcu, VmcuConfig, WaterState,
};

/// One rig at a time: each has its virtual MCU and driver thread, and two cores.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

struct Rig {
    vmcu: VirtualMcu,
    node: McuNode,
    readings_sub: Subscriber<ProbeReading>,
    pressure_sub: Subscriber<PressureSample>,
    replies_sub: Subscriber<ProbeReply>,
    cmd: Publisher<ProbeRequest>,
    readings: Vec<ProbeReading>,
    pressure: Vec<PressureSample>,
    replies: Vec<ProbeReply>,
    next_id: u64,
    _bus: Bus,
    _dir: tempfile::TempDir,
}

fn bus_options(dir: &std::path::Path, name: &str) -> BusOptions {
    BusOptions {
        root: Some(dir.join("bus")),
        prefix: Some(format!("pbprobes{}_", std::process::id())),
        ..BusOptions::new(name)
    }
}

/// The emulator's circuits that work (not made absent by `[sim.water]`) get error-free probes
/// starting at the truth, with a 0.2 s lag.
fn ideal_probes(vmcu: &VirtualMcu) {
    vmcu.with_ezo(|bus| {
        for c in Circuit::ALL {
            if bus.circuit(c).fault() != CircuitFault::None {
                continue;
            }
            let probe = pipebot_sim_ezo::ProbeModel {
                time_constant_s: 0.2,
                initial: None,
                ..pipebot_sim_ezo::ProbeModel::ideal(c)
            };
            bus.replace(pipebot_sim_ezo::SimCircuit::new(c, probe, 11));
        }
    });
}

impl Rig {
    /// The virtual MCU of `config` (its `[sim.water]`), then, after `before_node` ran on the
    /// bus, the driver thread.
    fn start(config: Config, before_node: impl FnOnce(&Bus, &mut Publisher<ProbeRequest>)) -> Self {
        let vmcu = VmcuConfig::from_config(&config);
        Self::start_with(config, vmcu, before_node)
    }

    /// As [`Rig::start`] with a virtual MCU of its own configuration.
    fn start_with(
        mut config: Config,
        vmcu: VmcuConfig,
        before_node: impl FnOnce(&Bus, &mut Publisher<ProbeRequest>),
    ) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let vmcu = VirtualMcu::spawn(
            vmcu,
            Box::new(SimplePlant::new(SimplePlantParams::from_config(&config))),
        )
        .unwrap();
        ideal_probes(&vmcu);
        config.link.port = vmcu.port_path().display().to_string();
        let bus = Bus::open(&bus_options(dir.path(), "probes")).unwrap();
        let mut cmd = bus
            .publisher(&topics::PROBE_CMD, source::id(source::TOOL, 1))
            .unwrap();
        before_node(&bus, &mut cmd);
        let node = McuNode::new(&bus, &config).unwrap();
        Self {
            vmcu,
            node,
            readings_sub: bus.subscriber(&topics::PROBE_READING).unwrap(),
            pressure_sub: bus.subscriber(&topics::PRESSURE).unwrap(),
            replies_sub: bus.subscriber(&topics::PROBE_REPLY).unwrap(),
            cmd,
            readings: Vec::new(),
            pressure: Vec::new(),
            replies: Vec::new(),
            next_id: 1,
            _bus: bus,
            _dir: dir,
        }
    }

    fn step(&mut self) {
        self.node.step();
        while let Some(s) = self.readings_sub.receive_copy().unwrap() {
            self.readings.push(s);
        }
        while let Some(s) = self.pressure_sub.receive_copy().unwrap() {
            self.pressure.push(s);
        }
        while let Some(s) = self.replies_sub.receive_copy().unwrap() {
            self.replies.push(s);
        }
        assert_eq!(self.readings_sub.missed(), 0, "the test fell behind");
        assert_eq!(self.pressure_sub.missed(), 0, "the test fell behind");
    }

    /// Steps until `cond`; `limit` is a guard for a stuck test, not a measurement.
    fn run_until(&mut self, what: &str, limit: Duration, mut cond: impl FnMut(&Rig) -> bool) {
        let end = Instant::now() + limit;
        while !cond(self) {
            assert!(Instant::now() < end, "timed out waiting for: {what}");
            self.step();
        }
    }

    /// Readings of the complete cycles so far (a cycle is complete once a later one began).
    fn cycles_complete(&self) -> u32 {
        self.readings
            .iter()
            .map(|r| r.cycle)
            .max()
            .unwrap_or(0)
            .saturating_sub(1)
    }

    /// Publishes `req` (stamped now, with a fresh id) and returns the node's one reply to it.
    fn request(
        &mut self,
        action: ProbeAction,
        quantity: Quantity,
        point: CalPoint,
        value: f64,
    ) -> ProbeReply {
        let mut req = ProbeRequest {
            request_id: self.next_id,
            value,
            action: action.into(),
            quantity: quantity.into(),
            point: point.into(),
            ..ProbeRequest::default()
        };
        self.next_id += 1;
        self.send(&mut req)
    }

    fn send(&mut self, req: &mut ProbeRequest) -> ProbeReply {
        req.header.stamp_ns = monotonic_ns();
        let id = req.request_id;
        self.cmd.publish(*req).unwrap();
        self.run_until("the reply", Duration::from_secs(60), |r| {
            r.replies.iter().any(|p| p.request_id == id)
        });
        // Exactly once: a little longer, and still one.
        let n = self.replies.len();
        for _ in 0..20 {
            self.step();
        }
        let mine: Vec<ProbeReply> = self
            .replies
            .iter()
            .copied()
            .filter(|p| p.request_id == id)
            .collect();
        assert_eq!(mine.len(), 1, "one reply to request {id}: {mine:?} ({n})");
        mine[0]
    }
}

/// The truth a circuit's reading is judged against.
fn truth_of(w: &WaterState, q: Quantity) -> f64 {
    match q {
        Quantity::Ph => w.ph,
        Quantity::Orp => w.orp_mv,
        Quantity::Conductivity => w.ec_us_cm,
        Quantity::DissolvedOxygen => w.do_mg_l,
        Quantity::Temperature => w.temp_c,
        Quantity::Pressure => unreachable!(),
    }
}

fn ezo_quantity(q: Quantity) -> pipebot_ezo::Quantity {
    use pipebot_ezo::Quantity as Q;
    match q {
        Quantity::Ph => Q::Ph,
        Quantity::Orp => Q::Orp,
        Quantity::Conductivity => Q::Conductivity,
        Quantity::DissolvedOxygen => Q::DissolvedOxygen,
        Quantity::Temperature => Q::Temperature,
        Quantity::Pressure => unreachable!(),
    }
}

fn probes_config() -> Config {
    let mut c = Config::default();
    c.probes.enabled = true;
    // Cycles back to back (a cycle takes ~1.6 s), so that a few seconds hold several.
    c.probes.cycle_s = 1.0;
    c
}

/// With every circuit fitted: each complete cycle has one reading of each, a value within the
/// circuit's accuracy of the water, pH, EC and DO compensated with the RTD's temperature; cycles
/// start at most `cycle_s` apart; the line pressure arrives every 100 ms by its stamps, without
/// a lost index, within one ADC count of the plant's. Then the probe commands: a calibration
/// changes the circuit's `Cal,?` count in the reply and in the readings after it, clearing it
/// returns to 0, a point the circuit does not have and unknown field values are refused, `Read`
/// answers one cycle and `List` the circuits; a request sent before the node attached is never
/// executed (the topic keeps no history, so it is not even delivered; were it replayed, the
/// node's stamp check would count it stale).
#[test]
fn readings_pressure_and_probe_commands_through_the_node() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut rig = Rig::start(probes_config(), |_, cmd| {
        // Sent before the node exists: a previous node's request.
        let mut old = ProbeRequest {
            request_id: 999,
            value: 4.0,
            action: ProbeAction::Calibrate.into(),
            quantity: Quantity::Ph.into(),
            point: CalPoint::Mid.into(),
            ..ProbeRequest::default()
        };
        old.header.stamp_ns = monotonic_ns();
        cmd.publish(old).unwrap();
    });
    rig.run_until("three complete cycles", Duration::from_secs(60), |r| {
        r.cycles_complete() >= 3
    });
    let water = rig.vmcu.truth().water;
    let fitted = [
        Quantity::Temperature,
        Quantity::Ph,
        Quantity::Orp,
        Quantity::Conductivity,
        Quantity::DissolvedOxygen,
    ];
    let mut rtd_stamps = Vec::new();
    for cycle in 1..=3 {
        let of_cycle: Vec<&ProbeReading> =
            rig.readings.iter().filter(|r| r.cycle == cycle).collect();
        assert_eq!(of_cycle.len(), 5, "cycle {cycle}: {of_cycle:?}");
        for q in fitted {
            let r = of_cycle
                .iter()
                .find(|r| r.quantity.get() == Some(q))
                .unwrap_or_else(|| panic!("cycle {cycle}: no {q:?}"));
            assert_eq!(r.status.get(), Some(ProbeStatus::Ok), "{r:?}");
            let truth = truth_of(&water, q);
            let acc = ezo_quantity(q).accuracy(truth).unwrap();
            assert!(
                (r.value - truth).abs() <= acc,
                "cycle {cycle} {q:?}: {} for {truth} (±{acc})",
                r.value
            );
            let compensated = matches!(
                q,
                Quantity::Ph | Quantity::Conductivity | Quantity::DissolvedOxygen
            );
            assert_eq!(
                r.flags & PROBE_FLAG_TEMP_COMPENSATED != 0,
                compensated,
                "{q:?}"
            );
            if compensated {
                assert!(
                    (f64::from(r.compensation_c) - water.temp_c).abs() <= 0.11,
                    "compensated with {} °C in {} °C water",
                    r.compensation_c,
                    water.temp_c
                );
            }
            assert_eq!(r.calibration_points, 0, "Cal,? asked at link up: {r:?}");
            assert!(r.detail.is_empty());
            if q == Quantity::Temperature {
                rtd_stamps.push(r.header.stamp_ns);
            }
        }
    }
    for w in rtd_stamps.windows(2) {
        assert!(
            w[1] - w[0] >= 1_000_000_000,
            "cycles start at most every cycle_s: {} ms apart",
            (w[1] - w[0]) / 1_000_000
        );
    }

    // The pressure: every index, every 100 ms by the MCU's stamps, the plant's 300 kPa.
    let p = &rig.pressure;
    assert!(p.len() >= 30, "{} pressure samples", p.len());
    let kpa = rig.vmcu.truth().line_pressure_kpa;
    let count_kpa = rig.config_full_scale() / 1024.0 / 0.8;
    for s in p {
        assert_eq!(s.status.get(), Some(ProbeStatus::Ok), "{s:?}");
        assert_eq!(s.flags, 0);
        assert!(
            (s.pressure_kpa - kpa).abs() <= count_kpa,
            "{} kPa for {kpa} kPa",
            s.pressure_kpa
        );
    }
    for w in p.windows(2) {
        assert_eq!(w[1].index, w[0].index.wrapping_add(1), "a lost sample");
        assert!(w[1].header.stamp_ns > w[0].header.stamp_ns);
    }
    let (first, last) = (p.first().unwrap(), p.last().unwrap());
    let period_ns = (last.header.stamp_ns - first.header.stamp_ns) as f64
        / f64::from(last.index.wrapping_sub(first.index));
    assert!(
        (period_ns / 1e6 - 100.0).abs() < 1.0,
        "pressure period {:.3} ms",
        period_ns / 1e6
    );
    assert_eq!(rig.node.counters().probes.pressure_lost, 0);

    // Calibrations: the reply carries the circuit's Cal,? count; later readings too.
    let r = rig.request(
        ProbeAction::Calibrate,
        Quantity::Temperature,
        CalPoint::Single,
        water.temp_c,
    );
    assert_eq!((r.accepted, r.calibration_points), (1, 1), "{r:?}");
    assert_eq!(r.quantity.get(), Some(Quantity::Temperature));
    let r = rig.request(
        ProbeAction::Calibrate,
        Quantity::Ph,
        CalPoint::Mid,
        water.ph,
    );
    assert_eq!((r.accepted, r.calibration_points), (1, 1), "{r:?}");
    assert!(r.message.as_str().contains("ph calibrated at mid"), "{r:?}");
    let since = rig.readings.len();
    rig.run_until(
        "an RTD reading after the calibration",
        Duration::from_secs(60),
        |r| {
            r.readings[since..]
                .iter()
                .any(|x| x.quantity.get() == Some(Quantity::Temperature))
        },
    );
    let rtd = rig.readings[since..]
        .iter()
        .find(|x| x.quantity.get() == Some(Quantity::Temperature))
        .unwrap();
    assert_eq!(rtd.calibration_points, 1, "{rtd:?}");
    let r = rig.request(
        ProbeAction::ClearCalibration,
        Quantity::Ph,
        CalPoint::Mid,
        0.0,
    );
    assert_eq!((r.accepted, r.calibration_points), (1, 0), "{r:?}");
    // A point pH does not have, a pressure calibration, unknown codes: refused, named.
    let r = rig.request(ProbeAction::Calibrate, Quantity::Ph, CalPoint::Dry, 0.0);
    assert_eq!((r.accepted, r.calibration_points), (0, 255), "{r:?}");
    assert!(
        r.message.as_str().contains("no calibration point dry"),
        "{r:?}"
    );
    let r = rig.request(
        ProbeAction::Calibrate,
        Quantity::Pressure,
        CalPoint::Single,
        1.0,
    );
    assert_eq!(r.accepted, 0, "{r:?}");
    let r = rig.request(
        ProbeAction::Calibrate,
        Quantity::Ph,
        CalPoint::Mid,
        f64::NAN,
    );
    assert_eq!(r.accepted, 0, "{r:?}");
    assert!(r.message.as_str().contains("out of range"), "{r:?}");
    for (action, quantity, point, what) in [
        (9u8, 0u8, 0u8, "unknown action code 9"),
        (2, 77, 0, "unknown quantity code 77"),
        (2, 0, 200, "unknown calibration point code 200"),
    ] {
        let mut req = ProbeRequest {
            request_id: rig.next_id,
            ..ProbeRequest::default()
        };
        rig.next_id += 1;
        req.action.0 = action;
        req.quantity.0 = quantity;
        req.point.0 = point;
        let r = rig.send(&mut req);
        assert_eq!(r.accepted, 0, "{r:?}");
        assert_eq!(r.message.as_str(), what);
    }

    // Read: the readings of one cycle, a line per circuit.
    let r = rig.request(ProbeAction::Read, Quantity::Ph, CalPoint::Mid, 0.0);
    assert_eq!(r.accepted, 1, "{r:?}");
    let lines: Vec<&str> = r.message.as_str().lines().collect();
    assert_eq!(lines.len(), 5, "{lines:?}");
    assert!(
        lines[0].starts_with("rtd 12.0") && lines[0].ends_with(" °C"),
        "{lines:?}"
    );
    assert!(
        lines[1].starts_with("ph 7.4") && lines[1].ends_with(" pH (compensated 12.0 °C)"),
        "{lines:?}"
    );
    assert!(lines[3].starts_with("ec 45") && lines[3].contains("µS/cm (compensated"));
    // List: type, firmware, address and calibration points of each.
    let r = rig.request(ProbeAction::List, Quantity::Ph, CalPoint::Mid, 0.0);
    assert_eq!(r.accepted, 1, "{r:?}");
    let lines: Vec<&str> = r.message.as_str().lines().collect();
    assert_eq!(
        lines,
        [
            "rtd: EZO-RTD 2.16 at 0x66, cal 1",
            "ph: EZO-pH 2.16 at 0x63, cal 0",
            "orp: EZO-ORP 2.16 at 0x62, cal 0",
            "ec: EZO-EC 2.16 at 0x64, cal 0",
            "do: EZO-DO 2.16 at 0x61, cal 0",
        ]
    );

    let c = rig.node.counters();
    assert!(
        !rig.replies.iter().any(|r| r.request_id == 999),
        "the replayed request was answered"
    );
    // `pipebot/probe/cmd` keeps no history: the old request never reached this node.
    assert_eq!(pipebot_msgs::topics::PROBE_CMD.qos.history, 0);
    assert_eq!(c.probes.requests_stale, 0, "{c:?}");
    assert_eq!(c.probes.requests_foreign, 0);
    assert_eq!(c.publish_failures, 0);
    let ezo = rig.node.ezo().unwrap().stats();
    assert_eq!(
        (ezo.timeouts, ezo.garbage, ezo.events_dropped),
        (0, 0, 0),
        "{ezo:?}"
    );
    rig.vmcu.stop();
}

impl Rig {
    fn config_full_scale(&self) -> f64 {
        self.node.pressure().unwrap().config().full_scale_kpa
    }
}

/// Child role: a process that is not the daemon publishing probe commands (a calibration of the
/// RTD) until stdin closes.
fn foreign_commands() {
    let root = std::env::var("PIPEBOT_TEST_BUS_ROOT").unwrap();
    let prefix = std::env::var("PIPEBOT_TEST_BUS_PREFIX").unwrap();
    let bus = Bus::open(&BusOptions {
        root: Some(root.into()),
        prefix: Some(prefix),
        cleanup_dead_nodes: false,
        ..BusOptions::new("intruder")
    })
    .unwrap();
    let mut cmd = bus
        .publisher(&topics::PROBE_CMD, source::id(source::TOOL, 7))
        .unwrap();
    let (tx, rx) = std::sync::mpsc::channel::<()>();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = std::io::stdin().read_line(&mut line);
        let _ = tx.send(());
    });
    println!("READY");
    for id in 5000.. {
        let mut req = ProbeRequest {
            request_id: id,
            value: 30.0,
            action: ProbeAction::Calibrate.into(),
            quantity: Quantity::Temperature.into(),
            point: CalPoint::Single.into(),
            ..ProbeRequest::default()
        };
        req.header.stamp_ns = monotonic_ns();
        cmd.publish(req).unwrap();
        if rx.recv_timeout(Duration::from_millis(20)).is_ok() {
            return;
        }
    }
}

fn spawn_foreign(test: &str, dir: &std::path::Path) -> Child {
    let opts = bus_options(dir, "x");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", test, "--nocapture", "--test-threads=1"])
        .env("PIPEBOT_TEST_ROLE", "foreign")
        .env("PIPEBOT_TEST_BUS_ROOT", opts.root.unwrap())
        .env("PIPEBOT_TEST_BUS_PREFIX", opts.prefix.unwrap())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    loop {
        line.clear();
        assert!(
            out.read_line(&mut line).unwrap() > 0,
            "child ended before READY"
        );
        if line.trim_end().ends_with("READY") {
            break;
        }
    }
    std::thread::spawn(move || std::io::copy(&mut out, &mut std::io::sink()));
    child
}

/// With `[sim.water] absent = ["orp"]` and only the RTD, pH and ORP fitted: the ORP's every
/// reading is a NoProbe fault naming the NACK, never a value, while the others read; no EC or
/// DO reading is published; `List` names the ORP absent. Probe commands of a process that is
/// not the daemon are ignored (no reply, the RTD's calibration unchanged) and counted, while
/// the daemon's own are carried out.
#[test]
fn an_absent_circuit_reads_no_probe_and_foreign_commands_are_ignored() {
    const NAME: &str = "an_absent_circuit_reads_no_probe_and_foreign_commands_are_ignored";
    if std::env::var("PIPEBOT_TEST_ROLE").as_deref() == Ok("foreign") {
        return foreign_commands();
    }
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut config = probes_config();
    config.probes.fitted = ["rtd", "ph", "orp"].map(String::from).to_vec();
    config.sim.water.absent = vec!["orp".into()];
    let mut rig = Rig::start(config, |_, _| {});
    let mut child = spawn_foreign(NAME, rig._dir.path());
    rig.run_until("two complete cycles", Duration::from_secs(60), |r| {
        r.cycles_complete() >= 2
    });
    let orp: Vec<&ProbeReading> = rig
        .readings
        .iter()
        .filter(|r| r.quantity.get() == Some(Quantity::Orp))
        .collect();
    assert!(orp.len() >= 2, "{orp:?}");
    for r in &orp {
        assert_eq!(r.status.get(), Some(ProbeStatus::NoProbe), "{r:?}");
        assert_eq!((r.value, r.flags), (0.0, 0));
        assert!(r.detail.as_str().contains("address NACK"), "{r:?}");
    }
    for cycle in 1..=2 {
        let got: Vec<Quantity> = rig
            .readings
            .iter()
            .filter(|r| r.cycle == cycle)
            .map(|r| r.quantity.get().unwrap())
            .collect();
        assert_eq!(got.len(), 3, "cycle {cycle}: {got:?}");
        for q in [Quantity::Temperature, Quantity::Ph] {
            let r = rig
                .readings
                .iter()
                .find(|r| r.cycle == cycle && r.quantity.get() == Some(q))
                .unwrap();
            assert_eq!(r.status.get(), Some(ProbeStatus::Ok), "{r:?}");
        }
    }
    assert!(
        rig.readings.iter().all(|r| !matches!(
            r.quantity.get(),
            Some(Quantity::Conductivity | Quantity::DissolvedOxygen)
        )),
        "readings of circuits not fitted"
    );
    let r = rig.request(ProbeAction::List, Quantity::Ph, CalPoint::Mid, 0.0);
    let lines: Vec<&str> = r.message.as_str().lines().collect();
    assert_eq!(
        lines,
        [
            "rtd: EZO-RTD 2.16 at 0x66, cal 0",
            "ph: EZO-pH 2.16 at 0x63, cal 0",
            "orp: absent (no ACK at 0x62)",
            "ec: not fitted",
            "do: not fitted",
        ]
    );
    // The foreign calibration requests were never carried out.
    assert!(rig.node.counters().probes.requests_foreign > 0);
    assert!(rig.replies.iter().all(|r| r.request_id < 5000));
    let last_rtd = rig
        .readings
        .iter()
        .rev()
        .find(|r| r.quantity.get() == Some(Quantity::Temperature))
        .unwrap();
    assert_eq!(last_rtd.calibration_points, 0, "a foreign calibration ran");
    // The daemon's own request is.
    let r = rig.request(
        ProbeAction::ClearCalibration,
        Quantity::Temperature,
        CalPoint::Mid,
        0.0,
    );
    assert_eq!((r.accepted, r.calibration_points), (1, 0), "{r:?}");
    drop(child.stdin.take());
    assert!(child.wait().unwrap().success());
    rig.vmcu.stop();
}

/// The transducer's faults and its out-of-spec band, end to end: a node configured for A2 while
/// the transducer is on A1 reads the unconnected pin (0 counts, below the open-wire threshold):
/// every sample a `SensorFault`, value 0, counted; a transducer whose 4.5 V is below the line
/// pressure (a 290 kPa one in a 300 kPa main, 949 counts: 4.63 V) gives values flagged out of
/// spec, never faults.
#[test]
fn pressure_faults_and_out_of_spec_values_are_flagged() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut config = probes_config();
    config.probes.fitted.clear();
    config.probes.pressure_channel = 2;
    let mut vmcu = VmcuConfig::from_config(&config);
    vmcu.pressure.channel = 1;
    let mut rig = Rig::start_with(config, vmcu, |_, _| {});
    rig.run_until("ten pressure samples", Duration::from_secs(60), |r| {
        r.pressure.len() >= 10
    });
    for s in &rig.pressure {
        assert_eq!(s.status.get(), Some(ProbeStatus::SensorFault), "{s:?}");
        assert_eq!((s.pressure_kpa, s.counts), (0.0, 0));
    }
    let c = rig.node.counters().probes;
    assert_eq!(c.pressure_faults, c.pressure_samples);
    assert!(rig.readings.is_empty(), "no circuit fitted");
    rig.vmcu.stop();
    drop(rig);

    let config = probes_config();
    let mut vmcu = VmcuConfig::from_config(&config);
    vmcu.pressure.full_scale_kpa = 290.0;
    let mut rig = Rig::start_with(config, vmcu, |_, _| {});
    rig.run_until("ten pressure samples", Duration::from_secs(60), |r| {
        r.pressure.len() >= 10
    });
    for s in &rig.pressure {
        assert_eq!(s.status.get(), Some(ProbeStatus::Ok), "{s:?}");
        assert_eq!(s.counts, 949);
        assert_eq!(s.flags, pipebot_msgs::PROBE_FLAG_OUT_OF_SPEC, "{s:?}");
        // 1000 kPa · (949/1024 − 0.1) / 0.8
        assert!((s.pressure_kpa - 1033.447).abs() < 0.01, "{s:?}");
    }
    assert_eq!(rig.node.counters().probes.pressure_faults, 0);
    rig.vmcu.stop();
}
