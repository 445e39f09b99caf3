//! The first stage of `build-material`: one state's captures -> per-texel ABRDFs on a fixed
//! angular grid, in colour model 11, written to an on-disk store that the compressor streams
//! in texel ranges ([`store`]); the resampling itself, with its masking and fill rules and
//! its memory budget, is in [`resample`], and the angular interpolation of one texel, a pure
//! function of directions and samples with its methods, in [`interpolate`] (with the
//! per-texel reflectance fit its prior is, [`fit`], the per-texel choice of method by
//! held-out views, [`select`], the choice of the prior per ring of target views by
//! reciprocal pairs, [`rings`], and all put together for one texel, [`texel`]); a texel's
//! surface point, frame and visibility through the capture's height map in [`surface`];
//! how a run reads the images (tiles or one read into buckets on a scratch disk), chosen
//! and printed before it starts, in [`plan`] and [`scratch`].
//!
//! It depends on btf-core and btf-capture only: it knows nothing of the synthetic material
//! (errors against the truth are computed by the caller), of compression or of rendering.

/// The version of resampling (the store of the same capture and options): part of
/// `build-material`'s cache key for every stage this crate's code decides, so an upgrade
/// that changes the resampled store never reuses a cached one. Bump it with any change to the output;
/// `crates/btf-cli/tests/it/stage_versions.rs` pins a fingerprint of a small fixed input's
/// output next to it and fails until both are updated together.
pub const ALGORITHM_VERSION: u32 = 5;

pub mod fit;
pub mod interpolate;
pub mod options;
pub mod plan;
pub mod resample;
pub mod rings;
pub mod sample;
pub mod scratch;
pub mod select;
pub mod store;
pub mod surface;
pub mod texel;

pub use interpolate::{
    Interpolation, Prior, Quantity, Residual, Selection, TexelCapture, ViewBlend,
};
pub use options::{
    DEFAULT_MEMORY_BUDGET, Options, ReadChoice, ReadMethod, ResampleError, TexelFootprint,
};
pub use plan::{RunPlan, plan_run};
pub use resample::{Report, RingShares, resample, resample_planned};
pub use sample::{TexelGeometry, texel_centre, texel_geometry, texel_surface_of};
pub use store::{Coverage, StoreHeader, StoreReader, StoreSet, StoreWriter};
pub use surface::{Relief, TexelSurface};
pub use texel::interpolate_texel;
