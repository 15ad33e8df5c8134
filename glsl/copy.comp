#version 460
// Roofline reference for `vkphong bench --roofline`: reads the G-buffer exactly as the lighting kernel's
// GBUF_BUF layout does (texel-buffer views) and writes one output texel, with no lighting. Its time is
// the memory floor.
layout(local_size_x = 8, local_size_y = 8, local_size_z = 1) in;

layout(push_constant) uniform Push {
    uvec2 extent;
    uvec2 origin;
    uint row_stride;
    uint base_index;
    uint material_max;
    uint light_base;
    uint light_count;
    uint pad0;
} pc;

layout(set = 0, binding = 5) uniform samplerBuffer gbuf_pos_mat;
layout(set = 0, binding = 6) uniform samplerBuffer gbuf_normal;
layout(std430, set = 0, binding = 8) writeonly buffer Out { vec4 out_pixels[]; };

void main() {
    uvec2 gid = gl_GlobalInvocationID.xy;
    uvec2 local = min(gid, pc.extent - 1u);
    uint i = pc.base_index + local.y * pc.row_stride + local.x;
    vec4 p = texelFetch(gbuf_pos_mat, int(i));
    vec4 n = texelFetch(gbuf_normal, int(i));
    if (gid.x < pc.extent.x && gid.y < pc.extent.y) {
        out_pixels[i] = vec4(p.xyz + n.xyz, p.w);
    }
}
