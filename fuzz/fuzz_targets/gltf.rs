//! glTF: `gltf::load` on arbitrary bytes, binary (`.glb`) and JSON (`.gltf`) alike (the loader tells them
//! apart by the `glTF` magic), written to a scratch file. A scene it returns must be consistent: every
//! index names a vertex, every vertex a material, and every coordinate is finite.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vkphong::io::gltf::{load, ImportOptions};

fuzz_target!(|data: &[u8]| {
    let path = vkphong_fuzz::scratch_file("input.gltf", data);
    if let Ok(s) = load(&path, &ImportOptions::default()) {
        vkphong_fuzz::check_gltf_scene(&s);
    }
});
