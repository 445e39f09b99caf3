//! `btf merge`, `btf import-ubo --out` and `btf info` on a `.material` file.

use anyhow::{Result, bail};
use btf_merge::format::{self, MaterialFile};
use btf_merge::merge::{self, StateInput};
use btf_merge::{MaterialDescription, StateKind, Subset};
use std::path::Path;
use std::time::Instant;

/// Merges the states of a material description into one material file.
pub fn merge(config: &Path, inputs: Option<&Path>, out: &Path) -> Result<()> {
    let start = Instant::now();
    let description = MaterialDescription::load(config)?;
    let mut states = Vec::with_capacity(description.states.len());
    for (i, s) in description.states.iter().enumerate() {
        let dir = match (&s.dfmf, inputs) {
            (Some(_), _) => Path::new("."),
            (None, Some(dir)) => dir,
            (None, None) => bail!(
                "'{}': state '{}' has no `dfmf` field: give --inputs DIR holding {}.btf",
                config.display(),
                s.name,
                s.name
            ),
        };
        let path = merge::state_path(&description, config, dir, i);
        let dfmf = merge::read_dfmf(&path)?;
        states.push(StateInput { path, dfmf });
    }
    let (header, tensors) = merge::merge(&description, &states)?;
    format::write(out, &header, &tensors)?;
    let bytes = std::fs::metadata(out)?.len();
    println!(
        "wrote {} ({} states, {:.2} MB)",
        out.display(),
        header.states.len(),
        bytes as f64 / 1e6
    );
    println!(
        "bench: stage=merge seconds={:.3} states={} bytes={bytes}",
        start.elapsed().as_secs_f64(),
        header.states.len()
    );
    Ok(())
}

/// Writes a one-state material from a single DFMF (UBO2014) file.
pub fn import_ubo(file: &Path, out: &Path) -> Result<()> {
    let dfmf = merge::read_dfmf(file)?;
    let name: String = file
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_".contains(c) {
                c
            } else {
                '_'
            }
        })
        .take(64)
        .collect();
    let name = if name.is_empty() { "ubo".into() } else { name };
    let (header, tensors) = merge::single_state(
        &name,
        StateInput {
            path: file.to_owned(),
            dfmf,
        },
    )?;
    format::write(out, &header, &tensors)?;
    println!(
        "wrote {} (one-state material '{name}', {:.2} MB)",
        out.display(),
        std::fs::metadata(out)?.len() as f64 / 1e6
    );
    Ok(())
}

/// What one state would weigh at the paper's 900 x 400 texels with the same components and
/// grid (eigen-textures plus eigen-ABRDFs, as uploaded).
fn bytes_at(width: u64, height: u64, s: &format::StateHeader, rows: u64) -> u64 {
    s.components
        .iter()
        .zip(&s.dtypes)
        .map(|(&k, dtype)| {
            let size = if dtype == "F16" { 2 } else { 4 };
            (k as u64).div_ceil(4) * 4 * size * (width * height + rows)
        })
        .sum()
}

/// Prints a material's header and per-state sizes.
pub fn info(file: &Path) -> Result<()> {
    let mut m = MaterialFile::open(file)?;
    let h = m.header().clone();
    let bytes = std::fs::metadata(file)?.len();
    println!(
        "material '{}' in '{}' ({:.2} MB)",
        h.name,
        file.display(),
        bytes as f64 / 1e6
    );
    if !h.description.is_empty() {
        println!("  {}", h.description);
    }
    println!(
        "  dominant direction: {}, symmetry {}",
        h.dominant_direction_deg
            .map_or("none".into(), |d| format!("{d} deg from +u")),
        h.symmetry.name()
    );
    println!(
        "  {} x {} texels, {} views x {} lights, colour model {} ({}), lookup {} x {}",
        h.width,
        h.height,
        h.n_views,
        h.n_lights,
        h.colour_model,
        h.channel_names.join(", "),
        h.lookup_resolution,
        h.lookup_resolution
    );
    let rows = h.n_views as u64 * h.n_lights as u64;
    for s in &h.states {
        let angle = match s.kind {
            StateKind::Initial => "initial".to_string(),
            StateKind::Brushed => format!("brushed at {} deg", s.brush_angle_deg),
        };
        println!(
            "  state '{}': {angle}, components {:?} ({}), {:.2} MB; {:.1} MB at 900 x 400 texels",
            s.name,
            s.components,
            s.dtypes.join("/"),
            s.bytes as f64 / 1e6,
            bytes_at(900, 400, s, rows) as f64 / 1e6
        );
    }
    for (k, v) in &h.provenance {
        println!("  {k}: {v}");
    }
    // Reading the tables checks their indices and weights: a usable file, not only a header.
    let tables = m.load(&Subset {
        states: Some(vec![]),
        components: Some([0; 3]),
        dye: false,
    })?;
    if let Some(d) = &h.dye {
        println!(
            "  dye (for recolouring): measured albedo {}, white part {:.4}",
            btf_merge::recolour::describe(d.measured_albedo),
            d.white_albedo
        );
    }
    if let Some(r) = &h.recolour {
        println!(
            "  recoloured to {} (factors {:.4}, {:.4}, {:.4} on the dyed part{})",
            btf_merge::recolour::describe(r.to),
            r.factors[0],
            r.factors[1],
            r.factors[2],
            if r.masked { ", masked" } else { "" }
        );
    }
    println!(
        "  lookup tables: {:.2} MB, every index and weight in range",
        tables.upload_bytes() as f64 / 1e6
    );
    Ok(())
}

/// Whether `file` looks like a material (for `btf info` and `btf decode`).
pub fn is_material(file: &Path) -> bool {
    file.extension().is_some_and(|e| e == "material")
}

/// Loads one state of a material (the initial one by default), with its dye where the file
/// stores a recolour, for `btf decode`: the material and the state's name (the initial
/// state is loaded too, first).
pub fn load_state(file: &Path, state: Option<&str>) -> Result<(btf_merge::Material, String)> {
    let mut m = MaterialFile::open(file)?;
    let h = m.header().clone();
    let name = match state {
        Some(s) => s.to_owned(),
        None => h
            .states
            .iter()
            .find(|s| s.kind == StateKind::Initial)
            .map(|s| s.name.clone())
            .unwrap_or_default(),
    };
    if !h.states.iter().any(|s| s.name == name) {
        bail!("'{}' has no state '{name}'", file.display());
    }
    let material = m.load(&Subset {
        states: Some(vec![name.clone()]),
        components: None,
        dye: h.recolour.is_some(),
    })?;
    Ok((material, name))
}
