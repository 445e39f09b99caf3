//! `btf resample` and `btf resample-floor`: one state's capture onto the angular grid, with
//! its error against the truth for synthetic captures, and where that error comes from.

use crate::{peak_rss_mb, progress, truth};
use anyhow::{Context, Result, bail};
use btf_capture::Manifest;
use btf_resample::Interpolation;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub(crate) fn resample_floor(
    manifest_path: &Path,
    grid: &str,
    method: btf_resample::Interpolation,
) -> Result<()> {
    let manifest = Manifest::load(manifest_path)?;
    if !truth::is_synthetic(&manifest) {
        bail!(
            "'{}' is not a synthetic capture: the floor needs the analytic truth",
            manifest_path.display()
        );
    }
    let grid = btf_core::AngularGrid::by_name(grid).context("--grid")?;
    println!(
        "angular interpolation alone ({}), the model's values at the texel centres:",
        method.describe()
    );
    let mut bench = String::from("bench:");
    for variant in truth::FloorVariant::ALL {
        let (what, prefix) = (variant.describe(), variant.key());
        let start = Instant::now();
        let e = truth::angular_floor(&manifest, &grid, method, variant)?;
        bench += &e.report(what, prefix);
        println!("    ({:.1} s)", start.elapsed().as_secs_f64());
    }
    println!("{bench}");
    Ok(())
}

/// The resampling method's flags, shared by `btf resample` and `btf resample-floor`.
#[derive(clap::Args, Debug)]
pub(crate) struct InterpolationArgs {
    /// View blending: `aligned` (half-vector aligned, the default) or `separable`
    /// (measured views blended at the target light, the first release's scheme).
    #[arg(long, default_value_t = Interpolation::default().view_blend)]
    interpolation: btf_resample::ViewBlend,
    /// Blend the reciprocal estimate in (`on`, the default) or not (`off`, for a
    /// material that is not reciprocal); `on` also prints the reciprocity residual.
    #[arg(long, default_value_t = Interpolation::default().reciprocity.into())]
    reciprocity: btf_core::names::Switch,
    /// The quantity blended: `fr` (rho / cos theta_light, the default), `rho`, `log`
    /// (ln(f_r + 1e-5)) or `model11` (colour model 11 channels of f_r).
    #[arg(long, default_value_t = Interpolation::default().quantity)]
    quantity: btf_resample::Quantity,
    /// What is blended: `fit` (the residual against a per-texel reflectance fit, which is
    /// added back at every target: a lobe between two LEDs is placed by the fit, not cut
    /// off by the blend; the default) or `none` (the measurements themselves).
    #[arg(long, default_value_t = Interpolation::default().prior)]
    prior: btf_resample::Prior,
    /// `view-rings` (the method above, with the prior taken or left per texel and ring of
    /// target views, by which predicts the texel's measurements at their reciprocal pairs
    /// better: the prior above unless the other is clearly better; the default), `fixed`
    /// (every texel takes the method above as it is) or `held-out` (each texel takes the
    /// method, among aligned/separable x reciprocity on/off x prior none/fit, that predicts
    /// a held-back sixth of its measured views best: the method above unless another is
    /// clearly better).
    #[arg(long, default_value_t = Interpolation::default().selection)]
    selection: btf_resample::Selection,
}

impl InterpolationArgs {
    pub(crate) fn parse(&self) -> Result<Interpolation> {
        let method = Interpolation {
            view_blend: self.interpolation,
            reciprocity: self.reciprocity.is_on(),
            quantity: self.quantity,
            prior: self.prior,
            selection: self.selection,
        };
        method.check().map_err(|e| {
            anyhow::anyhow!(
                "--quantity '{}' with --interpolation '{}', --prior '{}', --selection '{}': {e}",
                self.quantity,
                self.interpolation,
                self.prior,
                self.selection
            )
        })?;
        Ok(method)
    }
}

/// A hook for tests that must kill a stage at a known point: when `BTF_PAUSE_AT` names
/// `point`, touch the file `BTF_PAUSE_MARKER` and wait to be killed. (A kill after a sleep
/// can land before the stage started or after it finished.)
fn pause_if_asked(point: &str) {
    if std::env::var("BTF_PAUSE_AT").ok().as_deref() != Some(point) {
        return;
    }
    if let Ok(marker) = std::env::var("BTF_PAUSE_MARKER") {
        let _ = std::fs::write(marker, point);
    }
    loop {
        std::thread::sleep(std::time::Duration::from_secs(1));
    }
}

/// What `btf resample` was asked to do.
pub(crate) struct ResampleArgs<'a> {
    pub manifest: &'a Path,
    pub out: &'a Path,
    pub grid: &'a str,
    pub budget: u64,
    pub skip_missing: bool,
    pub ignore_height_map: bool,
    pub interpolation: btf_resample::Interpolation,
    pub footprint: btf_resample::TexelFootprint,
    pub error_texels: Option<usize>,
    /// `None`: chosen by the cost model.
    pub read: Option<btf_resample::ReadMethod>,
    pub scratch: Option<&'a Path>,
    pub scratch_limit: Option<u64>,
    pub texel_rows: Option<[u32; 2]>,
    /// Print the plan and stop.
    pub plan_only: bool,
}

/// `btf resample`'s arguments (see `btf resample --help`).
#[derive(clap::Args)]
pub(crate) struct ResampleCli {
    /// The capture manifest.
    manifest: PathBuf,
    /// The store to write (conventionally STATE.resampled).
    #[arg(long)]
    out: PathBuf,
    /// Target angular grid for views and lights.
    #[arg(long, default_value_t = btf_core::grid::GridName::default())]
    grid: btf_core::grid::GridName,
    /// Memory budget, for example 4GiB, 512MiB or 1000000 (bytes).
    #[arg(long, default_value_t = btf_resample::DEFAULT_MEMORY_BUDGET)]
    memory_budget: btf_core::units::ByteSize,
    /// Mask missing or unreadable images and go on, instead of failing.
    #[arg(long)]
    skip_missing: bool,
    /// Resample as if the sample were flat, even though the manifest has a height map
    /// (to compare the two on one capture).
    #[arg(long)]
    ignore_height_map: bool,
    /// The angular interpolation method.
    #[command(flatten)]
    method: InterpolationArgs,
    /// What a texel's sample of an image is: `area` (the mean of the pixels whose centres
    /// its projected square covers: the texel's area average, the default) or `point` (the
    /// bilinear sample at its centre's projection, the first release's).
    #[arg(long, default_value_t = btf_resample::TexelFootprint::default())]
    footprint: btf_resample::TexelFootprint,
    /// Compute the error against the truth (synthetic captures) over a seeded subset of
    /// this many texels instead of all.
    #[arg(long)]
    error_texels: Option<usize>,
    /// How to read the images when the budget needs several texel tiles: tiles (every
    /// image once per tile), buckets (every image once, samples bucketed per tile on
    /// the scratch disk) or auto (the cheaper by the printed cost model).
    #[arg(long, default_value_t = btf_resample::ReadChoice::default())]
    read: btf_resample::ReadChoice,
    /// Folder of the bucket file (default: the output's folder); its space need is
    /// printed before the run.
    #[arg(long)]
    scratch: Option<PathBuf>,
    /// The most the bucket file may take in the scratch folder, for example 200GB
    /// (default: its free space); when the whole file does not fit, tiles are bucketed
    /// in groups that do, one read of the images per group.
    #[arg(long)]
    scratch_limit: Option<btf_core::units::ByteSize>,
    /// Only the texel rows START..END (end exclusive): a partial store, one machine's
    /// share of the state; `btf compress` takes all the bands of a state together.
    /// (`--texels`, the old name, still works.)
    #[arg(long, value_name = "START..END", alias = "texels")]
    texel_rows: Option<String>,
    /// Print the plan (passes, bytes read, scratch, peak memory, estimated time) and
    /// stop before reading for the run.
    #[arg(long)]
    plan_only: bool,
}

impl ResampleCli {
    /// Checks the arguments and resamples.
    pub(crate) fn run(self) -> Result<()> {
        resample(&ResampleArgs {
            manifest: &self.manifest,
            out: &self.out,
            grid: self.grid.name(),
            budget: self.memory_budget.0,
            skip_missing: self.skip_missing,
            ignore_height_map: self.ignore_height_map,
            interpolation: self.method.parse()?,
            footprint: self.footprint,
            error_texels: self.error_texels,
            read: self.read.method(),
            scratch: self.scratch.as_deref(),
            scratch_limit: self.scratch_limit.map(|b| b.0),
            texel_rows: self
                .texel_rows
                .as_deref()
                .map(crate::parse_rows)
                .transpose()?,
            plan_only: self.plan_only,
        })
    }
}

pub(crate) fn resample(a: &ResampleArgs) -> Result<()> {
    let &ResampleArgs {
        manifest: manifest_path,
        out,
        grid,
        budget,
        skip_missing,
        ignore_height_map,
        interpolation,
        error_texels,
        ..
    } = a;
    let manifest = Manifest::load(manifest_path)?;
    if ignore_height_map && manifest.height_map.is_none() {
        bail!(
            "--ignore-height-map: '{}' has no [height_map]; the sample is flat already",
            manifest_path.display()
        );
    }
    let grid = btf_core::AngularGrid::by_name(grid).context("--grid")?;
    let opts = btf_resample::Options {
        grid,
        memory_budget: budget,
        skip_missing,
        interpolation,
        footprint: a.footprint,
        ignore_height_map,
        read: a.read,
        scratch: a.scratch.map(Path::to_owned),
        scratch_limit: a.scratch_limit,
        texel_rows: a.texel_rows,
    };
    let plan = btf_resample::plan_run(&manifest, out, &opts)?;
    print!("{}", plan.describe());
    if a.plan_only {
        println!(
            "bench: tiles={} passes={} read={} bytes_read={} scratch_bytes={} planned_peak_bytes={}",
            plan.tiles,
            plan.passes(),
            plan.method.name(),
            plan.bytes_read_of(plan.method),
            plan.scratch_bytes(),
            plan.peak_bytes
        );
        return Ok(());
    }
    let n_texels = plan.texels.len();
    let passes = plan.passes();
    let bar = progress(manifest.n_images() * passes, "resample");
    let start = Instant::now();
    // The bar follows the image reads, which dominate; the per-texel interpolation of a
    // tile follows its reads and is short.
    // A test hook: stop half-way through the first pass (see `pause_if_asked`).
    let images_done = std::sync::atomic::AtomicUsize::new(0);
    let half = manifest.n_images() / 2;
    let on_image = || {
        bar.inc(1);
        if images_done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1 == half {
            pause_if_asked(&format!("resample.{}.half", manifest.state));
        }
    };
    let report = btf_resample::resample_planned(&manifest, out, &opts, plan, &on_image, &|| {})?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    print_summary(a, &manifest, &report, n_texels, secs);
    let reciprocity_fields = reciprocity_summary(&manifest, &report);
    let c = &report.header.coverage;
    let p = &report.plan;
    let rss = peak_rss_mb();
    if let Some(mb) = rss {
        println!(
            "  peak RSS {mb:.0} MiB (budget {:.0} MiB, planned {:.0} MiB with headroom for the process)",
            opts.memory_budget as f64 / 1048576.0,
            report.plan.peak_bytes as f64 / 1048576.0
        );
    }
    let mut bench = format!(
        "bench: state={} images={} seconds={secs:.3} images_per_s={:.1} texel_samples_per_s={:.4e} peak_rss_mb={:.1} passes={} tiles={} read={} bytes_read={} scratch_bytes={} planned_peak_bytes={} estimated_read_seconds={:.3} masked_occluded={}",
        manifest.state,
        report.images_read,
        report.images_read as f64 / secs,
        c.samples as f64 / secs,
        rss.unwrap_or(f64::NAN),
        p.passes(),
        p.tiles,
        p.method.name(),
        p.bytes_read_of(p.method),
        p.scratch_bytes(),
        p.peak_bytes,
        p.estimate_seconds_of(p.method).unwrap_or(f64::NAN),
        c.masked_occluded
    );
    bench += &reciprocity_fields;
    if truth::is_synthetic(&manifest) && !report.header.is_whole() {
        println!(
            "  error against the truth: computed by `btf compress` over all the bands (a band alone is not the state)"
        );
    } else if truth::is_synthetic(&manifest) {
        let store = btf_resample::StoreSet::open(&[out.to_owned()])?;
        let grid = store.header().angular_grid()?;
        // Against the area truth first (the figure every report quotes), then against the
        // point truth under its own name, so that the change of reference stays visible.
        for (kind, prefix) in [
            (truth::Truth::Area, "rel_rmse"),
            (truth::Truth::Point, "rel_rmse_point"),
        ] {
            let truth = truth::truth_rgb(&manifest, &grid, kind)?;
            let e = truth::rel_error(
                &grid,
                manifest.sample.resolution,
                &*truth::store_rgb(&store),
                &*truth,
                error_texels,
            )?;
            bench += &e.report(&format!("against {}", kind.describe()), prefix);
        }
    }
    println!("{bench}");
    Ok(())
}

/// What a resampling run did, in lines for a person: the store, the plan and its speed,
/// the samples masked, the height map, the targets and the interpolation.
fn print_summary(
    a: &ResampleArgs,
    manifest: &Manifest,
    report: &btf_resample::Report,
    n_texels: usize,
    secs: f64,
) {
    let c = &report.header.coverage;
    let pct = |x: u64, of: u64| 100.0 * x as f64 / of.max(1) as f64;
    let rows = report.header.rows();
    println!(
        "resampled '{}' ({} texels{}, grid {} x {}) into {}",
        manifest.state,
        n_texels,
        if report.header.is_whole() {
            String::new()
        } else {
            format!(
                ", rows {}..{} of {}: a partial store",
                rows.start, rows.end, report.header.resolution[1]
            )
        },
        report.header.n_dirs(),
        report.header.n_dirs(),
        a.out.display()
    );
    let p = &report.plan;
    println!(
        "  {} by {}: passes over the images {}, {} tiles of {} texels, {} images read in {secs:.2} s: {:.0} images/s, {:.3e} texel-samples/s",
        p.method.name(),
        if a.read.is_some() {
            "request"
        } else {
            "the cost model"
        },
        p.passes(),
        p.tiles,
        p.tile_texels,
        report.images_read,
        report.images_read as f64 / secs,
        c.samples as f64 / secs
    );
    println!(
        "  samples: {} in all; masked {:.2} % non-finite, {:.2} % saturated, {:.2} % outside, {:.2} % edge, {:.2} % skipped, {:.2} % occluded",
        c.samples,
        pct(c.masked_non_finite, c.samples),
        pct(c.masked_saturated, c.samples),
        pct(c.masked_outside, c.samples),
        pct(c.masked_edge, c.samples),
        pct(c.masked_skipped, c.samples),
        pct(c.masked_occluded, c.samples)
    );
    if let Some(s) = &manifest.height_map {
        println!(
            "  height map {}: {}",
            s.describe(),
            if a.ignore_height_map {
                "ignored, resampled as a flat sample"
            } else {
                "texels projected through it, in their tilted local frames"
            }
        );
    }
    println!(
        "  targets: {} in all; {:.2} % measured, {:.2} % partial, {:.2} % nearest-filled, {:.2} % empty",
        c.targets,
        pct(c.measured, c.targets),
        pct(c.partial, c.targets),
        pct(c.filled_nearest, c.targets),
        pct(c.empty, c.targets)
    );
    println!(
        "  interpolation: {}; texel footprint: {}",
        a.interpolation.describe(),
        a.footprint.name()
    );
    if let Some(choices) = &report.choices {
        let n: u64 = choices.iter().sum();
        let chosen: Vec<String> = choices
            .iter()
            .enumerate()
            .filter(|(_, k)| **k > 0)
            .map(|(i, k)| {
                format!(
                    "{} {:.1} %",
                    btf_resample::select::candidate_name(i),
                    100.0 * *k as f64 / n.max(1) as f64
                )
            })
            .collect();
        println!(
            "  chosen per texel by held-out views: {}",
            chosen.join(", ")
        );
    }
    if let Some(r) = &report.prior_rings {
        let shares: Vec<String> = r
            .thetas_deg
            .iter()
            .zip(&r.with_prior)
            .map(|(t, k)| format!("{t}:{:.0} %", 100.0 * *k as f64 / r.texels.max(1) as f64))
            .collect();
        println!(
            "  fit prior per view ring, share of texels (by reciprocal pairs): {}",
            shares.join(" ")
        );
    }
    for s in &report.skipped {
        println!("  skipped: {}", s.display());
    }
}

/// Prints the reciprocity residual of a run (where reciprocity is on) and returns its
/// `bench:` fields.
fn reciprocity_summary(manifest: &Manifest, report: &btf_resample::Report) -> String {
    let mut reciprocity_fields = String::new();
    if let Some((total, per_texel)) = &report.reciprocity {
        let mut values: Vec<f64> = per_texel.iter().flatten().copied().collect();
        values.sort_by(f64::total_cmp);
        match total.relative() {
            Some(overall) => {
                let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
                let worst = per_texel
                    .iter()
                    .enumerate()
                    .filter_map(|(t, r)| r.map(|r| (t, r)))
                    .max_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|(t, _)| t)
                    .unwrap_or(0);
                let w = manifest.sample.resolution[0] as usize;
                println!(
                    "  reciprocity residual (forward against reciprocal estimate where both are dense, {} targets): \
                     {overall:.4} overall; per texel median {:.4}, 95th percentile {:.4}, worst {:.4} at texel ({}, {})",
                    total.n,
                    at(0.5),
                    at(0.95),
                    at(1.0),
                    worst % w,
                    worst / w
                );
                reciprocity_fields = format!(
                    " reciprocity_residual={overall:.5} reciprocity_residual_p95={:.5}",
                    at(0.95)
                );
            }
            None => println!(
                "  reciprocity residual: no target where both estimates are dense (too few measured views)"
            ),
        }
    }
    reciprocity_fields
}
