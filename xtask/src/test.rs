//! `cargo xtask test`: the system packages and web tools the tests need (Mesa's software
//! Vulkan driver, Chromium, the pinned npm test tools), installed where missing or named.

use crate::run::*;
use std::path::Path;
use std::process::Command;

/// Runs `btf` (built in release mode) with `args`.
/// The GPU tests run on Mesa's software Vulkan driver (lavapipe) where there is no GPU. If
/// it is missing, install it (as root, with apt-get), or say exactly what to do; with
/// `BTF_SKIP_GPU=1` the GPU tests skip and say so.
pub(crate) fn ensure_software_vulkan() -> Result<(), String> {
    let icd = Path::new("/usr/share/vulkan/icd.d");
    let has_driver = |name: &str| {
        std::fs::read_dir(icd).is_ok_and(|d| {
            d.flatten()
                .any(|e| e.file_name().to_string_lossy().starts_with(name))
        })
    };
    let has_xvfb = Path::new("/usr/bin/xvfb-run").exists();
    if std::env::var_os("BTF_SKIP_GPU").is_some() || (has_driver("lvp_icd") && has_xvfb) {
        return Ok(());
    }
    let install = "apt-get update && apt-get install -y libvulkan1 mesa-vulkan-drivers xvfb xauth";
    if is_root() && Path::new("/usr/bin/apt-get").exists() {
        println!("installing Mesa's software Vulkan driver for the GPU tests: {install}");
        let ok = Command::new("sh")
            .args([
                "-c",
                &format!("DEBIAN_FRONTEND=noninteractive {install} -qq"),
            ])
            .status()
            .is_ok_and(|s| s.success());
        if ok && has_driver("lvp_icd") && Path::new("/usr/bin/xvfb-run").exists() {
            return Ok(());
        }
    }
    Err(format!(
        "the GPU tests need Mesa's software Vulkan driver (lavapipe) and the viewer test an X \
         server (Xvfb), which are missing: run `sudo sh -c '{install}'`, or set BTF_SKIP_GPU=1 \
         to skip the GPU and viewer tests"
    ))
}

/// The web viewer's tests drive Debian's Chromium with playwright-core (web/package.json,
/// pinned in web/package-lock.json). Install Chromium (as root, with apt-get) and run
/// `npm ci` in web/ where they are missing, or say exactly what to do; with `BTF_SKIP_WEB=1`
/// the web viewer tests skip and say so.
pub(crate) fn ensure_web_tools() -> Result<(), String> {
    if std::env::var_os("BTF_SKIP_WEB").is_some() {
        return Ok(());
    }
    let chromium = Path::new("/usr/bin/chromium");
    let runs = |cmd: &str| {
        Command::new(cmd)
            .arg("--version")
            .output()
            .is_ok_and(|o| o.status.success())
    };
    let mut missing = Vec::new();
    if !chromium.exists() {
        missing.push("chromium");
    }
    if !runs("node") || !runs("npm") {
        missing.extend(["nodejs", "npm"]);
    }
    if !missing.is_empty() {
        let install = format!(
            "apt-get update && apt-get install -y --no-install-recommends {}",
            missing.join(" ")
        );
        if is_root() && Path::new("/usr/bin/apt-get").exists() {
            println!("installing what the web viewer tests need: {install}");
            let _ = Command::new("sh")
                .args([
                    "-c",
                    &format!("DEBIAN_FRONTEND=noninteractive {install} -qq"),
                ])
                .status();
        }
        if !chromium.exists() || !runs("node") || !runs("npm") {
            return Err(format!(
                "the web viewer tests need Debian's chromium, Node.js and npm, which are                  missing: run `sudo sh -c '{install}'`, or set BTF_SKIP_WEB=1 to skip them"
            ));
        }
    }
    let web = root().join("web");
    if !web
        .join("node_modules/playwright-core/package.json")
        .exists()
    {
        println!(
            "installing the web viewer's test tools: npm ci in web/ (playwright-core, pinned)"
        );
        let ok = Command::new("npm")
            .args(["ci", "--no-audit", "--no-fund", "--loglevel=error"])
            .current_dir(&web)
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            return Err(
                "`npm ci` in web/ failed (it fetches playwright-core from the npm registry):                  run it by hand to see why, or set BTF_SKIP_WEB=1 to skip the web viewer tests"
                    .into(),
            );
        }
    }
    Ok(())
}

/// The cluster test submits real `sbatch` jobs to a throw-away single-node SLURM cluster
/// (Debian's `slurm-wlm` and `munge`). Install them (as root, with apt-get) where missing, or
/// say exactly what to do; with `BTF_SKIP_SLURM=1` the cluster test skips and says so.
pub(crate) fn ensure_slurm() -> Result<(), String> {
    let present = || {
        ["sbatch", "slurmctld", "slurmd", "munged", "mungekey"]
            .iter()
            .all(|t| {
                ["/usr/bin", "/usr/sbin"]
                    .iter()
                    .any(|d| Path::new(d).join(t).exists())
            })
    };
    if std::env::var_os("BTF_SKIP_SLURM").is_some() || present() {
        return Ok(());
    }
    let install = "apt-get update && apt-get install -y --no-install-recommends slurm-wlm munge";
    if is_root() && Path::new("/usr/bin/apt-get").exists() {
        println!("installing SLURM and munge for the cluster test: {install}");
        let _ = Command::new("sh")
            .args([
                "-c",
                &format!("DEBIAN_FRONTEND=noninteractive {install} -qq"),
            ])
            .status();
        if present() {
            return Ok(());
        }
    }
    Err(format!(
        "the cluster test needs SLURM (slurm-wlm) and munge, which are missing: run `sudo sh -c \
         '{install}'`, or set BTF_SKIP_SLURM=1 to skip it"
    ))
}
