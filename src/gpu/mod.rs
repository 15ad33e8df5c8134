//! Vulkan plumbing: the device and its allocator, buffers and images, pipelines, command submission.

mod commands;
mod context;
mod memory;
mod pipeline;

pub(crate) use commands::{memory_barrier, Commands, Timestamps};
pub use context::{
    list_devices, required_device_features, validation_message_count, Device, DeviceInfo, DeviceKind,
    DeviceLimits, DeviceOptions, EnabledFeatures, RequiredDeviceFeatures, ValidationLog,
};
pub(crate) use memory::TexelView;
pub use memory::{Buffer, Image, Location};
pub(crate) use pipeline::{
    ComputePipeline, DescriptorPool, DescriptorSetLayout, Framebuffer, GraphicsPipeline, PipelineCache,
    PipelineLayout, RenderPass, Sampler, ShaderModule, SpecData,
};
