//! The synthetic section of a material config (`configs/materials/*.toml`): the analytic
//! material, its states, the sample plane and how to capture it.

use crate::material::{FibreMaterial, FibreState, MaterialParams};
use crate::measured::MeasuredBrdf;
use crate::relief::ReliefSettings;
use btf_capture::{ExrCompression, PixelType, SamplePlane};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;

/// A material config with a synthetic section.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialConfig {
    /// Material name, used for output folders.
    pub name: String,
    /// Free text.
    #[serde(default)]
    pub description: String,
    /// How to synthesize the captures.
    pub synthetic: SyntheticSection,
    /// The material description's fields, read by btf-merge (dominant direction, symmetry,
    /// state list) and by the build (`[build]`); kept opaque here so that one config file
    /// serves every stage and each stage still refuses fields nobody knows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dominant_direction_deg: Option<toml::Value>,
    /// See `dominant_direction_deg`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub symmetry: Option<toml::Value>,
    /// See `dominant_direction_deg`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub states: Option<toml::Value>,
    /// See `dominant_direction_deg`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub build: Option<toml::Value>,
}

/// The `[synthetic]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SyntheticSection {
    /// The material: the analytic fibre model's parameters, or a measured BRDF.
    pub material: MaterialSpec,
    /// Fibre states, each captured separately.
    pub states: Vec<FibreState>,
    /// The sample plane.
    pub sample: SamplePlane,
    /// The sample's relief (flat when absent); the capture then carries its height map.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relief: Option<ReliefSettings>,
    /// The simulated acquisition.
    pub capture: CaptureSettings,
}

/// `[synthetic.material]`: the analytic fibre material (`kind = "fibre"`, the default: its
/// parameters) or a measured one (`kind = "measured"`, `file` an RGB tensor file of the RGL
/// database, relative to the config's folder), uniform over the sample.
#[derive(Clone, Debug, PartialEq)]
pub enum MaterialSpec {
    /// The analytic model.
    Fibre(MaterialParams),
    /// A measured BRDF.
    Measured(MeasuredSpec),
}

/// A measured material: its file, and the BRDF read from it when the config was loaded.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeasuredSpec {
    /// `"measured"`.
    pub kind: String,
    /// The tensor file, relative to the config's folder (or absolute).
    pub file: String,
    /// Seed of the relief, where the sample has one (a measured material has no noise).
    #[serde(default)]
    pub seed: u64,
    /// The BRDF, read by [`MaterialConfig::parse`].
    #[serde(skip)]
    pub brdf: Option<Arc<MeasuredBrdf>>,
}

impl PartialEq for MeasuredSpec {
    fn eq(&self, other: &Self) -> bool {
        (&self.kind, &self.file, self.seed) == (&other.kind, &other.file, other.seed)
    }
}

impl MaterialSpec {
    /// The seed of the material's noise fields (and of the relief).
    pub fn seed(&self) -> u64 {
        match self {
            Self::Fibre(p) => p.seed,
            Self::Measured(m) => m.seed,
        }
    }
}

impl Serialize for MaterialSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Fibre(p) => p.serialize(s),
            Self::Measured(m) => m.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for MaterialSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        use serde::de::Error;
        let mut table = toml::Table::deserialize(d)?;
        match table.get("kind").map(|k| k.as_str()) {
            Some(Some("measured")) => MeasuredSpec::deserialize(toml::Value::Table(table))
                .map(Self::Measured)
                .map_err(D::Error::custom),
            None | Some(Some("fibre")) => {
                table.remove("kind");
                MaterialParams::deserialize(toml::Value::Table(table))
                    .map(Self::Fibre)
                    .map_err(D::Error::custom)
            }
            Some(_) => Err(D::Error::custom(format!(
                "`kind` is {}, expected \"fibre\" (the analytic model, the default) or \
                 \"measured\"",
                table["kind"]
            ))),
        }
    }
}

/// How the simulated device captures the sample.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureSettings {
    /// Built-in device name or device file, relative to the config's folder.
    pub device: String,
    /// Evenly spaced turntable steps (the device's own number when absent).
    #[serde(default)]
    pub turntable_steps: Option<u32>,
    /// Image size of every camera (the device's poses are kept, its intrinsics replaced).
    pub image_size: [u32; 2],
    /// Width of the square each image spans at the turntable centre, mm.
    pub field_of_view_mm: f64,
    /// Sub-pixel samples per axis (2 means 4 rays per pixel).
    pub supersampling: u32,
    /// Half or float EXR.
    #[serde(default)]
    pub pixel_type: PixelType,
    /// EXR compression.
    #[serde(default)]
    pub compression: ExrCompression,
    /// Sensor defects to simulate.
    #[serde(default)]
    pub sensor: SensorSettings,
}

/// Simulated sensor defects; all off by default.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSettings {
    /// Seed of the noise and the dead pixels.
    #[serde(default)]
    pub seed: u64,
    /// Noise standard deviation relative to the value (shot-like).
    #[serde(default)]
    pub noise_relative: f64,
    /// Noise standard deviation in absolute pixel units (read-out-like).
    #[serde(default)]
    pub noise_absolute: f64,
    /// Pixels clip at this value, which the manifest records as the saturation level.
    #[serde(default)]
    pub saturation: Option<f64>,
    /// Fraction of dead pixels per image, written as NaN or +Inf.
    #[serde(default)]
    pub dead_pixel_fraction: f64,
}

/// Why a config could not be used.
pub type ConfigError = btf_core::toml_file::FileError;

impl MaterialConfig {
    /// Reads and checks a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = btf_core::toml_file::read(path)?;
        Self::parse(&text, path)
    }

    /// Parses and checks config text; `path` is for messages.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let mut config: Self = btf_core::toml_file::parse(text, path, "material config")?;
        if let MaterialSpec::Measured(m) = &mut config.synthetic.material {
            let file = path.parent().unwrap_or(Path::new(".")).join(&m.file);
            let brdf = MeasuredBrdf::load(&file).map_err(|e| ConfigError::Field {
                path: path.to_owned(),
                field: "synthetic.material.file".into(),
                message: e.to_string(),
            })?;
            m.brdf = Some(Arc::new(brdf));
        }
        config
            .check()
            .map_err(|(field, message)| ConfigError::Field {
                path: path.to_owned(),
                field,
                message,
            })?;
        Ok(config)
    }

    /// The analytic material this config describes.
    pub fn material(&self) -> FibreMaterial {
        let (params, measured) = match &self.synthetic.material {
            MaterialSpec::Fibre(p) => (p.clone(), None),
            MaterialSpec::Measured(m) => (MaterialParams::neutral(m.seed), m.brdf.clone()),
        };
        FibreMaterial {
            params,
            states: self.synthetic.states.clone(),
            measured,
        }
    }

    /// The measured material's file as the config names it, resolved against the config's
    /// folder `base`; `None` for the analytic material.
    pub fn measured_file(&self, base: &Path) -> Option<std::path::PathBuf> {
        match &self.synthetic.material {
            MaterialSpec::Measured(m) => Some(base.join(&m.file)),
            MaterialSpec::Fibre(_) => None,
        }
    }

    fn check(&self) -> Result<(), (String, String)> {
        if self.name.is_empty()
            || !self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "-_".contains(c))
        {
            return Err((
                "name".into(),
                format!("'{}' must be ASCII letters, digits, - or _", self.name),
            ));
        }
        self.material()
            .check()
            .map_err(|e| (format!("synthetic.{}", e.field), e.message))?;
        if matches!(self.synthetic.material, MaterialSpec::Measured(_))
            && self.synthetic.states.len() != 1
        {
            return Err((
                "synthetic.states".into(),
                format!(
                    "{} states, expected 1: a measured material has one look (its fibre \
                     fields are not used)",
                    self.synthetic.states.len()
                ),
            ));
        }
        let s = &self.synthetic.sample;
        if !s.size_mm.iter().all(|x| x.is_finite() && *x > 0.0) {
            return Err((
                "synthetic.sample.size_mm".into(),
                format!("{:?} must be positive", s.size_mm),
            ));
        }
        s.check_margin(
            "synthetic.sample.margin_mm",
            self.synthetic.capture.field_of_view_mm,
        )?;
        if s.resolution.contains(&0) {
            return Err((
                "synthetic.sample.resolution".into(),
                format!("{:?} must be positive", s.resolution),
            ));
        }
        if let Some(r) = &self.synthetic.relief {
            r.check()?;
        }
        let c = &self.synthetic.capture;
        let f = |name: &str| format!("synthetic.capture.{name}");
        if c.image_size.contains(&0) || c.image_size.iter().any(|&x| x > 1 << 14) {
            return Err((
                f("image_size"),
                format!("{:?} must be between 1 and 16384", c.image_size),
            ));
        }
        if !(c.field_of_view_mm.is_finite() && c.field_of_view_mm > 0.0) {
            return Err((
                f("field_of_view_mm"),
                format!("{} must be positive", c.field_of_view_mm),
            ));
        }
        if !(1..=16).contains(&c.supersampling) {
            return Err((
                f("supersampling"),
                format!("{} must lie in 1..=16", c.supersampling),
            ));
        }
        if c.turntable_steps == Some(0) {
            return Err((f("turntable_steps"), "must be at least 1".into()));
        }
        let n = &c.sensor;
        for (name, x) in [
            ("noise_relative", n.noise_relative),
            ("noise_absolute", n.noise_absolute),
        ] {
            if !(x.is_finite() && x >= 0.0) {
                return Err((
                    f(&format!("sensor.{name}")),
                    format!("{x} must be finite and non-negative"),
                ));
            }
        }
        if !(0.0..=1.0).contains(&n.dead_pixel_fraction) {
            return Err((
                f("sensor.dead_pixel_fraction"),
                format!("{} must lie in [0, 1]", n.dead_pixel_fraction),
            ));
        }
        if let Some(sat) = n.saturation
            && !(sat.is_finite() && sat > 0.0)
        {
            return Err((f("sensor.saturation"), format!("{sat} must be positive")));
        }
        Ok(())
    }
}
