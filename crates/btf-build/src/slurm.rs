//! `btf build --slurm [--submit]`: the build as SLURM jobs. The jobs are the build's own
//! stages, grouped as a lab's cluster runs them: per state one synthesis job (synthetic
//! configs), one array over every (state, band of texel rows) resampling, per state one
//! compression of its bands, and a final job that merges, renders the previews, runs the
//! sweep and writes the report. Each job runs `btf build ... --stages KIND` with the binary
//! that wrote it (an absolute path: no compile on a node), so it runs exactly its own stages,
//! finds every other stage it reads up to date (or says which job has not run), and writes
//! only its own outputs, records and logs into the shared folder.
//!
//! Sizing comes from the resampling plan (`btf_resample::plan_run`, planned here without the
//! images): by default the fewest bands whose jobs each read the images once within the
//! memory budget, `--mem` from the band's planned peak, and `--tmp` from its bucket file when
//! the config names no scratch folder (the jobs then put it on the node's local disk).

use super::plan::{BuildArgs, Plan, Versions, band_id, plan};
use super::stage::{Stage, s, valid_record};
use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

/// What `--slurm` adds to a build's arguments.
pub struct SlurmArgs<'a> {
    /// Bands of texel rows per state (`None`: from the plan).
    pub bands: Option<u32>,
    /// sbatch options for every job, separated by spaces.
    pub sbatch_args: &'a str,
    /// Submit the jobs that are not up to date.
    pub submit: bool,
}

/// One resampling band: its state, rows and planned needs.
#[derive(Clone, Debug)]
struct Band {
    state: String,
    rows: [u32; 2],
}

/// A state's resampling as the plan sees it, for the job sizes.
#[derive(Clone, Debug)]
struct StateSizing {
    name: String,
    images: usize,
    resolution: [u32; 2],
    rows: Vec<[u32; 2]>,
    /// Planned peak of the largest band, bytes.
    peak: u64,
    /// Its bucket file when it needs one, bytes (0: one read, no scratch).
    scratch: u64,
    /// Passes over the images of one band.
    passes: usize,
}

/// One job script: its file, what it is called in output, its array tasks (empty for a
/// plain job) and the stages each task (or the job) builds.
struct Job {
    name: String,
    script: PathBuf,
    /// Per array task, its label and stages; one entry for a plain job.
    tasks: Vec<(String, Vec<String>)>,
    array: bool,
    mem_mb: u64,
    tmp_mb: u64,
}

/// Writes the job scripts into `OUT/slurm/`, then prints the sbatch commands or, with
/// `--submit`, submits the jobs that are not up to date.
pub fn slurm(a: &BuildArgs, sl: &SlurmArgs) -> Result<()> {
    // Before anything is made: a folder that no script can name is refused as given.
    carried_by_sbatch(a.out)?;
    std::fs::create_dir_all(a.out)
        .with_context(|| format!("cannot create '{}'", a.out.display()))?;
    let out = std::fs::canonicalize(a.out)?;
    let config = std::fs::canonicalize(a.config)
        .with_context(|| format!("cannot read '{}'", a.config.display()))?;
    let exe = std::env::current_exe()
        .and_then(std::fs::canonicalize)
        .context("cannot find the btf binary")?;
    let cpus = a.jobs.unwrap_or(1).max(1);
    let args = BuildArgs {
        config: &config,
        out: &out,
        ..*a
    };
    let first = plan(&args, Versions::CURRENT)?;
    let budget_text = a
        .memory_budget
        .map(str::to_owned)
        .or(first.settings.memory_budget.clone())
        .unwrap_or_else(|| btf_resample::DEFAULT_MEMORY_BUDGET.to_string());
    let budget =
        btf_core::units::parse_size("memory budget", &budget_text).map_err(anyhow::Error::msg)?;
    let sizing = size_states(&args, &first, sl.bands, budget, cpus)?;
    let bands: BTreeMap<String, Vec<[u32; 2]>> = sizing
        .iter()
        .map(|st| (st.name.clone(), st.rows.clone()))
        .collect();
    let cluster = BuildArgs {
        cluster_bands: Some(&bands),
        ..args
    };
    let planned = plan(&cluster, Versions::CURRENT)?;
    let by_id: BTreeMap<&str, &Stage> = planned
        .stages
        .iter()
        .map(|st| (st.id.as_str(), st))
        .collect();
    let synthetic = by_id.keys().any(|id| id.starts_with("synth."));
    let dir = out.join("slurm");
    crate::create_dir(&dir.join("logs"))?;
    for path in [exe.as_path(), &config, &out].into_iter().chain(a.scratch) {
        carried_by_sbatch(path)?;
    }
    let user_args = sbatch_words(sl.sbatch_args)?;
    let user_args: Vec<&str> = user_args.iter().map(String::as_str).collect();
    let scratch_on_node = a.scratch.is_none() && first.settings.scratch.is_none();
    let name = &first.description.name;
    let budget_mb = mb(budget);
    let common = ScriptCommon {
        exe: &exe,
        config: &config,
        out: &out,
        cpus,
        user_args: &user_args,
        memory_budget: a.memory_budget,
        scratch: a.scratch,
    };

    let ctx = Jobs {
        common,
        dir: &dir,
        name,
        budget_mb,
        scratch_on_node,
        sizing: &sizing,
        by_id: &by_id,
        synthetic,
    };
    let (jobs, all_bands) = ctx.write(&planned)?;
    write_submit_script(&dir, &jobs, &all_bands)?;

    print_sizes(&dir, name, cpus, &budget_text, &sizing, &jobs);
    let needed = needed_tasks(&out, &jobs, &by_id);
    if needed.iter().all(Vec::is_empty) {
        println!("nothing to submit: every stage is up to date");
        return Ok(());
    }
    if sl.submit {
        submit(&dir, &jobs, &needed, &all_bands)
    } else {
        println!(
            "to submit what is not up to date (or run {} for all of it):",
            s(&dir.join("submit.sh"))
        );
        let mut ids = BTreeMap::new();
        for (j, tasks) in jobs.iter().zip(&needed) {
            if tasks.is_empty() {
                continue;
            }
            let deps = dependencies(j, &jobs, &needed, &all_bands, &|k| {
                ids.get(&k).cloned().unwrap_or_default()
            });
            println!("  {}", sbatch_line(j, tasks, &deps, true).join(" "));
            ids.insert(j.name.clone(), format!("${{{}}}", var_name(&j.name)));
        }
        println!(
            "then: btf build {} --out {} --slurm --submit does the same",
            s(&config),
            s(&out)
        );
        Ok(())
    }
}

/// The sizes of every state's resampling jobs, from its plan without the images.
fn size_states(
    a: &BuildArgs,
    first: &Plan,
    bands: Option<u32>,
    budget: u64,
    cpus: usize,
) -> Result<Vec<StateSizing>> {
    let synthetic = match first.description.synthetic {
        Some(_) => {
            let text = std::fs::read_to_string(a.config)?;
            let cfg = btf_synth::MaterialConfig::parse(&text, a.config)?;
            Some(btf_synth::simulate::Plan::new(&cfg, a.config)?)
        }
        None => None,
    };
    let grid = first.settings.grid.grid();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cpus)
        .build()
        .context("cannot start the planning threads")?;
    let mut sizing = Vec::new();
    for st in &first.description.states {
        if st.dfmf.is_some() {
            continue;
        }
        let manifest = match (&synthetic, &st.manifest) {
            (Some(sp), _) => {
                let Some(i) = sp.material.states.iter().position(|x| x.name == st.name) else {
                    bail!(
                        "'{}': state '{}' is not among synthetic.states",
                        a.config.display(),
                        st.name
                    );
                };
                sp.manifest(i, &a.out.join("capture").join(&st.name))
            }
            (None, Some(m)) => {
                let path = a.config.parent().unwrap_or(Path::new(".")).join(m);
                btf_capture::Manifest::load(&path)?
            }
            (None, None) => bail!("state '{}' has no capture", st.name),
        };
        let [w, h] = manifest.sample.resolution;
        let mut opts = btf_resample::Options::new(grid.clone(), budget);
        opts.skip_missing = true;
        let store = a.out.join(format!("{}.resampled", st.name));
        let whole = pool.install(|| btf_resample::plan_run(&manifest, &store, &opts))?;
        let n_texels = whole.texels.len().max(1);
        let tiled_tile = n_texels.div_ceil(whole.tiled_tiles.max(1));
        let rows_per_band = match bands {
            Some(n) => h.div_ceil(n.clamp(1, h)),
            None => (tiled_tile / w as usize).max(1) as u32,
        };
        let rows: Vec<[u32; 2]> = (0..h.div_ceil(rows_per_band))
            .map(|k| [k * rows_per_band, ((k + 1) * rows_per_band).min(h)])
            .collect();
        opts.texel_rows = Some(rows[0]);
        let band = pool.install(|| btf_resample::plan_run(&manifest, &store, &opts))?;
        sizing.push(StateSizing {
            name: st.name.clone(),
            images: manifest.n_images(),
            resolution: [w, h],
            rows,
            peak: band.peak_bytes,
            scratch: band.scratch_bytes(),
            passes: band.passes(),
        });
    }
    Ok(sizing)
}

/// What every script shares.
struct ScriptCommon<'a> {
    exe: &'a Path,
    config: &'a Path,
    out: &'a Path,
    cpus: usize,
    user_args: &'a [&'a str],
    memory_budget: Option<&'a str>,
    scratch: Option<&'a Path>,
}

impl ScriptCommon<'_> {
    /// The `#SBATCH` lines of a job.
    fn header(
        &self,
        job_name: &str,
        dir: &Path,
        log: &str,
        mem_mb: u64,
        tmp_mb: u64,
        array: Option<usize>,
    ) -> String {
        let mut t = String::from("#!/bin/bash\n");
        let _ = writeln!(t, "#SBATCH --job-name={job_name}");
        if let Some(n) = array {
            let _ = writeln!(t, "#SBATCH --array=0-{}", n.max(1) - 1);
        }
        // Double-quoted for sbatch, which splits `#SBATCH` values at white space (the path
        // holds no quote, `%` or line break: `carried_by_sbatch`).
        let _ = writeln!(
            t,
            "#SBATCH --output=\"{}\"",
            s(&dir.join("logs").join(format!("{log}.out")))
        );
        let _ = writeln!(t, "#SBATCH --cpus-per-task={}", self.cpus);
        let _ = writeln!(t, "#SBATCH --mem={mem_mb}M");
        if tmp_mb > 0 {
            let _ = writeln!(t, "#SBATCH --tmp={tmp_mb}M");
        }
        for a in self.user_args {
            let _ = writeln!(t, "#SBATCH {a}");
        }
        t
    }

    /// `btf --jobs N build CONFIG --out OUT` and the options every job passes on.
    fn build_command(&self, scratch_on_node: bool) -> String {
        let mut c = format!(
            "{} --jobs \"${{SLURM_CPUS_PER_TASK:-{}}}\" build {} --out {}",
            shell_word(&s(self.exe)),
            self.cpus,
            shell_word(&s(self.config)),
            shell_word(&s(self.out))
        );
        if let Some(b) = self.memory_budget {
            let _ = write!(c, " --memory-budget {}", shell_word(b));
        }
        if let Some(d) = self.scratch {
            let _ = write!(c, " --scratch {}", shell_word(&s(d)));
        } else if scratch_on_node {
            c.push_str(" --scratch \"$SCRATCH\"");
        }
        c
    }

    fn array_body(
        &self,
        kind: &str,
        tasks: &[String],
        read: &str,
        what: &str,
        args: &str,
        scratch_on_node: bool,
    ) -> String {
        let mut t = String::from("set -euo pipefail\n");
        let _ = writeln!(t, "TASKS=(");
        for task in tasks {
            let _ = writeln!(t, "  {}", shell_word(task));
        }
        let _ = writeln!(t, ")");
        let _ = writeln!(t, "TASK=\"${{TASKS[$SLURM_ARRAY_TASK_ID]}}\"");
        let _ = writeln!(t, "{read}");
        let _ = writeln!(
            t,
            "echo \"btf job {kind}[$SLURM_ARRAY_TASK_ID]: {what} (SLURM job ${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}} on $(hostname))\""
        );
        if scratch_on_node {
            let _ = writeln!(t, "SCRATCH=\"${{SLURM_TMPDIR:-${{TMPDIR:-/tmp}}}}\"");
        }
        let _ = writeln!(t, "exec {} {args}", self.build_command(scratch_on_node));
        t
    }

    fn plain_body(&self, what: &str, args: &str) -> String {
        let mut t = String::from("set -euo pipefail\n");
        let _ = writeln!(
            t,
            "echo \"btf job: {what} (SLURM job $SLURM_JOB_ID on $(hostname))\""
        );
        let _ = writeln!(t, "exec {} {args}", self.build_command(false));
        t
    }
}

/// Refuses a path that a job script cannot carry: a line break ends a `#SBATCH` line and
/// would make the rest of the path a line of the script; `"` and `\\` end or escape
/// sbatch's quoting; `%` starts one of sbatch's file-name patterns (`%j`, `%x`).
fn carried_by_sbatch(path: &Path) -> Result<()> {
    let text = path.to_string_lossy();
    if let Some(c) = text
        .chars()
        .find(|c| c.is_control() || matches!(c, '"' | '\\' | '%'))
    {
        anyhow::bail!(
            "'{}': a path with {} cannot go into a SLURM job script (sbatch reads `#SBATCH` \
             lines one by one, splits their values at white space and expands `%` \
             patterns); choose a folder whose path has none",
            text.escape_debug(),
            match c {
                '%' => "'%'".to_string(),
                '"' => "a double quote".to_string(),
                '\\' => "a backslash".to_string(),
                c => format!("the control character {:?}", c),
            }
        );
    }
    Ok(())
}

/// `--sbatch-args` as words, split as a shell splits them (`--comment="a b"` is one word),
/// each written back quoted for sbatch where it holds white space.
fn sbatch_words(args: &str) -> Result<Vec<String>> {
    let words = shlex::split(args).with_context(|| {
        format!(
            "--sbatch-args '{args}': unbalanced quotes (expected options as a shell writes them)"
        )
    })?;
    words
        .into_iter()
        .map(|w| {
            if w.chars().any(|c| c.is_control() || c == '"') {
                anyhow::bail!(
                    "--sbatch-args: '{}' holds a line break or a double quote, which a \
                     `#SBATCH` line cannot carry",
                    w.escape_debug()
                );
            }
            Ok(if !w.contains(char::is_whitespace) {
                w
            } else if let Some((key, value)) = w.split_once('=') {
                format!("{key}=\"{value}\"")
            } else {
                format!("\"{w}\"")
            })
        })
        .collect()
}

fn write_script(path: &Path, header: &str, body: &str) -> Result<()> {
    btf_core::io::write_bytes_atomically(path, format!("{header}{body}").as_bytes())
        .with_context(|| format!("cannot write '{}'", path.display()))?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(
        path,
        std::fs::Permissions::from_mode(btf_core::io::output_mode(0o777)),
    )?;
    Ok(())
}

/// `text` as one shell word (single-quoted unless it needs no quotes).
fn shell_word(text: &str) -> String {
    if !text.is_empty()
        && text
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@%".contains(c))
    {
        text.to_owned()
    } else {
        format!("'{}'", text.replace('\'', "'\\''"))
    }
}

/// Per job, the indices of its tasks that are not up to date (a task is when every stage it
/// builds has a valid record; the final job also needs the report).
fn needed_tasks(out: &Path, jobs: &[Job], by_id: &BTreeMap<&str, &Stage>) -> Vec<Vec<usize>> {
    jobs.iter()
        .map(|j| {
            j.tasks
                .iter()
                .enumerate()
                .filter(|(_, (_, ids))| {
                    let stale = ids.iter().any(|id| {
                        by_id
                            .get(id.as_str())
                            .is_none_or(|st| valid_record(out, st).is_none())
                    });
                    stale || (j.name == "finish" && !out.join("report.md").exists())
                })
                .map(|(i, _)| i)
                .collect()
        })
        .collect()
}

/// The `--dependency` of job `j` on the jobs submitted with it: the resampling on the
/// synthesis, a state's compression on its own band tasks, the final job on every
/// compression. `id` gives a submitted job's id (empty when it was not submitted).
fn dependencies(
    j: &Job,
    jobs: &[Job],
    needed: &[Vec<usize>],
    bands: &[Band],
    id: &dyn Fn(String) -> String,
) -> Vec<String> {
    let submitted = |name: &str| {
        jobs.iter()
            .zip(needed)
            .find(|(k, _)| k.name == name)
            .map_or(&[][..], |(_, n)| n.as_slice())
    };
    if j.name == "resample" {
        return (!submitted("synth").is_empty())
            .then(|| id("synth".into()))
            .into_iter()
            .collect();
    }
    if let Some(state) = j.name.strip_prefix("compress-") {
        let r = id("resample".into());
        return submitted("resample")
            .iter()
            .filter(|&&t| bands[t].state == state)
            .map(|t| format!("{r}_{t}"))
            .collect();
    }
    if j.name == "finish" {
        return jobs
            .iter()
            .zip(needed)
            .filter(|(k, n)| k.name.starts_with("compress-") && !n.is_empty())
            .map(|(k, _)| id(k.name.clone()))
            .collect();
    }
    Vec::new()
}

/// The sbatch command of job `j` for its `tasks`, after `deps`.
fn sbatch_line(j: &Job, tasks: &[usize], deps: &[String], shell: bool) -> Vec<String> {
    let mut c = vec!["sbatch".to_string(), "--parsable".to_string()];
    if j.array && tasks.len() < j.tasks.len() {
        c.push(format!(
            "--array={}",
            tasks
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(",")
        ));
    }
    if !deps.is_empty() {
        c.push(format!("--dependency=afterok:{}", deps.join(":")));
    }
    c.push(if shell {
        shell_word(&s(&j.script))
    } else {
        s(&j.script)
    });
    c
}

fn var_name(job: &str) -> String {
    job.to_uppercase()
        .replace(|c: char| !c.is_ascii_alphanumeric(), "_")
}

/// `OUT/slurm/submit.sh`: every job, by hand, in order with its dependencies.
fn write_submit_script(dir: &Path, jobs: &[Job], bands: &[Band]) -> Result<()> {
    let all: Vec<Vec<usize>> = jobs.iter().map(|j| (0..j.tasks.len()).collect()).collect();
    let mut t = String::from(
        "#!/bin/bash\n# Submits every job of the build (`btf build ... --slurm --submit` submits only what is not up to date).\nset -euo pipefail\n",
    );
    for j in jobs {
        let deps = dependencies(j, jobs, &all, bands, &|k| format!("${{{}}}", var_name(&k)));
        let full = sbatch_line(j, &(0..j.tasks.len()).collect::<Vec<_>>(), &deps, true);
        let _ = writeln!(
            t,
            "{}=$({} | cut -d';' -f1)",
            var_name(&j.name),
            full.join(" ")
        );
        let _ = writeln!(t, "echo \"{}: job ${}\"", j.name, var_name(&j.name));
    }
    write_script(&dir.join("submit.sh"), "", &t)
}

/// Submits the jobs' `needed` tasks in order with afterok dependencies, and prints their ids.
fn submit(dir: &Path, jobs: &[Job], needed: &[Vec<usize>], bands: &[Band]) -> Result<()> {
    let submitted_path = dir.join("submitted.txt");
    if let Ok(text) = std::fs::read_to_string(&submitted_path) {
        let ids: Vec<&str> = text.split_whitespace().collect();
        if !ids.is_empty() {
            let q = Command::new("squeue")
                .args(["-h", "-o", "%i", "-j", &ids.join(",")])
                .output();
            if let Ok(q) = q {
                let queued = String::from_utf8_lossy(&q.stdout);
                let queued: Vec<&str> = queued.split_whitespace().collect();
                if q.status.success() && !queued.is_empty() {
                    bail!(
                        "jobs of the last submission are still queued or running ({}): wait for \
                         them (squeue -j {}) or cancel them (scancel {}), then submit again",
                        queued.join(" "),
                        ids.join(","),
                        ids.join(" ")
                    );
                }
            }
        }
    }
    let mut ids: BTreeMap<String, String> = BTreeMap::new();
    let mut order = Vec::new();
    for (j, tasks) in jobs.iter().zip(needed) {
        if tasks.is_empty() {
            continue;
        }
        let deps = dependencies(j, jobs, needed, bands, &|k| {
            ids.get(&k).cloned().unwrap_or_default()
        });
        let line = sbatch_line(j, tasks, &deps, false);
        let o = Command::new(&line[0])
            .args(&line[1..])
            .output()
            .context("cannot run sbatch: is SLURM's client installed and SLURM_CONF set?")?;
        if !o.status.success() {
            bail!(
                "sbatch refused job {} ({}): {}",
                j.name,
                s(&j.script),
                String::from_utf8_lossy(&o.stderr).trim()
            );
        }
        let id = String::from_utf8_lossy(&o.stdout)
            .trim()
            .split(';')
            .next()
            .unwrap_or("")
            .to_owned();
        if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
            bail!(
                "sbatch printed no job id for {}: '{}'",
                j.name,
                String::from_utf8_lossy(&o.stdout).trim()
            );
        }
        let what = if j.array {
            format!(
                "{} of {} tasks: {}",
                tasks.len(),
                j.tasks.len(),
                tasks
                    .iter()
                    .map(|&t| j.tasks[t].0.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        } else {
            j.tasks[0].0.clone()
        };
        println!(
            "submitted {:<18} job {id}{} ({what})",
            j.name,
            if deps.is_empty() {
                String::new()
            } else {
                format!(" after {}", deps.join(","))
            }
        );
        ids.insert(j.name.clone(), id.clone());
        order.push(id);
    }
    btf_core::io::write_bytes_atomically(&submitted_path, order.join(" ").as_bytes())
        .with_context(|| format!("cannot write '{}'", submitted_path.display()))?;
    let list = order.join(",");
    println!("watch: squeue -j {list}");
    println!(
        "after: sacct -j {list} --format=JobID,JobName%30,State,Elapsed,MaxRSS (with accounting); logs in {}",
        s(&dir.join("logs"))
    );
    Ok(())
}

/// What writing the job scripts needs.
struct Jobs<'a> {
    common: ScriptCommon<'a>,
    dir: &'a Path,
    name: &'a str,
    budget_mb: u64,
    scratch_on_node: bool,
    sizing: &'a [StateSizing],
    by_id: &'a BTreeMap<&'a str, &'a Stage>,
    synthetic: bool,
}

impl Jobs<'_> {
    /// The synthesis array: one task per state.
    fn synth_job(&self) -> Result<Job> {
        let (common, dir, name, budget_mb) = (&self.common, self.dir, self.name, self.budget_mb);
        let states: Vec<String> = self
            .sizing
            .iter()
            .map(|st| st.name.clone())
            .filter(|n| self.by_id.contains_key(format!("synth.{n}").as_str()))
            .collect();
        let script = dir.join("synth.sbatch");
        let body = common.array_body(
            "synth",
            &states,
            "read -r STATE <<< \"$TASK\"",
            "synthesis of state $STATE",
            "--state \"$STATE\" --stages synth",
            false,
        );
        write_script(
            &script,
            &common.header(
                &format!("{name}-synth"),
                dir,
                "synth-%a",
                budget_mb,
                0,
                Some(states.len()),
            ),
            &body,
        )?;
        Ok(Job {
            name: "synth".into(),
            script,
            tasks: states
                .iter()
                .map(|n| (n.clone(), vec![format!("synth.{n}")]))
                .collect(),
            array: true,
            mem_mb: budget_mb,
            tmp_mb: 0,
        })
    }

    /// Writes every job's script; the jobs in submission order, and every band.
    fn write(&self, planned: &Plan) -> Result<(Vec<Job>, Vec<Band>)> {
        let Jobs {
            common,
            dir,
            name,
            budget_mb,
            scratch_on_node,
            sizing,
            by_id,
            synthetic,
        } = self;
        let (dir, name, budget_mb, scratch_on_node, synthetic) =
            (*dir, *name, *budget_mb, *scratch_on_node, *synthetic);
        let mut jobs = Vec::new();
        if synthetic {
            jobs.push(self.synth_job()?);
        }
        let all_bands: Vec<Band> = sizing
            .iter()
            .flat_map(|st| {
                st.rows.iter().map(|&rows| Band {
                    state: st.name.clone(),
                    rows,
                })
            })
            .collect();
        if !all_bands.is_empty() {
            let peak = sizing.iter().map(|st| st.peak).max().unwrap_or(0);
            let scratch = sizing.iter().map(|st| st.scratch).max().unwrap_or(0);
            let tmp_mb = if scratch_on_node && scratch > 0 {
                mb(scratch)
            } else {
                0
            };
            let script = dir.join("resample.sbatch");
            let tasks: Vec<String> = all_bands
                .iter()
                .map(|b| format!("{} {} {}", b.state, b.rows[0], b.rows[1]))
                .collect();
            let body = common.array_body(
                "resample",
                &tasks,
                "read -r STATE START END <<< \"$TASK\"",
                "resampling of state $STATE, texel rows $START..$END",
                "--state \"$STATE\" --texel-rows \"$START..$END\" --stages resample",
                scratch_on_node,
            );
            let mem_mb = mb(peak).max(1);
            write_script(
                &script,
                &common.header(
                    &format!("{name}-resample"),
                    dir,
                    "resample-%a",
                    mem_mb,
                    tmp_mb,
                    Some(tasks.len()),
                ),
                &body,
            )?;
            jobs.push(Job {
                name: "resample".into(),
                script,
                tasks: all_bands
                    .iter()
                    .map(|b| {
                        (
                            format!("{} rows {}..{}", b.state, b.rows[0], b.rows[1]),
                            vec![band_id(&b.state, b.rows)],
                        )
                    })
                    .collect(),
                array: true,
                mem_mb,
                tmp_mb,
            });
        }
        for st in sizing.iter() {
            let id = format!("compress.{}", st.name);
            if !by_id.contains_key(id.as_str()) {
                continue;
            }
            let script = dir.join(format!("compress-{}.sbatch", st.name));
            let body = common.plain_body(
                &format!("compression of state {}", st.name),
                &format!("--state {} --stages compress", shell_word(&st.name)),
            );
            write_script(
                &script,
                &common.header(
                    &format!("{name}-compress-{}", st.name),
                    dir,
                    &format!("compress-{}", st.name),
                    budget_mb,
                    0,
                    None,
                ),
                &body,
            )?;
            jobs.push(Job {
                name: format!("compress-{}", st.name),
                script,
                tasks: vec![(st.name.clone(), vec![id])],
                array: false,
                mem_mb: budget_mb,
                tmp_mb: 0,
            });
        }
        let finish_stages: Vec<String> = planned
            .stages
            .iter()
            .map(|st| st.id.clone())
            .filter(|id| {
                ["merge", "preview", "sweep"].contains(&id.split('.').next().unwrap_or(""))
            })
            .collect();
        let script = dir.join("finish.sbatch");
        let body = common.plain_body(
            "merge, previews, sweep and report",
            "--stages merge,preview,sweep",
        );
        write_script(
            &script,
            &common.header(&format!("{name}-finish"), dir, "finish", budget_mb, 0, None),
            &body,
        )?;
        jobs.push(Job {
            name: "finish".into(),
            script,
            tasks: vec![("finish".into(), finish_stages)],
            array: false,
            mem_mb: budget_mb,
            tmp_mb: 0,
        });
        Ok((jobs, all_bands))
    }
}

/// Prints each state's bands and each job's size.
fn print_sizes(
    dir: &Path,
    name: &str,
    cpus: usize,
    budget_text: &str,
    sizing: &[StateSizing],
    jobs: &[Job],
) {
    println!(
        "SLURM jobs for '{name}' in {} ({} per job, memory budget {budget_text}):",
        dir.display(),
        if cpus == 1 {
            "1 CPU".to_string()
        } else {
            format!("{cpus} CPUs")
        }
    );
    for st in sizing.iter() {
        println!(
            "  state {}: {} images, {} x {} texels, {} bands of {} rows: planned peak {} MiB{} per band",
            st.name,
            st.images,
            st.resolution[0],
            st.resolution[1],
            st.rows.len(),
            st.rows.first().map_or(0, |r| r[1] - r[0]),
            mb(st.peak),
            if st.scratch > 0 {
                format!(
                    ", bucket file {} MiB, {} reads of the images",
                    mb(st.scratch),
                    st.passes
                )
            } else {
                ", one read of the images".into()
            }
        );
    }
    for j in jobs.iter() {
        println!(
            "  {:<22} {} --mem={}M{}  {}",
            j.name,
            if j.array {
                format!("{} tasks,", j.tasks.len())
            } else {
                "1 job,   ".into()
            },
            j.mem_mb,
            if j.tmp_mb > 0 {
                format!(" --tmp={}M", j.tmp_mb)
            } else {
                String::new()
            },
            s(&j.script)
        );
    }
}

/// Bytes as MiB, rounded up (what `--mem` and `--tmp` take).
fn mb(bytes: u64) -> u64 {
    bytes.div_ceil(1 << 20)
}
