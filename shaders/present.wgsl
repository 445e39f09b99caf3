// Shows the renderer's linear RGBA16F frame in a window: a full-screen triangle, the frame
// scaled to the window (nearest texel), times the exposure, sRGB-encoded unless the surface
// format encodes by itself.

struct Present {
    // frame width, height, window width, window height
    sizes: vec4<f32>,
    // exposure, 1 when the shader must apply the sRGB curve
    params: vec4<f32>,
}

@group(0) @binding(0) var<uniform> p: Present;
@group(0) @binding(1) var frame: texture_2d<f32>;

@vertex
fn vs(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    let x = f32(i32(i & 1u) * 4 - 1);
    let y = f32(i32(i >> 1u) * 4 - 1);
    return vec4<f32>(x, y, 0.0, 1.0);
}

fn srgb(v: f32) -> f32 {
    if v <= 0.0031308 {
        return 12.92 * v;
    }
    return 1.055 * pow(v, 1.0 / 2.4) - 0.055;
}

@fragment
fn fs(@builtin(position) pos: vec4<f32>) -> @location(0) vec4<f32> {
    let xy = pos.xy / p.sizes.zw * p.sizes.xy;
    let texel = vec2<i32>(clamp(xy, vec2<f32>(0.0), p.sizes.xy - vec2<f32>(1.0)));
    var c = clamp(textureLoad(frame, texel, 0).rgb * p.params.x, vec3<f32>(0.0), vec3<f32>(1.0));
    if p.params.y > 0.5 {
        c = vec3<f32>(srgb(c.r), srgb(c.g), srgb(c.b));
    }
    return vec4<f32>(c, 1.0);
}
