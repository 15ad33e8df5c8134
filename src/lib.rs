//! vkphong: a Vulkan compute-shader Phong shading engine for deferred renderers.
//!
//! A deferred renderer writes a G-buffer (world position, interpolated normal and material index per
//! pixel); vkphong lights it with the full Phong (or Blinn-Phong) sum over point, directional, spot and
//! ambient lights in a compute shader, on any Vulkan 1.2 device — Mesa's lavapipe where there is no
//! GPU — and [`reference`](mod@reference) evaluates the same formula in f64 on the CPU to check it.
//!
//! # Quick start: the self-contained path
//!
//! vkphong creates a headless device, uploads a host G-buffer, shades it and reads the image back:
//!
//! ```
//! use vkphong::{Engine, DeviceOptions, ShadeOptions};
//!
//! # fn main() -> vkphong::Result<()> {
//! let gbuffer = vkphong::synthetic::gbuffer(64, 36);          // or vkphong::io::exr::read_gbuffer(path)?
//! let scene = vkphong::synthetic::scene(8, 1, 64.0 / 36.0);   // or vkphong::io::read_scene(path)?
//! # let require = std::env::var("VKPHONG_REQUIRE_GPU").is_ok_and(|v| v == "1");
//! # if !require && vkphong::gpu::list_devices().map_or(true, |d| d.is_empty()) { return Ok(()); }
//! let mut engine = Engine::new(&DeviceOptions::default())?;
//! let out = engine.shade(&gbuffer, &scene, &ShadeOptions::default())?;
//! println!("kernel {:.2} ms on {}", out.timings.kernel_ms, engine.device().info().name);
//!
//! // Check it against the f64 reference.
//! let reference = vkphong::reference::shade(&gbuffer, &scene)?;
//! let stats = vkphong::metrics::compare(&out.pixels, &reference);
//! assert!(stats.passes(vkphong::metrics::DEFAULT_TOLERANCE));
//! # assert!(engine.device().validation_messages().is_empty());
//! # Ok(())
//! # }
//! ```
//!
//! # Quick start: embedding in your own renderer
//!
//! On your own instance and device (enable what [`required_device_features`] lists), wrap your
//! handles with [`gpu::Device::from_host`], build a [`LightingPass`] once, and each frame call
//! [`LightingPass::record`] into your own command buffer. vkphong never submits, waits or touches a
//! queue; it records barriers and dispatches and leaves synchronisation and submission to you.
//!
//! ```no_run
//! # fn host(instance: ash::Instance, physical: ash::vk::PhysicalDevice, device: ash::Device,
//! #         queue_family: u32, cmd: ash::vk::CommandBuffer, position: ash::vk::ImageView,
//! #         normal: ash::vk::ImageView, material: ash::vk::ImageView, output: ash::vk::ImageView,
//! #         scene: &vkphong::Scene) -> vkphong::Result<()> {
//! use vkphong::shade::{GBufferInput, InputKind, LightingPassDesc, OutputKind};
//! use vkphong::{FrameInputs, LightingPass};
//!
//! let enabled = vkphong::gpu::EnabledFeatures::default(); // what you enabled on `device`
//! // SAFETY: the handles are valid and outlive everything vkphong builds on them.
//! let vk = unsafe { vkphong::gpu::Device::from_host(instance, physical, device, queue_family, enabled, None)? };
//! let desc = LightingPassDesc {
//!     input: InputKind::Images,
//!     output: OutputKind::Image,
//!     frames_in_flight: 2,
//!     ..LightingPassDesc::default()
//! };
//! let mut pass = LightingPass::new(&vk, desc)?;
//! pass.prepare(scene)?; // compile the scene's pipelines now rather than in the first frame
//! // Per frame: G-buffer images in SHADER_READ_ONLY_OPTIMAL, output (RGBA32F storage) in GENERAL.
//! let gbuffer = GBufferInput::images(position, normal, material);
//! // SAFETY: `cmd` is recording on `device`; the views live, in those layouts, until the frame's
//! // fence signals, and the frame slot 0 is not in use by a pending submission.
//! unsafe { pass.record(cmd, &FrameInputs::images(0, scene, [1280, 720], gbuffer, output)) }?;
//! # Ok(())
//! # }
//! ```
//!
//! `examples/deferred.rs` is a complete, commented deferred renderer doing exactly this with ash.
//!
//! # Thread safety
//!
//! There is no global state. [`gpu::Device`] is `Send + Sync` and shared through `Arc`; its queue and
//! allocator are behind mutexes. [`LightingPass`] and [`Engine`] are `Send` but not `Sync`: move them
//! between threads freely, use each from one thread at a time (their methods take `&mut self`). Several
//! passes and engines may share one device.
//!
//! # Modules
//!
//! [`model`] is the Phong model as plain data (with scene JSON), [`gbuffer`] the host G-buffer,
//! [`reference`](mod@reference) the CPU oracle, [`metrics`] the error measures, [`shade`] the lighting pass and its
//! variants, [`engine`] the self-contained path, [`render`] the glTF render path, [`io`] file formats,
//! [`gpu`] the Vulkan plumbing, [`bench`](mod@bench) and [`tradeoff`] the measurements.
#![warn(missing_docs)]
#![warn(unsafe_op_in_unsafe_fn)]
#![cfg_attr(not(test), deny(clippy::unwrap_used))]

pub mod bench;
pub mod engine;
pub mod error;
pub mod gbuffer;
pub mod gpu;
pub mod io;
pub mod mesh;
pub mod metrics;
pub mod model;
pub mod plot;
pub mod reference;
pub mod render;
pub mod shade;
pub mod synthetic;
pub mod tradeoff;

/// The SPIR-V of every shader variant, compiled from `glsl/` by `build.rs`.
///
/// The G-buffer raster shaders (`gbuffer.vert`, `gbuffer.frag`) that `vkphong render` uses can serve a
/// host renderer too (`examples/deferred.rs` does). Their vertex input is [`mesh::Vertex`]; their push
/// constants, for both stages, are `{ mat4 view_proj; vec4 eye; }` (80 bytes): world-to-clip, and the
/// eye position in `eye.xyz` with, in `eye.w`, a depth cut: fragments whose depth is below it are
/// discarded (a perspective camera's far plane with reversed depth, znear / zfar). Set `eye.w` to 0
/// for no cut, always so with a standard (non-reversed) depth buffer.
pub mod shaders {
    include!(concat!(env!("OUT_DIR"), "/shaders.rs"));
}

pub use engine::{Engine, ShadeOptions, Shaded, Timings};
pub use error::{Error, Result};
pub use gbuffer::GBuffer;
pub use gpu::{required_device_features, Device, DeviceOptions};
pub use model::{Light, Material, Scene, SpecularModel};
pub use shade::{
    BufferEncoding, FrameInputs, GBufferInput, LightingPass, LightingPassDesc, OutputTarget, Precision,
    SpecularAccuracy,
};
