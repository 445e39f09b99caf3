//! Captures with a height map, end to end: a flat map changes nothing, relief is recovered by
//! projecting through the map (and the flat assumption is worse, at grazing views too),
//! a ridge hides the texels behind it from grazing cameras, and bad maps are named errors.
//!
//! The captures here are the default material at 16 x 16 texels with 2 turntable steps and
//! 32 x 32-pixel images, so that the relief's ray-marched synthesis stays short; every
//! comparison is between captures of the same settings.

use btf_capture::{HeightMap, Manifest};
use btf_resample::StoreReader;
use glam::DVec3;
use std::path::{Path, PathBuf};
use std::process::Output;

use crate::common;
use crate::common::{Edit, bench_value, btf, synth, text};

/// The default material with the test's capture settings and `relief` (a TOML table body,
/// or empty for a flat sample).
fn capture(dir: &Path, relief: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    synth(dir, "along", |t| {
        let t = t
            .edit("turntable_steps = 4", "turntable_steps = 2")
            .edit("image_size = [48, 48]", "image_size = [32, 32]");
        if relief.is_empty() {
            t
        } else {
            t.replace(
                "[synthetic.capture]",
                &format!("[synthetic.relief]\n{relief}\n\n[synthetic.capture]"),
            )
        }
    })
}

/// `btf resample`, which must succeed; its output is printed.
fn resample(manifest: &Path, store: &Path, extra: &[&str]) -> Output {
    let out = common::resample(manifest, store, extra);
    assert!(out.status.success(), "{}", text(&out));
    println!("{}", text(&out));
    out
}

/// The error of ring `theta` in a bench line's `rel_rmse_view_rings`.
fn ring(out: &Output, theta: &str) -> f64 {
    bench_value(out, "rel_rmse_view_rings")
        .split(',')
        .find_map(|r| r.strip_prefix(&format!("{theta}:")))
        .unwrap()
        .parse()
        .unwrap()
}

fn values(path: &Path) -> (Vec<f32>, btf_resample::Coverage) {
    let store = StoreReader::open(path).unwrap();
    let h = store.header();
    let mut v = vec![0.0f32; h.values_per_texel() * h.n_texels()];
    store.read_texels(0, &mut v).unwrap();
    (v, h.coverage.clone())
}

#[test]
fn a_flat_height_map_gives_the_flat_result_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = capture(dir.path(), "");
    let flat_store = dir.path().join("flat.resampled");
    resample(&manifest, &flat_store, &[]);

    // The same capture with a height map of zeros over the physical sample.
    let state_dir = manifest.parent().unwrap();
    HeightMap::flat([28.0, 28.0], [64, 64])
        .write_exr(&state_dir.join("zero.exr"))
        .unwrap();
    let with_map = state_dir.join("with-map.toml");
    let text_in = std::fs::read_to_string(&manifest).unwrap();
    std::fs::write(
        &with_map,
        text_in.replace(
            "[provenance]",
            "[height_map]\npath = \"zero.exr\"\nextent_mm = [28.0, 28.0]\nresolution = [64, 64]\n\n[provenance]",
        ),
    )
    .unwrap();
    assert!(Manifest::load(&with_map).unwrap().height_map.is_some());
    let map_store = dir.path().join("map.resampled");
    let out = resample(&with_map, &map_store, &[]);
    assert!(text(&out).contains("projected through"), "{}", text(&out));

    let (a, cov_a) = values(&flat_store);
    let (b, cov_b) = values(&map_store);
    assert_eq!(cov_a, cov_b);
    assert!(
        a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
        "a flat height map changed the store"
    );
}

#[test]
fn relief_is_recovered_through_the_height_map_and_the_flat_assumption_is_worse() {
    let dir = tempfile::tempdir().unwrap();
    let flat = capture(&dir.path().join("flat"), "");
    let relief = capture(
        &dir.path().join("relief"),
        "shape = \"waves\"\namplitude_mm = 1.0\nscale_mm = 10.0",
    );
    let m = Manifest::load(&relief).unwrap();
    let surface = m
        .height_map
        .as_ref()
        .expect("the capture names its height map");
    assert_eq!(surface.file.extent_mm, [28.0, 28.0]);

    let flat_out = resample(&flat, &dir.path().join("flat.resampled"), &[]);
    let map_out = resample(&relief, &dir.path().join("map.resampled"), &[]);
    let ignore_out = resample(
        &relief,
        &dir.path().join("ignore.resampled"),
        &["--ignore-height-map"],
    );
    let e = |o: &Output| bench_value(o, "rel_rmse").parse::<f64>().unwrap();
    let (flat_e, map_e, ignore_e) = (e(&flat_out), e(&map_out), e(&ignore_out));
    println!(
        "flat sample {flat_e:.4}, relief through the map {map_e:.4}, relief as flat {ignore_e:.4}"
    );
    // Measured on these captures (2 turntable steps), against the area truth: flat sample
    // 0.303, relief through the map 0.341 (1.13x), relief as flat 0.457 (1.34x the map's);
    // the second release (no fit prior, point footprint and truth) measured 0.373, 0.382
    // and 0.495: the fit prior gains more on the flat sample, whose texels all share the
    // sample's frame. The relief table of docs/benchmarks.md has the same comparison at the
    // default 4 steps. Bounds: relief through the map within 18 % of the flat sample; the
    // flat assumption at least 1.2x worse overall and 1.15x at 75 degrees.
    assert!(map_e < 1.18 * flat_e, "{map_e} against {flat_e}");
    assert!(ignore_e > 1.2 * map_e, "{ignore_e} against {map_e}");
    let (map_75, ignore_75) = (ring(&map_out, "75"), ring(&ignore_out, "75"));
    println!("75 degree views: through the map {map_75:.4}, as flat {ignore_75:.4}");
    assert!(ignore_75 > 1.15 * map_75, "{ignore_75} against {map_75}");
    let occluded: u64 = bench_value(&map_out, "masked_occluded").parse().unwrap();
    assert!(occluded > 0);
    assert_eq!(bench_value(&ignore_out, "masked_occluded"), "0");
    assert_eq!(bench_value(&flat_out, "masked_occluded"), "0");
}

#[test]
fn a_ridge_hides_the_texels_behind_it_from_grazing_cameras_and_they_are_masked_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let (amplitude, scale) = (2.0, 2.0);
    let manifest = capture(
        dir.path(),
        &format!("shape = \"ridge\"\namplitude_mm = {amplitude}\nscale_mm = {scale}"),
    );
    let store_path = dir.path().join("ridge.resampled");
    let out = resample(&manifest, &store_path, &[]);
    let m = Manifest::load(&manifest).unwrap();

    // An independent check of which (texel, view) pairs the ridge hides: march the analytic
    // ridge finely along the line from the texel's point to the camera.
    let ridge = |x: f64| amplitude * (-(x / scale) * (x / scale)).exp();
    let n_cam = m.device.cameras.len();
    let n_texels = 16 * 16;
    let (mut agree, mut pairs, mut hidden, mut hidden_grazing) = (0, 0, 0, 0);
    for t in 0..n_texels {
        let s = btf_resample::texel_surface_of(&m, t, false);
        let p = s.point;
        for rot in 0..m.n_rotations() {
            let to_world = m
                .device
                .turntable
                .sample_to_world(m.turntable_angles_deg[rot]);
            for cam in 0..n_cam {
                let c = to_world.transpose() * m.device.cameras[cam].centre();
                let d = (c - p).normalize();
                // The normal (-dh/dx, 0, 1) of the analytic ridge.
                let normal = DVec3::new(2.0 * p.x / (scale * scale) * ridge(p.x), 0.0, 1.0);
                let behind_plane = d.dot(normal) <= 0.0;
                let blocked = (1..4000).any(|k| {
                    let q = p + d * (k as f64 * 0.005);
                    q.z < ridge(q.x) - 0.02 && q.x.abs() < 14.0
                });
                let expected_hidden = behind_plane || blocked;
                let got_hidden = !s.view_visible[rot * n_cam + cam];
                pairs += 1;
                agree += usize::from(expected_hidden == got_hidden);
                if expected_hidden != got_hidden {
                    println!(
                        "texel {t} at {p}, view {d} (local {}): analytic behind the plane {behind_plane}, \
                         blocked {blocked}; hidden through the map {got_hidden}",
                        s.frame.to_local(d)
                    );
                }
                if got_hidden {
                    hidden += 1;
                    // Grazing on the sample, or behind the texel's own tilted plane.
                    let grazing = d.z < 60f64.to_radians().cos() || s.frame.to_local(d).z <= 0.0;
                    hidden_grazing += usize::from(grazing);
                }
            }
        }
    }
    println!(
        "{hidden} of {pairs} texel views hidden, {hidden_grazing} of them grazing; {agree} agree with the analytic ridge"
    );
    assert!(hidden > 0, "the ridge hides nothing");
    assert_eq!(hidden_grazing, hidden, "only grazing views are hidden");
    // Measured: all 5632 pairs agree (416 hidden); pairs right at the silhouette could fall
    // either way with the map's sampling, so 1 % may differ.
    assert!(agree as f64 >= 0.99 * pairs as f64, "{agree} of {pairs}");

    // Every hidden sample is masked and counted in the store.
    let n_led = m.device.leds.len();
    let expected: u64 = (0..n_texels)
        .map(|t| {
            let s = btf_resample::texel_surface_of(&m, t, false);
            (0..m.n_rotations() * n_cam)
                .flat_map(|v| (0..n_led).map(move |l| (v, l)))
                .filter(|&(v, l)| !(s.view_visible[v] && s.led_visible[(v / n_cam) * n_led + l]))
                .count() as u64
        })
        .sum();
    let store = StoreReader::open(&store_path).unwrap();
    assert_eq!(store.header().coverage.masked_occluded, expected);
    assert_eq!(bench_value(&out, "masked_occluded"), expected.to_string());

    // Read once into buckets at a budget of many tiles (the distribution pass keeps the
    // visibility bits of a capture with relief): the same store, to the byte.
    let bucketed = dir.path().join("bucketed.resampled");
    let out = resample(
        &manifest,
        &bucketed,
        &[
            "--memory-budget",
            "20MiB",
            "--jobs",
            "2",
            "--read",
            "buckets",
        ],
    );
    assert!(bench_value(&out, "tiles").parse::<usize>().unwrap() > 1);
    assert_eq!(
        std::fs::read(&store_path).unwrap(),
        std::fs::read(&bucketed).unwrap()
    );
}

#[test]
fn bad_height_maps_are_errors_that_name_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = capture(dir.path(), "");
    let state_dir = manifest.parent().unwrap();
    let original = std::fs::read_to_string(&manifest).unwrap();
    HeightMap::flat([28.0, 28.0], [64, 64])
        .write_exr(&state_dir.join("zero.exr"))
        .unwrap();
    std::fs::write(state_dir.join("notes.exr"), "not an image").unwrap();
    let mut nan = HeightMap::flat([28.0, 28.0], [64, 64]);
    nan.heights_mm[100] = f32::NAN;
    nan.write_exr(&state_dir.join("nan.exr")).unwrap();
    for (table, field, says) in [
        (
            "path = \"zero.exr\"\nextent_mm = [28.0, 28.0]\nresolution = [32, 64]",
            "height_map.resolution",
            "64 x 64",
        ),
        (
            "path = \"nan.exr\"\nextent_mm = [28.0, 28.0]\nresolution = [64, 64]",
            "height_map.path",
            "NaN",
        ),
        (
            "path = \"zero.exr\"\nextent_mm = [-28.0, 28.0]\nresolution = [64, 64]",
            "height_map.extent_mm",
            "positive",
        ),
        (
            "path = \"notes.exr\"\nextent_mm = [28.0, 28.0]\nresolution = [64, 64]",
            "height_map.path",
            "notes.exr",
        ),
    ] {
        let bad = state_dir.join("bad.toml");
        std::fs::write(
            &bad,
            original.replace(
                "[provenance]",
                &format!("[height_map]\n{table}\n\n[provenance]"),
            ),
        )
        .unwrap();
        for cmd in ["check", "resample"] {
            let mut args = vec![cmd, bad.to_str().unwrap()];
            let store = dir.path().join("x.resampled");
            if cmd == "resample" {
                args.extend(["--out", store.to_str().unwrap()]);
            }
            let out = btf(&args);
            let t = text(&out);
            assert!(!out.status.success(), "{cmd} accepted {table}");
            assert!(
                t.contains(&format!("`{field}`")) && t.contains(says),
                "{cmd}: {t}"
            );
            assert!(!t.contains("panicked"), "{t}");
            assert!(!store.exists());
        }
    }
}
