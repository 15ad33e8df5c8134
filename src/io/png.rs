//! PNG output: linear RGB clamped to [0, 1], sRGB-encoded (or left linear), alpha = coverage.

use std::path::Path;

use image::ImageEncoder;

use crate::error::{Error, Result};
use crate::metrics::srgb8;

/// How linear values become 8-bit levels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Encoding {
    /// The sRGB transfer curve (the default).
    #[default]
    Srgb,
    /// Plain linear quantisation.
    Linear,
}

/// 8-bit RGBA of linear pixels.
pub fn to_rgba8(pixels: &[[f32; 4]], encoding: Encoding) -> Vec<u8> {
    let mut out = Vec::with_capacity(pixels.len() * 4);
    for p in pixels {
        for &c in &p[..3] {
            out.push(match encoding {
                Encoding::Srgb => srgb8(c as f64),
                Encoding::Linear => {
                    let x = if c.is_nan() { 0.0 } else { c.clamp(0.0, 1.0) };
                    (x * 255.0 + 0.5) as u8
                }
            });
        }
        out.push(if p[3] > 0.0 { 255 } else { 0 });
    }
    out
}

/// Encodes RGBA8 as PNG bytes.
pub fn encode(width: u32, height: u32, rgba: &[u8]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(rgba, width, height, image::ExtendedColorType::Rgba8)
        .map_err(|e| Error::Usage(format!("encoding PNG: {e}")))?;
    Ok(out)
}

/// Writes linear pixels as a PNG, atomically.
pub fn write(path: &Path, width: u32, height: u32, pixels: &[[f32; 4]], encoding: Encoding) -> Result<()> {
    let bytes = encode(width, height, &to_rgba8(pixels, encoding))?;
    super::write_atomic(path, &bytes)
}

/// Reads a PNG as RGBA8 (for tests).
pub fn read(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    let img = image::open(path)
        .map_err(|e| Error::input(path.display().to_string(), "file", format!("not a readable PNG: {e}")))?
        .to_rgba8();
    Ok((img.width(), img.height(), img.into_raw()))
}
