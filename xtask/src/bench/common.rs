//! What the benchmark drivers share: syntheses, bench lines, byte counts, free space.

use crate::run::*;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Free bytes on the file system holding `dir` (from `df`), if it can tell.
pub(crate) fn free_bytes(dir: &Path) -> Option<u64> {
    let out = Command::new("df")
        .args(["-B1", "--output=avail"])
        .arg(dir)
        .output()
        .ok()?;
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .nth(1)?
        .trim()
        .parse()
        .ok()
}

/// Synthesizes the `along` state of `config` into `cap`.
pub(crate) fn synth_along(config: &Path, cap: &Path) -> Result<String, String> {
    btf_output(&[
        "synth".into(),
        config.display().to_string(),
        "--out".into(),
        cap.display().to_string(),
        "--state".into(),
        "along".into(),
    ])
}

/// The key=value pairs of the `bench:` line of a btf run.
pub(crate) fn bench_fields(stdout: &str) -> Vec<(String, String)> {
    crate::bench_line::parse(stdout).into_iter().collect()
}

/// The value of `key` among a `bench:` line's fields, empty where the line has none.
pub(crate) fn field(fields: &[(String, String)], key: &str) -> String {
    fields
        .iter()
        .find(|(k, _)| k == key)
        .map(|(_, v)| v.clone())
        .unwrap_or_default()
}

/// Bytes of the files under `dir`, recursively.
pub(crate) fn walk_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| match e.file_type() {
                    Ok(t) if t.is_dir() => walk_bytes(&e.path()),
                    _ => e.metadata().map_or(0, |m| m.len()),
                })
                .sum()
        })
        .unwrap_or(0)
}

/// The default material config at the 16 x 16 texels the resampling and compression
/// benchmarks were measured at (the default itself is 64 x 64: 16 times the time), written
/// into `dir`.
pub(crate) fn default_at_16(dir: &Path) -> Result<PathBuf, String> {
    let text = std::fs::read_to_string(root().join("configs/materials/velvet-default.toml"))
        .map_err(|e| e.to_string())?;
    if !text.contains("resolution = [64, 64]") {
        return Err("configs/materials/velvet-default.toml: expected resolution = [64, 64]".into());
    }
    std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
    let path = dir.join("velvet-default-16.toml");
    std::fs::write(
        &path,
        text.replace("resolution = [64, 64]", "resolution = [16, 16]"),
    )
    .map_err(|e| e.to_string())?;
    Ok(path)
}

/// A measured material's config (`configs/materials/NAME.toml`) at 16 x 16 texels, as
/// [`default_at_16`], its tensor file named by absolute path, written into `dir`.
pub(crate) fn measured_at_16(dir: &Path, name: &str) -> Result<PathBuf, String> {
    let path = root().join(format!("configs/materials/{name}.toml"));
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    if !text.contains("resolution = [64, 64]") || !text.contains("\"../../testdata/") {
        return Err(format!(
            "{}: expected resolution = [64, 64] and a file under ../../testdata/",
            path.display()
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
    let out = dir.join(format!("{name}-16.toml"));
    let testdata = root().join("testdata");
    std::fs::write(
        &out,
        text.replace("resolution = [64, 64]", "resolution = [16, 16]")
            .replace("\"../../testdata/", &format!("\"{}/", testdata.display())),
    )
    .map_err(|e| e.to_string())?;
    Ok(out)
}
