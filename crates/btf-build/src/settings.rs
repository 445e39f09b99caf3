//! The `[build]` table of a material config: every setting with its default, typed and
//! checked when the config is read (a typo names its field before anything runs).

use anyhow::Result;
use btf_compress::MethodName;
use btf_core::grid::GridName;
use btf_core::names::Switch;
use btf_resample::{Interpolation, Prior, Quantity, Selection, TexelFootprint, ViewBlend};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The `[build]` table of a material config. Every field is the library's own type, parsed
/// by its names table (`btf_core::named!`), and every default is the library's `Default`
/// (the one the stage's command-line flag takes too).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BuildSettings {
    /// Components for Y, U, V (the paper's 50/8/8 by default).
    pub components: [usize; 3],
    /// Instead of fixed components: the relative Frobenius error to reach per channel.
    pub max_rel_error: Option<f64>,
    /// The factorization (`btf compress --method`).
    pub method: MethodName,
    /// Power iterations of the randomized SVD.
    pub power_iterations: usize,
    /// Oversampling of the randomized SVD.
    pub oversampling: usize,
    /// Seed of the sketch.
    pub seed: u64,
    /// Angular grid.
    pub grid: GridName,
    /// Resampling's view blending (`btf resample --interpolation`).
    pub interpolation: ViewBlend,
    /// Whether resampling blends in the reciprocal estimate.
    pub reciprocity: Switch,
    /// The quantity resampling blends.
    pub quantity: Quantity,
    /// What resampling blends: the measurements or their residual against a per-texel
    /// reflectance fit (`btf resample --prior`).
    pub prior: Prior,
    /// How each texel chooses its method (`btf resample --selection`).
    pub selection: Selection,
    /// What a texel's sample of an image is (`btf resample --footprint`).
    pub footprint: TexelFootprint,
    /// Memory budget of resample and compress (`--memory-budget` overrides it).
    pub memory_budget: Option<String>,
    /// Scratch folder of resampling's bucket file (`btf resample --scratch`; default the
    /// output folder), relative to the config's folder. Not part of any key: it changes
    /// where samples wait, never the store.
    pub scratch: Option<String>,
    /// The most the bucket file may take there (`btf resample --scratch-limit`).
    pub scratch_limit: Option<String>,
    /// Errors against the truth and the uncompressed data over a seeded subset of this many
    /// texels (`--error-texels` of resample and compress); all texels when absent.
    pub error_texels: Option<usize>,
    /// Y components of the error-against-time sweep (U and V use at most 8).
    pub sweep: Vec<usize>,
    /// View direction of the previews, THETA,PHI in degrees.
    pub preview_view: String,
    /// Light direction of the previews.
    pub preview_light: String,
}

impl Default for BuildSettings {
    /// The libraries' defaults: the compressor's (q = 1 with p = 20 reaches 1.013x the
    /// optimal error in 3 passes: docs/benchmarks.md, "Compression: error against run
    /// time") and the resampler's best method of its benchmark.
    fn default() -> Self {
        let interpolation = Interpolation::default();
        Self {
            components: btf_compress::ComponentCounts::default().0,
            max_rel_error: None,
            method: MethodName::default(),
            power_iterations: btf_compress::DEFAULT_POWER_ITERATIONS,
            oversampling: btf_compress::DEFAULT_OVERSAMPLING,
            seed: btf_compress::DEFAULT_SEED,
            grid: GridName::default(),
            interpolation: interpolation.view_blend,
            reciprocity: interpolation.reciprocity.into(),
            quantity: interpolation.quantity,
            prior: interpolation.prior,
            selection: interpolation.selection,
            footprint: TexelFootprint::default(),
            memory_budget: None,
            scratch: None,
            scratch_limit: None,
            error_texels: None,
            sweep: vec![4, 8, 16, 32, 50],
            preview_view: "45,0".into(),
            preview_light: "60,180".into(),
        }
    }
}

impl BuildSettings {
    /// The `[build]` table of the config at `config` (the defaults where absent). A bad
    /// field is named with what it takes: "'PATH': field `build.interpolation`: 'aligend',
    /// expected one of separable, aligned".
    pub fn from_table(table: Option<&toml::Table>, config: &Path) -> Result<Self> {
        let Some(table) = table else {
            return Ok(Self::default());
        };
        let parse = |t: toml::Table| -> std::result::Result<Self, String> {
            t.try_into()
                .map_err(|e: toml::de::Error| e.message().trim().replace('\n', " "))
        };
        let settings = match parse(table.clone()) {
            Ok(s) => s,
            Err(whole) => {
                // The first field that fails on its own is the one to name.
                let (field, message) = table
                    .iter()
                    .find_map(|(k, v)| {
                        let one = toml::Table::from_iter([(k.clone(), v.clone())]);
                        parse(one).err().map(|m| (k.clone(), m))
                    })
                    .unwrap_or(("".into(), whole));
                anyhow::bail!("'{}': field `build.{field}`: {message}", config.display());
            }
        };
        settings.check(config)?;
        Ok(settings)
    }

    /// The resampling method the settings name.
    pub fn interpolation(&self) -> Interpolation {
        Interpolation {
            view_blend: self.interpolation,
            reciprocity: self.reciprocity.is_on(),
            quantity: self.quantity,
            prior: self.prior,
            selection: self.selection,
        }
    }

    /// Checks every field as the stage that takes it will, so that a typo fails when the
    /// config is read, naming the field, not in a child process after synthesis has run.
    pub fn check(&self, config: &Path) -> Result<()> {
        let field = |name: &str, message: String| {
            anyhow::anyhow!("'{}': field `build.{name}`: {message}", config.display())
        };
        self.interpolation()
            .check()
            .map_err(|e| field("quantity", format!("'{}': {e}", self.quantity)))?;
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
