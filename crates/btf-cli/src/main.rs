//! The `btf` binary: one subcommand per pipeline stage, for lab staff and for scripts
//! (`cargo xtask` drives the pipeline through it). It ties the library crates together and
//! holds no stage logic of its own: parse arguments, call a library, show progress, print.

use anyhow::{Context, Result, bail};
use btf_capture::{Manifest, read_rgb, validate_images};
use btf_synth::{MaterialConfig, Plan};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;

mod preview;

#[derive(Parser)]
#[command(
    name = "btf",
    version,
    about = "Brushable fibre materials from measured BTFs"
)]
struct Cli {
    /// Worker threads (default: all cores).
    #[arg(long, global = true)]
    jobs: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Synthesize the DOME II capture of a material config's analytic material.
    Synth {
        /// Material config with a [synthetic] section.
        config: PathBuf,
        /// Output folder: one subfolder with a manifest and its images per state.
        #[arg(long)]
        out: PathBuf,
        /// Only these states (repeatable); all by default.
        #[arg(long = "state")]
        states: Vec<String>,
    },
    /// Print a summary of a capture manifest, material config, device file or EXR image.
    Info {
        /// The file.
        file: PathBuf,
    },
    /// Check every image of a capture in one pass: missing, unreadable, wrong size, non-finite.
    Check {
        /// The capture manifest.
        manifest: PathBuf,
    },
    /// Write a PNG contact sheet of a capture (cameras across, a few LEDs down).
    Preview {
        /// The capture manifest.
        manifest: PathBuf,
        /// The PNG to write.
        #[arg(long)]
        out: PathBuf,
        /// Turntable rotation index.
        #[arg(long, default_value_t = 0)]
        rotation: u32,
        /// LED indices, comma separated.
        #[arg(long, value_delimiter = ',', default_values_t = preview::DEFAULT_LEDS)]
        leds: Vec<u32>,
    },
}

fn main() -> std::process::ExitCode {
    // Errors are printed as one chain of causes, never with a backtrace: they are
    // messages for lab staff, not bug reports.
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    if let Some(jobs) = cli.jobs {
        rayon::ThreadPoolBuilder::new()
            .num_threads(jobs)
            .build_global()?;
    }
    match cli.command {
        Command::Synth {
            config,
            out,
            states,
        } => synth(&config, &out, &states),
        Command::Info { file } => info(&file),
        Command::Check { manifest } => check(&manifest),
        Command::Preview {
            manifest,
            out,
            rotation,
            leds,
        } => {
            let m = Manifest::load(&manifest)?;
            if rotation as usize >= m.n_rotations() {
                bail!(
                    "--rotation {rotation}: the capture has {} rotations",
                    m.n_rotations()
                );
            }
            preview::contact_sheet(&m, rotation, &leds, &out)?;
            println!("preview: {}", out.display());
            Ok(())
        }
    }
}

fn progress(len: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_owned());
    bar
}

fn synth(config_path: &Path, out: &Path, states: &[String]) -> Result<()> {
    let text = std::fs::read_to_string(config_path)
        .with_context(|| format!("cannot read '{}'", config_path.display()))?;
    let config = MaterialConfig::parse(&text, config_path)?;
    let plan = Plan::new(&config, config_path)?;
    let n_states = plan.select_states(states)?.len();
    let total = n_states * plan.images_per_state();
    println!(
        "synthesizing '{}': {n_states} states x {} rotations x {} cameras x {} LEDs = {total} images of {}x{}",
        config.name,
        plan.angles_deg.len(),
        plan.device.cameras.len(),
        plan.device.leds.len(),
        config.synthetic.capture.image_size[0],
        config.synthetic.capture.image_size[1],
    );
    let bar = progress(total, "synth");
    let start = Instant::now();
    let summary = plan.synthesize(out, states, &text, || bar.inc(1))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    println!(
        "wrote {} images ({:.1} MB) in {secs:.1} s ({:.0} images/s)",
        summary.n_images,
        summary.image_bytes as f64 / 1e6,
        summary.n_images as f64 / secs
    );
    for m in &summary.manifests {
        println!("  manifest: {}", m.display());
    }
    if let Some(mb) = peak_rss_mb() {
        println!("peak RSS {mb:.0} MB");
    }
    Ok(())
}

fn info(file: &Path) -> Result<()> {
    let ext = file.extension().and_then(|e| e.to_str()).unwrap_or("");
    match ext {
        "exr" => {
            let image = read_rgb(file)?;
            let values: Vec<f32> = image.pixels.iter().flatten().copied().collect();
            let finite: Vec<f32> = values.iter().copied().filter(|v| v.is_finite()).collect();
            let min = finite.iter().copied().fold(f32::INFINITY, f32::min);
            let max = finite.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            println!("EXR image '{}'", file.display());
            println!("  size:        {} x {}", image.width, image.height);
            println!("  range:       {min} .. {max}");
            println!("  non-finite:  {}", values.len() - finite.len());
        }
        "toml" => {
            let text = std::fs::read_to_string(file)
                .with_context(|| format!("cannot read '{}'", file.display()))?;
            let table: toml::Table = text
                .parse()
                .with_context(|| format!("'{}' is not valid TOML", file.display()))?;
            if table.contains_key("format_version") {
                print_manifest(&Manifest::load(file)?);
            } else if table.contains_key("synthetic") {
                print_config(&MaterialConfig::parse(&text, file)?);
            } else if table.contains_key("cameras") {
                let d = btf_capture::manifest::load_device(file)?;
                println!(
                    "device '{}': {} cameras, {} LEDs, turntable {} steps",
                    d.name,
                    d.cameras.len(),
                    d.leds.len(),
                    d.turntable.steps
                );
            } else {
                bail!(
                    "'{}' is neither a capture manifest (format_version), a material config ([synthetic]) nor a device file (cameras)",
                    file.display()
                );
            }
        }
        _ => bail!(
            "'{}': expected a .toml manifest or config, or an .exr image",
            file.display()
        ),
    }
    Ok(())
}

fn print_manifest(m: &Manifest) {
    println!("capture manifest, state '{}'", m.state);
    if !m.description.is_empty() {
        println!("  {}", m.description);
    }
    println!("  device:      '{}' ({:?})", m.device.name, m.device_source);
    println!("  cameras:     {}", m.device.cameras.len());
    println!("  LEDs:        {}", m.device.leds.len());
    println!(
        "  rotations:   {} ({:?} deg)",
        m.n_rotations(),
        m.turntable_angles_deg
    );
    println!("  images:      {}", m.n_images());
    let sizes: std::collections::BTreeSet<[u32; 2]> =
        m.device.cameras.iter().map(|c| c.image_size).collect();
    println!("  image sizes: {sizes:?}");
    println!(
        "  sample:      {} x {} mm, {} x {} texels",
        m.sample.size_mm[0], m.sample.size_mm[1], m.sample.resolution[0], m.sample.resolution[1]
    );
    if let Some(s) = m.sensor.saturation {
        println!("  saturation:  {s}");
    }
    for (k, v) in &m.provenance {
        println!("  {k}: {v}");
    }
}

fn print_config(c: &MaterialConfig) {
    let s = &c.synthetic;
    println!("material config '{}' (synthetic)", c.name);
    if !c.description.is_empty() {
        println!("  {}", c.description);
    }
    for st in &s.states {
        println!(
            "  state '{}': {:?}, brush angle {} deg, lean {} deg",
            st.name, st.kind, st.brush_angle_deg, st.lean_deg
        );
    }
    println!(
        "  sample: {:?} mm, {:?} texels",
        s.sample.size_mm, s.sample.resolution
    );
    println!(
        "  capture: device '{}', {} steps, images {:?}, {}x{} supersampling",
        s.capture.device,
        s.capture
            .turntable_steps
            .map_or("device default".into(), |n| n.to_string()),
        s.capture.image_size,
        s.capture.supersampling,
        s.capture.supersampling
    );
}

fn check(manifest_path: &Path) -> Result<()> {
    let manifest = Manifest::load(manifest_path)?;
    let bar = progress(manifest.n_images(), "check");
    let report = validate_images(&manifest, || bar.inc(1));
    bar.finish_and_clear();
    print!("{report}");
    if !report.is_usable() {
        bail!(
            "capture '{}' has missing, unreadable or wrongly sized images",
            manifest_path.display()
        );
    }
    Ok(())
}

/// Peak resident memory of this process in MB, where the OS tells (Linux).
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
