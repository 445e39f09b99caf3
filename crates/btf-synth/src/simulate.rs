//! The capture simulator: renders the analytic material into a capture set exactly as the
//! device sees it, and writes it as EXR images plus a manifest.
//!
//! For every (rotation, camera, LED) image and every pixel, `s x s` stratified rays through
//! the pixel are intersected with the sample plane on the rotated turntable; a ray that
//! hits the sample at `P` sees radiance `rho(P, wi, wo) * I / d^2`, with `wo` towards the
//! camera centre, `wi` towards the LED, `d` the LED distance and `I` its RGB intensity; a
//! ray that misses sees the black background. The pixel is the mean over its rays. Then the
//! sensor is simulated: seeded Gaussian noise, clipping at the saturation level, dead
//! pixels. All randomness is a hash of (seed, state, image, pixel, channel), so a capture is
//! reproducible and images can be rendered in any order on any thread.
//!
//! The geometry is done in the sample's own frame: the turntable rotation is applied to
//! the camera and the LED instead of the sample (the same thing seen from the sample).
//!
//! With `[synthetic.relief]` the sample is a height field instead of a plane ([`crate::relief`]):
//! rays are marched against it, the LED's light is blocked where the field casts a shadow,
//! the material is evaluated in the tilted local frame of the hit point, and each state's
//! folder gets the height map a scan would give (`height.exr`), named in its manifest.

use crate::config::MaterialConfig;
use crate::material::{FibreMaterial, LocalFibre};
use crate::noise;
use crate::relief::Relief;
use btf_capture::manifest::{ImageTable, Manifest, ManifestError, Sensor, resolve_device};
use btf_capture::{
    Device, ExrError, HeightMapFile, RgbImage, SampleSurface, Turntable, write_rgb_as,
};
use btf_core::dir::Frame;
use btf_core::io::Durability;
use glam::{DMat3, DVec2, DVec3};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The config a state was synthesized from, in the state's folder beside its manifest
/// (named by the manifest's `synthetic_config` provenance, which the truth is read from).
pub const CONFIG_COPY: &str = "material.toml";

/// The file-name pattern of synthetic captures, in a state's folder.
pub const IMAGE_PATTERN: &str = "rot{rotation:02}/cam{camera:02}/led{led:03}.exr";

/// Why a synthetic capture could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// The device could not be resolved.
    #[error(transparent)]
    Device(#[from] ManifestError),
    /// An image could not be written.
    #[error(transparent)]
    Exr(#[from] ExrError),
    /// A folder or manifest could not be written.
    #[error("cannot write '{path}': {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A state was asked for that the config does not have.
    #[error("the config has no state '{name}'; it has {available}")]
    UnknownState {
        /// The requested name.
        name: String,
        /// The names it has.
        available: String,
    },
}

/// Everything needed to render a capture: the material, the device as simulated, the
/// turntable angles.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The config it came from.
    pub config: MaterialConfig,
    /// The analytic material.
    pub material: FibreMaterial,
    /// The device with the synthetic camera intrinsics.
    pub device: Device,
    /// Turntable angles in degrees.
    pub angles_deg: Vec<f64>,
    /// The sample's relief, when the config has one.
    pub relief: Option<Relief>,
}

/// The file name of the height map in each state's folder.
pub const HEIGHT_MAP_FILE: &str = "height.exr";

/// What a synthesis run wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct Summary {
    /// The manifest of each synthesized state.
    pub manifests: Vec<PathBuf>,
    /// Images written.
    pub n_images: usize,
    /// Bytes written in images.
    pub image_bytes: u64,
}

/// What one camera sees of the sample at one turntable step ([`Plan::view`]): shared by the
/// images of that view under each LED.
pub struct View {
    size: [usize; 2],
    rays_per_pixel: usize,
    /// Turntable world to sample frame.
    to_sample: DMat3,
    /// The camera's centre in the sample frame.
    centre: DVec3,
    /// Half the physical sample's size (mm).
    half: [f64; 2],
    /// Per pixel, `rays_per_pixel` rays in order; `None` where a ray misses the sample.
    rays: Vec<Option<Hit>>,
}

/// Where a camera ray hits the sample and what the material is there.
struct Hit {
    point: DVec3,
    /// The relief's tilted frame at the point (a flat sample's is the sample frame).
    frame: Option<Frame>,
    fibre: LocalFibre,
}

impl Plan {
    /// The saturation level as the images store it: the configured level rounded to the
    /// pixel type (half or float), so that clipped pixels equal the level the manifest
    /// records and every reader finds them with `value >= saturation`. (Clipping at 0.4 in
    /// half precision would otherwise store 0.39990234, below the recorded 0.4.)
    pub fn stored_saturation(&self) -> Option<f64> {
        let c = &self.config.synthetic.capture;
        c.sensor.saturation.map(|sat| match c.pixel_type {
            btf_capture::PixelType::Half => half::f16::from_f64(sat).to_f64(),
            btf_capture::PixelType::Float => sat as f32 as f64,
        })
    }

    /// Builds the plan; `config_path` locates a device file given by relative path.
    pub fn new(config: &MaterialConfig, config_path: &Path) -> Result<Self, SynthError> {
        let c = &config.synthetic.capture;
        let base_dir = config_path.parent().unwrap_or(Path::new("."));
        let (mut device, _) = resolve_device(&c.device, config_path, base_dir)?;
        for cam in &mut device.cameras {
            let distance = DVec3::from_array(cam.position_mm).length();
            let focal = c.image_size[0] as f64 * distance / c.field_of_view_mm;
            cam.image_size = c.image_size;
            cam.focal_px = [focal, focal];
            cam.principal_px = [c.image_size[0] as f64 / 2.0, c.image_size[1] as f64 / 2.0];
        }
        let steps = c.turntable_steps.unwrap_or(device.turntable.steps).max(1);
        device.turntable.steps = steps;
        device.description = format!(
            "{} Synthetic intrinsics: {}x{} pixels spanning {} mm at the centre.",
            device.description, c.image_size[0], c.image_size[1], c.field_of_view_mm
        );
        Ok(Self {
            config: config.clone(),
            material: config.material(),
            device,
            angles_deg: Turntable::even_angles_deg(steps),
            relief: config
                .synthetic
                .relief
                .as_ref()
                .map(|r| Relief::new(r, config.synthetic.material.seed())),
        })
    }

    /// The height map of the relief as a scan would give it (over the physical sample),
    /// with its manifest entry; `None` for a flat sample.
    pub fn surface(&self) -> Option<SampleSurface> {
        let relief = self.relief.as_ref()?;
        let settings = self.config.synthetic.relief.as_ref()?;
        let half = self.config.synthetic.sample.physical_half_mm();
        let extent_mm = half.map(|h| 2.0 * h);
        Some(SampleSurface {
            file: HeightMapFile {
                path: HEIGHT_MAP_FILE.into(),
                extent_mm,
                resolution: settings.map_resolution,
                png_range_mm: None,
            },
            map: relief.sample_map(extent_mm, settings.map_resolution),
        })
    }

    /// Number of images per state.
    pub fn images_per_state(&self) -> usize {
        self.angles_deg.len() * self.device.cameras.len() * self.device.leds.len()
    }

    /// The manifest of state `state_idx`, for a capture folder `dir`.
    pub fn manifest(&self, state_idx: usize, dir: &Path) -> Manifest {
        let state = &self.material.states[state_idx];
        let mut provenance = BTreeMap::new();
        provenance.insert(
            "generator".into(),
            format!("btf synth {}", env!("CARGO_PKG_VERSION")),
        );
        provenance.insert("synthetic_config".into(), CONFIG_COPY.into());
        provenance.insert("synthetic_state".into(), state.name.clone());
        Manifest {
            base_dir: dir.to_owned(),
            state: state.name.clone(),
            description: format!(
                "Synthetic capture of state '{}' of material '{}' (seed {}).",
                state.name, self.config.name, self.material.params.seed
            ),
            device: self.device.clone(),
            device_source: btf_capture::manifest::DeviceSource::Inline,
            turntable_angles_deg: self.angles_deg.clone(),
            sample: self.config.synthetic.sample.clone(),
            sensor: Sensor {
                saturation: self.stored_saturation(),
            },
            images: ImageTable::Pattern(IMAGE_PATTERN.into()),
            height_map: self.surface(),
            provenance,
        }
    }

    /// The noiseless image of (rotation, camera, LED) in state `state_idx`.
    pub fn render_image(
        &self,
        state_idx: usize,
        rotation: usize,
        camera: usize,
        led: usize,
    ) -> RgbImage {
        self.render_led(&self.view(state_idx, rotation, camera), led)
    }

    /// What camera `camera` sees of the sample at turntable step `rotation` in state
    /// `state_idx`, for [`Self::render_led`]: per ray the point it hits and the material
    /// there. It depends on neither the LED nor its light, and the material's noise fields
    /// (clumps, colour) are most of a ray's cost, so the images of one view share it.
    pub fn view(&self, state_idx: usize, rotation: usize, camera: usize) -> View {
        let cam = &self.device.cameras[camera];
        let to_sample: DMat3 = self
            .device
            .turntable
            .sample_to_world(self.angles_deg[rotation])
            .transpose();
        let centre = to_sample * cam.centre();
        // The physical sample: the material region plus its margin.
        let half = self.config.synthetic.sample.physical_half_mm();
        let ss = self.config.synthetic.capture.supersampling as usize;
        let (w, h) = (cam.image_size[0] as usize, cam.image_size[1] as usize);
        let mut rays = Vec::with_capacity(w * h * ss * ss);
        for pixel_idx in 0..w * h {
            let (px, py) = ((pixel_idx % w) as f64, (pixel_idx / w) as f64);
            for sy in 0..ss {
                for sx in 0..ss {
                    let sub = DVec2::new(
                        px + (sx as f64 + 0.5) / ss as f64,
                        py + (sy as f64 + 0.5) / ss as f64,
                    );
                    let dir = to_sample * cam.pixel_ray(sub);
                    rays.push(self.ray_hit(state_idx, centre, dir, half));
                }
            }
        }
        View {
            size: [w, h],
            rays_per_pixel: ss * ss,
            to_sample,
            centre,
            half,
            rays,
        }
    }

    /// Where one camera ray hits the sample (plane or relief) and the material there.
    fn ray_hit(&self, state_idx: usize, centre: DVec3, dir: DVec3, half: [f64; 2]) -> Option<Hit> {
        let (point, frame) = match &self.relief {
            Some(relief) => {
                let point = relief.intersect(centre, dir, half)?;
                let frame = Frame::from_normal_tangent(relief.normal(point.x, point.y), DVec3::X)
                    .expect("a height field's normal is never along +x");
                (point, Some(frame))
            }
            None => {
                if dir.z >= 0.0 || centre.z <= 0.0 {
                    return None;
                }
                let point = centre + dir * (-centre.z / dir.z);
                if point.x.abs() > half[0] || point.y.abs() > half[1] {
                    return None;
                }
                (point, None)
            }
        };
        Some(Hit {
            point,
            frame,
            fibre: self.material.local(state_idx, [point.x, point.y]),
        })
    }

    /// The noiseless image of `view` lit by LED `led`: a ray that hits the sample at `P`
    /// sees `rho(P, wi, wo) * I / d^2` (zero where the relief shadows the LED), a pixel the
    /// mean over its rays.
    pub fn render_led(&self, view: &View, led: usize) -> RgbImage {
        let led = &self.device.leds[led];
        let light = view.to_sample * led.position();
        let [w, h] = view.size;
        let mut image = RgbImage::new(w, h);
        for (out, rays) in image
            .pixels
            .iter_mut()
            .zip(view.rays.chunks(view.rays_per_pixel))
        {
            let mut sum = [0.0f64; 3];
            for hit in rays.iter().flatten() {
                let to_light = light - hit.point;
                let d2 = to_light.length_squared();
                let (wi, wo) = match (&hit.frame, &self.relief) {
                    (Some(frame), Some(relief)) => {
                        if relief.blocked(hit.point, light, view.half) {
                            continue;
                        }
                        let wo = frame.to_local(view.centre - hit.point);
                        (frame.to_local(to_light), wo)
                    }
                    _ => (to_light, view.centre - hit.point),
                };
                let rho = self.material.rho_local(&hit.fibre, wi, wo);
                for c in 0..3 {
                    sum[c] += rho[c] * led.intensity_rgb[c] / d2;
                }
            }
            let n = view.rays_per_pixel as f64;
            *out = sum.map(|s| (s / n) as f32);
        }
        image
    }

    /// Applies the simulated sensor (noise, clipping, dead pixels) to a rendered image.
    pub fn apply_sensor(&self, image: &mut RgbImage, state_idx: usize, indices: [usize; 3]) {
        let s = &self.config.synthetic.capture.sensor;
        if s.noise_relative == 0.0
            && s.noise_absolute == 0.0
            && s.saturation.is_none()
            && s.dead_pixel_fraction == 0.0
        {
            return;
        }
        // Seeded by the state's name, not its place in the config's list: the noise
        // follows the state, and a build can give the synthesis one state alone.
        let name: Vec<i64> = self.material.states[state_idx]
            .name
            .bytes()
            .map(i64::from)
            .collect();
        let state_key = noise::hash(0, &name) as i64;
        let key = [
            state_key,
            indices[0] as i64,
            indices[1] as i64,
            indices[2] as i64,
        ];
        for (pixel_idx, p) in image.pixels.iter_mut().enumerate() {
            let at = |k: i64| {
                noise::hash(
                    s.seed,
                    &[key[0], key[1], key[2], key[3], pixel_idx as i64, k],
                )
            };
            for (c, v) in p.iter_mut().enumerate() {
                let value = *v as f64;
                let sd = ((s.noise_relative * value).powi(2) + s.noise_absolute.powi(2)).sqrt();
                let mut noisy =
                    value + sd * noise::gaussian(at(2 * c as i64), at(2 * c as i64 + 1));
                if let Some(sat) = self.stored_saturation() {
                    noisy = noisy.min(sat);
                }
                *v = noisy as f32;
            }
            let dead = at(100);
            if noise::unit(dead) < s.dead_pixel_fraction {
                let bad = if mix_bit(dead) {
                    f32::NAN
                } else {
                    f32::INFINITY
                };
                *p = [bad; 3];
            }
        }
    }

    /// Writes the capture of the selected states (all when `states` is empty) under
    /// `out_dir/<state>/`, with the config copied to `out_dir/<state>/material.toml`. Each image and
    /// manifest is written atomically; a state's manifest is written last, so a folder
    /// without one is an incomplete capture.
    pub fn synthesize(
        &self,
        out_dir: &Path,
        states: &[String],
        config_text: &str,
        on_image: impl Fn() + Sync,
    ) -> Result<Summary, SynthError> {
        let selected = self.select_states(states)?;
        let io = |path: &Path| {
            let path = path.to_owned();
            move |source| SynthError::Io { path, source }
        };
        std::fs::create_dir_all(out_dir).map_err(io(out_dir))?;
        let mut summary = Summary {
            manifests: Vec::new(),
            n_images: 0,
            image_bytes: 0,
        };
        for state_idx in selected {
            let dir = out_dir.join(&self.material.states[state_idx].name);
            let manifest = self.manifest(state_idx, &dir);
            std::fs::create_dir_all(&dir).map_err(io(&dir))?;
            // The manifest says the capture is complete: a rewrite takes the old one away
            // first, so that a run stopped half-way leaves no manifest over a mixture of old
            // and new images (it is written again, last, once every image is on disk).
            let manifest_path = dir.join("manifest.toml");
            match std::fs::remove_file(&manifest_path) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                    return Err(io(&manifest_path)(e));
                }
                _ => {}
            }
            if let Some(surface) = &manifest.height_map {
                surface.map.write_exr(&dir.join(&surface.file.path))?;
            }
            // The config the state was synthesized from, beside its manifest (each state's
            // own: jobs synthesizing other states into this folder may be given other
            // parts of the config).
            let config_copy = dir.join(CONFIG_COPY);
            btf_core::io::write_bytes_atomically(&config_copy, config_text.as_bytes())
                .map_err(io(&config_copy))?;
            let refs = manifest.image_refs();
            for r in &refs {
                let parent = r.path.parent().expect("image paths have a folder");
                std::fs::create_dir_all(parent).map_err(io(parent))?;
            }
            // The images of one view (rotation, camera) share what its rays hit.
            let mut views: BTreeMap<(u32, u32), Vec<_>> = BTreeMap::new();
            for r in &refs {
                views.entry((r.rotation, r.camera)).or_default().push(r);
            }
            let on_image = &on_image;
            let bytes: Result<Vec<u64>, SynthError> = views
                .into_par_iter()
                .flat_map(|((rotation, camera), refs)| {
                    let view = self.view(state_idx, rotation as usize, camera as usize);
                    refs.into_par_iter().map(move |r| {
                        let idx = [r.rotation as usize, r.camera as usize, r.led as usize];
                        let mut image = self.render_led(&view, idx[2]);
                        self.apply_sensor(&mut image, state_idx, idx);
                        let c = &self.config.synthetic.capture;
                        // Synced all at once below, before the manifest.
                        write_rgb_as(
                            &r.path,
                            &image,
                            c.pixel_type,
                            c.compression,
                            Durability::Batched,
                        )?;
                        on_image();
                        Ok(std::fs::metadata(&r.path).map(|m| m.len()).unwrap_or(0))
                    })
                })
                .collect();
            summary.image_bytes += bytes?.iter().sum::<u64>();
            summary.n_images += refs.len();
            btf_core::io::sync_file_system(&dir).map_err(io(&dir))?;
            btf_core::io::write_bytes_atomically(&manifest_path, manifest.to_toml().as_bytes())
                .map_err(io(&manifest_path))?;
            summary.manifests.push(manifest_path);
        }
        Ok(summary)
    }

    /// Indices of the named states, or of all states when `names` is empty.
    pub fn select_states(&self, names: &[String]) -> Result<Vec<usize>, SynthError> {
        if names.is_empty() {
            return Ok((0..self.material.states.len()).collect());
        }
        names
            .iter()
            .map(|name| {
                self.material
                    .states
                    .iter()
                    .position(|s| &s.name == name)
                    .ok_or_else(|| {
                        let names: Vec<&str> = self
                            .material
                            .states
                            .iter()
                            .map(|s| s.name.as_str())
                            .collect();
                        SynthError::UnknownState {
                            name: name.clone(),
                            available: names.join(", "),
                        }
                    })
            })
            .collect()
    }
}

fn mix_bit(h: u64) -> bool {
    noise::mix64(h) & 1 == 1
}
