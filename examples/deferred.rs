//! A minimal deferred renderer that embeds vkphong: the renderer owns the Vulkan instance, device,
//! queue, memory allocator, G-buffer images and command buffers; vkphong only records its lighting pass
//! into the renderer's command buffer.
//!
//! Read it top to bottom. `main` walks through the steps in order; the small helpers it calls (image,
//! buffer and barrier boilerplate) follow it at the end of the file.
//!
//! ```text
//! cargo run --example deferred [-- --out DIR]
//! ```
//!
//! writes `deferred.png` (frame 0, warm lights) and `deferred-1.png` (frame 1, cool lights). With the
//! Khronos validation layer installed, validation and synchronisation validation are on; any warning or
//! error makes the example exit with status 1.

use std::ffi::{c_void, CStr};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{anyhow, bail, Context as _};
use ash::vk;
use glam::{DMat4, DVec3};
use gpu_allocator::vulkan::{
    Allocation, AllocationCreateDesc, AllocationScheme, Allocator, AllocatorCreateDesc,
};
use gpu_allocator::MemoryLocation;
use vkphong::model::{Attenuation, DirectionalLight, Light, Material, PointLight, Space};
use vkphong::shade::{FrameInputs, GBufferInput, InputKind, LightingPass, LightingPassDesc, OutputKind};
use vkphong::shade::{OutputTarget, Precision, SpecularAccuracy};
use vkphong::{Scene, SpecularModel};

/// Size of the rendered image.
const WIDTH: u32 = 800;
const HEIGHT: u32 = 450;
/// Frames in flight: each has its own command buffer, fence, G-buffer, output image and readback buffer,
/// and vkphong keeps its own per-frame uniform buffers for each (`LightingPassDesc::frames_in_flight`).
const FRAMES: usize = 2;

/// The G-buffer formats. vkphong documents which formats it reads (see `vkphong::shade::InputKind`):
/// positions and normals in RGBA32F or RGBA16F, material ids in R32UI, R16UI or R8UI. This renderer
/// keeps full-precision positions, half-precision normals and 16-bit material ids.
const POSITION_FORMAT: vk::Format = vk::Format::R32G32B32A32_SFLOAT;
const NORMAL_FORMAT: vk::Format = vk::Format::R16G16B16A16_SFLOAT;
const MATERIAL_FORMAT: vk::Format = vk::Format::R16_UINT;
const DEPTH_FORMAT: vk::Format = vk::Format::D32_SFLOAT;
/// vkphong's image output is an RGBA32F storage image (RGB + coverage).
const OUTPUT_FORMAT: vk::Format = vk::Format::R32G32B32A32_SFLOAT;

/// Validation warnings and errors seen by the debug messenger.
static VALIDATION_MESSAGES: AtomicUsize = AtomicUsize::new(0);

fn main() -> anyhow::Result<()> {
    let t_start = Instant::now();
    let out_dir = parse_out_dir()?;

    // ---------------------------------------------------------------------------------------------
    // 1. The instance, with the validation layer and a debug messenger when they are installed.
    // ---------------------------------------------------------------------------------------------
    // SAFETY: loads the system Vulkan loader; `entry` keeps it loaded until it is dropped at the end.
    let entry = unsafe { ash::Entry::load() }.context("loading the Vulkan loader (libvulkan1)")?;
    const VALIDATION: &CStr = c"VK_LAYER_KHRONOS_validation";
    // SAFETY: a plain query of the loader.
    let layers = unsafe { entry.enumerate_instance_layer_properties() }?;
    let validation = layers.iter().any(|l| l.layer_name_as_c_str() == Ok(VALIDATION));
    if !validation {
        println!("note: VK_LAYER_KHRONOS_validation is not installed; running without validation");
    }
    // The layer brings its own instance extensions: VK_EXT_debug_utils for the messenger and
    // VK_EXT_validation_features, which turns on synchronisation validation (it checks every barrier
    // below, and vkphong's).
    let layer_extensions = if validation {
        // SAFETY: a plain query of the loader for the layer's extensions.
        unsafe { entry.enumerate_instance_extension_properties(Some(VALIDATION)) }?
    } else {
        Vec::new()
    };
    let layer_has = |name: &CStr| layer_extensions.iter().any(|e| e.extension_name_as_c_str() == Ok(name));
    let debug_utils = layer_has(ash::ext::debug_utils::NAME);
    let sync_validation = layer_has(vk::EXT_VALIDATION_FEATURES_NAME);
    let mut layer_names = Vec::new();
    let mut extension_names = Vec::new();
    if validation {
        layer_names.push(VALIDATION.as_ptr());
    }
    if sync_validation {
        extension_names.push(vk::EXT_VALIDATION_FEATURES_NAME.as_ptr());
    }
    if debug_utils {
        extension_names.push(ash::ext::debug_utils::NAME.as_ptr());
    }
    let app = vk::ApplicationInfo::default()
        .application_name(c"vkphong deferred example")
        .api_version(vk::API_VERSION_1_2);
    // The messenger's settings. A copy chained into the instance create info also reports problems of
    // vkCreateInstance and vkDestroyInstance themselves (chaining links it to the other structs, so
    // the messenger proper is created from a fresh copy below).
    let messenger_info = || {
        vk::DebugUtilsMessengerCreateInfoEXT::default()
            .message_severity(
                vk::DebugUtilsMessageSeverityFlagsEXT::WARNING | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
            )
            .message_type(
                vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                    | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                    | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
            )
            .pfn_user_callback(Some(on_validation_message))
    };
    let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
    let mut validation_features = vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
    let mut instance_messenger_info = messenger_info();
    let mut instance_info = vk::InstanceCreateInfo::default()
        .application_info(&app)
        .enabled_layer_names(&layer_names)
        .enabled_extension_names(&extension_names);
    if sync_validation {
        instance_info = instance_info.push_next(&mut validation_features);
    }
    if debug_utils {
        instance_info = instance_info.push_next(&mut instance_messenger_info);
    }
    // SAFETY: every pointer in the create info refers to locals that outlive the call.
    let instance = unsafe { entry.create_instance(&instance_info, None) }.context("vkCreateInstance")?;
    let debug_loader = ash::ext::debug_utils::Instance::new(&entry, &instance);
    let messenger = if debug_utils {
        // SAFETY: the callback is a plain function; the messenger is destroyed before the instance.
        Some(unsafe { debug_loader.create_debug_utils_messenger(&messenger_info(), None) }?)
    } else {
        None
    };

    // ---------------------------------------------------------------------------------------------
    // 2. A physical device with Vulkan 1.2 and one queue family that does both graphics (our raster
    //    pass) and compute (vkphong's lighting pass), so one command buffer can hold the whole frame.
    // ---------------------------------------------------------------------------------------------
    let required = vkphong::required_device_features();
    // SAFETY: valid instance.
    let physical_devices = unsafe { instance.enumerate_physical_devices() }?;
    let mut chosen = None;
    for &pd in &physical_devices {
        // SAFETY: `pd` was enumerated from `instance`.
        let props = unsafe { instance.get_physical_device_properties(pd) };
        if props.api_version < required.api_version {
            continue;
        }
        // SAFETY: as above.
        let families = unsafe { instance.get_physical_device_queue_family_properties(pd) };
        let wanted = vk::QueueFlags::GRAPHICS | vk::QueueFlags::COMPUTE;
        if let Some(family) = families.iter().position(|f| f.queue_flags.contains(wanted)) {
            // Prefer a discrete GPU; otherwise keep the first device that works (lavapipe here).
            let discrete = props.device_type == vk::PhysicalDeviceType::DISCRETE_GPU;
            if chosen.is_none() || discrete {
                chosen = Some((pd, family as u32, props));
            }
        }
    }
    let (physical, queue_family, props) =
        chosen.ok_or_else(|| anyhow!("no Vulkan 1.2 device with a graphics + compute queue"))?;
    let device_name =
        props.device_name_as_c_str().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    println!("device: {device_name}");
    // Check that the device can use our formats the way we use them (most of these are guaranteed by
    // the spec, the depth format is not).
    let attachment_read = vk::FormatFeatureFlags::COLOR_ATTACHMENT | vk::FormatFeatureFlags::SAMPLED_IMAGE;
    let storage_copy = vk::FormatFeatureFlags::STORAGE_IMAGE | vk::FormatFeatureFlags::TRANSFER_SRC;
    for (format, features, what) in [
        (POSITION_FORMAT, attachment_read, "position"),
        (NORMAL_FORMAT, attachment_read, "normal"),
        (MATERIAL_FORMAT, attachment_read, "material"),
        (DEPTH_FORMAT, vk::FormatFeatureFlags::DEPTH_STENCIL_ATTACHMENT, "depth"),
        (OUTPUT_FORMAT, storage_copy, "output"),
    ] {
        // SAFETY: `physical` belongs to `instance`.
        let fp = unsafe { instance.get_physical_device_format_properties(physical, format) };
        if !fp.optimal_tiling_features.contains(features) {
            bail!("{device_name} cannot use {format:?} as the {what} image ({features:?})");
        }
    }

    // ---------------------------------------------------------------------------------------------
    // 3. The logical device. vkphong says what it needs before the device exists: Vulkan 1.2, no
    //    extensions, and shaderFloat16 / shaderFloat64 for its f16 / f64 kernels only. We enable
    //    those two where the hardware has them and tell vkphong exactly what we enabled.
    // ---------------------------------------------------------------------------------------------
    let mut supported12 = vk::PhysicalDeviceVulkan12Features::default();
    let mut supported = vk::PhysicalDeviceFeatures2::default().push_next(&mut supported12);
    // SAFETY: `physical` belongs to `instance`; the chain holds valid structs.
    unsafe { instance.get_physical_device_features2(physical, &mut supported) };
    let has_float64 = supported.features.shader_float64 == vk::TRUE;
    let has_float16 = supported12.shader_float16 == vk::TRUE;
    let enabled = vkphong::gpu::EnabledFeatures {
        shader_float16: required.for_f16.shader_float16 && has_float16,
        shader_float64: required.for_f64.shader_float64 && has_float64,
        // Light culling's tail estimate is not used here (it needs VK_EXT_shader_atomic_float).
        shared_float32_atomic_add: false,
        // The G-buffer is sampled in SHADER_READ_ONLY_OPTIMAL, which needs no synchronization2.
        synchronization2: false,
    };
    let mut features12 = vk::PhysicalDeviceVulkan12Features::default().shader_float16(enabled.shader_float16);
    let features = vk::PhysicalDeviceFeatures::default().shader_float64(enabled.shader_float64);
    let device_extensions: Vec<_> = required.extensions.iter().map(|e| e.as_ptr()).collect();
    let priorities = [1.0f32];
    let queue_info =
        [vk::DeviceQueueCreateInfo::default().queue_family_index(queue_family).queue_priorities(&priorities)];
    let device_info = vk::DeviceCreateInfo::default()
        .queue_create_infos(&queue_info)
        .enabled_extension_names(&device_extensions)
        .enabled_features(&features)
        .push_next(&mut features12);
    // SAFETY: `physical` belongs to `instance`; the create info points at live locals.
    let device = unsafe { instance.create_device(physical, &device_info, None) }.context("vkCreateDevice")?;
    // SAFETY: the device was created with one queue of this family.
    let queue = unsafe { device.get_device_queue(queue_family, 0) };
    println!("enabled: shaderFloat16 {}, shaderFloat64 {}", enabled.shader_float16, enabled.shader_float64);

    // ---------------------------------------------------------------------------------------------
    // 4. Our memory allocator, shared with vkphong so that all memory comes from one place.
    // ---------------------------------------------------------------------------------------------
    let allocator = Arc::new(Mutex::new(Allocator::new(&AllocatorCreateDesc {
        instance: instance.clone(),
        device: device.clone(),
        physical_device: physical,
        debug_settings: Default::default(),
        buffer_device_address: false,
        allocation_sizes: Default::default(),
    })?));

    // ---------------------------------------------------------------------------------------------
    // 5. vkphong on our device. It never touches our queue: it only records into command buffers we
    //    give it. `from_host` is unsafe because vkphong trusts these handles and our feature list.
    // ---------------------------------------------------------------------------------------------
    // SAFETY: the handles are valid and related, the device has Vulkan 1.2 and a queue of
    // `queue_family`, `enabled` is exactly what we enabled, and the device outlives `vk_phong` (it is
    // dropped in step 11 before the device is destroyed).
    let vk_phong = unsafe {
        vkphong::gpu::Device::from_host(
            instance.clone(),
            physical,
            device.clone(),
            queue_family,
            enabled,
            Some(allocator.clone()),
        )
    }?;

    // ---------------------------------------------------------------------------------------------
    // 6. The scene: a ground plane and three spheres from vkphong's mesh helpers (Z is up: the plane
    //    lies in z = 0 facing +Z and the spheres have their poles on Z), four materials, and two light
    //    sets, warm for frame 0 and cool for frame 1.
    // ---------------------------------------------------------------------------------------------
    let mut mesh = vkphong::mesh::plane([0.0, 0.0, 0.0], 6.0, 0);
    mesh.append(vkphong::mesh::uv_sphere([-1.8, 0.4, 1.0], 1.0, 96, 48, 1));
    mesh.append(vkphong::mesh::uv_sphere([0.9, -0.9, 0.7], 0.7, 96, 48, 2));
    mesh.append(vkphong::mesh::uv_sphere([1.4, 1.8, 1.2], 1.2, 96, 48, 3));
    let material = |kd: DVec3, ks: f64, shininess: f64| Material {
        name: None,
        ka: kd * 0.3,
        kd,
        ks: DVec3::splat(ks),
        shininess,
    };
    let materials = vec![
        material(DVec3::new(0.32, 0.32, 0.3), 0.1, 8.0),
        material(DVec3::new(0.8, 0.15, 0.1), 0.5, 48.0),
        material(DVec3::new(0.2, 0.65, 0.25), 0.3, 16.0),
        material(DVec3::new(0.15, 0.3, 0.85), 0.8, 128.0),
    ];
    // The camera: Z up, looking at the middle of the scene.
    let eye = DVec3::new(6.5, -7.5, 5.0);
    let world_to_view = DMat4::look_at_rh(eye, DVec3::new(0.0, 0.2, 0.6), DVec3::Z);
    let aspect = WIDTH as f64 / HEIGHT as f64;
    // Vulkan's clip space has y pointing down and depth in 0..1: glam's `perspective_rh` gives the
    // depth range, and flipping y makes "up" in the world "up" in the image (the same matrix as
    // `vkphong::render::View::view_proj`). The flip also keeps counter-clockwise triangles
    // counter-clockwise on screen.
    let proj = DMat4::perspective_rh(40f64.to_radians(), aspect, 0.5, 40.0);
    let view_proj = DMat4::from_scale(DVec3::new(1.0, -1.0, 1.0)) * proj * world_to_view;
    let point = |position: DVec3, color: DVec3| {
        Light::Point(PointLight {
            range: None,
            position,
            diffuse: color,
            specular: color,
            attenuation: Attenuation { a: 0.01, b: 0.05, c: 1.0 },
            space: Space::World,
        })
    };
    let sun = |direction: DVec3, color: DVec3| {
        Light::Directional(DirectionalLight {
            direction,
            diffuse: color,
            specular: color,
            space: Space::World,
        })
    };
    let scene = |lights: Vec<Light>| Scene {
        eye,
        ambient: DVec3::splat(0.04),
        specular: SpecularModel::Phong,
        materials: materials.clone(),
        lights,
        view_to_world: Some(world_to_view.inverse()),
    };
    let scenes = [
        scene(vec![
            point(DVec3::new(-3.0, -3.0, 4.0), DVec3::new(1.0, 0.65, 0.35)),
            point(DVec3::new(3.5, -1.0, 2.5), DVec3::new(0.9, 0.45, 0.2)),
            sun(DVec3::new(-0.3, 0.5, -1.0), DVec3::new(0.35, 0.25, 0.15)),
        ]),
        scene(vec![
            point(DVec3::new(-3.0, -3.0, 4.0), DVec3::new(0.3, 0.55, 1.0)),
            point(DVec3::new(3.5, -1.0, 2.5), DVec3::new(0.25, 0.8, 0.9)),
            point(DVec3::new(0.0, 4.0, 3.0), DVec3::new(0.5, 0.4, 0.9)),
            sun(DVec3::new(0.4, 0.3, -1.0), DVec3::new(0.12, 0.15, 0.25)),
        ]),
    ];

    // Vertex and index buffers in host-visible memory (simple; a real renderer would stage them into
    // device-local memory on a discrete GPU).
    let vertex_bytes: &[u8] = bytemuck::cast_slice(&mesh.vertices);
    let index_bytes: &[u8] = bytemuck::cast_slice(&mesh.indices);
    let mut vertices = HostBuffer::new(
        &device,
        &allocator,
        "vertices",
        vertex_bytes.len() as u64,
        vk::BufferUsageFlags::VERTEX_BUFFER,
        MemoryLocation::CpuToGpu,
    )?;
    vertices.write(vertex_bytes)?;
    let mut indices = HostBuffer::new(
        &device,
        &allocator,
        "indices",
        index_bytes.len() as u64,
        vk::BufferUsageFlags::INDEX_BUFFER,
        MemoryLocation::CpuToGpu,
    )?;
    indices.write(index_bytes)?;

    // ---------------------------------------------------------------------------------------------
    // 7. The G-buffer raster pass: a render pass with three colour attachments (position, normal,
    //    material) and depth, and a graphics pipeline that writes them.
    // ---------------------------------------------------------------------------------------------
    let attachment = |format: vk::Format, store: bool, final_layout: vk::ImageLayout| {
        vk::AttachmentDescription::default()
            .format(format)
            .samples(vk::SampleCountFlags::TYPE_1)
            .load_op(vk::AttachmentLoadOp::CLEAR)
            .store_op(if store { vk::AttachmentStoreOp::STORE } else { vk::AttachmentStoreOp::DONT_CARE })
            .stencil_load_op(vk::AttachmentLoadOp::DONT_CARE)
            .stencil_store_op(vk::AttachmentStoreOp::DONT_CARE)
            .initial_layout(vk::ImageLayout::UNDEFINED)
            .final_layout(final_layout)
    };
    // The render pass leaves the G-buffer in SHADER_READ_ONLY_OPTIMAL, the layout vkphong samples it in.
    let read_only = vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL;
    let attachments = [
        attachment(POSITION_FORMAT, true, read_only),
        attachment(NORMAL_FORMAT, true, read_only),
        attachment(MATERIAL_FORMAT, true, read_only),
        attachment(DEPTH_FORMAT, false, vk::ImageLayout::DEPTH_STENCIL_ATTACHMENT_OPTIMAL),
    ];
    let color_refs = [0, 1, 2].map(|attachment| vk::AttachmentReference {
        attachment,
        layout: vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL,
    });
    let depth_ref =
        vk::AttachmentReference { attachment: 3, layout: vk::ImageLayout::DEPTH_STENCIL_ATTACHMENT_OPTIMAL };
    let subpasses = [vk::SubpassDescription::default()
        .pipeline_bind_point(vk::PipelineBindPoint::GRAPHICS)
        .color_attachments(&color_refs)
        .depth_stencil_attachment(&depth_ref)];
    let dependencies = [
        // Before the pass: when a frame slot is reused, the previous use of its G-buffer (vkphong's
        // compute reads, the depth writes) must be finished before the attachments are cleared.
        vk::SubpassDependency {
            src_subpass: vk::SUBPASS_EXTERNAL,
            dst_subpass: 0,
            src_stage_mask: vk::PipelineStageFlags::COMPUTE_SHADER
                | vk::PipelineStageFlags::LATE_FRAGMENT_TESTS,
            dst_stage_mask: vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT
                | vk::PipelineStageFlags::EARLY_FRAGMENT_TESTS
                | vk::PipelineStageFlags::LATE_FRAGMENT_TESTS,
            src_access_mask: vk::AccessFlags::DEPTH_STENCIL_ATTACHMENT_WRITE,
            dst_access_mask: vk::AccessFlags::COLOR_ATTACHMENT_WRITE
                | vk::AccessFlags::DEPTH_STENCIL_ATTACHMENT_READ
                | vk::AccessFlags::DEPTH_STENCIL_ATTACHMENT_WRITE,
            dependency_flags: vk::DependencyFlags::empty(),
        },
        // After the pass: the colour writes are made available and the images move to
        // SHADER_READ_ONLY_OPTIMAL after them. Making them visible to compute is left to the barrier
        // vkphong records when we pass `FrameInputs::wait` (step 9).
        vk::SubpassDependency {
            src_subpass: 0,
            dst_subpass: vk::SUBPASS_EXTERNAL,
            src_stage_mask: vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT,
            dst_stage_mask: vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT,
            src_access_mask: vk::AccessFlags::COLOR_ATTACHMENT_WRITE,
            dst_access_mask: vk::AccessFlags::empty(),
            dependency_flags: vk::DependencyFlags::empty(),
        },
    ];
    let render_pass_info = vk::RenderPassCreateInfo::default()
        .attachments(&attachments)
        .subpasses(&subpasses)
        .dependencies(&dependencies);
    // SAFETY: valid device; the create info points at live locals.
    let render_pass = unsafe { device.create_render_pass(&render_pass_info, None) }?;

    // The shaders. A real renderer brings its own G-buffer shaders; this example borrows the ones
    // vkphong embeds for its `render` command (SPIR-V in `vkphong::shaders::ALL`). Their interface:
    // vertex input `vkphong::mesh::Vertex` (vec3 position, vec3 normal, uint material; 28 bytes),
    // push constants { mat4 view_proj; vec4 eye; } for both stages (eye.w: a depth below which
    // fragments are discarded, for reversed depth; 0 for none), outputs position, normal, material.
    let spirv = |name: &str| {
        vkphong::shaders::ALL
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, code)| *code)
            .ok_or_else(|| anyhow!("vkphong has no shader {name}"))
    };
    let module = |bytes: &[u8]| -> anyhow::Result<vk::ShaderModule> {
        // SPIR-V is a stream of 32-bit words; read_spv copies the bytes into aligned words.
        let code = ash::util::read_spv(&mut std::io::Cursor::new(bytes))?;
        let info = vk::ShaderModuleCreateInfo::default().code(&code);
        // SAFETY: valid SPIR-V from vkphong's build.
        Ok(unsafe { device.create_shader_module(&info, None) }?)
    };
    let vertex_shader = module(spirv("gbuffer.vert")?)?;
    let fragment_shader = module(spirv("gbuffer.frag")?)?;
    let push_range = [vk::PushConstantRange::default()
        .stage_flags(vk::ShaderStageFlags::VERTEX | vk::ShaderStageFlags::FRAGMENT)
        .size(std::mem::size_of::<RasterPush>() as u32)];
    let layout_info = vk::PipelineLayoutCreateInfo::default().push_constant_ranges(&push_range);
    // SAFETY: valid device.
    let raster_layout = unsafe { device.create_pipeline_layout(&layout_info, None) }?;
    let stages = [
        vk::PipelineShaderStageCreateInfo::default()
            .stage(vk::ShaderStageFlags::VERTEX)
            .module(vertex_shader)
            .name(c"main"),
        vk::PipelineShaderStageCreateInfo::default()
            .stage(vk::ShaderStageFlags::FRAGMENT)
            .module(fragment_shader)
            .name(c"main"),
    ];
    let vertex_bindings = [vk::VertexInputBindingDescription {
        binding: 0,
        stride: std::mem::size_of::<vkphong::mesh::Vertex>() as u32,
        input_rate: vk::VertexInputRate::VERTEX,
    }];
    let attribute = |location: u32, format: vk::Format, offset: u32| vk::VertexInputAttributeDescription {
        location,
        binding: 0,
        format,
        offset,
    };
    let vertex_attributes = [
        attribute(0, vk::Format::R32G32B32_SFLOAT, 0),
        attribute(1, vk::Format::R32G32B32_SFLOAT, 12),
        attribute(2, vk::Format::R32_UINT, 24),
    ];
    let vertex_input = vk::PipelineVertexInputStateCreateInfo::default()
        .vertex_binding_descriptions(&vertex_bindings)
        .vertex_attribute_descriptions(&vertex_attributes);
    let input_assembly =
        vk::PipelineInputAssemblyStateCreateInfo::default().topology(vk::PrimitiveTopology::TRIANGLE_LIST);
    let viewports = [vk::Viewport {
        x: 0.0,
        y: 0.0,
        width: WIDTH as f32,
        height: HEIGHT as f32,
        min_depth: 0.0,
        max_depth: 1.0,
    }];
    let extent = vk::Extent2D { width: WIDTH, height: HEIGHT };
    let scissors = [vk::Rect2D { offset: vk::Offset2D { x: 0, y: 0 }, extent }];
    let viewport_state =
        vk::PipelineViewportStateCreateInfo::default().viewports(&viewports).scissors(&scissors);
    // No culling keeps it simple: the fragment shader flips the normal of back faces.
    let rasterization = vk::PipelineRasterizationStateCreateInfo::default()
        .polygon_mode(vk::PolygonMode::FILL)
        .cull_mode(vk::CullModeFlags::NONE)
        .front_face(vk::FrontFace::COUNTER_CLOCKWISE)
        .line_width(1.0);
    let multisample =
        vk::PipelineMultisampleStateCreateInfo::default().rasterization_samples(vk::SampleCountFlags::TYPE_1);
    let depth_stencil = vk::PipelineDepthStencilStateCreateInfo::default()
        .depth_test_enable(true)
        .depth_write_enable(true)
        .depth_compare_op(vk::CompareOp::LESS);
    let blend_attachments =
        [vk::PipelineColorBlendAttachmentState::default().color_write_mask(vk::ColorComponentFlags::RGBA); 3];
    let color_blend = vk::PipelineColorBlendStateCreateInfo::default().attachments(&blend_attachments);
    let pipeline_info = [vk::GraphicsPipelineCreateInfo::default()
        .stages(&stages)
        .vertex_input_state(&vertex_input)
        .input_assembly_state(&input_assembly)
        .viewport_state(&viewport_state)
        .rasterization_state(&rasterization)
        .multisample_state(&multisample)
        .depth_stencil_state(&depth_stencil)
        .color_blend_state(&color_blend)
        .layout(raster_layout)
        .render_pass(render_pass)
        .subpass(0)];
    // SAFETY: every object the create info names belongs to `device` and is alive.
    let raster_pipeline =
        unsafe { device.create_graphics_pipelines(vk::PipelineCache::null(), &pipeline_info, None) }
            .map_err(|(_, r)| anyhow!("vkCreateGraphicsPipelines: {r}"))?[0];

    // ---------------------------------------------------------------------------------------------
    // 8. Per-frame resources: the G-buffer images and framebuffer, the lit output image (a storage
    //    image vkphong writes), a readback buffer, a command buffer and a fence.
    // ---------------------------------------------------------------------------------------------
    let pool_info = vk::CommandPoolCreateInfo::default().queue_family_index(queue_family);
    // SAFETY: valid device; the family exists.
    let command_pool = unsafe { device.create_command_pool(&pool_info, None) }?;
    let alloc_info = vk::CommandBufferAllocateInfo::default()
        .command_pool(command_pool)
        .level(vk::CommandBufferLevel::PRIMARY)
        .command_buffer_count(FRAMES as u32);
    // SAFETY: `command_pool` was just created.
    let command_buffers = unsafe { device.allocate_command_buffers(&alloc_info) }?;
    let attachment_usage = vk::ImageUsageFlags::COLOR_ATTACHMENT | vk::ImageUsageFlags::SAMPLED;
    let mut frames = Vec::new();
    for (i, &cmd) in command_buffers.iter().enumerate() {
        let image = |format, usage, aspect, what: &str| {
            HostImage::new(&device, &allocator, &format!("frame {i} {what}"), format, extent, usage, aspect)
        };
        let color = vk::ImageAspectFlags::COLOR;
        let position = image(POSITION_FORMAT, attachment_usage, color, "position")?;
        let normal = image(NORMAL_FORMAT, attachment_usage, color, "normal")?;
        let material = image(MATERIAL_FORMAT, attachment_usage, color, "material")?;
        let depth = image(
            DEPTH_FORMAT,
            vk::ImageUsageFlags::DEPTH_STENCIL_ATTACHMENT,
            vk::ImageAspectFlags::DEPTH,
            "depth",
        )?;
        let output = image(
            OUTPUT_FORMAT,
            vk::ImageUsageFlags::STORAGE | vk::ImageUsageFlags::TRANSFER_SRC,
            color,
            "output",
        )?;
        let views = [position.view, normal.view, material.view, depth.view];
        let framebuffer_info = vk::FramebufferCreateInfo::default()
            .render_pass(render_pass)
            .attachments(&views)
            .width(WIDTH)
            .height(HEIGHT)
            .layers(1);
        // SAFETY: the views match the render pass's attachments in format and size.
        let framebuffer = unsafe { device.create_framebuffer(&framebuffer_info, None) }?;
        let readback = HostBuffer::new(
            &device,
            &allocator,
            &format!("frame {i} readback"),
            WIDTH as u64 * HEIGHT as u64 * 16,
            vk::BufferUsageFlags::TRANSFER_DST,
            MemoryLocation::GpuToCpu,
        )?;
        // SAFETY: a plain fence, unsignalled.
        let fence = unsafe { device.create_fence(&vk::FenceCreateInfo::default(), None) }?;
        frames.push(Frame { cmd, fence, framebuffer, position, normal, material, depth, output, readback });
    }

    // ---------------------------------------------------------------------------------------------
    // 9. vkphong's lighting pass: reads the G-buffer images, writes the output image, with its own
    //    uniform buffers per frame in flight. `prepare` compiles the kernels now rather than in the
    //    first `record`.
    // ---------------------------------------------------------------------------------------------
    let t_setup = Instant::now();
    let mut lighting = LightingPass::new(
        &vk_phong,
        LightingPassDesc {
            precision: Precision::F32,
            accuracy: SpecularAccuracy::Accurate,
            input: InputKind::Images,
            output: OutputKind::Image,
            frames_in_flight: FRAMES,
            // The remaining options (kernel specialisation, light culling, ...) keep their defaults.
            ..LightingPassDesc::default()
        },
    )?;
    let compiled: usize = scenes.iter().map(|s| lighting.prepare(s)).sum::<vkphong::Result<usize>>()?;
    let setup_ms = t_setup.elapsed().as_secs_f64() * 1e3;
    println!("lighting pass: {compiled} pipelines compiled in {setup_ms:.1} ms");

    // Record and submit both frames without waiting in between: frame 1 is recorded (and its lights
    // written into vkphong's frame-1 buffers) while frame 0 may still run on the GPU.
    let push = RasterPush {
        view_proj: view_proj.as_mat4().to_cols_array(),
        // eye.w = 0: no depth cut (this example's depth buffer is not reversed; see vkphong::shaders).
        eye: [eye.x as f32, eye.y as f32, eye.z as f32, 0.0],
    };
    let t_frames = Instant::now();
    let mut record_us = [0.0f64; FRAMES];
    for (k, frame) in frames.iter().enumerate() {
        let cmd = frame.cmd;
        let begin = vk::CommandBufferBeginInfo::default().flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
        // SAFETY: the command buffer is new (initial state).
        unsafe { device.begin_command_buffer(cmd, &begin) }?;

        // 9a. Rasterise the G-buffer. Background pixels keep the clear values: a zero normal tells
        //     vkphong there is no surface there.
        let clears = [
            vk::ClearValue { color: vk::ClearColorValue { float32: [0.0; 4] } },
            vk::ClearValue { color: vk::ClearColorValue { float32: [0.0; 4] } },
            vk::ClearValue { color: vk::ClearColorValue { uint32: [0; 4] } },
            vk::ClearValue { depth_stencil: vk::ClearDepthStencilValue { depth: 1.0, stencil: 0 } },
        ];
        let pass_begin = vk::RenderPassBeginInfo::default()
            .render_pass(render_pass)
            .framebuffer(frame.framebuffer)
            .render_area(scissors[0])
            .clear_values(&clears);
        // SAFETY: `cmd` is recording outside a render pass; the framebuffer was made for this pass.
        unsafe { device.cmd_begin_render_pass(cmd, &pass_begin, vk::SubpassContents::INLINE) };
        // SAFETY: a graphics pipeline of this render pass.
        unsafe { device.cmd_bind_pipeline(cmd, vk::PipelineBindPoint::GRAPHICS, raster_pipeline) };
        // SAFETY: 80 bytes within the layout's push-constant range, for both stages.
        unsafe {
            device.cmd_push_constants(
                cmd,
                raster_layout,
                vk::ShaderStageFlags::VERTEX | vk::ShaderStageFlags::FRAGMENT,
                0,
                bytemuck::bytes_of(&push),
            )
        };
        // SAFETY: the buffers hold the mesh; every index is below the vertex count.
        unsafe { device.cmd_bind_vertex_buffers(cmd, 0, &[vertices.buffer], &[0]) };
        // SAFETY: as above.
        unsafe { device.cmd_bind_index_buffer(cmd, indices.buffer, 0, vk::IndexType::UINT32) };
        // SAFETY: as above.
        unsafe { device.cmd_draw_indexed(cmd, mesh.indices.len() as u32, 1, 0, 0, 0) };
        // SAFETY: inside the render pass begun above.
        unsafe { device.cmd_end_render_pass(cmd) };

        // 9b. The output image goes to GENERAL, the layout vkphong writes storage images in. Its old
        //     contents do not matter (UNDEFINED); vkphong's kernel reads it back only to accumulate
        //     its own light chunks, hence SHADER_READ too.
        image_barrier(
            &device,
            cmd,
            frame.output.image,
            (vk::ImageLayout::UNDEFINED, vk::ImageLayout::GENERAL),
            (vk::PipelineStageFlags::TOP_OF_PIPE, vk::AccessFlags::empty()),
            (
                vk::PipelineStageFlags::COMPUTE_SHADER,
                vk::AccessFlags::SHADER_READ | vk::AccessFlags::SHADER_WRITE,
            ),
        );

        // 9c. The lighting pass. `wait` names the stage and access that produced the G-buffer, and
        //     vkphong begins with a barrier from them to its compute reads. `frame` picks vkphong's
        //     uniform buffers for this frame in flight; the lights of `scenes[k]` are written into them.
        let t_record = Instant::now();
        // SAFETY: `cmd` is recording on the device `vk` wraps, from a pool of its queue family; the
        // G-buffer and output views are frame `k`'s, in the layouts the barriers above leave them in,
        // and they and `lighting` live until both frames' fences are waited on (step 10); each frame
        // has its own vkphong slot `k`, recorded once.
        let info = unsafe {
            lighting.record(
                cmd,
                &FrameInputs {
                    frame: k,
                    view: 0,
                    scene: &scenes[k],
                    // The render pass leaves the G-buffer in SHADER_READ_ONLY_OPTIMAL (`GBufferInput::images`);
                    // `GBufferInput::Images { layout, .. }` names another layout, such as GENERAL.
                    gbuffer: GBufferInput::images(
                        frame.position.view,
                        frame.normal.view,
                        frame.material.view,
                    ),
                    output: OutputTarget::Image(frame.output.view),
                    extent: [WIDTH, HEIGHT],
                    origin: [0, 0],
                    base_index: 0,
                    row_stride: WIDTH,
                    full_extent: [WIDTH, HEIGHT],
                    inv_view_proj: None,
                    wait: Some((
                        vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT,
                        vk::AccessFlags::COLOR_ATTACHMENT_WRITE,
                    )),
                },
            )
        }?;
        record_us[k] = t_record.elapsed().as_secs_f64() * 1e6;
        println!(
            "frame {k}: {} lights, {} dispatch(es), recorded in {:.1} us",
            scenes[k].lights.len(),
            info.dispatches,
            record_us[k]
        );

        // 9d. vkphong leaves the output written by COMPUTE_SHADER / SHADER_WRITE in GENERAL. Here the
        //     frame ends by copying it into a host-visible buffer; a real renderer would tone-map or
        //     present it instead.
        image_barrier(
            &device,
            cmd,
            frame.output.image,
            (vk::ImageLayout::GENERAL, vk::ImageLayout::TRANSFER_SRC_OPTIMAL),
            (vk::PipelineStageFlags::COMPUTE_SHADER, vk::AccessFlags::SHADER_WRITE),
            (vk::PipelineStageFlags::TRANSFER, vk::AccessFlags::TRANSFER_READ),
        );
        let region = [vk::BufferImageCopy {
            buffer_offset: 0,
            buffer_row_length: 0,
            buffer_image_height: 0,
            image_subresource: vk::ImageSubresourceLayers {
                aspect_mask: vk::ImageAspectFlags::COLOR,
                mip_level: 0,
                base_array_layer: 0,
                layer_count: 1,
            },
            image_offset: vk::Offset3D { x: 0, y: 0, z: 0 },
            image_extent: vk::Extent3D { width: WIDTH, height: HEIGHT, depth: 1 },
        }];
        // SAFETY: the image is in TRANSFER_SRC_OPTIMAL and the buffer holds WIDTH x HEIGHT texels.
        unsafe {
            device.cmd_copy_image_to_buffer(
                cmd,
                frame.output.image,
                vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                frame.readback.buffer,
                &region,
            )
        };
        let to_host = [vk::MemoryBarrier::default()
            .src_access_mask(vk::AccessFlags::TRANSFER_WRITE)
            .dst_access_mask(vk::AccessFlags::HOST_READ)];
        // SAFETY: `cmd` is recording; a global memory barrier.
        unsafe {
            device.cmd_pipeline_barrier(
                cmd,
                vk::PipelineStageFlags::TRANSFER,
                vk::PipelineStageFlags::HOST,
                vk::DependencyFlags::empty(),
                &to_host,
                &[],
                &[],
            )
        };
        // SAFETY: `cmd` is recording.
        unsafe { device.end_command_buffer(cmd) }?;

        // 9e. Submit on our queue. vkphong never submits or waits: that is the renderer's job.
        let cmds = [cmd];
        let submit = [vk::SubmitInfo::default().command_buffers(&cmds)];
        // SAFETY: `cmd` is fully recorded; the queue is used by this thread only; the fence is unsignalled.
        unsafe { device.queue_submit(queue, &submit, frame.fence) }?;
    }

    // ---------------------------------------------------------------------------------------------
    // 10. Wait for both frames, read them back and write the PNGs.
    // ---------------------------------------------------------------------------------------------
    let fences: Vec<vk::Fence> = frames.iter().map(|f| f.fence).collect();
    // SAFETY: both fences were submitted above.
    unsafe { device.wait_for_fences(&fences, true, u64::MAX) }?;
    let frames_ms = t_frames.elapsed().as_secs_f64() * 1e3;
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    for (k, frame) in frames.iter().enumerate() {
        let bytes = frame.readback.mapped()?;
        let lit: &[[f32; 4]] = bytemuck::cast_slice(&bytes[..WIDTH as usize * HEIGHT as usize * 16]);
        // vkphong's alpha is coverage (0 where there is no surface); put the scene on a dark backdrop.
        let pixels: Vec<[f32; 4]> = lit
            .iter()
            .map(|p| if p[3] > 0.0 { [p[0], p[1], p[2], 1.0] } else { [0.02, 0.025, 0.035, 1.0] })
            .collect();
        let name = if k == 0 { "deferred.png".to_string() } else { format!("deferred-{k}.png") };
        let path = out_dir.join(name);
        vkphong::io::png::write(&path, WIDTH, HEIGHT, &pixels, Default::default())?;
        let covered = lit.iter().filter(|p| p[3] > 0.0).count();
        println!("wrote {} ({covered} lit pixels)", path.display());
        // The spheres and the floor cover most of the frame: a frame with less than a tenth covered
        // drew (or shaded) wrongly, and the example is part of the test suite.
        if covered * 10 < lit.len() {
            anyhow::bail!("{}: only {covered} of {} pixels are covered", path.display(), lit.len());
        }
    }
    println!(
        "timings: setup {setup_ms:.1} ms (pass + kernels); record {:.1} us (frame 0), {:.1} us (frame 1)",
        record_us[0], record_us[1]
    );
    println!(
        "timings: 2 frames from first record to both fences {frames_ms:.1} ms; whole run {:.1} ms",
        t_start.elapsed().as_secs_f64() * 1e3
    );

    // ---------------------------------------------------------------------------------------------
    // 11. Tear down in reverse order. Nothing is in flight any more (the fences signalled). vkphong's
    //     objects go first, while the device they were built on still exists; then ours; the
    //     allocator (its last reference) before the device; the messenger after the device, so the
    //     validation layer can still report objects left behind at vkDestroyDevice.
    // ---------------------------------------------------------------------------------------------
    drop(lighting);
    drop(vk_phong);
    for frame in frames {
        // SAFETY: the frame's work finished (its fence signalled), so nothing uses these objects.
        unsafe { device.destroy_fence(frame.fence, None) };
        // SAFETY: as above.
        unsafe { device.destroy_framebuffer(frame.framebuffer, None) };
        for image in [frame.position, frame.normal, frame.material, frame.depth, frame.output] {
            image.destroy(&device, &allocator);
        }
        frame.readback.destroy(&device, &allocator);
    }
    vertices.destroy(&device, &allocator);
    indices.destroy(&device, &allocator);
    // SAFETY: the command buffers are no longer pending; destroying the pool frees them.
    unsafe { device.destroy_command_pool(command_pool, None) };
    // SAFETY: no command buffer using these objects is pending any more.
    unsafe { device.destroy_pipeline(raster_pipeline, None) };
    // SAFETY: as above.
    unsafe { device.destroy_pipeline_layout(raster_layout, None) };
    // SAFETY: as above.
    unsafe { device.destroy_shader_module(vertex_shader, None) };
    // SAFETY: as above.
    unsafe { device.destroy_shader_module(fragment_shader, None) };
    // SAFETY: as above; the framebuffers using it are gone.
    unsafe { device.destroy_render_pass(render_pass, None) };
    // Every Arc clone (vkphong's included) is gone, so this frees the allocator's memory blocks.
    let allocator =
        Arc::try_unwrap(allocator).map_err(|_| anyhow!("the allocator is still shared at shutdown"))?;
    drop(allocator);
    // SAFETY: every child object of the device has been destroyed above.
    unsafe { device.destroy_device(None) };
    if let Some(m) = messenger {
        // SAFETY: created from this instance; the device it reported on is gone.
        unsafe { debug_loader.destroy_debug_utils_messenger(m, None) };
    }
    // SAFETY: every child object of the instance has been destroyed.
    unsafe { instance.destroy_instance(None) };

    let messages = VALIDATION_MESSAGES.load(Ordering::SeqCst);
    if validation {
        let sync = if sync_validation { " (synchronisation validation on)" } else { "" };
        println!("validation{sync}: {messages} warning(s) or error(s)");
    }
    if messages > 0 {
        std::process::exit(1);
    }
    Ok(())
}

/// `--out DIR` (default: the current directory).
fn parse_out_dir() -> anyhow::Result<PathBuf> {
    let mut args = std::env::args().skip(1);
    let mut out = PathBuf::from(".");
    while let Some(a) = args.next() {
        match a.as_str() {
            "--out" => out = args.next().ok_or_else(|| anyhow!("--out needs a directory"))?.into(),
            other => bail!("unknown argument {other:?} (usage: deferred [--out DIR])"),
        }
    }
    Ok(out)
}

/// The debug messenger's callback: prints and counts warnings and errors.
///
/// # Safety
/// Called by the validation layer with a valid callback-data pointer for the duration of the call.
unsafe extern "system" fn on_validation_message(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    _types: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    _user: *mut c_void,
) -> vk::Bool32 {
    if severity.intersects(
        vk::DebugUtilsMessageSeverityFlagsEXT::WARNING | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
    ) {
        VALIDATION_MESSAGES.fetch_add(1, Ordering::SeqCst);
        // SAFETY: the layer passes a valid struct (or null) for the duration of the call.
        let message = unsafe { data.as_ref() }
            .filter(|d| !d.p_message.is_null())
            // SAFETY: p_message is a NUL-terminated string owned by the layer during the call.
            .map(|d| unsafe { CStr::from_ptr(d.p_message) }.to_string_lossy().into_owned())
            .unwrap_or_default();
        eprintln!("validation {severity:?}: {message}");
    }
    vk::FALSE
}

/// Push constants of the G-buffer shaders: `mat4 view_proj; vec4 eye;` (80 bytes; `eye.w` is the
/// depth cut, see `vkphong::shaders`).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct RasterPush {
    view_proj: [f32; 16],
    eye: [f32; 4],
}
const _: () = assert!(std::mem::size_of::<RasterPush>() == 80);

/// The resources of one frame in flight.
struct Frame {
    cmd: vk::CommandBuffer,
    fence: vk::Fence,
    framebuffer: vk::Framebuffer,
    position: HostImage,
    normal: HostImage,
    material: HostImage,
    depth: HostImage,
    output: HostImage,
    readback: HostBuffer,
}

/// A buffer with memory from our allocator. Destroyed explicitly with [`HostBuffer::destroy`].
struct HostBuffer {
    buffer: vk::Buffer,
    allocation: Allocation,
}

impl HostBuffer {
    fn new(
        device: &ash::Device,
        allocator: &Mutex<Allocator>,
        name: &str,
        size: u64,
        usage: vk::BufferUsageFlags,
        location: MemoryLocation,
    ) -> anyhow::Result<Self> {
        let info =
            vk::BufferCreateInfo::default().size(size).usage(usage).sharing_mode(vk::SharingMode::EXCLUSIVE);
        // SAFETY: valid device and create info.
        let buffer = unsafe { device.create_buffer(&info, None) }?;
        // SAFETY: `buffer` was just created on `device`.
        let requirements = unsafe { device.get_buffer_memory_requirements(buffer) };
        let allocation = allocator.lock().map_err(|_| anyhow!("allocator mutex poisoned"))?.allocate(
            &AllocationCreateDesc {
                name,
                requirements,
                location,
                linear: true,
                allocation_scheme: AllocationScheme::GpuAllocatorManaged,
            },
        )?;
        // SAFETY: the allocation satisfies the buffer's requirements and is bound nowhere else.
        unsafe { device.bind_buffer_memory(buffer, allocation.memory(), allocation.offset()) }?;
        Ok(HostBuffer { buffer, allocation })
    }

    fn mapped(&self) -> anyhow::Result<&[u8]> {
        self.allocation.mapped_slice().ok_or_else(|| anyhow!("buffer is not host visible"))
    }

    fn write(&mut self, data: &[u8]) -> anyhow::Result<()> {
        let dst = self.allocation.mapped_slice_mut().ok_or_else(|| anyhow!("buffer is not host visible"))?;
        dst[..data.len()].copy_from_slice(data);
        Ok(())
    }

    fn destroy(self, device: &ash::Device, allocator: &Mutex<Allocator>) {
        // SAFETY: the GPU no longer uses the buffer (the caller waited for its work).
        unsafe { device.destroy_buffer(self.buffer, None) };
        if let Ok(mut a) = allocator.lock() {
            let _ = a.free(self.allocation);
        }
    }
}

/// A 2D image with one view and memory from our allocator. Destroyed with [`HostImage::destroy`].
struct HostImage {
    image: vk::Image,
    view: vk::ImageView,
    allocation: Allocation,
}

impl HostImage {
    fn new(
        device: &ash::Device,
        allocator: &Mutex<Allocator>,
        name: &str,
        format: vk::Format,
        extent: vk::Extent2D,
        usage: vk::ImageUsageFlags,
        aspect: vk::ImageAspectFlags,
    ) -> anyhow::Result<Self> {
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
        let image = unsafe { device.create_image(&info, None) }?;
        // SAFETY: `image` was just created on `device`.
        let requirements = unsafe { device.get_image_memory_requirements(image) };
        let allocation = allocator.lock().map_err(|_| anyhow!("allocator mutex poisoned"))?.allocate(
            &AllocationCreateDesc {
                name,
                requirements,
                location: MemoryLocation::GpuOnly,
                linear: false,
                allocation_scheme: AllocationScheme::GpuAllocatorManaged,
            },
        )?;
        // SAFETY: the allocation satisfies the image's requirements and is bound nowhere else.
        unsafe { device.bind_image_memory(image, allocation.memory(), allocation.offset()) }?;
        let view_info = vk::ImageViewCreateInfo::default()
            .image(image)
            .view_type(vk::ImageViewType::TYPE_2D)
            .format(format)
            .subresource_range(subresource_range(aspect));
        // SAFETY: the image is bound to memory; the view covers its only subresource.
        let view = unsafe { device.create_image_view(&view_info, None) }?;
        Ok(HostImage { image, view, allocation })
    }

    fn destroy(self, device: &ash::Device, allocator: &Mutex<Allocator>) {
        // SAFETY: the GPU no longer uses the view or the image (the caller waited for its work).
        unsafe { device.destroy_image_view(self.view, None) };
        // SAFETY: as above.
        unsafe { device.destroy_image(self.image, None) };
        if let Ok(mut a) = allocator.lock() {
            let _ = a.free(self.allocation);
        }
    }
}

fn subresource_range(aspect: vk::ImageAspectFlags) -> vk::ImageSubresourceRange {
    vk::ImageSubresourceRange {
        aspect_mask: aspect,
        base_mip_level: 0,
        level_count: 1,
        base_array_layer: 0,
        layer_count: 1,
    }
}

/// Records a layout transition of a colour image with the given (stage, access) scopes.
fn image_barrier(
    device: &ash::Device,
    cmd: vk::CommandBuffer,
    image: vk::Image,
    (old, new): (vk::ImageLayout, vk::ImageLayout),
    src: (vk::PipelineStageFlags, vk::AccessFlags),
    dst: (vk::PipelineStageFlags, vk::AccessFlags),
) {
    let barrier = [vk::ImageMemoryBarrier::default()
        .src_access_mask(src.1)
        .dst_access_mask(dst.1)
        .old_layout(old)
        .new_layout(new)
        .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
        .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
        .image(image)
        .subresource_range(subresource_range(vk::ImageAspectFlags::COLOR))];
    // SAFETY: `cmd` is recording outside a render pass; the image belongs to the same device.
    unsafe {
        device.cmd_pipeline_barrier(cmd, src.0, dst.0, vk::DependencyFlags::empty(), &[], &[], &barrier)
    };
}
