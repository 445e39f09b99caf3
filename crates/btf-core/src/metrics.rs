//! Error metrics that every stage reports: RMSE, relative L2, PSNR, and PSNR in log space.
//!
//! All take the approximation first and the reference second, as equal-length slices, and
//! accumulate in f64. A length mismatch is a bug in the caller (an `assert!`), not bad input.

/// Root mean square error.
pub fn rmse(approx: &[f64], reference: &[f64]) -> f64 {
    assert_eq!(
        approx.len(),
        reference.len(),
        "metric inputs differ in length"
    );
    if approx.is_empty() {
        return 0.0;
    }
    let sum: f64 = approx
        .iter()
        .zip(reference)
        .map(|(a, b)| (a - b) * (a - b))
        .sum();
    (sum / approx.len() as f64).sqrt()
}

/// Relative L2 error `||a - b|| / ||b||`; 0 when both are zero, infinite when only `b` is.
pub fn rel_l2(approx: &[f64], reference: &[f64]) -> f64 {
    assert_eq!(
        approx.len(),
        reference.len(),
        "metric inputs differ in length"
    );
    rel_l2_pairs(approx.iter().copied().zip(reference.iter().copied()))
}

/// [`rel_l2`] over (approximation, reference) pairs, for data that is not one slice (RGB
/// triples, images, texels decoded one at a time). This is the "relative RMSE" every stage
/// reports: the mean over values cancels in the ratio.
pub fn rel_l2_pairs(pairs: impl IntoIterator<Item = (f64, f64)>) -> f64 {
    let mut sum = RelL2::default();
    for (a, b) in pairs {
        sum.add(a, b);
    }
    sum.value()
}

/// The running sums of [`rel_l2`]: squared error and squared reference.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RelL2 {
    /// Sum of (approximation - reference)^2.
    pub err2: f64,
    /// Sum of reference^2.
    pub ref2: f64,
}

impl RelL2 {
    /// Adds one (approximation, reference) pair.
    pub fn add(&mut self, approx: f64, reference: f64) {
        self.err2 += (approx - reference) * (approx - reference);
        self.ref2 += reference * reference;
    }

    /// `sqrt(err2 / ref2)`; 0 when the error is zero, infinite when only the reference is.
    pub fn value(&self) -> f64 {
        if self.err2 == 0.0 {
            0.0
        } else {
            (self.err2 / self.ref2).sqrt()
        }
    }
}

/// Peak signal-to-noise ratio in dB for a given peak value; infinite for identical inputs.
pub fn psnr(approx: &[f64], reference: &[f64], peak: f64) -> f64 {
    20.0 * (peak / rmse(approx, reference)).log10()
}

/// Decades of dynamic range kept by [`log_psnr`] below the reference's maximum.
pub const LOG_PSNR_DECADES: f64 = 5.0;

/// PSNR in log space for HDR data.
///
/// Both inputs are mapped by `t(x) = log10(clamp(x, lo, hi))` with `hi` the largest
/// reference value and `lo = hi * 10^-5`, then compared by PSNR with peak `5` (the width of
/// the kept range). A relative error reads the same at every brightness, which is what
/// plain PSNR fails at when a highlight is 1e4 times the diffuse level. Negative and NaN
/// values map to `lo`, so a metric never turns NaN.
pub fn log_psnr(approx: &[f64], reference: &[f64]) -> f64 {
    let hi = reference
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(0.0, f64::max);
    if hi <= 0.0 {
        return if approx.iter().all(|&a| a.is_nan() || a <= 0.0) {
            f64::INFINITY
        } else {
            0.0
        };
    }
    let lo = hi * 10f64.powf(-LOG_PSNR_DECADES);
    let t = |x: f64| {
        if x.is_nan() {
            lo.log10()
        } else {
            x.clamp(lo, hi).log10()
        }
    };
    let ta: Vec<f64> = approx.iter().map(|&x| t(x)).collect();
    let tb: Vec<f64> = reference.iter().map(|&x| t(x)).collect();
    psnr(&ta, &tb, LOG_PSNR_DECADES)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_on_known_values() {
        let b = [1.0, 2.0, 3.0, 4.0];
        let a = [1.0, 2.0, 3.0, 6.0];
        assert_eq!(rmse(&a, &b), 1.0);
        assert!((rel_l2(&a, &b) - 2.0 / 30f64.sqrt()).abs() < 1e-15);
        assert!((psnr(&a, &b, 10.0) - 20.0).abs() < 1e-12);
        assert_eq!(psnr(&b, &b, 1.0), f64::INFINITY);
        assert_eq!(rel_l2(&[0.0], &[0.0]), 0.0);
        assert_eq!(rel_l2(&[1.0], &[0.0]), f64::INFINITY);
    }

    #[test]
    fn log_psnr_sees_relative_error_at_every_level() {
        // A 1 % error on a dim value and on a value 1e4 brighter cost the same in log space.
        let reference = [1e-2, 1e2];
        let dim_off = log_psnr(&[0.99e-2, 1e2], &reference);
        let bright_off = log_psnr(&[1e-2, 0.99e2], &reference);
        assert!((dim_off - bright_off).abs() < 1e-9);
        assert!(log_psnr(&[f64::NAN, -1.0], &reference).is_finite());
        assert_eq!(log_psnr(&reference, &reference), f64::INFINITY);
    }
}
