#version 460
// G-buffer pass, fragment stage: writes world position, normal and material index for the lighting
// kernel. Phong shading keeps the interpolated vertex normal (normalised by the lighting kernel); flat
// shading replaces it by the triangle's face normal, from the screen-space derivatives of the position.
// Back faces (visible in open meshes) of double-sided materials are lit from their own side: their
// normal is reversed. Those of single-sided materials (glTF's doubleSided: false) are culled: bit 31 of
// the vertex material says which (render.rs, CULL_BACK_BIT).

layout(constant_id = 0) const bool FLAT = false;

layout(location = 0) in vec3 v_position;
layout(location = 1) in vec3 v_normal;
layout(location = 2) flat in uint v_material;

layout(push_constant) uniform Push {
    mat4 view_proj;
    vec4 eye;
} pc;

layout(location = 0) out vec4 out_position;
layout(location = 1) out vec4 out_normal;
layout(location = 2) out uint out_material;

#define CULL_BACK_BIT 0x80000000u

// v scaled so that its largest component is +-1 (0 stays 0): the cross product of two such vectors
// neither underflows (a scene 1e-30 across has derivatives near 1e-32) nor overflows.
vec3 unit_max(vec3 v) {
    float m = max(max(abs(v.x), abs(v.y)), abs(v.z));
    return m > 0.0 ? v / m : vec3(0.0);
}

void main() {
    // The derivatives first, while every invocation of the quad is still running (they are undefined
    // after a discard that differs between its pixels).
    vec3 dx = dFdx(v_position);
    vec3 dy = dFdy(v_position);
    // eye.w: the depth of a perspective camera's far plane (znear / zfar; its projection has none), 0
    // for none. Reversed depth: farther is smaller.
    if (gl_FragCoord.z < pc.eye.w || (!gl_FrontFacing && (v_material & CULL_BACK_BIT) != 0u)) {
        discard;
    }
    vec3 n = v_normal;
    if (FLAT) {
        n = cross(unit_max(dx), unit_max(dy));
        // The derivative cross product points at or away from the eye depending on screen orientation;
        // a visible face's normal points to the eye's side.
        n = dot(n, pc.eye.xyz - v_position) < 0.0 ? -n : n;
    } else if (!gl_FrontFacing) {
        n = -n;
    }
    out_position = vec4(v_position, 1.0);
    out_normal = vec4(n, 0.0);
    out_material = v_material & ~CULL_BACK_BIT;
}
