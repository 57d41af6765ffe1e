//! A legend laid out as a strip of its own between the title and the
//! plots.
//!
//! plotters' built-in legend box sits inside the plot and covers data
//! wherever it is put; impact traces fill most corners. A strip above the
//! panels never overlaps anything, wraps onto more rows when the labels are
//! long, and serves figures with several panels once.

use plotters::coord::Shift;
use plotters::prelude::*;

use super::DrawError;
use super::plot::{LEGEND_PX, Marker, marker_px, text};

/// What an entry shows in front of its label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Swatch {
    /// A line sample.
    Line {
        /// Colour.
        color: RGBColor,
        /// Width [px].
        width: u32,
        /// Dashed or solid.
        dashed: bool,
    },
    /// A point marker.
    Marker(Marker, RGBColor),
    /// A filled patch (bands, histogram bars).
    Patch(RGBAColor),
}

/// One legend entry.
#[derive(Debug, Clone, PartialEq)]
pub struct Item {
    /// The label.
    pub label: String,
    /// Its swatch.
    pub swatch: Swatch,
    /// Start a new row with this entry.
    pub new_row: bool,
}

impl Item {
    /// An entry.
    pub fn new(label: impl Into<String>, swatch: Swatch) -> Self {
        Self {
            label: label.into(),
            swatch,
            new_row: false,
        }
    }

    /// The same entry, starting a new legend row.
    pub fn on_new_row(mut self) -> Self {
        self.new_row = true;
        self
    }
}

const SWATCH_W: i32 = 34;
const GAP_AFTER_SWATCH: i32 = 8;
const GAP_BETWEEN: i32 = 30;
const ROW_H: i32 = 26;
const SIDE_MARGIN: i32 = 20;

fn label_width(label: &str) -> i32 {
    text(LEGEND_PX)
        .font
        .box_size(label)
        .map(|(w, _)| w as i32)
        .unwrap_or(label.chars().count() as i32 * 9)
}

/// Rows of (item index, entry width), wrapped to `width` pixels.
fn rows(items: &[Item], width: i32) -> Vec<Vec<(usize, i32)>> {
    let avail = (width - 2 * SIDE_MARGIN).max(1);
    let mut out: Vec<Vec<(usize, i32)>> = Vec::new();
    let mut used = 0;
    for (i, it) in items.iter().enumerate() {
        let w = SWATCH_W + GAP_AFTER_SWATCH + label_width(&it.label);
        let need = if used == 0 { w } else { used + GAP_BETWEEN + w };
        match out.last_mut() {
            Some(row) if need <= avail && !it.new_row => {
                row.push((i, w));
                used = need;
            }
            _ => {
                out.push(vec![(i, w)]);
                used = w;
            }
        }
    }
    out
}

/// Height [px] the strip needs for `items` in an area `width` pixels wide.
pub fn height(items: &[Item], width: u32) -> u32 {
    let n = rows(items, width as i32).len() as i32;
    (n * ROW_H + 8).max(0) as u32
}

/// Draws the strip into `area` (as tall as [`height`] says), each row
/// centred.
pub fn draw<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    items: &[Item],
) -> Result<(), DrawError> {
    let (w, _) = area.dim_in_pixel();
    let style = text(LEGEND_PX).pos(plotters::style::text_anchor::Pos::new(
        plotters::style::text_anchor::HPos::Left,
        plotters::style::text_anchor::VPos::Center,
    ));
    for (r, row) in rows(items, w as i32).iter().enumerate() {
        let total: i32 =
            row.iter().map(|(_, w)| w).sum::<i32>() + GAP_BETWEEN * (row.len() as i32 - 1);
        let mut x = ((w as i32 - total) / 2).max(SIDE_MARGIN);
        let y = 4 + r as i32 * ROW_H + ROW_H / 2;
        for &(i, width) in row {
            let it = &items[i];
            match it.swatch {
                Swatch::Line {
                    color,
                    width: lw,
                    dashed,
                } => {
                    let st = color.stroke_width(lw);
                    if dashed {
                        for k in 0..3 {
                            let x0 = x + k * 13;
                            area.draw(&PathElement::new(
                                vec![(x0, y), ((x0 + 8).min(x + SWATCH_W), y)],
                                st,
                            ))?;
                        }
                    } else {
                        area.draw(&PathElement::new(vec![(x, y), (x + SWATCH_W, y)], st))?;
                    }
                }
                Swatch::Marker(kind, color) => marker_px(area, (x + SWATCH_W / 2, y), kind, color)?,
                Swatch::Patch(color) => {
                    area.draw(&Rectangle::new(
                        [(x + 2, y - 7), (x + SWATCH_W - 2, y + 7)],
                        color.filled(),
                    ))?;
                }
            }
            area.draw_text(&it.label, &style, (x + SWATCH_W + GAP_AFTER_SWATCH, y))?;
            x += width + GAP_BETWEEN;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_legends_wrap_onto_more_rows() {
        assert!(super::super::font::ensure_registered());
        let sw = Swatch::Patch(RGBColor(0, 0, 0).to_rgba());
        let few = vec![Item::new("a", sw), Item::new("b", sw)];
        assert_eq!(rows(&few, 1200).len(), 1);
        let many: Vec<Item> = (0..12)
            .map(|i| Item::new(format!("a fairly long legend entry number {i}"), sw))
            .collect();
        let r = rows(&many, 1200);
        assert!(r.len() >= 3, "{}", r.len());
        for row in &r {
            let total: i32 =
                row.iter().map(|(_, w)| w).sum::<i32>() + GAP_BETWEEN * (row.len() as i32 - 1);
            assert!(total <= 1200 - 2 * SIDE_MARGIN || row.len() == 1);
        }
        assert_eq!(r.iter().map(Vec::len).sum::<usize>(), 12);
        assert!(height(&many, 1200) > height(&few, 1200));
        let broken = vec![Item::new("a", sw), Item::new("b", sw).on_new_row()];
        assert_eq!(rows(&broken, 1200).len(), 2);
    }
}
