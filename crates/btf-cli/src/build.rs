//! `btf build` (what `cargo xtask build-material` runs): the whole pipeline for one material
//! config, stage by stage, with caching, crash safety and a report.
//!
//! Stages: per state `synth` (synthetic configs only), `resample`, `compress`; then `merge`,
//! `preview` (each state's decoded texture), `sweep` (error against run time over component
//! counts on the initial state) and `report`. Each stage runs as a child process of this
//! binary (`btf <stage command>`), so a stage is exactly what a person could run by hand, its
//! memory is its own, and killing it kills nothing else.
//!
//! Caching: a stage's key hashes its settings and the keys of the stages it reads, so a change
//! invalidates exactly the stages downstream of it (component counts rerun compress, merge,
//! preview, sweep-free report...). When a stage completes, `DIR/.build/<stage>.toml` records the
//! key, its outputs with their sizes and what the run cost. Before a stage runs, its record is
//! removed; every output is written to a temporary name and renamed when complete (all `btf`
//! commands do). A run killed at any point therefore leaves, per stage, either a complete
//! output with its record or no record, and the next run resumes at the first stage without
//! a valid record. Settings that cannot change an output (the memory budget: tiling never
//! changes a value) are not part of any key.

use anyhow::{Context, Result, bail};
use btf_merge::MaterialDescription;
use btf_synth::MaterialConfig;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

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

fn default_components() -> [usize; 3] {
    btf_compress::DEFAULT_COMPONENTS
}
fn default_interpolation() -> String {
    "aligned".into()
}
fn default_reciprocity() -> String {
    "on".into()
}
fn default_quantity() -> String {
    "fr".into()
}
fn default_method() -> String {
    "randomized".into()
}
// The same defaults as `btf compress` (docs/compression.md: q = 1 with p = 20 reaches
// 1.01x the optimal error in 3 passes).
fn default_power_iterations() -> usize {
    btf_compress::DEFAULT_POWER_ITERATIONS
}
fn default_oversampling() -> usize {
    btf_compress::DEFAULT_OVERSAMPLING
}
fn default_seed() -> u64 {
    btf_compress::DEFAULT_SEED
}
fn default_grid() -> String {
    "ubo151".into()
}
fn default_sweep() -> Vec<usize> {
    vec![4, 8, 16, 32, 50]
}
fn default_preview_view() -> String {
    "45,0".into()
}
fn default_preview_light() -> String {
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
        let names = |all: &[&str]| all.join(", ");
        // The methods `btf compress --method` takes (docs/building.md lists single-pass too,
        // which this check used to refuse).
        if !["randomized", "single-pass", "exact"].contains(&self.method.as_str()) {
            return Err(field(
                "method",
                format!("'{}', expected randomized, single-pass or exact", self.method),
            ));
        }
        if let Err(e) = btf_core::grid::AngularGrid::by_name(&self.grid) {
            return Err(field("grid", format!("'{}': {e}", self.grid)));
        }
        let view_blend = btf_resample::ViewBlend::parse(&self.interpolation).ok_or_else(|| {
            field(
                "interpolation",
                format!(
                    "'{}', expected one of {}",
                    self.interpolation,
                    names(&btf_resample::ViewBlend::ALL.map(|v| v.name()))
                ),
            )
        })?;
        let reciprocity = match self.reciprocity.as_str() {
            "on" => true,
            "off" => false,
            other => {
                return Err(field(
                    "reciprocity",
                    format!("'{other}', expected on or off"),
                ));
            }
        };
        let quantity = btf_resample::Quantity::parse(&self.quantity).ok_or_else(|| {
            field(
                "quantity",
                format!(
                    "'{}', expected one of {}",
                    self.quantity,
                    names(&btf_resample::Quantity::ALL.map(|v| v.name()))
                ),
            )
        })?;
        btf_resample::Interpolation {
            view_blend,
            reciprocity,
            quantity,
        }
        .check()
        .map_err(|e| {
            field(
                "quantity",
                format!(
                    "'{}' with interpolation '{}': {e}",
                    self.quantity, self.interpolation
                ),
            )
        })?;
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
                crate::parse_size(&format!("field `build.{name}`"), text)
                    .map_err(|e| anyhow::anyhow!("'{}': {e}", config.display()))?;
            }
        }
        for (name, text) in [
            ("preview_view", &self.preview_view),
            ("preview_light", &self.preview_light),
        ] {
            crate::dfmf_cmd::parse_direction(text, &format!("field `build.{name}`"))
                .map_err(|e| anyhow::anyhow!("'{}': {e}", config.display()))?;
        }
        Ok(())
    }
}

/// What `btf build` was asked to do.
pub struct BuildArgs<'a> {
    /// The material config.
    pub config: &'a Path,
    /// Output folder.
    pub out: &'a Path,
    /// Only these states' per-state stages (for job arrays); all stages when empty.
    pub states: &'a [String],
    /// With one state: only its resampling, of these texel rows `[start, end)` (a partial
    /// store, for one job per band); a later run finds every band and compresses them.
    pub texel_rows: Option<[u32; 2]>,
    /// Memory budget override.
    pub memory_budget: Option<&'a str>,
    /// Ignore every record and rerun everything.
    pub force: bool,
    /// Worker threads per stage.
    pub jobs: Option<usize>,
    /// Stages run at once (default: 2, or 1 on one core).
    pub parallel: Option<usize>,
}

/// Two stages at a time where there are two cores: no stage keeps both busy all the time
/// (EXR encoding, file reads and the SVD's small factorizations are serial), so a second one
/// fills the gaps (the default build: about 25 % less wall time on 2 cores).
fn default_parallel() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get().min(2))
}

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
}

/// 64-bit FNV-1a: a cache key only has to change when its input does (not resist an
/// attacker), and this needs no dependency. Two rounds with different offsets give 128 bits.
fn hash(text: &str) -> String {
    hash_bytes(text.as_bytes())
}

/// [`hash`] of raw bytes.
fn hash_bytes(bytes: &[u8]) -> String {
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

struct Stage {
    id: String,
    key: String,
    args: Vec<String>,
    outputs: Vec<PathBuf>,
    /// Stages whose outputs this one reads (filled by [`dependencies`]).
    deps: Vec<String>,
}

fn s(p: &Path) -> String {
    p.to_string_lossy().into_owned()
}

/// A fingerprint of a real capture: its manifest's text and every image's size and mtime.
fn capture_fingerprint(manifest: &Path) -> Result<String> {
    let m = btf_capture::Manifest::load(manifest)?;
    let mut text = std::fs::read_to_string(manifest)?;
    for r in m.image_refs() {
        let meta = std::fs::metadata(&r.path).with_context(|| {
            format!(
                "capture '{}': image '{}'",
                manifest.display(),
                r.path.display()
            )
        })?;
        let mtime = meta
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos());
        text.push_str(&format!("\n{}:{}:{mtime}", r.path.display(), meta.len()));
    }
    // The height map's content (it is loaded and checked with the manifest).
    if let Some(h) = &m.height_map {
        let bytes: Vec<u8> = h
            .map
            .heights_mm
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        text.push_str(&format!(
            "\nheight_map:{}:{}",
            h.describe(),
            hash_bytes(&bytes)
        ));
    }
    Ok(hash(&text))
}

fn cpu_and_rss(bench: &BTreeMap<String, String>) -> (f64, f64, f64) {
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

struct Runner<'a> {
    out: &'a Path,
    force: bool,
    jobs: Option<usize>,
    tty: bool,
    ran: Vec<String>,
    records: BTreeMap<String, Record>,
    total: usize,
    done: usize,
}

/// Where the record of stage `id` is kept in the output folder `out`.
fn record_path(out: &Path, id: &str) -> PathBuf {
    out.join(".build").join(format!("{id}.toml"))
}

/// The record of `stage` in `out` if it is up to date: the same key, and every output there
/// with its recorded size.
fn valid_record(out: &Path, stage: &Stage) -> Option<Record> {
    let text = std::fs::read_to_string(record_path(out, &stage.id)).ok()?;
    let r: Record = toml::from_str(&text).ok()?;
    let outputs_intact = r.outputs.len() == stage.outputs.len()
        && r.outputs
            .iter()
            .zip(&stage.outputs)
            .all(|((p, size), want)| {
                *p == s(want) && std::fs::metadata(want).is_ok_and(|m| m.len() == *size)
            });
    (r.key == stage.key && outputs_intact).then_some(r)
}

impl Runner<'_> {
    /// "ran K of N stages in T s: ...", the build's summary line.
    fn ran_line(&self, n_stages: usize, start: Instant) -> String {
        format!(
            "ran {} of {n_stages} stages in {:.1} s: {}",
            self.ran.len(),
            start.elapsed().as_secs_f64(),
            self.ran.join(", ")
        )
    }

    fn record_path(&self, id: &str) -> PathBuf {
        record_path(self.out, id)
    }

    fn valid_record(&self, stage: &Stage) -> Option<Record> {
        valid_record(self.out, stage)
    }

    fn line(&self, text: &str) {
        if self.tty {
            eprintln!("{text}");
        } else {
            println!("{text}");
            let _ = std::io::stdout().flush();
        }
    }

    /// A stage's record if it is up to date (and not forced); else removes the stale record
    /// and temporaries so that it can run.
    fn check(&mut self, stage: &Stage) -> Result<Option<Record>> {
        if !self.force
            && let Some(r) = self.valid_record(stage)
        {
            return Ok(Some(r));
        }
        let record_path = self.record_path(&stage.id);
        match std::fs::remove_file(&record_path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e).context(format!("cannot remove '{}'", record_path.display())),
        }
        remove_stale_temporaries(stage);
        Ok(None)
    }

    /// Runs the stages, at most `parallel` at a time, each as soon as the stages it reads
    /// from are done (in plan order among the ready ones). On a failure no new stage
    /// starts, the running ones finish, and the first error is returned.
    fn run_all(&mut self, stages: Vec<Stage>, parallel: usize) -> Result<()> {
        let ids: std::collections::HashSet<String> =
            stages.iter().map(|st| st.id.clone()).collect();
        let mut pending: Vec<Stage> = stages;
        let mut finished: std::collections::HashSet<String> = Default::default();
        let progress = self.tty.then(indicatif::MultiProgress::new);
        let exe = std::env::current_exe().context("cannot find the btf binary")?;
        let mut failure: Option<anyhow::Error> = None;
        std::thread::scope(|scope| -> Result<()> {
            let (tx, rx) = std::sync::mpsc::channel::<(Stage, Result<Record>)>();
            let mut running = 0usize;
            loop {
                let mut i = 0;
                while failure.is_none() && running < parallel.max(1) && i < pending.len() {
                    let ready = pending[i]
                        .deps
                        .iter()
                        .all(|d| finished.contains(d) || !ids.contains(d));
                    if !ready {
                        i += 1;
                        continue;
                    }
                    let stage = pending.remove(i);
                    if let Some(r) = self.check(&stage)? {
                        self.done += 1;
                        let tag = format!("[{}/{}] {:<18}", self.done, self.total, stage.id);
                        self.line(&format!("{tag} up to date"));
                        finished.insert(stage.id.clone());
                        self.records.insert(stage.id, r);
                        i = 0;
                        continue;
                    }
                    self.line(&format!("start {}", stage.id));
                    let bar = progress.as_ref().map(|m| {
                        let b = m.add(indicatif::ProgressBar::new_spinner());
                        b.set_message(format!("{} running", stage.id));
                        b.enable_steady_tick(std::time::Duration::from_millis(200));
                        b
                    });
                    let (tx, exe, out, jobs) = (tx.clone(), exe.clone(), self.out, self.jobs);
                    scope.spawn(move || {
                        let result = execute(&exe, out, jobs, &stage);
                        if let Some(b) = bar {
                            b.finish_and_clear();
                        }
                        let _ = tx.send((stage, result));
                    });
                    running += 1;
                }
                if running == 0 {
                    break;
                }
                let (stage, result) = rx.recv().context("a stage thread ended without a word")?;
                running -= 1;
                self.done += 1;
                let tag = format!("[{}/{}] {:<18}", self.done, self.total, stage.id);
                match result {
                    Ok(record) => {
                        let record_path = self.record_path(&stage.id);
                        std::fs::create_dir_all(record_path.parent().unwrap_or(self.out))?;
                        btf_core::io::write_bytes_atomically(
                            &record_path,
                            toml::to_string(&record)
                                .context("record serializes")?
                                .as_bytes(),
                        )?;
                        self.line(&format!(
                            "{tag} done in {:.1} s (CPU {:.1} s, peak {:.0} MiB)",
                            record.wall_seconds, record.cpu_seconds, record.peak_rss_mb
                        ));
                        self.ran.push(stage.id.clone());
                        finished.insert(stage.id.clone());
                        self.records.insert(stage.id, record);
                    }
                    Err(e) => {
                        if failure.is_none() {
                            failure = Some(e);
                        }
                    }
                }
            }
            Ok(())
        })?;
        if let Some(e) = failure {
            return Err(e);
        }
        if let Some(st) = pending.first() {
            bail!(
                "stage {} waits on stages that never ran: {:?}",
                st.id,
                st.deps
            );
        }
        Ok(())
    }
}

/// Runs one stage as a child process of this binary, with its log, and returns its record.
fn execute(exe: &Path, out: &Path, jobs: Option<usize>, stage: &Stage) -> Result<Record> {
    let log_path = out.join("logs").join(format!("{}.log", stage.id));
    std::fs::create_dir_all(log_path.parent().unwrap_or(out))?;
    let mut cmd = Command::new(exe);
    if let Some(j) = jobs {
        cmd.arg("--jobs").arg(j.to_string());
    }
    cmd.args(&stage.args).env("BTF_REPORT_USAGE", "1");
    let start = Instant::now();
    let child = cmd
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .context("cannot start the stage")?;
    // A SIGINT or SIGTERM to the build is passed on to the stage, which cleans up.
    let pid = child.id();
    crate::signals::track_child(pid);
    let output = child.wait_with_output();
    crate::signals::untrack_child(pid);
    let output = output.context("cannot wait for the stage")?;
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    btf_core::io::write_bytes_atomically(
        &log_path,
        format!("$ btf {}\n{stdout}{stderr}", stage.args.join(" ")).as_bytes(),
    )?;
    if !output.status.success() {
        let last = stderr
            .lines()
            .rev()
            .find(|l| l.starts_with("error:"))
            .unwrap_or("(no error message)");
        bail!(
            "stage {} failed ({}): {last}\n  full log: {}",
            stage.id,
            output.status,
            log_path.display()
        );
    }
    let bench = crate::bench_line::parse(&stdout);
    let (wall, cpu, rss) = cpu_and_rss(&bench);
    let mut outputs = Vec::new();
    for p in &stage.outputs {
        let len = std::fs::metadata(p)
            .with_context(|| format!("stage {} did not write '{}'", stage.id, p.display()))?
            .len();
        outputs.push((s(p), len));
    }
    Ok(Record {
        key: stage.key.clone(),
        outputs,
        wall_seconds: if wall.is_finite() {
            wall
        } else {
            start.elapsed().as_secs_f64()
        },
        cpu_seconds: cpu,
        peak_rss_mb: rss,
        bench,
    })
}

/// What each stage reads from: a state's resample its synth, its compress its resample, the
/// merge every compress, the sweep the initial state's resample, previews the merge. Also
/// puts the stages in the order the runner prefers among ready ones: every synthesis first,
/// then resampling, then compression (the longest chains start first, so that two slots stay
/// busy to the end), the rest as planned.
fn dependencies(stages: &mut [Stage], initial: &str) {
    let rank = |id: &str| match id.split_once('.').map_or(id, |(k, _)| k) {
        "synth" => 0,
        "resample" => 1,
        "compress" => 2,
        _ => 3,
    };
    stages.sort_by_key(|st| rank(&st.id));
    let ids: Vec<String> = stages.iter().map(|st| st.id.clone()).collect();
    // A state's resampling is one stage, or one per band (`resample.NAME.rows-A-B`).
    let resampling = |name: &str| -> Vec<String> {
        let band = format!("resample.{name}.rows-");
        ids.iter()
            .filter(|i| **i == format!("resample.{name}") || i.starts_with(&band))
            .cloned()
            .collect()
    };
    for st in stages.iter_mut() {
        let (kind, name) = st.id.split_once('.').unwrap_or((st.id.as_str(), ""));
        st.deps = match kind {
            "resample" => {
                let state = name.split_once(".rows-").map_or(name, |(n, _)| n);
                vec![format!("synth.{state}")]
            }
            "compress" => resampling(name),
            "merge" => ids
                .iter()
                .filter(|i| i.starts_with("compress."))
                .cloned()
                .collect(),
            "sweep" => resampling(initial),
            "preview" => vec!["merge".to_string()],
            _ => Vec::new(),
        };
    }
}

/// The resampling of texel rows `rows` of state `name` (`build --state NAME --texels A..B`):
/// the whole state's resample arguments `args` (whose `--out` is replaced) with the band.
fn band_stage(out: &Path, name: &str, rkey: &str, args: &[String], [a, b]: [u32; 2]) -> Stage {
    let store = out.join(format!("{name}.rows-{a}-{b}.resampled"));
    let mut args = args.to_vec();
    if let Some(i) = args.iter().position(|x| x == "--out") {
        args[i + 1] = s(&store);
    }
    args.extend(["--texels".into(), format!("{a}..{b}")]);
    Stage {
        id: format!("resample.{name}.rows-{a}-{b}"),
        key: hash(&format!("band|{rkey}|{a}..{b}")),
        args,
        outputs: vec![store],
        deps: Vec::new(),
    }
}

/// The band stages of state `name` whose records are up to date for the resample key
/// `rkey` and which together cover every row, in row order; empty when there are none or
/// they leave a gap. The bands' rows and the sample's height are read from the stores.
fn complete_bands(out: &Path, name: &str, rkey: &str, args: &[String]) -> Vec<Stage> {
    let prefix = format!("resample.{name}.rows-");
    let Ok(entries) = std::fs::read_dir(out.join(".build")) else {
        return Vec::new();
    };
    let mut bands: Vec<(std::ops::Range<u32>, u32, Stage)> = entries
        .flatten()
        .filter_map(|e| {
            let file = e.file_name().to_string_lossy().into_owned();
            let rows = file.strip_prefix(&prefix)?.strip_suffix(".toml")?;
            let (a, b) = rows.split_once('-')?;
            let stage = band_stage(out, name, rkey, args, [a.parse().ok()?, b.parse().ok()?]);
            valid_record(out, &stage)?;
            let store = btf_resample::StoreReader::open(&stage.outputs[0]).ok()?;
            let h = store.header();
            Some((h.rows(), h.resolution[1], stage))
        })
        .collect();
    bands.sort_by_key(|(rows, _, _)| (rows.start, rows.end));
    let Some(height) = bands.first().map(|(_, h, _)| *h) else {
        return Vec::new();
    };
    let rows: Vec<std::ops::Range<u32>> = bands.iter().map(|(r, _, _)| r.clone()).collect();
    let Some(chain) = covering_chain(&rows, 0, height) else {
        return Vec::new();
    };
    let mut bands: Vec<Option<Stage>> = bands.into_iter().map(|(_, _, st)| Some(st)).collect();
    chain.into_iter().filter_map(|i| bands[i].take()).collect()
}

/// Indices into `rows` (sorted by start) of bands that tile `from..height` end to end, if
/// any do: bands left from an earlier split into other rows may lie beside the current
/// ones, so the search backtracks rather than taking the first band at each start.
fn covering_chain(rows: &[std::ops::Range<u32>], from: u32, height: u32) -> Option<Vec<usize>> {
    if from == height {
        return Some(Vec::new());
    }
    rows.iter()
        .enumerate()
        .filter(|(_, r)| r.start == from && r.end <= height)
        .find_map(|(i, r)| {
            let mut rest = covering_chain(rows, r.end, height)?;
            rest.insert(0, i);
            Some(rest)
        })
}

/// Removes what a killed earlier run of this stage left under temporary names (every output
/// is written as `.NAME.partial-HOST-PID-RANDOM` and renamed when complete). Only this
/// stage's own outputs are touched, and of those only temporaries whose writer's lock nobody
/// holds ([`btf_core::io::remove_if_dead`]), so jobs building other states in the same
/// folder, on this host or another, are safe.
fn remove_stale_temporaries(stage: &Stage) {
    for out in &stage.outputs {
        if stage.id.starts_with("synth.") {
            // A capture folder: every image and the manifest.
            let Some(dir) = out.parent() else { continue };
            btf_core::io::remove_dead_temporaries_in(
                dir,
                &|n: &str| n.starts_with('.') && n.contains(".partial-"),
                true,
            );
        } else {
            btf_core::io::remove_dead_temporaries(out);
        }
    }
}

/// The algorithm version of each stage's code, part of every key (see
/// `btf_synth::ALGORITHM_VERSION` and its siblings).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Versions {
    /// Synthesis.
    pub synth: u32,
    /// Resampling.
    pub resample: u32,
    /// Compression (and the sweep).
    pub compress: u32,
    /// Merging.
    pub merge: u32,
    /// Decoded and rendered previews.
    pub render: u32,
}

impl Versions {
    /// The versions of the code in this binary.
    pub const CURRENT: Self = Self {
        synth: btf_synth::ALGORITHM_VERSION,
        resample: btf_resample::ALGORITHM_VERSION,
        compress: btf_compress::ALGORITHM_VERSION,
        merge: btf_merge::ALGORITHM_VERSION,
        render: btf_render::ALGORITHM_VERSION,
    };
}

/// What a build will do: every stage with its key and arguments, and the scene files the
/// render stages read (written by [`build`] before it runs anything). Planning reads the
/// configs and, for real captures, the files' sizes and times, and writes nothing.
pub struct Plan {
    /// The material description.
    pub description: MaterialDescription,
    /// The `[build]` settings.
    pub settings: BuildSettings,
    /// The stages, in planning order.
    stages: Vec<Stage>,
    /// Scene files (path, text) for the render stages.
    pub scene_files: Vec<(PathBuf, String)>,
    /// Where the studio environment map goes, when render stages need it.
    pub studio: Option<PathBuf>,
    /// The material file the merge writes.
    pub material: PathBuf,
    /// Whether every state is built (and merged), not only `--state` ones.
    pub whole: bool,
}

impl Plan {
    /// (stage id, key) of every stage, in planning order.
    #[cfg(test)]
    fn keys(&self) -> Vec<(String, String)> {
        self.stages
            .iter()
            .map(|s| (s.id.clone(), s.key.clone()))
            .collect()
    }
}

/// Runs the build.
pub fn build(a: &BuildArgs) -> Result<()> {
    let start = Instant::now();
    std::fs::create_dir_all(a.out)
        .with_context(|| format!("cannot create '{}'", a.out.display()))?;
    let Plan {
        description,
        settings,
        mut stages,
        scene_files,
        studio,
        material,
        whole,
    } = plan(a, Versions::CURRENT)?;
    let out = a.out;
    if let Some(studio) = &studio {
        std::fs::create_dir_all(out.join("scenes"))?;
        btf_render::envmap::write_studio(studio, STUDIO_SIZE[0], STUDIO_SIZE[1])
            .map_err(anyhow::Error::msg)?;
    }
    for (path, text) in &scene_files {
        btf_core::io::write_bytes_atomically(path, text.as_bytes())?;
    }
    std::fs::create_dir_all(out.join("sweep"))?;
    std::fs::create_dir_all(out.join("previews"))?;
    let mut runner = Runner {
        out,
        force: a.force,
        jobs: a.jobs,
        tty: std::io::stderr().is_terminal(),
        ran: Vec::new(),
        records: BTreeMap::new(),
        total: stages.len() + usize::from(whole),
        done: 0,
    };
    println!(
        "building '{}' from '{}' into '{}': {} stages",
        description.name,
        a.config.display(),
        out.display(),
        runner.total
    );
    dependencies(&mut stages, &description.states[description.initial()].name);
    let ids: Vec<String> = stages.iter().map(|st| st.id.clone()).collect();
    let parallel = a.parallel.unwrap_or_else(default_parallel);
    runner.run_all(stages, parallel)?;
    if !whole {
        println!("{}", runner.ran_line(ids.len(), start));
        if let Some([r0, r1]) = a.texel_rows {
            println!(
                "resampled rows {r0}..{r1} of '{}' into {}; once every band is done, a run \
                 without --texels compresses them together (and one without --state merges)",
                a.states[0],
                s(&out.join(format!("{}.rows-{r0}-{r1}.resampled", a.states[0])))
            );
            return Ok(());
        }
        println!(
            "built the states {:?}: {}; run without --state to merge them",
            a.states,
            a.states
                .iter()
                .map(|n| s(&out.join(format!("{n}.btf"))))
                .collect::<Vec<_>>()
                .join(", ")
        );
        return Ok(());
    }
    let report = out.join("report.md");
    runner.done += 1;
    let report_fresh = runner.ran.is_empty() && !a.force && report.exists();
    if report_fresh {
        runner.line(&format!(
            "[{}/{}] {:<18} up to date",
            runner.done, runner.total, "report"
        ));
    } else {
        crate::build_report::write(&crate::build_report::Inputs {
            out,
            description: &description,
            settings: &settings,
            material: &material,
            records: &runner.records,
            order: &ids,
            elapsed: start.elapsed().as_secs_f64(),
            parallel,
        })?;
        runner.line(&format!(
            "[{}/{}] {:<18} written",
            runner.done, runner.total, "report"
        ));
    }
    if runner.ran.is_empty() {
        println!(
            "nothing to do: every stage is up to date ({:.1} s)",
            start.elapsed().as_secs_f64()
        );
    } else {
        println!("{}", runner.ran_line(ids.len(), start));
    }
    println!("material: {}", material.display());
    println!("previews: {}", out.join("previews").display());
    println!("report:   {}", report.display());
    Ok(())
}

/// Plans the build of `a` with the stage code `versions`: every stage's key is a hash of its
/// settings, of its code's version and of the keys of the stages it reads, so a change to
/// any of them reruns that stage and everything downstream, and nothing else.
pub fn plan(a: &BuildArgs, versions: Versions) -> Result<Plan> {
    let text = std::fs::read_to_string(a.config)
        .with_context(|| format!("cannot read '{}'", a.config.display()))?;
    let description = MaterialDescription::parse(&text, a.config)?;
    let settings: BuildSettings = match &description.build {
        Some(t) => t.clone().try_into().map_err(|e: toml::de::Error| {
            anyhow::anyhow!(
                "'{}': table [build]: {}",
                a.config.display(),
                e.to_string().trim().replace('\n', " ")
            )
        })?,
        None => BuildSettings::default(),
    };
    settings.check(a.config)?;
    let synthetic = match description.synthetic {
        Some(_) => Some(MaterialConfig::parse(&text, a.config)?),
        None => None,
    };
    for name in a.states {
        if !description.states.iter().any(|s| &s.name == name) {
            bail!(
                "--state {name}: '{}' has the states {:?}",
                a.config.display(),
                description
                    .states
                    .iter()
                    .map(|s| &s.name)
                    .collect::<Vec<_>>()
            );
        }
    }
    if a.texel_rows.is_some() && a.states.len() != 1 {
        bail!(
            "--texels resamples a band of one state: give exactly one --state with it (got {})",
            a.states.len()
        );
    }
    let out = a.out;
    let budget = a
        .memory_budget
        .map(str::to_owned)
        .or(settings.memory_budget.clone());
    let Versions {
        synth: v_synth,
        resample: v_resample,
        compress: v_compress,
        merge: v_merge,
        render: v_render,
    } = versions;

    // Plan every stage (and its key) before running any.
    let mut stages = Vec::new();
    let mut scene_files = Vec::new();
    let mut studio_path = None;
    let mut compress_keys = Vec::new();
    let mut resample_keys = BTreeMap::new();
    let selected = |name: &str| a.states.is_empty() || a.states.iter().any(|s| s == name);
    for (i, st) in description.states.iter().enumerate() {
        let dfmf = out.join(format!("{}.btf", st.name));
        // A state given as a finished DFMF file needs no stage.
        if st.dfmf.is_some() {
            let path = btf_merge::merge::state_path(&description, a.config, out, i);
            let meta = std::fs::metadata(&path).with_context(|| {
                format!(
                    "'{}': field `states[{i}].dfmf`: cannot read '{}'",
                    a.config.display(),
                    path.display()
                )
            })?;
            compress_keys.push(hash(&format!("given|{}|{}", s(&path), meta.len())));
            continue;
        }
        let (manifest, upstream) = match (&synthetic, &st.manifest) {
            (Some(cfg), _) => {
                let state = cfg
                    .synthetic
                    .states
                    .iter()
                    .find(|x| x.name == st.name)
                    .with_context(|| {
                        format!(
                            "'{}': state '{}' is not among synthetic.states",
                            a.config.display(),
                            st.name
                        )
                    })?;
                let key = hash(&format!(
                    "synth|v{v_synth}|{}|{}|{}|{}|{:?}",
                    toml::to_string(&cfg.synthetic.material)?,
                    toml::to_string(&cfg.synthetic.sample)?,
                    toml::to_string(&cfg.synthetic.capture)?,
                    toml::to_string(state)?,
                    cfg.synthetic.relief
                ));
                let capture = out.join("capture");
                let manifest = capture.join(&st.name).join("manifest.toml");
                if selected(&st.name) {
                    stages.push(Stage {
                        id: format!("synth.{}", st.name),
                        key: key.clone(),
                        args: vec![
                            "synth".into(),
                            s(a.config),
                            "--out".into(),
                            s(&capture),
                            "--state".into(),
                            st.name.clone(),
                        ],
                        outputs: vec![manifest.clone()],
                        deps: Vec::new(),
                    });
                }
                (manifest, key)
            }
            (None, Some(m)) => {
                let manifest = a.config.parent().unwrap_or(Path::new(".")).join(m);
                let key = capture_fingerprint(&manifest)?;
                (manifest, key)
            }
            (None, None) => bail!(
                "'{}': field `states[{i}].manifest`: state '{}' needs a capture manifest (or a \
                 `dfmf` file, or the config a [synthetic] section)",
                a.config.display(),
                st.name
            ),
        };
        let store = out.join(format!("{}.resampled", st.name));
        let rkey = hash(&format!(
            "resample|v{v_resample}|{upstream}|{}|{}|{}|{}|{:?}",
            settings.grid,
            settings.interpolation,
            settings.reciprocity,
            settings.quantity,
            settings.error_texels
        ));
        let mut args = vec![
            "resample".into(),
            s(&manifest),
            "--out".into(),
            s(&store),
            "--grid".into(),
            settings.grid.clone(),
            "--interpolation".into(),
            settings.interpolation.clone(),
            "--reciprocity".into(),
            settings.reciprocity.clone(),
            "--quantity".into(),
            settings.quantity.clone(),
        ];
        if let Some(b) = &budget {
            args.extend(["--memory-budget".into(), b.clone()]);
        }
        if let Some(n) = settings.error_texels {
            args.extend(["--error-texels".into(), n.to_string()]);
        }
        if let Some(dir) = &settings.scratch {
            let dir = a.config.parent().unwrap_or(Path::new(".")).join(dir);
            args.extend(["--scratch".into(), s(&dir)]);
        }
        if let Some(l) = &settings.scratch_limit {
            args.extend(["--scratch-limit".into(), l.clone()]);
        }
        if let Some(rows) = a.texel_rows {
            // One band of the (single) selected state: its resampling only.
            if selected(&st.name) {
                stages.push(band_stage(out, &st.name, &rkey, &args, rows));
            }
            continue;
        }
        // Bands resampled by earlier `--texels` runs stand in for the whole store when they
        // cover every row.
        let bands = if selected(&st.name) {
            complete_bands(out, &st.name, &rkey, &args)
        } else {
            Vec::new()
        };
        let stores: Vec<PathBuf> = if bands.is_empty() {
            if selected(&st.name) {
                stages.push(Stage {
                    id: format!("resample.{}", st.name),
                    key: rkey.clone(),
                    args,
                    outputs: vec![store.clone()],
                    deps: Vec::new(),
                });
            }
            vec![store]
        } else {
            let paths = bands.iter().map(|b| b.outputs[0].clone()).collect();
            stages.extend(bands);
            paths
        };
        resample_keys.insert(st.name.clone(), (rkey.clone(), stores.clone()));
        let n_inputs = stores.len();
        let mut args = vec!["compress".into()];
        args.extend(stores.iter().map(|p| s(p)));
        args.extend(["--out".into(), s(&dfmf)]);
        args.extend(compress_flags(&settings, None));
        let ckey = hash(&format!(
            "compress|v{v_compress}|{rkey}|{}",
            args[3 + n_inputs..].join(" ")
        ));
        if selected(&st.name) {
            stages.push(Stage {
                id: format!("compress.{}", st.name),
                key: ckey.clone(),
                args,
                outputs: vec![dfmf],
                deps: Vec::new(),
            });
        }
        compress_keys.push(ckey);
    }
    let material = out.join(format!("{}.material", description.name));
    let whole = a.states.is_empty();
    if whole {
        let mkey = hash(&format!(
            "merge|v{v_merge}|{:?}|{}|{}|{}",
            description.states,
            description
                .dominant_direction_deg
                .map_or("none".into(), |d| d.to_string()),
            description.symmetry().name(),
            compress_keys.join("|")
        ));
        stages.push(Stage {
            id: "merge".into(),
            key: mkey.clone(),
            args: vec![
                "merge".into(),
                s(a.config),
                "--inputs".into(),
                s(out),
                "--out".into(),
                s(&material),
            ],
            outputs: vec![material.clone()],
            deps: Vec::new(),
        });
        for st in &description.states {
            let png = out.join("previews").join(format!("{}.png", st.name));
            stages.push(Stage {
                id: format!("preview.{}", st.name),
                key: hash(&format!(
                    "preview|v{v_render}|{mkey}|{}|{}|{}",
                    st.name, settings.preview_view, settings.preview_light
                )),
                args: vec![
                    "decode".into(),
                    s(&material),
                    "--state".into(),
                    st.name.clone(),
                    "--view".into(),
                    settings.preview_view.clone(),
                    "--light".into(),
                    settings.preview_light.clone(),
                    "--interpolate".into(),
                    "--out".into(),
                    s(&png),
                ],
                outputs: vec![png],
                deps: Vec::new(),
            });
        }
        // Rendered previews: the plane scene without a stroke, with one along the dominant
        // direction and one across it (and, for a synthetic material, the same rendered from
        // the analytic model, for the error of the final image); the cushion and the sphere
        // under the studio environment map with brushed patterns; and an animation of the
        // cushion's strokes being painted. On a hardware GPU where there is one, else the CPU.
        let scenes = out.join("scenes");
        let studio = scenes.join("studio.exr");
        studio_path = Some(studio.clone());
        // (name, scene text, extra `btf render` flags, rendered from the truth too)
        let mut renders: Vec<(&str, String, Vec<String>, bool)> = Vec::new();
        for (name, stroke) in [
            ("render-initial", None),
            ("render-along", Some([[0.1, 0.5], [0.9, 0.5]])),
            ("render-across", Some([[0.5, 0.1], [0.5, 0.9]])),
        ] {
            let scene = preview_scene(&material, stroke)?;
            renders.push((name, scene, Vec::new(), synthetic.is_some()));
        }
        let cushion = include_str!("../../../configs/scenes/velvet-cushion.toml");
        let sphere = include_str!("../../../configs/scenes/velvet-sphere.toml");
        for (name, text, animate) in [
            ("render-cushion", cushion, None),
            ("render-sphere", sphere, None),
            ("stroke", cushion, Some(ANIMATION_FRAMES)),
        ] {
            let scene = default_scene(text, &material, &studio, animate.map(|_| ANIMATION_SIZE))?;
            let extra = animate.map_or_else(Vec::new, |n| vec!["--animate".into(), n.to_string()]);
            renders.push((name, scene, extra, false));
        }
        for (name, scene, extra, truth) in renders {
            let scene_path = scenes.join(format!("{name}.toml"));
            let png = out.join("previews").join(format!("{name}.png"));
            let mut args = vec![
                "render".into(),
                s(&scene_path),
                "--out".into(),
                s(&png),
                "--backend".into(),
                "auto".into(),
            ];
            args.extend(extra);
            let mut outputs = vec![png];
            if truth {
                args.extend(["--truth".into(), s(a.config)]);
                outputs.push(out.join("previews").join(format!("{name}-truth.png")));
            }
            scene_files.push((scene_path, scene.clone()));
            stages.push(Stage {
                id: format!("preview.{name}"),
                key: hash(&format!(
                    "render|v{v_render}|{mkey}|{scene}|studio {STUDIO_SIZE:?}|{}",
                    args.join(" ")
                )),
                args,
                outputs,
                deps: Vec::new(),
            });
        }
        // The sweep: error against run time over components, on the initial state's store.
        let initial = &description.states[description.initial()].name;
        if let Some((rkey, stores)) = resample_keys.get(initial) {
            for &k in &settings.sweep {
                let file = out.join("sweep").join(format!("{initial}-k{k}.btf"));
                let mut args = vec!["compress".into()];
                args.extend(stores.iter().map(|p| s(p)));
                args.extend(["--out".into(), s(&file)]);
                args.extend(compress_flags(&settings, Some(k)));
                let flags = args[3 + stores.len()..].join(" ");
                stages.push(Stage {
                    id: format!("sweep.k{k}"),
                    key: hash(&format!("sweep|v{v_compress}|{rkey}|{flags}")),
                    args,
                    outputs: vec![file],
                    deps: Vec::new(),
                });
            }
        }
    }
    Ok(Plan {
        description,
        settings,
        stages,
        scene_files,
        studio: studio_path,
        material,
        whole,
    })
}

/// The default scene (`configs/scenes/velvet-plane.toml`) pointed at `material`, with one
/// stroke (or none).
fn preview_scene(material: &Path, stroke: Option<[[f64; 2]; 2]>) -> Result<String> {
    let mut scene: toml::Table = include_str!("../../../configs/scenes/velvet-plane.toml")
        .parse()
        .context("the default scene parses")?;
    let absolute = std::path::absolute(material)?;
    scene.insert("material".into(), toml::Value::String(s(&absolute)));
    let strokes: Vec<toml::Value> = stroke
        .into_iter()
        .map(|pts| {
            let mut t = toml::Table::new();
            t.insert(
                "points".into(),
                toml::Value::Array(
                    pts.iter()
                        .map(|p| {
                            toml::Value::Array(p.iter().map(|&x| toml::Value::Float(x)).collect())
                        })
                        .collect(),
                ),
            );
            t.insert("radius".into(), toml::Value::Float(0.15));
            t.insert("softness".into(), toml::Value::Float(0.5));
            toml::Value::Table(t)
        })
        .collect();
    scene.insert("strokes".into(), toml::Value::Array(strokes));
    Ok(toml::to_string(&scene)?)
}

/// Pixels of the studio environment map the default scenes are lit by.
const STUDIO_SIZE: [usize; 2] = [512, 256];
/// Frames of the stroke animation (12 per second).
pub const ANIMATION_FRAMES: u32 = 24;
/// Pixels of the stroke animation.
pub const ANIMATION_SIZE: [u32; 2] = [400, 300];

/// A default scene (`configs/scenes/*.toml`) pointed at `material` and the studio map, at
/// another resolution if asked.
fn default_scene(
    text: &str,
    material: &Path,
    studio: &Path,
    resolution: Option<[u32; 2]>,
) -> Result<String> {
    let mut scene: toml::Table = text.parse().context("a default scene parses")?;
    scene.insert(
        "material".into(),
        toml::Value::String(s(&std::path::absolute(material)?)),
    );
    if let Some([w, h]) = resolution {
        scene.insert(
            "resolution".into(),
            toml::Value::Array(vec![
                toml::Value::Integer(w.into()),
                toml::Value::Integer(h.into()),
            ]),
        );
    }
    let studio = s(&std::path::absolute(studio)?);
    if let Some(toml::Value::Array(lights)) = scene.get_mut("lights") {
        for l in lights {
            if let Some(t) = l.as_table_mut()
                && t.get("kind").and_then(|k| k.as_str()) == Some("environment")
            {
                t.insert("path".into(), toml::Value::String(studio.clone()));
            }
        }
    }
    Ok(toml::to_string(&scene)?)
}

/// The compress flags for the settings, or for a sweep point of `k` Y components.
fn compress_flags(settings: &BuildSettings, sweep_k: Option<usize>) -> Vec<String> {
    let mut args = Vec::new();
    match (sweep_k, settings.max_rel_error) {
        (Some(k), _) => {
            args.extend([
                "--components".into(),
                format!("{k},{},{}", k.min(8), k.min(8)),
            ]);
        }
        (None, Some(e)) => args.extend(["--max-rel-error".into(), e.to_string()]),
        (None, None) => {
            let [y, u, v] = settings.components;
            args.extend(["--components".into(), format!("{y},{u},{v}")]);
        }
    }
    args.extend([
        "--method".into(),
        settings.method.clone(),
        "--power-iterations".into(),
        settings.power_iterations.to_string(),
        "--oversampling".into(),
        settings.oversampling.to_string(),
        "--seed".into(),
        settings.seed.to_string(),
    ]);
    match settings.error_texels {
        Some(n) => args.extend(["--error-texels".into(), n.to_string()]),
        // No subset asked for: every texel, as in the other stages (compress alone would
        // sample 1024).
        None => args.extend(["--verify".into(), "full".into()]),
    }
    args
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_build_setting_is_checked_when_the_config_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../configs/materials/velvet-default.toml"),
        )
        .unwrap();
        assert!(text.contains("\n[build]\n"));
        for (line, says) in [
            (
                "interpolation = \"aligend\"",
                "`build.interpolation`: 'aligend', expected one of",
            ),
            (
                "reciprocity = \"yes\"",
                "`build.reciprocity`: 'yes', expected on or off",
            ),
            ("quantity = \"lin\"", "`build.quantity`: 'lin'"),
            ("grid = \"ubo81\"", "`build.grid`: 'ubo81'"),
            ("method = \"svd\"", "`build.method`: 'svd'"),
            ("components = [50, 0, 8]", "`build.components`"),
            ("max_rel_error = 1.5", "`build.max_rel_error`"),
            ("sweep = [4, 0]", "`build.sweep`"),
            (
                "memory_budget = \"lots\"",
                "field `build.memory_budget` 'lots'",
            ),
            (
                "scratch_limit = \"12 parsecs\"",
                "field `build.scratch_limit`",
            ),
            ("preview_view = \"north\"", "field `build.preview_view`"),
        ] {
            let config = dir.path().join("m.toml");
            let key = line.split(" = ").next().unwrap();
            // The setting replaced where the config has it, else added to its [build] table.
            let edited: String = if text.lines().any(|l| l.starts_with(&format!("{key} = "))) {
                text.lines()
                    .map(|l| {
                        if l.starts_with(&format!("{key} = ")) {
                            line
                        } else {
                            l
                        }
                    })
                    .collect::<Vec<_>>()
                    .join("\n")
            } else {
                text.replacen("\n[build]\n", &format!("\n[build]\n{line}\n"), 1)
            };
            std::fs::write(&config, edited).unwrap();
            let out = dir.path().join("out");
            let args = BuildArgs {
                config: &config,
                out: &out,
                states: &[],
                texel_rows: None,
                memory_budget: None,
                force: false,
                jobs: None,
                parallel: None,
            };
            let e = format!("{:#}", plan(&args, Versions::CURRENT).err().expect(line));
            assert!(e.contains(says) && e.contains("m.toml"), "{line}: {e}");
            assert!(!out.exists());
        }
    }

    #[test]
    fn hash_changes_with_any_byte_and_is_stable() {
        assert_eq!(hash("abc"), hash("abc"));
        assert_ne!(hash("abc"), hash("abd"));
        assert_ne!(hash(""), hash(" "));
        assert_eq!(hash("").len(), 32);
    }

    #[test]
    fn bench_and_usage_lines_are_parsed() {
        let m = crate::bench_line::parse("x\nbench: a=1 b=two\nusage: cpu_seconds=0.5\n");
        assert_eq!(m["a"], "1");
        assert_eq!(m["b"], "two");
        assert_eq!(m["usage_cpu_seconds"], "0.5");
    }

    /// Plans the default config (with `edit` appended) into a scratch folder; returns the
    /// stage keys by id.
    fn keys(dir: &Path, edit: &str, versions: Versions) -> BTreeMap<String, String> {
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../configs/materials/velvet-default.toml"),
        )
        .unwrap();
        let config = dir.join("m.toml");
        std::fs::write(&config, format!("{text}\n{edit}")).unwrap();
        let out = dir.join("out");
        let args = BuildArgs {
            config: &config,
            out: &out,
            states: &[],
            texel_rows: None,
            memory_budget: None,
            force: false,
            jobs: None,
            parallel: None,
        };
        let plan = plan(&args, versions).unwrap();
        assert!(!out.exists(), "planning wrote to the output folder");
        assert!(plan.whole && plan.studio.is_some() && !plan.scene_files.is_empty());
        plan.keys().into_iter().collect()
    }

    /// The stages a change reruns: those whose key changed.
    fn changed(a: &BTreeMap<String, String>, b: &BTreeMap<String, String>) -> Vec<String> {
        assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
        a.iter()
            .filter(|(id, k)| b[*id] != **k)
            .map(|(id, _)| id.clone())
            .collect()
    }

    #[test]
    fn a_code_version_or_setting_reruns_its_stage_and_everything_downstream_only() {
        // One folder for every plan: paths are part of the keys.
        let dir = tempfile::tempdir().unwrap();
        let keys = |edit: &str, v: Versions| keys(dir.path(), edit, v);
        let v = Versions::CURRENT;
        let bump = |f: fn(&mut Versions)| {
            let mut b = v;
            f(&mut b);
            b
        };
        let base = keys("", v);
        assert_eq!(base, keys("", v), "planning is deterministic");
        let count =
            |ids: &[String], prefix: &str| ids.iter().filter(|i| i.starts_with(prefix)).count();
        // A new resampling algorithm: every resample, compress, merge and preview stage.
        let resample = changed(&base, &keys("", bump(|b| b.resample += 1)));
        assert_eq!(count(&resample, "synth."), 0, "{resample:?}");
        assert_eq!(count(&resample, "resample."), 3, "{resample:?}");
        assert_eq!(count(&resample, "compress."), 3, "{resample:?}");
        assert!(resample.contains(&"merge".to_owned()));
        assert!(count(&resample, "preview.") > 3, "{resample:?}");
        // Each stage's version reaches its own stage.
        for (bumped, prefix) in [
            (bump(|b| b.synth += 1), "synth."),
            (bump(|b| b.compress += 1), "compress."),
            (bump(|b| b.merge += 1), "merge"),
            (bump(|b| b.render += 1), "preview."),
        ] {
            let ids = changed(&base, &keys("", bumped));
            assert!(count(&ids, prefix) > 0, "{prefix}: {ids:?}");
            if prefix != "synth." {
                assert_eq!(count(&ids, "resample."), 0, "{prefix}: {ids:?}");
            }
        }
        // A new renderer reruns no stage before the previews.
        let render = changed(&base, &keys("", bump(|b| b.render += 1)));
        assert!(
            render.iter().all(|i| i.starts_with("preview.")),
            "{render:?}"
        );
        // The relief of the synthetic sample is part of the capture.
        let relief = changed(
            &base,
            &keys(
                "[synthetic.relief]\nshape = \"ridge\"\namplitude_mm = 1.0\nscale_mm = 3.0",
                v,
            ),
        );
        assert_eq!(count(&relief, "synth."), 3, "{relief:?}");
    }

    #[test]
    fn bands_from_two_splits_still_cover_the_rows() {
        // Sorted by start: an old split into 0..8 and 8..12 beside a new 0..5, 5..11, 11..16;
        // the old one is incomplete (no 12..16), the new one covers.
        let rows = [0..5, 0..8, 5..11, 8..12, 11..16];
        assert_eq!(covering_chain(&rows, 0, 16), Some(vec![0, 2, 4]));
        assert_eq!(covering_chain(&rows, 0, 12), Some(vec![1, 3]));
        assert_eq!(covering_chain(&rows[1..4], 0, 16), None);
    }

    #[test]
    fn default_settings_are_the_papers() {
        let s = BuildSettings::default();
        assert_eq!(s.components, [50, 8, 8]);
        // `btf compress --components` defaults to the same text the library's default is.
        assert_eq!(
            crate::dfmf_cmd::parse_components("50,8,8").unwrap(),
            btf_compress::DEFAULT_COMPONENTS
        );
        assert_eq!(s.method, "randomized");
        assert_eq!(s.grid, "ubo151");
    }
}
