//! DFMF compression: per colour channel, a truncated SVD of the (angles x texels) matrix,
//! giving eigen-ABRDFs `U` and eigen-textures `SxV` (singular values folded in), ordered by
//! singular value so that fewer components is a prefix.
//!
//! - `randomized` (the default): a Gaussian sketch `Y = A Omega` and `q` power iterations
//!   (Halko, Martinsson and Tropp 2011, algorithms 4.4 and 5.1), then `B = Q^T A` and a small
//!   SVD of `B`. Separate passes re-orthonormalise after every product with `A` and with
//!   `A^T` (`2 q + 2` passes); fused passes compute `A (A^T Q)` tile by tile in one read
//!   (`q + 2` passes), which is exact algebra (`A A^T` is the sum of the tiles' `A_t A_t^T`)
//!   but squares the spectrum between two orthonormalisations, so singular values below
//!   about `sqrt(eps)` of the largest are lost to rounding. In f64 that is 1e-8; in f32 it is
//!   3e-4 of the largest singular value, yet the stiff tests measure fused f32 errors equal
//!   to f64's to 1e-5 relative down to errors of 1.3e-4 (the f32 floor below catches the
//!   rest).
//! - `single-pass` (Tropp, Yurtsever, Udell and Cevher 2017, "Practical sketching algorithms
//!   for low-rank matrix approximation", fixed-rank approximation with their natural sketch
//!   sizes `k = 2 r + 1`, `l = 2 k + 1`): `Y = A Omega` and `W = Psi A` from one read,
//!   `Q = qr(Y)`, `X = (Psi Q)^+ W`, and the rank-r truncation of `Q X`. Its error is not an
//!   orthogonal projection's, so it is estimated from a third sketch `A Phi` of
//!   [`ERROR_SKETCH`] Gaussian columns (Tropp et al. 2019, section 6: `||(A - A_k) Phi||^2 / s`
//!   is an unbiased estimate of `||A - A_k||^2`, with a relative standard error of about
//!   `sqrt(2 / s)` on the squared error).
//! - `exact` is a dense SVD of the whole matrix, for small problems and for reference.
//! - Products over the store run in f32 or f64 ([`Precision`]); the sums across tiles, QR,
//!   SVD, the least-squares solve and the last pass of `randomized` (`B = Q^T A`, which the
//!   error is measured from) are always f64. An f32 channel whose error lands below what f32
//!   products resolve ([`F32_FLOOR`]) is recomputed in f64 automatically, and the run says so.
//! - For `randomized` and `exact` the relative error `||A - A_k||_F / ||A||_F` is computed
//!   without another pass: the factors are an orthogonal projection of `A`, so the squared
//!   error is the energy outside the sketch, `||A||^2 - ||B||^2`, plus the dropped tail
//!   `sum_{i>=k} s_i^2` of `B`. The subtraction limits it to about `sqrt(eps) = 1.5e-8`
//!   relative, far below any error that matters.
//! - Components whose singular value is below `max(rows, cols) * eps * s_0` (beyond the
//!   numerical rank) are written as exact zeros, so a `k` above the rank never produces
//!   noise components.
//! - A reader thread fills the next tile while the current one is multiplied; [`Timing`] says
//!   whether a run waited for the disk or for the products.
//!
//! It reads no files and knows nothing of wgpu: columns come through [`ColumnSource`], and
//! the caller writes the DFMF file (`btf_core::dfmf`).

/// The version of compression (the DFMF file of the same store and settings): part of
/// `build-material`'s cache key for every stage this crate's code decides, so an upgrade
/// that changes the DFMF file never reuses a cached one. Bump it with any change to the output;
/// `crates/btf-cli/tests/it/stage_versions.rs` pins a fingerprint of a small fixed input's
/// output next to it and fails until both are updated together.
pub const ALGORITHM_VERSION: u32 = 2;

mod randomized;
mod single_pass;
mod stream;

pub use stream::Timing;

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

/// A [`ColumnSource`] of `rows x cols` values given by a function `value(channel, row, col)`:
/// for tests, examples and benchmarks of matrices held in memory or computed.
pub struct FnColumns<F> {
    /// Rows per channel.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// The value of (channel, row, column).
    pub value: F,
}

impl<F: Fn(usize, usize, usize) -> f32 + Sync> ColumnSource for FnColumns<F> {
    fn n_rows(&self) -> usize {
        self.rows
    }
    fn n_cols(&self) -> usize {
        self.cols
    }
    fn read_columns(&self, first: usize, out: &mut [f32]) -> Result<(), String> {
        let n = out.len() / (3 * self.rows);
        for j in 0..n {
            for c in 0..3 {
                for r in 0..self.rows {
                    out[(j * 3 + c) * self.rows + r] = (self.value)(c, r, first + j);
                }
            }
        }
        Ok(())
    }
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
        /// Each power iteration in one read (`A (A^T Q)` per tile) instead of two.
        fused: bool,
    },
    /// One read: two sketches and a least-squares solve (Tropp et al. 2017).
    SinglePass,
    /// Dense SVD of the whole matrix.
    Exact,
}

impl Method {
    /// The default randomized settings: q = 1, p = 20, fused passes (3 passes; 1.013x
    /// the optimal error on the benchmark state: docs/benchmarks.md, "Compression: error against run time").
    pub const DEFAULT_RANDOMIZED: Method = Method::Randomized {
        power_iterations: DEFAULT_POWER_ITERATIONS,
        oversampling: DEFAULT_OVERSAMPLING,
        fused: true,
    };
}

/// A factorization's name in configs and flags (`randomized`, `single-pass`, `exact`),
/// without its parameters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum MethodName {
    /// [`Method::Randomized`], the default.
    #[default]
    Randomized,
    /// [`Method::SinglePass`].
    SinglePass,
    /// [`Method::Exact`].
    Exact,
}

impl MethodName {
    /// Every value.
    pub const ALL: [Self; 3] = [Self::Randomized, Self::SinglePass, Self::Exact];

    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Randomized => "randomized",
            Self::SinglePass => "single-pass",
            Self::Exact => "exact",
        }
    }

    /// The method, with the randomized one's parameters.
    pub fn method(self, power_iterations: usize, oversampling: usize, passes: Passes) -> Method {
        match self {
            Self::Randomized => Method::Randomized {
                power_iterations,
                oversampling,
                fused: passes == Passes::Fused,
            },
            Self::SinglePass => Method::SinglePass,
            Self::Exact => Method::Exact,
        }
    }
}

btf_core::named!(MethodName);

/// How the randomized method's power iterations read the store (`btf compress --passes`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Passes {
    /// One read per iteration, the two products fused (the default).
    #[default]
    Fused,
    /// Two reads per iteration, re-orthonormalised in between.
    Separate,
}

impl Passes {
    /// Every value.
    pub const ALL: [Self; 2] = [Self::Fused, Self::Separate];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Fused => "fused",
            Self::Separate => "separate",
        }
    }
}

btf_core::named!(Passes);

/// Where the products over the store run (`btf compress --device`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Device {
    /// The CPU (the default).
    #[default]
    Cpu,
    /// Any wgpu adapter, in f32 (`btf-compress-gpu`; randomized method only).
    Gpu,
}

impl Device {
    /// Every value.
    pub const ALL: [Self; 2] = [Self::Cpu, Self::Gpu];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Cpu => "cpu",
            Self::Gpu => "gpu",
        }
    }
}

btf_core::named!(Device);

/// The error check after a DFMF file is written (`btf compress --verify`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Verify {
    /// Over a seeded subset of texels, with a 95 % confidence interval (the default).
    #[default]
    Sampled,
    /// Over every texel.
    Full,
}

impl Verify {
    /// Every value.
    pub const ALL: [Self; 2] = [Self::Sampled, Self::Full];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sampled => "sampled",
            Self::Full => "full",
        }
    }
}

btf_core::named!(Verify);

/// Components per channel (Y, U, V), written `50,8,8` (or one count for all three).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ComponentCounts(pub [usize; 3]);

impl Default for ComponentCounts {
    fn default() -> Self {
        Self(DEFAULT_COMPONENTS)
    }
}

impl std::str::FromStr for ComponentCounts {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        let expected = || format!("'{text}': expected one or three positive counts, like 50,8,8");
        let parts: Vec<usize> = text
            .split(',')
            .map(|p| p.trim().parse::<usize>())
            .collect::<Result<_, _>>()
            .map_err(|_| expected())?;
        match parts.as_slice() {
            [k] if *k > 0 => Ok(Self([*k; 3])),
            [y, u, v] if *y > 0 && *u > 0 && *v > 0 => Ok(Self([*y, *u, *v])),
            _ => Err(expected()),
        }
    }
}

impl std::fmt::Display for ComponentCounts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [y, u, v] = self.0;
        write!(f, "{y},{u},{v}")
    }
}

/// Power iterations of the default randomized method (`btf compress`, `[build]`).
pub const DEFAULT_POWER_ITERATIONS: usize = 1;
/// Extra sketch columns of the default randomized method.
pub const DEFAULT_OVERSAMPLING: usize = 20;
/// Components kept per channel by default: the paper's 50 for Y and 8 for U and V.
pub const DEFAULT_COMPONENTS: [usize; 3] = [50, 8, 8];
/// Seed of the random sketch by default.
pub const DEFAULT_SEED: u64 = 1;

/// The scalar of the products over the store.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// f64 throughout (each tile converted from the store's f32).
    F64,
    /// f32 products over the tiles in place (twice the SIMD width, no conversion), f64 for
    /// everything else; channels whose error f32 cannot resolve are redone in f64. The
    /// default.
    #[default]
    F32,
}

impl Precision {
    /// Every value.
    pub const ALL: [Self; 2] = [Self::F32, Self::F64];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::F32 => "f32",
            Self::F64 => "f64",
        }
    }
}

btf_core::named!(Precision);

/// The relative error below which f32 products are not trusted: a channel whose f32 run
/// reports less is recomputed in f64. The sketch and power products carry rounding of about
/// `sqrt(rows) * 6e-8` relative to the largest singular value; 1e-4 leaves a margin of a
/// hundred over that at 22 801 rows (the stiff tests measure the f32 and f64 errors).
pub const F32_FLOOR: f64 = 1e-4;

/// A pass of the randomized method run by an [`Accelerator`], with the basis `Q_c`
/// (rows x l_c) of each active channel where the pass needs one.
pub enum AcceleratedPass<'a> {
    /// `Y_c = sum_t A_t Omega_t` (the Gaussian columns come with each tile).
    Sketch,
    /// `Y_c = sum_t A_t (A_t^T Q_c)`: one fused power iteration.
    Power([Option<&'a Mat<f64>>; 3]),
    /// `B_t = Q_c^T A_t` and `||A_t - Q_c B_t||_F^2` per tile.
    Project([Option<&'a Mat<f64>>; 3]),
}

/// What one tile of a pass returns: for a projection, `B_t` (l_c x n) and the squared
/// residual per active channel; nothing for the other passes.
pub type ProjectedTile = [Option<(Mat<f64>, f64)>; 3];

/// Products over the store on another device (a GPU), in f32: the randomized method with
/// fused power iterations, whose small factorizations stay on the CPU in f64. The error is
/// measured from the residual of the last pass itself (not by subtracting energies, which f32
/// products would spoil), and channels below [`F32_FLOOR`] are redone on the CPU in f64.
pub trait Accelerator {
    /// The device's name, for reports.
    fn name(&self) -> String;
    /// Starts a pass over tiles of `rows` rows; channels with `widths[c] == 0` are inactive.
    fn begin(
        &mut self,
        rows: usize,
        widths: [usize; 3],
        pass: AcceleratedPass,
    ) -> Result<(), String>;
    /// One tile, laid out as [`ColumnSource::read_columns`] fills it (`n` columns); a sketch
    /// pass gets each active channel's `n x l_c` Gaussian columns.
    fn tile(
        &mut self,
        tile: &[f32],
        n: usize,
        omega: [Option<&Mat<f32>>; 3],
    ) -> Result<ProjectedTile, String>;
    /// Ends a sketch or power pass: `Y_c` of each active channel.
    fn end(&mut self) -> Result<[Option<Mat<f64>>; 3], String>;
}

/// Gaussian test columns of the single-pass error estimate.
pub const ERROR_SKETCH: usize = 24;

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
    /// The scalar of the products over the store.
    pub precision: Precision,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            method: Method::DEFAULT_RANDOMIZED,
            components: Components::Fixed(DEFAULT_COMPONENTS),
            seed: DEFAULT_SEED,
            tile_cols: 256,
            precision: Precision::default(),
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
    /// Passes over the source (reads of every column), fallbacks included.
    pub passes: usize,
    /// The precision each channel's factors were finally computed in.
    pub precision: [Precision; 3],
    /// Whether `rel_error` is a sketched estimate (single-pass) rather than computed.
    pub error_estimated: bool,
    /// Where the time went.
    pub timing: Timing,
    /// The accelerator's name, where one ran the products.
    pub accelerator: Option<String>,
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
pub(crate) fn gaussian(seed: u64, channel: usize, col: usize, i: usize) -> f64 {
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

pub(crate) fn orthonormal_basis(y: &Mat<f64>) -> Mat<f64> {
    y.qr().compute_thin_Q()
}

/// What every method shares: the source, the settings, the pass counter and the timing.
pub(crate) struct Run<'a> {
    pub src: &'a dyn ColumnSource,
    pub accelerator: Option<&'a mut dyn Accelerator>,
    pub settings: &'a Settings,
    pub on_pass: &'a dyn Fn(usize),
    pub passes: usize,
    pub timing: Timing,
}

impl Run<'_> {
    /// One read of every column, counted and timed.
    pub fn pass(
        &mut self,
        f: impl FnMut(&stream::Tile) -> Result<(), CompressError>,
    ) -> Result<(), CompressError> {
        let check = self.passes == 0;
        stream::for_each_tile(
            self.src,
            self.settings.tile_cols,
            check,
            &mut self.timing,
            f,
        )?;
        self.passes += 1;
        (self.on_pass)(self.passes);
        Ok(())
    }
}

/// Factorizes the three channels of `src`; `on_pass` is told each completed pass.
pub fn compress(
    src: &dyn ColumnSource,
    settings: &Settings,
    on_pass: &dyn Fn(usize),
) -> Result<Factors, CompressError> {
    compress_with(src, settings, None, on_pass)
}

/// Like [`compress`], with the products over the store on `accelerator` (randomized method
/// only; its precision is f32 whatever `settings.precision` says).
pub fn compress_with<'a>(
    src: &'a dyn ColumnSource,
    settings: &'a Settings,
    accelerator: Option<&'a mut dyn Accelerator>,
    on_pass: &'a dyn Fn(usize),
) -> Result<Factors, CompressError> {
    // The same factors on any number of threads: the passes split their products into
    // blocks by shape (`stream.rs`), and faer's factorizations (the QR of each sketch, the
    // SVD of the small projected matrix: a few per cent of a run) run sequentially, since
    // faer's parallel ones divide their work by the thread count and round accordingly. A
    // band job on one CPU then writes the file of the one-machine build on sixteen.
    faer::set_global_parallelism(faer::Par::Seq);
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
    if accelerator.is_some() && !matches!(settings.method, Method::Randomized { .. }) {
        return Err(CompressError::Settings(
            "the GPU path runs the randomized method only: leave out --method or use --device cpu"
                .into(),
        ));
    }
    let accelerated = accelerator.is_some();
    let accelerator_name = accelerator.as_ref().map(|a| a.name());
    let mut run = Run {
        src,
        accelerator,
        settings,
        on_pass,
        passes: 0,
        timing: Timing::default(),
    };
    // An error target below what f32 resolves goes to f64 straight away.
    let start_f32 = (settings.precision == Precision::F32 || accelerated)
        && settings.method != Method::Exact
        && !matches!(settings.components, Components::MaxRelError(e) if e < F32_FLOOR);
    let mut precision = [if start_f32 {
        Precision::F32
    } else {
        Precision::F64
    }; 3];
    let mut decomp = factorize(&mut run, wanted, precision[0], [true; 3])?;
    let mut channels: Vec<Option<ChannelFactors>> = vec![None; 3];
    let mut redo = [false; 3];
    for c in 0..3 {
        let d = decomp[c].take().expect("every channel was computed");
        let f = truncate(d, wanted[c], settings.components);
        // f32 cannot vouch for an error below its floor (nor for an overflow): redo in f64.
        redo[c] = precision[c] == Precision::F32
            && (f.norm > 0.0 && f.rel_error < F32_FLOOR || !f.is_finite());
        channels[c] = Some(f);
    }
    if redo.contains(&true) {
        run.accelerator = None; // the f64 redo runs on the CPU
        decomp = factorize(&mut run, wanted, Precision::F64, redo)?;
        for c in (0..3).filter(|&c| redo[c]) {
            let d = decomp[c].take().expect("redone channel was computed");
            channels[c] = Some(truncate(d, wanted[c], settings.components));
            precision[c] = Precision::F64;
        }
    }
    Ok(Factors {
        channels: channels.into_iter().map(|c| c.expect("set")).collect(),
        passes: run.passes,
        precision,
        error_estimated: settings.method == Method::SinglePass,
        timing: run.timing,
        accelerator: accelerator_name,
    })
}

/// The chosen method over the `active` channels, in one precision.
fn factorize(
    run: &mut Run,
    wanted: [usize; 3],
    precision: Precision,
    active: [bool; 3],
) -> Result<[Option<Decomposition>; 3], CompressError> {
    let full = run.src.n_rows().min(run.src.n_cols());
    match (run.settings.method, precision) {
        (Method::Exact, _) => exact(run, active),
        (
            Method::Randomized {
                power_iterations,
                oversampling,
                fused,
            },
            p,
        ) => {
            let l = wanted.map(|k| (k + oversampling).min(full));
            let q = power_iterations;
            if p == Precision::F32 && run.accelerator.is_some() {
                return randomized::run_accelerated(run, l, q, active);
            }
            match p {
                Precision::F64 => randomized::run::<f64>(run, l, q, fused, active),
                Precision::F32 => randomized::run::<f32>(run, l, q, fused, active),
            }
        }
        (Method::SinglePass, Precision::F64) => single_pass::run::<f64>(run, wanted, active),
        (Method::SinglePass, Precision::F32) => single_pass::run::<f32>(run, wanted, active),
    }
}

/// A decomposition `A ~ U diag(S) V^T` of one channel, with `||A||_F^2` and the squared
/// error of every truncation.
pub(crate) struct Decomposition {
    pub u: Mat<f64>,
    pub s: Vec<f64>,
    pub v: Mat<f64>,
    pub norm2: f64,
    /// `err2[k]`: `||A - A_k||_F^2` for `k` in `0..=s.len()` (computed or estimated).
    pub err2: Vec<f64>,
}

impl Decomposition {
    /// For an orthogonal projection onto `u`: the energy outside it plus the dropped tail.
    pub fn projected(u: Mat<f64>, s: Vec<f64>, v: Mat<f64>, norm2: f64) -> Self {
        let captured: f64 = s.iter().map(|x| x * x).sum();
        Self::with_outside(u, s, v, norm2, (norm2 - captured).max(0.0))
    }

    /// For the full SVD: nothing lies outside, the error is the dropped tail alone.
    fn complete(u: Mat<f64>, s: Vec<f64>, v: Mat<f64>, norm2: f64) -> Self {
        Self::with_outside(u, s, v, norm2, 0.0)
    }

    pub(crate) fn with_outside(
        u: Mat<f64>,
        s: Vec<f64>,
        v: Mat<f64>,
        norm2: f64,
        outside2: f64,
    ) -> Self {
        let mut err2 = vec![outside2; s.len() + 1];
        for k in (0..s.len()).rev() {
            err2[k] = err2[k + 1] + s[k] * s[k];
        }
        Self {
            u,
            s,
            v,
            norm2,
            err2,
        }
    }
}

/// `U`, the singular values and `V` of a thin SVD.
pub(crate) type Svd = (Mat<f64>, Vec<f64>, Mat<f64>);

pub(crate) fn svd_of(m: &Mat<f64>) -> Result<Svd, CompressError> {
    let svd = m
        .thin_svd()
        .map_err(|e| CompressError::Svd(format!("{e:?}")))?;
    let s = svd.S().column_vector();
    let s: Vec<f64> = (0..s.nrows()).map(|i| s[i]).collect();
    Ok((svd.U().to_owned(), s, svd.V().to_owned()))
}

fn exact(run: &mut Run, active: [bool; 3]) -> Result<[Option<Decomposition>; 3], CompressError> {
    let (rows, cols) = (run.src.n_rows(), run.src.n_cols());
    let mut a: Vec<Mat<f64>> = (0..3)
        .map(|c| Mat::zeros(rows, if active[c] { cols } else { 0 }))
        .collect();
    let mut scratch = Mat::<f64>::zeros(0, 0);
    run.pass(|t| {
        for c in (0..3).filter(|&c| active[c]) {
            let ch = <f64 as stream::Real>::channel(t, c, &mut scratch);
            a[c].as_mut()
                .submatrix_mut(0, t.first, rows, t.n)
                .copy_from(ch);
        }
        Ok(())
    })?;
    let mut out: [Option<Decomposition>; 3] = [None, None, None];
    for c in (0..3).filter(|&c| active[c]) {
        let norm2 = a[c].squared_norm_l2();
        let (u, s, v) = svd_of(&a[c])?;
        out[c] = Some(Decomposition::complete(u, s, v, norm2));
    }
    Ok(out)
}

/// Keeps `max_k` components (or the fewest meeting the error target), zeroes those beyond
/// the numerical rank, and lays the factors out as DFMF rows.
fn truncate(d: Decomposition, max_k: usize, components: Components) -> ChannelFactors {
    let (rows, cols) = (d.u.nrows(), d.v.nrows());
    let available = d.s.len().min(max_k);
    let err_after = |k: usize| (d.err2[k] / d.norm2).sqrt();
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
    /// Whether every factor and the error are finite.
    pub fn is_finite(&self) -> bool {
        self.rel_error.is_finite()
            && self
                .u
                .iter()
                .chain(&self.sxv)
                .chain(&self.s)
                .all(|v| v.is_finite())
    }

    /// Decodes one value.
    pub fn decode(&self, row: usize, col: usize) -> f64 {
        (0..self.k)
            .map(|i| self.u[row * self.k + i] * self.sxv[col * self.k + i])
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `btf compress --components` and `[build] components` default to the library's
    /// counts, and the text form round-trips.
    #[test]
    fn component_counts_default_to_the_papers_and_round_trip() {
        assert_eq!(ComponentCounts::default().0, DEFAULT_COMPONENTS);
        assert_eq!(ComponentCounts::default().to_string(), "50,8,8");
        assert_eq!("50,8,8".parse(), Ok(ComponentCounts([50, 8, 8])));
        assert_eq!("12".parse(), Ok(ComponentCounts([12; 3])));
        assert!(
            "50,0,8"
                .parse::<ComponentCounts>()
                .unwrap_err()
                .contains("positive")
        );
        assert_eq!("single-pass".parse(), Ok(MethodName::SinglePass));
        assert_eq!(Precision::default().to_string(), "f32");
    }
}
