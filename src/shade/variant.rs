//! Which kernel a scene gets (pure logic, no device): precision, specular evaluation, the terms and
//! light types the scene uses, and how its lights are split into chunks.

use std::ops::Range;

use crate::gpu::SpecData;
use crate::model::{Light, Material, Scene, SpecularModel};

/// Point lights one dispatch evaluates (the kernel's unrolled `MAX_POINT`).
pub const MAX_POINT_PER_CHUNK: usize = 64;
/// Directional lights per dispatch (`MAX_DIR`).
pub const MAX_DIR_PER_CHUNK: usize = 16;
/// Spot lights per dispatch (`MAX_SPOT`).
pub const MAX_SPOT_PER_CHUNK: usize = 16;

/// Arithmetic precision of the lighting kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Precision {
    /// Per-light shading math in 16-bit floats (geometry and sums in f32). Needs `shaderFloat16`.
    F16,
    /// 32-bit floats throughout (the default).
    F32,
    /// 64-bit floats throughout, with vkphong's own f64 exp2/log2. Needs `shaderFloat64`.
    F64,
}

impl Precision {
    /// Name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F16 => "f16",
            Precision::F32 => "f32",
            Precision::F64 => "f64",
        }
    }

    /// Parses [`Precision::name`].
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "f16" => Some(Precision::F16),
            "f32" => Some(Precision::F32),
            "f64" => Some(Precision::F64),
            _ => None,
        }
    }
}

/// How the specular power x^alpha is evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum SpecularAccuracy {
    /// The driver's pow(max(R.V, 0), alpha). Its error grows with alpha (lavapipe: ~alpha * 1e-7).
    Fast,
    /// exp2(alpha * log2(1 - t)) with t = |L - Rv|^2 / 2 computed without cancellation and vkphong's
    /// own log2/exp2: a few ulp at any alpha. The default.
    Accurate,
    /// Schlick's rational approximation x / (alpha - alpha x + x): no exp or log at all.
    Schlick,
}

impl SpecularAccuracy {
    /// Name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SpecularAccuracy::Fast => "fast",
            SpecularAccuracy::Accurate => "accurate",
            SpecularAccuracy::Schlick => "schlick",
        }
    }

    /// Parses [`SpecularAccuracy::name`].
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "fast" => Some(SpecularAccuracy::Fast),
            "accurate" => Some(SpecularAccuracy::Accurate),
            "schlick" => Some(SpecularAccuracy::Schlick),
            _ => None,
        }
    }

    fn spec_value(self) -> u32 {
        match self {
            SpecularAccuracy::Fast => 0,
            SpecularAccuracy::Accurate => 1,
            SpecularAccuracy::Schlick => 2,
        }
    }
}

/// The lights of one dispatch: index ranges into the scene's point, directional and spot lists.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Chunk {
    /// Point lights.
    pub points: Range<usize>,
    /// Directional lights.
    pub dirs: Range<usize>,
    /// Spot lights.
    pub spots: Range<usize>,
}

/// How a scene's lights are split into dispatches.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChunkPlan {
    /// One entry per dispatch; never empty (a scene with no lights still needs the ambient pass).
    pub chunks: Vec<Chunk>,
}

fn split(n: usize, parts: usize, i: usize) -> Range<usize> {
    // Balanced split: the first n % parts parts get one extra element.
    let base = n / parts;
    let extra = n % parts;
    let start = i * base + i.min(extra);
    let len = base + usize::from(i < extra);
    start..start + len
}

impl ChunkPlan {
    /// Plans dispatches for `points`, `dirs` and `spots` lights: as few chunks as the per-dispatch
    /// maxima allow, with each type spread evenly over them (so at most two distinct counts per type,
    /// hence few distinct pipelines).
    pub fn new(points: usize, dirs: usize, spots: usize) -> Self {
        Self::with_point_max(points, dirs, spots, MAX_POINT_PER_CHUNK)
    }

    /// As [`ChunkPlan::new`], with at most `point_max` point lights per chunk.
    fn with_point_max(points: usize, dirs: usize, spots: usize, point_max: usize) -> Self {
        let n = points
            .div_ceil(point_max)
            .max(dirs.div_ceil(MAX_DIR_PER_CHUNK))
            .max(spots.div_ceil(MAX_SPOT_PER_CHUNK))
            .max(1);
        ChunkPlan {
            chunks: (0..n)
                .map(|i| Chunk {
                    points: split(points, n, i),
                    dirs: split(dirs, n, i),
                    spots: split(spots, n, i),
                })
                .collect(),
        }
    }

    /// Plans for a scene.
    pub fn for_scene(scene: &Scene) -> Self {
        let c = scene.light_counts();
        Self::new(c.point, c.directional, c.spot)
    }

    /// Plans for the culling kernel: point lights go through the per-tile list, up to
    /// [`MAX_CULLED_PER_CHUNK`] per dispatch; directional and spot lights are unrolled as usual.
    pub fn culled(points: usize, dirs: usize, spots: usize) -> Self {
        Self::with_point_max(points, dirs, spots, MAX_CULLED_PER_CHUNK)
    }
}

/// Point lights one culled dispatch considers (the kernel's `CULL_CAPACITY`).
pub const MAX_CULLED_PER_CHUNK: usize = 1024;

/// The cull-error bound E of error-bounded light culling, compared and hashed by its bits.
#[derive(Clone, Copy, Debug)]
pub struct Epsilon(pub f64);

impl PartialEq for Epsilon {
    fn eq(&self, o: &Self) -> bool {
        self.0.to_bits() == o.0.to_bits()
    }
}
impl Eq for Epsilon {}
impl std::hash::Hash for Epsilon {
    fn hash<H: std::hash::Hasher>(&self, h: &mut H) {
        self.0.to_bits().hash(h)
    }
}

/// The largest per-channel contribution coefficient of a light over the material table:
/// max over materials and channels of kd * id + ks * is. Any pixel's contribution from the light is at
/// most this times att(d), since max(N.L, 0) <= 1 and spec <= 1.
pub fn max_contribution(scene: &Scene, diffuse: glam::DVec3, specular: glam::DVec3) -> f64 {
    scene.materials.iter().map(|m| (m.kd * diffuse + m.ks * specular).max_element()).fold(0.0, f64::max)
}

/// The cull radius of a point light: beyond it, att(d) * `coefficient` < `epsilon`, so no pixel farther
/// away gets more than `epsilon` from the light in any channel. It is the positive root of
/// a r^2 + b r + c = coefficient / epsilon; `f64::INFINITY` means never culled, 0 means culled wherever
/// it is not inside the tile. Slightly enlarged (1e-5 relative) to absorb the f32 rounding of the test.
pub fn cull_radius(att: crate::model::Attenuation, coefficient: f64, epsilon: f64) -> f64 {
    if epsilon <= 0.0 || !epsilon.is_finite() {
        return f64::INFINITY;
    }
    if coefficient <= 0.0 {
        return 0.0;
    }
    let target = coefficient / epsilon; // att(r) = 1 / target
    let rhs = target - att.c; // a r^2 + b r = rhs
    let r = if rhs <= 0.0 {
        0.0
    } else if att.a > 0.0 {
        // Stable form of (-b + sqrt(b^2 + 4 a rhs)) / (2 a).
        2.0 * rhs / (att.b + (att.b * att.b + 4.0 * att.a * rhs).sqrt())
    } else if att.b > 0.0 {
        rhs / att.b
    } else {
        f64::INFINITY // constant attenuation above epsilon: never culled
    };
    if r.is_finite() && r > 0.0 {
        r * (1.0 + 1e-5) + f64::MIN_POSITIVE
    } else {
        r
    }
}

/// Fixed per-dispatch light counts for hosts whose light counts change every frame: every frame then
/// uses the same pipelines (compiled for these counts, with the general terms), padding each dispatch
/// with zero lights, so nothing is compiled after [`crate::LightingPass::prepare`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct LightBudget {
    /// Point lights per dispatch (at most [`MAX_POINT_PER_CHUNK`]).
    pub points: u32,
    /// Directional lights per dispatch (at most [`MAX_DIR_PER_CHUNK`]).
    pub dirs: u32,
    /// Spot lights per dispatch (at most [`MAX_SPOT_PER_CHUNK`]).
    pub spots: u32,
}

impl LightBudget {
    /// Plans chunks of exactly this budget (the last ones partly empty), or explains why it cannot.
    pub fn plan(&self, points: usize, dirs: usize, spots: usize) -> crate::Result<ChunkPlan> {
        let caps = [
            (self.points as usize, points, MAX_POINT_PER_CHUNK, "point"),
            (self.dirs as usize, dirs, MAX_DIR_PER_CHUNK, "directional"),
            (self.spots as usize, spots, MAX_SPOT_PER_CHUNK, "spot"),
        ];
        let mut n = 1;
        for (cap, count, max, name) in caps {
            if cap > max {
                return Err(crate::Error::Usage(format!(
                    "a budget of {cap} {name} lights per dispatch is above the maximum of {max}"
                )));
            }
            if count > 0 && cap == 0 {
                return Err(crate::Error::Usage(format!(
                    "the light budget has no room for the scene's {count} {name} lights"
                )));
            }
            if cap > 0 {
                n = n.max(count.div_ceil(cap));
            }
        }
        let take = |cap: usize, count: usize, i: usize| (i * cap).min(count)..((i + 1) * cap).min(count);
        Ok(ChunkPlan {
            chunks: (0..n)
                .map(|i| Chunk {
                    points: take(self.points as usize, points, i),
                    dirs: take(self.dirs as usize, dirs, i),
                    spots: take(self.spots as usize, spots, i),
                })
                .collect(),
        })
    }
}

/// Where the lighting kernel reads its lights from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum LightData {
    /// Uniform buffers: one pipeline serves every light set with the same counts and scene terms
    /// ([`SceneTerms`]; with a [`LightBudget`], every light set), for lights that change every frame.
    #[default]
    Uniform,
    /// Baked into the pipeline as specialisation constants (f32, unculled): faster to shade and, on
    /// lavapipe, faster to compile, but every light set compiles its own pipeline per chunk.
    Baked,
    /// Baked where that pays for a scene shaded once: f32, no culling asked for, the specialised kernel
    /// without a light budget, and at most [`AUTO_BAKE_MAX_CHUNKS`] chunks (each baked chunk compiles
    /// its own pipeline).
    Auto,
}

/// The most chunks [`LightData::Auto`] bakes. Measured on lavapipe (2026-12-15), a 320x180 shade:
/// - with Mesa's shader cache off, 0.60 s baked against 4.35 s through uniform buffers with 64 point
///   lights, and 2.42 s (four baked chunks) against 8.30 s with 256 (a scene of two or more chunks
///   needs two uniform pipelines, the first chunk's and the accumulating one; most of it is llvmpipe's
///   JIT), so from a cold cache baking pays up to about 13 chunks;
/// - with the cache warm, 0.25 s baked against 0.17 s with 64 lights and 0.78 s against 0.49 s with
///   256: the uniform pipelines come from the cache for any light set, a baked chunk is created (about
///   0.16 s) for every new one, so at small sizes baking costs about 0.07 to 0.08 s per chunk more.
///
/// Baking shades 1.2x to 1.6x faster, which repays that at large sizes. 8 chunks keeps the cold case's
/// gain and bounds the warm case's cost.
pub const AUTO_BAKE_MAX_CHUNKS: usize = 8;

impl LightData {
    /// Whether `scene` gets baked lights under this choice, for a kernel of `precision` that culls
    /// (`culled`) or not, and whose pipelines are meant to be shared between light sets (`shared`: the
    /// general kernel or a light budget). [`LightData::Baked`] is returned as asked; the pass refuses
    /// what it cannot bake.
    pub fn bakes(self, scene: &Scene, precision: Precision, culled: bool, shared: bool) -> bool {
        match self {
            LightData::Uniform => false,
            LightData::Baked => true,
            LightData::Auto => {
                precision == Precision::F32
                    && !culled
                    && !shared
                    && ChunkPlan::for_scene(scene).chunks.len() <= AUTO_BAKE_MAX_CHUNKS
            }
        }
    }

    /// The CLI's name.
    pub fn name(self) -> &'static str {
        match self {
            LightData::Uniform => "uniform",
            LightData::Baked => "baked",
            LightData::Auto => "auto",
        }
    }
}

/// Where the lighting kernel reads the material table from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum MaterialData {
    /// Per pixel from the table (a texel buffer; a single material from the uniform buffer): one
    /// pipeline serves every material table.
    #[default]
    Table,
    /// Baked into the pipeline as specialisation constants (f32; tables of at most
    /// [`MATERIAL_BAKE_MAX`](super::layout::MATERIAL_BAKE_MAX) entries): each pixel picks its material
    /// with selects instead of fetching three texels, and where every shininess is a small integer
    /// ([`integer_exponents`]) x^alpha is computed by repeated squaring. Each material table compiles
    /// its own pipelines.
    Baked,
    /// Baked where it can be: f32 and a table of at most `MATERIAL_BAKE_MAX` entries.
    Auto,
}

impl MaterialData {
    /// Whether a table of `materials` entries is baked for a kernel of `precision`. `Err` for
    /// [`MaterialData::Baked`] where baking is impossible, naming why.
    pub fn bakes(self, materials: usize, precision: Precision) -> crate::Result<bool> {
        let max = super::layout::MATERIAL_BAKE_MAX;
        let possible = precision == Precision::F32 && (1..=max).contains(&materials);
        match self {
            MaterialData::Table => Ok(false),
            MaterialData::Auto => Ok(possible),
            MaterialData::Baked if precision != Precision::F32 => Err(crate::Error::Usage(format!(
                "baked materials are implemented for f32 precision only, not {}",
                precision.name()
            ))),
            MaterialData::Baked if !possible => Err(crate::Error::Usage(format!(
                "baked materials hold 1 to {max} materials; the scene has {materials}"
            ))),
            MaterialData::Baked => Ok(true),
        }
    }

    /// The CLI's name.
    pub fn name(self) -> &'static str {
        match self {
            MaterialData::Table => "table",
            MaterialData::Baked => "baked",
            MaterialData::Auto => "auto",
        }
    }
}

/// Shininess values the integer power handles: integers below 2^14 (so 10^4 is one).
pub const INTEGER_POWER_LIMIT: u32 = 1 << 14;

/// Vector operations of the accurate power exp2(alpha log2(1 - t)) (`pow_1m_f32` in
/// `glsl/include/mathx.glsl`, counted from the GLSL with its division as four): log2 27, exp2 21,
/// the clamps and selects 4. Measured on lavapipe (2026-12-15, the synthetic scene, whose squarings
/// count 62): the kernel with them was 1.2x faster than with the table and exp2/log2 at one point
/// light, where it waits on its dependency chains, and 1.4x slower at 64, where it is bound by
/// throughput; so the count, which is what a light costs, decides.
const ACCURATE_POWER_OPS: u32 = 52;

/// Scenes with at most this many point, spot and directional lights are bound by the latency of one
/// light's dependency chain, not by the throughput of the arithmetic (`integer_exponents`).
pub const FEW_LIGHTS: usize = 2;

/// The highest exponent bit the squarings take for a scene of [`FEW_LIGHTS`] (8: shininess below 512).
/// Measured at one light on lavapipe (2026-12-18): 7 squarings (shininess 128) were faster than
/// exp2/log2, 13 (shininess 8191) about 1.08x slower; 8 stays on the side of the measured gain.
pub const FEW_LIGHTS_HIGHEST_BIT: u32 = 8;

/// The exponents for computing x^alpha by repeated squaring (`integer_power_1m` in
/// `glsl/include/mathx.glsl`), when that is faster than the accurate exp2/log2. Every material's
/// shininess must be an integer below [`INTEGER_POWER_LIMIT`]. Then `lights`, the scene's point, spot
/// and directional lights, decides what counts:
/// - with many lights the kernel is bound by the throughput of its arithmetic (each light's chain
///   overlaps the others'), so the operations decide: the squarings up to the highest bit (8
///   operations each: the complement's step, the power taken from it, the square, the flush and the
///   two selects), the products of each exponent's set bits (1 each), one select per material and 2
///   more (once the power's final flush, which no longer exists; kept so that the crossover stays
///   where it was measured) must come to fewer than `ACCURATE_POWER_OPS`. In practice that means
///   shininess values below 64 (five squarings). Remeasured once the squarings formed no denormals
///   (2026-12-18): squaring the synthetic table at 64 + 1 lights still took 1.17x exp2/log2's time
///   (273.2 against 233.6 ms);
/// - with at most [`FEW_LIGHTS`] lights one light's dependency chain decides, since nothing else
///   overlaps it, and the squarings' chain is the shorter one up to [`FEW_LIGHTS_HIGHEST_BIT`]
///   squarings (shininess below 512). Measured on lavapipe (2026-12-15, the synthetic scene): the
///   squarings were 1.2x faster than the table and exp2/log2 at one light and 1.4x slower at 64.
///
/// `None` otherwise, and for an empty table.
pub fn integer_exponents(materials: &[Material], lights: usize) -> Option<Vec<u32>> {
    let exponents = materials
        .iter()
        .map(|m| {
            let a = m.shininess;
            (a.fract() == 0.0 && (0.0..INTEGER_POWER_LIMIT as f64).contains(&a)).then_some(a as u32)
        })
        .collect::<Option<Vec<u32>>>()?;
    let highest = exponents.iter().map(|&e| 31u32.saturating_sub(e.leading_zeros())).max()?;
    if lights <= FEW_LIGHTS {
        return (highest <= FEW_LIGHTS_HIGHEST_BIT).then_some(exponents);
    }
    let products: u32 = exponents.iter().map(|e| e.count_ones().saturating_sub(1)).sum();
    let ops = 8 * highest + products + exponents.len() as u32 + 2;
    (ops < ACCURATE_POWER_OPS).then_some(exponents)
}

/// The point, spot and directional lights of `scene` (what [`integer_exponents`] counts).
pub fn shaded_lights(scene: &Scene) -> usize {
    let c = scene.light_counts();
    c.point + c.directional + c.spot
}

/// A material table baked into the kernel ([`MaterialData::Baked`]).
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct BakedMaterials {
    /// Entries (1 to `MATERIAL_BAKE_MAX`).
    pub count: u32,
    /// x^alpha by repeated squaring ([`integer_exponents`]; with [`SpecularAccuracy::Accurate`]).
    pub integer_power: bool,
    /// (constant id, bits), from [`super::layout::baked_material_constants`].
    pub constants: std::sync::Arc<[(u32, u32)]>,
}

impl BakedMaterials {
    /// The exponents a kernel of `accuracy` squares for `scene`'s table (only the accurate power
    /// squares).
    fn exponents(scene: &Scene, accuracy: SpecularAccuracy) -> Option<Vec<u32>> {
        if accuracy == SpecularAccuracy::Accurate {
            integer_exponents(&scene.materials, shaded_lights(scene))
        } else {
            None
        }
    }

    /// What baking the scene's table for a kernel of `accuracy` gives, without packing it: `None`
    /// when it cannot be baked (more than `MATERIAL_BAKE_MAX` entries, or none), else whether x^alpha
    /// is squared ([`BakedMaterials::integer_power`] of [`BakedMaterials::of`]).
    pub fn squares(scene: &Scene, accuracy: SpecularAccuracy) -> Option<bool> {
        (1..=super::layout::MATERIAL_BAKE_MAX)
            .contains(&scene.materials.len())
            .then(|| Self::exponents(scene, accuracy).is_some())
    }

    /// Bakes the scene's table for a kernel of `accuracy`, or `None` when it has more than
    /// `MATERIAL_BAKE_MAX` entries (or none).
    pub fn of(scene: &Scene, accuracy: SpecularAccuracy) -> Option<Self> {
        let exponents = Self::exponents(scene, accuracy);
        let constants = super::layout::baked_material_constants(scene, exponents.as_deref())?;
        Some(BakedMaterials {
            count: scene.materials.len() as u32,
            integer_power: exponents.is_some(),
            constants: constants.into(),
        })
    }
}

/// What a scene uses, which decides the specialisation constants.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SceneTerms {
    /// Some material has ks != 0 and some light has a non-zero specular colour.
    pub specular: bool,
    /// Blinn-Phong.
    pub blinn: bool,
    /// Every point and spot light has a = b = 0: att = 1/c, no distance needed.
    pub constant_attenuation: bool,
    /// The material table has one entry: no per-pixel material fetch.
    pub single_material: bool,
    /// Some point or spot light has a range cutoff.
    pub range: bool,
    /// Every point and spot light's specular colour equals its diffuse colour (glTF's lights, and the
    /// scene JSON's default): the kernel reads one colour per light.
    pub same_colors: bool,
    /// Every point and spot light has the same attenuation coefficients (glTF's lights, the scene
    /// JSON's default, a rig of identical lamps): the kernel reads them once per chunk, not per light.
    pub same_attenuation: bool,
    /// Some point or spot light has a colour of 2 or more, which goes to the kernel divided by its
    /// colour scale ([`crate::shade::layout::colour_scale`]): the kernel then reads each light's scale.
    pub colour_scale: bool,
    /// Some light can be bright ([`crate::shade::layout::BRIGHT`], 2^40): a point or spot light whose
    /// largest attenuation s/c reaches it (c = 0 counts as infinite), or a directional light whose
    /// specular colour does. The kernel then keeps such a light's specular powers down to 2^-126
    /// instead of flushing them below 2^-60 (`power_min` in glsl/include/phong.glsl), which costs two
    /// operations per light.
    pub bright: bool,
}

impl SceneTerms {
    /// Analyses a scene.
    pub fn of(scene: &Scene) -> Self {
        let any_ks = scene.materials.iter().any(|m| m.ks.max_element() > 0.0);
        let any_is = scene.lights.iter().any(|l| match l {
            Light::Point(p) => p.specular.max_element() > 0.0,
            Light::Directional(d) => d.specular.max_element() > 0.0,
            Light::Spot(s) => s.specular.max_element() > 0.0,
            Light::Ambient(_) => false,
        });
        let constant_attenuation = scene.lights.iter().all(|l| match l {
            Light::Point(p) => p.attenuation.is_constant(),
            Light::Spot(s) => s.attenuation.is_constant(),
            _ => true,
        });
        let range = scene.lights.iter().any(|l| match l {
            Light::Point(p) => p.range.is_some(),
            Light::Spot(s) => s.range.is_some(),
            _ => false,
        });
        let same_colors = scene.lights.iter().all(|l| match l {
            Light::Point(p) => p.specular == p.diffuse,
            Light::Spot(s) => s.specular == s.diffuse,
            _ => true,
        });
        let mut attenuations = scene.lights.iter().filter_map(|l| match l {
            Light::Point(p) => Some(p.attenuation),
            Light::Spot(s) => Some(s.attenuation),
            _ => None,
        });
        let first = attenuations.next();
        let same_attenuation = attenuations.all(|a| Some(a) == first);
        let colour_scale = scene.lights.iter().any(|l| match l {
            Light::Point(p) => super::layout::colour_scale(p.diffuse, p.specular) != 1.0,
            Light::Spot(s) => super::layout::colour_scale(s.diffuse, s.specular) != 1.0,
            _ => false,
        });
        let can_reach_bright = |diffuse, specular, a: crate::model::Attenuation| {
            let s = super::layout::colour_scale(diffuse, specular);
            a.c <= 0.0 || s / a.c >= super::layout::BRIGHT
        };
        let bright = scene.lights.iter().any(|l| match l {
            Light::Point(p) => can_reach_bright(p.diffuse, p.specular, p.attenuation),
            Light::Spot(s) => can_reach_bright(s.diffuse, s.specular, s.attenuation),
            Light::Directional(d) => d.specular.max_element() >= super::layout::BRIGHT,
            Light::Ambient(_) => false,
        });
        SceneTerms {
            specular: any_ks && any_is,
            blinn: scene.specular == SpecularModel::BlinnPhong,
            constant_attenuation,
            single_material: scene.materials.len() == 1,
            range,
            same_colors,
            same_attenuation,
            colour_scale,
            bright,
        }
    }

    /// The terms of the general kernel for `model`: every term on. The specular model is the scene's
    /// formula, not a term that can be left out, so it is the one choice the general kernel keeps.
    pub fn general(model: SpecularModel) -> Self {
        SceneTerms {
            specular: true,
            blinn: model == SpecularModel::BlinnPhong,
            constant_attenuation: false,
            single_material: false,
            range: true,
            same_colors: false,
            same_attenuation: false,
            colour_scale: true,
            bright: true,
        }
    }
}

/// The specialisation constants of one dispatch (mirrors `glsl/shade.comp`).
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct KernelSpec {
    /// Point lights in the chunk.
    pub points: u32,
    /// Directional lights.
    pub dirs: u32,
    /// Spot lights.
    pub spots: u32,
    /// Scene terms.
    pub terms: SceneTerms,
    /// Add to the output (every chunk after the first).
    pub accumulate: bool,
    /// Specular evaluation.
    pub accuracy: SpecularAccuracy,
    /// Kahan-compensated light sums.
    pub compensated: bool,
    /// The baked-lights kernel: the chunk's light data as (constant id, bits), from
    /// [`super::layout::baked_constants`]. `None` for the kernels that read lights from uniform buffers.
    pub baked: Option<std::sync::Arc<[(u32, u32)]>>,
    /// The baked material table, or `None` to read the table per pixel.
    pub materials: Option<BakedMaterials>,
}

impl KernelSpec {
    /// The spec constant values.
    pub fn data(&self) -> SpecData {
        SpecData::default()
            .set(0, self.points)
            .set(1, self.dirs)
            .set(2, self.spots)
            .set_bool(3, self.terms.specular)
            .set_bool(4, self.terms.blinn)
            .set(5, if self.terms.constant_attenuation { 1 } else { 2 })
            .set_bool(6, self.terms.single_material)
            .set_bool(7, self.accumulate)
            .set_bool(8, !self.accumulate)
            .set(9, self.accuracy.spec_value())
            .set_bool(10, self.compensated)
            .set_bool(11, self.terms.range)
            .set_bool(12, self.terms.same_colors)
            .set_bool(13, self.terms.same_attenuation)
            .set(14, self.materials.as_ref().map_or(0, |m| m.count))
            .set_bool(15, self.materials.as_ref().is_some_and(|m| m.integer_power))
            .set_bool(16, self.terms.colour_scale)
            .set_bool(17, self.terms.bright)
            .extend(self.baked.as_deref().unwrap_or(&[]))
            .extend(self.materials.as_ref().map_or(&[][..], |m| &m.constants[..]))
    }

    /// The specs of every chunk of `plan`.
    pub fn for_plan(
        plan: &ChunkPlan,
        terms: SceneTerms,
        accuracy: SpecularAccuracy,
        culled: bool,
        compensated: bool,
    ) -> Vec<KernelSpec> {
        plan.chunks
            .iter()
            .enumerate()
            .map(|(i, c)| KernelSpec {
                points: if culled { 0 } else { c.points.len() as u32 },
                dirs: c.dirs.len() as u32,
                spots: c.spots.len() as u32,
                terms,
                accumulate: i > 0,
                accuracy,
                compensated,
                baked: None,
                materials: None,
            })
            .collect()
    }
}

/// A human-readable account of the kernel a scene gets (`vkphong shade --explain`).
///
/// `baked`: whether the lights are baked into the pipeline ([`LightData`]); `baked_materials`:
/// whether the material table is ([`MaterialData`]).
pub fn explain(
    scene: &Scene,
    terms: SceneTerms,
    precision: Precision,
    accuracy: SpecularAccuracy,
    baked: bool,
    baked_materials: bool,
) -> String {
    let c = scene.light_counts();
    let plan = ChunkPlan::for_scene(scene);
    let mut out = String::new();
    let mut line = |s: String| {
        out.push_str(&s);
        out.push('\n');
    };
    line(format!(
        "precision: {} ({})",
        precision.name(),
        match precision {
            Precision::F16 => "per-light shading math in f16, geometry and sums in f32",
            Precision::F32 => "f32 throughout",
            Precision::F64 => "f64 throughout with vkphong's own exp2/log2",
        }
    ));
    line(format!(
        "specular: {} {}",
        scene.specular.name(),
        if terms.specular {
            format!(
                "evaluated {} ({})",
                accuracy.name(),
                match accuracy {
                    SpecularAccuracy::Fast => "driver pow",
                    SpecularAccuracy::Accurate => "cancellation-free 1 - R.V, own exp2/log2",
                    SpecularAccuracy::Schlick => "Schlick's rational approximation",
                }
            )
        } else {
            "removed: no material has ks > 0 together with a light of non-zero specular colour".to_string()
        }
    ));
    line(format!(
        "lights: {} point, {} directional, {} spot, {} ambient (ambient folded into ka*ia on the host)",
        c.point, c.directional, c.spot, c.ambient
    ));
    if c.point + c.spot == 0 {
        line("attenuation: removed (no point or spot lights)".into());
    } else if terms.constant_attenuation {
        line("attenuation: constant (every a = b = 0): att = 1/c from the host, no distance".into());
    } else {
        line("attenuation: full 1/((a d + b) d + c)".into());
    }
    if baked {
        line(
            "light values: baked into the pipeline as specialisation constants (no uniform reads; \
             --light-data uniform reads them from uniform buffers)"
                .into(),
        );
    } else {
        line("light values: read from uniform buffers".into());
    }
    if !baked && c.point + c.spot > 1 && terms.same_attenuation {
        line(
            "attenuation coefficients: read once per chunk of unrolled lights (every point and spot light \
             has the same a, b, c; culling's per-tile loop reads each light's own)"
                .into(),
        );
    }
    if c.point + c.spot > 0 && terms.colour_scale {
        line(
            "colour scale: some light's colour is 2 or more, so each light's colours arrive divided by a \
             power of two s and its attenuation is s/den (the flush of tiny attenuations then never drops \
             a bright light)"
                .into(),
        );
    }
    if c.point + c.spot + c.directional > 0 && terms.bright && terms.specular {
        line(
            "bright lights: some light's attenuation or directional specular colour can reach 2^40, so \
             specular powers are kept down to 2^-125 where a light is that bright (elsewhere they are \
             flushed below 2^-60, which drops at most 2^-59 of a light's colour-scaled brightness)"
                .into(),
        );
    }
    if !baked && c.point + c.spot > 0 && terms.same_colors {
        line(
            "light colours: one per light (every point and spot light's specular colour is its diffuse)"
                .into(),
        );
    }
    if c.directional == 0 {
        line("directional loop: removed (no directional lights)".into());
    }
    if c.spot == 0 {
        line("spot cone: removed (no spot lights)".into());
    }
    let baked_table = if baked_materials { BakedMaterials::squares(scene, accuracy) } else { None };
    line(format!(
        "materials: {}",
        match baked_table {
            Some(_) => format!(
                "{} baked into the pipeline as specialisation constants, picked per pixel by selects \
                 (--material-data table reads the table instead)",
                scene.materials.len()
            ),
            None if terms.single_material => "one material: no per-pixel material fetch".to_string(),
            None => format!("{} materials fetched per pixel", scene.materials.len()),
        }
    ));
    if terms.specular && accuracy == SpecularAccuracy::Accurate {
        let few = shaded_lights(scene) <= FEW_LIGHTS;
        let few_limit = 2u32 << FEW_LIGHTS_HIGHEST_BIT;
        line(match baked_table {
            Some(true) => format!(
                "specular power: by repeated squaring (shininess {}: {})",
                scene.materials.iter().map(|m| format!("{}", m.shininess)).collect::<Vec<_>>().join(", "),
                if few {
                    format!(
                        "integers below {few_limit}; with at most {FEW_LIGHTS} lights the squarings' dependency \
                         chain is the shorter one"
                    )
                } else {
                    format!("integers below {INTEGER_POWER_LIMIT}, in fewer operations than exp2/log2")
                }
            ),
            Some(false) if few => format!(
                "specular power: exp2/log2 (with at most {FEW_LIGHTS} lights, repeated squaring takes \
                 integer shininess values below {few_limit}, and these are not all such)"
            ),
            Some(false) => format!(
                "specular power: exp2/log2 (with more than {FEW_LIGHTS} lights, repeated squaring takes integer \
                 shininess values below {INTEGER_POWER_LIMIT} where it costs fewer operations, and these are \
                 not such)"
            ),
            None => "specular power: exp2/log2 (repeated squaring needs baked materials)".into(),
        });
    }
    line(format!(
        "dispatches: {} (at most {} point, {} directional, {} spot lights each, unrolled)",
        plan.chunks.len(),
        MAX_POINT_PER_CHUNK,
        MAX_DIR_PER_CHUNK,
        MAX_SPOT_PER_CHUNK
    ));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn materials(shininess: &[f64]) -> Vec<Material> {
        shininess.iter().map(|&shininess| Material { shininess, ..Material::default() }).collect()
    }

    #[test]
    fn integer_exponents_only_where_squaring_is_cheaper() {
        // With many lights the operation count decides.
        const MANY: usize = FEW_LIGHTS + 1;
        // The synthetic scene: 7 squarings, no products, 4 materials: 56 + 0 + 4 + 2 = 62.
        assert_eq!(integer_exponents(&materials(&[8.0, 32.0, 64.0, 128.0]), MANY), None);
        // 0 (x^0 = 1) alone costs 3; 0, 1, 3 and 40: 40 + 2 + 4 + 2 = 48; 2 to 32: 40 + 0 + 5 + 2 = 47.
        assert_eq!(integer_exponents(&materials(&[0.0]), MANY), Some(vec![0]));
        assert_eq!(integer_exponents(&materials(&[0.0, 1.0, 3.0, 40.0]), MANY), Some(vec![0, 1, 3, 40]));
        assert_eq!(
            integer_exponents(&materials(&[2.0, 4.0, 8.0, 16.0, 32.0]), MANY),
            Some(vec![2, 4, 8, 16, 32])
        );
        // 10^4 needs 13 squarings: 104 + ..., more than exp2/log2.
        assert_eq!(integer_exponents(&materials(&[1e4, 1.0]), MANY), None);
        // Fractions, 2^14 and beyond, negative zero's sign aside, and NaN are not integer exponents.
        for bad in [8.5, 16384.0, 1e6, f64::NAN, f64::INFINITY, -1.0] {
            assert_eq!(integer_exponents(&materials(&[8.0, bad]), MANY), None, "{bad}");
        }
        assert_eq!(integer_exponents(&[], MANY), None);
        // 2^14 - 1 alone: 104 + 13 + 1 + 2; 63 alone: 40 + 5 + 1 + 2 = 48; 64 alone: 48 + 0 + 1 + 2 = 51;
        // 128 alone: 56 + 0 + 1 + 2 = 59.
        assert_eq!(integer_exponents(&materials(&[16383.0]), MANY), None);
        assert!(integer_exponents(&materials(&[63.0]), MANY).is_some());
        assert!(integer_exponents(&materials(&[64.0]), MANY).is_some());
        assert_eq!(integer_exponents(&materials(&[128.0]), MANY), None);
        // With few lights the chain's length decides: up to 8 squarings, whatever the products.
        for lights in 0..=FEW_LIGHTS {
            let synthetic = materials(&[8.0, 32.0, 64.0, 128.0]);
            assert_eq!(integer_exponents(&synthetic, lights), Some(vec![8, 32, 64, 128]));
            assert_eq!(integer_exponents(&materials(&[511.0, 1.0]), lights), Some(vec![511, 1]));
            assert_eq!(integer_exponents(&materials(&[512.0]), lights), None);
            assert_eq!(integer_exponents(&materials(&[8191.0, 1.0]), lights), None);
            assert_eq!(integer_exponents(&materials(&[1e4]), lights), None);
            assert_eq!(integer_exponents(&materials(&[8.0, 8.5]), lights), None);
            assert_eq!(integer_exponents(&[], lights), None);
        }
    }

    #[test]
    fn shaded_lights_leave_ambient_out() {
        let mut scene = crate::synthetic::scene(3, 1, 16.0 / 9.0);
        assert_eq!(shaded_lights(&scene), 4);
        scene.lights.push(crate::model::Light::Ambient(glam::DVec3::splat(0.1)));
        assert_eq!(shaded_lights(&scene), 4);
        // The synthetic table squares at one light, and takes exp2/log2 at 64.
        let one = crate::synthetic::scene(1, 0, 1.0);
        assert_eq!(BakedMaterials::squares(&one, SpecularAccuracy::Accurate), Some(true));
        let many = crate::synthetic::scene(64, 1, 1.0);
        assert_eq!(BakedMaterials::squares(&many, SpecularAccuracy::Accurate), Some(false));
    }

    #[test]
    fn material_data_bakes_small_f32_tables() {
        let max = super::super::layout::MATERIAL_BAKE_MAX;
        assert_eq!(MaterialData::Auto.bakes(4, Precision::F32).ok(), Some(true));
        assert_eq!(MaterialData::Auto.bakes(max, Precision::F32).ok(), Some(true));
        assert_eq!(MaterialData::Auto.bakes(max + 1, Precision::F32).ok(), Some(false));
        assert_eq!(MaterialData::Auto.bakes(4, Precision::F16).ok(), Some(false));
        assert_eq!(MaterialData::Table.bakes(4, Precision::F32).ok(), Some(false));
        assert_eq!(MaterialData::Baked.bakes(1, Precision::F32).ok(), Some(true));
        let e = MaterialData::Baked.bakes(max + 1, Precision::F32).expect_err("too many").to_string();
        assert!(e.contains("1 to 8") && e.contains("has 9"), "{e}");
        let e = MaterialData::Baked.bakes(2, Precision::F64).expect_err("f64").to_string();
        assert!(e.contains("f32") && e.contains("f64"), "{e}");
        // A baked table carries its exponents only for the accurate power.
        let scene = Scene { materials: materials(&[8.0, 32.0]), ..Scene::default() }; // 40 + 0 + 2 + 2
        let b = BakedMaterials::of(&scene, SpecularAccuracy::Accurate).expect("bakes");
        assert!(b.integer_power && b.count == 2 && b.constants.len() == 2 * 12 + 2);
        let f = BakedMaterials::of(&scene, SpecularAccuracy::Fast).expect("bakes");
        assert!(!f.integer_power && f.constants.len() == 2 * 12);
        assert_eq!(BakedMaterials::squares(&scene, SpecularAccuracy::Accurate), Some(true));
        assert_eq!(BakedMaterials::squares(&scene, SpecularAccuracy::Fast), Some(false));
        let spec = KernelSpec {
            materials: Some(b),
            ..KernelSpec::for_plan(
                &ChunkPlan::new(1, 0, 0),
                SceneTerms::of(&scene),
                SpecularAccuracy::Accurate,
                false,
                false,
            )[0]
            .clone()
        };
        let data = spec.data();
        let get = |id: u32| data.entries().iter().find(|(i, _)| *i == id).map(|(_, v)| *v);
        assert_eq!((get(14), get(15)), (Some(2), Some(1)));
        assert_eq!(get(super::super::layout::EXPONENT_BAKE_BASE + 1), Some(32));
    }

    #[test]
    fn auto_bakes_only_f32_unculled_scenes_of_few_chunks() {
        let scene = |points: usize| crate::synthetic::scene(points, 1, 16.0 / 9.0);
        let few = scene(64 * AUTO_BAKE_MAX_CHUNKS);
        let many = scene(64 * AUTO_BAKE_MAX_CHUNKS + 1);
        assert_eq!(ChunkPlan::for_scene(&few).chunks.len(), AUTO_BAKE_MAX_CHUNKS);
        assert!(LightData::Auto.bakes(&few, Precision::F32, false, false));
        assert!(!LightData::Auto.bakes(&many, Precision::F32, false, false));
        assert!(!LightData::Auto.bakes(&few, Precision::F32, true, false));
        assert!(!LightData::Auto.bakes(&few, Precision::F32, false, true));
        assert!(!LightData::Auto.bakes(&few, Precision::F64, false, false));
        assert!(!LightData::Auto.bakes(&few, Precision::F16, false, false));
        assert!(LightData::Baked.bakes(&many, Precision::F64, true, true));
        assert!(!LightData::Uniform.bakes(&few, Precision::F32, false, false));
    }
    use crate::model::{Attenuation, Material, PointLight, Space};
    use glam::DVec3;

    #[test]
    fn plans_balance_chunks() {
        let p = ChunkPlan::new(65, 1, 0);
        assert_eq!(p.chunks.len(), 2);
        assert_eq!(p.chunks[0].points, 0..33);
        assert_eq!(p.chunks[1].points, 33..65);
        assert_eq!(p.chunks[0].dirs, 0..1);
        assert_eq!(p.chunks[1].dirs, 1..1);
        let p = ChunkPlan::new(0, 0, 0);
        assert_eq!(p.chunks.len(), 1);
        let p = ChunkPlan::new(1024, 40, 3);
        assert_eq!(p.chunks.len(), 16);
        assert!(p.chunks.iter().all(|c| c.points.len() == 64));
        let total: usize = p.chunks.iter().map(|c| c.dirs.len()).sum();
        assert_eq!(total, 40);
    }

    #[test]
    fn cull_radius_solves_the_attenuation_polynomial() {
        let att = Attenuation { a: 0.05, b: 0.1, c: 1.0 };
        let (coef, eps) = (0.8, 1.0 / 1024.0);
        let r = cull_radius(att, coef, eps);
        let exact = r / (1.0 + 1e-5); // the radius is enlarged by 1e-5 for the f32 test
        assert!((coef * att.at(exact) - eps).abs() < 1e-7 * eps, "att(r) * coef = {}", coef * att.at(exact));
        assert!(coef * att.at(r) < eps);
        assert!(coef * att.at(r * 1.001) < eps);
        // Linear only, constant only, nothing to cull, no contribution at all.
        let lin = Attenuation { a: 0.0, b: 2.0, c: 1.0 };
        let r = cull_radius(lin, 1.0, 0.01) / (1.0 + 1e-5);
        assert!((lin.at(r) - 0.01).abs() < 1e-8);
        assert_eq!(cull_radius(Attenuation { a: 0.0, b: 0.0, c: 1.0 }, 1.0, 0.5), f64::INFINITY);
        assert_eq!(cull_radius(Attenuation { a: 0.0, b: 0.0, c: 4.0 }, 1.0, 0.5), 0.0);
        assert_eq!(cull_radius(att, 0.0, 0.1), 0.0);
        assert_eq!(cull_radius(att, 1.0, 0.0), f64::INFINITY);
    }

    #[test]
    fn terms_follow_the_scene() {
        let mut s = Scene::default();
        s.lights.push(Light::Point(PointLight {
            range: None,
            position: DVec3::ONE,
            diffuse: DVec3::ONE,
            specular: DVec3::ZERO,
            attenuation: Attenuation { a: 0.0, b: 0.0, c: 2.0 },
            space: Space::World,
        }));
        let t = SceneTerms::of(&s);
        assert!(!t.specular, "no light has a specular colour");
        assert!(t.constant_attenuation);
        assert!(t.single_material);
        s.materials.push(Material::default());
        if let Light::Point(p) = &mut s.lights[0] {
            p.specular = DVec3::ONE;
            p.attenuation = Attenuation::INVERSE_SQUARE;
        }
        let t = SceneTerms::of(&s);
        assert!(t.specular && !t.constant_attenuation && !t.single_material);
        assert!(t.same_attenuation && t.same_colors, "one light agrees with itself");
        // A second light: the same coefficients keep same_attenuation, others (even a directional light
        // in between) do not matter, a different c turns it off.
        s.lights.push(Light::Directional(crate::model::DirectionalLight {
            direction: DVec3::NEG_Z,
            diffuse: DVec3::ONE,
            specular: DVec3::ONE,
            space: Space::World,
        }));
        let mut second = s.lights[0].clone();
        s.lights.push(second.clone());
        assert!(SceneTerms::of(&s).same_attenuation);
        if let Light::Point(p) = &mut second {
            p.attenuation.c = 1.5;
        }
        s.lights.push(second);
        assert!(!SceneTerms::of(&s).same_attenuation);
        assert!(!SceneTerms::general(SpecularModel::Phong).same_attenuation);
        assert!(SceneTerms::general(SpecularModel::BlinnPhong).blinn);
        assert!(!SceneTerms::general(SpecularModel::Phong).blinn);
    }
}
