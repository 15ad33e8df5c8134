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

/// A G-buffer `read_gbuffer` returned from `path`: consistent (every channel holds width x height
/// pixels), and read again in bands of three rows through `GBufferFile` (as `vkphong shade` reads),
/// the same bits.
pub fn check_exr_gbuffer(path: &std::path::Path, g: &vkphong::GBuffer) {
    if let Err(e) = g.check_layout("fuzz.exr") {
        panic!("read_gbuffer returned an inconsistent G-buffer: {e}");
    }
    let file = vkphong::io::exr::GBufferFile::open(path).expect("read_gbuffer read it, so open does");
    assert_eq!((file.width(), file.height()), (g.width, g.height));
    let bits = |v: &[[f32; 3]]| v.iter().flat_map(|p| p.map(f32::to_bits)).collect::<Vec<u32>>();
    let mut y0 = 0;
    while y0 < g.height {
        let rows = 3.min(g.height - y0);
        let band = file.read_rows(y0, rows).expect("read_gbuffer read every row, so read_rows does");
        let (a, b) = ((y0 * g.width) as usize, ((y0 + rows) * g.width) as usize);
        assert_eq!(bits(&band.position), bits(&g.position[a..b]), "positions of rows {y0} + {rows}");
        assert_eq!(bits(&band.normal), bits(&g.normal[a..b]), "normals of rows {y0} + {rows}");
        assert_eq!(band.material, g.material[a..b], "materials of rows {y0} + {rows}");
        y0 += rows;
    }
}
