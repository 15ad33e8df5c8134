//! The self-contained path: vkphong owns the device, uploads a host G-buffer, shades it and reads the
//! image back. A thin layer over [`LightingPass`]: it adds buffers, submission and timing.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use ash::vk;
use glam::DMat4;

use crate::error::{Error, Result};
use crate::gbuffer::GBuffer;
use crate::gpu::{memory_barrier, Buffer, Commands, Device, DeviceOptions, Location, TexelView, Timestamps};
use crate::model::Scene;
use crate::shade::layout::{self, BufferEncoding};
use crate::shade::{
    BufferRange, FrameInputs, GBufferInput, InputKind, LightData, LightingPass, LightingPassDesc,
    MaterialData, OutputKind, OutputTarget, Precision, SpecularAccuracy,
};

/// Options of one [`Engine::shade`] call.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShadeOptions {
    /// Arithmetic precision.
    pub precision: Precision,
    /// Specular evaluation.
    pub accuracy: SpecularAccuracy,
    /// G-buffer encoding on the device.
    pub encoding: BufferEncoding,
    /// Specialise to the scene (false runs the general kernel).
    pub specialize: bool,
    /// The world-to-clip transform the G-buffer was rendered with: [`BufferEncoding::DepthOct`] stores
    /// depth under it and reconstructs positions with its inverse, so it is required for that encoding
    /// (pixel (x, y) must show the point that projects to NDC ((x + 0.5) / w * 2 - 1, (y + 0.5) / h * 2 - 1)).
    pub view_proj: Option<DMat4>,
    /// Most pixels shaded per band (upload, dispatch, readback); `None` picks one from the device's
    /// limits and a 256 MiB memory budget.
    pub max_band_pixels: Option<u64>,
    /// Error-bounded light culling bound E; 0 (the default) evaluates every light at every pixel.
    pub cull_epsilon: f64,
    /// Run the culling kernel even when [`cull_coverage`] says it would keep so many lights that it is
    /// slower than the unculled kernel.
    pub cull_always: bool,
    /// With culling: estimate the culled lights' summed contribution per tile instead of dropping it
    /// (see [`LightingPassDesc::cull_tail`]).
    pub cull_tail: bool,
    /// Kahan-compensated light sums (see [`LightingPassDesc::compensated`]).
    pub compensated: bool,
    /// Fixed per-dispatch light counts (see [`LightingPassDesc::light_budget`]).
    pub light_budget: Option<crate::shade::LightBudget>,
    /// Where the kernel reads its lights from (see [`LightingPassDesc::bake_lights`]). The default
    /// reads uniform buffers; the CLI uses [`LightData::Auto`].
    pub light_data: LightData,
    /// Where the kernel reads the material table from (see [`LightingPassDesc::bake_materials`]). The
    /// default reads the table per pixel; the CLI uses [`MaterialData::Auto`].
    pub material_data: MaterialData,
}

impl Default for ShadeOptions {
    fn default() -> Self {
        ShadeOptions {
            precision: Precision::F32,
            accuracy: SpecularAccuracy::Accurate,
            encoding: BufferEncoding::F32,
            specialize: true,
            view_proj: None,
            max_band_pixels: None,
            cull_epsilon: 0.0,
            cull_always: false,
            cull_tail: false,
            compensated: false,
            light_budget: None,
            light_data: LightData::Uniform,
            material_data: MaterialData::Table,
        }
    }
}

/// Times of one shade call, in milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Timings {
    /// Host time encoding and writing the G-buffer into device memory (plus staging copies).
    pub upload_ms: f64,
    /// GPU time of the lighting dispatches (timestamp queries), summed over bands.
    pub kernel_ms: f64,
    /// Host time reading the result back (plus the device-to-host copy).
    pub readback_ms: f64,
    /// Wall time of the whole call.
    pub total_ms: f64,
    /// Host time spent compiling pipelines (0 once cached).
    pub compile_ms: f64,
}

/// The result of [`Engine::shade`].
#[derive(Clone, Debug)]
pub struct Shaded {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Row-major linear RGB + coverage.
    pub pixels: Vec<[f32; 4]>,
    /// The same in f64, for the f64 precision variant (which computes and stores in f64).
    pub pixels_f64: Option<Vec<[f64; 4]>>,
    /// Timing breakdown.
    pub timings: Timings,
    /// Background pixels (coverage 0).
    pub background: usize,
    /// Bands the G-buffer was split into.
    pub bands: usize,
    /// Light chunks per band.
    pub chunks: usize,
    /// Dispatches in total.
    pub dispatches: usize,
    /// With culling requested: the estimated share of (pixel, point light) pairs the cull radii keep,
    /// and whether culling ran. The culling kernel has a fixed cost and reads its lights in a loop,
    /// so it is skipped where [`cull_pays`] expects it to be slower: a few lights, or a large share kept.
    pub culling: Option<(f64, bool)>,
    /// Whether the lights were baked into the pipeline ([`ShadeOptions::light_data`]).
    pub baked_lights: bool,
    /// Whether the material table was baked into the pipeline ([`ShadeOptions::material_data`]), and
    /// whether x^alpha was then computed by repeated squaring
    /// ([`crate::shade::integer_exponents`]).
    pub baked_materials: Option<bool>,
}

/// The culling kernel's fixed cost (tile bounds, light tests, barriers) in unrolled-light units: on
/// lavapipe it costs about as much as 8 to 10 unculled point lights (`vkphong bench --sweep lights`:
/// 60 ms against 23 ms for one light at 1080p, 5 ms per further light).
pub const CULL_FLOOR_LIGHTS: f64 = 12.0;
/// What a light the culling kernel keeps costs against an unrolled one (it is read in a loop).
pub const CULL_LOOP_COST: f64 = 3.0;

/// Whether culling `points` point lights of which it keeps the share `coverage` (see [`cull_coverage`])
/// is expected to be faster than evaluating them all: the culled kernel's cost, its floor plus the kept
/// lights at [`CULL_LOOP_COST`], is set against `points` unrolled lights.
pub fn cull_pays(points: usize, coverage: f64) -> bool {
    pays_past(CULL_FLOOR_LIGHTS, points, coverage)
}

/// Whether a culling kernel of fixed cost `floor` (unrolled-light units) plus the kept lights at
/// [`CULL_LOOP_COST`] is cheaper than evaluating all `points` lights unrolled.
fn pays_past(floor: f64, points: usize, coverage: f64) -> bool {
    let n = points as f64;
    floor + CULL_LOOP_COST * coverage * n < n
}

/// The fixed cost of the culling kernel with the tail estimate ([`ShadeOptions::cull_tail`]), in
/// unrolled-light units: the supertile prepass that bins every far light, the tiles' own binning and 64
/// aggregates per pixel. On lavapipe at 1080p it took about 760 ms with 1024 spread lights, where one
/// unrolled light costs about 5.4 ms.
pub const CULL_TAIL_FLOOR_LIGHTS: f64 = 130.0;

/// [`cull_pays`] for the culling kernel with the tail estimate.
pub fn cull_tail_pays(points: usize, coverage: f64) -> bool {
    pays_past(CULL_TAIL_FLOOR_LIGHTS, points, coverage)
}

/// Estimates the share of (pixel, point light) pairs within the lights' cull radii for `epsilon`, on
/// every k-th pixel, at most 1024 pixels (the covered ones among them count).
pub fn cull_coverage(g: &GBuffer, scene: &Scene, epsilon: f64) -> f64 {
    let r = scene.resolved();
    let radii: Vec<(glam::DVec3, f64)> = r
        .lights
        .iter()
        .filter_map(|l| match l {
            crate::model::Light::Point(p) => {
                let coef = crate::shade::max_contribution(&r, p.diffuse, p.specular);
                Some((p.position, crate::shade::cull_radius(p.attenuation, coef, epsilon)))
            }
            _ => None,
        })
        .collect();
    if radii.is_empty() {
        return 0.0;
    }
    // Only the pixels every channel holds (a G-buffer of inconsistent channels is refused by
    // `Engine::shade`; here it is sampled as far as it goes).
    let n = g.len().min(g.position.len()).min(g.normal.len());
    let step = n.div_ceil(1024).max(1);
    let (mut kept, mut total) = (0u64, 0u64);
    for i in (0..n).step_by(step) {
        if crate::gbuffer::is_background(g.position[i], g.normal[i]) {
            continue;
        }
        let p = glam::DVec3::from_array(g.position[i].map(|v| v as f64));
        kept += radii.iter().filter(|(c, rad)| (*c - p).length() <= *rad).count() as u64;
        total += radii.len() as u64;
    }
    if total == 0 {
        0.0
    } else {
        kept as f64 / total as f64
    }
}

/// Device buffers for one band, reused while the band size allows.
struct BandBuffers {
    pos_view: TexelView,
    nrm_view: Option<TexelView>,
    position: Buffer,
    normal: Buffer,
    output: Buffer,
    staging: Option<Buffer>,
    readback: Option<Buffer>,
    pixels: u64,
    out_stride: u64,
}

/// The self-contained engine: owns a device, a queue and lighting passes.
pub struct Engine {
    buffers: Option<(BufferEncoding, BandBuffers)>,
    passes: HashMap<LightingPassDesc, LightingPass>,
    timestamps: Option<Timestamps>,
    commands: Commands,
    device: Arc<Device>,
}

/// A band of the image: rows `y0..y0 + rows`, columns `x0..x0 + cols`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Band {
    pub x0: u32,
    pub y0: u32,
    pub cols: u32,
    pub rows: u32,
}

/// Splits a `width` x `height` image into bands of at most `max_pixels` (whole rows where possible).
pub(crate) fn plan_bands(width: u32, height: u32, max_pixels: u64) -> Vec<Band> {
    let max_pixels = max_pixels.max(1);
    let mut out = Vec::new();
    if width as u64 <= max_pixels {
        let rows = (max_pixels / width as u64).max(1) as u32;
        let mut y = 0;
        while y < height {
            let r = rows.min(height - y);
            out.push(Band { x0: 0, y0: y, cols: width, rows: r });
            y += r;
        }
    } else {
        let cols = max_pixels as u32;
        for y in 0..height {
            let mut x = 0;
            while x < width {
                let c = cols.min(width - x);
                out.push(Band { x0: x, y0: y, cols: c, rows: 1 });
                x += c;
            }
        }
    }
    out
}

impl Engine {
    /// Creates a device with `options` and an engine on it.
    pub fn new(options: &DeviceOptions) -> Result<Self> {
        Self::with_device(Device::new(options)?)
    }

    /// An engine on an existing vkphong-created device (it needs the device's own queue).
    pub fn with_device(device: Arc<Device>) -> Result<Self> {
        if !device.owns_queue() {
            return Err(Error::Usage(
                "Engine needs a device created by vkphong; embed with LightingPass on a host device".into(),
            ));
        }
        Ok(Engine {
            buffers: None,
            passes: HashMap::new(),
            timestamps: Timestamps::new(&device, 2)?,
            commands: Commands::new(&device, "vkphong engine")?,
            device,
        })
    }

    /// The device.
    pub fn device(&self) -> &Arc<Device> {
        &self.device
    }

    fn pass(&mut self, desc: LightingPassDesc) -> Result<&mut LightingPass> {
        if !self.passes.contains_key(&desc) {
            let pass = LightingPass::new(&self.device, desc)?;
            self.passes.insert(desc, pass);
        }
        self.passes.get_mut(&desc).ok_or_else(|| Error::Usage("lighting pass cache".into()))
    }

    /// The pass description `shade` uses for `opts` and `scene` (the scene decides
    /// [`LightData::Auto`]).
    pub fn desc_for(opts: &ShadeOptions, scene: &Scene) -> LightingPassDesc {
        let culled = opts.cull_epsilon > 0.0;
        let shared = !opts.specialize || opts.light_budget.is_some();
        LightingPassDesc {
            precision: opts.precision,
            accuracy: opts.accuracy,
            input: InputKind::Buffers(opts.encoding),
            output: OutputKind::Buffer,
            frames_in_flight: 1,
            specialize: opts.specialize,
            cull: culled.then_some(crate::shade::Epsilon(opts.cull_epsilon)),
            cull_tail: opts.cull_tail && opts.cull_epsilon > 0.0,
            compensated: opts.compensated,
            light_budget: opts.light_budget,
            pipeline_cache_on_disk: true,
            bake_lights: opts.light_data.bakes(scene, opts.precision, culled, shared),
            // The general kernel (comparisons) reads the table unless baking is asked for by name.
            bake_materials: (opts.specialize || opts.material_data == MaterialData::Baked)
                && opts.material_data.bakes(scene.materials.len(), opts.precision).unwrap_or(false),
        }
    }

    /// Destroys the pipelines of baked light sets and material tables kept by this engine's passes
    /// ([`LightingPass::release_baked_pipelines`]); `shade` waits for its work, so this is always safe.
    pub fn release_baked_pipelines(&mut self) {
        for p in self.passes.values_mut() {
            p.release_baked_pipelines();
        }
    }

    /// Compiles every pipeline `scene` needs under `opts` (so later timings exclude compilation).
    pub fn prepare(&mut self, scene: &Scene, opts: &ShadeOptions) -> Result<usize> {
        opts.material_data.bakes(scene.materials.len(), opts.precision)?;
        self.pass(Self::desc_for(opts, scene))?.prepare(scene)
    }

    fn band_budget(&self, opts: &ShadeOptions) -> u64 {
        let limits = &self.device.info().limits;
        let out_stride = if opts.precision == Precision::F64 { 32 } else { 16 };
        // A band is one storage-buffer binding for the output and one texel-buffer view per input.
        let per_binding = (limits.max_storage_range / out_stride).min(limits.max_texel_elements).max(1);
        let per_memory = (256u64 << 20) / (opts.encoding.bytes_per_pixel() + out_stride);
        opts.max_band_pixels.unwrap_or(u64::MAX).min(per_binding).min(per_memory).max(1)
    }

    fn ensure_buffers(&mut self, encoding: BufferEncoding, pixels: u64, out_stride: u64) -> Result<()> {
        if let Some((e, b)) = &self.buffers {
            if *e == encoding && b.pixels >= pixels && b.out_stride == out_stride {
                return Ok(());
            }
        }
        self.buffers = None;
        let unified = self.device.info().limits.unified_memory;
        let storage = vk::BufferUsageFlags::STORAGE_BUFFER;
        let texel = vk::BufferUsageFlags::UNIFORM_TEXEL_BUFFER;
        let (sp, sn) = encoding.strides();
        let (dev_loc, in_usage, out_usage) = if unified {
            (Location::Upload, texel, storage)
        } else {
            (
                Location::Device,
                texel | vk::BufferUsageFlags::TRANSFER_DST,
                storage | vk::BufferUsageFlags::TRANSFER_SRC,
            )
        };
        let d = &self.device;
        let position = Buffer::new(d, "vkphong gbuffer positions", pixels * sp, in_usage, dev_loc)?;
        let normal = Buffer::new(d, "vkphong gbuffer normals", (pixels * sn).max(16), in_usage, dev_loc)?;
        let out_bytes = pixels * out_stride;
        let output = Buffer::new(
            d,
            "vkphong output",
            out_bytes,
            out_usage,
            if unified { Location::Readback } else { Location::Device },
        )?;
        let (staging, readback) = if unified {
            (None, None)
        } else {
            (
                Some(Buffer::new(
                    d,
                    "vkphong staging",
                    pixels * (sp + sn),
                    vk::BufferUsageFlags::TRANSFER_SRC,
                    Location::Upload,
                )?),
                Some(Buffer::new(
                    d,
                    "vkphong readback",
                    out_bytes,
                    vk::BufferUsageFlags::TRANSFER_DST,
                    Location::Readback,
                )?),
            )
        };
        let (pf, nf) = encoding.formats();
        let pos_view =
            TexelView::new(d, "vkphong gbuffer position texels", position.raw(), pf, 0, pixels * sp)?;
        let nrm_view = match nf {
            Some(f) => {
                Some(TexelView::new(d, "vkphong gbuffer normal texels", normal.raw(), f, 0, pixels * sn)?)
            }
            None => None,
        };
        self.buffers = Some((
            encoding,
            BandBuffers {
                pos_view,
                nrm_view,
                position,
                normal,
                output,
                staging,
                readback,
                pixels,
                out_stride,
            },
        ));
        Ok(())
    }

    /// Shades `g` under `scene` and returns the image. Large G-buffers are shaded in bands; any light
    /// count up to [`crate::model::MAX_LIGHTS`] is shaded in chunks.
    pub fn shade(&mut self, g: &GBuffer, scene: &Scene, opts: &ShadeOptions) -> Result<Shaded> {
        // Before anything is written into buffers that earlier, possibly still pending, work uses.
        self.device.check_usable()?;
        let t_total = Instant::now();
        g.check_layout("<gbuffer>")?;
        scene.validate("<scene>")?;
        g.check_materials(scene, "<gbuffer>")?;
        if opts.light_data == LightData::Baked && opts.cull_epsilon > 0.0 {
            return Err(Error::Usage(
                "baked lights and light culling do not combine: culling reads its lights from a storage buffer"
                    .into(),
            ));
        }
        opts.material_data.bakes(scene.materials.len(), opts.precision)?;
        // Decided before culling is (maybe) turned off below, so prepare and shade agree.
        let bake_lights = Self::desc_for(opts, scene).bake_lights;
        let mut opts = *opts;
        let mut culling = None;
        if opts.cull_epsilon > 0.0 && opts.precision != Precision::F32 {
            return Err(Error::Usage(format!(
                "light culling is implemented for f32 precision only, not {}",
                opts.precision.name()
            )));
        }
        if opts.cull_epsilon > 0.0 {
            let coverage = cull_coverage(g, scene, opts.cull_epsilon);
            let points = scene.lights.iter().filter(|l| matches!(l, crate::model::Light::Point(_))).count();
            let pays =
                if opts.cull_tail { cull_tail_pays(points, coverage) } else { cull_pays(points, coverage) };
            let used = opts.cull_always || pays;
            if !used {
                opts.cull_epsilon = 0.0;
            }
            culling = Some((coverage, used));
        }
        let opts = &opts;
        let desc = LightingPassDesc { bake_lights, ..Self::desc_for(opts, scene) };
        let t_compile = Instant::now();
        let compiled = self.pass(desc)?.prepare(scene)?;
        let compile_ms = if compiled > 0 { t_compile.elapsed().as_secs_f64() * 1e3 } else { 0.0 };

        let view_proj = match (opts.encoding, opts.view_proj) {
            (BufferEncoding::DepthOct, Some(m)) => Some(m),
            (BufferEncoding::DepthOct, None) => {
                return Err(Error::Usage(
                    "the depth-oct encoding needs the view-projection the G-buffer was rendered with".into(),
                ))
            }
            _ => None,
        };
        let inv_view_proj = view_proj.map(|m| m.inverse());
        let bands = plan_bands(g.width, g.height, self.band_budget(opts));
        let max_band = bands.iter().map(|b| b.cols as u64 * b.rows as u64).max().unwrap_or(1);
        let out_stride: u64 = if opts.precision == Precision::F64 { 32 } else { 16 };
        self.ensure_buffers(opts.encoding, max_band, out_stride)?;

        let mut pixels = vec![[0.0f32; 4]; g.len()];
        let mut pixels_f64 = (opts.precision == Precision::F64).then(|| vec![[0.0f64; 4]; g.len()]);
        let mut timings = Timings { compile_ms, ..Default::default() };
        let (mut chunks, mut dispatches) = (0, 0);
        let (sp, sn) = opts.encoding.strides();
        for band in &bands {
            let n = band.cols as u64 * band.rows as u64;
            // Upload.
            let t_up = Instant::now();
            let sub = if band.cols == g.width { None } else { Some(sub_gbuffer(g, band)) };
            let (src, first) = match &sub {
                Some(s) => (s, 0),
                None => (g, band.y0 as usize * g.width as usize),
            };
            let Some((_, bufs)) = self.buffers.as_mut() else {
                return Err(Error::Usage("band buffers missing".into()));
            };
            let (pb, nb) = ((n * sp) as usize, (n * sn) as usize);
            match bufs.staging.as_mut() {
                None => {
                    let pos = bufs
                        .position
                        .mapped_mut()
                        .ok_or_else(|| Error::Usage("position buffer not mapped".into()))?;
                    let pos = &mut pos[..pb];
                    let mut empty: [u8; 0] = [];
                    let nrm: &mut [u8] = if sn > 0 {
                        let m = bufs
                            .normal
                            .mapped_mut()
                            .ok_or_else(|| Error::Usage("normal buffer not mapped".into()))?;
                        &mut m[..nb]
                    } else {
                        &mut empty
                    };
                    layout::encode_into(src, first, n as usize, opts.encoding, view_proj, pos, nrm);
                }
                Some(st) => {
                    let m =
                        st.mapped_mut().ok_or_else(|| Error::Usage("staging buffer not mapped".into()))?;
                    let (pos, rest) = m.split_at_mut(pb);
                    layout::encode_into(
                        src,
                        first,
                        n as usize,
                        opts.encoding,
                        view_proj,
                        pos,
                        &mut rest[..nb],
                    );
                }
            }
            timings.upload_ms += t_up.elapsed().as_secs_f64() * 1e3;

            let cmd = self.commands.begin()?;
            let raw = self.device.raw();
            let pos_view = bufs.pos_view.raw();
            let nrm_view = bufs.nrm_view.as_ref().map(|v| v.raw());
            let out_range = BufferRange { buffer: bufs.output.raw(), offset: 0, range: n * out_stride };
            let mut wait = None;
            if let Some(st) = &bufs.staging {
                let c0 = [vk::BufferCopy { src_offset: 0, dst_offset: 0, size: n * sp }];
                // SAFETY: `cmd` is recording; both buffers are large enough for the band.
                unsafe { raw.cmd_copy_buffer(cmd, st.raw(), bufs.position.raw(), &c0) };
                if sn > 0 {
                    let c1 = [vk::BufferCopy { src_offset: n * sp, dst_offset: 0, size: n * sn }];
                    // SAFETY: `cmd` is recording; the staging buffer holds the normals after the positions
                    // and the normal buffer is large enough for the band.
                    unsafe { raw.cmd_copy_buffer(cmd, st.raw(), bufs.normal.raw(), &c1) };
                }
                wait = Some((vk::PipelineStageFlags::TRANSFER, vk::AccessFlags::TRANSFER_WRITE));
            }
            if let Some(ts) = &self.timestamps {
                ts.reset(cmd);
                ts.write(cmd, 0);
            }
            let inputs = FrameInputs {
                frame: 0,
                view: 0,
                scene,
                gbuffer: GBufferInput::Buffers { position: pos_view, normal: nrm_view },
                output: OutputTarget::Buffer(out_range),
                extent: [band.cols, band.rows],
                origin: [band.x0, band.y0],
                base_index: 0,
                row_stride: band.cols,
                full_extent: [g.width, g.height],
                inv_view_proj,
                wait,
            };
            let pass =
                self.passes.get_mut(&desc).ok_or_else(|| Error::Usage("lighting pass missing".into()))?;
            // SAFETY: `cmd` is recording on the engine's device and queue family; the views and the
            // output range are the engine's band buffers, which live with the engine, and this
            // function submits and waits before it returns (so the frame slot is free again too).
            let info = unsafe { pass.record(cmd, &inputs) }?;
            chunks = info.chunks;
            dispatches += info.dispatches;
            if let Some(ts) = &self.timestamps {
                ts.write(cmd, 1);
            }
            let shader_write = (vk::PipelineStageFlags::COMPUTE_SHADER, vk::AccessFlags::SHADER_WRITE);
            let host_read = (vk::PipelineStageFlags::HOST, vk::AccessFlags::HOST_READ);
            if let Some(rb) = &bufs.readback {
                let transfer_read = (vk::PipelineStageFlags::TRANSFER, vk::AccessFlags::TRANSFER_READ);
                memory_barrier(raw, cmd, shader_write, transfer_read);
                let c = [vk::BufferCopy { src_offset: 0, dst_offset: 0, size: n * out_stride }];
                // SAFETY: both buffers hold the band's output.
                unsafe { raw.cmd_copy_buffer(cmd, bufs.output.raw(), rb.raw(), &c) };
                let transfer_write = (vk::PipelineStageFlags::TRANSFER, vk::AccessFlags::TRANSFER_WRITE);
                memory_barrier(raw, cmd, transfer_write, host_read);
            } else {
                memory_barrier(raw, cmd, shader_write, host_read);
            }
            self.commands.submit_and_wait("the lighting pass")?;
            if let Some(ts) = &self.timestamps {
                let t = ts.read_ns(2)?;
                timings.kernel_ms += (t[1] - t[0]) * 1e-6;
            }

            // Readback.
            let t_rb = Instant::now();
            let Some((_, bufs)) = self.buffers.as_ref() else {
                return Err(Error::Usage("band buffers missing".into()));
            };
            let src = bufs.readback.as_ref().unwrap_or(&bufs.output);
            let bytes =
                src.mapped().ok_or_else(|| Error::Usage("the output buffer is not host visible".into()))?;
            let bytes = &bytes[..(n * out_stride) as usize];
            for r in 0..band.rows {
                let dst = (band.y0 + r) as usize * g.width as usize + band.x0 as usize;
                let s = (r * band.cols) as usize;
                let cols = band.cols as usize;
                match pixels_f64.as_mut() {
                    Some(p64) => {
                        let texels: &[[f64; 4]] = bytemuck::cast_slice(bytes);
                        p64[dst..dst + cols].copy_from_slice(&texels[s..s + cols]);
                        for (o, t) in pixels[dst..dst + cols].iter_mut().zip(&texels[s..s + cols]) {
                            *o = t.map(|v| v as f32);
                        }
                    }
                    None => {
                        let texels: &[[f32; 4]] = bytemuck::cast_slice(bytes);
                        pixels[dst..dst + cols].copy_from_slice(&texels[s..s + cols]);
                    }
                }
            }
            timings.readback_ms += t_rb.elapsed().as_secs_f64() * 1e3;
        }
        timings.total_ms = t_total.elapsed().as_secs_f64() * 1e3 - compile_ms;
        let background = pixels.iter().filter(|p| p[3] == 0.0).count();
        Ok(Shaded {
            width: g.width,
            height: g.height,
            pixels,
            pixels_f64,
            timings,
            background,
            bands: bands.len(),
            chunks,
            dispatches,
            culling,
            baked_lights: desc.bake_lights,
            baked_materials: desc
                .bake_materials
                .then(|| crate::shade::BakedMaterials::squares(scene, desc.accuracy))
                .flatten(),
        })
    }
}

fn sub_gbuffer(g: &GBuffer, b: &Band) -> GBuffer {
    let start = b.y0 as usize * g.width as usize + b.x0 as usize;
    let end = start + b.cols as usize;
    GBuffer {
        width: b.cols,
        height: 1,
        position: g.position[start..end].to_vec(),
        normal: g.normal[start..end].to_vec(),
        material: g.material[start..end].to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cull_coverage_samples_at_most_1024_pixels() {
        // 1000 pixels under a light, 1001 far from it: the whole image would give exactly 1000/2001.
        let mut g = GBuffer::new(2001, 1).expect("size");
        for (i, (p, n)) in g.position.iter_mut().zip(&mut g.normal).enumerate() {
            *n = [0.0, 0.0, 1.0];
            *p = if i < 1000 { [0.0; 3] } else { [1000.0, 0.0, 0.0] };
        }
        let mut s = Scene { materials: vec![crate::model::Material::default()], ..Scene::default() };
        s.lights.push(crate::model::Light::Point(crate::model::PointLight {
            range: None,
            position: glam::DVec3::new(0.0, 0.0, 1.0),
            diffuse: glam::DVec3::ONE,
            specular: glam::DVec3::ONE,
            attenuation: crate::model::Attenuation::INVERSE_SQUARE,
            space: crate::model::Space::World,
        }));
        let c = cull_coverage(&g, &s, 1e-3);
        assert!((c - 500.0 / 1001.0).abs() < 1e-12, "{c}: every second pixel, 1001 of them");
    }

    #[test]
    fn bands_cover_the_image() {
        let b = plan_bands(1920, 1080, 1920 * 100);
        assert_eq!(b.len(), 11);
        assert_eq!(b.iter().map(|b| b.rows).sum::<u32>(), 1080);
        let b = plan_bands(1000, 3, 300);
        assert_eq!(b.len(), 12);
        assert!(b.iter().all(|b| b.rows == 1 && b.cols <= 300));
        let covered: u64 = b.iter().map(|b| b.cols as u64).sum();
        assert_eq!(covered, 3000);
    }

    #[test]
    fn culling_pays_only_past_its_floor() {
        // Nothing kept: worth it once the lights outweigh the fixed cost.
        assert!(!cull_pays(8, 0.0));
        assert!(cull_pays(16, 0.0));
        // Many lights: worth it while less than a third of the pairs are kept.
        assert!(cull_pays(1024, 0.3));
        assert!(!cull_pays(1024, 0.34));
        assert!(!cull_pays(0, 0.0));
        // The tail estimate's floor is far higher.
        assert!(!cull_tail_pays(128, 0.0));
        assert!(cull_tail_pays(256, 0.0));
        assert!(cull_tail_pays(1024, 0.25));
        assert!(!cull_tail_pays(1024, 0.3));
    }
}
