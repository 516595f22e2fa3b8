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

#ifdef HAS_BASE_COLOR_TEX
// simgen.textures' atlas: the kinds' tiles in ATLAS_COLUMNS x ATLAS_ROWS cells, each tile inside
// a gutter of ATLAS_GUTTER tiles; u = local u + kind * KIND_STRIDE (the constants of
// simgen/textures.py). The tile repeats by fract(), its mip level comes from the continuous local
// coordinates (no seams) and stops where filtering would leave the gutter.
const float ATLAS_COLUMNS = 4.0;
const float ATLAS_ROWS = 2.0;
const float ATLAS_GUTTER = 0.125;
const float KIND_STRIDE = 256.0;

vec4 atlas_texel(vec2 uv)
{
    float kind = floor(uv.x / KIND_STRIDE);
    vec2 local = vec2(uv.x - kind * KIND_STRIDE, uv.y);
    // pyrender uploads the image's first row last: the atlas's row r is cell row ROWS - 1 - r
    vec2 cell = vec2(mod(kind, ATLAS_COLUMNS), ATLAS_ROWS - 1.0 - floor(kind / ATLAS_COLUMNS));
    vec2 pitch = 1.0 / vec2(ATLAS_COLUMNS, ATLAS_ROWS);
    vec2 tile = pitch / (1.0 + 2.0 * ATLAS_GUTTER);
    float texels = float(textureSize(material.base_color_texture, 0).x) * tile.x;
    vec2 dx = dFdx(local) * texels;
    vec2 dy = dFdy(local) * texels;
    float lod = clamp(0.5 * log2(max(max(dot(dx, dx), dot(dy, dy)), 1e-8)), 0.0,
                      log2(ATLAS_GUTTER * texels));
    return textureLod(material.base_color_texture,
                      cell * pitch + tile * (ATLAS_GUTTER + fract(local)), lod);
}
#endif

#ifdef SHADOWS
// --shadows: the ceiling lights' depth maps (layers of shadow_maps, read with depth comparison)
// and, per shaded light, its layer and world-to-clip matrix.
layout(binding = 1) uniform sampler2DArrayShadow shadow_maps;
uniform mat4 light_pv[MAX_POINT_LIGHTS];
uniform int light_layer[MAX_POINT_LIGHTS];

// The fraction of light i that the fragment does not get (0: lit): one bilinear depth-compared
// fetch of the light's map at the fragment pushed off its face along the normal (more so at
// grazing light, so that lit faces do not shadow themselves); outside the map's frustum nothing
// is shadowed.
float shadow_of(int i, float cosine)
{
    vec3 lifted = frag_position + frag_normal * (0.006 + 0.03 * (1.0 - cosine));
    vec4 p = light_pv[i] * vec4(lifted, 1.0);
    if (p.w <= 0.0) {
        return 0.0;
    }
    vec3 c = p.xyz / p.w * 0.5 + 0.5;
    if (any(lessThan(c, vec3(0.0))) || any(greaterThan(c, vec3(1.0)))) {
        return 0.0;
    }
    return 1.0 - texture(shadow_maps, vec4(c.xy, float(light_layer[i]), c.z));
}
#endif

void main()
{
    out_instance = frag_instance;
    out_depth = frag_depth;
    vec4 base_color = material.base_color_factor * color_multiplier;
#ifdef HAS_BASE_COLOR_TEX
    vec4 detail = atlas_texel(uv_0);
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
#ifdef SHADOWS
    // Take back the share of each light that its shadow map hides.
    float hidden = 0.0;
    for (int i = 0; i < MAX_POINT_LIGHTS; i++) {
        vec3 d = point_lights[i].xyz - frag_position;
        float inv = inversesqrt(dot(d, d));
        float cosine = max(dot(frag_normal, d), 0.0) * inv;
        if (cosine > 0.0 && point_lights[i].w > 0.0) {
            hidden += point_lights[i].w * cosine * inv * inv * shadow_of(i, cosine);
        }
    }
    color = max(color - base_color.rgb * light_color * (hidden / PI), 0.0);
#endif
    // Display gamma 2.0 (sqrt) rather than 2.2 (pow): indistinguishable here, cheaper per pixel.
    frag_color = clamp(vec4(sqrt(color), base_color.a), 0.0, 1.0);
}
