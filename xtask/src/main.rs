//! `cargo xtask`: project automation in the cargo-xtask pattern. It stays thin: the real
//! work runs through the `btf` binary (`cargo run --release -p btf-cli -- ...`), so building
//! xtask compiles nothing but this file. Avoid adding dependencies.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

const HELP: &str = "\
cargo xtask <command>

Commands:
  synth-capture <config.toml> [--out DIR] [--state NAME]...
        Synthesize the DOME II capture of a material config's analytic material
        (default output: out/<config name>/capture), check every image, and write a
        PNG contact sheet per state (out/<config name>/preview-<state>.png).
  bench synth [config.toml]
        Time the synthesis of one state of a config (default: the embedded default
        material) on one worker and on all cores, and print images/s, the parallel
        speed-up (a ratio measured in the same run), output size and peak memory.
  test [ARGS...]
        The whole test gate: cargo test --workspace --release [ARGS...]
        (formatting, tidy checks, config parsing and all unit and integration tests).
  help
        This text.
";

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("synth-capture") => synth_capture(&args[1..]),
        Some("bench") => bench(&args[1..]),
        Some("test") => cargo(&["test", "--workspace", "--release"], &args[1..]),
        Some("help" | "--help" | "-h") | None => {
            print!("{HELP}");
            Ok(())
        }
        Some(other) => Err(format!("unknown command '{other}'\n\n{HELP}")),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(message) => {
            eprintln!("error: {message}");
            ExitCode::FAILURE
        }
    }
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask sits in the workspace")
        .to_owned()
}

/// Runs cargo in the workspace root with `args` followed by `extra`.
fn cargo(args: &[&str], extra: &[String]) -> Result<(), String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let status = Command::new(cargo)
        .current_dir(root())
        .args(args)
        .args(extra)
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("cargo {} failed ({status})", args.join(" ")))
    }
}

/// Runs `btf` (built in release mode) with `args`.
fn btf(args: &[String]) -> Result<(), String> {
    cargo(
        &["run", "--release", "--quiet", "-p", "btf-cli", "--"],
        args,
    )
}

fn synth_capture(args: &[String]) -> Result<(), String> {
    let mut config = None;
    let mut out = None;
    let mut states = Vec::new();
    let mut it = args.iter();
    while let Some(arg) = it.next() {
        match arg.as_str() {
            "--out" => out = Some(PathBuf::from(it.next().ok_or("--out needs a folder")?)),
            "--state" => states.push(it.next().ok_or("--state needs a name")?.clone()),
            flag if flag.starts_with('-') => {
                return Err(format!("unknown option '{flag}'\n\n{HELP}"));
            }
            path if config.is_none() => config = Some(PathBuf::from(path)),
            extra => return Err(format!("unexpected argument '{extra}'")),
        }
    }
    let config = config.ok_or_else(|| format!("synth-capture needs a config file\n\n{HELP}"))?;
    let config = if config.is_absolute() {
        config
    } else {
        std::env::current_dir().unwrap().join(config)
    };
    let name = config
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let material_dir = out.map(|o| {
        if o.is_absolute() {
            o
        } else {
            std::env::current_dir().unwrap().join(o)
        }
    });
    let material_dir = material_dir.unwrap_or_else(|| root().join("out").join(&name));
    let capture_dir = material_dir.join("capture");

    let mut synth = vec!["synth".to_owned(), config.display().to_string()];
    synth.extend(["--out".to_owned(), capture_dir.display().to_string()]);
    for s in &states {
        synth.extend(["--state".to_owned(), s.clone()]);
    }
    btf(&synth)?;

    let mut manifests: Vec<PathBuf> = std::fs::read_dir(&capture_dir)
        .map_err(|e| format!("cannot list '{}': {e}", capture_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path().join("manifest.toml")))
        .filter(|m| m.is_file())
        .filter(|m| {
            states.is_empty()
                || states
                    .iter()
                    .any(|s| m.parent().is_some_and(|p| p.ends_with(s)))
        })
        .collect();
    manifests.sort();
    let mut previews = Vec::new();
    for manifest in &manifests {
        let state = manifest
            .parent()
            .and_then(|p| p.file_name())
            .unwrap()
            .to_string_lossy()
            .into_owned();
        btf(&["check".into(), manifest.display().to_string()])?;
        let png = material_dir.join(format!("preview-{state}.png"));
        btf(&[
            "preview".into(),
            manifest.display().to_string(),
            "--out".into(),
            png.display().to_string(),
        ])?;
        previews.push(png);
    }
    println!("\ncapture:  {}", capture_dir.display());
    for m in &manifests {
        println!("manifest: {}", m.display());
    }
    for p in &previews {
        println!("preview:  {}", p.display());
    }
    Ok(())
}

fn bench(args: &[String]) -> Result<(), String> {
    match args.first().map(String::as_str) {
        Some("synth") => {}
        other => {
            return Err(format!(
                "unknown benchmark {other:?}; available: synth\n\n{HELP}"
            ));
        }
    }
    let config = args
        .get(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("configs/materials/velvet-default.toml"));
    // Build first so that compilation is not timed.
    cargo(&["build", "--release", "--quiet", "-p", "btf-cli"], &[])?;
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
