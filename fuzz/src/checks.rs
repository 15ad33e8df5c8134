//! Consistency checks on what a reader returns, shared by the fuzz targets and the main crate's
//! `tests/fuzz_corpus.rs` (which includes this file with `#[path]`). Each panics on a violation.

/// A loaded glTF scene: whole triangles, every index names a vertex, every vertex a material, and
/// every coordinate is finite; every usable camera has a finite pose and every unusable one names its
/// field.
pub fn check_gltf_scene(s: &vkphong::io::gltf::GltfScene) {
    let n = s.mesh.vertices.len();
    assert_eq!(s.mesh.indices.len() % 3, 0, "a partial triangle");
    assert!(s.mesh.indices.iter().all(|&i| (i as usize) < n), "an index past the vertices");
    let m = s.materials.len();
    for v in &s.mesh.vertices {
        assert!((v.material as usize) < m, "material {} of {m}", v.material);
        assert!(v.position.iter().chain(&v.normal).all(|c| c.is_finite()), "{v:?}");
    }
    assert!(s.light_scale.is_finite(), "light scale {}", s.light_scale);
    for c in &s.cameras {
        match c {
            Ok(c) => assert!(c.view_to_world.is_finite(), "camera {c:?}"),
            Err(bad) => assert!(!bad.field.is_empty() && !bad.message.is_empty(), "{bad:?}"),
        }
    }
}
