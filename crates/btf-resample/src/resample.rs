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
use crate::scratch::Buckets;
use crate::store::{Coverage, StoreHeader, StoreWriter};
use crate::surface::{Relief, TexelSurface, height_map_in_use, texel_surface};
use crate::texel::interpolate_texel;
use btf_capture::{Manifest, read_rgb};
use btf_core::colour::encode_model11;
use glam::{DMat3, DVec2, DVec3};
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

/// Per-rotation geometry shared by all texels: rotation matrices, cameras and LEDs in the
/// sample frame.
struct Rig {
    to_world: Vec<DMat3>,
    cam_centres_s: Vec<Vec<DVec3>>,
    led_pos_s: Vec<Vec<DVec3>>,
}

impl Rig {
    fn new(m: &Manifest) -> Self {
        let to_world: Vec<DMat3> = m
            .turntable_angles_deg
            .iter()
            .map(|&a| m.device.turntable.sample_to_world(a))
            .collect();
        let cam_centres_s = to_world
            .iter()
            .map(|r| {
                m.device
                    .cameras
                    .iter()
                    .map(|c| r.transpose() * c.centre())
                    .collect()
            })
            .collect();
        let led_pos_s = to_world
            .iter()
            .map(|r| {
                m.device
                    .leds
                    .iter()
                    .map(|l| r.transpose() * l.position())
                    .collect()
            })
            .collect();
        Self {
            to_world,
            cam_centres_s,
            led_pos_s,
        }
    }
}

impl Rig {
    /// The surface of the texel centred at `centre`, through `map` when there is one.
    fn surface(&self, centre: DVec3, relief: Option<Relief>) -> TexelSurface {
        texel_surface(centre, relief, &self.cam_centres_s, &self.led_pos_s)
    }

    /// The measured directions as the texel with surface `s` sees them, in its frame; LEDs
    /// it does not see are left out of its light sets.
    fn geometry(&self, s: &TexelSurface) -> TexelGeometry {
        let n_cam = self.cam_centres_s.first().map_or(0, Vec::len);
        let n_led = self.led_pos_s.first().map_or(0, Vec::len);
        let p_s = s.point;
        let light_leds: Vec<Vec<usize>> = (0..self.led_pos_s.len())
            .map(|r| {
                (0..n_led)
                    .filter(|&l| s.led_visible[r * n_led + l])
                    .collect()
            })
            .collect();
        let light_sets = self
            .led_pos_s
            .iter()
            .zip(&light_leds)
            .map(|(leds, kept)| {
                kept.iter()
                    .map(|&l| s.frame.to_local((leds[l] - p_s).normalize()))
                    .collect()
            })
            .collect();
        let views = self
            .cam_centres_s
            .iter()
            .flat_map(|cams| {
                cams.iter()
                    .map(|c| s.frame.to_local((*c - p_s).normalize()))
            })
            .collect();
        let light_set_of_view = (0..self.cam_centres_s.len() * n_cam)
            .map(|v| v / n_cam)
            .collect();
        TexelGeometry {
            views,
            light_set_of_view,
            light_sets,
            light_leds,
        }
    }
}

/// The measured directions of one texel, in the texel frame: measured view `v` is
/// (rotation `v / n_cameras`, camera `v % n_cameras`), and the image of (view, LED) is
/// image index `v * n_leds + led` of the manifest's image table.
#[derive(Clone, Debug)]
pub struct TexelGeometry {
    /// Towards each camera, per (rotation, camera).
    pub views: Vec<DVec3>,
    /// The rotation of each measured view (its light set).
    pub light_set_of_view: Vec<usize>,
    /// Towards each LED the texel sees, per rotation.
    pub light_sets: Vec<Vec<DVec3>>,
    /// The device LED of each light of `light_sets`, per rotation.
    pub light_leds: Vec<Vec<usize>>,
}

/// The measured directions as texel `texel_idx` of the manifest's sample sees them, through
/// its height map when it has one.
pub fn texel_geometry(m: &Manifest, texel_idx: usize) -> TexelGeometry {
    let rig = Rig::new(m);
    rig.geometry(&rig.surface(texel_centre(m, texel_idx), height_map_in_use(m, false)))
}

/// The surface point, frame and visibility of texel `texel_idx`, through the manifest's
/// height map unless `ignore_height_map`.
pub fn texel_surface_of(m: &Manifest, texel_idx: usize, ignore_height_map: bool) -> TexelSurface {
    Rig::new(m).surface(
        texel_centre(m, texel_idx),
        height_map_in_use(m, ignore_height_map),
    )
}

/// The texel centre of texel `texel_idx` on the sample plane z = 0 in the sample frame, mm.
pub fn texel_centre(m: &Manifest, texel_idx: usize) -> DVec3 {
    let [w, h] = m.sample.resolution.map(|r| r as usize);
    let (x, y) = (texel_idx % w, texel_idx / w);
    let u = (x as f64 + 0.5) / w as f64;
    let v = (y as f64 + 0.5) / h as f64;
    DVec3::new(
        (u - 0.5) * m.sample.size_mm[0],
        (v - 0.5) * m.sample.size_mm[1],
        0.0,
    )
}

/// Continuous pixel coordinates (pixel centres at +0.5) of the sample-frame point `p_s` in
/// camera `camera` at rotation `rotation`, or `None` behind the camera.
pub fn project_sample_point(
    m: &Manifest,
    rotation: usize,
    camera: usize,
    p_s: DVec3,
) -> Option<DVec2> {
    let to_world = m
        .device
        .turntable
        .sample_to_world(m.turntable_angles_deg[rotation]);
    m.device.cameras[camera].project(to_world * p_s)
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

/// The points and visibility bits of a run of texels: all the distribution pass keeps of
/// their surfaces (the full surfaces of a tile are recomputed when it is interpolated). A
/// flat sample sees every camera and LED, so it keeps no bits (`words == 0`): a real
/// state's 5016 flags per texel would be 230 MB at 900 x 400 texels.
struct SamplePoints {
    points: Vec<DVec3>,
    /// With area footprints: per texel, the half edges of its square in its tangent plane
    /// (along the sample's x and y), mm.
    edges: Vec<[DVec3; 2]>,
    /// Half the texel's size in mm, with area footprints.
    half_texel: Option<[f64; 2]>,
    bits: Vec<u64>,
    words: usize,
    n_views: usize,
}

impl SamplePoints {
    fn new(
        n_views: usize,
        n_lights: usize,
        capacity: usize,
        with_bits: bool,
        half_texel: Option<[f64; 2]>,
    ) -> Self {
        let words = if with_bits {
            (n_views + n_lights).div_ceil(64)
        } else {
            0
        };
        Self {
            points: Vec::with_capacity(capacity),
            edges: Vec::with_capacity(if half_texel.is_some() { capacity } else { 0 }),
            half_texel,
            bits: Vec::with_capacity(capacity * words),
            words,
            n_views,
        }
    }

    fn of(surfaces: &[TexelSurface], half_texel: Option<[f64; 2]>) -> Self {
        let (n_views, n_lights) = surfaces
            .first()
            .map_or((0, 0), |s| (s.view_visible.len(), s.led_visible.len()));
        let hidden = surfaces
            .iter()
            .any(|s| s.view_visible.iter().chain(&s.led_visible).any(|v| !v));
        let mut p = Self::new(n_views, n_lights, surfaces.len(), hidden, half_texel);
        surfaces.iter().for_each(|s| p.push(s));
        p
    }

    fn push(&mut self, s: &TexelSurface) {
        self.points.push(s.point);
        if let Some([hx, hy]) = self.half_texel {
            // The texel's square lifted onto its tangent plane: offsets along x and y of
            // the sample, with the height change the normal implies.
            let n = s.frame.normal;
            let nz = n.z.max(1e-3);
            self.edges.push([
                DVec3::new(hx, 0.0, -hx * n.x / nz),
                DVec3::new(0.0, hy, -hy * n.y / nz),
            ]);
        }
        if self.words == 0 {
            debug_assert!(s.view_visible.iter().chain(&s.led_visible).all(|v| *v));
            return;
        }
        let start = self.bits.len();
        self.bits.resize(start + self.words, 0);
        let flags = s.view_visible.iter().chain(&s.led_visible);
        for (i, _) in flags.enumerate().filter(|(_, v)| **v) {
            self.bits[start + i / 64] |= 1 << (i % 64);
        }
    }

    fn len(&self) -> usize {
        self.points.len()
    }

    fn visible(&self, t: usize, view: usize, light: usize) -> bool {
        if self.words == 0 {
            return true;
        }
        let bit = |i: usize| (self.bits[t * self.words + i / 64] >> (i % 64)) & 1 == 1;
        bit(view) && bit(self.n_views + light)
    }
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

/// A worker's buffers, reused from one texel to the next (a fresh one per texel was page
/// faults, a tenth of a run's time in the kernel): the texel's samples and its output.
#[derive(Default)]
struct TexelScratch {
    samples: Vec<Option<[f32; 3]>>,
    rgb: Vec<[f64; 3]>,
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

/// At most this many images of one view share the footprints found for them (a run of
/// images is one worker's job: long enough that the footprints cost little, short enough
/// that a capture of few views still spreads over the cores).
const MAX_RUN: usize = 32;

/// The images in runs of at most [`MAX_RUN`], each of one view (rotation and camera): the
/// manifest lists a view's images together.
fn view_runs(refs: &[btf_capture::ImageRef]) -> Vec<Range<usize>> {
    let mut runs: Vec<Range<usize>> = Vec::new();
    for (i, r) in refs.iter().enumerate() {
        match runs.last_mut() {
            Some(run)
                if run.len() < MAX_RUN
                    && (refs[run.start].rotation, refs[run.start].camera)
                        == (r.rotation, r.camera) =>
            {
                run.end = i + 1;
            }
            _ => runs.push(i..i + 1),
        }
    }
    runs
}

/// One tap of a footprint: a pixel (column, row) and its weight.
type Tap = (usize, usize, f64);

/// Where the texels' footprints lie in the images of one view (rotation and camera): the
/// pixels each averages with their weights, and whether the block of pixels they span stays
/// on the physical sample. The same for every LED of the view, so found once for a run of
/// its images rather than once per image (the projections were a tenth of resampling).
struct ViewFootprints {
    /// Per texel: its footprint, or why no image of the view has a sample of it.
    texels: Vec<Result<Footprint, Masked>>,
    /// Every footprint's taps: the pixels (`row * width + column`) and their weights.
    pixels: Vec<usize>,
    weights: Vec<f64>,
}

/// One texel's footprint in a view's images.
struct Footprint {
    /// Its taps in [`ViewFootprints::pixels`] and `weights`.
    taps: Range<usize>,
    /// Whether the pixel block of its taps sees the physical sample (else: masked as edge).
    on_sample: bool,
    /// The texel's surface point in the world.
    p_w: DVec3,
}

impl ViewFootprints {
    /// The footprints of `points` in the images of `camera` at turntable `rotation`.
    fn new(m: &Manifest, rig: &Rig, rotation: u32, camera: u32, points: &SamplePoints) -> Self {
        let cam = &m.device.cameras[camera as usize];
        let rot = &rig.to_world[rotation as usize];
        let normal_w = *rot * DVec3::Z;
        // Only footprints that leave the physical sample (material region plus margin) mix
        // in the background.
        let half = m.sample.physical_half_mm();
        // The footprint's rays meet the plane through the texel's surface point parallel to
        // the sample (z = 0 for a flat sample).
        let on_sample = |px: DVec2, z: f64| {
            let d = cam.pixel_ray(px);
            let denom = d.dot(normal_w);
            if denom >= 0.0 {
                return false;
            }
            let hit = cam.centre() + d * ((z - cam.centre().dot(normal_w)) / denom);
            let q = rot.transpose() * hit;
            q.x.abs() <= half[0] && q.y.abs() <= half[1]
        };
        let [width, height] = cam.image_size.map(f64::from);
        let (mut pixels, mut weights) = (Vec::new(), Vec::new());
        let mut taps = Vec::new();
        let texels = points
            .points
            .iter()
            .enumerate()
            .map(|(t, p_s)| {
                let p_w = *rot * *p_s;
                let px = cam.project(p_w).ok_or(Masked::Outside)?;
                let footprint = Geometry {
                    width,
                    height,
                    on_sample: &on_sample,
                    z: p_s.z,
                };
                taps.clear();
                let on_sample = match points.edges.get(t) {
                    Some(edges) => {
                        let corners = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
                            .map(|(a, b)| cam.project(*rot * (*p_s + a * edges[0] + b * edges[1])));
                        match corners {
                            [Some(a), Some(b), Some(c), Some(d)] => {
                                footprint.area([a, b, c, d], px, &mut taps)
                            }
                            _ => Err(Masked::Outside),
                        }
                    }
                    None => footprint.bilinear(px, &mut taps),
                };
                let on_sample = on_sample?;
                let start = pixels.len();
                for &(i, j, w) in &taps {
                    pixels.push(j * cam.image_size[0] as usize + i);
                    weights.push(w);
                }
                Ok(Footprint {
                    taps: start..pixels.len(),
                    on_sample,
                    p_w,
                })
            })
            .collect();
        Self {
            texels,
            pixels,
            weights,
        }
    }
}

/// Reads one image and writes its rho sample for every texel of the tile into `out`, the
/// texels' footprints in its view being `footprints`.
fn sample_image(
    m: &Manifest,
    r: &btf_capture::ImageRef,
    points: &SamplePoints,
    footprints: &ViewFootprints,
    out: &mut [[f32; 3]],
) -> Result<Coverage, ResampleError> {
    let image = read_rgb(&r.path).map_err(ResampleError::Image)?;
    let cam = &m.device.cameras[r.camera as usize];
    if [image.width as u32, image.height as u32] != cam.image_size {
        return Err(ResampleError::WrongSize {
            path: r.path.clone(),
            found_w: image.width,
            found_h: image.height,
            want_w: cam.image_size[0],
            want_h: cam.image_size[1],
        });
    }
    let led = &m.device.leds[r.led as usize];
    let saturation = m
        .sensor
        .saturation
        .map(|s| s as f32)
        .unwrap_or(f32::INFINITY);
    let pixels = Pixels {
        image: &image,
        saturation,
    };
    let mut cov = Coverage {
        samples: points.len() as u64,
        ..Default::default()
    };
    let view = r.rotation as usize * m.device.cameras.len() + r.camera as usize;
    let light = r.rotation as usize * m.device.leds.len() + r.led as usize;
    for (t, (footprint, slot)) in footprints.texels.iter().zip(out.iter_mut()).enumerate() {
        if !points.visible(t, view, light) {
            cov.masked_occluded += 1;
            continue;
        }
        let value = footprint.as_ref().map_err(|why| *why).and_then(|f| {
            let value = pixels.mean(
                &footprints.pixels[f.taps.clone()],
                &footprints.weights[f.taps.clone()],
            )?;
            if f.on_sample {
                Ok((value, f.p_w))
            } else {
                Err(Masked::Edge)
            }
        });
        let (value, p_w) = match value {
            Ok(v) => v,
            Err(why) => {
                match why {
                    Masked::Outside => cov.masked_outside += 1,
                    Masked::NonFinite => cov.masked_non_finite += 1,
                    Masked::Saturated => cov.masked_saturated += 1,
                    Masked::Edge => cov.masked_edge += 1,
                }
                continue;
            }
        };
        let d2 = (led.position() - p_w).length_squared();
        *slot = std::array::from_fn(|c| {
            (value[c] * d2 / led.intensity_rgb[c].max(f64::MIN_POSITIVE)) as f32
        });
    }
    Ok(cov)
}

/// A texel footprint of at least this many pixels' area takes the mean of the pixels whose
/// centres it covers; a smaller one, the supersampled bilinear mean ([`Geometry::supersampled`]).
const MIN_COVERED_PIXELS: usize = 16;
/// The most bilinear samples along a side of a footprint that covers few pixel centres.
const MAX_SUPERSAMPLES: usize = 4;

/// Why a sample is masked.
#[derive(Clone, Copy, Debug)]
enum Masked {
    Outside,
    NonFinite,
    Saturated,
    Edge,
}

/// One image's pixels as a texel's footprint reads them.
struct Pixels<'a> {
    image: &'a btf_capture::RgbImage,
    saturation: f32,
}

impl Pixels<'_> {
    /// The mean of the pixels `pixels` (`row * width + column`) with weights `weights`,
    /// masked for a non-finite or saturated pixel.
    fn mean(&self, pixels: &[usize], weights: &[f64]) -> Result<[f64; 3], Masked> {
        let mut value = [0.0f64; 3];
        let mut w_sum = 0.0;
        let (mut non_finite, mut saturated) = (false, false);
        for (&k, &w) in pixels.iter().zip(weights) {
            let p = self.image.pixels[k];
            non_finite |= p.iter().any(|v| !v.is_finite());
            saturated |= p.iter().any(|&v| v >= self.saturation);
            for c in 0..3 {
                value[c] += w * p[c] as f64;
            }
            w_sum += w;
        }
        if non_finite {
            return Err(Masked::NonFinite);
        }
        if saturated {
            return Err(Masked::Saturated);
        }
        Ok(value.map(|v| v / w_sum.max(f64::MIN_POSITIVE)))
    }
}

/// A footprint's place in the images of one view, as taps: the images' size, and whether a
/// point of them sees the physical sample at height `z`. The `Ok` of each footprint is
/// whether the block of pixels its taps span stays on the sample.
struct Geometry<'a> {
    width: f64,
    height: f64,
    /// Whether a point of the image (pixel units) sees the physical sample at height `z`.
    on_sample: &'a dyn Fn(DVec2, f64) -> bool,
    z: f64,
}

impl Geometry<'_> {
    /// Whether the pixel block `[x0, x1] x [y0, y1]` (pixel units) stays on the sample.
    fn block_on_sample(&self, [x0, x1, y0, y1]: [f64; 4]) -> bool {
        let corners = [(x0, y0), (x1, y0), (x0, y1), (x1, y1)];
        corners
            .iter()
            .all(|&(x, y)| (self.on_sample)(DVec2::new(x, y), self.z))
    }

    /// The bilinear sample at `px` (pixel centres at `i + 0.5`): a point footprint.
    fn bilinear(&self, px: DVec2, taps: &mut Vec<Tap>) -> Result<bool, Masked> {
        let (four, [x0, y0]) = self.bilinear_taps(px, 1.0).ok_or(Masked::Outside)?;
        taps.extend(four);
        // The footprint of the four pixels spans [i, i + 2] x [j, j + 2] in pixel units.
        Ok(self.block_on_sample([x0, x0 + 2.0, y0, y0 + 2.0]))
    }

    /// The four pixels (index, weight times `scale`) of the bilinear sample at `px`, and the
    /// first one's corner; `None` where they are not all in the image.
    fn bilinear_taps(&self, px: DVec2, scale: f64) -> Option<([Tap; 4], [f64; 2])> {
        let (x, y) = (px.x - 0.5, px.y - 0.5);
        let (x0, y0) = (x.floor(), y.floor());
        let (w, h) = (self.width, self.height);
        if !(x0 >= 0.0 && y0 >= 0.0 && x0 + 1.0 < w && y0 + 1.0 < h) {
            return None;
        }
        let (fx, fy) = (x - x0, y - y0);
        let (i, j) = (x0 as usize, y0 as usize);
        let taps = [
            (i, j, (1.0 - fx) * (1.0 - fy) * scale),
            (i + 1, j, fx * (1.0 - fy) * scale),
            (i, j + 1, (1.0 - fx) * fy * scale),
            (i + 1, j + 1, fx * fy * scale),
        ];
        Some((taps, [x0, y0]))
    }

    /// The texel's area average of what the camera saw over its projected square `quad`
    /// (corners in order, pixel units): the mean of every pixel whose centre lies in it where
    /// it is [`MIN_COVERED_PIXELS`] pixels or larger, else the supersampled bilinear mean
    /// ([`Self::supersampled`]; one bilinear sample at the centre's projection `px` for a
    /// texel smaller than a pixel). (The mean of the few covered pixels alone jumped from one
    /// pixel to the next as a grazing view's thin footprint moved: felt-mat at 24 steps
    /// measured 0.0540 with it and 0.0521 with the supersampled mean, the default material
    /// 0.0448 and 0.0430.)
    fn area(&self, quad: [DVec2; 4], px: DVec2, taps: &mut Vec<Tap>) -> Result<bool, Masked> {
        let (w, h) = (self.width, self.height);
        let lo = quad
            .iter()
            .fold(DVec2::splat(f64::INFINITY), |a, q| a.min(*q));
        let hi = quad
            .iter()
            .fold(DVec2::splat(f64::NEG_INFINITY), |a, q| a.max(*q));
        if !(lo.x >= 0.0 && lo.y >= 0.0 && hi.x <= w && hi.y <= h) {
            return Err(Masked::Outside);
        }
        // The quadrilateral's area in pixels (the shoelace formula), about the number of
        // pixel centres it covers.
        let area = 0.5
            * (0..4)
                .map(|k| quad[k].perp_dot(quad[(k + 1) % 4]))
                .sum::<f64>()
                .abs();
        if area < MIN_COVERED_PIXELS as f64 {
            return self.supersampled(quad, px, taps);
        }
        // A convex quadrilateral: a point is inside when it is on the same side of every
        // edge (either orientation, as the projection may mirror it).
        let inside = |p: DVec2| {
            let sides = (0..4).map(|k| (quad[(k + 1) % 4] - quad[k]).perp_dot(p - quad[k]));
            let (mut pos, mut neg) = (false, false);
            sides.for_each(|s| {
                pos |= s > 0.0;
                neg |= s < 0.0;
            });
            !(pos && neg)
        };
        let (i0, i1) = ((lo.x - 0.5).ceil() as usize, (hi.x - 0.5).floor() as isize);
        let (j0, j1) = ((lo.y - 0.5).ceil() as usize, (hi.y - 0.5).floor() as isize);
        // The covered pixels and the block they span.
        let mut block: Option<[usize; 4]> = None;
        let mut n = 0usize;
        let covered = (j0 as isize..=j1)
            .flat_map(|j| (i0 as isize..=i1).map(move |i| (i as usize, j as usize)))
            .filter(|&(i, j)| inside(DVec2::new(i as f64 + 0.5, j as f64 + 0.5)));
        for (i, j) in covered.clone() {
            n += 1;
            block = Some(block.map_or([i, i, j, j], |b| {
                [b[0].min(i), b[1].max(i), b[2].min(j), b[3].max(j)]
            }));
        }
        let Some([bi0, bi1, bj0, bj1]) = block else {
            return self.supersampled(quad, px, taps);
        };
        let w = 1.0 / n as f64;
        taps.extend(covered.map(|(i, j)| (i, j, w)));
        Ok(self.block_on_sample([bi0 as f64, bi1 as f64 + 1.0, bj0 as f64, bj1 as f64 + 1.0]))
    }

    /// The mean of bilinear samples on a grid over the projected square `quad`, at most a
    /// pixel apart along each side (the bilinearly reconstructed image integrated over the
    /// texel): for a texel that covers few pixel centres, whose mean would jump from one
    /// pixel to the next as the footprint moves (a grazing view's thin footprint); one
    /// sample at the centre's projection `px` for a texel smaller than a pixel.
    fn supersampled(
        &self,
        quad: [DVec2; 4],
        px: DVec2,
        taps: &mut Vec<Tap>,
    ) -> Result<bool, Masked> {
        let side = |a: usize, b: usize, c: usize, d: usize| {
            let l = quad[a].distance(quad[b]).max(quad[c].distance(quad[d]));
            (l.ceil() as usize).clamp(1, MAX_SUPERSAMPLES)
        };
        let (ku, kv) = (side(0, 1, 3, 2), side(0, 3, 1, 2));
        if ku == 1 && kv == 1 {
            return self.bilinear(px, taps);
        }
        let point = |s: usize| {
            let (u, v) = (
                ((s % ku) as f64 + 0.5) / ku as f64,
                ((s / ku) as f64 + 0.5) / kv as f64,
            );
            (1.0 - u) * (1.0 - v) * quad[0]
                + u * (1.0 - v) * quad[1]
                + u * v * quad[2]
                + (1.0 - u) * v * quad[3]
        };
        let weight = 1.0 / (ku * kv) as f64;
        let mut block = [
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        let start = taps.len();
        for s in 0..ku * kv {
            let Some((four, [x0, y0])) = self.bilinear_taps(point(s), weight) else {
                taps.truncate(start);
                return Err(Masked::Outside);
            };
            taps.extend(four);
            block = [
                block[0].min(x0),
                block[1].max(x0 + 2.0),
                block[2].min(y0),
                block[3].max(y0 + 2.0),
            ];
        }
        Ok(self.block_on_sample(block))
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
    fn the_budget_plans_for_the_largest_small_footprint() {
        let largest = std::mem::size_of::<Result<Footprint, Masked>>()
            + MAX_SUPERSAMPLES * MAX_SUPERSAMPLES * 4 * std::mem::size_of::<(usize, f64)>();
        assert!(largest as u64 <= crate::plan::FOOTPRINT_BYTES, "{largest}");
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

    /// The cost model (`plan::budget_phases`) counts, per texel of a tile, what the run
    /// allocates for it: its samples (one RGB f32 per image, `resample_planned`'s `samples`),
    /// its values (`values`), its coverage fractions (`TexelOutput::fractions`, kept for the
    /// whole run) and its surface (`TexelSurface` with one visibility flag per (rotation,
    /// camera) and per (rotation, LED)), with at most 16 bytes of slack for the surface.
    #[test]
    fn the_cost_model_counts_what_a_tile_allocates_per_texel() {
        use std::mem::size_of;
        let m = manifest(8, "[0.0, 90.0, 180.0]");
        let opts = Options::new(AngularGrid::ubo151(), 1 << 30);
        let model = crate::plan::budget_phases(&m, &opts, 64).per_texel;
        let n_dirs = opts.grid.len();
        let n_rot = m.n_rotations();
        let flags = n_rot * (m.device.cameras.len() + m.device.leds.len());
        let allocated = m.n_images() * size_of::<[f32; 3]>()
            + 3 * n_dirs * n_dirs * size_of::<f32>()
            + size_of::<[f32; 4]>()
            + size_of::<TexelSurface>()
            + flags * size_of::<bool>()
            + rayon::current_num_threads() * crate::plan::FOOTPRINT_BYTES as usize;
        assert!(
            model as usize >= allocated && model as usize <= allocated + 16,
            "model {model} bytes per texel, allocated {allocated}"
        );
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
