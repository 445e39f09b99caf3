//! The simulator against the analytic model, at pixels whose geometry is computed here
//! independently: plain-array pinhole maths from the manifest's numbers, with the sample
//! rotated into the world (the simulator instead rotates the device into the sample frame).

use btf_capture::{Manifest, read_rgb};
use btf_synth::{MaterialConfig, Plan};
use glam::DVec3;
use std::path::{Path, PathBuf};

fn default_config_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/materials/velvet-default.toml")
}

/// The default config with a smaller capture: `steps` rotations, `size` pixels, `ss` rays.
fn small_config(steps: u32, size: u32, ss: u32, extra_sensor: &str) -> MaterialConfig {
    let text = std::fs::read_to_string(default_config_path()).unwrap();
    let text = text
        .replace("turntable_steps = 4", &format!("turntable_steps = {steps}"))
        .replace(
            "image_size = [48, 48]",
            &format!("image_size = [{size}, {size}]"),
        )
        .replace("supersampling = 2", &format!("supersampling = {ss}"))
        .replace("pixel_type = \"half\"", "pixel_type = \"float\"")
        + extra_sensor;
    MaterialConfig::parse(&text, &default_config_path()).unwrap()
}

/// Radiance at continuous pixel coordinates (x, y), computed from the manifest alone.
fn expected_radiance(
    m: &Manifest,
    plan: &Plan,
    state: usize,
    idx: [usize; 3],
    x: f64,
    y: f64,
) -> [f64; 3] {
    expected_radiance_of(m, idx, x, y, &|q, to_light, to_cam| {
        plan.material.rho(state, q, to_light, to_cam)
    })
}

/// [`expected_radiance`] for the reflectance `rho(position, to_light, to_viewer)`.
fn expected_radiance_of(
    m: &Manifest,
    idx: [usize; 3],
    x: f64,
    y: f64,
    rho: &dyn Fn([f64; 2], DVec3, DVec3) -> [f64; 3],
) -> [f64; 3] {
    let [rot, cam_idx, led_idx] = idx;
    let cam = &m.device.cameras[cam_idx];
    let led = &m.device.leds[led_idx];
    let r = cam.world_to_camera;
    let (cx, cy) = (
        (x - cam.principal_px[0]) / cam.focal_px[0],
        (y - cam.principal_px[1]) / cam.focal_px[1],
    );
    // World ray direction: R^T (cx, cy, 1) is the rows of R weighted by (cx, cy, 1).
    let d: [f64; 3] = std::array::from_fn(|k| r[0][k] * cx + r[1][k] * cy + r[2][k]);
    let c = cam.position_mm;
    if d[2] >= 0.0 {
        return [0.0; 3];
    }
    let t = -c[2] / d[2];
    let hit = [c[0] + t * d[0], c[1] + t * d[1], 0.0];
    // World -> sample frame: rotate by minus the turntable angle about +z.
    let a = -m.turntable_angles_deg[rot].to_radians();
    let to_sample = |v: [f64; 3]| {
        DVec3::new(
            a.cos() * v[0] - a.sin() * v[1],
            a.sin() * v[0] + a.cos() * v[1],
            v[2],
        )
    };
    let q = to_sample(hit);
    // The physical sample reaches `margin_mm` past the material region on every side.
    let half = [
        m.sample.size_mm[0] / 2.0 + m.sample.margin_mm,
        m.sample.size_mm[1] / 2.0 + m.sample.margin_mm,
    ];
    if q.x.abs() > half[0] || q.y.abs() > half[1] {
        return [0.0; 3];
    }
    let l = led.position_mm;
    let to_light = [l[0] - hit[0], l[1] - hit[1], l[2] - hit[2]];
    let to_cam = [c[0] - hit[0], c[1] - hit[1], c[2] - hit[2]];
    let d2: f64 = to_light.iter().map(|v| v * v).sum();
    let rho = rho([q.x, q.y], to_sample(to_light), to_sample(to_cam));
    std::array::from_fn(|k| rho[k] * led.intensity_rgb[k] / d2)
}

#[test]
fn pixels_match_the_analytic_model_at_independently_computed_geometry() {
    let config = small_config(3, 12, 1, "");
    let plan = Plan::new(&config, &default_config_path()).unwrap();
    let manifest = plan.manifest(1, Path::new("/unused"));
    let (mut checked, mut covered) = (0, 0);
    for idx in [[0, 0, 0], [1, 4, 57], [2, 10, 197], [1, 7, 120], [2, 2, 3]] {
        let image = plan.render_image(1, idx[0], idx[1], idx[2]);
        for y in 0..12 {
            for x in 0..12 {
                let want =
                    expected_radiance(&manifest, &plan, 1, idx, x as f64 + 0.5, y as f64 + 0.5);
                let got = image.at(x, y);
                for k in 0..3 {
                    let tol = 1e-6 * want[k].abs() + 1e-12;
                    assert!(
                        (got[k] as f64 - want[k]).abs() <= tol,
                        "{idx:?} ({x}, {y}): {got:?} vs {want:?}"
                    );
                }
                checked += 1;
                covered += (want[0] > 0.0) as usize;
            }
        }
    }
    assert!(
        covered > checked / 3,
        "the sample fills a good part of the images: {covered}/{checked}"
    );
}

#[test]
fn supersampled_pixels_are_the_mean_of_their_rays() {
    let config = small_config(2, 10, 3, "");
    let plan = Plan::new(&config, &default_config_path()).unwrap();
    let manifest = plan.manifest(0, Path::new("/unused"));
    let idx = [1, 9, 150];
    let image = plan.render_image(0, idx[0], idx[1], idx[2]);
    for (x, y) in [(5, 5), (0, 4), (3, 8), (9, 2)] {
        let mut want = [0.0; 3];
        for sy in 0..3 {
            for sx in 0..3 {
                let px = x as f64 + (sx as f64 + 0.5) / 3.0;
                let py = y as f64 + (sy as f64 + 0.5) / 3.0;
                let r = expected_radiance(&manifest, &plan, 0, idx, px, py);
                (0..3).for_each(|k| want[k] += r[k] / 9.0);
            }
        }
        let got = image.at(x, y);
        for k in 0..3 {
            assert!(
                (got[k] as f64 - want[k]).abs() <= 1e-6 * want[k] + 1e-12,
                "({x}, {y}): {got:?} vs {want:?}"
            );
        }
    }
}

#[test]
fn written_capture_reads_back_with_a_manifest_and_the_model_values() {
    let dir = tempfile::tempdir().unwrap();
    let config = small_config(2, 8, 1, "");
    let plan = Plan::new(&config, &default_config_path()).unwrap();
    let summary = plan
        .synthesize(dir.path(), &["against".into()], "copied config", || {})
        .unwrap();
    assert_eq!(summary.n_images, 2 * 11 * 198);
    let manifest = Manifest::load(&summary.manifests[0]).unwrap();
    assert_eq!(manifest.state, "against");
    assert_eq!(manifest.n_images(), 2 * 11 * 198);
    assert_eq!(
        std::fs::read_to_string(dir.path().join("against").join("material.toml")).unwrap(),
        "copied config"
    );
    let report = btf_capture::validate_images(&manifest, || {});
    assert!(report.problems.is_empty(), "{report}");
    let refs = manifest.image_refs();
    let r = &refs[1234];
    let image = read_rgb(&r.path).unwrap();
    let idx = [r.rotation as usize, r.camera as usize, r.led as usize];
    for (x, y) in [(4, 4), (1, 6)] {
        let want = expected_radiance(&manifest, &plan, 2, idx, x as f64 + 0.5, y as f64 + 0.5);
        let got = image.at(x, y);
        for k in 0..3 {
            assert!((got[k] as f64 - want[k]).abs() <= 1e-6 * want[k] + 1e-12);
        }
    }
    // No half-written files were left behind.
    let leftovers = walk(dir.path())
        .into_iter()
        .filter(|p| p.to_string_lossy().contains(".partial-"))
        .count();
    assert_eq!(leftovers, 0);
}

#[test]
fn sensor_noise_saturation_and_dead_pixels_are_seeded_and_counted() {
    let sensor = "\n[synthetic.capture.sensor]\nseed = 5\nnoise_relative = 0.05\nnoise_absolute = 1e-5\n\
                  saturation = 0.01\ndead_pixel_fraction = 0.02\n";
    let clean_plan = Plan::new(&small_config(1, 32, 1, ""), &default_config_path()).unwrap();
    let plan = Plan::new(&small_config(1, 32, 1, sensor), &default_config_path()).unwrap();
    let clean = clean_plan.render_image(1, 0, 0, 10);
    let mut noisy = clean.clone();
    plan.apply_sensor(&mut noisy, 1, [0, 0, 10]);
    let mut again = clean.clone();
    plan.apply_sensor(&mut again, 1, [0, 0, 10]);
    let same = noisy
        .pixels
        .iter()
        .flatten()
        .zip(again.pixels.iter().flatten())
        .all(|(a, b)| a.to_bits() == b.to_bits());
    assert!(same, "the same seed gives the same image");
    let dead = noisy.pixels.iter().filter(|p| !p[0].is_finite()).count();
    assert!(
        (5..=45).contains(&dead),
        "about 2 % of 1024 pixels are dead: {dead}"
    );
    assert!(
        noisy
            .pixels
            .iter()
            .flatten()
            .filter(|v| v.is_finite())
            .all(|&v| v <= 0.01),
        "clipped"
    );
    // Relative noise: unclipped bright pixels scatter by about 5 %.
    let mut sum_sq = 0.0;
    let mut n = 0;
    for (c, v) in clean
        .pixels
        .iter()
        .flatten()
        .zip(noisy.pixels.iter().flatten())
    {
        if *c > 1e-3 && v.is_finite() && *v < 0.01 {
            sum_sq += ((v - c) / c).powi(2) as f64;
            n += 1;
        }
    }
    let rel_sd = (sum_sq / n as f64).sqrt();
    assert!(
        n > 100 && (0.035..0.065).contains(&rel_sd),
        "relative sd {rel_sd} over {n} values"
    );
    // The level as float pixels store it (see the half-precision test below).
    assert_eq!(
        plan.manifest(1, Path::new(".")).sensor.saturation,
        Some(0.01f32 as f64)
    );
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

#[test]
fn clipped_half_pixels_equal_the_recorded_saturation_level() {
    // 0.4 is not a half float: the images can only hold 0.39990234; the manifest must say
    // that level, or readers comparing `value >= saturation` miss every clipped pixel.
    let text = std::fs::read_to_string(default_config_path())
        .unwrap()
        .replace("turntable_steps = 4", "turntable_steps = 1")
        .replace("image_size = [48, 48]", "image_size = [16, 16]")
        + "\n[synthetic.capture.sensor]\nsaturation = 0.004\n";
    let config = MaterialConfig::parse(&text, &default_config_path()).unwrap();
    let plan = Plan::new(&config, &default_config_path()).unwrap();
    let level = plan.stored_saturation().unwrap();
    assert_eq!(level, half::f16::from_f64(0.004).to_f64());
    assert_ne!(level, 0.004);
    assert_eq!(
        plan.manifest(0, Path::new(".")).sensor.saturation,
        Some(level)
    );
    let dir = tempfile::tempdir().unwrap();
    plan.synthesize(dir.path(), &["along".to_string()], &text, || {})
        .unwrap();
    let m = Manifest::load(&dir.path().join("along/manifest.toml")).unwrap();
    let report = btf_capture::validate_images(&m, || {});
    assert!(report.n_saturated > 0, "{report}");
}

/// A measured material (the RGL green felt) in place of the analytic one: every pixel is the
/// file's BRDF, read here on its own, at the LED's direction as the incident one and the
/// camera's as the outgoing one, times the LED's irradiance; uniform over the sample.
#[test]
fn a_measured_material_renders_its_brdf_with_the_light_as_the_incident_direction() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let config_path = root.join("configs/materials/rgl-felt-green.toml");
    let text = std::fs::read_to_string(&config_path)
        .unwrap()
        .replace("turntable_steps = 4", "turntable_steps = 2")
        .replace("image_size = [48, 48]", "image_size = [12, 12]")
        .replace("supersampling = 2", "supersampling = 1")
        .replace("pixel_type = \"half\"", "pixel_type = \"float\"");
    let config = MaterialConfig::parse(&text, &config_path).unwrap();
    let plan = Plan::new(&config, &config_path).unwrap();
    let brdf = btf_synth::measured::MeasuredBrdf::load(
        &root.join("testdata/measured-brdf/acrylic_felt_green_rgb.bsdf"),
    )
    .unwrap();
    let manifest = plan.manifest(0, Path::new("/unused"));
    let (mut checked, mut covered) = (0, 0);
    for idx in [[0, 0, 0], [1, 4, 57], [0, 10, 197], [1, 7, 120], [0, 2, 3]] {
        let image = plan.render_image(0, idx[0], idx[1], idx[2]);
        for y in 0..12 {
            for x in 0..12 {
                let want = expected_radiance_of(
                    &manifest,
                    idx,
                    x as f64 + 0.5,
                    y as f64 + 0.5,
                    &|_, to_light, to_cam| brdf.rho(to_light, to_cam),
                );
                let got = image.at(x, y);
                for k in 0..3 {
                    let tol = 1e-6 * want[k].abs() + 1e-12;
                    assert!(
                        (got[k] as f64 - want[k]).abs() <= tol,
                        "{idx:?} ({x}, {y}): {got:?} vs {want:?}"
                    );
                }
                checked += 1;
                covered += (want[0] > 0.0) as usize;
            }
        }
    }
    assert!(covered > checked / 3, "{covered}/{checked}");
    // Reciprocity does not hold exactly in measured data: swapping light and view changes
    // the value, so the test above would catch the directions given the wrong way round.
    let dir = |t: f64, p: f64| {
        let (t, p) = (t.to_radians(), p.to_radians());
        DVec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos())
    };
    let (l, v) = (dir(60.0, 0.0), dir(20.0, 150.0));
    let (a, b) = (brdf.rho(l, v), brdf.rho(v, l));
    assert!((a[1] - b[1]).abs() > 1e-3 * a[1], "{a:?} {b:?}");
}
