//! The Vulkan device vkphong works on: either created headless by vkphong (no surface or window
//! extensions) or borrowed from a host renderer ([`Device::from_host`]).
//!
//! Field order is drop order: the allocator goes before the device, the device before the debug
//! messenger, the messenger before the instance.

use std::ffi::{c_void, CStr, CString};
use std::io::Write as _;
use std::mem::ManuallyDrop;
use std::sync::{Arc, Mutex};

use ash::vk;
use gpu_allocator::vulkan::{Allocator, AllocatorCreateDesc};

use crate::error::{Error, Result, VkContext};

/// The Khronos validation layer.
const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// How to pick and set up the device vkphong creates.
#[derive(Clone, Debug, Default)]
pub struct DeviceOptions {
    /// `index` (as listed by [`list_devices`]) or a case-insensitive name substring. `None` reads
    /// `VKPHONG_DEVICE`, and without it picks discrete GPU, then integrated, then virtual, then CPU.
    pub selector: Option<String>,
    /// Enable the Khronos validation layer. `None` reads `VKPHONG_VALIDATION` (1, true, yes or on;
    /// 0, false, no, off or unset; another value makes [`Device::new`] fail).
    pub validation: Option<bool>,
    /// With validation on, also enable synchronization validation.
    pub synchronization_validation: bool,
    /// Treat the device as having no unified memory even if it has: uploads then go through staging
    /// buffers and copies, as on a discrete GPU (so that path is tested on CPU drivers too).
    pub force_staging: bool,
}

/// Kind of physical device, in the order vkphong prefers them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum DeviceKind {
    /// A discrete GPU.
    Discrete,
    /// An integrated GPU.
    Integrated,
    /// A virtual GPU.
    Virtual,
    /// A CPU implementation such as lavapipe.
    Cpu,
    /// Anything else.
    Other,
}

impl DeviceKind {
    fn from_vk(t: vk::PhysicalDeviceType) -> Self {
        match t {
            vk::PhysicalDeviceType::DISCRETE_GPU => DeviceKind::Discrete,
            vk::PhysicalDeviceType::INTEGRATED_GPU => DeviceKind::Integrated,
            vk::PhysicalDeviceType::VIRTUAL_GPU => DeviceKind::Virtual,
            vk::PhysicalDeviceType::CPU => DeviceKind::Cpu,
            _ => DeviceKind::Other,
        }
    }

    /// A short lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            DeviceKind::Discrete => "discrete GPU",
            DeviceKind::Integrated => "integrated GPU",
            DeviceKind::Virtual => "virtual GPU",
            DeviceKind::Cpu => "CPU",
            DeviceKind::Other => "other",
        }
    }
}

/// Limits of the device that shape how vkphong splits work.
#[derive(Clone, Debug)]
pub struct DeviceLimits {
    /// maxComputeWorkGroupCount.
    pub max_workgroups: [u32; 3],
    /// maxStorageBufferRange.
    pub max_storage_range: u64,
    /// maxUniformBufferRange.
    pub max_uniform_range: u64,
    /// minUniformBufferOffsetAlignment.
    pub uniform_align: u64,
    /// minStorageBufferOffsetAlignment.
    pub storage_align: u64,
    /// maxImageDimension2D.
    pub max_image_dimension: u32,
    /// maxTexelBufferElements: the largest texel-buffer view (the buffer G-buffer layouts are read
    /// through them, so a band holds at most this many pixels).
    pub max_texel_elements: u64,
    /// maxComputeWorkGroupInvocations (the culling kernels use 16 x 16 = 256).
    pub max_workgroup_invocations: u32,
    /// Nanoseconds per timestamp tick.
    pub timestamp_period: f64,
    /// Whether the chosen queue family writes timestamps.
    pub timestamps: bool,
    /// Size of the largest device-local heap.
    pub device_heap: u64,
    /// True when device-local memory is also host visible (CPU drivers, integrated GPUs with UMA):
    /// uploads then write the device buffers directly.
    pub unified_memory: bool,
    /// Compute shaders support subgroup basic, vote and arithmetic operations
    /// (`VkPhysicalDeviceSubgroupProperties`): the culling kernel reduces its tile bounds with them.
    pub subgroup_arithmetic: bool,
}

/// Which optional features the device has enabled.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EnabledFeatures {
    /// `shaderFloat16` (Vulkan 1.2): needed by the f16 precision variant.
    pub shader_float16: bool,
    /// `shaderFloat64`: needed by the f64 precision variant.
    pub shader_float64: bool,
    /// `shaderSharedFloat32AtomicAdd` of `VK_EXT_shader_atomic_float`: needed by light culling's tail
    /// estimate, which sums the culled lights per tile in shared memory.
    pub shared_float32_atomic_add: bool,
    /// `synchronization2` (Vulkan 1.3, or `VK_KHR_synchronization2`): needed to read G-buffer images
    /// in `READ_ONLY_OPTIMAL`. vkphong's own devices do not enable it, and it is not queried: it is
    /// false in [`DeviceInfo::supported`] too.
    pub synchronization2: bool,
}

/// What a device is.
#[derive(Clone, Debug)]
pub struct DeviceInfo {
    /// Index in enumeration order.
    pub index: usize,
    /// Device name, for example `llvmpipe (LLVM 15.0.6, 256 bits)`.
    pub name: String,
    /// Kind.
    pub kind: DeviceKind,
    /// Vulkan version the device supports, as `major.minor.patch`.
    pub api_version: String,
    /// Driver name and info.
    pub driver: String,
    /// Limits.
    pub limits: DeviceLimits,
    /// Optional features in use.
    pub features: EnabledFeatures,
    /// Features the physical device supports (what `features` could be).
    pub supported: EnabledFeatures,
}

/// The features and extensions vkphong's kernels need, for a host that creates its own device.
#[derive(Clone, Debug)]
pub struct RequiredDeviceFeatures {
    /// Minimum Vulkan API version (the kernels are SPIR-V 1.5): both the instance's
    /// `VkApplicationInfo::apiVersion` and the physical device's version must be at least this.
    pub api_version: u32,
    /// Device extensions: none.
    pub extensions: Vec<&'static CStr>,
    /// Features the f16 variant needs on top: `shaderFloat16`.
    pub for_f16: EnabledFeatures,
    /// Features the f64 variant needs on top: `shaderFloat64`.
    pub for_f64: EnabledFeatures,
    /// Extension light culling's tail estimate needs: `VK_EXT_shader_atomic_float`.
    pub cull_tail_extension: &'static CStr,
    /// Feature it needs on top: `shaderSharedFloat32AtomicAdd`.
    pub for_cull_tail: EnabledFeatures,
}

/// What a host must enable on its device before it creates it (see [`Device::from_host`]). The f32
/// kernels need nothing beyond Vulkan 1.2 core. Light culling also needs subgroup basic, vote and
/// arithmetic operations in compute shaders: a device property, nothing to enable
/// ([`DeviceLimits::subgroup_arithmetic`]; every Vulkan 1.2 GPU driver and lavapipe have them). Its tail
/// estimate ([`crate::LightingPassDesc::cull_tail`]) needs `VK_EXT_shader_atomic_float` with
/// `shaderSharedFloat32AtomicAdd` enabled ([`RequiredDeviceFeatures::for_cull_tail`]).
pub fn required_device_features() -> RequiredDeviceFeatures {
    RequiredDeviceFeatures {
        api_version: vk::API_VERSION_1_2,
        extensions: Vec::new(),
        for_f16: EnabledFeatures { shader_float16: true, ..EnabledFeatures::default() },
        for_f64: EnabledFeatures { shader_float64: true, ..EnabledFeatures::default() },
        cull_tail_extension: ash::ext::shader_atomic_float::NAME,
        for_cull_tail: EnabledFeatures { shared_float32_atomic_add: true, ..EnabledFeatures::default() },
    }
}

/// Validation messages of severity warning or error recorded by every vkphong device of this process.
static VALIDATION_MESSAGES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// How many validation messages of severity warning or error the debug messengers of every device this
/// process created have recorded, including devices already destroyed (their last messages come at
/// destruction). The CLI fails a run that recorded any.
pub fn validation_message_count() -> usize {
    VALIDATION_MESSAGES.load(std::sync::atomic::Ordering::SeqCst)
}

/// Validation-layer messages of severity warning or error, collected by the debug messenger.
#[derive(Debug, Default)]
pub struct ValidationLog {
    messages: Mutex<Vec<String>>,
}

impl ValidationLog {
    /// Everything recorded so far.
    pub fn messages(&self) -> Vec<String> {
        self.messages.lock().map(|m| m.clone()).unwrap_or_default()
    }

    /// Forgets what was recorded.
    pub fn clear(&self) {
        if let Ok(mut m) = self.messages.lock() {
            m.clear();
        }
    }

    fn push(&self, msg: String) {
        VALIDATION_MESSAGES.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        if let Ok(mut m) = self.messages.lock() {
            m.push(msg);
        }
    }
}

/// The debug-utils messenger callback. It records and prints warnings and errors.
///
/// # Safety
/// Called by the validation layer with a valid callback-data pointer and the `ValidationLog` pointer
/// vkphong registered, which outlives the messenger.
unsafe extern "system" fn debug_callback(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    _types: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    user: *mut c_void,
) -> vk::Bool32 {
    if !severity.intersects(
        vk::DebugUtilsMessageSeverityFlagsEXT::WARNING | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
    ) || data.is_null()
        || user.is_null()
    {
        return vk::FALSE;
    }
    // SAFETY: the layer passes a valid callback-data struct for the duration of the call.
    let data = unsafe { &*data };
    let text = if data.p_message.is_null() {
        String::from("(no message)")
    } else {
        // SAFETY: p_message is a NUL-terminated string owned by the layer for the call.
        unsafe { CStr::from_ptr(data.p_message) }.to_string_lossy().into_owned()
    };
    let level =
        if severity.contains(vk::DebugUtilsMessageSeverityFlagsEXT::ERROR) { "error" } else { "warning" };
    let msg = format!("validation {level}: {text}");
    // Best effort: a closed or full stderr must not panic inside a Vulkan callback.
    let _ = writeln!(std::io::stderr(), "vkphong: {msg}");
    // SAFETY: `user` is the ValidationLog pointer registered with the messenger; the Device keeps the
    // Arc alive until after the messenger is destroyed.
    let log = unsafe { &*(user as *const ValidationLog) };
    log.push(msg);
    vk::FALSE
}

struct Messenger {
    loader: ash::ext::debug_utils::Instance,
    raw: vk::DebugUtilsMessengerEXT,
}

/// Parts that exist only when vkphong created the instance and device itself.
struct Owned {
    queue: Mutex<vk::Queue>,
    /// A wait for submitted work failed and so did the wait for the whole device: that work may still
    /// be pending, so nothing more is submitted and its fence is never destroyed.
    failed: std::sync::atomic::AtomicBool,
    messenger: Option<Messenger>,
    _entry: ash::Entry,
}

/// A Vulkan device with its allocator. Shared by everything built on it through `Arc<Device>`.
///
/// `Device` is `Send + Sync`: its queue is behind a mutex, and the allocator is `Arc<Mutex<_>>`.
pub struct Device {
    allocator: ManuallyDrop<Arc<Mutex<Allocator>>>,
    raw: ash::Device,
    debug_utils: Option<ash::ext::debug_utils::Device>,
    owned: Option<Owned>,
    instance: ash::Instance,
    physical: vk::PhysicalDevice,
    queue_family: u32,
    info: DeviceInfo,
    validation: Option<Arc<ValidationLog>>,
}

impl std::fmt::Debug for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Device").field("info", &self.info).finish_non_exhaustive()
    }
}

/// A yes/no environment variable: 1, true, yes or on; 0, false, no, off, empty or unset. Anything else
/// is an error that names it, rather than silently off.
fn env_flag(name: &str) -> Result<bool> {
    let Some(v) = std::env::var_os(name) else { return Ok(false) };
    let v = v.to_string_lossy().trim().to_ascii_lowercase();
    match v.as_str() {
        "1" | "true" | "yes" | "on" => Ok(true),
        "" | "0" | "false" | "no" | "off" => Ok(false),
        _ => Err(Error::Usage(format!("{name}={v}: expected 1 or 0 (or true/false, yes/no, on/off)"))),
    }
}

fn load_entry() -> Result<ash::Entry> {
    // SAFETY: loading the system Vulkan loader; ash keeps the library alive inside Entry.
    unsafe { ash::Entry::load() }.map_err(|e| Error::Loader(e.to_string()))
}

fn version_string(v: u32) -> String {
    format!("{}.{}.{}", vk::api_version_major(v), vk::api_version_minor(v), vk::api_version_patch(v))
}

fn cstr_field(bytes: &[std::ffi::c_char]) -> String {
    let bytes: Vec<u8> = bytes.iter().take_while(|&&c| c != 0).map(|&c| c as u8).collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// Picks the queue family: graphics + compute if there is one (the raster pass needs graphics), else
/// any compute family.
fn pick_queue_family(instance: &ash::Instance, pd: vk::PhysicalDevice) -> Option<(u32, bool)> {
    // SAFETY: `pd` was enumerated from `instance`.
    let families = unsafe { instance.get_physical_device_queue_family_properties(pd) };
    let score = |f: &vk::QueueFamilyProperties| {
        let c = f.queue_flags.contains(vk::QueueFlags::COMPUTE);
        let g = f.queue_flags.contains(vk::QueueFlags::GRAPHICS);
        match (c, g) {
            (true, true) => 2,
            (true, false) => 1,
            _ => 0,
        }
    };
    families
        .iter()
        .enumerate()
        .filter(|(_, f)| score(f) > 0)
        .max_by_key(|(_, f)| score(f))
        .map(|(i, f)| (i as u32, f.timestamp_valid_bits > 0))
}

fn describe(
    instance: &ash::Instance,
    pd: vk::PhysicalDevice,
    index: usize,
    enabled: EnabledFeatures,
    timestamps: bool,
) -> DeviceInfo {
    let mut driver = vk::PhysicalDeviceDriverProperties::default();
    let mut subgroup = vk::PhysicalDeviceSubgroupProperties::default();
    let mut props2 = vk::PhysicalDeviceProperties2::default().push_next(&mut driver).push_next(&mut subgroup);
    // SAFETY: `pd` belongs to `instance`; the chain holds valid structs (Vulkan 1.1+).
    unsafe { instance.get_physical_device_properties2(pd, &mut props2) };
    let props = props2.properties;
    let subgroup_ops = vk::SubgroupFeatureFlags::BASIC
        | vk::SubgroupFeatureFlags::VOTE
        | vk::SubgroupFeatureFlags::ARITHMETIC;
    let subgroup_arithmetic = subgroup.supported_stages.contains(vk::ShaderStageFlags::COMPUTE)
        && subgroup.supported_operations.contains(subgroup_ops);
    let has_atomic_float = has_device_extension(instance, pd, ash::ext::shader_atomic_float::NAME);
    let mut f12 = vk::PhysicalDeviceVulkan12Features::default();
    let mut fa = vk::PhysicalDeviceShaderAtomicFloatFeaturesEXT::default();
    let mut f2 = vk::PhysicalDeviceFeatures2::default().push_next(&mut f12);
    if has_atomic_float {
        f2 = f2.push_next(&mut fa);
    }
    // SAFETY: as above; the atomic-float struct is chained only where the extension exists.
    unsafe { instance.get_physical_device_features2(pd, &mut f2) };
    let shader_float64 = f2.features.shader_float64 == vk::TRUE;
    let supported = EnabledFeatures {
        shader_float16: f12.shader_float16 == vk::TRUE,
        shader_float64,
        shared_float32_atomic_add: has_atomic_float && fa.shader_shared_float32_atomic_add == vk::TRUE,
        // Not used by vkphong's own devices; a host declares it for its device.
        synchronization2: false,
    };
    // SAFETY: `pd` was enumerated from this live instance.
    let mem = unsafe { instance.get_physical_device_memory_properties(pd) };
    let mut device_heap = 0;
    let mut unified = false;
    for t in &mem.memory_types[..mem.memory_type_count as usize] {
        if t.property_flags.contains(vk::MemoryPropertyFlags::DEVICE_LOCAL) {
            let heap = mem.memory_heaps[t.heap_index as usize].size;
            device_heap = device_heap.max(heap);
            if t.property_flags
                .contains(vk::MemoryPropertyFlags::HOST_VISIBLE | vk::MemoryPropertyFlags::HOST_COHERENT)
            {
                unified = true;
            }
        }
    }
    let l = props.limits;
    DeviceInfo {
        index,
        name: cstr_field(&props.device_name),
        kind: DeviceKind::from_vk(props.device_type),
        api_version: version_string(props.api_version),
        driver: format!("{} {}", cstr_field(&driver.driver_name), cstr_field(&driver.driver_info))
            .trim()
            .to_string(),
        limits: DeviceLimits {
            max_workgroups: l.max_compute_work_group_count,
            max_storage_range: l.max_storage_buffer_range as u64,
            max_uniform_range: l.max_uniform_buffer_range as u64,
            uniform_align: l.min_uniform_buffer_offset_alignment,
            storage_align: l.min_storage_buffer_offset_alignment,
            max_image_dimension: l.max_image_dimension2_d,
            max_texel_elements: l.max_texel_buffer_elements as u64,
            max_workgroup_invocations: l.max_compute_work_group_invocations,
            timestamp_period: l.timestamp_period as f64,
            timestamps: timestamps && (l.timestamp_compute_and_graphics == vk::TRUE),
            device_heap,
            unified_memory: unified && props.device_type != vk::PhysicalDeviceType::DISCRETE_GPU,
            subgroup_arithmetic,
        },
        features: enabled,
        supported,
    }
}

/// Whether the physical device offers the device extension `name`.
fn has_device_extension(instance: &ash::Instance, pd: vk::PhysicalDevice, name: &CStr) -> bool {
    // SAFETY: `pd` belongs to `instance`.
    let exts = unsafe { instance.enumerate_device_extension_properties(pd) }.unwrap_or_default();
    exts.iter().any(|e| e.extension_name_as_c_str() == Ok(name))
}

/// A debug messenger that records validation warnings and errors in `log` (and the process-wide
/// count, [`validation_message_count`]). The caller destroys it before the instance.
fn create_messenger(
    entry: &ash::Entry,
    instance: &ash::Instance,
    log: &Arc<ValidationLog>,
) -> Result<Messenger> {
    let loader = ash::ext::debug_utils::Instance::new(entry, instance);
    let info = vk::DebugUtilsMessengerCreateInfoEXT::default()
        .message_severity(
            vk::DebugUtilsMessageSeverityFlagsEXT::WARNING | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR,
        )
        .message_type(
            vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
        )
        .pfn_user_callback(Some(debug_callback))
        .user_data(Arc::as_ptr(log) as *mut c_void);
    // SAFETY: the callback is a plain function, and every caller keeps `log` (the user data)
    // alive until it has destroyed the messenger.
    let raw = unsafe { loader.create_debug_utils_messenger(&info, None) }
        .vk_context("vkCreateDebugUtilsMessengerEXT")?;
    Ok(Messenger { loader, raw })
}

/// Lists the Vulkan devices vkphong can use (API 1.2 or later, with a compute queue).
pub fn list_devices() -> Result<Vec<DeviceInfo>> {
    // With VKPHONG_VALIDATION=1 the listing runs under the validation layer too, and its messages are
    // counted like every device's.
    let validation = env_flag("VKPHONG_VALIDATION")?;
    let entry = load_entry()?;
    let (instance, debug_utils_ext) = create_instance(&entry, validation, false)?;
    let log = Arc::new(ValidationLog::default());
    let messenger = if validation && debug_utils_ext {
        match create_messenger(&entry, &instance, &log) {
            Ok(m) => Some(m),
            Err(e) => {
                // SAFETY: no objects were created from this instance.
                unsafe { instance.destroy_instance(None) };
                return Err(e);
            }
        }
    } else {
        None
    };
    let result = enumerate(&instance);
    if let Some(m) = messenger {
        // SAFETY: created above from this instance, not yet destroyed.
        unsafe { m.loader.destroy_debug_utils_messenger(m.raw, None) };
    }
    // SAFETY: the messenger, the only object created from this instance, is destroyed.
    unsafe { instance.destroy_instance(None) };
    Ok(result?.into_iter().map(|(_, info, _)| info).collect())
}

fn enumerate(instance: &ash::Instance) -> Result<Vec<(vk::PhysicalDevice, DeviceInfo, u32)>> {
    // SAFETY: valid instance.
    let pds = unsafe { instance.enumerate_physical_devices() }.vk_context("vkEnumeratePhysicalDevices")?;
    let mut out = Vec::new();
    for (i, pd) in pds.into_iter().enumerate() {
        // SAFETY: enumerated from this instance.
        let props = unsafe { instance.get_physical_device_properties(pd) };
        if props.api_version < vk::API_VERSION_1_2 {
            continue;
        }
        let Some((family, timestamps)) = pick_queue_family(instance, pd) else {
            continue;
        };
        out.push((pd, describe(instance, pd, i, EnabledFeatures::default(), timestamps), family));
    }
    Ok(out)
}

fn create_instance(
    entry: &ash::Entry,
    validation: bool,
    sync_validation: bool,
) -> Result<(ash::Instance, bool)> {
    // SAFETY: plain queries of the loader.
    let layers = unsafe { entry.enumerate_instance_layer_properties() }.unwrap_or_default();
    if validation && !layers.iter().any(|l| l.layer_name_as_c_str() == Ok(VALIDATION_LAYER)) {
        return Err(Error::MissingFeature {
            device: "the Vulkan loader".into(),
            feature:
                "the validation layer VK_LAYER_KHRONOS_validation (apt-get install vulkan-validationlayers)"
                    .into(),
        });
    }
    // SAFETY: the entry's loader is loaded; no layer name is passed.
    let exts = unsafe { entry.enumerate_instance_extension_properties(None) }.unwrap_or_default();
    let has_ext = |name: &CStr| exts.iter().any(|e| e.extension_name_as_c_str() == Ok(name));
    let debug_utils = has_ext(ash::ext::debug_utils::NAME);
    let mut ext_names = Vec::new();
    if debug_utils {
        ext_names.push(ash::ext::debug_utils::NAME.as_ptr());
    }
    let mut flags = vk::InstanceCreateFlags::empty();
    if has_ext(ash::khr::portability_enumeration::NAME) {
        ext_names.push(ash::khr::portability_enumeration::NAME.as_ptr());
        flags |= vk::InstanceCreateFlags::ENUMERATE_PORTABILITY_KHR;
    }
    let layer_names = if validation { vec![VALIDATION_LAYER.as_ptr()] } else { Vec::new() };
    let app_name = c"vkphong";
    let app = vk::ApplicationInfo::default()
        .application_name(app_name)
        .engine_name(app_name)
        .application_version(1)
        .api_version(vk::API_VERSION_1_2);
    let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
    let mut features = vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
    let mut info = vk::InstanceCreateInfo::default()
        .application_info(&app)
        .enabled_layer_names(&layer_names)
        .enabled_extension_names(&ext_names)
        .flags(flags);
    if validation && sync_validation {
        info = info.push_next(&mut features);
    }
    // SAFETY: every pointer in `info` refers to locals that outlive the call.
    let instance = unsafe { entry.create_instance(&info, None) }.map_err(|r| match r {
        vk::Result::ERROR_INCOMPATIBLE_DRIVER => {
            Error::NoDevice(" (no Vulkan 1.2 driver is installed)".into())
        }
        r => Error::vk("vkCreateInstance", r),
    })?;
    Ok((instance, debug_utils))
}

fn select<'a>(
    candidates: &'a [(vk::PhysicalDevice, DeviceInfo, u32)],
    selector: Option<&str>,
) -> Result<&'a (vk::PhysicalDevice, DeviceInfo, u32)> {
    if candidates.is_empty() {
        return Err(Error::NoDevice(String::new()));
    }
    match selector.map(str::trim).filter(|s| !s.is_empty()) {
        None => {
            Ok(candidates.iter().min_by_key(|(_, info, _)| (info.kind, info.index)).unwrap_or(&candidates[0]))
        }
        Some(sel) => {
            if let Ok(i) = sel.parse::<usize>() {
                return candidates.iter().find(|c| c.1.index == i).ok_or_else(|| {
                    Error::Usage(format!(
                        "no Vulkan device has index {i} (asked by --device or VKPHONG_DEVICE; `vkphong devices` \
                         lists them)"
                    ))
                });
            }
            let lower = sel.to_lowercase();
            candidates.iter().find(|c| c.1.name.to_lowercase().contains(&lower)).ok_or_else(|| {
                Error::Usage(format!(
                    "no Vulkan device's name contains {sel:?} (asked by --device or VKPHONG_DEVICE; \
                         `vkphong devices` lists them)"
                ))
            })
        }
    }
}

impl Device {
    /// Creates a headless instance and device (no surface or window extensions).
    pub fn new(options: &DeviceOptions) -> Result<Arc<Device>> {
        let validation = match options.validation {
            Some(v) => v,
            None => env_flag("VKPHONG_VALIDATION")?,
        };
        let entry = load_entry()?;
        let (instance, debug_utils_ext) =
            create_instance(&entry, validation, options.synchronization_validation)?;
        // From here on, the instance must be destroyed on error. `with_instance` gets a clone of the
        // entry (it shares the loaded library): on failure its clone is dropped, and this one keeps
        // libvulkan loaded until the instance is destroyed.
        match Self::with_instance(entry.clone(), instance.clone(), debug_utils_ext, validation, options) {
            Ok(d) => Ok(d),
            Err(e) => {
                // SAFETY: nothing created from the instance survived the failed setup.
                unsafe { instance.destroy_instance(None) };
                Err(e)
            }
        }
    }

    fn with_instance(
        entry: ash::Entry,
        instance: ash::Instance,
        debug_utils_ext: bool,
        validation: bool,
        options: &DeviceOptions,
    ) -> Result<Arc<Device>> {
        let log = validation.then(|| Arc::new(ValidationLog::default()));
        let messenger = match (&log, debug_utils_ext) {
            (Some(log), true) => Some(create_messenger(&entry, &instance, log)?),
            _ => None,
        };
        let destroy_messenger = |m: &Option<Messenger>| {
            if let Some(m) = m {
                // SAFETY: created above, not yet destroyed.
                unsafe { m.loader.destroy_debug_utils_messenger(m.raw, None) };
            }
        };

        // VKPHONG_DEVICE counts only without an explicit selector.
        let env_selector = match (&options.selector, std::env::var("VKPHONG_DEVICE")) {
            (Some(_), _) | (None, Err(std::env::VarError::NotPresent)) => None,
            (None, Ok(v)) => Some(v),
            (None, Err(std::env::VarError::NotUnicode(v))) => {
                destroy_messenger(&messenger);
                return Err(Error::Usage(format!(
                    "VKPHONG_DEVICE={}: not UTF-8; give a device index or a name substring",
                    v.to_string_lossy()
                )));
            }
        };
        let selector = options.selector.as_deref().or(env_selector.as_deref());
        let candidates = match enumerate(&instance) {
            Ok(c) => c,
            Err(e) => {
                destroy_messenger(&messenger);
                return Err(e);
            }
        };
        let (pd, info, family) = match select(&candidates, selector) {
            Ok(c) => c.clone(),
            Err(e) => {
                destroy_messenger(&messenger);
                return Err(e);
            }
        };

        let enabled = info.supported;
        let mut f12 = vk::PhysicalDeviceVulkan12Features::default().shader_float16(enabled.shader_float16);
        let core = vk::PhysicalDeviceFeatures::default().shader_float64(enabled.shader_float64);
        let mut fa = vk::PhysicalDeviceShaderAtomicFloatFeaturesEXT::default()
            .shader_shared_float32_atomic_add(enabled.shared_float32_atomic_add);
        let extensions: Vec<*const std::ffi::c_char> = if enabled.shared_float32_atomic_add {
            vec![ash::ext::shader_atomic_float::NAME.as_ptr()]
        } else {
            Vec::new()
        };
        let priorities = [1.0f32];
        let queue_info =
            [vk::DeviceQueueCreateInfo::default().queue_family_index(family).queue_priorities(&priorities)];
        let mut device_info = vk::DeviceCreateInfo::default()
            .queue_create_infos(&queue_info)
            .enabled_features(&core)
            .enabled_extension_names(&extensions)
            .push_next(&mut f12);
        if enabled.shared_float32_atomic_add {
            device_info = device_info.push_next(&mut fa);
        }
        // SAFETY: `pd` comes from `instance`; the create info points at locals that outlive the call.
        let raw = match unsafe { instance.create_device(pd, &device_info, None) } {
            Ok(d) => d,
            Err(r) => {
                destroy_messenger(&messenger);
                return Err(Error::vk("vkCreateDevice", r));
            }
        };
        // SAFETY: the family was requested with one queue.
        let queue = unsafe { raw.get_device_queue(family, 0) };
        let allocator = match Allocator::new(&AllocatorCreateDesc {
            instance: instance.clone(),
            device: raw.clone(),
            physical_device: pd,
            debug_settings: Default::default(),
            buffer_device_address: false,
            allocation_sizes: Default::default(),
        }) {
            Ok(a) => a,
            Err(e) => {
                // SAFETY: the device has no objects yet.
                unsafe { raw.destroy_device(None) };
                destroy_messenger(&messenger);
                return Err(Error::Vulkan {
                    what: format!("creating the memory allocator: {e}"),
                    result: vk::Result::ERROR_INITIALIZATION_FAILED,
                });
            }
        };
        let debug_utils = debug_utils_ext.then(|| ash::ext::debug_utils::Device::new(&instance, &raw));
        let mut info = describe(&instance, pd, info.index, enabled, info.limits.timestamps);
        info.features = enabled;
        if options.force_staging {
            info.limits.unified_memory = false;
        }
        Ok(Arc::new(Device {
            allocator: ManuallyDrop::new(Arc::new(Mutex::new(allocator))),
            raw,
            debug_utils,
            owned: Some(Owned {
                queue: Mutex::new(queue),
                failed: std::sync::atomic::AtomicBool::new(false),
                messenger,
                _entry: entry,
            }),
            instance,
            physical: pd,
            queue_family: family,
            info,
            validation: log,
        }))
    }

    /// Wraps a host renderer's device. vkphong never touches a queue of it.
    ///
    /// `enabled` states which optional features the host enabled when it created `device`; kernels
    /// that need a feature it lacks fail with [`Error::MissingFeature`]. With `allocator = None`
    /// vkphong creates its own allocator on the host's device.
    ///
    /// # Safety
    /// `instance`, `physical` and `device` must be valid, related handles; `instance` must have been
    /// created with `VkApplicationInfo::apiVersion` of at least Vulkan 1.2 (vkphong checks the physical
    /// device's version, but the version in effect is the lower of the two, and `ash::Instance` cannot
    /// report the instance's), `device` with a queue of `queue_family`, and `device` must outlive the
    /// returned `Device` and everything built on it. `enabled` must describe the device truthfully.
    pub unsafe fn from_host(
        instance: ash::Instance,
        physical: vk::PhysicalDevice,
        device: ash::Device,
        queue_family: u32,
        enabled: EnabledFeatures,
        allocator: Option<Arc<Mutex<Allocator>>>,
    ) -> Result<Arc<Device>> {
        // SAFETY: the caller guarantees the handles are valid.
        let props = unsafe { instance.get_physical_device_properties(physical) };
        let name = cstr_field(&props.device_name);
        if props.api_version < vk::API_VERSION_1_2 {
            return Err(Error::MissingFeature { device: name, feature: "Vulkan 1.2".into() });
        }
        // SAFETY: `physical` is a physical device of the host's live instance (from_host's contract).
        let families = unsafe { instance.get_physical_device_queue_family_properties(physical) };
        let family = families
            .get(queue_family as usize)
            .ok_or_else(|| Error::Usage(format!("queue family {queue_family} does not exist on {name}")))?;
        if !family.queue_flags.contains(vk::QueueFlags::COMPUTE) {
            return Err(Error::MissingFeature {
                device: name,
                feature: format!("compute on queue family {queue_family}"),
            });
        }
        let allocator = match allocator {
            Some(a) => a,
            None => Arc::new(Mutex::new(
                Allocator::new(&AllocatorCreateDesc {
                    instance: instance.clone(),
                    device: device.clone(),
                    physical_device: physical,
                    debug_settings: Default::default(),
                    buffer_device_address: false,
                    allocation_sizes: Default::default(),
                })
                .map_err(|e| Error::Vulkan {
                    what: format!("creating the memory allocator: {e}"),
                    result: vk::Result::ERROR_INITIALIZATION_FAILED,
                })?,
            )),
        };
        let info = describe(&instance, physical, 0, enabled, family.timestamp_valid_bits > 0);
        Ok(Arc::new(Device {
            allocator: ManuallyDrop::new(allocator),
            raw: device,
            debug_utils: None,
            owned: None,
            instance,
            physical,
            queue_family,
            info,
            validation: None,
        }))
    }

    /// Names vkphong's Vulkan objects (its pipelines, buffers, images, descriptor sets, ...) through
    /// `VK_EXT_debug_utils` on a host's device, so that the host's validation messages and capture
    /// tools (RenderDoc) say which vkphong object they mean. A `Device` from [`Device::from_host`] names
    /// nothing until this is called; vkphong's own devices name their objects whenever their instance
    /// has the extension. Call it before building anything on the device: it needs the only
    /// reference to it, and fails with [`Error::Usage`] when `self` is shared. Fails with
    /// [`Error::MissingFeature`] when the instance does not provide the naming function (that drops
    /// `self`, the last reference: wrap the host's device again with [`Device::from_host`]).
    ///
    /// # Safety
    /// The host's instance must have been created with `VK_EXT_debug_utils` enabled.
    pub unsafe fn with_debug_names(self: Arc<Self>) -> Result<Arc<Self>> {
        // Checked before the unwrap, so that this failure leaves the caller's device as it was (it
        // drops only this reference).
        // SAFETY: a valid device of a valid instance (from_host's contract); the name is a C string.
        let f = unsafe {
            self.instance.get_device_proc_addr(self.raw.handle(), c"vkSetDebugUtilsObjectNameEXT".as_ptr())
        };
        if f.is_none() {
            return Err(Error::MissingFeature {
                device: self.info.name.clone(),
                feature: "VK_EXT_debug_utils on the instance (vkSetDebugUtilsObjectNameEXT)".into(),
            });
        }
        let Ok(mut device) = Arc::try_unwrap(self) else {
            return Err(Error::Usage(
                "Device::with_debug_names needs the only reference to the device: call it before building \
                 anything on it"
                    .into(),
            ));
        };
        device.debug_utils = Some(ash::ext::debug_utils::Device::new(&device.instance, &device.raw));
        Ok(Arc::new(device))
    }

    /// Whether vkphong gives its Vulkan objects debug names on this device (see
    /// [`Device::with_debug_names`]).
    pub fn names_objects(&self) -> bool {
        self.debug_utils.is_some()
    }

    /// The ash device.
    pub fn raw(&self) -> &ash::Device {
        &self.raw
    }

    /// The ash instance.
    pub fn instance(&self) -> &ash::Instance {
        &self.instance
    }

    /// The physical device.
    pub fn physical(&self) -> vk::PhysicalDevice {
        self.physical
    }

    /// The queue family vkphong records for.
    pub fn queue_family(&self) -> u32 {
        self.queue_family
    }

    /// Device name, kind, limits and features.
    pub fn info(&self) -> &DeviceInfo {
        &self.info
    }

    /// The memory allocator (shared with the host when it supplied one). A reference, not the `Arc`:
    /// a clone kept past the device would free its memory blocks after vkphong destroyed the device.
    pub fn allocator(&self) -> &Mutex<Allocator> {
        &self.allocator
    }

    /// The validation messages recorded so far (empty without validation).
    pub fn validation_messages(&self) -> Vec<String> {
        self.validation.as_ref().map(|l| l.messages()).unwrap_or_default()
    }

    /// Forgets recorded validation messages.
    pub fn clear_validation_messages(&self) {
        if let Some(l) = &self.validation {
            l.clear();
        }
    }

    /// True when vkphong's validation messenger is active.
    pub fn validation_enabled(&self) -> bool {
        self.validation.is_some()
    }

    /// True when vkphong created the device (and owns a queue on it).
    pub fn owns_queue(&self) -> bool {
        self.owned.is_some()
    }

    /// Fails with [`Error::MissingFeature`] unless every feature in `need` is enabled.
    pub fn require(&self, need: EnabledFeatures) -> Result<()> {
        let have = self.info.features;
        let missing = |name: &str| Error::MissingFeature {
            device: self.info.name.clone(),
            feature: format!("{name} (enable it when creating the device)"),
        };
        if need.shader_float16 && !have.shader_float16 {
            return Err(missing("shaderFloat16"));
        }
        if need.shader_float64 && !have.shader_float64 {
            return Err(missing("shaderFloat64"));
        }
        if need.shared_float32_atomic_add && !have.shared_float32_atomic_add {
            return Err(missing("shaderSharedFloat32AtomicAdd of VK_EXT_shader_atomic_float"));
        }
        if need.synchronization2 && !have.synchronization2 {
            return Err(missing("synchronization2 (for G-buffer images in READ_ONLY_OPTIMAL)"));
        }
        Ok(())
    }

    /// Gives a Vulkan object a debug name, so validation messages name it. No-op without debug utils.
    /// Crate-internal: `handle` must be a live object of this device that no other thread is using.
    pub(crate) fn set_name<H: vk::Handle>(&self, handle: H, name: impl std::fmt::Display) {
        let Some(du) = &self.debug_utils else { return };
        let Ok(cname) = CString::new(name.to_string()) else { return };
        let info = vk::DebugUtilsObjectNameInfoEXT::default().object_handle(handle).object_name(&cname);
        // SAFETY: `handle` is a live object of this device; naming has no other effect.
        let _ = unsafe { du.set_debug_utils_object_name(&info) };
    }

    /// Submits `cmd` on vkphong's own queue and waits for it (self-contained path only).
    /// Crate-internal: `cmd` must be a recorded primary command buffer of this device.
    pub(crate) fn submit_and_wait(&self, cmd: vk::CommandBuffer, what: &str) -> Result<()> {
        self.check_usable()?;
        let owned = self.owned.as_ref().ok_or_else(|| {
            Error::Usage("a host device: vkphong does not submit to the host's queues".into())
        })?;
        // SAFETY: a plain fence create.
        let fence = unsafe { self.raw.create_fence(&vk::FenceCreateInfo::default(), None) }
            .vk_context("vkCreateFence")?;
        self.set_name(fence, format_args!("vkphong fence ({what})"));
        let cmds = [cmd];
        let submit = [vk::SubmitInfo::default().command_buffers(&cmds)];
        let mut submitted = false;
        let result = (|| {
            let queue =
                owned.queue.lock().map_err(|_| Error::Usage("the queue mutex was poisoned".into()))?;
            // SAFETY: `cmd` is a recorded primary command buffer of this device; the queue is
            // externally synchronised by the mutex.
            unsafe { self.raw.queue_submit(*queue, &submit, fence) }
                .vk_context(&format!("vkQueueSubmit ({what})"))?;
            submitted = true;
            drop(queue);
            // SAFETY: the fence was just submitted.
            unsafe { self.raw.wait_for_fences(&[fence], true, u64::MAX) }
                .vk_context(&format!("waiting for {what}"))
        })();
        // A failed wait (out of memory, say) does not mean the work is done: wait for the whole device
        // before anything it uses is freed. Only if that fails too, other than by losing the device
        // (after which nothing is pending), may the work still run: then the fence is leaked and the
        // device refuses further submissions.
        let still_pending = result.is_err() && submitted && {
            let idle = match owned.queue.lock() {
                // SAFETY: the mutex holds vkphong's only queue of this device, so every queue is
                // externally synchronised.
                Ok(_queue) => unsafe { self.raw.device_wait_idle() },
                Err(_) => Err(vk::Result::ERROR_UNKNOWN),
            };
            matches!(idle, Err(r) if r != vk::Result::ERROR_DEVICE_LOST)
        };
        if still_pending {
            owned.failed.store(true, std::sync::atomic::Ordering::SeqCst);
        } else {
            // SAFETY: the fence is signalled, or was never submitted, or the device is idle or lost:
            // no pending use remains.
            unsafe { self.raw.destroy_fence(fence, None) };
        }
        result
    }

    /// Refuses to go on after a wait for submitted work failed with that work possibly still
    /// pending (see `submit_and_wait`): recording into or freeing what it uses would be undefined.
    pub(crate) fn check_usable(&self) -> Result<()> {
        if self.owned.as_ref().is_some_and(|o| o.failed.load(std::sync::atomic::Ordering::SeqCst)) {
            return Err(Error::Usage(
                "an earlier wait for this device's work failed and the work may still be running; \
                 create a new device"
                    .into(),
            ));
        }
        Ok(())
    }

    /// Waits until vkphong's own device is idle. On a host's device (see [`Device::from_host`]) it
    /// returns [`Error::Usage`]: `vkDeviceWaitIdle` needs every queue of the device externally
    /// synchronised, and only the host can do that for its queues, so wait on its fences instead.
    pub fn wait_idle(&self) -> Result<()> {
        let owned = self.owned.as_ref().ok_or_else(|| {
            Error::Usage(
                "a host device: vkphong cannot synchronise the host's queues for vkDeviceWaitIdle; wait \
                 on the host's fences"
                    .into(),
            )
        })?;
        // vkphong's device has one queue, and every use of it holds this mutex.
        let queue = owned.queue.lock().map_err(|_| Error::Usage("the queue mutex was poisoned".into()))?;
        // SAFETY: vkphong created this device; its only queue is externally synchronised by the lock.
        let r = unsafe { self.raw.device_wait_idle() }.vk_context("vkDeviceWaitIdle");
        drop(queue);
        r
    }
}

impl Drop for Device {
    fn drop(&mut self) {
        if self.check_usable().is_err() {
            // A failed wait left work pending, and the objects it may use were leaked: so is the
            // device (destroying it with them alive is invalid).
            return;
        }
        if self.owned.is_some() {
            // SAFETY: vkphong created this device; every object built on it holds an Arc<Device>, so
            // none is left, and no other thread can submit to its queue.
            let _ = unsafe { self.raw.device_wait_idle() };
        }
        // SAFETY: this drops vkphong's reference to the allocator, after the device went idle and
        // before it is destroyed. vkphong never hands the Arc out (`allocator` lends a reference), so
        // for a device vkphong created this is the last one and frees every memory block now; a host
        // that supplied the allocator to `from_host` keeps its own reference under that contract.
        unsafe { ManuallyDrop::drop(&mut self.allocator) };
        if let Some(owned) = self.owned.take() {
            // SAFETY: vkphong created this device, it is idle, and its memory is freed (above).
            unsafe { self.raw.destroy_device(None) };
            if let Some(m) = &owned.messenger {
                // SAFETY: created by this Device; the instance is still alive.
                unsafe { m.loader.destroy_debug_utils_messenger(m.raw, None) };
            }
            // SAFETY: all children of the instance are gone.
            unsafe { self.instance.destroy_instance(None) };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fake(kind: DeviceKind, index: usize, name: &str) -> (vk::PhysicalDevice, DeviceInfo, u32) {
        (
            vk::PhysicalDevice::null(),
            DeviceInfo {
                index,
                name: name.into(),
                kind,
                api_version: "1.3.0".into(),
                driver: String::new(),
                limits: DeviceLimits {
                    max_workgroups: [65535; 3],
                    max_storage_range: 1 << 27,
                    max_uniform_range: 65536,
                    uniform_align: 16,
                    storage_align: 16,
                    max_image_dimension: 16384,
                    max_texel_elements: 1 << 27,
                    max_workgroup_invocations: 1024,
                    timestamp_period: 1.0,
                    timestamps: true,
                    device_heap: 1 << 31,
                    unified_memory: true,
                    subgroup_arithmetic: true,
                },
                features: EnabledFeatures::default(),
                supported: EnabledFeatures::default(),
            },
            0,
        )
    }

    #[test]
    fn prefers_discrete_then_integrated_then_cpu() {
        let c = vec![
            fake(DeviceKind::Cpu, 0, "llvmpipe"),
            fake(DeviceKind::Integrated, 1, "Intel UHD"),
            fake(DeviceKind::Discrete, 2, "NVIDIA H100"),
        ];
        assert_eq!(select(&c, None).unwrap().1.index, 2);
        assert_eq!(select(&c[..2], None).unwrap().1.index, 1);
        assert_eq!(select(&c, Some("0")).unwrap().1.name, "llvmpipe");
        assert_eq!(select(&c, Some("nvidia")).unwrap().1.index, 2);
        // A selector that matches nothing names itself and the listing, not the driver packages
        // (there are devices, just not that one).
        let e = select(&c, Some("radeon")).unwrap_err().to_string();
        assert!(e.contains("\"radeon\"") && e.contains("vkphong devices") && !e.contains("apt-get"), "{e}");
        let e = select(&c, Some("7")).unwrap_err().to_string();
        assert!(e.contains("index 7") && e.contains("vkphong devices"), "{e}");
        let e = select(&[], None).unwrap_err().to_string();
        assert!(e.contains("mesa-vulkan-drivers"), "{e}");
    }
}
