//! The embedded figure font.
//!
//! plotters' bitmap backend rasterises text itself (through ab_glyph), and a
//! lab PC, a CI runner or a container often has no system fonts at all. So
//! the report carries its own: DejaVu Sans (Bitstream Vera licence, see
//! `assets/DejaVuSans-LICENSE.txt`), registered once under the family name
//! [`FAMILY`]. It covers Greek, superscripts and the minus sign that the
//! axis labels use. SVG output names the same generic family, so viewers
//! render it with their own sans-serif face at nearly the same metrics.

use std::sync::OnceLock;

use plotters::style::{FontStyle, register_font};

/// The family name every figure uses for text.
pub const FAMILY: &str = "sans-serif";

/// DejaVu Sans, version 2.37 (Debian `fonts-dejavu-core`).
pub(crate) static DEJAVU_SANS: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

static REGISTERED: OnceLock<bool> = OnceLock::new();

/// Registers the embedded font with plotters (idempotent, thread-safe).
/// Returns false if plotters rejected the font data.
pub fn ensure_registered() -> bool {
    *REGISTERED.get_or_init(|| {
        [
            FontStyle::Normal,
            FontStyle::Bold,
            FontStyle::Italic,
            FontStyle::Oblique,
        ]
        .into_iter()
        .all(|style| register_font(FAMILY, style, DEJAVU_SANS).is_ok())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_font_registers_and_measures_text() {
        assert!(ensure_registered());
        let style = plotters::style::TextStyle::from((FAMILY, 20.0));
        let font = &style.font;
        let (w, h) = font.box_size("ζ = 0.30, 10³ µs").unwrap();
        assert!(w > 50 && h > 5, "{w}×{h}");
    }
}
