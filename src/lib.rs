//! vkphong: a Vulkan compute-shader Phong shading engine for deferred renderers.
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
