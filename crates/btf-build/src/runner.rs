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

    /// The keys of the stages `stage` reads, as this build holds them (up to date or just
    /// run): what its record must have been made from.
    fn input_keys(&self, stage: &Stage) -> BTreeMap<String, String> {
        stage
            .deps
            .iter()
            .filter_map(|d| self.records.get(d).map(|r| (d.clone(), r.key.clone())))
            .collect()
    }

    /// A stage's record if it is up to date (not forced, its key, its outputs intact and made
    /// from the inputs this build holds); an error if it is not but this run may not run it
    /// (`--stages`).
    pub(crate) fn check(&mut self, stage: &Stage) -> Result<Option<Record>> {
        if !self.force
            && let Some(r) = self.valid_record(stage)
            && r.inputs == self.input_keys(stage)
            && r.content == content_of(stage)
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
        Ok(None)
    }

    /// Takes the locks a stage runs under ([`StageLocks`]), then removes its stale record and
    /// temporaries so that it can run.
    fn prepare(&self, stage: &Stage) -> Result<StageLocks> {
        let locks = self.stage_locks(stage)?;
        let record_path = self.record_path(&stage.id);
        match std::fs::remove_file(&record_path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(e).context(format!("cannot remove '{}'", record_path.display())),
        }
        remove_stale_temporaries(stage);
        Ok(locks)
    }

    /// The stage's own lock, exclusive, and each of its inputs' locks, shared, taken without
    /// waiting: across jobs and hosts sharing the folder, one run of a stage at a time, and
    /// none while another stage reads its outputs. Once they are held, each input's record
    /// must still hold the key this build checked: another build may have rerun that stage
    /// in between.
    fn stage_locks(&self, stage: &Stage) -> Result<StageLocks> {
        let own = lock_path(self.out, &stage.id);
        crate::create_dir(own.parent().unwrap_or(self.out))?;
        let mut files = vec![
            btf_core::io::try_lock(&own)
                .with_context(|| format!("cannot open the lock '{}'", own.display()))?
                .with_context(|| {
                    format!(
                        "stage {} is being run, or its outputs read, by another build of this \
                         folder (it holds '{}'): wait for it to finish, or stop it",
                        stage.id,
                        own.display()
                    )
                })?,
        ];
        for (dep, key) in self.input_keys(stage) {
            let path = lock_path(self.out, &dep);
            files.push(
                btf_core::io::try_lock_shared(&path)
                    .with_context(|| format!("cannot open the lock '{}'", path.display()))?
                    .with_context(|| {
                        format!(
                            "stage {} reads the outputs of stage {dep}, which another build of \
                             this folder is running now (it holds '{}'): wait for it to \
                             finish, or stop it",
                            stage.id,
                            path.display()
                        )
                    })?,
            );
            if intact_record(self.out, &dep).is_none_or(|r| r.key != key) {
                bail!(
                    "the outputs of stage {dep}, which stage {} reads, were rewritten by \
                     another build of this folder after this one checked them (its record \
                     '{}' no longer holds their key): run this build again once the other \
                     one has finished",
                    stage.id,
                    self.record_path(&dep).display()
                );
            }
        }
        Ok(StageLocks(files))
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
            let (tx, rx) = std::sync::mpsc::channel::<(Stage, Result<Record>, StageLocks)>();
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
                    let locks = self.prepare(&stage)?;
                    self.line(&format!("start {}", stage.id));
                    let bar = progress.as_ref().map(|m| {
                        let b = m.add(indicatif::ProgressBar::new_spinner());
                        b.set_message(format!("{} running", stage.id));
                        b.enable_steady_tick(std::time::Duration::from_millis(200));
                        b
                    });
                    let (tx, exe, out, jobs) = (tx.clone(), exe.clone(), self.out, self.jobs);
                    scope.spawn(move || {
                        let result = execute(&exe, out, jobs, &stage, &locks);
                        if let Some(b) = bar {
                            b.finish_and_clear();
                        }
                        let _ = tx.send((stage, result, locks));
                    });
                    running += 1;
                }
                if running == 0 {
                    break;
                }
                // The locks are let go once the record is written (at the end of this turn).
                let (stage, result, _locks) =
                    rx.recv().context("a stage thread ended without a word")?;
                running -= 1;
                self.done += 1;
                let tag = format!("[{}/{}] {:<18}", self.done, self.total, stage.id);
                match result {
                    Ok(mut record) => {
                        record.inputs = self.input_keys(&stage);
                        record.content = content_of(&stage);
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

/// The lock files a stage runs under (see [`Runner::stage_locks`]), held by the build until
/// the stage's record is written, and by the stage's process as long as it lives: a build
/// killed with `kill -9` lets go of them, but its stage, still cleaning up, does not, so a
/// rerun never starts a second copy of it.
pub(crate) struct StageLocks(Vec<std::fs::File>);

/// Spawns `cmd` with the lock files `locks` open in the child (the one place a descriptor
/// of this process is inherited: every other is opened close-on-exec). The handles are made
/// inheritable only while this spawn runs, under a lock, so a stage started at the same
/// time by another thread never holds another stage's locks.
fn spawn_holding(cmd: &mut Command, locks: &StageLocks) -> std::io::Result<std::process::Child> {
    use rustix::io::{FdFlags, fcntl_getfd, fcntl_setfd};
    static SPAWNING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one_at_a_time = SPAWNING.lock().unwrap_or_else(|e| e.into_inner());
    for f in &locks.0 {
        let flags = fcntl_getfd(f)?;
        fcntl_setfd(f, flags.difference(FdFlags::CLOEXEC))?;
    }
    let child = cmd.spawn();
    for f in &locks.0 {
        let flags = fcntl_getfd(f)?;
        fcntl_setfd(f, flags.union(FdFlags::CLOEXEC))?;
    }
    child
}

/// Runs one stage as a child process of this binary, with its log, and returns its record.
pub(crate) fn execute(
    exe: &Path,
    out: &Path,
    jobs: Option<usize>,
    stage: &Stage,
    locks: &StageLocks,
) -> Result<Record> {
    let log_path = out.join("logs").join(format!("{}.log", stage.id));
    crate::create_dir(log_path.parent().unwrap_or(out))?;
    stage
        .write_given()
        .with_context(|| format!("cannot write the input of stage {}", stage.id))?;
    let mut cmd = Command::new(exe);
    if let Some(j) = jobs {
        cmd.arg("--jobs").arg(j.to_string());
    }
    cmd.args(&stage.args)
        .env("BTF_REPORT_USAGE", "1")
        .env(crate::signals::BUILD_PID, std::process::id().to_string())
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let start = Instant::now();
    let child = spawn_holding(&mut cmd, locks).context("cannot start the stage")?;
    // A SIGINT or SIGTERM to the build is passed on to the stage, which cleans up.
    let pid = child.id();
    crate::signals::track_child(pid);
    let output = child.wait_with_output();
    crate::signals::untrack_child(pid);
    let output = output.context("cannot wait for the stage")?;
    let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    let logged = btf_core::io::write_bytes_atomically(
        &log_path,
        format!("$ btf {}\n{stdout}{stderr}", stage.args.join(" ")).as_bytes(),
    );
    if !output.status.success() {
        // The stage's own error first: a full disk fails the stage and then its log.
        let last = stderr
            .lines()
            .rev()
            .find(|l| l.starts_with("error:"))
            .unwrap_or("(no error message)");
        let log = match &logged {
            Ok(()) => format!("full log: {}", log_path.display()),
            Err(e) => format!(
                "its log could not be written ('{}': {e})",
                log_path.display()
            ),
        };
        bail!(
            "stage {} failed ({}): {last}\n  {log}",
            stage.id,
            output.status
        );
    }
    logged.with_context(|| {
        format!(
            "stage {}: cannot write its log '{}'",
            stage.id,
            log_path.display()
        )
    })?;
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
        ..Record::default()
    })
}

/// A fingerprint of what `stage` wrote that its declared outputs' sizes do not show, `None`
/// where they show it all: a synthesis declares its manifest, and its images are known only
/// from it (an image replaced or deleted must rerun the synthesis, not pass as up to date).
/// A capture that cannot be read has none, so its record never matches.
fn content_of(stage: &Stage) -> Option<String> {
    let manifest = stage.outputs.first()?;
    stage
        .id
        .starts_with("synth.")
        .then(|| crate::plan::capture_fingerprint(manifest).ok())
        .flatten()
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
