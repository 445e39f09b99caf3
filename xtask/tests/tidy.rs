//! Tidy checks that keep the repository honest, run as part of `cargo test` (as in
//! rust-analyzer): formatting, module docs, dependency direction, and the test-data budget.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_owned()
}

fn files_with_ext(dir: &Path, ext: &str, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let name = p.file_name().unwrap().to_string_lossy().into_owned();
        if p.is_dir() {
            if name != "target" && !name.starts_with('.') && name != "out" {
                files_with_ext(&p, ext, out);
            }
        } else if p.extension().is_some_and(|x| x == ext) {
            out.push(p);
        }
    }
}

#[test]
fn code_is_formatted() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(root())
        .args(["fmt", "--all", "--", "--check"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "cargo fmt --check failed; run `cargo fmt --all`:\n{}",
        String::from_utf8_lossy(&out.stdout)
    );
}

#[test]
fn every_source_file_opens_with_a_module_doc() {
    let mut files = Vec::new();
    files_with_ext(&root().join("crates"), "rs", &mut files);
    files_with_ext(&root().join("xtask"), "rs", &mut files);
    assert!(files.len() > 10);
    let missing: Vec<String> = files
        .iter()
        .filter(|f| {
            !std::fs::read_to_string(f)
                .unwrap()
                .trim_start()
                .starts_with("//!")
        })
        .map(|f| f.strip_prefix(root()).unwrap().display().to_string())
        .collect();
    assert!(
        missing.is_empty(),
        "files without a leading //! doc: {missing:?}"
    );
}

/// Any workspace crate (the binary's entry).
const ANY: &[&str] = &["*"];

/// Workspace crates each crate may depend on: one direction, leaf first.
const ALLOWED_DEPS: &[(&str, &[&str])] = &[
    ("btf-core", &[]),
    ("btf-capture", &["btf-core"]),
    ("btf-synth", &["btf-core", "btf-capture"]),
    // Stage crates never depend on each other sideways, nor on the ground truth.
    ("btf-resample", &["btf-core", "btf-capture"]),
    ("btf-compress", &["btf-core"]),
    // The GPU products only multiply: the compressor's algebra stays in btf-compress.
    ("btf-compress-gpu", &["btf-compress"]),
    ("btf-merge", &["btf-core"]),
    ("btf-render", &["btf-core", "btf-merge"]),
    // The staged build runs every stage (as `btf` processes) and reads the synthetic
    // config to plan the synthesis (in alphabetical order, as the lists below).
    (
        "btf-build",
        &[
            "btf-capture",
            "btf-compress",
            "btf-core",
            "btf-merge",
            "btf-render",
            "btf-resample",
            "btf-synth",
        ],
    ),
    // Measurement against the analytic truth: with btf-build, the only library on btf-synth.
    (
        "btf-eval",
        &[
            "btf-capture",
            "btf-core",
            "btf-merge",
            "btf-render",
            "btf-resample",
            "btf-synth",
        ],
    ),
    // The viewer's server and site writer read materials and scenes, nothing of the build.
    ("btf-web", &["btf-core", "btf-merge", "btf-render"]),
    // Only the binary ties the stages, the build and the ground truth together: it is the
    // top of the graph, so it may depend on any of them (nothing may depend on it).
    ("btf-cli", ANY),
];

#[test]
fn dependencies_point_one_way() {
    let mut crates: Vec<PathBuf> = std::fs::read_dir(root().join("crates"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .collect();
    crates.sort();
    for dir in crates {
        let name = dir.file_name().unwrap().to_string_lossy().into_owned();
        let allowed = ALLOWED_DEPS
            .iter()
            .find(|(n, _)| *n == name)
            .unwrap_or_else(|| {
                panic!("crate {name} has no entry in ALLOWED_DEPS: decide where it sits")
            })
            .1;
        let manifest = std::fs::read_to_string(dir.join("Cargo.toml")).unwrap();
        for line in manifest.lines() {
            let dep = line.split(['.', ' ', '=']).next().unwrap_or("");
            if dep.starts_with("btf-") && dep != name {
                assert!(
                    dep != "btf-cli" && (allowed == ANY || allowed.contains(&dep)),
                    "{name} must not depend on {dep}"
                );
            }
        }
        assert!(
            manifest.contains("[lints]\nworkspace = true"),
            "{name} must use the workspace lints"
        );
    }
    // xtask builds in seconds: no dependencies at all.
    let xtask = std::fs::read_to_string(root().join("xtask/Cargo.toml")).unwrap();
    let deps = xtask.split("[dependencies]").nth(1).unwrap_or("");
    let deps = deps.split("\n[").next().unwrap();
    assert!(
        deps.lines()
            .all(|l| l.trim().is_empty() || l.starts_with('#')),
        "xtask has dependencies: {deps}"
    );
}

#[test]
fn test_data_is_small_and_documented() {
    let dir = root().join("testdata");
    let readme = std::fs::read_to_string(dir.join("README.md"))
        .expect("testdata/README.md documents the fixtures");
    let mut files = Vec::new();
    for ext in ["toml", "exr", "png", "btf", "txt", "bin", "bsdf"] {
        files_with_ext(&dir, ext, &mut files);
    }
    let total: u64 = files
        .iter()
        .map(|f| std::fs::metadata(f).unwrap().len())
        .sum();
    // 2 MB of fixtures of our own, and the four measured BRDFs of the RGL database
    // (0.66 MB each, CC0): the one real reflectance the simulator renders.
    assert!(
        total < 4_700_000,
        "testdata holds {total} bytes; the budget is 4.7 MB"
    );
    for f in &files {
        let rel = f.strip_prefix(&dir).unwrap().display().to_string();
        assert!(
            readme.contains(&rel),
            "testdata/{rel} is not described in testdata/README.md"
        );
    }
}
