//! `pipebot report`: recordings made by the real recorder (`pipebot_recorder` on an isolated
//! bus, as the daemon records) from a constructed mission — its statuses, measurements at
//! three stops with a plume of high conductivity at the tee, attitude, pose, wheel and
//! pressure traces, probe faults, a watchdog alarm — are reported; the page is opened in
//! headless Chromium and what a person sees is checked in the rendered DOM, with no script
//! error in its console; the CSV and GeoJSON are read back with standard readers; bad input
//! ends with one line naming the file and exit code 2.
//!
//! Chromium (`/usr/bin/chromium`, Debian's `chromium` package): `$PIPEBOT_CHROMIUM` names the
//! browser, and when it is set (CI sets it and installs the package) a browser that does not
//! run fails the tests. Without it and without a `chromium` on the PATH the tests say SKIPPED
//! for the browser and check the page's source instead (a fresh machine runs the suite).
//!
//! Set `PIPEBOT_REPORT_KEEP=DIR` to keep the reports in DIR/single and DIR/compare (the
//! screenshot in docs/report.png is made from the single one).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pipebot::report::{ReportOptions, write_report};
use pipebot_msgs::*;
use pipebot_recorder::{RecordOptions, Recorder};
use pipebot_system_tests::TestBus;

const BIN: &str = env!("CARGO_BIN_EXE_pipebot");

/// The route the missions run: 10 m, a 90° bend left, 8 m, a tee into the branch on the
/// right, 6 m to B; measurements at both configurations and at B; plan coordinates (a
/// local grid in metres) at A and at every segment end.
const ROUTE: &str = r#"
version = 1
name = "Elm Street main"
diameter_in = 14
crs = "EPSG:27700"
start_x = 1000.0
start_y = 2000.0

[[segment]]
kind = "straight"
length_m = 10.0
end_x = 1010.0
end_y = 2000.0

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "left"
measure = "water-quality"
dwell_s = 90
end_x = 1010.5334
end_y = 2000.5334

[[segment]]
kind = "straight"
length_m = 8.0
end_x = 1010.5334
end_y = 2008.5334

[[segment]]
kind = "tee"
exit = "branch-right"
measure = "water-quality"
dwell_s = 90
end_x = 1010.8128
end_y = 2008.8128

[[segment]]
kind = "straight"
length_m = 6.0
end_x = 1016.8128
end_y = 2008.8128

[end]
measure = "water-quality"
dwell_s = 90
"#;

/// The plume's conductivity at the tee, µS/cm (the base water is about 420).
const PLUME_EC: f64 = 1850.0;

/// The mission's recording start (the recorder's `started_utc`).
const STARTED_UTC: &str = "2026-11-03T09:15:00Z";

/// Stamp of the recording's first sample, host monotonic ns.
const T0: u64 = 5_000_000_000_000;

fn ns(t_s: f64) -> u64 {
    T0 + (t_s * 1e9) as u64
}

/// How a constructed mission varies between recordings.
#[derive(Clone, Copy)]
struct Variant {
    /// EC at the tee, µS/cm.
    plume_ec: f64,
    /// Whether the watchdog raises its stall alarm.
    alarm: bool,
    /// Whether measurements are published at all.
    measurements: bool,
    /// Whether mission statuses are published.
    mission: bool,
    /// The recorder's `started_utc`.
    started_utc: &'static str,
}

const A: Variant = Variant {
    plume_ec: PLUME_EC,
    alarm: true,
    measurements: true,
    mission: true,
    started_utc: STARTED_UTC,
};

/// Publishes a constructed mission on `bus` while the real recorder records it into
/// `path`; returns the measurements published.
fn record_mission(bus: &TestBus, path: &Path, v: Variant) -> Vec<Measurement> {
    let node = bus.open("report-test");
    let mut opts = RecordOptions::new(path);
    opts.metadata
        .insert("started_utc".into(), v.started_utc.into());
    opts.metadata.insert("robot".into(), "elm-1".into());
    opts.metadata.insert(
        "config".into(),
        "[route]\nmap = \"/etc/pipebot/routes/elm-street.toml\"\n".into(),
    );
    opts.flush_interval = Duration::from_millis(50);
    opts.sync = false;
    let mut rec = Recorder::start(&node, &[], opts).expect("recorder starts");
    let mut att = node
        .publisher(&topics::ATTITUDE, source::id(source::SIM, 0))
        .unwrap();
    let mut pose = node
        .publisher(&topics::POSE, source::id(source::SIM, 0))
        .unwrap();
    let mut wheels = node
        .publisher(&topics::WHEELS, source::id(source::SIM, 0))
        .unwrap();
    let mut pressure = node
        .publisher(&topics::PRESSURE, source::id(source::SIM, 0))
        .unwrap();
    let mut status = node
        .publisher(&topics::MISSION_STATUS, source::id(source::SIM, 0))
        .unwrap();
    let mut safety = node
        .publisher(&topics::SAFETY, source::id(source::SIM, 0))
        .unwrap();
    let mut heart = node
        .publisher(&topics::HEARTBEAT, source::id(source::SIM, 0))
        .unwrap();
    let mut reading = node
        .publisher(&topics::PROBE_READING, source::id(source::SIM, 0))
        .unwrap();
    let mut meas = node
        .publisher(&topics::MEASUREMENT, source::id(source::SIM, 0))
        .unwrap();
    let mut published = Vec::new();

    let route = pipebot_route::RouteMap::from_toml_str(ROUTE, "route").unwrap();
    let stops: Vec<(u32, &str, f64)> = route
        .configurations()
        .map(|c| {
            (
                c.index as u32,
                if c.index == 0 { "E1" } else { "T1" },
                c.stop_at_m(),
            )
        })
        .chain([(2, "", route.end_stop_at_m())])
        .collect();
    let speed = 0.2;
    let dwell = 90.0;
    // The timeline: travel at 0.2 m/s between the stops, dwell 90 s at each.
    let mut plan: Vec<(f64, f64, f64)> = Vec::new(); // (t_start, t_end, arc at start) of travel legs
    let mut t = 5.0;
    let mut s = 0.0;
    let mut dwells = Vec::new();
    for &(_, _, at) in &stops {
        let leg = (at - s) / speed;
        plan.push((t, t + leg, s));
        t += leg;
        s = at;
        dwells.push((t, t + dwell, at));
        t += dwell;
    }
    let end_t = t;
    let arc_at = |t: f64| -> (f64, f64) {
        for &(a, b, s0) in &plan {
            if t < a {
                return (s0, 0.0);
            }
            if t <= b {
                return (s0 + (t - a) * speed, speed);
            }
        }
        for &(a, b, at) in &dwells {
            if t >= a && t <= b {
                return (at, 0.0);
            }
        }
        (s, 0.0)
    };
    let state_at = |t: f64| -> MissionState {
        if t < 5.0 {
            MissionState::Starting
        } else if t >= end_t - 0.5 {
            MissionState::Completed
        } else if dwells.iter().any(|&(a, b, _)| t >= a && t < b) {
            MissionState::Dwelling
        } else {
            MissionState::Travelling
        }
    };
    let base = |q: Quantity| match q {
        Quantity::Ph => 7.62,
        Quantity::Orp => 412.0,
        Quantity::Conductivity => 420.0,
        Quantity::DissolvedOxygen => 8.1,
        Quantity::Temperature => 12.4,
        Quantity::Pressure => 352.0,
    };
    let steps = (end_t / 0.1) as u64 + 2;
    for i in 0..steps {
        let t = i as f64 * 0.1;
        let (arc, sp) = arc_at(t);
        let mut a = Attitude::default();
        a.header.stamp_ns = ns(t);
        a.phi_rad = 0.02 * (t / 7.0).sin();
        a.psi_rad = -0.01 + 0.015 * (t / 11.0).cos();
        a.valid = 1;
        att.publish(a).unwrap();
        let mut p = PoseEstimate::default();
        p.header.stamp_ns = ns(t);
        p.arc_length_m = arc;
        p.std_m = 0.05;
        p.speed_m_s = sp;
        pose.publish(p).unwrap();
        let mut w = WheelState::default();
        w.header.stamp_ns = ns(t);
        w.battery_v = 12.6 - (t / end_t) as f32 * 0.4;
        let moving = sp > 0.0;
        w.applied_v = [if moving { 6.0 } else { 0.5 }; 3];
        w.current_a = [if moving { 0.8 } else { 0.2 }; 3];
        w.current_measured = 1;
        wheels.publish(w).unwrap();
        if i % 5 == 0 {
            let mut ps = PressureSample::default();
            ps.header.stamp_ns = ns(t);
            ps.pressure_kpa = 352.0 - 15.0 * (-(t - 300.0).powi(2) / 200.0).exp();
            ps.status = ProbeStatus::Ok.into();
            ps.counts = 512;
            pressure.publish(ps).unwrap();
            if v.mission {
                let mut m = MissionStatus::default();
                m.header.stamp_ns = ns(t);
                m.mission_id = 1;
                m.arc_length_m = arc;
                m.route_length_m = route.end_stop_at_m();
                m.elapsed_s = t;
                m.config_count = 2;
                m.stops_done = dwells.iter().filter(|d| d.1 <= t).count() as u32;
                m.state = state_at(t).into();
                if state_at(t) == MissionState::Completed {
                    m.detail = FixedStr::new("reached B");
                }
                status.publish(m).unwrap();
            }
            // The watchdog: a stall alarm during the second leg, recovered 20 s later.
            let mut sf = SafetyState::default();
            sf.header.stamp_ns = ns(t);
            let (first_leg_end, second_leg_end) = (plan[1].0, plan[1].1);
            let alarm_at = (first_leg_end + second_leg_end) / 2.0;
            if v.alarm && t >= alarm_at && t < alarm_at + 20.0 {
                sf.mode = SafetyMode::SafeStop.into();
                sf.reason = SafetyReason::Stall as u16;
                sf.alarm = 1;
                sf.position_m = arc as f32;
                sf.detail = FixedStr::new("stall: wheel 2 not turning at 1.2 A");
            } else if v.alarm && t >= alarm_at + 20.0 {
                sf.mode = SafetyMode::Normal.into();
                sf.reason = SafetyReason::Recovered as u16;
                sf.armed = 1;
            } else {
                sf.mode = SafetyMode::Normal.into();
                sf.reason = SafetyReason::Nominal as u16;
                sf.armed = 1;
            }
            safety.publish(sf).unwrap();
        }
        if i % 10 == 0 {
            for name in ["navigation", "watchdog", "measurement"] {
                let mut h = Heartbeat::default();
                h.header.stamp_ns = ns(t);
                h.component = FixedStr::new(name);
                h.tick = i;
                h.state = if name == "measurement" && t > 200.0 && t < 230.0 {
                    ComponentState::Degraded
                } else {
                    ComponentState::Running
                }
                .into();
                heart.publish(h).unwrap();
            }
        }
        // A reading cycle every 5 s; the ORP circuit times out twice.
        if i % 50 == 0 {
            for q in [
                Quantity::Ph,
                Quantity::Orp,
                Quantity::Conductivity,
                Quantity::DissolvedOxygen,
                Quantity::Temperature,
            ] {
                let mut r = ProbeReading::default();
                r.header.stamp_ns = ns(t) + 1_000_000 * q as u64;
                r.quantity = q.into();
                r.cycle = (i / 50) as u32;
                r.calibration_points = match q {
                    Quantity::Ph => 3,
                    Quantity::Conductivity => 2,
                    Quantity::DissolvedOxygen => 0,
                    _ => 1,
                };
                if q == Quantity::Orp && (i / 50 == 7 || i / 50 == 23) {
                    r.status = ProbeStatus::Timeout.into();
                    r.detail = FixedStr::new("orp @0x62: no reply to R in 900 ms");
                } else {
                    r.status = ProbeStatus::Ok.into();
                    r.value = base(q);
                    r.flags = PROBE_FLAG_TEMP_COMPENSATED;
                }
                reading.publish(r).unwrap();
            }
        }
        // The measurements at the end of each dwell.
        for (k, &(a, b, at)) in dwells.iter().enumerate() {
            if !(v.measurements && t < b && t + 0.1 >= b) {
                continue;
            }
            for q in [
                Quantity::Ph,
                Quantity::Orp,
                Quantity::Conductivity,
                Quantity::DissolvedOxygen,
                Quantity::Temperature,
                Quantity::Pressure,
            ] {
                let mut m = Measurement::default();
                m.header.stamp_ns = ns(t);
                m.started_ns = ns(a);
                m.mission_id = 1;
                m.config_index = stops[k].0;
                m.config_name = FixedStr::new(stops[k].1);
                m.arc_length_m = at;
                m.std_m = 0.04 + 0.01 * k as f64;
                m.quantity = q.into();
                m.value = if q == Quantity::Conductivity && k == 1 {
                    v.plume_ec
                } else {
                    base(q) + 0.01 * k as f64
                };
                m.settling_s = 35.0 + 5.0 * k as f32;
                m.samples = 20;
                m.flags = MEAS_FLAG_SETTLED | MEAS_FLAG_TEMP_COMPENSATED;
                m.calibration_age_days = 12;
                if q == Quantity::DissolvedOxygen {
                    m.flags |= MEAS_FLAG_NOT_CALIBRATED;
                    m.calibration_age_days = u16::MAX;
                }
                if q == Quantity::Orp && k == 2 {
                    m.flags = MEAS_FLAG_TIMED_OUT | MEAS_FLAG_FAULTS_SEEN;
                    m.settling_s = 90.0;
                }
                if q == Quantity::Pressure {
                    m.flags = MEAS_FLAG_SETTLED;
                    m.calibration_age_days = u16::MAX;
                }
                meas.publish(m).unwrap();
                published.push(m);
            }
        }
        rec.poll().unwrap();
    }
    rec.poll().unwrap();
    let report = rec.finish();
    assert!(report.error.is_none(), "{:?}", report.error);
    assert_eq!(report.dropped(), 0, "{}", report.table());
    published
}

fn options(files: &[PathBuf], dir: &Path) -> ReportOptions {
    ReportOptions {
        recordings: files.to_vec(),
        output: dir.join("report.html"),
        route: Some(dir.join("elm-street.toml")),
        csv: Some(dir.join("measurements.csv")),
        geojson: Some(dir.join("measurements.geojson")),
    }
}

/// What headless Chromium shows of `page`: the rendered DOM and the console's lines.
struct Rendered {
    dom: String,
    console: Vec<String>,
}

/// The page as the browser rendered it, or — with no browser here and none required — its
/// source, saying SKIPPED.
fn rendered(page: &Path) -> Rendered {
    chromium(page).unwrap_or_else(|| Rendered {
        dom: std::fs::read_to_string(page).unwrap(),
        console: Vec::new(),
    })
}

/// Opens `page` in headless Chromium and dumps its DOM; `None` (SKIPPED said) when no browser
/// is installed and `$PIPEBOT_CHROMIUM` is not set; kills a browser that has not finished in
/// 120 s.
fn chromium(page: &Path) -> Option<Rendered> {
    let required = std::env::var("PIPEBOT_CHROMIUM").ok();
    let candidates: Vec<String> = match &required {
        Some(b) => vec![b.clone()],
        None => ["chromium", "/usr/bin/chromium", "chromium-browser"]
            .map(String::from)
            .to_vec(),
    };
    let found = candidates.into_iter().find(|b| {
        Command::new(b)
            .arg("--version")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    });
    let Some(bin) = found else {
        assert!(
            required.is_none(),
            "$PIPEBOT_CHROMIUM={}: the browser does not run; install Debian's `chromium` \
             package (apt-get install chromium; .ci/run installs it)",
            required.unwrap_or_default()
        );
        eprintln!(
            "SKIPPED in a browser: no chromium found (apt-get install chromium); the page's \
             source is checked instead"
        );
        return None;
    };
    let profile = tempfile::tempdir().unwrap();
    let url = format!("file://{}", page.canonicalize().unwrap().display());
    let mut child = Command::new(bin)
        .args([
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--no-first-run",
            "--enable-logging=stderr",
            "--v=0",
        ])
        .arg(format!("--user-data-dir={}", profile.path().display()))
        .arg("--dump-dom")
        .arg(&url)
        .env("HOME", profile.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut out, &mut s).unwrap();
        s
    });
    let err_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut err, &mut s);
        s
    });
    // A hung browser fails the test instead of hanging it (a guard, not a measurement).
    let limit = Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("chromium did not finish rendering {url} in 120 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let dom = reader.join().unwrap();
    let stderr = err_reader.join().unwrap();
    assert!(status.success(), "chromium: {status}\n{stderr}");
    Some(Rendered {
        dom,
        console: console_problems(&stderr),
    })
}

/// The console lines of Chromium's log that are script errors or any console output (the
/// report has no script, so any console message is a problem).
fn console_problems(stderr: &str) -> Vec<String> {
    stderr
        .lines()
        .filter(|l| l.contains(":CONSOLE") || l.contains("Uncaught"))
        .map(str::to_owned)
        .collect()
}

#[test]
fn the_console_check_catches_a_throwing_script() {
    let dir = tempfile::tempdir().unwrap();
    let page = dir.path().join("throws.html");
    std::fs::write(
        &page,
        "<!DOCTYPE html><html><body><p id=\"x\">shown</p>\
         <script>throw new Error('deliberate failure');</script></body></html>",
    )
    .unwrap();
    let Some(r) = chromium(&page) else {
        return;
    };
    assert!(r.dom.contains("shown"), "{}", r.dom);
    assert!(
        r.console
            .iter()
            .any(|l| l.contains("Uncaught") && l.contains("deliberate failure")),
        "the throwing script was not seen: {:?}",
        r.console
    );
    let page = dir.path().join("logs.html");
    std::fs::write(
        &page,
        "<!DOCTYPE html><html><body><script>console.error('an error line')</script></body></html>",
    )
    .unwrap();
    let r = chromium(&page).expect("the browser ran a moment ago");
    assert!(
        r.console.iter().any(|l| l.contains("an error line")),
        "{:?}",
        r.console
    );
}

/// The rows of the CSV, read with the `csv` crate.
fn read_csv(path: &Path) -> (Vec<String>, Vec<csv::StringRecord>) {
    let mut r = csv::Reader::from_path(path).unwrap();
    let header: Vec<String> = r.headers().unwrap().iter().map(str::to_owned).collect();
    let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
    (header, rows)
}

#[test]
fn a_mission_is_reported_and_renders_in_a_browser() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("elm-street.toml"), ROUTE).unwrap();
    let rec = dir.path().join("elm-2026-11-03.mcap");
    let published = record_mission(&bus, &rec, A);
    assert_eq!(published.len(), 18);

    let w = write_report(&options(std::slice::from_ref(&rec), dir.path())).unwrap();
    assert_eq!(w.measurements, [18]);
    assert!(w.warnings.is_empty(), "{:?}", w.warnings);
    let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
    // Self-contained: nothing to fetch, no script.
    for needle in [
        "<script", "http://", "https://", "<link", "@import", "url(", "src=",
    ] {
        assert!(!html.contains(needle), "the report contains {needle:?}");
    }

    let r = rendered(&dir.path().join("report.html"));
    assert!(r.console.is_empty(), "console: {:?}", r.console);
    let dom = &r.dom;
    // The mission as a person reads it.
    for text in [
        "Inspection report — Elm Street main",
        "2026-11-03 09:15:00 UTC",
        "Completed",
        "reached B",
        "µS/cm",
        "mg/L",
        "kPa",
        "pH",
        "°C",
        "settled, temperature compensated",
        "not calibrated",
        "timed out, faults seen",
        "E1",
        "T1",
        "stall: wheel 2 not turning at 1.2 A",
        "alarm raised: SafeStop (Stall)",
        "Timeout × 2",
        "measurement: Running → Degraded",
        "12 d (2026-",
    ] {
        assert!(dom.contains(text), "the rendered page lacks {text:?}");
    }
    // The robot that recorded it, named in the summary.
    assert!(
        dom.contains("<tr><th>Robot</th><td>elm-1</td></tr>"),
        "robot row"
    );
    // The plume's value in the table, shaded, and in the EC plot.
    let table = section(dom, "<table id=\"measurement-table\">", "</table>");
    assert!(table.contains(">1850<"), "{table}");
    let plume_row = table.split("<tr").find(|r| r.contains(">1850<")).unwrap();
    assert!(plume_row.contains("class=\"plume\""), "{plume_row}");
    assert!(plume_row.contains("T1"), "{plume_row}");
    let ec_plot = section(dom, "<svg id=\"plot-ec\"", "</svg>");
    assert_eq!(ec_plot.matches("<circle").count(), 3, "{ec_plot}");
    assert!(ec_plot.contains("data-value=\"1850\""), "{ec_plot}");
    // The traces and the schematic are drawn, with their data.
    for id in ["trace-phi", "trace-psi", "trace-speed", "trace-pressure"] {
        let svg = section(dom, &format!("<svg id=\"{id}\""), "</svg>");
        assert!(svg.contains("<path d=\"M"), "{id} has no line");
        assert!(!svg.contains("no data"), "{id}");
    }
    let schematic = section(dom, "<svg id=\"route-schematic\"", "</svg>");
    assert_eq!(schematic.matches("class=\"measured\"").count(), 18);
    assert_eq!(schematic.matches("class=\"config\"").count(), 2);
    let timeline = section(dom, "<svg id=\"timeline\"", "</svg>");
    assert!(timeline.contains("class=\"event alarm\""), "{timeline}");
    // Energy: 3 motors × 6 V × 0.8 A moving and 3 × 0.5 V × 0.2 A dwelling.
    assert!(dom.contains(" Wh (measured current)"), "energy");

    // The CSV, read back with a standard reader.
    let (header, rows) = read_csv(&dir.path().join("measurements.csv"));
    assert_eq!(header, pipebot::report::csv::COLUMNS);
    assert_eq!(rows.len(), 18);
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let plume: Vec<_> = rows
        .iter()
        .filter(|r| &r[col("quantity")] == "ec" && &r[col("config_name")] == "T1")
        .collect();
    assert_eq!(plume.len(), 1);
    assert_eq!(plume[0][col("value")].parse::<f64>().unwrap(), PLUME_EC);
    assert_eq!(&plume[0][col("unit")], "µS/cm");
    assert_eq!(&plume[0][col("flags")], "settled; temperature compensated");
    assert_eq!(&plume[0][col("recording")], "elm-2026-11-03.mcap");
    assert!(rows.iter().all(|r| &r[col("robot")] == "elm-1"));
    assert!(plume[0][col("utc_time")].starts_with("2026-11-03 09:"));
    let arc: f64 = plume[0][col("arc_length_m")].parse().unwrap();
    let m = published
        .iter()
        .find(|m| m.quantity.get() == Some(Quantity::Conductivity) && m.config_index == 1)
        .unwrap();
    assert!((arc - m.arc_length_m).abs() < 1e-3);
    for r in &rows {
        assert_eq!(r.len(), header.len());
        r[col("sigma_m")].parse::<f64>().unwrap();
        r[col("settling_s")].parse::<f64>().unwrap();
    }

    // The GeoJSON, read back with serde_json: a FeatureCollection of Points.
    let gj: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("measurements.geojson")).unwrap(),
    )
    .unwrap();
    assert_eq!(gj["type"], "FeatureCollection");
    assert_eq!(gj["crs"]["properties"]["name"], "EPSG:27700");
    let features = gj["features"].as_array().unwrap();
    assert_eq!(features.len(), 18);
    for f in features {
        assert_eq!(f["type"], "Feature");
        assert_eq!(f["geometry"]["type"], "Point");
        let c = f["geometry"]["coordinates"].as_array().unwrap();
        assert_eq!(c.len(), 2);
        assert!(c.iter().all(|v| v.as_f64().is_some_and(f64::is_finite)));
        let p = f["properties"].as_object().unwrap();
        assert_eq!(p["robot"], "elm-1");
        for key in [
            "recording",
            "quantity",
            "unit",
            "arc_length_m",
            "flags",
            "utc_time",
        ] {
            assert!(p.contains_key(key), "{key}");
        }
    }
    // The first stop is 0.3556 m before the bend, on the first straight (x = 1000 + s).
    let first = features
        .iter()
        .find(|f| f["properties"]["config"] == 0 && f["properties"]["quantity"] == "ph")
        .unwrap();
    let c = &first["geometry"]["coordinates"];
    assert!(
        (c[0].as_f64().unwrap() - (1000.0 + 10.0 - 0.3556)).abs() < 1e-6,
        "{c}"
    );
    assert!((c[1].as_f64().unwrap() - 2000.0).abs() < 1e-9, "{c}");
    let plume = features
        .iter()
        .find(|f| f["properties"]["config_name"] == "T1" && f["properties"]["quantity"] == "ec")
        .unwrap();
    assert_eq!(plume["properties"]["value"], PLUME_EC);
    // On the second straight, which runs north at x = 1010.53.
    let c = &plume["geometry"]["coordinates"];
    assert!((c[0].as_f64().unwrap() - 1010.5334).abs() < 1e-6, "{c}");
    let mut kept = w.files.clone();
    kept.extend([rec.clone(), dir.path().join("elm-street.toml")]);
    keep(&kept, "single");
}

/// The text from `start` to the first `end` after it.
fn section<'a>(text: &'a str, start: &str, end: &str) -> &'a str {
    let i = text
        .find(start)
        .unwrap_or_else(|| panic!("no {start:?} in the page"));
    let j = text[i..]
        .find(end)
        .map_or(text.len(), |j| i + j + end.len());
    &text[i..j]
}

#[test]
fn repeat_inspections_compare_in_one_report() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("elm-street.toml"), ROUTE).unwrap();
    let a = dir.path().join("elm-2026-11-03.mcap");
    let b = dir.path().join("elm-2026-12-01.mcap");
    record_mission(&bus, &a, A);
    record_mission(
        &bus,
        &b,
        Variant {
            plume_ec: 640.0,
            alarm: false,
            started_utc: "2026-12-01T08:40:00Z",
            ..A
        },
    );
    let w = write_report(&options(&[a, b], dir.path())).unwrap();
    assert_eq!(w.measurements, [18, 18]);
    let r = rendered(&dir.path().join("report.html"));
    assert!(r.console.is_empty(), "console: {:?}", r.console);
    let summary = section(&r.dom, "<table id=\"summary\">", "</table>");
    assert!(
        summary.contains("2026-11-03 09:15:00 UTC") && summary.contains("2026-12-01 08:40:00 UTC")
    );
    let table = section(&r.dom, "<table id=\"measurement-table\">", "</table>");
    // One row per stop and quantity, each with both recordings' values.
    assert_eq!(table.matches("<tr").count(), 2 + 18, "{table}");
    let row = table.split("<tr").find(|r| r.contains(">1850<")).unwrap();
    assert!(row.contains(">640<"), "{row}");
    let ec = section(&r.dom, "<svg id=\"plot-ec\"", "</svg>");
    assert_eq!(ec.matches("class=\"series\"").count(), 2);
    assert!(ec.contains("data-value=\"640\""));
    let (_, rows) = read_csv(&dir.path().join("measurements.csv"));
    assert_eq!(rows.len(), 36);
    keep(&w.files, "compare");
}

/// Copies `files` to `$PIPEBOT_REPORT_KEEP/<name>/` when that is set.
fn keep(files: &[PathBuf], name: &str) {
    if let Some(keep) = std::env::var_os("PIPEBOT_REPORT_KEEP") {
        let keep = PathBuf::from(keep).join(name);
        std::fs::create_dir_all(&keep).unwrap();
        for f in files {
            std::fs::copy(f, keep.join(f.file_name().unwrap())).unwrap();
        }
    }
}

#[test]
fn a_recording_without_measurements_still_gives_a_report() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("no-probes.mcap");
    record_mission(
        &bus,
        &rec,
        Variant {
            measurements: false,
            ..A
        },
    );
    let opts = ReportOptions {
        recordings: vec![rec],
        output: dir.path().join("report.html"),
        csv: Some(dir.path().join("m.csv")),
        ..ReportOptions::default()
    };
    let w = write_report(&opts).unwrap();
    assert_eq!(w.measurements, [0]);
    let r = rendered(&opts.output);
    assert!(r.console.is_empty(), "{:?}", r.console);
    assert!(r.dom.contains("No measurements in this recording"));
    // Without a route: the straight line by arc length, the route named from the config.
    assert!(r.dom.contains("/etc/pipebot/routes/elm-street.toml"));
    assert!(r.dom.contains("<svg id=\"route-schematic\""));
    let (header, rows) = read_csv(&dir.path().join("m.csv"));
    assert_eq!(header.len(), pipebot::report::csv::COLUMNS.len());
    assert!(rows.is_empty());
}

fn pipebot(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(BIN)
        .env("PIPEBOT_CONFIG", "")
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A usage error: exit code 2 and one line on stderr containing every one of `needles`.
fn refused(args: &[&str], needles: &[&str]) {
    let (code, _, err) = pipebot(args);
    assert_eq!(code, 2, "pipebot {args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    for n in needles {
        assert!(err.contains(n), "pipebot {args:?}: {err:?} lacks {n:?}");
    }
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn bad_input_is_one_line_and_exit_code_2() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n).display().to_string();
    let out = d("r.html");
    let good = d("good.mcap");
    record_mission(&bus, Path::new(&good), A);

    refused(
        &["report", &d("missing.mcap"), "-o", &out],
        &["missing.mcap"],
    );
    std::fs::write(d("text.mcap"), "not a recording\n").unwrap();
    refused(
        &["report", &d("text.mcap"), "-o", &out],
        &["text.mcap", "not an MCAP"],
    );
    refused(
        &["report", dir.path().to_str().unwrap(), "-o", &out],
        &["not a regular file"],
    );
    // A recording of neither a mission nor a measurement.
    let node = bus.open("attitude-only");
    let mut rec = Recorder::start(
        &node,
        &["pipebot/attitude".to_owned()],
        RecordOptions::new(d("attitude.mcap")),
    )
    .unwrap();
    let mut att = node
        .publisher(&topics::ATTITUDE, source::id(source::SIM, 0))
        .unwrap();
    for i in 0..10 {
        let mut a = Attitude::default();
        a.header.stamp_ns = ns(f64::from(i));
        att.publish(a).unwrap();
        rec.poll().unwrap();
    }
    rec.finish();
    refused(
        &["report", &d("attitude.mcap"), "-o", &out],
        &["attitude.mcap", "no mission status", "no measurement"],
    );
    // Routes that do not load: missing, bad TOML, plan coordinates half given.
    refused(
        &["report", &good, "-o", &out, "--route", &d("nope.toml")],
        &["--route", "nope.toml"],
    );
    std::fs::write(
        d("bad.toml"),
        "name = \"x\"\ndiameter_in = 14\n[[segment]\n",
    )
    .unwrap();
    refused(
        &["report", &good, "-o", &out, "--route", &d("bad.toml")],
        &["bad.toml:3:"],
    );
    let half = ROUTE.replacen("end_y = 2000.0\n", "", 1);
    std::fs::write(d("half.toml"), half).unwrap();
    refused(
        &["report", &good, "-o", &out, "--route", &d("half.toml")],
        &["half.toml:", "segment[0].end_y", "`end_x` without `end_y`"],
    );
    // --geojson without a route, and with a route that has no plan coordinates.
    refused(
        &["report", &good, "-o", &out, "--geojson", &d("m.geojson")],
        &["--geojson needs --route"],
    );
    let plain: String = ROUTE
        .lines()
        .filter(|l| !l.starts_with("end_") && !l.starts_with("start_") && !l.starts_with("crs"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(d("plain.toml"), plain).unwrap();
    refused(
        &[
            "report",
            &good,
            "-o",
            &out,
            "--route",
            &d("plain.toml"),
            "--geojson",
            &d("m.geojson"),
        ],
        &["plain.toml", "no plan coordinates"],
    );
    assert!(!Path::new(&d("m.geojson")).exists());
    // And the good one through the binary.
    let (code, stdout, err) = pipebot(&["report", &good, "-o", &out, "--route", &d("plain.toml")]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("18 measurements"), "{stdout}");
}

#[test]
fn the_verb_is_in_the_help() {
    let (code, stdout, _) = pipebot(&["--help"]);
    assert_eq!(code, 0);
    assert!(
        stdout
            .lines()
            .any(|l| l.trim_start().starts_with("report ")),
        "{stdout}"
    );
    let (code, stdout, _) = pipebot(&["report", "--help"]);
    assert_eq!(code, 0);
    for opt in ["--output", "--route", "--csv", "--geojson"] {
        assert!(stdout.contains(opt), "{opt}");
    }
}
