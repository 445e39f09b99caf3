//! The bucket file of the one-read path: every image is read once, and its samples (one
//! per texel of the band) are written into the region of the tile each texel belongs to,
//! a one-pass transpose from image-major to tile-major order, as a shuffle does. The tiles
//! are then interpolated one by one from their regions.
//!
//! Region `k` holds tile `k`'s samples exactly as the tiled path holds them in memory
//! (image-major: for each image, the tile's texels in order, RGB f32), so both paths feed
//! the interpolation the same bits. One file with a region per tile rather than a file
//! per tile: a real state at a small budget has hundreds of tiles, more than a default
//! limit of open files allows.
//!
//! The file is `<scratch>/.<output name>.buckets-HOST-PID-RANDOM`, created new (never
//! through a planted link) and locked for the run's life: a new run for the same output
//! removes a killed run's file (one whose lock nobody holds, on any host sharing the
//! scratch folder) and starts clean, and the file is removed when its group of tiles is
//! interpolated (a scratch disk too small for every tile holds one group at a time,
//! `plan.rs`) or the run fails. Samples are f32 (12 bytes per texel and image), so the store is
//! bit for bit that of the tiled path.

use crate::options::ResampleError;
use std::fs::File;
use std::io::Write;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};

/// Bytes per bucketed sample (RGB f32), in the bucket file and in memory alike.
pub const SAMPLE_BYTES: u64 = std::mem::size_of::<[f32; 3]>() as u64;

/// The bucket file of one run, removed on drop.
pub(crate) struct Buckets {
    path: PathBuf,
    dir: PathBuf,
    file: File,
    /// Locked while this run lives; removes the file when dropped.
    _tmp: btf_core::io::Temporary,
    /// Byte offset of each tile's region, and the tile's texel count.
    regions: Vec<(u64, usize)>,
    needed: u64,
}

/// The start of the bucket files' names for the store `out`: `.<output name>.buckets-`,
/// then the writer's host, PID and random letters.
pub fn bucket_prefix(out: &Path) -> String {
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "store".into());
    format!(".{name}.buckets")
}

/// Removes the bucket files for `out` in `scratch` that killed runs left (on any host:
/// those whose lock nobody holds, see [`btf_core::io::remove_if_dead`]). Returns how many.
pub fn remove_dead_buckets(scratch: &Path, out: &Path) -> usize {
    let prefix = bucket_prefix(out);
    btf_core::io::remove_dead_temporaries_in(scratch, &|n: &str| n.starts_with(&prefix), false)
}

/// Bytes free to an unprivileged writer in `dir`, if the file system says.
pub fn free_bytes(dir: &Path) -> Option<u64> {
    rustix::fs::statvfs(dir)
        .ok()
        .map(|s| s.f_bavail.saturating_mul(s.f_frsize))
}

/// Whether an I/O error means the disk (or the writer's share of it) is full.
fn is_full(e: &std::io::Error) -> bool {
    // ENOSPC, EFBIG (the file may not grow: a size limit), EDQUOT.
    matches!(e.raw_os_error(), Some(28 | 27 | 122))
}

impl Buckets {
    /// Creates the bucket file for tiles of `tile_lens` texels over `n_images` images,
    /// after removing any left by a killed run. Nothing is reserved: the file grows as
    /// samples arrive, and a disk that fills up is an error naming the folder.
    pub(crate) fn create(
        scratch: &Path,
        out: &Path,
        tile_lens: &[usize],
        n_images: usize,
    ) -> Result<Self, ResampleError> {
        let mut regions = Vec::with_capacity(tile_lens.len());
        let mut offset = 0u64;
        for &len in tile_lens {
            regions.push((offset, len));
            offset += len as u64 * n_images as u64 * SAMPLE_BYTES;
        }
        remove_dead_buckets(scratch, out);
        let prefix = format!("{}-", bucket_prefix(out));
        let (tmp, file) = btf_core::io::Temporary::in_dir(scratch, &prefix).map_err(|source| {
            ResampleError::Scratch {
                path: scratch.join(format!("{prefix}*")),
                source,
            }
        })?;
        Ok(Self {
            dir: scratch.to_owned(),
            path: tmp.path().to_owned(),
            file,
            _tmp: tmp,
            regions,
            needed: offset,
        })
    }

    /// The error for a failed write: a full disk names the folder and the bytes needed.
    fn write_error(&self, source: std::io::Error) -> ResampleError {
        if is_full(&source) {
            ResampleError::ScratchFull {
                dir: self.dir.clone(),
                needed: self.needed,
                free: free_bytes(&self.dir),
                cause: source.to_string(),
            }
        } else {
            ResampleError::Scratch {
                path: self.path.clone(),
                source,
            }
        }
    }

    /// Writes image `image`'s samples of tile `tile` into the tile's region.
    pub(crate) fn write(
        &self,
        tile: usize,
        image: usize,
        samples: &[[f32; 3]],
    ) -> Result<(), ResampleError> {
        let (base, len) = self.regions[tile];
        assert_eq!(samples.len(), len, "one image's samples of the whole tile");
        let offset = base + (image * len) as u64 * SAMPLE_BYTES;
        self.file
            .write_all_at(bytemuck::cast_slice(samples), offset)
            .map_err(|e| self.write_error(e))
    }

    /// Reads tile `tile`'s region (all images) into `out`, image-major.
    pub(crate) fn read(&self, tile: usize, out: &mut [[f32; 3]]) -> Result<(), ResampleError> {
        let (base, _) = self.regions[tile];
        self.file
            .read_exact_at(bytemuck::cast_slice_mut(out), base)
            .map_err(|source| ResampleError::Scratch {
                path: self.path.clone(),
                source,
            })
    }
}

/// Measures how fast `dir` takes sequential writes: 32 MiB written and synced, bytes per
/// second (`None` when the test file cannot be written).
pub fn measure_write_rate(dir: &Path) -> Option<f64> {
    const BYTES: usize = 32 << 20;
    let result = (|| -> std::io::Result<f64> {
        // A locked temporary of an unpredictable name, removed when it drops.
        let (_tmp, mut file) = btf_core::io::Temporary::in_dir(dir, ".btf-scratch-probe-")?;
        let chunk = vec![0x5au8; 1 << 20];
        let start = std::time::Instant::now();
        for _ in 0..BYTES / chunk.len() {
            file.write_all(&chunk)?;
        }
        file.sync_data()?;
        Ok(BYTES as f64 / start.elapsed().as_secs_f64().max(1e-6))
    })();
    result.ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_hold_each_tile_image_major_and_the_file_goes_with_the_run() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("s.resampled");
        // A stale file of a killed run (the old fixed name, and a new one of another host
        // whose lock nobody holds) is removed.
        std::fs::write(dir.path().join(".s.resampled.buckets"), b"stale").unwrap();
        std::fs::write(
            dir.path().join(".s.resampled.buckets-far-7-abcdefghij"),
            b"stale",
        )
        .unwrap();
        let b = Buckets::create(dir.path(), &out, &[3, 2], 4).unwrap();
        // A second run for the same output while this one lives leaves its file alone.
        assert_eq!(remove_dead_buckets(dir.path(), &out), 0);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        for image in 0..4 {
            let v = |t: usize| [image as f32, t as f32, -1.0];
            b.write(0, image, &[v(0), v(1), v(2)]).unwrap();
            b.write(1, image, &[v(3), v(4)]).unwrap();
        }
        let mut tile = vec![[0.0f32; 3]; 8];
        b.read(1, &mut tile).unwrap();
        assert_eq!(tile[5], [2.0, 4.0, -1.0], "image 2, second texel of tile 1");
        drop(b);
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        assert!(free_bytes(dir.path()).is_some_and(|f| f > 0));
    }
}
