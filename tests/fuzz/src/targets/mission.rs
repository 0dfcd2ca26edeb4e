//! Mission requests as the navigator's service receives them from the bus: 280-byte
//! `MissionRequest` samples written by any process (so any bytes), each carried out on a
//! real `Navigator`: the action code, the speed, and for a start the route file it names,
//! read within the route crate's limits.
//!
//! The service itself needs a bus; this target runs what it does per request without one:
//! `check_request` checks every field (a refusal must be one line that fits the reply's 104
//! bytes; what it passes must be within its documented bounds), a start reads the file with
//! `RouteMap::load` and starts the navigator at the requested speed (which checks the route
//! against the robot), pause, resume and abort go to the navigator. Route paths are looked up by file name in a scratch
//! directory that holds the shipped maps and hostile files (a FIFO without a writer, a
//! directory, `/dev/zero` behind a symlink, a file over the size limit, a map of too many
//! segments, a broken map), so that no input reaches outside it.

use std::path::{Path, PathBuf};

use pipebot_config::Config;
use pipebot_msgs::{MissionAction, MissionRequest};
use pipebot_navigator::{CheckedRequest, MAX_REQUEST_SPEED_M_S, Navigator, check_request};
use pipebot_route::{MAX_ROUTE_BYTES, MAX_SEGMENTS, RouteMap};

use crate::engine::{Features, Target};
use crate::mutate::{INTERESTING_FLOATS, Rng};
use crate::targets::route::{DEPLOY_ROUTES, ROUTE_ALLOC_BASE, ROUTE_ALLOC_PER_BYTE};

/// Bytes of one request on the bus.
pub const REQUEST_LEN: usize = std::mem::size_of::<MissionRequest>();

const SPEED_AT: usize = std::mem::offset_of!(MissionRequest, speed_m_s);
const ACTION_AT: usize = std::mem::offset_of!(MissionRequest, action);
const PATH_AT: usize = std::mem::offset_of!(MissionRequest, route_path);

/// Bytes of the reply's message, which carries a refusal.
pub const REPLY_MESSAGE_LEN: usize = 104;

/// Most requests one input carries.
pub const MAX_REQUESTS: usize = 16;

/// The files of the scratch directory, by name.
const FILES: &[&str] = &[
    "default.toml",
    "fig14.toml",
    "lab-straight.toml",
    "fifo.toml",
    "dir.toml",
    "zero.toml",
    "big.toml",
    "many.toml",
    "broken.toml",
    "missing.toml",
];

/// A request read from the bytes a foreign process wrote (shorter input is zero-padded).
pub fn request_from_bytes(bytes: &[u8]) -> MissionRequest {
    let mut buf = [0u8; REQUEST_LEN];
    let n = bytes.len().min(REQUEST_LEN);
    buf[..n].copy_from_slice(&bytes[..n]);
    #[allow(unsafe_code)]
    // SAFETY: `MissionRequest` is `#[repr(C)]` and made of integers, an f64, one-byte codes and
    // byte arrays (`FixedStr` is `[u8; N]`), so every bit pattern of its size is a valid value;
    // that is what the bus hands the navigator from another process. `buf` has exactly its
    // size and `read_unaligned` needs no alignment.
    unsafe {
        std::ptr::read_unaligned(buf.as_ptr().cast::<MissionRequest>())
    }
}

/// The bytes of `req` as they travel on the bus.
pub fn request_bytes(action: MissionAction, speed_m_s: f64, path: &str) -> Vec<u8> {
    let mut b = vec![0u8; REQUEST_LEN];
    b[SPEED_AT..SPEED_AT + 8].copy_from_slice(&speed_m_s.to_le_bytes());
    b[ACTION_AT] = action as u8;
    let p = path.as_bytes();
    let n = p.len().min(REQUEST_LEN - PATH_AT);
    b[PATH_AT..PATH_AT + n].copy_from_slice(&p[..n]);
    b
}

/// The mission-request target.
#[derive(Debug)]
pub struct Mission {
    dir: PathBuf,
    config: Config,
}

impl Mission {
    /// The target, with its scratch directory of route files.
    pub fn new() -> Self {
        let dir = std::env::temp_dir().join(format!("pipebot-fuzz-{}-mission", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch directory");
        for (name, text) in ["default.toml", "fig14.toml", "lab-straight.toml"]
            .iter()
            .zip(DEPLOY_ROUTES)
        {
            std::fs::write(dir.join(name), text).expect("route written");
        }
        let fifo = dir.join("fifo.toml");
        if !fifo.exists() {
            nix::unistd::mkfifo(&fifo, nix::sys::stat::Mode::from_bits_truncate(0o600))
                .expect("fifo");
        }
        std::fs::create_dir_all(dir.join("dir.toml")).expect("directory");
        let zero = dir.join("zero.toml");
        if !zero.exists() {
            std::os::unix::fs::symlink("/dev/zero", &zero).expect("symlink");
        }
        std::fs::write(
            dir.join("big.toml"),
            vec![b' '; MAX_ROUTE_BYTES as usize + 1],
        )
        .expect("big");
        let mut many = String::from("version = 1\nname = \"many\"\ndiameter_m = 0.3\n");
        for _ in 0..=MAX_SEGMENTS {
            many.push_str("[[segment]]\nkind = \"straight\"\nlength_m = 1\n");
        }
        many.push_str("[end]\n");
        std::fs::write(dir.join("many.toml"), many).expect("many");
        std::fs::write(
            dir.join("broken.toml"),
            "version = 1\n[[segment]\nkind = \"straight\"\n",
        )
        .expect("broken");
        Self {
            dir,
            config: Config::default(),
        }
    }

    /// The file a request's path names, inside the scratch directory: its file name, or the
    /// configured route when it is empty.
    fn resolve(&self, path: &str) -> PathBuf {
        match Path::new(path).file_name() {
            Some(name) => self.dir.join(name),
            None => self.dir.join("default.toml"),
        }
    }
}

impl Default for Mission {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for Mission {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Target for Mission {
    fn name(&self) -> &'static str {
        "mission"
    }

    fn seeds(&self) -> Vec<Vec<u8>> {
        let p = |name: &str| self.dir.join(name).display().to_string();
        let mut seeds = vec![
            request_bytes(MissionAction::Status, 0.0, ""),
            [
                request_bytes(MissionAction::Start, 0.0, &p("default.toml")),
                request_bytes(MissionAction::Pause, 0.0, ""),
                request_bytes(MissionAction::Resume, 0.0, ""),
                request_bytes(MissionAction::Abort, 0.0, ""),
                request_bytes(MissionAction::Start, 0.2, &p("lab-straight.toml")),
            ]
            .concat(),
            request_bytes(MissionAction::Start, f64::NAN, &p("fig14.toml")),
            request_bytes(MissionAction::Abort, 0.0, ""),
            request_bytes(MissionAction::Resume, 0.0, ""),
        ];
        for f in FILES {
            seeds.push(request_bytes(MissionAction::Start, 0.1, &p(f)));
        }
        let mut unknown = request_bytes(MissionAction::Status, 0.0, "");
        unknown[ACTION_AT] = 9;
        seeds.push(unknown);
        seeds
    }

    fn max_len(&self) -> usize {
        REQUEST_LEN * MAX_REQUESTS
    }

    fn mutate(&self, rng: &mut Rng, data: &mut Vec<u8>, _dict: &[Vec<u8>]) -> bool {
        if data.len() < REQUEST_LEN {
            data.resize(REQUEST_LEN, 0);
        }
        let n = data.len() / REQUEST_LEN;
        let base = rng.below(n) * REQUEST_LEN;
        match rng.below(6) {
            0 => {
                data[base + ACTION_AT] = if rng.one_in(4) {
                    rng.next_u64() as u8
                } else {
                    rng.below(5) as u8
                }
            }
            1 => {
                let f = *rng.pick(INTERESTING_FLOATS);
                data[base + SPEED_AT..base + SPEED_AT + 8].copy_from_slice(&f.to_le_bytes());
            }
            2 => {
                // A route path: one of the scratch files, absolute or relative, or a hostile
                // string (no NUL in 240 bytes, not UTF-8, a directory, `..`).
                let file = *rng.pick(FILES);
                let path = match rng.below(6) {
                    0 => file.to_owned(),
                    1 => format!("../{file}"),
                    2 => "/".to_owned(),
                    3 => "x".repeat(300),
                    _ => self.dir.join(file).display().to_string(),
                };
                let field = &mut data[base + PATH_AT..base + REQUEST_LEN];
                field.fill(0);
                let n = path.len().min(field.len());
                field[..n].copy_from_slice(&path.as_bytes()[..n]);
                if rng.one_in(6) {
                    let i = rng.below(field.len());
                    field[i] = 0xFF;
                }
            }
            3 if data.len() + REQUEST_LEN <= self.max_len() => {
                // A request repeated (two starts in a row, a pause twice).
                let copy = data[base..base + REQUEST_LEN].to_vec();
                let to = rng.below(n + 1) * REQUEST_LEN;
                data.splice(to..to, copy);
            }
            4 if n > 1 => {
                data.drain(base..base + REQUEST_LEN);
            }
            _ => {
                // The header or the reserved bytes: anything.
                let i = base + rng.below(PATH_AT);
                data[i] = rng.next_u64() as u8;
            }
        }
        true
    }

    fn run(&mut self, input: &[u8], features: &mut Features) -> Result<(), String> {
        let mut nav = Navigator::new(&self.config.mission, &self.config.robot);
        let mut now_ns = 1_000_000_000u64;
        for chunk in input.chunks(REQUEST_LEN).take(MAX_REQUESTS) {
            let req = request_from_bytes(chunk);
            now_ns += 10_000_000;
            let checked = match check_request(&req) {
                Ok(c) => c,
                Err(e) => {
                    features.add_text("invalid", e.field());
                    features.add_text("cause", e.cause());
                    let line = e.to_string();
                    if line.contains('\n') || line.len() > REPLY_MESSAGE_LEN {
                        return Err(format!(
                            "a refusal that is not one line of at most {REPLY_MESSAGE_LEN} bytes: {line:?}"
                        ));
                    }
                    continue;
                }
            };
            let outcome: Result<(), String> = match checked {
                CheckedRequest::Status => Ok(()),
                CheckedRequest::Start {
                    route_path,
                    speed_m_s,
                } => {
                    if !(speed_m_s == 0.0
                        || (speed_m_s > 0.0 && speed_m_s <= MAX_REQUEST_SPEED_M_S))
                        || !route_path.starts_with('/')
                        || route_path.chars().any(char::is_control)
                    {
                        return Err(format!(
                            "check_request passed a start at {speed_m_s} m/s on {route_path:?}"
                        ));
                    }
                    match nav.can_start() {
                        Err(e) => Err(e.to_string()),
                        Ok(()) => match RouteMap::load(self.resolve(route_path)) {
                            Err(e) => {
                                features.add_text("route", &format!("{:?}", e.kind()));
                                Err(format!("route map{}", e.without_origin()))
                            }
                            Ok(route) => nav
                                .start_with_speed(route, speed_m_s, now_ns)
                                .map_err(|e| e.to_string()),
                        },
                    }
                }
                CheckedRequest::Pause => nav.pause(now_ns).map_err(|e| e.to_string()),
                CheckedRequest::Resume => nav.resume(now_ns).map_err(|e| e.to_string()),
                CheckedRequest::Abort => nav.abort(now_ns).map_err(|e| e.to_string()),
            };
            features.add(
                "action",
                u64::from(req.action.0) << 8 | u64::from(outcome.is_ok()),
            );
            if let Err(why) = &outcome {
                features.add_text("refused", why);
                if why.trim().is_empty() || why.contains('\n') {
                    return Err(format!("a refusal that is not one line: {why:?}"));
                }
            }
            let s = nav.status();
            features.add("state", u64::from(s.state.0));
            for (name, v) in [
                ("arc_length_m", s.arc_length_m),
                ("route_length_m", s.route_length_m),
                ("elapsed_s", s.elapsed_s),
                ("eta_s", s.eta_s),
                ("progress", f64::from(s.progress)),
            ] {
                if v.is_nan() {
                    return Err(format!(
                        "mission status {name} is NaN after {:?}",
                        req.action
                    ));
                }
            }
            let speed = nav.speed_m_s();
            if !(speed.is_finite() && speed > 0.0) {
                return Err(format!(
                    "mission speed {speed} m/s after a start at {} m/s",
                    req.speed_m_s
                ));
            }
        }
        Ok(())
    }

    /// A start reads at most [`MAX_ROUTE_BYTES`] + 1 bytes and parses at most that much:
    /// the route map's bound at that size, plus the navigator's plan.
    fn alloc_bound(&self, _len: usize) -> usize {
        (1 << 20) + ROUTE_ALLOC_BASE + ROUTE_ALLOC_PER_BYTE * (MAX_ROUTE_BYTES as usize + 1)
    }
}
