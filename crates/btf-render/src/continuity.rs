//! How continuous a brushed render is: the steps of log luminance between neighbouring pixels
//! inside the brushed region (every pixel pair, across and down, where either pixel reads a
//! brush strength above zero: stroke borders, joints and state changes all lie there),
//! against the steps of the same scene rendered unbrushed over the whole material (its own
//! texture detail). A seam or a hard edge is a step far larger than the texture's; a render
//! that changes continuously with the direction field keeps the ratio near 1.
//!
//! Pixels within two pixels of the background are left out (the silhouette is a step of its
//! own), and luminance is floored at 1/1000 of the frame's mean before the logarithm (darker
//! pixels are black on any display; without a floor the terminator of an unlit side would
//! dominate).

use crate::cpu::Image;

/// The step statistics of one brushed render against the unbrushed one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Continuity {
    /// The 99.9th percentile of the brushed region's steps.
    pub p999: f64,
    /// The largest step in the brushed region.
    pub max: f64,
    /// The 99.9th percentile of the unbrushed render's steps.
    pub base_p999: f64,
    /// Its largest step.
    pub base_max: f64,
    /// Pixel pairs measured in the brushed region.
    pub pairs: usize,
    /// Where the largest step is: the pixel (x, y) of the pair nearer the top left.
    pub max_at: (u32, u32),
}

impl Continuity {
    /// `p999 / base_p999`.
    pub fn p999_ratio(&self) -> f64 {
        self.p999 / self.base_p999
    }

    /// `max / base_max`.
    pub fn max_ratio(&self) -> f64 {
        self.max / self.base_max
    }
}

fn log_luminance(image: &Image) -> Vec<f64> {
    let l: Vec<f64> = image
        .pixels
        .iter()
        .map(|p| 0.2126 * p[0] as f64 + 0.7152 * p[1] as f64 + 0.0722 * p[2] as f64)
        .collect();
    let mean = l.iter().sum::<f64>() / l.len().max(1) as f64;
    let floor = (mean * 1e-3).max(f64::MIN_POSITIVE);
    l.iter().map(|&v| v.max(floor).ln()).collect()
}

/// Per pixel: on the mesh and at least two pixels from the background.
fn interior(w: usize, h: usize, strength: &[Option<f32>]) -> Vec<bool> {
    let on = |x: isize, y: isize| {
        x >= 0
            && y >= 0
            && (x as usize) < w
            && (y as usize) < h
            && strength[y as usize * w + x as usize].is_some()
    };
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            (-2..=2).all(|d| on(x + d, y) && on(x, y + d))
        })
        .collect()
}

/// The steps of `image` between neighbouring interior pixels where `keep(i, j)` holds, and
/// the pixel of the largest.
fn steps(
    image: &Image,
    interior: &[bool],
    keep: &dyn Fn(usize, usize) -> bool,
) -> (Vec<f64>, usize) {
    let (w, h) = (image.width as usize, image.height as usize);
    let l = log_luminance(image);
    let (mut out, mut at, mut largest) = (Vec::new(), 0, -1.0);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            for j in [(x + 1 < w).then_some(i + 1), (y + 1 < h).then_some(i + w)]
                .into_iter()
                .flatten()
            {
                if interior[i] && interior[j] && keep(i, j) {
                    let step = (l[i] - l[j]).abs();
                    if step > largest {
                        (largest, at) = (step, i);
                    }
                    out.push(step);
                }
            }
        }
    }
    (out, at)
}

fn percentile(mut v: Vec<f64>, q: f64) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    (v[k], v[v.len() - 1])
}

/// Measures `brushed` against `plain` (the same scene unbrushed); `strength` is the brush
/// strength per pixel of `brushed`, `None` off the mesh ([`crate::cpu::strength_map`]).
pub fn measure(brushed: &Image, plain: &Image, strength: &[Option<f32>]) -> Continuity {
    let painted = |i: usize| strength[i].is_some_and(|s| s > 0.0);
    let inside = interior(brushed.width as usize, brushed.height as usize, strength);
    let (region, at) = steps(brushed, &inside, &|i, j| painted(i) || painted(j));
    let (base, _) = steps(plain, &inside, &|_, _| true);
    let pairs = region.len();
    let (p999, max) = percentile(region, 0.999);
    let (base_p999, base_max) = percentile(base, 0.999);
    Continuity {
        p999,
        max,
        base_p999,
        base_max,
        pairs,
        max_at: (at as u32 % brushed.width, at as u32 / brushed.width),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(w: u32, h: u32, f: impl Fn(u32, u32) -> f32) -> Image {
        Image {
            width: w,
            height: h,
            pixels: (0..w * h).map(|i| [f(i % w, i / w); 3]).collect(),
        }
    }

    #[test]
    fn a_seam_is_a_large_step_and_a_ramp_is_not() {
        let (w, h) = (64, 48);
        // Texture detail: a gentle checker of +-2 %.
        let detail = |x: u32, y: u32| 1.0 + 0.02 * (((x / 3 + y / 3) % 2) as f32 * 2.0 - 1.0);
        let plain = image(w, h, detail);
        // The brushed part is 30 % darker: once as a hard edge, once as a ramp over 40 pixels.
        let seam = image(w, h, |x, y| detail(x, y) * if x >= 32 { 0.7 } else { 1.0 });
        let ramp = image(w, h, |x, y| {
            detail(x, y) * (1.0 - 0.3 * ((x as f32 - 22.0) / 40.0).clamp(0.0, 1.0))
        });
        let strength: Vec<Option<f32>> = (0..w * h)
            .map(|i| Some(if i % w >= 22 { 1.0 } else { 0.0 }))
            .collect();
        let a = measure(&seam, &plain, &strength);
        let b = measure(&ramp, &plain, &strength);
        assert!(a.max_ratio() > 5.0, "{a:?}");
        assert!(b.max_ratio() < 1.5, "{b:?}");
        // The background and two pixels around it are left out.
        let mut holed = strength.clone();
        holed[10 * w as usize + 40] = None;
        let c = measure(&seam, &plain, &holed);
        assert!(c.pairs < a.pairs);
    }
}
