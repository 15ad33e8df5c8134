//! The lighting pass: kernel variants, uniform layouts and recording into a command buffer.

pub mod layout;
mod pass;
mod variant;

pub use layout::BufferEncoding;
pub use pass::{
    output_element_bytes, BufferRange, FrameInputs, GBufferInput, InputKind, LightingPass, LightingPassDesc,
    OutputKind, OutputTarget, RecordInfo, MAX_FRAMES_IN_FLIGHT, MAX_VIEWS,
};
pub use variant::{
    cull_radius, explain, integer_exponents, max_contribution, shaded_lights, BakedMaterials, Chunk,
    ChunkPlan, Epsilon, KernelSpec, LightBudget, LightData, MaterialData, Precision, SceneTerms,
    SpecularAccuracy, AUTO_BAKE_MAX_CHUNKS, FEW_LIGHTS, FEW_LIGHTS_HIGHEST_BIT, INTEGER_POWER_LIMIT,
    MAX_CULLED_PER_CHUNK, MAX_DIR_PER_CHUNK, MAX_POINT_PER_CHUNK, MAX_SPOT_PER_CHUNK,
};
