//! The speed-against-accuracy variants on lavapipe, validation on: precision (f16, f32, f64), specular
//! accuracy, G-buffer encodings, specialisation and error-bounded light culling, each against the f64
//! reference with its documented bound.

mod common;

use common::*;
use glam::DVec3;
use vkphong::model::{Light, SpecularModel};
use vkphong::shade::{cull_radius, max_contribution, BufferEncoding, LightData};
use vkphong::{Precision, ShadeOptions, SpecularAccuracy};

fn synthetic(w: u32, h: u32, lights: usize) -> (vkphong::GBuffer, vkphong::Scene) {
    (vkphong::synthetic::gbuffer(w, h), vkphong::synthetic::scene(lights, 1, w as f64 / h as f64))
}

#[test]
fn f64_is_within_1e_12_of_the_reference() {
    let Some(mut e) = engine("f64") else { return };
    let (g, scene) = synthetic(160, 90, 70); // two chunks
    let opts = ShadeOptions { precision: Precision::F64, ..Default::default() };
    let out = e.shade(&g, &scene, &opts).expect("shade f64");
    let reference = vkphong::reference::shade(&g, &scene).expect("reference");
    let p64 = out.pixels_f64.expect("f64 output");
    let mut worst: f64 = 0.0;
    for (a, b) in p64.iter().zip(&reference) {
        assert_eq!(a[3], b[3], "coverage");
        for c in 0..3 {
            worst = worst.max((a[c] - b[c]).abs() / b[c].abs().max(1.0));
        }
    }
    println!("f64: max error relative to max(|ref|, 1) = {worst:.3e} (bound 1e-12)");
    assert!(worst <= 1e-12, "f64 error {worst:e}");
    assert_no_validation_messages(e.device());
}

#[test]
fn f16_is_finite_and_within_its_documented_bound() {
    let Some(mut e) = engine("f16") else { return };
    let (g, scene) = synthetic(160, 90, 16);
    let opts = ShadeOptions { precision: Precision::F16, ..Default::default() };
    // Documented f16 bound (docs/numerics.md): 1e-2 relative to max(|ref|, 1) on the synthetic scene.
    shade_and_check(&mut e, "f16", &g, &scene, &opts, 1e-2);
}

#[test]
fn accurate_specular_beats_the_fast_path_at_high_shininess() {
    // One light at the mirror-adjacent directions of a plane, shininess 1e4: the specular term only.
    let Some(mut e) = engine("specular_accuracy") else { return };
    let (w, h) = (64u32, 64u32);
    let mut g = vkphong::GBuffer::new(w, h).expect("size");
    for j in 0..h {
        for i in 0..w {
            let k = (j * w + i) as usize;
            g.position[k] = [(i as f32 - 32.0) * 1e-2, (j as f32 - 32.0) * 1e-2, 0.0];
            g.normal[k] = [0.0, 0.0, 1.0];
        }
    }
    let mut m = material(1e4);
    m.kd = DVec3::ZERO;
    m.ka = DVec3::ZERO;
    m.ks = DVec3::ONE;
    let s = scene(
        m,
        vec![directional(DVec3::new(-1.0, 0.0, -1.0), DVec3::ZERO, DVec3::ONE)],
        DVec3::new(-10.0, 0.0, 10.0),
    );
    let reference = vkphong::reference::shade(&g, &s).expect("reference");
    let mut errs = Vec::new();
    for acc in [SpecularAccuracy::Fast, SpecularAccuracy::Accurate] {
        let out = e.shade(&g, &s, &ShadeOptions { accuracy: acc, ..Default::default() }).expect("shade");
        // Relative error of the specular term where it is not negligible.
        let mut worst: f64 = 0.0;
        for (a, b) in out.pixels.iter().zip(&reference) {
            if b[0] > 1e-3 {
                worst = worst.max((a[0] as f64 - b[0]).abs() / b[0]);
            }
        }
        println!("{acc:?}: max relative error of the specular term at shininess 1e4: {worst:.3e}");
        errs.push(worst);
    }
    assert!(errs[1] * 10.0 <= errs[0], "accurate {:e} is not 10x better than fast {:e}", errs[1], errs[0]);
    assert!(errs[1] < 1e-4, "accurate error {:e}", errs[1]);
    assert_no_validation_messages(e.device());
}

#[test]
fn every_gbuffer_encoding_is_within_its_bound() {
    let Some(mut e) = engine("encodings") else { return };
    let (g, scene) = synthetic(160, 90, 8);
    // Documented bounds (docs/numerics.md): exact for f32; the normal encodings lose 1e-3 (f16) and
    // 2e-4 (octahedral) of the normal; depth loses position precision with distance from the eye.
    for (enc, tol) in [
        (BufferEncoding::F32, 1.0 / 65536.0),
        (BufferEncoding::F16Normal, 3e-3),
        (BufferEncoding::OctNormal, 1e-3),
        (BufferEncoding::DepthOct, 2e-3),
    ] {
        let opts = ShadeOptions {
            encoding: enc,
            view_proj: Some(vkphong::synthetic::view_proj(160, 90, 1.0)),
            ..Default::default()
        };
        shade_and_check(&mut e, enc.name(), &g, &scene, &opts, tol);
    }
    // Normals of any length are valid (the kernel normalises them): ones too long or too short for
    // f16 must not turn into background in the f16-normal encoding (they once did).
    let mut scaled = g.clone();
    for (i, n) in scaled.normal.iter_mut().enumerate() {
        let k = [1e5f32, 1e-8, 1e30, 1e-30][i % 4];
        *n = n.map(|v| v * k);
    }
    for (enc, tol) in [(BufferEncoding::F16Normal, 3e-3), (BufferEncoding::OctNormal, 1e-3)] {
        let opts = ShadeOptions { encoding: enc, ..Default::default() };
        shade_and_check(&mut e, &format!("{}, scaled normals", enc.name()), &scaled, &scene, &opts, tol);
    }
}

#[test]
fn the_general_kernel_keeps_the_specular_model() {
    let Some(mut e) = engine("general Blinn-Phong") else { return };
    let g = vkphong::synthetic::gbuffer(96, 54);
    let mut scene = vkphong::synthetic::scene(4, 1, 96.0 / 54.0);
    scene.specular = SpecularModel::BlinnPhong;
    let general = ShadeOptions { specialize: false, ..Default::default() };
    let (a, _) = shade_and_check(&mut e, "general, Blinn-Phong", &g, &scene, &general, 1.0 / 65536.0);
    // And it is Blinn-Phong, not something the tolerance lets through: Phong differs.
    scene.specular = SpecularModel::Phong;
    let (b, _) = shade_and_check(&mut e, "general, Phong", &g, &scene, &general, 1.0 / 65536.0);
    let max = max_abs_difference(&a, &b, 3);
    assert!(max > 1e-3, "Blinn-Phong and Phong images differ by only {max}");
}

#[test]
fn specialised_and_general_kernels_agree() {
    let Some(mut e) = engine("specialisation") else { return };
    let g = vkphong::synthetic::gbuffer(96, 54);
    let mut scene = vkphong::synthetic::scene(0, 3, 96.0 / 54.0);
    for m in &mut scene.materials {
        m.ks = DVec3::ZERO;
    }
    let terms = vkphong::shade::SceneTerms::of(&scene);
    assert!(!terms.specular);
    let text =
        vkphong::shade::explain(&scene, terms, Precision::F32, SpecularAccuracy::Accurate, false, false);
    println!("{text}");
    assert!(text.contains("specular: phong removed"), "{text}");
    assert!(text.contains("attenuation: removed"), "{text}");
    let (a, _) = shade_and_check(&mut e, "specialised", &g, &scene, &ShadeOptions::default(), 1.0 / 65536.0);
    let general = ShadeOptions { specialize: false, ..Default::default() };
    let (b, _) = shade_and_check(&mut e, "general", &g, &scene, &general, 1.0 / 65536.0);
    let max = max_abs_difference(&a, &b, 3);
    assert!(max < 1e-6, "specialised and general kernels differ by {max}");
}

#[test]
fn one_colour_per_light_is_read_only_where_the_colours_agree() {
    let Some(mut e) = engine("same_colors") else { return };
    let (g, mut scene) = synthetic(96, 54, 12);
    // The synthetic point lights have specular == diffuse: the kernel reads one colour per light, and
    // is bit-identical to the general kernel's evaluation of the same scene up to f32 rounding.
    let terms = vkphong::shade::SceneTerms::of(&scene);
    assert!(terms.same_colors);
    let text =
        vkphong::shade::explain(&scene, terms, Precision::F32, SpecularAccuracy::Accurate, false, false);
    assert!(text.contains("light colours: one per light"), "{text}");
    let (a, _) = shade_and_check(&mut e, "same colours", &g, &scene, &ShadeOptions::default(), 1.0 / 65536.0);
    let general = ShadeOptions { specialize: false, ..Default::default() };
    let (b, _) = shade_and_check(&mut e, "general", &g, &scene, &general, 1.0 / 65536.0);
    let max = max_abs_difference(&a, &b, 3);
    assert!(max < 1e-6, "same-colour and general kernels differ by {max}");
    // One light whose specular colour differs (a strong blue highlight on a red light) turns it off, and
    // that light's own specular colour must show in the result (checked against the reference).
    let Some(Light::Point(p)) = scene.lights.iter_mut().find(|l| matches!(l, Light::Point(_))) else {
        panic!("no point light")
    };
    p.diffuse = DVec3::new(0.8, 0.0, 0.0);
    p.specular = DVec3::new(0.0, 0.0, 3.0);
    assert!(!vkphong::shade::SceneTerms::of(&scene).same_colors);
    shade_and_check(&mut e, "different colours", &g, &scene, &ShadeOptions::default(), 1.0 / 65536.0);
    // With culling too (the per-tile light list reads the same fields).
    let culled = ShadeOptions { cull_epsilon: 1e-30, cull_always: true, ..Default::default() };
    shade_and_check(&mut e, "different colours, culled", &g, &scene, &culled, 1.0 / 65536.0);
    scene = synthetic(96, 54, 12).1;
    shade_and_check(&mut e, "same colours, culled", &g, &scene, &culled, 1.0 / 65536.0);
}

#[test]
fn attenuation_is_read_once_only_where_every_light_has_the_same() {
    use vkphong::model::{Attenuation, Space, SpotLight};
    let Some(mut e) = engine("same_attenuation") else { return };
    // 70 point lights: two chunks, each of which reads its own first light's coefficients.
    let (g, mut scene) = synthetic(96, 54, 70);
    // Two spot lights with the points' coefficients, aimed down at the terrain.
    let att = Attenuation { a: 0.05, b: 0.1, c: 1.0 };
    for (x, colour) in [(-2.0, DVec3::new(0.9, 0.6, 0.2)), (2.5, DVec3::new(0.2, 0.5, 0.9))] {
        scene.lights.push(Light::Spot(SpotLight {
            position: DVec3::new(x, 0.5, 3.0),
            direction: DVec3::new(0.1, 0.0, -1.0),
            diffuse: colour,
            specular: colour,
            attenuation: att,
            inner_cone: 0.3,
            outer_cone: 0.6,
            range: None,
            space: Space::World,
        }));
    }
    let terms = vkphong::shade::SceneTerms::of(&scene);
    assert!(terms.same_attenuation && !terms.constant_attenuation, "{terms:?}");
    let text =
        vkphong::shade::explain(&scene, terms, Precision::F32, SpecularAccuracy::Accurate, false, false);
    assert!(text.contains("attenuation coefficients: read once per chunk"), "{text}");
    let tol = 1.0 / 65536.0;
    let (a, _) = shade_and_check(&mut e, "same attenuation", &g, &scene, &ShadeOptions::default(), tol);
    let general = ShadeOptions { specialize: false, ..Default::default() };
    let (b, _) = shade_and_check(&mut e, "general", &g, &scene, &general, tol);
    let max = max_abs_difference(&a, &b, 3);
    assert!(max < 1e-6, "same-attenuation and general kernels differ by {max}");
    // Culled with the flag on: the per-tile loop reads each point light's own coefficients, the
    // unrolled spot lights the first spot's.
    let culled = ShadeOptions { cull_epsilon: 1e-30, cull_always: true, ..Default::default() };
    shade_and_check(&mut e, "same attenuation, culled", &g, &scene, &culled, tol);
    // Each light type with one light of its own falloff (a bright, unattenuated one) turns it off,
    // and that light's falloff must show (against the reference), with and without culling.
    let bright = Attenuation { a: 0.0, b: 0.0, c: 0.25 };
    for kind in ["point", "spot"] {
        let mut changed = scene.clone();
        let light = changed
            .lights
            .iter_mut()
            .rev()
            .find_map(|l| match l {
                Light::Point(p) if kind == "point" => Some(&mut p.attenuation),
                Light::Spot(s) if kind == "spot" => Some(&mut s.attenuation),
                _ => None,
            })
            .expect("a light of that kind");
        *light = bright;
        let terms = vkphong::shade::SceneTerms::of(&changed);
        assert!(!terms.same_attenuation && !terms.constant_attenuation, "{kind}: {terms:?}");
        let name = format!("one {kind} light of its own falloff");
        let (c, _) = shade_and_check(&mut e, &name, &g, &changed, &ShadeOptions::default(), tol);
        let brighter =
            c.iter().zip(&a).filter(|(x, y)| x[0] + x[1] + x[2] > y[0] + y[1] + y[2] + 1e-3).count();
        assert!(brighter > 0, "{kind}: the unattenuated light made no pixel brighter");
        shade_and_check(&mut e, &format!("{name}, culled"), &g, &changed, &culled, tol);
    }
    // Constant attenuation shared by every light (att = 1/c, one read of 1/c).
    let mut constant = scene.clone();
    for l in &mut constant.lights {
        match l {
            Light::Point(p) => p.attenuation = Attenuation { a: 0.0, b: 0.0, c: 40.0 },
            Light::Spot(s) => s.attenuation = Attenuation { a: 0.0, b: 0.0, c: 40.0 },
            _ => {}
        }
    }
    let terms = vkphong::shade::SceneTerms::of(&constant);
    assert!(terms.same_attenuation && terms.constant_attenuation, "{terms:?}");
    shade_and_check(&mut e, "shared constant attenuation", &g, &constant, &ShadeOptions::default(), tol);
}

#[test]
fn culling_at_zero_epsilon_is_the_unculled_output() {
    let Some(mut e) = engine("cull0") else { return };
    let (g, scene) = synthetic(96, 54, 20);
    let a = e.shade(&g, &scene, &ShadeOptions::default()).expect("unculled");
    let b = e.shade(&g, &scene, &ShadeOptions { cull_epsilon: 0.0, ..Default::default() }).expect("E = 0");
    assert_eq!(a.pixels, b.pixels);
    // A tiny epsilon culls nothing: the culling kernel's loop must then match the reference too.
    let opts = ShadeOptions { cull_epsilon: 1e-30, cull_always: true, ..Default::default() };
    shade_and_check(&mut e, "cull-tiny", &g, &scene, &opts, 1.0 / 65536.0);
    // Without `cull_always` the engine sees that nothing would be culled and runs the unculled kernel.
    let out =
        e.shade(&g, &scene, &ShadeOptions { cull_epsilon: 1e-30, ..Default::default() }).expect("shade");
    assert_eq!(out.culling.map(|c| c.1), Some(false));
    assert_eq!(out.pixels, a.pixels);
}

/// Shades the spread scene culled at `eps` and checks every pixel's error against E times the lights
/// beyond their cull radius (the only ones a tile can have culled) plus the f32 tolerance. Returns the
/// RMSE and the statistics against the reference.
fn check_cull_bound(
    e: &mut vkphong::Engine,
    g: &vkphong::GBuffer,
    scene: &vkphong::Scene,
    reference: &[[f64; 4]],
    opts: &ShadeOptions,
) -> vkphong::metrics::ErrorStats {
    let eps = opts.cull_epsilon;
    let r = scene.resolved();
    let out = e.shade(g, scene, opts).expect("culled");
    assert_eq!(out.culling.map(|c| c.1), Some(true), "the culling kernel must have run");
    // Each point light's position and cull radius, once.
    let radii: Vec<(DVec3, f64)> = r
        .lights
        .iter()
        .filter_map(|l| match l {
            Light::Point(pl) => Some((
                pl.position,
                cull_radius(pl.attenuation, max_contribution(&r, pl.diffuse, pl.specular), eps),
            )),
            _ => None,
        })
        .collect();
    let mut worst_ratio: f64 = 0.0;
    let mut max_err: f64 = 0.0;
    for (i, (a, b)) in out.pixels.iter().zip(reference).enumerate() {
        if b[3] == 0.0 {
            continue;
        }
        let p = DVec3::from_array(g.position[i].map(|v| v as f64));
        let far = radii.iter().filter(|(q, rad)| (*q - p).length() > *rad).count() as f64;
        for c in 0..3 {
            let err = (a[c] as f64 - b[c]).abs();
            let bound = eps * far + b[c].abs().max(1.0) / 65536.0;
            max_err = max_err.max(err);
            worst_ratio = worst_ratio.max(err / bound);
        }
    }
    let stats = vkphong::metrics::compare(&out.pixels, reference);
    println!(
        "E = {eps:.3e}, tail estimate {}: max error {max_err:.3e}, RMSE {:.3e}, worst error / (E x culled + f32 tolerance) = {worst_ratio:.3}, 8-bit sRGB identical on {:.2}% of pixels",
        opts.cull_tail,
        stats.rmse,
        100.0 * (1.0 - stats.srgb8_diff_share)
    );
    assert!(worst_ratio <= 1.0, "culling error exceeds E x culled lights (ratio {worst_ratio})");
    assert_eq!(stats.non_finite, 0);
    stats
}

#[test]
fn culling_error_obeys_e_times_culled_lights() {
    let Some(mut e) = engine("cull_bound") else { return };
    let (w, h) = (240u32, 135u32);
    let g = vkphong::synthetic::scaled_gbuffer(w, h, 10.0);
    let scene = vkphong::synthetic::spread_scene(300, w as f64 / h as f64, 10.0);
    let reference = vkphong::reference::shade(&g, &scene).expect("reference");
    for eps in [1.0 / 1024.0, 1.0 / 64.0] {
        check_cull_bound(
            &mut e,
            &g,
            &scene,
            &reference,
            &ShadeOptions { cull_epsilon: eps, ..Default::default() },
        );
    }
    assert_no_validation_messages(e.device());
}

#[test]
fn the_culling_tail_estimate_keeps_the_bound_and_removes_most_of_the_error() {
    let Some(mut e) = engine("cull_tail") else { return };
    if !e.device().info().features.shared_float32_atomic_add {
        // Stated, not silent: the device cannot run the tail estimate, and shading must say why.
        let (g, scene) = synthetic(16, 16, 2);
        let opts =
            ShadeOptions { cull_epsilon: 0.01, cull_tail: true, cull_always: true, ..Default::default() };
        let err = e.shade(&g, &scene, &opts).expect_err("no shared float atomics");
        assert!(err.to_string().contains("shaderSharedFloat32AtomicAdd"), "{err}");
        println!("cull_tail: the device lacks shaderSharedFloat32AtomicAdd; checked that it is refused");
        return;
    }
    // 1100 lights: two culled dispatches. 480 x 270 has 8 x 5 supertiles, the last ones partial.
    let (w, h) = (480u32, 270u32);
    let g = vkphong::synthetic::scaled_gbuffer(w, h, 10.0);
    let scene = vkphong::synthetic::spread_scene(1100, w as f64 / h as f64, 10.0);
    let reference = vkphong::reference::shade(&g, &scene).expect("reference");
    let eps = 1.0 / 1024.0;
    let drop = ShadeOptions { cull_epsilon: eps, cull_always: true, ..Default::default() };
    let tail = ShadeOptions { cull_tail: true, ..drop };
    let dropped = check_cull_bound(&mut e, &g, &scene, &reference, &drop);
    let estimated = check_cull_bound(&mut e, &g, &scene, &reference, &tail);
    // The estimate must remove most of what dropping the culled lights loses.
    assert!(
        estimated.rmse * 4.0 < dropped.rmse,
        "tail estimate RMSE {:.3e} is not 4x below dropping's {:.3e}",
        estimated.rmse,
        dropped.rmse
    );
    assert!(estimated.srgb8_diff_share < dropped.srgb8_diff_share / 4.0);
    // Shaded in three bands (each with its own supertiles), it still keeps the bound.
    let banded = ShadeOptions { max_band_pixels: Some((w * h / 3) as u64), ..tail };
    let b = check_cull_bound(&mut e, &g, &scene, &reference, &banded);
    assert!(b.rmse * 4.0 < dropped.rmse);
    assert_no_validation_messages(e.device());
}

#[test]
fn culling_requires_f32() {
    let Some(mut e) = engine("cull_f64") else { return };
    let (g, scene) = synthetic(16, 16, 2);
    let err = e
        .shade(
            &g,
            &scene,
            &ShadeOptions { cull_epsilon: 0.01, precision: Precision::F64, ..Default::default() },
        )
        .expect_err("culling in f64 should be refused");
    assert!(err.to_string().contains("f32"), "{err}");
}

/// A scene that uses every field the baked kernel bakes: 70 point lights (two chunks), one with a range
/// and its own falloff and colours, three directional lights and two spot lights (one with a range).
fn baked_scene() -> (vkphong::GBuffer, vkphong::Scene) {
    use vkphong::model::{Attenuation, DirectionalLight, Space, SpotLight};
    let (g, mut scene) = synthetic(96, 54, 70);
    if let Some(Light::Point(p)) = scene.lights.iter_mut().rev().find(|l| matches!(l, Light::Point(_))) {
        p.range = Some(2.5);
        p.attenuation = Attenuation { a: 0.0, b: 0.3, c: 0.5 };
        p.specular = DVec3::new(0.1, 0.2, 1.5);
    }
    for (d, c) in [(DVec3::new(0.4, -0.2, -1.0), 0.3), (DVec3::new(-0.5, 0.6, -0.8), 0.15)] {
        scene.lights.push(Light::Directional(DirectionalLight {
            direction: d,
            diffuse: DVec3::new(c, 0.8 * c, 0.5 * c),
            specular: DVec3::splat(2.0 * c),
            space: Space::World,
        }));
    }
    for (x, range) in [(-2.0, None), (2.5, Some(4.0))] {
        scene.lights.push(Light::Spot(SpotLight {
            position: DVec3::new(x, 0.5, 3.0),
            direction: DVec3::new(0.1, 0.0, -1.0),
            diffuse: DVec3::new(0.9, 0.6, 0.2),
            specular: DVec3::new(0.3, 0.5, 0.9),
            attenuation: Attenuation { a: 0.05, b: 0.1 * (x + 3.0), c: 1.0 },
            inner_cone: 0.3,
            outer_cone: 0.6,
            range,
            space: Space::World,
        }));
    }
    (g, scene)
}

#[test]
fn baked_lights_match_the_reference_and_follow_every_change_of_the_lights() {
    let Some(mut e) = engine("baked") else { return };
    let (g, scene) = baked_scene();
    let tol = 1.0 / 65536.0;
    let baked = ShadeOptions { light_data: LightData::Baked, ..Default::default() };
    let (a, _) = shade_and_check(&mut e, "baked", &g, &scene, &baked, tol);
    // The same values through the uniform buffers: the same arithmetic, so all but identical.
    let (u, _) = shade_and_check(&mut e, "uniform", &g, &scene, &ShadeOptions::default(), tol);
    let differ = |x: &[[f32; 4]], y: &[[f32; 4]]| max_abs_difference(x, y, 3);
    let d = differ(&a, &u);
    assert!(d < 1e-6, "baked and uniform kernels differ by {d}");
    // What each choice did: Auto bakes this two-chunk f32 scene, and gives the same image.
    for (light_data, bakes) in
        [(LightData::Baked, true), (LightData::Uniform, false), (LightData::Auto, true)]
    {
        let out = e.shade(&g, &scene, &ShadeOptions { light_data, ..Default::default() }).expect("shade");
        assert_eq!(out.baked_lights, bakes, "{light_data:?}");
        assert_eq!(differ(&out.pixels, if bakes { &a } else { &u }), 0.0, "{light_data:?}");
    }
    // Every light type changed in turn: each change must reach the image (a stale pipeline would still
    // show the old light, and the reference would catch it).
    let mut changed = scene.clone();
    let mut edits = 0;
    for l in changed.lights.iter_mut() {
        match l {
            Light::Point(p) if edits == 0 => {
                p.position += DVec3::new(1.5, -1.0, 0.5);
                p.diffuse = DVec3::new(2.0, 0.0, 0.0);
                p.specular = p.diffuse;
                edits += 1;
            }
            Light::Directional(d) if edits == 1 => {
                d.diffuse = DVec3::new(0.0, 0.9, 0.0);
                edits += 1;
            }
            Light::Spot(s) if edits == 2 => {
                s.outer_cone = 1.0;
                s.diffuse *= 3.0;
                edits += 1;
            }
            _ => {}
        }
    }
    assert_eq!(edits, 3);
    let (b, _) = shade_and_check(&mut e, "baked, lights changed", &g, &changed, &baked, tol);
    assert!(differ(&a, &b) > 0.01, "changing three lights did not change the baked image");
    // Blinn-Phong, and the general kernel (every term on) with baked lights.
    let mut blinn = scene.clone();
    blinn.specular = SpecularModel::BlinnPhong;
    shade_and_check(&mut e, "baked, Blinn-Phong", &g, &blinn, &baked, tol);
    let general = ShadeOptions { specialize: false, ..baked };
    shade_and_check(&mut e, "baked, general kernel", &g, &scene, &general, tol);
    // The general kernel keeps the scene's specular model (it once shaded every scene as Phong).
    shade_and_check(&mut e, "baked, general kernel, Blinn-Phong", &g, &blinn, &general, tol);
    // The first scene again: its pipelines are still there and still right.
    let (c, _) = shade_and_check(&mut e, "baked, first lights again", &g, &scene, &baked, tol);
    assert_eq!(differ(&a, &c), 0.0);
}

#[test]
fn baked_lights_refuse_what_they_cannot_bake() {
    use vkphong::shade::{Epsilon, LightBudget, LightingPass, LightingPassDesc};
    let Some(e) = engine("baked_refusals") else { return };
    let cases = [
        (LightingPassDesc { precision: Precision::F64, ..Default::default() }, "f32"),
        (LightingPassDesc { cull: Some(Epsilon(0.01)), ..Default::default() }, "culling"),
        (
            LightingPassDesc {
                light_budget: Some(LightBudget { points: 8, dirs: 1, spots: 0 }),
                ..Default::default()
            },
            "budget",
        ),
    ];
    for (desc, word) in cases {
        let desc = LightingPassDesc { bake_lights: true, pipeline_cache_on_disk: false, ..desc };
        match LightingPass::new(e.device(), desc) {
            Ok(_) => panic!("{desc:?} was accepted"),
            Err(err) => assert!(err.to_string().contains(word), "{desc:?}: {err}"),
        }
    }
}

#[test]
fn every_baked_light_slot_reaches_the_image() {
    use vkphong::model::{Attenuation, SpotLight};
    let Some(mut e) = engine("baked_slots") else { return };
    // One full chunk: 64 point, 16 directional and 16 spot lights, every one with values of its own, so
    // that a wrong constant id in any slot shows against the reference.
    let (g, mut scene) =
        (vkphong::synthetic::gbuffer(96, 54), vkphong::synthetic::scene(64, 16, 96.0 / 54.0));
    for k in 0..16 {
        let t = k as f64 / 16.0;
        scene.lights.push(Light::Spot(SpotLight {
            position: DVec3::new(-3.0 + 6.0 * t, 1.0 - t, 2.0 + t),
            direction: DVec3::new(0.2 - 0.4 * t, 0.1, -1.0),
            diffuse: DVec3::new(0.2 + t, 0.5, 1.0 - 0.5 * t) * 0.3,
            specular: DVec3::new(0.1, 0.3 * t, 0.2),
            attenuation: Attenuation { a: 0.02 * t, b: 0.1, c: 1.0 + t },
            inner_cone: 0.2 + 0.02 * k as f64,
            outer_cone: 0.5 + 0.03 * k as f64,
            range: (k % 3 == 0).then_some(3.0 + t),
            space: vkphong::model::Space::World,
        }));
    }
    let plan = vkphong::shade::ChunkPlan::for_scene(&scene);
    assert_eq!(plan.chunks.len(), 1);
    let c = &plan.chunks[0];
    assert_eq!((c.points.len(), c.dirs.len(), c.spots.len()), (64, 16, 16));
    let tol = 1.0 / 65536.0;
    let baked = ShadeOptions { light_data: LightData::Baked, ..Default::default() };
    let (a, _) = shade_and_check(&mut e, "every slot baked", &g, &scene, &baked, tol);
    // Each slot's light matters: without the last spot light the image changes.
    let mut fewer = scene.clone();
    fewer.lights.pop();
    let (b, _) = shade_and_check(&mut e, "last spot left out", &g, &fewer, &baked, tol);
    assert!(a.iter().zip(&b).any(|(x, y)| (x[0] - y[0]).abs() > 1e-4), "the last spot light shows nowhere");
    // Compensated sums and the other buffer encodings with baked lights: the same as with uniform reads.
    for (name, opts) in [
        ("compensated", ShadeOptions { compensated: true, ..Default::default() }),
        ("f16-normal", ShadeOptions { encoding: BufferEncoding::F16Normal, ..Default::default() }),
        ("oct-normal", ShadeOptions { encoding: BufferEncoding::OctNormal, ..Default::default() }),
    ] {
        let u = e.shade(&g, &scene, &opts).expect("uniform");
        let k = e.shade(&g, &scene, &ShadeOptions { light_data: LightData::Baked, ..opts }).expect("baked");
        assert!(k.baked_lights && !u.baked_lights);
        let d = max_abs_difference(&u.pixels, &k.pixels, 4);
        assert!(d < 1e-6, "{name}: baked and uniform differ by {d}");
    }
    assert_no_validation_messages(e.device());
}

/// The synthetic terrain with the material index set to (column * 8 / width) and `shininess[k]` for
/// material k: every slot of a baked table of up to 8 reaches some pixels.
fn striped(shininess: &[f64]) -> (vkphong::GBuffer, vkphong::Scene) {
    let (mut g, mut scene) = synthetic(96, 54, 6);
    let n = shininess.len();
    for (i, m) in g.material.iter_mut().enumerate() {
        *m = ((i % 96) * n / 96) as u32;
    }
    scene.materials = shininess
        .iter()
        .enumerate()
        .map(|(k, &s)| vkphong::model::Material {
            name: None,
            ka: DVec3::new(0.1, 0.05 * k as f64, 0.02),
            kd: DVec3::new(0.9 - 0.1 * k as f64, 0.2 + 0.05 * k as f64, 0.5),
            ks: DVec3::new(0.3, 0.4, 0.1 + 0.1 * k as f64),
            shininess: s,
        })
        .collect();
    (g, scene)
}

#[test]
fn baked_materials_match_the_reference_and_follow_every_change_of_the_table() {
    use vkphong::shade::MaterialData;
    let Some(mut e) = engine("baked_materials") else { return };
    let tol = 1.0 / 65536.0;
    let baked = ShadeOptions { material_data: MaterialData::Baked, ..Default::default() };
    // The f32 bound (docs/numerics.md): 2^-16 plus alpha 2^-22, since a direction's rounding moves
    // x^alpha by about alpha times as much, whichever way the power is computed.
    let bound = |shininess: &[f64]| tol + shininess.iter().fold(1.0f64, |a, &s| a.max(s)) * 2f64.powi(-22);
    // (shininess per material, whether x^alpha is computed by squaring, whether to run the other
    // kernels too: each pipeline compiles, so only where the power's path is new)
    let tables: [(&[f64], bool, bool); 9] = [
        (&[8.0, 32.0, 64.0, 128.0], false, true), // seven squarings: exp2/log2
        (&[0.0, 1.0, 3.0, 40.0], true, true),
        (&[2.0, 4.0, 8.0, 16.0, 32.0, 0.0], true, false),
        (&[0.0, 1.0, 2.0, 3.0, 5.0, 100.0, 1000.0, 10000.0], false, false), // 13 squarings: exp2/log2
        (&[16.0], true, false),
        (&[0.0, 1.0, 10000.0], false, false),
        (&[8.5, 32.0], false, true), // a fraction: exp2/log2, with the table baked
        (&[127.0, 119.0, 111.0, 95.0], false, false), // squaring would cost more
        (&[20000.0, 2.0, 0.5], false, false),
    ];
    for (shininess, squaring, others) in tables {
        let (g, scene) = striped(shininess);
        let name = format!("baked {shininess:?}");
        let tol = bound(shininess);
        let (a, _) = shade_and_check(&mut e, &name, &g, &scene, &baked, tol);
        let out = e.shade(&g, &scene, &baked).expect("shade");
        assert_eq!(out.baked_materials, Some(squaring), "{name}");
        // The table read per pixel: the same values, so the same image up to the power's rounding
        // (exactly the same arithmetic where the power is exp2/log2 in both).
        let (t, _) = shade_and_check(&mut e, "table", &g, &scene, &ShadeOptions::default(), tol);
        let d = max_rel_difference(&a, &t, 3);
        println!("{name}: baked and table kernels differ by {d:e}");
        assert!(
            d < if squaring { 2f32.powi(-16) } else { 1e-6 },
            "{name}: baked and table kernels differ by {d}"
        );
        if !others {
            continue;
        }
        // Blinn-Phong, baked lights, the fast power and a culled kernel with baked materials too.
        let mut blinn = scene.clone();
        blinn.specular = vkphong::SpecularModel::BlinnPhong;
        shade_and_check(&mut e, &format!("{name}, Blinn-Phong"), &g, &blinn, &baked, tol);
        let both = ShadeOptions { light_data: LightData::Baked, ..baked };
        shade_and_check(&mut e, &format!("{name}, baked lights"), &g, &scene, &both, tol);
        let fast = ShadeOptions { accuracy: SpecularAccuracy::Fast, ..baked };
        let fast_tol = 2f64.powi(-16) + 128.0 * 2f64.powi(-17);
        if shininess.iter().all(|&s| s <= 128.0) {
            let out = e.shade(&g, &scene, &fast).expect("fast");
            assert_eq!(out.baked_materials, Some(false), "the fast power never squares");
            shade_and_check(&mut e, &format!("{name}, fast"), &g, &scene, &fast, fast_tol);
        }
        let culled = ShadeOptions { cull_epsilon: 1e-30, cull_always: true, ..baked };
        let out = e.shade(&g, &scene, &culled).expect("culled");
        assert_eq!(out.culling.map(|c| c.1), Some(true), "{name}: the culling kernel ran");
        shade_and_check(&mut e, &format!("{name}, culled"), &g, &scene, &culled, tol);
    }
    // A bright light on purely specular materials, where x^alpha is tiny over most of the image: the
    // squared power keeps its error relative to the result (an error absolute in x^alpha, times
    // ks is att of about 10^3 here, would exceed the bar wherever the image is dark).
    let (g, mut bright) = striped(&[16.0, 40.0]);
    for m in &mut bright.materials {
        m.ka = DVec3::ZERO;
        m.kd = DVec3::ZERO;
        m.ks = DVec3::ONE;
    }
    bright.ambient = DVec3::ZERO;
    bright.lights.retain(|l| matches!(l, Light::Point(_)));
    for l in &mut bright.lights {
        if let Light::Point(p) = l {
            p.diffuse *= 2000.0;
            p.specular = p.diffuse;
        }
    }
    let out = e.shade(&g, &bright, &baked).expect("bright");
    assert_eq!(out.baked_materials, Some(true));
    shade_and_check(&mut e, "bright specular, baked", &g, &bright, &baked, bound(&[40.0]));
    // At most two lights (FEW_LIGHTS), one light's dependency chain decides: integer shininess values
    // up to 8 squarings (below 512) are squared whatever the operations, past that exp2/log2. Each
    // against the reference, with one point light and with one directional light.
    let few: [(&[f64], bool); 4] = [
        (&[3.0, 100.0, 255.0, 511.0], true),
        (&[8.0, 32.0, 64.0, 128.0], true), // the bench's table: exp2/log2 with more lights (above)
        (&[512.0, 2.0], false),
        (&[100.5, 2.0], false),
    ];
    for (shininess, squaring) in few {
        let (g, mut scene) = striped(shininess);
        for kind in ["point", "directional"] {
            let mut one = scene.clone();
            let keep = one.lights.iter().position(|l| match kind {
                "point" => matches!(l, Light::Point(_)),
                _ => matches!(l, Light::Directional(_)),
            });
            one.lights = vec![one.lights[keep.expect("a light of the kind")].clone()];
            let name = format!("one {kind} light, baked {shininess:?}");
            let out = e.shade(&g, &one, &baked).expect("shade");
            assert_eq!(out.baked_materials, Some(squaring), "{name}");
            shade_and_check(&mut e, &name, &g, &one, &baked, bound(shininess));
        }
        // The squared power is flushed below 2^-60 as exp2's results are, so att x spec stays a
        // normal number: with kd = ka = 0, ks = 1 and a directional light of colour 1 (att = 1) the
        // output is the power itself, and never lies in (0, 2^-60).
        scene.ambient = DVec3::ZERO;
        for m in &mut scene.materials {
            (m.ka, m.kd, m.ks) = (DVec3::ZERO, DVec3::ZERO, DVec3::ONE);
        }
        scene.lights.retain(|l| matches!(l, Light::Directional(_)));
        scene.lights.truncate(1);
        for l in &mut scene.lights {
            if let Light::Directional(d) = l {
                (d.diffuse, d.specular) = (DVec3::ONE, DVec3::ONE);
            }
        }
        let out = e.shade(&g, &scene, &baked).expect("shade");
        assert_eq!(out.baked_materials, Some(squaring));
        let tiny =
            out.pixels.iter().flat_map(|p| &p[..3]).filter(|&&v| v > 0.0 && v < 2f32.powi(-60)).count();
        assert_eq!(tiny, 0, "{shininess:?}: {tiny} powers below 2^-60 were not flushed");
    }
    // Every material of a full table reaches its own pixels: changing material 7 changes only the
    // last eighth of the columns, and the new image is still right.
    let (g, scene) = striped(&[8.0, 16.0, 24.0, 32.0, 40.0, 48.0, 56.0, 64.0]);
    let (a, _) = shade_and_check(&mut e, "eight", &g, &scene, &baked, tol);
    for k in 0..8 {
        let mut changed = scene.clone();
        changed.materials[k].ka = DVec3::splat(0.5);
        changed.materials[k].kd = DVec3::new(0.0, 1.0, 0.0);
        changed.materials[k].shininess = 4.0;
        let (b, _) = shade_and_check(&mut e, &format!("material {k} changed"), &g, &changed, &baked, tol);
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            let mine = g.material[i] as usize == k && x[3] != 0.0;
            let d = (0..3).map(|c| (x[c] - y[c]).abs()).fold(0.0, f32::max);
            assert_eq!(d > 1e-3, mine, "material {k}, pixel {i}: difference {d}");
        }
    }
    // Nine materials: Baked refuses, Auto and LightingPassDesc::bake_materials read the table.
    let (g, nine) = striped(&[8.0; 9]);
    let err = e.shade(&g, &nine, &baked).expect_err("nine materials baked");
    assert!(err.to_string().contains("1 to 8"), "{err}");
    let auto = ShadeOptions { material_data: MaterialData::Auto, ..Default::default() };
    let out = e.shade(&g, &nine, &auto).expect("auto");
    assert_eq!(out.baked_materials, None);
    shade_and_check(&mut e, "nine, auto", &g, &nine, &auto, tol);
    // f16 and f64: Baked refuses, Auto does not bake.
    for p in [Precision::F16, Precision::F64] {
        let (g, scene) = striped(&[8.0, 32.0]);
        let err = e.shade(&g, &scene, &ShadeOptions { precision: p, ..baked }).expect_err("not f32");
        assert!(err.to_string().contains("f32"), "{err}");
        let out = e.shade(&g, &scene, &ShadeOptions { precision: p, ..auto }).expect("auto");
        assert_eq!(out.baked_materials, None, "{}", p.name());
    }
    assert_no_validation_messages(e.device());
}

/// The squared power is the code that runs where `baked_materials` says so. Both ways of computing
/// x^alpha flush results below 2^-60 and are accurate to a few ulp, so they are told apart by their
/// rounding: over a striped image, the squared kernel differs from the table's kernel (exp2/log2) in
/// some pixels' last bits, within the bar, while a baked table whose power is exp2/log2 (shininess
/// values that are not integers) computes exactly what the table's kernel computes.
#[test]
fn the_squared_power_is_the_code_that_ran() {
    use vkphong::shade::MaterialData;
    let Some(mut e) = engine("squared_power") else { return };
    let baked = ShadeOptions { material_data: MaterialData::Baked, ..Default::default() };
    let mut differences = Vec::new();
    for (shininess, squaring) in [(&[9.0, 37.0][..], true), (&[9.5, 37.5][..], false)] {
        let (g, mut scene) = striped(shininess);
        scene.lights.truncate(1);
        let b = e.shade(&g, &scene, &baked).expect("baked");
        assert_eq!(b.baked_materials, Some(squaring), "{shininess:?}");
        let t = e.shade(&g, &scene, &ShadeOptions::default()).expect("table");
        assert_eq!(t.baked_materials, None);
        let differ = b.pixels.iter().zip(&t.pixels).filter(|(x, y)| x != y).count();
        let d = max_rel_difference(&b.pixels, &t.pixels, 3);
        println!("{shininess:?}: {differ} of {} pixels differ, by at most {d:e}", b.pixels.len());
        assert!(d <= 2f32.powi(-16), "{shininess:?}: {d}");
        differences.push(differ);
    }
    assert!(differences[0] > 0, "the squared kernel computed what exp2/log2 computes: {differences:?}");
    assert_eq!(
        differences[1], 0,
        "a baked table with exp2/log2 computes what the table does: {differences:?}"
    );
    assert_no_validation_messages(e.device());
}
