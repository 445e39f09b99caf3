//! An environment map approximated by a few directional lights (median cut, Debevec 2005):
//! the equirectangular image is split into regions of equal energy, each becoming one light
//! at its energy-weighted mean direction carrying its integrated radiance.
//!
//! Convention: row 0 is the zenith (+z), the last row the nadir; column 0 starts at +x and
//! azimuth grows towards +y.

use crate::shade::ShadeLight;
use glam::Vec3;
use std::f32::consts::PI;
use std::path::Path;

struct Region {
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
}

/// The most pixels an environment map may have (64 Mpixel, 768 MB as f32 RGB: a 16K x 4K
/// panorama); a larger one is refused from its header, before any pixel is allocated.
pub const MAX_ENV_PIXELS: usize = 1 << 26;

/// Refuses what is not a regular file, and headers whose size no environment map has: more
/// than [`MAX_ENV_PIXELS`], or more than 4096 pixels per byte of file (compression shrinks a
/// flat image a thousandfold; a 321-byte header that claims 100000 x 100000 is not a map).
fn check_header(path: &Path) -> Result<(), String> {
    let meta = std::fs::metadata(path).map_err(|e| e.to_string())?;
    if !meta.is_file() {
        return Err("not a regular file".into());
    }
    let headers = exr::meta::MetaData::read_from_file(path, false).map_err(|e| e.to_string())?;
    for h in headers.headers.iter() {
        let (w, ht) = (h.layer_size.width(), h.layer_size.height());
        match w.checked_mul(ht) {
            Some(n) if n > 0 && n <= MAX_ENV_PIXELS && n / 4096 <= meta.len() as usize => {}
            _ => {
                return Err(format!(
                    "header: {w} x {ht} pixels in a file of {} bytes; at most {MAX_ENV_PIXELS} \
                     pixels (and 4096 per byte of file) are read",
                    meta.len()
                ));
            }
        }
    }
    Ok(())
}

/// The `count` lights standing in for the map in `path`.
pub fn median_cut(path: &Path, count: usize) -> Result<Vec<ShadeLight>, String> {
    use exr::prelude::*;
    check_header(path)
        .map_err(|e| format!("cannot read the environment map '{}': {e}", path.display()))?;
    let image = read_first_rgba_layer_from_file(
        path,
        |res, _| {
            (
                res.width(),
                res.height(),
                vec![[0f32; 3]; res.width() * res.height()],
            )
        },
        |(w, _, px), pos, (r, g, b, _a): (f32, f32, f32, f32)| {
            px[pos.y() * *w + pos.x()] = [r, g, b];
        },
    )
    .map_err(|e| format!("cannot read the environment map '{}': {e}", path.display()))?;
    let (w, h, px) = image.layer_data.channel_data.pixels;
    lights_from_pixels(w, h, &px, count)
        .map_err(|e| format!("environment map '{}': {e}", path.display()))
}

/// A procedural studio environment, equirectangular `width x height` linear RGB in this
/// module's convention: a soft key light (a bright disk 12 degrees wide at 40 degrees
/// elevation, azimuth 225 degrees: in front of and to the left of a camera on -y), a dimmer
/// cool rim light behind (azimuth 80 degrees, 25 degrees up), a pale sky gradient and a dark
/// warm floor. The default scenes light the material with it through median cut, so their
/// previews show the pile under an environment, not under two point-like lights.
pub fn studio(width: usize, height: usize) -> Vec<[f32; 3]> {
    let dir = |az: f32, el: f32| {
        let (a, e) = (az.to_radians(), el.to_radians());
        Vec3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin())
    };
    let key = dir(225.0, 40.0);
    let rim = dir(80.0, 25.0);
    let mut px = Vec::with_capacity(width * height);
    for y in 0..height {
        let theta = (y as f32 + 0.5) / height as f32 * PI;
        for x in 0..width {
            let phi = (x as f32 + 0.5) / width as f32 * 2.0 * PI;
            let d = direction(theta, phi);
            let mut c = if d.z >= 0.0 {
                // Sky: brighter and bluer towards the zenith.
                Vec3::new(0.25, 0.28, 0.33) + d.z * Vec3::new(0.10, 0.14, 0.22)
            } else {
                Vec3::new(0.05, 0.04, 0.03)
            };
            // Soft-edged disks (cosine falloff over their last few degrees).
            let disk = |centre: Vec3, radius_deg: f32| {
                let a = d.dot(centre).clamp(-1.0, 1.0).acos().to_degrees();
                ((radius_deg - a) / 3.0).clamp(0.0, 1.0)
            };
            c += disk(key, 6.0) * Vec3::new(60.0, 56.0, 50.0);
            c += disk(rim, 8.0) * Vec3::new(12.0, 14.0, 18.0);
            px.push(c.to_array());
        }
    }
    px
}

/// Writes [`studio`] as a half-float EXR (what `Environment` lights read).
pub fn write_studio(path: &Path, width: usize, height: usize) -> Result<(), String> {
    let px = studio(width, height);
    exr::prelude::write_rgb_file(path, width, height, |x, y| {
        let [r, g, b] = px[y * width + x];
        (
            half::f16::from_f32(r),
            half::f16::from_f32(g),
            half::f16::from_f32(b),
        )
    })
    .map_err(|e| format!("cannot write the environment map '{}': {e}", path.display()))
}

/// Median cut over linear RGB pixels.
pub fn lights_from_pixels(
    w: usize,
    h: usize,
    px: &[[f32; 3]],
    count: usize,
) -> Result<Vec<ShadeLight>, String> {
    if w == 0 || h == 0 || px.len() != w * h {
        return Err(format!("{w}x{h} pixels"));
    }
    if !(1..=16).contains(&count) {
        return Err(format!("count {count}, expected 1 to 16"));
    }
    let d_omega = |y: usize| {
        (2.0 * PI / w as f32) * (PI / h as f32) * ((y as f32 + 0.5) / h as f32 * PI).sin()
    };
    let clean = |v: f32| if v.is_finite() && v > 0.0 { v } else { 0.0 };
    let energy = |x: usize, y: usize| {
        let [r, g, b] = px[y * w + x];
        (0.2126 * clean(r) + 0.7152 * clean(g) + 0.0722 * clean(b)) * d_omega(y)
    };
    let region_energy = |r: &Region| -> f32 {
        (r.y0..r.y1)
            .map(|y| (r.x0..r.x1).map(|x| energy(x, y)).sum::<f32>())
            .sum()
    };
    let mut regions = vec![Region {
        x0: 0,
        x1: w,
        y0: 0,
        y1: h,
    }];
    while regions.len() < count {
        // Split the most energetic region that can still be split.
        let Some((i, _)) = regions
            .iter()
            .enumerate()
            .filter(|(_, r)| r.x1 - r.x0 > 1 || r.y1 - r.y0 > 1)
            .map(|(i, r)| (i, region_energy(r)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
        else {
            break;
        };
        let r = regions.swap_remove(i);
        let mid_theta = ((r.y0 + r.y1) as f32 * 0.5 / h as f32 * PI).sin();
        let wide = (r.x1 - r.x0) as f32 * mid_theta * 2.0 / w as f32
            >= (r.y1 - r.y0) as f32 / h as f32
            && r.x1 - r.x0 > 1
            || r.y1 - r.y0 <= 1;
        let total = region_energy(&r);
        let mut acc = 0.0;
        let (a, b) = if wide {
            let mut cut = r.x0 + 1;
            for x in r.x0..r.x1 - 1 {
                acc += (r.y0..r.y1).map(|y| energy(x, y)).sum::<f32>();
                cut = x + 1;
                if acc >= 0.5 * total {
                    break;
                }
            }
            (Region { x1: cut, ..r }, Region { x0: cut, ..r })
        } else {
            let mut cut = r.y0 + 1;
            for y in r.y0..r.y1 - 1 {
                acc += (r.x0..r.x1).map(|x| energy(x, y)).sum::<f32>();
                cut = y + 1;
                if acc >= 0.5 * total {
                    break;
                }
            }
            (Region { y1: cut, ..r }, Region { y0: cut, ..r })
        };
        regions.push(a);
        regions.push(b);
    }
    Ok(regions
        .iter()
        .map(|r| {
            let mut dir = Vec3::ZERO;
            let mut rgb = Vec3::ZERO;
            for y in r.y0..r.y1 {
                let theta = (y as f32 + 0.5) / h as f32 * PI;
                for x in r.x0..r.x1 {
                    let phi = (x as f32 + 0.5) / w as f32 * 2.0 * PI;
                    let d = direction(theta, phi);
                    let [cr, cg, cb] = px[y * w + x];
                    let l = Vec3::new(clean(cr), clean(cg), clean(cb)) * d_omega(y);
                    rgb += l;
                    dir += d * energy(x, y);
                }
            }
            ShadeLight {
                vector: dir.normalize_or(Vec3::Z),
                point: false,
                rgb,
            }
        })
        .collect())
}

/// The direction of (theta from +z, phi from +x towards +y) in the map's equirectangular
/// layout, in f32 as the shader reads the map (btf_core's `Spherical::to_dir` is the f64 one).
fn direction(theta: f32, phi: f32) -> Vec3 {
    Vec3::new(
        theta.sin() * phi.cos(),
        theta.sin() * phi.sin(),
        theta.cos(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_uniform_sky_conserves_energy_and_a_sun_gets_a_light() {
        let (w, h) = (64, 32);
        let mut px = vec![[1.0f32; 3]; w * h];
        let lights = lights_from_pixels(w, h, &px, 8).unwrap();
        assert_eq!(lights.len(), 8);
        let total: f32 = lights.iter().map(|l| l.rgb.x).sum();
        // A uniform radiance of 1 over the sphere: 4 pi, to the midpoint rule's accuracy.
        assert!((total - 4.0 * PI).abs() < 0.01 * 4.0 * PI, "{total}");
        // A bright sun at theta 45 deg, phi 90 deg (+y side): one light points there.
        let (sx, sy) = (w / 4, h / 4);
        px[sy * w + sx] = [1e4; 3];
        let lights = lights_from_pixels(w, h, &px, 8).unwrap();
        let sun = Vec3::new(0.0, 1.0, 1.0).normalize();
        assert!(
            lights.iter().any(|l| l.vector.dot(sun) > 0.99),
            "{lights:?}"
        );
        // NaN pixels count as black, never poison a light.
        px[0] = [f32::NAN; 3];
        assert!(
            lights_from_pixels(w, h, &px, 4)
                .unwrap()
                .iter()
                .all(|l| l.rgb.is_finite() && l.vector.is_finite())
        );
        assert!(lights_from_pixels(w, h, &px, 0).is_err());
    }

    #[test]
    fn the_studio_map_puts_its_brightest_light_at_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("studio.exr");
        write_studio(&p, 256, 128).unwrap();
        let lights = median_cut(&p, 8).unwrap();
        let brightest = lights
            .iter()
            .max_by(|a, b| a.rgb.x.total_cmp(&b.rgb.x))
            .unwrap();
        let key = Vec3::new(
            40f32.to_radians().cos() * 225f32.to_radians().cos(),
            40f32.to_radians().cos() * 225f32.to_radians().sin(),
            40f32.to_radians().sin(),
        );
        assert!(brightest.vector.normalize().dot(key) > 0.95, "{lights:?}");
    }

    #[test]
    fn an_exr_file_becomes_lights_and_a_bad_one_is_a_named_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sky.exr");
        // A sky brighter towards the zenith.
        exr::prelude::write_rgb_file(&p, 32, 16, |_, y| {
            let v = 1.0 - y as f32 / 16.0;
            (v, v, v)
        })
        .unwrap();
        let lights = median_cut(&p, 8).unwrap();
        assert_eq!(lights.len(), 8);
        // The energy-weighted mean direction points up (the sky is brighter above).
        let mean: Vec3 = lights.iter().map(|l| l.vector * l.rgb.x).sum();
        assert!(mean.normalize().z > 0.3, "{lights:?}");
        std::fs::write(&p, b"not an exr").unwrap();
        let e = median_cut(&p, 8).unwrap_err();
        assert!(e.contains("sky.exr"), "{e}");
    }

    /// A small map whose header is edited to claim 100000 x 100000 pixels (its data window
    /// and display window), as a hostile file would: refused from the header, before a
    /// pixel is allocated (it asked for 120 GB), naming the file and the size.
    #[test]
    fn a_header_that_claims_a_huge_map_is_refused_before_any_allocation() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("huge.exr");
        exr::prelude::write_rgb_file(&p, 4, 4, |_, _| (1.0, 1.0, 1.0)).unwrap();
        let mut bytes = std::fs::read(&p).unwrap();
        for name in [&b"dataWindow\0box2i\0"[..], &b"displayWindow\0box2i\0"[..]] {
            let at = bytes
                .windows(name.len())
                .position(|w| w == name)
                .expect("the header names its windows")
                + name.len()
                + 4; // the attribute's size
            // xmax and ymax of the box (xmin and ymin stay 0).
            bytes[at + 8..at + 12].copy_from_slice(&99_999i32.to_le_bytes());
            bytes[at + 12..at + 16].copy_from_slice(&99_999i32.to_le_bytes());
        }
        std::fs::write(&p, &bytes).unwrap();
        let e = median_cut(&p, 8).unwrap_err();
        assert!(
            e.contains("huge.exr") && e.contains("100000 x 100000"),
            "{e}"
        );
        // Not a regular file: refused, never opened (a FIFO would block).
        let e = median_cut(dir.path(), 8).unwrap_err();
        assert!(e.contains("not a regular file"), "{e}");
    }
}
