//! `vkphong bench` and `vkphong tradeoff`: throughput and the speed-against-accuracy report.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use serde::Serialize;

use vkphong::bench::{self, median, BenchConfig, BenchReport};
use vkphong::engine::{Engine, ShadeOptions};
use vkphong::io;
use vkphong::tradeoff::Variant;
use vkphong::Precision;

use crate::{device_options, load_inputs, DeviceArgs, KernelArgs};

#[derive(Args)]
pub(crate) struct BenchArgs {
    /// G-buffer size, WIDTHxHEIGHT [default: 1920x1080; with --render 1280x720].
    #[arg(long)]
    size: Option<String>,
    /// Point-light counts, comma separated (each row adds the directional lights).
    #[arg(long, default_value = "1,8,64,256")]
    lights: String,
    /// Directional lights per row.
    #[arg(long, default_value_t = 1)]
    directional: usize,
    /// Timed runs per row (after one warm-up run).
    #[arg(long, default_value_t = 5, value_parser = crate::parse_count)]
    repeat: usize,
    /// Also time the plain baseline kernel and print the speedup.
    #[arg(long)]
    baseline: bool,
    /// Also time a copy kernel that only reads the G-buffer and writes the output.
    #[arg(long)]
    roofline: bool,
    /// Measure these variants of `vkphong tradeoff` by name (case-insensitive; repeatable or comma
    /// separated, for example `--variant "f32 fast pow,f16"`) instead of the kernel options.
    #[arg(
        long,
        value_delimiter = ',',
        conflicts_with_all = [
            "precision", "specular_accuracy", "gbuffer_encoding", "general", "light_data", "material_data",
        ]
    )]
    variant: Vec<String>,
    /// `lights`: 1, 2, 4, ..., 1024 spread-out point lights (and one directional light) on the terrain
    /// scaled 10x, each shaded unculled and with culling at E = 1/1024, to show how cost grows.
    #[arg(
        long,
        value_enum,
        conflicts_with_all = [
            "lights", "directional", "variant", "baseline", "roofline",
            "precision", "specular_accuracy", "gbuffer_encoding", "general", "light_data", "material_data",
        ]
    )]
    sweep: Option<Sweep>,
    /// Time the render path instead: a built-in mesh of about 100k triangles (a finely tessellated sphere
    /// on a plane) with 8 point lights at 1280x720 (`--size` overrides), G-buffer raster pass plus
    /// lighting, with the breakdown.
    #[arg(
        long,
        conflicts_with_all = [
            "sweep", "variant", "baseline", "roofline", "lights", "directional", "precision",
            "specular_accuracy", "gbuffer_encoding", "general", "cull_epsilon", "cull_tail",
        ]
    )]
    render: bool,
    /// Print every figure as JSON (one document).
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    kernel: KernelArgs,
    #[command(flatten)]
    device: DeviceArgs,
}

/// What `vkphong bench --sweep` varies.
#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub(crate) enum Sweep {
    /// The point-light count, unculled against culled.
    Lights,
    /// Shininess 1 to 10^4: error of the specular term and kernel time, fast against accurate pow.
    Shininess,
    /// A scene with only directional lights and no specular: the specialised kernel against the
    /// general one.
    Specialisation,
    /// Lights whose attenuated contributions fall below 2^-126 (denormal range) against ordinary ones.
    Denormals,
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
    #[arg(long, default_value_t = 5, value_parser = crate::parse_count)]
    repeat: usize,
    /// Point lights of the default bench scene.
    #[arg(long, default_value_t = 256, conflicts_with = "gbuffer")]
    lights: usize,
    /// Size of the default synthetic G-buffer.
    #[arg(long, default_value = "1920x1080", conflicts_with = "gbuffer")]
    size: String,
    /// Default scene with the point lights spread out over the terrain scaled 10x, each reaching a
    /// small part of it (the `bench --sweep lights` scene), so that culling has lights to cull.
    #[arg(long, conflicts_with = "gbuffer")]
    spread: bool,
    /// Write tradeoff.csv and tradeoff.json (and the plots) into this folder.
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    device: DeviceArgs,
}

/// Refuses a built-in scene of `points` point and `directional` directional lights (plus its ambient
/// light) past the scene limit, naming the options, before anything is allocated for it.
fn check_synthetic_lights(points: usize, directional: Option<usize>) -> Result<()> {
    // `None`: the command has no --directional (tradeoff's scene has one directional light).
    let total = points.saturating_add(directional.unwrap_or(1)).saturating_add(1);
    if total > vkphong::model::MAX_LIGHTS {
        let with = directional
            .map_or(" and its directional light".to_string(), |d| format!(" with --directional {d}"));
        bail!(
            "--lights {points}{with}: the built-in scene would have {total} lights (with its ambient \
             light), above the limit of {}",
            vkphong::model::MAX_LIGHTS
        );
    }
    Ok(())
}

pub(crate) fn parse_size(s: &str) -> Result<[u32; 2]> {
    let (w, h) =
        s.split_once(['x', 'X']).with_context(|| format!("--size: expected WIDTHxHEIGHT, got {s:?}"))?;
    let w: u32 = w.trim().parse().with_context(|| format!("--size: bad width {w:?}"))?;
    let h: u32 = h.trim().parse().with_context(|| format!("--size: bad height {h:?}"))?;
    if w == 0 || h == 0 {
        bail!("--size: {w}x{h} is empty");
    }
    vkphong::gbuffer::check_size(w, h, "--size")?;
    Ok([w, h])
}

/// The name a `--variant` argument is matched by: lower case, single spaces.
fn variant_key(name: &str) -> String {
    name.split_whitespace().collect::<Vec<_>>().join(" ").to_lowercase()
}

/// The variants named by `--variant`, in the order given (repeats dropped). A name that is not a
/// variant is an error listing the variants; one the device cannot run names the missing feature.
fn choose_variants(engine: &Engine, size: [u32; 2], names: &[String]) -> Result<Vec<Variant>> {
    let view_proj = Some(vkphong::synthetic::view_proj(size[0], size[1], 1.0));
    let every = vkphong::gpu::EnabledFeatures {
        shader_float16: true,
        shader_float64: true,
        shared_float32_atomic_add: true,
        synchronization2: false,
    };
    // The bench's scene is the synthetic one, whose table can be baked.
    let materials = vkphong::synthetic::scene(1, 1, 1.0).materials.len();
    let all = vkphong::tradeoff::variants(view_proj, every, materials);
    let info = engine.device().info();
    let available = vkphong::tradeoff::variants(view_proj, info.features, materials);
    let mut chosen: Vec<Variant> = Vec::new();
    for name in names {
        let key = variant_key(name);
        let Some(v) = all.iter().find(|v| variant_key(&v.name) == key) else {
            let list: Vec<String> = all.iter().map(|v| format!("\"{}\"", v.name)).collect();
            bail!("--variant: unknown variant {name:?}; the variants are {}", list.join(", "));
        };
        if !available.iter().any(|a| a.name == v.name) {
            let feature = match v.options.precision {
                Precision::F16 => "shaderFloat16",
                Precision::F64 => "shaderFloat64",
                Precision::F32 if v.options.cull_tail => {
                    "shaderSharedFloat32AtomicAdd (VK_EXT_shader_atomic_float)"
                }
                Precision::F32 => "a feature the variant needs",
            };
            bail!("--variant {:?}: the Vulkan device `{}` does not support {feature}", v.name, info.name);
        }
        if !chosen.iter().any(|c| c.name == v.name) {
            chosen.push(v.clone());
        }
    }
    Ok(chosen)
}

/// One variant's benchmark in the JSON of `bench --variant`.
#[derive(Serialize)]
struct VariantBench {
    /// The variant's name.
    name: String,
    #[serde(flatten)]
    report: BenchReport,
}

fn print_bench_table(report: &BenchReport) {
    println!(
        "{:>7} {:>4} {:>10} {:>9} {:>9} {:>9} {:>7} {:>9} {:>11} {:>9} {:>8} {:>8} {:>8} {:>10}",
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
        "/copy",
        "lights",
        "materials"
    );
    for r in &report.rows {
        let opt = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
        println!(
            "{:>7} {:>4} {:>10.2} {:>9.2} {:>9.2} {:>9.2} {:>7.1} {:>9.1} {:>11.1} {:>9} {:>8} {:>8} {:>8} {:>10}",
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
            if r.baked_lights { "baked" } else { "uniform" },
            match (r.baked_materials, r.integer_power) {
                (true, true) => "baked x^n",
                (true, false) => "baked",
                _ => "table",
            },
        );
    }
}

/// The `--render` bench scene: ~100k triangles and 8 point lights.
fn render_bench_scene() -> vkphong::render::RenderScene {
    use glam::DVec3;
    use vkphong::model::{Attenuation, Light, PointLight, Space};
    let mut rs = vkphong::render::default_scene();
    let mut mesh = vkphong::mesh::plane([0.0, 0.0, 0.0], 4.0, 0);
    mesh.append(vkphong::mesh::uv_sphere([0.0, 0.0, 1.2], 1.2, 320, 160, 3));
    // Z up: look at the sphere from above and in front.
    let view_to_world =
        glam::DMat4::look_at_rh(DVec3::new(0.0, -5.5, 4.0), DVec3::new(0.0, 0.0, 0.9), DVec3::Z).inverse();
    rs.mesh = mesh;
    rs.view = vkphong::render::View {
        view_to_world,
        yfov: Some(45f64.to_radians()),
        ymag: 1.0,
        znear: 0.5,
        zfar: 30.0,
    };
    let mut rng = vkphong::synthetic::Rng::new(8);
    rs.scene.lights = (0..8)
        .map(|k| {
            let t = k as f64 / 8.0 * std::f64::consts::TAU;
            let c = DVec3::new(rng.range(0.3, 0.8), rng.range(0.3, 0.8), rng.range(0.3, 0.8));
            Light::Point(PointLight {
                range: None,
                position: DVec3::new(3.0 * t.cos(), 3.0 * t.sin(), 2.5),
                diffuse: c,
                specular: c,
                attenuation: Attenuation { a: 0.02, b: 0.05, c: 1.0 },
                space: Space::World,
            })
        })
        .chain([Light::Ambient(DVec3::splat(0.05))])
        .collect();
    rs
}

fn bench_render(a: &BenchArgs) -> Result<()> {
    let [w, h] = match &a.size {
        Some(size) => parse_size(size)?,
        None => [1280, 720],
    };
    let device = vkphong::gpu::Device::new(&device_options(&a.device))?;
    let mut renderer = vkphong::render::Renderer::new(&device)?;
    let rs = render_bench_scene();
    let opts = vkphong::render::RenderOptions {
        width: w,
        height: h,
        samples: 1,
        light_data: a.kernel.light_data.into(),
        material_data: a.kernel.material_data.into(),
        ..Default::default()
    };
    opts.target_extent(device.info().limits.max_image_dimension)
        .with_context(|| format!("--render --size {w}x{h}"))?;
    let first = renderer.render(&rs, &opts)?; // creates targets, compiles pipelines, warms up
    let mut rows = Vec::new();
    for _ in 0..a.repeat.max(1) {
        rows.push(renderer.render(&rs, &opts)?.timings);
    }
    let med = |f: fn(&vkphong::render::RenderTimings) -> f64| {
        let v: Vec<f64> = rows.iter().map(f).collect();
        bench::median(&v)
    };
    let (up, gb, sh, rb, tot) = (
        med(|t| t.upload_ms),
        med(|t| t.gbuffer_ms),
        med(|t| t.shading_ms),
        med(|t| t.readback_ms),
        med(|t| t.total_ms),
    );
    let baked = first.baked_lights;
    let materials = first.baked_materials;
    if a.json {
        let v = serde_json::json!({
            "device": device.info().name, "size": [w, h], "triangles": first.triangles, "lights": 8,
            "baked_lights": baked, "baked_materials": materials.is_some(),
            "integer_power": materials == Some(true),
            "first_render_setup_ms": first.timings.setup_ms, "first_render_total_ms": first.timings.total_ms,
            "median": {"upload_ms": up, "gbuffer_ms": gb, "shading_ms": sh, "readback_ms": rb, "total_ms": tot},
            "runs": rows,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("device: {} ({})", device.info().name, device.info().driver);
    println!(
        "render bench: {} triangles, 8 point lights ({}), materials {}, {w}x{h}, median of {} runs after a warm-up",
        first.triangles,
        if baked { "baked" } else { "uniform buffers" },
        match materials {
            Some(true) => "baked, x^alpha by squaring",
            Some(false) => "baked",
            None => "from the table",
        },
        rows.len()
    );
    println!(
        "  first render: setup (targets, pipelines) {:.0} ms, then {:.0} ms",
        first.timings.setup_ms, first.timings.total_ms
    );
    println!("  upload {up:.1} ms | G-buffer pass {gb:.1} ms | lighting {sh:.1} ms | readback {rb:.1} ms | end to end {tot:.1} ms");
    Ok(())
}

/// Median kernel time of `repeat` interleaved runs of each (scene, options) pair, after a warm-up each.
fn interleaved(
    engine: &mut Engine,
    g: &vkphong::GBuffer,
    runs: &[(&vkphong::Scene, vkphong::ShadeOptions)],
    repeat: usize,
) -> Result<Vec<(f64, vkphong::Shaded)>> {
    let mut last = Vec::new();
    for (s, o) in runs {
        engine.prepare(s, o)?;
        last.push(engine.shade(g, s, o)?);
    }
    let mut times = vec![Vec::new(); runs.len()];
    for _ in 0..repeat.max(1) {
        for (i, (s, o)) in runs.iter().enumerate() {
            let out = engine.shade(g, s, o)?;
            times[i].push(out.timings.kernel_ms);
            last[i] = out;
        }
    }
    Ok(times.iter().map(|t| bench::median(t)).zip(last).collect())
}

fn sweep_shininess(a: &BenchArgs, size: [u32; 2]) -> Result<()> {
    use vkphong::SpecularAccuracy;
    let mut engine = Engine::new(&device_options(&a.device))?;
    let g = vkphong::synthetic::gbuffer(size[0], size[1]);
    let mut rows = Vec::new();
    for alpha in [1.0, 10.0, 100.0, 1e3, 1e4] {
        // Specular only: kd = ka = 0, so the image is the specular term itself.
        let mut scene = vkphong::synthetic::scene(8, 1, size[0] as f64 / size[1] as f64);
        for m in &mut scene.materials {
            m.kd = glam::DVec3::ZERO;
            m.ka = glam::DVec3::ZERO;
            m.ks = glam::DVec3::ONE;
            m.shininess = alpha;
        }
        let reference = vkphong::reference::shade(&g, &scene)?;
        let fast = vkphong::ShadeOptions { accuracy: SpecularAccuracy::Fast, ..Default::default() };
        let accurate = vkphong::ShadeOptions::default();
        let r = interleaved(&mut engine, &g, &[(&scene, fast), (&scene, accurate)], a.repeat)?;
        let err = |px: &[[f32; 4]]| {
            let mut worst: f64 = 0.0;
            for (t, r) in px.iter().zip(&reference) {
                for c in 0..3 {
                    if r[c] > 1e-3 {
                        worst = worst.max((t[c] as f64 - r[c]).abs() / r[c]);
                    }
                }
            }
            worst
        };
        let (ef, ea) = (err(&r[0].1.pixels), err(&r[1].1.pixels));
        rows.push(
            serde_json::json!({"shininess": alpha, "fast_kernel_ms": r[0].0, "accurate_kernel_ms": r[1].0,
            "fast_max_rel_error": ef, "accurate_max_rel_error": ea}),
        );
        if !a.json {
            println!(
                "shininess {alpha:>7}: fast {:8.2} ms, error {ef:.2e} | accurate {:8.2} ms, error {ea:.2e} | error ratio {:7.1}x, cost {:.2}x",
                r[0].0,
                r[1].0,
                ef / ea.max(1e-300),
                r[1].0 / r[0].0
            );
        }
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"device": engine.device().info().name, "size": size, "rows": rows})
            )?
        );
    } else {
        println!("(max relative error of the specular term where it exceeds 1e-3; 8 point + 1 directional lights; {}x{} on {})", size[0], size[1], engine.device().info().name);
    }
    Ok(())
}

fn sweep_specialisation(a: &BenchArgs, size: [u32; 2]) -> Result<()> {
    let mut engine = Engine::new(&device_options(&a.device))?;
    let g = vkphong::synthetic::gbuffer(size[0], size[1]);
    let mut scene = vkphong::synthetic::scene(0, 16, size[0] as f64 / size[1] as f64);
    for m in &mut scene.materials {
        m.ks = glam::DVec3::ZERO;
    }
    let specialised = vkphong::ShadeOptions::default();
    let general = vkphong::ShadeOptions { specialize: false, ..Default::default() };
    let r = interleaved(&mut engine, &g, &[(&scene, specialised), (&scene, general)], a.repeat)?;
    let terms = vkphong::shade::SceneTerms::of(&scene);
    let text = vkphong::shade::explain(
        &scene,
        terms,
        vkphong::Precision::F32,
        vkphong::SpecularAccuracy::Accurate,
        false,
        false,
    );
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"device": engine.device().info().name, "size": size,
            "specialised_kernel_ms": r[0].0, "general_kernel_ms": r[1].0, "speedup": r[1].0 / r[0].0})
            )?
        );
    } else {
        print!("{text}");
        println!(
            "16 directional lights, no specular, {}x{}: specialised {:.2} ms, general {:.2} ms: {:.2}x faster",
            size[0],
            size[1],
            r[0].0,
            r[1].0,
            r[1].0 / r[0].0
        );
    }
    Ok(())
}

fn sweep_denormals(a: &BenchArgs, size: [u32; 2]) -> Result<()> {
    use vkphong::model::{Attenuation, Light};
    let mut engine = Engine::new(&device_options(&a.device))?;
    let g = vkphong::synthetic::gbuffer(size[0], size[1]);
    let near = vkphong::synthetic::scene(64, 0, size[0] as f64 / size[1] as f64);
    // The same lights pushed 1e15 away with inverse-square falloff and dim colours: every attenuated
    // contribution is ~1e-40, in f32's denormal range.
    let mut far = near.clone();
    for l in &mut far.lights {
        if let Light::Point(p) = l {
            p.position.z += 1e15;
            p.attenuation = Attenuation::INVERSE_SQUARE;
            p.diffuse *= 1e-10;
            p.specular *= 1e-10;
        }
    }
    let opts = vkphong::ShadeOptions::default();
    let r = interleaved(&mut engine, &g, &[(&near, opts), (&far, opts)], a.repeat)?;
    let reference = vkphong::reference::shade(&g, &far)?;
    let stats = vkphong::metrics::compare(&r[1].1.pixels, &reference);
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(
                &serde_json::json!({"device": engine.device().info().name, "size": size,
            "ordinary_kernel_ms": r[0].0, "denormal_kernel_ms": r[1].0, "ratio": r[1].0 / r[0].0, "denormal_error": stats})
            )?
        );
    } else {
        println!(
            "64 point lights, {}x{}: ordinary contributions {:.2} ms, contributions below 2^-126 {:.2} ms ({:.2}x); error of the latter: max rel {:.2e}, non-finite {}",
            size[0],
            size[1],
            r[0].0,
            r[1].0,
            r[1].0 / r[0].0,
            stats.max_rel,
            stats.non_finite
        );
    }
    Ok(())
}

pub(crate) fn cmd_bench(a: &BenchArgs) -> Result<()> {
    a.kernel.check()?;
    if a.render {
        return bench_render(a);
    }
    let size = parse_size(a.size.as_deref().unwrap_or("1920x1080"))?;
    match a.sweep {
        Some(Sweep::Shininess) => return sweep_shininess(a, size),
        Some(Sweep::Specialisation) => return sweep_specialisation(a, size),
        Some(Sweep::Denormals) => return sweep_denormals(a, size),
        _ => {}
    }
    if let Some(Sweep::Lights) = a.sweep {
        return sweep_lights(a, size);
    }
    let lights = a
        .lights
        .split(',')
        .map(|s| s.trim().parse::<usize>().with_context(|| format!("--lights: bad count {s:?}")))
        .collect::<Result<Vec<_>>>()?;
    for &n in &lights {
        check_synthetic_lights(n, Some(a.directional))?;
    }
    let mut engine = Engine::new(&device_options(&a.device))?;
    let runs: Vec<(Option<String>, ShadeOptions)> = if a.variant.is_empty() {
        let mut options = a.kernel.options();
        if options.encoding == vkphong::BufferEncoding::DepthOct {
            // Positions come back from depth with the synthetic G-buffer's own camera.
            options.view_proj = Some(vkphong::synthetic::view_proj(size[0], size[1], 1.0));
        }
        vec![(None, options)]
    } else {
        choose_variants(&engine, size, &a.variant)?.into_iter().map(|v| (Some(v.name), v.options)).collect()
    };
    let quiet = a.json;
    let mut reports = Vec::with_capacity(runs.len());
    for (name, options) in runs {
        let cfg = BenchConfig {
            size,
            lights: lights.clone(),
            directional: a.directional,
            repeat: a.repeat,
            options,
            baseline: a.baseline,
            roofline: a.roofline,
        };
        let prefix = name.as_ref().map_or(String::new(), |n| format!("{n}: "));
        let report = bench::run(&mut engine, &cfg, &mut |line| {
            if !quiet {
                eprintln!("  {prefix}{line}");
            }
        })?;
        reports.push((name, report));
    }
    if a.json {
        let json = if a.variant.is_empty() {
            match reports.first() {
                Some((_, r)) => serde_json::to_string_pretty(r)?,
                None => bail!("no benchmark ran"),
            }
        } else {
            let v: Vec<VariantBench> = reports
                .into_iter()
                .map(|(name, report)| VariantBench { name: name.unwrap_or_default(), report })
                .collect();
            serde_json::to_string_pretty(&serde_json::json!({ "variants": v }))?
        };
        println!("{json}");
        return Ok(());
    }
    if let Some((_, r)) = reports.first() {
        println!("device: {} ({})", r.device, r.driver);
    }
    for (i, (name, report)) in reports.iter().enumerate() {
        if i > 0 {
            println!();
        }
        let label = match name {
            Some(n) => format!("variant \"{n}\" ({})", report.variant),
            None => format!("variant {}", report.variant),
        };
        println!(
            "G-buffer {}x{}, {label}, median of {} runs after a warm-up",
            size[0], size[1], report.repeat
        );
        print_bench_table(report);
    }
    Ok(())
}

/// The culling bound of `bench --sweep lights`.
const SWEEP_EPSILON: f64 = 1.0 / 1024.0;

/// One light count of `bench --sweep lights`.
#[derive(Serialize)]
struct SweepRow {
    /// Point lights.
    point_lights: usize,
    /// Directional lights.
    directional_lights: usize,
    /// Pixels of the G-buffer.
    pixels: u64,
    /// Median kernel time of the unculled f32 kernel, ms.
    unculled_kernel_ms: f64,
    /// Median kernel time of the culling kernel, ms.
    culled_kernel_ms: f64,
    /// Million light evaluations per second of the unculled kernel (pixels x lights / kernel time).
    unculled_mevals_per_s: f64,
    /// The same for the culling kernel, counting every light as evaluated.
    culled_mevals_per_s: f64,
    /// Median over runs of unculled kernel time over culled kernel time.
    speedup: f64,
    /// Estimated share of (pixel, point light) pairs within the cull radii.
    kept_share: Option<f64>,
    /// Every unculled kernel time, ms.
    unculled_samples_ms: Vec<f64>,
    /// Every culled kernel time, ms.
    culled_samples_ms: Vec<f64>,
}

/// The whole `bench --sweep lights` run.
#[derive(Serialize)]
struct SweepReport {
    device: String,
    driver: String,
    size: [u32; 2],
    repeat: usize,
    cull_epsilon: f64,
    scene: String,
    rows: Vec<SweepRow>,
}

fn sweep_lights(a: &BenchArgs, size: [u32; 2]) -> Result<()> {
    let [w, h] = size;
    let mut engine = Engine::new(&device_options(&a.device))?;
    let g = vkphong::synthetic::scaled_gbuffer(w, h, 10.0);
    let unculled = ShadeOptions::default();
    let culled = ShadeOptions { cull_epsilon: SWEEP_EPSILON, cull_always: true, ..ShadeOptions::default() };
    let repeat = a.repeat.max(1);
    let mut rows = Vec::new();
    for n in (0..=10).map(|k| 1usize << k) {
        let scene = vkphong::synthetic::spread_scene(n, w as f64 / h as f64, 10.0);
        let c = scene.light_counts();
        let lights = c.point + c.directional + c.spot;
        for o in [&unculled, &culled] {
            engine.prepare(&scene, o)?;
            engine.shade(&g, &scene, o)?; // warm-up: lavapipe compiles on first use
        }
        let (mut tu, mut tc, mut kept) = (Vec::new(), Vec::new(), None);
        for _ in 0..repeat {
            tu.push(engine.shade(&g, &scene, &unculled)?.timings.kernel_ms);
            let out = engine.shade(&g, &scene, &culled)?;
            tc.push(out.timings.kernel_ms);
            kept = out.culling.map(|(share, _)| share);
        }
        let (ku, kc) = (median(&tu), median(&tc));
        let ratios: Vec<f64> = tu.iter().zip(&tc).map(|(u, c)| u / c).collect();
        let evals = g.len() as f64 * lights as f64;
        let row = SweepRow {
            point_lights: c.point,
            directional_lights: c.directional,
            pixels: g.len() as u64,
            unculled_kernel_ms: ku,
            culled_kernel_ms: kc,
            unculled_mevals_per_s: evals / ku / 1e3,
            culled_mevals_per_s: evals / kc / 1e3,
            speedup: median(&ratios),
            kept_share: kept,
            unculled_samples_ms: tu,
            culled_samples_ms: tc,
        };
        if !a.json {
            eprintln!(
                "  {n} point lights: unculled {:.2} ms, culled {:.2} ms ({:.2}x)",
                row.unculled_kernel_ms, row.culled_kernel_ms, row.speedup
            );
        }
        rows.push(row);
    }
    let info = engine.device().info();
    let report = SweepReport {
        device: info.name.clone(),
        driver: info.driver.clone(),
        size,
        repeat,
        cull_epsilon: SWEEP_EPSILON,
        scene: "synthetic::spread_scene on the terrain scaled 10x".into(),
        rows,
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(());
    }
    println!("device: {} ({})", report.device, report.driver);
    println!(
        "G-buffer {w}x{h} (terrain scaled 10x), spread-out point lights + 1 directional, f32; culled: E = 1/1024, \
         always on; median of {repeat} interleaved runs after a warm-up"
    );
    println!(
        "{:>7} {:>12} {:>11} {:>12} {:>11} {:>8} {:>7}",
        "points", "unculled ms", "Mevals/s", "culled ms", "Mevals/s", "speedup", "kept/px"
    );
    for r in &report.rows {
        println!(
            "{:>7} {:>12.2} {:>11.1} {:>12.2} {:>11.1} {:>8.2} {:>7}",
            r.point_lights,
            r.unculled_kernel_ms,
            r.unculled_mevals_per_s,
            r.culled_kernel_ms,
            r.culled_mevals_per_s,
            r.speedup,
            r.kept_share.map_or("-".to_string(), |k| format!("{:.2}", k * r.point_lights as f64)),
        );
    }
    println!("speedup = unculled kernel time / culled kernel time (median of per-run ratios)");
    println!(
        "kept/px = point lights within their cull radius of a pixel, on average (estimated on a sample)"
    );
    Ok(())
}

/// A one-line progress bar on stderr, redrawn in place.
fn progress_bar(done: usize, total: usize, what: &str) {
    use std::io::{IsTerminal as _, Write as _};
    if !std::io::stderr().is_terminal() {
        return;
    }
    let width = 30;
    let filled = (done * width).checked_div(total).unwrap_or(width).min(width);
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

/// The files `tradeoff --out DIR` writes into DIR.
const TRADEOFF_FILES: [&str; 4] = ["tradeoff.csv", "tradeoff.json", "tradeoff.svg", "tradeoff.png"];

pub(crate) fn cmd_tradeoff(a: &TradeoffArgs) -> Result<()> {
    // The output folder is made (or found unusable) before the long run, not after it; if the command
    // then fails, the folders it made are removed again (they are still empty: the files are written
    // together at the end, all or none).
    if let Some(dir) = &a.out {
        // The four files it writes must not be its inputs (a scene called tradeoff.json in --out).
        let mut inputs: Vec<(&str, &Path)> = Vec::new();
        if let Some(gp) = &a.gbuffer {
            inputs.push(("the --gbuffer input", gp));
        }
        if let Some(sp) = &a.scene {
            inputs.push(("the --scene input", sp));
        }
        for name in TRADEOFF_FILES {
            io::check_output_is_not_an_input(&dir.join(name), &inputs)?;
        }
    }
    let mut made = match &a.out {
        Some(dir) => MadeFolders::create(dir)?,
        None => MadeFolders::default(),
    };
    let (g, scene, view_proj) = match (&a.gbuffer, &a.scene) {
        (Some(gp), Some(sp)) => {
            let (g, s) = load_inputs(gp, sp)?;
            (g, s, None)
        }
        _ => {
            let [w, h] = parse_size(&a.size)?;
            check_synthetic_lights(a.lights, None)?;
            let aspect = w as f64 / h as f64;
            if a.spread {
                let g = vkphong::synthetic::scaled_gbuffer(w, h, 10.0);
                let s = vkphong::synthetic::spread_scene(a.lights, aspect, 10.0);
                (g, s, Some(vkphong::synthetic::view_proj(w, h, 10.0)))
            } else {
                let g = vkphong::synthetic::gbuffer(w, h);
                let s = vkphong::synthetic::scene(a.lights, 1, aspect);
                (g, s, Some(vkphong::synthetic::view_proj(w, h, 1.0)))
            }
        }
    };
    let mut engine = Engine::new(&device_options(&a.device))?;
    let variants =
        vkphong::tradeoff::variants(view_proj, engine.device().info().features, scene.materials.len());
    let report = vkphong::tradeoff::run(&mut engine, &g, &scene, &variants, a.repeat, &mut progress_bar)?;
    println!(
        "device: {}; G-buffer {}x{}; {} lights; kernel time median of {} interleaved runs; errors against the f64 reference; * = Pareto front",
        report.device, report.size[0], report.size[1], report.lights, report.repeat
    );
    print!("{}", report.table());
    if let Some(dir) = &a.out {
        let csv = report.csv();
        let json = serde_json::to_string_pretty(&report)?;
        let (svg, png) = vkphong::plot::plot_files(&report)?;
        let paths = TRADEOFF_FILES.map(|n| dir.join(n));
        io::write_all_atomic(&[
            (&paths[0], csv.as_bytes()),
            (&paths[1], json.as_bytes()),
            (&paths[2], svg.as_bytes()),
            (&paths[3], &png),
        ])?;
        println!("wrote {}/{{{}}}", dir.display(), TRADEOFF_FILES.join(","));
    }
    made.keep();
    Ok(())
}

/// The folders `--out` made, deepest last, removed again on drop unless kept: a failed command leaves
/// no folder it made behind.
#[derive(Default)]
struct MadeFolders(Vec<PathBuf>);

impl MadeFolders {
    fn create(dir: &std::path::Path) -> Result<Self> {
        let mut missing: Vec<PathBuf> = dir
            .ancestors()
            .take_while(|d| !d.as_os_str().is_empty() && !d.exists())
            .map(|d| d.to_path_buf())
            .collect();
        missing.reverse();
        // Also removed if the command is interrupted or cannot write to stdout (no Drop runs then).
        io::register_made_folders(&missing);
        let made = MadeFolders(missing);
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("{}: --out: cannot create the folder: {e}", dir.display()))?;
        if !dir.is_dir() {
            bail!("{}: --out: not a folder", dir.display());
        }
        Ok(made)
    }

    fn keep(&mut self) {
        io::forget_made_folders(&self.0);
        self.0.clear();
    }
}

impl Drop for MadeFolders {
    fn drop(&mut self) {
        // remove_dir only removes empty folders, so nothing but what this command made can go. Forgot
        // only afterwards, so that an interrupt in between still removes them.
        for d in self.0.iter().rev() {
            let _ = std::fs::remove_dir(d);
        }
        io::forget_made_folders(&self.0);
    }
}
