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
    /// Also render unbrushed and print the continuity of the brushed frame.
    pub continuity: bool,
    /// Instead of one frame: an animated PNG of this many frames, the scene's strokes being
    /// painted (frame i shows the first i / (n - 1) of their total length).
    pub animate: Option<u32>,
}

/// The strokes cut at a fraction of their total length (in the direction texture's uv).
fn strokes_up_to(
    strokes: &[btf_render::brush::Stroke],
    fraction: f32,
) -> Vec<btf_render::brush::Stroke> {
    let length = |s: &btf_render::brush::Stroke| {
        s.points
            .windows(2)
            .map(|w| glam::Vec2::from(w[1]).distance(glam::Vec2::from(w[0])))
            .filter(|d| d.is_finite())
            .sum::<f32>()
    };
    let total: f32 = strokes.iter().map(length).sum();
    let mut left = fraction.clamp(0.0, 1.0) * total;
    let mut out = Vec::new();
    for s in strokes {
        if left <= 0.0 {
            break;
        }
        let mut cut = s.clone();
        cut.points.truncate(1);
        for w in s.points.windows(2) {
            let (a, b) = (glam::Vec2::from(w[0]), glam::Vec2::from(w[1]));
            let d = a.distance(b);
            if !d.is_finite() {
                continue;
            }
            if d <= left {
                cut.points.push(w[1]);
                left -= d;
            } else {
                cut.points.push(a.lerp(b, left / d).to_array());
                left = 0.0;
                break;
            }
        }
        out.push(cut);
    }
    out
}

/// The frames of one prepared scene on the backend chosen, under changing painted
/// directions: the GPU's renderer, its direction texture updated, or the CPU's frames, each
/// shading again only the pixels whose painted direction changed ([`btf_render::cpu::Frames`]).
enum Renderer<'a> {
    Gpu(Box<btf_render::gpu::GpuRenderer>),
    Cpu(btf_render::cpu::Frames<'a>),
}

impl<'a> Renderer<'a> {
    /// `backend` as `Prepared::render` chooses it ([`Prepared::gpu_for`]).
    fn new(prepared: &'a Prepared, backend: Backend) -> Result<Self> {
        Ok(match prepared.gpu_for(backend)? {
            Some(g) => Self::Gpu(Box::new(g)),
            None => Self::Cpu(prepared.cpu_frames()),
        })
    }

    /// The device, in words.
    fn device(&self) -> String {
        match self {
            Self::Gpu(g) => g.adapter.clone(),
            Self::Cpu(_) => "CPU reference".to_string(),
        }
    }

    /// The frame painted as `directions` says.
    fn frame(
        &mut self,
        prepared: &Prepared,
        directions: &btf_render::brush::DirectionTexture,
    ) -> Result<btf_render::cpu::Image> {
        Ok(match self {
            Self::Gpu(g) => {
                let [dw, dh] = prepared.scene.scene.direction_resolution;
                g.update_directions(
                    directions,
                    btf_render::brush::Rect {
                        x0: 0,
                        y0: 0,
                        x1: dw,
                        y1: dh,
                    },
                );
                let bg = glam::Vec3::from(prepared.scene.scene.background);
                g.frame(&prepared.view, &prepared.lights, bg, true)?
                    .context("the frame was read back")?
            }
            Self::Cpu(frames) => frames.frame(directions),
        })
    }
}

/// Renders the scene's strokes being painted into an animated PNG of `frames` frames.
fn animate(a: &RenderArgs, frames: u32) -> Result<()> {
    if frames < 2 {
        bail!("--animate {frames}: expected at least 2 frames");
    }
    if a.out.extension().and_then(|e| e.to_str()) != Some("png") {
        bail!(
            "--out '{}': an animation is written as an animated PNG (.png)",
            a.out.display()
        );
    }
    let start = Instant::now();
    let prepared = Prepared::load(a.scene, false, true)?;
    let strokes = prepared.scene.scene.strokes.clone();
    // On the CPU each frame shades only the pixels whose painted direction changed.
    let mut renderer = Renderer::new(&prepared, a.backend)?;
    let device = renderer.device();
    let [w, h] = prepared.scene.scene.resolution;
    let exposure = prepared.scene.scene.exposure;
    let [dw, dh] = prepared.scene.scene.direction_resolution;
    let mut rgb = Vec::with_capacity(frames as usize);
    for i in 0..frames {
        let mut d = btf_render::brush::DirectionTexture::new(dw, dh);
        for s in strokes_up_to(&strokes, i as f32 / (frames - 1) as f32) {
            d.paint(&s);
        }
        let image = renderer.frame(&prepared, &d)?;
        if let Some(bad) = image.pixels.iter().flatten().find(|v| !v.is_finite()) {
            bail!("frame {i} holds a non-finite value ({bad}); this is a bug");
        }
        rgb.push(crate::preview::srgb8_exposed(&image.pixels, exposure));
    }
    btf_core::io::write_atomically(a.out, |file| {
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_animated(frames, 0).map_err(std::io::Error::other)?;
        // 12 frames per second, and a pause on the finished pattern.
        enc.set_frame_delay(1, 12).map_err(std::io::Error::other)?;
        let mut writer = enc.write_header().map_err(std::io::Error::other)?;
        for (i, frame) in rgb.iter().enumerate() {
            if i + 1 == rgb.len() {
                writer
                    .set_frame_delay(3, 2)
                    .map_err(std::io::Error::other)?;
            }
            writer
                .write_image_data(frame)
                .map_err(std::io::Error::other)?;
        }
        writer.finish().map_err(std::io::Error::other)?;
        Ok::<(), std::io::Error>(())
    })
    .with_context(|| format!("cannot write '{}'", a.out.display()))?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "rendered '{}' ({w} x {h}) as {frames} frames of a stroke being painted on {device} in          {secs:.2} s; wrote {}",
        a.scene.display(),
        a.out.display()
    );
    println!("bench: stage=animation frames={frames} seconds={secs:.3} width={w} height={h}");
    Ok(())
}

/// Relative RMSE over the pixels where `keep(strength)` holds (on the mesh only).
fn difference_where(
    a: &btf_render::cpu::Image,
    b: &btf_render::cpu::Image,
    strength: &[Option<f32>],
    keep: fn(f32) -> bool,
) -> (f64, usize) {
    let mut rel = btf_core::metrics::RelL2::default();
    let mut n = 0;
    for ((p, q), s) in a.pixels.iter().zip(&b.pixels).zip(strength) {
        if s.is_some_and(keep) {
            n += 1;
            for c in 0..3 {
                rel.add(p[c] as f64, q[c] as f64);
            }
        }
    }
    (rel.value(), n)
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
    let (mut rel, mut max) = (btf_core::metrics::RelL2::default(), 0.0f64);
    for (p, q) in a.pixels.iter().zip(&b.pixels) {
        for c in 0..3 {
            rel.add(p[c] as f64, q[c] as f64);
            max = max.max((p[c] - q[c]).abs() as f64);
        }
    }
    (rel.value(), max)
}

/// Renders and writes the frame (or the animation).
pub fn render(a: &RenderArgs) -> Result<()> {
    if let Some(frames) = a.animate {
        return animate(a, frames);
    }
    let start = Instant::now();
    let prepared = Prepared::load(a.scene, !a.no_strokes, false)?;
    let load_s = start.elapsed().as_secs_f64();
    let t = Instant::now();
    // The continuity's unbrushed frame comes from the same renderer (on the CPU it shades
    // only the brushed pixels again).
    let mut renderer = Renderer::new(&prepared, a.backend)?;
    let device = renderer.device();
    let image = renderer.frame(&prepared, &prepared.directions)?;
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
    let strength = (a.truth.is_some() || a.continuity).then(|| {
        btf_render::cpu::strength_map(
            &prepared.eval,
            &prepared.mesh,
            &prepared.view,
            &prepared.directions,
        )
    });
    if let Some(config) = a.truth {
        let truth = btf_eval::render::render_truth(&prepared, config)?;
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
        let strength = strength.as_deref().unwrap_or_default();
        let (on, n_on) = difference_where(&image, &truth, strength, |s| s >= 0.99);
        let (off, n_off) = difference_where(&image, &truth, strength, |s| s <= 0.0);
        if n_on > 0 && n_off > 0 {
            println!(
                "  on the strokes (strength 1, {n_on} pixels) {on:.4}, off them ({n_off} pixels) \
                 {off:.4}: {:.2}x",
                on / off
            );
            bench += &format!(" rel_rmse_vs_truth_on={on:.5} rel_rmse_vs_truth_off={off:.5}");
            // The rule's own floor: the model's states through the renderer's rule.
            let rule = btf_eval::render::render_rule_truth(&prepared, config)?;
            let (r_on, _) = difference_where(&rule, &truth, strength, |s| s >= 0.99);
            let (r_off, _) = difference_where(&rule, &truth, strength, |s| s <= 0.0);
            println!(
                "  the model's own states through the renderer's rule (turned and blended, no \
                 material error) against it: {r_on:.4} on the strokes, {r_off:.4} off them"
            );
            bench += &format!(
                " rule_rel_rmse_vs_truth_on={r_on:.5} rule_rel_rmse_vs_truth_off={r_off:.5}"
            );
        }
    }
    if a.continuity {
        // The unbrushed frame from the same loaded material: only the direction texture
        // changes (no second read of the file).
        let [dw, dh] = prepared.scene.scene.direction_resolution;
        let plain = renderer.frame(&prepared, &btf_render::brush::DirectionTexture::new(dw, dh))?;
        let c = btf_render::continuity::measure(
            &image,
            &plain,
            strength.as_deref().unwrap_or_default(),
        );
        print_continuity(&c);
        bench += &format!(
            " continuity_p999_ratio={:.4} continuity_max_ratio={:.4}",
            c.p999_ratio(),
            c.max_ratio()
        );
        // The floor: the same frame brushed everywhere along the dominant direction (no
        // border, no joint, no turn), measured over the same pixels: the brushed state's own
        // detail against the unbrushed frame's.
        let mut uniform = Prepared::load(a.scene, false, true)?;
        let d = uniform
            .material
            .header
            .dominant_direction_deg
            .unwrap_or(0.0) as f32;
        let (sin, cos) = d.to_radians().sin_cos();
        uniform.directions.texels.fill([cos, sin, 1.0, 0.0]);
        let (floor_frame, _) = uniform.render(a.backend)?;
        let f = btf_render::continuity::measure(
            &floor_frame,
            &plain,
            strength.as_deref().unwrap_or_default(),
        );
        println!(
            "  floor (the same frame brushed everywhere along the nap, the same pixels): \
             {:.2}x / {:.2}x; the brushed frame is {:.2}x / {:.2}x its floor",
            f.p999_ratio(),
            f.max_ratio(),
            c.p999 / f.p999,
            c.max / f.max
        );
        bench += &format!(
            " continuity_floor_p999_ratio={:.4} continuity_floor_max_ratio={:.4}",
            f.p999_ratio(),
            f.max_ratio()
        );
    }
    println!("{bench}");
    println!("wrote {}", a.out.display());
    Ok(())
}

fn print_continuity(c: &btf_render::continuity::Continuity) {
    println!(
        "continuity: steps of log luminance in the brushed region ({} pixel pairs): 99.9th \
         percentile {:.4} = {:.2}x the unbrushed frame's, largest {:.4} = {:.2}x (at pixel \
         {}, {})",
        c.pairs,
        c.p999,
        c.p999_ratio(),
        c.max,
        c.max_ratio(),
        c.max_at.0,
        c.max_at.1
    );
}

/// `btf continuity`: the continuity of two frames already rendered.
pub fn continuity_of(scene: &Path, brushed: &Path, unbrushed: &Path) -> Result<()> {
    let prepared = Prepared::load(scene, true, false)?;
    let [w, h] = prepared.scene.scene.resolution;
    let read = |path: &Path| -> Result<btf_render::cpu::Image> {
        let img = btf_capture::read_rgb(path)?;
        if (img.width, img.height) != (w as usize, h as usize) {
            bail!(
                "'{}' is {} x {} pixels; the scene renders {w} x {h}",
                path.display(),
                img.width,
                img.height
            );
        }
        Ok(btf_render::cpu::Image {
            width: w,
            height: h,
            pixels: img.pixels,
        })
    };
    let (a, b) = (read(brushed)?, read(unbrushed)?);
    let strength = btf_render::cpu::strength_map(
        &prepared.eval,
        &prepared.mesh,
        &prepared.view,
        &prepared.directions,
    );
    let c = btf_render::continuity::measure(&a, &b, &strength);
    print_continuity(&c);
    println!(
        "bench: stage=continuity continuity_p999_ratio={:.4} continuity_max_ratio={:.4}",
        c.p999_ratio(),
        c.max_ratio()
    );
    Ok(())
}
