//! Shared drawing pieces: the house style (fonts, colours, line widths),
//! axes with explicit ticks, clipped line series and point markers.
//!
//! Every axis is a plain f64 range with ticks chosen here
//! ([`Axis`]), so that log and symmetric-log axes are just transformed
//! linear ones and every figure gets the same tick density and label style.

use plotters::coord::Shift;
use std::ops::Range;

use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint, Ranged};
use plotters::prelude::*;

use super::DrawError;
use super::font::FAMILY;
use super::scale::{clip_polyline, linear_label, linear_ticks};

/// Title font size [px].
pub const TITLE_PX: f64 = 28.0;
/// Panel caption font size [px].
pub const CAPTION_PX: f64 = 19.0;
/// Axis description font size [px].
pub const DESC_PX: f64 = 19.0;
/// Tick label font size [px].
pub const TICK_PX: f64 = 16.0;
/// Legend font size [px].
pub const LEGEND_PX: f64 = 16.0;
/// Annotation font size [px].
pub const NOTE_PX: f64 = 15.0;

/// Colours of the runs (tab10 blue and orange), by run index.
pub const RUN_COLORS: [RGBColor; 2] = [RGBColor(31, 119, 180), RGBColor(255, 127, 14)];
/// Reference lines: f_d, limits, surface.
pub const REF_COLOR: RGBColor = RGBColor(40, 40, 40);
/// The settle band fill.
pub const BAND_COLOR: RGBColor = RGBColor(44, 160, 44);
/// Grid lines.
pub const GRID_COLOR: RGBColor = RGBColor(225, 225, 225);
/// Guides such as constant-ζ lines.
pub const GUIDE_COLOR: RGBColor = RGBColor(150, 150, 150);

/// Colour of run `i`.
pub fn run_color(i: usize) -> RGBColor {
    RUN_COLORS[i % RUN_COLORS.len()]
}

/// A text style of the house font.
pub fn text(px: f64) -> TextStyle<'static> {
    TextStyle::from((FAMILY, px).into_font())
}

/// One axis: range, ticks, their labels and the description.
pub struct Axis {
    /// Lower end of the range (axis coordinate).
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
    /// Tick positions (axis coordinate), inside [lo, hi].
    pub ticks: Vec<f64>,
    /// Tick label of an axis coordinate.
    pub label: Box<dyn Fn(f64) -> String>,
    /// Description with unit, e.g. "time t [s]".
    pub desc: String,
}

impl Axis {
    /// A linear axis with about `target` round ticks.
    pub fn linear(lo: f64, hi: f64, target: usize, desc: impl Into<String>) -> Self {
        let (ticks, step) = linear_ticks(lo, hi, target);
        Self {
            lo,
            hi,
            ticks,
            label: Box::new(move |v| linear_label(v, step)),
            desc: desc.into(),
        }
    }
}

/// A linear f64 coordinate whose ticks are exactly the ones given (no
/// minor grid). plotters' own `with_key_points` wrapper loses the f64
/// formatter, so this small coordinate replaces it.
#[derive(Debug, Clone)]
pub struct Ticked {
    lo: f64,
    hi: f64,
    ticks: Vec<f64>,
}

impl Ranged for Ticked {
    type ValueType = f64;
    type FormatOption = DefaultFormatting;

    fn range(&self) -> Range<f64> {
        self.lo..self.hi
    }

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        let span = self.hi - self.lo;
        let frac = if span != 0.0 {
            (v - self.lo) / span
        } else {
            0.5
        };
        let px = (limit.1 - limit.0) as f64 * frac;
        // Far-outside values (never drawn: series are clipped) stay finite.
        limit.0 + (px + 1e-3).floor().clamp(-1e7, 1e7) as i32
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.ticks.clone()
        }
    }
}

/// The coordinate system every chart uses.
pub type Coords = Cartesian2d<Ticked, Ticked>;
/// A chart on any backend.
pub type Chart<'a, DB> = ChartContext<'a, DB, Coords>;

/// Builds a chart on `area` with a caption (optional), draws its grid,
/// axes, ticks and axis descriptions. `y_label_px` is the width kept for
/// the y tick labels and description, so stacked panels line up.
pub fn chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    caption: Option<&str>,
    x: &Axis,
    y: &Axis,
    y_label_px: u32,
) -> Result<Chart<'a, DB>, DrawError> {
    let mut b = ChartBuilder::on(area);
    b.margin_top(8)
        .margin_right(28)
        .margin_left(8)
        .margin_bottom(4)
        .x_label_area_size(if x.desc.is_empty() { 30 } else { 52 })
        .y_label_area_size(y_label_px);
    if let Some(c) = caption {
        b.caption(c, text(CAPTION_PX));
    }
    let mut ch = b.build_cartesian_2d(
        Ticked {
            lo: x.lo,
            hi: x.hi,
            ticks: x.ticks.clone(),
        },
        Ticked {
            lo: y.lo,
            hi: y.hi,
            ticks: y.ticks.clone(),
        },
    )?;
    let xf = |v: &f64| (x.label)(*v);
    let yf = |v: &f64| (y.label)(*v);
    ch.configure_mesh()
        .bold_line_style(GRID_COLOR.stroke_width(1))
        .light_line_style(TRANSPARENT)
        .axis_style(BLACK.stroke_width(1))
        .label_style(text(TICK_PX))
        .axis_desc_style(text(DESC_PX))
        .x_label_formatter(&xf)
        .y_label_formatter(&yf)
        .x_desc(x.desc.as_str())
        .y_desc(y.desc.as_str())
        .draw()?;
    Ok(ch)
}

/// A line through `pts` (chart coordinates), clipped to the chart, solid
/// or dashed.
pub fn line<DB: DrawingBackend>(
    ch: &mut Chart<'_, DB>,
    pts: &[(f64, f64)],
    style: ShapeStyle,
    dashed: bool,
) -> Result<(), DrawError> {
    let xr = ch.x_range();
    let yr = ch.y_range();
    for piece in clip_polyline(pts, (xr.start, xr.end), (yr.start, yr.end)) {
        if dashed {
            ch.draw_series(DashedLineSeries::new(piece, 9, 6, style))?;
        } else {
            ch.draw_series(LineSeries::new(piece, style))?;
        }
    }
    Ok(())
}

/// A horizontal line across the chart at `y`.
pub fn hline<DB: DrawingBackend>(
    ch: &mut Chart<'_, DB>,
    y: f64,
    style: ShapeStyle,
    dashed: bool,
) -> Result<(), DrawError> {
    let xr = ch.x_range();
    line(ch, &[(xr.start, y), (xr.end, y)], style, dashed)
}

/// A vertical line across the chart at `x`.
pub fn vline<DB: DrawingBackend>(
    ch: &mut Chart<'_, DB>,
    x: f64,
    style: ShapeStyle,
    dashed: bool,
) -> Result<(), DrawError> {
    let yr = ch.y_range();
    line(ch, &[(x, yr.start), (x, yr.end)], style, dashed)
}

/// A filled horizontal band between `y0` and `y1` across the chart.
pub fn hband<DB: DrawingBackend>(
    ch: &mut Chart<'_, DB>,
    y0: f64,
    y1: f64,
    color: RGBAColor,
) -> Result<(), DrawError> {
    let xr = ch.x_range();
    let yr = ch.y_range();
    let (a, b) = (y0.max(yr.start), y1.min(yr.end));
    if a < b {
        ch.draw_series(std::iter::once(Rectangle::new(
            [(xr.start, a), (xr.end, b)],
            color.filled(),
        )))?;
    }
    Ok(())
}

/// Point markers, drawn in pixels around each point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Marker {
    /// An open circle.
    HollowCircle,
    /// A filled square.
    FilledSquare,
    /// A diagonal cross ×.
    Cross,
    /// An open upward triangle.
    HollowTriangle,
    /// A filled circle.
    FilledCircle,
}

/// Draws `kind` at pixel position `at` of a plain (pixel) drawing area.
pub fn marker_px<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    at: (i32, i32),
    kind: Marker,
    color: RGBColor,
) -> Result<(), DrawError> {
    let (x, y) = at;
    let stroke = color.stroke_width(2);
    match kind {
        Marker::HollowCircle => area.draw(&Circle::new((x, y), 7, stroke))?,
        Marker::FilledCircle => area.draw(&Circle::new((x, y), 5, color.filled()))?,
        Marker::FilledSquare => area.draw(&Rectangle::new(
            [(x - 5, y - 5), (x + 5, y + 5)],
            color.filled(),
        ))?,
        Marker::Cross => {
            area.draw(&PathElement::new(
                vec![(x - 6, y - 6), (x + 6, y + 6)],
                stroke,
            ))?;
            area.draw(&PathElement::new(
                vec![(x - 6, y + 6), (x + 6, y - 6)],
                stroke,
            ))?;
        }
        Marker::HollowTriangle => area.draw(&PathElement::new(
            vec![(x, y - 8), (x + 7, y + 5), (x - 7, y + 5), (x, y - 8)],
            stroke,
        ))?,
    }
    Ok(())
}

/// Draws markers at chart coordinates `pts` that lie inside the chart.
pub fn markers<DB: DrawingBackend>(
    ch: &Chart<'_, DB>,
    pts: &[(f64, f64)],
    kind: Marker,
    color: RGBColor,
) -> Result<(), DrawError> {
    let xr = ch.x_range();
    let yr = ch.y_range();
    let area = ch.plotting_area().strip_coord_spec();
    let (ox, oy) = ch.plotting_area().get_base_pixel();
    for &(px, py) in pts {
        if px < xr.start || px > xr.end || py < yr.start || py > yr.end {
            continue;
        }
        let (bx, by) = ch.backend_coord(&(px, py));
        marker_px(&area, (bx - ox, by - oy), kind, color)?;
    }
    Ok(())
}

/// Writes `msg` centred in `area` (for an empty figure).
pub fn centered_note<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    msg: &str,
) -> Result<(), DrawError> {
    let (w, h) = area.dim_in_pixel();
    let style = text(DESC_PX)
        .color(&REF_COLOR)
        .pos(plotters::style::text_anchor::Pos::new(
            plotters::style::text_anchor::HPos::Center,
            plotters::style::text_anchor::VPos::Center,
        ));
    area.draw_text(msg, &style, (w as i32 / 2, h as i32 / 2))?;
    Ok(())
}
