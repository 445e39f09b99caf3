//! `btf recolour`: measure a material's dye and write it recoloured (the edit stored in the
//! file, applied by every renderer; `btf_merge::recolour` has the model).

use anyhow::{Context, Result, bail};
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

/// [`state_rgb`] recoloured by per-texel factors `k`.
fn edited<'a>(
    m: &'a Material,
    dye: &'a DyeMap,
    state: usize,
    k: &'a [[f64; 3]],
) -> impl Fn(usize) -> Result<Vec<[f64; 3]>> + Sync + 'a {
    move |t| {
        Ok(state_rgb(m, state, t)
            .into_iter()
            .map(|rgb| recolour::edit_rgb(rgb, dye.chroma[t], k[t]))
            .collect())
    }
}

/// Linear RGB of one texel of a loaded state at every (view, light), `light + view * n`.
fn state_rgb(m: &Material, state: usize, t: usize) -> Vec<[f64; 3]> {
    let s = &m.states[state];
    let nl = m.lights.len();
    (0..m.views.len() * nl)
        .map(|a| m.decode_rgb(s, a / nl, a % nl, t).unwrap_or([0.0; 3]))
        .collect()
}

impl RecolourCheckCli {
    /// Runs it.
    pub fn run(self) -> Result<()> {
        use crate::truth;
        let start = Instant::now();
        let (_, red, red_dye) = load_with_dye(&self.red)?;
        let (_, redyed, redyed_dye) = load_with_dye(&self.redyed)?;
        let h = &red.header;
        if (h.width, h.height) != (redyed.header.width, redyed.header.height) {
            bail!("the two materials differ in size");
        }
        let grid = btf_core::AngularGrid::ubo151();
        if red.views.len() != grid.len() || red.lights.len() != grid.len() {
            bail!("'{}': expected the ubo151 grid", self.red.display());
        }
        let target = redyed_dye.measured();
        let measured = red_dye.measured();
        let k_linear = red_dye.factors(target, Response::Linear, None)?;
        let k_km = red_dye.factors(target, Response::KubelkaMunk, None)?;
        let (red_total, redyed_total) = (red_dye.total(), redyed_dye.total());
        let k_naive: [f64; 3] = std::array::from_fn(|c| redyed_total[c] / red_total[c].max(1e-12));
        println!(
            "red dye {} -> target {} (the re-dyed material's measured dye); naive factors on \
             the whole reflectance {:.3}, {:.3}, {:.3}",
            recolour::describe(measured),
            recolour::describe(target),
            k_naive[0],
            k_naive[1],
            k_naive[2]
        );
        let resolution = [h.width, h.height];
        let sample = Some(self.error_texels);
        let mut bench = format!(
            "bench: stage=recolour-check target={} measured={}",
            recolour::hex(target),
            recolour::hex(measured)
        );
        let mut worst_ratio = 0.0f64;
        for (si, s) in red.states.iter().enumerate() {
            let name = &s.header.name;
            let Some(ri) = redyed.states.iter().position(|x| &x.header.name == name) else {
                bail!("'{}' has no state '{name}'", self.redyed.display());
            };
            let manifest_path = self.captures.join(name).join("manifest.toml");
            let manifest = btf_capture::Manifest::load(&manifest_path)?;
            let truth = truth::truth_rgb(&manifest, &grid, truth::Truth::Area)?;
            let red = &red;
            let naive = |t: usize| -> Result<Vec<[f64; 3]>> {
                Ok(state_rgb(red, si, t)
                    .into_iter()
                    .map(|rgb| std::array::from_fn(|c| rgb[c] * k_naive[c]))
                    .collect())
            };
            let redyed_rgb = |t: usize| -> Result<Vec<[f64; 3]>> { Ok(state_rgb(&redyed, ri, t)) };
            let recoloured = edited(red, &red_dye, si, &k_linear);
            let km = edited(red, &red_dye, si, &k_km);
            let err = |a: &truth::TexelRgb, b: &truth::TexelRgb| {
                truth::rel_error(&grid, resolution, a, b, sample)
            };
            let e_rec = err(&recoloured, &*truth)?;
            let e_own = err(&redyed_rgb, &*truth)?;
            let e_naive = err(&naive, &*truth)?;
            let e_km = err(&km, &*truth)?;
            let e_mat = err(&recoloured, &redyed_rgb)?;
            let ratio = e_rec.overall / e_own.overall.max(1e-12);
            worst_ratio = worst_ratio.max(ratio);
            let worst_ring = |e: &truth::RelError| {
                e.by_view_ring
                    .iter()
                    .chain(&e.by_light_ring)
                    .map(|r| r.1)
                    .fold(0.0, f64::max)
            };
            println!(
                "  {name}: against the re-dyed truth (area): recoloured {:.4}, re-dyed material \
                 {:.4} (ratio {ratio:.2}), naive {:.4}, Kubelka-Munk {:.4}; recoloured against \
                 the re-dyed material {:.4}; worst ring recoloured {:.4}, re-dyed {:.4}",
                e_rec.overall,
                e_own.overall,
                e_naive.overall,
                e_km.overall,
                e_mat.overall,
                worst_ring(&e_rec),
                worst_ring(&e_own)
            );
            let rings = |e: &truth::RelError| {
                e.by_view_ring
                    .iter()
                    .map(|(t, v)| format!("{t:.0}:{v:.3}"))
                    .collect::<Vec<_>>()
                    .join(",")
            };
            println!("    view rings, recoloured: {}", rings(&e_rec));
            println!("    view rings, re-dyed:    {}", rings(&e_own));
            println!("    view rings, naive:      {}", rings(&e_naive));
            bench += &format!(
                " {name}_recoloured={:.4} {name}_redyed={:.4} {name}_naive={:.4} {name}_km={:.4} \
                 {name}_vs_material={:.4} {name}_ratio={ratio:.3} {name}_rings_recoloured={} \
                 {name}_rings_redyed={} {name}_rings_naive={}",
                e_rec.overall,
                e_own.overall,
                e_naive.overall,
                e_km.overall,
                e_mat.overall,
                rings(&e_rec),
                rings(&e_own),
                rings(&e_naive)
            );
        }
        if let (Some(scene), Some(images)) = (&self.scene, &self.images) {
            let [recoloured, red] = side_by_side(scene, &self.redyed, target, images)?;
            println!(
                "wrote {}; the renders against the re-dyed one (relative RMSE): recoloured \
                 {recoloured:.4}, the red material unrecoloured {red:.4}",
                images.display()
            );
            bench += &format!(" render_recoloured={recoloured:.4} render_red={red:.4}");
        }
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

/// Renders `scene` (of the red material) recoloured to `target` and with `redyed` in its
/// place, on the CPU, and writes recoloured | re-dyed | 4 x |difference| side by side;
/// returns the relative RMSE against the re-dyed render of the recoloured render and of the
/// red one unrecoloured.
fn side_by_side(scene: &Path, redyed: &Path, target: [f64; 3], out: &Path) -> Result<[f64; 2]> {
    let text = btf_core::toml_file::read(scene)?;
    let mut doc: toml::Table = toml::from_str(&text)?;
    let dir = scene.parent().unwrap_or(Path::new("."));
    let red = dir.join(
        doc.get("material")
            .and_then(|m| m.as_str())
            .context("scene.material")?,
    );
    let tmp = out.with_extension("scenes");
    std::fs::create_dir_all(&tmp)?;
    let abs = |p: &Path| std::fs::canonicalize(p).unwrap_or_else(|_| p.to_owned());
    let to = format!("{},{},{}", target[0], target[1], target[2]);
    let mut recolour = toml::Table::new();
    recolour.insert("to".into(), toml::Value::String(to));
    let mut render = |material: &Path, recolour: Option<&toml::Table>, name: &str| -> Result<_> {
        doc.insert(
            "material".into(),
            toml::Value::String(abs(material).display().to_string()),
        );
        match recolour {
            Some(r) => doc.insert("recolour".into(), toml::Value::Table(r.clone())),
            None => doc.remove("recolour"),
        };
        let path = tmp.join(name);
        std::fs::write(&path, toml::to_string(&doc)?)?;
        let prepared = btf_render::Prepared::load(&path, true, false)?;
        Ok((prepared.render_cpu(), prepared.scene.scene.exposure))
    };
    let (a, exposure) = render(&red, Some(&recolour), "recoloured.toml")?;
    let (b, _) = render(redyed, None, "redyed.toml")?;
    let (plain, _) = render(&red, None, "red.toml")?;
    let rel = |x: &btf_render::cpu::Image| {
        let (mut e, mut n) = (0.0f64, 0.0f64);
        for (p, q) in x.pixels.iter().zip(&b.pixels) {
            for c in 0..3 {
                e += (p[c] as f64 - q[c] as f64).powi(2);
                n += (q[c] as f64).powi(2);
            }
        }
        (e / n.max(1e-30)).sqrt()
    };
    let errors = [rel(&a), rel(&plain)];
    let (w, h) = (a.width as usize, a.height as usize);
    let mut linear = vec![[0.0f32; 3]; 3 * w * h];
    for y in 0..h {
        for x in 0..w {
            let (p, q) = (a.pixels[y * w + x], b.pixels[y * w + x]);
            linear[y * 3 * w + x] = p;
            linear[y * 3 * w + w + x] = q;
            linear[y * 3 * w + 2 * w + x] = std::array::from_fn(|c| 4.0 * (p[c] - q[c]).abs());
        }
    }
    crate::preview::write_png_exposed(&linear, 3 * w, h, exposure, out)?;
    Ok(errors)
}
