//! `btf render`: a scene rendered headless to PNG or EXR, on the GPU or the CPU reference.

use anyhow::{Context, Result, bail};
use btf_render::{Backend, Prepared};
use std::path::Path;
use std::time::Instant;

/// What `btf render` was asked to do.
pub struct RenderArgs<'a> {
    /// The scene.
    pub scene: &'a Path,
    /// PNG or EXR to write.
    pub out: &'a Path,
    /// Where to render.
    pub backend: Backend,
    /// Leave the scene's strokes out (the initial state everywhere).
    pub no_strokes: bool,
    /// Also render on the CPU and print the difference.
    pub compare_cpu: bool,
    /// For a synthetic material: its config, to render the analytic model too.
    pub truth: Option<&'a Path>,
}

/// The same scene rendered with the analytic material of a synthetic config in place of the
/// merged one (same brush logic, frames and texels; rho at each texel's centre).
fn render_truth(prepared: &Prepared, config: &Path) -> Result<btf_render::cpu::Image> {
    let config = btf_synth::MaterialConfig::load(config)?;
    let fm = config.material();
    let mut index = Vec::new();
    for s in &prepared.material.states {
        let name = &s.header.name;
        index.push(
            fm.states
                .iter()
                .position(|x| &x.name == name)
                .with_context(|| format!("the synthetic config has no state '{name}'"))?,
        );
    }
    let [tw, th] = prepared.eval.size;
    let [sw, sh] = config.synthetic.sample.size_mm;
    let rho = |state: usize, texel: usize, wo: glam::Vec3, wi: glam::Vec3| {
        if wo.z <= 0.0 || wi.z <= 0.0 {
            return glam::Vec3::ZERO;
        }
        let (x, y) = ((texel as u32 % tw) as f64, (texel as u32 / tw) as f64);
        let pos = [
            ((x + 0.5) / tw as f64 - 0.5) * sw,
            ((y + 0.5) / th as f64 - 0.5) * sh,
        ];
        let r = fm.rho(
            index[state],
            pos,
            wi.normalize().as_dvec3(),
            wo.normalize().as_dvec3(),
        );
        glam::Vec3::new(r[0] as f32, r[1] as f32, r[2] as f32)
    };
    Ok(btf_render::cpu::render_with(
        &prepared.eval,
        &rho,
        &prepared.mesh,
        &prepared.view,
        &prepared.lights,
        &prepared.directions,
        glam::Vec3::from(prepared.scene.scene.background),
    ))
}

fn write_image(image: &btf_render::cpu::Image, exposure: f32, out: &Path) -> Result<()> {
    let (w, h) = (image.width as usize, image.height as usize);
    match out.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "png" => crate::preview::write_png_exposed(&image.pixels, w, h, exposure, out),
        "exr" => {
            let mut img = btf_capture::RgbImage::new(w, h);
            img.pixels.clone_from(&image.pixels);
            Ok(btf_capture::write_rgb(
                out,
                &img,
                btf_capture::PixelType::Float,
                btf_capture::ExrCompression::Zip,
            )?)
        }
        other => bail!(
            "--out '{}': extension '{other}', expected png or exr",
            out.display()
        ),
    }
}

/// Relative RMSE and the largest absolute difference between two images.
pub fn difference(a: &btf_render::cpu::Image, b: &btf_render::cpu::Image) -> (f64, f64) {
    let (mut e, mut n, mut max) = (0.0f64, 0.0f64, 0.0f64);
    for (p, q) in a.pixels.iter().zip(&b.pixels) {
        for c in 0..3 {
            let d = (p[c] - q[c]) as f64;
            e += d * d;
            n += (q[c] as f64).powi(2);
            max = max.max(d.abs());
        }
    }
    ((e / n.max(f64::MIN_POSITIVE)).sqrt(), max)
}

/// Renders and writes the frame.
pub fn render(a: &RenderArgs) -> Result<()> {
    let start = Instant::now();
    let prepared = Prepared::load(a.scene, !a.no_strokes, false)?;
    let load_s = start.elapsed().as_secs_f64();
    let t = Instant::now();
    let (image, device) = prepared.render(a.backend)?;
    let render_s = t.elapsed().as_secs_f64();
    if let Some(bad) = image.pixels.iter().flatten().find(|v| !v.is_finite()) {
        bail!("the frame holds a non-finite value ({bad}); this is a bug");
    }
    let [w, h] = prepared.scene.scene.resolution;
    write_image(&image, prepared.scene.scene.exposure, a.out)?;
    let states: Vec<&str> = prepared
        .material
        .states
        .iter()
        .map(|s| s.header.name.as_str())
        .collect();
    println!(
        "rendered '{}' ({w} x {h}) on {device} in {render_s:.3} s; states loaded {states:?}, \
         layers {:?}, {:.2} MB read",
        a.scene.display(),
        prepared.eval.layers,
        prepared.bytes_read as f64 / 1e6
    );
    let mut bench = format!(
        "bench: stage=render load_seconds={load_s:.3} render_seconds={render_s:.3} \
         bytes_read={} states={}",
        prepared.bytes_read,
        states.len()
    );
    if a.compare_cpu {
        let cpu = prepared.render_cpu();
        let (rel, max) = difference(&image, &cpu);
        println!(
            "against the CPU reference: relative RMSE {rel:.3e}, largest difference {max:.3e}"
        );
        bench += &format!(" rel_rmse_vs_cpu={rel:.4e} max_abs_vs_cpu={max:.4e}");
    }
    if let Some(config) = a.truth {
        let truth = render_truth(&prepared, config)?;
        let (rel, _) = difference(&image, &truth);
        let stem = a.out.file_stem().unwrap_or_default().to_string_lossy();
        let ext = a.out.extension().unwrap_or_default().to_string_lossy();
        let truth_out = a.out.with_file_name(format!("{stem}-truth.{ext}"));
        write_image(&truth, prepared.scene.scene.exposure, &truth_out)?;
        println!(
            "against the analytic model ({}): relative RMSE {rel:.4}; wrote {}",
            config.display(),
            truth_out.display()
        );
        bench += &format!(" rel_rmse_vs_truth={rel:.5}");
    }
    println!("{bench}");
    println!("wrote {}", a.out.display());
    Ok(())
}

/// Parses `--backend`.
pub fn parse_backend(text: &str) -> Result<Backend> {
    match text {
        "gpu" => Ok(Backend::Gpu),
        "cpu" => Ok(Backend::Cpu),
        "auto" => Ok(Backend::Auto),
        other => Err(anyhow::anyhow!(
            "--backend '{other}': expected gpu, cpu or auto"
        ))
        .context("bad argument"),
    }
}
