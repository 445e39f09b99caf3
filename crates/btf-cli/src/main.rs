//! The `btf` binary: one subcommand per pipeline stage, for lab staff and for scripts
//! (`cargo xtask` drives the pipeline through it). It ties the library crates together and
//! holds no stage logic of its own: parse arguments, call a library, show progress, print.

use anyhow::{Result, bail};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Instant;

use btf_build as build;
use btf_build::{plot, signals};
use btf_eval::truth;
use btf_web as web_cmd;
mod compress_cmd;
mod info_cmd;
mod make_store;
mod merge_cmd;
mod preview;
mod recolour_cmd;
mod render_cmd;
mod resample_cmd;
mod synth_cmd;

use info_cmd::{check, info};
use resample_cmd::{InterpolationArgs, resample_floor};
use synth_cmd::{SynthOverrides, synth};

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
    Resample(resample_cmd::ResampleCli),
    /// Where the resampling error of a synthetic capture comes from: the interpolation fed
    /// with the analytic model at the texel centres (no pixel footprint), at the capture's
    /// directions, with a camera at every target view, and with a LED at every target light.
    ResampleFloor {
        /// The capture manifest (synthetic: its provenance names the material).
        manifest: PathBuf,
        /// Target angular grid for views and lights.
        #[arg(long, default_value_t = btf_core::grid::GridName::default())]
        grid: btf_core::grid::GridName,
        /// The angular interpolation method, as for `btf resample`.
        #[command(flatten)]
        method: InterpolationArgs,
    },
    /// Compress a resampled store into a Bonn DFMF file (per-channel truncated SVD).
    Compress(compress_cmd::CompressCli),
    /// Measure a material's dye colour, or write it recoloured: the dye-carrying part of
    /// every texel's reflectance changed, the white sheen and the measured detail kept.
    Recolour(recolour_cmd::RecolourCli),
    /// Write a synthetic material config dyed another colour (every albedo scaled per
    /// channel): the reference `btf recolour-check` compares a recolour with.
    Redye(recolour_cmd::RedyeCli),
    /// How close a recoloured material comes to the same pile re-dyed: errors against the
    /// re-dyed capture's truth of the recolour, of the re-dyed material itself, of a naive
    /// recolour and of the Kubelka-Munk response (`cargo xtask bench recolour`).
    RecolourCheck(recolour_cmd::RecolourCheckCli),
    /// Build a material end to end (what `cargo xtask build-material` runs): per state
    /// synthesize (synthetic configs), resample, compress; then merge, previews, a component
    /// sweep and a report. Cached: a rerun does only what its changed settings need.
    Build(BuildCli),
    /// Render a scene (configs/scenes/*.toml) headless to PNG or EXR, with its scripted
    /// strokes, on the GPU (or Mesa's software Vulkan driver) or the CPU reference.
    /// How continuous a brushed render of a scene is (`btf render --continuity` on two
    /// images already rendered, by this version or another renderer): steps of log luminance
    /// in the brushed region of BRUSHED against UNBRUSHED's, the brushed region from the
    /// scene's strokes as this version paints them.
    Continuity {
        /// The scene both images render.
        scene: PathBuf,
        /// The brushed frame (linear EXR, the scene's resolution).
        #[arg(long)]
        brushed: PathBuf,
        /// The same frame unbrushed (`btf render --no-strokes`).
        #[arg(long)]
        unbrushed: PathBuf,
    },
    Render {
        /// The scene.
        scene: PathBuf,
        /// The image to write (.png, tone-mapped with the scene's exposure, or .exr, linear).
        #[arg(long)]
        out: PathBuf,
        /// gpu, cpu (the reference) or auto (the GPU when there is an adapter).
        #[arg(long, default_value_t = btf_render::Backend::default())]
        backend: btf_render::Backend,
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
        /// Also render the scene unbrushed and print how continuous the brushed frame is:
        /// steps of log luminance between neighbouring pixels in the brushed region against
        /// the unbrushed frame's (99.9th percentile and largest; 1 is as smooth as the
        /// material's own texture).
        #[arg(long, conflicts_with = "no_strokes")]
        continuity: bool,
        /// Write an animated PNG of this many frames of the scene's strokes being painted.
        #[arg(long, conflicts_with_all = ["truth", "compare_cpu", "no_strokes", "continuity"])]
        animate: Option<u32>,
    },
    /// Open a window on a scene and brush it: left button brushes, right button orbits, the
    /// wheel zooms, arrow keys move the first light; [ ] radius, - = softness, C components, P dye presets,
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
    /// Serve the browser viewer (web/: WebGPU, the renderer's own shader) with a material
    /// and a scene on 127.0.0.1, or write it out as a static site (--out).
    Web {
        /// The material to show.
        material: PathBuf,
        /// The scene (camera, lights, mesh, strokes); configs/scenes/velvet-plane.toml
        /// (embedded) by default.
        #[arg(long)]
        scene: Option<PathBuf>,
        /// Address to listen on. On loopback (the default) only requests for a loopback
        /// host are answered; any other address serves anyone who can reach it, with no
        /// authentication (a warning says so).
        #[arg(long, default_value = "127.0.0.1")]
        bind: String,
        /// Port (0: any free one, printed).
        #[arg(long, default_value_t = 8080)]
        port: u16,
        /// Write the page, the scene and the material into this folder instead of serving.
        #[arg(long)]
        out: Option<PathBuf>,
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

/// `btf ... | head`: once the reader of the output is gone, printing fails with a broken
/// pipe, on which std's `println!` panics. That is the end of the output the reader wanted,
/// not a bug: the process ends quietly as the default SIGPIPE action would end it
/// (128 + 13), its unfinished files removed first. Every other panic goes to the default
/// hook. (Resetting SIGPIPE to its default action instead would also end `btf web` when a
/// browser closes a connection mid-write.)
fn quiet_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or_default();
        let printing = message.starts_with("failed printing to stdout")
            || message.starts_with("failed printing to stderr");
        // std's message ends with the OS error: "Broken pipe (os error 32)".
        let epipe = std::io::Error::from_raw_os_error(rustix::io::Errno::PIPE.raw_os_error());
        if printing && message.ends_with(&epipe.to_string()) {
            btf_core::io::abandon_live_temporaries();
            std::process::exit(128 + 13);
        }
        default(info);
    }));
}

fn main() -> std::process::ExitCode {
    // Errors are printed as one chain of causes, never with a backtrace: they are
    // messages for lab staff, not bug reports.
    let start = Instant::now();
    signals::install();
    signals::die_with_build();
    quiet_on_broken_pipe();
    let result = run(Cli::parse());
    if signals::stopping() {
        // The signal handler ends the process (with 128 + the signal) once it has cleaned
        // up; what the interrupted work returned is not the story.
        loop {
            std::thread::park();
        }
    }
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
        Command::Resample(args) => args.run(),
        Command::ResampleFloor {
            manifest,
            grid,
            method,
        } => resample_floor(&manifest, grid.name(), method.parse()?),
        Command::Compress(args) => args.run(),
        Command::Recolour(args) => args.run(),
        Command::Redye(args) => args.run(),
        Command::RecolourCheck(args) => args.run(),
        Command::Build(b) => b.run(cli.jobs),
        Command::Continuity {
            scene,
            brushed,
            unbrushed,
        } => render_cmd::continuity_of(&scene, &brushed, &unbrushed),
        Command::Render {
            scene,
            out,
            backend,
            no_strokes,
            compare_cpu,
            truth,
            continuity,
            animate,
        } => render_cmd::render(&render_cmd::RenderArgs {
            animate,
            continuity,
            truth: truth.as_deref(),
            scene: &scene,
            out: &out,
            backend,
            no_strokes,
            compare_cpu,
        }),
        Command::View {
            scene,
            frames,
            screenshot,
        } => view(scene, frames, screenshot),
        Command::Web {
            material,
            scene,
            bind,
            port,
            out,
        } => web_cmd::web(&web_cmd::WebArgs {
            material: &material,
            scene: scene.as_deref(),
            bind: &bind,
            port,
            out: out.as_deref(),
        }),
        Command::MakeStore { resolution, out } => make_store::make_store_cmd(&resolution, &out),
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
            let view = compress_cmd::parse_direction(&view, "--view")?;
            let light = compress_cmd::parse_direction(&light, "--light")?;
            compress_cmd::decode(&file, state.as_deref(), view, light, interpolate, &out)
        }
        Command::ImportUbo { file, out } => {
            compress_cmd::info(&file, true)?;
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
        } => preview_sheet(&manifest, &out, rotation, &leds),
    }
}

/// `btf view`: the window, and the last frame as a PNG where asked.
fn view(scene: PathBuf, frames: Option<u64>, screenshot: Option<PathBuf>) -> Result<()> {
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

/// `btf preview`: a contact sheet of one rotation's images.
fn preview_sheet(
    manifest: &std::path::Path,
    out: &std::path::Path,
    rotation: u32,
    leds: &[u32],
) -> Result<()> {
    let m = btf_capture::Manifest::load(manifest)?;
    if rotation as usize >= m.n_rotations() {
        bail!(
            "--rotation {rotation}: the capture has {} rotations",
            m.n_rotations()
        );
    }
    preview::contact_sheet(&m, rotation, leds, out)?;
    println!("preview: {}", out.display());
    Ok(())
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

/// Peak resident memory of this process in MB, where the OS tells (Linux).
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Parsed `--texel-rows START..END` (texel rows, end exclusive).
pub(crate) fn parse_rows(text: &str) -> Result<[u32; 2]> {
    let parsed = text
        .split_once("..")
        .and_then(|(a, b)| Some([a.trim().parse().ok()?, b.trim().parse().ok()?]));
    match parsed {
        Some([a, b]) if a < b => Ok([a, b]),
        _ => {
            bail!(
                "--texel-rows '{text}': expected texel rows START..END with START < END, like 0..128"
            )
        }
    }
}

/// `btf build`'s arguments.
#[derive(clap::Args)]
struct BuildCli {
    /// The material config (configs/materials/NAME.toml).
    config: PathBuf,
    /// Output folder (default out/NAME).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Build only this state's DFMF file (repeatable), for one job per state; a later run
    /// without --state merges the finished ones.
    #[arg(long = "state")]
    states: Vec<String>,
    /// With one --state: resample only these texel rows START..END of it (a partial
    /// store; one job per band); a later run without --texel-rows finds every band and
    /// compresses them together.
    /// (`--texels`, the old name, still works.)
    #[arg(long, value_name = "START..END", requires = "states", alias = "texels")]
    texel_rows: Option<String>,
    /// Memory budget of resample and compress, for example 4GiB.
    #[arg(long)]
    memory_budget: Option<String>,
    /// Rerun every stage.
    #[arg(long)]
    force: bool,
    /// Stages run at once (default 2, or 1 on one core); each stage gets the memory
    /// budget.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    parallel: Option<u32>,
    /// Run only the stages of these kinds (synth, resample, compress, merge, preview,
    /// sweep; comma-separated): every other stage of the plan must be up to date. What
    /// each cluster job runs (`--slurm`).
    #[arg(long, value_delimiter = ',')]
    stages: Option<Vec<String>>,
    /// Resampling's scratch folder for the bucket file, instead of the config's
    /// `scratch` (it changes no output: nothing reruns for it).
    #[arg(long)]
    scratch: Option<PathBuf>,
    /// Write SLURM job scripts for the whole material into OUT/slurm/ (synthesis per
    /// state, one array over every state's bands of texel rows, a compression per state,
    /// a final merge with previews and report) and print the sbatch commands.
    #[arg(long, conflicts_with_all = ["states", "texel_rows", "stages"])]
    slurm: bool,
    /// With --slurm: bands of texel rows per state (default: from the plan, the fewest
    /// bands whose jobs each read the images once within the memory budget).
    #[arg(long, requires = "slurm", value_parser = clap::value_parser!(u32).range(1..))]
    bands: Option<u32>,
    /// With --slurm: sbatch options for every job, for example "--partition=lab
    /// --account=velvet --time=4:00:00" (separated by spaces; written as #SBATCH lines).
    #[arg(
        long,
        requires = "slurm",
        allow_hyphen_values = true,
        default_value = ""
    )]
    sbatch_args: String,
    /// With --slurm: submit the jobs (sbatch, with afterok dependencies) that are not up
    /// to date, and print their ids and the squeue line to watch them.
    #[arg(long, requires = "slurm")]
    submit: bool,
}

impl BuildCli {
    fn run(self, jobs: Option<usize>) -> Result<()> {
        let BuildCli {
            config,
            out,
            states,
            texel_rows,
            memory_budget,
            force,
            parallel,
            stages,
            scratch,
            slurm,
            bands,
            sbatch_args,
            submit,
        } = self;
        let out = match out {
            Some(o) => o,
            None => {
                let d = btf_merge::MaterialDescription::load(&config)?;
                PathBuf::from("out").join(d.name)
            }
        };
        let args = build::BuildArgs {
            config: &config,
            out: &out,
            states: &states,
            texel_rows: texel_rows.as_deref().map(parse_rows).transpose()?,
            memory_budget: memory_budget.as_deref(),
            force,
            jobs,
            parallel: parallel.map(|p| p as usize),
            only: stages.as_deref(),
            scratch: scratch.as_deref(),
            cluster_bands: None,
        };
        if slurm {
            build::slurm::slurm(
                &args,
                &build::slurm::SlurmArgs {
                    bands,
                    sbatch_args: &sbatch_args,
                    submit,
                },
            )
        } else {
            build::build(&args)
        }
    }
}
