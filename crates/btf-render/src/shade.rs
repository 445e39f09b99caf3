//! The material evaluation, per fragment, in plain Rust: the CPU reference of
//! `shaders/render.wgsl`, written in the same order with the same f32 operations so that the
//! two can be compared pixel by pixel.
//!
//! For a fragment with texture coordinate uv, frame (T, B, N) and directions towards the
//! camera and each light:
//! 1. the direction texture at uv gives (du, dv, s); s is clamped to [0, 1] (non-finite: 0);
//! 2. s = 0 evaluates the initial state only, s = 1 the brushed state only, else both,
//!    blended `(1 - s) initial + s brushed`;
//! 3. the brushed state and its rotation alpha come from the stroke direction through the
//!    merge's state lookup; the state is evaluated in a frame turned by alpha about the normal
//!    (T' = cos a T + sin a B) at the texture coordinate turned by -alpha about the texture's
//!    centre, so that its measured look appears turned by alpha (the paper's rule; alpha
//!    is measured from the state's brush angle to the stroke, counter-clockwise in uv);
//! 4. each direction in the local frame maps to the parabolic disk, the lookup table gives 3
//!    grid directions and weights for the view and 3 for the light; the 9 eigen-ABRDF rows
//!    are blended with the weights normalised to sum 1, then one dot product per channel
//!    with the eigen-texture at the texel; colour model 11 gives linear RGB rho; it is
//!    faded by the weight sums (which fall to 0 at the horizon, where the grid ends);
//! 5. radiance = sum over lights of rho E (rho includes cos theta_light when the material's
//!    cosine flag says so, else it is multiplied in), E the light's irradiance.
//!
//! Directions below the surface contribute nothing. Eigen-textures are read at the nearest
//! texel (no filtering), wrapping.

use btf_merge::format::Material;
use btf_merge::{Selection, StateTable};
use glam::{Vec2, Vec3};

/// The eps of colour model 11.
const EPS: f32 = 1e-5;

/// A material prepared for evaluation: factors as f32, layers of four components.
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
    /// Per loaded state (initial first) and channel: eigen-textures `[layers][texel][4]`.
    pub textures: Vec<[Vec<[f32; 4]>; 3]>,
    /// The same for eigen-ABRDFs, `[layers][row][4]`.
    pub abrdfs: Vec<[Vec<[f32; 4]>; 3]>,
    /// Layers per channel (the same for every state: the fewest any state has).
    pub layers: [usize; 3],
    /// View lookup: indices and weights per cell.
    pub view_lut: (Vec<[u32; 4]>, Vec<[f32; 4]>),
    /// Light lookup.
    pub light_lut: (Vec<[u32; 4]>, Vec<[f32; 4]>),
    /// The state lookup; `brushed[i]` is loaded state `i + 1`.
    pub table: StateTable,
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

fn unpack(c: &btf_merge::format::LoadedChannel, bytes: &[u8], n: usize) -> Vec<[f32; 4]> {
    (0..c.layers * n)
        .map(|i| {
            let (layer, item) = (i / n, i % n);
            std::array::from_fn(|j| c.value(bytes, n, item, 4 * layer + j))
        })
        .collect()
}

impl Evaluator {
    /// Prepares a loaded material (the states and components a scene asked for).
    pub fn new(m: &Material) -> Self {
        let texels = (m.header.width * m.header.height) as usize;
        let rows = (m.header.n_views * m.header.n_lights) as usize;
        let layers = std::array::from_fn(|c| {
            m.states
                .iter()
                .map(|s| s.channels[c].layers)
                .min()
                .unwrap_or(0)
        });
        let textures = m
            .states
            .iter()
            .map(|s| {
                std::array::from_fn(|c| unpack(&s.channels[c], &s.channels[c].textures, texels))
            })
            .collect();
        let abrdfs = m
            .states
            .iter()
            .map(|s| std::array::from_fn(|c| unpack(&s.channels[c], &s.channels[c].abrdfs, rows)))
            .collect();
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
        Self {
            size: [m.header.width, m.header.height],
            n_views: m.header.n_views,
            n_lights: m.header.n_lights,
            lut: m.header.lookup_resolution,
            colour_model: m.header.colour_model,
            cosine_in_values: m.header.cosine_flag == 1,
            textures,
            abrdfs,
            layers,
            view_lut: lut(&m.view_lookup),
            light_lut: lut(&m.light_lookup),
            table,
        }
    }

    /// The lookup cell of a unit direction in the local frame (z > 0).
    fn cell(&self, d: Vec3) -> usize {
        let p = Vec2::new(d.x, d.y) / (1.0 + d.z);
        let r = self.lut as f32;
        let col = (((p.x + 1.0) * 0.5 * r).floor()).clamp(0.0, r - 1.0) as usize;
        let row = (((p.y + 1.0) * 0.5 * r).floor()).clamp(0.0, r - 1.0) as usize;
        row * self.lut as usize + col
    }

    /// rho (linear RGB) of loaded state `state` at texel `texel` for local directions.
    pub fn rho(&self, state: usize, texel: usize, wo: Vec3, wi: Vec3) -> Vec3 {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return Vec3::ZERO;
        }
        let (vi, vw) = (
            self.view_lut.0[self.cell(wo)],
            self.view_lut.1[self.cell(wo)],
        );
        let (li, lw) = (
            self.light_lut.0[self.cell(wi)],
            self.light_lut.1[self.cell(wi)],
        );
        let vsum = vw[0] + vw[1] + vw[2];
        let lsum = lw[0] + lw[1] + lw[2];
        if !(vsum > 0.0 && lsum > 0.0) {
            return Vec3::ZERO;
        }
        let texels = (self.size[0] * self.size[1]) as usize;
        let rows = (self.n_views * self.n_lights) as usize;
        let mut c = [0f32; 3];
        for (ch, out) in c.iter_mut().enumerate() {
            let mut sum = 0f32;
            for layer in 0..self.layers[ch] {
                // Blend the 9 rows of this layer, then one dot product.
                let mut blended = [0f32; 4];
                for a in 0..3 {
                    for b in 0..3 {
                        let w = (vw[a] / vsum) * (lw[b] / lsum);
                        let row = (li[b] + vi[a] * self.n_lights) as usize;
                        let u = self.abrdfs[state][ch][layer * rows + row];
                        for j in 0..4 {
                            blended[j] += w * u[j];
                        }
                    }
                }
                let t = self.textures[state][ch][layer * texels + texel];
                sum +=
                    blended[0] * t[0] + blended[1] * t[1] + blended[2] * t[2] + blended[3] * t[3];
            }
            *out = sum;
        }
        let rgb = if self.colour_model == 11 {
            let e = c[0].exp();
            let (y, u, v) = (e - EPS, c[1] * e, c[2] * e);
            Vec3::new(
                y + 1.13983 * v,
                y - 0.39465 * u - 0.5806 * v,
                y + 2.03211 * u,
            )
        } else {
            Vec3::new(c[0], c[1], c[2])
        };
        let rgb = rgb * (vsum * lsum);
        if self.cosine_in_values {
            rgb
        } else {
            rgb * wi.z
        }
    }

    /// The texel index of a texture coordinate (nearest, wrapping).
    pub fn texel(&self, uv: Vec2) -> usize {
        let f = uv - uv.floor();
        let x = ((f.x * self.size[0] as f32) as u32).min(self.size[0] - 1);
        let y = ((f.y * self.size[1] as f32) as u32).min(self.size[1] - 1);
        (y * self.size[0] + x) as usize
    }

    /// Radiance towards the camera of one fragment.
    #[allow(clippy::too_many_arguments)]
    pub fn shade(
        &self,
        position: Vec3,
        normal: Vec3,
        tangent: Vec3,
        uv: Vec2,
        camera: Vec3,
        direction: [f32; 4],
        lights: &[ShadeLight],
    ) -> Vec3 {
        self.shade_with(
            &|state, texel, wo, wi| self.rho(state, texel, wo, wi),
            position,
            normal,
            tangent,
            uv,
            camera,
            direction,
            lights,
        )
    }

    /// [`Evaluator::shade`] with another reflectance in place of the material's: `rho(state,
    /// texel, wo, wi)` for a loaded state index and local directions. The brush logic, frames
    /// and texel choice stay the same, so an analytic model rendered through this is
    /// compared with the material on equal terms.
    #[allow(clippy::too_many_arguments)]
    pub fn shade_with(
        &self,
        rho: &(dyn Fn(usize, usize, Vec3, Vec3) -> Vec3 + Sync),
        position: Vec3,
        normal: Vec3,
        tangent: Vec3,
        uv: Vec2,
        camera: Vec3,
        direction: [f32; 4],
        lights: &[ShadeLight],
    ) -> Vec3 {
        let n = normal.normalize();
        let t = (tangent - n * n.dot(tangent)).normalize();
        let b = n.cross(t);
        let s = if direction[2].is_finite() {
            direction[2].clamp(0.0, 1.0)
        } else {
            0.0
        };
        let wo = (camera - position).normalize();
        let sel = if s > 0.0 && !self.table.brushed.is_empty() {
            Some(
                self.table
                    .select(direction[0], direction[1], Selection::FIRST),
            )
        } else {
            None
        };
        let mut out = Vec3::ZERO;
        for l in lights {
            let (wi, e) = if l.point {
                let d = l.vector - position;
                let d2 = d.dot(d).max(1e-12);
                (d / d2.sqrt(), l.rgb / d2)
            } else {
                (l.vector.normalize(), l.rgb)
            };
            let local = |t: Vec3, b: Vec3, w: Vec3| Vec3::new(w.dot(t), w.dot(b), w.dot(n));
            let mut r = Vec3::ZERO;
            if s < 1.0 || sel.is_none() {
                let texel = self.texel(uv);
                r += (1.0 - if sel.is_some() { s } else { 0.0 })
                    * rho(0, texel, local(t, b, wo), local(t, b, wi));
            }
            if let Some(sel) = sel {
                let (sa, ca) = sel.rotation.sin_cos();
                let tr = t * ca + b * sa;
                let br = n.cross(tr);
                let c = uv - Vec2::splat(0.5);
                let uvr = Vec2::new(ca * c.x + sa * c.y, -sa * c.x + ca * c.y) + Vec2::splat(0.5);
                let texel = self.texel(uvr);
                r += s * rho(
                    1 + sel.brushed as usize,
                    texel,
                    local(tr, br, wo),
                    local(tr, br, wi),
                );
            }
            out += r * e;
        }
        out
    }
}
