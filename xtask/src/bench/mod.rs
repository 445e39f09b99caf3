//! `cargo xtask bench`: the benchmark drivers, one module per stage.

mod common;
mod compress;
mod recolour;
mod resample;

use crate::help::HELP;
use crate::run::*;
use crate::test::ensure_software_vulkan;
use crate::web::bench_web;
pub(crate) use compress::report_compress;
use compress::*;
use resample::*;
use std::path::PathBuf;
use std::process::Command;

pub(crate) fn bench(args: &[String]) -> Result<(), String> {
    match args.first().map(String::as_str) {
        Some("synth") => {}
        Some("resample") if args.iter().any(|a| a == "--relief") => return bench_relief(),
        Some("resample") if args.iter().any(|a| a == "--scale") => return bench_scale(),
        Some("resample") if args.iter().any(|a| a == "--measured-builds") => {
            return measured_builds_alone();
        }
        Some("resample") => {
            return bench_resample(
                args.iter().any(|a| a == "--full"),
                args.iter().any(|a| a == "--measured"),
            );
        }
        Some("compress") => return bench_compress(&args[1..]),
        Some("recolour") => return recolour::bench_recolour(),
        Some("web") => return bench_web(),
        Some("render") => {
            ensure_software_vulkan()?;
            quiet_mesa();
            let mut extra = vec!["--".to_owned()];
            extra.extend(args[1..].iter().cloned());
            return cargo(BENCH_RENDER, &extra);
        }
        other => {
            return Err(format!(
                "unknown benchmark {other:?}; available: synth, resample, compress, recolour, render, web\n\n{HELP}"
            ));
        }
    }
    let config = args
        .get(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("configs/materials/velvet-default.toml"));
    // Build first so that compilation is not timed.
    build_btf()?;
    let exe = root().join("target/release/btf");
    let out_dir = root().join("target/bench-synth");
    let mut times = Vec::new();
    for jobs in ["1", "0"] {
        let _ = std::fs::remove_dir_all(&out_dir);
        let mut cmd = Command::new(&exe);
        if jobs != "0" {
            cmd.args(["--jobs", jobs]);
        }
        let start = std::time::Instant::now();
        let out = cmd
            .args([
                "synth",
                &config.display().to_string(),
                "--out",
                &out_dir.display().to_string(),
                "--state",
                "along",
            ])
            .output()
            .map_err(|e| format!("cannot run btf: {e}"))?;
        let secs = start.elapsed().as_secs_f64();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        if !out.status.success() {
            return Err(format!(
                "btf synth failed:\n{text}{}",
                String::from_utf8_lossy(&out.stderr)
            ));
        }
        let label = if jobs == "1" {
            "1 worker".to_owned()
        } else {
            "all cores".to_owned()
        };
        println!("{label:>10}: {secs:.2} s wall");
        for line in text
            .lines()
            .filter(|l| l.starts_with("wrote") || l.starts_with("peak"))
        {
            println!("            {line}");
        }
        times.push(secs);
    }
    println!(
        "parallel speed-up (1 worker / all cores): {:.2}x",
        times[0] / times[1]
    );
    let _ = std::fs::remove_dir_all(&out_dir);
    Ok(())
}
