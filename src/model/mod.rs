//! The Phong model as plain data: materials, lights and the scene that holds them, plus their validation.
//!
//! Values are `f64` here; the GPU variants round them to their own precision when they upload them. The
//! CPU reference ([`crate::reference`]) evaluates the formula on these values directly.

mod json;

use glam::{DMat4, DVec3};

use crate::error::{Error, Result};

pub use json::{
    parse_overlay, parse_scene, parse_scene_value, scene_to_json, MaterialPatch, SceneOverlay,
    MAX_SCENE_BYTES,
};

/// Largest magnitude of any coordinate (G-buffer position, light position, eye): 2^62. Differences of
/// two such coordinates stay below 2^63, so the squared distance never overflows f32
/// (see `docs/numerics.md`).
pub const COORD_LIMIT: f64 = 4.611_686_018_427_388e18;

/// Distance below which a light or the eye lies at the shaded point (2^-63): there L = 0 (the light
/// adds nothing) or V = 0. It is where f32's squared distance becomes a denormal, with too few bits to
/// normalise the offset by; the kernels and the reference share the convention (`docs/numerics.md`).
pub const COINCIDENT: f64 = 1.084_202_172_485_504_4e-19;

/// Most lights a scene may hold. Larger scenes are refused up front; up to this many are shaded in
/// chunks of [`crate::shade::MAX_POINT_PER_CHUNK`] point lights per dispatch.
pub const MAX_LIGHTS: usize = 65_536;

/// Most materials in an f32 or f16 material table (the f64 table holds half as many).
pub const MAX_MATERIALS: usize = 1024;

/// A Phong material. All colour products are component-wise.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// Optional name (glTF material names; scene JSON overrides match on it).
    pub name: Option<String>,
    /// Ambient reflectance.
    pub ka: DVec3,
    /// Diffuse reflectance.
    pub kd: DVec3,
    /// Specular reflectance.
    pub ks: DVec3,
    /// Shininess alpha >= 0 (the specular exponent).
    pub shininess: f64,
}

impl Default for Material {
    fn default() -> Self {
        Material {
            name: None,
            ka: DVec3::splat(0.1),
            kd: DVec3::splat(0.6),
            ks: DVec3::splat(0.3),
            shininess: 32.0,
        }
    }
}

/// Attenuation coefficients: att = 1 / (a d^2 + b d + c).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Attenuation {
    /// Quadratic coefficient.
    pub a: f64,
    /// Linear coefficient.
    pub b: f64,
    /// Constant coefficient.
    pub c: f64,
}

impl Attenuation {
    /// No attenuation: att = 1.
    pub const NONE: Attenuation = Attenuation { a: 0.0, b: 0.0, c: 1.0 };
    /// Physical inverse-square falloff (glTF's punctual lights): att = 1 / d^2.
    pub const INVERSE_SQUARE: Attenuation = Attenuation { a: 1.0, b: 0.0, c: 0.0 };

    /// The attenuation factor at distance `d`, in f64.
    pub fn at(&self, d: f64) -> f64 {
        1.0 / (self.a * d * d + self.b * d + self.c)
    }

    /// True when the factor does not depend on distance (a = b = 0).
    pub fn is_constant(&self) -> bool {
        self.a == 0.0 && self.b == 0.0
    }
}

/// Which coordinate frame a light's position and direction are given in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Space {
    /// World space (the default).
    #[default]
    World,
    /// Attached to the camera: the light moves with the viewer, as in the lecture. Resolved into world
    /// space with [`Scene::view_to_world`].
    View,
}

/// A point light.
#[derive(Clone, Debug, PartialEq)]
pub struct PointLight {
    /// Position.
    pub position: DVec3,
    /// Diffuse intensity id.
    pub diffuse: DVec3,
    /// Specular intensity is.
    pub specular: DVec3,
    /// Distance attenuation.
    pub attenuation: Attenuation,
    /// Range cutoff (glTF's `range`): beyond this distance the light contributes nothing. `None`: no
    /// cutoff.
    pub range: Option<f64>,
    /// Coordinate frame of `position`.
    pub space: Space,
}

/// A directional light.
#[derive(Clone, Debug, PartialEq)]
pub struct DirectionalLight {
    /// The way the light travels; L = -normalize(direction). Not necessarily unit length, never zero.
    pub direction: DVec3,
    /// Diffuse intensity.
    pub diffuse: DVec3,
    /// Specular intensity.
    pub specular: DVec3,
    /// Coordinate frame of `direction`.
    pub space: Space,
}

/// A spot light: a point light restricted to a cone with a smooth edge (glTF's KHR_lights_punctual
/// spot). The falloff is smoothstep(cos outer, cos inner, cos theta), theta the angle between the spot
/// axis and the direction from the light to the surface.
#[derive(Clone, Debug, PartialEq)]
pub struct SpotLight {
    /// Position.
    pub position: DVec3,
    /// Axis the spot points along (need not be unit length, never zero).
    pub direction: DVec3,
    /// Diffuse intensity.
    pub diffuse: DVec3,
    /// Specular intensity.
    pub specular: DVec3,
    /// Distance attenuation.
    pub attenuation: Attenuation,
    /// Inner cone half-angle in radians: full intensity inside.
    pub inner_cone: f64,
    /// Outer cone half-angle in radians: nothing outside. inner < outer <= pi/2.
    pub outer_cone: f64,
    /// Range cutoff: beyond this distance the light contributes nothing.
    pub range: Option<f64>,
    /// Coordinate frame.
    pub space: Space,
}

impl SpotLight {
    /// The cone falloff for cos(theta) = `cos_angle`, in f64: the smoothstep of
    /// (cos - cos_outer) / (cos_inner - cos_outer). Near the axis, cos - cos_outer cancels (f64's
    /// 1e-16 against 1 - cos_outer = 5e-9 at an outer angle of 1e-4); [`SpotLight::falloff_towards`]
    /// takes the direction instead and keeps its accuracy there.
    pub fn falloff(&self, cos_angle: f64) -> f64 {
        let (ci, co) = (self.inner_cone.cos(), self.outer_cone.cos());
        smoothstep((cos_angle - co) / (ci - co))
    }

    /// The cone falloff at a point whose unit direction towards the light is `to_light`: the same
    /// smoothstep, with every cosine written as its complement 1 - cos, which is |to_light + axis|^2 / 2
    /// for the point (the axis unit) and 2 sin^2(angle / 2) for the cones, so that narrow cones stay
    /// accurate: (cos - cos_o) / (cos_i - cos_o) = (t_o - t) / (t_o - t_i).
    pub fn falloff_towards(&self, to_light: DVec3) -> f64 {
        let t = (to_light + unit_direction(self.direction)).length_squared() / 2.0;
        let complement = |angle: f64| 2.0 * (angle / 2.0).sin().powi(2);
        let (ti, to) = (complement(self.inner_cone), complement(self.outer_cone));
        smoothstep((to - t) / (to - ti))
    }
}

/// x^2 (3 - 2x) of x clamped to [0, 1] (NaN counts as 0).
fn smoothstep(x: f64) -> f64 {
    let x = if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) };
    x * x * (3.0 - 2.0 * x)
}

/// A light source.
#[derive(Clone, Debug, PartialEq)]
pub enum Light {
    /// Point source with position and attenuation.
    Point(PointLight),
    /// Distant source: parallel rays, no attenuation.
    Directional(DirectionalLight),
    /// Cone-limited point source.
    Spot(SpotLight),
    /// Uniform ambient light; all of them and the scene's `ambient` add up to ia.
    Ambient(DVec3),
}

/// The specular term of the scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum SpecularModel {
    /// max(R.V, 0)^alpha with R = 2(N.L)N - L.
    #[default]
    Phong,
    /// max(N.H, 0)^alpha with H = normalize(L + V).
    BlinnPhong,
}

impl SpecularModel {
    /// The name used in scene JSON.
    pub fn name(self) -> &'static str {
        match self {
            SpecularModel::Phong => "phong",
            SpecularModel::BlinnPhong => "blinn-phong",
        }
    }
}

/// Everything the lighting pass needs besides the G-buffer.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Eye position (V = normalize(eye - P)).
    pub eye: DVec3,
    /// Scene ambient intensity, added to every ambient light to form ia.
    pub ambient: DVec3,
    /// Phong or Blinn-Phong.
    pub specular: SpecularModel,
    /// The material table; G-buffer material indices index it.
    pub materials: Vec<Material>,
    /// The lights.
    pub lights: Vec<Light>,
    /// Camera-to-world transform for lights in [`Space::View`]. `None` means a camera at `eye` with the
    /// world's axes.
    pub view_to_world: Option<DMat4>,
}

impl Default for Scene {
    fn default() -> Self {
        Scene {
            eye: DVec3::new(0.0, -15.0, 12.0),
            ambient: DVec3::ZERO,
            specular: SpecularModel::Phong,
            materials: vec![Material::default()],
            lights: Vec::new(),
            view_to_world: None,
        }
    }
}

/// Counts of each light type in a scene.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LightCounts {
    /// Point lights.
    pub point: usize,
    /// Directional lights.
    pub directional: usize,
    /// Spot lights.
    pub spot: usize,
    /// Ambient lights.
    pub ambient: usize,
}

impl Scene {
    /// The total ambient intensity ia: the scene's `ambient` plus every ambient light.
    pub fn ambient_intensity(&self) -> DVec3 {
        self.lights.iter().fold(self.ambient, |acc, l| match l {
            Light::Ambient(c) => acc + *c,
            _ => acc,
        })
    }

    /// How many lights of each type the scene holds.
    pub fn light_counts(&self) -> LightCounts {
        let mut c = LightCounts::default();
        for l in &self.lights {
            match l {
                Light::Point(_) => c.point += 1,
                Light::Directional(_) => c.directional += 1,
                Light::Spot(_) => c.spot += 1,
                Light::Ambient(_) => c.ambient += 1,
            }
        }
        c
    }

    /// The camera-to-world transform used for view-space lights.
    pub fn view_transform(&self) -> DMat4 {
        self.view_to_world.unwrap_or_else(|| DMat4::from_translation(self.eye))
    }

    /// A copy with every view-space light moved into world space.
    pub fn resolved(&self) -> Scene {
        let m = self.view_transform();
        let mut out = self.clone();
        for l in &mut out.lights {
            match l {
                Light::Point(p) if p.space == Space::View => {
                    p.position = m.transform_point3(p.position);
                    p.space = Space::World;
                }
                Light::Directional(d) if d.space == Space::View => {
                    d.direction = unit_direction(m.transform_vector3(d.direction));
                    d.space = Space::World;
                }
                Light::Spot(s) if s.space == Space::View => {
                    s.position = m.transform_point3(s.position);
                    s.direction = unit_direction(m.transform_vector3(s.direction));
                    s.space = Space::World;
                }
                _ => {}
            }
        }
        out
    }

    /// Refuses an empty material table: every covered pixel indexes it. The least check of
    /// [`Scene::validate`], for the code that shades a scene without validating it all.
    pub fn require_materials(&self, file: &str) -> Result<()> {
        if self.materials.is_empty() {
            return Err(Error::input(file, "materials", "the material table is empty"));
        }
        Ok(())
    }

    /// Checks every value against the model's rules; `file` names the source in the error.
    pub fn validate(&self, file: &str) -> Result<()> {
        check_coord(file, "eye", self.eye)?;
        check_color(file, "ambient", self.ambient)?;
        self.require_materials(file)?;
        if self.materials.len() > MAX_MATERIALS {
            return Err(Error::Limit {
                what: format!("{file}: materials: the material count"),
                value: self.materials.len() as u64,
                limit: MAX_MATERIALS as u64,
                hint: String::new(),
            });
        }
        for (i, m) in self.materials.iter().enumerate() {
            let f = |name: &str| format!("materials[{i}].{name}");
            check_color(file, &f("ka"), m.ka)?;
            check_color(file, &f("kd"), m.kd)?;
            check_color(file, &f("ks"), m.ks)?;
            if !m.shininess.is_finite() || m.shininess < 0.0 || m.shininess > f32::MAX as f64 {
                return Err(Error::input(
                    file,
                    f("shininess"),
                    format!("must be a finite number from 0 to 3.4e38 (f32 range), got {}", num(m.shininess)),
                ));
            }
        }
        if self.lights.len() > MAX_LIGHTS {
            return Err(Error::Limit {
                what: format!("{file}: lights: the light count"),
                value: self.lights.len() as u64,
                limit: MAX_LIGHTS as u64,
                hint: "; split the scene or cull lights on the host".into(),
            });
        }
        for (i, l) in self.lights.iter().enumerate() {
            let f = |name: &str| format!("lights[{i}].{name}");
            match l {
                Light::Point(p) => {
                    check_coord(file, &f("position"), p.position)?;
                    check_color(file, &f("diffuse"), p.diffuse)?;
                    check_color(file, &f("specular"), p.specular)?;
                    check_attenuation(file, &f("attenuation"), p.attenuation)?;
                    check_range(file, &f("range"), p.range)?;
                }
                Light::Directional(d) => {
                    check_direction(file, &f("direction"), d.direction)?;
                    check_color(file, &f("diffuse"), d.diffuse)?;
                    check_color(file, &f("specular"), d.specular)?;
                }
                Light::Spot(s) => {
                    check_coord(file, &f("position"), s.position)?;
                    check_direction(file, &f("direction"), s.direction)?;
                    check_color(file, &f("diffuse"), s.diffuse)?;
                    check_color(file, &f("specular"), s.specular)?;
                    check_attenuation(file, &f("attenuation"), s.attenuation)?;
                    check_range(file, &f("range"), s.range)?;
                    let ok = s.inner_cone.is_finite()
                        && s.outer_cone.is_finite()
                        && s.inner_cone >= 0.0
                        && s.inner_cone < s.outer_cone
                        && s.outer_cone <= std::f64::consts::FRAC_PI_2;
                    if !ok {
                        // Name the angle at fault: the outer one when it alone breaks a bound (not
                        // finite, or past pi/2), else the inner one.
                        let inner_ok = s.inner_cone.is_finite() && s.inner_cone >= 0.0;
                        let outer_bad =
                            !(s.outer_cone.is_finite() && s.outer_cone <= std::f64::consts::FRAC_PI_2);
                        let field =
                            if inner_ok && outer_bad { "outer_cone_angle" } else { "inner_cone_angle" };
                        return Err(Error::input(
                            file,
                            f(field),
                            format!(
                                "cone angles must satisfy 0 <= inner < outer <= pi/2, got inner {} and outer {}",
                                s.inner_cone, s.outer_cone
                            ),
                        ));
                    }
                }
                Light::Ambient(c) => check_color(file, &f("color"), *c)?,
            }
        }
        if let Some(m) = self.view_to_world {
            if !m.is_finite() {
                return Err(Error::input(file, "camera", "the camera transform is not finite"));
            }
        }
        // A view-space light is shaded where the camera (or the eye) moves it: that world position and
        // direction must obey the same rules as a world-space light's.
        let resolved = self.resolved();
        for (i, (l, r)) in self.lights.iter().zip(&resolved.lights).enumerate() {
            let moved = |name: &str| format!("lights[{i}].{name} (in world space, moved with the viewer)");
            match (l, r) {
                (Light::Point(p), Light::Point(w)) if p.space == Space::View => {
                    check_coord(file, &moved("position"), w.position)?;
                }
                (Light::Directional(d), Light::Directional(w)) if d.space == Space::View => {
                    check_direction(file, &moved("direction"), w.direction)?;
                }
                (Light::Spot(s), Light::Spot(w)) if s.space == Space::View => {
                    check_coord(file, &moved("position"), w.position)?;
                    check_direction(file, &moved("direction"), w.direction)?;
                }
                _ => {}
            }
        }
        Ok(())
    }
}

/// `v` scaled to unit length without overflow (a camera transform with a large scale may make a
/// view-space direction long, and a scene may give a direction as [1e200, 0, -1e200]); a zero or
/// non-finite `v` is returned as it is, for validation to refuse.
pub(crate) fn unit_direction(v: DVec3) -> DVec3 {
    let k = v.abs().max_element();
    if k > 0.0 && k.is_finite() {
        (v / k).normalize()
    } else {
        v
    }
}

/// A number as a person reads it: plain when moderate, in e-notation when huge or tiny (so an error
/// message never prints a 300-digit value).
fn num(x: f64) -> String {
    if x == 0.0 || !x.is_finite() || (1e-4..1e7).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// A vector as `[x, y, z]`, each component as [`num`] writes it.
fn vec3(v: DVec3) -> String {
    format!("[{}, {}, {}]", num(v.x), num(v.y), num(v.z))
}

fn check_coord(file: &str, field: &str, v: DVec3) -> Result<()> {
    if !v.is_finite() {
        return Err(Error::input(file, field, format!("must be finite, got {}", vec3(v))));
    }
    if v.abs().max_element() > COORD_LIMIT {
        return Err(Error::input(
            file,
            field,
            format!("coordinates must be within +-2^62 (4.6e18), got {}", vec3(v)),
        ));
    }
    Ok(())
}

fn check_color(file: &str, field: &str, v: DVec3) -> Result<()> {
    if !v.is_finite() || v.min_element() < 0.0 {
        return Err(Error::input(
            file,
            field,
            format!("a colour must be finite and non-negative, got {}", vec3(v)),
        ));
    }
    if v.max_element() > f32::MAX as f64 {
        return Err(Error::input(
            file,
            field,
            format!("a colour must be below 3.4e38 (f32 range), got {}", vec3(v)),
        ));
    }
    Ok(())
}

fn check_direction(file: &str, field: &str, v: DVec3) -> Result<()> {
    if !v.is_finite() {
        return Err(Error::input(file, field, format!("must be finite, got {}", vec3(v))));
    }
    // Any other length is fine: directions are made unit length in f64 without overflow or
    // underflow (`unit_direction`) before they reach a kernel or the reference.
    if v.abs().max_element() == 0.0 {
        return Err(Error::input(file, field, "a direction must not have zero length"));
    }
    Ok(())
}

fn check_range(file: &str, field: &str, r: Option<f64>) -> Result<()> {
    match r {
        Some(r) if !(r.is_finite() && r > 0.0) => {
            Err(Error::input(file, field, format!("a range must be a finite distance > 0, got {}", num(r))))
        }
        _ => Ok(()),
    }
}

fn check_attenuation(file: &str, field: &str, a: Attenuation) -> Result<()> {
    for (v, name) in [(a.a, "a"), (a.b, "b"), (a.c, "c")] {
        if !v.is_finite() || v < 0.0 {
            return Err(Error::input(
                file,
                field,
                format!("coefficient {name} must be finite and >= 0, got {}", num(v)),
            ));
        }
        // The kernels hold the coefficients in f32: a value that f32 cannot hold as a normal number
        // would become 0 or infinity there (and "not all zero" could then be false on the device).
        if v != 0.0 && !(f32::MIN_POSITIVE as f64..=f32::MAX as f64).contains(&v) {
            return Err(Error::input(
                file,
                field,
                format!(
                    "coefficient {name} must be 0 or from 1.2e-38 to 3.4e38 (f32's normal range), got {}",
                    num(v)
                ),
            ));
        }
    }
    if a.a == 0.0 && a.b == 0.0 && a.c == 0.0 {
        return Err(Error::input(file, field, "the coefficients must not all be zero"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn view_space_lights_are_checked_where_the_viewer_moves_them() {
        let mut s = Scene { materials: vec![Material::default()], ..Scene::default() };
        s.lights.push(Light::Point(PointLight {
            space: Space::View,
            position: DVec3::ZERO,
            ..point_light()
        }));
        s.view_to_world = Some(DMat4::from_translation(DVec3::new(1e18, 0.0, 0.0)));
        s.validate("v.json").expect("within 2^62");
        // 1e20 is past the coordinate limit in world space, though (0, 0, 0) in view space is not.
        s.view_to_world = Some(DMat4::from_translation(DVec3::new(1e20, 0.0, 0.0)));
        let e = s.validate("v.json").unwrap_err().to_string();
        assert!(e.contains("v.json: lights[0].position (in world space, moved with the viewer)"), "{e}");
        // A huge scale: a view-space point light at (1, 1, 1) lands at 1e300 (refused); a direction
        // is resolved to unit length without overflow (1e300^2 made it NaN).
        s.view_to_world = Some(DMat4::from_scale(DVec3::splat(1e300)));
        s.lights[0] = Light::Point(PointLight { space: Space::View, position: DVec3::ONE, ..point_light() });
        let e = s.validate("v.json").unwrap_err().to_string();
        assert!(e.contains("lights[0].position (in world space"), "{e}");
        s.lights[0] = Light::Directional(DirectionalLight {
            direction: DVec3::new(1.0, 1.0, 1.0),
            diffuse: DVec3::ONE,
            specular: DVec3::ONE,
            space: Space::View,
        });
        s.validate("v.json").expect("a direction has no size");
        let Light::Directional(d) = &s.resolved().lights[0] else { unreachable!() };
        assert!((d.direction - DVec3::splat(1.0 / 3f64.sqrt())).length() < 1e-15, "{}", d.direction);
    }

    fn point_light() -> PointLight {
        PointLight {
            range: None,
            position: DVec3::new(1.0, 2.0, 3.0),
            diffuse: DVec3::ONE,
            specular: DVec3::ONE,
            attenuation: Attenuation::NONE,
            space: Space::World,
        }
    }

    fn point(att: Attenuation) -> Light {
        Light::Point(PointLight {
            range: None,
            position: DVec3::new(1.0, 2.0, 3.0),
            diffuse: DVec3::ONE,
            specular: DVec3::ONE,
            attenuation: att,
            space: Space::World,
        })
    }

    #[test]
    fn ambient_intensity_sums_scene_and_lights() {
        let mut s = Scene { ambient: DVec3::splat(0.05), ..Scene::default() };
        s.lights.push(Light::Ambient(DVec3::new(0.01, 0.02, 0.03)));
        s.lights.push(Light::Ambient(DVec3::new(0.1, 0.0, 0.0)));
        let ia = s.ambient_intensity();
        assert!((ia - DVec3::new(0.16, 0.07, 0.08)).abs().max_element() < 1e-15);
    }

    #[test]
    fn rejects_all_zero_attenuation_and_negative_coefficients() {
        let mut s = Scene::default();
        s.lights.push(point(Attenuation { a: 0.0, b: 0.0, c: 0.0 }));
        let e = s.validate("s.json").unwrap_err().to_string();
        assert!(e.contains("lights[0].attenuation") && e.contains("all be zero"), "{e}");
        s.lights[0] = point(Attenuation { a: -1.0, b: 0.0, c: 1.0 });
        let e = s.validate("s.json").unwrap_err().to_string();
        assert!(e.contains("coefficient a"), "{e}");
        // Coefficients the kernels' f32 cannot hold: c = 1e-40 would be "not all zero" in f64 only.
        for (att, name, shown) in [
            (Attenuation { a: 0.0, b: 0.0, c: 1e-40 }, "coefficient c", "1e-40"),
            (Attenuation { a: 1e39, b: 0.0, c: 1.0 }, "coefficient a", "1e39"),
        ] {
            s.lights[0] = point(att);
            let e = s.validate("s.json").unwrap_err().to_string();
            assert!(e.contains(name) && e.contains(shown), "{e}");
        }
        s.lights[0] = point(Attenuation { a: 0.0, b: f32::MIN_POSITIVE as f64, c: 0.0 });
        s.validate("s.json").unwrap();
    }

    #[test]
    fn rejects_shininess_beyond_f32() {
        let mut s = Scene::default();
        s.materials[0].shininess = 1e300;
        let e = s.validate("s.json").unwrap_err().to_string();
        assert!(e.contains("materials[0].shininess") && e.contains("got 1e300"), "{e}");
        s.materials[0].shininess = 3e38;
        s.validate("s.json").unwrap();
    }

    #[test]
    fn messages_show_huge_numbers_in_e_notation() {
        assert_eq!(vec3(DVec3::new(1e300, 0.5, -2.0)), "[1e300, 0.5, -2]");
        assert_eq!(num(1e-30), "1e-30");
        assert_eq!(num(f64::NAN), "NaN");
    }

    #[test]
    fn view_lights_move_with_the_camera() {
        let mut s = Scene { eye: DVec3::new(5.0, 0.0, 0.0), ..Scene::default() };
        s.lights.push(Light::Point(PointLight {
            range: None,
            position: DVec3::new(0.0, 1.0, 0.0),
            diffuse: DVec3::ONE,
            specular: DVec3::ONE,
            attenuation: Attenuation::NONE,
            space: Space::View,
        }));
        let r = s.resolved();
        match &r.lights[0] {
            Light::Point(p) => {
                assert_eq!(p.position, DVec3::new(5.0, 1.0, 0.0));
                assert_eq!(p.space, Space::World);
            }
            _ => unreachable!(),
        }
    }

    #[test]
    fn spot_falloff_is_smooth_between_the_cones() {
        let s = SpotLight {
            range: None,
            position: DVec3::ZERO,
            direction: DVec3::NEG_Z,
            diffuse: DVec3::ONE,
            specular: DVec3::ONE,
            attenuation: Attenuation::NONE,
            inner_cone: 0.2,
            outer_cone: 0.4,
            space: Space::World,
        };
        assert_eq!(s.falloff(1.0), 1.0);
        assert_eq!(s.falloff(0.5f64.cos()), 0.0);
        let mid = s.falloff(0.3f64.cos());
        assert!(mid > 0.0 && mid < 1.0);
        // The complement form agrees, and stays accurate for a cone of 1e-9 rad, where
        // cos(1e-9) rounds to 1 and cos - cos_outer is 0 / 0.
        let toward = |angle: f64| DVec3::new(-angle.sin(), 0.0, angle.cos()); // axis is -Z
        for a in [0.0, 0.1, 0.25, 0.3, 0.35, 0.5] {
            assert!((s.falloff_towards(toward(a)) - s.falloff(a.cos())).abs() < 1e-12, "{a}");
        }
        let narrow = SpotLight { inner_cone: 0.0, outer_cone: 1e-9, ..s.clone() };
        assert_eq!(narrow.falloff_towards(toward(0.0)), 1.0);
        let half = narrow.falloff_towards(toward(0.5e-9));
        // Half-way in angle is x = 1 - (1/2)^2 = 0.75 in complements: smoothstep 0.84375.
        assert!((half - 0.84375).abs() < 1e-9, "{half}");
        assert_eq!(narrow.falloff_towards(toward(2e-9)), 0.0);
        // A bad cone names the angle at fault.
        for (inner, outer, field) in
            [(0.0, 1.6, "outer_cone_angle"), (0.5, 0.3, "inner_cone_angle"), (-0.1, 0.3, "inner_cone_angle")]
        {
            let scene = Scene {
                materials: vec![Material::default()],
                lights: vec![Light::Spot(SpotLight { inner_cone: inner, outer_cone: outer, ..s.clone() })],
                ..Default::default()
            };
            let e = scene.validate("s.json").unwrap_err().to_string();
            assert!(e.contains(&format!("lights[0].{field}")), "{inner} {outer}: {e}");
        }
    }

    #[test]
    fn directions_need_only_be_nonzero_and_come_out_unit_length() {
        for k in [1e-300, 1e-30, 1.0, 1e200, 1e300] {
            let d = DVec3::new(1.0, 0.0, -1.0) * k;
            assert!(check_direction("s.json", "direction", d).is_ok(), "{k:e}");
            let u = unit_direction(d);
            assert!((u.length() - 1.0).abs() < 1e-15 && (u.x - u.z.abs()).abs() < 1e-15, "{k:e}: {u}");
        }
        assert!(check_direction("s.json", "direction", DVec3::ZERO).is_err());
    }
}
