#version 460
// Gouraud shading, fragment stage: the interpolated vertex colour, coverage 1.

layout(location = 0) in vec4 v_color;
layout(location = 0) out vec4 out_color;

void main() {
    out_color = vec4(v_color.rgb, 1.0);
}
