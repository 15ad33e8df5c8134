//! Command pools and buffers for the self-contained path, and timestamp query pools.

use std::sync::Arc;

use ash::vk;

use super::Device;
use crate::error::{Result, VkContext};

/// A command pool with one primary command buffer, reset and re-recorded for each submission.
pub struct Commands {
    cmd: vk::CommandBuffer,
    pool: vk::CommandPool,
    device: Arc<Device>,
}

impl Commands {
    /// Creates the pool on the device's queue family.
    pub fn new(device: &Arc<Device>, name: &str) -> Result<Self> {
        let info = vk::CommandPoolCreateInfo::default()
            .queue_family_index(device.queue_family())
            .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
        // SAFETY: valid device and create info.
        let pool =
            unsafe { device.raw().create_command_pool(&info, None) }.vk_context("vkCreateCommandPool")?;
        let alloc = vk::CommandBufferAllocateInfo::default()
            .command_pool(pool)
            .level(vk::CommandBufferLevel::PRIMARY)
            .command_buffer_count(1);
        // SAFETY: `pool` was just created.
        let cmd = match unsafe { device.raw().allocate_command_buffers(&alloc) } {
            Ok(v) => v[0],
            Err(r) => {
                // SAFETY: the pool has no command buffers in use.
                unsafe { device.raw().destroy_command_pool(pool, None) };
                return Err(crate::Error::vk("vkAllocateCommandBuffers", r));
            }
        };
        device.set_name(pool, name);
        device.set_name(cmd, name);
        Ok(Commands { cmd, pool, device: device.clone() })
    }

    /// Resets the command buffer and begins one-time recording.
    pub fn begin(&mut self) -> Result<vk::CommandBuffer> {
        // A failed wait that left work pending makes the device refuse this (the buffer may be pending).
        self.device.check_usable()?;
        // SAFETY: the previous submission was waited on (submit_and_wait), so the buffer is not pending.
        unsafe { self.device.raw().reset_command_buffer(self.cmd, vk::CommandBufferResetFlags::empty()) }
            .vk_context("vkResetCommandBuffer")?;
        let info = vk::CommandBufferBeginInfo::default().flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
        // SAFETY: the buffer is in the initial state after the reset.
        unsafe { self.device.raw().begin_command_buffer(self.cmd, &info) }
            .vk_context("vkBeginCommandBuffer")?;
        Ok(self.cmd)
    }

    /// Ends recording, submits on the device's queue and waits.
    pub fn submit_and_wait(&mut self, what: &str) -> Result<()> {
        // SAFETY: the buffer is recording (begin was called).
        unsafe { self.device.raw().end_command_buffer(self.cmd) }.vk_context("vkEndCommandBuffer")?;
        self.device.submit_and_wait(self.cmd, what)
    }
}

impl Drop for Commands {
    fn drop(&mut self) {
        if self.device.check_usable().is_err() {
            return; // a submission may still be pending (see Device::check_usable): leak the pool
        }
        // SAFETY: submissions are always waited on, so nothing is pending; destroying the pool frees
        // its command buffer.
        unsafe { self.device.raw().destroy_command_pool(self.pool, None) };
    }
}

/// A pool of timestamp queries.
pub struct Timestamps {
    pool: vk::QueryPool,
    count: u32,
    device: Arc<Device>,
}

impl Timestamps {
    /// Creates `count` timestamp queries, or `None` when the queue family cannot write timestamps.
    pub fn new(device: &Arc<Device>, count: u32) -> Result<Option<Self>> {
        if !device.info().limits.timestamps {
            return Ok(None);
        }
        let info = vk::QueryPoolCreateInfo::default().query_type(vk::QueryType::TIMESTAMP).query_count(count);
        // SAFETY: valid device and create info.
        let pool = unsafe { device.raw().create_query_pool(&info, None) }.vk_context("vkCreateQueryPool")?;
        device.set_name(pool, "vkphong timestamps");
        Ok(Some(Timestamps { pool, count, device: device.clone() }))
    }

    /// Records a reset of every query.
    pub fn reset(&self, cmd: vk::CommandBuffer) {
        // SAFETY: `cmd` is recording; the pool belongs to this device.
        unsafe { self.device.raw().cmd_reset_query_pool(cmd, self.pool, 0, self.count) };
    }

    /// Records a timestamp after all earlier commands finished (bottom of pipe).
    pub fn write(&self, cmd: vk::CommandBuffer, index: u32) {
        // SAFETY: `cmd` is recording; `index` < count (checked by the callers' fixed layout).
        unsafe {
            self.device.raw().cmd_write_timestamp(
                cmd,
                vk::PipelineStageFlags::BOTTOM_OF_PIPE,
                self.pool,
                index,
            )
        };
    }

    /// Reads the first `n` timestamps in nanoseconds (waits for them).
    pub fn read_ns(&self, n: u32) -> Result<Vec<f64>> {
        let mut ticks = vec![0u64; n as usize];
        // SAFETY: the queries were written by a submission that was waited on.
        unsafe {
            self.device.raw().get_query_pool_results(
                self.pool,
                0,
                &mut ticks,
                vk::QueryResultFlags::TYPE_64 | vk::QueryResultFlags::WAIT,
            )
        }
        .vk_context("vkGetQueryPoolResults")?;
        let period = self.device.info().limits.timestamp_period;
        Ok(ticks.iter().map(|&t| t as f64 * period).collect())
    }
}

impl Drop for Timestamps {
    fn drop(&mut self) {
        if self.device.check_usable().is_err() {
            return; // a failed wait left work pending that may use it (Device::check_usable): leak it
        }
        // SAFETY: no submission using the pool is pending.
        unsafe { self.device.raw().destroy_query_pool(self.pool, None) };
    }
}

/// Records one global memory barrier: everything `src` (stage, access) did before it is made available
/// to and ordered before what `dst` (stage, access) does after it. `cmd` must be recording on `raw`.
pub fn memory_barrier(
    raw: &ash::Device,
    cmd: vk::CommandBuffer,
    src: (vk::PipelineStageFlags, vk::AccessFlags),
    dst: (vk::PipelineStageFlags, vk::AccessFlags),
) {
    let b = [vk::MemoryBarrier::default().src_access_mask(src.1).dst_access_mask(dst.1)];
    // SAFETY: `cmd` is recording on `raw` (caller contract); a global memory barrier has no handles.
    unsafe { raw.cmd_pipeline_barrier(cmd, src.0, dst.0, vk::DependencyFlags::empty(), &b, &[], &[]) };
}
