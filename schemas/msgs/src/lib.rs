//! Bus message types of pipebot.
//!
//! Every arrow between pipebot's components is an iceoryx2 publish-subscribe service carrying
//! one of the `#[repr(C)]` types of this crate through shared memory. This crate is the single
//! place that fixes
//!
//! * the payload layouts ([`msg`]), each with a measurement time stamp, a sequence number and a
//!   source id in its [`Header`];
//! * the service names and the quality of service of each topic ([`topics`]);
//! * the source ids ([`source`]);
//! * the JSON Schema of each topic's JSON encoding ([`json`]).
//!
//! # Layout versions
//! iceoryx2 compares only a payload's type name, size and alignment when a port connects. Each
//! type's iceoryx2 type name therefore carries a layout version (`pipebot.ImuSample.v1`): a
//! tool built against another layout is refused by iceoryx2 and the bus wrapper turns that into a
//! message naming both versions. The size of every type is asserted at compile time next to
//! its definition, so a changed layout cannot land without a new version.
//!
//! # Units and frames
//! SI units throughout (m, s, rad, N, V, A, °C), right-handed frames, x along the robot's axis
//! pointing forward, z up when the robot sits upright (REP-103 style). Enumerations are stored as
//! plain integers with typed accessors, because a value written by another process must never be
//! able to produce an invalid Rust enum.
#![warn(missing_docs)]

pub mod fixed_str;
pub mod header;
pub mod json;
pub mod layout;
pub mod msg;
pub mod source;
pub mod topics;

pub use fixed_str::FixedStr;
pub use header::{BusMessage, Header};
pub use json::{TopicVisitor, json_schema, json_schema_of, with_topic};
pub use msg::*;
pub use topics::{Qos, Topic};
