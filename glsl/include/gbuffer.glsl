// G-buffer sources of the lighting kernel, one per compiled variant (GBUF_* define). Each provides
//   void load_texel(uvec2 local, out vec3 P, out vec3 N, out uint material, out bool coded_valid)
// where `local` is the invocation's pixel within the dispatched band. Layouts are mirrored by
// src/shade/layout.rs (the host-side encoders) and documented in docs/gbuffer.md.
//
//   GBUF_BUF       RGBA32F {P.xyz, material as float}, RGBA32F {N.xyz, 0}              32 B/pixel
//   GBUF_BUF16     RGBA32F {P.xyz, material as float}, RGBA16F {N.xyz, 0}              24 B/pixel
//   GBUF_BUFOCT    RGBA32F {P.xyz, material as float}, R32UI octahedral 2x16 snorm     20 B/pixel
//   GBUF_BUFDEPTH  RGBA32UI {depth bits, octahedral normal, material, 0}               16 B/pixel
//   GBUF_IMG       sampled images: position (xyz), normal (xyz), material (uint)
//
// Octahedral code 0x80008000 (both halves -32768, which no encoder produces) marks background, as does
// depth 1.0 (the far plane) in the depth layout.

layout(push_constant) uniform Push {
    uvec2 extent;      // band size in pixels
    uvec2 origin;      // band origin within the full image (images, depth reconstruction)
    uint row_stride;   // buffer elements per band row
    uint base_index;   // buffer element of the band's first pixel
    uint material_max; // material_count - 1: indices are clamped to the table
    uint light_base;   // culling: first point light of this dispatch in the cull list
    uint light_count;  // culling: point lights of this dispatch
    uint cull_epsilon; // culling: the bound E, as f32 bits
} pc;

#define OCT_BACKGROUND 0x80008000u

vec3 oct_decode(uint code) {
    vec2 e = unpackSnorm2x16(code);
    vec3 v = vec3(e, 1.0 - abs(e.x) - abs(e.y));
    float t = max(-v.z, 0.0);
    v.x += v.x >= 0.0 ? -t : t;
    v.y += v.y >= 0.0 ? -t : t;
    return v; // not unit length; the kernel normalises every normal
}

#if defined(GBUF_IMG)
layout(set = 0, binding = 5) uniform sampler2D gbuf_position;
layout(set = 0, binding = 6) uniform sampler2D gbuf_normal;
layout(set = 0, binding = 7) uniform usampler2D gbuf_material;
void load_texel(uvec2 local, out vec3 P, out vec3 N, out uint material, out bool coded_valid) {
    ivec2 xy = ivec2(pc.origin + local);
    P = texelFetch(gbuf_position, xy, 0).xyz;
    N = texelFetch(gbuf_normal, xy, 0).xyz;
    material = texelFetch(gbuf_material, xy, 0).x;
    coded_valid = true;
}
#else
// Buffer layouts are read through texel-buffer views: on lavapipe a texelFetch costs ~30% less than
// the equivalent storage-buffer load (docs/design.md).
int texel_index(uvec2 local) {
    return int(pc.base_index + local.y * pc.row_stride + local.x);
}
#if defined(GBUF_BUFDEPTH)
layout(set = 0, binding = 5) uniform usamplerBuffer gbuf_depth; // R32G32B32A32_UINT
void load_texel(uvec2 local, out vec3 P, out vec3 N, out uint material, out bool coded_valid) {
    uvec4 t = texelFetch(gbuf_depth, texel_index(local));
    float depth = uintBitsToFloat(t.x);
    vec2 pixel = vec2(pc.origin + local) + 0.5;
    vec2 ndc = pixel * frame.viewport.zw * 2.0 - 1.0;
    vec4 h = frame.inv_view_proj * vec4(ndc, depth, 1.0);
    P = h.xyz / h.w;
    N = oct_decode(t.y);
    material = t.z;
    coded_valid = depth < 1.0 && t.y != OCT_BACKGROUND;
}
#else
layout(set = 0, binding = 5) uniform samplerBuffer gbuf_pos_mat; // R32G32B32A32_SFLOAT
#if defined(GBUF_BUFOCT)
layout(set = 0, binding = 6) uniform usamplerBuffer gbuf_normal; // R32_UINT
#else
layout(set = 0, binding = 6) uniform samplerBuffer gbuf_normal; // R32G32B32A32_SFLOAT or R16G16B16A16_SFLOAT
#endif
void load_texel(uvec2 local, out vec3 P, out vec3 N, out uint material, out bool coded_valid) {
    int i = texel_index(local);
    vec4 pm = texelFetch(gbuf_pos_mat, i);
    P = pm.xyz;
    material = uint(max(pm.w, 0.0));
    coded_valid = true;
#if defined(GBUF_BUFOCT)
    uint code = texelFetch(gbuf_normal, i).x;
    N = oct_decode(code);
    coded_valid = code != OCT_BACKGROUND;
#else
    N = texelFetch(gbuf_normal, i).xyz;
#endif
}
#endif
#endif
