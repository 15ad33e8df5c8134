//! The built-in synthetic G-buffer and light rig used by `vkphong bench`, the tradeoff report, the
//! criterion benches and the tests. Deterministic: the same arguments give the same data.

use glam::DVec3;

use crate::gbuffer::GBuffer;
use crate::model::{Attenuation, DirectionalLight, Light, Material, PointLight, Scene, Space, SpecularModel};

/// A small deterministic generator (SplitMix64), so results never depend on a random crate.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// Seeds the generator.
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }
}

/// Half-size of the synthetic terrain in x (the y half-size follows the aspect ratio).
const HALF_X: f64 = 10.0;

fn height(x: f64, y: f64) -> (f64, f64, f64) {
    // z = 0.6 sin(0.7x) cos(0.9y) + 0.15 sin(2.3x + 1.7y); returns (z, dz/dx, dz/dy).
    let z = 0.6 * (0.7 * x).sin() * (0.9 * y).cos() + 0.15 * (2.3 * x + 1.7 * y).sin();
    let dx = 0.6 * 0.7 * (0.7 * x).cos() * (0.9 * y).cos() + 0.15 * 2.3 * (2.3 * x + 1.7 * y).cos();
    let dy = -0.6 * 0.9 * (0.7 * x).sin() * (0.9 * y).sin() + 0.15 * 1.7 * (2.3 * x + 1.7 * y).cos();
    (z, dx, dy)
}

/// A `width` x `height` G-buffer of a wavy terrain seen from above, with four material tiles, a band of
/// background along the top (about 4% of the rows) and normals that are deliberately not unit length.
pub fn gbuffer(width: u32, height_px: u32) -> GBuffer {
    let (w, h) = (width.max(1) as usize, height_px.max(1) as usize);
    let half_y = HALF_X * h as f64 / w as f64;
    let sky_rows = h / 25;
    let mut g = GBuffer {
        width: w as u32,
        height: h as u32,
        position: vec![[0.0; 3]; w * h],
        normal: vec![[0.0; 3]; w * h],
        material: vec![0; w * h],
    };
    for j in 0..h {
        for i in 0..w {
            let k = j * w + i;
            if j < sky_rows {
                continue; // background: zero normal
            }
            let x = -HALF_X + 2.0 * HALF_X * (i as f64 + 0.5) / w as f64;
            let y = half_y - 2.0 * half_y * (j as f64 + 0.5) / h as f64;
            let (z, dx, dy) = height(x, y);
            let scale = 0.5 + 1.5 * ((i * 7 + j * 3) % 11) as f64 / 11.0; // not unit length
            g.position[k] = [x as f32, y as f32, z as f32];
            g.normal[k] = [(-dx * scale) as f32, (-dy * scale) as f32, scale as f32];
            g.material[k] = ((i * 4 / w) as u32) % 4;
        }
    }
    g
}

/// The world-to-clip transform under which [`gbuffer`] is an exact render: an orthographic camera
/// looking straight down, pixel centres at NDC ((i + 0.5) / w * 2 - 1, (j + 0.5) / h * 2 - 1) and depth
/// (2 - z) / 4. The depth G-buffer encoding reconstructs positions with its inverse. For
/// [`scaled_gbuffer`] pass the same `scale`.
pub fn view_proj(width: u32, height_px: u32, scale: f64) -> glam::DMat4 {
    let half_x = HALF_X * scale;
    let half_y = half_x * height_px.max(1) as f64 / width.max(1) as f64;
    let z = 2.0 * scale;
    glam::DMat4::from_cols(
        glam::DVec4::new(1.0 / half_x, 0.0, 0.0, 0.0),
        glam::DVec4::new(0.0, -1.0 / half_y, 0.0, 0.0),
        glam::DVec4::new(0.0, 0.0, -0.5 / z, 0.0),
        glam::DVec4::new(0.0, 0.0, 0.5, 1.0),
    )
}

/// The four materials of the synthetic scene: shininess 8, 32, 64 and 128.
pub fn materials() -> Vec<Material> {
    [
        (DVec3::new(0.8, 0.3, 0.2), 8.0),
        (DVec3::new(0.2, 0.6, 0.3), 32.0),
        (DVec3::new(0.3, 0.4, 0.8), 64.0),
        (DVec3::new(0.7, 0.7, 0.7), 128.0),
    ]
    .into_iter()
    .enumerate()
    .map(|(i, (kd, shininess))| Material {
        name: Some(format!("synthetic{i}")),
        ka: kd * 0.5,
        kd,
        ks: DVec3::splat(0.4),
        shininess,
    })
    .collect()
}

/// A scene of `points` small, spread-out point lights (candle-like: 0.05 to 0.3 units above the
/// ground, att = 1/(2500 d^2 + 1)) over the synthetic terrain scaled up `scale` times, plus a dim
/// directional light. Error-bounded culling is measured on it: at E = 1/1024 each light's cull radius is
/// about 1.2 units, so with `scale` = 10 (a 200 x 112 unit terrain) and 1024 lights the cull discs cover
/// a fifth of the ground.
pub fn spread_scene(points: usize, aspect: f64, scale: f64) -> Scene {
    let half_x = HALF_X * scale;
    let half_y = half_x / aspect.max(1e-3);
    let mut rng = Rng::new(0xc0ffee + points as u64);
    let mut lights = Vec::with_capacity(points + 2);
    for _ in 0..points {
        let x = rng.range(-half_x, half_x);
        let y = rng.range(-half_y, half_y);
        let color = DVec3::new(rng.range(1.5, 3.0), rng.range(1.5, 3.0), rng.range(1.5, 3.0));
        lights.push(Light::Point(PointLight {
            range: None,
            position: DVec3::new(x, y, height(x / scale, y / scale).0 * scale + rng.range(0.05, 0.3)),
            diffuse: color,
            specular: color,
            attenuation: Attenuation { a: 2500.0, b: 0.0, c: 1.0 },
            space: Space::World,
        }));
    }
    lights.push(Light::Directional(DirectionalLight {
        direction: DVec3::new(0.3, 0.5, -1.0),
        diffuse: DVec3::splat(0.05),
        specular: DVec3::splat(0.05),
        space: Space::World,
    }));
    lights.push(Light::Ambient(DVec3::splat(0.02)));
    Scene {
        eye: DVec3::new(0.0, -15.0 * scale, 12.0 * scale),
        ambient: DVec3::splat(0.02),
        specular: SpecularModel::Phong,
        materials: materials(),
        lights,
        view_to_world: None,
    }
}

/// [`gbuffer`] with every position scaled by `scale` (the terrain of [`spread_scene`]).
pub fn scaled_gbuffer(width: u32, height_px: u32, scale: f32) -> GBuffer {
    let mut g = gbuffer(width, height_px);
    for p in &mut g.position {
        *p = p.map(|v| v * scale);
    }
    g
}

/// The synthetic scene with `points` point lights spread over the terrain (1 to 4 units above it)
/// and `directional` directional lights. Intensities are scaled so the image stays in a displayable
/// range whatever the light count.
pub fn scene(points: usize, directional: usize, aspect: f64) -> Scene {
    let half_y = HALF_X / aspect.max(1e-3);
    let mut rng = Rng::new(0x5eed + points as u64);
    let mut lights = Vec::with_capacity(points + directional);
    let level = 3.0 / (points.max(1) as f64).sqrt();
    for _ in 0..points {
        let x = rng.range(-HALF_X, HALF_X);
        let y = rng.range(-half_y, half_y);
        let color = DVec3::new(rng.range(0.4, 1.0), rng.range(0.4, 1.0), rng.range(0.4, 1.0)) * level;
        lights.push(Light::Point(PointLight {
            range: None,
            position: DVec3::new(x, y, height(x, y).0 + rng.range(1.0, 4.0)),
            diffuse: color,
            specular: color,
            attenuation: Attenuation { a: 0.05, b: 0.1, c: 1.0 },
            space: Space::World,
        }));
    }
    for k in 0..directional {
        let t = k as f64 * 2.4;
        lights.push(Light::Directional(DirectionalLight {
            direction: DVec3::new(0.3 * t.cos(), 0.5 + 0.2 * t.sin(), -1.0),
            diffuse: DVec3::splat(0.25),
            specular: DVec3::splat(0.2),
            space: Space::World,
        }));
    }
    lights.push(Light::Ambient(DVec3::splat(0.02)));
    Scene {
        eye: DVec3::new(0.0, -15.0, 12.0),
        ambient: DVec3::splat(0.05),
        specular: SpecularModel::Phong,
        materials: materials(),
        lights,
        view_to_world: None,
    }
}
