//! Host-side packing of the kernel's uniform data and G-buffer encodings (pure, no device).
//!
//! Mirrors the std140 blocks in `glsl/shade.comp` and the buffer layouts in `glsl/include/gbuffer.glsl`.
//! Every struct is a sequence of 4-component vectors of the storage scalar: f32 for the f16 and f32
//! variants, f64 for the f64 variant. Derived values (L = -normalize(direction), 1/c, ka * ia, 0^alpha,
//! cos of the cone angles) are computed here in f64 and rounded once.

use glam::{DMat4, DVec3, Mat4};

use super::variant::{Precision, MAX_DIR_PER_CHUNK, MAX_POINT_PER_CHUNK, MAX_SPOT_PER_CHUNK};
use super::ChunkPlan;
use crate::gbuffer::{is_background, GBuffer};
use crate::model::{Light, Scene};

/// vec4s per struct, as in the GLSL.
pub const POINT_VEC4S: usize = 5;
/// vec4s per directional light.
pub const DIR_VEC4S: usize = 3;
/// vec4s per spot light.
pub const SPOT_VEC4S: usize = 7;
/// vec4s per material.
pub const MATERIAL_VEC4S: usize = 3;

/// Bytes of one storage scalar.
pub fn scalar_bytes(p: Precision) -> usize {
    match p {
        Precision::F64 => 8,
        _ => 4,
    }
}

/// Byte size of the `points` uniform block (MAX_POINT lights).
pub fn point_block_bytes(p: Precision) -> usize {
    MAX_POINT_PER_CHUNK * POINT_VEC4S * 4 * scalar_bytes(p)
}
/// Byte size of the `dirs` block.
pub fn dir_block_bytes(p: Precision) -> usize {
    MAX_DIR_PER_CHUNK * DIR_VEC4S * 4 * scalar_bytes(p)
}
/// Byte size of the `spots` block.
pub fn spot_block_bytes(p: Precision) -> usize {
    MAX_SPOT_PER_CHUNK * SPOT_VEC4S * 4 * scalar_bytes(p)
}
/// Most materials in the table for this precision (the uniform block holds 48 KiB).
pub fn max_materials(p: Precision) -> usize {
    match p {
        Precision::F64 => 512,
        _ => 1024,
    }
}
/// Byte size of the `materials` block.
pub fn material_block_bytes(p: Precision) -> usize {
    max_materials(p) * MATERIAL_VEC4S * 4 * scalar_bytes(p)
}
/// Byte size of the `frame` block (std140: eye, mat4, vec4, vec4 eye residual; eye is a dvec4 in f64).
pub fn frame_block_bytes(p: Precision) -> usize {
    match p {
        Precision::F64 => 128,
        _ => 112,
    }
}

/// What rounding `v` to the storage precision loses: v - round(v), itself rounded (0 in f64). The
/// kernel forms a light's offset from the pixel as (round(light) - P) + residual, so a light or eye
/// position far from the origin keeps about twice the storage precision where it matters, in its
/// difference from nearby pixels (docs/numerics.md, "Positions").
pub fn residual(v: DVec3, p: Precision) -> DVec3 {
    match p {
        Precision::F64 => DVec3::ZERO,
        _ => v - v.as_vec3().as_dvec3(),
    }
}

/// Rounds `n` up to a multiple of `align` (a power of two or any positive value).
pub fn align_up(n: u64, align: u64) -> u64 {
    let a = align.max(1);
    n.div_ceil(a) * a
}

/// Appends vec4s in the storage precision.
struct Writer {
    f64: bool,
    bytes: Vec<u8>,
}

impl Writer {
    fn new(p: Precision) -> Self {
        Writer { f64: p == Precision::F64, bytes: Vec::new() }
    }

    /// A point or spot light's diffuse, specular and attenuation vec4s: the colours divided by the
    /// light's [`colour_scale`] s (in diffuse.w) and a, b, c, s/c.
    fn colours_and_attenuation(&mut self, diffuse: DVec3, specular: DVec3, a: crate::model::Attenuation) {
        let s = colour_scale(diffuse, specular);
        self.v3(diffuse / s, s);
        self.v3(specular / s, 0.0);
        // s / c, held to the largest value of the kernel's type, as the kernels hold s / den: at
        // c = 1.2e-38 it passes f32, and inf would make an unlit pixel's 0 x att NaN.
        let top = if self.f64 { f64::MAX } else { f32::MAX as f64 };
        self.vec4([a.a, a.b, a.c, if a.c > 0.0 { (s / a.c).min(top) } else { 0.0 }]);
    }
    fn vec4(&mut self, v: [f64; 4]) {
        for x in v {
            if self.f64 {
                self.bytes.extend_from_slice(&x.to_le_bytes());
            } else {
                self.bytes.extend_from_slice(&(x as f32).to_le_bytes());
            }
        }
    }
    fn v3(&mut self, v: DVec3, w: f64) {
        self.vec4([v.x, v.y, v.z, w]);
    }
    fn pad_to(&mut self, len: usize) {
        if self.bytes.len() < len {
            self.bytes.resize(len, 0);
        }
    }
}

/// The scene's lights split by type, in scene order (the scene must be resolved to world space).
pub struct SortedLights<'a> {
    /// Point lights.
    pub points: Vec<&'a crate::model::PointLight>,
    /// Directional lights.
    pub dirs: Vec<&'a crate::model::DirectionalLight>,
    /// Spot lights.
    pub spots: Vec<&'a crate::model::SpotLight>,
}

/// Splits the lights by type.
pub fn sort_lights(scene: &Scene) -> SortedLights<'_> {
    let mut s = SortedLights { points: Vec::new(), dirs: Vec::new(), spots: Vec::new() };
    for l in &scene.lights {
        match l {
            Light::Point(p) => s.points.push(p),
            Light::Directional(d) => s.dirs.push(d),
            Light::Spot(sp) => s.spots.push(sp),
            Light::Ambient(_) => {}
        }
    }
    s
}

/// The part of `range` that `items` has (a plan made for another scene may name more).
fn clamped<'a, T>(items: &'a [T], range: &std::ops::Range<usize>) -> &'a [T] {
    let end = range.end.min(items.len());
    &items[range.start.min(end)..end]
}

/// The squared range cutoff stored in position.w (+inf without a range).
fn range_squared(range: Option<f64>) -> f64 {
    range.map_or(f64::INFINITY, |r| r * r)
}

/// The packed light blocks: one block per chunk and type, each `stride` bytes apart.
pub struct PackedLights {
    /// All point blocks.
    pub points: Vec<u8>,
    /// All directional blocks.
    pub dirs: Vec<u8>,
    /// All spot blocks.
    pub spots: Vec<u8>,
    /// Distance between consecutive chunks' point blocks.
    pub point_stride: u64,
    /// Same for directional blocks.
    pub dir_stride: u64,
    /// Same for spot blocks.
    pub spot_stride: u64,
}

/// The power of two s that a point or spot light's colours are divided by in the light blocks, and its
/// attenuation multiplied by (the kernel computes att = s / den, and the host s / c; `diffuse.w` holds
/// s): about its brightest colour component where that is at least 2, else 1. The products att x
/// colour are unchanged (s is a power of two), but the kernel's flush of attenuations below 2^-60
/// (FLUSH_LIMIT, which keeps denormals away) then drops at most 2^-60 x 2 per light however bright
/// the light is: with the colour in the block, a light of colour 1e30 at att 1e-30 was dropped whole.
pub fn colour_scale(diffuse: DVec3, specular: DVec3) -> f64 {
    let m = diffuse.max_element().max(specular.max_element());
    if m >= 2.0 && m.is_finite() {
        // floor(log2 m) <= 127 for m below 2^128, so s is an f32 (and f64) power of two.
        2f64.powi((m.log2().floor() as i32).min(127))
    } else {
        1.0
    }
}

/// A light is bright, for the kernel's flush of tiny specular powers, from 2^40: a point or spot
/// light whose (colour-scaled) attenuation reaches it, a directional light whose specular colour does
/// (mirrors BRIGHT_ATTENUATION in glsl/include/precision.glsl).
pub const BRIGHT: f64 = 1099511627776.0;

/// The power below which a directional light's specular power is flushed to 0 (its block's
/// direction.w; point and spot lights get theirs from their attenuation, `power_min` in
/// glsl/include/phong.glsl). The flush keeps denormals (about 100 cycles an operation on x86) out of
/// the kernel: 2^-60, which drops at most 2^-60 x is per light (below 2^-20 for is < 2^40). A light
/// whose specular colour reaches [`BRIGHT`] (largest component M) keeps its powers lower: down to the
/// least power of two p with p x c >= 2^-126 for its smallest non-zero component c, so that is x p
/// stays a normal number too (a directional light's colours are not colour-scaled), but never above
/// 2^-30 / M, so that it drops at most max(2^-30, 2^-125 x M) -- accuracy first: a dim component far
/// below M (1e-30 beside 1e30) then meets denormals, which cost time, not accuracy. Always within
/// [2^-126, 2^-60]. (f64 kernels read no flush.)
pub fn dir_power_min(specular: DVec3) -> f64 {
    const DIM: f64 = 8.673617379884035e-19; // 2^-60
    let largest = specular.max_element();
    if largest < BRIGHT {
        return DIM;
    }
    let smallest = specular.to_array().into_iter().filter(|&c| c > 0.0).fold(f64::INFINITY, f64::min);
    // 2^ceil(log2(2^-126 / smallest)), capped at 2^floor(log2(2^-30 / largest)); both <= 2^-70 here
    // (largest >= 2^40), and at least 2^-126 (the components are at most f32::MAX).
    let normal = (-126.0 - smallest.log2()).ceil();
    let accurate = (-30.0 - largest.log2()).floor();
    2f64.powi(normal.min(accurate).clamp(-126.0, -60.0) as i32)
}

/// Packs every chunk's lights. `uniform_align` is minUniformBufferOffsetAlignment. `plan` is the
/// scene's ([`ChunkPlan::new`] of its light counts); a chunk's range past the scene's lights packs
/// only the lights that exist.
pub fn pack_lights(scene: &Scene, plan: &ChunkPlan, p: Precision, uniform_align: u64) -> PackedLights {
    let lights = sort_lights(scene);
    let point_stride = align_up(point_block_bytes(p) as u64, uniform_align);
    let dir_stride = align_up(dir_block_bytes(p) as u64, uniform_align);
    let spot_stride = align_up(spot_block_bytes(p) as u64, uniform_align);
    let n = plan.chunks.len().max(1);
    let mut points = Writer::new(p);
    let mut dirs = Writer::new(p);
    let mut spots = Writer::new(p);
    for (ci, chunk) in plan.chunks.iter().enumerate() {
        points.pad_to(ci * point_stride as usize);
        for l in clamped(&lights.points, &chunk.points) {
            points.v3(l.position, range_squared(l.range));
            points.colours_and_attenuation(l.diffuse, l.specular, l.attenuation);
            points.v3(residual(l.position, p), 0.0);
        }
        dirs.pad_to(ci * dir_stride as usize);
        for l in clamped(&lights.dirs, &chunk.dirs) {
            dirs.v3(-crate::model::unit_direction(l.direction), dir_power_min(l.specular));
            dirs.v3(l.diffuse, 0.0);
            dirs.v3(l.specular, 0.0);
        }
        spots.pad_to(ci * spot_stride as usize);
        for l in clamped(&lights.spots, &chunk.spots) {
            spots.v3(l.position, range_squared(l.range));
            spots.colours_and_attenuation(l.diffuse, l.specular, l.attenuation);
            spots.v3(residual(l.position, p), 0.0);
            // The cone as complements t = 1 - cos = 2 sin^2(angle / 2), exact near 0 (spot_falloff).
            let t = |angle: f64| 2.0 * (0.5 * angle).sin().powi(2);
            let (ti, to) = (t(l.inner_cone), t(l.outer_cone));
            spots.v3(crate::model::unit_direction(l.direction), to);
            spots.vec4([ti, 1.0 / (to - ti), 0.0, 0.0]);
        }
    }
    // Every dispatch binds a whole block, so the last chunk's block is complete.
    points.pad_to(n * point_stride as usize);
    dirs.pad_to(n * dir_stride as usize);
    spots.pad_to(n * spot_stride as usize);
    PackedLights {
        points: points.bytes,
        dirs: dirs.bytes,
        spots: spots.bytes,
        point_stride,
        dir_stride,
        spot_stride,
    }
}

/// First specialisation-constant id of the baked-lights kernel (mirrors `BAKE_BASE` in build.rs).
pub const BAKE_BASE: u32 = 100;
/// Id of the first directional light's first word: after every point slot.
pub const BAKE_DIR_BASE: u32 = BAKE_BASE + (MAX_POINT_PER_CHUNK * POINT_VEC4S * 4) as u32;
/// Id of the first spot light's first word.
pub const BAKE_SPOT_BASE: u32 = BAKE_DIR_BASE + (MAX_DIR_PER_CHUNK * DIR_VEC4S * 4) as u32;
/// One past the last id.
pub const BAKE_END: u32 = BAKE_SPOT_BASE + (MAX_SPOT_PER_CHUNK * SPOT_VEC4S * 4) as u32;

/// The specialisation constants of chunk `ci` of the baked-lights kernel (f32 only): (id, bits) for
/// every word of its lights, taken from the same packed blocks the uniform buffers would hold, so the
/// two kernels see identical values. Slots past the chunk's light counts are left out (the kernel never
/// reads them). `packed` is [`pack_lights`] of the scene `plan` was made for; a chunk or words past
/// what it holds give no constants.
pub fn baked_constants(packed: &PackedLights, plan: &ChunkPlan, ci: usize) -> Vec<(u32, u32)> {
    let Some(chunk) = plan.chunks.get(ci) else { return Vec::new() };
    let mut out = Vec::new();
    let mut take = |bytes: &[u8], start: u64, words: usize, base: u32| {
        let start = start as usize;
        let block = bytes.get(start..start.saturating_add(4 * words)).unwrap_or_default();
        for (i, w) in block.chunks_exact(4).enumerate() {
            out.push((base + i as u32, u32::from_le_bytes([w[0], w[1], w[2], w[3]])));
        }
    };
    take(&packed.points, ci as u64 * packed.point_stride, chunk.points.len() * POINT_VEC4S * 4, BAKE_BASE);
    take(&packed.dirs, ci as u64 * packed.dir_stride, chunk.dirs.len() * DIR_VEC4S * 4, BAKE_DIR_BASE);
    take(&packed.spots, ci as u64 * packed.spot_stride, chunk.spots.len() * SPOT_VEC4S * 4, BAKE_SPOT_BASE);
    out
}

/// First specialisation-constant id of a baked material table (mirrors build.rs): the 12 words of
/// material k's std140 block are ids `MATERIAL_BAKE_BASE + 12 k ..`.
pub const MATERIAL_BAKE_BASE: u32 = 3000;
/// The most materials a kernel bakes (`BAKED_MATERIALS` <= this).
pub const MATERIAL_BAKE_MAX: usize = 8;
/// Id of material k's integer exponent: `EXPONENT_BAKE_BASE + k`.
pub const EXPONENT_BAKE_BASE: u32 = MATERIAL_BAKE_BASE + (MATERIAL_BAKE_MAX * MATERIAL_VEC4S * 4) as u32;

/// The specialisation constants of a baked material table (f32 kernels): (id, bits) for every
/// word of [`pack_materials`]' blocks, so the baked and the uniform kernels see identical values, and
/// with `exponents` the integer exponent of each material. `None` when the table has more than
/// [`MATERIAL_BAKE_MAX`] entries (or none).
pub fn baked_material_constants(scene: &Scene, exponents: Option<&[u32]>) -> Option<Vec<(u32, u32)>> {
    let n = scene.materials.len();
    if n == 0 || n > MATERIAL_BAKE_MAX {
        return None;
    }
    let bytes = pack_materials(scene, Precision::F32);
    let words = n * MATERIAL_VEC4S * 4;
    let mut out: Vec<(u32, u32)> = bytes[..4 * words]
        .chunks_exact(4)
        .enumerate()
        .map(|(i, w)| (MATERIAL_BAKE_BASE + i as u32, u32::from_le_bytes([w[0], w[1], w[2], w[3]])))
        .collect();
    if let Some(e) = exponents {
        out.extend(e.iter().take(n).enumerate().map(|(k, &e)| (EXPONENT_BAKE_BASE + k as u32, e)));
    }
    Some(out)
}

/// Packs every point light for the culling kernel (std430, same struct as the uniform blocks) with
/// the squared cull radius for `epsilon` in position.w (+inf: never culled) and the squared range in
/// position_lo.w (+inf: none; the tail estimate leaves a light out beyond it). f32 only.
pub fn pack_cull_lights(scene: &Scene, epsilon: f64) -> Vec<u8> {
    let lights = sort_lights(scene);
    let mut w = Writer::new(Precision::F32);
    for l in &lights.points {
        let a = l.attenuation;
        let coef = super::variant::max_contribution(scene, l.diffuse, l.specular);
        // The tiles test the f32 position without its residual, which moves the light by up to half
        // an ulp of its coordinates: the radius grows by that much.
        let lo = residual(l.position, Precision::F32);
        // A range cutoff shrinks the cull sphere too (the kernel tests d^2 <= range^2 per pixel,
        // from the true position), to the range plus the same residual.
        let r =
            super::variant::cull_radius(a, coef, epsilon).min(l.range.unwrap_or(f64::INFINITY)) + lo.length();
        let r2 = if r.is_finite() { (r * r).min(f32::MAX as f64) } else { f64::INFINITY };
        w.v3(l.position, r2);
        w.colours_and_attenuation(l.diffuse, l.specular, a);
        w.v3(lo, range_squared(l.range));
    }
    w.pad_to(80);
    w.bytes
}

/// Packs the material table (ambient term ka * ia precomputed per material).
pub fn pack_materials(scene: &Scene, p: Precision) -> Vec<u8> {
    let ia = scene.ambient_intensity();
    let mut w = Writer::new(p);
    for m in &scene.materials {
        w.v3(m.ka * ia, 0.0);
        w.v3(m.kd, m.shininess);
        w.v3(m.ks, if m.shininess == 0.0 { 1.0 } else { 0.0 });
    }
    w.pad_to(material_block_bytes(p));
    w.bytes
}

/// Packs the frame block: eye, inverse view-projection (depth layout) and the full image size.
pub fn pack_frame(eye: DVec3, inv_view_proj: Option<DMat4>, full: (u32, u32), p: Precision) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(frame_block_bytes(p));
    if p == Precision::F64 {
        for x in [eye.x, eye.y, eye.z, 0.0] {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
    } else {
        for x in [eye.x, eye.y, eye.z, 0.0] {
            bytes.extend_from_slice(&(x as f32).to_le_bytes());
        }
    }
    let m: Mat4 = inv_view_proj.unwrap_or(DMat4::IDENTITY).as_mat4();
    for x in m.to_cols_array() {
        bytes.extend_from_slice(&x.to_le_bytes());
    }
    let (w, h) = (full.0.max(1) as f32, full.1.max(1) as f32);
    for x in [w, h, 1.0 / w, 1.0 / h] {
        bytes.extend_from_slice(&x.to_le_bytes());
    }
    let lo = residual(eye, p).as_vec3();
    for x in [lo.x, lo.y, lo.z, 0.0] {
        bytes.extend_from_slice(&x.to_le_bytes());
    }
    bytes.resize(frame_block_bytes(p), 0);
    bytes
}

/// G-buffer encodings of the buffer path (see `docs/gbuffer.md`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BufferEncoding {
    /// vec4 {P, material}, vec4 {N, 0}: 32 bytes per pixel, exact.
    F32,
    /// vec4 {P, material}, 3 x f16 normal (normalised before rounding): 24 bytes per pixel.
    F16Normal,
    /// vec4 {P, material}, octahedral 2 x 16-bit snorm normal: 20 bytes per pixel.
    OctNormal,
    /// uvec4 {depth, octahedral normal, material, 0}: 16 bytes per pixel; positions reconstructed from
    /// depth and the inverse view-projection.
    DepthOct,
}

impl BufferEncoding {
    /// Every encoding.
    pub const ALL: [BufferEncoding; 4] =
        [BufferEncoding::F32, BufferEncoding::F16Normal, BufferEncoding::OctNormal, BufferEncoding::DepthOct];

    /// Bytes per pixel of each binding (position binding 5, normal binding 6; 0 = unused).
    pub fn strides(self) -> (u64, u64) {
        match self {
            BufferEncoding::F32 => (16, 16),
            BufferEncoding::F16Normal => (16, 8),
            BufferEncoding::OctNormal => (16, 4),
            BufferEncoding::DepthOct => (16, 0),
        }
    }

    /// Texel formats of the position and normal views (`None`: no normal binding).
    pub fn formats(self) -> (ash::vk::Format, Option<ash::vk::Format>) {
        use ash::vk::Format;
        match self {
            BufferEncoding::F32 => (Format::R32G32B32A32_SFLOAT, Some(Format::R32G32B32A32_SFLOAT)),
            BufferEncoding::F16Normal => (Format::R32G32B32A32_SFLOAT, Some(Format::R16G16B16A16_SFLOAT)),
            BufferEncoding::OctNormal => (Format::R32G32B32A32_SFLOAT, Some(Format::R32_UINT)),
            BufferEncoding::DepthOct => (Format::R32G32B32A32_UINT, None),
        }
    }

    /// Total bytes per pixel.
    pub fn bytes_per_pixel(self) -> u64 {
        let (a, b) = self.strides();
        a + b
    }

    /// Name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            BufferEncoding::F32 => "f32",
            BufferEncoding::F16Normal => "f16-normal",
            BufferEncoding::OctNormal => "oct-normal",
            BufferEncoding::DepthOct => "depth-oct",
        }
    }

    /// Parses [`BufferEncoding::name`].
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.name() == s)
    }

    /// Shader variant suffix.
    pub(crate) fn shader_tag(self) -> &'static str {
        match self {
            BufferEncoding::F32 => "buf",
            BufferEncoding::F16Normal => "buf16",
            BufferEncoding::OctNormal => "bufoct",
            BufferEncoding::DepthOct => "bufdepth",
        }
    }
}

/// Octahedral encoding of a normal into 2 x 16-bit snorm (x in the low half). Of the four neighbouring
/// quantisations it keeps the one whose decoded direction is closest (the "precise" variant of Cigolle
/// et al.). Zero or non-finite normals give the background code.
pub fn oct_encode(n: [f32; 3]) -> u32 {
    let [x, y, z] = n.map(|v| v as f64);
    let l1 = x.abs() + y.abs() + z.abs();
    if !(l1 > 0.0 && l1.is_finite()) {
        return OCT_BACKGROUND;
    }
    let (mut u, mut v) = (x / l1, y / l1);
    if z < 0.0 {
        let (ou, ov) = (u, v);
        u = (1.0 - ov.abs()) * if ou >= 0.0 { 1.0 } else { -1.0 };
        v = (1.0 - ou.abs()) * if ov >= 0.0 { 1.0 } else { -1.0 };
    }
    let len = (x * x + y * y + z * z).sqrt();
    let target = [x / len, y / len, z / len];
    let pack = |qu: f64, qv: f64| ((qu as i16) as u16 as u32) | (((qv as i16) as u16 as u32) << 16);
    let (su, sv) = (u.clamp(-1.0, 1.0) * 32767.0, v.clamp(-1.0, 1.0) * 32767.0);
    let mut best = (f64::NEG_INFINITY, pack(su.round(), sv.round()));
    for qu in [su.floor(), su.ceil()] {
        for qv in [sv.floor(), sv.ceil()] {
            let code = pack(qu.clamp(-32767.0, 32767.0), qv.clamp(-32767.0, 32767.0));
            let d = oct_decode(code);
            let dl = d.iter().map(|c| (*c as f64).powi(2)).sum::<f64>().sqrt();
            let dot = (0..3).map(|k| d[k] as f64 * target[k]).sum::<f64>() / dl;
            if dot > best.0 {
                best = (dot, code);
            }
        }
    }
    best.1
}

/// The octahedral code that marks a background pixel.
pub const OCT_BACKGROUND: u32 = 0x8000_8000;

/// The push constants of the lighting, tail-prepass, copy and baseline kernels: the `Push` block of
/// `glsl/include/gbuffer.glsl` (repeated in `copy.comp` and `baseline.comp`), member for member.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct KernelPush {
    /// Band size in pixels.
    pub extent: [u32; 2],
    /// Band origin within the full image.
    pub origin: [u32; 2],
    /// Buffer elements per band row.
    pub row_stride: u32,
    /// Buffer element of the band's first pixel.
    pub base_index: u32,
    /// Material count - 1: indices are clamped to the table.
    pub material_max: u32,
    /// Culling: first point light of this dispatch in the cull list.
    pub light_base: u32,
    /// Culling (and the baseline kernel): point lights of this dispatch.
    pub light_count: u32,
    /// Culling: the bound E, as f32 bits.
    pub cull_epsilon: u32,
}

/// Bytes of [`KernelPush`], the push-constant range of the kernels' pipeline layouts.
pub const KERNEL_PUSH_BYTES: u32 = 40;
const _: () = assert!(std::mem::size_of::<KernelPush>() == KERNEL_PUSH_BYTES as usize);

/// Decodes [`oct_encode`] (not unit length; callers normalise), as the shader does.
pub fn oct_decode(code: u32) -> [f32; 3] {
    let s = |h: u32| ((h as u16 as i16) as f32 / 32767.0).max(-1.0);
    let (ex, ey) = (s(code & 0xffff), s(code >> 16));
    let mut v = [ex, ey, 1.0 - ex.abs() - ey.abs()];
    let t = (-v[2]).max(0.0);
    v[0] += if v[0] >= 0.0 { -t } else { t };
    v[1] += if v[1] >= 0.0 { -t } else { t };
    v
}

/// Encodes rows `rows` of a G-buffer into the bytes of the two position/normal bindings. For
/// [`BufferEncoding::DepthOct`], `view_proj` maps world positions to clip space.
pub fn encode_gbuffer(
    g: &GBuffer,
    rows: std::ops::Range<u32>,
    encoding: BufferEncoding,
    view_proj: Option<DMat4>,
) -> crate::Result<(Vec<u8>, Vec<u8>)> {
    g.check_layout("<gbuffer>")?;
    if rows.start > rows.end || rows.end > g.height {
        return Err(crate::Error::Usage(format!(
            "rows {}..{} are not within the G-buffer's {} rows",
            rows.start, rows.end, g.height
        )));
    }
    let (sp, sn) = encoding.strides();
    let count = (rows.end - rows.start) as usize * g.width as usize;
    let mut pos = vec![0u8; count * sp as usize];
    let mut nrm = vec![0u8; count * sn as usize];
    encode_into(g, rows.start as usize * g.width as usize, count, encoding, view_proj, &mut pos, &mut nrm);
    Ok((pos, nrm))
}

/// Encodes `count` pixels starting at pixel `first` into `pos` and `nrm` (sized by
/// [`BufferEncoding::strides`]), using every core. Used to write straight into mapped device memory.
/// The caller checked the G-buffer's layout and sized the slices (the engine does both).
pub(crate) fn encode_into(
    g: &GBuffer,
    first: usize,
    count: usize,
    encoding: BufferEncoding,
    view_proj: Option<DMat4>,
    pos: &mut [u8],
    nrm: &mut [u8],
) {
    let (sp, sn) = encoding.strides();
    let (sp, sn) = (sp as usize, sn as usize);
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get()).clamp(1, 8);
    let per = count.div_ceil(threads).max(1);
    let vp = view_proj.unwrap_or(DMat4::IDENTITY);
    std::thread::scope(|scope| {
        let mut pos_rest = &mut pos[..count * sp];
        let mut nrm_rest = &mut nrm[..count * sn];
        let mut start = 0;
        while start < count {
            let n = per.min(count - start);
            let (p_chunk, p_tail) = std::mem::take(&mut pos_rest).split_at_mut(n * sp);
            let (n_chunk, n_tail) = std::mem::take(&mut nrm_rest).split_at_mut(n * sn);
            pos_rest = p_tail;
            nrm_rest = n_tail;
            let base = first + start;
            scope.spawn(move || encode_range(g, base, n, encoding, &vp, p_chunk, n_chunk));
            start += n;
        }
    });
}

fn put4(dst: &mut [u8], v: [u32; 4]) {
    for (k, x) in v.iter().enumerate() {
        dst[k * 4..k * 4 + 4].copy_from_slice(&x.to_le_bytes());
    }
}

fn encode_range(
    g: &GBuffer,
    first: usize,
    n: usize,
    encoding: BufferEncoding,
    vp: &DMat4,
    pos: &mut [u8],
    nrm: &mut [u8],
) {
    let (sp, sn) = encoding.strides();
    let (sp, sn) = (sp as usize, sn as usize);
    for j in 0..n {
        let i = first + j;
        let (p, nv, m) = (g.position[i], g.normal[i], g.material[i]);
        let pd = &mut pos[j * sp..(j + 1) * sp];
        match encoding {
            BufferEncoding::DepthOct => {
                let background = is_background(p, nv);
                let depth = if background {
                    1.0f32
                } else {
                    let c = *vp * glam::DVec4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
                    (c.z / c.w) as f32
                };
                let code = if background { OCT_BACKGROUND } else { oct_encode(nv) };
                put4(pd, [depth.to_bits(), code, m, 0]);
            }
            _ => {
                put4(pd, [p[0].to_bits(), p[1].to_bits(), p[2].to_bits(), (m as f32).to_bits()]);
                let nd = &mut nrm[j * sn..(j + 1) * sn];
                match encoding {
                    BufferEncoding::F32 => put4(nd, [nv[0].to_bits(), nv[1].to_bits(), nv[2].to_bits(), 0]),
                    BufferEncoding::F16Normal => {
                        let nv = f16_ready_normal(nv);
                        let h = |v: f32| f32_to_f16(v) as u32;
                        nd[0..4].copy_from_slice(&(h(nv[0]) | (h(nv[1]) << 16)).to_le_bytes());
                        nd[4..8].copy_from_slice(&h(nv[2]).to_le_bytes());
                    }
                    BufferEncoding::OctNormal => {
                        let code = if is_background(p, nv) { OCT_BACKGROUND } else { oct_encode(nv) };
                        nd.copy_from_slice(&code.to_le_bytes());
                    }
                    BufferEncoding::DepthOct => {}
                }
            }
        }
    }
}

/// A normal as the f16-normal encoding stores it: a finite, non-zero normal is normalised first (in
/// f64), since f16's range (6e-8 to 65504) would flush a short one to zero or a long one to infinity,
/// which the kernel reads as background. Zero and non-finite normals are kept as they are, so they
/// still mark background.
fn f16_ready_normal(n: [f32; 3]) -> [f32; 3] {
    let [x, y, z] = n.map(|v| v as f64);
    let len = (x * x + y * y + z * z).sqrt();
    if len > 0.0 && len.is_finite() {
        [(x / len) as f32, (y / len) as f32, (z / len) as f32]
    } else {
        n
    }
}

/// IEEE half from f32, round to nearest even; overflow goes to infinity, NaN stays NaN.
pub fn f32_to_f16(v: f32) -> u16 {
    let b = v.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let exp = ((b >> 23) & 0xff) as i32;
    let man = b & 0x7f_ffff;
    if exp == 0xff {
        return sign | 0x7c00 | if man != 0 { 0x200 } else { 0 };
    }
    let e = exp - 127 + 15;
    if e >= 0x1f {
        return sign | 0x7c00;
    }
    if e <= 0 {
        if e < -10 {
            return sign;
        }
        let m = man | 0x80_0000;
        let shift = (14 - e) as u32;
        let half = 1u32 << (shift - 1);
        let rounded = (m + half - 1 + ((m >> shift) & 1)) >> shift;
        return sign | rounded as u16;
    }
    let rounded = man + 0xfff + ((man >> 13) & 1);
    if rounded & 0x80_0000 != 0 {
        let e2 = e + 1;
        if e2 >= 0x1f {
            return sign | 0x7c00;
        }
        return sign | ((e2 as u16) << 10);
    }
    sign | ((e as u16) << 10) | (rounded >> 13) as u16
}

/// f32 from IEEE half.
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h & 0x8000) as u32) << 16;
    let exp = ((h >> 10) & 0x1f) as u32;
    let man = (h & 0x3ff) as u32;
    let bits = match (exp, man) {
        (0, 0) => sign,
        (0, m) => {
            // subnormal: renormalise
            let mut e = 127 - 15 + 1;
            let mut m = m;
            while m & 0x400 == 0 {
                m <<= 1;
                e -= 1;
            }
            sign | ((e as u32) << 23) | ((m & 0x3ff) << 13)
        }
        (0x1f, m) => sign | 0x7f80_0000 | (m << 13),
        (e, m) => sign | ((e + 127 - 15) << 23) | (m << 13),
    };
    f32::from_bits(bits)
}

#[cfg(test)]
mod tests {
    /// The members of a GLSL `layout(push_constant) uniform Push { ... }` block, in order.
    fn push_members(glsl: &str) -> Vec<String> {
        let start = glsl.find("uniform Push {").expect("a Push block") + "uniform Push {".len();
        let body = &glsl[start..start + glsl[start..].find('}').expect("its end")];
        body.split(';')
            .filter_map(|decl| {
                let decl: String = decl.lines().map(|l| l.split("//").next().unwrap_or("")).collect();
                decl.split_whitespace().last().map(str::to_string)
            })
            .collect()
    }

    #[test]
    fn kernel_push_mirrors_every_shaders_push_block() {
        let expected = [
            "extent",
            "origin",
            "row_stride",
            "base_index",
            "material_max",
            "light_base",
            "light_count",
            "cull_epsilon",
        ];
        assert_eq!(push_members(include_str!("../../glsl/include/gbuffer.glsl")), expected);
        // The simple kernels name the last member pad0.
        for glsl in [include_str!("../../glsl/copy.comp"), include_str!("../../glsl/baseline.comp")] {
            assert_eq!(push_members(glsl)[..7], expected[..7]);
        }
        let p = KernelPush {
            extent: [1, 2],
            origin: [3, 4],
            row_stride: 5,
            base_index: 6,
            material_max: 7,
            light_base: 8,
            light_count: 9,
            cull_epsilon: 10,
        };
        assert_eq!(bytemuck::cast::<KernelPush, [u32; 10]>(p), [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]);
    }

    use super::*;

    #[test]
    fn block_sizes_match_the_glsl() {
        // std140 sizes of the blocks declared in glsl/shade.comp.
        assert_eq!(point_block_bytes(Precision::F32), 64 * 80);
        assert_eq!(dir_block_bytes(Precision::F32), 16 * 48);
        assert_eq!(spot_block_bytes(Precision::F32), 16 * 112);
        assert_eq!(material_block_bytes(Precision::F32), 1024 * 48);
        assert_eq!(point_block_bytes(Precision::F64), 64 * 160);
        assert_eq!(frame_block_bytes(Precision::F32), 16 + 64 + 16 + 16);
        assert_eq!(material_block_bytes(Precision::F64), 512 * 96);
        assert!(material_block_bytes(Precision::F64) <= 65536);
    }

    #[test]
    fn baked_constants_are_the_chunks_uniform_words() {
        use crate::model::{Attenuation, DirectionalLight, PointLight, Space};
        // build.rs generated as many ids.
        assert_eq!(BAKE_END, 100 + 64 * 20 + 16 * 12 + 16 * 28);
        assert_eq!(BAKE_END, crate::shaders::BAKE_END);
        let point = |x: f64| {
            Light::Point(PointLight {
                position: DVec3::new(x, 0.1, 2.0),
                diffuse: DVec3::new(0.5, 0.25, 1.0),
                specular: DVec3::ONE,
                attenuation: Attenuation { a: 0.5, b: 0.0, c: 2.0 },
                range: None,
                space: Space::World,
            })
        };
        let mut scene = Scene { lights: (0..70).map(|i| point(i as f64)).collect(), ..Default::default() };
        scene.lights.push(Light::Directional(DirectionalLight {
            direction: DVec3::new(0.0, 0.0, -2.0),
            diffuse: DVec3::splat(0.3),
            specular: DVec3::splat(0.2),
            space: Space::World,
        }));
        let plan = ChunkPlan::for_scene(&scene);
        assert_eq!(plan.chunks.len(), 2);
        let packed = pack_lights(&scene, &plan, Precision::F32, 256);
        for (ci, chunk) in plan.chunks.iter().enumerate() {
            let c = baked_constants(&packed, &plan, ci);
            let words = chunk.points.len() * 20 + chunk.dirs.len() * 12;
            assert_eq!(c.len(), words, "chunk {ci}");
            let get = |id: u32| c.iter().find(|(i, _)| *i == id).map(|(_, b)| f32::from_bits(*b));
            // Each chunk's first point light starts at the base id: its x is its index in the scene.
            let first = chunk.points.start as f32;
            assert_eq!(get(BAKE_BASE), Some(first), "chunk {ci}");
            assert_eq!(get(BAKE_BASE + 4), Some(0.5)); // diffuse.r
            assert_eq!(get(BAKE_BASE + 15), Some(0.5)); // 1/c
            assert_eq!(get(BAKE_BASE + 20), (chunk.points.len() > 1).then_some(first + 1.0));
            // position.w: no range is +inf; position_lo.y: the residual of 0.1 in f32.
            assert_eq!(get(BAKE_BASE + 3), Some(f32::INFINITY));
            assert_eq!(get(BAKE_BASE + 17), Some(residual(DVec3::splat(0.1), Precision::F32).y as f32));
            // The directional light: L = -normalize(direction), in the chunk that holds it.
            assert_eq!(get(BAKE_DIR_BASE + 2), (!chunk.dirs.is_empty()).then_some(1.0));
            // direction.w: the power's flush, 2^-60 for a light of specular colour below 2^40.
            assert_eq!(get(BAKE_DIR_BASE + 3), (!chunk.dirs.is_empty()).then_some(2f32.powi(-60)));
            assert!(c.iter().all(|(id, _)| *id >= BAKE_BASE && *id < BAKE_END));
        }
    }

    #[test]
    fn a_directional_light_is_bright_from_a_specular_colour_of_2_40() {
        // The kernel's BRIGHT_ATTENUATION is the same number.
        let glsl = include_str!("../../glsl/include/precision.glsl");
        assert!(glsl.contains(&format!("#define BRIGHT_ATTENUATION {BRIGHT:.1}")));
        assert_eq!(dir_power_min(DVec3::new(0.0, 1.0, 2f64.powi(40) * 0.99)), 2f64.powi(-60));
        assert_eq!(dir_power_min(DVec3::new(0.0, 2f64.powi(40), 0.0)), 2f64.powi(-126));
        assert_eq!(dir_power_min(DVec3::ZERO), 2f64.powi(-60));
        // A smaller component raises the flush so that p x c stays normal: 0.5 needs p >= 2^-125, 0.3
        // 2^-124 (0.3 x 2^-125 < 2^-126); but never so far that p x M exceeds 2^-30: beside 1e30 even
        // 1e-4 keeps 2^-126, and 1e-30 beside 2e12 (2^40.9) gets 2^-71.
        assert_eq!(dir_power_min(DVec3::new(2e12, 0.5, 0.5)), 2f64.powi(-125));
        assert_eq!(dir_power_min(DVec3::new(2e12, 0.3, 1.0)), 2f64.powi(-124));
        assert_eq!(dir_power_min(DVec3::new(1e30, 1e30, 1e-4)), 2f64.powi(-126));
        assert_eq!(dir_power_min(DVec3::new(2e12, 1e-30, 1.0)), 2f64.powi(-71));
        for m in [2f64.powi(40), 1e13, 1e20, 1e30, f32::MAX as f64] {
            for c in [0.3, 0.5, 0.7, 1.0, 3.0, 1e-10, 1e-30] {
                let p = dir_power_min(DVec3::new(m, c, m));
                assert!((2f64.powi(-126)..=2f64.powi(-70)).contains(&p), "{m}, {c}: {p}");
                // Accurate: the dropped term stays below 2^-30, or 2^-125 of the light.
                assert!(p * m <= 2f64.powi(-30).max(2f64.powi(-125) * m), "{m}, {c}: {p} drops too much");
                // The least such flush that keeps p x c normal, where accuracy allows it.
                if p * m < 2f64.powi(-31) && p > 2f64.powi(-126) {
                    assert!(p * c >= 2f64.powi(-126) && p / 2.0 * c < 2f64.powi(-126), "{m}, {c}: {p}");
                }
            }
        }
    }

    #[test]
    fn baked_material_constants_are_the_tables_uniform_words() {
        use crate::model::Material;
        assert_eq!(MATERIAL_BAKE_BASE, crate::shaders::MATERIAL_BAKE_BASE);
        assert_eq!(MATERIAL_BAKE_MAX, crate::shaders::MATERIAL_BAKE_MAX);
        assert_eq!(EXPONENT_BAKE_BASE, crate::shaders::EXPONENT_BAKE_BASE);
        const { assert!(BAKE_END <= MATERIAL_BAKE_BASE) };
        let material = |k: f64| Material {
            name: None,
            ka: DVec3::splat(0.5),
            kd: DVec3::new(k, 0.25, 0.125),
            ks: DVec3::splat(0.75),
            shininess: k * 8.0,
        };
        let mut scene = Scene {
            ambient: DVec3::splat(0.5),
            materials: (0..3).map(|k| material(k as f64)).collect(),
            ..Default::default()
        };
        let c = baked_material_constants(&scene, Some(&[0, 8, 16])).expect("three materials bake");
        assert_eq!(c.len(), 3 * 12 + 3);
        let get = |id: u32| c.iter().find(|(i, _)| *i == id).map(|(_, b)| *b);
        let f = |id: u32| get(id).map(f32::from_bits);
        assert_eq!(f(MATERIAL_BAKE_BASE), Some(0.25)); // ka * ia
        assert_eq!(f(MATERIAL_BAKE_BASE + 12 + 4), Some(1.0)); // material 1: kd.r
        assert_eq!(f(MATERIAL_BAKE_BASE + 12 + 7), Some(8.0)); // its shininess
        assert_eq!(f(MATERIAL_BAKE_BASE + 11), Some(1.0)); // material 0: 0^0 = 1
        assert_eq!(f(MATERIAL_BAKE_BASE + 24 + 11), Some(0.0));
        assert_eq!(get(EXPONENT_BAKE_BASE + 2), Some(16));
        assert!(baked_material_constants(&scene, None).is_some_and(|c| c.len() == 36));
        scene.materials = (0..9).map(|k| material(k as f64)).collect();
        assert_eq!(baked_material_constants(&scene, None), None);
        scene.materials.clear();
        assert_eq!(baked_material_constants(&scene, None), None);
    }

    #[test]
    fn cull_spheres_cover_the_rounded_position_also_under_a_range() {
        // f32 rounds x = 1e6 + 0.031 to 1e6: the tiles test that position, so the sphere (position.w,
        // squared) grows by the residual, also where the range (0.98) is what bounds it.
        let light = |range| {
            Light::Point(crate::model::PointLight {
                range,
                position: DVec3::new(1_000_000.031, 0.0, 0.0),
                diffuse: DVec3::splat(0.25),
                specular: DVec3::ZERO,
                attenuation: crate::model::Attenuation::INVERSE_SQUARE,
                space: crate::model::Space::World,
            })
        };
        let white = crate::model::Material { kd: DVec3::ONE, ks: DVec3::ZERO, ..Default::default() };
        let radius = |range, eps| {
            let scene =
                Scene { lights: vec![light(range)], materials: vec![white.clone()], ..Default::default() };
            let bytes = pack_cull_lights(&scene, eps);
            (f32::from_le_bytes([bytes[12], bytes[13], bytes[14], bytes[15]]) as f64).sqrt()
        };
        let lo = 1_000_000.031f64 - 1e6; // the residual: f32(1e6 + 0.031) = 1e6
                                         // The range bounds it (E = 1e-6 alone would give a radius of 500).
        let r = radius(Some(0.98), 1e-6);
        assert!(r >= (0.98 + lo) * (1.0 - 1e-6) && r < 1.02, "{r}");
        // E puts the radius at 0.98 (kd = 1, colour 0.25, 1 / d^2).
        let r = radius(None, 0.25 / (0.98f64 * 0.98));
        assert!(r >= (0.98 + lo) * (1.0 - 1e-6) && r < 1.02, "{r}");
    }

    #[test]
    fn residual_restores_the_position() {
        for v in [DVec3::new(123.456789012345, -98765.4321, 1e-3), DVec3::new(1e7 + 0.3, 0.1, -7.77e12)] {
            let hi = v.as_vec3().as_dvec3();
            let lo = residual(v, Precision::F32);
            assert!(lo.abs().cmple(hi.abs() * 2f64.powi(-24)).all(), "{lo}");
            // hi + lo (lo rounded to f32) recovers v to about 2^-48 relative.
            let back = hi + lo.as_vec3().as_dvec3();
            assert!((back - v).abs().cmple(v.abs() * 2f64.powi(-46)).all(), "{back} against {v}");
            assert!((hi - v).abs().max_element() > (back - v).abs().max_element());
        }
        assert_eq!(residual(DVec3::new(0.1, 0.2, 0.3), Precision::F64), DVec3::ZERO);
    }

    #[test]
    fn f16_round_trip() {
        for v in [0.0f32, 1.0, -2.5, 65504.0, 6.1035156e-5, 5.9604645e-8, 0.33325195] {
            assert_eq!(f16_to_f32(f32_to_f16(v)), v, "{v}");
        }
        assert_eq!(f16_to_f32(f32_to_f16(1e6)), f32::INFINITY);
        assert!(f16_to_f32(f32_to_f16(f32::NAN)).is_nan());
        // Round to nearest even at 1 + 2^-11 (halfway between 1 and 1 + 2^-10).
        assert_eq!(f16_to_f32(f32_to_f16(1.0 + 1.0 / 2048.0)), 1.0);
    }

    #[test]
    fn f16_normals_keep_their_direction_at_any_length() {
        // Valid normals too long or too short for f16 are normalised first: they must not come back
        // zero or infinite (the kernel's background). Zero and non-finite normals stay background.
        let long_short =
            [[0.0, 0.0, 1e5], [0.0, 0.0, 1e-8], [1e-30, 0.0, 0.0], [1e38, 1e38, 1e38], [1e-45, 0.0, 0.0]];
        for n in long_short {
            let back = f16_ready_normal(n).map(|v| f16_to_f32(f32_to_f16(v)) as f64);
            let len = (back[0] * back[0] + back[1] * back[1] + back[2] * back[2]).sqrt();
            assert!((len - 1.0).abs() < 1e-3, "{n:?} -> {back:?}");
            let d = DVec3::from(n.map(|v| v as f64)).normalize();
            assert!(DVec3::from(back).normalize().dot(d) > 0.99999, "{n:?} -> {back:?}");
        }
        assert_eq!(f16_ready_normal([0.0; 3]), [0.0; 3]);
        assert!(f16_ready_normal([f32::NAN, 0.0, 1.0])[0].is_nan());
        assert_eq!(f16_ready_normal([f32::INFINITY, 0.0, 1.0])[0], f32::INFINITY);
    }

    #[test]
    fn octahedral_round_trip_error_is_small() {
        let mut worst: f64 = 0.0;
        for i in 0..2000 {
            let t = i as f64 * 0.618;
            let z = (i as f64 / 1000.0) - 1.0;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let n = [(r * t.cos()) as f32, (r * t.sin()) as f32, z as f32];
            let d = oct_decode(oct_encode(n));
            let dl = (d.iter().map(|v| (*v as f64).powi(2)).sum::<f64>()).sqrt();
            let nl = (n.iter().map(|v| (*v as f64).powi(2)).sum::<f64>()).sqrt();
            let dot = n.iter().zip(d).map(|(a, b)| *a as f64 * b as f64).sum::<f64>() / (dl * nl);
            worst = worst.max(dot.clamp(-1.0, 1.0).acos());
        }
        assert!(worst < 6e-5, "worst angular error {worst} rad");
        assert_eq!(oct_encode([0.0; 3]), OCT_BACKGROUND);
    }
}
