//! A recoloured material against the truth of the same pile re-dyed: the red material's
//! dye edited to the re-dyed one's measured albedo, compared with the re-dyed capture's
//! analytic truth, beside the re-dyed material itself (what measuring the re-dyed pile
//! would give), a naive per-channel scale and the Kubelka-Munk response.

use crate::truth::{self, RelError, TexelRgb, Truth};
use anyhow::{Context, Result, bail};
use btf_core::AngularGrid;
use btf_merge::Material;
use btf_merge::recolour::{self, DyeMap, Response};
use std::path::Path;

/// One state's errors against the re-dyed truth (area footprint).
pub struct StateCheck {
    /// The state's name.
    pub name: String,
    /// The red material recoloured (linear response).
    pub recoloured: RelError,
    /// The re-dyed material, built from its own capture.
    pub redyed: RelError,
    /// The red material scaled per channel by the whole reflectances' ratio.
    pub naive: RelError,
    /// The red material recoloured with the Kubelka-Munk response.
    pub kubelka_munk: RelError,
    /// The recoloured material against the re-dyed material (not the truth).
    pub vs_material: RelError,
}

impl StateCheck {
    /// Recoloured over re-dyed error against the truth (aim: at most 1.5).
    pub fn ratio(&self) -> f64 {
        self.recoloured.overall / self.redyed.overall.max(1e-12)
    }
}

/// The whole check: the dyes and the factors, and every state's errors.
pub struct Check {
    /// The re-dyed material's measured dye albedo: the target.
    pub target: [f64; 3],
    /// The red material's measured dye albedo.
    pub measured: [f64; 3],
    /// The naive factors on the whole reflectance.
    pub naive_factors: [f64; 3],
    /// Per state of the red material.
    pub states: Vec<StateCheck>,
}

impl Check {
    /// The worst state's [`StateCheck::ratio`].
    pub fn worst_ratio(&self) -> f64 {
        self.states
            .iter()
            .map(StateCheck::ratio)
            .fold(0.0, f64::max)
    }
}

/// A material and its dye, as [`check`] compares them.
pub struct Dyed<'a> {
    /// Where it was read from (for messages).
    pub path: &'a Path,
    /// The material, on the ubo151 grid.
    pub material: &'a Material,
    /// Its dye.
    pub dye: &'a DyeMap,
}

/// Linear RGB of one texel of a loaded state at every (view, light), `light + view * n`.
fn state_rgb(m: &Material, state: usize, t: usize) -> Vec<[f64; 3]> {
    let s = &m.states[state];
    let nl = m.lights.len();
    (0..m.views.len() * nl)
        .map(|a| m.decode_rgb(s, a / nl, a % nl, t).unwrap_or([0.0; 3]))
        .collect()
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

/// Recolours `red` to `redyed`'s measured dye and measures it, every state, against the
/// re-dyed capture's truth (`captures/STATE/manifest.toml`) over `error_texels` texels (a
/// seeded stratified subset; all when larger).
pub fn check(red: &Dyed, redyed: &Dyed, captures: &Path, error_texels: usize) -> Result<Check> {
    let h = &red.material.header;
    if (h.width, h.height) != (redyed.material.header.width, redyed.material.header.height) {
        bail!(
            "'{}' and '{}' differ in size",
            red.path.display(),
            redyed.path.display()
        );
    }
    let grid = AngularGrid::ubo151();
    for m in [red, redyed] {
        if m.material.views.len() != grid.len() || m.material.lights.len() != grid.len() {
            bail!("'{}': expected the ubo151 grid", m.path.display());
        }
    }
    let target = redyed.dye.measured();
    let k_linear = red.dye.factors(target, Response::Linear, None)?;
    let k_km = red.dye.factors(target, Response::KubelkaMunk, None)?;
    let (red_total, redyed_total) = (red.dye.total(), redyed.dye.total());
    let k_naive: [f64; 3] = std::array::from_fn(|c| redyed_total[c] / red_total[c].max(1e-12));
    let resolution = [h.width, h.height];
    let mut states = Vec::new();
    for (si, s) in red.material.states.iter().enumerate() {
        let name = &s.header.name;
        let ri = redyed
            .material
            .states
            .iter()
            .position(|x| &x.header.name == name)
            .with_context(|| format!("'{}' has no state '{name}'", redyed.path.display()))?;
        let manifest = btf_capture::Manifest::load(&captures.join(name).join("manifest.toml"))?;
        let truth = truth::truth_rgb(&manifest, &grid, Truth::Area)?;
        let naive = |t: usize| -> Result<Vec<[f64; 3]>> {
            Ok(state_rgb(red.material, si, t)
                .into_iter()
                .map(|rgb| std::array::from_fn(|c| rgb[c] * k_naive[c]))
                .collect())
        };
        let redyed_rgb =
            |t: usize| -> Result<Vec<[f64; 3]>> { Ok(state_rgb(redyed.material, ri, t)) };
        let recoloured = edited(red.material, red.dye, si, &k_linear);
        let km = edited(red.material, red.dye, si, &k_km);
        let err = |a: &TexelRgb, b: &TexelRgb| {
            truth::rel_error(&grid, resolution, a, b, Some(error_texels))
        };
        states.push(StateCheck {
            name: name.clone(),
            recoloured: err(&recoloured, &*truth)?,
            redyed: err(&redyed_rgb, &*truth)?,
            naive: err(&naive, &*truth)?,
            kubelka_munk: err(&km, &*truth)?,
            vs_material: err(&recoloured, &redyed_rgb)?,
        });
    }
    Ok(Check {
        target,
        measured: red.dye.measured(),
        naive_factors: k_naive,
        states,
    })
}

/// Three frames of one scene side by side, and how far two of them are from the third.
pub struct SideBySide {
    /// recoloured | re-dyed | 4 x |difference|, linear RGB, `3 * width` by `height`.
    pub pixels: Vec<[f32; 3]>,
    /// Width of one frame.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// The scene's exposure.
    pub exposure: f32,
    /// Relative RMSE against the re-dyed render: of the recoloured render, and of the red
    /// material unrecoloured.
    pub errors: [f64; 2],
}

/// Renders `scene` (of the red material) recoloured to `target` and with `redyed` in its
/// place, on the CPU. The scenes rendered are written beside `work` (`WORK.scenes/`).
pub fn side_by_side(
    scene: &Path,
    redyed: &Path,
    target: [f64; 3],
    work: &Path,
) -> Result<SideBySide> {
    let text = btf_core::toml_file::read(scene)?;
    let mut doc: toml::Table = toml::from_str(&text)?;
    let dir = scene.parent().unwrap_or(Path::new("."));
    let red = dir.join(
        doc.get("material")
            .and_then(|m| m.as_str())
            .with_context(|| format!("'{}': field `material`: expected a path", scene.display()))?,
    );
    let tmp = work.with_extension("scenes");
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
    let mut pixels = vec![[0.0f32; 3]; 3 * w * h];
    for y in 0..h {
        for x in 0..w {
            let (p, q) = (a.pixels[y * w + x], b.pixels[y * w + x]);
            pixels[y * 3 * w + x] = p;
            pixels[y * 3 * w + w + x] = q;
            pixels[y * 3 * w + 2 * w + x] = std::array::from_fn(|c| 4.0 * (p[c] - q[c]).abs());
        }
    }
    Ok(SideBySide {
        pixels,
        width: w,
        height: h,
        exposure,
        errors,
    })
}
