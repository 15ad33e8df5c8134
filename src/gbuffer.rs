//! The G-buffer on the host: per pixel a world position, an interpolated (not necessarily unit) normal
//! and a material index, row-major with row 0 at the top.
//!
//! [`is_background`] is the one definition of a background pixel; the kernel (`glsl/shade.comp`) and
//! the reference (`src/reference.rs`) apply the same rule.

use crate::error::{Error, Result};
use crate::model::{Scene, COORD_LIMIT};

/// Largest G-buffer held in host memory at once, in pixels (8192 x 8192): it keeps a G-buffer file, its
/// host copy and the image within a few GiB. Larger in-memory G-buffers are refused up front; larger
/// files are read a band of rows at a time ([`crate::io::exr::GBufferFile`], as `vkphong shade` and
/// `validate` do),
/// and larger images on the GPU are shaded by the embedding API (`LightingPass`) in slices.
pub const MAX_PIXELS: u64 = 8192 * 8192;
/// Largest width or height accepted.
pub const MAX_DIMENSION: u32 = 1 << 24;

/// A G-buffer in host memory.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GBuffer {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// World positions.
    pub position: Vec<[f32; 3]>,
    /// Normals (the engine normalises them).
    pub normal: Vec<[f32; 3]>,
    /// Material indices into the scene's material table.
    pub material: Vec<u32>,
}

/// True when a pixel holds no surface: a position that is not finite or lies outside +-2^62, or a
/// normal that is zero or not finite. Such pixels shade to 0 with coverage 0.
pub fn is_background(p: [f32; 3], n: [f32; 3]) -> bool {
    let p_ok = p.iter().all(|v| v.abs() as f64 <= COORD_LIMIT);
    let n_ok = n.iter().all(|v| v.is_finite()) && n.iter().any(|&v| v != 0.0);
    !(p_ok && n_ok)
}

impl GBuffer {
    /// An all-background G-buffer of the given size (zero normals).
    pub fn new(width: u32, height: u32) -> Result<Self> {
        check_size(width, height, "<gbuffer>")?;
        let n = width as usize * height as usize;
        Ok(GBuffer {
            width,
            height,
            position: vec![[0.0; 3]; n],
            normal: vec![[0.0; 3]; n],
            material: vec![0; n],
        })
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// True for a 0 x 0 G-buffer.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks the channel sizes against width x height; `file` names the source in the error.
    pub fn check_layout(&self, file: &str) -> Result<()> {
        check_size(self.width, self.height, file)?;
        let n = self.len();
        for (name, len) in [
            ("position", self.position.len()),
            ("normal", self.normal.len()),
            ("material", self.material.len()),
        ] {
            if len != n {
                return Err(Error::input(
                    file,
                    name,
                    format!("has {len} pixels but the G-buffer is {}x{} = {n}", self.width, self.height),
                ));
            }
        }
        Ok(())
    }

    /// Checks that every covered pixel's material index is inside the scene's table (and, first, the
    /// layout: [`GBuffer::check_layout`]).
    pub fn check_materials(&self, scene: &Scene, file: &str) -> Result<()> {
        self.check_materials_from_row(scene, file, 0)
    }

    /// [`GBuffer::check_materials`] for a band of rows of a larger image that starts at row `first_row`:
    /// an error names the pixel in the whole image's coordinates.
    pub fn check_materials_from_row(&self, scene: &Scene, file: &str, first_row: u32) -> Result<()> {
        self.check_layout(file)?;
        let count = scene.materials.len() as u32;
        for (i, &m) in self.material.iter().enumerate() {
            if m >= count && !is_background(self.position[i], self.normal[i]) {
                let w = self.width.max(1) as usize;
                let (x, y) = (i % w, first_row as u64 + (i / w) as u64);
                return Err(Error::input(
                    file,
                    "M",
                    format!("pixel ({x}, {y}) uses material {m}, past the scene's table of {count}"),
                ));
            }
        }
        Ok(())
    }

    /// Number of background pixels.
    pub fn background_count(&self) -> usize {
        self.position.iter().zip(&self.normal).filter(|(p, n)| is_background(**p, **n)).count()
    }

    /// The axis-aligned bounds of the covered pixels' positions, or `None` if every pixel is
    /// background.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        let mut any = false;
        for (p, n) in self.position.iter().zip(&self.normal) {
            if is_background(*p, *n) {
                continue;
            }
            any = true;
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        any.then_some((lo, hi))
    }
}

/// Checks width and height against the engine's limits, [`MAX_PIXELS`] included (a G-buffer held in
/// memory).
pub fn check_size(width: u32, height: u32, file: &str) -> Result<()> {
    check_dimensions(width, height, file)?;
    let pixels = width as u64 * height as u64;
    if pixels > MAX_PIXELS {
        return Err(Error::Limit {
            what: format!("{file}: the G-buffer size ({width}x{height}) in pixels"),
            value: pixels,
            limit: MAX_PIXELS,
            hint: " (8192 x 8192); `vkphong shade` reads larger files a band of rows at a time".into(),
        });
    }
    Ok(())
}

/// Checks that width and height are non-zero and at most [`MAX_DIMENSION`] (a G-buffer read a band
/// of rows at a time, which [`MAX_PIXELS`] does not limit).
pub fn check_dimensions(width: u32, height: u32, file: &str) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::input(file, "size", format!("{width}x{height} is empty")));
    }
    if width > MAX_DIMENSION || height > MAX_DIMENSION {
        return Err(Error::Limit {
            what: format!("{file}: the G-buffer dimension"),
            value: width.max(height) as u64,
            limit: MAX_DIMENSION as u64,
            hint: String::new(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn background_rule() {
        assert!(!is_background([1.0, 2.0, 3.0], [0.0, 0.0, 1e-30]));
        assert!(is_background([1.0, 2.0, 3.0], [0.0, 0.0, 0.0]));
        assert!(is_background([f32::NAN, 0.0, 0.0], [0.0, 0.0, 1.0]));
        assert!(is_background([0.0, f32::INFINITY, 0.0], [0.0, 0.0, 1.0]));
        assert!(is_background([0.0, 0.0, 0.0], [0.0, f32::NAN, 1.0]));
        assert!(is_background([1e38, 0.0, 0.0], [0.0, 0.0, 1.0]));
        assert!(!is_background([4e18, 0.0, 0.0], [1e30, 0.0, 1.0]));
    }

    #[test]
    fn size_limits() {
        assert!(check_size(8192, 8192, "g").is_ok());
        assert!(check_size(16384, 16384, "g").is_err());
        let e = check_size(100_000, 100_000, "g.exr").unwrap_err().to_string();
        assert!(e.contains("g.exr") && e.contains("limit"), "{e}");
        assert!(check_size(0, 5, "g").is_err());
    }

    #[test]
    fn material_check_skips_background() {
        let mut g = GBuffer::new(2, 1).unwrap();
        g.normal[0] = [0.0, 0.0, 1.0];
        g.material[1] = 7; // background: ignored
        let scene = Scene::default();
        assert!(g.check_materials(&scene, "g").is_ok());
        g.material[0] = 1;
        let e = g.check_materials(&scene, "g.exr").unwrap_err().to_string();
        assert!(e.contains("g.exr: M: pixel (0, 0) uses material 1"), "{e}");
    }
}
