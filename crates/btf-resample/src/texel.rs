//! One texel's interpolation as callers ask for it: the method as given, or chosen for the
//! texel by its held-out views (`select`), with the texel's reflectance fit where the method
//! needs one, then the interpolation itself (`interpolate`). A module of its own so that the
//! selection, which runs the interpolation's parts, and the interpolation do not depend on
//! each other in a circle.

use crate::fit::MAX_FIT_SAMPLES;
use crate::interpolate::{
    Interpolation, Prior, Selection, TexelCapture, TexelResult, fit_capture, interpolate_with,
    light_sets,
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
    let (method, fit, choice) = match method.selection {
        Selection::Fixed => {
            let fit = (method.prior == Prior::Fit)
                .then(|| fit_capture(capture, &|_| true, MAX_FIT_SAMPLES, None))
                .flatten();
            (method, fit, None)
        }
        Selection::HeldOut => {
            let chosen = crate::select::choose(capture, &sets, method)?;
            (chosen.method, chosen.fit, Some(chosen.index))
        }
    };
    let mut result = interpolate_with(capture, &sets, grid, method, fit, out)?;
    result.choice = choice;
    Ok(result)
}
