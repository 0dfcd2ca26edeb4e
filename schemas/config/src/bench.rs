//! Keys for the bench and the tests only, and the keys the calibration file may set.
//!
//! A bench-only key switches a safety off (the motors arm without a watchdog, or without a
//! mission): `pipebot run` refuses it under systemd, that is on the robot, and warns about it
//! loudly everywhere else. A test-fault key injects a fault on purpose; it is warned about
//! (never refused: the systemd-watchdog tests inject their hangs under a notify socket).

use std::ffi::OsStr;

use crate::error::Origin;
use crate::load::Loaded;
use crate::model::Config;

/// The keys `pipebot calibrate` writes, the only ones the calibration file may set.
pub const CALIBRATION_KEYS: &[&str] = &[
    "imu.mounting_rpy_deg",
    "motor.encoder_polarity",
    "motor.polarity",
    "motor.wiring_fault",
];

/// Environment variables that mean "started by systemd": `INVOCATION_ID` (set by systemd
/// ≥ 232 for every unit it starts) and `NOTIFY_SOCKET` (set for a `Type=notify` unit such as
/// pipebot.service). Either one counts.
pub const SYSTEMD_VARS: &[&str] = &["INVOCATION_ID", "NOTIFY_SOCKET"];

/// What a bench-only key does when set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchOnlyKind {
    /// Switches a safety off: refused under systemd, warned about elsewhere.
    Bench,
    /// Injects a test fault: warned about.
    TestFault,
}

/// A bench-only key of the model: how to tell it is set, and what that does.
pub(crate) struct BenchOnlyDef {
    /// Dotted key.
    pub key: &'static str,
    /// Refused under systemd, or only warned about.
    pub kind: BenchOnlyKind,
    /// The value when set away from its safe default; `None` when safe.
    pub set: fn(&Config) -> Option<String>,
    /// What it does, for the operator.
    pub why: &'static str,
}

fn flag(on: bool) -> Option<String> {
    on.then(|| "true".to_owned())
}

fn after(s: f64) -> Option<String> {
    (s != 0.0).then(|| s.to_string())
}

/// Every bench-only and test-fault key.
pub(crate) static BENCH_ONLY: &[BenchOnlyDef] = &[
    BenchOnlyDef {
        key: "motor.arm_without_watchdog",
        kind: BenchOnlyKind::Bench,
        set: |c| flag(c.motor.arm_without_watchdog),
        why: "the motors arm with no watchdog on pipebot/safety, so a dead watchdog is not caught",
    },
    BenchOnlyDef {
        key: "watchdog.manual",
        kind: BenchOnlyKind::Bench,
        set: |c| flag(c.watchdog.manual),
        why: "the motors are armed with no mission active",
    },
    BenchOnlyDef {
        key: "sim.fault_component",
        kind: BenchOnlyKind::TestFault,
        set: |c| {
            (!c.sim.fault_component.is_empty()).then(|| format!("{:?}", c.sim.fault_component))
        },
        why: "a component is made to hang or fail on purpose",
    },
    BenchOnlyDef {
        key: "sim.fault_hang_after_s",
        kind: BenchOnlyKind::TestFault,
        set: |c| after(c.sim.fault_hang_after_s),
        why: "sim.fault_component's loop hangs on purpose",
    },
    BenchOnlyDef {
        key: "sim.fault_fail_after_s",
        kind: BenchOnlyKind::TestFault,
        set: |c| after(c.sim.fault_fail_after_s),
        why: "sim.fault_component fails on purpose",
    },
    BenchOnlyDef {
        key: "sim.fault_hang_control_after_s",
        kind: BenchOnlyKind::TestFault,
        set: |c| after(c.sim.fault_hang_control_after_s),
        why: "the control thread hangs on purpose",
    },
];

/// A bench-only or test-fault key that is set, and the layer that set it.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchOnlyKey {
    /// Dotted key, e.g. `motor.arm_without_watchdog`.
    pub key: &'static str,
    /// Its value as TOML shows it.
    pub value: String,
    /// The layer that set it: a file's line, or an environment variable.
    pub origin: Origin,
    /// Refused under systemd, or only warned about.
    pub kind: BenchOnlyKind,
    /// What it does.
    pub why: &'static str,
}

impl BenchOnlyKey {
    /// The loud warning `pipebot run` logs at start outside systemd.
    pub fn warning(&self) -> String {
        match self.kind {
            BenchOnlyKind::Bench => format!(
                "BENCH-ONLY KEY {}: {} = {}: {}; never on a robot in a pipe (refused under systemd)",
                self.origin, self.key, self.value, self.why
            ),
            BenchOnlyKind::TestFault => format!(
                "TEST FAULT {}: {} = {}: {}",
                self.origin, self.key, self.value, self.why
            ),
        }
    }
}

/// The systemd variable of `env` that is set (see [`SYSTEMD_VARS`]), if any.
pub fn systemd_variable<K: AsRef<OsStr>, V: AsRef<OsStr>>(
    env: impl IntoIterator<Item = (K, V)>,
) -> Option<&'static str> {
    let set: Vec<std::ffi::OsString> = env
        .into_iter()
        .filter(|(_, v)| !v.as_ref().is_empty())
        .map(|(k, _)| k.as_ref().to_os_string())
        .collect();
    SYSTEMD_VARS
        .iter()
        .copied()
        .find(|s| set.iter().any(|k| k == OsStr::new(s)))
}

impl Loaded {
    /// The bench-only and test-fault keys the effective configuration sets, each with the
    /// layer (file line or environment variable) that set it; empty for a robot's
    /// configuration.
    pub fn bench_only_keys(&self) -> Vec<BenchOnlyKey> {
        BENCH_ONLY
            .iter()
            .filter_map(|d| {
                let value = (d.set)(&self.config)?;
                let origin = self
                    .bench_origins
                    .iter()
                    .find(|(k, _)| *k == d.key)
                    .map_or(Origin::Default, |(_, o)| o.clone());
                Some(BenchOnlyKey {
                    key: d.key,
                    value,
                    origin,
                    kind: d.kind,
                    why: d.why,
                })
            })
            .collect()
    }

    /// The start-up check of `pipebot run` for the process environment `env`: under systemd
    /// ([`SYSTEMD_VARS`]) a set bench-only key is an error (the one line to print, exit 2);
    /// otherwise the warnings to log, one per bench-only or test-fault key set.
    pub fn bench_only_check<K: AsRef<OsStr>, V: AsRef<OsStr>>(
        &self,
        env: impl IntoIterator<Item = (K, V)>,
    ) -> Result<Vec<String>, String> {
        let keys = self.bench_only_keys();
        if let Some(var) = systemd_variable(env)
            && let Some(k) = keys.iter().find(|k| k.kind == BenchOnlyKind::Bench)
        {
            return Err(format!(
                "{}: {}: bench-only key set to {}, refused under systemd ({var} is set): {}; \
                 remove it from that layer for a robot in a pipe",
                k.origin, k.key, k.value, k.why
            ));
        }
        Ok(keys.iter().map(BenchOnlyKey::warning).collect())
    }
}
