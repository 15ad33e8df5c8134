//! glTF: `gltf::load` on arbitrary bytes, binary (`.glb`) and JSON (`.gltf`) alike (the loader tells them
//! apart by the `glTF` magic), written to a scratch file. A scene it returns must be consistent: every
//! index names a vertex, every vertex a material, and every coordinate is finite.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vkphong::io::gltf::{load, ImportOptions};

fuzz_target!(|data: &[u8]| {
    let path = vkphong_fuzz::scratch_file("input.gltf", data);
    if let Ok(s) = load(&path, &ImportOptions::default()) {
        let n = s.mesh.vertices.len();
        assert_eq!(s.mesh.indices.len() % 3, 0, "a partial triangle");
        assert!(s.mesh.indices.iter().all(|&i| (i as usize) < n), "an index past the vertices");
        let m = s.materials.len();
        for v in &s.mesh.vertices {
            assert!((v.material as usize) < m, "material {} of {m}", v.material);
            assert!(v.position.iter().chain(&v.normal).all(|c| c.is_finite()), "{v:?}");
        }
        assert!(s.light_scale.is_finite(), "light scale {}", s.light_scale);
    }
});
