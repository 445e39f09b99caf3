//! Captures -> per-texel ABRDFs on the angular grid.
//!
//! For every texel of the sample plane and every image, the texel centre is projected into
//! the image (pinhole camera, turntable rotation), the HDR pixel is sampled bilinearly and
//! divided by the LED's irradiance `I / d^2` at the texel, giving one measured
//! `rho(view, light)` with view and light expressed in the texel's own frame (per texel, not
//! per image: the cameras and LEDs are at finite distance, so every texel sees them under
//! its own angles). Without a height map the sample frame is the texel frame (the sample is
//! flat, +x tangent); with one ([`crate::surface`]), each texel is projected through its
//! surface point, its directions are expressed in its tilted local frame, the LED distance
//! is measured from that point, and cameras and LEDs hidden by the relief are masked.
//!
//! The scattered measurements are then interpolated onto the target grid texel by texel by
//! [`crate::interpolate`] (separable over lights, then views; half-vector aligned, with the
//! reciprocal estimate, on f_r by default; every choice an option), and converted to colour
//! model 11.
//!
//! Bad samples are masked, never averaged in: a bilinear footprint with a NaN, infinite
//! or saturated pixel; a texel that projects outside the image or behind the camera; a
//! footprint that reaches past the physical sample's edge (it would mix in the background;
//! the physical sample is the material region plus `sample.margin_mm`). A
//! blend with masked vertices, or beyond the hull of the measured directions (where the
//! zero-weight horizon ring would fade it), is renormalized over its valid vertices and
//! counted as partial. A target with no valid vertex takes the nearest measured view's
//! value for the same target light (counted as nearest-filled); with none at all it is zero
//! (counted as empty). Everything is counted in the store's coverage.
//!
//! Memory stays under the budget whatever the capture size: texels are processed in tiles
//! sized so that a tile's samples (texels x images x RGB f32) plus its output fit. The
//! samples of a tile come either from a pass over every image (the tiles method) or from
//! the bucket file that one pass over every image wrote on the scratch disk (the buckets
//! method); [`crate::plan`] chooses and prints which before the run. Both give the same
//! store, bit for bit. A run may cover a band of texel rows only (a partial store, for
//! one state on several machines).

use crate::interpolate::{Interpolation, Prior, Residual, Selection, TexelCapture};
use crate::options::{Options, ReadMethod, ResampleError, TexelFootprint};
use crate::plan::{RunPlan, SURFACE_CHUNK, plan_run};
use crate::sample::*;
use crate::scratch::Buckets;
use crate::store::{Coverage, StoreHeader, StoreWriter};
use crate::surface::{TexelSurface, height_map_in_use};
use crate::texel::{TexelScratch, interpolate_texel};
use btf_capture::Manifest;
use btf_core::colour::encode_model11;
use glam::DVec3;
use rayon::prelude::*;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// What a run did.
#[derive(Clone, Debug)]
pub struct Report {
    /// The written store's header, with its coverage counts.
    pub header: StoreHeader,
    /// The plan the run followed.
    pub plan: RunPlan,
    /// Images read, over all passes.
    pub images_read: u64,
    /// Images skipped as missing or unreadable.
    pub skipped: Vec<PathBuf>,
    /// With the held-out selection: texels per choice (index of
    /// [`crate::select::CANDIDATES`]).
    pub choices: Option<[u64; crate::select::CANDIDATES.len()]>,
    /// With the view-rings selection: per theta ring of the grid, how many texels took the
    /// fit prior there.
    pub prior_rings: Option<RingShares>,
    /// With reciprocity on: the disagreement of the forward and reciprocal estimates where
    /// both are dense, over the whole state and per texel (relative RMS, `None` for a texel
    /// without dense targets).
    pub reciprocity: Option<(Residual, Vec<Option<f64>>)>,
}

/// Per theta ring of the grid (ascending), the texels whose target views there took the fit
/// prior, of `texels`.
#[derive(Clone, Debug, PartialEq)]
pub struct RingShares {
    /// The rings' view elevations, degrees.
    pub thetas_deg: Vec<f64>,
    /// Per ring, the texels that took the prior there.
    pub with_prior: Vec<u64>,
    /// The texels with the selection.
    pub texels: u64,
}

/// Resamples the capture of `manifest` into a store at `out`, by the plan [`plan_run`]
/// makes.
pub fn resample(
    manifest: &Manifest,
    out: &Path,
    opts: &Options,
    on_image: &(dyn Fn() + Sync),
    on_texel: &(dyn Fn() + Sync),
) -> Result<Report, ResampleError> {
    let plan = plan_run(manifest, out, opts)?;
    resample_planned(manifest, out, opts, plan, on_image, on_texel)
}

/// The running totals of a run's interpolated tiles.
#[derive(Default)]
struct Totals {
    coverage: Coverage,
    per_texel_cov: Vec<[f32; 4]>,
    residual: Residual,
    per_texel_residual: Vec<Option<f64>>,
    /// The texel table's rows, with the fit prior or the held-out selection.
    table: Vec<f32>,
    /// Texels per held-out choice.
    choices: [u64; crate::select::CANDIDATES.len()],
    /// Texels per theta ring that took the prior (view-rings selection), and texels.
    prior_rings: Vec<u64>,
    ring_texels: u64,
}

impl Totals {
    /// Nothing added yet, for a grid of `n_rings` theta rings.
    fn new(n_rings: usize) -> Self {
        Self {
            prior_rings: vec![0; n_rings],
            ..Self::default()
        }
    }

    /// The texels per ring that took the prior, of the rings `thetas_deg`.
    fn ring_shares(&self, thetas_deg: Vec<f64>) -> RingShares {
        RingShares {
            thetas_deg,
            with_prior: self.prior_rings.clone(),
            texels: self.ring_texels,
        }
    }

    /// Adds one texel's output (with its row of the texel table where the run writes one).
    fn add(&mut self, o: &TexelOutput, with_table: bool) {
        self.per_texel_cov.push(o.fractions);
        self.coverage.add(&o.coverage);
        self.residual.add(&o.residual);
        self.per_texel_residual.push(o.residual.relative());
        if with_table {
            self.table.extend(texel_row(o));
            if let Some(c) = o.choice {
                self.choices[c as usize] += 1;
            }
            if let Some(mask) = o.prior_rings {
                for (r, n) in self.prior_rings.iter_mut().enumerate() {
                    *n += (mask >> r) & 1;
                }
                self.ring_texels += 1;
            }
        }
    }
}

/// Reads one image for `points`, masking its column when it is missing or unreadable and
/// `skip_missing` is on.
fn sample_or_skip(
    manifest: &Manifest,
    r: &btf_capture::ImageRef,
    points: &SamplePoints,
    footprints: &ViewFootprints,
    column: &mut [[f32; 3]],
    skip_missing: bool,
    skipped: &Mutex<Vec<PathBuf>>,
) -> Result<Coverage, ResampleError> {
    match sample_image(manifest, r, points, footprints, column) {
        Ok(c) => Ok(c),
        Err(e) if skip_missing && matches!(e, ResampleError::Image(_)) => {
            // A failed read may have written part of the column: mask it all.
            column.fill([f32::NAN; 3]);
            skipped.lock().unwrap().push(r.path.clone());
            Ok(Coverage {
                samples: column.len() as u64,
                masked_skipped: column.len() as u64,
                ..Default::default()
            })
        }
        Err(e) => Err(e),
    }
}

/// Resamples by a plan from [`plan_run`] (which a caller may print first).
pub fn resample_planned(
    manifest: &Manifest,
    out: &Path,
    opts: &Options,
    plan: RunPlan,
    on_image: &(dyn Fn() + Sync),
    on_texel: &(dyn Fn() + Sync),
) -> Result<Report, ResampleError> {
    opts.interpolation.check().map_err(ResampleError::Method)?;
    let grid_dirs = opts.grid.unit_vectors();
    let ring_thetas = view_rings_of(opts, &grid_dirs)?;
    let n_dirs = grid_dirs.len();
    let texels = plan.texels.clone();
    let tile_texels = plan.tile_texels;
    let refs = manifest.image_refs();
    let runs = view_runs(&refs);
    let rig = Rig::new(manifest);
    let header = store_header(manifest, opts);
    // A killed run's half-written store (under its temporary name) goes before this one
    // starts, as its bucket file does.
    btf_core::io::remove_dead_temporaries(out);
    let mut writer = StoreWriter::create(out, header)?;
    let mut totals = Totals::new(ring_thetas.len());
    let with_table = writes_table(&opts.interpolation);
    let skipped = Mutex::new(Vec::new());
    let images_read = AtomicU64::new(0);
    let relief = height_map_in_use(manifest, opts.ignore_height_map);
    let half_texel = (opts.footprint == TexelFootprint::Area).then(|| {
        let [w, h] = manifest.sample.resolution;
        let [sx, sy] = manifest.sample.size_mm;
        [0.5 * sx / w as f64, 0.5 * sy / h as f64]
    });
    let tiles: Vec<Range<usize>> = texels
        .clone()
        .step_by(tile_texels)
        .map(|s| s..(s + tile_texels).min(texels.end))
        .collect();
    let surfaces_of = |tile: Range<usize>| -> Vec<TexelSurface> {
        tile.into_par_iter()
            .map(|t| rig.surface(texel_centre(manifest, t), relief))
            .collect()
    };

    // Tiles in groups: the tiles method reads every image for each tile (one group of all
    // the tiles); the buckets method reads every image once per group, its column of
    // samples split into the regions of the group's tiles in the bucket file, and then
    // interpolates the group's tiles from it.
    let group_tiles = match plan.method {
        ReadMethod::Tiles => tiles.len(),
        ReadMethod::Buckets => plan.scratch.as_ref().map_or(tiles.len(), |s| s.group_tiles),
    };
    // The tile buffers are reused by every tile of a group, and allocated after the
    // group's distribution pass, whose buffers are gone by then (reallocating them per
    // tile let the allocator's heap grow past the budget; per group, they are few and
    // large enough to be mapped and returned whole).
    let values_per_texel = 3 * n_dirs * n_dirs;
    for group in tiles.chunks(group_tiles.max(1)) {
        let buckets = match plan.method {
            ReadMethod::Tiles => None,
            ReadMethod::Buckets => Some(distribute(
                &Distribution {
                    manifest,
                    rig: &rig,
                    refs: &refs,
                    runs: &runs,
                    tiles: group,
                    surfaces_of: &surfaces_of,
                    relief: relief.is_some(),
                    half_texel,
                    skip_missing: opts.skip_missing,
                    skipped: &skipped,
                    images_read: &images_read,
                    on_image,
                },
                &plan
                    .scratch
                    .as_ref()
                    .expect("a buckets plan has scratch")
                    .dir,
                out,
                &mut totals.coverage,
            )?),
        };
        let mut samples = vec![[f32::NAN; 3]; refs.len() * tile_texels];
        let mut values = vec![0.0f32; values_per_texel * tile_texels];
        for (k, tile) in group.iter().enumerate() {
            let tile_len = tile.len();
            let surfaces = surfaces_of(tile.clone());
            let samples = &mut samples[..refs.len() * tile_len];
            match &buckets {
                Some(b) => b.read(k, samples)?,
                None => {
                    samples.fill([f32::NAN; 3]);
                    let points = SamplePoints::of(&surfaces, half_texel);
                    let reads = TileReads {
                        manifest,
                        rig: &rig,
                        refs: &refs,
                        runs: &runs,
                        skip_missing: opts.skip_missing,
                        skipped: &skipped,
                        images_read: &images_read,
                        on_image,
                    };
                    let counts = reads.read(&points, samples, tile_len)?;
                    counts.iter().flatten().for_each(|c| totals.coverage.add(c));
                }
            }

            let values = &mut values[..values_per_texel * tile_len];
            let texels = TileTexels {
                manifest,
                rig: &rig,
                surfaces: &surfaces,
                grid_dirs: &grid_dirs,
                interpolation: opts.interpolation,
                samples,
                on_texel,
            };
            let outputs = texels.interpolate(values)?;
            writer.write_texels(values)?;
            outputs.iter().for_each(|o| totals.add(o, with_table));
        }
    }
    let prior_rings = (opts.interpolation.selection == Selection::ViewRings)
        .then(|| totals.ring_shares(ring_thetas));
    let header = writer.finish_with_table(totals.coverage, &totals.per_texel_cov, &totals.table)?;
    let mut skipped = skipped.into_inner().unwrap();
    skipped.sort();
    skipped.dedup();
    Ok(Report {
        header,
        plan,
        images_read: images_read.into_inner(),
        skipped,
        choices: (opts.interpolation.selection == Selection::HeldOut).then_some(totals.choices),
        prior_rings,
        reciprocity: opts
            .interpolation
            .reciprocity
            .then_some((totals.residual, totals.per_texel_residual)),
    })
}

/// The theta rings of the grid's directions, refused for the view-rings selection beyond
/// what the texel table records.
fn view_rings_of(opts: &Options, grid_dirs: &[DVec3]) -> Result<Vec<f64>, ResampleError> {
    let (thetas, _) = crate::rings::view_rings(grid_dirs);
    if opts.interpolation.selection == Selection::ViewRings
        && thetas.len() > crate::rings::MAX_RINGS
    {
        return Err(ResampleError::Method(format!(
            "grid '{}': {} theta rings; the view-rings selection records its choice per ring \
             in the texel table and takes at most {} rings",
            opts.grid.name(),
            thetas.len(),
            crate::rings::MAX_RINGS
        )));
    }
    Ok(thetas)
}

/// Whether a run with `method` writes the texel table.
fn writes_table(method: &Interpolation) -> bool {
    method.prior == Prior::Fit || method.selection != Selection::Fixed
}

/// The texel table's columns: the fit's parameters, the held-out choice, then the rings
/// that took the prior.
pub fn table_columns() -> Vec<String> {
    crate::fit::PARAM_NAMES
        .iter()
        .map(|n| format!("fit_{n}"))
        .chain(["choice".to_owned(), "prior_rings".to_owned()])
        .collect()
}

/// A texel's row of the texel table: its fit's parameters (NaN without a fit), its
/// choice's index and its rings with the prior as bits (-1 without either).
fn texel_row(o: &TexelOutput) -> Vec<f32> {
    let fit = o
        .fit
        .map_or([f32::NAN; crate::fit::N_PARAMS], |f| f.to_params());
    let choice = o.choice.map_or(-1.0, f32::from);
    // Exact: at most MAX_RINGS (24) bits.
    let rings = o.prior_rings.map_or(-1.0, |m| m as f32);
    fit.into_iter().chain([choice, rings]).collect()
}

/// The store header of `manifest` resampled with `opts` (coverage and offsets are filled
/// in when the store is finished).
fn store_header(manifest: &Manifest, opts: &Options) -> StoreHeader {
    let mut header = StoreHeader::new(
        &manifest.state,
        &opts.grid,
        manifest.sample.resolution,
        manifest.sample.size_mm,
    );
    header.texel_rows = opts.texel_rows;
    if writes_table(&opts.interpolation) {
        header.texel_table = Some(crate::store::TexelTable {
            offset: 0,
            columns: table_columns(),
        });
    }
    header.provenance = {
        let mut p = manifest.provenance.clone();
        p.insert("interpolation".into(), opts.interpolation.describe());
        p.insert("footprint".into(), opts.footprint.name().into());
        if let Some(s) = &manifest.height_map {
            let what = s.describe();
            p.insert(
                "height_map".into(),
                if opts.ignore_height_map {
                    format!("ignored (--ignore-height-map): {what}")
                } else {
                    format!("projected through {what}")
                },
            );
        }
        p.insert(
            "resampled_from".into(),
            manifest
                .base_dir
                .join("manifest.toml")
                .display()
                .to_string(),
        );
        p
    };
    header
}

/// One tile's texels, read, and what their interpolation needs.
struct TileTexels<'a> {
    manifest: &'a Manifest,
    rig: &'a Rig,
    surfaces: &'a [TexelSurface],
    grid_dirs: &'a [DVec3],
    interpolation: Interpolation,
    /// Image-major: image `r`'s samples of the tile's texels at `r * tile_len..`.
    samples: &'a [[f32; 3]],
    on_texel: &'a (dyn Fn() + Sync),
}

impl TileTexels<'_> {
    /// Interpolates every texel of the tile into `values` (one texel's values after
    /// another). Texels are independent; each worker interpolates one texel at a time.
    fn interpolate(&self, values: &mut [f32]) -> Result<Vec<TexelOutput>, ResampleError> {
        let tile_len = self.surfaces.len();
        let values_per_texel = values.len() / tile_len;
        values
            .par_chunks_mut(values_per_texel)
            .enumerate()
            .map_init(TexelScratch::default, |scratch, (t, out)| {
                let texel = TexelSamples {
                    samples: self.samples,
                    tile_len,
                    t,
                };
                let result = resample_texel(
                    self.manifest,
                    self.rig,
                    &self.surfaces[t],
                    self.grid_dirs,
                    self.interpolation,
                    &texel,
                    scratch,
                    out,
                );
                (self.on_texel)();
                result
            })
            .collect()
    }
}

/// What reading every image for one tile needs (the tiles method).
struct TileReads<'a> {
    manifest: &'a Manifest,
    rig: &'a Rig,
    refs: &'a [btf_capture::ImageRef],
    /// The images in runs of one view ([`view_runs`]).
    runs: &'a [Range<usize>],
    skip_missing: bool,
    skipped: &'a Mutex<Vec<PathBuf>>,
    images_read: &'a AtomicU64,
    on_image: &'a (dyn Fn() + Sync),
}

impl TileReads<'_> {
    /// Reads every image's samples of `points` into `samples` (image-major, `tile_len` an
    /// image), a run of one view's images per worker job; returns the masking counts.
    fn read(
        &self,
        points: &SamplePoints,
        samples: &mut [[f32; 3]],
        tile_len: usize,
    ) -> Result<Vec<Vec<Coverage>>, ResampleError> {
        // Each run of images of one view in its slice of the buffer.
        let mut rest = samples;
        let mut slices = Vec::with_capacity(self.runs.len());
        for run in self.runs {
            let (slice, tail) = rest.split_at_mut(run.len() * tile_len);
            slices.push(slice);
            rest = tail;
        }
        self.runs
            .par_iter()
            .zip(slices)
            .map(|(run, slice)| {
                let first = &self.refs[run.start];
                let footprints = ViewFootprints::new(
                    self.manifest,
                    self.rig,
                    first.rotation,
                    first.camera,
                    points,
                );
                self.refs[run.clone()]
                    .iter()
                    .zip(slice.chunks_mut(tile_len))
                    .map(|(r, chunk)| {
                        let c = sample_or_skip(
                            self.manifest,
                            r,
                            points,
                            &footprints,
                            chunk,
                            self.skip_missing,
                            self.skipped,
                        );
                        self.images_read.fetch_add(1, Ordering::Relaxed);
                        (self.on_image)();
                        c
                    })
                    .collect()
            })
            .collect()
    }
}

/// What the distribution pass of one group of tiles reads and reports to.
struct Distribution<'a> {
    manifest: &'a Manifest,
    rig: &'a Rig,
    refs: &'a [btf_capture::ImageRef],
    /// The images in runs of one view ([`view_runs`]).
    runs: &'a [Range<usize>],
    /// The group's tiles (consecutive).
    tiles: &'a [Range<usize>],
    surfaces_of: &'a (dyn Fn(Range<usize>) -> Vec<TexelSurface> + Sync),
    /// Projected through a height map (visibility bits needed).
    relief: bool,
    /// Half a texel in mm, with area footprints.
    half_texel: Option<[f64; 2]>,
    skip_missing: bool,
    skipped: &'a Mutex<Vec<PathBuf>>,
    images_read: &'a AtomicU64,
    on_image: &'a (dyn Fn() + Sync),
}

/// Reads every image once and writes its samples of the group's texels into the tiles'
/// regions of a new bucket file in `dir`; adds the masking counts to `coverage`.
fn distribute(
    d: &Distribution,
    dir: &Path,
    out: &Path,
    coverage: &mut Coverage,
) -> Result<Buckets, ResampleError> {
    let texels = d.tiles[0].start..d.tiles[d.tiles.len() - 1].end;
    let lens: Vec<usize> = d.tiles.iter().map(Range::len).collect();
    let buckets = Buckets::create(dir, out, &lens, d.refs.len())?;
    let n_views = n_views_of(d.manifest);
    let n_lights = d.manifest.n_rotations() * d.manifest.device.leds.len();
    let mut points = SamplePoints::new(n_views, n_lights, texels.len(), d.relief, d.half_texel);
    for start in texels.clone().step_by(SURFACE_CHUNK) {
        let chunk = (d.surfaces_of)(start..(start + SURFACE_CHUNK).min(texels.end));
        chunk.iter().for_each(|s| points.push(s));
    }
    let counts: Vec<Vec<Coverage>> = d
        .runs
        .par_iter()
        .map_init(
            || vec![[f32::NAN; 3]; points.len()],
            |column, run| {
                let first = &d.refs[run.start];
                let footprints =
                    ViewFootprints::new(d.manifest, d.rig, first.rotation, first.camera, &points);
                run.clone()
                    .map(|i| {
                        column.fill([f32::NAN; 3]);
                        let c = sample_or_skip(
                            d.manifest,
                            &d.refs[i],
                            &points,
                            &footprints,
                            column,
                            d.skip_missing,
                            d.skipped,
                        )?;
                        for (k, tile) in d.tiles.iter().enumerate() {
                            let local = tile.start - texels.start..tile.end - texels.start;
                            buckets.write(k, i, &column[local])?;
                        }
                        d.images_read.fetch_add(1, Ordering::Relaxed);
                        (d.on_image)();
                        Ok(c)
                    })
                    .collect::<Result<_, ResampleError>>()
            },
        )
        .collect::<Result<_, ResampleError>>()?;
    counts.iter().flatten().for_each(|c| coverage.add(c));
    Ok(buckets)
}

/// Measured views (rotations x cameras).
fn n_views_of(m: &Manifest) -> usize {
    m.n_rotations() * m.device.cameras.len()
}

/// The samples of one texel: column `t` of an image-major tile buffer.
struct TexelSamples<'a> {
    samples: &'a [[f32; 3]],
    tile_len: usize,
    t: usize,
}

impl TexelSamples<'_> {
    fn get(&self, image_idx: usize) -> Option<[f32; 3]> {
        let v = self.samples[image_idx * self.tile_len + self.t];
        v[0].is_finite().then_some(v)
    }
}

/// Interpolates one texel onto the grid; returns its values (model 11, store layout),
/// its coverage fractions and counts, and its reciprocity residual.
fn resample_texel(
    m: &Manifest,
    rig: &Rig,
    surface: &TexelSurface,
    grid_dirs: &[DVec3],
    method: Interpolation,
    texel: &TexelSamples,
    scratch: &mut TexelScratch,
    values: &mut [f32],
) -> Result<TexelOutput, ResampleError> {
    let n_dirs = grid_dirs.len();
    let n_led = m.device.leds.len();
    let p_s = surface.point;
    let g = rig.geometry(surface);
    // The texel's column of the image-major tile gathered once: the interpolation reads
    // each sample several times, and the column is a cache line an image apart.
    let TexelScratch { rgb, samples } = scratch;
    samples.clear();
    samples.extend((0..texel.samples.len() / texel.tile_len).map(|i| texel.get(i)));
    let sample = |view: usize, k: usize| {
        let led = g.light_leds[g.light_set_of_view[view]][k];
        samples[view * n_led + led].map(|v| v.map(f64::from))
    };
    let capture = TexelCapture {
        views: &g.views,
        light_set_of_view: &g.light_set_of_view,
        light_sets: &g.light_sets,
        sample: &sample,
    };
    let n_angles = n_dirs * n_dirs;
    rgb.clear();
    rgb.resize(n_angles, [0.0; 3]);
    let result = interpolate_texel(&capture, grid_dirs, method, rgb)
        .map_err(|e| ResampleError::Grid(format!("texel at {p_s}: {e}")))?;
    assert_eq!(values.len(), 3 * n_angles, "one texel's output");
    for (angle, v) in rgb.iter().enumerate() {
        let enc = encode_model11(*v);
        for c in 0..3 {
            values[c * n_angles + angle] = enc[c] as f32;
        }
    }
    let k = result.counts;
    let cov = Coverage {
        targets: n_angles as u64,
        measured: k.measured,
        partial: k.partial,
        filled_nearest: k.filled_nearest,
        empty: k.empty,
        ..Default::default()
    };
    let n = n_angles as f32;
    let fractions = [
        k.measured as f32 / n,
        k.partial as f32 / n,
        k.filled_nearest as f32 / n,
        k.empty as f32 / n,
    ];
    Ok(TexelOutput {
        fractions,
        coverage: cov,
        residual: result.residual,
        fit: result.fit,
        choice: result.choice,
        prior_rings: result.prior_rings,
    })
}

/// One texel's coverage fractions, counts and reciprocity residual.
struct TexelOutput {
    fractions: [f32; 4],
    coverage: Coverage,
    residual: Residual,
    fit: Option<crate::fit::Fit>,
    choice: Option<u8>,
    prior_rings: Option<u64>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use btf_core::grid::AngularGrid;
    use glam::DVec2;
    use std::path::Path;

    fn manifest(resolution: u32, angles: &str) -> Manifest {
        let text = format!(
            "format_version = 1\nstate = \"t\"\ndevice = \"dome2\"\n[turntable]\nangles_deg = {angles}\n\
             [sample]\nsize_mm = [30.0, 30.0]\nresolution = [{resolution}, {resolution}]\n\
             [images]\npattern = \"r{{rotation}}c{{camera}}l{{led}}.exr\"\n"
        );
        Manifest::parse(&text, Path::new("m.toml"), Path::new(".")).unwrap()
    }

    /// The mean of `image` over the taps `footprint` finds in it (the whole image on the
    /// sample, nothing saturated).
    fn footprint_mean(
        image: &btf_capture::RgbImage,
        footprint: impl Fn(&Geometry, &mut Vec<Tap>) -> Result<bool, Masked>,
    ) -> [f64; 3] {
        let on_sample = |_: DVec2, _: f64| true;
        let geometry = Geometry {
            width: image.width as f64,
            height: image.height as f64,
            on_sample: &on_sample,
            z: 0.0,
        };
        let mut taps = Vec::new();
        assert!(footprint(&geometry, &mut taps).unwrap(), "on the sample");
        let pixels = Pixels {
            image,
            saturation: f32::INFINITY,
        };
        let index: Vec<usize> = taps.iter().map(|t| t.1 * image.width + t.0).collect();
        let weights: Vec<f64> = taps.iter().map(|t| t.2).collect();
        pixels.mean(&index, &weights).unwrap()
    }

    /// A checkerboard four checks to a texel, seen by the zenith camera: the area footprint
    /// reads every texel as its area average (half and half), where the point footprint
    /// reads whichever check the centre falls on.
    #[test]
    fn a_checkerboard_finer_than_the_texels_resamples_to_its_area_average() {
        let m = manifest(15, "[0.0]");
        let cam = &m.device.cameras[0];
        let rot = m.device.turntable.sample_to_world(0.0);
        let [w, h] = cam.image_size.map(|v| v as usize);
        let texel_mm = 30.0 / 15.0;
        // Checks of a quarter texel, shifted by an eighth so that texel centres fall inside a
        // check (never on a corner between four).
        let check = texel_mm / 4.0;
        let value = |x: f64, y: f64| {
            let (i, j) = (
                ((x + check / 2.0) / check).floor(),
                ((y + check / 2.0) / check).floor(),
            );
            if (i + j).rem_euclid(2.0) == 0.0 {
                1.0f32
            } else {
                0.0
            }
        };
        let mut image = btf_capture::RgbImage::new(w, h);
        let normal = rot * DVec3::Z;
        for j in 0..h {
            for i in 0..w {
                let d = cam.pixel_ray(DVec2::new(i as f64 + 0.5, j as f64 + 0.5));
                let hit = cam.centre() + d * (-cam.centre().dot(normal) / d.dot(normal));
                let q = rot.transpose() * hit;
                image.pixels[j * w + i] = [value(q.x, q.y); 3];
            }
        }
        let half = 0.5 * texel_mm;
        let (mut worst_area, mut worst_point) = (0.0f64, 0.0f64);
        for t in (7 * 15 + 3)..(7 * 15 + 12) {
            let p = texel_centre(&m, t);
            let px = project_sample_point(&m, 0, 0, p).unwrap();
            let quad = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)].map(|(a, b)| {
                project_sample_point(&m, 0, 0, p + DVec3::new(a * half, b * half, 0.0)).unwrap()
            });
            let area = footprint_mean(&image, |g, taps| g.area(quad, px, taps))[0];
            let point = footprint_mean(&image, |g, taps| g.bilinear(px, taps))[0];
            worst_area = worst_area.max((area - 0.5).abs());
            worst_point = worst_point.max((point - 0.5).abs());
        }
        println!(
            "checkerboard: area footprint within {worst_area:.4} of 0.5, point {worst_point:.4}"
        );
        assert!(worst_area < 0.02, "area footprint: {worst_area}");
        assert!(worst_point > 0.45, "point footprint: {worst_point}");
    }

    #[test]
    fn a_small_footprint_is_the_bilinear_image_integrated_over_it_and_moves_smoothly() {
        // A linear ramp: its bilinear reconstruction is exact, so the supersampled mean over a
        // parallelogram is the ramp at its centre, wherever the footprint lies; the mean of the
        // few pixels whose centres it covers jumps as it moves.
        let (w, h) = (16, 16);
        let mut image = btf_capture::RgbImage::new(w, h);
        let ramp = |x: f64, y: f64| 1.0 + 0.25 * x + 0.125 * y;
        for j in 0..h {
            for i in 0..w {
                image.pixels[j * w + i] = [ramp(i as f64 + 0.5, j as f64 + 0.5) as f32; 3];
            }
        }
        let mut covered_jump = 0.0f64;
        for k in 0..20 {
            let c = DVec2::new(6.0 + 0.05 * k as f64, 7.3);
            // A thin footprint, 3 x 0.8 pixels, as a grazing view sees a texel.
            let quad = [(-1.5, -0.4), (1.5, -0.4), (1.5, 0.4), (-1.5, 0.4)]
                .map(|(a, b)| c + DVec2::new(a, b));
            let got = footprint_mean(&image, |g, taps| g.area(quad, c, taps))[0];
            assert!((got - ramp(c.x, c.y)).abs() < 1e-5, "{got} at {c}");
            // The old rule: the mean of the covered pixel centres.
            let covered: Vec<f64> = (0..w)
                .map(|i| i as f64 + 0.5)
                .filter(|x| (x - c.x).abs() <= 1.5)
                .map(|x| ramp(x, 7.5))
                .collect();
            let old = covered.iter().sum::<f64>() / covered.len() as f64;
            covered_jump = covered_jump.max((old - ramp(c.x, c.y)).abs());
        }
        println!("covered-centre mean off by up to {covered_jump:.4}");
        assert!(covered_jump > 0.01);
    }

    #[test]
    fn centre_texel_lands_on_the_principal_point_of_the_zenith_camera() {
        let m = manifest(15, "[0.0, 90.0]");
        let centre = texel_centre(&m, 7 * 15 + 7);
        assert_eq!(centre, DVec3::ZERO);
        for rotation in 0..2 {
            let px = project_sample_point(&m, rotation, 0, centre).unwrap();
            // The nominal images are 2048 wide: the centre is the corner between pixels 1023 and 1024.
            assert!((px - DVec2::new(1024.0, 1024.0)).length() < 1e-9, "{px}");
        }
        // Texel x grows along +x of the sample: in the zenith camera image right is world +y
        // and image down is world +x, so at rotation 0 a texel at +x lies lower in the image,
        // and after a quarter turn counter-clockwise it lies to the right.
        let plus_x = texel_centre(&m, 7 * 15 + 14);
        assert!(plus_x.x > 0.0 && plus_x.y == 0.0);
        let at0 = project_sample_point(&m, 0, 0, plus_x).unwrap();
        assert!(
            at0.y > 1024.0 + 100.0 && (at0.x - 1024.0).abs() < 1e-6,
            "{at0}"
        );
        let at90 = project_sample_point(&m, 1, 0, plus_x).unwrap();
        assert!(
            at90.x > 1024.0 + 100.0 && (at90.y - 1024.0).abs() < 1e-6,
            "{at90}"
        );
        // Texel y grows along +y: the first row is at -y.
        assert!(texel_centre(&m, 0).y < 0.0 && texel_centre(&m, 0).x < 0.0);
    }

    /// The cost model's size functions hold the values a run really builds: a texel's
    /// surface (measured by its own vectors' capacities) and the footprints of every texel
    /// in one view's images, on a test capture with area footprints.
    #[test]
    fn the_cost_model_holds_the_surfaces_and_footprints_a_run_builds() {
        use std::mem::size_of;
        let m = manifest(8, "[0.0, 90.0, 180.0]");
        let rig = Rig::new(&m);
        let surfaces: Vec<TexelSurface> = (0..64)
            .map(|t| rig.surface(texel_centre(&m, t), None))
            .collect();
        let flags = (m.n_rotations() * (m.device.cameras.len() + m.device.leds.len())) as u64;
        for s in &surfaces {
            let held =
                size_of::<TexelSurface>() + s.view_visible.capacity() + s.led_visible.capacity();
            assert!(
                held as u64 <= TexelSurface::bytes(flags),
                "{held} > {}",
                TexelSurface::bytes(flags)
            );
        }
        let half_texel = Some(m.sample.size_mm.map(|s| s / 16.0));
        let points = SamplePoints::of(&surfaces, half_texel);
        for camera in 0..m.device.cameras.len() as u32 {
            let f = ViewFootprints::new(&m, &rig, 0, camera, &points);
            let held = f.texels.capacity() * size_of::<Result<Footprint, Masked>>()
                + f.pixels.capacity() * size_of::<usize>()
                + f.weights.capacity() * size_of::<f64>();
            // Small footprints take at most TEXEL_BYTES a texel, large ones a tap a pixel.
            let [w, h] = m.device.cameras[camera as usize].image_size.map(u64::from);
            let model = surfaces.len() as u64 * ViewFootprints::TEXEL_BYTES
                + w * h * ViewFootprints::TAP_BYTES;
            assert!(
                held as u64 <= model,
                "camera {camera}: {held} bytes for {} texels, the model {model}",
                surfaces.len()
            );
        }
    }

    #[test]
    fn budget_below_one_texel_is_an_error_that_says_what_is_needed() {
        let m = manifest(4, "[0.0]");
        let dir = tempfile::tempdir().unwrap();
        let opts = Options {
            skip_missing: true,
            ..Options::new(AngularGrid::ubo151(), 1000)
        };
        let err = resample(&m, &dir.path().join("x.resampled"), &opts, &|| {}, &|| {}).unwrap_err();
        assert!(
            matches!(err, ResampleError::Budget { budget: 1000, .. }),
            "{err}"
        );
        assert!(!dir.path().join("x.resampled").exists());
    }
}
