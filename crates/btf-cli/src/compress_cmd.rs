//! `btf compress`, `btf decode`, `btf import-ubo` and `btf info` on DFMF files: the glue
//! between the resampled store, the compressor (btf-compress) and the DFMF format (btf-core).

use crate::truth;
use anyhow::{Context, Result, bail};
use btf_compress::{ColumnSource, Components, Method, Precision, Settings, Verify};
use btf_core::dfmf::{Blend, Channel, Dfmf, Scalar};
use btf_core::dir::Spherical;
use btf_resample::StoreSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The store as the compressor's column source: texels are columns, and the store's
/// texel-major layout (channel, then angle) is exactly the layout the compressor asks for.
struct StoreColumns<'a>(&'a StoreSet);

impl ColumnSource for StoreColumns<'_> {
    fn n_rows(&self) -> usize {
        self.0.header().n_angles()
    }
    fn n_cols(&self) -> usize {
        self.0.header().n_texels()
    }
    fn read_columns(&self, first: usize, out: &mut [f32]) -> Result<(), String> {
        self.0.read_texels(first, out).map_err(|e| e.to_string())
    }
}

/// Texels the check after compressing decodes by default (`--verify sampled`): enough for a
/// 95 % interval a few per cent wide on the default material, and a fixed cost whatever the
/// sample's size (a 400 x 400 state decoded in full takes longer than its compression).
pub const VERIFY_TEXELS: usize = 1024;

/// `btf compress`'s arguments (see `btf compress --help`).
#[derive(clap::Args)]
pub(crate) struct CompressCli {
    /// The resampled store, or every band of one state (partial stores written with
    /// `btf resample --texel-rows`), compressed as one matrix.
    #[arg(required = true, num_args = 1..)]
    stores: Vec<PathBuf>,
    /// The DFMF file to write (conventionally STATE.btf).
    #[arg(long)]
    out: PathBuf,
    /// Components for Y, U and V (or one count for all).
    #[arg(long, default_value_t = btf_compress::ComponentCounts::default(), conflicts_with = "max_rel_error")]
    components: btf_compress::ComponentCounts,
    /// Instead of fixed counts: the fewest components per channel whose relative
    /// Frobenius error is at most this.
    #[arg(long)]
    max_rel_error: Option<f64>,
    /// randomized (streamed, the default), single-pass (one read, two sketches) or exact
    /// (dense, for small problems).
    #[arg(long, default_value_t = btf_compress::MethodName::default())]
    method: btf_compress::MethodName,
    /// Power iterations of the randomized method (one, with 20 extra columns, reaches
    /// 1.013x the optimal error in 3 passes: docs/benchmarks.md, "Compression: error against run time").
    #[arg(long, default_value_t = btf_compress::DEFAULT_POWER_ITERATIONS)]
    power_iterations: usize,
    /// Extra sketch columns of the randomized method.
    #[arg(long, default_value_t = btf_compress::DEFAULT_OVERSAMPLING)]
    oversampling: usize,
    /// Randomized power iterations in one read each (fused, the default) or two
    /// (separate, re-orthonormalised in between).
    #[arg(long, default_value_t = btf_compress::Passes::default())]
    passes: btf_compress::Passes,
    /// Scalar of the products over the store: f32 (the default; channels whose error f32
    /// cannot resolve are redone in f64) or f64.
    #[arg(long, default_value_t = Precision::default())]
    precision: Precision,
    /// The error check after writing: sampled (over --error-texels texels, 1024 if not
    /// given, with a 95 % confidence interval) or full (every texel).
    #[arg(long, default_value_t = btf_compress::Verify::default())]
    verify: btf_compress::Verify,
    /// Where the products over the store run: cpu (the default) or gpu (any wgpu
    /// adapter, f32; randomized method only).
    #[arg(long, default_value_t = btf_compress::Device::default())]
    device: btf_compress::Device,
    /// Seed of the random sketch.
    #[arg(long, default_value_t = btf_compress::DEFAULT_SEED)]
    seed: u64,
    /// First time one plain read of the store, and report compression time against it.
    #[arg(long)]
    baseline_read: bool,
    /// Compute the errors after compressing over a seeded subset of this many texels
    /// instead of all.
    #[arg(long)]
    error_texels: Option<usize>,
}

impl CompressCli {
    /// Checks the arguments and compresses.
    pub(crate) fn run(self) -> Result<()> {
        let components = match self.max_rel_error {
            Some(e) => Components::MaxRelError(e),
            None => Components::Fixed(self.components.0),
        };
        let method = self
            .method
            .method(self.power_iterations, self.oversampling, self.passes);
        let error_texels = match self.verify {
            Verify::Sampled => Some(self.error_texels.unwrap_or(VERIFY_TEXELS)),
            Verify::Full if self.error_texels.is_some() => {
                bail!("--verify full checks every texel: leave out --error-texels")
            }
            Verify::Full => None,
        };
        let gpu = self.device == btf_compress::Device::Gpu;
        compress(&CompressArgs {
            inputs: &self.stores,
            out: &self.out,
            components,
            method,
            precision: self.precision,
            gpu,
            seed: self.seed,
            baseline_read: self.baseline_read,
            error_texels,
        })
    }
}

/// Options of `btf compress`.
pub struct CompressArgs<'a> {
    /// The resampled store, or every band of one state.
    pub inputs: &'a [std::path::PathBuf],
    /// The DFMF file to write.
    pub out: &'a Path,
    /// Fixed components per channel, or an error target.
    pub components: Components,
    /// Randomized, single-pass or exact.
    pub method: Method,
    /// The scalar of the products over the store.
    pub precision: Precision,
    /// Run the products over the store on the GPU.
    pub gpu: bool,
    /// Seed of the sketch.
    pub seed: u64,
    /// Time one plain read of the store first: the floor a streamed compressor is held to.
    pub baseline_read: bool,
    /// Errors after compressing over a seeded subset of this many texels (all: `None`).
    pub error_texels: Option<usize>,
}

/// Columns per tile: with f32 products in place, 256 columns ran faer's GEMM fastest on
/// the pass shapes (22 801 rows, 18 to 60 sketch columns) of the shapes tried, 64 to 4096;
/// two tiles are in memory at once (the one read ahead), 140 MB at 22 801 angles.
const TILE_COLS: usize = 256;

/// Reads every texel of the store once, as the compressor's passes do; returns seconds.
fn read_once(store: &StoreSet) -> Result<f64> {
    let h = store.header();
    let start = Instant::now();
    let tile = TILE_COLS.min(h.n_texels());
    let mut buf = vec![0.0f32; tile * h.values_per_texel()];
    let mut checksum = 0.0f64;
    for first in (0..h.n_texels()).step_by(tile) {
        let n = tile.min(h.n_texels() - first);
        let buf = &mut buf[..n * h.values_per_texel()];
        store.read_texels(first, buf)?;
        checksum += buf.iter().map(|&v| v as f64).sum::<f64>();
    }
    std::hint::black_box(checksum);
    Ok(start.elapsed().as_secs_f64())
}

/// Compresses a store into a DFMF file and reports its errors.
pub fn compress(a: &CompressArgs) -> Result<()> {
    let store = StoreSet::open(a.inputs)?;
    let h = store.header().clone();
    let settings = Settings {
        method: a.method,
        components: a.components,
        seed: a.seed,
        tile_cols: TILE_COLS,
        precision: a.precision,
    };
    let read_seconds = if a.baseline_read {
        Some(read_once(&store)?)
    } else {
        None
    };
    let start = Instant::now();
    let mut gpu = if a.gpu {
        Some(btf_compress_gpu::GpuProducts::new()?)
    } else {
        None
    };
    let accelerator = gpu
        .as_mut()
        .map(|g| g as &mut dyn btf_compress::Accelerator);
    let factors =
        btf_compress::compress_with(&StoreColumns(&store), &settings, accelerator, &|pass| {
            eprint!("\r  pass {pass} done")
        })?;
    eprintln!();
    let seconds = start.elapsed().as_secs_f64();

    let grid = h.angular_grid()?;
    let dfmf = dfmf_of(&h, &grid, &factors);
    let scalar = dfmf.scalar_needed();
    if scalar == Scalar::F32 {
        println!(
            "note: some factors exceed the half-float range; the file is written in f32 (nothing is clamped)"
        );
    }
    btf_core::io::write_atomically(a.out, |w| {
        dfmf.write(w, scalar).map_err(std::io::Error::other)
    })
    .with_context(|| format!("cannot write '{}'", a.out.display()))?;
    let size = std::fs::metadata(a.out)?.len();

    // What a user gets: the file read back (half precision included), decoded to RGB.
    let written = Dfmf::parse(&std::fs::read(a.out)?)
        .with_context(|| format!("reading back '{}'", a.out.display()))?;
    let names = ["Y", "U", "V"];
    let mut bench = print_summary(a, &h, &factors, (size, scalar), seconds);
    if let Some(r) = read_seconds {
        println!(
            "  one plain read of the store: {r:.2} s; compression took {:.2}x that",
            seconds / r
        );
        bench += &format!(
            " read_once_seconds={r:.3} ratio_to_read_once={:.3}",
            seconds / r
        );
    }
    let how = if factors.error_estimated {
        "estimated from a test sketch, about 15 % standard error"
    } else {
        "of the encoded data"
    };
    for (name, c) in names.iter().zip(&factors.channels) {
        println!(
            "  {name}: {} components, relative Frobenius error {:.3e} ({how})",
            c.k, c.rel_error
        );
        bench += &format!(" k_{name}={} rel_frob_{name}={:.4e}", c.k, c.rel_error);
    }
    let decoded = |t: usize| -> Result<Vec<[f64; 3]>> {
        let n = written.lights.len();
        Ok((0..written.views.len() * n)
            .map(|a| written.decode_rgb(a / n, a % n, t).expect("model 11"))
            .collect())
    };
    let e = truth::rel_error(
        &grid,
        h.resolution,
        &decoded,
        &*truth::store_rgb(&store),
        a.error_texels,
    )?;
    bench += &e.report(
        "of the decoded RGB against the uncompressed data",
        "rel_rmse_vs_resampled",
    );
    if let Some(m) = truth::source_manifest(&store)?
        && truth::is_synthetic(&m)
    {
        for (kind, prefix) in [
            (truth::Truth::Area, "rel_rmse_vs_truth"),
            (truth::Truth::Point, "rel_rmse_vs_truth_point"),
        ] {
            let truth = truth::truth_rgb(&m, &grid, kind)?;
            bench += &truth::rel_error(&grid, h.resolution, &decoded, &*truth, a.error_texels)?
                .report(
                    &format!("of the decoded RGB against {}", kind.describe()),
                    prefix,
                );
        }
    }
    if let Some(mb) = crate::peak_rss_mb() {
        println!("  peak RSS {mb:.0} MiB");
        bench += &format!(" peak_rss_mb={mb:.1}");
    }
    println!("{bench}");
    Ok(())
}

/// The DFMF file of a store's factors: model 11 colour, the store's grid for views and
/// lights, its texture size and scale.
fn dfmf_of(
    h: &btf_resample::StoreHeader,
    grid: &btf_core::AngularGrid,
    factors: &btf_compress::Factors,
) -> Dfmf {
    let dirs: Vec<[f32; 2]> = grid
        .directions()
        .iter()
        .map(|d| [d.theta_rad as f32, d.phi_rad as f32])
        .collect();
    let channels: Vec<Channel> = factors
        .channels
        .iter()
        .map(|c| Channel {
            k: c.k,
            rows: h.n_angles(),
            cols: h.n_texels(),
            s: c.s.iter().map(|&x| x as f32).collect(),
            u: c.u.iter().map(|&x| x as f32).collect(),
            sxv: c.sxv.iter().map(|&x| x as f32).collect(),
        })
        .collect();
    Dfmf::model11(
        &format!("btf-fibre resampled state '{}'", h.state),
        (h.resolution[0] as f64 / h.size_mm[0]) as f32,
        (dirs.clone(), dirs),
        (h.resolution[0], h.resolution[1]),
        channels,
    )
}

/// What a compression run did, in lines for a person (the file, its size, where the time
/// went, channels redone in f64, the GPU); returns the start of its `bench:` line.
fn print_summary(
    a: &CompressArgs,
    h: &btf_resample::StoreHeader,
    factors: &btf_compress::Factors,
    (size, scalar): (u64, Scalar),
    seconds: f64,
) -> String {
    println!(
        "compressed '{}' ({} texels x {} angles x 3) into {} in {seconds:.2} s, {} passes",
        h.state,
        h.n_texels(),
        h.n_angles(),
        a.out.display(),
        factors.passes
    );
    let raw_half_bytes = h.n_texels() as f64 * h.n_angles() as f64 * 3.0 * 2.0;
    println!(
        "  {:.2} MB ({:?}), {:.0}x smaller than the half-float data",
        size as f64 / 1e6,
        scalar,
        raw_half_bytes / size as f64
    );
    let t = factors.timing;
    println!(
        "  {}: {:.2} s reading (in a thread of its own), {:.2} s computing, {:.2} s waiting for data",
        if t.disk_bound() {
            "disk-bound"
        } else {
            "compute-bound"
        },
        t.read_seconds,
        t.compute_seconds(),
        t.wait_seconds
    );
    let names = ["Y", "U", "V"];
    let redone: Vec<&str> = (0..3)
        .filter(|&c| {
            (a.precision == Precision::F32 || a.gpu) && factors.precision[c] == Precision::F64
        })
        .map(|c| names[c])
        .collect();
    if !redone.is_empty() {
        println!(
            "  note: {} redone with f64 products: the f32 error was below {:.0e}, which f32 cannot resolve",
            redone.join(", "),
            btf_compress::F32_FLOOR
        );
    }
    if let Some(name) = &factors.accelerator {
        println!("  products on the GPU: {name}");
    }
    format!(
        "bench: state={} seconds={seconds:.3} passes={} bytes={size} read_seconds={:.3} wait_seconds={:.3} compute_seconds={:.3} bound={} precision={}",
        h.state,
        factors.passes,
        t.read_seconds,
        t.wait_seconds,
        t.compute_seconds(),
        if t.disk_bound() { "disk" } else { "compute" },
        factors.precision.map(Precision::name).join(",")
    ) + if factors.accelerator.is_some() {
        " device=gpu"
    } else {
        " device=cpu"
    }
}

/// Parses "THETA,PHI" in degrees.
pub fn parse_direction(text: &str, flag: &str) -> Result<Spherical> {
    btf_core::units::parse_direction(flag, text).map_err(anyhow::Error::msg)
}

/// Writes the RGB texture of a DFMF file, or of a material's state, at one (view, light)
/// as an EXR image (or a PNG for people); rows are texel rows (y = 0 first), never flipped.
/// A material is decoded by `Material::rgb_at`: with the recolour it stores, as the
/// renderers show it.
pub fn decode(
    file: &Path,
    state: Option<&str>,
    view: Spherical,
    light: Spherical,
    interpolate: bool,
    out: &Path,
) -> Result<()> {
    if btf_core::io::same_file(file, out) {
        bail!(
            "--out '{}' is the file it decodes: write the image elsewhere",
            out.display()
        );
    }
    let blend = |views: &[[f32; 2]], lights: &[[f32; 2]]| {
        Blend::at(views, lights, view.to_dir(), light.to_dir(), interpolate)
            .map_err(|e| anyhow::anyhow!("'{}': {e}", file.display()))
    };
    let unknown_model = |model: i32| {
        anyhow::anyhow!(
            "'{}': colour model {model} is not supported (0 and 11 are)",
            file.display()
        )
    };
    let (image, views, lights, b);
    if crate::merge_cmd::is_material(file) {
        let (material, name) = crate::merge_cmd::load_state(file, state)?;
        let s = material
            .state(&name)
            .with_context(|| format!("'{}' has no state '{name}'", file.display()))?;
        b = blend(&material.views, &material.lights)?;
        let [w, h] = [material.header.width, material.header.height].map(|x| x as usize);
        image = rgb_image(w, h, |t| material.rgb_at(s, &b, t))
            .ok_or_else(|| unknown_model(material.header.colour_model))?;
        (views, lights) = (material.views.clone(), material.lights.clone());
    } else {
        if let Some(s) = state {
            bail!(
                "--state {s}: '{}' is a DFMF file with one state",
                file.display()
            );
        }
        let d = read(file)?;
        b = blend(&d.views, &d.lights)?;
        image = rgb_image(d.width as usize, d.height as usize, |t| d.rgb_at(&b, t))
            .ok_or_else(|| unknown_model(d.colour_model))?;
        (views, lights) = (d.views, d.lights);
    }
    let (w, h) = (image.width, image.height);
    if out.extension().is_some_and(|e| e == "png") {
        // For people: scaled up to at least 1024 pixels across with square texels (each texel
        // a block, so that texels show), +y of the sample at the top (display images may flip;
        // data files never do).
        let scale = 1024usize.div_ceil(w).max(1);
        let (sw, sh) = (w * scale, h * scale);
        let mut big = vec![[0f32; 3]; sw * sh];
        for (i, px) in big.iter_mut().enumerate() {
            let (x, y) = (i % sw / scale, h - 1 - i / sw / scale);
            *px = image.pixels[x + y * w];
        }
        crate::preview::write_png(&big, sw, sh, out)?;
    } else {
        btf_capture::write_rgb(
            out,
            &image,
            btf_capture::PixelType::Float,
            btf_capture::ExrCompression::Zip,
        )?;
    }
    if !interpolate {
        let name = |list: &[[f32; 2]], i: usize| {
            format!(
                "({:.2}, {:.2}) deg",
                (list[i][0] as f64).to_degrees(),
                (list[i][1] as f64).to_degrees()
            )
        };
        println!(
            "nearest grid directions: view {}, light {}",
            name(&views, b.views[0].0),
            name(&lights, b.lights[0].0)
        );
    }
    println!("wrote {} ({w} x {h})", out.display());
    Ok(())
}

/// A `w x h` image of `rgb(texel)`; `None` where one texel has none.
fn rgb_image(
    w: usize,
    h: usize,
    rgb: impl Fn(usize) -> Option<[f64; 3]>,
) -> Option<btf_capture::RgbImage> {
    let mut image = btf_capture::RgbImage::new(w, h);
    for (t, px) in image.pixels.iter_mut().enumerate() {
        *px = rgb(t)?.map(|x| x as f32);
    }
    Some(image)
}

fn read(file: &Path) -> Result<Dfmf> {
    let bytes = btf_core::io::read_regular(file)
        .with_context(|| format!("cannot read '{}'", file.display()))?;
    Dfmf::parse(&bytes).with_context(|| format!("'{}' is not a valid DFMF file", file.display()))
}

/// Prints a DFMF file's header and sizes; with `check`, also value ranges and whether its
/// directions are the UBO2014 grid (what `btf import-ubo` reports).
pub fn info(file: &Path, check: bool) -> Result<()> {
    let d = read(file)?;
    let size = std::fs::metadata(file)?.len();
    let m = &d.meta;
    println!(
        "DFMF file '{}' ({:.2} MB)",
        file.display(),
        size as f64 / 1e6
    );
    println!(
        "  meta version {}, cosine flag {}, ppmm {}",
        m.version, m.cosine_flag, m.ppmm
    );
    for (k, v) in [
        ("setup", &m.measurement_setup),
        ("sensor", &m.image_sensor),
        ("light", &m.light_source),
    ] {
        if !v.is_empty() {
            println!("  {k}: {v}");
        }
    }
    println!(
        "  {} views x {} lights, {} x {} texels, colour model {}",
        d.views.len(),
        d.lights.len(),
        d.width,
        d.height,
        d.colour_model
    );
    for (name, c) in m.channel_names.iter().zip(&d.channels) {
        let mb = 2.0 * (c.rows + c.cols) as f64 * c.k as f64 / 1e6;
        println!(
            "  channel {name}: K = {}, {} x {} ({mb:.1} MB of half floats on a GPU)",
            c.k, c.rows, c.cols
        );
    }
    if check {
        let ubo = btf_core::AngularGrid::ubo151();
        let same = |list: &[[f32; 2]]| {
            list.len() == ubo.len()
                && list.iter().zip(ubo.directions()).all(|(a, b)| {
                    (a[0] as f64 - b.theta_rad).abs() < 1e-4
                        && (Spherical {
                            theta_rad: a[0] as f64,
                            phi_rad: a[1] as f64,
                        }
                        .to_dir()
                            - b.to_dir())
                        .length()
                            < 1e-4
                })
        };
        println!(
            "  directions: {}",
            if same(&d.views) && same(&d.lights) {
                "the UBO2014 151 x 151 grid"
            } else {
                "a grid of its own"
            }
        );
        for (name, c) in m.channel_names.iter().zip(&d.channels) {
            let range = |v: &[f32]| {
                v.iter()
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &x| {
                        (lo.min(x), hi.max(x))
                    })
            };
            let (ulo, uhi) = range(&c.u);
            let (vlo, vhi) = range(&c.sxv);
            println!(
                "  channel {name}: U in [{ulo:.3e}, {uhi:.3e}], SxV in [{vlo:.3e}, {vhi:.3e}], s_0 = {:.4e}",
                c.s.first().copied().unwrap_or(0.0)
            );
        }
        let sample = d.decode_rgb(0, 0, d.width as usize * d.height as usize / 2);
        match sample {
            Some(rgb) => println!("  decoded RGB at view 0, light 0, centre texel: {rgb:.4?}"),
            None => println!(
                "  colour model {} cannot be decoded to RGB here",
                d.colour_model
            ),
        }
        println!("  usable: every size matched the file length and every value is finite");
    }
    Ok(())
}
