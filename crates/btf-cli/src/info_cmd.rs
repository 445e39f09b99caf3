//! `btf info` (a summary of any file the pipeline reads or writes) and `btf check` (every
//! image of a capture in one pass).

use crate::{compress_cmd, merge_cmd, progress};
use anyhow::{Context, Result, bail};
use btf_capture::{Manifest, read_rgb, validate_images};
use btf_synth::MaterialConfig;
use std::path::Path;

pub(crate) fn info(file: &Path) -> Result<()> {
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
            } else if table.contains_key("synthetic") || table.contains_key("states") {
                let d = btf_merge::MaterialDescription::parse(&text, file)?;
                println!(
                    "material description '{}': dominant direction {}, symmetry {}",
                    d.name,
                    d.dominant_direction_deg
                        .map_or("none".into(), |x| format!("{x} deg")),
                    d.symmetry().name()
                );
                if table.contains_key("synthetic") {
                    print_config(&MaterialConfig::parse(&text, file)?);
                } else {
                    for st in &d.states {
                        println!(
                            "  state '{}': {:?}, brush angle {} deg",
                            st.name, st.kind, st.brush_angle_deg
                        );
                    }
                }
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
        "btf" => compress_cmd::info(file, false)?,
        "material" => merge_cmd::info(file)?,
        "resampled" => {
            let store = btf_resample::StoreReader::open(file)?;
            let h = store.header();
            let c = &h.coverage;
            println!("resampled store '{}', state '{}'", file.display(), h.state);
            println!(
                "  grid:        {} ({} directions for views and lights)",
                h.grid,
                h.n_dirs()
            );
            println!(
                "  texels:      {} x {} ({} x {} mm){}",
                h.resolution[0],
                h.resolution[1],
                h.size_mm[0],
                h.size_mm[1],
                if h.is_whole() {
                    String::new()
                } else {
                    format!(
                        "; a partial store of rows {}..{} ({} texels): compress it with the state's other bands",
                        h.rows().start,
                        h.rows().end,
                        h.n_texels()
                    )
                }
            );
            println!(
                "  values:      colour model {}, {}, {} per texel",
                h.colour_model,
                h.value_type,
                h.values_per_texel()
            );
            println!(
                "  targets:     {} measured, {} partial, {} nearest-filled, {} empty",
                c.measured, c.partial, c.filled_nearest, c.empty
            );
            println!(
                "  samples:     {} ({} non-finite, {} saturated, {} outside, {} edge, {} skipped)",
                c.samples,
                c.masked_non_finite,
                c.masked_saturated,
                c.masked_outside,
                c.masked_edge,
                c.masked_skipped
            );
            for (k, v) in &h.provenance {
                println!("  {k}: {v}");
            }
        }
        _ => bail!(
            "'{}': expected a .toml manifest or config, an .exr image or a .resampled store",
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
    if let Some(h) = &m.height_map {
        println!("  height map:  {}", h.describe());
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
    if let btf_synth::config::MaterialSpec::Measured(m) = &s.material {
        let what = m.brdf.as_ref().map_or("", |b| b.description.as_str());
        println!("  material: measured BRDF '{}' ({what})", m.file);
        for st in &s.states {
            println!("  state '{}': {:?}", st.name, st.kind);
        }
    } else {
        println!("  material: the analytic fibre model");
        for st in &s.states {
            println!(
                "  state '{}': {:?}, brush angle {} deg, lean {} deg",
                st.name, st.kind, st.brush_angle_deg, st.lean_deg
            );
        }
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

pub(crate) fn check(manifest_path: &Path) -> Result<()> {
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
