//! The painted direction texture and the brush.
//!
//! Each texel holds (du, dv, s): the unit direction in uv the fibres were last brushed
//! towards, and the strength s in [0, 1] (0: the initial state, 1: fully brushed). A stroke is
//! a polyline in uv with a radius and a soft edge: s is 1 up to `radius * (1 - softness)` from
//! the polyline and falls linearly to 0 at `radius`. Under a stroke, fibres follow the motion:
//! a texel takes the stroke's direction (of the segment nearest to it) and strength where the
//! stroke's strength there is at least the texel's current one; elsewhere it keeps what it had
//! (the renderer blends only the initial state and one brushed state per texel). Segments of
//! zero length carry no direction and paint nothing. The texture wraps like the material.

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
    0.5
}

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
}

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
        let pts: Vec<Vec2> = stroke
            .points
            .iter()
            .map(|&[u, v]| Vec2::new(u, v))
            .filter(|p| p.is_finite())
            .collect();
        let r = stroke.radius;
        if !(r.is_finite() && r > 0.0) || pts.len() < 2 {
            return None;
        }
        let soft = stroke.softness.clamp(0.0, 1.0);
        let (w, h) = (self.width as f32, self.height as f32);
        // Bounding box in texels (not wrapped: strokes stay inside [0, 1]^2 in the scenes we
        // ship; texels outside the texture are clamped to it).
        let lo = pts
            .iter()
            .fold(Vec2::splat(f32::INFINITY), |a, p| a.min(*p))
            - r;
        let hi = pts
            .iter()
            .fold(Vec2::splat(f32::NEG_INFINITY), |a, p| a.max(*p))
            + r;
        let rect = Rect {
            x0: ((lo.x * w).floor().max(0.0) as u32).min(self.width),
            y0: ((lo.y * h).floor().max(0.0) as u32).min(self.height),
            x1: ((hi.x * w).ceil().max(0.0) as u32).min(self.width),
            y1: ((hi.y * h).ceil().max(0.0) as u32).min(self.height),
        };
        if rect.area() == 0 {
            return None;
        }
        let mut before = Vec::with_capacity(rect.area() as usize);
        let mut changed = false;
        for y in rect.y0..rect.y1 {
            for x in rect.x0..rect.x1 {
                let i = (y * self.width + x) as usize;
                before.push(self.texels[i]);
                let c = Vec2::new((x as f32 + 0.5) / w, (y as f32 + 0.5) / h);
                // Nearest segment with a direction.
                let mut best: Option<(f32, Vec2)> = None;
                for seg in pts.windows(2) {
                    let d = seg[1] - seg[0];
                    let len2 = d.length_squared();
                    // Zero-length (or NaN-length) segments carry no direction.
                    if len2.is_nan() || len2 <= 1e-12 {
                        continue;
                    }
                    let t = ((c - seg[0]).dot(d) / len2).clamp(0.0, 1.0);
                    let dist = (c - (seg[0] + d * t)).length();
                    if best.is_none_or(|(b, _)| dist < b) {
                        best = Some((dist, d / len2.sqrt()));
                    }
                }
                let Some((dist, dir)) = best else { continue };
                let s = if dist >= r {
                    0.0
                } else if soft == 0.0 || dist <= r * (1.0 - soft) {
                    1.0
                } else {
                    (r - dist) / (r * soft)
                };
                let old = self.texels[i][2].clamp(0.0, 1.0);
                if s > 0.0 && s >= old {
                    self.texels[i] = [dir.x, dir.y, s, 0.0];
                    changed = true;
                }
            }
        }
        if !changed {
            return None;
        }
        self.undo.push((rect, before));
        Some(rect)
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

    #[test]
    fn overlapping_strokes_keep_the_stronger_and_undo_restores() {
        let mut t = DirectionTexture::new(32, 32);
        t.paint(&stroke(&[[0.1, 0.5], [0.9, 0.5]], 0.2, 0.0))
            .unwrap();
        let first = t.clone();
        // A perpendicular stroke through the middle, downwards.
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
