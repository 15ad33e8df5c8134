#version 460
// The lighting pass: for every pixel of a G-buffer band, the full Phong sum over one chunk of lights.
//
// Why the code looks like this (lavapipe; measured, see docs/design.md):
//   * Light data is read from uniform buffers at constant offsets, in straight-line code. llvmpipe emits
//     one scalar load + broadcast for such a read, but a per-lane gather (8 loads) for any read inside a
//     loop or a branch. So the light loop is unrolled: POINT_COUNT etc. are specialisation constants and
//     each `if (k < POINT_COUNT)` folds away when the pipeline is created. A scene with more lights than
//     one chunk holds is shaded by several dispatches that accumulate (ACCUMULATE).
//   * No early return: invocations outside the band compute on a clamped pixel and skip the store.
//   * Every term a scene does not use is removed by a specialisation constant.
#extension GL_GOOGLE_include_directive : require

#include "precision.glsl"

#if defined(CULL)
#extension GL_KHR_shader_subgroup_arithmetic : require
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_vote : require
// Tiled culling: one 16x16 tile per workgroup (see main()).
layout(local_size_x = 16, local_size_y = 16, local_size_z = 1) in;
#define TILE_THREADS 256u
#define CULL_CAPACITY 1024u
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

#define MAX_POINT 64
#define MAX_DIR 16
#define MAX_SPOT 16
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
    gvec4 diffuse;     // rgb
    gvec4 specular;    // rgb
    gvec4 attenuation; // a, b, c, 1/c
    gvec4 position_lo; // xyz: light position - position.xyz, the rounding residual (0 in f64)
};
struct DirLight {
    gvec4 direction;   // xyz: unit vector towards the light (-normalize(travel direction))
    gvec4 diffuse;
    gvec4 specular;
};
struct SpotLight {
    PointLight light;
    gvec4 axis;        // xyz: unit direction the spot points along; w: cos(outer angle)
    gvec4 cone;        // x: cos(inner angle), y: 1 / (cos inner - cos outer)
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
#include "mathx.glsl"
#include "phong.glsl"

#if defined(CULL)
// Every point light of the frame; position.w holds the squared cull radius (+inf: never culled).
layout(std430, set = 0, binding = 10) readonly buffer CullLights { PointLight cull_lights[]; };
shared uint tile_min[3];
shared uint tile_max[3];
shared uint tile_count;
shared uint tile_list[CULL_CAPACITY];

// Order-preserving map of floats to uints, for atomic min/max.
uint float_key(float f) {
    uint b = floatBitsToUint(f);
    return (b & 0x80000000u) != 0u ? ~b : b | 0x80000000u;
}
float key_float(uint k) {
    return uintBitsToFloat((k & 0x80000000u) != 0u ? k & 0x7fffffffu : ~k);
}
#endif

#if defined(OUT_IMG)
layout(set = 0, binding = 8, rgba32f) uniform image2D out_image;
#elif defined(PRECISION_F64)
// The f64 variant keeps its result in f64 (32 bytes per pixel) so it can be checked to 1e-12.
layout(std430, set = 0, binding = 8) buffer Out { dvec4 out_pixels[]; };
#else
layout(std430, set = 0, binding = 8) buffer Out { vec4 out_pixels[]; };
#endif

void point_light(PointLight l, Surface s, inout Sums acc) {
    rvec3 L;
    greal att;
    point_geometry(l.position, l.position_lo, l.attenuation, s.P, L, att);
    add_light(s, L, att, l.diffuse.xyz, l.specular.xyz, acc);
}

void dir_light(DirLight l, Surface s, inout Sums acc) {
    add_light(s, rvec3(l.direction.xyz), greal(1.0), l.diffuse.xyz, l.specular.xyz, acc);
}

void spot_light(SpotLight l, Surface s, inout Sums acc) {
    rvec3 L;
    greal att;
    point_geometry(l.light.position, l.light.position_lo, l.light.attenuation, s.P, L, att);
    att *= spot_falloff(L, l.axis, l.cone);
    add_light(s, L, att, l.light.diffuse.xyz, l.light.specular.xyz, acc);
}

#define UNROLL4(F, b) F(b) F((b) + 1) F((b) + 2) F((b) + 3)
#define UNROLL16(F, b) UNROLL4(F, b) UNROLL4(F, (b) + 4) UNROLL4(F, (b) + 8) UNROLL4(F, (b) + 12)
#define UNROLL64(F, b) UNROLL16(F, b) UNROLL16(F, (b) + 16) UNROLL16(F, (b) + 32) UNROLL16(F, (b) + 48)
#define POINT(k) if ((k) < POINT_COUNT) point_light(points[k], s, acc);
#define DIR(k) if ((k) < DIR_COUNT) dir_light(dirs[k], s, acc);
#define SPOT(k) if ((k) < SPOT_COUNT) spot_light(spots[k], s, acc);

void main() {
    uvec2 gid = gl_GlobalInvocationID.xy;
    bool inside = gid.x < pc.extent.x && gid.y < pc.extent.y;
    uvec2 local = min(gid, pc.extent - 1u);

    vec3 P_raw;
    vec3 N_raw;
    uint material;
    bool coded_valid;
    load_texel(local, P_raw, N_raw, material, coded_valid);

    // Background: non-finite or out-of-range position, zero or non-finite normal. NaN fails every
    // comparison, so each test below is false for NaN.
    bool p_ok = all(lessThanEqual(abs(P_raw), vec3(COORD_LIMIT)));
    bool n_finite = all(lessThanEqual(abs(N_raw), vec3(3.4028234663852886e38)));
    bool n_nonzero = any(notEqual(N_raw, vec3(0.0)));
    bool valid = coded_valid && p_ok && n_finite && n_nonzero;
    vec3 P32 = valid ? P_raw : vec3(0.0);
    vec3 N32 = valid ? N_raw : vec3(0.0, 0.0, 1.0);
    uint m = SINGLE_MATERIAL ? 0u : min(material, pc.material_max);

    Surface s;
    s.P = gvec3(P32);
    s.N = rvec3(safe_normalize(gvec3(N32)));
    s.V = rvec3(normalize0(offset_from(frame.eye.xyz, gvec3(frame.eye_lo.xyz), s.P)));
    real n_dot_v = dot(s.N, s.V);
    s.t_min = dot(s.V, s.V) > real(0.0) ? real(0.0) : real(1.0);
    s.Rv = real(2.0) * n_dot_v * s.N - s.V;
    Material mat;
#if defined(PRECISION_F64)
    mat = materials[m];
#else
    if (SINGLE_MATERIAL) {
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
#if defined(CULL)
    // 1. The tile's world-space bounds: a workgroup reduction over its covered pixels.
    if (gl_LocalInvocationIndex == 0u) {
        for (int k = 0; k < 3; ++k) {
            tile_min[k] = 0xffffffffu;
            tile_max[k] = 0u;
        }
        tile_count = 0u;
    }
    barrier();
    // The subgroup's bounds first (a vector reduction), then one atomic per subgroup and axis: shared
    // atomics run lane by lane on lavapipe.
    bool covered = inside && valid;
    vec3 sub_lo = subgroupMin(covered ? P32 : vec3(uintBitsToFloat(0x7f800000u)));
    vec3 sub_hi = subgroupMax(covered ? P32 : vec3(-uintBitsToFloat(0x7f800000u)));
    bool any_covered = subgroupAny(covered);
    if (subgroupElect() && any_covered) {
        for (int k = 0; k < 3; ++k) {
            atomicMin(tile_min[k], float_key(sub_lo[k]));
            atomicMax(tile_max[k], float_key(sub_hi[k]));
        }
    }
    barrier();
    vec3 lo = vec3(key_float(tile_min[0]), key_float(tile_min[1]), key_float(tile_min[2]));
    vec3 hi = vec3(key_float(tile_max[0]), key_float(tile_max[1]), key_float(tile_max[2]));
    bool tile_empty = tile_min[0] > tile_max[0];
    // 2. Keep the lights whose cull sphere reaches the tile's box (each invocation tests 1/256th).
    for (uint i = gl_LocalInvocationIndex; i < pc.light_count; i += TILE_THREADS) {
        vec4 c = cull_lights[pc.light_base + i].position;
        vec3 d = c.xyz - clamp(c.xyz, lo, hi);
        if (!tile_empty && dot(d, d) <= c.w) {
            uint slot = atomicAdd(tile_count, 1u);
            if (slot < CULL_CAPACITY) {
                tile_list[slot] = pc.light_base + i;
            }
        }
    }
    barrier();
    // 3. Every pixel sums the tile's lights.
    uint n = min(tile_count, CULL_CAPACITY);
    for (uint k = 0u; k < n; ++k) {
        point_light(cull_lights[tile_list[k]], s, acc);
    }
#else
    UNROLL64(POINT, 0)
#endif
    UNROLL16(DIR, 0)
    UNROLL16(SPOT, 0)

    // Clamp the sums before the material products: inf * 0 would be NaN.
    avec3 color = avec3(mat.kd.xyz) * min(acc.diffuse, avec3(GREAL_MAX));
    if (SPECULAR) {
        color += avec3(mat.ks.xyz) * min(acc.specular, avec3(GREAL_MAX));
    }
    if (AMBIENT) {
        color += avec3(mat.ambient.xyz);
    }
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
