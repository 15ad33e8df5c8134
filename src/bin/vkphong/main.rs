//! The `vkphong` command line: a thin layer over the library.

// Printing never panics: these shadow std's macros for the whole binary (they are defined before the
// modules that use them). A failed write to stdout (a full disk, a closed pipe) ends the command with
// one error line and exit status 1; stderr is best effort.
macro_rules! println {
    () => { $crate::console::out(format_args!("\n")) };
    ($($t:tt)*) => { $crate::console::out(format_args!("{}\n", format_args!($($t)*))) };
}
macro_rules! print {
    ($($t:tt)*) => { $crate::console::out(format_args!($($t)*)) };
}
macro_rules! eprintln {
    () => { $crate::console::err(format_args!("\n")) };
    ($($t:tt)*) => { $crate::console::err(format_args!("{}\n", format_args!($($t)*))) };
}
#[allow(unused_macros)]
macro_rules! eprint {
    ($($t:tt)*) => { $crate::console::err(format_args!($($t)*)) };
}

mod console;
mod perf;
mod render;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{bail, Result};
use clap::{Args, Parser, Subcommand, ValueEnum};

use vkphong::engine::{Engine, ShadeOptions};
use vkphong::gbuffer::GBuffer;
use vkphong::gpu::{list_devices, DeviceOptions};
use vkphong::io;
use vkphong::metrics::{self, ErrorStats};
use vkphong::shade::{
    explain, BufferEncoding, LightData, MaterialData, Precision, SceneTerms, SpecularAccuracy,
};
use vkphong::Scene;

#[derive(Parser)]
#[command(name = "vkphong", version, about = "Vulkan compute-shader Phong shading of G-buffers")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List the Vulkan devices vkphong can use.
    Devices,
    /// Shade a G-buffer EXR with a scene JSON into a PNG or EXR.
    Shade(ShadeArgs),
    /// Shade with the GPU and the f64 CPU reference and compare them.
    Validate(ValidateArgs),
    /// Measure kernel throughput on the built-in synthetic G-buffer.
    Bench(perf::BenchArgs),
    /// Run every kernel variant on the same input and compare speed against accuracy.
    Tradeoff(perf::TradeoffArgs),
    /// Render a glTF scene (or the built-in default scene) to PNG or EXR.
    Render(render::RenderArgs),
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum Backend {
    Gpu,
    Cpu,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum PngEncoding {
    Srgb,
    Linear,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum PrecisionArg {
    F16,
    F32,
    F64,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub(crate) enum LightDataArg {
    Auto,
    Baked,
    Uniform,
}

impl From<LightDataArg> for LightData {
    fn from(a: LightDataArg) -> Self {
        match a {
            LightDataArg::Auto => LightData::Auto,
            LightDataArg::Baked => LightData::Baked,
            LightDataArg::Uniform => LightData::Uniform,
        }
    }
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub(crate) enum MaterialDataArg {
    Auto,
    Baked,
    Table,
}

impl From<MaterialDataArg> for MaterialData {
    fn from(a: MaterialDataArg) -> Self {
        match a {
            MaterialDataArg::Auto => MaterialData::Auto,
            MaterialDataArg::Baked => MaterialData::Baked,
            MaterialDataArg::Table => MaterialData::Table,
        }
    }
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum AccuracyArg {
    Fast,
    Accurate,
    Schlick,
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
enum GbufEncodingArg {
    F32,
    F16Normal,
    OctNormal,
    DepthOct,
}

#[derive(Args, Clone)]
pub(crate) struct DeviceArgs {
    /// Device index or name substring (see `vkphong devices`); overrides VKPHONG_DEVICE.
    #[arg(long, allow_negative_numbers = true, value_parser = device_selector)]
    pub(crate) device: Option<String>,
}

/// A `--device` value: an empty one would match every device's name, so it is refused.
fn device_selector(s: &str) -> std::result::Result<String, String> {
    if s.trim().is_empty() {
        Err("give a device index or a name substring (`vkphong devices` lists them)".into())
    } else {
        Ok(s.to_string())
    }
}

#[derive(Args, Clone)]
pub(crate) struct KernelArgs {
    /// Arithmetic precision of the kernel.
    #[arg(long, value_enum, default_value = "f32")]
    precision: PrecisionArg,
    /// How x^alpha is evaluated.
    #[arg(long = "specular-accuracy", value_enum, default_value = "accurate")]
    specular_accuracy: AccuracyArg,
    /// G-buffer encoding on the device.
    #[arg(long = "gbuffer-encoding", value_enum, default_value = "f32")]
    gbuffer_encoding: GbufEncodingArg,
    /// Run the general kernel instead of one specialised to the scene.
    #[arg(long)]
    general: bool,
    /// Error-bounded tiled light culling: each point light is skipped in the 16x16 tiles where it
    /// cannot add E to any channel, so a pixel's error is at most E per culled light (f32 only; 0 =
    /// every light everywhere).
    #[arg(long = "cull-epsilon", default_value_t = 0.0, value_parser = parse_epsilon, allow_negative_numbers = true)]
    cull_epsilon: f64,
    /// With --cull-epsilon: estimate the culled lights' summed contribution instead of dropping it
    /// (slower, far more accurate; the same bound of E per culled light). Needs
    /// VK_EXT_shader_atomic_float (`vkphong devices`: "cull tail yes").
    #[arg(long = "cull-tail")]
    cull_tail: bool,
    /// Where the kernel reads its lights from: `baked` compiles them into the pipeline as
    /// specialisation constants (on lavapipe 1.2x to 3x faster at 64 lights, depending on the
    /// host, and faster to compile, but each light set compiles its own pipeline per chunk of 64 point
    /// lights); `uniform` reads uniform buffers, as a renderer whose lights change every frame does;
    /// `auto` bakes f32, unculled scenes of at most 8 chunks, unless --general or a light budget is
    /// asked for.
    #[arg(long = "light-data", value_enum, default_value = "auto")]
    pub(crate) light_data: LightDataArg,
    /// Where the kernel reads the material table from: `baked` compiles a table of at most 8
    /// materials into the pipeline (each pixel picks its entry with selects instead of fetching it, and
    /// where every shininess is a small integer, x^alpha is computed by repeated squaring: with at
    /// most 2 lights below 512, with more where the squarings cost fewer operations than exp2/log2,
    /// below about 64 for a few materials; `--explain` shows it; each table compiles its own
    /// pipelines); `table`
    /// reads the table per pixel; `auto` bakes f32 tables of at most 8 materials, unless --general is
    /// asked for.
    #[arg(long = "material-data", value_enum, default_value = "auto")]
    pub(crate) material_data: MaterialDataArg,
}

fn parse_epsilon(s: &str) -> std::result::Result<f64, String> {
    let v = parse_number_or_fraction(s)?;
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("the culling bound must be finite and >= 0, not {s}"))
    }
}

/// A number, or a fraction such as 1/1024.
fn parse_number_or_fraction(s: &str) -> std::result::Result<f64, String> {
    Ok(match s.split_once('/') {
        Some((a, b)) => {
            let (a, b) = (a.trim().parse::<f64>(), b.trim().parse::<f64>());
            match (a, b) {
                (Ok(a), Ok(b)) if b != 0.0 => a / b,
                _ => return Err(format!("`{s}` is not a number or a fraction like 1/1024")),
            }
        }
        None => {
            s.trim().parse::<f64>().map_err(|_| format!("`{s}` is not a number or a fraction like 1/1024"))?
        }
    })
}

/// `--repeat`: a whole number of at least 1.
pub(crate) fn parse_count(s: &str) -> std::result::Result<usize, String> {
    match s.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("must be a whole number of at least 1, not {s}")),
    }
}

/// `--tolerance`: a finite number >= 0, or a fraction such as 1/65536.
fn parse_tolerance(s: &str) -> std::result::Result<f64, String> {
    let v = parse_number_or_fraction(s)?;
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("must be a finite number >= 0, not {s}"))
    }
}

impl KernelArgs {
    /// Refuses combinations that would silently do something else than asked.
    pub(crate) fn check(&self) -> Result<()> {
        if self.light_data == LightDataArg::Baked && self.precision != PrecisionArg::F32 {
            bail!("--light-data baked: baked lights are implemented for --precision f32 only");
        }
        if self.light_data == LightDataArg::Baked && self.cull_epsilon > 0.0 {
            bail!(
                "--light-data baked: culling reads its lights from a storage buffer, so it cannot bake them; \
                 drop --cull-epsilon or use --light-data auto"
            );
        }
        if self.material_data == MaterialDataArg::Baked && self.precision != PrecisionArg::F32 {
            bail!("--material-data baked: baked materials are implemented for --precision f32 only");
        }
        if self.cull_tail && self.cull_epsilon == 0.0 {
            bail!("--cull-tail: estimates what culling drops, so it needs --cull-epsilon E with E > 0");
        }
        if self.cull_epsilon > 0.0 && self.precision != PrecisionArg::F32 {
            bail!("--cull-epsilon: light culling is implemented for --precision f32 only");
        }
        Ok(())
    }

    /// Refuses `--material-data baked` for a scene whose table is too large to bake, and a table larger
    /// than the precision's kernel holds, naming the file and the option.
    fn check_scene(&self, scene: &Scene, path: &Path) -> Result<()> {
        let precision = self.options().precision;
        let limit = vkphong::shade::layout::max_materials(precision);
        if scene.materials.len() > limit {
            bail!(
                "{}: materials: {} entries, above the limit of {limit} for --precision {}",
                path.display(),
                scene.materials.len(),
                precision.name()
            );
        }
        check_baked_materials(self.material_data, scene, precision, path.display())
    }

    /// `shade` and `validate` read positions from the G-buffer file, which carries no camera.
    fn check_file_input(&self) -> Result<()> {
        if self.gbuffer_encoding == GbufEncodingArg::DepthOct {
            bail!(
                "--gbuffer-encoding depth-oct: rebuilds positions from depth with the camera's view-projection, \
                 which a G-buffer EXR does not carry; use f32, f16-normal or oct-normal (bench and tradeoff \
                 run depth-oct with their synthetic camera)"
            );
        }
        Ok(())
    }

    /// Whether any option of the GPU kernel differs from its default (the CPU reference has none).
    fn any_set(&self) -> bool {
        self.precision != PrecisionArg::F32
            || self.specular_accuracy != AccuracyArg::Accurate
            || self.gbuffer_encoding != GbufEncodingArg::F32
            || self.general
            || self.cull_epsilon != 0.0
            || self.cull_tail
            || self.light_data != LightDataArg::Auto
            || self.material_data != MaterialDataArg::Auto
    }

    pub(crate) fn options(&self) -> ShadeOptions {
        ShadeOptions {
            precision: match self.precision {
                PrecisionArg::F16 => Precision::F16,
                PrecisionArg::F32 => Precision::F32,
                PrecisionArg::F64 => Precision::F64,
            },
            accuracy: match self.specular_accuracy {
                AccuracyArg::Fast => SpecularAccuracy::Fast,
                AccuracyArg::Accurate => SpecularAccuracy::Accurate,
                AccuracyArg::Schlick => SpecularAccuracy::Schlick,
            },
            encoding: match self.gbuffer_encoding {
                GbufEncodingArg::F32 => BufferEncoding::F32,
                GbufEncodingArg::F16Normal => BufferEncoding::F16Normal,
                GbufEncodingArg::OctNormal => BufferEncoding::OctNormal,
                GbufEncodingArg::DepthOct => BufferEncoding::DepthOct,
            },
            specialize: !self.general,
            cull_epsilon: self.cull_epsilon,
            cull_tail: self.cull_tail,
            light_data: self.light_data.into(),
            material_data: self.material_data.into(),
            ..ShadeOptions::default()
        }
    }
}

#[derive(Args)]
struct ShadeArgs {
    /// G-buffer OpenEXR file (P.X/Y/Z, N.X/Y/Z, optional M; or Blender pass names).
    #[arg(long)]
    gbuffer: PathBuf,
    /// Scene JSON file.
    #[arg(long)]
    scene: PathBuf,
    /// Output file: .png (sRGB by default) or .exr (linear RGBA f32).
    #[arg(short, long)]
    output: PathBuf,
    /// gpu (Vulkan) or cpu (the f64 reference).
    #[arg(long, value_enum, default_value = "gpu")]
    backend: Backend,
    /// PNG transfer encoding [default: srgb] (.png output only).
    #[arg(long, value_enum)]
    encoding: Option<PngEncoding>,
    /// Print which kernel variant was chosen and why.
    #[arg(long)]
    explain: bool,
    /// Host memory: the G-buffer is read, shaded and written this many pixels (whole rows, at least
    /// one) at a time, so a file of any size shades in bounded memory (two bands at once: the next
    /// band is read while one is shaded).
    #[arg(long, default_value_t = DEFAULT_BAND_PIXELS, value_parser = clap::value_parser!(u64).range(1..))]
    band_pixels: u64,
    #[command(flatten)]
    kernel: KernelArgs,
    #[command(flatten)]
    device: DeviceArgs,
}

/// `shade --band-pixels`'s default: 2^24 pixels (4096 x 4096). An 8192^2 shade peaked at 2.0 GB
/// resident with the next band read ahead (1.5 GB without).
const DEFAULT_BAND_PIXELS: u64 = 1 << 24;
/// Largest PNG `shade` writes: PNG is encoded from the whole 8-bit image in memory (4 bytes a pixel).
const MAX_PNG_PIXELS: u64 = 1 << 28;

#[derive(Args)]
struct ValidateArgs {
    /// G-buffer OpenEXR file.
    #[arg(long)]
    gbuffer: PathBuf,
    /// Scene JSON file.
    #[arg(long)]
    scene: PathBuf,
    /// Largest accepted error relative to max(|ref|, 1).
    #[arg(long, default_value_t = metrics::DEFAULT_TOLERANCE, value_parser = parse_tolerance, allow_negative_numbers = true)]
    tolerance: f64,
    /// Print the figures as JSON.
    #[arg(long)]
    json: bool,
    /// Host memory: the G-buffer is read, shaded and compared this many pixels (whole rows, at least
    /// one) at a time (two bands at once: the next band is read while one is shaded).
    #[arg(long, default_value_t = DEFAULT_BAND_PIXELS, value_parser = clap::value_parser!(u64).range(1..))]
    band_pixels: u64,
    #[command(flatten)]
    kernel: KernelArgs,
    #[command(flatten)]
    device: DeviceArgs,
}

/// Refuses `--material-data baked` where `scene` (named `label`) cannot be baked at `precision`.
pub(crate) fn check_baked_materials(
    arg: MaterialDataArg,
    scene: &Scene,
    precision: Precision,
    label: impl std::fmt::Display,
) -> Result<()> {
    if arg == MaterialDataArg::Baked {
        if let Err(why) = MaterialData::from(arg).bakes(scene.materials.len(), precision) {
            bail!("{label}: materials: --material-data baked: {why}");
        }
    }
    Ok(())
}

pub(crate) fn device_options(d: &DeviceArgs) -> DeviceOptions {
    DeviceOptions { selector: d.device.clone(), ..Default::default() }
}

pub(crate) fn load_inputs(gbuffer: &Path, scene: &Path) -> Result<(GBuffer, Scene)> {
    let scene = io::read_scene(scene)?;
    let g = io::exr::read_gbuffer(gbuffer)?;
    g.check_materials(&scene, &gbuffer.display().to_string())?;
    Ok((g, scene))
}

pub(crate) enum OutFormat {
    Png,
    Exr,
}

pub(crate) fn out_format(path: &Path) -> Result<OutFormat> {
    match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
        Some("png") => Ok(OutFormat::Png),
        Some("exr") => Ok(OutFormat::Exr),
        _ => bail!("{}: output: unsupported extension (use .png or .exr)", path.display()),
    }
}

/// The f64 reference rounded to the output format, saturating at f32's largest value like the GPU.
fn reference_pixels(g: &GBuffer, scene: &Scene) -> vkphong::Result<Vec<[f32; 4]>> {
    Ok(vkphong::reference::shade(g, scene)?
        .into_iter()
        .map(|p| p.map(|v| metrics::saturate(v) as f32))
        .collect())
}

fn cmd_shade(a: &ShadeArgs) -> Result<()> {
    let format = out_format(&a.output)?;
    io::check_output_is_not_an_input(
        &a.output,
        &[("the --gbuffer input", &a.gbuffer), ("the --scene input", &a.scene)],
    )?;
    a.kernel.check()?;
    a.kernel.check_file_input()?;
    if a.backend == Backend::Cpu && a.kernel.any_set() {
        bail!(
            "--backend cpu: the f64 reference has no kernel options; drop --precision, --specular-accuracy, \
             --gbuffer-encoding, --general, --cull-epsilon, --cull-tail, --light-data and --material-data, or use \
             --backend gpu"
        );
    }
    if a.backend == Backend::Cpu && (a.device.device.is_some() || a.explain) {
        bail!("--backend cpu: the f64 reference runs on the host; drop --device and --explain, or use --backend gpu");
    }
    if matches!(format, OutFormat::Exr) && a.encoding.is_some() {
        bail!("--encoding: applies to .png output only (.exr output is always linear f32)");
    }
    let scene = io::read_scene(&a.scene)?;
    // The headers only: rows are read, shaded and written a band at a time, so host memory is bounded
    // by --band-pixels whatever the G-buffer's size.
    let file = io::exr::GBufferFile::open(&a.gbuffer)?;
    a.kernel.check_scene(&scene, &a.scene)?;
    let (width, height) = (file.width(), file.height());
    let pixels_total = width as u64 * height as u64;
    if matches!(format, OutFormat::Png) && pixels_total > MAX_PNG_PIXELS {
        bail!(
            "{}: output: a {width}x{height} PNG is above the limit of {MAX_PNG_PIXELS} pixels (16384 x 16384): \
             PNG is encoded whole in memory; write .exr, which is written a band at a time",
            a.output.display()
        );
    }
    let band_rows = band_rows(a.band_pixels, width, height);
    let bands = height.div_ceil(band_rows);
    let opts = a.kernel.options();
    let label = a.gbuffer.display().to_string();
    let t = std::time::Instant::now();
    let mut engine = match a.backend {
        Backend::Cpu => None,
        Backend::Gpu => Some(Engine::new(&device_options(&a.device))?),
    };
    if a.explain {
        let terms =
            if opts.specialize { SceneTerms::of(&scene) } else { SceneTerms::general(scene.specular) };
        let desc = Engine::desc_for(&opts, &scene);
        print!(
            "{}",
            explain(&scene, terms, opts.precision, opts.accuracy, desc.bake_lights, desc.bake_materials)
        );
    }
    let mut background = 0usize;
    let mut timings = vkphong::engine::Timings::default();
    // Per band: its covered pixels, the share of their (pixel, point light) pairs within the cull radii,
    // and whether it was culled.
    let mut culling: Vec<(usize, f64, bool)> = Vec::new();
    let mut shade_band = |bands: &mut BandReader, y0: u32| -> vkphong::Result<Vec<[f32; 4]>> {
        let g = bands.take(y0)?;
        g.check_materials_from_row(&scene, &label, y0)?;
        let band_background = g.background_count();
        background += band_background;
        match engine.as_mut() {
            None => reference_pixels(&g, &scene),
            Some(engine) => {
                let out = engine.shade(&g, &scene, &opts)?;
                if let Some((kept, used)) = out.culling {
                    culling.push((g.len() - band_background, kept, used));
                }
                timings.compile_ms += out.timings.compile_ms;
                timings.kernel_ms += out.timings.kernel_ms;
                timings.upload_ms += out.timings.upload_ms;
                timings.readback_ms += out.timings.readback_ms;
                Ok(out.pixels)
            }
        }
    };
    // The next band is read on another thread while this one is shaded and written.
    std::thread::scope(|scope| -> Result<()> {
        let mut bands = BandReader::start(scope, &file, band_rows);
        match format {
            OutFormat::Png => {
                let encoding = match a.encoding.unwrap_or(PngEncoding::Srgb) {
                    PngEncoding::Srgb => io::png::Encoding::Srgb,
                    PngEncoding::Linear => io::png::Encoding::Linear,
                };
                let mut rgba = Vec::with_capacity(pixels_total as usize * 4);
                let mut y = 0;
                while y < height {
                    let px = shade_band(&mut bands, y)?;
                    y += (px.len() / width as usize) as u32;
                    rgba.extend(io::png::to_rgba8(&px, encoding));
                }
                io::write_atomic(&a.output, &io::png::encode(width, height, &rgba)?)?;
            }
            OutFormat::Exr => {
                io::exr::write_rgba_rows(&a.output, width, height, &mut |y0| shade_band(&mut bands, y0))?
            }
        }
        Ok(())
    })?;
    if !culling.is_empty() {
        let covered: usize = culling.iter().map(|c| c.0).sum();
        let kept = culling.iter().map(|c| c.0 as f64 * c.1).sum::<f64>() / covered.max(1) as f64;
        let used = culling.iter().filter(|c| c.2).count();
        let how = if used == culling.len() {
            "culled, so each pixel's error is at most E per culled light".to_string()
        } else if used == 0 {
            "not culled: the culling kernel would be slower here, so every light was evaluated".to_string()
        } else {
            format!(
                "culled in {used} of {} bands (each pixel's error at most E per culled light); the others \
                 evaluated every light, where the culling kernel would have been slower",
                culling.len()
            )
        };
        println!("culling at E = {:.3e}: {:.2}% of the (pixel, point light) pairs are within the cull radii; {how}", opts.cull_epsilon, kept * 100.0);
    }
    let how = match &engine {
        None => "the f64 CPU reference".to_string(),
        Some(engine) => format!(
            "{} (pipelines {:.0} ms, kernel {:.2} ms, upload {:.2} ms, readback {:.2} ms)",
            engine.device().info().name,
            timings.compile_ms,
            timings.kernel_ms,
            timings.upload_ms,
            timings.readback_ms
        ),
    };
    let banded = if bands > 1 { format!(" in {bands} bands of {band_rows} rows") } else { String::new() };
    println!(
        "shaded {width}x{height} ({background} background pixels){banded} in {:.0} ms on {how} -> {}",
        t.elapsed().as_secs_f64() * 1e3,
        a.output.display()
    );
    Ok(())
}

fn print_stats(s: &ErrorStats, tolerance: f64) {
    println!("{:<34} {:>14}", "metric", "value");
    println!("{:<34} {:>14}", "pixels (covered)", format!("{} ({})", s.pixels, s.covered));
    println!("{:<34} {:>14.3e}", "max abs error", s.max_abs);
    println!("{:<34} {:>14.3e}", "max error / max(|ref|, 1)", s.max_rel);
    println!("{:<34} {:>14.3e}", "RMSE", s.rmse);
    println!("{:<34} {:>14.1}", "max ULP (f32, |ref| >= 2^-126)", s.max_ulp);
    println!("{:<34} {:>13.4}%", "8-bit sRGB pixels differing", s.srgb8_diff_share * 100.0);
    println!("{:<34} {:>14}", "8-bit sRGB max difference", s.srgb8_max_diff);
    println!("{:<34} {:>14}", "non-finite values", s.non_finite);
    println!("{:<34} {:>14}", "coverage mismatches", s.coverage_mismatch);
    println!("{:<34} {:>14.3e}", "tolerance (max rel)", tolerance);
}

fn cmd_validate(a: &ValidateArgs) -> Result<bool> {
    a.kernel.check()?;
    a.kernel.check_file_input()?;
    let scene = io::read_scene(&a.scene)?;
    // Band by band, as `shade` reads: the statistics accumulate over the bands.
    let file = io::exr::GBufferFile::open(&a.gbuffer)?;
    a.kernel.check_scene(&scene, &a.scene)?;
    let mut engine = Engine::new(&device_options(&a.device))?;
    let (width, height) = (file.width(), file.height());
    let band_rows = band_rows(a.band_pixels, width, height);
    let label = a.gbuffer.display().to_string();
    let opts = a.kernel.options();
    let mut acc = metrics::ErrorAccumulator::default();
    let (mut background, mut bands) = (0usize, 0u32);
    let (mut baked_lights, mut baked_materials) = (false, None);
    // The next band is read on another thread while this one is shaded and compared.
    std::thread::scope(|scope| -> Result<()> {
        let mut reader = BandReader::start(scope, &file, band_rows);
        let mut y0 = 0;
        while y0 < height {
            let g = reader.take(y0)?;
            g.check_materials_from_row(&scene, &label, y0)?;
            background += g.background_count();
            let out = engine.shade(&g, &scene, &opts)?;
            let reference = vkphong::reference::shade(&g, &scene)?;
            // The f64 kernel's own result, not its f32 rounding, so its 1e-12 bound can be checked.
            match &out.pixels_f64 {
                Some(p) => acc.add_f64(p, &reference),
                None => acc.add(&out.pixels, &reference),
            }
            (baked_lights, baked_materials) = (out.baked_lights, out.baked_materials);
            bands += 1;
            y0 += g.height;
        }
        Ok(())
    })?;
    let stats = acc.finish();
    let pass = stats.passes(a.tolerance);
    if a.json {
        let v = serde_json::json!({
            "device": engine.device().info().name,
            "background_pixels": background,
            "bands": bands,
            "tolerance": a.tolerance,
            "pass": pass,
            "baked_lights": baked_lights,
            "baked_materials": baked_materials.is_some(),
            "integer_power": baked_materials == Some(true),
            "stats": stats,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!("device: {}", engine.device().info().name);
        println!("background pixels: {background}");
        if bands > 1 {
            println!("shaded and compared in {bands} bands of {band_rows} rows");
        }
        println!(
            "lights: {}",
            if baked_lights { "baked into the pipeline" } else { "read from uniform buffers" }
        );
        println!(
            "materials: {}",
            match baked_materials {
                Some(true) => "baked into the pipeline, x^alpha by repeated squaring",
                Some(false) => "baked into the pipeline",
                None => "read from the table per pixel",
            }
        );
        print_stats(&stats, a.tolerance);
        println!("{}", if pass { "PASS" } else { "FAIL" });
    }
    Ok(pass)
}

/// Reads a G-buffer file's bands, `band_rows` rows at a time from the top, on a thread of its own, one
/// band ahead of [`BandReader::take`]: reading the next band overlaps shading this one. So two bands are
/// in memory at once, the one taken and the one being read. The thread stops after the last band, after
/// a band that failed, or when the reader is dropped.
struct BandReader {
    bands: std::sync::mpsc::Receiver<(u32, vkphong::Result<vkphong::GBuffer>)>,
}

impl BandReader {
    fn start<'scope>(
        scope: &'scope std::thread::Scope<'scope, '_>,
        file: &'scope io::exr::GBufferFile,
        band_rows: u32,
    ) -> Self {
        // A rendezvous channel: the thread reads one band, then waits until it is taken.
        let (send, bands) = std::sync::mpsc::sync_channel(0);
        let height = file.height();
        scope.spawn(move || {
            let mut y0 = 0;
            while y0 < height {
                let rows = band_rows.max(1).min(height - y0);
                let band = file.read_rows(y0, rows);
                let failed = band.is_err();
                if send.send((y0, band)).is_err() || failed {
                    return;
                }
                y0 += rows;
            }
        });
        BandReader { bands }
    }

    /// The band that starts at row `y0` (bands are taken in order).
    fn take(&mut self, y0: u32) -> vkphong::Result<vkphong::GBuffer> {
        match self.bands.recv() {
            Ok((y, band)) if y == y0 => band,
            Ok((y, _)) => {
                Err(vkphong::Error::Usage(format!("band at row {y} read where row {y0} was asked for")))
            }
            Err(_) => Err(vkphong::Error::Usage(format!("the band reader stopped before row {y0}"))),
        }
    }
}

/// Rows per band for `--band-pixels`: whole rows, at least one, at most the image.
fn band_rows(band_pixels: u64, width: u32, height: u32) -> u32 {
    (band_pixels / width.max(1) as u64).clamp(1, height.max(1) as u64) as u32
}

fn main() -> ExitCode {
    std::panic::set_hook(Box::new(|info| {
        eprintln!("vkphong: internal error: {info}");
    }));
    console::clean_up_on_signals();
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => {
            // --help and --version print to stdout and succeed, unless stdout fails (console::out).
            use std::io::IsTerminal as _;
            let text = e.render();
            // (clap's text ends in a newline.)
            if std::io::stdout().is_terminal() {
                print!("{}", text.ansi());
            } else {
                print!("{text}");
            }
            return ExitCode::SUCCESS;
        }
        Err(e) if e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            eprintln!("vkphong: error: no command given (see `vkphong --help`)");
            return ExitCode::from(1);
        }
        Err(e) => {
            eprintln!("vkphong: error: {} (see `vkphong --help`)", usage_error_line(&e.render().to_string()));
            return ExitCode::from(1);
        }
    };
    let result = match &cli.command {
        Command::Devices => (|| {
            let devices = list_devices()?;
            if devices.is_empty() {
                return Err(vkphong::Error::NoDevice(String::new()).into());
            }
            for d in devices {
                println!(
                    "{}: {} [{}] Vulkan {} ({}), f16 {}, f64 {}, cull tail {}",
                    d.index,
                    d.name,
                    d.kind.name(),
                    d.api_version,
                    d.driver,
                    if d.supported.shader_float16 { "yes" } else { "no" },
                    if d.supported.shader_float64 { "yes" } else { "no" },
                    if d.supported.shared_float32_atomic_add { "yes" } else { "no" },
                );
            }
            Ok(true)
        })(),
        Command::Shade(a) => cmd_shade(a).map(|_| true),
        Command::Validate(a) => cmd_validate(a),
        Command::Bench(a) => perf::cmd_bench(a).map(|_| true),
        Command::Tradeoff(a) => perf::cmd_tradeoff(a).map(|_| true),
        Command::Render(a) => render::cmd_render(a).map(|_| true),
    };
    // Every device is gone by now, so this counts the messages of their destruction too (leaked
    // objects). With validation on (VKPHONG_VALIDATION=1, as in every test), any warning or error
    // fails the run, whatever the command.
    let messages = vkphong::gpu::validation_message_count();
    match result {
        Ok(_) if messages > 0 => {
            eprintln!("vkphong: error: {messages} Vulkan validation message(s) (see above)");
            ExitCode::from(1)
        }
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("vkphong: error: {}", error_line(&e));
            ExitCode::from(1)
        }
    }
}

/// The error and its causes on one line, leaving out a cause whose text the line already holds (an
/// I/O error's message names the OS error, which is also its source).
fn error_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.contains(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line.replace('\n', " ")
}

/// A clap usage error on one line: its text up to the usage section, without the `error:` prefix.
fn usage_error_line(rendered: &str) -> String {
    let text: Vec<&str> = rendered
        .lines()
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    text.join(" ").trim_start_matches("error:").trim().to_string()
}
