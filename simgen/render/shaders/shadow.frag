#version 330 core
// simgen --shadows: depth only (the depth buffer is the light's map).

void main()
{
}
