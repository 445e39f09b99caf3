//! Texture filtering and seamless tiling, measured: a magnified checkerboard shows no blocks,
//! a minified plane at a grazing angle aliases no more with the GPU's mip-mapping than with
//! the CPU reference's (and far less than without mips), and seamless tiling removes the
//! tile period from a frame while keeping its mean colour and variance. The CPU parts run
//! everywhere; the GPU parts run on the software Vulkan driver (`BTF_SKIP_GPU=1` skips them).

mod common;

use btf_render::Prepared;
use btf_render::cpu::Image;
use btf_render::shade::{Filter, Tiling};
use btf_render::testing::{Options, Pattern, write_material_with};
use std::path::{Path, PathBuf};

/// A scene file with the given mesh, camera and sampling, one directional light.
#[allow(clippy::too_many_arguments)]
fn scene(
    dir: &Path,
    name: &str,
    material: &Path,
    uv_scale: f32,
    camera: &str,
    resolution: [u32; 2],
    filter: &str,
    tiling: &str,
) -> PathBuf {
    let text = format!(
        r#"material = "{}"
resolution = [{}, {}]
filter = "{filter}"
tiling = "{tiling}"
[mesh]
kind = "plane"
size = 2.0
uv_scale = {uv_scale}
[camera]
{camera}
[[lights]]
kind = "directional"
direction = [-0.3, -0.5, 1.0]
"#,
        material.display(),
        resolution[0],
        resolution[1]
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

fn luminance(img: &Image) -> Vec<f64> {
    img.pixels
        .iter()
        .map(|p| 0.2126 * p[0] as f64 + 0.7152 * p[1] as f64 + 0.0722 * p[2] as f64)
        .collect()
}

/// The largest luminance step between horizontal or vertical neighbours, over the mean.
fn largest_step(img: &Image) -> f64 {
    let l = luminance(img);
    let (w, h) = (img.width as usize, img.height as usize);
    let mean = l.iter().sum::<f64>() / l.len() as f64;
    let mut step = 0f64;
    for y in 0..h - 1 {
        for x in 0..w - 1 {
            let c = l[y * w + x];
            step = step
                .max((l[y * w + x + 1] - c).abs())
                .max((l[(y + 1) * w + x] - c).abs());
        }
    }
    step / mean
}

/// A frontal camera that sees exactly the 2 x 2 plane (so one tile of `uv_scale` spans
/// `width / uv_scale` pixels, with no perspective change across the frame).
const FRONTAL: &str = "position = [0.0, 0.0, 3.0]\ntarget = [0.0, 0.0, 0.0]\nup = [0.0, 1.0, \
                       0.0]\nfov_deg = 36.869898";

#[test]
fn a_magnified_checkerboard_renders_without_blocks() {
    let dir = tempfile::tempdir().unwrap();
    let options = Options {
        pattern: Pattern::Checker,
        f32: false,
    };
    let m = write_material_with(dir.path(), "none", &[], 8, 8, [3, 1, 1], options);
    let render = |filter: &str| {
        let s = scene(
            dir.path(),
            filter,
            &m,
            1.0,
            FRONTAL,
            [128, 128],
            filter,
            "plain",
        );
        Prepared::load(&s, true, true).unwrap()
    };
    // 16 pixels per texel.
    let nearest = render("nearest").render_cpu();
    let linear = render("linear");
    let linear_cpu = linear.render_cpu();
    let (sn, sl) = (largest_step(&nearest), largest_step(&linear_cpu));
    eprintln!("largest neighbour step over the mean: nearest {sn:.3}, linear {sl:.3}");
    // Nearest steps by the whole checker contrast at texel edges; bilinear spreads it over
    // 16 pixels (measured: nearest 0.77, linear 0.065).
    assert!(sn > 0.5, "nearest {sn}");
    assert!(sl < sn / 6.0, "linear {sl} against nearest {sn}");
    let mip = render("mipmap").render_cpu();
    // Magnified, mip-mapping reads level 0 only: exactly the bilinear frame.
    assert_eq!(mip.pixels, linear_cpu.pixels);
    if common::skip_gpu() {
        return;
    }
    let gpu = linear
        .gpu()
        .unwrap()
        .frame(&linear.view, &linear.lights, glam::Vec3::ZERO, true)
        .unwrap()
        .unwrap();
    let f = common::flip(&gpu, &linear_cpu, 2.0);
    eprintln!("magnified checkerboard, GPU against CPU: FLIP {f:.5}");
    assert!(f < 0.01, "FLIP {f}");
    assert!(largest_step(&gpu) < sn / 6.0);
}

/// Mean squared difference of two luminance images, over the reference's mean squared.
fn energy(a: &[f64], reference: &[f64]) -> f64 {
    let e: f64 = a.iter().zip(reference).map(|(x, y)| (x - y).powi(2)).sum();
    let n: f64 = reference.iter().map(|y| y * y).sum();
    e / n
}

/// `factor x factor` box average of an image's luminance.
fn downsample(img: &Image, factor: usize) -> Vec<f64> {
    let l = luminance(img);
    let (w, h) = (img.width as usize / factor, img.height as usize / factor);
    let mut out = vec![0f64; w * h];
    for y in 0..h * factor {
        for x in 0..w * factor {
            out[(y / factor) * w + x / factor] +=
                l[y * img.width as usize + x] / (factor * factor) as f64;
        }
    }
    out
}

#[test]
fn a_minified_plane_at_a_grazing_angle_aliases_no_more_than_the_mip_mapped_reference() {
    let dir = tempfile::tempdir().unwrap();
    // Squares of 4 texels: structure that survives the first mip levels, so that what each
    // filter keeps and loses shows.
    let options = Options {
        pattern: Pattern::Squares(4),
        f32: false,
    };
    let m = write_material_with(dir.path(), "none", &[], 64, 64, [3, 1, 1], options);
    // 8 repeats of 64 texels across the plane, seen at about 75 degrees from the normal.
    let grazing = "position = [0.0, -2.6, 0.7]\ntarget = [0.0, 0.0, 0.0]\nfov_deg = 40.0";
    let (w, h, factor) = (192u32, 128u32, 6u32);
    let load = |name: &str, filter: &str, res: [u32; 2]| {
        let s = scene(dir.path(), name, &m, 8.0, grazing, res, filter, "plain");
        Prepared::load(&s, true, true).unwrap()
    };
    // The reference: 6 x 6 samples per pixel, each bilinear, box-averaged.
    let reference = downsample(
        &load("reference", "linear", [w * factor, h * factor]).render_cpu(),
        factor as usize,
    );
    let nearest = luminance(&load("nearest", "nearest", [w, h]).render_cpu());
    let linear = luminance(&load("linear", "linear", [w, h]).render_cpu());
    let mip = load("mipmap", "mipmap", [w, h]);
    let mip_cpu = mip.render_cpu();
    let (en, el, em) = (
        energy(&nearest, &reference),
        energy(&linear, &reference),
        energy(&luminance(&mip_cpu), &reference),
    );
    eprintln!(
        "aliasing energy against the 36-sample reference: nearest {en:.4}, linear {el:.4}, \
         mipmap {em:.4}"
    );
    // Measured: nearest 0.168, linear 0.126, mipmap 0.0212 (isotropic mip-mapping trades the
    // aliasing for some blur along the view at this angle, which the energy also counts).
    assert!(em < el / 3.0, "mipmap {em} against linear {el}");
    assert!(em < en / 3.0, "mipmap {em} against nearest {en}");
    // Anisotropic probes along the footprint take back some of that blur (measured 0.0177,
    // 0.84 of mipmap's).
    let aniso = load("anisotropic", "anisotropic", [w, h]);
    let aniso_cpu = aniso.render_cpu();
    let ea = energy(&luminance(&aniso_cpu), &reference);
    eprintln!("anisotropic: {ea:.4}");
    assert!(ea < 0.92 * em, "anisotropic {ea} against mipmap {em}");
    if common::skip_gpu() {
        return;
    }
    for (p, cpu, e_cpu, what) in [
        (&mip, &mip_cpu, em, "mipmap"),
        (&aniso, &aniso_cpu, ea, "anisotropic"),
    ] {
        let gpu = p
            .gpu()
            .unwrap()
            .frame(&p.view, &p.lights, glam::Vec3::ZERO, true)
            .unwrap()
            .unwrap();
        let eg = energy(&luminance(&gpu), &reference);
        let f = common::flip(&gpu, cpu, 2.0);
        eprintln!("GPU {what}: aliasing energy {eg:.4}, FLIP against the CPU's {f:.5}");
        // The same maths; the GPU's quad derivatives and log2 may round a level differently.
        assert!(
            eg <= e_cpu * 1.05 + 1e-5,
            "{what}: GPU {eg} against CPU {e_cpu}"
        );
        assert!(f < 0.02, "{what}: FLIP {f}");
    }
}

/// Normalised autocorrelation of an image's luminance at a shift of `lag` pixels along x
/// and along y (the mean of the two), over the overlapping region.
fn autocorrelation(img: &Image, lag: usize) -> f64 {
    let l = luminance(img);
    let (w, h) = (img.width as usize, img.height as usize);
    let mean = l.iter().sum::<f64>() / l.len() as f64;
    let var = l.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / l.len() as f64;
    let mut acc = 0.0;
    let mut n = 0.0;
    for y in 0..h {
        for x in 0..w {
            if x + lag < w {
                acc += (l[y * w + x] - mean) * (l[y * w + x + lag] - mean);
                n += 1.0;
            }
            if y + lag < h {
                acc += (l[y * w + x] - mean) * (l[(y + lag) * w + x] - mean);
                n += 1.0;
            }
        }
    }
    acc / n / var
}

/// Mean and variance of each colour component over the frame.
fn moments(img: &Image) -> [(f64, f64); 3] {
    std::array::from_fn(|c| {
        let v: Vec<f64> = img.pixels.iter().map(|p| p[c] as f64).collect();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
        (mean, var)
    })
}

#[test]
fn seamless_tiling_hides_the_period_and_keeps_the_mean_and_the_variance() {
    let dir = tempfile::tempdir().unwrap();
    let options = Options {
        pattern: Pattern::Noise,
        f32: false,
    };
    let m = write_material_with(dir.path(), "none", &[], 16, 16, [3, 1, 1], options);
    // 6 tiles across 240 pixels: a period of 40 pixels, 2.5 pixels per texel (so that plain
    // tiling samples the bilinear texture at every phase, as the random offsets do: at an
    // integer magnification the plain frame's variance would depend on the phase).
    let load = |tiling: &str| {
        let s = scene(
            dir.path(),
            tiling,
            &m,
            6.0,
            FRONTAL,
            [240, 240],
            "mipmap",
            tiling,
        );
        Prepared::load(&s, true, true).unwrap()
    };
    let plain = load("plain");
    assert_eq!(plain.eval.sampling.tiling, Tiling::Plain);
    assert_eq!(plain.eval.sampling.filter, Filter::Mipmap);
    let seamless = load("seamless");
    let (a, b) = (plain.render_cpu(), seamless.render_cpu());
    let (ra, rb) = (autocorrelation(&a, 40), autocorrelation(&b, 40));
    eprintln!("autocorrelation at the tile period: plain {ra:.3}, seamless {rb:.3}");
    // Measured: plain 1.000, seamless 0.007 (a factor of 140; asserted: 20).
    assert!(ra > 0.9, "plain tiling repeats exactly: {ra}");
    assert!(rb < ra / 20.0, "seamless {rb} against plain {ra}");
    for (c, ((ma, va), (mb, vb))) in moments(&a).into_iter().zip(moments(&b)).enumerate() {
        eprintln!(
            "component {c}: mean {ma:.4} -> {mb:.4} ({:+.1} %), variance {va:.3e} -> {vb:.3e} \
             ({:+.1} %)",
            100.0 * (mb / ma - 1.0),
            100.0 * (vb / va - 1.0)
        );
        // Measured: means +0.2 %, variances +3.1 % (the exponential of colour model 11 on a
        // blend that is more Gaussian than the uniform noise it mixes).
        assert!(
            (mb / ma - 1.0).abs() < 0.01,
            "mean of component {c}: {ma} -> {mb}"
        );
        assert!(
            (vb / va - 1.0).abs() < 0.08,
            "variance of component {c}: {va} -> {vb}"
        );
    }
    if common::skip_gpu() {
        return;
    }
    let gpu = seamless
        .gpu()
        .unwrap()
        .frame(&seamless.view, &seamless.lights, glam::Vec3::ZERO, true)
        .unwrap()
        .unwrap();
    let f = common::flip(&gpu, &b, 2.0);
    eprintln!("seamless tiling, GPU against CPU: FLIP {f:.5}");
    assert!(f < 0.01, "FLIP {f}");
}
