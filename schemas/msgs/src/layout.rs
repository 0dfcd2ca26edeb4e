//! Machine-readable layouts of the bus messages, for code generators in other languages
//! (`pipebot schema --python` writes ctypes structures from them).
//!
//! Each description is built from the Rust type itself: a field's offset comes from
//! `core::mem::offset_of!`, its size and alignment from `size_of`/`align_of` of the field's
//! type, and its kind from that type's [`Layout`] impl (the compiler picks it, so a field whose
//! type changes changes its description). Only the field *names* are listed by hand, and the
//! unit tests check them against the serde serialisation (which lists every field in
//! declaration order) and re-derive every offset and size with C layout rules, so a
//! description can neither miss a field nor drift from the struct.

use core::mem::{align_of, size_of};

use crate::fixed_str::FixedStr;
use crate::header::{BusMessage, Header};
use crate::msg::*;

/// A primitive scalar.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Prim {
    /// `u8`.
    U8,
    /// `u16`.
    U16,
    /// `u32`.
    U32,
    /// `u64`.
    U64,
    /// `i8`.
    I8,
    /// `i16`.
    I16,
    /// `i32`.
    I32,
    /// `i64`.
    I64,
    /// `f32`.
    F32,
    /// `f64`.
    F64,
}

impl Prim {
    /// Size in bytes (equal to the alignment for every primitive pipebot uses).
    pub const fn size(self) -> usize {
        match self {
            Prim::U8 | Prim::I8 => 1,
            Prim::U16 | Prim::I16 => 2,
            Prim::U32 | Prim::I32 | Prim::F32 => 4,
            Prim::U64 | Prim::I64 | Prim::F64 => 8,
        }
    }

    /// The Rust name (`u64`, `f32`, …).
    pub const fn rust_name(self) -> &'static str {
        match self {
            Prim::U8 => "u8",
            Prim::U16 => "u16",
            Prim::U32 => "u32",
            Prim::U64 => "u64",
            Prim::I8 => "i8",
            Prim::I16 => "i16",
            Prim::I32 => "i32",
            Prim::I64 => "i64",
            Prim::F32 => "f32",
            Prim::F64 => "f64",
        }
    }
}

/// A `u8`-coded enumeration (`…Code` carrier): its name and its variants with their codes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CodeLayout {
    /// The enumeration, e.g. `Phase`.
    pub name: &'static str,
    /// The one-byte carrier stored in the message, e.g. `PhaseCode`.
    pub carrier: &'static str,
    /// (variant name, code), in code order.
    pub variants: Vec<(&'static str, u8)>,
}

/// What a field holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Kind {
    /// A scalar.
    Prim(Prim),
    /// `[T; N]`.
    Array(Box<Kind>, usize),
    /// A [`FixedStr<N>`]: N bytes of NUL-padded UTF-8.
    Str(usize),
    /// A one-byte enumeration code.
    Code(CodeLayout),
    /// A nested `#[repr(C)]` struct.
    Struct(StructLayout),
}

impl Kind {
    /// Size in bytes under C layout rules.
    pub fn size(&self) -> usize {
        match self {
            Kind::Prim(p) => p.size(),
            Kind::Array(k, n) => k.size() * n,
            Kind::Str(n) => *n,
            Kind::Code(_) => 1,
            Kind::Struct(s) => s.size,
        }
    }

    /// Alignment in bytes under C layout rules.
    pub fn align(&self) -> usize {
        match self {
            Kind::Prim(p) => p.size(),
            Kind::Array(k, _) => k.align(),
            Kind::Str(_) | Kind::Code(_) => 1,
            Kind::Struct(s) => s.align,
        }
    }
}

/// One field of a struct.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldLayout {
    /// The Rust field name (also its JSON key).
    pub name: &'static str,
    /// Offset from the start of the struct, bytes (`offset_of!`).
    pub offset: usize,
    /// `size_of` the field's type, bytes.
    pub size: usize,
    /// `align_of` the field's type, bytes.
    pub align: usize,
    /// What it holds.
    pub kind: Kind,
}

/// A `#[repr(C)]` struct.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StructLayout {
    /// The Rust type name, e.g. `ImuSample`.
    pub name: &'static str,
    /// The iceoryx2 type name ([`BusMessage::TYPE_NAME`]) for a bus message; `None` for a
    /// struct only nested in messages ([`Header`]).
    pub type_name: Option<&'static str>,
    /// `size_of`, bytes.
    pub size: usize,
    /// `align_of`, bytes.
    pub align: usize,
    /// Fields in declaration (= memory) order.
    pub fields: Vec<FieldLayout>,
}

/// A type whose layout can be described.
pub trait Layout {
    /// The description.
    fn kind() -> Kind;
}

/// Describes the field at `offset` of a struct `S`; `get` only names the field so that the
/// compiler supplies its type (it is never called).
pub fn field<S, T: Layout>(name: &'static str, offset: usize, _get: fn(&S) -> &T) -> FieldLayout {
    FieldLayout {
        name,
        offset,
        size: size_of::<T>(),
        align: align_of::<T>(),
        kind: T::kind(),
    }
}

macro_rules! prims {
    ($($t:ty => $p:ident),+ $(,)?) => {
        $(impl Layout for $t {
            fn kind() -> Kind {
                Kind::Prim(Prim::$p)
            }
        })+
    };
}

prims! {
    u8 => U8, u16 => U16, u32 => U32, u64 => U64,
    i8 => I8, i16 => I16, i32 => I32, i64 => I64,
    f32 => F32, f64 => F64,
}

impl<T: Layout, const N: usize> Layout for [T; N] {
    fn kind() -> Kind {
        Kind::Array(Box::new(T::kind()), N)
    }
}

impl<const N: usize> Layout for FixedStr<N> {
    fn kind() -> Kind {
        Kind::Str(N)
    }
}

macro_rules! codes {
    ($($carrier:ident => $name:ident),+ $(,)?) => {
        $(impl Layout for $carrier {
            fn kind() -> Kind {
                Kind::Code(CodeLayout {
                    name: stringify!($name),
                    carrier: stringify!($carrier),
                    variants: $name::ALL.iter().map(|v| (v.name(), *v as u8)).collect(),
                })
            }
        })+
    };
}

codes! {
    RangeStatusCode => RangeStatus,
    RangeSensorCode => RangeSensor,
    MotorModeCode => MotorMode,
    PhaseCode => Phase,
    SafetyModeCode => SafetyMode,
    RecoveryStepCode => RecoveryStep,
    ConfigKindCode => ConfigKind,
    ComponentStateCode => ComponentState,
    LinkStateCode => LinkState,
    LocalizerStateCode => LocalizerState,
    MissionStateCode => MissionState,
    MissionActionCode => MissionAction,
    QuantityCode => Quantity,
    ProbeStatusCode => ProbeStatus,
    MeasurementStateCode => MeasurementState,
    ProbeActionCode => ProbeAction,
    CalPointCode => CalPoint,
}

/// `SafetyState::reason` is a plain `u16` holding a [`SafetyReason`] code; generators list
/// this enumeration too.
pub fn extra_codes() -> Vec<CodeLayout> {
    vec![CodeLayout {
        name: "SafetyReason",
        carrier: "u16",
        variants: SafetyReason::ALL
            .iter()
            .map(|v| (v.name(), *v as u8))
            .collect(),
    }]
}

macro_rules! describe {
    (@type_name message $ty:ident) => { Some(<$ty as BusMessage>::TYPE_NAME) };
    (@type_name nested $ty:ident) => { None };
    ($($what:ident $ty:ident { $($f:ident),+ $(,)? })+) => {
        $(impl Layout for $ty {
            fn kind() -> Kind {
                Kind::Struct(StructLayout {
                    name: stringify!($ty),
                    type_name: describe!(@type_name $what $ty),
                    size: size_of::<$ty>(),
                    align: align_of::<$ty>(),
                    fields: vec![$(field(
                        stringify!($f),
                        core::mem::offset_of!($ty, $f),
                        |s: &$ty| &s.$f,
                    )),+],
                })
            }
        })+

        /// Every described struct (the header, then every bus message), in dependency order.
        pub fn structs() -> Vec<StructLayout> {
            vec![$(match <$ty as Layout>::kind() {
                Kind::Struct(s) => s,
                _ => unreachable!("describe! only describes structs"),
            }),+]
        }

        #[cfg(test)]
        fn check_every_struct() {
            $(tests::check::<$ty>();)+
        }
    };
}

describe! {
    nested Header { stamp_ns, seq, source, reserved }
    message ImuSample {
        header, accel_m_s2, gyro_rad_s, temperature_c, sensor_time, flags, reserved
    }
    message RangeSample {
        header, range_m, echo_us, min_range_m, max_range_m, field_of_view_rad, sound_speed_m_s,
        status, sensor, reserved
    }
    message WheelState {
        header, counts, gate_interruptions, last_edge_ns, angle_rad, speed_rad_s, applied_v,
        current_a, battery_v, current_measured, modes, gated, reserved1
    }
    message Attitude {
        header, q_wxyz, phi_rad, psi_rad, roll_rad, phi_rate_rad_s, psi_rate_rad_s,
        roll_rate_rad_s, gyro_bias_rad_s, valid, stationary, frame_turns
    }
    message PoseEstimate {
        header, arc_length_m, std_m, speed_m_s, distance_to_next_m, ess_fraction, segment,
        next_config, likelihood, next_kind, converged, state, reserved
    }
    message NavCommand {
        header, speed_m_s, hold_arc_length_m, turn_angle_rad, turn_plane_rad, bend_radius_m,
        turn_start_m, diameter_m, config_index, phase, reserved, effort, pipe_inclination_rad
    }
    message MotorCommand { header, volts, modes, phase }
    message SafetyState {
        header, armed, mode, reason, recovery_attempt, recovery_step, alarm, speed_m_s, effort,
        flags, position_m, detail
    }
    message Heartbeat { header, tick, component, pid, restarts, state, reserved }
    message LinkStats {
        header, frames_ok, crc_errors, length_errors, cobs_errors, oversize_errors,
        version_errors, unknown_types, resyncs, mcu_resets, reconnects, bytes_rx, bytes_tx,
        frames_tx, nacks, clock_offset_ns, clock_drift_ppb, rtt_ns, boot_counter, state, reserved,
        invalid_fields, seq_lost, seq_late, seq_duplicates, seq_discontinuities, mcu_tx_dropped
    }
    message ControllerStatus {
        header, steps, phi_err_rad, psi_err_rad, speed_m_s, speed_ref_m_s, position_error_m,
        turn_reached_rad, turn_target_rad, diff_torque_nm, common_v, dt_s, diameter_m,
        deadline_misses, invalid_inputs, saturated_steps, config_index, phase, turn_status,
        flags, reserved, frame_turns, reserved2, frame_turn_wxyz
    }
    message MissionStatus {
        header, arc_length_m, route_length_m, elapsed_s, eta_s, progress, mission_id,
        config_index, config_count, stops_done, state, reserved, detail
    }
    message MeasureEvent {
        header, arc_length_m, std_m, dwell_s, config_index, started, reserved, measure
    }
    message MissionRequest { header, speed_m_s, action, reserved, route_path }
    message MissionReply { header, status, accepted, reserved, message }
    message ProbeReading {
        header, value, compensation_c, cycle, quantity, status, flags, calibration_points,
        reserved, detail
    }
    message PressureSample { header, pressure_kpa, counts, index, status, flags, reserved }
    message Measurement {
        header, value, arc_length_m, std_m, started_ns, settling_s, spread, slope_per_min,
        config_index, mission_id, calibration_age_days, samples, flags, quantity, reserved,
        config_name
    }
    message MeasurementStatus {
        header, started_ns, config_index, settled, total, state, reserved, elapsed_s, reserved2
    }
    message ProbeRequest { header, request_id, value, action, quantity, point, reserved }
    message ProbeReply {
        header, request_id, accepted, calibration_points, quantity, reserved, message
    }
}

/// Every code enumeration the described structs use, plus [`extra_codes`], each once, in
/// first-use order.
pub fn codes() -> Vec<CodeLayout> {
    fn walk(k: &Kind, out: &mut Vec<CodeLayout>) {
        match k {
            Kind::Code(c) if !out.iter().any(|o| o.name == c.name) => out.push(c.clone()),
            Kind::Array(k, _) => walk(k, out),
            Kind::Struct(s) => s.fields.iter().for_each(|f| walk(&f.kind, out)),
            _ => {}
        }
    }
    let mut out = Vec::new();
    for s in structs() {
        for f in &s.fields {
            walk(&f.kind, &mut out);
        }
    }
    out.extend(extra_codes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The keys of a JSON object in the order they appear (`serde_json::Value` sorts them).
    fn top_level_keys(json: &str) -> Vec<String> {
        struct Keys;
        impl<'de> serde::de::Visitor<'de> for Keys {
            type Value = Vec<String>;
            fn expecting(&self, f: &mut core::fmt::Formatter) -> core::fmt::Result {
                f.write_str("a JSON object")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> Result<Self::Value, A::Error> {
                let mut keys = Vec::new();
                while let Some(k) = map.next_key::<String>()? {
                    map.next_value::<serde::de::IgnoredAny>()?;
                    keys.push(k);
                }
                Ok(keys)
            }
        }
        serde::Deserializer::deserialize_map(&mut serde_json::Deserializer::from_str(json), Keys)
            .unwrap()
    }

    /// Checks `T`'s description against the compiler's layout and serde's field list.
    pub(super) fn check<T: Layout + Default + serde::Serialize>() {
        let Kind::Struct(s) = T::kind() else {
            panic!("not a struct")
        };
        assert_eq!(s.size, size_of::<T>(), "{}", s.name);
        assert_eq!(s.align, align_of::<T>(), "{}", s.name);
        // The JSON object lists every field in declaration order: the description must too.
        let json = serde_json::to_string(&T::default()).unwrap();
        let keys = top_level_keys(&json);
        let names: Vec<String> = s.fields.iter().map(|f| f.name.to_owned()).collect();
        assert_eq!(names, keys, "{}: fields differ from the struct's", s.name);
        // Laying the described kinds out with C rules (what ctypes does) must give the
        // compiler's offsets and size.
        let mut at = 0usize;
        let mut align = 1usize;
        for f in &s.fields {
            assert_eq!(f.kind.size(), f.size, "{}.{} size", s.name, f.name);
            assert_eq!(f.kind.align(), f.align, "{}.{} align", s.name, f.name);
            at = at.next_multiple_of(f.align);
            assert_eq!(at, f.offset, "{}.{} offset", s.name, f.name);
            at += f.size;
            align = align.max(f.align);
        }
        assert_eq!(align, s.align, "{} alignment", s.name);
        assert_eq!(at.next_multiple_of(align), s.size, "{} size", s.name);
    }

    #[test]
    fn descriptions_match_the_structs() {
        check_every_struct();
    }

    #[test]
    fn every_topic_payload_is_described() {
        let structs = structs();
        for t in crate::topics::ALL {
            assert!(
                structs.iter().any(|s| s.type_name == Some(t.type_name)),
                "{} ({}) has no layout description",
                t.name,
                t.type_name
            );
        }
        let imu = structs.iter().find(|s| s.name == "ImuSample").unwrap();
        assert_eq!(imu.type_name, Some(ImuSample::TYPE_NAME));
        assert_eq!(
            imu.fields[1].offset,
            core::mem::offset_of!(ImuSample, accel_m_s2)
        );
        assert_eq!(
            imu.fields[1].kind,
            Kind::Array(Box::new(Kind::Prim(Prim::F32)), 3)
        );
    }

    #[test]
    fn codes_carry_their_variants() {
        let codes = codes();
        let phase = codes.iter().find(|c| c.name == "Phase").unwrap();
        assert_eq!(
            phase.variants,
            vec![("Idle", 0), ("Stabilise", 1), ("Track", 2), ("Steer", 3)]
        );
        assert!(codes.iter().any(|c| c.name == "SafetyReason"));
        let mut names: Vec<_> = codes.iter().map(|c| c.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), codes.len(), "each enumeration once");
    }
}
