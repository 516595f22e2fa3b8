#version 330 core
// simgen's frame shader: three render targets from one fragment. Colour: Lambert diffuse from
// point lights, ambient light and per-vertex colour times the material's base colour (and its
// texture, when it has one); matte surfaces (a specular term cost a fifth of the frame for
// highlights of 4%), cheap on a software rasteriser (llvmpipe). Instance id and metric depth come
// from the vertex shader unchanged, so they never depend on materials or lights.

struct PointLight {
    vec3 color;
    float intensity;
    vec3 position;
};

struct Material {
    vec4 base_color_factor;
#ifdef HAS_BASE_COLOR_TEX
    sampler2D base_color_texture;
#endif
};

uniform Material material;
uniform PointLight point_lights[MAX_POINT_LIGHTS];
uniform int n_point_lights;
uniform vec3 ambient_light;

in vec3 frag_position;
in vec3 frag_normal;
in vec4 color_multiplier;
flat in uint frag_instance;
in float frag_depth;
#ifdef HAS_BASE_COLOR_TEX
in vec2 uv_0;
#endif

layout(location = 0) out vec4 frag_color;
layout(location = 1) out uint out_instance;
layout(location = 2) out float out_depth;

const float PI = 3.141592653589793;

void main()
{
    out_instance = frag_instance;
    out_depth = frag_depth;
    vec4 base_color = material.base_color_factor * color_multiplier;
#ifdef HAS_BASE_COLOR_TEX
    vec4 detail = texture(material.base_color_texture, uv_0);
    base_color *= detail;
    // simgen.textures: the colour's alpha byte is 1 - the instance's worn fraction w and the
    // texture's alpha a uniform wear field, so the fraction w of the surface (a < w) is drawn
    // scuffed towards grey.
    float wear = 1.0 - color_multiplier.a;
    float worn = wear > 0.0 ? clamp((wear - detail.a) * 16.0, 0.0, 1.0) : 0.0;
    base_color.rgb = mix(base_color.rgb, mix(base_color.rgb, vec3(0.5), 0.45) * 0.9, worn);
#endif
    vec3 n = normalize(frag_normal);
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
