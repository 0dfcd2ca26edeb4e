use super::*;

const MS: u64 = 1_000_000;

fn enc(c: Circuit, cmd: Command) -> String {
    cmd.encode(c).unwrap().as_str().to_owned()
}

#[test]
fn commands_encode_to_the_datasheet_bytes() {
    use Calibration as K;
    let cases: &[(Circuit, Command, &str)] = &[
        (Circuit::Ph, Command::Read, "R"),
        (
            Circuit::Ph,
            Command::ReadCompensated { temp_c: 19.5 },
            "RT,19.50",
        ),
        (
            Circuit::Ec,
            Command::ReadCompensated { temp_c: -2.25 },
            "RT,-2.25",
        ),
        (
            Circuit::Do,
            Command::SetTemperature { temp_c: 20.0 },
            "T,20.00",
        ),
        (Circuit::Ph, Command::QueryTemperature, "T,?"),
        (Circuit::Ec, Command::SetK(0.1), "K,0.10"),
        (
            Circuit::Ph,
            Command::Calibrate(K::PhMid(7.0)),
            "Cal,mid,7.00",
        ),
        (
            Circuit::Ph,
            Command::Calibrate(K::PhLow(4.0)),
            "Cal,low,4.00",
        ),
        (
            Circuit::Ph,
            Command::Calibrate(K::PhHigh(10.0)),
            "Cal,high,10.00",
        ),
        (Circuit::Ec, Command::Calibrate(K::EcDry), "Cal,dry"),
        (
            Circuit::Ec,
            Command::Calibrate(K::EcSingle(1413.0)),
            "Cal,1413",
        ),
        (
            Circuit::Ec,
            Command::Calibrate(K::EcLow(12880.0)),
            "Cal,low,12880",
        ),
        (
            Circuit::Ec,
            Command::Calibrate(K::EcHigh(80000.0)),
            "Cal,high,80000",
        ),
        (Circuit::Do, Command::Calibrate(K::DoAtmospheric), "Cal"),
        (Circuit::Do, Command::Calibrate(K::DoZero), "Cal,0"),
        (Circuit::Orp, Command::Calibrate(K::Orp(225.0)), "Cal,225.0"),
        (
            Circuit::Rtd,
            Command::Calibrate(K::Rtd(100.0)),
            "Cal,100.00",
        ),
        (Circuit::Rtd, Command::Calibrate(K::Clear), "Cal,clear"),
        (Circuit::Orp, Command::Calibrate(K::Query), "Cal,?"),
        (Circuit::Rtd, Command::Info, "i"),
        (Circuit::Do, Command::Status, "Status"),
        (Circuit::Ph, Command::Sleep, "Sleep"),
        (
            Circuit::Ec,
            Command::SetOutput {
                output: Output::Tds,
                on: true,
            },
            "O,TDS,1",
        ),
        (
            Circuit::Do,
            Command::SetOutput {
                output: Output::Saturation,
                on: false,
            },
            "O,%,0",
        ),
    ];
    for &(c, cmd, text) in cases {
        assert_eq!(enc(c, cmd), text, "{c} {cmd:?}");
        assert!(cmd.encode(c).unwrap().as_bytes().len() <= MAX_COMMAND_LEN);
    }
}

#[test]
fn commands_the_circuit_lacks_or_bad_arguments_are_refused() {
    use Calibration as K;
    let refused: &[(Circuit, Command)] = &[
        (Circuit::Orp, Command::ReadCompensated { temp_c: 20.0 }),
        (Circuit::Rtd, Command::SetTemperature { temp_c: 20.0 }),
        (Circuit::Ph, Command::SetK(1.0)),
        (Circuit::Ph, Command::Calibrate(K::EcDry)),
        (Circuit::Ec, Command::Calibrate(K::PhMid(7.0))),
        (Circuit::Orp, Command::Calibrate(K::DoZero)),
        (Circuit::Ph, Command::ReadCompensated { temp_c: f64::NAN }),
        (Circuit::Ph, Command::ReadCompensated { temp_c: 2000.0 }),
        (Circuit::Ph, Command::Calibrate(K::PhMid(15.0))),
        (Circuit::Ec, Command::Calibrate(K::EcSingle(0.0))),
        (Circuit::Ec, Command::SetK(f64::INFINITY)),
        (Circuit::Orp, Command::Calibrate(K::Orp(1500.0))),
        (
            Circuit::Ph,
            Command::SetOutput {
                output: Output::Tds,
                on: true,
            },
        ),
        (
            Circuit::Ec,
            Command::SetOutput {
                output: Output::MilligramPerLitre,
                on: true,
            },
        ),
    ];
    for &(c, cmd) in refused {
        assert!(cmd.encode(c).is_err(), "{c} {cmd:?}");
    }
}

#[test]
fn processing_delays_follow_the_datasheets() {
    use Calibration as K;
    assert_eq!(Command::Read.delay_ms(Circuit::Ph), 900);
    assert_eq!(Command::Read.delay_ms(Circuit::Orp), 900);
    assert_eq!(Command::Read.delay_ms(Circuit::Ec), 600);
    assert_eq!(Command::Read.delay_ms(Circuit::Do), 600);
    assert_eq!(Command::Read.delay_ms(Circuit::Rtd), 600);
    let rt = Command::ReadCompensated { temp_c: 20.0 };
    for c in [Circuit::Ph, Circuit::Ec, Circuit::Do] {
        assert_eq!(rt.delay_ms(c), 900, "{c}");
    }
    assert_eq!(Command::Calibrate(K::PhMid(7.0)).delay_ms(Circuit::Ph), 900);
    assert_eq!(Command::Calibrate(K::EcDry).delay_ms(Circuit::Ec), 600);
    assert_eq!(
        Command::Calibrate(K::DoAtmospheric).delay_ms(Circuit::Do),
        1300
    );
    assert_eq!(Command::Calibrate(K::DoZero).delay_ms(Circuit::Do), 1300);
    assert_eq!(
        Command::Calibrate(K::Orp(225.0)).delay_ms(Circuit::Orp),
        900
    );
    assert_eq!(
        Command::Calibrate(K::Rtd(100.0)).delay_ms(Circuit::Rtd),
        600
    );
    for c in Circuit::ALL {
        assert_eq!(Command::Calibrate(K::Query).delay_ms(c), 300);
        assert_eq!(Command::Calibrate(K::Clear).delay_ms(c), 300);
        assert_eq!(Command::Info.delay_ms(c), 300);
        assert_eq!(Command::Status.delay_ms(c), 300);
    }
    assert_eq!(
        Command::SetTemperature { temp_c: 1.0 }.delay_ms(Circuit::Ph),
        300
    );
}

fn dec(c: Circuit, cmd: Command, bytes: &[u8]) -> Result<Decoded, EzoError> {
    let fields = c.fields(EcOutputs::default(), DoOutputs::default());
    decode(c, &cmd, cmd.encode(c).unwrap(), fields.as_slice(), bytes)
}

fn values(d: Result<Decoded, EzoError>) -> Vec<(Quantity, f64)> {
    match d {
        Ok(Decoded::Reply(Reply::Values(v))) => v.as_slice().to_vec(),
        other => panic!("not values: {other:?}"),
    }
}

#[test]
fn replies_decode() {
    use Calibration as K;
    assert_eq!(
        values(dec(Circuit::Ph, Command::Read, b"\x019.560\0")),
        [(Quantity::Ph, 9.56)]
    );
    assert_eq!(
        values(dec(Circuit::Orp, Command::Read, b"\x01-212.4\0\0\0\0")),
        [(Quantity::Orp, -212.4)]
    );
    assert_eq!(
        values(dec(Circuit::Rtd, Command::Read, b"\x0121.375\0")),
        [(Quantity::Temperature, 21.375)]
    );
    assert_eq!(
        dec(Circuit::Ph, Command::Calibrate(K::Query), b"\x01?Cal,2\0"),
        Ok(Decoded::Reply(Reply::Calibration(2)))
    );
    assert_eq!(
        dec(Circuit::Ec, Command::Calibrate(K::Query), b"\x01?CAL,1\0"),
        Ok(Decoded::Reply(Reply::Calibration(1)))
    );
    assert_eq!(
        dec(Circuit::Ph, Command::QueryTemperature, b"\x01?T,19.5\0"),
        Ok(Decoded::Reply(Reply::Temperature(19.5)))
    );
    assert_eq!(
        dec(Circuit::Ph, Command::Info, b"\x01?I,pH,2.10\0"),
        Ok(Decoded::Reply(Reply::Info(Firmware {
            major: 2,
            minor: 10
        })))
    );
    assert_eq!(
        dec(Circuit::Do, Command::Info, b"\x01?I,D.O.,1.98\0"),
        Ok(Decoded::Reply(Reply::Info(Firmware {
            major: 1,
            minor: 98
        })))
    );
    assert_eq!(
        dec(Circuit::Ph, Command::Status, b"\x01?Status,P,5.038\0"),
        Ok(Decoded::Reply(Reply::Status {
            restart: RestartReason::PowerOff,
            supply_v: 5.038
        }))
    );
    assert_eq!(
        dec(Circuit::Ph, Command::Calibrate(K::PhMid(7.0)), b"\x01\0"),
        Ok(Decoded::Reply(Reply::Done))
    );
    assert_eq!(
        dec(Circuit::Ph, Command::Read, b"\xfe"),
        Ok(Decoded::Pending)
    );
    assert!(matches!(
        dec(Circuit::Ph, Command::Read, b"\xff"),
        Err(EzoError::NoData { .. })
    ));
    assert!(matches!(
        dec(Circuit::Ph, Command::Read, b"\x02\0"),
        Err(EzoError::Syntax { .. })
    ));
}

#[test]
fn ec_and_do_readings_have_exactly_the_enabled_fields() {
    let all = EcOutputs {
        conductivity: true,
        tds: true,
        salinity: true,
        specific_gravity: true,
    };
    let fields = Circuit::Ec.fields(all, DoOutputs::default());
    let cmd = Command::Read;
    let sent = cmd.encode(Circuit::Ec).unwrap();
    let d = decode(
        Circuit::Ec,
        &cmd,
        sent,
        fields.as_slice(),
        b"\x0112880,6955,7.38,1.005\0",
    );
    assert_eq!(
        values(d),
        [
            (Quantity::Conductivity, 12880.0),
            (Quantity::Tds, 6955.0),
            (Quantity::Salinity, 7.38),
            (Quantity::SpecificGravity, 1.005)
        ]
    );
    // Four fields where one is enabled, and one where four are: garbage, not a guess.
    assert!(matches!(
        dec(Circuit::Ec, cmd, b"\x0112880,6955,7.38,1.005\0"),
        Err(EzoError::Garbage {
            reason: "more fields than enabled",
            ..
        })
    ));
    let d = decode(Circuit::Ec, &cmd, sent, fields.as_slice(), b"\x0112880\0");
    assert!(matches!(
        d,
        Err(EzoError::Garbage {
            reason: "fewer fields than enabled",
            ..
        })
    ));

    let both = DoOutputs {
        mg_l: true,
        saturation: true,
    };
    let fields = Circuit::Do.fields(EcOutputs::default(), both);
    let sent = cmd.encode(Circuit::Do).unwrap();
    let d = decode(
        Circuit::Do,
        &cmd,
        sent,
        fields.as_slice(),
        b"\x018.42,92.3\0",
    );
    assert_eq!(
        values(d),
        [
            (Quantity::DissolvedOxygen, 8.42),
            (Quantity::OxygenSaturation, 92.3)
        ]
    );
}

#[test]
fn garbage_and_out_of_range_are_errors_naming_circuit_command_and_bytes() {
    let e = dec(Circuit::Ph, Command::Read, b"\x017.a1\0").unwrap_err();
    let text = e.to_string();
    assert!(
        text.contains("pH") && text.contains("\"R\"") && text.contains("37 2e 61"),
        "{text}"
    );

    let e = dec(Circuit::Ph, Command::Read, b"\x0114.500\0").unwrap_err();
    assert!(
        matches!(
            e,
            EzoError::OutOfRange {
                quantity: Quantity::Ph,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("14.5"), "{e}");

    let e = dec(Circuit::Rtd, Command::Read, b"\x01-1023.000\0").unwrap_err();
    assert!(matches!(e, EzoError::NoProbe { .. }), "{e}");

    let bad: &[&[u8]] = &[
        b"",               // nothing read
        b"\x03",           // unknown code
        b"\x017.00",       // no NUL
        b"\x01\0",         // empty reading
        b"\x01 7.00\0",    // space
        b"\x017.00\r\0",   // control character
        b"\x01\xb07.00\0", // non-ASCII
        b"\x01nan\0",
        b"\x01-0.5\0", // negative pH
    ];
    for &b in bad {
        assert!(dec(Circuit::Ph, Command::Read, b).is_err(), "{b:?}");
    }
    use Calibration as K;
    for (cmd, b) in [
        (Command::Calibrate(K::Query), &b"\x01?Cal,4\0"[..]), // pH has 3 points
        (Command::Calibrate(K::Query), b"\x01?Cal,\0"),
        (Command::Calibrate(K::Query), b"\x01?Cal,12\0"),
        (Command::Info, b"\x01?I,EC,2.10\0"), // another device at pH's address
        (Command::Info, b"\x01?I,pH\0"),
        (Command::Status, b"\x01?Status,X,5.0\0"),
        (Command::Status, b"\x01?Status,P,9.1\0"),
        (Command::Calibrate(K::PhMid(7.0)), b"\x01OK\0"),
        (Command::QueryTemperature, b"\x01?T,abc\0"),
    ] {
        assert!(dec(Circuit::Ph, cmd, b).is_err(), "{cmd:?} {b:?}");
    }
}

/// splitmix64, for the fuzz tests (no dependency).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

#[test]
fn random_reply_bytes_never_panic_and_never_give_an_out_of_range_value() {
    use Calibration as K;
    let mut rng = Rng(7);
    let commands = [
        Command::Read,
        Command::Calibrate(K::Query),
        Command::QueryTemperature,
        Command::Info,
        Command::Status,
        Command::Calibrate(K::Clear),
    ];
    let alphabet = b"0123456789.,-?CalTISP\x00\x01\x02\xfe\xff";
    let mut seen_values = 0;
    for i in 0..200_000 {
        let len = (rng.next() % 34) as usize;
        let mut bytes: Vec<u8> = (0..len)
            .map(|_| {
                let r = rng.next();
                if i % 2 == 0 {
                    alphabet[(r % alphabet.len() as u64) as usize]
                } else {
                    r as u8
                }
            })
            .collect();
        if i % 4 == 0 && !bytes.is_empty() {
            bytes[0] = 1;
        }
        let c = Circuit::ALL[(rng.next() % 5) as usize];
        let cmd = commands[(rng.next() % commands.len() as u64) as usize];
        let Ok(sent) = cmd.encode(c) else { continue };
        let all = EcOutputs {
            conductivity: true,
            tds: true,
            salinity: false,
            specific_gravity: true,
        };
        let fields = c.fields(all, DoOutputs::default());
        if let Ok(Decoded::Reply(Reply::Values(v))) =
            decode(c, &cmd, sent, fields.as_slice(), &bytes)
        {
            seen_values += 1;
            for &(q, v) in v.as_slice() {
                let (lo, hi) = q.range();
                assert!(
                    v.is_finite() && (lo..=hi).contains(&v),
                    "{q} {v} from {bytes:?}"
                );
            }
        }
    }
    assert!(seen_values > 0, "the fuzzer never produced a valid reading");
}

// ---- driver ----

fn only(c: Circuit) -> EzoBusConfig {
    let mut cfg = EzoBusConfig::default();
    for p in Circuit::ALL {
        cfg.probes[p.index()].enabled = p == c;
    }
    cfg
}

fn write_of(t: Option<I2cTransaction>) -> (u8, String) {
    match t {
        Some(I2cTransaction::Write { addr, bytes }) => (addr, bytes.as_str().to_owned()),
        other => panic!("expected a write, got {other:?}"),
    }
}

fn events(bus: &mut EzoBus) -> Vec<EzoEvent> {
    std::iter::from_fn(|| bus.pop_event()).collect()
}

#[test]
fn a_read_waits_the_processing_delay_then_reads_and_retries_on_254() {
    let mut bus = EzoBus::new(only(Circuit::Ph)).unwrap();
    bus.submit(Circuit::Ph, Command::Read).unwrap();
    assert_eq!(write_of(bus.poll(0)), (0x63, "R".into()));
    assert_eq!(bus.poll(MS), None, "nothing while the write is outstanding");
    bus.on_reply(2 * MS, I2cResult::Written);
    assert_eq!(bus.poll(901 * MS), None, "900 ms after the write report");
    assert_eq!(
        bus.poll(902 * MS),
        Some(I2cTransaction::Read {
            addr: 0x63,
            len: 32
        })
    );
    bus.on_reply(903 * MS, I2cResult::Read(b"\xfe"));
    assert_eq!(bus.stats().pending_retries, 1);
    assert_eq!(bus.poll(1002 * MS), None);
    assert!(matches!(
        bus.poll(1003 * MS),
        Some(I2cTransaction::Read { .. })
    ));
    bus.on_reply(1004 * MS, I2cResult::Read(b"\x017.012\0\0\0"));
    let ev = events(&mut bus);
    let [EzoEvent::Reading(r)] = ev.as_slice() else {
        panic!("{ev:?}")
    };
    assert_eq!(
        (r.circuit, r.quantity, r.value, r.unit),
        (Circuit::Ph, Quantity::Ph, 7.012, Unit::Ph)
    );
    assert_eq!(r.stamp_ns, 902 * MS);
    assert!(!r.flags.temperature_compensated);
    assert_eq!(r.flags.calibration, CalibrationState::Unknown);
    assert_eq!(
        (bus.stats().sent, bus.stats().ok, bus.stats().readings),
        (1, 1, 1)
    );
    assert!(bus.is_idle());
}

#[test]
fn endless_254_and_silence_end_in_errors_not_values() {
    let mut bus = EzoBus::new(only(Circuit::Ph)).unwrap();
    bus.submit(Circuit::Ph, Command::Read).unwrap();
    let mut now = 0;
    bus.poll(now);
    bus.on_reply(now, I2cResult::Written);
    let mut reads = 0;
    while !bus.is_idle() {
        now += 10 * MS;
        if let Some(I2cTransaction::Read { .. }) = bus.poll(now) {
            reads += 1;
            bus.on_reply(now, I2cResult::Read(b"\xfe"));
        }
        assert!(now < 10_000 * MS);
    }
    assert_eq!(reads, 10);
    let ev = events(&mut bus);
    assert!(
        matches!(
            ev[..],
            [EzoEvent::Failed(EzoError::StillProcessing {
                reads: 10,
                ..
            })]
        ),
        "{ev:?}"
    );

    // The MCU never reports: three writes, then a timeout error.
    bus.submit(Circuit::Ph, Command::Info).unwrap();
    let mut writes = 0;
    while !bus.is_idle() {
        now += 50 * MS;
        if let Some(t) = bus.poll(now) {
            assert!(matches!(t, I2cTransaction::Write { .. }));
            writes += 1;
        }
    }
    assert_eq!(writes, 3);
    let ev = events(&mut bus);
    assert!(
        matches!(
            ev[..],
            [EzoEvent::Failed(EzoError::Timeout {
                stage: Stage::Write,
                attempts: 3,
                ..
            })]
        ),
        "{ev:?}"
    );
    assert_eq!(bus.stats().timeouts, 3);
    // A late report after that is stale, not a crash.
    bus.on_reply(now, I2cResult::Read(b"\x017.0\0"));
    assert_eq!(bus.stats().stale_replies, 1);
    assert!(events(&mut bus).is_empty());
}

#[test]
fn bus_failures_and_refusals() {
    let mut bus = EzoBus::new(only(Circuit::Ph)).unwrap();
    assert_eq!(
        bus.submit(Circuit::Ec, Command::Read),
        Err(QueueError::Disabled(Circuit::Ec))
    );
    assert!(matches!(
        bus.submit(Circuit::Ph, Command::SetK(1.0)),
        Err(QueueError::Encode(_))
    ));
    bus.submit(Circuit::Ph, Command::Read).unwrap();
    bus.poll(0);
    bus.on_reply(0, I2cResult::Failed(I2cFailure::AddressNack));
    let ev = events(&mut bus);
    let [EzoEvent::Failed(e)] = ev.as_slice() else {
        panic!("{ev:?}")
    };
    assert!(e.to_string().contains("address not acknowledged"), "{e}");
    assert_eq!(bus.stats().bus_errors, 1);
    for _ in 0..QUEUE_CAPACITY {
        bus.submit(Circuit::Ph, Command::Read).unwrap();
    }
    assert_eq!(
        bus.submit(Circuit::Ph, Command::Read),
        Err(QueueError::Full)
    );
}

#[test]
fn sleep_is_written_and_never_read() {
    let mut bus = EzoBus::new(only(Circuit::Do)).unwrap();
    bus.submit(Circuit::Do, Command::Sleep).unwrap();
    assert_eq!(write_of(bus.poll(0)), (0x61, "Sleep".into()));
    bus.on_reply(0, I2cResult::Written);
    assert!(bus.is_idle());
    assert_eq!(bus.poll(10_000 * MS), None);
    let ev = events(&mut bus);
    assert!(
        matches!(
            ev[..],
            [EzoEvent::Reply {
                reply: Reply::Done,
                ..
            }]
        ),
        "{ev:?}"
    );
}

#[test]
fn a_calibration_is_followed_by_a_query_whose_answer_flags_later_readings() {
    let mut bus = EzoBus::new(only(Circuit::Ph)).unwrap();
    bus.submit(Circuit::Ph, Command::Calibrate(Calibration::PhMid(7.0)))
        .unwrap();
    let mut now = 0;
    let mut script: Vec<&[u8]> = vec![b"\x01\0", b"\x01?Cal,1\0"];
    script.reverse();
    let mut written = vec![];
    while !bus.is_idle() {
        now += MS;
        match bus.poll(now) {
            Some(I2cTransaction::Write { bytes, .. }) => {
                written.push(bytes.as_str().to_owned());
                bus.on_reply(now, I2cResult::Written);
            }
            Some(I2cTransaction::Read { .. }) => {
                bus.on_reply(now, I2cResult::Read(script.pop().unwrap()))
            }
            None => {}
        }
    }
    assert_eq!(written, ["Cal,mid,7.00", "Cal,?"]);
    assert_eq!(bus.calibration(Circuit::Ph), CalibrationState::Points(1));
}

/// A scripted circuit for the cycle test: answers every read with `reply(command)`.
fn run(
    bus: &mut EzoBus,
    reply: impl Fn(u8, &str) -> Vec<u8>,
) -> (Vec<(u8, String)>, Vec<EzoEvent>) {
    let mut now = 0;
    let mut last: std::collections::HashMap<u8, String> = Default::default();
    let mut log = vec![];
    let mut ev = vec![];
    while !bus.is_idle() {
        now += MS;
        match bus.poll(now) {
            Some(I2cTransaction::Write { addr, bytes }) => {
                log.push((addr, bytes.as_str().to_owned()));
                last.insert(addr, bytes.as_str().to_owned());
                bus.on_reply(now, I2cResult::Written);
            }
            Some(I2cTransaction::Read { addr, .. }) => {
                let r = reply(addr, &last[&addr]);
                bus.on_reply(now, I2cResult::Read(&r));
            }
            None => {}
        }
        ev.extend(std::iter::from_fn(|| bus.pop_event()));
        assert!(now < 60_000 * MS, "cycle never ended");
    }
    (log, ev)
}

#[test]
fn a_cycle_reads_rtd_first_and_compensates_ph_ec_do_but_not_orp() {
    let mut bus = EzoBus::new(EzoBusConfig::default()).unwrap();
    bus.start_cycle().unwrap();
    assert_eq!(bus.start_cycle(), Err(QueueError::CycleRunning));
    let (log, ev) = run(&mut bus, |addr, _| match addr {
        0x66 => b"\x0112.500\0".to_vec(),
        0x63 => b"\x017.210\0".to_vec(),
        0x62 => b"\x01310.2\0".to_vec(),
        0x64 => b"\x01412.0\0".to_vec(),
        _ => b"\x019.80\0".to_vec(),
    });
    assert_eq!(log[0], (0x66, "R".into()), "RTD first");
    let mut rest: Vec<_> = log[1..].to_vec();
    rest.sort();
    assert_eq!(
        rest,
        [
            (0x61, "RT,12.50".into()),
            (0x62, "R".into()),
            (0x63, "RT,12.50".into()),
            (0x64, "RT,12.50".into()),
        ]
    );
    let readings: Vec<_> = ev
        .iter()
        .filter_map(|e| match e {
            EzoEvent::Reading(r) => Some(*r),
            _ => None,
        })
        .collect();
    assert_eq!(readings.len(), 5);
    for r in &readings {
        let compensated = matches!(r.circuit, Circuit::Ph | Circuit::Ec | Circuit::Do);
        assert_eq!(r.flags.temperature_compensated, compensated, "{r:?}");
        assert_eq!(r.flags.compensation_temp_c, compensated.then_some(12.5));
    }
    assert!(
        matches!(ev.last(), Some(EzoEvent::CycleDone { compensation_temp_c: Some(t) }) if *t == 12.5)
    );
}

#[test]
fn a_cycle_without_a_valid_temperature_reads_uncompensated_and_says_so() {
    for rtd_reply in [&b"\x01-1023.000\0"[..], b"\x01abc\0", b"\x0199.000\0"] {
        let mut bus = EzoBus::new(EzoBusConfig::default()).unwrap();
        bus.start_cycle().unwrap();
        let (log, ev) = run(&mut bus, |addr, _| match addr {
            0x66 => rtd_reply.to_vec(),
            0x62 => b"\x01310.2\0".to_vec(),
            _ => b"\x017.00\0".to_vec(),
        });
        assert!(log[1..].iter().all(|(_, c)| c == "R"), "{log:?}");
        let readings: Vec<_> = ev
            .iter()
            .filter_map(|e| match e {
                EzoEvent::Reading(r) if r.circuit != Circuit::Rtd => Some(*r),
                _ => None,
            })
            .collect();
        assert_eq!(readings.len(), 4);
        assert!(readings.iter().all(|r| !r.flags.temperature_compensated));
        assert_eq!(bus.stats().uncompensated, 3);
        assert!(matches!(
            ev.last(),
            Some(EzoEvent::CycleDone {
                compensation_temp_c: None
            })
        ));
    }
}

#[test]
fn config_is_validated() {
    let mut cfg = EzoBusConfig::default();
    cfg.probes[Circuit::Ec.index()].address = 0x63;
    assert!(matches!(
        cfg.validate(),
        Err(ConfigError::SharedAddress(..))
    ));
    let cfg = EzoBusConfig {
        read_len: 1,
        ..EzoBusConfig::default()
    };
    assert!(cfg.validate().is_err());
    let mut cfg = EzoBusConfig::default();
    cfg.ec_outputs.conductivity = false;
    assert_eq!(cfg.validate(), Err(ConfigError::NoOutputs(Circuit::Ec)));
    let cfg = EzoBusConfig {
        max_attempts: 0,
        ..EzoBusConfig::default()
    };
    assert!(cfg.validate().is_err());
    assert!(EzoBusConfig::default().validate().is_ok());
}

#[test]
fn random_mcu_reports_never_panic_and_never_give_an_out_of_range_value() {
    // The whole driver, not only the decoder: random commands, random outcomes (writes,
    // failures, reads of random or nearly valid bytes, silence), random time steps.
    let mut rng = Rng(99);
    let mut bus = EzoBus::new(EzoBusConfig::default()).unwrap();
    let templates: [&[u8]; 6] = [
        b"\x017.012\0",
        b"\x01-1023.000\0",
        b"\xfe",
        b"\xff",
        b"\x02\0",
        b"\x01?Cal,1\0",
    ];
    let mut now = 0u64;
    let mut values = 0;
    for i in 0..300_000u64 {
        now += rng.next() % (400 * MS);
        if rng.next().is_multiple_of(50) {
            let c = Circuit::ALL[(rng.next() % 5) as usize];
            let cmd = [
                Command::Read,
                Command::Info,
                Command::Calibrate(Calibration::Query),
                Command::ReadCompensated { temp_c: 20.0 },
                Command::Sleep,
            ][(rng.next() % 5) as usize];
            let _ = bus.submit(c, cmd);
        }
        if i % 997 == 0 {
            let _ = bus.start_cycle();
        }
        let t = bus.poll(now);
        let mut bytes: Vec<u8> = if rng.next().is_multiple_of(2) {
            templates[(rng.next() % templates.len() as u64) as usize].to_vec()
        } else {
            (0..rng.next() % 34).map(|_| rng.next() as u8).collect()
        };
        if rng.next().is_multiple_of(7) && !bytes.is_empty() {
            let k = (rng.next() as usize) % bytes.len();
            bytes[k] = rng.next() as u8;
        }
        match (t, rng.next() % 10) {
            (_, 0) => {} // silence
            (_, 1) => bus.on_reply(now, I2cResult::Failed(I2cFailure::Bus)),
            (Some(I2cTransaction::Write { .. }), _) => bus.on_reply(now, I2cResult::Written),
            (_, _) => bus.on_reply(now, I2cResult::Read(&bytes)),
        }
        while let Some(e) = bus.pop_event() {
            if let EzoEvent::Reading(r) = e {
                values += 1;
                let (lo, hi) = r.quantity.range();
                assert!(r.value.is_finite() && (lo..=hi).contains(&r.value), "{r:?}");
                assert_eq!(r.unit, r.quantity.unit());
            }
        }
    }
    let st = bus.stats();
    assert!(
        values > 0 && st.garbage > 0 && st.timeouts > 0 && st.stale_replies > 0,
        "{st:?}"
    );
}

#[test]
fn link_down_fails_everything_in_progress_and_the_bus_starts_over() {
    let mut bus = EzoBus::new(EzoBusConfig::default()).unwrap();
    bus.start_cycle().unwrap();
    bus.submit(Circuit::Ph, Command::Info).unwrap();
    assert!(matches!(
        bus.poll(0),
        Some(I2cTransaction::Write { addr: 0x66, .. })
    ));
    bus.on_link_down();
    let ev = events(&mut bus);
    assert_eq!(ev.len(), 2, "{ev:?}");
    assert!(
        ev.iter()
            .all(|e| matches!(e, EzoEvent::Failed(EzoError::LinkDown { .. })))
    );
    assert!(bus.is_idle() && !bus.cycle_running());
    // A late report is stale; a new cycle starts cleanly.
    bus.on_reply(MS, I2cResult::Written);
    assert_eq!(bus.stats().stale_replies, 1);
    bus.start_cycle().unwrap();
    assert!(matches!(
        bus.poll(2 * MS),
        Some(I2cTransaction::Write { addr: 0x66, .. })
    ));
}
