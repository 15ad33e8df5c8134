//! PNG output: linear RGB clamped to [0, 1], sRGB-encoded (or left linear), alpha = coverage (straight,
//! not premultiplied).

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

/// 8-bit RGBA of linear pixels whose colour is premultiplied by their coverage (alpha), as vkphong's
/// outputs are (a supersampled render's box filter averages background zeros in). PNG's alpha is
/// straight, so a partly covered pixel's colour is divided by its coverage before it is encoded, and
/// alpha is the coverage in 8 bits. Quantisation rounds to nearest, in f64.
pub fn to_rgba8(pixels: &[[f32; 4]], encoding: Encoding) -> Vec<u8> {
    let mut out = Vec::with_capacity(pixels.len() * 4);
    for p in pixels {
        let a = if p[3].is_nan() { 0.0 } else { (p[3] as f64).clamp(0.0, 1.0) };
        let straight = if a > 0.0 && a < 1.0 { 1.0 / a } else { 1.0 };
        for &c in &p[..3] {
            let c = c as f64 * straight;
            out.push(match encoding {
                Encoding::Srgb => srgb8(c),
                Encoding::Linear => {
                    let x = if c.is_nan() { 0.0 } else { c.clamp(0.0, 1.0) };
                    (x * 255.0).round() as u8
                }
            });
        }
        out.push((a * 255.0).round() as u8);
    }
    out
}

/// Encodes RGBA8 as PNG bytes.
pub fn encode(width: u32, height: u32, rgba: &[u8]) -> Result<Vec<u8>> {
    let want = width as u64 * height as u64 * 4;
    if rgba.len() as u64 != want {
        return Err(Error::Usage(format!(
            "encoding PNG: {} bytes of RGBA8 for a {width}x{height} image, which needs {want}",
            rgba.len()
        )));
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pixel_count_that_does_not_match_the_size_is_an_error() {
        assert!(encode(2, 2, &[0; 12]).is_err());
        assert!(encode(2, 2, &[0; 16]).is_ok());
        assert!(write(Path::new("/nonexistent/never.png"), 2, 2, &[[0.0; 4]; 3], Encoding::Srgb).is_err());
    }

    #[test]
    fn alpha_is_the_coverage_and_colour_is_straight() {
        // A half-covered pixel of a supersampled render holds half its colour (premultiplied).
        let px = [[0.25, 0.1, 0.0, 0.5], [0.5, 0.2, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [0.01, 0.0, 0.0, 0.111]];
        let out = to_rgba8(&px, Encoding::Linear);
        assert_eq!(&out[0..4], &[128, 51, 0, 128]);
        assert_eq!(&out[0..3], &out[4..7], "the same straight colour as the covered pixel");
        assert_eq!(out[7], 255);
        assert_eq!(&out[8..12], &[0, 0, 0, 0]);
        assert_eq!(out[15], 28); // round(0.111 x 255)
        let srgb = to_rgba8(&px[..2], Encoding::Srgb);
        assert_eq!(&srgb[0..3], &srgb[4..7]);
    }

    #[test]
    fn linear_levels_round_to_nearest() {
        // Just below 0.5/255 in f32: 0.49999997 levels, which f32 arithmetic rounded up to 1.
        let below = 0.001_960_784_2_f32;
        assert!((below as f64) * 255.0 < 0.5);
        assert_eq!(
            to_rgba8(&[[below, 0.5 / 255.0 + 1e-6, 1.0, 1.0]], Encoding::Linear),
            vec![0, 1, 255, 255]
        );
    }
}
