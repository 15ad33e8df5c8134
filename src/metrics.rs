//! Error metrics of a shaded image against the f64 reference (pure functions, no device).
//!
//! All metrics run over the RGB channels of pixels the reference covers; coverage itself must match
//! exactly and mismatches are counted separately.

use serde::Serialize;

/// The default tolerance of `vkphong validate`: max error relative to max(|ref|, 1) of 2^-16.
pub const DEFAULT_TOLERANCE: f64 = 1.0 / 65536.0;

/// Comparison of a test image against the reference.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Pixels compared.
    pub pixels: u64,
    /// Pixels the reference covers.
    pub covered: u64,
    /// Largest |test - ref| over covered RGB channels.
    pub max_abs: f64,
    /// Largest |test - ref| / max(|ref|, 1).
    pub max_rel: f64,
    /// Root mean square of test - ref over covered RGB channels.
    pub rmse: f64,
    /// Peak signal-to-noise ratio in dB for a peak of max(max |ref|, 1).
    pub psnr_db: f64,
    /// Largest |test - ref| in units in the last place of f32 at ref (over |ref| >= 2^-126; values below
    /// are flushed by design, see docs/numerics.md).
    pub max_ulp: f64,
    /// Share of covered pixels whose 8-bit sRGB encoding differs in any channel.
    pub srgb8_diff_share: f64,
    /// Largest 8-bit sRGB difference in levels.
    pub srgb8_max_diff: u32,
    /// Number of non-finite values in the test image (all four channels).
    pub non_finite: u64,
    /// Pixels whose coverage differs, and background pixels (coverage 0 in the reference) whose value
    /// is not exactly 0: the output of a background pixel is 0 with coverage 0. Pixels that only one
    /// of the two images has (they differ in length) count here too.
    pub coverage_mismatch: u64,
}

/// f32's unit in the last place at |x| (for |x| >= 2^-126).
pub fn ulp_f32(x: f64) -> f64 {
    let a = x.abs().max(f32::MIN_POSITIVE as f64);
    let e = a.log2().floor();
    2f64.powf(e - 23.0)
}

/// Linear value to the 8-bit sRGB level PNG output uses (clamped to [0, 1]).
pub fn srgb8(linear: f64) -> u8 {
    let x = if linear.is_nan() { 0.0 } else { linear.clamp(0.0, 1.0) };
    let s = if x <= 0.003_130_8 { 12.92 * x } else { 1.055 * x.powf(1.0 / 2.4) - 0.055 };
    (s * 255.0 + 0.5).floor().clamp(0.0, 255.0) as u8
}

/// A reference value as the output holds it: the output saturates at f32's largest value in every
/// variant (and NaN stays NaN).
pub fn saturate(v: f64) -> f64 {
    if v > f32::MAX as f64 {
        f32::MAX as f64
    } else {
        v
    }
}

/// Compares `test` (f32 RGBA, as the GPU produces it) against `reference` (f64 RGBA).
pub fn compare(test: &[[f32; 4]], reference: &[[f64; 4]]) -> ErrorStats {
    let t: Vec<[f64; 4]> = test.iter().map(|p| p.map(|v| v as f64)).collect();
    compare_f64(&t, reference)
}

/// [`compare`] for an f64 test image (the f64 variant's own output, before rounding to f32).
pub fn compare_f64(test: &[[f64; 4]], reference: &[[f64; 4]]) -> ErrorStats {
    let mut acc = ErrorAccumulator::default();
    acc.add_f64(test, reference);
    acc.finish()
}

/// [`compare`] over an image taken a band at a time: [`ErrorAccumulator::add`] each band's pixels (in
/// any order), then [`ErrorAccumulator::finish`]. The statistics are those of [`compare`] on the whole
/// image, up to the rounding of the RMSE's sum.
#[derive(Clone, Debug, Default)]
pub struct ErrorAccumulator {
    stats: ErrorStats,
    sum_sq: f64,
    channels: u64,
    srgb_diff: u64,
    peak: f64,
}

impl ErrorAccumulator {
    /// Adds a band of an f32 test image and its reference.
    pub fn add(&mut self, test: &[[f32; 4]], reference: &[[f64; 4]]) {
        let t: Vec<[f64; 4]> = test.iter().map(|p| p.map(|v| v as f64)).collect();
        self.add_f64(&t, reference);
    }

    /// Adds a band of an f64 test image and its reference.
    pub fn add_f64(&mut self, test: &[[f64; 4]], reference: &[[f64; 4]]) {
        let s = &mut self.stats;
        // Pixels one image has and the other lacks (a truncated or empty test image) count as
        // coverage mismatches, so such a comparison never passes.
        s.pixels += test.len().max(reference.len()) as u64;
        s.coverage_mismatch += test.len().abs_diff(reference.len()) as u64;
        for (t, r) in test.iter().zip(reference) {
            s.non_finite += t.iter().filter(|v| !v.is_finite()).count() as u64;
            let covered = r[3] > 0.0;
            if (t[3] > 0.0) != covered || (!covered && t.iter().any(|&v| v != 0.0)) {
                s.coverage_mismatch += 1;
            }
            if !covered {
                continue;
            }
            s.covered += 1;
            let mut differs = false;
            for c in 0..3 {
                // The reference is compared as the output format holds it.
                let (tv, rv) = (t[c], saturate(r[c]));
                let err = if tv.is_finite() { (tv - rv).abs() } else { f64::INFINITY };
                s.max_abs = s.max_abs.max(err);
                s.max_rel = s.max_rel.max(err / rv.abs().max(1.0));
                self.sum_sq += err * err;
                self.channels += 1;
                self.peak = self.peak.max(rv.abs());
                if rv.abs() >= f32::MIN_POSITIVE as f64 {
                    s.max_ulp = s.max_ulp.max(err / ulp_f32(rv));
                }
                let d = (srgb8(tv) as i32 - srgb8(rv) as i32).unsigned_abs();
                s.srgb8_max_diff = s.srgb8_max_diff.max(d);
                differs |= d != 0;
            }
            self.srgb_diff += differs as u64;
        }
    }

    /// The statistics of every band added.
    pub fn finish(&self) -> ErrorStats {
        let mut s = self.stats.clone();
        if self.channels > 0 {
            let peak = self.peak.max(1.0);
            s.rmse = (self.sum_sq / self.channels as f64).sqrt();
            s.psnr_db = if s.rmse > 0.0 { 20.0 * (peak / s.rmse).log10() } else { f64::INFINITY };
        }
        if s.covered > 0 {
            s.srgb8_diff_share = self.srgb_diff as f64 / s.covered as f64;
        }
        s
    }
}

/// The error measure of the numerical guarantee (docs/numerics.md): the largest
/// |test - ref| / max(magnitude, 1) over covered RGB channels, where `magnitude` is
/// [`crate::reference::magnitude`] of the same input. Infinite where a test value is not finite.
///
/// It differs from [`ErrorStats::max_rel`] only at pixels whose sum cancels, such as a bright light at
/// grazing incidence: there the rounding error of the cosine is relative to 1, not to the cosine, and
/// no finite-precision evaluation bounds the error relative to the small result.
pub fn error_against_magnitude(test: &[[f64; 4]], reference: &[[f64; 4]], magnitude: &[[f64; 4]]) -> f64 {
    let mut worst: f64 = 0.0;
    for ((t, r), m) in test.iter().zip(reference).zip(magnitude) {
        if r[3] <= 0.0 {
            continue;
        }
        for c in 0..3 {
            let err = if t[c].is_finite() { (t[c] - r[c]).abs() } else { f64::INFINITY };
            // A non-finite magnitude (outside the valid range) falls back to the result's own scale.
            let scale = if m[c].is_finite() { m[c].abs().max(r[c].abs()) } else { r[c].abs() };
            worst = worst.max(err / scale.max(1.0));
        }
    }
    worst
}

impl ErrorStats {
    /// True when the comparison is within `tolerance` (max relative error), every value is finite and
    /// coverage matches.
    pub fn passes(&self, tolerance: f64) -> bool {
        self.non_finite == 0 && self.coverage_mismatch == 0 && self.max_rel <= tolerance
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_of_different_lengths_never_pass() {
        let reference = vec![[0.5, 0.5, 0.5, 1.0]; 4];
        assert!(!compare(&[], &reference).passes(1.0));
        let short = compare(&[[0.5, 0.5, 0.5, 1.0]; 3], &reference);
        assert_eq!((short.pixels, short.coverage_mismatch), (4, 1));
        assert!(compare(&[[0.5, 0.5, 0.5, 1.0]; 4], &reference).passes(0.0));
    }

    #[test]
    fn bands_accumulate_to_the_whole_image() {
        // Covered and background pixels, exact and off values, a non-finite one, coverage mismatches.
        let reference: Vec<[f64; 4]> = (0..97)
            .map(|i| {
                let v = (i as f64 * 0.37).sin().abs() * 3.0;
                [v, v * 0.5, 0.01 * i as f64, if i % 7 == 0 { 0.0 } else { 1.0 }]
            })
            .collect();
        let test: Vec<[f32; 4]> = reference
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let off = if i % 5 == 0 {
                    1e-4
                } else if i == 33 {
                    0.02
                } else {
                    0.0
                };
                let mut t = r.map(|v| (v + off) as f32);
                if r[3] == 0.0 {
                    t = [0.0; 4];
                }
                if i == 14 {
                    t[0] = f32::NAN; // a background pixel that is not 0
                }
                if i == 64 {
                    t[3] = 0.0; // a covered pixel shaded as background
                }
                t
            })
            .collect();
        let whole = compare(&test, &reference);
        assert!(whole.non_finite == 1 && whole.coverage_mismatch == 2, "{whole:?}");
        assert!(whole.max_abs > 0.0 && whole.rmse.is_finite() && whole.srgb8_diff_share > 0.0, "{whole:?}");
        let mut acc = ErrorAccumulator::default();
        for (t, r) in test.chunks(10).zip(reference.chunks(10)) {
            acc.add(t, r);
        }
        assert_eq!(acc.finish(), whole);
    }

    #[test]
    fn a_background_pixel_that_is_not_zero_is_a_mismatch() {
        let reference = [[0.5, 0.5, 0.5, 1.0], [0.0; 4]];
        assert_eq!(compare(&[[0.5, 0.5, 0.5, 1.0], [0.0; 4]], &reference).coverage_mismatch, 0);
        for background in [[0.1, 0.0, 0.0, 0.0], [0.0, 0.0, f32::NAN, 0.0], [0.0, 0.0, 0.0, 1.0]] {
            let s = compare(&[[0.5, 0.5, 0.5, 1.0], background], &reference);
            assert_eq!(s.coverage_mismatch, 1, "{background:?}");
            assert!(!s.passes(1.0));
        }
    }

    #[test]
    fn ulp_of_one_is_epsilon() {
        assert_eq!(ulp_f32(1.0), f32::EPSILON as f64);
        assert_eq!(ulp_f32(1.5), f32::EPSILON as f64);
        assert_eq!(ulp_f32(2.0), 2.0 * f32::EPSILON as f64);
    }

    #[test]
    fn srgb_endpoints() {
        assert_eq!(srgb8(0.0), 0);
        assert_eq!(srgb8(1.0), 255);
        assert_eq!(srgb8(2.0), 255);
        assert_eq!(srgb8(-1.0), 0);
        assert_eq!(srgb8(0.5), 188);
    }

    #[test]
    fn error_against_magnitude_scales_by_the_larger_of_magnitude_and_result() {
        let r = vec![[0.5, 4.0, 2.0, 1.0], [9.0, 9.0, 9.0, 0.0]];
        let m = vec![[100.0, 2.0, f64::INFINITY, 1.0], [1.0; 4]];
        let t = vec![[1.5, 5.0, 3.0, 1.0], [0.0; 4]];
        // Channel 0: 1 / 100; channel 1: 1 / max(2, 4); channel 2: 1 / max(|ref| = 2, 1) (M is not finite);
        // the uncovered pixel is not compared.
        assert_eq!(error_against_magnitude(&t, &r, &m), 0.5);
        let t2 = vec![[1.5, 4.0, 2.0, 1.0], [0.0; 4]];
        assert_eq!(error_against_magnitude(&t2, &r, &m), 0.01);
        let t3 = vec![[f64::NAN, 4.0, 2.0, 1.0], [0.0; 4]];
        assert_eq!(error_against_magnitude(&t3, &r, &m), f64::INFINITY);
    }

    #[test]
    fn compare_counts_errors() {
        let r = vec![[0.5, 0.25, 2.0, 1.0], [0.0, 0.0, 0.0, 0.0]];
        let t = vec![[0.5f32, 0.25, 2.0, 1.0], [0.0, 0.0, 0.0, 0.0]];
        let s = compare(&t, &r);
        assert_eq!(s.max_abs, 0.0);
        assert_eq!(s.covered, 1);
        assert!(s.passes(0.0));
        let t2 = vec![[0.5f32, 0.26, 2.002, 1.0], [f32::NAN, 0.0, 0.0, 0.0]];
        let s2 = compare(&t2, &r);
        assert!((s2.max_abs - 0.01).abs() < 1e-6);
        assert!((s2.max_rel - 0.01).abs() < 1e-6); // 0.26 vs 0.25 over max(0.25, 1)
        assert_eq!(s2.non_finite, 1);
        assert_eq!(s2.srgb8_diff_share, 1.0);
        assert!(!s2.passes(1.0));
    }
}
