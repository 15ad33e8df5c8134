#version 460
// Gouraud shading, vertex stage: the lighting kernel has already shaded every vertex (a vertex
// "G-buffer"), once for the front side and once with the normal reversed for the back side; the
// rasteriser interpolates those colours across each triangle, as the lecture describes.

layout(location = 0) in vec3 in_position;
layout(location = 1) in vec4 in_color;      // RGB + coverage of the front side, from the lighting kernel
layout(location = 2) in uint in_material;   // bit 31: cull back faces (render.rs, CULL_BACK_BIT)
layout(location = 3) in vec4 in_back_color; // the back side's

layout(push_constant) uniform Push {
    mat4 view_proj;
    vec4 eye;
} pc;

layout(location = 0) out vec4 v_color;
layout(location = 1) out vec4 v_back_color;
layout(location = 2) flat out uint v_cull_back;

void main() {
    v_color = in_color;
    v_back_color = in_back_color;
    v_cull_back = in_material >> 31;
    gl_Position = pc.view_proj * vec4(in_position, 1.0);
}
