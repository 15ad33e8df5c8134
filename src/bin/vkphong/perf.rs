//! `vkphong bench` and `vkphong tradeoff`: throughput and the speed-against-accuracy report.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;

use vkphong::bench::{self, BenchConfig};
use vkphong::engine::Engine;
use vkphong::io;

use crate::{device_options, load_inputs, DeviceArgs, KernelArgs};

#[derive(Args)]
pub(crate) struct BenchArgs {
    /// G-buffer size, WIDTHxHEIGHT.
    #[arg(long, default_value = "1920x1080")]
    size: String,
    /// Point-light counts, comma separated (each row adds the directional lights).
    #[arg(long, default_value = "1,8,64,256")]
    lights: String,
    /// Directional lights per row.
    #[arg(long, default_value_t = 1)]
    directional: usize,
    /// Timed runs per row (after one warm-up run).
    #[arg(long, default_value_t = 5)]
    repeat: usize,
    /// Also time the plain baseline kernel and print the speedup.
    #[arg(long)]
    baseline: bool,
    /// Also time a copy kernel that only reads the G-buffer and writes the output.
    #[arg(long)]
    roofline: bool,
    /// Print every figure as JSON.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    kernel: KernelArgs,
    #[command(flatten)]
    device: DeviceArgs,
}

#[derive(Args)]
pub(crate) struct TradeoffArgs {
    /// G-buffer OpenEXR file (default: the synthetic bench G-buffer at 1920x1080).
    #[arg(long, requires = "scene")]
    gbuffer: Option<PathBuf>,
    /// Scene JSON file (default: the bench scene with 256 point lights and one directional light).
    #[arg(long, requires = "gbuffer")]
    scene: Option<PathBuf>,
    /// Timed runs per variant (median reported).
    #[arg(long, default_value_t = 5)]
    repeat: usize,
    /// Point lights of the default bench scene.
    #[arg(long, default_value_t = 256)]
    lights: usize,
    /// Size of the default synthetic G-buffer.
    #[arg(long, default_value = "1920x1080")]
    size: String,
    /// Write tradeoff.csv and tradeoff.json (and the plots) into this folder.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    device: DeviceArgs,
}

pub(crate) fn parse_size(s: &str) -> Result<[u32; 2]> {
    let (w, h) =
        s.split_once(['x', 'X']).with_context(|| format!("--size: expected WIDTHxHEIGHT, got {s:?}"))?;
    let w: u32 = w.trim().parse().with_context(|| format!("--size: bad width {w:?}"))?;
    let h: u32 = h.trim().parse().with_context(|| format!("--size: bad height {h:?}"))?;
    vkphong::gbuffer::check_size(w, h, "--size")?;
    Ok([w, h])
}

pub(crate) fn cmd_bench(a: &BenchArgs) -> Result<()> {
    let size = parse_size(&a.size)?;
    let lights = a
        .lights
        .split(',')
        .map(|s| s.trim().parse::<usize>().with_context(|| format!("--lights: bad count {s:?}")))
        .collect::<Result<Vec<_>>>()?;
    let mut engine = Engine::new(&device_options(&a.device))?;
    let cfg = BenchConfig {
        size,
        lights,
        directional: a.directional,
        repeat: a.repeat,
        options: a.kernel.options(),
        baseline: a.baseline,
        roofline: a.roofline,
    };
    let quiet = a.json;
    let report = bench::run(&mut engine, &cfg, &mut |line| {
        if !quiet {
            eprintln!("  {line}");
        }
    })?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!("device: {} ({})", report.device, report.driver);
    println!(
        "G-buffer {}x{}, variant {}, median of {} runs after a warm-up",
        size[0], size[1], report.variant, report.repeat
    );
    println!(
        "{:>7} {:>4} {:>10} {:>9} {:>9} {:>9} {:>7} {:>9} {:>11} {:>9} {:>8} {:>8}",
        "points",
        "dirs",
        "kernel ms",
        "upload",
        "readback",
        "total",
        "xfer%",
        "Mpix/s",
        "Mevals/s",
        "base ms",
        "speedup",
        "/copy"
    );
    for r in &report.rows {
        let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
        println!(
            "{:>7} {:>4} {:>10.2} {:>9.2} {:>9.2} {:>9.2} {:>7.1} {:>9.1} {:>11.1} {:>9} {:>8} {:>8}",
            r.point_lights,
            r.directional_lights,
            r.kernel_ms,
            r.upload_ms,
            r.readback_ms,
            r.total_ms,
            r.transfer_share * 100.0,
            r.mpixels_per_s,
            r.mevals_per_s,
            opt(r.baseline_kernel_ms, 2),
            opt(r.baseline_speedup, 2),
            opt(r.ratio_to_copy, 2),
        );
    }
    Ok(())
}

/// A one-line progress bar on stderr, redrawn in place.
fn progress_bar(done: usize, total: usize, what: &str) {
    use std::io::{IsTerminal as _, Write as _};
    if !std::io::stderr().is_terminal() {
        return;
    }
    let width = 30;
    let filled = if total == 0 { width } else { done * width / total };
    let mut err = std::io::stderr();
    let _ = write!(
        err,
        "\r[{}{}] {done}/{total} {:<48}",
        "=".repeat(filled),
        " ".repeat(width - filled),
        what.chars().take(48).collect::<String>()
    );
    if done >= total {
        let _ = writeln!(err);
    }
    let _ = err.flush();
}

pub(crate) fn cmd_tradeoff(a: &TradeoffArgs) -> Result<()> {
    let (g, scene, view_proj) = match (&a.gbuffer, &a.scene) {
        (Some(gp), Some(sp)) => {
            let (g, s) = load_inputs(gp, sp)?;
            (g, s, None)
        }
        _ => {
            let [w, h] = parse_size(&a.size)?;
            let g = vkphong::synthetic::gbuffer(w, h);
            let s = vkphong::synthetic::scene(a.lights, 1, w as f64 / h as f64);
            (g, s, Some(vkphong::synthetic::view_proj(w, h, 1.0)))
        }
    };
    let mut engine = Engine::new(&device_options(&a.device))?;
    let f = engine.device().info().features;
    let variants = vkphong::tradeoff::variants(view_proj, f.shader_float16, f.shader_float64);
    let report = vkphong::tradeoff::run(&mut engine, &g, &scene, &variants, a.repeat, &mut progress_bar)?;
    println!(
        "device: {}; G-buffer {}x{}; {} lights; kernel time median of {} interleaved runs; errors against the f64 reference; * = Pareto front",
        report.device, report.size[0], report.size[1], report.lights, report.repeat
    );
    print!("{}", report.table());
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create the folder", dir.display()))?;
        io::write_atomic(&dir.join("tradeoff.csv"), report.csv().as_bytes())?;
        io::write_atomic(&dir.join("tradeoff.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
        println!("wrote {}/tradeoff.csv and tradeoff.json", dir.display());
    }
    Ok(())
}

