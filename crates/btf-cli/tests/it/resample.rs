//! `btf resample` end to end on synthetic captures: the error against the analytic truth,
//! azimuth handedness, masking of bad pixels, missing images, and the memory budget.

use btf_core::colour::decode_model11;
use btf_resample::StoreReader;
use btf_synth::MaterialConfig;

use crate::common::{Edit, bench_value, resample, shared_synth, synth, text};

/// The first release's resampling method, every flag named (so the baseline never takes a
/// new default).
const FIRST_RELEASE: [&str; 12] = [
    "--interpolation",
    "separable",
    "--reciprocity",
    "off",
    "--quantity",
    "rho",
    "--prior",
    "none",
    "--selection",
    "fixed",
    "--footprint",
    "point",
];

#[test]
fn default_capture_resamples_within_the_error_threshold_and_keeps_azimuth_handedness() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = shared_synth("along", |t| t);
    let store_path = dir.path().join("along.resampled");
    let out = resample(&manifest, &store_path, &[]);
    assert!(out.status.success(), "{}", text(&out));
    println!("{}", text(&out));

    // Threshold, noise-free, default UBO151 grid. The default capture has 4 turntable steps,
    // so measured views lie on 4 spokes 90 degrees apart and the anisotropic fibre lobe must
    // be interpolated across those gaps. The default (area texels; the residual against each
    // texel's fit where the texel's reciprocal pairs say it helps, half-vector aligned, on
    // f_r, with the reciprocal estimate) measures 0.155 against the area truth (0.190 against the
    // point truth); the second release's default measured 0.194 (0.218), the separable
    // baseline 0.35 (0.377; docs/benchmarks.md, "Resampling: error against run time"). The
    // bounds leave 10 % headroom.
    let overall: f64 = bench_value(&out, "rel_rmse").parse().unwrap();
    assert!(overall < 0.17, "relative RMSE {overall}");
    let point: f64 = bench_value(&out, "rel_rmse_point").parse().unwrap();
    assert!(
        point < 0.21 && point > overall,
        "against the point truth {point}"
    );
    // The material is a crop of a larger physical sample (margin 4 mm): edge texels keep
    // their grazing views and measure within 10 % of the central ones.
    let central: f64 = bench_value(&out, "rel_rmse_interior").parse().unwrap();
    let edge: f64 = bench_value(&out, "rel_rmse_edge").parse().unwrap();
    assert!(
        (edge / central - 1.0).abs() < 0.1,
        "edge {edge:.4} against central {central:.4}"
    );
    assert!(text(&out).contains("0.00 % edge"), "{}", text(&out));
    // The separable baseline stays selectable, and the default beats it on this narrow,
    // moving fibre lobe by more than the benchmark's factor of the second release (1.73),
    // with a margin.
    let baseline_store = dir.path().join("baseline.resampled");
    let baseline = resample(&manifest, &baseline_store, &FIRST_RELEASE);
    assert!(baseline.status.success(), "{}", text(&baseline));
    let base: f64 = bench_value(&baseline, "rel_rmse").parse().unwrap();
    assert!(
        base / overall > 1.5,
        "baseline {base:.4}, default {overall:.4}"
    );
    let residual: f64 = bench_value(&out, "reciprocity_residual").parse().unwrap();
    // Measured 0.053 on this noise-free capture (interpolation error only; 0.038 in the
    // second release, without the fit prior); 30 % margin.
    assert!(residual < 0.07, "reciprocity residual {residual}");
    let view_rings = bench_value(&out, "rel_rmse_view_rings");
    let zenith: f64 = view_rings
        .split(',')
        .next()
        .unwrap()
        .strip_prefix("0:")
        .unwrap()
        .parse()
        .unwrap();
    // Measured 0.042 against the area truth (0.11 against the point truth, the part of a
    // texel's sub-texel detail a point truth counts as error).
    assert!(zenith < 0.06, "relative RMSE at the zenith view {zenith}");

    // Without a margin (the material is the whole sample, as a lab's crop often is), the
    // border texels' outer pixels straddle the sample's edge: those pixels are left out of
    // the footprint, not the whole texel (which lost every view of the border texels: 0.74
    // against 0.15 inside, docs/resampling.md), so no target is empty and the edge texels
    // measure within 30 % of the central ones (measured 1.09x).
    std::fs::create_dir_all(dir.path().join("bare")).unwrap();
    let bare = synth(&dir.path().join("bare"), "along", |t| {
        t.edit("margin_mm = 4.0", "margin_mm = 0.0")
    });
    let bare_out = resample(&bare, &dir.path().join("bare.resampled"), &[]);
    assert!(bare_out.status.success(), "{}", text(&bare_out));
    let bare_edge: f64 = bench_value(&bare_out, "rel_rmse_edge").parse().unwrap();
    let bare_central: f64 = bench_value(&bare_out, "rel_rmse_interior").parse().unwrap();
    println!(
        "edge texels: {edge:.4} with the margin, {bare_edge:.4} without (central {bare_central:.4})"
    );
    assert!(
        bare_edge < 1.3 * bare_central,
        "{bare_edge} against {bare_central}"
    );
    assert!(
        text(&bare_out).contains("0.00 % empty"),
        "{}",
        text(&bare_out)
    );

    // Azimuth handedness: fibres brushed along +x. Compare the two mirror configurations
    // (view on +x, light on -x) and (view on -x, light on +x), both measured directly (a
    // camera at 60 degrees and a LED ring at 45), summed over interior texels: the resampled
    // data must be brighter on the same side as the model, by a similar ratio. Texels near
    // the edge are left out because their grazing views are masked (the pixel footprint
    // reaches the background) and filled from other azimuths; clumps smaller than the pixel
    // footprint still leave a spatial error of about 10 % in each sum.
    let store = StoreReader::open(&store_path).unwrap();
    let h = store.header().clone();
    // The default chooses the prior per view ring: the texel table records the rings and
    // the run prints the share of texels per ring (on the default material, the prior at
    // nearly every texel of every ring, docs/benchmarks.md).
    let columns = &h.texel_table.as_ref().expect("a texel table").columns;
    assert_eq!(columns.last().map(String::as_str), Some("prior_rings"));
    let shares = text(&out)
        .lines()
        .find(|l| l.contains("fit prior per view ring"))
        .unwrap_or_else(|| panic!("no view-ring summary:\n{}", text(&out)))
        .to_owned();
    assert!(shares.contains(" 75:"), "{shares}");
    let grid = h.angular_grid().unwrap();
    let find = |theta: f64, phi: f64| {
        grid.directions()
            .iter()
            .position(|d| (d.theta_deg() - theta).abs() < 1e-6 && (d.phi_deg() - phi).abs() < 1e-6)
            .unwrap()
    };
    let dirs = grid.unit_vectors();
    let config = MaterialConfig::load(
        &manifest
            .parent()
            .unwrap()
            .join(btf_synth::simulate::CONFIG_COPY),
    )
    .unwrap();
    let material = config.material();
    let state = material
        .states
        .iter()
        .position(|s| s.name == "along")
        .unwrap();
    let (n_dirs, n_angles) = (h.n_dirs(), h.n_angles());
    let pairs = [((60.0, 0.0), (45.0, 180.0)), ((60.0, 180.0), (45.0, 0.0))];
    let mut got = [0.0; 2];
    let mut want = [0.0; 2];
    let mut values = vec![0.0f32; h.values_per_texel()];
    let w = h.resolution[0] as usize;
    for t in
        (0..h.n_texels()).filter(|t| (4..w - 4).contains(&(t % w)) && (4..w - 4).contains(&(t / w)))
    {
        store.read_texels(t, &mut values).unwrap();
        let p = {
            let (w, hh) = (h.resolution[0] as usize, h.resolution[1] as usize);
            [
                ((t % w) as f64 + 0.5) / w as f64 * h.size_mm[0] - h.size_mm[0] / 2.0,
                ((t / w) as f64 + 0.5) / hh as f64 * h.size_mm[1] - h.size_mm[1] / 2.0,
            ]
        };
        for (k, (view, light)) in pairs.iter().enumerate() {
            let (vi, li) = (find(view.0, view.1), find(light.0, light.1));
            let a = li + vi * n_dirs;
            let rgb = decode_model11([0, 1, 2].map(|c| values[c * n_angles + a] as f64));
            got[k] += 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2];
            let truth = material.rho(state, p, dirs[li], dirs[vi]);
            want[k] += 0.299 * truth[0] + 0.587 * truth[1] + 0.114 * truth[2];
        }
    }
    let (got_ratio, want_ratio) = (got[0] / got[1], want[0] / want[1]);
    println!("mirror ratio: resampled {got_ratio:.3}, model {want_ratio:.3} ({got:?} vs {want:?})");
    assert!(
        (want_ratio - 1.0).abs() > 0.2,
        "the configurations differ in the model: {want_ratio}"
    );
    assert_eq!(
        got_ratio > 1.0,
        want_ratio > 1.0,
        "brighter on the same side"
    );
    assert!(
        (got_ratio / want_ratio).ln().abs() < 0.3f64.ln_1p(),
        "{got_ratio} vs {want_ratio}"
    );
}

#[test]
fn nan_and_saturated_pixels_are_masked_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let sensor =
        "\n[synthetic.capture.sensor]\nseed = 3\ndead_pixel_fraction = 0.01\nsaturation = 0.01\n";
    let manifest = synth(dir.path(), "upright", |t| {
        t.edit("turntable_steps = 4", "turntable_steps = 1")
            .edit("image_size = [48, 48]", "image_size = [24, 24]")
            + sensor
    });
    let store_path = dir.path().join("u.resampled");
    let out = resample(&manifest, &store_path, &[]);
    assert!(out.status.success(), "{}", text(&out));
    let store = StoreReader::open(&store_path).unwrap();
    let c = store.header().coverage.clone();
    assert!(c.masked_non_finite > 0 && c.masked_saturated > 0, "{c:?}");
    assert_eq!(
        c.measured + c.partial + c.filled_nearest + c.empty,
        c.targets
    );
    let mut values = vec![0.0f32; store.header().values_per_texel()];
    for t in 0..store.header().n_texels() {
        store.read_texels(t, &mut values).unwrap();
        assert!(
            values.iter().all(|v| v.is_finite()),
            "texel {t} has a non-finite value"
        );
    }
    let fractions = store.coverage().unwrap();
    assert!(
        fractions
            .iter()
            .all(|f| (f.iter().sum::<f32>() - 1.0).abs() < 1e-4)
    );
    assert!(text(&out).contains("% non-finite") && text(&out).contains("% saturated"));
}

#[test]
fn missing_images_are_named_errors_unless_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = synth(dir.path(), "against", |t| {
        t.edit("turntable_steps = 4", "turntable_steps = 1")
            .edit("image_size = [48, 48]", "image_size = [16, 16]")
    });
    let gone = manifest.parent().unwrap().join("rot00/cam03/led017.exr");
    std::fs::remove_file(&gone).unwrap();
    std::fs::write(
        manifest.parent().unwrap().join("rot00/cam04/led018.exr"),
        b"garbage",
    )
    .unwrap();
    let store_path = dir.path().join("a.resampled");
    let out = resample(&manifest, &store_path, &[]);
    assert!(!out.status.success());
    assert!(
        text(&out).contains("cam03/led017.exr") && text(&out).contains("--skip-missing"),
        "{}",
        text(&out)
    );
    assert!(!store_path.exists(), "no output in place of a good one");
    assert_eq!(
        std::fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| e
                .as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .contains("partial"))
            .count(),
        0
    );

    let out = resample(&manifest, &store_path, &["--skip-missing"]);
    assert!(out.status.success(), "{}", text(&out));
    let t = text(&out);
    assert!(
        t.contains("skipped: ") && t.contains("cam03/led017.exr") && t.contains("cam04/led018.exr"),
        "{t}"
    );
    let store = StoreReader::open(&store_path).unwrap();
    assert_eq!(store.header().coverage.masked_skipped, 2 * 256);
}

#[test]
fn memory_budget_holds_on_a_capture_larger_than_the_budget_and_tiles_change_nothing() {
    // 32 x 32 texels x 8712 images: the samples and output of the whole state need about
    // 390 MB; with a 48 MiB budget the resampler must tile and stream the images in passes.
    let dir = tempfile::tempdir().unwrap();
    let manifest = synth(dir.path(), "along", |t| {
        t.edit("resolution = [16, 16]", "resolution = [32, 32]")
    });
    let small = dir.path().join("small.resampled");
    // The tiles method (every image once per tile); the buckets method's budget and store
    // are tested in lab_scale.rs.
    let out = resample(
        &manifest,
        &small,
        // (The error against the truth over a few texels: this test compares the stores.)
        &[
            "--memory-budget",
            "48MiB",
            "--jobs",
            "2",
            "--read",
            "tiles",
            "--error-texels",
            "16",
        ],
    );
    assert!(out.status.success(), "{}", text(&out));
    let passes: usize = bench_value(&out, "passes").parse().unwrap();
    let rss: f64 = bench_value(&out, "peak_rss_mb").parse().unwrap();
    println!("{}", text(&out));
    assert!(passes >= 6, "{passes} passes");
    assert_eq!(bench_value(&out, "tiles"), passes.to_string());
    // The budget covers the whole process: the planned buffers plus a headroom for code,
    // stacks and allocator slack.
    assert!(rss < 48.0, "peak RSS {rss} MiB over a 48 MiB budget");

    let big = dir.path().join("big.resampled");
    let out = resample(&manifest, &big, &["--error-texels", "16"]);
    assert!(out.status.success(), "{}", text(&out));
    assert_eq!(bench_value(&out, "passes"), "1");
    let (a, b) = (
        StoreReader::open(&small).unwrap(),
        StoreReader::open(&big).unwrap(),
    );
    assert_eq!(a.header().coverage, b.header().coverage);
    let per = a.header().values_per_texel();
    let (mut va, mut vb) = (vec![0.0f32; per * 64], vec![0.0f32; per * 64]);
    for first in (0..1024).step_by(64) {
        a.read_texels(first, &mut va).unwrap();
        b.read_texels(first, &mut vb).unwrap();
        assert!(
            va.iter().zip(&vb).all(|(x, y)| x.to_bits() == y.to_bits()),
            "texels {first}..: tiling changed values"
        );
    }
}

/// A capture of a real material (the RGL green felt, measured by a gonio-photometer) at
/// 16 x 16 texels and one turntable step, resampled with the default and with the first
/// release's method (every flag named), each scored against its truth: the measured BRDF
/// itself. Measured: 0.430 against 0.571 for the baseline (docs/resampling.md, "Measured
/// materials"); the bounds leave 10 %.
#[test]
fn a_measured_felt_resamples_against_its_own_brdf_better_than_the_baseline() {
    let dir = tempfile::tempdir().unwrap();
    let root = crate::common::root();
    let config_text = std::fs::read_to_string(root.join("configs/materials/rgl-felt-green.toml"))
        .unwrap()
        .edit("resolution = [64, 64]", "resolution = [16, 16]")
        .edit("turntable_steps = 4", "turntable_steps = 1")
        .edit(
            "\"../../testdata/",
            &format!("\"{}/", root.join("testdata").display()),
        );
    let config = dir.path().join("felt.toml");
    std::fs::write(&config, config_text).unwrap();
    let cap = dir.path().join("cap");
    let out = crate::common::btf(&[
        "synth",
        config.to_str().unwrap(),
        "--out",
        cap.to_str().unwrap(),
        "--state",
        "measured",
    ]);
    assert!(out.status.success(), "{}", text(&out));
    let manifest = cap.join("measured/manifest.toml");
    let error = |store: &str, flags: &[&str]| -> f64 {
        let out = resample(&manifest, &dir.path().join(store), flags);
        assert!(out.status.success(), "{}", text(&out));
        println!("{store}: {}", bench_value(&out, "rel_rmse_view_rings"));
        bench_value(&out, "rel_rmse").parse().unwrap()
    };
    let default = error("default.resampled", &[]);
    let baseline = error("baseline.resampled", &FIRST_RELEASE);
    println!("measured felt, one step: default {default:.4}, baseline {baseline:.4}");
    assert!(default.is_finite() && default < 0.47, "default {default}");
    assert!(
        baseline.is_finite() && baseline < 0.63,
        "baseline {baseline}"
    );
    assert!(
        default < 0.85 * baseline,
        "default {default}, baseline {baseline}"
    );
}
