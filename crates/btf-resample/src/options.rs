//! What a resampling run is asked to do ([`Options`], with [`ReadMethod`]) and why it can
//! fail ([`ResampleError`]): the types the plan, the bucket file and the executor share, in a
//! module of their own so that none of those depends on another in a circle.

use crate::interpolate::Interpolation;
use crate::store::StoreError;
use btf_capture::ExrError;
use btf_core::grid::AngularGrid;
use std::path::PathBuf;

/// How a run reads the images.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReadMethod {
    /// Every image once per texel tile.
    Tiles,
    /// Every image once, samples bucketed per tile on the scratch disk.
    Buckets,
}

impl ReadMethod {
    /// Every method.
    pub const ALL: [Self; 2] = [Self::Tiles, Self::Buckets];

    /// The method's name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Tiles => "tiles",
            Self::Buckets => "buckets",
        }
    }
}

/// How `btf resample --read` picks the read method: by the printed cost model (`auto`, the
/// default) or one method.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ReadChoice {
    /// The cheaper by the cost model.
    #[default]
    Auto,
    /// This method.
    Only(ReadMethod),
}

impl ReadChoice {
    /// Every value.
    pub const ALL: [Self; 3] = [
        Self::Auto,
        Self::Only(ReadMethod::Tiles),
        Self::Only(ReadMethod::Buckets),
    ];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Only(m) => m.name(),
        }
    }

    /// The method asked for (`None`: chosen by the cost model).
    pub fn method(self) -> Option<ReadMethod> {
        match self {
            Self::Auto => None,
            Self::Only(m) => Some(m),
        }
    }
}

/// What one texel's sample of an image is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TexelFootprint {
    /// The mean of every pixel whose centre lies in the projection of the texel's square
    /// (`area`): the texel's area average of what the camera saw, as a renderer's filters
    /// take a texel to be. The default.
    #[default]
    Area,
    /// The bilinear sample at the projection of the texel's centre (`point`, the first
    /// release's): aliased where the material has detail finer than a texel.
    Point,
}

impl TexelFootprint {
    /// Every value.
    pub const ALL: [Self; 2] = [Self::Area, Self::Point];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Area => "area",
            Self::Point => "point",
        }
    }
}

/// The memory budget of `btf resample` and of a build's resampling when none is given.
pub const DEFAULT_MEMORY_BUDGET: btf_core::units::ByteSize = btf_core::units::ByteSize(4 << 30);

/// Settings of a resampling run.
#[derive(Clone, Debug)]
pub struct Options {
    /// Target grid for views and lights.
    pub grid: AngularGrid,
    /// Memory budget in bytes for samples, images in flight and output tiles.
    pub memory_budget: u64,
    /// Skip missing or unreadable images (their samples are masked) instead of failing.
    pub skip_missing: bool,
    /// The angular interpolation method.
    pub interpolation: Interpolation,
    /// What a texel's sample of an image is.
    pub footprint: TexelFootprint,
    /// Resample as if the sample were flat, even when the manifest has a height map (to
    /// compare the two on one capture).
    pub ignore_height_map: bool,
    /// How to read the images; `None` lets the cost model choose (`plan.rs`).
    pub read: Option<ReadMethod>,
    /// Folder of the bucket file (default: the output's folder).
    pub scratch: Option<PathBuf>,
    /// The most the bucket file may take there (default: the free space).
    pub scratch_limit: Option<u64>,
    /// Only these texel rows, `[start, end)`: a partial store (`None`: every row).
    pub texel_rows: Option<[u32; 2]>,
}

impl Options {
    /// The defaults of `btf resample` on `grid` with a memory budget.
    pub fn new(grid: AngularGrid, memory_budget: u64) -> Self {
        Self {
            grid,
            memory_budget,
            skip_missing: false,
            interpolation: Interpolation::default(),
            footprint: TexelFootprint::default(),
            ignore_height_map: false,
            read: None,
            scratch: None,
            scratch_limit: None,
            texel_rows: None,
        }
    }
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum ResampleError {
    /// An image is missing or unreadable (and `skip_missing` is off).
    #[error("{0} (rerun with --skip-missing to mask it and go on)")]
    Image(#[source] ExrError),
    /// An image has the wrong size.
    #[error("image '{path}' is {found_w}x{found_h}, the manifest says {want_w}x{want_h}")]
    WrongSize {
        /// The image.
        path: PathBuf,
        /// Found width.
        found_w: usize,
        /// Found height.
        found_h: usize,
        /// Camera width.
        want_w: u32,
        /// Camera height.
        want_h: u32,
    },
    /// The budget cannot hold even one texel.
    #[error(
        "a memory budget of {budget} bytes cannot hold one texel: at least {needed} bytes are needed"
    )]
    Budget {
        /// The budget.
        budget: u64,
        /// The smallest workable budget.
        needed: u64,
    },
    /// Writing the store failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The grid contains coinciding directions.
    #[error("angular grid: {0}")]
    Grid(String),
    /// The interpolation method is not a valid combination.
    #[error("interpolation: {0}")]
    Method(String),
    /// The texel rows asked for are not rows of the sample.
    #[error("--texel-rows {0}")]
    Rows(String),
    /// `--scratch` does not name a folder.
    #[error("--scratch '{}': not a folder", .0.display())]
    ScratchDir(PathBuf),
    /// The scratch folder cannot hold the bucket file.
    #[error(
        "scratch folder '{}': {cause}: the bucket file needs {needed} bytes there{}; free space, \
         choose another folder with --scratch DIR, set --scratch-limit to what the disk can \
         spare (tiles are then bucketed in groups that fit, one read of the images per group), \
         or read in tiles with --read tiles",
        dir.display(),
        free.map_or(String::new(), |f| format!(" and {f} are free"))
    )]
    ScratchFull {
        /// The folder.
        dir: PathBuf,
        /// Bytes the bucket file needs.
        needed: u64,
        /// Bytes free there, if known.
        free: Option<u64>,
        /// What happened.
        cause: String,
    },
    /// The bucket file could not be written or read for another reason.
    #[error("bucket file '{}': {source}", path.display())]
    Scratch {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
}

btf_core::named!(ReadMethod);
btf_core::named!(ReadChoice);
btf_core::named!(TexelFootprint);
