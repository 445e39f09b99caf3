//! `btf build` (what `cargo xtask build-material` runs): the whole pipeline for one material
//! config, stage by stage, with caching, crash safety and a report.
//!
//! Stages: per state `synth` (synthetic configs only), `resample`, `compress`; then `merge`,
//! `preview` (each state's decoded texture), `sweep` (error against run time over component
//! counts on the initial state) and `report`. Each stage runs as a child process of this
//! binary (`btf <stage command>`), so a stage is exactly what a person could run by hand, its
//! memory is its own, and killing it kills nothing else.
//!
//! Caching: a stage's key hashes its input (the part of the config it is given, written to
//! `DIR/.build/inputs/<stage>.toml` and read by the stage instead of the config: `inputs`),
//! its settings and the keys of the stages it reads, so a change invalidates exactly the
//! stages downstream of it (component counts rerun compress, merge, preview, the report...). When a stage completes, `DIR/.build/<stage>.toml` records the
//! key, its outputs with their sizes and what the run cost. Before a stage runs, its record is
//! removed; every output is written to a temporary name and renamed when complete (all `btf`
//! commands do). A run killed at any point therefore leaves, per stage, either a complete
//! output with its record or no record, and the next run resumes at the first stage without
//! a valid record. Settings that cannot change an output (the memory budget: tiling never
//! changes a value) are not part of any key.

pub mod bench_line;
pub mod inputs;
mod plan;
pub mod plot;
mod report;
mod runner;
mod settings;
pub mod signals;
pub mod slurm;
mod stage;

pub use plan::{BuildArgs, Plan, Versions, plan};
pub use settings::BuildSettings;

use anyhow::{Context, Result};
use plan::*;
use runner::*;
use stage::*;
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::time::Instant;

/// Two stages at a time where there are two cores: no stage keeps both busy all the time
/// (EXR encoding, file reads and the SVD's small factorizations are serial), so a second one
/// fills the gaps (the default build: about 25 % less wall time on 2 cores).
fn default_parallel() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get().min(2))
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
    let _folder = folder_lock(out, whole && a.only.is_none())?;
    if let Some(studio) = &studio {
        create_dir(&out.join("scenes"))?;
        btf_render::envmap::write_studio(studio, STUDIO_SIZE[0], STUDIO_SIZE[1])
            .map_err(anyhow::Error::msg)?;
    }
    for (path, text) in &scene_files {
        btf_core::io::write_bytes_atomically(path, text.as_bytes())
            .with_context(|| format!("cannot write the scene '{}'", path.display()))?;
    }
    create_dir(&out.join("sweep"))?;
    create_dir(&out.join("previews"))?;
    dependencies(&mut stages, &description.states[description.initial()].name);
    if let Some(only) = a.only {
        stages = only_kinds(stages, only);
    }
    // The report shows the material: it is written by a run whose stages hold the merge
    // (`--stages synth` on a fresh folder makes no material to report on).
    let reports = whole && stages.iter().any(|st| st.id == "merge");
    let mut runner = Runner {
        out,
        force: a.force,
        jobs: a.jobs,
        tty: std::io::stderr().is_terminal(),
        ran: Vec::new(),
        records: BTreeMap::new(),
        total: stages.len() + usize::from(reports),
        done: 0,
        only: a.only.map(<[String]>::to_vec),
    };
    println!(
        "building '{}' from '{}' into '{}': {} stages",
        description.name,
        a.config.display(),
        out.display(),
        runner.total
    );
    let ids: Vec<String> = stages.iter().map(|st| st.id.clone()).collect();
    let parallel = a.parallel.unwrap_or_else(default_parallel);
    runner.run_all(stages, parallel)?;
    if whole && !reports {
        println!("{}", runner.ran_line(ids.len(), start));
        println!(
            "ran the stages of the kinds {:?}; a run whose stages include merge (or without \
             --stages) writes the material and the report",
            a.only.unwrap_or_default()
        );
        return Ok(());
    }
    if !whole {
        println!("{}", runner.ran_line(ids.len(), start));
        if let Some([r0, r1]) = a.texel_rows {
            println!(
                "resampled rows {r0}..{r1} of '{}' into {}; once every band is done, a run \
                 without --texel-rows compresses them together (and one without --state merges)",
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
    // The report is keyed like a stage, by what it shows that no stage's record holds (the
    // description, the settings) and every stage's key: a stage rerun or a new description
    // writes it again, and a build killed before it was written writes it on the rerun.
    let report_stage = Stage::new(
        "report".into(),
        0,
        &[
            &toml::to_string(&description).context("the description serializes")?,
            &toml::to_string(&settings).context("the settings serialize")?,
        ],
        runner
            .records
            .values()
            .map(|r| Arg::Setting(r.key.clone()))
            .collect(),
        vec![report.clone(), out.join("report.json")],
    );
    let report_fresh =
        runner.ran.is_empty() && !a.force && valid_record(out, &report_stage).is_some();
    if report_fresh {
        runner.line(&format!(
            "[{}/{}] {:<18} up to date",
            runner.done, runner.total, "report"
        ));
    } else {
        report::write(&report::Inputs {
            out,
            description: &description,
            settings: &settings,
            material: &material,
            records: &runner.records,
            order: &ids,
            elapsed: start.elapsed().as_secs_f64(),
            parallel,
        })?;
        write_record(out, "report", &record_of_outputs(&report_stage)?)?;
        runner.line(&format!(
            "[{}/{}] {:<18} written",
            runner.done, runner.total, "report"
        ));
    }
    if runner.ran.is_empty() && report_fresh {
        println!(
            "nothing to do: every stage is up to date ({:.1} s)",
            start.elapsed().as_secs_f64()
        );
    } else if runner.ran.is_empty() {
        // A build killed after its last stage, before the report's record was written.
        println!(
            "every stage is up to date; the report was missing or out of date and is written \
             again ({:.1} s)",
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

/// `create_dir_all`, its error naming the folder (a full disk at the start of a build used
/// to say only "No space left on device").
pub(crate) fn create_dir(dir: &std::path::Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create '{}'", dir.display()))
}

/// The lock of the whole output folder (`.build/build.lock`), held until the build ends:
/// exclusive for a build of everything (it writes every stage, the scenes and the report,
/// whatever config it was given), shared for one limited by `--state` or `--stages` (the
/// jobs of one build split across processes and hosts, which the stages' own locks keep
/// apart). So a build of everything never runs beside another build of the folder.
fn folder_lock(out: &std::path::Path, exclusive: bool) -> Result<std::fs::File> {
    let path = out.join(".build").join("build.lock");
    std::fs::create_dir_all(path.parent().unwrap_or(out))
        .with_context(|| format!("cannot create '{}'", out.join(".build").display()))?;
    let taken = if exclusive {
        btf_core::io::try_lock(&path)
    } else {
        btf_core::io::try_lock_shared(&path)
    };
    taken
        .with_context(|| format!("cannot open the lock '{}'", path.display()))?
        .with_context(|| {
            format!(
                "another build of '{}' is running (it holds '{}'): {}; wait for it to finish, \
                 or stop it",
                out.display(),
                path.display(),
                if exclusive {
                    "a build of every stage runs alone"
                } else {
                    "a build of every stage runs alone, and one is running now"
                }
            )
        })
}

/// The stages of the kinds `only` and every stage they read, directly or not (which must be
/// up to date: the runner refuses to run them); the others are left out.
fn only_kinds(stages: Vec<Stage>, only: &[String]) -> Vec<Stage> {
    let kind = |st: &Stage| st.id.split('.').next().unwrap_or("").to_owned();
    let mut keep: std::collections::BTreeSet<String> = stages
        .iter()
        .filter(|st| only.contains(&kind(st)))
        .map(|st| st.id.clone())
        .collect();
    loop {
        let more: Vec<String> = stages
            .iter()
            .filter(|st| keep.contains(&st.id))
            .flat_map(|st| st.deps.iter().cloned())
            .filter(|d| !keep.contains(d))
            .collect();
        if more.is_empty() {
            break;
        }
        keep.extend(more);
    }
    stages
        .into_iter()
        .filter(|st| keep.contains(&st.id))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::plan::*;
    use super::settings::BuildSettings;
    use super::stage::*;
    use super::*;
    use std::path::Path;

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
                "`build.reciprocity`: 'yes', expected one of on, off",
            ),
            (
                "quantity = \"lin\"",
                "`build.quantity`: 'lin', expected one of rho, fr",
            ),
            // A valid name in a combination the resampler refuses.
            (
                "quantity = \"log\"",
                "`build.quantity`: 'log': the fit prior",
            ),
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
            let args = whole_build(&config, &out);
            let e = format!("{:#}", plan(&args, Versions::CURRENT).err().expect(line));
            assert!(e.contains(says) && e.contains("m.toml"), "{line}: {e}");
            assert!(!out.exists());
        }
    }

    #[test]
    fn a_key_hashes_kind_version_inputs_and_settings_never_paths_or_resources() {
        let key = |id: &str, version: u32, inputs: &[&str], args: Vec<Arg>| {
            Stage::new(id.into(), version, inputs, args, Vec::new()).key
        };
        let args = |path: &str, budget: &str, grid: &[&str]| {
            let mut a = vec![
                Arg::Setting("resample".into()),
                Arg::Path(path.into()),
                Arg::Resource("--memory-budget".into()),
                Arg::Resource(budget.into()),
            ];
            a.extend(setting_args(grid));
            a
        };
        let base = key(
            "resample.along",
            1,
            &["capture"],
            args("/a/m.toml", "4GiB", &[]),
        );
        // Another folder or budget: the same key.
        assert_eq!(
            base,
            key(
                "resample.along",
                1,
                &["capture"],
                args("/b/m.toml", "1GiB", &[])
            )
        );
        // A new setting, another input, version or kind: another key.
        for other in [
            key(
                "resample.along",
                1,
                &["capture"],
                args("/a/m.toml", "4GiB", &["--grid", "x"]),
            ),
            key(
                "resample.along",
                1,
                &["capture2"],
                args("/a/m.toml", "4GiB", &[]),
            ),
            key(
                "resample.along",
                2,
                &["capture"],
                args("/a/m.toml", "4GiB", &[]),
            ),
            key(
                "compress.along",
                1,
                &["capture"],
                args("/a/m.toml", "4GiB", &[]),
            ),
        ] {
            assert_ne!(base, other);
        }
        // The command keeps every argument, in order.
        let st = Stage::new(
            "x".into(),
            1,
            &[],
            args("/a/m.toml", "4GiB", &[]),
            Vec::new(),
        );
        assert_eq!(
            st.args,
            ["resample", "/a/m.toml", "--memory-budget", "4GiB"]
        );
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

    /// The arguments of `btf build CONFIG --out OUT`, every state, defaults otherwise.
    fn whole_build<'a>(config: &'a Path, out: &'a Path) -> BuildArgs<'a> {
        BuildArgs {
            config,
            out,
            states: &[],
            texel_rows: None,
            memory_budget: None,
            force: false,
            jobs: None,
            parallel: None,
            only: None,
            scratch: None,
            cluster_bands: None,
        }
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
        let args = whole_build(&config, &out);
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

    /// Every stage's key in the whole build of `config` into `out`, by stage id.
    fn plan_keys(config: &Path, out: &Path) -> BTreeMap<String, String> {
        let args = whole_build(config, out);
        plan(&args, Versions::CURRENT)
            .unwrap()
            .keys()
            .into_iter()
            .collect()
    }

    /// A device file named by `synthetic.capture.device` is keyed by its content: one LED's
    /// intensity changed reruns every synthesis (it used to be keyed by its name only).
    #[test]
    fn a_device_files_content_is_in_the_synthesis_key() {
        let dir = tempfile::tempdir().unwrap();
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let device = std::fs::read_to_string(root.join("configs/devices/dome2.toml")).unwrap();
        let text = std::fs::read_to_string(root.join("configs/materials/velvet-default.toml"))
            .unwrap()
            .replace("device = \"dome2\"", "device = \"dev.toml\"");
        let config = dir.path().join("m.toml");
        std::fs::write(&config, text).unwrap();
        let out = dir.path().join("out");
        let keys = |device: &str| -> BTreeMap<String, String> {
            std::fs::write(dir.path().join("dev.toml"), device).unwrap();
            plan_keys(&config, &out)
        };
        let base = keys(&device);
        assert_eq!(base, keys(&device));
        let one_led = device.replacen(
            "intensity_rgb = [902500.0,",
            "intensity_rgb = [902501.0,",
            1,
        );
        assert_ne!(one_led, device);
        let ids = changed(&base, &keys(&one_led));
        let synth = ids.iter().filter(|i| i.starts_with("synth.")).count();
        assert_eq!(synth, 3, "{ids:?}");
    }

    /// A measured material's file is keyed by its content too: another file under the same
    /// name reruns the synthesis and every render of the truth.
    #[test]
    fn a_measured_materials_file_content_is_in_the_keys() {
        let dir = tempfile::tempdir().unwrap();
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let brdf = std::fs::read(root.join("testdata/measured-brdf/cardboard_rgb.bsdf")).unwrap();
        let text = std::fs::read_to_string(root.join("configs/materials/rgl-cardboard.toml"))
            .unwrap()
            .replace("../../testdata/measured-brdf/cardboard_rgb.bsdf", "m.bsdf");
        let config = dir.path().join("m.toml");
        std::fs::write(&config, text).unwrap();
        let out = dir.path().join("out");
        let keys = |bytes: &[u8]| -> BTreeMap<String, String> {
            std::fs::write(dir.path().join("m.bsdf"), bytes).unwrap();
            plan_keys(&config, &out)
        };
        let base = keys(&brdf);
        let white =
            std::fs::read(root.join("testdata/measured-brdf/acrylic_felt_white_rgb.bsdf")).unwrap();
        let ids = changed(&base, &keys(&white));
        for id in [
            "synth.measured",
            "resample.measured",
            "preview.render-initial",
        ] {
            assert!(ids.contains(&id.to_owned()), "{id}: {ids:?}");
        }
        // The truth a render is compared with reads the file by its absolute path (the
        // stage's config lies in `.build/inputs/`) and is keyed by its content.
        let cfg = btf_synth::MaterialConfig::load(&config).unwrap();
        let input = inputs::truth(&config, &out, "preview.render-initial", &cfg).unwrap();
        assert!(
            input
                .text
                .contains(&format!("{}", dir.path().join("m.bsdf").display()))
        );
        assert!(
            input.key.contains("file ") && !input.key.contains("m.bsdf"),
            "{}",
            input.key
        );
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
        assert_eq!(s.components, btf_compress::DEFAULT_COMPONENTS);
        assert_eq!(s.method.name(), "randomized");
        assert_eq!(s.grid.name(), "ubo151");
        assert_eq!(s.interpolation(), btf_resample::Interpolation::default());
    }
}
