//! `vkphong tradeoff`: every kernel variant on the same input, timed and compared with the f64
//! reference side by side, with the Pareto front of time against error marked.

use glam::DMat4;
use serde::Serialize;

use crate::bench::median;
use crate::engine::{Engine, ShadeOptions};
use crate::error::{Error, Result};
use crate::gbuffer::GBuffer;
use crate::gpu::EnabledFeatures;
use crate::metrics::{self, ErrorStats};
use crate::model::Scene;
use crate::shade::{BufferEncoding, LightData, MaterialData, Precision, SpecularAccuracy};

/// One variant of the sweep.
#[derive(Clone, Debug)]
pub struct Variant {
    /// Short name, for example `f32 fast`.
    pub name: String,
    /// Kernel options.
    pub options: ShadeOptions,
}

/// The variants the report measures: precisions, specular evaluations, the general kernel, the
/// G-buffer encodings and three culling bounds, each also with the tail estimate. `view_proj` enables
/// the depth encoding; `features` leaves out the variants the device cannot run, and `materials` (the
/// size of the input's material table) the baked-material rows where the table is too large to bake.
pub fn variants(view_proj: Option<DMat4>, features: EnabledFeatures, materials: usize) -> Vec<Variant> {
    let (f16, f64) = (features.shader_float16, features.shader_float64);
    let base = ShadeOptions::default();
    let mut v = vec![Variant { name: "f32 exact".into(), options: base }];
    let with = |name: &str, f: &dyn Fn(&mut ShadeOptions)| {
        let mut o = base;
        f(&mut o);
        Variant { name: name.into(), options: o }
    };
    v.push(with("f32 fast pow", &|o| o.accuracy = SpecularAccuracy::Fast));
    v.push(with("f32 schlick", &|o| o.accuracy = SpecularAccuracy::Schlick));
    v.push(with("f32 general kernel", &|o| o.specialize = false));
    v.push(with("f32 baked lights", &|o| o.light_data = LightData::Baked));
    // Baked materials only where the table can be baked (at most 8 entries): a row that read the
    // table would measure the plain kernel again under that name.
    if MaterialData::Baked.bakes(materials, Precision::F32).is_ok() {
        v.push(with("f32 baked materials", &|o| o.material_data = MaterialData::Baked));
        v.push(with("f32 baked lights+materials", &|o| {
            o.light_data = LightData::Baked;
            o.material_data = MaterialData::Baked
        }));
    }
    if f64 {
        v.push(with("f64", &|o| o.precision = Precision::F64));
    }
    if f16 {
        v.push(with("f16", &|o| o.precision = Precision::F16));
        v.push(with("f16 fast pow", &|o| {
            o.precision = Precision::F16;
            o.accuracy = SpecularAccuracy::Fast
        }));
    }
    v.push(with("f32 f16-normal", &|o| o.encoding = BufferEncoding::F16Normal));
    v.push(with("f32 oct-normal", &|o| o.encoding = BufferEncoding::OctNormal));
    if let Some(m) = view_proj {
        v.push(with("f32 depth-oct", &|o| {
            o.encoding = BufferEncoding::DepthOct;
            o.view_proj = Some(m)
        }));
    }
    for (name, e) in
        [("cull E=1/1024", 1.0 / 1024.0), ("cull E=1/256", 1.0 / 256.0), ("cull E=1/64", 1.0 / 64.0)]
    {
        v.push(with(&format!("f32 {name}"), &|o| o.cull_epsilon = e));
        if features.shared_float32_atomic_add {
            v.push(with(&format!("f32 {name} +tail"), &|o| {
                o.cull_epsilon = e;
                o.cull_tail = true
            }));
        }
    }
    v
}

/// One row of the report.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// Variant name.
    pub variant: String,
    /// Median kernel time, ms.
    pub kernel_ms: f64,
    /// f32 exact's kernel time over this one's, measured interleaved.
    pub speedup: f64,
    /// Million light evaluations per second (pixels x lights / kernel time).
    pub mevals_per_s: f64,
    /// Error against the f64 reference.
    pub error: ErrorStats,
    /// On the Pareto front of (kernel time, max relative error).
    pub pareto: bool,
    /// Culling variants: the estimated share of (pixel, point light) pairs the cull radii keep, and
    /// whether the engine culled (it runs the unculled kernel where [`crate::engine::cull_pays`] says
    /// culling would be slower).
    pub culling: Option<(f64, bool)>,
}

/// The whole report.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// Device name.
    pub device: String,
    /// G-buffer size.
    pub size: [u32; 2],
    /// Lights in the scene (excluding ambient).
    pub lights: usize,
    /// Timed runs per variant.
    pub repeat: usize,
    /// Rows, in sweep order.
    pub rows: Vec<Row>,
}

/// Marks the rows on the Pareto front: no other row is at least as fast and at least as accurate
/// (max relative error) while strictly better in one of the two.
pub fn mark_pareto(points: &[(f64, f64)]) -> Vec<bool> {
    points
        .iter()
        .map(|&(t, e)| !points.iter().any(|&(t2, e2)| t2 <= t && e2 <= e && (t2 < t || e2 < e)))
        .collect()
}

/// Runs every variant on `g` and `scene`, `repeat` timed runs each after a warm-up, interleaving the
/// variants so a shared machine's slow phases hit them alike. `progress(done, total, name)` reports.
pub fn run(
    engine: &mut Engine,
    g: &GBuffer,
    scene: &Scene,
    variants: &[Variant],
    repeat: usize,
    progress: &mut dyn FnMut(usize, usize, &str),
) -> Result<Report> {
    if variants.is_empty() {
        return Err(Error::Usage("tradeoff: no variants to compare".into()));
    }
    let reference = crate::reference::shade(g, scene)?;
    let repeat = repeat.max(1);
    let total = variants.len() * (repeat + 1);
    let mut done = 0;
    let mut errors = Vec::with_capacity(variants.len());
    let mut culling = Vec::with_capacity(variants.len());
    for v in variants {
        progress(done, total, &format!("{} (compile and warm up)", v.name));
        engine.prepare(scene, &v.options)?;
        let out = engine.shade(g, scene, &v.options)?;
        errors.push(match &out.pixels_f64 {
            Some(p) => metrics::compare_f64(p, &reference),
            None => metrics::compare(&out.pixels, &reference),
        });
        culling.push(out.culling);
        done += 1;
    }
    let mut times = vec![Vec::with_capacity(repeat); variants.len()];
    for _ in 0..repeat {
        for (i, v) in variants.iter().enumerate() {
            progress(done, total, &v.name);
            times[i].push(engine.shade(g, scene, &v.options)?.timings.kernel_ms);
            done += 1;
        }
    }
    progress(total, total, "done");
    let c = scene.light_counts();
    let lights = c.point + c.directional + c.spot;
    let evals = g.len() as f64 * lights as f64;
    let base: Vec<f64> = times[0].clone();
    let mut rows: Vec<Row> = variants
        .iter()
        .zip(errors)
        .zip(&times)
        .zip(culling)
        .map(|(((v, error), t), culling)| {
            let kernel_ms = median(t);
            let ratios: Vec<f64> = base.iter().zip(t).map(|(b, x)| b / x).collect();
            Row {
                variant: v.name.clone(),
                kernel_ms,
                speedup: median(&ratios),
                mevals_per_s: evals / kernel_ms / 1e3,
                error,
                pareto: false,
                culling,
            }
        })
        .collect();
    // A culling variant the engine ran unculled is the f32 exact kernel again, not a point of its
    // own: it takes no part in the front (it would only sit beside f32 exact by timing noise).
    let distinct = |r: &Row| !matches!(r.culling, Some((_, false)));
    let points: Vec<(f64, f64)> =
        rows.iter().filter(|r| distinct(r)).map(|r| (r.kernel_ms, r.error.max_rel)).collect();
    let mut front = mark_pareto(&points).into_iter();
    for r in rows.iter_mut() {
        if distinct(r) {
            r.pareto = front.next().unwrap_or(false);
        }
    }
    Ok(Report {
        device: engine.device().info().name.clone(),
        size: [g.width, g.height],
        lights,
        repeat,
        rows,
    })
}

impl Report {
    /// The table as CSV.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "variant,kernel_ms,speedup,mevals_per_s,max_abs,max_rel,rmse,psnr_db,max_ulp,srgb8_diff_share,non_finite,pareto\n",
        );
        for r in &self.rows {
            let e = &r.error;
            s.push_str(&format!(
                "{},{:.4},{:.4},{:.2},{:.6e},{:.6e},{:.6e},{:.2},{:.1},{:.6},{},{}\n",
                r.variant,
                r.kernel_ms,
                r.speedup,
                r.mevals_per_s,
                e.max_abs,
                e.max_rel,
                e.rmse,
                e.psnr_db,
                e.max_ulp,
                e.srgb8_diff_share,
                e.non_finite,
                r.pareto
            ));
        }
        s
    }

    /// The table as aligned text (the front is marked with `*`).
    pub fn table(&self) -> String {
        let w = self.rows.iter().map(|r| r.variant.len()).max().unwrap_or(0).max(22);
        let mut s = format!(
            "{:<w$} {:>10} {:>8} {:>10} {:>10} {:>10} {:>10} {:>8} {:>12} {:>8} {:>5}\n",
            "variant",
            "kernel ms",
            "speedup",
            "Mevals/s",
            "max abs",
            "max rel",
            "RMSE",
            "PSNR dB",
            "max ULP",
            "8-bit %",
            "NaN"
        );
        for r in &self.rows {
            let e = &r.error;
            s.push_str(&format!(
                "{:<w$} {:>10.2} {:>8.2} {:>10.1} {:>10.2e} {:>10.2e} {:>10.2e} {:>8.1} {:>12.1} {:>8.3} {:>5}{}\n",
                r.variant,
                r.kernel_ms,
                r.speedup,
                r.mevals_per_s,
                e.max_abs,
                e.max_rel,
                e.rmse,
                e.psnr_db,
                e.max_ulp,
                e.srgb8_diff_share * 100.0,
                e.non_finite,
                if r.pareto { " *" } else { "" }
            ));
        }
        for r in &self.rows {
            if let Some((share, used)) = r.culling {
                let kept = format!(
                    "{:.2}% of the (pixel, point light) pairs are within the cull radii",
                    share * 100.0
                );
                if used {
                    s.push_str(&format!("{}: culled; {kept}\n", r.variant));
                } else {
                    s.push_str(&format!(
                        "{}: not culled (it would be slower), so the f32 exact kernel again, left off the front; {kept}\n",
                        r.variant
                    ));
                }
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pareto_front() {
        let p = [(1.0, 1e-3), (2.0, 1e-6), (3.0, 1e-6), (0.5, 1e-1), (2.5, 1e-2)];
        assert_eq!(mark_pareto(&p), vec![true, true, false, true, false]);
    }

    #[test]
    fn baked_material_rows_only_where_the_table_bakes() {
        let features = EnabledFeatures {
            shader_float16: true,
            shader_float64: true,
            shared_float32_atomic_add: true,
            ..Default::default()
        };
        let baked_rows = |materials| -> Vec<(String, MaterialData)> {
            variants(None, features, materials)
                .into_iter()
                .filter(|v| {
                    v.name.contains("materials") || v.options.material_data != MaterialData::default()
                })
                .map(|v| (v.name, v.options.material_data))
                .collect()
        };
        let eight = baked_rows(8);
        assert_eq!(eight.len(), 2, "{eight:?}");
        assert!(eight.iter().all(|(_, m)| *m == MaterialData::Baked), "{eight:?}");
        assert_eq!(baked_rows(9), vec![], "nine materials cannot be baked");
        assert_eq!(variants(None, features, 9).len() + 2, variants(None, features, 1).len());
    }
}
