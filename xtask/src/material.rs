//! `cargo xtask build-material` and `cargo xtask synth-capture`: the main job and a capture.

use crate::help::HELP;
use crate::run::*;
use std::path::PathBuf;

pub(crate) fn build_material(args: &[String]) -> Result<(), String> {
    let mut global = Vec::new();
    let mut build = vec!["build".to_owned()];
    let mut config = false;
    let mut it = args.iter();
    while let Some(arg) = it.next() {
        let mut value = |what: &str| {
            it.next()
                .cloned()
                .ok_or_else(|| format!("{arg} needs {what}"))
        };
        match arg.as_str() {
            "--jobs" => global.extend(["--jobs".to_owned(), value("a number")?]),
            "--out" => build.extend(["--out".to_owned(), absolute(&value("a folder")?)]),
            "--memory-budget" => build.extend([arg.clone(), value("a size")?]),
            "--parallel" => build.extend([arg.clone(), value("a number")?]),
            "--state" => build.extend([arg.clone(), value("a state name")?]),
            "--texel-rows" | "--texels" => {
                build.extend(["--texel-rows".into(), value("texel rows START..END")?])
            }
            "--stages" => build.extend([arg.clone(), value("stage kinds")?]),
            "--scratch" => build.extend([arg.clone(), absolute(&value("a folder")?)]),
            "--bands" => build.extend([arg.clone(), value("a number")?]),
            "--sbatch-args" => build.extend([arg.clone(), value("sbatch options")?]),
            "--force" | "--slurm" | "--submit" => build.push(arg.clone()),
            flag if flag.starts_with('-') => {
                return Err(format!("unknown option '{flag}'\n\n{HELP}"));
            }
            path if !config => {
                build.push(absolute(path));
                config = true;
            }
            extra => return Err(format!("unexpected argument '{extra}'")),
        }
    }
    if !config {
        return Err(format!("build-material needs a config file\n\n{HELP}"));
    }
    global.extend(build);
    btf(&global)
}

pub(crate) fn synth_capture(args: &[String]) -> Result<(), String> {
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
