//! Criterion benches of every kernel variant of the tradeoff report on the synthetic G-buffer at
//! 1920x1080 with 1, 8, 64 and 256 point lights plus one directional light. Each sample is GPU kernel
//! time from timestamp queries (summed over the iterations), not host time: upload, readback and
//! pipeline compilation are left out.
//!
//! `cargo bench --bench variants` measures (10 flat samples per benchmark; the f16 and f64 variants
//! are slow on lavapipe, so the whole run takes several minutes; pass a filter such as
//! `-- "f32 exact"` to measure fewer). `cargo test --bench variants` and `cargo test --all-targets`
//! run each benchmark once on a 64x36 G-buffer with 1 and 8 lights only, to stay fast. With
//! `VKPHONG_VALIDATION=1` (as `scripts/test` sets it) a validation message fails the run.

use std::time::Duration;

use criterion::{BenchmarkId, Criterion, SamplingMode, Throughput};
use vkphong::{DeviceOptions, Engine};

/// Ends the bench with a message and a failing exit status.
fn fail(msg: &str) -> ! {
    eprintln!("variants bench: {msg}");
    std::process::exit(1)
}

fn main() {
    // Cargo passes `--bench` only under `cargo bench`; without it criterion runs in test mode.
    let measuring = std::env::args().any(|a| a == "--bench");
    let ((w, h), lights): ((u32, u32), &[usize]) =
        if measuring { ((1920, 1080), &[1, 8, 64, 256]) } else { ((64, 36), &[1, 8]) };

    let mut engine = match Engine::new(&DeviceOptions::default()) {
        Ok(e) => e,
        Err(e) => {
            if std::env::var("VKPHONG_REQUIRE_GPU").is_ok_and(|v| v == "1") {
                fail(&format!("no Vulkan device: {e}"));
            }
            println!("SKIPPED: variants bench: no Vulkan device: {e}");
            return;
        }
    };
    let info = engine.device().info().clone();
    println!("device: {} ({})", info.name, info.driver);
    println!("G-buffer {w}x{h}; sample = GPU kernel time (timestamp queries)");

    let g = vkphong::synthetic::gbuffer(w, h);
    let materials = vkphong::synthetic::scene(1, 1, w as f64 / h as f64).materials.len();
    let variants =
        vkphong::tradeoff::variants(Some(vkphong::synthetic::view_proj(w, h, 1.0)), info.features, materials);
    let c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    // vkphong enables plotters' ab_glyph fonts, which criterion's report plots then need as well.
    let mut c = match vkphong::plot::register_font() {
        Ok(()) => c,
        Err(e) => {
            println!("criterion's plots are off: {e}");
            c.without_plots()
        }
    }
    .configure_from_args();
    for &n in lights {
        let scene = vkphong::synthetic::scene(n, 1, w as f64 / h as f64);
        let mut group = c.benchmark_group(format!("{w}x{h} {n} point lights"));
        // Flat sampling: a few long iterations per sample instead of criterion's linear ramp.
        group
            .sampling_mode(SamplingMode::Flat)
            .throughput(Throughput::Elements(g.len() as u64 * (n as u64 + 1)));
        for v in &variants {
            group.bench_function(BenchmarkId::from_parameter(&v.name), |b| {
                b.iter_custom(|iters| {
                    let mut total = Duration::ZERO;
                    for _ in 0..iters {
                        let out = engine
                            .shade(&g, &scene, &v.options)
                            .unwrap_or_else(|e| fail(&format!("{} with {n} lights: {e}", v.name)));
                        let ms = out.timings.kernel_ms;
                        match Duration::try_from_secs_f64(ms * 1e-3) {
                            Ok(d) if ms > 0.0 => total += d,
                            _ => fail(&format!(
                                "{}: kernel time {ms} ms; the device needs timestamp queries for this bench",
                                info.name
                            )),
                        }
                    }
                    total
                })
            });
        }
        group.finish();
    }
    c.final_summary();
    // With validation on (VKPHONG_VALIDATION=1, as scripts/test runs it) any message fails the bench.
    let messages = engine.device().validation_messages();
    if !messages.is_empty() {
        fail(&format!("{} Vulkan validation message(s):\n{}", messages.len(), messages.join("\n")));
    }
}
