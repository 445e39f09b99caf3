//! `cargo xtask bench resample` (error against run time, `--scale` at lab scale) and the
//! relief benchmark.

use super::common::*;
use crate::run::*;
use std::path::Path;

/// The interpolation methods of the resampling ablation: (label, btf resample flags). The
/// first is the first release's scheme, the baseline every row's time is compared with.
/// Flags: interpolation, reciprocity, quantity, prior, selection, footprint.
pub(crate) const RESAMPLE_METHODS: [(&str, [&str; 6]); 15] = [
    (
        "separable (baseline)",
        ["separable", "off", "rho", "none", "fixed", "point"],
    ),
    (
        "f_r alone",
        ["separable", "off", "fr", "none", "fixed", "point"],
    ),
    (
        "aligned + f_r",
        ["aligned", "off", "fr", "none", "fixed", "point"],
    ),
    (
        "reciprocity alone",
        ["separable", "on", "rho", "none", "fixed", "point"],
    ),
    (
        "aligned + reciprocity + f_r (second release)",
        ["aligned", "on", "fr", "none", "fixed", "point"],
    ),
    (
        "second release, on log f_r",
        ["aligned", "on", "log", "none", "fixed", "point"],
    ),
    (
        "second release, on model-11 channels",
        ["aligned", "on", "model11", "none", "fixed", "point"],
    ),
    (
        "second release + area texels",
        ["aligned", "on", "fr", "none", "fixed", "area"],
    ),
    (
        "all: + area texels + fit prior everywhere (resampling version 3)",
        ["aligned", "on", "fr", "fit", "fixed", "area"],
    ),
    (
        "held-out selection, no prior",
        ["aligned", "on", "fr", "none", "held-out", "area"],
    ),
    (
        "fit prior + held-out selection",
        ["aligned", "on", "fr", "fit", "held-out", "area"],
    ),
    (
        "all: + the fit prior chosen per view ring (default)",
        ["aligned", "on", "fr", "fit", "view-rings", "area"],
    ),
    // Each rule of the default alone on the baseline (the measured materials' rows; the
    // view blend alone is "aligned + f_r" above: the aligned blend needs f_r).
    (
        "fit prior alone",
        ["separable", "off", "rho", "fit", "fixed", "point"],
    ),
    (
        "fit prior with its per-view-ring selection alone",
        ["separable", "off", "rho", "fit", "view-rings", "point"],
    ),
    (
        "area texels alone",
        ["separable", "off", "rho", "none", "fixed", "area"],
    ),
];

/// The materials measured by a gonio-photometer (the RGL database's, rendered by the
/// simulator as one state named `measured`): the baseline, each rule of the default alone
/// and the default.
pub(crate) const MEASURED: [&str; 4] = [
    "rgl-felt-green",
    "rgl-felt-white",
    "rgl-cardboard",
    "rgl-satin",
];
const MEASURED_METHODS: [usize; 8] = [0, 1, 2, 3, 12, 13, 14, DEFAULT_METHOD];

/// The row of [`RESAMPLE_METHODS`] that is the default.
pub(crate) const DEFAULT_METHOD: usize = 11;
/// The row of the fit prior taken everywhere (the default of resampling version 3).
const FIT_EVERYWHERE: usize = 8;

pub(crate) fn resample_flags(flags: [&str; 6]) -> Vec<String> {
    [
        "--interpolation",
        "--reciprocity",
        "--quantity",
        "--prior",
        "--selection",
        "--footprint",
    ]
    .iter()
    .zip(flags)
    .flat_map(|(k, v)| [k.to_string(), v.to_owned()])
    .collect()
}

/// `bench resample`: every capture below (`measured_only`: the measured materials' alone).
pub(crate) fn bench_resample(full: bool, measured_only: bool) -> Result<(), String> {
    build_btf()?;
    let dir = root().join(if measured_only {
        "target/bench-resample-measured"
    } else {
        "target/bench-resample"
    });
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let config = |name: &str| {
        if name == "velvet-default" {
            return default_at_16(&dir).map(|p| p.display().to_string());
        }
        if MEASURED.contains(&name) {
            return measured_at_16(&dir, name).map(|p| p.display().to_string());
        }
        Ok(root()
            .join(format!("configs/materials/{name}.toml"))
            .display()
            .to_string())
    };
    // "theta:value,..." -> the values, in ring order.
    let rings = |v: &str| -> Vec<(String, String)> {
        v.split(',')
            .filter_map(|r| r.split_once(':'))
            .map(|(t, e)| (t.to_owned(), e.to_owned()))
            .collect()
    };
    let mut rows = Vec::new();
    let mut ring_rows = Vec::new();
    let mut floor_rows = Vec::new();
    let mut aim_rows = Vec::new();
    // (material, steps, relative noise, absolute noise, the rows of RESAMPLE_METHODS run)
    let all: Vec<usize> = (0..RESAMPLE_METHODS.len()).collect();
    // The held-out materials: the baseline, the second release, the fit prior everywhere
    // and the default only.
    let held_out = vec![0, 4, FIT_EVERYWHERE, DEFAULT_METHOD];
    let default_only = vec![DEFAULT_METHOD];
    let mut captures: Vec<(&str, u32, f64, f64, &[usize])> = Vec::new();
    if !measured_only {
        for material in ["velvet-default", "velvet-shiny"] {
            for steps in [4, 12, 24] {
                captures.push((material, steps, 0.0, 0.0, &all));
            }
        }
        for material in ["satin-weave", "felt-mat"] {
            for steps in [4, 24] {
                captures.push((material, steps, 0.0, 0.0, &held_out));
            }
        }
        captures.push(("velvet-default", 4, 0.02, 1e-4, &default_only));
        if full {
            captures.push(("dome2-full", 12, 0.0, 0.0, &default_only));
        }
    }
    for material in MEASURED {
        for steps in [4, 12, 24] {
            captures.push((material, steps, 0.0, 0.0, &MEASURED_METHODS));
        }
    }
    for &(material, steps, rel, abs, method_rows) in &captures {
        let state = if MEASURED.contains(&material) {
            "measured"
        } else {
            "along"
        };
        let cap = dir.join("capture");
        let _ = std::fs::remove_dir_all(&cap);
        let capture_label = if rel > 0.0 {
            format!(
                "{material}, {steps} steps, noise {} % + {abs:e}",
                rel * 100.0
            )
        } else {
            format!("{material}, {steps} steps")
        };
        println!("== {capture_label}");
        let s = |p: &Path| p.display().to_string();
        btf_output(&[
            "synth".into(),
            config(material)?,
            "--out".into(),
            s(&cap),
            "--state".into(),
            state.into(),
            "--turntable-steps".into(),
            steps.to_string(),
            "--noise-relative".into(),
            rel.to_string(),
            "--noise-absolute".into(),
            abs.to_string(),
        ])?;
        let manifest = s(&cap.join(state).join("manifest.toml"));
        let store = dir.join(format!("{state}.resampled"));
        let methods: Vec<_> = method_rows.iter().map(|&i| RESAMPLE_METHODS[i]).collect();
        let (mut baseline_per_image, mut second_per_image) = (None, None);
        // (overall, view rings, light rings) of the baseline and of the default, for the aims.
        let (mut baseline_errors, mut default_errors) = (None, None);
        for (label, flags) in methods {
            let mut args = vec![
                "resample".into(),
                manifest.clone(),
                "--out".into(),
                s(&store),
            ];
            args.extend(resample_flags(flags));
            let out = btf_output(&args)?;
            let fields = bench_fields(&out);
            let get = |k: &str| field(&fields, k);
            let (images, secs) = (
                get("images").parse::<f64>().unwrap_or(f64::NAN),
                get("seconds").parse::<f64>().unwrap_or(f64::NAN),
            );
            let per_image = secs / images;
            if label.contains("baseline") {
                baseline_per_image = Some(per_image);
            }
            if label.contains("(second release)") {
                second_per_image = Some(per_image);
            }
            let (views, lights) = (
                rings(&get("rel_rmse_view_rings")),
                rings(&get("rel_rmse_light_rings")),
            );
            let overall = get("rel_rmse").parse::<f64>().unwrap_or(f64::NAN);
            if label.contains("baseline") {
                baseline_errors = Some((overall, views.clone(), lights.clone()));
            }
            if label.contains("(default)") {
                default_errors = Some((overall, views.clone(), lights.clone()));
            }
            let worst_view = views
                .iter()
                .filter_map(|(_, e)| e.parse::<f64>().ok())
                .fold(0.0, f64::max);
            let pick = |v: &[(String, String)], theta: &str| {
                v.iter()
                    .find(|(t, _)| t == theta)
                    .map(|(_, e)| e.clone())
                    .unwrap_or_default()
            };
            println!(
                "  {label}: rel RMSE {overall:.4}, {secs:.2} s, reciprocity residual {}",
                get("reciprocity_residual")
            );
            rows.push(vec![
                material.to_owned(),
                capture_label.clone(),
                label.to_owned(),
                format!("{images}"),
                format!("{secs:.2}"),
                baseline_per_image
                    .map(|b| format!("{:.2}", per_image / b))
                    .unwrap_or_default(),
                second_per_image
                    .map(|b| format!("{:.2}", per_image / b))
                    .unwrap_or_default(),
                get("rel_rmse"),
                get("rel_rmse_point"),
                get("rel_rmse_interior"),
                get("rel_rmse_edge"),
                pick(&views, "0"),
                pick(&views, "45"),
                pick(&views, "75"),
                format!("{:.2}", worst_view / overall),
                pick(&lights, "0"),
                pick(&lights, "45"),
                pick(&lights, "75"),
                get("reciprocity_residual"),
            ]);
            let mut ring_row = vec![capture_label.clone(), label.to_owned()];
            ring_row.extend(views.iter().map(|(_, e)| e.clone()));
            ring_row.extend(lights.iter().map(|(_, e)| e.clone()));
            ring_rows.push(ring_row);
        }
        if let (Some(base), Some(default)) = (&baseline_errors, &default_errors) {
            aim_rows.push(aim_row(&capture_label, steps, base, default));
        }
        if rel == 0.0 {
            // Where the default method's error comes from.
            let total = rows
                .iter()
                .rev()
                .find(|r| r[1] == capture_label && r[2].contains("(default)"))
                .map(|r| r[7].clone())
                .unwrap_or_default();
            // The floor of the default method (the fit prior on, chosen per texel).
            let out = btf_output(&["resample-floor".into(), manifest.clone()])?;
            let fields = bench_fields(&out);
            let get = |k: &str| field(&fields, k);
            let (t, a) = (
                total.parse::<f64>().unwrap_or(f64::NAN),
                get("floor_capture").parse::<f64>().unwrap_or(f64::NAN),
            );
            floor_rows.push(vec![
                capture_label.clone(),
                total,
                get("floor_capture"),
                format!("{:.4}", (t * t - a * a).max(0.0).sqrt()),
                get("floor_led_spacing"),
                get("floor_view_spacing"),
                get("floor_fit_alone"),
            ]);
        }
        let _ = std::fs::remove_dir_all(&cap);
        let _ = std::fs::remove_file(&store);
    }
    let header = [
        "material",
        "capture",
        "method",
        "images",
        "resample s",
        "time per image vs baseline",
        "time per image vs second release",
        "rel RMSE (area truth)",
        "rel RMSE (point truth)",
        "central",
        "edge",
        "view 0 deg",
        "view 45 deg",
        "view 75 deg",
        "worst view ring / overall",
        "light 0 deg",
        "light 45 deg",
        "light 75 deg",
        "reciprocity residual",
    ];
    let md = write_table(&dir, &header, &rows)?;
    let floor_header = [
        "capture",
        "rel RMSE (default method, area truth)",
        "angular alone (model at texel centres)",
        "pixel footprint against the area truth (in quadrature)",
        "LED spacing alone",
        "view spacing alone",
        "fit alone (no interpolation)",
    ];
    let floor_md = write_named_table(&dir, "floor", &floor_header, &floor_rows)?;
    let aims_header = [
        "capture",
        "default / baseline overall",
        "aim",
        "worst view ring / baseline's",
        "worst light ring / baseline's",
        "rings more than 5 % worse than the baseline",
    ];
    let aims_md = write_named_table(&dir, "aims", &aims_header, &aim_rows)?;
    let build_md = if measured_only {
        measured_builds(&dir)?
    } else {
        String::new()
    };
    // Per view and light ring, for the CSV only (the rings of the UBO151 grid).
    let thetas = [
        "0", "11", "23.5", "30", "37.5", "45", "52.5", "60", "67.5", "75",
    ];
    let mut ring_header = vec!["capture".to_owned(), "method".to_owned()];
    ring_header.extend(thetas.iter().map(|t| format!("view {t}")));
    ring_header.extend(thetas.iter().map(|t| format!("light {t}")));
    let ring_header: Vec<&str> = ring_header.iter().map(String::as_str).collect();
    write_named_table(&dir, "rings", &ring_header, &ring_rows)?;
    // Error against run time, one line per method (its points are the capture densities).
    let plotted: &[&str] = if measured_only {
        &MEASURED
    } else {
        &["velvet-default", "velvet-shiny", "rgl-felt-green"]
    };
    for &material in plotted {
        let mut csv = String::from("method,resample_seconds,rel_rmse\n");
        for r in rows
            .iter()
            .filter(|r| r[0] == material && !r[1].contains("noise"))
        {
            csv += &format!("{},{},{}\n", r[2].replace(',', ";"), r[4], r[7]);
        }
        let csv_path = dir.join(format!("plot-{material}.csv"));
        std::fs::write(&csv_path, csv).map_err(|e| e.to_string())?;
        btf_output(&[
            "plot".into(),
            csv_path.display().to_string(),
            "--x".into(),
            "resample_seconds".into(),
            "--y".into(),
            "rel_rmse".into(),
            "--series".into(),
            "method".into(),
            "--log-y".into(),
            "--title".into(),
            format!("{material}: error against run time (4, 12, 24 steps)"),
            "--out".into(),
            dir.join(format!("error-vs-time-{material}.png"))
                .display()
                .to_string(),
        ])?;
    }
    println!(
        "\n{md}\n{floor_md}\n{aims_md}\n{build_md}\nwritten: {} (and floor.md, aims.md, rings.csv, error-vs-time-*.png; measured-builds.md with --measured)",
        dir.join("report.md").display()
    );
    Ok(())
}

/// `bench resample --measured-builds`: [`measured_builds`] alone, into
/// target/bench-resample-measured/.
pub(crate) fn measured_builds_alone() -> Result<(), String> {
    build_btf()?;
    let dir = root().join("target/bench-resample-measured");
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let md = measured_builds(&dir)?;
    println!(
        "\n{md}\nwritten: {}",
        dir.join("measured-builds.md").display()
    );
    Ok(())
}

/// Each measured material built whole (16 x 16 texels, 4 turntable steps, the default
/// settings): its resampling, its DFMF file against the resampled data and against the
/// measured truth, and its default scene's render against the same scene rendered from the
/// truth, read from the build's report. Returns the table.
fn measured_builds(dir: &Path) -> Result<String, String> {
    let mut rows = Vec::new();
    for name in MEASURED {
        let out = dir.join(format!("build-{name}"));
        let _ = std::fs::remove_dir_all(&out);
        let start = std::time::Instant::now();
        btf_output(&[
            "build".into(),
            measured_at_16(dir, name)?.display().to_string(),
            "--out".into(),
            out.display().to_string(),
        ])?;
        let seconds = start.elapsed().as_secs_f64();
        let report_path = out.join("report.md");
        let report = std::fs::read_to_string(&report_path)
            .map_err(|e| format!("{}: {e}", report_path.display()))?;
        let missing = |what: &str| format!("{}: no {what}", report_path.display());
        // The states table's row: state, resample vs truth, its point truth, DFMF vs
        // resampled, DFMF vs truth, ...
        let state: Vec<String> = report
            .lines()
            .find(|l| l.starts_with("| measured |"))
            .ok_or_else(|| missing("row of the state 'measured'"))?
            .split('|')
            .map(|c| c.trim().to_owned())
            .collect();
        // "", state, resample vs truth, its point truth, DFMF vs resampled, DFMF vs truth, ...
        if state.len() < 6 {
            return Err(missing("DFMF columns in the row of the state 'measured'"));
        }
        let render = report
            .lines()
            .find(|l| l.starts_with("- render-initial:"))
            .and_then(|l| l.rsplit(": ").next())
            .ok_or_else(|| missing("render-initial line"))?;
        rows.push(vec![
            name.to_owned(),
            state[2].clone(),
            state[4].clone(),
            state[5].clone(),
            render.trim().to_owned(),
            format!("{seconds:.0}"),
        ]);
        let _ = std::fs::remove_dir_all(&out);
    }
    let header = [
        "material (16 x 16 texels, 4 steps)",
        "resampled vs truth",
        "DFMF vs resampled",
        "DFMF vs truth",
        "default scene's render vs the truth's render",
        "build s",
    ];
    write_named_table(dir, "measured-builds", &header, &rows)
}

/// Errors of one method: overall, and (theta, error) per view ring and per light ring.
type Errors = (f64, Vec<(String, String)>, Vec<(String, String)>);

/// The aims of the resampling issue for one capture: the default at most 0.8 times the
/// baseline overall at 4 turntable steps and 0.9 times at 24, and no view or light ring
/// worse than the baseline's by more than 5 %.
fn aim_row(capture: &str, steps: u32, base: &Errors, default: &Errors) -> Vec<String> {
    let ratio = default.0 / base.0;
    let aim = match steps {
        4 => Some(0.8),
        24 => Some(0.9),
        _ => None,
    };
    // The worst ring's ratio against the baseline's same ring, and how many exceed 1.05.
    let rings = |d: &[(String, String)], b: &[(String, String)]| -> (String, usize) {
        let ratios: Vec<(String, f64)> = d
            .iter()
            .zip(b)
            .filter_map(|((t, e), (_, be))| {
                Some((t.clone(), e.parse::<f64>().ok()? / be.parse::<f64>().ok()?))
            })
            .collect();
        let over = ratios.iter().filter(|(_, r)| *r > 1.05).count();
        let worst = ratios
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(t, r)| format!("{r:.2} ({t} deg)"))
            .unwrap_or_default();
        (worst, over)
    };
    let (worst_view, over_view) = rings(&default.1, &base.1);
    let (worst_light, over_light) = rings(&default.2, &base.2);
    vec![
        capture.to_owned(),
        format!("{ratio:.3}"),
        aim.map(|a| format!("{a} ({})", if ratio <= a { "met" } else { "missed" }))
            .unwrap_or_else(|| "-".into()),
        worst_view,
        worst_light,
        format!(
            "{} of {}",
            over_view + over_light,
            default.1.len() + default.2.len()
        ),
    ]
}

/// `bench resample --scale`: see HELP. The tile counts are those `btf resample`'s cost model
/// plans for a real DOME II state (52 272 images of 2048 x 2048, 900 x 400 texels, 16
/// threads; docs/resampling.md, "Resampling at lab scale") at 16, 8, 4 and 2 GiB, and one texel per
/// tile standing in for 1 GiB (about 3000 tiles there, more than this capture's 1024
/// texels). The tiles method runs at up to 22 tiles (22 passes over 8712 images); beyond,
/// its time is the measured per-pass time times the passes, marked as an estimate.
pub(crate) fn bench_scale() -> Result<(), String> {
    build_btf()?;
    let dir = root().join("target/bench-resample-scale");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let need = 2_000_000_000u64;
    if free_bytes(&dir).is_some_and(|f| f < need) {
        return Err(format!(
            "'{}': the benchmark capture and stores need about {need} bytes free",
            dir.display()
        ));
    }
    let text = std::fs::read_to_string(root().join("configs/materials/velvet-default.toml"))
        .map_err(|e| e.to_string())?;
    let edited = [
        ("resolution = [64, 64]", "resolution = [32, 32]"),
        ("image_size = [48, 48]", "image_size = [384, 384]"),
        ("supersampling = 2", "supersampling = 1"),
        // 4 turntable steps, as the default has.
        ("turntable_steps = 4", "turntable_steps = 4"),
    ]
    .iter()
    .try_fold(text, |t, (from, to)| {
        t.contains(from)
            .then(|| t.replace(from, to))
            .ok_or(format!("velvet-default.toml: expected `{from}`"))
    })?;
    let config = dir.join("scale.toml");
    std::fs::write(&config, edited).map_err(|e| e.to_string())?;
    let s = |p: &Path| p.display().to_string();
    let cap = dir.join("capture");
    let start = std::time::Instant::now();
    println!("synthesizing 8712 images of 384 x 384 (a few minutes)...");
    synth_along(&config, &cap)?;
    let synth_secs = start.elapsed().as_secs_f64();
    let manifest = cap.join("along/manifest.toml");
    let image_bytes: u64 = walk_bytes(&cap.join("along"));
    // One plain read of every image, the floor: the faster of two (both from the page
    // cache, as every later read here is).
    let mut read_secs = f64::INFINITY;
    for _ in 0..2 {
        let t = std::time::Instant::now();
        btf_output(&["check".into(), s(&manifest)])?;
        read_secs = read_secs.min(t.elapsed().as_secs_f64());
    }
    println!(
        "capture: {:.2} GB in {synth_secs:.0} s; one read (btf check): {read_secs:.2} s",
        image_bytes as f64 / 1e9
    );
    // Budgets that give each tile count: the smallest budget whose plan (`btf resample
    // --plan-only`, btf-resample's own cost model) has at most that many tiles, found by
    // bisection, so that the bench never restates the model.
    let tiles_at = |budget: u64| -> Result<Option<u64>, String> {
        let args = [
            "resample".into(),
            s(&manifest),
            "--out".into(),
            s(&dir.join("plan.resampled")),
            "--memory-budget".into(),
            budget.to_string(),
            "--read".into(),
            "tiles".into(),
            "--plan-only".into(),
        ];
        // A budget below one texel is refused: no plan.
        let Ok(out) = btf_output(&args) else {
            return Ok(None);
        };
        let fields = bench_fields(&out);
        let tiles = fields
            .iter()
            .find(|(k, _)| k == "tiles")
            .and_then(|(_, v)| v.parse().ok())
            .ok_or(format!("btf resample --plan-only printed no tiles:\n{out}"))?;
        Ok(Some(tiles))
    };
    let budget_for = |tiles: u64| -> Result<String, String> {
        let (mut lo, mut hi) = (1u64 << 20, 1u64 << 36);
        while hi - lo > 1 << 14 {
            let mid = lo + (hi - lo) / 2;
            match tiles_at(mid)? {
                Some(t) if t <= tiles => hi = mid,
                _ => lo = mid,
            }
        }
        Ok(hi.to_string())
    };
    let cases: [(&str, u64, bool); 7] = [
        ("whole state in memory", 1, true),
        ("4 tiles", 4, true),
        ("16 GiB (22 tiles)", 22, true),
        ("8 GiB (46 tiles)", 46, false),
        ("4 GiB (105 tiles)", 105, false),
        ("2 GiB (293 tiles)", 293, false),
        ("1 GiB (one texel per tile)", 1024, false),
    ];
    let reference = dir.join("reference.resampled");
    let mut rows = Vec::new();
    let mut per_pass = f64::NAN;
    for (label, tiles, run_tiles) in cases {
        let budget = budget_for(tiles)?;
        for method in ["tiles", "buckets"] {
            if method == "buckets" && tiles == 1 {
                continue; // one tile: nothing to bucket (auto reads in one pass)
            }
            let store = dir.join(format!("{method}-{tiles}.resampled"));
            let fields = if method == "tiles" && !run_tiles {
                None
            } else {
                println!("== {label}: {method} (budget {budget} bytes)");
                let t = std::time::Instant::now();
                let out = btf_output(&[
                    "resample".into(),
                    s(&manifest),
                    "--out".into(),
                    s(&store),
                    "--memory-budget".into(),
                    budget.clone(),
                    "--read".into(),
                    method.into(),
                    "--scratch".into(),
                    s(&dir),
                ])?;
                Some((bench_fields(&out), t.elapsed().as_secs_f64()))
            };
            let get = |f: &[(String, String)], k: &str| {
                f.iter()
                    .find(|(key, _)| key == k)
                    .map(|(_, v)| v.clone())
                    .unwrap_or_default()
            };
            let gb = |v: String| {
                v.parse::<f64>()
                    .map_or("-".into(), |b| format!("{:.2}", b / 1e9))
            };
            let row = match &fields {
                Some((f, wall)) => {
                    let same = if tiles == 1 {
                        std::fs::rename(&store, &reference).map_err(|e| e.to_string())?;
                        "reference".to_owned()
                    } else {
                        let same = std::fs::read(&store).map_err(|e| e.to_string())?
                            == std::fs::read(&reference).map_err(|e| e.to_string())?;
                        let _ = std::fs::remove_file(&store);
                        if same { "yes" } else { "NO" }.to_owned()
                    };
                    if method == "tiles" {
                        per_pass = wall / get(f, "passes").parse::<f64>().unwrap_or(1.0);
                    }
                    vec![
                        label.to_owned(),
                        method.to_owned(),
                        get(f, "tiles"),
                        get(f, "passes"),
                        gb(get(f, "bytes_read")),
                        gb(get(f, "scratch_bytes")),
                        format!("{wall:.1}"),
                        format!("{:.2}", wall / read_secs),
                        get(f, "peak_rss_mb"),
                        same,
                    ]
                }
                None => {
                    let est = per_pass * tiles as f64;
                    vec![
                        label.to_owned(),
                        "tiles (not run)".to_owned(),
                        tiles.to_string(),
                        tiles.to_string(),
                        format!("{:.2}", (tiles * image_bytes) as f64 / 1e9),
                        "0.00".to_owned(),
                        format!("~{est:.0} (est.)"),
                        format!("~{:.1} (est.)", est / read_secs),
                        "-".to_owned(),
                        "-".to_owned(),
                    ]
                }
            };
            println!("  {}", row.join(" | "));
            rows.push(row);
        }
    }
    let md = write_table(
        &dir,
        &[
            "budget (real state)",
            "read",
            "tiles",
            "passes",
            "GB read",
            "scratch GB",
            "wall s",
            "x one read",
            "peak RSS MiB",
            "same store",
        ],
        &rows,
    )?;
    let _ = std::fs::remove_dir_all(&cap);
    let _ = std::fs::remove_file(&reference);
    println!(
        "
one read of the {:.2} GB capture (btf check): {read_secs:.2} s; synthesis {synth_secs:.0} s

{md}
written: {}",
        image_bytes as f64 / 1e9,
        dir.join("report.md").display()
    );
    Ok(())
}

/// `bench resample --relief`: the default material on a sample with relief (waves of 1 and
/// 2 mm amplitude) against the same material flat: the error against the truth per view
/// ring with the height map and with the flat assumption (`--ignore-height-map`), the share
/// of samples the relief hides, and what projecting through the map costs in run time
/// (timed at 64 x 64 texels on the same images, against the flat assumption).
pub(crate) fn bench_relief() -> Result<(), String> {
    build_btf()?;
    let dir = root().join("target/bench-relief");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let flat_config = default_at_16(&dir)?;
    let flat_text = std::fs::read_to_string(&flat_config).map_err(|e| e.to_string())?;
    let s = |p: &Path| p.display().to_string();
    let thetas = [
        "0", "11", "23.5", "30", "37.5", "45", "52.5", "60", "67.5", "75",
    ];
    let mut rows = Vec::new();
    for amplitude in [0.0, 1.0, 2.0] {
        let label = if amplitude == 0.0 {
            "flat sample".to_owned()
        } else {
            format!("waves, amplitude {amplitude} mm, scale 10 mm")
        };
        println!("== {label}");
        let config = dir.join(format!("relief-{amplitude}.toml"));
        let text = if amplitude == 0.0 {
            flat_text.clone()
        } else {
            flat_text.replace(
                "[synthetic.capture]",
                &format!(
                    "[synthetic.relief]\nshape = \"waves\"\namplitude_mm = {amplitude}\nscale_mm = 10.0\n\n[synthetic.capture]"
                ),
            )
        };
        std::fs::write(&config, text).map_err(|e| e.to_string())?;
        let cap = dir.join(format!("capture-{amplitude}"));
        let start = std::time::Instant::now();
        synth_along(&config, &cap)?;
        let synth_secs = start.elapsed().as_secs_f64();
        let manifest = cap.join("along/manifest.toml");
        // The same images as a 64 x 64 material, for the run time.
        let manifest_64 = cap.join("along/manifest-64.toml");
        let m_text = std::fs::read_to_string(&manifest).map_err(|e| e.to_string())?;
        std::fs::write(
            &manifest_64,
            m_text.replace("resolution = [16, 16]", "resolution = [64, 64]"),
        )
        .map_err(|e| e.to_string())?;
        let variants: &[(&str, &[&str])] = if amplitude == 0.0 {
            &[("flat, no height map", &[])]
        } else {
            &[
                ("through the height map", &[]),
                ("flat assumption", &["--ignore-height-map"]),
            ]
        };
        for (method, flags) in variants {
            let run = |m: &Path, extra: &[&str]| -> Result<Vec<(String, String)>, String> {
                let mut args = vec![
                    "resample".into(),
                    s(m),
                    "--out".into(),
                    s(&dir.join("along.resampled")),
                ];
                args.extend(flags.iter().chain(extra).map(|f| f.to_string()));
                Ok(bench_fields(&btf_output(&args)?))
            };
            let small = run(&manifest, &[])?;
            let big = run(&manifest_64, &["--error-texels", "256"])?;
            let get = |f: &[(String, String)], k: &str| {
                f.iter()
                    .find(|(key, _)| key == k)
                    .map(|(_, v)| v.clone())
                    .unwrap_or_default()
            };
            let samples = get(&small, "images").parse::<f64>().unwrap_or(f64::NAN) * 256.0;
            let occluded = get(&small, "masked_occluded")
                .parse::<f64>()
                .unwrap_or(f64::NAN);
            let rings: Vec<String> = get(&small, "rel_rmse_view_rings")
                .split(',')
                .filter_map(|r| r.split_once(':'))
                .map(|(_, e)| e.to_owned())
                .collect();
            println!(
                "  {method}: rel RMSE {} (64 x 64: {}), 64 x 64 in {} s",
                get(&small, "rel_rmse"),
                get(&big, "rel_rmse"),
                get(&big, "seconds")
            );
            let mut row = vec![
                label.clone(),
                (*method).to_owned(),
                format!("{synth_secs:.0}"),
                get(&small, "rel_rmse"),
            ];
            row.extend(rings.iter().cloned());
            row.extend([
                format!("{:.2}", 100.0 * occluded / samples),
                get(&big, "rel_rmse"),
                get(&big, "seconds"),
            ]);
            rows.push(row);
        }
        let _ = std::fs::remove_dir_all(&cap);
        let _ = std::fs::remove_file(dir.join("along.resampled"));
    }
    let mut header = vec![
        "capture".to_owned(),
        "resampled".to_owned(),
        "synth s".to_owned(),
        "rel RMSE 16 x 16".to_owned(),
    ];
    header.extend(thetas.iter().map(|t| format!("view {t}")));
    header.extend([
        "occluded %".to_owned(),
        "rel RMSE 64 x 64 (256 texels)".to_owned(),
        "resample s 64 x 64".to_owned(),
    ]);
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    let md = write_table(&dir, &header, &rows)?;
    println!("\n{md}\nwritten: {}", dir.join("report.md").display());
    Ok(())
}
