//! The render path on lavapipe with validation (and synchronisation validation) on: a tessellated
//! sphere against the analytic sphere, flat and Gouraud shading, the image-input lighting path against
//! the reference on its own G-buffer, the `--dump-gbuffer` round trip, the shared glTF assets and bad
//! glTF input.

mod common;

use std::path::PathBuf;
use std::process::Command;

use common::*;
use glam::{DMat4, DVec3, DVec4};
use vkphong::mesh::{self, Mesh};
use vkphong::model::{Attenuation, Material};
use vkphong::render::{RenderOptions, RenderScene, Renderer, ShadingMode, View};
use vkphong::{Scene, SpecularModel};

fn renderer(test: &str) -> Option<Renderer> {
    device(test).map(|d| Renderer::new(&d).expect("renderer"))
}

fn look(eye: DVec3, target: DVec3, fov_deg: f64) -> View {
    View {
        view_to_world: DMat4::look_at_rh(eye, target, DVec3::Y).inverse(),
        yfov: Some(fov_deg.to_radians()),
        ymag: 1.0,
        znear: 0.1,
        zfar: 100.0,
    }
}

fn scene_of(materials: Vec<Material>, lights: Vec<vkphong::Light>) -> Scene {
    Scene {
        eye: DVec3::ZERO,
        ambient: DVec3::splat(0.05),
        specular: SpecularModel::Phong,
        materials,
        lights,
        view_to_world: None,
    }
}

fn sphere_mesh(segments: u32, rings: u32) -> Mesh {
    mesh::uv_sphere([0.0, 0.0, 0.0], 1.0, segments, rings, 0)
}

#[test]
fn tessellated_sphere_matches_the_analytic_sphere() {
    let Some(mut r) = renderer("analytic_sphere") else { return };
    let m = Material {
        name: None,
        ka: DVec3::splat(0.2),
        kd: DVec3::new(0.7, 0.5, 0.3),
        ks: DVec3::splat(0.3),
        shininess: 16.0,
    };
    let light = directional(DVec3::new(-0.4, -0.6, -1.0), DVec3::ONE, DVec3::ONE);
    let rs = RenderScene {
        mesh: sphere_mesh(512, 256),
        scene: scene_of(vec![m], vec![light]),
        view: look(DVec3::new(0.3, 0.4, 4.0), DVec3::ZERO, 40.0),
        cull_back_faces: Vec::new(),
    };
    let opts = RenderOptions { width: 160, height: 160, samples: 1, ..Default::default() };
    let out = r.render(&rs, &opts).expect("render");
    assert_no_validation_messages(r.device());
    // Cast each pixel centre's ray at the analytic unit sphere and shade that point with the reference.
    let inv = out.view_proj.inverse();
    let eye = rs.view.eye();
    let (mut compared, mut worst) = (0, 0.0f64);
    for y in 0..opts.height {
        for x in 0..opts.width {
            let ndc = [
                (x as f64 + 0.5) / opts.width as f64 * 2.0 - 1.0,
                (y as f64 + 0.5) / opts.height as f64 * 2.0 - 1.0,
            ];
            let far = inv * DVec4::new(ndc[0], ndc[1], 1.0, 1.0);
            let dir = (far.truncate() / far.w - eye).normalize();
            let b = eye.dot(dir);
            let disc = b * b - (eye.length_squared() - 1.0);
            if disc <= 0.0 {
                continue;
            }
            let p = eye + dir * (-b - disc.sqrt());
            let n = p; // unit sphere at the origin
            if n.dot(-dir) < 0.3 {
                continue; // too close to the silhouette, where the polygon and the sphere part ways
            }
            let want = vkphong::reference::shade_point(&out.scene.resolved(), p, n, &out.scene.materials[0]);
            let got = out.pixels[(y * opts.width + x) as usize];
            assert_eq!(got[3], 1.0, "pixel ({x}, {y}) should be covered");
            for c in 0..3 {
                worst = worst.max((got[c] as f64 - want[c]).abs());
            }
            compared += 1;
        }
    }
    println!("analytic sphere: {compared} interior pixels, max abs error {worst:.2e} (tolerance 1e-3)");
    assert!(compared > 5_000, "only {compared} pixels compared");
    assert!(worst < 1e-3, "max error {worst}");
}

#[test]
fn flat_shading_gives_each_cube_face_one_colour() {
    let Some(mut r) = renderer("flat_cube") else { return };
    // Shared corners: the generated normals point along the diagonals, so Phong shading varies over a
    // face while flat shading must not.
    let mut cube = mesh::cube([0.0, 0.0, 0.0], 1.0, 0);
    let n =
        mesh::vertex_normals(&cube.vertices.iter().map(|v| v.position).collect::<Vec<_>>(), &cube.indices);
    for (v, n) in cube.vertices.iter_mut().zip(n) {
        v.normal = n;
    }
    let m = Material { name: None, ka: DVec3::ZERO, kd: DVec3::splat(0.8), ks: DVec3::ZERO, shininess: 1.0 };
    let rs = RenderScene {
        mesh: cube,
        scene: scene_of(vec![m], vec![directional(DVec3::new(-0.3, -0.9, -0.5), DVec3::ONE, DVec3::ZERO)]),
        view: look(DVec3::new(3.0, 2.5, 4.0), DVec3::ZERO, 45.0),
        cull_back_faces: Vec::new(),
    };
    let mut spreads = Vec::new();
    for mode in [ShadingMode::Flat, ShadingMode::Phong] {
        let opts = RenderOptions {
            width: 128,
            height: 128,
            samples: 1,
            shading: mode,
            keep_gbuffer: true,
            ..Default::default()
        };
        let out = r.render(&rs, &opts).expect("render");
        let g = out.gbuffer.expect("gbuffer");
        // Group covered pixels by which axis-aligned face they lie on (from the position).
        let mut faces: std::collections::HashMap<(usize, bool), (f32, f32)> = Default::default();
        for (i, p) in g.position.iter().enumerate() {
            if out.pixels[i][3] == 0.0 {
                continue;
            }
            let Some(axis) = (0..3)
                .find(|&k| (p[k].abs() - 1.0).abs() < 1e-4 && (0..3).all(|j| j == k || p[j].abs() < 0.98))
            else {
                continue; // edges
            };
            let e = faces.entry((axis, p[axis] > 0.0)).or_insert((f32::MAX, f32::MIN));
            e.0 = e.0.min(out.pixels[i][0]);
            e.1 = e.1.max(out.pixels[i][0]);
        }
        assert_eq!(faces.len(), 3, "three faces are visible");
        let spread = faces.values().map(|(lo, hi)| hi - lo).fold(0.0f32, f32::max);
        println!("{mode:?}: largest colour spread within one face {spread:.2e}");
        spreads.push(spread);
    }
    assert!(spreads[0] < 1e-5, "flat faces are not uniform: spread {}", spreads[0]);
    assert!(spreads[1] > 1e-2, "Phong shading of diagonal normals should vary, spread {}", spreads[1]);
    assert_no_validation_messages(r.device());
}

#[test]
fn gouraud_misses_the_highlight_phong_catches() {
    // A coarse sphere with a point light: Phong evaluates the highlight at every pixel; Gouraud only at
    // the vertices and interpolates, so a highlight between vertices is dimmed and smeared (the lecture's
    // comparison). The diffuse-only regions agree closely.
    let Some(mut r) = renderer("gouraud_vs_phong") else { return };
    let m = Material { name: None, ka: DVec3::ZERO, kd: DVec3::splat(0.5), ks: DVec3::ONE, shininess: 64.0 };
    let light = point(DVec3::new(0.7, 1.2, 3.0), DVec3::splat(0.8), DVec3::ONE, Attenuation::NONE);
    let rs = RenderScene {
        mesh: sphere_mesh(16, 8),
        scene: scene_of(vec![m.clone()], vec![light]),
        view: look(DVec3::new(0.0, 0.0, 4.0), DVec3::ZERO, 40.0),
        cull_back_faces: Vec::new(),
    };
    let mut images = Vec::new();
    for mode in [ShadingMode::Phong, ShadingMode::Gouraud] {
        let opts = RenderOptions { width: 128, height: 128, samples: 1, shading: mode, ..Default::default() };
        images.push(r.render(&rs, &opts).expect("render").pixels);
    }
    let peak = |px: &[[f32; 4]]| px.iter().map(|p| p[1]).fold(0.0f32, f32::max);
    let (pp, pg) = (peak(&images[0]), peak(&images[1]));
    let max_diff = images[0].iter().zip(&images[1]).map(|(a, b)| (a[1] - b[1]).abs()).fold(0.0f32, f32::max);
    println!("peak green: Phong {pp:.3}, Gouraud {pg:.3}; max per-pixel difference {max_diff:.3}");
    assert!(pp - pg > 0.1, "Gouraud should lose the highlight peak (Phong {pp}, Gouraud {pg})");
    assert!(max_diff > 0.1);
    // Where both are covered and the specular term is negligible, the two agree within the diffuse
    // interpolation error of a coarse mesh.
    let mut dim_diffs = Vec::new();
    for (a, b) in images[0].iter().zip(&images[1]) {
        if a[3] == 1.0 && b[3] == 1.0 && a[1] < 0.2 {
            dim_diffs.push((a[1] - b[1]).abs());
        }
    }
    dim_diffs.sort_by(f32::total_cmp);
    let median = dim_diffs[dim_diffs.len() / 2];
    println!("median difference away from the highlight: {median:.4}");
    assert!(median < 0.03);
    assert_no_validation_messages(r.device());
}

#[test]
fn image_input_lighting_matches_the_reference_on_its_own_gbuffer() {
    let Some(mut r) = renderer("image_path") else { return };
    let rs = vkphong::render::default_scene();
    let opts =
        RenderOptions { width: 320, height: 180, samples: 1, keep_gbuffer: true, ..Default::default() };
    let out = r.render(&rs, &opts).expect("render");
    let g = out.gbuffer.expect("gbuffer");
    let reference = vkphong::reference::shade(&g, &out.scene).expect("reference");
    check_image("image_path", g.width, g.height, &out.pixels, &reference, 1.0 / 65536.0);
    assert_no_validation_messages(r.device());
}

/// 160x90, one sample, the G-buffer kept: the size the baked-data comparisons render at.
fn small(shading: vkphong::render::ShadingMode) -> RenderOptions {
    RenderOptions { width: 160, height: 90, samples: 1, keep_gbuffer: true, shading, ..Default::default() }
}

#[test]
fn baked_lights_render_what_uniform_lights_render() {
    let Some(mut r) = renderer("render_baked") else { return };
    let rs = vkphong::render::default_scene();
    for shading in [vkphong::render::ShadingMode::Phong, vkphong::render::ShadingMode::Gouraud] {
        let opts = small(shading);
        let plain = r.render(&rs, &opts).expect("render");
        let baked = r
            .render(&rs, &RenderOptions { light_data: vkphong::shade::LightData::Baked, ..opts })
            .expect("render baked");
        let d = max_abs_difference(&plain.pixels, &baked.pixels, 4);
        assert!(d < 1e-6, "{shading:?}: baked and uniform lights differ by {d}");
        if shading == vkphong::render::ShadingMode::Phong {
            let g = baked.gbuffer.expect("gbuffer");
            let reference = vkphong::reference::shade(&g, &baked.scene).expect("reference");
            check_image("render_baked", g.width, g.height, &baked.pixels, &reference, 1.0 / 65536.0);
        }
    }
    assert_no_validation_messages(r.device());
}

#[test]
fn baked_materials_render_what_the_material_table_renders() {
    use vkphong::shade::MaterialData;
    let Some(mut r) = renderer("render_baked_materials") else { return };
    let rs = vkphong::render::default_scene();
    for shading in [vkphong::render::ShadingMode::Phong, vkphong::render::ShadingMode::Gouraud] {
        let opts = small(shading);
        let plain = r.render(&rs, &opts).expect("render");
        assert_eq!(plain.baked_materials, None);
        let baked = r
            .render(&rs, &RenderOptions { material_data: MaterialData::Baked, ..opts })
            .expect("render baked");
        // Squared where the default scene's shininess values make that cheaper than exp2/log2.
        let squaring = vkphong::shade::integer_exponents(
            &baked.scene.materials,
            vkphong::shade::shaded_lights(&baked.scene),
        )
        .is_some();
        assert_eq!(baked.baked_materials, Some(squaring));
        // Two evaluations of the power, each within a few ulp: within the f32 bar of each other
        // (Gouraud has no f64 reference of its own, so this is its check).
        let d = max_rel_difference(&baked.pixels, &plain.pixels, 4);
        println!("{shading:?}: baked materials and the table differ by {d:e} relative to max(|table|, 1)");
        assert!(d <= 2f32.powi(-16), "{shading:?}: baked materials and the table differ by {d}");
        if shading == vkphong::render::ShadingMode::Phong {
            let g = baked.gbuffer.expect("gbuffer");
            let reference = vkphong::reference::shade(&g, &baked.scene).expect("reference");
            check_image(
                "render_baked_materials",
                g.width,
                g.height,
                &baked.pixels,
                &reference,
                1.0 / 65536.0,
            );
        }
    }
    assert_no_validation_messages(r.device());
}

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_vkphong"));
    c.env("VKPHONG_VALIDATION", "1");
    c
}

fn tmp(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("render").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("tmp");
    d
}

#[test]
fn dump_gbuffer_round_trips_through_validate() {
    if device("dump_gbuffer").is_none() {
        return;
    }
    let d = tmp("dump");
    let (png, g) = (d.join("out.png"), d.join("g.exr"));
    let o = bin()
        .args(["render", "--width", "200", "--height", "120", "--samples", "1", "-o"])
        .arg(&png)
        .arg("--dump-gbuffer")
        .arg(&g)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let scene = d.join("g.scene.json");
    assert!(png.exists() && g.exists() && scene.exists());
    let o = bin().args(["validate", "--gbuffer"]).arg(&g).arg("--scene").arg(&scene).output().expect("run");
    let out = String::from_utf8_lossy(&o.stdout);
    println!("{out}");
    assert!(o.status.success() && out.contains("PASS"), "{out}{}", String::from_utf8_lossy(&o.stderr));
    // And `shade` on the dump reproduces the render.
    let shaded = d.join("shaded.png");
    let o = bin()
        .args(["shade", "--gbuffer"])
        .arg(&g)
        .arg("--scene")
        .arg(&scene)
        .arg("-o")
        .arg(&shaded)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (_, _, a) = vkphong::io::png::read(&png).expect("render png");
    let (_, _, b) = vkphong::io::png::read(&shaded).expect("shade png");
    let max = a.iter().zip(&b).map(|(x, y)| (*x as i32 - *y as i32).abs()).max().unwrap_or(0);
    assert!(max <= 1, "render and shade of its G-buffer differ by {max} levels");
}

#[test]
fn shared_gltf_assets_render() {
    let dir = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/assets/blender"));
    if !dir.is_dir() {
        println!("SKIPPED: ../shared/assets is absent, so the real-world glTF files were not rendered");
        return;
    }
    if device("shared_assets").is_none() {
        return;
    }
    let d = tmp("assets");
    let mut files: Vec<_> = std::fs::read_dir(&dir).expect("assets").flatten().map(|e| e.path()).collect();
    files.sort();
    let mut rendered = 0;
    for f in files.iter().filter(|p| p.extension().is_some_and(|e| e == "glb" || e == "gltf")) {
        let out = d.join(format!("{}.png", f.file_stem().and_then(|s| s.to_str()).unwrap_or("x")));
        for shading in ["phong", "flat", "gouraud"] {
            let o = bin()
                .args(["render", "--width", "160", "--height", "90", "--samples", "1", "--shading", shading])
                .arg(f)
                .arg("-o")
                .arg(&out)
                .output()
                .expect("run");
            assert!(o.status.success(), "{}: {}", f.display(), String::from_utf8_lossy(&o.stderr));
            let (_, _, px) = vkphong::io::png::read(&out).expect("png");
            let covered = px.chunks(4).filter(|p| p[3] == 255).count();
            let lit = px.chunks(4).filter(|p| p[3] == 255 && (p[0] > 8 || p[1] > 8 || p[2] > 8)).count();
            println!("{} ({shading}): {covered} covered pixels, {lit} lit", f.display());
            assert!(covered > 200 && lit > 100, "{}: the image is empty or black", f.display());
        }
        rendered += 1;
    }
    assert_eq!(rendered, 4);
}

#[test]
fn bad_gltf_is_reported() {
    let d = tmp("bad");
    let junk = d.join("junk.glb");
    std::fs::write(&junk, b"glTF\x02\x00\x00\x00garbage").expect("junk");
    let lines = d.join("lines.gltf");
    std::fs::write(
        &lines,
        r#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":24,"uri":"data:application/octet-stream;base64,AAAAAAAAAAAAAAAAAACAPwAAAAAAAAAA"}],
"bufferViews":[{"buffer":0,"byteLength":24}],"accessors":[{"bufferView":0,"componentType":5126,"count":2,"type":"VEC3","min":[0,0,0],"max":[1,0,0]}],
"meshes":[{"primitives":[{"attributes":{"POSITION":0},"mode":1}]}],"nodes":[{"mesh":0}],"scenes":[{"nodes":[0]}],"scene":0}"#,
    )
    .expect("lines");
    for (f, needle) in [(&junk, "junk.glb"), (&lines, "not supported"), (&d.join("absent.glb"), "absent.glb")]
    {
        let out = d.join("out.png");
        let o = bin().arg("render").arg(f).arg("-o").arg(&out).output().expect("run");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{}: expected failure", f.display());
        assert!(err.contains(needle), "{}: {err}", f.display());
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.exists());
    }
}

#[test]
fn a_bad_camera_fails_only_where_it_is_chosen() {
    let d = tmp("cameras");
    // One triangle in z = 0, seen by two cameras on +Z: camera 0 has a zero field of view (it images
    // nothing), camera 1 is good. The file loads; only choosing camera 0 is an error.
    let f = d.join("two-cameras.gltf");
    std::fs::write(
        &f,
        r#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":36,"uri":"data:application/octet-stream;base64,AACAvwAAgL8AAAAAAACAPwAAgL8AAAAAAAAAAAAAgD8AAAAA"}],
"bufferViews":[{"buffer":0,"byteLength":36}],"accessors":[{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[-1,-1,0],"max":[1,1,0]}],
"meshes":[{"primitives":[{"attributes":{"POSITION":0}}]}],
"cameras":[{"type":"perspective","perspective":{"yfov":0.0,"znear":0.1}},{"type":"perspective","perspective":{"yfov":0.9,"znear":0.1}}],
"nodes":[{"mesh":0},{"camera":0,"translation":[0,0,3]},{"camera":1,"translation":[0,0,3]}],"scenes":[{"nodes":[0,1,2]}],"scene":0}"#,
    )
    .expect("gltf");
    let out = d.join("out.png");
    let render = |extra: &[&str]| {
        bin()
            .arg("render")
            .arg(&f)
            .args(["--width", "32", "--height", "32", "--samples", "1"])
            .args(extra)
            .arg("-o")
            .arg(&out)
            .output()
            .expect("run")
    };
    for (extra, chosen) in [(&[][..], ", the default"), (&["--camera", "0"][..], "")] {
        let o = render(extra);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{extra:?}: {err}");
        assert!(err.contains("two-cameras.gltf: cameras[0].perspective.yfov: must be in (0, pi)"), "{err}");
        assert!(err.contains(&format!("(--camera 0, node 1{chosen}; --camera 1 can be used)")), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        assert!(!out.exists());
    }
    let o = render(&["--camera", "2"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("the scene has 2 camera(s)"), "{err}");
    // The file has no lights: --exposure would scale nothing, so it is refused.
    let o = render(&["--camera", "1", "--exposure", "2"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--exposure: the file's scene has no lights"), "{err}");
    assert!(!out.exists());
    if device("bad_camera").is_none() {
        return;
    }
    let o = render(&["--camera", "1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (_, _, px) = vkphong::io::png::read(&out).expect("png");
    let covered = px.chunks(4).filter(|p| p[3] == 255).count();
    assert!(covered > 50, "camera 1 sees the triangle: {covered} covered pixels");
}

#[test]
fn outputs_never_overwrite_the_buffers_a_gltf_refers_to() {
    // A glTF whose (odd, but valid) external buffer is called mesh.png: `-o mesh.png` would replace
    // the mesh data with the image. Its buffers and images are inputs, so both outputs are refused.
    let d = tmp("external");
    let positions: Vec<u8> =
        [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0].iter().flat_map(|v| v.to_le_bytes()).collect();
    for (uri, args) in [
        ("mesh.png", vec!["-o", "mesh.png"]),
        ("mesh.exr", vec!["-o", "out.png", "--dump-gbuffer", "mesh.exr"]),
    ] {
        std::fs::write(d.join(uri), &positions).expect("buffer");
        let doc = format!(
            r#"{{"asset": {{"version": "2.0"}}, "scene": 0, "scenes": [{{"nodes": [0]}}],
                "nodes": [{{"mesh": 0}}], "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}}}]}}],
                "accessors": [{{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                                "min": [0, 0, 0], "max": [1, 1, 0]}}],
                "bufferViews": [{{"buffer": 0, "byteLength": 36}}],
                "buffers": [{{"byteLength": 36, "uri": "{uri}"}}]}}"#
        );
        std::fs::write(d.join("scene.gltf"), doc).expect("gltf");
        let o = bin().current_dir(&d).arg("render").arg("scene.gltf").args(&args).output().expect("run");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(uri) && err.contains("refers to"), "{uri}: {err}");
        assert_eq!(std::fs::read(d.join(uri)).expect("buffer"), positions, "{uri} was overwritten");
    }
}

/// A unit square in z = 0 facing +Z (counter-clockwise seen from +Z), material 0.
fn square_facing_z() -> Mesh {
    let corner = |x: f32, y: f32| vkphong::mesh::Vertex {
        position: [x, y, 0.0],
        normal: [0.0, 0.0, 1.0],
        material: 0,
    };
    Mesh {
        vertices: vec![corner(-1.0, -1.0), corner(1.0, -1.0), corner(1.0, 1.0), corner(-1.0, 1.0)],
        indices: vec![0, 1, 2, 0, 2, 3],
    }
}

#[test]
fn single_sided_back_faces_are_culled_and_double_sided_ones_lit_from_behind() {
    // The square seen from behind (the eye at -Z), lit by a headlight-like directional light from the
    // eye's side: double-sided, its back face is drawn and lit with the reversed normal, exactly as the
    // front is from the front; single-sided (glTF's doubleSided: false), nothing is drawn. In every
    // shading mode.
    let Some(mut r) = renderer("double_sided") else { return };
    let m = Material { name: None, ka: DVec3::ZERO, kd: DVec3::splat(0.8), ks: DVec3::ZERO, shininess: 1.0 };
    for mode in [ShadingMode::Phong, ShadingMode::Flat, ShadingMode::Gouraud] {
        let opts = RenderOptions { width: 32, height: 32, samples: 1, shading: mode, ..Default::default() };
        let mut lit = Vec::new();
        for (eye_z, cull) in [(3.0, false), (-3.0, false), (-3.0, true), (3.0, true)] {
            let light = directional(DVec3::new(0.0, 0.0, -eye_z), DVec3::ONE, DVec3::ZERO);
            let rs = RenderScene {
                mesh: square_facing_z(),
                scene: scene_of(vec![m.clone()], vec![light]),
                view: look(DVec3::new(0.0, 0.0, eye_z), DVec3::ZERO, 60.0),
                cull_back_faces: vec![cull],
            };
            let out = r.render(&rs, &opts).expect("render");
            let covered = out.pixels.iter().filter(|p| p[3] > 0.0).count();
            let brightest = out.pixels.iter().map(|p| p[0]).fold(0.0f32, f32::max);
            println!(
                "{mode:?}: eye z {eye_z}, cull back faces {cull}: {covered} covered, brightest {brightest}"
            );
            lit.push((covered, brightest));
        }
        let (front, back, culled, front_culled) = (lit[0], lit[1], lit[2], lit[3]);
        assert!(front.0 > 200 && (front.1 - 0.8).abs() < 1e-3, "{mode:?}: front {front:?}");
        assert_eq!(back, front, "{mode:?}: a double-sided back face is lit as the front is");
        assert_eq!(culled.0, 0, "{mode:?}: a single-sided back face must not be drawn");
        assert_eq!(front_culled, front, "{mode:?}: culling back faces leaves the front");
    }
    // A vertex whose material is past the table is refused (its index must not reach the flag bit).
    let mut bad = square_facing_z();
    bad.vertices[2].material = 0x8000_0000;
    let rs = RenderScene {
        mesh: bad,
        scene: scene_of(vec![m], vec![directional(DVec3::NEG_Z, DVec3::ONE, DVec3::ZERO)]),
        view: look(DVec3::new(0.0, 0.0, 3.0), DVec3::ZERO, 60.0),
        cull_back_faces: Vec::new(),
    };
    let e = r.render(&rs, &RenderOptions { width: 8, height: 8, samples: 1, ..Default::default() });
    let Err(e) = e else { panic!("a material past the table was rendered") };
    let e = e.to_string();
    assert!(
        e.contains("mesh.vertices[2].material: material 2147483648 is past the scene's 1 materials"),
        "{e}"
    );
    assert_no_validation_messages(r.device());
}

#[test]
fn an_orthographic_camera_shades_the_same_wherever_it_sits_on_its_axis() {
    // With an orthographic projection the view direction is the same at every pixel, so moving the
    // camera along its axis changes nothing, the highlight included.
    let Some(mut r) = renderer("ortho_eye") else { return };
    let m = Material { name: None, ka: DVec3::ZERO, kd: DVec3::splat(0.3), ks: DVec3::ONE, shininess: 40.0 };
    let light = point(DVec3::new(0.5, 0.3, 2.0), DVec3::splat(0.5), DVec3::ONE, Attenuation::NONE);
    let opts = RenderOptions { width: 48, height: 48, samples: 1, ..Default::default() };
    let mut images = Vec::new();
    for z in [3.0, 60.0] {
        let mut view = look(DVec3::new(0.0, 0.0, z), DVec3::ZERO, 60.0);
        view.yfov = None;
        view.ymag = 1.2;
        let rs = RenderScene {
            mesh: square_facing_z(),
            scene: scene_of(vec![m.clone()], vec![light.clone()]),
            view,
            cull_back_faces: Vec::new(),
        };
        images.push(r.render(&rs, &opts).expect("render").pixels);
    }
    let worst = images[0]
        .iter()
        .zip(&images[1])
        .map(|(a, b)| (0..3).map(|c| (a[c] - b[c]).abs()).fold(0.0f32, f32::max))
        .fold(0.0f32, f32::max);
    let brightest = images[0].iter().map(|p| p[0]).fold(0.0f32, f32::max);
    println!("orthographic at z 3 and 60: max difference {worst:.2e}, brightest {brightest}");
    assert!(brightest > 0.5, "the highlight is in view");
    assert!(worst < 1e-4, "the camera's distance changed the shading by {worst}");
    assert_no_validation_messages(r.device());
}

/// A one-triangle glTF (corners `corners`, z = 0, seen from +Z) with one perspective camera, whose
/// `aspectRatio` is `aspect` if given.
fn one_triangle_gltf(path: &std::path::Path, corners: [[f32; 3]; 3], aspect: Option<f64>) {
    one_triangle_gltf_near(path, corners, aspect, 0.1, 3.0)
}

/// [`one_triangle_gltf`] with the camera's `znear` and its distance from the triangle.
fn one_triangle_gltf_near(
    path: &std::path::Path,
    corners: [[f32; 3]; 3],
    aspect: Option<f64>,
    znear: f64,
    distance: f64,
) {
    let bytes: Vec<u8> = corners.iter().flatten().flat_map(|c| c.to_le_bytes()).collect();
    let b64 = {
        const T: &[u8] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut s = String::new();
        for c in bytes.chunks(3) {
            let n =
                (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
            for k in 0..4 {
                s.push(if k <= c.len() { T[(n >> (18 - 6 * k) & 63) as usize] as char } else { '=' });
            }
        }
        s
    };
    let aspect = aspect.map_or(String::new(), |a| format!(r#","aspectRatio":{a}"#));
    std::fs::write(
        path,
        format!(
            r#"{{"asset":{{"version":"2.0"}},"buffers":[{{"byteLength":36,"uri":"data:application/octet-stream;base64,{b64}"}}],
"bufferViews":[{{"buffer":0,"byteLength":36}}],"accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3"}}],
"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}}}}]}}],
"cameras":[{{"type":"perspective","perspective":{{"yfov":0.9,"znear":{znear:e}{aspect}}}}}],
"nodes":[{{"mesh":0}},{{"camera":0,"translation":[0,0,{distance}]}}],"scenes":[{{"nodes":[0,1]}}],"scene":0}}"#
        ),
    )
    .expect("gltf");
}

#[test]
fn the_output_size_follows_the_cameras_aspect_ratio_and_degenerate_scenes_are_refused() {
    let d = tmp("aspect");
    let f = d.join("wide.gltf");
    one_triangle_gltf(&f, [[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]], Some(2.0));
    // A triangle whose corners f32 cannot tell apart at 1e15 from the origin: nothing to draw.
    let flat = d.join("collapsed.gltf");
    one_triangle_gltf(&flat, [[1e15, 0.0, 0.0], [1e15 + 1.0, 0.0, 0.0], [1e15, 1.0, 0.0]], None);
    let out = d.join("out.png");
    let o = bin().arg("render").arg(&flat).arg("-o").arg(&out).output().expect("run");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("collapsed.gltf: the scene has no triangles to render"),
        "{err}"
    );
    assert!(!out.exists());
    if device("aspect").is_none() {
        return;
    }
    let png_size = |p: &std::path::Path| {
        let b = std::fs::read(p).expect("png");
        (u32::from_be_bytes(b[16..20].try_into().unwrap()), u32::from_be_bytes(b[20..24].try_into().unwrap()))
    };
    for (args, want, note) in [
        (&["--width", "64"][..], (64, 32), false),
        (&["--height", "20"][..], (40, 20), false),
        (&["--width", "48", "--height", "48"][..], (48, 48), true),
    ] {
        let o = bin()
            .arg("render")
            .arg(&f)
            .args(["--samples", "1"])
            .args(args)
            .arg("-o")
            .arg(&out)
            .output()
            .expect("run");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{args:?}: {err}");
        assert_eq!(png_size(&out), want, "{args:?}");
        assert_eq!(err.contains("note: the camera's aspect ratio is 2.0000"), note, "{args:?}: {err}");
    }
}

#[test]
fn a_camera_with_a_tiny_near_plane_still_draws() {
    // znear 1e-12 three units from the triangle: reversed depth of about 3e-13, which lavapipe drops
    // (the first version of reversed depth drew nothing); the near plane is raised to 2^-32 of the farthest depth.
    // Also a thin triangle 1000 away from znear 1e-4 (a far plane fitted tight to the box gave its
    // depth 2^-42.7: a reviewer's case), and with a given far plane.
    let d = tmp("tiny_near");
    if device("tiny_near").is_none() {
        return;
    }
    for (znear, distance, yfov) in [(1e-12, 3.0, 0.9), (1e-4, 1000.0, 0.003)] {
        let f = d.join("near.gltf");
        one_triangle_gltf_near(
            &f,
            [[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]],
            None,
            znear,
            distance,
        );
        let text =
            std::fs::read_to_string(&f).expect("gltf").replace("\"yfov\":0.9", &format!("\"yfov\":{yfov}"));
        std::fs::write(&f, text).expect("gltf");
        let out = d.join("out.exr");
        let o = bin()
            .arg("render")
            .arg(&f)
            .args(["--width", "32", "--height", "32", "--samples", "1"])
            .arg("-o")
            .arg(&out)
            .output()
            .expect("run");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let (_, _, px) = vkphong::io::exr::read_rgba(&out).expect("exr");
        let covered = px.iter().filter(|p| p[3] > 0.0).count();
        println!("znear {znear}, {distance} away: {covered} of {} pixels covered", px.len());
        assert!(covered > 100, "znear {znear}, {distance} away: only {covered} pixels covered");
    }
}

#[test]
fn a_perspective_far_plane_still_clips() {
    // The projection has an infinite far plane (depth = znear / distance); zfar cuts by depth. A unit
    // square at 3 and a large backdrop at 53: with zfar 10 only the square is drawn, with zfar 100 both.
    let Some(mut r) = renderer("far_clip") else { return };
    let m = Material {
        name: None,
        ka: DVec3::splat(0.2),
        kd: DVec3::splat(0.5),
        ks: DVec3::ZERO,
        shininess: 1.0,
    };
    let mut mesh = square_facing_z();
    let mut backdrop = square_facing_z();
    for v in &mut backdrop.vertices {
        v.position = [v.position[0] * 100.0, v.position[1] * 100.0, -50.0];
    }
    mesh.append(backdrop);
    let mut covered = Vec::new();
    for zfar in [10.0, 100.0] {
        let mut view = look(DVec3::new(0.0, 0.0, 3.0), DVec3::ZERO, 60.0);
        view.zfar = zfar;
        let rs = RenderScene {
            mesh: mesh.clone(),
            scene: scene_of(vec![m.clone()], vec![directional(DVec3::NEG_Z, DVec3::ONE, DVec3::ZERO)]),
            view,
            cull_back_faces: Vec::new(),
        };
        for shading in [ShadingMode::Phong, ShadingMode::Gouraud] {
            let opts = RenderOptions { width: 32, height: 32, samples: 1, shading, ..Default::default() };
            let out = r.render(&rs, &opts).expect("render");
            let n = out.pixels.iter().filter(|p| p[3] > 0.0).count();
            println!("zfar {zfar}, {shading:?}: {n} of 1024 pixels covered");
            covered.push(n);
        }
    }
    assert!(covered[0] > 100 && covered[0] < 600, "zfar 10 drew the backdrop: {covered:?}");
    assert_eq!(covered[0], covered[1], "Gouraud cuts at the far plane too: {covered:?}");
    assert_eq!(covered[2], 1024, "zfar 100 keeps the backdrop: {covered:?}");
    assert_eq!(covered[3], 1024, "{covered:?}");
    // A library View with a near plane lavapipe cannot resolve the scene's depths from (znear 1e-12):
    // raised to 2^-32 of the farthest depth, so the scene is drawn.
    let mut view = look(DVec3::new(0.0, 0.0, 3.0), DVec3::ZERO, 60.0);
    view.znear = 1e-12;
    let rs = RenderScene {
        mesh: square_facing_z(),
        scene: scene_of(vec![m.clone()], vec![directional(DVec3::NEG_Z, DVec3::ONE, DVec3::ZERO)]),
        view,
        cull_back_faces: Vec::new(),
    };
    let out = r
        .render(&rs, &RenderOptions { width: 32, height: 32, samples: 1, ..Default::default() })
        .expect("render");
    let n = out.pixels.iter().filter(|p| p[3] > 0.0).count();
    assert!(n > 200, "znear 1e-12: {n} pixels covered");
    // A backdrop 1e12 away behind a far plane of 1000: the near-plane floor is 2^-32 of the farthest
    // depth drawn, the far plane, not of the backdrop (which put it at 233, past the square at 3).
    let mut far_mesh = square_facing_z();
    let mut sky = square_facing_z();
    for v in &mut sky.vertices {
        v.position = [v.position[0] * 1e12, v.position[1] * 1e12, -1e12];
    }
    far_mesh.append(sky);
    let mut view = look(DVec3::new(0.0, 0.0, 3.0), DVec3::ZERO, 60.0);
    (view.znear, view.zfar) = (0.01, 1000.0);
    let lights = vec![directional(DVec3::NEG_Z, DVec3::ONE, DVec3::ZERO)];
    let rs = RenderScene {
        mesh: far_mesh,
        scene: scene_of(vec![m.clone()], lights.clone()),
        view,
        cull_back_faces: Vec::new(),
    };
    let out = r
        .render(&rs, &RenderOptions { width: 32, height: 32, samples: 1, ..Default::default() })
        .expect("render");
    let n = out.pixels.iter().filter(|p| p[3] > 0.0).count();
    assert!(n > 100 && n < 600, "a sky beyond zfar: {n} pixels covered (the square alone is about 300)");
    // Flat shading of a scene 1e-30 across: the face normal's cross product of derivatives near 1e-32
    // underflowed to 0 (background) before they were scaled.
    let mut tiny = square_facing_z();
    for v in &mut tiny.vertices {
        v.position = v.position.map(|c| c * 1e-30);
    }
    let mut view = look(DVec3::new(0.0, 1e-30, 3e-30), DVec3::ZERO, 60.0);
    (view.znear, view.zfar) = (1e-31, 1e-29);
    let rs = RenderScene { mesh: tiny, scene: scene_of(vec![m], lights), view, cull_back_faces: Vec::new() };
    for shading in [ShadingMode::Flat, ShadingMode::Phong] {
        let opts = RenderOptions { width: 32, height: 32, samples: 1, shading, ..Default::default() };
        let out = r.render(&rs, &opts).expect("render");
        let n = out.pixels.iter().filter(|p| p[3] > 0.0).count();
        assert!(n > 100, "{shading:?}, a scene 1e-30 across: {n} pixels covered");
    }
    assert_no_validation_messages(r.device());
}

#[test]
fn a_gltf_far_plane_cuts_and_an_overlay_eye_refits_the_planes() {
    // A triangle at the origin. A camera 30 away with zfar 10 draws nothing (the far plane cuts by
    // depth); one 100 away with tight planes (znear 95, zfar 105) draws it. An overlay eye fits both
    // planes to the scene again from where it stands (README, "Overrides"): 30 away with zfar 10, or
    // 10 away from the tight camera, the triangle is drawn.
    let d = tmp("overlay_planes");
    if device("overlay_planes").is_none() {
        return;
    }
    let corners = [[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]];
    let render = |f: &std::path::Path, eye: Option<f64>| {
        let out = d.join("out.exr");
        let mut c = bin();
        c.arg("render")
            .arg(f)
            .args(["--width", "32", "--height", "32", "--samples", "1"])
            .arg("-o")
            .arg(&out);
        if let Some(z) = eye {
            let scene = d.join(format!("eye{z}.json"));
            std::fs::write(&scene, format!(r#"{{"eye": [0, 0, {z}]}}"#)).expect("scene");
            c.arg("--scene").arg(&scene);
        }
        let o = c.output().expect("run");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let (_, _, px) = vkphong::io::exr::read_rgba(&out).expect("exr");
        px.iter().filter(|p| p[3] > 0.0).count()
    };
    let cut = d.join("cut.gltf");
    one_triangle_gltf_near(&cut, corners, None, 0.1, 30.0);
    let text = std::fs::read_to_string(&cut).expect("gltf").replace("\"znear\":", "\"zfar\":10,\"znear\":");
    std::fs::write(&cut, text.replace("\"yfov\":0.9", "\"yfov\":0.1")).expect("gltf");
    let tight = d.join("tight.gltf");
    one_triangle_gltf_near(&tight, corners, None, 95.0, 100.0);
    let text =
        std::fs::read_to_string(&tight).expect("gltf").replace("\"znear\":", "\"zfar\":105,\"znear\":");
    std::fs::write(&tight, text.replace("\"yfov\":0.9", "\"yfov\":0.03")).expect("gltf");
    let covered =
        [render(&cut, None), render(&cut, Some(30.0)), render(&tight, None), render(&tight, Some(10.0))];
    println!(
        "zfar 10 from 30, with an overlay eye at 30; znear 95 from 100, an overlay eye at 10: {covered:?}"
    );
    assert_eq!(covered[0], 0, "zfar 10 cuts a triangle 30 away: {covered:?}");
    assert!(covered[1] > 100, "an overlay eye refits the far plane: {covered:?}");
    assert!(covered[2] > 100, "tight planes around the triangle: {covered:?}");
    assert!(covered[3] > 0, "an overlay eye refits the near plane: {covered:?}");
}
