//! Streaming the source tile by tile, with the next tile read while the current one is
//! multiplied, and the two precisions of the products over the store.

use crate::{ColumnSource, CompressError};
use faer::{Mat, MatRef};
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
        for j in 0..tile.n {
            let src = &tile.data[(j * 3 + c) * tile.rows..][..tile.rows];
            for (d, &s) in scratch.col_mut(j).iter_mut().zip(src) {
                *d = s as f64;
            }
        }
        scratch.as_ref()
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
/// overlap; a non-finite value is an error naming its position.
pub(crate) fn for_each_tile(
    src: &dyn ColumnSource,
    tile_cols: usize,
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
                    .and_then(|()| check_finite(&buf[..3 * rows * n], first, rows));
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
    match buf.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(pos) => {
            let (col, rest) = (pos / (3 * rows), pos % (3 * rows));
            Err(CompressError::NonFinite {
                col: first + col,
                channel: rest / rows,
                row: rest % rows,
                value: buf[pos],
            })
        }
    }
}
