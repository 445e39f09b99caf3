//! The randomized range finder with power iterations, products in precision `T`.

use crate::stream::{Real, Tile, add_into, cast, project, project_f64, sketch};
use crate::{
    AcceleratedPass, CompressError, Decomposition, Run, gaussian, orthonormal_basis, svd_of,
};
use faer::reborrow::ReborrowMut;
use faer::{Mat, MatRef};

/// The active channels, in order.
fn each(active: [bool; 3]) -> impl Iterator<Item = usize> {
    (0..3).filter(move |&c| active[c])
}

/// `Y += A_t M` for one tile, through a per-tile product in `T` (the sum across tiles is f64).
fn accumulate<T: Real>(y: &mut Mat<f64>, scratch: &mut Mat<T>, a: MatRef<'_, T>, m: MatRef<'_, T>) {
    if scratch.nrows() != a.nrows() || scratch.ncols() != m.ncols() {
        *scratch = Mat::zeros(a.nrows(), m.ncols());
    }
    sketch(scratch.as_mut(), a, m);
    add_into(y, scratch.as_ref());
}

/// The sketch columns of tile `t` for channel `c`: `n x l` Gaussians addressed by column.
fn omega<T: Real>(seed: u64, c: usize, t: &Tile, l: usize) -> Mat<T> {
    Mat::from_fn(t.n, l, |j, i| T::of(gaussian(seed, c, t.first + j, i)))
}

/// Randomized SVD of the `active` channels with sketch widths `l`, `q` power iterations,
/// fused or separate; the last pass `B = Q^T A` is f64 whatever `T` is.
pub(crate) fn run<T: Real>(
    run: &mut Run,
    l: [usize; 3],
    q: usize,
    fused: bool,
    active: [bool; 3],
) -> Result<[Option<Decomposition>; 3], CompressError> {
    let (rows, cols) = (run.src.n_rows(), run.src.n_cols());
    let seed = run.settings.seed;
    let sized = |r: usize, f: &dyn Fn(usize) -> usize| -> Vec<Mat<f64>> {
        (0..3)
            .map(|ch| {
                if active[ch] {
                    Mat::zeros(r, f(ch))
                } else {
                    Mat::zeros(0, 0)
                }
            })
            .collect()
    };
    let mut scratch_a = Mat::<T>::zeros(0, 0);
    let mut scratch_p = Mat::<T>::zeros(0, 0);
    // Pass 1: Y = A Omega, and the norms.
    let mut y = sized(rows, &|c| l[c]);
    let mut norm2 = [0.0f64; 3];
    run.pass(|t| {
        for c in each(active) {
            norm2[c] += t.squared_norm(c);
            let om = omega::<T>(seed, c, t, l[c]);
            let a = T::channel(t, c, &mut scratch_a);
            accumulate(&mut y[c], &mut scratch_p, a, om.as_ref());
        }
        Ok(())
    })?;
    let mut qs: Vec<Mat<f64>> = y.iter().map(orthonormal_basis).collect();
    for _ in 0..q {
        let qt: Vec<Mat<T>> = qs.iter().map(cast).collect();
        let mut y = sized(rows, &|c| l[c]);
        if fused {
            // Y = A (A^T Q), one tile at a time: sum_t A_t (A_t^T Q) = A A^T Q.
            let mut w = Mat::<T>::zeros(0, 0);
            run.pass(|t| {
                for c in each(active) {
                    let a = T::channel(t, c, &mut scratch_a);
                    if w.nrows() != t.n || w.ncols() != l[c] {
                        w = Mat::zeros(t.n, l[c]);
                    }
                    project(w.as_mut().transpose_mut(), qt[c].as_ref(), a);
                    accumulate(&mut y[c], &mut scratch_p, a, w.as_ref());
                }
                Ok(())
            })?;
        } else {
            // Z = A^T Q, re-orthonormalized; then Y = A Z.
            let mut z = sized(cols, &|c| l[c]);
            let mut zt = Mat::<T>::zeros(0, 0);
            run.pass(|t| {
                for c in each(active) {
                    let a = T::channel(t, c, &mut scratch_a);
                    if zt.nrows() != t.n || zt.ncols() != l[c] {
                        zt = Mat::zeros(t.n, l[c]);
                    }
                    project(zt.as_mut().transpose_mut(), qt[c].as_ref(), a);
                    let mut dst = z[c].as_mut().submatrix_mut(t.first, 0, t.n, l[c]);
                    for j in 0..l[c] {
                        for (d, s) in dst.rb_mut().col_mut(j).iter_mut().zip(zt.col(j).iter()) {
                            *d = s.to_f64();
                        }
                    }
                }
                Ok(())
            })?;
            let zq: Vec<Mat<T>> = z
                .iter()
                .enumerate()
                .map(|(c, z)| {
                    if active[c] {
                        cast(&orthonormal_basis(z))
                    } else {
                        Mat::zeros(0, 0)
                    }
                })
                .collect();
            run.pass(|t| {
                for c in each(active) {
                    let a = T::channel(t, c, &mut scratch_a);
                    let zc = zq[c].as_ref().submatrix(t.first, 0, t.n, l[c]);
                    accumulate(&mut y[c], &mut scratch_p, a, zc);
                }
                Ok(())
            })?;
        }
        qs = y
            .iter()
            .enumerate()
            .map(|(c, y)| {
                if active[c] {
                    orthonormal_basis(y)
                } else {
                    Mat::zeros(0, 0)
                }
            })
            .collect();
    }
    // Last pass, in f64: B = Q^T A, then the small SVD B = U_b S V^T and U = Q U_b.
    let mut b = (0..3)
        .map(|c| {
            if active[c] {
                Mat::zeros(l[c], cols)
            } else {
                Mat::zeros(0, 0)
            }
        })
        .collect::<Vec<Mat<f64>>>();
    run.pass(|t| {
        for c in each(active) {
            let dst = b[c].as_mut().submatrix_mut(0, t.first, l[c], t.n);
            project_f64(dst, qs[c].as_ref(), t, c);
        }
        Ok(())
    })?;
    let mut out: [Option<Decomposition>; 3] = [None, None, None];
    for c in each(active) {
        let (ub, s, v) = svd_of(&b[c])?;
        out[c] = Some(Decomposition::projected(&qs[c] * &ub, s, v, norm2[c]));
    }
    Ok(out)
}

/// The fused randomized method with every product over the store on the run's accelerator
/// (f32); QR and SVD on the CPU in f64. The error is the measured residual of the last pass.
pub(crate) fn run_accelerated(
    run: &mut Run,
    l: [usize; 3],
    q: usize,
    active: [bool; 3],
) -> Result<[Option<Decomposition>; 3], CompressError> {
    let (rows, cols) = (run.src.n_rows(), run.src.n_cols());
    let seed = run.settings.seed;
    let widths = std::array::from_fn(|c| if active[c] { l[c] } else { 0 });
    let gpu = |e: String| CompressError::Source(format!("the GPU: {e}"));
    let mut norm2 = [0.0f64; 3];
    // Sketch, then q power iterations, each followed by an orthonormalisation on the CPU.
    let mut qs: [Option<Mat<f64>>; 3] = [None, None, None];
    for iteration in 0..=q {
        let pass = if iteration == 0 {
            AcceleratedPass::Sketch
        } else {
            AcceleratedPass::Power(std::array::from_fn(|c| qs[c].as_ref()))
        };
        let acc = run
            .accelerator
            .take()
            .expect("an accelerated run has an accelerator");
        acc.begin(rows, widths, pass).map_err(gpu)?;
        let result = run.pass(|t| {
            let omega: [Option<Mat<f32>>; 3] = std::array::from_fn(|c| {
                (active[c] && iteration == 0).then(|| omega::<f32>(seed, c, t, l[c]))
            });
            if iteration == 0 {
                for c in each(active) {
                    norm2[c] += t.squared_norm(c);
                }
            }
            acc.tile(t.data, t.n, std::array::from_fn(|c| omega[c].as_ref()))
                .map(|_| ())
                .map_err(gpu)
        });
        let ys = result.and_then(|()| acc.end().map_err(gpu));
        run.accelerator = Some(acc);
        let ys = ys?;
        for c in each(active) {
            let y = ys[c]
                .as_ref()
                .ok_or_else(|| gpu(format!("no sketch for channel {c}")))?;
            qs[c] = Some(orthonormal_basis(y));
        }
    }
    // Last pass: B = Q^T A and the residual energy, per tile.
    let mut b: Vec<Mat<f64>> = (0..3)
        .map(|c| {
            if active[c] {
                Mat::zeros(l[c], cols)
            } else {
                Mat::zeros(0, 0)
            }
        })
        .collect();
    let mut outside2 = [0.0f64; 3];
    let acc = run
        .accelerator
        .take()
        .expect("an accelerated run has an accelerator");
    let begun = acc.begin(
        rows,
        widths,
        AcceleratedPass::Project(std::array::from_fn(|c| qs[c].as_ref())),
    );
    let result = begun.map_err(gpu).and_then(|()| {
        run.pass(|t| {
            let out = acc.tile(t.data, t.n, [None, None, None]).map_err(gpu)?;
            for c in each(active) {
                let (bt, r2) = out[c]
                    .as_ref()
                    .ok_or_else(|| gpu(format!("no projection for channel {c}")))?;
                b[c].as_mut()
                    .submatrix_mut(0, t.first, l[c], t.n)
                    .copy_from(bt);
                outside2[c] += r2;
            }
            Ok(())
        })
    });
    run.accelerator = Some(acc);
    result?;
    let mut out: [Option<Decomposition>; 3] = [None, None, None];
    for c in each(active) {
        let (ub, s, v) = svd_of(&b[c])?;
        let qc = qs[c].as_ref().expect("computed above");
        out[c] = Some(Decomposition::with_outside(
            qc * &ub,
            s,
            v,
            norm2[c],
            outside2[c],
        ));
    }
    Ok(out)
}
