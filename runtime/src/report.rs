//! `pipebot report`: the inspection report a water utility reads, made from the robot's
//! MCAP recordings — one self-contained HTML page (inline CSS and SVG, no script, nothing
//! fetched) with the mission, the route's schematic, the measurements by position, each
//! quantity along the route, the traces against time, the alarms and faults, and the
//! probes' calibration; several recordings of one route compare side by side. `--csv` and
//! `--geojson` write the measurements for a spreadsheet and a GIS (docs/report.md).
//!
//! * [`load`]: one pass over a recording with the plot's reader
//!   ([`crate::plot::read::Recording::read_with`]), typed messages through its tap;
//! * [`model`]: what the page says, worked out from the messages;
//! * [`html`] and [`svg`]: the page and its figures;
//! * [`csv`] and [`geojson`]: the measurements as rows and as map points.
//!
//! The entry point is [`write_report`], which takes paths and options.

pub mod csv;
pub mod geojson;
pub mod html;
pub mod load;
pub mod model;
pub mod svg;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use pipebot_daemon::exit::Exit;
use pipebot_route::RouteMap;

/// Arguments of `pipebot report`.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// The recordings (MCAP, as the robot's recorder writes them); several recordings of one
    /// route (repeat inspections) are compared in one report.
    #[arg(value_name = "FILE.mcap", required = true)]
    pub files: Vec<PathBuf>,
    /// The HTML report to write.
    #[arg(long, short, value_name = "REPORT.html")]
    pub output: PathBuf,
    /// The route map the missions ran (draws its schematic; places the measurements with
    /// --geojson).
    #[arg(long, value_name = "ROUTE.toml")]
    pub route: Option<PathBuf>,
    /// Also write the measurements as CSV, one row per measurement.
    #[arg(long, value_name = "FILE.csv")]
    pub csv: Option<PathBuf>,
    /// Also write the measurements as GeoJSON points (needs --route with plan coordinates).
    #[arg(long, value_name = "FILE.geojson")]
    pub geojson: Option<PathBuf>,
}

/// What to report: the library's form of [`ReportArgs`].
#[derive(Debug, Clone, Default)]
pub struct ReportOptions {
    /// The recordings, in column order.
    pub recordings: Vec<PathBuf>,
    /// The HTML file to write.
    pub output: PathBuf,
    /// The route map, if given.
    pub route: Option<PathBuf>,
    /// The CSV file to write, if any.
    pub csv: Option<PathBuf>,
    /// The GeoJSON file to write, if any.
    pub geojson: Option<PathBuf>,
}

impl From<&ReportArgs> for ReportOptions {
    fn from(a: &ReportArgs) -> Self {
        ReportOptions {
            recordings: a.files.clone(),
            output: a.output.clone(),
            route: a.route.clone(),
            csv: a.csv.clone(),
            geojson: a.geojson.clone(),
        }
    }
}

/// What a written report holds.
#[derive(Debug, Clone)]
pub struct Written {
    /// The files written: the HTML, then the CSV and the GeoJSON when asked for.
    pub files: Vec<PathBuf>,
    /// Measurements per recording, in order.
    pub measurements: Vec<usize>,
    /// Timeline events per recording, in order.
    pub events: Vec<usize>,
    /// Problems met while reading, `FILE: warning` each.
    pub warnings: Vec<String>,
}

/// HTML-escapes text for an element's content or a quoted attribute.
pub(crate) fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c if c.is_control() && c != '\n' && c != '\t' => o.push('\u{fffd}'),
            c => o.push(c),
        }
    }
    o
}

/// Reads the recordings (and the route), works out the report and writes the HTML (and the
/// CSV and GeoJSON asked for). Bad input — a file missing or not MCAP, a recording with
/// neither a mission nor a measurement, a route that does not load, `--geojson` without plan
/// coordinates — is an [`Exit::Usage`] naming the file (exit code 2); a file that cannot be
/// written an [`Exit::Failure`].
pub fn write_report(opts: &ReportOptions) -> Result<Written, Exit> {
    if opts.recordings.is_empty() {
        return Err(Exit::usage("no recording given"));
    }
    let route = match &opts.route {
        Some(p) => Some((
            p.display().to_string(),
            RouteMap::load(p).map_err(|e| Exit::usage(format_args!("--route: {e}")))?,
        )),
        None => None,
    };
    if opts.geojson.is_some()
        && let Some(why) = geojson::unplaceable(route.as_ref().map(|(f, r)| (f.as_str(), r)))
    {
        return Err(Exit::usage(why));
    }
    let mut inspections = Vec::with_capacity(opts.recordings.len());
    for p in &opts.recordings {
        let loaded = load::load(p)?;
        inspections.push(model::inspection(&loaded));
    }
    let page = html::Page {
        inspections: &inspections,
        route: route.as_ref().map(|(f, r)| (f.as_str(), r)),
        version: env!("CARGO_PKG_VERSION"),
    };
    let mut files = Vec::new();
    write(&opts.output, &page.render())?;
    files.push(opts.output.clone());
    if let Some(p) = &opts.csv {
        write(p, &csv::csv(&inspections))?;
        files.push(p.clone());
    }
    if let (Some(p), Some((_, r))) = (&opts.geojson, &route) {
        write(p, &geojson::geojson(&inspections, r))?;
        files.push(p.clone());
    }
    Ok(Written {
        files,
        measurements: inspections.iter().map(|i| i.rows.len()).collect(),
        events: inspections.iter().map(|i| i.events.len()).collect(),
        warnings: inspections
            .iter()
            .flat_map(|i| i.warnings.iter().map(move |w| format!("{}: {w}", i.path)))
            .collect(),
    })
}

fn write(path: &Path, text: &str) -> Result<(), Exit> {
    std::fs::write(path, text)
        .map_err(|e| Exit::failure(format_args!("cannot write {}: {e}", path.display())))
}

/// Runs `pipebot report`.
pub fn main(_config: Option<&Path>, args: &ReportArgs) -> Result<ExitCode, Exit> {
    let w = write_report(&args.into()).map_err(|e| e.prefixed("report"))?;
    for line in &w.warnings {
        eprintln!("pipebot: warning: {line}");
    }
    let counts: Vec<String> = w.measurements.iter().map(usize::to_string).collect();
    Ok(crate::output::exit_code(
        crate::outln!(
            "{} ({} recording(s), {} measurements)",
            w.files
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            w.measurements.len(),
            counts.join(" + ")
        ),
        ExitCode::SUCCESS,
    ))
}
