//! The `btf` binary: one subcommand per pipeline stage, for lab staff and for scripts
//! (`cargo xtask` drives the pipeline through it). It ties the library crates together and
//! holds no stage logic of its own: parse arguments, call a library, show progress, print.

use anyhow::{Context, Result, bail};
use btf_capture::{Manifest, read_rgb, validate_images};
use btf_synth::{MaterialConfig, Plan};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::time::Instant;

mod build;
mod build_report;
mod dfmf_cmd;
mod make_store;
mod merge_cmd;
mod plot;
mod preview;
mod render_cmd;
mod truth;

#[derive(Parser)]
#[command(
    name = "btf",
    version,
    about = "Brushable fibre materials from measured BTFs"
)]
struct Cli {
    /// Worker threads (default: all cores).
    #[arg(long, global = true)]
    jobs: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Synthesize the DOME II capture of a material config's analytic material.
    Synth {
        /// Material config with a [synthetic] section.
        config: PathBuf,
        /// Output folder: one subfolder with a manifest and its images per state.
        #[arg(long)]
        out: PathBuf,
        /// Only these states (repeatable); all by default.
        #[arg(long = "state")]
        states: Vec<String>,
        /// Override the config's number of turntable steps.
        #[arg(long)]
        turntable_steps: Option<u32>,
        /// Override the sensor's relative noise (standard deviation over value).
        #[arg(long)]
        noise_relative: Option<f64>,
        /// Override the sensor's absolute noise (standard deviation in pixel units).
        #[arg(long)]
        noise_absolute: Option<f64>,
    },
    /// Resample one state's capture onto an angular grid, in colour model 11.
    Resample {
        /// The capture manifest.
        manifest: PathBuf,
        /// The store to write (conventionally STATE.resampled).
        #[arg(long)]
        out: PathBuf,
        /// Target angular grid for views and lights.
        #[arg(long, default_value = "ubo151")]
        grid: String,
        /// Memory budget, for example 4GiB, 512MiB or 1000000 (bytes).
        #[arg(long, default_value = "4GiB")]
        memory_budget: String,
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
        /// Compute the error against the truth (synthetic captures) over a seeded subset of
        /// this many texels instead of all.
        #[arg(long)]
        error_texels: Option<usize>,
    },
    /// Where the resampling error of a synthetic capture comes from: the interpolation fed
    /// with the analytic model at the texel centres (no pixel footprint), at the capture's
    /// directions, with a camera at every target view, and with a LED at every target light.
    ResampleFloor {
        /// The capture manifest (synthetic: its provenance names the material).
        manifest: PathBuf,
        /// Target angular grid for views and lights.
        #[arg(long, default_value = "ubo151")]
        grid: String,
        /// The angular interpolation method, as for `btf resample`.
        #[command(flatten)]
        method: InterpolationArgs,
    },
    /// Compress a resampled store into a Bonn DFMF file (per-channel truncated SVD).
    Compress {
        /// The resampled store.
        store: PathBuf,
        /// The DFMF file to write (conventionally STATE.btf).
        #[arg(long)]
        out: PathBuf,
        /// Components for Y, U and V (or one count for all).
        #[arg(long, default_value = "50,8,8", conflicts_with = "max_rel_error")]
        components: String,
        /// Instead of fixed counts: the fewest components per channel whose relative
        /// Frobenius error is at most this.
        #[arg(long)]
        max_rel_error: Option<f64>,
        /// randomized (streamed, the default), single-pass (one read, two sketches) or exact
        /// (dense, for small problems).
        #[arg(long, default_value = "randomized")]
        method: String,
        /// Power iterations of the randomized method (one, with 20 extra columns, is within
        /// 1.02x of the optimal error in 3 passes: README, "Compression").
        #[arg(long, default_value_t = 1)]
        power_iterations: usize,
        /// Extra sketch columns of the randomized method.
        #[arg(long, default_value_t = 20)]
        oversampling: usize,
        /// Randomized power iterations in one read each (fused, the default) or two
        /// (separate, re-orthonormalised in between).
        #[arg(long, default_value = "fused")]
        passes: String,
        /// Scalar of the products over the store: f32 (the default; channels whose error f32
        /// cannot resolve are redone in f64) or f64.
        #[arg(long, default_value = "f32")]
        precision: String,
        /// The error check after writing: sampled (over --error-texels texels, 1024 if not
        /// given, with a 95 % confidence interval) or full (every texel).
        #[arg(long, default_value = "sampled")]
        verify: String,
        /// Where the products over the store run: cpu (the default) or gpu (any wgpu
        /// adapter, f32; randomized method only).
        #[arg(long, default_value = "cpu")]
        device: String,
        /// Seed of the random sketch.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// First time one plain read of the store, and report compression time against it.
        #[arg(long)]
        baseline_read: bool,
        /// Compute the errors after compressing over a seeded subset of this many texels
        /// instead of all.
        #[arg(long)]
        error_texels: Option<usize>,
    },
    /// Build a material end to end (what `cargo xtask build-material` runs): per state
    /// synthesize (synthetic configs), resample, compress; then merge, previews, a component
    /// sweep and a report. Cached: a rerun does only what its changed settings need.
    Build {
        /// The material config (configs/materials/NAME.toml).
        config: PathBuf,
        /// Output folder (default out/NAME).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Build only this state's DFMF file (repeatable), for one job per state; a later run
        /// without --state merges the finished ones.
        #[arg(long = "state")]
        states: Vec<String>,
        /// Memory budget of resample and compress, for example 4GiB.
        #[arg(long)]
        memory_budget: Option<String>,
        /// Rerun every stage.
        #[arg(long)]
        force: bool,
        /// Stages run at once (default 2, or 1 on one core); each stage gets the memory
        /// budget.
        #[arg(long)]
        parallel: Option<usize>,
    },
    /// Render a scene (configs/scenes/*.toml) headless to PNG or EXR, with its scripted
    /// strokes, on the GPU (or Mesa's software Vulkan driver) or the CPU reference.
    Render {
        /// The scene.
        scene: PathBuf,
        /// The image to write (.png, tone-mapped with the scene's exposure, or .exr, linear).
        #[arg(long)]
        out: PathBuf,
        /// gpu, cpu (the reference) or auto (the GPU when there is an adapter).
        #[arg(long, default_value = "auto")]
        backend: String,
        /// Leave out the scene's strokes.
        #[arg(long)]
        no_strokes: bool,
        /// Also render on the CPU and print the difference.
        #[arg(long)]
        compare_cpu: bool,
        /// The synthetic material config the material was built from: also render the
        /// analytic model (FRAME-truth.png) and print the relative error against it.
        #[arg(long)]
        truth: Option<PathBuf>,
        /// Write an animated PNG of this many frames of the scene's strokes being painted.
        #[arg(long, conflicts_with_all = ["truth", "compare_cpu", "no_strokes"])]
        animate: Option<u32>,
    },
    /// Open a window on a scene and brush it: left button brushes, right button orbits, the
    /// wheel zooms, arrow keys move the first light; [ ] radius, - = softness, C components,
    /// Z undo, S / O save / load the painted direction texture, Esc quits.
    View {
        /// The scene.
        scene: PathBuf,
        /// Quit after this many frames (scripted runs).
        #[arg(long)]
        frames: Option<u64>,
        /// With --frames: write the last frame as PNG.
        #[arg(long)]
        screenshot: Option<PathBuf>,
    },
    /// Benchmark input: a resampled store of any size with a known spectrum (the optimal
    /// compression error is printed), for compression at UBO2014 and paper scale.
    MakeStore {
        /// Texels, WxH (400x400 is UBO2014's, 900x400 the paper's).
        #[arg(long)]
        resolution: String,
        /// The store to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Merge the fibre states of a material description into one .material file.
    Merge {
        /// The material description (configs/materials/NAME.toml).
        config: PathBuf,
        /// Folder holding STATE.btf for every state without a `dfmf` field.
        #[arg(long)]
        inputs: Option<PathBuf>,
        /// The material to write (conventionally NAME.material).
        #[arg(long)]
        out: PathBuf,
    },
    /// Write the RGB texture of a DFMF file (or one state of a material) at one view and light
    /// (degrees) as EXR.
    Decode {
        /// The DFMF file, or a .material file.
        file: PathBuf,
        /// For a material: the state (the initial one by default).
        #[arg(long)]
        state: Option<String>,
        /// View direction THETA,PHI in degrees.
        #[arg(long, allow_hyphen_values = true)]
        view: String,
        /// Light direction THETA,PHI in degrees.
        #[arg(long, allow_hyphen_values = true)]
        light: String,
        /// Interpolate barycentrically between the file's directions instead of taking the nearest.
        #[arg(long)]
        interpolate: bool,
        /// The EXR image to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Plot two columns of a report CSV as a PNG, one series per value of a third.
    Plot {
        /// The CSV file.
        csv: PathBuf,
        /// Column for x.
        #[arg(long)]
        x: String,
        /// Column for y.
        #[arg(long)]
        y: String,
        /// Column whose values name the series.
        #[arg(long)]
        series: String,
        /// Logarithmic y axis.
        #[arg(long)]
        log_y: bool,
        /// Title.
        #[arg(long, default_value = "")]
        title: String,
        /// The PNG to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Check a UBO2014 (or any DFMF) file and report what it holds; with --out, also write
    /// it as a one-state material the renderer can load.
    ImportUbo {
        /// The .btf file.
        file: PathBuf,
        /// The one-state material to write (NAME.material).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Print a summary of a capture manifest, material config, device file or EXR image.
    Info {
        /// The file.
        file: PathBuf,
    },
    /// Check every image of a capture in one pass: missing, unreadable, wrong size, non-finite.
    Check {
        /// The capture manifest.
        manifest: PathBuf,
    },
    /// Write a PNG contact sheet of a capture (cameras across, a few LEDs down).
    Preview {
        /// The capture manifest.
        manifest: PathBuf,
        /// The PNG to write.
        #[arg(long)]
        out: PathBuf,
        /// Turntable rotation index.
        #[arg(long, default_value_t = 0)]
        rotation: u32,
        /// LED indices, comma separated.
        #[arg(long, value_delimiter = ',', default_values_t = preview::DEFAULT_LEDS)]
        leds: Vec<u32>,
    },
}

fn main() -> std::process::ExitCode {
    // Errors are printed as one chain of causes, never with a backtrace: they are
    // messages for lab staff, not bug reports.
    let start = Instant::now();
    let result = run(Cli::parse());
    if std::env::var_os("BTF_REPORT_USAGE").is_some() {
        // For `btf build`, which runs every stage as a child and reports what each cost.
        println!("{}", usage_line(start));
    }
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    if let Some(jobs) = cli.jobs {
        rayon::ThreadPoolBuilder::new()
            .num_threads(jobs)
            .build_global()?;
    }
    match cli.command {
        Command::Synth {
            config,
            out,
            states,
            turntable_steps,
            noise_relative,
            noise_absolute,
        } => synth(
            &config,
            &out,
            &states,
            SynthOverrides {
                turntable_steps,
                noise_relative,
                noise_absolute,
            },
        ),
        Command::Resample {
            manifest,
            out,
            grid,
            memory_budget,
            skip_missing,
            ignore_height_map,
            method,
            error_texels,
        } => resample(
            &manifest,
            &out,
            &grid,
            &memory_budget,
            skip_missing,
            ignore_height_map,
            method.parse()?,
            error_texels,
        ),
        Command::ResampleFloor {
            manifest,
            grid,
            method,
        } => resample_floor(&manifest, &grid, method.parse()?),
        Command::Compress {
            store,
            out,
            components,
            max_rel_error,
            method,
            power_iterations,
            oversampling,
            passes,
            precision,
            verify,
            device,
            seed,
            baseline_read,
            error_texels,
        } => {
            let components = match max_rel_error {
                Some(e) => btf_dfmf::Components::MaxRelError(e),
                None => btf_dfmf::Components::Fixed(dfmf_cmd::parse_components(&components)?),
            };
            let fused = match passes.as_str() {
                "fused" => true,
                "separate" => false,
                other => bail!("--passes '{other}': expected fused or separate"),
            };
            let method = match method.as_str() {
                "randomized" => btf_dfmf::Method::Randomized {
                    power_iterations,
                    oversampling,
                    fused,
                },
                "single-pass" => btf_dfmf::Method::SinglePass,
                "exact" => btf_dfmf::Method::Exact,
                other => bail!("--method '{other}': expected randomized, single-pass or exact"),
            };
            let precision = match precision.as_str() {
                "f32" => btf_dfmf::Precision::F32,
                "f64" => btf_dfmf::Precision::F64,
                other => bail!("--precision '{other}': expected f32 or f64"),
            };
            let error_texels = match verify.as_str() {
                "sampled" => Some(error_texels.unwrap_or(dfmf_cmd::VERIFY_TEXELS)),
                "full" if error_texels.is_some() => {
                    bail!("--verify full checks every texel: leave out --error-texels")
                }
                "full" => None,
                other => bail!("--verify '{other}': expected sampled or full"),
            };
            let gpu = match device.as_str() {
                "cpu" => false,
                "gpu" => true,
                other => bail!("--device '{other}': expected cpu or gpu"),
            };
            dfmf_cmd::compress(&dfmf_cmd::CompressArgs {
                input: &store,
                out: &out,
                components,
                method,
                precision,
                gpu,
                seed,
                baseline_read,
                error_texels,
            })
        }
        Command::Build {
            config,
            out,
            states,
            memory_budget,
            force,
            parallel,
        } => {
            let out = match out {
                Some(o) => o,
                None => {
                    let d = btf_merge::MaterialDescription::load(&config)?;
                    PathBuf::from("out").join(d.name)
                }
            };
            build::build(&build::BuildArgs {
                config: &config,
                out: &out,
                states: &states,
                memory_budget: memory_budget.as_deref(),
                force,
                jobs: cli.jobs,
                parallel,
            })
        }
        Command::Render {
            scene,
            out,
            backend,
            no_strokes,
            compare_cpu,
            truth,
            animate,
        } => render_cmd::render(&render_cmd::RenderArgs {
            animate,
            truth: truth.as_deref(),
            scene: &scene,
            out: &out,
            backend: render_cmd::parse_backend(&backend)?,
            no_strokes,
            compare_cpu,
        }),
        Command::View {
            scene,
            frames,
            screenshot,
        } => {
            let exposure = btf_render::scene::Scene::load(&scene)?.scene.exposure;
            let last = btf_render::viewer::run(btf_render::viewer::ViewerOptions {
                scene,
                frames,
                screenshot: screenshot.clone(),
            })?;
            if let (Some(path), Some(img)) = (screenshot, last) {
                preview::write_png_exposed(
                    &img.pixels,
                    img.width as usize,
                    img.height as usize,
                    exposure,
                    &path,
                )?;
                println!("wrote {}", path.display());
            }
            Ok(())
        }
        Command::MakeStore { resolution, out } => {
            let (w, h) = resolution
                .split_once('x')
                .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
                .filter(|&(w, h): &(u32, u32)| w > 0 && h > 0)
                .with_context(|| {
                    format!("--resolution '{resolution}': expected WxH, e.g. 400x400")
                })?;
            make_store::make_store(&out, [w, h])
        }
        Command::Merge {
            config,
            inputs,
            out,
        } => merge_cmd::merge(&config, inputs.as_deref(), &out),
        Command::Decode {
            file,
            state,
            view,
            light,
            interpolate,
            out,
        } => {
            let view = dfmf_cmd::parse_direction(&view, "--view")?;
            let light = dfmf_cmd::parse_direction(&light, "--light")?;
            dfmf_cmd::decode(&file, state.as_deref(), view, light, interpolate, &out)
        }
        Command::ImportUbo { file, out } => {
            dfmf_cmd::info(&file, true)?;
            match out {
                Some(out) => merge_cmd::import_ubo(&file, &out),
                None => Ok(()),
            }
        }
        Command::Plot {
            csv,
            x,
            y,
            series,
            log_y,
            title,
            out,
        } => {
            plot::plot_csv(&csv, &x, &y, &series, log_y, &title, &out)?;
            println!("plot: {}", out.display());
            Ok(())
        }
        Command::Info { file } => info(&file),
        Command::Check { manifest } => check(&manifest),
        Command::Preview {
            manifest,
            out,
            rotation,
            leds,
        } => {
            let m = Manifest::load(&manifest)?;
            if rotation as usize >= m.n_rotations() {
                bail!(
                    "--rotation {rotation}: the capture has {} rotations",
                    m.n_rotations()
                );
            }
            preview::contact_sheet(&m, rotation, &leds, &out)?;
            println!("preview: {}", out.display());
            Ok(())
        }
    }
}

fn progress(len: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    bar.set_message(what.to_owned());
    bar
}

/// Command-line overrides of a material config's capture settings.
struct SynthOverrides {
    turntable_steps: Option<u32>,
    noise_relative: Option<f64>,
    noise_absolute: Option<f64>,
}

fn synth(config_path: &Path, out: &Path, states: &[String], o: SynthOverrides) -> Result<()> {
    let text = std::fs::read_to_string(config_path)
        .with_context(|| format!("cannot read '{}'", config_path.display()))?;
    let mut config = MaterialConfig::parse(&text, config_path)?;
    let capture = &mut config.synthetic.capture;
    if let Some(n) = o.turntable_steps {
        if n == 0 {
            bail!("--turntable-steps must be at least 1");
        }
        capture.turntable_steps = Some(n);
    }
    if let Some(x) = o.noise_relative {
        capture.sensor.noise_relative = x;
    }
    if let Some(x) = o.noise_absolute {
        capture.sensor.noise_absolute = x;
    }
    // The copy next to the capture is what its truth is evaluated from: it must say what
    // was actually synthesized, overrides included.
    let text = toml::to_string(&config).context("config serializes")?;
    let config = MaterialConfig::parse(&text, config_path)?;
    let plan = Plan::new(&config, config_path)?;
    let n_states = plan.select_states(states)?.len();
    let total = n_states * plan.images_per_state();
    println!(
        "synthesizing '{}': {n_states} states x {} rotations x {} cameras x {} LEDs = {total} images of {}x{}",
        config.name,
        plan.angles_deg.len(),
        plan.device.cameras.len(),
        plan.device.leds.len(),
        config.synthetic.capture.image_size[0],
        config.synthetic.capture.image_size[1],
    );
    let bar = progress(total, "synth");
    let start = Instant::now();
    let summary = plan.synthesize(out, states, &text, || bar.inc(1))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    println!(
        "wrote {} images ({:.1} MB) in {secs:.1} s ({:.0} images/s)",
        summary.n_images,
        summary.image_bytes as f64 / 1e6,
        summary.n_images as f64 / secs
    );
    for m in &summary.manifests {
        println!("  manifest: {}", m.display());
    }
    if let Some(mb) = peak_rss_mb() {
        println!("peak RSS {mb:.0} MiB");
    }
    Ok(())
}

fn info(file: &Path) -> Result<()> {
    let ext = file.extension().and_then(|e| e.to_str()).unwrap_or("");
    match ext {
        "exr" => {
            let image = read_rgb(file)?;
            let values: Vec<f32> = image.pixels.iter().flatten().copied().collect();
            let finite: Vec<f32> = values.iter().copied().filter(|v| v.is_finite()).collect();
            let min = finite.iter().copied().fold(f32::INFINITY, f32::min);
            let max = finite.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            println!("EXR image '{}'", file.display());
            println!("  size:        {} x {}", image.width, image.height);
            println!("  range:       {min} .. {max}");
            println!("  non-finite:  {}", values.len() - finite.len());
        }
        "toml" => {
            let text = std::fs::read_to_string(file)
                .with_context(|| format!("cannot read '{}'", file.display()))?;
            let table: toml::Table = text
                .parse()
                .with_context(|| format!("'{}' is not valid TOML", file.display()))?;
            if table.contains_key("format_version") {
                print_manifest(&Manifest::load(file)?);
            } else if table.contains_key("synthetic") || table.contains_key("states") {
                let d = btf_merge::MaterialDescription::parse(&text, file)?;
                println!(
                    "material description '{}': dominant direction {}, symmetry {}",
                    d.name,
                    d.dominant_direction_deg
                        .map_or("none".into(), |x| format!("{x} deg")),
                    d.symmetry().name()
                );
                if table.contains_key("synthetic") {
                    print_config(&MaterialConfig::parse(&text, file)?);
                } else {
                    for st in &d.states {
                        println!(
                            "  state '{}': {:?}, brush angle {} deg",
                            st.name, st.kind, st.brush_angle_deg
                        );
                    }
                }
            } else if table.contains_key("cameras") {
                let d = btf_capture::manifest::load_device(file)?;
                println!(
                    "device '{}': {} cameras, {} LEDs, turntable {} steps",
                    d.name,
                    d.cameras.len(),
                    d.leds.len(),
                    d.turntable.steps
                );
            } else {
                bail!(
                    "'{}' is neither a capture manifest (format_version), a material config ([synthetic]) nor a device file (cameras)",
                    file.display()
                );
            }
        }
        "btf" => dfmf_cmd::info(file, false)?,
        "material" => merge_cmd::info(file)?,
        "resampled" => {
            let store = btf_resample::StoreReader::open(file)?;
            let h = store.header();
            let c = &h.coverage;
            println!("resampled store '{}', state '{}'", file.display(), h.state);
            println!(
                "  grid:        {} ({} directions for views and lights)",
                h.grid,
                h.n_dirs()
            );
            println!(
                "  texels:      {} x {} ({} x {} mm)",
                h.resolution[0], h.resolution[1], h.size_mm[0], h.size_mm[1]
            );
            println!(
                "  values:      colour model {}, {}, {} per texel",
                h.colour_model,
                h.value_type,
                h.values_per_texel()
            );
            println!(
                "  targets:     {} measured, {} partial, {} nearest-filled, {} empty",
                c.measured, c.partial, c.filled_nearest, c.empty
            );
            println!(
                "  samples:     {} ({} non-finite, {} saturated, {} outside, {} edge, {} skipped)",
                c.samples,
                c.masked_non_finite,
                c.masked_saturated,
                c.masked_outside,
                c.masked_edge,
                c.masked_skipped
            );
            for (k, v) in &h.provenance {
                println!("  {k}: {v}");
            }
        }
        _ => bail!(
            "'{}': expected a .toml manifest or config, an .exr image or a .resampled store",
            file.display()
        ),
    }
    Ok(())
}

fn print_manifest(m: &Manifest) {
    println!("capture manifest, state '{}'", m.state);
    if !m.description.is_empty() {
        println!("  {}", m.description);
    }
    println!("  device:      '{}' ({:?})", m.device.name, m.device_source);
    println!("  cameras:     {}", m.device.cameras.len());
    println!("  LEDs:        {}", m.device.leds.len());
    println!(
        "  rotations:   {} ({:?} deg)",
        m.n_rotations(),
        m.turntable_angles_deg
    );
    println!("  images:      {}", m.n_images());
    let sizes: std::collections::BTreeSet<[u32; 2]> =
        m.device.cameras.iter().map(|c| c.image_size).collect();
    println!("  image sizes: {sizes:?}");
    println!(
        "  sample:      {} x {} mm, {} x {} texels",
        m.sample.size_mm[0], m.sample.size_mm[1], m.sample.resolution[0], m.sample.resolution[1]
    );
    if let Some(s) = m.sensor.saturation {
        println!("  saturation:  {s}");
    }
    if let Some(h) = &m.height_map {
        println!("  height map:  {}", h.describe());
    }
    for (k, v) in &m.provenance {
        println!("  {k}: {v}");
    }
}

fn print_config(c: &MaterialConfig) {
    let s = &c.synthetic;
    println!("material config '{}' (synthetic)", c.name);
    if !c.description.is_empty() {
        println!("  {}", c.description);
    }
    for st in &s.states {
        println!(
            "  state '{}': {:?}, brush angle {} deg, lean {} deg",
            st.name, st.kind, st.brush_angle_deg, st.lean_deg
        );
    }
    println!(
        "  sample: {:?} mm, {:?} texels",
        s.sample.size_mm, s.sample.resolution
    );
    println!(
        "  capture: device '{}', {} steps, images {:?}, {}x{} supersampling",
        s.capture.device,
        s.capture
            .turntable_steps
            .map_or("device default".into(), |n| n.to_string()),
        s.capture.image_size,
        s.capture.supersampling,
        s.capture.supersampling
    );
}

fn check(manifest_path: &Path) -> Result<()> {
    let manifest = Manifest::load(manifest_path)?;
    let bar = progress(manifest.n_images(), "check");
    let report = validate_images(&manifest, || bar.inc(1));
    bar.finish_and_clear();
    print!("{report}");
    if !report.is_usable() {
        bail!(
            "capture '{}' has missing, unreadable or wrongly sized images",
            manifest_path.display()
        );
    }
    Ok(())
}

/// Peak resident memory of this process in MB, where the OS tells (Linux).
/// `usage: wall_seconds=.. cpu_seconds=.. peak_rss_mb=..` of this process. CPU time is
/// utime + stime from /proc/self/stat, in USER_HZ ticks, which Linux fixes at 100 for /proc.
fn usage_line(start: Instant) -> String {
    let cpu = std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|stat| {
            // Fields after the command name (which may hold spaces) in parentheses.
            let rest = stat.rsplit_once(')')?.1;
            let f: Vec<&str> = rest.split_whitespace().collect();
            let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
            Some(ticks / 100.0)
        })
        .unwrap_or(f64::NAN);
    format!(
        "usage: wall_seconds={:.3} cpu_seconds={cpu:.2} peak_rss_mb={:.1}",
        start.elapsed().as_secs_f64(),
        peak_rss_mb().unwrap_or(f64::NAN)
    )
}

fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Parses a size such as `4GiB`, `512MiB`, `64KiB`, `2GB` or a plain number of bytes.
fn parse_size(text: &str) -> Result<u64> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let number: f64 = number
        .parse()
        .with_context(|| format!("--memory-budget '{text}': expected a size like 4GiB"))?;
    let scale = match unit.trim() {
        "" | "B" => 1.0,
        "KiB" => 1024.0,
        "MiB" => 1024.0 * 1024.0,
        "GiB" => 1024.0 * 1024.0 * 1024.0,
        "KB" | "kB" => 1e3,
        "MB" => 1e6,
        "GB" => 1e9,
        other => bail!(
            "--memory-budget '{text}': unknown unit '{other}', expected B, KiB, MiB, GiB, KB, MB or GB"
        ),
    };
    Ok((number * scale) as u64)
}

fn resample_floor(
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
    for (what, prefix, variant) in [
        (
            "at the capture's directions",
            "floor_capture",
            truth::FloorVariant::Capture,
        ),
        (
            "with a camera at every target view (LED spacing alone)",
            "floor_led_spacing",
            truth::FloorVariant::CameraAtEveryView,
        ),
        (
            "with a LED at every target light (view spacing alone)",
            "floor_view_spacing",
            truth::FloorVariant::LedAtEveryLight,
        ),
    ] {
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
struct InterpolationArgs {
    /// View blending: `aligned` (half-vector aligned, the default) or `separable`
    /// (measured views blended at the target light, the first release's scheme).
    #[arg(long, default_value = "aligned")]
    interpolation: String,
    /// Blend the reciprocal estimate in (`on`, the default) or not (`off`, for a
    /// material that is not reciprocal); `on` also prints the reciprocity residual.
    #[arg(long, default_value = "on")]
    reciprocity: String,
    /// The quantity blended: `fr` (rho / cos theta_light, the default), `rho`, `log`
    /// (ln(f_r + 1e-5)) or `model11` (colour model 11 channels of f_r).
    #[arg(long, default_value = "fr")]
    quantity: String,
}

impl InterpolationArgs {
    fn parse(&self) -> Result<btf_resample::Interpolation> {
        parse_interpolation(&self.interpolation, &self.reciprocity, &self.quantity)
    }
}

/// The resampling method from the `--interpolation`, `--reciprocity` and `--quantity` flags.
fn parse_interpolation(
    view_blend: &str,
    reciprocity: &str,
    quantity: &str,
) -> Result<btf_resample::Interpolation> {
    let names = |all: &[&str]| all.join(", ");
    let method = btf_resample::Interpolation {
        view_blend: btf_resample::ViewBlend::parse(view_blend).with_context(|| {
            format!(
                "--interpolation '{view_blend}': expected one of {}",
                names(&btf_resample::ViewBlend::ALL.map(|v| v.name()))
            )
        })?,
        reciprocity: match reciprocity {
            "on" => true,
            "off" => false,
            other => bail!("--reciprocity '{other}': expected on or off"),
        },
        quantity: btf_resample::Quantity::parse(quantity).with_context(|| {
            format!(
                "--quantity '{quantity}': expected one of {}",
                names(&btf_resample::Quantity::ALL.map(|v| v.name()))
            )
        })?,
    };
    method
        .check()
        .map_err(|e| anyhow::anyhow!("--interpolation {view_blend} --quantity {quantity}: {e}"))?;
    Ok(method)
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

fn resample(
    manifest_path: &Path,
    out: &Path,
    grid: &str,
    budget: &str,
    skip_missing: bool,
    ignore_height_map: bool,
    interpolation: btf_resample::Interpolation,
    error_texels: Option<usize>,
) -> Result<()> {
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
        memory_budget: parse_size(budget)?,
        skip_missing,
        interpolation,
        ignore_height_map,
    };
    let n_texels = manifest.sample.resolution[0] as u64 * manifest.sample.resolution[1] as u64;
    let (_, passes) = btf_resample::plan_tiles(&manifest, &opts)?;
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
    let report = btf_resample::resample(&manifest, out, &opts, &on_image, &|| {})?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let c = &report.header.coverage;
    let pct = |x: u64, of: u64| 100.0 * x as f64 / of.max(1) as f64;
    println!(
        "resampled '{}' ({} texels, grid {} x {}) into {}",
        manifest.state,
        n_texels,
        report.header.n_dirs(),
        report.header.n_dirs(),
        out.display()
    );
    println!(
        "  {} passes of {} texels, {} images read in {secs:.2} s: {:.0} images/s, {:.3e} texel-samples/s",
        report.passes,
        report.tile_texels,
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
            if ignore_height_map {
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
    println!("  interpolation: {}", interpolation.describe());
    for s in &report.skipped {
        println!("  skipped: {}", s.display());
    }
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
    let rss = peak_rss_mb();
    if let Some(mb) = rss {
        println!(
            "  peak RSS {mb:.0} MiB (budget {:.0} MiB, planned {:.0} MiB with headroom for the process)",
            opts.memory_budget as f64 / 1048576.0,
            report.planned_bytes as f64 / 1048576.0
        );
    }
    let mut bench = format!(
        "bench: state={} images={} seconds={secs:.3} images_per_s={:.1} texel_samples_per_s={:.4e} peak_rss_mb={:.1} passes={} masked_occluded={}",
        manifest.state,
        report.images_read,
        report.images_read as f64 / secs,
        c.samples as f64 / secs,
        rss.unwrap_or(f64::NAN),
        report.passes,
        c.masked_occluded
    );
    bench += &reciprocity_fields;
    if truth::is_synthetic(&manifest) {
        let store = btf_resample::StoreReader::open(out)?;
        let grid = store.header().angular_grid()?;
        let truth = truth::truth_rgb(&manifest, &grid)?;
        let e = truth::rel_error(
            &grid,
            manifest.sample.resolution,
            &*truth::store_rgb(&store),
            &*truth,
            error_texels,
        )?;
        bench += &e.report("against the analytic truth", "rel_rmse");
    }
    println!("{bench}");
    Ok(())
}
