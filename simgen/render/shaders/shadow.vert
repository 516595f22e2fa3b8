#version 330 core
// simgen --shadows: a ceiling light's depth map. Positions only, in world coordinates.

layout(location = 0) in vec3 position;

uniform mat4 PV;  // world to the light's clip space

void main()
{
    gl_Position = PV * vec4(position, 1.0);
}
