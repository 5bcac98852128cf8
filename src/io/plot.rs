//! Line charts as PNG (plotters, drawn in memory with an embedded font, so no system fonts are
//! needed): the fit's cost per iteration, the per-frame reprojection error per view, the
//! per-frame MPJPE.

use crate::error::{Error, Result};
use image::RgbImage;
use plotters::prelude::*;
use std::path::Path;

/// One line: a name for the legend and its points; a non-finite y leaves a gap.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    /// Legend entry.
    pub name: String,
    /// (x, y) points in x order.
    pub points: Vec<(f64, f64)>,
}

/// A chart.
#[derive(Clone, Debug)]
pub struct Chart {
    /// Title above the plot.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// The lines.
    pub series: Vec<Series>,
    /// Logarithmic y axis (the values must be positive; others are left out).
    pub log_y: bool,
    /// Vertical markers: (x, label), e.g. where each fit stage starts.
    pub marks: Vec<(f64, String)>,
}

const FONT: &str = "sans-serif";

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The font ships in the epaint_default_fonts crate (Ubuntu Light, Ubuntu font licence).
        let _ = plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            epaint_default_fonts::UBUNTU_LIGHT,
        );
    });
}

fn palette(i: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
    ];
    C[i % C.len()]
}

/// Splits a series into runs of usable points (finite, positive on a log axis), with y as
/// log10(y) on a log axis (drawn on a linear axis whose labels undo it).
fn runs(points: &[(f64, f64)], log_y: bool) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() && (!log_y || y > 0.0) {
            let y = if log_y { y.log10() } else { y };
            out.last_mut().expect("non-empty").push((x, y));
        } else if !out.last().expect("non-empty").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

/// Draws `chart` into a `width` x `height` image.
pub fn draw(chart: &Chart, width: u32, height: u32) -> Result<RgbImage> {
    register_font();
    let fail = |e: String| Error::usage(format!("drawing the chart {:?}: {e}", chart.title));
    let all: Vec<(f64, f64)> = chart
        .series
        .iter()
        .flat_map(|s| runs(&s.points, chart.log_y).into_iter().flatten())
        .collect();
    if all.is_empty() {
        return Err(fail("no finite values to plot".into()));
    }
    let (mut x0, mut x1) = all
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (mut y0, mut y1) = all
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    if x1 <= x0 {
        x1 = x0 + 1.0;
        x0 -= 1.0;
    }
    if chart.log_y {
        (y0, y1) = (
            y0 - 0.05 * (y1 - y0).max(0.1),
            y1 + 0.05 * (y1 - y0).max(0.1),
        );
    } else {
        let pad = 0.05 * (y1 - y0).max(1e-9);
        (y0, y1) = ((y0 - pad).min(0.0f64.max(y0 - pad)), y1 + pad);
        if y0 > 0.0 && y0 < 0.3 * y1 {
            y0 = 0.0;
        }
    }
    let mut buf = vec![255u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
        let mut builder = ChartBuilder::on(&root);
        builder
            .caption(&chart.title, (FONT, 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(70);
        macro_rules! body {
            ($ctx:expr) => {{
                let mut ctx = $ctx.map_err(|e| fail(e.to_string()))?;
                let whole_x = x1 - x0 >= 10.0;
                let x_fmt = move |x: &f64| {
                    if whole_x {
                        format!("{x:.0}")
                    } else {
                        format!("{x:.2}")
                    }
                };
                let y_fmt = |y: &f64| {
                    if chart.log_y {
                        format!("{:.2e}", 10f64.powf(*y))
                    } else if y.abs() >= 1e5 {
                        format!("{y:.2e}")
                    } else if y.abs() >= 100.0 {
                        format!("{y:.0}")
                    } else {
                        format!("{y:.3}")
                            .trim_end_matches('0')
                            .trim_end_matches('.')
                            .to_string()
                    }
                };
                ctx.configure_mesh()
                    .x_label_formatter(&x_fmt)
                    .y_label_formatter(&y_fmt)
                    .x_desc(chart.x_label.as_str())
                    .y_desc(chart.y_label.as_str())
                    .label_style((FONT, 14))
                    .axis_desc_style((FONT, 15))
                    .light_line_style(RGBColor(235, 235, 235))
                    .draw()
                    .map_err(|e| fail(e.to_string()))?;
                for (x, label) in &chart.marks {
                    ctx.draw_series(std::iter::once(PathElement::new(
                        vec![(*x, y0), (*x, y1)],
                        RGBColor(170, 170, 170).stroke_width(1),
                    )))
                    .map_err(|e| fail(e.to_string()))?;
                    ctx.draw_series(std::iter::once(Text::new(
                        label.clone(),
                        (*x, y1),
                        (FONT, 13).into_font().color(&RGBColor(90, 90, 90)),
                    )))
                    .map_err(|e| fail(e.to_string()))?;
                }
                for (i, s) in chart.series.iter().enumerate() {
                    let colour = palette(i);
                    let mut first = true;
                    for run in runs(&s.points, chart.log_y) {
                        let series = ctx
                            .draw_series(LineSeries::new(run.clone(), colour.stroke_width(2)))
                            .map_err(|e| fail(e.to_string()))?;
                        if first {
                            series.label(s.name.clone()).legend(move |(x, y)| {
                                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                            });
                            first = false;
                        }
                        if run.len() == 1 {
                            ctx.draw_series(std::iter::once(Circle::new(
                                run[0],
                                3,
                                colour.filled(),
                            )))
                            .map_err(|e| fail(e.to_string()))?;
                        }
                    }
                }
                ctx.configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(RGBColor(200, 200, 200))
                    .label_font((FONT, 14))
                    .position(SeriesLabelPosition::UpperRight)
                    .draw()
                    .map_err(|e| fail(e.to_string()))?;
            }};
        }
        body!(builder.build_cartesian_2d(x0..x1, y0..y1));
        root.present().map_err(|e| fail(e.to_string()))?;
    }
    Ok(RgbImage::from_raw(width, height, buf).expect("sized buffer"))
}

/// Draws `chart` at 900 x 480 and writes it to `path` (atomically).
pub fn write(path: &Path, chart: &Chart) -> Result<()> {
    super::png::write_png_compact(path, &draw(chart, 900, 480)?)
}
