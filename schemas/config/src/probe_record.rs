//! The probes' calibration record: which points each EZO circuit was calibrated at, with
//! which standard, and when. `pipebot probe calibrate` writes it (through the daemon's probe
//! service); the measurement service reads it to flag stale or missing calibrations; reports
//! show it. It lives on the robot (`probes.calibration_file`), beside the circuits it
//! describes, because the circuits themselves keep their calibration but not its date.
//!
//! ```toml
//! # pipebot probe calibration record; written by `pipebot probe calibrate`
//! [ph]
//! points = 3
//! calibrated = 2026-12-20T09:14:03Z
//!
//! [[ph.standards]]
//! point = "mid"
//! value = 7.0
//! at = 2026-12-20T09:10:41Z
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

/// The circuits a record may name, by key.
pub const PROBE_KEYS: [&str; 5] = ["ph", "orp", "ec", "do", "rtd"];

/// Seconds in a day.
const DAY_S: u64 = 86_400;

/// One calibration standard a circuit was calibrated with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalStandard {
    /// The point: `mid`, `low`, `high`, `dry`, `single`, `atmospheric`, `zero`.
    pub point: String,
    /// The standard's value (pH, µS/cm, mV, °C; 0 for dry, atmospheric and zero).
    pub value: f64,
    /// When, UTC.
    pub at: toml::value::Datetime,
}

/// What one circuit's record holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CircuitCalibration {
    /// Calibration points the circuit reported after the last calibration (`Cal,?`).
    pub points: u8,
    /// When the last calibration step was made, UTC.
    pub calibrated: toml::value::Datetime,
    /// The standards of the current calibration, in the order they were applied (a pH `mid`
    /// or an EC `dry` starts a new calibration and clears the list).
    #[serde(default)]
    pub standards: Vec<CalStandard>,
}

/// The whole record, by circuit key (`ph`, `orp`, `ec`, `do`, `rtd`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ProbeCalibrations {
    /// Per circuit.
    pub circuits: BTreeMap<String, CircuitCalibration>,
}

/// Why a calibration record could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// The file could not be read or written.
    #[error("{path}: {what}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What was being done.
        what: &'static str,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a calibration record.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message, with its line and column, on one line.
        message: String,
    },
}

impl ProbeCalibrations {
    /// Reads the record at `path`; a file that does not exist is an empty record (nothing
    /// calibrated yet).
    pub fn load(path: &Path) -> Result<Self, RecordError> {
        let shown = path.display().to_string();
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Self::default()),
            Err(source) => {
                return Err(RecordError::Io {
                    path: shown,
                    what: "cannot read the probe calibration record",
                    source,
                });
            }
        };
        Self::parse(&text).map_err(|message| RecordError::Parse {
            path: shown,
            message,
        })
    }

    /// Parses a record's text; the error is one line naming where and what.
    pub fn parse(text: &str) -> Result<Self, String> {
        let record: Self = toml::from_str(text).map_err(|e| {
            let line = e
                .span()
                .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
            let msg = e.message().replace('\n', " ");
            match line {
                Some(l) => format!("line {l}: {msg}"),
                None => msg,
            }
        })?;
        for (key, c) in &record.circuits {
            if !PROBE_KEYS.contains(&key.as_str()) {
                return Err(format!(
                    "[{key}]: not an EZO circuit; expected one of {}",
                    PROBE_KEYS.join(", ")
                ));
            }
            unix_s(&c.calibrated).ok_or_else(|| {
                format!(
                    "{key}.calibrated: {} is not a UTC date and time",
                    c.calibrated
                )
            })?;
        }
        Ok(record)
    }

    /// Writes the record to `path` whole or not at all (a temporary file beside it, synced,
    /// then renamed over it).
    pub fn save(&self, path: &Path) -> Result<(), RecordError> {
        use std::io::Write;
        let shown = path.display().to_string();
        let io = |what, source| RecordError::Io {
            path: shown.clone(),
            what,
            source,
        };
        let mut text = String::from(
            "# pipebot probe calibration record; written by `pipebot probe calibrate`\n",
        );
        text.push_str(&toml::to_string(self).map_err(|e| RecordError::Parse {
            path: shown.clone(),
            message: e.to_string(),
        })?);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| io("cannot create its directory", e))?;
        }
        let tmp = path.with_extension("toml.tmp");
        let mut f = std::fs::File::create(&tmp).map_err(|e| io("cannot write", e))?;
        f.write_all(text.as_bytes())
            .and_then(|()| f.sync_all())
            .map_err(|e| io("cannot write", e))?;
        std::fs::rename(&tmp, path).map_err(|e| io("cannot replace", e))
    }

    /// Records a calibration step of circuit `key` at `point` with `value`, made at
    /// `unix_s`, after which the circuit reported `points`. A pH `mid`, an EC `dry` and any
    /// one-point calibration start the circuit's list of standards afresh (the circuit
    /// clears its other points then).
    pub fn record(&mut self, key: &str, point: &str, value: f64, points: u8, unix_s: u64) {
        let at = datetime(unix_s);
        let starts_afresh = matches!(point, "mid" | "dry" | "single" | "atmospheric");
        let entry = self
            .circuits
            .entry(key.to_owned())
            .or_insert_with(|| CircuitCalibration {
                points,
                calibrated: at,
                standards: Vec::new(),
            });
        if starts_afresh {
            entry.standards.clear();
        }
        entry.standards.retain(|s| s.point != point);
        entry.standards.push(CalStandard {
            point: point.to_owned(),
            value,
            at,
        });
        entry.points = points;
        entry.calibrated = at;
    }

    /// Forgets circuit `key`'s calibration (after `Cal,clear`).
    pub fn clear(&mut self, key: &str) {
        self.circuits.remove(key);
    }

    /// Whole days since circuit `key` was last calibrated, at `now_unix_s`; `None` when it
    /// never was (or its record says 0 points).
    pub fn age_days(&self, key: &str, now_unix_s: u64) -> Option<u32> {
        let c = self.circuits.get(key).filter(|c| c.points > 0)?;
        let at = unix_s(&c.calibrated)?;
        Some((now_unix_s.saturating_sub(at) / DAY_S).min(u64::from(u32::MAX)) as u32)
    }
}

/// The UTC date and time of `unix_s` as a TOML offset date-time (`…Z`).
pub fn datetime(unix_s: u64) -> toml::value::Datetime {
    let days = (unix_s / DAY_S) as i64;
    let secs = unix_s % DAY_S;
    let (year, month, day) = civil_from_days(days);
    toml::value::Datetime {
        date: Some(toml::value::Date {
            year: year as u16,
            month: month as u8,
            day: day as u8,
        }),
        time: Some(toml::value::Time {
            hour: (secs / 3600) as u8,
            minute: (secs / 60 % 60) as u8,
            second: Some((secs % 60) as u8),
            nanosecond: None,
        }),
        offset: Some(toml::value::Offset::Z),
    }
}

/// Seconds since 1970 of a UTC date-time (`Z` or `+00:00`; other offsets applied), or
/// `None` for a local or date-only value.
pub fn unix_s(dt: &toml::value::Datetime) -> Option<u64> {
    let date = dt.date?;
    let time = dt.time?;
    let offset_min: i64 = match dt.offset? {
        toml::value::Offset::Z => 0,
        toml::value::Offset::Custom { minutes } => i64::from(minutes),
    };
    let days = days_from_civil(
        i64::from(date.year),
        i64::from(date.month),
        i64::from(date.day),
    );
    let s = days * DAY_S as i64
        + i64::from(time.hour) * 3600
        + i64::from(time.minute) * 60
        + i64::from(time.second.unwrap_or(0))
        - offset_min * 60;
    u64::try_from(s).ok()
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's algorithm).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// The date of a day count since 1970-01-01 (the inverse of [`days_from_civil`]).
fn civil_from_days(z: i64) -> (i64, i64, i64) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    (
        if m <= 2 {
            yoe + era * 400 + 1
        } else {
            yoe + era * 400
        },
        m,
        d,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_round_trip_and_match_known_days() {
        // 2026-12-24T16:39:14Z (`date -u -d @1798130354`).
        let dt = datetime(1_798_130_354);
        assert_eq!(dt.to_string(), "2026-12-24T16:39:14Z");
        assert_eq!(unix_s(&dt), Some(1_798_130_354));
        assert_eq!(datetime(0).to_string(), "1970-01-01T00:00:00Z");
        // A leap day.
        let leap: toml::value::Datetime = "2028-02-29T12:00:00Z".parse().unwrap();
        assert_eq!(datetime(unix_s(&leap).unwrap()), leap);
        let plus: toml::value::Datetime = "2026-12-24T18:39:14+02:00".parse().unwrap();
        assert_eq!(unix_s(&plus), Some(1_798_130_354));
        let local: toml::value::Datetime = "2026-12-24T16:39:14".parse().unwrap();
        assert_eq!(unix_s(&local), None);
    }

    #[test]
    fn a_record_saves_loads_and_ages() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sub/probes.toml");
        let mut r = ProbeCalibrations::load(&path).unwrap();
        assert!(r.circuits.is_empty());
        let t0 = 1_798_130_354;
        r.record("ph", "mid", 7.0, 1, t0);
        r.record("ph", "low", 4.0, 2, t0 + 60);
        r.record("ph", "high", 10.0, 3, t0 + 120);
        r.record("ec", "dry", 0.0, 0, t0);
        r.save(&path).unwrap();
        let back = ProbeCalibrations::load(&path).unwrap();
        assert_eq!(back, r);
        assert_eq!(back.circuits["ph"].standards.len(), 3);
        assert_eq!(back.age_days("ph", t0 + 120), Some(0));
        assert_eq!(back.age_days("ph", t0 + 120 + 3 * DAY_S), Some(3));
        // Dry alone leaves EC with no points: not calibrated.
        assert_eq!(back.age_days("ec", t0), None);
        assert_eq!(back.age_days("do", t0), None);
        // A new mid clears the pH's other standards, as the circuit does.
        let mut r = back;
        r.record("ph", "mid", 7.0, 1, t0 + DAY_S);
        assert_eq!(r.circuits["ph"].standards.len(), 1);
        r.clear("ph");
        assert_eq!(r.age_days("ph", t0 + DAY_S), None);
    }

    #[test]
    fn a_bad_record_is_one_line_naming_where() {
        let e = ProbeCalibrations::parse("[ph]\npoints = 1\n").unwrap_err();
        assert!(e.starts_with("line 1") && e.contains("calibrated"), "{e}");
        let e =
            ProbeCalibrations::parse("[chlorine]\npoints = 1\ncalibrated = 2026-12-24T00:00:00Z\n")
                .unwrap_err();
        assert!(e.contains("[chlorine]: not an EZO circuit"), "{e}");
        let e =
            ProbeCalibrations::parse("[ph]\npoints = 1\ncalibrated = 2026-12-24\n").unwrap_err();
        assert!(e.contains("ph.calibrated"), "{e}");
        assert_eq!(e.lines().count(), 1);
    }
}
