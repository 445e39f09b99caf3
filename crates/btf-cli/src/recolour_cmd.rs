//! `btf recolour`: measure a material's dye and write it recoloured (the edit stored in the
//! file, applied by every renderer; `btf_merge::recolour` has the model).

use anyhow::{Context, Result, bail};
use btf_eval::truth::RelError;
use btf_merge::format::{self, MaterialFile, RecolourHeader};
use btf_merge::recolour::{self, DyeMap, Response};
use btf_merge::{Material, Subset};
use clap::Args;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `btf recolour` arguments.
#[derive(Args)]
pub struct RecolourCli {
    /// The material (`.material`).
    material: PathBuf,
    /// The dye's target albedo: sRGB `#rrggbb` or linear RGB `r,g,b`. Without it the
    /// material's measured colours are printed and nothing is written.
    #[arg(long)]
    to: Option<String>,
    /// Recolour only where this image is bright: a PNG spanning the material (sampled at
    /// texel centres, luminance 0 to 1 as the edit's weight).
    #[arg(long)]
    mask: Option<PathBuf>,
    /// The recoloured material (required with --to).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// A material with its dye split: the stored one, or estimated now for a file written
/// before recolouring existed.
pub fn load_with_dye(path: &Path) -> Result<(MaterialFile, Material, DyeMap)> {
    let mut file = MaterialFile::open(path)?;
    let mut material = file.load(&Subset {
        dye: true,
        ..Subset::default()
    })?;
    let dye = match material.dye.take() {
        Some(d) => d,
        None => {
            println!(
                "'{}' has no dye tensors (written before recolouring): estimating them now",
                path.display()
            );
            DyeMap::estimate(&material).with_context(|| path.display().to_string())?
        }
    };
    Ok((file, material, dye))
}

/// The per-texel weights of a mask image sampled at the centres of a `w x h` material.
pub fn mask_weights(path: &Path, w: usize, h: usize) -> Result<Vec<f32>> {
    let img = image::open(path)
        .with_context(|| format!("'{}': not a readable image", path.display()))?
        .into_luma16();
    let (iw, ih) = (img.width() as usize, img.height() as usize);
    if iw == 0 || ih == 0 {
        bail!("'{}': an empty image", path.display());
    }
    // Spanning the material: its shape, at any scale (not stretched to fit).
    if iw * h != ih * w {
        bail!(
            "'{}': {iw} x {ih} pixels, expected the material's shape ({w} x {h} texels, or a \
             multiple)",
            path.display()
        );
    }
    Ok((0..w * h)
        .map(|t| {
            let x = ((t % w) * iw + iw / 2) / w;
            let y = ((t / w) * ih + ih / 2) / h;
            img.get_pixel(x.min(iw - 1) as u32, y.min(ih - 1) as u32)[0] as f32 / 65535.0
        })
        .collect())
}

impl RecolourCli {
    /// Runs it.
    pub fn run(self) -> Result<()> {
        let start = Instant::now();
        let (mut file, material, dye) = load_with_dye(&self.material)?;
        let measured = dye.measured();
        println!(
            "measured dye albedo {} (white part {:.4}; whole {})",
            recolour::describe(measured),
            dye.white(),
            recolour::hex(dye.total())
        );
        if let Some(r) = &material.header.recolour {
            println!(
                "the file holds a recolour to {}{}: it is replaced",
                recolour::describe(r.to),
                if r.masked { ", masked" } else { "" }
            );
        }
        let Some(to) = &self.to else {
            if self.out.is_some() {
                bail!("--out needs --to: the colour to write");
            }
            if self.mask.is_some() {
                bail!("--mask needs --to: the colour to write where the mask is");
            }
            return Ok(());
        };
        let Some(out) = &self.out else {
            bail!("--to needs --out: the recoloured material to write");
        };
        let target = recolour::parse_colour(to).context("--to")?;
        let (w, h) = (dye.width, dye.height);
        let mask = match &self.mask {
            Some(p) => Some(mask_weights(p, w, h)?),
            None => None,
        };
        let per_texel = dye
            .factors(target, Response::Linear, mask.as_deref())
            .with_context(|| format!("'{}' cannot be recoloured", self.material.display()))?;
        let written: [f64; 3] = std::array::from_fn(|c| {
            dye.albedo
                .iter()
                .zip(&per_texel)
                .map(|(a, k)| a[c] as f64 * k[c])
                .sum::<f64>()
                / dye.albedo.len().max(1) as f64
        });
        let factors = dye.uniform_factors(target);
        let mut header = material.header.clone();
        let mut tensors = file.read_tensors()?;
        tensors.remove("recolour.mask");
        let (entry, dye_tensors) = dye.tensors();
        header.dye = Some(entry);
        tensors.extend(dye_tensors);
        // The measured colour, given as it is printed (linear to 6 decimals, or the 8-bit
        // hex, which cannot say it more finely), gives the material back.
        let identity = mask.is_none()
            && (factors.iter().all(|k| (k - 1.0).abs() < 1e-4)
                || (to.trim().starts_with('#')
                    && recolour::hex(target) == recolour::hex(measured)));
        header.recolour = (!identity).then(|| RecolourHeader {
            to: target,
            factors,
            masked: mask.is_some(),
        });
        if let Some(mask) = &mask
            && !identity
        {
            tensors.insert(
                "recolour.mask".into(),
                format::Tensor::f32(vec![h, w], mask),
            );
        }
        format::write(out, &header, &tensors)?;
        if identity {
            println!("the target is the measured colour: the material is written unchanged");
        }
        println!(
            "wrote {}: dye albedo {} (factors {:.4}, {:.4}, {:.4} on the dyed part{})",
            out.display(),
            recolour::describe(written),
            factors[0],
            factors[1],
            factors[2],
            if mask.is_some() { ", masked" } else { "" }
        );
        println!(
            "bench: stage=recolour seconds={:.3} measured={} written={}",
            start.elapsed().as_secs_f64(),
            recolour::hex(measured),
            recolour::hex(written)
        );
        Ok(())
    }
}

/// `btf redye` arguments.
#[derive(Args)]
pub struct RedyeCli {
    /// A material config with a `[synthetic]` section.
    config: PathBuf,
    /// The re-dyed fibres' mean albedo: sRGB `#rrggbb` or linear RGB `r,g,b`.
    #[arg(long)]
    fibre_albedo: String,
    /// The re-dyed config to write.
    #[arg(long)]
    out: PathBuf,
}

impl RedyeCli {
    /// The same pile dyed another colour: every albedo of `[synthetic.material]` (both fibre
    /// colours and the base) multiplied per channel by the factor that takes the fibre
    /// colours' mean to the target, so that the colour noise, clumps and states stay.
    pub fn run(self) -> Result<()> {
        let target = recolour::parse_colour(&self.fibre_albedo).context("--fibre-albedo")?;
        if btf_core::io::same_file(&self.config, &self.out) {
            bail!(
                "--out '{}' is the config it reads: write the re-dyed config elsewhere",
                self.out.display()
            );
        }
        let text = btf_core::toml_file::read(&self.config)?;
        // Parsed as the simulator parses it first, so that a bad config fails here.
        btf_synth::MaterialConfig::parse(&text, &self.config)?;
        let mut doc: toml::Table =
            toml::from_str(&text).with_context(|| format!("'{}'", self.config.display()))?;
        let material = doc
            .get_mut("synthetic")
            .and_then(|s| s.get_mut("material"))
            .and_then(|m| m.as_table_mut())
            .with_context(|| format!("'{}': no [synthetic.material]", self.config.display()))?;
        let colour = |m: &toml::Table, key: &str| -> Result<[f64; 3]> {
            let v = m
                .get(key)
                .and_then(|v| v.as_array())
                .filter(|a| a.len() == 3)
                .with_context(|| format!("synthetic.material.{key}: expected three numbers"))?;
            Ok(std::array::from_fn(|c| {
                v[c].as_float()
                    .or_else(|| v[c].as_integer().map(|i| i as f64))
                    .unwrap_or(0.0)
            }))
        };
        let (a, b) = (
            colour(material, "fibre_colour_a")?,
            colour(material, "fibre_colour_b")?,
        );
        let k: [f64; 3] = std::array::from_fn(|c| {
            let mean = 0.5 * (a[c] + b[c]);
            if mean > 0.0 { target[c] / mean } else { 0.0 }
        });
        for key in ["fibre_colour_a", "fibre_colour_b", "base_albedo"] {
            let old = colour(material, key)?;
            let new: [f64; 3] = std::array::from_fn(|c| old[c] * k[c]);
            if let Some(c) = (0..3).find(|&c| new[c] > 1.0) {
                bail!(
                    "{}: the re-dye to {} needs synthetic.material.{key} = {:.3} in channel {} \
                     (an albedo is at most 1)",
                    self.config.display(),
                    recolour::describe(target),
                    new[c],
                    ["r", "g", "b"][c]
                );
            }
            material.insert(
                key.into(),
                toml::Value::Array(new.iter().map(|&x| toml::Value::Float(x)).collect()),
            );
        }
        let name = doc
            .get("name")
            .and_then(|n| n.as_str())
            .unwrap_or("material")
            .to_owned();
        let hex = recolour::hex(target);
        doc.insert(
            "name".into(),
            toml::Value::String(format!("{name}-{}", &hex[1..])),
        );
        doc.insert(
            "description".into(),
            toml::Value::String(format!(
                "{name} re-dyed: fibre albedo {} (btf redye)",
                recolour::describe(target)
            )),
        );
        let out_text = toml::to_string(&doc)?;
        btf_synth::MaterialConfig::parse(&out_text, &self.out)?;
        btf_core::io::write_bytes_atomically(&self.out, out_text.as_bytes())
            .with_context(|| format!("cannot write '{}'", self.out.display()))?;
        println!(
            "wrote {}: fibre albedo {}, factors {:.4}, {:.4}, {:.4} on every albedo",
            self.out.display(),
            recolour::describe(target),
            k[0],
            k[1],
            k[2]
        );
        Ok(())
    }
}

/// `btf recolour-check` arguments.
#[derive(Args)]
pub struct RecolourCheckCli {
    /// The material to recolour (built from a synthetic capture).
    red: PathBuf,
    /// The material of the same pile re-dyed (`btf redye`, then built with the same
    /// settings): its measured dye albedo is the target.
    redyed: PathBuf,
    /// The re-dyed build's capture folder (one `STATE/manifest.toml` per state: the truth).
    #[arg(long)]
    captures: PathBuf,
    /// Texels the errors are computed over (a seeded stratified subset; all when larger).
    #[arg(long, default_value_t = 512)]
    error_texels: usize,
    /// A scene of the red material to render both ways (recoloured | re-dyed | difference).
    #[arg(long)]
    scene: Option<PathBuf>,
    /// The side-by-side PNG (with --scene).
    #[arg(long)]
    images: Option<PathBuf>,
}

impl RecolourCheckCli {
    /// Runs it.
    pub fn run(self) -> Result<()> {
        use btf_eval::recolour::{Dyed, check, side_by_side};
        let start = Instant::now();
        let (_, red, red_dye) = load_with_dye(&self.red)?;
        let (_, redyed, redyed_dye) = load_with_dye(&self.redyed)?;
        let dyed = |path, material, dye| Dyed {
            path,
            material,
            dye,
        };
        let c = check(
            &dyed(&self.red, &red, &red_dye),
            &dyed(&self.redyed, &redyed, &redyed_dye),
            &self.captures,
            self.error_texels,
        )?;
        let k = c.naive_factors;
        println!(
            "red dye {} -> target {} (the re-dyed material's measured dye); naive factors on \
             the whole reflectance {:.3}, {:.3}, {:.3}",
            recolour::describe(c.measured),
            recolour::describe(c.target),
            k[0],
            k[1],
            k[2]
        );
        let mut bench = format!(
            "bench: stage=recolour-check target={} measured={}",
            recolour::hex(c.target),
            recolour::hex(c.measured)
        );
        let worst_ring = |e: &RelError| {
            e.by_view_ring
                .iter()
                .chain(&e.by_light_ring)
                .map(|r| r.1)
                .fold(0.0, f64::max)
        };
        let rings = |e: &RelError| {
            e.by_view_ring
                .iter()
                .map(|(t, v)| format!("{t:.0}:{v:.3}"))
                .collect::<Vec<_>>()
                .join(",")
        };
        for s in &c.states {
            let (name, ratio) = (&s.name, s.ratio());
            println!(
                "  {name}: against the re-dyed truth (area): recoloured {:.4}, re-dyed material \
                 {:.4} (ratio {ratio:.2}), naive {:.4}, Kubelka-Munk {:.4}; recoloured against \
                 the re-dyed material {:.4}; worst ring recoloured {:.4}, re-dyed {:.4}",
                s.recoloured.overall,
                s.redyed.overall,
                s.naive.overall,
                s.kubelka_munk.overall,
                s.vs_material.overall,
                worst_ring(&s.recoloured),
                worst_ring(&s.redyed)
            );
            println!("    view rings, recoloured: {}", rings(&s.recoloured));
            println!("    view rings, re-dyed:    {}", rings(&s.redyed));
            println!("    view rings, naive:      {}", rings(&s.naive));
            bench += &format!(
                " {name}_recoloured={:.4} {name}_redyed={:.4} {name}_naive={:.4} {name}_km={:.4} \
                 {name}_vs_material={:.4} {name}_ratio={ratio:.3} {name}_rings_recoloured={} \
                 {name}_rings_redyed={} {name}_rings_naive={}",
                s.recoloured.overall,
                s.redyed.overall,
                s.naive.overall,
                s.kubelka_munk.overall,
                s.vs_material.overall,
                rings(&s.recoloured),
                rings(&s.redyed),
                rings(&s.naive)
            );
        }
        if let (Some(scene), Some(images)) = (&self.scene, &self.images) {
            let side = side_by_side(scene, &self.redyed, c.target, images)?;
            crate::preview::write_png_exposed(
                &side.pixels,
                3 * side.width,
                side.height,
                side.exposure,
                images,
            )?;
            let [recoloured, red] = side.errors;
            println!(
                "wrote {}; the renders against the re-dyed one (relative RMSE): recoloured \
                 {recoloured:.4}, the red material unrecoloured {red:.4}",
                images.display()
            );
            bench += &format!(" render_recoloured={recoloured:.4} render_red={red:.4}");
        }
        let worst_ratio = c.worst_ratio();
        println!(
            "worst ratio recoloured / re-dyed against the truth: {worst_ratio:.2} (aim <= 1.5)"
        );
        bench += &format!(
            " worst_ratio={worst_ratio:.3} seconds={:.2}",
            start.elapsed().as_secs_f64()
        );
        println!("{bench}");
        Ok(())
    }
}
