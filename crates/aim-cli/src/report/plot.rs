//! Figures as PNG bytes: line panels with spread bands (plotters on an RGB buffer, the DejaVu
//! Sans font embedded so no system font is needed), and overlays on a map image.

use plotters::coord::Shift;
use plotters::prelude::*;

/// The font every figure uses (DejaVu Sans, registered once as "sans-serif").
const FONT: &str = "sans-serif";
static FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).map_err(|_| ()).expect("the embedded font parses");
    });
}

/// Sizes of text in pixels.
pub const TITLE_PX: u32 = 30;
const PANEL_TITLE_PX: u32 = 24;
const AXIS_PX: u32 = 20;
const TICK_PX: u32 = 17;
const LEGEND_PX: u32 = 18;

/// One line (and optional band) of a panel.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub color: RGBColor,
    /// (x, y), sorted by x.
    pub points: Vec<(f64, f64)>,
    /// (x, low, high) of the spread band, sorted by x.
    pub band: Vec<(f64, f64, f64)>,
    pub dashed: bool,
    /// Draw dots instead of a line.
    pub dots: bool,
}

impl Series {
    pub fn line(label: impl Into<String>, color: RGBColor, points: Vec<(f64, f64)>) -> Self {
        Self { label: label.into(), color, points, band: Vec::new(), dashed: false, dots: false }
    }
}

/// A shaded x-interval (e.g. where the expert would take over).
#[derive(Debug, Clone)]
pub struct Span {
    pub from: f64,
    pub to: f64,
    pub color: RGBColor,
}

/// One chart of a figure.
#[derive(Debug, Clone, Default)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Fixed y range; default: the data's, padded.
    pub y_range: Option<(f64, f64)>,
    pub spans: Vec<Span>,
    /// Labels of the spans for the legend: (label, color).
    pub span_labels: Vec<(String, RGBColor)>,
    /// Where the legend goes.
    pub legend_upper: bool,
    /// No legend in the panel (the figure has a shared one).
    pub no_legend: bool,
}

fn err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing a figure: {e:?}")
}

/// Draws `panels` in a grid of `cols` columns under `title`, with a shared legend strip at the
/// bottom when `legend` is not empty; returns PNG bytes.
pub fn panels_png(title: &str, panels: &[Panel], cols: usize, panel_size: (u32, u32), legend: &[(String, RGBColor)]) -> anyhow::Result<Vec<u8>> {
    register_font();
    let cols = cols.max(1).min(panels.len().max(1));
    let rows = panels.len().div_ceil(cols).max(1);
    let strip = if legend.is_empty() { 0 } else { 46 };
    let (w, h) = (panel_size.0 * cols as u32, panel_size.1 * rows as u32 + 50 + strip);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(err)?;
        let body = root.titled(title, (FONT, TITLE_PX)).map_err(err)?;
        let (body, bottom) = body.split_vertically(body.dim_in_pixel().1 - strip);
        if !legend.is_empty() {
            let widths: Vec<i32> = legend.iter().map(|(l, _)| 44 + (l.chars().count() as f64 * LEGEND_PX as f64 * 0.56) as i32).collect();
            let total: i32 = widths.iter().sum();
            let mut x = ((w as i32 - total) / 2).max(10);
            for ((label, color), wd) in legend.iter().zip(widths) {
                bottom.draw(&PathElement::new(vec![(x, 20), (x + 26, 20)], color.stroke_width(4))).map_err(err)?;
                bottom.draw(&Text::new(label.clone(), (x + 32, 11), (FONT, LEGEND_PX).into_font().color(&BLACK))).map_err(err)?;
                x += wd;
            }
        }
        let areas = body.split_evenly((rows, cols));
        for (p, area) in panels.iter().zip(areas.iter()) {
            draw_panel(p, area)?;
        }
        root.present().map_err(err)?;
    }
    crate::commands::render::encode_png(w, h, &buf)
}

fn bounds(p: &Panel) -> ((f64, f64), (f64, f64)) {
    let xs = p.series.iter().flat_map(|s| s.points.iter().map(|q| q.0).chain(s.band.iter().map(|b| b.0))).chain(p.spans.iter().flat_map(|s| [s.from, s.to]));
    let (mut x0, mut x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
    if !x0.is_finite() {
        (x0, x1) = (0.0, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let y = match p.y_range {
        Some(r) => r,
        None => {
            let ys = p.series.iter().flat_map(|s| s.points.iter().map(|q| q.1).chain(s.band.iter().flat_map(|b| [b.1, b.2])));
            let (mut y0, mut y1) = ys.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), y| (a.min(y), b.max(y)));
            if !y0.is_finite() {
                (y0, y1) = (0.0, 1.0);
            }
            let pad = ((y1 - y0) * 0.05).max(1e-6);
            (y0 - pad, y1 + pad)
        }
    };
    ((x0, x1), y)
}

/// Tick labels with as many decimals as the axis' span needs (steps: none).
fn tick_format(span: f64) -> impl Fn(f64) -> String {
    let decimals = if span >= 20.0 { 0 } else { ((-(span / 5.0).log10()).ceil() as i64).clamp(1, 6) as usize };
    move |v| {
        let v = if v.abs() < 1e-9 { 0.0 } else { v };
        if decimals == 0 && v.abs() >= 10_000.0 {
            format!("{:.0}K", v / 1000.0)
        } else {
            format!("{v:.decimals$}")
        }
    }
}

fn draw_panel(p: &Panel, area: &DrawingArea<BitMapBackend<'_>, Shift>) -> anyhow::Result<()> {
    let ((x0, x1), (y0, y1)) = bounds(p);
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FONT, PANEL_TITLE_PX))
        .margin(14)
        .x_label_area_size(55)
        .y_label_area_size(80)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    let (xf, yf) = (tick_format(x1 - x0), tick_format(y1 - y0));
    chart
        .configure_mesh()
        .x_label_formatter(&|v| xf(*v))
        .y_label_formatter(&|v| yf(*v))
        .x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .axis_desc_style((FONT, AXIS_PX))
        .label_style((FONT, TICK_PX))
        .light_line_style(RGBColor(235, 235, 235))
        .x_labels(6)
        .y_labels(6)
        .draw()
        .map_err(err)?;
    for s in &p.spans {
        chart.draw_series(std::iter::once(Rectangle::new([(s.from, y0), (s.to, y1)], s.color.mix(0.25).filled()))).map_err(err)?;
    }
    for (label, color) in &p.span_labels {
        let c = *color;
        chart
            .draw_series(std::iter::empty::<Rectangle<(f64, f64)>>())
            .map_err(err)?
            .label(label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 7), (x + 22, y + 7)], c.mix(0.35).filled()));
    }
    for s in &p.series {
        if s.band.len() >= 2 {
            let mut poly: Vec<(f64, f64)> = s.band.iter().map(|b| (b.0, b.2)).collect();
            poly.extend(s.band.iter().rev().map(|b| (b.0, b.1)));
            chart.draw_series(std::iter::once(Polygon::new(poly, s.color.mix(0.18).filled()))).map_err(err)?;
        }
    }
    for s in &p.series {
        let c = s.color;
        let style = c.stroke_width(3);
        let anno = if s.dots {
            chart.draw_series(s.points.iter().map(|&q| Circle::new(q, 3, c.filled()))).map_err(err)?
        } else if s.dashed {
            chart.draw_series(DashedLineSeries::new(s.points.iter().copied(), 10, 6, style)).map_err(err)?
        } else {
            chart.draw_series(LineSeries::new(s.points.iter().copied(), style)).map_err(err)?
        };
        if !s.label.is_empty() {
            let dashed = s.dashed;
            anno.label(&s.label).legend(move |(x, y)| {
                if dashed {
                    PathElement::new(vec![(x, y), (x + 9, y)], c.stroke_width(3))
                } else {
                    PathElement::new(vec![(x, y), (x + 22, y)], c.stroke_width(3))
                }
            });
        }
    }
    if !p.no_legend && (p.series.iter().any(|s| !s.label.is_empty()) || !p.span_labels.is_empty()) {
        chart
            .configure_series_labels()
            .position(if p.legend_upper { SeriesLabelPosition::UpperRight } else { SeriesLabelPosition::LowerRight })
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .label_font((FONT, LEGEND_PX))
            .draw()
            .map_err(err)?;
    }
    Ok(())
}

/// A mark on a map overlay, in pixel coordinates of the map image.
#[derive(Debug, Clone)]
pub enum Mark {
    Arrow { from: (f64, f64), to: (f64, f64), color: RGBColor },
    Ring { at: (f64, f64), radius: u32, color: RGBColor },
}

/// One map with marks, captioned.
pub struct MapPanel {
    pub caption: String,
    /// RGB8 pixels of the map.
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
    pub marks: Vec<Mark>,
}

/// Maps side by side under `title` with a legend line; returns PNG bytes.
pub fn maps_png(title: &str, maps: &[MapPanel], legend: &[(String, RGBColor)]) -> anyhow::Result<Vec<u8>> {
    register_font();
    let (cap_h, title_h, legend_h) = (40u32, 50u32, 44u32);
    let mw = maps.iter().map(|m| m.width as u32).max().unwrap_or(200);
    let mh = maps.iter().map(|m| m.height as u32).max().unwrap_or(200);
    let (w, h) = ((mw * maps.len().max(1) as u32).max(900), title_h + cap_h + mh + legend_h);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    // The maps first, pixel by pixel.
    for (i, m) in maps.iter().enumerate() {
        let ox = i as u32 * mw;
        for row in 0..m.height {
            let dst = (((title_h + cap_h) as usize + row) * w as usize + ox as usize) * 3;
            buf[dst..dst + m.width * 3].copy_from_slice(&m.rgb[row * m.width * 3..(row + 1) * m.width * 3]);
        }
    }
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let font = |px: u32| (FONT, px).into_font();
        root.draw(&Text::new(title.to_string(), (14, 10), font(TITLE_PX).color(&BLACK))).map_err(err)?;
        for (i, m) in maps.iter().enumerate() {
            let ox = (i as u32 * mw) as i32;
            let oy = (title_h + cap_h) as i32;
            root.draw(&Text::new(m.caption.clone(), (ox + 10, title_h as i32 + 6), font(PANEL_TITLE_PX).color(&BLACK))).map_err(err)?;
            let px = |p: (f64, f64)| (ox + p.0.round() as i32, oy + p.1.round() as i32);
            for mark in &m.marks {
                match mark {
                    Mark::Arrow { from, to, color } => {
                        let (a, b) = (px(*from), px(*to));
                        root.draw(&PathElement::new(vec![a, b], color.stroke_width(2))).map_err(err)?;
                        root.draw(&Circle::new(b, 2, color.filled())).map_err(err)?;
                    }
                    Mark::Ring { at, radius, color } => root.draw(&Circle::new(px(*at), *radius, color.stroke_width(2))).map_err(err)?,
                }
            }
        }
        let mut x = 14i32;
        let y = (h - legend_h + 10) as i32;
        for (label, color) in legend {
            root.draw(&Circle::new((x + 8, y + 10), 7, color.filled())).map_err(err)?;
            root.draw(&Text::new(label.clone(), (x + 22, y), font(LEGEND_PX).color(&BLACK))).map_err(err)?;
            x += 40 + 10 * label.len() as i32;
        }
        root.present().map_err(err)?;
    }
    crate::commands::render::encode_png(w, h, &buf)
}
