//! [`LightingPass`]: records the lighting of a G-buffer into a command buffer the caller owns.
//!
//! This is the embedding API and also what the self-contained [`crate::Engine`] is built on. It never
//! submits, waits or touches a queue.

use std::collections::HashMap;
use std::sync::Arc;

use ash::vk;
use glam::DMat4;

use super::layout::{self, BufferEncoding};
use super::variant::{
    BakedMaterials, ChunkPlan, Epsilon, KernelSpec, LightBudget, Precision, SceneTerms, SpecularAccuracy,
};
use crate::error::{Error, Result, VkContext};
use crate::gpu::{
    memory_barrier, Buffer, ComputePipeline, DescriptorPool, DescriptorSetLayout, Device, DeviceLimits,
    EnabledFeatures, Location, PipelineCache, PipelineLayout, Sampler, ShaderModule, TexelView,
};
use crate::model::Scene;

/// Where the lighting pass reads the G-buffer from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum InputKind {
    /// Storage buffers in one of the [`BufferEncoding`]s.
    Buffers(BufferEncoding),
    /// Sampled images: position (RGBA32F or RGBA16F, xyz), normal (RGBA32F/RGBA16F/RGBA8_SNORM..., xyz)
    /// and material (R32UI, R16UI or R8UI), in the layout [`GBufferInput::Images`] names.
    Images,
}

/// Where the lighting pass writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum OutputKind {
    /// A storage buffer of `vec4` (RGB + coverage), indexed like the G-buffer buffers; of `dvec4` (32
    /// bytes per pixel) for [`Precision::F64`] ([`output_element_bytes`]).
    Buffer,
    /// A storage image view of format `R32G32B32A32_SFLOAT` in `GENERAL` layout.
    Image,
}

/// How a [`LightingPass`] is built. Everything scene-dependent is chosen per frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct LightingPassDesc {
    /// Arithmetic precision.
    pub precision: Precision,
    /// Specular evaluation.
    pub accuracy: SpecularAccuracy,
    /// G-buffer source.
    pub input: InputKind,
    /// Output target.
    pub output: OutputKind,
    /// Frames in flight: each has its own uniform buffers and descriptor pool.
    pub frames_in_flight: usize,
    /// Specialise the kernel to the scene's terms (true) or always run the general kernel (false, for
    /// comparisons).
    pub specialize: bool,
    /// Error-bounded tiled light culling with this bound E (f32 only): point lights whose largest
    /// possible contribution to a 16x16 tile falls below E are skipped there, so each pixel's added error
    /// is at most E per culled light. `None` evaluates every light everywhere.
    pub cull: Option<Epsilon>,
    /// With `cull`: estimate the culled lights' summed contribution instead of dropping it
    /// (docs/numerics.md, "Culling's tail estimate"). Their many small terms add up to far more than
    /// one E, so dropping them shifts the image; the estimate (64 direction-binned aggregate lights per
    /// tile, the far ones binned once per 64 x 64-pixel supertile by a prepass dispatch) removes most of
    /// that shift at a cost in kernel time, and keeps the bound of E per culled light. Needs
    /// `shaderSharedFloat32AtomicAdd` ([`crate::gpu::RequiredDeviceFeatures::for_cull_tail`]).
    pub cull_tail: bool,
    /// Kahan-compensated accumulation of the light terms within each dispatch (the chunk sums are then
    /// added to the output plainly). See docs/numerics.md for what it buys.
    pub compensated: bool,
    /// Fixed per-dispatch light counts (and the general terms), so that frames with any light counts
    /// reuse the same pipelines. `None` specialises every frame to its scene's exact counts and terms
    /// (fastest, but a new count compiles a new pipeline the first time it is seen).
    pub light_budget: Option<LightBudget>,
    /// Keep compiled pipelines in a `VkPipelineCache` file on disk (`$VKPHONG_CACHE_DIR`,
    /// `$XDG_CACHE_HOME/vkphong` or `~/.cache/vkphong`), read by `new` and written when the pass is
    /// dropped, so a later process compiles nothing. `false` keeps the cache in memory only (no file
    /// I/O), for hosts that manage their own caches.
    pub pipeline_cache_on_disk: bool,
    /// Bake the lights into the pipeline (f32 only; not with `cull` or `light_budget`): each chunk's
    /// light data becomes specialisation constants instead of uniform-buffer reads, which makes the
    /// kernel about 1.4x faster at 64 lights on lavapipe. Every distinct light set (any changed
    /// position, colour or attenuation) compiles and keeps its own pipelines the first time it is
    /// recorded (about 0.5 s per chunk on lavapipe, where a uniform-buffer pipeline takes about 4 s but
    /// serves every light set): for light rigs that stay put over many frames, not for lights that move
    /// every frame. [`LightingPass::release_baked_pipelines`] drops the ones no longer needed.
    pub bake_lights: bool,
    /// Bake material tables of up to [`layout::MATERIAL_BAKE_MAX`] entries into the pipeline (f32
    /// only; larger tables are read per pixel as usual): each pixel picks its material with selects
    /// instead of three texel fetches, and where every shininess is a small integer
    /// ([`super::variant::integer_exponents`]) with [`SpecularAccuracy::Accurate`], x^alpha is
    /// computed by repeated squaring instead of exp2/log2. On lavapipe the selects made one light's
    /// kernel about 1.06x faster on the synthetic scene (four materials of shininess 8 to 128, which
    /// keep exp2/log2). Every distinct table (ka * ia included, so the ambient light too) compiles
    /// and keeps its own pipelines, as baked lights do; for tables that stay put.
    pub bake_materials: bool,
}

impl Default for LightingPassDesc {
    fn default() -> Self {
        LightingPassDesc {
            precision: Precision::F32,
            accuracy: SpecularAccuracy::Accurate,
            input: InputKind::Buffers(BufferEncoding::F32),
            output: OutputKind::Buffer,
            frames_in_flight: 2,
            specialize: true,
            cull: None,
            cull_tail: false,
            compensated: false,
            light_budget: None,
            pipeline_cache_on_disk: true,
            bake_lights: false,
            bake_materials: false,
        }
    }
}

/// A range of a host buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BufferRange {
    /// The buffer (needs `STORAGE_BUFFER` usage).
    pub buffer: vk::Buffer,
    /// Byte offset (a multiple of minStorageBufferOffsetAlignment).
    pub offset: u64,
    /// Byte size (not `vk::WHOLE_SIZE`: `record` checks the region against it).
    pub range: u64,
}

/// The G-buffer resources of one frame.
#[derive(Clone, Copy, Debug)]
pub enum GBufferInput {
    /// Texel-buffer views of buffers laid out as [`LightingPassDesc::input`]'s encoding, in the formats
    /// [`BufferEncoding::formats`] names (the buffers need `UNIFORM_TEXEL_BUFFER` usage).
    Buffers {
        /// Positions with material, or the depth texels.
        position: vk::BufferView,
        /// Normals (`None` for [`BufferEncoding::DepthOct`]).
        normal: Option<vk::BufferView>,
    },
    /// Image views created with `SAMPLED` usage, all three in `layout`.
    Images {
        /// World position in xyz.
        position: vk::ImageView,
        /// Normal in xyz (any length; zero marks background).
        normal: vk::ImageView,
        /// Material index.
        material: vk::ImageView,
        /// The layout the images are in while the pass reads them (it transitions nothing):
        /// `SHADER_READ_ONLY_OPTIMAL` (what [`GBufferInput::images`] sets), `GENERAL`, or
        /// `READ_ONLY_OPTIMAL` (needs the `synchronization2` feature enabled on the device, and
        /// declared in [`EnabledFeatures::synchronization2`]).
        layout: vk::ImageLayout,
    },
}

impl GBufferInput {
    /// Image views in `SHADER_READ_ONLY_OPTIMAL` layout (the usual layout after a raster pass).
    pub fn images(position: vk::ImageView, normal: vk::ImageView, material: vk::ImageView) -> Self {
        GBufferInput::Images { position, normal, material, layout: vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL }
    }
}

/// Where one frame's result goes.
#[derive(Clone, Copy, Debug)]
pub enum OutputTarget {
    /// A storage buffer of `vec4` (`dvec4` for [`Precision::F64`]): [`output_element_bytes`] per pixel.
    Buffer(BufferRange),
    /// A storage image view (`R32G32B32A32_SFLOAT`, `GENERAL` layout).
    Image(vk::ImageView),
}

/// Everything one `record` call needs.
#[derive(Clone, Copy, Debug)]
pub struct FrameInputs<'a> {
    /// Frame-in-flight slot, `0..frames_in_flight`. Together with [`FrameInputs::view`] it names the
    /// uniform buffers and descriptor pool this `record` writes. The caller guarantees the GPU finished
    /// the last work recorded with the same (`frame`, `view`) before recording it again (the usual fence
    /// per frame in flight). That includes recordings into the same command buffer: each `record`
    /// resets its slot's descriptor pool and rewrites its uniform buffers, so one (`frame`, `view`)
    /// serves one `record` per submission.
    pub frame: usize,
    /// Which of the frame's views this is, `0..MAX_VIEWS`: to shade several views or regions in one
    /// submission (split screen, cube faces, tiles), give each `record` of the frame its own view.
    /// A view's buffers are created on its first use (of that view only: views need not be
    /// consecutive) and kept with the pass; `0` for the usual one view per frame.
    pub view: usize,
    /// Lights, materials and eye of this frame (view-space lights are resolved here).
    pub scene: &'a Scene,
    /// The G-buffer.
    pub gbuffer: GBufferInput,
    /// The output.
    pub output: OutputTarget,
    /// Size of the region to shade, in pixels.
    pub extent: [u32; 2],
    /// Region origin in the images (image input/output) and for depth reconstruction.
    pub origin: [u32; 2],
    /// Buffer element of the region's first pixel (buffer input/output).
    pub base_index: u32,
    /// Buffer elements per row (buffer input/output); usually the full width.
    pub row_stride: u32,
    /// Size of the whole image (depth reconstruction maps pixels to NDC with it).
    pub full_extent: [u32; 2],
    /// NDC-to-world transform, for [`BufferEncoding::DepthOct`] only.
    pub inv_view_proj: Option<DMat4>,
    /// The pipeline stage and access that produced the G-buffer. `Some` makes `record` begin with a
    /// global memory barrier from them to compute-shader reads and writes; `None` means the caller
    /// already synchronised. The output's previous users (last frame's readers of a reused output
    /// image, say) must be ordered before `record` too: name them here as well, or record your own
    /// barrier to `COMPUTE_SHADER` read and write. A global barrier carries no layout transition: when the G-buffer comes from a render
    /// pass whose final layout is `SHADER_READ_ONLY_OPTIMAL`, that pass's outgoing subpass dependency must
    /// end in the stage named here (for example `COLOR_ATTACHMENT_OUTPUT`) so the transition is ordered
    /// before this barrier.
    pub wait: Option<(vk::PipelineStageFlags, vk::AccessFlags)>,
}

impl<'a> FrameInputs<'a> {
    /// Inputs for a whole `extent` G-buffer in images (`SHADER_READ_ONLY_OPTIMAL`), written to a storage
    /// image (`GENERAL`), waiting for colour-attachment writes of a raster pass.
    pub fn images(
        frame: usize,
        scene: &'a Scene,
        extent: [u32; 2],
        gbuffer: GBufferInput,
        output: vk::ImageView,
    ) -> Self {
        FrameInputs {
            frame,
            view: 0,
            scene,
            gbuffer,
            output: OutputTarget::Image(output),
            extent,
            origin: [0, 0],
            base_index: 0,
            row_stride: extent[0],
            full_extent: extent,
            inv_view_proj: None,
            wait: Some((
                vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT,
                vk::AccessFlags::COLOR_ATTACHMENT_WRITE,
            )),
        }
    }

    /// Inputs for a whole `width` x `height` G-buffer in buffers, written to an output buffer.
    pub fn buffers(
        frame: usize,
        scene: &'a Scene,
        extent: [u32; 2],
        position: vk::BufferView,
        normal: Option<vk::BufferView>,
        output: BufferRange,
    ) -> Self {
        FrameInputs {
            frame,
            view: 0,
            scene,
            gbuffer: GBufferInput::Buffers { position, normal },
            output: OutputTarget::Buffer(output),
            extent,
            origin: [0, 0],
            base_index: 0,
            row_stride: extent[0],
            full_extent: extent,
            inv_view_proj: None,
            wait: None,
        }
    }
}

/// What one `record` call did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RecordInfo {
    /// Light chunks (accumulating dispatch passes).
    pub chunks: usize,
    /// `vkCmdDispatch` calls.
    pub dispatches: usize,
    /// Pipelines compiled during this call (0 once [`LightingPass::prepare`] ran for the scene).
    pub compiled: usize,
}

/// Views one frame slot may hold ([`FrameInputs::view`]): a bound that catches a runaway index before
/// it allocates buffers without end.
pub const MAX_VIEWS: usize = 256;

/// The most frames in flight a pass keeps ([`LightingPassDesc::frames_in_flight`]); each has its own
/// uniform buffers, allocated when the pass is created.
pub const MAX_FRAMES_IN_FLIGHT: usize = 16;

/// The debug-name suffix of a frame's view slot: `2` for view 0 of frame 2, `2.1` for its view 1.
fn slot_label(frame: usize, view: usize) -> String {
    match view {
        0 => frame.to_string(),
        v => format!("{frame}.{v}"),
    }
}

/// The compiled kernels of one (precision, input, output) combination. Field order is drop order: the
/// pipelines, then the layouts, then the sampler.
struct Kernels {
    pipelines: HashMap<KernelSpec, ComputePipeline>,
    /// The tail prepass of culling with the tail estimate (its module and its one pipeline).
    tail_prepass: Option<(ShaderModule, ComputePipeline)>,
    cache: PipelineCache,
    module: ShaderModule,
    layout: PipelineLayout,
    set_layout: DescriptorSetLayout,
    /// The immutable sampler of image input (after `set_layout`: it must outlive it).
    _sampler: Option<Sampler>,
    name: String,
    device: Arc<Device>,
}

fn storage_binding(b: u32, ty: vk::DescriptorType) -> vk::DescriptorSetLayoutBinding<'static> {
    vk::DescriptorSetLayoutBinding::default()
        .binding(b)
        .descriptor_type(ty)
        .descriptor_count(1)
        .stage_flags(vk::ShaderStageFlags::COMPUTE)
}

impl Kernels {
    fn new(device: &Arc<Device>, desc: &LightingPassDesc) -> Result<Self> {
        let input_tag = match desc.input {
            InputKind::Buffers(e) => e.shader_tag(),
            InputKind::Images => "img",
        };
        let output_tag = match desc.output {
            OutputKind::Buffer => "buf",
            OutputKind::Image => "img",
        };
        if desc.cull.is_some() && desc.precision != Precision::F32 {
            return Err(Error::Usage(format!(
                "light culling is implemented for f32 precision only, not {}",
                desc.precision.name()
            )));
        }
        if desc.cull.is_some() && !device.info().limits.subgroup_arithmetic {
            return Err(Error::MissingFeature {
                device: device.info().name.clone(),
                feature: "subgroup basic, vote and arithmetic operations in compute shaders (needed by light culling)"
                    .into(),
            });
        }
        let name = format!(
            "shade.{}.{input_tag}.{output_tag}{}",
            desc.precision.name(),
            match (desc.cull.is_some(), desc.cull_tail, desc.bake_lights) {
                (true, true, _) => ".cull.tail",
                (true, false, _) => ".cull",
                (false, _, true) => ".baked",
                _ => "",
            }
        );
        let spirv = crate::shaders::ALL
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, s)| *s)
            .ok_or_else(|| Error::Usage(format!("no shader variant {name}")))?;

        let sampler = if desc.input == InputKind::Images {
            let info = vk::SamplerCreateInfo::default()
                .mag_filter(vk::Filter::NEAREST)
                .min_filter(vk::Filter::NEAREST)
                .mipmap_mode(vk::SamplerMipmapMode::NEAREST)
                .address_mode_u(vk::SamplerAddressMode::CLAMP_TO_EDGE)
                .address_mode_v(vk::SamplerAddressMode::CLAMP_TO_EDGE)
                .address_mode_w(vk::SamplerAddressMode::CLAMP_TO_EDGE)
                .max_lod(0.0);
            Some(Sampler::new(device, &format!("{name} G-buffer sampler"), &info)?)
        } else {
            None
        };
        let samplers = [sampler.as_ref().map_or(vk::Sampler::null(), Sampler::raw)];
        let mut bindings = vec![
            storage_binding(0, vk::DescriptorType::UNIFORM_BUFFER),
            storage_binding(1, vk::DescriptorType::UNIFORM_BUFFER_DYNAMIC),
            storage_binding(2, vk::DescriptorType::UNIFORM_BUFFER_DYNAMIC),
            storage_binding(3, vk::DescriptorType::UNIFORM_BUFFER_DYNAMIC),
            storage_binding(4, vk::DescriptorType::UNIFORM_BUFFER),
        ];
        match desc.input {
            InputKind::Buffers(BufferEncoding::DepthOct) => {
                bindings.push(storage_binding(5, vk::DescriptorType::UNIFORM_TEXEL_BUFFER));
            }
            InputKind::Buffers(_) => {
                bindings.push(storage_binding(5, vk::DescriptorType::UNIFORM_TEXEL_BUFFER));
                bindings.push(storage_binding(6, vk::DescriptorType::UNIFORM_TEXEL_BUFFER));
            }
            InputKind::Images => {
                for b in 5..8 {
                    bindings.push(
                        storage_binding(b, vk::DescriptorType::COMBINED_IMAGE_SAMPLER)
                            .immutable_samplers(&samplers),
                    );
                }
            }
        }
        if desc.precision != Precision::F64 {
            bindings.push(storage_binding(9, vk::DescriptorType::UNIFORM_TEXEL_BUFFER));
        }
        if desc.cull.is_some() {
            bindings.push(storage_binding(10, vk::DescriptorType::STORAGE_BUFFER));
        }
        if desc.cull.is_some() && desc.cull_tail {
            bindings.push(storage_binding(11, vk::DescriptorType::STORAGE_BUFFER));
        }
        bindings.push(storage_binding(
            8,
            match desc.output {
                OutputKind::Buffer => vk::DescriptorType::STORAGE_BUFFER,
                OutputKind::Image => vk::DescriptorType::STORAGE_IMAGE,
            },
        ));
        let dsl_info = vk::DescriptorSetLayoutCreateInfo::default().bindings(&bindings);
        let set_layout = DescriptorSetLayout::new(device, &format!("{name} set layout"), &dsl_info)?;
        let layout = PipelineLayout::new(
            device,
            &format!("{name} layout"),
            &[set_layout.raw()],
            vk::ShaderStageFlags::COMPUTE,
            layout::KERNEL_PUSH_BYTES,
        )?;
        let module = ShaderModule::new(device, &name, spirv)?;
        let cache = PipelineCache::new(device, desc.pipeline_cache_on_disk)?;
        let mut kernels = Kernels {
            pipelines: HashMap::new(),
            tail_prepass: None,
            cache,
            module,
            layout,
            set_layout,
            _sampler: sampler,
            name,
            device: device.clone(),
        };
        if desc.cull.is_some() && desc.cull_tail {
            let pre_name = format!("shade.{}.{input_tag}.tailpre", desc.precision.name());
            let spirv = crate::shaders::ALL
                .iter()
                .find(|(n, _)| *n == pre_name)
                .map(|(_, s)| *s)
                .ok_or_else(|| Error::Usage(format!("no shader variant {pre_name}")))?;
            let module = ShaderModule::new(device, &pre_name, spirv)?;
            let pipeline = ComputePipeline::new(
                device,
                &pre_name,
                &module,
                kernels.layout.raw(),
                &crate::gpu::SpecData::default(),
                Some(&kernels.cache),
            )?;
            kernels.tail_prepass = Some((module, pipeline));
        }
        Ok(kernels)
    }

    fn pipeline(&mut self, spec: &KernelSpec, compiled: &mut usize) -> Result<vk::Pipeline> {
        if let Some(p) = self.pipelines.get(spec) {
            return Ok(p.raw());
        }
        // A baked light set or material table is named by a hash of its constants, and kept out of
        // the on-disk pipeline cache: every light set or table would otherwise add an entry to the
        // file for good.
        let hash = |c: &[(u32, u32)]| {
            use std::hash::{Hash, Hasher};
            let mut h = std::collections::hash_map::DefaultHasher::new();
            c.hash(&mut h);
            h.finish() as u32
        };
        let baked = spec.baked.as_deref().map(|c| format!(" baked {:08x}", hash(c)));
        let materials = spec.materials.as_ref().map(|m| {
            let pow = if m.integer_power { " integer power" } else { "" };
            format!(" materials {:08x}{pow}", hash(&m.constants))
        });
        let name = format!(
            "{} p{} d{} s{}{}{}{}",
            self.name,
            spec.points,
            spec.dirs,
            spec.spots,
            if spec.accumulate { " acc" } else { "" },
            baked.as_deref().unwrap_or(""),
            materials.as_deref().unwrap_or("")
        );
        let cache = if baked.is_some() || materials.is_some() { None } else { Some(&self.cache) };
        let p =
            ComputePipeline::new(&self.device, &name, &self.module, self.layout.raw(), &spec.data(), cache)?;
        let raw = p.raw();
        self.pipelines.insert(spec.clone(), p);
        *compiled += 1;
        Ok(raw)
    }
}

/// Per-frame-in-flight resources. The pool drops first (its sets refer to the buffers).
struct FrameSlot {
    pool: DescriptorPool,
    cull_lights: Option<Buffer>,
    /// Culling's tail estimate: one record of `TAIL_RECORD_BYTES` per supertile of a dispatch.
    tail_data: Option<Buffer>,
    frame: Buffer,
    points: Buffer,
    dirs: Buffer,
    spots: Buffer,
    material_view: Option<TexelView>,
    materials: Buffer,
}

fn uniform_buffer(device: &Arc<Device>, name: &str, size: u64) -> Result<Buffer> {
    Buffer::new(device, name, size, vk::BufferUsageFlags::UNIFORM_BUFFER, Location::Upload)
}

impl FrameSlot {
    fn new(device: &Arc<Device>, p: Precision, index: &str) -> Result<Self> {
        let align = device.info().limits.uniform_align;
        let sizes = [
            vk::DescriptorPoolSize { ty: vk::DescriptorType::UNIFORM_BUFFER, descriptor_count: 2 },
            vk::DescriptorPoolSize { ty: vk::DescriptorType::UNIFORM_BUFFER_DYNAMIC, descriptor_count: 3 },
            vk::DescriptorPoolSize { ty: vk::DescriptorType::STORAGE_BUFFER, descriptor_count: 4 },
            vk::DescriptorPoolSize { ty: vk::DescriptorType::COMBINED_IMAGE_SAMPLER, descriptor_count: 3 },
            vk::DescriptorPoolSize { ty: vk::DescriptorType::STORAGE_IMAGE, descriptor_count: 1 },
            vk::DescriptorPoolSize { ty: vk::DescriptorType::UNIFORM_TEXEL_BUFFER, descriptor_count: 3 },
        ];
        let info = vk::DescriptorPoolCreateInfo::default().max_sets(1).pool_sizes(&sizes);
        let frame =
            uniform_buffer(device, &format!("vkphong frame {index}"), layout::frame_block_bytes(p) as u64)?;
        let points = uniform_buffer(
            device,
            &format!("vkphong point lights {index}"),
            layout::align_up(layout::point_block_bytes(p) as u64, align),
        )?;
        let dirs = uniform_buffer(
            device,
            &format!("vkphong directional lights {index}"),
            layout::align_up(layout::dir_block_bytes(p) as u64, align),
        )?;
        let spots = uniform_buffer(
            device,
            &format!("vkphong spot lights {index}"),
            layout::align_up(layout::spot_block_bytes(p) as u64, align),
        )?;
        let mat_bytes = layout::material_block_bytes(p) as u64;
        let materials = Buffer::new(
            device,
            &format!("vkphong materials {index}"),
            mat_bytes,
            vk::BufferUsageFlags::UNIFORM_BUFFER | vk::BufferUsageFlags::UNIFORM_TEXEL_BUFFER,
            Location::Upload,
        )?;
        let material_view = if p == Precision::F64 {
            None
        } else {
            Some(TexelView::new(
                device,
                &format!("vkphong material texels {index}"),
                materials.raw(),
                vk::Format::R32G32B32A32_SFLOAT,
                0,
                mat_bytes,
            )?)
        };
        let pool = DescriptorPool::new(device, &format!("vkphong descriptors {index}"), &info)?;
        Ok(FrameSlot {
            pool,
            cull_lights: None,
            tail_data: None,
            frame,
            points,
            dirs,
            spots,
            material_view,
            materials,
        })
    }

    /// Grows a light buffer to hold `bytes`, replacing it (the slot is not in use while recording).
    fn ensure(device: &Arc<Device>, buf: &mut Buffer, bytes: u64, name: &str) -> Result<()> {
        if buf.size() < bytes {
            *buf = uniform_buffer(device, name, bytes.next_power_of_two())?;
        }
        Ok(())
    }

    /// Makes `buf` a storage buffer of at least `bytes` (grown to a power of two) in `location`.
    fn ensure_storage(
        device: &Arc<Device>,
        buf: &mut Option<Buffer>,
        bytes: u64,
        name: &str,
        location: Location,
    ) -> Result<()> {
        if buf.as_ref().is_none_or(|b| b.size() < bytes) {
            let usage = vk::BufferUsageFlags::STORAGE_BUFFER;
            *buf = Some(Buffer::new(device, name, bytes.next_power_of_two(), usage, location)?);
        }
        Ok(())
    }
}

/// The lighting pass. Build it once, then call [`LightingPass::record`] every frame.
///
/// Thread safety: `LightingPass` is `Send` (it may move to another thread) but not `Sync`; `record`
/// takes `&mut self`. Several passes may share one [`Device`].
///
/// Dropping: the pass owns the pipelines, descriptor pools and uniform buffers its recordings use.
/// Every command buffer recorded with it must have finished executing (wait on every frame's fence,
/// or for the device to be idle) before it is dropped, also when replacing it with a pass of other
/// settings.
///
/// Device limits: besides the features of [`crate::gpu::RequiredDeviceFeatures`], the pass needs
/// maxUniformBufferRange of at least 48 KiB (the material table) and, with culling,
/// maxComputeWorkGroupInvocations of at least 256; `new` refuses a device without them. A buffer
/// G-buffer region is read through texel-buffer views, so it holds at most maxTexelBufferElements
/// pixels: shade larger images in bands.
pub struct LightingPass {
    /// Per frame in flight, the slots of its views, each created on its first use.
    frames: Vec<Vec<Option<FrameSlot>>>,
    kernels: Kernels,
    desc: LightingPassDesc,
    device: Arc<Device>,
}

impl LightingPass {
    /// Creates the pass: descriptor layouts, shader module, pipeline cache and per-frame buffers.
    /// Fails with [`Error::MissingFeature`] when the device lacks what `desc.precision` needs.
    pub fn new(device: &Arc<Device>, desc: LightingPassDesc) -> Result<Self> {
        if desc.frames_in_flight == 0 || desc.frames_in_flight > MAX_FRAMES_IN_FLIGHT {
            return Err(Error::Usage(format!(
                "frames_in_flight must be 1 to {MAX_FRAMES_IN_FLIGHT}, got {}",
                desc.frames_in_flight
            )));
        }
        if let Some(b) = desc.light_budget {
            // Checked here, not first at `prepare` or `record`: a budget too large for the kernels.
            b.plan(0, 0, 0)?;
        }
        if let Some(Epsilon(e)) = desc.cull {
            if !(e.is_finite() && e >= 0.0) {
                return Err(Error::Usage(format!(
                    "the culling bound E must be finite and >= 0 (0: cull nothing), got {e}"
                )));
            }
        }
        if desc.bake_lights {
            if desc.precision != Precision::F32 {
                return Err(Error::Usage(format!(
                    "baked lights are implemented for f32 precision only, not {}",
                    desc.precision.name()
                )));
            }
            if desc.cull.is_some() {
                return Err(Error::Usage(
                    "baked lights and light culling do not combine: culling reads its lights from a storage buffer"
                        .into(),
                ));
            }
            if desc.light_budget.is_some() {
                return Err(Error::Usage(
                    "baked lights and a light budget do not combine: a budget shares pipelines between light sets, baking gives each light set its own".into(),
                ));
            }
        }
        if desc.bake_materials && desc.precision != Precision::F32 {
            return Err(Error::Usage(format!(
                "baked materials are implemented for f32 precision only, not {}",
                desc.precision.name()
            )));
        }
        device.require(match desc.precision {
            Precision::F16 => EnabledFeatures { shader_float16: true, ..EnabledFeatures::default() },
            Precision::F64 => EnabledFeatures { shader_float64: true, ..EnabledFeatures::default() },
            Precision::F32 => EnabledFeatures::default(),
        })?;
        if desc.cull_tail && desc.cull.is_none() {
            return Err(Error::Usage("cull_tail needs cull (a culling bound E)".into()));
        }
        if desc.cull.is_some() && desc.cull_tail {
            device
                .require(EnabledFeatures { shared_float32_atomic_add: true, ..EnabledFeatures::default() })?;
        }
        // Limits above the Vulkan minimums that the kernels rely on.
        let limits = &device.info().limits;
        let need_uniform = layout::material_block_bytes(desc.precision) as u64;
        if limits.max_uniform_range < need_uniform {
            return Err(Error::MissingFeature {
                device: device.info().name.clone(),
                feature: format!(
                    "a uniform buffer range of {need_uniform} bytes (maxUniformBufferRange is {}) for the material table",
                    limits.max_uniform_range
                ),
            });
        }
        if desc.cull.is_some() && limits.max_workgroup_invocations < 256 {
            return Err(Error::MissingFeature {
                device: device.info().name.clone(),
                feature: format!(
                    "256 invocations per workgroup (maxComputeWorkGroupInvocations is {}) for light culling",
                    limits.max_workgroup_invocations
                ),
            });
        }
        let kernels = Kernels::new(device, &desc)?;
        let frames = (0..desc.frames_in_flight)
            .map(|i| Ok(vec![Some(FrameSlot::new(device, desc.precision, &slot_label(i, 0))?)]))
            .collect::<Result<Vec<_>>>()?;
        Ok(LightingPass { frames, kernels, desc, device: device.clone() })
    }

    /// How the pass was built.
    pub fn desc(&self) -> &LightingPassDesc {
        &self.desc
    }

    /// The device.
    pub fn device(&self) -> &Arc<Device> {
        &self.device
    }

    /// The chunk plan, each chunk's kernel and the packed light blocks (the uniform data, and with
    /// baked lights also the constants).
    fn specs(&self, scene: &Scene) -> Result<(ChunkPlan, Vec<KernelSpec>, layout::PackedLights)> {
        let (plan, mut specs) = self.plan(scene)?;
        let align = self.device.info().limits.uniform_align;
        let packed = layout::pack_lights(scene, &plan, self.desc.precision, align);
        if self.desc.bake_lights {
            for (ci, s) in specs.iter_mut().enumerate() {
                s.baked = Some(layout::baked_constants(&packed, &plan, ci).into());
            }
        }
        if self.desc.bake_materials {
            let materials = BakedMaterials::of(scene, self.desc.accuracy);
            for s in &mut specs {
                s.materials = materials.clone();
            }
        }
        Ok((plan, specs, packed))
    }

    fn plan(&self, scene: &Scene) -> Result<(ChunkPlan, Vec<KernelSpec>)> {
        let c = scene.light_counts();
        let culled = self.desc.cull.is_some();
        if let Some(b) = self.desc.light_budget {
            let budget = LightBudget { points: if culled { 0 } else { b.points }, ..b };
            let plan = if culled {
                // Points go through the per-tile list; the budget fixes the unrolled types.
                let mut p = budget.plan(0, c.directional, c.spot)?;
                let culled_plan = ChunkPlan::culled(c.point, 0, 0);
                while p.chunks.len() < culled_plan.chunks.len() {
                    let n = c.directional;
                    let s = c.spot;
                    p.chunks.push(super::variant::Chunk { points: 0..0, dirs: n..n, spots: s..s });
                }
                for (chunk, cp) in p.chunks.iter_mut().zip(&culled_plan.chunks) {
                    chunk.points = cp.points.clone();
                }
                p
            } else {
                budget.plan(c.point, c.directional, c.spot)?
            };
            let mut specs = KernelSpec::for_plan(
                &plan,
                SceneTerms::general(scene.specular),
                self.desc.accuracy,
                culled,
                self.desc.compensated,
            );
            for s in &mut specs {
                s.points = budget.points;
                s.dirs = budget.dirs;
                s.spots = budget.spots;
            }
            return Ok((plan, specs));
        }
        let terms =
            if self.desc.specialize { SceneTerms::of(scene) } else { SceneTerms::general(scene.specular) };
        let plan = if culled {
            ChunkPlan::culled(c.point, c.directional, c.spot)
        } else {
            ChunkPlan::new(c.point, c.directional, c.spot)
        };
        let specs = KernelSpec::for_plan(&plan, terms, self.desc.accuracy, culled, self.desc.compensated);
        Ok((plan, specs))
    }

    /// Pipelines this pass keeps for baked light sets or material tables
    /// ([`LightingPassDesc::bake_lights`], [`LightingPassDesc::bake_materials`]): one per chunk of
    /// every distinct light set and table recorded or prepared so far.
    pub fn baked_pipelines(&self) -> usize {
        self.kernels.pipelines.keys().filter(|k| k.baked.is_some() || k.materials.is_some()).count()
    }

    /// Destroys the pipelines of baked light sets and material tables, so a pass whose lights or
    /// materials change now and then does not keep one per set it has ever seen; the next `record` of
    /// a set compiles it again.
    /// As with dropping the pass, no command buffer recorded with them may still be pending or be
    /// submitted later: call it after the fences of those submissions.
    pub fn release_baked_pipelines(&mut self) {
        self.kernels.pipelines.retain(|k, _| k.baked.is_none() && k.materials.is_none());
    }

    /// Compiles every pipeline `scene` needs, so that `record` compiles nothing. Returns how many were
    /// compiled.
    pub fn prepare(&mut self, scene: &Scene) -> Result<usize> {
        scene.validate("<scene>")?;
        // The lights as `record` packs them: view-space lights moved into world space.
        let (_, specs, _) = self.specs(&scene.resolved())?;
        let mut compiled = 0;
        for s in &specs {
            self.kernels.pipeline(s, &mut compiled)?;
        }
        Ok(compiled)
    }

    /// Records the lighting of `inputs` into `cmd` (which must be recording, on a queue family with
    /// compute): an optional barrier from `inputs.wait`, then one dispatch per light chunk and per
    /// 65535-workgroup slice, with compute-to-compute barriers between chunks. With
    /// [`LightingPassDesc::cull_tail`] each such dispatch is preceded by its tail prepass, with a
    /// barrier between them.
    ///
    /// Expects the G-buffer images in the layout [`GBufferInput::Images`] names and the output image in
    /// `GENERAL`; leaves them so. On return the output is written by `COMPUTE_SHADER` with `SHADER_WRITE` access:
    /// the caller's next barrier must make that visible. Never submits or waits.
    ///
    /// What is checked: the frame and view indices; the scene (`Scene::validate`: values and counts
    /// in range); that the G-buffer and output kinds match the pass's; the encoding's buffers; the
    /// G-buffer images' layout (`READ_ONLY_OPTIMAL` needs [`EnabledFeatures::synchronization2`]); the
    /// row stride; the output
    /// buffer's offset and range against the region and the device's limits; and that the region's
    /// indices fit the kernels' 32-bit (signed, for texel buffers) indexing, the device's
    /// `maxTexelBufferElements` and, for images, `maxImageDimension2D`. A failed check records nothing.
    /// The views' own extents and formats cannot be read back from raw handles, hence the contract
    /// below.
    ///
    /// # Safety
    ///
    /// `cmd` and every handle in `inputs` are raw Vulkan handles that vkphong cannot check, so:
    /// - `cmd` is a command buffer of this pass's device, in the recording state, outside a render
    ///   pass instance, allocated from a pool of the queue family the device was created or wrapped
    ///   with;
    /// - every image view and buffer in `inputs` is a live object of that device, created with the
    ///   usage its binding needs (sampled or storage images, uniform-texel or storage buffers), and in
    ///   the layout this documentation names when the commands execute;
    /// - the views cover the region, since the kernels do not bounds-check (out of range is undefined
    ///   behaviour without robustness features): G-buffer and output images are single-layer 2D views
    ///   that contain the pixels `origin .. origin + extent`, and G-buffer texel-buffer views hold at
    ///   least `base_index + (extent[1] - 1) * row_stride + extent[0]` elements;
    /// - the formats are the ones the kernels read and write: texel-buffer views in the formats of
    ///   [`BufferEncoding::formats`], position and normal images in a float format with at least three
    ///   components, the material image in an unsigned-integer format, the output image
    ///   `R32G32B32A32_SFLOAT`;
    /// - the output does not share memory with the G-buffer or with another view's output of the same
    ///   submission;
    /// - those objects, and this pass with its pipelines (do not drop it or call
    ///   [`LightingPass::release_baked_pipelines`] in the meantime), stay alive until the GPU has
    ///   finished executing `cmd`;
    /// - the GPU has finished the last work recorded with the same (`frame`, `view`) before this call
    ///   (see [`FrameInputs::frame`]).
    pub unsafe fn record(&mut self, cmd: vk::CommandBuffer, inputs: &FrameInputs<'_>) -> Result<RecordInfo> {
        let p = self.desc.precision;
        let slot_count = self.frames.len();
        if inputs.frame >= slot_count {
            return Err(Error::Usage(format!(
                "frame {} is out of range: the pass has {slot_count} frames in flight",
                inputs.frame
            )));
        }
        if inputs.view >= MAX_VIEWS {
            return Err(Error::Usage(format!(
                "view {} is out of range: a pass keeps at most {MAX_VIEWS} views per frame",
                inputs.view
            )));
        }
        if inputs.extent[0] == 0 || inputs.extent[1] == 0 {
            return Ok(RecordInfo::default());
        }
        check_bindings(&self.desc, &self.device.info().limits, inputs)?;
        if matches!(inputs.gbuffer, GBufferInput::Images { layout: vk::ImageLayout::READ_ONLY_OPTIMAL, .. }) {
            self.device.require(EnabledFeatures { synchronization2: true, ..EnabledFeatures::default() })?;
        }
        // The scene's values within the ranges the kernels are built for (Engine::shade checks the
        // same): out of them the output is not the model's.
        inputs.scene.validate("<scene>")?;
        let scene = inputs.scene.resolved();
        scene.require_materials("<scene>")?;
        if scene.materials.len() > layout::max_materials(p) {
            return Err(Error::Limit {
                what: format!("the material count for {} shading", p.name()),
                value: scene.materials.len() as u64,
                limit: layout::max_materials(p) as u64,
                hint: String::new(),
            });
        }
        let (plan, specs, packed) = self.specs(&scene)?;
        let mut info = RecordInfo { chunks: plan.chunks.len(), ..Default::default() };
        let pipelines =
            specs.iter().map(|s| self.kernels.pipeline(s, &mut info.compiled)).collect::<Result<Vec<_>>>()?;

        // Uniform data of this frame slot.
        let device = self.device.clone();
        let f = slot_label(inputs.frame, inputs.view);
        let views = &mut self.frames[inputs.frame];
        if views.len() <= inputs.view {
            views.resize_with(inputs.view + 1, || None);
        }
        let slot = match &mut views[inputs.view] {
            Some(slot) => slot,
            empty => empty.insert(FrameSlot::new(&device, p, &f)?),
        };
        FrameSlot::ensure(
            &device,
            &mut slot.points,
            packed.points.len() as u64,
            &format!("vkphong point lights {f}"),
        )?;
        FrameSlot::ensure(
            &device,
            &mut slot.dirs,
            packed.dirs.len() as u64,
            &format!("vkphong directional lights {f}"),
        )?;
        FrameSlot::ensure(
            &device,
            &mut slot.spots,
            packed.spots.len() as u64,
            &format!("vkphong spot lights {f}"),
        )?;
        slot.points.write(0, &packed.points)?;
        slot.dirs.write(0, &packed.dirs)?;
        slot.spots.write(0, &packed.spots)?;
        slot.materials.write(0, &layout::pack_materials(&scene, p))?;
        let mut cull_bytes = 0;
        if let Some(eps) = self.desc.cull {
            let bytes = layout::pack_cull_lights(&scene, eps.0);
            cull_bytes = bytes.len() as u64;
            if cull_bytes > device.info().limits.max_storage_range {
                return Err(Error::Limit {
                    what: "the culled point lights' buffer, in bytes,".into(),
                    value: cull_bytes,
                    limit: device.info().limits.max_storage_range,
                    hint: " (maxStorageBufferRange, 80 bytes per point light); use fewer point lights".into(),
                });
            }
            let name = format!("vkphong culled lights {f}");
            FrameSlot::ensure_storage(
                &device,
                &mut slot.cull_lights,
                bytes.len() as u64,
                &name,
                Location::Upload,
            )?;
            if let Some(b) = slot.cull_lights.as_mut() {
                b.write(0, &bytes)?;
            }
        }
        let tail_prepass = self.kernels.tail_prepass.as_ref().map(|(_, p)| p.raw());
        let tile = if self.desc.cull.is_some() { 16 } else { 8 };
        let limits = &device.info().limits;
        let max_groups = if tail_prepass.is_some() {
            tail_slice_groups(limits.max_workgroups, inputs.extent, limits.max_storage_range)
        } else {
            limits.max_workgroups
        };
        let slices = dispatch_slices(inputs, max_groups, tile);
        let mut tail_bytes = 0;
        if tail_prepass.is_some() {
            // Every slice reuses the buffer in turn (barriers order them).
            tail_bytes = slices.iter().map(|s| s.supertiles()).max().unwrap_or(1).max(1) * TAIL_RECORD_BYTES;
            let name = format!("vkphong culling tail {f}");
            FrameSlot::ensure_storage(&device, &mut slot.tail_data, tail_bytes, &name, Location::Device)?;
        }
        slot.frame.write(
            0,
            &layout::pack_frame(
                scene.eye,
                inputs.inv_view_proj,
                (inputs.full_extent[0], inputs.full_extent[1]),
                p,
            ),
        )?;

        // Descriptor set.
        // SAFETY: the caller guarantees this slot's previous work finished, so no set of the pool is in
        // use.
        unsafe { device.raw().reset_descriptor_pool(slot.pool.raw(), vk::DescriptorPoolResetFlags::empty()) }
            .vk_context("vkResetDescriptorPool")?;
        let set_layouts = [self.kernels.set_layout.raw()];
        let alloc = vk::DescriptorSetAllocateInfo::default()
            .descriptor_pool(slot.pool.raw())
            .set_layouts(&set_layouts);
        // SAFETY: the pool was reset and holds room for one set of this layout.
        let set = unsafe { device.raw().allocate_descriptor_sets(&alloc) }
            .vk_context("vkAllocateDescriptorSets")?[0];
        device.set_name(set, format_args!("vkphong lighting set {f}"));
        let ubo = |b: &Buffer, range: u64| [vk::DescriptorBufferInfo { buffer: b.raw(), offset: 0, range }];
        let frame_info = ubo(&slot.frame, layout::frame_block_bytes(p) as u64);
        let point_info = ubo(&slot.points, layout::point_block_bytes(p) as u64);
        let dir_info = ubo(&slot.dirs, layout::dir_block_bytes(p) as u64);
        let spot_info = ubo(&slot.spots, layout::spot_block_bytes(p) as u64);
        let mat_info = ubo(&slot.materials, layout::material_block_bytes(p) as u64);
        let write = |binding: u32, ty: vk::DescriptorType| {
            vk::WriteDescriptorSet::default().dst_set(set).dst_binding(binding).descriptor_type(ty)
        };
        let mut writes = vec![
            write(0, vk::DescriptorType::UNIFORM_BUFFER).buffer_info(&frame_info),
            write(1, vk::DescriptorType::UNIFORM_BUFFER_DYNAMIC).buffer_info(&point_info),
            write(2, vk::DescriptorType::UNIFORM_BUFFER_DYNAMIC).buffer_info(&dir_info),
            write(3, vk::DescriptorType::UNIFORM_BUFFER_DYNAMIC).buffer_info(&spot_info),
            write(4, vk::DescriptorType::UNIFORM_BUFFER).buffer_info(&mat_info),
        ];
        let range_info = |r: &BufferRange| {
            [vk::DescriptorBufferInfo { buffer: r.buffer, offset: r.offset, range: r.range }]
        };
        let image_info = |v: vk::ImageView, layout: vk::ImageLayout| {
            [vk::DescriptorImageInfo { sampler: vk::Sampler::null(), image_view: v, image_layout: layout }]
        };
        let g2;
        let (i0, i1, i2);
        let (t0, t1);
        let tm;
        if let Some(v) = &slot.material_view {
            tm = [v.raw()];
            writes.push(write(9, vk::DescriptorType::UNIFORM_TEXEL_BUFFER).texel_buffer_view(&tm));
        }
        let cl;
        if let Some(b) = &slot.cull_lights {
            // The lights' bytes, not the whole (power-of-two) buffer: that is what fits the limit.
            cl = [vk::DescriptorBufferInfo { buffer: b.raw(), offset: 0, range: cull_bytes }];
            writes.push(write(10, vk::DescriptorType::STORAGE_BUFFER).buffer_info(&cl));
        }
        let td;
        if let (Some(b), Some(_)) = (&slot.tail_data, tail_prepass) {
            td = [vk::DescriptorBufferInfo { buffer: b.raw(), offset: 0, range: tail_bytes }];
            writes.push(write(11, vk::DescriptorType::STORAGE_BUFFER).buffer_info(&td));
        }
        match inputs.gbuffer {
            GBufferInput::Buffers { position, normal } => {
                t0 = [position];
                writes.push(write(5, vk::DescriptorType::UNIFORM_TEXEL_BUFFER).texel_buffer_view(&t0));
                if let Some(n) = normal {
                    t1 = [n];
                    writes.push(write(6, vk::DescriptorType::UNIFORM_TEXEL_BUFFER).texel_buffer_view(&t1));
                }
            }
            GBufferInput::Images { position, normal, material, layout } => {
                i0 = image_info(position, layout);
                i1 = image_info(normal, layout);
                i2 = image_info(material, layout);
                writes.push(write(5, vk::DescriptorType::COMBINED_IMAGE_SAMPLER).image_info(&i0));
                writes.push(write(6, vk::DescriptorType::COMBINED_IMAGE_SAMPLER).image_info(&i1));
                writes.push(write(7, vk::DescriptorType::COMBINED_IMAGE_SAMPLER).image_info(&i2));
            }
        }
        let out_img;
        match inputs.output {
            OutputTarget::Buffer(r) => {
                g2 = range_info(&r);
                writes.push(write(8, vk::DescriptorType::STORAGE_BUFFER).buffer_info(&g2));
            }
            OutputTarget::Image(v) => {
                out_img = image_info(v, vk::ImageLayout::GENERAL);
                writes.push(write(8, vk::DescriptorType::STORAGE_IMAGE).image_info(&out_img));
            }
        }
        // SAFETY: every write targets the freshly allocated set with infos that live until the call.
        unsafe { device.raw().update_descriptor_sets(&writes, &[]) };

        let raw = device.raw();
        if let Some(wait) = inputs.wait {
            // Read and write: the G-buffer is read, and the output is written (and read back by later
            // chunks), so earlier users of the output named in `wait` are ordered before it too.
            memory_barrier(
                raw,
                cmd,
                wait,
                (
                    vk::PipelineStageFlags::COMPUTE_SHADER,
                    vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE,
                ),
            );
        }
        let epsilon = self.desc.cull.map_or(0.0, |e| e.0 as f32).to_bits();
        for (ci, pipeline) in pipelines.iter().enumerate() {
            if ci > 0 {
                // Orders the previous chunk's writes before this chunk's accumulation.
                let compute = vk::PipelineStageFlags::COMPUTE_SHADER;
                let read_write = vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE;
                memory_barrier(raw, cmd, (compute, vk::AccessFlags::SHADER_WRITE), (compute, read_write));
            }
            // SAFETY: pipeline of this device, compatible with the layout the set uses.
            unsafe { raw.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::COMPUTE, *pipeline) };
            let ci64 = ci as u64;
            let offsets = [
                (ci64 * packed.point_stride) as u32,
                (ci64 * packed.dir_stride) as u32,
                (ci64 * packed.spot_stride) as u32,
            ];
            // SAFETY: the set matches the layout; the dynamic offsets stay within the light buffers
            // (pack_lights sized them for every chunk).
            unsafe {
                raw.cmd_bind_descriptor_sets(
                    cmd,
                    vk::PipelineBindPoint::COMPUTE,
                    self.kernels.layout.raw(),
                    0,
                    &[set],
                    &offsets,
                )
            };
            for (si, s) in slices.iter().enumerate() {
                let push = s.push(scene.materials.len() as u32 - 1, plan.chunks[ci].points.clone(), epsilon);
                // SAFETY: KERNEL_PUSH_BYTES, the layout's whole push-constant range.
                unsafe {
                    raw.cmd_push_constants(
                        cmd,
                        self.kernels.layout.raw(),
                        vk::ShaderStageFlags::COMPUTE,
                        0,
                        bytemuck::bytes_of(&push),
                    )
                };
                if let Some(pre) = tail_prepass {
                    let compute = vk::PipelineStageFlags::COMPUTE_SHADER;
                    let read_write = vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE;
                    if ci > 0 || si > 0 {
                        // The previous dispatch's reads of the tail records before this prepass rewrites them.
                        memory_barrier(raw, cmd, (compute, read_write), (compute, read_write));
                    }
                    // SAFETY: pipeline of this device with the same layout (the bound set stays valid).
                    unsafe { raw.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::COMPUTE, pre) };
                    let [gx, gy] = s.supertile_groups();
                    // SAFETY: at most the slice's own workgroup counts, within the device limit.
                    unsafe { raw.cmd_dispatch(cmd, gx, gy, 1) };
                    info.dispatches += 1;
                    memory_barrier(raw, cmd, (compute, vk::AccessFlags::SHADER_WRITE), (compute, read_write));
                    // SAFETY: as for the chunk's pipeline above.
                    unsafe { raw.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::COMPUTE, *pipeline) };
                }
                // SAFETY: counts are within maxComputeWorkGroupCount (dispatch_slices guarantees it).
                unsafe { raw.cmd_dispatch(cmd, s.groups[0], s.groups[1], 1) };
                info.dispatches += 1;
            }
        }
        Ok(info)
    }
}

/// What `record` can check of a frame's bindings before it records anything: the kinds against the
/// pass's, the encoding's buffers, 32-bit indexing, the G-buffer images' layout, the row stride and the
/// output range against the device's limits. Pure, so it is tested without a device.
fn check_bindings(desc: &LightingPassDesc, limits: &DeviceLimits, inputs: &FrameInputs<'_>) -> Result<()> {
    let ok_in = matches!(
        (desc.input, &inputs.gbuffer),
        (InputKind::Buffers(_), GBufferInput::Buffers { .. })
            | (InputKind::Images, GBufferInput::Images { .. })
    );
    let ok_out = matches!(
        (desc.output, &inputs.output),
        (OutputKind::Buffer, OutputTarget::Buffer(_)) | (OutputKind::Image, OutputTarget::Image(_))
    );
    if !ok_in || !ok_out {
        return Err(Error::Usage(format!(
            "the frame's G-buffer/output kinds do not match the pass ({:?} -> {:?})",
            desc.input, desc.output
        )));
    }
    if let (InputKind::Buffers(e), GBufferInput::Buffers { normal, .. }) = (desc.input, &inputs.gbuffer) {
        if (e == BufferEncoding::DepthOct) != normal.is_none() {
            return Err(Error::Usage(format!(
                "the {} encoding {} a normal buffer",
                e.name(),
                if e == BufferEncoding::DepthOct { "takes no" } else { "needs" }
            )));
        }
        if e == BufferEncoding::DepthOct && inputs.inv_view_proj.is_none() {
            return Err(Error::Usage("the depth encoding needs inv_view_proj".into()));
        }
    }
    // The kernels index with 32-bit integers: the region's last element and pixel must fit.
    let last_element = inputs.base_index as u64
        + (inputs.extent[1] as u64 - 1) * inputs.row_stride as u64
        + inputs.extent[0] as u64;
    let far_corner = (inputs.origin[0] as u64 + inputs.extent[0] as u64)
        .max(inputs.origin[1] as u64 + inputs.extent[1] as u64);
    if last_element > u32::MAX as u64 || far_corner > u32::MAX as u64 {
        return Err(Error::Limit {
            what: "the region's last buffer element or pixel coordinate".into(),
            value: last_element.max(far_corner),
            limit: u32::MAX as u64,
            hint: " (the kernels index with 32-bit integers); shade it in bands".into(),
        });
    }
    // Texel buffers are indexed with a signed int, and no view holds more than maxTexelBufferElements.
    if matches!(inputs.gbuffer, GBufferInput::Buffers { .. }) {
        let limit = limits.max_texel_elements.min(i32::MAX as u64);
        if last_element > limit {
            return Err(Error::Limit {
                what: "the region's last G-buffer texel (base_index + (height - 1) * row_stride + width)"
                    .into(),
                value: last_element,
                limit,
                hint: " (maxTexelBufferElements, and the kernels' signed texel index); shade it in bands"
                    .into(),
            });
        }
    }
    let images = matches!(inputs.gbuffer, GBufferInput::Images { .. })
        || matches!(inputs.output, OutputTarget::Image(_));
    if images && far_corner > limits.max_image_dimension as u64 {
        return Err(Error::Limit {
            what: "the region's far corner (origin + extent), in pixels,".into(),
            value: far_corner,
            limit: limits.max_image_dimension as u64,
            hint: " (maxImageDimension2D: no image holds it)".into(),
        });
    }
    if let GBufferInput::Images { layout, .. } = inputs.gbuffer {
        let readable = [
            vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL,
            vk::ImageLayout::GENERAL,
            vk::ImageLayout::READ_ONLY_OPTIMAL,
        ];
        if !readable.contains(&layout) {
            return Err(Error::Usage(format!(
                "the G-buffer images' layout {layout:?} cannot be sampled: use SHADER_READ_ONLY_OPTIMAL, \
                     GENERAL or READ_ONLY_OPTIMAL"
            )));
        }
    }
    let buffers_in = matches!(inputs.gbuffer, GBufferInput::Buffers { .. });
    let buffer_out = matches!(inputs.output, OutputTarget::Buffer(_));
    if (buffers_in || buffer_out) && inputs.row_stride < inputs.extent[0] {
        return Err(Error::Usage(format!(
            "row_stride {} is less than the region's width {}: rows would overlap",
            inputs.row_stride, inputs.extent[0]
        )));
    }
    if let OutputTarget::Buffer(out) = inputs.output {
        if out.offset % limits.storage_align.max(1) != 0 {
            return Err(Error::Usage(format!(
                "the output buffer's offset {} is not a multiple of minStorageBufferOffsetAlignment ({})",
                out.offset, limits.storage_align
            )));
        }
        if out.range == vk::WHOLE_SIZE {
            return Err(Error::Usage(
                "the output BufferRange needs its size in bytes (vk::WHOLE_SIZE is not accepted: the pass \
                     checks the region against it)"
                    .into(),
            ));
        }
        if out.range > limits.max_storage_range {
            return Err(Error::Limit {
                what: "the output buffer's range, in bytes,".into(),
                value: out.range,
                limit: limits.max_storage_range,
                hint: " (maxStorageBufferRange); shade the image in bands".into(),
            });
        }
        // The last pixel the region writes must lie inside the range.
        let element = output_element_bytes(desc.precision);
        if last_element * element > out.range {
            return Err(Error::Usage(format!(
                    "the region needs {} bytes of output buffer ({} bytes per pixel up to element {}), the range \
                     has {}",
                    last_element * element,
                    element,
                    last_element,
                    out.range
                )));
        }
    }
    Ok(())
}

/// Bytes of one output pixel in a buffer: `vec4`, or `dvec4` for [`Precision::F64`] (the f64 variant
/// keeps its result in f64).
pub fn output_element_bytes(p: Precision) -> u64 {
    if p == Precision::F64 {
        32
    } else {
        16
    }
}

/// One dispatch over a sub-rectangle of the region.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Slice {
    pub extent: [u32; 2],
    pub origin: [u32; 2],
    pub base_index: u32,
    pub row_stride: u32,
    pub groups: [u32; 2],
}

/// Bytes of one supertile record of culling's tail estimate (`TAIL_RECORD` vec4s in glsl/shade.comp).
const TAIL_RECORD_BYTES: u64 = 258 * 16;
/// Tiles per supertile side (`TAIL_SUPER`).
const TAIL_SUPER: u32 = 4;

impl Slice {
    /// The tail prepass's workgroups: one per supertile of `TAIL_SUPER` x `TAIL_SUPER` tiles.
    fn supertile_groups(&self) -> [u32; 2] {
        [self.groups[0].div_ceil(TAIL_SUPER), self.groups[1].div_ceil(TAIL_SUPER)]
    }

    /// Supertile records the slice needs.
    fn supertiles(&self) -> u64 {
        let [x, y] = self.supertile_groups();
        x as u64 * y as u64
    }

    fn push(
        &self,
        material_max: u32,
        lights: std::ops::Range<usize>,
        epsilon_bits: u32,
    ) -> layout::KernelPush {
        layout::KernelPush {
            extent: self.extent,
            origin: self.origin,
            row_stride: self.row_stride,
            base_index: self.base_index,
            material_max,
            light_base: lights.start as u32,
            light_count: lights.len() as u32,
            cull_epsilon: epsilon_bits,
        }
    }
}

/// The most workgroups one dispatch with culling's tail estimate may have, so that its supertile
/// records (one per `TAIL_SUPER` x `TAIL_SUPER` tiles of 16 x 16 pixels) fit in one storage-buffer
/// binding of `max_storage_range` bytes (maxStorageBufferRange): `max_groups` capped along y, and
/// along x too where one row of supertiles would not fit.
fn tail_slice_groups(max_groups: [u32; 3], extent: [u32; 2], max_storage_range: u64) -> [u32; 3] {
    let records = (max_storage_range / TAIL_RECORD_BYTES).max(1);
    let side = TAIL_SUPER as u64;
    let gx = (max_groups[0].min(extent[0].div_ceil(16)).max(1) as u64).min(records * side);
    let across = gx.div_ceil(side);
    let gy = (max_groups[1].max(1) as u64).min((records / across).max(1) * side);
    [gx as u32, gy as u32, max_groups[2]]
}

/// Splits the region into dispatches of at most `max_groups` workgroups of `tile` x `tile` pixels per
/// dimension.
pub(crate) fn dispatch_slices(inputs: &FrameInputs<'_>, max_groups: [u32; 3], tile: u32) -> Vec<Slice> {
    let t = tile as u64;
    let max_w = max_groups[0].max(1) as u64 * t;
    let max_h = max_groups[1].max(1) as u64 * t;
    let [w, h] = inputs.extent;
    let mut out = Vec::new();
    let mut y = 0u64;
    while y < h as u64 {
        let sh = (h as u64 - y).min(max_h);
        let mut x = 0u64;
        while x < w as u64 {
            let sw = (w as u64 - x).min(max_w);
            out.push(Slice {
                extent: [sw as u32, sh as u32],
                origin: [inputs.origin[0] + x as u32, inputs.origin[1] + y as u32],
                base_index: inputs.base_index + (y as u32) * inputs.row_stride + x as u32,
                row_stride: inputs.row_stride,
                groups: [sw.div_ceil(t) as u32, sh.div_ceil(t) as u32],
            });
            x += sw;
        }
        y += sh;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> DeviceLimits {
        DeviceLimits {
            max_workgroups: [65535; 3],
            max_storage_range: 1 << 27,
            max_uniform_range: 1 << 16,
            uniform_align: 256,
            storage_align: 64,
            max_image_dimension: 16384,
            max_texel_elements: 1 << 27,
            max_workgroup_invocations: 1024,
            timestamp_period: 1.0,
            timestamps: true,
            device_heap: 1 << 30,
            unified_memory: true,
            subgroup_arithmetic: true,
        }
    }

    #[test]
    fn bindings_are_checked_before_anything_is_recorded() {
        let scene = Scene::default();
        let v = vk::BufferView::null();
        let out = |range: u64| BufferRange { buffer: vk::Buffer::null(), offset: 0, range };
        let desc = LightingPassDesc::default(); // f32 buffers in, buffer out
        let ok = FrameInputs::buffers(0, &scene, [16, 8], v, Some(v), out(16 * 8 * 16));
        check_bindings(&desc, &limits(), &ok).expect("a consistent frame");
        let err =
            |inputs: &FrameInputs<'_>| check_bindings(&desc, &limits(), inputs).unwrap_err().to_string();
        // One byte short of the last pixel.
        let e = err(&FrameInputs { output: OutputTarget::Buffer(out(16 * 8 * 16 - 1)), ..ok });
        assert!(e.contains("needs 2048 bytes"), "{e}");
        let e = err(&FrameInputs { output: OutputTarget::Buffer(out(vk::WHOLE_SIZE)), ..ok });
        assert!(e.contains("WHOLE_SIZE"), "{e}");
        let e = err(&FrameInputs { output: OutputTarget::Buffer(out(1 << 28)), ..ok });
        assert!(e.contains("maxStorageBufferRange"), "{e}");
        let misaligned = BufferRange { offset: 16, ..out(1 << 20) };
        let e = err(&FrameInputs { output: OutputTarget::Buffer(misaligned), ..ok });
        assert!(e.contains("minStorageBufferOffsetAlignment"), "{e}");
        let e = err(&FrameInputs { row_stride: 15, ..ok });
        assert!(e.contains("row_stride 15"), "{e}");
        let e = err(&FrameInputs { base_index: u32::MAX - 10, ..ok });
        assert!(e.contains("32-bit"), "{e}");
        // Past maxTexelBufferElements (2^27 here), though within 32 bits.
        let e = err(&FrameInputs { base_index: 1 << 27, output: OutputTarget::Buffer(out(1 << 27)), ..ok });
        assert!(e.contains("maxTexelBufferElements"), "{e}");
        let e = err(&FrameInputs { gbuffer: GBufferInput::Buffers { position: v, normal: None }, ..ok });
        assert!(e.contains("needs a normal buffer"), "{e}");
        let images =
            GBufferInput::images(vk::ImageView::null(), vk::ImageView::null(), vk::ImageView::null());
        let e = err(&FrameInputs { gbuffer: images, ..ok });
        assert!(e.contains("do not match the pass"), "{e}");
        // An image pass: the G-buffer images' layout must be one the kernel can sample.
        let desc = LightingPassDesc { input: InputKind::Images, output: OutputKind::Image, ..desc };
        let frame = FrameInputs::images(0, &scene, [16, 8], images, vk::ImageView::null());
        check_bindings(&desc, &limits(), &frame).expect("images");
        // A region no 2D image can hold (maxImageDimension2D is 16384 here).
        let e = check_bindings(&desc, &limits(), &FrameInputs { origin: [16380, 0], ..frame })
            .unwrap_err()
            .to_string();
        assert!(e.contains("maxImageDimension2D"), "{e}");
        check_bindings(&desc, &limits(), &FrameInputs { origin: [16368, 0], ..frame })
            .expect("the last column");
        let GBufferInput::Images { position, normal, material, .. } = images else { unreachable!() };
        let moved = GBufferInput::Images {
            position,
            normal,
            material,
            layout: vk::ImageLayout::TRANSFER_DST_OPTIMAL,
        };
        let e = check_bindings(&desc, &limits(), &FrameInputs { gbuffer: moved, ..frame })
            .unwrap_err()
            .to_string();
        assert!(e.contains("cannot be sampled"), "{e}");
    }

    #[test]
    fn slices_respect_the_workgroup_limit() {
        let scene = Scene::default();
        let r = BufferRange { buffer: vk::Buffer::null(), offset: 0, range: 16 };
        let v = vk::BufferView::null();
        let inputs = FrameInputs::buffers(0, &scene, [600_000, 3], v, Some(v), r);
        let s = dispatch_slices(&inputs, [65535, 65535, 65535], 8);
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].groups[0], 65535);
        assert_eq!(s[1].origin[0], 65535 * 8);
        assert_eq!(s[1].base_index, 65535 * 8);
        assert_eq!(s[0].extent[0] + s[1].extent[0], 600_000);
        let s = dispatch_slices(&inputs, [4, 1, 1], 8);
        assert!(s.iter().all(|s| s.groups[0] <= 4 && s.groups[1] <= 1));
        let covered: u64 = s.iter().map(|s| s.extent[0] as u64 * s.extent[1] as u64).sum();
        assert_eq!(covered, 1_800_000);
    }

    #[test]
    fn tail_records_fit_one_storage_binding() {
        let scene = Scene::default();
        let r = BufferRange { buffer: vk::Buffer::null(), offset: 0, range: 16 };
        let v = vk::BufferView::null();
        // 11585^2 pixels fit 2^27 texels, but their 33124 supertile records (136.7 MB) do not fit the
        // spec's minimum maxStorageBufferRange of 2^27 bytes in one dispatch; nor does a row of a very
        // wide region under a small limit.
        for (extent, range) in [([11585, 11585], 1u64 << 27), ([600_000, 40], 1 << 20), ([64, 64], 1 << 27)] {
            let inputs = FrameInputs::buffers(0, &scene, extent, v, Some(v), r);
            let groups = tail_slice_groups([65535; 3], extent, range);
            let s = dispatch_slices(&inputs, groups, 16);
            assert!(s.iter().all(|s| s.supertiles() * TAIL_RECORD_BYTES <= range), "{extent:?}: {groups:?}");
            let covered: u64 = s.iter().map(|s| s.extent[0] as u64 * s.extent[1] as u64).sum();
            assert_eq!(covered, extent[0] as u64 * extent[1] as u64, "{extent:?}");
            // Uncapped, the first two would not fit: the cap is what makes them.
            let uncapped = dispatch_slices(&inputs, [65535; 3], 16);
            let fits = uncapped.iter().all(|s| s.supertiles() * TAIL_RECORD_BYTES <= range);
            assert_eq!(fits, extent == [64, 64], "{extent:?}");
        }
    }
}
