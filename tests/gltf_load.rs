//! glTF loading: the Blender-exported assets in `../shared/assets/blender` load with the facts their
//! README states, and broken files (random bytes, a truncated .glb, a missing external buffer, a LINES
//! primitive) give errors that name the file and the problem.

use std::path::{Path, PathBuf};

use glam::{DMat4, DQuat, DVec3};
use vkphong::io::gltf::{load, GltfScene, ImportOptions, Projection};
use vkphong::model::Light;
use vkphong::Scene;

const ASSETS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/assets/blender");

fn assets() -> Option<PathBuf> {
    let dir = PathBuf::from(ASSETS);
    if dir.is_dir() {
        Some(dir)
    } else {
        println!("SKIPPED: ../shared/assets is absent");
        None
    }
}

fn tmp(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("gltf_load");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn load_default(path: &Path) -> GltfScene {
    load(path, &ImportOptions::default()).unwrap_or_else(|e| panic!("{e}"))
}

fn describe(name: &str, s: &GltfScene) {
    let counts = Scene { lights: s.lights.clone(), ..Scene::default() }.light_counts();
    println!(
        "{name}: {} vertices, {} triangles, {} materials ({:?}), lights: {} point, {} directional, {} spot, \
         {} cameras, generated normals for {} primitives, light scale {:.3e}, bounds {:?}",
        s.mesh.vertices.len(),
        s.mesh.triangle_count(),
        s.materials.len(),
        s.materials.iter().map(|m| m.name.as_deref().unwrap_or("<default>")).collect::<Vec<_>>(),
        counts.point,
        counts.directional,
        counts.spot,
        s.cameras.len(),
        s.generated_normals,
        s.light_scale,
        s.mesh.bounds(),
    );
}

/// Facts every loaded scene must satisfy, whatever the file.
fn check_common(name: &str, s: &GltfScene) {
    assert!(!s.mesh.vertices.is_empty(), "{name}: no vertices");
    assert_eq!(s.mesh.indices.len() % 3, 0);
    for v in &s.mesh.vertices {
        assert!(v.position.iter().all(|c| c.is_finite()));
        let n = DVec3::from(v.normal.map(f64::from));
        assert!((n.length() - 1.0).abs() < 1e-4, "{name}: normal {n} is not unit length");
        assert!((v.material as usize) < s.materials.len());
    }
    assert!(s.mesh.indices.iter().all(|&i| (i as usize) < s.mesh.vertices.len()));
    // One doubleSided flag per material (the default, where a primitive has none, is last).
    assert_eq!(s.materials.len(), s.double_sided.len());
    // The whole thing is a valid Phong scene.
    let scene = Scene { materials: s.materials.clone(), lights: s.lights.clone(), ..Scene::default() };
    scene.validate(name).unwrap_or_else(|e| panic!("{name}: {e}"));
}

#[test]
fn every_blender_asset_loads() {
    let Some(dir) = assets() else { return };
    let mut names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    names.sort();
    assert!(!names.is_empty());
    for path in names {
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let s = load_default(&path);
        describe(&name, &s);
        check_common(&name, &s);
    }
}

#[test]
fn suzanne_lights() {
    let Some(dir) = assets() else { return };
    let s = load_default(&dir.join("suzanne-lights.glb"));
    describe("suzanne-lights.glb", &s);
    assert_eq!(s.cameras.len(), 1);
    let counts = Scene { lights: s.lights.clone(), ..Scene::default() }.light_counts();
    assert!(counts.point >= 1 && counts.directional >= 1 && counts.spot >= 1, "{counts:?}");
    let t = s.mesh.triangle_count();
    assert!((15_500..=16_000).contains(&t), "{t} triangles, the README says ~15.7k");
    assert_eq!(s.generated_normals, 0);
    assert_eq!(s.materials[0].name.as_deref(), Some("plastic"));

    // The camera: perspective, placed at its node (translation (0, 1.5, 6)), rigid.
    let cam = s.camera(0).expect("the camera is valid");
    assert_eq!(cam.name.as_deref(), Some("Camera"));
    assert!(matches!(cam.projection, Projection::Perspective { yfov, .. } if (yfov - 0.3996).abs() < 1e-3));
    let eye = cam.view_to_world.transform_point3(DVec3::ZERO);
    assert!((eye - DVec3::new(0.0, 1.5, 6.0)).length() < 1e-6, "{eye}");
    let (scale, _, _) = cam.view_to_world.to_scale_rotation_translation();
    assert!((scale - DVec3::ONE).abs().max_element() < 1e-9);

    // Automatic exposure: the brightest light contributes 1 at the mesh bounds' centre.
    let (lo, hi) = s.mesh.bounds().unwrap();
    let center = (lo + hi) / 2.0;
    let mut brightest = 0.0f64;
    for l in &s.lights {
        let at_center = match l {
            Light::Point(p) => p.diffuse.max_element() / p.position.distance_squared(center),
            Light::Spot(p) => p.diffuse.max_element() / p.position.distance_squared(center),
            Light::Directional(d) => d.diffuse.max_element(),
            Light::Ambient(_) => unreachable!(),
        };
        brightest = brightest.max(at_center);
    }
    assert!((brightest - 1.0).abs() < 1e-9, "brightest light contributes {brightest}");
    assert!(s.light_scale > 0.0 && s.light_scale < 1e-2, "light scale {}", s.light_scale);

    // The spot light: cone angles from the file, pointing along its node's -Z.
    let spot = s.lights.iter().find_map(|l| if let Light::Spot(s) = l { Some(s) } else { None }).unwrap();
    assert!((spot.inner_cone - 0.2967).abs() < 1e-3 && (spot.outer_cone - 0.3491).abs() < 1e-3);
    assert_eq!(spot.attenuation, vkphong::model::Attenuation::INVERSE_SQUARE);
    assert!((spot.position - DVec3::new(-3.0, 2.0, 3.0)).length() < 1e-6);

    // An explicit exposure is applied as it is.
    let s2 =
        load(&dir.join("suzanne-lights.glb"), &ImportOptions { exposure: Some(1.0), ambient_factor: 0.5 })
            .unwrap();
    assert_eq!(s2.light_scale, 1.0);
    let point = s2.lights.iter().find_map(|l| if let Light::Point(p) = l { Some(p) } else { None }).unwrap();
    assert!((point.diffuse.x - 27175.706).abs() < 1e-2, "{}", point.diffuse);
    assert!((s2.materials[0].ka - s2.materials[0].kd * 0.5).length() < 1e-12);
}

#[test]
fn suzanne_without_normals_gets_generated_ones() {
    let Some(dir) = assets() else { return };
    let s = load_default(&dir.join("suzanne-no-normals.gltf"));
    describe("suzanne-no-normals.gltf", &s);
    assert!(s.generated_normals >= 1);
    assert!(s.lights.is_empty());
    assert_eq!(s.light_scale, 1.0);
    // Same geometry as the .glb with normals; the generated normals mostly agree with Blender's smooth ones.
    let with = load_default(&dir.join("suzanne-lights.glb"));
    assert_eq!(s.mesh.triangle_count(), with.mesh.triangle_count());
    assert_eq!(s.mesh.vertices.len(), with.mesh.vertices.len());
    let close = s
        .mesh
        .vertices
        .iter()
        .zip(&with.mesh.vertices)
        .filter(|(a, b)| {
            assert_eq!(a.position, b.position);
            DVec3::from(a.normal.map(f64::from)).dot(DVec3::from(b.normal.map(f64::from))) > 0.9
        })
        .count();
    println!("{close} of {} generated normals within 25 degrees of Blender's", s.mesh.vertices.len());
    assert!(close * 10 >= s.mesh.vertices.len() * 8);
}

#[test]
fn hierarchy_places_children_by_the_rotated_scaled_parent() {
    let Some(dir) = assets() else { return };
    let path = dir.join("hierarchy-no-camera.glb");
    let s = load_default(&path);
    describe("hierarchy-no-camera.glb", &s);
    assert!(s.cameras.is_empty());
    assert!(s.lights.is_empty());
    assert_eq!(s.materials.len(), 7, "7 glTF materials; every primitive has one, so no default");

    // An independent computation with the gltf crate's own importer and transform math: world bounds
    // of every mesh instance, and the bounds the file would have without any transform.
    let (doc, buffers, _) = gltf::import(&path).unwrap();
    let scene = doc.default_scene().unwrap();
    let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
    let (mut raw_lo, mut raw_hi) = (lo, hi);
    let mut stack: Vec<(gltf::Node, DMat4)> = scene.nodes().map(|n| (n, DMat4::IDENTITY)).collect();
    let mut instances = 0;
    while let Some((node, parent)) = stack.pop() {
        let local = DMat4::from_cols_array_2d(&node.transform().matrix().map(|c| c.map(f64::from)));
        let world = parent * local;
        if let Some(mesh) = node.mesh() {
            instances += 1;
            for prim in mesh.primitives() {
                let reader = prim.reader(|b| Some(&buffers[b.index()]));
                for p in reader.read_positions().unwrap() {
                    let p = DVec3::from(p.map(f64::from));
                    raw_lo = raw_lo.min(p);
                    raw_hi = raw_hi.max(p);
                    let w = world.transform_point3(p);
                    lo = lo.min(w);
                    hi = hi.max(w);
                }
            }
        }
        stack.extend(node.children().map(|c| (c, world)));
    }
    assert_eq!(instances, 7);
    let (got_lo, got_hi) = s.mesh.bounds().unwrap();
    println!("world bounds {got_lo} .. {got_hi}; expected {lo} .. {hi}; untransformed {raw_lo} .. {raw_hi}");
    assert!((got_lo - lo).abs().max_element() < 1e-5 && (got_hi - hi).abs().max_element() < 1e-5);
    assert!(
        (got_lo - raw_lo).abs().max_element() > 0.1 || (got_hi - raw_hi).abs().max_element() > 0.1,
        "the bounds are the untransformed ones"
    );

    // The children of the parent "Empty" (rotated 30 degrees about Y, scaled 1.5, raised 0.5): the
    // middle cube (Cube.001 at the parent's origin, half size 0.4) spans 1.5 x its own size.
    let parent = DMat4::from_scale_rotation_translation(
        DVec3::splat(1.5),
        DQuat::from_xyzw(0.0, 0.258819043636322, 0.0, 0.9659258127212524),
        DVec3::new(0.0, 0.5, 0.0),
    );
    let cube_corner = parent.transform_point3(DVec3::splat(0.4));
    assert!(
        s.mesh
            .vertices
            .iter()
            .any(|v| (DVec3::from(v.position.map(f64::from)) - cube_corner).length() < 1e-5),
        "no vertex at the transformed cube corner {cube_corner}"
    );
    // Normals follow the rotation: the cubes are flat-shaded, so some normals are the parent's rotated +X.
    let rotated_x = parent.transform_vector3(DVec3::X).normalize();
    assert!(s.mesh.vertices.iter().any(|v| DVec3::from(v.normal.map(f64::from)).dot(rotated_x) > 1.0 - 1e-6));

    // Metallic and rough materials map as documented.
    let metal0 = &s.materials[0];
    assert_eq!(metal0.name.as_deref(), Some("metal0"));
    assert!(metal0.kd.length() < 1e-12, "metallic (default factor 1): no diffuse");
    assert!((metal0.ks - DVec3::new(0.9, 0.8, 0.5)).abs().max_element() < 1e-6);
    assert!((metal0.shininess - (2.0 / 0.2f64.powi(4) - 2.0)).abs() < 0.1, "{}", metal0.shininess);
    let paint0 = &s.materials[3];
    assert!((paint0.kd - DVec3::new(0.1, 0.3, 0.8)).abs().max_element() < 1e-6);
    assert!((paint0.ks - DVec3::splat(0.04)).abs().max_element() < 1e-12);
}

#[test]
fn icosphere_dense() {
    let Some(dir) = assets() else { return };
    let s = load_default(&dir.join("icosphere-dense.glb"));
    describe("icosphere-dense.glb", &s);
    assert_eq!(s.mesh.triangle_count(), 81_920);
    let counts = Scene { lights: s.lights.clone(), ..Scene::default() }.light_counts();
    assert_eq!((counts.point, counts.directional, counts.spot), (2, 0, 0));
    assert_eq!(s.cameras.len(), 1);
    // A sphere of radius 1.5 at the origin: positions on it, normals radial.
    for v in &s.mesh.vertices {
        let p = DVec3::from(v.position.map(f64::from));
        assert!((p.length() - 1.5).abs() < 1e-3);
        assert!(p.normalize().dot(DVec3::from(v.normal.map(f64::from))) > 0.99);
    }
}

fn expect_error(path: &Path, what: &[&str]) -> String {
    let e = match load(path, &ImportOptions::default()) {
        Ok(_) => panic!("{} loaded, expected an error", path.display()),
        Err(e) => e.to_string(),
    };
    println!("{e}");
    assert!(e.contains(&path.display().to_string()), "the error does not name the file: {e}");
    for w in what {
        assert!(e.contains(w), "the error does not say `{w}`: {e}");
    }
    e
}

#[test]
fn random_bytes_are_not_gltf() {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let bytes: Vec<u8> = (0..4096)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 24) as u8
        })
        .collect();
    let path = tmp("random.glb");
    std::fs::write(&path, &bytes).unwrap();
    expect_error(&path, &["not a glTF 2.0 file"]);
    // Random bytes behind a valid magic are a broken container, not a panic.
    let mut with_magic = b"glTF\x02\0\0\0".to_vec();
    with_magic.extend_from_slice(&bytes);
    std::fs::write(&path, &with_magic).unwrap();
    expect_error(&path, &["binary glTF"]);
}

#[test]
fn truncated_glb() {
    let Some(dir) = assets() else { return };
    let bytes = std::fs::read(dir.join("suzanne-lights.glb")).unwrap();
    let path = tmp("truncated.glb");
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    expect_error(&path, &["truncated"]);
    // Cut inside the JSON chunk and inside the 12-byte header too.
    std::fs::write(&path, &bytes[..100]).unwrap();
    expect_error(&path, &["truncated"]);
    std::fs::write(&path, &bytes[..7]).unwrap();
    expect_error(&path, &["truncated"]);
}

/// Standard base64 with padding.
fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(A[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// A one-primitive glTF document over the given buffer `uri`, with `mode`.
fn document(uri: &str, byte_length: usize, count: usize, mode: u32) -> String {
    format!(
        r#"{{
  "asset": {{ "version": "2.0" }},
  "scene": 0,
  "scenes": [{{ "nodes": [0] }}],
  "nodes": [{{ "mesh": 0 }}, {{ "mesh": 1 }}],
  "meshes": [
    {{ "primitives": [{{ "attributes": {{ "POSITION": 0 }} }}] }},
    {{ "primitives": [{{ "attributes": {{ "POSITION": 0 }}, "mode": {mode} }}] }}
  ],
  "accessors": [{{ "bufferView": 0, "componentType": 5126, "count": {count}, "type": "VEC3" }}],
  "bufferViews": [{{ "buffer": 0, "byteLength": {byte_length} }}],
  "buffers": [{{ "byteLength": {byte_length}, "uri": "{uri}" }}]
}}"#
    )
}

#[test]
fn missing_external_buffer_names_the_uri() {
    let path = tmp("missing-buffer.gltf");
    std::fs::write(&path, document("no-such-buffer.bin", 36, 3, 4)).unwrap();
    expect_error(&path, &["buffers[0].uri", "no-such-buffer.bin"]);
    // With the buffer file present the same document loads.
    let bin = f32_bytes(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    std::fs::write(tmp("present-buffer.bin"), &bin).unwrap();
    let path = tmp("present-buffer.gltf");
    std::fs::write(&path, document("present-buffer.bin", 36, 3, 4)).unwrap();
    let s = load_default(&path);
    assert_eq!(s.mesh.triangle_count(), 1);
    assert_eq!(s.generated_normals, 1);
    assert!(s.mesh.vertices.iter().all(|v| v.normal == [0.0, 0.0, 1.0]));
}

#[test]
fn lines_primitive_is_rejected_by_name() {
    let bin = f32_bytes(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    let uri = format!("data:application/octet-stream;base64,{}", base64(&bin));
    let path = tmp("lines.gltf");
    // Node 1 (mesh 1, LINES) is outside the scene, so this document loads ...
    std::fs::write(&path, document(&uri, 36, 3, 1)).unwrap();
    assert_eq!(load_default(&path).mesh.triangle_count(), 1);
    // ... and with it in the scene it does not.
    let doc = document(&uri, 36, 3, 1).replace(r#""nodes": [0] }"#, r#""nodes": [0, 1] }"#);
    std::fs::write(&path, doc).unwrap();
    expect_error(&path, &["meshes[1].primitives[0]", "mode Lines is not supported (triangles only)"]);
    for (mode, name) in [(0, "Points"), (2, "LineLoop"), (3, "LineStrip")] {
        let doc = document(&uri, 36, 3, mode).replace(r#""nodes": [0] }"#, r#""nodes": [1] }"#);
        std::fs::write(&path, doc).unwrap();
        expect_error(&path, &["meshes[1].primitives[0]", &format!("mode {name} is not supported")]);
    }
    // A triangle primitive too short for one triangle is named too.
    std::fs::write(&path, document(&uri, 24, 2, 4)).unwrap();
    expect_error(&path, &["meshes[0].primitives[0].attributes.POSITION", "at least 3 vertices"]);
}

#[test]
fn other_broken_documents() {
    let bin = f32_bytes(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
    let uri = format!("data:application/octet-stream;base64,{}", base64(&bin));
    let path = tmp("broken.gltf");
    let cases: Vec<(String, Vec<&str>)> = vec![
        // An accessor reading past its buffer view.
        (document(&uri, 36, 4, 4), vec!["accessors[0]", "past the end"]),
        // A primitive without POSITION.
        (
            document(&uri, 36, 3, 4)
                .replace(r#"{ "POSITION": 0 }, "mode""#, r#"{ "NORMAL": 0 }, "mode""#)
                .replace(r#""nodes": [0] }"#, r#""nodes": [1] }"#),
            vec!["meshes[1].primitives[0]", "POSITION", "missing"],
        ),
        // A buffer shorter than its byteLength.
        (
            document(&uri, 36, 3, 4).replace(r#""byteLength": 36, "uri""#, r#""byteLength": 40, "uri""#),
            vec!["buffers[0].byteLength"],
        ),
        // Bad base64.
        (document("data:application/octet-stream;base64,@@@@", 36, 3, 4), vec!["buffers[0].uri", "base64"]),
        // An out-of-range reference (caught by glTF validation).
        (
            document(&uri, 36, 3, 4).replace(r#""nodes": [0] }"#, r#""nodes": [7] }"#),
            vec!["scenes[0].nodes[0]", "index out of bounds"],
        ),
        // A cycle in the hierarchy.
        (
            document(&uri, 36, 3, 4).replace(
                r#"[{ "mesh": 0 }, { "mesh": 1 }]"#,
                r#"[{ "mesh": 0, "children": [1] }, { "children": [0] }]"#,
            ),
            vec!["nodes[0]", "reached twice"],
        ),
        // A glTF 1.0-style or truncated JSON document.
        (document(&uri, 36, 3, 4)[..60].to_string(), vec!["truncated glTF JSON"]),
        // An unsupported required extension.
        (
            document(&uri, 36, 3, 4).replace(
                r#""scene": 0,"#,
                r#""scene": 0, "extensionsRequired": ["KHR_draco_mesh_compression"],"#,
            ),
            vec!["extensionsRequired[0]", "unsupported extension"],
        ),
        // An unsupported URI scheme.
        (document("https://example.com/buffer.bin", 36, 3, 4), vec!["buffers[0].uri", "unsupported scheme"]),
    ];
    for (doc, what) in cases {
        std::fs::write(&path, doc).unwrap();
        expect_error(&path, &what);
    }
}

#[test]
fn mutated_files_never_panic() {
    let Some(dir) = assets() else { return };
    let iterations: usize = 300;
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let (mut ok, mut failed) = (0, 0);
    for name in ["hierarchy-no-camera.glb", "suzanne-lights.glb"] {
        let original = std::fs::read(dir.join(name)).unwrap();
        let json_end = 20 + u32::from_le_bytes(original[12..16].try_into().unwrap()) as usize;
        let path = tmp(&format!("mutated-{name}"));
        for i in 0..iterations {
            let mut bytes = original.clone();
            // Mostly the JSON chunk (where one changed digit moves an offset or a count), sometimes anywhere.
            let region = if i % 4 == 3 { bytes.len() } else { json_end };
            for _ in 0..1 + next() % 4 {
                let at = (next() as usize) % region;
                bytes[at] = match next() % 3 {
                    0 => bytes[at] ^ (1 << (next() % 8)),
                    1 => b"0123456789"[(next() % 10) as usize],
                    _ => next() as u8,
                };
            }
            std::fs::write(&path, &bytes).unwrap();
            match load(&path, &ImportOptions::default()) {
                Ok(s) => {
                    ok += 1;
                    assert!(s.mesh.indices.iter().all(|&k| (k as usize) < s.mesh.vertices.len()));
                }
                Err(e) => {
                    failed += 1;
                    assert!(e.to_string().contains(&path.display().to_string()), "{e}");
                }
            }
        }
    }
    println!("mutated files: {ok} loaded, {failed} rejected with an error, none panicked");
}

/// A small document touching every feature the loader reads, for mutation.
fn rich_document() -> String {
    let mut bin = f32_bytes(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0]);
    bin.extend(f32_bytes(&[0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0]));
    bin.extend([0u8, 0, 1, 0, 2, 0, 3, 0]); // u16 indices 0 1 2 3
    bin.extend([3u8, 0, 0, 0]); // sparse index 3 (u16) + padding
    bin.extend(f32_bytes(&[2.0, 2.0, 0.0]));
    let uri = format!("data:application/octet-stream;base64,{}", base64(&bin));
    format!(
        r#"{{"asset":{{"version":"2.0"}},"scene":0,"scenes":[{{"nodes":[0,3,4,5]}}],
"extensionsUsed":["KHR_lights_punctual","KHR_materials_specular"],
"extensions":{{"KHR_lights_punctual":{{"lights":[{{"type":"point","intensity":10,"color":[1,0.5,0.2]}},
{{"type":"spot","intensity":5,"spot":{{"innerConeAngle":0.2,"outerConeAngle":0.5}}}},{{"type":"directional","intensity":2}}]}}}},
"nodes":[{{"mesh":0,"children":[1,2],"scale":[2,1,1]}},{{"mesh":1,"translation":[0,0,1],"rotation":[0,0,0.7071,0.7071]}},
{{"camera":0,"matrix":[1,0,0,0,0,1,0,0,0,0,1,0,0,0,5,1]}},{{"extensions":{{"KHR_lights_punctual":{{"light":0}}}},"translation":[1,2,3]}},
{{"extensions":{{"KHR_lights_punctual":{{"light":1}}}},"rotation":[0.5,0.5,0.5,0.5]}},{{"extensions":{{"KHR_lights_punctual":{{"light":2}}}},"camera":1}}],
"cameras":[{{"type":"perspective","perspective":{{"yfov":0.7,"znear":0.1,"zfar":100,"aspectRatio":1.5}}}},
{{"type":"orthographic","orthographic":{{"xmag":1,"ymag":1,"znear":0.1,"zfar":10}}}}],
"materials":[{{"name":"a","pbrMetallicRoughness":{{"baseColorFactor":[0.5,0.5,0.5,1],"metallicFactor":0.3,"roughnessFactor":0.4}},
"extensions":{{"KHR_materials_specular":{{"specularFactor":0.8,"specularColorFactor":[1,1,0.5]}}}}}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0,"NORMAL":1}},"indices":2,"material":0,"mode":5}}]}},
{{"primitives":[{{"attributes":{{"POSITION":3}},"mode":6}},{{"attributes":{{"POSITION":0}},"indices":4,"mode":4}}]}}],
"accessors":[{{"bufferView":0,"componentType":5126,"count":4,"type":"VEC3"}},
{{"bufferView":0,"byteOffset":48,"componentType":5126,"count":4,"type":"VEC3"}},
{{"bufferView":1,"componentType":5123,"count":4,"type":"SCALAR"}},
{{"bufferView":0,"componentType":5126,"count":4,"type":"VEC3","sparse":{{"count":1,"indices":{{"bufferView":1,"byteOffset":8,"componentType":5123}},"values":{{"bufferView":0,"byteOffset":108}}}}}},
{{"bufferView":1,"componentType":5123,"count":3,"type":"SCALAR"}}],
"bufferViews":[{{"buffer":0,"byteLength":120}},{{"buffer":0,"byteOffset":96,"byteLength":12}}],
"buffers":[{{"byteLength":{},"uri":"{uri}"}}]}}"#,
        bin.len()
    )
}

#[test]
fn mutated_small_documents_never_panic() {
    let original = rich_document().into_bytes();
    let path = tmp("mutated-rich.gltf");
    std::fs::write(&path, &original).unwrap();
    let s = load_default(&path);
    describe("rich document", &s);
    assert_eq!(s.cameras.len(), 2);
    assert_eq!(s.lights.len(), 3);
    let iterations: usize = 300;
    let mut state = 0x1234_5678_9abc_def1u64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let (mut ok, mut failed) = (0, 0);
    for _ in 0..iterations {
        let mut bytes = original.clone();
        for _ in 0..1 + next() % 3 {
            let at = (next() as usize) % bytes.len();
            bytes[at] = match next() % 4 {
                0 => bytes[at] ^ (1 << (next() % 8)),
                1 | 2 => b"0123456789"[(next() % 10) as usize],
                _ => b"-.e9[]{},\""[(next() % 10) as usize],
            };
        }
        std::fs::write(&path, &bytes).unwrap();
        match load(&path, &ImportOptions::default()) {
            Ok(_) => ok += 1,
            Err(e) => {
                failed += 1;
                assert!(e.to_string().contains(&path.display().to_string()), "{e}");
            }
        }
    }
    println!("mutated documents: {ok} loaded, {failed} rejected with an error, none panicked");
}
