//! The report of `btf build`: `report.md`, `report.json` and PNG plots, from the stage
//! records (what each stage cost and printed), the resampled stores' coverage counts and the
//! merged material's singular values.

use super::settings::BuildSettings;
use crate::plot::{Series, plot};
use anyhow::{Context, Result};
use btf_merge::format::MaterialFile;
use btf_merge::{MaterialDescription, Subset};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// What the report is made from.
pub struct Inputs<'a> {
    /// Output folder.
    pub out: &'a Path,
    /// The material description.
    pub description: &'a MaterialDescription,
    /// Build settings.
    pub settings: &'a BuildSettings,
    /// The merged material.
    pub material: &'a Path,
    /// Stage records by id.
    pub records: &'a BTreeMap<String, super::stage::Record>,
    /// Stage ids in run order.
    pub order: &'a [String],
    /// Seconds this build took, start to report (stages run side by side, so less than the
    /// sum of their wall times).
    pub elapsed: f64,
    /// Stages run at once.
    pub parallel: usize,
}

/// A sweep point: Y components, seconds, error against the resampled data and the truth,
/// file size.
type Point = (usize, Option<f64>, Option<f64>, Option<f64>, u64);

fn num(r: &super::stage::Record, key: &str) -> Option<f64> {
    r.bench.get(key).and_then(|v| v.parse().ok())
}

fn fmt(x: Option<f64>, digits: usize) -> String {
    x.map_or("-".into(), |v| format!("{v:.digits$}"))
}

/// Writes the report files.
pub fn write(i: &Inputs) -> Result<()> {
    let mut md = String::new();
    let d = i.description;
    writeln!(md, "# Build report: {}\n", d.name)?;
    if !d.description.is_empty() {
        writeln!(md, "{}\n", d.description)?;
    }
    writeln!(
        md,
        "Settings: components {:?}{}, method {} (q = {}, p = {}, seed {}), grid {}.\n",
        i.settings.components,
        i.settings
            .max_rel_error
            .map_or(String::new(), |e| format!(" (or max rel. error {e})")),
        i.settings.method,
        i.settings.power_iterations,
        i.settings.oversampling,
        i.settings.seed,
        i.settings.grid
    )?;
    let stages = stages_section(i, &mut md)?;
    let states = states_section(i, &mut md)?;
    let mut file = MaterialFile::open(i.material)?;
    let m = file.load(&Subset::default())?;
    let (material_bytes, raw_half, renders) = material_section(i, &m, &mut md)?;
    let plots = singular_value_section(i, &m, &mut md)?;
    let sweep = sweep_section(i, &mut md)?;
    let report = json!({
        "material": d.name,
        "settings": serde_json::to_value(i.settings)?,
        "stages": stages,
        "states": states,
        "material_file": { "path": i.material.display().to_string(), "bytes": material_bytes,
            "upload_bytes": m.upload_bytes(), "raw_half_rgb_bytes": raw_half },
        "sweep": sweep.iter().map(|p| json!({"k_y": p.0, "seconds": p.1,
            "rel_rmse_vs_resampled": p.2, "rel_rmse_vs_truth": p.3, "bytes": p.4})).collect::<Vec<_>>(),
        "plots": plots,
        "renders": renders,
    });
    btf_core::io::write_bytes_atomically(
        &i.out.join("report.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )
    .with_context(|| format!("cannot write '{}'", i.out.join("report.json").display()))?;
    btf_core::io::write_bytes_atomically(&i.out.join("report.md"), md.as_bytes())
        .with_context(|| format!("cannot write '{}'", i.out.join("report.md").display()))?;
    Ok(())
}

/// The stages' table: wall and CPU time, peak memory and output size of each; their JSON.
fn stages_section(i: &Inputs, md: &mut String) -> Result<Vec<Value>> {
    writeln!(md, "## Stages\n")?;
    writeln!(
        md,
        "| stage | wall s | CPU s | peak MiB | output MB |\n|---|---|---|---|---|"
    )?;
    let mut stages = Vec::new();
    let (mut wall, mut cpu) = (0.0, 0.0);
    for id in i.order {
        let Some(r) = i.records.get(id) else { continue };
        let bytes: u64 = r.outputs.iter().map(|(_, b)| b).sum();
        let dir_bytes = if id.starts_with("synth.") {
            // The capture is a folder of images: count them all.
            let state = id.trim_start_matches("synth.");
            dir_size(&i.out.join("capture").join(state))
        } else {
            bytes
        };
        wall += r.wall_seconds;
        cpu += r.cpu_seconds.max(0.0);
        writeln!(
            md,
            "| {id} | {:.2} | {:.2} | {:.0} | {:.2} |",
            r.wall_seconds,
            r.cpu_seconds,
            r.peak_rss_mb,
            dir_bytes as f64 / 1e6
        )?;
        stages.push(json!({
            "id": id, "wall_seconds": r.wall_seconds, "cpu_seconds": r.cpu_seconds,
            "peak_rss_mb": r.peak_rss_mb, "output_bytes": dir_bytes,
        }));
    }
    writeln!(
        md,
        "\nThis run: {:.1} s from start to report, {} stages at a time. The stages' own times \
         add up to {wall:.1} s wall, {cpu:.1} s CPU (stages as last run; cached stages keep \
         their figures).\n",
        i.elapsed, i.parallel
    )?;
    Ok(stages)
}

/// Per state: errors, coverage, sizes; their JSON.
fn states_section(i: &Inputs, md: &mut String) -> Result<Vec<Value>> {
    let d = i.description;
    writeln!(md, "## States\n")?;
    writeln!(
        md,
        "Errors are relative RMSE of linear RGB over {} and every grid direction: \
         resampling against the analytic truth (synthetic input only), the DFMF file against \
         the uncompressed resampled data, and the DFMF file against the truth (the error of \
         the material the renderer gets). **The truth is the model averaged over each \
         texel's area** (4 x 4 points), what a texel means to the renderer's filters; the \
         columns \"(point truth)\" give the same errors against the model at the texel \
         centres, the reference before area texels.\n",
        i.settings
            .error_texels
            .map_or("every texel".to_string(), |n| format!(
                "a seeded subset of {n} texels (`error_texels`)"
            ))
    )?;
    writeln!(
        md,
        "| state | resample vs truth | resample vs truth (point truth) | DFMF vs resampled | \
         DFMF vs truth | DFMF vs truth (point truth) | rel. Frobenius Y / U / V | store MB | \
         DFMF MB | ratio |\n|---|---|---|---|---|---|---|---|---|---|"
    )?;
    let mut states = Vec::new();
    let mut coverage_rows = String::new();
    for st in &d.states {
        let r = i.records.get(&format!("resample.{}", st.name));
        let c = i.records.get(&format!("compress.{}", st.name));
        let store_bytes = r.map_or(0, |r| r.outputs.iter().map(|(_, b)| b).sum::<u64>());
        let dfmf_bytes = c.map_or(0, |r| r.outputs.iter().map(|(_, b)| b).sum::<u64>());
        let frob: Vec<String> = ["Y", "U", "V"]
            .iter()
            .map(|ch| fmt(c.and_then(|c| num(c, &format!("rel_frob_{ch}"))), 4))
            .collect();
        let ratio = (dfmf_bytes > 0).then(|| store_bytes as f64 / dfmf_bytes as f64);
        writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.2} | {} |",
            st.name,
            fmt(r.and_then(|r| num(r, "rel_rmse")), 4),
            fmt(r.and_then(|r| num(r, "rel_rmse_point")), 4),
            fmt(c.and_then(|c| num(c, "rel_rmse_vs_resampled")), 4),
            fmt(c.and_then(|c| num(c, "rel_rmse_vs_truth")), 4),
            fmt(c.and_then(|c| num(c, "rel_rmse_vs_truth_point")), 4),
            frob.join(" / "),
            store_bytes as f64 / 1e6,
            dfmf_bytes as f64 / 1e6,
            fmt(ratio, 0) + "x"
        )?;
        let coverage = btf_resample::StoreSet::open(&state_stores(i.out, &st.name))
            .ok()
            .map(|s| s.header().coverage.clone());
        if let Some(cv) = &coverage {
            writeln!(
                coverage_rows,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                st.name,
                cv.samples,
                cv.masked_non_finite,
                cv.masked_saturated,
                cv.masked_outside + cv.masked_edge,
                cv.masked_skipped,
                cv.targets,
                cv.partial,
                cv.filled_nearest,
                cv.empty
            )?;
        }
        states.push(json!({
            "name": st.name,
            "truth": "area",
            "resample_rel_rmse_vs_truth": r.and_then(|r| num(r, "rel_rmse")),
            "resample_rel_rmse_vs_point_truth": r.and_then(|r| num(r, "rel_rmse_point")),
            "dfmf_rel_rmse_vs_resampled": c.and_then(|c| num(c, "rel_rmse_vs_resampled")),
            "dfmf_rel_rmse_vs_truth": c.and_then(|c| num(c, "rel_rmse_vs_truth")),
            "dfmf_rel_rmse_vs_point_truth": c.and_then(|c| num(c, "rel_rmse_vs_truth_point")),
            "rel_frob": frob,
            "store_bytes": store_bytes,
            "dfmf_bytes": dfmf_bytes,
            "coverage": coverage.map(|c| serde_json::to_value(c).unwrap_or(Value::Null)),
        }));
    }
    writeln!(
        md,
        "\n### Masked and filled samples\n\n| state | samples | NaN/Inf | saturated | outside/edge | \
         skipped | targets | partial | nearest-filled | empty |\n|---|---|---|---|---|---|---|---|---|---|\n{coverage_rows}"
    )?;
    Ok(states)
}

/// The material: its size on disk and on the GPU against the raw data, and each state's
/// decoded preview. Returns (file bytes, raw half-float bytes).
/// The material's section: its size, previews and renders; returns its bytes, the bytes of
/// its raw half-float data and the renders' JSON (time and error against the truth render).
fn material_section(
    i: &Inputs,
    m: &btf_merge::Material,
    md: &mut String,
) -> Result<(u64, u64, Vec<Value>)> {
    let d = i.description;
    let material_bytes = std::fs::metadata(i.material)?.len();
    let rows = (m.header.n_views * m.header.n_lights) as u64;
    let texels = m.header.width as u64 * m.header.height as u64;
    let raw_half = rows * texels * 3 * 2 * m.states.len() as u64;
    writeln!(
        md,
        "## Material\n\n`{}`: {} states, {:.2} MB, {:.1} MB on the GPU; the raw half-float RGB \
         data of its states would be {:.1} MB ({:.0}x).\n",
        i.material.display(),
        m.states.len(),
        material_bytes as f64 / 1e6,
        m.upload_bytes() as f64 / 1e6,
        raw_half as f64 / 1e6,
        raw_half as f64 / material_bytes as f64
    )?;
    if let Some(dye) = &m.header.dye {
        writeln!(
            md,
            "Measured dye albedo {} (white part {:.4}): what `btf recolour` recolours from \
             (README, \"Recolouring\").\n",
            btf_merge::recolour::describe(dye.measured_albedo),
            dye.white_albedo
        )?;
    }
    for st in &d.states {
        writeln!(md, "![{}](previews/{}.png) ", st.name, st.name)?;
    }
    writeln!(
        md,
        "\nEach state's decoded texture at view {} and light {} (degrees), upscaled, +y up.\n",
        i.settings.preview_view, i.settings.preview_light
    )?;
    writeln!(
        md,
        "Rendered (`scenes/render-*.toml`: the default scene, no stroke / a stroke along the \
         nap / a stroke across it):\n\n![initial](previews/render-initial.png) \
         ![along](previews/render-along.png) ![across](previews/render-across.png)\n"
    )?;
    let mut renders = Vec::new();
    for name in ["render-initial", "render-along", "render-across"] {
        if let Some(r) = i.records.get(&format!("preview.{name}")) {
            renders.push(json!({
                "name": name,
                "render_seconds": num(r, "render_seconds"),
                "rel_rmse_vs_truth": num(r, "rel_rmse_vs_truth"),
            }));
            writeln!(
                md,
                "- {name}: rendered in {} s (the log names the device: logs/preview.{name}.log); \
                 relative RMSE against the same scene rendered from the analytic model \
                 (`{name}-truth.png`): {}",
                fmt(num(r, "render_seconds"), 3),
                fmt(num(r, "rel_rmse_vs_truth"), 4)
            )?;
        }
    }
    writeln!(
        md,
        "\nThe default scenes (`scenes/render-cushion.toml`, `scenes/render-sphere.toml`: the \
         studio environment map as 8 lights, seamless tiling, mip-mapping, brushed patterns) \
         and the cushion's strokes being painted ({} frames at 12 per second, `previews/stroke.png`, \
         an animated PNG):\n\n![cushion](previews/render-cushion.png)\n\n\
         ![sphere](previews/render-sphere.png)\n\n![stroke](previews/stroke.png)\n",
        super::plan::ANIMATION_FRAMES
    )?;
    writeln!(
        md,
        "The tiled plane with a circle, a zigzag and crossing strokes \
         (`scenes/render-strokes.toml`), and the same rendered from the analytic model with its \
         fibres following the same direction field (`render-strokes-truth.png`):\n\n\
         ![strokes](previews/render-strokes.png)\n\n\
         Continuity: steps of log luminance between neighbouring pixels in the brushed region, \
         against the same scene unbrushed (99.9th percentile and largest; README, \
         \"Brushing\").\n"
    )?;
    for name in [
        "render-cushion",
        "render-sphere",
        "render-strokes",
        "stroke",
    ] {
        if let Some(r) = i.records.get(&format!("preview.{name}")) {
            let secs = num(r, "render_seconds").or(num(r, "seconds"));
            let mut line = format!(
                "- {name}: rendered in {} s (the log names the device: logs/preview.{name}.log)",
                fmt(secs, 2)
            );
            if let Some(p) = num(r, "continuity_p999_ratio") {
                line += &format!(
                    "; continuity {p:.2}x at the 99.9th percentile, {}x at the largest step \
                     (floor, the frame brushed everywhere along the nap: {}x, {}x)",
                    fmt(num(r, "continuity_max_ratio"), 2),
                    fmt(num(r, "continuity_floor_p999_ratio"), 2),
                    fmt(num(r, "continuity_floor_max_ratio"), 2)
                );
            }
            if let (Some(on), Some(off)) = (
                num(r, "rel_rmse_vs_truth_on"),
                num(r, "rel_rmse_vs_truth_off"),
            ) {
                line += &format!(
                    "; against the field truth {}: {on:.4} on the strokes, {off:.4} off them \
                     (the rule's own floor, the model's states turned and blended: {} on them)",
                    fmt(num(r, "rel_rmse_vs_truth"), 4),
                    fmt(num(r, "rule_rel_rmse_vs_truth_on"), 4)
                );
            }
            writeln!(md, "{line}")?;
        }
    }
    writeln!(md)?;
    Ok((material_bytes, raw_half, renders))
}

/// The singular-value decay of every channel, one plot per channel over the states; the
/// plots' file names.
fn singular_value_section(
    i: &Inputs,
    m: &btf_merge::Material,
    md: &mut String,
) -> Result<Vec<String>> {
    let mut plots = Vec::new();
    for (c, name) in m.header.channel_names.iter().enumerate() {
        let series: Vec<Series> = m
            .states
            .iter()
            .map(|s| {
                let sv = &s.channels[c].singular_values;
                let s0 = sv.first().copied().unwrap_or(1.0).max(f32::MIN_POSITIVE);
                Series {
                    name: s.header.name.clone(),
                    points: sv
                        .iter()
                        .enumerate()
                        .map(|(k, &v)| ((k + 1) as f64, (v / s0) as f64))
                        .collect(),
                }
            })
            .collect();
        let png = format!("singular-values-{name}.png");
        plot(
            &i.out.join(&png),
            &format!("singular values {name} (relative to the first)"),
            "component",
            "s_k / s_1",
            &series,
            true,
        )?;
        plots.push(png);
    }
    writeln!(md, "## Singular-value decay\n")?;
    for p in &plots {
        writeln!(md, "![{p}]({p})")?;
    }
    Ok(plots)
}

/// The component sweep: error against run time, its CSV and plot; its points.
/// A sweep point's k, seconds and two errors as table cells, seconds to `digits` places and
/// the errors to two more.
fn cells(p: &Point, digits: usize) -> [String; 4] {
    [
        p.0.to_string(),
        fmt(p.1, digits),
        fmt(p.2, digits + 2),
        fmt(p.3, digits + 2),
    ]
}

fn sweep_section(i: &Inputs, md: &mut String) -> Result<Vec<Point>> {
    let mut sweep = Vec::new();
    let mut csv = String::from("k_y,seconds,rel_rmse_vs_resampled,rel_rmse_vs_truth,bytes\n");
    for &k in &i.settings.sweep {
        if let Some(r) = i.records.get(&format!("sweep.k{k}")) {
            let p = (
                k,
                num(r, "seconds"),
                num(r, "rel_rmse_vs_resampled"),
                num(r, "rel_rmse_vs_truth"),
                r.outputs.iter().map(|(_, b)| b).sum::<u64>(),
            );
            writeln!(csv, "{},{}", cells(&p, 3).join(","), p.4)?;
            sweep.push(p);
        }
    }
    if !sweep.is_empty() {
        btf_core::io::write_bytes_atomically(&i.out.join("sweep.csv"), csv.as_bytes())
            .with_context(|| format!("cannot write '{}'", i.out.join("sweep.csv").display()))?;
        let series = |name: &str, pick: fn(&Point) -> Option<f64>| Series {
            name: name.into(),
            points: sweep
                .iter()
                .filter_map(|p| Some((p.1?, pick(p)?)))
                .collect(),
        };
        let mut all = vec![series("vs resampled", |p| p.2)];
        if sweep.iter().any(|p| p.3.is_some()) {
            all.push(series("vs truth", |p| p.3));
        }
        plot(
            &i.out.join("sweep.png"),
            "error against run time (Y components swept)",
            "compress seconds",
            "relative RMSE",
            &all,
            true,
        )?;
        writeln!(
            md,
            "\n## Error against run time\n\nCompression of the initial state with k Y \
             components (U and V: min(k, 8)); `sweep.csv`.\n\n| k | seconds | vs resampled | \
             vs truth | MB |\n|---|---|---|---|---|"
        )?;
        for p in &sweep {
            writeln!(
                md,
                "| {} | {:.2} |",
                cells(p, 2).join(" | "),
                p.4 as f64 / 1e6
            )?;
        }
        writeln!(md, "\n![sweep](sweep.png)")?;
    }
    Ok(sweep)
}

fn dir_size(dir: &Path) -> u64 {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    entries
        .flatten()
        .map(|e| match e.metadata() {
            Ok(m) if m.is_dir() => dir_size(&e.path()),
            Ok(m) => m.len(),
            Err(_) => 0,
        })
        .sum()
}

/// The resampled store of state `name` in `out`, or its bands (`NAME.rows-A-B.resampled`)
/// when it was resampled in bands.
fn state_stores(out: &std::path::Path, name: &str) -> Vec<std::path::PathBuf> {
    let whole = out.join(format!("{name}.resampled"));
    if whole.is_file() {
        return vec![whole];
    }
    let prefix = format!("{name}.rows-");
    std::fs::read_dir(out)
        .map(|entries| {
            entries
                .flatten()
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name().is_some_and(|n| {
                        let n = n.to_string_lossy();
                        n.starts_with(&prefix) && n.ends_with(".resampled")
                    })
                })
                .collect()
        })
        .unwrap_or_default()
}
