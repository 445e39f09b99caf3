//! Colour: linear RGB, analog BT.601 YUV, and the colour models of the Bonn DFMF files.
//!
//! Colour model 11 (what UBO2014 uses, and what our compressor factorizes) stores
//! `c0 = ln(Y + eps)`, `c1 = U / (Y + eps)`, `c2 = V / (Y + eps)` with `eps = 1e-5`, and decodes
//! as `Y = exp(c0) - eps`, `U = c1 exp(c0)`, `V = c2 exp(c0)` (Bonn's reference semantics).
//!
//! The model assumes non-negative radiance. Measured values can dip below zero (sensor noise
//! around black), where `ln` is undefined and the ratios unbounded, so [`encode_model11`]
//! clamps each RGB component to zero first. For non-negative RGB the chroma ratios are then
//! bounded by the BT.601 primaries, `-0.49 <= U/Y <= 3.83` and `-0.88 <= V/Y <= 2.06`, and
//! `c0 >= ln(eps)`, so every finite input encodes to finite, well-scaled values.

/// The offset of colour model 11, fixed by the format (not stored in files).
pub const MODEL11_EPS: f64 = 1e-5;

/// Linear RGB to analog BT.601 YUV.
pub fn rgb_to_yuv([r, g, b]: [f64; 3]) -> [f64; 3] {
    [
        0.299 * r + 0.587 * g + 0.114 * b,
        -0.14713 * r - 0.28886 * g + 0.436 * b,
        0.615 * r - 0.51499 * g - 0.10001 * b,
    ]
}

/// The coefficients of the Bonn decoders' YUV -> RGB: R = Y + a V, G = Y - b U - c V,
/// B = Y + d U, as [a, b, c, d]. Each is exactly representable to the same f32 whether
/// rounded from its decimal or from this f64 (tested), so the renderer's f32 decode and the
/// shader's literals agree with it bit for bit.
pub const YUV_TO_RGB: [f64; 4] = [1.13983, 0.39465, 0.5806, 2.03211];

/// Analog BT.601 YUV to linear RGB, with the coefficients of the Bonn decoders.
pub fn yuv_to_rgb([y, u, v]: [f64; 3]) -> [f64; 3] {
    let [a, b, c, d] = YUV_TO_RGB;
    [y + a * v, y - b * u - c * v, y + d * u]
}

/// Linear RGB to colour model 11 channels (Ylog, U/Y, V/Y); negative components count as 0.
///
/// Non-finite input gives non-finite output: masking bad samples is the caller's job, and
/// hiding a NaN here would hide a bug upstream.
pub fn encode_model11(rgb: [f64; 3]) -> [f64; 3] {
    let [y, u, v] = rgb_to_yuv(rgb.map(|c| if c < 0.0 { 0.0 } else { c }));
    // Y of non-negative RGB is non-negative up to rounding; the max keeps ln defined.
    let y_eps = y.max(0.0) + MODEL11_EPS;
    [y_eps.ln(), u / y_eps, v / y_eps]
}

/// Colour model 11 channels back to linear RGB, without clamping (HDR values stay HDR).
pub fn decode_model11([c0, c1, c2]: [f64; 3]) -> [f64; 3] {
    let scale = c0.exp();
    yuv_to_rgb([scale - MODEL11_EPS, c1 * scale, c2 * scale])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn max_abs_diff(a: [f64; 3], b: [f64; 3]) -> f64 {
        (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max)
    }

    #[test]
    fn the_f32_decoders_coefficients_are_these_rounded() {
        // shade.rs and shaders/render.wgsl write them as f32 literals.
        assert_eq!(
            YUV_TO_RGB.map(|x| x as f32),
            [1.13983f32, 0.39465, 0.5806, 2.03211]
        );
        assert_eq!(MODEL11_EPS as f32, 1e-5f32);
    }

    #[test]
    fn yuv_matrices_are_inverse_to_the_precision_of_the_coefficients() {
        for rgb in [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.2, 0.5, 0.9],
        ] {
            // The published coefficients are rounded to 5 digits, so they invert to ~1e-5.
            assert!(max_abs_diff(yuv_to_rgb(rgb_to_yuv(rgb)), rgb) < 2e-5);
        }
    }

    #[test]
    fn model11_round_trip_over_the_hdr_range() {
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..10_000 {
            let scale = 10f64.powf(next() * 12.0 - 6.0); // 1e-6 .. 1e6
            let rgb = [next() * scale, next() * scale, next() * scale];
            let back = decode_model11(encode_model11(rgb));
            let peak = rgb.iter().copied().fold(0.0, f64::max);
            assert!(
                max_abs_diff(back, rgb) <= 3e-5 * peak + 1e-12,
                "{rgb:?} -> {back:?}"
            );
        }
    }

    #[test]
    fn zero_and_negative_luminance_stay_finite() {
        let black = encode_model11([0.0, 0.0, 0.0]);
        assert_eq!(black, [MODEL11_EPS.ln(), 0.0, 0.0]);
        assert!(decode_model11(black).iter().all(|c| c.abs() < 1e-15));
        for rgb in [
            [-1.0, -2.0, -3.0],
            [-1e30, 0.5, 0.0],
            [0.0, 0.0, 1e-30],
            [-0.0, -0.0, 1.0],
        ] {
            let c = encode_model11(rgb);
            assert!(c.iter().all(|x| x.is_finite()), "{rgb:?} -> {c:?}");
            // The chroma ratios stay inside the bounds of the BT.601 primaries.
            assert!(
                (-0.5..=3.84).contains(&c[1]) && (-0.88..=2.06).contains(&c[2]),
                "{c:?}"
            );
        }
        // Pure blue has the largest U/Y: the documented bound.
        let blue = encode_model11([0.0, 0.0, 1.0]);
        assert!((blue[1] - 0.436 / 0.114).abs() < 1e-3);
    }
}
