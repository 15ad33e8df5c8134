//! Criterion bench of the host cost of `LightingPass::record` per frame on a host-created device, with
//! 256 point lights (+1 directional) and with 8, on a 1920x1080 G-buffer in host buffers.
//!
//! Each iteration is one frame of an embedding renderer: reset and begin the host's command buffer,
//! `record` (which writes the frame slot's lights, materials and descriptors and records the barrier
//! and dispatches), end the command buffer. Nothing is submitted in the timed part; the pipelines
//! are compiled before timing (`prepare`). A second benchmark per light count times the `record` call
//! alone. The bar: at most 50 us per frame with 256 lights.
//!
//! `cargo bench --bench record` measures. `cargo test --bench record` (no `--bench` argument) runs
//! each benchmark once on a 64x36 G-buffer. Before timing, one frame per light count is recorded,
//! submitted and waited for, so with `VKPHONG_VALIDATION=1` (validation and synchronisation
//! validation on; any warning or error fails the run) the recorded commands are validated too.

use std::ffi::{c_void, CStr};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ash::vk;
use criterion::{BenchmarkId, Criterion};
use gpu_allocator::vulkan::{
    Allocation, AllocationCreateDesc, AllocationScheme, Allocator, AllocatorCreateDesc,
};
use gpu_allocator::MemoryLocation;
use vkphong::gpu::EnabledFeatures;
use vkphong::shade::layout::{self, BufferEncoding};
use vkphong::shade::BufferRange;
use vkphong::{FrameInputs, LightingPass, LightingPassDesc};

const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// Validation warnings and errors seen (with `VKPHONG_VALIDATION=1`).
static MESSAGES: AtomicUsize = AtomicUsize::new(0);

/// Ends the bench with a message and a failing exit status.
fn fail(msg: &str) -> ! {
    eprintln!("record bench: {msg}");
    std::process::exit(1)
}

/// Prints and counts validation warnings and errors.
///
/// # Safety
/// Called by the validation layer with valid callback data for the duration of the call.
unsafe extern "system" fn on_message(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    _types: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    _user: *mut c_void,
) -> vk::Bool32 {
    let serious =
        vk::DebugUtilsMessageSeverityFlagsEXT::WARNING | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR;
    if severity.intersects(serious) {
        MESSAGES.fetch_add(1, Ordering::SeqCst);
        // SAFETY: the layer passes a valid struct (or null) during the call.
        let text = unsafe { data.as_ref() }
            .filter(|d| !d.p_message.is_null())
            // SAFETY: a NUL-terminated string owned by the layer during the call.
            .map(|d| unsafe { CStr::from_ptr(d.p_message) }.to_string_lossy().into_owned())
            .unwrap_or_default();
        eprintln!("validation {severity:?}: {text}");
    }
    vk::FALSE
}

/// The embedding renderer's side: instance, device, queue, allocator, one resettable command buffer.
struct Host {
    cmd: vk::CommandBuffer,
    pool: vk::CommandPool,
    allocator: Option<Arc<Mutex<Allocator>>>,
    queue: vk::Queue,
    device: ash::Device,
    family: u32,
    physical: vk::PhysicalDevice,
    name: String,
    messenger: Option<(ash::ext::debug_utils::Instance, vk::DebugUtilsMessengerEXT)>,
    instance: ash::Instance,
    _entry: ash::Entry,
}

impl Host {
    fn new(validation: bool) -> Result<Host, String> {
        // SAFETY: loads the system Vulkan loader.
        let entry = unsafe { ash::Entry::load() }.map_err(|e| format!("no Vulkan loader: {e}"))?;
        if validation {
            // SAFETY: a plain loader query.
            let layers = unsafe { entry.enumerate_instance_layer_properties() }.unwrap_or_default();
            if !layers.iter().any(|l| l.layer_name_as_c_str() == Ok(VALIDATION_LAYER)) {
                return Err("VKPHONG_VALIDATION=1 but the validation layer is not installed".into());
            }
        }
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
                .pfn_user_callback(Some(on_message))
        };
        let layers = if validation { vec![VALIDATION_LAYER.as_ptr()] } else { Vec::new() };
        let exts = if validation {
            vec![vk::EXT_VALIDATION_FEATURES_NAME.as_ptr(), ash::ext::debug_utils::NAME.as_ptr()]
        } else {
            Vec::new()
        };
        let app = vk::ApplicationInfo::default()
            .application_name(c"vkphong record bench")
            .api_version(vk::API_VERSION_1_2);
        let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
        let mut features = vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
        let mut instance_messenger = messenger_info();
        let mut info = vk::InstanceCreateInfo::default()
            .application_info(&app)
            .enabled_layer_names(&layers)
            .enabled_extension_names(&exts);
        if validation {
            info = info.push_next(&mut features).push_next(&mut instance_messenger);
        }
        // SAFETY: the create info points at live locals.
        let instance =
            unsafe { entry.create_instance(&info, None) }.map_err(|r| format!("vkCreateInstance: {r}"))?;
        let messenger = if validation {
            let loader = ash::ext::debug_utils::Instance::new(&entry, &instance);
            // SAFETY: destroyed in Drop before the instance.
            let m = unsafe { loader.create_debug_utils_messenger(&messenger_info(), None) }
                .map_err(|r| format!("vkCreateDebugUtilsMessengerEXT: {r}"))?;
            Some((loader, m))
        } else {
            None
        };
        // SAFETY: valid instance.
        let pds = unsafe { instance.enumerate_physical_devices() }.unwrap_or_default();
        let found = pds.iter().find_map(|&pd| {
            // SAFETY: enumerated from this instance.
            let props = unsafe { instance.get_physical_device_properties(pd) };
            if props.api_version < vkphong::required_device_features().api_version {
                return None;
            }
            // SAFETY: as above.
            let families = unsafe { instance.get_physical_device_queue_family_properties(pd) };
            let family = families.iter().position(|f| f.queue_flags.contains(vk::QueueFlags::COMPUTE))?;
            let name = props.device_name_as_c_str().map(|s| s.to_string_lossy().into_owned()).ok()?;
            Some((pd, family as u32, name))
        });
        let Some((physical, family, name)) = found else {
            return Err("no Vulkan 1.2 device with a compute queue".into());
        };
        // The f32 kernels need no optional feature: the device enables none and says so.
        let priorities = [1.0f32];
        let queues =
            [vk::DeviceQueueCreateInfo::default().queue_family_index(family).queue_priorities(&priorities)];
        let dinfo = vk::DeviceCreateInfo::default().queue_create_infos(&queues);
        // SAFETY: `physical` belongs to `instance`.
        let device = unsafe { instance.create_device(physical, &dinfo, None) }
            .map_err(|r| format!("vkCreateDevice: {r}"))?;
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
        .map_err(|e| format!("allocator: {e}"))?;
        let pinfo = vk::CommandPoolCreateInfo::default()
            .queue_family_index(family)
            .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER);
        // SAFETY: valid device.
        let pool = unsafe { device.create_command_pool(&pinfo, None) }.map_err(|r| format!("pool: {r}"))?;
        let ainfo = vk::CommandBufferAllocateInfo::default()
            .command_pool(pool)
            .level(vk::CommandBufferLevel::PRIMARY)
            .command_buffer_count(1);
        // SAFETY: valid pool.
        let cmd = unsafe { device.allocate_command_buffers(&ainfo) }.map_err(|r| format!("cmd: {r}"))?[0];
        Ok(Host {
            cmd,
            pool,
            allocator: Some(Arc::new(Mutex::new(allocator))),
            queue,
            device,
            family,
            physical,
            name,
            messenger,
            instance,
            _entry: entry,
        })
    }

    fn allocator(&self) -> &Arc<Mutex<Allocator>> {
        self.allocator.as_ref().unwrap_or_else(|| fail("the allocator is gone"))
    }

    fn buffer(&self, bytes: u64, usage: vk::BufferUsageFlags, location: MemoryLocation) -> HostBuffer {
        let info = vk::BufferCreateInfo::default().size(bytes.max(16)).usage(usage);
        // SAFETY: valid device and create info.
        let buffer =
            unsafe { self.device.create_buffer(&info, None) }.unwrap_or_else(|r| fail(&r.to_string()));
        // SAFETY: just created on this device.
        let requirements = unsafe { self.device.get_buffer_memory_requirements(buffer) };
        let allocation = self
            .allocator()
            .lock()
            .unwrap_or_else(|_| fail("allocator mutex poisoned"))
            .allocate(&AllocationCreateDesc {
                name: "bench buffer",
                requirements,
                location,
                linear: true,
                allocation_scheme: AllocationScheme::GpuAllocatorManaged,
            })
            .unwrap_or_else(|e| fail(&e.to_string()));
        // SAFETY: the allocation fits and is bound nowhere else.
        unsafe { self.device.bind_buffer_memory(buffer, allocation.memory(), allocation.offset()) }
            .unwrap_or_else(|r| fail(&r.to_string()));
        HostBuffer { buffer, allocation: Some(allocation), size: bytes.max(16) }
    }

    fn destroy_buffer(&self, mut b: HostBuffer) {
        // SAFETY: the GPU work using it was waited for.
        unsafe { self.device.destroy_buffer(b.buffer, None) };
        if let (Some(a), Ok(mut alloc)) = (b.allocation.take(), self.allocator().lock()) {
            let _ = alloc.free(a);
        }
    }

    fn texel_view(&self, b: &HostBuffer, format: vk::Format) -> vk::BufferView {
        let info = vk::BufferViewCreateInfo::default().buffer(b.buffer).format(format).range(b.size);
        // SAFETY: the buffer has texel-buffer usage and holds `size` bytes.
        unsafe { self.device.create_buffer_view(&info, None) }.unwrap_or_else(|r| fail(&r.to_string()))
    }

    /// One frame's host work: reset and begin the command buffer, record, end.
    fn frame(&self, pass: &mut LightingPass, inputs: &FrameInputs<'_>) -> Duration {
        // SAFETY: the command buffer is not pending (nothing is submitted while benchmarking).
        unsafe { self.device.reset_command_buffer(self.cmd, vk::CommandBufferResetFlags::empty()) }
            .unwrap_or_else(|r| fail(&format!("vkResetCommandBuffer: {r}")));
        let begin = vk::CommandBufferBeginInfo::default().flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
        // SAFETY: reset above, so in the initial state.
        unsafe { self.device.begin_command_buffer(self.cmd, &begin) }
            .unwrap_or_else(|r| fail(&format!("vkBeginCommandBuffer: {r}")));
        let t = Instant::now();
        // SAFETY: the command buffer is recording on the host device; the inputs are this bench's
        // G-buffer and output, which outlive every submission (each is waited on), and the frame slot
        // is free because nothing recorded is pending.
        let info = unsafe { pass.record(self.cmd, inputs) }.unwrap_or_else(|e| fail(&format!("record: {e}")));
        let spent = t.elapsed();
        if info.compiled > 0 {
            fail("record compiled a pipeline: prepare did not cover the scene");
        }
        let b = [vk::MemoryBarrier::default()
            .src_access_mask(vk::AccessFlags::SHADER_WRITE)
            .dst_access_mask(vk::AccessFlags::HOST_READ)];
        // SAFETY: the command buffer is recording.
        unsafe {
            self.device.cmd_pipeline_barrier(
                self.cmd,
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::PipelineStageFlags::HOST,
                vk::DependencyFlags::empty(),
                &b,
                &[],
                &[],
            )
        };
        // SAFETY: as above.
        unsafe { self.device.end_command_buffer(self.cmd) }
            .unwrap_or_else(|r| fail(&format!("vkEndCommandBuffer: {r}")));
        spent
    }

    fn submit_and_wait(&self) {
        // SAFETY: a plain fence.
        let fence = unsafe { self.device.create_fence(&vk::FenceCreateInfo::default(), None) }
            .unwrap_or_else(|r| fail(&r.to_string()));
        let cmds = [self.cmd];
        let submit = [vk::SubmitInfo::default().command_buffers(&cmds)];
        // SAFETY: the command buffer is recorded; the queue is used by this thread only.
        unsafe { self.device.queue_submit(self.queue, &submit, fence) }
            .unwrap_or_else(|r| fail(&format!("vkQueueSubmit: {r}")));
        // SAFETY: the fence was submitted.
        unsafe { self.device.wait_for_fences(&[fence], true, u64::MAX) }
            .unwrap_or_else(|r| fail(&format!("vkWaitForFences: {r}")));
        // SAFETY: signalled, no pending use.
        unsafe { self.device.destroy_fence(fence, None) };
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        // SAFETY: every submission was waited for.
        unsafe { self.device.destroy_command_pool(self.pool, None) };
        match self.allocator.take().map(Arc::try_unwrap) {
            Some(Ok(a)) => drop(a),
            Some(Err(_)) => fail("vkphong still holds the allocator at shutdown"),
            None => {}
        }
        // SAFETY: every child object is destroyed.
        unsafe { self.device.destroy_device(None) };
        if let Some((loader, m)) = self.messenger.take() {
            // SAFETY: created from this instance.
            unsafe { loader.destroy_debug_utils_messenger(m, None) };
        }
        // SAFETY: every child of the instance is destroyed.
        unsafe { self.instance.destroy_instance(None) };
    }
}

struct HostBuffer {
    buffer: vk::Buffer,
    allocation: Option<Allocation>,
    size: u64,
}

impl HostBuffer {
    fn write(&mut self, data: &[u8]) {
        let dst = self.allocation.as_mut().and_then(|a| a.mapped_slice_mut());
        dst.unwrap_or_else(|| fail("buffer not host visible"))[..data.len()].copy_from_slice(data);
    }
}

fn main() {
    // Cargo passes `--bench` only under `cargo bench`; without it criterion runs each bench once.
    let measuring = std::env::args().any(|a| a == "--bench");
    let (w, h) = if measuring { (1920u32, 1080u32) } else { (64, 36) };
    let validation = std::env::var("VKPHONG_VALIDATION").is_ok_and(|v| v == "1");
    let host = match Host::new(validation) {
        Ok(h) => h,
        Err(e) => {
            if std::env::var("VKPHONG_REQUIRE_GPU").is_ok_and(|v| v == "1") {
                fail(&e);
            }
            println!("SKIPPED: record bench: {e}");
            return;
        }
    };
    println!("device: {}", host.name);
    println!("G-buffer {w}x{h} in host texel buffers; sample = host time per frame, nothing submitted");
    let on = "on (synchronisation validation too)";
    println!("validation {}", if validation { on } else { "off (VKPHONG_VALIDATION=1 turns it on)" });

    // SAFETY: the handles are valid and related, the device has Vulkan 1.2 and a compute queue of
    // `family`, no optional feature is enabled, and `vk` is dropped before `host`.
    let vk = unsafe {
        vkphong::gpu::Device::from_host(
            host.instance.clone(),
            host.physical,
            host.device.clone(),
            host.family,
            EnabledFeatures::default(),
            Some(host.allocator().clone()),
        )
    }
    .unwrap_or_else(|e| fail(&format!("Device::from_host: {e}")));

    // The G-buffer in the host's buffers, F32 texel layout; the output buffer.
    let g = vkphong::synthetic::gbuffer(w, h);
    let (pos, nrm) =
        layout::encode_gbuffer(&g, 0..h, BufferEncoding::F32, None).unwrap_or_else(|e| fail(&e.to_string()));
    let texel = vk::BufferUsageFlags::UNIFORM_TEXEL_BUFFER;
    let mut position = host.buffer(pos.len() as u64, texel, MemoryLocation::CpuToGpu);
    position.write(&pos);
    let mut normal = host.buffer(nrm.len() as u64, texel, MemoryLocation::CpuToGpu);
    normal.write(&nrm);
    let (pf, nf) = BufferEncoding::F32.formats();
    let position_view = host.texel_view(&position, pf);
    let normal_view = host.texel_view(&normal, nf.unwrap_or(pf));
    let out =
        host.buffer(g.len() as u64 * 16, vk::BufferUsageFlags::STORAGE_BUFFER, MemoryLocation::GpuToCpu);
    let out_range = BufferRange { buffer: out.buffer, offset: 0, range: out.size };

    let mut c = Criterion::default()
        .sample_size(50)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
    // vkphong enables plotters' ab_glyph fonts, which criterion's report plots then need as well.
    c = match vkphong::plot::register_font() {
        Ok(()) => c,
        Err(e) => {
            println!("criterion's plots are off: {e}");
            c.without_plots()
        }
    }
    .configure_from_args();

    for n in [256usize, 8] {
        let scene = vkphong::synthetic::scene(n, 1, w as f64 / h as f64);
        let mut pass = LightingPass::new(&vk, LightingPassDesc { frames_in_flight: 2, ..Default::default() })
            .unwrap_or_else(|e| fail(&format!("LightingPass::new: {e}")));
        let t = Instant::now();
        let compiled = pass.prepare(&scene).unwrap_or_else(|e| fail(&format!("prepare: {e}")));
        println!(
            "{n} point lights: {compiled} pipeline(s) compiled in {:.0} ms",
            t.elapsed().as_secs_f64() * 1e3
        );
        let inputs =
            |frame| FrameInputs::buffers(frame, &scene, [w, h], position_view, Some(normal_view), out_range);

        // Once outside the timing: record, submit and wait, so the validation layer (when on) checks
        // the very commands that are timed below.
        let t = Instant::now();
        host.frame(&mut pass, &inputs(0));
        host.submit_and_wait();
        println!(
            "{n} point lights: one frame recorded, submitted and shaded in {:.0} ms",
            t.elapsed().as_secs_f64() * 1e3
        );

        let mut group = c.benchmark_group(format!("record {n} point lights + 1 directional"));
        let mut frame = 0usize;
        group.bench_function(BenchmarkId::from_parameter("reset+begin+record+end"), |b| {
            b.iter(|| {
                frame ^= 1;
                host.frame(&mut pass, &inputs(frame))
            })
        });
        group.bench_function(BenchmarkId::from_parameter("record only"), |b| {
            b.iter_custom(|iters| {
                let mut total = Duration::ZERO;
                for _ in 0..iters {
                    frame ^= 1;
                    total += host.frame(&mut pass, &inputs(frame));
                }
                total
            })
        });
        group.finish();
        drop(pass);
    }
    c.final_summary();

    // SAFETY: nothing recorded with the views is pending.
    unsafe { host.device.destroy_buffer_view(position_view, None) };
    // SAFETY: as above.
    unsafe { host.device.destroy_buffer_view(normal_view, None) };
    host.destroy_buffer(position);
    host.destroy_buffer(normal);
    host.destroy_buffer(out);
    drop(vk);
    drop(host);
    let messages = MESSAGES.load(Ordering::SeqCst);
    if validation {
        println!("validation: {messages} warning(s) or error(s)");
    }
    if messages > 0 {
        std::process::exit(1);
    }
}
