//! Shared helpers of the integration tests: a validated Vulkan device, image comparison with
//! diagnostic output, and small scene builders.
#![allow(dead_code)]

use std::sync::Arc;

use glam::DVec3;
use vkphong::gpu::{Device, DeviceOptions};
use vkphong::metrics::{self, ErrorStats};
use vkphong::model::{Attenuation, DirectionalLight, Light, Material, PointLight, Space};
use vkphong::{Engine, GBuffer, Scene, ShadeOptions, SpecularModel};

/// Device options of every GPU test: validation and synchronization validation on.
pub fn options() -> DeviceOptions {
    DeviceOptions {
        selector: None,
        validation: Some(true),
        synchronization_validation: true,
        force_staging: false,
    }
}

/// A validated device, or `None` (after printing `SKIPPED: reason`) when there is none and
/// `VKPHONG_REQUIRE_GPU` is not 1. With `VKPHONG_REQUIRE_GPU=1` (CI) a missing device fails the test.
pub fn device(test: &str) -> Option<Arc<Device>> {
    match Device::new(&options()) {
        Ok(d) => Some(d),
        Err(e) => {
            if std::env::var("VKPHONG_REQUIRE_GPU").is_ok_and(|v| v == "1") {
                panic!("{test}: no Vulkan device with validation: {e}");
            }
            println!("SKIPPED: {test}: no Vulkan device with validation layers: {e}");
            None
        }
    }
}

/// An engine on a validated device (see [`device`]).
pub fn engine(test: &str) -> Option<Engine> {
    device(test).map(|d| Engine::with_device(d).expect("engine on a fresh device"))
}

/// Fails if the validation layer reported any warning or error.
pub fn assert_no_validation_messages(device: &Device) {
    let msgs = device.validation_messages();
    assert!(msgs.is_empty(), "{} validation message(s):\n{}", msgs.len(), msgs.join("\n"));
}

fn out_dir() -> std::path::PathBuf {
    let d = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("image-diffs");
    let _ = std::fs::create_dir_all(&d);
    d
}

/// Compares a GPU image with the reference. On failure writes `<name>-actual.png`,
/// `<name>-expected.png` and `<name>-diff.png` and prints the first differing pixels.
pub fn check_image(
    name: &str,
    width: u32,
    height: u32,
    actual: &[[f32; 4]],
    expected: &[[f64; 4]],
    tolerance: f64,
) -> ErrorStats {
    let stats = metrics::compare(actual, expected);
    println!(
        "{name}: max rel {:.3e} (tolerance {tolerance:.3e}), max abs {:.3e}, rmse {:.3e}, max ulp {:.1}, srgb8 differing {:.4}%, non-finite {}",
        stats.max_rel,
        stats.max_abs,
        stats.rmse,
        stats.max_ulp,
        stats.srgb8_diff_share * 100.0,
        stats.non_finite
    );
    if !stats.passes(tolerance) {
        let dir = out_dir();
        let exp: Vec<[f32; 4]> = expected.iter().map(|p| p.map(|v| v as f32)).collect();
        let diff: Vec<[f32; 4]> = actual
            .iter()
            .zip(expected)
            .map(|(a, e)| {
                let d = (0..3).map(|c| (a[c] as f64 - e[c]).abs() / e[c].abs().max(1.0)).fold(0.0, f64::max);
                let v = (d / tolerance).min(1.0) as f32;
                [v, v, v, 1.0]
            })
            .collect();
        let _ = vkphong::io::png::write(
            &dir.join(format!("{name}-actual.png")),
            width,
            height,
            actual,
            Default::default(),
        );
        let _ = vkphong::io::png::write(
            &dir.join(format!("{name}-expected.png")),
            width,
            height,
            &exp,
            Default::default(),
        );
        let _ = vkphong::io::png::write(
            &dir.join(format!("{name}-diff.png")),
            width,
            height,
            &diff,
            Default::default(),
        );
        let mut shown = 0;
        for (i, (a, e)) in actual.iter().zip(expected).enumerate() {
            let bad = (0..4).any(|c| {
                let av = a[c] as f64;
                !av.is_finite() || (av - e[c]).abs() / e[c].abs().max(1.0) > tolerance
            });
            if bad && shown < 8 {
                println!("  pixel ({}, {}): actual {a:?} expected {e:?}", i as u32 % width, i as u32 / width);
                shown += 1;
            }
        }
        panic!("{name}: image differs from the reference beyond {tolerance:e} (images in {})", dir.display());
    }
    stats
}

/// Shades `g` on the GPU and checks it against the reference.
pub fn shade_and_check(
    engine: &mut Engine,
    name: &str,
    g: &GBuffer,
    scene: &Scene,
    opts: &ShadeOptions,
    tolerance: f64,
) -> (Vec<[f32; 4]>, ErrorStats) {
    let out = engine.shade(g, scene, opts).unwrap_or_else(|e| panic!("{name}: shade failed: {e}"));
    let reference = vkphong::reference::shade(g, scene).expect("reference");
    let stats = check_image(name, g.width, g.height, &out.pixels, &reference, tolerance);
    assert_no_validation_messages(engine.device());
    (out.pixels, stats)
}

/// A 1x1 G-buffer holding one surface point.
pub fn one_pixel(p: [f32; 3], n: [f32; 3]) -> GBuffer {
    GBuffer { width: 1, height: 1, position: vec![p], normal: vec![n], material: vec![0] }
}

/// A scene with one material and the given lights.
pub fn scene(material: Material, lights: Vec<Light>, eye: DVec3) -> Scene {
    Scene {
        eye,
        ambient: DVec3::ZERO,
        specular: SpecularModel::Phong,
        materials: vec![material],
        lights,
        view_to_world: None,
    }
}

/// A grey material.
pub fn material(shininess: f64) -> Material {
    Material {
        name: None,
        ka: DVec3::new(0.1, 0.2, 0.3),
        kd: DVec3::new(0.5, 0.6, 0.7),
        ks: DVec3::new(0.3, 0.2, 0.1),
        shininess,
    }
}

/// A point light.
pub fn point(position: DVec3, diffuse: DVec3, specular: DVec3, attenuation: Attenuation) -> Light {
    Light::Point(PointLight { position, diffuse, specular, attenuation, range: None, space: Space::World })
}

/// A directional light.
pub fn directional(direction: DVec3, diffuse: DVec3, specular: DVec3) -> Light {
    Light::Directional(DirectionalLight { direction, diffuse, specular, space: Space::World })
}

/// The largest absolute difference between two images over their first `channels` channels.
pub fn max_abs_difference(a: &[[f32; 4]], b: &[[f32; 4]], channels: usize) -> f32 {
    a.iter().zip(b).flat_map(|(x, y)| (0..channels).map(move |c| (x[c] - y[c]).abs())).fold(0.0f32, f32::max)
}

/// The largest difference of the first `channels` channels relative to max(|b|, 1), the measure of
/// the f32 bar.
pub fn max_rel_difference(a: &[[f32; 4]], b: &[[f32; 4]], channels: usize) -> f32 {
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| (0..channels).map(move |c| (x[c] - y[c]).abs() / y[c].abs().max(1.0)))
        .fold(0.0f32, f32::max)
}
