//! The cluster path on a real SLURM: a throw-away single-node cluster (munged, slurmctld,
//! slurmd in a temporary folder, on free ports), `btf build --slurm --submit`, a band job
//! that fails and its resubmission. `cargo xtask test` installs SLURM where it is missing;
//! `BTF_SKIP_SLURM=1` skips the test and says so.

use crate::common::{Edit, default_at_16, shared_material, text};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A SLURM tool, from the places Debian puts them.
fn tool(name: &str) -> Option<PathBuf> {
    ["/usr/bin", "/usr/sbin", "/bin", "/sbin"]
        .iter()
        .map(|d| Path::new(d).join(name))
        .find(|p| p.exists())
}

/// A free TCP port on the loopback (taken and released: the daemons bind it next).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A running single-node cluster; dropping it cancels every job, waits for the queue to
/// empty and stops the daemons by their PIDs (slurmd, then slurmctld, then munged), pass or
/// fail.
struct Cluster {
    dir: tempfile::TempDir,
    conf: PathBuf,
    daemons: Vec<Child>,
    munged_pid: Option<u32>,
}

impl Cluster {
    fn start() -> Cluster {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().to_owned();
        use std::os::unix::fs::PermissionsExt;
        // munged refuses a socket folder that others cannot search.
        for p in [d.as_path(), d.parent().unwrap()] {
            let mode = std::fs::metadata(p).unwrap().permissions().mode();
            std::fs::set_permissions(p, std::fs::Permissions::from_mode(mode | 0o755)).unwrap();
        }
        for sub in ["state", "spool", "log", "munge", "tmp"] {
            std::fs::create_dir_all(d.join(sub)).unwrap();
        }
        std::fs::set_permissions(d.join("munge"), std::fs::Permissions::from_mode(0o755)).unwrap();
        let m = |f: &str| d.join("munge").join(f).to_str().unwrap().to_owned();
        let ok = |c: &mut Command| {
            let o = c.output().unwrap();
            assert!(o.status.success(), "{c:?}: {}", text(&o));
        };
        ok(Command::new(tool("mungekey").unwrap()).args(["-c", "-k", &m("key")]));
        ok(Command::new(tool("munged").unwrap()).args([
            &format!("--key-file={}", m("key")),
            &format!("--socket={}", m("sock")),
            &format!("--pid-file={}", m("pid")),
            &format!("--seed-file={}", m("seed")),
            &format!("--log-file={}", m("log")),
        ]));
        let munged_pid = std::fs::read_to_string(m("pid"))
            .ok()
            .and_then(|p| p.trim().parse().ok());
        let user = String::from_utf8(Command::new("id").arg("-un").output().unwrap().stdout)
            .unwrap()
            .trim()
            .to_owned();
        let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
        let p = |f: &str| d.join(f).to_str().unwrap().to_owned();
        let conf = d.join("slurm.conf");
        std::fs::write(
            &conf,
            format!(
                "ClusterName=btf-test\nSlurmctldHost=localhost\nSlurmctldPort={}\nSlurmdPort={}\n\
                 SlurmUser={user}\nSlurmdUser={user}\nAuthType=auth/munge\nCredType=cred/munge\n\
                 AuthInfo=socket={}\nStateSaveLocation={}\nSlurmdSpoolDir={}\n\
                 SlurmctldPidFile={}\nSlurmdPidFile={}\nSlurmctldLogFile={}\nSlurmdLogFile={}\n\
                 ProctrackType=proctrack/linuxproc\nTaskPlugin=task/none\n\
                 SelectType=select/cons_tres\nSelectTypeParameters=CR_Core\n\
                 AccountingStorageType=accounting_storage/none\nJobCompType=jobcomp/none\n\
                 JobAcctGatherType=jobacct_gather/none\nMailProg=/bin/true\nReturnToService=2\n\
                 SchedulerParameters=batch_sched_delay=0,sched_min_interval=0\n\
                 DependencyParameters=kill_invalid_depend\nTmpFS={}\n\
                 NodeName=localhost CPUs={cpus} RealMemory=16384 TmpDisk=8192 State=UNKNOWN\n\
                 PartitionName=debug Nodes=ALL Default=YES State=UP\n",
                free_port(),
                free_port(),
                m("sock"),
                p("state"),
                p("spool"),
                p("slurmctld.pid"),
                p("slurmd.pid"),
                p("log/slurmctld.log"),
                p("log/slurmd.log"),
                p("tmp"),
            ),
        )
        .unwrap();
        let mut cluster = Cluster {
            dir,
            conf: conf.clone(),
            daemons: Vec::new(),
            munged_pid,
        };
        let c = conf.to_str().unwrap().to_owned();
        for (daemon, extra) in [("slurmctld", vec![]), ("slurmd", vec!["-N", "localhost"])] {
            let log = std::fs::File::create(d.join("log").join(format!("{daemon}.out"))).unwrap();
            let child = Command::new(tool(daemon).unwrap())
                .args(["-D", "-f", &c])
                .args(extra)
                .env("SLURM_CONF", &conf)
                .stdout(log.try_clone().unwrap())
                .stderr(log)
                .spawn()
                .unwrap();
            cluster.daemons.push(child);
        }
        let start = Instant::now();
        loop {
            let state = cluster.client("sinfo", &["-h", "-n", "localhost", "-o", "%T"]);
            if state.trim() == "idle" {
                break;
            }
            for child in &mut cluster.daemons {
                assert!(
                    child.try_wait().unwrap().is_none(),
                    "a SLURM daemon exited at start: {}",
                    cluster.logs()
                );
            }
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "the node never became idle ({state:?}): {}",
                cluster.logs()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        cluster
    }

    /// A client command's stdout (empty when it fails).
    fn client(&self, name: &str, args: &[&str]) -> String {
        Command::new(tool(name).unwrap())
            .args(args)
            .env("SLURM_CONF", &self.conf)
            .stderr(Stdio::null())
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
            .unwrap_or_default()
    }

    /// Waits until none of `ids` is queued or running.
    fn wait(&self, ids: &[String], limit: Duration) {
        let start = Instant::now();
        let list = ids.join(",");
        while !self
            .client("squeue", &["-h", "-o", "%i", "-j", &list])
            .trim()
            .is_empty()
        {
            assert!(
                start.elapsed() < limit,
                "jobs {list} still queued after {limit:?}: {}",
                self.client("squeue", &["-o", "%i %j %T %r"])
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn logs(&self) -> String {
        let d = self.dir.path().join("log");
        ["slurmctld.out", "slurmd.out"]
            .iter()
            .map(|f| std::fs::read_to_string(d.join(f)).unwrap_or_default())
            .collect::<Vec<_>>()
            .join("\n")
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let user = String::from_utf8(Command::new("id").arg("-un").output().unwrap().stdout)
            .unwrap_or_default();
        self.client("scancel", &["-u", user.trim()]);
        let start = Instant::now();
        while !self.client("squeue", &["-h"]).trim().is_empty()
            && start.elapsed() < Duration::from_secs(20)
        {
            std::thread::sleep(Duration::from_millis(100));
        }
        // slurmd before slurmctld (its steps are done: the queue is empty), munged last.
        for child in self.daemons.iter_mut().rev() {
            let _ = Command::new("kill").arg(child.id().to_string()).status();
            let start = Instant::now();
            while child.try_wait().ok().flatten().is_none()
                && start.elapsed() < Duration::from_secs(10)
            {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = child.kill();
            let _ = child.wait();
        }
        if let Some(pid) = self.munged_pid {
            let _ = Command::new("kill").arg(pid.to_string()).status();
        }
    }
}

/// Whether SLURM is here; when it is not, under `cargo xtask test` (`BTF_REQUIRE_TOOLS=1`)
/// that fails the test, else the test skips and says how to run it.
fn slurm_available() -> bool {
    if std::env::var_os("BTF_SKIP_SLURM").is_some() {
        eprintln!("note: skipped the SLURM test (BTF_SKIP_SLURM is set)");
        return false;
    }
    let missing: Vec<&str> = [
        "sbatch",
        "squeue",
        "slurmctld",
        "slurmd",
        "munged",
        "mungekey",
    ]
    .into_iter()
    .filter(|t| tool(t).is_none())
    .collect();
    if missing.is_empty() {
        return true;
    }
    let what = format!(
        "SLURM is missing ({}): `cargo xtask test` installs slurm-wlm and munge",
        missing.join(", ")
    );
    if std::env::var_os("BTF_REQUIRE_TOOLS").is_some() {
        panic!("{what}, or set BTF_SKIP_SLURM=1");
    }
    eprintln!("note: skipped: {what}");
    false
}

/// `btf build CONFIG --out OUT --slurm --bands 2 --submit` against `cluster`; the output and
/// the submitted job ids.
fn submit(cluster: &Cluster, config: &Path, out: &Path) -> (String, Vec<String>) {
    let o = Command::new(env!("CARGO_BIN_EXE_btf"))
        .args([
            "build",
            config.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .args(["--slurm", "--bands", "2", "--submit"])
        .env("SLURM_CONF", &cluster.conf)
        .output()
        .unwrap();
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    let ids = t
        .lines()
        .filter(|l| l.starts_with("submitted "))
        .filter_map(|l| {
            l.split(" job ")
                .nth(1)?
                .split_whitespace()
                .next()
                .map(str::to_owned)
        })
        .collect();
    (t, ids)
}

fn submitted(output: &str, job: &str) -> Option<String> {
    output
        .lines()
        .find(|l| l.split_whitespace().nth(1) == Some(job) && l.starts_with("submitted "))
        .map(str::to_owned)
}

#[test]
fn the_slurm_build_equals_the_one_machine_build_and_a_failed_band_is_all_that_reruns() {
    if !slurm_available() {
        return;
    }
    let start = Instant::now();
    let cluster = Cluster::start();
    let dir = tempfile::tempdir().unwrap();
    // The shared material's config: the default material at 16 x 16 texels, one turntable
    // step; the shared material is what the build's stages make of it on one machine (its
    // resample, compress and merge commands, which the stages run).
    let config = default_at_16(dir.path(), "velvet.toml", |t| {
        t.edit("turntable_steps = 4", "turntable_steps = 1")
    });
    let out = dir.path().join("out");
    let s = |p: &Path| p.to_str().unwrap().to_owned();

    // The one-machine result, made beside the cluster's jobs.
    let one = std::thread::spawn(shared_material);
    // One band job fails: a folder stands where its store goes.
    let blocker = out.join("along.rows-0-8.resampled");
    std::fs::create_dir_all(blocker.join("in-the-way")).unwrap();

    let (first, ids) = submit(&cluster, &config, &out);
    // Every synthesis, every band, every compression and the final job.
    let synth = submitted(&first, "synth").expect(&first);
    assert!(
        synth.contains("3 of 3 tasks: upright, along, against"),
        "{first}"
    );
    let resample = submitted(&first, "resample").expect(&first);
    assert!(resample.contains("6 of 6 tasks"), "{first}");
    assert!(submitted(&first, "compress-along").is_some(), "{first}");
    assert!(submitted(&first, "finish").is_some(), "{first}");
    assert!(first.contains("--mem="), "{first}");
    let script = std::fs::read_to_string(out.join("slurm/resample.sbatch")).unwrap();
    let exe = format!("{} --jobs", env!("CARGO_BIN_EXE_btf"));
    assert!(script.contains(&exe), "{script}");
    assert!(
        script.contains("SLURM_CPUS_PER_TASK") && !script.contains("cargo"),
        "{script}"
    );
    cluster.wait(&ids, Duration::from_secs(240));

    // The band failed and said which job and which file; nothing that reads it ran.
    let log = std::fs::read_to_string(out.join("slurm/logs/resample-2.out")).unwrap();
    assert!(
        log.contains("btf job resample[2]: resampling of state along, texel rows 0..8")
            && log.contains("stage resample.along.rows-0-8 failed")
            && log.contains("along.rows-0-8.resampled"),
        "{log}"
    );
    assert!(!out.join("slurm/logs/compress-along.out").exists());
    assert!(!out.join("slurm/logs/finish.out").exists());
    assert!(!out.join("velvet-default.material").exists());
    for st in ["upright", "against"] {
        assert!(out.join(format!("{st}.btf")).exists(), "{st}");
    }
    let modified = |p: &Path| std::fs::metadata(p).unwrap().modified().unwrap();
    let band = |rows: &str| out.join(format!(".build/resample.along.rows-{rows}.toml"));
    assert!(!band("0-8").exists());
    let untouched = [band("8-16"), out.join(".build/compress.upright.toml")];
    let times: Vec<_> = untouched.iter().map(|p| modified(p)).collect();

    // Repaired, the resubmission runs the failed band and what depends on it, nothing else.
    std::fs::remove_dir_all(&blocker).unwrap();
    let (second, ids) = submit(&cluster, &config, &out);
    assert!(submitted(&second, "synth").is_none(), "{second}");
    let resample = submitted(&second, "resample").expect(&second);
    assert!(
        resample.contains("(1 of 6 tasks: along rows 0..8)"),
        "{second}"
    );
    assert!(submitted(&second, "compress-along").is_some(), "{second}");
    assert!(submitted(&second, "compress-upright").is_none(), "{second}");
    assert!(submitted(&second, "compress-against").is_none(), "{second}");
    assert!(submitted(&second, "finish").is_some(), "{second}");
    cluster.wait(&ids, Duration::from_secs(240));
    for (p, t) in untouched.iter().zip(&times) {
        assert_eq!(modified(p), *t, "{} was rewritten", p.display());
    }

    // The material and every DFMF file are the one-machine result's, to the byte.
    let one = one.join().unwrap();
    let same = |a: &Path, b: &Path| {
        assert!(
            std::fs::read(a).unwrap() == std::fs::read(b).unwrap(),
            "'{}' and '{}' differ",
            a.display(),
            b.display()
        )
    };
    same(&out.join("velvet-default.material"), &one.material);
    for st in ["upright", "along", "against"] {
        same(
            &out.join(format!("{st}.btf")),
            &one.dir.join(format!("{st}.btf")),
        );
    }
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for stage in [
        "synth.upright",
        "resample.along.rows-8-16",
        "compress.against",
        "merge",
        "preview.render-cushion",
    ] {
        assert!(
            report.contains(&format!("| {stage} |")),
            "{stage} missing from the report:\n{report}"
        );
    }
    // A third submission has nothing to do.
    let o = Command::new(env!("CARGO_BIN_EXE_btf"))
        .args([
            "build",
            &s(&config),
            "--out",
            &s(&out),
            "--slurm",
            "--bands",
            "2",
            "--submit",
        ])
        .env("SLURM_CONF", &cluster.conf)
        .output()
        .unwrap();
    assert!(text(&o).contains("nothing to submit"), "{}", text(&o));
    eprintln!("the SLURM test took {:.1} s", start.elapsed().as_secs_f64());
}
