//! Numerical stability at the extremes (docs/numerics.md), as one table-driven test on lavapipe with
//! validation on. Every row runs in every variant; every variant must return finite output everywhere,
//! and each variant must stay within its documented bound of the f64 reference. The test prints the
//! measured error next to the bound for every row and variant.

mod common;

use common::*;
use glam::DVec3;
use vkphong::model::{Attenuation, Light, Material, PointLight, Space};
use vkphong::shade::{LightData, MaterialData};
use vkphong::{Engine, GBuffer, Precision, Scene, ShadeOptions, SpecularAccuracy, SpecularModel};

/// How a row is judged.
#[derive(Clone, Copy, Debug)]
enum Expect {
    /// Within the variant's bound for a well-conditioned input.
    WellConditioned,
    /// Within the variant's bound for shininess `alpha` (the error of x^alpha grows with alpha).
    Shininess(f64),
    /// Every pixel is background: exactly 0 with coverage 0.
    Background,
    /// Ill-conditioned beyond any precision: only finite output is required. x^alpha with alpha < 1 at
    /// x = R.V ~ 0 jumps from 0 (x = 0) to ~1 (x = 1e-17): the sign of a rounding error decides.
    Finite,
}

struct Case {
    name: String,
    g: GBuffer,
    scene: Scene,
    expect: Expect,
}

fn mat(shininess: f64) -> Material {
    Material {
        name: None,
        ka: DVec3::splat(0.05),
        kd: DVec3::new(0.6, 0.5, 0.4),
        ks: DVec3::new(0.4, 0.5, 0.6),
        shininess,
    }
}

fn one(p: DVec3, n: DVec3) -> GBuffer {
    one_pixel(p.as_vec3().to_array(), n.as_vec3().to_array())
}

fn scene1(m: Material, lights: Vec<Light>, eye: DVec3, model: SpecularModel) -> Scene {
    Scene {
        eye,
        ambient: DVec3::splat(0.1),
        specular: model,
        materials: vec![m],
        lights,
        view_to_world: None,
    }
}

fn point_at(p: DVec3, color: f64, att: Attenuation) -> Light {
    Light::Point(PointLight {
        range: None,
        position: p,
        diffuse: DVec3::splat(color),
        specular: DVec3::splat(color),
        attenuation: att,
        space: Space::World,
    })
}

/// The variants and their documented bounds (docs/numerics.md). The table holds every row to the
/// stricter measure, error relative to max(|ref|, 1), not max(magnitude, 1): its cases have no bright
/// light at grazing incidence, and issue 5's bar is stated over max(|ref|, 1).
fn bound(p: Precision, acc: SpecularAccuracy, e: Expect) -> f64 {
    let alpha = match e {
        Expect::Shininess(a) => a,
        _ => 1.0,
    };
    let a = alpha.max(1.0);
    match (p, acc) {
        (Precision::F32, SpecularAccuracy::Accurate) => 2f64.powi(-16) + a * 2f64.powi(-22),
        (Precision::F32, SpecularAccuracy::Fast) => 2f64.powi(-16) + a * 2f64.powi(-17),
        (Precision::F64, _) => 1e-12 + a * 1e-15,
        (Precision::F16, _) => 2f64.powi(-8) + a * 2f64.powi(-9),
        (_, SpecularAccuracy::Schlick) => f64::INFINITY, // an approximation: finiteness only
    }
    .min(1.0)
}

fn cases() -> Vec<Case> {
    let mut v = Vec::new();
    let o = DVec3::ZERO;
    let z = DVec3::Z;
    // --- shininess: alpha x base (R.V exactly 0, exactly 1, and 1 - 2^-24) --------------------------
    let l_dir = DVec3::new(0.6, 0.0, 0.8); // unit vector to the light
    let r = DVec3::new(-0.6, 0.0, 0.8); // its mirror direction about +Z
    let perp = DVec3::new(0.8, 0.0, 0.6); // r . perp = 0
    let phi = (2.0f64 * 2f64.powi(-24)).sqrt(); // cos(phi) = 1 - 2^-24
    let near = (r * phi.cos() + DVec3::new(0.0, 1.0, 0.0) * phi.sin()).normalize();
    // (1e9 and 1e12: a base rounded above 1 made the fast power overflow to 3.4e38 there.)
    for alpha in [0.0, 1e-6, 1.0, 128.0, 1e4, 1e6, 1e9, 1e12] {
        for (base, vdir) in [("0", perp), ("1", r), ("1-2^-24", near)] {
            let light = Light::Directional(vkphong::model::DirectionalLight {
                direction: -l_dir,
                diffuse: DVec3::splat(0.7),
                specular: DVec3::ONE,
                space: Space::World,
            });
            let expect = if alpha > 128.0 {
                Expect::Shininess(alpha)
            } else if alpha > 0.0 && alpha < 1.0 && base == "0" {
                Expect::Finite
            } else {
                Expect::WellConditioned
            };
            v.push(Case {
                name: format!("shininess {alpha:e}, R.V = {base}"),
                g: one(o, z),
                scene: scene1(mat(alpha), vec![light], vdir * 10.0, SpecularModel::Phong),
                expect,
            });
        }
    }
    // At each of 256 points the normal is the half vector (rounded to f32), so R.V and N.H are 1 to
    // within rounding, and above 1 at some pixels, which (fast power) must not make x^alpha exceed 1.
    let (eye, lp) = (DVec3::new(0.0, -4.0, 3.0), DVec3::new(0.0, 4.0, 3.0));
    for (alpha, model) in
        [(1e4, SpecularModel::Phong), (1e12, SpecularModel::Phong), (1e12, SpecularModel::BlinnPhong)]
    {
        let mut g = GBuffer::new(16, 16).expect("size");
        for i in 0..256 {
            let p = DVec3::new((i % 16) as f64 - 7.5, (i / 16) as f64 - 7.5, 0.0) * 0.01;
            let h = ((lp - p).normalize() + (eye - p).normalize()).normalize();
            g.position[i] = p.as_vec3().to_array();
            g.normal[i] = h.as_vec3().to_array();
        }
        let what = if model == SpecularModel::Phong { "R.V" } else { "N.H" };
        v.push(Case {
            name: format!("shininess {alpha:e}, {what} = 1 (rounded)"),
            g,
            scene: scene1(mat(alpha), vec![point_at(lp, 1.0, Attenuation::NONE)], eye, model),
            expect: Expect::Shininess(alpha),
        });
    }
    // Bright lights at tiny attenuation: att = 1/den is far below the flush limit (2^-60) but
    // att x colour is about 1, so nothing may be flushed (a light was once dropped whole here).
    for (name, att, color) in [
        ("a, b = 1e30", Attenuation { a: 1e30, b: 1e30, c: 0.0 }, 1e30),
        ("c = 1e20", Attenuation { a: 0.0, b: 0.0, c: 1e20 }, 1e20),
        ("c = 1e38", Attenuation { a: 0.0, b: 0.0, c: 1e38 }, 3e38),
    ] {
        v.push(Case {
            name: format!("colour {color:e}, attenuation {name}"),
            g: one(o, z),
            scene: scene1(
                mat(16.0),
                vec![point_at(DVec3::new(0.3, 0.0, 1.0), color, att)],
                DVec3::new(0.0, 0.0, 4.0),
                SpecularModel::Phong,
            ),
            expect: Expect::WellConditioned,
        });
    }
    // --- distance: a light straight above the point, every attenuation form --------------------------
    for d in [1e-6, 1e-3, 1e3, 1e6, 1e18] {
        for (name, att, color) in [
            ("constant", Attenuation { a: 0.0, b: 0.0, c: 1.0 }, 1.0),
            ("linear", Attenuation { a: 0.0, b: 1.0, c: 0.0 }, d),
            ("inverse square", Attenuation { a: 1.0, b: 0.0, c: 0.0 }, d * d),
            ("mixed", Attenuation { a: 0.05, b: 0.1, c: 1.0 }, 1.0),
        ] {
            v.push(Case {
                name: format!("distance {d:e}, {name}"),
                g: one(o, z),
                scene: scene1(
                    mat(32.0),
                    vec![point_at(DVec3::new(0.0, 0.0, d), color.min(1e30), att)],
                    DVec3::new(0.3, 0.0, 5.0),
                    SpecularModel::Phong,
                ),
                expect: Expect::WellConditioned,
            });
        }
    }
    // --- attenuation coefficients from 1e-20 to 1e20 (d = 1) -----------------------------------------
    for k in [1e-20, 1e-10, 1.0, 1e10, 1e20] {
        for (name, att) in [
            ("a", Attenuation { a: k, b: 0.0, c: 0.0 }),
            ("b", Attenuation { a: 0.0, b: k, c: 0.0 }),
            ("c", Attenuation { a: 0.0, b: 0.0, c: k }),
            ("a=b=c", Attenuation { a: k, b: k, c: k }),
        ] {
            v.push(Case {
                name: format!("coefficient {name} = {k:e}"),
                g: one(o, z),
                scene: scene1(
                    mat(16.0),
                    vec![point_at(DVec3::new(0.0, 0.6, 0.8), 1.0, att)],
                    DVec3::new(0.0, -3.0, 4.0),
                    SpecularModel::Phong,
                ),
                expect: Expect::WellConditioned,
            });
        }
    }
    // --- c = 0 with the light approaching the surface ------------------------------------------------
    for d in [1e-1, 1e-3, 1e-6, 1e-9] {
        v.push(Case {
            name: format!("inverse square, light at {d:e} above"),
            g: one(o, z),
            scene: scene1(
                mat(8.0),
                vec![point_at(DVec3::new(0.0, 0.0, d), 1.0, Attenuation::INVERSE_SQUARE)],
                DVec3::new(1.0, 0.0, 3.0),
                SpecularModel::Phong,
            ),
            expect: Expect::WellConditioned,
        });
    }
    // --- a light or the eye at the point: closer than 2^-63 (model::COINCIDENT) it lies at P -----------
    // (Between 2^-75 and 2^-63 the kernel once normalised by a denormal d^2 and got N.L > 1; below it
    // dropped the light that the reference lit.)
    for h in [2e-19, 1e-21, 7e-23, 3e-23, 1e-25] {
        v.push(Case {
            name: format!("light at {h:e} above, no attenuation"),
            g: one(o, z),
            scene: scene1(
                mat(8.0),
                vec![point_at(DVec3::new(0.0, 0.0, h), 1.0, Attenuation::NONE)],
                DVec3::new(1.0, 0.0, 3.0),
                SpecularModel::Phong,
            ),
            expect: Expect::WellConditioned,
        });
        v.push(Case {
            name: format!("eye at {h:e} above"),
            g: one(o, z),
            scene: scene1(
                mat(8.0),
                vec![point_at(DVec3::new(0.3, 0.0, 1.0), 1.0, Attenuation::NONE)],
                DVec3::new(0.0, 0.0, h),
                SpecularModel::Phong,
            ),
            expect: Expect::WellConditioned,
        });
    }
    // --- directions of any length: only their direction counts ---------------------------------------
    // ([1e200, 0, -1e200] once overflowed to a zero direction in both the kernels and the reference.)
    for k in [1e-300, 1e-30, 1e200, 1e300] {
        v.push(Case {
            name: format!("directional light, direction x {k:e}"),
            g: one(o, z),
            scene: scene1(
                mat(8.0),
                vec![Light::Directional(vkphong::model::DirectionalLight {
                    direction: DVec3::new(1.0, 0.0, -1.0) * k,
                    diffuse: DVec3::splat(0.7),
                    specular: DVec3::ONE,
                    space: Space::World,
                })],
                DVec3::new(-1.0, 0.0, 3.0),
                SpecularModel::Phong,
            ),
            expect: Expect::WellConditioned,
        });
    }
    // --- spot cones, narrow and with narrow blends: 32 pixels across the cone --------------------------
    // (The falloff once took cos - cos_outer in f32, which cancels near the axis: an outer angle of 0.1
    // gave 2.3e-5, a blend from 0.29 to 0.3 6.2e-5.)
    for (inner, outer) in [(0.0, 0.02), (0.0, 0.1), (0.29, 0.3), (0.2, 0.3), (0.0, 1.2)] {
        let mut g = GBuffer::new(32, 1).expect("gbuffer");
        for (i, (p, n)) in g.position.iter_mut().zip(&mut g.normal).enumerate() {
            let angle = outer * 1.2 * i as f64 / 31.0; // to 20% beyond the outer cone
            *p = [angle.tan() as f32, 0.0, 0.0];
            *n = [0.0, 0.0, 1.0];
        }
        v.push(Case {
            name: format!("spot cone {inner} to {outer} rad"),
            g,
            scene: scene1(
                mat(8.0),
                vec![Light::Spot(vkphong::model::SpotLight {
                    position: DVec3::new(0.0, 0.0, 1.0),
                    direction: DVec3::new(0.0, 0.0, -1.0),
                    diffuse: DVec3::splat(0.8),
                    specular: DVec3::splat(0.8),
                    attenuation: Attenuation::NONE,
                    inner_cone: inner,
                    outer_cone: outer,
                    range: None,
                    space: Space::World,
                })],
                DVec3::new(0.3, 0.0, 2.0),
                SpecularModel::Phong,
            ),
            expect: Expect::WellConditioned,
        });
    }
    // Oblique axes: f32's rounding of each component of L (about 6e-8 rad of direction) is what is
    // left, against the cone's width.
    for outer in [0.02, 0.1] {
        let axis = DVec3::new(1.0, 2.0, -3.0).normalize();
        let spot = DVec3::new(0.3, -0.2, 1.0);
        let u = axis.cross(DVec3::X).normalize();
        let mut g = GBuffer::new(32, 1).expect("gbuffer");
        for (i, (p, n)) in g.position.iter_mut().zip(&mut g.normal).enumerate() {
            let angle = outer * 1.2 * i as f64 / 31.0;
            let d = axis * angle.cos() + u * angle.sin();
            *p = (spot + d * 1.5).as_vec3().to_array();
            *n = (-axis).as_vec3().to_array();
        }
        v.push(Case {
            name: format!("spot cone 0 to {outer} rad, oblique axis"),
            g,
            scene: scene1(
                mat(8.0),
                vec![Light::Spot(vkphong::model::SpotLight {
                    position: spot,
                    direction: axis,
                    diffuse: DVec3::splat(0.8),
                    specular: DVec3::splat(0.8),
                    attenuation: Attenuation::NONE,
                    inner_cone: 0.0,
                    outer_cone: outer,
                    range: None,
                    space: Space::World,
                })],
                spot - axis * 0.5 + u * 0.2,
                SpecularModel::Phong,
            ),
            expect: Expect::WellConditioned,
        });
    }
    // --- normals of extreme length, and zero ----------------------------------------------------------
    for len in [1e-30, 1e-20, 1.0, 1e20, 1e30] {
        let n = DVec3::new(0.2, -0.3, 1.0).normalize() * len;
        v.push(Case {
            name: format!("normal length {len:e}"),
            g: one(o, n),
            scene: scene1(
                mat(32.0),
                vec![point_at(DVec3::new(1.0, 1.0, 2.0), 1.0, Attenuation::NONE)],
                DVec3::new(-1.0, 0.5, 4.0),
                SpecularModel::Phong,
            ),
            expect: Expect::WellConditioned,
        });
    }
    v.push(Case {
        name: "normal exactly zero".into(),
        g: one(o, DVec3::ZERO),
        scene: scene1(
            mat(32.0),
            vec![point_at(DVec3::new(1.0, 1.0, 2.0), 1.0, Attenuation::NONE)],
            DVec3::new(-1.0, 0.5, 4.0),
            SpecularModel::Phong,
        ),
        expect: Expect::Background,
    });
    // --- degenerate geometry --------------------------------------------------------------------------
    let lit = |eye: DVec3, light: Light, model: SpecularModel| scene1(mat(32.0), vec![light], eye, model);
    v.push(Case {
        name: "light exactly at the surface point".into(),
        g: one(DVec3::new(1.0, 2.0, 3.0), z),
        scene: lit(
            DVec3::new(1.0, 2.0, 8.0),
            point_at(DVec3::new(1.0, 2.0, 3.0), 1.0, Attenuation::INVERSE_SQUARE),
            SpecularModel::Phong,
        ),
        expect: Expect::WellConditioned,
    });
    v.push(Case {
        name: "eye exactly at the surface point".into(),
        g: one(DVec3::new(1.0, 2.0, 3.0), z),
        scene: lit(
            DVec3::new(1.0, 2.0, 3.0),
            point_at(DVec3::new(1.0, 2.0, 5.0), 1.0, Attenuation::NONE),
            SpecularModel::Phong,
        ),
        expect: Expect::WellConditioned,
    });
    v.push(Case {
        name: "Blinn-Phong with L = -V".into(),
        g: one(o, z),
        scene: lit(
            DVec3::new(-3.0, 0.0, -4.0),
            point_at(DVec3::new(3.0, 0.0, 4.0), 1.0, Attenuation::NONE),
            SpecularModel::BlinnPhong,
        ),
        expect: Expect::WellConditioned,
    });
    for s in [1e-7f64, -1e-7] {
        let l = DVec3::new((1.0 - s * s).sqrt(), 0.0, s);
        v.push(Case {
            name: format!("grazing light, N.L = {s:e}"),
            g: one(o, z),
            scene: lit(
                DVec3::new(-2.0, 0.0, 2.0),
                point_at(l * 5.0, 1.0, Attenuation::NONE),
                SpecularModel::Phong,
            ),
            expect: Expect::WellConditioned,
        });
    }
    v.push(Case {
        name: "back-facing normal (N.V < 0)".into(),
        g: one(o, z),
        scene: lit(
            DVec3::new(0.5, 0.0, -4.0),
            point_at(DVec3::new(0.0, 1.0, 3.0), 1.0, Attenuation::NONE),
            SpecularModel::Phong,
        ),
        expect: Expect::WellConditioned,
    });
    // --- dynamic range ----------------------------------------------------------------------------------
    let mut lights = vec![point_at(DVec3::new(0.5, 0.0, 2.0), 1e6, Attenuation::NONE)];
    for k in 0..8 {
        lights.push(point_at(DVec3::new(k as f64 - 4.0, 1.0, 1.0), 1e-6, Attenuation::NONE));
    }
    v.push(Case {
        name: "one light of 1e6 next to lights of 1e-6".into(),
        g: one(o, z),
        scene: scene1(mat(16.0), lights, DVec3::new(0.0, -1.0, 4.0), SpecularModel::Phong),
        expect: Expect::WellConditioned,
    });
    let mut rng = vkphong::synthetic::Rng::new(11);
    let mut lights = Vec::new();
    for _ in 0..4096 {
        let p = DVec3::new(rng.range(-4.0, 4.0), rng.range(-4.0, 4.0), rng.range(0.5, 3.0));
        lights.push(point_at(p, rng.range(0.5, 1.5) / 2048.0, Attenuation { a: 0.0, b: 0.0, c: 0.5 }));
    }
    let mut g4 = GBuffer::new(8, 8).expect("size");
    for i in 0..64 {
        g4.position[i] = [(i % 8) as f32 * 0.2 - 0.8, (i / 8) as f32 * 0.2 - 0.8, 0.0];
        g4.normal[i] = [0.1 * (i % 3) as f32, 0.0, 1.0];
    }
    v.push(Case {
        name: "4096 lights of similar small contributions".into(),
        g: g4,
        scene: scene1(mat(8.0), lights, DVec3::new(0.0, 0.0, 5.0), SpecularModel::Phong),
        expect: Expect::WellConditioned,
    });
    // --- denormals: attenuated contributions below 2^-126 ---------------------------------------------
    let mut lights = Vec::new();
    for k in 0..16 {
        lights.push(point_at(DVec3::new(k as f64, 0.0, 1e6), 1e-30, Attenuation::INVERSE_SQUARE));
    }
    lights.push(point_at(DVec3::new(0.0, 0.0, 2.0), 1.0, Attenuation::NONE));
    v.push(Case {
        name: "contributions below 2^-126".into(),
        g: one(o, z),
        scene: scene1(mat(16.0), lights, DVec3::new(0.0, 0.5, 4.0), SpecularModel::Phong),
        expect: Expect::WellConditioned,
    });
    // --- G-buffer garbage -------------------------------------------------------------------------------
    let mut gg = GBuffer::new(8, 1).expect("size");
    let garbage: [([f32; 3], [f32; 3]); 8] = [
        ([f32::NAN, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ([0.0, f32::INFINITY, 0.0], [0.0, 0.0, 1.0]),
        ([0.0, 0.0, f32::NEG_INFINITY], [0.0, 0.0, 1.0]),
        ([0.0, 0.0, 0.0], [f32::NAN, 0.0, 1.0]),
        ([0.0, 0.0, 0.0], [0.0, f32::INFINITY, 1.0]),
        ([1e38, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ([0.0, -1e38, 0.0], [0.0, 0.0, 1.0]),
        ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
    ];
    for (i, (p, n)) in garbage.iter().enumerate() {
        gg.position[i] = *p;
        gg.normal[i] = *n;
    }
    v.push(Case {
        name: "NaN, Inf and 1e38 in the G-buffer".into(),
        g: gg,
        scene: scene1(
            mat(16.0),
            vec![point_at(DVec3::new(0.0, 0.0, 2.0), 1.0, Attenuation::NONE)],
            DVec3::new(0.0, 0.0, 4.0),
            SpecularModel::Phong,
        ),
        expect: Expect::Background,
    });
    v
}

fn max_rel(test: &[[f64; 4]], reference: &[[f64; 4]]) -> f64 {
    let mut worst: f64 = 0.0;
    for (a, b) in test.iter().zip(reference) {
        for c in 0..3 {
            worst = worst.max((a[c] - b[c]).abs() / b[c].abs().max(1.0));
        }
    }
    worst
}

#[test]
fn extremes_table() {
    let Some(mut e) = engine("extremes") else { return };
    // (precision, specular accuracy, lights baked into the pipeline where LightData::Auto bakes: every
    // case but those of more than AUTO_BAKE_MAX_CHUNKS chunks, which the uniform rows cover)
    let variants: Vec<(Precision, SpecularAccuracy, bool)> = vec![
        (Precision::F32, SpecularAccuracy::Accurate, false),
        (Precision::F32, SpecularAccuracy::Accurate, true),
        (Precision::F32, SpecularAccuracy::Fast, false),
        (Precision::F32, SpecularAccuracy::Schlick, false),
        (Precision::F64, SpecularAccuracy::Accurate, false),
        (Precision::F16, SpecularAccuracy::Accurate, false),
        (Precision::F16, SpecularAccuracy::Fast, false),
    ];
    let mut failures = Vec::new();
    println!("{:<44} {:<14} {:>11} {:>11} {:>5}", "case", "variant", "error", "bound", "ok");
    for case in cases() {
        let reference = vkphong::reference::shade(&case.g, &case.scene).expect("reference");
        for &(p, acc, bake_lights) in &variants {
            // The auto row bakes the material table too (where every shininess is a small integer,
            // x^alpha is then computed by repeated squaring).
            let (light_data, material_data) = if bake_lights {
                (LightData::Auto, MaterialData::Auto)
            } else {
                (LightData::Uniform, MaterialData::Table)
            };
            let opts =
                ShadeOptions { precision: p, accuracy: acc, light_data, material_data, ..Default::default() };
            let out = run(&mut e, &case, &opts);
            let test: Vec<[f64; 4]> = match &out.pixels_f64 {
                Some(p64) => p64.clone(),
                None => out.pixels.iter().map(|px| px.map(|v| v as f64)).collect(),
            };
            let finite = out.pixels.iter().all(|px| px.iter().all(|v| v.is_finite()));
            let err = max_rel(&test, &reference);
            let (ok, shown_bound) = match case.expect {
                Expect::Background => {
                    (out.pixels.iter().all(|px| *px == [0.0; 4]) && out.background == case.g.len(), 0.0)
                }
                Expect::Finite => (finite, f64::INFINITY),
                e => {
                    let b = bound(p, acc, e);
                    (finite && err <= b, b)
                }
            };
            let chunks = vkphong::shade::ChunkPlan::for_scene(&case.scene).chunks.len();
            let auto_bakes = bake_lights && chunks <= vkphong::shade::AUTO_BAKE_MAX_CHUNKS;
            assert_eq!(out.baked_lights, auto_bakes, "{}: {chunks} chunk(s)", case.name);
            let squaring = vkphong::shade::integer_exponents(
                &case.scene.materials,
                vkphong::shade::shaded_lights(&case.scene),
            )
            .is_some();
            assert_eq!(out.baked_materials, bake_lights.then_some(squaring), "{}", case.name);
            let variant = format!(
                "{} {}{}",
                p.name(),
                acc.name(),
                match (bake_lights, out.baked_lights, out.baked_materials) {
                    (true, true, Some(true)) => " auto: baked, x^n",
                    (true, true, _) => " auto: baked",
                    (true, false, Some(true)) => " auto: uniform, x^n",
                    (true, false, _) => " auto: uniform",
                    _ => "",
                }
            );
            println!(
                "{:<44} {:<14} {:>11.3e} {:>11.3e} {:>5}",
                case.name,
                variant,
                err,
                shown_bound,
                if ok { "yes" } else { "NO" }
            );
            if !finite {
                failures.push(format!("{} / {variant}: non-finite output {:?}", case.name, out.pixels));
            } else if !ok {
                failures.push(format!("{} / {variant}: error {err:e} > bound {shown_bound:e}", case.name));
            }
        }
    }
    assert_no_validation_messages(e.device());
    assert!(failures.is_empty(), "{} failure(s):\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn culling_and_its_tail_estimate_stay_finite_and_bounded_at_the_extremes() {
    // Every extreme case culled at E = 1/1024, dropping the culled lights and estimating them: the
    // output must be finite, background exactly 0, and otherwise within E per point light of the
    // reference plus the f32 bound.
    let Some(mut e) = engine("extremes_cull") else { return };
    let eps = 1.0 / 1024.0;
    let mut modes = vec![false];
    if e.device().info().features.shared_float32_atomic_add {
        modes.push(true);
    }
    let mut failures = Vec::new();
    for case in cases() {
        let reference = vkphong::reference::shade(&case.g, &case.scene).expect("reference");
        let points = case.scene.lights.iter().filter(|l| matches!(l, Light::Point(_))).count() as f64;
        for &tail in &modes {
            let opts =
                ShadeOptions { cull_epsilon: eps, cull_always: true, cull_tail: tail, ..Default::default() };
            let out = run(&mut e, &case, &opts);
            let finite = out.pixels.iter().all(|px| px.iter().all(|v| v.is_finite()));
            let ok = match case.expect {
                Expect::Background => out.pixels.iter().all(|px| *px == [0.0; 4]),
                Expect::Finite => finite,
                x => {
                    let b = bound(Precision::F32, SpecularAccuracy::Accurate, x);
                    finite
                        && out.pixels.iter().zip(&reference).all(|(a, r)| {
                            (0..3)
                                .all(|c| (a[c] as f64 - r[c]).abs() <= eps * points + b * r[c].abs().max(1.0))
                        })
                }
            };
            if !ok {
                failures.push(format!("{} / cull tail {tail}: finite {finite}", case.name));
            }
        }
    }
    assert_no_validation_messages(e.device());
    assert!(failures.is_empty(), "{} failure(s):\n{}", failures.len(), failures.join("\n"));
}

fn white_light(position: DVec3, range: Option<f64>) -> Light {
    Light::Point(PointLight {
        range,
        position,
        diffuse: DVec3::splat(0.25),
        specular: DVec3::ZERO,
        attenuation: Attenuation::INVERSE_SQUARE,
        space: Space::World,
    })
}

#[test]
fn culling_keeps_its_bound_with_ranges_and_rounded_light_positions() {
    let Some(mut e) = engine("extremes_cull_bound") else { return };
    let white = Material { name: None, ka: DVec3::ZERO, kd: DVec3::ONE, ks: DVec3::ZERO, shininess: 1.0 };
    let cull = |eps: f64| ShadeOptions { cull_epsilon: eps, cull_always: true, ..Default::default() };
    // 1. A light at x = 1e6 + 0.031, which f32 rounds to 1e6 (the residual carries the rest), 0.969
    // from the pixel; E puts its cull radius at 0.98. The tiles test the rounded position, 1.0 away:
    // the radius must grow by the residual, or the light is culled where it adds more than E.
    let eps = 0.25 / (0.98f64 * 0.98);
    let g = one_pixel([1_000_001.0, 0.0, 0.0], [-1.0, 0.0, 0.0]);
    let scene = scene1(
        white.clone(),
        vec![white_light(DVec3::new(1_000_000.031, 0.0, 0.0), None)],
        DVec3::new(1_000_010.0, 0.0, 0.0),
        SpecularModel::Phong,
    );
    let out = e.shade(&g, &scene, &cull(eps)).expect("shade");
    let reference = vkphong::reference::shade(&g, &scene).expect("reference");
    let err = (out.pixels[0][0] as f64 - reference[0][0]).abs();
    println!("rounded light position: error {err:.3e} (reference {:.4}, E {eps:.4})", reference[0][0]);
    assert!(err <= eps + 2f64.powi(-16), "error {err} past E = {eps}: the light was culled");
    // 2. Twenty lights just above a 3-unit strip that one tile covers, all kept for it (E = 0.25: cull
    // radius about 1): a range of 1e6 changes nothing. The per-pixel cutoff once used the cull radius
    // as the range and dropped the kept lights at the strip's ends.
    let mut g = GBuffer::new(16, 16).expect("gbuffer");
    for (i, p) in g.position.iter_mut().enumerate() {
        *p = [-1.5 + 3.0 * (i % 16) as f32 / 15.0, 0.01 * (i / 16) as f32, 0.0];
    }
    g.normal.iter_mut().for_each(|n| *n = [0.0, 0.0, 1.0]);
    let lights =
        |range| (0..20).map(move |k| white_light(DVec3::new(0.0, 0.0, 0.3 + 0.001 * k as f64), range));
    let plain =
        scene1(white.clone(), lights(None).collect(), DVec3::new(0.0, 0.0, 10.0), SpecularModel::Phong);
    let ranged = Scene { lights: lights(Some(1e6)).collect(), ..plain.clone() };
    let reference = vkphong::reference::shade(&g, &ranged).expect("reference");
    for (name, s) in [("no range", &plain), ("range 1e6", &ranged)] {
        let out = e.shade(&g, s, &cull(0.25)).expect("shade");
        let stats = vkphong::metrics::compare(&out.pixels, &reference);
        println!("strip, {name}: max rel {:.3e}", stats.max_rel);
        assert!(stats.passes(2f64.powi(-16)), "{name}: {stats:?}");
    }
    assert_no_validation_messages(e.device());
}

#[test]
fn an_overflowing_tail_aggregate_is_dropped_not_nan() {
    // 1024 lights of intensity 3e37 on a material of reflectance 1e-37, clustered far from a small
    // plane: each contribution is ordinary, but a bin's sum of lum x offset overflows f32. The estimate
    // must then be dropped (its error stays within E per culled light), never turn into NaN. (On
    // lavapipe max(NaN, 0) happens to be 0, so the final clamp alone would hide the NaN there; GLSL
    // leaves min and max of NaN undefined, which is why the kernel tests for it explicitly.)
    let Some(mut e) = engine("extremes_tail_overflow") else { return };
    if !e.device().info().features.shared_float32_atomic_add {
        println!("extremes_tail_overflow: no shaderSharedFloat32AtomicAdd, nothing to check");
        return;
    }
    let mut g = GBuffer::new(32, 32).expect("size");
    for j in 0..32 {
        for i in 0..32 {
            let k = j * 32 + i;
            g.position[k] = [i as f32 / 16.0 - 1.0, j as f32 / 16.0 - 1.0, 0.0];
            g.normal[k] = [0.0, 0.0, 1.0];
        }
    }
    let mut rng = vkphong::synthetic::Rng::new(3);
    let lights = (0..1024)
        .map(|_| {
            let p =
                DVec3::new(100.0 + rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), 50.0 + rng.range(-1.0, 1.0));
            point_at(p, 3e37, Attenuation::INVERSE_SQUARE)
        })
        .collect();
    let m = Material {
        name: None,
        ka: DVec3::ZERO,
        kd: DVec3::splat(1e-37),
        ks: DVec3::splat(1e-37),
        shininess: 8.0,
    };
    let scene = scene1(m, lights, DVec3::new(0.0, 0.0, 10.0), SpecularModel::Phong);
    let reference = vkphong::reference::shade(&g, &scene).expect("reference");
    let eps = 1.0 / 1024.0;
    let opts = ShadeOptions { cull_epsilon: eps, cull_always: true, cull_tail: true, ..Default::default() };
    let out = e.shade(&g, &scene, &opts).expect("shade");
    for (a, r) in out.pixels.iter().zip(&reference) {
        for c in 0..3 {
            assert!(a[c].is_finite(), "non-finite output {a:?}");
            assert!(
                (a[c] as f64 - r[c]).abs() <= eps * 1024.0,
                "error beyond E x culled: {a:?} against {r:?}"
            );
        }
    }
    assert_no_validation_messages(e.device());
}

#[test]
fn bright_lights_at_tiny_attenuation_are_not_flushed_in_any_kernel() {
    // att = 1/den far below the flush limit (2^-60), att x colour about 1: the general kernel computes
    // 1/den even for constant attenuation, so it flushed the second light whole; culling too.
    let Some(mut e) = engine("bright lights, tiny attenuation") else { return };
    let mut g = GBuffer::new(8, 8).expect("g-buffer");
    for (i, (p, n)) in g.position.iter_mut().zip(&mut g.normal).enumerate() {
        *p = [(i % 8) as f32 * 0.1, (i / 8) as f32 * 0.1, 0.0];
        *n = [0.0, 0.0, 1.0];
    }
    for att in [Attenuation { a: 1e30, b: 1e30, c: 0.0 }, Attenuation { a: 0.0, b: 0.0, c: 1e20 }] {
        let color = if att.c > 0.0 { 1e20 } else { 1e30 };
        let scene = scene1(
            mat(16.0),
            vec![point_at(DVec3::new(0.3, 0.2, 1.0), color, att)],
            DVec3::new(0.0, 0.0, 4.0),
            SpecularModel::Phong,
        );
        for (name, opts) in [
            ("general", ShadeOptions { specialize: false, ..Default::default() }),
            ("uniform", ShadeOptions { light_data: LightData::Uniform, ..Default::default() }),
            ("culled", ShadeOptions { cull_epsilon: 1.0 / 1024.0, ..Default::default() }),
        ] {
            shade_and_check(&mut e, &format!("{name}, {att:?}"), &g, &scene, &opts, 1.0 / 65536.0);
        }
    }
}

/// A plane 40 wide at z = 0 facing up, 48 x 48 pixels: seen from 4 above, R.V runs from 1 down to
/// about 0.1.
fn specular_plane() -> GBuffer {
    let mut g = GBuffer::new(48, 48).expect("g-buffer");
    for (i, (p, n)) in g.position.iter_mut().zip(&mut g.normal).enumerate() {
        *p = [((i % 48) as f32 - 23.5) * 0.85, ((i / 48) as f32 - 23.5) * 0.85, 0.0];
        *n = [0.0, 0.0, 1.0];
    }
    g
}

/// The two power paths of a one-light scene: baked lights and materials (squared integer powers),
/// and uniform lights with the material table (exp2/log2).
fn baked_and_table() -> [ShadeOptions; 2] {
    let baked = ShadeOptions {
        material_data: MaterialData::Baked,
        light_data: LightData::Baked,
        ..Default::default()
    };
    [baked, ShadeOptions { light_data: LightData::Uniform, ..Default::default() }]
}

#[test]
fn bright_lights_keep_their_specular_tails_in_every_power_path() {
    // A light of specular colour 1e30 on purely specular materials: where x^alpha falls below 2^-60
    // the term is still up to 1e30 x 2^-60 = 8.7e11. The power's flush used to drop it there whatever
    // the light's brightness (max error 1.0 relative to the result); a bright light now keeps its
    // powers down to 2^-126 (power_min in phong.glsl). Shininess 127 (seven set bits) and 128 are
    // squared at one light, 100.5 and 1000 use exp2/log2; the table kernel uses exp2/log2 for all.
    let Some(mut e) = engine("bright lights, specular tails") else { return };
    let g = specular_plane();
    let specular =
        |shininess| Material { name: None, ka: DVec3::ZERO, kd: DVec3::ZERO, ks: DVec3::ONE, shininess };
    // Mixed components: the directional light's flush follows its 1e30, not its 1e-4 (a flush that
    // kept 1e-4 x power normal, 2^-112, would drop up to 1e30 x 2^-112 = 1.9e-4: dir_power_min).
    let directional = Light::Directional(vkphong::model::DirectionalLight {
        direction: DVec3::new(0.3, 0.2, -1.0),
        diffuse: DVec3::splat(1e30),
        specular: DVec3::new(1e30, 1e30, 1e-4),
        space: Space::World,
    });
    let att = Attenuation { a: 0.02, b: 0.1, c: 1.0 };
    let point = point_at(DVec3::new(1.0, -0.5, 3.0), 1e30, att);
    let spot = Light::Spot(vkphong::model::SpotLight {
        position: DVec3::new(-1.0, 0.5, 3.0),
        direction: DVec3::new(0.1, -0.1, -1.0),
        diffuse: DVec3::splat(1e30),
        specular: DVec3::splat(1e30),
        attenuation: att,
        inner_cone: 0.6,
        outer_cone: 1.2,
        range: None,
        space: Space::World,
    });
    let [baked, table] = baked_and_table();
    let culled =
        ShadeOptions { cull_epsilon: 1e-30, cull_always: true, light_data: LightData::Uniform, ..baked };
    for light in [directional, point, spot] {
        for shininess in [127.0, 128.0, 100.5, 1000.0] {
            let mut scene = scene1(
                specular(shininess),
                vec![light.clone()],
                DVec3::new(0.0, 0.0, 4.0),
                SpecularModel::Phong,
            );
            scene.ambient = DVec3::ZERO;
            // Directional: att = 1 and the output is 1e30 x^alpha, so these pixels have x^alpha below
            // 2^-60. Point and spot lights: att is at least 1/16 over the plane (at most 1), so these
            // have att x^alpha below 2^-60 and x^alpha below 2^-56 (at shininess 1000 the point and
            // spot lights' tails fall between pixels).
            if shininess < 1000.0 || matches!(light, Light::Directional(_)) {
                let reference = vkphong::reference::shade(&g, &scene).expect("reference");
                let tails = reference.iter().filter(|r| r[0] > 1.0 && r[0] < 1e30 * 2f64.powi(-60)).count();
                assert!(tails >= 5, "{shininess}: only {tails} pixels in the tail below 2^-60, {light:?}");
            }
            // On outputs far above 1 the error is relative to the output, and the power's f32
            // conditioning sets it: alpha times R.V's rounding (measured up to about alpha x 4e-7, see
            // docs/numerics.md), so the bound is 2^-16 + alpha x 2^-21. The flush's loss was 1.0.
            let tol = 2f64.powi(-16) + shininess * 2f64.powi(-21);
            let mut kernels = vec![("baked", baked), ("table", table)];
            if matches!(light, Light::Point(_)) {
                kernels.push(("culled", culled));
            }
            for (name, opts) in kernels {
                let name = format!("{name}, shininess {shininess}, {light:?}");
                let out = e.shade(&g, &scene, &opts).unwrap_or_else(|err| panic!("{name}: {err}"));
                assert_eq!(out.culling.is_some_and(|c| c.1), opts.cull_always, "{name}: the culling kernel");
                if opts.material_data == MaterialData::Baked {
                    let squared = shininess.fract() == 0.0 && shininess < 512.0;
                    assert_eq!(out.baked_materials, Some(squared), "{name}: the power's path");
                } else {
                    assert_ne!(out.baked_materials, Some(true), "{name}: the power's path");
                }
                shade_and_check(&mut e, &name, &g, &scene, &opts, tol);
            }
            if shininess == 127.0 {
                let mut blinn = scene.clone();
                blinn.specular = SpecularModel::BlinnPhong;
                shade_and_check(&mut e, &format!("Blinn-Phong, {light:?}"), &g, &blinn, &baked, tol);
            }
        }
    }
}

#[test]
fn a_one_light_term_that_only_the_power_brings_into_range_is_not_saturated() {
    // One light whose ks x is x att exceeds f32's range while x^alpha brings the term back into it: a
    // point light of colour 2e38 at att = 1 / 0.55 (is x att = 3.6e38), ks = 1; a directional light
    // of specular colour 1e35 on ks = 2^20 (ks x is = 1e41). The one-light kernel forms ks x is x att
    // before the power only where that cannot saturate (ONE_LIGHT excludes bright lights): with the
    // product formed and clamped first the first case came out 6% low and the second 300x low.
    let Some(mut e) = engine("one light, saturating weight") else { return };
    let g = specular_plane();
    let point = point_at(DVec3::new(0.3, -0.2, 3.0), 2e38, Attenuation { a: 0.0, b: 0.0, c: 0.55 });
    let directional = Light::Directional(vkphong::model::DirectionalLight {
        direction: DVec3::new(0.1, 0.05, -1.0),
        diffuse: DVec3::ZERO,
        specular: DVec3::splat(1e35),
        space: Space::World,
    });
    let [baked, table] = baked_and_table();
    for (light, ks) in [(point, 1.0), (directional, 2f64.powi(20))] {
        for shininess in [8.0, 8.5] {
            let material =
                Material { name: None, ka: DVec3::ZERO, kd: DVec3::ZERO, ks: DVec3::splat(ks), shininess };
            let mut scene =
                scene1(material, vec![light.clone()], DVec3::new(0.0, 0.0, 4.0), SpecularModel::Phong);
            scene.ambient = DVec3::ZERO;
            let reference = vkphong::reference::shade(&g, &scene).expect("reference");
            // Pixels whose true result is representable but whose ks x is x att is not, and where R.V
            // is not so small that its rounding, times alpha, dominates (above 1e34: R.V > 0.13).
            let max = f32::MAX as f64;
            let inside: Vec<usize> = (0..reference.len())
                .filter(|&i| reference[i][0] > 1e34 && reference[i][0] < 0.9 * max)
                .collect();
            assert!(inside.len() >= 20, "{shininess}, {light:?}: only {} pixels in range", inside.len());
            let tol = 2f64.powi(-16) + shininess * 2f64.powi(-21);
            for (name, opts) in [("baked", baked), ("table", table)] {
                let out = e.shade(&g, &scene, &opts).unwrap_or_else(|err| panic!("{name}: {err}"));
                assert_no_validation_messages(e.device());
                let worst = inside
                    .iter()
                    .map(|&i| ((out.pixels[i][0] as f64 - reference[i][0]) / reference[i][0]).abs())
                    .fold(0.0, f64::max);
                assert!(
                    worst <= tol,
                    "{name}, shininess {shininess}, {light:?}: max rel {worst:.3e} > {tol:.3e}"
                );
                // Where the true result is beyond f32, the output saturates and stays finite.
                for (o, r) in out.pixels.iter().zip(&reference) {
                    assert!(o[0].is_finite(), "{name}: non-finite output");
                    if r[0] >= max {
                        assert_eq!(o[0], f32::MAX, "{name}: an out-of-range result saturates");
                    }
                }
            }
        }
    }
}

fn run(e: &mut Engine, case: &Case, opts: &ShadeOptions) -> vkphong::Shaded {
    e.shade(&case.g, &case.scene, opts).unwrap_or_else(|err| panic!("{}: {err}", case.name))
}

#[test]
fn scale_invariance() {
    // The synthetic scene scaled by s, with attenuation rescaled so att(s d) = att(d): the same image.
    let Some(mut e) = engine("scale") else { return };
    let base_g = vkphong::synthetic::gbuffer(64, 36);
    let base = vkphong::synthetic::scene(8, 1, 64.0 / 36.0);
    let reference = e.shade(&base_g, &base, &ShadeOptions::default()).expect("base").pixels;
    for s in [1e-4, 1e5] {
        let mut g = base_g.clone();
        for p in &mut g.position {
            *p = p.map(|v| (v as f64 * s) as f32);
        }
        let mut scene = base.clone();
        scene.eye *= s;
        for l in &mut scene.lights {
            if let Light::Point(pl) = l {
                pl.position *= s;
                pl.attenuation = Attenuation {
                    a: pl.attenuation.a / (s * s),
                    b: pl.attenuation.b / s,
                    c: pl.attenuation.c,
                };
            }
        }
        let out = e.shade(&g, &scene, &ShadeOptions::default()).expect("scaled");
        let worst = out
            .pixels
            .iter()
            .zip(&reference)
            .flat_map(|(a, b)| (0..3).map(move |c| (a[c] - b[c]).abs() as f64 / (b[c].abs() as f64).max(1.0)))
            .fold(0.0, f64::max);
        let vs_ref = vkphong::metrics::compare(
            &out.pixels,
            &vkphong::reference::shade(&g, &scene).expect("reference"),
        );
        println!("scale {s:e}: max difference to the unscaled image {worst:.3e}; to its own reference {:.3e} (bound 2^-16)", vs_ref.max_rel);
        assert!(worst <= 2f64.powi(-16), "scale {s}: {worst}");
        assert!(vs_ref.max_rel <= 2f64.powi(-16));
    }
    assert_no_validation_messages(e.device());
}

#[test]
fn compensated_sum_against_naive_with_4096_lights() {
    let Some(mut e) = engine("kahan") else { return };
    let case = cases().into_iter().find(|c| c.name.starts_with("4096")).expect("case");
    let reference = vkphong::reference::shade(&case.g, &case.scene).expect("reference");
    for compensated in [false, true] {
        let opts = ShadeOptions { compensated, ..Default::default() };
        let out = e.shade(&case.g, &case.scene, &opts).expect("shade");
        let s = vkphong::metrics::compare(&out.pixels, &reference);
        println!(
            "4096 lights, compensated = {compensated}: max rel {:.3e}, max ULP {:.1}, RMSE {:.3e}",
            s.max_rel, s.max_ulp, s.rmse
        );
        assert!(s.max_rel <= 2f64.powi(-16));
    }
}

#[test]
fn gigantic_inputs_work_in_chunks_or_are_refused() {
    // 65536 lights work (1024 chunks of 64); one more is refused naming the limit.
    let Some(mut e) = engine("gigantic") else { return };
    let g = vkphong::synthetic::gbuffer(8, 8);
    let mut scene = vkphong::synthetic::scene(vkphong::model::MAX_LIGHTS - 2, 1, 1.0);
    assert_eq!(scene.lights.len(), vkphong::model::MAX_LIGHTS);
    let out = e.shade(&g, &scene, &ShadeOptions::default()).expect("65536 lights");
    assert_eq!(out.chunks, 1024);
    check_image(
        "65536-lights",
        8,
        8,
        &out.pixels,
        &vkphong::reference::shade(&g, &scene).expect("reference"),
        2f64.powi(-16),
    );
    scene.lights.push(Light::Ambient(DVec3::ZERO));
    let err = scene.validate("s.json").expect_err("65537 lights must be refused").to_string();
    assert!(err.contains("65536"), "{err}");
    // A 16384 x 16384 G-buffer in host memory is refused up front (limit 8192 x 8192 in memory; `shade`
    // reads larger files a band at a time, and the embedding API shades GPU images in slices).
    let err = GBuffer::new(16384, 16384).expect_err("too large").to_string();
    assert!(err.contains("67108864") && err.contains("16384x16384"), "{err}");
    assert_no_validation_messages(e.device());
}

#[test]
fn an_allocation_larger_than_the_heap_is_a_clear_error() {
    let Some(d) = device("oom") else { return };
    let heap = d.info().limits.device_heap;
    let err = vkphong::gpu::Buffer::new(
        &d,
        "huge",
        heap * 4,
        ash::vk::BufferUsageFlags::STORAGE_BUFFER,
        vkphong::gpu::Location::Device,
    )
    .expect_err("a buffer four times the heap cannot be allocated")
    .to_string();
    println!("{err}");
    assert!(err.contains("out of device memory") || err.contains("huge"), "{err}");
    assert!(err.contains("huge"), "the error names the allocation: {err}");
}
