#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]

mod beam;
pub mod epanet;
mod error;
mod geometry;
mod load;
mod model;
mod parse;
mod write;

use std::path::Path;

pub use error::{Diagnostic, ErrorKind, MAX_DIAGNOSTICS, RouteError};
pub use load::{MAX_ROUTE_BYTES, MAX_SEGMENTS};
pub use model::{
    Action, Bend, Configuration, DEFAULT_MEASURE_DWELL_S, DEFAULT_STOP_DISTANCE_M, End,
    FORMAT_VERSION, INCH_M, MAX_BEND_RADIUS_M, MAX_BRANCH_DIAMETER_M, MAX_CAP_AFTER_M,
    MAX_CRS_BYTES, MAX_DIAMETER_M, MAX_DWELL_S, MAX_FLOW_M_S, MAX_MEASURE_BYTES,
    MAX_OBSTACLES_PER_STRAIGHT, MAX_PLAN_COORDINATE, MAX_ROUTE_LENGTH_M, MAX_STOP_DISTANCE_M,
    MAX_STRAIGHT_LENGTH_M, MIN_BRANCH_DIAMETER_M, MIN_DIAMETER_M, RANGEFINDER_MAX_RANGE_M,
    RouteMap, Segment, SegmentKind, Side, Straight, Tee, TeeEntry, TeeExit, Turn, Upcoming,
};

impl RouteMap {
    /// Parses and validates a route map from TOML text. `origin` names the text in errors
    /// (usually the file's path). More than [`MAX_SEGMENTS`] segments are refused before any is
    /// validated (the text's size is [`RouteMap::load`]'s to limit). On failure the error is the first problem in file order; see
    /// [`RouteMap::diagnose`] for all of them.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<RouteMap, RouteError> {
        parse::parse(text, origin).map_err(|mut diags| {
            // `parse` never returns an empty list; fall back to a generic error all the same.
            let first = if diags.is_empty() {
                Diagnostic {
                    origin: origin.to_string(),
                    line: 1,
                    column: 1,
                    offset: 0,
                    key: String::new(),
                    kind: ErrorKind::InvalidValue,
                    message: "invalid route map".to_string(),
                }
            } else {
                diags.swap_remove(0)
            };
            RouteError::from(first)
        })
    }

    /// Every problem of a route map's text, in file order (empty when it is valid). Problems of
    /// the route's geometry (configurations too close) are looked for only once each value is
    /// valid. At most [`MAX_DIAGNOSTICS`] are listed; when there are more, one last entry of
    /// kind [`ErrorKind::TooManyProblems`], placed at the first one left out, counts them.
    pub fn diagnose(text: &str, origin: &str) -> Vec<Diagnostic> {
        parse::parse(text, origin).err().unwrap_or_default()
    }

    /// Reads, parses and validates the route map at `path`; errors name the path.
    ///
    /// Within the limits, checked before parsing: only a regular file is opened (a FIFO, a
    /// device, a socket or a directory is refused from its metadata, [`RouteError::NotAFile`]),
    /// of at most [`MAX_ROUTE_BYTES`] ([`RouteError::TooLarge`], also when it grows while being
    /// read: no more than the limit and one byte is ever read), with at most [`MAX_SEGMENTS`]
    /// segments ([`ErrorKind::TooManySegments`], counted before any segment is looked at).
    /// Never blocks on what is not a file.
    pub fn load(path: impl AsRef<Path>) -> Result<RouteMap, RouteError> {
        let path = path.as_ref();
        let origin = path.display().to_string();
        let text = load::read_route_file(path, &origin)?;
        RouteMap::from_toml_str(&text, &origin)
    }
}
