//! The plan of a resampling run, chosen and printed before it starts: how the images are
//! read, how many times, what goes to the scratch disk, the peak memory, and how long the
//! reading should take from a measured decode rate.
//!
//! Two ways to read a capture whose samples do not fit the memory budget:
//! - **tiles** (the first release's method): texels in tiles that fit the budget, every
//!   image decoded once per tile. Bytes read and decode time grow with the number of tiles,
//!   which grows with texels x images / budget: a real state (52 272 images, 900 x 400
//!   texels) at 16 GiB is 14 passes over hundreds of GB of EXR.
//! - **buckets**: every image decoded once, its samples written to the bucket file on the
//!   scratch disk, region by tile ([`crate::scratch`]); then each tile is interpolated from
//!   its region. Reading costs one decode of the capture plus one write and one read of
//!   12 bytes per texel and image.
//!
//! Partial decoding (only the scan-line blocks a tile's footprints touch) was not built:
//! at oblique views and rotated turntable positions a band of texels maps to a slanted
//! strip that touches most blocks of the image, and the buckets already bring any budget
//! down to one decode.
//!
//! When the scratch disk (its free space, or `--scratch-limit`) cannot hold the whole bucket
//! file, the tiles are bucketed in groups that fit, one read of the images per group: a
//! real state's 226 GB of samples on 60 GB of scratch is 5 reads instead of the tiles
//! method's 22.
//!
//! `auto` (the default) takes tiles when one tile holds the band (one read, no scratch), and
//! otherwise the cheaper by the estimate: tiles x decode time against groups x decode time
//! plus the bucket file written and read at the scratch disk's measured write rate; buckets
//! when no image could be decoded to measure.

use crate::options::{Options, ReadMethod, ResampleError};
use crate::scratch::{SAMPLE_BYTES, free_bytes, measure_write_rate};
use crate::surface::height_map_in_use;
use btf_capture::{ExrError, Manifest, read_rgb};
use rayon::prelude::*;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A measured decode rate.
#[derive(Clone, Copy, Debug)]
pub struct DecodeRate {
    /// Images decoded for the measurement (in parallel, as the run does).
    pub images: usize,
    /// Their wall time, seconds.
    pub seconds: f64,
    /// Their bytes on disk.
    pub bytes: u64,
}

impl DecodeRate {
    /// Images per second.
    pub fn images_per_s(&self) -> f64 {
        self.images as f64 / self.seconds.max(1e-9)
    }
}

/// The scratch side of a plan.
#[derive(Clone, Debug)]
pub struct ScratchPlan {
    /// The folder.
    pub dir: PathBuf,
    /// The samples of every tile: bytes written to (and read from) bucket files in all.
    pub bytes: u64,
    /// The largest bucket file at once (one group of tiles), bytes.
    pub peak_bytes: u64,
    /// Tiles bucketed per read of the images.
    pub group_tiles: usize,
    /// Groups, hence reads of the images.
    pub groups: usize,
    /// Bytes free there when planned.
    pub free: Option<u64>,
    /// The most the run may put there: the free space, or `--scratch-limit` when lower.
    pub limit: Option<u64>,
    /// Its measured sequential write rate, bytes per second.
    pub write_rate: Option<f64>,
}

/// What a run will do, before it does it.
#[derive(Clone, Debug)]
pub struct RunPlan {
    /// The texels resampled (all, or a band of rows).
    pub texels: Range<usize>,
    /// Texels per tile of the chosen method (the buckets method's tiles can be larger: they
    /// need no decoded image per worker).
    pub tile_texels: usize,
    /// Tiles of the chosen method.
    pub tiles: usize,
    /// Tiles (and passes over the images) of the tiles method.
    pub tiled_tiles: usize,
    /// The method chosen.
    pub method: ReadMethod,
    /// Why it was chosen.
    pub reason: String,
    /// Images in the capture.
    pub n_images: usize,
    /// The images' bytes on disk (one read), of those that exist.
    pub image_bytes: u64,
    /// The scratch disk and the bucket file (considered whenever there is more than one
    /// tile; used by the buckets method).
    pub scratch: Option<ScratchPlan>,
    /// The planned peak of the buffers the budget covers, with the process headroom, bytes.
    pub peak_bytes: u64,
    /// The measured decode rate (`None` when no image could be read).
    pub decode: Option<DecodeRate>,
}

impl RunPlan {
    /// Passes over the images of `method`.
    pub fn passes_of(&self, method: ReadMethod) -> usize {
        match method {
            ReadMethod::Tiles => self.tiled_tiles,
            ReadMethod::Buckets => self.scratch.as_ref().map_or(1, |s| s.groups),
        }
    }

    /// Passes over the images of the chosen method.
    pub fn passes(&self) -> usize {
        self.passes_of(self.method)
    }

    /// Bytes read by `method`: its passes over the images, and the bucket file read back.
    pub fn bytes_read_of(&self, method: ReadMethod) -> u64 {
        self.passes_of(method) as u64 * self.image_bytes
            + match method {
                ReadMethod::Tiles => 0,
                ReadMethod::Buckets => self.scratch.as_ref().map_or(0, |s| s.bytes),
            }
    }

    /// Bytes written to bucket files in all (0 for tiles).
    pub fn scratch_bytes(&self) -> u64 {
        match self.method {
            ReadMethod::Tiles => 0,
            ReadMethod::Buckets => self.scratch.as_ref().map_or(0, |s| s.bytes),
        }
    }

    /// Seconds to decode every image once, from the measured rate.
    pub fn decode_seconds(&self) -> Option<f64> {
        self.decode.map(|d| self.n_images as f64 / d.images_per_s())
    }

    /// The estimated reading time of `method`: its decodes, and for buckets the file
    /// written and read back at the measured write rate. Interpolation is not included
    /// (it is the same for both methods).
    pub fn estimate_seconds_of(&self, method: ReadMethod) -> Option<f64> {
        let decode = self.decode_seconds()? * self.passes_of(method) as f64;
        match method {
            ReadMethod::Tiles => Some(decode),
            ReadMethod::Buckets => {
                let s = self.scratch.as_ref()?;
                Some(decode + 2.0 * s.bytes as f64 / s.write_rate?)
            }
        }
    }

    /// The plan as printed before a run, one item per line.
    pub fn describe(&self) -> String {
        let gb = |b: u64| format!("{:.3} GB", b as f64 / 1e9);
        let mut t = format!(
            "plan: {} texels in {} tiles of {}; read by {} ({}).\n",
            self.texels.len(),
            self.tiles,
            self.tile_texels,
            self.method.name(),
            self.reason
        );
        t += &format!(
            "  passes over the {} images: {}; bytes read {} ({} of images per pass)\n",
            self.n_images,
            self.passes(),
            gb(self.bytes_read_of(self.method)),
            gb(self.image_bytes)
        );
        match (&self.scratch, self.method) {
            (Some(s), ReadMethod::Buckets) => {
                t += &format!(
                    "  scratch: {} of bucket file in '{}' ({} free{})",
                    gb(s.peak_bytes),
                    s.dir.display(),
                    s.free.map_or("unknown".into(), gb),
                    match s.limit {
                        Some(l) if s.free.is_none_or(|f| l < f) => format!(", limit {}", gb(l)),
                        _ => String::new(),
                    }
                );
                if s.groups > 1 {
                    t += &format!(
                        "; {} groups of {} tiles, {} written and read in all",
                        s.groups,
                        s.group_tiles,
                        gb(s.bytes)
                    );
                }
                t += "\n";
            }
            (Some(s), ReadMethod::Tiles) => {
                t += &format!(
                    "  scratch: none (buckets would need {} in '{}', {} free)\n",
                    gb(s.bytes),
                    s.dir.display(),
                    s.free.map_or("unknown".into(), gb)
                )
            }
            (None, _) => t += "  scratch: none\n",
        }
        t += &format!("  peak memory: {} (planned)\n", gb(self.peak_bytes));
        match self.decode {
            Some(d) => {
                t += &format!(
                    "  decode measured on {} images: {:.1} images/s, {:.0} MB/s of EXR\n",
                    d.images,
                    d.images_per_s(),
                    d.bytes as f64 / d.seconds.max(1e-9) / 1e6
                );
                for m in ReadMethod::ALL {
                    if let Some(e) = self.estimate_seconds_of(m) {
                        t += &format!(
                            "  estimated reading time by {}: {e:.1} s{}\n",
                            m.name(),
                            if m == self.method { " (chosen)" } else { "" }
                        );
                    }
                }
                if let Some(rate) = self.scratch.as_ref().and_then(|s| s.write_rate) {
                    t += &format!(
                        "  (scratch writes measured at {:.0} MB/s; interpolation not included)\n",
                        rate / 1e6
                    );
                }
            }
            None => t += "  decode rate: no image could be read to measure it\n",
        }
        t
    }
}

/// The texels of the run: the whole sample, or the rows `opts.texel_rows`.
pub fn texel_range(m: &Manifest, opts: &Options) -> Result<Range<usize>, ResampleError> {
    let [w, h] = m.sample.resolution;
    match opts.texel_rows {
        None => Ok(0..w as usize * h as usize),
        Some([a, b]) if a < b && b <= h => Ok(a as usize * w as usize..b as usize * w as usize),
        Some([a, b]) => Err(ResampleError::Rows(format!(
            "{a}..{b}: expected START..END with START < END <= {h} (the sample's rows)"
        ))),
    }
}

/// Decodes images spread over the capture, in parallel as the run does, in rounds of two
/// per thread until a quarter of a second or 64 rounds have passed, and times them.
fn measure_decode(refs: &[btf_capture::ImageRef]) -> Option<DecodeRate> {
    let batch = 2 * rayon::current_num_threads();
    if refs.is_empty() {
        return None;
    }
    // A stride through the table that visits every rotation, camera and LED.
    let stride = (refs.len() / (64 * batch)).max(1) | 1;
    let mut next = 0usize;
    let (mut images, mut bytes, mut tried) = (0usize, 0u64, 0usize);
    let start = Instant::now();
    while start.elapsed().as_secs_f64() < 0.25 && tried < 64 * batch && tried < refs.len() {
        let picked: Vec<&PathBuf> = (0..batch)
            .map(|_| {
                next = (next + stride) % refs.len();
                &refs[next].path
            })
            .collect();
        tried += batch;
        let read: Vec<u64> = picked
            .par_iter()
            .filter_map(|p| {
                read_rgb(p).ok()?;
                std::fs::metadata(p).ok().map(|md| md.len())
            })
            .collect();
        images += read.len();
        bytes += read.iter().sum::<u64>();
    }
    let seconds = start.elapsed().as_secs_f64();
    (images > 0).then(|| DecodeRate {
        images,
        // Failed reads took time too: charge the rate only for the share that decoded.
        seconds: seconds * images as f64 / tried as f64,
        bytes,
    })
}

/// Plans the run of `opts` writing `out`: tiling, method, scratch, peak memory and the
/// decode rate. Fails on the first missing image unless `skip_missing`, and on a
/// `--scratch` that is not a folder, before measuring anything. Measures (a few image decodes, a 32 MiB write on the scratch disk when the
/// buckets are a candidate) but writes nothing that stays.
pub fn plan_run(m: &Manifest, out: &Path, opts: &Options) -> Result<RunPlan, ResampleError> {
    let texels = texel_range(m, opts)?;
    if let Some(dir) = opts.scratch.as_ref().filter(|d| !d.is_dir()) {
        return Err(ResampleError::ScratchDir(dir.clone()));
    }
    let refs = m.image_refs();
    let image_bytes = image_bytes(&refs, opts.skip_missing)?;
    let n_texels = texels.len();
    let phases = budget_phases(m, opts, n_texels);
    if opts.memory_budget < phases.fixed + phases.per_texel {
        return Err(ResampleError::Budget {
            budget: opts.memory_budget,
            needed: phases.fixed + phases.per_texel,
        });
    }
    let tile_texels =
        (((opts.memory_budget - phases.fixed) / phases.per_texel) as usize).clamp(1, n_texels);
    let tiles = n_texels.div_ceil(tile_texels);
    let bucket_fixed = phases.fixed - phases.decode_buffers;
    let bucket_tile =
        (((opts.memory_budget - bucket_fixed) / phases.per_texel) as usize).clamp(1, n_texels);
    let bucket_tiles = n_texels.div_ceil(bucket_tile);
    let decode = measure_decode(&refs);
    let tiled_peak = phases.fixed + phases.per_texel * tile_texels as u64;
    let bucket_peak = (bucket_fixed + phases.per_texel * bucket_tile as u64).max(phases.distribute);
    let mut plan = RunPlan {
        texels,
        tile_texels,
        tiles,
        tiled_tiles: tiles,
        method: ReadMethod::Tiles,
        reason: String::new(),
        n_images: refs.len(),
        image_bytes,
        scratch: None,
        peak_bytes: tiled_peak,
        decode,
    };
    if tiles > 1 || opts.read == Some(ReadMethod::Buckets) {
        let dir = match &opts.scratch {
            Some(d) => d.clone(),
            None => out
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."))
                .to_owned(),
        };
        if !dir.is_dir() {
            return Err(ResampleError::ScratchDir(dir));
        }
        let per_texel = refs.len() as u64 * SAMPLE_BYTES;
        let free = free_bytes(&dir);
        let limit = match (free, opts.scratch_limit) {
            (Some(f), Some(l)) => Some(f.min(l)),
            (f, l) => f.or(l),
        };
        let tile_bytes = bucket_tile as u64 * per_texel;
        let group_tiles = limit.map_or(bucket_tiles, |l| {
            ((l / tile_bytes.max(1)) as usize).min(bucket_tiles)
        });
        plan.scratch = Some(ScratchPlan {
            bytes: n_texels as u64 * per_texel,
            peak_bytes: (group_tiles.max(1) * bucket_tile).min(n_texels) as u64 * per_texel,
            groups: bucket_tiles.div_ceil(group_tiles.max(1)),
            group_tiles,
            free,
            limit,
            write_rate: measure_write_rate(&dir),
            dir,
        });
    }
    // The scratch must hold one tile's samples at least.
    let scratch_fits = plan.scratch.as_ref().is_some_and(|s| s.group_tiles > 0);
    let over_budget = bucket_peak > opts.memory_budget;
    (plan.method, plan.reason) = choose_method(&plan, opts.read, scratch_fits, over_budget);
    if plan.method == ReadMethod::Buckets {
        let s = plan.scratch.as_ref().expect("planned with the buckets");
        if s.group_tiles == 0 {
            return Err(ResampleError::ScratchFull {
                dir: s.dir.clone(),
                needed: bucket_tile as u64 * refs.len() as u64 * SAMPLE_BYTES,
                free: s.free,
                cause: format!(
                    "not enough room before the run{} for one tile's samples (a smaller \
                     --memory-budget makes smaller tiles)",
                    match opts.scratch_limit {
                        Some(l) => format!(" within --scratch-limit {l} bytes"),
                        None => String::new(),
                    }
                ),
            });
        }
        if over_budget {
            return Err(ResampleError::Budget {
                budget: opts.memory_budget,
                needed: bucket_peak,
            });
        }
        plan.peak_bytes = bucket_peak;
        plan.tile_texels = bucket_tile;
        plan.tiles = bucket_tiles;
    }
    Ok(plan)
}

/// The image files' bytes in all, one `metadata` each; the first missing one is an error
/// unless `skip_missing`.
fn image_bytes(refs: &[btf_capture::ImageRef], skip_missing: bool) -> Result<u64, ResampleError> {
    let mut bytes = 0u64;
    for r in refs {
        match std::fs::metadata(&r.path) {
            Ok(md) if md.is_file() => bytes += md.len(),
            _ if skip_missing => {}
            _ => {
                return Err(ResampleError::Image(ExrError::Missing {
                    path: r.path.clone(),
                }));
            }
        }
    }
    Ok(bytes)
}

/// The read method of a tiled plan (`plan.tiles` tiles, its scratch planned where there is
/// one) and why: as asked, else the cheaper by the cost model where both can run.
fn choose_method(
    plan: &RunPlan,
    read: Option<ReadMethod>,
    scratch_fits: bool,
    over_budget: bool,
) -> (ReadMethod, String) {
    let tiles = plan.tiles;
    match read {
        Some(ReadMethod::Tiles) => (ReadMethod::Tiles, "as asked".into()),
        Some(ReadMethod::Buckets) => (ReadMethod::Buckets, "as asked".into()),
        None if tiles == 1 => (
            ReadMethod::Tiles,
            "one tile holds every texel: one read, no scratch".into(),
        ),
        None if !scratch_fits => (
            ReadMethod::Tiles,
            "the scratch folder cannot hold one tile's samples".into(),
        ),
        None if over_budget => (
            ReadMethod::Tiles,
            "the bucket pass's buffers exceed the memory budget".into(),
        ),
        None => match (
            plan.estimate_seconds_of(ReadMethod::Tiles),
            plan.estimate_seconds_of(ReadMethod::Buckets),
        ) {
            (Some(t), Some(b)) if t <= b => (
                ReadMethod::Tiles,
                format!("cheaper by the estimate: {t:.1} s against {b:.1} s"),
            ),
            (Some(t), Some(b)) => (
                ReadMethod::Buckets,
                format!("cheaper by the estimate: {b:.1} s against {t:.1} s"),
            ),
            _ => (
                ReadMethod::Buckets,
                format!(
                    "{tiles} tiles would read every image {tiles} times, the buckets {}",
                    plan.passes_of(ReadMethod::Buckets)
                ),
            ),
        },
    }
}

/// What the budget must cover: per texel of a tile, once for the whole run, and the peak of
/// the buckets method's distribution pass.
pub(crate) struct Phases {
    pub per_texel: u64,
    pub fixed: u64,
    pub distribute: u64,
    /// The part of `fixed` that holds decoded images (one per worker): the buckets method's
    /// tiles do not need it, their samples come from the bucket file.
    pub decode_buffers: u64,
}

/// Texels whose surfaces the distribution pass computes at once (then keeps only their
/// points and visibility bits).
pub(crate) const SURFACE_CHUNK: usize = 1024;

/// The budget's terms for `n_texels` texels (the run's band) on a grid of `n_dirs`: the
/// sums of the buffers' own size functions (faer's `StackReq` pattern), so that a buffer
/// that changes its type changes the plan with it.
pub(crate) fn budget_phases(m: &Manifest, opts: &Options, n_texels: usize) -> Phases {
    use crate::sample::{SamplePoints, ViewFootprints};
    use crate::surface::TexelSurface;
    use crate::texel::{FRACTION_BYTES, TexelScratch, tile_bytes_per_texel};
    let (n_dirs, budget) = (opts.grid.len() as u64, opts.memory_budget);
    let n_images = m.n_images() as u64;
    let n_angles = n_dirs * n_dirs;
    let values = 3 * n_angles;
    // One visibility flag per (rotation, camera) and per (rotation, LED).
    let n_rot = m.n_rotations() as u64;
    let flags = n_rot * (m.device.cameras.len() + m.device.leds.len()) as u64;
    let threads = rayon::current_num_threads() as u64;
    // Per worker, the footprints of a run of one view's images.
    let footprints = threads * ViewFootprints::TEXEL_BYTES;
    let per_texel =
        tile_bytes_per_texel(n_images, values) + TexelSurface::bytes(flags) + footprints;
    let largest_pixels = m
        .device
        .cameras
        .iter()
        .map(|c| c.image_size[0] as u64 * c.image_size[1] as u64)
        .max()
        .unwrap_or(0);
    // One decoded image, and the taps of large footprints in it.
    let image = btf_capture::RgbImage::bytes(largest_pixels as usize, 1)
        + largest_pixels * ViewFootprints::TAP_BYTES;
    let n_views = (m.n_rotations() * m.device.cameras.len()) as u64;
    // Per worker: one image, and one texel's interpolation and scratch.
    let per_worker = image
        + crate::interpolate::texel_bytes(n_views, n_images, n_dirs)
        + TexelScratch::bytes(n_images, n_angles);
    let texels = n_texels as u64;
    let fixed = threads * per_worker + texels * FRACTION_BYTES + process_headroom(budget);
    // The distribution pass: per worker one image and one image's samples of every texel;
    // every texel's point and visibility bits (with a height map) and its fractions; one
    // chunk of full surfaces.
    let relief = height_map_in_use(m, opts.ignore_height_map).is_some();
    let area = opts.footprint == crate::TexelFootprint::Area;
    let bits = if relief { flags } else { 0 };
    let distribute = threads * image
        + texels * (threads * SAMPLE_BYTES + footprints)
        + texels * (SamplePoints::bytes_per_texel(bits, area) + FRACTION_BYTES)
        + SURFACE_CHUNK as u64 * TexelSurface::bytes(flags)
        + process_headroom(budget);
    Phases {
        per_texel,
        fixed,
        distribute,
        decode_buffers: threads * btf_capture::RgbImage::bytes(largest_pixels as usize, 1),
    }
}

/// What the process needs besides the planned buffers (code, stacks, allocator slack),
/// kept out of the budget so that peak RSS, not only the buffers, stays under it. The floor:
/// `btf` alone peaks at 10 MiB (`btf check`), and with 12 MiB a 26 MiB bucket run planned at
/// 25.7 MiB peaked at 26.1 MiB on a loaded 2-core machine (the test gate, other tests beside
/// it); 14 MiB keeps it under.
fn process_headroom(budget: u64) -> u64 {
    (budget / 16).max(14 << 20)
}
