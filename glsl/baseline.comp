#version 460
// The plain kernel `vkphong bench --baseline` compares against: what one writes first. Lights come from a
// storage buffer, one loop runs over all of them, nothing is specialised, and it uses the driver's
// normalize and pow. Same G-buffer layout (GBUF_BUF) and output as the lighting kernel.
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

struct Light {
    vec4 position_type;   // xyz position (point) or direction towards the light (directional); w: 0 point, 1 dir
    vec4 diffuse;
    vec4 specular;
    vec4 attenuation;     // a, b, c
};
struct Material {
    vec4 ambient;
    vec4 kd;              // w: shininess
    vec4 ks;
};

layout(std140, set = 0, binding = 0) uniform Frame {
    vec4 eye;
    mat4 inv_view_proj;
    vec4 viewport;
} frame;
layout(std430, set = 0, binding = 1) readonly buffer Lights { Light lights[]; };
layout(std430, set = 0, binding = 4) readonly buffer Materials { Material materials[]; };
layout(std430, set = 0, binding = 5) readonly buffer GPos { vec4 gbuf_pos_mat[]; };
layout(std430, set = 0, binding = 6) readonly buffer GNrm { vec4 gbuf_normal[]; };
layout(std430, set = 0, binding = 8) writeonly buffer Out { vec4 out_pixels[]; };

void main() {
    uvec2 gid = gl_GlobalInvocationID.xy;
    if (gid.x >= pc.extent.x || gid.y >= pc.extent.y) {
        return;
    }
    uint i = pc.base_index + gid.y * pc.row_stride + gid.x;
    vec4 pm = gbuf_pos_mat[i];
    vec3 n = gbuf_normal[i].xyz;
    if (dot(n, n) == 0.0) {
        out_pixels[i] = vec4(0.0);
        return;
    }
    Material m = materials[min(uint(pm.w), pc.material_max)];
    vec3 P = pm.xyz;
    vec3 N = normalize(n);
    vec3 V = normalize(frame.eye.xyz - P);
    vec3 color = m.ambient.rgb;
    for (uint k = 0; k < pc.light_count; ++k) {
        Light l = lights[k];
        vec3 L;
        float att = 1.0;
        if (l.position_type.w == 0.0) {
            vec3 lv = l.position_type.xyz - P;
            float d = length(lv);
            L = lv / d;
            att = 1.0 / (l.attenuation.x * d * d + l.attenuation.y * d + l.attenuation.z);
        } else {
            L = l.position_type.xyz;
        }
        float ndl = dot(N, L);
        vec3 R = 2.0 * ndl * N - L;
        float spec = ndl > 0.0 ? pow(max(dot(R, V), 0.0), m.kd.w) : 0.0;
        color += att * (m.kd.rgb * max(ndl, 0.0) * l.diffuse.rgb + m.ks.rgb * spec * l.specular.rgb);
    }
    out_pixels[i] = vec4(color, 1.0);
}
