//! Drawing the panels with plotters into an RGB buffer, encoded as PNG.

use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use super::Panel;
use super::read::{MAX_PLOTTED, Recording, series_spec};

/// Height of the title strip above the panels, pixels.
pub const TITLE_HEIGHT: u32 = 40;
/// Smallest panel height that leaves room for the caption, the axes and some plot.
pub const PANEL_HEIGHT_MIN: u32 = 120;

/// The font every text is drawn with, compiled in so that no system font is needed.
static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
/// Family name the font is registered under.
const FAMILY: &str = "sans-serif";

/// Colours of a panel's series, in order (matplotlib's first three: distinct for the
/// colour-blind too).
const COLOURS: [RGBColor; 3] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
];

/// A line is broken where consecutive samples lie further apart than this (a recorder pause
/// or a topic that stopped), ns.
const GAP_NS: u64 = 2_000_000_000;

fn register() -> Result<(), String> {
    static DONE: OnceLock<bool> = OnceLock::new();
    let ok = *DONE.get_or_init(|| register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err("the embedded font does not load".into())
    }
}

/// The figure to draw.
pub struct Figure<'a> {
    /// Text of the title strip.
    pub title: &'a str,
    /// Image width, px.
    pub width: u32,
    /// Height of one panel, px.
    pub panel_height: u32,
    /// Panels top to bottom (each with data).
    pub panels: &'a [Panel],
    /// The data.
    pub recording: &'a Recording,
}

impl Figure<'_> {
    /// Image size (width, height), px.
    pub fn size(&self) -> (u32, u32) {
        (
            self.width,
            TITLE_HEIGHT + self.panel_height * self.panels.len() as u32,
        )
    }

    /// First and last plotted sample time, ns.
    fn time_span(&self) -> (u64, u64) {
        let mut span: Option<(u64, u64)> = None;
        for p in self.panels {
            for s in p.series.iter().filter_map(|s| self.recording.series(s)) {
                let (a, b) = (s.points[0].0, s.points[s.points.len() - 1].0);
                span = Some(span.map_or((a, b), |(x, y)| (x.min(a), y.max(b))));
            }
        }
        span.unwrap_or((0, 0))
    }

    /// Time span plotted, s.
    pub fn duration_s(&self) -> f64 {
        let (a, b) = self.time_span();
        (b - a) as f64 * 1e-9
    }

    /// Draws the figure and encodes it as PNG.
    pub fn render_png(&self) -> Result<Vec<u8>, String> {
        register()?;
        let (w, h) = self.size();
        let mut rgb = vec![0u8; w as usize * h as usize * 3];
        self.draw(&mut rgb)
            .map_err(|e| format!("drawing failed: {e}"))?;
        let mut png = Vec::new();
        let mut enc = png::Encoder::new(&mut png, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Best);
        let mut writer = enc
            .write_header()
            .map_err(|e| format!("PNG encoding failed: {e}"))?;
        writer
            .write_image_data(&rgb)
            .map_err(|e| format!("PNG encoding failed: {e}"))?;
        writer
            .finish()
            .map_err(|e| format!("PNG encoding failed: {e}"))?;
        Ok(png)
    }

    fn draw(&self, rgb: &mut [u8]) -> Result<(), Box<dyn std::error::Error + '_>> {
        let root = BitMapBackend::with_buffer(rgb, self.size()).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, body) = root.split_vertically(TITLE_HEIGHT);
        top.draw_text(
            self.title,
            &TextStyle::from((FAMILY, 20).into_font()).color(&BLACK),
            (12, 10),
        )?;
        let (t0, t1) = self.time_span();
        let t_end = ((t1 - t0) as f64 * 1e-9).max(1e-3);
        let areas = body.split_evenly((self.panels.len(), 1));
        for (area, panel) in areas.iter().zip(self.panels) {
            self.draw_panel(area, panel, t0, t_end)?;
        }
        root.present()?;
        Ok(())
    }

    fn draw_panel(
        &self,
        area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
        panel: &Panel,
        t0: u64,
        t_end: f64,
    ) -> Result<(), Box<dyn std::error::Error>> {
        let plot_px = self.width.saturating_sub(90).max(100) as usize;
        let series: Vec<(&str, Vec<(f64, f64)>)> = panel
            .series
            .iter()
            .filter_map(|id| {
                let data = self.recording.series(id)?;
                let spec = series_spec(id)?;
                let pts: Vec<(f64, f64)> = data
                    .points
                    .iter()
                    .map(|&(t, y)| (t.saturating_sub(t0) as f64 * 1e-9, y))
                    .collect();
                Some((spec.label, thin(&pts, plot_px, t_end)))
            })
            .collect();
        let is_phase = panel.name == "phase";
        let (y0, y1) = if is_phase {
            (-0.5, pipebot_msgs::Phase::ALL.len() as f64 - 0.5)
        } else {
            y_range(series.iter().flat_map(|(_, p)| p.iter().map(|q| q.1)))
        };
        let mut chart = ChartBuilder::on(area)
            .margin_left(8)
            .margin_right(16)
            .margin_top(4)
            .margin_bottom(4)
            .caption(panel.title, (FAMILY, 15))
            .x_label_area_size(34)
            .y_label_area_size(if is_phase { 78 } else { 62 })
            .build_cartesian_2d(0f64..t_end, y0..y1)?;
        let phase_name = |y: &f64| {
            let code = y.round();
            if (y - code).abs() > 1e-6 || code < 0.0 {
                return String::new();
            }
            pipebot_msgs::Phase::from_u8(code as u8)
                .map(|p| p.name().to_owned())
                .unwrap_or_default()
        };
        let mut mesh = chart.configure_mesh();
        mesh.x_desc("time (s)")
            .label_style((FAMILY, 12))
            .axis_desc_style((FAMILY, 13))
            .bold_line_style(RGBColor(225, 225, 225))
            .light_line_style(RGBColor(246, 246, 246));
        if is_phase {
            mesh.y_labels(pipebot_msgs::Phase::ALL.len())
                .y_label_formatter(&phase_name);
        } else {
            mesh.y_desc(panel.unit);
        }
        mesh.draw()?;
        for (i, (label, pts)) in series.iter().enumerate() {
            let colour = COLOURS[i % COLOURS.len()];
            // One pixel: plotters joins wider polylines with unbounded miters, and a noisy
            // signal's sharp turns then draw spikes far outside the panel.
            let style = ShapeStyle::from(&colour).stroke_width(1);
            let mut first = true;
            for run in runs(pts, is_phase) {
                let drawn = chart.draw_series(LineSeries::new(run, style))?;
                if first && series.len() > 1 {
                    drawn.label(*label).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                    });
                }
                first = false;
            }
        }
        if series.len() > 1 {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font((FAMILY, 12))
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(180, 180, 180))
                .draw()?;
        }
        Ok(())
    }
}

/// The y range covering every finite value within ±[`MAX_PLOTTED`] with a 5 % margin (±1
/// around a constant). Its width is always finite: plotters' search for tick marks never
/// ends on an infinite one.
fn y_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && v.abs() <= MAX_PLOTTED)
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = hi - lo;
    if span < 1e-9 {
        return (lo - 1.0, hi + 1.0);
    }
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// At most about four points per pixel column: each column keeps its minimum and maximum
/// (in time order), so spikes survive the thinning; a column with only gaps keeps a gap.
fn thin(pts: &[(f64, f64)], columns: usize, t_end: f64) -> Vec<(f64, f64)> {
    if pts.len() <= 4 * columns || columns == 0 {
        return pts.to_vec();
    }
    let mut out = Vec::with_capacity(2 * columns + 2);
    let col_of = |t: f64| ((t / t_end * columns as f64) as usize).min(columns - 1);
    let mut i = 0;
    while i < pts.len() {
        let c = col_of(pts[i].0);
        let mut j = i;
        let (mut lo, mut hi): (Option<usize>, Option<usize>) = (None, None);
        while j < pts.len() && col_of(pts[j].0) == c {
            let y = pts[j].1;
            if y.is_finite() {
                if lo.is_none_or(|k| y < pts[k].1) {
                    lo = Some(j);
                }
                if hi.is_none_or(|k| y > pts[k].1) {
                    hi = Some(j);
                }
            }
            j += 1;
        }
        match (lo, hi) {
            (Some(a), Some(b)) => {
                let (a, b) = (a.min(b), a.max(b));
                out.push(pts[a]);
                if b != a {
                    out.push(pts[b]);
                }
            }
            _ => out.push((pts[i].0, f64::NAN)),
        }
        i = j;
    }
    out
}

/// The runs of consecutive finite samples without a long time gap, each drawn as one line;
/// `steps` draws a value held until the next sample (the phase).
fn runs(pts: &[(f64, f64)], steps: bool) -> Vec<Vec<(f64, f64)>> {
    let gap = GAP_NS as f64 * 1e-9;
    let mut out: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut cur: Vec<(f64, f64)> = Vec::new();
    for &(t, y) in pts {
        let broken = !y.is_finite() || cur.last().is_some_and(|&(tp, _)| t - tp > gap);
        if broken && !cur.is_empty() {
            out.push(std::mem::take(&mut cur));
        }
        if y.is_finite() {
            if steps && let Some(&(_, yp)) = cur.last() {
                cur.push((t, yp));
            }
            cur.push((t, y));
        }
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thinning_keeps_extremes_and_gaps() {
        let mut pts: Vec<(f64, f64)> = (0..10_000).map(|i| (i as f64 * 1e-3, 0.0)).collect();
        pts[5_000].1 = 7.0;
        for p in &mut pts[8_000..9_000] {
            p.1 = f64::NAN;
        }
        let t = thin(&pts, 100, 10.0);
        assert!(t.len() <= 202, "{}", t.len());
        assert!(t.iter().any(|p| p.1 == 7.0));
        assert!(t.iter().any(|p| p.1.is_nan()));
        let r = runs(&t, false);
        assert_eq!(r.len(), 2, "the gap splits the line");
    }

    #[test]
    fn the_y_range_is_finite_whatever_the_values() {
        for values in [
            vec![0.0, 1.7e308],
            vec![-1.7e308, 1.7e308],
            vec![f64::MAX, f64::MIN, f64::NAN, f64::INFINITY],
            vec![-MAX_PLOTTED, MAX_PLOTTED],
            vec![],
        ] {
            let (a, b) = y_range(values.iter().copied());
            assert!((b - a).is_finite() && b > a, "{values:?}: {a} {b}");
        }
        assert_eq!(y_range([0.0, 1.7e308, 1.0].into_iter()), (-0.05, 1.05));
    }

    #[test]
    fn steps_hold_the_value() {
        let r = runs(&[(0.0, 1.0), (1.0, 2.0)], true);
        assert_eq!(r, vec![vec![(0.0, 1.0), (1.0, 1.0), (1.0, 2.0)]]);
        assert_eq!(runs(&[(0.0, 1.0), (5.0, 1.0)], false).len(), 2);
    }
}
