#version 460
// The lighting pass: for every pixel of a G-buffer band, the full Phong sum over one chunk of lights.
//
// Why the code looks like this (lavapipe; measured, see docs/design.md):
//   * Light data is read from uniform buffers at constant offsets, in straight-line code. llvmpipe emits
//     one scalar load + broadcast for such a read, but a per-lane gather (8 loads) for any read inside a
//     loop or a branch. So the light loops are unrolled: POINT_COUNT etc. are specialisation constants,
//     and each `[[unroll]]` loop becomes that many copies of its body, with constant offsets, when the
//     pipeline is created. The SPIR-V holds one copy, not one per slot: Mesa's front end works on the
//     module before specialisation, and 96 written-out slots cost ~1.5 s per pipeline against ~0.1 s.
//     A scene with more lights than one chunk holds is shaded by several dispatches that accumulate
//     (ACCUMULATE).
//   * No early return: invocations outside the band compute on a clamped pixel and skip the store.
//   * Every term a scene does not use is removed by a specialisation constant.
#extension GL_GOOGLE_include_directive : require
#extension GL_EXT_control_flow_attributes : require

#include "precision.glsl"

#if defined(CULL)
#extension GL_KHR_shader_subgroup_arithmetic : require
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_vote : require
// Tiled culling: one 16x16 tile per workgroup (see main()).
layout(local_size_x = 16, local_size_y = 16, local_size_z = 1) in;
#define TILE_THREADS 256u
#define CULL_CAPACITY 1024u
#if defined(CULL_TAIL)
#extension GL_EXT_shader_atomic_float : require
#endif
#else
layout(local_size_x = 8, local_size_y = 8, local_size_z = 1) in;
#endif

// ---- specialisation constants (mirrored by src/shade/variant.rs) ------------------------------------
layout(constant_id = 0) const int POINT_COUNT = 0;       // point lights in this chunk (<= MAX_POINT)
layout(constant_id = 1) const int DIR_COUNT = 0;         // directional lights (<= MAX_DIR)
layout(constant_id = 2) const int SPOT_COUNT = 0;        // spot lights (<= MAX_SPOT)
layout(constant_id = 3) const bool SPECULAR = true;      // some ks * is != 0
layout(constant_id = 4) const bool BLINN = false;        // Blinn-Phong instead of Phong
layout(constant_id = 5) const int ATTENUATION = 2;       // 1: every a = b = 0 (att = 1/c); 2: full
layout(constant_id = 6) const bool SINGLE_MATERIAL = false;
layout(constant_id = 7) const bool ACCUMULATE = false;   // add to the output instead of writing it
layout(constant_id = 8) const bool AMBIENT = true;       // add ka * ia (first chunk only)
layout(constant_id = 9) const int SPECULAR_MODE = 1;     // 0 fast pow, 1 accurate, 2 Schlick
layout(constant_id = 10) const bool COMPENSATED = false; // Kahan-compensated light sums
layout(constant_id = 11) const bool RANGE = false;       // some light has a range cutoff (position.w = range^2)
layout(constant_id = 12) const bool SAME_COLORS = false; // every point/spot light has specular == diffuse
layout(constant_id = 13) const bool SAME_ATTENUATION = false; // every point/spot light has the same a, b, c
// Baked materials (f32): the table, of at most 8 entries, arrives as specialisation constants
// (baked_materials.glsl) and each pixel picks its entry with selects instead of fetching three texels.
layout(constant_id = 14) const int BAKED_MATERIALS = 0;  // entries baked (0: read the table per pixel)
// With baked materials whose shininess values are all integers below 2^14: x^alpha by repeated
// squaring (mathx.glsl, integer_power_1m) instead of exp2(alpha log2 x).
layout(constant_id = 15) const bool INTEGER_POWER = false;
// Some point or spot light's colours arrive divided by its colour scale s (diffuse.w, a power of two;
// layout::colour_scale): its attenuation is then s / den. Without, every s is 1 and is not read.
layout(constant_id = 16) const bool COLOUR_SCALE = true;
// Some light can be bright (attenuation or directional specular colour of 2^40 or more): its specular
// powers are then kept down to 2^-125 where it is (power_min in phong.glsl). Without, every power below
// 2^-60 is flushed, as no light can lose more than 2^-20 by it.
layout(constant_id = 17) const bool BRIGHT = true;

#define MAX_POINT 64
#define MAX_DIR 16
#define MAX_SPOT 16
// The light loops' bounds, clamped to the arrays: the host never asks for more, and a count past them
// then reads no light block out of range.
const int POINT_LOOP = POINT_COUNT < MAX_POINT ? POINT_COUNT : MAX_POINT;
const int DIR_LOOP = DIR_COUNT < MAX_DIR ? DIR_COUNT : MAX_DIR;
const int SPOT_LOOP = SPOT_COUNT < MAX_SPOT ? SPOT_COUNT : MAX_SPOT;
// One light in the dispatch (no culling, no bright light): its power and weight are kept apart (Sums,
// phong.glsl). A light that is not bright has att x is < 2^41 and (directional) is < 2^40, and valid
// materials have ks <= 2^20, so ks x is x att cannot saturate where the power would bring the term
// back into range: the result is the other form's up to rounding. With a bright light it could (a
// colour of 2e38 at p = 0.5 came out 6% low), so bright lights take the general sum.
#if defined(CULL)
const bool ONE_LIGHT = false;
#else
const bool ONE_LIGHT = POINT_LOOP + DIR_LOOP + SPOT_LOOP == 1 && !COMPENSATED && !BRIGHT;
#endif
#if defined(PRECISION_F64)
#define MAX_MATERIALS 512
#else
#define MAX_MATERIALS 1024
#endif

// ---- per-frame data (mirrored by src/shade/layout.rs) -----------------------------------------------
layout(std140, set = 0, binding = 0) uniform Frame {
    gvec4 eye;           // xyz
    mat4 inv_view_proj;  // depth layout only: NDC -> world
    vec4 viewport;       // full image: width, height, 1/width, 1/height
    vec4 eye_lo;         // xyz: eye - eye.xyz, the rounding residual (0 in f64)
} frame;

struct PointLight {
    gvec4 position;    // xyz; w: squared range cutoff (+inf: none; culling: squared cull radius)
    gvec4 diffuse;     // rgb, divided by the colour scale s; w: s (a power of two, layout::colour_scale)
    gvec4 specular;    // rgb, divided by s
    gvec4 attenuation; // a, b, c, s/c
    gvec4 position_lo; // xyz: light position - position.xyz, the rounding residual (0 in f64)
};
struct DirLight {
    gvec4 direction;   // xyz: unit vector towards the light (-normalize(travel direction)); w: the
                       // power's flush (power_min in phong.glsl; layout::dir_power_min)
    gvec4 diffuse;
    gvec4 specular;
};
struct SpotLight {
    PointLight light;
    gvec4 axis;        // xyz: unit direction the spot points along; w: 1 - cos(outer angle)
    gvec4 cone;        // x: 1 - cos(inner angle), y: 1 / (cos inner - cos outer) (see spot_falloff)
};
struct Material {
    gvec4 ambient;     // ka * ia, rgb
    gvec4 kd;          // rgb; w: shininess
    gvec4 ks;          // rgb; w: 0^shininess (1 if shininess == 0, else 0)
};

layout(std140, set = 0, binding = 1) uniform Points { PointLight points[MAX_POINT]; };
layout(std140, set = 0, binding = 2) uniform Dirs { DirLight dirs[MAX_DIR]; };
layout(std140, set = 0, binding = 3) uniform Spots { SpotLight spots[MAX_SPOT]; };
layout(std140, set = 0, binding = 4) uniform Materials { Material materials[MAX_MATERIALS]; };
#if !defined(PRECISION_F64)
// The same table as binding 4, viewed as RGBA32F texels (3 per material): a per-pixel (non-uniform)
// fetch through a texel buffer costs ~2.5x less on lavapipe than a gather from the uniform buffer.
layout(set = 0, binding = 9) uniform samplerBuffer material_table;
#endif

#include "gbuffer.glsl"
#if !defined(PRECISION_F64)
#include "baked_materials.glsl"
#endif
#include "mathx.glsl"
#include "phong.glsl"
#if defined(BAKED)
// Baked lights: the chunk's light blocks arrive as specialisation constants (ids 100 on, generated by
// build.rs), not through the uniform buffers. Every light value is then a compile-time constant that
// the code generator folds into the arithmetic as a memory operand, where a uniform value needs a
// scalar load and a broadcast first (measured ~1.4x faster at 64 lights). One pipeline per light set.
#include "baked.glsl"
#endif

#if defined(CULL)
// Every point light of the frame; position.w holds the squared cull radius (+inf: never culled).
layout(std430, set = 0, binding = 10) readonly buffer CullLights { PointLight cull_lights[]; };
shared uint tile_min[3];
shared uint tile_max[3];
shared uint tile_count;
shared uint tile_list[CULL_CAPACITY];

#if defined(CULL_TAIL)
// The culled lights' summed contribution, estimated (docs/numerics.md, "Culling's tail estimate").
// Culled lights are binned by their direction from a reference point (an 8 x 8 octahedral grid) and each
// bin becomes one aggregate light. Far lights are binned once per 64 x 64-pixel supertile by a prepass
// (TAIL_PREPASS, into `tail_data`); each tile moves those bins to its own centre and adds the culled
// lights the supertile did not take. Per bin, with w = att(D) id and s = att(D) is at the reference point, q the
// light's offset from it, L = q / |q| and lum the sum of w and s:
//   sum w (rgb), sum s (rgb), sum lum L (the resultant), sum lum q and sum lum.
#define TAIL_K 8
#define TAIL_BINS 64
#define TAIL_SUPER 4u               // tiles per supertile side
#define TAIL_RECORD 258u            // vec4s per supertile: lo, hi, then 4 per bin
layout(std430, set = 0, binding = 11) buffer TailData { vec4 tail_data[]; };
shared float bin_w[TAIL_BINS * 3];
shared float bin_s[TAIL_BINS * 3];
shared float bin_r[TAIL_BINS * 3];
shared float bin_q[TAIL_BINS * 4];  // xyz: sum lum q; w: sum lum

uint tail_bin(vec3 L) {
    // Octahedral map of the unit vector L onto [-1, 1]^2, then a TAIL_K x TAIL_K grid.
    vec2 e = L.xy / (abs(L.x) + abs(L.y) + abs(L.z));
    if (L.z < 0.0) {
        e = (1.0 - abs(e.yx)) * vec2(e.x >= 0.0 ? 1.0 : -1.0, e.y >= 0.0 ? 1.0 : -1.0);
    }
    uvec2 g = uvec2(clamp((e * 0.5 + 0.5) * float(TAIL_K), vec2(0.0), vec2(float(TAIL_K) - 0.5)));
    return g.y * uint(TAIL_K) + g.x;
}

// Whether the supertile (box lo..hi, squared diagonal d2) bins the light at c (w: squared cull radius):
// it lies beyond both its cull radius and the diagonal. The prepass and the tiles evaluate exactly this
// expression on the same values, so they agree on every light.
bool tail_far(vec4 c, vec3 lo, vec3 hi, float d2) {
    precise vec3 d = c.xyz - clamp(c.xyz, lo, hi);
    precise float dd = dot(d, d);
    return dd > max(c.w, d2);
}

void zero_bins() {
    if (gl_LocalInvocationIndex < uint(TAIL_BINS)) {
        uint b = gl_LocalInvocationIndex;
        for (uint k = 0u; k < 3u; ++k) {
            bin_w[3u * b + k] = 0.0;
            bin_s[3u * b + k] = 0.0;
            bin_r[3u * b + k] = 0.0;
        }
        for (uint k = 0u; k < 4u; ++k) {
            bin_q[4u * b + k] = 0.0;
        }
    }
}
#endif

// Order-preserving map of floats to uints, for atomic min/max.
uint float_key(float f) {
    uint b = floatBitsToUint(f);
    return (b & 0x80000000u) != 0u ? ~b : b | 0x80000000u;
}
float key_float(uint k) {
    return uintBitsToFloat((k & 0x80000000u) != 0u ? k & 0x7fffffffu : ~k);
}
#endif

#if defined(TAIL_PREPASS)
// The tail prepass writes no output: it declares none, so one prepass serves buffer and image outputs.
#elif defined(OUT_IMG)
layout(set = 0, binding = 8, rgba32f) uniform image2D out_image;
#elif defined(PRECISION_F64)
// The f64 variant keeps its result in f64 (32 bytes per pixel) so it can be checked to 1e-12.
layout(std430, set = 0, binding = 8) buffer Out { dvec4 out_pixels[]; };
#else
layout(std430, set = 0, binding = 8) buffer Out { vec4 out_pixels[]; };
#endif

// att_coef is the light's attenuation, or (SAME_ATTENUATION) the first light's: one read for all lights.
// With COLOUR_SCALE its w, s / c, is the light's own (the colour scale s = diffuse.w differs between
// lights).
void point_light(PointLight l, gvec4 att_coef, Surface s, inout Sums acc) {
    rvec3 L;
    greal att;
    gvec4 coef = COLOUR_SCALE ? gvec4(att_coef.xyz, l.attenuation.w) : att_coef;
    greal scale = COLOUR_SCALE ? l.diffuse.w : greal(1.0);
    gvec3 Lg;
    point_geometry(l.position, l.position_lo, coef, scale, s.P, L, Lg, att);
    // One colour read per light when specular == diffuse (scalar uniform reads cost ~5 instructions each).
    add_light(s, L, att, l.diffuse.xyz, SAME_COLORS ? l.diffuse.xyz : l.specular.xyz, power_min(att), acc);
}

void dir_light(DirLight l, Surface s, inout Sums acc) {
#if defined(PRECISION_F64)
    greal p_min = greal(0.0);
#else
    greal p_min = l.direction.w; // layout::dir_power_min (read only with BRIGHT: add_light)
#endif
    add_light(s, rvec3(l.direction.xyz), greal(1.0), l.diffuse.xyz, l.specular.xyz, p_min, acc);
}

void spot_light(SpotLight l, gvec4 att_coef, Surface s, inout Sums acc) {
    rvec3 L;
    greal att;
    gvec4 coef = COLOUR_SCALE ? gvec4(att_coef.xyz, l.light.attenuation.w) : att_coef;
    greal scale = COLOUR_SCALE ? l.light.diffuse.w : greal(1.0);
    gvec3 Lg;
    point_geometry(l.light.position, l.light.position_lo, coef, scale, s.P, L, Lg, att);
    att *= spot_falloff(Lg, l.axis, l.cone);
    add_light(s, L, att, l.light.diffuse.xyz, SAME_COLORS ? l.light.diffuse.xyz : l.light.specular.xyz,
              power_min(att), acc);
}

// The largest |v_i| as its bit pattern. The bits of |x| order as unsigned integers the way |x| does,
// with inf above every finite value and NaN above inf, so integer max needs no NaN handling.
uint abs_bits_max(vec3 v) {
    uvec3 b = floatBitsToUint(v) & 0x7fffffffu;
    return max(max(b.x, b.y), b.z);
}

// Background: a position with some |P_i| > 2^62 (COORD_LIMIT) or not finite, a normal that is zero or
// not finite -- the rule of gbuffer::is_background. Tested on the bits (abs_bits_max): the position is
// fine when its key is <= COORD_LIMIT_BITS, the normal when its key k has 0 < k <= 0x7f7fffff (the
// largest finite f32), i.e. when k - 1 (wrapping) <= 0x7f7ffffe. The position's key is shifted onto that
// bound, so one comparison decides both. (llvmpipe packs the result of every vector comparison before
// a boolean and/or: written as four float tests, this cost 41 more instructions per invocation.)
bool is_surface(vec3 P_raw, uint n_key, bool coded_valid) {
    uint key = max(abs_bits_max(P_raw) + (0x7f7ffffeu - COORD_LIMIT_BITS), n_key - 1u);
    return coded_valid && key <= 0x7f7ffffeu;
}

#if defined(CULL)
void init_bounds() {
    if (gl_LocalInvocationIndex == 0u) {
        for (int k = 0; k < 3; ++k) {
            tile_min[k] = 0xffffffffu;
            tile_max[k] = 0u;
        }
        tile_count = 0u;
    }
}

// The subgroup's bounds of the covered positions first (a vector reduction), then one atomic per
// subgroup and axis: shared atomics run lane by lane on lavapipe.
void reduce_bounds(bool covered, vec3 lo, vec3 hi) {
    vec3 sub_lo = subgroupMin(covered ? lo : vec3(uintBitsToFloat(0x7f800000u)));
    vec3 sub_hi = subgroupMax(covered ? hi : vec3(-uintBitsToFloat(0x7f800000u)));
    bool any_covered = subgroupAny(covered);
    if (subgroupElect() && any_covered) {
        for (int k = 0; k < 3; ++k) {
            atomicMin(tile_min[k], float_key(sub_lo[k]));
            atomicMax(tile_max[k], float_key(sub_hi[k]));
        }
    }
}
#endif

#if defined(CULL_TAIL)
// Adds the culled light l to its direction bin, seen from the reference point ref. position_lo.w is its
// squared range (+inf: none); beyond it the light adds exactly nothing.
void bin_light(PointLight l, vec3 ref) {
    vec3 q = offset_from(l.position.xyz, l.position_lo.xyz, ref);
    float q2 = dot(q, q);
    float inv = q2 > 0.0 ? inversesqrt(q2) : 0.0;
    vec3 L = q * inv;
    float dist = q2 * inv;
    float den = fma(fma(l.attenuation.x, dist, l.attenuation.y), dist, l.attenuation.z);
    float att = q2 > 0.0 && q2 <= l.position_lo.w ? flush_att(min(l.diffuse.w / den, GREAL_MAX)) : 0.0;
    vec3 w = att * l.diffuse.xyz;
    vec3 sp = att * (SAME_COLORS ? l.diffuse.xyz : l.specular.xyz);
    float lum = w.r + w.g + w.b + sp.r + sp.g + sp.b;
    if (lum > 0.0) {
        uint b = tail_bin(L);
        for (uint k = 0u; k < 3u; ++k) {
            atomicAdd(bin_w[3u * b + k], w[k]);
            atomicAdd(bin_s[3u * b + k], sp[k]);
            atomicAdd(bin_r[3u * b + k], lum * L[k]);
            atomicAdd(bin_q[4u * b + k], lum * q[k]);
        }
        atomicAdd(bin_q[4u * b + 3u], lum);
    }
}

// The aggregates as every pixel reads them (after `finish_bins`): qb, the lights' weighted mean offset
// from the tile's centre; rbar, their mean direction (the resultant, |rbar| <= 1); uq = qb / |qb|.
shared float agg_q[TAIL_BINS * 4];  // xyz: qb; w: |qb|^2
shared float agg_r[TAIL_BINS * 4];  // xyz: rbar; w: |rbar|
shared float agg_u[TAIL_BINS * 3];  // uq
shared float agg_w[TAIL_BINS * 3];  // sum w
shared float agg_s[TAIL_BINS * 3];  // sum s

// Bin b of the tile: the supertile's bin moved from the supertile's centre to the tile's (delta = tile
// centre - supertile centre) plus the tile's own bin (lights the supertile did not take).
void finish_bins(uint rec, vec3 delta, bool super_ok) {
    if (gl_LocalInvocationIndex >= uint(TAIL_BINS)) {
        return;
    }
    uint b = gl_LocalInvocationIndex;
    vec4 a = super_ok ? tail_data[rec + 2u + 4u * b] : vec4(0.0);
    vec4 sb = super_ok ? tail_data[rec + 3u + 4u * b] : vec4(0.0);
    vec4 rs = super_ok ? tail_data[rec + 4u + 4u * b] : vec4(0.0);
    vec4 qs = super_ok ? tail_data[rec + 5u + 4u * b] : vec4(0.0);
    float lum_s = a.w;
    vec3 q0 = lum_s > 0.0 ? qs.xyz / lum_s : vec3(0.0);
    vec3 r0 = lum_s > 0.0 ? rs.xyz / lum_s : vec3(0.0);
    vec3 q1 = q0 - delta;
    float q1_2 = dot(q1, q1);
    float scale = lum_s > 0.0 && q1_2 > 0.0 ? dot(q0, q0) / q1_2 : 0.0;
    vec3 r1 = r0 + length(r0) * (normalize0(q1) - normalize0(q0));
    vec3 W = a.xyz * scale + vec3(bin_w[3u * b], bin_w[3u * b + 1u], bin_w[3u * b + 2u]);
    vec3 S = sb.xyz * scale + vec3(bin_s[3u * b], bin_s[3u * b + 1u], bin_s[3u * b + 2u]);
    vec3 R = r1 * lum_s + vec3(bin_r[3u * b], bin_r[3u * b + 1u], bin_r[3u * b + 2u]);
    vec3 Q = q1 * lum_s + vec3(bin_q[4u * b], bin_q[4u * b + 1u], bin_q[4u * b + 2u]);
    float lum = lum_s + bin_q[4u * b + 3u];
    vec3 qb = lum > 0.0 ? Q / lum : vec3(0.0);
    vec3 rbar = lum > 0.0 ? R / lum : vec3(0.0);
    vec3 uq = normalize0(qb);
    for (uint k = 0u; k < 3u; ++k) {
        agg_q[4u * b + k] = qb[k];
        agg_r[4u * b + k] = rbar[k];
        agg_u[3u * b + k] = uq[k];
        agg_w[3u * b + k] = lum > 0.0 ? W[k] : 0.0;
        agg_s[3u * b + k] = lum > 0.0 ? S[k] : 0.0;
    }
    agg_q[4u * b + 3u] = dot(qb, qb);
    agg_r[4u * b + 3u] = length(rbar);
}

// One aggregate seen from the pixel at offset x from the tile's centre: its direction turns as qb - x
// does and its intensity falls as |qb|^2 / |qb - x|^2 (inverse square), a first-order correction to the
// resultant measured at the centre. Empty bins have w = s = 0 and |qb| = 0, so they add exactly 0.
void aggregate(uint b, Surface s, vec3 x, inout vec3 d_sum, inout vec3 s_sum) {
    vec3 qb = vec3(agg_q[4u * b], agg_q[4u * b + 1u], agg_q[4u * b + 2u]);
    vec3 v = qb - x;
    float v2 = dot(v, v);
    float inv = v2 > 0.0 ? inversesqrt(v2) : 0.0;
    float scale = agg_q[4u * b + 3u] * inv * inv;
    vec3 uq = vec3(agg_u[3u * b], agg_u[3u * b + 1u], agg_u[3u * b + 2u]);
    vec3 r = vec3(agg_r[4u * b], agg_r[4u * b + 1u], agg_r[4u * b + 2u]) + agg_r[4u * b + 3u] * (v * inv - uq);
    vec3 w = vec3(agg_w[3u * b], agg_w[3u * b + 1u], agg_w[3u * b + 2u]);
    d_sum += w * (scale * max(dot(s.N, r), 0.0));
    if (SPECULAR) {
        vec3 L = normalize0(r);
        vec3 sp = vec3(agg_s[3u * b], agg_s[3u * b + 1u], agg_s[3u * b + 2u]);
        greal p = specular_factor(s, L, dot(s.N, L));
        // With BRIGHT the accurate powers arrive unflushed (down to 2^-126): the aggregates, whose
        // colours are not colour-scaled, flush them below 2^-60 as they were before.
        s_sum += sp * (scale * (BRIGHT && p < greal(FLUSH_LIMIT) ? greal(0.0) : p));
    }
}
#endif

#if !defined(TAIL_PREPASS)
void main() {
    uvec2 gid = gl_GlobalInvocationID.xy;
    bool inside = gid.x < pc.extent.x && gid.y < pc.extent.y;
    uvec2 local = min(gid, pc.extent - 1u);

    vec3 P_raw;
    vec3 N_raw;
    uint material;
    bool coded_valid;
    load_texel(local, P_raw, N_raw, material, coded_valid);

    uint n_key = abs_bits_max(N_raw);
    bool valid = is_surface(P_raw, n_key, coded_valid);
    // A background pixel is shaded like any other and its result dropped at the store (`valid`): the
    // test then stays off the dependency chain from the G-buffer fetch to the lighting, which decides
    // the time at a few lights. Its values cannot slow the arithmetic down: they give infinities and
    // NaNs, never denormals (the attenuation and exp2 flushes hold for any input).
    uint m = SINGLE_MATERIAL ? 0u : min(material, pc.material_max);

    Surface s;
    s.P = gvec3(P_raw);
#if defined(PRECISION_F64)
    s.N = rvec3(safe_normalize(gvec3(N_raw)));
#else
    vec3 u = scaled_normal_f32(N_raw, n_key);
    float u2 = dot(u, u);
    s.N = rvec3(unit_normal_f32(u, u2));
#endif
    // V = normalize0(eye - P), written out so that t_min reuses its test instead of forming |V|^2.
    gvec3 to_eye = offset_from(frame.eye.xyz, gvec3(frame.eye_lo.xyz), s.P);
    greal eye_d2 = dot(to_eye, to_eye);
    bool eye_apart = eye_d2 >= greal(COINCIDENT_D2);
    s.V = rvec3(eye_apart ? to_eye * inversesqrt(eye_d2) : gvec3(0.0));
    s.t_min = eye_apart ? real(0.0) : real(1.0);
#if !defined(PRECISION_F64) && !defined(PRECISION_F16)
    // Rv = 2 (N.V) N - V formed from the scaled normal u (N = u / |u|) and to_eye (V = to_eye / |to_eye|)
    // as k u - V, k = 2 (u . to_eye) / (|to_eye| |u|^2): the same vector, but it waits for one square
    // root (|to_eye|), not for N's too. At a few lights this dependency chain decides the kernel's
    // time (measured 4% faster at one light). |k| <= 2 / |u| <= 2, and u = 0 (a normal flushed to 0)
    // gives k = 0 and Rv = -V, as N = 0 does.
    {
        float inv_u2 = u2 > 0.0 ? 1.0 / u2 : 0.0;
        float inv_w = eye_apart ? inversesqrt(eye_d2) : 0.0; // V's, shared after CSE
        float k = 2.0 * dot(u, to_eye) * (inv_w * inv_u2);
        s.Rv = k * u - s.V;
    }
#else
    real n_dot_v = dot(s.N, s.V);
    s.Rv = real(2.0) * n_dot_v * s.N - s.V;
#endif
    s.material = m;
    Material mat;
#if defined(PRECISION_F64)
    mat = materials[m];
#else
    if (BAKED_MATERIALS > 0) {
        // Constants, picked per pixel by selects (m < BAKED_MATERIALS: material_max clamps it).
        mat = BAKED_MATERIAL_0;
#define PICK_MATERIAL(k, M, E) \
        if ((k) > 0 && (k) < BAKED_MATERIALS) { \
            Material c = M; \
            bool here = m == uint(k); \
            mat.ambient = here ? c.ambient : mat.ambient; \
            mat.kd = here ? c.kd : mat.kd; \
            mat.ks = here ? c.ks : mat.ks; \
        }
        BAKED_MATERIAL_SLOTS(PICK_MATERIAL)
    } else if (SINGLE_MATERIAL) {
        mat = materials[0]; // constant offsets: scalar loads
    } else {
        int b = 3 * int(m);
        mat.ambient = texelFetch(material_table, b);
        mat.kd = texelFetch(material_table, b + 1);
        mat.ks = texelFetch(material_table, b + 2);
    }
#endif
    s.alpha = greal(mat.kd.w);
    s.zero_pow = s.alpha == greal(0.0) ? greal(1.0) : greal(0.0);

    Sums acc;
    acc.diffuse = avec3(0.0);
    acc.specular = avec3(0.0);
    acc.diffuse_c = avec3(0.0);
    acc.specular_c = avec3(0.0);
    acc.power = greal(0.0);
    acc.spec_weight = avec3(0.0);
#if defined(CULL)
    // 1. The tile's world-space bounds: a workgroup reduction over its covered pixels.
    init_bounds();
#if defined(CULL_TAIL)
    zero_bins();
#endif
    barrier();
    reduce_bounds(inside && valid, P_raw, P_raw);
    barrier();
    vec3 lo = vec3(key_float(tile_min[0]), key_float(tile_min[1]), key_float(tile_min[2]));
    vec3 hi = vec3(key_float(tile_max[0]), key_float(tile_max[1]), key_float(tile_max[2]));
    bool tile_empty = tile_min[0] > tile_max[0];
#if defined(CULL_TAIL)
    // With the tail estimate, lights nearer the box than its diagonal are kept too: an aggregate stands
    // for its lights well only where they are far compared with the tile. The supertile's record
    // (written by the prepass of this dispatch) holds its box and the bins of the lights it took.
    vec3 centre = 0.5 * (lo + hi);
    float near2 = tile_empty ? 0.0 : dot(hi - lo, hi - lo);
    uvec2 st = gl_WorkGroupID.xy / TAIL_SUPER;
    uint rec = (st.y * ((gl_NumWorkGroups.x + TAIL_SUPER - 1u) / TAIL_SUPER) + st.x) * TAIL_RECORD;
    vec4 s_lo = tail_data[rec];
    vec3 s_hi = tail_data[rec + 1u].xyz;
    bool super_ok = s_lo.w == 0.0; // not empty (a tile with pixels lies in a supertile with pixels)
    float s_d2 = dot(s_hi - s_lo.xyz, s_hi - s_lo.xyz);
#endif
    // 2. Keep the lights whose cull sphere reaches the tile's box (each invocation tests 1/256th).
    for (uint i = gl_LocalInvocationIndex; i < pc.light_count; i += TILE_THREADS) {
        vec4 c = cull_lights[pc.light_base + i].position;
        vec3 d = c.xyz - clamp(c.xyz, lo, hi);
#if defined(CULL_TAIL)
        float keep2 = max(c.w, near2);
#else
        float keep2 = c.w;
#endif
        if (!tile_empty && dot(d, d) <= keep2) {
            uint slot = atomicAdd(tile_count, 1u);
            if (slot < CULL_CAPACITY) {
                tile_list[slot] = pc.light_base + i;
            }
        }
#if defined(CULL_TAIL)
        else if (!tile_empty && !(super_ok && tail_far(c, s_lo.xyz, s_hi, s_d2))) {
            // Culled here and not taken by the supertile: the tile bins it itself.
            bin_light(cull_lights[pc.light_base + i], centre);
        }
#endif
    }
    barrier();
    // 3. Every pixel sums the tile's lights.
    uint n = min(tile_count, CULL_CAPACITY);
    for (uint k = 0u; k < n; ++k) {
        PointLight l = cull_lights[tile_list[k]];
        // position.w is the cull sphere (shrunk to the range); the per-pixel range cutoff is the range
        // itself (position_lo.w): a kept light still lights the tile's pixels beyond its cull radius.
        l.position.w = l.position_lo.w;
        point_light(l, l.attenuation, s, acc);
    }
#if defined(CULL_TAIL)
    // 4. The aggregates, straight-line once unrolled (constant shared offsets: scalar loads on lavapipe).
    finish_bins(rec, centre - 0.5 * (s_lo.xyz + s_hi), super_ok);
    barrier();
    vec3 tail_d = vec3(0.0);
    vec3 tail_sp = vec3(0.0);
    vec3 x = s.P - centre;
    [[unroll]] for (uint b = 0u; b < TAIL_BINS; ++b) {
        aggregate(b, s, x, tail_d, tail_sp);
    }
    // Every culled light adds less than E to any channel, so the tail lies in [0, E x culled]; so does
    // the estimate after this clamp, which keeps the guarantee |error| <= E x culled.
    // An aggregate of extreme lights can overflow (lum x q beyond f32): a non-finite estimate is
    // dropped (NaN fails the comparison), so the output stays finite whatever the scene.
    float culled = float(pc.light_count - min(tile_count, pc.light_count));
    vec3 tail_raw = vec3(mat.kd.xyz) * tail_d + (SPECULAR ? vec3(mat.ks.xyz) * tail_sp : vec3(0.0));
    vec3 tail_ok = mix(vec3(0.0), tail_raw, lessThanEqual(abs(tail_raw), vec3(3.4028234663852886e38)));
    vec3 tail = clamp(tail_ok, vec3(0.0), vec3(uintBitsToFloat(pc.cull_epsilon) * culled));
#endif
#elif defined(BAKED)
    [[unroll]] for (int k = 0; k < POINT_LOOP; ++k) {
        PointLight bl = BAKED_POINT(k);
        point_light(bl, bl.attenuation, s, acc);
    }
#else
    // With SAME_ATTENUATION every light reads the chunk's first light's coefficients: constant offsets,
    // so the compiler loads them once (scalar uniform reads cost ~5 instructions each on lavapipe).
    [[unroll]] for (int k = 0; k < POINT_LOOP; ++k) {
        point_light(points[k], points[SAME_ATTENUATION ? 0 : k].attenuation, s, acc);
    }
#endif
#if defined(BAKED)
    [[unroll]] for (int k = 0; k < DIR_LOOP; ++k) dir_light(BAKED_DIR(k), s, acc);
    [[unroll]] for (int k = 0; k < SPOT_LOOP; ++k) {
        SpotLight bl = BAKED_SPOT(k);
        spot_light(bl, bl.light.attenuation, s, acc);
    }
#else
    [[unroll]] for (int k = 0; k < DIR_LOOP; ++k) dir_light(dirs[k], s, acc);
    [[unroll]] for (int k = 0; k < SPOT_LOOP; ++k) {
        spot_light(spots[k], spots[SAME_ATTENUATION ? 0 : k].light.attenuation, s, acc);
    }
#endif

    // Clamp the sums before the material products: inf * 0 would be NaN. The specular term, the end
    // of the longest dependency chain, is added last.
    avec3 color = avec3(mat.kd.xyz) * min(acc.diffuse, avec3(GREAL_MAX));
    if (AMBIENT) {
        color += avec3(mat.ambient.xyz);
    }
    if (SPECULAR) {
        if (ONE_LIGHT) {
            // Both clamps keep the weight finite, so power x weight is never 0 x inf.
            avec3 k = min(avec3(mat.ks.xyz) * min(acc.spec_weight, avec3(GREAL_MAX)), avec3(GREAL_MAX));
            color += areal(acc.power) * k;
        } else {
            color += avec3(mat.ks.xyz) * min(acc.specular, avec3(GREAL_MAX));
        }
    }
#if defined(CULL_TAIL)
    color += tail;
#endif
    avec3 clamped = min(color, avec3(3.4028234663852886e38));
#if defined(PRECISION_F64) && !defined(OUT_IMG)
    dvec4 result = dvec4(clamped, 1.0LF);
    #define OUT_MAX dvec3(3.4028234663852886e38LF)
    #define OUT_ZERO dvec4(0.0LF)
#else
    vec4 result = vec4(vec3(clamped), 1.0);
    #define OUT_MAX vec3(3.4028234663852886e38)
    #define OUT_ZERO vec4(0.0)
#endif

#if defined(OUT_IMG)
    ivec2 xy = ivec2(pc.origin + local);
    if (ACCUMULATE) {
        if (inside && valid) {
            vec4 prev = imageLoad(out_image, xy);
            imageStore(out_image, xy, vec4(min(prev.rgb + result.rgb, vec3(3.4028234663852886e38)), 1.0));
        }
    } else if (inside) {
        imageStore(out_image, xy, valid ? result : vec4(0.0));
    }
#else
    uint o = pc.base_index + local.y * pc.row_stride + local.x;
    if (ACCUMULATE) {
        if (inside && valid) {
            out_pixels[o].rgb = min(out_pixels[o].rgb + result.rgb, OUT_MAX);
        }
    } else if (inside) {
        out_pixels[o] = valid ? result : OUT_ZERO;
    }
#endif
}
#else
// The tail prepass: one workgroup per 64 x 64-pixel supertile (each invocation covers 4 x 4 pixels).
// It writes the supertile's world-space box and bins every point light of this dispatch that lies
// beyond both its cull radius and the box's diagonal (`tail_far`), relative to the box's centre.
void main() {
    init_bounds();
    zero_bins();
    barrier();
    vec3 lo = vec3(uintBitsToFloat(0x7f800000u));
    vec3 hi = -lo;
    bool any_covered = false;
    uvec2 base = gl_WorkGroupID.xy * (16u * TAIL_SUPER) + gl_LocalInvocationID.xy * TAIL_SUPER;
    for (uint j = 0u; j < TAIL_SUPER * TAIL_SUPER; ++j) {
        uvec2 gid = base + uvec2(j % TAIL_SUPER, j / TAIL_SUPER);
        bool inside = gid.x < pc.extent.x && gid.y < pc.extent.y;
        vec3 P_raw;
        vec3 N_raw;
        uint material;
        bool coded_valid;
        load_texel(min(gid, pc.extent - 1u), P_raw, N_raw, material, coded_valid);
        bool covered = inside && is_surface(P_raw, abs_bits_max(N_raw), coded_valid);
        lo = covered ? min(lo, P_raw) : lo;
        hi = covered ? max(hi, P_raw) : hi;
        any_covered = any_covered || covered;
    }
    reduce_bounds(any_covered, lo, hi);
    barrier();
    vec3 s_lo = vec3(key_float(tile_min[0]), key_float(tile_min[1]), key_float(tile_min[2]));
    vec3 s_hi = vec3(key_float(tile_max[0]), key_float(tile_max[1]), key_float(tile_max[2]));
    bool empty = tile_min[0] > tile_max[0];
    float s_d2 = dot(s_hi - s_lo, s_hi - s_lo);
    vec3 centre = 0.5 * (s_lo + s_hi);
    if (!empty) {
        for (uint i = gl_LocalInvocationIndex; i < pc.light_count; i += TILE_THREADS) {
            vec4 c = cull_lights[pc.light_base + i].position;
            if (tail_far(c, s_lo, s_hi, s_d2)) {
                bin_light(cull_lights[pc.light_base + i], centre);
            }
        }
    }
    barrier();
    uint rec = (gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x) * TAIL_RECORD;
    if (gl_LocalInvocationIndex == 0u) {
        tail_data[rec] = vec4(s_lo, empty ? 1.0 : 0.0);
        tail_data[rec + 1u] = vec4(s_hi, 0.0);
    }
    if (gl_LocalInvocationIndex < uint(TAIL_BINS)) {
        uint b = gl_LocalInvocationIndex;
        uint o = rec + 2u + 4u * b;
        tail_data[o] = vec4(bin_w[3u * b], bin_w[3u * b + 1u], bin_w[3u * b + 2u], bin_q[4u * b + 3u]);
        tail_data[o + 1u] = vec4(bin_s[3u * b], bin_s[3u * b + 1u], bin_s[3u * b + 2u], 0.0);
        tail_data[o + 2u] = vec4(bin_r[3u * b], bin_r[3u * b + 1u], bin_r[3u * b + 2u], 0.0);
        tail_data[o + 3u] = vec4(bin_q[4u * b], bin_q[4u * b + 1u], bin_q[4u * b + 2u], 0.0);
    }
}
#endif
