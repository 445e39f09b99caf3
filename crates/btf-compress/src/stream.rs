//! Streaming the source tile by tile, with the next tile read while the current one is
//! multiplied, and the two precisions of the products over the store.

use crate::{ColumnSource, CompressError};
use faer::linalg::matmul::matmul;
use faer::reborrow::ReborrowMut;
use faer::{Accum, Mat, MatMut, MatRef, Par};
use std::sync::mpsc;
use std::time::Instant;

/// One tile: `n` columns from `first`, laid out `data[(col * 3 + channel) * rows + row]`.
pub(crate) struct Tile<'a> {
    pub first: usize,
    pub n: usize,
    pub rows: usize,
    pub data: &'a [f32],
}

impl Tile<'_> {
    /// Channel `c` as a `rows x n` view, without a copy: a column is contiguous and the
    /// next column of the same channel starts `3 rows` values later.
    pub fn channel(&self, c: usize) -> MatRef<'_, f32> {
        MatRef::from_column_major_slice_with_stride(
            &self.data[c * self.rows..],
            self.rows,
            self.n,
            3 * self.rows,
        )
    }

    /// `||channel c||_F^2`, summed in f64.
    pub fn squared_norm(&self, c: usize) -> f64 {
        (0..self.n)
            .map(|j| {
                let col = &self.data[(j * 3 + c) * self.rows..][..self.rows];
                col.iter().map(|&v| v as f64 * v as f64).sum::<f64>()
            })
            .sum()
    }
}

/// The scalar of the products over the store: f32 reads the tile in place (and runs twice
/// the SIMD lanes), f64 converts it first.
pub(crate) trait Real: faer::traits::RealField + Copy + Send + Sync + 'static {
    /// From f64 (rounding for f32).
    fn of(x: f64) -> Self;
    /// To f64 (exact).
    fn to_f64(self) -> f64;
    /// Channel `c` of the tile in this precision: a view for f32, a conversion into
    /// `scratch` for f64.
    fn channel<'a>(tile: &'a Tile, c: usize, scratch: &'a mut Mat<Self>) -> MatRef<'a, Self>;
}

impl Real for f32 {
    fn of(x: f64) -> Self {
        x as f32
    }
    fn to_f64(self) -> f64 {
        self as f64
    }
    fn channel<'a>(tile: &'a Tile, c: usize, _: &'a mut Mat<f32>) -> MatRef<'a, f32> {
        tile.channel(c)
    }
}

impl Real for f64 {
    fn of(x: f64) -> Self {
        x
    }
    fn to_f64(self) -> f64 {
        self
    }
    fn channel<'a>(tile: &'a Tile, c: usize, scratch: &'a mut Mat<f64>) -> MatRef<'a, f64> {
        if scratch.nrows() != tile.rows || scratch.ncols() != tile.n {
            *scratch = Mat::zeros(tile.rows, tile.n);
        }
        convert(tile.channel(c), scratch.as_mut());
        scratch.as_ref()
    }
}

/// `out (p x n) = m^T a` for `m` (rows x p) and a tile channel `a` (rows x n): a small output
/// over a long inner dimension, which faer splits poorly between threads (measured on the
/// pass shapes, 22 801 rows: 38 GFLOP/s on 2 threads against 100 sequential), so the tile's
/// columns are split into blocks instead, each a sequential product.
pub(crate) fn project<T: Real>(out: MatMut<'_, T>, m: MatRef<'_, T>, a: MatRef<'_, T>) {
    split_columns(out, a, &|out, a| {
        matmul(out, Accum::Replace, m.transpose(), a, T::of(1.0), Par::Seq)
    });
}

/// [`project`] in f64 of channel `c` of an f32 tile, each block converting its own columns.
pub(crate) fn project_f64(out: MatMut<'_, f64>, m: MatRef<'_, f64>, tile: &Tile, c: usize) {
    split_columns(out, tile.channel(c), &|out, a| {
        let mut a64 = Mat::<f64>::zeros(a.nrows(), a.ncols());
        convert(a, a64.as_mut());
        matmul(out, Accum::Replace, m.transpose(), &a64, 1.0, Par::Seq)
    });
}

/// Columns per block of [`split_columns`] at most (blocks are 64 to 127 wide).
const SPLIT_COLUMNS: usize = 128;
/// Rows per block of [`split_rows`] at most.
const SPLIT_ROWS: usize = 4096;

/// Runs `f` on blocks of columns of `out` and `a` in parallel. The blocks depend on the
/// width alone, never on the number of threads: a product's kernel blocks its inner
/// dimension by the shape it is given, so blocks that followed the thread count would round
/// differently, and a DFMF file would depend on the machine that computed it (a band job
/// on one CPU against the one-machine build on two). Each block is a sequential product.
fn split_columns<T: Send + Sync, U: Sync>(
    out: MatMut<'_, T>,
    a: MatRef<'_, U>,
    f: &(dyn Fn(MatMut<'_, T>, MatRef<'_, U>) + Sync),
) {
    if a.ncols() < SPLIT_COLUMNS {
        return f(out, a);
    }
    let mid = a.ncols() / 2;
    let (left, right) = out.split_at_col_mut(mid);
    let (a_left, a_right) = a.split_at_col(mid);
    rayon::join(
        || split_columns(left, a_left, f),
        || split_columns(right, a_right, f),
    );
}

/// `out (rows x l) = a m` for a tile channel `a` (rows x n) and `m` (n x l), by blocks of
/// rows in parallel, each a sequential product: as [`split_columns`], blocks that depend on
/// the shape alone, so the result is the same on any number of threads.
pub(crate) fn sketch<T: Real>(mut out: MatMut<'_, T>, a: MatRef<'_, T>, m: MatRef<'_, T>) {
    fn split_rows<T: Real>(out: MatMut<'_, T>, a: MatRef<'_, T>, m: MatRef<'_, T>) {
        if a.nrows() < SPLIT_ROWS {
            return matmul(out, Accum::Replace, a, m, T::of(1.0), Par::Seq);
        }
        let mid = a.nrows() / 2;
        let (top, bottom) = out.split_at_row_mut(mid);
        let (a_top, a_bottom) = a.split_at_row(mid);
        rayon::join(
            || split_rows(top, a_top, m),
            || split_rows(bottom, a_bottom, m),
        );
    }
    split_rows(out.rb_mut(), a, m);
}

/// `dst = src` in f64, column by column over contiguous slices (a loop the compiler
/// vectorizes; element-wise indexing ran at 4 ns a value).
fn convert(src: MatRef<'_, f32>, mut dst: MatMut<'_, f64>) {
    for j in 0..src.ncols() {
        let s = src
            .col(j)
            .try_as_col_major()
            .expect("tile columns are contiguous");
        let d = dst
            .rb_mut()
            .col_mut(j)
            .try_as_col_major_mut()
            .expect("a fresh matrix");
        for (d, &s) in d.as_slice_mut().iter_mut().zip(s.as_slice()) {
            *d = s as f64;
        }
    }
}

/// `m` in precision `T`.
pub(crate) fn cast<T: Real>(m: &Mat<f64>) -> Mat<T> {
    Mat::from_fn(m.nrows(), m.ncols(), |i, j| T::of(m[(i, j)]))
}

/// `acc += m`, with `m` in precision `T`.
pub(crate) fn add_into<T: Real>(acc: &mut Mat<f64>, m: MatRef<'_, T>) {
    for j in 0..m.ncols() {
        for (a, &x) in acc.col_mut(j).iter_mut().zip(m.col(j).iter()) {
            *a += x.to_f64();
        }
    }
}

/// Where a run's time went, summed over its passes.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Timing {
    /// Seconds the reader spent in [`ColumnSource::read_columns`] (and the finiteness check).
    pub read_seconds: f64,
    /// Seconds the products spent waiting for a tile to arrive.
    pub wait_seconds: f64,
    /// Wall seconds of the passes.
    pub pass_seconds: f64,
}

impl Timing {
    /// Seconds of computing (pass time not spent waiting).
    pub fn compute_seconds(&self) -> f64 {
        (self.pass_seconds - self.wait_seconds).max(0.0)
    }
    /// Whether reading bounded the run: the products waited for data more than a quarter of
    /// the time, or reading took longer than computing.
    pub fn disk_bound(&self) -> bool {
        self.wait_seconds > 0.25 * self.pass_seconds || self.read_seconds > self.compute_seconds()
    }
}

/// Streams every column of `src` once, calling `f` on each tile in order. A reader thread
/// fills the next of two buffers while `f` works on the current one, so reading and computing
/// overlap; with `check`, a non-finite value is an error naming its position (the first pass
/// of a run checks; later passes read the same values).
pub(crate) fn for_each_tile(
    src: &dyn ColumnSource,
    tile_cols: usize,
    check: bool,
    timing: &mut Timing,
    mut f: impl FnMut(&Tile) -> Result<(), CompressError>,
) -> Result<(), CompressError> {
    let (rows, cols) = (src.n_rows(), src.n_cols());
    let width = tile_cols.min(cols);
    let start = Instant::now();
    type Full = Result<(usize, Vec<f32>, f64), CompressError>;
    let result = std::thread::scope(|scope| {
        // The channels live in this closure, so that an early return drops them and a
        // reader blocked on either wakes up and ends before the scope joins it.
        let (full_tx, full_rx) = mpsc::sync_channel::<Full>(1);
        let (free_tx, free_rx) = mpsc::channel::<Vec<f32>>();
        for _ in 0..2 {
            let _ = free_tx.send(vec![0.0f32; 3 * rows * width]);
        }
        scope.spawn(move || {
            for first in (0..cols).step_by(width) {
                let Ok(mut buf) = free_rx.recv() else { return };
                let n = width.min(cols - first);
                let t = Instant::now();
                let read = src
                    .read_columns(first, &mut buf[..3 * rows * n])
                    .map_err(CompressError::Source)
                    .and_then(|()| {
                        if check {
                            check_finite(&buf[..3 * rows * n], first, rows)
                        } else {
                            Ok(())
                        }
                    });
                let seconds = t.elapsed().as_secs_f64();
                let failed = read.is_err();
                if full_tx.send(read.map(|()| (first, buf, seconds))).is_err() || failed {
                    return;
                }
            }
        });
        let mut run = || -> Result<(), CompressError> {
            for _ in (0..cols).step_by(width) {
                let t = Instant::now();
                let (first, buf, read_seconds) = full_rx
                    .recv()
                    .map_err(|_| CompressError::Source("the reader stopped".into()))??;
                timing.wait_seconds += t.elapsed().as_secs_f64();
                timing.read_seconds += read_seconds;
                let n = width.min(cols - first);
                f(&Tile {
                    first,
                    n,
                    rows,
                    data: &buf[..3 * rows * n],
                })?;
                // The reader may have finished: a closed channel is fine here.
                let _ = free_tx.send(buf);
            }
            Ok(())
        };
        let result = run();
        drop(full_rx);
        drop(free_tx);
        result
    });
    timing.pass_seconds += start.elapsed().as_secs_f64();
    result
}

fn check_finite(buf: &[f32], first: usize, rows: usize) -> Result<(), CompressError> {
    // A branch-free scan per chunk (it vectorizes; `position` would not), then the position
    // only where a chunk holds a bad value.
    const CHUNK: usize = 4096;
    let bad = buf
        .chunks(CHUNK)
        .position(|c| !c.iter().fold(true, |ok, v| ok & v.is_finite()));
    let Some(chunk) = bad else { return Ok(()) };
    let pos = chunk * CHUNK
        + buf[chunk * CHUNK..]
            .iter()
            .position(|v| !v.is_finite())
            .expect("the chunk holds one");
    let (col, rest) = (pos / (3 * rows), pos % (3 * rows));
    Err(CompressError::NonFinite {
        col: first + col,
        channel: rest / rows,
        row: rest % rows,
        value: buf[pos],
    })
}
