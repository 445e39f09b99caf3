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
    let ext = a.out.extension().and_then(|e| e.to_str()).unwrap_or("");
    let [w, h] = prepared.scene.scene.resolution;
    match ext {
        "png" => crate::preview::write_png_exposed(
            &image.pixels,
            w as usize,
            h as usize,
            prepared.scene.scene.exposure,
            a.out,
        )?,
        "exr" => {
            let mut img = btf_capture::RgbImage::new(w as usize, h as usize);
            img.pixels.clone_from(&image.pixels);
            btf_capture::write_rgb(
                a.out,
                &img,
                btf_capture::PixelType::Float,
                btf_capture::ExrCompression::Zip,
            )?;
        }
        other => bail!(
            "--out '{}': extension '{other}', expected png or exr",
            a.out.display()
        ),
    }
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
