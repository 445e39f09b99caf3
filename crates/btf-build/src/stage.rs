//! A stage of the build (one `btf` command with its key, outputs and dependencies) and its
//! record in `DIR/.build/<stage>.toml`: the key it ran with, its outputs' sizes and what it
//! cost; the cache key hash.

use super::inputs::ConfigInput;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The record of a completed stage (`DIR/.build/<stage>.toml`).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Record {
    /// The stage's key when it ran.
    pub key: String,
    /// Its outputs and their sizes in bytes.
    pub outputs: Vec<(String, u64)>,
    /// Wall time of the stage process.
    pub wall_seconds: f64,
    /// CPU time (user + system) of the stage process.
    pub cpu_seconds: f64,
    /// Peak resident memory of the stage process.
    pub peak_rss_mb: f64,
    /// Its `bench:` fields (and `usage_` ones).
    pub bench: BTreeMap<String, String>,
    /// The key of each stage whose outputs it read, by stage id, as their records held them
    /// while it ran: it is up to date only while those records still hold these keys.
    #[serde(default)]
    pub inputs: BTreeMap<String, String>,
    /// A fingerprint of what the stage wrote beyond its declared outputs' sizes, where they
    /// do not show it: a synthesis's every image (size and mtime) beside its manifest.
    #[serde(default)]
    pub content: Option<String>,
}

/// 64-bit FNV-1a: a cache key only has to change when its input does (not resist an
/// attacker), and this needs no dependency. Two rounds with different offsets give 128 bits.
pub(crate) fn hash(text: &str) -> String {
    hash_bytes(text.as_bytes())
}

/// [`hash`] of raw bytes.
pub(crate) fn hash_bytes(bytes: &[u8]) -> String {
    let round = |offset: u64| {
        bytes.iter().fold(offset, |h, &b| {
            (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
        })
    };
    format!(
        "{:016x}{:016x}",
        round(0xcbf2_9ce4_8422_2325),
        round(0x6c62_272e_07bb_0142)
    )
}

/// One `btf` command of the build: its id (`KIND` or `KIND.NAME`), its cache key, its
/// arguments, outputs and the stages it waits for.
pub(crate) struct Stage {
    pub(crate) id: String,
    pub(crate) key: String,
    pub(crate) args: Vec<String>,
    pub(crate) outputs: Vec<PathBuf>,
    /// Stages whose outputs this one reads (filled by [`super::plan::dependencies`]).
    pub(crate) deps: Vec<String>,
    /// The part of the config the stage is given (its arguments name the file), written by
    /// the runner just before the stage runs.
    pub(crate) given: Option<ConfigInput>,
}

/// One argument of a stage's command, by what it means to the cache.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Arg {
    /// A setting (a subcommand, a flag, a value): the key hashes it, so a new setting passed
    /// to a stage is in its key with nothing more to write.
    Setting(String),
    /// A file or folder the stage reads or writes: not hashed (what an input holds is in the
    /// key of the stage that made it, or in a fingerprint among the stage's inputs).
    Path(PathBuf),
    /// A resource limit (the memory budget, the scratch folder and its limit): it cannot
    /// change an output, so it is left out of the key and changing it reruns nothing.
    Resource(String),
}

/// [`Arg::Setting`]s of `values`.
pub(crate) fn setting_args<S: ToString>(values: impl IntoIterator<Item = S>) -> Vec<Arg> {
    values
        .into_iter()
        .map(|v| Arg::Setting(v.to_string()))
        .collect()
}

impl Stage {
    /// A stage whose key is derived, never written by hand: a hash of its kind (the id up
    /// to the first dot), its code's `version`, its `inputs` (the keys of the stages whose
    /// outputs it reads, or the fingerprints of inputs no stage makes) and every
    /// [`Arg::Setting`] of its command, in order.
    pub(crate) fn new(
        id: String,
        version: u32,
        inputs: &[&str],
        args: Vec<Arg>,
        outputs: Vec<PathBuf>,
    ) -> Self {
        let kind = id.split('.').next().unwrap_or(&id);
        let mut text = format!("{kind}|v{version}|inputs");
        for i in inputs {
            text.push('|');
            text.push_str(i);
        }
        text.push_str("|settings");
        for a in &args {
            if let Arg::Setting(v) = a {
                text.push('|');
                text.push_str(v);
            }
        }
        let args = args
            .into_iter()
            .map(|a| match a {
                Arg::Setting(v) | Arg::Resource(v) => v,
                Arg::Path(p) => s(&p),
            })
            .collect();
        Self {
            key: hash(&text),
            id,
            args,
            outputs,
            deps: Vec::new(),
            given: None,
        }
    }

    /// A stage given a part of the config, `config` (the file its `args` name): its key
    /// hashes that part too, before `inputs`.
    pub(crate) fn given(
        id: String,
        version: u32,
        inputs: &[&str],
        config: ConfigInput,
        args: Vec<Arg>,
        outputs: Vec<PathBuf>,
    ) -> Self {
        let key = super::inputs::key_of(&config);
        let mut all = vec![key.as_str()];
        all.extend_from_slice(inputs);
        let mut stage = Self::new(id, version, &all, args, outputs);
        stage.given = Some(config);
        stage
    }

    /// Writes the part of the config this stage is given where its arguments name it.
    pub(crate) fn write_given(&self) -> anyhow::Result<()> {
        use anyhow::Context;
        if let Some(g) = &self.given {
            if let Some(dir) = g.file.parent() {
                crate::create_dir(dir)?;
            }
            btf_core::io::write_bytes_atomically(&g.file, g.text.as_bytes())
                .with_context(|| format!("cannot write '{}'", g.file.display()))?;
        }
        Ok(())
    }
}

pub(crate) fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

pub(crate) fn cpu_and_rss(bench: &BTreeMap<String, String>) -> (f64, f64, f64) {
    let f = |k: &str| {
        bench
            .get(k)
            .and_then(|v| v.parse().ok())
            .unwrap_or(f64::NAN)
    };
    (
        f("usage_wall_seconds"),
        f("usage_cpu_seconds"),
        f("usage_peak_rss_mb"),
    )
}

/// Where the record of stage `id` is kept in the output folder `out`.
pub(crate) fn record_path(out: &Path, id: &str) -> PathBuf {
    out.join(".build").join(format!("{id}.toml"))
}

/// The record of `stage` in `out` if it is up to date: the same key, and every output there
/// with its recorded size.
pub(crate) fn valid_record(out: &Path, stage: &Stage) -> Option<Record> {
    let r = intact_record(out, &stage.id)?;
    let same_outputs = r.outputs.len() == stage.outputs.len()
        && r.outputs
            .iter()
            .zip(&stage.outputs)
            .all(|((p, _), want)| *p == s(want));
    (r.key == stage.key && same_outputs).then_some(r)
}

/// The record of stage `id` in `out` if every output it names is there with its recorded
/// size (whatever its key).
pub(crate) fn intact_record(out: &Path, id: &str) -> Option<Record> {
    let text = std::fs::read_to_string(record_path(out, id)).ok()?;
    let r: Record = toml::from_str(&text).ok()?;
    r.outputs
        .iter()
        .all(|(p, size)| std::fs::metadata(p).is_ok_and(|m| m.len() == *size))
        .then_some(r)
}

/// Where the lock of stage `id` is kept in `out`: held exclusively while the stage runs and
/// shared while a stage reads its outputs.
pub(crate) fn lock_path(out: &Path, id: &str) -> PathBuf {
    out.join(".build").join(format!("{id}.lock"))
}

/// Writes `record` as the record of stage `id` in `out` (atomically).
pub(crate) fn write_record(out: &Path, id: &str, record: &Record) -> anyhow::Result<()> {
    use anyhow::Context;
    let path = record_path(out, id);
    crate::create_dir(path.parent().unwrap_or(out))?;
    let text = toml::to_string(record).context("record serializes")?;
    btf_core::io::write_bytes_atomically(&path, text.as_bytes())
        .with_context(|| format!("cannot write '{}'", path.display()))
}

/// The record of a stage that ran outside a child process (the report): its key and its
/// outputs' sizes as they are now.
pub(crate) fn record_of_outputs(stage: &Stage) -> anyhow::Result<Record> {
    Ok(Record {
        key: stage.key.clone(),
        outputs: output_sizes(stage)?,
        ..Record::default()
    })
}

/// Each output of `stage` with its size, an error naming the first it did not write.
pub(crate) fn output_sizes(stage: &Stage) -> anyhow::Result<Vec<(String, u64)>> {
    use anyhow::Context;
    stage
        .outputs
        .iter()
        .map(|p| {
            let len = std::fs::metadata(p)
                .with_context(|| format!("stage {} did not write '{}'", stage.id, p.display()))?
                .len();
            Ok((s(p), len))
        })
        .collect()
}
