//! `pipebot plot`: a recording written with the `mcap` crate the way the recorder writes one
//! (docs/recording.md: JSON messages, a JSON schema per channel, log time =
//! the sample's stamp) from known samples is plotted; the PNG decodes, has the size the panels
//! ask for and the first series' colour in every panel. A truncated recording still plots; a
//! file that is no recording, or one without any plotted topic, is refused with exit code 2.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;
use std::process::{Command, Output};

use pipebot_msgs::*;

const TITLE: u32 = 40;
const PANEL: u32 = 220;
const WIDTH: u32 = 1200;
/// Colour of the first series in each panel, (31, 119, 180): lines are anti-aliased, so a
/// pixel counts when it is this blue at half intensity or more over the white background
/// (blue well above red and green; the grid and text are grey, the other series orange and
/// green).
fn blue(p: &[u8]) -> bool {
    let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
    b - r > 70 && b - g > 28
}

/// Writes a 10 s recording: attitude at 200 Hz, wheels and controller status at 100 Hz, pose
/// at 50 Hz, range at 16 Hz and a few IMU samples (a topic no panel draws), with small chunks
/// so a cut file keeps some whole ones.
fn write_recording(path: &Path, topics: &[&str]) {
    let file = BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .chunk_size(Some(16 * 1024))
        .create(file)
        .unwrap();
    let mut channels: BTreeMap<&str, u16> = BTreeMap::new();
    let mut channel = |w: &mut mcap::Writer<_>, topic: &'static str, type_name: &str| -> u16 {
        *channels.entry(topic).or_insert_with(|| {
            let schema = w
                .add_schema(type_name, "jsonschema", br#"{"type":"object"}"#)
                .unwrap();
            w.add_channel(schema, topic, "json", &BTreeMap::new())
                .unwrap()
        })
    };
    let t0: u64 = 5_000_000_000;
    let mut seq = 0u32;
    let mut put = |w: &mut mcap::Writer<_>, ch: u16, stamp: u64, data: Vec<u8>| {
        seq += 1;
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: seq,
                log_time: stamp,
                publish_time: stamp,
            },
            &data,
        )
        .unwrap();
    };
    for i in 0..2000u64 {
        let stamp = t0 + i * 5_000_000;
        let t = i as f64 * 0.005;
        if topics.contains(&"pipebot/attitude") {
            let ch = channel(&mut w, topics::ATTITUDE.name, Attitude::TYPE_NAME);
            let mut a = Attitude::default();
            a.header.stamp_ns = stamp;
            a.header.seq = i;
            a.phi_rad = 0.2 * (-t).exp();
            a.psi_rad = -0.1 * (-2.0 * t).exp() - 0.02;
            put(&mut w, ch, stamp, serde_json::to_vec(&a).unwrap());
        }
        if i % 2 == 0 && topics.contains(&"pipebot/wheels") {
            let ch = channel(&mut w, topics::WHEELS.name, WheelState::TYPE_NAME);
            let mut s = WheelState::default();
            s.header.stamp_ns = stamp;
            s.speed_rad_s = [5.0 * (t / 4.0).min(1.0) as f32; 3];
            s.speed_rad_s[0] *= 0.8;
            s.speed_rad_s[1] *= 1.2;
            put(&mut w, ch, stamp, serde_json::to_vec(&s).unwrap());
        }
        if i % 2 == 0 && topics.contains(&"pipebot/controller/status") {
            let ch = channel(
                &mut w,
                topics::CONTROLLER_STATUS.name,
                ControllerStatus::TYPE_NAME,
            );
            let mut s = ControllerStatus::default();
            s.header.stamp_ns = stamp;
            s.speed_m_s = 0.1 * (t / 4.0).min(1.0) as f32;
            s.speed_ref_m_s = 0.12;
            s.phase = match t {
                t if t < 1.0 => Phase::Idle,
                t if t < 8.0 => Phase::Track,
                _ => Phase::Stabilise,
            }
            .into();
            put(&mut w, ch, stamp, serde_json::to_vec(&s).unwrap());
        }
        if i % 4 == 0 && topics.contains(&"pipebot/pose") {
            let ch = channel(&mut w, topics::POSE.name, PoseEstimate::TYPE_NAME);
            let mut p = PoseEstimate::default();
            p.header.stamp_ns = stamp;
            p.arc_length_m = 0.1 * t;
            p.distance_to_next_m = 1.0 - 0.1 * t;
            p.speed_m_s = 0.08;
            put(&mut w, ch, stamp, serde_json::to_vec(&p).unwrap());
        }
        if i % 12 == 0 && topics.contains(&"pipebot/range") {
            let ch = channel(&mut w, topics::RANGE.name, RangeSample::TYPE_NAME);
            let mut r = RangeSample::default();
            r.header.stamp_ns = stamp;
            // A stretch without echo: a gap in the line.
            if (3.0..4.0).contains(&t) {
                r.range_m = f32::NAN;
                r.status = RangeStatus::NoEcho.into();
            } else {
                r.range_m = 1.36 - 0.1 * t as f32;
                r.status = RangeStatus::Valid.into();
            }
            put(&mut w, ch, stamp, serde_json::to_vec(&r).unwrap());
        }
        if i % 100 == 0 && topics.contains(&"pipebot/imu") {
            let ch = channel(&mut w, topics::IMU.name, ImuSample::TYPE_NAME);
            let mut s = ImuSample::default();
            s.header.stamp_ns = stamp;
            s.accel_m_s2 = [0.0, 0.0, 9.81];
            put(&mut w, ch, stamp, serde_json::to_vec(&s).unwrap());
        }
    }
    w.finish().unwrap();
}

const ALL_TOPICS: [&str; 6] = [
    "pipebot/attitude",
    "pipebot/wheels",
    "pipebot/controller/status",
    "pipebot/pose",
    "pipebot/range",
    "pipebot/imu",
];

fn pipebot(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .arg("plot")
        .args(args)
        .output()
        .unwrap()
}

/// Decodes the PNG: (width, height, RGB bytes).
fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = dec.read_info().expect("a PNG");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("PNG data");
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

/// Pixels of the first series' colour in each horizontal panel strip below the title.
fn colour_per_panel(png: &Path, panels: u32) -> Vec<usize> {
    let (w, h, rgb) = decode(png);
    assert_eq!((w, h), (WIDTH, TITLE + panels * PANEL), "image size");
    (0..panels)
        .map(|p| {
            let rows = TITLE + p * PANEL..TITLE + (p + 1) * PANEL;
            rows.flat_map(|y| (0..w).map(move |x| ((y * w + x) * 3) as usize))
                .filter(|&i| blue(&rgb[i..i + 3]))
                .count()
        })
        .collect()
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn plots_every_panel_of_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("run.mcap");
    write_recording(&mcap, &ALL_TOPICS);
    let png = dir.path().join("run.png");
    let out = pipebot(&[mcap.as_os_str(), "-o".as_ref(), png.as_os_str()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("attitude, speed, wheels, range, pose, phase"),
        "{stdout}"
    );
    assert!(stdout.contains("10.0 s"), "{stdout}");
    assert!(stderr(&out).is_empty(), "no warnings: {}", stderr(&out));
    let counts = colour_per_panel(&png, 6);
    for (panel, n) in ["attitude", "speed", "wheels", "range", "pose", "phase"]
        .iter()
        .zip(&counts)
    {
        // A line across the panel is over 1000 pixels; a legend swatch is ~40.
        assert!(*n > 800, "panel {panel}: {n} pixels of its first series");
    }
    let size = std::fs::metadata(&png).unwrap().len();
    assert!(size < 300_000, "PNG of {size} bytes");

    // Without -o, next to the recording.
    let out = pipebot(&[mcap.as_os_str()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(dir.path().join("run.png").exists());
}

#[test]
fn topics_select_panels() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("run.mcap");
    write_recording(&mcap, &ALL_TOPICS);
    let png = dir.path().join("two.png");
    let out = pipebot(&[
        mcap.as_os_str(),
        "--topics".as_ref(),
        "pipebot/range,phase".as_ref(),
        "-o".as_ref(),
        png.as_os_str(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(String::from_utf8_lossy(&out.stdout).contains(": range, phase ("));
    let counts = colour_per_panel(&png, 2);
    assert!(counts.iter().all(|&n| n > 500), "{counts:?}");

    // A recording with only some topics gets only their panels.
    let some = dir.path().join("some.mcap");
    write_recording(&some, &["pipebot/attitude", "pipebot/imu"]);
    let png = dir.path().join("some.png");
    let out = pipebot(&[some.as_os_str(), "-o".as_ref(), png.as_os_str()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(colour_per_panel(&png, 1)[0] > 500);

    let out = pipebot(&[
        mcap.as_os_str(),
        "--topics".as_ref(),
        "pipebot/nope".as_ref(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("unknown panel or topic 'pipebot/nope'"));
}

#[test]
fn truncated_recording_plots_what_is_readable() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("run.mcap");
    write_recording(&mcap, &ALL_TOPICS);
    // What a recorder killed mid-write leaves: no footer, a partial last chunk.
    let bytes = std::fs::read(&mcap).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let png = dir.path().join("cut.png");
    let out = pipebot(&[cut.as_os_str(), "-o".as_ref(), png.as_os_str()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("truncated"), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let secs: f64 = stdout
        .split(" px, ")
        .nth(1)
        .and_then(|s| s.split(" s,").next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("duration in {stdout}"));
    assert!(
        (3.0..9.9).contains(&secs),
        "plotted {secs} s of a 10 s recording cut at 60 %"
    );
    let counts = colour_per_panel(&png, 6);
    assert!(counts.iter().all(|&n| n > 200), "{counts:?}");
}

#[test]
fn bad_files_are_refused_with_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let text = dir.path().join("notes.mcap");
    std::fs::write(&text, "not a recording\n").unwrap();
    let out = pipebot(&[text.as_os_str()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("notes.mcap") && err.contains("not an MCAP file"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "one clear error: {err}");

    let missing = dir.path().join("missing.mcap");
    let out = pipebot(&[missing.as_os_str()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("cannot read"), "{}", stderr(&out));

    // A valid recording without anything to plot.
    let imu = dir.path().join("imu.mcap");
    write_recording(&imu, &["pipebot/imu"]);
    let out = pipebot(&[imu.as_os_str()]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("none of the plotted topics") && err.contains("pipebot/imu (20)"),
        "{err}"
    );
    assert!(!dir.path().join("imu.png").exists());

    let out = pipebot(&[imu.as_os_str(), "--width".as_ref(), "10".as_ref()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("--width 10"), "{}", stderr(&out));
}

/// `pipebot run --sim --record FILE` followed by `pipebot plot FILE`: the first seconds of a
/// simulated mission, stopped with SIGTERM (the recorder closes the file), plot in all six
/// panels.
#[test]
fn plots_a_recorded_simulated_mission() {
    use pipebot_system_tests::TestBus;
    use pipebot_system_tests::procs::Daemon;

    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("sim.mcap");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env())
        .args(["run", "--sim", "--record"])
        .arg(&mcap);
    let mut daemon = Daemon::spawn("pipebot-run-sim-record", cmd, dir.path());
    // The daemon prints the robot's state once a second of its own mission clock: wait for
    // the mission to be a few seconds under way (generous limit for a loaded CI machine).
    let stdout = dir.path().join("pipebot-run-sim-record.stdout");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(90);
    while !std::fs::read_to_string(&stdout)
        .unwrap_or_default()
        .contains("t=   6.")
    {
        assert!(
            daemon.exited().is_none(),
            "the daemon exited:\n{}",
            daemon.stderr()
        );
        assert!(
            std::time::Instant::now() < deadline,
            "no mission progress:\n{}",
            daemon.stderr()
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    daemon.stop(std::time::Duration::from_secs(20));

    let png = dir.path().join("sim.png");
    let out = pipebot(&[mcap.as_os_str(), "-o".as_ref(), png.as_os_str()]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        !stderr(&out).contains("truncated"),
        "a stopped recorder closes its file: {}",
        stderr(&out)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("attitude, speed, wheels, range, pose, phase"),
        "{text}"
    );
    // Real series overlap (odometry under the reference, three equal wheel speeds): the first
    // one keeps well over a legend swatch's ~40 pixels where it shows.
    let counts = colour_per_panel(&png, 6);
    assert!(counts.iter().all(|&n| n > 100), "{counts:?}");
}
