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
        let squaring = vkphong::shade::integer_exponents(&baked.scene.materials).is_some();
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
    assert!(!o.status.success() && err.contains("the file has 2 camera(s)"), "{err}");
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
