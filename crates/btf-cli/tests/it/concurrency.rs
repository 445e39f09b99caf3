//! Builds of one folder under concurrency and kills (docs/robustness.md, "Hostile use"): a
//! second build never rewrites what a running one reads, a build of every stage runs alone,
//! and the stage processes of a killed build end with it and hold their locks until they do.
//! Each race is scripted: the second build starts once the first has printed that the stage
//! in question started, and a stage process is held still with SIGSTOP where the order of
//! events matters.

use crate::common::{self, Edit, btf, text};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The default config at 16 x 16 texels (four turntable steps: its resampling takes seconds,
/// long enough for the second build to start inside it), changed by `edit`.
fn config(dir: &Path, name: &str, edit: impl Fn(String) -> String) -> String {
    let path = common::default_at_16(dir, name, edit);
    path.to_str().unwrap().to_owned()
}

/// `btf --jobs 1 build CONFIG --out OUT --state along --stages STAGES`, started with its
/// stdout piped.
fn start_build(config: &str, out: &Path, stages: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_btf"))
        .args(["--jobs", "1", "build", config, "--out"])
        .arg(out)
        .args(["--state", "along", "--stages", stages])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Reads the build's stdout until a line says `line`; returns what it read.
fn wait_for_line(child: &mut Child, line: &str) -> String {
    let stdout = child.stdout.as_mut().unwrap();
    let mut read = String::new();
    for l in BufReader::new(stdout).lines() {
        let l = l.unwrap();
        read += &l;
        read.push('\n');
        if l.contains(line) {
            return read;
        }
    }
    panic!("the build ended without printing {line:?}:\n{read}");
}

/// Every file under `dir` (or the file `dir`) with its bytes, by its path below `dir`, in
/// name order.
fn contents(dir: &Path) -> Vec<(String, Vec<u8>)> {
    if dir.is_file() {
        return vec![(String::new(), std::fs::read(dir).unwrap())];
    }
    let mut files = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else {
                let name = p.strip_prefix(dir).unwrap().display().to_string();
                files.push((name, std::fs::read(&p).unwrap()));
            }
        }
    }
    files.sort();
    files
}

/// A build B resamples a state; a build A of the same folder, whose config changes that
/// state, starts meanwhile. A used to rewrite B's capture while B read it (its synthesis ran
/// unhindered, only its resampling met B's lock), and a rerun of B then said "up to date"
/// over a store made from both. Now A is refused before it writes anything, a build of
/// every stage is refused beside B, and B's store equals a clean build's byte for byte.
#[test]
fn a_second_build_never_rewrites_what_a_running_build_reads() {
    let dir = tempfile::tempdir().unwrap();
    let b = config(dir.path(), "b.toml", |t| t);
    let a = config(dir.path(), "a.toml", |t| {
        t.edit("lean_deg = 60.0", "lean_deg = 30.0")
    });
    let out = dir.path().join("out");
    let mut first = start_build(&b, &out, "synth,resample");
    wait_for_line(&mut first, "start resample.along");
    let capture = contents(&out.join("capture"));
    let second = btf(&[
        "build",
        &a,
        "--out",
        out.to_str().unwrap(),
        "--state",
        "along",
        "--stages",
        "synth,resample",
    ]);
    let everything = btf(&["build", &a, "--out", out.to_str().unwrap()]);
    // Both ran inside B's resampling (seconds long), or this test proves nothing.
    let still_running = first.try_wait().unwrap().is_none();
    let first = first.wait_with_output().unwrap();
    assert!(first.status.success(), "{}", text(&first));
    assert!(
        still_running,
        "B's resampling ended before the other builds were refused"
    );
    let t = text(&second);
    assert!(!second.status.success(), "{t}");
    assert!(
        t.contains("stage synth.along is being run, or its outputs read, by another build"),
        "{t}"
    );
    let t = text(&everything);
    assert!(!everything.status.success(), "{t}");
    assert!(t.contains("another build of"), "{t}");
    assert!(t.contains("a build of every stage runs alone"), "{t}");
    assert!(
        contents(&out.join("capture")) == capture,
        "the refused builds changed B's capture"
    );

    let build_again = || {
        btf(&[
            "build",
            &b,
            "--out",
            out.to_str().unwrap(),
            "--state",
            "along",
            "--stages",
            "synth,resample",
        ])
    };
    let rerun = build_again();
    let t = text(&rerun);
    assert!(rerun.status.success(), "{t}");
    assert!(t.contains("synth.along        up to date"), "{t}");
    assert!(t.contains("resample.along     up to date"), "{t}");
    // A record holds the keys of the inputs it was made from: one whose input's key is not
    // the input's record's any more (as a build racing another could leave) reruns.
    let record = out.join(".build/resample.along.toml");
    let held = std::fs::read_to_string(&record).unwrap();
    let synth_key = held
        .split("[inputs]")
        .nth(1)
        .and_then(|t| t.split('"').nth(3))
        .unwrap()
        .to_owned();
    std::fs::write(&record, held.edit(&synth_key, &"0".repeat(synth_key.len()))).unwrap();
    let t = text(&build_again());
    assert!(t.contains("synth.along        up to date"), "{t}");
    assert!(t.contains("resample.along     done"), "{t}");

    // A clean build in a folder whose name is as long as `out`'s: the store names its
    // capture's path (`resampled_from`), which is the one difference allowed.
    let clean = dir.path().join("cln");
    let o = start_build(&b, &clean, "synth,resample")
        .wait_with_output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let clean_store = std::fs::read(clean.join("along.resampled")).unwrap();
    let (from, to) = (clean.to_str().unwrap(), out.to_str().unwrap());
    assert_eq!(from.len(), to.len());
    let mut renamed = clean_store.clone();
    for i in 0..clean_store.len().saturating_sub(from.len()) {
        if clean_store[i..].starts_with(from.as_bytes()) {
            renamed[i..i + to.len()].copy_from_slice(to.as_bytes());
        }
    }
    assert!(
        std::fs::read(out.join("along.resampled")).unwrap() == renamed,
        "B's store differs from a clean build's"
    );
}

/// The PIDs of the child processes of `parent`.
fn children_of(parent: u32) -> Vec<u32> {
    std::fs::read_dir("/proc")
        .unwrap()
        .filter_map(|e| {
            let pid: u32 = e.ok()?.file_name().to_str()?.parse().ok()?;
            let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
            // "PID (COMMAND) STATE PPID ...": the command may hold spaces, not a ')'.
            let ppid: u32 = stat
                .rsplit_once(')')?
                .1
                .split_whitespace()
                .nth(1)?
                .parse()
                .ok()?;
            (ppid == parent).then_some(pid)
        })
        .collect()
}

fn alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
        && !std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
            s.rsplit_once(')')
                .is_some_and(|(_, r)| r.trim_start().starts_with('Z'))
        })
}

fn signal(pid: u32, name: &str) {
    let ok = Command::new("kill")
        .args([format!("-{name}"), pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -{name} {pid}");
}

/// `kill -9` of `btf build` used to leave its stage process running unwatched, and an
/// immediate rerun started a second copy beside it (the stage's lock died with the build).
/// Now the stage holds its lock as long as it lives (held still here with SIGSTOP, a rerun
/// is refused), gets a SIGTERM when the build dies and ends once it may run again.
#[test]
fn a_killed_build_takes_its_stage_with_it_and_no_second_copy_starts() {
    let dir = tempfile::tempdir().unwrap();
    let b = config(dir.path(), "b.toml", |t| t);
    let out = dir.path().join("out");
    let mut build = start_build(&b, &out, "synth");
    wait_for_line(&mut build, "start synth.along");
    let started = Instant::now();
    let stage = loop {
        if let [pid] = children_of(build.id())[..] {
            break pid;
        }
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "no stage process"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    signal(stage, "STOP");
    build.kill().unwrap();
    build.wait().unwrap();

    let rerun = || {
        btf(&[
            "build",
            &b,
            "--out",
            out.to_str().unwrap(),
            "--state",
            "along",
            "--stages",
            "synth",
        ])
    };
    let refused = rerun();
    let t = text(&refused);
    assert!(!refused.status.success(), "a second copy ran:\n{t}");
    assert!(
        t.contains("stage synth.along is being run, or its outputs read, by another build"),
        "{t}"
    );
    assert!(alive(stage), "the stage ended while stopped");

    signal(stage, "CONT");
    let waited = Instant::now();
    while alive(stage) {
        assert!(
            waited.elapsed() < Duration::from_secs(5),
            "the stage of the killed build runs on"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let o = rerun();
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("synth.along        done"), "{t}");
    assert!(out.join("capture/along/manifest.toml").exists());
}
