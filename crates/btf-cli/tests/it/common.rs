//! Helpers shared by the `btf` binary's integration tests.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Arc, Mutex, OnceLock};

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A checked text edit for the tests' configs: `text` with `from` replaced by `to`, failing
/// when `from` is not there (a config that lost that line would otherwise be tested
/// unedited, and the test would pass for the wrong reason).
pub trait Edit {
    /// `self` with every `from` replaced by `to`; panics when there is none.
    fn edit(&self, from: &str, to: &str) -> String;
}

impl<T: AsRef<str> + ?Sized> Edit for T {
    fn edit(&self, from: &str, to: &str) -> String {
        let text = self.as_ref();
        assert!(text.contains(from), "the text to edit has no {from:?}");
        text.replace(from, to)
    }
}

/// Runs the `btf` binary under test.
pub fn btf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_btf"))
        .args(args)
        .output()
        .unwrap()
}

/// Stdout and stderr of a run, together.
pub fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[path = "../../../btf-build/src/bench_line.rs"]
mod bench_line;

/// The value of `key=` on the `bench:` line that `btf resample` and `btf compress` print.
pub fn bench_value(out: &Output, key: &str) -> String {
    let t = text(out);
    bench_line::parse(&t)
        .remove(key)
        .unwrap_or_else(|| panic!("no {key} on a bench line in:\n{t}"))
}

/// The default config at 16 x 16 texels instead of 64 x 64, changed by `edit`, written as
/// `dir/name`.
pub fn default_at_16(dir: &Path, name: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let config = dir.join(name);
    std::fs::write(&config, edit(default_text_at_16())).unwrap();
    config
}

/// The default config's text at 16 x 16 texels.
fn default_text_at_16() -> String {
    std::fs::read_to_string(root().join("configs/materials/velvet-default.toml"))
        .unwrap()
        .edit("resolution = [64, 64]", "resolution = [16, 16]")
}

/// Synthesizes one state of the default config at 16 x 16 texels (where these tests' bounds
/// were measured; the default's 64 x 64 takes 16 times as long), changed by `edit`, into
/// `dir`; returns the state's manifest.
pub fn synth(dir: &Path, state: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let config = default_at_16(dir, "config.toml", edit);
    let cap = dir.join("cap");
    let out = btf(&[
        "synth",
        config.to_str().unwrap(),
        "--out",
        cap.to_str().unwrap(),
        "--state",
        state,
    ]);
    assert!(out.status.success(), "{}", text(&out));
    cap.join(state).join("manifest.toml")
}

/// One state of the default config at 16 x 16 texels changed by `edit`, as [`synth`] makes
/// it, synthesized once per test run and shared by every test that asks for the same config
/// text and state (a synthesis is 18 s on 2 cores; six tests read the same one). The
/// capture is the tests' common input: a test may add files of its own names beside the
/// manifest but never changes or removes one (tests that break a capture use [`synth`]).
pub fn shared_synth(state: &str, edit: impl Fn(String) -> String) -> PathBuf {
    static MADE: Mutex<BTreeMap<String, Arc<OnceLock<PathBuf>>>> = Mutex::new(BTreeMap::new());
    let text = edit(default_text_at_16());
    let key = format!("{state}-{:016x}", fnv1a(text.as_bytes()));
    let slot = MADE.lock().unwrap().entry(key.clone()).or_default().clone();
    slot.get_or_init(|| {
        let dir = shared_dir().join(key);
        std::fs::create_dir_all(&dir).unwrap();
        synth(&dir, state, |_| text.clone())
    })
    .clone()
}

/// The run's shared material (see [`shared_material`]) and what made it.
pub struct SharedMaterial {
    /// The folder: `velvet.toml`, each state's `STATE.resampled` and `STATE.btf`, and the
    /// material.
    pub dir: PathBuf,
    /// `DIR/velvet.material`.
    pub material: PathBuf,
    /// What `btf merge` printed.
    pub merge_output: String,
}

/// The default material at 16 x 16 texels from one turntable step (the config
/// `DIR/velvet.toml`), every state through `btf resample` and `btf compress` and merged, made
/// once per test run for the tests that read a material (the merge test checks it, the
/// browser test draws it). Read only: a test that breaks files copies them first.
pub fn shared_material() -> &'static SharedMaterial {
    static MADE: OnceLock<SharedMaterial> = OnceLock::new();
    MADE.get_or_init(|| {
        let one_step = |t: String| t.edit("turntable_steps = 4", "turntable_steps = 1");
        let dir = shared_dir().join("material");
        std::fs::create_dir_all(&dir).unwrap();
        let config = default_at_16(&dir, "velvet.toml", one_step);
        let run = |args: &[&str]| {
            let out = btf(args);
            assert!(out.status.success(), "btf {args:?}\n{}", text(&out));
            text(&out)
        };
        let s = |p: &Path| p.to_str().unwrap().to_owned();
        for state in ["upright", "along", "against"] {
            let store = dir.join(format!("{state}.resampled"));
            let manifest = shared_synth(state, one_step);
            // No test reads this material's errors against the truth: a few texels' worth.
            let few = ["--error-texels", "16"];
            run(&[&["resample", &s(&manifest), "--out", &s(&store)], &few[..]].concat());
            let dfmf = dir.join(format!("{state}.btf"));
            run(&[&["compress", &s(&store), "--out", &s(&dfmf)], &few[..]].concat());
        }
        let material = dir.join("velvet.material");
        let merge_output = run(&[
            "merge",
            &s(&config),
            "--inputs",
            &s(&dir),
            "--out",
            &s(&material),
        ]);
        SharedMaterial {
            dir,
            material,
            merge_output,
        }
    })
}

/// This run's folder for shared inputs, `target/tmp/shared-PID`; folders that earlier runs
/// left (their process is gone) are removed when it is made.
fn shared_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"));
        for entry in std::fs::read_dir(tmp).into_iter().flatten().flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if let Some(pid) = name.strip_prefix("shared-")
                && !Path::new("/proc").join(pid).exists()
            {
                let _ = std::fs::remove_dir_all(entry.path());
            }
        }
        let dir = tmp.join(format!("shared-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    })
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// Runs `btf resample MANIFEST --out STORE EXTRA...`.
pub fn resample(manifest: &Path, store: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "resample",
        manifest.to_str().unwrap(),
        "--out",
        store.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    btf(&args)
}

/// Starts `btf web` as `command` describes it (stdout is taken here) and returns the child
/// and the address it serves at, `host:port`, from the first line it prints.
pub fn start_web(mut command: Command) -> (Child, String) {
    let mut child = command.stdout(Stdio::piped()).spawn().unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .split_whitespace()
        .find_map(|w| w.strip_prefix("http://"))
        .unwrap_or_else(|| panic!("btf web printed no address: '{line}'"))
        .trim_end_matches('/')
        .to_string();
    (child, addr)
}
