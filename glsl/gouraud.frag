#version 460
// Gouraud shading, fragment stage: the interpolated vertex colour of the side that faces the viewer,
// coverage 1. Back faces of single-sided materials are culled.

layout(location = 0) in vec4 v_color;
layout(location = 1) in vec4 v_back_color;
layout(location = 2) flat in uint v_cull_back;
layout(location = 0) out vec4 out_color;

layout(push_constant) uniform Push {
    mat4 view_proj;
    vec4 eye; // w: the far plane's depth (gbuffer.frag)
} pc;

void main() {
    if (gl_FragCoord.z < pc.eye.w || (!gl_FrontFacing && v_cull_back != 0u)) {
        discard;
    }
    out_color = vec4(gl_FrontFacing ? v_color.rgb : v_back_color.rgb, 1.0);
}
