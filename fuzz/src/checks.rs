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
    // The band reader refuses what read_gbuffer, holding the whole image anyway, does not: a chunk that
    // decodes to more than MAX_CHUNK_BYTES.
    let file = match vkphong::io::exr::GBufferFile::open(path) {
        Ok(f) => f,
        Err(vkphong::Error::Limit { what, value, limit, .. }) if what.contains("one chunk's pixel data") => {
            assert!(value > limit && limit == vkphong::io::exr::MAX_CHUNK_BYTES);
            return;
        }
        Err(e) => panic!("read_gbuffer read it, so open does: {e}"),
    };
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
    check_against_exr_reader(path, g);
}

/// exr's own whole-image reader, which `read_gbuffer` used before the band reader, must read the same
/// bits from a file that names its channels plainly (`P.X` to `N.Z`, and `M` if any) in a single
/// part. (Other layouts are resolved by vkphong's channel rules, which the unit tests cover.)
fn check_against_exr_reader(path: &std::path::Path, g: &vkphong::GBuffer) {
    use exr::prelude::*;
    let single = exr::meta::MetaData::read_from_file(path, false).is_ok_and(|m| {
        m.headers.len() == 1
            && m.headers[0].own_attributes.layer_name.as_ref().is_none_or(|n| n.to_string().is_empty())
    });
    if !single {
        return;
    }
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .expect("read_gbuffer read it, so exr's reader does");
    let list = &image.layer_data.channel_data.list;
    let plane = |name: &str| -> Option<Vec<f32>> {
        list.iter().find(|c| c.name.to_string() == name).map(|c| match &c.sample_data {
            FlatSamples::F16(v) => v.iter().map(|h| h.to_f32()).collect(),
            FlatSamples::F32(v) => v.clone(),
            FlatSamples::U32(v) => v.iter().map(|&u| u as f32).collect(),
        })
    };
    let names = ["P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z"];
    let Some(planes) = names.iter().map(|n| plane(n)).collect::<Option<Vec<Vec<f32>>>>() else {
        return;
    };
    let n = g.position.len();
    for (k, p) in planes.iter().enumerate() {
        let ours: Vec<u32> =
            (0..n).map(|i| if k < 3 { g.position[i][k] } else { g.normal[i][k - 3] }.to_bits()).collect();
        let theirs: Vec<u32> = p.iter().map(|v| v.to_bits()).collect();
        assert_eq!(ours, theirs, "{} read by exr's reader", names[k]);
    }
    if let Some(m) = plane("M") {
        for (i, v) in m.iter().enumerate() {
            let valid = v.is_finite() && *v >= 0.0 && v.fract() == 0.0 && *v < u32::MAX as f32;
            let expected = if valid { *v as u32 } else { 0 };
            assert_eq!(g.material[i], expected, "M of pixel {i} ({v}) read by exr's reader");
        }
    }
}
