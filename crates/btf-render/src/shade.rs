//! The material evaluation, per fragment, in plain Rust: the CPU reference of
//! `shaders/render.wgsl`, written in the same order with the same f32 operations so that the
//! two can be compared pixel by pixel.
//!
//! For a fragment with texture coordinate uv, frame (T, B, N) and directions towards the
//! camera and each light:
//! 1. the direction texture at uv gives (du, dv, s); s is clamped to [0, 1] (non-finite: 0);
//! 2. s = 0 evaluates the initial state only, s = 1 the brushed states only, else both,
//!    blended `(1 - s) initial + s brushed`;
//! 3. the brushed look is the blend of the two states whose angles bracket the stroke's
//!    direction (`StateTable::bracket`: weights linear in the angle, so the look is
//!    continuous as the direction turns), each with its own rotation alpha; a state is
//!    evaluated in a frame turned by alpha about the normal (T' = cos a T + sin a B) with
//!    its texture lookup turned by -alpha ([`Evaluator::taps_turned`]: about the vertices of
//!    the tiling grid near the fragment, not about one point, so a small turn moves the
//!    lookup a small distance anywhere on a tiled mesh), so that its measured look appears
//!    turned by alpha (the paper's rule; alpha is measured from the state's brush angle to
//!    the stroke, counter-clockwise in uv);
//! 4. each direction in the local frame maps to the parabolic disk, the lookup table gives 3
//!    grid directions and weights for the view and 3 for the light; the 9 eigen-ABRDF rows
//!    are blended with the weights normalised to sum 1, then one dot product per channel
//!    with the eigen-texture at the texel; colour model 11 gives linear RGB rho; it is
//!    faded by the weight sums (which fall to 0 at the horizon, where the grid ends);
//! 5. radiance = sum over lights of rho E (rho includes cos theta_light when the material's
//!    cosine flag says so, else it is multiplied in), E the light's irradiance.
//!
//! Directions below the surface contribute nothing.
//!
//! Texture reads ([`Sampling`]). Every value is `sum_k U_k(view, light) T_k(texel)`, linear in
//! the eigen-texture values, so filtering the eigen-textures filters the stored quantity
//! exactly (for colour model 11 that is ln Y and the chroma ratios: a footprint's luminance is
//! then a geometric mean, not an arithmetic one). A fragment's read is a list of taps (level,
//! texel, weight) plus a weight on the layer's mean ([`Taps`]), applied to every layer alike:
//! - `nearest`: the texel under uv (the first release's read);
//! - `linear`: bilinear between the 4 nearest texel centres, wrapping;
//! - `mipmap`: trilinear over a box-filtered mip chain built at load ([`mip_chain`]), the level
//!   from the uv derivatives across the pixel quad (`dpdxFine`, `dpdyFine`), isotropic (the
//!   longer axis decides: no aliasing, some blur at grazing angles);
//! - `anisotropic`: n = the footprint axes' ratio rounded up, at most 4, trilinear probes
//!   spread along the longer axis, each at the level of the longer axis over n (less blur at
//!   grazing angles, up to 4 times the taps; computed in the shader, so every GPU has it);
//! - `seamless` tiling (Heitz and Neyret 2018, without the histogram transform): three copies
//!   of the patch at random offsets on a triangle grid, blended by barycentric weights `w_i`
//!   with the variance-preserving rule `mean + sum w_i (T_i - mean) / |w|`, so each layer keeps
//!   its mean and its variance and the period disappears. The offsets come from an integer
//!   hash (PCG2D), bit-identical on the CPU and the GPU.
//!
//! The direction texture is read at the nearest texel with `nearest`, bilinearly otherwise.
//! The view lookup and the eigen-texture reads do not depend on the light: per state they
//! are done once and the lights are looped inside the layer loop (the shader does the same).

use btf_merge::StateTable;
use btf_merge::format::{Dtype, LoadedChannel, Material};
use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// The eps of colour model 11.
const EPS: f32 = btf_core::colour::MODEL11_EPS as f32;

/// The most lights a scene may have: the shader's uniform holds this many.
pub const MAX_LIGHTS: usize = 16;

/// Cells of the seamless-tiling triangle grid per patch (Heitz and Neyret's 2 sqrt 3: each
/// blended copy covers about a third of the patch, so its structure survives).
pub const TILING_GRID: f32 = 3.464_101_6;

/// Most probes of the anisotropic filter along the footprint's longer axis.
pub const MAX_ANISOTROPY: u32 = 4;

/// Most taps of one read: 3 copies x 4 probes x 2 levels x 4 texels.
pub const MAX_TAPS: usize = 3 * MAX_ANISOTROPY as usize * 8;

/// How eigen-textures are filtered.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Filter {
    /// The texel under uv.
    #[default]
    Nearest,
    /// Bilinear, wrapping.
    Linear,
    /// Trilinear over the mip chain.
    Mipmap,
    /// Up to 4 trilinear probes along the footprint's longer axis, each at the level of the
    /// footprint's length over the probes (sharper than `mipmap` at grazing angles).
    Anisotropic,
}

/// How the patch repeats across a mesh.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Tiling {
    /// Plain repetition (the period shows).
    #[default]
    Plain,
    /// Three randomly offset copies, variance-preserving blend (the period is hidden).
    Seamless,
}

impl Filter {
    /// Every filter.
    pub const ALL: [Self; 4] = [Self::Nearest, Self::Linear, Self::Mipmap, Self::Anisotropic];

    /// Whether the filter reads the mip chain (which is then built at load).
    pub fn uses_mips(self) -> bool {
        matches!(self, Self::Mipmap | Self::Anisotropic)
    }

    /// The filter's code in the shader's `Globals.sampling.x` (and the web page's).
    pub fn code(self) -> u32 {
        match self {
            Self::Nearest => 0,
            Self::Linear => 1,
            Self::Mipmap => 2,
            Self::Anisotropic => 3,
        }
    }
}

impl Tiling {
    /// The tiling's code in the shader's `Globals.sampling.y` (and the web page's).
    pub fn code(self) -> u32 {
        match self {
            Self::Plain => 0,
            Self::Seamless => 1,
        }
    }
}

/// Texture reads of a render.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Sampling {
    /// Eigen-texture filter.
    pub filter: Filter,
    /// Tiling.
    pub tiling: Tiling,
}

/// A fragment's filter taps as the reflectances of [`Evaluator::shade_with`] and
/// [`Evaluator::shade_field`] read them: level-0 texels with their non-zero weights (not
/// normalised). A reflectance returns [`TexelTaps::weighted`] of its value per texel, given
/// the whole list so that it can share the work that depends on the directions alone.
pub struct TexelTaps {
    n: usize,
    tap: [(usize, f32); MAX_TAPS],
}

/// A reflectance in place of the material's, per loaded state ([`Evaluator::shade_with`]):
/// `rho(state, texels, wo, wi)`.
pub type StateReflectance<'a> = dyn Fn(usize, &TexelTaps, Vec3, Vec3) -> Vec3 + Sync + 'a;

/// A reflectance that takes the painted direction ([`Evaluator::shade_field`]):
/// `rho(direction, texels, wo, wi)`.
pub type FieldReflectance<'a> = dyn Fn([f32; 4], &TexelTaps, Vec3, Vec3) -> Vec3 + Sync + 'a;

/// The reflectance a fragment is shaded with, the one interface of [`Evaluator::shade_as`]
/// and `cpu::render`: the material's, another per loaded state through the renderer's own
/// rule of choosing, turning and blending states, or one of the painted direction itself,
/// the rule left out.
#[derive(Clone, Copy)]
pub enum Reflectance<'a> {
    /// The material's own ([`Evaluator::shade`]).
    Material,
    /// `rho(state, texels, wo, wi)` per loaded state ([`Evaluator::shade_with`]).
    PerState(&'a StateReflectance<'a>),
    /// `rho(direction, texels, wo, wi)` in the fragment's own frame
    /// ([`Evaluator::shade_field`]).
    Field(&'a FieldReflectance<'a>),
}

impl TexelTaps {
    /// The (texel, weight) pairs.
    pub fn texels(&self) -> &[(usize, f32)] {
        &self.tap[..self.n]
    }

    /// `sum w rho(texel)` over the taps, in tap order.
    pub fn weighted(&self, mut rho: impl FnMut(usize) -> Vec3) -> Vec3 {
        let mut r = Vec3::ZERO;
        for &(texel, w) in self.texels() {
            r += w * rho(texel);
        }
        r
    }
}

/// One fragment's read of the eigen-textures: `sum taps + mean * layer mean`.
#[derive(Clone, Copy, Debug)]
pub struct Taps {
    /// Taps in use.
    pub n: usize,
    /// (mip level, texel index in that level, weight).
    pub tap: [(u32, u32, f32); MAX_TAPS],
    /// Weight of the layer's mean (seamless tiling; 0 otherwise).
    pub mean: f32,
}

impl Taps {
    /// One texel of level 0, weight 1.
    pub fn texel(texel: usize) -> Self {
        let mut tap = [(0, 0, 0.0); MAX_TAPS];
        tap[0] = (0, texel as u32, 1.0);
        Self {
            n: 1,
            tap,
            mean: 0.0,
        }
    }

    fn push(&mut self, level: u32, texel: u32, w: f32) {
        self.tap[self.n] = (level, texel, w);
        self.n += 1;
    }
}

/// The PCG2D hash (Jarzynski and Olano 2020) of a grid vertex, as two numbers in [0, 1)
/// with 24 bits each; integer arithmetic, so the shader gets the same bits.
pub fn hash2(x: i32, y: i32) -> Vec2 {
    let mut v = [
        (x as u32)
            .wrapping_mul(1_664_525)
            .wrapping_add(1_013_904_223),
        (y as u32)
            .wrapping_mul(1_664_525)
            .wrapping_add(1_013_904_223),
    ];
    v[0] = v[0].wrapping_add(v[1].wrapping_mul(1_664_525));
    v[1] = v[1].wrapping_add(v[0].wrapping_mul(1_664_525));
    v = [v[0] ^ (v[0] >> 16), v[1] ^ (v[1] >> 16)];
    v[0] = v[0].wrapping_add(v[1].wrapping_mul(1_664_525));
    v[1] = v[1].wrapping_add(v[0].wrapping_mul(1_664_525));
    v = [v[0] ^ (v[0] >> 16), v[1] ^ (v[1] >> 16)];
    Vec2::new((v[0] >> 8) as f32, (v[1] >> 8) as f32) * (1.0 / 16_777_216.0)
}

/// The triangle of the seamless-tiling grid that holds uv (Heitz and Neyret 2018, their
/// skewed grid of `TILING_GRID` cells per unit): its three vertices and the barycentric
/// weights of uv (summing to 1).
pub fn tiling_grid(uv: Vec2) -> ([(i32, i32); 3], [f32; 3]) {
    let s = uv * TILING_GRID;
    let skewed = Vec2::new(s.x, -0.577_350_27 * s.x + 1.154_700_5 * s.y);
    let base = skewed.floor();
    let f = skewed - base;
    let (bx, by) = (base.x as i32, base.y as i32);
    let z = 1.0 - f.x - f.y;
    if z > 0.0 {
        ([(bx, by), (bx, by + 1), (bx + 1, by)], [z, f.y, f.x])
    } else {
        (
            [(bx + 1, by + 1), (bx + 1, by), (bx, by + 1)],
            [-z, 1.0 - f.y, 1.0 - f.x],
        )
    }
}

/// A vertex of the tiling grid in uv (the inverse of the skew in [`tiling_grid`]).
pub fn grid_vertex(x: i32, y: i32) -> Vec2 {
    let (x, y) = (x as f32, y as f32);
    Vec2::new(x, (y + 0.577_350_27 * x) * 0.866_025_4) * (1.0 / TILING_GRID)
}

/// The seamless-tiling copies at uv: offset coordinates and variance-preserving weights
/// `w_i / |w|` (Heitz and Neyret 2018, their triangle grid), and the weight of the mean.
pub fn tiling_copies(uv: Vec2) -> ([Vec2; 3], [f32; 3], f32) {
    let (v, w) = tiling_grid(uv);
    let norm = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let w = w.map(|x| x / norm);
    let uvs = v.map(|(x, y)| uv + hash2(x, y));
    (uvs, w, 1.0 - (w[0] + w[1] + w[2]))
}

/// A turn of the texture lookup by `-alpha` (so that the look turns by alpha), as `(sin
/// alpha, cos alpha)`: `c -> (cos c.x + sin c.y, -sin c.x + cos c.y)`.
pub fn turn(c: Vec2, (sa, ca): (f32, f32)) -> Vec2 {
    Vec2::new(ca * c.x + sa * c.y, -sa * c.x + ca * c.y)
}

/// Mip levels of a `width x height` texture: halving (rounded down) to 1 x 1.
pub fn mip_levels(width: u32, height: u32) -> u32 {
    32 - width.max(height).max(1).leading_zeros()
}

/// Size of mip level `level`.
pub fn level_size(size: [u32; 2], level: u32) -> [u32; 2] {
    [(size[0] >> level).max(1), (size[1] >> level).max(1)]
}

/// Levels 1 and up of a box-filtered mip chain of one layer, concatenated (level 0 not
/// included). Level l + 1 texel (x, y) is the mean of level l texels 2x..2x+1 x 2y..2y+1
/// (clamped at a size of 1). With `half`, each level is rounded to half floats before the next
/// is built, exactly as it is uploaded, so the CPU and the GPU read the same values.
pub fn mip_chain(level0: &[[f32; 4]], size: [u32; 2], levels: u32, half: bool) -> Vec<[f32; 4]> {
    let round = |v: f32| {
        if half {
            half::f16::from_f32(v).to_f32()
        } else {
            v
        }
    };
    let mut out = Vec::new();
    let mut prev: Vec<[f32; 4]> = level0.to_vec();
    for l in 1..levels {
        let [pw, ph] = level_size(size, l - 1);
        let [w, h] = level_size(size, l);
        let mut next = Vec::with_capacity((w * h) as usize);
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0f32; 4];
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let sx = (2 * x + dx).min(pw - 1);
                    let sy = (2 * y + dy).min(ph - 1);
                    let t = prev[(sy * pw + sx) as usize];
                    for j in 0..4 {
                        acc[j] += 0.25 * t[j];
                    }
                }
                next.push(acc.map(round));
            }
        }
        out.extend_from_slice(&next);
        prev = next;
    }
    out
}

/// The f32 factors the CPU path reads (built only when something renders on the CPU).
pub struct Factors {
    /// Per loaded state and channel: eigen-textures `[layer][level texels...][4]`, levels
    /// concatenated per layer.
    pub textures: Vec<[Vec<[f32; 4]>; 3]>,
    /// Per loaded state and channel: each layer's mean over level 0.
    pub means: Vec<[Vec<[f32; 4]>; 3]>,
    /// The same for eigen-ABRDFs, `[layers][row][4]`.
    pub abrdfs: Vec<[Vec<[f32; 4]>; 3]>,
}

/// A material prepared for evaluation: what every path needs (sizes, layers, lookups, state
/// table), and the f32 factors for the CPU path, built on first use.
pub struct Evaluator {
    /// Texels across and down.
    pub size: [u32; 2],
    /// Grid directions.
    pub n_views: u32,
    /// Grid directions.
    pub n_lights: u32,
    /// Cells per axis of the lookup tables.
    pub lut: u32,
    /// Colour model (0 or 11).
    pub colour_model: i32,
    /// Whether cos(theta_light) is in the values.
    pub cosine_in_values: bool,
    /// Layers per channel (the same for every state: the fewest any state has).
    pub layers: [usize; 3],
    /// View lookup: indices and weights per cell.
    pub view_lut: (Vec<[u32; 4]>, Vec<[f32; 4]>),
    /// Light lookup.
    pub light_lut: (Vec<[u32; 4]>, Vec<[f32; 4]>),
    /// The state table; `brushed[i]` is loaded state `i + 1`.
    pub table: StateTable,
    /// Texture reads.
    pub sampling: Sampling,
    /// The direction texture is read at `uv * direction_scale`: it spans the whole mesh
    /// (1 / the mesh's uv extent), while the material repeats across it.
    pub direction_scale: Vec2,
    /// Mip levels in the chain (1 unless `sampling.filter` is `Mipmap`).
    pub levels: u32,
    /// The recolour a scene or the material asks for; `None`: none (nothing read or
    /// uploaded for it).
    pub recolour: Option<RecolourLayer>,
    /// Texels before each mip level within a layer, and the layer's total.
    pub level_offsets: Vec<usize>,
    factors: OnceLock<Factors>,
}

/// `sum over lights of rho E` of one loaded state through taps, for local view and lights.
/// The last argument is the fragment's recolour region weight ([`Evaluator::radiance_in`]).
type StateRadiance<'a> = dyn Fn(usize, &Taps, Vec3, &[(Vec3, Vec3)], f32) -> Vec3 + Sync + 'a;

/// A recolour as the renderers apply it (`btf_merge::recolour`): the factor on the dyed part
/// per channel and one extra texture layer, `(u_a, v_a, mask, 0)` per texel (the dye's
/// chroma and the edit's weight) with its mip chain, read through the same taps as the
/// eigen-textures. Values are rounded to half floats so that the GPU's upload and the CPU
/// read the same numbers.
#[derive(Clone, Debug, PartialEq)]
pub struct RecolourLayer {
    /// The factor on the dyed part, per channel.
    pub k: [f32; 3],
    /// Only where the painted direction texture has strength (weighted by it).
    pub brushed_only: bool,
    /// The layer with its mip chain, as [`Evaluator::texture_layer`] lays one out.
    pub values: Vec<[f32; 4]>,
    /// The layer's mean (level 0), for seamless tiling.
    pub mean: [f32; 4],
}

/// `rgb` recoloured (`btf_merge::recolour::edit_rgb` in f32, the shader's `recolour_rgb`
/// op for op): `e` is the recolour layer read at the fragment, `region` its region weight.
pub fn recolour_rgb(rgb: Vec3, e: [f32; 4], region: f32, k: [f32; 3]) -> Vec3 {
    let m = e[2].clamp(0.0, 1.0) * region;
    if !(m > 0.0) {
        return rgb;
    }
    let y = 0.299 * rgb.x + 0.587 * rgb.y + 0.114 * rgb.z;
    let u = -0.14713 * rgb.x - 0.28886 * rgb.y + 0.436 * rgb.z;
    let v = 0.615 * rgb.x - 0.51499 * rgb.y - 0.10001 * rgb.z;
    let norm = e[0] * e[0] + e[1] * e[1];
    let mut w = 0.0f32;
    if norm > 0.0 && y > 0.0 {
        let d = ((u * e[0] + v * e[1]) / norm).clamp(0.0, y);
        w = (y - d).clamp(0.0, rgb.x.min(rgb.y).min(rgb.z).max(0.0));
    }
    let kk = Vec3::ONE + m * (Vec3::from(k) - Vec3::ONE);
    let [a, b, c, d] = btf_core::colour::YUV_TO_RGB.map(|x| x as f32);
    let unit = Vec3::new(1.0 + a * e[1], 1.0 - b * e[0] - c * e[1], 1.0 + d * e[0]);
    let scaled = kk * unit;
    let k_lum = 0.299 * scaled.x + 0.587 * scaled.y + 0.114 * scaled.z;
    let dyed = y - w;
    Vec3::splat(w) + dyed * scaled + k_lum * (rgb - Vec3::splat(w) - dyed * unit)
}

/// A point of the mesh as a fragment sees it: position, shading frame, uv and the uv
/// derivatives across the pixel (x, then y; zero for a single point).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Surface {
    /// World position.
    pub position: Vec3,
    /// Normal (not necessarily unit).
    pub normal: Vec3,
    /// Tangent along +u (made orthogonal to the normal when shading).
    pub tangent: Vec3,
    /// Texture coordinate.
    pub uv: Vec2,
    /// uv derivatives across the pixel, x then y.
    pub duv: [Vec2; 2],
}

/// One light as the shader sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShadeLight {
    /// Towards the light (directional) or its position (point).
    pub vector: Vec3,
    /// True for a point light.
    pub point: bool,
    /// RGB irradiance (directional) or intensity (point: irradiance at distance 1).
    pub rgb: Vec3,
}

/// Layer `layer` of a channel's packed eigen-textures (or eigen-ABRDFs) as f32.
pub fn layer_values(c: &LoadedChannel, bytes: &[u8], n: usize, layer: usize) -> Vec<[f32; 4]> {
    (0..n)
        .map(|item| std::array::from_fn(|j| c.value(bytes, n, item, 4 * layer + j)))
        .collect()
}

/// The mean of one layer (f64 sums).
pub fn layer_mean(values: &[[f32; 4]]) -> [f32; 4] {
    let mut acc = [0f64; 4];
    for v in values {
        for j in 0..4 {
            acc[j] += v[j] as f64;
        }
    }
    acc.map(|a| (a / values.len().max(1) as f64) as f32)
}

impl Evaluator {
    /// Prepares a loaded material (the states and components a scene asked for) with the
    /// nearest-texel read, and its f32 factors for the CPU.
    pub fn new(m: &Material) -> Self {
        let e = Self::with_sampling(m, Sampling::default());
        e.prepare_cpu(m);
        e
    }

    /// What every path needs, without the f32 factors (the GPU path never builds them).
    pub fn with_sampling(m: &Material, sampling: Sampling) -> Self {
        let layers = std::array::from_fn(|c| {
            m.states
                .iter()
                .map(|s| s.channels[c].layers)
                .min()
                .unwrap_or(0)
        });
        let lut = |l: &btf_merge::format::LoadedLookup| {
            (
                l.indices
                    .chunks_exact(4)
                    .map(|c| [c[0], c[1], c[2], c[3]])
                    .collect(),
                l.weights
                    .chunks_exact(4)
                    .map(|c| [c[0], c[1], c[2], c[3]])
                    .collect(),
            )
        };
        let (mut table, brushed_index) = m.header.state_table();
        // Only the brushed states that were loaded, in loaded order.
        let loaded: Vec<&str> = m
            .states
            .iter()
            .skip(1)
            .map(|s| s.header.name.as_str())
            .collect();
        table.brushed = brushed_index
            .iter()
            .zip(table.brushed.iter())
            .filter(|(i, _)| loaded.contains(&m.header.states[**i].name.as_str()))
            .map(|(_, a)| *a)
            .collect();
        let size = [m.header.width, m.header.height];
        let levels = if sampling.filter.uses_mips() {
            mip_levels(size[0], size[1])
        } else {
            1
        };
        let mut level_offsets = vec![0];
        for l in 0..levels {
            let [w, h] = level_size(size, l);
            level_offsets.push(level_offsets[l as usize] + (w * h) as usize);
        }
        Self {
            size,
            n_views: m.header.n_views,
            n_lights: m.header.n_lights,
            lut: m.header.lookup_resolution,
            colour_model: m.header.colour_model,
            cosine_in_values: m.header.cosine_flag == 1,
            layers,
            view_lut: lut(&m.view_lookup),
            light_lut: lut(&m.light_lookup),
            table,
            sampling,
            direction_scale: Vec2::ONE,
            levels,
            level_offsets,
            recolour: None,
            factors: OnceLock::new(),
        }
    }

    /// Sets the recolour: factors `k` on the dyed part of `dye`'s texels, weighted per texel
    /// by `mask` (1 everywhere without one), only where brushed with `brushed_only`.
    pub fn set_recolour(
        &mut self,
        dye: &btf_merge::recolour::DyeMap,
        k: [f64; 3],
        mask: Option<&[f32]>,
        brushed_only: bool,
    ) {
        let h16 = |x: f32| half::f16::from_f32(x).to_f32();
        let level0: Vec<[f32; 4]> = dye
            .chroma
            .iter()
            .enumerate()
            .map(|(t, c)| {
                let m = mask.and_then(|m| m.get(t)).copied().unwrap_or(1.0);
                [h16(c[0]), h16(c[1]), h16(m.clamp(0.0, 1.0)), 0.0]
            })
            .collect();
        let mean = layer_mean(&level0);
        let mut values = level0.clone();
        values.extend(mip_chain(&level0, self.size, self.levels, true));
        self.recolour = Some(RecolourLayer {
            k: k.map(|x| x as f32),
            brushed_only,
            values,
            mean,
        });
    }

    /// Texels of one layer with its mip chain.
    pub fn layer_stride(&self) -> usize {
        self.level_offsets[self.levels as usize]
    }

    /// One layer of eigen-textures with its mip chain, as uploaded and as the CPU reads it.
    pub fn texture_layer(&self, c: &LoadedChannel, layer: usize) -> Vec<[f32; 4]> {
        let texels = (self.size[0] * self.size[1]) as usize;
        let mut v = layer_values(c, &c.textures, texels, layer);
        let chain = mip_chain(&v, self.size, self.levels, c.dtype == Dtype::F16);
        v.extend_from_slice(&chain);
        v
    }

    /// Builds the f32 factors of `m` (the material this evaluator was made from) for the CPU
    /// path, once.
    pub fn prepare_cpu(&self, m: &Material) {
        self.factors.get_or_init(|| {
            let texels = (self.size[0] * self.size[1]) as usize;
            let rows = (self.n_views * self.n_lights) as usize;
            let mut textures = Vec::new();
            let mut means = Vec::new();
            let mut abrdfs = Vec::new();
            for s in &m.states {
                let t: [Vec<[f32; 4]>; 3] = std::array::from_fn(|c| {
                    (0..self.layers[c])
                        .flat_map(|l| self.texture_layer(&s.channels[c], l))
                        .collect()
                });
                let mean: [Vec<[f32; 4]>; 3] = std::array::from_fn(|c| {
                    (0..self.layers[c])
                        .map(|l| {
                            let at = l * self.layer_stride();
                            layer_mean(&t[c][at..at + texels])
                        })
                        .collect()
                });
                let a = std::array::from_fn(|c| {
                    let ch = &s.channels[c];
                    (0..self.layers[c])
                        .flat_map(|l| layer_values(ch, &ch.abrdfs, rows, l))
                        .collect()
                });
                textures.push(t);
                means.push(mean);
                abrdfs.push(a);
            }
            Factors {
                textures,
                means,
                abrdfs,
            }
        });
    }

    fn factors(&self) -> &Factors {
        self.factors
            .get()
            .expect("Evaluator::prepare_cpu before evaluating on the CPU")
    }

    /// The lookup cell of a unit direction in the local frame (z > 0).
    fn cell(&self, d: Vec3) -> usize {
        let p = Vec2::new(d.x, d.y) / (1.0 + d.z);
        let r = self.lut as f32;
        let col = (((p.x + 1.0) * 0.5 * r).floor()).clamp(0.0, r - 1.0) as usize;
        let row = (((p.y + 1.0) * 0.5 * r).floor()).clamp(0.0, r - 1.0) as usize;
        row * self.lut as usize + col
    }

    /// The texel index of a texture coordinate (nearest, wrapping).
    pub fn texel(&self, uv: Vec2) -> usize {
        let f = uv - uv.floor();
        let x = ((f.x * self.size[0] as f32) as u32).min(self.size[0] - 1);
        let y = ((f.y * self.size[1] as f32) as u32).min(self.size[1] - 1);
        (y * self.size[0] + x) as usize
    }

    /// The footprint of a read with uv derivatives `dx`, `dy` across the pixel: its mip
    /// level (fractional), the probes along its longer axis and that axis in uv. `mipmap`:
    /// one probe, the level of the longer axis in level-0 texels; `anisotropic`: n = the axes'
    /// ratio rounded up (at most 4) probes, the level of the longer axis over n.
    pub fn footprint(&self, dx: Vec2, dy: Vec2) -> (f32, u32, Vec2) {
        let s = Vec2::new(self.size[0] as f32, self.size[1] as f32);
        let (a, b) = (dx * s, dy * s);
        let (la2, lb2) = (a.dot(a), b.dot(b));
        let (major2, minor2, axis) = if la2 >= lb2 {
            (la2, lb2, dx)
        } else {
            (lb2, la2, dy)
        };
        let (lambda, n) = if self.sampling.filter == Filter::Anisotropic {
            let (major, minor) = (major2.sqrt(), minor2.sqrt());
            let mut n = 1.0f32;
            if major > 0.0 {
                n = (major / minor.max(major * 1e-6))
                    .ceil()
                    .clamp(1.0, MAX_ANISOTROPY as f32);
            }
            ((major / n).log2(), n)
        } else {
            (0.5 * major2.log2(), 1.0)
        };
        let lambda = if lambda.is_finite() {
            lambda.max(0.0)
        } else {
            0.0
        };
        (lambda, n as u32, axis)
    }

    /// The taps of a read at uv with uv derivatives `dx`, `dy` (in the order the shader sums
    /// them: copies, then levels, then the 4 texels).
    pub fn taps(&self, uv: Vec2, dx: Vec2, dy: Vec2) -> Taps {
        self.taps_turned(uv, dx, dy, None)
    }

    /// [`Evaluator::taps`] with the lookup turned by `(sin alpha, cos alpha)` ([`turn`]).
    ///
    /// The turn is anchored locally, so that a small change of alpha moves the lookup by a
    /// small distance everywhere, also far from uv (0, 0) on a tiled mesh: each of the three
    /// copies of the tiling grid's triangle that holds uv turns about its own vertex p_i,
    /// `p_i + turn(uv - p_i)` (at most one grid cell, 0.29 of the patch, from uv), and the
    /// copies blend by the weights that fade each one out before its vertex changes, as the
    /// seamless tiling's patches do. Seamless tiling keeps its variance-preserving weights and
    /// random offsets; plain tiling blends the turned copies linearly (the weights sum to 1,
    /// no offsets), and reads one copy when unturned (sin alpha exactly 0 counts as unturned).
    pub fn taps_turned(&self, uv: Vec2, dx: Vec2, dy: Vec2, rot: Option<(f32, f32)>) -> Taps {
        // No turn at all reads exactly as unturned (a stroke at a state's own angle).
        let rot = rot.filter(|r| r.0 != 0.0);
        let mut t = Taps {
            n: 0,
            tap: [(0, 0, 0.0); MAX_TAPS],
            mean: 0.0,
        };
        let anchored = |v: [(i32, i32); 3]| {
            v.map(|(x, y)| match rot {
                Some(r) => {
                    let p = grid_vertex(x, y);
                    p + turn(uv - p, r)
                }
                None => uv,
            })
        };
        let (uvs, w, n_copies) = match (self.sampling.tiling, rot) {
            (Tiling::Plain, None) => ([uv; 3], [1.0, 0.0, 0.0], 1),
            (Tiling::Plain, Some(_)) => {
                let (v, w) = tiling_grid(uv);
                (anchored(v), w, 3)
            }
            (Tiling::Seamless, _) => {
                let (v, w) = tiling_grid(uv);
                let norm = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
                let w = w.map(|x| x / norm);
                t.mean = 1.0 - (w[0] + w[1] + w[2]);
                let a = anchored(v);
                let uvs = [0, 1, 2].map(|i| a[i] + hash2(v[i].0, v[i].1));
                (uvs, w, 3)
            }
        };
        let (dx, dy) = match rot {
            Some(r) => (turn(dx, r), turn(dy, r)),
            None => (dx, dy),
        };
        // Levels and their weights, probes along the longer axis.
        let (mut lv, mut lw, mut n_levels) = ([0u32; 2], [1.0f32, 0.0], 1);
        let (mut probes, mut axis) = (1u32, Vec2::ZERO);
        if self.sampling.filter.uses_mips() {
            let (lambda, n, ax) = self.footprint(dx, dy);
            (probes, axis) = (n, ax);
            let top = (self.levels - 1) as f32;
            if lambda >= top {
                lv[0] = self.levels - 1;
            } else if lambda > 0.0 {
                let l0 = lambda.floor();
                let f = lambda - l0;
                lv = [l0 as u32, l0 as u32 + 1];
                lw = [1.0 - f, f];
                n_levels = 2;
            }
        }
        for i in 0..n_copies {
            if self.sampling.filter == Filter::Nearest {
                let f = uvs[i] - uvs[i].floor();
                let x = ((f.x * self.size[0] as f32) as u32).min(self.size[0] - 1);
                let y = ((f.y * self.size[1] as f32) as u32).min(self.size[1] - 1);
                t.push(0, y * self.size[0] + x, w[i]);
                continue;
            }
            let wp = w[i] / probes as f32;
            for k in 0..probes {
                let at = uvs[i] + axis * ((k as f32 + 0.5) / probes as f32 - 0.5);
                let f = at - at.floor();
                for j in 0..n_levels {
                    let [sw, sh] = level_size(self.size, lv[j]);
                    let wt = wp * lw[j];
                    for (texel, w) in crate::brush::wrapped_bilinear(f, sw, sh) {
                        t.push(lv[j], texel, wt * w);
                    }
                }
            }
        }
        t
    }

    /// The level-0 texel that stands for a tap (the top-left texel of a higher level's
    /// block), for reflectances given per texel (the analytic truth).
    pub fn level0_texel(&self, level: u32, texel: u32) -> usize {
        let [w, _] = level_size(self.size, level);
        let (x, y) = (texel % w, texel / w);
        let half = (1u32 << level) / 2;
        let x0 = ((x << level) + half).min(self.size[0] - 1);
        let y0 = ((y << level) + half).min(self.size[1] - 1);
        (y0 * self.size[0] + x0) as usize
    }

    /// rho (linear RGB) of loaded state `state` at level-0 texel `texel` for local
    /// directions (no filtering).
    pub fn rho(&self, state: usize, texel: usize, wo: Vec3, wi: Vec3) -> Vec3 {
        self.radiance(state, &Taps::texel(texel), wo, &[(wi, Vec3::ONE)])
    }

    /// `sum over lights of rho(wo, wi) E` for loaded state `state` read through `taps`, view
    /// `wo` and lights `(wi, E)` in local directions, summed in light order. The view lookup
    /// and the texture reads are done once for all lights.
    pub fn radiance(&self, state: usize, taps: &Taps, wo: Vec3, lights: &[(Vec3, Vec3)]) -> Vec3 {
        self.radiance_in(state, taps, wo, lights, 1.0)
    }

    /// [`Evaluator::radiance`] at a fragment whose recolour region weight is `region` (1
    /// unless the recolour is for the brushed region only: then the stroke's strength).
    pub fn radiance_in(
        &self,
        state: usize,
        taps: &Taps,
        wo: Vec3,
        lights: &[(Vec3, Vec3)],
        region: f32,
    ) -> Vec3 {
        let mut out = Vec3::ZERO;
        if wo.z <= 0.0 {
            return out;
        }
        let f = self.factors();
        let (vi, vw) = (
            self.view_lut.0[self.cell(wo)],
            self.view_lut.1[self.cell(wo)],
        );
        let vsum = vw[0] + vw[1] + vw[2];
        // NaN sums fail this too.
        if vsum.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return out;
        }
        let vw = vw.map(|w| w / vsum);
        // Per light: lookup, normalised weights, weight sum (0: contributes nothing).
        // Fixed arrays (a scene has at most 16 lights): no allocation per fragment.
        let n = lights.len().min(MAX_LIGHTS);
        let lights = &lights[..n];
        let mut li = [[0u32; 4]; MAX_LIGHTS];
        let mut lw = [[0f32; 4]; MAX_LIGHTS];
        let mut lsum = [0f32; MAX_LIGHTS];
        for (k, (wi, _)) in lights.iter().enumerate() {
            if wi.z > 0.0 {
                let c = self.cell(*wi);
                li[k] = self.light_lut.0[c];
                let w = self.light_lut.1[c];
                let s = w[0] + w[1] + w[2];
                if s > 0.0 {
                    lsum[k] = s;
                    lw[k] = w.map(|x| x / s);
                }
            }
        }
        let rows = (self.n_views * self.n_lights) as usize;
        let stride = self.layer_stride();
        let mut c = [[0f32; 3]; MAX_LIGHTS];
        #[allow(clippy::needless_range_loop)]
        for ch in 0..3 {
            let tex = &f.textures[state][ch];
            let abr = &f.abrdfs[state][ch];
            for layer in 0..self.layers[ch] {
                // The texture read, once for every light.
                let mut t = [0f32; 4];
                for &(level, texel, w) in &taps.tap[..taps.n] {
                    let v =
                        tex[layer * stride + self.level_offsets[level as usize] + texel as usize];
                    for j in 0..4 {
                        t[j] += w * v[j];
                    }
                }
                if taps.mean != 0.0 {
                    let m = f.means[state][ch][layer];
                    for j in 0..4 {
                        t[j] += taps.mean * m[j];
                    }
                }
                for k in 0..n {
                    if lsum[k] <= 0.0 {
                        continue;
                    }
                    // Blend the 9 rows of this layer, then one dot product.
                    let mut blended = [0f32; 4];
                    for a in 0..3 {
                        for b in 0..3 {
                            let w = vw[a] * lw[k][b];
                            let row = (li[k][b] + vi[a] * self.n_lights) as usize;
                            let u = abr[layer * rows + row];
                            for j in 0..4 {
                                blended[j] += w * u[j];
                            }
                        }
                    }
                    c[k][ch] += blended[0] * t[0]
                        + blended[1] * t[1]
                        + blended[2] * t[2]
                        + blended[3] * t[3];
                }
            }
        }
        // The recolour layer, read through the same taps.
        let edit = self.recolour.as_ref().map(|r| {
            let mut e = [0f32; 4];
            for &(level, texel, w) in &taps.tap[..taps.n] {
                let v = r.values[self.level_offsets[level as usize] + texel as usize];
                for j in 0..4 {
                    e[j] += w * v[j];
                }
            }
            if taps.mean != 0.0 {
                for j in 0..4 {
                    e[j] += taps.mean * r.mean[j];
                }
            }
            (e, r.k)
        });
        for k in 0..n {
            if lsum[k] <= 0.0 {
                continue;
            }
            let rgb = self.to_rgb(c[k]) * (vsum * lsum[k]);
            let mut rgb = if self.cosine_in_values {
                rgb
            } else {
                rgb * lights[k].0.z
            };
            if let Some((e, kk)) = edit {
                rgb = recolour_rgb(rgb, e, region, kk);
            }
            out += rgb * lights[k].1;
        }
        out
    }

    fn to_rgb(&self, c: [f32; 3]) -> Vec3 {
        if self.colour_model == 11 {
            let e = c[0].exp();
            let (y, u, v) = (e - EPS, c[1] * e, c[2] * e);
            // btf_core::colour's coefficients in f32 (the same values as the shader's
            // literals: tested there).
            let [a, b, cv, d] = btf_core::colour::YUV_TO_RGB.map(|x| x as f32);
            Vec3::new(y + a * v, y - b * u - cv * v, y + d * u)
        } else {
            Vec3::new(c[0], c[1], c[2])
        }
    }

    /// Radiance towards the camera of one fragment of `surface`.
    pub fn shade(
        &self,
        surface: &Surface,
        camera: Vec3,
        direction: [f32; 4],
        lights: &[ShadeLight],
    ) -> Vec3 {
        let radiance = |state, taps: &Taps, wo, l: &[(Vec3, Vec3)], region| {
            self.radiance_in(state, taps, wo, l, region)
        };
        self.shade_impl(&radiance, surface, camera, direction, lights)
    }

    /// [`Evaluator::shade`] with another reflectance in place of the material's
    /// ([`Reflectance`]: per state through the rule, or of the painted direction itself).
    pub fn shade_as(
        &self,
        rho: Reflectance<'_>,
        surface: &Surface,
        camera: Vec3,
        direction: [f32; 4],
        lights: &[ShadeLight],
    ) -> Vec3 {
        match rho {
            Reflectance::Material => self.shade(surface, camera, direction, lights),
            Reflectance::PerState(r) => self.shade_with(r, surface, camera, direction, lights),
            Reflectance::Field(r) => self.shade_field(r, surface, camera, direction, lights),
        }
    }

    /// [`Evaluator::shade`] with another reflectance in place of the material's:
    /// `rho(state, texels, wo, wi)` for a loaded state index, the fragment's level-0 texels
    /// with their filter weights ([`TexelTaps`]) and local directions. The brush logic,
    /// frames and taps stay the same (the mean of seamless tiling is left out and the other
    /// weights renormalised), so an analytic model rendered through this is compared with
    /// the material on equal terms.
    fn shade_with(
        &self,
        rho: &StateReflectance<'_>,
        surface: &Surface,
        camera: Vec3,
        direction: [f32; 4],
        lights: &[ShadeLight],
    ) -> Vec3 {
        let per_texel = |state: usize, taps: &Taps, wo: Vec3, l: &[(Vec3, Vec3)], _region| {
            let total: f32 = taps.tap[..taps.n].iter().map(|t| t.2).sum();
            let texels = self.texel_taps(taps);
            let mut out = Vec3::ZERO;
            for (wi, e) in l {
                out += rho(state, &texels, wo, *wi) / total * *e;
            }
            out
        };
        self.shade_impl(&per_texel, surface, camera, direction, lights)
    }

    /// The fragment shaded by a reflectance that takes the painted direction itself:
    /// `rho(direction, texels, wo, wi)` for the direction texture's value, the fragment's
    /// level-0 texels with their filter weights ([`TexelTaps`]) and directions in the
    /// fragment's own frame (not turned), read through the unturned taps (weights
    /// normalised; the mean of seamless tiling left out). The analytic truth of a continuous
    /// direction field renders through this (`btf render --truth`): its fibres follow the
    /// field where the material's states are turned and blended.
    fn shade_field(
        &self,
        rho: &FieldReflectance<'_>,
        surface: &Surface,
        camera: Vec3,
        direction: [f32; 4],
        lights: &[ShadeLight],
    ) -> Vec3 {
        let n = surface.normal.normalize();
        let t = (surface.tangent - n * n.dot(surface.tangent)).normalize();
        let b = n.cross(t);
        let local = |w: Vec3| Vec3::new(w.dot(t), w.dot(b), w.dot(n));
        let wo = local((camera - surface.position).normalize());
        let taps = self.taps(surface.uv, surface.duv[0], surface.duv[1]);
        let total: f32 = taps.tap[..taps.n].iter().map(|t| t.2).sum();
        let texels = self.texel_taps(&taps);
        let (world, count) = world_lights(surface.position, lights);
        let mut out = Vec3::ZERO;
        for &(w, e) in &world[..count] {
            out += rho(direction, &texels, wo, local(w)) / total * e;
        }
        out
    }

    /// The taps of non-zero weight as level-0 texels, in tap order.
    fn texel_taps(&self, taps: &Taps) -> TexelTaps {
        let mut t = TexelTaps {
            n: 0,
            tap: [(0, 0.0); MAX_TAPS],
        };
        for &(level, texel, w) in &taps.tap[..taps.n] {
            if w != 0.0 {
                t.tap[t.n] = (self.level0_texel(level, texel), w);
                t.n += 1;
            }
        }
        t
    }

    fn shade_impl(
        &self,
        state_radiance: &StateRadiance,
        surface: &Surface,
        camera: Vec3,
        direction: [f32; 4],
        lights: &[ShadeLight],
    ) -> Vec3 {
        let &Surface {
            position,
            normal,
            tangent,
            uv,
            duv,
        } = surface;
        let n = normal.normalize();
        let t = (tangent - n * n.dot(tangent)).normalize();
        let b = n.cross(t);
        let s = if direction[2].is_finite() {
            direction[2].clamp(0.0, 1.0)
        } else {
            0.0
        };
        let wo = (camera - position).normalize();
        let bracket = if s > 0.0 {
            self.table.bracket(direction[0], direction[1])
        } else {
            None
        };
        let (world, count) = world_lights(position, lights);
        let world = &world[..count];
        let local = |t: Vec3, b: Vec3, w: Vec3| Vec3::new(w.dot(t), w.dot(b), w.dot(n));
        let in_frame = |t: Vec3, b: Vec3| {
            let mut l = [(Vec3::ZERO, Vec3::ZERO); MAX_LIGHTS];
            for (x, &(w, e)) in l.iter_mut().zip(world) {
                *x = (local(t, b, w), e);
            }
            l
        };
        // The recolour's weight at this fragment (the shader's `frag_region`).
        let region = match &self.recolour {
            Some(r) if r.brushed_only => s,
            _ => 1.0,
        };
        let mut out = Vec3::ZERO;
        if s < 1.0 || bracket.is_none() {
            let l = in_frame(t, b);
            let taps = self.taps(uv, duv[0], duv[1]);
            let r = state_radiance(0, &taps, local(t, b, wo), &l[..world.len()], region);
            out += (1.0 - if bracket.is_some() { s } else { 0.0 }) * r;
        }
        if let Some(k) = bracket {
            // The two bracketing states, each turned by its own rotation (below first).
            for (sel, weight) in [(k.below, 1.0 - k.weight), (k.above, k.weight)] {
                if weight <= 0.0 {
                    continue;
                }
                let (sa, ca) = sel.rotation.sin_cos();
                let tr = t * ca + b * sa;
                let br = n.cross(tr);
                let l = in_frame(tr, br);
                let taps = self.taps_turned(uv, duv[0], duv[1], Some((sa, ca)));
                out += (s * weight)
                    * state_radiance(
                        1 + sel.brushed as usize,
                        &taps,
                        local(tr, br, wo),
                        &l[..world.len()],
                        region,
                    );
            }
        }
        out
    }
}

/// World directions towards the lights and their irradiance at `position` (fixed arrays: no
/// allocation per fragment), and how many there are.
fn world_lights(position: Vec3, lights: &[ShadeLight]) -> ([(Vec3, Vec3); MAX_LIGHTS], usize) {
    let lights = &lights[..lights.len().min(MAX_LIGHTS)];
    let mut world = [(Vec3::ZERO, Vec3::ZERO); MAX_LIGHTS];
    for (w, l) in world.iter_mut().zip(lights) {
        *w = if l.point {
            let d = l.vector - position;
            let d2 = d.dot(d).max(1e-12);
            (d / d2.sqrt(), l.rgb / d2)
        } else {
            (l.vector.normalize(), l.rgb)
        };
    }
    (world, lights.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mip_levels_halve_to_one_and_keep_the_mean_of_even_sizes() {
        assert_eq!(mip_levels(1, 1), 1);
        assert_eq!(mip_levels(64, 64), 7);
        assert_eq!(mip_levels(24, 20), 5);
        assert_eq!(level_size([24, 20], 3), [3, 2]);
        assert_eq!(level_size([24, 20], 4), [1, 1]);
        let level0: Vec<[f32; 4]> = (0..64).map(|i| [i as f32, 1.0, -(i as f32), 0.5]).collect();
        let chain = mip_chain(&level0, [8, 8], mip_levels(8, 8), false);
        assert_eq!(chain.len(), 16 + 4 + 1);
        let top = chain[chain.len() - 1];
        let mean = layer_mean(&level0);
        for j in 0..4 {
            assert!((top[j] - mean[j]).abs() < 1e-5, "{top:?} {mean:?}");
        }
        // Half rounding happens level by level.
        let halves = mip_chain(&level0, [8, 8], 4, true);
        assert!(
            halves
                .iter()
                .flatten()
                .all(|&v| half::f16::from_f32(v).to_f32() == v)
        );
    }

    #[test]
    fn the_recolour_in_f32_is_btf_merges_edit() {
        use btf_merge::recolour::{chroma_of, edit_rgb};
        let chroma = chroma_of([0.6, 0.08, 0.12]);
        let e = [chroma[0], chroma[1], 1.0, 0.0];
        let k = [0.4f32, 12.0, 9.0];
        for rgb in [
            [0.3f32, 0.05, 0.07],
            [0.02, 0.015, 0.016],
            [1.5, 0.9, 0.95],
            [0.0, 0.0, 0.0],
            [0.1, 0.2, 0.3],
        ] {
            let want = edit_rgb(rgb.map(f64::from), chroma, k.map(f64::from));
            let got = recolour_rgb(Vec3::from(rgb), e, 1.0, k);
            for c in 0..3 {
                let tol = 1e-5 * (want.iter().fold(0.0f64, |a, b| a.max(b.abs())) + 1e-6);
                assert!(
                    (got[c] as f64 - want[c]).abs() <= tol,
                    "{rgb:?}: {got} vs {want:?}"
                );
            }
            // Outside the region or the mask: untouched.
            assert_eq!(recolour_rgb(Vec3::from(rgb), e, 0.0, k), Vec3::from(rgb));
            let unmasked = [e[0], e[1], 0.0, 0.0];
            assert_eq!(
                recolour_rgb(Vec3::from(rgb), unmasked, 1.0, k),
                Vec3::from(rgb)
            );
        }
    }

    #[test]
    fn tap_weights_sum_to_one_and_seamless_weights_preserve_variance() {
        for (x, y) in [(0.1f32, 0.7f32), (3.3, -2.9), (0.5, 0.5), (10.01, 7.77)] {
            let (uvs, w, mean) = tiling_copies(Vec2::new(x, y));
            let sq: f32 = w.iter().map(|v| v * v).sum();
            assert!((sq - 1.0).abs() < 1e-5, "{w:?}");
            assert!((w.iter().sum::<f32>() + mean - 1.0).abs() < 1e-5);
            assert!(uvs.iter().all(|u| u.is_finite()));
        }
        // The hash is deterministic and spreads over [0, 1).
        assert_eq!(hash2(3, -7), hash2(3, -7));
        assert_ne!(hash2(3, -7), hash2(-7, 3));
        let h: Vec<Vec2> = (0..1000).map(|i| hash2(i, i * 7 + 1)).collect();
        let mean = h.iter().map(|v| v.x).sum::<f32>() / 1000.0;
        assert!((mean - 0.5).abs() < 0.05, "{mean}");
        assert!(
            h.iter()
                .all(|v| (0.0..1.0).contains(&v.x) && (0.0..1.0).contains(&v.y))
        );
    }
}
