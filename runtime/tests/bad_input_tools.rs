//! Issue 18, the command-line tools and the MCAP readers against bad input: a closed stdout,
//! numeric flags out of range, files that are no recording, inputs that are no regular file
//! or too large, crafted MCAP records, and a plot of values whose range overflows.
//!
//! Every child runs with a generous timeout that only detects a hang (never a performance
//! assertion); every refusal is judged by its exit code and its exact stderr line.

use std::collections::BTreeMap;
use std::io::Read;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use pipebot_msgs::{RangeSample, RangeStatus, topics};
use pipebot_system_tests::TestBus;

/// Longer than any of these commands takes on a loaded 2-core machine in a debug build: only
/// a hang gets there.
const HANG: Duration = Duration::from_secs(60);

fn pipebot(bus: &TestBus) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    cmd.env_remove("PIPEBOT_CONFIG")
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env())
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdin(Stdio::null());
    cmd
}

/// What a finished child did.
struct Run {
    status: ExitStatus,
    stdout: String,
    stderr: String,
    /// Its peak resident memory, KiB (from wait4).
    max_rss_kib: i64,
}

/// Runs `cmd` to its end, its stdout captured (see [`finish`]).
fn run(cmd: &mut Command) -> Run {
    finish(cmd.stdout(Stdio::piped()))
}

/// Runs `cmd` to its end (stdout as the caller set it up), failing the test if it is still
/// running after [`HANG`].
#[allow(unsafe_code)] // FFI: wait4, for the child's peak memory, has no safe wrapper.
#[allow(clippy::zombie_processes)] // reaped by wait4, which Child::wait would not see.
fn finish(cmd: &mut Command) -> Run {
    cmd.stderr(Stdio::piped());
    let mut child = cmd.spawn().expect("spawn pipebot");
    let pid = child.id() as libc::pid_t;
    let mut err = child.stderr.take().unwrap();
    let out = child.stdout.take();
    let err_thread = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        s
    });
    let out_thread = std::thread::spawn(move || {
        let mut s = String::new();
        if let Some(mut o) = out {
            let _ = o.read_to_string(&mut s);
        }
        s
    });
    let start = Instant::now();
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value of this plain C struct.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    loop {
        // SAFETY: pid is our own child, not yet reaped (Child::wait is never called); status
        // and usage are valid for writes.
        let r = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut usage) };
        if r == pid {
            break;
        }
        assert!(r == 0, "wait4: {}", std::io::Error::last_os_error());
        if start.elapsed() > HANG {
            let _ = child.kill();
            // SAFETY: as above; reaps the killed child.
            unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
            panic!(
                "{cmd:?} hung (still running after {HANG:?}); stderr:\n{}",
                err_thread.join().unwrap()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Run {
        status: ExitStatus::from_raw(status),
        stdout: out_thread.join().unwrap(),
        stderr: err_thread.join().unwrap(),
        max_rss_kib: usage.ru_maxrss,
    }
}

/// Runs `cmd` with its stdout a pipe whose reader is already gone (as `| head -1` leaves it
/// once head has exited): every write fails with EPIPE.
/// [`pipebot`] under a 4 GB address-space limit, so that a reader that reads on and on cannot
/// take the machine's memory with it.
fn pipebot_limited(bus: &TestBus) -> Command {
    let mut cmd = Command::new("sh");
    cmd.args(["-c", "ulimit -v 4000000; exec \"$@\"", "sh"])
        .arg(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env())
        .stdin(Stdio::null());
    cmd
}

fn run_into_closed_pipe(cmd: &mut Command) -> Run {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    cmd.stdout(writer);
    finish(cmd)
}

/// Asserts exit code `code` and that stderr is exactly `lines`.
#[track_caller]
fn assert_refused(r: &Run, code: i32, lines: &[&str]) {
    let got: Vec<&str> = r.stderr.lines().collect();
    assert_eq!(
        (r.status.code(), got.as_slice()),
        (Some(code), lines),
        "status {:?}, stderr:\n{}",
        r.status,
        r.stderr
    );
}

fn mcap_record(opcode: u8, body: &[u8]) -> Vec<u8> {
    let mut v = vec![opcode];
    v.extend_from_slice(&(body.len() as u64).to_le_bytes());
    v.extend_from_slice(body);
    v
}

fn mcap_string(text: &str) -> Vec<u8> {
    let mut v = (text.len() as u32).to_le_bytes().to_vec();
    v.extend_from_slice(text.as_bytes());
    v
}

/// The magic and a header record, as every MCAP file begins.
fn mcap_start() -> Vec<u8> {
    let mut v = b"\x89MCAP0\r\n".to_vec();
    v.extend(mcap_record(
        0x01,
        &[mcap_string(""), mcap_string("crafted")].concat(),
    ));
    v
}

/// A channel record (opcode 0x04) for `topic`, JSON-encoded, no schema.
fn mcap_channel(id: u16, topic: &str) -> Vec<u8> {
    let mut b = id.to_le_bytes().to_vec();
    b.extend_from_slice(&0u16.to_le_bytes());
    b.extend(mcap_string(topic));
    b.extend(mcap_string("json"));
    b.extend_from_slice(&0u32.to_le_bytes());
    mcap_record(0x04, &b)
}

/// A message record (opcode 0x05).
fn mcap_message(channel: u16, log_time: u64, data: &[u8]) -> Vec<u8> {
    let mut b = channel.to_le_bytes().to_vec();
    b.extend_from_slice(&0u32.to_le_bytes());
    b.extend_from_slice(&log_time.to_le_bytes());
    b.extend_from_slice(&log_time.to_le_bytes());
    b.extend_from_slice(data);
    mcap_record(0x05, &b)
}

/// A valid range sample as the recorder writes it, its range `range_m` (the JSON number as
/// given: a crafted file may hold what no f32 does).
fn range_json(stamp: u64, range_m: f64) -> Vec<u8> {
    let mut r = RangeSample {
        status: RangeStatus::Valid.into(),
        ..Default::default()
    };
    r.header.stamp_ns = stamp;
    let mut v = serde_json::to_value(r).unwrap();
    v["range_m"] = serde_json::json!(range_m);
    serde_json::to_vec(&v).unwrap()
}

/// Three range samples 0.1 s apart on channel 1.
fn mcap_range_samples() -> Vec<u8> {
    let mut v = mcap_channel(1, topics::RANGE.name);
    for i in 0..3u64 {
        let t = 1_000_000_000 + i * 100_000_000;
        v.extend(mcap_message(1, t, &range_json(t, 1.0 + i as f64)));
    }
    v
}

/// A complete recording written with the `mcap` crate: `n` range samples, 10 ms apart.
fn write_recording(path: &Path, n: u64) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .create(file)
        .unwrap();
    let schema = w
        .add_schema("RangeSample", "jsonschema", br#"{"type":"object"}"#)
        .unwrap();
    let ch = w
        .add_channel(schema, topics::RANGE.name, "json", &BTreeMap::new())
        .unwrap();
    for i in 0..n {
        let t = 1_000_000_000 + i * 10_000_000;
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i as u32,
                log_time: t,
                publish_time: t,
            },
            &range_json(t, 1.0 + (i % 10) as f64 * 0.1),
        )
        .unwrap();
    }
    w.finish().unwrap();
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn a_closed_stdout_ends_every_printing_tool_quietly_with_exit_0() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("r1.mcap");
    write_recording(&rec, 20);
    let png = dir.path().join("r1.png");
    let rec_s = rec.to_str().unwrap();
    let png_s = png.to_str().unwrap();
    let cases: &[&[&str]] = &[
        &["check-config"],
        &["plan", "../deploy/routes/default.toml"],
        &["plan", "--json"],
        &["tune", "lqr"],
        &["tune", "lqr", "--json"],
        &["tune", "gains"],
        &["list"],
        &["hz", "pipebot/imu", "--duration", "1.5"],
        &["plot", rec_s, "-o", png_s],
        &["replay", rec_s, "--speed", "1000"],
    ];
    for args in cases {
        let r = run_into_closed_pipe(pipebot(&bus).args(*args));
        // The replay says on stderr what it replays, as it always does; nothing else.
        let expected: Vec<&str> = r
            .stderr
            .lines()
            .filter(|l| args[0] == "replay" && l.starts_with("replaying 20 samples of 1 topics"))
            .collect();
        assert_refused(&r, 0, &expected);
        if args[0] == "replay" {
            assert_eq!(expected.len(), 1, "{}", r.stderr);
        }
    }
    // The other printing commands: the schemas, an install into a directory, a repair.
    let root = dir.path().join("root");
    let root_s = root.to_str().unwrap();
    let cut = dir.path().join("cut.mcap");
    let whole = std::fs::read(&rec).unwrap();
    std::fs::write(&cut, &whole[..whole.len() * 2 / 3]).unwrap();
    let cut_s = cut.to_str().unwrap();
    let others: &[&[&str]] = &[
        &["schema", "--python"],
        &["schema", "--json"],
        &["install-service", "--root", root_s, "--dry-run"],
        &["record", "--repair", cut_s],
    ];
    for args in others {
        let r = run_into_closed_pipe(pipebot(&bus).args(*args));
        assert_eq!(
            (r.status.code(), r.status.signal(), r.stderr.as_str()),
            (Some(0), None, ""),
            "{args:?}: {:?}",
            r.status
        );
    }
}

/// The simulated mission's console and summary go to stdout: with nobody reading it the
/// mission still runs to B, and the exit code is the mission's.
#[test]
fn a_closed_stdout_does_not_end_a_simulated_mission() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let network = dir.path().join("network.toml");
    std::fs::write(
        &network,
        "version = 1\nname = \"short\"\ndiameter_m = 0.3556\n\
         [[segment]]\nkind = \"straight\"\nlength_m = 1.5\n[end]\ncap_after_m = 0.0\n",
    )
    .unwrap();
    let summary = dir.path().join("summary.json");
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = pipebot(&bus)
        .args(["run", "--sim", "--network"])
        .arg(&network)
        .arg("--summary-json")
        .arg(&summary)
        .stdout(writer)
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{:?}\n{err}", out.status);
    assert!(!err.contains("panicked"), "{err}");
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    assert_eq!(json["reached_b"], serde_json::Value::Bool(true), "{json}");
}

#[test]
fn numeric_flags_out_of_their_range_are_one_line_and_exit_2() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("r1.mcap");
    write_recording(&rec, 5);
    let rec_s = rec.to_str().unwrap();
    let speed = |s: &str| {
        format!("pipebot: --speed {s}: expected a factor from 0.001 to 1000 (as recorded: 1)")
    };
    let cases: Vec<(Vec<&str>, String)> =
        vec![
        (vec!["replay", rec_s, "--speed", "1e-20"], speed("1e-20")),
        (vec!["replay", rec_s, "--speed", "0"], speed("0.0")),
        (vec!["replay", rec_s, "--speed", "nan"], speed("NaN")),
        (vec!["replay", rec_s, "--speed", "inf"], speed("inf")),
        (vec!["replay", rec_s, "--speed", "1e9"], speed("1000000000.0")),
        (
            vec!["replay", rec_s, "--start-delay", "nan"],
            "pipebot: --start-delay NaN: expected 0 to 3600 s".into(),
        ),
        (
            vec!["hz", "pipebot/imu", "--duration", "nan"],
            "pipebot: --duration NaN: expected 0.1 to 86400 s".into(),
        ),
        (
            vec!["hz", "pipebot/imu", "--duration=-1"],
            "pipebot: --duration -1.0: expected 0.1 to 86400 s".into(),
        ),
        (
            vec!["hz", "pipebot/imu", "--window", "1000000000"],
            "pipebot: --window 1000000000: expected 2 to 100000 samples".into(),
        ),
        (
            vec!["echo", "pipebot/imu", "--poll-ms", "0"],
            "pipebot: --poll-ms 0: expected 1 to 10000 ms".into(),
        ),
        (
            vec!["echo", "pipebot/imu", "--poll-ms", "18446744073709551615"],
            "pipebot: --poll-ms 18446744073709551615: expected 1 to 10000 ms".into(),
        ),
        (
            vec!["echo", "pipebot/imu", "-n", "0"],
            "pipebot: --count 0: expected at least 1 sample".into(),
        ),
        (
            vec!["tune", "lqr", "--diameter", "1e300"],
            "pipebot: --diameter 1e300 is out of range, expected 0.2286 to 0.508 m \
             (robot.min_pipe_diameter_m to robot.max_pipe_diameter_m)"
                .into(),
        ),
        (
            vec!["tune", "lqr", "--q", "1e308,10,200,10"],
            "pipebot: --q: weight 1 = 1e308 is out of range: must be positive and at most 1000000"
                .into(),
        ),
        (
            vec!["plot", rec_s, "--width", "10000", "--panel-height", "4000"],
            "pipebot: plot: --width 10000 × --panel-height 4000: an image of 10000 × 24040 px \
             for 6 panels, more than the 50000000 px a plot may have"
                .into(),
        ),
    ];
    for (args, line) in cases {
        let r = run(pipebot(&bus).args(&args));
        assert_refused(&r, 2, &[line.as_str()]);
    }
    // A seed beyond what a TOML integer holds would make a recording's configuration
    // unreadable: refused by the argument parser (its usage error, exit 2).
    let r = run(pipebot(&bus).args(["run", "--sim", "--seed", "9223372036854775808"]));
    assert_eq!(r.status.code(), Some(2), "{}", r.stderr);
    assert!(
        r.stderr.starts_with(
            "error: invalid value '9223372036854775808' for '--seed <N>': \
             9223372036854775808 is not in 0..=9223372036854775807"
        ),
        "{}",
        r.stderr
    );
}

#[test]
fn replay_refuses_what_is_not_a_recording_naming_the_file() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let random: Vec<u8> = (0..4096u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    let random = write(dir.path(), "random.mcap", &random);
    let empty = write(dir.path(), "empty.mcap", b"");
    let sparse = dir.path().join("sparse.mcap");
    std::fs::File::create(&sparse)
        .unwrap()
        .set_len(1 << 30)
        .unwrap();
    // A valid recording without any message.
    let none = dir.path().join("none.mcap");
    write_recording(&none, 0);
    let d = |p: &Path| p.display().to_string();
    for (file, why) in [
        (&random, "not an MCAP file (no MCAP magic at its start)"),
        (&empty, "not an MCAP file (the file is empty)"),
        (&sparse, "not an MCAP file (no MCAP magic at its start)"),
        (
            &none,
            "no pipebot samples to replay (the recording holds no messages)",
        ),
    ] {
        let r = run(pipebot(&bus).arg("replay").arg(file));
        assert_refused(&r, 2, &[&format!("pipebot: {}: {why}", d(file))]);
        // Refused from its first bytes: the sparse gigabyte is never read.
        assert!(r.max_rss_kib < 200 * 1024, "{} KiB", r.max_rss_kib);
    }
    // Plot, on the same files, as before.
    let r = run(pipebot(&bus).arg("plot").arg(&random));
    assert_refused(
        &r,
        2,
        &[&format!(
            "pipebot: plot: {}: not an MCAP file (no MCAP magic at its start)",
            d(&random)
        )],
    );
}

#[test]
fn recordings_must_be_regular_files_of_at_most_16_gib() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("fifo.mcap");
    nix::unistd::mkfifo(&fifo, nix::sys::stat::Mode::S_IRWXU).unwrap();
    // One byte more than the bound, sparse, starting like a recording.
    let huge = dir.path().join("huge.mcap");
    {
        let f = std::fs::File::create(&huge).unwrap();
        std::io::Write::write_all(&mut &f, &mcap_start()).unwrap();
        f.set_len((16u64 << 30) + 1).unwrap();
    }
    let d = |p: &Path| p.display().to_string();
    let cases = [
        (
            PathBuf::from("/dev/zero"),
            "/dev/zero: not a regular file (a character device); a recording is a regular file"
                .to_owned(),
        ),
        (
            fifo.clone(),
            format!(
                "{}: not a regular file (a FIFO); a recording is a regular file",
                d(&fifo)
            ),
        ),
        (
            dir.path().to_path_buf(),
            format!(
                "{}: not a regular file (a directory); a recording is a regular file",
                d(dir.path())
            ),
        ),
        (
            huge.clone(),
            format!(
                "{}: 17179869185 bytes, more than the 17179869184 bytes (16 GiB) a recording may have",
                d(&huge)
            ),
        ),
    ];
    for (file, why) in &cases {
        let r = run(pipebot_limited(&bus).arg("replay").arg(file));
        assert_refused(&r, 2, &[&format!("pipebot: {why}")]);
        let r = run(pipebot_limited(&bus).arg("plot").arg(file));
        assert_refused(&r, 2, &[&format!("pipebot: plot: {why}")]);
    }
    // Two files within the bound each, beyond it together: a replay holds them in memory.
    let halves: Vec<PathBuf> = (1..=2)
        .map(|i| {
            let p = dir.path().join(format!("part{i}.mcap"));
            let f = std::fs::File::create(&p).unwrap();
            std::io::Write::write_all(&mut &f, &mcap_start()).unwrap();
            f.set_len(9u64 << 30).unwrap();
            p
        })
        .collect();
    let r = run(pipebot_limited(&bus).arg("replay").args(&halves));
    assert_refused(
        &r,
        2,
        &[
            "pipebot: the 2 files hold 19327352832 bytes in all, more than the 17179869184 bytes \
           (16 GiB) a replay holds in memory",
        ],
    );
}
#[test]
fn a_sparse_gigabyte_after_a_valid_header_is_refused_without_reading_it_into_memory() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("header-then-zeros.mcap");
    {
        let f = std::fs::File::create(&file).unwrap();
        std::io::Write::write_all(&mut &f, &mcap_start()).unwrap();
        f.set_len(1 << 30).unwrap();
    }
    let at = mcap_start().len();
    let d = file.display();
    let r = run(pipebot(&bus).arg("replay").arg(&file));
    assert_refused(
        &r,
        2,
        &[
            &format!(
                "pipebot: {d}: damaged at byte {at}: opcode 0x00 is no MCAP record; read up to there"
            ),
            &format!(
                "pipebot: {d}: no pipebot samples to replay (the recording holds no messages)"
            ),
        ],
    );
    assert!(r.max_rss_kib < 200 * 1024, "{} KiB", r.max_rss_kib);
    let r = run(pipebot(&bus).arg("plot").arg(&file));
    assert_refused(
        &r,
        2,
        &[
            &format!(
                "pipebot: warning: {d}: damaged at byte {at}: opcode 0x00 is no MCAP record; plotting the 0 messages before the damage"
            ),
            &format!(
                "pipebot: plot: {d}: none of the plotted topics (pipebot/attitude, pipebot/controller/status, pipebot/pose, pipebot/range, pipebot/wheels) has samples in this recording (it has: no messages)"
            ),
        ],
    );
    assert!(r.max_rss_kib < 200 * 1024, "{} KiB", r.max_rss_kib);
}

#[test]
fn an_attachment_shorter_than_its_crc_is_skipped() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    // Header, an attachment record whose fields end where its CRC should begin (log and
    // create time, empty name and media type, 0 bytes of data: 32 bytes, no room for the
    // 4-byte CRC), one of 3 bytes, then three range samples, then a data end: a complete file.
    let mut v = mcap_start();
    let mut attachment = vec![0u8; 16];
    attachment.extend(mcap_string(""));
    attachment.extend(mcap_string(""));
    attachment.extend_from_slice(&0u64.to_le_bytes());
    v.extend(mcap_record(0x09, &attachment));
    v.extend(mcap_record(0x09, b"abc"));
    v.extend(mcap_range_samples());
    v.extend(mcap_record(0x0f, &0u32.to_le_bytes()));
    let file = write(dir.path(), "attachment.mcap", &v);
    let png = dir.path().join("attachment.png");
    let r = run(pipebot(&bus).arg("plot").arg(&file).arg("-o").arg(&png));
    assert_refused(&r, 0, &[]);
    assert_eq!(
        r.stdout.trim(),
        format!("{}: range (1200×260 px, 0.2 s, 3 samples)", png.display())
    );
    let r = run(pipebot(&bus)
        .arg("replay")
        .arg(&file)
        .args(["--speed", "1000"]));
    assert_eq!(r.status.code(), Some(0), "{}", r.stderr);
    let row = format!("{:<28} {:>9} {:>7}", "pipebot/range", 3, 0);
    assert!(r.stdout.lines().any(|l| l == row), "{}", r.stdout);
}

#[test]
fn a_record_length_of_2_pow_64_minus_8_is_damage_not_an_overflow() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    for len in [u64::MAX - 7, u64::MAX] {
        // Three samples, then a message record claiming 2^64-8 (or 2^64-1) bytes.
        let mut v = mcap_start();
        v.extend(mcap_range_samples());
        let at = v.len();
        v.push(0x05);
        v.extend_from_slice(&len.to_le_bytes());
        v.extend_from_slice(&[0u8; 32]);
        let file = write(dir.path(), &format!("huge-{len}.mcap"), &v);
        let d = file.display();
        let why = format!(
            "damaged at byte {at}: a record of {len} bytes, more than the 134217728 a record may have"
        );
        let png = dir.path().join("huge.png");
        let r = run(pipebot(&bus).arg("plot").arg(&file).arg("-o").arg(&png));
        assert_refused(
            &r,
            0,
            &[&format!(
                "pipebot: warning: {d}: {why}; plotting the 3 messages before the damage"
            )],
        );
        let r = run(pipebot(&bus)
            .arg("replay")
            .arg(&file)
            .args(["--speed", "1000"]));
        assert_eq!(r.status.code(), Some(0), "{}", r.stderr);
        assert_eq!(
            r.stderr.lines().next(),
            Some(format!("pipebot: {d}: {why}; read up to there").as_str()),
            "{}",
            r.stderr
        );
        // The same record alone: nothing before it.
        let mut v = mcap_start();
        let at = v.len();
        v.push(0x05);
        v.extend_from_slice(&len.to_le_bytes());
        let file = write(dir.path(), "alone.mcap", &v);
        let d = file.display();
        let r = run(pipebot(&bus).arg("replay").arg(&file));
        assert_refused(
            &r,
            2,
            &[
                &format!(
                    "pipebot: {d}: damaged at byte {at}: a record of {len} bytes, more than the 134217728 a record may have; read up to there"
                ),
                &format!(
                    "pipebot: {d}: no pipebot samples to replay (the recording holds no messages)"
                ),
            ],
        );
    }
}

#[test]
fn a_panel_holding_0_and_1_7e308_is_drawn_not_hung() {
    let bus = TestBus::new();
    let dir = tempfile::tempdir().unwrap();
    let mut v = mcap_start();
    v.extend(mcap_channel(1, topics::RANGE.name));
    for (i, y) in [0.0, 1.7e308, 0.5, -1.7e308, 1.0].into_iter().enumerate() {
        let t = 1_000_000_000 + i as u64 * 100_000_000;
        v.extend(mcap_message(1, t, &range_json(t, y)));
    }
    v.extend(mcap_record(0x0f, &0u32.to_le_bytes()));
    let file = write(dir.path(), "wide.mcap", &v);
    let png = dir.path().join("wide.png");
    let r = run(pipebot(&bus).arg("plot").arg(&file).arg("-o").arg(&png));
    assert_refused(
        &r,
        0,
        &[&format!(
            "pipebot: warning: {}: 2 values of pipebot/range /range_m beyond ±1e300; not plotted",
            file.display()
        )],
    );
    assert_eq!(
        r.stdout.trim(),
        format!("{}: range (1200×260 px, 0.4 s, 5 samples)", png.display())
    );
    assert!(std::fs::metadata(&png).unwrap().len() > 1000);
}

/// Runs `serve` on `bus` from a thread (ports are bound to their thread) until the returned
/// flag is set; returns once the ports exist.
fn on_bus_thread(
    bus: &TestBus,
    node: &str,
    serve: impl FnOnce(pipebot_bus::Bus, &std::sync::atomic::AtomicBool, std::sync::mpsc::Sender<()>)
    + Send
    + 'static,
) -> (
    std::sync::Arc<std::sync::atomic::AtomicBool>,
    std::thread::JoinHandle<()>,
) {
    let opts = bus.options(node);
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let thread = std::thread::spawn(move || {
        let bus = pipebot_bus::Bus::open(&opts).unwrap();
        serve(bus, &flag, ready_tx);
    });
    ready_rx.recv().unwrap();
    (stop, thread)
}

#[test]
fn a_closed_stdout_ends_the_bus_tools_quietly_with_exit_0() {
    use pipebot_msgs::{ImuSample, MissionAction, MissionReply, MissionRequest, source};
    use std::sync::atomic::Ordering;
    let bus = TestBus::new();
    // A mission server answering Status, and an IMU publisher: `mission status` and `echo`
    // have something to print.
    let server = on_bus_thread(&bus, "fake-navigator", |bus, stop, ready| {
        let mut server = bus
            .server::<MissionRequest, MissionReply>(pipebot_bus::MISSION_SERVICE)
            .unwrap();
        ready.send(()).unwrap();
        while !stop.load(Ordering::Relaxed) {
            server
                .poll(|req| MissionReply {
                    accepted: u8::from(req.action.get() == Some(MissionAction::Status)),
                    ..Default::default()
                })
                .unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
    });
    let imu = on_bus_thread(&bus, "test-imu", |bus, stop, ready| {
        let mut p = bus
            .publisher(&topics::IMU, source::id(source::BMI160, 0))
            .unwrap();
        ready.send(()).unwrap();
        let mut i = 0u64;
        while !stop.load(Ordering::Relaxed) {
            let mut s = ImuSample::default();
            s.header.stamp_ns = 1_000_000_000 + i * 5_000_000;
            p.publish(s).unwrap();
            i += 1;
            std::thread::sleep(Duration::from_millis(1));
        }
    });
    for args in [
        &["mission", "status"][..],
        &["mission", "status", "--json"],
        &["echo", "pipebot/imu"],
        &["echo", "pipebot/imu", "--json"],
    ] {
        let r = run_into_closed_pipe(pipebot(&bus).args(args));
        assert_refused(&r, 0, &[]);
    }
    for (stop, thread) in [server, imu] {
        stop.store(true, Ordering::Relaxed);
        thread.join().unwrap();
    }
}
