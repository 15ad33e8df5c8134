//! Triangle meshes for the render path: world-space vertices with normals and material indices, and
//! per-vertex normal generation (the lecture's algorithm, with its accumulator bug fixed).
//!
//! (Being written: see src/io/gltf.rs for the loader.)
