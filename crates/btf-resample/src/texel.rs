//! One texel's interpolation as callers ask for it: the method as given, chosen for the
//! texel by its held-out views (`select`), or with the prior chosen per ring of target
//! views (`rings`), with the texel's reflectance fit where the method needs one, then the
//! interpolation itself (`interpolate`). A module of its own so that the selections, which
//! run the interpolation's parts, and the interpolation do not depend on each other in a
//! circle.

use crate::fit::{Fit, MAX_FIT_SAMPLES};
use crate::interpolate::{
    Interpolation, LightSet, MIN_EXPLAINED, Prior, Samples, Selection, TexelCapture, TexelResult,
    blend_targets, fit_capture, interpolate_with, light_sets,
};
use btf_core::interp::TriangulationError;
use glam::DVec3;

/// Interpolates one texel onto `grid` (unit vectors, used for views and lights alike):
/// `out[light + view * n]` receives linear RGB rho.
pub fn interpolate_texel(
    capture: &TexelCapture,
    grid: &[DVec3],
    method: Interpolation,
    out: &mut [[f64; 3]],
) -> Result<TexelResult, TriangulationError> {
    let n = grid.len();
    assert_eq!(out.len(), n * n, "one texel's output");
    assert!(method.check().is_ok(), "callers check the method first");
    assert_eq!(capture.views.len(), capture.light_set_of_view.len());
    let sets = light_sets(capture)?;
    let full_fit = || fit_capture(capture, &|_| true, MAX_FIT_SAMPLES, None);
    let (method, fit, choice) = match method.selection {
        Selection::Fixed => (
            method,
            (method.prior == Prior::Fit).then(full_fit).flatten(),
            None,
        ),
        Selection::HeldOut => {
            let chosen = crate::select::choose(capture, &sets, method)?;
            (chosen.method, chosen.fit, Some(chosen.index))
        }
        Selection::ViewRings => {
            return by_view_rings(capture, &sets, grid, method, full_fit(), out);
        }
    };
    let mut result = interpolate_with(capture, &sets, grid, method, fit, out)?;
    result.choice = choice;
    Ok(result)
}

/// The method as given with the prior chosen per ring of target views (`rings`): the
/// residual against the texel's `fit` where the choice takes it, the measurements elsewhere.
pub(crate) fn by_view_rings(
    capture: &TexelCapture,
    sets: &[LightSet],
    grid: &[DVec3],
    method: Interpolation,
    fit: Option<Fit>,
    out: &mut [[f64; 3]],
) -> Result<TexelResult, TriangulationError> {
    let Some(usable) = fit.filter(|f| f.explained >= MIN_EXPLAINED) else {
        let plain = Interpolation {
            prior: Prior::None,
            ..method
        };
        let mut result = interpolate_with(capture, sets, grid, plain, fit, out)?;
        result.prior_rings = Some(0);
        return Ok(result);
    };
    let plain = Samples::new(capture, sets, method.quantity, None, &|_| true);
    let residual = Samples::new(capture, sets, method.quantity, Some(&usable), &|_| true);
    let choice = crate::rings::choose(capture, &plain, &residual, grid, method, &usable)?;
    let without: Vec<bool> = choice.with_prior.iter().map(|w| !w).collect();
    let kinds: Vec<(&Samples, &[bool])> = [
        (&residual, choice.with_prior.as_slice()),
        (&plain, without.as_slice()),
    ]
    .into_iter()
    .filter(|(_, rows)| rows.contains(&true))
    .collect();
    let mut result = blend_targets(capture, grid, method, Some(&usable), &kinds, out)?;
    result.fit = fit;
    result.prior_rings = Some(choice.mask);
    Ok(result)
}

/// A worker's buffers, reused from one texel to the next (a fresh one per texel was page
/// faults, a tenth of a run's time in the kernel): the texel's samples and its output.
#[derive(Default)]
pub(crate) struct TexelScratch {
    pub(crate) samples: Vec<Option<[f32; 3]>>,
    pub(crate) rgb: Vec<[f64; 3]>,
}

impl TexelScratch {
    /// Bytes of a worker's scratch for `n_images` samples and `n_angles` outputs.
    pub(crate) fn bytes(n_images: u64, n_angles: u64) -> u64 {
        n_images * std::mem::size_of::<Option<[f32; 3]>>() as u64
            + n_angles * std::mem::size_of::<[f64; 3]>() as u64
    }
}

/// Bytes a tile holds per texel for the whole tile: its samples (one RGB f32 per image,
/// image-major), its values in the store's layout, and its coverage fractions (kept for the
/// run, `resample::TexelOutput::fractions`).
pub(crate) fn tile_bytes_per_texel(n_images: u64, n_values: u64) -> u64 {
    n_images * crate::scratch::SAMPLE_BYTES
        + n_values * std::mem::size_of::<f32>() as u64
        + FRACTION_BYTES
}

/// Bytes of one texel's coverage fractions.
pub(crate) const FRACTION_BYTES: u64 = std::mem::size_of::<[f32; 4]>() as u64;
