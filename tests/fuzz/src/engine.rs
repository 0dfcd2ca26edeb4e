//! The fuzzing loop: pick a corpus entry, mutate it, run the parser on it with panics caught,
//! its time and its allocation measured; keep the input when it showed new behaviour.

use std::collections::HashSet;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Once};
use std::time::{Duration, Instant};

use crate::alloc;
use crate::mutate::{Rng, byte_level};

/// The most behaviour features one input may report (more are dropped).
pub const MAX_FEATURES: usize = 64;

/// One mutated input in this many is grown to the target's [`Target::grow_to`].
pub const GROW_ONE_IN: usize = 1000;

/// An input slower than this is a failure (the target: "0 inputs that take over 1 s").
pub const SLOW_INPUT: Duration = Duration::from_secs(1);

/// An input still running after this long is a hang: the process saves it and aborts.
pub const HANG_ABORT: Duration = Duration::from_secs(20);

/// What one input made the parser do, as hashes: the error kind and its normalised message,
/// the message types decoded, the warnings given. New ones make the input join the corpus.
#[derive(Debug)]
pub struct Features {
    items: [u64; MAX_FEATURES],
    len: usize,
}

impl Default for Features {
    fn default() -> Self {
        Self {
            items: [0; MAX_FEATURES],
            len: 0,
        }
    }
}

const FNV_OFFSET: u64 = 0xCBF2_9CE4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01B3;

fn fnv(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(FNV_PRIME);
    }
    h
}

impl Features {
    /// Adds a feature identified by `tag` and a number.
    pub fn add(&mut self, tag: &str, n: u64) {
        self.push(fnv(fnv(FNV_OFFSET, tag.as_bytes()), &n.to_le_bytes()));
    }

    /// Adds a feature from a diagnostic text, normalised so that only its shape counts:
    /// digit runs and quoted or back-quoted contents are collapsed, at most 96 bytes are read.
    /// "unknown key `foo` at line 3" and "unknown key `bar` at line 9" are one feature.
    pub fn add_text(&mut self, tag: &str, text: &str) {
        let mut h = fnv(FNV_OFFSET, tag.as_bytes());
        let mut in_quote: Option<u8> = None;
        let mut escaped = false;
        let mut last_digit = false;
        for &b in text.as_bytes().iter().take(96) {
            if let Some(q) = in_quote {
                // `{:?}`-quoted text escapes its quotes: `"a\"b"` is one quoted value.
                if escaped {
                    escaped = false;
                } else if b == b'\\' {
                    escaped = true;
                } else if b == q {
                    in_quote = None;
                    h = fnv(h, &[q]);
                }
                continue;
            }
            match b {
                b'"' | b'`' => {
                    in_quote = Some(b);
                    h = fnv(h, &[b]);
                }
                b'0'..=b'9' => {
                    if !last_digit {
                        h = fnv(h, b"#");
                    }
                }
                _ => h = fnv(h, &[b]),
            }
            last_digit = b.is_ascii_digit();
        }
        self.push(h);
    }

    fn push(&mut self, h: u64) {
        if let Some(slot) = self.items.get_mut(self.len) {
            *slot = h;
            self.len += 1;
        }
    }

    fn clear(&mut self) {
        self.len = 0;
    }

    fn as_slice(&self) -> &[u64] {
        &self.items[..self.len]
    }
}

/// A parser under test, with its seeds, its mutators and its documented allocation bound.
pub trait Target {
    /// Short name (`wire`, `config-env`, …), used in reports and file names.
    fn name(&self) -> &'static str;

    /// The starting corpus: real inputs of the project.
    fn seeds(&self) -> Vec<Vec<u8>>;

    /// Tokens of the input's format for the byte-level mutator to insert.
    fn dictionary(&self) -> Vec<Vec<u8>> {
        Vec::new()
    }

    /// Longest input the mutators produce, bytes.
    fn max_len(&self) -> usize {
        64 * 1024
    }

    /// The largest input the parser may be handed (its file's size limit, say): one input in
    /// [`GROW_ONE_IN`] is grown to it by repeating a line (with its key numbered, so that
    /// the keys differ) or a range. 0: never. Grown inputs do not join the corpus.
    fn grow_to(&self) -> usize {
        0
    }

    /// A format-aware mutation of `data`; false when it did nothing (a byte-level one is
    /// applied instead).
    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, dict: &[Vec<u8>]) -> bool {
        let _ = (rng, data, dict);
        false
    }

    /// Runs the parser on `input`, recording what it did in `features`. `Err` names a broken
    /// invariant (a NaN taken into a configuration, a decoded frame that does not re-encode
    /// to itself, a multi-line error); a panic is caught by the caller.
    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String>;

    /// Most bytes the parser may hold at once for an input of `len` bytes (heap, above what
    /// was held before the input), the bound documented in docs/fuzzing.md.
    fn alloc_bound(&self, len: usize) -> usize;
}

/// How a run is set up.
#[derive(Debug, Clone)]
pub struct Settings {
    /// Inputs to run (seeds included).
    pub inputs: u64,
    /// Seed of the mutation's random generator.
    pub seed: u64,
    /// Where failing inputs are saved (one file each).
    pub out_dir: PathBuf,
    /// Extra seed files (regression inputs), read when present.
    pub corpus_dir: Option<PathBuf>,
    /// Keep at most this many corpus entries.
    pub max_corpus: usize,
}

impl Settings {
    /// The CI run: `inputs` inputs, a fixed seed (reproducible), failures under
    /// `target/fuzz-failures`, the committed regression inputs of `tests/fuzz/regressions`.
    pub fn ci(inputs: u64) -> Self {
        let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
        Self {
            inputs,
            seed: 18,
            out_dir: manifest.join("../../target/fuzz-failures"),
            corpus_dir: Some(manifest.join("regressions")),
            max_corpus: 4096,
        }
    }
}

/// One failing input.
#[derive(Debug, Clone)]
pub struct Failure {
    /// `panic`, `slow`, `alloc` or `invariant`.
    pub kind: &'static str,
    /// What happened.
    pub message: String,
    /// Where the input was saved.
    pub saved: PathBuf,
}

/// What a run found and measured.
#[derive(Debug, Clone)]
pub struct Report {
    /// The target's name.
    pub target: &'static str,
    /// Inputs run.
    pub inputs: u64,
    /// Wall time of the run.
    pub elapsed: Duration,
    /// Corpus entries at the start (seeds) and at the end.
    pub seeds: usize,
    /// Corpus entries at the end.
    pub corpus: usize,
    /// Distinct behaviour features seen.
    pub features: usize,
    /// Panics caught.
    pub panics: u64,
    /// Inputs slower than [`SLOW_INPUT`].
    pub slow: u64,
    /// Inputs whose allocation peak exceeded the bound.
    pub over_bound: u64,
    /// Broken invariants.
    pub invariants: u64,
    /// The slowest input's time.
    pub slowest: Duration,
    /// The largest allocation peak, bytes, and the length of its input.
    pub peak_alloc: (usize, usize),
    /// The largest peak relative to the bound, in per cent, with its peak and input length.
    pub peak_of_bound_pct: (f64, usize, usize),
    /// The first failure of each shape (at most 20 kept), each with the saved input.
    pub failures: Vec<Failure>,
}

impl Report {
    /// Failures of any kind.
    pub fn failed(&self) -> u64 {
        self.panics + self.slow + self.over_bound + self.invariants
    }

    /// Inputs per second.
    pub fn rate(&self) -> f64 {
        self.inputs as f64 / self.elapsed.as_secs_f64().max(1e-9)
    }
}

impl std::fmt::Display for Report {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "fuzz {}: {} inputs in {:.1} s ({:.0}/s, {:.0} µs each); corpus {} -> {}, {} features; \
             {} panics, {} slow (> 1 s), {} over the allocation bound, {} broken invariants; \
             slowest {:.1} ms; peak allocation {} B (input {} B); closest to the bound {:.1} % \
             ({} B for an input of {} B)",
            self.target,
            self.inputs,
            self.elapsed.as_secs_f64(),
            self.rate(),
            1e6 / self.rate(),
            self.seeds,
            self.corpus,
            self.features,
            self.panics,
            self.slow,
            self.over_bound,
            self.invariants,
            self.slowest.as_secs_f64() * 1e3,
            self.peak_alloc.0,
            self.peak_alloc.1,
            self.peak_of_bound_pct.0,
            self.peak_of_bound_pct.1,
            self.peak_of_bound_pct.2,
        )?;
        for fl in &self.failures {
            writeln!(
                f,
                "  {}: {} (input saved as {})",
                fl.kind,
                fl.message,
                fl.saved.display()
            )?;
        }
        Ok(())
    }
}

thread_local! {
    static PANIC_MESSAGE: std::cell::RefCell<Option<String>> = const { std::cell::RefCell::new(None) };
    static QUIET_PANICS: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// A panic hook that records the message and location of a panic on a fuzzing thread (and
/// prints nothing there), and leaves other threads' panics to the previous hook.
fn install_panic_hook() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if QUIET_PANICS.with(std::cell::Cell::get) {
                let payload = info
                    .payload()
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| info.payload().downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "(non-string panic payload)".to_owned());
                let at = info
                    .location()
                    .map(|l| format!(" at {}:{}", l.file(), l.line()))
                    .unwrap_or_default();
                PANIC_MESSAGE.with(|m| *m.borrow_mut() = Some(format!("{payload}{at}")));
            } else {
                previous(info);
            }
        }));
    });
}

/// The input being run and since when, for the hang watchdog.
struct Current {
    started_ns: AtomicU64,
    input: Mutex<Vec<u8>>,
}

/// Grows `input` to about `to` bytes: a line repeated with the key before its `=` numbered
/// (`k = 1` becomes `k0 = 1`, `k1 = 1`, …), or a range of bytes repeated.
fn grow(rng: &mut Rng, input: &mut Vec<u8>, to: usize) {
    if input.is_empty() {
        input.push(b'\n');
    }
    let start = rng.below(input.len());
    let line_start = input[..start]
        .iter()
        .rposition(|&b| b == b'\n')
        .map_or(0, |i| i + 1);
    let line_end = input[start..]
        .iter()
        .position(|&b| b == b'\n')
        .map_or(input.len(), |i| start + i + 1);
    let line = input[line_start..line_end].to_vec();
    let eq = line.iter().position(|&b| b == b'=');
    let mut extra = Vec::with_capacity(to.saturating_sub(input.len()));
    let numbered = eq.filter(|_| !rng.one_in(4));
    let mut i = 0u64;
    while input.len() + extra.len() < to {
        match numbered {
            Some(eq) => {
                let key = line[..eq].trim_ascii_end();
                extra.extend_from_slice(key);
                extra.extend_from_slice(i.to_string().as_bytes());
                extra.extend_from_slice(&line[key.len()..]);
                if !line.ends_with(b"\n") {
                    extra.push(b'\n');
                }
            }
            None => extra.extend_from_slice(&line),
        }
        i += 1;
    }
    // Whole lines only: a line cut in the middle would end most texts in a syntax error.
    let room = to.saturating_sub(input.len());
    let keep = match extra[..room.min(extra.len())]
        .iter()
        .rposition(|&b| b == b'\n')
    {
        Some(i) if numbered.is_some() => i + 1,
        _ => room.min(extra.len()),
    };
    extra.truncate(keep);
    input.splice(line_end..line_end, extra);
}

fn save(out_dir: &Path, target: &str, kind: &str, input: &[u8]) -> PathBuf {
    let dir = out_dir.join(target);
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join(format!("{kind}-{:016x}.bin", fnv(FNV_OFFSET, input)));
    let _ = std::fs::write(&path, input);
    path
}

/// Runs `target` on its seeds and then mutated inputs until `settings.inputs` inputs ran.
pub fn run(target: &mut dyn Target, settings: &Settings) -> Report {
    install_panic_hook();
    let name = target.name();
    let mut corpus: Vec<Vec<u8>> = target.seeds();
    if let Some(dir) = &settings.corpus_dir
        && let Ok(entries) = std::fs::read_dir(dir.join(name))
    {
        let mut files: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
        files.sort();
        corpus.extend(files.iter().filter_map(|p| std::fs::read(p).ok()));
    }
    let seeds = corpus.len();
    let dict = target.dictionary();
    let max_len = target.max_len();
    let mut rng = Rng::new(settings.seed ^ fnv(FNV_OFFSET, name.as_bytes()));
    let mut seen: HashSet<u64> = HashSet::new();
    let mut features = Features::default();

    let epoch = Instant::now();
    let current = Arc::new(Current {
        started_ns: AtomicU64::new(0),
        input: Mutex::new(Vec::with_capacity(max_len + 64)),
    });
    let done = Arc::new(AtomicBool::new(false));
    let watchdog = {
        let current = Arc::clone(&current);
        let done = Arc::clone(&done);
        let out_dir = settings.out_dir.clone();
        std::thread::Builder::new()
            .name(format!("fuzz-{name}-watchdog"))
            .spawn(move || {
                while !done.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(200));
                    let started = current.started_ns.load(Ordering::Relaxed);
                    if started == 0 {
                        continue;
                    }
                    let now = epoch.elapsed().as_nanos() as u64;
                    if now.saturating_sub(started) > HANG_ABORT.as_nanos() as u64 {
                        let input = current.input.lock().map(|i| i.clone()).unwrap_or_default();
                        let path = save(&out_dir, name, "hang", &input);
                        eprintln!(
                            "fuzz {name}: an input has run for over {} s: a hang; saved as {}; \
                             aborting",
                            HANG_ABORT.as_secs(),
                            path.display()
                        );
                        std::process::abort();
                    }
                }
            })
            .expect("the watchdog thread starts")
    };

    let mut report = Report {
        target: name,
        inputs: 0,
        elapsed: Duration::ZERO,
        seeds,
        corpus: 0,
        features: 0,
        panics: 0,
        slow: 0,
        over_bound: 0,
        invariants: 0,
        slowest: Duration::ZERO,
        peak_alloc: (0, 0),
        peak_of_bound_pct: (0.0, 0, 0),
        failures: Vec::new(),
    };
    let mut input: Vec<u8> = Vec::with_capacity(max_len + 64);
    let mut shapes: HashSet<u64> = HashSet::new();
    let t0 = Instant::now();
    for n in 0..settings.inputs {
        input.clear();
        if (n as usize) < seeds {
            input.extend_from_slice(&corpus[n as usize]);
        } else {
            input.extend_from_slice(&corpus[rng.below(corpus.len())]);
            let other = corpus[rng.below(corpus.len())].clone();
            for _ in 0..1 + rng.below(4) {
                if rng.one_in(3) || !target.mutate(&mut rng, &mut input, &dict) {
                    byte_level(&mut rng, &mut input, &other, &dict, max_len);
                }
            }
            let grow_to = target.grow_to();
            if grow_to > 0 && rng.one_in(GROW_ONE_IN) {
                grow(&mut rng, &mut input, grow_to);
            }
        }
        if let Ok(mut c) = current.input.lock() {
            c.clear();
            c.extend_from_slice(&input);
        }
        features.clear();
        current
            .started_ns
            .store(epoch.elapsed().as_nanos() as u64 | 1, Ordering::Relaxed);
        let started = Instant::now();
        let baseline = alloc::start();
        QUIET_PANICS.with(|q| q.set(true));
        let outcome = catch_unwind(AssertUnwindSafe(|| target.run(&input, &mut features)));
        QUIET_PANICS.with(|q| q.set(false));
        let peak = alloc::peak_since(baseline);
        let took = started.elapsed();
        current.started_ns.store(0, Ordering::Relaxed);
        report.inputs += 1;

        let mut fail = |report: &mut Report, kind: &'static str, message: String| {
            // One saved input per failure shape (kind and message with numbers collapsed).
            let mut shape = Features::default();
            shape.add_text(kind, &message);
            if report.failures.len() < 20 && shapes.insert(shape.as_slice()[0]) {
                let saved = save(&settings.out_dir, name, kind, &input);
                report.failures.push(Failure {
                    kind,
                    message,
                    saved,
                });
            }
        };
        match outcome {
            Ok(Ok(())) => {}
            Ok(Err(broken)) => {
                report.invariants += 1;
                fail(&mut report, "invariant", broken);
            }
            Err(_) => {
                report.panics += 1;
                let message = PANIC_MESSAGE
                    .with(|m| m.borrow_mut().take())
                    .unwrap_or_else(|| "panic".to_owned());
                fail(&mut report, "panic", message);
            }
        }
        if took > report.slowest {
            report.slowest = took;
        }
        if took > SLOW_INPUT {
            report.slow += 1;
            fail(
                &mut report,
                "slow",
                format!(
                    "{:.2} s for an input of {} B",
                    took.as_secs_f64(),
                    input.len()
                ),
            );
        }
        if peak > report.peak_alloc.0 {
            report.peak_alloc = (peak, input.len());
        }
        let bound = target.alloc_bound(input.len());
        let pct = 100.0 * peak as f64 / bound.max(1) as f64;
        if pct > report.peak_of_bound_pct.0 {
            report.peak_of_bound_pct = (pct, peak, input.len());
        }
        if peak > bound {
            report.over_bound += 1;
            fail(
                &mut report,
                "alloc",
                format!(
                    "{peak} B allocated at once for an input of {} B (bound {bound} B)",
                    input.len()
                ),
            );
        }
        let mut new = false;
        for &f in features.as_slice() {
            new |= seen.insert(f);
        }
        if new && (n as usize) >= seeds && input.len() <= max_len {
            if corpus.len() < settings.max_corpus {
                corpus.push(input.clone());
            } else {
                let i = seeds + rng.below(corpus.len() - seeds);
                corpus[i] = input.clone();
            }
        }
    }
    report.elapsed = t0.elapsed();
    report.corpus = corpus.len();
    report.features = seen.len();
    done.store(true, Ordering::Relaxed);
    let _ = watchdog.join();
    report
}
