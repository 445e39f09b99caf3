//! Choosing the interpolation by the data, per texel: hold back a seeded share of the
//! texel's measured views, predict their samples from the rest with every candidate method,
//! and take the one that predicts best (`--selection held-out`).
//!
//! No blending rule suits every fabric: the half-vector alignment assumes a lobe that moves
//! with the half vector, which a felt's volume scattering does not follow, and a fit prior
//! helps only where the model describes the texel. A held-out view is what the interpolation
//! has to do everywhere between the cameras (bridge the view spacing, and the LED spacing at
//! the mirrored lights), so its prediction error ranks the candidates on the texel's own
//! data. The method as given is kept unless a candidate predicts clearly better
//! ([`MARGIN`]): a choice on a few hundred samples is noisy, and a switch on noise would
//! make the result worse than the given method as often as better.
//!
//! The fit of a texel whose selection is held-out is made on the kept views only (so that
//! the fit prior's prediction of the held-back views is honest) and is the one the final
//! interpolation uses.

use crate::fit::Fit;
use crate::interpolate::{
    Interpolation, LightSet, MIN_COS, MIN_EXPLAINED, Prior, Quantity, Samples, Selection,
    TexelCapture, ViewBlend, ViewBlender, Views, fit_capture,
};
use btf_core::interp::TriangulationError;

/// The candidates of the held-out selection, in the order of the store's choice index:
/// (view blend, reciprocity, prior), all on f_r.
pub const CANDIDATES: [(ViewBlend, bool, Prior); 8] = [
    (ViewBlend::Aligned, true, Prior::None),
    (ViewBlend::Aligned, true, Prior::Fit),
    (ViewBlend::Aligned, false, Prior::None),
    (ViewBlend::Aligned, false, Prior::Fit),
    (ViewBlend::Separable, true, Prior::None),
    (ViewBlend::Separable, true, Prior::Fit),
    (ViewBlend::Separable, false, Prior::None),
    (ViewBlend::Separable, false, Prior::Fit),
];

/// The candidate's name in reports, e.g. `aligned + reciprocity + fit`.
pub fn candidate_name(index: usize) -> String {
    let (vb, rec, prior) = CANDIDATES[index];
    format!(
        "{}{}{}",
        vb.name(),
        if rec { " + reciprocity" } else { "" },
        if prior == Prior::Fit { " + fit" } else { "" }
    )
}

/// The share of a texel's measured views held back.
pub const HOLD_SHARE: f64 = 1.0 / 6.0;
/// A candidate replaces the given method only if its held-out squared error is lower by at
/// least this share.
pub const MARGIN: f64 = 0.05;
/// At most this many held-out samples are predicted per texel.
const MAX_PAIRS: usize = 480;
/// The seed of the held-out draw.
const SEED: u64 = 0x5eed_0f_c0ffee;

/// The method a texel takes, its index in [`CANDIDATES`] and its fit.
pub(crate) struct Chosen {
    pub index: u8,
    pub method: Interpolation,
    pub fit: Option<Fit>,
}

/// The candidate's method (selection off, so that it runs as given).
fn candidate(index: usize) -> Interpolation {
    let (view_blend, reciprocity, prior) = CANDIDATES[index];
    Interpolation {
        view_blend,
        reciprocity,
        quantity: Quantity::Fr,
        prior,
        selection: Selection::Fixed,
    }
}

/// The views held back: a seeded draw of [`HOLD_SHARE`] of the views above the horizon that
/// no other view duplicates (a view seen from several rotations, the zenith camera, would be
/// predicted by its own copies), at least two where there are.
fn held_out(capture: &TexelCapture) -> Vec<usize> {
    let views = capture.views;
    let mut eligible: Vec<(u64, usize)> = (0..views.len())
        .filter(|&m| views[m].z > 0.0)
        .filter(|&m| {
            !views
                .iter()
                .enumerate()
                .any(|(o, v)| o != m && v.dot(views[m]) > 1.0 - 1e-12)
        })
        .map(|m| (splitmix(SEED ^ m as u64), m))
        .collect();
    eligible.sort_unstable();
    let k = ((eligible.len() as f64 * HOLD_SHARE).round() as usize).max(2);
    // Keep at least three views for the blend's triangulation.
    let k = k.min(eligible.len().saturating_sub(3));
    let mut held: Vec<usize> = eligible[..k].iter().map(|&(_, m)| m).collect();
    held.sort_unstable();
    held
}

fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Chooses the texel's method among [`CANDIDATES`], preferring `given`.
pub(crate) fn choose(
    capture: &TexelCapture,
    sets: &[LightSet],
    given: Interpolation,
) -> Result<Chosen, TriangulationError> {
    let reference = CANDIDATES
        .iter()
        .position(|&(vb, rec, prior)| {
            (vb, rec, prior) == (given.view_blend, given.reciprocity, given.prior)
        })
        .unwrap_or(0);
    let held = held_out(capture);
    let keep = |m: usize| held.binary_search(&m).is_err();
    let fit = fit_capture(capture, &keep);
    let given_chosen = |fit| Chosen {
        index: reference as u8,
        method: Interpolation {
            selection: Selection::Fixed,
            ..given
        },
        fit,
    };
    if held.is_empty() {
        return Ok(given_chosen(fit));
    }
    // The held-back samples: (view, light index) with a measured value, an even stride
    // through each held-back view's lights.
    let n_lights: usize = held
        .iter()
        .map(|&m| capture.light_sets[capture.light_set_of_view[m]].len())
        .sum();
    let stride = n_lights.div_ceil(MAX_PAIRS).max(1);
    let mut pairs = Vec::new();
    for &m in &held {
        let lights = &capture.light_sets[capture.light_set_of_view[m]];
        for k in (0..lights.len()).step_by(stride) {
            if lights[k].z < MIN_COS {
                continue;
            }
            if let Some(rho) = (capture.sample)(m, k) {
                let (v, l) = (capture.views[m], lights[k]);
                pairs.push((v, l, rho));
                // By reciprocity the same sample measures the swapped pair, with its light
                // between the LEDs and its view among the LEDs: the kind of target the
                // grid has everywhere (at the pair as measured, each kept view's light
                // blend is exact at the LED, which flatters the forward estimate).
                if v.z >= MIN_COS {
                    pairs.push((l, v, rho.map(|c| c * v.z / l.z)));
                }
            }
        }
    }
    if pairs.is_empty() {
        return Ok(given_chosen(fit));
    }
    let usable = fit.filter(|f| f.explained >= MIN_EXPLAINED);
    let plain = Samples::new(capture, sets, Quantity::Fr, None, &keep);
    let with_fit = usable.map(|f| Samples::new(capture, sets, Quantity::Fr, Some(&f), &keep));
    let views = Views::new(capture, &|m| keep(m) && plain.any_valid(m));
    if views.unique.len() < 3 {
        return Ok(given_chosen(fit));
    }
    let mut errors = [f64::INFINITY; CANDIDATES.len()];
    for (index, error) in errors.iter_mut().enumerate() {
        let method = candidate(index);
        let (samples, prior) = match (method.prior, &with_fit) {
            (Prior::None, _) => (&plain, None),
            (Prior::Fit, Some(s)) => (s, usable.as_ref()),
            (Prior::Fit, None) => continue,
        };
        let blender = ViewBlender::new(samples, &views, method.view_blend)?;
        *error = pairs
            .iter()
            .map(|&(v, l, rho)| {
                let got = predict(&blender, method.reciprocity, prior, v, l);
                (0..3).map(|c| (got[c] - rho[c]).powi(2)).sum::<f64>()
            })
            .sum();
    }
    let best = (0..CANDIDATES.len())
        .min_by(|&a, &b| errors[a].total_cmp(&errors[b]))
        .unwrap_or(reference);
    let index = if errors[best] < (1.0 - MARGIN) * errors[reference] {
        best
    } else {
        reference
    };
    if index == reference {
        return Ok(given_chosen(fit));
    }
    Ok(Chosen {
        index: index as u8,
        method: candidate(index),
        fit,
    })
}

/// A candidate's estimate of rho at one pair: the forward estimate, blended with the
/// reciprocal one as the grid's reciprocal blend does, plus the prior.
fn predict(
    blender: &ViewBlender,
    reciprocity: bool,
    prior: Option<&Fit>,
    view: glam::DVec3,
    light: glam::DVec3,
) -> [f64; 3] {
    let exact = |e: f64| if e < 1e-12 { 0.0 } else { e };
    let forward = blender.at(view, light);
    let reciprocal = if reciprocity && view.z >= MIN_COS {
        blender.at(light, view)
    } else {
        None
    };
    // In f_r: forward at (v, l) and, by reciprocity, the estimate at (l, v).
    let fr = match (forward, reciprocal) {
        (Some((f, _, ef)), Some((r, _, er))) => {
            let (ef, er) = (exact(ef), exact(er));
            let (wf, wr) = if ef == 0.0 {
                (1.0, 0.0)
            } else if er == 0.0 {
                (0.0, 1.0)
            } else {
                (1.0 / (ef * ef), 1.0 / (er * er))
            };
            std::array::from_fn(|c| (wf * f[c] + wr * r[c]) / (wf + wr))
        }
        (Some((f, _, _)), None) | (None, Some((f, _, _))) => f,
        (None, None) => [0.0; 3],
    };
    let base = prior.map_or([0.0; 3], |f| f.eval(view, light));
    std::array::from_fn(|c| ((fr[c] + base[c]) * light.z).max(0.0))
}
