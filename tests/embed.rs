//! The embedding API on a host-created device: every test builds its own instance and device with ash
//! (validation and synchronisation validation on, a messenger recording warnings and errors), shares
//! its gpu-allocator with vkphong, records `LightingPass` into its own command buffers, submits on its
//! own queue, and ends with zero validation messages, vkDestroyDevice's object tracking included.
//!
//! Covered: embedded output bit-identical to the self-contained `Engine`; two frames in flight with
//! different lights in one or two command buffers; a missing feature reported as
//! `Error::MissingFeature`; no leaks when passes are dropped while the host device lives (and no
//! resident-memory growth over 1000 passes); `Send` and two passes in one command buffer.

mod common;

use std::ffi::{c_void, CStr};
use std::sync::{Arc, Mutex, MutexGuard};

use ash::vk;
use gpu_allocator::vulkan::{
    Allocation, AllocationCreateDesc, AllocationScheme, Allocator, AllocatorCreateDesc,
};
use gpu_allocator::MemoryLocation;
use vkphong::gpu::EnabledFeatures;
use vkphong::shade::layout::{self, BufferEncoding};
use vkphong::shade::{
    BufferRange, Epsilon, GBufferInput, InputKind, LightingPassDesc, OutputKind, OutputTarget, RecordInfo,
};
use vkphong::{Engine, FrameInputs, GBuffer, LightingPass, Precision, Scene, ShadeOptions};

/// The accuracy bar of f32 against the f64 reference (relative to max(|ref|, 1)).
const TOL: f64 = 1.0 / 65536.0;

const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// Tests of this file run one at a time: the resident-memory test reads the whole process's VmRSS,
/// which other tests' devices would disturb.
fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

// ---------------------------------------------------------------------------------------------------
// The host: what an embedding renderer owns.
// ---------------------------------------------------------------------------------------------------

/// Collects validation warnings and errors (and prints them).
///
/// # Safety
/// Called by the layer with valid callback data; `user` is the `Mutex<Vec<String>>` of a live `Host`.
unsafe extern "system" fn record_message(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    _types: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    user: *mut c_void,
) -> vk::Bool32 {
    let serious =
        vk::DebugUtilsMessageSeverityFlagsEXT::WARNING | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR;
    if !severity.intersects(serious) || user.is_null() {
        return vk::FALSE;
    }
    // SAFETY: the layer passes a valid struct (or null) for the duration of the call.
    let text = unsafe { data.as_ref() }
        .filter(|d| !d.p_message.is_null())
        // SAFETY: a NUL-terminated string owned by the layer during the call.
        .map(|d| unsafe { CStr::from_ptr(d.p_message) }.to_string_lossy().into_owned())
        .unwrap_or_default();
    let msg = format!("{severity:?}: {text}");
    eprintln!("validation {msg}");
    // SAFETY: `user` is the log the Host registered; the Host keeps it alive past the messenger and
    // the instance.
    let log = unsafe { &*(user as *const Mutex<Vec<String>>) };
    if let Ok(mut l) = log.lock() {
        l.push(msg);
    }
    vk::FALSE
}

/// A host renderer's Vulkan objects: instance (validation + synchronisation validation + messenger),
/// device with one graphics/compute queue, gpu-allocator, command pool.
struct Host {
    pool: vk::CommandPool,
    allocator: Option<Arc<Mutex<Allocator>>>,
    queue: vk::Queue,
    device: ash::Device,
    family: u32,
    physical: vk::PhysicalDevice,
    enabled: EnabledFeatures,
    supported: EnabledFeatures,
    messenger: vk::DebugUtilsMessengerEXT,
    debug: ash::ext::debug_utils::Instance,
    instance: ash::Instance,
    _entry: ash::Entry,
    log: Arc<Mutex<Vec<String>>>,
    alive: bool,
}

fn skip<T>(test: &str, why: &str) -> Option<T> {
    if std::env::var("VKPHONG_REQUIRE_GPU").is_ok_and(|v| v == "1") {
        panic!("{test}: {why}");
    }
    println!("SKIPPED: {test}: {why}");
    None
}

impl Host {
    /// Creates the host with the optional features of `want` that the device supports (`enabled`
    /// says which). `None` (after `SKIPPED`) without a device or validation layer.
    fn new(test: &str, want: EnabledFeatures) -> Option<Host> {
        // SAFETY: loads the system Vulkan loader.
        let entry = match unsafe { ash::Entry::load() } {
            Ok(e) => e,
            Err(e) => return skip(test, &format!("no Vulkan loader: {e}")),
        };
        // SAFETY: plain loader queries.
        let layers = unsafe { entry.enumerate_instance_layer_properties() }.unwrap_or_default();
        if !layers.iter().any(|l| l.layer_name_as_c_str() == Ok(VALIDATION_LAYER)) {
            return skip(test, "the validation layer is not installed (vulkan-validationlayers)");
        }
        // SAFETY: as above.
        let layer_exts = unsafe { entry.enumerate_instance_extension_properties(Some(VALIDATION_LAYER)) }
            .unwrap_or_default();
        let has = |n: &CStr| layer_exts.iter().any(|e| e.extension_name_as_c_str() == Ok(n));
        assert!(
            has(vk::EXT_VALIDATION_FEATURES_NAME),
            "the validation layer lacks VK_EXT_validation_features"
        );
        assert!(has(ash::ext::debug_utils::NAME), "the validation layer lacks VK_EXT_debug_utils");

        let log = Arc::new(Mutex::new(Vec::new()));
        let messenger_info = || {
            vk::DebugUtilsMessengerCreateInfoEXT::default()
                .message_severity(
                    vk::DebugUtilsMessageSeverityFlagsEXT::WARNING
                        | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
                )
                .message_type(
                    vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                        | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                        | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
                )
                .pfn_user_callback(Some(record_message))
                .user_data(Arc::as_ptr(&log) as *mut c_void)
        };
        let layer_names = [VALIDATION_LAYER.as_ptr()];
        let ext_names = [vk::EXT_VALIDATION_FEATURES_NAME.as_ptr(), ash::ext::debug_utils::NAME.as_ptr()];
        let app = vk::ApplicationInfo::default()
            .application_name(c"vkphong embed test")
            .api_version(vk::API_VERSION_1_2);
        let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
        let mut features = vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
        let mut instance_messenger = messenger_info();
        let info = vk::InstanceCreateInfo::default()
            .application_info(&app)
            .enabled_layer_names(&layer_names)
            .enabled_extension_names(&ext_names)
            .push_next(&mut features)
            .push_next(&mut instance_messenger);
        // SAFETY: the create info points at live locals; the callback's log outlives the instance.
        let instance = match unsafe { entry.create_instance(&info, None) } {
            Ok(i) => i,
            Err(r) => return skip(test, &format!("vkCreateInstance: {r}")),
        };
        let debug = ash::ext::debug_utils::Instance::new(&entry, &instance);
        // SAFETY: as above; destroyed in teardown before the instance.
        let messenger =
            unsafe { debug.create_debug_utils_messenger(&messenger_info(), None) }.expect("messenger");

        // SAFETY: valid instance.
        let pds = unsafe { instance.enumerate_physical_devices() }.unwrap_or_default();
        let mut chosen = None;
        for pd in pds {
            // SAFETY: enumerated from this instance.
            let props = unsafe { instance.get_physical_device_properties(pd) };
            if props.api_version < vkphong::required_device_features().api_version {
                continue;
            }
            // SAFETY: as above.
            let families = unsafe { instance.get_physical_device_queue_family_properties(pd) };
            let want_flags = vk::QueueFlags::GRAPHICS | vk::QueueFlags::COMPUTE;
            if let Some(f) = families.iter().position(|f| f.queue_flags.contains(want_flags)) {
                chosen = Some((pd, f as u32));
                break;
            }
        }
        let Some((physical, family)) = chosen else {
            // SAFETY: nothing else was created from the instance.
            unsafe { debug.destroy_debug_utils_messenger(messenger, None) };
            // SAFETY: as above.
            unsafe { instance.destroy_instance(None) };
            return skip(test, "no Vulkan 1.2 device with a graphics + compute queue");
        };
        let required = vkphong::required_device_features();
        // SAFETY: `physical` belongs to `instance`.
        let exts = unsafe { instance.enumerate_device_extension_properties(physical) }.unwrap_or_default();
        let has_atomic_float =
            exts.iter().any(|e| e.extension_name_as_c_str() == Ok(required.cull_tail_extension));
        let mut s12 = vk::PhysicalDeviceVulkan12Features::default();
        let mut sa = vk::PhysicalDeviceShaderAtomicFloatFeaturesEXT::default();
        let mut s2 = vk::PhysicalDeviceFeatures2::default().push_next(&mut s12);
        if has_atomic_float {
            s2 = s2.push_next(&mut sa);
        }
        // SAFETY: `physical` belongs to `instance`; the atomic-float struct only with its extension.
        unsafe { instance.get_physical_device_features2(physical, &mut s2) };
        let f64_supported = s2.features.shader_float64 == vk::TRUE;
        let supported = EnabledFeatures {
            shader_float16: s12.shader_float16 == vk::TRUE,
            shader_float64: f64_supported,
            shared_float32_atomic_add: has_atomic_float && sa.shader_shared_float32_atomic_add == vk::TRUE,
            synchronization2: false,
        };
        let enabled = EnabledFeatures {
            shader_float16: want.shader_float16 && supported.shader_float16,
            shader_float64: want.shader_float64 && supported.shader_float64,
            shared_float32_atomic_add: want.shared_float32_atomic_add && supported.shared_float32_atomic_add,
            synchronization2: false,
        };
        let mut f12 = vk::PhysicalDeviceVulkan12Features::default().shader_float16(enabled.shader_float16);
        let core = vk::PhysicalDeviceFeatures::default().shader_float64(enabled.shader_float64);
        let mut fa = vk::PhysicalDeviceShaderAtomicFloatFeaturesEXT::default()
            .shader_shared_float32_atomic_add(enabled.shared_float32_atomic_add);
        let ext_names: Vec<*const std::ffi::c_char> = if enabled.shared_float32_atomic_add {
            vec![required.cull_tail_extension.as_ptr()]
        } else {
            Vec::new()
        };
        let priorities = [1.0f32];
        let queues =
            [vk::DeviceQueueCreateInfo::default().queue_family_index(family).queue_priorities(&priorities)];
        let mut dinfo = vk::DeviceCreateInfo::default()
            .queue_create_infos(&queues)
            .enabled_features(&core)
            .enabled_extension_names(&ext_names)
            .push_next(&mut f12);
        if enabled.shared_float32_atomic_add {
            dinfo = dinfo.push_next(&mut fa);
        }
        // SAFETY: `physical` belongs to `instance`; the create info points at live locals.
        let device = unsafe { instance.create_device(physical, &dinfo, None) }.expect("vkCreateDevice");
        // SAFETY: one queue of `family` was requested.
        let queue = unsafe { device.get_device_queue(family, 0) };
        let allocator = Allocator::new(&AllocatorCreateDesc {
            instance: instance.clone(),
            device: device.clone(),
            physical_device: physical,
            debug_settings: Default::default(),
            buffer_device_address: false,
            allocation_sizes: Default::default(),
        })
        .expect("allocator");
        let pinfo = vk::CommandPoolCreateInfo::default()
            .queue_family_index(family)
            .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
        // SAFETY: valid device.
        let pool = unsafe { device.create_command_pool(&pinfo, None) }.expect("command pool");
        Some(Host {
            pool,
            allocator: Some(Arc::new(Mutex::new(allocator))),
            queue,
            device,
            family,
            physical,
            enabled,
            supported,
            messenger,
            debug,
            instance,
            _entry: entry,
            log,
            alive: true,
        })
    }

    /// A host with every optional feature the device supports.
    fn full(test: &str) -> Option<Host> {
        Host::new(
            test,
            EnabledFeatures {
                shader_float16: true,
                shader_float64: true,
                shared_float32_atomic_add: true,
                ..Default::default()
            },
        )
    }

    fn allocator(&self) -> &Arc<Mutex<Allocator>> {
        self.allocator.as_ref().expect("allocator alive")
    }

    /// vkphong on this device, sharing the host's allocator.
    fn vkphong(&self) -> Arc<vkphong::Device> {
        // SAFETY: the handles are valid and related, the device has Vulkan 1.2 and a queue of
        // `family`, `enabled` is what was enabled, and every test drops the vkphong device before
        // `finish` destroys the host device (finish checks the allocator is no longer shared).
        unsafe {
            vkphong::gpu::Device::from_host(
                self.instance.clone(),
                self.physical,
                self.device.clone(),
                self.family,
                self.enabled,
                Some(self.allocator().clone()),
            )
        }
        .expect("Device::from_host")
    }

    fn buffer(&self, size: u64, usage: vk::BufferUsageFlags, location: MemoryLocation) -> HostBuffer {
        let info = vk::BufferCreateInfo::default().size(size.max(16)).usage(usage);
        // SAFETY: valid device and create info.
        let buffer = unsafe { self.device.create_buffer(&info, None) }.expect("vkCreateBuffer");
        // SAFETY: just created on this device.
        let requirements = unsafe { self.device.get_buffer_memory_requirements(buffer) };
        let allocation = self
            .allocator()
            .lock()
            .expect("allocator lock")
            .allocate(&AllocationCreateDesc {
                name: "host buffer",
                requirements,
                location,
                linear: true,
                allocation_scheme: AllocationScheme::GpuAllocatorManaged,
            })
            .expect("allocation");
        // SAFETY: the allocation fits the requirements and is bound nowhere else.
        unsafe { self.device.bind_buffer_memory(buffer, allocation.memory(), allocation.offset()) }
            .expect("bind");
        HostBuffer { buffer, allocation, size }
    }

    fn destroy_buffer(&self, b: HostBuffer) {
        // SAFETY: the work using it was waited for.
        unsafe { self.device.destroy_buffer(b.buffer, None) };
        self.allocator().lock().expect("allocator lock").free(b.allocation).expect("free");
    }

    fn texel_view(&self, b: &HostBuffer, format: vk::Format, range: u64) -> vk::BufferView {
        let info = vk::BufferViewCreateInfo::default().buffer(b.buffer).format(format).offset(0).range(range);
        // SAFETY: the buffer has UNIFORM_TEXEL_BUFFER usage and holds `range` bytes.
        unsafe { self.device.create_buffer_view(&info, None) }.expect("vkCreateBufferView")
    }

    fn destroy_view(&self, v: vk::BufferView) {
        // SAFETY: the work using it was waited for.
        unsafe { self.device.destroy_buffer_view(v, None) };
    }

    /// A new primary command buffer, begun (freed with the pool).
    fn begin(&self) -> vk::CommandBuffer {
        let info = vk::CommandBufferAllocateInfo::default()
            .command_pool(self.pool)
            .level(vk::CommandBufferLevel::PRIMARY)
            .command_buffer_count(1);
        // SAFETY: valid pool, used from one thread at a time.
        let cmd = unsafe { self.device.allocate_command_buffers(&info) }.expect("allocate")[0];
        let begin = vk::CommandBufferBeginInfo::default().flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
        // SAFETY: a fresh command buffer.
        unsafe { self.device.begin_command_buffer(cmd, &begin) }.expect("begin");
        cmd
    }

    /// Ends `cmd` with a barrier making compute-shader writes visible to the host.
    fn end(&self, cmd: vk::CommandBuffer) {
        let b = [vk::MemoryBarrier::default()
            .src_access_mask(vk::AccessFlags::SHADER_WRITE)
            .dst_access_mask(vk::AccessFlags::HOST_READ)];
        // SAFETY: `cmd` is recording.
        unsafe {
            self.device.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::PipelineStageFlags::HOST,
                vk::DependencyFlags::empty(),
                &b,
                &[],
                &[],
            )
        };
        // SAFETY: `cmd` is recording.
        unsafe { self.device.end_command_buffer(cmd) }.expect("end");
    }

    /// Submits `cmds` on the host's queue with a new fence (not waited for).
    fn submit(&self, cmds: &[vk::CommandBuffer]) -> vk::Fence {
        // SAFETY: a plain fence.
        let fence =
            unsafe { self.device.create_fence(&vk::FenceCreateInfo::default(), None) }.expect("fence");
        let submit = [vk::SubmitInfo::default().command_buffers(cmds)];
        // SAFETY: the command buffers are recorded; the queue is used by this thread only.
        unsafe { self.device.queue_submit(self.queue, &submit, fence) }.expect("vkQueueSubmit");
        fence
    }

    fn wait(&self, fence: vk::Fence) {
        // SAFETY: the fence was submitted.
        unsafe { self.device.wait_for_fences(&[fence], true, u64::MAX) }.expect("wait");
        // SAFETY: signalled, no pending use.
        unsafe { self.device.destroy_fence(fence, None) };
    }

    fn submit_and_wait(&self, cmds: &[vk::CommandBuffer]) {
        let f = self.submit(cmds);
        self.wait(f);
    }

    fn messages(&self) -> Vec<String> {
        self.log.lock().map(|l| l.clone()).unwrap_or_default()
    }

    /// Destroys the host device (the object tracker reports leftover children here) and instance, and
    /// returns every validation message of the host's life.
    fn finish(mut self) -> Vec<String> {
        let shared = self.allocator.as_ref().map_or(0, Arc::strong_count);
        assert_eq!(shared, 1, "vkphong still holds the host allocator: drop its Device before finish");
        self.teardown();
        self.messages()
    }

    fn teardown(&mut self) {
        if !self.alive {
            return;
        }
        self.alive = false;
        // SAFETY: every test waits for its submissions.
        unsafe {
            let _ = self.device.device_wait_idle();
        }
        // SAFETY: no command buffer of the pool is pending.
        unsafe { self.device.destroy_command_pool(self.pool, None) };
        match self.allocator.take().map(Arc::try_unwrap) {
            Some(Ok(a)) => drop(a),
            Some(Err(shared)) => {
                // vkphong objects still use the device (a test failed half-way): leak rather than free
                // their memory after the device is gone.
                std::mem::forget(shared);
                return;
            }
            None => {}
        }
        // SAFETY: the allocator freed its memory; every other child was destroyed by the test.
        unsafe { self.device.destroy_device(None) };
        // SAFETY: created from this instance.
        unsafe { self.debug.destroy_debug_utils_messenger(self.messenger, None) };
        // SAFETY: every child of the instance is gone.
        unsafe { self.instance.destroy_instance(None) };
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        self.teardown();
    }
}

fn assert_quiet(test: &str, messages: &[String]) {
    assert!(
        messages.is_empty(),
        "{test}: {} validation message(s):\n{}",
        messages.len(),
        messages.join("\n")
    );
}

/// A buffer of the host's with memory from the host's allocator.
struct HostBuffer {
    buffer: vk::Buffer,
    allocation: Allocation,
    size: u64,
}

impl HostBuffer {
    fn write(&mut self, data: &[u8]) {
        self.allocation.mapped_slice_mut().expect("host visible")[..data.len()].copy_from_slice(data);
    }

    fn fill_zero(&mut self) {
        self.allocation.mapped_slice_mut().expect("host visible").fill(0);
    }

    fn range(&self) -> BufferRange {
        BufferRange { buffer: self.buffer, offset: 0, range: self.size }
    }

    fn pixels(&self, n: usize) -> Vec<[f32; 4]> {
        let bytes = self.allocation.mapped_slice().expect("host visible");
        bytemuck::cast_slice::<u8, [f32; 4]>(&bytes[..n * 16]).to_vec()
    }
}

/// A G-buffer uploaded into host buffers in the F32 texel layout, with texel views in the formats
/// `BufferEncoding::F32.formats()` names.
struct HostGBuffer {
    position: HostBuffer,
    normal: HostBuffer,
    position_view: vk::BufferView,
    normal_view: vk::BufferView,
    extent: [u32; 2],
}

impl HostGBuffer {
    fn upload(host: &Host, g: &GBuffer) -> HostGBuffer {
        let e = BufferEncoding::F32;
        let (pos, nrm) = layout::encode_gbuffer(g, 0..g.height, e, None).expect("encode");
        let usage = vk::BufferUsageFlags::UNIFORM_TEXEL_BUFFER;
        let mut position = host.buffer(pos.len() as u64, usage, MemoryLocation::CpuToGpu);
        position.write(&pos);
        let mut normal = host.buffer(nrm.len() as u64, usage, MemoryLocation::CpuToGpu);
        normal.write(&nrm);
        let (pf, nf) = e.formats();
        let position_view = host.texel_view(&position, pf, pos.len() as u64);
        let normal_view = host.texel_view(&normal, nf.expect("F32 has a normal binding"), nrm.len() as u64);
        HostGBuffer { position, normal, position_view, normal_view, extent: [g.width, g.height] }
    }

    fn inputs<'a>(&self, frame: usize, scene: &'a Scene, out: &HostBuffer) -> FrameInputs<'a> {
        FrameInputs::buffers(
            frame,
            scene,
            self.extent,
            self.position_view,
            Some(self.normal_view),
            out.range(),
        )
    }

    fn destroy(self, host: &Host) {
        host.destroy_view(self.position_view);
        host.destroy_view(self.normal_view);
        host.destroy_buffer(self.position);
        host.destroy_buffer(self.normal);
    }
}

/// A 2D image of the host's, with its memory and a view.
struct HostImage {
    image: vk::Image,
    view: vk::ImageView,
    allocation: Allocation,
}

impl Host {
    fn image(&self, format: vk::Format, extent: [u32; 2], usage: vk::ImageUsageFlags) -> HostImage {
        let info = vk::ImageCreateInfo::default()
            .image_type(vk::ImageType::TYPE_2D)
            .format(format)
            .extent(vk::Extent3D { width: extent[0], height: extent[1], depth: 1 })
            .mip_levels(1)
            .array_layers(1)
            .samples(vk::SampleCountFlags::TYPE_1)
            .tiling(vk::ImageTiling::OPTIMAL)
            .usage(usage)
            .initial_layout(vk::ImageLayout::UNDEFINED);
        // SAFETY: valid device and create info.
        let image = unsafe { self.device.create_image(&info, None) }.expect("vkCreateImage");
        // SAFETY: just created on this device.
        let requirements = unsafe { self.device.get_image_memory_requirements(image) };
        let allocation = self
            .allocator()
            .lock()
            .expect("allocator lock")
            .allocate(&AllocationCreateDesc {
                name: "host image",
                requirements,
                location: MemoryLocation::GpuOnly,
                linear: false,
                allocation_scheme: AllocationScheme::GpuAllocatorManaged,
            })
            .expect("allocation");
        // SAFETY: the allocation fits the requirements and is bound nowhere else.
        unsafe { self.device.bind_image_memory(image, allocation.memory(), allocation.offset()) }
            .expect("bind");
        let view_info = vk::ImageViewCreateInfo::default()
            .image(image)
            .view_type(vk::ImageViewType::TYPE_2D)
            .format(format)
            .subresource_range(COLOR_RANGE);
        // SAFETY: a view of the whole image in its own format.
        let view = unsafe { self.device.create_image_view(&view_info, None) }.expect("vkCreateImageView");
        HostImage { image, view, allocation }
    }

    fn destroy_image(&self, i: HostImage) {
        // SAFETY: the work using them was waited for.
        unsafe { self.device.destroy_image_view(i.view, None) };
        // SAFETY: as above.
        unsafe { self.device.destroy_image(i.image, None) };
        self.allocator().lock().expect("allocator lock").free(i.allocation).expect("free");
    }

    /// Records a layout transition of `image` with a full-pipeline dependency (tests only).
    fn transition(
        &self,
        cmd: vk::CommandBuffer,
        image: vk::Image,
        from: vk::ImageLayout,
        to: vk::ImageLayout,
    ) {
        let b = [vk::ImageMemoryBarrier::default()
            .src_access_mask(vk::AccessFlags::MEMORY_WRITE)
            .dst_access_mask(vk::AccessFlags::MEMORY_READ | vk::AccessFlags::MEMORY_WRITE)
            .old_layout(from)
            .new_layout(to)
            .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
            .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
            .image(image)
            .subresource_range(COLOR_RANGE)];
        let all = vk::PipelineStageFlags::ALL_COMMANDS;
        // SAFETY: `cmd` is recording; the barrier names a whole image of this device.
        unsafe {
            self.device.cmd_pipeline_barrier(cmd, all, all, vk::DependencyFlags::empty(), &[], &[], &b)
        };
    }

    fn copy_to_image(&self, cmd: vk::CommandBuffer, src: &HostBuffer, dst: &HostImage, extent: [u32; 2]) {
        let region = [copy_region(extent)];
        let layout = vk::ImageLayout::TRANSFER_DST_OPTIMAL;
        // SAFETY: `cmd` is recording; the buffer holds the whole image, tightly packed.
        unsafe { self.device.cmd_copy_buffer_to_image(cmd, src.buffer, dst.image, layout, &region) };
    }

    fn copy_to_buffer(&self, cmd: vk::CommandBuffer, src: &HostImage, dst: &HostBuffer, extent: [u32; 2]) {
        let region = [copy_region(extent)];
        let layout = vk::ImageLayout::TRANSFER_SRC_OPTIMAL;
        // SAFETY: `cmd` is recording; the buffer has room for the whole image.
        unsafe { self.device.cmd_copy_image_to_buffer(cmd, src.image, layout, dst.buffer, &region) };
    }
}

const COLOR_RANGE: vk::ImageSubresourceRange = vk::ImageSubresourceRange {
    aspect_mask: vk::ImageAspectFlags::COLOR,
    base_mip_level: 0,
    level_count: 1,
    base_array_layer: 0,
    layer_count: 1,
};

fn copy_region(extent: [u32; 2]) -> vk::BufferImageCopy {
    vk::BufferImageCopy {
        buffer_offset: 0,
        buffer_row_length: 0,
        buffer_image_height: 0,
        image_subresource: vk::ImageSubresourceLayers {
            aspect_mask: vk::ImageAspectFlags::COLOR,
            mip_level: 0,
            base_array_layer: 0,
            layer_count: 1,
        },
        image_offset: vk::Offset3D::default(),
        image_extent: vk::Extent3D { width: extent[0], height: extent[1], depth: 1 },
    }
}

/// An output buffer of `n` vec4 (or `stride`-byte) texels, read back by the host.
fn output(host: &Host, n: usize, stride: u64) -> HostBuffer {
    host.buffer(n as u64 * stride, vk::BufferUsageFlags::STORAGE_BUFFER, MemoryLocation::GpuToCpu)
}

/// Ends and submits `cmd`, waits for it, and checks the output buffer against the f64 reference.
fn submit_and_check(
    test: &str,
    host: &Host,
    cmd: vk::CommandBuffer,
    out: &HostBuffer,
    g: &GBuffer,
    scene: &Scene,
) {
    host.end(cmd);
    host.submit_and_wait(&[cmd]);
    check_output(test, out, g, scene);
}

/// Checks the output buffer against the f64 reference of `scene` on `g`.
fn check_output(name: &str, out: &HostBuffer, g: &GBuffer, scene: &Scene) {
    common::check_image(
        name,
        g.width,
        g.height,
        &out.pixels(g.len()),
        &vkphong::reference::shade(g, scene).expect("reference"),
        TOL,
    );
}

/// Ends a test that shaded into buffers: drops the passes and vkphong's device, frees the G-buffer
/// and outputs, then destroys the host device (whose object tracker reports any leak) and fails on
/// any validation message.
fn finish_buffers(
    test: &str,
    host: Host,
    passes: Vec<LightingPass>,
    vk: Arc<vkphong::Device>,
    gb: HostGBuffer,
    outs: Vec<HostBuffer>,
) {
    drop(passes);
    drop(vk);
    gb.destroy(&host);
    for o in outs {
        host.destroy_buffer(o);
    }
    assert_quiet(test, &host.finish());
}

fn synthetic(w: u32, h: u32, points: usize, dirs: usize) -> (GBuffer, Scene) {
    (vkphong::synthetic::gbuffer(w, h), vkphong::synthetic::scene(points, dirs, w as f64 / h as f64))
}

/// Resident set size of this process in KiB.
fn vm_rss_kib() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS in /proc/self/status")
}

// ---------------------------------------------------------------------------------------------------
// The tests.
// ---------------------------------------------------------------------------------------------------

/// `LightingPass::record` for these tests. Every command buffer comes from `Host::begin` (recording, on
/// the host's device and queue family); every input is the host's G-buffer and outputs, which outlive
/// the `Host::submit` that waits for the work, and no pass is dropped or frame slot reused before it.
fn record(
    pass: &mut LightingPass,
    cmd: vk::CommandBuffer,
    inputs: &FrameInputs<'_>,
) -> vkphong::Result<RecordInfo> {
    // SAFETY: as the function's comment says: the tests keep that discipline.
    unsafe { pass.record(cmd, inputs) }
}

#[test]
fn embedded_output_is_bit_identical_to_the_self_contained_engine() {
    let _serial = serial();
    let test = "embed_bit_identical";
    let (g, scene) = synthetic(96, 54, 8, 1);
    let opts = ShadeOptions::default();

    // The self-contained path: vkphong's own device, upload, shade, readback.
    let Some(mut engine) = common::engine(test) else { return };
    let expected = engine.shade(&g, &scene, &opts).expect("Engine::shade");
    common::assert_no_validation_messages(engine.device());
    drop(engine);

    // The embedded path: the host's device, buffers, command buffer and queue.
    let Some(host) = Host::full(test) else { return };
    let vk = host.vkphong();
    let mut pass = LightingPass::new(&vk, Engine::desc_for(&opts, &scene)).expect("LightingPass::new");
    let gb = HostGBuffer::upload(&host, &g);
    let out = output(&host, g.len(), 16);
    let cmd = host.begin();
    let info = record(&mut pass, cmd, &gb.inputs(0, &scene, &out)).expect("record");
    host.end(cmd);
    host.submit_and_wait(&[cmd]);
    let got = out.pixels(g.len());
    println!("{test}: {} chunk(s), {} dispatch(es)", info.chunks, info.dispatches);

    let differing =
        got.iter().zip(&expected.pixels).filter(|(a, b)| a.map(f32::to_bits) != b.map(f32::to_bits)).count();
    let lit = got.iter().filter(|p| p[3] > 0.0 && p[0] > 0.0).count();
    println!("{test}: {differing} of {} pixels differ in any bit ({lit} lit)", g.len());
    assert!(lit > g.len() / 2, "{test}: the image is mostly dark ({lit} lit pixels)");
    assert_eq!(differing, 0, "{test}: the embedded and self-contained outputs differ");
    // And both are right.
    common::check_image(
        test,
        g.width,
        g.height,
        &got,
        &vkphong::reference::shade(&g, &scene).expect("reference"),
        TOL,
    );

    finish_buffers(test, host, vec![pass], vk, gb, vec![out]);
}

#[test]
fn two_frames_in_flight_with_different_lights_match_their_references() {
    let _serial = serial();
    let test = "embed_two_frames";
    let Some(host) = Host::full(test) else { return };
    let (g, warm) = synthetic(64, 40, 8, 1);
    let cool = vkphong::synthetic::scene(3, 2, 64.0 / 40.0);
    assert_ne!(warm.lights, cool.lights);
    let scenes = [&warm, &cool];
    let references = scenes.map(|s| vkphong::reference::shade(&g, s).expect("reference"));
    let vk = host.vkphong();
    let mut pass =
        LightingPass::new(&vk, LightingPassDesc { frames_in_flight: 2, ..Default::default() }).expect("pass");
    for s in scenes {
        pass.prepare(s).expect("prepare");
    }
    let gb = HostGBuffer::upload(&host, &g);
    let mut outs = [output(&host, g.len(), 16), output(&host, g.len(), 16)];

    // Both frames in one command buffer: frame 1's lights are written while frame 0's are still
    // unread by the GPU; each frame reads its own slot.
    let cmd = host.begin();
    for (k, s) in scenes.iter().enumerate() {
        record(&mut pass, cmd, &gb.inputs(k, s, &outs[k])).expect("record");
    }
    host.end(cmd);
    host.submit_and_wait(&[cmd]);
    for (k, out) in outs.iter().enumerate() {
        common::check_image(
            &format!("{test}-one-cmd-frame{k}"),
            g.width,
            g.height,
            &out.pixels(g.len()),
            &references[k],
            TOL,
        );
    }

    // Two command buffers, frame 0 submitted before frame 1 is recorded (truly in flight), twice over
    // so every slot is reused after its fence.
    for round in 0..2 {
        for o in &mut outs {
            o.fill_zero();
        }
        let mut fences = Vec::new();
        for (k, s) in scenes.iter().enumerate() {
            let cmd = host.begin();
            record(&mut pass, cmd, &gb.inputs(k, s, &outs[k])).expect("record");
            host.end(cmd);
            fences.push(host.submit(&[cmd]));
        }
        for f in fences {
            host.wait(f);
        }
        for (k, out) in outs.iter().enumerate() {
            let name = format!("{test}-two-cmds-round{round}-frame{k}");
            common::check_image(&name, g.width, g.height, &out.pixels(g.len()), &references[k], TOL);
        }
    }

    finish_buffers(test, host, vec![pass], vk, gb, outs.into_iter().collect());
}

#[test]
fn baked_lights_and_materials_record_into_the_host_command_buffer_and_are_released_on_request() {
    let _serial = serial();
    let test = "embed_baked";
    let Some(host) = Host::full(test) else { return };
    let (g, mut warm) = synthetic(64, 40, 8, 1);
    // A light that moves with the viewer: baked at its world position, as `record` resolves it.
    warm.lights.push(vkphong::model::Light::Point(vkphong::model::PointLight {
        position: glam::DVec3::new(0.5, 0.0, -1.0),
        diffuse: glam::DVec3::splat(0.4),
        specular: glam::DVec3::splat(0.4),
        attenuation: vkphong::model::Attenuation { a: 0.05, b: 0.0, c: 1.0 },
        range: None,
        space: vkphong::model::Space::View,
    }));
    let cool = vkphong::synthetic::scene(3, 2, 64.0 / 40.0);
    let scenes = [&warm, &cool];
    let vk = host.vkphong();
    // The materials are baked too: each scene's (pipeline, table) pair is one pipeline per chunk.
    let desc = LightingPassDesc {
        frames_in_flight: 2,
        bake_lights: true,
        bake_materials: true,
        ..Default::default()
    };
    let mut pass = LightingPass::new(&vk, desc).expect("pass");
    // prepare compiles exactly the pipelines record then uses (one chunk each).
    for s in scenes {
        assert_eq!(pass.prepare(s).expect("prepare"), 1);
    }
    let gb = HostGBuffer::upload(&host, &g);
    let outs = [output(&host, g.len(), 16), output(&host, g.len(), 16)];
    // Each light set compiles its own pipeline (one chunk each) once, until released.
    for round in 0..3 {
        if round == 2 {
            pass.release_baked_pipelines();
            assert_eq!(pass.baked_pipelines(), 0);
        }
        let cmd = host.begin();
        for (k, s) in scenes.iter().enumerate() {
            let info = record(&mut pass, cmd, &gb.inputs(k, s, &outs[k])).expect("record");
            assert_eq!(info.compiled, usize::from(round == 2), "round {round}, scene {k}");
        }
        assert_eq!(pass.baked_pipelines(), 2);
        host.end(cmd);
        host.submit_and_wait(&[cmd]);
        for (k, (out, s)) in outs.iter().zip(scenes).enumerate() {
            check_output(&format!("{test}-round{round}-frame{k}"), out, &g, s);
        }
    }
    finish_buffers(test, host, vec![pass], vk, gb, outs.into_iter().collect());
}

#[test]
fn a_missing_feature_is_a_clear_error() {
    let _serial = serial();
    let test = "embed_missing_feature";
    // The host forgets shaderFloat64 (and shaderFloat16) and says so truthfully.
    let Some(host) = Host::new(test, EnabledFeatures::default()) else { return };
    assert_eq!(host.enabled, EnabledFeatures::default());
    let vk = host.vkphong();
    for (precision, feature) in [(Precision::F64, "shaderFloat64"), (Precision::F16, "shaderFloat16")] {
        let desc = LightingPassDesc { precision, ..Default::default() };
        match LightingPass::new(&vk, desc) {
            Err(vkphong::Error::MissingFeature { feature: f, device }) => {
                println!(
                    "{test}: {} -> {}",
                    precision.name(),
                    vkphong::Error::MissingFeature { feature: f.clone(), device: device.clone() }
                );
                assert!(f.contains(feature), "{test}: the error names {f:?}, not {feature}");
            }
            Err(e) => panic!("{test}: {}: expected MissingFeature({feature}), got {e}", precision.name()),
            Ok(_) => panic!("{test}: {}: a pass without {feature} was created", precision.name()),
        }
        assert_quiet(test, &host.messages());
    }
    // G-buffer images in READ_ONLY_OPTIMAL need synchronization2, which this host did not enable:
    // refused before anything is recorded (the views are never touched, so null handles do).
    let (g, scene) = synthetic(16, 9, 2, 1);
    let desc = LightingPassDesc { input: InputKind::Images, output: OutputKind::Image, ..Default::default() };
    let mut image_pass = LightingPass::new(&vk, desc).expect("image pass");
    let null = vk::ImageView::null();
    let gbuffer = GBufferInput::Images {
        position: null,
        normal: null,
        material: null,
        layout: vk::ImageLayout::READ_ONLY_OPTIMAL,
    };
    let inputs = FrameInputs::images(0, &scene, [16, 9], gbuffer, null);
    let cmd = host.begin();
    match record(&mut image_pass, cmd, &inputs) {
        Err(vkphong::Error::MissingFeature { feature, .. }) => {
            assert!(feature.contains("synchronization2"), "{test}: {feature}")
        }
        other => panic!("{test}: READ_ONLY_OPTIMAL without synchronization2: {:?}", other.map(|_| ())),
    }
    host.end(cmd);
    host.submit_and_wait(&[cmd]);
    drop(image_pass);
    // The f32 pass needs nothing optional and still works on this device.
    let mut pass = LightingPass::new(&vk, LightingPassDesc::default()).expect("f32 pass");
    let gb = HostGBuffer::upload(&host, &g);
    let out = output(&host, g.len(), 16);
    let cmd = host.begin();
    record(&mut pass, cmd, &gb.inputs(0, &scene, &out)).expect("record");
    submit_and_check(test, &host, cmd, &out, &g, &scene);
    finish_buffers(test, host, vec![pass], vk, gb, vec![out]);
}

#[test]
fn bad_output_regions_are_refused_before_anything_is_recorded() {
    let _serial = serial();
    let test = "embed_bad_regions";
    let Some(host) = Host::full(test) else { return };
    let vk = host.vkphong();
    let (g, scene) = synthetic(16, 9, 2, 1);
    let gb = HostGBuffer::upload(&host, &g);
    let out = output(&host, g.len(), 16);
    // No file I/O for the pipeline cache: the pass still compiles and records.
    let desc = LightingPassDesc { pipeline_cache_on_disk: false, ..Default::default() };
    let mut pass = LightingPass::new(&vk, desc).expect("pass");
    let align = vk.info().limits.storage_align;
    let good = gb.inputs(0, &scene, &out);
    let mut bad = Vec::new();
    let mut short = good;
    short.output = OutputTarget::Buffer(BufferRange { range: g.len() as u64 * 16 - 16, ..out.range() });
    bad.push(("a range one pixel short", short, "bytes of output buffer"));
    if align > 1 {
        let mut odd = good;
        odd.output = OutputTarget::Buffer(BufferRange { offset: align / 2, range: 16 * 4, ..out.range() });
        bad.push(("a misaligned offset", odd, "minStorageBufferOffsetAlignment"));
    }
    let mut overlap = good;
    overlap.row_stride = g.width - 1;
    bad.push(("overlapping rows", overlap, "row_stride"));
    let mut huge = good;
    huge.base_index = u32::MAX - 4;
    bad.push(("indices past 32 bits", huge, "32-bit"));
    let cmd = host.begin();
    for (what, inputs, needle) in bad {
        let e = record(&mut pass, cmd, &inputs).expect_err(what).to_string();
        assert!(e.contains(needle), "{test}: {what}: {e}");
    }
    // A scene out of the model's ranges (Scene::validate) is refused by record and prepare, as by
    // Engine::shade: a negative colour would come out as a negative light.
    let mut bad_scene = scene.clone();
    bad_scene.materials[0].kd = glam::DVec3::new(0.5, -1.0, 0.5);
    let e = record(&mut pass, cmd, &FrameInputs { scene: &bad_scene, ..good })
        .expect_err("a bad scene")
        .to_string();
    assert!(e.contains("materials[0].kd"), "{test}: {e}");
    let e = pass.prepare(&bad_scene).expect_err("prepare of a bad scene").to_string();
    assert!(e.contains("materials[0].kd"), "{test}: {e}");
    record(&mut pass, cmd, &good).expect("record");
    submit_and_check(test, &host, cmd, &out, &g, &scene);
    // Bad pass settings are refused when the pass is created.
    for (what, desc, needle) in [
        (
            "a budget past the kernels",
            LightingPassDesc {
                light_budget: Some(vkphong::shade::LightBudget { points: 100, dirs: 1, spots: 0 }),
                ..Default::default()
            },
            "above the maximum of 64",
        ),
        (
            "a NaN culling bound",
            LightingPassDesc { cull: Some(Epsilon(f64::NAN)), ..Default::default() },
            "finite",
        ),
        (
            "a negative culling bound",
            LightingPassDesc { cull: Some(Epsilon(-1.0)), ..Default::default() },
            ">= 0",
        ),
        (
            "a million frames in flight",
            LightingPassDesc { frames_in_flight: 1_000_000, ..Default::default() },
            "1 to 16",
        ),
    ] {
        let e = LightingPass::new(&vk, desc).err().unwrap_or_else(|| panic!("{test}: {what} was accepted"));
        assert!(e.to_string().contains(needle), "{test}: {what}: {e}");
    }
    finish_buffers(test, host, vec![pass], vk, gb, vec![out]);
}

#[test]
fn g_buffer_images_in_any_readable_layout_shade_like_the_reference() {
    let _serial = serial();
    let test = "embed_image_layouts";
    let Some(host) = Host::full(test) else { return };
    let vk = host.vkphong();
    let (g, scene) = synthetic(48, 27, 6, 1);
    let extent = [g.width, g.height];
    let reference = vkphong::reference::shade(&g, &scene).expect("reference");
    let desc = LightingPassDesc { input: InputKind::Images, output: OutputKind::Image, ..Default::default() };
    let mut pass = LightingPass::new(&vk, desc).expect("pass");
    // The G-buffer as RGBA32F position and normal and R32UI material images.
    let texels = |v: &[[f32; 3]]| -> Vec<u8> {
        bytemuck::cast_slice::<[f32; 4], u8>(&v.iter().map(|p| [p[0], p[1], p[2], 0.0]).collect::<Vec<_>>())
            .to_vec()
    };
    let uploads = [
        (vk::Format::R32G32B32A32_SFLOAT, texels(&g.position)),
        (vk::Format::R32G32B32A32_SFLOAT, texels(&g.normal)),
        (vk::Format::R32_UINT, bytemuck::cast_slice::<u32, u8>(&g.material).to_vec()),
    ];
    let sampled = vk::ImageUsageFlags::SAMPLED | vk::ImageUsageFlags::TRANSFER_DST;
    let storage = vk::ImageUsageFlags::STORAGE | vk::ImageUsageFlags::TRANSFER_SRC;
    let readback_usage = vk::BufferUsageFlags::TRANSFER_DST;
    for layout in [vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL, vk::ImageLayout::GENERAL] {
        let images: Vec<HostImage> = uploads.iter().map(|(f, _)| host.image(*f, extent, sampled)).collect();
        let staging: Vec<HostBuffer> = uploads
            .iter()
            .map(|(_, bytes)| {
                let mut b = host.buffer(
                    bytes.len() as u64,
                    vk::BufferUsageFlags::TRANSFER_SRC,
                    MemoryLocation::CpuToGpu,
                );
                b.write(bytes);
                b
            })
            .collect();
        let out = host.image(vk::Format::R32G32B32A32_SFLOAT, extent, storage);
        let readback = host.buffer(g.len() as u64 * 16, readback_usage, MemoryLocation::GpuToCpu);
        let cmd = host.begin();
        for (img, src) in images.iter().zip(&staging) {
            host.transition(
                cmd,
                img.image,
                vk::ImageLayout::UNDEFINED,
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
            );
            host.copy_to_image(cmd, src, img, extent);
            host.transition(cmd, img.image, vk::ImageLayout::TRANSFER_DST_OPTIMAL, layout);
        }
        host.transition(cmd, out.image, vk::ImageLayout::UNDEFINED, vk::ImageLayout::GENERAL);
        let gbuffer = GBufferInput::Images {
            position: images[0].view,
            normal: images[1].view,
            material: images[2].view,
            layout,
        };
        let mut inputs = FrameInputs::images(0, &scene, extent, gbuffer, out.view);
        inputs.wait = None; // the transitions above are full-pipeline dependencies
                            // A layout the pass cannot sample from is refused before anything is recorded.
        let mut wrong = inputs;
        wrong.gbuffer = GBufferInput::Images {
            position: images[0].view,
            normal: images[1].view,
            material: images[2].view,
            layout: vk::ImageLayout::TRANSFER_DST_OPTIMAL,
        };
        let e = record(&mut pass, cmd, &wrong).expect_err("TRANSFER_DST_OPTIMAL").to_string();
        assert!(e.contains("cannot be sampled"), "{test}: {e}");
        record(&mut pass, cmd, &inputs).expect("record");
        host.transition(cmd, out.image, vk::ImageLayout::GENERAL, vk::ImageLayout::TRANSFER_SRC_OPTIMAL);
        host.copy_to_buffer(cmd, &out, &readback, extent);
        host.transition(cmd, out.image, vk::ImageLayout::TRANSFER_SRC_OPTIMAL, vk::ImageLayout::GENERAL);
        host.end(cmd);
        host.submit_and_wait(&[cmd]);
        println!("{test}: G-buffer images in {layout:?}");
        common::check_image(test, g.width, g.height, &readback.pixels(g.len()), &reference, TOL);
        for i in images {
            host.destroy_image(i);
        }
        for b in staging {
            host.destroy_buffer(b);
        }
        host.destroy_image(out);
        host.destroy_buffer(readback);
    }
    drop(pass);
    drop(vk);
    assert_quiet(test, &host.finish());
}

#[test]
fn dropped_passes_leave_nothing_behind_on_the_host_device() {
    let _serial = serial();
    let test = "embed_no_leaks";
    let Some(host) = Host::full(test) else { return };
    let vk = host.vkphong();
    let mut descs = vec![
        LightingPassDesc::default(),
        LightingPassDesc { frames_in_flight: 3, ..Default::default() },
        LightingPassDesc { cull: Some(Epsilon(1.0 / 1024.0)), ..Default::default() },
        LightingPassDesc { input: InputKind::Buffers(BufferEncoding::OctNormal), ..Default::default() },
        LightingPassDesc { input: InputKind::Buffers(BufferEncoding::DepthOct), ..Default::default() },
        LightingPassDesc { input: InputKind::Images, output: OutputKind::Image, ..Default::default() },
    ];
    if host.enabled.shader_float64 {
        descs.push(LightingPassDesc { precision: Precision::F64, ..Default::default() });
    }
    if host.enabled.shader_float16 {
        descs.push(LightingPassDesc { precision: Precision::F16, ..Default::default() });
    }
    if host.enabled.shared_float32_atomic_add {
        descs.push(LightingPassDesc {
            cull: Some(Epsilon(1.0 / 1024.0)),
            cull_tail: true,
            ..Default::default()
        });
    }
    println!("{test}: supported {:?}, enabled {:?}", host.supported, host.enabled);
    // Created and dropped, nothing recorded.
    for d in &descs {
        drop(LightingPass::new(&vk, *d).expect("LightingPass::new"));
    }
    // A full cycle (compile, record every frame slot, submit, wait, drop) for the F32-buffer passes.
    let (g, scene) = synthetic(48, 27, 20, 1);
    let gb = HostGBuffer::upload(&host, &g);
    let reference = vkphong::reference::shade(&g, &scene).expect("reference");
    for d in descs.iter().filter(|d| d.input == InputKind::Buffers(BufferEncoding::F32)) {
        let mut pass = LightingPass::new(&vk, *d).expect("LightingPass::new");
        let stride = if d.precision == Precision::F64 { 32 } else { 16 };
        let outs: Vec<HostBuffer> = (0..d.frames_in_flight).map(|_| output(&host, g.len(), stride)).collect();
        let cmd = host.begin();
        for (k, o) in outs.iter().enumerate() {
            record(&mut pass, cmd, &gb.inputs(k, &scene, o)).expect("record");
        }
        host.end(cmd);
        host.submit_and_wait(&[cmd]);
        if d.precision == Precision::F32 && d.cull.is_none() {
            common::check_image(test, g.width, g.height, &outs[0].pixels(g.len()), &reference, TOL);
        }
        drop(pass);
        for o in outs {
            host.destroy_buffer(o);
        }
    }
    gb.destroy(&host);
    assert_quiet(test, &host.messages());
    drop(vk);
    // vkDestroyDevice with the object tracker on: it reports any child object vkphong left behind.
    assert_quiet(test, &host.finish());
}

#[test]
fn the_object_tracker_does_report_a_leak() {
    // Proves the leak test above can fail: a host object left alive at vkDestroyDevice is reported.
    let _serial = serial();
    let test = "embed_leak_is_reported";
    let Some(host) = Host::full(test) else { return };
    // SAFETY: a plain fence, deliberately never destroyed.
    let _leaked = unsafe { host.device.create_fence(&vk::FenceCreateInfo::default(), None) }.expect("fence");
    println!("{test}: a leaked fence; the validation message below is expected");
    let messages = host.finish();
    assert!(
        messages.iter().any(|m| m.contains("VkFence") || m.contains("FENCE") || m.contains("Fence")),
        "{test}: the leaked fence was not reported: {messages:?}"
    );
}

#[test]
fn debug_names_on_a_host_device_name_vkphong_objects_in_validation_messages() {
    // With `with_debug_names`, the object tracker's report of vkphong objects left alive (a pass leaked
    // on purpose) names them; without it, vkphong names nothing on a host's device.
    let _serial = serial();
    let test = "embed_debug_names";
    for named in [false, true] {
        let Some(host) = Host::full(test) else { return };
        // SAFETY: as in `Host::vkphong`, but with vkphong's own allocator (the leaked device below keeps
        // it, not the host's); the leaked objects are never used again.
        let vk = unsafe {
            vkphong::gpu::Device::from_host(
                host.instance.clone(),
                host.physical,
                host.device.clone(),
                host.family,
                host.enabled,
                None,
            )
        }
        .expect("Device::from_host");
        assert!(!vk.names_objects());
        let vk = if named {
            let shared = vk.clone();
            // SAFETY: the host's instance has VK_EXT_debug_utils (Host::new asserts it).
            let refused = unsafe { shared.with_debug_names() };
            assert!(
                matches!(&refused, Err(vkphong::Error::Usage(m)) if m.contains("only reference")),
                "{test}: a shared device was not refused: {:?}",
                refused.err()
            );
            // SAFETY: as above.
            unsafe { vk.with_debug_names() }.expect("with_debug_names")
        } else {
            vk
        };
        assert_eq!(vk.names_objects(), named);
        let pass = LightingPass::new(&vk, LightingPassDesc::default()).expect("LightingPass::new");
        println!("{test}: named {named}: a leaked pass; the validation messages below are expected");
        std::mem::forget(pass);
        std::mem::forget(vk);
        let messages = host.finish();
        assert!(!messages.is_empty(), "{test}: the leaked pass was not reported");
        let mention = messages.iter().any(|m| m.contains("vkphong"));
        assert_eq!(mention, named, "{test}: named {named}, but the messages were: {messages:?}");
    }
}

#[test]
fn a_thousand_passes_do_not_grow_resident_memory() {
    let _serial = serial();
    let test = "embed_rss";
    let Some(host) = Host::full(test) else { return };
    let vk = host.vkphong();
    // Compile once (the driver's compiler state is then warm), outside the loop.
    let (_, scene) = synthetic(16, 9, 8, 1);
    let mut first = LightingPass::new(&vk, LightingPassDesc::default()).expect("pass");
    first.prepare(&scene).expect("prepare");
    drop(first);
    let t = std::time::Instant::now();
    let mut after_100 = 0;
    for i in 1..=1000 {
        let pass = LightingPass::new(&vk, LightingPassDesc::default()).expect("LightingPass::new");
        drop(pass);
        if i == 100 {
            after_100 = vm_rss_kib();
        }
    }
    let after_1000 = vm_rss_kib();
    let growth = after_1000 as i64 - after_100 as i64;
    let secs = t.elapsed().as_secs_f64();
    println!("{test}: VmRSS after 100 passes {after_100} KiB, after 1000 passes {after_1000} KiB");
    println!("{test}: growth {growth} KiB over 900 passes ({secs:.1} s for 1000 new + drop)");
    assert!(growth <= 4096, "{test}: resident memory grew by {growth} KiB over 900 passes");
    drop(vk);
    assert_quiet(test, &host.finish());
}

// `LightingPass` and `Device` may move between threads (compile-time check).
const _: () = {
    const fn assert_send<T: Send>() {}
    assert_send::<LightingPass>();
    assert_send::<vkphong::gpu::Device>();
    assert_send::<Arc<vkphong::gpu::Device>>();
};

#[test]
fn two_passes_on_one_device_record_into_one_command_buffer() {
    let _serial = serial();
    let test = "embed_two_passes";
    let Some(host) = Host::full(test) else { return };
    let vk = host.vkphong();
    let (g, scene_a) = synthetic(64, 36, 8, 1);
    let scene_b = vkphong::synthetic::scene(4, 2, 64.0 / 36.0);
    let pass_a = LightingPass::new(&vk, LightingPassDesc::default()).expect("pass a");
    let mut pass_b =
        LightingPass::new(&vk, LightingPassDesc { specialize: false, ..Default::default() }).expect("pass b");
    // Pass a is prepared on another thread and comes back.
    let scene = scene_a.clone();
    let mut pass_a = std::thread::spawn(move || {
        let mut p = pass_a;
        p.prepare(&scene).expect("prepare on another thread");
        p
    })
    .join()
    .expect("thread");
    pass_b.prepare(&scene_b).expect("prepare");
    let gb = HostGBuffer::upload(&host, &g);
    let out_a = output(&host, g.len(), 16);
    let out_b = output(&host, g.len(), 16);
    let cmd = host.begin();
    record(&mut pass_a, cmd, &gb.inputs(0, &scene_a, &out_a)).expect("record a");
    record(&mut pass_b, cmd, &gb.inputs(0, &scene_b, &out_b)).expect("record b");
    host.end(cmd);
    host.submit_and_wait(&[cmd]);
    check_output(&format!("{test}-a"), &out_a, &g, &scene_a);
    check_output(&format!("{test}-b"), &out_b, &g, &scene_b);
    finish_buffers(test, host, vec![pass_a, pass_b], vk, gb, vec![out_a, out_b]);
}

#[test]
fn several_views_of_one_frame_record_into_one_submission() {
    let _serial = serial();
    let test = "embed_views";
    let Some(host) = Host::full(test) else { return };
    let vk = host.vkphong();
    // Three views of one frame (a warm rig, a cool rig and a Blinn-Phong one), each recorded into the
    // same command buffer with its own `view`: every view keeps its own lights until the GPU reads them.
    let (g, warm) = synthetic(64, 40, 8, 1);
    let cool = vkphong::synthetic::scene(3, 2, 64.0 / 40.0);
    let blinn = Scene { specular: vkphong::model::SpecularModel::BlinnPhong, ..cool.clone() };
    let scenes = [&warm, &cool, &blinn];
    let references = scenes.map(|s| vkphong::reference::shade(&g, s).expect("reference"));
    let mut pass =
        LightingPass::new(&vk, LightingPassDesc { frames_in_flight: 1, ..Default::default() }).expect("pass");
    let gb = HostGBuffer::upload(&host, &g);
    let mut outs: Vec<HostBuffer> = scenes.iter().map(|_| output(&host, g.len(), 16)).collect();
    // Twice: the second round reuses every view's slot after the first round's fence.
    for round in 0..2 {
        for o in &mut outs {
            o.fill_zero();
        }
        let cmd = host.begin();
        // Views need not be consecutive: 0, 7 and 3.
        for (k, s) in scenes.iter().enumerate() {
            let inputs = FrameInputs { view: [0, 7, 3][k], ..gb.inputs(0, s, &outs[k]) };
            record(&mut pass, cmd, &inputs).expect("record");
        }
        host.end(cmd);
        host.submit_and_wait(&[cmd]);
        for (v, out) in outs.iter().enumerate() {
            let name = format!("{test}-round{round}-view{v}");
            common::check_image(&name, g.width, g.height, &out.pixels(g.len()), &references[v], TOL);
        }
    }
    // A runaway view index is an error, not an allocation spree.
    let bad = FrameInputs { view: vkphong::shade::MAX_VIEWS, ..gb.inputs(0, &warm, &outs[0]) };
    let cmd = host.begin();
    let e = record(&mut pass, cmd, &bad).expect_err("view out of range");
    assert!(e.to_string().contains("view 256 is out of range"), "{e}");
    host.end(cmd);
    host.submit_and_wait(&[cmd]);
    finish_buffers(test, host, vec![pass], vk, gb, outs.into_iter().collect());
}
