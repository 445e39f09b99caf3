//! Error of a resampled store against the analytic truth, for synthetic captures.
//!
//! The manifest's provenance names the material config and state it was synthesized from;
//! the truth is the model evaluated at every texel centre and at the exact grid directions,
//! compared in linear RGB with the store's values decoded from colour model 11.

use anyhow::{Context, Result, bail};
use btf_capture::Manifest;
use btf_core::colour::decode_model11;
use btf_resample::StoreReader;
use btf_synth::MaterialConfig;
use rayon::prelude::*;

/// Relative RMSE `sqrt(sum |a - b|^2 / sum |b|^2)`, overall and per theta ring.
pub struct TruthError {
    /// Over all texels, views, lights and channels.
    pub overall: f64,
    /// Over the central texels only (centres in the middle half of each axis), where no
    /// view is lost to edge masking: what the interpolation itself achieves.
    pub interior: f64,
    /// Per view ring: (theta in degrees, relative RMSE).
    pub by_view_ring: Vec<(f64, f64)>,
    /// Per light ring.
    pub by_light_ring: Vec<(f64, f64)>,
}

/// Whether the manifest says it is synthetic (and so has a truth to compare with).
pub fn is_synthetic(m: &Manifest) -> bool {
    m.provenance.contains_key("synthetic_config") && m.provenance.contains_key("synthetic_state")
}

/// Compares a store with the analytic material the manifest was synthesized from.
pub fn error_against_truth(m: &Manifest, store: &StoreReader) -> Result<TruthError> {
    let config_path = m.base_dir.join(&m.provenance["synthetic_config"]);
    let config = MaterialConfig::load(&config_path)?;
    let material = config.material();
    let state_name = &m.provenance["synthetic_state"];
    let Some(state) = material.states.iter().position(|s| &s.name == state_name) else {
        bail!("'{}' has no state '{state_name}'", config_path.display());
    };
    let h = store.header();
    let grid = h.angular_grid().context("store grid")?;
    let dirs = grid.unit_vectors();
    let (thetas, ring_of) = grid.theta_rings();
    let n_dirs = dirs.len();
    let n_angles = h.n_angles();
    let n_rings = thetas.len();
    // Per texel: squared error and squared truth per (view ring, light ring), plus one
    // extra cell for the interior texels' totals.
    let [w, hh] = h.resolution.map(|r| r as usize);
    let central = |i: usize, n: usize| 4 * i + 2 >= n && 4 * i + 2 < 3 * n;
    let sums = (0..h.n_texels())
        .into_par_iter()
        .map(|t| -> Result<Vec<[f64; 2]>> {
            let mut values = vec![0.0f32; h.values_per_texel()];
            store.read_texels(t, &mut values)?;
            let p = btf_resample::texel_centre(m, t);
            let mut acc = vec![[0.0f64; 2]; n_rings * n_rings + 1];
            let interior = central(t % w, w) && central(t / w, hh);
            for (i, view) in dirs.iter().enumerate() {
                for (j, light) in dirs.iter().enumerate() {
                    let a = j + i * n_dirs;
                    let got = decode_model11([0, 1, 2].map(|c| values[c * n_angles + a] as f64));
                    let want = material.rho(state, [p.x, p.y], *light, *view);
                    let cell = &mut acc[ring_of[i] * n_rings + ring_of[j]];
                    let (e, n) = (0..3).fold((0.0, 0.0), |(e, n), c| {
                        (e + (got[c] - want[c]).powi(2), n + want[c].powi(2))
                    });
                    cell[0] += e;
                    cell[1] += n;
                    if interior {
                        acc[n_rings * n_rings][0] += e;
                        acc[n_rings * n_rings][1] += n;
                    }
                }
            }
            Ok(acc)
        })
        .try_reduce(
            || vec![[0.0; 2]; n_rings * n_rings + 1],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| {
                    x[0] += y[0];
                    x[1] += y[1];
                });
                Ok(a)
            },
        )?;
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
        (e / n).sqrt()
    };
    Ok(TruthError {
        overall: rel(&|_, _| true),
        interior: (sums[n_rings * n_rings][0] / sums[n_rings * n_rings][1]).sqrt(),
        by_view_ring: (0..n_rings)
            .map(|r| (thetas[r], rel(&|v, _| v == r)))
            .collect(),
        by_light_ring: (0..n_rings)
            .map(|r| (thetas[r], rel(&|_, l| l == r)))
            .collect(),
    })
}
