//! Contact-sheet previews of a capture: one tile per (camera, LED) image, cameras left to
//! right, a few LEDs top to bottom, tone-mapped for people to look at. Data files are never
//! touched; this is only a picture.

use anyhow::{Context, Result};
use btf_capture::{Manifest, read_rgb};
use std::path::Path;

/// LEDs shown by default: one per few rings, from the zenith to the horizon.
pub const DEFAULT_LEDS: [u32; 5] = [0, 40, 90, 150, 190];

/// Writes a PNG contact sheet of `rotation` of a capture, for the given LEDs.
pub fn contact_sheet(manifest: &Manifest, rotation: u32, leds: &[u32], out: &Path) -> Result<()> {
    let leds: Vec<u32> = leds
        .iter()
        .copied()
        .filter(|&l| (l as usize) < manifest.device.leds.len())
        .collect();
    let refs = manifest.image_refs();
    let n_cam = manifest.device.cameras.len();
    let tile = manifest
        .device
        .cameras
        .iter()
        .map(|c| c.image_size)
        .max()
        .unwrap_or([1, 1]);
    let (tw, th) = (tile[0] as usize, tile[1] as usize);
    let (width, height) = (tw * n_cam, th * leds.len());
    let mut linear = vec![[0.0f32; 3]; width * height];
    for (row, &led) in leds.iter().enumerate() {
        for cam in 0..n_cam {
            let r = refs
                .iter()
                .find(|r| r.rotation == rotation && r.camera as usize == cam && r.led == led)
                .context("the manifest lists every image")?;
            let image = read_rgb(&r.path)?;
            for y in 0..image.height.min(th) {
                for x in 0..image.width.min(tw) {
                    linear[(row * th + y) * width + cam * tw + x] = image.at(x, y);
                }
            }
        }
    }
    write_png(&linear, width, height, out)
}

/// Writes linear RGB pixels (row-major, `width x height`) as an sRGB PNG, atomically.
/// Exposure comes from the 99.5th percentile of lit values, so one highlight does not
/// darken the picture; non-finite values show as white.
pub fn write_png(linear: &[[f32; 3]], width: usize, height: usize, out: &Path) -> Result<()> {
    let mut lit: Vec<f32> = linear
        .iter()
        .flatten()
        .copied()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    lit.sort_by(f32::total_cmp);
    let peak = lit
        .get(lit.len() * 995 / 1000)
        .copied()
        .unwrap_or(1.0)
        .max(f32::MIN_POSITIVE);
    write_png_exposed(linear, width, height, 1.0 / peak, out)
}

/// Writes linear RGB as an sRGB PNG with a fixed exposure (values times `exposure`, clipped
/// at 1), so that images of one scene compare by eye; atomically.
pub fn write_png_exposed(
    linear: &[[f32; 3]],
    width: usize,
    height: usize,
    exposure: f32,
    out: &Path,
) -> Result<()> {
    let bytes = srgb8_exposed(linear, exposure);
    let png = image::RgbImage::from_raw(width as u32, height as u32, bytes)
        .context("image buffer size")?;
    save_png(&png, out)
}

pub use btf_build::plot::save_png;

/// 8-bit sRGB of linear RGB times `exposure` (non-finite values white).
pub fn srgb8_exposed(linear: &[[f32; 3]], exposure: f32) -> Vec<u8> {
    let to_srgb = |v: f32| {
        let v = if v.is_finite() {
            (v * exposure).clamp(0.0, 1.0)
        } else {
            1.0
        };
        let s = if v <= 0.003_130_8 {
            12.92 * v
        } else {
            1.055 * v.powf(1.0 / 2.4) - 0.055
        };
        (s * 255.0 + 0.5) as u8
    };
    linear.iter().flat_map(|p| p.map(to_srgb)).collect()
}
