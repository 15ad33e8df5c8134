//! Scratch: shade the synthetic scene with every precision and print the error against the reference.
use vkphong::*;
fn main() -> anyhow::Result<()> {
    let (w, h) = (320u32, 180u32);
    let lights: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(8);
    let g = synthetic::gbuffer(w, h);
    let scene = synthetic::scene(lights, 1, w as f64 / h as f64);
    let mut engine = Engine::new(&DeviceOptions {
        validation: Some(true),
        synchronization_validation: true,
        ..Default::default()
    })?;
    let r = reference::shade(&g, &scene);
    for p in [Precision::F64, Precision::F32, Precision::F16] {
        for a in [SpecularAccuracy::Accurate, SpecularAccuracy::Fast, SpecularAccuracy::Schlick] {
            let opts = ShadeOptions { precision: p, accuracy: a, ..Default::default() };
            let out = engine.shade(&g, &scene, &opts)?;
            let s = metrics::compare(&out.pixels, &r);
            if let Some(p64) = &out.pixels_f64 {
                let mut worst: f64 = 0.0;
                for (a, b) in p64.iter().zip(&r) {
                    for c in 0..3 {
                        worst = worst.max((a[c] - b[c]).abs() / b[c].abs().max(1.0));
                    }
                }
                println!("   f64 output max rel {worst:.3e}");
                for i in [0usize, 5000, 20000, 40000, 57000] {
                    println!("   px {i}: gpu {:?} ref {:?}", p64[i], r[i]);
                }
            }
            println!(
                "{p:?} {a:?}: max_rel {:.3e} rmse {:.3e} ulp {:.1} srgb {:.4} nonfinite {}",
                s.max_rel, s.rmse, s.max_ulp, s.srgb8_diff_share, s.non_finite
            );
        }
    }
    println!("validation: {:?}", engine.device().validation_messages());
    Ok(())
}
