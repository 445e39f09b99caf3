//! Ground truth: an analytic micro-fibre material whose reflectance is known exactly at any
//! (position, view, light, state) ([`material`], with every formula in its docs), and a
//! simulator that renders it into a DOME II capture set exactly as the device would see it
//! ([`simulate`]), driven by the `[synthetic]` section of a material config ([`config`]);
//! or, in place of the analytic material, a real one measured by a gonio-photometer
//! ([`measured`]: the RGL database's tensor files).
//!
//! It depends on btf-core and btf-capture (it writes what a lab would hand over), and on no
//! stage crate: its physics must stay independent of the code it checks. Never tune the
//! material or the simulator to flatter a stage.

/// The version of the simulator and the analytic material (an image of the same config): part of
/// `build-material`'s cache key for every stage this crate's code decides, so an upgrade
/// that changes the synthetic capture never reuses a cached one. Bump it with any change to the output;
/// `crates/btf-cli/tests/it/stage_versions.rs` pins a fingerprint of a small fixed input's
/// output next to it and fails until both are updated together.
///
/// Version 2: each state's config copy beside its manifest, and its sensor noise seeded by
/// its name instead of its place in the list (noise-free images keep their bits).
pub const ALGORITHM_VERSION: u32 = 2;

pub mod config;
pub mod material;
pub mod measured;
pub mod noise;
pub mod relief;
pub mod simulate;

pub use config::MaterialConfig;
pub use material::{FibreMaterial, FibreState, StateKind};
pub use relief::{Relief, ReliefSettings, ReliefShape};
pub use simulate::{Plan, Summary, SynthError};
