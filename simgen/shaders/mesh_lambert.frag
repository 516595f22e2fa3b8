#version 330 core
// simgen's frame shader: three render targets from one fragment. Colour: Lambert diffuse from
// point lights, ambient light and per-vertex colour times the material's base colour (and its
// texture, when it has one); matte surfaces (a specular term cost a fifth of the frame for
// highlights of 4%), cheap on a software rasteriser (llvmpipe). Instance id and metric depth come
// from the vertex shader unchanged, so they never depend on materials or lights.

struct Material {
    vec4 base_color_factor;
#ifdef HAS_BASE_COLOR_TEX
    sampler2D base_color_texture;
#endif
};

uniform Material material;
// xyz: position, w: intensity (unused slots: 0, far away). A constant loop bound lets the
// compiler unroll the loop, so every light is a direct uniform read (a dynamic index makes
// llvmpipe gather per pixel: a third of the frame).
uniform vec4 point_lights[MAX_POINT_LIGHTS];
uniform vec3 ambient_light;
uniform vec3 light_color;  // every light's colour

in vec3 frag_position;
flat in vec3 frag_normal;  // flat shading: the triangle's normal, unit length
flat in vec4 color_multiplier;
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
    // Lambert: sum over lights of intensity * max(n . d, 0) / |d|^3 (d: to the light; the
    // cosine is n . d / |d|, the falloff 1 / |d|^2), the lights sharing one colour.
    float irradiance = 0.0;
    for (int i = 0; i < MAX_POINT_LIGHTS; i++) {
        vec3 d = point_lights[i].xyz - frag_position;
        float inv = inversesqrt(dot(d, d));
        irradiance += point_lights[i].w * max(dot(frag_normal, d), 0.0) * (inv * inv * inv);
    }
    vec3 color = base_color.rgb * (ambient_light + light_color * (irradiance / PI));
    // Display gamma 2.0 (sqrt) rather than 2.2 (pow): indistinguishable here, cheaper per pixel.
    frag_color = clamp(vec4(sqrt(color), base_color.a), 0.0, 1.0);
}
