//! GPU against the f64 reference on lavapipe (or any device), validation layers on: closed-form cases,
//! random scenes, the synthetic bench scene, light chunking and G-buffers wider than one dispatch.

mod common;

use common::*;
use glam::DVec3;
use proptest::prelude::*;
use vkphong::model::{Attenuation, Light, Material, Space, SpotLight};
use vkphong::synthetic::Rng;
use vkphong::{GBuffer, Scene, ShadeOptions, SpecularModel};

/// The accuracy bar of f32 against the f64 reference on well-conditioned scenes (relative to
/// max(|ref|, 1)).
const TOL: f64 = 1.0 / 65536.0;

fn gpu_value(name: &str, g: &GBuffer, scene: &Scene) -> Option<[f32; 4]> {
    let mut e = engine(name)?;
    let (px, _) = shade_and_check(&mut e, name, g, scene, &ShadeOptions::default(), TOL);
    Some(px[0])
}

fn assert_close(name: &str, got: [f32; 4], want: DVec3, tol: f64) {
    for c in 0..3 {
        let err = (got[c] as f64 - want[c]).abs() / want[c].abs().max(1.0);
        assert!(err <= tol, "{name}: channel {c}: got {} want {} (err {err:e} > {tol:e})", got[c], want[c]);
    }
    assert_eq!(got[3], 1.0, "{name}: coverage");
}

#[test]
fn directional_light_on_a_plane_gives_kd_cos_id() {
    // Light travels along (-1, 0, -1): N.L = cos 45 deg on the plane z = 0. No specular (ks = 0).
    let mut m = material(16.0);
    m.ks = DVec3::ZERO;
    let s = scene(
        m.clone(),
        vec![directional(DVec3::new(-1.0, 0.0, -1.0), DVec3::new(1.0, 0.5, 0.25), DVec3::ONE)],
        DVec3::new(0.0, 0.0, 5.0),
    );
    let Some(got) = gpu_value("directional_plane", &one_pixel([0.3, -0.2, 0.0], [0.0, 0.0, 2.5]), &s) else {
        return;
    };
    let want = m.kd * DVec3::new(1.0, 0.5, 0.25) * std::f64::consts::FRAC_1_SQRT_2;
    assert_close("directional_plane", got, want, 1e-6);
}

#[test]
fn point_light_straight_above_gives_the_attenuation() {
    // d = 2 straight above, eye above too: N.L = 1, R = V so spec = 1.
    let att = Attenuation { a: 0.25, b: 0.5, c: 1.0 };
    let (id, is) = (DVec3::new(1.0, 0.5, 0.25), DVec3::new(0.5, 1.0, 2.0));
    let m = material(64.0);
    let s = scene(m.clone(), vec![point(DVec3::new(0.0, 0.0, 2.0), id, is, att)], DVec3::new(0.0, 0.0, 9.0));
    let Some(got) = gpu_value("point_above", &one_pixel([0.0; 3], [0.0, 0.0, 1.0]), &s) else { return };
    let a = 1.0 / (0.25 * 4.0 + 0.5 * 2.0 + 1.0);
    assert_close("point_above", got, a * (m.kd * id + m.ks * is), 1e-6);
}

#[test]
fn mirror_direction_gives_full_specular() {
    // Light at 45 degrees, eye at the mirror direction: R = V, spec = 1 for any shininess.
    let mut m = material(128.0);
    m.kd = DVec3::ZERO;
    let is = DVec3::new(0.7, 0.8, 0.9);
    let att = Attenuation { a: 0.0, b: 0.0, c: 2.0 };
    for (name, model) in [("mirror_phong", SpecularModel::Phong), ("mirror_blinn", SpecularModel::BlinnPhong)]
    {
        let mut s = scene(
            m.clone(),
            vec![point(DVec3::new(-3.0, 0.0, 3.0), DVec3::ZERO, is, att)],
            DVec3::new(4.0, 0.0, 4.0),
        );
        s.specular = model;
        let Some(got) = gpu_value(name, &one_pixel([0.0; 3], [0.0, 0.0, 1.0]), &s) else { return };
        assert_close(name, got, m.ks * is * 0.5, 1e-6);
    }
}

#[test]
fn light_behind_the_surface_adds_nothing() {
    let m = material(8.0);
    let mut s = scene(
        m.clone(),
        vec![point(DVec3::new(0.0, 0.0, -2.0), DVec3::ONE, DVec3::ONE, Attenuation::NONE)],
        DVec3::new(0.0, 0.0, 5.0),
    );
    s.ambient = DVec3::splat(0.5);
    let Some(got) = gpu_value("behind", &one_pixel([0.0; 3], [0.0, 0.0, 1.0]), &s) else { return };
    assert_close("behind", got, m.ka * 0.5, 1e-7);
}

#[test]
fn shininess_zero_gives_ks_is_wherever_lit() {
    // alpha = 0: x^0 = 1 even where R.V <= 0 (lavapipe's pow(0, 0) is 0; the kernel must not use it).
    let mut m = material(0.0);
    m.kd = DVec3::ZERO;
    let s = scene(
        m.clone(),
        vec![directional(DVec3::new(1.0, 0.0, -0.05), DVec3::ZERO, DVec3::ONE)],
        DVec3::new(-50.0, 0.0, 0.1),
    );
    for acc in [vkphong::SpecularAccuracy::Accurate, vkphong::SpecularAccuracy::Fast] {
        let Some(mut e) = engine("shininess0") else { return };
        let opts = ShadeOptions { accuracy: acc, ..Default::default() };
        let (px, _) =
            shade_and_check(&mut e, "shininess0", &one_pixel([0.0; 3], [0.0, 0.0, 1.0]), &s, &opts, TOL);
        assert_close("shininess0", px[0], m.ks, 1e-6);
    }
}

/// A random, well-conditioned scene and G-buffer: distances 1e-2 to 1e2, shininess <= 128.
fn random_case(seed: u64) -> (GBuffer, Scene) {
    let mut r = Rng::new(seed);
    let (w, h) = (16u32, 8u32);
    let mats = 1 + (r.next_u64() % 4) as usize;
    let mut g = GBuffer::new(w, h).expect("size");
    for i in 0..g.len() {
        if r.f64() < 0.1 {
            continue; // background
        }
        g.position[i] = [r.range(-5.0, 5.0) as f32, r.range(-5.0, 5.0) as f32, r.range(-1.0, 1.0) as f32];
        let len = 10f64.powf(r.range(-3.0, 3.0));
        g.normal[i] = [
            (r.range(-1.0, 1.0) * len) as f32,
            (r.range(-1.0, 1.0) * len) as f32,
            (r.range(0.1, 1.0) * len) as f32,
        ];
        g.material[i] = (r.next_u64() % mats as u64) as u32;
    }
    let rgb = |r: &mut Rng, s: f64| DVec3::new(r.f64() * s, r.f64() * s, r.f64() * s);
    let materials = (0..mats)
        .map(|_| Material {
            name: None,
            ka: rgb(&mut r, 0.3),
            kd: rgb(&mut r, 1.0),
            ks: rgb(&mut r, 1.0),
            shininess: if r.f64() < 0.1 { 0.0 } else { 10f64.powf(r.range(0.0, 128f64.log10())) },
        })
        .collect();
    let counts = [1usize, 3, 8];
    let n = counts[(r.next_u64() % 3) as usize];
    let mut lights = Vec::new();
    for k in 0..n {
        let pos = DVec3::new(r.range(-8.0, 8.0), r.range(-8.0, 8.0), r.range(0.5, 6.0));
        let att = Attenuation { a: r.range(0.0, 0.2), b: r.range(0.0, 0.5), c: r.range(0.2, 1.5) };
        lights.push(match k % 3 {
            0 => point(pos, rgb(&mut r, 1.0), rgb(&mut r, 1.0), att),
            1 => directional(
                DVec3::new(r.range(-1.0, 1.0), r.range(-1.0, 1.0), -1.0),
                rgb(&mut r, 0.5),
                rgb(&mut r, 0.5),
            ),
            _ => Light::Spot(SpotLight {
                range: None,
                position: pos,
                direction: DVec3::new(r.range(-0.5, 0.5), r.range(-0.5, 0.5), -1.0),
                diffuse: rgb(&mut r, 1.0),
                specular: rgb(&mut r, 1.0),
                attenuation: att,
                inner_cone: 0.3,
                outer_cone: 0.9,
                space: Space::World,
            }),
        });
    }
    lights.push(Light::Ambient(rgb(&mut r, 0.1)));
    let scene = Scene {
        eye: DVec3::new(r.range(-5.0, 5.0), r.range(-12.0, -6.0), r.range(4.0, 10.0)),
        ambient: rgb(&mut r, 0.1),
        specular: if r.f64() < 0.5 { SpecularModel::Phong } else { SpecularModel::BlinnPhong },
        materials,
        lights,
        view_to_world: None,
    };
    (g, scene)
}

static ENGINE: std::sync::Mutex<Option<vkphong::Engine>> = std::sync::Mutex::new(None);

fn cases() -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|c| c.parse().ok()).unwrap_or(24)
}

proptest! {
    // 24 random scenes per run; PROPTEST_CASES overrides it for longer local runs.
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]
    /// Random scenes: GPU f32 within 2^-16 of the f64 reference (relative to max(|ref|, 1)).
    #[test]
    fn random_scenes_match_the_reference(seed in any::<u64>()) {
        let mut guard = ENGINE.lock().unwrap_or_else(|p| p.into_inner());
        if guard.is_none() {
            match engine("random_scenes") {
                Some(e) => *guard = Some(e),
                None => return Ok(()),
            }
        }
        let Some(e) = guard.as_mut() else { return Ok(()) };
        let (g, scene) = random_case(seed);
        shade_and_check(e, &format!("random-{seed:016x}"), &g, &scene, &ShadeOptions::default(), TOL);
    }
}

#[test]
fn synthetic_bench_scene_meets_the_f32_bar() {
    // The bench rig (64 point + 1 directional lights, four materials, shininess up to 128) at reduced
    // size: within 2^-16, 8-bit sRGB identical on >= 99.9% of covered pixels, never off by > 1.
    let Some(mut e) = engine("synthetic") else { return };
    let g = vkphong::synthetic::gbuffer(480, 270);
    let scene = vkphong::synthetic::scene(64, 1, 480.0 / 270.0);
    let (_, stats) = shade_and_check(&mut e, "synthetic", &g, &scene, &ShadeOptions::default(), TOL);
    assert!(
        stats.srgb8_diff_share <= 0.001,
        "8-bit differences on {:.4}% of pixels",
        stats.srgb8_diff_share * 100.0
    );
    assert!(stats.srgb8_max_diff <= 1, "8-bit difference of {} levels", stats.srgb8_max_diff);
}

#[test]
fn a_scene_far_from_the_origin_meets_the_f32_bar() {
    // The spread-light terrain moved 2e4 units away, lights 1 to 4 units above it. Light and eye
    // positions rounded to f32 there are off by up to 1e-3, a 1e-3 relative error in every distance;
    // the kernel adds back the rounding residual, so the offsets to the pixels stay accurate.
    let Some(mut e) = engine("far_from_origin") else { return };
    let shift = DVec3::new(2.0e4 + 0.3, -1.5e4 - 0.7, 3.0e3 + 0.1);
    let mut g = vkphong::synthetic::scaled_gbuffer(240, 135, 10.0);
    for p in &mut g.position {
        *p = (DVec3::from_array(p.map(f64::from)) + shift).as_vec3().to_array();
    }
    let mut scene = vkphong::synthetic::spread_scene(64, 240.0 / 135.0, 10.0);
    scene.eye += shift;
    for l in &mut scene.lights {
        match l {
            Light::Point(p) => p.position += shift,
            Light::Spot(s) => s.position += shift,
            _ => {}
        }
    }
    let (_, stats) = shade_and_check(&mut e, "far_from_origin", &g, &scene, &ShadeOptions::default(), TOL);
    println!("far from the origin: max rel {:.3e} (tolerance {TOL:.3e})", stats.max_rel);
}

#[test]
fn many_lights_are_shaded_in_chunks() {
    // 150 point + 20 directional + 20 spot lights: three accumulating dispatches.
    let Some(mut e) = engine("chunks") else { return };
    let g = vkphong::synthetic::gbuffer(96, 54);
    let mut scene = vkphong::synthetic::scene(150, 20, 96.0 / 54.0);
    for k in 0..20 {
        let t = k as f64;
        scene.lights.push(Light::Spot(SpotLight {
            range: None,
            position: DVec3::new(t - 10.0, 0.0, 5.0),
            direction: DVec3::new(0.0, 0.1, -1.0),
            diffuse: DVec3::splat(0.2),
            specular: DVec3::splat(0.2),
            attenuation: Attenuation { a: 0.01, b: 0.0, c: 1.0 },
            inner_cone: 0.2,
            outer_cone: 0.6,
            space: Space::World,
        }));
    }
    let out = e.shade(&g, &scene, &ShadeOptions::default()).expect("shade");
    assert_eq!(out.chunks, 3);
    let reference = vkphong::reference::shade(&g, &scene).expect("reference");
    check_image("chunks", g.width, g.height, &out.pixels, &reference, TOL);
    assert_no_validation_messages(e.device());
}

#[test]
fn gbuffer_wider_than_one_dispatch_is_split() {
    // 600000 pixels wide: more than 65535 workgroups of 8 along x; bands of 100000 pixels on top.
    let Some(mut e) = engine("wide") else { return };
    let (w, h) = (600_000u32, 1u32);
    let mut g = GBuffer::new(w, h).expect("size");
    for i in 0..g.len() {
        let x = i as f32 / w as f32 * 20.0 - 10.0;
        g.position[i] = [x, 0.0, 0.0];
        g.normal[i] = [0.1 * (x * 3.0).sin(), 0.0, 1.0];
    }
    let m = material(32.0);
    let scene = scene(
        m,
        vec![point(
            DVec3::new(0.0, -1.0, 3.0),
            DVec3::ONE,
            DVec3::ONE,
            Attenuation { a: 0.05, b: 0.0, c: 1.0 },
        )],
        DVec3::new(0.0, -10.0, 5.0),
    );
    for band in [None, Some(100_000)] {
        let opts = ShadeOptions { max_band_pixels: band, ..Default::default() };
        let out = e.shade(&g, &scene, &opts).expect("shade");
        assert!(out.dispatches >= 2, "expected the dispatch to be split, got {}", out.dispatches);
        let reference = vkphong::reference::shade(&g, &scene).expect("reference");
        check_image("wide", w, h, &out.pixels, &reference, TOL);
    }
    assert_no_validation_messages(e.device());
}

#[test]
fn a_light_budget_reuses_pipelines_across_light_counts() {
    // Hosts whose light counts change every frame: with a budget, frames of 5, 17 or 40 point lights
    // and 1 to 3 directional lights all reuse the pipelines compiled once, and stay exact.
    let Some(mut e) = engine("budget") else { return };
    let budget = vkphong::shade::LightBudget { points: 16, dirs: 4, spots: 0 };
    let opts = ShadeOptions { light_budget: Some(budget), ..Default::default() };
    let g = vkphong::synthetic::gbuffer(48, 27);
    let mut compiled = Vec::new();
    for (n, d) in [(5, 1), (17, 3), (40, 2), (16, 4)] {
        let scene = vkphong::synthetic::scene(n, d, 48.0 / 27.0);
        compiled.push(e.prepare(&scene, &opts).expect("prepare"));
        shade_and_check(&mut e, &format!("budget-{n}"), &g, &scene, &opts, TOL);
    }
    println!("pipelines compiled per frame: {compiled:?}");
    assert!(compiled[0] >= 1);
    assert!(compiled[2..].iter().all(|&c| c == 0), "{compiled:?}");
    let spot_scene = {
        let mut s = vkphong::synthetic::scene(2, 0, 1.0);
        s.lights.push(Light::Spot(SpotLight {
            range: None,
            position: DVec3::Z,
            direction: DVec3::NEG_Z,
            diffuse: DVec3::ONE,
            specular: DVec3::ONE,
            attenuation: Attenuation::NONE,
            inner_cone: 0.1,
            outer_cone: 0.5,
            space: Space::World,
        }));
        s
    };
    let err = e.shade(&g, &spot_scene, &opts).map(|_| ()).expect_err("no room for spot lights");
    assert!(err.to_string().contains("no room for the scene's 1 spot"), "{err}");
}

#[test]
fn range_cutoff_matches_the_reference() {
    // glTF-style range: a point and a spot light that stop at 3 units, on a row of points 0 to 6 away.
    let Some(mut e) = engine("range") else { return };
    let mut g = GBuffer::new(64, 1).expect("size");
    for i in 0..64 {
        g.position[i] = [i as f32 * 0.1, 0.0, 0.0];
        g.normal[i] = [0.0, 0.0, 1.0];
    }
    let mut lights =
        vec![point(DVec3::new(0.0, 0.0, 0.5), DVec3::ONE, DVec3::ONE, Attenuation::INVERSE_SQUARE)];
    if let Light::Point(p) = &mut lights[0] {
        p.range = Some(3.0);
    }
    lights.push(Light::Spot(SpotLight {
        range: Some(2.0),
        position: DVec3::new(1.0, 0.0, 1.0),
        direction: DVec3::new(0.3, 0.0, -1.0),
        diffuse: DVec3::splat(0.5),
        specular: DVec3::splat(0.5),
        attenuation: Attenuation { a: 0.1, b: 0.0, c: 1.0 },
        inner_cone: 0.4,
        outer_cone: 1.2,
        space: Space::World,
    }));
    let s = scene(material(16.0), lights, DVec3::new(3.0, -4.0, 4.0));
    assert!(vkphong::shade::SceneTerms::of(&s).range);
    let (px, _) = shade_and_check(&mut e, "range", &g, &s, &ShadeOptions::default(), TOL);
    // Beyond both ranges only the ambient term is left.
    let ambient = px[63];
    assert!((ambient[0] - px[62][0]).abs() < 1e-7 && px[10][0] > ambient[0] + 0.1);
}

#[test]
fn staging_path_gives_the_same_image() {
    // The upload and readback path of discrete GPUs (device-local buffers, staging copies), forced on.
    if device("staging").is_none() {
        return;
    }
    let d =
        vkphong::gpu::Device::new(&vkphong::gpu::DeviceOptions { force_staging: true, ..common::options() })
            .expect("device");
    assert!(!d.info().limits.unified_memory);
    let mut e = vkphong::Engine::with_device(d).expect("engine");
    let g = vkphong::synthetic::gbuffer(96, 54);
    let scene = vkphong::synthetic::scene(70, 1, 96.0 / 54.0);
    for band in [None, Some(1000)] {
        let opts = ShadeOptions { max_band_pixels: band, ..Default::default() };
        shade_and_check(&mut e, "staging", &g, &scene, &opts, TOL);
    }
    let f64 = ShadeOptions { precision: vkphong::Precision::F64, ..Default::default() };
    let out = e.shade(&g, &scene, &f64).expect("f64 through staging");
    assert!(out.pixels_f64.is_some());
    assert_no_validation_messages(e.device());
}

#[test]
fn background_pixels_have_zero_coverage_and_are_counted() {
    let Some(mut e) = engine("background") else { return };
    let mut g = GBuffer::new(4, 1).expect("size");
    g.normal[0] = [0.0, 0.0, 1.0];
    g.position[1] = [f32::NAN, 0.0, 0.0];
    g.normal[1] = [0.0, 0.0, 1.0];
    g.normal[2] = [0.0, f32::INFINITY, 1.0];
    // pixel 3: zero normal
    let s = scene(
        material(8.0),
        vec![directional(DVec3::NEG_Z, DVec3::ONE, DVec3::ONE)],
        DVec3::new(0.0, 0.0, 3.0),
    );
    let out = e.shade(&g, &s, &ShadeOptions::default()).expect("shade");
    assert_eq!(out.background, 3);
    assert_eq!(g.background_count(), 3);
    assert_eq!(out.pixels[0][3], 1.0);
    for p in &out.pixels[1..] {
        assert_eq!(*p, [0.0; 4]);
    }
    assert_no_validation_messages(e.device());
}

#[test]
fn the_validation_messenger_records_a_misuse_and_the_process_count_grows() {
    // Proves the validation checks of every test (and the CLI's exit status) can fail: an invalid
    // call on vkphong's own device is recorded by its messenger and counted for the process.
    let Some(d) = device("validation_misuse") else { return };
    let before = vkphong::gpu::validation_message_count();
    let info = ash::vk::BufferCreateInfo::default()
        .size(0) // VUID-VkBufferCreateInfo-size-00912: size must be greater than 0
        .usage(ash::vk::BufferUsageFlags::STORAGE_BUFFER);
    println!("validation_misuse: a zero-sized buffer; the validation error below is expected");
    // SAFETY: deliberately invalid (size 0); lavapipe creates the buffer anyway, and it is destroyed.
    if let Ok(buffer) = unsafe { d.raw().create_buffer(&info, None) } {
        // SAFETY: the buffer was just created and is not in use.
        unsafe { d.raw().destroy_buffer(buffer, None) };
    }
    let messages = d.validation_messages();
    assert!(messages.iter().any(|m| m.contains("00912")), "the misuse was not reported: {messages:?}");
    assert!(vkphong::gpu::validation_message_count() > before);
    d.clear_validation_messages();
}
