//! `vkphong render`: glTF (or the built-in default scene) -> G-buffer raster pass -> lighting -> PNG/EXR.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};

use vkphong::gpu::Device;
use vkphong::io;
use vkphong::render::{default_rig, default_scene, RenderOptions, RenderScene, Renderer, ShadingMode, View};

use crate::{device_options, DeviceArgs};

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq)]
pub(crate) enum ShadingArg {
    Phong,
    Flat,
    Gouraud,
}

#[derive(Args)]
pub(crate) struct RenderArgs {
    /// A .gltf or .glb scene; without it, the built-in default scene.
    pub(crate) input: Option<PathBuf>,
    /// Output: .png (sRGB, alpha = coverage) or .exr (linear RGBA f32).
    #[arg(short, long, default_value = "render.png")]
    pub(crate) output: PathBuf,
    /// Scene JSON laid over the glTF: material overrides by name, extra lights (`"lights_mode":
    /// "replace"` to drop the file's), ambient, specular model.
    #[arg(long)]
    pub(crate) scene: Option<PathBuf>,
    /// Output width in pixels [default: 1280, or from the height and the glTF camera's aspect ratio].
    #[arg(long)]
    pub(crate) width: Option<u32>,
    /// Output height in pixels [default: 720, or from the width and the glTF camera's aspect ratio].
    #[arg(long)]
    pub(crate) height: Option<u32>,
    /// Supersampling: render samples x samples pixels per output pixel, then box-filter down.
    #[arg(long, default_value_t = 2)]
    pub(crate) samples: u32,
    /// Shading mode: per-pixel (phong), one normal per face (flat) or per-vertex (gouraud).
    #[arg(long, value_enum, default_value = "phong")]
    pub(crate) shading: ShadingArg,
    /// Which glTF camera to use (default: the first; without cameras, an automatic framing).
    #[arg(long)]
    pub(crate) camera: Option<usize>,
    /// Scale of the glTF light intensities (default: automatic, the brightest light gives 1.0).
    #[arg(long)]
    pub(crate) exposure: Option<f64>,
    /// Also write the rendered G-buffer (supersampled size) as EXR, plus `<name>.scene.json`, so
    /// `vkphong shade` and `vkphong validate` reproduce the render.
    #[arg(long)]
    pub(crate) dump_gbuffer: Option<PathBuf>,
    /// Where the lighting kernel reads its lights from: auto (baked into the pipeline where that pays,
    /// see `shade --help`), baked or uniform.
    #[arg(long = "light-data", value_enum, default_value = "auto")]
    pub(crate) light_data: crate::LightDataArg,
    /// Where the lighting kernel reads the material table from: auto (baked into the pipeline for
    /// tables of at most 8 materials, see `shade --help`), baked or table.
    #[arg(long = "material-data", value_enum, default_value = "auto")]
    pub(crate) material_data: crate::MaterialDataArg,
    #[command(flatten)]
    pub(crate) device: DeviceArgs,
}

/// Stage messages on stderr once the work has taken longer than about a second.
struct Progress {
    start: Instant,
    pending: Vec<String>,
}

impl Progress {
    fn new() -> Self {
        Progress { start: Instant::now(), pending: Vec::new() }
    }

    fn stage(&mut self, msg: &str) {
        let t = self.start.elapsed().as_secs_f64();
        let line = format!("vkphong: [{t:5.1} s] {msg}");
        if t >= 1.0 {
            for p in self.pending.drain(..) {
                eprintln!("{p}");
            }
            eprintln!("{line}");
        } else {
            self.pending.push(line);
        }
    }
}

/// The output size: the options', with a missing side taken from the chosen glTF camera's aspect
/// ratio (width / height: a perspective camera's `aspectRatio`, an orthographic one's xmag / ymag), or
/// 1280 x 720. A camera whose aspect ratio differs from a size given in full keeps its vertical field
/// of view (the image is not stretched), with a note on stderr.
fn output_size(a: &RenderArgs, aspect: Option<f64>) -> Result<(u32, u32)> {
    let ratio = aspect.unwrap_or(1.0);
    let side = |v: f64, what: &str| -> Result<u32> {
        let r = v.round();
        // The device's limits are checked later, against the size as derived here.
        if !(1.0..=u32::MAX as f64).contains(&r) {
            bail!("{what}: {v:.1} pixels from the camera's aspect ratio {ratio}; give --width and --height");
        }
        Ok(r as u32)
    };
    let size = match (a.width, a.height, aspect) {
        (Some(w), Some(h), _) => (w, h),
        (Some(w), None, Some(r)) => (w, side(w as f64 / r, "--height")?),
        (None, Some(h), Some(r)) => (side(h as f64 * r, "--width")?, h),
        (None, None, Some(r)) => (1280, side(1280.0 / r, "--height")?),
        (w, h, None) => (w.unwrap_or(1280), h.unwrap_or(720)),
    };
    if let (Some(r), Some(_), Some(_), (w, h)) = (aspect, a.width, a.height, size) {
        let have = w as f64 / h.max(1) as f64;
        if (have / r - 1.0).abs() > 0.01 {
            eprintln!(
                "vkphong: note: the camera's aspect ratio is {r:.4}, the output's {have:.4} ({w}x{h}): the \
                 vertical field of view is kept, the horizontal one follows the output"
            );
        }
    }
    Ok(size)
}

fn load(a: &RenderArgs, progress: &mut Progress) -> Result<(RenderScene, Option<f64>)> {
    let Some(path) = &a.input else {
        progress.stage("built-in default scene");
        return Ok((default_scene(), None));
    };
    progress.stage(&format!("loading {}", path.display()));
    let opts = io::gltf::ImportOptions { exposure: a.exposure, ..Default::default() };
    let g = io::gltf::load(path, &opts)?;
    let (lo, hi) = g
        .mesh
        .bounds()
        .with_context(|| format!("{}: the scene has no triangles to render", path.display()))?;
    let size = (hi - lo).length();
    if size < 1e-17 {
        eprintln!(
            "vkphong: note: {}: the scene is {size:.1e} units across, within 100 times the 2^-63 (about \
             1e-19) at which points count as coincident (docs/numerics.md): point lights and the eye that \
             near a surface may light nothing there",
            path.display()
        );
    }
    if g.incomplete_triangles > 0 {
        eprintln!(
            "vkphong: note: {}: {} TRIANGLES primitive(s) have a vertex count that is not a multiple of 3; \
             their last one or two vertices are left out",
            path.display(),
            g.incomplete_triangles
        );
    }
    let triangles = g.mesh.triangle_count();
    let drawable = g.mesh.indices.chunks_exact(3).any(|t| {
        let [a, b, c] =
            [0, 1, 2].map(|k| glam::DVec3::from(g.mesh.vertices[t[k] as usize].position.map(f64::from)));
        (b - a).cross(c - a).length_squared() > 0.0
    });
    if !drawable {
        bail!(
            "{}: the scene has no triangles to render: all {triangles} have zero area in world space at f32 \
             precision (degenerate, or too small for their distance from the origin)",
            path.display()
        );
    }
    if a.exposure.is_some() && g.lights.is_empty() {
        bail!(
            "{}: --exposure: the file's scene has no lights to scale (it is lit by the default rig, which \
             is not scaled)",
            path.display()
        );
    }
    let mut aspect = None;
    let view = match (a.camera, g.cameras.is_empty()) {
        (Some(i), _) if i >= g.cameras.len() => {
            let defined = match g.file_cameras {
                n if n == g.cameras.len() => String::new(),
                n => format!("; the file defines {n}, but only nodes of the scene place them"),
            };
            bail!(
                "{}: --camera {i}: the scene has {} camera(s), counted as nodes place them{defined}",
                path.display(),
                g.cameras.len()
            )
        }
        (_, true) => View::framing(lo, hi),
        (i, false) => {
            let k = i.unwrap_or(0);
            let c = match g.camera(k) {
                Ok(c) => c,
                Err(e) => {
                    // --camera counts camera instances in node order; name the node too, since the
                    // error's field counts the file's `cameras` array.
                    let node = match &g.cameras[k] {
                        Err(bad) => format!(", node {}", bad.node),
                        Ok(_) => String::new(),
                    };
                    let chosen = if i.is_some() { "" } else { ", the default" };
                    let good: Vec<String> = (0..g.cameras.len())
                        .filter(|&j| j != k && g.cameras[j].is_ok())
                        .map(|j| format!("--camera {j}"))
                        .collect();
                    match good.is_empty() {
                        true => bail!("{e} (--camera {k}{node}{chosen}; no camera of the file can be used)"),
                        false => bail!("{e} (--camera {k}{node}{chosen}; {} can be used)", good.join(" or ")),
                    }
                }
            };
            match c.projection {
                io::gltf::Projection::Perspective { yfov, aspect: r, znear, zfar } => {
                    aspect = r;
                    // znear = 0 (which exporters write, against the spec) is fitted to the scene.
                    View {
                        view_to_world: c.view_to_world,
                        yfov: Some(yfov),
                        ymag: 1.0,
                        znear,
                        zfar: zfar.unwrap_or(f64::INFINITY),
                    }
                    .fit_depth(lo, hi)
                }
                io::gltf::Projection::Orthographic { xmag, ymag, znear, zfar } => {
                    aspect = Some((xmag / ymag).abs());
                    // glTF says ymag should not be negative; as the aspect ratio, its size counts.
                    View { view_to_world: c.view_to_world, yfov: None, ymag: ymag.abs(), znear, zfar }
                        .fit_depth(lo, hi)
                }
            }
        }
    };
    let mut lights = g.lights;
    if lights.is_empty() {
        lights = default_rig();
    }
    Ok((
        RenderScene {
            mesh: g.mesh,
            scene: vkphong::Scene {
                eye: view.eye(), // Renderer::scene_for_view sets the eye it shades with
                ambient: glam::DVec3::ZERO,
                specular: vkphong::SpecularModel::Phong,
                materials: g.materials,
                lights,
                view_to_world: Some(view.view_to_world),
            },
            view,
            cull_back_faces: g.double_sided.iter().map(|d| !d).collect(),
        },
        aspect,
    ))
}

fn gbuffer_scene_path(g: &Path) -> PathBuf {
    // As an OsString: a file name that is not UTF-8 keeps its bytes.
    let mut name = g.file_stem().map(|s| s.to_os_string()).unwrap_or_else(|| "gbuffer".into());
    name.push(".scene.json");
    g.with_file_name(name)
}

/// Refuses outputs that would replace an input or each other, before any work is done.
fn check_paths(a: &RenderArgs) -> Result<()> {
    let mut inputs: Vec<(&str, &Path)> = Vec::new();
    let external = a.input.as_deref().map(vkphong::io::gltf::external_files).unwrap_or_default();
    let labels: Vec<String> =
        external.iter().map(|e| format!("{}, which the glTF input refers to", e.display())).collect();
    if let Some(i) = &a.input {
        inputs.push(("the glTF input", i));
    }
    for (e, label) in external.iter().zip(&labels) {
        inputs.push((label, e));
    }
    if let Some(sp) = &a.scene {
        inputs.push(("the --scene input", sp));
    }
    io::check_output_is_not_an_input(&a.output, &inputs)?;
    if let Some(gp) = &a.dump_gbuffer {
        if a.shading == ShadingArg::Gouraud {
            bail!("--dump-gbuffer: Gouraud shading has no per-pixel G-buffer; use --shading phong or flat");
        }
        if !gp.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("exr")) {
            bail!(
                "{}: --dump-gbuffer: the G-buffer is written as OpenEXR; give a path ending in .exr",
                gp.display()
            );
        }
        let sp = gbuffer_scene_path(gp);
        let mut taken = inputs.clone();
        taken.push(("the -o output", &a.output));
        io::check_output_is_not_an_input(gp, &taken)?;
        taken.push(("the --dump-gbuffer output", gp));
        io::check_output_is_not_an_input(&sp, &taken)?;
    }
    Ok(())
}

pub(crate) fn cmd_render(a: &RenderArgs) -> Result<()> {
    let format = crate::out_format(&a.output)?;
    if a.samples == 0 || a.samples > 8 {
        bail!("--samples: must be 1 to 8, got {}", a.samples);
    }
    if a.width == Some(0) || a.height == Some(0) {
        bail!("--width and --height: must be at least 1");
    }
    check_paths(a)?;
    if a.input.is_none() {
        // The built-in scene has its own camera and lights.
        if a.camera.is_some() {
            bail!("--camera: the built-in scene has no cameras to choose from; give a glTF file");
        }
        if a.exposure.is_some() {
            bail!("--exposure: scales a glTF file's lights; the built-in scene's are not scaled");
        }
    }
    if let Some(e) = a.exposure {
        if !(e.is_finite() && e >= 0.0) {
            bail!("--exposure: must be a finite number >= 0, got {e}");
        }
    }
    let mut progress = Progress::new();
    let (mut rs, aspect) = load(a, &mut progress)?;
    let (width, height) = output_size(a, aspect)?;
    // The size limits that need no device (16384 per side is the CLI's documented limit; the device's
    // own maxImageDimension2D is checked again below), before Vulkan starts.
    RenderOptions { width, height, samples: a.samples, ..Default::default() }
        .target_extent(16384)
        .with_context(|| format!("--width {width} --height {height} --samples {}", a.samples))?;
    if let Some(sp) = &a.scene {
        let file = sp.display().to_string();
        let bytes = io::read_limited(sp, vkphong::model::MAX_SCENE_BYTES as u64)?;
        let text =
            String::from_utf8(bytes).map_err(|_| vkphong::Error::input(&file, "file", "not UTF-8 text"))?;
        let overlay = vkphong::model::parse_overlay(&text, &file)?;
        if a.exposure.is_some() && overlay.replace_lights && a.input.is_some() {
            bail!(
                "--exposure: {file} replaces the glTF file's lights (\"lights_mode\": \"replace\"), so there \
                 are none left to scale"
            );
        }
        overlay.apply(&mut rs.scene, &file)?;
        // A new eye keeps the view direction; a new camera sets the frame. Either way the projection
        // (field of view or orthographic size) stays, and the depth planes are fitted again.
        let moved = match (overlay.eye, overlay.camera) {
            (Some(eye), _) => {
                // The same orientation (view direction and roll) at the new position.
                let mut view_to_world = rs.view.view_to_world;
                view_to_world.w_axis = eye.extend(1.0);
                Some(view_to_world)
            }
            (None, Some(camera)) => Some(camera),
            (None, None) => None,
        };
        if let (Some(view_to_world), Some((lo, hi))) = (moved, rs.mesh.bounds()) {
            // The camera's planes were chosen for where it stood: both are fitted to the scene from the
            // new position (a far plane that cut the scene there would cut something else here).
            rs.view = View { view_to_world, ..rs.view }.refit_depth(lo, hi);
        }
    }
    // Checked here so that an error names the file (lights scaled by --exposure beyond f32, say).
    let label = match (&a.input, &a.scene) {
        (Some(i), Some(sp)) => format!("{} with {}", i.display(), sp.display()),
        (Some(i), None) => i.display().to_string(),
        (None, Some(sp)) => format!("the built-in scene with {}", sp.display()),
        (None, None) => "the built-in scene".to_string(),
    };
    rs.scene.validate(&label)?;
    crate::check_baked_materials(a.material_data, &rs.scene, vkphong::Precision::F32, &label)?;
    progress.stage(&format!(
        "{} triangles, {} lights; starting Vulkan",
        rs.mesh.triangle_count(),
        rs.scene.lights.len()
    ));
    let device = Device::new(&device_options(&a.device))?;
    let mut renderer = Renderer::new(&device)?;
    let opts = RenderOptions {
        width,
        height,
        samples: a.samples,
        shading: match a.shading {
            ShadingArg::Phong => ShadingMode::Phong,
            ShadingArg::Flat => ShadingMode::Flat,
            ShadingArg::Gouraud => ShadingMode::Gouraud,
        },
        keep_gbuffer: a.dump_gbuffer.is_some(),
        light_data: a.light_data.into(),
        material_data: a.material_data.into(),
        ..Default::default()
    };
    progress.stage(&format!(
        "rendering {}x{} x{} samples on {}",
        width,
        height,
        a.samples,
        device.info().name
    ));
    // The size limits, checked before the render so that the error names the options.
    opts.target_extent(device.info().limits.max_image_dimension).with_context(|| {
        let derived = match (a.width, a.height) {
            (Some(_), Some(_)) => "",
            _ => " (a side derived from the camera's aspect ratio or the default)",
        };
        format!("--width {width} --height {height}{derived} --samples {}", a.samples)
    })?;
    let out = renderer.render(&rs, &opts)?;
    if out.pixels.iter().all(|p| p[3] == 0.0) {
        eprintln!("vkphong: note: the render covers no pixel: the camera sees none of the scene's triangles");
    }
    let t = out.timings;
    progress.stage("writing");
    let image = match format {
        crate::OutFormat::Png => io::png::encode(
            out.width,
            out.height,
            &io::png::to_rgba8(&out.pixels, io::png::Encoding::default()),
        )?,
        crate::OutFormat::Exr => io::exr::encode_rgba(out.width, out.height, &out.pixels)?,
    };
    // The image, and with --dump-gbuffer the G-buffer and its scene, are written together: all of
    // them or none.
    match (&a.dump_gbuffer, &out.gbuffer) {
        (Some(gp), Some(g)) => {
            let sp = gbuffer_scene_path(gp);
            let gbuffer = io::exr::encode_gbuffer(g)?;
            let json = serde_json::to_string_pretty(&vkphong::model::scene_to_json(&out.scene))?;
            io::write_all_atomic(&[(&a.output, &image), (gp, &gbuffer), (&sp, json.as_bytes())])?;
            println!("G-buffer {}x{} -> {} (scene: {})", g.width, g.height, gp.display(), sp.display());
        }
        _ => io::write_atomic(&a.output, &image)?,
    }
    println!(
        "rendered {} triangles at {}x{} (x{} samples) on {}: setup {:.0} ms, G-buffer {:.1} ms, lighting {:.1} ms, \
         readback {:.1} ms, total {:.0} ms -> {}",
        out.triangles,
        out.width,
        out.height,
        a.samples,
        device.info().name,
        t.setup_ms,
        t.gbuffer_ms,
        t.shading_ms,
        t.readback_ms,
        t.total_ms,
        a.output.display()
    );
    Ok(())
}
