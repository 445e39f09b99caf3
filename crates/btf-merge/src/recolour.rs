//! Recolouring a measured material: each texel's reflectance split into a part that carries
//! the dye and a part that does not, and the edit that changes the dye.
//!
//! # The split
//!
//! Light reflected at a fibre's surface (the sheen, the specular band) leaves with the
//! light's colour; light that has travelled through dyed fibre leaves with the dye's. In
//! BT.601 YUV a white part adds luminance and no chroma, so at one texel and one pair of
//! directions `rgb = W (1, 1, 1) + dyed`, where `dyed` has the texel's dye chromaticity
//! `(u_a, v_a)` (U / Y and V / Y of the pure dye). The measured chroma then says how much of
//! the luminance is dyed: `Y_d = (U u_a + V v_a) / (u_a^2 + v_a^2)`, and the white part is
//! `W = Y - Y_d`, clamped to `[0, min(r, g, b)]` (it can neither be negative nor leave a
//! negative dyed channel).
//!
//! The dye's chromaticity is that of the texel's most saturated samples: the luminance-weighted
//! mean chroma of the samples (every loaded state, lights up to [`MAX_LIGHT_THETA_DEG`],
//! every view) whose saturation `|(U, V)| / Y` reaches the texel's 95th percentile. The
//! assumption is that somewhere in the angular domain the white part all but vanishes; for
//! velvet it does (a sheen has no reflection where the half vector is the normal). A texel
//! whose samples are nearly grey (saturation under [`MIN_SATURATION`]) has no measurable dye:
//! its chroma is stored as 0 and the edit then takes all of it as dyed grey (the luminance
//! times `k` per channel, its little chroma times the luminance of `k`), close to what a
//! naive recolour does.
//!
//! # The edit
//!
//! A dye multiplies the albedo of the dyed part per channel by `k = target / measured` (the
//! texel's own `k = 1 + m (k - 1)` under a mask weight `m`). The dyed part is
//! `Y_d a + r`: the dye's colour of unit luminance `a = (1, u_a, v_a)` in YUV times the dyed
//! luminance, plus a residual `r` (the dyed part's colour off the dye's chroma: compression
//! noise, a base of a slightly different hue). The edit is `rgb' = W + Y_d (k a) + k_Y r`,
//! where `k_Y` is the luminance of `k a`: the residual follows the dye's change of
//! brightness, not its per-channel factors, which would amplify the noise of a channel the
//! measured dye hardly reflects (red velvet's green, 20 times for cream; measured by
//! `cargo xtask bench recolour`: 2 to 5 % less error than `W + k (rgb - W)` on cream).
//! The albedos are directional-hemispherical reflectances: per light up to
//! [`MAX_LIGHT_THETA_DEG`], `R(l) = sum_v f(v, l) cos(theta_v) dOmega_v` over the grid's views
//! (ring solid angles split evenly among a ring's directions), averaged over those lights;
//! the material's measured albedo is the mean over texels of the initial state's.
//!
//! # Multiple scattering
//!
//! Light that scatters from fibre to fibre is filtered by the dye at every bounce, so the
//! multiply scattered part of a pile grows faster than linearly with the fibres' albedo (a
//! paler dye brightens its inter-reflections more than its first bounce, a darker one
//! saturates them). The measured reflectance of one colour cannot tell the two apart; what
//! can be modelled is how the edit maps each texel's albedo. [`Response::Linear`] scales every
//! texel's dyed part by the same `k` (exact for a pile that scatters once, as the project's
//! analytic material does); [`Response::KubelkaMunk`] treats each texel's dyed albedo as the
//! reflectance of an optically thick layer, `K/S = (1 - R)^2 / (2 R)`, scales the absorption
//! `K/S` per channel by the factor that takes the mean albedo to the target, and maps back
//! with `R = 1 + K/S - sqrt((K/S)^2 + 2 K/S)`: the per-texel `k` then differs between light
//! and dark texels as inter-reflection makes it. `cargo xtask bench recolour` measures both:
//! within 0.001 of each other on every state and target (the simulator scatters once, and the
//! texels' albedos vary by about 15 %), so the renderers apply the linear response, one
//! factor per channel in a uniform.

use crate::format::{LoadedState, Material};
use btf_core::colour::{rgb_to_yuv, yuv_to_rgb};

/// Lights used for the dye's chromaticity and the albedos: up to this zenith angle.
pub const MAX_LIGHT_THETA_DEG: f64 = 50.0;
/// Below this saturation a texel's dye is not measurable (grey).
pub const MIN_SATURATION: f64 = 0.02;
/// The share of a texel's samples, by saturation, that estimates its dye's chromaticity.
pub const TOP_SHARE: f64 = 0.05;

/// Why a recolour cannot be done.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RecolourError {
    /// The material's colour model has no chroma to separate.
    #[error("colour model {0}: recolouring needs model 11 (ln Y, U/Y, V/Y) or 0 (RGB)")]
    ColourModel(i32),
    /// A target colour is not a colour.
    #[error("colour {given:?}: {message}")]
    Colour {
        /// What was given.
        given: String,
        /// What is wrong with it.
        message: String,
    },
    /// A target the material cannot reach.
    #[error("target {target}: {message}")]
    Unreachable {
        /// The target, as `#rrggbb` and linear RGB.
        target: String,
        /// Why, and what is reachable.
        message: String,
    },
}

pub use crate::format::DyeMap;

/// How the edit maps each texel's albedo (module docs, "Multiple scattering").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Response {
    /// One factor per channel for every texel.
    #[default]
    Linear,
    /// Per-texel factors from Kubelka-Munk absorption scaled per channel.
    KubelkaMunk,
}

/// The dyed luminance share of `rgb` for dye chroma `(u, v)`: `W` of the module docs.
pub fn white_part(rgb: [f64; 3], chroma: [f32; 2]) -> f64 {
    let [y, u, v] = rgb_to_yuv(rgb);
    let (ua, va) = (chroma[0] as f64, chroma[1] as f64);
    let norm = ua * ua + va * va;
    if !(norm > 0.0) || !(y > 0.0) {
        return 0.0;
    }
    let dyed = ((u * ua + v * va) / norm).clamp(0.0, y);
    let min = rgb.iter().copied().fold(f64::INFINITY, f64::min).max(0.0);
    (y - dyed).clamp(0.0, min)
}

/// `rgb` with its dyed part recoloured by the per-channel factors `k` (module docs, "The
/// edit"): `W + Y_d (k a) + k_Y r`.
pub fn edit_rgb(rgb: [f64; 3], chroma: [f32; 2], k: [f64; 3]) -> [f64; 3] {
    let w = white_part(rgb, chroma);
    let [y, _, _] = rgb_to_yuv(rgb);
    let dyed = y - w;
    // The dye's colour of unit luminance, recoloured; the residual (the dyed part's colour
    // off the dye's chroma) follows the dye's change of luminance, not its channels.
    let unit = yuv_to_rgb([1.0, chroma[0] as f64, chroma[1] as f64]);
    let scaled: [f64; 3] = std::array::from_fn(|c| k[c] * unit[c]);
    let k_lum = 0.299 * scaled[0] + 0.587 * scaled[1] + 0.114 * scaled[2];
    std::array::from_fn(|c| {
        let residual = rgb[c] - w - dyed * unit[c];
        w + dyed * scaled[c] + k_lum * residual
    })
}

/// Solid angle of each direction of a grid given as (theta, phi): the ring's band (bounded
/// half way to the neighbouring rings, by the zenith and by the horizon) split evenly among
/// its directions.
pub fn solid_angles(dirs: &[[f32; 2]]) -> Vec<f64> {
    let mut thetas: Vec<f64> = Vec::new();
    for d in dirs {
        let t = d[0] as f64;
        if !thetas.iter().any(|&x| (x - t).abs() < 1e-6) {
            thetas.push(t);
        }
    }
    thetas.sort_by(f64::total_cmp);
    let ring = |t: f64| {
        thetas
            .iter()
            .position(|&x| (x - t).abs() < 1e-6)
            .unwrap_or(0)
    };
    let mut count = vec![0usize; thetas.len()];
    dirs.iter().for_each(|d| count[ring(d[0] as f64)] += 1);
    let band = |r: usize| {
        let lo = if r == 0 {
            0.0
        } else {
            0.5 * (thetas[r - 1] + thetas[r])
        };
        let hi = if r + 1 == thetas.len() {
            std::f64::consts::FRAC_PI_2
        } else {
            0.5 * (thetas[r] + thetas[r + 1])
        };
        2.0 * std::f64::consts::PI * (lo.cos() - hi.cos())
    };
    dirs.iter()
        .map(|d| {
            let r = ring(d[0] as f64);
            band(r) / count[r] as f64
        })
        .collect()
}

/// One channel's factors as f32: `abrdf[c * picked + p]` for component `c` of the chosen
/// row `p` (component-major, so that one component's values of consecutive rows are
/// contiguous) and `texture[texel * k + c]`.
struct Factors {
    k: usize,
    abrdf: Vec<f32>,
    texture: Vec<f32>,
}

/// Texels decoded together: each component's row values are read once for all of them.
const BLOCK_TEXELS: usize = 8;

impl Factors {
    /// `out[i * picked + p] = sum_c abrdf[p, c] texture[texels.start + i, c]` for the block's
    /// texels. Each sum runs over the components in order from -0.0, as the scalar
    /// `iter().sum::<f32>()` of the products does, so the values are the same bits; the rows
    /// side by side are independent sums, which the compiler vectorizes.
    fn dots(&self, picked: usize, texels: std::ops::Range<usize>, out: &mut [f32]) {
        debug_assert_eq!(out.len(), texels.len() * picked);
        out.fill(-0.0);
        let first = texels.start;
        for c in 0..self.k {
            let column = &self.abrdf[c * picked..(c + 1) * picked];
            for (i, sums) in out.chunks_exact_mut(picked).enumerate() {
                let b = self.texture[(first + i) * self.k + c];
                for (s, &a) in sums.iter_mut().zip(column) {
                    *s += a * b;
                }
            }
        }
    }
}

impl DyeMap {
    /// Estimates every texel's dye from the loaded states of `material` (module docs).
    pub fn estimate(material: &Material) -> Result<Self, RecolourError> {
        use rayon::prelude::*;
        let h = &material.header;
        if !matches!(h.colour_model, 0 | 11) {
            return Err(RecolourError::ColourModel(h.colour_model));
        }
        let (width, height) = (h.width as usize, h.height as usize);
        let texels = width * height;
        let (nv, nl) = (material.views.len(), material.lights.len());
        let rows = nv * nl;
        let lights: Vec<usize> = (0..nl)
            .filter(|&l| (material.lights[l][0] as f64).to_degrees() <= MAX_LIGHT_THETA_DEG + 1e-6)
            .collect();
        let omega = solid_angles(&material.views);
        let picked: Vec<(usize, usize)> = lights
            .iter()
            .flat_map(|&l| (0..nv).map(move |v| (v, l)))
            .collect();
        let n_picked = picked.len();
        let factors: Vec<[Factors; 3]> = material
            .states
            .iter()
            .map(|s| {
                std::array::from_fn(|c| {
                    let ch = &s.channels[c];
                    let abrdf = (0..ch.k)
                        .flat_map(|j| picked.iter().map(move |&(v, l)| (j, l + v * nl)))
                        .map(|(j, row)| ch.value(&ch.abrdfs, rows, row, j))
                        .collect();
                    let texture = (0..texels)
                        .flat_map(|t| (0..ch.k).map(move |j| (t, j)))
                        .map(|(t, j)| ch.value(&ch.textures, texels, t, j))
                        .collect();
                    Factors {
                        k: ch.k,
                        abrdf,
                        texture,
                    }
                })
            })
            .collect();
        let model = h.colour_model;
        let cosine = h.cosine_flag == 1;
        // The albedos' weight of each picked pair.
        let weights: Vec<f64> = picked
            .iter()
            .map(|&(v, l)| {
                let cos_l = (material.lights[l][0] as f64).cos().max(1e-6);
                let cos_v = (material.views[v][0] as f64).cos().max(0.0);
                omega[v] * cos_v / if cosine { cos_l } else { 1.0 }
            })
            .collect();
        // One state's RGB at every picked pair of a block's texels:
        // `rgb[i * n_picked + p]`, through the channels' sums in `dots`.
        let decode = |state: &[Factors; 3],
                      block: std::ops::Range<usize>,
                      dots: &mut [Vec<f32>; 3],
                      rgb: &mut Vec<[f64; 3]>| {
            let len = block.len() * n_picked;
            for (f, d) in state.iter().zip(dots.iter_mut()) {
                d.resize(len, 0.0);
                f.dots(n_picked, block.clone(), d);
            }
            rgb.clear();
            rgb.extend((0..len).map(|x| {
                let c = [dots[0][x] as f64, dots[1][x] as f64, dots[2][x] as f64];
                let rgb = if model == 11 {
                    btf_core::colour::decode_model11(c)
                } else {
                    c
                };
                rgb.map(|x| if x.is_finite() { x.max(0.0) } else { 0.0 })
            }));
        };
        let blocks: Vec<std::ops::Range<usize>> = (0..texels)
            .step_by(BLOCK_TEXELS)
            .map(|s| s..(s + BLOCK_TEXELS).min(texels))
            .collect();
        let per_texel: Vec<([f32; 2], [f32; 4])> = blocks
            .into_par_iter()
            .flat_map_iter(|block| {
                let mut dots: [Vec<f32>; 3] = Default::default();
                let (mut initial, mut rgb) = (Vec::new(), Vec::new());
                let mut samples: Vec<Vec<(f64, [f64; 3])>> = vec![Vec::new(); block.len()];
                // The chroma from every state's samples.
                for (s, state) in factors.iter().enumerate() {
                    let out = if s == 0 { &mut initial } else { &mut rgb };
                    decode(state, block.clone(), &mut dots, out);
                    for (i, texel) in samples.iter_mut().enumerate() {
                        for &c in &out[i * n_picked..(i + 1) * n_picked] {
                            let [y, u, v] = rgb_to_yuv(c);
                            if y > 1e-9 {
                                texel.push(((u * u + v * v).sqrt() / y, [y, u, v]));
                            }
                        }
                    }
                }
                // The albedos from the initial state's.
                let n = lights.len().max(1) as f64;
                let texels: Vec<_> = samples
                    .into_iter()
                    .enumerate()
                    .map(|(i, mut samples)| {
                        let chroma = dye_chroma(&mut samples);
                        let mut dyed = [0.0f64; 3];
                        let mut white = 0.0f64;
                        let rgb = &initial[i * n_picked..(i + 1) * n_picked];
                        for (&rgb, &weight) in rgb.iter().zip(weights.iter()) {
                            let w = white_part(rgb, chroma);
                            (0..3).for_each(|c| dyed[c] += weight * (rgb[c] - w));
                            white += weight * w;
                        }
                        (
                            chroma,
                            [
                                (dyed[0] / n) as f32,
                                (dyed[1] / n) as f32,
                                (dyed[2] / n) as f32,
                                (white / n) as f32,
                            ],
                        )
                    })
                    .collect();
                texels
            })
            .collect();
        Ok(Self {
            width,
            height,
            chroma: per_texel.iter().map(|p| p.0).collect(),
            albedo: per_texel.iter().map(|p| p.1).collect(),
        })
    }

    /// The material's measured dye albedo: the mean over texels of the dyed part's.
    pub fn measured(&self) -> [f64; 3] {
        let n = self.albedo.len().max(1) as f64;
        std::array::from_fn(|c| self.albedo.iter().map(|a| a[c] as f64).sum::<f64>() / n)
    }

    /// The mean albedo of the white part.
    pub fn white(&self) -> f64 {
        let n = self.albedo.len().max(1) as f64;
        self.albedo.iter().map(|a| a[3] as f64).sum::<f64>() / n
    }

    /// The mean albedo of the whole reflectance (dyed plus white).
    pub fn total(&self) -> [f64; 3] {
        let w = self.white();
        self.measured().map(|a| a + w)
    }

    /// The factors on the dyed part that take the measured albedo to `target`, the same for
    /// every texel (`target / measured`; 1 in a channel the dye does not reflect). Check
    /// the target with [`DyeMap::factors`] first.
    pub fn uniform_factors(&self, target: [f64; 3]) -> [f64; 3] {
        let measured = self.measured();
        std::array::from_fn(|c| {
            if measured[c] > 0.0 {
                target[c] / measured[c]
            } else {
                1.0
            }
        })
    }

    /// The per-channel factors that take the measured albedo to `target` (linear RGB), one
    /// per texel (the same for every texel under [`Response::Linear`] without a mask; a mask
    /// weight `m` makes a texel's `1 + m (k - 1)`); refused where the target is not an albedo
    /// or would make a texel reflect more light than it receives.
    pub fn factors(
        &self,
        target: [f64; 3],
        response: Response,
        mask: Option<&[f32]>,
    ) -> Result<Vec<[f64; 3]>, RecolourError> {
        let unreachable = |message: String| RecolourError::Unreachable {
            target: describe(target),
            message,
        };
        if let Some(c) = (0..3).find(|&c| !(0.0..=1.0).contains(&target[c])) {
            return Err(unreachable(format!(
                "channel {} is {:.4}; an albedo lies in [0, 1]",
                ["r", "g", "b"][c],
                target[c]
            )));
        }
        let measured = self.measured();
        if let Some(c) = (0..3).find(|&c| !(measured[c] > 0.0) && target[c] > 0.0) {
            return Err(unreachable(format!(
                "the material's dye reflects nothing in channel {}: no factor reaches {:.4}",
                ["r", "g", "b"][c],
                target[c]
            )));
        }
        let k = self.uniform_factors(target);
        let mut per_texel: Vec<[f64; 3]> = match response {
            Response::Linear => vec![k; self.albedo.len()],
            Response::KubelkaMunk => {
                let scale: [f64; 3] = std::array::from_fn(|c| km_scale(&self.albedo, c, target[c]));
                self.albedo
                    .iter()
                    .map(|a| {
                        std::array::from_fn(|c| {
                            let r = a[c] as f64;
                            if r > 0.0 {
                                km_reflectance(scale[c] * km_absorption(r)) / r
                            } else {
                                k[c]
                            }
                        })
                    })
                    .collect()
            }
        };
        if let Some(mask) = mask {
            for (k, &m) in per_texel.iter_mut().zip(mask) {
                let m = m.clamp(0.0, 1.0) as f64;
                *k = k.map(|k| 1.0 + m * (k - 1.0));
            }
        }
        // Energy: no texel may reflect more than it receives in any channel.
        let mut worst = (0.0f64, 0usize, 0usize);
        for (t, (a, k)) in self.albedo.iter().zip(&per_texel).enumerate() {
            for c in 0..3 {
                let total = a[3] as f64 + k[c] * a[c] as f64;
                if total > worst.0 {
                    worst = (total, t, c);
                }
            }
        }
        if worst.0 > 1.0 {
            let (total, t, c) = worst;
            let a = self.albedo[t];
            let reach = measured[c] * (1.0 - a[3] as f64) / (a[c] as f64).max(1e-12);
            return Err(unreachable(format!(
                "texel ({}, {}) would reflect {total:.3} of the light in channel {} (more than 1); \
                 the brightest reachable target there is {reach:.4}",
                t % self.width,
                t / self.width,
                ["r", "g", "b"][c]
            )));
        }
        Ok(per_texel)
    }
}

impl DyeMap {
    /// The header entry and tensors (`dye.chroma`, `dye.albedo`) that store this map.
    pub fn tensors(
        &self,
    ) -> (
        crate::format::DyeHeader,
        Vec<(String, crate::format::Tensor)>,
    ) {
        use crate::format::Tensor;
        let (w, h) = (self.width, self.height);
        let chroma: Vec<f32> = self.chroma.iter().flatten().copied().collect();
        let albedo: Vec<f32> = self.albedo.iter().flatten().copied().collect();
        (
            crate::format::DyeHeader {
                measured_albedo: self.measured(),
                white_albedo: self.white(),
            },
            vec![
                ("dye.chroma".into(), Tensor::f32(vec![h, w, 2], &chroma)),
                ("dye.albedo".into(), Tensor::f32(vec![h, w, 4], &albedo)),
            ],
        )
    }
}

/// The luminance-weighted mean chroma of the most saturated [`TOP_SHARE`] of `samples`
/// (saturation, YUV); `(0, 0)` when even those are grey.
fn dye_chroma(samples: &mut [(f64, [f64; 3])]) -> [f32; 2] {
    if samples.is_empty() {
        return [0.0; 2];
    }
    let top = ((samples.len() as f64 * TOP_SHARE).ceil() as usize).clamp(1, samples.len());
    // The `top` most saturated first (in no particular order): a selection, not a sort.
    samples.select_nth_unstable_by(top - 1, |a, b| b.0.total_cmp(&a.0));
    let (mut y, mut u, mut v) = (0.0, 0.0, 0.0);
    for (_, s) in &samples[..top] {
        y += s[0];
        u += s[1];
        v += s[2];
    }
    if !(y > 0.0) || (u * u + v * v).sqrt() / y < MIN_SATURATION {
        return [0.0; 2];
    }
    [(u / y) as f32, (v / y) as f32]
}

/// Kubelka-Munk absorption over scattering of an optically thick layer of reflectance `r`.
fn km_absorption(r: f64) -> f64 {
    let r = r.clamp(1e-9, 1.0);
    (1.0 - r).powi(2) / (2.0 * r)
}

/// The reflectance of an optically thick layer of absorption over scattering `q`.
fn km_reflectance(q: f64) -> f64 {
    1.0 + q - (q * q + 2.0 * q).sqrt()
}

/// The factor on every texel's `K/S` in channel `c` that makes the mean reflectance
/// `target` (bisection on the logarithm: the mean falls monotonically with the factor).
fn km_scale(albedo: &[[f32; 4]], c: usize, target: f64) -> f64 {
    let mean = |s: f64| {
        albedo
            .iter()
            .map(|a| {
                let r = a[c] as f64;
                if r > 0.0 {
                    km_reflectance(s * km_absorption(r))
                } else {
                    0.0
                }
            })
            .sum::<f64>()
            / albedo.len().max(1) as f64
    };
    let (mut lo, mut hi) = (-30.0f64, 30.0f64);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if mean(mid.exp()) > target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    (0.5 * (lo + hi)).exp()
}

/// sRGB transfer of one linear channel.
fn srgb_encode(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

fn srgb_decode(x: f64) -> f64 {
    if x <= 0.040_45 {
        x / 12.92
    } else {
        ((x + 0.055) / 1.055).powf(2.4)
    }
}

/// A linear RGB colour as sRGB `#rrggbb` (clamped to the sRGB gamut's [0, 1]).
pub fn hex(linear: [f64; 3]) -> String {
    let b = linear.map(|c| (srgb_encode(c) * 255.0).round() as u8);
    format!("#{:02x}{:02x}{:02x}", b[0], b[1], b[2])
}

/// A colour as reports write it: `#rrggbb (linear r, g, b)`.
pub fn describe(linear: [f64; 3]) -> String {
    format!(
        "{} (linear {:.6}, {:.6}, {:.6})",
        hex(linear),
        linear[0],
        linear[1],
        linear[2]
    )
}

/// Parses a target colour: sRGB `#rrggbb`, or linear RGB `r,g,b` (three numbers).
pub fn parse_colour(text: &str) -> Result<[f64; 3], RecolourError> {
    let bad = |message: &str| RecolourError::Colour {
        given: text.to_owned(),
        message: message.to_owned(),
    };
    let s = text.trim();
    if let Some(hexits) = s.strip_prefix('#') {
        if hexits.len() != 6 || !hexits.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(bad("expected sRGB #rrggbb (six hexadecimal digits)"));
        }
        let byte = |i: usize| u8::from_str_radix(&hexits[i..i + 2], 16).unwrap_or(0);
        return Ok([0, 2, 4].map(|i| srgb_decode(byte(i) as f64 / 255.0)));
    }
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(bad(
            "expected sRGB #rrggbb or linear RGB as three numbers r,g,b",
        ));
    }
    let mut out = [0.0; 3];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| bad("expected three finite numbers r,g,b"))?;
    }
    Ok(out)
}

/// The dye chroma `(U / Y, V / Y)` of a linear RGB colour.
pub fn chroma_of(rgb: [f64; 3]) -> [f32; 2] {
    let [y, u, v] = rgb_to_yuv(rgb);
    if y > 0.0 {
        [(u / y) as f32, (v / y) as f32]
    } else {
        [0.0; 2]
    }
}

impl Material {
    /// [`Material::measured_rgb`] with the recolour the file stores applied, as every
    /// renderer applies it (`recolour::edit_rgb`, the factors weighted by the mask): what the
    /// material looks like. The dye must be loaded (`Subset::dye`) when the file holds a
    /// recolour; `None` when it is not or the colour model is unknown.
    pub fn rgb_at(
        &self,
        state: &LoadedState,
        blend: &btf_core::dfmf::Blend,
        texel: usize,
    ) -> Option<[f64; 3]> {
        let rgb = self.measured_rgb(state, blend, texel)?;
        let Some(r) = &self.header.recolour else {
            return Some(rgb);
        };
        let dye = self.dye.as_ref()?;
        let m = self.recolour_mask.as_ref().map_or(1.0, |m| m[texel] as f64);
        // Unedited where the mask is 0, as the renderers leave it.
        if !(m > 0.0) {
            return Some(rgb);
        }
        let k = dye.uniform_factors(r.to).map(|k| 1.0 + m * (k - 1.0));
        Some(edit_rgb(rgb, dye.chroma[texel], k))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_blocked_sums_are_the_scalar_sums_bit_for_bit() {
        // Values of mixed signs and magnitudes (and zeros of both signs), where any other
        // order of the additions rounds differently.
        let (picked, k, texels) = (37, 11, 5);
        let value = |i: usize| {
            let x = ((i * 2654435761) % 1000) as f32 / 37.0 - 13.0;
            match i % 17 {
                0 => 0.0,
                1 => -0.0,
                _ => x * 10f32.powi((i % 7) as i32 - 3),
            }
        };
        let abrdf: Vec<f32> = (0..picked * k).map(value).collect();
        let texture: Vec<f32> = (0..texels * k).map(|i| value(i + 5000)).collect();
        let f = Factors {
            k,
            abrdf: abrdf.clone(),
            texture: texture.clone(),
        };
        let mut out = vec![1.0; 3 * picked];
        f.dots(picked, 1..4, &mut out);
        for (i, t) in (1..4).enumerate() {
            for p in 0..picked {
                let scalar: f32 = (0..k)
                    .map(|c| abrdf[c * picked + p] * texture[t * k + c])
                    .sum();
                assert_eq!(
                    out[i * picked + p].to_bits(),
                    scalar.to_bits(),
                    "texel {t} row {p}"
                );
            }
        }
    }

    #[test]
    fn the_split_recovers_white_and_dye() {
        let dye = [0.6, 0.08, 0.12];
        let chroma = chroma_of(dye);
        for (w, d) in [(0.0, 1.0), (0.05, 0.3), (0.2, 0.01), (0.0, 0.0)] {
            let rgb = dye.map(|a| w + d * a);
            let got = white_part(rgb, chroma);
            assert!((got - w).abs() < 1e-6, "white {w}, dyed {d}: {got}");
            // Recolouring to blue moves the dyed part only (to the 1e-5 to which the Bonn
            // YUV -> RGB coefficients invert BT.601's).
            let k = [0.1, 0.5, 2.0];
            let edited = edit_rgb(rgb, chroma, k);
            for c in 0..3 {
                let want = w + k[c] * d * dye[c];
                assert!(
                    (edited[c] - want).abs() < 1e-4 * (want + 1e-3),
                    "{edited:?}"
                );
            }
        }
        // k = 1 is the identity.
        let rgb = [0.3, 0.1, 0.12];
        let same = edit_rgb(rgb, chroma, [1.0; 3]);
        assert!(
            (0..3).all(|c| (same[c] - rgb[c]).abs() < 1e-5 * rgb[c]),
            "{same:?}"
        );
        // A grey texel (no chroma) scales as a whole.
        assert_eq!(white_part([0.2, 0.2, 0.2], [0.0, 0.0]), 0.0);
    }

    #[test]
    fn colours_parse_and_print() {
        assert_eq!(parse_colour("#ffffff").unwrap(), [1.0; 3]);
        let navy = parse_colour("#1f2a44").unwrap();
        assert_eq!(hex(navy), "#1f2a44");
        assert_eq!(parse_colour(" 0.1, 0.2,0.3 ").unwrap(), [0.1, 0.2, 0.3]);
        for bad in ["#12345", "#gg0000", "1,2", "a,b,c", "nan,0,0", ""] {
            assert!(parse_colour(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn kubelka_munk_round_trips_and_matches_the_mean() {
        for r in [0.01, 0.1, 0.5, 0.9] {
            assert!((km_reflectance(km_absorption(r)) - r).abs() < 1e-9);
        }
        let albedo = vec![[0.2, 0.05, 0.1, 0.0], [0.4, 0.07, 0.14, 0.0]];
        let s = km_scale(&albedo, 1, 0.5);
        let mean = albedo
            .iter()
            .map(|a| km_reflectance(s * km_absorption(a[1] as f64)))
            .sum::<f64>()
            / 2.0;
        assert!((mean - 0.5).abs() < 1e-6, "{mean}");
    }

    #[test]
    fn targets_beyond_an_albedo_are_refused() {
        let map = DyeMap {
            width: 2,
            height: 1,
            chroma: vec![chroma_of([0.5, 0.1, 0.1]); 2],
            albedo: vec![[0.3, 0.05, 0.05, 0.05], [0.5, 0.08, 0.08, 0.05]],
        };
        let m = map.measured();
        assert_eq!(map.factors(m, Response::Linear, None).unwrap()[0], [1.0; 3]);
        let e = map
            .factors([1.2, 0.1, 0.1], Response::Linear, None)
            .unwrap_err();
        assert!(e.to_string().contains("[0, 1]"), "{e}");
        // 0.9 in g: the brighter texel's dyed part 0.08 x 0.9 / 0.065 + 0.05 > 1.
        let e = map
            .factors([0.4, 0.9, 0.1], Response::Linear, None)
            .unwrap_err();
        assert!(e.to_string().contains("texel (1, 0)"), "{e}");
        assert!(
            map.factors([0.4, 0.5, 0.1], Response::KubelkaMunk, None)
                .is_ok()
        );
        // Masked off where it would overflow: reachable.
        assert!(
            map.factors([0.4, 0.9, 0.1], Response::Linear, Some(&[1.0, 0.0]))
                .is_ok()
        );
    }

    #[test]
    fn solid_angles_sum_to_the_hemisphere() {
        let dirs: Vec<[f32; 2]> = btf_core::AngularGrid::ubo151()
            .directions()
            .iter()
            .map(|d| [d.theta_rad as f32, d.phi_rad as f32])
            .collect();
        let sum: f64 = solid_angles(&dirs).iter().sum();
        assert!((sum - 2.0 * std::f64::consts::PI).abs() < 1e-6, "{sum}");
    }
}
