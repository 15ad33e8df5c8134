//! Criterion bench of LightingPass::record (being written).
fn main() {}
