//! Helpers of the renderer's tests: the synthetic material of `btf_render::testing`, small.

use btf_merge::Subset;
use btf_merge::format::MaterialFile;
use std::path::{Path, PathBuf};

/// The synthetic test material, 8 x 8 texels, 3/1/1 components.
#[allow(dead_code)]
pub fn material(dir: &Path, symmetry: &str, brushed: &[(&str, f32)]) -> PathBuf {
    btf_render::testing::write_material_with(
        dir,
        symmetry,
        brushed,
        8,
        8,
        [3, 1, 1],
        btf_render::testing::Options::default(),
    )
}

/// Loads every part of a material.
#[allow(dead_code)]
pub fn load(path: &Path) -> btf_merge::Material {
    MaterialFile::open(path)
        .unwrap()
        .load(&Subset::default())
        .unwrap()
}

/// A scene file next to the material.
#[allow(dead_code)]
pub fn scene(dir: &Path, material: &Path, extra: &str) -> PathBuf {
    let text = format!(
        r#"material = "{}"
resolution = [160, 128]
direction_resolution = [64, 64]
[mesh]
kind = "plane"
size = 2.0
[camera]
position = [0.3, -2.0, 2.0]
target = [0.0, 0.0, 0.0]
fov_deg = 45.0
[[lights]]
kind = "directional"
direction = [-0.4, -0.6, 1.0]
{extra}"#,
        material.display()
    );
    let path = dir.join("scene.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// 8-bit sRGB of a linear image times `exposure`.
#[allow(dead_code)]
pub fn srgb8(img: &btf_render::cpu::Image, exposure: f32) -> Vec<u8> {
    img.pixels
        .iter()
        .flatten()
        .map(|&v| {
            let v = (v * exposure).clamp(0.0, 1.0);
            let s = if v <= 0.003_130_8 {
                12.92 * v
            } else {
                1.055 * v.powf(1.0 / 2.4) - 0.055
            };
            (s * 255.0 + 0.5) as u8
        })
        .collect()
}

/// Mean FLIP error between two renders (0: identical, 1: as different as can be).
#[allow(dead_code)]
pub fn flip(a: &btf_render::cpu::Image, b: &btf_render::cpu::Image, exposure: f32) -> f32 {
    let fa = nv_flip::FlipImageRgb8::with_data(a.width, a.height, &srgb8(a, exposure));
    let fb = nv_flip::FlipImageRgb8::with_data(b.width, b.height, &srgb8(b, exposure));
    let err = nv_flip::flip(fa, fb, nv_flip::DEFAULT_PIXELS_PER_DEGREE);
    nv_flip::FlipPool::from_image(&err).mean()
}

/// Relative RMSE of `a` against `b`.
#[allow(dead_code)]
pub fn rel_rmse(a: &btf_render::cpu::Image, b: &btf_render::cpu::Image) -> f64 {
    btf_core::metrics::rel_l2_pairs(
        a.pixels
            .iter()
            .zip(&b.pixels)
            .flat_map(|(p, q)| (0..3).map(move |c| (p[c] as f64, q[c] as f64))),
    )
}

/// True (and says so) where the GPU tests skip: `BTF_SKIP_GPU`, or no adapter outside the
/// gate (`btf_render::gpu::skip_gpu_test`).
#[allow(dead_code)]
pub fn skip_gpu() -> bool {
    btf_render::gpu::skip_gpu_test()
}
