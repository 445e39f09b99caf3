//! Helpers shared by the `btf` binary's integration tests.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A checked text edit for the tests' configs: `text` with `from` replaced by `to`, failing
/// when `from` is not there (a config that lost that line would otherwise be tested
/// unedited, and the test would pass for the wrong reason).
#[allow(dead_code)] // not every test binary edits configs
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

#[path = "../../src/bench_line.rs"]
mod bench_line;

/// The value of `key=` on the `bench:` line that `btf resample` and `btf compress` print.
#[allow(dead_code)] // not every test binary reads bench lines
pub fn bench_value(out: &Output, key: &str) -> String {
    let t = text(out);
    bench_line::parse(&t)
        .remove(key)
        .unwrap_or_else(|| panic!("no {key} on a bench line in:\n{t}"))
}

/// The default config at 16 x 16 texels instead of 64 x 64, changed by `edit`, written as
/// `dir/name`.
#[allow(dead_code)] // not every test binary uses the default config
pub fn default_at_16(dir: &Path, name: &str, edit: impl Fn(String) -> String) -> PathBuf {
    let default =
        std::fs::read_to_string(root().join("configs/materials/velvet-default.toml")).unwrap();
    assert!(default.contains("resolution = [64, 64]"));
    let config = dir.join(name);
    std::fs::write(
        &config,
        edit(default.replace("resolution = [64, 64]", "resolution = [16, 16]")),
    )
    .unwrap();
    config
}

/// Synthesizes one state of the default config at 16 x 16 texels (where these tests' bounds
/// were measured; the default's 64 x 64 takes 16 times as long), changed by `edit`, into
/// `dir`; returns the state's manifest.
#[allow(dead_code)] // not every test binary synthesizes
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

/// Runs `btf resample MANIFEST --out STORE EXTRA...`.
#[allow(dead_code)] // not every test binary resamples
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
