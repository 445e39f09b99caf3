//! The painted direction texture and the brush.
//!
//! Each texel holds (du, dv, s): the unit direction in uv the fibres were brushed towards, and
//! the strength s in [0, 1] (0: the initial state, 1: fully brushed); together the vector
//! `v = s (du, dv)`, which is what the renderer's bilinear read blends.
//!
//! A stroke is a curve through its points: the centripetal Catmull-Rom spline (Yuksel,
//! Schaefer and Keyser 2011: no cusps or loops within a span, whatever the spacing of the
//! mouse samples), ends extended by mirroring, sampled into short pieces ([`stroke_curve`]).
//! Its strength at a texel depends on the distance d to the curve: 1 up to `radius * (1 -
//! softness)`, falling linearly to 0 at `radius`. Its direction there is the curve's tangent
//! averaged over the pieces within two radii ([`DIRECTION_REACH`]), each weighted by its length
//! and `(1 - (d/reach)^2)^2`: a smooth function of the texel's position, so the direction turns
//! gradually at a joint or a sharp corner instead of jumping where the nearest piece changes.
//!
//! Strokes combine like paint, over what is there: `v = (1 - s) v_old + s dir`, then `s =
//! |v|`, `(du, dv) = v / |v|`. A full-strength stroke replaces what it covers (fibres follow
//! the last motion); at its soft edge the old and new directions blend by strength, so a texel
//! between two strokes turns gradually; where opposite directions cancel the strength falls
//! towards 0 (fibres pushed both ways stand up: the initial state). Everything is continuous in
//! the texel's position. Strokes without a direction (no two distinct finite points, or no
//! positive radius) paint nothing. The texture wraps like the material.
//!
//! `web/brush.js` is this file ported line for line.

use glam::Vec2;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One stroke.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stroke {
    /// The polyline in uv.
    pub points: Vec<[f32; 2]>,
    /// Radius in uv units.
    pub radius: f32,
    /// Fraction of the radius over which the strength falls from 1 to 0, in [0, 1].
    #[serde(default = "default_softness")]
    pub softness: f32,
}

fn default_softness() -> f32 {
    DEFAULT_SOFTNESS
}

/// A stroke's softness where none is given, and the interactive brush's at the start.
pub const DEFAULT_SOFTNESS: f32 = 0.5;
/// The interactive brush's radius (uv units) when the scene has no stroke to start from.
pub const DEFAULT_RADIUS: f32 = 0.08;
/// The interactive brush's keys: `[` and `]` divide and multiply the radius by this, within
/// [`RADIUS_RANGE`]; `-` and `=` move the softness by [`SOFTNESS_STEP`] within 0 to 1.
pub const RADIUS_STEP: f32 = 1.25;
/// The smallest and largest radius the keys reach.
pub const RADIUS_RANGE: [f32; 2] = [0.002, 1.0];
/// The softness step of the keys.
pub const SOFTNESS_STEP: f32 = 0.1;

/// A rectangle of texels, `[x0, x1) x [y0, y1)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    /// First column.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// One past the last column.
    pub x1: u32,
    /// One past the last row.
    pub y1: u32,
}

impl Rect {
    /// Texels inside.
    pub fn area(&self) -> u64 {
        (self.x1 - self.x0) as u64 * (self.y1 - self.y0) as u64
    }

    /// The smallest rectangle holding both (either may be absent).
    pub fn union(a: Option<Rect>, b: Option<Rect>) -> Option<Rect> {
        match (a, b) {
            (Some(a), Some(b)) => Some(Rect {
                x0: a.x0.min(b.x0),
                y0: a.y0.min(b.y0),
                x1: a.x1.max(b.x1),
                y1: a.y1.max(b.y1),
            }),
            (a, b) => a.or(b),
        }
    }
}

/// A stroke being drawn with the mouse: its points so far. Each move repaints the whole
/// stroke (undoing its previous paint), so the curve stays smooth through every point and the
/// stroke is one undo step. A sample is kept as a point of the curve once it lies half a
/// radius (at least two texels) from the last kept one; closer ones only move the stroke's
/// end, so the jitter of dense mouse samples does not reach the curve.
#[derive(Clone, Debug, Default)]
pub struct Drag {
    points: Vec<[f32; 2]>,
    painted: bool,
}

impl Drag {
    /// Extends the stroke to `uv` (the direction texture's) and repaints it; returns the
    /// rectangle to upload and the change in the number of undo steps on `texture` (+1 when
    /// the stroke first paints, -1 when it stops painting anything, else 0). `None` for
    /// `uv` ends the stroke (the pointer left the mesh); the next one starts another.
    pub fn extend(
        &mut self,
        texture: &mut DirectionTexture,
        uv: Option<Vec2>,
        radius: f32,
        softness: f32,
    ) -> (Option<Rect>, i32) {
        let Some(uv) = uv else {
            *self = Self::default();
            return (None, 0);
        };
        let spacing = (0.5 * radius).max(2.0 / texture.width.max(texture.height) as f32);
        let far = self
            .points
            .last()
            .is_none_or(|&[u, v]| (uv - Vec2::new(u, v)).length() >= spacing);
        let mut points = self.points.clone();
        points.push(uv.to_array());
        if far {
            self.points.push(uv.to_array());
        }
        let undone = if self.painted { texture.undo() } else { None };
        let painted = texture.paint(&Stroke {
            points,
            radius,
            softness,
        });
        let delta = painted.is_some() as i32 - self.painted as i32;
        self.painted = painted.is_some();
        (Rect::union(undone, painted), delta)
    }
}

/// Bytes of one texel of a [`DirectionTexture`] (du, dv, s, 0 as f32).
pub const TEXEL_BYTES: usize = std::mem::size_of::<[f32; 4]>();

/// The most texels a direction texture may hold (4096 x 4096: 256 MiB at 16 bytes a texel;
/// each side at most 8192). The scene refuses more by name.
pub const MAX_DIRECTION_TEXELS: u64 = 1 << 24;

/// The bytes the undo steps of a [`DirectionTexture`] may hold (each step is a copy of the
/// rectangle its stroke changed): past it the oldest are forgotten. Without a bound, a scene
/// of 40 strokes across an 8192 x 8192 texture held 40 copies of it (over 6 GB).
pub const UNDO_BUDGET_BYTES: usize = 256 << 20;

/// The direction texture, texel (x, y) covering uv in `[x, x+1) / w x [y, y+1) / h`.
#[derive(Clone, Debug, PartialEq)]
pub struct DirectionTexture {
    /// Texels across.
    pub width: u32,
    /// Texels down.
    pub height: u32,
    /// (du, dv, s, 0) per texel, row-major.
    pub texels: Vec<[f32; 4]>,
    undo: Vec<(Rect, Vec<[f32; 4]>)>,
}

impl DirectionTexture {
    /// An unbrushed texture.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            texels: vec![[1.0, 0.0, 0.0, 0.0]; width as usize * height as usize],
            undo: Vec::new(),
        }
    }

    /// The texel at uv (wrapping).
    pub fn at(&self, uv: Vec2) -> [f32; 4] {
        let x = ((uv.x - uv.x.floor()) * self.width as f32) as u32;
        let y = ((uv.y - uv.y.floor()) * self.height as f32) as u32;
        self.texels[(y.min(self.height - 1) * self.width + x.min(self.width - 1)) as usize]
    }

    /// The bilinear read at uv (wrapping), as the shader reads it with a filter other than
    /// nearest: stroke edges fade over a texel instead of stepping. The direction is weighted
    /// by the strength (each texel contributes `(s du, s dv, s)`, s clamped to [0, 1], a
    /// non-finite s as 0), so unbrushed texels do not turn the stroke's direction at its
    /// edge; only the direction of (du, dv) is used, never its length.
    pub fn bilinear(&self, uv: Vec2) -> [f32; 4] {
        let mut out = [0f32; 4];
        for (i, k) in wrapped_bilinear(uv - uv.floor(), self.width, self.height) {
            let t = self.texels[i as usize];
            let s = if t[2].is_finite() {
                t[2].clamp(0.0, 1.0)
            } else {
                0.0
            };
            let ks = k * s;
            out[0] += ks * t[0];
            out[1] += ks * t[1];
            out[2] += ks;
        }
        out
    }

    /// Paints a stroke; returns the changed rectangle (the one to upload), `None` when the
    /// stroke changed nothing. The stroke can be undone.
    pub fn paint(&mut self, stroke: &Stroke) -> Option<Rect> {
        let r = stroke.radius;
        if !(r.is_finite() && r > 0.0) {
            return None;
        }
        let curve = stroke_curve(&stroke.points, r);
        if curve.len() < 2 {
            return None;
        }
        let soft = stroke.softness.clamp(0.0, 1.0);
        let (w, h) = (self.width as f32, self.height as f32);
        // Bounding box in texels (not wrapped: strokes stay inside [0, 1]^2 in the scenes we
        // ship; texels outside the texture are clamped to it).
        let rect = texel_box(&curve, r, self.width, self.height)?;
        let reach = DIRECTION_REACH * r;
        let curve = within_budget(curve, reach, self.width, self.height);
        let rw = (rect.x1 - rect.x0) as usize;
        // Per texel of the rectangle: the weighted tangent sum, and the distance to the curve.
        let mut sum = vec![Vec2::ZERO; rect.area() as usize];
        let mut nearest = vec![f32::INFINITY; rect.area() as usize];
        for seg in curve.windows(2) {
            let d = seg[1] - seg[0];
            let len2 = d.length_squared();
            let len = len2.sqrt();
            let dir = d / len;
            // Only the texels within the kernel's reach of this piece.
            let Some(b) = texel_box(seg, reach, self.width, self.height) else {
                continue;
            };
            // (Texels past the stroke's radius are never painted: the box stays in `rect`.)
            for y in b.y0.max(rect.y0)..b.y1.min(rect.y1) {
                for x in b.x0.max(rect.x0)..b.x1.min(rect.x1) {
                    let c = Vec2::new((x as f32 + 0.5) / w, (y as f32 + 0.5) / h);
                    let t = ((c - seg[0]).dot(d) / len2).clamp(0.0, 1.0);
                    let dist = (c - (seg[0] + d * t)).length();
                    if dist >= reach {
                        continue;
                    }
                    let k = ((y - rect.y0) as usize) * rw + (x - rect.x0) as usize;
                    let q = 1.0 - (dist / reach) * (dist / reach);
                    sum[k] += dir * (q * q * len);
                    nearest[k] = nearest[k].min(dist);
                }
            }
        }
        let mut before = Vec::with_capacity(rect.area() as usize);
        let mut changed = false;
        for y in rect.y0..rect.y1 {
            for x in rect.x0..rect.x1 {
                let i = (y * self.width + x) as usize;
                before.push(self.texels[i]);
                let k = ((y - rect.y0) as usize) * rw + (x - rect.x0) as usize;
                let dist = nearest[k];
                let s = if dist >= r {
                    0.0
                } else if soft == 0.0 || dist <= r * (1.0 - soft) {
                    1.0
                } else {
                    (r - dist) / (r * soft)
                };
                let n = sum[k].length();
                if s <= 0.0 || !(n > 0.0 && n.is_finite()) {
                    continue;
                }
                let dir = sum[k] / n;
                let t = self.texels[i];
                let old = if t[2].is_finite() && t[0].is_finite() && t[1].is_finite() {
                    Vec2::new(t[0], t[1]) * t[2].clamp(0.0, 1.0)
                } else {
                    Vec2::ZERO
                };
                let v = old * (1.0 - s) + dir * s;
                let m = v.length();
                self.texels[i] = if m > 1e-6 {
                    [v.x / m, v.y / m, m.min(1.0), 0.0]
                } else {
                    [dir.x, dir.y, 0.0, 0.0]
                };
                changed |= self.texels[i] != t;
            }
        }
        if !changed {
            return None;
        }
        self.undo.push((rect, before));
        // The oldest steps go first past the budget; the last is always kept (a drag
        // repaints its stroke by undoing it).
        let mut held: usize = self.undo.iter().map(|(_, t)| t.len() * TEXEL_BYTES).sum();
        while held > UNDO_BUDGET_BYTES && self.undo.len() > 1 {
            held -= self.undo.remove(0).1.len() * TEXEL_BYTES;
        }
        Some(rect)
    }

    /// How many strokes [`Self::undo`] can still undo.
    pub fn undo_steps(&self) -> usize {
        self.undo.len()
    }

    /// Undoes the last stroke; returns the rectangle to upload.
    pub fn undo(&mut self) -> Option<Rect> {
        let (rect, before) = self.undo.pop()?;
        let mut it = before.into_iter();
        for y in rect.y0..rect.y1 {
            for x in rect.x0..rect.x1 {
                if let Some(t) = it.next() {
                    self.texels[(y * self.width + x) as usize] = t;
                }
            }
        }
        Some(rect)
    }

    /// The texels of `rect`, row-major, for an upload.
    pub fn region(&self, rect: Rect) -> Vec<[f32; 4]> {
        (rect.y0..rect.y1)
            .flat_map(|y| {
                (rect.x0..rect.x1).map(move |x| self.texels[(y * self.width + x) as usize])
            })
            .collect()
    }

    /// The texels as little-endian f32 RGBA bytes (the GPU upload).
    pub fn to_bytes(&self) -> Vec<u8> {
        bytemuck::cast_slice(&self.texels).to_vec()
    }

    /// Saves the painted texture as a float RGBA EXR (R, G = direction, B = strength), row 0
    /// at v = 0; written to a temporary name and renamed.
    pub fn save_exr(&self, path: &Path) -> Result<(), String> {
        use exr::prelude::*;
        let w = self.width as usize;
        let channels = SpecificChannels::rgba(|pos: Vec2<usize>| {
            let t = self.texels[pos.y() * w + pos.x()];
            (t[0], t[1], t[2], 1.0f32)
        });
        let result: std::result::Result<(), exr::error::Error> =
            btf_core::io::write_atomically(path, |out| {
                Image::from_channels((w, self.height as usize), channels)
                    .write()
                    .to_buffered(out)
            });
        result.map_err(|e| format!("cannot write '{}': {e}", path.display()))
    }

    /// Loads a texture saved by [`DirectionTexture::save_exr`]; it must have the scene's size.
    /// Values are taken as they are (the shader clamps strength and ignores non-finite values).
    pub fn load_exr(path: &Path, width: u32, height: u32) -> Result<Self, String> {
        use exr::prelude::*;
        let image = read_first_rgba_layer_from_file(
            path,
            |res, _| {
                (
                    res.width(),
                    vec![[0f32; 4]; res.width() * res.height()],
                    res.height(),
                )
            },
            |(w, px, _), pos, (r, g, b, _a): (f32, f32, f32, f32)| {
                px[pos.y() * *w + pos.x()] = [r, g, b, 0.0];
            },
        )
        .map_err(|e| format!("cannot read '{}': {e}", path.display()))?;
        let (w, texels, h) = image.layer_data.channel_data.pixels;
        if (w, h) != (width as usize, height as usize) {
            return Err(format!(
                "'{}' is {w} x {h} texels; the scene's direction texture is {width} x {height}",
                path.display()
            ));
        }
        Ok(Self {
            width,
            height,
            texels,
            undo: Vec::new(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::FRAC_PI_2;

    fn stroke(points: &[[f32; 2]], radius: f32, softness: f32) -> Stroke {
        Stroke {
            points: points.to_vec(),
            radius,
            softness,
        }
    }

    #[test]
    fn a_stroke_paints_its_direction_with_a_soft_edge_and_only_its_rectangle() {
        let mut t = DirectionTexture::new(64, 64);
        let rect = t
            .paint(&stroke(&[[0.2, 0.5], [0.8, 0.5]], 0.1, 0.5))
            .unwrap();
        assert!(
            rect.x0 >= 5 && rect.x1 <= 59 && rect.y0 >= 24 && rect.y1 <= 40,
            "{rect:?}"
        );
        let centre = t.at(Vec2::new(0.5, 0.5));
        assert_eq!(centre, [1.0, 0.0, 1.0, 0.0]);
        // Inside the soft edge: between 0 and 1, falling outwards.
        let a = t.at(Vec2::new(0.5, 0.5 + 0.06))[2];
        let b = t.at(Vec2::new(0.5, 0.5 + 0.085))[2];
        assert!(a > b && b > 0.0 && a < 1.0, "{a} {b}");
        assert_eq!(t.at(Vec2::new(0.5, 0.7))[2], 0.0);
        // Texels outside the rectangle are untouched.
        let outside = (0..t.texels.len())
            .filter(|&i| {
                let (x, y) = (i as u32 % 64, i as u32 / 64);
                !(rect.x0..rect.x1).contains(&x) || !(rect.y0..rect.y1).contains(&y)
            })
            .all(|i| t.texels[i] == [1.0, 0.0, 0.0, 0.0]);
        assert!(outside);
    }

    /// Forty strokes across a 1024 x 1024 texture (16 MiB a copy): the undo steps stay
    /// within their budget, the newest are kept and still undo exactly.
    #[test]
    fn undo_steps_stay_within_their_budget() {
        let mut t = DirectionTexture::new(1024, 1024);
        let mut states = Vec::new();
        for i in 0..40 {
            states.push(t.texels.clone());
            let y = 0.1 + 0.02 * i as f32;
            t.paint(&stroke(&[[0.0, y], [1.0, 1.0 - y]], 2.0, 0.5))
                .unwrap();
        }
        let per_step = 1024 * 1024 * TEXEL_BYTES;
        assert_eq!(t.undo_steps(), UNDO_BUDGET_BYTES / per_step);
        for i in (40 - t.undo_steps()..40).rev() {
            t.undo().unwrap();
            assert!(t.texels == states[i], "undo {i}");
        }
        assert!(t.undo().is_none());
    }

    #[test]
    fn overlapping_strokes_lay_over_each_other_and_undo_restores() {
        let mut t = DirectionTexture::new(32, 32);
        t.paint(&stroke(&[[0.1, 0.5], [0.9, 0.5]], 0.2, 0.0))
            .unwrap();
        let first = t.clone();
        // A perpendicular stroke through the middle, downwards, at full strength: it replaces.
        t.paint(&stroke(&[[0.5, 0.9], [0.5, 0.1]], 0.05, 0.0))
            .unwrap();
        let mid = t.at(Vec2::new(0.5, 0.5));
        assert!((mid[1] + 1.0).abs() < 1e-6 && mid[2] == 1.0, "{mid:?}");
        assert_eq!(t.at(Vec2::new(0.2, 0.5)), [1.0, 0.0, 1.0, 0.0]);
        t.undo().unwrap();
        assert_eq!(t.texels, first.texels);
        t.undo().unwrap();
        assert!(t.texels.iter().all(|x| x[2] == 0.0));
        assert!(t.undo().is_none());
        // A soft stroke over a full one turns the direction gradually across its edge: the
        // vector blend by strength, no step.
        let mut t = DirectionTexture::new(128, 128);
        t.paint(&stroke(&[[0.05, 0.5], [0.95, 0.5]], 0.45, 0.0));
        t.paint(&stroke(&[[0.5, 0.95], [0.5, 0.05]], 0.2, 1.0));
        let angles: Vec<f32> = (0..64)
            .map(|x| {
                let v = t.at(Vec2::new(0.5 + x as f32 / 128.0, 0.5));
                v[1].atan2(v[0])
            })
            .collect();
        assert!((angles[0] + FRAC_PI_2).abs() < 0.08, "{:?}", &angles[..4]);
        assert!(angles[40].abs() < 1e-6);
        for w in angles.windows(2) {
            assert!((w[1] - w[0]).abs() < 0.12, "{angles:?}");
        }
        // Opposite strokes cancel towards the initial state instead of flipping.
        let mut t = DirectionTexture::new(32, 32);
        t.paint(&stroke(&[[0.1, 0.5], [0.9, 0.5]], 0.3, 0.0));
        t.paint(&stroke(&[[0.9, 0.5], [0.1, 0.5]], 0.3, 1.0));
        let s = t.at(Vec2::new(0.5, 0.5 + 0.15))[2];
        assert!(s < 0.2, "{s}");
    }

    #[test]
    fn strokes_follow_a_smooth_curve_through_their_points() {
        // A zigzag: the curve passes through every point, and its direction turns by small
        // steps everywhere (no jump at a joint).
        let pts = [[0.1, 0.3], [0.3, 0.7], [0.5, 0.3], [0.7, 0.7], [0.9, 0.3]];
        let curve = stroke_curve(&pts, 0.05);
        for p in pts {
            assert!(
                curve.iter().any(|c| (*c - Vec2::from(p)).length() < 1e-6),
                "{p:?}"
            );
        }
        let dirs: Vec<Vec2> = curve
            .windows(2)
            .map(|w| (w[1] - w[0]).normalize())
            .collect();
        for w in dirs.windows(2) {
            assert!(w[0].angle_to(w[1]).abs() < 0.35, "{w:?}");
        }
        // Painted: the direction field turns gradually across the corner at (0.3, 0.7).
        let mut t = DirectionTexture::new(256, 256);
        t.paint(&stroke(&pts, 0.05, 0.5)).unwrap();
        let mut prev: Option<f32> = None;
        for k in 0..40 {
            let v = t.at(Vec2::new(0.22 + k as f32 * 0.004, 0.66));
            if v[2] <= 0.0 {
                continue;
            }
            let a = v[1].atan2(v[0]);
            if let Some(p) = prev {
                assert!((a - p).abs() < 0.15, "{k}: {p} -> {a}");
            }
            prev = Some(a);
        }
        // Degenerate input: repeated and non-finite points are dropped.
        assert!(stroke_curve(&[[0.5, 0.5], [0.5, 0.5], [f32::NAN, 0.1]], 0.1).is_empty());
        assert_eq!(
            stroke_curve(&[[0.1, 0.1], [0.1, 0.1], [0.2, 0.1]], 0.1).len(),
            2
        );
    }

    #[test]
    fn a_drag_repaints_one_smooth_stroke_and_is_one_undo_step() {
        let mut t = DirectionTexture::new(64, 64);
        let mut d = Drag::default();
        let mut steps = 0;
        for k in 0..=40 {
            let a = k as f32 / 40.0 * std::f32::consts::PI;
            let uv = Vec2::new(0.5 + 0.3 * a.cos(), 0.5 + 0.3 * a.sin());
            steps += d.extend(&mut t, Some(uv), 0.05, 0.5).1;
        }
        assert_eq!(steps, 1);
        assert!(t.texels.iter().any(|x| x[2] == 1.0));
        // Leaving the mesh ends the stroke; the next hit starts another.
        assert_eq!(d.extend(&mut t, None, 0.05, 0.5), (None, 0));
        t.undo().unwrap();
        assert!(t.texels.iter().all(|x| x[2] == 0.0));
        assert!(t.undo().is_none());
    }

    #[test]
    fn painted_textures_save_and_load() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.exr");
        let mut t = DirectionTexture::new(16, 8);
        t.paint(&stroke(&[[0.1, 0.5], [0.9, 0.4]], 0.2, 0.5))
            .unwrap();
        t.save_exr(&p).unwrap();
        let back = DirectionTexture::load_exr(&p, 16, 8).unwrap();
        assert_eq!(back.texels, t.texels);
        let e = DirectionTexture::load_exr(&p, 32, 8).unwrap_err();
        assert!(e.contains("d.exr") && e.contains("32 x 8"), "{e}");
    }

    #[test]
    fn degenerate_strokes_paint_nothing() {
        let mut t = DirectionTexture::new(16, 16);
        for s in [
            stroke(&[[0.5, 0.5], [0.5, 0.5]], 0.2, 0.5),
            stroke(&[[0.5, 0.5]], 0.2, 0.5),
            stroke(&[[0.1, 0.1], [0.9, 0.9]], 0.0, 0.5),
            stroke(&[[0.1, 0.1], [0.9, 0.9]], f32::NAN, 0.5),
            stroke(&[[f32::NAN, 0.1], [f32::INFINITY, 0.9]], 0.1, 0.5),
            stroke(&[[3.0, 3.0], [4.0, 4.0]], 0.1, 0.5),
        ] {
            assert!(t.paint(&s).is_none(), "{s:?}");
        }
        assert!(
            t.texels
                .iter()
                .all(|x| x[2] == 0.0 && x.iter().all(|v| v.is_finite()))
        );
        // A hostile stroke (many points, a radius over the whole texture) is thinned to the
        // budget, keeping its ends, and still paints.
        let points: Vec<[f32; 2]> = (0..20_000)
            .map(|i| [(i % 2) as f32, i as f32 / 20_000.0])
            .collect();
        let (r, reach) = (3.0, DIRECTION_REACH * 3.0);
        let curve = stroke_curve(&points, r);
        assert!(paint_work(&curve, reach, 1024, 1024) > PAINT_BUDGET);
        let thin = within_budget(curve.clone(), reach, 1024, 1024);
        assert!(paint_work(&thin, reach, 1024, 1024) <= PAINT_BUDGET);
        assert_eq!(
            (thin[0], thin[thin.len() - 1]),
            (curve[0], curve[curve.len() - 1])
        );
        let mut t = DirectionTexture::new(1024, 1024);
        assert!(t.paint(&stroke(&points, r, 0.5)).is_some());
    }
}

/// The four texels (index `y * width + x`) and weights of a bilinear tap at `f` (in [0, 1)
/// across the texture) on a texture that wraps around, texel centres at half-integers:
/// (x0, y0), (x1, y0), (x0, y1), (x1, y1).
pub(crate) fn wrapped_bilinear(f: Vec2, width: u32, height: u32) -> [(u32, f32); 4] {
    let p = Vec2::new(f.x * width as f32 - 0.5, f.y * height as f32 - 0.5);
    let i0 = p.floor();
    let fr = p - i0;
    let wrap = |v: i32, n: u32| v.rem_euclid(n as i32) as u32;
    let (x0, y0) = (wrap(i0.x as i32, width), wrap(i0.y as i32, height));
    let (x1, y1) = (wrap(i0.x as i32 + 1, width), wrap(i0.y as i32 + 1, height));
    [
        (y0 * width + x0, (1.0 - fr.x) * (1.0 - fr.y)),
        (y0 * width + x1, fr.x * (1.0 - fr.y)),
        (y1 * width + x0, (1.0 - fr.x) * fr.y),
        (y1 * width + x1, fr.x * fr.y),
    ]
}

/// How far, in stroke radii, the tangents of a stroke's pieces reach into the direction at a
/// texel. Two radii: inside a sharp corner of a zigzag (legs 120 degrees apart) the direction
/// then turns over about a radius instead of a few texels; along a curve the symmetric window
/// still gives the tangent at the nearest point.
pub const DIRECTION_REACH: f32 = 2.0;

/// Most texel visits one stroke's painting may take (about a second on one core); a stroke
/// past it is painted through fewer, longer pieces.
pub const PAINT_BUDGET: u64 = 1 << 28;

/// Most pieces one span of a stroke is cut into.
pub const MAX_PIECES: usize = 256;

/// The stroke through `points` as a polyline of short pieces: finite points only, repeated
/// points (closer than 1e-6) dropped, then each span between two points evaluated on the
/// centripetal Catmull-Rom spline (knots spaced by the square root of the chord; the ends
/// extended by mirroring the neighbouring point) at pieces of at most a quarter of `radius`
/// (at most 256 per span). Two points give the straight segment itself. Empty when fewer than two
/// distinct points remain.
pub fn stroke_curve(points: &[[f32; 2]], radius: f32) -> Vec<Vec2> {
    let mut p: Vec<Vec2> = Vec::with_capacity(points.len() + 2);
    for &[u, v] in points {
        let q = Vec2::new(u, v);
        if q.is_finite() && p.last().is_none_or(|l: &Vec2| (q - *l).length() > 1e-6) {
            p.push(q);
        }
    }
    if p.len() < 2 {
        return Vec::new();
    }
    let n = p.len();
    if n == 2 {
        // A straight segment, exactly (no rounding of the spline's lerps).
        return p;
    }
    let ext = |i: isize| -> Vec2 {
        if i < 0 {
            2.0 * p[0] - p[1]
        } else if i as usize >= n {
            2.0 * p[n - 1] - p[n - 2]
        } else {
            p[i as usize]
        }
    };
    let mut out = vec![p[0]];
    for i in 0..n - 1 {
        let q = [ext(i as isize - 1), p[i], p[i + 1], ext(i as isize + 2)];
        let pieces =
            (((q[2] - q[1]).length() / (0.25 * radius)).ceil() as usize).clamp(1, MAX_PIECES);
        // Knots: t_{j+1} = t_j + |q_{j+1} - q_j|^(1/2) (a floor keeps them increasing).
        let mut t = [0f32; 4];
        for j in 1..4 {
            t[j] = t[j - 1] + (q[j] - q[j - 1]).length().sqrt().max(1e-6);
        }
        for k in 1..=pieces {
            let u = t[1] + (t[2] - t[1]) * k as f32 / pieces as f32;
            out.push(if k == pieces {
                q[2]
            } else {
                catmull_rom(&q, &t, u)
            });
        }
    }
    out
}

/// Texel visits of painting `curve` with a kernel of `reach` on a `width x height` texture.
fn paint_work(curve: &[Vec2], reach: f32, width: u32, height: u32) -> u64 {
    curve
        .windows(2)
        .map(|s| texel_box(s, reach, width, height).map_or(0, |b| b.area()))
        .sum()
}

/// The curve, thinned until painting it fits [`PAINT_BUDGET`]: a hostile stroke (a huge
/// radius over a hundred thousand points) must not hang. Every other piece is merged, the
/// ends kept, until it fits (at worst one segment, at most one texture's worth of visits).
fn within_budget(mut curve: Vec<Vec2>, reach: f32, width: u32, height: u32) -> Vec<Vec2> {
    while curve.len() > 2 && paint_work(&curve, reach, width, height) > PAINT_BUDGET {
        let last = curve[curve.len() - 1];
        curve = curve.iter().step_by(2).copied().collect();
        if curve.last() != Some(&last) {
            curve.push(last);
        }
    }
    curve
}

/// The Barry and Goldman pyramid of a Catmull-Rom span at parameter `u` in `[t1, t2]`.
fn catmull_rom(q: &[Vec2; 4], t: &[f32; 4], u: f32) -> Vec2 {
    let lerp = |a: Vec2, b: Vec2, ta: f32, tb: f32| {
        a * ((tb - u) / (tb - ta)) + b * ((u - ta) / (tb - ta))
    };
    let a1 = lerp(q[0], q[1], t[0], t[1]);
    let a2 = lerp(q[1], q[2], t[1], t[2]);
    let a3 = lerp(q[2], q[3], t[2], t[3]);
    let b1 = lerp(a1, a2, t[0], t[2]);
    let b2 = lerp(a2, a3, t[1], t[3]);
    lerp(b1, b2, t[1], t[2])
}

/// The texels within `radius` of the points' bounding box, clamped to the texture; `None`
/// when empty.
fn texel_box(points: &[Vec2], radius: f32, width: u32, height: u32) -> Option<Rect> {
    let lo = points
        .iter()
        .fold(Vec2::splat(f32::INFINITY), |a, p| a.min(*p))
        - radius;
    let hi = points
        .iter()
        .fold(Vec2::splat(f32::NEG_INFINITY), |a, p| a.max(*p))
        + radius;
    let (w, h) = (width as f32, height as f32);
    let rect = Rect {
        x0: ((lo.x * w).floor().max(0.0) as u32).min(width),
        y0: ((lo.y * h).floor().max(0.0) as u32).min(height),
        x1: ((hi.x * w).ceil().max(0.0) as u32).min(width),
        y1: ((hi.y * h).ceil().max(0.0) as u32).min(height),
    };
    (rect.x1 > rect.x0 && rect.y1 > rect.y0).then_some(rect)
}
