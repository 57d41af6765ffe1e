//! The PNG backend: plotters' bitmap backend with correct glyph placement.
//!
//! plotters 0.3.7 rasterises ab_glyph text by placing each glyph's bitmap at
//! the pen position while ignoring the glyph's own left bearing, so letters
//! such as "t" and "y" drift into their neighbours ("displacemen t"). This
//! wrapper delegates every primitive to `BitMapBackend` and draws text
//! itself: each glyph is outlined at its sub-pixel pen position and its
//! pixel bounds are honoured. The text box (and so every anchor plotters
//! computed) is the one plotters estimates, so layouts do not move; the
//! baseline is put where the capital letters sit centred in that box.
//! Text is always set in the embedded font ([`super::font`]).

use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};
use plotters::backend::BitMapBackend;
use plotters::prelude::DrawingBackend;
use plotters::style::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind, rasterizer,
};

/// `BitMapBackend` with its own text rasteriser.
pub(crate) struct PngBackend<'a> {
    inner: BitMapBackend<'a>,
    font: Option<FontRef<'static>>,
}

impl<'a> PngBackend<'a> {
    /// A PNG of `size` pixels written to `path` on `present`.
    pub fn new(path: &'a std::path::Path, size: (u32, u32)) -> Self {
        Self {
            inner: BitMapBackend::new(path, size),
            font: FontRef::try_from_slice(super::font::DEJAVU_SANS).ok(),
        }
    }
}

type Err<'a> = DrawingErrorKind<<BitMapBackend<'a> as DrawingBackend>::ErrorType>;

impl<'a> DrawingBackend for PngBackend<'a> {
    type ErrorType = <BitMapBackend<'a> as DrawingBackend>::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.inner.get_size()
    }

    fn ensure_prepared(&mut self) -> Result<(), Err<'a>> {
        self.inner.ensure_prepared()
    }

    fn present(&mut self) -> Result<(), Err<'a>> {
        self.inner.present()
    }

    fn draw_pixel(&mut self, point: BackendCoord, color: BackendColor) -> Result<(), Err<'a>> {
        self.inner.draw_pixel(point, color)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), Err<'a>> {
        self.inner.draw_line(from, to, style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), Err<'a>> {
        self.inner.draw_rect(upper_left, bottom_right, style, fill)
    }

    /// Wide lines are drawn segment by segment with round joins. plotters
    /// polygonises a whole wide polyline with mitred joins, and at the
    /// sharp turns of an impact spike a mitre shoots far out of the plot.
    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), Err<'a>> {
        let w = style.stroke_width();
        if w <= 1 || style.color().alpha == 0.0 {
            return self.inner.draw_path(path, style);
        }
        let mut pts: Vec<BackendCoord> = path.into_iter().collect();
        pts.dedup();
        let color = style.color();
        if pts.len() == 1 {
            return self.inner.draw_circle(pts[0], w / 2, &color, true);
        }
        for (k, seg) in pts.windows(2).enumerate() {
            let quad = rasterizer::polygonize(seg, w);
            self.inner.fill_polygon(quad, &color)?;
            if k > 0 {
                self.inner.draw_circle(seg[0], w / 2, &color, true)?;
            }
        }
        Ok(())
    }

    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), Err<'a>> {
        self.inner.draw_circle(center, radius, style, fill)
    }

    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), Err<'a>> {
        self.inner.fill_polygon(vert, style)
    }

    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), Err<'a>> {
        self.inner.blit_bitmap(pos, size, src)
    }

    fn estimate_text_size<S: BackendTextStyle>(
        &self,
        text: &str,
        style: &S,
    ) -> Result<(u32, u32), Err<'a>> {
        self.inner.estimate_text_size(text, style)
    }

    fn draw_text<S: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        pos: BackendCoord,
    ) -> Result<(), Err<'a>> {
        let Some(font) = self.font.clone() else {
            return self.inner.draw_text(text, style, pos);
        };
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let ((x0, y0), (x1, y1)) = style
            .layout_box(text)
            .map_err(|e| DrawingErrorKind::FontError(Box::new(e)))?;
        let (width, height) = (x1 - x0, y1 - y0);
        let dx = match style.anchor().h_pos {
            HPos::Left => 0,
            HPos::Right => -width,
            HPos::Center => -width / 2,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0,
            VPos::Center => -height / 2,
            VPos::Bottom => -height,
        };
        let scale = PxScale::from(style.size() as f32);
        let scaled = font.as_scaled(scale);
        let cap = font
            .outline_glyph(scaled.scaled_glyph('H'))
            .map_or(0.7 * scale.y, |g| -g.px_bounds().min.y);
        let baseline = 0.5 * (height as f32 + cap);

        let mut pixels: Vec<(i32, i32, f32)> = Vec::new();
        let mut caret = 0.0_f32;
        let mut prev = None;
        for c in text.chars() {
            let id = font.glyph_id(c);
            if let Some(p) = prev {
                caret += scaled.kern(p, id);
            }
            let glyph = id.with_scale_and_position(scale, point(caret, baseline));
            if let Some(outline) = font.outline_glyph(glyph) {
                let b = outline.px_bounds();
                let (bx, by) = (b.min.x as i32, b.min.y as i32);
                outline.draw(|gx, gy, cov| {
                    if cov > 0.0 {
                        pixels.push((bx + gx as i32, by + gy as i32, cov.min(1.0)));
                    }
                });
            }
            caret += scaled.h_advance(id);
            prev = Some(id);
        }

        let trans = style.transform();
        let (w, h) = self.inner.get_size();
        for (x, y, cov) in pixels {
            let (x, y) = trans.transform(x + dx - x0, y + dy - y0);
            let (x, y) = (pos.0 + x, pos.1 + y);
            if x >= 0 && y >= 0 && x < w as i32 && y < h as i32 {
                self.inner.draw_pixel(
                    (x, y),
                    BackendColor {
                        alpha: color.alpha * f64::from(cov),
                        rgb: color.rgb,
                    },
                )?;
            }
        }
        Ok(())
    }
}
