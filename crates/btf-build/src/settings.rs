//! The `[build]` table of a material config: every setting with its default, typed and
//! checked when the config is read (a typo names its field before anything runs).

use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The `[build]` table of a material config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BuildSettings {
    /// Components for Y, U, V (the paper's 50/8/8 by default).
    #[serde(default = "default_components")]
    pub components: [usize; 3],
    /// Instead of fixed components: the relative Frobenius error to reach per channel.
    #[serde(default)]
    pub max_rel_error: Option<f64>,
    /// `randomized`, `single-pass` or `exact` (`btf compress --method`).
    #[serde(default = "default_method")]
    pub method: String,
    /// Power iterations of the randomized SVD.
    #[serde(default = "default_power_iterations")]
    pub power_iterations: usize,
    /// Oversampling of the randomized SVD.
    #[serde(default = "default_oversampling")]
    pub oversampling: usize,
    /// Seed of the sketch.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Angular grid.
    #[serde(default = "default_grid")]
    pub grid: String,
    /// Resampling's view blending, `aligned` or `separable` (`btf resample --interpolation`).
    #[serde(default = "default_interpolation")]
    pub interpolation: String,
    /// Whether resampling blends in the reciprocal estimate, `on` or `off`.
    #[serde(default = "default_reciprocity")]
    pub reciprocity: String,
    /// The quantity resampling blends: `fr`, `rho`, `log` or `model11`.
    #[serde(default = "default_quantity")]
    pub quantity: String,
    /// What resampling blends: `none` (the measurements) or `fit` (the residual against a
    /// per-texel reflectance fit; `btf resample --prior`).
    #[serde(default = "default_prior")]
    pub prior: String,
    /// `fixed` or `held-out` (each texel chooses its method by held-out views;
    /// `btf resample --selection`).
    #[serde(default = "default_selection")]
    pub selection: String,
    /// What a texel's sample of an image is: `area` or `point` (`btf resample --footprint`).
    #[serde(default = "default_footprint")]
    pub footprint: String,
    /// Memory budget of resample and compress (`--memory-budget` overrides it).
    #[serde(default)]
    pub memory_budget: Option<String>,
    /// Scratch folder of resampling's bucket file (`btf resample --scratch`; default the
    /// output folder), relative to the config's folder. Not part of any key: it changes
    /// where samples wait, never the store.
    #[serde(default)]
    pub scratch: Option<String>,
    /// The most the bucket file may take there (`btf resample --scratch-limit`).
    #[serde(default)]
    pub scratch_limit: Option<String>,
    /// Errors against the truth and the uncompressed data over a seeded subset of this many
    /// texels (`--error-texels` of resample and compress); all texels when absent.
    #[serde(default)]
    pub error_texels: Option<usize>,
    /// Y components of the error-against-time sweep (U and V use at most 8).
    #[serde(default = "default_sweep")]
    pub sweep: Vec<usize>,
    /// View direction of the previews, THETA,PHI in degrees.
    #[serde(default = "default_preview_view")]
    pub preview_view: String,
    /// Light direction of the previews.
    #[serde(default = "default_preview_light")]
    pub preview_light: String,
}

pub(crate) fn default_components() -> [usize; 3] {
    btf_compress::DEFAULT_COMPONENTS
}
pub(crate) fn default_interpolation() -> String {
    "aligned".into()
}
pub(crate) fn default_reciprocity() -> String {
    "on".into()
}
pub(crate) fn default_quantity() -> String {
    "fr".into()
}
pub(crate) fn default_prior() -> String {
    "fit".into()
}
pub(crate) fn default_selection() -> String {
    "view-rings".into()
}
pub(crate) fn default_footprint() -> String {
    "area".into()
}
pub(crate) fn default_method() -> String {
    "randomized".into()
}
// The same defaults as `btf compress` (q = 1 with p = 20 reaches 1.013x the optimal error
// in 3 passes: docs/benchmarks.md, "Compression: error against run time").
pub(crate) fn default_power_iterations() -> usize {
    btf_compress::DEFAULT_POWER_ITERATIONS
}
pub(crate) fn default_oversampling() -> usize {
    btf_compress::DEFAULT_OVERSAMPLING
}
pub(crate) fn default_seed() -> u64 {
    btf_compress::DEFAULT_SEED
}
pub(crate) fn default_grid() -> String {
    "ubo151".into()
}
pub(crate) fn default_sweep() -> Vec<usize> {
    vec![4, 8, 16, 32, 50]
}
pub(crate) fn default_preview_view() -> String {
    "45,0".into()
}
pub(crate) fn default_preview_light() -> String {
    "60,180".into()
}

impl Default for BuildSettings {
    fn default() -> Self {
        toml::from_str("").expect("every field has a default")
    }
}

impl BuildSettings {
    /// Checks every field as the stage that takes it will, so that a typo fails when the
    /// config is read, naming the field, not in a child process after synthesis has run.
    pub fn check(&self, config: &Path) -> Result<()> {
        let field = |name: &str, message: String| {
            anyhow::anyhow!("'{}': field `build.{name}`: {message}", config.display())
        };
        // The methods `btf compress --method` takes (docs/building.md lists single-pass too,
        // which this check used to refuse).
        if !["randomized", "single-pass", "exact"].contains(&self.method.as_str()) {
            return Err(field(
                "method",
                format!(
                    "'{}', expected randomized, single-pass or exact",
                    self.method
                ),
            ));
        }
        if let Err(e) = btf_core::grid::AngularGrid::by_name(&self.grid) {
            return Err(field("grid", format!("'{}': {e}", self.grid)));
        }
        btf_resample::interpolation_named(&btf_resample::MethodNames {
            interpolation: &self.interpolation,
            reciprocity: &self.reciprocity,
            quantity: &self.quantity,
            prior: &self.prior,
            selection: &self.selection,
        })
        .map_err(|(name, message)| field(name, message))?;
        if btf_resample::TexelFootprint::parse(&self.footprint).is_none() {
            return Err(field(
                "footprint",
                format!("'{}', expected area or point", self.footprint),
            ));
        }
        if self.components.contains(&0) {
            return Err(field(
                "components",
                format!("{:?}, expected at least 1 per channel", self.components),
            ));
        }
        if let Some(e) = self.max_rel_error
            && !(e > 0.0 && e < 1.0)
        {
            return Err(field(
                "max_rel_error",
                format!("{e}, expected between 0 and 1"),
            ));
        }
        if let Some(k) = self.sweep.iter().find(|&&k| k == 0) {
            return Err(field(
                "sweep",
                format!("{k} components, expected at least 1"),
            ));
        }
        for (name, size) in [
            ("memory_budget", &self.memory_budget),
            ("scratch_limit", &self.scratch_limit),
        ] {
            if let Some(text) = size {
                btf_core::units::parse_size(&format!("field `build.{name}`"), text)
                    .map_err(|e| anyhow::anyhow!("'{}': {e}", config.display()))?;
            }
        }
        for (name, text) in [
            ("preview_view", &self.preview_view),
            ("preview_light", &self.preview_light),
        ] {
            btf_core::units::parse_direction(&format!("field `build.{name}`"), text)
                .map_err(|e| anyhow::anyhow!("'{}': {e}", config.display()))?;
        }
        Ok(())
    }
}
