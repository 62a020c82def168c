//! The report's figures, each as PNG and SVG (plotters, with a bundled DejaVu Sans so text
//! renders on machines without system fonts).

use std::path::Path;
use std::sync::Once;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::{ExperimentError, Result};

static FONT: Once = Once::new();
const FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

fn ensure_font() {
    FONT.call_once(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, FONT_BYTES)
            .unwrap_or_else(|_| panic!("the bundled DejaVu Sans is a valid font"));
    });
}

/// One series of a grouped bar chart: a name and, per group, the mean and the spread
/// (drawn as an error bar; 0 for none).
#[derive(Debug, Clone)]
pub struct BarSeries {
    /// Legend label.
    pub name: String,
    /// `(mean, std)` per group (NaN: missing).
    pub values: Vec<(f64, f64)>,
}

/// One series of a line chart.
#[derive(Debug, Clone)]
pub struct LineSeries {
    /// Legend label.
    pub name: String,
    /// `(x, mean, std)` points.
    pub points: Vec<(f64, f64, f64)>,
}

const SIZE: (u32, u32) = (900, 540);

fn color(k: usize) -> RGBColor {
    const P: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
    ];
    P[k % P.len()]
}

fn err(name: &str) -> impl Fn(String) -> ExperimentError + '_ {
    move |message| ExperimentError::Plot {
        name: name.to_string(),
        message,
    }
}

fn bars_on<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    y_label: &str,
    groups: &[String],
    series: &[BarSeries],
) -> std::result::Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let top = series
        .iter()
        .flat_map(|s| s.values.iter())
        .filter(|v| v.0.is_finite())
        .map(|(m, s)| m + s.max(0.0))
        .fold(0.0f64, f64::max);
    let top = if top > 0.0 { top * 1.15 } else { 1.0 };
    let k = series.len().max(1) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..groups.len() as f64, 0.0..top)
        .map_err(|e| e.to_string())?;
    let names = groups.to_vec();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(groups.len().max(1) * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            if (x - x.floor() - 0.5).abs() < 1e-6 && i < names.len() {
                names[i].clone()
            } else {
                String::new()
            }
        })
        .y_desc(y_label)
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|e| e.to_string())?;
    let width = 0.8 / k;
    for (si, s) in series.iter().enumerate() {
        let c = color(si);
        let rects = s
            .values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.0.is_finite())
            .map(|(g, &(m, _))| {
                let x0 = g as f64 + 0.1 + si as f64 * width;
                Rectangle::new([(x0, 0.0), (x0 + width * 0.9, m)], c.filled())
            });
        chart
            .draw_series(rects)
            .map_err(|e| e.to_string())?
            .label(s.name.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], c.filled()));
        let whiskers = s
            .values
            .iter()
            .enumerate()
            .filter(|(_, v)| v.0.is_finite() && v.1 > 0.0)
            .map(|(g, &(m, sd))| {
                let x = g as f64 + 0.1 + si as f64 * width + width * 0.45;
                PathElement::new(
                    vec![(x, (m - sd).max(0.0)), (x, m + sd)],
                    BLACK.stroke_width(2),
                )
            });
        chart.draw_series(whiskers).map_err(|e| e.to_string())?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

fn lines_on<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[LineSeries],
) -> std::result::Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let pts = || series.iter().flat_map(|s| s.points.iter());
    let (x0, x1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
        (a.0.min(p.0), a.1.max(p.0))
    });
    let y1 = pts().map(|p| p.1 + p.2).fold(0.0f64, f64::max) * 1.15;
    let (x0, x1) = if x0.is_finite() && x1 > x0 {
        (x0 - 0.3, x1 + 0.3)
    } else {
        (0.0, 1.0)
    };
    let y1 = if y1 > 0.0 { y1 } else { 1.0 };
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, 0.0..y1)
        .map_err(|e| e.to_string())?;
    // The x values are counts (modalities): label the integers only.
    let int_label = |x: &f64| {
        if (x - x.round()).abs() < 1e-6 {
            format!("{}", x.round() as i64)
        } else {
            String::new()
        }
    };
    chart
        .configure_mesh()
        .x_labels((x1 - x0).round() as usize + 1)
        .x_label_formatter(&int_label)
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style(("sans-serif", 15))
        .draw()
        .map_err(|e| e.to_string())?;
    for (si, s) in series.iter().enumerate() {
        let c = color(si);
        chart
            .draw_series(LineSeries_::new(
                s.points.iter().map(|p| (p.0, p.1)),
                c.stroke_width(3),
            ))
            .map_err(|e| e.to_string())?
            .label(s.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(3)));
        chart
            .draw_series(
                s.points
                    .iter()
                    .map(|p| Circle::new((p.0, p.1), 5, c.filled())),
            )
            .map_err(|e| e.to_string())?;
        chart
            .draw_series(s.points.iter().filter(|p| p.2 > 0.0).map(|p| {
                PathElement::new(
                    vec![(p.0, (p.1 - p.2).max(0.0)), (p.0, p.1 + p.2)],
                    c.stroke_width(2),
                )
            }))
            .map_err(|e| e.to_string())?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

use plotters::series::{DashedLineSeries, LineSeries as LineSeries_};

/// Plots are drawn under a temporary name (the extension picks the encoder) and renamed, so a
/// failed redraw never leaves a broken figure where a good one was.
fn tmp(dir: &Path, stem: &str, ext: &str) -> std::path::PathBuf {
    dir.join(format!(".{stem}.tmp.{ext}"))
}

fn publish(dir: &Path, stem: &str) -> Result<()> {
    for ext in ["png", "svg"] {
        let (from, to) = (tmp(dir, stem, ext), dir.join(format!("{stem}.{ext}")));
        std::fs::rename(&from, &to).map_err(|e| ExperimentError::io(&to, "writing", e))?;
    }
    Ok(())
}

/// Writes a grouped bar chart to `dir/stem.png` and `dir/stem.svg`.
pub fn grouped_bars(
    dir: &Path,
    stem: &str,
    title: &str,
    y_label: &str,
    groups: &[String],
    series: &[BarSeries],
) -> Result<()> {
    ensure_font();
    let (png, svg) = (tmp(dir, stem, "png"), tmp(dir, stem, "svg"));
    bars_on(
        BitMapBackend::new(&png, SIZE).into_drawing_area(),
        title,
        y_label,
        groups,
        series,
    )
    .map_err(err(stem))?;
    bars_on(
        SVGBackend::new(&svg, SIZE).into_drawing_area(),
        title,
        y_label,
        groups,
        series,
    )
    .map_err(err(stem))?;
    publish(dir, stem)
}

/// Writes a line chart to `dir/stem.png` and `dir/stem.svg`.
pub fn lines(
    dir: &Path,
    stem: &str,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[LineSeries],
) -> Result<()> {
    ensure_font();
    let (png, svg) = (tmp(dir, stem, "png"), tmp(dir, stem, "svg"));
    lines_on(
        BitMapBackend::new(&png, SIZE).into_drawing_area(),
        title,
        x_label,
        y_label,
        series,
    )
    .map_err(err(stem))?;
    lines_on(
        SVGBackend::new(&svg, SIZE).into_drawing_area(),
        title,
        x_label,
        y_label,
        series,
    )
    .map_err(err(stem))?;
    publish(dir, stem)
}

// The trade-off figure of a sweep ([`crate::sweep`]).

/// One curve of a trade-off panel.
#[derive(Debug, Clone)]
pub struct Curve {
    /// Legend label.
    pub name: String,
    /// `(x, mean, std)` points, x as swept (not yet on the log axis).
    pub points: Vec<(f64, f64, f64)>,
    /// Dashed (validation) or solid (test).
    pub dashed: bool,
    /// Palette index (a method keeps its colour across panels and splits).
    pub color: usize,
}

/// One panel: a y label and its curves.
#[derive(Debug, Clone)]
pub struct Panel {
    /// y axis label.
    pub y_label: String,
    /// Curves.
    pub curves: Vec<Curve>,
}

fn tradeoff_on<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    x_label: &str,
    log_x: bool,
    panels: &[Panel],
) -> std::result::Result<(), String> {
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let root = root
        .titled(title, ("sans-serif", 22))
        .map_err(|e| e.to_string())?;
    let areas = root.split_evenly((1, panels.len().max(1)));
    let tx = |x: f64| if log_x { x.log10() } else { x };
    for (panel, area) in panels.iter().zip(areas) {
        let pts = || panel.curves.iter().flat_map(|c| c.points.iter());
        let (x0, x1) = pts().fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
            (a.0.min(tx(p.0)), a.1.max(tx(p.0)))
        });
        let (y0, y1) =
            pts()
                .filter(|p| p.1.is_finite())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| {
                    let s = if p.2.is_finite() { p.2 } else { 0.0 };
                    (a.0.min(p.1 - s), a.1.max(p.1 + s))
                });
        let (x0, x1) = if x0.is_finite() && x1 > x0 {
            let pad = 0.05 * (x1 - x0);
            (x0 - pad, x1 + pad)
        } else if x0.is_finite() {
            (x0 - 1.0, x0 + 1.0)
        } else {
            (0.0, 1.0)
        };
        let (y0, y1) = if y0.is_finite() && y1 > y0 {
            let pad = 0.08 * (y1 - y0);
            (y0 - pad, y1 + pad)
        } else if y0.is_finite() {
            (y0 - 0.5 * y0.abs().max(1e-3), y0 + 0.5 * y0.abs().max(1e-3))
        } else {
            (0.0, 1.0)
        };
        let mut chart = ChartBuilder::on(&area)
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| e.to_string())?;
        let fmt_x = |x: &f64| {
            let v = if log_x { 10f64.powf(*x) } else { *x };
            format!("{v:.3}")
                .trim_end_matches('0')
                .trim_end_matches('.')
                .to_string()
        };
        chart
            .configure_mesh()
            .x_labels(6)
            .x_label_formatter(&fmt_x)
            .x_desc(if log_x {
                format!("{x_label} (log axis)")
            } else {
                x_label.to_string()
            })
            .y_desc(panel.y_label.as_str())
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| e.to_string())?;
        for c in &panel.curves {
            let col = color(c.color);
            let xy: Vec<(f64, f64)> = c
                .points
                .iter()
                .filter(|p| p.1.is_finite())
                .map(|p| (tx(p.0), p.1))
                .collect();
            let legend = move |(x, y): (i32, i32)| {
                PathElement::new(vec![(x, y), (x + 18, y)], col.stroke_width(3))
            };
            if c.dashed {
                chart
                    .draw_series(DashedLineSeries::new(xy.clone(), 8, 5, col.stroke_width(2)))
                    .map_err(|e| e.to_string())?
                    .label(c.name.clone())
                    .legend(legend);
                chart
                    .draw_series(xy.iter().map(|&p| Circle::new(p, 4, col.stroke_width(2))))
                    .map_err(|e| e.to_string())?;
            } else {
                chart
                    .draw_series(LineSeries_::new(xy.clone(), col.stroke_width(3)))
                    .map_err(|e| e.to_string())?
                    .label(c.name.clone())
                    .legend(legend);
                chart
                    .draw_series(xy.iter().map(|&p| Circle::new(p, 4, col.filled())))
                    .map_err(|e| e.to_string())?;
            }
            chart
                .draw_series(
                    c.points
                        .iter()
                        .filter(|p| p.1.is_finite() && p.2 > 0.0)
                        .map(|p| {
                            PathElement::new(
                                vec![(tx(p.0), p.1 - p.2), (tx(p.0), p.1 + p.2)],
                                col.stroke_width(1),
                            )
                        }),
                )
                .map_err(|e| e.to_string())?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| e.to_string())?;
    }
    root.present().map_err(|e| e.to_string())
}

/// Writes the trade-off figure of a sweep (panels side by side, x = the swept value, on a
/// log axis when `log_x`; validation dashed, test solid) to `dir/stem.png` and `.svg`.
pub fn tradeoff(
    dir: &Path,
    stem: &str,
    title: &str,
    x_label: &str,
    log_x: bool,
    panels: &[Panel],
) -> Result<()> {
    ensure_font();
    let size = (460 * panels.len().max(1) as u32, 520);
    let (png, svg) = (tmp(dir, stem, "png"), tmp(dir, stem, "svg"));
    tradeoff_on(
        BitMapBackend::new(&png, size).into_drawing_area(),
        title,
        x_label,
        log_x,
        panels,
    )
    .map_err(err(stem))?;
    tradeoff_on(
        SVGBackend::new(&svg, size).into_drawing_area(),
        title,
        x_label,
        log_x,
        panels,
    )
    .map_err(err(stem))?;
    publish(dir, stem)
}

/// One row of a sample strip: a modality's tiles, each `h x w` row-major values.
#[derive(Debug, Clone)]
pub struct TileRow {
    /// Modality name.
    pub name: String,
    /// One tile per sample.
    pub tiles: Vec<Vec<f32>>,
    /// Tile height (values).
    pub h: usize,
    /// Tile width (values).
    pub w: usize,
}

/// The drawable rows of a split's first `k` samples: images as they are (first channel, or
/// the mean of three), series as heat maps (time down, variables across); vectors are skipped.
pub fn preview_rows(
    manifest: &unioma_data::Manifest,
    split: &unioma_data::Split,
    k: usize,
) -> Vec<TileRow> {
    use unioma_data::ModalityKind;
    let mut rows = Vec::new();
    for spec in &manifest.modalities {
        let t = &split.modalities[&spec.name];
        let (h, w) = match spec.kind {
            ModalityKind::Image => (spec.shape[1], spec.shape[2]),
            ModalityKind::Series => (spec.shape[0], spec.shape[1]),
            ModalityKind::Vector => continue,
        };
        let per = t.len() / split.n.max(1);
        let channels = per / (h * w).max(1);
        let c = if spec.kind == ModalityKind::Image && channels == 3 {
            3
        } else {
            1
        };
        let flat = t.as_slice().expect("splits are contiguous");
        let tiles = (0..k.min(split.n))
            .map(|i| {
                let s = &flat[i * per..(i + 1) * per];
                (0..h * w)
                    .map(|p| (0..c).map(|ch| s[ch * h * w + p]).sum::<f32>() / c as f32)
                    .collect()
            })
            .collect();
        rows.push(TileRow {
            name: spec.name.clone(),
            tiles,
            h,
            w,
        });
    }
    rows
}

/// A grayscale PNG of `rows`: one row of 64-pixel tiles per modality, 4-pixel gaps, each row
/// min-max scaled over its tiles (non-finite values grey). `name` labels errors.
pub fn sample_strip(rows: &[TileRow], name: &str) -> Result<Vec<u8>> {
    const TILE: usize = 64;
    const GAP: usize = 4;
    let k = rows.iter().map(|r| r.tiles.len()).max().unwrap_or(0);
    let width = k * (TILE + GAP) + GAP;
    let height = rows.len() * (TILE + GAP) + GAP;
    let mut px = vec![255u8; width * height];
    for (r, row) in rows.iter().enumerate() {
        let (lo, hi) = row
            .tiles
            .iter()
            .flatten()
            .filter(|v| v.is_finite())
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let span = if hi > lo { hi - lo } else { 1.0 };
        for (c, tile) in row.tiles.iter().enumerate() {
            for y in 0..TILE {
                for x in 0..TILE {
                    let v = tile[(y * row.h / TILE) * row.w + x * row.w / TILE];
                    let g = if v.is_finite() {
                        (255.0 * (v - lo) / span).round() as u8
                    } else {
                        128
                    };
                    px[(GAP + r * (TILE + GAP) + y) * width + GAP + c * (TILE + GAP) + x] = g;
                }
            }
        }
    }
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, width as u32, height as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        let e = |e: png::EncodingError| ExperimentError::Plot {
            name: name.to_string(),
            message: format!("PNG encoding failed: {e}"),
        };
        let mut w = enc.write_header().map_err(e)?;
        w.write_image_data(&px).map_err(e)?;
    }
    Ok(bytes)
}
