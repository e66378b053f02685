//! PNG plots for run reports — lines, panels stacked on one time axis, histograms — with
//! plotters and a TrueType font read at run time. A run's plots can shade each pick as a band
//! with its food's name and outcome ([`Band`]) and mark events on the time axis ([`Marks`]);
//! the legend stands to the right of the plot, so that it hides no line.

use std::path::Path;
use std::sync::OnceLock;

use anyhow::{Context, Result, anyhow};
use plotters::prelude::*;

/// Where Debian's `fonts-dejavu-core` puts its sans font (installed with OpenCV's dependencies;
/// the launch script installs it when missing).
const FONT_PATHS: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
];

fn ensure_font() -> Result<()> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let path = FONT_PATHS
            .iter()
            .find(|p| Path::new(p).is_file())
            .ok_or_else(|| {
                format!(
                    "no font for plot labels; install fonts-dejavu-core (looked in {})",
                    FONT_PATHS.join(", ")
                )
            })?;
        let bytes = std::fs::read(path).map_err(|e| format!("{path}: {e}"))?;
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{path} is not a usable TrueType font"))
    })
    .clone()
    .map_err(|e| anyhow!(e))
}

/// One line of a plot.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Points (x, y).
    pub points: Vec<(f64, f64)>,
}

/// One panel of a stacked plot: its y axis, its lines and its event marks.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    /// Y axis label.
    pub y_label: String,
    /// Lines drawn in it.
    pub series: Vec<Series>,
    /// Events marked in it.
    pub marks: Vec<Marks>,
    /// The y range, when not that of the points (points beyond it are drawn at its edge).
    pub y_range: Option<(f64, f64)>,
}

/// How a pick ended, which tints its band.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tint {
    /// Held to the place pose, undamaged.
    Success,
    /// Not placed (dropped, put back, failed).
    Failure,
    /// Damaged or crushed, placed or not.
    Damaged,
    /// Still under way when the run ended.
    Unfinished,
}

impl Tint {
    fn color(self) -> RGBColor {
        match self {
            Tint::Success => RGBColor(206, 236, 206),
            Tint::Failure => RGBColor(246, 208, 208),
            Tint::Damaged => RGBColor(250, 226, 180),
            Tint::Unfinished => RGBColor(225, 225, 225),
        }
    }

    fn legend(self) -> &'static str {
        match self {
            Tint::Success => "pick: placed, undamaged",
            Tint::Failure => "pick: not placed",
            Tint::Damaged => "pick: damaged",
            Tint::Unfinished => "pick: unfinished at the end",
        }
    }
}

/// One pick of a run: a band across every panel from its first approach to its release, its
/// food's name and a note (the outcome) above it in the top panel.
#[derive(Debug, Clone)]
pub struct Band {
    /// Start, x units.
    pub x0: f64,
    /// End, x units.
    pub x1: f64,
    /// The food's name.
    pub label: String,
    /// A second line under the name (the outcome).
    pub note: String,
    /// Its tint.
    pub tint: Tint,
}

/// How marks are drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MarkStyle {
    /// A short tick in a row just under the panel's top (`row` 0 is the highest); a point's y
    /// is not used. For dense events (a slip read per tactile sample).
    Tick {
        /// Row, from the top.
        row: u32,
    },
    /// A triangle at the point.
    Triangle,
    /// A vertical line through the panel at the point's x.
    Rule,
}

/// Events marked in a panel.
#[derive(Debug, Clone)]
pub struct Marks {
    /// Legend label.
    pub label: String,
    /// How they are drawn.
    pub style: MarkStyle,
    /// Colour.
    pub color: RGBColor,
    /// Where: (x, y).
    pub points: Vec<(f64, f64)>,
}

/// One histogram of latencies (or any positive values).
#[derive(Debug, Clone)]
pub struct Histogram {
    /// Panel title.
    pub title: String,
    /// The values.
    pub values: Vec<f64>,
    /// A budget drawn as a vertical line, when there is one.
    pub budget: Option<f64>,
}

fn draw_err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("drawing a plot: {e}")
}

/// Bounds of every point of `series`: (x0, x1, y0, y1), padded so that a flat line shows.
fn bounds(series: &[Series]) -> (f64, f64, f64, f64) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in series.iter().flat_map(|s| s.points.iter()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if (x1 - x0).abs() < 1e-9 {
        x1 = x0 + 1.0;
    }
    if (y1 - y0).abs() < 1e-9 {
        y1 = y0 + 1.0;
    }
    let pad = 0.05 * (y1 - y0);
    (x0, x1, y0 - pad, y1 + pad)
}

/// Draws `series` into a PNG at `path`, with `x_label` and `y_label`.
pub fn lines(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<()> {
    stacked(
        path,
        title,
        x_label,
        &[Panel {
            y_label: y_label.into(),
            series: series.to_vec(),
            ..Panel::default()
        }],
    )
}

/// Draws `panels` one above the other into a PNG at `path`, on one time axis: the x range is
/// that of every panel's points together.
pub fn stacked(path: &Path, title: &str, x_label: &str, panels: &[Panel]) -> Result<()> {
    stacked_picks(path, title, x_label, panels, &[])
}

/// Colours of the lines, in order: dark enough to read on white and on a pick's tint (no
/// yellow), and none of the marks' colours.
const LINE_PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(90, 90, 90),
    RGBColor(160, 160, 20),
    RGBColor(23, 190, 207),
];

/// Width of the legend column, pixels.
const LEGEND_W: u32 = 270;
/// Height of a legend line, pixels.
const LEGEND_LINE: i32 = 20;

/// One legend entry: how its swatch is drawn.
enum Swatch {
    Line(RGBAColor),
    Mark(MarkStyle, RGBColor),
    Band(RGBColor),
}

/// Draws a legend column into `area`: one line per entry.
fn legend(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    entries: &[(String, Swatch)],
) -> Result<()> {
    let font = ("sans-serif", 14).into_font();
    for (i, (label, swatch)) in entries.iter().enumerate() {
        let y = 20 + i as i32 * LEGEND_LINE;
        let (x0, x1) = (8, 34);
        match swatch {
            Swatch::Line(c) => area
                .draw(&PathElement::new(vec![(x0, y), (x1, y)], c.stroke_width(2)))
                .map_err(draw_err)?,
            Swatch::Band(c) => area
                .draw(&Rectangle::new([(x0, y - 7), (x1, y + 7)], c.filled()))
                .map_err(draw_err)?,
            Swatch::Mark(style, c) => draw_mark_at(area, *style, *c, ((x0 + x1) / 2, y))?,
        }
        area.draw(&Text::new(label.clone(), (x1 + 8, y - 8), font.clone()))
            .map_err(draw_err)?;
    }
    Ok(())
}

/// A mark's glyph at pixel `at` of `area` (the legend's swatch, or a point of a panel).
fn draw_mark_at(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    style: MarkStyle,
    c: RGBColor,
    at: (i32, i32),
) -> Result<()> {
    let (x, y) = at;
    match style {
        MarkStyle::Tick { .. } => area
            .draw(&PathElement::new(
                vec![(x, y - 6), (x, y + 6)],
                c.stroke_width(2),
            ))
            .map_err(draw_err),
        MarkStyle::Rule => area
            .draw(&PathElement::new(
                vec![(x, y - 9), (x, y + 9)],
                c.stroke_width(2),
            ))
            .map_err(draw_err),
        MarkStyle::Triangle => area
            .draw(&Polygon::new(
                vec![(x, y - 7), (x - 6, y + 5), (x + 6, y + 5)],
                c.filled(),
            ))
            .map_err(draw_err),
    }
}

/// Draws `panels` one above the other into a PNG at `path` on one time axis, each pick of
/// `bands` shaded across every panel with its name and note above it in the top panel, and
/// each panel's marks; the legend of each panel to its right. The plot widens with the number
/// of picks (130 pixels each, at least 1200), so that every name stays readable.
pub fn stacked_picks(
    path: &Path,
    title: &str,
    x_label: &str,
    panels: &[Panel],
    bands: &[Band],
) -> Result<()> {
    ensure_font()?;
    let all: Vec<Series> = panels.iter().flat_map(|p| p.series.clone()).collect();
    let (mut x0, mut x1, _, _) = bounds(&all);
    for b in bands {
        x0 = x0.min(b.x0);
        x1 = x1.max(b.x1);
    }
    let plot_w = (130 * bands.len() as u32).clamp(1200, 3000);
    let panel_h = if panels.len() > 2 { 340 } else { 420 };
    let height = 80 + panel_h * panels.len().max(1) as u32 + if bands.is_empty() { 0 } else { 40 };
    let root = BitMapBackend::new(path, (plot_w + LEGEND_W, height)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(draw_err)?;
    let (plots, legends) = root.split_horizontally(plot_w);
    let n = panels.len().max(1);
    let plot_areas = plots.split_evenly((n, 1));
    let legend_areas = legends.split_evenly((n, 1));
    let mut color = 0;
    let mut tints: Vec<Tint> = Vec::new();
    for b in bands {
        if !tints.contains(&b.tint) {
            tints.push(b.tint);
        }
    }
    for (k, ((panel, area), legend_area)) in panels
        .iter()
        .zip(&plot_areas)
        .zip(&legend_areas)
        .enumerate()
    {
        let (_, _, mut y0, mut y1) = bounds(&panel.series);
        if let Some((lo, hi)) = panel.y_range {
            (y0, y1) = (lo, hi);
        }
        let (clip_lo, clip_hi) = (y0, y1);
        // Headroom for the picks' names (top panel) and the tick rows.
        let rows = panel
            .marks
            .iter()
            .filter_map(|m| match m.style {
                MarkStyle::Tick { row } => Some(row + 1),
                _ => None,
            })
            .max()
            .unwrap_or(0);
        let names = if k == 0 && !bands.is_empty() { 4 } else { 0 };
        let line = 0.045 * (y1 - y0);
        y1 += line * f64::from(rows + names);
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(draw_err)?;
        chart
            .draw_series(
                bands
                    .iter()
                    .map(|b| Rectangle::new([(b.x0, y0), (b.x1, y1)], b.tint.color().filled())),
            )
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(panel.y_label.as_str())
            .label_style(("sans-serif", 14))
            .light_line_style(WHITE.mix(0.0))
            .bold_line_style(BLACK.mix(0.12))
            .draw()
            .map_err(draw_err)?;
        if names > 0 {
            let name_style = ("sans-serif", 14).into_font().color(&BLACK).pos(
                plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    plotters::style::text_anchor::VPos::Top,
                ),
            );
            let note_style = ("sans-serif", 12)
                .into_font()
                .color(&RGBColor(60, 60, 60))
                .pos(plotters::style::text_anchor::Pos::new(
                    plotters::style::text_anchor::HPos::Center,
                    plotters::style::text_anchor::VPos::Top,
                ));
            for (i, b) in bands.iter().enumerate() {
                let mid = 0.5 * (b.x0 + b.x1);
                // Neighbours' names in two staggered rows, so that long names do not collide.
                let top = y1 - line * 0.3 - if i % 2 == 1 { 2.0 * line } else { 0.0 };
                chart
                    .draw_series([Text::new(b.label.clone(), (mid, top), name_style.clone())])
                    .map_err(draw_err)?;
                chart
                    .draw_series([Text::new(
                        b.note.clone(),
                        (mid, top - line),
                        note_style.clone(),
                    )])
                    .map_err(draw_err)?;
            }
        }
        let mut entries: Vec<(String, Swatch)> = Vec::new();
        for s in &panel.series {
            let c = LINE_PALETTE[color % LINE_PALETTE.len()].to_rgba();
            color += 1;
            chart
                // One pixel wide: plotters draws wider lines as polygons, and a near-vertical
                // segment of one (a force step) can then overshoot the plotting area.
                .draw_series(LineSeries::new(
                    s.points
                        .iter()
                        .map(|&(x, y)| (x, y.clamp(clip_lo, clip_hi))),
                    c.stroke_width(1),
                ))
                .map_err(draw_err)?;
            entries.push((s.label.clone(), Swatch::Line(c)));
        }
        for m in &panel.marks {
            let c = m.color;
            match m.style {
                MarkStyle::Tick { row } => {
                    let yt = y0 + (y1 - y0) - line * (f64::from(names) + f64::from(row) + 0.5);
                    let h = line * 0.35;
                    chart
                        .draw_series(m.points.iter().map(|&(x, _)| {
                            PathElement::new(vec![(x, yt - h), (x, yt + h)], c.stroke_width(1))
                        }))
                        .map_err(draw_err)?;
                }
                MarkStyle::Rule => {
                    chart
                        .draw_series(m.points.iter().map(|&(x, _)| {
                            PathElement::new(vec![(x, y0), (x, y1)], c.stroke_width(2))
                        }))
                        .map_err(draw_err)?;
                }
                MarkStyle::Triangle => {
                    chart
                        .draw_series(
                            m.points
                                .iter()
                                .map(|&p| TriangleMarker::new(p, 6, c.filled())),
                        )
                        .map_err(draw_err)?;
                }
            }
            entries.push((
                format!("{} ({})", m.label, m.points.len()),
                Swatch::Mark(m.style, c),
            ));
        }
        if k == 0 {
            for t in &tints {
                entries.push((t.legend().to_string(), Swatch::Band(t.color())));
            }
        }
        legend(legend_area, &entries)?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Bins of a histogram panel: 60 equal bins from 0 to the largest of the 99.9th percentile and
/// the budget (values above fall into the last bin, so outliers stay counted and visible).
fn bins(h: &Histogram) -> (f64, Vec<u64>) {
    const BINS: usize = 60;
    let mut sorted = h.values.clone();
    sorted.sort_by(f64::total_cmp);
    let p999 = sorted
        .get(((sorted.len() as f64 * 0.999) as usize).min(sorted.len().saturating_sub(1)))
        .copied()
        .unwrap_or(1.0);
    let top = p999.max(h.budget.unwrap_or(0.0) * 1.1).max(1e-6);
    let width = top / BINS as f64;
    let mut counts = vec![0u64; BINS];
    for &v in &h.values {
        let i = ((v / width) as usize).min(BINS - 1);
        counts[i] += 1;
    }
    (width, counts)
}

/// Draws one histogram per panel, stacked, into a PNG at `path`, each with its budget as a red
/// vertical line.
pub fn histograms(path: &Path, title: &str, x_label: &str, panels: &[Histogram]) -> Result<()> {
    ensure_font()?;
    let height = 80 + 300 * panels.len().max(1) as u32;
    let root = BitMapBackend::new(path, (1200, height)).into_drawing_area();
    root.fill(&WHITE).map_err(draw_err)?;
    let root = root.titled(title, ("sans-serif", 22)).map_err(draw_err)?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    for (i, (h, area)) in panels.iter().zip(&areas).enumerate() {
        let (width, counts) = bins(h);
        let x1 = width * counts.len() as f64;
        let y1 = counts.iter().copied().max().unwrap_or(0).max(1) as f64 * 1.1;
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("{} (n = {})", h.title, h.values.len()),
                ("sans-serif", 16),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..x1, 0.0..y1)
            .map_err(draw_err)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc("count")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(draw_err)?;
        let c = Palette99::pick(i).to_rgba();
        chart
            .draw_series(
                counts
                    .iter()
                    .enumerate()
                    .filter(|(_, n)| **n > 0)
                    .map(|(k, &n)| {
                        let x = k as f64 * width;
                        Rectangle::new([(x, 0.0), (x + width * 0.9, n as f64)], c.filled())
                    }),
            )
            .map_err(draw_err)?;
        if let Some(b) = h.budget {
            chart
                .draw_series(LineSeries::new([(b, 0.0), (b, y1)], RED.stroke_width(2)))
                .map_err(draw_err)?
                .label(format!("budget {b:.1}"))
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .label_font(("sans-serif", 14))
                .draw()
                .map_err(draw_err)?;
        }
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
