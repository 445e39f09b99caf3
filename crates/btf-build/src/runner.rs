//! Running the planned stages: each as a child process of this binary, two at a time by
//! default as soon as their inputs are done, with its log, its record, and the cleanup of
//! what a killed earlier run left.

use super::stage::*;
use anyhow::{Context, Result, bail};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

pub(crate) struct Runner<'a> {
    pub(crate) out: &'a Path,
    pub(crate) force: bool,
    pub(crate) jobs: Option<usize>,
    pub(crate) tty: bool,
    pub(crate) ran: Vec<String>,
    pub(crate) records: BTreeMap<String, Record>,
    pub(crate) total: usize,
    pub(crate) done: usize,
    /// Only stages of these kinds run (`--stages`); the others must be up to date.
    pub(crate) only: Option<Vec<String>>,
}

impl Runner<'_> {
    /// "ran K of N stages in T s: ...", the build's summary line.
    pub(crate) fn ran_line(&self, n_stages: usize, start: Instant) -> String {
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

    pub(crate) fn line(&self, text: &str) {
        if self.tty {
            eprintln!("{text}");
        } else {
            println!("{text}");
            let _ = std::io::stdout().flush();
        }
    }

    /// A stage's record if it is up to date (and not forced); else removes the stale record
    /// and temporaries so that it can run.
    pub(crate) fn check(&mut self, stage: &Stage) -> Result<Option<Record>> {
        if !self.force
            && let Some(r) = self.valid_record(stage)
        {
            return Ok(Some(r));
        }
        let kind = stage.id.split('.').next().unwrap_or(&stage.id);
        if let Some(only) = self.only.as_ref().filter(|o| !o.iter().any(|k| k == kind)) {
            bail!(
                "stage {} is not up to date, and this run builds only the stages {} \
                 (--stages): the job that builds it has not run, or failed (its log: {})",
                stage.id,
                only.join(", "),
                self.out
                    .join("logs")
                    .join(format!("{}.log", stage.id))
                    .display()
            );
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
    pub(crate) fn run_all(&mut self, stages: Vec<Stage>, parallel: usize) -> Result<()> {
        let ids: std::collections::HashSet<String> =
            stages.iter().map(|st| st.id.clone()).collect();
        let mut pending: Vec<Stage> = stages;
        let mut finished: std::collections::HashSet<String> = Default::default();
        let progress = self.tty.then(indicatif::MultiProgress::new);
        let exe = std::env::current_exe().context("cannot find the btf binary")?;
        let mut failure: Option<anyhow::Error> = None;
        std::thread::scope(|scope| -> Result<()> {
            let (tx, rx) = std::sync::mpsc::channel::<(Stage, Result<Record>, std::fs::File)>();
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
                    // One run of a stage at a time, across jobs and hosts sharing the
                    // folder: its lock is held until its record is written.
                    let lock = stage_lock(self.out, &stage)?;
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
                        let _ = tx.send((stage, result, lock));
                    });
                    running += 1;
                }
                if running == 0 {
                    break;
                }
                let (stage, result, _lock) =
                    rx.recv().context("a stage thread ended without a word")?;
                running -= 1;
                self.done += 1;
                let tag = format!("[{}/{}] {:<18}", self.done, self.total, stage.id);
                match result {
                    Ok(record) => {
                        write_record(self.out, &stage.id, &record)?;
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

/// The lock of `stage` in `out` (`.build/<stage>.lock`, an `flock`), taken without waiting;
/// an error when another build holds it (a second job given the same stage).
fn stage_lock(out: &Path, stage: &Stage) -> Result<std::fs::File> {
    let path = out.join(".build").join(format!("{}.lock", stage.id));
    std::fs::create_dir_all(path.parent().unwrap_or(out))?;
    btf_core::io::try_lock(&path)
        .with_context(|| format!("cannot open the lock '{}'", path.display()))?
        .with_context(|| {
            format!(
                "stage {} is being run by another build of this folder (it holds '{}'): wait \
                 for it to finish, or stop it",
                stage.id,
                path.display()
            )
        })
}

/// Runs one stage as a child process of this binary, with its log, and returns its record.
pub(crate) fn execute(
    exe: &Path,
    out: &Path,
    jobs: Option<usize>,
    stage: &Stage,
) -> Result<Record> {
    let log_path = out.join("logs").join(format!("{}.log", stage.id));
    std::fs::create_dir_all(log_path.parent().unwrap_or(out))?;
    stage
        .write_given()
        .with_context(|| format!("cannot write the input of stage {}", stage.id))?;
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
    let outputs = output_sizes(stage)?;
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

/// Removes what a killed earlier run of this stage left under temporary names (every output
/// is written as `.NAME.partial-HOST-PID-RANDOM` and renamed when complete). Only this
/// stage's own outputs are touched, and of those only temporaries whose writer's lock nobody
/// holds ([`btf_core::io::remove_if_dead`]), so jobs building other states in the same
/// folder, on this host or another, are safe.
pub(crate) fn remove_stale_temporaries(stage: &Stage) {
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
