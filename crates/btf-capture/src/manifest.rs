//! The capture manifest: one TOML file per fibre state that says what was measured and
//! which image file holds which (rotation, camera, LED). docs/capture-manifest.md documents it field by
//! field so that a lab's own capture software can write one.
//!
//! Parsing is strict: unknown fields are errors, and every semantic check names the field
//! it rejects (`images.files[12].led`), so a lab sees at once what to fix.

use crate::device::Device;
use crate::height::{HeightMap, HeightMapFile, SampleSurface};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

/// The manifest format version this crate reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// Devices built into the binary, by name: (name, TOML text).
pub const BUILTIN_DEVICES: [(&str, &str); 1] =
    [("dome2", include_str!("../../../configs/devices/dome2.toml"))];

/// The flat sample on the turntable.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SamplePlane {
    /// Width (along +x, the texture u axis) and height (along +y) in mm, centred on the
    /// turntable axis.
    pub size_mm: [f64; 2],
    /// Texel resolution (W, H) of the material to build from the capture.
    pub resolution: [u32; 2],
    /// How far the physical sample extends beyond the material region on every side, mm
    /// (0 when absent: the material is the whole sample). Only pixel footprints that leave
    /// the physical sample are masked, so the material's edge texels keep their grazing
    /// views.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub margin_mm: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl SamplePlane {
    /// Half the physical sample's size along x and y, mm: the material region plus margin.
    pub fn physical_half_mm(&self) -> [f64; 2] {
        self.size_mm.map(|s| s / 2.0 + self.margin_mm)
    }

    /// Checks `margin_mm` (named `field`): finite, not negative, and at most
    /// `image_span_mm`, the width the widest image spans on the sample. A larger margin is
    /// a unit mistake, since a sample that reaches past every image is already described by
    /// that margin.
    pub fn check_margin(&self, field: &str, image_span_mm: f64) -> Result<(), (String, String)> {
        let m = self.margin_mm;
        if !(m.is_finite() && m >= 0.0) {
            return Err((
                field.into(),
                format!("{m} must be a distance in mm, 0 or more"),
            ));
        }
        if m > image_span_mm {
            return Err((
                field.into(),
                format!(
                    "{m} mm is larger than the {image_span_mm:.1} mm the widest image spans on the \
                     sample; give the margin in mm (any value up to {image_span_mm:.1} describes a \
                     sample that reaches past every image)"
                ),
            ));
        }
        Ok(())
    }
}

/// Sensor properties that the resampler needs to mask bad pixels.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sensor {
    /// Pixels at or above this value in any channel are saturated (clipped) and masked.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saturation: Option<f64>,
}

/// One explicitly listed image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImageFile {
    /// Index into `turntable.angles_deg`.
    pub rotation: u32,
    /// Index into `device.cameras`.
    pub camera: u32,
    /// Index into `device.leds`.
    pub led: u32,
    /// Path of the EXR file, relative to the manifest's folder.
    pub path: String,
}

/// Which file holds which image: a name pattern or an explicit list.
#[derive(Clone, Debug, PartialEq)]
pub enum ImageTable {
    /// A pattern with `{rotation}`, `{camera}` and `{led}` placeholders, each optionally
    /// zero-padded as `{led:03}`.
    Pattern(String),
    /// One entry per image.
    Files(Vec<ImageFile>),
}

/// Where the device geometry came from.
#[derive(Clone, Debug, PartialEq)]
pub enum DeviceSource {
    /// A built-in device, by name.
    Builtin(String),
    /// A device file, by path as written in the manifest.
    File(String),
    /// Written inline in the manifest.
    Inline,
}

/// A parsed and checked capture manifest.
#[derive(Clone, Debug, PartialEq)]
pub struct Manifest {
    /// The folder relative paths are resolved against (the manifest's folder).
    pub base_dir: PathBuf,
    /// Name of the fibre state this capture measures.
    pub state: String,
    /// Free text.
    pub description: String,
    /// The device geometry.
    pub device: Device,
    /// Where [`Self::device`] came from.
    pub device_source: DeviceSource,
    /// Turntable angles in degrees, one per rotation index.
    pub turntable_angles_deg: Vec<f64>,
    /// The sample plane.
    pub sample: SamplePlane,
    /// The sensor.
    pub sensor: Sensor,
    /// Which file holds which image.
    pub images: ImageTable,
    /// The sample's measured surface (`[height_map]`), loaded and checked; `None` for a
    /// flat sample.
    pub height_map: Option<SampleSurface>,
    /// Free key-value provenance (operator, date, software; for synthetic captures the
    /// generating config and state, from which the ground truth can be evaluated).
    pub provenance: BTreeMap<String, String>,
}

/// One image of the capture with its indices and resolved path.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageRef {
    /// Rotation index.
    pub rotation: u32,
    /// Camera index.
    pub camera: u32,
    /// LED index.
    pub led: u32,
    /// Resolved path.
    pub path: PathBuf,
}

/// Why a manifest could not be used.
pub type ManifestError = btf_core::toml_file::FileError;

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawManifest {
    format_version: u32,
    state: String,
    #[serde(default)]
    description: String,
    turntable: RawTurntable,
    sample: SamplePlane,
    #[serde(default)]
    sensor: Sensor,
    images: RawImages,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    height_map: Option<HeightMapFile>,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    provenance: BTreeMap<String, String>,
    /// A built-in device name, a path to a device file, or an inline table.
    device: toml::Value,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTurntable {
    angles_deg: Vec<f64>,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawImages {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pattern: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    files: Option<Vec<ImageFile>>,
}

impl Manifest {
    /// Reads, parses and checks a manifest file.
    pub fn load(path: &Path) -> Result<Self, ManifestError> {
        let text = btf_core::toml_file::read(path)?;
        let base_dir = path.parent().unwrap_or(Path::new(".")).to_owned();
        Self::parse(&text, path, &base_dir)
    }

    /// Parses and checks manifest text; `path` is used in messages, `base_dir` to resolve
    /// relative paths.
    pub fn parse(text: &str, path: &Path, base_dir: &Path) -> Result<Self, ManifestError> {
        let raw: RawManifest = btf_core::toml_file::parse(text, path, "capture manifest")?;
        let field_err = |field: &str, message: String| ManifestError::Field {
            path: path.to_owned(),
            field: field.to_owned(),
            message,
        };
        if raw.format_version != FORMAT_VERSION {
            return Err(field_err(
                "format_version",
                format!(
                    "{} is not supported, expected {FORMAT_VERSION}",
                    raw.format_version
                ),
            ));
        }
        let (device, device_source) = match raw.device {
            toml::Value::String(name) => resolve_device(&name, path, base_dir)?,
            toml::Value::Table(table) => {
                let device = Device::deserialize(toml::Value::Table(table))
                    .map_err(|e| field_err("device", e.to_string().trim_end().to_owned()))?;
                (device, DeviceSource::Inline)
            }
            other => {
                return Err(field_err(
                    "device",
                    format!(
                        "expected a device name (\"dome2\"), a path to a device file, or a \
                         table, got a {}",
                        other.type_str()
                    ),
                ));
            }
        };
        let images = match (raw.images.pattern, raw.images.files) {
            (Some(p), None) => ImageTable::Pattern(p),
            (None, Some(f)) => ImageTable::Files(f),
            (Some(_), Some(_)) => {
                return Err(field_err(
                    "images",
                    "give either `pattern` or `files`, not both".into(),
                ));
            }
            (None, None) => {
                return Err(field_err("images", "expected `pattern` or `files`".into()));
            }
        };
        let mut manifest = Self {
            base_dir: base_dir.to_owned(),
            state: raw.state,
            description: raw.description,
            device,
            device_source,
            turntable_angles_deg: raw.turntable.angles_deg,
            sample: raw.sample,
            sensor: raw.sensor,
            images,
            height_map: None,
            provenance: raw.provenance,
        };
        manifest
            .check()
            .map_err(|(field, message)| field_err(&field, message))?;
        if let Some(file) = raw.height_map {
            let map = HeightMap::load(&file, base_dir, manifest.sample.size_mm)
                .map_err(|(field, message)| field_err(&field, message))?;
            manifest.height_map = Some(SampleSurface { file, map });
        }
        Ok(manifest)
    }

    /// The manifest as TOML text, with the device written inline so the capture folder is
    /// self-contained.
    pub fn to_toml(&self) -> String {
        let (pattern, files) = match &self.images {
            ImageTable::Pattern(p) => (Some(p.clone()), None),
            ImageTable::Files(f) => (None, Some(f.clone())),
        };
        let raw = RawManifest {
            format_version: FORMAT_VERSION,
            state: self.state.clone(),
            description: self.description.clone(),
            turntable: RawTurntable {
                angles_deg: self.turntable_angles_deg.clone(),
            },
            sample: self.sample.clone(),
            sensor: self.sensor.clone(),
            images: RawImages { pattern, files },
            height_map: self.height_map.as_ref().map(|s| s.file.clone()),
            provenance: self.provenance.clone(),
            device: toml::Value::try_from(&self.device).expect("a device serializes"),
        };
        toml::to_string(&raw).expect("a manifest serializes")
    }

    /// Number of turntable rotations.
    pub fn n_rotations(&self) -> usize {
        self.turntable_angles_deg.len()
    }

    /// Number of images: rotations x cameras x LEDs.
    pub fn n_images(&self) -> usize {
        self.n_rotations() * self.device.cameras.len() * self.device.leds.len()
    }

    /// Every image, ordered by rotation, then camera, then LED.
    pub fn image_refs(&self) -> Vec<ImageRef> {
        let (n_cam, n_led) = (
            self.device.cameras.len() as u32,
            self.device.leds.len() as u32,
        );
        match &self.images {
            ImageTable::Pattern(pattern) => {
                let mut refs = Vec::with_capacity(self.n_images());
                for rotation in 0..self.n_rotations() as u32 {
                    for camera in 0..n_cam {
                        for led in 0..n_led {
                            let name = expand_pattern(pattern, rotation, camera, led)
                                .expect("the pattern was checked");
                            let path = self.base_dir.join(name);
                            refs.push(ImageRef {
                                rotation,
                                camera,
                                led,
                                path,
                            });
                        }
                    }
                }
                refs
            }
            ImageTable::Files(files) => {
                let mut refs: Vec<ImageRef> = files
                    .iter()
                    .map(|f| ImageRef {
                        rotation: f.rotation,
                        camera: f.camera,
                        led: f.led,
                        path: self.base_dir.join(&f.path),
                    })
                    .collect();
                refs.sort_by_key(|r| (r.rotation, r.camera, r.led));
                refs
            }
        }
    }

    /// Checks everything that can be checked without opening images; returns the first
    /// offending field and what is wrong with it.
    fn check(&self) -> Result<(), (String, String)> {
        let err = |field: String, message: String| Err((field, message));
        if self.state.trim().is_empty() {
            return err(
                "state".into(),
                "must name the fibre state, got an empty string".into(),
            );
        }
        check_device(&self.device).map_err(|(f, m)| (format!("device.{f}"), m))?;
        if self.turntable_angles_deg.is_empty() {
            return err(
                "turntable.angles_deg".into(),
                "needs at least one angle".into(),
            );
        }
        for (i, a) in self.turntable_angles_deg.iter().enumerate() {
            if !a.is_finite() {
                return err(
                    format!("turntable.angles_deg[{i}]"),
                    format!("{a} is not finite"),
                );
            }
            if self.turntable_angles_deg[..i]
                .iter()
                .any(|b| (a - b).rem_euclid(360.0) < 1e-9)
            {
                return err(
                    format!("turntable.angles_deg[{i}]"),
                    format!("{a} is listed twice"),
                );
            }
        }
        let s = &self.sample;
        if !s.size_mm.iter().all(|x| x.is_finite() && *x > 0.0) {
            return err(
                "sample.size_mm".into(),
                format!("{:?} must be positive", s.size_mm),
            );
        }
        // The widest image's span on the sample plane at the turntable centre.
        let span = self
            .device
            .cameras
            .iter()
            .map(|c| {
                let d = c.centre().length();
                (c.image_size[0] as f64 / c.focal_px[0]).max(c.image_size[1] as f64 / c.focal_px[1])
                    * d
            })
            .fold(0.0, f64::max);
        if let Err((f, m)) = s.check_margin("sample.margin_mm", span) {
            return err(f, m);
        }
        if s.resolution.contains(&0) || s.resolution.iter().any(|&r| r > 1 << 16) {
            return err(
                "sample.resolution".into(),
                format!(
                    "{:?} must be between 1 and 65536 texels per side",
                    s.resolution
                ),
            );
        }
        if let Some(sat) = self.sensor.saturation
            && !(sat.is_finite() && sat > 0.0)
        {
            return err(
                "sensor.saturation".into(),
                format!("{sat} must be a positive number"),
            );
        }
        let (n_rot, n_cam, n_led) = (
            self.n_rotations(),
            self.device.cameras.len(),
            self.device.leds.len(),
        );
        match &self.images {
            ImageTable::Pattern(p) => {
                if let Err(m) = expand_pattern(p, 0, 0, 0) {
                    return err("images.pattern".into(), m);
                }
                let needed: &[&str] = if n_rot > 1 {
                    &["rotation", "camera", "led"]
                } else {
                    &["camera", "led"]
                };
                for name in needed {
                    if !p.contains(&format!("{{{name}")) {
                        return err(
                            "images.pattern".into(),
                            format!(
                                "'{p}' has no {{{name}}} placeholder, so images would share a file"
                            ),
                        );
                    }
                }
            }
            ImageTable::Files(files) => {
                let mut seen = HashSet::new();
                for (i, f) in files.iter().enumerate() {
                    for (name, value, n, what) in [
                        ("rotation", f.rotation, n_rot, "turntable angles"),
                        ("camera", f.camera, n_cam, "cameras"),
                        ("led", f.led, n_led, "LEDs"),
                    ] {
                        if value as usize >= n {
                            return err(
                                format!("images.files[{i}].{name}"),
                                format!(
                                    "{value} is out of range: the capture has {n} {what} (0..={})",
                                    n - 1
                                ),
                            );
                        }
                    }
                    if !seen.insert((f.rotation, f.camera, f.led)) {
                        return err(
                            format!("images.files[{i}]"),
                            format!(
                                "rotation {} camera {} led {} is listed twice",
                                f.rotation, f.camera, f.led
                            ),
                        );
                    }
                }
                let needed = n_rot * n_cam * n_led;
                if files.len() != needed {
                    let missing = (0..n_rot as u32)
                        .flat_map(|r| (0..n_cam as u32).map(move |c| (r, c)))
                        .flat_map(|(r, c)| (0..n_led as u32).map(move |l| (r, c, l)))
                        .find(|k| !seen.contains(k))
                        .expect("fewer unique entries than needed");
                    return err(
                        "images.files".into(),
                        format!(
                            "lists {} images, the capture needs {n_rot} rotations x {n_cam} cameras \
                             x {n_led} LEDs = {needed}; the first missing is rotation {} camera {} led {}",
                            files.len(),
                            missing.0,
                            missing.1,
                            missing.2
                        ),
                    );
                }
            }
        }
        Ok(())
    }
}

/// Loads a device file or built-in device, with the same checks as an inline device.
pub fn load_device(path: &Path) -> Result<Device, ManifestError> {
    let text = btf_core::toml_file::read(path)?;
    parse_device(&text, path)
}

fn parse_device(text: &str, path: &Path) -> Result<Device, ManifestError> {
    let device: Device = btf_core::toml_file::parse(text, path, "capture manifest")?;
    check_device(&device).map_err(|(field, message)| ManifestError::Field {
        path: path.to_owned(),
        field,
        message,
    })?;
    Ok(device)
}

/// Resolves a device reference: a built-in name, or a device file relative to `base_dir`;
/// `manifest_path` names the referring file in errors.
pub fn resolve_device(
    name: &str,
    manifest_path: &Path,
    base_dir: &Path,
) -> Result<(Device, DeviceSource), ManifestError> {
    if let Some((_, text)) = BUILTIN_DEVICES.iter().find(|(n, _)| *n == name) {
        let device = parse_device(text, Path::new(&format!("<built-in device {name}>")))?;
        return Ok((device, DeviceSource::Builtin(name.to_owned())));
    }
    let file = base_dir.join(name);
    if !file.is_file() {
        let builtins: Vec<&str> = BUILTIN_DEVICES.iter().map(|(n, _)| *n).collect();
        return Err(ManifestError::Field {
            path: manifest_path.to_owned(),
            field: "device".into(),
            message: format!(
                "unknown device '{name}': not a built-in device ({}) and no file '{}'",
                builtins.join(", "),
                file.display()
            ),
        });
    }
    Ok((load_device(&file)?, DeviceSource::File(name.to_owned())))
}

fn check_device(d: &Device) -> Result<(), (String, String)> {
    let err = |field: String, message: String| Err((field, message));
    if d.cameras.is_empty() {
        return err("cameras".into(), "needs at least one camera".into());
    }
    if d.leds.is_empty() {
        return err("leds".into(), "needs at least one LED".into());
    }
    let axis = glam::DVec3::from_array(d.turntable.axis);
    if !axis.is_finite() || axis.length() < 1e-9 {
        return err(
            "turntable.axis".into(),
            format!("{:?} must be a non-zero vector", d.turntable.axis),
        );
    }
    for (i, c) in d.cameras.iter().enumerate() {
        let f = |name: &str| format!("cameras[{i}].{name}");
        if c.image_size.contains(&0) || c.image_size.iter().any(|&s| s > 1 << 15) {
            return err(
                f("image_size"),
                format!("{:?} must be between 1 and 32768", c.image_size),
            );
        }
        if !c.focal_px.iter().all(|x| x.is_finite() && *x > 0.0) {
            return err(f("focal_px"), format!("{:?} must be positive", c.focal_px));
        }
        if !c.principal_px.iter().all(|x| x.is_finite()) {
            return err(
                f("principal_px"),
                format!("{:?} must be finite", c.principal_px),
            );
        }
        if !c.position_mm.iter().all(|x| x.is_finite()) {
            return err(
                f("position_mm"),
                format!("{:?} must be finite", c.position_mm),
            );
        }
        let r = c.rotation();
        let off = (r * r.transpose() - glam::DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .fold(0.0f64, |m, x| m.max(x.abs()));
        if !(off < 1e-6 && (r.determinant() - 1.0).abs() < 1e-6) {
            return err(
                f("world_to_camera"),
                format!(
                    "must be a rotation (orthonormal rows, determinant +1), got rows {:?}",
                    c.world_to_camera
                ),
            );
        }
    }
    for (i, l) in d.leds.iter().enumerate() {
        if !l.position_mm.iter().all(|x| x.is_finite()) || l.position_mm[2] <= 0.0 {
            return err(
                format!("leds[{i}].position_mm"),
                format!(
                    "{:?} must be finite and above the sample plane (z > 0)",
                    l.position_mm
                ),
            );
        }
        if !l.intensity_rgb.iter().all(|x| x.is_finite() && *x >= 0.0) {
            return err(
                format!("leds[{i}].intensity_rgb"),
                format!("{:?} must be finite and non-negative", l.intensity_rgb),
            );
        }
    }
    Ok(())
}

/// Expands `{rotation}`, `{camera}` and `{led}` (optionally `{led:03}`) in an image pattern.
pub fn expand_pattern(
    pattern: &str,
    rotation: u32,
    camera: u32,
    led: u32,
) -> Result<String, String> {
    let mut out = String::with_capacity(pattern.len() + 8);
    let mut rest = pattern;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..]
            .find('}')
            .ok_or_else(|| format!("'{pattern}' has an unclosed '{{'"))?
            + open;
        let spec = &rest[open + 1..close];
        let (name, width) = match spec.split_once(':') {
            Some((n, w)) => {
                let width: usize = w
                    .strip_prefix('0')
                    .and_then(|w| w.parse().ok())
                    .filter(|&w| w <= 9)
                    .ok_or_else(|| {
                        format!("'{{{spec}}}' in '{pattern}': expected a width like :03")
                    })?;
                (n, width)
            }
            None => (spec, 0),
        };
        let value = match name {
            "rotation" => rotation,
            "camera" => camera,
            "led" => led,
            other => {
                return Err(format!(
                    "'{{{other}}}' in '{pattern}' is not a placeholder: expected rotation, camera or led"
                ));
            }
        };
        out.push_str(&format!("{value:0width$}"));
        rest = &rest[close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}
