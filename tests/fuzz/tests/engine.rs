//! The harness itself: it must count a panic, an input over its allocation bound and a slow
//! input as failures, and its mutators must find the `mcap` crate's overflow found by the
//! bad-input review (the reader `pipebot replay` used before `mcap_in`).

use std::time::Duration;

use pipebot_fuzz::engine::{Features, Settings, Target, run};
use pipebot_fuzz::mutate::Rng;
use pipebot_fuzz::targets::mcap::{mutate_mcap, sample_recording};

/// A parser with planted faults: a panic on byte 0x42, 1 MiB held for byte 0x43, 1.1 s of
/// sleep for the input "slow".
struct Planted;

impl Target for Planted {
    fn name(&self) -> &'static str {
        "planted"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        vec![b"slow".to_vec(), b"abc".to_vec()]
    }
    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        features.add("len", input.len() as u64);
        if input == b"slow" {
            std::thread::sleep(Duration::from_millis(1100));
        }
        if input.contains(&0x42) {
            let v: Vec<u8> = Vec::new();
            let _ = v[input.len()];
        }
        if input.contains(&0x43) {
            let held = vec![1u8; 1 << 20];
            std::hint::black_box(&held);
        }
        Ok(())
    }
    fn alloc_bound(&self, len: usize) -> usize {
        4096 + len
    }
}

#[test]
fn planted_faults_are_counted() {
    let mut settings = Settings::ci(20_000);
    settings.corpus_dir = None;
    settings.out_dir =
        std::env::temp_dir().join(format!("pipebot-fuzz-engine-{}", std::process::id()));
    let report = run(&mut Planted, &settings);
    let _ = std::fs::remove_dir_all(&settings.out_dir);
    println!("{report}");
    assert!(report.panics > 0, "{report}");
    assert!(report.over_bound > 0, "{report}");
    assert!(report.peak_alloc.0 >= 1 << 20, "{report}");
    assert!(report.slow >= 1, "{report}");
    assert!(
        report
            .failures
            .iter()
            .any(|f| f.kind == "panic" && f.message.contains("index out of bounds"))
    );
}

/// `mcap::MessageStream`, the reader `pipebot replay` used before the shared bounded one.
struct OldReplayReader;

impl Target for OldReplayReader {
    fn name(&self) -> &'static str {
        "mcap-0.26-message-stream"
    }
    fn seeds(&self) -> Vec<Vec<u8>> {
        vec![sample_recording(true, true), sample_recording(false, true)]
    }
    fn max_len(&self) -> usize {
        256 * 1024
    }
    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, _dict: &[Vec<u8>]) -> bool {
        mutate_mcap(rng, data)
    }
    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        let Ok(stream) = mcap::MessageStream::new(input) else {
            features.add("open", 0);
            return Ok(());
        };
        for m in stream {
            if let Err(e) = m {
                features.add_text("err", &e.to_string());
                break;
            }
        }
        Ok(())
    }
    fn alloc_bound(&self, len: usize) -> usize {
        (1 << 20) + 16 * len
    }
}

#[test]
fn finds_the_mcap_crate_overflow() {
    let mut settings = Settings::ci(5_000);
    settings.corpus_dir = None;
    settings.out_dir =
        std::env::temp_dir().join(format!("pipebot-fuzz-mcap-{}", std::process::id()));
    let report = run(&mut OldReplayReader, &settings);
    let _ = std::fs::remove_dir_all(&settings.out_dir);
    println!("{report}");
    assert!(
        report.panics > 0,
        "the mutators no longer reach the mcap crate's overflow\n{report}"
    );
    assert!(
        report.over_bound > 0,
        "nor its allocation of a record's claimed length\n{report}"
    );
}
