//! `cargo xtask bench render`: frame times of the GPU renderer for a paper-sized material
//! (900 x 400 texels, 50/8/8 components, three states, 151 x 151-like cost per lookup),
//! idle and while painting (a moving stroke, its rectangle uploaded every frame), with one
//! light and eight, at 1280 x 720 and 1920 x 1080, with the nearest-texel read, mip-mapping,
//! mip-mapping with seamless tiling and anisotropic filtering, and both loop orders of the
//! shader (`READS_ONCE`); and the CPU reference on the same frame, measured in the same run,
//! as the baseline the GPU figures are a ratio to.
//!
//! usage: bench_render [--quick] [--out DIR] [--material-only]
//!
//! `--material-only` writes the material (DIR/test.material) and stops: `cargo xtask bench
//! web` loads it in the browser viewer.

use btf_render::Prepared;
use btf_render::brush::Stroke;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// One measured configuration.
struct Case {
    resolution: [u32; 2],
    lights: usize,
    filter: &'static str,
    tiling: &'static str,
    reads_once: bool,
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = args.iter().any(|a| a == "--quick");
    let out = args
        .iter()
        .position(|a| a == "--out")
        .and_then(|i| args.get(i + 1))
        .map_or_else(|| PathBuf::from("target/bench-render"), PathBuf::from);
    std::fs::create_dir_all(&out).unwrap();
    // The scene names the material by absolute path (scene paths resolve from the scene).
    let out = std::path::absolute(&out).unwrap();
    let (w, h) = if quick { (225, 100) } else { (900, 400) };
    let t = Instant::now();
    let material = btf_render::testing::write_material_with(
        &out,
        "none",
        &[("along", 0.0), ("against", 180.0)],
        w,
        h,
        [50, 8, 8],
        btf_render::testing::Options::default(),
    );
    println!(
        "material: {w} x {h} texels, 50/8/8, 3 states, {:.1} MB, written in {:.1} s",
        std::fs::metadata(&material).unwrap().len() as f64 / 1e6,
        t.elapsed().as_secs_f64()
    );
    if args.iter().any(|a| a == "--material-only") {
        return;
    }
    let small = if quick { [320, 180] } else { [1280, 720] };
    let mut cases = Vec::new();
    // Every sampling and both loop orders at the smaller size; the defaults at the larger.
    for lights in [1usize, 8] {
        for (filter, tiling) in [
            ("nearest", "plain"),
            ("mipmap", "plain"),
            ("mipmap", "seamless"),
            ("anisotropic", "seamless"),
        ] {
            for reads_once in [true, false] {
                cases.push(Case {
                    resolution: small,
                    lights,
                    filter,
                    tiling,
                    reads_once,
                });
            }
        }
    }
    if !quick {
        for lights in [1usize, 8] {
            cases.push(Case {
                resolution: [1920, 1080],
                lights,
                filter: "mipmap",
                tiling: "plain",
                reads_once: true,
            });
        }
    }
    let mut md = String::from(
        "| resolution | lights | sampling | loop | mode | GPU ms/frame | GPU FPS | CPU reference ms | GPU speed-up |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut fetch_notes = String::new();
    let mut device = String::new();
    for c in &cases {
        let [rw, rh] = c.resolution;
        let lights = c.lights;
        let (filter, tiling) = (c.filter, c.tiling);
        let mut light_text = String::new();
        for i in 0..lights {
            let a = i as f32 * std::f32::consts::TAU / lights as f32;
            light_text += &format!(
                "[[lights]]\nkind = \"directional\"\ndirection = [{}, {}, 0.8]\nirradiance = [{}, {}, {}]\n",
                a.cos(),
                a.sin(),
                1.0 / lights as f32,
                1.0 / lights as f32,
                1.0 / lights as f32
            );
        }
        let scene = out.join("scene.toml");
        std::fs::write(
            &scene,
            format!(
                "material = \"{}\"\nresolution = [{rw}, {rh}]\ndirection_resolution = [1024, 512]\n\
                 filter = \"{filter}\"\ntiling = \"{tiling}\"\n\
                 [mesh]\nkind = \"plane\"\nsize = 2.0\n[camera]\nposition = [0.0, -1.6, 1.6]\n\
                 fov_deg = 50.0\n{light_text}",
                material.display()
            ),
        )
        .unwrap();
        let mut p = Prepared::load(&scene, true, true).unwrap();
        let mut g = p.gpu().unwrap();
        g.set_reads_once(c.reads_once);
        device.clone_from(&g.adapter);
        let bg = glam::Vec3::ZERO;
        // Warm up (pipeline compilation, first uploads); the CPU factors are built once,
        // outside the timed render.
        g.frame(&p.view, &p.lights, bg, false).unwrap();
        g.wait().unwrap();
        p.eval.prepare_cpu(&p.material);
        let frames = if quick { 3 } else { 2 };
        let order = if c.reads_once {
            "reads once"
        } else {
            "per light"
        };
        for mode in ["idle", "painting"] {
            let start = Instant::now();
            let mut uploaded = 0u64;
            for f in 0..frames {
                if mode == "painting" {
                    // A brush moving across the middle, one short segment per frame.
                    let x = 0.2 + 0.05 * f as f32;
                    if let Some(rect) = p.directions.paint(&Stroke {
                        points: vec![[x, 0.5], [x + 0.05, 0.52]],
                        radius: 0.08,
                        softness: 0.5,
                    }) {
                        uploaded += rect.area() * 16;
                        g.update_directions(&p.directions, rect);
                    }
                }
                g.frame(&p.view, &p.lights, bg, false).unwrap();
            }
            g.wait().unwrap();
            let gpu_ms = start.elapsed().as_secs_f64() * 1e3 / frames as f64;
            // The CPU reference on the same frame (once: it is the slow one).
            let t = Instant::now();
            let _ = p.render_cpu();
            let cpu_ms = t.elapsed().as_secs_f64() * 1e3;
            println!(
                "bench: stage=render resolution={rw}x{rh} lights={lights} filter={filter} \
                 tiling={tiling} reads_once={} mode={mode} gpu_ms={gpu_ms:.1} fps={:.2} \
                 cpu_ms={cpu_ms:.1} speedup={:.2} uploaded_bytes_per_frame={} device=\"{}\"",
                c.reads_once,
                1e3 / gpu_ms,
                cpu_ms / gpu_ms,
                uploaded / frames as u64,
                g.adapter
            );
            writeln!(
                md,
                "| {rw} x {rh} | {lights} | {filter}, {tiling} | {order} | {mode} | {gpu_ms:.1} | {:.2} | {cpu_ms:.0} | {:.2}x |",
                1e3 / gpu_ms,
                cpu_ms / gpu_ms
            )
            .unwrap();
        }
        if lights == 1 && c.reads_once && rw == small[0] {
            // Texture bytes fetched per fragment, before any cache, for one state (two in
            // blended stroke edges): the view lookup cell (indices and weights, 16 + 16
            // bytes) and per layer the eigen-texture taps of 8 bytes (RGBA16F: 1 nearest, 4
            // to 8 trilinear, 12 to 24 seamless, up to 96 anisotropic and seamless; the upper
            // count is charged), once for every light; then per light its lookup cell and per
            // layer 9 eigen-ABRDF texels; plus the direction texels (1, else 4, of 16 bytes).
            let layers: usize = p.eval.layers.iter().sum();
            let taps = match (filter, tiling) {
                ("nearest", "plain") => 1,
                ("anisotropic", "plain") => 32,
                ("anisotropic", _) => 96,
                (_, "plain") => 8,
                _ => 24,
            };
            let dir = if filter == "nearest" { 16 } else { 64 };
            let fixed = 32 + layers * taps * 8 + dir;
            let per_light = 32 + layers * 9 * 8;
            println!(
                "bench: stage=render-fetch filter={filter} tiling={tiling} layers={layers} \
                 bytes_per_fragment_fixed={fixed} bytes_per_fragment_per_light={per_light} \
                 material_upload_bytes={}",
                g.material_bytes
            );
            writeln!(
                fetch_notes,
                "- {filter}, {tiling}: at most {fixed} bytes per fragment and state that do not \
                 depend on the light, plus {per_light} per light; material on the GPU: {:.1} MB.",
                g.material_bytes as f64 / 1e6
            )
            .unwrap();
        }
    }
    md += &format!(
        "\nTexture bytes fetched, before caches:\n\n{fetch_notes}\n<!-- device: {device} -->\n"
    );
    std::fs::write(out.join("report.md"), &md).unwrap();
    println!("{md}");
    println!("wrote {}", out.join("report.md").display());
}
