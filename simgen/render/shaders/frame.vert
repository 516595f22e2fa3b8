#version 330 core
// simgen's frame vertex shader. Vertices are in world coordinates (each room's meshes merged);
// it passes on what the fragment shader needs for colour, the instance id (flat: one per
// triangle) and the metric depth: the camera-frame z, linear in the position and so interpolated
// exactly across the triangle.

layout(location = 0) in vec3 position;
layout(location = 1) in vec3 normal;
layout(location = 2) in vec4 color_0;
layout(location = 3) in uint instance_id;
#ifdef HAS_BASE_COLOR_TEX
layout(location = 4) in vec2 texcoord_0;
out vec2 uv_0;
#endif

uniform mat4 PV;         // world to clip
uniform vec4 depth_row;  // world to camera z: the third row of the world-to-camera matrix

out vec3 frag_position;
flat out vec3 frag_normal;
flat out vec4 color_multiplier;
flat out uint frag_instance;
out float frag_depth;

void main()
{
    vec4 p = vec4(position, 1.0);
    gl_Position = PV * p;
    frag_position = position;
    frag_normal = normal;
    color_multiplier = color_0;
    frag_instance = instance_id;
    frag_depth = dot(depth_row, p);
#ifdef HAS_BASE_COLOR_TEX
    uv_0 = texcoord_0;
#endif
}
