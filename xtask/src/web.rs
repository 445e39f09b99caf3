//! `cargo xtask web` and `cargo xtask bench web`: the browser viewer, served or measured.

use crate::material::build_material;
use crate::run::*;
use crate::test::ensure_web_tools;
use std::process::Command;

/// `cargo xtask bench web`: the browser viewer loading a paper-sized material (900 x 400
/// texels, 50/8/8, three states: bench_render's) progressively against the whole file at
/// once, on loopback and at 50 Mbit/s, in headless Chromium on SwiftShader
/// (web/test/bench.mjs writes target/bench-web/report.md).
pub(crate) fn bench_web() -> Result<(), String> {
    ensure_web_tools()?;
    let out = root().join("target/bench-web");
    build_btf()?;
    cargo(
        BENCH_RENDER,
        &[
            "--".to_owned(),
            "--material-only".to_owned(),
            "--out".to_owned(),
            out.display().to_string(),
        ],
    )?;
    let material = out.join("test.material");
    let scene = out.join("scene.toml");
    let plane = std::fs::read_to_string(root().join("configs/scenes/velvet-plane.toml"))
        .map_err(|e| e.to_string())?;
    let text: String = plane
        .lines()
        .map(|l| {
            if l.starts_with("material =") {
                format!("material = \"{}\"", material.display())
            } else if l.starts_with("resolution =") {
                "resolution = [640, 480]".to_owned()
            } else {
                l.to_owned()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&scene, text).map_err(|e| e.to_string())?;
    let mut server = Command::new(root().join("target/release/btf"))
        .args([
            "web",
            &material.display().to_string(),
            "--port",
            "0",
            "--scene",
        ])
        .arg(&scene)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start btf web: {e}"))?;
    let mut line = String::new();
    let read = std::io::BufRead::read_line(
        &mut std::io::BufReader::new(server.stdout.take().expect("piped")),
        &mut line,
    );
    let url = line
        .split_whitespace()
        .find(|w| w.starts_with("http://"))
        .map(str::to_owned);
    let result = match (read, url) {
        (Ok(_), Some(url)) => {
            let job = format!(
                "{{\"chromium\": \"/usr/bin/chromium\", \"url\": \"{url}\", \"out\": \"{}\", \"frames\": 3, \"runs\": [\
                 {{\"name\": \"whole file\", \"query\": \"?whole=1&strokes=0\"}},\
                 {{\"name\": \"progressive\", \"query\": \"?strokes=0\"}},\
                 {{\"name\": \"whole file\", \"query\": \"?whole=1&strokes=0\", \"mbit\": 50}},\
                 {{\"name\": \"progressive\", \"query\": \"?strokes=0\", \"mbit\": 50}}]}}",
                out.join("report.json").display()
            );
            let job_path = out.join("job.json");
            std::fs::write(&job_path, job).map_err(|e| e.to_string())?;
            let ok = Command::new("node")
                .arg(root().join("web/test/bench.mjs"))
                .arg(&job_path)
                .current_dir(root().join("web"))
                .status()
                .is_ok_and(|s| s.success());
            if ok {
                println!("wrote {}", out.join("report.md").display());
                Ok(())
            } else {
                Err("the browser benchmark failed (its output is above)".into())
            }
        }
        _ => Err(format!("btf web printed no address: '{line}'")),
    };
    let _ = server.kill();
    let _ = server.wait();
    result
}

/// `cargo xtask web [MATERIAL] [btf web flags]`: the default material (built first when
/// missing) unless one is named, served by `btf web`.
pub(crate) fn web(args: &[String]) -> Result<(), String> {
    let (material, rest) = match args.first() {
        Some(a) if !a.starts_with('-') => (absolute(a), &args[1..]),
        _ => {
            let default = root().join("out/velvet-default/velvet-default.material");
            if !default.exists() {
                println!(
                    "{} is missing: building the default material first",
                    default.display()
                );
                build_material(&[root()
                    .join("configs/materials/velvet-default.toml")
                    .display()
                    .to_string()])?;
            }
            (default.display().to_string(), args)
        }
    };
    let mut btf_args = vec!["web".to_owned(), material];
    let mut it = rest.iter();
    while let Some(a) = it.next() {
        btf_args.push(a.clone());
        if matches!(a.as_str(), "--scene" | "--out") {
            btf_args.push(absolute(
                it.next().ok_or_else(|| format!("{a} needs a path"))?,
            ));
        }
    }
    btf(&btf_args)
}
