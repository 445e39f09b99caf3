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

use crate::fit::{Fit, MAX_FIT_SAMPLES};
use crate::interpolate::{
    Interpolation, LightSet, LightValue, MIN_COS, MIN_EXPLAINED, Prior, Quantity, Samples,
    Selection, TexelCapture, ViewBlend, ViewBlender, ViewMesh, Views, fit_capture,
    reciprocal_weights,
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
/// At most this many held-out samples are predicted per texel (each both ways round).
const MAX_PAIRS: usize = 240;
/// Samples of the fit the candidates are scored with.
const SCORING_FIT_SAMPLES: usize = 200;
/// The seed of the held-out draw.
const SEED: u64 = 0x005e_ed0f_c0ff_ee00;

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
    // The fit the candidates are scored with sees the kept views only; a smaller one, as it
    // only has to rank them. The texel's own fit, on every view, is made once the choice
    // needs it.
    let fit = fit_capture(capture, &keep, SCORING_FIT_SAMPLES, None);
    let full_fit = || fit_capture(capture, &|_| true, MAX_FIT_SAMPLES, fit.as_ref());
    let given_chosen = || Chosen {
        index: reference as u8,
        method: Interpolation {
            selection: Selection::Fixed,
            ..given
        },
        fit: full_fit(),
    };
    if held.is_empty() {
        return Ok(given_chosen());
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
                pairs.push((capture.views[m], lights[k], rho));
            }
        }
    }
    if pairs.is_empty() {
        return Ok(given_chosen());
    }
    let usable = fit.filter(|f| f.explained >= MIN_EXPLAINED);
    let plain = Samples::new(capture, sets, Quantity::Fr, None, &keep);
    let with_fit = usable.map(|f| Samples::new(capture, sets, Quantity::Fr, Some(&f), &keep));
    let views = Views::new(capture, &|m| keep(m) && plain.any_valid(m));
    if views.unique.len() < 3 {
        return Ok(given_chosen());
    }
    let mesh = ViewMesh::new(&views)?;
    // Per (samples, view blend), the estimates at every held-out pair both ways round, once:
    // the candidates with and without reciprocity read the same two.
    let mut errors = [f64::INFINITY; CANDIDATES.len()];
    for (prior_kind, view_blend) in [
        (Prior::None, ViewBlend::Aligned),
        (Prior::Fit, ViewBlend::Aligned),
        (Prior::None, ViewBlend::Separable),
        (Prior::Fit, ViewBlend::Separable),
    ] {
        let (samples, prior) = match (prior_kind, &with_fit) {
            (Prior::None, _) => (&plain, None),
            (Prior::Fit, Some(s)) => (s, usable.as_ref()),
            (Prior::Fit, None) => continue,
        };
        let blender = ViewBlender::new(samples, &views, &mesh, view_blend);
        let (mut with_rec, mut without) = (0.0, 0.0);
        for &(v, l, rho) in &pairs {
            let (there, back) = (blender.at(v, l), blender.at(l, v));
            let base = prior.map_or([0.0; 3], |f| f.eval(v, l));
            // The sample as measured, at (v, l), and by reciprocity at (l, v), where the
            // light lies between the LEDs as on the grid: f_r is the same, rho scales by
            // the cosine of the other direction.
            let mut add = |forward: LightValue, reciprocal: LightValue, cos_l: f64, cos_v: f64| {
                let want = rho.map(|c| c * cos_l / l.z);
                let err = |fr: [f64; 3]| {
                    (0..3)
                        .map(|c| (((fr[c] + base[c]) * cos_l).max(0.0) - want[c]).powi(2))
                        .sum::<f64>()
                };
                without += err(blend(forward, None));
                with_rec += err(blend(
                    forward,
                    (cos_v >= MIN_COS).then_some(reciprocal).flatten(),
                ));
            };
            add(there, back, l.z, v.z);
            if v.z >= MIN_COS {
                add(back, there, v.z, l.z);
            }
        }
        for (index, error) in errors.iter_mut().enumerate() {
            let (vb, rec, p) = CANDIDATES[index];
            if (vb, p) == (view_blend, prior_kind) {
                *error = if rec { with_rec } else { without };
            }
        }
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
        return Ok(given_chosen());
    }
    Ok(Chosen {
        index: index as u8,
        method: candidate(index),
        fit: full_fit(),
    })
}

/// The estimate in f_r of a pair from its forward estimate and, with reciprocity, the
/// reciprocal one, weighted as the grid's reciprocal blend weights them.
fn blend(forward: LightValue, reciprocal: LightValue) -> [f64; 3] {
    let exact = |e: f64| if e < 1e-12 { 0.0 } else { e };
    match (forward, reciprocal) {
        (Some((f, _, ef)), Some((r, _, er))) => {
            let (wf, wr) = reciprocal_weights(exact(ef), exact(er));
            std::array::from_fn(|c| (wf * f[c] + wr * r[c]) / (wf + wr))
        }
        (Some((f, _, _)), None) | (None, Some((f, _, _))) => f,
        (None, None) => [0.0; 3],
    }
}
