//! The header every bus sample starts with, and the trait all bus messages implement.

use core::fmt::Debug;

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Identification and timing of one sample; the first field of every bus message.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, Deserialize)]
#[repr(C)]
pub struct Header {
    /// Host monotonic time (CLOCK_MONOTONIC, ns) at which the data was measured — for MCU data
    /// the MCU time stamp mapped through the link's clock sync, not the time of arrival.
    pub stamp_ns: u64,
    /// Per-publisher sequence number, starting at 0 and incremented by one per sample; a gap
    /// seen by a subscriber is a lost sample.
    pub seq: u64,
    /// Who produced the sample (see [`crate::source`]).
    pub source: u32,
    /// Reserved, zero.
    pub reserved: u32,
}

/// A payload that travels on the pipebot bus.
///
/// Implemented only through this crate's `bus_message!` definitions so that the type name
/// (with its layout version) and the compile-time size check stay next to the layout.
pub trait BusMessage:
    ZeroCopySend + Copy + Default + Debug + Serialize + Send + Sync + 'static
{
    /// The iceoryx2 type name, `pipebot.<Type>.v<layout version>`.
    const TYPE_NAME: &'static str;
    /// The layout version carried in [`Self::TYPE_NAME`].
    const LAYOUT_VERSION: u32;
    /// The sample's header.
    fn header(&self) -> &Header;
    /// The sample's header, mutable (the bus wrapper fills in `seq` and `source`).
    fn header_mut(&mut self) -> &mut Header;
}
