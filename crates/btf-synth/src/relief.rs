//! The sample's relief: an analytic height field `z = h(x, y)` over the physical sample, so
//! that the synthetic capture has the parallax, tilt and self-occlusion of a real pile
//! fabric that is millimetres thick (`[synthetic.relief]`).
//!
//! Two shapes, both smooth with exact gradients:
//!
//! * `waves`: `h = A sum_k w_k cos(k_k . (x, y) + phi_k)`, six plane waves with seeded
//!   directions, phases and wavelengths in `[0.75, 1.25] * scale_mm`, weights summing to 1,
//!   so `|h| <= A`;
//! * `ridge`: `h = A exp(-(x / scale_mm)^2)`, one ridge along y through the centre, whose
//!   far side is hidden from grazing cameras on the near side.
//!
//! The fibre layer follows the surface: its local frame has the surface normal as +z and
//! the sample's +x projected onto the tangent plane as +x, and the material is evaluated with
//! the directions expressed in that frame. A ray from the camera is marched against the
//! analytic field and refined by bisection; the light reaches the hit point unless the
//! field blocks the straight line to the LED (also marched), which is the relief's cast
//! shadow. Rays that meet the side of the sample, below its surface, see the background.
//!
//! This is written independently of the resampler's treatment of height maps (which only
//! sees the sampled map the capture writes), so that the simulator stays a check of it.

use crate::noise;
use btf_capture::HeightMap;
use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// Shape of the relief.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReliefShape {
    /// A sum of seeded plane waves.
    Waves,
    /// One ridge along y through the centre.
    Ridge,
}

/// The `[synthetic.relief]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReliefSettings {
    /// The shape.
    pub shape: ReliefShape,
    /// Largest height above (and for waves below) the sample plane, mm.
    pub amplitude_mm: f64,
    /// Wavelength of the waves, or half-width of the ridge, mm.
    pub scale_mm: f64,
    /// Samples (W, H) of the height map written into the capture, over the physical sample.
    #[serde(default = "default_map_resolution")]
    pub map_resolution: [u32; 2],
}

fn default_map_resolution() -> [u32; 2] {
    [128, 128]
}

/// Largest amplitude a config may ask for, mm.
pub const MAX_AMPLITUDE_MM: f64 = 10.0;

impl ReliefSettings {
    /// Checks the values; errors are (field under `synthetic.relief`, message).
    pub fn check(&self) -> Result<(), (String, String)> {
        let f = |name: &str| format!("synthetic.relief.{name}");
        if !(self.amplitude_mm.is_finite() && (0.0..=MAX_AMPLITUDE_MM).contains(&self.amplitude_mm))
        {
            return Err((
                f("amplitude_mm"),
                format!(
                    "{} must lie in [0, {MAX_AMPLITUDE_MM}] mm",
                    self.amplitude_mm
                ),
            ));
        }
        if !(self.scale_mm.is_finite() && self.scale_mm > 0.0) {
            return Err((
                f("scale_mm"),
                format!("{} must be a positive length in mm", self.scale_mm),
            ));
        }
        if self
            .map_resolution
            .iter()
            .any(|&r| !(2..=btf_capture::height::MAX_SIDE).contains(&r))
        {
            return Err((
                f("map_resolution"),
                format!(
                    "{:?} must be between 2 and {} samples per side",
                    self.map_resolution,
                    btf_capture::height::MAX_SIDE
                ),
            ));
        }
        Ok(())
    }
}

/// One plane wave: wave vector (rad/mm), phase, weight.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Wave {
    k: DVec2,
    phase: f64,
    weight: f64,
}

/// The analytic height field.
#[derive(Clone, Debug, PartialEq)]
pub struct Relief {
    shape: ReliefShape,
    amplitude: f64,
    scale: f64,
    waves: Vec<Wave>,
}

const N_WAVES: usize = 6;

impl Relief {
    /// The relief of `settings`, seeded by the material's seed.
    pub fn new(settings: &ReliefSettings, seed: u64) -> Self {
        let u = |k: usize, tag: i64| noise::unit(noise::hash(seed ^ 0x7e11_ef00, &[k as i64, tag]));
        let waves = (0..N_WAVES)
            .map(|k| {
                let angle = TAU * u(k, 0);
                let wavelength = settings.scale_mm * (0.75 + 0.5 * u(k, 1));
                Wave {
                    k: DVec2::new(angle.cos(), angle.sin()) * (TAU / wavelength),
                    phase: TAU * u(k, 2),
                    weight: 1.0 / N_WAVES as f64,
                }
            })
            .collect();
        Self {
            shape: settings.shape,
            amplitude: settings.amplitude_mm,
            scale: settings.scale_mm,
            waves,
        }
    }

    /// The height at (x, y), mm.
    pub fn height(&self, x: f64, y: f64) -> f64 {
        match self.shape {
            ReliefShape::Waves => {
                self.amplitude
                    * self
                        .waves
                        .iter()
                        .map(|w| w.weight * (w.k.x * x + w.k.y * y + w.phase).cos())
                        .sum::<f64>()
            }
            ReliefShape::Ridge => self.amplitude * (-(x / self.scale).powi(2)).exp(),
        }
    }

    /// The gradient (dh/dx, dh/dy) at (x, y).
    pub fn gradient(&self, x: f64, y: f64) -> DVec2 {
        match self.shape {
            ReliefShape::Waves => self.waves.iter().fold(DVec2::ZERO, |g, w| {
                g - w.k * (self.amplitude * w.weight * (w.k.x * x + w.k.y * y + w.phase).sin())
            }),
            ReliefShape::Ridge => DVec2::new(
                -2.0 * x / (self.scale * self.scale) * self.height(x, y),
                0.0,
            ),
        }
    }

    /// The unit surface normal at (x, y).
    pub fn normal(&self, x: f64, y: f64) -> DVec3 {
        let g = self.gradient(x, y);
        DVec3::new(-g.x, -g.y, 1.0).normalize()
    }

    /// Bounds (lowest, highest) of the field, mm.
    fn bounds(&self) -> (f64, f64) {
        match self.shape {
            ReliefShape::Waves => (-self.amplitude, self.amplitude),
            ReliefShape::Ridge => (0.0, self.amplitude),
        }
    }

    /// Step along a ray with horizontal speed `horizontal` (per unit t) so that the march
    /// moves at most a sixteenth of the relief's scale between samples.
    fn step(&self, horizontal: f64) -> f64 {
        self.scale / 16.0 / horizontal.max(1e-12)
    }

    /// The first point where the ray `origin + t dir` (going down) meets the surface over
    /// the region |x| <= half[0], |y| <= half[1]; `None` when it misses the sample or meets
    /// its side.
    pub fn intersect(&self, origin: DVec3, dir: DVec3, half: [f64; 2]) -> Option<DVec3> {
        if dir.z >= 0.0 {
            return None;
        }
        let (lo, hi) = self.bounds();
        let inside = |p: DVec3| p.x.abs() <= half[0] && p.y.abs() <= half[1];
        // Above the surface is positive; off the sample there is no surface.
        let above = |t: f64| {
            let p = origin + dir * t;
            if inside(p) {
                p.z - self.height(p.x, p.y)
            } else {
                f64::INFINITY
            }
        };
        let mut t_top = ((hi - origin.z) / dir.z).max(0.0);
        let mut t_bottom = (lo - origin.z) / dir.z;
        // Clip to the slab over the sample: off it there is no surface.
        for (o, d, h) in [(origin.x, dir.x, half[0]), (origin.y, dir.y, half[1])] {
            if d == 0.0 {
                if o.abs() > h {
                    return None;
                }
            } else {
                let (a, b) = ((-h - o) / d, (h - o) / d);
                t_top = t_top.max(a.min(b));
                t_bottom = t_bottom.min(a.max(b));
            }
        }
        if t_bottom < t_top {
            return None;
        }
        let dt = self.step(dir.truncate().length());
        let n = (((t_bottom - t_top) / dt).ceil() as usize).max(1);
        let (mut t_prev, mut f_prev) = (t_top, above(t_top));
        if f_prev == 0.0 {
            return Some(origin + dir * t_top);
        }
        if f_prev < 0.0 {
            // Entering the slab below the surface: through the sample's side.
            return None;
        }
        for s in 1..=n {
            let t = (t_top + s as f64 * dt).min(t_bottom);
            let f = above(t);
            if f <= 0.0 {
                // The surface lies between t_prev (above) and t (below or on it): refine by
                // regula falsi with the Illinois modification, which converges superlinearly
                // on a smooth bracket.
                let (mut a, mut fa, mut b, mut fb) = (t_prev, f_prev, t, f);
                let mut side = 0;
                for _ in 0..60 {
                    let m = if fa.is_finite() && fb.is_finite() && fa != fb {
                        (a * fb - b * fa) / (fb - fa)
                    } else {
                        0.5 * (a + b)
                    };
                    let fm = above(m);
                    if fm.abs() < 1e-10 || (b - a).abs() < 1e-12 {
                        a = m;
                        b = m;
                        break;
                    }
                    if fm > 0.0 {
                        (a, fa) = (m, fm);
                        if side == 1 {
                            fb *= 0.5;
                        }
                        side = 1;
                    } else {
                        (b, fb) = (m, fm);
                        if side == -1 {
                            fa *= 0.5;
                        }
                        side = -1;
                    }
                }
                let p = origin + dir * (0.5 * (a + b));
                // The bracket closed on the sample's side wall, not on its surface.
                if (p.z - self.height(p.x, p.y)).abs() > 1e-6 {
                    return None;
                }
                return Some(p);
            }
            (t_prev, f_prev) = (t, f);
        }
        None
    }

    /// Whether the straight line from the surface point `p` to `target` (above the
    /// relief) passes below the surface anywhere over the region.
    pub fn blocked(&self, p: DVec3, target: DVec3, half: [f64; 2]) -> bool {
        let (_, hi) = self.bounds();
        let d = target - p;
        let len = d.length();
        let dir = d / len;
        if dir.z <= 0.0 {
            return true;
        }
        let t_end = ((hi - p.z) / dir.z).min(len);
        let dt = self.step(dir.truncate().length());
        let mut t = dt * 0.25;
        while t < t_end {
            let q = p + dir * t;
            if q.x.abs() <= half[0] && q.y.abs() <= half[1] && q.z < self.height(q.x, q.y) - 1e-9 {
                return true;
            }
            t += dt;
        }
        false
    }

    /// The height map a structured-light scan would give: the field sampled at the centres
    /// of a `resolution` grid over `extent_mm` (the physical sample).
    pub fn sample_map(&self, extent_mm: [f64; 2], resolution: [u32; 2]) -> HeightMap {
        let [w, h] = resolution.map(|r| r as usize);
        let mut map = HeightMap::flat(extent_mm, [w, h]);
        for j in 0..h {
            for i in 0..w {
                let x = ((i as f64 + 0.5) / w as f64 - 0.5) * extent_mm[0];
                let y = ((j as f64 + 0.5) / h as f64 - 0.5) * extent_mm[1];
                map.heights_mm[j * w + i] = self.height(x, y) as f32;
            }
        }
        map
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn relief(shape: ReliefShape) -> Relief {
        Relief::new(
            &ReliefSettings {
                shape,
                amplitude_mm: 1.5,
                scale_mm: 8.0,
                map_resolution: [64, 64],
            },
            7,
        )
    }

    #[test]
    fn gradient_matches_finite_differences_and_heights_stay_in_bounds() {
        for shape in [ReliefShape::Waves, ReliefShape::Ridge] {
            let r = relief(shape);
            let (lo, hi) = r.bounds();
            for (x, y) in [(0.3, -1.2), (4.0, 2.5), (-7.0, 9.0)] {
                let e = 1e-5;
                let fd = DVec2::new(
                    (r.height(x + e, y) - r.height(x - e, y)) / (2.0 * e),
                    (r.height(x, y + e) - r.height(x, y - e)) / (2.0 * e),
                );
                assert!((fd - r.gradient(x, y)).length() < 1e-6, "{shape:?}");
                let h = r.height(x, y);
                assert!(h >= lo - 1e-12 && h <= hi + 1e-12);
            }
        }
    }

    #[test]
    fn rays_hit_the_surface_and_the_ridge_shadows_its_far_side() {
        let r = relief(ReliefShape::Ridge);
        let half = [14.0, 14.0];
        // Straight down onto the crest.
        let hit = r
            .intersect(DVec3::new(0.0, 0.0, 100.0), -DVec3::Z, half)
            .unwrap();
        assert!((hit.z - 1.5).abs() < 1e-6, "{hit}");
        // A grazing ray from -x meets the ridge's near side before reaching x = 3.
        let origin = DVec3::new(-100.0, 0.0, 5.0);
        let target_foot = DVec3::new(3.0, 0.0, r.height(3.0, 0.0));
        let dir = (target_foot - origin).normalize();
        let hit = r.intersect(origin, dir, half).unwrap();
        assert!(hit.x < 0.0, "the near side is hit first: {hit}");
        // A light low on the -x side: the far foot is shadowed, the near foot is lit.
        let led = DVec3::new(-200.0, 0.0, 10.0);
        assert!(r.blocked(target_foot, led, half));
        let near_foot = DVec3::new(-6.0, 0.0, r.height(-6.0, 0.0));
        assert!(!r.blocked(near_foot, led, half));
        // A ray that passes beside the sample misses it.
        assert!(
            r.intersect(DVec3::new(20.0, 0.0, 50.0), -DVec3::Z, half)
                .is_none()
        );
    }
}
