//! The single-pass sketch of Tropp, Yurtsever, Udell and Cevher (2017), fixed-rank variant,
//! with the sketched error estimate of their 2019 paper.

use crate::stream::{Real, Tile, add_into, cast, project, sketch};
use crate::{CompressError, Decomposition, ERROR_SKETCH, Run, gaussian, orthonormal_basis, svd_of};
use faer::Mat;
use faer::prelude::SolveLstsq;
use faer::reborrow::ReborrowMut;

/// Decorrelates the row sketch `Psi` from the column sketch `Omega` (same hash, other seed).
const PSI_SALT: u64 = 0x5053_495f_726f_7773;

/// One read of the active channels: `Y = A [Omega Phi]` and `W = Psi A`, then the rank-`r`
/// truncation of `Q (Psi Q)^+ W` with `k = 2 r + 1` and `l = 2 k + 1`.
pub(crate) fn run<T: Real>(
    run: &mut Run,
    r: [usize; 3],
    active: [bool; 3],
) -> Result<[Option<Decomposition>; 3], CompressError> {
    let (rows, cols) = (run.src.n_rows(), run.src.n_cols());
    let full = rows.min(cols);
    let seed = run.settings.seed;
    let s = ERROR_SKETCH;
    let k = r.map(|r| (2 * r + 1).min(full));
    let l = k.map(|k| (2 * k + 1).min(rows));
    let psi: Vec<Mat<f64>> = (0..3)
        .map(|c| {
            if active[c] {
                Mat::from_fn(l[c], rows, |i, row| gaussian(seed ^ PSI_SALT, c, row, i))
            } else {
                Mat::zeros(0, 0)
            }
        })
        .collect();
    let psi_t: Vec<Mat<T>> = psi.iter().map(cast).collect();
    let mut y: Vec<Mat<f64>> = (0..3)
        .map(|c| Mat::zeros(if active[c] { rows } else { 0 }, k[c] + s))
        .collect();
    let mut w: Vec<Mat<f64>> = (0..3)
        .map(|c| Mat::zeros(l[c], if active[c] { cols } else { 0 }))
        .collect();
    let mut norm2 = [0.0f64; 3];
    let (mut scratch_a, mut scratch_y, mut scratch_w) = (
        Mat::<T>::zeros(0, 0),
        Mat::<T>::zeros(0, 0),
        Mat::<T>::zeros(0, 0),
    );
    run.pass(|t: &Tile| {
        for c in (0..3).filter(|&c| active[c]) {
            norm2[c] += t.squared_norm(c);
            let om = Mat::<T>::from_fn(t.n, k[c] + s, |j, i| {
                T::of(gaussian(seed, c, t.first + j, i))
            });
            let a = T::channel(t, c, &mut scratch_a);
            if scratch_y.nrows() != rows || scratch_y.ncols() != k[c] + s {
                scratch_y = Mat::zeros(rows, k[c] + s);
            }
            sketch(scratch_y.as_mut(), a, om.as_ref());
            add_into(&mut y[c], scratch_y.as_ref());
            if scratch_w.nrows() != l[c] || scratch_w.ncols() != t.n {
                scratch_w = Mat::zeros(l[c], t.n);
            }
            project(scratch_w.as_mut(), psi_t[c].transpose(), a);
            let mut dst = w[c].as_mut().submatrix_mut(0, t.first, l[c], t.n);
            for j in 0..t.n {
                for (d, x) in dst
                    .rb_mut()
                    .col_mut(j)
                    .iter_mut()
                    .zip(scratch_w.col(j).iter())
                {
                    *d = x.to_f64();
                }
            }
        }
        Ok(())
    })?;
    let mut out: [Option<Decomposition>; 3] = [None, None, None];
    for c in (0..3).filter(|&c| active[c]) {
        let kc = k[c];
        let q = orthonormal_basis(&y[c].as_ref().subcols(0, kc).to_owned());
        let psi_q = &psi[c] * &q;
        let x = psi_q.qr().solve_lstsq(&w[c]);
        let (ux, sv, v) = svd_of(&x)?;
        let u = &q * &ux;
        // The error estimate from the test sketch S = A Phi, in the basis Q U_x.
        let sk = y[c].as_ref().subcols(kc, s);
        let g = q.transpose() * sk;
        let h = ux.transpose() * &g;
        let s2 = sk.squared_norm_l2();
        let outside = (s2 - g.squared_norm_l2()).max(0.0);
        let phi = Mat::<f64>::from_fn(cols, s, |j, i| gaussian(seed, c, j, kc + i));
        let p = v.transpose() * &phi;
        let n = sv.len();
        let row2 = |m: &Mat<f64>, i: usize, scale: f64, sub: Option<&Mat<f64>>| -> f64 {
            (0..s)
                .map(|j| {
                    let d = m[(i, j)] - sub.map_or(0.0, |p| scale * p[(i, j)]);
                    d * d
                })
                .sum()
        };
        let mut err2 = vec![0.0; n + 1];
        // err2[kk] = outside + sum_{i<kk} |H_i - s_i P_i|^2 + sum_{i>=kk} |H_i|^2, over s.
        let kept: Vec<f64> = (0..n).map(|i| row2(&h, i, sv[i], Some(&p))).collect();
        let dropped: Vec<f64> = (0..n).map(|i| row2(&h, i, 0.0, None)).collect();
        let extra: f64 = (n..h.nrows()).map(|i| row2(&h, i, 0.0, None)).sum();
        for (kk, e) in err2.iter_mut().enumerate() {
            let sum: f64 = kept[..kk].iter().sum::<f64>() + dropped[kk..].iter().sum::<f64>();
            *e = (outside + extra + sum) / s as f64;
        }
        out[c] = Some(Decomposition {
            u,
            s: sv,
            v,
            norm2: norm2[c],
            err2,
        });
    }
    Ok(out)
}
