//! `cargo xtask`: project automation in the cargo-xtask pattern. It stays thin: the real
//! work runs through the `btf` binary (`cargo run --release -p btf-cli -- ...`), so building
//! xtask compiles nothing but this file. Avoid adding dependencies.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

const HELP: &str = "\
cargo xtask <command>

Commands:
  build-material <config.toml> [--out DIR] [--jobs N] [--parallel N] [--memory-budget SIZE] [--force]
                 [--state NAME]... [--texels START..END]
        The whole pipeline for one material (the README's main job): per state
        synthesize (synthetic configs) -> resample -> compress; then merge, previews,
        a component sweep and a report (default output: out/<name>/). Cached: a rerun
        does only what changed settings need. With --state, build only those states'
        DFMF files (one job per state); a later run without --state merges them.
        With one --state and --texels, resample only those texel rows of it (one job
        per band); a later run without --texels compresses every band together.
  synth-capture <config.toml> [--out DIR] [--state NAME]...
        Synthesize the DOME II capture of a material config's analytic material
        (default output: out/<config name>/capture), check every image, and write a
        PNG contact sheet per state (out/<config name>/preview-<state>.png).
  bench resample --scale
        Lab scale: the 'along' state with realistic images (4 turntable steps x 11 x 198 =
        8712 images of 384 x 384, half ZIP; 32 x 32 texels) resampled at budgets whose
        tile counts are a real state's (52 272 images, 900 x 400 texels) at 16 to 1 GiB:
        tiles against buckets, passes, bytes read, scratch bytes, wall time against one
        plain read of the images (btf check), peak RSS, and whether the store is the same;
        writes target/bench-resample-scale/report.md and .csv (about 10 minutes on 2 cores).
  bench resample --relief
        The default material on a sample with relief (waves of 1 and 2 mm) against the
        flat sample: error per view ring through the height map and with the flat
        assumption, samples the relief hides, and the run time of both at 64 x 64.
  bench resample [--full]
        The resampling ablation: the 'along' state of the default and the shiny material
        (configs/materials/velvet-shiny.toml) captured with 4, 12 and 24 turntable steps,
        resampled with every interpolation method (the separable baseline, each new part
        alone, all together, and the other blended quantities), and with sensor noise at 4
        steps; writes target/bench-resample/report.md and .csv (seconds, time per image
        against the baseline of the same capture, relative RMSE against the analytic truth
        overall, central, edge, per view and light ring, reciprocity residual), rings.csv,
        floor.md (where the error comes from: btf resample-floor) and one error-against-
        run-time plot per material. With --full, also the benchmark-scale dome2-full
        capture (about 2 GB, minutes).
  bench compress [--resolution WxH | --store STATE.resampled] [--dir DIR] [--gpu] [--quick]
        Compression at scale: a resampled store of WxH texels (default 400x400, UBO2014's;
        44 GB of f32 at 151 x 151) with a known spectrum (btf make-store), then btf compress
        at 50/8/8 with every method and precision (q = 2 f64 separate passes as in the first
        release, q = 2 f64 fused, q = 1 and q = 2 f32 fused, single-pass; --quick: the
        default, q = 2 f32 and single-pass), each after one plain read
        of the store: seconds, passes, ratio to the read, disk- or compute-bound, peak
        memory, achieved against optimal error and the sampled RGB error with its interval
        (DIR/bench-WxH.md, .csv and an error-against-time .png). --store runs the variants
        on an existing resampled state instead (a real spectrum; its optimum from an exact
        run first, DIR/bench-STEM.*). --gpu adds the q = 1 and
        q = 2 runs with --device gpu. Says how much disk is missing when the store does not
        fit; deletes the store afterwards.
  bench render [--quick]
        Frame times of the renderer for a 900 x 400 material at 50/8/8 (three states), idle
        and while painting, one light and eight, at 1280 x 720 and 1920 x 1080, on the GPU
        (Mesa's software driver without one) and the CPU reference in the same run; texture
        bytes fetched per fragment (target/bench-render/report.md).
  bench web
        The browser viewer in headless Chromium (WebGPU on SwiftShader) loading a
        paper-sized material (900 x 400 texels, 50/8/8, three states) progressively
        against the whole file at once, on loopback and at 50 Mbit/s (DevTools' network
        emulation): first frame, bytes before it, all components, frame time
        (target/bench-web/report.md; a few minutes).
  bench synth [config.toml]
        Time the synthesis of one state of a config (default: the embedded default
        material) on one worker and on all cores, and print images/s, the parallel
        speed-up (a ratio measured in the same run), output size and peak memory.
  report compress
        Sweep components per channel, power iterations and method on the default
        synthetic state ('along', resampled first) and write the table of error against
        run time (target/report-compress/report.md and .csv): per-channel relative
        Frobenius error against the optimal rank-k error (Eckart-Young, from the exact
        SVD), and the decoded RGB error against the uncompressed data and the truth.
  fuzz [--seconds N] [TARGET...]
        Run the fuzz targets (fuzz/: dfmf, material, manifest, config, exr) for N seconds
        each (default 60) with cargo-fuzz on nightly, installing both if missing, from the
        committed seeds (fuzz/corpus/<target>/). Inputs that grow coverage land in
        fuzz/work/<target>/ (not committed), crashes in fuzz/artifacts/; after a fix, copy
        a crash into fuzz/regressions/<target>/ (replayed by the tests).
  test [ARGS...]
        The whole test gate: cargo test --workspace --release [ARGS...]
        (formatting, tidy checks, config parsing and all unit and integration tests).
  test --fast [ARGS...]
        The quick tier while working: every crate's unit tests and the tidy checks in the
        dev profile, with debug assertions and overflow checks on. .ci/run runs the full
        gate.
  web [MATERIAL] [--scene SCENE] [--port N] [--bind ADDR] [--out DIR]
        The browser viewer (web/: WebGPU, drawing with shaders/render.wgsl itself) on
        http://127.0.0.1:8080/ with MATERIAL (default: the default material,
        out/velvet-default/velvet-default.material, built first if missing) and SCENE
        (default: configs/scenes/velvet-plane.toml), the material served with HTTP range
        requests for progressive loading. --out DIR writes the static site instead.
        The page needs no build step; runs `btf web`.
  help
        This text.
";

#[path = "../../crates/btf-cli/src/bench_line.rs"]
mod bench_line;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("build-material") => build_material(&args[1..]),
        Some("synth-capture") => synth_capture(&args[1..]),
        Some("bench") => bench(&args[1..]),
        Some("report") if args.get(1).map(String::as_str) == Some("compress") => report_compress(),
        Some("fuzz") => fuzz(&args[1..]),
        Some("web") => web(&args[1..]),
        Some("test") if args.get(1).map(String::as_str) == Some("--fast") => {
            // The quick tier: every crate's unit tests and the tidy checks in the dev
            // profile, where debug assertions and overflow checks are on (the release gate
            // has neither); the slow end-to-end tests stay in the full gate.
            ensure_software_vulkan().and_then(|()| {
                quiet_mesa();
                cargo(&["test", "--workspace", "--lib", "--bins"], &args[2..])?;
                cargo(&["test", "-p", "xtask", "--test", "tidy"], &[])
            })
        }
        Some("test") => ensure_software_vulkan().and_then(|()| {
            quiet_mesa();
            ensure_web_tools()?;
            cargo(&["test", "--workspace", "--release"], &args[1..])
        }),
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
    let mut cmd = Command::new(cargo);
    cmd.current_dir(root()).args(args).args(extra);
    EXTRA_ENV.with(|e| {
        for (k, v) in e.borrow().iter() {
            cmd.env(k, v);
        }
    });
    let status = cmd.status().map_err(|e| format!("cannot run cargo: {e}"))?;
    if status.success() {
        Ok(())
    } else {
        Err(format!("cargo {} failed ({status})", args.join(" ")))
    }
}

/// Runs `btf` (built in release mode) with `args`.
/// The GPU tests run on Mesa's software Vulkan driver (lavapipe) where there is no GPU. If
/// it is missing, install it (as root, with apt-get), or say exactly what to do; with
/// `BTF_SKIP_GPU=1` the GPU tests skip and say so.
fn ensure_software_vulkan() -> Result<(), String> {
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

/// Whether this runs as root (who may install system packages).
fn is_root() -> bool {
    Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0")
}

/// `cargo run` of the renderer's benchmark example (`crates/btf-render/examples/bench_render.rs`).
const BENCH_RENDER: &[&str] = &[
    "run",
    "--release",
    "--quiet",
    "-p",
    "btf-render",
    "--example",
    "bench_render",
];

/// The web viewer's tests drive Debian's Chromium with playwright-core (web/package.json,
/// pinned in web/package-lock.json). Install Chromium (as root, with apt-get) and run
/// `npm ci` in web/ where they are missing, or say exactly what to do; with `BTF_SKIP_WEB=1`
/// the web viewer tests skip and say so.
fn ensure_web_tools() -> Result<(), String> {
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

/// `cargo xtask bench web`: the browser viewer loading a paper-sized material (900 x 400
/// texels, 50/8/8, three states: bench_render's) progressively against the whole file at
/// once, on loopback and at 50 Mbit/s, in headless Chromium on SwiftShader
/// (web/test/bench.mjs writes target/bench-web/report.md).
fn bench_web() -> Result<(), String> {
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
fn web(args: &[String]) -> Result<(), String> {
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

/// `btf compress` flags of the first release's passes (q = 2, p = 10, f64, separate), the
/// baseline of both compression benchmarks.
const FIRST_RELEASE_FLAGS: &[&str] = &[
    "--power-iterations",
    "2",
    "--oversampling",
    "10",
    "--precision",
    "f64",
    "--passes",
    "separate",
];

/// The compression variants `cargo xtask bench compress` times, with `btf compress` flags,
/// and whether `--quick` keeps them.
const COMPRESS_VARIANTS: [(&str, &[&str], bool); 6] = [
    (
        "q=2 p=10 f64 separate (the first release's passes)",
        FIRST_RELEASE_FLAGS,
        false,
    ),
    (
        "q=2 p=10 f64 fused",
        &[
            "--power-iterations",
            "2",
            "--oversampling",
            "10",
            "--precision",
            "f64",
        ],
        false,
    ),
    (
        "q=2 p=10 f32 fused",
        &["--power-iterations", "2", "--oversampling", "10"],
        true,
    ),
    ("q=1 p=10 f32 fused", &["--oversampling", "10"], false),
    ("q=1 p=20 f32 fused (default)", &[], true),
    ("single-pass f32", &["--method", "single-pass"], true),
];
// The single-pass rows' Frobenius errors are sketched estimates (about 15 % standard
// error); the RGB column is measured over a stratified texel subset for every row.

/// With `--gpu`: the same passes on the GPU (any wgpu adapter; Mesa's software driver
/// without one, which is far slower than the CPU path).
const GPU_VARIANTS: [(&str, &[&str], bool); 2] = [
    ("q=1 p=20 gpu fused", &["--device", "gpu"], true),
    (
        "q=2 p=10 gpu fused",
        &[
            "--device",
            "gpu",
            "--power-iterations",
            "2",
            "--oversampling",
            "10",
        ],
        true,
    ),
];

/// Free bytes on the file system holding `dir` (from `df`), if it can tell.
fn free_bytes(dir: &Path) -> Option<u64> {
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

fn bench_compress(args: &[String]) -> Result<(), String> {
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let resolution = value("--resolution").unwrap_or_else(|| "400x400".into());
    let dir = value("--dir").map_or_else(|| root().join("target/bench-compress"), PathBuf::from);
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    // --store: an existing resampled state (a real spectrum) instead of a made one; its optimal
    // errors come from an exact run first.
    let given = value("--store").map(PathBuf::from);
    let label = match &given {
        Some(p) => p
            .file_stem()
            .map_or("store".into(), |s| s.to_string_lossy().into_owned()),
        None => resolution.clone(),
    };
    if given.is_none() {
        let texels: u64 = resolution
            .split('x')
            .map(|v| {
                v.parse::<u64>()
                    .map_err(|_| format!("--resolution {resolution}: expected WxH"))
            })
            .product::<Result<u64, String>>()?;
        // 151 x 151 angles x 3 channels of f32, and a margin for the DFMF file and the header.
        let needed = texels * 22_801 * 3 * 4 + (1 << 30);
        if let Some(free) = free_bytes(&dir)
            && free < needed
        {
            return Err(format!(
                "a {resolution} f32 store needs {:.1} GB in '{}', which has {:.1} GB free: {:.1} GB are missing \
                 (pass --dir on a disk with room)",
                needed as f64 / 1e9,
                dir.display(),
                free as f64 / 1e9,
                (needed - free) as f64 / 1e9
            ));
        }
    }
    build_btf()?;
    let store = given
        .clone()
        .unwrap_or_else(|| dir.join(format!("bench-{resolution}.resampled")));
    let s = |p: &Path| p.display().to_string();
    let out = s(&dir.join(format!("bench-{label}.btf")));
    let opt: Result<[f64; 3], String> = if given.is_some() {
        btf_output(&[
            "compress".into(),
            s(&store),
            "--out".into(),
            out.clone(),
            "--method".into(),
            "exact".into(),
        ])
        .map(|stdout| {
            let f = bench_fields(&stdout);
            ["Y", "U", "V"].map(|c| {
                f.iter()
                    .find(|(k, _)| *k == format!("rel_frob_{c}"))
                    .and_then(|(_, v)| v.parse().ok())
                    .unwrap_or(f64::NAN)
            })
        })
    } else {
        btf_output(&[
            "make-store".into(),
            "--resolution".into(),
            resolution.clone(),
            "--out".into(),
            s(&store),
        ])
        .map(|made| {
            print!("{made}");
            // "optimal relative errors at 50/8/8: Y 7.9452e-3, U ..., V ...".
            let optimal = |c: &str| -> f64 {
                made.split(&format!(" {c} "))
                    .nth(1)
                    .and_then(|t| t.split([',', ' ', '\n']).next())
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(f64::NAN)
            };
            ["Y", "U", "V"].map(optimal)
        })
    };
    let result = opt.and_then(|opt| {
        println!(
            "optimal relative errors: Y {:.4e}, U {:.4e}, V {:.4e}",
            opt[0], opt[1], opt[2]
        );
        let mut rows = Vec::new();
        let mut variants = COMPRESS_VARIANTS.to_vec();
        if args.iter().any(|a| a == "--gpu") {
            variants.extend(GPU_VARIANTS);
        }
        let quick = args.iter().any(|a| a == "--quick");
        for (name, extra, _) in variants.into_iter().filter(|v| v.2 || !quick) {
            let mut args: Vec<String> = ["compress", &s(&store), "--out", &out, "--baseline-read"]
                .iter()
                .map(|a| a.to_string())
                .collect();
            args.extend(extra.iter().map(|a| a.to_string()));
            let stdout = btf_output(&args)?;
            let f = bench_fields(&stdout);
            let get = |key: &str| {
                f.iter()
                    .find(|(k, _)| k == key)
                    .map(|(_, v)| v.clone())
                    .unwrap_or_default()
            };
            let num = |key: &str| get(key).parse::<f64>().unwrap_or(f64::NAN);
            let ratio = |c: usize, key: &str| format!("{:.4}", num(key) / opt[c]);
            println!(
                "{name:<28} {} s, {} passes, {}x one read, {}-bound",
                get("seconds"),
                get("passes"),
                get("ratio_to_read_once"),
                get("bound")
            );
            rows.push(vec![
                name.to_owned(),
                get("passes"),
                get("read_once_seconds"),
                get("seconds"),
                get("ratio_to_read_once"),
                get("bound"),
                get("read_seconds"),
                get("compute_seconds"),
                get("wait_seconds"),
                get("peak_rss_mb"),
                get("rel_frob_Y"),
                ratio(0, "rel_frob_Y"),
                // On a log axis: at least 1e-3 % (a sketch wider than the rank is exact).
                format!(
                    "{:.4}",
                    ((num("rel_frob_Y") / opt[0] - 1.0) * 100.0).max(1e-3)
                ),
                ratio(1, "rel_frob_U"),
                ratio(2, "rel_frob_V"),
                format!(
                    "{} ({} to {})",
                    get("rel_rmse_vs_resampled"),
                    get("rel_rmse_vs_resampled_lo95"),
                    get("rel_rmse_vs_resampled_hi95")
                ),
                get("precision"),
            ]);
        }
        let header = [
            "method",
            "passes",
            "one read s",
            "compression s",
            "ratio to one read",
            "bound",
            "reading s",
            "computing s",
            "waiting s",
            "peak RSS MiB",
            "Y error",
            "Y achieved/optimal",
            "Y above optimal %",
            "U achieved/optimal",
            "V achieved/optimal",
            "RGB vs store (95 %)",
            "precision Y,U,V",
        ];
        let md = write_named_table(&dir, &format!("bench-{label}"), &header, &rows)?;
        btf_output(&[
            "plot".into(),
            s(&dir.join(format!("bench-{label}.csv"))),
            "--x".into(),
            "ratio to one read".into(),
            "--y".into(),
            "Y above optimal %".into(),
            "--series".into(),
            "method".into(),
            "--title".into(),
            format!("COMPRESSION OF {label}: Y ERROR ABOVE OPTIMAL (%) AGAINST TIME / ONE READ"),
            "--log-y".into(),
            "--out".into(),
            s(&dir.join(format!("bench-{label}.png"))),
        ])?;
        println!(
            "\n{md}\nwritten: {}",
            dir.join(format!("bench-{label}.md")).display()
        );
        Ok(())
    });
    if given.is_none() {
        let _ = std::fs::remove_file(&store);
    }
    result
}

const FUZZ_TARGETS: [&str; 8] = [
    "dfmf",
    "material",
    "manifest",
    "config",
    "exr",
    "scene",
    "height_map",
    "http_head",
];

fn fuzz(args: &[String]) -> Result<(), String> {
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

/// Mesa warns on every device when XDG_RUNTIME_DIR is unset; point it at a private folder.
fn quiet_mesa() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_none() {
        let dir = root().join("target").join("xdg-runtime");
        if std::fs::create_dir_all(&dir).is_ok() {
            let _ = Command::new("chmod").arg("700").arg(&dir).status();
            child_env("XDG_RUNTIME_DIR", &dir);
        }
    }
}

/// Sets a variable for the children xtask starts (`std::env::set_var` would need `unsafe`
/// in edition 2024, which the workspace forbids).
fn child_env(key: &str, value: &Path) {
    EXTRA_ENV.with(|e| {
        e.borrow_mut()
            .push((key.to_owned(), value.display().to_string()))
    });
}

thread_local! {
    static EXTRA_ENV: std::cell::RefCell<Vec<(String, String)>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Builds `btf` in release mode. The first time (no binary yet) cargo shows its progress
/// and a line says how long it takes; afterwards it is quiet (a rebuild takes seconds).
fn build_btf() -> Result<(), String> {
    if root().join("target/release/btf").is_file() {
        return cargo(&["build", "--release", "--quiet", "-p", "btf-cli"], &[]);
    }
    eprintln!(
        "compiling btf in release mode: the first compile takes 10 to 15 minutes on 2 cores \
         (later runs take seconds)"
    );
    cargo(&["build", "--release", "-p", "btf-cli"], &[])
}

fn btf(args: &[String]) -> Result<(), String> {
    build_btf()?;
    cargo(
        &["run", "--release", "--quiet", "-p", "btf-cli", "--"],
        args,
    )
}

/// Makes a path given relative to where xtask was started absolute (cargo runs `btf` in the
/// workspace root).
fn absolute(path: &str) -> String {
    let p = Path::new(path);
    if p.is_absolute() {
        path.to_owned()
    } else {
        std::env::current_dir()
            .map(|d| d.join(p).display().to_string())
            .unwrap_or_else(|_| path.to_owned())
    }
}

fn build_material(args: &[String]) -> Result<(), String> {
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
            "--texels" => build.extend([arg.clone(), value("texel rows START..END")?]),
            "--force" => build.push(arg.clone()),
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
        Some("resample") if args.iter().any(|a| a == "--relief") => return bench_relief(),
        Some("resample") if args.iter().any(|a| a == "--scale") => return bench_scale(),
        Some("resample") => return bench_resample(args.iter().any(|a| a == "--full")),
        Some("compress") => return bench_compress(&args[1..]),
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
                "unknown benchmark {other:?}; available: synth, resample, compress, render, web\n\n{HELP}"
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

/// Runs the release `btf` binary and returns its stdout, failing with its output.
fn btf_output(args: &[String]) -> Result<String, String> {
    let exe = root().join("target/release/btf");
    let out = Command::new(&exe)
        .args(args)
        .output()
        .map_err(|e| format!("cannot run {}: {e}", exe.display()))?;
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    if !out.status.success() {
        return Err(format!(
            "btf {} failed:\n{stdout}{}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    Ok(stdout)
}

/// Synthesizes the `along` state of `config` into `cap`.
fn synth_along(config: &Path, cap: &Path) -> Result<String, String> {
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
fn bench_fields(stdout: &str) -> Vec<(String, String)> {
    bench_line::parse(stdout).into_iter().collect()
}

/// The interpolation methods of the resampling ablation: (label, btf resample flags). The
/// first is the first release's scheme, the baseline every row's time is compared with.
const RESAMPLE_METHODS: [(&str, [&str; 3]); 7] = [
    ("separable (baseline)", ["separable", "off", "rho"]),
    ("f_r alone", ["separable", "off", "fr"]),
    ("aligned + f_r", ["aligned", "off", "fr"]),
    ("reciprocity alone", ["separable", "on", "rho"]),
    (
        "all: aligned + reciprocity + f_r (default)",
        ["aligned", "on", "fr"],
    ),
    ("all, on log f_r", ["aligned", "on", "log"]),
    ("all, on model-11 channels", ["aligned", "on", "model11"]),
];

fn resample_flags(flags: [&str; 3]) -> Vec<String> {
    vec![
        "--interpolation".into(),
        flags[0].into(),
        "--reciprocity".into(),
        flags[1].into(),
        "--quantity".into(),
        flags[2].into(),
    ]
}

fn bench_resample(full: bool) -> Result<(), String> {
    build_btf()?;
    let dir = root().join("target/bench-resample");
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let config = |name: &str| {
        if name == "velvet-default" {
            return default_at_16(&dir).map(|p| p.display().to_string());
        }
        Ok(root()
            .join(format!("configs/materials/{name}.toml"))
            .display()
            .to_string())
    };
    let field = |fields: &[(String, String)], k: &str| {
        fields
            .iter()
            .find(|(key, _)| key == k)
            .map(|(_, v)| v.clone())
            .unwrap_or_default()
    };
    // "theta:value,..." -> the values, in ring order.
    let rings = |v: &str| -> Vec<(String, String)> {
        v.split(',')
            .filter_map(|r| r.split_once(':'))
            .map(|(t, e)| (t.to_owned(), e.to_owned()))
            .collect()
    };
    let mut rows = Vec::new();
    let mut ring_rows = Vec::new();
    let mut floor_rows = Vec::new();
    // (material, steps, relative noise, absolute noise, every method or the default only)
    let mut captures: Vec<(&str, u32, f64, f64, bool)> = Vec::new();
    for material in ["velvet-default", "velvet-shiny"] {
        for steps in [4, 12, 24] {
            captures.push((material, steps, 0.0, 0.0, true));
        }
    }
    captures.push(("velvet-default", 4, 0.02, 1e-4, false));
    if full {
        captures.push(("dome2-full", 12, 0.0, 0.0, false));
    }
    for &(material, steps, rel, abs, all_methods) in &captures {
        let cap = dir.join("capture");
        let _ = std::fs::remove_dir_all(&cap);
        let capture_label = if rel > 0.0 {
            format!(
                "{material}, {steps} steps, noise {} % + {abs:e}",
                rel * 100.0
            )
        } else {
            format!("{material}, {steps} steps")
        };
        println!("== {capture_label}");
        let s = |p: &Path| p.display().to_string();
        btf_output(&[
            "synth".into(),
            config(material)?,
            "--out".into(),
            s(&cap),
            "--state".into(),
            "along".into(),
            "--turntable-steps".into(),
            steps.to_string(),
            "--noise-relative".into(),
            rel.to_string(),
            "--noise-absolute".into(),
            abs.to_string(),
        ])?;
        let manifest = s(&cap.join("along/manifest.toml"));
        let store = dir.join("along.resampled");
        let methods: Vec<_> = if all_methods {
            RESAMPLE_METHODS.to_vec()
        } else {
            vec![RESAMPLE_METHODS[4]]
        };
        let mut baseline_per_image = None;
        for (label, flags) in methods {
            let mut args = vec![
                "resample".into(),
                manifest.clone(),
                "--out".into(),
                s(&store),
            ];
            args.extend(resample_flags(flags));
            let out = btf_output(&args)?;
            let fields = bench_fields(&out);
            let get = |k: &str| field(&fields, k);
            let (images, secs) = (
                get("images").parse::<f64>().unwrap_or(f64::NAN),
                get("seconds").parse::<f64>().unwrap_or(f64::NAN),
            );
            let per_image = secs / images;
            if label.contains("baseline") {
                baseline_per_image = Some(per_image);
            }
            let (views, lights) = (
                rings(&get("rel_rmse_view_rings")),
                rings(&get("rel_rmse_light_rings")),
            );
            let overall = get("rel_rmse").parse::<f64>().unwrap_or(f64::NAN);
            let worst_view = views
                .iter()
                .filter_map(|(_, e)| e.parse::<f64>().ok())
                .fold(0.0, f64::max);
            let pick = |v: &[(String, String)], theta: &str| {
                v.iter()
                    .find(|(t, _)| t == theta)
                    .map(|(_, e)| e.clone())
                    .unwrap_or_default()
            };
            println!(
                "  {label}: rel RMSE {overall:.4}, {secs:.2} s, reciprocity residual {}",
                get("reciprocity_residual")
            );
            rows.push(vec![
                material.to_owned(),
                capture_label.clone(),
                label.to_owned(),
                format!("{images}"),
                format!("{secs:.2}"),
                baseline_per_image
                    .map(|b| format!("{:.2}", per_image / b))
                    .unwrap_or_default(),
                get("rel_rmse"),
                get("rel_rmse_interior"),
                get("rel_rmse_edge"),
                pick(&views, "0"),
                pick(&views, "45"),
                pick(&views, "75"),
                format!("{:.2}", worst_view / overall),
                pick(&lights, "0"),
                pick(&lights, "45"),
                pick(&lights, "75"),
                get("reciprocity_residual"),
            ]);
            let mut ring_row = vec![capture_label.clone(), label.to_owned()];
            ring_row.extend(views.iter().map(|(_, e)| e.clone()));
            ring_row.extend(lights.iter().map(|(_, e)| e.clone()));
            ring_rows.push(ring_row);
        }
        if rel == 0.0 {
            // Where the default method's error comes from.
            let total = rows
                .iter()
                .rev()
                .find(|r| r[1] == capture_label && r[2].contains("(default)"))
                .map(|r| r[6].clone())
                .unwrap_or_default();
            let out = btf_output(&["resample-floor".into(), manifest.clone()])?;
            let fields = bench_fields(&out);
            let get = |k: &str| field(&fields, k);
            let (t, a) = (
                total.parse::<f64>().unwrap_or(f64::NAN),
                get("floor_capture").parse::<f64>().unwrap_or(f64::NAN),
            );
            floor_rows.push(vec![
                capture_label.clone(),
                total,
                get("floor_capture"),
                format!("{:.4}", (t * t - a * a).max(0.0).sqrt()),
                get("floor_led_spacing"),
                get("floor_view_spacing"),
            ]);
        }
        let _ = std::fs::remove_dir_all(&cap);
        let _ = std::fs::remove_file(&store);
    }
    let header = [
        "material",
        "capture",
        "method",
        "images",
        "resample s",
        "time per image vs baseline",
        "rel RMSE",
        "central",
        "edge",
        "view 0 deg",
        "view 45 deg",
        "view 75 deg",
        "worst view ring / overall",
        "light 0 deg",
        "light 45 deg",
        "light 75 deg",
        "reciprocity residual",
    ];
    let md = write_table(&dir, &header, &rows)?;
    let floor_header = [
        "capture",
        "rel RMSE (default method)",
        "angular alone (model at texel centres)",
        "pixel footprint (in quadrature)",
        "LED spacing alone",
        "view spacing alone",
    ];
    let floor_md = write_named_table(&dir, "floor", &floor_header, &floor_rows)?;
    // Per view and light ring, for the CSV only (the rings of the UBO151 grid).
    let thetas = [
        "0", "11", "23.5", "30", "37.5", "45", "52.5", "60", "67.5", "75",
    ];
    let mut ring_header = vec!["capture".to_owned(), "method".to_owned()];
    ring_header.extend(thetas.iter().map(|t| format!("view {t}")));
    ring_header.extend(thetas.iter().map(|t| format!("light {t}")));
    let ring_header: Vec<&str> = ring_header.iter().map(String::as_str).collect();
    write_named_table(&dir, "rings", &ring_header, &ring_rows)?;
    // Error against run time, one line per method (its points are the capture densities).
    for material in ["velvet-default", "velvet-shiny"] {
        let mut csv = String::from("method,resample_seconds,rel_rmse\n");
        for r in rows
            .iter()
            .filter(|r| r[0] == material && !r[1].contains("noise"))
        {
            csv += &format!("{},{},{}\n", r[2].replace(',', ";"), r[4], r[6]);
        }
        let csv_path = dir.join(format!("plot-{material}.csv"));
        std::fs::write(&csv_path, csv).map_err(|e| e.to_string())?;
        btf_output(&[
            "plot".into(),
            csv_path.display().to_string(),
            "--x".into(),
            "resample_seconds".into(),
            "--y".into(),
            "rel_rmse".into(),
            "--series".into(),
            "method".into(),
            "--log-y".into(),
            "--title".into(),
            format!("{material} along: error against run time (4, 12, 24 steps)"),
            "--out".into(),
            dir.join(format!("error-vs-time-{material}.png"))
                .display()
                .to_string(),
        ])?;
    }
    println!(
        "\n{md}\n{floor_md}\nwritten: {} (and floor.md, rings.csv, error-vs-time-*.png)",
        dir.join("report.md").display()
    );
    Ok(())
}

/// `bench resample --scale`: see HELP. The tile counts are those `btf resample`'s cost model
/// plans for a real DOME II state (52 272 images of 2048 x 2048, 900 x 400 texels, 16
/// threads; docs/resampling.md, "Resampling at lab scale") at 16, 8, 4 and 2 GiB, and one texel per
/// tile standing in for 1 GiB (about 3000 tiles there, more than this capture's 1024
/// texels). The tiles method runs at up to 22 tiles (22 passes over 8712 images); beyond,
/// its time is the measured per-pass time times the passes, marked as an estimate.
fn bench_scale() -> Result<(), String> {
    build_btf()?;
    let dir = root().join("target/bench-resample-scale");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let need = 2_000_000_000u64;
    if free_bytes(&dir).is_some_and(|f| f < need) {
        return Err(format!(
            "'{}': the benchmark capture and stores need about {need} bytes free",
            dir.display()
        ));
    }
    let text = std::fs::read_to_string(root().join("configs/materials/velvet-default.toml"))
        .map_err(|e| e.to_string())?;
    let edited = [
        ("resolution = [64, 64]", "resolution = [32, 32]"),
        ("image_size = [48, 48]", "image_size = [384, 384]"),
        ("supersampling = 2", "supersampling = 1"),
        // 4 turntable steps, as the default has.
        ("turntable_steps = 4", "turntable_steps = 4"),
    ]
    .iter()
    .try_fold(text, |t, (from, to)| {
        t.contains(from)
            .then(|| t.replace(from, to))
            .ok_or(format!("velvet-default.toml: expected `{from}`"))
    })?;
    let config = dir.join("scale.toml");
    std::fs::write(&config, edited).map_err(|e| e.to_string())?;
    let s = |p: &Path| p.display().to_string();
    let cap = dir.join("capture");
    let start = std::time::Instant::now();
    println!("synthesizing 8712 images of 384 x 384 (a few minutes)...");
    synth_along(&config, &cap)?;
    let synth_secs = start.elapsed().as_secs_f64();
    let manifest = cap.join("along/manifest.toml");
    let image_bytes: u64 = walk_bytes(&cap.join("along"));
    // One plain read of every image, the floor: the faster of two (both from the page
    // cache, as every later read here is).
    let mut read_secs = f64::INFINITY;
    for _ in 0..2 {
        let t = std::time::Instant::now();
        btf_output(&["check".into(), s(&manifest)])?;
        read_secs = read_secs.min(t.elapsed().as_secs_f64());
    }
    println!(
        "capture: {:.2} GB in {synth_secs:.0} s; one read (btf check): {read_secs:.2} s",
        image_bytes as f64 / 1e9
    );
    // Budgets that give each tile count (the cost model of btf-resample's plan: a tile's
    // samples and output per texel, and a fixed part per worker thread).
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()) as u64;
    let n_images = 8712u64;
    let (n_texels, values) = (1024u64, 3 * 151 * 151u64);
    let per_texel = n_images * 12 + values * 4 + 16 + 4 * (11 + 198) + 160;
    let per_worker = 384 * 384 * 12 + 44 * 151 * 48 + n_images * 32 + 151 * 151 * 56 + values * 8;
    let budget_for = |tiles: u64| {
        let tile = n_texels.div_ceil(tiles);
        let base = threads * per_worker + n_texels * 16 + per_texel * tile + per_texel / 2;
        let with_headroom = (base + (12 << 20)).max(base * 16 / 15 + 1);
        with_headroom.to_string()
    };
    let cases: [(&str, u64, bool); 7] = [
        ("whole state in memory", 1, true),
        ("4 tiles", 4, true),
        ("16 GiB (22 tiles)", 22, true),
        ("8 GiB (46 tiles)", 46, false),
        ("4 GiB (105 tiles)", 105, false),
        ("2 GiB (293 tiles)", 293, false),
        ("1 GiB (one texel per tile)", 1024, false),
    ];
    let reference = dir.join("reference.resampled");
    let mut rows = Vec::new();
    let mut per_pass = f64::NAN;
    for (label, tiles, run_tiles) in cases {
        for method in ["tiles", "buckets"] {
            if method == "buckets" && tiles == 1 {
                continue; // one tile: nothing to bucket (auto reads in one pass)
            }
            let store = dir.join(format!("{method}-{tiles}.resampled"));
            let budget = budget_for(tiles);
            let fields = if method == "tiles" && !run_tiles {
                None
            } else {
                println!("== {label}: {method} (budget {budget} bytes)");
                let t = std::time::Instant::now();
                let out = btf_output(&[
                    "resample".into(),
                    s(&manifest),
                    "--out".into(),
                    s(&store),
                    "--memory-budget".into(),
                    budget.clone(),
                    "--read".into(),
                    method.into(),
                    "--scratch".into(),
                    s(&dir),
                ])?;
                Some((bench_fields(&out), t.elapsed().as_secs_f64()))
            };
            let get = |f: &[(String, String)], k: &str| {
                f.iter()
                    .find(|(key, _)| key == k)
                    .map(|(_, v)| v.clone())
                    .unwrap_or_default()
            };
            let gb = |v: String| {
                v.parse::<f64>()
                    .map_or("-".into(), |b| format!("{:.2}", b / 1e9))
            };
            let row = match &fields {
                Some((f, wall)) => {
                    let same = if tiles == 1 {
                        std::fs::rename(&store, &reference).map_err(|e| e.to_string())?;
                        "reference".to_owned()
                    } else {
                        let same = std::fs::read(&store).map_err(|e| e.to_string())?
                            == std::fs::read(&reference).map_err(|e| e.to_string())?;
                        let _ = std::fs::remove_file(&store);
                        if same { "yes" } else { "NO" }.to_owned()
                    };
                    if method == "tiles" {
                        per_pass = wall / get(f, "passes").parse::<f64>().unwrap_or(1.0);
                    }
                    vec![
                        label.to_owned(),
                        method.to_owned(),
                        get(f, "tiles"),
                        get(f, "passes"),
                        gb(get(f, "bytes_read")),
                        gb(get(f, "scratch_bytes")),
                        format!("{wall:.1}"),
                        format!("{:.2}", wall / read_secs),
                        get(f, "peak_rss_mb"),
                        same,
                    ]
                }
                None => {
                    let est = per_pass * tiles as f64;
                    vec![
                        label.to_owned(),
                        "tiles (not run)".to_owned(),
                        tiles.to_string(),
                        tiles.to_string(),
                        format!("{:.2}", (tiles * image_bytes) as f64 / 1e9),
                        "0.00".to_owned(),
                        format!("~{est:.0} (est.)"),
                        format!("~{:.1} (est.)", est / read_secs),
                        "-".to_owned(),
                        "-".to_owned(),
                    ]
                }
            };
            println!("  {}", row.join(" | "));
            rows.push(row);
        }
    }
    let md = write_table(
        &dir,
        &[
            "budget (real state)",
            "read",
            "tiles",
            "passes",
            "GB read",
            "scratch GB",
            "wall s",
            "x one read",
            "peak RSS MiB",
            "same store",
        ],
        &rows,
    )?;
    let _ = std::fs::remove_dir_all(&cap);
    let _ = std::fs::remove_file(&reference);
    println!(
        "
one read of the {:.2} GB capture (btf check): {read_secs:.2} s; synthesis {synth_secs:.0} s

{md}
written: {}",
        image_bytes as f64 / 1e9,
        dir.join("report.md").display()
    );
    Ok(())
}

/// Bytes of the files under `dir`, recursively.
fn walk_bytes(dir: &Path) -> u64 {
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

/// `bench resample --relief`: the default material on a sample with relief (waves of 1 and
/// 2 mm amplitude) against the same material flat: the error against the truth per view
/// ring with the height map and with the flat assumption (`--ignore-height-map`), the share
/// of samples the relief hides, and what projecting through the map costs in run time
/// (timed at 64 x 64 texels on the same images, against the flat assumption).
fn bench_relief() -> Result<(), String> {
    build_btf()?;
    let dir = root().join("target/bench-relief");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let flat_config = default_at_16(&dir)?;
    let flat_text = std::fs::read_to_string(&flat_config).map_err(|e| e.to_string())?;
    let s = |p: &Path| p.display().to_string();
    let thetas = [
        "0", "11", "23.5", "30", "37.5", "45", "52.5", "60", "67.5", "75",
    ];
    let mut rows = Vec::new();
    for amplitude in [0.0, 1.0, 2.0] {
        let label = if amplitude == 0.0 {
            "flat sample".to_owned()
        } else {
            format!("waves, amplitude {amplitude} mm, scale 10 mm")
        };
        println!("== {label}");
        let config = dir.join(format!("relief-{amplitude}.toml"));
        let text = if amplitude == 0.0 {
            flat_text.clone()
        } else {
            flat_text.replace(
                "[synthetic.capture]",
                &format!(
                    "[synthetic.relief]\nshape = \"waves\"\namplitude_mm = {amplitude}\nscale_mm = 10.0\n\n[synthetic.capture]"
                ),
            )
        };
        std::fs::write(&config, text).map_err(|e| e.to_string())?;
        let cap = dir.join(format!("capture-{amplitude}"));
        let start = std::time::Instant::now();
        synth_along(&config, &cap)?;
        let synth_secs = start.elapsed().as_secs_f64();
        let manifest = cap.join("along/manifest.toml");
        // The same images as a 64 x 64 material, for the run time.
        let manifest_64 = cap.join("along/manifest-64.toml");
        let m_text = std::fs::read_to_string(&manifest).map_err(|e| e.to_string())?;
        std::fs::write(
            &manifest_64,
            m_text.replace("resolution = [16, 16]", "resolution = [64, 64]"),
        )
        .map_err(|e| e.to_string())?;
        let variants: &[(&str, &[&str])] = if amplitude == 0.0 {
            &[("flat, no height map", &[])]
        } else {
            &[
                ("through the height map", &[]),
                ("flat assumption", &["--ignore-height-map"]),
            ]
        };
        for (method, flags) in variants {
            let run = |m: &Path, extra: &[&str]| -> Result<Vec<(String, String)>, String> {
                let mut args = vec![
                    "resample".into(),
                    s(m),
                    "--out".into(),
                    s(&dir.join("along.resampled")),
                ];
                args.extend(flags.iter().chain(extra).map(|f| f.to_string()));
                Ok(bench_fields(&btf_output(&args)?))
            };
            let small = run(&manifest, &[])?;
            let big = run(&manifest_64, &["--error-texels", "256"])?;
            let get = |f: &[(String, String)], k: &str| {
                f.iter()
                    .find(|(key, _)| key == k)
                    .map(|(_, v)| v.clone())
                    .unwrap_or_default()
            };
            let samples = get(&small, "images").parse::<f64>().unwrap_or(f64::NAN) * 256.0;
            let occluded = get(&small, "masked_occluded")
                .parse::<f64>()
                .unwrap_or(f64::NAN);
            let rings: Vec<String> = get(&small, "rel_rmse_view_rings")
                .split(',')
                .filter_map(|r| r.split_once(':'))
                .map(|(_, e)| e.to_owned())
                .collect();
            println!(
                "  {method}: rel RMSE {} (64 x 64: {}), 64 x 64 in {} s",
                get(&small, "rel_rmse"),
                get(&big, "rel_rmse"),
                get(&big, "seconds")
            );
            let mut row = vec![
                label.clone(),
                (*method).to_owned(),
                format!("{synth_secs:.0}"),
                get(&small, "rel_rmse"),
            ];
            row.extend(rings.iter().cloned());
            row.extend([
                format!("{:.2}", 100.0 * occluded / samples),
                get(&big, "rel_rmse"),
                get(&big, "seconds"),
            ]);
            rows.push(row);
        }
        let _ = std::fs::remove_dir_all(&cap);
        let _ = std::fs::remove_file(dir.join("along.resampled"));
    }
    let mut header = vec![
        "capture".to_owned(),
        "resampled".to_owned(),
        "synth s".to_owned(),
        "rel RMSE 16 x 16".to_owned(),
    ];
    header.extend(thetas.iter().map(|t| format!("view {t}")));
    header.extend([
        "occluded %".to_owned(),
        "rel RMSE 64 x 64 (256 texels)".to_owned(),
        "resample s 64 x 64".to_owned(),
    ]);
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    let md = write_table(&dir, &header, &rows)?;
    println!("\n{md}\nwritten: {}", dir.join("report.md").display());
    Ok(())
}

/// The default material config at the 16 x 16 texels the resampling and compression
/// benchmarks were measured at (the default itself is 64 x 64: 16 times the time), written
/// into `dir`.
fn default_at_16(dir: &Path) -> Result<PathBuf, String> {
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

fn report_compress() -> Result<(), String> {
    build_btf()?;
    let dir = root().join("target/report-compress");
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let cap = dir.join("capture");
    let store = dir.join("along.resampled");
    let s = |p: &Path| p.display().to_string();
    if !store.is_file() {
        let config = default_at_16(&dir)?;
        synth_along(&config, &cap)?;
        btf_output(&[
            "resample".into(),
            s(&cap.join("along/manifest.toml")),
            "--out".into(),
            s(&store),
        ])?;
    }
    let components = ["4,1,1", "8,2,2", "16,4,4", "32,8,8", "50,8,8", "80,16,16"];
    let methods: [(&str, &[&str]); 6] = [
        ("exact", &["--method", "exact"]),
        ("randomized q=0 p=20", &["--power-iterations", "0"]),
        ("randomized q=1 p=20 (default)", &[]),
        (
            "randomized q=2 p=10",
            &["--power-iterations", "2", "--oversampling", "10"],
        ),
        ("q=2 p=10 f64 separate (first release)", FIRST_RELEASE_FLAGS),
        ("single-pass", &["--method", "single-pass"]),
    ];
    let mut rows: Vec<Vec<String>> = Vec::new();
    let mut optimal: Vec<(String, [f64; 3])> = Vec::new();
    for k in components {
        for (name, extra) in &methods {
            let out_file = dir.join("out.btf");
            let mut args = vec![
                "compress".to_owned(),
                s(&store),
                "--out".into(),
                s(&out_file),
                "--components".into(),
                k.into(),
            ];
            args.extend(extra.iter().map(|a| a.to_string()));
            let out = btf_output(&args)?;
            let f = bench_fields(&out);
            let get = |key: &str| {
                f.iter()
                    .find(|(k, _)| k == key)
                    .map(|(_, v)| v.clone())
                    .unwrap_or_default()
            };
            let frob: [f64; 3] =
                ["Y", "U", "V"].map(|c| get(&format!("rel_frob_{c}")).parse().unwrap_or(f64::NAN));
            if *name == "exact" {
                optimal.push((k.to_owned(), frob));
            }
            let opt = optimal
                .iter()
                .find(|(kk, _)| kk == k)
                .map(|(_, o)| *o)
                .unwrap_or([f64::NAN; 3]);
            let ratio = |c: usize| {
                if opt[c] > 0.0 {
                    format!("{:.4}", frob[c] / opt[c])
                } else {
                    "1".into()
                }
            };
            println!("{k:>9} {name:<15} {} s", get("seconds"));
            rows.push(vec![
                k.to_owned(),
                name.to_string(),
                get("seconds"),
                get("passes"),
                format!("{:.2}", get("bytes").parse::<f64>().unwrap_or(0.0) / 1e6),
                format!("{:.3e}", frob[0]),
                format!("{:.3e}", opt[0]),
                ratio(0),
                format!("{:.3e}", frob[1]),
                ratio(1),
                format!("{:.3e}", frob[2]),
                ratio(2),
                get("rel_rmse_vs_resampled"),
                get("rel_rmse_vs_truth"),
                get("peak_rss_mb"),
            ]);
        }
    }
    let header = [
        "components Y/U/V",
        "method",
        "seconds",
        "passes",
        "MB",
        "Y rel Frobenius",
        "Y optimal",
        "Y achieved/optimal",
        "U rel Frobenius",
        "U achieved/optimal",
        "V rel Frobenius",
        "V achieved/optimal",
        "RGB vs resampled",
        "RGB vs truth",
        "peak RSS MiB",
    ];
    let md = write_table(&dir, &header, &rows)?;
    for (y, file, title, log_y) in [
        (
            "RGB vs resampled",
            "error-vs-time.png",
            "COMPRESSION: RGB ERROR AGAINST RUN TIME",
            true,
        ),
        (
            "Y achieved/optimal",
            "optimality-vs-time.png",
            "Y ERROR / OPTIMAL RANK-K ERROR",
            false,
        ),
    ] {
        let mut args: Vec<String> = [
            "plot",
            &s(&dir.join("report.csv")),
            "--x",
            "seconds",
            "--y",
            y,
            "--series",
            "method",
        ]
        .iter()
        .map(|a| a.to_string())
        .collect();
        if log_y {
            args.push("--log-y".into());
        }
        args.extend([
            "--title".into(),
            title.into(),
            "--out".into(),
            s(&dir.join(file)),
        ]);
        btf_output(&args)?;
    }
    println!(
        "\n{md}\nwritten: {} with report.csv, error-vs-time.png and optimality-vs-time.png",
        dir.join("report.md").display()
    );
    Ok(())
}

/// Writes `rows` under `header` as `dir/report.md` and `dir/report.csv` (commas inside a
/// cell become semicolons) and returns the Markdown.
fn write_table(dir: &Path, header: &[&str], rows: &[Vec<String>]) -> Result<String, String> {
    write_named_table(dir, "report", header, rows)
}

/// Writes `NAME.md` and `NAME.csv` in `dir`; returns the Markdown.
fn write_named_table(
    dir: &Path,
    name: &str,
    header: &[&str],
    rows: &[Vec<String>],
) -> Result<String, String> {
    let mut md = format!(
        "| {} |\n|{}\n",
        header.join(" | "),
        "---|".repeat(header.len())
    );
    let mut csv = format!("{}\n", header.join(","));
    for r in rows {
        md += &format!("| {} |\n", r.join(" | "));
        csv += &format!(
            "{}\n",
            r.iter()
                .map(|c| c.replace(',', ";"))
                .collect::<Vec<_>>()
                .join(",")
        );
    }
    std::fs::write(dir.join(format!("{name}.md")), &md).map_err(|e| e.to_string())?;
    std::fs::write(dir.join(format!("{name}.csv")), &csv).map_err(|e| e.to_string())?;
    Ok(md)
}
