//! What the plots of reports and training share: the embedded DejaVu Sans that plotters
//! draws labels with, and writing an RGB buffer as a PNG.

use std::path::Path;

use anyhow::{Context, Result};
use plotters::style::FontStyle;

/// The font family the plots name; [`register_font`] makes it the embedded DejaVu Sans.
pub const FONT: &str = "sans-serif";

/// Registers the embedded font once (plotters looks fonts up by family name).
pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");
        // The font ships with the binary; a failure here would be a build defect.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, bytes);
    });
}

/// Writes an RGB buffer of `w` x `h` px as a PNG.
pub fn write_png(path: &Path, rgb: &[u8], (w, h): (u32, u32)) -> Result<()> {
    let file = std::fs::File::create(path).with_context(|| format!("{}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(())
}
