//! Seeded, position-addressable randomness: a 64-bit integer hash, value noise and cell
//! (Worley) noise, all pure functions of (seed, position).
//!
//! These are written out here rather than taken from a crate on purpose: the ground truth
//! must be evaluable at any point, in any order, from any thread, and must never change
//! when a dependency is upgraded. A stream RNG gives none of that; a fixed hash does.

/// SplitMix64's finalizer: a bijective 64-bit mix with good avalanche.
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hashes a seed and a list of integer coordinates.
pub fn hash(seed: u64, coords: &[i64]) -> u64 {
    coords
        .iter()
        .fold(mix64(seed ^ 0x9e37_79b9_7f4a_7c15), |h, &c| {
            mix64(h ^ (c as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15))
        })
}

/// A uniform value in [0, 1) from a hash (53 bits).
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// A standard normal value from two independent hashes (Box-Muller).
pub fn gaussian(h1: u64, h2: u64) -> f64 {
    // 1 - unit is in (0, 1], so the logarithm is finite.
    let r = (-2.0 * (1.0 - unit(h1)).ln()).sqrt();
    r * (std::f64::consts::TAU * unit(h2)).cos()
}

/// Smooth value noise in [0, 1] at (x, y), with lattice spacing 1: hashed lattice values
/// blended with the quintic fade `6t^5 - 15t^4 + 10t^3`, so it is C2 everywhere.
pub fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (fade(x - x0), fade(y - y0));
    let (ix, iy) = (x0 as i64, y0 as i64);
    let v = |dx: i64, dy: i64| unit(hash(seed, &[ix + dx, iy + dy]));
    let top = v(0, 0) + (v(1, 0) - v(0, 0)) * fx;
    let bottom = v(0, 1) + (v(1, 1) - v(0, 1)) * fx;
    top + (bottom - top) * fy
}

fn fade(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// The cell of the nearest feature point in Worley noise with unit cells: each lattice
/// cell holds one feature point at a hashed position; returns that cell's coordinates.
/// Clumps of fibres are the regions that share a nearest feature point.
pub fn worley_cell(seed: u64, x: f64, y: f64) -> [i64; 2] {
    let (cx, cy) = (x.floor() as i64, y.floor() as i64);
    let mut best = (f64::INFINITY, [cx, cy]);
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (i, j) = (cx + dx, cy + dy);
            let h = hash(seed, &[i, j]);
            let fx = i as f64 + unit(h);
            let fy = j as f64 + unit(mix64(h));
            let d2 = (fx - x) * (fx - x) + (fy - y) * (fy - y);
            if d2 < best.0 {
                best = (d2, [i, j]);
            }
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_bounded_and_continuous() {
        for k in 0..1000 {
            let (x, y) = (k as f64 * 0.137 - 50.0, k as f64 * 0.071 - 20.0);
            let v = value_noise(3, x, y);
            assert!((0.0..=1.0).contains(&v));
            assert_eq!(v, value_noise(3, x, y));
            assert!((value_noise(3, x + 1e-9, y) - v).abs() < 1e-7, "continuous");
        }
        assert_ne!(value_noise(3, 0.5, 0.5), value_noise(4, 0.5, 0.5));
        // Lattice values are exact at integer points.
        assert_eq!(value_noise(3, 2.0, -1.0), unit(hash(3, &[2, -1])));
    }

    #[test]
    fn gaussian_has_unit_variance() {
        let n = 200_000;
        let xs: Vec<f64> = (0..n)
            .map(|i| gaussian(hash(1, &[i, 0]), hash(1, &[i, 1])))
            .collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.01 && (var - 1.0).abs() < 0.02,
            "mean {mean} var {var}"
        );
        assert!(xs.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn worley_cells_are_nearby_and_stable() {
        for k in 0..500 {
            let (x, y) = (k as f64 * 0.31, k as f64 * -0.17);
            let [i, j] = worley_cell(9, x, y);
            assert!((i as f64 - x.floor()).abs() <= 1.0 && (j as f64 - y.floor()).abs() <= 1.0);
        }
    }
}
