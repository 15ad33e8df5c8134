//! The CPU reference: the lecture's Phong sum, evaluated in f64 and written to be read.
//!
//! It is the oracle every GPU variant is checked against. It shares no code with the shader and copies
//! none of its shortcuts (no reflected view vector, no cancellation-free rewrite of 1 - R.V, no flushing);
//! it only shares the documented conventions for degenerate input:
//! * a background pixel ([`crate::gbuffer::is_background`]) is (0, 0, 0) with coverage 0;
//! * normalize(0) = 0: a light at P contributes nothing, an eye at P gives V = 0, where "at P" means
//!   closer than [`crate::model::COINCIDENT`] (2^-63, where f32's squared distance becomes a denormal);
//! * specular only where N.L > 0, and x^0 = 1 (including 0^0);
//! * Blinn-Phong with L + V = 0 has H = 0.

use glam::DVec3;

use crate::error::Result;
use crate::gbuffer::{is_background, GBuffer};
use crate::model::{Light, Material, Scene, SpecularModel};

/// `v / |v|`, or 0 for the zero vector.
fn normalize0(v: DVec3) -> DVec3 {
    let len = v.length();
    if len > 0.0 {
        v / len
    } else {
        DVec3::ZERO
    }
}

/// The unit vector along `v`, an offset between two points, or 0 where they coincide (closer than
/// [`crate::model::COINCIDENT`]).
fn toward(v: DVec3) -> DVec3 {
    let len = v.length();
    if len >= crate::model::COINCIDENT {
        v / len
    } else {
        DVec3::ZERO
    }
}

/// x^alpha for x >= 0 with 0^0 = 1.
fn power(x: f64, alpha: f64) -> f64 {
    if alpha == 0.0 {
        1.0
    } else {
        x.powf(alpha)
    }
}

/// The surface point as the lights see it: unit normal and unit direction to the eye (or 0).
#[derive(Clone, Copy)]
struct Surface<'a> {
    model: SpecularModel,
    m: &'a Material,
    n: DVec3,
    v: DVec3,
}

/// The contribution of one light with unit direction `l` (towards the light), attenuation `att` and
/// diffuse and specular intensities `id`, `is`.
fn light_term(s: &Surface<'_>, l: DVec3, att: f64, id: DVec3, is: DVec3) -> DVec3 {
    let Surface { model, m, n, v } = *s;
    let n_dot_l = n.dot(l);
    let diffuse = m.kd * n_dot_l.max(0.0) * id;
    let spec = if n_dot_l > 0.0 {
        let x = match model {
            SpecularModel::Phong => {
                let r = 2.0 * n_dot_l * n - l;
                r.dot(v).max(0.0)
            }
            SpecularModel::BlinnPhong => {
                let h = normalize0(l + v);
                n.dot(h).max(0.0)
            }
        };
        power(x, m.shininess)
    } else {
        0.0
    };
    att * (diffuse + m.ks * spec * is)
}

/// The distance from `p` to a light at `position`, or `None` where the light does not reach `p`: it
/// lies at `p` (closer than [`crate::model::COINCIDENT`]: L = 0, so no diffuse, and no specular since
/// N.L = 0) or beyond its range cutoff.
fn reach(position: DVec3, range: Option<f64>, p: DVec3) -> Option<f64> {
    let d = (position - p).length();
    (d >= crate::model::COINCIDENT && !range.is_some_and(|r| d > r)).then_some(d)
}

/// Shades one surface point. `scene` must already be resolved to world space ([`Scene::resolved`]).
/// Returns linear RGB.
pub fn shade_point(scene: &Scene, p: DVec3, n_raw: DVec3, material: &Material) -> DVec3 {
    let s = Surface { model: scene.specular, m: material, n: normalize0(n_raw), v: toward(scene.eye - p) };
    let mut color = material.ka * scene.ambient_intensity();
    for light in &scene.lights {
        match light {
            Light::Point(pl) => {
                let Some(d) = reach(pl.position, pl.range, p) else { continue };
                let att = pl.attenuation.at(d);
                color += light_term(&s, (pl.position - p) / d, att, pl.diffuse, pl.specular);
            }
            Light::Directional(dl) => {
                let l = -crate::model::unit_direction(dl.direction);
                color += light_term(&s, l, 1.0, dl.diffuse, dl.specular);
            }
            Light::Spot(sl) => {
                let Some(d) = reach(sl.position, sl.range, p) else { continue };
                let l = (sl.position - p) / d;
                let att = sl.attenuation.at(d) * sl.falloff_towards(l);
                color += light_term(&s, l, att, sl.diffuse, sl.specular);
            }
            Light::Ambient(_) => {} // part of ia
        }
    }
    color
}

/// A G-buffer texel as the reference sees it: position, normal and material (an index past the table
/// takes the last material), or `None` for background.
fn texel(scene: &Scene, p: [f32; 3], n: [f32; 3], material: u32) -> Option<(DVec3, DVec3, &Material)> {
    if is_background(p, n) {
        return None;
    }
    // No material at all shades like background (`shade` and `magnitude` refuse such a scene).
    let m = scene.materials.get((material as usize).min(scene.materials.len().saturating_sub(1)))?;
    Some((DVec3::from_array(p.map(f64::from)), DVec3::from_array(n.map(f64::from)), m))
}

/// Shades one G-buffer texel: RGB plus coverage (0 for background, and for a scene without materials).
pub fn shade_texel(scene: &Scene, p: [f32; 3], n: [f32; 3], material: u32) -> [f64; 4] {
    let Some((pd, nd, m)) = texel(scene, p, n, material) else { return [0.0; 4] };
    let c = shade_point(scene, pd, nd, m);
    [c.x, c.y, c.z, 1.0]
}

/// The magnitude of one surface point's Phong sum: the sum with every angular factor (max(N.L, 0), the
/// specular power and a spot light's cone) replaced by its largest value, 1. It is
/// ka ia + sum over lights of att (kd id + ks is), the largest value the sum can take for any
/// orientation of the surface, the eye and the spot lights.
///
/// It is the scale of the rounding error of any finite-precision evaluation. Each cosine is a dot
/// product of unit vectors, and its rounding error is a few units in the last place of 1, not of the
/// cosine. So a light at grazing incidence (N.L ~ 0) that dominates the pixel brings an error of order
/// u x att x kd x id, however small its own contribution. docs/numerics.md states every variant's bound
/// relative to max(magnitude, 1). `scene` must already be resolved to world space ([`Scene::resolved`]).
pub fn magnitude_point(scene: &Scene, p: DVec3, material: &Material) -> DVec3 {
    let mut sum = material.ka * scene.ambient_intensity();
    for light in &scene.lights {
        let (att, id, is) = match light {
            Light::Point(pl) => {
                let Some(d) = reach(pl.position, pl.range, p) else { continue };
                (pl.attenuation.at(d), pl.diffuse, pl.specular)
            }
            Light::Spot(sl) => {
                let Some(d) = reach(sl.position, sl.range, p) else { continue };
                (sl.attenuation.at(d), sl.diffuse, sl.specular)
            }
            Light::Directional(dl) => (1.0, dl.diffuse, dl.specular),
            Light::Ambient(_) => continue, // part of ia
        };
        sum += att * (material.kd * id + material.ks * is);
    }
    sum
}

/// The two things the per-texel code relies on: channels as long as the image and a material table
/// to index.
fn check_inputs(gbuffer: &GBuffer, scene: &Scene) -> Result<()> {
    gbuffer.check_layout("<gbuffer>")?;
    scene.require_materials("<scene>")
}

/// [`magnitude_point`] for every texel of a G-buffer, 0 for background. Returns row-major RGBA with
/// the coverage in the fourth channel, as [`shade`] does. Fails on a G-buffer whose channels are not
/// `width x height` long or a scene without materials.
pub fn magnitude(gbuffer: &GBuffer, scene: &Scene) -> Result<Vec<[f64; 4]>> {
    check_inputs(gbuffer, scene)?;
    let scene = scene.resolved();
    Ok((0..gbuffer.len())
        .map(|i| {
            let t = texel(&scene, gbuffer.position[i], gbuffer.normal[i], gbuffer.material[i]);
            let Some((p, _, m)) = t else { return [0.0; 4] };
            let c = magnitude_point(&scene, p, m);
            [c.x, c.y, c.z, 1.0]
        })
        .collect())
}

/// Shades a whole G-buffer on the CPU in f64, using every core. Returns row-major RGBA. Fails on a
/// G-buffer whose channels are not `width x height` long or a scene without materials.
pub fn shade(gbuffer: &GBuffer, scene: &Scene) -> Result<Vec<[f64; 4]>> {
    check_inputs(gbuffer, scene)?;
    let scene = scene.resolved();
    let n = gbuffer.len();
    let mut out = vec![[0.0; 4]; n];
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get()).min(n.max(1));
    let chunk = n.div_ceil(threads).max(1);
    std::thread::scope(|s| {
        for (ci, slice) in out.chunks_mut(chunk).enumerate() {
            let scene = &scene;
            s.spawn(move || {
                let base = ci * chunk;
                for (j, texel) in slice.iter_mut().enumerate() {
                    let i = base + j;
                    *texel = shade_texel(scene, gbuffer.position[i], gbuffer.normal[i], gbuffer.material[i]);
                }
            });
        }
    });
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inconsistent_inputs_are_refused_not_indexed() {
        let g = crate::synthetic::gbuffer(8, 4);
        let scene = crate::synthetic::scene(2, 1, 2.0);
        assert!(shade(&g, &scene).is_ok() && magnitude(&g, &scene).is_ok());
        let mut short = g.clone();
        short.normal.truncate(5);
        let e = shade(&short, &scene).unwrap_err().to_string();
        assert!(e.contains("normal") && e.contains("has 5 pixels"), "{e}");
        assert!(magnitude(&short, &scene).is_err());
        let mut empty = scene.clone();
        empty.materials.clear();
        let e = shade(&g, &empty).unwrap_err().to_string();
        assert!(e.contains("materials") && e.contains("empty"), "{e}");
        assert!(magnitude(&g, &empty).is_err());
        assert_eq!(shade_texel(&empty, [0.0; 3], [0.0, 0.0, 1.0], 0), [0.0; 4]);
        let e = short.check_materials(&scene, "g.exr").unwrap_err().to_string();
        assert!(e.contains("g.exr: normal"), "{e}");
    }
    use crate::model::{Attenuation, DirectionalLight, PointLight, Space};

    fn material(shininess: f64) -> Material {
        Material {
            name: None,
            ka: DVec3::new(0.1, 0.2, 0.3),
            kd: DVec3::new(0.5, 0.6, 0.7),
            ks: DVec3::new(0.3, 0.2, 0.1),
            shininess,
        }
    }

    fn scene_with(light: Light, shininess: f64) -> Scene {
        Scene {
            eye: DVec3::new(0.0, 0.0, 10.0),
            ambient: DVec3::ZERO,
            specular: SpecularModel::Phong,
            materials: vec![material(shininess)],
            lights: vec![light],
            view_to_world: None,
        }
    }

    #[test]
    fn directional_light_on_a_plane_is_kd_cos_id() {
        // Light travels along (-1, 0, -1)/sqrt2 onto the plane z = 0: N.L = cos 45 degrees.
        let light = Light::Directional(DirectionalLight {
            direction: DVec3::new(-1.0, 0.0, -1.0),
            diffuse: DVec3::ONE,
            specular: DVec3::ZERO,
            space: Space::World,
        });
        let s = scene_with(light, 8.0);
        let c = shade_point(&s, DVec3::ZERO, DVec3::Z, &s.materials[0]);
        let expect = s.materials[0].kd * std::f64::consts::FRAC_1_SQRT_2;
        assert!((c - expect).abs().max_element() < 1e-15, "{c} vs {expect}");
    }

    /// A coloured point light 2 units above the origin, att = 1/(0.25 d^2 + 0.5 d + 1).
    fn light_above() -> Light {
        Light::Point(PointLight {
            range: None,
            position: DVec3::new(0.0, 0.0, 2.0),
            diffuse: DVec3::new(1.0, 0.5, 0.25),
            specular: DVec3::new(0.5, 1.0, 2.0),
            attenuation: Attenuation { a: 0.25, b: 0.5, c: 1.0 },
            space: Space::World,
        })
    }

    #[test]
    fn point_light_above_gives_attenuation_and_mirror_specular() {
        // Light straight above P at d = 2, eye straight above too: N.L = 1, R = V, spec = 1.
        let s = scene_with(light_above(), 64.0);
        let m = &s.materials[0];
        let c = shade_point(&s, DVec3::ZERO, DVec3::Z * 3.0, m);
        let att = 1.0 / (0.25 * 4.0 + 0.5 * 2.0 + 1.0);
        let expect = att * (m.kd * DVec3::new(1.0, 0.5, 0.25) + m.ks * DVec3::new(0.5, 1.0, 2.0));
        assert!((c - expect).abs().max_element() < 1e-15, "{c} vs {expect}");
    }

    #[test]
    fn light_behind_the_surface_gives_nothing() {
        let light = Light::Point(PointLight {
            range: None,
            position: DVec3::new(0.0, 0.0, -2.0),
            diffuse: DVec3::ONE,
            specular: DVec3::ONE,
            attenuation: Attenuation::NONE,
            space: Space::World,
        });
        let s = scene_with(light, 1.0);
        assert_eq!(shade_point(&s, DVec3::ZERO, DVec3::Z, &s.materials[0]), DVec3::ZERO);
    }

    #[test]
    fn shininess_zero_gives_full_specular_wherever_lit() {
        // alpha = 0: spec = 1 even where R.V <= 0 (0^0 = 1), as long as N.L > 0.
        let light = Light::Directional(DirectionalLight {
            direction: DVec3::new(1.0, 0.0, -0.01),
            diffuse: DVec3::ZERO,
            specular: DVec3::ONE,
            space: Space::World,
        });
        let mut s = scene_with(light, 0.0);
        s.eye = DVec3::new(-100.0, 0.0, 0.001);
        let c = shade_point(&s, DVec3::ZERO, DVec3::Z, &s.materials[0]);
        assert!((c - s.materials[0].ks).abs().max_element() < 1e-15, "{c}");
    }

    #[test]
    fn directions_of_any_length_light_alike() {
        // Only the direction counts: [1e200, 0, -1e200] once squared to inf and lit nothing.
        let at = |k: f64| {
            let light = Light::Directional(DirectionalLight {
                direction: DVec3::new(-1.0, 0.0, -1.0) * k,
                diffuse: DVec3::ONE,
                specular: DVec3::ONE,
                space: Space::World,
            });
            let s = scene_with(light, 8.0);
            shade_point(&s, DVec3::ZERO, DVec3::Z, &s.materials[0])
        };
        let unit = at(1.0);
        assert!(unit.max_element() > 0.3, "{unit}");
        for k in [1e-300, 1e-30, 1e200, 1e300] {
            assert!((at(k) - unit).abs().max_element() < 1e-15, "x {k:e}: {} vs {unit}", at(k));
        }
    }

    #[test]
    fn lights_and_eyes_closer_than_coincident_are_at_the_point() {
        let lit = |h: f64, specular: f64| {
            Light::Point(PointLight {
                range: None,
                position: DVec3::new(0.0, 0.0, h),
                diffuse: DVec3::ONE,
                specular: DVec3::splat(specular),
                attenuation: Attenuation::NONE,
                space: Space::World,
            })
        };
        let light_at = |h: f64| lit(h, 0.0);
        let m = material(8.0);
        // Just beyond 2^-63 the light is straight above (N.L = 1); just inside it lies at P.
        let s = scene_with(light_at(2.0 * crate::model::COINCIDENT), 8.0);
        assert!((shade_point(&s, DVec3::ZERO, DVec3::Z, &m) - m.kd).abs().max_element() < 1e-15);
        let s = scene_with(light_at(0.5 * crate::model::COINCIDENT), 8.0);
        assert_eq!(shade_point(&s, DVec3::ZERO, DVec3::Z, &m), DVec3::ZERO);
        // An eye inside 2^-63 gives V = 0, so R.V = 0: no highlight, only the diffuse term.
        let mut s = scene_with(lit(1.0, 1.0), 8.0);
        s.eye = DVec3::new(0.0, 0.0, 0.5 * crate::model::COINCIDENT);
        assert!((shade_point(&s, DVec3::ZERO, DVec3::Z, &m) - m.kd).abs().max_element() < 1e-15);
    }

    #[test]
    fn light_at_the_point_and_eye_at_the_point_stay_finite() {
        let light = Light::Point(PointLight {
            range: None,
            position: DVec3::ZERO,
            diffuse: DVec3::ONE,
            specular: DVec3::ONE,
            attenuation: Attenuation::INVERSE_SQUARE,
            space: Space::World,
        });
        let mut s = scene_with(light, 16.0);
        s.eye = DVec3::ZERO;
        let c = shade_point(&s, DVec3::ZERO, DVec3::Z, &s.materials[0]);
        assert_eq!(c, DVec3::ZERO);
    }

    #[test]
    fn magnitude_bounds_the_sum_and_is_reached_head_on() {
        // Head on (N = L = V direction, Phong): every angular factor is 1 and the sum is the magnitude.
        let mut s = scene_with(light_above(), 64.0);
        s.ambient = DVec3::splat(0.5);
        let m = s.materials[0].clone();
        let head_on = shade_point(&s, DVec3::ZERO, DVec3::Z, &m);
        assert!((head_on - magnitude_point(&s, DVec3::ZERO, &m)).abs().max_element() < 1e-15);
        // At grazing incidence the sum is small and the magnitude is not.
        let grazing = DVec3::new(1.0, 0.0, 1e-3).normalize();
        let g = shade_point(&s, DVec3::ZERO, grazing, &m);
        let mag = magnitude_point(&s, DVec3::ZERO, &m);
        assert!(g.cmple(mag).all() && mag.x > 100.0 * (g.x - m.ka.x * 0.5), "{g} vs {mag}");
    }

    #[test]
    fn background_texels_are_zero() {
        let s = Scene::default();
        assert_eq!(shade_texel(&s, [0.0; 3], [0.0; 3], 0), [0.0; 4]);
        assert_eq!(shade_texel(&s, [f32::NAN, 0.0, 0.0], [0.0, 0.0, 1.0], 0), [0.0; 4]);
    }
}
