//! Choosing, per texel and ring of target views, whether the interpolation blends the
//! residual against the texel's fit or the measurements themselves (`--selection
//! view-rings`), by predicting each sampled measurement at its reciprocal pair.
//!
//! The fit's shape between the measured views is right for one fabric and wrong for
//! another: on the felt-like test material, at 4 turntable steps, the prior doubles the
//! error of the view rings from 11 to 52.5 degrees and lowers that of the grazing rings
//! (docs/benchmarks.md). The blends are linear, so the prior can be taken for some target
//! views and not for others; what is needed is a judge from the data.
//!
//! Held-back views are a biased judge here: the cameras stand on one arc per turntable
//! step, so a held-back view is bridged from its neighbours on the arc, 7.5 degrees away in
//! elevation, while the grid's targets lie between the arcs, up to half a turntable step
//! away in azimuth (held-back views chose against the fit at the default material's
//! grazing ring, where it lowers the grid's error by a tenth). Reciprocity gives each
//! measurement a second place instead: f_r(v, l) = f_r(l, v), and an LED direction `l`
//! lies between the arcs as the grid's targets do. The forward estimate at (l, v) reads
//! the views around `l` at the lights around `v`, never the sample (v, l) itself (no
//! measured view stands at an LED), so predicting a stride of the texel's measurements at
//! their reciprocal pairs, with and without the prior, scores the two on the grid's own
//! task without holding anything back. The errors are summed per ring of the target view
//! (the LED's elevation), and a ring takes the other prior only where it predicts clearly
//! better ([`MARGIN`], as the held-out selection). The fit is made on every measurement,
//! the one scored among them: one sample of hundreds moves a fit of 25 parameters little.
//!
//! On a material that is not reciprocal both candidates are scored against the same
//! mismatch; the reciprocity residual of the run says how large it is.

use crate::fit::Fit;
use crate::interpolate::{
    Interpolation, MIN_COS, Prior, Samples, TexelCapture, ViewBlender, ViewMesh, Views,
};
use crate::select::MARGIN;
use btf_core::interp::TriangulationError;
use glam::DVec3;

/// At most this many measurements are predicted at their reciprocal pairs per texel (each
/// with and without the prior): about a hundred per ring of the UBO2014 grid.
pub const MAX_PAIRS: usize = 1200;

/// A ring scored on fewer pairs than this is judged with its neighbours.
const MIN_RING_PAIRS: u64 = 50;

/// Grids with more theta rings than this cannot record the choice in the texel table (one
/// bit per ring in an f32, exact below 2^24).
pub const MAX_RINGS: usize = 24;

/// The choice of one texel: whether each grid direction, as a target view, takes the prior,
/// and the same per theta ring as bits (ring `r` ascending in theta: bit `r`).
pub(crate) struct RingChoice {
    pub with_prior: Vec<bool>,
    pub mask: u64,
}

/// The distinct view elevations of `grid` in degrees, ascending (matched to 1e-6 degrees),
/// and the ring of each direction.
pub(crate) fn view_rings(grid: &[DVec3]) -> (Vec<f64>, Vec<usize>) {
    let thetas: Vec<f64> = grid
        .iter()
        .map(|d| d.z.clamp(-1.0, 1.0).acos().to_degrees())
        .collect();
    btf_core::grid::theta_rings_of(&thetas)
}

/// The ring a target view of elevation `t` (degrees) is scored for: the nearest, if `t`
/// lies within half the gap to the ring's neighbour on its side (beyond the outer rings,
/// half the gap between the last two); `None` outside every ring's band.
fn ring_band(rings: &[f64], t: f64) -> Option<usize> {
    let r =
        (0..rings.len()).min_by(|&a, &b| (rings[a] - t).abs().total_cmp(&(rings[b] - t).abs()))?;
    if rings.len() == 1 {
        return Some(r);
    }
    let gap = |a: usize, b: usize| rings[b] - rings[a];
    let half = if t >= rings[r] {
        if r + 1 < rings.len() {
            gap(r, r + 1)
        } else {
            gap(r - 1, r)
        }
    } else if r > 0 {
        gap(r - 1, r)
    } else {
        gap(0, 1)
    } / 2.0;
    ((t - rings[r]).abs() <= half + 1e-9).then_some(r)
}

/// Chooses, per ring of the grid's target views, whether the texel's interpolation takes
/// the prior `fit` (preferring the prior of `given`, the method as given).
/// `plain` and `residual` are the texel's samples without and with the prior.
pub(crate) fn choose(
    capture: &TexelCapture,
    plain: &Samples,
    residual: &Samples,
    grid: &[DVec3],
    given: Interpolation,
    fit: &Fit,
) -> Result<RingChoice, TriangulationError> {
    let (rings, ring_of) = view_rings(grid);
    let prefer = given.prior == Prior::Fit;
    let chosen = |per_ring: &[bool]| RingChoice {
        with_prior: ring_of.iter().map(|&r| per_ring[r]).collect(),
        mask: (0..rings.len().min(64))
            .filter(|&r| per_ring[r])
            .map(|r| 1u64 << r)
            .sum(),
    };
    let errors = ring_errors(capture, plain, residual, given, fit, &rings)?;
    // A ring with too few scored pairs to judge by (no LED ring near it, or the few LEDs
    // near the zenith) adds the sums of its nearest well-scored rings below and above.
    let scored = |r: usize| errors[r].n >= MIN_RING_PAIRS;
    let mut per_ring = vec![prefer; rings.len()];
    for (r, choice) in per_ring.iter_mut().enumerate() {
        let mut score = errors[r];
        if !scored(r) {
            if let Some(k) = (0..r).rev().find(|&k| scored(k)) {
                score.add(&errors[k]);
            }
            if let Some(k) = (r + 1..rings.len()).find(|&k| scored(k)) {
                score.add(&errors[k]);
            }
        }
        *choice = match (prefer, score.clearly_better()) {
            (true, Some(false)) => false,
            (false, Some(true)) => true,
            _ => prefer,
        };
    }
    Ok(chosen(&per_ring))
}

/// The reciprocal predictions of one ring (or several pooled): the sums of their squared
/// errors in rho without and with the prior, of the squared per-pair differences of the
/// two, of the squared measurements, and the number of pairs.
#[derive(Clone, Copy, Debug, Default)]
struct RingScore {
    plain: f64,
    prior: f64,
    diff2: f64,
    energy: f64,
    n: u64,
}

impl RingScore {
    fn add(&mut self, o: &RingScore) {
        self.plain += o.plain;
        self.prior += o.prior;
        self.diff2 += o.diff2;
        self.energy += o.energy;
        self.n += o.n;
    }

    /// Whether one candidate predicts clearly better (`Some(true)`: with the prior): lower
    /// by [`MARGIN`] of the other's error, by more than [`Z`] standard errors of the paired
    /// difference (at the device's 24 turntable steps the two differ by a few per cent, and
    /// a choice on noise would cost as often as it gains), and by more than [`MATERIAL`] of
    /// the measurements' own energy (two predictions both within a per cent of the data say
    /// nothing of the targets between the samples, where a lobe may lie that no scored pair
    /// reaches). `None`: neither.
    fn clearly_better(&self) -> Option<bool> {
        if self.n < 2 {
            return None;
        }
        let n = self.n as f64;
        let d = self.plain - self.prior;
        if d.abs() <= MATERIAL * self.energy {
            return None;
        }
        let variance = ((self.diff2 - d * d / n) / (n - 1.0)).max(0.0);
        let se_sum = (n * variance).sqrt();
        if d.abs() <= Z * se_sum {
            return None;
        }
        if self.prior < (1.0 - MARGIN) * self.plain {
            Some(true)
        } else if self.plain < (1.0 - MARGIN) * self.prior {
            Some(false)
        } else {
            None
        }
    }
}

/// Standard errors by which one candidate's summed error must lie below the other's.
const Z: f64 = 2.0;
/// The least difference of the two summed squared errors that counts, as a share of the
/// scored measurements' squared sum (a relative RMS error of 1 %).
const MATERIAL: f64 = 1e-4;

/// Per ring, the reciprocal predictions' scores.
fn ring_errors(
    capture: &TexelCapture,
    plain: &Samples,
    residual: &Samples,
    given: Interpolation,
    fit: &Fit,
    rings: &[f64],
) -> Result<Vec<RingScore>, TriangulationError> {
    let mut errors = vec![RingScore::default(); rings.len()];
    let q = given.quantity;
    let views = Views::new(capture, &|m| plain.any_valid(m));
    if views.unique.len() < 3 {
        return Ok(errors);
    }
    // The measurements scored: an even stride through every (view, light) above both
    // horizons, with the ring its reciprocal pair is scored for.
    let eligible = |m: usize, k: usize| {
        let l = capture.light_sets[capture.light_set_of_view[m]][k];
        capture.views[m].z >= MIN_COS && l.z >= MIN_COS
    };
    let n_eligible: usize = (0..capture.views.len())
        .map(|m| {
            (0..capture.light_sets[capture.light_set_of_view[m]].len())
                .filter(|&k| eligible(m, k))
                .count()
        })
        .sum();
    let stride = n_eligible.div_ceil(MAX_PAIRS).max(1);
    let mut pairs = Vec::new();
    let mut index = 0usize;
    for (m, v) in capture.views.iter().enumerate() {
        let lights = &capture.light_sets[capture.light_set_of_view[m]];
        for (k, l) in lights.iter().enumerate() {
            if !eligible(m, k) {
                continue;
            }
            index += 1;
            if index % stride != 0 {
                continue;
            }
            let ring = ring_band(rings, l.z.clamp(-1.0, 1.0).acos().to_degrees());
            if let (Some(ring), Some(rho)) = (ring, (capture.sample)(m, k)) {
                pairs.push((*v, *l, rho, ring));
            }
        }
    }
    let mesh = ViewMesh::new(&views)?;
    let plain_blender = ViewBlender::new(plain, &views, &mesh, given.view_blend);
    let residual_blender = ViewBlender::new(residual, &views, &mesh, given.view_blend);
    for &(v, l, rho, ring) in &pairs {
        // The target (view l, light v): rho there is f_r times cos(theta_v).
        let want = rho.map(|c| c * v.z / l.z);
        let (Some((a, _, _)), Some((b, _, _))) =
            (plain_blender.at(l, v), residual_blender.at(l, v))
        else {
            continue;
        };
        let base = fit.eval(l, v);
        let plain_rho = q.decode(a, v.z);
        let residual_rho = q.decode(b, v.z);
        let (mut plain, mut prior) = (0.0, 0.0);
        for c in 0..3 {
            plain += (plain_rho[c].max(0.0) - want[c]).powi(2);
            prior += ((residual_rho[c] + base[c] * v.z).max(0.0) - want[c]).powi(2);
        }
        errors[ring].add(&RingScore {
            plain,
            prior,
            diff2: (plain - prior).powi(2),
            energy: want.iter().map(|w| w * w).sum(),
            n: 1,
        });
    }
    Ok(errors)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_target_view_is_scored_for_the_ring_whose_band_holds_it() {
        let rings = [0.0, 11.0, 23.5, 30.0, 75.0];
        assert_eq!(ring_band(&rings, 5.0), Some(0));
        assert_eq!(ring_band(&rings, 15.0), Some(1));
        assert_eq!(ring_band(&rings, 26.0), Some(2));
        assert_eq!(ring_band(&rings, 27.0), Some(3));
        // Beyond the last ring, half the last gap (22.5 degrees) still counts; beyond that
        // no ring is near.
        assert_eq!(ring_band(&rings, 85.0), Some(4));
        assert_eq!(ring_band(&[0.0, 60.0, 75.0], 85.0), None);
        assert_eq!(ring_band(&[45.0], 85.0), Some(0));
    }
}
