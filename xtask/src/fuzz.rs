//! `cargo xtask fuzz`: every cargo-fuzz target for a bounded time.

use crate::run::*;
use std::process::Command;

pub(crate) const FUZZ_TARGETS: [&str; 8] = [
    "dfmf",
    "material",
    "manifest",
    "config",
    "exr",
    "scene",
    "height_map",
    "http_head",
];

pub(crate) fn fuzz(args: &[String]) -> Result<(), String> {
    let mut seconds = 60u32;
    let mut targets = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--seconds" => {
                seconds = it
                    .next()
                    .and_then(|s| s.parse().ok())
                    .ok_or("--seconds needs a number")?;
            }
            t if FUZZ_TARGETS.contains(&t) => targets.push(t.to_owned()),
            other => {
                return Err(format!(
                    "unknown fuzz target '{other}'; the targets are {FUZZ_TARGETS:?}"
                ));
            }
        }
    }
    if targets.is_empty() {
        targets = FUZZ_TARGETS.iter().map(|s| s.to_string()).collect();
    }
    let run = |cmd: &mut Command, what: &str| -> Result<(), String> {
        let status = cmd
            .status()
            .map_err(|e| format!("cannot run {what}: {e}"))?;
        if status.success() {
            Ok(())
        } else {
            Err(format!("{what} failed ({status})"))
        }
    };
    let has_nightly = Command::new("rustup")
        .args(["run", "nightly", "rustc", "--version"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_nightly {
        run(
            Command::new("rustup").args([
                "toolchain",
                "install",
                "nightly",
                "--profile",
                "minimal",
            ]),
            "rustup toolchain install nightly",
        )?;
    }
    let has_fuzz = Command::new("cargo")
        .args(["fuzz", "--version"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_fuzz {
        run(
            Command::new("cargo").args(["install", "cargo-fuzz", "--locked"]),
            "cargo install cargo-fuzz",
        )?;
    }
    let dir = root().join("fuzz");
    for t in &targets {
        std::fs::create_dir_all(dir.join("work").join(t)).map_err(|e| e.to_string())?;
        println!("fuzzing '{t}' for {seconds} s");
        run(
            Command::new("cargo")
                .current_dir(&dir)
                // New inputs go to work/ (ignored by git); the committed seeds are read too.
                .args([
                    "+nightly",
                    "fuzz",
                    "run",
                    t,
                    &format!("work/{t}"),
                    &format!("corpus/{t}"),
                    "--",
                ])
                .arg(format!("-max_total_time={seconds}"))
                .arg("-rss_limit_mb=2048")
                .arg("-timeout=10"),
            &format!("cargo fuzz run {t}"),
        )?;
    }
    println!("no crash in {} targets x {seconds} s", targets.len());
    Ok(())
}
