//! What a texel's sample of an image is: the rig (turntable rotations, cameras and LEDs in
//! the sample frame), a texel's measured directions and surface, its footprint in a view's
//! images (the pixels it averages, area or point, and whether they stay on the physical
//! sample) and the sampling of one image for every texel of a tile. The executor
//! (the `resample` module) decides which texels and images, in which order and memory; this
//! module decides what each sample is.

use crate::options::ResampleError;
use crate::store::Coverage;
use crate::surface::{Relief, TexelSurface, height_map_in_use, texel_surface};
use btf_capture::{Manifest, read_rgb};
use glam::{DMat3, DVec2, DVec3};
use std::mem::size_of;
use std::ops::Range;

/// Per-rotation geometry shared by all texels: rotation matrices, cameras and LEDs in the
/// sample frame.
pub(crate) struct Rig {
    pub(crate) to_world: Vec<DMat3>,
    pub(crate) cam_centres_s: Vec<Vec<DVec3>>,
    pub(crate) led_pos_s: Vec<Vec<DVec3>>,
}

impl Rig {
    pub(crate) fn new(m: &Manifest) -> Self {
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
    pub(crate) fn surface(&self, centre: DVec3, relief: Option<Relief>) -> TexelSurface {
        texel_surface(centre, relief, &self.cam_centres_s, &self.led_pos_s)
    }

    /// The measured directions as the texel with surface `s` sees them, in its frame; LEDs
    /// it does not see are left out of its light sets.
    pub(crate) fn geometry(&self, s: &TexelSurface) -> TexelGeometry {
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

/// The points and visibility bits of a run of texels: all the distribution pass keeps of
/// their surfaces (the full surfaces of a tile are recomputed when it is interpolated). A
/// flat sample sees every camera and LED, so it keeps no bits (`words == 0`): a real
/// state's 5016 flags per texel would be 230 MB at 900 x 400 texels.
pub(crate) struct SamplePoints {
    pub(crate) points: Vec<DVec3>,
    /// With area footprints: per texel, the half edges of its square in its tangent plane
    /// (along the sample's x and y), mm.
    pub(crate) edges: Vec<[DVec3; 2]>,
    /// Half the texel's size in mm, with area footprints.
    pub(crate) half_texel: Option<[f64; 2]>,
    pub(crate) bits: Vec<u64>,
    pub(crate) words: usize,
    pub(crate) n_views: usize,
}

impl SamplePoints {
    /// Bytes one texel takes: its point, its square's half edges with area footprints, and
    /// one bit per visibility flag where the sample hides some (`n_flags`, else 0).
    pub(crate) fn bytes_per_texel(n_flags: u64, area: bool) -> u64 {
        let edges = if area { size_of::<[DVec3; 2]>() } else { 0 };
        (size_of::<DVec3>() + edges) as u64 + n_flags.div_ceil(64) * size_of::<u64>() as u64
    }

    pub(crate) fn new(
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

    pub(crate) fn of(surfaces: &[TexelSurface], half_texel: Option<[f64; 2]>) -> Self {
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

    pub(crate) fn push(&mut self, s: &TexelSurface) {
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

    pub(crate) fn len(&self) -> usize {
        self.points.len()
    }

    pub(crate) fn visible(&self, t: usize, view: usize, light: usize) -> bool {
        if self.words == 0 {
            return true;
        }
        let bit = |i: usize| (self.bits[t * self.words + i / 64] >> (i % 64)) & 1 == 1;
        bit(view) && bit(self.n_views + light)
    }
}

/// At most this many images of one view share the footprints found for them (a run of
/// images is one worker's job: long enough that the footprints cost little, short enough
/// that a capture of few views still spreads over the cores).
pub(crate) const MAX_RUN: usize = 32;

/// The images in runs of at most [`MAX_RUN`], each of one view (rotation and camera): the
/// manifest lists a view's images together.
pub(crate) fn view_runs(refs: &[btf_capture::ImageRef]) -> Vec<Range<usize>> {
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
pub(crate) type Tap = (usize, usize, f64);

/// Where the texels' footprints lie in the images of one view (rotation and camera): the
/// pixels each averages with their weights, and whether the block of pixels they span stays
/// on the physical sample. The same for every LED of the view, so found once for a run of
/// its images rather than once per image (the projections were a tenth of resampling).
pub(crate) struct ViewFootprints {
    /// Per texel: its footprint, or why no image of the view has a sample of it.
    pub(crate) texels: Vec<Result<Footprint, Masked>>,
    /// Every footprint's taps: the pixels (`row * width + column`) and their weights.
    pub(crate) pixels: Vec<usize>,
    pub(crate) weights: Vec<f64>,
}

/// One texel's footprint in a view's images.
pub(crate) struct Footprint {
    /// Its taps in [`ViewFootprints::pixels`] and `weights`.
    pub(crate) taps: Range<usize>,
    /// Whether the pixel block of its taps sees the physical sample (else: masked as edge).
    pub(crate) on_sample: bool,
    /// The texel's surface point in the world.
    pub(crate) p_w: DVec3,
}

impl ViewFootprints {
    /// Bytes of one tap: its pixel and its weight.
    pub(crate) const TAP_BYTES: u64 = (size_of::<usize>() + size_of::<f64>()) as u64;

    /// The most bytes one texel's footprint takes while a run of a view's images is read:
    /// its record and up to `MAX_SUPERSAMPLES` squared bilinear samples of four taps. A
    /// footprint of 16 pixels or more takes a tap per pixel it covers instead: about
    /// [`Self::TAP_BYTES`] a pixel of the image, as the texels' footprints tile the sample.
    pub(crate) const TEXEL_BYTES: u64 = size_of::<Result<Footprint, Masked>>() as u64
        + (MAX_SUPERSAMPLES * MAX_SUPERSAMPLES * 4) as u64 * Self::TAP_BYTES;

    /// The footprints of `points` in the images of `camera` at turntable `rotation`.
    pub(crate) fn new(
        m: &Manifest,
        rig: &Rig,
        rotation: u32,
        camera: u32,
        points: &SamplePoints,
    ) -> Self {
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
pub(crate) fn sample_image(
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
pub(crate) const MIN_COVERED_PIXELS: usize = 16;
/// The most bilinear samples along a side of a footprint that covers few pixel centres.
pub(crate) const MAX_SUPERSAMPLES: usize = 4;

/// Why a sample is masked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Masked {
    Outside,
    NonFinite,
    Saturated,
    Edge,
}

/// One image's pixels as a texel's footprint reads them.
pub(crate) struct Pixels<'a> {
    pub(crate) image: &'a btf_capture::RgbImage,
    pub(crate) saturation: f32,
}

impl Pixels<'_> {
    /// The mean of the pixels `pixels` (`row * width + column`) with weights `weights`,
    /// masked for a non-finite or saturated pixel.
    pub(crate) fn mean(&self, pixels: &[usize], weights: &[f64]) -> Result<[f64; 3], Masked> {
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
pub(crate) struct Geometry<'a> {
    pub(crate) width: f64,
    pub(crate) height: f64,
    /// Whether a point of the image (pixel units) sees the physical sample at height `z`.
    pub(crate) on_sample: &'a dyn Fn(DVec2, f64) -> bool,
    pub(crate) z: f64,
}

impl Geometry<'_> {
    /// Whether the pixel block `[x0, x1] x [y0, y1]` (pixel units) stays on the sample.
    pub(crate) fn block_on_sample(&self, [x0, x1, y0, y1]: [f64; 4]) -> bool {
        let corners = [(x0, y0), (x1, y0), (x0, y1), (x1, y1)];
        corners
            .iter()
            .all(|&(x, y)| (self.on_sample)(DVec2::new(x, y), self.z))
    }

    /// The bilinear sample at `px` (pixel centres at `i + 0.5`): a point footprint.
    pub(crate) fn bilinear(&self, px: DVec2, taps: &mut Vec<Tap>) -> Result<bool, Masked> {
        let (four, [x0, y0]) = self.bilinear_taps(px, 1.0).ok_or(Masked::Outside)?;
        taps.extend(four);
        // The footprint of the four pixels spans [i, i + 2] x [j, j + 2] in pixel units.
        Ok(self.block_on_sample([x0, x0 + 2.0, y0, y0 + 2.0]))
    }

    /// The four pixels (index, weight times `scale`) of the bilinear sample at `px`, and the
    /// first one's corner; `None` where they are not all in the image.
    pub(crate) fn bilinear_taps(&self, px: DVec2, scale: f64) -> Option<([Tap; 4], [f64; 2])> {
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
    pub(crate) fn area(
        &self,
        quad: [DVec2; 4],
        px: DVec2,
        taps: &mut Vec<Tap>,
    ) -> Result<bool, Masked> {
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
        if self.block_on_sample([bi0 as f64, bi1 as f64 + 1.0, bj0 as f64, bj1 as f64 + 1.0]) {
            let w = 1.0 / n as f64;
            taps.extend(covered.map(|(i, j)| (i, j, w)));
            return Ok(true);
        }
        // The block reaches past the sample's edge: a texel at the border of a crop that
        // reaches the sample's edge, whose outer pixels straddle it. Its pixels that see only
        // the sample are its sample (masking the whole texel lost every view of the border
        // texels: 0.74 against 0.15 inside, `docs/resampling.md`); with none, it is masked.
        let pixel_on = |&(i, j): &(usize, usize)| {
            self.block_on_sample([i as f64, i as f64 + 1.0, j as f64, j as f64 + 1.0])
        };
        let kept: Vec<(usize, usize)> = covered.clone().filter(pixel_on).collect();
        if kept.is_empty() {
            let w = 1.0 / n as f64;
            taps.extend(covered.map(|(i, j)| (i, j, w)));
            return Ok(false);
        }
        let w = 1.0 / kept.len() as f64;
        taps.extend(kept.into_iter().map(|(i, j)| (i, j, w)));
        Ok(true)
    }

    /// The mean of bilinear samples on a grid over the projected square `quad`, at most a
    /// pixel apart along each side (the bilinearly reconstructed image integrated over the
    /// texel): for a texel that covers few pixel centres, whose mean would jump from one
    /// pixel to the next as the footprint moves (a grazing view's thin footprint); one
    /// sample at the centre's projection `px` for a texel smaller than a pixel.
    pub(crate) fn supersampled(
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
        // Each bilinear sample with whether its four pixels see only the sample.
        // (On the stack: this runs for every texel of every view.)
        let mut all = [([(0, 0, 0.0); 4], false); MAX_SUPERSAMPLES * MAX_SUPERSAMPLES];
        let samples = &mut all[..ku * kv];
        for (s, sample) in samples.iter_mut().enumerate() {
            let (four, [x0, y0]) = self.bilinear_taps(point(s), 1.0).ok_or(Masked::Outside)?;
            *sample = (four, self.block_on_sample([x0, x0 + 2.0, y0, y0 + 2.0]));
        }
        // As for a larger footprint (`area`): at the sample's edge, the bilinear samples that
        // see only the sample are the texel's sample; with none, it is masked.
        let kept = samples.iter().filter(|(_, on)| *on).count();
        let on_sample = kept > 0;
        let weight = 1.0 / if on_sample { kept } else { samples.len() } as f64;
        for &(four, on) in samples.iter() {
            if on || !on_sample {
                taps.extend(four.map(|(i, j, w)| (i, j, w * weight)));
            }
        }
        Ok(on_sample)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(x0: f64, x1: f64, y0: f64, y1: f64) -> [DVec2; 4] {
        [(x0, y0), (x1, y0), (x1, y1), (x0, y1)].map(|(x, y)| DVec2::new(x, y))
    }

    fn weight_sum(taps: &[Tap]) -> f64 {
        taps.iter().map(|t| t.2).sum()
    }

    #[test]
    fn a_footprint_at_the_samples_edge_keeps_the_pixels_that_see_only_the_sample() {
        // The sample ends at x = 9.7 pixels: pixel 9 ([9, 10]) straddles its edge.
        let on = |p: DVec2, _z: f64| p.x <= 9.7;
        let g = Geometry {
            width: 64.0,
            height: 64.0,
            on_sample: &on,
            z: 0.0,
        };
        // A texel square from 4.2 to 9.7 along x covers the centres of pixels 4 to 9 in six
        // rows: pixel 9's column is left out, the rest is the texel's sample.
        let quad = square(4.2, 9.7, 20.2, 26.2);
        let mut taps = Vec::new();
        assert_eq!(g.area(quad, DVec2::new(7.0, 23.2), &mut taps), Ok(true));
        assert_eq!(taps.len(), 5 * 6);
        assert!(taps.iter().all(|&(i, _, _)| (4..=8).contains(&i)));
        assert!((weight_sum(&taps) - 1.0).abs() < 1e-12);
        // A footprint whose every pixel straddles or leaves the sample is masked.
        let off = |p: DVec2, _z: f64| p.x <= 3.0;
        let g_off = Geometry {
            on_sample: &off,
            ..g
        };
        taps.clear();
        assert_eq!(
            g_off.area(quad, DVec2::new(7.0, 23.2), &mut taps),
            Ok(false)
        );
        // A small footprint (under 16 pixels: bilinear samples over the square) keeps the
        // samples whose four pixels see only the sample.
        let edge6 = |p: DVec2, _z: f64| p.x <= 6.0;
        let g6 = Geometry {
            on_sample: &edge6,
            ..g
        };
        let small = square(4.2, 7.7, 20.2, 22.2);
        taps.clear();
        assert_eq!(g6.area(small, DVec2::new(6.0, 21.2), &mut taps), Ok(true));
        assert!(!taps.is_empty() && taps.iter().all(|&(i, _, _)| i + 1 <= 6));
        assert!((weight_sum(&taps) - 1.0).abs() < 1e-12);
        // Inside the sample, every covered pixel counts, equally.
        let everywhere = |_: DVec2, _z: f64| true;
        let g_in = Geometry {
            on_sample: &everywhere,
            ..g
        };
        taps.clear();
        assert_eq!(g_in.area(quad, DVec2::new(7.0, 23.2), &mut taps), Ok(true));
        assert_eq!(taps.len(), 6 * 6);
    }
}
