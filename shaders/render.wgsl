// Per-fragment evaluation of a merged fibre material (crates/btf-render): the GPU twin of
// crates/btf-render/src/shade.rs (the CPU reference), written in the same order with the same
// f32 operations; the state lookup (bracket_states) mirrors crates/btf-merge/src/state_table.rs
// StateTable::bracket line for line.
//
// Bindings: eigen-textures (with their mip chain when mip-mapping) and eigen-ABRDFs as RGBA
// texture arrays (4 components per texel, one array for every loaded state and channel,
// `layer_base` says where each starts), each layer's mean (for seamless tiling), the
// precomputed parabolic-disk lookup tables of views and lights, and the painted direction
// texture (du, dv, s). Component layers per channel are pipeline constants, so a scene that
// needs fewer components runs a shorter loop. Reads are taps (copies x levels x 4 texels,
// see shade.rs) done once per layer and state; the lights loop inside the layer loop.

override LAYERS_Y: u32 = 13u;
override LAYERS_U: u32 = 2u;
override LAYERS_V: u32 = 2u;
// true: the texture reads once per layer, the lights inside the layer loop (per-light state in
// private arrays); false: the lights outside, the reads repeated per light (no arrays). The
// same values either way; which is faster depends on the device (the benchmark measures both).
override READS_ONCE: bool = true;

const PI: f32 = 3.14159265358979;
const EPS: f32 = 1e-5;
const MIN_STROKE: f32 = 1e-6;
const PERPENDICULAR_TOLERANCE: f32 = 0.00872664626; // 0.5 deg
const MAX_LIGHTS: u32 = 16u;
const TILING_GRID: f32 = 3.4641016;
const MAX_ANISOTROPY: f32 = 4.0;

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
    // Filter (0 nearest, 1 linear, 2 mipmap, 3 anisotropic), tiling (0 plain, 1 seamless),
    // mip levels, unused.
    sampling: vec4<u32>,
    // Direction texture scale: it is read at uv * xy (it spans the mesh, the material
    // repeats); zw unused.
    dir_scale: vec4<f32>,
    background: vec4<f32>,
    // Recolour (crates/btf-merge/src/recolour.rs): the factor on the dyed part per channel,
    // and the mode (0 none, 1 everywhere, 2 only where brushed); its layer is layer_base[0].w.
    recolour: vec4<f32>,
}

@group(0) @binding(0) var<uniform> g: Globals;
@group(0) @binding(1) var eigen_textures: texture_2d_array<f32>;
@group(0) @binding(2) var eigen_abrdfs: texture_2d_array<f32>;
@group(0) @binding(3) var view_lut_indices: texture_2d<u32>;
@group(0) @binding(4) var view_lut_weights: texture_2d<f32>;
@group(0) @binding(5) var light_lut_indices: texture_2d<u32>;
@group(0) @binding(6) var light_lut_weights: texture_2d<f32>;
@group(0) @binding(7) var directions: texture_2d<f32>;
@group(0) @binding(8) var layer_means: texture_2d<f32>;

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
fn wrap_pi(a: f32) -> f32 {
    let t = a - 2.0 * PI * floor((a + PI) / (2.0 * PI));
    if t <= -PI {
        return t + 2.0 * PI;
    }
    return t;
}

fn brushed_angle(i: u32) -> f32 {
    return g.angles[i / 4u][i % 4u];
}

// The two states that bracket the stroke's angle (btf-merge state_table.rs
// StateTable::bracket): below.xy = (index among the brushed states, rotation), above.xy the
// same, weight = that of above; valid = false when the stroke has no direction.
struct Bracket {
    below: vec2<f32>,
    above: vec2<f32>,
    weight: f32,
    valid: bool,
}

fn bracket_states(du: f32, dv: f32) -> Bracket {
    var k: Bracket;
    k.below = vec2<f32>(0.0);
    k.above = vec2<f32>(0.0);
    k.weight = 0.0;
    k.valid = false;
    let n = g.counts.y;
    let length = sqrt(du * du + dv * dv);
    if !(length >= MIN_STROKE && is_finite(length)) || n == 0u {
        return k;
    }
    k.valid = true;
    let angle = atan2(dv, du);
    var beta = angle;
    let symmetry = u32(g.table.z);
    if symmetry != 2u && g.table.y > 0.5 {
        beta = angle - g.table.x;
    }
    var l_below = 3.4e38;
    var l_above = -3.4e38;
    var count = 0u;
    for (var i = 0u; i < n; i++) {
        let b = brushed_angle(i);
        var candidates = 1u;
        if symmetry == 1u && abs(abs(wrap_pi(b)) - 0.5 * PI) <= PERPENDICULAR_TOLERANCE {
            candidates = 2u;
        }
        for (var j = 0u; j < candidates; j++) {
            var c = b;
            if j == 1u {
                c = b + PI;
            }
            count += 1u;
            let d = wrap_pi(beta - c);
            var l = d;
            if d < 0.0 {
                l = d + 2.0 * PI;
            }
            if l < l_below {
                l_below = l;
                k.below = vec2<f32>(f32(i), d);
            }
            if l > l_above {
                l_above = l;
                k.above = vec2<f32>(f32(i), d);
            }
        }
    }
    let gap = l_below + 2.0 * PI - l_above;
    if count < 2u || !(gap > 0.0) {
        k.above = k.below;
    } else {
        k.weight = clamp(l_below / gap, 0.0, 1.0);
    }
    return k;
}

fn cell(d: vec3<f32>) -> vec2<i32> {
    let p = d.xy / (1.0 + d.z);
    let r = f32(g.dims.w);
    let col = clamp(floor((p.x + 1.0) * 0.5 * r), 0.0, r - 1.0);
    let row = clamp(floor((p.y + 1.0) * 0.5 * r), 0.0, r - 1.0);
    return vec2<i32>(i32(col), i32(row));
}

// PCG2D (Jarzynski and Olano 2020), as shade.rs hash2: two numbers in [0, 1), 24 bits each.
fn hash2(p: vec2<i32>) -> vec2<f32> {
    var v = bitcast<vec2<u32>>(p) * 1664525u + 1013904223u;
    v.x += v.y * 1664525u;
    v.y += v.x * 1664525u;
    v = v ^ (v >> vec2<u32>(16u));
    v.x += v.y * 1664525u;
    v.y += v.x * 1664525u;
    v = v ^ (v >> vec2<u32>(16u));
    return vec2<f32>(v >> vec2<u32>(8u)) * (1.0 / 16777216.0);
}

// One fragment's read of the eigen-textures (shade.rs Taps, not expanded: copies, levels).
struct Read {
    uv: array<vec2<f32>, 3>,
    w: vec3<f32>,
    copies: u32,
    level: vec2<u32>,
    lw: vec2<f32>,
    levels: u32,
    mean: f32,
    // Probes along the footprint's longer axis (anisotropic), and that axis in uv.
    probes: u32,
    axis: vec2<f32>,
}

// A vertex of the tiling grid in uv (shade.rs grid_vertex).
fn grid_vertex(v: vec2<i32>) -> vec2<f32> {
    let x = f32(v.x);
    let y = f32(v.y);
    return vec2<f32>(x, (y + 0.57735027 * x) * 0.8660254) * (1.0 / TILING_GRID);
}

// The lookup turned by -alpha, rot = (sin alpha, cos alpha) (shade.rs turn).
fn turn(c: vec2<f32>, rot: vec2<f32>) -> vec2<f32> {
    return vec2<f32>(rot.y * c.x + rot.x * c.y, -rot.x * c.x + rot.y * c.y);
}

// shade.rs Evaluator::taps_turned: with `turned`, each copy of the grid triangle holding uv
// turns about its own vertex; plain tiling then blends the three copies linearly.
fn make_read(uv: vec2<f32>, dx_in: vec2<f32>, dy_in: vec2<f32>, rot: vec2<f32>, turn_asked: bool) -> Read {
    // No turn at all reads exactly as unturned.
    let turned = turn_asked && rot.x != 0.0;
    var r: Read;
    r.uv[0] = uv;
    r.w = vec3<f32>(1.0, 0.0, 0.0);
    r.copies = 1u;
    r.mean = 0.0;
    var dx = dx_in;
    var dy = dy_in;
    if g.sampling.y == 1u || turned {
        // Heitz and Neyret's triangle grid (shade.rs tiling_grid).
        let s = uv * TILING_GRID;
        let skewed = vec2<f32>(s.x, -0.57735027 * s.x + 1.1547005 * s.y);
        let base = floor(skewed);
        let f = skewed - base;
        let b = vec2<i32>(base);
        let z = 1.0 - f.x - f.y;
        var w: vec3<f32>;
        var v = array<vec2<i32>, 3>();
        if z > 0.0 {
            w = vec3<f32>(z, f.y, f.x);
            v[0] = b;
            v[1] = b + vec2<i32>(0, 1);
            v[2] = b + vec2<i32>(1, 0);
        } else {
            w = vec3<f32>(-z, 1.0 - f.y, 1.0 - f.x);
            v[0] = b + vec2<i32>(1, 1);
            v[1] = b + vec2<i32>(1, 0);
            v[2] = b + vec2<i32>(0, 1);
        }
        for (var i = 0u; i < 3u; i++) {
            r.uv[i] = uv;
            if turned {
                let p = grid_vertex(v[i]);
                r.uv[i] = p + turn(uv - p, rot);
            }
        }
        if g.sampling.y == 1u {
            // Variance-preserving weights and random offsets.
            let norm = sqrt(w.x * w.x + w.y * w.y + w.z * w.z);
            w = w / norm;
            for (var i = 0u; i < 3u; i++) {
                r.uv[i] = r.uv[i] + hash2(v[i]);
            }
            r.mean = 1.0 - (w.x + w.y + w.z);
        }
        r.w = w;
        r.copies = 3u;
    }
    if turned {
        dx = turn(dx, rot);
        dy = turn(dy, rot);
    }
    r.level = vec2<u32>(0u, 0u);
    r.lw = vec2<f32>(1.0, 0.0);
    r.levels = 1u;
    r.probes = 1u;
    r.axis = vec2<f32>(0.0);
    if g.sampling.x >= 2u {
        // shade.rs Evaluator::footprint.
        let size = vec2<f32>(f32(g.dims.x), f32(g.dims.y));
        let a = dx * size;
        let c = dy * size;
        let la2 = dot(a, a);
        let lb2 = dot(c, c);
        var major2 = la2;
        var minor2 = lb2;
        r.axis = dx;
        if !(la2 >= lb2) {
            major2 = lb2;
            minor2 = la2;
            r.axis = dy;
        }
        var lambda = 0.5 * log2(major2);
        if g.sampling.x == 3u {
            let major = sqrt(major2);
            let minor = sqrt(minor2);
            var n = 1.0;
            if major > 0.0 {
                n = clamp(ceil(major / max(minor, major * 1e-6)), 1.0, MAX_ANISOTROPY);
            }
            lambda = log2(major / n);
            r.probes = u32(n);
        }
        // Non-finite (zero or NaN derivatives): level 0.
        if !is_finite(lambda) {
            lambda = 0.0;
        }
        lambda = max(lambda, 0.0);
        let top = f32(g.sampling.z - 1u);
        if lambda >= top {
            r.level = vec2<u32>(g.sampling.z - 1u, 0u);
        } else if lambda > 0.0 {
            let l0 = floor(lambda);
            let fr = lambda - l0;
            r.level = vec2<u32>(u32(l0), u32(l0) + 1u);
            r.lw = vec2<f32>(1.0 - fr, fr);
            r.levels = 2u;
        }
    }
    return r;
}

fn wrap_index(v: i32, n: i32) -> i32 {
    let m = v % n;
    return select(m, m + n, m < 0);
}

// The read of one texture layer: taps in shade.rs's order, then the mean.
fn fetch(layer: u32, r: Read) -> vec4<f32> {
    var t = vec4<f32>(0.0);
    for (var i = 0u; i < r.copies; i++) {
        if g.sampling.x == 0u {
            let f = r.uv[i] - floor(r.uv[i]);
            let x = min(u32(f.x * f32(g.dims.x)), g.dims.x - 1u);
            let y = min(u32(f.y * f32(g.dims.y)), g.dims.y - 1u);
            t += r.w[i] * textureLoad(eigen_textures, vec2<i32>(i32(x), i32(y)), i32(layer), 0);
            continue;
        }
        let wp = r.w[i] / f32(r.probes);
        for (var k = 0u; k < r.probes; k++) {
          let at = r.uv[i] + r.axis * ((f32(k) + 0.5) / f32(r.probes) - 0.5);
          let f = at - floor(at);
          for (var j = 0u; j < r.levels; j++) {
            let level = r.level[j];
            let sw = i32(max(g.dims.x >> level, 1u));
            let sh = i32(max(g.dims.y >> level, 1u));
            let p = vec2<f32>(f.x * f32(sw) - 0.5, f.y * f32(sh) - 0.5);
            let i0 = floor(p);
            let fr = p - i0;
            let x0 = wrap_index(i32(i0.x), sw);
            let y0 = wrap_index(i32(i0.y), sh);
            let x1 = wrap_index(i32(i0.x) + 1, sw);
            let y1 = wrap_index(i32(i0.y) + 1, sh);
            let wt = wp * r.lw[j];
            let l = i32(layer);
            let m = i32(level);
            t += (wt * ((1.0 - fr.x) * (1.0 - fr.y))) * textureLoad(eigen_textures, vec2<i32>(x0, y0), l, m);
            t += (wt * (fr.x * (1.0 - fr.y))) * textureLoad(eigen_textures, vec2<i32>(x1, y0), l, m);
            t += (wt * ((1.0 - fr.x) * fr.y)) * textureLoad(eigen_textures, vec2<i32>(x0, y1), l, m);
            t += (wt * (fr.x * fr.y)) * textureLoad(eigen_textures, vec2<i32>(x1, y1), l, m);
          }
        }
    }
    if r.mean != 0.0 {
        t += r.mean * textureLoad(layer_means, vec2<i32>(i32(layer), 0), 0);
    }
    return t;
}

fn to_local(t: vec3<f32>, b: vec3<f32>, n: vec3<f32>, w: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(dot(w, t), dot(w, b), dot(w, n));
}

// The fragment's recolour weight: 1, or the stroke's strength for a brushed-only recolour
// (shade.rs shade_impl `region`).
var<private> frag_region: f32;

// rgb recoloured (shade.rs recolour_rgb, op for op): `e` is the recolour layer at the
// fragment (dye chroma u, v; mask weight).
fn recolour_rgb(rgb: vec3<f32>, e: vec4<f32>) -> vec3<f32> {
    let m = clamp(e.z, 0.0, 1.0) * frag_region;
    if !(m > 0.0) {
        return rgb;
    }
    let y = 0.299 * rgb.x + 0.587 * rgb.y + 0.114 * rgb.z;
    let u = -0.14713 * rgb.x - 0.28886 * rgb.y + 0.436 * rgb.z;
    let v = 0.615 * rgb.x - 0.51499 * rgb.y - 0.10001 * rgb.z;
    let norm = e.x * e.x + e.y * e.y;
    var w = 0.0;
    if norm > 0.0 && y > 0.0 {
        let d = clamp((u * e.x + v * e.y) / norm, 0.0, y);
        w = clamp(y - d, 0.0, max(min(min(rgb.x, rgb.y), rgb.z), 0.0));
    }
    let kk = vec3<f32>(1.0) + m * (g.recolour.xyz - vec3<f32>(1.0));
    let unit = vec3<f32>(1.0 + 1.13983 * e.y, 1.0 - 0.39465 * e.x - 0.5806 * e.y, 1.0 + 2.03211 * e.x);
    let scaled = kk * unit;
    let k_lum = 0.299 * scaled.x + 0.587 * scaled.y + 0.114 * scaled.z;
    let dyed = y - w;
    return vec3<f32>(w) + dyed * scaled + k_lum * (rgb - vec3<f32>(w) - dyed * unit);
}

// The recolour layer read through `r`, when the scene recolours.
fn recolour_read(r: Read) -> vec4<f32> {
    if g.recolour.w > 0.5 {
        return fetch(g.layer_base[0].w, r);
    }
    return vec4<f32>(0.0);
}

// rho of one light from its three channel sums: colour model 11 to RGB, faded by the lookup
// weight sums, times cos(theta_light) unless the values hold it, recoloured when the scene
// asks (shade.rs, the end of Evaluator::radiance).
fn light_rgb(c: vec3<f32>, fade: f32, cos_light: f32, edit: vec4<f32>) -> vec3<f32> {
    var rgb = c;
    if g.counts.z == 11u {
        let e = exp(rgb.x);
        let y = e - EPS;
        let u = rgb.y * e;
        let v = rgb.z * e;
        rgb = vec3<f32>(y + 1.13983 * v, y - 0.39465 * u - 0.5806 * v, y + 2.03211 * u);
    }
    rgb = rgb * fade;
    if g.counts.w != 1u {
        rgb = rgb * cos_light;
    }
    if g.recolour.w > 0.5 {
        rgb = recolour_rgb(rgb, edit);
    }
    return rgb;
}

// Lights of the fragment in world space (direction towards the light, irradiance).
var<private> light_dir: array<vec3<f32>, 16>;
var<private> light_e: array<vec3<f32>, 16>;

// sum over lights of rho(wo, wi) E for loaded state `state` in frame (t, b, n) read through
// `r` (shade.rs Evaluator::radiance): the view lookup and the texture reads once, the lights
// inside the layer loop.
fn radiance(state: u32, r: Read, t: vec3<f32>, b: vec3<f32>, n: vec3<f32>,
            wo_world: vec3<f32>) -> vec3<f32> {
    var out = vec3<f32>(0.0);
    let wo = to_local(t, b, n, wo_world);
    if wo.z <= 0.0 {
        return out;
    }
    let vc = cell(wo);
    let vi = textureLoad(view_lut_indices, vc, 0);
    var vw = textureLoad(view_lut_weights, vc, 0);
    let vsum = vw.x + vw.y + vw.z;
    if !(vsum > 0.0) {
        return out;
    }
    vw = vw / vsum;
    let nl = min(g.counts.x, MAX_LIGHTS);
    if !READS_ONCE {
        return radiance_per_light(state, r, t, b, n, vi, vw, vsum);
    }
    var li: array<vec4<u32>, 16>;
    var lw: array<vec4<f32>, 16>;
    var lsum: array<f32, 16>;
    var wiz: array<f32, 16>;
    for (var k = 0u; k < nl; k++) {
        let wi = to_local(t, b, n, light_dir[k]);
        wiz[k] = wi.z;
        lsum[k] = 0.0;
        if wi.z > 0.0 {
            let lc = cell(wi);
            li[k] = textureLoad(light_lut_indices, lc, 0);
            let w = textureLoad(light_lut_weights, lc, 0);
            let s = w.x + w.y + w.z;
            if s > 0.0 {
                lsum[k] = s;
                lw[k] = w / s;
            }
        }
    }
    var c: array<vec3<f32>, 16>;
    for (var k = 0u; k < nl; k++) {
        c[k] = vec3<f32>(0.0);
    }
    let base = g.layer_base[state];
    for (var ch = 0u; ch < 3u; ch++) {
        var layers = LAYERS_Y;
        var first = base.x;
        if ch == 1u {
            layers = LAYERS_U;
            first = base.y;
        } else if ch == 2u {
            layers = LAYERS_V;
            first = base.z;
        }
        for (var layer = 0u; layer < layers; layer++) {
            let tex = fetch(first + layer, r);
            for (var k = 0u; k < nl; k++) {
                if lsum[k] <= 0.0 {
                    continue;
                }
                var blended = vec4<f32>(0.0);
                for (var a = 0u; a < 3u; a++) {
                    for (var bb = 0u; bb < 3u; bb++) {
                        let w = vw[a] * lw[k][bb];
                        let u = textureLoad(eigen_abrdfs, vec2<i32>(i32(li[k][bb]), i32(vi[a])),
                                            i32(first + layer), 0);
                        blended += w * u;
                    }
                }
                c[k][ch] += blended.x * tex.x + blended.y * tex.y + blended.z * tex.z
                    + blended.w * tex.w;
            }
        }
    }
    let edit = recolour_read(r);
    for (var k = 0u; k < nl; k++) {
        if lsum[k] <= 0.0 {
            continue;
        }
        out += light_rgb(c[k], vsum * lsum[k], wiz[k], edit) * light_e[k];
    }
    return out;
}

// radiance with the lights outside: each light's lookup, then every layer's read and blend
// (the reads repeated per light). Same sums in the same order as the hoisted loop.
fn radiance_per_light(state: u32, r: Read, t: vec3<f32>, b: vec3<f32>, n: vec3<f32>,
                      vi: vec4<u32>, vw: vec4<f32>, vsum: f32) -> vec3<f32> {
    var out = vec3<f32>(0.0);
    let base = g.layer_base[state];
    let edit = recolour_read(r);
    for (var k = 0u; k < min(g.counts.x, MAX_LIGHTS); k++) {
        let wi = to_local(t, b, n, light_dir[k]);
        if !(wi.z > 0.0) {
            continue;
        }
        let lc = cell(wi);
        let li = textureLoad(light_lut_indices, lc, 0);
        var lw = textureLoad(light_lut_weights, lc, 0);
        let lsum = lw.x + lw.y + lw.z;
        if !(lsum > 0.0) {
            continue;
        }
        lw = lw / lsum;
        var c = vec3<f32>(0.0);
        for (var ch = 0u; ch < 3u; ch++) {
            var layers = LAYERS_Y;
            var first = base.x;
            if ch == 1u {
                layers = LAYERS_U;
                first = base.y;
            } else if ch == 2u {
                layers = LAYERS_V;
                first = base.z;
            }
            var sum = 0.0;
            for (var layer = 0u; layer < layers; layer++) {
                let tex = fetch(first + layer, r);
                var blended = vec4<f32>(0.0);
                for (var a = 0u; a < 3u; a++) {
                    for (var bb = 0u; bb < 3u; bb++) {
                        let w = vw[a] * lw[bb];
                        let u = textureLoad(eigen_abrdfs, vec2<i32>(i32(li[bb]), i32(vi[a])),
                                            i32(first + layer), 0);
                        blended += w * u;
                    }
                }
                sum += blended.x * tex.x + blended.y * tex.y + blended.z * tex.z
                    + blended.w * tex.w;
            }
            c[ch] = sum;
        }
        out += light_rgb(c, vsum * lsum, wi.z, edit) * light_e[k];
    }
    return out;
}

// The direction texture at uv: nearest (du, dv, s), or bilinear with the direction weighted
// by the strength (brush.rs DirectionTexture::bilinear).
fn read_direction(uv_mesh: vec2<f32>) -> vec4<f32> {
    let uv = uv_mesh * g.dir_scale.xy;
    let f = uv - floor(uv);
    if g.sampling.x == 0u {
        let x = min(u32(f.x * f32(g.dir_dims.x)), g.dir_dims.x - 1u);
        let y = min(u32(f.y * f32(g.dir_dims.y)), g.dir_dims.y - 1u);
        return textureLoad(directions, vec2<i32>(i32(x), i32(y)), 0);
    }
    let w = i32(g.dir_dims.x);
    let h = i32(g.dir_dims.y);
    let p = vec2<f32>(f.x * f32(w) - 0.5, f.y * f32(h) - 0.5);
    let i0 = floor(p);
    let fr = p - i0;
    let x0 = wrap_index(i32(i0.x), w);
    let y0 = wrap_index(i32(i0.y), h);
    let x1 = wrap_index(i32(i0.x) + 1, w);
    let y1 = wrap_index(i32(i0.y) + 1, h);
    var out = vec4<f32>(0.0);
    let texels = array<vec2<i32>, 4>(vec2<i32>(x0, y0), vec2<i32>(x1, y0), vec2<i32>(x0, y1),
                                     vec2<i32>(x1, y1));
    let weights = array<f32, 4>((1.0 - fr.x) * (1.0 - fr.y), fr.x * (1.0 - fr.y),
                                (1.0 - fr.x) * fr.y, fr.x * fr.y);
    for (var k = 0; k < 4; k++) {
        let t = textureLoad(directions, texels[k], 0);
        var s = 0.0;
        if is_finite(t.z) {
            s = clamp(t.z, 0.0, 1.0);
        }
        let ks = weights[k] * s;
        out.x += ks * t.x;
        out.y += ks * t.y;
        out.z += ks;
    }
    return out;
}

@fragment
fn fs(f: VsOut) -> @location(0) vec4<f32> {
    // Derivatives first, in uniform control flow.
    let dx = dpdxFine(f.uv);
    let dy = dpdyFine(f.uv);
    let n = normalize(f.normal);
    let t = normalize(f.tangent - n * dot(n, f.tangent));
    let b = cross(n, t);
    let d = read_direction(f.uv);
    var s = 0.0;
    if is_finite(d.z) {
        s = clamp(d.z, 0.0, 1.0);
    }
    let wo = normalize(g.eye.xyz - f.position);
    let k = bracket_states(d.x, d.y);
    let brushed = s > 0.0 && k.valid;
    frag_region = 1.0;
    if g.recolour.w > 1.5 {
        frag_region = s;
    }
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
        light_dir[i] = wi;
        light_e[i] = e;
    }
    var out = vec3<f32>(0.0);
    if s < 1.0 || !brushed {
        var keep = 1.0;
        if brushed {
            keep = 1.0 - s;
        }
        out += keep * radiance(0u, make_read(f.uv, dx, dy, vec2<f32>(0.0, 1.0), false), t, b, n, wo);
    }
    if brushed {
        // The two bracketing states, each turned by its own rotation (shade.rs shade_impl).
        let sels = array<vec2<f32>, 2>(k.below, k.above);
        let weights = array<f32, 2>(1.0 - k.weight, k.weight);
        for (var j = 0u; j < 2u; j++) {
            if weights[j] <= 0.0 {
                continue;
            }
            let sel = sels[j];
            let sa = sin(sel.y);
            let ca = cos(sel.y);
            let tr = t * ca + b * sa;
            let br = cross(n, tr);
            let rot = vec2<f32>(sa, ca);
            out += (s * weights[j]) * radiance(1u + u32(sel.x), make_read(f.uv, dx, dy, rot, true), tr, br, n, wo);
        }
    }
    return vec4<f32>(out, 1.0);
}
