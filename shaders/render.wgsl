// Per-fragment evaluation of a merged fibre material (crates/btf-render): the GPU twin of
// crates/btf-render/src/shade.rs (the CPU reference), written in the same order with the same
// f32 operations; the state lookup mirrors crates/btf-merge/src/lookup.rs line for line.
//
// Bindings: eigen-textures and eigen-ABRDFs as RGBA texture arrays (4 components per texel,
// one array for every loaded state and channel, `layer_base` says where each starts), the
// precomputed parabolic-disk lookup tables of views and lights, and the painted direction
// texture (du, dv, s). Component layers per channel are pipeline constants, so a scene that
// needs fewer components runs a shorter loop.

override LAYERS_Y: u32 = 13u;
override LAYERS_U: u32 = 2u;
override LAYERS_V: u32 = 2u;

const PI: f32 = 3.14159265358979;
const EPS: f32 = 1e-5;
const MIN_STROKE: f32 = 1e-6;
const PERPENDICULAR_TOLERANCE: f32 = 0.00872664626; // 0.5 deg
const MAX_LIGHTS: u32 = 16u;

struct Light {
    // xyz: towards the light (directional) or its position (point); w: 1 for a point light.
    vector: vec4<f32>,
    rgb: vec4<f32>,
}

struct Globals {
    view_proj: mat4x4<f32>,
    eye: vec4<f32>,
    lights: array<Light, 16>,
    // Brush angles of the loaded brushed states, radians, 4 per vector.
    angles: array<vec4<f32>, 2>,
    // Per loaded state (initial first): first layer of channels 0, 1, 2.
    layer_base: array<vec4<u32>, 9>,
    // Material texels across and down, lights of the grid, lookup cells per axis.
    dims: vec4<u32>,
    // Scene lights, loaded brushed states, colour model, cosine already in the values.
    counts: vec4<u32>,
    // Dominant direction (radians), has one (0/1), symmetry (0 none, 1 perpendicular
    // reversal, 2 isotropic), unused.
    table: vec4<f32>,
    // Direction texture texels across and down.
    dir_dims: vec4<u32>,
    background: vec4<f32>,
}

@group(0) @binding(0) var<uniform> g: Globals;
@group(0) @binding(1) var eigen_textures: texture_2d_array<f32>;
@group(0) @binding(2) var eigen_abrdfs: texture_2d_array<f32>;
@group(0) @binding(3) var view_lut_indices: texture_2d<u32>;
@group(0) @binding(4) var view_lut_weights: texture_2d<f32>;
@group(0) @binding(5) var light_lut_indices: texture_2d<u32>;
@group(0) @binding(6) var light_lut_weights: texture_2d<f32>;
@group(0) @binding(7) var directions: texture_2d<f32>;

struct VsIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) tangent: vec3<f32>,
    @location(3) uv: vec2<f32>,
}

struct VsOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) tangent: vec3<f32>,
    @location(3) uv: vec2<f32>,
}

@vertex
fn vs(v: VsIn) -> VsOut {
    var o: VsOut;
    o.clip = g.view_proj * vec4<f32>(v.position, 1.0);
    o.position = v.position;
    o.normal = v.normal;
    o.tangent = v.tangent;
    o.uv = v.uv;
    return o;
}

fn is_finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

// Wraps an angle into (-pi, pi].
fn wrap_angle(a: f32) -> f32 {
    let t = a - 2.0 * PI * floor((a + PI) / (2.0 * PI));
    if t <= -PI {
        return t + 2.0 * PI;
    }
    return t;
}

fn brushed_angle(i: u32) -> f32 {
    return g.angles[i / 4u][i % 4u];
}

// The state lookup (btf-merge lookup.rs, StateTable::select with the first state as the
// previous selection): x = index among the brushed states, y = rotation.
fn select_state(du: f32, dv: f32) -> vec2<f32> {
    let n = g.counts.y;
    let length = sqrt(du * du + dv * dv);
    if !(length >= MIN_STROKE && is_finite(length)) || n == 0u {
        return vec2<f32>(0.0, 0.0);
    }
    let angle = atan2(dv, du);
    var beta = angle;
    let symmetry = u32(g.table.z);
    if symmetry != 2u && g.table.y > 0.5 {
        beta = angle - g.table.x;
    }
    var best = vec2<f32>(0.0, 0.0);
    var best_distance = 3.4e38;
    for (var i = 0u; i < n; i++) {
        let b = brushed_angle(i);
        var candidates = 1u;
        if symmetry == 1u && abs(abs(wrap_angle(b)) - 0.5 * PI) <= PERPENDICULAR_TOLERANCE {
            candidates = 2u;
        }
        for (var k = 0u; k < candidates; k++) {
            var c = b;
            if k == 1u {
                c = b + PI;
            }
            let d = wrap_angle(beta - c);
            if abs(d) < best_distance {
                best_distance = abs(d);
                best = vec2<f32>(f32(i), d);
            }
        }
    }
    return best;
}

fn cell(d: vec3<f32>) -> vec2<i32> {
    let p = d.xy / (1.0 + d.z);
    let r = f32(g.dims.w);
    let col = clamp(floor((p.x + 1.0) * 0.5 * r), 0.0, r - 1.0);
    let row = clamp(floor((p.y + 1.0) * 0.5 * r), 0.0, r - 1.0);
    return vec2<i32>(i32(col), i32(row));
}

// One channel: 9 eigen-ABRDF rows blended per layer, then a dot product with the texel.
fn channel(base: u32, layers: u32, texel: vec2<i32>, vi: vec4<u32>, vw: vec4<f32>,
           li: vec4<u32>, lw: vec4<f32>) -> f32 {
    var sum = 0.0;
    for (var layer = 0u; layer < layers; layer++) {
        var blended = vec4<f32>(0.0);
        for (var a = 0u; a < 3u; a++) {
            for (var b = 0u; b < 3u; b++) {
                let w = vw[a] * lw[b];
                let u = textureLoad(eigen_abrdfs, vec2<i32>(i32(li[b]), i32(vi[a])),
                                    i32(base + layer), 0);
                blended += w * u;
            }
        }
        let t = textureLoad(eigen_textures, texel, i32(base + layer), 0);
        sum += blended.x * t.x + blended.y * t.y + blended.z * t.z + blended.w * t.w;
    }
    return sum;
}

fn rho(state: u32, texel: vec2<i32>, wo: vec3<f32>, wi: vec3<f32>) -> vec3<f32> {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return vec3<f32>(0.0);
    }
    let vc = cell(wo);
    let lc = cell(wi);
    let vi = textureLoad(view_lut_indices, vc, 0);
    var vw = textureLoad(view_lut_weights, vc, 0);
    let li = textureLoad(light_lut_indices, lc, 0);
    var lw = textureLoad(light_lut_weights, lc, 0);
    let vsum = vw.x + vw.y + vw.z;
    let lsum = lw.x + lw.y + lw.z;
    if !(vsum > 0.0 && lsum > 0.0) {
        return vec3<f32>(0.0);
    }
    vw = vw / vsum;
    lw = lw / lsum;
    let base = g.layer_base[state];
    let c0 = channel(base.x, LAYERS_Y, texel, vi, vw, li, lw);
    let c1 = channel(base.y, LAYERS_U, texel, vi, vw, li, lw);
    let c2 = channel(base.z, LAYERS_V, texel, vi, vw, li, lw);
    var rgb = vec3<f32>(c0, c1, c2);
    if g.counts.z == 11u {
        let e = exp(c0);
        let y = e - EPS;
        let u = c1 * e;
        let v = c2 * e;
        rgb = vec3<f32>(y + 1.13983 * v, y - 0.39465 * u - 0.5806 * v, y + 2.03211 * u);
    }
    rgb = rgb * (vsum * lsum);
    if g.counts.w == 1u {
        return rgb;
    }
    return rgb * wi.z;
}

fn texel_of(uv: vec2<f32>) -> vec2<i32> {
    let f = uv - floor(uv);
    let x = min(u32(f.x * f32(g.dims.x)), g.dims.x - 1u);
    let y = min(u32(f.y * f32(g.dims.y)), g.dims.y - 1u);
    return vec2<i32>(i32(x), i32(y));
}

fn direction_texel(uv: vec2<f32>) -> vec2<i32> {
    let f = uv - floor(uv);
    let x = min(u32(f.x * f32(g.dir_dims.x)), g.dir_dims.x - 1u);
    let y = min(u32(f.y * f32(g.dir_dims.y)), g.dir_dims.y - 1u);
    return vec2<i32>(i32(x), i32(y));
}

fn to_local(t: vec3<f32>, b: vec3<f32>, n: vec3<f32>, w: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot(w, t), dot(w, b), dot(w, n));
}

@fragment
fn fs(f: VsOut) -> @location(0) vec4<f32> {
    let n = normalize(f.normal);
    let t = normalize(f.tangent - n * dot(n, f.tangent));
    let b = cross(n, t);
    let d = textureLoad(directions, direction_texel(f.uv), 0);
    var s = 0.0;
    if is_finite(d.z) {
        s = clamp(d.z, 0.0, 1.0);
    }
    let wo = normalize(g.eye.xyz - f.position);
    let brushed = s > 0.0 && g.counts.y > 0u;
    var sel = vec2<f32>(0.0, 0.0);
    if brushed {
        sel = select_state(d.x, d.y);
    }
    let sa = sin(sel.y);
    let ca = cos(sel.y);
    let tr = t * ca + b * sa;
    let br = cross(n, tr);
    let c = f.uv - vec2<f32>(0.5);
    let uvr = vec2<f32>(ca * c.x + sa * c.y, -sa * c.x + ca * c.y) + vec2<f32>(0.5);
    var out = vec3<f32>(0.0);
    for (var i = 0u; i < min(g.counts.x, MAX_LIGHTS); i++) {
        let l = g.lights[i];
        var wi = normalize(l.vector.xyz);
        var e = l.rgb.xyz;
        if l.vector.w > 0.5 {
            let dv = l.vector.xyz - f.position;
            let d2 = max(dot(dv, dv), 1e-12);
            wi = dv / sqrt(d2);
            e = l.rgb.xyz / d2;
        }
        var r = vec3<f32>(0.0);
        if s < 1.0 || !brushed {
            var keep = 1.0;
            if brushed {
                keep = 1.0 - s;
            }
            r += keep * rho(0u, texel_of(f.uv), to_local(t, b, n, wo), to_local(t, b, n, wi));
        }
        if brushed {
            r += s * rho(1u + u32(sel.x), texel_of(uvr), to_local(tr, br, n, wo),
                         to_local(tr, br, n, wi));
        }
        out += r * e;
    }
    return vec4<f32>(out, 1.0);
}
