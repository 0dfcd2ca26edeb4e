//! `pipebot resim`: a recorded real-time mission's poses are reproduced
//! by the localizer re-simulated in lockstep, bit for bit, and one altered input makes the
//! re-simulation part at that input's stamp or after it.
//!
//! The mission is the whole daemon against the virtual MCU (`pipebot run --sim --record`) on
//! the short network of `schema_valid.rs`: a straight, a 90° bend with a dwell, a straight, a
//! dwell at B (about 20 s of mission).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use pipebot::mcap_in::{self, Item};
use pipebot_msgs::topics;
use pipebot_system_tests::procs::Daemon;
use pipebot_system_tests::{KeepOnFailure, TestBus};
use serde_json::Value;

/// The simulated network: travel, a steered bend with a dwell, travel, a dwell at B.
const NETWORK: &str = r#"
version = 1
name = "resim check"
diameter_m = 0.3556

[[segment]]
kind = "straight"
length_m = 1.2
inclination_deg = 0.0
flow_m_s = -0.2

[[segment]]
kind = "bend"
angle_deg = 90
radius_d = 1.5
turn = "left"
dwell_s = 2

[[segment]]
kind = "straight"
length_m = 1.0
inclination_deg = 0.0
flow_m_s = -0.1

[end]
cap_after_m = 0.0
dwell_s = 1
"#;

fn resim(file: &Path, network: &Path) -> Output {
    resim_on(file, Some(network))
}

/// `pipebot resim FILE [--network ROUTE]`.
fn resim_on(file: &Path, network: Option<&Path>) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pipebot"))
        .env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .arg("resim")
        .arg(file)
        .args(
            network
                .iter()
                .flat_map(|n| [std::ffi::OsStr::new("--network"), n.as_os_str()]),
        )
        .output()
        .unwrap()
}

/// Records a mission to `recording` on `network` (`None`: the built-in default network).
fn record_mission(dir: &Path, network: Option<&Path>, recording: &Path) {
    let bus = TestBus::new();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pipebot"));
    cmd.env("PIPEBOT_CONFIG", "")
        .env_remove("RUST_LOG")
        .envs(bus.pipebot_env())
        .args(["run", "--sim"])
        .args(
            network
                .iter()
                .flat_map(|n| [std::ffi::OsStr::new("--network"), n.as_os_str()]),
        )
        .arg("--record")
        .arg(recording);
    let mut daemon = Daemon::spawn("run-sim", cmd, dir);
    // The mission ends by itself at B.
    let status = daemon.wait_exit(Duration::from_secs(300));
    let stdout = std::fs::read_to_string(dir.join("run-sim.stdout")).unwrap();
    assert!(
        status.success() && stdout.contains("mission reached B"),
        "run --sim failed ({status:?}):\n{stdout}\n{}",
        daemon.stderr()
    );
}

/// Copies the recording `from` to `to` (uncompressed, through the `mcap` crate's writer);
/// each message for which `alter` returns (stamp, field, number) gets that field's number
/// (its first occurrence in the text) replaced (the rest of the text as written); returns
/// the first such message's stamp.
fn rewrite(
    from: &Path,
    to: &Path,
    mut alter: impl FnMut(&str, &Value) -> Option<(u64, &'static str, String)>,
) -> Option<u64> {
    let mut channels: Vec<(u16, String, String)> = Vec::new();
    let mut messages: Vec<(u16, u64, Vec<u8>)> = Vec::new();
    let mut metadata: Vec<(String, BTreeMap<String, String>)> = Vec::new();
    let scan = mcap_in::read_file(from, |item| match item {
        Item::Channel {
            id,
            topic,
            message_encoding,
        } => channels.push((id, topic.to_owned(), message_encoding.to_owned())),
        Item::Message {
            channel_id,
            log_time,
            data,
        } => messages.push((channel_id, log_time, data.to_vec())),
        Item::Metadata { name, entries } => metadata.push((
            name.to_owned(),
            entries
                .iter()
                .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
                .collect(),
        )),
    })
    .unwrap();
    assert_eq!(scan.end, mcap_in::End::Complete);
    let out = std::io::BufWriter::new(std::fs::File::create(to).unwrap());
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .create(out)
        .unwrap();
    let mut ids = HashMap::new();
    let mut names = HashMap::new();
    for (id, topic, enc) in &channels {
        ids.insert(*id, w.add_channel(0, topic, enc, &BTreeMap::new()).unwrap());
        names.insert(*id, topic.clone());
    }
    let mut altered = None;
    for (seq, (ch, log_time, data)) in messages.iter().enumerate() {
        let mut data = data.clone();
        let v: Value = serde_json::from_slice(&data).unwrap();
        if let Some((stamp, field, number)) = alter(&names[ch], &v) {
            let text = String::from_utf8(data).unwrap();
            let key = format!("\"{field}\":");
            let at = text.find(&key).unwrap() + key.len();
            let end = at + text[at..].find([',', '}']).unwrap();
            data = format!("{}{number}{}", &text[..at], &text[end..]).into_bytes();
            altered.get_or_insert(stamp);
        }
        let header = mcap::records::MessageHeader {
            channel_id: ids[ch],
            sequence: seq as u32,
            log_time: *log_time,
            publish_time: *log_time,
        };
        w.write_to_known_channel(&header, &data).unwrap();
    }
    for (name, entries) in metadata {
        w.write_metadata(&mcap::records::Metadata {
            name,
            metadata: entries,
        })
        .unwrap();
    }
    w.finish().unwrap();
    altered
}

/// The navigator line's ((identical, recorded) commands, (identical, recorded) statuses).
fn navigator_counts(said: &str) -> ((u64, u64), (u64, u64)) {
    let line = said
        .lines()
        .find(|l| l.starts_with("navigator: ") && l.contains(" commands, "))
        .unwrap_or_else(|| panic!("no navigator line in: {said}"));
    let n: Vec<u64> = line
        .split([' ', ','])
        .filter_map(|w| w.parse().ok())
        .collect();
    ((n[0], n[1]), (n[2], n[3]))
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

#[test]
fn a_recorded_mission_re_simulates_identically_and_an_altered_echo_diverges() {
    let dir = tempfile::tempdir().unwrap();
    let network = dir.path().join("network.toml");
    std::fs::write(&network, NETWORK).unwrap();
    let recording = dir.path().join("mission.mcap");
    let _keep = KeepOnFailure::new(
        &recording,
        Some(&network),
        Path::new(env!("CARGO_TARGET_TMPDIR")),
        "resim-short",
    );
    record_mission(dir.path(), Some(&network), &recording);

    // The recording itself: every pose reproduced.
    let out = resim(&recording, &network);
    let said = text(&out);
    println!("{said}");
    assert_eq!(out.status.code(), Some(0), "{said}");
    assert!(said.contains("identical"), "{said}");
    let counts: Vec<u64> = said
        .split_whitespace()
        .take(5)
        .filter_map(|w| w.parse().ok())
        .collect();
    // "FILE: N of N poses identical": a real mission's poses, all of them.
    assert!(
        counts.len() == 2 && counts[0] == counts[1] && counts[0] > 200,
        "{said}"
    );
    // The navigator on those poses: every command and status, both stops' measure events.
    let (commands, statuses) = navigator_counts(&said);
    assert!(
        commands.0 == commands.1 && commands.0 > 200 && statuses.0 == statuses.1,
        "{said}"
    );
    assert!(
        said.contains("navigator: identical") && said.contains(", 4 measure events identical"),
        "{said}"
    );

    // A copy through another writer, unaltered, still identical (the copy is faithful).
    let copy = dir.path().join("copy.mcap");
    assert_eq!(rewrite(&recording, &copy, |_, _| None), None);
    let out = resim(&copy, &network);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out));

    // One echo, in the middle of the mission, read 0.3 m longer.
    let mut valid_echoes = 0;
    let altered = dir.path().join("altered.mcap");
    let stamp = rewrite(&recording, &altered, |topic, v: &Value| {
        if topic != topics::RANGE.name || !v["range_m"].is_f64() {
            return None;
        }
        valid_echoes += 1;
        if valid_echoes != 40 {
            return None;
        }
        // To the millimetre: a number an f32 writes back as the same text (the re-simulation
        // takes only messages it reads exactly).
        let longer = ((v["range_m"].as_f64().unwrap() + 0.3) * 1000.0).round() / 1000.0;
        Some((
            v["header"]["stamp_ns"].as_u64().unwrap(),
            "range_m",
            format!("{longer}"),
        ))
    })
    .expect("an echo to alter");
    let out = resim(&altered, &network);
    let said = text(&out);
    println!("altered echo at {stamp} ns: {said}");
    assert_eq!(out.status.code(), Some(1), "{said}");
    assert!(
        !said.contains("undecodable"),
        "the altered echo was not read: {said}"
    );
    let at: u64 = said
        .split("stamp ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no divergence stamp in: {said}"));
    assert!(
        said.contains("first divergence: pipebot/pose") && at >= stamp,
        "diverged at {at} ns, before the altered echo at {stamp} ns: {said}"
    );
    // At the first pose after the echo: the poses before it were reproduced.
    assert!(at - stamp < 100_000_000, "diverged only at {at} ns: {said}");

    // One pose in the middle of the mission half a metre further on: the navigator's commands
    // part there (the localizer's re-simulation parts at that pose too).
    let mut n_poses = 0;
    let moved = dir.path().join("moved-pose.mcap");
    let stamp = rewrite(&recording, &moved, |topic, v: &Value| {
        if topic != topics::POSE.name {
            return None;
        }
        n_poses += 1;
        if n_poses != counts[0] / 3 {
            return None;
        }
        let further = ((v["arc_length_m"].as_f64().unwrap() + 0.5) * 1e6).round() / 1e6;
        Some((
            v["header"]["stamp_ns"].as_u64().unwrap(),
            "arc_length_m",
            format!("{further}"),
        ))
    })
    .expect("a pose to alter");
    let out = resim(&moved, &network);
    let said = text(&out);
    println!("pose moved at {stamp} ns: {said}");
    assert_eq!(out.status.code(), Some(1), "{said}");
    let nav_at: u64 = said
        .split("first divergence: pipebot/nav #")
        .nth(1)
        .and_then(|s| s.split("stamp ").nth(1))
        .and_then(|s| s.split_whitespace().next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no navigator divergence in: {said}"));
    assert!(
        nav_at >= stamp && nav_at - stamp < 100_000_000,
        "the navigator parted at {nav_at} ns, the pose moved at {stamp} ns: {said}"
    );

    // Every controller status stamped 15 ms earlier than it was (a slower link: its IMU
    // sample's stamp further before its publication): the latest stamped before a step is
    // then often one the daemon had not read yet; still identical (where the difference
    // decides a step, the search finds the one it had: `cargo test -p pipebot --lib
    // resim::navigator` makes such a step).
    let shifted = dir.path().join("late-status.mcap");
    rewrite(&recording, &shifted, |topic, v: &Value| {
        (topic == topics::CONTROLLER_STATUS.name).then(|| {
            let t = v["header"]["stamp_ns"].as_u64().unwrap();
            (t, "stamp_ns", (t - 15_000_000).to_string())
        })
    })
    .expect("controller statuses");
    let out = resim(&shifted, &network);
    let said = text(&out);
    println!("controller statuses stamped 15 ms early: {said}");
    assert_eq!(out.status.code(), Some(0), "{said}");

    // Re-simulated on another route (the default network): no start reproduces the first
    // pose, and the report says what to look at.
    let out = resim_on(&recording, None);
    let said = text(&out);
    assert_eq!(out.status.code(), Some(1), "{said}");
    assert!(
        said.contains("pipebot/pose #0") && said.contains("another route (--network)"),
        "{said}"
    );

    // An MCAP file without the recorder's configuration: exit 2, said.
    let bare = dir.path().join("bare.mcap");
    let out = std::io::BufWriter::new(std::fs::File::create(&bare).unwrap());
    mcap::WriteOptions::new()
        .compression(None)
        .create(out)
        .unwrap()
        .finish()
        .unwrap();
    let out = resim(&bare, &network);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(
        text(&out).contains("bare.mcap: no recorded configuration"),
        "{}",
        text(&out)
    );
    // Not a regular file: exit 2.
    let out = resim(Path::new("/dev/zero"), &network);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));

    // Not a recording: exit 2, the file named.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file at all").unwrap();
    let out = resim(&junk, &network);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
    assert!(text(&out).contains("junk.mcap"), "{}", text(&out));
}

/// The whole default mission (about 90 s of `run --sim`, six stops, bends and tees, blind
/// stops): every pose reproduced, including where a no-echo update in an open pipe makes two
/// step histories reproduce a pose alike (resim takes the step again when a later pose
/// parts). Over a minute, so only with `--ignored`.
#[test]
#[ignore]
fn the_default_mission_re_simulates_identically() {
    let dir = tempfile::tempdir().unwrap();
    let recording = dir.path().join("default.mcap");
    let _keep = KeepOnFailure::new(
        &recording,
        None,
        Path::new(env!("CARGO_TARGET_TMPDIR")),
        "resim-default",
    );
    record_mission(dir.path(), None, &recording);
    let out = resim_on(&recording, None);
    let said = text(&out);
    println!("{said}");
    assert_eq!(out.status.code(), Some(0), "{said}");
    assert!(said.contains("identical"), "{said}");
}
