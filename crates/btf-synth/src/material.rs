//! The analytic micro-fibre material: the ground truth every stage is measured against.
//!
//! # The model
//!
//! Directions are unit vectors in the sample frame (+z the normal, +x the dominant fibre
//! direction), pointing away from the surface: `wi` towards the light, `wo` towards the
//! viewer, with `mu_i = wi.z`, `mu_o = wo.z`. The value returned is
//! `rho = L / E = mu_i * f(wi, wo)`, radiance over the irradiance of a surface facing the
//! light (so it contains `cos(theta_light)`, as the DFMF cosine flag 1 says), and zero when
//! either direction is at or below the horizon.
//!
//! Each texel is a layer of fibres of optical thickness `tau` over a Lambertian base. The
//! fibres are SGGX microflakes in their fibre-like form (Heitz, Dupuy, Crassin and
//! Dachsbacher 2015) around the local fibre tangent `t`, with roughness `alpha`:
//!
//! * `S = I - (1 - alpha^2) t t^T`, projected area `sigma(w) = sqrt(w^T S w)
//!   = sqrt(1 - (1 - alpha^2) (w . t)^2)`, which is small along the fibre and 1 across it;
//! * `D(m) = 1 / (pi alpha (m^T S^-1 m)^2)` with `m^T S^-1 m = 1 + (1/alpha^2 - 1) (m . t)^2`:
//!   flake normals lie across the fibre, so the highlight is a band around the fibre axis.
//!
//! With `K = sigma(wi) / mu_i + sigma(wo) / mu_o` (the optical path in and out per unit
//! depth), single scattering in the layer (specular flakes with phase function
//! `D(h) / (4 sigma(wi))`, `h = normalize(wi + wo)`) integrated over depth, plus the base
//! seen through it, plus a sheen, give the BRDF
//!
//! ```text
//! f = a_f D(h) (1 - exp(-tau K)) / (4 (sigma_i mu_o + sigma_o mu_i))   fibre lobe
//!   + (a_d / pi) exp(-tau K)                                           base, shadowed and masked
//!   + k_s c_s D_s(h) / (4 (mu_i + mu_o - mu_i mu_o))                    sheen
//! ```
//!
//! The `exp(-tau K)` factor is the self-shadowing and masking: fibres that lean towards the
//! light present a small projected area `sigma(wi)` and let more light down to the base, so
//! brushing along, against and across the pile look different. The sheen is the inverted-sine
//! ("Charlie") distribution `D_s(h) = (2 + 1/r) sin(theta_h)^(1/r) / (2 pi)` of Estevez and
//! Kulla (2017), with the shadowing-free velvet denominator of Ashikhmin, Premoze and
//! Shirley (2000); it brightens grazing configurations, the velvet rim.
//!
//! `f` is symmetric in `wi` and `wo` (Helmholtz reciprocity: every term is). `rho = mu_i f`
//! stays finite as both directions approach the horizon: the fibre lobe is bounded by
//! `a_f D / (4 sigma_o)` and the sheen by `k_s c_s D_s / 4`. When `wi` and `wo` are exactly
//! opposite on the horizon, `h` is undefined (its limit depends on the path of approach) and
//! the normal is used.
//!
//! # Spatial variation
//!
//! Fibres gather in clumps: Worley cells of size `clump_size_mm`, each with its own seeded
//! lean and azimuth jitter and brightness. The fibre colour `a_f` blends two colours by
//! two octaves of value noise over `colour_scale_mm`. In a state with brush angle `beta`
//! and lean `lean`, a clump's fibre tangent leans by `lean + lean_jitter * xi_1` (clamped to
//! [0, 85] deg) towards azimuth `beta + azimuth_jitter * xi_2`, `xi` uniform in [-1, 1]. The
//! jitters do not depend on `beta`, so rotating the brush by `gamma` rotates every texel's
//! fibres by exactly `gamma`: rotating the stroke rotates the look.

use crate::noise;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Appearance parameters shared by all states of a sample.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialParams {
    /// Seed of every noise field.
    pub seed: u64,
    /// Fibre colour where the colour noise is 0 (linear RGB albedo).
    pub fibre_colour_a: [f64; 3],
    /// Fibre colour where the colour noise is 1.
    pub fibre_colour_b: [f64; 3],
    /// Albedo of the base under the pile.
    pub base_albedo: [f64; 3],
    /// Feature size of the colour noise, mm.
    pub colour_scale_mm: f64,
    /// Size of the fibre clumps, mm.
    pub clump_size_mm: f64,
    /// Relative brightness variation between clumps (0.15 = plus or minus 15 %).
    pub clump_brightness: f64,
    /// SGGX roughness `alpha` in (0, 1]: small is a thin, shiny fibre.
    pub fibre_roughness: f64,
    /// Optical thickness `tau` of the pile.
    pub optical_depth: f64,
    /// Sheen weight `k_s`.
    pub sheen_weight: f64,
    /// Sheen roughness `r` in (0, 1].
    pub sheen_roughness: f64,
    /// Sheen colour: 0 is white, 1 the fibre colour.
    pub sheen_tint: f64,
}

pub use btf_core::state::StateKind;

/// One fibre state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FibreState {
    /// Name, used for folders and files.
    pub name: String,
    /// Initial or brushed.
    pub kind: StateKind,
    /// Azimuth the fibres lean towards, degrees from the dominant direction (+x) to +y.
    pub brush_angle_deg: f64,
    /// Mean lean of the fibres from the normal, degrees.
    pub lean_deg: f64,
    /// Lean jitter between clumps, degrees.
    pub lean_jitter_deg: f64,
    /// Azimuth jitter between clumps, degrees (180 for fibres leaning every which way).
    pub azimuth_jitter_deg: f64,
}

/// Largest lean a fibre may have: fibres never lie exactly flat.
pub const MAX_LEAN_DEG: f64 = 85.0;

/// The material: parameters, states and the sample's size.
#[derive(Clone, Debug)]
pub struct FibreMaterial {
    /// Appearance parameters.
    pub params: MaterialParams,
    /// The states, in order.
    pub states: Vec<FibreState>,
    /// A measured BRDF that replaces the analytic model everywhere on the sample (the
    /// parameters then only seed the relief).
    pub measured: Option<std::sync::Arc<crate::measured::MeasuredBrdf>>,
}

impl MaterialParams {
    /// Valid parameters that say nothing: those of a material whose reflectance is
    /// measured ([`FibreMaterial::measured`]), with the seed of its relief.
    pub fn neutral(seed: u64) -> Self {
        Self {
            seed,
            fibre_colour_a: [0.5; 3],
            fibre_colour_b: [0.5; 3],
            base_albedo: [0.5; 3],
            colour_scale_mm: 1.0,
            clump_size_mm: 1.0,
            clump_brightness: 0.0,
            fibre_roughness: 0.5,
            optical_depth: 1.0,
            sheen_weight: 0.0,
            sheen_roughness: 0.5,
            sheen_tint: 0.0,
        }
    }
}

/// What the material looks like at one point in one state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalFibre {
    /// Unit fibre tangent in the sample frame.
    pub tangent: DVec3,
    /// Fibre albedo `a_f`.
    pub fibre_albedo: [f64; 3],
    /// Base albedo `a_d`.
    pub base_albedo: [f64; 3],
}

impl FibreMaterial {
    /// The local fibre at `pos_mm` (sample frame, mm from the centre) in state `state_idx`.
    pub fn local(&self, state_idx: usize, pos_mm: [f64; 2]) -> LocalFibre {
        self.local_in(&self.states[state_idx], pos_mm)
    }

    /// The local fibre at `pos_mm` in a state given by its parameters (one that need not be
    /// among the material's: the truth of a render whose brush direction turns continuously).
    pub fn local_in(&self, s: &FibreState, pos_mm: [f64; 2]) -> LocalFibre {
        self.local_at(s, &self.site(pos_mm))
    }

    /// What the noise fields say at `pos_mm`, in every state (its clump's jitters and the
    /// colour noise): the costly part of [`Self::local_in`], for callers that evaluate one
    /// point in many states.
    pub fn site(&self, pos_mm: [f64; 2]) -> FibreSite {
        let p = &self.params;
        let [cx, cy] = noise::worley_cell(
            p.seed ^ 0xc1u64,
            pos_mm[0] / p.clump_size_mm,
            pos_mm[1] / p.clump_size_mm,
        );
        let xi = |k: i64| 2.0 * noise::unit(noise::hash(p.seed, &[cx, cy, k])) - 1.0;
        let (u, v) = (pos_mm[0] / p.colour_scale_mm, pos_mm[1] / p.colour_scale_mm);
        let colour = (2.0 * noise::value_noise(p.seed ^ 0xa1, u, v)
            + noise::value_noise(p.seed ^ 0xa2, 2.0 * u + 17.5, 2.0 * v - 3.25))
            / 3.0;
        FibreSite {
            xi: [xi(1), xi(2), xi(3)],
            colour,
        }
    }

    /// The local fibre at a [`FibreSite`] in state `s` (the same value as
    /// [`Self::local_in`] at the site's point).
    pub fn local_at(&self, s: &FibreState, site: &FibreSite) -> LocalFibre {
        let p = &self.params;
        let [xi1, xi2, xi3] = site.xi;
        let lean = (s.lean_deg + s.lean_jitter_deg * xi1)
            .clamp(0.0, MAX_LEAN_DEG)
            .to_radians();
        let azimuth = (s.brush_angle_deg + s.azimuth_jitter_deg * xi2).to_radians();
        let tangent = DVec3::new(
            lean.sin() * azimuth.cos(),
            lean.sin() * azimuth.sin(),
            lean.cos(),
        );
        let n = site.colour;
        let brightness = 1.0 + p.clump_brightness * xi3;
        let lerp = |a: f64, b: f64| (a + (b - a) * n) * brightness;
        let fibre_albedo = [0, 1, 2].map(|c| lerp(p.fibre_colour_a[c], p.fibre_colour_b[c]));
        let base_albedo = p.base_albedo.map(|a| a * brightness);
        LocalFibre {
            tangent,
            fibre_albedo,
            base_albedo,
        }
    }

    /// `rho(wi, wo)` in linear RGB at `pos_mm` in state `state_idx`; see the module docs.
    pub fn rho(&self, state_idx: usize, pos_mm: [f64; 2], wi: DVec3, wo: DVec3) -> [f64; 3] {
        let local = self.local(state_idx, pos_mm);
        self.rho_local(&local, wi, wo)
    }

    /// `rho` for an already evaluated local fibre; `wi` and `wo` need not be normalized.
    pub fn rho_local(&self, local: &LocalFibre, wi: DVec3, wo: DVec3) -> [f64; 3] {
        match self.pair(wi, wo) {
            Some(pair) => self.rho_pair(local, &pair),
            None => [0.0; 3],
        }
    }

    /// The part of `rho` that depends on the directions alone, for [`Self::rho_pair`];
    /// `None` where `rho` is zero (a direction below the horizon or of zero length).
    pub fn pair(&self, wi: DVec3, wo: DVec3) -> Option<DirectionPair> {
        let (wi, wo) = (wi.try_normalize()?, wo.try_normalize()?);
        let (mu_i, mu_o) = (wi.z, wo.z);
        if mu_i <= 0.0 || mu_o <= 0.0 {
            return None;
        }
        // wi + wo has z > 0, but for opposite directions at the horizon it is rounding
        // noise with no meaningful direction; the limit there depends on the path of
        // approach, and the normal is the symmetric choice (it keeps reciprocity and
        // rotation invariance exact).
        if let Some(m) = &self.measured {
            return Some(DirectionPair {
                wi,
                wo,
                h: DVec3::Z,
                sheen: 0.0,
                measured: Some(m.rho(wi, wo)),
            });
        }
        let sum = wi + wo;
        let h = if sum.length_squared() < 1e-18 {
            DVec3::Z
        } else {
            sum.normalize()
        };
        let sin_h = (1.0 - h.z * h.z).max(0.0).sqrt();
        let r = self.params.sheen_roughness;
        let d_sheen = (2.0 + 1.0 / r) * sin_h.powf(1.0 / r) / (2.0 * PI);
        let sheen = self.params.sheen_weight * d_sheen / (4.0 * (mu_i + mu_o - mu_i * mu_o));
        Some(DirectionPair {
            wi,
            wo,
            h,
            sheen,
            measured: None,
        })
    }

    /// `rho` for an already evaluated local fibre and direction pair: the same value as
    /// [`Self::rho_local`], cheaper where many fibres share one pair (an area average).
    pub fn rho_pair(&self, local: &LocalFibre, pair: &DirectionPair) -> [f64; 3] {
        let DirectionPair {
            wi,
            wo,
            h,
            sheen,
            measured,
        } = *pair;
        if let Some(rho) = measured {
            return rho;
        }
        let (mu_i, mu_o) = (wi.z, wo.z);
        let p = &self.params;
        let t = local.tangent;
        let alpha = p.fibre_roughness;
        let sigma = |w: DVec3| {
            (1.0 - (1.0 - alpha * alpha) * w.dot(t).powi(2))
                .max(0.0)
                .sqrt()
        };
        let (sigma_i, sigma_o) = (sigma(wi), sigma(wo));
        let ht = h.dot(t);
        let q = 1.0 + (1.0 / (alpha * alpha) - 1.0) * ht * ht;
        let d_fibre = 1.0 / (PI * alpha * q * q);
        let k = sigma_i / mu_i + sigma_o / mu_o;
        let transmit = (-p.optical_depth * k).exp();
        let fibre = d_fibre * (1.0 - transmit) / (4.0 * (sigma_i * mu_o + sigma_o * mu_i));

        let mut out = [0.0; 3];
        for (c, out) in out.iter_mut().enumerate() {
            let a_f = local.fibre_albedo[c];
            let sheen_colour = 1.0 + (a_f - 1.0) * p.sheen_tint;
            let f = a_f * fibre + local.base_albedo[c] / PI * transmit + sheen_colour * sheen;
            *out = mu_i * f;
        }
        out
    }
}

/// The state-independent part of a point's fibre ([`FibreMaterial::site`]): its clump's
/// three jitters in [-1, 1] (lean, azimuth, brightness) and the colour noise in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FibreSite {
    xi: [f64; 3],
    colour: f64,
}

/// The directions of one `rho` evaluation, normalized, with their half vector and sheen
/// term ([`FibreMaterial::pair`]).
#[derive(Clone, Copy, Debug)]
pub struct DirectionPair {
    wi: DVec3,
    wo: DVec3,
    h: DVec3,
    sheen: f64,
    /// A measured material's `rho` (the same at every point of the sample).
    measured: Option<[f64; 3]>,
}

/// Why a material description is unusable.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("field `{field}`: {message}")]
pub struct ParamError {
    /// The field, as a TOML path.
    pub field: String,
    /// What is wrong and what was expected.
    pub message: String,
}

impl FibreMaterial {
    /// Checks every parameter's range; the error names the field.
    pub fn check(&self) -> Result<(), ParamError> {
        let p = &self.params;
        let err = |field: &str, message: String| {
            Err(ParamError {
                field: field.into(),
                message,
            })
        };
        let colours = [
            ("material.fibre_colour_a", p.fibre_colour_a),
            ("material.fibre_colour_b", p.fibre_colour_b),
            ("material.base_albedo", p.base_albedo),
        ];
        for (name, c) in colours {
            if !c.iter().all(|x| x.is_finite() && (0.0..=1.0).contains(x)) {
                return err(name, format!("{c:?}: albedos must lie in [0, 1]"));
            }
        }
        let positive = [
            ("material.colour_scale_mm", p.colour_scale_mm),
            ("material.clump_size_mm", p.clump_size_mm),
        ];
        for (name, x) in positive {
            if !(x.is_finite() && x > 0.0) {
                return err(name, format!("{x} must be positive"));
            }
        }
        let unit_open = [
            ("material.fibre_roughness", p.fibre_roughness),
            ("material.sheen_roughness", p.sheen_roughness),
        ];
        for (name, x) in unit_open {
            if !(x > 0.0 && x <= 1.0) {
                return err(name, format!("{x} must lie in (0, 1]"));
            }
        }
        let non_negative = [
            ("material.optical_depth", p.optical_depth),
            ("material.sheen_weight", p.sheen_weight),
        ];
        for (name, x) in non_negative {
            if !(x.is_finite() && x >= 0.0) {
                return err(name, format!("{x} must be finite and non-negative"));
            }
        }
        if !(0.0..=1.0).contains(&p.sheen_tint) {
            return err(
                "material.sheen_tint",
                format!("{} must lie in [0, 1]", p.sheen_tint),
            );
        }
        if !(0.0..1.0).contains(&p.clump_brightness) {
            return err(
                "material.clump_brightness",
                format!("{} must lie in [0, 1)", p.clump_brightness),
            );
        }
        if self.states.is_empty() {
            return err("states", "needs at least one state".into());
        }
        for (i, s) in self.states.iter().enumerate() {
            let f = |name: &str| format!("states[{i}].{name}");
            if s.name.is_empty()
                || !s
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
            {
                return err(
                    &f("name"),
                    format!(
                        "'{}' must be non-empty ASCII letters, digits, - or _",
                        s.name
                    ),
                );
            }
            if self.states[..i].iter().any(|o| o.name == s.name) {
                return err(&f("name"), format!("'{}' is used twice", s.name));
            }
            if !(0.0..=MAX_LEAN_DEG).contains(&s.lean_deg) {
                return err(
                    &f("lean_deg"),
                    format!("{} must lie in [0, {MAX_LEAN_DEG}]", s.lean_deg),
                );
            }
            for (name, x) in [
                ("brush_angle_deg", s.brush_angle_deg),
                ("lean_jitter_deg", s.lean_jitter_deg),
                ("azimuth_jitter_deg", s.azimuth_jitter_deg),
            ] {
                if !x.is_finite() {
                    return err(&f(name), format!("{x} must be finite"));
                }
            }
        }
        if self
            .states
            .iter()
            .filter(|s| s.kind == StateKind::Initial)
            .count()
            > 1
        {
            return err(
                "states",
                "at most one state may be of kind \"initial\"".into(),
            );
        }
        Ok(())
    }
}
