#version 330 core
// simgen's colour shader: Lambert diffuse from point lights, ambient light and per-vertex
// colour (matte surfaces; a specular term cost a fifth of the frame for highlights of 4%). It replaces pyrender's full PBR shader (mesh.frag),
// whose per-light BRDF dominates frame time on a software rasteriser (llvmpipe); it reads the
// same inputs and uniforms that pyrender's mesh.vert and renderer provide.

struct PointLight {
    vec3 color;
    float intensity;
    float range;
    vec3 position;
};

struct Material {
    vec3 emissive_factor;
    vec4 base_color_factor;
    float metallic_factor;
    float roughness_factor;
};

uniform Material material;
uniform PointLight point_lights[MAX_POINT_LIGHTS];
uniform int n_point_lights;
uniform vec3 ambient_light;

in vec3 frag_position;
#ifdef NORMAL_LOC
in vec3 frag_normal;
#endif
#ifdef COLOR_0_LOC
in vec4 color_multiplier;
#endif

out vec4 frag_color;

const float PI = 3.141592653589793;

void main()
{
    vec4 base_color = material.base_color_factor;
#ifdef COLOR_0_LOC
    base_color *= color_multiplier;
#endif
#ifdef NORMAL_LOC
    vec3 n = normalize(frag_normal);
#else
    vec3 n = normalize(cross(dFdx(frag_position), dFdy(frag_position)));
#endif
    vec3 color = base_color.rgb * ambient_light;
    for (int i = 0; i < n_point_lights; i++) {
        vec3 to_light = point_lights[i].position - frag_position;
        float dist2 = dot(to_light, to_light);
        vec3 l = to_light * inversesqrt(dist2);
        float nl = max(dot(n, l), 0.0);
        vec3 radiance = point_lights[i].color * (point_lights[i].intensity / dist2);
        color += base_color.rgb * (1.0 / PI) * nl * radiance;
    }
    // Display gamma 2.0 (sqrt) rather than 2.2 (pow): indistinguishable here, cheaper per pixel.
    frag_color = clamp(vec4(sqrt(color), base_color.a), 0.0, 1.0);
}
