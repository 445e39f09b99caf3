//! Planning: every stage of a build with its key, from the config and the arguments, before
//! anything runs (a pure function that writes nothing). A key hashes the part of the config
//! the stage is given (`inputs`), its command's settings, its code's `ALGORITHM_VERSION` and
//! the keys of the stages it reads (or the fingerprints of files no stage makes).

use super::settings::*;
use super::stage::*;
use anyhow::{Context, Result, bail};
use btf_merge::MaterialDescription;
use btf_synth::MaterialConfig;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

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
    /// Run only stages of these kinds (`synth`, `resample`, `compress`, `merge`, `preview`,
    /// `sweep`); every other planned stage must be up to date (one cluster job each).
    pub only: Option<&'a [String]>,
    /// Resampling's scratch folder, instead of the config's `scratch` (a resource: in no key).
    pub scratch: Option<&'a Path>,
    /// Plan these bands of texel rows per state as the states' resampling (the cluster jobs'
    /// view of the build: `--slurm`); `None` plans what the folder's records say.
    pub cluster_bands: Option<&'a BTreeMap<String, Vec<[u32; 2]>>>,
}

/// The kinds of stage `--stages` takes.
pub const STAGE_KINDS: [&str; 6] = ["synth", "resample", "compress", "merge", "preview", "sweep"];

/// A fingerprint of a real capture: its manifest's text and every image's size and mtime.
pub(crate) fn capture_fingerprint(manifest: &Path) -> Result<String> {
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
    // The device file's content, where the manifest names one.
    if let btf_capture::manifest::DeviceSource::File(name) = &m.device_source {
        let file = m.base_dir.join(name);
        text.push_str(&format!(
            "\ndevice:{}",
            super::inputs::file_fingerprint(&file)?
        ));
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

/// What each stage reads from: a state's resample its synth, its compress its resample, the
/// merge every compress, the sweep the initial state's resample, previews the merge. Also
/// puts the stages in the order the runner prefers among ready ones: every synthesis first,
/// then resampling, then compression (the longest chains start first, so that two slots stay
/// busy to the end), the rest as planned.
pub(crate) fn dependencies(stages: &mut [Stage], initial: &str) {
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

/// The resampling of texel rows `rows` of state `name` (`build --state NAME --texel-rows A..B`):
/// the whole state's resampling `whole` (its arguments, with the band's own `--out`, and
/// its inputs) and the band.
pub(crate) fn band_stage(out: &Path, name: &str, whole: &Resampling, [a, b]: [u32; 2]) -> Stage {
    let store = out.join(format!("{name}.rows-{a}-{b}.resampled"));
    let mut args = (whole.args)(&store);
    args.extend(setting_args([
        "--texel-rows".to_string(),
        format!("{a}..{b}"),
    ]));
    let inputs: Vec<&str> = whole.inputs.iter().map(String::as_str).collect();
    Stage::new(
        band_id(name, [a, b]),
        whole.version,
        &inputs,
        args,
        vec![store],
    )
}

/// The stage id of the resampling of texel rows `[a, b)` of state `name`.
pub(crate) fn band_id(name: &str, [a, b]: [u32; 2]) -> String {
    format!("resample.{name}.rows-{a}-{b}")
}

/// What every resampling of a state shares, whole or by bands: its code's version, its
/// inputs, and its arguments for an output store.
pub(crate) struct Resampling<'a> {
    pub(crate) version: u32,
    pub(crate) inputs: Vec<String>,
    pub(crate) args: &'a dyn Fn(&Path) -> Vec<Arg>,
}

/// The band stages of state `name` whose records are up to date for its resampling `whole`
/// and which together cover every row, in row order; empty when there are none or
/// they leave a gap. The bands' rows and the sample's height are read from the stores.
pub(crate) fn complete_bands(out: &Path, name: &str, whole: &Resampling) -> Vec<Stage> {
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
            let stage = band_stage(out, name, whole, [a.parse().ok()?, b.parse().ok()?]);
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
pub(crate) fn covering_chain(
    rows: &[std::ops::Range<u32>],
    from: u32,
    height: u32,
) -> Option<Vec<usize>> {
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
/// configs, the content of given DFMF and device files and, for real captures, the images'
/// sizes and times, and writes nothing.
pub struct Plan {
    /// The material description.
    pub description: MaterialDescription,
    /// The `[build]` settings.
    pub settings: BuildSettings,
    /// The stages, in planning order.
    pub(crate) stages: Vec<Stage>,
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
    pub(crate) fn keys(&self) -> Vec<(String, String)> {
        self.stages
            .iter()
            .map(|s| (s.id.clone(), s.key.clone()))
            .collect()
    }
}

/// Plans the build of `a` with the stage code `versions`: every stage's key is a hash of its
/// settings, of its code's version and of the keys of the stages it reads, so a change to
/// any of them reruns that stage and everything downstream, and nothing else.
pub fn plan(a: &BuildArgs, versions: Versions) -> Result<Plan> {
    let text = std::fs::read_to_string(a.config)
        .with_context(|| format!("cannot read '{}'", a.config.display()))?;
    let description = MaterialDescription::parse(&text, a.config)?;
    let settings = BuildSettings::from_table(description.build.as_ref(), a.config)?;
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
    if let Some(only) = a.only
        && let Some(k) = only.iter().find(|k| !STAGE_KINDS.contains(&k.as_str()))
    {
        bail!(
            "--stages: no stage kind '{k}' (the kinds: {})",
            STAGE_KINDS.join(", ")
        );
    }
    if a.texel_rows.is_some() && a.states.len() != 1 {
        bail!(
            "--texel-rows resamples a band of one state: give exactly one --state with it (got {})",
            a.states.len()
        );
    }
    let planner = Planner {
        a,
        out: a.out,
        description: &description,
        settings: &settings,
        synthetic: synthetic.as_ref(),
        budget: a
            .memory_budget
            .map(str::to_owned)
            .or(settings.memory_budget.clone()),
        versions,
    };
    // Plan every stage (and its key) before running any.
    let mut p = Planned::default();
    for (i, st) in description.states.iter().enumerate() {
        planner.state(i, st, &mut p)?;
    }
    let material = a.out.join(format!("{}.material", description.name));
    let whole = a.states.is_empty();
    if whole {
        planner.merge_and_previews(&material, &mut p)?;
        planner.sweep(&mut p);
    }
    Ok(Plan {
        stages: p.stages,
        scene_files: p.scene_files,
        studio: p.studio,
        description,
        settings,
        material,
        whole,
    })
}

/// What every part of a plan reads: the arguments, the config and the code's versions.
struct Planner<'a> {
    a: &'a BuildArgs<'a>,
    out: &'a Path,
    description: &'a MaterialDescription,
    settings: &'a BuildSettings,
    synthetic: Option<&'a MaterialConfig>,
    budget: Option<String>,
    versions: Versions,
}

/// What planning collects: the stages, the scene files the renders read, and the keys that
/// later stages hash in.
#[derive(Default)]
struct Planned {
    stages: Vec<Stage>,
    scene_files: Vec<(PathBuf, String)>,
    studio: Option<PathBuf>,
    /// Every state's compress key (or its given DFMF file's), in order: the merge's input.
    compress_keys: Vec<String>,
    /// Each resampled state's key and stores: the sweep's input.
    resample_keys: BTreeMap<String, (String, Vec<PathBuf>)>,
}

impl Planner<'_> {
    /// Whether `name`'s per-state stages are asked for (all, without `--state`).
    fn selected(&self, name: &str) -> bool {
        self.a.states.is_empty() || self.a.states.iter().any(|s| s == name)
    }

    /// State `i`'s stages: resample (or its bands) and compress, after its capture.
    fn state(
        &self,
        i: usize,
        st: &btf_merge::description::StateSpec,
        p: &mut Planned,
    ) -> Result<()> {
        let (a, out, description, settings, budget) = (
            self.a,
            self.out,
            self.description,
            self.settings,
            &self.budget,
        );
        let Versions {
            resample: v_resample,
            compress: v_compress,
            ..
        } = self.versions;
        let selected = |name: &str| self.selected(name);
        let dfmf = out.join(format!("{}.btf", st.name));
        // A state given as a finished DFMF file needs no stage.
        if st.dfmf.is_some() {
            let path = btf_merge::merge::state_path(description, a.config, out, i);
            // Keyed by its content (a file replaced by another of the same size is new).
            let fingerprint = super::inputs::file_fingerprint(&path)
                .with_context(|| format!("'{}': field `states[{i}].dfmf`", a.config.display()))?;
            p.compress_keys.push(fingerprint);
            return Ok(());
        }
        let (manifest, upstream) = self.capture_of(i, st, p)?;
        let store = out.join(format!("{}.resampled", st.name));
        let scratch = a.scratch.map(Path::to_owned).or_else(|| {
            settings
                .scratch
                .as_ref()
                .map(|dir| a.config.parent().unwrap_or(Path::new(".")).join(dir))
        });
        let resample_args = |store: &Path| {
            let mut args = vec![
                Arg::Setting("resample".into()),
                Arg::Path(manifest.clone()),
                Arg::Setting("--out".into()),
                Arg::Path(store.to_owned()),
            ];
            args.extend(setting_args([
                "--grid".to_string(),
                settings.grid.to_string(),
                "--interpolation".into(),
                settings.interpolation.to_string(),
                "--reciprocity".into(),
                settings.reciprocity.to_string(),
                "--quantity".into(),
                settings.quantity.to_string(),
                "--prior".into(),
                settings.prior.to_string(),
                "--selection".into(),
                settings.selection.to_string(),
                "--footprint".into(),
                settings.footprint.to_string(),
            ]));
            if let Some(n) = settings.error_texels {
                args.extend(setting_args(["--error-texels".into(), n.to_string()]));
            }
            if let Some(b) = &budget {
                args.extend([
                    Arg::Resource("--memory-budget".into()),
                    Arg::Resource(b.clone()),
                ]);
            }
            if let Some(dir) = &scratch {
                args.extend([Arg::Resource("--scratch".into()), Arg::Path(dir.clone())]);
            }
            if let Some(l) = &settings.scratch_limit {
                args.extend([
                    Arg::Resource("--scratch-limit".into()),
                    Arg::Resource(l.clone()),
                ]);
            }
            args
        };
        let resampling = Resampling {
            version: v_resample,
            inputs: vec![upstream],
            args: &resample_args,
        };
        let inputs: Vec<&str> = resampling.inputs.iter().map(String::as_str).collect();
        let whole = Stage::new(
            format!("resample.{}", st.name),
            v_resample,
            &inputs,
            resample_args(&store),
            vec![store.clone()],
        );
        // The key of the state's resampled data, whole or by bands: what compression reads.
        let rkey = whole.key.clone();
        if let Some(rows) = a.texel_rows {
            // One band of the (single) selected state: its resampling only.
            if selected(&st.name) {
                p.stages.push(band_stage(out, &st.name, &resampling, rows));
            }
            return Ok(());
        }
        // Bands resampled by earlier `--texel-rows` runs stand in for the whole store when they
        // cover every row.
        let bands = match a.cluster_bands.and_then(|b| b.get(&st.name)) {
            Some(rows) => rows
                .iter()
                .map(|&r| band_stage(out, &st.name, &resampling, r))
                .collect(),
            None if selected(&st.name) => complete_bands(out, &st.name, &resampling),
            None => Vec::new(),
        };
        let stores: Vec<PathBuf> = if bands.is_empty() {
            if selected(&st.name) {
                p.stages.push(whole);
            }
            vec![store]
        } else {
            let paths = bands.iter().map(|b| b.outputs[0].clone()).collect();
            if selected(&st.name) {
                p.stages.extend(bands);
            }
            paths
        };
        p.resample_keys
            .insert(st.name.clone(), (rkey.clone(), stores.clone()));
        let compress = Stage::new(
            format!("compress.{}", st.name),
            v_compress,
            &[&rkey],
            compress_args(&stores, &dfmf, compress_flags(settings, None)),
            vec![dfmf],
        );
        p.compress_keys.push(compress.key.clone());
        if selected(&st.name) {
            p.stages.push(compress);
        }
        Ok(())
    }

    /// State `i`'s capture manifest and the key of what made it: its synthesis stage (planned
    /// here) for a synthetic config, else the capture's fingerprint.
    fn capture_of(
        &self,
        i: usize,
        st: &btf_merge::description::StateSpec,
        p: &mut Planned,
    ) -> Result<(PathBuf, String)> {
        let (a, out, synthetic) = (self.a, self.out, self.synthetic);
        let v_synth = self.versions.synth;
        let selected = |name: &str| self.selected(name);
        Ok(match (&synthetic, &st.manifest) {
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
                // The synthesis is given its part of the config, and keyed by it.
                let input = super::inputs::synth(a.config, out, cfg, state)?;
                let capture = out.join("capture");
                let manifest = capture.join(&st.name).join("manifest.toml");
                let synth = Stage::given(
                    format!("synth.{}", st.name),
                    v_synth,
                    &[],
                    input.clone(),
                    vec![
                        Arg::Setting("synth".into()),
                        Arg::Path(input.file),
                        Arg::Setting("--out".into()),
                        Arg::Path(capture),
                        Arg::Setting("--state".into()),
                        Arg::Setting(st.name.clone()),
                    ],
                    vec![manifest.clone()],
                );
                let key = synth.key.clone();
                if selected(&st.name) {
                    p.stages.push(synth);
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
        })
    }

    /// The merge, each state's decoded preview and the rendered previews.
    fn merge_and_previews(&self, material: &Path, p: &mut Planned) -> Result<()> {
        let (a, out, description, settings) = (self.a, self.out, self.description, self.settings);
        let Versions {
            merge: v_merge,
            render: v_render,
            ..
        } = self.versions;
        let material = material.to_owned();
        let compress_keys = &p.compress_keys;
        // The merge is given its part of the config (name, description, states, dominant
        // direction, symmetry), and keyed by it and by every state's compression.
        let input = super::inputs::merge(a.config, out, description)?;
        let inputs: Vec<&str> = compress_keys.iter().map(String::as_str).collect();
        let merge = Stage::given(
            "merge".into(),
            v_merge,
            &inputs,
            input.clone(),
            vec![
                Arg::Setting("merge".into()),
                Arg::Path(input.file),
                Arg::Setting("--inputs".into()),
                Arg::Path(out.to_owned()),
                Arg::Setting("--out".into()),
                Arg::Path(material.clone()),
            ],
            vec![material.clone()],
        );
        let mkey = merge.key.clone();
        p.stages.push(merge);
        for st in &description.states {
            let png = out.join("previews").join(format!("{}.png", st.name));
            let mut args = vec![Arg::Setting("decode".into()), Arg::Path(material.clone())];
            args.extend(setting_args([
                "--state",
                &st.name,
                "--view",
                &settings.preview_view,
                "--light",
                &settings.preview_light,
                "--interpolate",
                "--out",
            ]));
            args.push(Arg::Path(png.clone()));
            p.stages.push(Stage::new(
                format!("preview.{}", st.name),
                v_render,
                &[&mkey],
                args,
                vec![png],
            ));
        }
        // Rendered previews: the plane scene without a stroke, with one along the dominant
        // direction and one across it (and, for a synthetic material, the same rendered from
        // the analytic model, for the error of the final image); the cushion and the sphere
        // under the studio environment map with brushed patterns, and the tiled plane with
        // curved and crossing strokes (with its truth), each with its continuity; and an
        // animation of the cushion's strokes being painted. On a hardware GPU where there is
        // one, else the CPU.
        let scenes = out.join("scenes");
        let studio = scenes.join("studio.exr");
        p.studio = Some(studio.clone());
        // (name, scene text, extra `btf render` flags, rendered from the truth too)
        let mut renders: Vec<(&str, String, Vec<String>, bool)> = Vec::new();
        for (name, stroke) in [
            ("render-initial", None),
            ("render-along", Some([[0.1, 0.5], [0.9, 0.5]])),
            ("render-across", Some([[0.5, 0.1], [0.5, 0.9]])),
        ] {
            let scene = preview_scene(&material, stroke)?;
            renders.push((name, scene, Vec::new(), self.synthetic.is_some()));
        }
        let cushion = include_str!("../../../configs/scenes/velvet-cushion.toml");
        let sphere = include_str!("../../../configs/scenes/velvet-sphere.toml");
        let strokes = include_str!("../../../configs/scenes/velvet-strokes.toml");
        // The brushed scenes also measure their continuity (one more render, unbrushed); the
        // plane with curved and crossing strokes is rendered from the truth too.
        for (name, text, animate, truth) in [
            ("render-cushion", cushion, None, false),
            ("render-sphere", sphere, None, false),
            ("render-strokes", strokes, None, self.synthetic.is_some()),
            ("stroke", cushion, Some(ANIMATION_FRAMES), false),
        ] {
            let scene = default_scene(text, &material, &studio, animate.map(|_| ANIMATION_SIZE))?;
            let extra = match animate {
                Some(n) => vec!["--animate".into(), n.to_string()],
                None => vec!["--continuity".into()],
            };
            renders.push((name, scene, extra, truth));
        }
        for (name, scene, extra, truth) in renders {
            let scene_path = scenes.join(format!("{name}.toml"));
            let png = out.join("previews").join(format!("{name}.png"));
            let mut args = vec![
                Arg::Setting("render".into()),
                Arg::Path(scene_path.clone()),
                Arg::Setting("--out".into()),
                Arg::Path(png.clone()),
            ];
            let backend = btf_render::Backend::default().to_string();
            args.extend(setting_args(["--backend", &backend]));
            args.extend(setting_args(extra));
            let mut outputs = vec![png];
            let id = format!("preview.{name}");
            let mut given = None;
            if let (true, Some(cfg)) = (truth, self.synthetic) {
                let input = super::inputs::truth(a.config, out, &id, cfg)?;
                args.extend([
                    Arg::Setting("--truth".into()),
                    Arg::Path(input.file.clone()),
                ]);
                outputs.push(out.join("previews").join(format!("{name}-truth.png")));
                given = Some(input);
            }
            // The scene file and the studio map are written by the build, not by a stage:
            // their content is among the inputs.
            let scene_text = hash(&scene);
            let studio_size = format!("studio {STUDIO_SIZE:?}");
            p.scene_files.push((scene_path, scene));
            let inputs = [mkey.as_str(), &scene_text, &studio_size];
            p.stages.push(match given {
                Some(input) => Stage::given(id, v_render, &inputs, input, args, outputs),
                None => Stage::new(id, v_render, &inputs, args, outputs),
            });
        }
        Ok(())
    }

    /// The sweep: error against run time over components, on the initial state's store.
    fn sweep(&self, p: &mut Planned) {
        let (out, description, settings) = (self.out, self.description, self.settings);
        let v_compress = self.versions.compress;
        // The sweep: error against run time over components, on the initial state's store.
        let initial = &description.states[description.initial()].name;
        if let Some((rkey, stores)) = p.resample_keys.get(initial) {
            for &k in &settings.sweep {
                let file = out.join("sweep").join(format!("{initial}-k{k}.btf"));
                p.stages.push(Stage::new(
                    format!("sweep.k{k}"),
                    v_compress,
                    &[rkey],
                    compress_args(stores, &file, compress_flags(settings, Some(k))),
                    vec![file],
                ));
            }
        }
    }
}

/// The default scene (`configs/scenes/velvet-plane.toml`) pointed at `material`, with one
/// stroke (or none).
pub(crate) fn preview_scene(material: &Path, stroke: Option<[[f64; 2]; 2]>) -> Result<String> {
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
pub(crate) const STUDIO_SIZE: [usize; 2] = [512, 256];
/// Frames of the stroke animation (12 per second).
pub const ANIMATION_FRAMES: u32 = 24;
/// Pixels of the stroke animation.
pub const ANIMATION_SIZE: [u32; 2] = [400, 300];

/// A default scene (`configs/scenes/*.toml`) pointed at `material` and the studio map, at
/// another resolution if asked.
pub(crate) fn default_scene(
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

/// `btf compress STORES... --out DFMF FLAGS...`.
pub(crate) fn compress_args(stores: &[PathBuf], dfmf: &Path, flags: Vec<String>) -> Vec<Arg> {
    let mut args = vec![Arg::Setting("compress".into())];
    args.extend(stores.iter().cloned().map(Arg::Path));
    args.extend([Arg::Setting("--out".into()), Arg::Path(dfmf.to_owned())]);
    args.extend(setting_args(flags));
    args
}

/// The compress flags for the settings, or for a sweep point of `k` Y components.
pub(crate) fn compress_flags(settings: &BuildSettings, sweep_k: Option<usize>) -> Vec<String> {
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
        settings.method.to_string(),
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
        None => args.extend(["--verify".into(), btf_compress::Verify::Full.to_string()]),
    }
    args
}
