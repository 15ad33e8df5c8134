#version 460
// Gouraud shading, vertex stage: the lighting kernel has already shaded every vertex (a vertex
// "G-buffer"); the rasteriser interpolates those colours across each triangle, as the lecture
// describes.

layout(location = 0) in vec3 in_position;
layout(location = 1) in vec4 in_color; // RGB + coverage, from the lighting kernel

layout(push_constant) uniform Push {
    mat4 view_proj;
    vec4 eye;
} pc;

layout(location = 0) out vec4 v_color;

void main() {
    v_color = in_color;
    gl_Position = pc.view_proj * vec4(in_position, 1.0);
}
