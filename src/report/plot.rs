//! Figures as PNG, drawn with plotters on an RGB buffer and encoded by `image`: learning curves
//! (mean line and a shaded band), grouped bars with error bars (Table 2), interval plots of
//! aggregate statistics with their CIs (rliable's style) and stacked bars (wall-clock per
//! phase). Text uses DejaVu Sans compiled into the binary (assets/fonts, its licence beside it),
//! so a figure renders the same on a machine without system fonts.

use anyhow::{anyhow, Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::Path;
use std::sync::Once;

/// Colours of successive series (matplotlib's tab10).
pub const PALETTE: [(u8, u8, u8); 8] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
];

pub fn color(k: usize) -> RGBColor {
    let (r, g, b) = PALETTE[k % PALETTE.len()];
    RGBColor(r, g, b)
}

const FONT: &str = "sans-serif";

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
        // The bytes are a valid TrueType font compiled in; a failure here is a build defect.
        plotters::style::register_font(FONT, FontStyle::Normal, bytes)
            .unwrap_or_else(|_| panic!("bundled DejaVuSans.ttf is not a readable font"));
    });
}

/// A drawing error from plotters as an anyhow error.
fn draw_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing failed: {e:?}")
}

/// Render into an RGB buffer of `size` with `draw`, then write the PNG atomically.
fn render(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend, Shift>) -> Result<()>,
) -> Result<()> {
    register_font();
    let mut buf = vec![255u8; (size.0 * size.1 * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, size).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        draw(&root)?;
        root.present().map_err(draw_err)?;
    }
    let mut png = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut png),
        &buf,
        size.0,
        size.1,
        image::ExtendedColorType::Rgb8,
    )
    .with_context(|| format!("{}: encoding PNG", path.display()))?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    crate::metrics::write_atomic(path, &png)
}

/// Axis range with a margin, never empty.
fn padded(lo: f64, hi: f64, include_zero: bool) -> (f64, f64) {
    let (mut lo, mut hi) = if lo.is_finite() && hi.is_finite() {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    if include_zero {
        lo = lo.min(0.0);
        hi = hi.max(0.0);
    }
    let span = (hi - lo).abs().max(1e-9 * hi.abs().max(1.0));
    if (hi - lo).abs() < 1e-12 {
        return (lo - 0.5 * span.max(1e-3), hi + 0.5 * span.max(1e-3));
    }
    (lo - 0.05 * span, hi + 0.05 * span)
}

/// Tick labels with the decimals the tick spacing needs (plotters picks ~10 ticks per axis):
/// 0, 50, 100 for a range of 400; 0.05, 0.10 for a range of 0.4; and in thousands or millions
/// once the spacing is ≥ 1,000 — 20k, 100k, 1.5M — so that update counts side by side in a
/// 520-px panel do not run into each other ("100000120000").
fn ticks(lo: f64, hi: f64) -> impl Fn(&f64) -> String {
    let step = ((hi - lo).abs() / 10.0).max(1e-12);
    // The spacing plotters uses is 1, 2 or 5 × 10^k ≤ step; decimals to show its last digit.
    let decimals = (-(step.log10().floor())).max(0.0) as usize;
    move |v: &f64| {
        let v = if v.abs() < 1e-12 * step.max(1.0) {
            0.0
        } else {
            *v
        };
        if step < 1000.0 || v == 0.0 {
            return format!("{v:.decimals$}");
        }
        let (scaled, unit) = if v.abs() >= 1e6 {
            (v / 1e6, "M")
        } else {
            (v / 1e3, "k")
        };
        // Multiples of ≥ 1,000: three decimals of a thousand or a million say every tick.
        let text = format!("{scaled:.3}");
        let text = text.trim_end_matches('0').trim_end_matches('.');
        format!("{text}{unit}")
    }
}

/// The chart type every figure here draws on: f64 × f64 on an RGB buffer.
type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A legend entry's colour swatch.
fn swatch(col: RGBColor) -> impl Fn((i32, i32)) -> Rectangle<(i32, i32)> {
    move |(x, y)| Rectangle::new([(x, y - 5), (x + 18, y + 5)], col.filled())
}

/// The legend box, at `position`.
fn draw_legend<'a, 'b: 'a>(c: &mut Chart<'a, 'b>, position: SeriesLabelPosition) -> Result<()> {
    c.configure_series_labels()
        .position(position)
        .label_font((FONT, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.4))
        .draw()
        .map_err(draw_err)
}

/// Tick labels of a categorical axis drawn at x = 0, 1, …: the category's name, blank between.
fn category_labels(names: Vec<String>) -> impl Fn(&f64) -> String {
    move |x: &f64| {
        let k = x.round();
        if (x - k).abs() < 1e-6 && k >= 0.0 && (k as usize) < names.len() {
            names[k as usize].clone()
        } else {
            String::new()
        }
    }
}

/// One curve: x, the centre value and a band (lo, hi) around it (equal to the centre for none).
#[derive(Clone, Debug)]
pub struct Curve {
    pub label: String,
    pub points: Vec<(f64, f64, f64, f64)>,
    /// Its colour; None: the palette's colour of its position.
    pub color: Option<(u8, u8, u8)>,
}

impl Curve {
    /// A curve from (x, mean, std) triples, with a ±std band.
    pub fn mean_std(label: impl Into<String>, points: &[(f64, f64, f64)]) -> Self {
        Curve {
            label: label.into(),
            points: points
                .iter()
                .map(|&(x, m, s)| (x, m, m - s, m + s))
                .collect(),
            color: None,
        }
    }
    /// A curve without a band.
    pub fn line(label: impl Into<String>, points: &[(f64, f64)]) -> Self {
        Curve {
            label: label.into(),
            points: points.iter().map(|&(x, y)| (x, y, y, y)).collect(),
            color: None,
        }
    }
}

/// A line chart: title, axis labels, one legend entry per curve.
#[derive(Clone, Debug)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub curves: Vec<Curve>,
    /// Dotted vertical lines at these x (e.g. where pretraining ends).
    pub vlines: Vec<f64>,
}

pub const LINE_SIZE: (u32, u32) = (800, 500);

fn draw_lines(area: &DrawingArea<BitMapBackend, Shift>, chart: &LineChart) -> Result<()> {
    let all = chart.curves.iter().flat_map(|c| c.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, _, lo, hi) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(lo);
        y1 = y1.max(hi);
    }
    for &x in &chart.vlines {
        x0 = x0.min(x);
        x1 = x1.max(x);
    }
    // A run evaluated once has every point at one x: centre it on an axis around that x
    // (±10%, at least ±1) instead of an axis from x to x + 1 with the point on its edge.
    let (x0, x1) = if x0 > x1 {
        (0.0, 1.0)
    } else if x1 - x0 < 1e-9 {
        let half = (x0.abs() * 0.1).max(1.0);
        (x0 - half, x1 + half)
    } else {
        (x0, x1)
    };
    let (y0, y1) = padded(y0, y1, false);
    let y1 = y1 + (y1 - y0) * legend_headroom(area.dim_in_pixel().1, chart.curves.len());
    let mut c = ChartBuilder::on(area)
        .caption(&chart.title, (FONT, 20))
        .margin(LINE_MARGIN)
        .x_label_area_size(LINE_X_LABEL_AREA)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(draw_err)?;
    let (fx, fy) = (ticks(x0, x1), ticks(y0, y1));
    c.configure_mesh()
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .x_desc(&chart.x_label)
        .y_desc(&chart.y_label)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(draw_err)?;
    for &x in &chart.vlines {
        c.draw_series(DashedLineSeries::new(
            [(x, y0), (x, y1)],
            4,
            4,
            BLACK.mix(0.6).stroke_width(1),
        ))
        .map_err(draw_err)?;
    }
    for (k, curve) in chart.curves.iter().enumerate() {
        let col = curve.color.map_or(color(k), |(r, g, b)| RGBColor(r, g, b));
        if curve.points.iter().any(|p| p.2 != p.3) {
            let mut band: Vec<(f64, f64)> = curve.points.iter().map(|p| (p.0, p.3)).collect();
            band.extend(curve.points.iter().rev().map(|p| (p.0, p.2)));
            c.draw_series(std::iter::once(Polygon::new(band, col.mix(0.18))))
                .map_err(draw_err)?;
        }
        let line: Vec<(f64, f64)> = curve.points.iter().map(|p| (p.0, p.1)).collect();
        let marker = curve.points.len() <= 30;
        c.draw_series(LineSeries::new(line.clone(), col.stroke_width(2)))
            .map_err(draw_err)?
            .label(&curve.label)
            .legend(swatch(col));
        if marker {
            c.draw_series(line.iter().map(|&p| Circle::new(p, 3, col.filled())))
                .map_err(draw_err)?;
        }
        // A single point's band has no width: draw its ± as an error bar with caps.
        if let [(x, _, lo, hi)] = curve.points[..] {
            if lo != hi {
                let cap = (x1 - x0) * 0.01;
                let bar = [
                    vec![(x, lo), (x, hi)],
                    vec![(x - cap, lo), (x + cap, lo)],
                    vec![(x - cap, hi), (x + cap, hi)],
                ];
                c.draw_series(
                    bar.into_iter()
                        .map(|p| PathElement::new(p, col.stroke_width(2))),
                )
                .map_err(draw_err)?;
            }
        }
    }
    // In the strip `legend_headroom` kept free above the curves.
    draw_legend(&mut c, SeriesLabelPosition::UpperLeft)?;
    Ok(())
}

/// How far to raise a line chart's y range, as a fraction of the curves' span, so that a strip
/// as tall as the legend box (~20 px an entry, its border and margins) sits above every curve:
/// placed anywhere inside the curves' range, the legend covered some curve in some figure (Figure
/// 1's hopper and walker2d panels, whose curves fill the whole height, or a loss starting high
/// at the upper left). `height` is the drawing area's in pixels, `entries` the curves.
fn legend_headroom(height: u32, entries: usize) -> f64 {
    let plot = line_plot_height(height);
    let legend = legend_height(entries);
    // Curves span plot − legend pixels; the strip is legend pixels of the raised range.
    legend / (plot - legend).max(legend)
}

/// A line chart's margin and x-label area, in pixels (`draw_lines`).
const LINE_MARGIN: u32 = 12;
const LINE_X_LABEL_AREA: u32 = 45;

/// The plot area's height in a line chart drawn `height` pixels tall: less the caption (~30
/// px at its 20-pt font), the x-label area and the margins (at least 120).
fn line_plot_height(height: u32) -> f64 {
    let taken = 30 + LINE_X_LABEL_AREA + 2 * LINE_MARGIN;
    (f64::from(height) - f64::from(taken)).max(120.0)
}

/// The legend box's height for `entries` series: ~20 px an entry, its border and margins.
fn legend_height(entries: usize) -> f64 {
    20.0 * entries as f64 + 18.0
}

pub fn line_chart(path: &Path, chart: &LineChart) -> Result<()> {
    render(path, LINE_SIZE, |root| draw_lines(root, chart))
}

/// Several line charts side by side in one figure (e.g. loss, Q and ζ of one run).
pub fn line_charts(path: &Path, charts: &[LineChart]) -> Result<()> {
    let n = charts.len().max(1) as u32;
    render(path, (520 * n, 420), |root| {
        for (area, chart) in root.split_evenly((1, n as usize)).iter().zip(charts) {
            draw_lines(area, chart)?;
        }
        Ok(())
    })
}

/// A bar's value and the half-length of its error bar.
pub type ValueErr = (f64, f64);

/// A point estimate and its interval: (value, lo, hi).
pub type Interval = (f64, f64, f64);

/// Grouped bars with error bars: `groups` along x (e.g. Original / Dis. Train / Dis. Test),
/// one bar per series in each group; a `None` value leaves a gap.
#[derive(Clone, Debug)]
pub struct BarChart {
    pub title: String,
    pub y_label: String,
    pub groups: Vec<String>,
    /// (label, per group: (value, error)) — the error bar spans value ± error.
    pub series: Vec<(String, Vec<Option<ValueErr>>)>,
}

pub const BAR_SIZE: (u32, u32) = (800, 500);

fn draw_bars(area: &DrawingArea<BitMapBackend, Shift>, chart: &BarChart) -> Result<()> {
    let (mut y0, mut y1) = (0f64, f64::MIN);
    for (_, vals) in &chart.series {
        for &(v, e) in vals.iter().flatten() {
            y0 = y0.min(v - e);
            y1 = y1.max(v + e);
        }
    }
    let (y0, y1) = padded(y0, y1.max(y0 + 1e-6), true);
    let groups = chart.groups.len().max(1);
    let n = chart.series.len().max(1) as f64;
    // Headroom for the legend (upper right) above the tallest bar: its box is ~20 px a series
    // plus padding, out of the plot's height (the area less margins, caption and x labels).
    let plot_px = (area.dim_in_pixel().1 as f64 - 2.0 * 12.0 - 30.0 - 40.0).max(100.0);
    let share = ((20.0 * n + 24.0) / plot_px).min(0.6);
    let y1 = (y1 - share * y0) / (1.0 - share);
    let labels = category_labels(chart.groups.clone());
    let mut c = ChartBuilder::on(area)
        .caption(&chart.title, (FONT, 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(-0.5..groups as f64 - 0.5, y0..y1)
        .map_err(draw_err)?;
    c.configure_mesh()
        .disable_x_mesh()
        .light_line_style(WHITE.mix(0.0))
        .x_labels(groups)
        .x_label_formatter(&labels)
        .y_label_formatter(&ticks(y0, y1))
        .y_desc(&chart.y_label)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(draw_err)?;
    let width = 0.8 / n;
    for (k, (label, vals)) in chart.series.iter().enumerate() {
        let col = color(k);
        let left = |g: usize| g as f64 - 0.4 + k as f64 * width;
        c.draw_series(vals.iter().enumerate().filter_map(|(g, v)| {
            v.map(|(v, _)| {
                Rectangle::new(
                    [(left(g) + 0.05 * width, 0.0), (left(g) + 0.95 * width, v)],
                    col.filled(),
                )
            })
        }))
        .map_err(draw_err)?
        .label(label)
        .legend(swatch(col));
        // Error bars: a vertical line from value − error to value + error, with caps.
        let cap = 0.15 * width;
        for (g, (v, e)) in vals
            .iter()
            .enumerate()
            .filter_map(|(g, v)| v.map(|x| (g, x)))
            .filter(|(_, (_, e))| *e > 0.0)
        {
            let x = left(g) + 0.5 * width;
            let segments = [
                vec![(x, v - e), (x, v + e)],
                vec![(x - cap, v - e), (x + cap, v - e)],
                vec![(x - cap, v + e), (x + cap, v + e)],
            ];
            c.draw_series(
                segments
                    .into_iter()
                    .map(|p| PathElement::new(p, BLACK.stroke_width(2))),
            )
            .map_err(draw_err)?;
        }
    }
    draw_legend(&mut c, SeriesLabelPosition::UpperRight)?;
    Ok(())
}

pub fn bar_chart(path: &Path, chart: &BarChart) -> Result<()> {
    render(path, BAR_SIZE, |root| draw_bars(root, chart))
}

/// A line chart and a bar chart side by side (the demo's figure).
pub fn line_and_bars(path: &Path, lines: &LineChart, bars: &BarChart) -> Result<()> {
    render(path, (1300, 480), |root| {
        let (left, right) = root.split_horizontally(700);
        draw_lines(&left, lines)?;
        draw_bars(&right, bars)
    })
}

/// Aggregate statistics with 95% CIs, one panel per statistic, one row per method (rliable).
#[derive(Clone, Debug)]
pub struct IntervalChart {
    pub title: String,
    pub x_label: String,
    /// Panel titles (e.g. IQM, Median, Mean).
    pub panels: Vec<String>,
    /// (method, per panel: (value, lo, hi)).
    pub rows: Vec<(String, Vec<Interval>)>,
}

pub fn interval_chart(path: &Path, chart: &IntervalChart) -> Result<()> {
    let panels = chart.panels.len().max(1);
    let rows = chart.rows.len().max(1);
    let height = 120 + 50 * rows as u32;
    render(path, (300 * panels as u32 + 160, height), |root| {
        let title_area = root.titled(&chart.title, (FONT, 20)).map_err(draw_err)?;
        let (labels, plots) = title_area.split_horizontally(160);
        let names: Vec<String> = chart.rows.iter().map(|r| r.0.clone()).collect();
        for (p, area) in plots.split_evenly((1, panels)).iter().enumerate() {
            let (mut lo, mut hi) = (f64::MAX, f64::MIN);
            for (_, vals) in &chart.rows {
                if let Some(&(_, l, h)) = vals.get(p) {
                    lo = lo.min(l);
                    hi = hi.max(h);
                }
            }
            let (lo, hi) = padded(lo, hi, false);
            let mut c = ChartBuilder::on(area)
                .caption(&chart.panels[p], (FONT, 16))
                .margin(8)
                .x_label_area_size(40)
                .build_cartesian_2d(lo..hi, -0.5..rows as f64 - 0.5)
                .map_err(draw_err)?;
            c.configure_mesh()
                .disable_y_mesh()
                .light_line_style(WHITE.mix(0.0))
                .y_labels(0)
                .x_desc(&chart.x_label)
                .x_labels(5)
                .x_label_formatter(&ticks(lo, hi))
                .label_style((FONT, 13))
                .axis_desc_style((FONT, 14))
                .draw()
                .map_err(draw_err)?;
            for (k, (_, vals)) in chart.rows.iter().enumerate() {
                let Some(&(v, l, h)) = vals.get(p) else {
                    continue;
                };
                let y = (rows - 1 - k) as f64;
                let col = color(k);
                c.draw_series(std::iter::once(Rectangle::new(
                    [(l, y - 0.25), (h.max(l + 1e-9), y + 0.25)],
                    col.mix(0.45).filled(),
                )))
                .map_err(draw_err)?;
                c.draw_series(std::iter::once(PathElement::new(
                    vec![(v, y - 0.3), (v, y + 0.3)],
                    BLACK.stroke_width(3),
                )))
                .map_err(draw_err)?;
            }
        }
        // Method names beside the first panel's rows (same vertical layout: caption, plot area).
        let (_, h) = labels.dim_in_pixel();
        let top = 8 + 30;
        let bottom = h as i32 - 8 - 40;
        for (k, name) in names.iter().enumerate() {
            let y = top + ((bottom - top) as f64 * (k as f64 + 0.5) / rows as f64) as i32;
            labels
                .draw(&Text::new(
                    name.clone(),
                    (8, y - 8),
                    (FONT, 15).into_font().color(&color(k)),
                ))
                .map_err(draw_err)?;
        }
        Ok(())
    })
}

/// Stacked bars: one bar per item, its segments (e.g. pretraining / training / evaluation).
#[derive(Clone, Debug)]
pub struct StackedChart {
    pub title: String,
    pub y_label: String,
    pub segments: Vec<String>,
    /// (item, per segment: value).
    pub bars: Vec<(String, Vec<f64>)>,
}

pub fn stacked_chart(path: &Path, chart: &StackedChart) -> Result<()> {
    render(path, BAR_SIZE, |root| {
        let top = chart
            .bars
            .iter()
            .map(|(_, v)| v.iter().sum::<f64>())
            .fold(0f64, f64::max);
        let (_, y1) = padded(0.0, top.max(1e-6), true);
        let y1 = 1.2 * y1;
        let n = chart.bars.len().max(1);
        let labels = category_labels(chart.bars.iter().map(|b| b.0.clone()).collect());
        let mut c = ChartBuilder::on(root)
            .caption(&chart.title, (FONT, 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5..n as f64 - 0.5, 0.0..y1)
            .map_err(draw_err)?;
        c.configure_mesh()
            .disable_x_mesh()
            .light_line_style(WHITE.mix(0.0))
            .x_labels(n)
            .x_label_formatter(&labels)
            .y_label_formatter(&ticks(0.0, y1))
            .y_desc(&chart.y_label)
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .draw()
            .map_err(draw_err)?;
        for (s, label) in chart.segments.iter().enumerate() {
            let col = color(s);
            c.draw_series(chart.bars.iter().enumerate().map(|(i, (_, v))| {
                let below: f64 = v[..s].iter().sum();
                let x = i as f64;
                Rectangle::new([(x - 0.3, below), (x + 0.3, below + v[s])], col.filled())
            }))
            .map_err(draw_err)?
            .label(label)
            .legend(swatch(col));
        }
        draw_legend(&mut c, SeriesLabelPosition::UpperRight)?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_say_large_counts_in_thousands_and_millions() {
        let updates = ticks(0.0, 200_000.0);
        assert_eq!(updates(&100_000.0), "100k");
        assert_eq!(updates(&20_000.0), "20k");
        assert_eq!(updates(&0.0), "0");
        let million = ticks(0.0, 2_000_000.0);
        assert_eq!(million(&1_500_000.0), "1.5M");
        assert_eq!(million(&200_000.0), "200k");
        assert_eq!(ticks(0.0, 12_000.0)(&2_000.0), "2k");
        assert_eq!(ticks(0.0, 400.0)(&50.0), "50");
        assert_eq!(ticks(0.0, 0.4)(&0.05), "0.05");
        assert_eq!(ticks(-8_000.0, 8_000.0)(&-4_000.0), "-4k");
    }

    /// The raised y range puts the curves' top at least a legend box's height below the plot
    /// area's top, for the single charts (500 px), the side-by-side panels (420 px) and 1–6
    /// curves — and not much more than that (the curves keep most of the height).
    #[test]
    fn the_legend_strip_is_as_tall_as_the_legend() {
        for height in [420u32, 500] {
            for entries in 1..=6 {
                let f = legend_headroom(height, entries);
                // The curves span [y0, y1]; the axis [y0, y1 + f·(y1 − y0)]: the strip above y1
                // takes f / (1 + f) of the plot's pixels.
                let strip = line_plot_height(height) * f / (1.0 + f);
                let legend = legend_height(entries);
                assert!(
                    strip >= legend - 1e-9,
                    "{height} px, {entries}: {strip} < {legend}"
                );
                assert!(
                    strip <= legend + 1.0,
                    "{height} px, {entries}: {strip} ≫ {legend}"
                );
            }
        }
    }
}
