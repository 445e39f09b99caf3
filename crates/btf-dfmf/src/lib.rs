//! DFMF compression: per colour channel, a truncated SVD of the (angles x texels) matrix,
//! giving eigen-ABRDFs `U` and eigen-textures `SxV` (singular values folded in), ordered by
//! singular value so that fewer components is a prefix.
//!
//! - The default is a randomized SVD (Halko, Martinsson and Tropp 2011, algorithms 4.4 and
//!   5.1): a Gaussian sketch `Y = A Omega`, `q` power iterations with re-orthonormalisation
//!   after every product with `A` and with `A^T` (so singular values far below the largest
//!   are not lost to rounding, as they are when `A A^T` is applied in one go), then
//!   `B = Q^T A` and a small SVD of `B`. It needs `2 q + 2` passes over the columns and
//!   memory for the sketches only; the three channels share every pass.
//! - `exact` is a dense SVD of the whole matrix, for small problems and for reference.
//! - All sums, products, QR and SVD are f64 (faer); inputs are f32.
//! - The relative error `||A - A_k||_F / ||A||_F` is computed without another pass: the
//!   factors are an orthogonal projection of `A`, so the squared error is the energy outside
//!   the sketch, `||A||^2 - ||B||^2`, plus the dropped tail `sum_{i>=k} s_i^2` of `B`. For
//!   `exact` that is the tail alone, accurate to rounding; for randomized, the subtraction
//!   limits it to about `sqrt(eps) = 1.5e-8` relative, far below any error that matters.
//! - Components whose singular value is below `max(rows, cols) * eps * s_0` (beyond the
//!   numerical rank) are written as exact zeros, so a `k` above the rank never produces
//!   noise components.
//!
//! It reads no files and knows nothing of wgpu: columns come through [`ColumnSource`], and
//! the caller writes the DFMF file (`btf_core::dfmf`).

use faer::Mat;

/// Where the matrix comes from: `n_cols` columns (texels), each holding 3 channels of
/// `n_rows` values (angles), streamed in ranges.
pub trait ColumnSource: Sync {
    /// Rows per channel (angles).
    fn n_rows(&self) -> usize;
    /// Columns (texels).
    fn n_cols(&self) -> usize;
    /// Fills `out` with `out.len() / (3 n_rows)` columns from `first`, laid out
    /// `out[(col * 3 + channel) * n_rows + row]`.
    fn read_columns(&self, first: usize, out: &mut [f32]) -> Result<(), String>;
}

/// How to factorize.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Method {
    /// Randomized SVD with `power_iterations` and `oversampling` extra sketch columns.
    Randomized {
        /// Power iterations q.
        power_iterations: usize,
        /// Oversampling p.
        oversampling: usize,
    },
    /// Dense SVD of the whole matrix.
    Exact,
}

/// How many components to keep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Components {
    /// Exactly these per channel (capped at the matrix size).
    Fixed([usize; 3]),
    /// The fewest per channel whose relative Frobenius error is at most this, up to
    /// [`MAX_ADAPTIVE_COMPONENTS`].
    MaxRelError(f64),
}

/// The most components an error target may choose per channel.
pub const MAX_ADAPTIVE_COMPONENTS: usize = 128;

/// The largest matrix data `exact` accepts, in bytes (3 channels of f64): its SVD needs
/// about three times that again in workspace (6.4 GiB peak for 2.2 GB measured), so a
/// UBO2014-sized state must use the randomized method.
pub const MAX_EXACT_BYTES: u64 = 4 << 30;

/// Settings of a compression run.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// The method.
    pub method: Method,
    /// Components per channel.
    pub components: Components,
    /// Seed of the random sketch.
    pub seed: u64,
    /// Columns read per tile.
    pub tile_cols: usize,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            method: Method::Randomized {
                power_iterations: 2,
                oversampling: 10,
            },
            components: Components::Fixed([50, 8, 8]),
            seed: 1,
            tile_cols: 64,
        }
    }
}

/// One channel's factors.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelFactors {
    /// Components kept.
    pub k: usize,
    /// Singular values, descending, `k` of them.
    pub s: Vec<f64>,
    /// `rows x k`, row-major (component fastest).
    pub u: Vec<f64>,
    /// `cols x k`, row-major, singular values folded in.
    pub sxv: Vec<f64>,
    /// `||A - A_k||_F / ||A||_F` (0 for an all-zero channel).
    pub rel_error: f64,
    /// `||A||_F`.
    pub norm: f64,
    /// All singular values the method computed (the sketch's for randomized), descending.
    pub all_singular_values: Vec<f64>,
}

/// The result of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct Factors {
    /// Y, U, V (colour model 11 channels, in source order).
    pub channels: Vec<ChannelFactors>,
    /// Passes over the source.
    pub passes: usize,
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum CompressError {
    /// The source could not be read.
    #[error("reading columns: {0}")]
    Source(String),
    /// A value is not finite.
    #[error("column {col}, channel {channel}, row {row} is {value}: the input must be finite")]
    NonFinite {
        /// Column.
        col: usize,
        /// Channel.
        channel: usize,
        /// Row.
        row: usize,
        /// The value.
        value: f32,
    },
    /// The SVD did not converge.
    #[error("the SVD did not converge: {0}")]
    Svd(String),
    /// Bad settings.
    #[error("{0}")]
    Settings(String),
}

/// Standard normal numbers from a position-addressable hash, so that the sketch of column
/// `j` is the same whatever the tiling (SplitMix64 and Box-Muller).
fn gaussian(seed: u64, channel: usize, col: usize, i: usize) -> f64 {
    let mix = |mut z: u64| {
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    };
    let h = mix(seed ^ mix((channel as u64) << 48 ^ (col as u64) << 16 ^ i as u64));
    let u1 = ((h >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
    let u2 = (mix(h) >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Streams the source tile by tile as three f64 matrices (rows x tile) per tile.
fn for_each_tile(
    src: &dyn ColumnSource,
    tile_cols: usize,
    mut f: impl FnMut(usize, [Mat<f64>; 3]) -> Result<(), CompressError>,
) -> Result<(), CompressError> {
    let (rows, cols) = (src.n_rows(), src.n_cols());
    let mut buf = vec![0.0f32; 3 * rows * tile_cols.min(cols)];
    for first in (0..cols).step_by(tile_cols) {
        let n = tile_cols.min(cols - first);
        let buf = &mut buf[..3 * rows * n];
        src.read_columns(first, buf)
            .map_err(CompressError::Source)?;
        if let Some(pos) = buf.iter().position(|v| !v.is_finite()) {
            let (col, rest) = (pos / (3 * rows), pos % (3 * rows));
            return Err(CompressError::NonFinite {
                col: first + col,
                channel: rest / rows,
                row: rest % rows,
                value: buf[pos],
            });
        }
        let mats = std::array::from_fn(|c| {
            Mat::from_fn(rows, n, |r, j| buf[(j * 3 + c) * rows + r] as f64)
        });
        f(first, mats)?;
    }
    Ok(())
}

fn orthonormal_basis(y: &Mat<f64>) -> Mat<f64> {
    y.qr().compute_thin_Q()
}

/// Factorizes the three channels of `src`; `on_pass` is told each completed pass.
pub fn compress(
    src: &dyn ColumnSource,
    settings: &Settings,
    on_pass: &dyn Fn(usize),
) -> Result<Factors, CompressError> {
    let (rows, cols) = (src.n_rows(), src.n_cols());
    if rows == 0 || cols == 0 {
        return Err(CompressError::Settings(format!(
            "the matrix is {rows} x {cols}: nothing to factorize"
        )));
    }
    if settings.tile_cols == 0 {
        return Err(CompressError::Settings(
            "tile_cols must be at least 1".into(),
        ));
    }
    let full = rows.min(cols);
    let wanted: [usize; 3] = match settings.components {
        Components::Fixed(k) => k.map(|k| k.clamp(1, full)),
        Components::MaxRelError(e) => {
            if !(e.is_finite() && e >= 0.0) {
                return Err(CompressError::Settings(format!(
                    "--max-rel-error {e} must be a non-negative number"
                )));
            }
            [MAX_ADAPTIVE_COMPONENTS.min(full); 3]
        }
    };
    let exact_bytes = 3 * 8 * rows as u64 * cols as u64;
    if settings.method == Method::Exact && exact_bytes > MAX_EXACT_BYTES {
        return Err(CompressError::Settings(format!(
            "the exact method would hold {:.1} GB of f64 data ({rows} x {cols} x 3) and about three times that \
             in SVD workspace; the limit is {:.1} GB: use the randomized method",
            exact_bytes as f64 / 1e9,
            MAX_EXACT_BYTES as f64 / 1e9
        )));
    }
    let (decomp, passes) = match settings.method {
        Method::Exact => (exact(src, settings, on_pass)?, 1),
        Method::Randomized {
            power_iterations,
            oversampling,
        } => {
            let l = wanted.map(|k| (k + oversampling).min(full));
            (
                randomized(src, settings, l, power_iterations, on_pass)?,
                2 * power_iterations + 2,
            )
        }
    };
    let channels = decomp
        .into_iter()
        .zip(wanted)
        .map(|(d, max_k)| truncate(d, max_k, settings.components))
        .collect();
    Ok(Factors { channels, passes })
}

/// A full-rank-l decomposition `A ~ U diag(S) V^T` of one channel, with `||A||_F^2`.
struct Decomposition {
    u: Mat<f64>,
    s: Vec<f64>,
    v: Mat<f64>,
    norm2: f64,
    /// `||A||^2` outside the span of `u` (zero for the exact SVD).
    outside2: f64,
}

fn svd_of(m: &Mat<f64>) -> Result<(Mat<f64>, Vec<f64>, Mat<f64>), CompressError> {
    let svd = m
        .thin_svd()
        .map_err(|e| CompressError::Svd(format!("{e:?}")))?;
    let s = svd.S().column_vector();
    let s: Vec<f64> = (0..s.nrows()).map(|i| s[i]).collect();
    Ok((svd.U().to_owned(), s, svd.V().to_owned()))
}

fn exact(
    src: &dyn ColumnSource,
    settings: &Settings,
    on_pass: &dyn Fn(usize),
) -> Result<Vec<Decomposition>, CompressError> {
    let (rows, cols) = (src.n_rows(), src.n_cols());
    let mut a: [Mat<f64>; 3] = std::array::from_fn(|_| Mat::zeros(rows, cols));
    for_each_tile(src, settings.tile_cols, |first, tile| {
        for (c, t) in tile.iter().enumerate() {
            a[c].as_mut()
                .submatrix_mut(0, first, rows, t.ncols())
                .copy_from(t);
        }
        Ok(())
    })?;
    on_pass(1);
    a.iter()
        .map(|a| {
            let norm2 = a.squared_norm_l2();
            let (u, s, v) = svd_of(a)?;
            Ok(Decomposition {
                u,
                s,
                v,
                norm2,
                outside2: 0.0,
            })
        })
        .collect()
}

fn randomized(
    src: &dyn ColumnSource,
    settings: &Settings,
    l: [usize; 3],
    power_iterations: usize,
    on_pass: &dyn Fn(usize),
) -> Result<Vec<Decomposition>, CompressError> {
    let (rows, cols) = (src.n_rows(), src.n_cols());
    let mut pass = 0;
    // Pass 1: Y = A Omega, and the norms.
    let mut y: [Mat<f64>; 3] = std::array::from_fn(|c| Mat::zeros(rows, l[c]));
    let mut norm2 = [0.0f64; 3];
    for_each_tile(src, settings.tile_cols, |first, tile| {
        for (c, t) in tile.iter().enumerate() {
            norm2[c] += t.squared_norm_l2();
            let omega = Mat::from_fn(t.ncols(), l[c], |j, i| {
                gaussian(settings.seed, c, first + j, i)
            });
            y[c] += t * &omega;
        }
        Ok(())
    })?;
    pass += 1;
    on_pass(pass);
    let mut q: [Mat<f64>; 3] = std::array::from_fn(|c| orthonormal_basis(&y[c]));
    for _ in 0..power_iterations {
        // Z = A^T Q, re-orthonormalized; then Y = A Z, re-orthonormalized.
        let mut z: [Mat<f64>; 3] = std::array::from_fn(|c| Mat::zeros(cols, l[c]));
        for_each_tile(src, settings.tile_cols, |first, tile| {
            for (c, t) in tile.iter().enumerate() {
                let zt = t.transpose() * &q[c];
                z[c].as_mut()
                    .submatrix_mut(first, 0, t.ncols(), l[c])
                    .copy_from(&zt);
            }
            Ok(())
        })?;
        pass += 1;
        on_pass(pass);
        let zq: [Mat<f64>; 3] = std::array::from_fn(|c| orthonormal_basis(&z[c]));
        let mut y: [Mat<f64>; 3] = std::array::from_fn(|c| Mat::zeros(rows, l[c]));
        for_each_tile(src, settings.tile_cols, |first, tile| {
            for (c, t) in tile.iter().enumerate() {
                y[c] += t * zq[c].as_ref().submatrix(first, 0, t.ncols(), l[c]);
            }
            Ok(())
        })?;
        pass += 1;
        on_pass(pass);
        q = std::array::from_fn(|c| orthonormal_basis(&y[c]));
    }
    // Last pass: B = Q^T A, then the small SVD B = U_b S V^T and U = Q U_b.
    let mut b: [Mat<f64>; 3] = std::array::from_fn(|c| Mat::zeros(l[c], cols));
    for_each_tile(src, settings.tile_cols, |first, tile| {
        for (c, t) in tile.iter().enumerate() {
            let bt = q[c].transpose() * t;
            b[c].as_mut()
                .submatrix_mut(0, first, l[c], t.ncols())
                .copy_from(&bt);
        }
        Ok(())
    })?;
    pass += 1;
    on_pass(pass);
    (0..3)
        .map(|c| {
            let (ub, s, v) = svd_of(&b[c])?;
            let captured: f64 = s.iter().map(|x| x * x).sum();
            let outside2 = (norm2[c] - captured).max(0.0);
            Ok(Decomposition {
                u: &q[c] * &ub,
                s,
                v,
                norm2: norm2[c],
                outside2,
            })
        })
        .collect()
}

/// Keeps `max_k` components (or the fewest meeting the error target), zeroes those beyond
/// the numerical rank, and lays the factors out as DFMF rows.
fn truncate(d: Decomposition, max_k: usize, components: Components) -> ChannelFactors {
    let (rows, cols) = (d.u.nrows(), d.v.nrows());
    let available = d.s.len().min(max_k);
    let err_after = |k: usize| {
        let tail: f64 = d.s[k..].iter().map(|s| s * s).sum();
        ((d.outside2 + tail) / d.norm2).sqrt()
    };
    let k = match components {
        Components::Fixed(_) => available,
        Components::MaxRelError(target) => {
            if d.norm2 == 0.0 {
                1
            } else {
                (1..=available)
                    .find(|&k| err_after(k) <= target)
                    .unwrap_or(available)
            }
        }
    };
    let s0 = d.s.first().copied().unwrap_or(0.0);
    let tol = rows.max(cols) as f64 * f64::EPSILON * s0;
    let mut u = vec![0.0; rows * k];
    let mut sxv = vec![0.0; cols * k];
    for i in 0..k {
        if d.s[i] <= tol || d.s[i] == 0.0 {
            continue; // beyond the numerical rank: an exact zero component
        }
        for r in 0..rows {
            u[r * k + i] = d.u[(r, i)];
        }
        for j in 0..cols {
            sxv[j * k + i] = d.v[(j, i)] * d.s[i];
        }
    }
    let rel_error = if d.norm2 == 0.0 { 0.0 } else { err_after(k) };
    ChannelFactors {
        k,
        s: d.s[..k]
            .iter()
            .map(|&s| if s <= tol { 0.0 } else { s })
            .collect(),
        u,
        sxv,
        rel_error,
        norm: d.norm2.sqrt(),
        all_singular_values: d.s,
    }
}

impl ChannelFactors {
    /// Decodes one value.
    pub fn decode(&self, row: usize, col: usize) -> f64 {
        (0..self.k)
            .map(|i| self.u[row * self.k + i] * self.sxv[col * self.k + i])
            .sum()
    }
}
