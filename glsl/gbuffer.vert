#version 460
// G-buffer pass, vertex stage: world-space vertices (the loader applies node transforms) projected by
// the camera's view-projection. Used by `vkphong render` (src/render.rs).

layout(location = 0) in vec3 in_position;
layout(location = 1) in vec3 in_normal;
layout(location = 2) in uint in_material;

layout(push_constant) uniform Push {
    mat4 view_proj; // world -> clip, Vulkan conventions (y down, depth 0..1)
    vec4 eye;
} pc;

layout(location = 0) out vec3 v_position;
layout(location = 1) out vec3 v_normal;
layout(location = 2) flat out uint v_material;

void main() {
    v_position = in_position;
    v_normal = in_normal;
    v_material = in_material;
    gl_Position = pc.view_proj * vec4(in_position, 1.0);
}
