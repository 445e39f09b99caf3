//! Helpers of the renderer's tests: the synthetic material of `btf_render::testing`, small.

use btf_merge::Subset;
use btf_merge::format::MaterialFile;
use std::path::{Path, PathBuf};

/// The synthetic test material, 8 x 8 texels, 3/1/1 components.
pub fn material(dir: &Path, symmetry: &str, brushed: &[(&str, f32)]) -> PathBuf {
    btf_render::testing::write_material(dir, symmetry, brushed, 8, 8, [3, 1, 1])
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
