//! Property tests over wide log-uniform ranges of every parameter (docs/numerics.md): every variant's
//! output is always finite, and inside the documented valid range each variant stays within its
//! documented bound of the f64 reference.

mod common;

use std::sync::Mutex;

use glam::DVec3;
use proptest::prelude::*;
use vkphong::model::{Attenuation, DirectionalLight, Light, Material, PointLight, Space};
use vkphong::shade::MaterialData;
use vkphong::{Engine, GBuffer, Precision, Scene, ShadeOptions, SpecularAccuracy, SpecularModel};

static ENGINE: Mutex<Option<Engine>> = Mutex::new(None);

fn log_uniform(lo: f64, hi: f64) -> impl Strategy<Value = f64> {
    (lo.log10()..hi.log10()).prop_map(|e| 10f64.powf(e))
}

fn unit() -> impl Strategy<Value = DVec3> {
    (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
        .prop_filter("not too short", |(x, y, z)| x * x + y * y + z * z > 0.01)
        .prop_map(|(x, y, z)| DVec3::new(x, y, z).normalize())
}

#[derive(Clone, Debug)]
struct Case {
    g: GBuffer,
    scene: Scene,
    max_shininess: f64,
}

prop_compose! {
    fn light()(dir in unit(), dist in log_uniform(1e-6, 1e18), a in log_uniform(1e-20, 1e20),
               b in log_uniform(1e-20, 1e20), c in log_uniform(1e-20, 1e20), zero in 0u8..8,
               color in log_uniform(1e-6, 1e6), point in proptest::bool::weighted(0.8)) -> Light {
        if point {
            // Any of a, b, c may also be exactly 0 (not all three).
            let att = Attenuation {
                a: if zero & 1 != 0 { 0.0 } else { a },
                b: if zero & 2 != 0 { 0.0 } else { b },
                c: if zero & 4 != 0 && zero != 7 { 0.0 } else { c },
            };
            Light::Point(PointLight { range: None, position: dir * dist, diffuse: DVec3::splat(color), specular: DVec3::splat(color), attenuation: att, space: Space::World })
        } else {
            Light::Directional(DirectionalLight { direction: dir, diffuse: DVec3::splat(color), specular: DVec3::splat(color), space: Space::World })
        }
    }
}

prop_compose! {
    fn case()(lights in proptest::collection::vec(light(), 4), shininess in log_uniform(1e-6, 1e6),
              zero_shininess in proptest::bool::weighted(0.1), normals in proptest::collection::vec((unit(), log_uniform(1e-30, 1e30)), 4),
              eye_dir in unit(), eye_dist in log_uniform(1e-3, 1e6), blinn in proptest::bool::ANY) -> Case {
        let normals = [0, 1, 2, 3].map(|i| (normals[i].0 * normals[i].1).as_vec3().to_array());
        let alpha = if zero_shininess { 0.0 } else { shininess };
        let model = if blinn { SpecularModel::BlinnPhong } else { SpecularModel::Phong };
        make_case(normals, eye_dir * eye_dist, model, alpha, lights)
    }
}

/// Four pixels in a row with these normals, one material of shininess `alpha`, and `lights`.
fn make_case(
    normals: [[f32; 3]; 4],
    eye: DVec3,
    model: SpecularModel,
    alpha: f64,
    lights: Vec<Light>,
) -> Case {
    let mut g = GBuffer::new(4, 1).expect("size");
    for (i, n) in normals.iter().enumerate() {
        g.position[i] = [i as f32 * 0.25 - 0.4, 0.1, 0.0];
        g.normal[i] = *n;
    }
    let scene = Scene {
        eye,
        ambient: DVec3::splat(0.01),
        specular: model,
        materials: vec![Material {
            name: None,
            ka: DVec3::splat(0.2),
            kd: DVec3::new(0.6, 0.3, 0.1),
            ks: DVec3::new(0.2, 0.4, 0.6),
            shininess: alpha,
        }],
        lights,
        view_to_world: None,
    };
    Case { g, scene, max_shininess: alpha }
}

/// The documented bounds (docs/numerics.md), relative to max(magnitude, 1): see
/// `vkphong::metrics::error_against_magnitude`.
fn bound(p: Precision, acc: SpecularAccuracy, alpha: f64) -> Option<f64> {
    let a = alpha.max(1.0);
    match (p, acc) {
        (Precision::F32, SpecularAccuracy::Accurate) => Some(2f64.powi(-16) + a * 2f64.powi(-22)),
        (Precision::F32, SpecularAccuracy::Fast) => Some(2f64.powi(-16) + a * 2f64.powi(-17)),
        (Precision::F64, _) => Some(1e-12 + a * 1e-15),
        (Precision::F16, _) => Some(2f64.powi(-8) + a * 2f64.powi(-9)),
        _ => None,
    }
}

fn cases() -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|c| c.parse().ok()).unwrap_or(48)
}

/// Runs `f` with the shared engine, or does nothing where `common::engine` has reported (and, in CI,
/// failed) the missing device.
fn with_engine(f: impl FnOnce(&mut Engine) -> Result<(), TestCaseError>) -> Result<(), TestCaseError> {
    let mut guard = ENGINE.lock().unwrap_or_else(|p| p.into_inner());
    if guard.is_none() {
        *guard = common::engine("properties");
    }
    guard.as_mut().map_or(Ok(()), f)
}

/// How close to grazing (|N.L|) a light may be before the variant's cosine error can put it on the
/// other side of N.L = 0: there the specular term, on only where N.L > 0, jumps by
/// ks is att max(-L.V, 0)^alpha (all of ks is att at alpha = 0), so no bound on the error holds
/// (docs/numerics.md, "Ill-conditioned beyond any precision").
fn grazing_limit(p: Precision) -> f64 {
    match p {
        Precision::F16 => 2f64.powi(-7),
        Precision::F32 => 2f64.powi(-20),
        Precision::F64 => 2f64.powi(-45),
    }
}

/// The reference with the pixels that have a light within `limit` of grazing marked uncovered, so
/// that the error measure leaves them out (their output must still be finite).
fn without_grazing(case: &Case, reference: &[[f64; 4]], limit: f64) -> Vec<[f64; 4]> {
    let scene = case.scene.resolved();
    reference
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let p = DVec3::from_array(case.g.position[i].map(f64::from));
            let n = DVec3::from_array(case.g.normal[i].map(f64::from)).normalize_or_zero();
            let grazes = scene.lights.iter().any(|l| {
                let to_light = match l {
                    Light::Point(pl) => (pl.position - p).normalize_or_zero(),
                    Light::Spot(sl) => (sl.position - p).normalize_or_zero(),
                    Light::Directional(dl) => -dl.direction.normalize(),
                    Light::Ambient(_) => return false,
                };
                n.dot(to_light).abs() < limit
            });
            if grazes {
                [0.0; 4]
            } else {
                *r
            }
        })
        .collect()
}

/// Every variant's output is finite; inside the valid range each one is within its bound.
fn check(e: &mut Engine, case: &Case) -> Result<(), TestCaseError> {
    let reference = vkphong::reference::shade(&case.g, &case.scene).expect("reference");
    let magnitude = vkphong::reference::magnitude(&case.g, &case.scene).expect("reference");
    // Inside the valid range: the true result is representable in f32 with margin, and the
    // specular power is not at the x^alpha cliff of alpha < 1 at R.V ~ 0 (see numerics.md).
    let representable = reference.iter().all(|p| p.iter().all(|v| v.abs() < 1e36));
    for (p, acc) in [
        (Precision::F32, SpecularAccuracy::Accurate),
        (Precision::F32, SpecularAccuracy::Fast),
        (Precision::F32, SpecularAccuracy::Schlick),
        (Precision::F64, SpecularAccuracy::Accurate),
        (Precision::F16, SpecularAccuracy::Accurate),
    ] {
        let opts = ShadeOptions { precision: p, accuracy: acc, ..Default::default() };
        let out = e.shade(&case.g, &case.scene, &opts).expect("shade");
        for px in &out.pixels {
            prop_assert!(
                px.iter().all(|v| v.is_finite()),
                "{} {}: non-finite {:?}",
                p.name(),
                acc.name(),
                px
            );
        }
        let Some(b) = bound(p, acc, case.max_shininess) else { continue };
        if !representable || (case.max_shininess > 0.0 && case.max_shininess < 1.0) {
            continue;
        }
        let test: Vec<[f64; 4]> = out
            .pixels_f64
            .clone()
            .unwrap_or_else(|| out.pixels.iter().map(|q| q.map(|v| v as f64)).collect());
        let judged = without_grazing(case, &reference, grazing_limit(p));
        let worst = vkphong::metrics::error_against_magnitude(&test, &judged, &magnitude);
        prop_assert!(worst <= b, "{} {}: error {worst:e} > bound {b:e}", p.name(), acc.name());
    }
    // The material baked into the kernel, with the shininess rounded to an integer: x^alpha by
    // repeated squaring where that pays, exp2/log2 otherwise; either way within the f32 bound.
    let mut rounded = case.scene.clone();
    let alpha = case.max_shininess.round();
    rounded.materials[0].shininess = alpha;
    let opts = ShadeOptions { material_data: MaterialData::Baked, ..Default::default() };
    let out = e.shade(&case.g, &rounded, &opts).expect("shade baked materials");
    let squaring =
        vkphong::shade::integer_exponents(&rounded.materials, vkphong::shade::shaded_lights(&rounded))
            .is_some();
    prop_assert_eq!(out.baked_materials, Some(squaring));
    prop_assert!(out.pixels.iter().all(|px| px.iter().all(|v| v.is_finite())), "baked: non-finite");
    let reference_r = vkphong::reference::shade(&case.g, &rounded).expect("reference");
    if reference_r.iter().all(|p| p.iter().all(|v| v.abs() < 1e36)) {
        let magnitude_r = vkphong::reference::magnitude(&case.g, &rounded).expect("reference");
        let b = bound(Precision::F32, SpecularAccuracy::Accurate, alpha).unwrap_or(0.0);
        let rounded_case = Case { g: case.g.clone(), scene: rounded.clone(), max_shininess: alpha };
        let judged = without_grazing(&rounded_case, &reference_r, grazing_limit(Precision::F32));
        let test: Vec<[f64; 4]> = out.pixels.iter().map(|q| q.map(|v| v as f64)).collect();
        let worst = vkphong::metrics::error_against_magnitude(&test, &judged, &magnitude_r);
        prop_assert!(
            worst <= b,
            "baked materials, alpha {alpha} (squaring {squaring}): error {worst:e} > bound {b:e}"
        );
    }
    // Culling at E, dropping the culled lights and estimating them: finite, and within E per point
    // light of the reference plus the f32 bound.
    let eps = 1.0 / 1024.0;
    let points = case.scene.lights.iter().filter(|l| matches!(l, Light::Point(_))).count() as f64;
    let b = bound(Precision::F32, SpecularAccuracy::Accurate, case.max_shininess).unwrap_or(0.0);
    let judged = without_grazing(case, &reference, grazing_limit(Precision::F32));
    let tails: &[bool] =
        if e.device().info().features.shared_float32_atomic_add { &[false, true] } else { &[false] };
    for &tail in tails {
        let opts =
            ShadeOptions { cull_epsilon: eps, cull_always: true, cull_tail: tail, ..Default::default() };
        let out = e.shade(&case.g, &case.scene, &opts).expect("shade culled");
        for (i, px) in out.pixels.iter().enumerate() {
            prop_assert!(px.iter().all(|v| v.is_finite()), "cull tail {tail}: non-finite {:?}", px);
            if !representable || (case.max_shininess > 0.0 && case.max_shininess < 1.0) {
                continue;
            }
            if judged[i][3] == 0.0 {
                continue; // background, or a grazing pixel outside the bound (see `without_grazing`)
            }
            for c in 0..3 {
                let (r, m) = (judged[i][c], magnitude[i][c]);
                let err = (px[c] as f64 - r).abs();
                let allowed = eps * points + b * m.max(r.abs()).max(1.0);
                prop_assert!(err <= allowed, "cull tail {tail}: error {err:e} > {allowed:e} at pixel {i}");
            }
        }
    }
    common::assert_no_validation_messages(e.device());
    Ok(())
}

proptest! {
    // 48 random cases per run (PROPTEST_CASES overrides it for longer local runs); a failure prints
    // its minimal case, which then becomes a named test below.
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]
    #[test]
    fn every_variant_is_finite_and_bounded(case in case()) {
        with_engine(|e| check(e, &case))?;
    }
}

fn directional(direction: DVec3, color: f64) -> Light {
    common::directional(direction, DVec3::splat(color), DVec3::splat(color))
}

/// The minimal case of a CI failure (f16: error 7.4e-3 against the bound 5.9e-3 when measured relative
/// to the result): a light of 6.7e5 at N.L = 0.049 dominates pixel 2. f16's cosine has an error of
/// ~2^-11 of 1, which is 0.9% of 0.049; relative to the pixel's magnitude it is inside the bound.
#[test]
fn a_bright_light_at_grazing_incidence_is_within_the_bound() {
    let case = make_case(
        [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.839_836_66, 0.542_839_17], [0.0, 0.0, -1.0]],
        DVec3::new(0.0, 0.0, 0.007_589_107_037_071_182),
        SpecularModel::BlinnPhong,
        1.0,
        vec![
            directional(DVec3::Z, 1.0),
            directional(-DVec3::Z, 1.0),
            directional(
                DVec3::new(0.205_929_912_875_186_08, -0.571_446_187_592_161, 0.794_381_599_528_591_2),
                670_006.077_813_571,
            ),
            directional(-DVec3::Z, 1.0),
        ],
    );
    with_engine(|e| check(e, &case)).unwrap_or_else(|err| panic!("{err}"));
}

/// The minimal case of a long local run (100000 cases; f16: error 0.21 against the bound 5.9e-3):
/// shininess 0, where the specular term is ks is wherever N.L > 0, and a far point light at
/// N.L = -2e-3 on pixel 2. f16's cosine error puts the light on the lit side, and the whole specular
/// term appears. Such a pixel is outside the bound (see `grazing_limit`); the others must meet it, and
/// every output must be finite.
#[test]
fn a_light_at_grazing_incidence_with_shininess_zero_is_finite_and_the_rest_bounded() {
    let case = make_case(
        [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.657_320_14, -0.233_936_44, -0.716_382_56], [0.0, 1.0, 0.0]],
        DVec3::new(0.0, 0.0, -1.0),
        SpecularModel::Phong,
        0.0,
        vec![
            directional(-DVec3::Z, 1.0),
            directional(-DVec3::Z, 1.0),
            Light::Point(PointLight {
                range: None,
                position: DVec3::new(-15_921.531_021_954_346, 61_889.403_302_245_25, -34_825.999_949_516_72),
                diffuse: DVec3::ONE,
                specular: DVec3::ONE,
                attenuation: Attenuation { a: 0.0, b: 0.0, c: 1.0 },
                space: Space::World,
            }),
            directional(DVec3::Z, 1.0),
        ],
    );
    // The case is what the test says: pixel 2 grazes within f16's limit (and pixel 3, whose normal is
    // +y, has N.L = 0 exactly for the two lights along z); pixels 0 and 1 are judged.
    let reference = vkphong::reference::shade(&case.g, &case.scene).expect("reference");
    let judged = without_grazing(&case, &reference, grazing_limit(Precision::F16));
    assert_eq!(judged.iter().map(|r| r[3]).collect::<Vec<_>>(), [1.0, 1.0, 0.0, 0.0]);
    with_engine(|e| check(e, &case)).unwrap_or_else(|err| panic!("{err}"));
}
