//! Buffers and images with their gpu-allocator memory. Each type owns its handle and frees it in `Drop`.

use std::sync::Arc;

use ash::vk;
use gpu_allocator::vulkan::{Allocation, AllocationCreateDesc, AllocationScheme};
use gpu_allocator::{AllocationError, MemoryLocation};

use super::Device;
use crate::error::{Error, Result, VkContext};

/// Where a buffer lives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Location {
    /// Device-local; written through staging unless the device has unified memory.
    Device,
    /// Host-visible, written by the host each frame (uniform data, staging).
    Upload,
    /// Host-visible and cached, read back by the host.
    Readback,
}

impl Location {
    fn memory(self) -> MemoryLocation {
        match self {
            Location::Device => MemoryLocation::GpuOnly,
            Location::Upload => MemoryLocation::CpuToGpu,
            Location::Readback => MemoryLocation::GpuToCpu,
        }
    }
}

fn map_alloc_error(e: AllocationError, what: &str, size: u64) -> Error {
    match e {
        AllocationError::OutOfMemory => Error::OutOfMemory {
            kind: "device",
            what: what.to_string(),
            detail: format!(": {} MiB requested", size.div_ceil(1 << 20)),
        },
        other => Error::Vulkan {
            what: format!("allocating {what} ({} MiB): {other}", size.div_ceil(1 << 20)),
            result: vk::Result::ERROR_OUT_OF_DEVICE_MEMORY,
        },
    }
}

/// A `VkBuffer` and its memory.
pub struct Buffer {
    allocation: Option<Allocation>,
    raw: vk::Buffer,
    size: u64,
    device: Arc<Device>,
}

impl std::fmt::Debug for Buffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Buffer").field("size", &self.size).finish_non_exhaustive()
    }
}

impl Buffer {
    /// Creates a buffer of `size` bytes. `name` labels it in validation messages and errors.
    pub fn new(
        device: &Arc<Device>,
        name: &str,
        size: u64,
        usage: vk::BufferUsageFlags,
        location: Location,
    ) -> Result<Self> {
        let size = size.max(16);
        let info =
            vk::BufferCreateInfo::default().size(size).usage(usage).sharing_mode(vk::SharingMode::EXCLUSIVE);
        // SAFETY: valid device and create info.
        let raw = unsafe { device.raw().create_buffer(&info, None) }
            .map_err(|r| Error::vk(format!("creating buffer {name} ({size} bytes)"), r))?;
        // SAFETY: `raw` was just created on this device.
        let requirements = unsafe { device.raw().get_buffer_memory_requirements(raw) };
        let allocation = device
            .allocator()
            .lock()
            .map_err(|_| Error::Usage("the allocator mutex was poisoned".into()))
            .and_then(|mut a| {
                a.allocate(&AllocationCreateDesc {
                    name,
                    requirements,
                    location: location.memory(),
                    linear: true,
                    allocation_scheme: AllocationScheme::GpuAllocatorManaged,
                })
                .map_err(|e| map_alloc_error(e, name, size))
            });
        let allocation = match allocation {
            Ok(a) => a,
            Err(e) => {
                // SAFETY: the buffer has no memory bound and no other user.
                unsafe { device.raw().destroy_buffer(raw, None) };
                return Err(e);
            }
        };
        // SAFETY: the allocation satisfies the buffer's requirements and is not bound elsewhere.
        let bound = unsafe { device.raw().bind_buffer_memory(raw, allocation.memory(), allocation.offset()) };
        let buffer = Buffer { allocation: Some(allocation), raw, size, device: device.clone() };
        bound.vk_context("vkBindBufferMemory")?;
        device.set_name(raw, name);
        Ok(buffer)
    }

    /// The handle.
    pub fn raw(&self) -> vk::Buffer {
        self.raw
    }

    /// Size in bytes.
    pub fn size(&self) -> u64 {
        self.size
    }

    /// The mapped bytes, if the buffer is host visible.
    pub fn mapped(&self) -> Option<&[u8]> {
        self.allocation.as_ref()?.mapped_slice()
    }

    /// The mapped bytes for writing, if the buffer is host visible.
    pub fn mapped_mut(&mut self) -> Option<&mut [u8]> {
        self.allocation.as_mut()?.mapped_slice_mut()
    }

    /// Copies `data` into the mapped buffer at `offset`.
    pub fn write(&mut self, offset: u64, data: &[u8]) -> Result<()> {
        let size = self.size;
        let dst = self
            .mapped_mut()
            .ok_or_else(|| Error::Usage("write to a buffer that is not host visible".into()))?;
        let start = offset as usize;
        let end = start.checked_add(data.len()).filter(|&e| e as u64 <= size).ok_or_else(|| {
            Error::Usage(format!("write of {} bytes at {offset} past a {size}-byte buffer", data.len()))
        })?;
        dst[start..end].copy_from_slice(data);
        Ok(())
    }
}

impl Drop for Buffer {
    fn drop(&mut self) {
        if self.device.check_usable().is_err() {
            return; // a failed wait left work pending that may use it (Device::check_usable): leak it
        }
        // SAFETY: the owner guarantees the GPU no longer uses the buffer (work is waited on before
        // resources are dropped).
        unsafe { self.device.raw().destroy_buffer(self.raw, None) };
        if let Some(allocation) = self.allocation.take() {
            if let Ok(mut a) = self.device.allocator().lock() {
                let _ = a.free(allocation);
            }
        }
    }
}

/// A 2D `VkImage` with its memory and one view.
pub struct Image {
    allocation: Option<Allocation>,
    view: vk::ImageView,
    raw: vk::Image,
    format: vk::Format,
    extent: vk::Extent2D,
    device: Arc<Device>,
}

impl Image {
    /// Creates a device-local 2D image with one mip level and a full view.
    pub fn new(
        device: &Arc<Device>,
        name: &str,
        format: vk::Format,
        extent: vk::Extent2D,
        usage: vk::ImageUsageFlags,
        aspect: vk::ImageAspectFlags,
    ) -> Result<Self> {
        let info = vk::ImageCreateInfo::default()
            .image_type(vk::ImageType::TYPE_2D)
            .format(format)
            .extent(vk::Extent3D { width: extent.width, height: extent.height, depth: 1 })
            .mip_levels(1)
            .array_layers(1)
            .samples(vk::SampleCountFlags::TYPE_1)
            .tiling(vk::ImageTiling::OPTIMAL)
            .usage(usage)
            .sharing_mode(vk::SharingMode::EXCLUSIVE)
            .initial_layout(vk::ImageLayout::UNDEFINED);
        // SAFETY: valid device and create info.
        let raw = unsafe { device.raw().create_image(&info, None) }.map_err(|r| {
            Error::vk(format!("creating image {name} ({}x{})", extent.width, extent.height), r)
        })?;
        // SAFETY: `raw` was just created on this device.
        let requirements = unsafe { device.raw().get_image_memory_requirements(raw) };
        let allocation = device
            .allocator()
            .lock()
            .map_err(|_| Error::Usage("the allocator mutex was poisoned".into()))
            .and_then(|mut a| {
                a.allocate(&AllocationCreateDesc {
                    name,
                    requirements,
                    location: MemoryLocation::GpuOnly,
                    linear: false,
                    allocation_scheme: AllocationScheme::GpuAllocatorManaged,
                })
                .map_err(|e| map_alloc_error(e, name, requirements.size))
            });
        let allocation = match allocation {
            Ok(a) => a,
            Err(e) => {
                // SAFETY: no memory bound, no other user.
                unsafe { device.raw().destroy_image(raw, None) };
                return Err(e);
            }
        };
        let mut image = Image {
            allocation: Some(allocation),
            view: vk::ImageView::null(),
            raw,
            format,
            extent,
            device: device.clone(),
        };
        if let Some(a) = image.allocation.as_ref() {
            // SAFETY: the allocation satisfies the image's requirements and is not bound elsewhere.
            unsafe { device.raw().bind_image_memory(raw, a.memory(), a.offset()) }
                .vk_context("vkBindImageMemory")?;
        }
        let view_info = vk::ImageViewCreateInfo::default()
            .image(raw)
            .view_type(vk::ImageViewType::TYPE_2D)
            .format(format)
            .subresource_range(vk::ImageSubresourceRange {
                aspect_mask: aspect,
                base_mip_level: 0,
                level_count: 1,
                base_array_layer: 0,
                layer_count: 1,
            });
        // SAFETY: the image is bound to memory; the view covers its only subresource.
        image.view =
            unsafe { device.raw().create_image_view(&view_info, None) }.vk_context("vkCreateImageView")?;
        device.set_name(raw, name);
        device.set_name(image.view, name);
        Ok(image)
    }

    /// The image handle.
    pub fn raw(&self) -> vk::Image {
        self.raw
    }

    /// The full view.
    pub fn view(&self) -> vk::ImageView {
        self.view
    }

    /// Format.
    pub fn format(&self) -> vk::Format {
        self.format
    }

    /// Size.
    pub fn extent(&self) -> vk::Extent2D {
        self.extent
    }
}

impl Drop for Image {
    fn drop(&mut self) {
        if self.device.check_usable().is_err() {
            return; // a failed wait left work pending that may use it (Device::check_usable): leak it
        }
        if self.view != vk::ImageView::null() {
            // SAFETY: the GPU no longer uses the view (the owner waited for its work).
            unsafe { self.device.raw().destroy_image_view(self.view, None) };
        }
        // SAFETY: the GPU no longer uses the image, and its only view was destroyed above.
        unsafe { self.device.raw().destroy_image(self.raw, None) };
        if let Some(allocation) = self.allocation.take() {
            if let Ok(mut a) = self.device.allocator().lock() {
                let _ = a.free(allocation);
            }
        }
    }
}

/// A `VkBufferView`: a typed texel view of (part of) a buffer, for `samplerBuffer` reads.
pub struct TexelView {
    raw: vk::BufferView,
    device: Arc<Device>,
}

impl TexelView {
    /// Creates a view of `range` bytes of `buffer` at `offset`, interpreted as `format`. The buffer
    /// needs `UNIFORM_TEXEL_BUFFER` usage.
    pub fn new(
        device: &Arc<Device>,
        name: &str,
        buffer: vk::Buffer,
        format: vk::Format,
        offset: u64,
        range: u64,
    ) -> Result<Self> {
        let info =
            vk::BufferViewCreateInfo::default().buffer(buffer).format(format).offset(offset).range(range);
        // SAFETY: `buffer` is a live buffer of this device with texel-buffer usage (caller contract).
        let raw = unsafe { device.raw().create_buffer_view(&info, None) }
            .map_err(|r| Error::vk(format!("creating texel view {name}"), r))?;
        device.set_name(raw, name);
        Ok(TexelView { raw, device: device.clone() })
    }

    /// The handle.
    pub fn raw(&self) -> vk::BufferView {
        self.raw
    }
}

impl Drop for TexelView {
    fn drop(&mut self) {
        if self.device.check_usable().is_err() {
            return; // a failed wait left work pending that may use it (Device::check_usable): leak it
        }
        // SAFETY: the owner guarantees no pending command buffer uses the view.
        unsafe { self.device.raw().destroy_buffer_view(self.raw, None) };
    }
}
