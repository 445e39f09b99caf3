//! Errors of a stage's output in linear RGB: against the analytic truth for synthetic
//! captures, and between two stages (compressed against uncompressed).
//!
//! The manifest's provenance names the material config and state a capture was synthesized
//! from; the truth is the model evaluated at every texel centre and at the exact grid
//! directions. Values are compared as relative RMSE, `sqrt(sum |a - b|^2 / sum |b|^2)`,
//! overall, on the central texels, and per theta ring of views and of lights.

use anyhow::{Context, Result, bail};
use btf_capture::Manifest;
use btf_core::AngularGrid;
use btf_core::colour::decode_model11;
use btf_resample::StoreSet;
use btf_synth::MaterialConfig;
use rayon::prelude::*;

/// Relative RMSE overall, on the central texels and per theta ring.
pub struct RelError {
    /// Texels compared (all, or a seeded subset: [`error_texels`]).
    pub texels: usize,
    /// Texels of the sample.
    pub of: usize,
    /// Over the compared texels, all views, lights and channels.
    pub overall: f64,
    /// For a subset: the 95 % confidence interval of what `overall` would be over every
    /// texel (the ratio estimator's standard error, finite-population corrected).
    pub overall_interval: Option<(f64, f64)>,
    /// Over the central texels only (centres in the middle half of each axis), where no
    /// view is lost to edge masking: what the interpolation itself achieves.
    pub interior: f64,
    /// Over the edge texels only (the outermost eighth of each axis, at least one texel):
    /// where footprints of grazing views reach past the material region.
    pub edge: f64,
    /// Per view ring: (theta in degrees, relative RMSE).
    pub by_view_ring: Vec<(f64, f64)>,
    /// Per light ring.
    pub by_light_ring: Vec<(f64, f64)>,
}

/// Linear RGB of one texel at every (view, light) of the grid, index `light + view * n`.
pub type TexelRgb<'a> = dyn Fn(usize) -> Result<Vec<[f64; 3]>> + Sync + 'a;

/// Whether the manifest says it is synthetic (and so has a truth to compare with).
pub fn is_synthetic(m: &Manifest) -> bool {
    m.provenance.contains_key("synthetic_config") && m.provenance.contains_key("synthetic_state")
}

/// What a texel's true value is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Truth {
    /// The model averaged over the texel's square ([`AREA_SUPERSAMPLING`]^2 points on a
    /// regular grid inside it): what a texel means to a renderer's filters, and what an area
    /// footprint measures. The reference of every error by default.
    Area,
    /// The model at the texel's centre point (the first release's reference): aliased where
    /// the material has detail finer than a texel.
    Point,
}

/// Points per axis of the area truth's average over a texel.
pub const AREA_SUPERSAMPLING: usize = 4;

impl Truth {
    /// How reports name the figure.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Area => "the analytic truth averaged over each texel's area",
            Self::Point => "the analytic truth at the texel centres",
        }
    }
}

/// The analytic truth of a synthetic capture on `grid`.
pub fn truth_rgb<'a>(
    m: &'a Manifest,
    grid: &AngularGrid,
    truth: Truth,
) -> Result<Box<TexelRgb<'a>>> {
    let config_path = m.base_dir.join(&m.provenance["synthetic_config"]);
    let config = MaterialConfig::load(&config_path)?;
    let material = config.material();
    let state_name = &m.provenance["synthetic_state"];
    let Some(state) = material.states.iter().position(|s| &s.name == state_name) else {
        bail!("'{}' has no state '{state_name}'", config_path.display());
    };
    let dirs = grid.unit_vectors();
    let [w, h] = m.sample.resolution;
    let half = [
        0.5 * m.sample.size_mm[0] / w as f64,
        0.5 * m.sample.size_mm[1] / h as f64,
    ];
    // A measured material is the same at every point of the sample: one table serves every
    // texel (its area average is its value), computed once instead of per texel.
    let uniform: Option<Vec<[f64; 3]>> = material.measured.is_some().then(|| {
        let here = material.local(state, [0.0, 0.0]);
        dirs.iter()
            .flat_map(|view| dirs.iter().map(move |light| (view, light)))
            .map(|(view, light)| {
                material
                    .pair(*light, *view)
                    .map_or([0.0; 3], |pair| material.rho_pair(&here, &pair))
            })
            .collect()
    });
    Ok(Box::new(move |t| {
        if let Some(table) = &uniform {
            return Ok(table.clone());
        }
        let p = btf_resample::texel_centre(m, t);
        let n = match truth {
            Truth::Area => AREA_SUPERSAMPLING,
            Truth::Point => 1,
        };
        // Sub-point offsets at the centres of an n x n split of the texel.
        let offset = |k: usize| 2.0 * (k as f64 + 0.5) / n as f64 - 1.0;
        let locals: Vec<_> = (0..n * n)
            .map(|k| {
                let pos = [p.x + offset(k % n) * half[0], p.y + offset(k / n) * half[1]];
                material.local(state, pos)
            })
            .collect();
        let scale = 1.0 / locals.len() as f64;
        let mut out = Vec::with_capacity(dirs.len() * dirs.len());
        for view in &dirs {
            for light in &dirs {
                let mut sum = [0.0; 3];
                if let Some(pair) = material.pair(*light, *view) {
                    for local in &locals {
                        let v = material.rho_pair(local, &pair);
                        (0..3).for_each(|c| sum[c] += v[c]);
                    }
                }
                out.push(sum.map(|c| c * scale));
            }
        }
        Ok(out)
    }))
}

/// A resampled store's values, decoded from colour model 11.
pub fn store_rgb(store: &StoreSet) -> Box<TexelRgb<'_>> {
    Box::new(move |t| {
        let h = store.header();
        let n_angles = h.n_angles();
        let mut values = vec![0.0f32; h.values_per_texel()];
        store.read_texels(t, &mut values)?;
        Ok((0..n_angles)
            .map(|a| decode_model11([0, 1, 2].map(|c| values[c * n_angles + a] as f64)))
            .collect())
    })
}

/// The texels an error is computed over: all of them, or a seeded stratified subset of
/// `sample`: texel indices (row-major) cut into `sample` equal runs and one texel drawn from
/// each, the same for every run and stage, so errors of one build compare texel for texel.
/// Stratifying keeps every part of the sample in proportion (a hot edge or corner is never
/// under-drawn by chance), and the simple-random-sample interval of [`ratio_interval`] is
/// then conservative.
pub fn error_texels(n: usize, sample: Option<usize>) -> Vec<usize> {
    let Some(k) = sample.filter(|&k| k < n) else {
        return (0..n).collect();
    };
    // One draw per stratum, driven by splitmix64 (fixed seed).
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    (0..k)
        .map(|i| {
            let (lo, hi) = (i * n / k, (i + 1) * n / k);
            lo + (next() % (hi - lo) as u64) as usize
        })
        .collect()
}

/// Compares `approx` with `reference` over every texel of a `resolution` sample on `grid`,
/// or over a seeded subset of `sample` texels ([`error_texels`]).
pub fn rel_error(
    grid: &AngularGrid,
    resolution: [u32; 2],
    approx: &TexelRgb,
    reference: &TexelRgb,
    sample: Option<usize>,
) -> Result<RelError> {
    let (thetas, ring_of) = grid.theta_rings();
    let n_dirs = grid.len();
    let n_rings = thetas.len();
    let [w, h] = resolution.map(|r| r as usize);
    let central = |i: usize, n: usize| 4 * i + 2 >= n && 4 * i + 2 < 3 * n;
    let edge = |i: usize, n: usize| {
        let k = (n / 8).max(1);
        i < k || i + k >= n
    };
    // Per texel: squared error and squared reference per (view ring, light ring), plus two
    // extra cells for the central and the edge texels' totals.
    let cells = n_rings * n_rings + 2;
    let texels = error_texels(w * h, sample);
    let per_texel: Vec<Vec<[f64; 2]>> = texels
        .par_iter()
        .map(|&t| -> Result<Vec<[f64; 2]>> {
            let (got, want) = (approx(t)?, reference(t)?);
            let mut acc = vec![[0.0f64; 2]; cells];
            let interior = central(t % w, w) && central(t / w, h);
            let at_edge = edge(t % w, w) || edge(t / w, h);
            for i in 0..n_dirs {
                for j in 0..n_dirs {
                    let a = j + i * n_dirs;
                    let (e, n) = (0..3).fold((0.0, 0.0), |(e, n), c| {
                        (e + (got[a][c] - want[a][c]).powi(2), n + want[a][c].powi(2))
                    });
                    let cell = &mut acc[ring_of[i] * n_rings + ring_of[j]];
                    cell[0] += e;
                    cell[1] += n;
                    if interior {
                        acc[cells - 2][0] += e;
                        acc[cells - 2][1] += n;
                    }
                    if at_edge {
                        acc[cells - 1][0] += e;
                        acc[cells - 1][1] += n;
                    }
                }
            }
            Ok(acc)
        })
        .collect::<Result<_>>()?;
    let mut sums = vec![[0.0f64; 2]; cells];
    for acc in &per_texel {
        sums.iter_mut().zip(acc).for_each(|(x, y)| {
            x[0] += y[0];
            x[1] += y[1];
        });
    }
    let totals: Vec<[f64; 2]> = per_texel
        .iter()
        .map(|acc| {
            acc[..cells - 2]
                .iter()
                .fold([0.0; 2], |t, c| [t[0] + c[0], t[1] + c[1]])
        })
        .collect();
    let ratio = |err2: f64, ref2: f64| btf_core::metrics::RelL2 { err2, ref2 }.value();
    let rel = |pick: &dyn Fn(usize, usize) -> bool| {
        let (mut e, mut n) = (0.0, 0.0);
        for vr in 0..n_rings {
            for lr in 0..n_rings {
                if pick(vr, lr) {
                    e += sums[vr * n_rings + lr][0];
                    n += sums[vr * n_rings + lr][1];
                }
            }
        }
        ratio(e, n)
    };
    Ok(RelError {
        texels: texels.len(),
        of: w * h,
        overall: rel(&|_, _| true),
        overall_interval: (texels.len() < w * h).then(|| ratio_interval(&totals, w * h)),
        interior: ratio(sums[cells - 2][0], sums[cells - 2][1]),
        edge: ratio(sums[cells - 1][0], sums[cells - 1][1]),
        by_view_ring: (0..n_rings)
            .map(|r| (thetas[r], rel(&|v, _| v == r)))
            .collect(),
        by_light_ring: (0..n_rings)
            .map(|r| (thetas[r], rel(&|_, l| l == r)))
            .collect(),
    })
}

/// The 95 % confidence interval of `sqrt(sum e / sum n)` over a population of `of` texels,
/// from a simple random sample of per-texel `[e, n]`: the ratio estimator `R = sum e / sum n`
/// has variance `(1 - m / N) / (m nbar^2) * var(e - R n)` (Cochran, "Sampling Techniques",
/// 6.3), and the interval of `R` is mapped through the square root.
pub fn ratio_interval(sample: &[[f64; 2]], of: usize) -> (f64, f64) {
    let m = sample.len() as f64;
    let (e, n) = sample
        .iter()
        .fold((0.0, 0.0), |(e, n), t| (e + t[0], n + t[1]));
    if n == 0.0 || sample.len() < 2 {
        return (0.0, 0.0);
    }
    let r = e / n;
    let nbar = n / m;
    let var_d = sample
        .iter()
        .map(|t| (t[0] - r * t[1]).powi(2))
        .sum::<f64>()
        / (m - 1.0);
    let fpc = (1.0 - m / of as f64).max(0.0);
    let se = (fpc * var_d / m).sqrt() / nbar;
    ((r - 1.96 * se).max(0.0).sqrt(), (r + 1.96 * se).sqrt())
}

/// The manifest a store was resampled from, if its provenance names one that exists.
pub fn source_manifest(store: &StoreSet) -> Result<Option<Manifest>> {
    let Some(path) = store.header().provenance.get("resampled_from") else {
        return Ok(None);
    };
    let path = std::path::Path::new(path);
    if !path.is_file() {
        return Ok(None);
    }
    Ok(Some(Manifest::load(path).with_context(|| {
        format!("the store's source manifest '{}'", path.display())
    })?))
}

impl RelError {
    /// Prints the figures, indented, and returns them as `key=value` fields for a bench line.
    pub fn report(&self, what: &str, prefix: &str) -> String {
        let rings = |v: &[(f64, f64)]| {
            v.iter()
                .map(|(t, e)| format!("{t}:{e:.4}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let subset = match self.overall_interval {
            Some((lo, hi)) if self.texels < self.of => format!(
                " (over a seeded subset of {} of {} texels; over all of them: {lo:.4} to {hi:.4}, 95 % confidence)",
                self.texels, self.of
            ),
            _ => String::new(),
        };
        println!(
            "  relative RMSE {what}: {:.4} overall, {:.4} on the central texels, {:.4} on the edge texels{subset}",
            self.overall, self.interior, self.edge
        );
        println!("    by view theta:  {}", rings(&self.by_view_ring));
        println!("    by light theta: {}", rings(&self.by_light_ring));
        format!(
            " {prefix}={:.5}{} {prefix}_interior={:.5} {prefix}_edge={:.5} {prefix}_texels={} {prefix}_view_rings={} {prefix}_light_rings={}",
            self.overall,
            self.overall_interval
                .map_or(String::new(), |(lo, hi)| format!(
                    " {prefix}_lo95={lo:.5} {prefix}_hi95={hi:.5}"
                )),
            self.interior,
            self.edge,
            self.texels,
            rings(&self.by_view_ring).replace(' ', ","),
            rings(&self.by_light_ring).replace(' ', ",")
        )
    }
}

/// Idealised variants of a capture's directions for [`angular_floor`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FloorVariant {
    /// The capture's own cameras and LEDs.
    Capture,
    /// A camera at every target view, with the capture's LEDs (of its first rotation): what
    /// the LED spacing alone costs.
    CameraAtEveryView,
    /// A LED at every target light, with the capture's cameras: what the view spacing alone
    /// costs.
    LedAtEveryLight,
    /// No interpolation: the fit prior's model alone, fitted to the capture's samples and
    /// evaluated at every target (what the fit explains; `--prior fit` then interpolates
    /// the rest).
    FitAlone,
}

impl FloorVariant {
    /// Every variant, in the order `btf resample-floor` reports them.
    pub const ALL: [Self; 4] = [
        Self::Capture,
        Self::CameraAtEveryView,
        Self::LedAtEveryLight,
        Self::FitAlone,
    ];

    /// What the variant measures, as the report says it.
    pub fn describe(self) -> &'static str {
        match self {
            Self::Capture => "at the capture's directions",
            Self::CameraAtEveryView => "with a camera at every target view (LED spacing alone)",
            Self::LedAtEveryLight => "with a LED at every target light (view spacing alone)",
            Self::FitAlone => "by the fit prior's model alone, no interpolation",
        }
    }

    /// The prefix of its figures on the bench line.
    pub fn key(self) -> &'static str {
        match self {
            Self::Capture => "floor_capture",
            Self::CameraAtEveryView => "floor_led_spacing",
            Self::LedAtEveryLight => "floor_view_spacing",
            Self::FitAlone => "floor_fit_alone",
        }
    }
}

/// The error of the angular interpolation alone: the resampler's interpolation fed with the
/// analytic model's own values at the texel centre (no image, no pixel footprint), at the
/// directions of `variant`. Against the store's error, the difference is what the pixel
/// footprint costs against the texel-centre truth.
pub fn angular_floor(
    m: &Manifest,
    grid: &AngularGrid,
    method: btf_resample::Interpolation,
    variant: FloorVariant,
) -> Result<RelError> {
    let config_path = m.base_dir.join(&m.provenance["synthetic_config"]);
    let material = MaterialConfig::load(&config_path)?.material();
    let state_name = &m.provenance["synthetic_state"];
    let Some(state) = material.states.iter().position(|s| &s.name == state_name) else {
        bail!("'{}' has no state '{state_name}'", config_path.display());
    };
    let dirs = grid.unit_vectors();
    let approx = |t: usize| -> Result<Vec<[f64; 3]>> {
        let p = btf_resample::texel_centre(m, t);
        let mut g = btf_resample::texel_geometry(m, t);
        match variant {
            FloorVariant::Capture | FloorVariant::FitAlone => {}
            FloorVariant::CameraAtEveryView => {
                g.light_sets.truncate(1);
                g.views = dirs.clone();
                g.light_set_of_view = vec![0; dirs.len()];
            }
            FloorVariant::LedAtEveryLight => {
                g.light_sets = vec![dirs.clone()];
                g.light_set_of_view = vec![0; g.views.len()];
            }
        }
        let sample = |view: usize, led: usize| {
            Some(material.rho(
                state,
                [p.x, p.y],
                g.light_sets[g.light_set_of_view[view]][led],
                g.views[view],
            ))
        };
        let capture = btf_resample::TexelCapture {
            views: &g.views,
            light_set_of_view: &g.light_set_of_view,
            light_sets: &g.light_sets,
            sample: &sample,
        };
        let mut out = vec![[0.0; 3]; dirs.len() * dirs.len()];
        if variant == FloorVariant::FitAlone {
            let fit = btf_resample::interpolate::fit_capture(
                &capture,
                &|_| true,
                btf_resample::fit::MAX_FIT_SAMPLES,
                None,
            );
            if let Some(f) = fit {
                for (i, v) in dirs.iter().enumerate() {
                    for (j, l) in dirs.iter().enumerate() {
                        out[j + i * dirs.len()] = f.eval(*v, *l).map(|c| c * l.z.max(0.0));
                    }
                }
            }
            return Ok(out);
        }
        btf_resample::interpolate_texel(&capture, &dirs, method, &mut out)?;
        Ok(out)
    };
    let truth = truth_rgb(m, grid, Truth::Point)?;
    rel_error(grid, m.sample.resolution, &approx, &*truth, None)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sampled error's interval holds the full error, on a sample whose texels err very
    /// differently (a hot corner), for several subset sizes.
    #[test]
    fn sampled_error_interval_contains_the_full_error() {
        let grid = AngularGrid::by_name("ubo151").unwrap();
        let n = grid.len() * grid.len();
        let res = [32u32, 32];
        let reference = |t: usize| -> Result<Vec<[f64; 3]>> {
            Ok((0..n)
                .map(|a| [1.0 + (a % 7) as f64 * 0.1, 0.5, 0.25 + t as f64 * 1e-3])
                .collect())
        };
        // The error grows across the sample and is ten times larger in one corner.
        let approx = |t: usize| -> Result<Vec<[f64; 3]>> {
            let (x, y) = (t % 32, t / 32);
            let scale = 0.01 * (1.0 + x as f64 / 8.0) * if x < 8 && y < 8 { 10.0 } else { 1.0 };
            Ok(reference(t)?
                .iter()
                .enumerate()
                .map(|(a, v)| v.map(|c| c * (1.0 + scale * ((a * 31 + t * 17) % 13) as f64 / 13.0)))
                .collect())
        };
        let full = rel_error(&grid, res, &approx, &reference, None).unwrap();
        assert!(full.overall_interval.is_none());
        for m in [64, 128, 256, 512] {
            let e = rel_error(&grid, res, &approx, &reference, Some(m)).unwrap();
            let (lo, hi) = e.overall_interval.unwrap();
            println!(
                "{m} texels: {:.5} in [{lo:.5}, {hi:.5}], full {:.5}",
                e.overall, full.overall
            );
            assert!(
                lo <= full.overall && full.overall <= hi,
                "{m}: {lo} {hi} {}",
                full.overall
            );
            // The interval says something, and more with more texels.
            let width = if m >= 256 { 0.3 } else { 1.0 };
            assert!(
                hi - lo < width * full.overall,
                "{m}: {lo}..{hi} is too wide"
            );
        }
    }
}
