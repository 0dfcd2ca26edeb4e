//! `pipebot plot`: PNG plots of a recording, the way the paper's figures 7, 9 and 16
//! show a run: attitude φ/ψ, wheel speeds, linear speed, range, pose along the route and the
//! controller's phase, one panel each, against time in seconds from the first plotted sample.
//!
//! The recording is MCAP as the recorder writes it: one channel per topic named as the
//! iceoryx2 service, JSON messages as `pipebot echo --json` prints them, log time = the sample's
//! `header.stamp_ns` (what the recorder writes). A recording cut short (killed recorder, power
//! loss) is plotted up to its last complete record, one damaged up to the damage; the file is
//! read by [`crate::mcap_in`], bounded on any input. Text is drawn with a font compiled into the
//! binary, so plotting works on a machine without any fonts installed.

mod draw;
pub mod read;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

pub use draw::{PANEL_HEIGHT_MIN, TITLE_HEIGHT};
use pipebot_daemon::exit::Exit;
pub use read::{Recording, SeriesData};

/// The largest image drawn, pixels (50 Mpx: 150 MB of RGB while drawing; the default
/// figure is 1.6 Mpx).
pub const MAX_PIXELS: u64 = 50_000_000;

/// Arguments of `pipebot plot`.
#[derive(Debug, clap::Args)]
pub struct PlotArgs {
    /// The recording (MCAP, as `pipebot record` or `pipebot run --record` write it).
    #[arg(value_name = "FILE")]
    pub file: PathBuf,
    /// Panels to draw, comma-separated, by name (attitude, wheels, speed, range, pose, phase)
    /// or by topic (pipebot/attitude, pipebot/wheels, pipebot/range, pipebot/pose,
    /// pipebot/controller/status); default: every panel the recording has data for.
    #[arg(long, value_delimiter = ',', value_name = "PANELS")]
    pub topics: Option<Vec<String>>,
    /// The PNG to write (default: FILE with the extension .png).
    #[arg(long, short, value_name = "PNG")]
    pub output: Option<PathBuf>,
    /// Image width, pixels.
    #[arg(long, default_value_t = 1200, value_name = "PX")]
    pub width: u32,
    /// Height of one panel, pixels (the image is the title plus one such strip per panel).
    #[arg(long, default_value_t = 220, value_name = "PX")]
    pub panel_height: u32,
}

/// One panel of the figure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Panel {
    /// Name used by `--topics`.
    pub name: &'static str,
    /// Caption drawn above the panel.
    pub title: &'static str,
    /// Unit of the y axis.
    pub unit: &'static str,
    /// Series ids drawn in this panel (see [`read::SERIES`]).
    pub series: &'static [&'static str],
}

/// Every panel in drawing order: the paper's fig. 7 and 9 (φ, ψ, linear speed) first, then
/// fig. 16's sequence (range ahead, position, phase switches).
pub const PANELS: [Panel; 6] = [
    Panel {
        name: "attitude",
        title: "Attitude φ, ψ (pipebot/attitude)",
        unit: "deg",
        series: &["phi", "psi"],
    },
    Panel {
        name: "speed",
        title: "Linear speed (pipebot/controller/status, pipebot/pose)",
        unit: "m/s",
        series: &["speed_odometry", "speed_reference", "speed_localizer"],
    },
    Panel {
        name: "wheels",
        title: "Wheel speeds (pipebot/wheels)",
        unit: "rad/s",
        series: &["wheel1", "wheel2", "wheel3"],
    },
    Panel {
        name: "range",
        title: "Range ahead (pipebot/range)",
        unit: "m",
        series: &["range"],
    },
    Panel {
        name: "pose",
        title: "Pose along the route (pipebot/pose)",
        unit: "m",
        series: &["arc_length", "distance_to_next"],
    },
    Panel {
        name: "phase",
        title: "Controller phase (pipebot/controller/status)",
        unit: "",
        series: &["phase"],
    },
];

impl Panel {
    /// The topics this panel's series come from.
    pub fn topics(&self) -> Vec<&'static str> {
        let mut t: Vec<&'static str> = self
            .series
            .iter()
            .filter_map(|id| read::series_spec(id).map(|s| s.topic))
            .collect();
        t.dedup();
        t
    }
}

/// Why a plot was not made: an [`Exit::Usage`] for bad arguments or an input file that is not
/// a usable recording (exit code 2), an [`Exit::Failure`] when drawing or writing the PNG
/// failed (exit code 1).
pub type PlotError = Exit;

/// What a finished plot contains.
#[derive(Debug, Clone)]
pub struct PlotReport {
    /// The PNG written.
    pub output: PathBuf,
    /// Names of the panels drawn, top to bottom.
    pub panels: Vec<&'static str>,
    /// Image size, pixels (width, height).
    pub size: (u32, u32),
    /// Time span plotted, s.
    pub duration_s: f64,
    /// Samples plotted (before thinning to the image's resolution).
    pub samples: usize,
}

/// Selects the panels `--topics` asks for (all when `None`), in drawing order.
pub fn select_panels(topics: Option<&[String]>) -> Result<Vec<Panel>, PlotError> {
    let Some(wanted) = topics else {
        return Ok(PANELS.to_vec());
    };
    let mut chosen = vec![false; PANELS.len()];
    for w in wanted.iter().map(|w| w.trim()).filter(|w| !w.is_empty()) {
        let mut hit = false;
        for (i, p) in PANELS.iter().enumerate() {
            if p.name == w || p.topics().contains(&w) {
                chosen[i] = true;
                hit = true;
            }
        }
        if !hit {
            let names: Vec<&str> = PANELS.iter().map(|p| p.name).collect();
            let mut topics: Vec<&str> = PANELS.iter().flat_map(|p| p.topics()).collect();
            topics.sort_unstable();
            topics.dedup();
            return Err(PlotError::Usage(format!(
                "--topics: unknown panel or topic '{w}' (panels: {}; topics: {})",
                names.join(", "),
                topics.join(", ")
            )));
        }
    }
    if !chosen.contains(&true) {
        return Err(PlotError::Usage("--topics: no panel given".into()));
    }
    Ok(PANELS
        .iter()
        .zip(chosen)
        .filter(|(_, c)| *c)
        .map(|(p, _)| *p)
        .collect())
}

/// Reads `args.file` and writes the PNG; warnings (truncated file, undecodable messages) go
/// to stderr.
pub fn plot(args: &PlotArgs) -> Result<PlotReport, PlotError> {
    if args.width < 200 || args.width > 10_000 {
        return Err(PlotError::Usage(format!(
            "--width {}: expected 200 to 10000 pixels",
            args.width
        )));
    }
    if args.panel_height < PANEL_HEIGHT_MIN || args.panel_height > 4_000 {
        return Err(PlotError::Usage(format!(
            "--panel-height {}: expected {PANEL_HEIGHT_MIN} to 4000 pixels",
            args.panel_height
        )));
    }
    let wanted = select_panels(args.topics.as_deref())?;
    // Judged with every panel asked for, before the file is read.
    let height = u64::from(TITLE_HEIGHT) + u64::from(args.panel_height) * wanted.len() as u64;
    if u64::from(args.width) * height > MAX_PIXELS {
        return Err(PlotError::Usage(format!(
            "--width {} × --panel-height {}: an image of {} × {height} px for {} panels, more \
             than the {MAX_PIXELS} px a plot may have",
            args.width,
            args.panel_height,
            args.width,
            wanted.len()
        )));
    }
    let rec = Recording::read(&args.file)?;
    for w in rec.warnings() {
        eprintln!("pipebot: warning: {}: {w}", args.file.display());
    }
    let panels: Vec<Panel> = wanted
        .iter()
        .copied()
        .filter(|p| p.series.iter().any(|s| rec.has_series(s)))
        .collect();
    if panels.is_empty() {
        let mut topics: Vec<&str> = wanted.iter().flat_map(|p| p.topics()).collect();
        topics.sort_unstable();
        topics.dedup();
        let present = rec.topics();
        return Err(PlotError::Usage(format!(
            "{}: none of the plotted topics ({}) has samples in this recording (it has: {})",
            args.file.display(),
            topics.join(", "),
            if present.is_empty() {
                "no messages".to_owned()
            } else {
                present.join(", ")
            }
        )));
    }
    let output = args
        .output
        .clone()
        .unwrap_or_else(|| args.file.with_extension("png"));
    let title = format!(
        "{}{}",
        args.file.file_name().map_or_else(
            || args.file.display().to_string(),
            |n| n.to_string_lossy().into_owned()
        ),
        rec.started_utc()
            .map(|s| format!(" — recorded {s}"))
            .unwrap_or_default()
    );
    let figure = draw::Figure {
        title: &title,
        width: args.width,
        panel_height: args.panel_height,
        panels: &panels,
        recording: &rec,
    };
    let png = figure.render_png().map_err(PlotError::Failure)?;
    std::fs::write(&output, png)
        .map_err(|e| PlotError::Failure(format!("cannot write {}: {e}", output.display())))?;
    Ok(PlotReport {
        output,
        panels: panels.iter().map(|p| p.name).collect(),
        size: figure.size(),
        duration_s: figure.duration_s(),
        samples: panels
            .iter()
            .flat_map(|p| p.series.iter())
            .filter_map(|s| rec.series(s))
            .map(|s| s.points.len())
            .sum(),
    })
}

/// Runs `pipebot plot`.
pub fn main(_config: Option<&Path>, args: &PlotArgs) -> Result<ExitCode, Exit> {
    let r = plot(args).map_err(|e| e.prefixed("plot"))?;
    Ok(crate::output::exit_code(
        crate::outln!(
            "{}: {} ({}×{} px, {:.1} s, {} samples)",
            r.output.display(),
            r.panels.join(", "),
            r.size.0,
            r.size.1,
            r.duration_s,
            r.samples
        ),
        ExitCode::SUCCESS,
    ))
}
