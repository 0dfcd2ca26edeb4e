//! The parsers under test, one [`Target`](crate::engine::Target) each.

pub mod config;
pub mod epanet;
pub mod mcap;
pub mod mission;
pub mod plot;
pub mod route;
pub mod wire;
