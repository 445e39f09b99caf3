//! The merge stage: every fibre state of one sample in one tau-indexed material, laid out for
//! the GPU, plus what the renderer needs to pick a state from a brush stroke.
//!
//! - [`description`]: the material description (name, dominant fibre direction, symmetry,
//!   states with their kind, brush angle and DFMF file).
//! - [`state_table`]: the pure state selection (stroke direction -> measured state + rotation) that the
//!   CPU reference and the shaders share.
//! - [`merge`]: consistency checks across the states' DFMF files, GPU packing, the
//!   precomputed direction lookup; one-state materials from single UBO2014 files.
//! - [`recolour`]: each texel's reflectance split into a dye-carrying and a white part, and
//!   the edit that changes the dye.
//! - [`format`]: the `.material` file (safetensors) and the loader that reads only the parts
//!   a scene needs.
//!
//! Depends on btf-core (and rayon, for the dye estimate); the renderer depends on it.

/// The version of merging (the material of the same DFMF files): part of
/// `build-material`'s cache key for every stage this crate's code decides, so an upgrade
/// that changes the material never reuses a cached one. Bump it with any change to the output;
/// `crates/btf-cli/tests/it/stage_versions.rs` pins a fingerprint of a small fixed input's
/// output next to it and fails until both are updated together.
pub const ALGORITHM_VERSION: u32 = 2;

pub mod description;
pub mod format;
pub mod merge;
pub mod recolour;
pub mod state_table;

pub use description::{MaterialDescription, StateKind, StateSpec};
pub use format::{Header, Material, MaterialError, MaterialFile, Subset};
pub use merge::{MergeError, StateInput};
pub use state_table::{Bracket, Selection, StateTable, Symmetry};
