//! What each stage is given of the material config: one function per stage kind that reads
//! the config, each returning the one value the stage is run with and keyed by.
//!
//! A stage never reads the user's config. The build writes the part of the config a stage
//! reads to `DIR/.build/inputs/<stage>.toml` (a valid config of its own, with the files it
//! names given by absolute path) and passes that file to the stage's command. The stage's
//! key hashes the same table, with each named file's content fingerprint in place of its
//! path. So a field the stage reads is in its key by construction: a field left out here is
//! one the stage cannot see (its command then fails or ignores it, which the field-walk test
//! catches), never a field that changes an output while the stage says "up to date".

use super::stage::{hash, hash_bytes};
use anyhow::{Context, Result};
use btf_merge::MaterialDescription;
use btf_synth::MaterialConfig;
use btf_synth::material::FibreState;
use std::path::{Path, PathBuf};

/// The part of the config one stage is given.
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigInput {
    /// Where the build writes it for the stage (`DIR/.build/inputs/<stage>.toml`).
    pub file: PathBuf,
    /// What the stage reads: a config with absolute paths to the files it names.
    pub text: String,
    /// What its key hashes: the same table with the named files' content fingerprints
    /// instead of their paths (a config moved with its files keeps its keys).
    pub key: String,
}

/// Where stage `id`'s config input is written in the output folder `out`.
pub fn input_path(out: &Path, id: &str) -> PathBuf {
    out.join(".build").join("inputs").join(format!("{id}.toml"))
}

/// A content fingerprint of the file at `path` (the key of an input no stage makes).
pub fn file_fingerprint(path: &Path) -> Result<String> {
    let bytes = btf_core::io::read_regular(path)
        .with_context(|| format!("cannot read '{}'", path.display()))?;
    Ok(hash_bytes(&bytes))
}

/// The synthesis of `state`: the material's name (the manifests name it), the appearance
/// parameters, this one state, the sample, its relief and the capture settings, with the
/// device file's content when the device is a file. Not the description, the other states
/// (a state's sensor noise is seeded by its name, not its place in the list) or `[build]`.
pub fn synth(
    config_path: &Path,
    out: &Path,
    config: &MaterialConfig,
    state: &FibreState,
) -> Result<ConfigInput> {
    let mut given = synthetic_part(config);
    given.synthetic.states = vec![state.clone()];
    let mut keyed = given.clone();
    if let Some(file) = device_file(config_path, config)? {
        let fingerprint = file_fingerprint(&file).with_context(|| {
            format!(
                "'{}': field `synthetic.capture.device`",
                config_path.display()
            )
        })?;
        given.synthetic.capture.device = file.to_string_lossy().into_owned();
        keyed.synthetic.capture.device = format!("file {fingerprint}");
    }
    measured_by_content(config_path, &mut given, &mut keyed)?;
    Ok(ConfigInput {
        file: input_path(out, &format!("synth.{}", state.name)),
        text: toml::to_string(&given).context("a synthetic config serializes")?,
        key: toml::to_string(&keyed).context("a synthetic config serializes")?,
    })
}

/// The merge: the material's name and description (its header carries both), the
/// dominant direction, the symmetry and the states, each given DFMF file by absolute path.
/// Not the synthesis, the captures or `[build]`. A given file's content is not hashed here:
/// the plan keys each state's DFMF (a given file by its fingerprint) among the merge's
/// inputs, so the file is read once per plan.
pub fn merge(
    config_path: &Path,
    out: &Path,
    description: &MaterialDescription,
) -> Result<ConfigInput> {
    let mut given = MaterialDescription {
        synthetic: None,
        build: None,
        ..description.clone()
    };
    let mut keyed = given.clone();
    for (i, (g, k)) in given.states.iter_mut().zip(&mut keyed.states).enumerate() {
        g.manifest = None;
        k.manifest = None;
        if g.dfmf.is_some() {
            let file = btf_merge::merge::state_path(description, config_path, out, i);
            g.dfmf = Some(std::path::absolute(file)?);
            k.dfmf = Some(PathBuf::from("given"));
        }
    }
    Ok(ConfigInput {
        file: input_path(out, "merge"),
        text: toml::to_string(&given).context("a material description serializes")?,
        key: toml::to_string(&keyed).context("a material description serializes")?,
    })
}

/// A render from the analytic truth (`btf render --truth`): the synthetic section, which
/// holds the model (the truth renders read its material, states and sample), under the
/// material's name. Not the description, the states' brush angles or `[build]`.
pub fn truth(
    config_path: &Path,
    out: &Path,
    id: &str,
    config: &MaterialConfig,
) -> Result<ConfigInput> {
    let mut given = synthetic_part(config);
    // The truth reads no device (the config's check does not resolve it either), so the
    // device is left as written and out of the key.
    let mut keyed = given.clone();
    keyed.synthetic.capture.device = String::new();
    measured_by_content(config_path, &mut given, &mut keyed)?;
    Ok(ConfigInput {
        file: input_path(out, id),
        text: toml::to_string(&given).context("a synthetic config serializes")?,
        key: toml::to_string(&keyed).context("a synthetic config serializes")?,
    })
}

/// A measured material's file: given by absolute path (the stage reads its config from
/// `.build/inputs/`), keyed by its content (another file of the same name reruns the stage).
fn measured_by_content(
    config_path: &Path,
    given: &mut MaterialConfig,
    keyed: &mut MaterialConfig,
) -> Result<()> {
    use btf_synth::config::MaterialSpec;
    let Some(file) = given.measured_file(base_dir(config_path)) else {
        return Ok(());
    };
    let file = std::path::absolute(file)?;
    let fingerprint = file_fingerprint(&file).with_context(|| {
        format!(
            "'{}': field `synthetic.material.file`",
            config_path.display()
        )
    })?;
    if let MaterialSpec::Measured(m) = &mut given.synthetic.material {
        m.file = file.to_string_lossy().into_owned();
    }
    if let MaterialSpec::Measured(m) = &mut keyed.synthetic.material {
        m.file = format!("file {fingerprint}");
    }
    Ok(())
}

/// The config's name and synthetic section alone.
fn synthetic_part(config: &MaterialConfig) -> MaterialConfig {
    let mut part = MaterialConfig {
        name: config.name.clone(),
        description: String::new(),
        synthetic: config.synthetic.clone(),
        dominant_direction_deg: None,
        symmetry: None,
        states: None,
        build: None,
    };
    // A sensor seed with nothing to seed (no noise, no dead pixels) reaches no image.
    let sensor = &mut part.synthetic.capture.sensor;
    if sensor.noise_relative == 0.0
        && sensor.noise_absolute == 0.0
        && sensor.dead_pixel_fraction == 0.0
    {
        sensor.seed = 0;
    }
    part
}

/// The absolute path of the synthetic capture's device file, `None` for a built-in device.
fn device_file(config_path: &Path, config: &MaterialConfig) -> Result<Option<PathBuf>> {
    let device = &config.synthetic.capture.device;
    if btf_capture::manifest::BUILTIN_DEVICES
        .iter()
        .any(|(n, _)| n == device)
    {
        return Ok(None);
    }
    Ok(Some(std::path::absolute(
        base_dir(config_path).join(device),
    )?))
}

/// The folder a config's relative paths start from.
fn base_dir(config_path: &Path) -> &Path {
    config_path.parent().unwrap_or(Path::new("."))
}

/// [`hash`] of a config input's key text, as stages take their inputs' keys.
pub fn key_of(input: &ConfigInput) -> String {
    hash(&input.key)
}
