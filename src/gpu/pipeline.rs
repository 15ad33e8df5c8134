//! Shader modules, compute pipelines with specialisation constants, and the on-disk pipeline cache.

use std::path::PathBuf;
use std::sync::Arc;

use ash::vk;

use super::Device;
use crate::error::{Error, Result, VkContext};

/// A `VkShaderModule`.
pub struct ShaderModule {
    raw: vk::ShaderModule,
    device: Arc<Device>,
}

impl ShaderModule {
    /// Creates a module from embedded SPIR-V bytes.
    pub fn new(device: &Arc<Device>, name: &str, spirv: &[u8]) -> Result<Self> {
        let words = ash::util::read_spv(&mut std::io::Cursor::new(spirv))
            .map_err(|e| Error::Usage(format!("shader {name}: invalid SPIR-V: {e}")))?;
        let info = vk::ShaderModuleCreateInfo::default().code(&words);
        // SAFETY: `words` is SPIR-V produced and validated at build time.
        let raw = unsafe { device.raw().create_shader_module(&info, None) }
            .map_err(|r| Error::vk(format!("creating shader module {name}"), r))?;
        device.set_name(raw, name);
        Ok(ShaderModule { raw, device: device.clone() })
    }

    /// The handle.
    pub fn raw(&self) -> vk::ShaderModule {
        self.raw
    }
}

impl Drop for ShaderModule {
    fn drop(&mut self) {
        // SAFETY: pipelines created from the module do not need it any more.
        unsafe { self.device.raw().destroy_shader_module(self.raw, None) };
    }
}

/// Defines an owner of one Vulkan handle: `raw()` gives the handle, `Drop` destroys it.
macro_rules! owned_handle {
    ($(#[$doc:meta])* $name:ident, $raw:ty, $destroy:ident) => {
        $(#[$doc])*
        pub struct $name {
            raw: $raw,
            device: Arc<Device>,
        }

        impl $name {
            /// The handle.
            pub fn raw(&self) -> $raw {
                self.raw
            }

            /// Takes ownership of what a create call returned (naming it), or maps its failure to the
            /// error naming `call` and `name`.
            fn adopt(
                device: &Arc<Device>,
                name: &str,
                call: &str,
                created: std::result::Result<$raw, vk::Result>,
            ) -> Result<Self> {
                let raw = created.map_err(|r| Error::vk(format!("{call} ({name})"), r))?;
                device.set_name(raw, name);
                Ok($name { raw, device: device.clone() })
            }
        }

        impl Drop for $name {
            fn drop(&mut self) {
                if self.device.check_usable().is_err() {
                    return; // a failed wait left work pending that may use it: leak it
                }
                // SAFETY: the handle was created on this device and is destroyed once, here; its owner
                // keeps the drop rule in the type's docs.
                unsafe { self.device.raw().$destroy(self.raw, None) };
            }
        }
    };
}

owned_handle!(
    /// A `VkDescriptorSetLayout`. Drop it when no descriptor set of it is being allocated or written;
    /// its immutable samplers must outlive it.
    DescriptorSetLayout,
    vk::DescriptorSetLayout,
    destroy_descriptor_set_layout
);
owned_handle!(
    /// A `VkPipelineLayout`. Drop it when no command buffer using it is recording.
    PipelineLayout,
    vk::PipelineLayout,
    destroy_pipeline_layout
);
owned_handle!(
    /// A `VkSampler`. Drop it when no pending command buffer and no live set layout uses it.
    Sampler,
    vk::Sampler,
    destroy_sampler
);
owned_handle!(
    /// A `VkDescriptorPool` (destroying it frees its sets). Drop it when no pending command buffer
    /// uses a set of the pool.
    DescriptorPool,
    vk::DescriptorPool,
    destroy_descriptor_pool
);

owned_handle!(
    /// A `VkRenderPass`. Drop it after the framebuffers and pipelines made for it.
    RenderPass,
    vk::RenderPass,
    destroy_render_pass
);
owned_handle!(
    /// A `VkFramebuffer`. Drop it when no pending command buffer uses it, before its image views.
    Framebuffer,
    vk::Framebuffer,
    destroy_framebuffer
);
owned_handle!(
    /// A graphics `VkPipeline`. Drop it when no pending command buffer uses it.
    GraphicsPipeline,
    vk::Pipeline,
    destroy_pipeline
);

impl RenderPass {
    /// Creates a render pass.
    pub fn new(device: &Arc<Device>, name: &str, info: &vk::RenderPassCreateInfo<'_>) -> Result<Self> {
        // SAFETY: valid device; the info's attachment, subpass and dependency arrays are live.
        let created = unsafe { device.raw().create_render_pass(info, None) };
        Self::adopt(device, name, "vkCreateRenderPass", created)
    }
}

impl Framebuffer {
    /// Creates a framebuffer.
    pub fn new(device: &Arc<Device>, name: &str, info: &vk::FramebufferCreateInfo<'_>) -> Result<Self> {
        // SAFETY: valid device; the caller's views match the render pass's attachments.
        let created = unsafe { device.raw().create_framebuffer(info, None) };
        Self::adopt(device, name, "vkCreateFramebuffer", created)
    }
}

impl GraphicsPipeline {
    /// Creates one graphics pipeline (no pipeline cache).
    pub fn new(device: &Arc<Device>, name: &str, info: &vk::GraphicsPipelineCreateInfo<'_>) -> Result<Self> {
        // SAFETY: every object the info references belongs to this device and outlives the call.
        let created = unsafe {
            device.raw().create_graphics_pipelines(
                vk::PipelineCache::null(),
                std::slice::from_ref(info),
                None,
            )
        };
        Self::adopt(device, name, "vkCreateGraphicsPipelines", created.map(|p| p[0]).map_err(|(_, r)| r))
    }
}

impl DescriptorSetLayout {
    /// Creates a set layout.
    pub fn new(
        device: &Arc<Device>,
        name: &str,
        info: &vk::DescriptorSetLayoutCreateInfo<'_>,
    ) -> Result<Self> {
        // SAFETY: valid device; the info's pointers (bindings, immutable samplers) are live.
        let created = unsafe { device.raw().create_descriptor_set_layout(info, None) };
        Self::adopt(device, name, "vkCreateDescriptorSetLayout", created)
    }
}

impl PipelineLayout {
    /// Creates a pipeline layout of `set_layouts` with one push-constant range of `push_bytes` bytes
    /// (none if 0) visible to `stages`.
    pub fn new(
        device: &Arc<Device>,
        name: &str,
        set_layouts: &[vk::DescriptorSetLayout],
        stages: vk::ShaderStageFlags,
        push_bytes: u32,
    ) -> Result<Self> {
        let push = [vk::PushConstantRange::default().stage_flags(stages).size(push_bytes)];
        let push: &[vk::PushConstantRange] = if push_bytes == 0 { &[] } else { &push };
        let info =
            vk::PipelineLayoutCreateInfo::default().set_layouts(set_layouts).push_constant_ranges(push);
        // SAFETY: valid device; the set layouts are live.
        let created = unsafe { device.raw().create_pipeline_layout(&info, None) };
        Self::adopt(device, name, "vkCreatePipelineLayout", created)
    }
}

impl Sampler {
    /// Creates a sampler.
    pub fn new(device: &Arc<Device>, name: &str, info: &vk::SamplerCreateInfo<'_>) -> Result<Self> {
        // SAFETY: valid device and create info.
        let created = unsafe { device.raw().create_sampler(info, None) };
        Self::adopt(device, name, "vkCreateSampler", created)
    }
}

impl DescriptorPool {
    /// Creates a pool.
    pub fn new(device: &Arc<Device>, name: &str, info: &vk::DescriptorPoolCreateInfo<'_>) -> Result<Self> {
        // SAFETY: valid device and create info.
        let created = unsafe { device.raw().create_descriptor_pool(info, None) };
        Self::adopt(device, name, "vkCreateDescriptorPool", created)
    }
}

/// Specialisation-constant values, all 32-bit (ints, uints and bools alike).
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash)]
pub struct SpecData {
    entries: Vec<(u32, u32)>,
}

impl SpecData {
    /// Sets constant `id` to `value`.
    pub fn set(mut self, id: u32, value: u32) -> Self {
        self.entries.retain(|(i, _)| *i != id);
        self.entries.push((id, value));
        self
    }

    /// Adds constants whose ids are not set yet (a caller's block of distinct ids, such as baked
    /// light data), without the per-entry search of [`SpecData::set`].
    pub fn extend(mut self, entries: &[(u32, u32)]) -> Self {
        debug_assert!(entries.iter().all(|(id, _)| self.entries.iter().all(|(i, _)| i != id)));
        debug_assert!(entries.windows(2).all(|w| w[0].0 < w[1].0), "ids ascending and distinct");
        self.entries.extend_from_slice(entries);
        self
    }

    /// Sets a boolean constant.
    pub fn set_bool(self, id: u32, value: bool) -> Self {
        self.set(id, value as u32)
    }

    /// The (id, value) pairs.
    pub fn entries(&self) -> &[(u32, u32)] {
        &self.entries
    }
}

/// A `VkPipelineCache`, loaded from and saved to disk so that later runs skip driver compilation where
/// the driver supports it.
pub struct PipelineCache {
    raw: vk::PipelineCache,
    path: Option<PathBuf>,
    device: Arc<Device>,
}

fn cache_dir() -> Option<PathBuf> {
    // An empty VKPHONG_CACHE_DIR counts as unset; XDG_CACHE_HOME and HOME count only when absolute (the
    // XDG rule), so that no cache lands in whatever the current folder is.
    let var = |name: &str| std::env::var_os(name).filter(|v| !v.is_empty()).map(PathBuf::from);
    if let Some(d) = var("VKPHONG_CACHE_DIR") {
        return Some(d);
    }
    if let Some(d) = var("XDG_CACHE_HOME").filter(|d| d.is_absolute()) {
        return Some(d.join("vkphong"));
    }
    var("HOME").filter(|h| h.is_absolute()).map(|h| h.join(".cache").join("vkphong"))
}

impl PipelineCache {
    /// Opens the cache for this device. With `persistent`, existing data is loaded from the cache
    /// directory (`VKPHONG_CACHE_DIR`, else `$XDG_CACHE_HOME/vkphong`, else `~/.cache/vkphong`) when
    /// its header matches the device.
    pub fn new(device: &Arc<Device>, persistent: bool) -> Result<Self> {
        // SAFETY: valid handles.
        let props = unsafe { device.instance().get_physical_device_properties(device.physical()) };
        let uuid: String = props.pipeline_cache_uuid.iter().map(|b| format!("{b:02x}")).collect();
        let path = persistent
            .then(cache_dir)
            .flatten()
            .map(|d| d.join(format!("pipelines-{:04x}-{:04x}-{uuid}.bin", props.vendor_id, props.device_id)));
        // Only a regular file: a pipe or device there would block or never end.
        let mut initial = path
            .as_ref()
            .filter(|p| std::fs::metadata(p).is_ok_and(|m| m.is_file()))
            .and_then(|p| std::fs::read(p).ok())
            .unwrap_or_default();
        // Header (Vulkan spec, "Pipeline Cache Header"): length, version, vendor, device, uuid.
        let header_ok = initial.len() >= 32 && {
            let u32_at =
                |o: usize| u32::from_le_bytes([initial[o], initial[o + 1], initial[o + 2], initial[o + 3]]);
            u32_at(0) >= 32
                && u32_at(0) as usize <= initial.len()
                && u32_at(4) == 1
                && u32_at(8) == props.vendor_id
                && u32_at(12) == props.device_id
                && initial[16..32] == props.pipeline_cache_uuid
        };
        if !header_ok {
            initial.clear();
        }
        let info = vk::PipelineCacheCreateInfo::default().initial_data(&initial);
        // SAFETY: the initial data is a whole file that `save` wrote from vkGetPipelineCacheData (each
        // write goes to a temporary file of its own, then is renamed into place), and its header was
        // checked against this device.
        let raw =
            unsafe { device.raw().create_pipeline_cache(&info, None) }.vk_context("vkCreatePipelineCache")?;
        device.set_name(raw, "vkphong pipeline cache");
        Ok(PipelineCache { raw, path, device: device.clone() })
    }

    /// The handle.
    pub fn raw(&self) -> vk::PipelineCache {
        self.raw
    }

    /// Writes the cache to disk (atomically: temporary file, then rename). Errors are ignored: the cache
    /// is an optimisation.
    pub fn save(&self) {
        let Some(path) = &self.path else { return };
        // SAFETY: valid cache.
        let Ok(data) = (unsafe { self.device.raw().get_pipeline_cache_data(self.raw) }) else {
            return;
        };
        if let Some(dir) = path.parent() {
            let _ = std::fs::create_dir_all(dir);
        }
        let _ = crate::io::write_atomic(path, &data);
    }
}

impl Drop for PipelineCache {
    fn drop(&mut self) {
        self.save();
        // SAFETY: no pipeline creation is in flight.
        unsafe { self.device.raw().destroy_pipeline_cache(self.raw, None) };
    }
}

/// A compute pipeline.
pub struct ComputePipeline {
    raw: vk::Pipeline,
    device: Arc<Device>,
}

impl ComputePipeline {
    /// Creates a compute pipeline from `module`'s `main` with the given specialisation constants.
    pub fn new(
        device: &Arc<Device>,
        name: &str,
        module: &ShaderModule,
        layout: vk::PipelineLayout,
        spec: &SpecData,
        cache: Option<&PipelineCache>,
    ) -> Result<Self> {
        let entries: Vec<vk::SpecializationMapEntry> = spec
            .entries()
            .iter()
            .enumerate()
            .map(|(i, (id, _))| vk::SpecializationMapEntry {
                constant_id: *id,
                offset: (i * 4) as u32,
                size: 4,
            })
            .collect();
        let data: Vec<u8> = spec.entries().iter().flat_map(|(_, v)| v.to_le_bytes()).collect();
        let spec_info = vk::SpecializationInfo::default().map_entries(&entries).data(&data);
        let stage = vk::PipelineShaderStageCreateInfo::default()
            .stage(vk::ShaderStageFlags::COMPUTE)
            .module(module.raw())
            .name(c"main")
            .specialization_info(&spec_info);
        let info = [vk::ComputePipelineCreateInfo::default().stage(stage).layout(layout)];
        let cache = cache.map_or(vk::PipelineCache::null(), |c| c.raw());
        // SAFETY: module, layout and cache belong to this device; the info points at live locals.
        let raw = unsafe { device.raw().create_compute_pipelines(cache, &info, None) }
            .map_err(|(_, r)| Error::vk(format!("creating compute pipeline {name}"), r))?[0];
        device.set_name(raw, name);
        Ok(ComputePipeline { raw, device: device.clone() })
    }

    /// The handle.
    pub fn raw(&self) -> vk::Pipeline {
        self.raw
    }
}

impl Drop for ComputePipeline {
    fn drop(&mut self) {
        if self.device.check_usable().is_err() {
            return; // a failed wait left work pending that may use it (Device::check_usable): leak it
        }
        // SAFETY: the owner guarantees no command buffer using the pipeline is pending.
        unsafe { self.device.raw().destroy_pipeline(self.raw, None) };
    }
}
